"""Position PD tracker: station keeping and a PLACEHOLDER for the tube MPC (5 Hz, LLP).

F_W = m (Kp (p_ref - p) + Kd (v_ref - v)) + F_ff, with Kp = wn^2, Kd = 2 zeta wn (per unit
mass), the position error first limited so the implied approach speed stays under the
per-axis speed limit (paper 2.3: 0.1 m/s), the force limited in norm. The output is held
for the whole 0.2 s control period by the LLP's 62.5 Hz task (zero-order hold).

Inputs: navigation (`p_WC`, `v_WC`), the reference (`p_ref_W`, `v_ref_W`, optional `F_ff_W`).
Output: `F_W` [N] in W. State: none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flight.config import StationKeepingConfig


@dataclass
class TrackerOutput:
    F_W: np.ndarray  # [N] commanded force in W
    err_m: float  # [m] position error norm
    saturated: bool


class PdTracker:
    """Saturated position PD; see module docstring."""

    def __init__(self, cfg: StationKeepingConfig | None = None):
        self.cfg = cfg or StationKeepingConfig()
        wn, z = self.cfg.omega_n, self.cfg.zeta
        self.kp = wn * wn  # [1/s^2]
        self.kd = 2.0 * z * wn  # [1/s]

    def step(
        self,
        t_ns: int,
        p_WC: np.ndarray,
        v_WC: np.ndarray,
        p_ref_W: np.ndarray,
        v_ref_W: np.ndarray | None = None,
        F_ff_W: np.ndarray | None = None,
    ) -> TrackerOutput:
        c = self.cfg
        e_p = np.asarray(p_ref_W, float) - np.asarray(p_WC, float)
        v_ref = np.zeros(3) if v_ref_W is None else np.asarray(v_ref_W, float)
        # Far from the reference, PD would ask for a speed kp/kd * e: cap it at v_max per axis.
        e_lim = c.v_max * self.kd / self.kp  # [m]
        e_p_used = np.clip(e_p, -e_lim, e_lim)
        a = self.kp * e_p_used + self.kd * (v_ref - np.asarray(v_WC, float))
        F = c.mass_kg * a
        if F_ff_W is not None:
            F = F + np.asarray(F_ff_W, float)
        n = float(np.linalg.norm(F))
        sat = n > c.f_max_W
        if sat:
            F *= c.f_max_W / n
        return TrackerOutput(F, float(np.linalg.norm(e_p)), bool(sat))
