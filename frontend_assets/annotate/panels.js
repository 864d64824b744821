// Everything beside the image: the toolbar state, the instance list, the selected-instance editor, the
// status pill, the banner and the timeline. Each render reads the state; none changes it.
import { byId, colorOf, instStats, isDirty, select } from "./doc.js";
import { $, S } from "./state.js";
import { TOOLS } from "./tools.js";
import { canvas, draw } from "./viewport.js";

// --- toolbar ----------------------------------------------------------------------------------------
let hintTimer = null;
function showHint(text) { // shown when the tool changes, then out of the way of the image
  const h = $("hint");
  h.textContent = text;
  h.classList.remove("faded");
  clearTimeout(hintTimer);
  hintTimer = setTimeout(() => h.classList.add("faded"), 5000);
}
export function setTool(t) {
  if (S.poly.length && t !== S.tool) S.poly = [];
  S.tool = t;
  for (const b of document.querySelectorAll("#tools button[data-tool]")) b.classList.toggle("on", b.dataset.tool === t);
  showHint(TOOLS[t].hint);
  canvas.style.cursor = TOOLS[t].cursor;
  draw();
}
export function setBrush(v) {
  S.brush = Math.max(1, Math.min(120, Math.round(v)));
  $("brush-size").value = S.brush;
  $("brush-size-val").textContent = S.brush;
  draw();
}

// --- instances --------------------------------------------------------------------------------------
function listItem(inst) {
  const li = document.createElement("li");
  const k = S.selected.indexOf(inst.id);
  if (k === 0) li.className = "sel"; else if (k > 0) li.className = "sel2";
  li.dataset.id = inst.id;
  const [r, g, b] = colorOf(inst.id);
  li.innerHTML = `<span class="swatch" style="background:rgb(${r},${g},${b})"></span>` +
    `<span class="iid">#${inst.id}</span><span class="iname"></span>` +
    `<span class="badge${inst.cls === "robot_arm" ? " robot" : ""}">${inst.cls}</span>` +
    `<span class="px">${instStats(inst).area.toLocaleString()} px</span>`;
  const nm = li.querySelector(".iname");
  nm.textContent = inst.name || "(no name)";
  if (!inst.name) nm.classList.add("empty");
  li.addEventListener("click", (ev) => select(inst.id, { add: ev.shiftKey }));
  return li;
}
export function renderList() {
  const ul = $("instances");
  ul.textContent = "";
  for (const inst of S.instances) ul.appendChild(listItem(inst));
  $("instance-count").textContent = `(${S.instances.length})`;
  $("names").innerHTML = "";
  for (const n of new Set(S.instances.map((i) => i.name).filter(Boolean))) {
    const o = document.createElement("option"); o.value = n; $("names").appendChild(o);
  }
  $("undo").disabled = !S.history.canUndo;
  $("redo").disabled = !S.history.canRedo;
  $("merge").disabled = S.selected.length < 2;
  $("split").disabled = S.selected.length !== 1;
  $("delete").disabled = !S.selected.length;
}
export function renderSelected() {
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

// --- status -----------------------------------------------------------------------------------------
export const SOURCE_TEXT = {
  correction: "saved correction", proposals: "recorded proposals", ground_truth: "sim ground truth",
  none: "no recorded masks",
};
export function renderStatus() {
  const el = $("status");
  const dirty = isDirty();
  let txt = `r${S.baseRevision} · `;
  if (S.source === "correction") {
    txt += S.reviewed ? "reviewed ✓" : S.recordSource === "propagated" ? "propagated suggestion"
      : S.recordSource === "suggested" ? "segmenter suggestion" : "edited, not reviewed";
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

// --- banner -----------------------------------------------------------------------------------------
let bannerTimer = null;
export function banner(text, kind = "warn", actions = []) {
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
export function hideBanner() { $("banner").classList.add("hidden"); }
// A banner that hides itself after `ms`.
export function flash(text, kind = "warn", ms = 4000) {
  banner(text, kind);
  bannerTimer = setTimeout(hideBanner, ms);
}

// --- timeline ---------------------------------------------------------------------------------------
const tl = $("timeline");
function frameStatus(i) {
  const v = S.epInfo && S.epInfo.views[S.view];
  return v ? v.frames[String(i)] : undefined;
}
export function drawTimeline() {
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
      else if (st.source === "propagated" || st.source === "suggested") { col = "#d29922"; suggested++; }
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
// Timeline clicks go to `go(frame)`; hovering names the frame's state.
export function installTimeline(go) {
  const frameAt = (ev) => {
    const r = tl.getBoundingClientRect();
    return Math.min(S.nframes - 1, Math.max(0, Math.floor(((ev.clientX - r.left) / r.width) * S.nframes)));
  };
  tl.addEventListener("click", (ev) => { if (S.nframes) go(frameAt(ev)); });
  tl.addEventListener("mousemove", (ev) => {
    if (!S.nframes) return;
    const i = frameAt(ev);
    const st = frameStatus(i);
    tl.title = `frame ${i}` + (st ? ` · r${st.revision} · ${st.reviewed ? "reviewed" : st.source}` : " · recorded masks");
  });
}
