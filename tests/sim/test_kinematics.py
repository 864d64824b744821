"""The generated UR10e + gripper: URDF vs DH kinematics (SAPIEN physics and an independent URDF walk), IK."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import sapien
import trimesh

from obeyed_core.robot import ik
from obeyed_core.robot.capsules import robot_capsules
from obeyed_core.robot.geometry import ARM_LINK_NAMES, GRIPPER_LINK_NAMES, LINK_MASSES, link_poses
from obeyed_core.robot.gripper import FINGER_JOINTS, FINGER_STROKE, FINGER_TIP_Z, PAD_SIZE
from obeyed_core.robot.ik import analytic_solutions, solve_ik, tcp_pose
from obeyed_core.robot.ur10e import (
    DH_D,
    EFFORT,
    JOINT_LIMITS,
    JOINT_NAMES,
    MAX_VELOCITY,
    Q_HOME,
    T_CV_SAPIENCAM,
    T_FLANGE_TCP,
    dh_transform,
    fk_dh,
    fk_dh_frames,
    fk_tcp,
    fk_wristcam,
)
from obeyed_core.robot.urdf import write_robot_assets
from obeyed_core.sim.layout import FOVY_DEG, IMAGE_SIZE

RNG_SEED = 1234


@pytest.fixture(scope="module")
def urdf_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_robot_assets(tmp_path_factory.mktemp("robot"))


@pytest.fixture(scope="module")
def urdf_root(urdf_path: Path) -> ET.Element:
    return ET.parse(urdf_path).getroot()


@pytest.fixture(scope="module")
def physx_scene(urdf_path: Path) -> tuple[sapien.Scene, sapien.physx.PhysxArticulation]:
    """Physics-only SAPIEN scene: such a scene has no render system, so the visual shapes are dropped."""
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(1 / 250)
    builder = scene.create_urdf_loader().load_file_as_articulation_builder(str(urdf_path))
    for link_builder in builder.link_builders:
        link_builder.visual_records = []
    robot = builder.build(fix_root_link=True)
    return scene, robot


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])


def _pose_close(A: np.ndarray, B: np.ndarray, pos_tol: float, rot_tol: float) -> bool:
    return bool(np.abs(A[:3, 3] - B[:3, 3]).max() < pos_tol and np.abs(A[:3, :3] - B[:3, :3]).max() < rot_tol)


def _urdf_origin(el: ET.Element | None) -> np.ndarray:
    """URDF <origin>: translation, then fixed-axis roll-pitch-yaw R = Rz(y) Ry(p) Rx(r)."""
    T = np.eye(4)
    if el is None:
        return T
    r, p, y = (float(v) for v in el.get("rpy", "0 0 0").split())
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = [float(v) for v in el.get("xyz", "0 0 0").split()]
    return T


def _axis_motion(axis: np.ndarray, kind: str, value: float) -> np.ndarray:
    T = np.eye(4)
    if kind == "prismatic":
        T[:3, 3] = axis * value
    elif kind in ("revolute", "continuous"):
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        T[:3, :3] = np.eye(3) + math.sin(value) * K + (1 - math.cos(value)) * K @ K  # Rodrigues
    return T


def _urdf_walk(root: ET.Element, values: dict[str, float]) -> dict[str, np.ndarray]:
    """Link poses by walking the URDF XML directly: independent of ur10e.link_poses and of SAPIEN."""
    joints = root.findall("joint")
    children = {j.find("child").get("link") for j in joints}  # type: ignore[union-attr]
    roots = [link.get("name") for link in root.findall("link") if link.get("name") not in children]
    assert roots == ["base_link"]
    poses = {"base_link": np.eye(4)}
    pending = list(joints)
    while pending:
        j = pending.pop(0)
        parent = j.find("parent").get("link")  # type: ignore[union-attr]
        if parent not in poses:
            pending.append(j)
            continue
        axis_el = j.find("axis")
        axis = np.array([float(v) for v in (axis_el.get("xyz") if axis_el is not None else "1 0 0").split()])
        value = values.get(j.get("name", ""), 0.0)
        mimic = j.find("mimic")
        if mimic is not None:
            value = float(mimic.get("multiplier", "1")) * values[mimic.get("joint", "")] + float(
                mimic.get("offset", "0"))
        T = poses[parent] @ _urdf_origin(j.find("origin")) @ _axis_motion(axis, j.get("type", ""), value)
        poses[j.find("child").get("link")] = T  # type: ignore[union-attr]
    return poses


# ------------------------------------------------------------------------------------------------ URDF vs DH


def test_sapien_link_poses_match_dh(physx_scene: tuple[sapien.Scene, sapien.physx.PhysxArticulation]) -> None:
    _, robot = physx_scene
    names = [j.name for j in robot.get_active_joints()]
    assert names == list(JOINT_NAMES) + list(FINGER_JOINTS)
    links = {link.name: link for link in robot.get_links()}
    assert set(links) == set(ARM_LINK_NAMES + GRIPPER_LINK_NAMES + ("tcp_link", "wrist_camera_link"))
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(50):
        q = _random_q(rng)
        finger = float(rng.uniform(0.0, FINGER_STROKE))
        robot.set_qpos(np.concatenate([q, [finger, finger]]).astype(np.float32))
        got = {name: link.entity_pose.to_transformation_matrix() for name, link in links.items()}
        tol = 1e-5  # float32 poses of a ~1.5 m chain
        assert _pose_close(got["wrist_3_link"], fk_dh(q), tol, tol)
        assert _pose_close(got["tcp_link"], fk_tcp(q), tol, tol)
        assert _pose_close(got["wrist_camera_link"], fk_wristcam(q) @ T_CV_SAPIENCAM, tol, tol)
        frames = fk_dh_frames(q)
        for i, name in enumerate(ARM_LINK_NAMES[1:]):  # URDF link i = DH frame i-1 * Rz(q_i) Tz(d_i)
            assert _pose_close(got[name], frames[i] @ dh_transform(q[i], DH_D[i], 0.0, 0.0), tol, tol), name
        analytic = link_poses(q, finger)
        for name, T in analytic.items():
            assert _pose_close(got[name], T, tol, tol), name


def test_urdf_chain_walk_matches_dh(urdf_root: ET.Element) -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(50):
        q = _random_q(rng)
        poses = _urdf_walk(urdf_root, dict(zip(JOINT_NAMES, q, strict=True)) | {"left_finger_joint": 0.01})
        assert _pose_close(poses["wrist_3_link"], fk_dh(q), 1e-9, 1e-9)
        assert _pose_close(poses["tcp_link"], fk_tcp(q), 1e-9, 1e-9)
        assert _pose_close(poses["wrist_camera_link"], fk_wristcam(q) @ T_CV_SAPIENCAM, 1e-9, 1e-9)


def test_dh_known_zero_pose() -> None:
    """At q = 0 the UR arm lies stretched along -x: flange at (a2 + a3, -(d4 + d6), d1 - d5)."""
    T = fk_dh(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-0.6127 - 0.57155, -(0.17415 + 0.11655), 0.1807 - 0.11985], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0.0, -1.0, 0.0], atol=1e-12)


# ------------------------------------------------------------------------------------------- URDF content


def test_urdf_limits_efforts_masses(urdf_root: ET.Element,
                                    physx_scene: tuple[sapien.Scene, sapien.physx.PhysxArticulation]) -> None:
    joints = {j.get("name"): j for j in urdf_root.findall("joint")}
    for i, name in enumerate(JOINT_NAMES):
        j = joints[name]
        assert j.get("type") == "revolute"
        lim = j.find("limit")
        assert lim is not None
        assert float(lim.get("lower", "nan")) == pytest.approx(JOINT_LIMITS[i, 0])
        assert float(lim.get("upper", "nan")) == pytest.approx(JOINT_LIMITS[i, 1])
        assert float(lim.get("effort", "nan")) == pytest.approx(EFFORT[i])
        assert float(lim.get("velocity", "nan")) == pytest.approx(MAX_VELOCITY[i])
    np.testing.assert_allclose(EFFORT, [330, 330, 150, 56, 56, 56])
    np.testing.assert_allclose(np.degrees(MAX_VELOCITY), [120, 120, 180, 180, 180, 180])
    for name in FINGER_JOINTS:
        j = joints[name]
        assert j.get("type") == "prismatic"
        lim = j.find("limit")
        assert lim is not None
        assert (float(lim.get("lower", "nan")), float(lim.get("upper", "nan"))) == (0.0, FINGER_STROKE)
    mimic = joints["right_finger_joint"].find("mimic")
    assert mimic is not None and mimic.get("joint") == "left_finger_joint"

    for link in urdf_root.findall("link"):
        name = link.get("name", "")
        inertial = link.find("inertial")
        assert inertial is not None, name
        mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
        assert mass_el is not None and inertia_el is not None
        assert float(mass_el.get("value", "nan")) == pytest.approx(LINK_MASSES[name])
        v = {k: float(inertia_el.get(k, "nan")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        inertia = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]],
                            [v["ixz"], v["iyz"], v["izz"]]])
        eig = np.linalg.eigvalsh(inertia)
        assert eig.min() > 0, name
        assert eig[0] + eig[1] >= eig[2] * (1 - 1e-9), name  # a physical body's principal moments
    for name, mass in {"shoulder_link": 7.369, "upper_arm_link": 13.051, "forearm_link": 3.989,
                       "wrist_1_link": 2.1, "wrist_2_link": 1.98}.items():  # UR10e link masses (kg)
        assert LINK_MASSES[name] == mass
    _, robot = physx_scene
    for link in robot.get_links():
        assert link.mass == pytest.approx(LINK_MASSES[link.name], rel=1e-5)


def test_sapien_mimic_couples_fingers(physx_scene: tuple[sapien.Scene, sapien.physx.PhysxArticulation]) -> None:
    """Only the left finger is driven; SAPIEN's tendon (built from the URDF mimic) must bring the right one."""
    scene, robot = physx_scene
    robot.set_qpos(np.concatenate([Q_HOME, [0.0, 0.0]]).astype(np.float32))
    robot.set_qvel(np.zeros(robot.dof, dtype=np.float32))
    joints = robot.get_active_joints()
    for j, target in zip(joints[:6], Q_HOME, strict=True):
        j.set_drive_properties(1e6, 1e4)
        j.set_drive_target(float(target))
    joints[6].set_drive_properties(1e4, 300, 50, mode="force")  # finger drive in force mode
    joints[6].set_drive_target(0.03)
    joints[7].set_drive_properties(0.0, 0.0)
    for _ in range(250):
        robot.set_qf(robot.compute_passive_force(gravity=True, coriolis_and_centrifugal=True))
        scene.step()
    left, right = robot.get_qpos()[6:]
    assert left == pytest.approx(0.03, abs=1e-3)
    assert right == pytest.approx(left, abs=5e-4)


def test_finger_pads_face_each_other_along_tcp_y(
        physx_scene: tuple[sapien.Scene, sapien.physx.PhysxArticulation], urdf_root: ET.Element) -> None:
    _, robot = physx_scene
    links = {link.name: link for link in robot.get_links()}
    pads = {}
    for link in urdf_root.findall("link"):
        for c in link.findall("collision"):
            box = c.find("geometry/box")
            if box is not None and link.get("name") in ("left_finger_link", "right_finger_link"):
                size = tuple(float(s) for s in box.get("size", "").split())
                if np.allclose(sorted(size), sorted(PAD_SIZE)):
                    pads[link.get("name")] = (_urdf_origin(c.find("origin")), np.array(size))
    assert set(pads) == {"left_finger_link", "right_finger_link"}
    # The Robotiq 2F-85 pad's contact face is 2 cm x 4 cm.
    assert sorted(PAD_SIZE)[1:] == [0.02, 0.04]
    for finger in (0.0, 0.02, FINGER_STROKE):
        robot.set_qpos(np.concatenate([Q_HOME, [finger, finger]]).astype(np.float32))
        T_tcp = links["tcp_link"].entity_pose.to_transformation_matrix()
        inner = {}
        for name, (T_box, size) in pads.items():
            T = np.linalg.inv(T_tcp) @ links[name].entity_pose.to_transformation_matrix() @ T_box
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size / 2
            pts = (T[:3, :3] @ corners.T).T + T[:3, 3]
            inner[name] = pts[:, 1].min() if name == "left_finger_link" else pts[:, 1].max()
            np.testing.assert_allclose(np.ptp(pts[:, 2]), 0.04, atol=1e-6)  # 4 cm along the approach
            np.testing.assert_allclose(pts[:, 2].mean(), 0.0, atol=1e-6)  # centred on the TCP
        gap = inner["left_finger_link"] - inner["right_finger_link"]
        assert gap == pytest.approx(2 * (FINGER_STROKE - finger), abs=1e-5)
        assert inner["left_finger_link"] == pytest.approx(-inner["right_finger_link"], abs=1e-5)


# --------------------------------------------------------------------------------------------- capsules


def _surface_samples(geom: ET.Element, n: int = 200) -> np.ndarray:
    box, cyl = geom.find("box"), geom.find("cylinder")
    if box is not None:
        m = trimesh.creation.box(extents=[float(s) for s in box.get("size", "").split()])
    else:
        assert cyl is not None
        m = trimesh.creation.cylinder(radius=float(cyl.get("radius", "nan")), height=float(cyl.get("length", "nan")))
    pts, _ = trimesh.sample.sample_surface(m, n, seed=0)
    return np.vstack([pts, m.vertices])


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def test_capsules_cover_every_collision_shape(urdf_root: ET.Element) -> None:
    rng = np.random.default_rng(RNG_SEED + 2)
    for _ in range(5):
        q, finger = _random_q(rng), float(rng.uniform(0, FINGER_STROKE))
        poses = _urdf_walk(urdf_root, dict(zip(JOINT_NAMES, q, strict=True)) | {"left_finger_joint": finger})
        caps = robot_capsules(q, finger)
        assert {c.kind for c in caps if c.link in ARM_LINK_NAMES} == {"robot_arm"}
        assert {c.kind for c in caps if c.link in GRIPPER_LINK_NAMES} == {"gripper"}
        for link in urdf_root.findall("link"):
            name = link.get("name", "")
            own = [c for c in caps if c.link == name]
            for col in link.findall("collision"):
                T = poses[name] @ _urdf_origin(col.find("origin"))
                geom = col.find("geometry")
                assert geom is not None
                local = _surface_samples(geom)
                pts = local @ T[:3, :3].T + T[:3, 3]
                inside = np.zeros(len(pts), dtype=bool)
                for c in own:
                    inside |= _segment_distance(pts, c.p0, c.p1) <= c.radius
                assert inside.all(), f"{name}: {int((~inside).sum())} collision surface points outside capsules"


def test_finger_capsules_follow_the_opening() -> None:
    def finger_y(opening: float) -> float:
        caps = [c for c in robot_capsules(Q_HOME, opening) if c.link == "left_finger_link"]
        T_tcp_inv = np.linalg.inv(fk_tcp(Q_HOME))
        return float(np.mean([(T_tcp_inv @ np.append(c.p0, 1))[1] for c in caps]))

    assert finger_y(0.0) - finger_y(FINGER_STROKE) == pytest.approx(FINGER_STROKE, abs=1e-9)


# ----------------------------------------------------------------------------------------------- home pose


def test_home_pose_points_down_elbow_up_and_camera_sees_fingers_and_table() -> None:
    T = fk_tcp(Q_HOME)
    np.testing.assert_allclose(T[:3, 3], [0.55, -0.05, 0.40], atol=1e-3)
    assert T[:3, 2] @ np.array([0.0, 0.0, -1.0]) > 1 - 1e-6
    frames = fk_dh_frames(Q_HOME)
    shoulder, elbow, wrist = frames[1][:3, 3], frames[2][:3, 3], frames[3][:3, 3]
    line_z = shoulder[2] + (wrist[2] - shoulder[2]) * np.linalg.norm((elbow - shoulder)[:2]) / max(
        np.linalg.norm((wrist - shoulder)[:2]), 1e-9)
    assert elbow[2] > max(shoulder[2], wrist[2]) and elbow[2] > line_z + 0.2
    for c in robot_capsules(Q_HOME):  # everything beyond the shoulder stays well clear of the table
        if c.link not in ("base_link", "shoulder_link"):
            assert min(c.p0[2], c.p1[2]) - c.radius > 0.05, c.link

    width, height = IMAGE_SIZE
    f = (height / 2) / math.tan(math.radians(FOVY_DEG) / 2)
    T_cam_world = np.linalg.inv(fk_wristcam(Q_HOME))

    def project(p: np.ndarray) -> tuple[float, float, float]:
        pc = T_cam_world[:3, :3] @ p + T_cam_world[:3, 3]
        return f * pc[0] / pc[2] + width / 2, f * pc[1] / pc[2] + height / 2, pc[2]

    T_flange = fk_dh(Q_HOME)
    tips_u = []
    for side in (1.0, -1.0):
        tip = (T_flange @ np.array([0.0, side * FINGER_STROKE, FINGER_TIP_Z, 1.0]))[:3]
        u, v, z = project(tip)
        assert z > 0 and 0 <= u < width and 0.75 * height < v < height, (u, v)  # tips near the image bottom
        tips_u.append(u)
    assert tips_u[0] < width / 2 < tips_u[1] or tips_u[1] < width / 2 < tips_u[0]  # one finger each side
    for p in ([0.55, -0.05, 0.0], [0.55, -0.05, 0.10], [0.62, 0.10, 0.0], [0.62, -0.25, 0.0]):
        u, v, z = project(np.array(p))
        assert z > 0 and 0 <= u < width and 0 <= v < height, (p, u, v)
    assert fk_wristcam(Q_HOME)[:3, 2] @ np.array([0.0, 0.0, -1.0]) > 0.95  # looking down the approach
    # Upright for an operator behind the robot: world forward is image up, world right (-y) is image right.
    assert project(np.array([0.70, -0.05, 0.0]))[1] < project(np.array([0.40, -0.05, 0.0]))[1]
    assert project(np.array([0.55, -0.25, 0.0]))[0] > project(np.array([0.55, 0.10, 0.0]))[0]


def test_wristcam_offset_and_convention() -> None:
    T = fk_dh(Q_HOME)
    cam = fk_wristcam(Q_HOME)
    local = np.linalg.inv(T) @ cam
    assert 0.07 <= math.hypot(local[0, 3], local[1, 3]) <= 0.09
    assert np.allclose(local[:3, :3].T @ local[:3, :3], np.eye(3)) and np.linalg.det(local[:3, :3]) > 0
    tilt = math.degrees(math.acos(local[2, 2]))
    assert 3 < tilt < 25
    # SAPIEN camera axes: +x forward = OpenCV z, +y left = -OpenCV x, +z up = -OpenCV y.
    S = cam @ T_CV_SAPIENCAM
    np.testing.assert_allclose(S[:3, 0], cam[:3, 2])
    np.testing.assert_allclose(S[:3, 1], -cam[:3, 0])
    np.testing.assert_allclose(S[:3, 2], -cam[:3, 1])


# ------------------------------------------------------------------------------------------------------ IK


def _near_singular(q: np.ndarray) -> bool:
    frames = fk_dh_frames(q)
    wrist = frames[5][:3, 3]
    return bool(abs(math.sin(q[4])) < 0.1 or abs(math.sin(q[2])) < 0.1 or math.hypot(*wrist[:2]) < DH_D[3] + 0.05)


def test_ik_round_trip_recovers_the_branch() -> None:
    rng = np.random.default_rng(RNG_SEED + 3)
    solved = 0
    while solved < 200:
        q = _random_q(rng)
        if _near_singular(q):
            continue
        T = fk_tcp(q)
        q_init = q + rng.normal(0.0, 0.05, 6)
        res = solve_ik(T, q_init)
        assert res.ok, res.reason
        assert res.position_error < 1e-6 and res.rotation_error < 1e-6
        assert _pose_close(fk_tcp(res.q), T, 1e-6, 1e-6)
        np.testing.assert_allclose(res.q, q, atol=1e-6)
        solved += 1


def test_ik_from_far_start_stays_in_limits() -> None:
    rng = np.random.default_rng(RNG_SEED + 4)
    for _ in range(50):
        q = _random_q(rng)
        if _near_singular(q):
            continue
        res = solve_ik(fk_tcp(q), Q_HOME)
        assert res.ok, res.reason
        assert _pose_close(fk_tcp(res.q), fk_tcp(q), 1e-6, 1e-6)
        assert np.all(res.q >= JOINT_LIMITS[:, 0]) and np.all(res.q <= JOINT_LIMITS[:, 1])


def test_analytic_gives_eight_distinct_solutions() -> None:
    target = tcp_pose((0.7, 0.1, 0.2), 0.3) @ np.linalg.inv(T_FLANGE_TCP)
    sols = analytic_solutions(target)
    assert len(sols) == 8
    for s in sols:
        assert _pose_close(fk_dh(s), target, 1e-9, 1e-9)
    diffs = [np.abs(np.angle(np.exp(1j * (a - b)))).max() for i, a in enumerate(sols) for b in sols[i + 1:]]
    assert min(diffs) > 1e-3


def test_ik_unreachable_fails_with_reason_and_keeps_q() -> None:
    q_init = Q_HOME.copy()
    res = solve_ik(tcp_pose((2.0, 0.0, 0.5), 0.0), q_init)
    assert not res.ok and "out of reach" in res.reason and "from shoulder" in res.reason
    np.testing.assert_array_equal(res.q, Q_HOME)
    np.testing.assert_array_equal(q_init, Q_HOME)
    assert res.position_error > 1.0

    res = solve_ik(tcp_pose((0.02, 0.0, 0.8), 0.0), q_init)  # wrist centre on the base axis
    assert not res.ok and "too close to the base axis" in res.reason
    np.testing.assert_array_equal(res.q, Q_HOME)

    tight = JOINT_LIMITS.copy()
    tight[0] = (-0.1, 0.1)  # the home target needs the shoulder pan near 2.73 or 0.23 rad
    res = solve_ik(fk_tcp(Q_HOME), q_init, joint_limits=tight)
    assert not res.ok and "no solution within joint limits" in res.reason
    np.testing.assert_array_equal(res.q, Q_HOME)

    bad = fk_tcp(Q_HOME)
    bad[:3, :3] *= 2.0
    assert "not a proper rotation" in solve_ik(bad, q_init).reason


def test_ik_wrist_singular_target() -> None:
    q = np.array([0.4, -1.2, 1.5, -0.8, 0.0, 0.6])  # q5 = 0: wrist 1 and wrist 3 axes align
    res = solve_ik(fk_tcp(q), q + 0.02)
    assert res.ok, res.reason
    assert _pose_close(fk_tcp(res.q), fk_tcp(q), 1e-6, 1e-6)


def test_polish_converges_from_nearby() -> None:
    q = np.array([2.5, -1.7, 1.9, -1.8, -1.4, 0.9])
    target = fk_tcp(q)
    q_polished = ik._polish(q + np.array([0.02, -0.01, 0.015, 0.01, -0.02, 0.01]), target, JOINT_LIMITS)
    assert _pose_close(fk_tcp(q_polished), target, 1e-8, 1e-8)


def test_tcp_pose_axes() -> None:
    for yaw in (0.0, 0.7, -2.0):
        T = tcp_pose((0.6, 0.1, 0.05), yaw)
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)
        np.testing.assert_allclose(R[:, 1], [math.cos(yaw), math.sin(yaw), 0], atol=1e-12)
        side = tcp_pose((0.6, 0.1, 0.05), yaw, down=False)
        np.testing.assert_allclose(side[:3, 2], [math.cos(yaw), math.sin(yaw), 0], atol=1e-12)
        assert abs(side[2, 1]) < 1e-12 and np.linalg.det(side[:3, :3]) == pytest.approx(1.0)
        res = solve_ik(T, Q_HOME)
        assert res.ok, res.reason


# ------------------------------------------------------------------------------------------------ assets


def test_write_robot_assets_is_idempotent_and_atomic(tmp_path: Path) -> None:
    urdf = write_robot_assets(tmp_path)
    files = sorted(p for p in tmp_path.rglob("*") if p.is_file())
    assert urdf in files and len([p for p in files if p.suffix == ".obj"]) >= 10
    stamps = {p: p.stat().st_mtime_ns for p in files}
    assert write_robot_assets(tmp_path) == urdf
    assert {p: p.stat().st_mtime_ns for p in files} == stamps  # nothing rewritten
    mesh = tmp_path / "meshes" / "upper_arm_link_ur_grey.obj"
    good = mesh.read_bytes()
    mesh.write_bytes(b"broken")
    write_robot_assets(tmp_path)
    assert mesh.read_bytes() == good
    assert sorted(p for p in tmp_path.rglob("*") if p.is_file()) == files  # no temp files left behind
    m = trimesh.load(mesh, force="mesh")
    extent = m.bounds[1] - m.bounds[0]
    assert extent.max() == pytest.approx(0.6127 + 2 * 0.075, abs=1e-3)  # upper arm: a2 plus two housings
