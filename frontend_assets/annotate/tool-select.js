// Select: click an instance; Shift+click adds it (for Merge).
import { pick, select } from "./doc.js";

export const selectTool = {
  hint: "Click an instance to select it · Shift+click adds to the selection (for Merge)",
  cursor: "default",
  down(ev, pt) {
    const hit = pick(pt);
    if (ev.shiftKey && hit) select(hit.id, { add: true });
    else select(hit ? hit.id : null);
  },
};
