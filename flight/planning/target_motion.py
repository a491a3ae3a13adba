"""Nominal Target motion for the planner: the torque-free tumble at arbitrary sample times.

The same equations as `flight.models.tumble` (Euler's equations with the full inertia tensor,
scalar-last quaternion kinematics, RK4), compiled once with CasADi and unrolled over the sample
increments (`mapaccum`), so a 130 s prediction costs about a millisecond instead of ~0.1 s of
Python loop. `flight.models.tumble.propagate` is the reference it is tested against.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from flight.models.tumble import quat_to_matrix


def _derivs(q, w, J, J_inv):
    wd = -ca.mtimes(J_inv, ca.cross(w, ca.mtimes(J, w)))
    x, y, z, s = q[0], q[1], q[2], q[3]
    wx, wy, wz = w[0], w[1], w[2]
    qd = 0.5 * ca.vertcat(
        s * wx + y * wz - z * wy,
        s * wy - x * wz + z * wx,
        s * wz + x * wy - y * wx,
        -x * wx - y * wy - z * wz,
    )
    return qd, wd


@lru_cache(maxsize=16)
def _step_function(n_sub: int) -> ca.Function:
    """state (7) -> state after dt, with n_sub RK4 sub-steps of dt/n_sub."""
    st = ca.SX.sym("x", 7)
    dt = ca.SX.sym("dt")
    J = ca.SX.sym("J", 3, 3)
    Ji = ca.SX.sym("Ji", 3, 3)
    q, w = st[:4], st[4:]
    h = dt / n_sub
    for _ in range(n_sub):
        k1q, k1w = _derivs(q, w, J, Ji)
        k2q, k2w = _derivs(q + 0.5 * h * k1q, w + 0.5 * h * k1w, J, Ji)
        k3q, k3w = _derivs(q + 0.5 * h * k2q, w + 0.5 * h * k2w, J, Ji)
        k4q, k4w = _derivs(q + h * k3q, w + h * k3w, J, Ji)
        q = q + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
        w = w + h / 6.0 * (k1w + 2 * k2w + 2 * k3w + k4w)
        q = q / ca.norm_2(q)
    return ca.Function("tumble_step", [st, dt, J, Ji], [ca.vertcat(q, w)])


@lru_cache(maxsize=64)
def _accum(n: int) -> ca.Function:
    return _step_function(1).mapaccum("tumble_accum", n)


@lru_cache(maxsize=64)
def _partial(n: int) -> ca.Function:
    return _step_function(1).map(n)


def _pad(n: int, block: int = 64) -> int:
    return int(np.ceil(max(n, 1) / block) * block)


def propagate_fast(
    q_WT0: np.ndarray, w_T0: np.ndarray, J_T: np.ndarray, t_s: np.ndarray, max_step_s: float = 0.25
) -> tuple[np.ndarray, np.ndarray]:
    """Target attitude (K, 4) and rate (K, 3) at ascending times t_s >= 0 (one trajectory).

    RK4 on a uniform grid of step h <= max_step_s from t = 0, then one partial RK4 step from the
    grid point below each requested time. Sample counts are padded to blocks of 64 so that few
    distinct functions are ever built.
    """
    t_s = np.asarray(t_s, dtype=float)
    if t_s.ndim != 1 or len(t_s) == 0 or t_s[0] < 0 or np.any(np.diff(t_s) < 0):
        raise ValueError("t_s must be a non-empty ascending array of times >= 0")
    h = float(max_step_s)
    n_grid = int(np.floor(t_s[-1] / h + 1e-9))
    n_pad = _pad(n_grid)
    dts = np.zeros(n_pad)
    dts[:n_grid] = h
    J = np.asarray(J_T, dtype=float)
    J_inv = np.linalg.inv(J)
    q0 = np.asarray(q_WT0, dtype=float)
    x0 = np.concatenate([q0 / np.linalg.norm(q0), np.asarray(w_T0, dtype=float)])
    grid = np.asarray(_accum(n_pad)(x0, dts, J, J_inv))  # (7, n_pad): state at (i + 1) h
    states = np.concatenate([x0[:, None], grid[:, :n_grid]], axis=1)  # state at i h, i = 0..n_grid
    base = np.minimum(np.floor(t_s / h + 1e-9).astype(int), n_grid)
    rem = t_s - base * h
    k = len(t_s)
    k_pad = _pad(k)
    xs = np.zeros((7, k_pad))
    xs[:, :k] = states[:, base]
    xs[3, k:] = 1.0
    rs = np.zeros(k_pad)
    rs[:k] = rem
    out = np.asarray(_partial(k_pad)(xs, rs, J, J_inv))[:, :k]
    return out[:4].T.copy(), out[4:].T.copy()


class TargetTrajectory:
    """Nominal Target pose at sample times: R_WT (K, 3, 3), p_WT (K, 3), w_T (K, 3).

    The Target's centre of mass moves uniformly: p_WT(t) = p_WT0 + v_WT t (v_WT = 0 in the JEM).
    """

    def __init__(self, q_WT0, w_T0, J_T, p_WT0, v_WT, t_s, max_step_s: float = 0.25):
        self.t_s = np.asarray(t_s, dtype=float)
        self.q_WT, self.w_T = propagate_fast(q_WT0, w_T0, J_T, self.t_s, max_step_s)
        self.R_WT = quat_to_matrix(self.q_WT)
        self.p_WT = np.asarray(p_WT0, float)[None, :] + self.t_s[:, None] * np.asarray(v_WT, float)[None, :]
        self.v_WT = np.broadcast_to(np.asarray(v_WT, dtype=float), self.p_WT.shape)

    def mp_state(self, p_T_MP: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MP position and velocity in W at every sample: p = p_WT + R p_MP, v = v_WT + R (w x p_MP)."""
        p = self.p_WT + self.R_WT @ p_T_MP
        v = self.v_WT + np.einsum("kij,kj->ki", self.R_WT, np.cross(self.w_T, p_T_MP))
        return p, v
