// The image view: zoom and pan, the mask overlay (composed once per change, drawn every frame), instance
// numbers, the active tool's preview, and pointer input handed to the tools.
import { byId, colorOf, drawOrder, instStats, pick } from "./doc.js";
import { $, S } from "./state.js";
import { TOOLS } from "./tools.js";

export const canvas = $("view");
const ctx = canvas.getContext("2d");
const overlay = document.createElement("canvas");
let overlayData = null;
let composePending = false;
let stageSize = null;

export function toImage(ev) {
  const r = canvas.getBoundingClientRect();
  return { x: (ev.clientX - r.left - S.panX) / S.zoom, y: (ev.clientY - r.top - S.panY) / S.zoom };
}
export function imageToClient(x, y) {
  const r = canvas.getBoundingClientRect();
  return { x: r.left + S.panX + x * S.zoom, y: r.top + S.panY + y * S.zoom };
}
export function fit() {
  const r = canvas.getBoundingClientRect();
  if (!S.W || !r.width) return;
  S.zoom = Math.min(r.width / S.W, r.height / S.H) * 0.97;
  S.panX = (r.width - S.W * S.zoom) / 2;
  S.panY = (r.height - S.H * S.zoom) / 2;
  S.fitted = true;
  S.autoFit = true; // until the operator zooms or pans, a resized stage fits again
  draw();
}
export function zoomAt(factor, cx, cy) {
  const z = Math.min(40, Math.max(0.1, S.zoom * factor));
  S.panX = cx - ((cx - S.panX) * z) / S.zoom;
  S.panY = cy - ((cy - S.panY) * z) / S.zoom;
  S.zoom = z;
  S.autoFit = false;
  draw();
}
export function zoomCenter(f) { const r = canvas.getBoundingClientRect(); zoomAt(f, r.width / 2, r.height / 2); }
export function resize() {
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

// --- the overlay ------------------------------------------------------------------------------------
function paintMasks(d, a) {
  for (const inst of drawOrder()) {
    const [r, g, b] = colorOf(inst.id);
    const m = inst.mask;
    for (let p = 0; p < m.length; p++) {
      if (!m[p]) continue;
      const o = p * 4;
      d[o] = r; d[o + 1] = g; d[o + 2] = b; d[o + 3] = a;
    }
  }
}
function paintOutlines(d) {
  const { W, H } = S;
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
}
function compose() {
  composePending = false;
  const { W, H } = S;
  if (!W) return;
  if (overlay.width !== W || overlay.height !== H || !overlayData) {
    overlay.width = W; overlay.height = H;
    overlayData = new ImageData(W, H);
  }
  overlayData.data.fill(0);
  paintMasks(overlayData.data, Math.round(S.opacity * 255));
  paintOutlines(overlayData.data);
  overlay.getContext("2d").putImageData(overlayData, 0, 0);
  draw();
}
export function requestCompose() {
  if (composePending) return;
  composePending = true;
  requestAnimationFrame(compose);
}

// --- drawing ----------------------------------------------------------------------------------------
function drawNumbers(sx, sy) { // instance numbers (as on the set-of-mark images), so list and image match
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
export function draw() {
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
  if (S.showMasks) drawNumbers(sx, sy);
  const tool = TOOLS[S.tool];
  if (tool.preview) tool.preview(ctx, sx, sy);
  $("zoom-val").textContent = `${Math.round(S.zoom * 100)} %`;
}

// --- pointer input: panning here, everything else to the active tool ---------------------------------
function showCursorInfo(pt) {
  const x = Math.floor(pt.x), y = Math.floor(pt.y);
  const inside = x >= 0 && y >= 0 && x < S.W && y < S.H;
  const hit = inside ? pick(pt) : null;
  $("cursor-info").textContent = inside ? `x ${x}  y ${y}` + (hit ? `  ·  #${hit.id} ${hit.name || hit.cls}` : "") : "";
}
function onDown(ev) {
  if (!S.W) return;
  canvas.focus();
  canvas.setPointerCapture(ev.pointerId);
  if (ev.button === 1 || ev.button === 2 || S.space || S.tool === "pan") {
    S.panning = { x: ev.clientX, y: ev.clientY, px: S.panX, py: S.panY };
    return;
  }
  const tool = TOOLS[S.tool];
  if (ev.button === 0 && tool.down) tool.down(ev, toImage(ev));
}
function onMove(ev) {
  const pt = toImage(ev);
  S.mouse = pt;
  const tool = TOOLS[S.tool];
  if (S.panning) {
    S.panX = S.panning.px + ev.clientX - S.panning.x;
    S.panY = S.panning.py + ev.clientY - S.panning.y;
    S.autoFit = false;
    draw();
  } else if (!(tool.move && tool.move(ev, pt))) {
    draw();
  }
  showCursorInfo(pt);
}
function onUp() {
  if (S.panning) { S.panning = null; return; }
  const tool = TOOLS[S.tool];
  if (tool.up) tool.up();
}
export function installPointer() {
  canvas.addEventListener("contextmenu", (ev) => ev.preventDefault());
  canvas.addEventListener("pointerdown", onDown);
  canvas.addEventListener("pointermove", onMove);
  canvas.addEventListener("pointerup", onUp);
  canvas.addEventListener("pointercancel", onUp);
  canvas.addEventListener("dblclick", () => { const t = TOOLS[S.tool]; if (t.dblclick) t.dblclick(); });
  canvas.addEventListener("pointerleave", () => { S.mouse = null; if (!S.stroke) draw(); });
  canvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const r = canvas.getBoundingClientRect();
    zoomAt(ev.deltaY < 0 ? 1.15 : 1 / 1.15, ev.clientX - r.left, ev.clientY - r.top);
  }, { passive: false });
}
