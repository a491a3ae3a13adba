"""Back end: Eq. 18 kinematic factor (zero at truth, analytic Jacobians) and a small synthetic scenario."""

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.estimation.config import GraphConfig, HazCamConfig, ImuConfig
from flight.estimation.graph import TargetChaserGraph, kinematic_error, rate_from_rotations
from tests.flight.slam_fixtures import IMU_RATE_HZ, Scenario


def _pose(rng, scale=1.0):
    return gtsam.Pose3(gtsam.Rot3(Rotation.random(random_state=rng).as_matrix()), rng.normal(0, scale, 3))


def test_kinematic_error_zero_for_a_stationary_target():
    rng = np.random.default_rng(0)
    t_GT = rng.normal(0, 0.2, 3)
    p_WT = rng.normal(0, 0.5, 3)
    errs = []
    for _ in range(5):
        R_WG = [Rotation.random(random_state=rng).as_matrix() for _ in range(2)]
        X = [_pose(rng) for _ in range(2)]
        # G_T_C consistent with the Target CoM at p_WT: p_WT = p_WC + R_WG (t_GT - p_GC)
        G = []
        for Xi, Rwg in zip(X, R_WG, strict=True):
            R_GC = Rwg.T @ Xi.rotation().matrix()
            p_GC = t_GT - Rwg.T @ (p_WT - Xi.translation())
            G.append(gtsam.Pose3(gtsam.Rot3(R_GC), p_GC))
        errs.append(np.linalg.norm(kinematic_error(X[0], X[1], G[0], G[1], t_GT)))
    assert max(errs) < 1e-12


def test_kinematic_jacobians_match_numerical_derivatives():
    rng = np.random.default_rng(1)
    args = [_pose(rng), _pose(rng), _pose(rng), _pose(rng), rng.normal(0, 0.3, 3)]
    H = [None] * 5
    kinematic_error(*args, H=H)
    e0 = kinematic_error(*args)
    h = 1e-6
    for i in range(5):
        dim = 3 if i == 4 else 6
        num = np.zeros((3, dim))
        for d in range(dim):
            dx = np.zeros(dim)
            dx[d] = h
            a = list(args)
            a[i] = args[i] + dx if i == 4 else args[i].retract(dx)
            num[:, d] = (kinematic_error(*a) - e0) / h
        assert np.allclose(H[i], num, atol=1e-5), f"Jacobian {i}"


def test_rate_from_rotations_recovers_constant_rate():
    w = np.array([0.01, -0.02, 0.05])
    R_i = Rotation.random(random_state=3).as_matrix()
    R_j = R_i @ Rotation.from_rotvec(w * 2.0).as_matrix()
    w_est, cov = rate_from_rotations(R_i, R_j, 2.0, np.eye(3) * 1e-6)
    assert np.allclose(w_est, w, atol=1e-12)
    assert np.allclose(cov, np.eye(3) * 1e-6 / 4.0, rtol=1e-3)


def _run_graph(sc: Scenario, tof_sigma_rot=0.003, tof_sigma_t=0.003, seed=0, n_kf=None, cfg=None):
    """Feed the graph truth-derived ToF odometry with noise and noisy IMU; return errors per keyframe."""
    rng = np.random.default_rng(seed)
    hz = HazCamConfig()
    g = TargetChaserGraph(cfg or GraphConfig(), ImuConfig(), hz)
    a_C, w_C = sc.imu(seed=seed)
    kf_every = int(IMU_RATE_HZ)  # one keyframe per 62 samples (~1 s)
    idx = list(range(0, len(sc.t_s), kf_every))[: n_kf or None]
    T_TH = [sc.T_TH(i) for i in idx]
    c0_H = rng.normal(0, 0.05, 3) + np.array([0.0, 0.0, 1.4])  # first centroid (arbitrary point near the CoM)
    cov_H = np.diag([tof_sigma_rot**2] * 3 + [tof_sigma_t**2] * 3)
    errs = []
    pim = None
    for n, i in enumerate(idx):
        if n > 0:
            pim = g.new_pim(g.current_bias())
            for m in range(idx[n - 1], i):
                pim.integrateMeasurement(a_C[m], w_C[m], 1.0 / IMU_RATE_HZ)
        # range/bearing from H to the Target CoM (the W origin), with a few cm of noise
        R_TH, p_TH = T_TH[n]
        c_H = R_TH.T @ (np.zeros(3) - p_TH) + rng.normal(0, 0.02, 3)
        rb = (float(np.linalg.norm(c_H)), c_H / np.linalg.norm(c_H))
        if n == 0:
            est = g.add_keyframe(0, T_WC0=sc.T_WC(0), tof_first_centroid_H=c0_H, range_bearing_H=rb)
            continue
        Rr, pr = T_TH[n - 1]
        Tr = np.eye(4)
        Tr[:3, :3], Tr[:3, 3] = Rr, pr
        Tc = np.eye(4)
        Tc[:3, :3], Tc[:3, 3] = R_TH, p_TH
        T_rc = np.linalg.inv(Tr) @ Tc
        noise = gtsam.Pose3.Expmap(np.r_[rng.normal(0, tof_sigma_rot, 3), rng.normal(0, tof_sigma_t, 3)])
        T_meas = (gtsam.Pose3(T_rc).compose(noise)).matrix()
        est = g.add_keyframe(int(round(sc.t_s[i] * 1e9)), pim=pim, tof_odom=(n - 1, T_meas, cov_H), range_bearing_H=rb)
        R_TG = T_TH[0][0]  # G axes = H axes at the first keyframe
        R_true = sc.R_WT(i) @ R_TG
        e_att = np.degrees(Rotation.from_matrix(R_true.T @ est.R_WG).magnitude())
        e_p = np.linalg.norm(est.T_WC[:3, 3] - sc.p_WC[i])
        e_v = np.linalg.norm(est.v_WC - sc.v_WC[i])
        w_true = R_TG.T @ (0.5 * (sc.w_T[i] + sc.w_T[idx[n - 1]]))  # mean rate over the interval, in G
        e_wG = np.degrees(np.linalg.norm(est.w_G - w_true))
        errs.append((e_p, e_v, e_att, e_wG))
    return np.array(errs), g


@pytest.mark.parametrize("arc_m", [0.0, 0.3])
def test_graph_recovers_chaser_pose_and_target_rotation(arc_m):
    sc = Scenario(duration_s=30.0, arc_m=arc_m, arc_period_s=30.0)
    errs, g = _run_graph(sc)
    med = np.median(errs, axis=0)
    # Bounds from the noise: absolute position is fixed by the 5 cm placement prior; ToF odometry
    # of 3 mm / 3 mrad per 1 s pair gives ~sqrt(2) * 3 mm/s velocity and ~0.25 deg/s rate error,
    # and a random walk of 0.17 deg * sqrt(30) ~ 1 deg in the Target attitude after 30 s.
    assert med[0] < 0.05, f"Chaser position median error {med[0]:.3f} m"
    assert med[1] < 0.010, f"Chaser velocity median error {med[1]:.4f} m/s"
    assert med[2] < 2.0, f"Target attitude (G) median error {med[2]:.2f} deg"
    assert med[3] < 0.5, f"Target rate (G) median error {med[3]:.2f} deg/s"
    # t_GT: the CoM in G is observable as the Target turns (first centroid was ~5 cm off the CoM)


def test_gauss_markov_tie_jacobians_match_numerical_derivatives():
    from flight.estimation.graph import com_error, gm_com_error

    rng = np.random.default_rng(2)
    args = [_pose(rng), _pose(rng), _pose(rng), _pose(rng), rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3)]
    a = 0.9
    e0 = gm_com_error(*args, a)
    # the whitened increment of the two absolute ties
    assert np.allclose(e0, com_error(args[2], args[3], *args[4:]) - a * com_error(args[0], args[1], *args[4:]))
    H = [None] * 6
    gm_com_error(*args, a, H=H)
    h = 1e-6
    for i in range(6):
        dim = 3 if i >= 4 else 6
        num = np.zeros((3, dim))
        for d in range(dim):
            dx = np.zeros(dim)
            dx[d] = h
            b = list(args)
            b[i] = args[i] + dx if i >= 4 else args[i].retract(dx)
            num[:, d] = (gm_com_error(*b, a) - e0) / h
        assert np.allclose(H[i], num, atol=1e-5), f"Jacobian {i}"


def test_graph_with_gauss_markov_ties_recovers_chaser_and_target():
    sc = Scenario(duration_s=30.0, arc_m=0.3, arc_period_s=30.0)
    errs, g = _run_graph(sc, cfg=GraphConfig(kinematic_form="gauss_markov"))
    med = np.median(errs, axis=0)
    # the same bounds as with absolute ties (test_graph_recovers_chaser_pose_and_target_rotation)
    assert med[0] < 0.05, f"Chaser position median error {med[0]:.3f} m"
    assert med[1] < 0.010, f"Chaser velocity median error {med[1]:.4f} m/s"
    assert med[2] < 2.0, f"Target attitude (G) median error {med[2]:.2f} deg"
    assert med[3] < 0.5, f"Target rate (G) median error {med[3]:.2f} deg/s"


def test_mean_tie_jacobians_match_numerical_derivatives():
    from flight.estimation.graph import com_error, mean_com_error

    rng = np.random.default_rng(3)
    X, Gp = _pose(rng), _pose(rng)
    V, t_GT, p_WT = rng.normal(0, 0.01, 3), rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3)
    subs = [(0.2 * (i + 1), Rotation.random(random_state=rng).as_matrix(), rng.normal(0, 1.0, 3)) for i in range(3)]
    assert np.allclose(mean_com_error(X, V, Gp, t_GT, p_WT, []), com_error(X, Gp, t_GT, p_WT))
    args = [X, V, Gp, t_GT, p_WT]
    e0 = mean_com_error(*args, subs)
    H = [None] * 5
    mean_com_error(*args, subs, H=H)
    h = 1e-6
    for i in range(5):
        dim = 6 if i in (0, 2) else 3
        num = np.zeros((3, dim))
        for d in range(dim):
            dx = np.zeros(dim)
            dx[d] = h
            b = list(args)
            b[i] = args[i].retract(dx) if i in (0, 2) else args[i] + dx
            num[:, d] = (mean_com_error(*b, subs) - e0) / h
        assert np.allclose(H[i], num, atol=1e-5), f"Jacobian {i}"


def test_mean_tie_is_zero_for_clouds_carried_back_by_the_imu():
    """A Chaser turning and accelerating at constant rates: ties of clouds 0.2-0.8 s before the keyframe,
    carried back by imu_back from 62.5 Hz held samples, imply the same Target CoM as the keyframe."""
    from flight.estimation.graph import mean_com_error
    from flight.estimation.slam import imu_back

    rng = np.random.default_rng(4)
    w_C, a_W = np.radians([0.5, -1.0, 2.0]), np.array([2e-3, -1e-3, 5e-4])  # [rad/s], [m/s^2]
    b_a, b_g = np.array([1e-4, -2e-4, 3e-4]), np.radians([0.01, 0.02, -0.01])
    p_WT, t_GT = np.array([0.0, -0.75, 0.0]), rng.normal(0, 0.1, 3)
    R_W0, p0, v0 = Rotation.random(random_state=rng).as_matrix(), np.array([0.0, 0.75, 0.0]), np.array([0.01, 0, 0])
    tk = 1.0

    def chaser(t):
        return R_W0 @ Rotation.from_rotvec(w_C * t).as_matrix(), p0 + v0 * t + 0.5 * a_W * t * t

    def target_R_WG(t):  # the Target turns at 5 deg/s about some axis; its CoM stays at p_WT
        return Rotation.from_rotvec(np.radians([3.0, 4.0, 0.0]) * t).as_matrix()

    def pose_GC(t):
        R_WC, p_WC = chaser(t)
        R_WG = target_R_WG(t)
        return gtsam.Pose3(gtsam.Rot3(R_WG.T @ R_WC), t_GT + R_WG.T @ (p_WC - p_WT))

    dt_imu = int(1e9 / IMU_RATE_HZ)
    t_ns = np.arange(0, int(tk * 1e9) + 1, dt_imu)
    tk = t_ns[-1] * 1e-9  # the keyframe at the last sample (0.992 s)
    segs = []
    for t0, t1 in zip(t_ns[:-1], t_ns[1:], strict=True):
        tm = 0.5 * (t0 + t1) * 1e-9  # the sample held over the interval: its midpoint's (exact to O(dt^2))
        R_WC, _ = chaser(tm)
        segs.append((int(t0), int(t1), R_WC.T @ a_W + b_a, w_C + b_g))
    R_Wk, p_k = chaser(tk)
    X = gtsam.Pose3(gtsam.Rot3(R_Wk), p_k)
    v_k = v0 + a_W * tk
    subs = []
    for t_i in (0.2, 0.4, 0.6, 0.8):
        R, delta = imu_back(segs, int(round(t_i * 1e9)), b_a, b_g)
        T_GC = pose_GC(t_i)
        A = R @ T_GC.rotation().matrix().T
        subs.append((tk - t_i, A, delta - A @ T_GC.translation()))
    e = mean_com_error(X, v_k, pose_GC(tk), t_GT, p_WT, subs)
    assert np.linalg.norm(e) < 2e-5  # [m]
    # a wrong velocity shows: 1 cm/s off moves the mean tie by 1 cm/s x mean(dt) / (n + 1) = 4 mm
    e_bad = mean_com_error(X, v_k + np.array([0.01, 0, 0]), pose_GC(tk), t_GT, p_WT, subs)
    assert np.linalg.norm(e_bad) > 3e-3


def test_model_tie_is_zero_at_truth_and_its_jacobians_match_numerical_derivatives():
    from flight.estimation.graph import model_com_error

    rng = np.random.default_rng(4)
    X, p_WT = _pose(rng), rng.normal(0, 0.5, 3)
    c_C = X.rotation().matrix().T @ (p_WT - X.translation())  # the CoM seen from the Chaser
    assert np.linalg.norm(model_com_error(X, c_C, p_WT)) < 1e-12
    c_C = c_C + rng.normal(0, 0.05, 3)
    e0 = model_com_error(X, c_C, p_WT)
    H = [None] * 2
    model_com_error(X, c_C, p_WT, H=H)
    h = 1e-6
    num = np.zeros((3, 6))
    for d in range(6):
        dx = np.zeros(6)
        dx[d] = h
        num[:, d] = (model_com_error(X.retract(dx), c_C, p_WT) - e0) / h
    assert np.allclose(H[0], num, atol=1e-5)
    num = np.stack([(model_com_error(X, c_C, p_WT + h * np.eye(3)[d]) - e0) / h for d in range(3)], axis=1)
    assert np.allclose(H[1], num, atol=1e-5)
