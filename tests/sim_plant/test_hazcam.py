"""HazCam ray caster: geometry of the cloud, noise model, empty cloud out of view, seeding."""

import math

import numpy as np
import open3d as o3d
import pytest

from sim_plant.assets import load_astrobee, load_target_geometry
from sim_plant.hazcam import HazCam, target_scene
from sim_plant.rotations import quat_exp, quat_mul, quat_to_matrix

FACTS = load_astrobee().hazcam
GEOM = load_target_geometry()
Q_WC = quat_exp(np.array([0.0, 0.0, -math.pi / 2]))  # C +x along W -y (case study)
P_WC = np.array([0.0, 0.75, 0.0])
P_WT = np.array([0.0, -0.75, 0.0])
Q_ID = np.array([0.0, 0.0, 0.0, 1.0])


def _cam(seed=0, **kw):
    return HazCam(FACTS, GEOM, np.random.default_rng(seed), **kw)


def _points_T(frame, p_WC, q_WC, p_WT, q_WT):
    """Valid cloud points moved from H to T, plus the ray directions in T."""
    P = frame.points_H.reshape(-1, 3).astype(np.float64)
    ok = np.all(np.isfinite(P), axis=1)
    R_WC, R_WT = quat_to_matrix(q_WC), quat_to_matrix(q_WT)
    R_CH = quat_to_matrix(frame.q_CH)
    R_TH = R_WT.T @ R_WC @ R_CH
    o_T = R_WT.T @ (p_WC + R_WC @ frame.p_CH - p_WT)
    pts_T = P[ok] @ R_TH.T + o_T
    d_T = (P[ok] / np.linalg.norm(P[ok], axis=1, keepdims=True)) @ R_TH.T
    return pts_T, d_T, np.linalg.norm(P[ok], axis=1)


def test_frame_shape_extrinsics_and_some_returns():
    f = _cam().render(0, P_WC, Q_WC, P_WT, Q_ID)
    assert f.points_H.shape == (171, 224, 3) and f.points_H.dtype == np.float32
    np.testing.assert_allclose(f.p_CH, [0.1328, 0.0362, -0.0826])
    np.testing.assert_allclose(f.q_CH, [-0.5, 0.5, -0.5, 0.5])
    # H +z (boresight) is C +x
    np.testing.assert_allclose(quat_to_matrix(f.q_CH) @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    assert 1000 < f.n_valid < 171 * 224
    assert f.n_valid == int(np.all(np.isfinite(f.points_H), axis=-1).sum())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_points_lie_on_the_mesh_at_the_true_pose(seed):
    rng = np.random.default_rng(100 + seed)
    q_WT = quat_exp(rng.normal(size=3))
    q_WC = quat_mul(Q_WC, quat_exp(0.05 * rng.normal(size=3)))
    f = _cam(noise=False).render(0, P_WC, q_WC, P_WT, q_WT)
    assert f.n_valid > 500
    pts_T, _, _ = _points_T(f, P_WC, q_WC, P_WT, q_WT)
    d = target_scene(GEOM).compute_distance(o3d.core.Tensor(pts_T.astype(np.float32))).numpy()
    assert d.max() < 2e-5  # float32 ray casting at ~1.5 m


def test_bus_face_points_within_range_noise():
    # Target at identity: the bus's +y face is the plane y_T = 0.13 m facing the Chaser. The
    # residual off the plane is the range noise times the ray's y component.
    cam = _cam(seed=3)
    res = []
    for _ in range(4):
        f = cam.render(0, P_WC, Q_WC, P_WT, Q_ID)
        pts_T, d_T, r = _points_T(f, P_WC, Q_WC, P_WT, Q_ID)
        sel = (np.abs(pts_T[:, 0]) < 0.2) & (np.abs(pts_T[:, 2]) < 0.1)
        r_true = (0.13 - (pts_T[sel, 1] - r[sel] * d_T[sel, 1])) / d_T[sel, 1]  # along the ray
        res.append((pts_T[sel, 1] - 0.13) / (cam.sigma(r_true) * np.abs(d_T[sel, 1])))
    z = np.concatenate(res)
    n = z.size
    assert n > 2000
    assert abs(z.mean()) < 4 / math.sqrt(n)
    assert abs(z.var(ddof=1) - 1.0) < 4 * math.sqrt(2 / (n - 1))
    assert np.abs(z).max() < 6.0


def test_empty_cloud_when_target_out_of_view_or_range():
    cam = _cam()
    q_away = quat_mul(Q_WC, quat_exp(np.array([0.0, 0.0, math.pi])))  # looking away
    f = cam.render(0, P_WC, q_away, P_WT, Q_ID)
    assert f.n_valid == 0 and np.all(np.isnan(f.points_H))
    far = cam.render(0, np.array([0.0, 6.0, 0.0]), Q_WC, P_WT, Q_ID)  # beyond the 4 m range
    assert far.n_valid == 0


def test_same_seed_identical_clouds():
    a = _cam(seed=5, dropout=0.05).render(0, P_WC, Q_WC, P_WT, Q_ID)
    b = _cam(seed=5, dropout=0.05).render(0, P_WC, Q_WC, P_WT, Q_ID)
    c = _cam(seed=6, dropout=0.05).render(0, P_WC, Q_WC, P_WT, Q_ID)
    np.testing.assert_array_equal(a.points_H, b.points_H)
    assert not np.array_equal(a.points_H, c.points_H, equal_nan=True)


def test_dropout_removes_the_expected_fraction():
    n0 = _cam(seed=1).render(0, P_WC, Q_WC, P_WT, Q_ID).n_valid
    n1 = _cam(seed=1, dropout=0.2).render(0, P_WC, Q_WC, P_WT, Q_ID).n_valid
    p = 0.2
    assert abs(n1 - (1 - p) * n0) < 4 * math.sqrt(n0 * p * (1 - p))


def test_region_of_interest_casting_gives_the_same_frame():
    rng = np.random.default_rng(11)
    n_roi_used = 0
    for i in range(15):
        q_WT = quat_exp(rng.normal(size=3))
        q_WC = quat_mul(Q_WC, quat_exp(0.3 * rng.normal(size=3)))
        p_WC = P_WC + 0.4 * rng.normal(size=3)
        a = _cam(seed=i, roi=True)
        b = _cam(seed=i, roi=False)
        fa = a.render(0, p_WC, q_WC, P_WT, q_WT)
        fb = b.render(0, p_WC, q_WC, P_WT, q_WT)
        np.testing.assert_array_equal(fa.points_H, fb.points_H)
        R_TH = quat_to_matrix(q_WT).T @ quat_to_matrix(q_WC) @ a.R_CH
        o_T = quat_to_matrix(q_WT).T @ (p_WC + quat_to_matrix(q_WC) @ a.p_CH - P_WT)
        sel = a._rays_that_can_hit(R_TH, o_T)
        n_roi_used += sel is not None and sel.size < 171 * 224
    assert n_roi_used > 0  # the shortcut was exercised
