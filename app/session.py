"""The live session: one worker thread owns the SAPIEN world, the grounding module, the policy and the recorder.

SAPIEN is not safe to drive from several threads, and browser callbacks arrive on viser's thread pool, so
every change the operator asks for is queued (`call` / `submit`) and applied between control ticks by the
worker. While an episode runs, each tick is one `EpisodeRunner.tick()` (one 0.1 s control period at the
paper's 10 Hz: ground, act, record, step, observe; then the settle phase and the judgement). Between
episodes the worker only observes and grounds, for the display. The display side reads only frozen
`Snapshot`s; session events (teleop refusals, saved episodes) reach listeners through a queue served by
their own thread, never on the control thread, so a slow listener (the rollout catalog) never slows it.

Episodes: pressing run (or step) starts one for the selected policy; the first accepted teleop command
starts a teleop one. Every episode starts from a fresh reset of the chosen scenario. An episode ends when
the policy is done, at the step limit (the outcome says "cut at limit"), when the operator resets,
changes scenario or policy, presses "end episode", or the studio stops; each becomes one MCAP file with
the typed EpisodeMeta and Outcome.

Why one module of ~600 lines: it is one class, the worker that owns the world. Every public method is an
operator command queued to that one thread, and the episode loop and the teleop commands share its private
state (runner, recorder, world), so a split would only pass that state across a module boundary.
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

from app.status import LiveStatus
from app.teleop import TeleopController, TeleopPolicy, TeleopResult
from obeyed_core.episode.meta import EpisodeMeta, Outcome
from obeyed_core.episode.runner import EpisodeRunner, build_policy
from obeyed_core.eval.grounding import visible_unselected
from obeyed_core.policy.base import Policy
from obeyed_core.record.episodes import EpisodeRecording
from obeyed_core.segment import make_segmenter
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


@dataclass(frozen=True)
class Snapshot:
    """One published tick: everything the display draws. Never mutated after publishing."""

    seq: int
    obs: Observation
    grounded: GroundedObservation | None
    status: LiveStatus  # a private copy: the worker keeps mutating its own
    object_poses: dict[str, list[float]]
    finger: float  # finger joint position, m (0 = open)
    tcp: np.ndarray  # world-from-TCP 4 x 4 (simulated)
    scene_version: int  # bumps on every reset: the 3D view rebuilds its objects
    object_names: list[str] = field(default_factory=list)
    background: str = "none"
    seed: int = 0
    teleop_active: bool = False  # a teleop episode is running
    teleop_at_goal: bool = True  # the arm has reached the operator's last accepted pose
    in_bin: tuple[str, ...] = ()  # objects in the bin now (the Teleop tab's live success read-out)


@dataclass(frozen=True)
class SessionEvent:
    """What listeners hear about, on the event thread: a teleop result or a saved episode."""

    kind: str  # "teleop" | "episode_end"
    teleop: TeleopResult | None = None
    path: Path | None = None
    outcome: Outcome | None = None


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


def _jog_vector(dxyz_m: tuple[float, float, float], dyaw_deg: float) -> np.ndarray:
    d = np.array([*dxyz_m, dyaw_deg], np.float64)
    if d.shape != (4,) or not np.all(np.isfinite(d)):
        raise ValueError(f"a jog is 3 finite metres and a finite yaw in degrees, got {dxyz_m!r}, {dyaw_deg!r}")
    return d


def _slug(s: str) -> str:
    return re.sub(r"[^a-zA-Z0-9]+", "-", s).strip("-").lower() or "x"


class LiveSession:
    """Drives the sim world at the control rate in its own thread; see the module docstring.

    Args:
        world: a SimWorld (or anything with its reset / observe / set_targets / step_control surface).
        grounder: a PerceptionGrounder.
        episodes_dir: where the MCAP episodes go.
        policy: the initial policy spec ("expert" or "openpi:HOST:PORT").
        max_steps: an episode is cut (and its outcome says "cut at limit") after this many control steps.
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
        self.segmenter_spec = str(getattr(getattr(grounder, "segmenter", None), "name", ""))
        self.policy: Policy | None = None
        self.scenario: Scenario | None = None
        self.choice = ScenarioChoice()
        self.instruction = ""
        self.obs: Observation | None = None
        self.grounded: GroundedObservation | None = None
        self.grounding: Any = None  # the GroundingSession the display steps (the runner's, during an episode)
        self.runner: EpisodeRunner | None = None
        self.recorder_kind = ""  # "policy" | "teleop" while an episode runs
        self.step = 0
        self.mode = "paused"  # running | paused
        self._step_pending = False
        self._pending_pose: np.ndarray | None = None
        self._pending_jog: np.ndarray | None = None  # summed (dx, dy, dz m, dyaw deg) of queued jogs
        self._pose_lock = threading.Lock()
        self._cmds: queue.Queue[tuple[Callable[[], Any], Future]] = queue.Queue()
        self._closed = False
        self._cmd_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cond = threading.Condition()
        self._snapshot: Snapshot | None = None
        self._seq = 0
        self._scene_version = 0
        self.tick_rate = RateMeter()
        self.tick_ms: deque[float] = deque(maxlen=50)
        self.on_teleop: list[Callable[[TeleopResult], None]] = []
        self.on_episode_end: list[Callable[[Path, Outcome], None]] = []
        self._events: queue.Queue[SessionEvent | None] = queue.Queue()
        self._event_thread: threading.Thread | None = None
        self.errors: deque[str] = deque(maxlen=100)  # recent operator-facing errors, newest last

    @property
    def episode_step(self) -> int:
        return self.runner.steps if self.runner is not None else 0

    @property
    def recorder(self) -> EpisodeRecording | None:
        """The recording of the running episode (None between episodes)."""
        return self.runner.recording if self.runner is not None else None  # type: ignore[return-value]

    # ------------------------------------------------------------------------------------------ thread
    def start(self, choice: ScenarioChoice | None = None) -> None:
        """Reset to `choice` (synchronously, so the first snapshot exists) and start the control loop."""
        self.policy = build_policy(self.policy_spec)
        self.status.policy = self.policy.name
        self._reset(choice or self.choice)
        self._event_thread = threading.Thread(target=self._serve_events, name="obeyed-live-events", daemon=True)
        self._event_thread.start()
        self._thread = threading.Thread(target=self._run, name="obeyed-live", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the loop and finish any open episode (its file stays valid); pending calls fail."""
        if self._thread is not None and self._thread.is_alive():
            with contextlib.suppress(Exception):
                self.call(lambda: self._finish_episode("studio stopped"), timeout=timeout)
            self._stop.set()
            self._thread.join(timeout)
        else:
            self._finish_episode("studio stopped")
        self._close_commands()
        self._events.put(None)
        if self._event_thread is not None:
            self._event_thread.join(timeout)
        if self.policy is not None:
            self.policy.close()
        with self._cond:
            self._cond.notify_all()

    def _close_commands(self) -> None:
        with self._cmd_lock:
            self._closed = True
        while True:
            try:
                _, fut = self._cmds.get_nowait()
            except queue.Empty:
                return
            fut.set_exception(RuntimeError("the studio stopped before this command ran"))

    def submit(self, fn: Callable[[], T]) -> Future:
        """Queue `fn` for the worker and return its Future (fails at once once the studio stopped)."""
        fut: Future = Future()
        with self._cmd_lock:
            if self._closed:
                fut.set_exception(RuntimeError("the studio has stopped"))
                return fut
            self._cmds.put((fn, fut))
        return fut

    def call(self, fn: Callable[[], T], *, timeout: float | None = 30.0) -> T:
        """Run `fn` on the worker between ticks and return its result (directly when already on it)."""
        if threading.current_thread() is self._thread or self._thread is None:
            return fn()
        return self.submit(fn).result(timeout=timeout)

    def report(self, message: str) -> None:
        """Show an operator-facing message (from any thread: the worker writes it)."""
        self.submit(lambda: self._note_error(message))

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
                self._abort_episode(e)
                self.mode = "paused"
                self._publish()
            self.tick_ms.append((time.monotonic() - t0) * 1e3)
            self.tick_rate.tick()
            if self.realtime:
                # Keep the 10 Hz clock through an occasional slow tick: up to CATCH_UP periods late, the
                # next ticks run back to back until the loop is on schedule again (the average holds).
                next_t = max(next_t + CONTROL_PERIOD, time.monotonic() - CATCH_UP * CONTROL_PERIOD)
                time.sleep(max(0.0, next_t - time.monotonic()))
        self._close_commands()

    def _note_error(self, msg: str) -> None:
        self.errors.append(msg)
        self.status.say(msg, time.monotonic())

    # ------------------------------------------------------------------------------------------ events
    def _emit(self, event: SessionEvent) -> None:
        self._events.put(event)

    def _serve_events(self) -> None:
        """Run listeners off the control thread, in order; a failing listener does not stop the rest."""
        while (event := self._events.get()) is not None:
            if event.kind == "teleop" and event.teleop is not None:
                for cb in list(self.on_teleop):
                    with contextlib.suppress(Exception):
                        cb(event.teleop)
            elif event.kind == "episode_end" and event.path is not None and event.outcome is not None:
                for cb_end in list(self.on_episode_end):
                    with contextlib.suppress(Exception):
                        cb_end(event.path, event.outcome)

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
        w, st = self.world, self.status
        teleop = self.recorder_kind == "teleop"
        st.mode = "teleop" if teleop and self.mode != "running" else self.mode
        st.step, st.episode_step = self.step, self.episode_step
        st.phase = self.policy.status.phase if self.policy is not None and self.recorder_kind == "policy" else (
            "teleop" if teleop else "-")
        st.recording = str(self.recorder.path) if self.recorder is not None else ""
        st.max_steps = self.runner.max_steps if self.runner is not None else self.max_steps
        st.expire_message(time.monotonic())
        st.in_bin = list(w.objects_in_bin())
        st.unselected = self._unselected()
        st.rates_hz["sim"] = round(self.tick_rate.rate(), 2)
        assert self.obs is not None
        snap = Snapshot(
            seq=self._seq + 1, obs=self.obs, grounded=self.grounded, status=st.copy(),
            object_poses=w.object_poses(), finger=float(np.mean(w.finger_positions)), tcp=np.asarray(w.tcp_pose),
            scene_version=self._scene_version, object_names=list(w.object_names),
            background=self.scenario.background if self.scenario else "none",
            seed=self.scenario.seed if self.scenario else 0, teleop_active=teleop,
            teleop_at_goal=self.teleop.at_goal(self.obs.q), in_bin=tuple(st.in_bin))
        with self._cond:
            self._seq = snap.seq
            self._snapshot = snap
            self._cond.notify_all()

    def _unselected(self) -> dict[str, list[str]]:
        """Per view, task objects the sim shows there that the grounding did not select: the live warning
        that a named object is in sight but the policy is not given it (needs the sim's ground truth)."""
        g, obs = self.grounded, self.obs
        if g is None or obs is None or obs.base.seg is None or obs.wrist.seg is None:
            return {}
        return {str(v): ns for v, ns in visible_unselected(obs, g).items() if ns}

    # ------------------------------------------------------------------------------------------ one tick
    def _tick(self) -> None:
        pose, jog = self._take_pose()
        if pose is not None:
            self._teleop_pose(pose)
        if jog is not None:
            self._start_teleop()  # first, so the jog steps from the fresh episode's home pose
            self._teleop_result(self.teleop.jog(self.world.joint_positions, (jog[0], jog[1], jog[2]), jog[3]))
        runner = self.runner
        if self.mode == "running" or self._step_pending:
            self._step_pending = False
            if self.recorder_kind != "policy":
                self._begin_episode("policy")
            self._runner_tick()
        elif runner is not None and self.recorder_kind == "teleop":
            self._runner_tick()
        else:
            self._observe()
        self.step += 1
        self._publish()

    def _runner_tick(self) -> None:
        runner = self.runner
        assert runner is not None
        res = runner.tick()
        self.grounding = runner.session
        if res.acted_on is not None:  # the frame the policy acted on, with its grounding
            self.obs, self.grounded = res.acted_on, res.grounded
            self.status.update_from(self.grounded)
        else:  # settling: the runner renders the arm holding its target but grounds nothing
            self.obs = res.obs
            self._ground_latest()
        if res.outcome is not None:
            self._episode_ended(res.outcome)

    def _observe(self) -> None:
        """Between episodes: watch the scene (the display's frames), grounding it when grounded."""
        self.obs = self.world.observe(self.instruction)
        self._ground_latest()

    def _ground_latest(self) -> None:
        """Ground `self.obs` in the running grounding session, if there is one."""
        assert self.obs is not None
        if self.grounded is not None and self.grounding is not None:
            try:
                self.grounded = self.grounding.step(self.obs)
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
                self.grounding = self.grounder.begin(self.instruction)
                self.grounded = self.grounding.step(self.obs)
            except Exception as e:
                self._note_error(f"grounding failed: {type(e).__name__}: {e}")
                self.grounded = None
        self.status.update_from(self.grounded)
        self.status.instruction = self.instruction

    # ------------------------------------------------------------------------------------------ episodes
    def _episode_path(self, policy_name: str) -> Path:
        sc = self.scenario
        assert sc is not None
        stamp = time.strftime("%Y%m%d-%H%M%S")
        base = f"{stamp}_{_slug(policy_name)}_{sc.protocol}-k{sc.k}-s{sc.seed}"
        path = self.episodes_dir / f"{base}.mcap"
        n = 1
        while path.exists() or path.with_name(path.name + ".part").exists():
            n += 1
            path = self.episodes_dir / f"{base}-{n}.mcap"
        return path

    def _begin_episode(self, kind: str) -> None:
        """End what runs, reset the scenario afresh and start recording a `kind` episode."""
        sc = self.scenario
        assert sc is not None and self.policy is not None
        self._finish_episode("operator switched to the policy" if kind == "policy" else "operator took over (teleop)")
        policy: Policy = self.policy if kind == "policy" else TeleopPolicy(self.teleop)
        size = (int(self.obs.base.width), int(self.obs.base.height)) if self.obs is not None else None
        meta = EpisodeMeta.for_scenario(sc, instruction=self.instruction, policy=policy.name, controller=kind,
                                        vlm=self.status.vlm, segmenter=self.segmenter_spec,
                                        source="obeyed studio", control_hz=layout.CONTROL_HZ,
                                        max_steps=self.max_steps, image_size=size)
        recording = EpisodeRecording(self._episode_path(policy.name), meta)
        self.runner = EpisodeRunner(self.world, sc, policy, grounding=self.grounder, recording=recording,
                                    max_steps=self.max_steps, instruction=self.instruction,
                                    control_hz=layout.CONTROL_HZ, controller=kind, observe_while_settling=True)
        self.recorder_kind = kind
        self._scene_version += 1  # the runner resets the world: the 3D view rebuilds its objects
        self.obs = self.runner.start()

    def _finish_episode(self, ended_by: str) -> Path | None:
        runner = self.runner
        if runner is None:
            return None
        path = runner.recording.path if runner.recording is not None else None
        self._episode_ended(runner.end(ended_by))
        return path

    def _abort_episode(self, error: BaseException) -> None:
        if self.runner is not None:
            self._episode_ended(self.runner.abort(error))

    def _episode_ended(self, outcome: Outcome) -> None:
        runner, kind = self.runner, self.recorder_kind
        assert runner is not None
        self.runner, self.recorder_kind = None, ""
        path = runner.recording.path if runner.recording is not None else None
        self.status.last_episode = str(path or "")
        self.status.last_outcome = outcome.verdict
        if kind == "policy":
            self.mode = "paused"
        if kind == "teleop" and outcome.cut_at_limit:
            self.teleop.reset()
            self._note_error(f"teleop episode cut at the {self.max_steps}-step limit")
        if path is not None:
            self._emit(SessionEvent("episode_end", path=path, outcome=outcome))

    # ------------------------------------------------------------------------------------------ teleop
    def _take_pose(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        with self._pose_lock:
            p, self._pending_pose = self._pending_pose, None
            j, self._pending_jog = self._pending_jog, None
        return p, j

    def _start_teleop(self) -> None:
        if self.mode == "running":
            self.mode = "paused"
        if self.recorder_kind != "teleop":
            goal, gripper = self.teleop.goal, self.teleop.gripper
            self.teleop.reset()
            self._begin_episode("teleop")  # a fresh reset of the scenario: the arm starts at home, open
            self.teleop.goal, self.teleop.gripper = goal, gripper

    def _teleop_pose(self, T: np.ndarray) -> TeleopResult:
        return self._teleop_result(self.teleop.request(T, self.world.joint_positions))

    def _teleop_result(self, res: TeleopResult) -> TeleopResult:
        """An accepted goal starts (or continues) the teleop episode; a refusal is said and leaves the arm."""
        if res.ok:
            self._start_teleop()
            self.teleop.goal = res.goal.copy()
        self.status.say(res.message, time.monotonic())
        self._emit(SessionEvent("teleop", teleop=res))
        return res

    # ------------------------------------------------------------------------------------------ operator API
    def teleop_pose(self, T_world_tcp: np.ndarray) -> None:
        """Queue a gizmo pose; the worker solves IK for the latest one at the next tick (coalesced)."""
        with self._pose_lock:
            self._pending_pose = np.asarray(T_world_tcp, np.float64).copy()

    def teleop_pose_now(self, T_world_tcp: np.ndarray) -> TeleopResult:
        """Solve one gizmo pose on the worker and return the result (tests, scripted teleop)."""
        return self.call(lambda: self._teleop_pose(np.asarray(T_world_tcp, np.float64)))

    def jog(self, dxyz_m: tuple[float, float, float], dyaw_deg: float = 0.0) -> TeleopResult:
        """Step the teleop goal along the world axes (and about world z) from where the goal is now."""
        d = _jog_vector(dxyz_m, dyaw_deg)
        return self.call(lambda: self._teleop_result(
            self.teleop.jog(self.world.joint_positions, (d[0], d[1], d[2]), d[3])))

    def queue_jog(self, dxyz_m: tuple[float, float, float], dyaw_deg: float = 0.0) -> None:
        """Queue a jog without waiting (keys, buttons): the jogs queued within one tick add up and are
        applied together at the next one, so a held key never piles up commands behind the control loop."""
        d = _jog_vector(dxyz_m, dyaw_deg)
        with self._pose_lock:
            self._pending_jog = d if self._pending_jog is None else self._pending_jog + d

    def home(self) -> TeleopResult:
        """Drive the arm back to the home joints (starting a teleop episode, like any teleop command)."""
        return self.call(lambda: self._teleop_result(self.teleop.home()))

    def set_gripper(self, closed: bool) -> None:
        def fn() -> None:
            self.teleop.gripper = 1.0 if closed else 0.0
            self._start_teleop()
        self.call(fn)

    def set_max_steps(self, max_steps: int) -> int:
        """The step limit of the next episodes (the running one keeps its own)."""
        if int(max_steps) <= 0:
            raise ValueError(f"max_steps must be a positive number of 0.1 s steps, got {max_steps}")

        def fn() -> int:
            self.max_steps = int(max_steps)
            return self.max_steps
        return self.call(fn)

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
        self.status.say("", time.monotonic())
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
            policy = build_policy(spec)  # a bad spec raises here and changes nothing
            self._finish_episode("policy changed")
            self.mode = "paused"
            if self.policy is not None:
                self.policy.close()
            self.policy, self.policy_spec = policy, spec
            self.status.policy = policy.name
            return policy.name
        return self.call(fn)

    def set_segmenter(self, spec: str) -> str:
        """Ground with the segmenter `spec` ("sim", "tabletop", "yolo:PATH") from now on, live and in recordings.

        The segmenter is built here, on the caller's thread (loading YOLO weights takes seconds and must not
        stall the control loop); a bad spec raises before anything changes, so the old segmenter stays. The
        grounder is then rebuilt around it on the worker, between ticks: a running episode ends first (one
        recording, one segmenter) and the current scene is grounded again with the new proposals.
        """
        spec = spec.strip()
        segmenter = make_segmenter(spec)
        grounder = type(self.grounder)(segmenter=segmenter, vlm=self.grounder.vlm, depth=self.grounder.depth,
                                       config=self.grounder.config)

        def fn() -> str:
            self._finish_episode("segmenter changed")
            self.mode = "paused"
            old, self.grounder, self.segmenter_spec = self.grounder, grounder, spec
            old.close()
            self._ground()
            self._publish()
            return spec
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
