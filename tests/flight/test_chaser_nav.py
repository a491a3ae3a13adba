"""Chaser navigation EKF: errors against a known truth trajectory with seeded IMU and pose noise, late
(SLAM-like) poses, the rest updates, and the monitors when the updates stop."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.config import NavConfig, SafetyConfig
from flight.estimation.chaser_nav import ChaserNavFilter
from flight.executive.safety import SafetyInputs, SafetyMonitor

DT_NS = 16_000_000  # [ns] IMU at 62.5 Hz
LOC_EVERY = 31  # IMU samples between localization poses (~2 Hz)
SLAM_EVERY = 62  # IMU samples between SLAM keyframe poses (~1 Hz)
BIAS_A = np.array([2e-4, -1e-4, 3e-4])  # [m/s^2] constant accelerometer bias
BIAS_G = np.array([1e-4, 2e-4, -1.5e-4])  # [rad/s]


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


def imu_sample(rng, cfg: NavConfig, t_s: float):
    """Specific force and rate in C, with the constant biases and the configured white noise."""
    dt = DT_NS * 1e-9
    _, _, acc, R, w_C = truth(t_s)
    f_C = R.inv().apply(acc) + BIAS_A + rng.normal(0, cfg.accel_noise / np.sqrt(dt), 3)
    g_C = w_C + BIAS_G + rng.normal(0, cfg.gyro_noise / np.sqrt(dt), 3)
    return f_C, g_C


def run_filter(seed: int, t_end_s: float = 60.0, cfg: NavConfig | None = None):
    cfg = cfg or NavConfig()
    rng = np.random.default_rng(seed)
    nav = ChaserNavFilter(cfg)
    errs_p, errs_v, errs_att, sig_p = [], [], [], []
    n = int(t_end_s / (DT_NS * 1e-9))
    for k in range(n + 1):
        t_ns = k * DT_NS
        p, v, acc, R, w_C = truth(t_ns * 1e-9)
        nav.add_imu(t_ns, *imu_sample(rng, cfg, t_ns * 1e-9))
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
    nav = ChaserNavFilter()
    nav.add_imu(0, [np.nan, 0, 0], [0, 0, 0])
    nav.add_pose(0, [0, 0, 0], [0, 0, 0, 2.0])
    nav.add_pose(0, [0, 0], [0, 0, 0, 1.0])
    nav.add_pose(0, [0, 0, 0], [0, 0, 0, 1.0], cov=-np.eye(6))  # not positive definite
    assert nav.n_rejected == 4
    assert nav.step(0) is None  # nothing valid yet: not initialised


def test_outlier_pose_is_gated():
    nav = ChaserNavFilter()
    q = Rotation.identity().as_quat()
    for k in range(200):
        t = k * DT_NS
        nav.add_imu(t, np.zeros(3), np.zeros(3))
        if k % LOC_EVERY == 0:
            nav.add_pose(t, np.zeros(3), q)
        nav.step(t)
    nav.add_pose(200 * DT_NS, np.array([1.0, 0.0, 0.0]), q)  # a 1 m jump
    est = nav.step(200 * DT_NS)
    assert nav.n_gated == 1 and np.linalg.norm(est.p_WC) < 0.01


def test_persistent_disagreement_reinitialises_from_the_poses():
    nav = ChaserNavFilter()
    q = Rotation.identity().as_quat()
    nav.add_pose(0, np.zeros(3), q)
    nav.step(0)
    for k in range(1, 8):  # the Chaser was moved: every pose 1 m away
        nav.add_pose(k * 500_000_000, np.array([1.0, 0.0, 0.0]), q)
        est = nav.step(k * 500_000_000)
    assert nav.n_reinit == 1 and abs(est.p_WC[0] - 1.0) < 0.01


def test_a_restart_while_moving_keeps_the_imu_velocity():
    """Poses offset by 1 m while the Chaser coasts at 0.15 m/s: the filter restarts on them, and keeps the
    velocity its IMU carried (a restart at rest put a moving Chaser 57 cm off in 3 s, tuning case 12)."""
    nav = ChaserNavFilter()
    q = Rotation.identity().as_quat()
    v = np.array([0.0, 0.15, 0.0])  # [m/s]
    nav.start(0, np.zeros(3), q, 0.01, 0.005, 0.001)
    nav.v = v.copy()
    for k in range(1, 8 * 31 + 1):
        t_ns = k * DT_NS
        nav.add_imu(t_ns, np.zeros(3), np.zeros(3))
        if k % 31 == 0:  # every pose 1 m off where the Chaser is
            nav.add_pose(t_ns, v * t_ns * 1e-9 + np.array([1.0, 0.0, 0.0]), q, 0.01, 0.005)
        est = nav.step(t_ns)
    assert nav.n_reinit == 1
    assert np.linalg.norm(est.v_WC - v) < 0.01, est.v_WC
    assert abs(est.p_WC[0] - 1.0) < 0.02


# ------------------------------------------------------------------ late (SLAM-like) poses
SLAM_SIGMA_P, SLAM_SIGMA_ATT = 0.01, 0.005  # [m], [rad] per axis
SLAM_COV = np.diag([SLAM_SIGMA_ATT**2] * 3 + [SLAM_SIGMA_P**2] * 3)


def run_slam_like(seed: int, latency_ticks: int, t_end_s: float = 90.0, mode: str = "filter"):
    """The filter started at the true start pose, SLAM-like poses at 1 Hz handed over `latency_ticks`
    after their sample time. mode "filter": at their sample time (the filter's latency handling);
    "at_arrival": stamped with their arrival time (what ignoring the latency amounts to).
    Returns rows after 20 s (position error, velocity error, their sigmas, true velocity) and the filter."""
    cfg = NavConfig()
    rng = np.random.default_rng(seed)
    nav = ChaserNavFilter(cfg)
    p0, _, _, R0, _ = truth(0.0)
    nav.start(0, p0, R0.as_quat(), 0.005, 0.005, 0.002)
    queue, rows = [], []
    for k in range(1, int(t_end_s / (DT_NS * 1e-9)) + 1):
        t_ns = k * DT_NS
        p, v, _, R, _ = truth(t_ns * 1e-9)
        nav.add_imu(t_ns, *imu_sample(rng, cfg, t_ns * 1e-9))
        if k % SLAM_EVERY == 0:
            p_m = p + rng.normal(0, SLAM_SIGMA_P, 3)
            R_m = R * Rotation.from_rotvec(rng.normal(0, SLAM_SIGMA_ATT, 3))
            queue.append((k + latency_ticks, t_ns, p_m, R_m.as_quat()))
        for _, t_m, p_m, q_m in [e for e in queue if e[0] <= k]:
            nav.add_pose(t_m if mode == "filter" else t_ns, p_m, q_m, cov=SLAM_COV)
        queue = [e for e in queue if e[0] > k]
        est = nav.step(t_ns)
        if t_ns >= 20_000_000_000:
            rows.append(np.r_[est.p_WC - p, est.v_WC - v, est.sigma_p, est.sigma_v, v])
    return np.array(rows), nav


def test_late_poses_give_the_in_order_filter_exactly():
    """Closed form: a pose handed over 1 s late is applied at its sample time, and the later inputs are
    run again, so once both have it the estimate is the one of a filter that had it in time."""
    cfg = NavConfig()
    rng = np.random.default_rng(5)
    late, ontime = ChaserNavFilter(cfg), ChaserNavFilter(cfg)
    p0, _, _, R0, _ = truth(0.0)
    for f in (late, ontime):
        f.start(0, p0, R0.as_quat(), 0.005, 0.005, 0.002)
    pending = []
    for k in range(1, 21 * SLAM_EVERY):
        t_ns = k * DT_NS
        s = imu_sample(rng, cfg, t_ns * 1e-9)
        late.add_imu(t_ns, *s)
        ontime.add_imu(t_ns, *s)
        if k % SLAM_EVERY == 0 and k <= 20 * SLAM_EVERY:
            p, _, _, R, _ = truth(t_ns * 1e-9)
            pose = (t_ns, p + rng.normal(0, SLAM_SIGMA_P, 3), R.as_quat())
            ontime.add_pose(*pose, cov=SLAM_COV)
            pending.append((k + SLAM_EVERY - 1, pose))  # handed over 61 ticks (0.98 s) later
        for _, pose in [e for e in pending if e[0] <= k]:
            late.add_pose(*pose, cov=SLAM_COV)
        pending = [e for e in pending if e[0] > k]
        a, b = late.step(t_ns), ontime.step(t_ns)
        if k % SLAM_EVERY == SLAM_EVERY - 1 and k > SLAM_EVERY:  # both have every pose up to here
            np.testing.assert_allclose(a.p_WC, b.p_WC, atol=1e-12)
            np.testing.assert_allclose(a.v_WC, b.v_WC, atol=1e-12)
            np.testing.assert_allclose(a.sigma_p, b.sigma_p, rtol=1e-9)
    assert late.n_late == 20 and late.n_too_old == 0 and late.n_pose == ontime.n_pose == 20


@pytest.mark.parametrize("latency_ticks", [1, 62])  # one tick, and ~1 s (SLAM's emulated cost)
def test_late_slam_poses_statistics_against_truth(latency_ticks):
    """Fixed seed, 70 s of errors against truth: the filter stays consistent (NEES near 1) and 1 s late
    poses are worth nearly timely ones (measured, seed 11: 1.60 cm vs 1.32 cm rms position). Stamped with
    their arrival instead, the same poses leave the estimate behind the Chaser by about its speed times
    the latency (~8 mm here) and the filter inconsistent (NEES 1.6-1.7, seeds 11-13)."""
    rows, nav = run_slam_like(seed=11, latency_ticks=latency_ticks)
    ep, ev, sp, sv = rows[:, 0:3], rows[:, 3:6], rows[:, 6:9], rows[:, 9:12]
    rms_p = np.sqrt(np.mean(np.sum(ep**2, axis=1)))
    assert rms_p < (1.0 if latency_ticks == 1 else 1.25) * np.sqrt(3) * SLAM_SIGMA_P, rms_p  # one pose's noise
    assert np.sqrt(np.mean(np.sum(ev**2, axis=1))) < 0.006
    nees_p, nees_v = np.mean(ep**2 / sp**2), np.mean(ev**2 / sv**2)
    assert 0.5 < nees_p < 2.0 and 0.5 < nees_v < 2.0, (nees_p, nees_v)
    assert nav.n_too_old == 0 and nav.n_gated == 0
    along = np.mean(np.sum(ep * rows[:, 12:15], axis=1) / np.linalg.norm(rows[:, 12:15], axis=1))
    assert abs(along) < 0.002, along  # [m] no lag along the motion
    if latency_ticks > 1:
        naive, _ = run_slam_like(seed=11, latency_ticks=latency_ticks, mode="at_arrival")
        e, v = naive[:, 0:3], naive[:, 12:15]
        lag = np.mean(np.sum(e * v, axis=1) / np.linalg.norm(v, axis=1))
        assert lag < -0.005, lag  # [m] behind: ~ -|v| * 1 s
        assert np.mean(e**2 / naive[:, 6:9] ** 2) > 1.3


def test_poses_older_than_the_history_are_dropped_and_counted():
    cfg = NavConfig(history_s=1.0)
    nav = ChaserNavFilter(cfg)
    nav.start(0, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), 0.005, 0.005, 0.002)
    for k in range(1, 200):
        nav.add_imu(k * DT_NS, np.zeros(3), np.zeros(3))
        nav.step(k * DT_NS)
    nav.add_pose(150 * DT_NS, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), cov=SLAM_COV)  # 0.8 s old: kept
    nav.add_pose(50 * DT_NS, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), cov=SLAM_COV)  # 2.4 s old: dropped
    nav.step(199 * DT_NS)
    assert nav.n_too_old == 1 and nav.n_pose == 1 and nav.n_late == 1


# ------------------------------------------------------------------ rest, and no updates
def test_rest_updates_hold_velocity_and_find_the_gyro_bias():
    """The Chaser declared at rest for 5 s: velocity stays near zero, the gyro bias is found from the mean
    reading (within 3 sigma of the truth), the position sigma does not grow."""
    cfg = NavConfig()
    rng = np.random.default_rng(21)
    nav = ChaserNavFilter(cfg)
    nav.start(0, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), 0.005, 0.005, 0.002)
    dt = DT_NS * 1e-9
    for k in range(1, int(5.0 / dt) + 1):
        nav.add_imu(k * DT_NS, BIAS_A + rng.normal(0, cfg.accel_noise / np.sqrt(dt), 3),
                    BIAS_G + rng.normal(0, cfg.gyro_noise / np.sqrt(dt), 3))  # fmt: skip
        est = nav.step(k * DT_NS, at_rest=True)
    sig_bg = np.sqrt(np.diag(nav.P)[9:12])
    assert np.all(np.abs(nav.bg - BIAS_G) < 3 * sig_bg), (nav.bg, sig_bg)
    assert np.all(sig_bg < 1e-4)  # from 2e-3 rad/s (data sheet) to the 5 s mean's
    assert np.linalg.norm(est.v_WC) < 0.002 and np.all(est.sigma_v < 0.001)
    assert np.all(est.sigma_p < 0.0051) and est.t_aided_ns >= 4_900_000_000
    assert nav.counts["rest"] == 50 and nav.counts["rest_gated"] == 0  # every 0.1 s


def test_without_updates_sigma_grows_and_the_monitor_trips_at_the_declared_time():
    """SLAM-like poses until 30 s, then none: the position sigma grows; `nav_unaided` trips within one
    coordinator period (0.1 s) plus a pose's age (<= 1 s + latency) of the declared nav_unaided_s, and
    `nav_invalid` later, once the sigma passes nav_pos_sigma_max."""
    cfg, scfg = NavConfig(), SafetyConfig()
    rng = np.random.default_rng(31)
    nav = ChaserNavFilter(cfg)
    p0, _, _, R0, _ = truth(0.0)
    nav.start(0, p0, R0.as_quat(), 0.005, 0.005, 0.002)
    mon = SafetyMonitor(scfg)
    t_stop_ns, trips, sig = 30_000_000_000, {}, []
    for k in range(1, int(150.0 / (DT_NS * 1e-9)) + 1):
        t_ns = k * DT_NS
        p, _, _, R, _ = truth(t_ns * 1e-9)
        nav.add_imu(t_ns, *imu_sample(rng, cfg, t_ns * 1e-9))
        if k % SLAM_EVERY == 0 and t_ns < t_stop_ns:
            nav.add_pose(t_ns - 60 * DT_NS, p, R.as_quat(), cov=SLAM_COV)  # sample time ~1 s before
        est = nav.step(t_ns)
        if k % 6 == 0:  # the 10 Hz coordinator (96 ms here)
            x = SafetyInputs(nav_t_ns=est.t_ns, p_WC=est.p_WC, v_WC=est.v_WC, q_WC=est.q_WC,
                             pos_sigma_m=float(np.max(est.sigma_p)), nav_aided_t_ns=est.t_aided_ns,
                             p_WT=np.array([0.0, 5.0, 0.0]), plant_hb_t_ns=t_ns, ctl_output_t_ns=t_ns)  # fmt: skip
            mon.step(t_ns, None, x)
            for trip in mon.drain_trips():
                trips.setdefault(trip.kind, trip.t_ns)
            sig.append((t_ns, float(np.max(est.sigma_p))))
    last_pose_ns = (t_stop_ns // (SLAM_EVERY * DT_NS)) * SLAM_EVERY * DT_NS - 60 * DT_NS  # its sample time
    assert set(trips) == {"nav_unaided", "nav_invalid"}, trips
    age_s = (trips["nav_unaided"] - last_pose_ns) * 1e-9
    assert scfg.nav_unaided_s < age_s <= scfg.nav_unaided_s + 0.1, age_s
    after = np.array([s for t, s in sig if t > t_stop_ns])
    assert np.all(np.diff(after) >= 0)  # grows without updates
    assert after[0] < 0.01 and trips["nav_invalid"] > trips["nav_unaided"]


def test_without_a_declared_start_late_poses_are_still_taken_in_sample_time_order():
    """No declared start (the executive without the pipeline): the first pose starts the filter, and a pose
    handed over later with an older sample time goes before it."""
    nav = ChaserNavFilter()
    q = Rotation.identity().as_quat()
    for k in range(1, 51):
        nav.add_imu(k * DT_NS, np.zeros(3), np.zeros(3))
        if k == 50:
            nav.add_pose(40 * DT_NS, np.array([0.01, 0.0, 0.0]), q)
        nav.step(k * DT_NS)
    nav.add_pose(10 * DT_NS, np.zeros(3), q)  # older than the one that started it
    est = nav.step(50 * DT_NS)
    assert nav.n_pose == 2 and nav.n_late == 2 and nav.n_too_old == 0  # both came after the IMU of their time
    assert 0.0 < est.p_WC[0] < 0.01  # between the two poses: both taken
