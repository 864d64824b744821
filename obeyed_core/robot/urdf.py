"""The generated URDF and its meshes: the one robot description the simulator loads and the 3D view draws.

No robot assets ship with the project, so the description is written from `geometry` (primitives of
realistic size, masses, the joint chain) on first use.

Gripper coupling: right_finger_joint carries a URDF <mimic> of left_finger_joint. SAPIEN 3.0.3's loader
turns a mimic between two sibling joints into a fixed tendon (stiffness 1e5); other loaders may ignore
mimic, in which case drive both finger joints to the same target (uncoupled fingers let a grasped object
drift ~1 cm).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh

from obeyed_core import atomic
from obeyed_core.robot.geometry import JOINTS, LINK_GEOMETRY, LINK_MASSES, MATERIAL_RGBA, Primitive

URDF_NAME = "ur10e_2f85.urdf"



def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-9:  # gimbal lock: put everything into roll
        return math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def _num(x: float) -> str:
    v = float(x)
    return "0" if abs(v) < 1e-15 else f"{v:.12g}"


def _origin(T: np.ndarray) -> str:
    xyz = " ".join(_num(v) for v in T[:3, 3])
    rpy = " ".join(_num(v) for v in _rpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _mass_properties(link: str) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and inertia (about the COM, link axes) from the link's solid primitives."""
    mass = LINK_MASSES[link]
    prims = [p for p in LINK_GEOMETRY[link] if p.collide]
    if not prims:  # frame-only links: a token mass so the articulation stays well posed
        return mass, np.zeros(3), np.eye(3) * 1e-7
    vols = np.array([p.volume for p in prims])
    masses = mass * vols / vols.sum()
    com = sum(m * p.T[:3, 3] for m, p in zip(masses, prims, strict=True)) / mass
    inertia = np.zeros((3, 3))
    for m, p in zip(masses, prims, strict=True):
        R, c = p.T[:3, :3], p.T[:3, 3] - com
        inertia += R @ p.local_inertia(m) @ R.T + m * (c @ c * np.eye(3) - np.outer(c, c))
    return mass, com, inertia


def _mesh_bytes(prims: list[Primitive]) -> bytes:
    mesh = trimesh.util.concatenate([p.mesh() for p in prims])
    return trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False).encode()


def _shape_xml(p: Primitive) -> str:
    if p.kind == "cylinder":
        geom = f'<cylinder radius="{_num(p.size[0])}" length="{_num(p.size[1])}"/>'
    else:
        geom = f'<box size="{" ".join(_num(s) for s in p.size)}"/>'
    return f"{_origin(p.T)}<geometry>{geom}</geometry>"


def _build_files() -> tuple[str, dict[str, bytes]]:
    """URDF text and mesh files (relative path -> bytes), deterministic for the same code."""
    meshes: dict[str, bytes] = {}
    lines = ['<?xml version="1.0"?>', '<robot name="ur10e_2f85">']
    for name, rgba in MATERIAL_RGBA.items():
        lines.append(f'  <material name="{name}"><color rgba="{" ".join(_num(c) for c in rgba)}"/></material>')
    for link, prims in LINK_GEOMETRY.items():
        lines.append(f'  <link name="{link}">')
        mass, com, inertia = _mass_properties(link)
        lines.append(f'    <inertial><origin xyz="{" ".join(_num(v) for v in com)}" rpy="0 0 0"/>'
                     f'<mass value="{_num(mass)}"/>'
                     f'<inertia ixx="{_num(inertia[0, 0])}" ixy="{_num(inertia[0, 1])}" ixz="{_num(inertia[0, 2])}"'
                     f' iyy="{_num(inertia[1, 1])}" iyz="{_num(inertia[1, 2])}" izz="{_num(inertia[2, 2])}"/>'
                     "</inertial>")
        for material in MATERIAL_RGBA:
            group = [p for p in prims if p.material == material]
            if not group:
                continue
            rel = f"meshes/{link}_{material}.obj"
            meshes[rel] = _mesh_bytes(group)
            lines.append(f'    <visual name="{link}_{material}"><origin xyz="0 0 0" rpy="0 0 0"/>'
                         f'<geometry><mesh filename="{rel}"/></geometry><material name="{material}"/></visual>')
        for p in prims:
            if p.collide:
                lines.append(f"    <collision>{_shape_xml(p)}</collision>")
        lines.append("  </link>")
    for j in JOINTS:
        lines.append(f'  <joint name="{j.name}" type="{j.kind}">')
        lines.append(f'    <parent link="{j.parent}"/><child link="{j.child}"/>{_origin(j.origin)}')
        if j.kind != "fixed":
            lines.append(f'    <axis xyz="{" ".join(_num(v) for v in j.axis)}"/>')
            lines.append(f'    <limit lower="{_num(j.lower)}" upper="{_num(j.upper)}" effort="{_num(j.effort)}"'
                         f' velocity="{_num(j.velocity)}"/>')
        if j.mimic:
            lines.append(f'    <mimic joint="{j.mimic}" multiplier="1" offset="0"/>')
        lines.append("  </joint>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n", meshes


def _write_if_changed(path: Path, data: bytes) -> bool:
    """Atomic write (temp file + rename) unless the file already holds exactly `data`."""
    if path.is_file() and path.read_bytes() == data:
        return False
    atomic.write_bytes(path, data)
    return True


def write_robot_assets(out_dir: Path) -> Path:
    """Write the URDF (out_dir/ur10e_2f85.urdf) and its meshes (out_dir/meshes); return the URDF path.

    Idempotent: files that already hold the same content are left alone, so concurrent processes and
    repeated runs do not rewrite them; changed files are replaced atomically.
    """
    out_dir = Path(out_dir)
    urdf, meshes = _build_files()
    for rel, data in meshes.items():  # meshes first: a URDF on disk never names a missing mesh
        _write_if_changed(out_dir / rel, data)
    path = out_dir / URDF_NAME
    _write_if_changed(path, urdf.encode())
    return path
