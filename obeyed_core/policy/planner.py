"""The pick-and-place planner: reach, grasp top-down, lift, drop in the bin, retreat, as 7-d joint targets.

It plans in any `PrivilegedWorld` (object poses and sizes, the bin, the arm): the simulator's ground truth
for the scripted expert that makes demonstrations, or a world rebuilt from perception for the
grounded-geometric policy, so both move the same way. Motions are straight TCP lines solved by IK
(`robot.ik.solve_ik`) and resampled in joint space so no control step asks a joint for more than
`SPEED_FRACTION` of its UR10e maximum speed (120 deg/s for base and shoulder, 180 deg/s for the elbow and
wrists).

Grasp: top-down, the fingers closing along the object's local y axis (its narrow side), pads at
`spec.grasp_height`. Of the two yaws that close along that axis, the planner takes the one whose wrist
camera body stays clear of tall neighbours, then the one nearer the current wrist angle.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from obeyed_core.policy.base import PrivilegedWorld
from obeyed_core.robot.cell import BIN_SIZE, BIN_WALL
from obeyed_core.robot.gripper import FINGER_TIP_BELOW_TCP
from obeyed_core.robot.ik import solve_ik, tcp_pose
from obeyed_core.robot.ur10e import MAX_VELOCITY, Q_HOME, T_FLANGE_WRISTCAM, fk_tcp

#: Share of the UR10e joint speed limits the expert uses (teleoperated demos are not at full speed).
SPEED_FRACTION = 0.5
TRAVEL_SPEED = 0.30  # m/s, TCP speed for moves in free space
APPROACH_SPEED = 0.12  # m/s, the last part of the descent and the lift start
CLEARANCE = 0.07  # m, finger tips above the tallest object when travelling
PRE_GRASP_ABOVE = 0.10  # m, TCP above its grasp height before the slow part of the descent
LIFT = 0.20  # m, straight lift after closing (the task lifts the object 0.2 m)
BIN_DROP_ABOVE_FLOOR = 0.04  # m, held object's bottom above the bin floor at release
CLOSE_STEPS = 7  # 0.7 s: finger ramp (~0.3 s at 0.15 m/s) + squeeze build-up
OPEN_STEPS = 6
SETTLE_STEPS = 2  # hold after reaching a grasp pose so the PD lag dies out
MAX_ATTEMPTS = 2  # one retry when the object did not come up
LIFTED_MIN = 0.05  # m the object must rise for a grasp to count
PICK_PHASES = ("approach", "descend", "close", "lift", "transfer", "lower", "release", "retreat")


@dataclass
class _Segment:
    """Joint + gripper targets for one phase, consumed one per control step."""

    phase: str
    targets: deque[np.ndarray]


class ExpertError(RuntimeError):
    """The expert cannot carry on (IK failure, unreachable pose); the message says why."""


class PickPlacePlanner:
    """Reach, grasp, lift, drop in the bin, retreat; abstain (stay home, open) when there is no target.

    Plans in any `PrivilegedWorld`: the simulator's (the scripted expert) or one rebuilt from perception
    (the grounded-geometric policy). `control_hz` is the rate `next_target` is called at: each target is
    one control period of motion.
    """

    def __init__(self, *, control_hz: float, speed_fraction: float = SPEED_FRACTION) -> None:
        if not control_hz > 0:
            raise ValueError(f"control_hz must be positive, got {control_hz!r}")
        self.dt = 1.0 / float(control_hz)
        self.speed_fraction = float(speed_fraction)
        self._world: PrivilegedWorld | None = None
        self._target: str | None = None
        self._queue: deque[np.ndarray] = deque()
        self._plan: deque[str] = deque()
        self._phase = "idle"
        self._done = False
        self.abstained = False
        self.reason = ""
        self.attempts = 0
        self._q_cmd = Q_HOME.copy()
        self._grip = 0.0
        self._yaw = 0.0
        self._grasp_z = 0.0
        self._start_z = 0.0

    # ------------------------------------------------------------------------------------------- protocol
    def begin(self, world: PrivilegedWorld, target: str | None) -> None:
        """Plan a new episode in `world` for `target` (None: nothing to pick, so abstain)."""
        self._world = world
        self._target = target
        self._queue.clear()
        self._done = False
        self.reason = ""
        self.attempts = 0
        self._q_cmd = world.joint_positions.copy()
        self._grip = 0.0
        self.abstained = target is None
        if self.abstained:
            self._phase = "abstain"
            self._plan = deque()
        else:
            self._phase = "start"
            self._plan = deque(PICK_PHASES)

    @property
    def done(self) -> bool:
        return self._done

    @property
    def phase(self) -> str:
        return self._phase

    def next_target(self) -> np.ndarray:
        """The next 7-d target (6 joints, gripper 0 open / 1 close), planned on the world's state."""
        if self._world is None:
            raise RuntimeError(f"{type(self).__name__}: next_target() before begin()")
        if self._phase == "abstain":  # no target named on the table: stay home, open, and end the episode
            self._done = True
            return np.concatenate([Q_HOME, [0.0]])
        if self._done:  # asked again after the end: hold
            return np.concatenate([self._q_cmd, [self._grip]])
        while not self._queue:
            if not self._plan:
                self._done = True
                self._phase = "done"
                return np.concatenate([self._q_cmd, [self._grip]])
            try:
                self._start_phase(self._plan.popleft())
            except ExpertError as e:
                self.reason = str(e)
                self._phase = "failed"
                self._done = True
                return np.concatenate([self._q_cmd, [self._grip]])
        target = self._queue.popleft()
        self._q_cmd = target[:6].copy()
        self._grip = float(target[6])
        if not self._queue and not self._plan:
            self._done = True
            self._phase = "done"
        return target

    # ------------------------------------------------------------------------------------------- phases
    def _start_phase(self, phase: str) -> None:
        w, target = self._world, self._target
        assert w is not None and target is not None
        self._phase = phase
        spec = w.object_spec(target)
        if phase == "approach":
            self.attempts += 1
            T_obj = w.object_pose(target)
            self._yaw = self._grasp_yaw(T_obj)
            self._grasp_z = float(T_obj[2, 3]) + spec.grasp_height
            self._start_z = float(w.object_center(target)[2])
            travel = self._travel_z()
            xy = T_obj[:2, 3]
            cur = fk_tcp(self._q_cmd)
            up = cur[:3, 3].copy()
            up[2] = max(up[2], travel)
            pts = [cur[:3, 3], up, np.array([xy[0], xy[1], travel]),
                   np.array([xy[0], xy[1], self._grasp_z + PRE_GRASP_ABOVE])]
            self._cartesian(pts, self._yaw, TRAVEL_SPEED, grip=0.0)
        elif phase == "descend":
            T_obj = w.object_pose(target)  # re-read: the object may have been nudged
            xy = T_obj[:2, 3]
            here = fk_tcp(self._q_cmd)[:3, 3]
            grasp = np.array([xy[0], xy[1], self._grasp_z])
            self._cartesian([here, grasp], self._yaw, APPROACH_SPEED, grip=0.0)
            self._hold(SETTLE_STEPS, grip=0.0)
        elif phase == "close":
            self._hold(CLOSE_STEPS, grip=1.0)
        elif phase == "lift":
            here = fk_tcp(self._q_cmd)[:3, 3]
            top = here + np.array([0.0, 0.0, LIFT])
            top[2] = max(top[2], self._carry_z(spec.grasp_height))
            self._cartesian([here, here + [0.0, 0.0, 0.03], top], self._yaw, TRAVEL_SPEED, grip=1.0,
                            slow_first=True)
        elif phase == "transfer":
            if not self._holding():
                self._retry("the object did not come up with the gripper")
                return
            here = fk_tcp(self._q_cmd)[:3, 3]
            bx, by = w.bin_xy
            self._cartesian([here, np.array([bx, by, here[2]])], self._yaw, TRAVEL_SPEED, grip=1.0)
        elif phase == "lower":
            here = fk_tcp(self._q_cmd)[:3, 3]
            z = max(BIN_WALL + BIN_DROP_ABOVE_FLOOR + spec.grasp_height, 0.16)
            if z < here[2]:
                drop = np.array([here[0], here[1], z])
                self._cartesian([here, drop], self._yaw, APPROACH_SPEED * 2, grip=1.0)
            self._hold(1, grip=1.0)
        elif phase == "release":
            self._hold(OPEN_STEPS, grip=0.0)
        elif phase == "retreat":
            here = fk_tcp(self._q_cmd)[:3, 3]
            up = here.copy()
            up[2] = max(here[2] + 0.10, self._travel_z())
            self._cartesian([here, up], self._yaw, TRAVEL_SPEED, grip=0.0)
            self._joint_move(Q_HOME, grip=0.0)
        else:  # pragma: no cover - the plan only holds the phases above
            raise ExpertError(f"unknown phase {phase!r}")

    def _retry(self, why: str) -> None:
        if self.attempts >= MAX_ATTEMPTS:
            raise ExpertError(f"grasp failed after {self.attempts} attempts: {why}")
        self._phase = "regrasp"
        here = fk_tcp(self._q_cmd)[:3, 3]
        self._hold(OPEN_STEPS, grip=0.0)
        self._cartesian([here, here + [0.0, 0.0, 0.05]], self._yaw, APPROACH_SPEED, grip=0.0)
        self._plan = deque(PICK_PHASES)

    # ------------------------------------------------------------------------------------------- geometry
    def _holding(self) -> bool:
        w, target = self._world, self._target
        assert w is not None and target is not None
        rose = float(w.object_center(target)[2]) - self._start_z
        return rose > LIFTED_MIN and w.gripper_opening > 0.004

    def _others(self) -> list[str]:
        assert self._world is not None
        return [n for n in self._world.object_names if n != self._target]

    def _travel_z(self) -> float:
        """TCP height for free-space moves: finger tips CLEARANCE above every object top and the bin rim."""
        w = self._world
        assert w is not None
        return self._top(w.object_names) + CLEARANCE + FINGER_TIP_BELOW_TCP

    def _carry_z(self, grasp_height: float) -> float:
        """TCP height that keeps the held object's bottom CLEARANCE above other objects and the bin rim."""
        w = self._world
        assert w is not None
        return self._top(self._others()) + CLEARANCE + grasp_height

    def _top(self, names: list[str]) -> float:
        """Highest point among the bin rim and the named objects' tops."""
        w = self._world
        assert w is not None
        tops = [float(w.object_pose(n)[2, 3]) + w.object_spec(n).height for n in names]
        return max([BIN_SIZE[2], *tops])

    def _grasp_yaw(self, T_obj: np.ndarray) -> float:
        """Yaw of the TCP y axis (the closing axis, ik.tcp_pose) along the object's local y axis."""
        w = self._world
        assert w is not None
        axis = T_obj[:3, 1]
        base = math.atan2(axis[1], axis[0])
        cur = fk_tcp(self._q_cmd)
        cur_yaw = math.atan2(cur[1, 1], cur[0, 1])
        spec_top = float(T_obj[2, 3]) + w.object_spec(str(self._target)).height
        best: tuple[float, float] | None = None
        for yaw in (base, base + math.pi):
            # wrist camera body position at the grasp pose (flange -x side, robot.ur10e.T_FLANGE_WRISTCAM)
            T = tcp_pose((T_obj[0, 3], T_obj[1, 3], 0.0), yaw)
            cam_xy = T[:2, 3] + T_FLANGE_WRISTCAM[0, 3] * T[:2, 0]
            penalty = 0.0
            for n in self._others():
                Tn = w.object_pose(n)
                taller = float(Tn[2, 3]) + w.object_spec(n).height - spec_top
                if taller > 0.05 and np.hypot(*(Tn[:2, 3] - cam_xy)) < 0.12:
                    penalty += 10.0
            turn = abs(math.atan2(math.sin(yaw - cur_yaw), math.cos(yaw - cur_yaw)))
            score = penalty + turn
            if best is None or score < best[0]:
                best = (score, yaw)
        assert best is not None
        yaw = best[1]
        return cur_yaw + math.atan2(math.sin(yaw - cur_yaw), math.cos(yaw - cur_yaw))

    # ------------------------------------------------------------------------------------------- motions
    def _step_limit(self) -> np.ndarray:
        return MAX_VELOCITY * self.speed_fraction * self.dt

    def _push_joint(self, q_from: np.ndarray, q_to: np.ndarray, grip: float) -> None:
        """Append q_to, split into as many 10 Hz steps as the joint speed limits need."""
        n = max(1, int(math.ceil(float(np.max(np.abs(q_to - q_from) / self._step_limit())) - 1e-9)))
        for i in range(1, n + 1):
            self._queue.append(np.concatenate([q_from + (q_to - q_from) * (i / n), [grip]]))

    def _joint_move(self, q_goal: np.ndarray, grip: float) -> None:
        q_from = self._last_q()
        self._push_joint(q_from, np.asarray(q_goal, float), grip)

    def _last_q(self) -> np.ndarray:
        return self._queue[-1][:6].copy() if self._queue else self._q_cmd.copy()

    def _hold(self, steps: int, grip: float) -> None:
        q = self._last_q()
        for _ in range(steps):
            self._queue.append(np.concatenate([q, [grip]]))

    def _cartesian(self, points: list[np.ndarray], yaw: float, speed: float, grip: float,
                   slow_first: bool = False) -> None:
        """Straight TCP lines through `points` (top-down, fixed yaw after the first leg turns to it)."""
        q = self._last_q()
        start = fk_tcp(q)
        yaw0 = math.atan2(start[1, 1], start[0, 1])
        yaw0 = yaw + math.atan2(math.sin(yaw0 - yaw), math.cos(yaw0 - yaw))
        total = sum(float(np.linalg.norm(b - a)) for a, b in zip(points[:-1], points[1:], strict=True))
        done_len = 0.0
        for leg, (a, b) in enumerate(zip(points[:-1], points[1:], strict=True)):
            length = float(np.linalg.norm(b - a))
            v = APPROACH_SPEED if (slow_first and leg == 0) else speed
            n = max(1, int(math.ceil(length / (v * self.dt))))
            for i in range(1, n + 1):
                p = a + (b - a) * (i / n)
                s = 1.0 if total < 1e-9 else min(1.0, (done_len + length * i / n) / max(total * 0.5, 1e-9))
                res = solve_ik(tcp_pose(p, yaw0 + (yaw - yaw0) * s), q)
                if not res.ok:
                    at = np.round(p, 3).tolist()
                    raise ExpertError(f"{self._phase}: IK failed at TCP {at}: {res.reason}")
                self._push_joint(q, res.q, grip)
                q = res.q
            done_len += length


@dataclass(frozen=True)
class ObjectSize:
    """The sizes the planner reads of one object (`policy.base.ObjectGeometry`), for perceived worlds."""

    height: float
    grasp_height: float
