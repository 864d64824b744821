"""The image layers the operator switches between, for live frames and recorded ones alike.

One function renders every layer from the same few arrays (`ViewLayers`), so the live view and the
rollout browser cannot drift apart: raw RGB, the set-of-mark overlay the VLM was shown, the VLM's
selection (selected marks highlighted and named), the masked colorized depth at camera resolution,
and the 224 x 224 image exactly as the policy receives it (openpi resize-with-pad).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from obeyed_core.marks import draw_marks
from obeyed_core.types import GroundedView, Proposals

Layer = Literal["rgb", "marks", "selection", "depth", "policy"]
LAYERS: tuple[Layer, ...] = ("rgb", "marks", "selection", "depth", "policy")
#: Dropdown labels, in LAYERS order.
LAYER_LABELS: dict[Layer, str] = {
    "rgb": "raw RGB",
    "marks": "set-of-mark overlay",
    "selection": "VLM selection",
    "depth": "masked depth (policy view)",
    "policy": "policy input 224x224",
}
LABEL_TO_LAYER: dict[str, Layer] = {v: k for k, v in LAYER_LABELS.items()}


@dataclass
class ViewLayers:
    """What one view needs to draw any layer; fields other than `rgb` may be missing (not grounded yet)."""

    rgb: np.ndarray  # H x W x 3 uint8
    proposals: Proposals | None = None
    selection: dict[str, list[int]] = field(default_factory=dict)  # name -> 1-based marks
    grounded: np.ndarray | None = None  # H x W x 3 masked colorized depth (or masked RGB)
    policy: np.ndarray | None = None  # 224 x 224 x 3
    source: str = ""  # who selected: "sim oracle", "tracked", ...

    @classmethod
    def from_grounded(cls, rgb: np.ndarray, view: GroundedView | None) -> ViewLayers:
        if view is None:
            return cls(rgb=rgb)
        return cls(rgb=rgb, proposals=view.proposals, selection=dict(view.selection.marks),
                   grounded=view.image, policy=view.policy_image, source=view.selection.source)


def highlight_of(selection: dict[str, list[int]]) -> dict[int, str]:
    """mark -> name for `draw_marks(highlight=...)`; a mark claimed by two names shows both."""
    out: dict[int, str] = {}
    for name, marks in selection.items():
        for m in marks:
            out[m] = f"{out[m]} / {name}" if m in out else name
    return out


def caption_strip(width: int, height: int, text: str, color: tuple[int, int, int]) -> np.ndarray:
    """A one-line caption strip, white text on `color`, sized to a camera image of `height` rows."""
    scale = max(0.4, 0.55 * min(height, width) / 540.0)
    thick = max(1, round(1.5 * min(height, width) / 540.0))
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    out = np.empty((th + base + 8, width, 3), np.uint8)
    cv2.rectangle(out, (0, 0), (width, out.shape[0]), color, -1)  # several times cheaper than out[:] = color
    fit = text[: max(8, int(len(text) * (width - 8) / max(tw, 1)))]  # cut what would run off the edge
    cv2.putText(out, fit, (4, 4 + th), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return out


TOP_COLOR, REJECTED_COLOR = (30, 30, 30), (190, 20, 20)


def _canvas(h: int, w: int, top: str, bottom: str = "") -> tuple[np.ndarray, np.ndarray]:
    """An image with a caption strip on top and, when `bottom` is given, a red strip below (strips are
    stacked, never drawn over pixels: marks near the edge stay visible, and a screenshot says what it shows
    without the GUI around it); returned with the view of its h x w body rows, for the caller to fill in
    place (one allocation, no stacking copy)."""
    head = caption_strip(w, h, top, TOP_COLOR)
    top_h = head.shape[0]
    # The red strip is sized to the image with its caption (h + top_h rows), as when it was stacked below that.
    foot = caption_strip(w, h + top_h, bottom, REJECTED_COLOR) if bottom else np.empty((0, w, 3), np.uint8)
    canvas = np.empty((top_h + h + foot.shape[0], w, 3), np.uint8)
    canvas[:top_h] = head
    canvas[top_h + h:] = foot
    return canvas, canvas[top_h:top_h + h]


def _placeholder(shape: tuple[int, int], text: str) -> np.ndarray:
    canvas, body = _canvas(shape[0], shape[1], text)
    body.fill(40)
    return canvas


def render_layer(v: ViewLayers, layer: Layer, *, caption: str = "", rejected: str = "") -> np.ndarray:
    """H x W x 3 uint8 image of `layer`; a grey placeholder naming what is missing when there is no data.

    `caption` (e.g. "base") prefixes the layer name in a strip stacked above the marks layers; `rejected` (the
    grounding module's reason) is stacked below the selection layer in red, where the operator looks for why
    nothing is selected. The raw, depth and policy layers are the arrays themselves, uncaptioned.
    """
    if layer not in LAYER_LABELS:
        raise ValueError(f"unknown layer {layer!r}; expected one of {LAYERS}")
    h, w = v.rgb.shape[:2]
    name = LAYER_LABELS[layer]
    title = f"{caption} - {name}" if caption else name
    if layer == "rgb":
        return v.rgb
    if layer == "marks":
        if v.proposals is None:
            return _placeholder((h, w), f"{title}: not grounded yet")
        canvas, body = _canvas(h, w, f"{title}: {len(v.proposals)} proposals")
        draw_marks(v.rgb, v.proposals, out=body)
        return canvas
    if layer == "selection":
        if v.proposals is None:
            return _placeholder((h, w), f"{title}: not grounded yet")
        chosen = ", ".join(f"{n}={ms}" for n, ms in v.selection.items()) or "nothing selected"
        src = f" [{v.source}]" if v.source else ""
        canvas, body = _canvas(h, w, f"{title}{src}: {chosen}", f"REJECTED: {rejected}" if rejected else "")
        draw_marks(v.rgb, v.proposals, highlight=highlight_of(v.selection), out=body)
        return canvas
    if layer == "depth":
        if v.grounded is None:
            return _placeholder((h, w), f"{title}: not grounded yet")
        return v.grounded
    if layer == "policy":
        if v.policy is None:
            return _placeholder((h, w), f"{title}: not grounded yet")
        # Nearest-neighbour upscale to the view's height: every policy pixel stays a visible square.
        s = max(1, h // v.policy.shape[0])
        return np.ascontiguousarray(np.repeat(np.repeat(v.policy, s, axis=0), s, axis=1))
    raise AssertionError(layer)  # unreachable: checked above

