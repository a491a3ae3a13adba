"""Baseline: the same nominal-MPC QP as `flight.control.mpc`, written with CasADi's Opti stack.

The paper implemented its tube MPC with CasADi; this is the reference for the benchmark's
speed ratio and solution comparison. The QP is built once with parameters for the state and
references and compiled to a function (`Opti.to_function`). Solver: qpOASES (dense active set,
cold-started by CasADi at every call; the default baseline) or OSQP (ADMM, tolerances 1e-10
and solution polishing so that it is comparable in accuracy).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from flight.control.tube import TubeDesign


class CasadiMpc:
    """solve(x, x_ref (N+1,6), u_ref (N,3)) -> (z_plan (N+1,6), v_plan (N,3), ok)."""

    def __init__(self, design: TubeDesign, N: int, terminal: str = "equality", solver: str = "qpoases",
                 z0_weight: float = 0.0):
        self.N = N
        opti = ca.Opti("conic")
        Z = opti.variable(6, N + 1)
        V = opti.variable(3, N)
        x = opti.parameter(6)
        Xr = opti.parameter(6, N + 1)
        Ur = opti.parameter(3, N)
        A, B = ca.DM(design.A), ca.DM(design.B)
        Q, R, P = ca.DM(design.Q), ca.DM(design.R), ca.DM(design.P)
        J = 0
        for i in range(N):
            e, d = Z[:, i] - Xr[:, i], V[:, i] - Ur[:, i]
            J += ca.bilin(Q, e, e) + ca.bilin(R, d, d)
            opti.subject_to(Z[:, i + 1] == A @ Z[:, i] + B @ V[:, i])
            opti.subject_to(opti.bounded(-design.u_hi, V[:, i], design.u_hi))
        eN = Z[:, N] - Xr[:, N]
        J += ca.bilin(P, eN, eN)
        if z0_weight:  # MpcConfig.z0_weight: the nominal's start near the Chaser
            e0 = Z[:, 0] - x
            J += z0_weight * ca.bilin(Q, e0, e0)
        opti.minimize(0.5 * J)
        GS, gS = design.S.rows()
        opti.subject_to(ca.DM(GS) @ (x - Z[:, 0]) <= gS)
        if np.all(np.isfinite(design.x_hi)):
            for i in range(N + 1):
                opti.subject_to(opti.bounded(design.x_lo, Z[:, i], design.x_hi))
        if terminal == "equality":
            opti.subject_to(Z[:, N] == Xr[:, N])
        if solver not in ("qpoases", "osqp") or not ca.has_conic(solver):
            raise ValueError(f"solver: {solver!r} not available in this CasADi build (qpoases, osqp)")
        self.solver_name = solver
        opts = {"error_on_fail": False}
        if solver == "qpoases":
            opts |= {"printLevel": "none", "sparse": False}
        else:
            opts |= {"osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 100000,
                              "polish": True}}
        opti.solver(self.solver_name, opts)
        self._f = opti.to_function("tube_mpc_qp", [x, Xr, Ur], [Z, V])

    def solve(self, x, x_ref, u_ref):
        Zs, Vs = self._f(np.asarray(x, float), np.asarray(x_ref, float).T, np.asarray(u_ref, float).T)
        Zs, Vs = np.array(Zs).T, np.array(Vs).T
        ok = bool(np.all(np.isfinite(Zs)) and np.all(np.isfinite(Vs)))
        return Zs, Vs, ok
