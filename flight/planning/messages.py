"""Plan <-> `rdv.v1.MotionPlan` conversion, for the process wiring (components never see messages).

Row-major packing: `x_ref_T`, `x_ref_W` hold n_steps rows of [p (3), v (3)], `u_ref_W` rows of
F (3), `q_WC_ref` rows of [x, y, z, w]; sample k is at t_start_ns + k dt_s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flight.planning.planner import Plan, SolverReport
from interfaces import convert, msgs


def report_to_msg(rep: SolverReport) -> msgs.SolverReport:
    return msgs.SolverReport(
        solver=rep.solver,
        status=rep.status,
        feasible=bool(rep.feasible),
        iterations=int(rep.iterations),
        solve_time_s=float(rep.solve_time_s),
        cost=float(rep.cost),
        max_violation=float(rep.max_violation),
        message=rep.message,
    )


def plan_to_msg(plan: Plan, plan_id: int) -> msgs.MotionPlan:
    """The wire form of a plan (the header is filled by the publisher)."""
    m = msgs.MotionPlan(
        plan_id=int(plan_id),
        t_start_ns=int(plan.t_start_ns),
        dt_s=float(plan.dt_s),
        n_steps=len(plan.t_s),
        lut_hash=plan.lut_hash,
        t_estimate_ns=int(plan.t_estimate_ns),
    )
    m.x_ref_T.extend(np.asarray(plan.x_ref_T, dtype=float).ravel().tolist())
    m.x_ref_W.extend(np.asarray(plan.x_ref_W, dtype=float).ravel().tolist())
    m.u_ref_W.extend(np.asarray(plan.u_ref_W, dtype=float).ravel().tolist())
    m.q_WC_ref.extend(np.asarray(plan.q_WC_ref, dtype=float).ravel().tolist())
    m.report.CopyFrom(report_to_msg(plan.report))
    convert.set_quat(m.q_WT0, plan.q_WT0)
    convert.set_vec3(m.w_T0, plan.w_T0)
    convert.set_vec3(m.p_WT, plan.p_WT)
    return m


@dataclass
class PlanReference:
    """What a consumer (tube MPC, attitude control) needs from a received plan."""

    plan_id: int
    t_start_ns: int
    dt_s: float
    x_ref_T: np.ndarray  # (K, 6)
    x_ref_W: np.ndarray  # (K, 6)
    u_ref_W: np.ndarray  # (K, 3)
    q_WC_ref: np.ndarray  # (K, 4)
    lut_hash: str
    feasible: bool
    q_WT0: np.ndarray
    w_T0: np.ndarray
    p_WT: np.ndarray
    t_estimate_ns: int


def plan_from_msg(m: msgs.MotionPlan) -> PlanReference:
    """Decode a MotionPlan; raises `msgs.DecodeError` when array lengths disagree with n_steps."""
    n = int(m.n_steps)
    x_T = convert.rows(m.x_ref_T, 6)
    x_W = convert.rows(m.x_ref_W, 6)
    u_W = convert.rows(m.u_ref_W, 3)
    q_C = convert.rows(m.q_WC_ref, 4)
    for name, a in (("x_ref_T", x_T), ("x_ref_W", x_W), ("u_ref_W", u_W), ("q_WC_ref", q_C)):
        if len(a) != n:
            raise msgs.DecodeError(f"MotionPlan.{name} has {len(a)} rows, n_steps = {n}")
    if not m.dt_s > 0:
        raise msgs.DecodeError(f"MotionPlan.dt_s = {m.dt_s} must be > 0")
    return PlanReference(
        int(m.plan_id),
        int(m.t_start_ns),
        float(m.dt_s),
        x_T,
        x_W,
        u_W,
        q_C,
        m.lut_hash,
        bool(m.report.feasible),
        convert.npq(m.q_WT0),
        convert.np3(m.w_T0),
        convert.np3(m.p_WT),
        int(m.t_estimate_ns),
    )
