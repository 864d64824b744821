// Brush and eraser: a disc of diameter S.brush dragged over the image. The brush paints into the selected
// instance (a new one if none is selected) and, when painting is exclusive, takes the pixels from others;
// the eraser erases from the selected instance, or from all of them when none is selected.
import { byId, forgetStats, newInstance, pushUndo, writable } from "./doc.js";
import { S, hooks } from "./state.js";

function rowHit(mask, row, x0, x1) {
  for (let x = x0; x <= x1; x++) if (mask[row + x]) return true;
  return false;
}

// One disc at image point (cx, cy): value 1 paints into `target`, 0 erases.
export function stamp(cx, cy, value, target, owned) {
  const { W, H } = S;
  const r = Math.max(0.5, S.brush / 2);
  const y0 = Math.max(0, Math.floor(cy - r)), y1 = Math.min(H - 1, Math.ceil(cy + r));
  const others = value && S.exclusive ? S.instances.filter((i) => i.id !== target) : [];
  const ids = value ? [] : target === null ? S.instances.map((i) => i.id) : [target];
  for (let y = y0; y <= y1; y++) {
    const dy = y + 0.5 - cy;
    const half = Math.sqrt(Math.max(0, r * r - dy * dy));
    const x0 = Math.max(0, Math.ceil(cx - half - 0.5)), x1 = Math.min(W - 1, Math.floor(cx + half - 0.5));
    if (x1 < x0) continue;
    const row = y * W;
    if (value) {
      const m = writable(target, owned).mask;
      for (let x = x0; x <= x1; x++) m[row + x] = 1;
    }
    for (const o of value ? others : ids.map((id) => owned.get(id) || byId(id)).filter(Boolean)) {
      if (!rowHit(o.mask, row, x0, x1)) continue;
      const om = writable(o.id, owned).mask;
      for (let x = x0; x <= x1; x++) om[row + x] = 0;
    }
  }
}

function makeStrokeTool(value) {
  return {
    hint: value ? "Drag to paint into the selected instance (a new one if none is selected)"
      : "Drag to erase from the selected instance (from all instances if none is selected)",
    cursor: "crosshair",
    down(_ev, pt) {
      let target = S.selected[0] === undefined ? null : S.selected[0];
      if (value && target === null) target = newInstance().id; // one undo step: the instance and its first stroke
      else pushUndo();
      S.stroke = { value, target, owned: new Map(), last: pt };
      stamp(pt.x, pt.y, value, target, S.stroke.owned);
      hooks.compose();
    },
    move(_ev, pt) {
      const st = S.stroke;
      if (!st) return false;
      const last = st.last;
      const n = Math.max(1, Math.ceil(Math.hypot(pt.x - last.x, pt.y - last.y) / Math.max(0.5, S.brush / 4)));
      for (let k = 1; k <= n; k++) {
        stamp(last.x + ((pt.x - last.x) * k) / n, last.y + ((pt.y - last.y) * k) / n, st.value, st.target, st.owned);
      }
      st.last = pt;
      hooks.compose();
      return true;
    },
    up() {
      if (!S.stroke) return;
      for (const inst of S.stroke.owned.values()) forgetStats(inst); // mutated in place during the stroke
      S.stroke = null;
      hooks.changed();
    },
    preview(ctx, sx, sy) {
      if (!S.mouse) return;
      ctx.strokeStyle = value ? "#ffffff" : "#ff6b6b"; ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.arc(sx(S.mouse.x), sy(S.mouse.y), Math.max(2, (S.brush / 2) * S.zoom), 0, Math.PI * 2);
      ctx.stroke();
    },
  };
}

export const brushTool = makeStrokeTool(1);
export const eraserTool = makeStrokeTool(0);
