"""Rotations, one implementation each: quaternions (both component orders) and matrices,
the 6-D rotation representation, rotations about the axes, and the SO(3) logarithm.

Conventions. A rotation matrix R (3, 3) maps vectors of the rotated frame into the
reference frame (v_ref = R v_rot). Quaternions are unit, with the scalar part named w:
MuJoCo, the IMU and the robot description order them (w, x, y, z) ("wxyz"); Foxglove's
schemas and the recordings order them (x, y, z, w) ("xyzw"). Functions say which.

The compiled control tick keeps its own numba kernels (`hmc_app.control.hand_kinematics`),
tested against this module. numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "quaternion_xyzw_to_matrix",
    "quaternion_wxyz_to_matrix",
    "matrix_to_quaternion_xyzw",
    "rotation_to_6d",
    "rotation_from_6d",
    "rotation_x",
    "rotation_y",
    "rotation_z",
    "yaw_quaternion_wxyz",
    "so3_log",
]


def quaternion_xyzw_to_matrix(q) -> np.ndarray:
    """Quaternions (..., 4) as (x, y, z, w) -> rotation matrices (..., 3, 3); each
    quaternion is normalized first."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def quaternion_wxyz_to_matrix(q) -> np.ndarray:
    """Quaternions (..., 4) as (w, x, y, z) (MuJoCo's order) -> rotation matrices (..., 3, 3);
    each quaternion is normalized first."""
    q = np.asarray(q, dtype=float)
    return quaternion_xyzw_to_matrix(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def matrix_to_quaternion_xyzw(r: Sequence[Sequence[float]] | np.ndarray) -> tuple[float, float, float, float]:
    """One 3 x 3 rotation matrix (nested sequences or an array) -> the unit quaternion
    (x, y, z, w) with w >= 0 (Shepperd's method: the largest of the four squares first, so
    no division by a small number). Plain floats: the recorder's writer calls it per pose."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = ((float(v) for v in row) for row in r)
    tr = r00 + r11 + r22
    if tr >= max(r00, r11, r22):
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 0.0))
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 0.0))
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return x / n, y / n, z / n, w / n


def rotation_to_6d(rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 6): the first two columns, concatenated (the
    continuous 6-D representation of Zhou et al., 2019)."""
    r = np.asarray(rotation)
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def rotation_from_6d(d6: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) rotation matrices by Gram-Schmidt (inverse of
    `rotation_to_6d` for a rotation; the nearest rotation of that kind for a prediction)."""
    d = np.asarray(d6, dtype=float)
    a, b = d[..., :3], d[..., 3:]
    x = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b - np.sum(x * b, axis=-1, keepdims=True) * x
    y = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def rotation_x(angle: float) -> np.ndarray:
    """The rotation by `angle` [rad] about x."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(angle: float) -> np.ndarray:
    """The rotation by `angle` [rad] about y."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(angle: float) -> np.ndarray:
    """The rotation by `angle` [rad] about z."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_quaternion_wxyz(yaw: float) -> np.ndarray:
    """The quaternion (w, x, y, z) of a rotation by `yaw` [rad] about z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def so3_log(r: np.ndarray) -> np.ndarray:
    """The rotation vector theta * axis [rad] of a rotation matrix (the SO(3) logarithm),
    theta in [0, pi]. Near theta = pi the antisymmetric part R - R^T = 2 sin(theta) [a]x
    vanishes, so the axis a comes from the symmetric part,
    (R + R^T) / 2 - cos(theta) I = (1 - cos theta) a a^T: its column k with the largest
    diagonal entry (the best conditioned), normalized, with the sign that R - R^T gives."""
    r = np.asarray(r, dtype=float)
    c = min(1.0, max(-1.0, 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)))
    theta = math.acos(c)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if theta < 1e-6:
        return 0.5 * w
    if math.pi - theta < 1e-4:
        k = int(np.argmax(np.diag(r)))
        axis = 0.5 * (r[:, k] + r[k, :])
        axis[k] = r[k, k] - c
        if axis @ w < 0:
            axis = -axis
        n = float(np.linalg.norm(axis))
        return theta * axis / n if n > 0 else np.zeros(3)
    return theta / (2.0 * math.sin(theta)) * w
