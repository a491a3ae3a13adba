"""Convex relaxation of one approach window: a screen and a warm start for the NLP.

The position box, the velocity box and the force ball of `constraints.ApproachProblem` are
convex in the free control points (the via-point samples are linear in them); only the torque,
plume and collision rows are not. The relaxation keeps the energy cost and the box rows as they
are and replaces the force ball |m a| <= F_lim by the polytope circumscribing it
(|n_k . m a| <= F_lim for 13 unit normals: the axes, the face and the body diagonals), so:

- its feasible set contains the NLP's: when the QP is infeasible no plan exists for that window
  (the planner drops it without an NLP solve, which on such windows runs to its iteration or
  roundoff limit, 0.3-0.6 s of host time);
- its optimum satisfies every convex row of the NLP (the force up to the polytope's corners) and
  is the guess for the NLP when the minimum-energy spline violates one of them.

Solved with PIQP (dense; 24 variables, ~750 two-sided rows; ~1 ms on the host). Everything except
the boundary data is built once per planner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import piqp

from flight.planning.bspline import SplineBasis
from flight.planning.constraints import Limits


def _normals() -> np.ndarray:
    """(13, 3) unit normals: 3 axes, 6 face diagonals, 4 body diagonals (one of each +- pair)."""
    n = [np.eye(3)[i] for i in range(3)]
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for s in (1.0, -1.0):
            v = np.zeros(3)
            v[i], v[j] = 1.0, s
            n.append(v / np.sqrt(2.0))
    for s1 in (1.0, -1.0):
        for s2 in (1.0, -1.0):
            n.append(np.array([1.0, s1, s2]) / np.sqrt(3.0))
    return np.array(n)


@dataclass
class ConvexResult:
    status: str  # "min_energy" (that spline satisfies the convex rows), "solved", "infeasible", "failed"
    P_free: np.ndarray | None  # (n_free, 3) [m] the guess (None when infeasible or failed)
    violation: float  # worst convex-row violation of the minimum-energy spline (scaled, > 0 violated)


class ConvexRelaxation:
    """The convex rows of the approach NLP for any boundary data, with the NLP's (tightened) limits."""

    def __init__(self, basis: SplineBasis, energy: tuple[np.ndarray, np.ndarray, np.ndarray], lim: Limits,
                 mass_kg: float, M_min_energy: np.ndarray):  # fmt: skip
        H, G, _ = energy
        I3 = np.eye(3)
        n, m = basis.n_free, len(basis.t)
        ii = np.arange(1, m - 1)  # the interior via points (the ends are fixed by the boundary data)
        self.n = n
        self.M = M_min_energy
        scale = 1.0 / np.max(np.diag(H))  # cost scale: O(1) Hessian entries (the argmin is unchanged)
        self.Hq = np.asfortranarray(2.0 * scale * np.kron(H, I3))
        self.G = G
        self.cost_scale = scale
        nrm = _normals()
        a_lim = lim.F_lim / mass_kg  # [m/s^2]
        # Rows (x = P_free.ravel(), x[3 i + axis]): position [m], velocity / v_lim, n_k . a / a_lim.
        L_pos = np.kron(basis.A[0][ii], I3)
        L_vel = np.kron(basis.A[1][ii], I3) / lim.v_lim
        La = np.kron(basis.A[2], I3).reshape(m, 3, 3 * n)
        L_for = np.einsum("ka,man->mkn", nrm, La).reshape(-1, 3 * n) / a_lim
        self.Grows = np.asfortranarray(np.vstack([L_pos, L_vel, L_for]))
        # Offsets from the boundary data: row value = Grows x + Crows(bc).
        self._C = (basis.C[0][ii], basis.C[1][ii], basis.C[2])
        self._nrm, self._a_lim, self._v_lim = nrm, a_lim, lim.v_lim
        self._lo = np.concatenate([np.tile(lim.lo_W, len(ii)), np.full(3 * len(ii), -1.0), np.full(m * len(nrm), -1.0)])
        self._hi = np.concatenate([np.tile(lim.hi_W, len(ii)), np.full(3 * len(ii), 1.0), np.full(m * len(nrm), 1.0)])
        self._A2, self._F_lim, self._mass = basis.A[2], lim.F_lim, mass_kg

    def _offsets(self, bc: np.ndarray) -> np.ndarray:
        Cp, Cv, Ca = self._C
        o_pos = (Cp @ bc).ravel()
        o_vel = (Cv @ bc).ravel() / self._v_lim
        o_for = ((Ca @ bc) @ self._nrm.T).ravel() / self._a_lim
        return np.concatenate([o_pos, o_vel, o_for])

    def violation(self, P_free: np.ndarray, bc: np.ndarray) -> float:
        """Worst violation of the NLP's convex rows at P_free (boxes [m] and [1], the exact force ball [1])."""
        x = P_free.ravel()
        r = self.Grows @ x + self._offsets(bc)
        n_box = len(self._lo) - len(self._A2) * len(self._nrm)
        box = np.max(np.maximum(r[:n_box] - self._hi[:n_box], self._lo[:n_box] - r[:n_box]))
        a = self._A2 @ P_free + self._C[2] @ bc
        force = np.max(np.linalg.norm(self._mass * a, axis=1)) / self._F_lim - 1.0
        return float(max(box, force))

    def solve(self, bc: np.ndarray) -> ConvexResult:
        """The relaxation's optimum for boundary data bc (4, 3); the minimum-energy spline when it is feasible."""
        P_me = self.M @ bc
        viol = self.violation(P_me, bc)
        if viol <= 0.0:
            return ConvexResult("min_energy", P_me, viol)
        off = self._offsets(bc)
        c = 2.0 * self.cost_scale * (self.G @ bc).ravel()
        s = piqp.DenseSolver()
        s.settings.verbose = False
        s.setup(self.Hq, c, None, None, self.Grows, self._lo - off, self._hi - off)
        st = s.solve()
        if st == piqp.PIQP_SOLVED:
            return ConvexResult("solved", np.array(s.result.x, dtype=float).reshape(self.n, 3), viol)
        if st == piqp.PIQP_PRIMAL_INFEASIBLE:
            return ConvexResult("infeasible", None, viol)
        return ConvexResult("failed", None, viol)
