"""`obeyed bench record`: CPU cost of recording one control step (both views), per encoding stage.

The step is what the studio records while the scripted expert runs: RGB, depth, segmentation and the
grounded channels of both cameras, with a GroundedObservation from the real pipeline (sim segmenter,
sim-oracle VLM) on sim frames of an expert pick (k = 7 distractors). Frames are captured and grounded
first, so that only the recorder is measured. Times are CPU time of this process (the recorder's cost is
CPU that competes with the simulation; on a shared machine wall time mostly measures other processes).

Stage rows are each encoder timed on its own over both views; "step" is `EpisodeRecorder.add_step`
writing the whole step to an MCAP file (the stages plus JSON, chunking and zstd); the last row is
that file's size per step.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.marks import label_positions
from obeyed_core.masks import pack_label_layers
from obeyed_core.record import foxglove as fg
from obeyed_core.record.writer import EpisodeRecorder
from obeyed_core.types import VIEWS, GroundedObservation, Observation, View

DEFAULT_SIZES: tuple[tuple[int, int], ...] = ((360, 270), (720, 540))
#: The scene measured: the heaviest distractor level (7 distractors + target), a fixed seed.
BENCH_PROTOCOL, BENCH_K, BENCH_SEED = "distractors", 7, 0

_Step = tuple[Observation, GroundedObservation]
#: Not a time: the finished file's size over its steps (what a faster but weaker compression costs).
FILE_ROW = "file kB per step"


def _depth(o: Observation, v: View) -> np.ndarray:
    d = o.frame(v).depth
    if d is None:
        raise ValueError(f"the {v} camera gave no depth")
    return d


def _seg(o: Observation, v: View) -> np.ndarray:
    s = o.frame(v).seg
    if s is None:
        raise ValueError(f"the {v} camera gave no segmentation")
    return s

#: name -> what it encodes for one view; rows indented with "  " are parts of the row above.
_STAGES: dict[str, Callable[[Observation, GroundedObservation, View], Any]] = {
    "rgb jpeg": lambda o, g, v: fg.encode_jpeg(o.frame(v).rgb),
    "depth raw_image": lambda o, g, v: fg.raw_image(0, v, fg.depth_to_mm(_depth(o, v)), "16UC1"),
    "  depth_to_mm": lambda o, g, v: fg.depth_to_mm(_depth(o, v)),
    "seg raw_image": lambda o, g, v: fg.raw_image(0, v, fg.seg_to_u16(_seg(o, v)), "16UC1"),
    "  seg_to_u16": lambda o, g, v: fg.seg_to_u16(_seg(o, v)),
    "grounded png": lambda o, g, v: fg.encode_png(g.view(v).image),
    "image_annotations": lambda o, g, v: fg.image_annotations(0, g.view(v).proposals, g.view(v).selection),
    "  label_positions": lambda o, g, v: label_positions(g.view(v).proposals),
    "proposals_message": lambda o, g, v: fg.proposals_message(0, v, g.view(v).proposals),
    "  pack_label_layers": lambda o, g, v: pack_label_layers(g.view(v).proposals.masks),
    "  encode_label_layers": lambda o, g, v: fg.encode_label_layers(g.view(v).proposals.masks),
}


def capture_steps(world: Any, n: int) -> list[_Step]:
    """`n` consecutive expert steps at the world's camera size, each grounded by the real pipeline."""
    from obeyed_core.eval.runtime import capture_rollout
    from obeyed_core.pipeline import GrounderSpec
    from obeyed_core.sim.scenarios import sample_scenario

    scenario = sample_scenario(BENCH_PROTOCOL, k=BENCH_K, seed=BENCH_SEED)
    frames = capture_rollout(world, scenario, n)  # both views see 5-10 proposals from the first step
    grounder = GrounderSpec().build()
    try:
        session = grounder.begin(scenario.instruction)
        grounded = [session.step(obs) for obs in frames]
    finally:
        grounder.close()
    return list(zip(frames, grounded, strict=True))


def _cpu_ms(fn: Callable[..., Any], *args: Any) -> float:
    t = time.process_time()
    fn(*args)
    return (time.process_time() - t) * 1e3


def time_steps(steps: Sequence[_Step], repeats: int = 3) -> dict[str, float]:
    """Median CPU ms per step of each stage (both views) and of the whole recorded step.

    Every step is encoded `repeats` times (the median over steps x repeats is reported), so a single
    step's scheduler noise does not decide a row.
    """
    per: dict[str, list[float]] = {name: [] for name in (*_STAGES, "step (add_step)")}
    sizes: list[float] = []
    with tempfile.TemporaryDirectory(prefix="obeyed-bench-record-") as tmp:
        for r in range(repeats):
            rec = EpisodeRecorder(Path(tmp) / f"bench{r}.mcap", {"source": "obeyed bench record"})
            rec.add_step(0.0, *steps[0])  # warm-up: channel and schema registration
            for i, (obs, g) in enumerate(steps):
                for name, fn in _STAGES.items():
                    per[name].append(sum(_cpu_ms(fn, obs, g, v) for v in VIEWS))
                per["step (add_step)"].append(_cpu_ms(rec.add_step, 0.1 * (i + 1), obs, g))
            sizes.append(rec.finish({"success": True}).stat().st_size / 1e3 / (len(steps) + 1))
    med = {name: statistics.median(v) for name, v in per.items()}
    encoders = sum(ms for name, ms in med.items() if not name.startswith(("  ", "step")))
    return {**med, "json + mcap (step - encoders)": med["step (add_step)"] - encoders,
            FILE_ROW: statistics.median(sizes)}


def bench_record(sizes: Sequence[tuple[int, int]] = DEFAULT_SIZES, n: int = 8, repeats: int = 3) -> dict[str, Any]:
    """{"WxH": {stage: median CPU ms per step}} for each camera size, plus the run's settings."""
    from obeyed_core.sim.world import SimWorld, WorldConfig

    if n <= 0 or repeats <= 0:
        raise ValueError(f"n and repeats must be positive, got {n}, {repeats}")
    if not sizes:
        raise ValueError("need at least one camera size")
    world = SimWorld(WorldConfig(width=sizes[0][0], height=sizes[0][1]))
    out: dict[str, dict[str, float]] = {}
    for w, h in sizes:
        world.set_camera_size(w, h)
        out[f"{w}x{h}"] = time_steps(capture_steps(world, n), repeats)
    return {"ms": out, "steps": n, "repeats": repeats}


def print_record_table(res: dict[str, Any], console: Any) -> None:
    from rich.table import Table

    sizes = list(res["ms"])
    table = Table(title=f"recording one step, both views (median CPU ms over {res['steps']} steps x "
                        f"{res['repeats']})")
    table.add_column("stage")
    for s in sizes:
        table.add_column(s, justify="right")
    for name in next(iter(res["ms"].values())):
        label = f"[bold]{name}[/]" if name.startswith("step") else name
        table.add_row(label, *(f"{res['ms'][s][name]:.2f}" for s in sizes))
    console.print(table)
