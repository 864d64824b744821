// The segmenter-suggestion control on the mask page: ask a chosen segmenter (sim, tabletop, yolo:PATH) for
// masks on the current frame; the rules of when it may are in suggest.js.
import { api, framePath } from "./api.js";
import { isDirty } from "./doc.js";
import { banner, flash, renderStatus } from "./panels.js";
import { $, S } from "./state.js";
import { defaultSegmenter, recordedWith, suggestBlocked } from "./suggest.js";

const blocked = () => suggestBlocked({ busy: S.busy, dirty: isDirty(), source: S.source, recordSource: S.recordSource });

export function showEpisodeSegmenter() {
  const meta = S.epInfo && S.epInfo.meta;
  $("suggest-recorded").textContent = recordedWith(meta);
  if (!$("suggest-segmenter").dataset.touched) $("suggest-segmenter").value = defaultSegmenter(meta);
}

export function renderSuggest() {
  const why = blocked();
  $("suggest").disabled = !!why;
  $("suggest").title = why || "Ask this segmenter for masks on this frame (saved as an unreviewed suggestion)";
}

// `reload(frame, view)` loads the frame again and `refresh()` the timeline (frames.js, passed by main.js).
export async function suggest(reload, refresh) {
  const why = blocked();
  if (why) return flash(why);
  const segmenter = $("suggest-segmenter").value.trim();
  if (!segmenter) return flash("Name a segmenter: sim, tabletop or yolo:PATH");
  S.busy = true; renderStatus(); renderSuggest();
  try {
    const r = await api(`${framePath()}/suggest`, { method: "POST", body: { segmenter, base_revision: S.baseRevision } });
    S.busy = false;
    await refresh();
    await reload(S.frame, S.view);
    flash(`${r.instances.length} masks suggested by ${r.segmenter} (revision ${r.revision}, not reviewed): ` +
      "check them, then save or accept.", "info", 8000);
  } catch (e) {
    banner(`No suggestion: ${e.message}`, e.status === 409 ? "warn" : "error");
  } finally {
    S.busy = false; renderStatus(); renderSuggest();
  }
}
