"""Nav placeholder EKF: errors against a known truth trajectory with seeded IMU and pose noise."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from flight.config import NavConfig
from flight.estimation.nav_placeholder import NavPlaceholder

DT_NS = 16_000_000  # [ns] IMU at 62.5 Hz
LOC_EVERY = 31  # IMU samples between localization poses (~2 Hz)


def truth(t: float):
    """Smooth Chaser motion: position, velocity, acceleration in W; attitude and rate."""
    a0, w_p = 0.05, 2 * np.pi / 40.0  # [m], [rad/s]
    p = np.array([a0 * np.sin(w_p * t), -1.5 + a0 * np.cos(w_p * t), 0.02 * np.sin(0.5 * w_p * t)])
    v = np.array([a0 * w_p * np.cos(w_p * t), -a0 * w_p * np.sin(w_p * t), 0.01 * w_p * np.cos(0.5 * w_p * t)])
    acc = np.array([-a0 * w_p**2 * np.sin(w_p * t), -a0 * w_p**2 * np.cos(w_p * t),
                    -0.005 * w_p**2 * np.sin(0.5 * w_p * t)])  # fmt: skip
    w_C = np.array([0.01, -0.02, 0.015])  # [rad/s] constant body rate
    R = Rotation.from_euler("z", -90, degrees=True) * Rotation.from_rotvec(w_C * t)
    return p, v, acc, R, w_C


def run_filter(seed: int, t_end_s: float = 60.0, cfg: NavConfig | None = None):
    cfg = cfg or NavConfig()
    rng = np.random.default_rng(seed)
    nav = NavPlaceholder(cfg)
    dt = DT_NS * 1e-9
    bias_a = np.array([2e-4, -1e-4, 3e-4])  # [m/s^2] constant accelerometer bias
    bias_g = np.array([1e-4, 2e-4, -1.5e-4])  # [rad/s]
    errs_p, errs_v, errs_att, sig_p = [], [], [], []
    n = int(t_end_s / dt)
    for k in range(n + 1):
        t_ns = k * DT_NS
        p, v, acc, R, w_C = truth(t_ns * 1e-9)
        f_C = R.inv().apply(acc) + bias_a + rng.normal(0, cfg.accel_noise / np.sqrt(dt), 3)
        g_C = w_C + bias_g + rng.normal(0, cfg.gyro_noise / np.sqrt(dt), 3)
        nav.add_imu(t_ns, f_C, g_C)
        if k % LOC_EVERY == 0:
            p_m = p + rng.normal(0, cfg.loc_pos_sigma, 3)
            R_m = R * Rotation.from_rotvec(rng.normal(0, cfg.loc_att_sigma, 3))
            nav.add_pose(t_ns, p_m, R_m.as_quat())
        est = nav.step(t_ns)
        if est is None or t_ns < 10_000_000_000:
            continue
        errs_p.append(est.p_WC - p)
        errs_v.append(est.v_WC - v)
        errs_att.append((Rotation.from_quat(est.q_WC).inv() * R).magnitude())
        sig_p.append(est.sigma_p)
    return np.array(errs_p), np.array(errs_v), np.array(errs_att), np.array(sig_p), nav


def test_errors_against_truth_are_below_the_localization_noise():
    ep, ev, ea, sp, nav = run_filter(seed=1)
    cfg = NavConfig()
    rms_p = np.sqrt(np.mean(ep**2, axis=0))
    rms_v = np.sqrt(np.mean(np.sum(ev**2, axis=1)))
    # localization alone: loc_pos_sigma per axis; the IMU-aided filter must do better on each axis
    assert np.all(rms_p < cfg.loc_pos_sigma), rms_p
    assert rms_v < 0.005, rms_v
    assert np.sqrt(np.mean(ea**2)) < cfg.loc_att_sigma
    assert nav.n_rejected == 0 and nav.n_pose > 100


def test_reported_sigma_is_consistent_with_the_errors():
    ep, _, _, sp, _ = run_filter(seed=2)
    nees = np.mean(ep**2 / sp**2)  # per axis, expected ~1 for a consistent filter
    assert 0.2 < nees < 3.0, nees


def test_same_inputs_give_identical_estimates():
    a = run_filter(seed=3, t_end_s=15.0)[0]
    b = run_filter(seed=3, t_end_s=15.0)[0]
    np.testing.assert_array_equal(a, b)


def test_bad_inputs_are_rejected_and_counted():
    nav = NavPlaceholder()
    nav.add_imu(0, [np.nan, 0, 0], [0, 0, 0])
    nav.add_pose(0, [0, 0, 0], [0, 0, 0, 2.0])
    nav.add_pose(0, [0, 0], [0, 0, 0, 1.0])
    assert nav.n_rejected == 3
    assert nav.step(0) is None  # nothing valid yet: not initialised


def test_outlier_pose_is_gated():
    nav = NavPlaceholder()
    q = Rotation.identity().as_quat()
    for k in range(200):
        t = k * DT_NS
        nav.add_imu(t, np.zeros(3), np.zeros(3))
        if k % LOC_EVERY == 0:
            nav.add_pose(t, np.zeros(3), q)
        nav.step(t)
    nav.add_pose(200 * DT_NS, np.array([1.0, 0.0, 0.0]), q)  # a 1 m jump
    est = nav.step(200 * DT_NS)
    assert nav.n_rejected == 1 and np.linalg.norm(est.p_WC) < 0.01


def test_persistent_disagreement_reinitialises_from_the_poses():
    nav = NavPlaceholder()
    q = Rotation.identity().as_quat()
    nav.add_pose(0, np.zeros(3), q)
    nav.step(0)
    for k in range(1, 8):  # the Chaser was moved: every pose 1 m away
        nav.add_pose(k * 500_000_000, np.array([1.0, 0.0, 0.0]), q)
        est = nav.step(k * 500_000_000)
    assert nav.n_reinit == 1 and abs(est.p_WC[0] - 1.0) < 0.01
