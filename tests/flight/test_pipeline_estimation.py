"""Estimation adapter: update-error statistics from innovations; the geometry picks the T x sign."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from flight.estimation.config import SlamConfig
from flight.estimation.slam import TargetEstimate
from flight.models.tumble import propagate
from flight.pipeline.estimation_task import AXIS_FLIPS, EstimationTask, refine_to_geometry
from flight.target_model import J_ENVISAT_T, TargetModelConfig, load_target_model


def _model(J_T, exact: bool = True):
    """The a-priori model of these tests: inertia J_T (exact: known without error, as the synthetic Target's
    is), the default geometry, the CoM prior at the W origin."""
    sig = {"J_moment_rel_sigma": 0.0, "J_axes_sigma_deg": 0.0} if exact else {}
    return load_target_model(TargetModelConfig(J_T=tuple(np.ravel(J_T)), p_WT_prior_m=(0.0, 0.0, 0.0), **sig))


def _task():
    return EstimationTask(SlamConfig(), _model(J_ENVISAT_T), (0.0, 0.75, 0.0),
                          (0.0, 0.0, -0.7071067811865476, 0.7071067811865476))  # fmt: skip


def _est(t_ns, q, w):
    return TargetEstimate(t_ns, "T", q, w, np.zeros(3), np.eye(3) * 1e-4, np.eye(3) * 1e-6, R_GP=np.eye(3),
                          axes_found=True)  # fmt: skip


def test_update_covariance_is_half_the_innovation_second_moment():
    task = _task()
    J = task.J_T
    rng = np.random.default_rng(1)
    q, w = np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0616, 0.0616])
    sig = 0.01  # [rad] per-estimate error
    prev = None
    for k in range(400):
        qs, ws = propagate(q, w, J, np.array([0.0, 1.0]))
        q, w = qs[-1], ws[-1]
        e = rng.normal(0, sig, 3)
        est = _est(k * 1_000_000_000, (Rotation.from_quat(q) * Rotation.from_rotvec(e)).as_quat(), w.copy())
        task._innovation(prev, est)
        prev = est
    Sq, Sw = task.update_covariance()
    # the innovation of two independent errors has 2 sigma^2; +-20 % for 30 samples
    assert np.all(np.abs(np.sqrt(np.diag(Sq)) / sig - 1.0) < 0.35), np.sqrt(np.diag(Sq))
    assert np.max(np.abs(Sw)) < 1e-12


def _surface_points(task, n=300, seed=0):
    """Points on the surfaces of the Target geometry's primitives, in T."""
    rng = np.random.default_rng(seed)
    pts = []
    for pr in task.geom.primitives:
        if pr.kind == "box":
            u = rng.uniform(-1, 1, (n, 3))
            ax = rng.integers(0, 3, n)
            u[np.arange(n), ax] = np.sign(rng.uniform(-1, 1, n))
            loc = u * pr.half
        else:
            r, h = pr.half[0], pr.half[1]
            a = rng.uniform(0, 2 * np.pi, n)
            loc = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-h, h, n)])
        pts.append(loc @ pr.R_TL.T + pr.p_T)
    return np.vstack(pts)


def test_geometry_flips_a_wrong_x_sign_and_keeps_a_right_one():
    task = _task()
    p_T_true = _surface_points(task)
    for true_variant, expect in ((0, 0), (2, 2)):
        task.flip = 0
        # SLAM's T differs from the true T by the flip: p_T(slam) = F p_T(true)
        F = task.R_TP @ AXIS_FLIPS[true_variant] @ task.R_TP.T
        task._fit_pts_G = [p_T_true @ F]
        task._fit_R_GT = np.eye(3)
        task._choose_flip()
        assert task.flip == expect, task.flip_scores


def test_a_view_that_fits_neither_x_sign_switches_nothing():
    """Close partial views at the end of an approach (campaign case 4): the other sign fits 30 % better
    but still 4 cm off the surface: no switch (the mating point would jump to the far end of the bus)."""
    task = _task()
    p_T = _surface_points(task)
    F = task.R_TP @ AXIS_FLIPS[2] @ task.R_TP.T
    rng = np.random.default_rng(5)
    task.flip = 0
    task._fit_R_GT = np.eye(3)
    task._fit_pts_G = [p_T @ F]
    assert task._choose_flip() and task.flip == 2  # a clean view of the other sign switches
    task.flip = 0
    task._fit_pts_G = [p_T @ F + rng.normal(0.0, 0.06, p_T.shape)]  # [m] fits neither sign
    events = task._choose_flip()
    sc = task.flip_scores
    assert min(sc[2:]) < 0.7 * min(sc[:2]) and min(sc) > 0.03, sc  # better by the hysteresis, but no fit
    assert not events and task.flip == 0, task.flip_scores


def test_model_refinement_recovers_a_pose_error():
    task = _task()
    p = _surface_points(task, seed=3)
    rng = np.random.default_rng(4)
    p = p + rng.normal(0, 0.005, p.shape)  # [m] range noise
    R_err = Rotation.from_rotvec(np.radians([4.0, -6.0, 3.0])).as_matrix()
    t_err = np.array([0.03, -0.02, 0.06])  # [m]
    R_c, t_c, cov, rms = refine_to_geometry(task.geom, p @ R_err.T + t_err)
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(R_c @ R_err).as_rotvec())) < 0.5
    np.testing.assert_allclose(t_c, -R_err.T @ t_err, atol=0.005)
    assert rms < 0.01 and np.all(np.sqrt(np.diag(cov)) < np.radians(0.5))


def test_model_refinement_follows_a_large_error_from_the_last_correction():
    """A 32 deg frame error (a near-symmetric tumble's axes about T x) is beyond one refinement's
    20 deg step from scratch, and recovered when started from the last correction (24 deg)."""
    task = _task()
    p = _surface_points(task, seed=3)
    p = p + np.random.default_rng(6).normal(0, 0.005, p.shape)  # [m] range noise
    R_err = Rotation.from_rotvec(np.radians([32.0, 0.0, 0.0])).as_matrix()
    p_err = p @ R_err.T
    assert refine_to_geometry(task.geom, p_err) is None
    R0 = Rotation.from_rotvec(np.radians([-24.0, 0.0, 0.0])).as_matrix()
    R_c, t_c, cov, rms = refine_to_geometry(task.geom, p_err, R0=R0, t0=np.zeros(3))
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(R_c @ R_err).as_rotvec())) < 0.5
    assert np.linalg.norm(t_c) < 0.01 and rms < 0.01


def test_model_refinement_refuses_points_that_are_not_the_target():
    task = _task()
    rng = np.random.default_rng(5)
    assert refine_to_geometry(task.geom, rng.uniform(-1.0, 1.0, (800, 3))) is None


def test_rate_from_refined_attitudes_beats_the_finite_difference_noise():
    task = _task()
    from flight.pipeline.estimation_task import RATE_FIT_KEYFRAMES

    w0 = np.radians([0.0, 3.53, 3.53])  # [rad/s] the case study's tumble
    t = np.arange(RATE_FIT_KEYFRAMES) * 1.0  # [s]
    qs, ws = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, task.J_T, t)
    rng = np.random.default_rng(0)
    sig = np.radians(0.2)  # [rad] attitude noise of each refined keyframe
    errs = []
    for _ in range(20):
        noisy = [(Rotation.from_quat(q) * Rotation.from_rotvec(rng.normal(0, sig, 3))).as_quat() for q in qs]
        task._att_hist = [(int(ti * 1e9), q, sig) for ti, q in zip(t, noisy, strict=True)]
        w, S = task._rate_fit(ws[-1] + np.radians([0.3, -0.2, 0.2]))
        errs.append(np.linalg.norm(w - ws[-1]))
    assert np.degrees(np.median(errs)) < 0.08  # SLAM's own rate: ~0.2 deg/s per axis
    assert np.degrees(np.sqrt(S[0, 0])) < 0.05


def test_tumble_filter_relabels_on_an_axis_convention_switch_and_restarts_the_statistics():
    task = EstimationTask(SlamConfig(), _model(J_ENVISAT_T), (0.0, 0.75, 0.0),
                          (0.0, 0.0, -0.7071067811865476, 0.7071067811865476), model_refinement=True,
                          tumble_filter={"meas_scale": 1.0})  # fmt: skip
    J = task.J_T
    w0 = np.radians([0.0, 3.53, 3.53])
    t = np.arange(0.0, 30.0, 1.0)
    qs, ws = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, J, t)
    F = task._turns[0]  # 180 deg about the principal x axis
    S = np.eye(3) * np.radians(0.5) ** 2
    outs, events = [], []
    for k in range(len(t)):
        q = qs[k] if k < 20 else (Rotation.from_quat(qs[k]) * Rotation.from_matrix(F)).as_quat()
        est = _est(int(t[k] * 1e9), q, ws[k] if k == 0 else np.zeros(3))
        task._new_fit_sample = True
        out, ev = task._filtered(est, q, np.array([0.0, -0.75, 0.0]), ws[0], np.eye(3) * 1e-6, S, measured=True)
        task._innovation(task.target, out)
        task.target = out
        outs.append(out)
        events += ev
    assert any("relabelled" in e for e in events) and task.filter.n_resets == 0
    # after the switch the output follows the new convention: attitude q F, rate F^T w
    last = outs[-1]
    R_exp = Rotation.from_quat(qs[-1]) * Rotation.from_matrix(F)
    assert np.degrees((R_exp.inv() * Rotation.from_quat(last.q_WT)).magnitude()) < 0.2
    np.testing.assert_allclose(last.w_T, F.T @ ws[-1], atol=np.radians(0.01))
    assert all(np.linalg.norm(d[:3]) < np.radians(1.0) for d in task.innovations)  # no 180 deg jump counted
    # a plan made before the switch keeps its labelling: (q F, F w) is the old convention again
    np.testing.assert_allclose(task.turn_since(int(t[19] * 1e9)), F, atol=1e-12)
    np.testing.assert_allclose(task.turn_since(int(t[20] * 1e9)), np.eye(3))
    R_old = Rotation.from_matrix(Rotation.from_quat(last.q_WT).as_matrix() @ F)
    assert np.degrees((Rotation.from_quat(qs[-1]).inv() * R_old).magnitude()) < 0.2
    assert task.filter.n_updates == len(t) - 21  # the count restarts with the new labelling


def test_model_refinement_tracks_the_body_from_the_filter_prediction_when_slam_drifts():
    """SLAM's Target frame drifts 4 deg per keyframe about T x to 100 deg (a near-flat spin's Target
    chain, campaign case 18): seeded by the tumble filter's prediction the refinement follows the body
    to the end; from the last correction alone it is refused beyond the 60 deg bound on SLAM's pose and
    then settles on the square bus turned 90 deg about x, as case 18 mated 78 cm off."""
    w0 = np.radians([5.1, -0.25, 0.30])  # [rad/s] the case's near-flat spin
    t = np.arange(0.0, 36.0, 1.0)
    rng = np.random.default_rng(8)

    def run(with_prediction: bool):
        task = EstimationTask(SlamConfig(), _model(J_ENVISAT_T), (0.0, 0.75, 0.0),
                              (0.0, 0.0, -0.7071067811865476, 0.7071067811865476), model_refinement=True,
                              tumble_filter={"meas_scale": 1.0})  # fmt: skip
        if not with_prediction:
            task._predicted_correction = lambda est: None
        qs, ws = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, task.J_T, t)
        p_true = _surface_points(task, n=150, seed=11)
        errs, refused = [], 0
        for k in range(len(t)):
            E = Rotation.from_rotvec(np.radians([4.0 * max(0, k - 10), 0.0, 0.0])).as_matrix()  # drift
            R_slam = Rotation.from_quat(qs[k]).as_matrix() @ E
            task._fit_pts_G = [(p_true + rng.normal(0, 0.004, p_true.shape)) @ E]  # E^T p, rows
            task._fit_R_GT = np.eye(3)
            task._new_fit_sample = True
            est = _est(int(t[k] * 1e9), Rotation.from_matrix(R_slam).as_quat(), E.T @ ws[k])
            out, ev = task._refined(est)
            refused += any("refused" in e for e in ev)
            errs.append(np.degrees((Rotation.from_quat(qs[k]).inv() * Rotation.from_quat(out.q_WT)).magnitude()))
        return np.array(errs), refused

    errs, refused = run(with_prediction=True)
    assert refused == 0 and np.max(errs[-10:]) < 1.0, (refused, errs.round(2))
    errs_old, _ = run(with_prediction=False)
    assert np.max(errs_old[-4:]) > 45.0  # from the last correction alone it ends 90 deg off (case 18's mate)


def _filter_task():
    return EstimationTask(SlamConfig(), _model(J_ENVISAT_T), (0.0, 0.75, 0.0),
                          (0.0, 0.0, -0.7071067811865476, 0.7071067811865476), model_refinement=True,
                          tumble_filter={"meas_scale": 1.0})  # fmt: skip


def _feed(task, t, q_meas, w0):
    outs, events = [], []
    S = np.eye(3) * np.radians(0.5) ** 2
    for k in range(len(t)):
        est = _est(int(t[k] * 1e9), q_meas[k], w0)
        task._new_fit_sample = True
        out, ev = task._filtered(est, q_meas[k], np.array([0.0, -0.75, 0.0]), w0, np.eye(3) * 1e-6, S, measured=True)
        outs.append(out)
        events += ev
    return outs, events


def test_lost_track_is_kept_when_the_refused_poses_disagree_and_reacquired_when_they_agree():
    """Campaign cases 15 and 18: after 5 refused refinements the filter re-initialised on a pose 15-22 deg
    off while its prediction was within 2 deg. Scattered outliers (15-30 deg, each a different way) now
    leave the track; a consistent jump of the poses (the track really lost) re-initialises it."""
    w0 = np.radians([0.0, 3.53, 3.53])
    t = np.arange(0.0, 40.0, 1.0)
    task = _filter_task()
    qs, _ = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, task.J_T, t)
    rng = np.random.default_rng(2)
    scattered = [Rotation.from_quat(q) if k < 20 or k >= 32 else
                 Rotation.from_quat(q) * Rotation.from_rotvec(np.radians(rng.uniform(15, 30)) * _unit(rng))
                 for k, q in enumerate(qs)]  # fmt: skip
    outs, events = _feed(task, t, [r.as_quat() for r in scattered], w0)
    assert task.filter.n_resets == 0 and any("tumble filter kept" in e for e in events)
    err = [np.degrees((Rotation.from_quat(qs[k]).inv() * Rotation.from_quat(outs[k].q_WT)).magnitude())
           for k in range(len(t))]
    assert max(err) < 1.0, np.round(err, 2)

    task = _filter_task()
    jump = Rotation.from_rotvec(np.radians([0.0, 0.0, 20.0]))  # the poses agree among themselves after 20 s
    moved = [Rotation.from_quat(q) * (jump if k >= 20 else Rotation.identity()) for k, q in enumerate(qs)]
    outs, events = _feed(task, t, [r.as_quat() for r in moved], w0)
    assert task.filter.n_resets >= 1 and not any("tumble filter kept" in e for e in events)
    # turned in the body, the poses' rate is the turned one: the prediction's rate is refused for theirs
    assert any("rate re-fitted from the refused poses" in e for e in events)
    last = Rotation.from_quat(outs[-1].q_WT)
    assert np.degrees((moved[-1].inv() * last).magnitude()) < 1.0


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def test_labelling_test_about_T_x_takes_the_labelling_whose_dynamics_fit():
    """The geometry cannot tell the Target from itself turned 180 deg about T x, the products of inertia can
    (campaign cases 4 and 8 held 5.6 cm off in the turned labelling). Measured in the true labelling, the
    test keeps it; measured turned, it turns the estimates back (a relabelling in turn_log), and the
    characterisation waits for the decision."""
    from flight.pipeline.estimation_task import RX_T

    J = np.reshape(J_ENVISAT_T, (3, 3))
    w0 = np.radians([1.97, 2.58, 3.26])  # [rad/s] campaign case 4
    t = np.arange(0.0, 90.0, 1.0)
    qs, ws = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, J, t)
    rng = np.random.default_rng(12)
    noise = [Rotation.from_rotvec(rng.normal(0, np.radians(0.5), 3)) for _ in t]
    S = np.eye(3) * np.radians(0.5) ** 2
    for turned in (False, True):
        task = EstimationTask(SlamConfig(), _model(J), (0.0, 0.75, 0.0),
                              (0.0, 0.0, -0.7071067811865476, 0.7071067811865476),
                              model_refinement=True, tumble_filter={"meas_scale": 1.0, "x_turn_llr": 15.0})  # fmt: skip
        F = RX_T if turned else np.eye(3)
        events, decided_at = [], None
        for k in range(len(t)):
            q = (Rotation.from_quat(qs[k]) * noise[k] * Rotation.from_matrix(F)).as_quat()
            est = _est(int(t[k] * 1e9), q, F @ ws[k])
            task._new_fit_sample = True
            out, ev = task._filtered(est, q, np.zeros(3), F @ ws[k], np.eye(3) * 1e-6, S, measured=True)
            events += ev
            if decided_at is None and task.x_turn_decided:
                decided_at = k
            if not task.x_turn_decided:
                assert not task.converged(0)
        assert decided_at is not None and decided_at < 60, (turned, task.x_llr, task.x_updates)
        err = np.degrees((Rotation.from_quat(qs[-1]).inv() * Rotation.from_quat(out.q_WT)).magnitude())
        assert err < 1.0, (turned, err, events)  # the true labelling in both runs
        assert any(("turned 180 deg about T x" in e) == turned for e in events)
        assert any("about T x kept" in e for e in events) != turned
        np.testing.assert_allclose(task.turn_since(0), RX_T if turned else np.eye(3), atol=1e-12)


def test_a_reinitialised_track_keeps_the_rate_predicted_to_the_new_pose():
    """Campaign case 18 (a near-flat spin about the minor axis): its transverse body rate turns ~3.6 deg/s in
    T, so the rate of the last accepted update is 0.14 deg/s off 6 s later, when the lost track is
    re-initialised. The re-initialised filter takes the rate predicted to the new pose's time."""
    w0 = np.radians([5.1, -0.25, 0.30])  # [rad/s]
    t = np.arange(0.0, 40.0, 1.0)
    task = _filter_task()
    qs, ws = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, task.J_T, t)
    jump_W = Rotation.from_rotvec(np.radians([0.0, 0.0, 20.0]))  # the track lost: the poses turned in W
    moved = [(jump_W if k >= 20 else Rotation.identity()) * Rotation.from_quat(q) for k, q in enumerate(qs)]
    outs, events = [], []
    S = np.eye(3) * np.radians(0.5) ** 2
    for k in range(len(t)):
        task._new_fit_sample = True
        q_m = moved[k].as_quat()
        out, ev = task._filtered(_est(int(t[k] * 1e9), q_m, w0), q_m, np.array([0.0, -0.75, 0.0]), w0,
                                 np.eye(3) * 1e-6, S, measured=True)  # fmt: skip
        outs.append(out)
        events.append(ev)
    k_re = next(k for k, ev in enumerate(events) if any("re-initialised" in e for e in ev))
    rate_err = np.degrees(np.linalg.norm(outs[k_re].w_T - ws[k_re]))
    stale_err = np.degrees(np.linalg.norm(ws[k_re - 6] - ws[k_re]))  # the last accepted update's rate
    assert task.filter.n_resets == 1 and k_re > 20 and any("rate kept" in e for e in events[k_re])
    assert stale_err > 0.05 and rate_err < 0.2 * stale_err, (rate_err, stale_err)
    assert np.degrees((moved[-1].inv() * Rotation.from_quat(outs[-1].q_WT)).magnitude()) < 1.0


def test_kept_clouds_are_carried_to_the_newest_keyframe_by_the_filters_motion():
    """Five clouds of a near-flat spin (campaign case 18), 1 s apart, seen in W: carried by the tracking
    filter's torque-free motion they land on the Target's body points in the newest keyframe's frame, to
    a tenth of a millimetre, whatever SLAM's Target chain did between them; SLAM's pose of the newest
    keyframe (3 deg and 2 cm off here) only places the whole set, which the fit then corrects."""
    w0 = np.radians([5.1, -0.25, 0.30])
    t = np.arange(0.0, 25.0, 1.0)
    task = _filter_task()
    qs, ws = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, task.J_T, t)
    p_WT = np.array([0.0, -0.75, 0.0])
    S = np.eye(3) * np.radians(0.5) ** 2
    # the filter's state is its last update's, the keyframe before the newest: clouds on both sides of it
    task.filter.reset(int(t[23] * 1e9), qs[23], ws[23], S, np.eye(3) * 1e-8, p_WT, np.eye(3) * 1e-6)
    b = _surface_points(task, n=40, seed=3)  # body points, in T
    task._fit_pts_W = [(int(t[k] * 1e9), p_WT + b @ Rotation.from_quat(qs[k]).as_matrix().T) for k in range(20, 25)]
    R_slam = Rotation.from_quat(qs[24]) * Rotation.from_rotvec(np.radians([3.0, 0.0, 0.0]))
    est = replace(_est(int(t[24] * 1e9), R_slam.as_quat(), ws[24]), p_WT=p_WT + np.array([0.02, 0.0, 0.0]))
    p = task._carried_points(est)
    R24 = Rotation.from_quat(qs[24]).as_matrix()
    expected = (p_WT + np.vstack([b] * 5) @ R24.T - est.p_WT) @ R_slam.as_matrix()
    assert np.max(np.linalg.norm(p - expected, axis=1)) < 1e-4
    task.filter._refused_run = task.filter.max_refused  # a lost track carries nothing
    assert task._carried_points(est) is None


def test_the_labelling_test_about_x_is_off_when_the_axes_are_known_no_better_than_their_tilt():
    """Envisat's principal axis nearest T x is 1.13 deg from it; with the a-priori axes good to 1 deg (1-sigma)
    the dynamics cannot tell T from T turned about x: the test is off, said once, and the labelling stays."""
    task = EstimationTask(SlamConfig(), _model(J_ENVISAT_T, exact=False), (0.0, 0.75, 0.0),
                          (0.0, 0.0, -0.7071067811865476, 0.7071067811865476), model_refinement=True,
                          tumble_filter={"meas_scale": 1.0, "x_turn_llr": 15.0})  # fmt: skip
    assert task.x_turn_llr == 0.0 and task.x_turn_decided
    assert any("labelling test about T x off" in e and "1.13 deg" in e for e in task.events)
    exact = EstimationTask(SlamConfig(), _model(J_ENVISAT_T), (0.0, 0.75, 0.0),
                           (0.0, 0.0, -0.7071067811865476, 0.7071067811865476), model_refinement=True,
                           tumble_filter={"meas_scale": 1.0, "x_turn_llr": 15.0})  # fmt: skip
    assert exact.x_turn_llr == 15.0 and not exact.x_turn_decided


def test_without_new_observations_the_estimate_coasts_on_the_filter_then_is_left_to_degrade():
    """A keyframe whose cloud is empty (the HazCam's near clip at the mating point): the estimate is the
    tumble filter's prediction at the keyframe, health degraded, while its attitude sigma is within the
    limit; beyond it SLAM's own (stale) estimate stands."""
    from flight.estimation.slam import LOST, ChaserNav, TargetEstimate

    task = EstimationTask(SlamConfig(), _model(J_ENVISAT_T), (0.0, 0.75, 0.0),
                          (0.0, 0.0, -0.7071067811865476, 0.7071067811865476), model_refinement=True,
                          tumble_filter={"meas_scale": 1.0, "coast_max_sigma_deg": 2.0})  # fmt: skip
    w0 = np.radians([0.0, 3.53, 3.53])
    task.filter.reset(10_000_000_000, [0.0, 0.0, 0.0, 1.0], w0, np.eye(3) * np.radians(0.5) ** 2,
                      np.eye(3) * np.radians(0.02) ** 2, np.array([0.0, -0.75, 0.0]), np.eye(3) * 1e-4)  # fmt: skip
    stale = TargetEstimate(10_000_000_000, "T", np.array([0.0, 0.0, 0.0, 1.0]), w0, np.array([0.0, -0.75, 0.0]),
                           np.eye(3) * 1e-4, np.eye(3) * 1e-6, R_GP=np.eye(3), axes_found=True,
                           health=LOST)  # fmt: skip

    def chaser(t_ns):
        z = np.zeros(3)
        return ChaserNav(t_ns, z, z, np.array([0.0, 0.0, 0.0, 1.0]), z, np.eye(6), np.eye(3), np.eye(3), np.zeros(6))

    out, ev = task._coasted(stale, chaser(15_000_000_000))
    qs, ws = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, task.J_T, np.array([0.0, 5.0]))
    assert out.t_ns == 15_000_000_000 and out.health == "degraded" and ev and "coasted" in ev[0]
    np.testing.assert_allclose(out.q_WT, qs[-1], atol=1e-6)
    _, ev2 = task._coasted(stale, chaser(16_000_000_000))
    assert ev2 == []  # said once per coast
    far, _ = task._coasted(stale, chaser(200_000_000_000))  # 190 s later: sigma 0.02 deg/s x 190 s > 2 deg
    assert far is stale and far.health == LOST
    # carried to the keyframe all the same: the next one predicts 1 s, not the 191 s since the last update
    assert task.filter.t_ns == 200_000_000_000
    qs, _ = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w0, task.J_T, np.array([0.0, 191.0]), max_step_s=0.25)
    task._coasted(stale, chaser(201_000_000_000))
    ang = np.degrees((Rotation.from_quat(task.filter.q).inv() * Rotation.from_quat(qs[-1])).magnitude())
    assert task.filter.t_ns == 201_000_000_000 and ang < 0.05, ang
