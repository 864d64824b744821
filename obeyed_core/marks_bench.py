"""`obeyed bench marks`: set-of-mark drawing cost on real sim proposals, as medians.

The studio draws the marks and selection layers of both views for every displayed frame, and the recorder
places the mark numbers of every step, so these are per-frame costs on the display thread. Frames come from
one scripted-expert pick (k = 7 distractors, seed 0) rendered at every requested size at the same instants,
segmented by the sim's ground truth (`SimSegmenter`), so the proposals are what a live sim run draws.
Times are CPU time of this process (all its threads): on a shared machine wall time mostly measures the
other processes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from obeyed_core.benchtime import median_ms
from obeyed_core.marks import draw_marks, label_positions
from obeyed_core.segment.sim import SimSegmenter
from obeyed_core.types import VIEWS, Proposals

DEFAULT_SIZES: tuple[tuple[int, int], ...] = ((360, 270), (720, 540))
#: Control steps of the pick at which frames are captured: the arm at home, reaching, over the target.
CAPTURE_STEPS = (0, 25, 50)
BENCH_K, BENCH_SEED = 7, 0

Sample = tuple[np.ndarray, Proposals]


def capture(sizes: Sequence[tuple[int, int]], steps: Sequence[int] = CAPTURE_STEPS) -> dict[str, list[Sample]]:
    """{"WxH": [(rgb, proposals) per view per captured step]} from one scripted-expert pick."""
    from obeyed_core.sim.expert import ScriptedExpert
    from obeyed_core.sim.scenarios import sample_scenario
    from obeyed_core.sim.world import SimWorld, WorldConfig

    world = SimWorld(WorldConfig(width=sizes[0][0], height=sizes[0][1]))
    scenario = sample_scenario("distractors", k=BENCH_K, seed=BENCH_SEED)
    world.reset(scenario)
    expert = ScriptedExpert()
    expert.begin(world, scenario.target)
    seg = SimSegmenter()
    out: dict[str, list[Sample]] = {f"{w}x{h}": [] for w, h in sizes}
    for step in range(max(steps) + 1):
        if step in steps:
            for w, h in sizes:
                world.set_camera_size(w, h)
                frames = world.render()
                out[f"{w}x{h}"] += [(frames[v].rgb, seg.segment(frames[v])) for v in VIEWS]
        if not expert.status.done:
            world.set_targets(expert.next_target())
            world.step_control()
    return out


def _per_view_ms(frames: list[Sample], fn: Callable[[np.ndarray, Proposals], Any], n: int) -> float:
    """Median ms of `fn` over all of `frames`, divided by their number."""
    return median_ms(lambda: [fn(rgb, p) for rgb, p in frames], n, warmup=1,  # first-call allocations
                     clock=time.process_time) / len(frames)


def bench_marks(sizes: Sequence[tuple[int, int]] = DEFAULT_SIZES, n: int = 30) -> dict[str, Any]:
    """Median CPU ms per frame (one view), over every captured frame of each size, of `label_positions` and
    `draw_marks` (plain and with two marks highlighted) on proposals nothing was computed for yet (the first
    consumer of a frame), and of `draw_marks` on proposals already drawn once (every later consumer: the
    layout is shared); also the mean proposal count."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if not sizes:
        raise ValueError("need at least one camera size")
    samples = capture(sizes)
    rows: dict[str, dict[str, float]] = {}
    hl = {1: "ketchup bottle", 2: "grey bin"}
    for size, frames in samples.items():
        rows[size] = {
            "label_positions_ms": _per_view_ms(frames, lambda rgb, p: label_positions(_fresh(p)), n),
            "draw_marks_ms": _per_view_ms(frames, lambda rgb, p: draw_marks(rgb, _fresh(p)), n),
            "draw_marks_highlight_ms": _per_view_ms(
                frames, lambda rgb, p: draw_marks(rgb, _fresh(p), highlight=hl), n),
            # Every consumer after the first: the layout was computed for these proposals already.
            "draw_marks_shared_layout_ms": _per_view_ms(frames, lambda rgb, p: draw_marks(rgb, p), n),
            "proposals": float(np.mean([len(p) for _, p in frames])),
        }
    return {"sizes": rows, "frames_per_size": len(next(iter(samples.values()))), "n": n}


def _fresh(p: Proposals) -> Proposals:
    """A new `Proposals` over the same arrays, so nothing computed for `p` before is reused."""
    return Proposals(p.masks, list(p.classes), p.scores, list(p.labels))


def print_marks_table(res: dict[str, Any], console: Any = None) -> None:
    """A rich table of a bench_marks result (to stderr when the console is made so)."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console(stderr=True)
    table = Table(title=f"set-of-mark drawing, median CPU ms per view over {res['frames_per_size']} sim frames",
                  caption="numbers: label_positions; layout shared: draw_marks on proposals already drawn once")
    cols = {"numbers": "label_positions_ms", "draw_marks": "draw_marks_ms",
            "+ highlight": "draw_marks_highlight_ms", "layout shared": "draw_marks_shared_layout_ms"}
    table.add_column("size")
    table.add_column("proposals", justify="right")
    for col in cols:
        table.add_column(col, justify="right")
    for size, r in res["sizes"].items():
        table.add_row(size, f"{r['proposals']:.1f}", *(f"{r[k]:.2f}" for k in cols.values()))
    console.print(table)
