"""Truth model of the Chaser: a 6-DOF rigid body driven only by the propulsion wrench
(and an optional disturbance force in W).

State: p_WC [m], v_WC [m/s], q_WC (scalar last), w_C [rad/s]. Inputs per interval: F_C [N] and
tau_C [N m] held constant in C (zero-order hold, as the PMC applies them), F_dist_W [N].
Integrated with classical RK4 (exact for a constant force without rotation); the quaternion is
renormalised after each step.
"""

from __future__ import annotations

import math

import numpy as np

from .rotations import quat_normalize, quat_to_matrix


class ChaserBody:
    """Newton-Euler rigid body in W (ISS microgravity: no gravity, no orbital terms)."""

    def __init__(
        self,
        mass: float,
        J_C: np.ndarray,
        p_WC0: np.ndarray,
        q_WC0: np.ndarray,
        v_WC0: np.ndarray | None = None,
        w_C0: np.ndarray | None = None,
        max_step_s: float = 0.016,
    ):
        self.m = float(mass)
        self.J = np.asarray(J_C, dtype=float)
        self.J_inv = np.linalg.inv(self.J)
        self.p = np.asarray(p_WC0, dtype=float).copy()
        self.v = np.zeros(3) if v_WC0 is None else np.asarray(v_WC0, dtype=float).copy()
        self.q = quat_normalize(q_WC0)
        self.w = np.zeros(3) if w_C0 is None else np.asarray(w_C0, dtype=float).copy()
        self.max_step_s = float(max_step_s)
        self.specific_force_C = np.zeros(3)  # [m/s^2] mean non-gravitational acceleration, last interval
        self._Jl = [[float(v) for v in row] for row in self.J]
        self._Jil = [[float(v) for v in row] for row in self.J_inv]

    def step(self, dt_s: float, F_C: np.ndarray, tau_C: np.ndarray, F_dist_W: np.ndarray | None = None) -> None:
        """Advance by dt_s [s] with F_C [N], tau_C [N m] constant in C and F_dist_W [N] in W."""
        F_W = (0.0, 0.0, 0.0) if F_dist_W is None else tuple(float(v) for v in F_dist_W)
        F = tuple(float(v) for v in F_C)
        tau = tuple(float(v) for v in tau_C)
        R0 = quat_to_matrix(self.q)
        n = max(1, math.ceil(dt_s / self.max_step_s - 1e-9))
        h = dt_s / n
        y = [*self.p, *self.v, *self.q, *self.w]
        for _ in range(n):
            y = _rk4(y, h, F, tau, F_W, self._Jl, self._Jil, 1.0 / self.m)
            qn = math.sqrt(y[6] ** 2 + y[7] ** 2 + y[8] ** 2 + y[9] ** 2)
            y[6:10] = [c / qn for c in y[6:10]]
        self.p = np.array(y[0:3])
        self.v = np.array(y[3:6])
        self.q = quat_normalize(np.array(y[6:10]))
        self.w = np.array(y[10:13])
        R1 = quat_to_matrix(self.q)
        # what an accelerometer at the CoM senses over the interval: thrust is fixed in C; the
        # disturbance is fixed in W, rotated with the mean of the two end attitudes
        self.specific_force_C = np.array(F) / self.m + 0.5 * (R0.T + R1.T) @ np.array(F_W) / self.m

    def set_state(self, p_WC, v_WC, q_WC, w_C, specific_force_C=None) -> None:
        """Overwrite the state (scripted / kinematic motion)."""
        self.p = np.asarray(p_WC, dtype=float).copy()
        self.v = np.asarray(v_WC, dtype=float).copy()
        self.q = quat_normalize(q_WC)
        self.w = np.asarray(w_C, dtype=float).copy()
        if specific_force_C is not None:
            self.specific_force_C = np.asarray(specific_force_C, dtype=float).copy()

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.p.copy(), self.v.copy(), self.q.copy(), self.w.copy()


def _deriv(y, F, tau, F_W, J, Ji, inv_m):
    """d/dt of [p, v, q, w] (13 plain floats): thrust F in C rotated by q, disturbance in W."""
    qx, qy, qz, qw = y[6], y[7], y[8], y[9]
    wx, wy, wz = y[10], y[11], y[12]
    fx, fy, fz = F
    # R(q) @ F via v + 2 w (u x v) + 2 u x (u x v), u = (qx, qy, qz)
    cx = qy * fz - qz * fy
    cy = qz * fx - qx * fz
    cz = qx * fy - qy * fx
    ax = fx + 2 * (qw * cx + qy * cz - qz * cy)
    ay = fy + 2 * (qw * cy + qz * cx - qx * cz)
    az = fz + 2 * (qw * cz + qx * cy - qy * cx)
    Jw0 = J[0][0] * wx + J[0][1] * wy + J[0][2] * wz
    Jw1 = J[1][0] * wx + J[1][1] * wy + J[1][2] * wz
    Jw2 = J[2][0] * wx + J[2][1] * wy + J[2][2] * wz
    r0 = tau[0] - (wy * Jw2 - wz * Jw1)
    r1 = tau[1] - (wz * Jw0 - wx * Jw2)
    r2 = tau[2] - (wx * Jw1 - wy * Jw0)
    return [
        y[3],
        y[4],
        y[5],
        (ax + F_W[0]) * inv_m,
        (ay + F_W[1]) * inv_m,
        (az + F_W[2]) * inv_m,
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy + qz * wx - qx * wz),
        0.5 * (qw * wz + qx * wy - qy * wx),
        0.5 * (-qx * wx - qy * wy - qz * wz),
        Ji[0][0] * r0 + Ji[0][1] * r1 + Ji[0][2] * r2,
        Ji[1][0] * r0 + Ji[1][1] * r1 + Ji[1][2] * r2,
        Ji[2][0] * r0 + Ji[2][1] * r1 + Ji[2][2] * r2,
    ]


def _rk4(y, h, F, tau, F_W, J, Ji, inv_m):
    """One classical RK4 step on plain float lists (numpy is slow on 13 numbers)."""
    k1 = _deriv(y, F, tau, F_W, J, Ji, inv_m)
    k2 = _deriv([a + 0.5 * h * b for a, b in zip(y, k1, strict=True)], F, tau, F_W, J, Ji, inv_m)
    k3 = _deriv([a + 0.5 * h * b for a, b in zip(y, k2, strict=True)], F, tau, F_W, J, Ji, inv_m)
    k4 = _deriv([a + h * b for a, b in zip(y, k3, strict=True)], F, tau, F_W, J, Ji, inv_m)
    return [a + (h / 6.0) * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4, strict=True)]
