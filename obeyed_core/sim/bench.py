"""`obeyed bench sim`: physics substep and two-camera render cost, as medians (numbers that matter are
measured by a benchmark command, never asserted as wall-clock bounds in unit tests).

Render = RGB + metric depth + stable-id segmentation for both cameras, including the conversion to numpy
that every observation pays. One world serves every size (cameras are re-created per size), because the
first frame of a process costs ~10 s of pipeline compilation (docs/platform-notes.md, "SAPIEN on CPU").
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from obeyed_core.benchtime import median_ms
from obeyed_core.sim.expert import ScriptedExpert
from obeyed_core.sim.scenarios import Scenario, sample_scenario
from obeyed_core.sim.world import Shader, SimWorld, WorldConfig

DEFAULT_SIZES: tuple[tuple[int, int], ...] = ((720, 540), (360, 270))
WARMUP = 3
#: The scene measured: the heaviest distractor level (7 distractors + target), a fixed seed.
BENCH_PROTOCOL, BENCH_K, BENCH_SEED = "distractors", 7, 0


#: Scenario resets timed after the first (whose objects are new to the process and get built).
RESETS = 5


def _reset_ms(world: SimWorld, scenario: Scenario) -> tuple[float, float]:
    """The first reset to `scenario` in this process and the median of the next RESETS, in ms: an object's
    geometry is built once per process, so only the first pays for it."""
    t0 = time.perf_counter()
    world.reset(scenario)
    first = (time.perf_counter() - t0) * 1000.0
    return first, median_ms(lambda: world.reset(scenario), RESETS, warmup=0)


def _physics_ms(world: SimWorld, scenario: Scenario) -> float:
    """Median substep cost while the scripted expert picks the target: contacts, grasp and carry, not a
    scene at rest (sleeping bodies make a still scene look several times cheaper)."""
    world.reset(scenario)
    expert = ScriptedExpert()  # its planner alone: this times physics substeps, not episodes (no rendering)
    expert.begin(world, scenario.target)
    per_step = []
    while not expert.status.done:
        world.set_targets(expert.next_target())
        t0 = time.perf_counter()
        world.step_control()
        per_step.append((time.perf_counter() - t0) / world.substeps)
    return float(np.median(per_step) * 1000.0)


def bench_sim(
    sizes: Sequence[tuple[int, int]] = DEFAULT_SIZES,
    n: int = 30,
    shader: Shader = "minimal",
    *,
    world: SimWorld | None = None,
) -> dict[str, Any]:
    """Median ms of one physics substep and of rendering both cameras at each size.

    Returns {"physics_step_ms": float, "render_two_cameras_ms": {"WxH": float, ...}, "render_stages_ms",
    "reset_ms": {"first": float, "again": float}, "shader": str}; the render is measured on the scene as the
    pick left it (8 objects, the target in the bin).
    Pass `world` to reuse one already built (its shader is then what is measured).
    """
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if not sizes:
        raise ValueError("need at least one camera size")
    w0, h0 = sizes[0]
    if world is None:
        world = SimWorld(WorldConfig(width=w0, height=h0, shader=shader))
    scenario = sample_scenario(BENCH_PROTOCOL, k=BENCH_K, seed=BENCH_SEED)
    first_reset, reset = _reset_ms(world, scenario)
    physics = _physics_ms(world, scenario)
    render: dict[str, float] = {}
    stages: dict[str, dict[str, float]] = {}
    for w, h in sizes:
        world.set_camera_size(w, h)
        world.render()  # a new camera's first frame pays its own set-up
        render[f"{w}x{h}"] = median_ms(world.render, n, warmup=WARMUP)
        stages[f"{w}x{h}"] = _render_stages_ms(world, n)
    return {"physics_step_ms": physics, "render_two_cameras_ms": render, "render_stages_ms": stages,
            "reset_ms": {"first": first_reset, "again": reset}, "shader": world.config.shader}


#: Where a two-camera render goes: queueing both pictures, waiting for the rasteriser and reading the
#: pictures back (the wait dominates on a CPU rasteriser), and converting them to RGB / depth / ids.
RENDER_STAGES = ("queue", "rasterise + read back", "convert")


def _render_stages_ms(world: SimWorld, n: int) -> dict[str, float]:
    per: dict[str, list[float]] = {s: [] for s in RENDER_STAGES}
    for i in range(n + WARMUP):
        t0 = time.perf_counter()
        world.start_pictures()
        t1 = time.perf_counter()
        pictures = {v: world.read_pictures(v) for v in ("base", "wrist")}
        t2 = time.perf_counter()
        for v, (color, geometry) in pictures.items():
            world.convert_pictures(v, color, geometry)
        t3 = time.perf_counter()
        if i >= WARMUP:
            for s, dt in zip(RENDER_STAGES, (t1 - t0, t2 - t1, t3 - t2), strict=True):
                per[s].append(dt * 1000.0)
    return {s: float(np.median(v)) for s, v in per.items()}


def print_sim_table(result: dict[str, Any], console: Any = None) -> None:
    """A rich table of a bench_sim result (to stderr when the console is made so)."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console(stderr=True)
    table = Table(title=f"sim bench (shader: {result.get('shader', '?')}, medians)")
    table.add_column("measure")
    table.add_column("ms", justify="right")
    table.add_column("rate", justify="right")
    ms = float(result["physics_step_ms"])
    table.add_row("physics substep", f"{ms:.3f}", f"{1000.0 / ms:,.0f} steps/s" if ms > 0 else "-")
    resets = result["reset_ms"]
    table.add_row(f"scenario reset, {BENCH_K + 1} objects (first in the process)", f"{resets['first']:.0f}", "")
    table.add_row("scenario reset again (object geometry kept)", f"{resets['again']:.0f}",
                  f"{resets['first'] / resets['again']:.1f}x faster" if resets["again"] > 0 else "-")
    for size, ms in result["render_two_cameras_ms"].items():
        table.add_row(f"render base + wrist {size} (RGB + depth + seg)", f"{ms:.1f}",
                      f"{1000.0 / ms:.1f} Hz" if ms > 0 else "-")
        for stage, sms in result.get("render_stages_ms", {}).get(size, {}).items():
            table.add_row(f"  {stage}", f"{sms:.1f}", f"{sms / ms:.0%}" if ms > 0 else "-")
    console.print(table)
