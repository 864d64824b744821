// The tools by name, as the toolbar's data-tool attributes and the shortcuts call them. Each tool is an
// object with `hint`, `cursor` and optional `down(ev, pt)`, `move(ev, pt) -> handled`, `up()`,
// `dblclick()`, `key(ev) -> handled` and `preview(ctx, sx, sy)` (drawn over the image in screen space).
import { brushTool, eraserTool } from "./tool-brush.js";
import { cutTool } from "./tool-cut.js";
import { polyAddTool, polySubTool } from "./tool-polygon.js";
import { selectTool } from "./tool-select.js";

// Pan is handled by the viewport (any tool pans with Space, the middle or the right button).
const panTool = { hint: "Drag to pan · wheel to zoom", cursor: "grab" };

export const TOOLS = {
  "select": selectTool, "brush": brushTool, "eraser": eraserTool, "poly-add": polyAddTool,
  "poly-sub": polySubTool, "cut": cutTool, "pan": panTool,
};
