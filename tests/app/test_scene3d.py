"""The 3D scene: the generated URDF drawn link by link at the kinematics' poses, and the grounded point cloud."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser
import viser.transforms as vtf

from app.scene3d import (
    Scene3D,
    UrdfMeshView,
    grounded_cloud,
    parse_urdf_visuals,
    pose7_to_matrix,
    pose_to_wxyz_pos,
)
from obeyed_core.robot.geometry import LINK_GEOMETRY, MATERIAL_RGBA, link_poses
from obeyed_core.robot.ur10e import Q_HOME
from obeyed_core.robot.urdf import write_robot_assets
from obeyed_core.types import CameraFrame, GroundedObservation, GroundedView, Proposals, Selection


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    srv = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def urdf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_robot_assets(tmp_path_factory.mktemp("robot"))


def test_urdf_visuals_cover_every_link_with_their_material_colours(urdf: Path) -> None:
    vis = parse_urdf_visuals(urdf)
    assert {v.link for v in vis} == {k for k, prims in LINK_GEOMETRY.items() if prims}
    assert all(v.mesh_path.is_file() for v in vis)
    assert {v.rgba for v in vis} <= set(MATERIAL_RGBA.values())


def test_robot_links_follow_the_joint_angles(server: viser.ViserServer, urdf: Path) -> None:
    view = UrdfMeshView(server, urdf, root="/test_robot")
    q = Q_HOME + np.array([0.3, -0.2, 0.25, 0.1, -0.4, 0.5])
    view.update(q, 0.02)
    poses = link_poses(q, 0.02)
    for link, frame in view._frames.items():
        np.testing.assert_allclose(np.asarray(frame.position), poses[link][:3, 3], atol=1e-6)
        R = vtf.SO3(np.asarray(frame.wxyz)).as_matrix()
        np.testing.assert_allclose(R, poses[link][:3, :3], atol=1e-6)


def test_pose_conversions_round_trip() -> None:
    T = np.eye(4)
    T[:3, :3] = vtf.SO3.from_rpy_radians(0.3, -0.5, 1.2).as_matrix()
    T[:3, 3] = (0.1, -0.2, 0.3)
    wxyz, pos = pose_to_wxyz_pos(T)
    np.testing.assert_allclose(pose7_to_matrix([*pos, *wxyz]), T, atol=1e-9)


def test_grounded_cloud_backprojects_only_the_selected_pixels() -> None:
    h, w = 40, 60
    K = np.array([[50.0, 0, (w - 1) / 2], [0, 50.0, (h - 1) / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 1.0)
    depth = np.full((h, w), 0.8, np.float32)
    mask = np.zeros((h, w), bool)
    mask[10:20, 30:40] = True
    image = np.zeros((h, w, 3), np.uint8)
    image[mask] = (200, 10, 10)
    props = Proposals(mask[None], ["object"], np.ones(1, np.float32))
    gv = GroundedView(image=image, policy_image=np.zeros((224, 224, 3), np.uint8), mask=mask, keep_mask=mask,
                      proposals=props, selection=Selection({"spam tin": [1]}, "sim oracle"), depth=depth)
    g = GroundedObservation(base=gv, wrist=gv, names=["spam tin"])
    frame = CameraFrame(rgb=image, K=K, T_world_cam=T, depth=depth)
    pts, cols = grounded_cloud(frame, g, "base")
    assert len(pts) == mask.sum()
    np.testing.assert_allclose(pts[:, 2], 1.8, atol=1e-5)  # camera z + depth along the identity rotation
    u = (pts[:, 0] - 0.5) / 0.8 * 50 + K[0, 2]
    assert u.min() >= 29.5 and u.max() <= 39.5
    assert (cols == (200, 10, 10)).all()
    few, _ = grounded_cloud(frame, g, "base", max_points=7)
    assert len(few) == 7


def test_scene_builds_objects_and_backgrounds(server: viser.ViserServer, urdf: Path) -> None:
    scene = Scene3D(server, urdf)
    scene.set_objects(["ketchup bottle", "spam tin", "grey bin"])
    assert scene.object_names == ["ketchup bottle", "spam tin"]  # the bin is static, drawn once
    scene.update_objects({"spam tin": [0.6, 0.1, 0.0, 1.0, 0.0, 0.0, 0.0]})
    np.testing.assert_allclose(np.asarray(scene._objects["spam tin"].position), (0.6, 0.1, 0.0))
    scene.set_background("tablecloth+backdrop", 4)
    assert len(scene._background) == 2
    scene.set_background("none", 4)
    assert scene._background == []
