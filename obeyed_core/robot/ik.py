"""Closed-form UR10e inverse kinematics, for scripted grasps and IK teleop.

The UR geometry (three parallel middle axes, d5/d6 wrist) has an analytic solution with up to 8 branches
(shoulder left/right x wrist flip x elbow up/down); solving it exactly is faster and more predictable than
iterating, and choosing the branch nearest the current joints keeps motions continuous. A damped
least-squares polish only runs when the closed form misses the tolerance (near singular poses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from obeyed_core.robot.ur10e import (
    DH_A,
    DH_ALPHA,
    DH_D,
    JOINT_LIMITS,
    T_FLANGE_TCP,
    T_TCP_FLANGE,
    dh_transform,
    fk_dh_frames,
    fk_tcp,
)

_D1, _D4, _D5, _D6 = float(DH_D[0]), float(DH_D[3]), float(DH_D[4]), float(DH_D[5])
_A2, _A3 = float(DH_A[1]), float(DH_A[2])
#: Farthest the wrist centre (DH frame 5) gets from the shoulder centre: arm straight plus the d4/d5 offsets.
WRIST_REACH = math.hypot(abs(_A2) + abs(_A3) + _D5, _D4)
#: Joint-distance weights for picking a branch: proximal joints sweep the arm through more space.
JOINT_WEIGHTS = np.array([2.0, 2.0, 1.5, 1.0, 1.0, 1.0])
_SINGULAR_S5 = 1e-9
_TWO_PI = 2 * math.pi


@dataclass
class IkResult:
    """Outcome of one IK solve; on failure q is q_init unchanged and `reason` says why."""

    ok: bool
    q: np.ndarray  # (6,) rad
    position_error: float  # m, at the returned q
    rotation_error: float  # rad, at the returned q
    reason: str = ""


def tcp_pose(position: np.ndarray | tuple[float, float, float], yaw: float, down: bool = True) -> np.ndarray:
    """A grasp pose for the TCP, 4x4 in the base frame.

    down=True: top-down grasp, TCP z along world -z, the fingers closing along the horizontal axis
    (cos yaw, sin yaw, 0) (the TCP y axis). down=False: side grasp approaching horizontally along
    (cos yaw, sin yaw, 0), the fingers closing horizontally, TCP x pointing down.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    if down:
        x, y, z = np.array([-s, c, 0.0]), np.array([c, s, 0.0]), np.array([0.0, 0.0, -1.0])
    else:
        x, y, z = np.array([0.0, 0.0, -1.0]), np.array([-s, c, 0.0]), np.array([c, s, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


@dataclass
class _Analytic:
    solutions: list[np.ndarray]
    reasons: list[str]


def _analytic(T06: np.ndarray, q6_hint: float) -> _Analytic:
    """All closed-form solutions (angles in (-pi, pi]) for a base-from-flange pose (Hawkins' derivation)."""
    sols: list[np.ndarray] = []
    reasons: list[str] = []
    R = T06[:3, :3]
    p = T06[:3, 3]
    p05 = p - _D6 * R[:, 2]  # wrist centre: where the wrist 2 and wrist 3 axes cross
    r = math.hypot(p05[0], p05[1])
    if r < abs(_D4):
        reasons.append(f"target too close to the base axis: wrist centre {r:.3f} m from the base z axis, "
                       f"min {abs(_D4):.3f} m")
        return _Analytic(sols, reasons)
    psi = math.atan2(p05[1], p05[0])
    phi = math.acos(_D4 / r)
    for t1 in (psi + phi + math.pi / 2, psi - phi + math.pi / 2):
        s1, c1 = math.sin(t1), math.cos(t1)
        c5 = (p[0] * s1 - p[1] * c1 - _D4) / _D6
        if abs(c5) > 1 + 1e-9:
            reasons.append(f"wrist cannot reach this orientation here (|cos q5| = {abs(c5):.2f} > 1)")
            continue
        t5a = math.acos(max(-1.0, min(1.0, c5)))
        T01_inv = _inv(dh_transform(t1, _D1, 0.0, DH_ALPHA[0]))
        for t5 in (t5a, -t5a):
            s5 = math.sin(t5)
            if abs(s5) < _SINGULAR_S5:  # wrist singular: q6 and q4 share one rotation, keep q6 where it is
                t6 = q6_hint
            else:
                t6 = math.atan2((-R[0, 1] * s1 + R[1, 1] * c1) / s5, (R[0, 0] * s1 - R[1, 0] * c1) / s5)
            T14 = (T01_inv @ T06 @ _inv(dh_transform(t6, _D6, 0.0, 0.0))
                   @ _inv(dh_transform(t5, _D5, 0.0, DH_ALPHA[4])))
            px, py = T14[0, 3], T14[1, 3]
            d = math.hypot(px, py)
            c3 = (px * px + py * py - _A2 * _A2 - _A3 * _A3) / (2 * _A2 * _A3)
            if abs(c3) > 1 + 1e-9:
                lo, hi = abs(abs(_A2) - abs(_A3)), abs(_A2) + abs(_A3)
                reasons.append(f"target out of reach for this wrist orientation: elbow span {d:.3f} m, "
                               f"needs {lo:.3f}..{hi:.3f} m")
                continue
            t3a = math.acos(max(-1.0, min(1.0, c3)))
            t234 = math.atan2(T14[1, 0], T14[0, 0])
            for t3 in (t3a, -t3a):
                t2 = math.atan2(py, px) - math.atan2(_A3 * math.sin(t3), _A2 + _A3 * math.cos(t3))
                t4 = t234 - t2 - t3
                sols.append(np.array([t1, t2, t3, t4, t5, t6]))
    return _Analytic(sols, reasons)


def analytic_solutions(T_base_flange: np.ndarray, q6_hint: float = 0.0) -> list[np.ndarray]:
    """Every closed-form joint solution (up to 8, angles wrapped to (-pi, pi]) reaching a flange pose.

    `q6_hint` is used for wrist 3 when the wrist is exactly singular (q5 = 0 or pi).
    """
    out = _analytic(np.asarray(T_base_flange, dtype=float), q6_hint).solutions
    return [np.arctan2(np.sin(q), np.cos(q)) for q in out]


def _wrap_near(q: np.ndarray, q_ref: np.ndarray, limits: np.ndarray) -> np.ndarray | None:
    """Each angle shifted by 2 pi k to the value within limits nearest q_ref; None if a joint cannot fit."""
    out = q_ref + np.arctan2(np.sin(q - q_ref), np.cos(q - q_ref))  # nearest representative
    for j in range(6):
        lo, hi = limits[j]
        v = out[j]
        if v < lo:
            v += _TWO_PI * math.ceil((lo - v) / _TWO_PI)
        elif v > hi:
            v -= _TWO_PI * math.ceil((v - hi) / _TWO_PI)
        if not lo - 1e-12 <= v <= hi + 1e-12:
            return None
        out[j] = min(max(v, lo), hi)
    return out


def _pose_error(T: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (target - current) and rotation error as an axis-angle vector in the base frame."""
    dp = target[:3, 3] - T[:3, 3]
    dR = target[:3, :3] @ T[:3, :3].T
    cos = max(-1.0, min(1.0, (np.trace(dR) - 1) / 2))
    angle = math.acos(cos)
    w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
    if angle < 1e-9:
        return dp, w / 2
    if math.pi - angle < 1e-6:  # near pi the skew part vanishes: take the axis from the symmetric part
        axis = np.sqrt(np.maximum((np.diag(dR) + 1) / 2, 0.0))
        k = int(np.argmax(axis))
        axis = (dR[:, k] + np.eye(3)[k]) / (2 * axis[k])
        return dp, axis / np.linalg.norm(axis) * angle
    return dp, w * (angle / (2 * math.sin(angle)))


def _jacobian_tcp(q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (6 x 6, [linear; angular]) of the TCP in the base frame."""
    F = fk_dh_frames(q)
    p_tcp = (F[6] @ T_FLANGE_TCP)[:3, 3]
    J = np.empty((6, 6))
    for i in range(6):
        z, o = F[i][:3, 2], F[i][:3, 3]
        J[:3, i] = np.cross(z, p_tcp - o)
        J[3:, i] = z
    return J


def _polish(q: np.ndarray, target: np.ndarray, limits: np.ndarray, iters: int = 30, damping: float = 1e-3
            ) -> np.ndarray:
    """Damped least squares towards the target, staying inside the limits."""
    q = q.copy()
    for _ in range(iters):
        dp, dw = _pose_error(fk_tcp(q), target)
        e = np.concatenate([dp, dw])
        if np.linalg.norm(e) < 1e-10:
            break
        J = _jacobian_tcp(q)
        q = q + J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), e)
        q = np.clip(q, limits[:, 0], limits[:, 1])
    return q


def _errors(q: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    dp, dw = _pose_error(fk_tcp(q), target)
    return float(np.linalg.norm(dp)), float(np.linalg.norm(dw))


def solve_ik(
    T_base_tcp_target: np.ndarray,
    q_init: np.ndarray,
    *,
    position_tolerance: float = 1e-3,
    rotation_tolerance: float = 1e-2,
    joint_limits: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> IkResult:
    """Joint angles putting the TCP at a target pose, on the branch nearest q_init.

    Args:
        T_base_tcp_target: 4x4 base-from-TCP target.
        q_init: (6,) current joints; picks the branch (weighted joint distance) and the 2 pi turns.
        position_tolerance / rotation_tolerance: accepted residual, m / rad, checked with fk_tcp.
        joint_limits: (6, 2) limits, default JOINT_LIMITS; pass tighter ones for planning.
        weights: (6,) joint-distance weights, default JOINT_WEIGHTS.
    """
    q0 = np.asarray(q_init, dtype=float)
    if q0.shape != (6,):
        raise ValueError(f"q_init must have 6 joint angles, got shape {q0.shape}")
    target = np.asarray(T_base_tcp_target, dtype=float)
    if target.shape != (4, 4):
        raise ValueError(f"target must be a 4x4 pose, got shape {target.shape}")
    limits = JOINT_LIMITS if joint_limits is None else np.asarray(joint_limits, dtype=float)
    w = JOINT_WEIGHTS if weights is None else np.asarray(weights, dtype=float)
    problem = _malformed(target, q0)
    if problem:
        return _failed(q0, target, problem)
    candidates, problem = _candidates(target, q0, limits, w)
    if problem:
        return _failed(q0, target, problem)
    best: tuple[float, np.ndarray, float, float] | None = None
    for c in candidates:
        pe, re = _errors(c, target)
        if pe > position_tolerance or re > rotation_tolerance:
            c = _polish(c, target, limits)
            pe, re = _errors(c, target)
        if pe <= position_tolerance and re <= rotation_tolerance:
            return IkResult(True, c, pe, re, "")
        score = pe + re
        if best is None or score < best[0]:
            best = (score, c, pe, re)
    assert best is not None
    return _failed(q0, target, f"closest solution misses the tolerance: position error {best[2]:.4f} m, "
                               f"rotation error {best[3]:.4f} rad")


def _failed(q0: np.ndarray, target: np.ndarray, reason: str) -> IkResult:
    """A failed solve keeps q_init (the robot must not move) and reports its residual to the target."""
    if np.all(np.isfinite(target)):
        pe, re = _errors(q0, target)
    else:
        pe = re = math.inf
    return IkResult(False, q0.copy(), pe, re, reason)


def _malformed(target: np.ndarray, q0: np.ndarray) -> str:
    """Why the inputs cannot be solved for at all (not finite, or not a rotation), or "" when they can."""
    if not np.all(np.isfinite(target)) or not np.all(np.isfinite(q0)):
        return "target pose or q_init is not finite"
    Rt = target[:3, :3]
    if np.abs(Rt.T @ Rt - np.eye(3)).max() > 1e-4 or np.linalg.det(Rt) < 0:
        return "target rotation is not a proper rotation matrix"
    return ""


def _candidates(target: np.ndarray, q0: np.ndarray, limits: np.ndarray,
                w: np.ndarray) -> tuple[list[np.ndarray], str]:
    """The analytic solutions within the limits, each turned to the 2 pi nearest q0, nearest first (weighted
    joint distance), or ([], why none) when the wrist centre is out of reach or no branch is in the limits."""
    T06 = target @ T_TCP_FLANGE
    wrist = T06[:3, 3] - _D6 * T06[:3, 2]
    dist = float(np.linalg.norm(wrist - np.array([0.0, 0.0, _D1])))
    if dist > WRIST_REACH + 1e-9:
        return [], f"target out of reach: wrist centre {dist:.2f} m from shoulder, max {WRIST_REACH:.2f} m"
    found = _analytic(T06, float(q0[5]))
    if not found.solutions:
        return [], found.reasons[0] if found.reasons else "no analytic solution"
    candidates = []
    for s in found.solutions:
        qw = _wrap_near(s, q0, limits)
        if qw is not None:
            candidates.append(qw)
    if not candidates:
        return [], f"no solution within joint limits ({len(found.solutions)} analytic solutions, all outside)"
    candidates.sort(key=lambda c: float(np.sum(w * np.abs(c - q0))))
    return candidates, ""
