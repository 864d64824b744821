// The document being edited: the frame's instances, the selection, undo history, and every edit on them.
// Edits copy an instance before changing its mask (`writable`), so history snapshots stay valid.
import { components } from "./raster.js";
import { decodeRle, encodeRle } from "./rle.js";
import { S, hooks } from "./state.js";

const PALETTE = [
  [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
  [140, 86, 75], [227, 119, 194], [188, 189, 34], [23, 190, 207], [127, 127, 127],
];
export const colorOf = (id) => PALETTE[(id - 1) % PALETTE.length];
export const byId = (id) => S.instances.find((i) => i.id === id);
export const nextId = () => S.instances.reduce((m, i) => Math.max(m, i.id), 0) + 1;

// --- cached per-instance figures: area and a label position inside the mask --------------------------
const stats = new WeakMap();
export function forgetStats(inst) { stats.delete(inst); }
export function instStats(inst) {
  let s = stats.get(inst);
  if (s) return s;
  const { W, H } = S;
  let n = 0, sx = 0, sy = 0;
  for (let y = 0; y < H; y++) {
    const row = y * W;
    for (let x = 0; x < W; x++) if (inst.mask[row + x]) { n++; sx += x; sy += y; }
  }
  let lx = -1, ly = -1;
  if (n) {
    const cx = sx / n, cy = sy / n;
    let best = Infinity;
    // the mask pixel nearest the centroid: inside the mask even for rings and C shapes
    const step = n > 20000 ? 3 : 1;
    for (let y = 0; y < H; y += step) {
      const row = y * W;
      for (let x = 0; x < W; x += step) {
        if (!inst.mask[row + x]) continue;
        const d = (x - cx) * (x - cx) + (y - cy) * (y - cy);
        if (d < best) { best = d; lx = x; ly = y; }
      }
    }
  }
  s = { area: n, lx, ly };
  stats.set(inst, s);
  return s;
}

// --- server form ----------------------------------------------------------------------------------
export const fromServer = (list) =>
  list.map((i) => ({ id: i.id, cls: i.class, name: i.name, mask: decodeRle(i.rle, S.W, S.H) }));
export const toServer = () =>
  S.instances.map((i) => ({ id: i.id, class: i.cls, name: i.name, rle: encodeRle(i.mask, S.W, S.H) }));

// --- history --------------------------------------------------------------------------------------
const snapshot = () => ({ instances: S.instances.slice(), selected: S.selected.slice() });
function restore(st) {
  S.instances = st.instances;
  S.selected = st.selected.filter((id) => st.instances.some((i) => i.id === id));
  hooks.changed();
}
export function pushUndo() { S.history.push(snapshot()); }
export function undo() { const st = S.history.undo(snapshot()); if (st) restore(st); }
export function redo() { const st = S.history.redo(snapshot()); if (st) restore(st); }

// A private, writable copy of instance `id` for the operation in progress (`owned` maps id -> copy).
export function writable(id, owned) {
  if (owned && owned.has(id)) return owned.get(id);
  const k = S.instances.findIndex((i) => i.id === id);
  if (k < 0) return null;
  const old = S.instances[k];
  const copy = { id: old.id, cls: old.cls, name: old.name, mask: old.mask.slice() };
  S.instances[k] = copy;
  if (owned) owned.set(id, copy);
  return copy;
}
function replaceMeta(id, patch) {
  const k = S.instances.findIndex((i) => i.id === id);
  if (k < 0) return;
  const old = S.instances[k];
  S.instances[k] = { ...old, ...patch };
  if (!patch.mask) stats.set(S.instances[k], stats.get(old));
}
export function isDirty() {
  if (S.instances.length !== S.savedRef.length) return true;
  return S.instances.some((inst, k) => inst !== S.savedRef[k]);
}

// --- selection ------------------------------------------------------------------------------------
export function select(id, { add = false } = {}) {
  if (add && id !== null) {
    S.selected = S.selected.includes(id) ? S.selected.filter((i) => i !== id) : S.selected.concat([id]);
  } else {
    S.selected = id === null ? [] : [id];
  }
  hooks.changed();
}
// The instance under image point `pt` (selected ones are drawn on top, so they win).
export function pick(pt) {
  const x = Math.floor(pt.x), y = Math.floor(pt.y);
  if (x < 0 || y < 0 || x >= S.W || y >= S.H) return null;
  const p = y * S.W + x;
  const order = drawOrder();
  for (let k = order.length - 1; k >= 0; k--) if (order[k].mask[p]) return order[k];
  return null;
}
export function drawOrder() {
  const sel = new Set(S.selected);
  return S.instances.filter((i) => !sel.has(i.id)).concat(S.instances.filter((i) => sel.has(i.id)));
}

// --- edits ----------------------------------------------------------------------------------------
export function newInstance(cls = "object", name = "", { record = true } = {}) {
  if (record) pushUndo();
  const inst = { id: nextId(), cls, name, mask: new Uint8Array(S.W * S.H) };
  S.instances.push(inst);
  S.selected = [inst.id];
  hooks.changed();
  return inst;
}
export function deleteSelected() {
  if (!S.selected.length) return hooks.flash("Select an instance to delete.");
  pushUndo();
  S.instances = S.instances.filter((i) => !S.selected.includes(i.id));
  S.selected = [];
  hooks.changed();
}
export function mergeSelected() {
  if (S.selected.length < 2) return hooks.flash("Shift+click a second instance to merge the two.");
  pushUndo();
  // the lowest number survives, so cutting an instance and merging it back gives it its number back
  const keep = Math.min(...S.selected);
  const rest = S.selected.filter((id) => id !== keep);
  const dst = writable(keep);
  for (const id of rest) {
    const src = byId(id);
    for (let p = 0; p < dst.mask.length; p++) if (src.mask[p]) dst.mask[p] = 1;
  }
  S.instances = S.instances.filter((i) => !rest.includes(i.id));
  S.selected = [keep];
  hooks.changed();
}
// Replace instance `id` by one instance per part (pixel-index arrays; the first part keeps the id).
export function replaceByParts(id, parts) {
  const inst = byId(id);
  const k = S.instances.findIndex((i) => i.id === id);
  let nid = nextId();
  const made = parts.map((pix, j) => {
    const m = new Uint8Array(S.W * S.H);
    for (const p of pix) m[p] = 1;
    return { id: j === 0 ? inst.id : nid++, cls: inst.cls, name: inst.name, mask: m };
  });
  S.instances.splice(k, 1, ...made);
  S.selected = made.map((p) => p.id);
  hooks.changed();
  return made.length;
}
export function splitSelected() {
  if (S.selected.length !== 1) return hooks.flash("Select one instance to split.");
  const inst = byId(S.selected[0]);
  const comps = components(inst.mask, S.W, S.H);
  if (comps.length < 2) return hooks.flash("This instance is one connected piece: draw a cut line (K) across it instead.");
  pushUndo();
  hooks.flash(`Split into ${replaceByParts(inst.id, comps)} instances.`, "info");
}
export function setClass(cls) {
  if (!S.selected.length) return;
  pushUndo();
  for (const id of S.selected) replaceMeta(id, { cls });
  hooks.changed();
}
export function toggleClass() {
  const inst = byId(S.selected[0]);
  if (inst) setClass(inst.cls === "object" ? "robot_arm" : "object");
}
export function setName(name) {
  if (S.selected.length !== 1) return;
  const inst = byId(S.selected[0]);
  if (!inst || inst.name === name) return;
  pushUndo();
  replaceMeta(inst.id, { name });
  hooks.changed();
}
// Add `region` (a mask) to instance `id`, taking its pixels from the others when painting is exclusive.
export function addRegion(id, region, owned = new Map()) {
  const m = writable(id, owned).mask;
  for (let p = 0; p < m.length; p++) if (region[p]) m[p] = 1;
  if (!S.exclusive) return;
  for (const o of S.instances.slice()) {
    if (o.id === id || !overlaps(o.mask, region)) continue;
    const om = writable(o.id, owned).mask;
    for (let p = 0; p < om.length; p++) if (region[p]) om[p] = 0;
  }
}
// Remove `region` from the given instances.
export function subtractRegion(ids, region) {
  for (const id of ids) {
    const inst = byId(id);
    if (!inst || !overlaps(inst.mask, region)) continue;
    const m = writable(id).mask;
    for (let p = 0; p < m.length; p++) if (region[p]) m[p] = 0;
  }
}
function overlaps(a, b) {
  for (let p = 0; p < a.length; p++) if (a[p] && b[p]) return true;
  return false;
}
