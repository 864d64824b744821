// Keyboard shortcuts. `actions` are the page's commands (main.js); the active tool sees keys first.
import { S } from "./state.js";
import { TOOLS } from "./tools.js";

function typing(ev) {
  const t = ev.target;
  return t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA") &&
    !(t.type === "range" || t.type === "checkbox");
}

// The single-key map: key (lower case for letters) -> command name in `actions`.
export const SHORTCUTS = {
  "v": "toolSelect", "b": "toolBrush", "e": "toolEraser", "p": "toolPolygon", "k": "toolCut", "h": "toolPan",
  "[": "brushSmaller", "]": "brushLarger", "n": "newInstance", "m": "merge", "s": "split",
  "Delete": "delete", "Backspace": "delete", "c": "toggleClass", "a": "accept", "g": "propagate",
  "q": "toggleMasks", "f": "fit", "+": "zoomIn", "=": "zoomIn", "-": "zoomOut",
  "ArrowLeft": "prevFrame", "ArrowRight": "nextFrame", "Escape": "clear",
};

function onKeyDown(ev, actions) {
  const ctrl = ev.ctrlKey || ev.metaKey;
  const k = ev.key;
  if (ctrl && (k === "s" || k === "S")) { ev.preventDefault(); actions.save(); return; }
  if (typing(ev)) { if (k === "Escape") ev.target.blur(); return; }
  if (ctrl && (k === "z" || k === "Z")) { ev.preventDefault(); if (ev.shiftKey) actions.redo(); else actions.undo(); return; }
  if (ctrl && (k === "y" || k === "Y")) { ev.preventDefault(); actions.redo(); return; }
  if (ctrl || ev.altKey) return;
  if (k === " ") { S.space = true; ev.preventDefault(); return; }
  const tool = TOOLS[S.tool];
  if (tool.key && tool.key(ev)) return;
  const name = SHORTCUTS[k.length === 1 ? k.toLowerCase() : k];
  if (name) { ev.preventDefault(); actions[name](ev); }
}

export function installKeys(actions) {
  for (const name of new Set(Object.values(SHORTCUTS))) {
    if (typeof actions[name] !== "function") throw new Error(`shortcut action ${name} is missing`);
  }
  document.addEventListener("keydown", (ev) => onKeyDown(ev, actions));
  document.addEventListener("keyup", (ev) => { if (ev.key === " ") S.space = false; });
}
