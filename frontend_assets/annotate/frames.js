// Loading a frame, saving it (with the revision it started from, so a stale save gets a 409 and loses
// nothing), accepting, propagating, and going back to the recorded masks.
import { api, framePath } from "./api.js";
import { fromServer, isDirty, pushUndo, toServer } from "./doc.js";
import { banner, drawTimeline, flash, hideBanner, renderStatus, SOURCE_TEXT } from "./panels.js";
import { $, S, hooks } from "./state.js";
import { fit } from "./viewport.js";

function loadImage(src) {
  return new Promise((resolve, reject) => {
    const im = new Image();
    im.onload = () => resolve(im);
    im.onerror = () => reject(new Error(`could not load the image ${src}`));
    im.src = src;
  });
}
export function confirmDiscard() {
  return !isDirty() || window.confirm("This frame has unsaved edits. Discard them?");
}
const markLoaded = () => { document.body.dataset.loaded = `${S.episode}/${S.view}/${S.frame}/r${S.baseRevision}`; };

export async function refreshEpisode() {
  S.epInfo = await api(`/api/annotate/episodes/${encodeURIComponent(S.episode)}`);
  S.nframes = S.epInfo.frames;
  $("nframes").textContent = `/ ${Math.max(0, S.nframes - 1)}`;
  $("frame").max = Math.max(0, S.nframes - 1);
  for (const b of document.querySelectorAll("#views button")) b.disabled = !S.epInfo.views[b.dataset.view];
  drawTimeline();
}
function applyFrame(data) {
  S.W = data.width; S.H = data.height;
  S.instances = fromServer(data.instances);
  S.savedRef = S.instances.slice();
  S.baseRevision = data.revision;
  S.reviewed = data.reviewed;
  S.source = data.source;
  S.recordSource = data.record_source;
  S.recordedSources = data.recorded_sources || [];
  S.history.clear();
  S.selected = S.selected.filter((id) => S.instances.some((i) => i.id === id));
}
function showLocation(frame, view) {
  $("frame").value = frame;
  for (const b of document.querySelectorAll("#views button")) b.classList.toggle("on", b.dataset.view === view);
  const url = new URL(window.location);
  url.searchParams.set("episode", S.episode); url.searchParams.set("view", view); url.searchParams.set("frame", frame);
  history.replaceState(null, "", url);
}
export async function loadFrame(frame, view, { keepSelection = false } = {}) {
  const token = ++S.loadToken;
  S.frame = frame; S.view = view;
  showLocation(frame, view);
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
    hooks.changed();
    drawTimeline();
    markLoaded();
  } catch (e) {
    banner(`Could not load frame ${frame}: ${e.message}`, "error");
  }
}
export async function go(frame, view = S.view) {
  if (!S.episode || frame < 0 || frame >= S.nframes) return;
  if ((frame !== S.frame || view !== S.view) && !confirmDiscard()) { $("frame").value = S.frame; return; }
  await loadFrame(frame, view, { keepSelection: view === S.view });
}

// --- saving -----------------------------------------------------------------------------------------
async function send(kind) {
  if (S.busy) return;
  S.busy = true; renderStatus();
  const before = S.instances.slice();
  const accepting = kind === "accept";
  const body = { base_revision: S.baseRevision, instances: toServer(), ...(accepting ? { reviewed: true } : {}) };
  let saved = false;
  try {
    const data = await api(accepting ? `${framePath()}/accept` : framePath(), { method: accepting ? "POST" : "PUT", body });
    // the saved masks are exactly ours: keep the objects (and the undo history), move the baseline
    S.baseRevision = data.revision; S.reviewed = data.reviewed; S.source = data.source; S.recordSource = data.record_source;
    S.savedRef = before;
    saved = true;
    delete document.body.dataset.conflict;
    flash(accepting ? `Frame ${S.frame} accepted (revision ${data.revision}).` : `Saved revision ${data.revision}.`, "info");
    await refreshEpisode();
  } catch (e) {
    if (e.status === 409) showConflict(e.detail || {}, kind);
    else banner(`Not saved: ${e.message}`, "error");
  } finally {
    S.busy = false;
    renderStatus();
    if (saved) markLoaded();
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
export function save() { if (isDirty()) send("save"); }
export function accept() { send("accept"); }

export async function propagate() {
  if ($("propagate").disabled) return flash($("propagate").title);
  const n = Math.max(1, parseInt($("propagate-n").value, 10) || 10);
  S.busy = true; renderStatus();
  try {
    const r = await api(`${framePath()}/propagate`, { method: "POST", body: { n } });
    await refreshEpisode();
    const span = r.frames.length ? `frames ${r.frames[0]}–${r.frames[r.frames.length - 1]}` : "no frame";
    flash(`Propagated to ${span} as unreviewed suggestions (amber on the timeline). ${r.reason}.`, "info", 8000);
  } catch (e) {
    banner(`Propagation failed: ${e.message}`, "error");
  } finally {
    S.busy = false; renderStatus();
  }
}
export async function resetToRecorded() {
  const src = S.recordedSources[0];
  if (!src) return;
  try {
    const data = await api(`${framePath()}?source=${src}`);
    pushUndo();
    S.instances = fromServer(data.instances);
    S.selected = [];
    hooks.changed();
    flash(`Loaded the ${SOURCE_TEXT[src]}; Save to keep them (Ctrl+Z undoes).`, "info");
  } catch (e) {
    banner(`Could not load the recorded masks: ${e.message}`, "error");
  }
}
