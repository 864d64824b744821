"""Ground a dataset into fine-tuning data: `obeyed dataset ground PATH --out DIR`.

Three resumable stages, all under `<out>.work/` beside the output (never inside the input):
  1. import   each dataset episode becomes a recorded episode `import/<name>_ep<index>.mcap` (camera
              colour, the dataset's depth when mapped, calibration, state as joint states, action, task);
              an imported file that is finished with every frame is kept on a rerun.
  2. ground   `obeyed_core.batch.ground_episodes` over `import/` into `grounded/` (the same machinery as
              `obeyed ground-episodes`: local processes or Ray, resumable, real backends by spec).
  3. write    a new LeRobot dataset at `out` (writer.py), written to `<out>.tmp` and renamed at the end.
              An MCAP recording has no actions, so its output is the grounded episode in `grounded/`
              (`out` then only names the work folder `<out>.work/`).
The grounded episodes in `<out>.work/grounded/` are ordinary recorded episodes: open that folder in the
studio (`obeyed studio --episodes DIR`) to correct masks, or `obeyed export seg` them.

Cross-view matching: "geometric" needs intrinsics and extrinsics of both views (a calibration file, see
calibration.py); "auto" picks geometric when every episode has them and VLM matching otherwise. Without a
calibration the imported episodes carry a nominal pinhole K (focal length = image width, principal point
at the centre) and identity poses, recorded in their meta as "calibration": "nominal"; only the VLM
matcher and the depth colouring use them then, and neither needs metric accuracy.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from obeyed_core.crossview import Crossview
from obeyed_core.datasets.catalog import EpisodeRow, LeRobotDataset, McapDataset, open_dataset
from obeyed_core.datasets.source import DATASET_OUTCOME, DatasetError, EpisodeSource
from obeyed_core.pipeline import GrounderConfig, GrounderSpec
from obeyed_core.record import EpisodeRecorder
from obeyed_core.record.catalog import summarize_episode
from obeyed_core.record.writer import part_path
from obeyed_core.types import VIEWS, CameraFrame, Observation, View

CrossView = Literal["auto", "vlm", "geometric"]
IMPORT_KEY = "imported_from"


def nominal_K(height: int, width: int) -> np.ndarray:
    return np.array([[float(width), 0.0, width / 2.0], [0.0, float(width), height / 2.0], [0.0, 0.0, 1.0]])


def work_dir(out: Path) -> Path:
    return out.with_name(out.name + ".work")


def import_name(dataset_name: str, index: int) -> str:
    return f"{dataset_name}_ep{index:06d}.mcap"


def _camera(src: EpisodeSource, fr: Any, view: View, calibrated: bool) -> CameraFrame:
    rv = fr.view(view)
    if rv.rgb is None:
        raise DatasetError(f"{src.meta.get('name')}: frame {fr.index} has no {view} image; map a {view} camera "
                           f"with `obeyed dataset map PATH --{view} KEY`")
    h, w = rv.rgb.shape[:2]
    K = rv.K if rv.K is not None else nominal_K(h, w)
    T = rv.T_world_cam if (calibrated and rv.T_world_cam is not None) else np.eye(4)
    return CameraFrame(rgb=rv.rgb, K=K, T_world_cam=T, depth=rv.depth, stamp=fr.stamp)


def import_episode(src: EpisodeSource, target: Path, *, calibrated: bool, instruction: str | None = None) -> Path:
    """Write one dataset episode as a recorded episode at `target` (finished file, or nothing).

    `instruction` is the task of an episode that has none (another tool's recording)."""
    task = str(src.meta.get("instruction") or instruction or "")
    if not task:
        raise DatasetError(f"{src.meta.get('name')}: no task / instruction recorded; give one with --instruction")
    meta = {"scenario": "dataset", "instruction": task, "policy": "dataset", IMPORT_KEY: str(src.meta.get("source")),
            "episode_index": src.meta.get("episode_index", 0), "dataset_format": src.meta.get("format"),
            "calibration": "file" if calibrated else "nominal", "mapping": src.meta.get("mapping")}
    part_path(target).unlink(missing_ok=True)
    try:
        with EpisodeRecorder(target, meta) as rec:
            for fr in src.iter_frames(include=("rgb", "depth", "calibration", "joint_states", "action")):
                obs = Observation(_camera(src, fr, "base", calibrated), _camera(src, fr, "wrist", calibrated),
                                  q=fr.q if fr.q is not None else np.zeros(0), instruction=task, stamp=fr.stamp)
                rec.add_step(fr.stamp, obs, None, fr.action)
            rec.finish({**DATASET_OUTCOME, "success": False, "reason": "imported dataset episode (no outcome)"})
    except BaseException:
        target.unlink(missing_ok=True)
        part_path(target).unlink(missing_ok=True)
        raise
    return target


def _imported(target: Path, frames: int) -> bool:
    if not target.exists():
        return False
    s = summarize_episode(target)
    return s.status == "ok" and s.frames == frames and s.meta.get(IMPORT_KEY) is not None


@dataclass
class GroundDatasetReport:
    out: Path
    work: Path
    episodes: int
    frames: int
    imported: int
    import_skipped: int
    crossview: str
    grounding: dict[str, Any] = field(default_factory=dict)
    writer: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"out": str(self.out), "work": str(self.work), "episodes": self.episodes, "frames": self.frames,
                "imported": self.imported, "import_skipped": self.import_skipped, "crossview": self.crossview,
                "grounding": self.grounding, **self.writer}


def pick_crossview(ds: LeRobotDataset | McapDataset, wanted: CrossView) -> Crossview:
    cal = ds.folder.calibration if isinstance(ds, LeRobotDataset) else None
    if isinstance(ds, McapDataset) and ds.mapping.calibration:
        from obeyed_core.datasets.calibration import Calibration

        cal = Calibration.load(ds.mapping.calibration)
    ok = cal is not None and all(cal.geometric(r.index) for r in ds.episodes())
    if wanted == "geometric" and not ok:
        raise DatasetError("geometric cross-view needs intrinsics and extrinsics of both views for every episode: "
                           "give a calibration file (`obeyed dataset map PATH --calibration FILE`) or use "
                           "--crossview vlm")
    return "geometric" if wanted == "geometric" or (wanted == "auto" and ok) else "vlm"


def ground_dataset(
    path: str | Path, out: str | Path, *, segmenter: str = "yolo", vlm: str = "oracle", depth: str | None = None,
    crossview: CrossView = "auto", config: GrounderConfig | None = None, workers: int | None = None,
    ray_address: str | None = None, fmt: str = "same", views: str = "grounded", sidecar: str | Path | None = None,
    overwrite: bool = False, video_codec: str = "auto", progress: bool = True, instruction: str | None = None,
) -> GroundDatasetReport:
    """Import, ground and write (see the module docstring). `depth` None: the dataset's depth when mapped;
    `instruction`: the task of episodes that record none (an MCAP from another tool)."""
    from obeyed_core.batch import ground_episodes
    from obeyed_core.datasets.writer import check_output, write_grounded_dataset

    ds = open_dataset(path, sidecar=sidecar)
    out = Path(out)
    if isinstance(ds, LeRobotDataset):
        check_output(Path(path), out, overwrite)
    depth = _check_grounding(ds, segmenter, depth)
    xv = pick_crossview(ds, crossview)
    cfg = replace(config or GrounderConfig(), crossview=xv)
    work = work_dir(out)
    imp, grounded = work / "import", work / "grounded"
    rows = ds.episodes()
    done, skipped = _import_all(ds, rows, imp, calibrated=xv == "geometric", instruction=instruction,
                                progress=progress)
    rep = ground_episodes(imp, grounded, spec=GrounderSpec(segmenter, vlm, depth, cfg), workers=workers,
                          ray_address=ray_address, progress=progress)
    if rep.failed or rep.ignored:
        why = "; ".join(f"{p.name}: {e}" for p, e in [*rep.failed, *rep.ignored])
        raise DatasetError(f"grounding failed for {len(rep.failed) + len(rep.ignored)} episodes ({why}); nothing "
                           f"was written to {out}; fix it and rerun (finished episodes are kept in {work})")
    by_index = {r.index: grounded / import_name(ds.name, r.index) for r in rows}
    labels = sorted({x.vlm_label for x in rep.results if x.vlm_label})
    writer: dict[str, Any] = {"format": "mcap episodes", "grounded_episodes": str(grounded)}
    if isinstance(ds, LeRobotDataset):  # an MCAP recording has no actions: its grounded episodes are the output
        writer = write_grounded_dataset(ds, by_index, out, fmt=fmt, views=views, overwrite=overwrite,
                                        video_codec=video_codec, progress=progress,
                                        provenance={"segmenter": segmenter, "vlm": vlm, "vlm_labels": labels,
                                                    "depth": depth, "crossview": xv})
    report = GroundDatasetReport(out, work, len(rows), sum(r.frames for r in rows), done, skipped, xv,
                                 {"episodes": rep.episodes, "frames": rep.frames, "skipped": len(rep.skipped),
                                  "backend": rep.backend, "workers": rep.workers, "vlm_labels": labels}, writer)
    if progress:
        print(f"grounded dataset at {out} ({writer.get('format')}), work files in {work}", file=sys.stderr)
    return report


def _check_grounding(ds: LeRobotDataset | McapDataset, segmenter: str, depth: str | None) -> str:
    """Refuse a dataset or backend choice that cannot ground it, before any file is written; returns the
    depth spec (`sensor` for the dataset's own depth when `depth` is None)."""
    m = ds.mapping
    if m.base is None or m.wrist is None:
        raise DatasetError(f"grounding needs a base and a wrist camera; mapped base={m.base} wrist={m.wrist}: set "
                           "them with `obeyed dataset map PATH --base KEY --wrist KEY`")
    if depth is None:
        if set(m.depth) != set(VIEWS):
            raise DatasetError("the dataset has no depth for both views; give --depth depth-anything:PATH "
                               "(or map depth topics)")
        depth = "sensor"
    if segmenter == "tabletop" and set(m.depth) != set(VIEWS):
        raise DatasetError("--segmenter tabletop needs metric depth in both views, which the dataset does not have "
                           "(estimated depth is relative); use --segmenter yolo:PATH")
    if segmenter == "sim":
        raise DatasetError("--segmenter sim reads the simulator's ground truth, which a dataset does not have; "
                           "use yolo:PATH (or tabletop with metric depth)")
    return depth


def _import_all(ds: LeRobotDataset | McapDataset, rows: list[EpisodeRow], imp: Path, *, calibrated: bool,
                instruction: str | None, progress: bool) -> tuple[int, int]:
    """Stage 1: every dataset episode as a recorded episode in `imp`; returns (imported, kept from a rerun)."""
    done = skipped = 0
    with tqdm(total=len(rows), unit="episode", desc="import", disable=not progress) as bar:
        for r in rows:
            target = imp / import_name(ds.name, r.index)
            if _imported(target, r.frames):
                skipped += 1
            else:
                target.unlink(missing_ok=True)
                with ds.episode(r.index) as src:
                    import_episode(src, target, calibrated=calibrated, instruction=instruction)
                done += 1
            bar.update(1)
    return done, skipped
