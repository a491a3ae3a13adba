"""Lockstep with the MLP host process (`FlightExecutive(mlp_process=True)`): slam computes in its own
process while the LLP ticks, joined at the tick its result takes effect; closed loop with the plant."""

from __future__ import annotations

import numpy as np

from tests.flight.test_process import by_name, pipeline_loop


def _slam_outputs(ex_events):
    return [(e.t_ns, e.code, e.reason) for e in ex_events if e.code in ("SLAM", "TARGET_AXES_FOUND")]


def test_lockstep_host_process_runs_are_identical_and_keep_the_inline_estimates():
    """Two runs with the host process give the same commands, events and outputs to the byte; against
    the inline run the slam results are the same and only take effect (events) later, at their charged
    finish instead of at release, while every LLP command stays within the same loop."""
    ex1, d1, ev1, _ = pipeline_loop(7.0, mlp_process=True)
    ex2, d2, ev2, _ = pipeline_loop(7.0, mlp_process=True)
    ex0, _, ev0, _ = pipeline_loop(7.0)
    assert d1 == d2
    slam = by_name(ex1)["slam"]
    assert slam.offloaded == 7 and slam.exceptions == 0 and slam.host_late == 0
    assert ex1.sched.output("slam").source == "slam"
    # the same estimates as inline, each taking effect at the same tick
    t0 = ex0.sched.output("slam")
    t1 = ex1.sched.output("slam")
    assert ex1.sched.output_time("slam") == ex0.sched.output_time("slam")
    assert np.array_equal(t0.p_WT, t1.p_WT) and t0.estimate.t_ns == t1.estimate.t_ns
    # slam events: the same texts, each at its effect tick (inline: at its release)
    inline, joined = _slam_outputs(ev0), _slam_outputs(ev1)
    assert [r for _, _, r in inline] == [r for _, _, r in joined] and inline
    assert all(tj > ti for (ti, _, _), (tj, _, _) in zip(inline, joined, strict=True))
