"""Pointing law: converges onto the Target within the torque limit; PD station keeping converges."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.config import AttitudeConfig, StationKeepingConfig
from flight.control.attitude import AttitudeController, pointing_attitude
from flight.control.pd_tracker import PdTracker

J = np.diag([0.153, 0.143, 0.162])  # [kg m^2] Astrobee
TAU_MAX = np.array([0.0452, 0.0216, 0.0257])  # [N m]
DT = 0.016  # [s] LLP tick


def simulate_attitude(q0, w0, p_WC, p_WT, t_end_s=45.0, substeps=2):
    """Rigid-body rotation (Euler's equations, RK4) under the law held over each 16 ms tick."""
    ctl = AttitudeController(AttitudeConfig())
    q = np.array(q0, float)
    w = np.array(w0, float)
    errs, taus = [], []

    def deriv(q, w, tau):
        wdot = np.linalg.solve(J, tau - np.cross(w, J @ w))
        x, y, z, s = q
        qdot = 0.5 * np.array(
            [s * w[0] + y * w[2] - z * w[1], s * w[1] + z * w[0] - x * w[2], s * w[2] + x * w[1] - y * w[0],
             -x * w[0] - y * w[1] - z * w[2]]
        )  # fmt: skip
        return qdot, wdot

    for k in range(int(t_end_s / DT)):
        out = ctl.step(k * 16_000_000, q, w, p_WC, p_WT)
        errs.append(out.err_rad)
        taus.append(out.tau_C)
        h = DT / substeps
        for _ in range(substeps):
            k1 = deriv(q, w, out.tau_C)
            k2 = deriv(q + 0.5 * h * k1[0], w + 0.5 * h * k1[1], out.tau_C)
            k3 = deriv(q + 0.5 * h * k2[0], w + 0.5 * h * k2[1], out.tau_C)
            k4 = deriv(q + h * k3[0], w + h * k3[1], out.tau_C)
            q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            w = w + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            q /= np.linalg.norm(q)
    return np.array(errs), np.array(taus), q, w


@pytest.mark.parametrize(
    "q0, w0",
    [
        (Rotation.from_euler("z", 0.0).as_quat(), [0.0, 0.0, 0.0]),  # +x along W x: 90 deg off
        (Rotation.from_euler("zyx", [170, 20, -30], degrees=True).as_quat(), [0.02, -0.03, 0.01]),
        (Rotation.from_euler("y", 80, degrees=True).as_quat(), [0.05, 0.05, 0.0]),
    ],
)
def test_pointing_converges_within_the_torque_limit(q0, w0):
    p_WC = np.array([0.0, 1.5, 0.0])
    p_WT = np.zeros(3)  # line of sight along -y of W (paper 4.4.1: the Chaser faces port)
    errs, taus, q, w = simulate_attitude(q0, w0, p_WC, p_WT)
    assert np.all(np.abs(taus) <= TAU_MAX * (1 + 1e-9))
    assert errs[-1] < np.deg2rad(0.1)
    assert np.linalg.norm(w) < 1e-3
    x_C_W = Rotation.from_quat(q).as_matrix()[:, 0]
    assert x_C_W @ np.array([0.0, -1.0, 0.0]) > np.cos(np.deg2rad(0.1))
    # and quickly: a turn of up to 180 deg at <= 0.08 rad/s takes well under 45 s
    assert np.all(errs[int(40 / DT) :] < np.deg2rad(1.0))


def test_pointing_attitude_puts_x_on_the_line_of_sight_and_keeps_roll():
    R = Rotation.from_euler("xyz", [10, 5, -20], degrees=True).as_matrix()
    p_WC, p_WT = np.array([0.3, 1.2, -0.1]), np.array([0.0, 0.1, 0.2])
    Rd = pointing_attitude(p_WC, p_WT, R)
    los = (p_WT - p_WC) / np.linalg.norm(p_WT - p_WC)
    np.testing.assert_allclose(Rd[:, 0], los, atol=1e-12)
    np.testing.assert_allclose(Rd.T @ Rd, np.eye(3), atol=1e-12)
    assert np.linalg.det(Rd) == pytest.approx(1.0)
    assert Rd[:, 2] @ R[:, 2] > 0.9  # roll kept near the current one


def test_torque_is_zero_when_pointing_and_at_rest():
    ctl = AttitudeController()
    q = Rotation.from_euler("z", -90, degrees=True).as_quat()  # +x along -y of W
    out = ctl.step(0, q, np.zeros(3), np.array([0.0, 1.5, 0.0]), np.zeros(3))
    np.testing.assert_allclose(out.tau_C, 0.0, atol=1e-12)
    assert not out.saturated and out.err_rad < 1e-9


def test_station_keeping_pd_converges_and_respects_limits():
    cfg = StationKeepingConfig()
    pd = PdTracker(cfg)
    m = cfg.mass_kg
    p = np.array([0.05, -1.42, 0.03])
    v = np.zeros(3)
    hold = np.array([0.0, -1.5, 0.0])
    dt_ctl, dt = 0.2, 0.016
    F = np.zeros(3)
    vmax = 0.0
    for k in range(int(120 / dt)):
        if k % 12 == 0 or k % 25 == 0:  # ~5 Hz, zero-order hold in between
            out = pd.step(0, p, v, hold)
            F = out.F_W
            assert np.linalg.norm(F) <= cfg.f_max_W + 1e-12
        v = v + F / m * dt
        p = p + v * dt
        vmax = max(vmax, np.max(np.abs(v)))
    assert np.linalg.norm(p - hold) < 1e-3
    assert vmax <= cfg.v_max + 1e-3
    del dt_ctl


def test_pd_far_from_the_hold_point_is_speed_limited():
    cfg = StationKeepingConfig()
    pd = PdTracker(cfg)
    out = pd.step(0, np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.1, 0.0]), np.array([0.0, 2.0, 0.0]))
    # already at the speed limit towards the goal: no further acceleration along y
    assert abs(out.F_W[1]) < 1e-12
