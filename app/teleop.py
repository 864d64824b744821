"""IK teleoperation: a TCP pose from the browser gizmo becomes joint targets, or a clear refusal.

Kept free of viser and SAPIEN so the rules are testable alone: `request` solves IK (the library's
closed-form `solve_ik`, branch nearest the current joints) and refuses poses that are out of reach,
below the table, or that would flip the arm to another IK branch; a refusal leaves the goal, and so the
arm, where it was. `jog` steps the goal along the world axes (keys), `home` sends it to the start pose.
`next_target` walks the commanded joints towards the goal at most the UR10e's joint
speed per control step (120 deg/s base and shoulder, 180 deg/s the
others), so a fast drag moves the arm smoothly at the control rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obeyed_core.policy.base import EpisodeContext, PolicyStatus
from obeyed_core.robot.ik import WRIST_REACH, solve_ik
from obeyed_core.robot.ur10e import DH_D, MAX_VELOCITY, Q_HOME, T_TCP_FLANGE, fk_tcp
from obeyed_core.sim import layout
from obeyed_core.types import GroundedObservation, Observation

TABLE_TOP_Z = 0.0  # the robot base frame's z = 0 is the table top


@dataclass(frozen=True)
class TeleopConfig:
    """Refusal thresholds and the per-step speed limit."""

    min_tcp_z: float = 0.01  # m above the table top: lower targets would drive the fingers into it
    max_joint_jump: float = 1.5  # rad: a larger change on one joint means IK switched branch (arm flip)
    control_dt: float = 1.0 / layout.CONTROL_HZ
    warn_height: float = 0.05  # m above the table top: the read-out warns below this
    warn_reach: float = 0.92  # fraction of the wrist's reach: the read-out warns beyond this


#: Jog step sizes the Teleop tab offers: translation (mm) and yaw about the world z axis (deg).
JOG_STEPS_MM: tuple[int, ...] = (1, 5, 20, 50)
JOG_STEPS_DEG: tuple[int, ...] = (2, 10, 30)


@dataclass(frozen=True)
class TcpLimits:
    """Where a TCP pose sits against the table and the arm's reach: what the read-out shows and warns about."""

    height_m: float  # TCP above the table top
    reach: float  # wrist-centre distance from the shoulder as a fraction of the maximum
    min_height_m: float
    warn_height_m: float
    warn_reach: float

    @property
    def below_table(self) -> bool:
        return self.height_m < self.min_height_m

    @property
    def warning(self) -> str:
        """One line naming the nearest limit ("" when the pose is well inside both)."""
        if self.below_table:
            return (f"below the table limit ({self.height_m * 100:.1f} cm < {self.min_height_m * 100:.0f} cm): "
                    "refused")
        if self.reach > 1.0:
            return f"beyond reach ({self.reach * 100:.0f} % of the arm's reach): refused"
        if self.height_m < self.warn_height_m:
            return f"near the table: {self.height_m * 100:.1f} cm above it (limit {self.min_height_m * 100:.0f} cm)"
        if self.reach > self.warn_reach:
            return f"near the reach limit: {self.reach * 100:.0f} % of the arm's reach"
        return ""


@dataclass
class TeleopResult:
    """Outcome of one gizmo pose: `ok` and the joint goal, or why it was refused (goal unchanged)."""

    ok: bool
    goal: np.ndarray  # (6,) joint goal now in force
    message: str = ""


def wrist_distance(T_world_tcp: np.ndarray) -> float:
    """Distance of the pose's wrist centre from the shoulder: the quantity `solve_ik` bounds by WRIST_REACH."""
    T06 = np.asarray(T_world_tcp, np.float64) @ T_TCP_FLANGE
    wrist = T06[:3, 3] - float(DH_D[5]) * T06[:3, 2]
    return float(np.linalg.norm(wrist - np.array([0.0, 0.0, float(DH_D[0])])))


class TeleopController:
    """Turns TCP poses into a joint goal and per-step joint + gripper targets."""

    def __init__(self, config: TeleopConfig | None = None) -> None:
        self.config = config or TeleopConfig()
        self.goal: np.ndarray | None = None  # (6,) joints; None = hold wherever the arm is
        self.gripper = 0.0  # 0 open, 1 closed (the paper's binary gripper)
        #: Last commanded joints: stepping from these (not the measured, gravity-sagged joints) keeps a
        #: held pose from creeping.
        self.cmd: np.ndarray | None = None

    def reset(self) -> None:
        self.goal, self.gripper, self.cmd = None, 0.0, None

    def request(self, T_world_tcp: np.ndarray, q_now: np.ndarray) -> TeleopResult:
        """Solve IK for a TCP pose (world = robot base frame); refuse without moving on any failure."""
        q_now = np.asarray(q_now, np.float64)[:6]
        held = self.goal if self.goal is not None else q_now.copy()
        T = np.asarray(T_world_tcp, np.float64)
        z = float(T[2, 3]) - TABLE_TOP_Z
        if z < self.config.min_tcp_z:
            return TeleopResult(False, held, f"unreachable: TCP {z * 100:.1f} cm is below the table top "
                                             f"(min {self.config.min_tcp_z * 100:.0f} cm); arm not moved")
        res = solve_ik(T, self.goal if self.goal is not None else q_now)
        if not res.ok:
            return TeleopResult(False, held, f"unreachable: {res.reason}; arm not moved")
        jump = float(np.max(np.abs(res.q - q_now)))
        if jump > self.config.max_joint_jump:
            return TeleopResult(False, held, f"refused: reaching that pose would swing a joint by "
                                             f"{np.degrees(jump):.0f} deg (another IK branch); arm not moved")
        self.goal = np.asarray(res.q, np.float64).copy()
        return TeleopResult(True, self.goal.copy())

    def limits(self, T_world_tcp: np.ndarray) -> TcpLimits:
        """The pose's height above the table and its share of the arm's reach."""
        T = np.asarray(T_world_tcp, np.float64)
        c = self.config
        return TcpLimits(float(T[2, 3] - TABLE_TOP_Z), wrist_distance(T) / WRIST_REACH, c.min_tcp_z, c.warn_height,
                         c.warn_reach)

    def goal_pose(self, q_now: np.ndarray) -> np.ndarray:
        """The TCP pose of the goal in force (of `q_now` when there is none): what a jog steps from, so
        repeated key presses add up even before the arm has caught up."""
        goal = self.goal
        return fk_tcp(goal if goal is not None else np.asarray(q_now, np.float64)[:6])

    def jog(self, q_now: np.ndarray, dxyz_m: tuple[float, float, float], dyaw_deg: float = 0.0) -> TeleopResult:
        """Move the goal by `dxyz_m` along the world axes and turn it by `dyaw_deg` about the world z axis."""
        T = self.goal_pose(q_now)
        T[:3, 3] += np.asarray(dxyz_m, np.float64)
        if dyaw_deg:
            a = np.radians(dyaw_deg)
            Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
            T[:3, :3] = Rz @ T[:3, :3]
        return self.request(T, q_now)

    def home(self) -> TeleopResult:
        """Send the arm back to the home joints (the pose every episode starts from)."""
        self.goal = Q_HOME.copy()
        return TeleopResult(True, self.goal.copy(), "going home")

    def next_target(self, q_now: np.ndarray) -> np.ndarray:
        """The 7-d target for this control step: joints one speed-limited step towards the goal + gripper."""
        base = self.cmd if self.cmd is not None else np.asarray(q_now, np.float64)[:6]
        goal = self.goal if self.goal is not None else base
        step = MAX_VELOCITY * self.config.control_dt
        self.cmd = base + np.clip(goal - base, -step, step)
        return np.concatenate([self.cmd, [self.gripper]])

    def at_goal(self, q_now: np.ndarray, tol: float = 1e-2) -> bool:
        goal = self.goal  # read once: the worker may reset it to None between two reads
        return goal is None or bool(np.max(np.abs(np.asarray(q_now)[:6] - goal)) < tol)

    @staticmethod
    def tcp_pose(q6: np.ndarray) -> np.ndarray:
        """Where the gizmo snaps back to: the TCP of the given joints."""
        return fk_tcp(np.asarray(q6, np.float64)[:6])


class TeleopPolicy:
    """The operator as a policy: each control step walks the arm towards the controller's goal.

    It never finishes by itself (the operator ends the episode, or the step limit cuts it) and never
    abstains; it needs no grounding and no ground truth.
    """

    name = "teleop"
    privileged = False
    needs_grounding = False

    def __init__(self, controller: TeleopController) -> None:
        self.controller = controller
        self.info: dict = {}

    def reset(self, context: EpisodeContext) -> None:
        del context  # the controller's goal is the operator's, kept across the episode's reset

    def act(self, grounded: GroundedObservation | None, obs: Observation) -> np.ndarray:
        del grounded
        return self.controller.next_target(np.asarray(obs.q, np.float64)[:6])

    @property
    def status(self) -> PolicyStatus:
        return PolicyStatus(phase="teleop")

    def close(self) -> None:
        pass
