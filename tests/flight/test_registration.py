"""ToF front end: robust registration on ray-cast HazCam clouds with known motion, outliers, partial overlap.

Accuracy bounds: with 1 cm depth noise and a 1.5 cm voxel, point-to-plane ICP on this small,
mostly planar Target reaches 0.1-0.6 deg per pair (measured over seeds; 0.1-0.4 deg even
without noise), and the camera translation error is that rotation times the ~1.5 m lever arm.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.estimation import registration as rg
from flight.estimation.config import HazCamConfig, RegistrationConfig
from tests.flight.slam_fixtures import TargetCamera, look_at

HZ = HazCamConfig()
P1 = np.array([0.2, -1.5, 0.3])  # [m] camera in T


def _pair(angle_deg, seed, outliers=0.0, shift_m=0.02):
    cam = TargetCamera(range_sigma_m=0.01, outlier_frac=outliers, seed=seed)
    rng = np.random.default_rng(seed)
    R1 = look_at(P1)
    ax = rng.normal(size=3)
    dR = Rotation.from_rotvec(np.radians(angle_deg) * ax / np.linalg.norm(ax)).as_matrix()
    R2, p2 = dR.T @ R1, dR.T @ P1 + rng.normal(0, shift_m, 3)
    T_true = np.linalg.inv(rg._to_T(R1, P1)) @ rg._to_T(R2, p2)  # x_H1 = T x_H2
    return cam.cloud(R1, P1), cam.cloud(R2, p2), T_true


def _frames(c1, c2, cfg):
    f1, why1 = rg.prepare(0, rg.crop_cloud(c1, cfg, HZ)[0], cfg)
    f2, why2 = rg.prepare(1, rg.crop_cloud(c2, cfg, HZ)[0], cfg)
    assert f1 is not None and f2 is not None, (why1, why2)
    return f1, f2


def _err(T, T_true):
    return np.degrees(rg.rotation_angle(T[:3, :3].T @ T_true[:3, :3])), np.linalg.norm(T[:3, 3] - T_true[:3, 3])


def test_gnc_tls_rejects_70_percent_outliers():
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.5, 0.5, (200, 3))
    R = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    t = np.array([0.1, -0.2, 1.5])
    b = a @ R.T + t + rng.normal(0, 0.003, a.shape)
    bad = rng.choice(200, 140, replace=False)
    b[bad] = rng.uniform(-1, 1, (140, 3)) + t
    keep = rg.max_consistent_set(a, b, 0.01)
    R_est, t_est, w = rg.gnc_tls(a[keep], b[keep], 0.01)
    assert np.degrees(rg.rotation_angle(R_est.T @ R)) < 0.5
    assert np.linalg.norm(t_est - t) < 0.005
    inl = np.ones(200, bool)
    inl[bad] = False
    assert set(keep[w > 0.5]) <= set(np.flatnonzero(inl))  # no outlier survives
    assert (w > 0.5).sum() >= 50


def test_local_icp_recovers_keyframe_motion():
    cfg = RegistrationConfig()
    for seed in range(3):
        c1, c2, T_true = _pair(5.0, seed)
        f1, f2 = _frames(c1, c2, cfg)
        r = rg.register(f2, f1, cfg, HZ, prior=np.eye(4))
        assert r.ok, r.reason
        e_rot, e_t = _err(r.T, T_true)
        assert e_rot < 1.5 and e_t < 0.04, (seed, e_rot, e_t)
        # the reported covariance is of the order of the error (not 100x optimistic)
        assert np.sqrt(np.trace(r.cov[:3, :3])) > np.radians(0.05)


@pytest.mark.parametrize("method", ["gnc_tls", "ransac"])
def test_global_registration_with_outliers_and_large_motion(method):
    cfg = RegistrationConfig(global_method=method)
    ok = 0
    for seed in range(3):
        c1, c2, T_true = _pair(20.0, seed, outliers=0.05)
        f1, f2 = _frames(c1, c2, cfg)
        r = rg.register(f2, f1, cfg, HZ, prior=None)
        if r.ok:
            e_rot, e_t = _err(r.T, T_true)
            assert e_rot < 3.0 and e_t < 0.08, (seed, e_rot, e_t)
            ok += 1
    assert ok >= 2


def test_partial_overlap():
    cfg = RegistrationConfig()
    c1, c2, T_true = _pair(8.0, 4)
    c2 = c2.copy()
    c2[:, : c2.shape[1] // 2] = np.nan  # the left half of the second view is gone
    f1, f2 = _frames(c1, c2, cfg)
    r = rg.register(f2, f1, cfg, HZ, prior=np.eye(4))
    assert r.ok, r.reason
    e_rot, e_t = _err(r.T, T_true)
    assert e_rot < 1.5 and e_t < 0.04


def test_bad_input_is_rejected_with_a_reason():
    fe = rg.TofFrontEnd()
    cases = {
        "none": None,
        "wrong size": np.zeros((10, 10, 3), np.float32),
        "all nan": np.full((171, 224, 3), np.nan, np.float32),
        "empty": np.zeros((0, 3), np.float32),
        "ints": np.ones((171, 224, 3), np.int32),
        "too far": np.full((171, 224, 3), 10.0, np.float32),
        "not an array": "cloud",
    }
    for name, c in cases.items():
        out = fe.process(1, c)
        assert not out.accepted and out.reason, name
    assert fe.rejected == len(cases)


def test_front_end_sequence_composes_to_the_true_motion():
    """Five keyframes at 1 Hz of a Target turning at ~5 deg/s: odometry composes to truth."""
    cam = TargetCamera(range_sigma_m=0.01, seed=7)
    fe = rg.TofFrontEnd(RegistrationConfig(loop_closure_every=0))
    w = np.radians([0.0, 3.53, 3.53])  # [rad/s] in T
    R1 = look_at(P1)
    T_prev = None
    T_acc = np.eye(4)
    T0 = None
    for k in range(5):
        dR = Rotation.from_rotvec(w * k).as_matrix()  # R_WT(k); camera fixed in W = T(0)
        R_TH, p_TH = dR.T @ R1, dR.T @ P1
        out = fe.process(k * 1_000_000_000, cam.cloud(R_TH, p_TH))
        assert out.accepted, out.reason
        T = rg._to_T(R_TH, p_TH)
        if T_prev is None:
            T0 = T
        else:
            assert out.odom.method == "icp"  # the prior was enough
            T_acc = T_acc @ out.odom.T
        T_prev = T
        # range/bearing: the centroid is on the visible surface, within the Target's size of the CoM
        assert abs(out.range_m - np.linalg.norm(p_TH)) < 0.4
    e_rot, e_t = _err(T_acc, np.linalg.inv(T0) @ T_prev)
    assert e_rot < 2.0 and e_t < 0.06


def _tumble_run(scan_to_map: bool, n: int = 33, step_deg: float = 12.0, seed: int = 3):
    """Front end on a tumble with known motion; the back end's pose is the front end's own chain
    (G := H at the first frame). Returns the rotation error [deg] of T_GH per frame, and the
    number of scan-to-map registrations."""
    cam = TargetCamera(range_sigma_m=0.01, outlier_frac=0.02, seed=seed)
    fe = rg.TofFrontEnd(RegistrationConfig(loop_closure_every=0, scan_to_map=scan_to_map, prior_max_jump_deg=15.0))
    axis = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
    R1 = look_at(P1)
    T_TH0, T_GH, errs = None, None, []
    for k in range(n):
        dR = Rotation.from_rotvec(np.radians(step_deg * k) * axis).as_matrix()  # camera fixed, Target turns
        T_TH = rg._to_T(dR.T @ R1, dR.T @ P1)
        ref = fe.last_index
        out = fe.process(k * 1_000_000_000, cam.cloud(T_TH[:3, :3], T_TH[:3, 3]), T_GH_ref=T_GH)
        assert out.accepted, out.reason
        if T_TH0 is None:
            T_TH0, T_GH = T_TH, np.eye(4)
        else:
            assert out.ref_index == ref
            T_GH = T_GH @ out.odom.T
        fe.insert_map(out.index, T_GH)
        T_true = np.linalg.inv(T_TH0) @ T_TH
        errs.append(_err(T_GH, T_true)[0])
    return np.array(errs), fe.map_used


def test_scan_to_map_bounds_the_drift_of_a_full_turn():
    """390 deg of tumble at 12 deg per frame: frame-to-frame odometry random-walks, while registration
    against the accumulated map ties the second turn to the first views of the same faces."""
    e_map, used = _tumble_run(True)
    e_f2f, used0 = _tumble_run(False)
    assert used0 == 0 and used >= 30  # the map path was taken (the first frames have no map yet)
    second_turn = slice(30, None)  # 360 deg and more: the same faces seen again
    assert np.max(e_map[second_turn]) < 1.5, e_map
    assert np.max(e_map[second_turn]) < np.max(e_f2f[second_turn]), (e_map, e_f2f)


def test_target_map_is_bounded_by_the_surface():
    """The voxel map does not grow with the number of inserted views of the same surface."""
    cam = TargetCamera(range_sigma_m=0.01, seed=1)
    cfg = RegistrationConfig()
    R1 = look_at(P1)
    f, _ = rg.prepare(0, rg.crop_cloud(cam.cloud(R1, P1), cfg, HZ)[0], cfg)
    tmap = rg.TargetMap(0.01)
    T = rg._to_T(R1, P1)
    tmap.insert(f, T)
    n1 = len(tmap)
    for _ in range(5):
        tmap.insert(f, T)
    assert n1 > 500 and len(tmap) <= n1 * 1.05
    assert np.allclose(np.linalg.norm(np.asarray(tmap.pcd.normals), axis=1), 1.0)


def test_front_end_is_bit_for_bit_reproducible():
    """Two front ends on the same clouds give identical bytes (numpy/scipy ICP, no thread reduction)."""
    cam = TargetCamera(range_sigma_m=0.01, outlier_frac=0.02, seed=5)
    R1 = look_at(P1)
    clouds = []
    for k in range(4):
        dR = Rotation.from_rotvec(np.radians([0.0, 4.0, 4.0]) * k).as_matrix()
        clouds.append(cam.cloud(dR.T @ R1, dR.T @ P1))
    runs = []
    for _ in range(2):
        fe = rg.TofFrontEnd(RegistrationConfig(loop_closure_every=0))
        T_GH, out_bytes = None, b""
        for k, c in enumerate(clouds):
            out = fe.process(k * 1_000_000_000, c, T_GH_ref=T_GH)
            assert out.accepted, out.reason
            T_GH = np.eye(4) if T_GH is None else T_GH @ out.odom.T
            fe.insert_map(out.index, T_GH)
            out_bytes += T_GH.tobytes() + (out.odom.cov.tobytes() if out.odom is not None else b"")
        runs.append(out_bytes + fe.map.points.tobytes())
    assert runs[0] == runs[1]


def test_dbscan_separates_clusters_and_noise():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 0.2, (300, 3)) * [1.0, 1.0, 0.0]  # two dense patches of surface
    b = rng.uniform(0, 0.2, (200, 3)) * [1.0, 1.0, 0.0] + [1.0, 0.0, 0.0]
    stray = np.array([[0.5, 0.5, 0.5], [-0.5, 0.3, 0.1]])
    lab = rg.dbscan(np.vstack([a, b, stray]), 0.045, 4)
    assert len(set(lab[:300])) == 1 and len(set(lab[300:500])) == 1 and lab[0] != lab[300]
    assert np.all(lab[500:] == -1) and lab.min() == -1 and lab.max() == 1


def test_neighbour_csr_is_the_sorted_csr_and_dbscan_with_it_gives_the_same_labels():
    from scipy.sparse import csr_matrix
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    pts = np.vstack([rng.normal(size=(400, 3)) * 0.05, rng.uniform(-1, 1, (40, 3))])  # a blob and strays
    n = len(pts)
    pairs = cKDTree(pts).query_pairs(0.045, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    j = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    ref = csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    A = rg.neighbour_csr(pairs, n)
    assert np.array_equal(A.indptr, ref.indptr) and np.array_equal(A.indices, ref.indices)
    F = rng.normal(size=(n, 10))
    assert np.array_equal(A @ F, ref @ F)  # the same summation order: bit-identical sums
    for mp in (2, 4, 8):  # all-core, some border, many noise points
        assert np.array_equal(rg.dbscan(pts, 0.045, mp, pairs, A), rg.dbscan(pts, 0.045, mp))
    assert rg.neighbour_csr(np.zeros((0, 2), int), 0).shape == (0, 0)


def test_normals_of_a_plane_face_the_camera_and_eigvec_matches_eigh():
    rng = np.random.default_rng(1)
    u, v = rng.uniform(-0.3, 0.3, (2, 2000))
    n_true = np.array([0.2, -0.1, -1.0]) / np.linalg.norm([0.2, -0.1, -1.0])
    e1 = np.cross(n_true, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n_true, e1)
    pts = np.array([0.0, 0.0, 1.5]) + u[:, None] * e1 + v[:, None] * e2 + rng.normal(0, 0.002, (2000, 1)) * n_true
    nrm = rg.estimate_normals(pts, 0.045)
    c = nrm @ n_true  # n_true points back towards the camera at the origin
    assert np.median(c) > 0.998 and c.min() > 0.95, (np.median(c), c.min())
    C = rng.normal(size=(500, 3, 3))
    C = C @ C.transpose(0, 2, 1)
    C[:5] = np.diag([1.0, 1.0, 2.0])  # a degenerate (repeated smallest) eigenvalue
    v_ref = np.linalg.eigh(C)[1][:, :, 0]
    v = rg.smallest_eigvec(C)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    assert np.all(np.abs(np.sum(v[5:] * v_ref[5:], axis=1)) > 1 - 1e-9)
    assert np.allclose(np.einsum("nij,nj->ni", C[:5], v[:5]), v[:5], atol=1e-9)  # eigenvalue 1


def test_target_map_weight_cap_sets_how_fast_cells_follow_new_views():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.2, 0.2, (400, 3)) * [1.0, 1.0, 0.0] + [0.0, 0.0, 1.5]
    f = rg.Frame(0, pts, np.tile([0.0, 0.0, -1.0], (400, 1)), pts.mean(0), 400)
    shift = np.eye(4)
    shift[2, 3] = 0.003
    means = {}
    for cap in (1.0, 1e9):
        tmap = rg.TargetMap(0.01, cap)
        for _ in range(4):
            tmap.insert(f, np.eye(4))
        tmap.insert(f, shift)  # a later view 3 mm off
        means[cap] = tmap.points[:, 2].mean() - 1.5
    # capped at 1: the later view has (at least) half the weight; uncapped: a fifth
    assert 0.0014 < means[1.0] < 0.0031 and 0.0004 < means[1e9] < 0.0008, means


def test_target_map_merges_new_cells_in_key_order():
    """Views inserted one after another (uncapped weights) give the voxel means of all their points, keys sorted."""
    rng = np.random.default_rng(3)
    views = [rng.uniform(-0.2, 0.2, (n, 3)) + [0.0, 0.0, 1.5] for n in (800, 600, 900)]
    tmap = rg.TargetMap(0.02, 1e9)
    for p in views:
        tmap.insert(rg.Frame(0, p, np.tile([0.0, 0.0, -1.0], (len(p), 1)), p.mean(0), len(p)), np.eye(4))
    ref, _, cnt, keys = rg.voxel_down(np.vstack(views), 0.02)
    assert np.all(np.diff(tmap.keys) > 0) and np.array_equal(tmap.keys, keys)
    assert np.allclose(tmap.p, ref, atol=1e-12) and np.array_equal(tmap.w, cnt.astype(float))


def _plane(origin, u, v, n, size=0.2, step=0.01):
    a = np.arange(0.0, size, step)
    A, B = np.meshgrid(a, a)
    pts = np.asarray(origin) + A.reshape(-1, 1) * np.asarray(u) + B.reshape(-1, 1) * np.asarray(v)
    return pts, np.tile(np.asarray(n, float), (len(pts), 1))


def test_icp_normal_gate_keeps_the_far_side_of_a_thin_plate_off_its_near_side():
    """A map holding only a plate's near face (z = 0, normal +z) and two walls; the cloud also sees the
    plate's far face 2 cm behind (normal -z). Ungated, those points pull the pose onto the near face;
    with the normals compared (60 deg) the pose stays where the walls and the near face put it."""
    x, y, z = np.eye(3)
    faces = [_plane([0, 0, 0], x, y, z), _plane([0, 0, 0], y, z, x), _plane([0, 0, 0], x, z, y)]
    dst = np.vstack([f[0] for f in faces])
    dst_n = np.vstack([f[1] for f in faces])
    far, far_n = _plane([0, 0, -0.02], x, y, -z)
    src = np.vstack([dst, far])
    src_n = np.vstack([dst_n, far_n])
    tree = rg.cKDTree(dst)
    T0 = np.eye(4)
    T_free = rg.icp_point_to_plane(src, dst, dst_n, tree, T0, 0.04, 30)[0]
    T_gate = rg.icp_point_to_plane(src, dst, dst_n, tree, T0, 0.04, 30, src_nrm=src_n, normal_min_cos=0.5)[0]
    assert abs(T_free[2, 3]) > 0.003, T_free[:3, 3]  # pulled towards the near face
    assert np.linalg.norm(T_gate[:3, 3]) < 1e-4 and np.allclose(T_gate[:3, :3], np.eye(3), atol=1e-4)
