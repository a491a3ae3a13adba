"""`rdv replay --run`: the comparison of re-run outputs with recorded ones (the end-to-end
re-run of a real session is in tests/integration/test_case_study.py)."""

from __future__ import annotations

import math

import pytest

from interfaces import msgs
from replay.rerun import RerunResult, compare, run_component


def estimate(t_ns: int, angle_rad: float = 0.0, p_x: float = 1.0) -> msgs.TargetEstimate:
    m = msgs.TargetEstimate(axes_found=True)
    m.q_WT.z, m.q_WT.w = math.sin(angle_rad / 2), math.cos(angle_rad / 2)
    m.w_T.y = 0.05
    m.p_WT.x = p_x
    m.header.t_sample_ns = t_ns
    m.header.seq = 7  # headers differ between a recording and a re-run: not compared
    return m


def test_identical_estimates_count_as_reproduced():
    r = RerunResult("estimation", recorded=2)
    for t in (1_000, 2_000):
        rec, new = estimate(t), estimate(t)
        new.header.seq = 99
        compare(r, rec, new)
    assert r.compared == r.identical == 2 and r.reproduced and r.first_difference_t_s is None
    assert r.max_att_diff_deg == 0.0 and r.max_pos_diff_m == 0.0


def test_a_difference_is_found_measured_and_dated():
    r = RerunResult("estimation", recorded=3)
    compare(r, estimate(1_000_000_000), estimate(1_000_000_000))
    compare(r, estimate(2_000_000_000), estimate(2_000_000_000, angle_rad=math.radians(0.5), p_x=1.002))
    compare(r, estimate(3_000_000_000), estimate(3_000_000_000))
    assert r.compared == 3 and r.identical == 2 and not r.reproduced
    assert r.first_difference_t_s == pytest.approx(2.0)
    assert r.max_att_diff_deg == pytest.approx(0.5, abs=1e-6) and r.max_pos_diff_m == pytest.approx(0.002)


def test_fewer_outputs_than_recorded_is_not_a_reproduction():
    r = RerunResult("estimation", recorded=2)
    compare(r, estimate(1_000), estimate(1_000))
    assert r.identical == r.compared == 1 and not r.reproduced


def test_an_unknown_component_is_named(tmp_path):
    with pytest.raises(ValueError, match="unknown component 'planner'.*estimation"):
        run_component("planner", tmp_path / "s.mcap")
