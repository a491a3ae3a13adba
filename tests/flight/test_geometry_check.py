"""Known-geometry check of the principal axes (flight/estimation/geometry_check.py): on a synthetic
tumble seen by the ray-cast HazCam, the accumulated G-frame points pick the true sign variant of
R_GP among the four 180 deg turns, and the fitted t_GT is the Target CoM in G."""

import numpy as np
from scipy.spatial.transform import Rotation

from flight.estimation import registration as rg
from flight.estimation.config import HazCamConfig, RegistrationConfig
from flight.estimation.geometry_check import nearest_variant, register_to_model, resolve_with_geometry, search_pose
from flight.estimation.polhode import KLEIN
from flight.planning.geometry import load_geometry
from flight.target_model import TargetModelConfig, load_target_model
from tests.flight.slam_fixtures import J_ENVISAT, TargetCamera, look_at

HZ = HazCamConfig()


def _R_TP():
    _, R = np.linalg.eigh(J_ENVISAT)
    if np.linalg.det(R) < 0:
        R[:, 2] *= -1
    return R


def _map_points(R_TG, t_GT, n=12):
    """Clouds of a tumble (camera fixed, Target turning), expressed in a G frame that is T turned
    by R_TG^T and shifted: p_G = R_GT p_T + t_GT."""
    cam = TargetCamera(range_sigma_m=0.01, outlier_frac=0.02, seed=4)
    cfg = RegistrationConfig()
    P1 = np.array([0.2, -1.5, 0.3])
    R1 = look_at(P1)
    axis = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
    tmap = rg.TargetMap(0.01)
    for k in range(n):
        dR = Rotation.from_rotvec(np.radians(30.0 * k) * axis).as_matrix()
        R_TH, p_TH = dR.T @ R1, dR.T @ P1
        f, why = rg.prepare(k, rg.crop_cloud(cam.cloud(R_TH, p_TH), cfg, HZ)[0], cfg)
        assert f is not None, why
        T_GH = np.eye(4)
        T_GH[:3, :3] = R_TG.T @ R_TH
        T_GH[:3, 3] = R_TG.T @ p_TH + t_GT
        tmap.insert(f, T_GH)
    return np.asarray(tmap.pcd.points)


def test_geometry_resolves_the_sign_variant_and_t_GT():
    geom = load_geometry()
    R_TP = _R_TP()
    R_TG = Rotation.from_rotvec([0.4, -0.9, 0.3]).as_matrix()  # arbitrary G
    t_GT = np.array([0.05, -0.12, 0.08])  # [m] CoM in G
    p_G = _map_points(R_TG, t_GT)
    R_GP_true = R_TG.T @ R_TP
    pert = Rotation.from_rotvec(np.radians([1.0, -1.5, 1.0])).as_matrix()  # a polhode error of ~2 deg
    for v_true, K in enumerate(KLEIN):
        R_GP_polhode = pert @ R_GP_true @ K  # the polhode's answer in some sign convention
        fit = resolve_with_geometry(geom, p_G, R_GP_polhode, R_TP, t0_GT=np.zeros(3))
        assert fit.ok, fit.reason
        # chosen variant undoes the convention: R_GP_polhode K_v = pert R_GP_true
        assert fit.variant == v_true, (fit.variant, v_true, fit.costs)
        assert np.linalg.norm(fit.t_GT - t_GT) < 0.03, fit.t_GT
        # the best cost separates clearly from the x-flipped variants
        others = np.delete(fit.costs, fit.variant)
        assert fit.costs[fit.variant] < 0.8 * others.min(), fit.costs
        assert np.all(np.sqrt(np.diag(fit.cov_t_GT)) >= 0.01)


def test_geometry_check_needs_points():
    fit = resolve_with_geometry(load_geometry(), np.zeros((10, 3)), np.eye(3), np.eye(3), np.zeros(3))
    assert not fit.ok and "map points" in fit.reason


def test_optional_minor_axis_turn_is_recovered():
    """The polhode leaves the turn about the minor axis weak when J2 ~ J3; the optional refinement
    (off by default) finds a 6 deg error of that turn from the known surface."""
    from flight.estimation.geometry_check import refine_minor_axis_turn

    geom = load_geometry()
    R_TP = _R_TP()
    R_TG = Rotation.from_rotvec([-0.2, 0.5, 1.1]).as_matrix()
    t_GT = np.array([-0.04, 0.01, 0.12])  # [m]
    p_G = _map_points(R_TG, t_GT, n=8)
    R_GP_true = R_TG.T @ R_TP
    R_GP = R_GP_true @ Rotation.from_rotvec([np.radians(6.0), 0.0, 0.0]).as_matrix()
    R, th, fit = refine_minor_axis_turn(geom, p_G, R_GP, R_TP, np.zeros(3), 15.0)
    err = np.degrees(Rotation.from_matrix(R_GP_true.T @ R).magnitude())
    assert err < 1.5 and abs(np.degrees(th) + 6.0) < 1.5, (err, np.degrees(th))
    assert np.linalg.norm(fit.t_GT - t_GT) < 0.03


def test_nearest_variant_undoes_a_180_deg_relabelling():
    R_ref = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    small = Rotation.from_rotvec(np.radians([2.0, -1.0, 1.5])).as_matrix()
    for v, K in enumerate(KLEIN):
        assert nearest_variant(R_ref @ small @ K, R_ref) == v  # (R_ref small K) K_v is nearest R_ref


def test_a_preferred_variant_is_kept_unless_another_fits_clearly_better():
    geom = load_geometry()
    R_TP = _R_TP()
    R_TG = Rotation.from_rotvec([0.4, -0.9, 0.3]).as_matrix()
    p_G = _map_points(R_TG, np.array([0.05, -0.12, 0.08]))
    R_GP = R_TG.T @ R_TP  # the right axes: variant 0 fits best, clearly
    free = resolve_with_geometry(geom, p_G, R_GP, R_TP, t0_GT=np.zeros(3))
    assert free.variant == 0
    worst = int(np.argmax(free.costs))
    ratio = free.costs[0] / free.costs[worst]
    # kept while the best is not better by the margin; overruled once it is
    kept = resolve_with_geometry(geom, p_G, R_GP, R_TP, np.zeros(3), prefer=worst, prefer_margin=1.0 - ratio + 0.01)
    assert kept.variant == worst and kept.ok
    over = resolve_with_geometry(geom, p_G, R_GP, R_TP, np.zeros(3), prefer=worst, prefer_margin=1.0 - ratio - 0.01)
    assert over.variant == 0


def test_a_swap_of_the_intermediate_and_major_axes_is_undone_by_the_turn_search():
    """Campaign case 16: for Envisat (J_yy, J_zz 3 % apart) the polhode answered 88 deg off about the
    minor axis in every re-fit; no sign variant fits, the whole-turn search finds the axes again."""
    from flight.estimation.geometry_check import search_minor_axis_turn

    geom = load_geometry()
    R_TP = _R_TP()
    R_TG = Rotation.from_rotvec([0.3, 0.8, -0.5]).as_matrix()
    t_GT = np.array([0.03, -0.05, 0.06])  # [m]
    p_G = _map_points(R_TG, t_GT, n=8)
    R_GP_true = R_TG.T @ R_TP
    for turn_deg, K in ((88.0, KLEIN[0]), (-95.0, KLEIN[2])):
        R_GP = R_GP_true @ K @ Rotation.from_rotvec([np.radians(turn_deg), 0.0, 0.0]).as_matrix()
        plain = resolve_with_geometry(geom, p_G, R_GP, R_TP, np.zeros(3))
        R, th, fit = search_minor_axis_turn(geom, p_G, R_GP, R_TP, np.zeros(3))
        err = np.degrees(Rotation.from_matrix(R_GP_true.T @ R).magnitude())
        assert err < 2.0, (turn_deg, err)
        assert fit.costs[0] < 0.5 * plain.costs[plain.variant], (fit.costs[0], plain.costs)
        assert np.linalg.norm(fit.t_GT - t_GT) < 0.03
        assert abs(np.linalg.det(R) - 1.0) < 1e-9


def test_first_answers_take_the_searched_turn_in_first_mode_only():
    """SlamConfig.geometry_turn_search: a first polhode answer 88 deg off about the minor axis (case 16) is
    corrected in mode "first", rejected or kept wrong in "off"; a re-fit is never turned."""
    from flight.estimation.config import SlamConfig
    from flight.estimation.polhode import PolhodeResult
    from flight.estimation.slam import Slam

    R_TP = _R_TP()
    R_TG = Rotation.from_rotvec([0.3, 0.8, -0.5]).as_matrix()
    t_GT = np.array([0.03, -0.05, 0.06])  # [m]
    p_G = _map_points(R_TG, t_GT, n=8)
    R_GP_true = R_TG.T @ R_TP
    R_off = R_GP_true @ Rotation.from_rotvec([np.radians(88.0), 0.0, 0.0]).as_matrix()

    def check(mode, R_axes=None):
        model = load_target_model(TargetModelConfig(J_T=tuple(J_ENVISAT.ravel())))
        slam = Slam(SlamConfig(geometry_turn_search=mode), model=model)
        res = PolhodeResult(True, R_GP=R_off.copy())
        job = dict(pts=p_G, t0=np.zeros(3), R_axes=R_axes)
        ok, _ = slam._check_geometry(res, job, [])
        return ok, np.degrees(Rotation.from_matrix(R_GP_true.T @ res.R_GP).magnitude())

    ok, err = check("first")
    assert ok and err < 2.0, err
    ok, err = check("off")
    assert not ok or err > 45.0, err
    ok, err = check("first", R_axes=R_off.copy())  # a re-fit: checked against the axes in use, not turned
    assert err > 45.0, err


def _cloud_pts_H(R_TH, p_TH, outlier_frac=0.0, seed=5):
    cam = TargetCamera(range_sigma_m=0.01, outlier_frac=outlier_frac, seed=seed)
    cfg = RegistrationConfig()
    f, why = rg.prepare(0, rg.crop_cloud(cam.cloud(R_TH, p_TH), cfg, HZ)[0], cfg)
    assert f is not None, why
    return f.pts


def _T(R, p):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def test_a_cloud_registered_to_the_known_geometry_places_the_target_com():
    """Four views of the tumble (ray-cast, 1 cm range noise, 2 % outliers), each from five seeds 3 deg / 3 cm
    off: the CoM in H to ~1 mm (median), the attitude to a fraction of a degree. The truncated cost has
    kinks where points change primitive or face, and a fit can stop at one (measured: ~1.5 deg / up to
    6.5 mm), hence the separate bound on the worst case. The covariance is neither zero nor looser than
    that scale."""
    geom = load_geometry()
    P1 = np.array([0.3, -1.5, 0.4])
    rng = np.random.default_rng(11)
    e_c, e_r = [], []
    for k in range(4):
        dR = Rotation.from_rotvec(np.radians(40.0 * k) * np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)).as_matrix()
        R_TH, p_TH = dR.T @ look_at(P1), dR.T @ P1
        T_HT = np.linalg.inv(_T(R_TH, p_TH))
        pts = _cloud_pts_H(R_TH, p_TH, 0.02, seed=k)
        for _ in range(5):
            u, w = rng.normal(size=3), rng.normal(size=3)
            R_seed = Rotation.from_rotvec(np.radians(3.0) * u / np.linalg.norm(u)).as_matrix()
            seed = _T(R_seed, 0.03 * w / np.linalg.norm(w))
            fit = register_to_model(geom, pts, seed @ T_HT, iters=10)
            assert fit.ok, fit.reason
            e_c.append(np.linalg.norm(fit.p_HT - T_HT[:3, 3]))
            e_r.append(np.degrees(Rotation.from_matrix(fit.T_HT[:3, :3].T @ T_HT[:3, :3]).magnitude()))
            sig = np.sqrt(np.diag(fit.cov_p_HT))
            assert np.all(sig > 5e-5) and np.all(sig < 0.004), sig
            assert fit.inlier_fraction > 0.9 and 0.005 < fit.rmse_m < 0.02
    assert np.median(e_c) < 0.0015 and max(e_c) < 0.008, np.round(e_c, 4)
    assert np.median(e_r) < 1.0 and max(e_r) < 2.0, np.round(e_r, 2)


def test_a_model_fit_that_leaves_the_cloud_off_the_surface_is_refused():
    """A seed 1 m off leaves the cloud beyond the truncation: no fit, and the reason says why. (A seed
    tens of cm off can converge elsewhere on the body; Slam's gate on the distance from the seed
    refuses that, test_slam.)"""
    geom = load_geometry()
    P1 = np.array([0.3, -1.5, 0.4])
    R_TH, p_TH = look_at(P1), P1
    T_HT = np.linalg.inv(_T(R_TH, p_TH))
    fit = register_to_model(geom, _cloud_pts_H(R_TH, p_TH), _T(np.eye(3), [1.0, 0.0, 0.0]) @ T_HT)
    assert not fit.ok and "surface" in fit.reason, fit.reason


def test_the_pose_search_finds_the_target_in_an_arbitrary_g_frame_without_axes():
    """The accumulated map of a tumble, in a G frame turned and shifted arbitrarily: the search over
    rotations finds R_GT to a degree or two (or its turn about T x, the bus's near symmetry, which
    leaves the CoM in place) and t_GT to a few mm; too small a map is refused by name."""
    geom = load_geometry()
    R_TG = Rotation.from_rotvec([0.4, -0.9, 0.3]).as_matrix()
    t_GT = np.array([0.05, -0.12, 0.08])
    best, _ = search_pose(geom, _map_points(R_TG, t_GT, n=6))
    assert best.ok, best.reason
    err = Rotation.from_matrix(R_TG @ best.R_GT)  # R_TG R_GT = identity when right
    turned_x = Rotation.from_rotvec([np.pi, 0.0, 0.0]) * err
    assert min(err.magnitude(), turned_x.magnitude()) < np.radians(2.0), err.as_rotvec()
    assert np.linalg.norm(best.t_GT - t_GT) < 0.005, best.t_GT
    assert best.costs[0] < 0.012
    few, _ = search_pose(geom, np.zeros((10, 3)))
    assert not few.ok and "map points" in few.reason


def test_free_space_refuses_a_pose_that_puts_the_body_in_front_of_what_the_camera_saw():
    """One view: the true pose leaves the free space in front of the seen points empty; the same body
    moved 25 cm towards the camera (or mirrored through the seen surface, campaign case 3 at 728c22c:
    0.86 of the samples inside) fills it."""
    from flight.estimation.geometry_check import free_space_violation

    geom = load_geometry()
    P1 = np.array([0.3, -1.5, 0.4])
    R_TH, p_TH = look_at(P1), P1
    pts_T = _cloud_pts_H(R_TH, p_TH) @ R_TH.T + p_TH  # G = T here
    assert free_space_violation(geom, np.eye(3), np.zeros(3), p_TH, pts_T) < 0.05
    towards = 0.25 * P1 / np.linalg.norm(P1)
    assert free_space_violation(geom, np.eye(3), towards, p_TH, pts_T) > 0.3
