"""The approach NLP (paper Eq. 22): mechanical-energy cost and via-point constraints with exact gradients.

Decision vector x = P_free.ravel() (n_free x 3, row-major: x[3 i + a] is control point i, axis a of W).
Every constraint is written `g(x) <= 0` and scaled to be O(1):

| group     | rows per via point | value                                                      |
|-----------|--------------------|------------------------------------------------------------|
| pos       | 6 (interior)       | p - hi, lo - p  [m]                                        |
| vel       | 6 (interior)       | (v - v_lim)/v_lim, (-v - v_lim)/v_lim                      |
| force     | 1                  | |m a|^2 / F_lim^2 - 1                                      |
| torque    | 1                  | (J_max |w_dot| + (J_max - J_min)/2 |w|^2) / tau_lim - 1    |
| plume     | 1                  | (-F.u - cos(theta) sqrt(|F|^2 + f0^2)) / F_lim             |
| collision | n_prim (interior)  | (margin - sd) / 0.1 m                                      |

w and w_dot are the line-of-sight rate and acceleration of the pointing rule (+x of C on the
Target's centre of mass, no roll rate): w = d x d'/|d|^2, w' = d x d''/|d|^2 - 2 (d.d') (d x d')/|d|^4,
d = p_WT - p. The force, torque and plume functions (and their Jacobians, by CasADi's algorithmic
differentiation) are compiled once; the boxes are linear; collision uses the analytic sphere SDF.
The first and last via points carry only input constraints: their state is fixed by the
boundary conditions and is checked before the solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from flight.planning.bspline import SplineBasis
from flight.planning.config import PlannerConfig
from flight.planning.geometry import FclTarget, TargetGeometry, sphere_sdf

COLLISION_SCALE_M = 0.1  # [m] scale of the collision rows


@dataclass(frozen=True)
class Limits:
    lo_W: np.ndarray  # (3,) position box of the Chaser centre [m]
    hi_W: np.ndarray
    v_lim: float  # [m/s] per axis
    F_lim: float  # [N] force ball radius
    tau_lim: float  # [N m] torque ball radius
    J_max: float  # [kg m^2]
    J_min: float
    cos_plume: float
    f0_plume: float  # [N]
    margin: float  # [m] collision margin at via points


def limits_from_config(cfg: PlannerConfig, chaser_radius_m: float, for_nlp: bool = False) -> Limits:
    """The declared (tightened) limits; `for_nlp` shrinks them by the via-point margins."""
    c = np.asarray(cfg.jem_center_W, dtype=float)
    half = 0.5 * np.asarray(cfg.jem_size_W, dtype=float) - cfg.box_tightening_m
    if cfg.box_includes_radius:
        half = half - chaser_radius_m
    s = 1.0 - cfg.via_margin_fraction if for_nlp else 1.0
    if for_nlp:
        half = half - cfg.via_margin_m
    return Limits(
        lo_W=c - half,
        hi_W=c + half,
        v_lim=cfg.v_max_mps * cfg.vel_fraction * s,
        F_lim=cfg.force_fraction * min(cfg.f_max_C) * s,
        tau_lim=cfg.torque_fraction * min(cfg.tau_max_C) * s,
        J_max=max(cfg.inertia_C),
        J_min=min(cfg.inertia_C),
        cos_plume=float(np.cos(np.deg2rad(cfg.plume_half_angle_deg + (cfg.via_margin_plume_deg if for_nlp else 0.0)))),
        f0_plume=cfg.plume_min_force_N,
        margin=cfg.collision_margin_m,
    )


@lru_cache(maxsize=8)
def _local_functions(n: int) -> ca.Function:
    """Mapped over n via points: (d, e, f, params) -> (g (3, n), dg/d[d;e;f] (27, n)).

    Rows of g: force, torque, plume.
    """
    d = ca.SX.sym("d", 3)
    e = ca.SX.sym("e", 3)
    f = ca.SX.sym("f", 3)
    prm = ca.SX.sym("prm", 7)  # mass, F_lim, tau_lim, J_max, J_min, cos_plume, f0
    mass, F_lim, tau_lim, J_max, J_min, cth, f0 = (prm[i] for i in range(7))
    F = -mass * f  # a = a_WT - d'' with a_WT = 0
    g_force = ca.dot(F, F) / (F_lim * F_lim) - 1.0
    r2 = ca.dot(d, d)
    c1 = ca.cross(d, e)
    w = c1 / r2
    w_dot = ca.cross(d, f) / r2 - 2.0 * ca.dot(d, e) * c1 / (r2 * r2)
    eps = 1e-9 * tau_lim / J_max
    tau_bound = J_max * ca.sqrt(ca.dot(w_dot, w_dot) + eps * eps) + 0.5 * (J_max - J_min) * ca.dot(w, w)
    g_torque = tau_bound / tau_lim - 1.0
    u = d / ca.sqrt(r2)
    g_plume = (-ca.dot(F, u) - cth * ca.sqrt(ca.dot(F, F) + f0 * f0)) / F_lim
    g = ca.vertcat(g_force, g_torque, g_plume)
    z = ca.vertcat(d, e, f)
    jac = ca.jacobian(g, z)  # (3, 9)
    fun = ca.Function("local", [z, prm], [g, ca.reshape(jac.T, 27, 1)])
    return fun.map(n)


def pointing_torque_bound(p, v, a, p_WT, v_WT, J_max, J_min):
    """Numpy reference of the torque bound (used by the independent check): (K,) [N m]."""
    d = p_WT - p
    e = v_WT - v
    f = -a
    r2 = np.sum(d * d, axis=-1)
    c1 = np.cross(d, e)
    w = c1 / r2[:, None]
    w_dot = np.cross(d, f) / r2[:, None] - 2.0 * np.sum(d * e, axis=-1)[:, None] * c1 / (r2 * r2)[:, None]
    return J_max * np.linalg.norm(w_dot, axis=-1) + 0.5 * (J_max - J_min) * np.sum(w * w, axis=-1)


class ApproachProblem:
    """One NLP instance: spline basis at the via times, the Target pose there, boundary data."""

    GROUPS = ("pos", "vel", "force", "torque", "plume", "collision")

    def __init__(
        self,
        cfg: PlannerConfig,
        geom: TargetGeometry,
        basis: SplineBasis,
        energy: tuple[np.ndarray, np.ndarray, np.ndarray],
        R_WT: np.ndarray,
        p_WT: np.ndarray,
        v_WT: np.ndarray,
        bc: np.ndarray,
        fcl_target: FclTarget | None = None,
    ):
        self.cfg, self.geom, self.basis = cfg, geom, basis
        self.lim = limits_from_config(cfg, geom.chaser_radius_m, for_nlp=True)
        self.H, self.G, self.K = energy
        self.R_WT, self.p_WT, self.v_WT = R_WT, p_WT, v_WT
        self.bc = np.asarray(bc, dtype=float)
        self.fcl = fcl_target
        m, n = len(basis.t), basis.n_free
        self.m, self.n, self.nx = m, n, 3 * n
        self.interior = np.arange(1, m - 1)
        self.mass = cfg.mass_kg
        # Cost scale: |F|^2 integrated over t_f at the force limit is 1.
        self.cost_scale = self.mass**2 / (self.lim.F_lim**2 * basis.t_f)
        self._prm = np.array(
            [
                self.mass,
                self.lim.F_lim,
                self.lim.tau_lim,
                self.lim.J_max,
                self.lim.J_min,
                self.lim.cos_plume,
                self.lim.f0_plume,
            ]
        )
        self._local = _local_functions(m)
        # Constant parts of the linear rows.
        I3 = np.eye(3)
        Ai = [basis.A[d][self.interior] for d in range(2)]
        self._L_pos = np.kron(Ai[0], I3)  # (3 mi, 3 n)
        self._L_vel = np.kron(Ai[1], I3) / self.lim.v_lim
        self._off = [basis.C[d] @ self.bc for d in range(4)]  # (m, 3) boundary contributions
        self.n_prim = len(geom.primitives)
        mi = len(self.interior)
        self.sizes = {
            "pos": 6 * mi,
            "vel": 6 * mi,
            "force": m,
            "torque": m,
            "plume": m,
            "collision": mi * self.n_prim,
        }
        self.n_con = sum(self.sizes.values())
        self._cache_x: np.ndarray | None = None
        self.n_eval = 0

    # ---- trajectory -----------------------------------------------------------------------
    def derivs(self, x: np.ndarray) -> list[np.ndarray]:
        P = x.reshape(self.n, 3)
        return [self.basis.A[d] @ P + self._off[d] for d in range(4)]

    # ---- cost ------------------------------------------------------------------------------
    def cost(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Scaled energy cost integral |m a|^2 dt / (F_lim^2 t_f) and its gradient."""
        P = x.reshape(self.n, 3)
        HP = self.H @ P
        GB = self.G @ self.bc
        val = np.sum(P * HP) + 2.0 * np.sum(P * GB) + np.sum(self.bc * (self.K @ self.bc))
        grad = 2.0 * (HP + GB)
        return float(val * self.cost_scale), (grad * self.cost_scale).ravel()

    def energy_Ns2(self, x: np.ndarray) -> float:
        """Integral of |F|^2 = m^2 |a|^2 over the approach [N^2 s]. (Until 2026-12-24 this returned
        the integral of |a|^2 [m^2/s^3], a factor m^2 = 91.8 kg^2 less, while the label said N^2 s.)"""
        return self.cost(x)[0] / self.cost_scale * self.mass**2

    # ---- constraints -------------------------------------------------------------------------
    def constraints(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All constraint values g (n_con,) and the Jacobian (n_con, nx); feasible iff g <= 0."""
        self.n_eval += 1
        lim = self.lim
        X = self.derivs(x)
        p, v, a = X[0], X[1], X[2]
        ii = self.interior
        pi = p[ii].ravel()
        vi = v[ii].ravel()
        hi = np.tile(lim.hi_W, len(ii))
        lo = np.tile(lim.lo_W, len(ii))
        g_pos = np.concatenate([pi - hi, lo - pi])
        J_pos = np.vstack([self._L_pos, -self._L_pos])
        g_vel = np.concatenate([vi / lim.v_lim - 1.0, -vi / lim.v_lim - 1.0])
        J_vel = np.vstack([self._L_vel, -self._L_vel])
        # force, torque, plume per via point
        d = self.p_WT - p
        e = self.v_WT - v
        f = -a
        z = np.vstack([d.T, e.T, f.T])
        g_loc, jac_loc = self._local(z, self._prm)
        g_loc = np.asarray(g_loc)  # (3, m)
        jac_loc = np.asarray(jac_loc).reshape(3, 9, self.m)  # [row, z index, k] (CasADi is column-major)
        # d/dp = -d/dd, d/dv = -d/de, d/da = -d/df
        J_loc = np.zeros((3, self.m, self.nx))
        for r in range(3):
            acc = np.zeros((self.m, self.n, 3))
            for dd in range(3):
                gz = -jac_loc[r, 3 * dd : 3 * dd + 3, :].T  # (m, 3)
                acc += self.basis.A[dd][:, :, None] * gz[:, None, :]
            J_loc[r] = acc.reshape(self.m, self.nx)
        # collision at interior via points
        if self.fcl is not None:
            sd, gsd = self.fcl.distances(p[ii], self.R_WT[ii], self.p_WT[ii])
        else:
            sd, gsd = sphere_sdf(self.geom, p[ii], self.R_WT[ii], self.p_WT[ii])
        g_col = ((lim.margin - sd) / COLLISION_SCALE_M).ravel()  # (mi * n_prim,) row-major k, prim
        A0i = self.basis.A[0][ii]  # (mi, n)
        J_col = -(A0i[:, None, :, None] * gsd[:, :, None, :]) / COLLISION_SCALE_M  # (mi, np, n, 3)
        J_col = J_col.reshape(len(ii) * self.n_prim, self.nx)
        g = np.concatenate([g_pos, g_vel, g_loc[0], g_loc[1], g_loc[2], g_col])
        J = np.vstack([J_pos, J_vel, J_loc[0], J_loc[1], J_loc[2], J_col])
        return g, J

    def split(self, g: np.ndarray) -> dict[str, np.ndarray]:
        """Constraint vector by group name."""
        out, i = {}, 0
        for name in self.GROUPS:
            out[name] = g[i : i + self.sizes[name]]
            i += self.sizes[name]
        return out
