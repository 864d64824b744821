// Segmenter suggestions, the rules (pure: no page, so the Node tests import them). The studio saves a
// suggestion as an unreviewed revision (amber on the timeline) and never over an operator's save (409);
// unsaved edits on the page are never replaced either. suggest-ui.js is the control.

// The spec the suggestion control starts with: what the episode was recorded with, else tabletop.
export function defaultSegmenter(meta) {
  const s = meta && typeof meta.segmenter === "string" ? meta.segmenter.trim() : "";
  return s || "tabletop";
}

// The episode's own segmenter, in words, for the panel.
export function recordedWith(meta) {
  const s = meta && typeof meta.segmenter === "string" ? meta.segmenter.trim() : "";
  return s ? `Recorded with segmenter ${s}.` : "The recording does not name its segmenter.";
}

// Why the control is disabled now ("" when it is enabled).
export function suggestBlocked(state) {
  if (state.busy) return "Busy";
  if (state.dirty) return "Save or discard your edits first: a suggestion would replace them";
  if (state.source === "correction" && !["suggested", "propagated"].includes(state.recordSource)) {
    return "This frame holds an operator's save; suggestions never replace it";
  }
  return "";
}
