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

from .rotations import cross3, quat_mul, quat_normalize, quat_to_matrix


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

    def _deriv(self, q, w, F_C, tau_C, F_W):
        R = quat_to_matrix(q)
        a = (R @ F_C + F_W) / self.m
        qd = 0.5 * quat_mul(q, np.array([w[0], w[1], w[2], 0.0]))
        wd = self.J_inv @ (tau_C - cross3(w, self.J @ w))
        return a, qd, wd

    def step(
        self, dt_s: float, F_C: np.ndarray, tau_C: np.ndarray, F_dist_W: np.ndarray | None = None
    ) -> None:
        """Advance by dt_s [s] with F_C [N], tau_C [N m] constant in C and F_dist_W [N] in W."""
        F_W = np.zeros(3) if F_dist_W is None else np.asarray(F_dist_W, dtype=float)
        F_C = np.asarray(F_C, dtype=float)
        tau_C = np.asarray(tau_C, dtype=float)
        R0 = quat_to_matrix(self.q)
        n = max(1, math.ceil(dt_s / self.max_step_s - 1e-9))
        h = dt_s / n
        p, v, q, w = self.p, self.v, self.q, self.w
        for _ in range(n):
            a1, qd1, wd1 = self._deriv(q, w, F_C, tau_C, F_W)
            v1 = v
            a2, qd2, wd2 = self._deriv(q + 0.5 * h * qd1, w + 0.5 * h * wd1, F_C, tau_C, F_W)
            v2 = v + 0.5 * h * a1
            a3, qd3, wd3 = self._deriv(q + 0.5 * h * qd2, w + 0.5 * h * wd2, F_C, tau_C, F_W)
            v3 = v + 0.5 * h * a2
            a4, qd4, wd4 = self._deriv(q + h * qd3, w + h * wd3, F_C, tau_C, F_W)
            v4 = v + h * a3
            p = p + (h / 6.0) * (v1 + 2 * v2 + 2 * v3 + v4)
            v = v + (h / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4)
            q = q + (h / 6.0) * (qd1 + 2 * qd2 + 2 * qd3 + qd4)
            q = q / math.sqrt(float(q @ q))
            w = w + (h / 6.0) * (wd1 + 2 * wd2 + 2 * wd3 + wd4)
        R1 = quat_to_matrix(q)
        # what an accelerometer at the CoM senses over the interval: thrust is fixed in C; the
        # disturbance is fixed in W, rotated with the mean of the two end attitudes
        self.specific_force_C = F_C / self.m + 0.5 * (R0.T + R1.T) @ F_W / self.m
        self.p, self.v, self.q, self.w = p, v, quat_normalize(q), w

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
