"""IPOPT (through CasADi) on the same NLP, for the solver comparison (`solver: ipopt`).

The cost and constraints stay the numpy/CasADi functions of `ApproachProblem`; they are wrapped
as CasADi callbacks with exact first derivatives, and IPOPT uses a limited-memory Hessian.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from flight.planning.constraints import ApproachProblem


class _Jac(ca.Callback):
    def __init__(self, name: str, fn, n_out: int, nx: int):
        ca.Callback.__init__(self)
        self._fn, self._n_out, self._nx = fn, n_out, nx
        self.construct(name, {})

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._nx, 1) if i == 0 else ca.Sparsity.dense(self._n_out, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self._n_out, self._nx)

    def eval(self, arg):
        return [self._fn(np.asarray(arg[0]).ravel())]


class _Fun(ca.Callback):
    def __init__(self, name: str, val, jac, n_out: int, nx: int):
        ca.Callback.__init__(self)
        self._val, self._jacfn, self._n_out, self._nx = val, jac, n_out, nx
        self._jac = None
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._nx, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self._n_out, 1)

    def eval(self, arg):
        return [self._val(np.asarray(arg[0]).ravel())]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Jac(name, self._jacfn, self._n_out, self._nx)
        return self._jac


def solve_ipopt(prob: ApproachProblem, x0: np.ndarray, max_iter: int, tol: float, max_time_s: float):
    """Solve with IPOPT; returns (x, info) like the NLopt path."""
    cache: dict = {}

    def con(x):
        key = x.tobytes()
        if cache.get("k") != key:
            cache["k"] = key
            cache["g"], cache["J"] = prob.constraints(x)
        return cache

    f_cb = _Fun("cost", lambda x: np.array([prob.cost(x)[0]]), lambda x: prob.cost(x)[1][None, :], 1, prob.nx)
    g_cb = _Fun("con", lambda x: con(x)["g"], lambda x: con(x)["J"], prob.n_con, prob.nx)
    x = ca.MX.sym("x", prob.nx)
    opts = {
        "ipopt.hessian_approximation": "limited-memory",
        "ipopt.print_level": 0,
        "ipopt.max_iter": max_iter,
        "ipopt.tol": tol,
        "ipopt.max_wall_time": max_time_s,
        "print_time": False,
    }
    solver = ca.nlpsol("approach", "ipopt", {"x": x, "f": f_cb(x), "g": g_cb(x)}, opts)
    sol = solver(x0=x0, lbg=-np.inf, ubg=0.0)
    stats = solver.stats()
    xs = np.asarray(sol["x"]).ravel()
    return xs, {
        "status": stats.get("return_status", "?"),
        "success": bool(stats.get("success", False)),
        "evals": prob.n_eval,
        "iterations": int(stats.get("iter_count", 0)),
        "_keep": (f_cb, g_cb, solver),
    }
