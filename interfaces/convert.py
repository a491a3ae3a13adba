"""Conversions between numpy arrays and the wire types (Vec3, Quat, Matrix, packed float32)."""

from __future__ import annotations

import numpy as np

from interfaces.msgs import DecodeError, Matrix, Quat, Vec3


def vec3(a) -> Vec3:
    x, y, z = (float(v) for v in a)
    return Vec3(x=x, y=y, z=z)


def _floats(a) -> list[float] | tuple[float, ...]:
    """The elements of a 1-D float array as Python floats (`tolist`: the same values as float()
    of each, about 3x faster, and these run ~30 times per lockstep tick), else float() of each."""
    if type(a) is np.ndarray and a.ndim == 1 and a.dtype.char in "fd":
        return a.tolist()
    return tuple(float(v) for v in a)


def set_vec3(field: Vec3, a) -> None:
    field.x, field.y, field.z = _floats(a)


def np3(v: Vec3) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def quat(q) -> Quat:
    """Scalar-last [x, y, z, w] array to Quat."""
    x, y, z, w = (float(v) for v in q)
    return Quat(x=x, y=y, z=z, w=w)


def set_quat(field: Quat, q) -> None:
    field.x, field.y, field.z, field.w = _floats(q)


def npq(q: Quat) -> np.ndarray:
    """Quat to a scalar-last [x, y, z, w] array."""
    return np.array([q.x, q.y, q.z, q.w])


def matrix(a) -> Matrix:
    a = np.atleast_2d(np.asarray(a, dtype=float))
    return Matrix(rows=a.shape[0], cols=a.shape[1], data=a.ravel().tolist())


def npmat(m: Matrix) -> np.ndarray:
    if len(m.data) != m.rows * m.cols:
        raise DecodeError(f"Matrix has {len(m.data)} entries, expected rows*cols = {m.rows * m.cols}")
    return np.asarray(m.data, dtype=float).reshape(m.rows, m.cols)


def pack_f32(a: np.ndarray) -> bytes:
    """Little-endian float32 bytes of an array (C order)."""
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def unpack_f32(data: bytes, shape: tuple[int, ...]) -> np.ndarray:
    """Inverse of pack_f32, without per-element Python work; DecodeError on a size mismatch."""
    n = int(np.prod(shape))
    if len(data) != 4 * n:
        raise DecodeError(f"packed float32 array has {len(data)} bytes, expected {4 * n} for shape {shape}")
    return np.frombuffer(data, dtype="<f4").reshape(shape)


def rows(values, width: int) -> np.ndarray:
    """A repeated double field holding rows of `width` as an (n, width) array."""
    a = np.asarray(values, dtype=float)
    if a.size % width:
        raise DecodeError(f"array of {a.size} values is not a whole number of rows of {width}")
    return a.reshape(-1, width)
