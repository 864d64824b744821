"""Batch grounding of recorded episodes (`obeyed ground-episodes`): the offline pass that turns demos into
the grounded views a VLA is fine-tuned on, as the authors' batch script does for their demo videos.

Each input episode is grounded frame by frame, in order, by one grounding session (so tracking and the
re-grounding gate behave as they do online), and written to a new MCAP episode of the same name in
`out_dir` through EpisodeRecorder: the grounded channels filled, everything else (cameras, depth, ground-truth
segmentation, calibration, transforms, joint states, actions, outcome) carried over. Camera colour is
decoded and re-encoded as JPEG by the recorder, the one lossy step; depth, segmentation and all numbers are
exact.

Episodes are independent, frames within one are not (the tracker carries state), so the work is spread
per episode: over local processes (spawned, one PerceptionGrounder each, reused across episodes) or over
Ray tasks with `ray_address`. Resumable: an output that is a finished recording made by this command
from the same input, with all its frames, is skipped; a ".part" left by a killed run is removed and redone.

Why one module of ~400 lines: it is one command, grounding one episode and spreading many over this process,
local processes or Ray; the plan, the resume check and the report are shared by all three ways.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import queue
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from obeyed_core.pipeline import GrounderSpec, PerceptionGrounder
from obeyed_core.record import EpisodeReader, EpisodeRecorder, list_episodes
from obeyed_core.record.catalog import summarize_episode
from obeyed_core.record.writer import part_path
from obeyed_core.types import VIEWS, GroundedObservation, SegInfo, View

RAY_EXTRA_HINT = "install the `ray` extra: pip install 'obeyed-studio[ray]'"
#: What a grounded output's meta carries, so a later run can tell its own finished outputs apart.
SOURCE_KEY = "grounded_from"
#: Layers copied from the input; its old grounding (if any) is replaced, not copied.
COPY_LAYERS: tuple[str, ...] = ("rgb", "depth", "seg", "calibration", "tf", "instruction", "action", "joint_states")


@dataclass
class EpisodeResult:
    """One grounded episode."""

    source: Path
    output: Path
    frames: int
    seconds: float
    vlm_calls: int
    vlm_label: str
    rejected: bool
    reason: str = ""


@dataclass
class BatchReport:
    """What `ground_episodes` did. `frames_per_s` is frames grounded in this run over its wall time."""

    episodes: int
    frames: int
    seconds: float
    frames_per_s: float
    skipped: list[Path]  # inputs whose finished output was already there (resumed runs)
    results: list[EpisodeResult] = field(default_factory=list)
    failed: list[tuple[Path, str]] = field(default_factory=list)
    ignored: list[tuple[Path, str]] = field(default_factory=list)  # inputs that are not finished recordings
    backend: str = "processes"  # "processes", "inline", "ray", or "none" when nothing was left to do
    workers: int = 1

    def text(self) -> str:
        labels = sorted({r.vlm_label for r in self.results if r.vlm_label})
        lines = [
            f"grounded {self.episodes} episodes, {self.frames} frames in {self.seconds:.1f} s: "
            f"{self.frames_per_s:.1f} frames/s ({self.backend}, {self.workers} workers"
            + (f"; vlm: {', '.join(labels)}" if labels else "") + ")"
            + (f"; {len(self.skipped)} already done, skipped" if self.skipped else ""),
        ]
        lines += [f"  rejected: {r.source.name}: {r.reason}" for r in self.results if r.rejected]
        lines += [f"  ignored {p}: {why}" for p, why in self.ignored]
        lines += [f"  FAILED {p}: {why}" for p, why in self.failed]
        return "\n".join(lines)


# --- one episode ---------------------------------------------------------------------------------------------
def ground_episode(
    source: str | Path,
    output: str | Path,
    *,
    grounder: PerceptionGrounder | None = None,
    spec: GrounderSpec | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> EpisodeResult:
    """Ground every frame of `source` into a new episode at `output` (an ".mcap" path that must not exist).

    On any error the partial output is removed, so a failed episode is never mistaken for a finished one.
    """
    source, output = Path(source), Path(output)
    if output.exists() or part_path(output).exists():
        raise FileExistsError(f"{output} (or its .part) exists; ground_episode never overwrites")
    spec = spec or GrounderSpec()
    own = grounder is None
    g = spec.build() if grounder is None else grounder
    t0 = time.perf_counter()
    try:
        with EpisodeReader(source) as ep:
            if ep.status != "ok" or ep.outcome is None:
                raise ValueError(f"{source} is not a finished recording (recover it first)")
            with EpisodeRecorder(output, _grounded_meta(ep, source, spec, g)) as rec:
                go = _ground_frames(ep, g, rec, source, on_frame)
                seconds = time.perf_counter() - t0
                calls, rejected, reason = (go.vlm_calls, bool(go.rejected), go.reason) if go else (0, False, "")
                summary = {"frames": len(ep), "seconds": round(seconds, 3), "vlm_label": g.vlm_label,
                           "vlm_calls": calls, "rejected": rejected, "reason": reason}
                rec.finish({**ep.outcome, "grounding": summary})
            return EpisodeResult(source, output, len(ep), seconds, calls, g.vlm_label, rejected, reason)
    except BaseException:
        # The recorder finishes a file on the way out of its block even on error: not a result to keep.
        output.unlink(missing_ok=True)
        part_path(output).unlink(missing_ok=True)
        raise
    finally:
        if own:
            g.close()


def _grounded_meta(ep: EpisodeReader, source: Path, spec: GrounderSpec, g: PerceptionGrounder) -> dict[str, Any]:
    """The source's episode metadata for the grounded copy: its own recording keys dropped, the source file
    and the grounder's settings added, so the copy says where it came from and how it was grounded."""
    meta = {k: v for k, v in ep.meta.items() if k not in ("format", "start_time_ns")}
    meta[SOURCE_KEY] = source.name
    meta["grounding"] = {**spec.describe(), "vlm_label": g.vlm_label}
    return meta


def _ground_frames(
    ep: EpisodeReader, g: PerceptionGrounder, rec: EpisodeRecorder, source: Path,
    on_frame: Callable[[int], None] | None,
) -> GroundedObservation | None:
    """Step one grounding session through every frame of `ep` and record each step; returns the last
    grounded observation (None for an episode without frames). The session starts on the first frame, with
    its instruction or else the episode's."""
    instruction = str(ep.meta.get("instruction") or "")
    go = None
    session = None
    final_ids = _final_seg_ids(ep)
    for i in range(len(ep)):
        fr = ep.frame(i, include=COPY_LAYERS)
        for view in VIEWS:
            rv = fr.view(view)
            if rv.seg is not None and rv.seg_ids is None:
                rv.seg_ids = final_ids.get(view)
        obs = fr.observation()
        if session is None:
            instruction = fr.instruction or instruction
            if not instruction:
                raise ValueError(f"{source.name}: no instruction to ground")
            session = g.begin(instruction)
        go = session.step(obs)
        rec.add_step(fr.stamp, obs, go, fr.action, T_world_tcp=fr.transforms.get("tcp"))
        if on_frame is not None:
            on_frame(1)
    return go


def _final_seg_ids(ep: EpisodeReader) -> dict[View, dict[int, SegInfo]]:
    """Each view's id map from the "segmentation" metadata the recorder writes at finish.

    A fallback for a frame whose seg came without ids: when both views' maps change in one step the writer
    logs two /segmentation_info messages at the same log time and the reader keeps only the first (the
    base view's), so the wrist view's ids of step 0 are otherwise lost.
    """
    md = ep.metadata.get("segmentation")
    if not md:
        return {}
    try:
        views = json.loads(md["json"]) if "json" in md else {k: json.loads(v) for k, v in md.items()}
        return {v: {int(d["id"]): SegInfo(str(d["name"]), d["kind"]) for d in views[v]} for v in VIEWS if v in views}
    except (ValueError, KeyError, TypeError):
        return {}


def is_done(source: Path, output: Path, source_frames: int) -> bool:
    """Whether `output` is a finished grounding of `source` (made by this module, every frame, an outcome)."""
    if not output.exists():
        return False
    s = summarize_episode(output)
    return (s.status == "ok" and s.outcome is not None and "grounding" in s.outcome
            and s.meta.get(SOURCE_KEY) == source.name and s.frames == source_frames)


# --- workers -------------------------------------------------------------------------------------------------
_PROGRESS: Any = None  # this worker process's progress queue
_GROUNDERS: dict[GrounderSpec, PerceptionGrounder] = {}


def _init_worker(progress: Any) -> None:
    global _PROGRESS
    _PROGRESS = progress
    with contextlib.suppress(Exception):  # one OpenCV thread per worker: the workers already fill the cores
        import cv2

        cv2.setNumThreads(1)


def _cached_grounder(spec: GrounderSpec) -> PerceptionGrounder:
    g = _GROUNDERS.get(spec)
    if g is None:
        g = _GROUNDERS[spec] = spec.build()
    return g


def _process_task(source: str, output: str, spec: GrounderSpec) -> EpisodeResult:
    report = _PROGRESS.put if _PROGRESS is not None else None
    return ground_episode(source, output, grounder=_cached_grounder(spec), spec=spec, on_frame=report)


def _ray_task(source: str, output: str, spec: GrounderSpec, progress: Any) -> EpisodeResult:
    _init_worker(None)
    return ground_episode(source, output, grounder=_cached_grounder(spec), spec=spec,
                          on_frame=progress.put if progress is not None else None)


# --- scheduling ----------------------------------------------------------------------------------------------
@dataclass
class _Job:
    source: Path
    output: Path
    frames: int


def _plan(episodes_dir: Path, out_dir: Path) -> tuple[list[_Job], list[Path], list[tuple[Path, str]]]:
    jobs: list[_Job] = []
    skipped: list[Path] = []
    ignored: list[tuple[Path, str]] = []
    for s in list_episodes(episodes_dir):
        if s.status != "ok" or s.outcome is None:
            ignored.append((s.path, f"{s.status} recording; recover it with `obeyed episodes check --recover`"))
            continue
        if s.frames == 0:
            ignored.append((s.path, "no frames"))
            continue
        output = out_dir / s.path.name
        if is_done(s.path, output, s.frames):
            skipped.append(s.path)
            continue
        if output.exists():
            made_here = summarize_episode(output).meta.get(SOURCE_KEY) == s.path.name
            if not made_here:
                ignored.append((s.path, f"{output} exists and was not made by ground-episodes from it; "
                                        "remove it to ground this episode"))
                continue
            output.unlink()  # ours but incomplete (an error, or a different input): redo it
        part_path(output).unlink(missing_ok=True)  # a run killed mid-episode
        jobs.append(_Job(s.path, output, s.frames))
    return jobs, skipped, ignored


def _drain(q: Any, bar: tqdm) -> None:
    n = 0
    with contextlib.suppress(queue.Empty, EOFError, OSError):
        while True:
            n += int(q.get_nowait())
    if n:
        bar.update(n)


def _run_inline(jobs: list[_Job], spec: GrounderSpec, bar: tqdm) -> Iterable[tuple[_Job, EpisodeResult | str]]:
    g: PerceptionGrounder | None = None
    try:
        for job in jobs:
            try:  # a grounder that cannot be built fails each episode, as it does in a worker process
                g = g or spec.build()
                yield job, ground_episode(job.source, job.output, grounder=g, spec=spec, on_frame=bar.update)
            except Exception as e:
                yield job, f"{type(e).__name__}: {e}"
    finally:
        if g is not None:
            g.close()


def _run_processes(jobs: list[_Job], spec: GrounderSpec, workers: int,
                   bar: tqdm) -> Iterable[tuple[_Job, EpisodeResult | str]]:
    ctx = multiprocessing.get_context("spawn")  # no fork: the parent may hold threads (depth pool, viser)
    progress = ctx.Queue()
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(progress,)) as pool:
        futures: dict[Future[EpisodeResult], _Job] = {
            pool.submit(_process_task, str(j.source), str(j.output), spec): j for j in jobs}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(progress, bar)
            for f in done:
                exc = f.exception()
                yield futures[f], f.result() if exc is None else f"{type(exc).__name__}: {exc}"
    _drain(progress, bar)


def _import_ray() -> Any:
    """Ray, imported only when asked for: it is an optional extra."""
    try:
        import ray
    except ImportError as e:
        raise RuntimeError(f"--ray needs Ray, which is not installed ({e}); {RAY_EXTRA_HINT}") from None
    return ray


def _run_ray(jobs: list[_Job], spec: GrounderSpec, workers: int | None, address: str,
             bar: tqdm) -> Iterable[tuple[_Job, EpisodeResult | str]]:
    ray = _import_ray()
    from ray.util.queue import Queue as RayQueue

    started = not ray.is_initialized()
    if started:
        if address == "local":  # a fresh single-machine cluster, sized like the process pool
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        else:  # "auto" (the cluster this machine belongs to), "host:port" or "ray://host:port"
            ray.init(address=address, log_to_driver=False)
    try:
        progress = RayQueue()
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        refs = {task.remote(str(j.source), str(j.output), spec, progress): j for j in jobs}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.2)
            _drain(progress, bar)
            for ref in done:
                try:
                    yield refs[ref], ray.get(ref)
                except Exception as e:  # RayTaskError wraps the worker's exception and traceback
                    cause = getattr(e, "cause", None) or e
                    yield refs[ref], f"{type(cause).__name__}: {cause}"
        _drain(progress, bar)
    finally:
        if started:
            ray.shutdown()


def ground_episodes(
    episodes_dir: str | Path,
    out_dir: str | Path,
    *,
    spec: GrounderSpec | None = None,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
) -> BatchReport:
    """Ground every frame of every finished episode in `episodes_dir` into `out_dir` (one file per input).

    Args:
        episodes_dir: folder of recorded episodes (*.mcap).
        out_dir: where the grounded episodes go (same file names); must not be `episodes_dir`.
        spec: how to ground (backend spec strings and the GrounderConfig); GrounderSpec() when None.
        workers: local processes (default: the CPU count, at most one per episode); 0 grounds in this
            process. With Ray, the CPUs of a local cluster (`ray_address="local"`).
        ray_address: distribute episodes as Ray tasks: "local" (start a cluster here), "auto" (join the one
            this machine is part of) or "host:port" / "ray://host:port". Every node needs obeyed-studio
            installed and the two folders at the same paths (shared storage).
        progress: a progress bar over frames and the throughput summary on stderr.

    Worker processes are spawned, so a script that calls this must guard its entry point with
    `if __name__ == "__main__":` (the `obeyed` command does).
    """
    t0 = time.perf_counter()
    src, out = Path(episodes_dir), Path(out_dir)
    _check_arguments(src, out, workers, ray_address)
    spec = spec or GrounderSpec()
    jobs, skipped, ignored = _plan(src, out)
    backend, n_workers = _choose_backend(len(jobs), workers, ray_address)
    with tqdm(total=sum(j.frames for j in jobs), unit="frame", desc="ground episodes",
              disable=not progress) as bar:
        results, failed = _run_jobs(jobs, spec, backend, n_workers, workers, ray_address, bar)
    seconds = time.perf_counter() - t0
    frames = sum(r.frames for r in results)
    report = BatchReport(episodes=len(results), frames=frames, seconds=seconds,
                         frames_per_s=frames / seconds if seconds > 0 else 0.0, skipped=skipped,
                         results=results, failed=failed, ignored=ignored, backend=backend, workers=n_workers)
    if progress:
        print(report.text(), file=sys.stderr)
    return report


def _check_arguments(src: Path, out: Path, workers: int | None, ray_address: str | None) -> None:
    """Refuse a bad batch before any episode is read (creating `out` if it is missing): a missing input
    folder, an output folder that is the input, a negative worker count, Ray asked for but not installed."""
    if not src.is_dir():
        raise NotADirectoryError(f"{src} is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    if src.resolve() == out.resolve():
        raise ValueError("out_dir must differ from episodes_dir: grounded episodes keep the input file names")
    if workers is not None and workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    if ray_address is not None:
        _import_ray()  # fail before touching any file


def _choose_backend(n_jobs: int, workers: int | None, ray_address: str | None) -> tuple[str, int]:
    """(backend, workers) for `n_jobs` episodes: Ray when an address is given, this process for one episode
    or `workers=0` (no spawn cost), else local processes, never more than there are episodes."""
    if not n_jobs:
        return "none", 0
    if ray_address is not None:
        return "ray", workers or os.cpu_count() or 1
    if workers == 0 or (workers is None and n_jobs <= 1):
        return "inline", 1
    return "processes", max(1, min(workers or os.cpu_count() or 1, n_jobs))


def _run_jobs(
    jobs: list[_Job], spec: GrounderSpec, backend: str, n_workers: int, workers: int | None,
    ray_address: str | None, bar: tqdm,
) -> tuple[list[EpisodeResult], list[tuple[Path, str]]]:
    """Run every job on `backend`; (results, failures as (source, why)) in the order they finish."""
    results: list[EpisodeResult] = []
    failed: list[tuple[Path, str]] = []
    if not jobs:
        return results, failed
    if backend == "ray":
        runs = _run_ray(jobs, spec, workers, str(ray_address), bar)
    elif backend == "inline":
        runs = _run_inline(jobs, spec, bar)
    else:
        runs = _run_processes(jobs, spec, n_workers, bar)
    for job, res in runs:
        if isinstance(res, EpisodeResult):
            results.append(res)
        else:
            failed.append((job.source, res))
    return results, failed
