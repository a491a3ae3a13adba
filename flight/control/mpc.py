"""Nominal MPC of the robust tube controller, solved with PIQP through its own sparse API.

QP (decision y = [z_0 .. z_N, v_0 .. v_{N-1}], x = [p_W, v_W]):
    min  sum_{i<N} |z_i - xr_i|_Q^2 + |v_i - ur_i|_R^2 + |z_N - xr_N|_P^2     (P: LQR Riccati)
    s.t. z_{i+1} = A z_i + B v_i                   (Eq. 4-7)
         x - z_0 in S                             (initial nominal state free within x minus S)
    (+ |z_0 - x|^2 weighted z0_weight Q: the nominal starts near the Chaser, `MpcConfig.z0_weight`)
         v_i in U minus K S,  z_i in X minus S    (tightened boxes; X optional)
         z_i in B                                  (nominal box: walls less sphere less margin, |v| <= v_max)
         z_N = xr_N                               (terminal constraint, when terminal="equality")
and the applied input u = v_0 + K (x - z_0) (Eq. 26-27). With the nominal box B (`mpc.nominal_box`)
the reference is clipped into B before the solve, so the terminal equality stays inside it.
S is the RPI template polygon set of `flight.control.tube` (it contains the Rakovic set Z), written as
3M linear rows on z_0.

Structure (matrices) is set up once per tube design; each step updates only the vectors c, b
and h_l. PIQP is an interior-point method: its API takes no primal/dual starting point, so the
only carried-over state is the factorisation pattern and preconditioner
(`preconditioner_reuse_on_update`).
Solve time: with a `clock` (host seconds, passed in, as the planner's) each step reports the host time
of its QP solves (updates and solves, recovery solves included) as `solve_ms`; NaN without a clock or
when no QP was solved. It decides nothing, so both timing modes read it.
Recursive feasibility needs a reference consistent with the dynamics and u_ref inside the
tightened box; otherwise a solve may fail. The declared fallback: the same QP without the
terminal equality (terminal cost kept, tube constraints kept; a second PIQP structure), then the
last feasible plan shifted, then SAFE_HOLD. (Campaign case 4: six consecutive failures near the
end of an approach put the Chaser in SAFE_HOLD next to the tumbling Target.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import piqp
import scipy.sparse as sp

from flight.control.config import TubeMpcConfig
from flight.control.tube import TighteningResult, TubeDesign, tighten

STATUS_OK = "ok"
STATUS_HOLD = "hold_plan"  # last feasible nominal plan, shifted
STATUS_SAFE_HOLD = "safe_hold"  # SAFE_HOLD requested from the coordinator


@dataclass(frozen=True)
class MpcEvent:
    t_ns: int
    code: str  # "bad_state", "bad_reference", "solver_failure", "no_tube", "tube_rejected", ...
    detail: str


@dataclass(frozen=True)
class ControlOutput:
    """u_W: force command in W [N]; v: nominal input [N]; z: nominal state z_0 [m, m/s]."""

    t_ns: int
    u_W: np.ndarray
    v: np.ndarray
    z: np.ndarray
    status: str
    safe_hold_request: bool
    solver_status: str
    iterations: int
    z_plan: np.ndarray | None = None  # (N+1, 6)
    v_plan: np.ndarray | None = None  # (N, 3)
    events: tuple = ()
    tube_hash: str = ""  # the tube design in use (stamp into TubeStatus)
    solve_ms: float = float("nan")  # [ms] host time of this step's QP solves; NaN: no clock or no solve


def build_qp(design: TubeDesign, N: int, terminal: str, box: tuple[np.ndarray, np.ndarray] | None = None,
             z0_weight: float = 0.0):
    """Sparse QP matrices for horizon N (vectors depending on x and the reference are separate).
    `box` (lo, hi) (6,): the nominal state box, intersected with the design's (tightened) X.
    `z0_weight` w: the cost also holds |z_0 - x|^2 weighted w Q (`MpcConfig.z0_weight`)."""
    A, B, Q, R, P = design.A, design.B, design.Q, design.R, design.P
    nx, nu = 6, 3
    nz, nv = nx * (N + 1), nu * N
    H = sp.block_diag([(1.0 + z0_weight) * Q] + [Q] * (N - 1) + [P] + [R] * N, format="csc")
    rows = []
    for i in range(N):
        r = sp.lil_matrix((nx, nz + nv))
        r[:, i * nx : (i + 1) * nx] = -A
        r[:, (i + 1) * nx : (i + 2) * nx] = np.eye(nx)
        r[:, nz + i * nu : nz + (i + 1) * nu] = -B
        rows.append(r)
    if terminal == "equality":
        r = sp.lil_matrix((nx, nz + nv))
        r[:, N * nx : (N + 1) * nx] = np.eye(nx)
        rows.append(r)
    Aeq = sp.vstack(rows, format="csc")
    GS, gS = design.S.rows()
    G = sp.hstack([sp.csc_matrix(GS), sp.csc_matrix((GS.shape[0], nz + nv - nx))], format="csc")
    z_lo, z_hi = design.x_lo, design.x_hi
    if box is not None:
        z_lo, z_hi = np.maximum(z_lo, box[0]), np.minimum(z_hi, box[1])
    x_l = np.r_[np.tile(z_lo, N + 1), np.tile(-design.u_hi, N)]
    x_u = np.r_[np.tile(z_hi, N + 1), np.tile(design.u_hi, N)]
    return H, Aeq, G, gS, x_l, x_u


def predicted_state_rows(design: TubeDesign, N: int) -> tuple[sp.csc_matrix, np.ndarray]:
    """Rows Gb (3N, n_y) and offsets Pb (3N, 6) with Gb y + Pb x = the position of z_i + A_K^i (x - z_0),
    i = 1..N: where the ancillary law takes the Chaser without disturbance (A_K = A + B K), kept in
    the nominal box (positions only: the walls; the velocity box is on the nominal)."""
    nx, nz, nv = 6, 6 * (N + 1), 3 * N
    A_K = design.A + design.B @ design.K
    Gb = sp.lil_matrix((3 * N, nz + nv))
    Pb = np.zeros((3 * N, nx))
    M = np.eye(nx)
    for i in range(1, N + 1):
        M = A_K @ M
        r = slice((i - 1) * 3, i * 3)
        Gb[r, 0:nx] = -M[:3]
        Gb[r, i * nx : i * nx + 3] = np.eye(3)
        Pb[r] = M[:3]
    return Gb.tocsc(), Pb


def qp_vectors(design: TubeDesign, N: int, terminal: str, x, x_ref, u_ref, GS, gS, z0_weight: float = 0.0):
    """c, b, h_l for the current state and reference (cost halved: 1/2 y'Hy + c'y)."""
    c = -np.r_[(x_ref[:N] @ design.Q).ravel(), x_ref[N] @ design.P, (u_ref @ design.R).ravel()]
    if z0_weight:
        c[:6] -= z0_weight * (np.asarray(x, float) @ design.Q)
    b = np.zeros(6 * N)
    if terminal == "equality":
        b = np.r_[b, x_ref[N]]
    h_l = GS @ x - gS
    return c, b, h_l


class TubeMpc:
    """Robust tube MPC component (LLP, 5 Hz).

    Inputs per step: t_ns, the Chaser state x_W = [p_WC, v_WC] (6,), the W-frame reference
    x_ref_W (N+1, 6) and u_ref_W (N, 3) for the next N steps. Output: `ControlOutput`.
    State: the tube design (from `set_tube`), the PIQP solver with its structure, the last
    feasible plan and the consecutive-fallback count. Never raises from `step`: a failed solve is
    retried without the terminal equality (event `terminal_relaxed`), with the nominal box then also
    without the predicted-position rows (event `box_relaxed`); bad input or a failure of
    both holds the last feasible plan shifted (up to hold_steps_max steps), then requests
    SAFE_HOLD (u damps the velocity with the ancillary gain); each carries an event.
    """

    def __init__(self, cfg: TubeMpcConfig | None = None, tightening: TighteningResult | None = None,
                 clock: Callable[[], float] | None = None):
        self.cfg = cfg or TubeMpcConfig()
        self.clock = clock  # [s] host clock for `solve_ms` (None: NaN)
        self.N = self.cfg.mpc.horizon
        self.design: TubeDesign | None = None
        self.tube_hash = ""
        self.tube_halfwidth = np.full(6, np.nan)  # [m, m/s] box outer bound of S (contains Z)
        self.x_tightened = np.full(12, np.nan)  # [m, m/s] b_x of [I; -I] z <= b_x: X minus S (inf: X off)
        self._solver = None
        self._plan: tuple[np.ndarray, np.ndarray] | None = None
        self._hold = 0
        self.counters = {"ok": 0, "hold": 0, "safe_hold": 0, "bad_input": 0, "solver_failure": 0,
                         "terminal_relaxed": 0, "box_relaxed": 0, "ref_clipped": 0}  # fmt: skip
        self.box = self._nominal_box()
        if tightening is not None:
            self.set_tube(tightening)

    def _nominal_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lo, hi) (6,) of the nominal box about the JEM centre (W origin), None when off."""
        c = self.cfg
        if not c.mpc.nominal_box:
            return None
        p = np.asarray(c.tube.p_max_W_m, float) - c.mpc.nominal_wall_margin_m
        hi = np.r_[np.maximum(p, 0.0), np.asarray(c.tube.v_max_mps, float)]
        return -hi, hi

    # -- setup (BOUND phase) ---------------------------------------------------------------
    def set_tube(self, tightening: TighteningResult) -> bool:
        """Install a feasible tube design and set up the QP structure; False if not usable."""
        if not tightening.feasible or tightening.design is None:
            return False
        self.design = tightening.design
        self.tube_hash = tightening.tube_hash
        self.tube_halfwidth = self.design.S.support(np.eye(6))
        self.x_tightened = np.r_[self.design.x_hi, -self.design.x_lo]
        N, term = self.N, self.cfg.mpc.terminal
        H, Aeq, G, gS, x_l, x_u = build_qp(self.design, N, term, self.box, self.cfg.mpc.z0_weight)
        self._GS = G[:, :6].toarray()
        self._gS = gS
        self._pred = None
        if self.box is not None:
            Gb, Pb = predicted_state_rows(self.design, N)
            G = sp.vstack([G, Gb], format="csc")
            self._pred = (Pb, np.tile(self.box[0][:3], N), np.tile(self.box[1][:3], N))
        self._H, self._Aeq, self._G = H, Aeq, G
        self._x_l, self._x_u = x_l, x_u
        s = self._new_solver()
        z0 = np.zeros((N + 1, 6))
        c, b, h_l = qp_vectors(self.design, N, term, np.zeros(6), z0, np.zeros((N, 3)), self._GS, gS,
                               self.cfg.mpc.z0_weight)
        h_l, h_u = self._h_bounds(h_l, np.zeros(6))
        s.setup(H, c, Aeq, b, G, h_l, h_u, x_l, x_u)
        self._solver = s
        self._relaxed = self._relaxed_solver() if term == "equality" or self._pred is not None else None
        self._relaxed_free = self._relaxed_solver(rows=False) if self._pred is not None else None
        self._plan = None
        self._hold = 0
        return True

    def _h_bounds(self, h_l: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inequality bounds: the tube rows (h_l, no upper bound), then with the nominal box the rows of
        the predicted Chaser position (`predicted_state_rows`) between the box's position bounds."""
        h_u = np.full(len(h_l), np.inf)
        if self._pred is None:
            return h_l, h_u
        Pb, lo, hi = self._pred
        px = Pb @ x
        return np.r_[h_l, lo - px], np.r_[h_u, hi - px]

    def _new_solver(self):
        """A PIQP sparse solver with the configured settings (factorisation reused across updates)."""
        s = piqp.SparseSolver()
        s.settings.eps_abs = self.cfg.mpc.eps_abs
        s.settings.eps_rel = self.cfg.mpc.eps_rel
        s.settings.max_iter = self.cfg.mpc.max_iter
        s.settings.preconditioner_reuse_on_update = True
        s.settings.compute_timings = False
        return s

    def _relaxed_solver(self, rows: bool = True):
        """The same QP without the terminal equality (terminal cost only): the recovery solve; with
        `rows` False also without the predicted-position rows (the nominal box bounds kept), the last
        recovery, feasible whenever the tube rows are."""
        N = self.N
        H, Aeq, G, gS, x_l, x_u = build_qp(self.design, N, "none", self.box, self.cfg.mpc.z0_weight)
        if rows and self._pred is not None:
            G = sp.vstack([G, predicted_state_rows(self.design, N)[0]], format="csc")
        s = self._new_solver()
        c, b, h_l = qp_vectors(self.design, N, "none", np.zeros(6), np.zeros((N + 1, 6)), np.zeros((N, 3)),
                               self._GS, gS, self.cfg.mpc.z0_weight)  # fmt: skip
        h_l, h_u = self._h_bounds(h_l, np.zeros(6)) if rows else (h_l, np.full(len(h_l), np.inf))
        s.setup(H, c, Aeq, b, G, h_l, h_u, x_l, x_u)
        return s

    def update_bound(self, t_ns: int, w_max, sigma: float | None = None) -> tuple[TighteningResult, tuple]:
        """Tighten for a new W bound; install it if feasible, else keep the current tube.

        Returns the tightening result (its `action` is the declared response for the
        coordinator) and events. A malformed or infeasible bound never replaces a good tube; with
        no tube installed at all, `step` requests SAFE_HOLD.
        """
        try:
            r = tighten(self.cfg.tube, w_max, sigma)
        except Exception as exc:  # noqa: BLE001
            return None, (MpcEvent(t_ns, "tube_rejected", f"tightening raised {exc!r}"),)
        if r.feasible and self.set_tube(r):
            return r, (MpcEvent(t_ns, "tube_installed", f"w_max accepted, margin {r.margin:.3g}"),)
        code = "tube_rejected" if r.action == "reject_input" else "tightening_infeasible"
        keep = "keeping the current tube" if self.design is not None else "no tube installed"
        return r, (MpcEvent(t_ns, code, f"{r.reason}; response {r.action}; {keep}"),)

    # -- per step (LLP) --------------------------------------------------------------------
    def step(self, t_ns: int, x_W, x_ref_W, u_ref_W) -> ControlOutput:
        try:
            return self._step(t_ns, x_W, x_ref_W, u_ref_W)
        except Exception as exc:  # noqa: BLE001 - declared: nothing escapes the LLP task
            return self._fallback(t_ns, None, MpcEvent(t_ns, "internal_error", repr(exc)))

    def _step(self, t_ns, x_W, x_ref_W, u_ref_W) -> ControlOutput:
        N = self.N
        if self.design is None:
            return self._fallback(t_ns, None, MpcEvent(t_ns, "no_tube", "no feasible tube design installed"))
        x = _as_array(x_W, (6,))
        if x is None:
            self.counters["bad_input"] += 1
            return self._fallback(t_ns, None, MpcEvent(t_ns, "bad_state", "x_W not a finite (6,) array"))
        xr = _as_array(x_ref_W, (N + 1, 6))
        ur = _as_array(u_ref_W, (N, 3))
        if xr is None or ur is None:
            self.counters["bad_input"] += 1
            which = "x_ref_W" if xr is None else "u_ref_W"
            ev = MpcEvent(t_ns, "bad_reference", f"{which} not finite or wrong shape")
            return self._fallback(t_ns, x, ev)
        if self.box is not None:
            lo, hi = np.maximum(self.design.x_lo, self.box[0]), np.minimum(self.design.x_hi, self.box[1])
            xc = np.clip(xr, lo, hi)
            if not np.array_equal(xc, xr):
                self.counters["ref_clipped"] += 1
            xr = xc
        w0 = self.cfg.mpc.z0_weight
        c, b, h_l = qp_vectors(self.design, N, self.cfg.mpc.terminal, x, xr, ur, self._GS, self._gS, w0)
        t0 = self._now()
        s = self._solver
        h_l, h_u = self._h_bounds(h_l, x)
        s.update(c=c, b=b, h_l=h_l, h_u=h_u)
        status = s.solve()
        events = ()
        if status != piqp.PIQP_SOLVED and self._relaxed is not None:
            # Recovery: the terminal equality (the reference reached at the horizon's end) dropped,
            # its Riccati cost kept; the tube constraints stay. A reference jump larger than the
            # tube's bound (an online update) can make only the equality unreachable.
            # With the nominal box the predicted-position rows stay; if that fails too, they are dropped
            # (the nominal box bounds kept): x already beyond the box and moving out (event box_relaxed).
            first = status
            c2, b2, h2 = qp_vectors(self.design, N, "none", x, xr, ur, self._GS, self._gS, w0)
            h2l, h2u = self._h_bounds(h2, x)
            self._relaxed.update(c=c2, b=b2, h_l=h2l, h_u=h2u)
            status = self._relaxed.solve()
            if status == piqp.PIQP_SOLVED:
                s = self._relaxed
                self.counters["terminal_relaxed"] += 1
                events = (MpcEvent(t_ns, "terminal_relaxed", f"{first}: solved without the terminal equality"),)
            elif self._relaxed_free is not None:
                self._relaxed_free.update(c=c2, b=b2, h_l=h2)
                status = self._relaxed_free.solve()
                if status == piqp.PIQP_SOLVED:
                    s = self._relaxed_free
                    self.counters["box_relaxed"] += 1
                    events = (MpcEvent(t_ns, "box_relaxed", f"{first}: solved without the terminal equality and "
                                       "the predicted-position box"),)
        solve_ms = (self._now() - t0) * 1e3
        if status != piqp.PIQP_SOLVED:
            self.counters["solver_failure"] += 1
            out = self._fallback(t_ns, x, MpcEvent(t_ns, "solver_failure", str(status)))
            return replace(out, solve_ms=solve_ms)
        y = np.array(s.result.x, dtype=float, copy=True)  # result.x aliases solver memory
        nz = 6 * (N + 1)
        z_plan = y[:nz].reshape(N + 1, 6)
        v_plan = y[nz:].reshape(N, 3)
        u, clipped = self._control(v_plan[0], z_plan[0], x)
        if clipped > 1e-6:
            events += (MpcEvent(t_ns, "input_clipped", f"ancillary input exceeded U by {clipped:.3g} N"),)
        self._plan = (z_plan, v_plan)
        self._hold = 0
        self.counters["ok"] += 1
        return ControlOutput(t_ns, u, v_plan[0].copy(), z_plan[0].copy(), STATUS_OK, False, str(status),
                             int(s.result.info.iter), z_plan, v_plan, events, self.tube_hash, solve_ms)

    def _now(self) -> float:
        """[s] the host clock, NaN without one."""
        return self.clock() if self.clock is not None else float("nan")

    def _control(self, v, z, x):
        u = v + self.design.K @ (x - z)
        u_max = np.asarray(self.cfg.tube.u_max_N)
        uc = np.clip(u, -u_max, u_max)
        return uc, float(np.max(np.abs(u - uc)))

    def _fallback(self, t_ns, x, event: MpcEvent) -> ControlOutput:
        u_max = np.asarray(self.cfg.tube.u_max_N)
        if self._plan is not None and self._hold < self.cfg.mpc.hold_steps_max and self.design is not None:
            self._hold += 1
            z_plan, v_plan = self._plan
            k = self._hold
            z, v = z_plan[k], v_plan[k]
            u = v.copy() if x is None else self._control(v, z, x)[0]
            self.counters["hold"] += 1
            return ControlOutput(t_ns, np.clip(u, -u_max, u_max), v.copy(), z.copy(), STATUS_HOLD, False,
                                 event.code, 0, z_plan[k:], v_plan[k:], (event,), self.tube_hash)
        self.counters["safe_hold"] += 1
        if x is not None and self.design is not None:
            x_hold = np.r_[x[:3], 0.0, 0.0, 0.0]  # stop where we are
            u = np.clip(self.design.K @ (x - x_hold), -u_max, u_max)
            z = x_hold
        else:
            u, z = np.zeros(3), np.full(6, np.nan)
        ev = (event, MpcEvent(t_ns, "safe_hold_request", "no feasible plan to hold"))
        return ControlOutput(t_ns, u, np.zeros(3), z, STATUS_SAFE_HOLD, True, event.code, 0, None, None, ev,
                             self.tube_hash)


def _as_array(a, shape) -> np.ndarray | None:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        return None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        return None
    return arr
