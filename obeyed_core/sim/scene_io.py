"""Write and read one rendered sim scene as plain files: the contract of `obeyed sim render`.

A folder holds `base_rgb.png`, `base_depth.npy` (float32 metres, 0 = no hit), `base_seg.npy` (int32 stable
ids), the same three for `wrist_`, and `scene.json`:
  instruction, target (name or null), objects [{name, kind, seen, pose [x, y, z, qw, qx, qy, qz]}] (world
  frame, the bin included), cameras {base, wrist: {K 3x3, T_world_cam 4x4 (OpenCV: x right, y down,
  z forward), width, height}}, segmentation {id: {name, kind}}, scenario (Scenario.to_dict()), q (7).
Every file is written to a temp file and renamed, so a reader never sees half a scene.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from obeyed_core import atomic
from obeyed_core.sim.objects import BIN_NAME, get_object
from obeyed_core.sim.scenarios import Scenario
from obeyed_core.sim.world import SimWorld
from obeyed_core.types import VIEWS, CameraFrame, Observation, SegInfo

FORMAT = "obeyed-sim-render/1"
SEG_KINDS = ("robot_arm", "gripper", "object", "bin", "table", "background")


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def scene_dict(world: SimWorld, scenario: Scenario, obs: Observation) -> dict[str, Any]:
    """The scene.json content for an observation of `world` set up from `scenario`."""
    objects = []
    for name, pose in world.object_poses().items():
        is_bin = name == BIN_NAME
        seen = True if is_bin else bool(get_object(name).seen)
        objects.append({"name": name, "kind": "bin" if is_bin else "object", "seen": seen, "pose": pose})
    cameras = {
        view: {"K": obs.frame(view).K.tolist(), "T_world_cam": obs.frame(view).T_world_cam.tolist(),
               "width": obs.frame(view).width, "height": obs.frame(view).height}
        for view in VIEWS
    }
    seg = {str(i): {"name": s.name, "kind": s.kind} for i, s in sorted(world.segmentation_info().items())}
    return {
        "format": FORMAT,
        "instruction": scenario.instruction,
        "target": scenario.target,
        "objects": objects,
        "cameras": cameras,
        "segmentation": seg,
        "scenario": scenario.to_dict(),
        "q": [float(v) for v in obs.q],
    }


def save_render(world: SimWorld, scenario: Scenario, out_dir: Path) -> Path:
    """Render the world as it stands (after `world.reset(scenario)`) into `out_dir`; return the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    obs = world.observe(scenario.instruction)
    for view in VIEWS:
        f = obs.frame(view)
        assert f.depth is not None and f.seg is not None
        ok, png = cv2.imencode(".png", np.ascontiguousarray(f.rgb[..., ::-1]))
        if not ok:
            raise RuntimeError(f"could not encode the {view} image as PNG")
        atomic.write_bytes(out / f"{view}_rgb.png", png.tobytes())
        atomic.write_bytes(out / f"{view}_depth.npy", _npy_bytes(f.depth.astype(np.float32)))
        atomic.write_bytes(out / f"{view}_seg.npy", _npy_bytes(f.seg.astype(np.int32)))
    text = json.dumps(scene_dict(world, scenario, obs), indent=1)
    atomic.write_bytes(out / "scene.json", text.encode())  # last: its presence marks a complete scene
    return out


# ----------------------------------------------------------------------------------------------- reading


def _matrix(value: Any, shape: tuple[int, int], what: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"scene.json: {what} is not a numeric matrix") from e
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise ValueError(f"scene.json: {what} must be a finite {shape[0]}x{shape[1]} matrix, got {m.shape}")
    return m


def _load_npy(path: Path, dtype: type, shape: tuple[int, int]) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path.parent}: missing {path.name}")
    try:
        a = np.load(path, allow_pickle=False)
    except ValueError as e:
        raise ValueError(f"{path}: not a readable .npy array ({e})") from e
    if a.dtype != dtype:
        raise ValueError(f"{path}: dtype {a.dtype}, expected {np.dtype(dtype)}")
    if a.shape != shape:
        raise ValueError(f"{path}: shape {a.shape}, expected {shape} (the RGB image's size)")
    return a


def _segmentation(scene: dict[str, Any]) -> dict[int, SegInfo]:
    raw = scene.get("segmentation")
    if not isinstance(raw, dict):
        raise ValueError("scene.json: 'segmentation' must be an object {id: {name, kind}}")
    out: dict[int, SegInfo] = {}
    for key, val in raw.items():
        try:
            sid = int(key)
        except ValueError:
            raise ValueError(f"scene.json: segmentation id {key!r} is not an integer") from None
        if not isinstance(val, dict) or "name" not in val or val.get("kind") not in SEG_KINDS:
            raise ValueError(f"scene.json: segmentation {key}: needs name + kind in {SEG_KINDS}, not {val!r}")
        out[sid] = SegInfo(str(val["name"]), val["kind"])
    return out


def load_render(folder: Path) -> tuple[Observation, dict[str, Any]]:
    """Read a folder written by `save_render` back into an Observation (+ the scene dict), validating it."""
    d = Path(folder)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: no such scene folder")
    sj = d / "scene.json"
    if not sj.is_file():
        raise FileNotFoundError(f"{d}: missing scene.json (an incomplete or foreign folder)")
    try:
        scene = json.loads(sj.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{sj}: invalid JSON ({e})") from e
    for key in ("instruction", "target", "objects", "cameras", "segmentation"):
        if key not in scene:
            raise ValueError(f"{sj}: missing key {key!r}")
    seg_ids = _segmentation(scene)
    frames: dict[str, CameraFrame] = {}
    for view in VIEWS:
        cam = scene["cameras"].get(view) if isinstance(scene["cameras"], dict) else None
        if not isinstance(cam, dict):
            raise ValueError(f"{sj}: cameras.{view} is missing")
        K = _matrix(cam.get("K"), (3, 3), f"cameras.{view}.K")
        T = _matrix(cam.get("T_world_cam"), (4, 4), f"cameras.{view}.T_world_cam")
        R = T[:3, :3]
        rigid = np.abs(R.T @ R - np.eye(3)).max() < 1e-4 and np.linalg.det(R) > 0
        if not rigid or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise ValueError(f"{sj}: cameras.{view}.T_world_cam is not a rigid transform")
        png = d / f"{view}_rgb.png"
        if not png.is_file():
            raise FileNotFoundError(f"{d}: missing {png.name}")
        bgr = cv2.imread(str(png), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{png}: not a readable image")
        rgb = np.ascontiguousarray(bgr[..., ::-1])
        hw = rgb.shape[:2]
        depth = _load_npy(d / f"{view}_depth.npy", np.float32, hw)
        seg = _load_npy(d / f"{view}_seg.npy", np.int32, hw)
        unknown = sorted(set(np.unique(seg).tolist()) - set(seg_ids))
        if unknown:
            raise ValueError(f"{d / f'{view}_seg.npy'}: ids {unknown[:10]} are missing from scene.json")
        if np.any(depth < 0) or not np.all(np.isfinite(depth)):
            raise ValueError(f"{d / f'{view}_depth.npy'}: depth must be finite and >= 0 metres")
        frames[view] = CameraFrame(rgb=rgb, K=K, T_world_cam=T, depth=depth, seg=seg, seg_ids=dict(seg_ids))
    q = np.asarray(scene.get("q", [0.0] * 7), float)
    if q.shape != (7,):
        raise ValueError(f"{sj}: q must have 7 numbers, got shape {q.shape}")
    obs = Observation(base=frames["base"], wrist=frames["wrist"], q=q, instruction=str(scene["instruction"]))
    return obs, scene
