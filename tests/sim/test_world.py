"""The SAPIEN world: metric depth, the stable id map, camera poses, reset and control (one shared scene)."""

from __future__ import annotations

import numpy as np
import pytest

from obeyed_core.robot.geometry import ARM_LINK_NAMES, GRIPPER_LINK_NAMES
from obeyed_core.robot.gripper import FINGER_STROKE
from obeyed_core.robot.ik import solve_ik, tcp_pose
from obeyed_core.robot.ur10e import Q_HOME, fk_tcp, fk_wristcam
from obeyed_core.sim.camera_model import base_camera_look_at, project_points
from obeyed_core.sim.objects import ALL_OBJECTS, BIN_NAME
from obeyed_core.sim.scenarios import sample_scenario
from obeyed_core.sim.scene import ID_BACKGROUND, is_software_renderer, object_id, stable_segmentation_ids
from obeyed_core.sim.world import SimWorld
from obeyed_core.types import CameraFrame

pytestmark = pytest.mark.sim


def _backproject(frame: CameraFrame, mask: np.ndarray) -> np.ndarray:
    """World points (N x 3) of the masked pixels from depth + K + T_world_cam (OpenCV convention)."""
    assert frame.depth is not None
    v, u = np.nonzero(mask)
    z = frame.depth[v, u].astype(np.float64)
    rays = np.linalg.inv(frame.K) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    cam = rays * z
    return (frame.T_world_cam[:3, :3] @ cam + frame.T_world_cam[:3, 3:4]).T


@pytest.fixture
def k4(sim_world: SimWorld):  # noqa: ANN201
    """A 4-distractor scene freshly reset (the world is shared, other tests reset it too)."""
    sc = sample_scenario("distractors", k=4, seed=3)
    sim_world.reset(sc)
    return sc, sim_world.observe(sc.instruction)


def test_frames_have_the_promised_types(k4) -> None:  # noqa: ANN001
    _, obs = k4
    for frame in (obs.base, obs.wrist):
        assert frame.rgb.shape == (540, 720, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth is not None and frame.depth.shape == (540, 720) and frame.depth.dtype == np.float32
        assert frame.seg is not None and frame.seg.shape == (540, 720) and frame.seg.dtype == np.int32
        assert frame.rgb.std() > 10  # a real picture, not a flat fill
    assert obs.q.shape == (7,) and obs.q[6] == 0.0
    np.testing.assert_allclose(obs.q[:6], Q_HOME, atol=5e-3)


def test_depth_is_metric_for_every_visible_object(sim_world: SimWorld, k4) -> None:  # noqa: ANN001
    sc, obs = k4
    checked = 0
    for frame in (obs.base, obs.wrist):
        assert frame.seg is not None and frame.depth is not None
        # 0 exactly where nothing was hit (seg background), positive metres elsewhere
        assert np.all(frame.depth[frame.seg == ID_BACKGROUND] == 0.0)
        assert np.all(frame.depth[frame.seg != ID_BACKGROUND] > 0.0)
        for name in sc.names:
            mask = frame.seg == object_id(name)
            if mask.sum() < 150:
                continue
            pts = _backproject(frame, mask)
            centre = sim_world.object_center(name)
            size = max(ALL_OBJECTS[name].dimensions)
            # surface points: the mean lies on the visible side, within the object's own size of its centre
            assert np.linalg.norm(pts.mean(axis=0) - centre) < size / 2, name
            # and every point within the object's bounding sphere (+ depth quantisation)
            radius = np.linalg.norm(ALL_OBJECTS[name].dimensions) / 2 + 0.005
            assert np.percentile(np.linalg.norm(pts - centre, axis=1), 99) < radius, name
            checked += 1
    assert checked >= len(sc.names)  # every object in the base view at least


def test_table_depth_lands_on_the_table_plane(k4) -> None:  # noqa: ANN001
    _, obs = k4
    pts = _backproject(obs.base, obs.base.seg == 1)
    assert len(pts) > 10000
    assert np.abs(pts[:, 2]).max() < 0.004  # table top is z = 0; 1 mm depth steps at ~1.5 m


def test_seg_map_names_arm_gripper_bin_and_objects(sim_world: SimWorld, k4) -> None:  # noqa: ANN001
    sc, obs = k4
    ids = obs.base.seg_ids
    assert ids == sim_world.segmentation_info() == stable_segmentation_ids()
    present_base = {ids[i] for i in np.unique(obs.base.seg)}
    kinds = {s.kind for s in present_base}
    assert {"robot_arm", "gripper", "bin", "table", "object"} <= kinds
    assert any(s.name == BIN_NAME and s.kind == "bin" for s in present_base)
    assert {s.name for s in present_base if s.kind == "object"} == set(sc.names)
    arm_names = {s.name for s in present_base if s.kind == "robot_arm"}
    assert arm_names <= set(ARM_LINK_NAMES) and len(arm_names) >= 3
    wrist_present = {ids[i] for i in np.unique(obs.wrist.seg)}
    # the wrist camera sees its own fingers
    assert {"left_finger_link", "right_finger_link"} <= {s.name for s in wrist_present if s.kind == "gripper"}
    assert {s.name for s in wrist_present if s.kind == "gripper"} <= set(GRIPPER_LINK_NAMES)


def test_ids_are_stable_across_resets(sim_world: SimWorld) -> None:
    before = sim_world.segmentation_info()
    a = sample_scenario("distractors", k=1, seed=40)
    b = sample_scenario("background", background="papers", seed=41)
    sim_world.reset(a)
    seg_a = sim_world.observe().base.seg
    sim_world.reset(b)
    obs_b = sim_world.observe()
    assert sim_world.segmentation_info() == before
    assert set(sim_world.object_names) == set(b.names)
    gone = set(a.names) - set(b.names)
    assert not ({object_id(n) for n in gone} & set(np.unique(obs_b.base.seg).tolist()))
    present = {before[i].name for i in np.unique(obs_b.base.seg)}
    assert any(n.startswith("paper ") for n in present)  # decorations carry their own ids
    assert object_id(b.names[0]) in set(np.unique(obs_b.base.seg).tolist())
    assert seg_a.dtype == np.int32


def test_a_reset_builds_no_object_geometry_it_built_before(sim_world: SimWorld,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """Convex hulls, the colour split and smooth normals took ~1 s per 7-object reset, every reset, though
    they depend only on the object: the live view froze that long between episodes and every eval episode
    paid it. A repeated reset must build none of it, and land every object where the first one did."""
    import trimesh

    sc = sample_scenario("distractors", k=7, seed=12)
    sim_world.reset(sc)
    first = {n: sim_world.object_center(n) for n in sim_world.object_names}
    calls = []
    real = trimesh.convex.convex_hull
    monkeypatch.setattr(trimesh.convex, "convex_hull", lambda *a, **k: calls.append(1) or real(*a, **k))
    sim_world.reset(sc)
    assert calls == []
    for n, c in first.items():
        np.testing.assert_allclose(sim_world.object_center(n), c, atol=1e-6)


def _check_projection(world: SimWorld, frame: CameraFrame, names: list[str]) -> int:
    """Project each object's centre with K + T_world_cam; it must land on that object's own pixels."""
    hits = 0
    for name in names:
        mask = frame.seg == object_id(name)
        border = mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()
        if mask.sum() < 300 or border:  # cut by the image edge: its centre may project outside
            continue
        uv, z = project_points(frame.K, frame.T_world_cam, world.object_center(name)[None])
        v, u = np.nonzero(mask)
        assert z[0] > 0
        # the projected centre sits inside the object's pixel bounding box and near its centroid
        assert u.min() - 3 <= uv[0, 0] <= u.max() + 3 and v.min() - 3 <= uv[0, 1] <= v.max() + 3, name
        extent = max(u.max() - u.min(), v.max() - v.min())
        assert np.hypot(uv[0, 0] - u.mean(), uv[0, 1] - v.mean()) < 0.35 * extent, name
        hits += 1
    return hits


def test_camera_poses_project_objects_onto_their_pixels(sim_world: SimWorld, k4) -> None:  # noqa: ANN001
    sc, obs = k4
    _, T_ref = base_camera_look_at()
    np.testing.assert_allclose(obs.base.T_world_cam, T_ref, atol=1e-5)
    assert _check_projection(sim_world, obs.base, sc.names) == len(sc.names)
    # wrist: hover over the target, the camera looking down at it
    T = sim_world.object_pose(sc.target)
    res = solve_ik(tcp_pose((T[0, 3], T[1, 3], 0.40), np.pi), sim_world.joint_positions)
    assert res.ok, res.reason
    for _ in range(15):
        sim_world.set_targets(np.concatenate([res.q, [0.0]]))
        sim_world.step_control()
    wrist = sim_world.observe().wrist
    np.testing.assert_allclose(wrist.T_world_cam, fk_wristcam(sim_world.joint_positions), atol=2e-3)
    assert _check_projection(sim_world, wrist, [sc.target]) == 1


def test_control_tracks_joint_targets_and_gripper(sim_world: SimWorld) -> None:
    sim_world.reset(sample_scenario("absent", seed=2))
    goal = Q_HOME + np.array([0.15, -0.1, 0.1, 0.05, 0.0, 0.3])
    for _ in range(8):
        sim_world.set_targets(np.concatenate([goal, [1.0]]))
        sim_world.step_control()
    np.testing.assert_allclose(sim_world.joint_positions, goal, atol=5e-3)
    np.testing.assert_allclose(sim_world.tcp_pose, fk_tcp(sim_world.joint_positions), atol=2e-3)
    assert sim_world.q[6] == 1.0
    assert sim_world.gripper_opening < 0.01  # nothing between the pads: closes fully
    f = sim_world.finger_positions
    assert abs(f[0] - f[1]) < 1e-3 and f.min() > FINGER_STROKE - 0.006  # coupled fingers
    sim_world.set_targets(np.concatenate([goal, [0.0]]))
    for _ in range(4):
        sim_world.step_control()
    assert sim_world.gripper_opening > 0.08 and sim_world.q[6] == 0.0
    with pytest.raises(ValueError, match="7 finite"):
        sim_world.set_targets(np.zeros(6))


def test_nothing_is_in_the_bin_after_reset(sim_world: SimWorld) -> None:
    sc = sample_scenario("distractors", k=4, seed=5)
    sim_world.reset(sc)
    assert sim_world.objects_in_bin() == []
    poses = sim_world.object_poses()
    assert set(poses) == {*sc.names, BIN_NAME}
    for p in sc.placements:  # objects rest where the scenario put them, upright
        x, y, z, qw, qx, qy, qz = poses[p.name]
        assert np.hypot(x - p.x, y - p.y) < 0.005 and abs(z) < 0.003 and abs(qx) < 0.02 and abs(qy) < 0.02
    ev = sim_world.evaluate(sc)
    assert not ev and sc.target in ev.reason
    assert not sim_world.evaluate(sample_scenario("absent", seed=1), abstained=False)


def test_minimal_shader_draws_the_same_pixels_as_sapiens_own(sim_world: SimWorld, k4) -> None:  # noqa: ANN001
    """The package's one-pass minimal shader against SAPIEN's built-in two-pass one, on the same scene:
    colour, depth and segmentation of every pixel that hits geometry must be bit-identical (the trained
    segmenters learnt from pictures of the built-in shader)."""
    import math

    import sapien

    from obeyed_core.sim import layout
    from obeyed_core.sim.cameras import SHADER_DIRS

    cfg = sim_world.config
    assert cfg.shader == "minimal" and SHADER_DIRS["minimal"].endswith("shaders/minimal")
    fovy = math.radians(cfg.fovy_deg)
    near_far = (layout.CAMERA_NEAR, layout.CAMERA_FAR)
    sapien.render.set_camera_shader_dir("minimal")  # SAPIEN's own, read when a camera is created
    ref = {"base": sim_world.scene.add_camera("ref-base", cfg.width, cfg.height, fovy, *near_far)}
    ref["base"].entity.set_pose(sim_world.base_camera.entity.pose)
    wrist_link = sim_world.wrist_camera.entity
    ref["wrist"] = sim_world.scene.add_mounted_camera("ref-wrist", wrist_link, sapien.Pose(), cfg.width,
                                                      cfg.height, fovy, *near_far)
    ours = {"base": sim_world.base_camera, "wrist": sim_world.wrist_camera}
    try:
        sim_world.scene.update_render()
        for cam in (*ours.values(), *ref.values()):
            cam.take_picture()
        for view in ("base", "wrist"):
            geo, geo_ref = (c.get_picture("PositionSegmentation") for c in (ours[view], ref[view]))
            hit = geo[..., 3] > 0
            assert hit.mean() > 0.5, view
            np.testing.assert_array_equal(geo, geo_ref)
            rgb, rgb_ref = (c.get_picture("Color")[..., :3] for c in (ours[view], ref[view]))
            np.testing.assert_array_equal(rgb[hit], rgb_ref[hit])
    finally:
        sim_world.scene.remove_entity(ref["base"].entity)
        wrist_link.remove_component(ref["wrist"])


def test_a_cpu_rasteriser_is_told_from_a_gpu_by_its_device_name(sim_world: SimWorld) -> None:
    """The studio starts without live 3D updates when its cameras render in software (see app.view_settings):
    Mesa's lavapipe names itself "llvmpipe", and a GPU's name mentions none of the CPU rasterisers."""
    assert is_software_renderer("llvmpipe (LLVM 15.0.6, 256 bits)")
    assert is_software_renderer("SwiftShader Device (Subzero)")
    assert not is_software_renderer("NVIDIA GeForce RTX 4090")
    assert not is_software_renderer("AMD Radeon Pro W7900 (RADV NAVI31)")
    assert sim_world.render_device  # what SAPIEN reports for the device it renders on
    assert sim_world.renders_in_software == is_software_renderer(sim_world.render_device)
