"""Propulsion stand-in: thrust model vs an allocation inverse, timeout, bad commands, dynamics."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq, lsq_linear

from sim_plant.assets import load_astrobee
from sim_plant.propulsion import RPM_TO_RAD_S, PmcCommand, PropulsionModule, ThrustModel

TICK = 16_000_000  # [ns]
FACTS = load_astrobee().propulsion


# ---- an allocation inverse written here from the YAML's description, not from the plant ----
def _fan_dp(module_area: float, omega: float) -> float:
    """Plenum pressure [Pa] from the fan curve, solving area(Cq) = module_area with brentq."""
    f = FACTS
    k = f.impeller_diameter * f.impeller_height

    def g(cq):
        return cq * k / math.sqrt(2 * np.polyval(f.cq2cp_poly, cq)) - module_area

    cq = brentq(g, 0.0, f.max_cq, xtol=1e-15)
    return np.polyval(f.cq2cp_poly, cq) * f.rho * (omega * f.impeller_diameter) ** 2


def allocate(wrench: np.ndarray, speed_rpm: float) -> np.ndarray:
    """Nozzle openings (12,) producing `wrench` = [F_C; tau_C] at steady state."""
    f = FACTS
    dirs = -f.exhaust_C
    B = np.vstack([dirs.T, np.cross(f.p_C, dirs).T])
    # small nonnegative thrusts: a regularised bounded least squares picks the active nozzles,
    # then the exact minimum-norm solution on that set
    lam = 1e-3
    A_aug = np.vstack([B, lam * np.eye(12)])
    sol = lsq_linear(A_aug, np.r_[wrench, np.zeros(12)], bounds=(0.0, np.inf), tol=1e-14)
    active = sol.x > 1e-7
    T = np.zeros(12)
    T[active] = np.linalg.lstsq(B[:, active], wrench, rcond=None)[0]
    assert np.all(T >= -1e-12), "active-set solution went negative"
    T = np.maximum(T, 0.0)
    assert np.linalg.norm(B @ T - wrench) < 1e-9, "wrench not achievable in this test setup"
    omega = speed_rpm * RPM_TO_RAD_S
    area = np.zeros(12)
    for k in (0, 1):
        idx = np.flatnonzero(f.module == k)
        dp = _fan_dp(f.zero_thrust_area[k], omega)
        for _ in range(100):  # fixed point: areas -> module area -> pressure -> areas
            area[idx] = T[idx] / (2 * f.cd[idx] ** 2 * dp)
            dp_new = _fan_dp(f.zero_thrust_area[k] + float(np.sum(f.cd[idx] * area[idx])), omega)
            if abs(dp_new - dp) < 1e-13 * dp:
                break
            dp = dp_new
    cos_t = math.cos(f.min_angle) - area / (f.flap_count * f.width * f.flap_length)
    theta = np.arccos(np.clip(cos_t, -1, 1))
    u = (theta - f.min_angle) / (f.max_angle - f.min_angle)
    assert np.all((u >= 0) & (u <= 1)), "openings out of range"
    return u


def _settle(pm: PropulsionModule, cmd_fn, t0: int, n: int) -> tuple[int, np.ndarray, np.ndarray]:
    t = t0
    F = tau = None
    for _ in range(n):
        pm.submit(cmd_fn(t), t)
        F, tau = pm.step(t, TICK)
        t += TICK
    return t, F, tau


@pytest.mark.parametrize(
    "wrench",
    [
        [0.10, -0.05, 0.08, 0.002, -0.001, 0.003],
        [-0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.12, -0.1, -0.004, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.01],
    ],
)
def test_allocation_inverse_and_plant_thrust_agree(wrench):
    wrench = np.array(wrench)
    u = allocate(wrench, 2500.0)
    pm = PropulsionModule(FACTS, initial_speed_rpm=2500.0)
    _, F, tau = _settle(pm, lambda t: PmcCommand(t, 2500.0, u), 0, 10)
    np.testing.assert_allclose(np.r_[F, tau], wrench, atol=1e-9)
    np.testing.assert_allclose(pm.telemetry(0).nozzle_openings, u, atol=1e-12)


def test_single_nozzle_thrust_by_hand():
    # Lx- (index 6) fully open at 2800 rpm; every other nozzle closed
    f = FACTS
    m = ThrustModel(f)
    u = np.zeros(12)
    u[6] = 1.0
    A = f.flap_count * f.width[6] * f.flap_length * (math.cos(f.min_angle) - math.cos(f.max_angle))
    dp = _fan_dp(f.zero_thrust_area[1] + f.cd[6] * A, 2800 * RPM_TO_RAD_S)
    T_expect = 2 * f.cd[6] ** 2 * A * dp
    T = m.thrusts_from_openings(u, 2800.0)
    assert T[6] == pytest.approx(T_expect, rel=1e-9)
    assert np.all(T[np.arange(12) != 6] == 0.0)
    F, tau = m.wrench(T)
    np.testing.assert_allclose(F, [T_expect, 0, 0], atol=1e-15)  # exhaust -x pushes +x
    np.testing.assert_allclose(tau, np.cross(f.p_C[6], [T_expect, 0, 0]), atol=1e-15)


def test_max_force_per_axis_at_nominal_speed_is_reported_scale():
    # all nozzles pushing along +x/-x, +y/-y, +z/-z fully open, 2500 rpm; the paper quotes
    # [0.452, 0.216, 0.257] N (2015 specification); the model gives the same order of magnitude
    m = ThrustModel(FACTS)
    for ax in range(3):
        for sgn in (1.0, -1.0):
            u = (sgn * m.force_dirs_C[:, ax] > 0.5).astype(float)
            F = m.wrench_from_openings(u, 2500.0)[:3]
            assert 0.15 < sgn * F[ax] < 0.6
            assert np.all(np.abs(np.delete(F, ax)) < 1e-9)


def test_command_timeout_closes_nozzles_and_idles_impellers():
    pm = PropulsionModule(FACTS, initial_speed_rpm=2500.0)
    u = np.full(12, 0.5)
    t, F, _ = _settle(pm, lambda t: PmcCommand(t, 2500.0, u), 0, 5)
    assert np.linalg.norm(F) > 0 or np.any(pm.telemetry(t).nozzle_thrust_N > 0)
    last_cmd = t - TICK
    # stop commanding; the PMC holds the last command until the timeout
    while t - last_cmd <= 2_000_000_000:
        pm.step(t, TICK)
        t += TICK
        if t - last_cmd <= 2_000_000_000:
            assert not pm.telemetry(t).timed_out
    for _ in range(3):
        F, tau = pm.step(t, TICK)
        t += TICK
    tel = pm.telemetry(t)
    assert tel.timed_out and tel.timeout_events == 1
    np.testing.assert_allclose(tel.nozzle_openings, 0.0, atol=1e-12)
    assert np.all(F == 0.0) and np.all(tau == 0.0)
    assert tel.impeller_setpoint_rpm.tolist() == [0.0, 0.0]
    for _ in range(int(10e9 // TICK)):
        pm.step(t, TICK)
        t += TICK
    assert np.all(pm.telemetry(t).impeller_speed_rpm < 25.0)
    # commands resume
    pm.submit(PmcCommand(t, 2500.0, u), t)
    pm.step(t, TICK)
    assert not pm.telemetry(t).timed_out


def test_bad_commands_rejected_counted_previous_kept():
    pm = PropulsionModule(FACTS, initial_speed_rpm=2500.0)
    good = np.full(12, 0.3)
    assert pm.submit(PmcCommand(0, 2500.0, good), 0)
    bad = [
        (PmcCommand(TICK, 2500.0, np.r_[np.nan, np.zeros(11)]), "not_finite"),
        (PmcCommand(TICK, 2500.0, np.r_[1.2, np.zeros(11)]), "opening_out_of_range"),
        (PmcCommand(TICK, 2500.0, np.r_[-0.01, np.zeros(11)]), "opening_out_of_range"),
        (PmcCommand(TICK, 2500.0, np.zeros(11)), "bad_shape"),
        (PmcCommand(TICK, 5000.0, good), "speed_out_of_range"),
        (PmcCommand(TICK, float("inf"), good), "not_finite"),
        (PmcCommand(TICK, -1.0, good), "speed_out_of_range"),
        (PmcCommand(TICK, 2400.0, good), "speed_not_a_set_point"),
        (PmcCommand(TICK, (2500.0, 2100.0), good), "speed_not_a_set_point"),
        (PmcCommand(10 * TICK, 2500.0, good), "from_the_future"),
        (PmcCommand(TICK, 2500.0, "zero"), "malformed"),
        ({"speed": 2500}, "not_a_command"),
    ]
    for cmd, reason in bad:
        assert pm.submit(cmd, TICK) is False
        assert pm.telemetry(TICK).last_reject == reason
    tel = pm.telemetry(TICK)
    assert tel.commands_rejected == len(bad) and tel.commands_accepted == 1
    assert sum(tel.reject_reasons.values()) == len(bad)
    assert pm.submit(PmcCommand(2 * TICK, 2500.0, good), 2 * TICK)
    assert not pm.submit(PmcCommand(TICK, 2500.0, good), 2 * TICK)  # older than the last accepted
    assert pm.telemetry(0).last_reject == "stale"
    np.testing.assert_array_equal(pm.s.u_cmd, good)


def test_impeller_spin_up_bounded_by_motor_torque():
    pm = PropulsionModule(FACTS, initial_speed_rpm=0.0, spinup_time_constant_s=1.0)
    alpha = FACTS.motor_torque / FACTS.rotor_inertia  # [rad/s^2]
    t = 0
    speeds = []
    for _ in range(625):  # 10 s
        pm.submit(PmcCommand(t, 2500.0, np.zeros(12)), t)
        pm.step(t, TICK)
        t += TICK
        speeds.append(pm.telemetry(t).impeller_speed_rpm[0])
    speeds = np.array(speeds) * RPM_TO_RAD_S
    assert np.all(np.diff(speeds) <= alpha * 0.016 + 1e-9)
    assert speeds[61] == pytest.approx(alpha * 62 * 0.016, rel=1e-9)  # still on the ramp at 1 s
    assert speeds[-1] == pytest.approx(2500 * RPM_TO_RAD_S, rel=1e-3)
    assert np.all(np.diff(speeds) >= 0)


def test_nozzle_servo_rate_limit():
    pm = PropulsionModule(FACTS, initial_speed_rpm=2500.0)
    pm.submit(PmcCommand(0, 2500.0, np.ones(12)), 0)
    pm.step(0, TICK)
    travel = FACTS.max_angle - FACTS.min_angle
    u1 = FACTS.max_flap_rate * 0.016 / travel
    np.testing.assert_allclose(pm.telemetry(TICK).nozzle_openings, u1, rtol=1e-12)
    pm.step(TICK, TICK)
    np.testing.assert_allclose(pm.telemetry(2 * TICK).nozzle_openings, 1.0)


_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(
    t=st.one_of(st.integers(-(2**63), 2**63 - 1), st.floats(), st.none(), st.text(max_size=3)),
    speed=st.one_of(_floats, st.lists(_floats, max_size=3), st.none(), st.text(max_size=3)),
    u=st.one_of(st.lists(_floats, max_size=14), st.none(), st.text(max_size=3), _floats),
)
def test_any_command_is_accepted_or_rejected_never_raises(t, speed, u):
    pm = PropulsionModule(FACTS, initial_speed_rpm=2500.0)
    ok = pm.submit(PmcCommand(t, speed, u), 10**12)
    F, tau = pm.step(10**12, TICK)
    assert np.all(np.isfinite(F)) and np.all(np.isfinite(tau))
    tel = pm.telemetry(10**12)
    assert tel.commands_accepted + tel.commands_rejected == 1
    assert ok == (tel.commands_accepted == 1)
