"""The pipeline phases as the executive's tasks run them (paper 4.4): CHARACTERIZE .. MATED.

`MissionPipeline` owns the four adapters (estimation, planning, approach; the bound query is
data handed to the process) and is called from the executive's tasks:
  slam task (MLP 1 Hz)      `task_slam`: SLAM keyframe -> TargetInfo (+ the full estimate);
  planner task (MLP, on demand) `task_planner`: the plan from the characterised estimate;
                            both return a scheduler `Offload` (inputs taken at release, the
                            computation, its results applied on the main thread), so that in
                            realtime they compute on the MLP host thread, off the LLP loop;
  coordinator task (10 Hz)  `coordinate`: raises the phase events from the task outputs that
                            have taken effect (CHARACTERIZED, PLAN_READY/FAILED, BOUND_READY/
                            INFEASIBLE; PLAN_STALE/FAILED from the start check), designs the
                            tube from the ground reply, ends MATED;
  tracker task (LLP 5 Hz)   `track`: tube MPC on the re-rotated plan (APPROACH and MATED).
I/O stays in the process: `take_bound_query()` hands it the ground query, `bound_reply()`
gives the executive the answer (in lockstep the process blocks the tick while ground
computes, so sim time pauses and the run stays deterministic).
Nothing raises: failures take the coordinator's declared transitions, with an event.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from flight.control.reference import rerotate
from flight.control.tube import tighten_with_response
from flight.executive.coordinator import Ev, Mode, State
from flight.models.tumble import propagate, quat_to_matrix
from flight.pipeline.approach_task import ApproachTask
from flight.pipeline.bound_client import BoundQuery, BoundReply, make_query
from flight.pipeline.estimation_task import EstimationTask
from flight.pipeline.planning_task import PlanningTask
from flight.planning.geometry import sphere_sdf
from flight.target_model import load_target_model
from interfaces.timebase import LLP_TICK_NS, s_to_ns

if TYPE_CHECKING:
    from flight.executive.executive import FlightExecutive


CLIP_COUNTS_M = 0.01  # [m] a reference sample moved this much by the nominal box counts as clipped


def _fmt(v) -> str:
    return ",".join(repr(float(x)) for x in np.asarray(v, float).ravel())


def _nav_pose_at(nav_history, t_ns: int):
    """(p_WC, q_WC) of the navigation estimate nearest `t_ns` (None if none within 50 ms)."""
    best = None
    for n in nav_history:
        if n.valid and (best is None or abs(n.t_ns - t_ns) < abs(best.t_ns - t_ns)):
            best = n
    if best is None or abs(best.t_ns - t_ns) > 50_000_000:
        return None
    return best.p_WC, best.q_WC


@dataclass
class _EstView:
    """A copy of the estimator state the coordinator and tracker read, taken after a slam run."""

    filter_updates: int | None  # accepted tumble-filter updates (None: no filter)
    update_cov: tuple[np.ndarray, np.ndarray] | None  # `EstimationTask.update_covariance()`
    turn_log: list[tuple[int, np.ndarray]] = field(default_factory=list)  # `EstimationTask.turn_log`
    labelling_decided: bool = True  # `EstimationTask.x_turn_decided`

    def converged(self, min_updates: int) -> bool:
        """`EstimationTask.converged` on the copy."""
        return self.filter_updates is None or (self.filter_updates >= min_updates and self.labelling_decided)

    def turn_since(self, t_ns: int) -> np.ndarray:
        """`EstimationTask.turn_since` on the copy."""
        F = np.eye(3)
        for t, Fi in self.turn_log:
            if t > t_ns:
                F = F @ Fi
        return F


# Why a mission is refused (event MISSION_REFUSED, data `reason`); replay/evaluate.py reads them.
REFUSAL_REASONS = ("no_feasible_plan", "cannot_characterise", "beyond_authority", "other")


class MlpCompute:
    """The MLP's heavy state and computations: the SLAM estimator and the planner.

    Kept apart from the tasks' release and apply parts so that it can live on an MLP host: in
    this process (lockstep, or a host thread) or in a host process of its own, built there
    from the same config (realtime). Inputs: the samples and snapshots a release took."""

    def __init__(self, cfg, host_clock_s=None):
        pc = cfg.pipeline
        model = load_target_model(cfg.target)
        J_T = model.J_T
        tf = None
        if pc.tumble_filter:
            tf = {"q_w": pc.filter_q_w, "meas_scale": pc.filter_meas_scale, "sigma_p_m": pc.filter_sigma_p_m,
                  "x_turn_llr": pc.filter_x_turn_llr, "estimate_inertia": pc.filter_estimate_inertia,
                  "estimate_com_offset": pc.filter_estimate_com_offset,
                  "coast_max_sigma_deg": pc.filter_coast_max_sigma_deg}
        self.est = EstimationTask(cfg.slam, model, pc.p_WC0, pc.q_WC0, model_refinement=pc.model_refinement,
                                  tumble_filter=tf)  # fmt: skip
        self.planning = PlanningTask(cfg.planner, J_T, pc.lut_path, pc.lut_sha256, pc.plan_lead_s, clock=host_clock_s,
                                     host_time_limit=cfg.timing.mode != "deterministic",
                                     geometry=model.geometry)  # fmt: skip

    def slam(self, t_ns: int, feed, cloud, nav, locs=()):
        """One slam run: IMU samples, localization poses and the newest cloud in, a keyframe when due;
        (output, view)."""
        est = self.est
        for s in feed:
            est.add_imu(*s)
        for s in locs:
            est.add_localization(*s)
        if cloud is not None:
            est.add_cloud(*cloud)
        out = est.step(t_ns, lambda t: _nav_pose_at(nav, t))
        f = est.filter
        return out, _EstView(None if f is None else f.n_updates, est.update_covariance(), list(est.turn_log),
                             est.x_turn_decided)  # fmt: skip

    def plan(self, t_estimate_ns: int, q_WT, w_T, p_WT, p_WC0, J_T=None, p_T_MP=None):
        return self.planning.plan(t_estimate_ns, q_WT, w_T, p_WT, p_WC0, J_T=J_T, p_T_MP=p_T_MP)


class MissionPipeline:
    _slam_pose_t: int | None = None  # sample time of SLAM's last keyframe Chaser pose (nav_source "slam")

    def __init__(self, ex: FlightExecutive, host_clock_s=None):
        self.ex = ex
        cfg = ex.cfg
        pc = self.pcfg = cfg.pipeline
        self.model = ex.target_model
        self.J_T = self.model.J_T
        self.mlp = MlpCompute(cfg, host_clock_s)
        self.est, self.planning = self.mlp.est, self.mlp.planning
        self.approach = ApproachTask(cfg.mpc, self.J_T, cfg.planner.mass_kg, pc.reference_update_gain,
                                     pc.start_fade_s, clock=host_clock_s)  # fmt: skip
        self.p_T_MP = self.model.p_T_MP
        self.imu: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.clouds: list[tuple[int, Any]] = []  # received, not yet one tick old (bounded)
        self.locs: list[tuple[int, np.ndarray, np.ndarray]] = []  # localization poses for SLAM (nav_source "slam")
        self.nav_history: deque = deque(maxlen=128)  # recent nav estimates (2 s at 62.5 Hz)
        self.outputs: list[tuple[str, Any]] = []  # ("target"|"plan"|"tube", data) for the process
        self.complete = False
        self.failures: dict[str, int] = {}  # failed phases of the mission by refusal reason
        self.refused_ns: int | None = None  # when the mission was refused (MISSION_REFUSED)
        self._has_filter = self.est.filter is not None
        # What the main thread's tasks read of the estimator, as of the last slam run applied
        # (in realtime the MLP host thread runs the estimator meanwhile).
        self.est_view = _EstView(None if self.est.filter is None else 0, None, [])
        self._axes_reported = False
        self._applied_est_t: int | None = None
        self._reset_phase()
        ex._event("info", "pipeline", "LUT_LOADED" if self.planning.lut_ok else "LUT_COLD_START",
                  self.planning.lut_status, {"lut_hash": self.planning.lut_hash})  # fmt: skip
        ex._event("info", "pipeline", "NAV_SOURCE", f"Chaser navigation for control: {pc.nav_source}",
                  {"nav_source": pc.nav_source})  # fmt: skip

    def _reset_phase(self) -> None:
        self.char_est = None
        self.plan = None
        self._plan_req_ns: int | None = None
        self._query: BoundQuery | None = None
        self._query_sent = False
        self._reply: BoundReply | None = None
        self._request_id = getattr(self, "_request_id", 0)
        self._state_seen = None
        self._plan_checked = False
        self._replans = 0  # PLAN_STALE re-plans since the characterisation

    # ------------------------------------------------------------------ inputs
    def add_imu(self, t_ns: int, a_C, w_C) -> None:
        self.imu.append((int(t_ns), np.asarray(a_C, float), np.asarray(w_C, float)))

    def add_localization(self, t_ns: int, p_WC, q_WC) -> None:
        self.locs.append((int(t_ns), np.asarray(p_WC, float), np.asarray(q_WC, float)))
        if len(self.locs) > 64:
            del self.locs[:-64]

    def add_cloud(self, t_ns: int, cloud) -> None:
        self.clouds.append((int(t_ns), cloud))
        if len(self.clouds) > 16:
            self.clouds.sort(key=lambda c: c[0])
            del self.clouds[:-16]

    def take_bound_query(self) -> BoundQuery | None:
        """The ground query to send (once), for the process."""
        if self._query is not None and not self._query_sent:
            self._query_sent = True
            return self._query
        return None

    def bound_reply(self, reply: BoundReply) -> None:
        if self._query is not None and reply.request_id == self._query.request_id:
            self._reply = reply

    # ------------------------------------------------------------------- slam
    def task_slam(self, t_ns: int):
        """Release part (main thread): take the samples at least one tick old; the keyframe is
        `Offload.compute` (touches only the estimator), its results `_apply_slam` (main thread)."""
        from flight.executive.scheduler import Offload

        cutoff = t_ns - LLP_TICK_NS
        feed, keep = [], []
        for s in sorted(self.imu, key=lambda x: x[0]):
            (feed if s[0] <= cutoff else keep).append(s)
        self.imu = keep
        ready = sorted((c for c in self.clouds if c[0] <= cutoff), key=lambda c: c[0])
        cloud = ready[-1] if ready else None  # SLAM uses the newest cloud per keyframe
        self.clouds = [c for c in self.clouds if c[0] > cutoff]
        nav = list(self.nav_history)  # the LLP's nav task appends to it meanwhile
        locs = sorted((s for s in self.locs if s[0] <= cutoff), key=lambda s: s[0])
        self.locs = [s for s in self.locs if s[0] > cutoff]

        args = (t_ns, feed, cloud, nav, locs)
        return Offload(lambda: self.mlp.slam(*args), lambda r: self._apply_slam(t_ns, *r), ("slam", args))

    def _apply_slam(self, t_ns: int, out, view: _EstView):
        from flight.executive.executive import TargetInfo

        self.est_view = view
        ex = self.ex
        for e in out.events:
            ex._event("info", "slam", "SLAM", e)
        tgt = out.target
        if out.new_keyframe and tgt is not None:
            self.outputs.append(("target", tgt))
            if tgt.axes_found and not self._axes_reported:
                self._axes_reported = True
                ex._event("info", "slam", "TARGET_AXES_FOUND", "principal axes found: the estimate snaps from G to T",
                          {"q_WT": _fmt(tgt.q_WT), "w_T": _fmt(tgt.w_T), "R_GP": _fmt(tgt.R_GP)})  # fmt: skip
        if self.pcfg.nav_source == "slam" and out.new_keyframe and EstimationTask.chaser_valid(out.chaser):
            # SLAM's keyframe Chaser pose corrects the navigation at its sample time (~1 s ago: the slam
            # run's cost), in SLAM's frame. Not its first: that is SLAM's prior, the start the filter took.
            c = out.chaser
            if self._slam_pose_t is not None:
                nc = ex.cfg.nav
                p, q, cov = self.est.chaser_pose_measurement(c, nc.slam_pos_sigma_floor, nc.slam_att_sigma_floor)
                ex.add_slam_pose(int(c.t_ns), p, q, cov)
            self._slam_pose_t = int(c.t_ns)
        if EstimationTask.usable(tgt):
            return TargetInfo(t_ns, np.asarray(tgt.p_WT, float), np.zeros(3), True, "slam", estimate=tgt)
        return TargetInfo(t_ns, ex.p_WT_prior.copy(), np.zeros(3), True, "prior")

    def _nav_pose_at(self, t_ns: int):
        """(p_WC, q_WC) of the navigation estimate nearest `t_ns` (None if none within 50 ms)."""
        return _nav_pose_at(self.nav_history, t_ns)

    def _J_of(self, est) -> np.ndarray:
        """The inertia `est`'s motion is predicted with: the tumble filter's estimate, else the a-priori one."""
        J = getattr(est, "J_T", None)
        return self.model.J_T if J is None else np.asarray(J, float)

    def _mp_of(self, est) -> np.ndarray:
        """[m] the mating point in T (origin: the CoM) under `est`: the model's, moved by the model origin's
        estimated offset from the CoM (`p_TM`, when the tumble filter estimates it)."""
        p_TM = getattr(est, "p_TM", None)
        return self.model.p_T_MP + (np.zeros(3) if p_TM is None else np.asarray(p_TM, float))

    def _effective_estimate(self):
        info = self.ex.sched.output("slam")
        est = getattr(info, "estimate", None)
        if EstimationTask.usable(est) and est.frame == "T" and est.axes_found:
            return est
        return None

    # ---------------------------------------------------------------- planner
    def task_planner(self, t_ns: int):
        """Release part: the estimate and start point; the plan itself is `Offload.compute`."""
        est = self.char_est
        hold = self.ex.p_hold_W
        nav = self.ex._fresh_nav(t_ns)
        if est is None or (hold is None and nav is None):
            return None
        newest = self._effective_estimate()
        if newest is not None:
            est = newest
        from flight.executive.scheduler import Offload

        p0 = np.array(hold if hold is not None else nav.p_WC, float)
        args = (int(est.t_ns), est.q_WT, est.w_T, est.p_WT, p0, self._J_of(est), self._mp_of(est))
        return Offload(lambda: self.mlp.plan(*args), lambda res: (t_ns, est, res), ("plan", args))

    # ------------------------------------------------------------ coordinator
    def coordinate(self, t_ns: int, healthy: bool) -> None:
        c, ex = self.ex.coord, self.ex
        if c.state != self._state_seen:
            if c.state == State.OBSERVE and self._state_seen is not None:
                self._reset_phase()
            self._state_seen = c.state
        if c.state == State.CHARACTERIZE:
            est = self._effective_estimate()
            if est is not None and self.est_view.converged(self.pcfg.characterize_min_updates):
                self.char_est = est
                sq = np.sqrt(np.diag(est.Sigma_q))
                sw = np.sqrt(np.diag(est.Sigma_w))
                ex._event("info", "pipeline", "TARGET_CHARACTERIZED",
                          f"attitude and rate in T; sigma_q {np.degrees(sq).round(2).tolist()} deg, "
                          f"sigma_w {np.degrees(sw).round(3).tolist()} deg/s",
                          {"q_WT": _fmt(est.q_WT), "w_T": _fmt(est.w_T), "p_WT": _fmt(est.p_WT),
                           "Sigma_q": _fmt(est.Sigma_q), "Sigma_w": _fmt(est.Sigma_w),
                           "J_ratios": _fmt(est.J_ratios if est.J_ratios is not None else [])})  # fmt: skip
                c.handle(t_ns, Ev.CHARACTERIZED, "principal axes found; Target estimate in T", healthy)
            elif t_ns - c.entered_ns > s_to_ns(self.pcfg.characterize_timeout_s):
                self._fail(t_ns, Ev.CHARACTERIZE_FAILED, "cannot_characterise",
                           f"no characterised Target within {self.pcfg.characterize_timeout_s:.0f} s "
                           f"({self._characterise_state()})", healthy)  # fmt: skip
        elif c.state == State.PLAN:
            self._coordinate_plan(t_ns, healthy)
        elif c.state == State.BOUND:
            self._coordinate_bound(t_ns, healthy)
        elif c.state == State.WAIT_FOR_START:
            self._check_plan_before_start(t_ns, healthy)
        elif c.state == State.APPROACH:
            end = self.approach.end_ns()
            if end is not None and t_ns > end + s_to_ns(self.pcfg.mate_wait_s):
                d = self.mate_distance(t_ns)
                c.handle(t_ns, Ev.FAULT, f"mating point not reached {self.pcfg.mate_wait_s} s after the plan end "
                         f"(estimated distance {d if d is None else round(d, 3)} m)", healthy)  # fmt: skip
        elif c.state == State.MATED and not self.complete:
            if t_ns - c.entered_ns >= s_to_ns(self.pcfg.mated_hold_s):
                self.complete = True
                ex._event("info", "pipeline", "MISSION_COMPLETE",
                          f"held the mating point for {self.pcfg.mated_hold_s} s")  # fmt: skip

    def _fail(self, t_ns: int, ev: Ev, kind: str, text: str, healthy: bool) -> None:
        """A failed phase: re-observe (the coordinator's transition for `ev`), or, the
        `refuse_after_failures`-th time of the same kind, refuse the mission: MISSION_REFUSED with the
        reason (`kind` one of REFUSAL_REASONS) and SAFE_HOLD at the standoff, then the flight process ends."""
        c = self.ex.coord
        kind = kind if kind in REFUSAL_REASONS else "other"
        self.failures[kind] = self.failures.get(kind, 0) + 1
        n, limit = self.failures[kind], self.pcfg.refuse_after_failures
        if limit and n >= limit:
            self.refused_ns = t_ns
            self.ex._event("warning", "pipeline", "MISSION_REFUSED", f"{text}; {n} times: mission refused",
                           {"reason": kind, "failures": str(n), "state": c.state.value})  # fmt: skip
            c.handle(t_ns, Ev.FAULT, f"mission refused ({kind}): {text}", healthy)
        else:
            c.handle(t_ns, ev, f"{text}: re-observe ({n} of {limit or 'unlimited'})", healthy)

    def _characterise_state(self) -> str:
        """Why the characterisation has not converged, from the estimator's last state."""
        info = self.ex.sched.output("slam")
        est = getattr(info, "estimate", None)
        v = self.est_view
        parts = [f"principal axes {'found' if est is not None and est.axes_found else 'not found'}"]
        if v.filter_updates is not None:
            parts.append(f"tumble-filter updates {v.filter_updates} of {self.pcfg.characterize_min_updates}")
            parts.append(f"T x labelling {'decided' if v.labelling_decided else 'undecided'}")
        return "; ".join(parts)

    @property
    def ended(self) -> bool:
        """Nothing more to do: MISSION_COMPLETE, or refused and held `mated_hold_s` in SAFE_HOLD."""
        if self.complete:
            return True
        return self.refused_ns is not None and self.ex._t_ns - self.refused_ns >= s_to_ns(self.pcfg.mated_hold_s)

    def _coordinate_plan(self, t_ns: int, healthy: bool) -> None:
        c, ex = self.ex.coord, self.ex
        if self._plan_req_ns is None:
            self._plan_req_ns = t_ns
            ex.sched.request("planner", t_ns)
            ex._event("info", "pipeline", "PLAN_REQUESTED",
                      f"start delays offset by {self.pcfg.plan_lead_s} s; {self.planning.lut_status}")  # fmt: skip
            return
        out = ex.sched.output("planner")
        st = ex.sched.output_sample_time("planner")
        if out is None or st is None or st < self._plan_req_ns:
            budget = ex.cfg.timing.tasks.planner.budget_s
            if t_ns - self._plan_req_ns > s_to_ns(3.0 * budget):
                self._fail(t_ns, Ev.PLAN_FAILED, "no_feasible_plan", f"no plan within {3 * budget:.0f} s", healthy)
            return
        _, est, res = out
        rep = res.report
        data = {"lut_hash": res.plan.lut_hash if res.plan is not None else "", "status": rep.status,
                "solve_time_s": repr(rep.solve_time_s), "cost": repr(rep.cost), "attempts": str(rep.attempts),
                "iterations": str(rep.iterations), "delay_s": repr(rep.delay_s), "warm": str(rep.warm)}  # fmt: skip
        if res.plan is None:
            ex._event("warning", "pipeline", "PLAN_FAILED", f"planner: {rep.status}: {rep.message[:300]}", data)
            self._fail(t_ns, Ev.PLAN_FAILED, "no_feasible_plan", f"planner: {rep.status}", healthy)
            return
        plan = res.plan
        if int(plan.t_start_ns) <= t_ns:
            ex._event("warning", "pipeline", "PLAN_FAILED", "plan start time already passed", data)
            c.handle(t_ns, Ev.PLAN_FAILED, "plan start time already passed", healthy)
            return
        self.plan = plan
        self.J_T = self.approach.J_T = self._J_of(est)  # the inertia the plan's Target motion was made with
        self.p_T_MP = self._mp_of(est)  # and the mating point it ends on
        self.approach.set_plan(plan, est.p_WT, (est.t_ns, est.q_WT, est.w_T))
        self.outputs.append(("plan", plan))
        data["t_start_ns"] = str(plan.t_start_ns)
        ex._event("info", "pipeline", "PLAN_READY",
                  f"start at {plan.t_start_ns / 1e9:.2f} s (delay {rep.delay_s:.1f} s after the estimate), "
                  f"{'warm (LUT)' if rep.warm else 'cold'} start, cost {rep.cost:.4g} N^2 s", data)  # fmt: skip
        self._request_id += 1
        ucov = self._update_cov()
        # With the start fade the reference begins on the Chaser, so the first online update jumps
        # like any other: its initial covariances are the update covariances (else the estimate's).
        S_q, S_w = (ucov if ucov is not None and self.pcfg.start_fade_s > 0 else (est.Sigma_q, est.Sigma_w))
        # No inertia draw on top (bound.inertia_rel_sigma, 0 by default): the measured update innovations are
        # the estimate's one-keyframe prediction errors, which already carry the inertia error's effect, while
        # the filter's moment sigmas keep the unobservable common scale at its prior (5 %): drawn per axis as
        # well, they raised the 3-sigma velocity jump from ~0.5 to ~12 mm/s (replayed on the case-study plan).
        self._query = make_query(self._request_id, plan, est.q_WT, est.w_T, est.t_ns, est.p_WT, S_q, S_w,
                                 self.J_T, self.pcfg.bound, ex.cfg.slam.graph.keyframe_period_s, ex.cfg.seed,
                                 ucov)  # fmt: skip
        uq = self._query.Sigma_q_update
        ex._event(
            "info",
            "pipeline",
            "BOUND_REQUESTED",
            f"ucbound query {self._request_id}: {self.pcfg.bound.n_trials} trials, sigma levels "
            f"{list(self.pcfg.bound.sigma_levels)}, update error "
            + (
                "from the estimate covariance"
                if uq is None
                else f"{np.degrees(np.sqrt(np.diag(uq))).round(3).tolist()} deg (measured innovations)"
            ),
        )
        self._query_sent = False
        self._reply = None
        c.handle(t_ns, Ev.PLAN_READY, f"plan {self._request_id} feasible", healthy)

    def _check_plan_before_start(self, t_ns: int, healthy: bool) -> None:
        """Once per plan, `replan_check_lead_s` before its start: re-plan (PLAN_STALE) when the plan under
        the newest estimate, clipped into the MPC's nominal box as the MPC clips it, comes closer to the
        Target than `replan_min_clearance_m` where it is clipped, or leaves the box by more than
        `replan_max_box_excess_m` (a different path from the one planned); after `max_replans`, re-observe
        (PLAN_FAILED) rather than start an approach that would cut towards the Target."""
        pc, plan = self.pcfg, self.plan
        if self._plan_checked or plan is None or pc.replan_min_clearance_m <= 0:
            return
        if t_ns < int(plan.t_start_ns) - s_to_ns(pc.replan_check_lead_s):
            return
        est = self._effective_estimate()
        if est is None:
            return
        self._plan_checked = True
        check = self.plan_clip_check(est)
        if check is None:
            return
        excess, clearance = check
        data = {"excess_m": repr(excess), "clipped_clearance_m": repr(clearance)}
        if clearance >= pc.replan_min_clearance_m and excess <= pc.replan_max_box_excess_m:
            if excess > 0:
                kept = (f"the plan under the estimate of {est.t_ns / 1e9:.2f} s leaves the nominal box by "
                        f"{excess:.3f} m; clipped, it keeps {clearance:.3f} m from the Target: kept")
                self.ex._event("info", "pipeline", "PLAN_CHECKED", kept, data)
            return
        ex, c = self.ex, self.ex.coord
        if excess > pc.replan_max_box_excess_m:
            why = (f"the plan under the estimate of {est.t_ns / 1e9:.2f} s leaves the nominal box by {excess:.3f} m "
                   f"(limit {pc.replan_max_box_excess_m} m)")
        else:
            why = (f"the plan under the estimate of {est.t_ns / 1e9:.2f} s, clipped into the nominal box (by up to "
                   f"{excess:.3f} m), comes {clearance:.3f} m from the Target (limit {pc.replan_min_clearance_m} m)")
        if self._replans >= pc.max_replans:
            ex._event("warning", "pipeline", "PLAN_FAILED", f"{why} after {self._replans} re-plans: re-observe", data)
            self._fail(t_ns, Ev.PLAN_FAILED, "no_feasible_plan", f"plan stale after {self._replans} re-plans", healthy)
            return
        self._replans += 1
        ex._event("warning", "pipeline", "PLAN_STALE", f"{why}: plan again ({self._replans}/{pc.max_replans})", data)
        if c.handle(t_ns, Ev.PLAN_STALE, why, healthy):
            self.plan, self._plan_req_ns, self._plan_checked = None, None, False
            self._query, self._query_sent, self._reply = None, False, None

    def plan_clip_check(self, est) -> tuple[float, float] | None:
        """The plan re-rotated under `est` (every 1 s) and clipped into the MPC's nominal box: (how far [m]
        it leaves the box, the Chaser sphere's least clearance [m] from the Target over the clipped samples,
        inf when none is clipped by more than CLIP_COUNTS_M). None without a plan or a box, or for an
        estimate newer than the plan's start. Campaign case 3: clipped by up to 7 cm where the plan passes
        3 cm from the Target, the clipped path went 2 cm into it (the Chaser touched the bus); case 4: clipped
        by up to 0.35 m, but 0.38 m or more from the Target there (it mated)."""
        plan, box = self.plan, self.approach.mpc.box
        if plan is None or box is None:
            return None
        q, w = self._in_plan_labelling(est.q_WT, est.w_T)
        every = max(1, int(round(1.0 / float(plan.dt_s))))
        x_T = np.asarray(plan.x_ref_T, float)[::every]
        t_s = (int(plan.t_start_ns) - int(est.t_ns)) * 1e-9 + np.asarray(plan.t_s, float)[::every]
        if t_s[0] < 0:
            return None
        # 1 s RK4 steps: at the campaign's rates (<= 6 deg/s) a step's error is below 1e-7 rad
        qs, ws = propagate(q, w, self.J_T, t_s, max_step_s=1.0)
        p_WT = np.asarray(est.p_WT if self._has_filter else plan.p_WT, float)
        p = rerotate(x_T[:, :3], x_T[:, 3:], qs, ws, p_WT)[:, :3]
        p_clip = np.clip(p, box[0][:3], box[1][:3])
        excess = float(np.max(np.linalg.norm(p_clip - p, axis=1)))
        clipped = np.linalg.norm(p_clip - p, axis=1) > CLIP_COUNTS_M
        if not clipped.any():
            return excess, float("inf")
        n = int(clipped.sum())
        sd, _ = sphere_sdf(self.planning.planner.geom, p_clip[clipped], quat_to_matrix(qs[clipped]),
                           np.broadcast_to(p_WT, (n, 3)))  # fmt: skip
        return excess, float(sd.min())

    def _in_plan_labelling(self, q_WT, w_T):
        """The estimate (q_WT, w_T) in the axis labelling of the plan's estimate (SLAM may relabel since)."""
        q, w = np.asarray(q_WT, float), np.asarray(w_T, float)
        if self.plan is None:
            return q, w
        F = self.est_view.turn_since(int(self.plan.t_estimate_ns))
        if np.allclose(F, np.eye(3)):
            return q, w
        return Rotation.from_matrix(Rotation.from_quat(q).as_matrix() @ F).as_quat(), F @ w

    def _update_cov(self):
        """Error covariance of each applied update: SLAM's (from its innovations), scaled for the
        constant-gain reference filter: with gain a and independent estimate errors of
        covariance S, the applied jump has a^2 S 2/(2 - a), which the ground model (jump = the
        difference of two independent draws, 2 S_u) matches with S_u = a^2 S / (2 - a)."""
        cov = self.est_view.update_cov
        a = self.pcfg.reference_update_gain
        if cov is None or a >= 1.0:
            return cov
        k = a * a / (2.0 - a)
        return cov[0] * k, cov[1] * k

    def _coordinate_bound(self, t_ns: int, healthy: bool) -> None:
        c, ex = self.ex.coord, self.ex
        rep = self._reply
        if rep is None:
            return
        self._reply = None
        bc = self.pcfg.bound
        table, source, h = rep.table, "ground", rep.content_hash
        if not rep.ok:
            if len(bc.fallback_w_max) == 6:
                table, source, h = {float(bc.sigma): np.asarray(bc.fallback_w_max, float)}, "fallback", ""
                ex._event(
                    "warning",
                    "pipeline",
                    "BOUND_FALLBACK",
                    f"{rep.error}: using the configured conservative w_max",
                    {"w_max": _fmt(bc.fallback_w_max)},
                )
            else:
                ex._event("error", "pipeline", "BOUND_FAILED", rep.error)
                self._fail(t_ns, Ev.BOUND_INFEASIBLE, "beyond_authority", f"no bound: {rep.error}", healthy)
                return
        sigma = float(bc.sigma) if float(bc.sigma) in table else max(s for s in table if np.isfinite(s))
        r = tighten_with_response(ex.cfg.mpc.tube, table, sigma)
        data = {"ucbound_hash": h, "bound_source": source, "tube_hash": r.tube_hash, "sigma": repr(r.sigma),
                "action": r.action, "w_max": _fmt(r.w_max), "margin": repr(r.margin), "R_diag": _fmt(r.R_diag),
                "n_trials": str(rep.n_trials), "compute_s": repr(rep.compute_s)}  # fmt: skip
        if not r.feasible or not self.approach.set_tube(r, h):
            ex._event("error", "pipeline", "TUBE_INFEASIBLE", r.reason, data)
            self._fail(t_ns, Ev.BOUND_INFEASIBLE, "beyond_authority", f"tube: {r.reason}", healthy)
            return
        if self.plan is None or int(self.plan.t_start_ns) <= t_ns:
            ex._event("warning", "pipeline", "BOUND_LATE", "plan start time passed while bounding", data)
            c.handle(t_ns, Ev.BOUND_INFEASIBLE, "plan start time passed while bounding", healthy)
            return
        c.set_start_time(int(self.plan.t_start_ns))
        ex._event(
            "info",
            "pipeline",
            "BOUND_READY",
            f"tube at sigma {r.sigma} ({r.action}), margin {r.margin:.3g}, ancillary R {r.R_diag[0]:g}; "
            f"bound from {source}",
            data,
        )
        c.handle(t_ns, Ev.BOUND_READY, f"tube designed at sigma {r.sigma}", healthy)

    def mate_distance(self, t_ns: int) -> float | None:
        """[m] estimated Chaser distance to the MP, once the plan's time is over (else None)."""
        m = self.mate_error(t_ns)
        return None if m is None else m[0]

    def mate_error(self, t_ns: int) -> tuple[float, float] | None:
        """([m], [m/s]) estimated Chaser distance to the MP and speed relative to it, once the plan's time is
        over (else None)."""
        end = self.approach.end_ns()
        nav = self.ex._fresh_nav(t_ns)
        if end is None or t_ns < end or nav is None:
            return None
        x = self.approach.mp_state_W(t_ns, self.p_T_MP)
        if x is None:
            return None
        return float(np.linalg.norm(nav.p_WC - x[:3])), float(np.linalg.norm(nav.v_WC - x[3:]))

    # ----------------------------------------------------------------- tracker
    def track(self, t_ns: int, nav, mode: Mode):
        from flight.executive.executive import ForceCommand

        info = self.ex.sched.output("slam")
        est = getattr(info, "estimate", None)
        # Only estimates with a fresh ToF registration (health valid) move the reference: near the
        # MP the Target leaves the HazCam's range gate and SLAM's degraded output is a prediction.
        if est is not None and est.frame == "T" and est.health == "valid" and est.t_ns != self._applied_est_t:
            self._applied_est_t = est.t_ns
            # with the tumble filter the CoM estimate is the mean of many keyframes: it moves the reference too
            p_WT = est.p_WT if self._has_filter else None
            q, w = self._in_plan_labelling(est.q_WT, est.w_T)  # the plan is in the labelling of its estimate
            self.approach.update_estimate(int(est.t_ns), q, w, p_WT)
        F, sample, events = self.approach.step(t_ns, nav.p_WC, nav.v_WC, nav.q_WC)
        for code, detail in events:
            self.ex._event("warning", "tube_mpc", code.upper(), detail)
        if sample is None:
            return None
        self.outputs.append(("tube", sample))
        if not sample.feasible:
            self.ex.inject_event(Ev.FAULT, f"tube MPC: {sample.status}")
        return ForceCommand(t_ns, F, mode, sample.x_ref_W[:3].copy(), sample.status != "ok")
