"""Truth model of the Target: a torque-free rigid body with a full inertia tensor, and a
constant-velocity (by default fixed) centre of mass.

Method (independent of flight's RK4 model): the body rates are the closed-form Euler solution
in the principal frame P, Jacobi elliptic functions (Landau & Lifshitz, Mechanics, Sec. 37), so
rotational energy and |L| are exact; the attitude is advanced with the 4th-order Magnus
(Gauss-Legendre) integrator on those exact rates, which keeps the quaternion unit and the
momentum vector in W fixed to ~1e-13 over 600 s. Near the separatrix (an intermediate-axis spin,
where the closed form degenerates) it falls back to RK4 on (q, w) with small steps.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ellipj, ellipkinc

from interfaces.timebase import NS_PER_S

from .rotations import cross3, matrix_to_quat, quat_exp, quat_mul, quat_normalize, quat_to_matrix

_G1 = 0.5 - math.sqrt(3.0) / 6.0  # Gauss-Legendre nodes on [0, 1]
_G2 = 0.5 + math.sqrt(3.0) / 6.0
_MAGNUS_C = math.sqrt(3.0) / 12.0


def principal_axes(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(moments ascending (3,), R_TP (3, 3) right-handed) of a symmetric positive-definite J_T."""
    J = np.asarray(J, dtype=float)
    evals, V = np.linalg.eigh(0.5 * (J + J.T))
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    return evals, V


class _EllipticRates:
    """Closed-form torque-free body rates in P: w(t) = D * [A_a cn, A_b sn, A_c dn](lam t + u0)
    placed on the axes (a, b, c) = (0, 1, 2) when L^2 >= 2 E I2, else (2, 1, 0)."""

    def __init__(self, I: np.ndarray, w0: np.ndarray):
        L2 = float(np.sum((I * w0) ** 2))
        E2 = float(np.sum(I * w0 * w0))  # 2 E
        if L2 >= E2 * I[1]:
            a, b, c = 0, 1, 2
        else:
            a, b, c = 2, 1, 0
        Ia, Ib, Ic = I[a], I[b], I[c]
        with np.errstate(all="ignore"):
            Aa = math.sqrt(max((E2 * Ic - L2) / (Ia * (Ic - Ia)), 0.0))
            Ab = math.sqrt(max((E2 * Ic - L2) / (Ib * (Ic - Ib)), 0.0)) if Ic != Ib else 0.0
            Ac = math.sqrt(max((L2 - E2 * Ia) / (Ic * (Ic - Ia)), 0.0))
            lam = math.sqrt(max((Ic - Ib) * (L2 - E2 * Ia) / (Ia * Ib * Ic), 0.0))
            den = (Ic - Ib) * (L2 - E2 * Ia)
            m = (Ib - Ia) * (E2 * Ic - L2) / den if den != 0 else 0.0
        self.ok = all(math.isfinite(x) for x in (Aa, Ab, Ac, lam, m)) and 0.0 <= m < 1.0 - 1e-9
        if not self.ok:
            return
        self.axes = (a, b, c)
        self.amp = np.array([Aa, Ab, Ac])
        self.lam, self.m = lam, m
        # sign pattern and phase from w0; the parity of the signs is fixed by the equations of
        # motion and chosen by checking the short-time evolution against a direct integration
        dc = 1.0 if w0[c] >= 0 else -1.0
        best = None
        for parity in (1.0, -1.0):
            d = np.array([1.0, parity * dc, dc])
            sn0 = w0[b] / (d[1] * Ab) if Ab > 0 else 0.0
            cn0 = w0[a] / Aa if Aa > 0 else 1.0
            u0 = float(ellipkinc(math.atan2(sn0, cn0), m)) if (Aa > 0 or Ab > 0) else 0.0
            self.sign, self.u0 = d, u0
            err = float(np.max(np.abs(self._check(I, w0))))
            if best is None or err < best[0]:
                best = (err, d.copy(), u0)
        _, self.sign, self.u0 = best
        self.ok = bool(np.allclose(self.rates(0.0), w0, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(w0).max())))

    def rates(self, t_s: float | np.ndarray) -> np.ndarray:
        """w_P at time(s) t_s [s] since the initial state: (3,) or (n, 3)."""
        u = self.lam * np.asarray(t_s, dtype=float) + self.u0
        sn, cn, dn, _ = ellipj(u, self.m)
        vals = np.stack([self.amp[0] * cn, self.amp[1] * sn, self.amp[2] * dn], axis=-1) * self.sign
        out = np.empty_like(vals)
        out[..., list(self.axes)] = vals
        return out

    def _check(self, I: np.ndarray, w0: np.ndarray) -> np.ndarray:
        """Difference between the candidate and a fine RK4 integration over a short time."""
        wmax = float(np.abs(w0).max()) or 1.0
        T = 0.2 / wmax
        n = 200
        h = T / n
        w = w0.copy()
        for _ in range(n):
            w = _rk4_euler(I, w, h)
        return self.rates(T) - w


def _euler_rhs(I: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.array(
        [
            (I[1] - I[2]) * w[1] * w[2] / I[0],
            (I[2] - I[0]) * w[2] * w[0] / I[1],
            (I[0] - I[1]) * w[0] * w[1] / I[2],
        ]
    )


def _rk4_euler(I: np.ndarray, w: np.ndarray, h: float) -> np.ndarray:
    k1 = _euler_rhs(I, w)
    k2 = _euler_rhs(I, w + 0.5 * h * k1)
    k3 = _euler_rhs(I, w + 0.5 * h * k2)
    k4 = _euler_rhs(I, w + h * k3)
    return w + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


class TargetTumble:
    """The Target's truth state over time.

    Inputs: inertia J_T (3, 3) [kg m^2] (any symmetric positive definite, products of inertia
    included), initial q_WT0 (scalar last), w_T0 [rad/s] (in T), p_WT0 [m], v_WT0 [m/s].
    `step(t_ns)` advances to sim time t_ns (monotonic). Outputs: `state()` -> (p_WT, v_WT, q_WT, w_T).
    State: the attitude of P in W and the time; the body rates are a function of time.
    """

    def __init__(
        self,
        J_T: np.ndarray,
        q_WT0: np.ndarray,
        w_T0: np.ndarray,
        p_WT0: np.ndarray | None = None,
        v_WT0: np.ndarray | None = None,
        max_step_s: float = 0.016,
        t0_ns: int = 0,
    ):
        self.J_T = np.asarray(J_T, dtype=float)
        self.I, self.R_TP = principal_axes(self.J_T)
        if not np.all(self.I > 0):
            raise ValueError("inertia must be positive definite")
        self.q_TP = matrix_to_quat(self.R_TP)
        self.p0 = np.zeros(3) if p_WT0 is None else np.asarray(p_WT0, dtype=float)
        self.v0 = np.zeros(3) if v_WT0 is None else np.asarray(v_WT0, dtype=float)
        self.t0_ns = int(t0_ns)
        self.t_ns = int(t0_ns)
        self.max_step_s = float(max_step_s)
        self.q_WP = quat_normalize(quat_mul(quat_normalize(q_WT0), self.q_TP))
        w_P0 = self.R_TP.T @ np.asarray(w_T0, dtype=float)
        self._static = not np.any(w_P0)
        self._ell = None if self._static else _EllipticRates(self.I, w_P0)
        self.analytic = self._static or bool(self._ell.ok)
        self._w_num = w_P0.copy()  # numeric fallback state

    # -- queries -----------------------------------------------------------------------------
    def _t_s(self, t_ns: int) -> float:
        return (t_ns - self.t0_ns) / NS_PER_S

    def w_P(self) -> np.ndarray:
        if self._static:
            return np.zeros(3)
        if self.analytic:
            return self._ell.rates(self._t_s(self.t_ns))
        return self._w_num.copy()

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p_WT [m], v_WT [m/s], q_WT (scalar last), w_T [rad/s]) at the current time."""
        q_WT = quat_normalize(
            quat_mul(self.q_WP, np.array([-self.q_TP[0], -self.q_TP[1], -self.q_TP[2], self.q_TP[3]]))
        )
        return self.p0 + self.v0 * self._t_s(self.t_ns), self.v0.copy(), q_WT, self.R_TP @ self.w_P()

    def energy(self) -> float:
        """Rotational kinetic energy [J]."""
        w = self.w_P()
        return 0.5 * float(np.sum(self.I * w * w))

    def momentum_W(self) -> np.ndarray:
        """Angular momentum about the CoM, expressed in W [kg m^2/s]."""
        return quat_to_matrix(self.q_WP) @ (self.I * self.w_P())

    # -- dynamics ----------------------------------------------------------------------------
    def step(self, t_ns: int) -> None:
        """Advance to sim time t_ns [ns] (>= the current time)."""
        t_ns = int(t_ns)
        if t_ns < self.t_ns:
            raise ValueError(f"time went backwards: {t_ns} < {self.t_ns}")
        if self._static or t_ns == self.t_ns:
            self.t_ns = t_ns
            return
        a = self._t_s(self.t_ns)
        b = self._t_s(t_ns)
        n = max(1, math.ceil((b - a) / self.max_step_s - 1e-9))
        h = (b - a) / n
        q = self.q_WP
        for i in range(n):
            t = a + i * h
            if self.analytic:
                w1, w2 = self._ell.rates(np.array([t + _G1 * h, t + _G2 * h]))
                omega = 0.5 * h * (w1 + w2) + _MAGNUS_C * h * h * cross3(w1, w2)
                q = quat_mul(q, quat_exp(omega))
            else:
                q = self._rk4_numeric(q, h)
        self.q_WP = quat_normalize(q)
        self.t_ns = t_ns

    def _rk4_numeric(self, q: np.ndarray, h: float) -> np.ndarray:
        """Fallback: RK4 on (q_WP, w_P) in sub-steps of at most 2 ms."""
        I = self.I
        m = max(1, math.ceil(h / 0.002))
        hh = h / m
        w = self._w_num
        for _ in range(m):

            def f(qq, ww):
                qd = 0.5 * quat_mul(qq, np.array([ww[0], ww[1], ww[2], 0.0]))
                return qd, _euler_rhs(I, ww)

            k1q, k1w = f(q, w)
            k2q, k2w = f(q + 0.5 * hh * k1q, w + 0.5 * hh * k1w)
            k3q, k3w = f(q + 0.5 * hh * k2q, w + 0.5 * hh * k2w)
            k4q, k4w = f(q + hh * k3q, w + hh * k3w)
            q = q + (hh / 6.0) * (k1q + 2 * k2q + 2 * k3q + k4q)
            q = q / math.sqrt(float(q @ q))
            w = w + (hh / 6.0) * (k1w + 2 * k2w + 2 * k3w + k4w)
        self._w_num = w
        return q
