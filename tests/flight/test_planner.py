"""Planner end to end: final-state condition, independent feasibility, infeasibility reports."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.models.tumble import propagate, quat_to_matrix
from flight.planning.config import PlannerConfig
from flight.planning.geometry import load_geometry, sphere_sdf
from flight.planning.planner import Planner, PlanQuery

J_ENVISAT = np.array([[17023.3, 397.1, -2171.4], [397.1, 124825.7, 344.2], [-2171.4, 344.2, 129112.2]])
W_CASE = np.deg2rad([0.0, 3.53, 3.53])  # [rad/s] case-study tumble
P_WT = np.array([0.0, -0.75, 0.0])  # [m] case-study placement in the JEM (sim_plant/config.py)
P_WC0 = np.array([0.0, 0.75, 0.0])  # [m]


@pytest.fixture(scope="module")
def planner():
    return Planner(PlannerConfig())


def _query(seed=0, **kw):
    q0 = np.array([0, 0, 0, 1.0]) if seed == 0 else Rotation.random(random_state=seed).as_quat()
    w0 = W_CASE if seed == 0 else Rotation.random(random_state=50 + seed).apply(W_CASE)
    args = dict(
        t_estimate_ns=1_000_000_000,
        q_WT0=q0,
        w_T0=w0,
        J_T=J_ENVISAT,
        p_WT=P_WT,
        p_WC0=P_WC0,
    )
    args.update(kw)
    return PlanQuery(**args)


@pytest.fixture(scope="module")
def case_plan(planner):
    res = planner.plan(_query())
    assert res.plan is not None, res.report.message
    return res


def test_final_state_matches_mp(case_plan):
    plan = case_plan.plan
    q = _query()
    t_end = plan.delay_s + plan.t_s[-1]
    qT, wT = propagate(q.q_WT0, q.w_T0, q.J_T, np.array([t_end]), max_step_s=0.01)
    R = quat_to_matrix(qT[0])
    p_T_MP = np.asarray(load_geometry().p_T_MP, float)  # the geometry file's MP
    np.testing.assert_allclose(plan.x_ref_W[-1, :3], P_WT + R @ p_T_MP, atol=1e-5)
    np.testing.assert_allclose(plan.x_ref_W[-1, 3:], R @ np.cross(wT[0], p_T_MP), atol=1e-6)
    # In the body frame the Chaser ends at the MP, at rest relative to T.
    np.testing.assert_allclose(plan.x_ref_T[-1, :3], p_T_MP, atol=1e-5)
    np.testing.assert_allclose(plan.x_ref_T[-1, 3:], 0.0, atol=1e-5)
    np.testing.assert_allclose(plan.x_ref_W[0, :3], q.p_WC0, atol=1e-12)


def test_plan_respects_limits_recomputed_here(planner, case_plan):
    plan, lim = case_plan.plan, planner.lim
    assert case_plan.report.feasible and case_plan.report.max_violation <= planner.cfg.check_tol
    assert np.all(np.abs(plan.x_ref_W[:, 3:]) <= lim.v_lim + 1e-6)
    assert np.all(np.linalg.norm(plan.u_ref_W, axis=1) <= lim.F_lim + 1e-6)
    assert np.all(plan.x_ref_W[:, :3] <= lim.hi_W + 1e-6) and np.all(plan.x_ref_W[:, :3] >= lim.lo_W - 1e-6)
    R = quat_to_matrix(plan.q_WT_ref)
    sd, _ = sphere_sdf(planner.geom, plan.x_ref_W[:, :3], R, np.tile(P_WT, (len(R), 1)))
    assert sd.min() >= -1e-4
    # +x of the Chaser on the Target CoM
    x_C = quat_to_matrix(plan.q_WC_ref)[:, :, 0]
    r = P_WT - plan.x_ref_W[:, :3]
    u = r / np.linalg.norm(r, axis=1, keepdims=True)
    assert np.all(np.sum(x_C * u, axis=1) > 1 - 1e-9)
    assert plan.t_start_ns == 1_000_000_000 + int(round(plan.delay_s * 1e9))


def test_check_catches_a_violating_trajectory(planner, case_plan):
    plan = case_plan.plan
    ctrl = plan.ctrl_W.copy()
    mid = len(ctrl) // 2
    ctrl[mid - 2 : mid + 2] = P_WT  # drag the path through the Target's centre
    viol, _ = planner.check(_query(), plan.delay_s, ctrl, planner.geom.p_T_MP)
    assert viol["collision"] > 0 and not planner.feasible(viol)


def test_random_queries_feasible_or_reported(planner):
    for seed in (3, 4, 5):
        res = planner.plan(_query(seed))
        assert (res.plan is not None) == res.report.feasible
        if res.plan is not None:
            assert all(
                v <= planner.cfg.check_tol
                for k, v in res.report.violations.items()
                if not k.startswith("final")
            )


def test_mp_inside_geometry_is_infeasible(planner):
    res = planner.plan(_query(p_T_MP=np.array([0.1, 0.0, 0.0])))
    assert res.plan is None and res.report.status == "infeasible"
    assert "MP inside the Target geometry" in res.report.message


def test_impossible_time_is_infeasible():
    pl = Planner(PlannerConfig(t_f_s=5.0, m_via=11, start_delays_s=[0.0], plan_dt_s=0.2))
    res = pl.plan(_query())
    assert res.plan is None and "impossible time" in res.report.message


def test_bad_input_rejected(planner):
    res = planner.plan(_query(q_WT0=np.zeros(4)))
    assert res.plan is None and res.report.status == "bad_input" and "q_WT0" in res.report.message
    res = planner.plan(_query(J_T=-J_ENVISAT))
    assert res.report.status == "bad_input" and "positive definite" in res.report.message


def test_plan_message_round_trip(case_plan):
    from flight.planning.messages import plan_from_msg, plan_to_msg
    from interfaces import msgs

    plan = case_plan.plan
    m = msgs.MotionPlan.FromString(plan_to_msg(plan, 7).SerializeToString())
    ref = plan_from_msg(m)
    assert ref.plan_id == 7 and ref.t_start_ns == plan.t_start_ns and ref.feasible
    np.testing.assert_allclose(ref.x_ref_T, plan.x_ref_T)
    np.testing.assert_allclose(ref.u_ref_W, plan.u_ref_W)
    np.testing.assert_allclose(ref.q_WC_ref, plan.q_WC_ref)
    assert m.report.solver == "nlopt_slsqp" and m.report.iterations == plan.report.iterations
    del m.u_ref_W[-1]
    with pytest.raises(msgs.DecodeError):
        plan_from_msg(m)


def test_planner_box_is_the_plants_walls(planner):
    """The plan's position box is the JEM walls the plant checks, less the Chaser sphere and the tightening."""
    from sim_plant.config import WorkspaceConfig

    ws = WorkspaceConfig()
    half = 0.5 * np.asarray(ws.size_m) - planner.geom.chaser_radius_m - planner.cfg.box_tightening_m
    np.testing.assert_allclose(planner.lim.hi_W, np.asarray(ws.center_W_m) + half)
    np.testing.assert_allclose(planner.lim.lo_W, np.asarray(ws.center_W_m) - half)


def test_hold_check_rejects_an_mp_that_swings_into_a_wall(planner):
    """A flat spin about W y carries the MP (0.60 m along T x) round the x-z plane: at 6 deg/s it reaches
    |z| = 0.60 m > the 0.45 m box within the 15 s hold after arrival; at 0.5 deg/s it stays below
    (30-37.5 deg of turn, |z| <= 0.37 m)."""
    J = np.diag([17023.3, 124825.7, 129112.2])
    for rate_deg_s, leaves in ((6.0, True), (0.5, False)):
        q = _query(q_WT0=np.array([0.0, 0.0, 0.0, 1.0]), w_T0=np.deg2rad([0.0, rate_deg_s, 0.0]), J_T=J)
        prep = planner.prepare(q, [0.0])  # arrival at 60 s: a whole turn at 6 deg/s
        why = planner.hold_check(prep, 0.0, planner.geom.p_T_MP)
        assert bool(why) == leaves, why
        if leaves:
            assert "into the hold" in why
