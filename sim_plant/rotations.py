"""Small quaternion / rotation helpers for the plant (scalar-last Hamilton quaternions).

Plain numpy on single 3-vectors and quaternions: the plant steps one body at a time, where
these are cheaper than building `scipy.spatial.transform.Rotation` objects every tick.
`q_AB` takes B vectors to A (docs/notation.md).
"""

from __future__ import annotations

import math

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b, scalar last."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with a non-negative scalar part (one canonical sign)."""
    q = np.asarray(q, dtype=float)
    n = math.sqrt(float(q @ q))
    if not n > 0.0:
        raise ValueError("zero or non-finite quaternion")
    q = q / n
    return q if q[3] >= 0.0 else -q


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (scalar last)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (scalar last, w >= 0) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    return quat_normalize(np.array(q))


def quat_exp(phi: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector `phi` [rad] (axis * angle)."""
    th = math.sqrt(float(phi @ phi))
    if th < 1e-8:
        # second-order series; exact to double precision for th < 1e-8
        return quat_normalize(np.array([0.5 * phi[0], 0.5 * phi[1], 0.5 * phi[2], 1.0 - th * th / 8.0]))
    s = math.sin(0.5 * th) / th
    return np.array([s * phi[0], s * phi[1], s * phi[2], math.cos(0.5 * th)])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] of a unit quaternion (angle in [0, pi])."""
    q = q if q[3] >= 0 else -q
    v = q[:3]
    s = math.sqrt(float(v @ v))
    if s < 1e-12:
        return 2.0 * v
    return v * (2.0 * math.atan2(s, q[3]) / s)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) @ v for a unit quaternion q."""
    return quat_to_matrix(q) @ v


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for single 3-vectors (numpy.cross is slow on tiny arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
