"""Online reference update: a body-frame plan re-rotated into W with the latest Target estimate.

The planner's plan is the Chaser's position and velocity relative to the Target, in T:
p_T(k) = p_TC expressed in T, v_T(k) its derivative as seen in T. With the Target attitude
R_WT (from q_WT) and rate w_T, paper Eq. 10 gives the W-frame reference
    p_W = p_WT + R_WT p_T,        v_W = R_WT (v_T + w_T x p_T)
(the Target's centre of mass p_WT is at rest in W). Each new attitude estimate re-propagates
the tumble from that estimate with flight's Target model, so the reference jumps at updates:
that jump per control step is the disturbance w the tube is built for (see ground/ucbound.py).
"""

from __future__ import annotations

import numpy as np

from flight.models.tumble import advance_one, quat_to_matrix

PAPER_LOOP_PERIOD_S = 120.0  # [s] the paper's long looping reference (section 4.3)


def rerotate(p_T, v_T, q_WT, w_T, p_WT=None) -> np.ndarray:
    """Eq. 10 with broadcasting over leading dims: returns x_W = [p_W, v_W] (..., 6)."""
    p_T = np.asarray(p_T, dtype=float)
    v_T = np.asarray(v_T, dtype=float)
    R = quat_to_matrix(np.asarray(q_WT, dtype=float))
    p_W = np.einsum("...ij,...j->...i", R, p_T)
    v_W = np.einsum("...ij,...j->...i", R, v_T + np.cross(np.asarray(w_T, dtype=float), p_T))
    if p_WT is not None:
        p_W = p_W + np.asarray(p_WT, dtype=float)
    return np.concatenate([p_W, v_W], axis=-1)


def looping_plan_T(t_s, period_s: float = PAPER_LOOP_PERIOD_S, standoff_m: float = 1.5,
                   loop_m: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Synthetic 120 s looping body-frame plan (the paper's section 4.3 test motion, our shape).

    A closed loop around the standoff point (0, standoff, 0) in T: a circle of radius `loop_m`
    in the T x-y plane with a figure-eight excursion in z; repeats every `period_s` [s].
    Returns p_T (K, 3) [m] and v_T (K, 3) [m/s] (analytic derivative in T).
    """
    t = np.asarray(t_s, dtype=float)
    om = 2.0 * np.pi / period_s  # [rad/s]
    ph = om * t
    p = np.stack(
        [loop_m * np.sin(ph), standoff_m - loop_m * (1.0 - np.cos(ph)), 0.5 * loop_m * np.sin(2 * ph)], -1
    )
    v = np.stack([loop_m * om * np.cos(ph), -loop_m * om * np.sin(ph), loop_m * om * np.cos(2 * ph)], -1)
    return p, v


class ReferenceUpdater:
    """Holds a body-frame plan and the latest Target estimate; serves W-frame MPC windows.

    Inputs: `set_plan(t0_ns, dt_s, p_T, v_T)`, `update_estimate(t_ns, q_WT, w_T)` (each new
    Target attitude estimate), `window(t_ns, N)`. Outputs: x_ref_W (N+1, 6) and u_ref_W (N, 3)
    with u_ref = m (v_W[k+1] - v_W[k]) / dt (velocity-consistent with the double integrator).
    State: the plan, the estimate and the tumble propagated from it on the plan's time grid
    (extended on demand, so a window costs a few RK4 steps; an estimate stamped after the
    window's first sample is propagated backwards to it). Beyond the plan's end the last
    body-frame point is held (co-rotating with the Target). Bad input is rejected and counted.
    """

    def __init__(self, J_T, mass_kg: float = 9.58, p_WT=(0.0, 0.0, 0.0), max_step_s: float = 0.05):
        self.J_T = np.asarray(J_T, dtype=float)
        self.J_inv = np.linalg.inv(self.J_T)
        self.mass_kg = mass_kg
        self.p_WT = np.asarray(p_WT, dtype=float)
        self.max_step_s = max_step_s
        self.plan = None
        self._est = None
        self._grid_q: list[np.ndarray] = []
        self._grid_w: list[np.ndarray] = []
        self._k_first = 0
        self.rejected = 0

    def set_plan(self, t0_ns: int, dt_s: float, p_T, v_T) -> bool:
        p_T, v_T = np.asarray(p_T, dtype=float), np.asarray(v_T, dtype=float)
        if p_T.ndim != 2 or p_T.shape[1] != 3 or p_T.shape != v_T.shape or len(p_T) < 2 \
                or not (np.all(np.isfinite(p_T)) and np.all(np.isfinite(v_T))) or not dt_s > 0:
            self.rejected += 1
            return False
        self.plan = (int(t0_ns), float(dt_s), p_T, v_T)
        self._reset_grid()
        return True

    def update_estimate(self, t_ns: int, q_WT, w_T) -> bool:
        """Re-anchor the W-frame reference on a new Target estimate; False (counted) if invalid."""
        q, w = np.asarray(q_WT, dtype=float), np.asarray(w_T, dtype=float)
        if q.shape != (4,) or w.shape != (3,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(w))) \
                or not np.linalg.norm(q) > 0.5:
            self.rejected += 1
            return False
        self._est = (int(t_ns), q / np.linalg.norm(q), w.copy())
        self._reset_grid()
        return True

    def _reset_grid(self):
        self._grid_q, self._grid_w = [], []

    def _k_of(self, t_ns: int) -> int:
        t0, dt, _, _ = self.plan
        return int(round((t_ns - t0) / (dt * 1e9)))

    def _attitude_at(self, k: int):
        """Attitude and rate at plan grid index k (>= the first grid index after the estimate)."""
        t0, dt, _, _ = self.plan
        t_est, q_e, w_e = self._est
        if not self._grid_q or k < self._k_first:
            k_first = min(k, int(np.floor((t_est - t0) / (dt * 1e9) + 1e-9)))
            span = (t0 + k_first * dt * 1e9 - t_est) / 1e9
            q, w = _advance(q_e, w_e, self.J_T, self.J_inv, span, self.max_step_s)
            self._k_first = k_first
            self._grid_q, self._grid_w = [q], [w]
        i = k - self._k_first
        while len(self._grid_q) <= i:
            q, w = _advance(self._grid_q[-1], self._grid_w[-1], self.J_T, self.J_inv, dt, self.max_step_s)
            self._grid_q.append(q)
            self._grid_w.append(w)
        return self._grid_q[i], self._grid_w[i]

    def window(self, t_ns: int, N: int):
        """x_ref_W (N+1, 6), u_ref_W (N, 3) starting at the plan sample nearest t_ns; None if not ready."""
        if self.plan is None or self._est is None:
            return None
        t0, dt, p_T, v_T = self.plan
        k0 = self._k_of(t_ns)
        ks = np.arange(k0, k0 + N + 1)
        idx = np.clip(ks, 0, len(p_T) - 1)
        pT, vT = p_T[idx], v_T[idx].copy()
        vT[ks >= len(p_T) - 1] = 0.0  # hold the final body-frame point
        qs, ws = zip(*(self._attitude_at(int(k)) for k in ks), strict=True)
        x = rerotate(pT, vT, np.array(qs), np.array(ws), self.p_WT)
        u = self.mass_kg * np.diff(x[:, 3:], axis=0) / dt
        return x, u

def _advance(q, w, J, J_inv, span_s: float, max_step_s: float):
    """Propagate by span_s [s] (negative: backwards; the torque-free ODE is reversible)."""
    return advance_one(q, w, J, J_inv, span_s, max_step_s)
