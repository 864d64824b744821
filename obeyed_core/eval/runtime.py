"""`obeyed bench grounding`: per-stage cycle time on sim frames, and VLM calls gated vs ungated.

Frames come from one expert rollout (k = 7 distractors), captured first so that rendering and physics stay
out of the measured time. The VLM here is the sim oracle, so its stages are excluded from the cycle total,
as the issue asks ("without VLM time"); a real VLM's latency adds to them per call.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from obeyed_core.crossview import DEFAULT_CROSSVIEW
from obeyed_core.pipeline import GrounderConfig, GrounderSpec, PerceptionGrounder
from obeyed_core.types import Observation

#: Stages that are VLM time (prompt drawing + the call) and so stay out of the cycle total.
VLM_STAGES = ("parse", "ground")
STAGE_ORDER = ("segment", "track", "gate", "crossview", "depth", "depth_wait", "colorize_mask", "policy_resize")


def capture_rollout(world, scenario, cycles: int) -> list[Observation]:  # noqa: ANN001
    """`cycles` observations of the scripted expert at 10 Hz (padded with the last frame if it finishes)."""
    from obeyed_core.episode.runner import EpisodeRunner
    from obeyed_core.sim.expert import ScriptedExpert

    runner = EpisodeRunner(world, scenario, ScriptedExpert(), max_steps=max(cycles, 1), observe_while_settling=True)
    frames = [runner.start()]
    while len(frames) < cycles and not runner.done:
        frames.append(runner.tick().obs)
    return frames + [frames[-1]] * (cycles - len(frames))


def time_cycles(grounder: PerceptionGrounder, frames: list[Observation], instruction: str) -> dict:
    """Median ms per stage and per cycle (VLM stages excluded) over `frames`; plus the VLM call count."""
    session = grounder.begin(instruction)
    g = session.step(frames[0])
    per_stage: dict[str, list[float]] = {}
    totals: list[float] = []
    for obs in frames[1:]:
        t = time.perf_counter()
        g = session.step(obs)
        wall = (time.perf_counter() - t) * 1e3
        vlm_ms = sum(g.timings.ms.get(s, 0.0) for s in VLM_STAGES)
        totals.append(wall - vlm_ms)
        for s, ms in g.timings.ms.items():
            per_stage.setdefault(s, []).append(ms)
    stages = {s: float(np.median(per_stage.get(s, [0.0]))) for s in STAGE_ORDER}
    return {"cycle_ms_median": float(np.median(totals)), "stages_ms": stages, "vlm_calls": g.vlm_calls,
            "cycles": len(frames)}


def count_calls(frames: list[Observation], instruction: str, config: GrounderConfig) -> int:
    grounder = GrounderSpec(config=config).build()
    try:
        session = grounder.begin(instruction)
        for obs in frames:
            g = session.step(obs)
        return g.vlm_calls
    finally:
        grounder.close()


def bench_grounding(*, cycles: int = 100, seed: int = 0, size: tuple[int, int] = (720, 540),
                    crossview: str = DEFAULT_CROSSVIEW) -> dict:
    from obeyed_core.sim.scenarios import sample_scenario
    from obeyed_core.sim.world import SimWorld, WorldConfig

    world = SimWorld(WorldConfig(width=size[0], height=size[1]))
    scenario = sample_scenario("distractors", k=7, seed=seed)
    frames = capture_rollout(world, scenario, cycles)
    cfg = GrounderConfig(crossview=crossview)  # type: ignore[arg-type]
    grounder = GrounderSpec(config=cfg).build()
    try:
        time_cycles(grounder, frames[:5], scenario.instruction)  # warm-up: first-call allocations
        timed = time_cycles(grounder, frames, scenario.instruction)
    finally:
        grounder.close()
    # VLM calls per 100-cycle rollout: the paper's VLM cross-view matcher, gated vs every cycle.
    vlm_cfg = replace(cfg, crossview="vlm")
    static = [frames[0]] * cycles
    calls = {
        "gated": count_calls(frames, scenario.instruction, vlm_cfg),
        "ungated": count_calls(frames, scenario.instruction, replace(vlm_cfg, gated=False)),
        "static_gated": count_calls(static, scenario.instruction, vlm_cfg),
    }
    return {"cycle_ms_median": timed["cycle_ms_median"], "stages_ms": timed["stages_ms"],
            "vlm_calls_per_100_cycles": {k: v * 100.0 / cycles for k, v in calls.items()},
            "size": f"{size[0]}x{size[1]}", "crossview": crossview, "cycles": cycles}


def print_grounding_table(res: dict, console) -> None:  # noqa: ANN001
    from rich.table import Table

    t = Table(title=f"grounding cycle, two {res['size']} views (medians, ms; VLM time excluded)")
    t.add_column("stage")
    t.add_column("ms", justify="right")
    t.add_column("share", justify="right")
    total = max(res["cycle_ms_median"], 1e-9)
    for s, ms in res["stages_ms"].items():
        t.add_row(s, f"{ms:.2f}", f"{ms / total:.0%}")
    t.add_row("[bold]cycle (median)[/]", f"{res['cycle_ms_median']:.2f}", "")
    console.print(t)
    c = res["vlm_calls_per_100_cycles"]
    t2 = Table(title="VLM calls per 100-cycle rollout (cross-view by VLM)")
    for col in ("gated", "ungated", "ratio", "static scene, gated"):
        t2.add_column(col, justify="right")
    t2.add_row(f"{c['gated']:.0f}", f"{c['ungated']:.0f}", f"{c['gated'] / max(c['ungated'], 1):.2f}",
               f"{c['static_gated']:.0f}")
    console.print(t2)
