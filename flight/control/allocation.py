"""Force allocation: a commanded force and torque in C -> the PMC command.

The inverse of the thrust model written out in `assets/astrobee.yaml` (propulsion section):
flap opening -> open area -> module effective area -> fan operating point (Cq, Cp) -> plenum
pressure -> nozzle thrust along -exhaust_dir. This is flight's own implementation from that
file; the plant's truth code is independent of it.

Steps, with everything that does not depend on the command precomputed once:
  1. Nozzle thrusts T >= 0 from the wrench: non-negative least squares on
     `W (M T - [F; tau])` with a small ridge term (least total thrust among exact solutions);
     M (6 x 12) has columns [f_i; p_i x f_i], f_i = -exhaust_dir_i.
  2. Per module the thrusts need `S_k = sum_i T_i / (2 Cd_i)` = (A_k - A0_k) dP_k, where the
     fan curve ties the module area A_k to the plenum pressure dP_k. The capacity
     G(Cq) = (A_fan(Cq) - A0_k) dP(Cq) is tabulated on a fine grid of the fan's flow coefficient;
     the operating point is the first Cq where G = S_k (the highest pressure, smallest openings).
  3. If a module cannot deliver S_k, or a nozzle would need more than its full-open area, the
     whole thrust vector is scaled by the largest feasible factor s (direction kept) and the
     command is reported saturated.
  4. Areas -> flap angles -> openings u in [0, 1].

Inputs: `allocate(F_C, tau_C, impeller_rpm=None)`. Output: `PmcSetpoint` (impeller speed set
point, 12 openings, the wrench the openings should produce, saturation). State: none besides
the precomputed tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import nnls

from flight.config import REPO_ROOT, AllocationConfig

SPEED_MODES = {"quiet": 0, "nominal": 1, "aggressive": 2}
_GRID = 4000  # points on the fan curve table


@dataclass
class PmcSetpoint:
    """What the allocation asks the PMC for (the shape of `msgs.PmcCommand`)."""

    impeller_rpm: float  # [rpm] speed set point of both impellers
    openings: np.ndarray  # (12,) in [0, 1], nozzle order of assets/astrobee.yaml
    thrust_N: np.ndarray  # (12,) [N] expected nozzle thrusts
    F_C: np.ndarray  # [N] force the openings should produce
    tau_C: np.ndarray  # [N m] torque the openings should produce
    scale: float  # fraction of the requested wrench delivered (1 = not saturated)
    saturated: bool
    residual: float  # [-] |W (M T - w)| / |W w| of the thrust solution before scaling


@dataclass
class PropulsionModel:
    """The propulsion facts of assets/astrobee.yaml, as arrays."""

    p_C: np.ndarray  # (12, 3) [m]
    f_dir_C: np.ndarray  # (12, 3) unit force direction on the Chaser (-exhaust_dir)
    module: np.ndarray  # (12,) 0 or 1
    width: np.ndarray  # (12,) [m]
    cd: np.ndarray  # (12,) [-]
    a0: np.ndarray  # (2,) [m^2] zero-thrust (leak) area per module
    flap_count: float
    flap_length: float  # [m]
    intake_height: float  # [m]
    theta_min: float  # [rad]
    theta_max: float  # [rad]
    rho: float  # [kg/m^3]
    diameter: float  # [m]
    height: float  # [m]
    cq2cp: np.ndarray
    max_cq: float
    speeds_rpm: np.ndarray
    timeout_s: float  # [s] PMC command timeout

    @classmethod
    def from_yaml(cls, path: str | Path) -> PropulsionModel:
        d = yaml.safe_load(Path(path).read_text())
        pr = d["propulsion"]
        nz = pr["nozzles"]
        g = pr["nozzle_geometry"]
        imp = pr["impeller"]
        return cls(
            p_C=np.array([n["p_C_m"] for n in nz], float),
            f_dir_C=-np.array([n["exhaust_dir_C"] for n in nz], float),
            module=np.array([n["module"] for n in nz], int),
            width=np.array([n["width_m"] for n in nz], float),
            cd=np.array([n["discharge_coeff"] for n in nz], float),
            a0=np.array(imp["zero_thrust_area_m2"], float),
            flap_count=float(g["flap_count"]),
            flap_length=float(g["flap_length_m"]),
            intake_height=float(g["intake_height_m"]),
            theta_min=float(g["min_open_angle_rad"]),
            theta_max=float(g["max_open_angle_rad"]),
            rho=float(pr["air_density_kgm3"]),
            diameter=float(imp["diameter_m"]),
            height=float(imp["height_m"]),
            cq2cp=np.array(imp["cq2cp_poly"], float),
            max_cq=float(imp["max_cq"]),
            speeds_rpm=np.array(pr["impeller_speeds_rpm"], float),
            timeout_s=float(pr["command_timeout_s"]),
        )

    def open_area(self, u: np.ndarray) -> np.ndarray:
        """[m^2] open area of each nozzle at openings u in [0, 1]."""
        th = self.theta_min + np.clip(u, 0.0, 1.0) * (self.theta_max - self.theta_min)
        return np.maximum(0.0, self.flap_count * self.width * (self.intake_height - self.flap_length * np.cos(th)))


class ForceAllocator:
    """Wrench -> PMC set point; see module docstring."""

    def __init__(self, cfg: AllocationConfig | None = None, model: PropulsionModel | None = None):
        self.cfg = cfg or AllocationConfig()
        self.model = model or PropulsionModel.from_yaml(REPO_ROOT / self.cfg.astrobee_yaml)
        m = self.model
        self.rpm = float(m.speeds_rpm[SPEED_MODES[self.cfg.impeller_speed]])  # [rpm]
        self.M = np.vstack([m.f_dir_C.T, np.cross(m.p_C, m.f_dir_C).T])  # (6, 12)
        wt = self.cfg.torque_weight
        self.W = np.array([1.0, 1.0, 1.0, wt, wt, wt])
        lam = 1e-4  # ridge weight: least thrust among (near) exact solutions
        self._A_aug = np.vstack([self.W[:, None] * self.M, lam * np.eye(12)])
        self.a_max = m.open_area(np.ones(12))  # [m^2] full-open area per nozzle
        # Fan table at 1 rad/s (dP scales with omega^2): flow coefficient -> area, pressure.
        cq = np.linspace(0.0, m.max_cq, _GRID)
        cp = np.polyval(m.cq2cp, cq)
        self._a_fan = cq * m.diameter * m.height / np.sqrt(2.0 * cp)  # [m^2]
        self._dp1 = cp * m.rho * m.diameter**2  # [Pa per (rad/s)^2]
        # Per module: the rising branch of G = (A_fan - A0) dP, from where A_fan passes A0 to
        # its maximum; there G is increasing and can be inverted by interpolation.
        self._branch = []
        for k in range(2):
            G = (self._a_fan - m.a0[k]) * self._dp1
            i0 = int(np.argmax(self._a_fan > m.a0[k]))
            i1 = int(np.argmax(G))
            idx = np.arange(i0, i1 + 1)
            self._branch.append((idx, G[idx]))
        self._nozzles_of = [np.flatnonzero(m.module == k) for k in range(2)]
        self._inv_2cd = 1.0 / (2.0 * m.cd)
        self._inv_2cd2 = 1.0 / (2.0 * m.cd**2)
        self._zeros12 = np.zeros(12)
        self._omega2_sp = np.full(2, (self.rpm * 2.0 * math.pi / 60.0) ** 2)  # [(rad/s)^2]

    def allocate(
        self, F_C: np.ndarray, tau_C: np.ndarray, impeller_rpm: np.ndarray | float | None = None
    ) -> PmcSetpoint:
        """Openings for the wrench. `impeller_rpm`: actual speeds per module (default: the set point)."""
        w = np.concatenate([np.asarray(F_C, float).ravel(), np.asarray(tau_C, float).ravel()])
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            return self._closed(f"bad wrench {w.tolist()}")
        Ww = self.W * w
        T, _ = nnls(self._A_aug, np.concatenate([Ww, self._zeros12]), maxiter=200)
        wn = math.sqrt(float(Ww @ Ww))
        res = self.W * (self.M @ T) - Ww
        residual = math.sqrt(float(res @ res)) / wn if wn > 0 else 0.0
        if impeller_rpm is None:
            omega2 = self._omega2_sp
        else:
            rpm = np.asarray(impeller_rpm, float) * np.ones(2)
            omega2 = (rpm * (2.0 * math.pi / 60.0)) ** 2  # [(rad/s)^2]
        s = 1.0
        ok, need = self._needed_areas(T, omega2)
        if not ok:  # saturated: the largest scale both modules can deliver, direction kept
            s = min(self._max_scale(k, T, float(omega2[k])) for k in range(2))
            T = T * s
            ok, need = self._needed_areas(T, omega2)
        u = self._opening(np.minimum(need, self.a_max))
        Fw = self.M @ T
        return PmcSetpoint(self.rpm, u, T, Fw[:3], Fw[3:], s, s < 1.0 - 1e-9, residual)

    def _needed_areas(self, T: np.ndarray, omega2: np.ndarray) -> tuple[bool, np.ndarray]:
        """Open areas [m^2] the thrusts T need at each module's operating point, and whether
        both modules can deliver them (fan curve reachable, no nozzle beyond full open)."""
        m = self.model
        S = np.bincount(m.module, weights=T * self._inv_2cd, minlength=2)
        dp = np.zeros(2)  # [Pa]
        ok = True
        for k in range(2):
            if S[k] <= 1e-15:
                continue
            if omega2[k] <= 0.0:
                ok = False
                continue
            dp[k] = self._pressure(k, S[k] / omega2[k]) * omega2[k]
            if dp[k] <= 0.0:
                ok = False
        dp_n = dp[m.module]
        need = np.where(dp_n > 0.0, T * self._inv_2cd2 / np.where(dp_n > 0.0, dp_n, 1.0), 0.0)
        ok = ok and bool(np.all(need <= self.a_max * (1.0 + 1e-9)))
        return ok, need

    def _pressure(self, k: int, g: float) -> float:
        """[Pa per (rad/s)^2] at the first fan operating point with capacity G = g; 0 if none."""
        idx, G = self._branch[k]
        if g > G[-1] * (1.0 + 1e-12):
            return 0.0
        j = min(int(np.searchsorted(G, g)), len(G) - 1)  # g within rounding of G[-1] is the end point
        if j == 0:
            return float(self._dp1[idx[0]])
        f = (g - G[j - 1]) / (G[j] - G[j - 1])
        i0 = int(idx[j - 1])
        return float(self._dp1[i0] + f * (self._dp1[i0 + 1] - self._dp1[i0]))

    def _max_scale(self, k: int, T: np.ndarray, omega2: float) -> float:
        """Largest s in [0, 1] with s*T deliverable by module k (pressure and full-open areas)."""
        m = self.model
        ii = self._nozzles_of[k]
        S = float(np.sum(T[ii] / (2.0 * m.cd[ii])))
        if S <= 1e-15:
            return 1.0
        if omega2 <= 0.0:
            return 0.0
        idx, G = self._branch[k]
        dp = self._dp1[idx] * omega2  # [Pa] along the branch
        s_eq = G * omega2 / S  # scale whose operating point is at each grid Cq
        # At that point nozzle i needs area s T_i / (2 Cd_i^2 dP) <= a_max_i.
        need = T[ii] / (2.0 * m.cd[ii] ** 2 * self.a_max[ii])  # [Pa] per unit scale
        s_area = dp / max(float(np.max(need)), 1e-300)
        s_ok = np.minimum(s_eq, s_area)
        return float(min(1.0, max(0.0, np.max(s_ok))))

    def _opening(self, area: np.ndarray) -> np.ndarray:
        """Openings u in [0, 1] giving the open areas (inverse of steps 1-2 of the model)."""
        m = self.model
        c = (m.intake_height - area / (m.flap_count * m.width)) / m.flap_length
        th = np.arccos(np.minimum(np.maximum(c, -1.0), 1.0))
        u = (th - m.theta_min) / (m.theta_max - m.theta_min)
        return np.minimum(np.maximum(u, 0.0), 1.0)

    def _closed(self, why: str) -> PmcSetpoint:
        z = np.zeros(12)
        return PmcSetpoint(self.rpm, z, z.copy(), np.zeros(3), np.zeros(3), 0.0, True, float("nan"))
