"""Map-based localization on SLAM's Chaser chain: the factor's Jacobians, the bias it cannot average
away, the Chaser's health without the ToF, and the executive's routing (nav_source "slam")."""

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from scipy.spatial.transform import Rotation

from flight.estimation.config import GraphConfig, ImuConfig, LocalizationAidConfig, SlamConfig
from flight.estimation.graph import TargetChaserGraph, loc_error
from flight.estimation.slam import DEGRADED, LOST, VALID, Slam

IMU_HZ = 62.5


def test_loc_error_is_zero_at_truth_and_its_jacobians_match_numerical_derivatives():
    rng = np.random.default_rng(3)
    Xp = gtsam.Pose3(gtsam.Rot3(Rotation.random(random_state=rng).as_matrix()), rng.normal(0, 1, 3))
    Lb = rng.normal(0, 0.01, 6)
    R_m = Xp.rotation().matrix() @ Rotation.from_rotvec(-Lb[:3]).as_matrix()
    p_m = Xp.translation() - Lb[3:]
    assert np.linalg.norm(loc_error(Xp, Lb, R_m, p_m)) < 1e-9
    R_m = R_m @ Rotation.from_rotvec(rng.normal(0, 0.01, 3)).as_matrix()  # away from zero
    H = [None, None]
    e0 = loc_error(Xp, Lb, R_m, p_m, H)
    h = 1e-7
    num_x = np.column_stack([(loc_error(Xp.retract(h * np.eye(6)[d]), Lb, R_m, p_m) - e0) / h for d in range(6)])
    num_l = np.column_stack([(loc_error(Xp, Lb + h * np.eye(6)[d], R_m, p_m) - e0) / h for d in range(6)])
    assert np.allclose(H[0], num_x, atol=1e-5)
    assert np.allclose(H[1], num_l, atol=1e-6)


def _at_rest_graph(n_kf: int, lc: LocalizationAidConfig, seed: int):
    """A Chaser at rest at the origin, a keyframe a second with zero IMU and a localization pose whose
    error is a Gauss-Markov bias (lc's sigma and tau) plus white noise, drawn with `seed`."""
    rng = np.random.default_rng(seed)
    g = TargetChaserGraph(GraphConfig(), ImuConfig())
    a = np.exp(-1.0 / lc.bias_tau_s)
    b = rng.normal(0, lc.bias_pos_sigma_m, 3)
    err = []
    for k in range(n_kf):
        if k:
            b = a * b + rng.normal(0, lc.bias_pos_sigma_m * np.sqrt(1 - a * a), 3)
        p_m = b + rng.normal(0, lc.white_pos_sigma_m, 3)
        loc = (p_m, np.eye(3))
        if k == 0:
            g.add_keyframe(0, T_WC0=np.eye(4), localization=loc, loc_cfg=lc, p_WT_prior=(np.ones(3), 0.3))
        else:
            pim = g.new_pim(g.current_bias())
            for _ in range(int(IMU_HZ)):
                pim.integrateMeasurement(np.zeros(3), np.zeros(3), 1.0 / IMU_HZ)
            g.add_keyframe(int(k * 1e9), pim=pim, localization=loc, loc_cfg=lc)
        err.append(g.estimate.atPose3(X(k)).translation())
    return g, np.array(err)


def test_the_bias_is_not_averaged_away():
    """Taken as 40 independent 1 Hz samples the position sigma would be ~1.1 cm / sqrt(40) ~ 0.18 cm;
    with the bias as a state it stays near the bias' sigma over a 40 s window (tau 60 s); the errors over
    twenty draws are consistent with it."""
    lc = LocalizationAidConfig()
    sig, errs = [], []
    for seed in range(20):
        g, e = _at_rest_graph(40, lc, seed)
        cov = g.isam.marginalCovariance(X(39))
        sig.append(np.sqrt(np.diag(cov)[3:]))
        errs.append(e[-1])
    sig = np.mean(sig, axis=0)
    assert np.all(sig > 0.6 * lc.bias_pos_sigma_m), sig
    assert np.all(sig < 1.5 * np.hypot(lc.bias_pos_sigma_m, lc.white_pos_sigma_m)), sig
    # normalised error: chi-square with 60 degrees of freedom, mean 1 per axis
    nees = float(np.mean((np.array(errs) / sig) ** 2))
    assert 0.4 < nees < 1.9, nees


def _imu_at_rest(slam: Slam, t0_s: float, t1_s: float) -> None:
    for t in np.arange(t0_s, t1_s, 1.0 / IMU_HZ):
        slam.add_imu(int(round(t * 1e9)), np.zeros(3), np.zeros(3))


def test_the_chaser_is_valid_without_the_tof_while_localization_aids_it():
    cfg = SlamConfig()
    cfg.imu.rest_init_s = 0.0
    slam = Slam(cfg, T_WC0=np.eye(4))
    health = []
    for k in range(12):
        t = float(k)
        _imu_at_rest(slam, t - 1.0 + 1.0 / IMU_HZ if k else 0.0, t + 1e-9)
        if k < 6:
            slam.add_localization(int(t * 1e9), np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
        out = slam.step(int(t * 1e9))
        health.append(out.chaser.health)
    assert health[:6] == [VALID] * 6  # no cloud at all: the ToF's rule alone says degraded
    assert slam.counters["loc_factors"] == 6
    # aids stop at 5 s: valid for valid_for_s more, then the ToF's rule (never a cloud: degraded)
    assert health[6:11] == [VALID] * 5 and health[11] == DEGRADED
    assert LOST not in health


def test_bad_localization_poses_are_rejected_and_counted():
    slam = Slam(SlamConfig(), T_WC0=np.eye(4))
    assert not slam.add_localization(0, [np.nan, 0, 0], [0, 0, 0, 1])
    assert not slam.add_localization(0, [0, 0, 0], [0, 0, 0, 0])
    assert not slam.add_localization(0, [0, 0], [0, 0, 0, 1])
    assert slam.counters["loc_rejected"] == 3
    assert slam.add_localization(0, [0, 0, 0], [0, 0, 0, 1])


def test_the_executive_routes_localization_to_slam_or_to_the_navigation_by_nav_source():
    from flight.config import FlightConfig
    from flight.executive.executive import FlightExecutive

    for source in ("slam", "localization"):
        cfg = FlightConfig()
        cfg.pipeline.enabled = True
        cfg.pipeline.nav_source = source
        ex = FlightExecutive(cfg)
        ex.add_pose(500_000_000, [0.0, 0.75, 0.0], [0.0, 0.0, 0.0, 1.0], 0.01, 0.005)
        if source == "slam":  # to SLAM's Chaser chain; the navigation takes SLAM's keyframe poses only
            assert len(ex.pipe.locs) == 1 and not ex._poses
        else:
            assert not ex.pipe.locs and len(ex._poses) == 1
        ex.close()


def test_a_map_aided_pose_keeps_its_marginal_and_an_unaided_one_loses_the_prior():
    """Aided by the map, SLAM's marginal is the pose's uncertainty in W: passed on (floored). Unaided, its
    frame is its own first keyframe, whose prior nothing observes: that part is taken out (to the floor)."""
    from flight.estimation.slam import ChaserNav
    from flight.pipeline.estimation_task import EstimationTask
    from flight.target_model import load_target_model

    est = EstimationTask(SlamConfig(), load_target_model(), (0.0, 0.75, 0.0), (0.0, 0.0, 0.0, 1.0))
    cov = np.diag([0.004**2] * 3 + [0.012**2] * 3)  # [rot, trans in C]
    for aided in (True, False):
        c = ChaserNav(0, np.array([0.0, 0.75, 0.0]), np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3),
                      cov, np.eye(3) * 1e-6, np.eye(3) * 1e-6, np.zeros(6), VALID, aided)  # fmt: skip
        _, _, out = est.chaser_pose_measurement(c, 0.003, 0.002)
        sig = np.sqrt(np.diag(out))
        if aided:
            assert np.allclose(sig, [0.004] * 3 + [0.012] * 3)
        else:  # 1.2 cm marginal less the 5 cm prior: nothing left above the floor
            assert np.allclose(sig, [0.002] * 3 + [0.003] * 3)


def test_a_refit_replaces_the_t_GT_prior_only_when_it_moved_beyond_its_sigma():
    from types import SimpleNamespace

    slam = Slam(SlamConfig(), T_WC0=np.eye(4))
    cov = np.eye(3) * 0.01**2
    fit = SimpleNamespace(t_GT=np.array([0.0, 0.0, 0.1]), cov_t_GT=cov)
    assert slam._t_GT_prior_moved(fit)  # the first: always
    slam.graph.t_GT_prior = (fit.t_GT.copy(), cov)
    assert not slam._t_GT_prior_moved(SimpleNamespace(t_GT=fit.t_GT + 0.008, cov_t_GT=cov))  # 1.4 sigma along 3 axes
    assert slam.counters["t_GT_priors_kept"] == 1
    assert slam._t_GT_prior_moved(SimpleNamespace(t_GT=fit.t_GT + np.array([0.0, 0.0, 0.02]), cov_t_GT=cov))
