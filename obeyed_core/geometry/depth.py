"""Depth backends for the geometric-grounding branch, chosen by a string (`--depth sim|sensor|depth-anything:PATH`).

The paper runs Depth Anything V2 on both RGB views (section IV, "Geometric Grounding"); the sim and a
RealSense-like sensor already give metric depth, so those backends just pass `frame.depth` through.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from obeyed_core.types import CameraFrame

HF_EXTRA_HINT = "install the `hf` extra: pip install -e '.[hf]' (transformers; torch 2.14.1 + torchvision 0.29.1)"


@runtime_checkable
class DepthBackend(Protocol):
    """Turns one camera frame into an H x W float32 depth image.

    Returns (depth, metric): metric depth is metres with 0 = no return; relative depth is unitless,
    larger = farther, and always > 0 where valid so that 0 keeps meaning "invalid".
    """

    name: str

    def estimate(self, frame: CameraFrame) -> tuple[np.ndarray, bool]: ...


@dataclass
class SensorDepth:
    """The frame's own metric depth (sim renderer or an RGB-D sensor)."""

    name: str = "sensor"

    def estimate(self, frame: CameraFrame) -> tuple[np.ndarray, bool]:
        if frame.depth is None:
            raise ValueError(
                f"depth backend '{self.name}': the frame has no depth image; "
                "use a camera that gives depth, or --depth depth-anything:PATH to estimate it from RGB"
            )
        d = np.asarray(frame.depth, np.float32)
        if d.shape != (frame.height, frame.width):
            raise ValueError(
                f"depth backend '{self.name}': depth {d.shape} does not match rgb {frame.rgb.shape[:2]}"
            )
        return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32), True


def disparity_to_relative_depth(disparity: np.ndarray) -> np.ndarray:
    """Flip Depth Anything's relative output (affine-invariant disparity, larger = nearer) into [1, 2], larger = farther.

    The disparity's shift is unknown, so 1 / disparity is not depth either; a linear flip keeps the order,
    which is all the per-frame min-max colorization of relative depth uses.
    """
    d = np.asarray(disparity, np.float64)
    finite = np.isfinite(d)
    if not finite.any():
        return np.zeros(d.shape, np.float32)
    lo, hi = float(d[finite].min()), float(d[finite].max())
    span = hi - lo if hi > lo else 1.0
    out = np.where(finite, 1.0 + (hi - d) / span, 0.0)
    return out.astype(np.float32)


@dataclass
class DepthAnythingDepth:
    """Depth Anything (V2) from a local transformers checkpoint folder, on CPU by default.

    Uses the PIL image processor because torchvision must stay uninstalled beside the CPU torch
    (docs/platform-notes.md, offline transformers test models). Relative checkpoints return metric=False; metric ones (config
    `depth_estimation_type == "metric"`) return metres.
    """

    path: str
    device: str = "cpu"
    name: str = "depth-anything"
    metric: bool = field(init=False, default=False)
    _model: Any = field(init=False, repr=False)
    _processor: Any = field(init=False, repr=False)
    _torch: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        from obeyed_core.extras import import_extra  # an ExtraError (a ValueError too) names the fix

        torch = import_extra("torch", extra="hf", what="depth backend 'depth-anything'")
        transformers = import_extra("transformers", extra="hf", what="depth backend 'depth-anything'")
        p = Path(self.path)
        if not p.is_dir():
            raise FileNotFoundError(f"depth-anything: checkpoint folder not found: {self.path} (pass "
                                    "depth-anything:PATH to a local Depth Anything V2 folder)")
        self._torch = torch
        self._model = transformers.AutoModelForDepthEstimation.from_pretrained(str(p)).to(self.device).eval()
        if (p / "preprocessor_config.json").exists():
            self._processor = transformers.AutoImageProcessor.from_pretrained(str(p), backend="pil")
        else:
            # Depth Anything V2's published preprocessing (docs/platform-notes.md, offline transformers test models).
            self._processor = transformers.DPTImageProcessorPil(
                size={"height": 518, "width": 518},
                keep_aspect_ratio=True,
                ensure_multiple_of=14,
                resample=3,
                image_mean=[0.485, 0.456, 0.406],
                image_std=[0.229, 0.224, 0.225],
                do_pad=False,
            )
        self.metric = getattr(self._model.config, "depth_estimation_type", "relative") == "metric"
        self.name = f"depth-anything:{p.name}"

    def estimate(self, frame: CameraFrame) -> tuple[np.ndarray, bool]:
        from PIL import Image

        torch = self._torch
        inputs = self._processor(images=Image.fromarray(frame.rgb), return_tensors="pt").to(self.device)
        with torch.inference_mode():
            out = self._model(**inputs)
        post = self._processor.post_process_depth_estimation(out, target_sizes=[(frame.height, frame.width)])
        pred = post[0]["predicted_depth"].detach().float().cpu().numpy()
        if self.metric:
            return np.where(np.isfinite(pred) & (pred > 0), pred, 0.0).astype(np.float32), True
        return disparity_to_relative_depth(pred), False


def make_depth(spec: str, *, device: str = "cpu") -> DepthBackend:
    """Build a depth backend from its command-line spec: "sim", "sensor" or "depth-anything:PATH"."""
    kind, _, arg = spec.partition(":")
    if kind in ("sim", "sensor") and not arg:
        return SensorDepth(name=kind)
    if kind == "depth-anything":
        if not arg:
            raise ValueError("depth spec 'depth-anything' needs a checkpoint folder: depth-anything:PATH")
        return DepthAnythingDepth(arg, device=device)
    raise ValueError(f"unknown depth backend '{spec}': expected sim, sensor or depth-anything:PATH")
