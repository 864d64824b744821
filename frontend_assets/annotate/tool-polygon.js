// Polygon add / subtract: click points, Enter or double-click (or a click on the first point) closes.
import { addRegion, newInstance, pushUndo, subtractRegion } from "./doc.js";
import { fillPolygon } from "./raster.js";
import { S, hooks } from "./state.js";

export function closePolygon() {
  const pts = S.poly;
  S.poly = [];
  if (pts.length < 3) { hooks.draw(); return hooks.flash("A polygon needs at least 3 points."); }
  const region = fillPolygon(pts, S.W, S.H);
  pushUndo();
  if (S.tool === "poly-add") {
    const id = S.selected[0] !== undefined ? S.selected[0] : newInstance("object", "", { record: false }).id;
    addRegion(id, region);
  } else {
    subtractRegion(S.selected.length ? S.selected.slice() : S.instances.map((i) => i.id), region);
  }
  hooks.changed();
}

function makePolygonTool(add) {
  return {
    hint: add ? "Click to place points · Enter / double-click closes and adds · Backspace removes a point · Esc cancels"
      : "Click to place points · Enter / double-click closes and subtracts · Esc cancels",
    cursor: "crosshair",
    down(_ev, pt) {
      const first = S.poly[0], last = S.poly[S.poly.length - 1];
      if (last && Math.hypot((pt.x - last.x) * S.zoom, (pt.y - last.y) * S.zoom) < 3) return; // a double-click
      if (first && S.poly.length >= 3 && Math.hypot((pt.x - first.x) * S.zoom, (pt.y - first.y) * S.zoom) < 8) {
        closePolygon();
        return;
      }
      S.poly.push(pt);
      hooks.draw();
    },
    dblclick() { if (S.poly.length >= 3) closePolygon(); },
    // Enter closes, Escape cancels, Backspace removes the last point; true when the key was used.
    key(ev) {
      if (!S.poly.length) return false;
      if (ev.key === "Enter") { ev.preventDefault(); closePolygon(); return true; }
      if (ev.key === "Escape") { S.poly = []; hooks.draw(); return true; }
      if (ev.key === "Backspace") { ev.preventDefault(); S.poly.pop(); hooks.draw(); return true; }
      return false;
    },
    preview(ctx, sx, sy) {
      if (!S.poly.length) return;
      ctx.strokeStyle = add ? "#7CFFB2" : "#ff6b6b"; ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.moveTo(sx(S.poly[0].x), sy(S.poly[0].y));
      for (const p of S.poly.slice(1)) ctx.lineTo(sx(p.x), sy(p.y));
      if (S.mouse) ctx.lineTo(sx(S.mouse.x), sy(S.mouse.y));
      ctx.stroke();
      ctx.fillStyle = "#fff";
      for (const p of S.poly) ctx.fillRect(sx(p.x) - 3, sy(p.y) - 3, 6, 6);
    },
  };
}

export const polyAddTool = makePolygonTool(true);
export const polySubTool = makePolygonTool(false);
