// The page's state in one object. Instances are {id, cls, name, mask: Uint8Array(W*H) row-major}.
// An edit never mutates a mask that the undo history holds: it copies the instance first (doc.js).
import { History } from "./history.js";

export const HISTORY_LIMIT = 80;

export const S = {
  // episode and frame
  episodes: [], episode: null, epInfo: null, view: "base", frame: 0, nframes: 0,
  W: 0, H: 0, img: null,
  // the document
  instances: [], selected: [], savedRef: [], history: new History(HISTORY_LIMIT),
  baseRevision: 0, reviewed: false, source: "", recordedSources: [], recordSource: null,
  // tools and view
  tool: "select", brush: 12, opacity: 0.45, showMasks: true, exclusive: true,
  zoom: 1, panX: 0, panY: 0, fitted: false, autoFit: true,
  poly: [], cut: null, stroke: null, panning: null, space: false, mouse: null,
  // requests
  loadToken: 0, busy: false,
};

export const $ = (id) => document.getElementById(id);

// Callbacks the lower modules raise and main.js fills in, so imports point one way (no cycles).
export const hooks = {
  changed: () => {},   // instances or selection changed: recompose, relist, update the status
  flash: (_text, _kind) => {},  // a short message in the banner
  draw: () => {},      // redraw the view (tool previews moved)
  compose: () => {},   // masks changed in place (a stroke in progress)
};
