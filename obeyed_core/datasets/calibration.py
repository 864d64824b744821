"""Camera calibration for data recorded elsewhere, from a JSON file the user gives.

    {"base":  {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "T_world_cam": 4x4},
     "wrist": {"K": ..., "T_world_cam": 4x4},
     "episodes": {"<episode index>": {"wrist": {"T_world_cam": [4x4 per frame]}}}}

`T_world_cam` is world-from-camera in the OpenCV convention (x right, y down, z forward). A camera on
the arm moves, so its pose per frame goes under "episodes" (computed by the user's own forward
kinematics); a static one is enough for a fixed camera. K may also be a flat list of 9 numbers. With
intrinsics and extrinsics for both views the cross-view matching can be geometric; without, it is by VLM.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.datasets.source import DatasetError
from obeyed_core.types import VIEWS, View


def _matrix(value: Any, shape: tuple[int, int], what: str) -> np.ndarray:
    try:
        m = np.asarray(value, np.float64).reshape(shape)
    except (ValueError, TypeError):
        raise DatasetError(f"calibration {what}: expected {shape[0]}x{shape[1]} numbers") from None
    if not np.isfinite(m).all():
        raise DatasetError(f"calibration {what}: non-finite values")
    return m


@dataclass
class Calibration:
    K: dict[View, np.ndarray] = field(default_factory=dict)
    T: dict[View, np.ndarray] = field(default_factory=dict)
    per_frame: dict[int, dict[View, np.ndarray]] = field(default_factory=dict)  # episode -> view -> N x 4 x 4
    source: str = ""

    @staticmethod
    def load(path: str | Path) -> Calibration:
        path = Path(path)
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise DatasetError(f"calibration file {path} does not exist; give the JSON path of your "
                               "cameras' intrinsics and extrinsics") from None
        except (OSError, ValueError) as e:
            raise DatasetError(f"calibration file {path} is not readable JSON: {e}") from None
        cal = Calibration(source=str(path))
        for v in VIEWS:
            c = d.get(v) or {}
            if "K" in c:
                cal.K[v] = _matrix(c["K"], (3, 3), f"{v}.K")
            if "T_world_cam" in c:
                cal.T[v] = _matrix(c["T_world_cam"], (4, 4), f"{v}.T_world_cam")
        for ep, views in (d.get("episodes") or {}).items():
            for v, c in views.items():
                if v in VIEWS and "T_world_cam" in c:
                    arr = np.asarray(c["T_world_cam"], np.float64)
                    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
                        raise DatasetError(f"calibration episodes.{ep}.{v}.T_world_cam: expected a list of 4x4")
                    cal.per_frame.setdefault(int(ep), {})[v] = arr
        return cal

    def pose(self, view: View, episode: int, i: int) -> np.ndarray | None:
        frames = self.per_frame.get(episode, {}).get(view)
        if frames is not None:
            if i >= len(frames):
                raise DatasetError(f"calibration gives {len(frames)} {view} poses for episode {episode}, "
                                   f"which has more frames; give one pose per frame")
            return frames[i]
        return self.T.get(view)

    def geometric(self, episode: int) -> bool:
        """Intrinsics and extrinsics for both views of `episode`: geometric cross-view is possible."""
        return all(v in self.K and (v in self.T or v in self.per_frame.get(episode, {})) for v in VIEWS)
