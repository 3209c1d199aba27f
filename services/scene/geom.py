"""Small MjSpec helpers: add visual geoms and rotations without repeating enum noise."""

from __future__ import annotations

import mujoco
import numpy as np

G = mujoco.mjtGeom


def add(body, kind: str, size, pos=(0, 0, 0), rgba=(0.5, 0.5, 0.5, 1), name: str = "", quat=None,
        fromto=None, material: str | None = None):
    """Add a geom of `kind` (box, sphere, capsule, cylinder, ellipsoid, plane) and return it."""
    gtype = {"box": G.mjGEOM_BOX, "sphere": G.mjGEOM_SPHERE, "capsule": G.mjGEOM_CAPSULE,
             "cylinder": G.mjGEOM_CYLINDER, "ellipsoid": G.mjGEOM_ELLIPSOID, "plane": G.mjGEOM_PLANE}[kind]
    size = list(size) + [0.0] * (3 - len(size))
    g = body.add_geom(type=gtype, size=size, rgba=list(rgba) if len(rgba) == 4 else [*rgba, 1.0])
    if name:
        g.name = name
    if fromto is not None:
        g.fromto = list(fromto)
    else:
        g.pos = list(pos)
    if quat is not None:
        g.quat = list(quat)
    if material:
        g.material = material
    g.contype = 0
    g.conaffinity = 0
    return g


def quat_axis_angle(axis, angle_rad: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation about `axis`."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    return np.array([np.cos(angle_rad / 2), *(np.sin(angle_rad / 2) * a)])


def quat_mul(a, b) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def quat_to_mat(q) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, float))
    return m.reshape(3, 3)


def mat_to_quat(m) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(m, float).reshape(9))
    return q


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle of the rotation taking frame b to frame a, in degrees."""
    c = (np.trace(r_a @ r_b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
