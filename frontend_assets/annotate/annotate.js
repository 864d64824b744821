// Mask correction page (OBEYED Studio). Plain JS + canvas, no build step, nothing fetched from outside.
// Instances are {id, cls, name, mask: Uint8Array(W*H) row-major}. An edit never mutates a mask that the
// undo history holds: it copies the instance first, so a history entry is just the list of instance
// objects (cheap) and undo/redo swap lists.
"use strict";

const PALETTE = [
  [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
  [140, 86, 75], [227, 119, 194], [188, 189, 34], [23, 190, 207], [127, 127, 127],
];
const TOOL_HINTS = {
  "select": "Click an instance to select it · Shift+click adds to the selection (for Merge)",
  "brush": "Drag to paint into the selected instance (a new one if none is selected)",
  "eraser": "Drag to erase from the selected instance (from all instances if none is selected)",
  "poly-add": "Click to place points · Enter / double-click closes and adds · Backspace removes a point · Esc cancels",
  "poly-sub": "Click to place points · Enter / double-click closes and subtracts · Esc cancels",
  "cut": "Drag a line across the selected instance: it is split where the line cuts it",
  "pan": "Drag to pan · wheel to zoom",
};
const HISTORY_LIMIT = 80;

const $ = (id) => document.getElementById(id);
const S = {
  episodes: [], episode: null, epInfo: null, view: "base", frame: 0, nframes: 0,
  W: 0, H: 0, img: null,
  instances: [], selected: [], undo: [], redo: [], savedRef: [],
  baseRevision: 0, reviewed: false, source: "", recordedSources: [], recordSource: null,
  tool: "select", brush: 12, opacity: 0.45, showMasks: true, exclusive: true,
  zoom: 1, panX: 0, panY: 0, fitted: false,
  poly: [], cut: null, stroke: null, panning: null, space: false, mouse: null,
  loadToken: 0, busy: false,
};

// --- API --------------------------------------------------------------------------------------------
async function api(path, opts = {}) {
  const init = { headers: {}, ...opts };
  if (opts.body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(opts.body);
  }
  const r = await fetch(path, init);
  let data = null;
  try { data = await r.json(); } catch (e) { data = null; }
  if (!r.ok) {
    const err = new Error(detailText(data && data.detail) || `${r.status} ${r.statusText}`);
    err.status = r.status;
    err.detail = data && data.detail;
    throw err;
  }
  return data;
}
function detailText(d) {
  if (!d) return "";
  if (typeof d === "string") return d;
  if (d.message) return d.message;
  if (Array.isArray(d)) return d.map((x) => x.msg || JSON.stringify(x)).join("; ");
  return JSON.stringify(d);
}
const framePath = () => `/api/annotate/episodes/${encodeURIComponent(S.episode)}/frames/${S.frame}/${S.view}`;

// --- RLE (COCO, uncompressed: column-major runs, first run = zeros) -------------------------------------
function decodeRle(rle, W, H) {
  const m = new Uint8Array(W * H);
  let idx = 0, val = 0;
  for (const c of rle.counts) {
    if (val) {
      for (let k = idx; k < idx + c; k++) {
        const x = (k / H) | 0, y = k - x * H;
        m[y * W + x] = 1;
      }
    }
    idx += c;
    val ^= 1;
  }
  return m;
}
function encodeRle(m, W, H) {
  const counts = [];
  let cur = 0, run = 0;
  for (let x = 0; x < W; x++) {
    for (let y = 0; y < H; y++) {
      const v = m[y * W + x];
      if (v !== cur) { counts.push(run); run = 0; cur = v; }
      run++;
    }
  }
  counts.push(run);
  return { size: [H, W], counts };
}

// --- instances and history --------------------------------------------------------------------------
const colorOf = (id) => PALETTE[(id - 1) % PALETTE.length];
const byId = (id) => S.instances.find((i) => i.id === id);
const nextId = () => S.instances.reduce((m, i) => Math.max(m, i.id), 0) + 1;
const stats = new WeakMap(); // instance -> {area, lx, ly}: label position and size, cached per object

function instStats(inst) {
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

function pushUndo() {
  S.undo.push({ instances: S.instances.slice(), selected: S.selected.slice() });
  if (S.undo.length > HISTORY_LIMIT) S.undo.shift();
  S.redo = [];
}
function undo() {
  if (!S.undo.length) return;
  S.redo.push({ instances: S.instances.slice(), selected: S.selected.slice() });
  const st = S.undo.pop();
  S.instances = st.instances; S.selected = st.selected.filter((id) => st.instances.some((i) => i.id === id));
  changed();
}
function redo() {
  if (!S.redo.length) return;
  S.undo.push({ instances: S.instances.slice(), selected: S.selected.slice() });
  const st = S.redo.pop();
  S.instances = st.instances; S.selected = st.selected.filter((id) => st.instances.some((i) => i.id === id));
  changed();
}
// A private, writable copy of instance `id` for the operation in progress.
function writable(id, owned) {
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
function isDirty() {
  if (S.instances.length !== S.savedRef.length) return true;
  return S.instances.some((inst, k) => inst !== S.savedRef[k]);
}

// --- operations ---------------------------------------------------------------------------------------
function newInstance(cls = "object", name = "") {
  pushUndo();
  const inst = { id: nextId(), cls, name, mask: new Uint8Array(S.W * S.H) };
  S.instances.push(inst);
  S.selected = [inst.id];
  changed();
  return inst;
}
function deleteSelected() {
  if (!S.selected.length) return flash("Select an instance to delete.");
  pushUndo();
  S.instances = S.instances.filter((i) => !S.selected.includes(i.id));
  S.selected = [];
  changed();
}
function mergeSelected() {
  if (S.selected.length < 2) return flash("Shift+click a second instance to merge the two.");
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
  changed();
}
// 8-connected components (the parts the exporter's contours see): pixel-index arrays, largest first.
function components(mask) {
  const { W, H } = S;
  const label = new Int32Array(W * H);
  const queue = new Int32Array(W * H);
  const comps = [];
  let next = 0;
  for (let p = 0; p < mask.length; p++) {
    if (!mask[p] || label[p]) continue;
    next++;
    let head = 0, tail = 0;
    queue[tail++] = p; label[p] = next;
    while (head < tail) {
      const q = queue[head++];
      const x = q % W, y = (q / W) | 0;
      for (let dy = -1; dy <= 1; dy++) {
        const yy = y + dy;
        if (yy < 0 || yy >= H) continue;
        for (let dx = -1; dx <= 1; dx++) {
          const xx = x + dx;
          if (xx < 0 || xx >= W) continue;
          const r = yy * W + xx;
          if (mask[r] && !label[r]) { label[r] = next; queue[tail++] = r; }
        }
      }
    }
    comps.push(queue.slice(0, tail));
  }
  comps.sort((a, b) => b.length - a.length);
  return comps;
}
// Replace instance `id` by one instance per part (pixel-index arrays, largest first keeps the id).
function replaceByParts(id, comps) {
  const inst = byId(id);
  const k = S.instances.findIndex((i) => i.id === id);
  let nid = nextId();
  const parts = comps.map((pix, j) => {
    const m = new Uint8Array(S.W * S.H);
    for (const p of pix) m[p] = 1;
    return { id: j === 0 ? inst.id : nid++, cls: inst.cls, name: inst.name, mask: m };
  });
  S.instances.splice(k, 1, ...parts);
  S.selected = parts.map((p) => p.id);
  changed();
  return parts.length;
}
function splitInstance(id) {
  const inst = byId(id);
  if (!inst) return 0;
  const comps = components(inst.mask);
  if (comps.length < 2) {
    flash("This instance is one connected piece: draw a cut line (K) across it instead.");
    return 1;
  }
  pushUndo();
  return replaceByParts(id, comps);
}
function splitSelected() {
  if (S.selected.length !== 1) return flash("Select one instance to split.");
  const n = splitInstance(S.selected[0]);
  if (n > 1) flash(`Split into ${n} instances.`, "info");
}
function setClass(cls) {
  if (!S.selected.length) return;
  pushUndo();
  for (const id of S.selected) replaceMeta(id, { cls });
  changed();
}
function setName(name) {
  if (S.selected.length !== 1) return;
  const inst = byId(S.selected[0]);
  if (!inst || inst.name === name) return;
  pushUndo();
  replaceMeta(inst.id, { name });
  changed();
}

// painting: a disc of diameter S.brush at image point (cx, cy)
function stamp(cx, cy, value, target, owned) {
  const { W, H } = S;
  const r = Math.max(0.5, S.brush / 2);
  const y0 = Math.max(0, Math.floor(cy - r)), y1 = Math.min(H - 1, Math.ceil(cy + r));
  const others = value && S.exclusive ? S.instances.filter((i) => i.id !== target) : [];
  const eraseAll = !value && target === null;
  for (let y = y0; y <= y1; y++) {
    const dy = y + 0.5 - cy;
    const half = Math.sqrt(Math.max(0, r * r - dy * dy));
    const x0 = Math.max(0, Math.ceil(cx - half - 0.5)), x1 = Math.min(W - 1, Math.floor(cx + half - 0.5));
    if (x1 < x0) continue;
    const row = y * W;
    if (value) {
      const m = writable(target, owned).mask;
      for (let x = x0; x <= x1; x++) m[row + x] = 1;
      for (const o of others) {
        let hit = false;
        for (let x = x0; x <= x1; x++) if (o.mask[row + x]) { hit = true; break; }
        if (hit) { const om = writable(o.id, owned).mask; for (let x = x0; x <= x1; x++) om[row + x] = 0; }
      }
    } else {
      const ids = eraseAll ? S.instances.map((i) => i.id) : [target];
      for (const id of ids) {
        const inst = owned.get(id) || byId(id);
        if (!inst) continue;
        let hit = false;
        for (let x = x0; x <= x1; x++) if (inst.mask[row + x]) { hit = true; break; }
        if (hit) { const m = writable(id, owned).mask; for (let x = x0; x <= x1; x++) m[row + x] = 0; }
      }
    }
  }
}
function strokeTo(pt) {
  const st = S.stroke;
  const last = st.last;
  const d = Math.hypot(pt.x - last.x, pt.y - last.y);
  const n = Math.max(1, Math.ceil(d / Math.max(0.5, S.brush / 4)));
  for (let k = 1; k <= n; k++) {
    stamp(last.x + ((pt.x - last.x) * k) / n, last.y + ((pt.y - last.y) * k) / n, st.value, st.target, st.owned);
  }
  st.last = pt;
  requestCompose();
}
// rasterise a polygon / a thick line with an offscreen canvas (alpha >= 128 counts as inside)
let rasterCanvas = null;
function rasterize(draw) {
  const { W, H } = S;
  if (!rasterCanvas || rasterCanvas.width !== W || rasterCanvas.height !== H) {
    rasterCanvas = document.createElement("canvas");
    rasterCanvas.width = W; rasterCanvas.height = H;
  }
  const ctx = rasterCanvas.getContext("2d", { willReadFrequently: true });
  ctx.clearRect(0, 0, W, H);
  ctx.fillStyle = "#fff"; ctx.strokeStyle = "#fff";
  draw(ctx);
  const d = ctx.getImageData(0, 0, W, H).data;
  const m = new Uint8Array(W * H);
  for (let p = 0; p < m.length; p++) m[p] = d[p * 4 + 3] >= 128 ? 1 : 0;
  return m;
}
function closePolygon() {
  const pts = S.poly;
  S.poly = [];
  if (pts.length < 3) { draw(); return flash("A polygon needs at least 3 points."); }
  const region = rasterize((ctx) => {
    ctx.beginPath();
    ctx.moveTo(pts[0].x, pts[0].y);
    for (const p of pts.slice(1)) ctx.lineTo(p.x, p.y);
    ctx.closePath(); ctx.fill();
  });
  const add = S.tool === "poly-add";
  pushUndo();
  if (add) {
    let id = S.selected[0];
    if (id === undefined) {
      const inst = { id: nextId(), cls: "object", name: "", mask: new Uint8Array(S.W * S.H) };
      S.instances.push(inst);
      S.selected = [inst.id];
      id = inst.id;
    }
    const owned = new Map();
    const m = writable(id, owned).mask;
    for (let p = 0; p < m.length; p++) if (region[p]) m[p] = 1;
    if (S.exclusive) {
      for (const o of S.instances.slice()) {
        if (o.id === id) continue;
        let hit = false;
        for (let p = 0; p < region.length; p++) if (region[p] && o.mask[p]) { hit = true; break; }
        if (hit) { const om = writable(o.id, owned).mask; for (let p = 0; p < om.length; p++) if (region[p]) om[p] = 0; }
      }
    }
  } else {
    const ids = S.selected.length ? S.selected.slice() : S.instances.map((i) => i.id);
    for (const id of ids) { const m = writable(id).mask; for (let p = 0; p < m.length; p++) if (region[p]) m[p] = 0; }
  }
  changed();
}
function applyCut(a, b) {
  if (S.selected.length !== 1) { draw(); return flash("Select one instance, then drag the cut line across it."); }
  const id = S.selected[0];
  const inst = byId(id);
  const { W, H } = S;
  const width = Math.max(2, Math.min(6, S.brush / 4));
  const line = rasterize((ctx) => {
    ctx.lineWidth = width; ctx.lineCap = "round";
    ctx.beginPath(); ctx.moveTo(a.x, a.y); ctx.lineTo(b.x, b.y); ctx.stroke();
  });
  const cut = inst.mask.slice();
  for (let p = 0; p < cut.length; p++) if (line[p]) cut[p] = 0;
  const comps = components(cut);
  if (comps.length < 2) { draw(); return flash("The line does not cut this instance in two: drag it right across."); }
  // the pixels under the line go back to the part next to them, so a cut loses no pixel
  const label = new Int32Array(W * H);
  comps.forEach((pix, j) => { for (const p of pix) label[p] = j + 1; });
  let todo = [];
  for (let p = 0; p < cut.length; p++) if (line[p] && inst.mask[p]) todo.push(p);
  for (let pass = 0; pass < 12 && todo.length; pass++) {
    const got = [];
    const rest = [];
    for (const p of todo) {
      const x = p % W, y = (p / W) | 0;
      let l = 0;
      for (let dy = -1; dy <= 1 && !l; dy++) {
        for (let dx = -1; dx <= 1 && !l; dx++) {
          const xx = x + dx, yy = y + dy;
          if (xx >= 0 && yy >= 0 && xx < W && yy < H) l = label[yy * W + xx];
        }
      }
      if (l) got.push([p, l]); else rest.push(p);
    }
    for (const [p, l] of got) label[p] = l;
    todo = rest;
  }
  const parts = comps.map(() => []);
  for (let p = 0; p < label.length; p++) if (label[p]) parts[label[p] - 1].push(p);
  pushUndo();
  const n = replaceByParts(id, parts);
  flash(`Cut into ${n} instances.`, "info");
}

// --- view: zoom, pan, drawing -----------------------------------------------------------------------
const canvas = $("view");
const ctx = canvas.getContext("2d");
const overlay = document.createElement("canvas");
let overlayData = null;
let composePending = false;

function toImage(ev) {
  const r = canvas.getBoundingClientRect();
  return { x: (ev.clientX - r.left - S.panX) / S.zoom, y: (ev.clientY - r.top - S.panY) / S.zoom };
}
function imageToClient(x, y) {
  const r = canvas.getBoundingClientRect();
  return { x: r.left + S.panX + x * S.zoom, y: r.top + S.panY + y * S.zoom };
}
function fit() {
  const r = canvas.getBoundingClientRect();
  if (!S.W || !r.width) return;
  S.zoom = Math.min(r.width / S.W, r.height / S.H) * 0.97;
  S.panX = (r.width - S.W * S.zoom) / 2;
  S.panY = (r.height - S.H * S.zoom) / 2;
  S.fitted = true;
  S.autoFit = true; // until the operator zooms or pans, a resized stage fits again
  draw();
}
function zoomAt(factor, cx, cy) {
  const z = Math.min(40, Math.max(0.1, S.zoom * factor));
  S.panX = cx - ((cx - S.panX) * z) / S.zoom;
  S.panY = cy - ((cy - S.panY) * z) / S.zoom;
  S.zoom = z;
  S.autoFit = false;
  draw();
}
let stageSize = null;
function resize() {
  const dpr = window.devicePixelRatio || 1;
  const r = canvas.getBoundingClientRect();
  canvas.width = Math.max(1, Math.round(r.width * dpr));
  canvas.height = Math.max(1, Math.round(r.height * dpr));
  if (stageSize && !S.autoFit) { // keep what is under the stage centre where it was
    S.panX += (r.width - stageSize.w) / 2;
    S.panY += (r.height - stageSize.h) / 2;
  }
  stageSize = { w: r.width, h: r.height };
  if (!S.fitted || S.autoFit) fit(); else draw();
}

function compose() {
  composePending = false;
  const { W, H } = S;
  if (!W) return;
  if (overlay.width !== W || overlay.height !== H || !overlayData) {
    overlay.width = W; overlay.height = H;
    overlayData = new ImageData(W, H);
  }
  const d = overlayData.data;
  d.fill(0);
  const a = Math.round(S.opacity * 255);
  const sel = new Set(S.selected);
  const order = S.instances.filter((i) => !sel.has(i.id)).concat(S.instances.filter((i) => sel.has(i.id)));
  for (const inst of order) {
    const [r, g, b] = colorOf(inst.id);
    const m = inst.mask;
    for (let p = 0; p < m.length; p++) {
      if (!m[p]) continue;
      const o = p * 4;
      d[o] = r; d[o + 1] = g; d[o + 2] = b; d[o + 3] = a;
    }
  }
  S.selected.forEach((id, k) => {
    const inst = byId(id);
    if (!inst) return;
    const m = inst.mask;
    const [r, g, b] = k === 0 ? [255, 255, 255] : [255, 210, 63];
    for (let y = 0; y < H; y++) {
      const row = y * W;
      for (let x = 0; x < W; x++) {
        const p = row + x;
        if (!m[p]) continue;
        if (x === 0 || y === 0 || x === W - 1 || y === H - 1 || !m[p - 1] || !m[p + 1] || !m[p - W] || !m[p + W]) {
          const o = p * 4;
          d[o] = r; d[o + 1] = g; d[o + 2] = b; d[o + 3] = 255;
        }
      }
    }
  });
  overlay.getContext("2d").putImageData(overlayData, 0, 0);
  draw();
}
function requestCompose() {
  if (composePending) return;
  composePending = true;
  requestAnimationFrame(compose);
}

function draw() {
  const dpr = window.devicePixelRatio || 1;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = "#08090c";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (!S.img || !S.W) return;
  ctx.setTransform(dpr * S.zoom, 0, 0, dpr * S.zoom, dpr * S.panX, dpr * S.panY);
  ctx.imageSmoothingEnabled = S.zoom < 2;
  ctx.drawImage(S.img, 0, 0, S.W, S.H);
  if (S.showMasks) ctx.drawImage(overlay, 0, 0);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  const sx = (x) => S.panX + x * S.zoom, sy = (y) => S.panY + y * S.zoom;
  // instance numbers (as on the set-of-mark images), so list and image are easy to match
  if (S.showMasks) {
    ctx.font = "600 12px system-ui, sans-serif";
    ctx.textAlign = "center"; ctx.textBaseline = "middle";
    for (const inst of S.instances) {
      const st = instStats(inst);
      if (!st.area) continue;
      const x = sx(st.lx + 0.5), y = sy(st.ly + 0.5), t = String(inst.id);
      const w = ctx.measureText(t).width + 8;
      ctx.fillStyle = "rgba(0,0,0,0.75)"; ctx.fillRect(x - w / 2, y - 9, w, 18);
      ctx.fillStyle = S.selected.includes(inst.id) ? "#ffd23f" : "#fff";
      ctx.fillText(t, x, y + 0.5);
    }
  }
  // tool previews
  if (S.poly.length) {
    ctx.strokeStyle = S.tool === "poly-sub" ? "#ff6b6b" : "#7CFFB2"; ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(sx(S.poly[0].x), sy(S.poly[0].y));
    for (const p of S.poly.slice(1)) ctx.lineTo(sx(p.x), sy(p.y));
    if (S.mouse) ctx.lineTo(sx(S.mouse.x), sy(S.mouse.y));
    ctx.stroke();
    ctx.fillStyle = "#fff";
    for (const p of S.poly) ctx.fillRect(sx(p.x) - 3, sy(p.y) - 3, 6, 6);
  }
  if (S.cut) {
    ctx.strokeStyle = "#ff6b6b"; ctx.lineWidth = 2; ctx.setLineDash([6, 4]);
    ctx.beginPath(); ctx.moveTo(sx(S.cut.a.x), sy(S.cut.a.y)); ctx.lineTo(sx(S.cut.b.x), sy(S.cut.b.y)); ctx.stroke();
    ctx.setLineDash([]);
  }
  if (S.mouse && (S.tool === "brush" || S.tool === "eraser")) {
    ctx.strokeStyle = S.tool === "brush" ? "#ffffff" : "#ff6b6b"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.arc(sx(S.mouse.x), sy(S.mouse.y), Math.max(2, (S.brush / 2) * S.zoom), 0, Math.PI * 2); ctx.stroke();
  }
  $("zoom-val").textContent = `${Math.round(S.zoom * 100)} %`;
}

// --- pointer input ------------------------------------------------------------------------------------
function pick(pt) {
  const x = Math.floor(pt.x), y = Math.floor(pt.y);
  if (x < 0 || y < 0 || x >= S.W || y >= S.H) return null;
  const p = y * S.W + x;
  const sel = new Set(S.selected);
  const order = S.instances.filter((i) => !sel.has(i.id)).concat(S.instances.filter((i) => sel.has(i.id)));
  for (let k = order.length - 1; k >= 0; k--) if (order[k].mask[p]) return order[k];
  return null;
}
canvas.addEventListener("contextmenu", (ev) => ev.preventDefault());
canvas.addEventListener("pointerdown", (ev) => {
  if (!S.W) return;
  canvas.focus();
  canvas.setPointerCapture(ev.pointerId);
  const pt = toImage(ev);
  if (ev.button === 1 || ev.button === 2 || S.space || S.tool === "pan") {
    S.panning = { x: ev.clientX, y: ev.clientY, px: S.panX, py: S.panY };
    return;
  }
  if (ev.button !== 0) return;
  if (S.tool === "select") {
    const hit = pick(pt);
    if (ev.shiftKey && hit) {
      S.selected = S.selected.includes(hit.id) ? S.selected.filter((i) => i !== hit.id) : S.selected.concat([hit.id]);
    } else {
      S.selected = hit ? [hit.id] : [];
    }
    changed();
  } else if (S.tool === "brush" || S.tool === "eraser") {
    let target = S.selected[0] === undefined ? null : S.selected[0];
    if (S.tool === "brush" && target === null) {
      target = newInstance().id; // one undo step: the new instance together with its first stroke
    } else {
      pushUndo();
    }
    S.stroke = { value: S.tool === "brush" ? 1 : 0, target, owned: new Map(), last: pt };
    stamp(pt.x, pt.y, S.stroke.value, target, S.stroke.owned);
    requestCompose();
  } else if (S.tool === "poly-add" || S.tool === "poly-sub") {
    const first = S.poly[0], last = S.poly[S.poly.length - 1];
    if (last && Math.hypot((pt.x - last.x) * S.zoom, (pt.y - last.y) * S.zoom) < 3) return; // a double-click
    if (first && S.poly.length >= 3 && Math.hypot((pt.x - first.x) * S.zoom, (pt.y - first.y) * S.zoom) < 8) {
      closePolygon(); return;
    }
    S.poly.push(pt);
    draw();
  } else if (S.tool === "cut") {
    S.cut = { a: pt, b: pt };
  }
});
canvas.addEventListener("pointermove", (ev) => {
  const pt = toImage(ev);
  S.mouse = pt;
  if (S.panning) {
    S.panX = S.panning.px + ev.clientX - S.panning.x;
    S.panY = S.panning.py + ev.clientY - S.panning.y;
    S.autoFit = false;
    draw();
  } else if (S.stroke) {
    strokeTo(pt);
  } else if (S.cut) {
    S.cut.b = pt; draw();
  } else {
    draw();
  }
  const x = Math.floor(pt.x), y = Math.floor(pt.y);
  const inside = x >= 0 && y >= 0 && x < S.W && y < S.H;
  const hit = inside ? pick(pt) : null;
  $("cursor-info").textContent = inside
    ? `x ${x}  y ${y}` + (hit ? `  ·  #${hit.id} ${hit.name || hit.cls}` : "")
    : "";
});
function endPointer() {
  if (S.panning) { S.panning = null; return; }
  if (S.stroke) {
    for (const inst of S.stroke.owned.values()) stats.delete(inst); // mutated in place during the stroke
    S.stroke = null;
    changed();
    return;
  }
  if (S.cut) {
    const { a, b } = S.cut;
    S.cut = null;
    if (Math.hypot(a.x - b.x, a.y - b.y) > 2) applyCut(a, b); else draw();
  }
}
canvas.addEventListener("pointerup", endPointer);
canvas.addEventListener("dblclick", () => {
  if ((S.tool === "poly-add" || S.tool === "poly-sub") && S.poly.length >= 3) closePolygon();
});
canvas.addEventListener("pointercancel", endPointer);
canvas.addEventListener("pointerleave", () => { S.mouse = null; if (!S.stroke) draw(); });
canvas.addEventListener("wheel", (ev) => {
  ev.preventDefault();
  const r = canvas.getBoundingClientRect();
  zoomAt(ev.deltaY < 0 ? 1.15 : 1 / 1.15, ev.clientX - r.left, ev.clientY - r.top);
}, { passive: false });

// --- keyboard -----------------------------------------------------------------------------------------
function typing(ev) {
  const t = ev.target;
  return t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA") &&
    !(t.type === "range" || t.type === "checkbox");
}
document.addEventListener("keydown", (ev) => {
  const ctrl = ev.ctrlKey || ev.metaKey;
  const k = ev.key;
  if (ctrl && (k === "s" || k === "S")) { ev.preventDefault(); save(); return; }
  if (typing(ev)) { if (k === "Escape") ev.target.blur(); return; }
  if (ctrl && (k === "z" || k === "Z")) { ev.preventDefault(); if (ev.shiftKey) redo(); else undo(); return; }
  if (ctrl && (k === "y" || k === "Y")) { ev.preventDefault(); redo(); return; }
  if (ctrl || ev.altKey) return;
  if (k === " ") { S.space = true; ev.preventDefault(); return; }
  if ((S.tool === "poly-add" || S.tool === "poly-sub") && S.poly.length) {
    if (k === "Enter") { ev.preventDefault(); closePolygon(); return; }
    if (k === "Escape") { S.poly = []; draw(); return; }
    if (k === "Backspace") { ev.preventDefault(); S.poly.pop(); draw(); return; }
  }
  const lower = k.length === 1 ? k.toLowerCase() : k;
  const actions = {
    "v": () => setTool("select"), "b": () => setTool("brush"), "e": () => setTool("eraser"),
    "p": () => setTool(ev.shiftKey ? "poly-sub" : "poly-add"), "k": () => setTool("cut"), "h": () => setTool("pan"),
    "[": () => setBrush(S.brush - Math.max(1, Math.round(S.brush * 0.15))),
    "]": () => setBrush(S.brush + Math.max(1, Math.round(S.brush * 0.15))),
    "n": () => { newInstance(); setTool("brush"); }, "m": mergeSelected, "s": splitSelected,
    "Delete": deleteSelected, "Backspace": deleteSelected,
    "c": () => { const i = byId(S.selected[0]); if (i) setClass(i.cls === "object" ? "robot_arm" : "object"); },
    "a": accept, "g": propagate, "q": () => { $("show-masks").checked = !S.showMasks; S.showMasks = !S.showMasks; draw(); },
    "f": fit, "+": () => zoomCenter(1.25), "=": () => zoomCenter(1.25), "-": () => zoomCenter(0.8),
    "ArrowLeft": () => go(S.frame - 1), "ArrowRight": () => go(S.frame + 1),
    "Escape": () => { S.selected = []; S.poly = []; S.cut = null; changed(); },
  };
  const act = actions[lower];
  if (act) { ev.preventDefault(); act(); }
});
document.addEventListener("keyup", (ev) => { if (ev.key === " ") S.space = false; });
function zoomCenter(f) { const r = canvas.getBoundingClientRect(); zoomAt(f, r.width / 2, r.height / 2); }

// --- UI sync ------------------------------------------------------------------------------------------
function setTool(t) {
  if (S.poly.length && t !== S.tool) S.poly = [];
  S.tool = t;
  for (const b of document.querySelectorAll("#tools button[data-tool]")) b.classList.toggle("on", b.dataset.tool === t);
  showHint(TOOL_HINTS[t]);
  canvas.style.cursor = t === "pan" ? "grab" : t === "select" ? "default" : "crosshair";
  draw();
}
let hintTimer = null;
function showHint(text) { // shown when the tool changes, then out of the way of the image
  const h = $("hint");
  h.textContent = text;
  h.classList.remove("faded");
  clearTimeout(hintTimer);
  hintTimer = setTimeout(() => h.classList.add("faded"), 5000);
}
function setBrush(v) {
  S.brush = Math.max(1, Math.min(120, Math.round(v)));
  $("brush-size").value = S.brush;
  $("brush-size-val").textContent = S.brush;
  draw();
}
// After any change of instances or selection: redraw, relist, update the status pill.
function changed() {
  requestCompose();
  renderList();
  renderSelected();
  renderStatus();
}
function renderList() {
  const ul = $("instances");
  ul.textContent = "";
  for (const inst of S.instances) {
    const li = document.createElement("li");
    const k = S.selected.indexOf(inst.id);
    if (k === 0) li.className = "sel"; else if (k > 0) li.className = "sel2";
    li.dataset.id = inst.id;
    const [r, g, b] = colorOf(inst.id);
    const st = instStats(inst);
    li.innerHTML = `<span class="swatch" style="background:rgb(${r},${g},${b})"></span>` +
      `<span class="iid">#${inst.id}</span><span class="iname"></span>` +
      `<span class="badge${inst.cls === "robot_arm" ? " robot" : ""}">${inst.cls}</span>` +
      `<span class="px">${st.area.toLocaleString()} px</span>`;
    const nm = li.querySelector(".iname");
    nm.textContent = inst.name || "(no name)";
    if (!inst.name) nm.classList.add("empty");
    li.addEventListener("click", (ev) => {
      if (ev.shiftKey) {
        S.selected = S.selected.includes(inst.id) ? S.selected.filter((i) => i !== inst.id) : S.selected.concat([inst.id]);
      } else {
        S.selected = [inst.id];
      }
      changed();
    });
    ul.appendChild(li);
  }
  $("instance-count").textContent = `(${S.instances.length})`;
  const names = new Set(S.instances.map((i) => i.name).filter(Boolean));
  $("names").innerHTML = "";
  for (const n of names) { const o = document.createElement("option"); o.value = n; $("names").appendChild(o); }
  $("undo").disabled = !S.undo.length;
  $("redo").disabled = !S.redo.length;
  $("merge").disabled = S.selected.length < 2;
  $("split").disabled = S.selected.length !== 1;
  $("delete").disabled = !S.selected.length;
}
function renderSelected() {
  const inst = byId(S.selected[0]);
  $("selected-none").classList.toggle("hidden", !!inst);
  $("selected-edit").classList.toggle("hidden", !inst);
  if (!inst) return;
  $("cls").value = inst.cls;
  if (document.activeElement !== $("name")) $("name").value = inst.name;
  $("name").disabled = S.selected.length !== 1;
  const extra = S.selected.length > 1 ? ` · ${S.selected.length - 1} more selected (Merge joins them into #${inst.id})` : "";
  $("selected-info").textContent = `#${inst.id} · ${instStats(inst).area.toLocaleString()} px${extra}`;
}
const SOURCE_TEXT = {
  correction: "saved correction", proposals: "recorded proposals", ground_truth: "sim ground truth",
  none: "no recorded masks",
};
function renderStatus() {
  const el = $("status");
  const dirty = isDirty();
  let txt = `r${S.baseRevision} · `;
  if (S.source === "correction") {
    txt += S.reviewed ? "reviewed ✓" : S.recordSource === "propagated" ? "propagated suggestion" : "edited, not reviewed";
  } else {
    txt += SOURCE_TEXT[S.source] || S.source;
  }
  if (dirty) txt += " · ● unsaved";
  el.textContent = txt;
  el.classList.toggle("dirty", dirty);
  el.classList.toggle("reviewed", !dirty && S.reviewed);
  $("save").disabled = !dirty || S.busy;
  $("accept").disabled = S.busy || (!dirty && S.reviewed);
  $("propagate").disabled = S.busy || dirty || !S.reviewed;
  $("propagate").title = dirty ? "Save or accept your edits first" : !S.reviewed
    ? "Accept this frame first: propagation carries an accepted frame forward" : "Carry this accepted frame forward (G)";
  $("reset").disabled = !S.recordedSources.length;
}

let bannerTimer = null;
function banner(text, kind = "warn", actions = []) {
  clearTimeout(bannerTimer);
  const b = $("banner");
  b.className = `banner ${kind === "warn" ? "" : kind}`.trim();
  $("banner-text").textContent = text;
  const box = $("banner-actions");
  box.textContent = "";
  for (const [label, fn, cls] of actions) {
    const btn = document.createElement("button");
    btn.textContent = label;
    if (cls) btn.className = cls;
    btn.addEventListener("click", fn);
    box.appendChild(btn);
  }
}
function hideBanner() { $("banner").classList.add("hidden"); }
function flash(text, kind = "warn") {
  banner(text, kind);
  bannerTimer = setTimeout(hideBanner, 4000);
}

// --- timeline -----------------------------------------------------------------------------------------
const tl = $("timeline");
function frameStatus(i) {
  const v = S.epInfo && S.epInfo.views[S.view];
  return v ? v.frames[String(i)] : undefined;
}
function drawTimeline() {
  const dpr = window.devicePixelRatio || 1;
  const r = tl.getBoundingClientRect();
  tl.width = Math.max(1, Math.round(r.width * dpr));
  tl.height = Math.max(1, Math.round(r.height * dpr));
  const c = tl.getContext("2d");
  c.setTransform(dpr, 0, 0, dpr, 0, 0);
  c.fillStyle = "#0c0e12"; c.fillRect(0, 0, r.width, r.height);
  const n = S.nframes;
  if (!n) return;
  const w = r.width / n;
  let reviewed = 0, edited = 0, suggested = 0;
  for (let i = 0; i < n; i++) {
    const st = frameStatus(i);
    let col = "#3a404c";
    if (st) {
      if (st.reviewed) { col = "#2ea764"; reviewed++; }
      else if (st.source === "propagated") { col = "#d29922"; suggested++; }
      else { col = "#58a6ff"; edited++; }
    }
    c.fillStyle = col;
    c.fillRect(i * w + (w > 3 ? 0.5 : 0), 4, Math.max(1, w - (w > 3 ? 1 : 0)), r.height - 8);
  }
  c.strokeStyle = "#fff"; c.lineWidth = 2;
  c.strokeRect(S.frame * w + 1, 1, Math.max(2, w - 2), r.height - 2);
  $("timeline-counts").textContent =
    `${S.view}: ${reviewed} / ${n} reviewed · ${edited} edited · ${suggested} suggested`;
}
tl.addEventListener("click", (ev) => {
  const r = tl.getBoundingClientRect();
  if (!S.nframes) return;
  go(Math.min(S.nframes - 1, Math.max(0, Math.floor(((ev.clientX - r.left) / r.width) * S.nframes))));
});
tl.addEventListener("mousemove", (ev) => {
  const r = tl.getBoundingClientRect();
  if (!S.nframes) return;
  const i = Math.min(S.nframes - 1, Math.max(0, Math.floor(((ev.clientX - r.left) / r.width) * S.nframes)));
  const st = frameStatus(i);
  tl.title = `frame ${i}` + (st ? ` · r${st.revision} · ${st.reviewed ? "reviewed" : st.source}` : " · recorded masks");
});

// --- loading and saving -------------------------------------------------------------------------------
function loadImage(src) {
  return new Promise((resolve, reject) => {
    const im = new Image();
    im.onload = () => resolve(im);
    im.onerror = () => reject(new Error(`could not load the image ${src}`));
    im.src = src;
  });
}
function confirmDiscard() {
  return !isDirty() || window.confirm("This frame has unsaved edits. Discard them?");
}
async function refreshEpisode() {
  S.epInfo = await api(`/api/annotate/episodes/${encodeURIComponent(S.episode)}`);
  S.nframes = S.epInfo.frames;
  $("nframes").textContent = `/ ${Math.max(0, S.nframes - 1)}`;
  $("frame").max = Math.max(0, S.nframes - 1);
  for (const b of document.querySelectorAll("#views button")) b.disabled = !S.epInfo.views[b.dataset.view];
  drawTimeline();
}
function applyFrame(data) {
  S.W = data.width; S.H = data.height;
  S.instances = data.instances.map((i) => ({ id: i.id, cls: i.class, name: i.name, mask: decodeRle(i.rle, S.W, S.H) }));
  S.savedRef = S.instances.slice();
  S.baseRevision = data.revision;
  S.reviewed = data.reviewed;
  S.source = data.source;
  S.recordSource = data.record_source;
  S.recordedSources = data.recorded_sources || [];
  S.undo = []; S.redo = [];
  S.selected = S.selected.filter((id) => S.instances.some((i) => i.id === id));
}
async function loadFrame(frame, view, { keepSelection = false } = {}) {
  const token = ++S.loadToken;
  S.frame = frame; S.view = view;
  $("frame").value = frame;
  for (const b of document.querySelectorAll("#views button")) b.classList.toggle("on", b.dataset.view === view);
  const url = new URL(window.location);
  url.searchParams.set("episode", S.episode); url.searchParams.set("view", view); url.searchParams.set("frame", frame);
  history.replaceState(null, "", url);
  document.body.dataset.loaded = "";
  try {
    const [img, data] = await Promise.all([loadImage(`${framePath()}/image`), api(framePath())]);
    if (token !== S.loadToken) return;
    const sizeChanged = data.width !== S.W || data.height !== S.H;
    S.img = img;
    if (!keepSelection) S.selected = [];
    applyFrame(data);
    S.poly = []; S.cut = null; S.stroke = null;
    if (sizeChanged || !S.fitted) fit();
    hideBanner();
    changed();
    drawTimeline();
    document.body.dataset.loaded = `${S.episode}/${view}/${frame}/r${S.baseRevision}`;
  } catch (e) {
    banner(`Could not load frame ${frame}: ${e.message}`, "error");
  }
}
async function go(frame, view = S.view) {
  if (!S.episode || frame < 0 || frame >= S.nframes) return;
  if ((frame !== S.frame || view !== S.view) && !confirmDiscard()) { $("frame").value = S.frame; return; }
  await loadFrame(frame, view, { keepSelection: view === S.view });
}
function body(reviewed) {
  return {
    base_revision: S.baseRevision,
    instances: S.instances.map((i) => ({ id: i.id, class: i.cls, name: i.name, rle: encodeRle(i.mask, S.W, S.H) })),
    ...(reviewed === undefined ? {} : { reviewed }),
  };
}
async function send(kind) {
  if (S.busy) return;
  S.busy = true; renderStatus();
  const before = S.instances.slice();
  const path = kind === "accept" ? `${framePath()}/accept` : framePath();
  let saved = false;
  try {
    const data = await api(path, { method: kind === "accept" ? "POST" : "PUT", body: body(kind === "accept" ? true : undefined) });
    // the saved masks are exactly ours: keep the objects (and the undo history), move the baseline
    S.baseRevision = data.revision; S.reviewed = data.reviewed; S.source = data.source; S.recordSource = data.record_source;
    S.savedRef = before;
    saved = true;
    delete document.body.dataset.conflict;
    flash(kind === "accept" ? `Frame ${S.frame} accepted (revision ${data.revision}).` : `Saved revision ${data.revision}.`, "info");
    await refreshEpisode();
  } catch (e) {
    if (e.status === 409) showConflict(e.detail || {}, kind);
    else banner(`Not saved: ${e.message}`, "error");
  } finally {
    S.busy = false;
    renderStatus();
    if (saved) document.body.dataset.loaded = `${S.episode}/${S.view}/${S.frame}/r${S.baseRevision}`;
  }
}
function showConflict(detail, kind) {
  const theirs = detail.current_revision, mine = detail.base_revision;
  banner(
    `Not saved: this frame was saved from another tab or by someone else (it is now at revision ${theirs}; ` +
    `your edits started from revision ${mine}). Your edits are still here, nothing was lost.`,
    "warn",
    [
      [`Save mine over revision ${theirs}`, () => { S.baseRevision = theirs; hideBanner(); send(kind); }, "primary"],
      ["Discard mine, load theirs", () => { S.savedRef = S.instances.slice(); loadFrame(S.frame, S.view); }, ""],
    ],
  );
  document.body.dataset.conflict = String(theirs);
}
function save() { if (isDirty()) send("save"); }
function accept() { send("accept"); }
async function propagate() {
  if ($("propagate").disabled) return flash($("propagate").title);
  const n = Math.max(1, parseInt($("propagate-n").value, 10) || 10);
  S.busy = true; renderStatus();
  try {
    const r = await api(`${framePath()}/propagate`, { method: "POST", body: { n } });
    await refreshEpisode();
    const span = r.frames.length ? `frames ${r.frames[0]}–${r.frames[r.frames.length - 1]}` : "no frame";
    banner(`Propagated to ${span} as unreviewed suggestions (amber on the timeline). ${r.reason}.`, "info");
    bannerTimer = setTimeout(hideBanner, 8000);
  } catch (e) {
    banner(`Propagation failed: ${e.message}`, "error");
  } finally {
    S.busy = false; renderStatus();
  }
}
async function resetToRecorded() {
  const src = S.recordedSources[0];
  if (!src) return;
  try {
    const data = await api(`${framePath()}?source=${src}`);
    pushUndo();
    S.instances = data.instances.map((i) => ({ id: i.id, cls: i.class, name: i.name, mask: decodeRle(i.rle, S.W, S.H) }));
    S.selected = [];
    changed();
    flash(`Loaded the ${SOURCE_TEXT[src]}; Save to keep them (Ctrl+Z undoes).`, "info");
  } catch (e) {
    banner(`Could not load the recorded masks: ${e.message}`, "error");
  }
}

// --- export -------------------------------------------------------------------------------------------
async function startExport() {
  const req = {
    format: $("ex-format").value, classes: $("ex-classes").value,
    val_fraction: parseFloat($("ex-val").value) || 0, every_n: Math.max(1, parseInt($("ex-every").value, 10) || 1),
    reviewed_only: $("ex-reviewed").checked,
  };
  const name = $("ex-name").value.trim();
  if (name) req.name = name;
  if (isDirty()) flash("Note: this frame's unsaved edits are not in the export. Save first to include them.");
  $("export").disabled = true;
  $("export-progress").classList.remove("hidden");
  $("export-status").textContent = "starting…";
  try {
    let job = await api("/api/annotate/export", { method: "POST", body: req });
    while (job.state === "running") {
      const pct = job.total ? Math.round((100 * job.done) / job.total) : 0;
      $("export-progress").firstElementChild.style.width = `${pct}%`;
      $("export-status").textContent = `exporting… ${job.done} / ${job.total || "?"} frame-views`;
      await new Promise((r) => setTimeout(r, 400));
      job = await api(`/api/annotate/export/${job.job}`);
    }
    if (job.state === "done") {
      const rep = job.report;
      $("export-progress").firstElementChild.style.width = "100%";
      const tr = rep.splits.train, va = rep.splits.val;
      $("export-status").textContent =
        `Done: ${tr.images} train + ${va.images} val images (${rep.corrected_images} with corrections) → ${job.out}`;
      document.body.dataset.exported = job.out;
    } else {
      $("export-status").textContent = `Export failed: ${job.error}`;
    }
  } catch (e) {
    $("export-status").textContent = `Export failed: ${e.message}`;
  } finally {
    $("export").disabled = false;
  }
}

// --- wiring -------------------------------------------------------------------------------------------
for (const b of document.querySelectorAll("#tools button[data-tool]")) b.addEventListener("click", () => setTool(b.dataset.tool));
for (const b of document.querySelectorAll("#views button")) b.addEventListener("click", () => go(S.frame, b.dataset.view));
$("prev").addEventListener("click", () => go(S.frame - 1));
$("next").addEventListener("click", () => go(S.frame + 1));
$("frame").addEventListener("change", () => go(Math.min(S.nframes - 1, Math.max(0, parseInt($("frame").value, 10) || 0))));
$("brush-size").addEventListener("input", () => setBrush(parseInt($("brush-size").value, 10)));
$("opacity").addEventListener("input", () => {
  S.opacity = parseInt($("opacity").value, 10) / 100;
  $("opacity-val").textContent = $("opacity").value;
  requestCompose();
});
$("exclusive").addEventListener("change", () => { S.exclusive = $("exclusive").checked; });
$("show-masks").addEventListener("change", () => { S.showMasks = $("show-masks").checked; draw(); });
$("zoom-in").addEventListener("click", () => zoomCenter(1.25));
$("zoom-out").addEventListener("click", () => zoomCenter(0.8));
$("zoom-fit").addEventListener("click", fit);
$("new").addEventListener("click", () => { newInstance(); setTool("brush"); });
$("merge").addEventListener("click", mergeSelected);
$("split").addEventListener("click", splitSelected);
$("delete").addEventListener("click", deleteSelected);
$("undo").addEventListener("click", undo);
$("redo").addEventListener("click", redo);
$("reset").addEventListener("click", resetToRecorded);
$("cls").addEventListener("change", () => { setClass($("cls").value); $("cls").blur(); }); // shortcuts keep working
$("name").addEventListener("change", () => setName($("name").value.trim()));
$("name").addEventListener("keydown", (ev) => { if (ev.key === "Enter") { ev.target.blur(); } });
$("save").addEventListener("click", save);
$("accept").addEventListener("click", accept);
$("propagate").addEventListener("click", propagate);
$("banner-close").addEventListener("click", hideBanner);
$("export").addEventListener("click", startExport);
$("episode").addEventListener("change", async () => {
  if (!confirmDiscard()) { $("episode").value = S.episode; return; }
  S.episode = $("episode").value;
  S.savedRef = S.instances.slice();
  await refreshEpisode();
  await loadFrame(0, S.epInfo.views[S.view] ? S.view : Object.keys(S.epInfo.views)[0] || "base");
});
window.addEventListener("resize", resize);
new ResizeObserver(() => resize()).observe($("stage"));
new ResizeObserver(() => drawTimeline()).observe($("timeline-wrap"));
// a clicked button keeps no focus, so Space (pan) and the letter shortcuts never re-press it
document.addEventListener("click", (ev) => { const b = ev.target.closest && ev.target.closest("button"); if (b) b.blur(); });
window.addEventListener("beforeunload", (ev) => { if (isDirty()) { ev.preventDefault(); ev.returnValue = ""; } });

async function init() {
  setTool("select");
  setBrush(S.brush);
  resize();
  try {
    const data = await api("/api/annotate/episodes");
    S.episodes = data.episodes;
    const sel = $("episode");
    sel.textContent = "";
    for (const e of S.episodes) {
      const o = document.createElement("option");
      const rev = e.reviewed.base + e.reviewed.wrist;
      o.value = e.name;
      o.textContent = `${e.name} · ${e.frames} frames${e.scenario ? ` · ${e.scenario}` : ""}${rev ? ` · ${rev} reviewed` : ""}`;
      sel.appendChild(o);
    }
    if (!S.episodes.length) {
      banner(`No episodes in ${data.dir}. Record some (obeyed sim demo --record DIR) and reload.`, "error");
      $("status").textContent = "no episodes";
      return;
    }
    const q = new URLSearchParams(window.location.search);
    const want = q.get("episode");
    S.episode = S.episodes.some((e) => e.name === want) ? want : S.episodes[0].name;
    sel.value = S.episode;
    await refreshEpisode();
    const view = q.get("view") && S.epInfo.views[q.get("view")] ? q.get("view") : (S.epInfo.views.base ? "base" : "wrist");
    const frame = Math.min(S.nframes - 1, Math.max(0, parseInt(q.get("frame") || "0", 10) || 0));
    await loadFrame(frame, view);
  } catch (e) {
    banner(`Could not reach the studio: ${e.message}`, "error");
  }
}

// For scripts and the browser tests: the state, and image pixel -> page coordinates.
window.annotate = { state: S, imageToClient, isDirty, encodeRle, decodeRle };
init();
