"""The live session: one worker thread owns the SAPIEN world, the grounding module, the policy and the recorder.

SAPIEN is not safe to drive from several threads, and browser callbacks arrive on viser's thread pool, so
every change the operator asks for is queued (`call`) and applied between control ticks by the worker.
Each tick is one 0.1 s control period (the paper's 10 Hz): act (policy or teleop) on the current grounded
observation, record that step, advance physics, render both cameras, ground them, publish a `Snapshot`.
The display side only reads snapshots, so a slow browser never slows the control loop.

Episodes: pressing run (or step) starts one for the selected policy; the first accepted teleop command
starts a teleop one. An episode ends when the policy is done, at `max_steps`, when the operator resets,
changes scenario or policy, presses "end episode", or the studio stops; each becomes one MCAP file
(EpisodeRecorder) with the scenario, seed, policy and outcome.
"""

from __future__ import annotations

import contextlib
import queue
import re
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from app.policies import StudioPolicy, make_studio_policy
from app.status import LiveStatus
from app.teleop import TeleopController, TeleopResult
from obeyed_core.episode.runner import SETTLE_STEPS
from obeyed_core.record.writer import EpisodeRecorder
from obeyed_core.sim import layout
from obeyed_core.sim.scenarios import Scenario, sample_scenario
from obeyed_core.types import GroundedObservation, Observation

T = TypeVar("T")
CONTROL_PERIOD = 1.0 / layout.CONTROL_HZ
CATCH_UP = 5  # periods of lag the control loop makes up for before it gives up and re-bases its clock
DEFAULT_MAX_STEPS = 600  # 60 s at 10 Hz: twice the paper's ~30 s rollouts


@dataclass(frozen=True)
class ScenarioChoice:
    """What the operator picks in the scenario panel."""

    protocol: str = "distractors"
    k: int | None = 4
    background: str | None = None
    seed: int = 0

    def sample(self) -> Scenario:
        return sample_scenario(self.protocol, k=self.k, background=self.background, seed=self.seed)


@dataclass
class Snapshot:
    """One published tick: what the display draws. Arrays are never mutated after publishing."""

    seq: int
    obs: Observation
    grounded: GroundedObservation | None
    status: LiveStatus
    object_poses: dict[str, list[float]]
    finger: float  # finger joint position, m (0 = open)
    tcp: np.ndarray  # world-from-TCP 4 x 4 (simulated)
    scene_version: int  # bumps on every reset: the 3D view rebuilds its objects
    object_names: list[str] = field(default_factory=list)
    background: str = "none"
    seed: int = 0


class RateMeter:
    """Events per second over a sliding window (what the status panel and the tests report)."""

    def __init__(self, window_s: float = 3.0) -> None:
        self.window_s = window_s
        self._t: deque[float] = deque()
        self._lock = threading.Lock()

    def tick(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        with self._lock:
            self._t.append(now)
            while self._t and now - self._t[0] > self.window_s:
                self._t.popleft()

    def rate(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        with self._lock:
            while self._t and now - self._t[0] > self.window_s:
                self._t.popleft()
            if len(self._t) < 2:
                return 0.0
            span = max(self._t[-1] - self._t[0], 1e-9)
            return (len(self._t) - 1) / span


def _slug(s: str) -> str:
    return re.sub(r"[^a-zA-Z0-9]+", "-", s).strip("-").lower() or "x"


class LiveSession:
    """Drives the sim world at the control rate in its own thread; see the module docstring.

    Args:
        world: a SimWorld (or anything with its reset / observe / set_targets / step_control surface).
        grounder: a PerceptionGrounder.
        episodes_dir: where the MCAP episodes go.
        policy: the initial policy spec ("expert" or "openpi:HOST:PORT").
        max_steps: an episode is cut (and recorded as such) after this many control steps.
        realtime: sleep to hold the control period; tests may run as fast as the machine allows.
    """

    def __init__(self, world: Any, grounder: Any, *, episodes_dir: Path, policy: str = "expert",
                 max_steps: int = DEFAULT_MAX_STEPS, realtime: bool = True) -> None:
        self.world = world
        self.grounder = grounder
        self.episodes_dir = Path(episodes_dir)
        self.max_steps = int(max_steps)
        self.realtime = realtime
        self.teleop = TeleopController()
        self.status = LiveStatus(vlm=str(getattr(grounder, "vlm_label", "")))
        self.policy_spec = policy
        self.policy: StudioPolicy | None = None
        self.scenario: Scenario | None = None
        self.choice = ScenarioChoice()
        self.instruction = ""
        self.obs: Observation | None = None
        self.grounded: GroundedObservation | None = None
        self.recorder: EpisodeRecorder | None = None
        self.recorder_kind = ""  # "policy" | "teleop"
        self.episode_step = 0
        self.step = 0
        self.mode = "paused"  # running | paused
        self._step_pending = False
        self._settle = 0
        self._pending_pose: np.ndarray | None = None
        self._pose_lock = threading.Lock()
        self._cmds: queue.Queue[tuple[Callable[[], Any], Future]] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cond = threading.Condition()
        self._snapshot: Snapshot | None = None
        self._seq = 0
        self._scene_version = 0
        self.tick_rate = RateMeter()
        self.tick_ms: deque[float] = deque(maxlen=50)
        self.on_teleop: list[Callable[[TeleopResult], None]] = []
        self.on_episode_end: list[Callable[[Path, dict[str, Any]], None]] = []
        self.errors: deque[str] = deque(maxlen=100)  # recent operator-facing errors, newest last

    # ------------------------------------------------------------------------------------------ thread
    def start(self, choice: ScenarioChoice | None = None) -> None:
        """Reset to `choice` (synchronously, so the first snapshot exists) and start the control loop."""
        self.policy = make_studio_policy(self.policy_spec)
        self.status.policy = self.policy.name
        self._reset(choice or self.choice)
        self._thread = threading.Thread(target=self._run, name="obeyed-live", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the loop and finish any open episode (its file stays valid)."""
        if self._thread is not None and self._thread.is_alive():
            with contextlib.suppress(Exception):
                self.call(lambda: self._finish_episode("studio stopped"), timeout=timeout)
            self._stop.set()
            self._thread.join(timeout)
        else:
            self._finish_episode("studio stopped")
        with self._cond:
            self._cond.notify_all()

    def call(self, fn: Callable[[], T], *, timeout: float | None = 30.0) -> T:
        """Run `fn` on the worker between ticks and return its result (directly when already on it)."""
        if threading.current_thread() is self._thread or self._thread is None or not self._thread.is_alive():
            return fn()
        fut: Future = Future()
        self._cmds.put((fn, fut))
        return fut.result(timeout=timeout)

    def _drain(self) -> None:
        while True:
            try:
                fn, fut = self._cmds.get_nowait()
            except queue.Empty:
                return
            try:
                fut.set_result(fn())
            except BaseException as e:  # the caller sees the error; the loop goes on
                self._note_error(f"{type(e).__name__}: {e}")
                fut.set_exception(e)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            t0 = time.monotonic()
            self._drain()
            if self._stop.is_set():
                break
            try:
                self._tick()
            except Exception as e:  # keep the studio alive; the operator sees the error
                self._note_error(f"tick failed: {type(e).__name__}: {e}")
                traceback.print_exc()
                self.mode = "paused"
                self._publish()
            self.tick_ms.append((time.monotonic() - t0) * 1e3)
            self.tick_rate.tick()
            if self.realtime:
                # Keep the 10 Hz clock through an occasional slow tick: up to CATCH_UP periods late, the
                # next ticks run back to back until the loop is on schedule again (the average holds).
                next_t = max(next_t + CONTROL_PERIOD, time.monotonic() - CATCH_UP * CONTROL_PERIOD)
                time.sleep(max(0.0, next_t - time.monotonic()))

    def _note_error(self, msg: str) -> None:
        self.errors.append(msg)
        self.status.message = msg

    # ------------------------------------------------------------------------------------------ snapshots
    def latest(self) -> Snapshot | None:
        return self._snapshot

    def wait_snapshot(self, after_seq: int, timeout: float = 1.0) -> Snapshot | None:
        """The first snapshot newer than `after_seq` (None on timeout or stop)."""
        with self._cond:
            self._cond.wait_for(lambda: self._stop.is_set() or (self._snapshot is not None
                                                                 and self._snapshot.seq > after_seq), timeout)
            s = self._snapshot
        return s if s is not None and s.seq > after_seq else None

    def _publish(self) -> None:
        w = self.world
        self.status.mode = "teleop" if self.recorder_kind == "teleop" and self.mode != "running" else self.mode
        self.status.step, self.status.episode_step = self.step, self.episode_step
        self.status.phase = self.policy.phase if self.policy is not None and self.recorder_kind == "policy" else (
            "teleop" if self.recorder_kind == "teleop" else "-")
        self.status.recording = str(self.recorder.path) if self.recorder is not None else ""
        self.status.rates_hz["sim"] = round(self.tick_rate.rate(), 2)
        assert self.obs is not None
        snap = Snapshot(
            seq=self._seq + 1, obs=self.obs, grounded=self.grounded,
            status=LiveStatus(**{k: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v)
                                 for k, v in vars(self.status).items()}),
            object_poses=w.object_poses(), finger=float(np.mean(w.finger_positions)), tcp=np.asarray(w.tcp_pose),
            scene_version=self._scene_version, object_names=list(w.object_names),
            background=self.scenario.background if self.scenario else "none",
            seed=self.scenario.seed if self.scenario else 0)
        with self._cond:
            self._seq = snap.seq
            self._snapshot = snap
            self._cond.notify_all()

    # ------------------------------------------------------------------------------------------ one tick
    def _tick(self) -> None:
        action: np.ndarray | None = None
        pose = self._take_pose()
        if pose is not None:
            self._teleop_pose(pose)
        if self.mode == "running" or self._step_pending:
            action = self._policy_action()
        elif self.recorder_kind == "teleop":
            action = self.teleop.next_target(self.world.joint_positions)
        if action is not None:
            self.world.set_targets(action)
            self._record(action)
        self.world.step_control()
        self.step += 1
        self._observe()
        if self.recorder is not None and self.episode_step >= self.max_steps:
            self._finish_episode(f"cut at max_steps={self.max_steps}")
        self._publish()

    def _observe(self) -> None:
        self.obs = self.world.observe(self.instruction)
        if self.grounded is not None:
            try:
                self.grounded = self.grounder.step(self.obs)
            except Exception as e:
                self._note_error(f"grounding failed: {type(e).__name__}: {e}")
                self.grounded = None
        self.status.update_from(self.grounded)
        if self.grounded is None:
            self.status.instruction = self.instruction

    def _ground(self) -> None:
        """Ground from scratch on the current observation (scenario reset, instruction change, ground now)."""
        assert self.obs is not None
        self.obs.instruction = self.instruction
        if not self.instruction.strip():
            self.grounded = None
        else:
            try:
                self.grounded = self.grounder.start(self.instruction, self.obs)
            except Exception as e:
                self._note_error(f"grounding failed: {type(e).__name__}: {e}")
                self.grounded = None
        self.status.update_from(self.grounded)
        self.status.instruction = self.instruction

    def _policy_action(self) -> np.ndarray | None:
        assert self.policy is not None and self.obs is not None
        self._step_pending = False
        if self.recorder_kind != "policy":
            self._finish_episode("operator switched to the policy")
            self.policy.reset(self.world, self.scenario, self.instruction)
            self._begin_episode("policy", self.policy.name)
            self._settle = 0
        if self.policy.done:
            # As run_episode: let a dropped object come to rest for SETTLE_STEPS periods, then judge.
            self._settle += 1
            if self._settle >= SETTLE_STEPS:
                self._finish_episode("policy done")
            return None
        return self.policy.act(self.grounded, self.obs)

    def _record(self, action: np.ndarray) -> None:
        if self.recorder is None:
            return
        assert self.obs is not None
        self.recorder.add_step(self.episode_step * CONTROL_PERIOD, self.obs, self.grounded, action,
                               T_world_tcp=np.asarray(self.world.tcp_pose))
        self.episode_step += 1

    # ------------------------------------------------------------------------------------------ episodes
    def _begin_episode(self, kind: str, policy_name: str) -> None:
        sc = self.scenario
        assert sc is not None
        stamp = time.strftime("%Y%m%d-%H%M%S")
        base = f"{stamp}_{_slug(policy_name)}_{sc.protocol}-k{sc.k}-s{sc.seed}"
        path = self.episodes_dir / f"{base}.mcap"
        n = 1
        while path.exists() or path.with_name(path.name + ".part").exists():
            n += 1
            path = self.episodes_dir / f"{base}-{n}.mcap"
        meta = {
            "scenario": sc.to_dict(), "protocol": sc.protocol, "k": sc.k, "background": sc.background,
            "seed": sc.seed, "instruction": self.instruction, "target": sc.target, "policy": policy_name,
            "controller": kind, "vlm": self.status.vlm, "source": "obeyed studio",
            "control_hz": layout.CONTROL_HZ, "image_size": [int(self.obs.base.width), int(self.obs.base.height)]
            if self.obs is not None else None,
        }  # fmt: skip
        self.recorder = EpisodeRecorder(path, meta)
        self.recorder_kind = kind
        self.episode_step = 0

    def _finish_episode(self, ended_by: str) -> Path | None:
        rec = self.recorder
        if rec is None:
            return None
        self.recorder, kind = None, self.recorder_kind
        self.recorder_kind = ""
        abstained = bool(self.policy.abstained) if kind == "policy" and self.policy is not None else False
        outcome: dict[str, Any] = {"ended_by": ended_by, "abstained": abstained, "controller": kind}
        if kind == "policy" and self.policy is not None and self.policy.reason:
            outcome["policy_reason"] = self.policy.reason
        try:
            ev = self.world.evaluate(self.scenario, abstained=abstained)
            outcome |= {"success": bool(ev.success), "reason": ev.reason, "in_bin": list(ev.in_bin)}
        except Exception as e:
            outcome |= {"success": False, "reason": f"evaluation failed: {e}"}
        path = rec.finish(outcome)
        self.status.last_episode = str(path)
        self.status.last_outcome = ("success" if outcome.get("success") else "failure") + f" ({outcome['reason']})"
        self.episode_step = 0
        if kind == "policy":
            self.mode = "paused"
        for cb in list(self.on_episode_end):
            with contextlib.suppress(Exception):
                cb(path, outcome)
        return path

    # ------------------------------------------------------------------------------------------ teleop
    def _take_pose(self) -> np.ndarray | None:
        with self._pose_lock:
            p, self._pending_pose = self._pending_pose, None
        return p

    def _start_teleop(self) -> None:
        if self.mode == "running":
            self.mode = "paused"
        if self.recorder_kind != "teleop":
            self._finish_episode("operator took over (teleop)")
            self.teleop.reset()
            self.teleop.gripper = float(self.world.gripper_command)
            self._begin_episode("teleop", "teleop")

    def _teleop_pose(self, T: np.ndarray) -> TeleopResult:
        res = self.teleop.request(T, self.world.joint_positions)
        if res.ok:
            self._start_teleop()
            # _start_teleop resets the controller on a new episode: re-apply the accepted goal.
            self.teleop.goal = res.goal.copy()
            self.status.message = ""
        else:
            self.status.message = res.message
        for cb in list(self.on_teleop):
            with contextlib.suppress(Exception):
                cb(res)
        return res

    # ------------------------------------------------------------------------------------------ operator API
    def teleop_pose(self, T_world_tcp: np.ndarray) -> None:
        """Queue a gizmo pose; the worker solves IK for the latest one at the next tick (coalesced)."""
        with self._pose_lock:
            self._pending_pose = np.asarray(T_world_tcp, np.float64).copy()

    def teleop_pose_now(self, T_world_tcp: np.ndarray) -> TeleopResult:
        """Solve one gizmo pose on the worker and return the result (tests, scripted teleop)."""
        return self.call(lambda: self._teleop_pose(np.asarray(T_world_tcp, np.float64)))

    def set_gripper(self, closed: bool) -> None:
        def fn() -> None:
            self._start_teleop()
            self.teleop.gripper = 1.0 if closed else 0.0
        self.call(fn)

    def reset_scenario(self, choice: ScenarioChoice) -> Scenario:
        return self.call(lambda: self._reset(choice))

    def reset(self) -> Scenario:
        """Rebuild the current scenario (same seed)."""
        return self.call(lambda: self._reset(self.choice))

    def _reset(self, choice: ScenarioChoice) -> Scenario:
        sc = choice.sample()  # fails before anything is torn down when the choice is invalid
        self._finish_episode("reset by operator")
        self.mode, self._step_pending = "paused", False
        self.choice, self.scenario = choice, sc
        self.world.reset(sc)
        self.teleop.reset()
        self.instruction = sc.instruction
        self.status.scenario = {"protocol": sc.protocol, "k": sc.k, "background": sc.background, "seed": sc.seed,
                                "target": sc.target, "objects": sc.names}
        self.status.message = ""
        self._scene_version += 1
        self.obs = self.world.observe(self.instruction)
        self._ground()
        self._publish()
        return sc

    def ground_now(self, instruction: str | None = None) -> GroundedObservation | None:
        """Ground from scratch now (with a new instruction when given), in one step of the worker."""
        def fn() -> GroundedObservation | None:
            if instruction is not None:
                self.instruction = instruction.strip()
            self._ground()
            self._publish()
            return self.grounded
        return self.call(fn)

    def set_policy(self, spec: str) -> str:
        def fn() -> str:
            policy = make_studio_policy(spec)  # a bad spec raises here and changes nothing
            self._finish_episode("policy changed")
            self.mode = "paused"
            self.policy, self.policy_spec = policy, spec
            self.status.policy = policy.name
            return policy.name
        return self.call(fn)

    def run(self) -> None:
        def fn() -> None:
            self.mode = "running"
        self.call(fn)

    def pause(self) -> None:
        def fn() -> None:
            self.mode = "paused"
        self.call(fn)

    def step_once(self) -> None:
        """One policy step at the next tick, then paused."""
        def fn() -> None:
            self.mode = "paused"
            self._step_pending = True
        self.call(fn)

    def end_episode(self) -> Path | None:
        return self.call(lambda: self._finish_episode("ended by operator"))
