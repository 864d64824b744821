// Mask correction page (OBEYED Studio). Plain ES modules + canvas, no build step, nothing fetched from
// outside. Modules, bottom up: rle / raster / history (pure) -> state -> doc (the edits) -> tool-* ->
// tools -> viewport -> panels -> frames / exporter / keys -> main (this file: wiring and start-up).
import { api } from "./api.js";
import * as doc from "./doc.js";
import { startExport } from "./exporter.js";
import { accept, confirmDiscard, go, loadFrame, propagate, refreshEpisode, resetToRecorded, save } from "./frames.js";
import { installKeys } from "./keys.js";
import { banner, drawTimeline, flash, hideBanner, installTimeline, renderList, renderSelected, renderStatus,
  setBrush, setTool } from "./panels.js";
import { decodeRle, encodeRle } from "./rle.js";
import { $, S, hooks } from "./state.js";
import { renderSuggest, showEpisodeSegmenter, suggest } from "./suggest-ui.js";
import { draw, fit, imageToClient, installPointer, requestCompose, resize, zoomCenter } from "./viewport.js";

// After any change of instances or selection: redraw, relist, update the status pill.
hooks.changed = () => { requestCompose(); renderList(); renderSelected(); renderStatus(); renderSuggest(); };
hooks.flash = (text, kind) => flash(text, kind);
hooks.draw = draw;
hooks.compose = requestCompose;

const toggleMasks = () => { S.showMasks = !S.showMasks; $("show-masks").checked = S.showMasks; draw(); };
const actions = {
  save, accept, propagate, undo: doc.undo, redo: doc.redo,
  toolSelect: () => setTool("select"), toolBrush: () => setTool("brush"), toolEraser: () => setTool("eraser"),
  toolPolygon: (ev) => setTool(ev && ev.shiftKey ? "poly-sub" : "poly-add"), toolCut: () => setTool("cut"),
  toolPan: () => setTool("pan"),
  brushSmaller: () => setBrush(S.brush - Math.max(1, Math.round(S.brush * 0.15))),
  brushLarger: () => setBrush(S.brush + Math.max(1, Math.round(S.brush * 0.15))),
  newInstance: () => { doc.newInstance(); setTool("brush"); }, merge: doc.mergeSelected, split: doc.splitSelected,
  delete: doc.deleteSelected, toggleClass: doc.toggleClass, toggleMasks, fit,
  zoomIn: () => zoomCenter(1.25), zoomOut: () => zoomCenter(0.8),
  prevFrame: () => go(S.frame - 1), nextFrame: () => go(S.frame + 1),
  clear: () => { S.selected = []; S.poly = []; S.cut = null; hooks.changed(); },
};

function wireControls() {
  const on = (id, ev, fn) => $(id).addEventListener(ev, fn);
  for (const b of document.querySelectorAll("#tools button[data-tool]")) b.addEventListener("click", () => setTool(b.dataset.tool));
  for (const b of document.querySelectorAll("#views button")) b.addEventListener("click", () => go(S.frame, b.dataset.view));
  on("prev", "click", actions.prevFrame);
  on("next", "click", actions.nextFrame);
  on("frame", "change", () => go(Math.min(S.nframes - 1, Math.max(0, parseInt($("frame").value, 10) || 0))));
  on("brush-size", "input", () => setBrush(parseInt($("brush-size").value, 10)));
  on("opacity", "input", () => {
    S.opacity = parseInt($("opacity").value, 10) / 100;
    $("opacity-val").textContent = $("opacity").value;
    requestCompose();
  });
  on("exclusive", "change", () => { S.exclusive = $("exclusive").checked; });
  on("show-masks", "change", () => { S.showMasks = $("show-masks").checked; draw(); });
  on("zoom-in", "click", actions.zoomIn);
  on("zoom-out", "click", actions.zoomOut);
  on("zoom-fit", "click", fit);
  on("new", "click", actions.newInstance);
  on("merge", "click", doc.mergeSelected);
  on("split", "click", doc.splitSelected);
  on("delete", "click", doc.deleteSelected);
  on("undo", "click", doc.undo);
  on("redo", "click", doc.redo);
  on("reset", "click", resetToRecorded);
  on("cls", "change", () => { doc.setClass($("cls").value); $("cls").blur(); }); // shortcuts keep working
  on("name", "change", () => doc.setName($("name").value.trim()));
  on("name", "keydown", (ev) => { if (ev.key === "Enter") ev.target.blur(); });
  on("save", "click", save);
  on("accept", "click", accept);
  on("propagate", "click", propagate);
  on("banner-close", "click", hideBanner);
  on("export", "click", startExport);
  on("suggest", "click", () => suggest(loadFrame, refreshEpisode));
  on("suggest-segmenter", "input", () => { $("suggest-segmenter").dataset.touched = "1"; });
  on("episode", "change", async () => {
    if (!confirmDiscard()) { $("episode").value = S.episode; return; }
    S.episode = $("episode").value;
    S.savedRef = S.instances.slice();
    await refreshEpisode();
    showEpisodeSegmenter();
    await loadFrame(0, S.epInfo.views[S.view] ? S.view : Object.keys(S.epInfo.views)[0] || "base");
  });
}

function wireWindow() {
  window.addEventListener("resize", resize);
  new ResizeObserver(() => resize()).observe($("stage"));
  new ResizeObserver(() => drawTimeline()).observe($("timeline-wrap"));
  // a clicked button keeps no focus, so Space (pan) and the letter shortcuts never re-press it
  document.addEventListener("click", (ev) => { const b = ev.target.closest && ev.target.closest("button"); if (b) b.blur(); });
  window.addEventListener("beforeunload", (ev) => { if (doc.isDirty()) { ev.preventDefault(); ev.returnValue = ""; } });
}

function listEpisodes(episodes) {
  const sel = $("episode");
  sel.textContent = "";
  for (const e of episodes) {
    const o = document.createElement("option");
    const rev = e.reviewed.base + e.reviewed.wrist;
    o.value = e.name;
    o.textContent = `${e.name} · ${e.frames} frames${e.scenario ? ` · ${e.scenario}` : ""}${rev ? ` · ${rev} reviewed` : ""}`;
    sel.appendChild(o);
  }
}

async function init() {
  setTool("select");
  setBrush(S.brush);
  resize();
  try {
    const data = await api("/api/annotate/episodes");
    S.episodes = data.episodes;
    listEpisodes(S.episodes);
    if (!S.episodes.length) {
      banner(`No episodes in ${data.dir}. Record some (obeyed sim demo --record DIR) and reload.`, "error");
      $("status").textContent = "no episodes";
      return;
    }
    const q = new URLSearchParams(window.location.search);
    const want = q.get("episode");
    S.episode = S.episodes.some((e) => e.name === want) ? want : S.episodes[0].name;
    $("episode").value = S.episode;
    await refreshEpisode();
    showEpisodeSegmenter();
    const view = q.get("view") && S.epInfo.views[q.get("view")] ? q.get("view") : (S.epInfo.views.base ? "base" : "wrist");
    const frame = Math.min(S.nframes - 1, Math.max(0, parseInt(q.get("frame") || "0", 10) || 0));
    await loadFrame(frame, view);
  } catch (e) {
    banner(`Could not reach the studio: ${e.message}`, "error");
  }
}

installPointer();
installTimeline(go);
installKeys(actions);
wireControls();
wireWindow();
// For scripts and the browser tests: the state, and image pixel -> page coordinates.
window.annotate = { state: S, imageToClient, isDirty: doc.isDirty, encodeRle, decodeRle };
init();
