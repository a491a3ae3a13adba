"""BOUND phase of the pipeline: the ground reply, its absence, an infeasible tube (declared responses)."""

from __future__ import annotations

import numpy as np
import pytest

from flight.config import FlightConfig
from flight.executive.coordinator import State, Transition
from flight.executive.executive import FlightExecutive
from flight.pipeline.bound_client import BoundReply


class _Plan:
    t_start_ns = 200_000_000_000
    dt_s = 0.2
    t_s = np.arange(11) * 0.2
    x_ref_T = np.column_stack([np.linspace(1.5, 0.55, 11), np.zeros((11, 5))])


def _in_bound(fallback=(0.01, 0.01, 0.01, 0.003, 0.003, 0.003)):
    cfg = FlightConfig()
    cfg.pipeline.enabled = True
    cfg.pipeline.bound.fallback_w_max = tuple(fallback)
    ex = FlightExecutive(cfg)
    c = ex.coord
    c.state, c.entered_ns = State.BOUND, 100_000_000_000
    c.history.append(Transition(c.entered_ns, State.PLAN, "PLAN_READY", State.BOUND, "test"))
    p = ex.pipe
    p._state_seen = State.BOUND
    p.plan = _Plan()
    p._query = type("Q", (), {"request_id": 1})()
    return ex, p


def _codes(ex):
    return [e.code for e in ex._events]


def test_ground_bound_designs_the_tube_and_waits_for_the_start():
    ex, p = _in_bound()
    p.bound_reply(BoundReply(1, True, "", {3.0: np.array([0.005] * 3 + [0.001] * 3)}, "cd" * 32, 1000, 0.2))
    p.coordinate(101_000_000_000, True)
    assert ex.coord.state == State.WAIT_FOR_START and ex.coord.t_start_ns == _Plan.t_start_ns
    ready = [e for e in ex._events if e.code == "BOUND_READY"][0]
    assert ready.data["ucbound_hash"] == "cd" * 32 and len(ready.data["tube_hash"]) == 64
    assert p.approach.mpc.design is not None


def test_a_reply_for_another_request_is_ignored():
    ex, p = _in_bound()
    p.bound_reply(BoundReply(2, True, "", {3.0: np.zeros(6)}, "x"))
    p.coordinate(101_000_000_000, True)
    assert ex.coord.state == State.BOUND


@pytest.mark.parametrize("sigmas", [(3.0,), (3.0, 2.0, 1.0)])
def test_infeasible_at_every_level_reobserves(sigmas):
    ex, p = _in_bound()
    p.bound_reply(BoundReply(1, True, "", {s: np.array([0.5] * 3 + [0.1] * 3) * s for s in sigmas}, "ab" * 32))
    p.coordinate(101_000_000_000, True)
    assert ex.coord.state == State.OBSERVE and "TUBE_INFEASIBLE" in _codes(ex)


def test_lower_sigma_is_the_declared_response():
    ex, p = _in_bound()
    table = {3.0: np.array([0.5] * 3 + [0.1] * 3), 2.0: np.array([0.005] * 3 + [0.001] * 3)}
    p.bound_reply(BoundReply(1, True, "", table, "ab" * 32))
    p.coordinate(101_000_000_000, True)
    ready = [e for e in ex._events if e.code == "BOUND_READY"][0]
    assert ex.coord.state == State.WAIT_FOR_START and ready.data["action"] == "shrink_sigma"


def test_no_reply_uses_the_configured_fallback_or_reobserves():
    ex, p = _in_bound()
    p.bound_reply(BoundReply(1, False, "no reply from ground/ucbound (timeout)"))
    p.coordinate(101_000_000_000, True)
    assert ex.coord.state == State.WAIT_FOR_START and "BOUND_FALLBACK" in _codes(ex)
    ex, p = _in_bound(fallback=())
    p.bound_reply(BoundReply(1, False, "no reply"))
    p.coordinate(101_000_000_000, True)
    assert ex.coord.state == State.OBSERVE and "BOUND_FAILED" in _codes(ex)


def test_start_time_passed_while_bounding_reobserves():
    ex, p = _in_bound()
    p.bound_reply(BoundReply(1, True, "", {3.0: np.array([0.005] * 3 + [0.001] * 3)}, "cd" * 32))
    p.coordinate(_Plan.t_start_ns + 1, True)
    assert ex.coord.state == State.OBSERVE and "BOUND_LATE" in _codes(ex)


def test_characterized_waits_for_the_tumble_filter_to_converge():
    from flight.estimation.slam import TargetEstimate

    cfg = FlightConfig()
    cfg.pipeline.enabled = True
    cfg.pipeline.model_refinement = True
    cfg.pipeline.tumble_filter = True
    cfg.pipeline.characterize_min_updates = 20
    ex = FlightExecutive(cfg)
    c, p = ex.coord, ex.pipe
    c.state, c.entered_ns = State.CHARACTERIZE, 60_000_000_000
    c.history.append(Transition(c.entered_ns, State.OBSERVE, "OBSERVE_DONE", State.CHARACTERIZE, "test"))
    p._state_seen = State.CHARACTERIZE
    est = TargetEstimate(61_000_000_000, "T", np.array([0.0, 0.0, 0.0, 1.0]), np.radians([0.0, 3.53, 3.53]),
                         np.array([0.0, -0.75, 0.0]), np.eye(3) * 1e-4, np.eye(3) * 1e-6, R_GP=np.eye(3),
                         axes_found=True)  # fmt: skip
    p._effective_estimate = lambda: est
    p.est_view.filter_updates = 19  # as a slam run leaves it
    p.coordinate(61_000_000_000, True)
    assert c.state == State.CHARACTERIZE and "TARGET_CHARACTERIZED" not in _codes(ex)
    p.est_view.filter_updates = 20
    p.coordinate(61_100_000_000, True)
    assert c.state == State.PLAN and "TARGET_CHARACTERIZED" in _codes(ex)


def test_deterministic_timing_bounds_the_planner_by_iterations_not_host_time():
    from flight.config import flight_config_from_scenario
    from flight.pipeline.planning_task import UNLIMITED_S, PlanningTask

    cfg = flight_config_from_scenario({"timing": {"mode": "deterministic"}})
    assert PlanningTask(cfg.planner, np.eye(3), host_time_limit=False).cfg.max_time_s == UNLIMITED_S
    assert PlanningTask(cfg.planner, np.eye(3)).cfg.max_time_s == cfg.planner.max_time_s < UNLIMITED_S


class _HoldPlan:
    """60 s holding 1 m along T y (the nominal box's half-widths are 1.17, 1.47, 0.47 m)."""

    t_estimate_ns = 150_000_000_000
    t_start_ns = 200_000_000_000
    dt_s = 0.2
    t_s = np.arange(301) * 0.2
    x_ref_T = np.tile([0.0, 1.0, 0.0, 0.0, 0.0, 0.0], (301, 1))
    p_WT = np.zeros(3)


class _OverPlan(_HoldPlan):
    """Holding 0.45 m above a Target whose centre is 0.2 m up: 0.65 m is beyond the box's 0.47 m, and
    clipped there the Chaser sphere (0.2 m) would be 9 cm into the antenna (its top 0.16 m above the CoM)."""

    x_ref_T = np.tile([0.0, 0.0, 0.45, 0.0, 0.0, 0.0], (301, 1))
    p_WT = np.array([0.0, 0.0, 0.2])


def _estimate(q_WT, t_ns=190_000_000_000):
    return type("E", (), {"t_ns": t_ns, "q_WT": np.asarray(q_WT, float), "w_T": np.zeros(3), "p_WT": np.zeros(3)})


def _waiting(monkeypatch, est, plan=_HoldPlan):
    ex, p = _in_bound()
    c = ex.coord
    c.state, c.t_start_ns = State.WAIT_FOR_START, plan.t_start_ns
    p._state_seen = State.WAIT_FOR_START
    p.plan = plan()
    monkeypatch.setattr(p, "_effective_estimate", lambda: est)
    return ex, p


def test_the_clip_check_measures_the_box_excess_and_the_clipped_paths_clearance(monkeypatch):
    from scipy.spatial.transform import Rotation

    _, p = _waiting(monkeypatch, None)
    hi_z = 0.5 - p.ex.cfg.mpc.mpc.nominal_wall_margin_m
    assert p.plan_clip_check(_estimate([0.0, 0.0, 0.0, 1.0])) == (0.0, float("inf"))  # 1 m along W y: inside
    tilt = Rotation.from_rotvec(np.radians([40.0, 0.0, 0.0])).as_quat()  # T y tilted 40 deg up: z = 0.643 m
    excess, clearance = p.plan_clip_check(_estimate(tilt))
    assert abs(excess - (np.sin(np.radians(40.0)) - hi_z)) < 1e-9
    assert 0.3 < clearance < 1.0  # clipped 0.17 m down, still far from the Target
    _, p = _waiting(monkeypatch, None, _OverPlan)
    excess, clearance = p.plan_clip_check(_estimate([0.0, 0.0, 0.0, 1.0]))
    assert abs(excess - (0.65 - hi_z)) < 1e-9
    assert abs(clearance - ((hi_z - 0.2) - 0.16 - 0.2)) < 1e-9  # into the antenna's top face


def test_a_plan_that_would_be_clipped_into_the_target_is_made_again(monkeypatch):
    ex, p = _waiting(monkeypatch, _estimate([0.0, 0.0, 0.0, 1.0]), _OverPlan)
    p.coordinate(180_000_000_000, True)  # before the check time (start - 10 s)
    assert ex.coord.state == State.WAIT_FOR_START and "PLAN_STALE" not in _codes(ex)
    p.coordinate(190_000_000_000, True)
    assert ex.coord.state == State.PLAN and "PLAN_STALE" in _codes(ex)
    assert p.plan is None and p._plan_req_ns is None and p._replans == 1
    p.coordinate(190_100_000_000, True)  # the PLAN phase asks the planner again
    assert "PLAN_REQUESTED" in _codes(ex)


def test_a_plan_clipped_far_from_the_target_starts_and_one_stale_after_its_re_plans_reobserves(monkeypatch):
    from scipy.spatial.transform import Rotation

    tilt = Rotation.from_rotvec(np.radians([40.0, 0.0, 0.0])).as_quat()
    ex, p = _waiting(monkeypatch, _estimate(tilt))
    p.coordinate(190_000_000_000, True)
    p.coordinate(200_000_000_000, True)
    assert ex.coord.state == State.WAIT_FOR_START and "PLAN_STALE" not in _codes(ex) and "PLAN_CHECKED" in _codes(ex)
    ex, p = _waiting(monkeypatch, _estimate([0.0, 0.0, 0.0, 1.0]), _OverPlan)
    p._replans = ex.cfg.pipeline.max_replans
    p.coordinate(190_000_000_000, True)  # still stale after the re-plans: re-observe rather than start
    assert ex.coord.state == State.OBSERVE and "PLAN_FAILED" in _codes(ex)


def test_a_plan_clipped_by_more_than_the_box_limit_is_made_again_wherever_it_is_clipped(monkeypatch):
    ex, p = _waiting(monkeypatch, _estimate([0.0, 0.0, 0.0, 1.0]))
    monkeypatch.setattr(p, "plan_clip_check", lambda est: (0.73, 0.22))  # far from the Target, far off the box
    p.coordinate(190_000_000_000, True)
    stale = [e for e in ex._events if e.code == "PLAN_STALE"]
    assert ex.coord.state == State.PLAN and stale and "leaves the nominal box by 0.730 m" in stale[0].reason


def _refusal(ex):
    return [e for e in ex._events if e.code == "MISSION_REFUSED"]


def test_the_second_infeasible_tube_refuses_the_mission_and_the_process_may_end():
    """A phase that fails again for the same reason does not re-observe forever: MISSION_REFUSED with
    its reason, SAFE_HOLD, and the mission ends after the hold (the flight process then exits)."""
    infeasible = {3.0: np.array([0.5] * 3 + [0.1] * 3)}
    ex, p = _in_bound()
    p.bound_reply(BoundReply(1, True, "", infeasible, "ab" * 32))
    p.coordinate(101_000_000_000, True)
    assert ex.coord.state == State.OBSERVE and not _refusal(ex) and "1 of 2" in ex.coord.history[-1].reason
    ex.coord.state = State.BOUND  # the next attempt reaches BOUND again
    p._state_seen, p.plan, p._query, p._reply = State.BOUND, _Plan(), type("Q", (), {"request_id": 1})(), None
    p.bound_reply(BoundReply(1, True, "", infeasible, "ab" * 32))
    t = 150_000_000_000
    ex._t_ns = t
    p.coordinate(t, True)
    (r,) = _refusal(ex)
    assert r.data["reason"] == "beyond_authority" and r.data["failures"] == "2"
    assert ex.coord.state == State.SAFE_HOLD and "mission refused (beyond_authority)" in ex.coord.fault
    assert not ex.mission_ended
    ex._t_ns = t + int(ex.cfg.pipeline.mated_hold_s * 1e9) + 1
    assert ex.mission_ended and not ex.mission_complete


def test_a_target_that_cannot_be_characterised_is_refused_with_why():
    cfg = FlightConfig()
    cfg.pipeline.enabled = True
    cfg.pipeline.characterize_timeout_s = 10.0
    ex = FlightExecutive(cfg)
    c, p = ex.coord, ex.pipe
    for attempt in (1, 2):
        c.state, c.entered_ns = State.CHARACTERIZE, attempt * 100_000_000_000
        p._state_seen = State.CHARACTERIZE
        p.coordinate(c.entered_ns + 11_000_000_000, True)  # 11 s later, no estimate in T
    (r,) = _refusal(ex)
    assert r.data["reason"] == "cannot_characterise" and "principal axes not found" in r.reason
    assert c.state == State.SAFE_HOLD


def test_refusal_can_be_turned_off():
    cfg = FlightConfig()
    cfg.pipeline.enabled = True
    cfg.pipeline.characterize_timeout_s = 10.0
    cfg.pipeline.refuse_after_failures = 0
    ex = FlightExecutive(cfg)
    c, p = ex.coord, ex.pipe
    for attempt in range(1, 5):
        c.state, c.entered_ns = State.CHARACTERIZE, attempt * 100_000_000_000
        p._state_seen = State.CHARACTERIZE
        p.coordinate(c.entered_ns + 11_000_000_000, True)
        assert c.state == State.OBSERVE
    assert not _refusal(ex)
