"""Online approach planner (paper section 3.3): B-spline NLP to the mating point of a tumbling Target.

`Planner.plan(query, lut=...)` is a pure computation: no I/O; host time is read only through the
clock callable passed in at construction (the executive's CPU clock, or none).

Inputs: a `PlanQuery` (nominal Target estimate q_WT0, w_T0, J_T, p_WT at t_estimate_ns; the
Chaser state; optionally the MP and t_f) and optionally the loaded `Lut` (or one `WarmStart`).
Output: a `PlanResult` with a `SolverReport` always, and a `Plan` only when the independent
fine-grid check (not the solver's flag) finds every constraint satisfied.

Start time: the approach may begin after one of the configured delays (the Chaser holds at
rest until then). Delays failing the pre-checks are dropped; the rest are ordered by expected
cost: the minimum-energy lower bound of each window (a closed form), raised to the cost of the
LUT's nearest row where that row is a close match. The first `max_cold_tries` delays are solved
in that order (from the close LUT row's solution, else from the minimum-energy spline), then
detour guesses at the best delays; the first independently feasible solution is kept.

Solver: NLopt SLSQP with the analytic/algorithmic gradients of `constraints.ApproachProblem`
(`flight/planning/README.md` has the SLSQP vs IPOPT measurement).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import nlopt
import numpy as np

from flight.planning.bspline import energy_gram, make_basis
from flight.planning.config import PlannerConfig
from flight.planning.constraints import ApproachProblem, Limits, limits_from_config, pointing_torque_bound
from flight.planning.convex import ConvexRelaxation
from flight.planning.geometry import FclTarget, TargetGeometry, load_geometry, sphere_sdf
from flight.planning.target_motion import TargetTrajectory

NS_PER_S = 1_000_000_000  # [ns/s]


@dataclass
class PlanQuery:
    """What the planner is asked: nominal Target estimate and Chaser state at t_estimate_ns."""

    t_estimate_ns: int
    q_WT0: np.ndarray  # (4,) scalar last
    w_T0: np.ndarray  # (3,) [rad/s] in T
    J_T: np.ndarray  # (3, 3) [kg m^2] (a scale factor does not matter)
    p_WT: np.ndarray  # (3,) [m] Target centre of mass
    p_WC0: np.ndarray  # (3,) [m] Chaser position
    v_WC0: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m/s]; must be ~0 for delays > 0
    v_WT: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m/s] Target CoM drift
    p_T_MP: np.ndarray | None = None  # (3,) [m]; default: the geometry file's MP
    t_f_s: float | None = None  # default: config t_f_s (must equal it: the basis is built for it)


@dataclass
class WarmStart:
    """Initial guess from the LUT: start delay and free control points relative to p_WT."""

    delay_s: float
    P_free_rel: np.ndarray  # (n_free, 3) [m]
    lut_hash: str = ""
    distance: float = float("nan")  # normalised NN distance (for logs)
    bc_rel: np.ndarray | None = None  # (4, 3) the entry's [p0, v0, p_MP, v_MP], positions relative to p_WT


@dataclass
class SolverReport:
    solver: str
    status: str  # "feasible", "infeasible", "bad_input"
    feasible: bool  # from the independent fine-grid check
    solver_success: bool  # the solver's own verdict (for comparison only)
    iterations: int  # NLP constraint evaluations over all attempts (0 for a start proven optimal)
    solve_time_s: float  # host time, nan without a clock
    cost: float  # integral |F|^2 dt [N^2 s]
    max_violation: float  # worst scaled violation of the independent check (<= 0 is satisfied)
    violations: dict[str, float] = field(default_factory=dict)
    message: str = ""
    attempts: int = 0
    delay_s: float = float("nan")
    warm: bool = False  # the kept solution started from a LUT row (or the given WarmStart)
    guess: str = ""  # its initial guess: "lut", "given", "min_energy", "convex" or "detour"
    screened: int = 0  # windows dropped without a solve: their convex relaxation is infeasible
    nlp_time_s: float = float("nan")  # host time inside the NLP solves (the part a warm start can shorten)


@dataclass
class Plan:
    """A feasible approach. Sample k is at t_start_ns + k dt_s; body-frame states are relative to the CoM."""

    t_estimate_ns: int
    t_start_ns: int
    dt_s: float
    t_s: np.ndarray  # (K,) [s] since t_start
    x_ref_T: np.ndarray  # (K, 6) p_T, v_T [m, m/s]: Chaser relative to the Target CoM, in T, as seen in T
    x_ref_W: np.ndarray  # (K, 6) p_W, v_W [m, m/s] for the nominal Target motion
    u_ref_W: np.ndarray  # (K, 3) [N] reference force in W
    q_WC_ref: np.ndarray  # (K, 4) pointing attitude (+x of C on the Target CoM, minimal roll)
    q_WT_ref: np.ndarray  # (K, 4) nominal Target attitude
    lut_hash: str
    report: SolverReport
    q_WT0: np.ndarray
    w_T0: np.ndarray
    p_WT: np.ndarray
    delay_s: float
    P_free_rel: np.ndarray  # (n_free, 3) solution parameters relative to p_WT (LUT entry format)
    ctrl_W: np.ndarray  # (N, 3) full control polygon in W
    bc_W: np.ndarray  # (4, 3) boundary conditions [p0, v0, p_MP, v_MP] in W
    knots: np.ndarray
    degree: int


@dataclass
class PlanResult:
    plan: Plan | None
    report: SolverReport


def pointing_quaternions(p_W: np.ndarray, p_WT: np.ndarray) -> np.ndarray:
    """Chaser attitudes (K, 4) with +x on the Target CoM, transported with no roll rate."""
    from scipy.spatial.transform import Rotation

    u = p_WT - p_W
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    x = u[0]
    ref = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(ref, x)
    y /= np.linalg.norm(y)
    # Rodrigues rotations taking u[k-1] to u[k] (the minimal rotation: no roll about the line of sight).
    a, b = u[:-1], u[1:]
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=1)
    cth = np.sum(a * b, axis=1)
    k = axis / np.maximum(s, 1e-300)[:, None]
    Kx = np.zeros((len(a), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx[:, 1, 0], Kx[:, 2, 0], Kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    dR = np.eye(3)[None] + s[:, None, None] * Kx + (1.0 - cth)[:, None, None] * (Kx @ Kx)
    R = np.empty((len(u), 3, 3))
    R[0] = np.column_stack([x, y, np.cross(x, y)])
    for i in range(1, len(u)):
        R[i] = dR[i - 1] @ R[i - 1]
    return Rotation.from_matrix(R).as_quat()


class Planner:
    """The online planner component (MLP, on demand).

    State: the spline basis at the via points, the energy Gram matrices and the collision
    models, all built once from the config and geometry. `plan()` holds no state between calls.
    """

    def __init__(
        self,
        cfg: PlannerConfig | None = None,
        geom: TargetGeometry | None = None,
        clock: Callable[[], float] | None = None,
    ):
        self.cfg = cfg or PlannerConfig()
        self.geom = geom or load_geometry()
        self.clock = clock
        c = self.cfg
        self.t_via = np.linspace(0.0, c.t_f_s, c.m_via)
        n_hold = int(np.ceil(c.hold_check_s / c.hold_check_dt_s))
        self.t_hold = c.t_f_s + np.linspace(0.0, n_hold * c.hold_check_dt_s, n_hold + 1)
        self.basis = make_basis(c.degree, c.n_free, c.t_f_s, self.t_via)
        self.energy = energy_gram(self.basis)
        self.lim: Limits = limits_from_config(c, self.geom.chaser_radius_m)
        self.fcl = FclTarget(self.geom)
        n_chk = int(round(c.t_f_s / c.check_dt_s))
        self.t_check = np.linspace(0.0, c.t_f_s, n_chk + 1)
        n_plan = int(round(c.t_f_s / c.plan_dt_s))
        self.t_plan = np.arange(n_plan + 1) * c.plan_dt_s
        # Greville abscissae of the free control points, for guesses [0, 1].
        N = self.basis.n_ctrl
        kn = self.basis.knots
        gre = np.array([kn[i + 1 : i + 1 + c.degree].mean() for i in range(N)]) / c.t_f_s
        self.xi_free = gre[2 : 2 + c.n_free]
        H, G, _ = self.energy
        self.M_min_energy = -np.linalg.solve(H, G)  # (n_free, 4): unconstrained optimum P = M bc
        lim_nlp = limits_from_config(c, self.geom.chaser_radius_m, for_nlp=True)
        self.convex = ConvexRelaxation(self.basis, self.energy, lim_nlp, c.mass_kg, self.M_min_energy)

    def min_energy_guess(self, bc: np.ndarray, detour: np.ndarray | None = None) -> np.ndarray:
        """The minimum-energy spline through the boundary conditions (no inequality constraints)."""
        P = self.M_min_energy @ bc
        if detour is not None:
            P = P + np.sin(np.pi * self.xi_free)[:, None] * detour[None, :]
        return P

    # ------------------------------------------------------------------------------------------
    def _now(self) -> float:
        return self.clock() if self.clock is not None else float("nan")

    def _bad(self, msg: str, t0: float) -> PlanResult:
        rep = SolverReport(
            self.cfg.solver,
            "bad_input",
            False,
            False,
            0,
            self._now() - t0,
            float("nan"),
            float("inf"),
            {},
            msg,
        )
        return PlanResult(None, rep)

    def _validate(self, q: PlanQuery) -> str:
        for name in ("q_WT0", "w_T0", "J_T", "p_WT", "p_WC0", "v_WC0", "v_WT"):
            a = np.asarray(getattr(q, name), dtype=float)
            if not np.all(np.isfinite(a)):
                return f"query.{name} is not finite"
        if np.asarray(q.q_WT0).shape != (4,) or np.linalg.norm(q.q_WT0) < 1e-6:
            return "query.q_WT0 must be a non-zero quaternion [x, y, z, w]"
        J = np.asarray(q.J_T, dtype=float)
        if J.shape != (3, 3) or not np.allclose(J, J.T, rtol=1e-9, atol=1e-12 * np.abs(J).max()):
            return "query.J_T must be a symmetric 3x3 matrix"
        if np.linalg.eigvalsh(J).min() <= 0:
            return "query.J_T is not positive definite"
        if q.t_f_s is not None and abs(q.t_f_s - self.cfg.t_f_s) > 1e-9:
            return f"query.t_f_s = {q.t_f_s} s differs from the planner's t_f = {self.cfg.t_f_s} s"
        return ""

    def initial_guess(self, p0: np.ndarray, pf: np.ndarray, detour: np.ndarray | None = None) -> np.ndarray:
        """Free control points on the straight line p0 -> pf, optionally bent by `detour` [m] mid-course."""
        xi = self.xi_free[:, None]
        P = p0[None, :] + xi * (pf - p0)[None, :]
        if detour is not None:
            P = P + np.sin(np.pi * xi) * detour[None, :]
        return P

    def perpendicular_detours(self, q: PlanQuery, prep: dict, delay: float, p_T_MP, size_m: float) -> list:
        """Four mid-course offsets perpendicular to the line from the Chaser to the MP at arrival."""
        R, p_WT, _, _ = self._window(prep, delay)
        d = p_WT[-1] + R[-1] @ p_T_MP - np.asarray(q.p_WC0, dtype=float)
        d = d / max(np.linalg.norm(d), 1e-9)
        a = np.cross(d, [0.0, 0.0, 1.0])
        if np.linalg.norm(a) < 1e-6:
            a = np.cross(d, [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(d, a)
        return [size_m * a, -size_m * a, size_m * b, -size_m * b]

    # ------------------------------------------------------------------------------------------
    def prepare(self, q: PlanQuery, delays: list[float]) -> dict:
        """Propagate the nominal Target over every candidate window and its hold (one compiled sweep)."""
        c = self.cfg
        windows = [d + self.t_via for d in delays] + [d + self.t_hold for d in delays]
        times = np.unique(np.round(np.concatenate(windows), 9))
        traj = TargetTrajectory(q.q_WT0, q.w_T0, q.J_T, q.p_WT, q.v_WT, times, c.propagation_step_s)
        index = {float(t): i for i, t in enumerate(times)}
        return {"traj": traj, "index": index}

    def _window(self, prep: dict, delay: float):
        idx = np.array([prep["index"][float(t)] for t in np.round(delay + self.t_via, 9)])
        tr = prep["traj"]
        return tr.R_WT[idx], tr.p_WT[idx], tr.v_WT[idx], tr.w_T[idx]

    def hold_check(self, prep: dict, delay: float, p_T_MP: np.ndarray) -> str:
        """Reason the MP leaves the tightened box during the hold after arrival ('' when it stays in)."""
        idx = np.array([prep["index"][float(t)] for t in np.round(delay + self.t_hold, 9)])
        tr = prep["traj"]
        p_mp = tr.p_WT[idx] + tr.R_WT[idx] @ p_T_MP
        out = np.any((p_mp < self.lim.lo_W) | (p_mp > self.lim.hi_W), axis=1)
        if not out.any():
            return ""
        k = int(np.argmax(out))
        return (
            f"MP leaves the tightened workspace box {self.t_hold[k] - self.t_hold[0]:.1f} s into the hold "
            f"(at {np.round(p_mp[k], 3).tolist()} m)"
        )

    def precheck(self, q: PlanQuery, p_T_MP: np.ndarray, R_f, p_WTf, v_WTf, w_Tf, delay: float) -> str:
        """Reasons a window is infeasible before any solve ('' when none is found)."""
        lim, c = self.lim, self.cfg
        p_mp = p_WTf + R_f @ p_T_MP
        v_mp = v_WTf + R_f @ np.cross(w_Tf, p_T_MP)
        sd, _ = sphere_sdf(self.geom, p_mp[None], R_f[None], p_WTf[None])
        if sd.min() < 0:
            return f"MP inside the Target geometry: Chaser sphere penetration {-sd.min():.3f} m at the MP"
        if np.any(p_mp < lim.lo_W) or np.any(p_mp > lim.hi_W):
            return f"MP position {np.round(p_mp, 3).tolist()} m outside the tightened workspace box"
        if np.any(np.abs(v_mp) > lim.v_lim):
            return f"MP velocity {np.round(v_mp, 4).tolist()} m/s exceeds the velocity box {lim.v_lim:.3f} m/s"
        p0 = np.asarray(q.p_WC0, dtype=float)
        if np.any(p0 < lim.lo_W) or np.any(p0 > lim.hi_W):
            return f"Chaser start {np.round(p0, 3).tolist()} m outside the tightened workspace box"
        v0 = np.asarray(q.v_WC0, dtype=float) if delay == 0 else np.zeros(3)
        if np.any(np.abs(v0) > lim.v_lim):
            return "Chaser start velocity exceeds the velocity box"
        if np.any(np.abs(p_mp - p0) > lim.v_lim * c.t_f_s):
            return (
                f"impossible time: {np.abs(p_mp - p0).max():.3f} m along one axis in t_f = {c.t_f_s} s "
                f"exceeds v_max t_f = {lim.v_lim * c.t_f_s:.3f} m"
            )
        return ""

    def min_energy_cost(self, bc: np.ndarray) -> float:
        """Energy [N^2 s] of the minimum-energy spline: a lower bound of the NLP's optimal cost."""
        H, G, K = self.energy
        P = self.M_min_energy @ bc
        val = np.sum(P * (H @ P)) + 2.0 * np.sum(P * (G @ bc)) + np.sum(bc * (K @ bc))
        return float(val * self.cfg.mass_kg**2)

    def delay_order(
        self, q: PlanQuery, prep: dict, p_T_MP: np.ndarray, delays: list[float], lut=None
    ) -> tuple[list[float], dict]:
        """Start delays in the order they are tried (cheapest minimum-energy lower bound first) and
        the LUT rows (if given) per delay: the nearest row when it is a close match.

        The LUT gives guesses, not the order: warm and cold try the same delays. (Until 2026-12-24
        a matched delay's score was raised to its row's cost while the others kept their lower
        bound, which can only push a matched delay back.) A LUT built for a Chaser start more than
        `lut_start_tol_m` from this one (relative to the Target) gives no rows.
        """
        bounds = []
        for d in delays:
            R, p_WT, v_WT, w_T = self._window(prep, d)
            bounds.append(self.min_energy_cost(self.boundary(q, R[-1], p_WT[-1], v_WT[-1], w_T[-1], d, p_T_MP)))
        score = np.asarray(bounds)
        rows = {}
        if lut is not None and lut.start_offset_m(np.asarray(q.p_WC0, float) - np.asarray(q.p_WT, float)) > (
            self.cfg.lut_start_tol_m
        ):
            lut = None  # built for another Chaser start relative to the Target: its plans do not apply
        if lut is not None and len(delays):
            cand = lut.candidates(q.q_WT0, q.w_T0, q.J_T, delays)
            for k, d in enumerate(delays):
                if cand["close"][k]:
                    rows[d] = lut.warm_row(int(cand["row"][k]), d, float(cand["dist"][k]))
        order = [delays[i] for i in np.argsort(score, kind="stable")]
        return order, rows

    # ------------------------------------------------------------------------------------------
    def boundary(self, q: PlanQuery, R_f, p_WTf, v_WTf, w_Tf, delay: float, p_T_MP) -> np.ndarray:
        """bc = [p0, v0, p_MP(t_f), v_MP(t_f)] (4, 3) in W; the Chaser waits at rest until a delayed start."""
        p_mp = p_WTf + R_f @ p_T_MP
        v_mp = v_WTf + R_f @ np.cross(w_Tf, p_T_MP)
        v0 = np.asarray(q.v_WC0, dtype=float) if delay == 0 else np.zeros(3)
        return np.vstack([np.asarray(q.p_WC0, dtype=float), v0, p_mp, v_mp])

    def _better_guess(self, q: PlanQuery, prep: dict, delay: float, bc: np.ndarray, guesses: list) -> np.ndarray:
        """The guess with the smallest total constraint violation (cost breaks ties)."""
        R, p_WT, v_WT, _ = self._window(prep, delay)
        prob = ApproachProblem(self.cfg, self.geom, self.basis, self.energy, R, p_WT, v_WT, bc)
        scores = []
        for P in guesses:
            g, _ = prob.constraints(P.ravel())
            scores.append((float(np.maximum(g, 0.0).sum()), prob.cost(P.ravel())[0]))
        return guesses[min(range(len(guesses)), key=lambda i: scores[i])]

    def problem(self, q: PlanQuery, prep: dict, delay: float, p_T_MP: np.ndarray) -> ApproachProblem:
        """The NLP of one start delay."""
        c = self.cfg
        R, p_WT, v_WT, w_T = self._window(prep, delay)
        bc = self.boundary(q, R[-1], p_WT[-1], v_WT[-1], w_T[-1], delay, p_T_MP)
        fcl = self.fcl if c.collision_backend == "fcl" else None
        return ApproachProblem(c, self.geom, self.basis, self.energy, R, p_WT, v_WT, bc, fcl)

    def solve_window(self, q: PlanQuery, prep: dict, delay: float, P0: np.ndarray, p_T_MP: np.ndarray):
        """One NLP solve for a start delay from guess P0 (n_free, 3). Returns (x, problem, info)."""
        c = self.cfg
        prob = self.problem(q, prep, delay, p_T_MP)
        if c.solver == "ipopt":
            from flight.planning.ipopt_backend import solve_ipopt

            x, info = solve_ipopt(prob, P0.ravel().copy(), c.max_iter, c.ftol_rel, c.max_time_s)
        else:
            x, info = self._nlopt(prob, P0.ravel().copy())
        return x, prob, info

    def _nlopt(self, prob: ApproachProblem, x0: np.ndarray):
        c = self.cfg
        best = {"x": x0.copy(), "viol": np.inf, "cost": np.inf}
        cache = {}

        def evaluate(x):
            key = x.tobytes()
            if cache.get("key") != key:
                cache["key"] = key
                cache["g"], cache["J"] = prob.constraints(x)
            return cache["g"], cache["J"]

        def fobj(x, grad):
            val, g = prob.cost(x)
            if grad.size:
                grad[:] = g
            return val

        def fcon(result, x, grad):
            g, J = evaluate(x)
            result[:] = g
            if grad.size:
                grad[:] = J
            viol = float(max(g.max(), 0.0))
            val = prob.cost(x)[0]
            if viol < 1e-7 and (best["viol"] > 1e-7 or val < best["cost"]):
                best.update(x=x.copy(), viol=viol, cost=val)
            elif best["viol"] > 1e-7 and viol < best["viol"]:
                best.update(x=x.copy(), viol=viol, cost=val)

        opt = nlopt.opt(nlopt.LD_SLSQP, prob.nx)
        opt.set_min_objective(fobj)
        opt.add_inequality_mconstraint(fcon, np.full(prob.n_con, 1e-9))
        opt.set_ftol_rel(c.ftol_rel)
        opt.set_xtol_rel(1e-8)
        opt.set_maxeval(c.max_iter)
        opt.set_maxtime(c.max_time_s)
        status = "ok"
        try:
            x = opt.optimize(x0)
            code = opt.last_optimize_result()
            status = {1: "success", 2: "stopval", 3: "ftol", 4: "xtol", 5: "maxeval", 6: "maxtime"}.get(code, str(code))
            success = code in (1, 3, 4)
        except nlopt.RoundoffLimited:
            x, status, success = None, "roundoff_limited", False
        except (RuntimeError, ValueError) as exc:
            x, status, success = None, f"nlopt_error: {exc}", False
        if x is None or best["viol"] <= 1e-7 and prob.constraints(x)[0].max() > 1e-7:
            x = best["x"]
        return x, {"status": status, "success": success, "evals": prob.n_eval}

    # ------------------------------------------------------------------------------------------
    def check(self, q: PlanQuery, delay: float, ctrl_W: np.ndarray, p_T_MP: np.ndarray):
        """Independent fine-grid check of every declared constraint. Returns (violations, fine data).

        Evaluates the spline with scipy's BSpline from the control polygon (not the NLP's basis
        matrices), the Target with a finer integration step than the NLP's, collisions with
        python-fcl (not the NLP's analytic SDF), and the torque/plume bounds in numpy (not CasADi).
        Each violation is scaled like the NLP rows: > 0 means violated.
        """
        from scipy.interpolate import BSpline

        c, lim = self.cfg, self.lim
        spl = BSpline(self.basis.knots, ctrl_W, self.basis.degree)
        t = np.unique(np.concatenate([self.t_check, self.t_plan]))
        p, v, a = spl(t), spl(t, 1), spl(t, 2)
        traj = TargetTrajectory(q.q_WT0, q.w_T0, q.J_T, q.p_WT, q.v_WT, delay + t, c.propagation_step_s / 5)
        F = c.mass_kg * a
        viol = {}
        viol["pos"] = float(np.max(np.maximum(p - lim.hi_W, lim.lo_W - p)))
        viol["vel"] = float(np.max(np.abs(v)) / lim.v_lim - 1.0)
        Fn = np.linalg.norm(F, axis=1)
        viol["force"] = float(Fn.max() / lim.F_lim - 1.0)
        tau = pointing_torque_bound(p, v, a, traj.p_WT, traj.v_WT, lim.J_max, lim.J_min)
        viol["torque"] = float(tau.max() / lim.tau_lim - 1.0)
        u = traj.p_WT - p
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        plume = (-np.sum(F * u, axis=1) - lim.cos_plume * np.sqrt(Fn**2 + lim.f0_plume**2)) / lim.F_lim
        viol["plume"] = float(plume.max())
        # Collision: fcl where the sphere can touch the Target's bounding ball, else certainly clear.
        near = np.linalg.norm(p - traj.p_WT, axis=1) < self.geom.bounding_radius_m + self.geom.chaser_radius_m + 0.05
        sd_min = np.inf
        if np.any(near):
            sd, _ = self.fcl.distances(p[near], traj.R_WT[near], traj.p_WT[near], skip_beyond_m=0.05)
            sd_min = float(sd.min())
        viol["collision"] = float(-sd_min) if np.isfinite(sd_min) else -1.0
        p_mp, v_mp = traj.mp_state(p_T_MP)
        viol["final_pos"] = float(np.linalg.norm(p[-1] - p_mp[-1]) / c.final_pos_tol_m - 1.0)
        viol["final_vel"] = float(np.linalg.norm(v[-1] - v_mp[-1]) / c.final_vel_tol_mps - 1.0)
        return viol, {"t": t, "p": p, "v": v, "F": F, "traj": traj}

    def feasible(self, viol: dict[str, float]) -> bool:
        tol = self.cfg.check_tol
        return all(val <= (0.0 if k.startswith("final") else tol) for k, val in viol.items())

    # ------------------------------------------------------------------------------------------
    def plan(
        self,
        q: PlanQuery,
        warm: WarmStart | None = None,
        detours: list | None = None,
        delays: list[float] | None = None,
        lut=None,
    ) -> PlanResult:
        """Plan an approach.

        Order of attempts: an explicit `warm` start (its delay and guess) if given; then the
        candidate delays in `delay_order` (with `lut`, a delay whose LUT match is close starts
        from that row's solution, else from the minimum-energy spline), up to `max_cold_tries`,
        then detour guesses at the first `detour_fallback_delays` of them. With `convex_screen`
        a delay whose convex relaxation is infeasible is dropped before any solve (and does not
        count as a try), a delay whose minimum-energy spline breaks a convex row starts from the
        relaxation's optimum instead, and a relaxation optimum that meets every NLP row is the
        NLP's optimum (its cost is minimal over a superset of the NLP's feasible set): it is kept
        without a solve (solver status "relaxation_optimal") and goes to the independent check.
        Multi-start (the LUT builder): `detours` is a list of mid-course offsets [m] (None = no
        offset) tried at every delay in `delays`; the cheapest feasible solution is kept.
        """
        t0 = self._now()
        c = self.cfg
        msg = self._validate(q)
        if msg:
            return self._bad(msg, t0)
        p_T_MP = self.geom.p_T_MP if q.p_T_MP is None else np.asarray(q.p_T_MP, dtype=float)
        cand = list(c.start_delays_s) if delays is None else list(delays)
        if warm is not None and warm.delay_s not in cand:
            cand = sorted(cand + [float(warm.delay_s)])
        prep = self.prepare(q, cand)
        reasons: list[str] = []
        usable = []
        for d in cand:
            R, p_WT, v_WT, w_T = self._window(prep, d)
            why = self.precheck(q, p_T_MP, R[-1], p_WT[-1], v_WT[-1], w_T[-1], d) or self.hold_check(prep, d, p_T_MP)
            if why:
                reasons.append(f"delay {d:g} s: {why}")
            else:
                usable.append(d)
        order, rows = self.delay_order(q, prep, p_T_MP, usable, lut)
        bcs = {d: self.boundary(q, *(a[-1] for a in self._window(prep, d)), d, p_T_MP) for d in usable}
        screen: dict[float, tuple] = {}

        def base_guess(d: float):
            """(guess, source, exact) of the window's plain start; guess None when the window is screened out.

            exact: the guess is the optimum of a relaxation of the NLP and meets every NLP row, so it
            is the NLP's optimum (no solve needed). Only with `convex_screen`."""
            if d not in screen:
                bc = bcs[d]
                if not c.convex_screen:
                    screen[d] = (self.min_energy_guess(bc), "min_energy", False)
                    return screen[d]
                r = self.convex.solve(bc)
                if r.status == "infeasible":
                    reasons.append(
                        f"delay {d:g} s: no trajectory meets the position/velocity boxes and the force "
                        "limit (convex relaxation infeasible)"
                    )
                    screen[d] = (None, "", False)
                elif r.status == "failed":  # no verdict from the QP: the plain minimum-energy start
                    screen[d] = (self.min_energy_guess(bc), "min_energy", False)
                else:  # "min_energy" (that spline meets the convex rows) or "solved"
                    g, _ = self.problem(q, prep, d, p_T_MP).constraints(r.P_free.ravel())
                    src = "min_energy" if r.status == "min_energy" else "convex"
                    screen[d] = (r.P_free, src, bool(g.max() <= 0.0))
            return screen[d]

        def attempts():
            """(delay, guess (n_free, 3), source, WarmStart or None, exact) in the order they are solved."""
            if warm is not None and warm.delay_s in usable and base_guess(warm.delay_s)[0] is not None:
                d = float(warm.delay_s)
                P_w, (P0, src, exact) = self._lut_guess(q, bcs[d], warm), base_guess(d)
                if warm.bc_rel is not None:  # corrected: kept only if it starts closer to feasibility
                    P_w = self._better_guess(q, prep, d, bcs[d], [P_w, P0])
                yield (d, P_w, "given", warm, False) if P_w is not P0 else (d, P0, src, None, exact)
            if detours is None:
                tried = []
                for d in order:
                    if len(tried) >= c.max_cold_tries:
                        break
                    P0, src, exact = base_guess(d)
                    if P0 is None:
                        continue
                    tried.append(d)
                    if d in rows and not exact:  # an exact start is the optimum: no row can improve it
                        P_lut = self._lut_guess(q, bcs[d], rows[d])
                        best = self._better_guess(q, prep, d, bcs[d], [P_lut, P0])
                        yield (d, P_lut, "lut", rows[d], False) if best is P_lut else (d, P0, src, None, False)
                    else:
                        yield d, P0, src, None, exact
                # Fallback when the direct guesses fail (e.g. the MP behind the Target): bent guesses
                # around the line of approach at the most promising delays.
                if c.detour_fallback_m > 0:
                    for d in tried[: c.detour_fallback_delays]:
                        for off in self.perpendicular_detours(q, prep, d, p_T_MP, c.detour_fallback_m):
                            yield d, self.min_energy_guess(bcs[d], np.asarray(off, dtype=float)), "detour", None, False
            else:
                for d in order:
                    P0, src, exact = base_guess(d)
                    if P0 is None:
                        continue
                    for off in [None] if exact else detours:  # other starts cannot beat an exact optimum
                        if off is None:
                            yield d, P0, src, None, exact
                        else:
                            P_d = self.min_energy_guess(bcs[d], np.asarray(off, dtype=float))
                            yield d, P_d, "detour", None, False

        evals, n_att, nlp_time = 0, 0, 0.0
        best: tuple | None = None
        for delay, P0, source, used_warm, exact in attempts():
            n_att += 1
            if exact:
                prob = self.problem(q, prep, delay, p_T_MP)
                x, info = P0.ravel().copy(), {"status": "relaxation_optimal", "success": True, "evals": 0}
            else:
                t_nlp = self._now()
                x, prob, info = self.solve_window(q, prep, delay, P0, p_T_MP)
                nlp_time += self._now() - t_nlp
            evals += info["evals"]
            ctrl = self.basis.control_points(x.reshape(-1, 3), prob.bc)
            viol, _ = self.check(q, delay, ctrl, p_T_MP)
            ok = self.feasible(viol)
            cost = prob.energy_Ns2(x)
            if not ok:
                worst = max(viol, key=viol.get)
                reasons.append(
                    f"delay {delay:g} s: solver {info['status']}, check failed on {worst} ({viol[worst]:.3g})"
                )
            cand_best = (ok, -cost, delay, x, prob, info, viol, used_warm, source)
            if (
                best is None
                or (ok and (not best[0] or -cost > best[1]))
                or (not best[0] and not ok and max(viol.values()) < max(best[6].values()))
            ):
                best = cand_best
            if ok and detours is None:
                break
        n_screened = sum(1 for v in screen.values() if v[0] is None)
        elapsed = self._now() - t0
        if best is None:
            rep = SolverReport(
                c.solver,
                "infeasible",
                False,
                False,
                evals,
                elapsed,
                float("nan"),
                float("inf"),
                {},
                "; ".join(reasons) or "no candidate start delay",
                n_att,
                screened=n_screened,
                nlp_time_s=nlp_time,
            )
            return PlanResult(None, rep)
        ok, negcost, delay, x, prob, info, viol, used_warm, source = best
        rep = SolverReport(
            solver=c.solver,
            status="feasible" if ok else "infeasible",
            feasible=ok,
            solver_success=bool(info["success"]),
            iterations=evals,
            solve_time_s=elapsed,
            cost=-negcost,
            max_violation=float(max(viol.values())),
            violations=viol,
            message="" if ok else "; ".join(reasons),
            attempts=n_att,
            delay_s=delay,
            warm=used_warm is not None,
            guess=source,
            screened=n_screened,
            nlp_time_s=nlp_time,
        )
        if not ok:
            return PlanResult(None, rep)
        plan = self._make_plan(q, delay, x, prob, rep, used_warm)
        rep.solve_time_s = self._now() - t0
        return PlanResult(plan, rep)

    def _lut_guess(self, q: PlanQuery, bc: np.ndarray, ws: WarmStart) -> np.ndarray:
        """A LUT row's (or a given) solution, corrected linearly for the query's boundary conditions
        bc (4, 3): `P + M (bc - bc_row)`, M the minimum-energy map (exact for the unconstrained part)."""
        P0 = ws.P_free_rel + np.asarray(q.p_WT, float)
        if ws.bc_rel is not None:
            bc_lut = ws.bc_rel.copy()
            bc_lut[[0, 2]] += np.asarray(q.p_WT, dtype=float)
            P0 = P0 + self.M_min_energy @ (bc - bc_lut)
        return P0

    def _make_plan(
        self,
        q: PlanQuery,
        delay: float,
        x: np.ndarray,
        prob: ApproachProblem,
        rep: SolverReport,
        warm: WarmStart | None,
    ) -> Plan:
        from scipy.interpolate import BSpline

        c = self.cfg
        ctrl = self.basis.control_points(x.reshape(-1, 3), prob.bc)
        spl = BSpline(self.basis.knots, ctrl, self.basis.degree)
        t = self.t_plan
        p, v, a = spl(t), spl(t, 1), spl(t, 2)
        traj = TargetTrajectory(q.q_WT0, q.w_T0, q.J_T, q.p_WT, q.v_WT, delay + t, c.propagation_step_s)
        R_TW = np.transpose(traj.R_WT, (0, 2, 1))
        p_T = np.einsum("kij,kj->ki", R_TW, p - traj.p_WT)
        v_T = np.einsum("kij,kj->ki", R_TW, v - traj.v_WT) - np.cross(traj.w_T, p_T)
        return Plan(
            t_estimate_ns=int(q.t_estimate_ns),
            t_start_ns=int(q.t_estimate_ns) + int(round(delay * NS_PER_S)),
            dt_s=c.plan_dt_s,
            t_s=t,
            x_ref_T=np.hstack([p_T, v_T]),
            x_ref_W=np.hstack([p, v]),
            u_ref_W=c.mass_kg * a,
            q_WC_ref=pointing_quaternions(p, traj.p_WT),
            q_WT_ref=traj.q_WT,
            lut_hash=warm.lut_hash if warm is not None else "",
            report=rep,
            q_WT0=np.asarray(q.q_WT0, dtype=float),
            w_T0=np.asarray(q.w_T0, dtype=float),
            p_WT=np.asarray(q.p_WT, dtype=float),
            delay_s=delay,
            P_free_rel=x.reshape(-1, 3) - np.asarray(q.p_WT, dtype=float)[None, :],
            ctrl_W=ctrl,
            bc_W=prob.bc.copy(),
            knots=self.basis.knots.copy(),
            degree=self.basis.degree,
        )
