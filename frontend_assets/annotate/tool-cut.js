// Cut: drag a line across the selected instance; it is split where the line cuts it, losing no pixel.
import { byId, pushUndo, replaceByParts } from "./doc.js";
import { components, growLabels, strokeLine } from "./raster.js";
import { S, hooks } from "./state.js";

export function applyCut(a, b) {
  if (S.selected.length !== 1) { hooks.draw(); return hooks.flash("Select one instance, then drag the cut line across it."); }
  const inst = byId(S.selected[0]);
  const { W, H } = S;
  const line = strokeLine(a, b, Math.max(2, Math.min(6, S.brush / 4)), W, H);
  const cut = inst.mask.slice();
  for (let p = 0; p < cut.length; p++) if (line[p]) cut[p] = 0;
  const comps = components(cut, W, H);
  if (comps.length < 2) { hooks.draw(); return hooks.flash("The line does not cut this instance in two: drag it right across."); }
  // the pixels under the line go back to the part next to them
  const label = new Int32Array(W * H);
  comps.forEach((pix, j) => { for (const p of pix) label[p] = j + 1; });
  const under = [];
  for (let p = 0; p < cut.length; p++) if (line[p] && inst.mask[p]) under.push(p);
  growLabels(label, under, W, H);
  const parts = comps.map(() => []);
  for (let p = 0; p < label.length; p++) if (label[p]) parts[label[p] - 1].push(p);
  pushUndo();
  hooks.flash(`Cut into ${replaceByParts(inst.id, parts)} instances.`, "info");
}

export const cutTool = {
  hint: "Drag a line across the selected instance: it is split where the line cuts it",
  cursor: "crosshair",
  down(_ev, pt) { S.cut = { a: pt, b: pt }; },
  move(_ev, pt) {
    if (!S.cut) return false;
    S.cut.b = pt;
    hooks.draw();
    return true;
  },
  up() {
    if (!S.cut) return;
    const { a, b } = S.cut;
    S.cut = null;
    if (Math.hypot(a.x - b.x, a.y - b.y) > 2) applyCut(a, b); else hooks.draw();
  },
  preview(ctx, sx, sy) {
    if (!S.cut) return;
    ctx.strokeStyle = "#ff6b6b"; ctx.lineWidth = 2; ctx.setLineDash([6, 4]);
    ctx.beginPath(); ctx.moveTo(sx(S.cut.a.x), sy(S.cut.a.y)); ctx.lineTo(sx(S.cut.b.x), sy(S.cut.b.y)); ctx.stroke();
    ctx.setLineDash([]);
  },
};
