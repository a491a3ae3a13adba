"""Approach task: the start offset is faded out smoothly (closed form), as a reference with its feed-forward."""

from __future__ import annotations

import numpy as np

from flight.config import FlightConfig
from flight.pipeline.approach_task import ApproachTask
from flight.target_model import J_ENVISAT_T


class _Plan:
    t_start_ns = 100_000_000_000
    dt_s = 0.2


def _task(fade_s=20.0):
    cfg = FlightConfig()
    a = ApproachTask(cfg.mpc, np.reshape(J_ENVISAT_T, (3, 3)), 9.58, 1.0, fade_s)
    a.plan = _Plan()
    return a


def test_the_start_offset_is_faded_out_with_a_consistent_velocity_and_feed_forward():
    a = _task()
    N = 10
    x_ref = np.zeros((N + 1, 6))
    x_ref[:, 0] = np.linspace(0.0, 0.01, N + 1)  # some reference motion
    x_ref[:, 3] = 0.01 / (N * 0.2)
    x = np.r_[0.03, -0.04, 0.0, 0.0, 0.02, 0.0]  # the Chaser, 5 cm off the reference's first point, moving
    t0 = _Plan.t_start_ns
    xr, ur = a._faded(t0, x, x_ref)
    np.testing.assert_allclose(xr[0], x, atol=1e-12)  # starts on the Chaser's position and velocity
    np.testing.assert_allclose(ur, 9.58 * np.diff(xr[:, 3:], axis=0) / 0.2, atol=1e-12)
    # half way: s = 1/2, ds/dt = -1.5 / T (smoothstep), g = T/8, dg/dt = -1/4; after the fade: the reference itself
    tau, T = 0.5, 20.0
    xr, _ = a._faded(t0 + int(10e9), x, x_ref)
    d0, e0 = x[:3] - x_ref[0, :3], x[3:] - x_ref[0, 3:]
    np.testing.assert_allclose(xr[0, :3] - x_ref[0, :3], 0.5 * d0 + T / 8 * e0, atol=1e-12)
    np.testing.assert_allclose(xr[0, 3:] - x_ref[0, 3:], (-6 * tau + 6 * tau**2) / T * d0 - 0.25 * e0, atol=1e-12)
    xr, _ = a._faded(t0 + int(20e9), x, x_ref)
    np.testing.assert_allclose(xr, x_ref, atol=1e-15)


def test_a_velocity_offset_at_the_start_is_faded_without_a_jump():
    """Campaign case 13: under the newest estimate the plan's first point moved at 0.125 m/s in W while
    the Chaser held still; the reference now starts at rest and its velocity changes smoothly."""
    a = _task()
    x_ref = np.zeros((2, 6))
    x_ref[:, 3] = -0.125
    x_ref[1, 0] = -0.125 * 0.2
    x = np.zeros(6)
    t0 = _Plan.t_start_ns
    v = [a._faded(t0 + int(k * 0.2e9), x, x_ref + [k * -0.025, 0, 0, 0, 0, 0])[0][0, 3] for k in range(101)]
    assert v[0] == 0.0 and abs(v[-1] + 0.125) < 1e-12
    assert np.max(np.abs(np.diff(v))) <= 4 * 0.125 / 20.0 * 0.2 * 1.001  # at most 4 e0 / T (at the start), no step


def test_no_fade_configured_leaves_the_reference():
    a = _task(0.0)
    assert a.start_fade_s == 0.0 and a._anchor is None


def _ready_task():
    """A task with a trivial plan (hold the MP co-rotating), a tube and an estimate."""
    from flight.control.tube import tighten

    cfg = FlightConfig()
    a = ApproachTask(cfg.mpc, np.reshape(J_ENVISAT_T, (3, 3)), 9.58, 1.0, 0.0)

    class P:
        t_start_ns = 0
        dt_s = 0.2
        t_s = np.arange(301) * 0.2  # the case study's 60 s approach
        x_ref_T = np.tile([0.0, 1.0, 0.0, 0.0, 0.0, 0.0], (301, 1))

    w0 = np.radians([0.0, 3.53, 3.53])
    assert a.set_plan(P(), [0.0, -0.75, 0.0], (0, [0.0, 0.0, 0.0, 1.0], w0))
    assert a.set_tube(tighten(cfg.mpc.tube, [0.005, 0.002, 0.005, 2e-4, 2e-4, 2e-4]), "h")
    return a, w0


def test_update_gate_rejects_a_jump_after_the_first_update_only():
    from scipy.spatial.transform import Rotation

    a, w0 = _ready_task()
    q30 = Rotation.from_rotvec(np.radians([30.0, 0.0, 0.0])).as_quat()
    # the first update after the plan re-anchors however far it is from the plan's prediction
    assert a.update_estimate(1_000_000_000, q30, w0)
    # then a 156 deg jump (campaign case 4) is rejected and reported once per run of rejections
    from flight.models.tumble import propagate

    qs, ws = propagate(q30, w0, a.J_T, np.array([0.0, 1.0, 2.0]))
    flip = (Rotation.from_quat(qs[1]) * Rotation.from_rotvec(np.radians([156.0, 0, 0]))).as_quat()
    assert not a.update_estimate(2_000_000_000, flip, ws[1])
    assert not a.update_estimate(2_500_000_000, flip, ws[1])
    assert a.counters["updates_rejected"] == 2 and a._est[0] == 1_000_000_000
    _, _, events = a.step(2_600_000_000, [0.0, 0.25, 0.0], [0.0, 0.0, 0.0])
    assert [c for c, _ in events].count("reference_update_rejected") == 1
    # a consistent estimate (0.3 deg, 0.05 deg/s off the prediction) is applied
    q_ok = (Rotation.from_quat(qs[2]) * Rotation.from_rotvec(np.radians([0.3, 0, 0]))).as_quat()
    assert a.update_estimate(3_000_000_000, q_ok, ws[2] + np.radians([0.05, 0, 0]))
    assert a._est[0] == 3_000_000_000


def test_force_outside_the_thrust_box_in_C_is_scaled_with_its_direction():
    from flight.pipeline.approach_task import F_C_FRACTION
    from flight.planning.config import F_MAX_C

    a, _ = _ready_task()
    F_W = np.array([0.1, -0.38, 0.03])  # case 13's size; C = W here: 0.38 N along C y (limit 0.216 N)
    out = a._force_in_c_box(F_W, [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.cross(out, F_W), 0.0, atol=1e-12)
    assert abs(abs(out[1]) - F_C_FRACTION * F_MAX_C[1]) < 1e-12 and np.all(np.abs(out) <= np.asarray(F_MAX_C))
    small = np.array([0.05, 0.05, 0.05])
    np.testing.assert_array_equal(a._force_in_c_box(small, [0.0, 0.0, 0.0, 1.0]), small)
    assert a.counters["force_scaled"] == 1


def test_the_gate_reacquires_after_consistent_rejections_and_keeps_rejecting_scattered_ones():
    """Campaign case 15: the applied estimate went 15 deg off and the gate rejected every later (right)
    one. Three rejected estimates in a row that agree with each other are applied; scattered ones are not."""
    from scipy.spatial.transform import Rotation

    from flight.models.tumble import propagate

    a, w0 = _ready_task()
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    assert a.update_estimate(0, q0, w0)
    qs, ws = propagate(q0, w0, a.J_T, np.arange(12.0))

    def off(k, deg):
        return (Rotation.from_quat(qs[k]) * Rotation.from_rotvec(np.radians([deg, 0.0, 0.0]))).as_quat()

    # scattered outliers: 15, -20, 15, -20 deg off the prediction (each 35 deg from the one before): never applied
    for k, deg in zip(range(1, 5), (15.0, -20.0, 15.0, -20.0), strict=True):
        assert not a.update_estimate(int(k * 1e9), off(k, deg), ws[k])
    assert a.counters["reacquired"] == 0 and a._est[0] == 0
    # a consistent 18 deg offset (case 18's jump): rejected twice, applied at the third
    assert not a.update_estimate(int(5e9), off(5, 18.0), ws[5])
    assert not a.update_estimate(int(6e9), off(6, 18.0), ws[6])
    assert a.update_estimate(int(7e9), off(7, 18.0), ws[7])
    assert a.counters["reacquired"] == 1 and a._est[0] == int(7e9)
    _, _, events = a.step(int(7.1e9), [0.0, 0.25, 0.0], [0.0, 0.0, 0.0])
    assert "reference_reacquired" in [c for c, _ in events]
    # then the gate works about the newly applied estimate
    assert a.update_estimate(int(8e9), off(8, 18.3), ws[8])
    assert not a.update_estimate(int(9e9), off(9, 0.0), ws[9])


def _offset_run(a, w0, deg: float, n: int) -> list[bool]:
    """The applied estimate at t = 0, then n estimates 1 s apart, each `deg` about T x off the prediction."""
    from scipy.spatial.transform import Rotation

    from flight.models.tumble import propagate

    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    assert a.update_estimate(0, q0, w0)
    qs, ws = propagate(q0, w0, a.J_T, np.arange(n + 1.0))
    off = Rotation.from_rotvec(np.radians([deg, 0.0, 0.0]))
    return [a.update_estimate(int(k * 1e9), (Rotation.from_quat(qs[k]) * off).as_quat(), ws[k])
            for k in range(1, n + 1)]


def test_reacquisition_off_keeps_the_gate_latched():
    from dataclasses import replace

    a, w0 = _ready_task()
    a.cfg = replace(a.cfg, mpc=replace(a.cfg.mpc, update_reacquire_after=0))
    assert not any(_offset_run(a, w0, 18.0, 9))
    assert a.counters["updates_rejected"] == 9 and a.counters["reacquired"] == 0


def test_no_reacquisition_near_the_plans_end():
    """Campaign case 9 at 7bb678e: 16 s before the plan's end a pose 10 deg off, carried on by a re-initialised
    filter, was re-acquired. From update_reacquire_end_s before the end on, the gate stays latched."""
    from dataclasses import replace

    a, w0 = _ready_task()
    end_s = (a.end_ns() or 0) * 1e-9
    a.cfg = replace(a.cfg, mpc=replace(a.cfg.mpc, update_reacquire_end_s=end_s + 100.0))  # every t is near the end
    assert not any(_offset_run(a, w0, 18.0, 6))
    assert a.counters["reacquired"] == 0
    b, w0 = _ready_task()
    assert any(_offset_run(b, w0, 18.0, 6))  # the same run far from the end is re-acquired
    assert b.counters["reacquired"] == 1


def test_a_reacquisition_fades_the_reference_from_the_chasers_state():
    from scipy.spatial.transform import Rotation

    from flight.models.tumble import propagate

    cfg = FlightConfig()
    a = ApproachTask(cfg.mpc, np.reshape(J_ENVISAT_T, (3, 3)), 9.58, 1.0, 20.0)
    b, w0 = _ready_task()
    a.set_plan(b.plan, [0.0, -0.75, 0.0], (0, [0.0, 0.0, 0.0, 1.0], w0))
    a.set_tube(b.tightening, "h")
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    assert a.update_estimate(0, q0, w0)
    x = np.array([0.01, 0.2, 0.0]), np.zeros(3)
    a.step(0, *x)
    qs, ws = propagate(q0, w0, a.J_T, np.arange(5.0))
    for k in (1, 2, 3):
        a.update_estimate(int(k * 1e9), (Rotation.from_quat(qs[k]) * Rotation.from_rotvec([0.0, 0.0, 0.3])).as_quat(),
                          ws[k])
    assert a.counters["reacquired"] == 1
    _, sample, _ = a.step(int(3e9), *x)
    np.testing.assert_allclose(sample.x_ref_W[:3], x[0], atol=1e-12)  # the reference starts on the Chaser again


def test_a_consistent_relabelling_jump_is_never_reacquired():
    """A 166 deg jump (the axes relabelled; campaign case 4) stays rejected however consistent."""
    a, w0 = _ready_task()
    assert not any(_offset_run(a, w0, 166.0, 7))
    assert a.counters["reacquired"] == 0 and a._est[0] == 0


def test_the_mating_points_state_moves_with_the_turning_target():
    """mp_state_W: the MP's position and its velocity w x r in W (the mission's MATED test compares the
    Chaser's estimated velocity with it): closed form at t = 0, and the position the same as mp_W."""
    a, w0 = _ready_task()
    p_T_MP = np.array([0.0, 0.6, 0.0])
    x = a.mp_state_W(0, p_T_MP)
    np.testing.assert_allclose(x[:3], [0.0, -0.15, 0.0], atol=1e-12)
    np.testing.assert_allclose(x[3:], np.cross(w0, p_T_MP), atol=1e-12)  # q_WT identity at t = 0
    np.testing.assert_allclose(a.mp_W(5_000_000_000, p_T_MP), a.mp_state_W(5_000_000_000, p_T_MP)[:3])
