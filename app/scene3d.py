"""The studio's 3D scene: robot, table, bin, objects, both camera frusta and the grounded point cloud.

Meshes cast no shadows and the scene has plain lights: the browser redraws the scene on every pose update,
and in software WebGL (headless Chromium, CPU-only machines) shadow maps and image-based lighting multiply
the cost of each redraw.

The robot is the generated URDF. viser's own `viser.extras.ViserUrdf` needs `yourdfpy`, which viser only
pulls in with its dev extra; when it is importable we use it, otherwise `UrdfMeshView` draws the same
URDF's visual meshes and poses them with `robot.geometry.link_poses`, the library's joint-by-joint mirror of the
URDF chain. Both follow the same joint angles.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from obeyed_core.geometry.camera import backproject
from obeyed_core.robot.cell import BIN_SIZE, BIN_WALL
from obeyed_core.robot.geometry import link_poses
from obeyed_core.robot.gripper import FINGER_STROKE
from obeyed_core.robot.ur10e import JOINT_NAMES
from obeyed_core.sim import layout
from obeyed_core.sim.objects import ALL_OBJECTS, background_meshes, object_geometry, split_by_color
from obeyed_core.types import CameraFrame, GroundedObservation, View

MAX_CLOUD_POINTS = 5_000  # per view: enough to read an object's shape; cheap to redraw in software WebGL


def pose_to_wxyz_pos(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(wxyz, position) of a 4 x 4 rigid transform, for viser handles."""
    return vtf.SO3.from_matrix(np.asarray(T[:3, :3], np.float64)).wxyz, np.asarray(T[:3, 3], np.float64)


def pose7_to_matrix(p: list[float] | np.ndarray) -> np.ndarray:
    """[x, y, z, qw, qx, qy, qz] -> 4 x 4."""
    p = np.asarray(p, np.float64)
    T = np.eye(4)
    T[:3, :3] = vtf.SO3(p[3:7] / np.linalg.norm(p[3:7])).as_matrix()
    T[:3, 3] = p[:3]
    return T


def rgb255(rgba: tuple[float, ...]) -> tuple[int, int, int]:
    """0-255 RGB (truncated, alpha dropped) of a 0-1 colour, as viser's mesh colour takes it."""
    r, g, b = (int(255 * c) for c in rgba[:3])
    return r, g, b


class RobotView(Protocol):
    def update(self, q6: np.ndarray, finger: float) -> None: ...


@dataclass(frozen=True)
class UrdfVisual:
    """One `<visual>` of a URDF link: mesh file, link-frame origin, RGBA 0-1."""

    link: str
    mesh_path: Path
    origin: np.ndarray
    rgba: tuple[float, float, float, float]


def _origin(el: ET.Element | None) -> np.ndarray:
    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    T[:3, :3] = vtf.SO3.from_rpy_radians(*rpy).as_matrix()
    T[:3, 3] = xyz
    return T


def parse_urdf_visuals(urdf_path: Path) -> list[UrdfVisual]:
    """Every mesh visual of a URDF with its resolved colour (named materials included)."""
    root = ET.parse(urdf_path).getroot()
    colors: dict[str, tuple[float, float, float, float]] = {}
    for m in root.findall("material"):
        c = m.find("color")
        if c is not None:
            colors[m.get("name", "")] = tuple(float(v) for v in c.get("rgba", "0.7 0.7 0.7 1").split())  # type: ignore[assignment]
    out: list[UrdfVisual] = []
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            mat = vis.find("material")
            rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
            if mat is not None:
                c = mat.find("color")
                if c is not None:
                    rgba = tuple(float(v) for v in c.get("rgba", "").split())  # type: ignore[assignment]
                else:
                    rgba = colors.get(mat.get("name", ""), rgba)
            out.append(UrdfVisual(link.get("name", ""), urdf_path.parent / mesh.get("filename", ""),
                                  _origin(vis.find("origin")), rgba))
    return out


class UrdfMeshView:
    """The generated URDF's visual meshes, one frame per link, posed by `robot.geometry.link_poses`."""

    def __init__(self, server: viser.ViserServer, urdf_path: Path, root: str = "/robot") -> None:
        self._frames: dict[str, viser.FrameHandle] = {}
        for vis in parse_urdf_visuals(urdf_path):
            if vis.link not in self._frames:
                self._frames[vis.link] = server.scene.add_frame(f"{root}/{vis.link}", show_axes=False)
            mesh = trimesh.load(vis.mesh_path, force="mesh", process=False)
            if not isinstance(mesh, trimesh.Trimesh):  # force="mesh" merges a scene into one Trimesh
                raise ValueError(f"{vis.mesh_path}: loads as {type(mesh).__name__}, not a triangle mesh; "
                                 "point the URDF <mesh> at a mesh file")
            wxyz, pos = pose_to_wxyz_pos(vis.origin)
            server.scene.add_mesh_simple(
                f"{root}/{vis.link}/{vis.mesh_path.stem}", np.asarray(mesh.vertices, np.float32),
                np.asarray(mesh.faces, np.uint32), color=rgb255(vis.rgba),
                wxyz=wxyz, position=pos, cast_shadow=False)

    @property
    def links(self) -> list[str]:
        return list(self._frames)

    def update(self, q6: np.ndarray, finger: float) -> None:
        poses = link_poses(np.asarray(q6, np.float64), finger)
        for name, frame in self._frames.items():
            if name in poses:
                frame.wxyz, frame.position = pose_to_wxyz_pos(poses[name])


class ViserUrdfView:
    """viser.extras.ViserUrdf on the generated URDF (used when yourdfpy is installed)."""

    def __init__(self, server: viser.ViserServer, urdf_path: Path, root: str = "/robot") -> None:
        from viser.extras import ViserUrdf

        self._urdf = ViserUrdf(server, urdf_path, root_node_name=root)
        self._names = list(self._urdf.get_actuated_joint_names())

    def update(self, q6: np.ndarray, finger: float) -> None:
        values = dict(zip(JOINT_NAMES, np.asarray(q6, np.float64), strict=True))
        cfg = np.array([values.get(n, finger) for n in self._names])
        self._urdf.update_cfg(cfg)


def make_robot_view(server: viser.ViserServer, urdf_path: Path) -> RobotView:
    try:
        import yourdfpy  # noqa: F401
    except ImportError:
        return UrdfMeshView(server, urdf_path)
    return ViserUrdfView(server, urdf_path)


def _box(name: str, server: viser.ViserServer, lo: tuple[float, float, float], hi: tuple[float, float, float],
         color: tuple[int, int, int]) -> None:
    lo_a, hi_a = np.asarray(lo), np.asarray(hi)
    box = trimesh.creation.box(extents=hi_a - lo_a)
    server.scene.add_mesh_simple(name, np.asarray(box.vertices, np.float32), np.asarray(box.faces, np.uint32),
                                 color=color, position=(lo_a + hi_a) / 2, cast_shadow=False)


def bin_boxes() -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """The grey bin as five boxes (floor + four walls) from `layout`, the numbers the world builds it from."""
    cx, cy = layout.BIN_CENTER
    sx, sy, h = BIN_SIZE
    t = BIN_WALL
    x0, x1, y0, y1 = cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2
    return [((x0, y0, 0.0), (x1, y1, t)),
            ((x0, y0, 0.0), (x1, y0 + t, h)), ((x0, y1 - t, 0.0), (x1, y1, h)),
            ((x0, y0, 0.0), (x0 + t, y1, h)), ((x1 - t, y0, 0.0), (x1, y1, h))]


def frustum_fov(frame: CameraFrame) -> tuple[float, float]:
    """(vertical fov rad, aspect) of a pinhole frame."""
    fy = float(frame.K[1, 1])
    return 2.0 * float(np.arctan2(frame.height / 2.0, fy)), frame.width / frame.height


def grounded_cloud(frame: CameraFrame, g: GroundedObservation, view: View,
                   max_points: int = MAX_CLOUD_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """World points and colours of the selected task objects' depth in one view (the policy's geometry).

    Back-projects the grounded depth (metric only; relative depth has no scale) through the frame's K and
    T_world_cam, coloured by the colorized depth the policy sees; evenly subsampled to `max_points`.
    """
    gv = g.view(view)
    depth = gv.depth if gv.depth is not None else frame.depth
    if depth is None or not gv.mask.any():
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    pts = backproject(depth, frame.K, frame.T_world_cam, gv.mask)
    valid = np.isfinite(depth) & (depth > 0) & gv.mask
    cols = gv.image[valid]
    if len(pts) > max_points:
        idx = np.linspace(0, len(pts) - 1, max_points).astype(np.int64)
        pts, cols = pts[idx], cols[idx]
    return pts.astype(np.float32), np.ascontiguousarray(cols, np.uint8)


class Scene3D:
    """Owns every 3D node of the live view; `update` is cheap enough to call at the control rate."""

    def __init__(self, server: viser.ViserServer, urdf_path: Path) -> None:
        self.server = server
        scene = server.scene
        scene.set_up_direction("+z")
        # Plain lights instead of viser's image-based lighting and shadow maps: in headless software WebGL
        # each 3D redraw then costs a fraction, which is what keeps the camera images at 10 Hz there.
        scene.configure_environment_map(None)
        scene.configure_default_lights(True, cast_shadow=False)
        scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255), ground_color=(150, 140, 130),
                                   intensity=2.5, position=(0.0, 0.0, 1.0))  # sky is +z
        scene.add_light_ambient("/lights/ambient", intensity=1.2)
        scene.add_light_directional("/lights/key", intensity=2.0, position=(1.0, -1.0, 2.0))  # front right, above
        x0, x1 = layout.TABLE_X
        y0, y1 = layout.TABLE_Y
        _box("/table", server, (x0, y0, -layout.TABLE_THICKNESS), (x1, y1, -0.0005), (150, 120, 90))
        for i, (lo, hi) in enumerate(bin_boxes()):
            _box(f"/bin/part{i}", server, lo, hi, (125, 128, 132))
        self.robot = make_robot_view(server, urdf_path)
        self._objects: dict[str, viser.FrameHandle] = {}
        self._frusta: dict[str, viser.CameraFrustumHandle] = {}
        self._clouds: dict[str, viser.PointCloudHandle] = {}
        self._background: list[viser.FrameHandle] = []
        self.cloud_points: dict[str, int] = {}

    def set_objects(self, names: list[str]) -> None:
        """(Re)build the object meshes for a new scenario."""
        for h in self._objects.values():
            h.remove()
        self._objects = {}
        for name in names:
            spec = ALL_OBJECTS.get(name)
            if spec is None:
                continue
            slug = name.replace(" ", "_")
            frame = self.server.scene.add_frame(f"/objects/{slug}", show_axes=False)
            for i, part in enumerate(object_geometry(spec).parts):
                self.server.scene.add_mesh_simple(f"/objects/{slug}/part{i}", part.vertices, part.faces,
                                                  color=rgb255(part.rgba), cast_shadow=False)
            self._objects[name] = frame

    @property
    def object_names(self) -> list[str]:
        return list(self._objects)

    def set_background(self, name: str, seed: int) -> None:
        """The scenario's background meshes, drawn from the same seeded generator the world uses."""
        for h in self._background:
            h.remove()
        self._background = []
        for i, (mesh, pose) in enumerate(background_meshes(name, np.random.default_rng(seed))):
            wxyz, pos = pose_to_wxyz_pos(pose)
            frame = self.server.scene.add_frame(f"/background/b{i}", show_axes=False, wxyz=wxyz, position=pos)
            for j, (part, rgba) in enumerate(split_by_color(mesh)):
                self.server.scene.add_mesh_simple(
                    f"/background/b{i}/part{j}", np.asarray(part.vertices, np.float32),
                    np.asarray(part.faces, np.uint32), color=rgb255(rgba), side="double", cast_shadow=False)
            self._background.append(frame)

    def update_robot(self, q6: np.ndarray, finger: float) -> None:
        """`finger` is each finger's joint position, m (0 = open .. FINGER_STROKE = closed)."""
        self.robot.update(q6, float(np.clip(finger, 0.0, FINGER_STROKE)))

    def replay_pose(self, q: np.ndarray, cameras: dict[str, np.ndarray | None]) -> None:
        """Pose the robot from a recorded joint vector (six angles + the 0/1 gripper command) and move each
        camera frustum to its recorded T_world_cam, in one atomic update (one browser redraw). Objects stay
        where the live scene has them: recordings carry no object poses."""
        q = np.asarray(q, np.float64)
        finger = FINGER_STROKE * float(np.clip(q[6], 0.0, 1.0)) if len(q) > 6 else 0.0
        with self.server.atomic():
            self.update_robot(q[:6], finger)
            for view, T in cameras.items():
                h = self._frusta.get(view)
                if h is not None and T is not None:
                    h.wxyz, h.position = pose_to_wxyz_pos(np.asarray(T, np.float64))

    def update_objects(self, poses: dict[str, list[float]]) -> None:
        for name, frame in self._objects.items():
            if name in poses:
                frame.wxyz, frame.position = pose_to_wxyz_pos(pose7_to_matrix(poses[name]))

    def update_camera(self, view: str, frame: CameraFrame, image: np.ndarray | None = None) -> None:
        """Place (creating on first use) a view's frustum at its T_world_cam; optionally texture it."""
        wxyz, pos = pose_to_wxyz_pos(frame.T_world_cam)
        h = self._frusta.get(view)
        if h is None:
            fov, aspect = frustum_fov(frame)
            color = (40, 90, 220) if view == "base" else (230, 120, 20)
            h = self.server.scene.add_camera_frustum(f"/cameras/{view}", fov=fov, aspect=aspect, scale=0.08,
                                                     color=color, thickness=0.004, wxyz=wxyz, position=pos)
            self.server.scene.add_label(f"/cameras/{view}/label", f"{view} camera")
            self._frusta[view] = h
        else:
            h.wxyz, h.position = wxyz, pos
        if image is not None:
            h.image = image

    def update_cloud(self, view: str, points: np.ndarray, colors: np.ndarray) -> None:
        """Replace a view's grounded point cloud (hidden when empty)."""
        self.cloud_points[view] = len(points)
        h = self._clouds.get(view)
        if len(points) == 0:
            if h is not None:
                h.visible = False
            return
        if h is None:
            self._clouds[view] = self.server.scene.add_point_cloud(
                f"/grounded/{view}", points, colors, point_size=0.006, point_shape="circle")
        else:
            h.points, h.colors, h.visible = points, colors, True
