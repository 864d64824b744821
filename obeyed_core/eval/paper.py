"""`obeyed eval paper`: the paper's whole evaluation grid in the sim, resumable, parallel, every episode recorded.

Layout of the output folder:
  episodes/<cell>/<i>.json     one result per episode, written atomically; reused when its config hash matches
  recordings/<cell>/<i>.mcap   the episode as MCAP (open it in the studio's rollout browser)
  results.json                 every episode's outcome and seed, the cells' rates, versions, machine
  report.html, report.md, plots/*.png   rendered by obeyed_core.eval.report

Episodes go through one adapter, `run_cell_episode` (policy cells) or `run_grounding_episode` (grounding
cells: the scripted expert acts while a grounder in the ablation mode watches). Work is spread per episode
over spawned local processes (each builds one SimWorld and reuses it, with the policies it has built) or
over Ray tasks.

Why one module of ~500 lines: it is the one evaluation run, from the plan of the grid through the per-episode
adapters and the three ways to spread them (inline, processes, Ray) to results.json; PaperConfig and Job are
what every part passes on. The report is a module of its own.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core import atomic
from obeyed_core.crossview import DEFAULT_CROSSVIEW
from obeyed_core.eval.grounding import MIN_VISIBLE_FRACTION, gt_mask, iou, target_mask
from obeyed_core.eval.protocols import Cell, build_cells, config_hash
from obeyed_core.eval.runtime import VLM_STAGES
from obeyed_core.pipeline import GrounderConfig, GrounderSpec

SCHEMA = "obeyed-paper-eval/1"
RAY_EXTRA_HINT = "install the `ray` extra: pip install 'obeyed-studio[ray]'"
#: Packages whose versions results.json records.
KEY_PACKAGES = ("obeyed-studio", "numpy", "sapien", "opencv-python-headless", "opencv-python", "torch", "mcap",
                "matplotlib", "ray")
#: Policy phases before the grasp: a base selection that misses the target then is where a failure began.
PRE_GRASP_PHASES = ("", "idle", "start", "approach", "descend")
#: A selection overlapping the ground-truth target less than this is a wrong grounding.
GROUNDING_IOU = 0.5
#: results.json is rewritten at most this often during a run (and always at its end, even when interrupted).
RESULTS_EVERY_S = 30.0


@dataclass(frozen=True)
class PaperConfig:
    """What to run. `limit` bounds the episodes run in one invocation (the rest stay for the next run)."""

    out: Path
    episodes: int = 5
    policies: tuple[str, ...] = ("expert", "grounded-geometric")
    segmenters: tuple[str, ...] = ("sim",)
    vlm: str = "oracle"
    groups: tuple[str, ...] = ("distractors", "absent", "spatial", "unseen", "background", "ablation", "grounding",
                               "runtime")
    base_seed: int = 0
    size: tuple[int, int] = (360, 270)
    shader: str = "minimal"
    max_steps: int = 300
    crossview: str = DEFAULT_CROSSVIEW
    limit: int | None = None
    workers: int = 0
    ray_address: str | None = None

    def settings(self) -> dict[str, Any]:
        """What, besides the cell and the trial, decides an episode's outcome (part of its config hash)."""
        return {"size": f"{self.size[0]}x{self.size[1]}", "shader": self.shader, "max_steps": self.max_steps,
                "crossview": self.crossview, "depth": "sim"}

    def cells(self) -> list[Cell]:
        return build_cells(policies=list(self.policies), segmenters=list(self.segmenters), vlm=self.vlm,
                           groups=self.groups)


@dataclass(frozen=True)
class Job:
    cell: Cell
    episode: int
    seed: int
    hash: str
    result: Path
    recording: Path


# --- the one episode adapter -------------------------------------------------------------------------------
class _TimedPolicy:
    """A Policy that times each act() (the policy alone: the runner grounds before it) and forwards the rest."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.act_ms: list[float] = []
        self.name, self.privileged, self.needs_grounding = inner.name, inner.privileged, inner.needs_grounding
        self.info: dict[str, Any] = inner.info

    @property
    def status(self) -> Any:
        return self.inner.status


    def reset(self, context: Any) -> None:
        self.act_ms.clear()
        self.inner.reset(context)

    def act(self, grounded: Any, obs: Any) -> np.ndarray:
        t = time.perf_counter()
        action = self.inner.act(grounded, obs)
        self.act_ms.append((time.perf_counter() - t) * 1e3)
        self.info = self.inner.info
        return action

    def close(self) -> None:  # the cache owns the inner policy
        pass


@dataclass
class _Watch:
    """What on_step collects: phase changes, the first wrong base grounding, per-cycle grounding timings."""

    phases: list[tuple[int, str]] = field(default_factory=list)
    wrong_frame: int | None = None
    stages: dict[str, list[float]] = field(default_factory=dict)
    grounding_ms: list[float] = field(default_factory=list)
    vlm_ms: float = 0.0
    vlm_calls: int = 0
    vlm_label: str = ""

    def phase(self, step: int, phase: str) -> None:
        if not self.phases or self.phases[-1][1] != phase:
            self.phases.append((step, phase))

    def grounded(self, step: int, obs: Any, g: Any, target: str | None, phase: str) -> None:
        for s, ms in g.timings.ms.items():
            self.stages.setdefault(s, []).append(ms)
        self.grounding_ms.append(g.timings.total)
        self.vlm_ms += sum(g.timings.ms.get(s, 0.0) for s in VLM_STAGES)
        self.vlm_calls, self.vlm_label = int(g.vlm_calls), str(g.vlm_label)
        if self.wrong_frame is not None or target is None or g.rejected or phase not in PRE_GRASP_PHASES:
            return
        gt = gt_mask(obs.base, target)
        if gt.sum() >= MIN_VISIBLE_FRACTION * gt.size and iou(target_mask(g.base, g.names), gt) < GROUNDING_IOU:
            self.wrong_frame = step

    def failure_frame(self, success: bool, abstained: bool, steps: int) -> int | None:
        """Where it went wrong: the first wrong base grounding; frame 0 for an abstention or a missed
        rejection (decided at the first grounding); else the start of the last phase before "done"."""
        if success:
            return None
        if self.wrong_frame is not None:
            return self.wrong_frame
        if abstained or not self.phases:
            return 0
        active = [f for f, p in self.phases if p not in ("done",)]
        return min(active[-1] if active else 0, max(steps - 1, 0))

    def runtime(self, policy_ms: list[float], wall_s: float, steps: int) -> dict[str, Any]:
        cycle = [p + g for p, g in zip(policy_ms, self.grounding_ms, strict=False)] if self.grounding_ms else policy_ms
        return {
            "stages_ms": {s: float(np.mean(v)) for s, v in self.stages.items()},
            "cycle_ms_median": float(np.median(cycle)) if cycle else None,
            "grounding_ms_median": float(np.median(self.grounding_ms)) if self.grounding_ms else None,
            "grounding_s_total": float(np.sum(self.grounding_ms)) / 1e3,
            "policy_ms_median": float(np.median(policy_ms)) if policy_ms else None,
            "vlm_calls": self.vlm_calls, "vlm_ms_total": self.vlm_ms,
            "vlm_ms_per_call": self.vlm_ms / self.vlm_calls if self.vlm_calls else 0.0,
            "vlm_label": self.vlm_label, "rollout_s": wall_s, "cycles": steps}


def _make_policy(cell: Cell, crossview: str, cache: dict) -> tuple[Any, Any]:
    """The cell's policy and, when it acts on grounded views, its grounder (built once per worker and
    reused: model-backed segmenters load once)."""
    from obeyed_core.episode.runner import build_policy

    spec = _grounder_spec(cell, crossview)
    key = (cell.policy, spec)
    if key not in cache:
        policy = build_policy(cell.policy)
        cache[key] = (policy, spec.build() if policy.needs_grounding else None)
    return cache[key]


def _grounder_spec(cell: Cell, crossview: str) -> GrounderSpec:
    """How a cell grounds: its segmenter, VLM and ablation mode over sim depth (a cache key, too)."""
    return GrounderSpec(segmenter=cell.segmenter, vlm=cell.vlm, depth="sim",
                        config=GrounderConfig(mode=cell.mode, crossview=crossview))  # type: ignore[arg-type]


def _recording(path: Path, scenario: Any, cell: Cell, *, policy: str, max_steps: int) -> Any:
    from obeyed_core.episode.meta import EpisodeMeta
    from obeyed_core.record.episodes import EpisodeRecording

    meta = EpisodeMeta.for_scenario(scenario, policy=policy, vlm=cell.vlm, segmenter=cell.segmenter,
                                    source="obeyed eval paper", max_steps=max_steps,
                                    extra={"cell": cell.slug, "mode": cell.mode})
    return EpisodeRecording(path, meta)


def run_cell_episode(world: Any, scenario: Any, cell: Cell, *, max_steps: int, recording: Path,
                     crossview: str = DEFAULT_CROSSVIEW, cache: dict | None = None) -> dict[str, Any]:
    """Run one policy episode of `cell`, recorded to `recording`; its outcome, failure frame and runtime."""
    from obeyed_core.episode.runner import EpisodeRunner

    inner, grounder = _make_policy(cell, crossview, {} if cache is None else cache)
    policy = _TimedPolicy(inner)
    rec = _recording(recording, scenario, cell, policy=cell.policy, max_steps=max_steps)
    runner = EpisodeRunner(world, scenario, policy, grounding=grounder, recording=rec, max_steps=max_steps)
    watch = _Watch()
    t0 = time.perf_counter()
    try:
        obs = runner.start()
        while not runner.done:
            step = runner.tick()
            if step.action is not None:
                i, phase = step.steps - 1, str(policy.status.phase)
                watch.phase(i, phase)
                if step.grounded is not None:
                    watch.grounded(i, obs, step.grounded, scenario.target, phase)
            obs = step.obs
    except BaseException as e:
        runner.abort(e)
        raise
    wall = time.perf_counter() - t0
    res = runner.outcome
    assert res is not None
    return {"success": bool(res.success), "abstained": bool(res.abstained), "steps": int(res.steps),
            "target": res.target, "reason": res.reason, "in_bin": list(res.in_bin),
            "failure_frame": watch.failure_frame(res.success, res.abstained, res.steps),
            "phases": watch.phases, "runtime": watch.runtime(policy.act_ms, wall, res.steps)}


def run_grounding_episode(world: Any, scenario: Any, cell: Cell, *, max_steps: int, recording: Path,
                          crossview: str = DEFAULT_CROSSVIEW, cache: dict | None = None) -> dict[str, Any]:
    """The scripted expert acts while a grounder in `cell.mode` watches (grounding isolated from the policy).

    Success: the base view selected the target (IoU >= 0.5 with ground truth) or, with no target, rejected.
    """
    from obeyed_core.eval.grounding import evaluate_episode

    cache = {} if cache is None else cache
    key = ("grounder", _grounder_spec(cell, crossview))
    if key not in cache:
        cache[key] = key[1].build()
    rec = _recording(recording, scenario, cell, policy="expert", max_steps=max_steps)
    watch = _Watch()
    step = [0]

    def on_cycle(obs: Any, g: Any) -> None:
        watch.grounded(step[0], obs, g, scenario.target, "")
        step[0] += 1

    t0 = time.perf_counter()
    ep = evaluate_episode(world, scenario, cache[key], max_steps=max_steps, on_cycle=on_cycle, recording=rec)
    wall = time.perf_counter() - t0
    ok = ep.rejection_correct if scenario.target is None else ep.base_correct
    reason = ("grounding correct" if ok else
              ("rejected a present target: " if ep.rejected else "base selection missed the target")
              if scenario.target is not None else "did not reject the absent target")
    outcome = {"success": bool(ok), "abstained": bool(ep.rejected), "steps": ep.steps, "target": scenario.target,
               "reason": reason, "in_bin": []}
    wrist = ep.wrist_ious
    return {**outcome, "failure_frame": None if ok else 0, "phases": [],
            "grounding": {"base_correct": ep.base_correct, "rejected": ep.rejected,
                          "rejection_correct": ep.rejection_correct,
                          "wrist_iou_median": float(np.median(wrist)) if wrist else None,
                          "wrist_frames_iou_ge_0_8": float(np.mean([x >= 0.8 for x in wrist])) if wrist else None,
                          "wrist_frames": len(wrist), "vlm_calls": ep.vlm_calls},
            "runtime": watch.runtime([], wall, ep.steps)}


# --- one job -----------------------------------------------------------------------------------------------
def run_job(world: Any, job: Job, cfg: PaperConfig, out: Path, cache: dict) -> dict[str, Any]:
    """Run one episode and write its result file atomically (the recording first, the result last)."""
    from obeyed_core.record.writer import part_path

    sc = job.cell.scenario.scenario_for_seed(job.seed)
    job.recording.unlink(missing_ok=True)  # a recording without a result is from a killed run: redo it
    part_path(job.recording).unlink(missing_ok=True)
    job.recording.parent.mkdir(parents=True, exist_ok=True)
    fn = run_grounding_episode if job.cell.kind == "grounding" else run_cell_episode
    t0 = time.perf_counter()
    outcome = fn(world, sc, job.cell, max_steps=cfg.max_steps, recording=job.recording, crossview=cfg.crossview,
                 cache=cache)
    result = {"schema": SCHEMA, "config_hash": job.hash, "cell": job.cell.to_dict(), "cell_id": job.cell.slug,
              "episode": job.episode, "seed": job.seed, "scenario": sc.to_dict(), **outcome,
              "recording": str(job.recording.relative_to(out)), "wall_s": time.perf_counter() - t0,
              "settings": cfg.settings(), "versions": versions()}
    atomic.write_json(job.result, result)
    return result


# --- planning ----------------------------------------------------------------------------------------------
def _load(path: Path) -> dict | None:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def plan(cfg: PaperConfig) -> tuple[list[Job], list[Job]]:
    """(jobs to run, jobs whose result is already there with a matching config hash)."""
    out = Path(cfg.out)
    todo: list[Job] = []
    done: list[Job] = []
    cells = cfg.cells()
    for i in range(cfg.episodes):  # episode 0 of every cell first: a partial run still covers the whole grid
        for cell in cells:
            seed = cell.scenario.seed(i, cfg.base_seed)
            h = config_hash(cell, episode=i, seed=seed, settings=cfg.settings())
            job = Job(cell, i, seed, h, out / "episodes" / cell.slug / f"{i:03d}.json",
                      out / "recordings" / cell.slug / f"{i:03d}.mcap")
            prev = _load(job.result) if job.result.exists() else None
            (done if prev is not None and prev.get("config_hash") == h else todo).append(job)
    return todo, done


# --- workers -----------------------------------------------------------------------------------------------
_WORLD: Any = None
_CACHE: dict = {}


def _worker_world(size: tuple[int, int], shader: str) -> Any:
    global _WORLD
    if _WORLD is None:
        from obeyed_core.sim.world import SimWorld, WorldConfig

        with contextlib.suppress(Exception):  # one OpenCV thread per worker: the workers already fill the cores
            import cv2

            cv2.setNumThreads(1)
        _WORLD = SimWorld(WorldConfig(width=size[0], height=size[1], shader=shader))  # type: ignore[arg-type]
        warm_up(_WORLD)
    return _WORLD


def warm_up(world: Any) -> None:
    """Render once so the renderer's one-time pipeline compilation stays out of the first episode's time."""
    from obeyed_core.sim.scenarios import sample_scenario

    world.reset(sample_scenario("distractors", k=0, seed=0))
    world.observe("warm-up")


def _worker_task(job: Job, cfg: PaperConfig) -> dict[str, Any]:
    return run_job(_worker_world(cfg.size, cfg.shader), job, cfg, Path(cfg.out), _CACHE)


def _run_inline(jobs: list[Job], cfg: PaperConfig, world: Any) -> Iterable[tuple[Job, dict | str]]:
    if world is None:
        world = _worker_world(cfg.size, cfg.shader)
    else:
        warm_up(world)
    cache: dict = {}
    try:
        for job in jobs:
            try:
                yield job, run_job(world, job, cfg, Path(cfg.out), cache)
            except Exception as e:
                yield job, f"{type(e).__name__}: {e}"
    finally:
        _close_all(cache)


def _close_all(cache: dict) -> None:
    for obj in cache.values():
        close = getattr(obj, "close", None)
        if close is not None:
            with contextlib.suppress(Exception):
                close()


def _run_processes(jobs: list[Job], cfg: PaperConfig) -> Iterable[tuple[Job, dict | str]]:
    ctx = multiprocessing.get_context("spawn")  # no fork: SAPIEN / the depth thread pool do not survive it
    with ProcessPoolExecutor(max_workers=cfg.workers, mp_context=ctx) as pool:
        futures: dict[Future, Job] = {pool.submit(_worker_task, j, cfg): j for j in jobs}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for f in done:
                exc = f.exception()
                yield futures[f], f.result() if exc is None else f"{type(exc).__name__}: {exc}"


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as e:
        raise RuntimeError(f"--ray needs Ray, which is not installed ({e}); {RAY_EXTRA_HINT}") from None
    return ray


def _run_ray(jobs: list[Job], cfg: PaperConfig) -> Iterable[tuple[Job, dict | str]]:
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        if cfg.ray_address == "local":
            ray.init(num_cpus=cfg.workers or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=cfg.ray_address, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_worker_task)
        refs = {task.remote(j, cfg): j for j in jobs}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in done:
                try:
                    yield refs[ref], ray.get(ref)
                except Exception as e:  # RayTaskError wraps the worker's exception
                    cause = getattr(e, "cause", None) or e
                    yield refs[ref], f"{type(cause).__name__}: {cause}"
    finally:
        if started:
            ray.shutdown()


# --- the run -----------------------------------------------------------------------------------------------
@dataclass
class PaperRun:
    ran: int
    skipped: int
    remaining: int
    failed: list[tuple[str, str]]
    results: Path
    backend: str


def run_paper(cfg: PaperConfig, *, world: Any = None, progress: bool = True,
              on_result: Callable[[dict], None] | None = None) -> PaperRun:
    """Run every episode not yet done (at most `cfg.limit`), then write results.json.

    `world`: a SimWorld to run in, in this process (workers = 0 only; tests pass their shared one).
    Worker processes are spawned: a script calling this with workers > 0 needs `if __name__ == "__main__":`.
    """
    from tqdm import tqdm

    if cfg.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {cfg.episodes}")
    if cfg.workers < 0:
        raise ValueError(f"--workers must be >= 0, got {cfg.workers}")
    if cfg.ray_address is not None:
        _import_ray()
    if world is not None:
        wc = world.config
        if (wc.width, wc.height) != tuple(cfg.size) or wc.shader != cfg.shader:
            raise ValueError(f"the given world renders {wc.width}x{wc.height} ({wc.shader}) but the run asks for "
                             f"{cfg.size[0]}x{cfg.size[1]} ({cfg.shader}); pass the world's size")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    todo, done = plan(cfg)
    if cfg.limit is not None:
        if cfg.limit < 0:
            raise ValueError(f"--limit must be >= 0, got {cfg.limit}")
        todo, rest = todo[:cfg.limit], todo[cfg.limit:]
    else:
        rest = []
    backend = "ray" if cfg.ray_address else ("processes" if cfg.workers > 0 and len(todo) > 1 else "inline")
    failed: list[tuple[str, str]] = []
    ran = 0
    last_write = time.monotonic()
    try:
        with tqdm(total=len(todo), unit="ep", desc="eval paper", file=sys.stderr, disable=not progress) as bar:
            if todo:
                runs = (_run_ray(todo, cfg) if backend == "ray" else _run_processes(todo, cfg)
                        if backend == "processes" else _run_inline(todo, cfg, world))
                for job, res in runs:
                    bar.update(1)
                    if isinstance(res, str):
                        failed.append((f"{job.cell.slug}/{job.episode:03d}", res))
                        continue
                    ran += 1
                    if on_result is not None:
                        on_result(res)
                    bar.set_postfix_str(f"{job.cell.slug[:40]} {'ok' if res['success'] else 'FAIL'}")
                    if time.monotonic() - last_write > RESULTS_EVERY_S:  # a killed run still leaves a report
                        write_results(cfg, failed=failed, remaining=len(todo) - ran - len(failed) + len(rest))
                        last_write = time.monotonic()
    finally:  # interrupted too: results.json lists every episode finished so far
        results = write_results(cfg, failed=failed, remaining=len(todo) - ran - len(failed) + len(rest))
    return PaperRun(ran, len(done), len(rest), failed, results, backend)


def collect(cfg: PaperConfig) -> list[dict]:
    """The stored results of the current grid (a file from another config is ignored, not reused)."""
    out = []
    for cell in cfg.cells():
        for i in range(cfg.episodes):
            seed = cell.scenario.seed(i, cfg.base_seed)
            h = config_hash(cell, episode=i, seed=seed, settings=cfg.settings())
            r = _load(Path(cfg.out) / "episodes" / cell.slug / f"{i:03d}.json")
            if r is not None and r.get("config_hash") == h:
                out.append(r)
    return out


@functools.cache
def versions() -> dict[str, str]:
    """Package versions and the git commit of the code this process loaded: read once, at the first call (a
    run's start), so a checkout during a run that takes hours does not relabel the results."""
    found = {}
    for name in KEY_PACKAGES:
        with contextlib.suppress(PackageNotFoundError):
            found[name] = version(name)
    with contextlib.suppress(Exception):
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        if rev.returncode == 0:
            found["git"] = rev.stdout.strip()
    return found


def machine() -> dict[str, Any]:
    return {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "processor": platform.processor() or platform.machine()}


def write_results(cfg: PaperConfig, *, failed: list[tuple[str, str]] | None = None, remaining: int = 0) -> Path:
    """results.json: config, seed scheme, versions, machine, per-cell rates and every episode."""
    from obeyed_core.eval import protocols
    from obeyed_core.eval.report import summarize_cells

    episodes = collect(cfg)
    cfg_d = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}
    cfg_d["size"] = f"{cfg.size[0]}x{cfg.size[1]}"
    doc = {"schema": SCHEMA, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "config": cfg_d,
           "settings": cfg.settings(), "seed_scheme": (protocols.__doc__ or "").split("Seed scheme")[1].strip(),
           "versions": versions(), "machine": machine(), "vlm_label": _vlm_label(cfg.vlm),
           "planned_episodes": len(cfg.cells()) * cfg.episodes, "remaining": remaining,
           "errors": [{"episode": k, "error": v} for k, v in (failed or [])],
           "cells": summarize_cells(episodes), "episodes": episodes}
    return atomic.write_json(Path(cfg.out) / "results.json", doc)


def _vlm_label(spec: str) -> str:
    return "sim oracle" if spec == "oracle" else spec
