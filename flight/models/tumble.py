"""Flight's model of the Target's torque-free tumble (an implementation independent of the plant's).

Batch-capable: leading dimensions of `q_WT` (..., 4) and `w_T` (..., 3) are trials, so the
uncertainty bound and the planner propagate many tumbles with one vectorised loop over time;
`J_T` is one (3, 3) inertia for all, or one per trial (..., 3, 3).
Quaternions are scalar last [x, y, z, w]; `q_WT` takes T vectors to W; `w_T` is in T [rad/s].
"""

from __future__ import annotations

import numpy as np


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a*b of scalar-last quaternions, broadcasting over leading dims."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4), scalar last."""
    q = np.asarray(q)
    if q.ndim == 1:  # one quaternion: plain floats, several times faster than the batch path
        x, y, z, w = (float(v) for v in q)
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def _derivatives(q, w, J, J_inv):
    if J.ndim > 2:  # one inertia per trial (..., 3, 3)
        Jw = np.einsum("...ij,...j->...i", J, w)
        w_dot = np.einsum("...ij,...j->...i", J_inv, -np.cross(w, Jw))
    else:
        Jw = w @ J.T
        w_dot = -np.cross(w, Jw) @ J_inv.T
    w_quat = np.concatenate([w, np.zeros(w.shape[:-1] + (1,))], axis=-1)
    q_dot = 0.5 * quat_multiply(q, w_quat)
    return q_dot, w_dot


def rk4_step(q_WT: np.ndarray, w_T: np.ndarray, J_T: np.ndarray, dt_s: float, J_inv=None):
    """One classical RK4 step of Euler's equations and quaternion kinematics; q renormalised."""
    if J_inv is None:
        J_inv = np.linalg.inv(J_T)
    k1q, k1w = _derivatives(q_WT, w_T, J_T, J_inv)
    k2q, k2w = _derivatives(q_WT + 0.5 * dt_s * k1q, w_T + 0.5 * dt_s * k1w, J_T, J_inv)
    k3q, k3w = _derivatives(q_WT + 0.5 * dt_s * k2q, w_T + 0.5 * dt_s * k2w, J_T, J_inv)
    k4q, k4w = _derivatives(q_WT + dt_s * k3q, w_T + dt_s * k3w, J_T, J_inv)
    q = q_WT + dt_s / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
    w = w_T + dt_s / 6.0 * (k1w + 2 * k2w + 2 * k3w + k4w)
    return q / np.linalg.norm(q, axis=-1, keepdims=True), w


def propagate(
    q_WT0: np.ndarray,
    w_T0: np.ndarray,
    J_T: np.ndarray,
    t_s: np.ndarray,
    max_step_s: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Target attitude and rate at the sample times `t_s` (ascending, t_s[0] >= 0 from the initial state).

    Returns `q_WT` (K, ..., 4) and `w_T` (K, ..., 3) for K = len(t_s). Between samples RK4
    sub-steps no longer than `max_step_s` [s] are taken.
    """
    t_s = np.asarray(t_s, dtype=float)
    J_T = np.asarray(J_T, dtype=float)
    J_inv = np.linalg.inv(J_T)
    q = np.array(q_WT0, dtype=float)
    w = np.array(w_T0, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    if q.ndim == 1 and w.ndim == 1:
        return _propagate_one(q, w, J_T, J_inv, t_s, max_step_s)
    out_q = np.empty((len(t_s),) + q.shape)
    out_w = np.empty((len(t_s),) + w.shape)
    for k, (n, h) in enumerate(_sub_steps(t_s, max_step_s)):
        for _ in range(n):
            q, w = rk4_step(q, w, J_T, h, J_inv)
        out_q[k] = q
        out_w[k] = w
    return out_q, out_w


def _sub_steps(t_s, max_step_s: float):
    """Per sample time: (number, length [s]) of the RK4 sub-steps from the previous one (from 0)."""
    t = 0.0
    for tk in t_s:
        span = float(tk) - t
        if span < -1e-12:
            raise ValueError(f"t_s must be ascending and >= 0; got {tk} after {t}")
        n = max(1, int(np.ceil(span / max_step_s - 1e-9))) if span > 0 else 0
        yield n, (span / n if n else 0.0)
        t = float(tk)


def _as_floats(J_T, J_inv, q, w) -> tuple[list, list, list]:
    """J, J^-1 as nested float lists and the state (q, w) as one float list, for `_rk4_one`."""
    J = [[float(v) for v in row] for row in J_T]
    Ji = [[float(v) for v in row] for row in J_inv]
    return J, Ji, [float(v) for v in q] + [float(v) for v in w]


def _propagate_one(q, w, J_T, J_inv, t_s, max_step_s):
    """`propagate` of a single state in plain floats: the same RK4 sub-steps as the batch path,
    an order of magnitude faster than numpy on 3-vectors (flight's per-keyframe fits call it)."""
    J, Ji, st = _as_floats(J_T, J_inv, q, w)
    out_q = np.empty((len(t_s), 4))
    out_w = np.empty((len(t_s), 3))
    for k, (n, h) in enumerate(_sub_steps(t_s, max_step_s)):
        for _ in range(n):
            st = _rk4_one(st, J, Ji, h)
        out_q[k] = st[:4]
        out_w[k] = st[4:]
    return out_q, out_w


def advance_one(q_WT, w_T, J_T, J_inv, span_s: float, max_step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One state (4,), (3,) carried by span_s [s] in equal RK4 sub-steps of at most max_step_s, in plain
    floats; span_s may be negative (the torque-free ODE is reversible)."""
    if span_s == 0:
        return np.array(q_WT, dtype=float), np.array(w_T, dtype=float)
    n = max(1, int(np.ceil(abs(span_s) / max_step_s - 1e-9)))
    h = span_s / n
    J, Ji, st = _as_floats(J_T, J_inv, q_WT, w_T)
    for _ in range(n):
        st = _rk4_one(st, J, Ji, h)
    return np.array(st[:4]), np.array(st[4:])


def _deriv_one(s, J, Ji):
    """(q_dot, w_dot) components of the state (qx, qy, qz, qw, wx, wy, wz): floats or arrays."""
    qx, qy, qz, qw, wx, wy, wz = s
    hx = J[0][0] * wx + J[0][1] * wy + J[0][2] * wz
    hy = J[1][0] * wx + J[1][1] * wy + J[1][2] * wz
    hz = J[2][0] * wx + J[2][1] * wy + J[2][2] * wz
    cx = wy * hz - wz * hy
    cy = wz * hx - wx * hz
    cz = wx * hy - wy * hx
    return (
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy - qx * wz + qz * wx),
        0.5 * (qw * wz + qx * wy - qy * wx),
        0.5 * (-qx * wx - qy * wy - qz * wz),
        -(Ji[0][0] * cx + Ji[0][1] * cy + Ji[0][2] * cz),
        -(Ji[1][0] * cx + Ji[1][1] * cy + Ji[1][2] * cz),
        -(Ji[2][0] * cx + Ji[2][1] * cy + Ji[2][2] * cz),
    )


def _rk4_one(s, J, Ji, h):
    k1 = _deriv_one(s, J, Ji)
    k2 = _deriv_one([a + 0.5 * h * b for a, b in zip(s, k1, strict=True)], J, Ji)
    k3 = _deriv_one([a + 0.5 * h * b for a, b in zip(s, k2, strict=True)], J, Ji)
    k4 = _deriv_one([a + h * b for a, b in zip(s, k3, strict=True)], J, Ji)
    s = [a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)]
    n = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + s[3] * s[3]) ** 0.5
    return [s[0] / n, s[1] / n, s[2] / n, s[3] / n, s[4], s[5], s[6]]


def _derivatives_soa(q, w, J, J_inv):
    """Structure-of-arrays derivatives: q (4, n), w (3, n); J, J_inv (3, 3) or (3, 3, n).

    Written component by component (no BLAS), so a trial's result does not depend on the batch
    it is computed in, and per-trial inertia tensors broadcast like shared ones.
    """
    d = _deriv_one((q[0], q[1], q[2], q[3], w[0], w[1], w[2]), J, J_inv)
    return np.stack(d[:4]), np.stack(d[4:])


def rk4_step_soa(q: np.ndarray, w: np.ndarray, J, J_inv, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step on structure-of-arrays batches (q (4, n), w (3, n)); q renormalised.

    The same scheme as `rk4_step`, laid out for large trial batches (Monte Carlo bounds).
    """
    k1q, k1w = _derivatives_soa(q, w, J, J_inv)
    k2q, k2w = _derivatives_soa(q + 0.5 * h * k1q, w + 0.5 * h * k1w, J, J_inv)
    k3q, k3w = _derivatives_soa(q + 0.5 * h * k2q, w + 0.5 * h * k2w, J, J_inv)
    k4q, k4w = _derivatives_soa(q + h * k3q, w + h * k3w, J, J_inv)
    q = q + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
    w = w + h / 6.0 * (k1w + 2 * k2w + 2 * k3w + k4w)
    return q / np.sqrt(np.sum(q * q, axis=0)), w
