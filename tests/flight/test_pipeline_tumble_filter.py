"""Tumble filter: closed forms (static updates, centre-of-mass mean), convergence and consistency on the
case study's torque-free tumble, the chi-square gate."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from flight.models.tumble import propagate
from flight.pipeline.tumble_filter import TumbleFilter
from flight.target_model import J_ENVISAT_T

J = np.reshape(J_ENVISAT_T, (3, 3))
W0 = np.radians([0.0, 3.53, 3.53])  # [rad/s] the case study's tumble
Q0 = np.array([0.0, 0.0, 0.0, 1.0])


def _noisy(q, sig, rng):
    return (Rotation.from_quat(q) * Rotation.from_rotvec(rng.normal(0.0, sig, 3))).as_quat()


def test_repeated_measurements_at_one_time_give_the_information_sum():
    f = TumbleFilter(J)
    s0, s = np.radians(2.0), np.radians(1.0)
    f.reset(0, Q0, W0, np.eye(3) * s0**2, np.eye(3) * 1e-6, np.zeros(3), np.eye(3))
    for _ in range(4):
        assert f.update(0, Q0, np.eye(3) * s**2)
    # no time passes: P_theta = (1/s0^2 + 4/s^2)^-1, the rate untouched (no correlation yet)
    np.testing.assert_allclose(f.P[:3, :3], np.eye(3) / (1 / s0**2 + 4 / s**2), rtol=1e-9)
    np.testing.assert_allclose(f.P[3:, 3:], np.eye(3) * 1e-6, rtol=1e-9)


def test_centre_of_mass_is_the_weighted_mean():
    f = TumbleFilter(J)
    f.reset(0, Q0, W0, np.eye(3) * 1e-4, np.eye(3) * 1e-6, np.zeros(3), np.eye(3) * 1e6)
    rng = np.random.default_rng(3)
    ps = rng.normal(0.0, 0.01, (10, 3)) + np.array([0.0, -0.75, 0.0])
    qs, _ = propagate(Q0, W0, J, np.arange(1, 11) * 1.0)
    for k, p in enumerate(ps):
        f.update(int((k + 1) * 1e9), qs[k], np.eye(3) * 1e-4, p, np.eye(3) * 1e-4)
    np.testing.assert_allclose(f.p, ps.mean(axis=0), atol=1e-6)  # prior 1e6 m^2: nearly uninformative
    np.testing.assert_allclose(f.P_p, np.eye(3) * 1e-5, rtol=1e-6)


def test_noise_free_attitudes_recover_the_rate():
    t = np.arange(0.0, 30.0, 1.0)
    qs, ws = propagate(Q0, W0, J, t)
    f = TumbleFilter(J)
    w_bad = W0 + np.radians([0.3, -0.2, 0.2])  # SLAM's polhode rate error
    f.reset(0, qs[0], w_bad, np.eye(3) * np.radians(1.0) ** 2, np.eye(3) * np.radians(0.3) ** 2, np.zeros(3),
            np.eye(3))  # fmt: skip
    for k in range(1, len(t)):
        assert f.update(int(t[k] * 1e9), qs[k], np.eye(3) * np.radians(1.0) ** 2)
    assert np.degrees(np.linalg.norm(f.w - ws[-1])) < 0.01
    assert np.degrees((Rotation.from_quat(qs[-1]).inv() * Rotation.from_quat(f.q)).magnitude()) < 0.05


def test_noisy_attitudes_give_a_consistent_and_small_rate_error():
    """60 keyframes at 1 Hz with 1 deg attitude noise: the rate error is far below the two-point
    finite difference (sqrt 2 deg / 10 s = 0.14 deg/s) and the filter's covariance describes it (NEES ~ 6)."""
    t = np.arange(0.0, 60.0, 1.0)
    qs, ws = propagate(Q0, W0, J, t)
    sig = np.radians(1.0)
    rng = np.random.default_rng(0)
    nees, errs = [], []
    for _ in range(20):
        f = TumbleFilter(J)
        w_init = W0 + rng.normal(0.0, np.radians(0.3), 3)
        f.reset(0, _noisy(qs[0], sig, rng), w_init, np.eye(3) * sig**2, np.eye(3) * np.radians(0.3) ** 2,
                np.zeros(3), np.eye(3))  # fmt: skip
        for k in range(1, len(t)):
            f.update(int(t[k] * 1e9), _noisy(qs[k], sig, rng), np.eye(3) * sig**2)
        e = np.r_[(Rotation.from_quat(qs[-1]).inv() * Rotation.from_quat(f.q)).as_rotvec(), f.w - ws[-1]]
        nees.append(e @ np.linalg.solve(f.P, e))
        errs.append(np.linalg.norm(e[3:]))
    assert np.degrees(np.median(errs)) < 0.03
    assert 3.0 < np.mean(nees) < 10.0  # chi-square 6 dof: mean 6


def test_a_flipped_attitude_is_refused_and_repeated_refusals_mean_lost():
    t = np.arange(0.0, 12.0, 1.0)
    qs, _ = propagate(Q0, W0, J, t)
    f = TumbleFilter(J, max_refused=3)
    f.reset(0, qs[0], W0, np.eye(3) * 1e-4, np.eye(3) * 1e-6, np.zeros(3), np.eye(3))
    flip = Rotation.from_rotvec([np.pi, 0.0, 0.0])
    for k in range(1, 4):
        assert not f.update(int(t[k] * 1e9), (Rotation.from_quat(qs[k]) * flip).as_quat(), np.eye(3) * 1e-4)
    assert f.lost and f.n_refused == 3
    assert f.update(int(t[4] * 1e9), qs[4], np.eye(3) * 1e-4) and not f.lost


def test_reacquire_fuses_the_predicted_rate_with_the_refused_runs_or_takes_the_runs_own():
    """A lost track re-initialised: poses turned in W (the body's rate unchanged) keep the prediction's
    rate, fused with the run's and so no worse than it; turned poses of a faster tumble (the rate lost too,
    1 deg/s more about T y) give the rate that carries the run's oldest refused pose onto the newest."""
    t = np.arange(0.0, 30.0, 1.0)
    qs, ws = propagate(Q0, W0, J, t)
    S = np.eye(3) * np.radians(0.5) ** 2

    def tracked():
        f = TumbleFilter(J)
        f.reset(0, qs[0], W0, S, np.eye(3) * 1e-6, np.zeros(3), np.eye(3))
        for k in range(1, 20):
            assert f.update(int(t[k] * 1e9), qs[k], S)
        return f

    f = tracked()
    turned = Rotation.from_rotvec(np.radians([0.0, 0.0, 15.0]))
    for k in range(20, 25):
        assert not f.update(int(t[k] * 1e9), (turned * Rotation.from_quat(qs[k])).as_quat(), S)
    assert f.lost
    _, w_pred, P_pred = f.predict(int(t[25] * 1e9))
    assert not f.reacquire(int(t[25] * 1e9), (turned * Rotation.from_quat(qs[25])).as_quat(), S, np.zeros(3), S)
    assert f.n_resets == 1 and not f.lost and f.n_updates == 0
    assert np.linalg.norm(f.w - ws[25]) <= np.linalg.norm(w_pred - ws[25]) + np.radians(0.002)
    assert np.all(np.linalg.eigvalsh(P_pred[3:, 3:] - f.P[3:, 3:]) > -1e-15)  # fused: no less certain

    f = tracked()
    w_fast = ws[20] + np.radians([0.0, 1.0, 0.0])
    q_fast, w_fast_t = propagate((turned * Rotation.from_quat(qs[20])).as_quat(), w_fast, J, t[20:26] - t[20])
    for k in range(5):
        assert not f.update(int(t[20 + k] * 1e9), q_fast[k], S)
    assert f.reacquire(int(t[25] * 1e9), q_fast[5], S, np.zeros(3), S)
    assert np.degrees(np.linalg.norm(f.w - w_fast_t[5])) < 0.02
    assert np.degrees(np.linalg.norm(f.w - ws[25])) > 0.8


def test_attitude_at_runs_the_torque_free_motion_both_ways():
    """About a principal axis the motion is a constant spin, q(t) = q0 exp(w t), before the state's time too."""
    _, R_TP = np.linalg.eigh(J)
    w = R_TP[:, 0] * np.radians(5.0)  # [rad/s] about the minor axis
    f = TumbleFilter(J)
    f.reset(int(10e9), Q0, w, np.eye(3) * 1e-4, np.eye(3) * 1e-6, np.zeros(3), np.eye(3))
    for dt in (-6.0, -0.5, 0.0, 3.0):
        expected = Rotation.from_quat(Q0) * Rotation.from_rotvec(w * dt)
        got = Rotation.from_quat(f.attitude_at(int((10.0 + dt) * 1e9)))
        assert np.degrees((expected.inv() * got).magnitude()) < 1e-6
    # a general tumble: back 6 s, then forward from there with the rate of then, arrives where it began
    f.reset(int(10e9), Q0, W0, np.eye(3) * 1e-4, np.eye(3) * 1e-6, np.zeros(3), np.eye(3))
    q_back = f.attitude_at(int(4e9))
    w_back = -propagate(Q0, -W0, J, np.array([0.0, 6.0]))[1][-1]
    f2 = TumbleFilter(J)
    f2.reset(int(4e9), q_back, w_back, np.eye(3) * 1e-4, np.eye(3) * 1e-6, np.zeros(3), np.eye(3))
    assert np.degrees((Rotation.from_quat(Q0).inv() * Rotation.from_quat(f2.attitude_at(int(10e9)))).magnitude()) < 1e-4


def test_with_inertia_parameters_the_filter_learns_a_wrong_a_priori_inertia():
    """The Target's moments 5-9 % off the a-priori model (a plant model-error draw), its axes ~1 deg off;
    attitude measurements at 1 Hz with 2 deg noise (fixed seeds). After 120 s the filter that also estimates
    the inertia predicts the attitude 60 s ahead within 10 deg; the filter holding the a-priori inertia is
    tens of degrees off and refuses most measurements."""
    from sim_plant.assets import load_target_geometry
    from sim_plant.config import ModelErrorConfig
    from sim_plant.model_error import draw_true_target

    J0 = np.reshape(J_ENVISAT_T, (3, 3))
    true = draw_true_target(load_target_geometry(), J0, np.zeros(3), ModelErrorConfig(), 3)
    assert np.max(np.abs(true.moment_errors_rel)) > 0.05
    t = np.arange(0.0, 121.0)
    qt, wt = propagate(np.array([0.0, 0.0, 0.0, 1.0]), np.radians([0.0, 3.53, 3.53]), true.J_T, t)
    q_ahead, _ = propagate(qt[-1], wt[-1], true.J_T, np.array([0.0, 60.0]))
    sig = np.radians(2.0)
    out = {}
    for name, kw in (("a priori", {}), ("learned", {"inertia_sigma_rel": 0.05, "axes_sigma_rad": np.radians(1.0)})):
        rng = np.random.default_rng(0)
        f = TumbleFilter(J0, q_w=1e-10, **kw)
        for k, tk in enumerate(t):
            qm = (Rotation.from_quat(qt[k]) * Rotation.from_rotvec(rng.standard_normal(3) * sig)).as_quat()
            if k == 0:
                f.reset(0, qm, wt[0] + np.radians(0.1) * rng.standard_normal(3), np.eye(3) * sig**2,
                        np.eye(3) * np.radians(0.2) ** 2, np.zeros(3), np.eye(3))  # fmt: skip
            else:
                f.update(int(tk * 1e9), qm, np.eye(3) * sig**2)
        qp, _ = propagate(f.q, f.w, f.J, np.array([0.0, 60.0]))
        err = np.degrees((Rotation.from_quat(qp[-1]).inv() * Rotation.from_quat(q_ahead[-1])).magnitude())
        out[name] = (err, f.n_refused)
    assert out["learned"][0] < 10.0 and out["learned"][1] == 0, out
    assert out["a priori"][0] > 25.0 and out["a priori"][1] > 50, out


def test_the_model_origin_offset_from_the_com_is_learned_from_the_turning_body():
    """The fits place the a-priori model, whose origin sits 2.7 cm from the CoM the body turns about
    (p_TM). Measured origins with 1 cm noise at 1 Hz for 120 s of the case study's tumble (fixed seeds):
    the filter puts p_TM within 6 mm and the CoM within 6 mm; a filter without the offset is as far off as
    the offset itself at the worst keyframe."""
    J = np.reshape(J_ENVISAT_T, (3, 3))
    t = np.arange(0.0, 121.0)
    qt, wt = propagate(np.array([0.0, 0.0, 0.0, 1.0]), np.radians([0.0, 3.53, 3.53]), J, t)
    p_WT, p_TM = np.array([0.0, -0.75, 0.0]), np.array([0.01, -0.02, 0.015])
    rng = np.random.default_rng(4)
    f = TumbleFilter(J, q_w=1e-10, com_offset_sigma_m=0.02)
    plain = TumbleFilter(J, q_w=1e-10)
    worst_plain = 0.0
    for k, tk in enumerate(t):
        z = p_WT + Rotation.from_quat(qt[k]).as_matrix() @ p_TM + 0.01 * rng.standard_normal(3)
        for g in (f, plain):
            if k == 0:
                g.reset(0, qt[0], wt[0], np.eye(3) * 1e-6, np.eye(3) * 1e-8, z, np.eye(3) * 1e-4)
            else:
                g.update(int(tk * 1e9), qt[k], np.eye(3) * 1e-6, z, np.eye(3) * 1e-4)
        if k > 60:
            worst_plain = max(worst_plain, float(np.linalg.norm(plain.p - p_WT)))
    assert np.linalg.norm(f.p_TM - p_TM) < 0.006 and np.linalg.norm(f.p - p_WT) < 0.006, (f.p_TM, f.p)
    assert worst_plain > 0.01
