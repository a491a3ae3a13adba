"""ToF front end: HazCam clouds to Target-relative pose odometry, loop closures, range and bearing.

Per keyframe cloud (organized (171, 224, 3) float32 in H, NaN = no return): range gate, Euclidean
clusters (stray returns dropped), a 1 cm cloud with normals for ICP, FPFH features on a coarser
copy computed only when needed. Registration of the
current cloud (source) onto the reference keyframe (target) gives `T_ref_cur` (x_ref = T x_cur,
both in H at their own times), i.e. the Chaser's motion relative to the Target's geometric frame G.

Strategy (paper Sec. 3.2.2.1, TEASER++ in spirit):
0. scan-to-map (when the back end gives the reference pose T_GH_ref): point-to-plane ICP onto the
   accumulated voxel map of the Target in G (`TargetMap`), seeded by T_GH_ref @ prior; the
   odometry is T_GH_ref^-1 T_GH. Removes most of the Target-chain rotation drift (plant data:
   Target attitude median 29-37 -> 2-9 deg). Steps 1-2 are its fallback;
1. local: point-to-plane ICP seeded with the prior (constant-rate prediction: the last odometry);
2. if the local result fails its fitness test (fitness, rmse, jump from the prior): global
   registration over mutual-nearest FPFH correspondences, then ICP from that;
3. every `loop_closure_every` keyframes, a loop closure: a random one of the older keyframes the
   back end predicts to overlap (ICP from that prediction), or else a random older keyframe by
   the global way; kept only if ICP fitness is high (and enough TLS inliers for the global way).

Global solver: `gnc_tls` (default) prunes correspondences to a maximum pairwise-consistent set
(greedy clique on the length-preserving graph, as TEASER++ does exactly) and solves rotation and
translation by graduated non-convexity with a truncated least squares cost (Yang et al. 2020).
`ransac` is Open3D's correspondence RANSAC with a tight inlier distance. Measured on the
synthetic HazCam clouds of tests/flight (1.5 m range, 1 cm depth noise, 5 % flying pixels, 4 random
motions per case, 2 shared cores; matching included): at 5-20 deg both reach the same accuracy after
ICP (0.2-1.9 deg, sampling-limited), both fail some 40 deg cases; GNC-TLS took 13-37 ms, RANSAC
26-77 ms at 99.9 % confidence, and GNC-TLS is deterministic: hence the default. Global registration
is only the fallback and the loop-closure search; most keyframes need only the local ICP.
Voxel grids, clustering, normals and ICP are numpy / scipy (cKDTree), single-threaded: the
front end is bit-for-bit reproducible (Open3D's ICP, with its parallel reduction, was not: two
replays differed at 1e-17 after one registration, and the polhode amplified that). Open3D remains
for FPFH features (global registration and loop closures only).
Bad input never raises: it is rejected with a reason.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import open3d as o3d
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from flight.estimation.config import HazCamConfig, RegistrationConfig

reg = o3d.pipelines.registration


@dataclass
class Frame:
    """One processed cloud: downsampled points with normals (all in H); FPFH features and a k-d
    tree are built on first use (most keyframes need neither)."""

    t_ns: int
    pts: np.ndarray  # (N, 3) [m]
    nrm: np.ndarray  # (N, 3) unit normals, towards the camera
    centroid_H: np.ndarray  # (3,) [m] centroid of the cropped cloud
    n_raw: int  # points that passed the crop
    fpfh_radius_m: float = 0.1  # [m]
    voxel_m: float = 0.015  # [m] of `pts`; features use twice that
    _feats: np.ndarray | None = None
    _coarse: o3d.geometry.PointCloud | None = None
    _tree: cKDTree | None = None

    @property
    def pcd(self) -> o3d.geometry.PointCloud:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.pts))
        pcd.normals = o3d.utility.Vector3dVector(self.nrm)
        return pcd

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.pts, balanced_tree=False, compact_nodes=False)  # cheaper to build
        return self._tree

    def _make_coarse(self) -> None:
        # features on a coarser cloud (2 voxels): few hundred points, same geometry scale
        vox = 2.0 * self.voxel_m
        c = self.pcd.voxel_down_sample(vox)
        c.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * vox, max_nn=30))
        c.orient_normals_towards_camera_location(np.zeros(3))
        f = reg.compute_fpfh_feature(c, o3d.geometry.KDTreeSearchParamHybrid(radius=self.fpfh_radius_m, max_nn=60))
        self._coarse, self._feats = c, np.asarray(f.data).T.copy()

    @property
    def feats(self) -> np.ndarray:
        """(N, 33) FPFH descriptors of `coarse`, computed on first use."""
        if self._feats is None:
            self._make_coarse()
        return self._feats

    @property
    def coarse(self) -> o3d.geometry.PointCloud:
        if self._coarse is None:
            self._make_coarse()
        return self._coarse


@dataclass
class RegResult:
    """Registration of a source onto a target: x_target = T @ x_source."""

    ok: bool
    reason: str = ""
    T: np.ndarray = field(default_factory=lambda: np.eye(4))
    cov: np.ndarray = field(default_factory=lambda: np.eye(6))  # right perturbation [rot, trans]
    method: str = ""  # "icp", "global+icp"
    fitness: float = 0.0
    rmse_m: float = float("inf")
    n_corr: int = 0
    n_inliers: int = 0


@dataclass
class LoopClosure:
    ref_index: int  # keyframe index of the older frame
    result: RegResult


@dataclass
class FrameResult:
    """What the front end gives the back end for one keyframe cloud."""

    accepted: bool
    reason: str = ""
    t_ns: int = 0
    index: int = -1  # keyframe index (accepted frames only)
    ref_index: int = -1  # the keyframe the odometry is relative to (-1 for the first)
    odom: RegResult | None = None  # T_ref_cur in H
    loops: list[LoopClosure] = field(default_factory=list)
    centroid_H: np.ndarray | None = None  # [m]
    range_m: float = float("nan")
    bearing_H: np.ndarray | None = None  # unit vector in H
    n_points: int = 0
    elapsed_ms: float = 0.0  # host time of this call (for reports; not used in the estimate)


# ---------------------------------------------------------------- cloud preparation


def crop_cloud(cloud_H, cfg: RegistrationConfig, hazcam: HazCamConfig) -> tuple[np.ndarray | None, str]:
    """Validate an organized cloud and return the (N, 3) float64 points on the Target, or a reason."""
    if cloud_H is None:
        return None, "no cloud"
    try:
        arr = np.asarray(cloud_H)
    except Exception:  # noqa: BLE001 - anything unconvertible is bad input
        return None, "cloud is not an array"
    shape = (hazcam.height_px, hazcam.width_px, 3)
    if arr.shape != shape:
        return None, f"cloud shape {arr.shape}, expected {shape}"
    if not np.issubdtype(arr.dtype, np.floating):
        return None, f"cloud dtype {arr.dtype}, expected float"
    pts = arr.reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)].astype(np.float64)  # converted after the (cheaper) mask
    if pts.shape[0] == 0:
        return None, "cloud has no finite points"
    r = np.linalg.norm(pts, axis=1)
    lo = max(cfg.gate_min_m, hazcam.range_min_m)
    hi = min(cfg.gate_max_m, hazcam.range_max_m)
    pts = pts[(r >= lo) & (r <= hi)]
    if pts.shape[0] < cfg.min_points:
        return None, f"only {pts.shape[0]} points inside the range gate"
    return pts, ""


def voxel_down(pts: np.ndarray, voxel_m: float, nrm: np.ndarray | None = None):
    """Mean point (and summed normal) per cell of a fixed voxel grid (origin at 0), in key order:
    deterministic and independent of the cloud's extent. Returns (points, normal sums or None, counts)."""
    keys = np.floor(pts / voxel_m).astype(np.int64)
    key = (keys[:, 0] + (1 << 20)) << 42 | (keys[:, 1] + (1 << 20)) << 21 | (keys[:, 2] + (1 << 20))
    uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    out = np.stack([np.bincount(inv, pts[:, i], len(uk)) for i in range(3)], axis=1) / cnt[:, None]
    ns = None
    if nrm is not None:
        ns = np.stack([np.bincount(inv, nrm[:, i], len(uk)) for i in range(3)], axis=1)
    return out, ns, cnt, uk


def neighbour_csr(pairs: np.ndarray, n: int) -> csr_matrix:
    """Symmetric 0/1 adjacency of the (i < j) index pairs plus the diagonal, as CSR with each row's
    columns ascending: what csr_matrix((ones, (i, j))) builds, without its per-row index sort
    (one sort of the flat keys; the same structure, so products with it are bit-identical)."""
    a, b = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    key = np.sort(np.concatenate([a * n + b, b * n + a, np.arange(n, dtype=np.int64) * (n + 1)]))
    rows = key // n
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=ptr[1:])
    idx_t = np.int32 if n < 2**31 and len(key) < 2**31 else np.int64
    A = csr_matrix((np.ones(len(key)), (key - rows * n).astype(idx_t), ptr.astype(idx_t)), shape=(n, n))
    A.has_sorted_indices = True
    return A


def dbscan(
    pts: np.ndarray, eps: float, min_points: int, pairs: np.ndarray | None = None, adj: csr_matrix | None = None
) -> np.ndarray:
    """DBSCAN labels (-1 = noise): core points (>= min_points within eps, itself included) joined
    into components, border points take the lowest label of their core neighbours. `pairs`: the
    (i < j) index pairs within eps, if already known; `adj`: their `neighbour_csr`, if built."""
    n = len(pts)
    if pairs is None:
        pairs = cKDTree(pts).query_pairs(eps, output_type="ndarray")
    deg = np.bincount(pairs.ravel(), minlength=n) + 1
    core = deg >= min_points
    labels = np.full(n, -1)
    c0, c1 = core[pairs[:, 0]], core[pairs[:, 1]]
    # components of the core-core graph (symmetric: its strong components are the undirected ones;
    # numbered below by first point, so the library's own numbering does not matter)
    g = adj if adj is not None and core.all() else neighbour_csr(pairs[c0 & c1], n)
    _, comp = connected_components(g, directed=True, connection="strong")
    # number the components of core points in order of their first point
    cidx = np.flatnonzero(core)
    _, first = np.unique(comp[cidx], return_index=True)
    order = np.argsort(first, kind="stable")
    remap = np.full(comp.max() + 1, -1)
    remap[np.unique(comp[cidx])[order]] = np.arange(len(order))
    labels[cidx] = remap[comp[cidx]]
    e = np.vstack([pairs[~c0 & c1], pairs[c0 & ~c1][:, ::-1]])  # directed edges (i, j): border i next to core j
    if len(e):
        big = np.iinfo(np.int64).max
        lab = np.full(n, big)
        np.minimum.at(lab, e[:, 0], labels[e[:, 1]])
        labels[lab < big] = lab[lab < big]
    return labels


def smallest_eigvec(C: np.ndarray) -> np.ndarray:
    """Unit eigenvectors of the smallest eigenvalue of symmetric 3x3 matrices C (N, 3, 3): the
    eigenvalue in closed form (trigonometric), the vector as the longest cross product of two rows
    of C - lambda I (4x faster than batched eigh); eigh for the (near-)degenerate ones."""
    n = len(C)
    a, b, c = C[:, 0, 0], C[:, 1, 1], C[:, 2, 2]
    q = (a + b + c) / 3.0
    p1 = C[:, 0, 1] ** 2 + C[:, 1, 2] ** 2 + C[:, 0, 2] ** 2
    p = np.sqrt(np.maximum(((a - q) ** 2 + (b - q) ** 2 + (c - q) ** 2 + 2.0 * p1) / 6.0, 1e-300))
    Bm = (C - q[:, None, None] * np.eye(3)) / p[:, None, None]
    phi = np.arccos(np.clip(np.linalg.det(Bm) / 2.0, -1.0, 1.0)) / 3.0
    lam = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    M = C - lam[:, None, None] * np.eye(3)
    cands = np.stack([np.cross(M[:, 0], M[:, 1]), np.cross(M[:, 0], M[:, 2]), np.cross(M[:, 1], M[:, 2])], axis=1)
    ln = np.linalg.norm(cands, axis=2)
    i = np.argmax(ln, axis=1)
    best = ln[np.arange(n), i]
    v = cands[np.arange(n), i] / np.maximum(best, 1e-300)[:, None]
    bad = best <= 1e-10 * p**2
    if bad.any():
        v[bad] = np.linalg.eigh(C[bad])[1][:, :, 0]
    return v


def estimate_normals(
    pts: np.ndarray, radius_m: float, pairs: np.ndarray | None = None, adj: csr_matrix | None = None
) -> np.ndarray:
    """Unit normals: smallest principal direction of each point's neighbours within radius_m
    (itself included), oriented towards the camera at the origin. `pairs`: the (i < j) index pairs
    within radius_m, if already known (the clustering's), `adj` their `neighbour_csr`; sums over
    them, no k-NN query."""
    n = len(pts)
    if adj is None:
        if pairs is None:
            pairs = cKDTree(pts).query_pairs(radius_m, output_type="ndarray")
        adj = neighbour_csr(pairs, n)
    A = adj
    x = pts - pts.mean(axis=0)  # centred: the sums below stay well conditioned
    iu = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    S = A @ np.column_stack([np.ones(n), x] + [x[:, a] * x[:, b] for a, b in iu])  # neighbourhood sums
    cnt, s1 = S[:, 0], S[:, 1:4]
    s2 = np.empty((n, 3, 3))
    for c, (a, b) in enumerate(iu):
        s2[:, a, b] = s2[:, b, a] = S[:, 4 + c]
    mean = s1 / cnt[:, None]
    cov = s2 / cnt[:, None, None] - mean[:, :, None] * mean[:, None, :]
    nrm = smallest_eigvec(cov)
    nrm[np.sum(nrm * pts, axis=1) > 0] *= -1.0  # towards the camera at the origin
    few = cnt < 3
    nrm[few] = -pts[few] / np.linalg.norm(pts[few], axis=1, keepdims=True)
    return nrm


def prepare(t_ns: int, pts: np.ndarray, cfg: RegistrationConfig) -> tuple[Frame | None, str]:
    """Cluster, (optionally) downsample, estimate normals; FPFH features are computed lazily.

    ICP runs on `icp_voxel_m` points (0: the full-resolution cloud). Measured on the plant's
    clouds (40 s of the case study, 1 s pairs): a 1.5 cm ICP voxel and dropping clusters under
    10 % of the largest (the panel seen edge-on, the antenna) biased the turn about the
    boresight (0.87 deg rms about z); 1 cm and keeping clusters down to 2 % give 0.22 deg rms
    per axis with no bias. All steps are numpy / scipy (deterministic, single-threaded)."""
    p = voxel_down(pts, cfg.icp_voxel_m)[0] if cfg.icp_voxel_m > 0 else np.asarray(pts, float)
    # clusters and normals on a coarse copy (one radius search serves both); each fine point
    # takes its nearest coarse point's normal (a 4.5 cm patch either way, at a fraction of the cost)
    coarse = voxel_down(p, cfg.voxel_m)[0]
    ctree = cKDTree(coarse)
    _, nn = ctree.query(p, k=1)
    pairs = ctree.query_pairs(cfg.normal_radius_m, output_type="ndarray")
    adj = neighbour_csr(pairs, len(coarse))
    if cfg.cluster and len(p) > 0:
        same = abs(cfg.cluster_eps_m - cfg.normal_radius_m) < 1e-12
        labels = dbscan(coarse, cfg.cluster_eps_m, 4, pairs if same else None, adj if same else None)
        if labels.size and labels.max() >= 0:
            # keep every sizeable cluster: thin parts (the boom) can split the Target in two, and
            # picking only the largest would flip between bus and panel; stray returns are tiny
            sizes = np.bincount(labels[labels >= 0])
            big = np.isin(labels, np.flatnonzero(sizes >= cfg.cluster_min_fraction * sizes.max()))
            keep = big[nn]
            p, nn = p[keep], nn[keep]
    n = len(p)
    if n < cfg.min_points:
        return None, f"only {n} points after downsampling and clustering"
    cn = estimate_normals(coarse, cfg.normal_radius_m, pairs, adj)
    f = Frame(t_ns, p, cn[nn], p.mean(axis=0), pts.shape[0], cfg.fpfh_radius_voxels * cfg.voxel_m, cfg.voxel_m)
    return f, ""


# ---------------------------------------------------------------- robust global registration


def mutual_matches(feat_src: np.ndarray, feat_dst: np.ndarray) -> np.ndarray:
    """(K, 2) index pairs (src, dst) that are mutual nearest neighbours in feature space."""
    if len(feat_src) == 0 or len(feat_dst) == 0:
        return np.zeros((0, 2), int)
    _, nn_sd = cKDTree(feat_dst).query(feat_src, k=1)
    _, nn_ds = cKDTree(feat_src).query(feat_dst, k=1)
    src_idx = np.arange(len(feat_src))
    keep = nn_ds[nn_sd] == src_idx
    return np.stack([src_idx[keep], nn_sd[keep]], axis=1)


def max_consistent_set(a: np.ndarray, b: np.ndarray, eps: float, n_seeds: int = 12) -> np.ndarray:
    """Indices of a large pairwise length-consistent set: | |a_i - a_j| - |b_i - b_j| | <= 2 eps.

    A rigid motion preserves distances, so true correspondences form a clique in this graph;
    a greedy clique grown from the highest-degree seeds approximates TEASER++'s maximum clique.
    """
    n = len(a)
    if n < 3:
        return np.arange(n)
    da = np.linalg.norm(a[:, None] - a[None], axis=2)
    db = np.linalg.norm(b[:, None] - b[None], axis=2)
    adj = np.abs(da - db) <= 2.0 * eps
    np.fill_diagonal(adj, False)
    deg = adj.sum(axis=1)
    order = np.argsort(-deg, kind="stable")
    best = np.zeros(0, int)
    for seed in order[:n_seeds]:
        if deg[seed] + 1 <= len(best):
            break
        cand = np.flatnonzero(adj[seed])
        cand = cand[np.argsort(-deg[cand], kind="stable")]
        clique = [seed]
        mask = adj[seed].copy()
        for v in cand:
            if mask[v]:
                clique.append(v)
                mask &= adj[v]
        if len(clique) > len(best):
            best = np.array(clique)
    return best


def weighted_horn(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum w_i |b_i - R a_i - t|^2 (Umeyama/Kabsch, proper rotation)."""
    ws = w.sum()
    if ws <= 0:
        return np.eye(3), np.zeros(3)
    ca = (w[:, None] * a).sum(0) / ws
    cb = (w[:, None] * b).sum(0) / ws
    H = ((a - ca) * w[:, None]).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


def gnc_tls(a: np.ndarray, b: np.ndarray, c_bar: float, factor: float = 1.4, max_iters: int = 100):
    """Graduated non-convexity for truncated least squares (Yang, Antonante, Tzoumas, Carlone 2020).

    Minimises sum_i min(|b_i - R a_i - t|^2 / c_bar^2, 1) starting from the convex surrogate and
    tightening it by `factor` per iteration. Returns (R, t, weights in [0, 1]).
    """
    w = np.ones(len(a))
    R, t = weighted_horn(a, b, w)
    r2 = np.sum((b - a @ R.T - t) ** 2, axis=1)
    c2 = c_bar * c_bar
    rmax = r2.max()
    if rmax <= c2:
        return R, t, w
    mu = c2 / max(2.0 * rmax - c2, 1e-12)
    for _ in range(max_iters):
        hi = (mu + 1.0) / mu * c2
        lo = mu / (mu + 1.0) * c2
        w_new = np.zeros_like(w)
        w_new[r2 <= lo] = 1.0
        mid = (r2 > lo) & (r2 < hi)
        w_new[mid] = c_bar * np.sqrt(mu * (mu + 1.0)) / np.sqrt(r2[mid]) - mu
        if w_new.sum() < 3:
            break
        w = w_new
        R, t = weighted_horn(a, b, w)
        r2 = np.sum((b - a @ R.T - t) ** 2, axis=1)
        if np.sum(w * (1.0 - w)) < 1e-6 and mu > 1.0:
            break
        mu *= factor
    w = (r2 <= c2).astype(float)
    if w.sum() >= 3:
        R, t = weighted_horn(a, b, w)
    return R, t, w


def _to_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def global_register(src: Frame, dst: Frame, cfg: RegistrationConfig) -> RegResult:
    """Correspondence-based registration (no prior). `x_dst = T x_src` on success."""
    pairs = mutual_matches(src.feats, dst.feats)
    n_corr = len(pairs)
    if n_corr < cfg.min_inliers:
        return RegResult(False, f"{n_corr} feature matches < {cfg.min_inliers}", n_corr=n_corr)
    a = np.asarray(src.coarse.points)[pairs[:, 0]]
    b = np.asarray(dst.coarse.points)[pairs[:, 1]]
    if cfg.global_method == "ransac":
        corr = o3d.utility.Vector2iVector(pairs.astype(np.int32))
        res = reg.registration_ransac_based_on_correspondence(
            src.coarse,
            dst.coarse,
            corr,
            cfg.noise_bound_m,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(cfg.noise_bound_m),
            ],
            reg.RANSACConvergenceCriteria(100000, 0.999),
        )
        T = np.asarray(res.transformation)
        r = np.linalg.norm(b - a @ T[:3, :3].T - T[:3, 3], axis=1)
        n_in = int(np.sum(r <= cfg.noise_bound_m))
    else:
        keep = max_consistent_set(a, b, cfg.noise_bound_m)
        if len(keep) < cfg.min_inliers:
            return RegResult(False, f"consistent set {len(keep)} < {cfg.min_inliers}", n_corr=n_corr)
        R, t, w = gnc_tls(a[keep], b[keep], cfg.noise_bound_m, cfg.gnc_factor, cfg.gnc_max_iters)
        T = _to_T(R, t)
        r = np.linalg.norm(b - a @ R.T - t, axis=1)
        n_in = int(np.sum(r <= cfg.noise_bound_m))
    if n_in < cfg.min_inliers:
        return RegResult(False, f"{n_in} TLS inliers < {cfg.min_inliers}", T=T, n_corr=n_corr, n_inliers=n_in)
    return RegResult(True, "", T=T, method="global", n_corr=n_corr, n_inliers=n_in)


# ---------------------------------------------------------------- local refinement


def rotation_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint of SE(3) for tangent order [rot, trans]."""
    R, p = T[:3, :3], T[:3, 3]
    px = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = px @ R
    return A


def _jacobian(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Rows [p x n, n] of the point-to-plane residual's Jacobian (np.cross is slow on small arrays)."""
    J = np.empty((len(p), 6))
    J[:, 0] = p[:, 1] * n[:, 2] - p[:, 2] * n[:, 1]
    J[:, 1] = p[:, 2] * n[:, 0] - p[:, 0] * n[:, 2]
    J[:, 2] = p[:, 0] * n[:, 1] - p[:, 1] * n[:, 0]
    J[:, 3:] = n
    return J


def point_to_plane_information(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Information (unit noise) of the point-to-plane residuals n . (p - q), p the transformed
    source points, n the target normals, for a left perturbation [rot, trans] in the target frame.
    Unlike a point-to-point information it shows the directions plane-on-plane ICP cannot see
    (e.g. a turn about the normal of a single face)."""
    if len(p) == 0:
        return np.zeros((6, 6))
    J = _jacobian(p, n)
    return J.T @ J


def se3_step(x: np.ndarray) -> np.ndarray:
    """SE(3) of a small [rot, trans] step (rotation by Rodrigues, translation added as is)."""
    T = np.eye(4)
    th = float(np.linalg.norm(x[:3]))
    K = np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
    if th < 1e-12:
        T[:3, :3] = np.eye(3) + K
    else:
        T[:3, :3] = np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K
    T[:3, 3] = x[3:]
    return T


def icp_point_to_plane(
    src: np.ndarray,
    dst: np.ndarray,
    dst_nrm: np.ndarray,
    tree: cKDTree,
    T0: np.ndarray,
    max_dist: float,
    max_iters: int,
    tol: float = 1e-6,
    step_tol: float = 5e-4,
    src_nrm: np.ndarray | None = None,
    normal_min_cos: float = -1.0,
) -> tuple[np.ndarray, float, float, np.ndarray, np.ndarray]:
    """Point-to-plane ICP (Gauss-Newton on n . (T p - q), nearest neighbours within max_dist).

    Numpy and a scipy k-d tree, single-threaded: bit-for-bit reproducible (Open3D's parallel
    reduction is not). Stops when fitness and rmse change by less than `tol` (relative) or the
    step is below `step_tol` (0.03 deg, 0.5 mm: below the registration noise; nearest-neighbour
    switching makes later steps jitter at about that size instead of converging).
    With `src_nrm` (unit source normals) a pair counts only if the normals, turned by T, agree within
    arccos(`normal_min_cos`): a point on the far side of a thin part (the solar array, 2 cm) is not
    matched to the near side's cells.
    Returns (T, fitness, inlier rmse [m], transformed inliers, their target normals)."""
    T = np.asarray(T0, float).copy()
    prev = None
    n_src = max(len(src), 1)
    gate = src_nrm is not None and normal_min_cos > -1.0

    def pairs(p, T):
        d, j = tree.query(p, k=1, distance_upper_bound=max_dist)
        m = np.isfinite(d)
        if gate and m.any():
            ok = np.sum((src_nrm[m] @ T[:3, :3].T) * dst_nrm[j[m]], axis=1) >= normal_min_cos
            m[np.flatnonzero(m)[~ok]] = False
        return d, j, m

    for it in range(max_iters + 1):
        p = src @ T[:3, :3].T + T[:3, 3]
        d, j, m = pairs(p, T)
        pm, q, nq = p[m], dst[j[m]], dst_nrm[j[m]]
        fit = m.sum() / n_src
        rmse = float(np.sqrt(np.mean(d[m] ** 2))) if m.any() else float("inf")
        if it == max_iters or m.sum() < 6:
            break
        if prev is not None and abs(prev[0] - fit) <= tol * max(fit, 1e-12) and abs(prev[1] - rmse) <= tol * rmse:
            break
        prev = (fit, rmse)
        r = np.sum((pm - q) * nq, axis=1)
        J = _jacobian(pm, nq)
        try:
            x = np.linalg.solve(J.T @ J, -J.T @ r)
        except np.linalg.LinAlgError:
            break
        T = se3_step(x) @ T
        if np.linalg.norm(x) < step_tol:
            p = src @ T[:3, :3].T + T[:3, 3]
            d, j, m = pairs(p, T)
            pm, nq = p[m], dst_nrm[j[m]]
            fit = m.sum() / n_src
            rmse = float(np.sqrt(np.mean(d[m] ** 2))) if m.any() else float("inf")
            break
    return T, float(fit), rmse, pm, nq


def icp_refine(
    src: Frame,
    dst: Frame,
    T0: np.ndarray,
    cfg: RegistrationConfig,
    hazcam: HazCamConfig,
    max_iters: int | None = None,
) -> RegResult:
    """Point-to-plane ICP from T0 with the fitness test; covariance from the ICP information."""
    gate = cfg.icp_normal_max_angle_deg > 0
    T, fit, rmse, p, n = icp_point_to_plane(
        src.pts,
        dst.pts,
        dst.nrm,
        dst.tree,
        T0,
        cfg.icp_max_dist_m,
        max_iters or cfg.icp_max_iters,
        step_tol=cfg.icp_step_tol,
        src_nrm=src.nrm if gate else None,
        normal_min_cos=float(np.cos(np.radians(cfg.icp_normal_max_angle_deg))) if gate else -1.0,
    )
    out = RegResult(False, "", T=T, method="icp", fitness=fit, rmse_m=rmse, n_inliers=len(p))
    if fit < cfg.icp_fitness_min:
        out.reason = f"ICP fitness {fit:.2f} < {cfg.icp_fitness_min}"
        return out
    if rmse > cfg.icp_rmse_max_m:
        out.reason = f"ICP rmse {rmse:.4f} m > {cfg.icp_rmse_max_m}"
        return out
    info = point_to_plane_information(p, n)
    sigma = max(rmse, hazcam.range_sigma_m)
    try:
        cov_left = cfg.icp_cov_inflation * sigma**2 * np.linalg.inv(info + 1e-12 * np.eye(6))  # left, dst frame
    except np.linalg.LinAlgError:
        out.reason = "ICP information singular (degenerate geometry)"
        return out
    Ad = _adjoint(np.linalg.inv(T))
    cov = Ad @ cov_left @ Ad.T
    floor = np.r_[[cfg.odom_sigma_rot_floor_rad**2] * 3, [cfg.odom_sigma_trans_floor_m**2] * 3]
    out.cov = 0.5 * (cov + cov.T) + np.diag(floor)
    out.ok = True
    return out


def register(
    src: Frame,
    dst: Frame,
    cfg: RegistrationConfig,
    hazcam: HazCamConfig,
    prior: np.ndarray | None = None,
) -> RegResult:
    """Local ICP from `prior` when given; global registration + ICP when that fails."""
    reasons = []
    if prior is not None:
        r = icp_refine(src, dst, prior, cfg, hazcam)
        if r.ok:
            jump = rotation_angle(prior[:3, :3].T @ r.T[:3, :3])
            if np.degrees(jump) <= cfg.prior_max_jump_deg:
                return r
            r.ok, r.reason = False, f"ICP moved {np.degrees(jump):.1f} deg from the prior"
        reasons.append(r.reason)
    g = global_register(src, dst, cfg)
    if not g.ok:
        reasons.append(g.reason)
        return RegResult(False, "; ".join(reasons), n_corr=g.n_corr, n_inliers=g.n_inliers)
    r = icp_refine(src, dst, g.T, cfg, hazcam)
    r.method, r.n_corr = "global+icp", g.n_corr
    if r.ok and prior is not None:
        jump = np.degrees(rotation_angle(prior[:3, :3].T @ r.T[:3, :3]))
        if jump > cfg.prior_max_jump_deg:  # a tumble is smooth: a far-off global answer is a false match
            r.ok = False
            r.reason = f"global result {jump:.1f} deg from the prior"
    if not r.ok:
        reasons.append(r.reason)
        r.reason = "; ".join(reasons)
    r.n_inliers = g.n_inliers
    return r


# ---------------------------------------------------------------- scan-to-map


class TargetMap:
    """Accumulated model of the Target in its geometric frame G: a voxel map of registered clouds.

    Each accepted keyframe cloud is inserted at the back end's estimate of its pose T_GH (after
    the graph update); points and normals are averaged per `voxel_m` cell of a fixed grid, so the
    map's size is bounded by the Target's surface area. Registering each new cloud against this
    map (instead of only against the previous keyframe) ties it to every earlier view of the same
    faces: the Target-chain rotation no longer random-walks with the number of keyframes.
    A cell's weight is capped at `max_weight` insertions (a running mean up to there, then an
    exponential one): later views, inserted at better-smoothed poses, keep refining the map.
    Normals are kept unsigned-consistent by orienting them towards the inserting camera; a cell
    whose averaged normal is short (two sides of a thin panel) is left out of the ICP target.
    """

    def __init__(self, voxel_m: float = 0.01, max_weight: float = 1.0):
        self.voxel_m = float(voxel_m)
        self.max_weight = float(max_weight)
        self.keys = np.zeros(0, np.int64)
        self.p = np.zeros((0, 3))  # mean point per cell [m]
        self.n = np.zeros((0, 3))  # mean (unnormalised) normal per cell
        self.w = np.zeros(0)
        self.n_inserted = 0
        self._target: tuple | None = None  # (points, normals, tree) of the ICP target

    def __len__(self) -> int:
        return len(self.points)

    def insert(self, frame: Frame, T_GH: np.ndarray) -> None:
        pts = frame.pts @ T_GH[:3, :3].T + T_GH[:3, 3]
        nrm = frame.nrm @ T_GH[:3, :3].T
        flip = np.sum(nrm * (T_GH[:3, 3] - pts), axis=1) < 0
        nrm[flip] *= -1.0
        pv, ns, cnt, uk = voxel_down(pts, self.voxel_m, nrm)
        nv = ns / cnt[:, None]
        c = cnt.astype(float)
        pos = np.searchsorted(self.keys, uk)
        found = np.zeros(len(uk), bool)
        if len(self.keys):
            found = self.keys[np.minimum(pos, len(self.keys) - 1)] == uk
        i = pos[found]
        w_old = np.minimum(self.w[i], self.max_weight)
        tot = w_old + c[found]
        self.p[i] = (w_old[:, None] * self.p[i] + c[found, None] * pv[found]) / tot[:, None]
        self.n[i] = (w_old[:, None] * self.n[i] + c[found, None] * nv[found]) / tot[:, None]
        self.w[i] = tot
        new = ~found
        if new.any():
            at = pos[new]  # where the new (sorted, distinct) keys go: the arrays stay in key order
            self.keys = np.insert(self.keys, at, uk[new])
            self.p = np.insert(self.p, at, pv[new], axis=0)
            self.n = np.insert(self.n, at, nv[new], axis=0)
            self.w = np.insert(self.w, at, c[new])
        self.n_inserted += 1
        self._target = None

    def _icp_target(self) -> tuple:
        if self._target is None:
            ln = np.linalg.norm(self.n, axis=1)
            keep = ln > 0.5
            pts = self.p[keep]
            # built between keyframes (Slam defers the map update): compact nodes cost ~0.8 ms more to
            # build and save ~6 % per query (measured on the map of a recorded case study)
            tree = cKDTree(pts, balanced_tree=False, compact_nodes=True) if len(pts) else None
            self._target = (pts, self.n[keep] / ln[keep, None], tree)
        return self._target

    def prepare_target(self) -> None:
        """Build the ICP target (points, normals, k-d tree) now rather than at the next registration."""
        self._icp_target()

    @property
    def points(self) -> np.ndarray:
        """(M, 3) [m] the cells with consistent normals (the ICP target), in G."""
        return self._icp_target()[0]

    @property
    def normals(self) -> np.ndarray:
        return self._icp_target()[1]

    @property
    def pcd(self) -> o3d.geometry.PointCloud:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
        pcd.normals = o3d.utility.Vector3dVector(self.normals)
        return pcd

    def as_frame(self) -> Frame:
        pts, nrm, tree = self._icp_target()
        f = Frame(0, pts, nrm, pts.mean(axis=0), len(pts))
        f._tree = tree
        return f


def register_to_map(
    frame: Frame, tmap: TargetMap, T0_GH: np.ndarray, cfg: RegistrationConfig, hazcam: HazCamConfig
) -> RegResult:
    """ICP of a cloud (H) onto the map (G) from the predicted pose T0_GH: returns T_GH (x_G = T x_H).
    The source is thinned to `map_icp_voxel_m` (the dense map carries the surface detail)."""
    src = frame
    if cfg.map_icp_voxel_m > cfg.icp_voxel_m:
        p, ns, _, _ = voxel_down(frame.pts, cfg.map_icp_voxel_m, frame.nrm)
        ln = np.linalg.norm(ns, axis=1, keepdims=True)
        src = Frame(frame.t_ns, p, ns / np.maximum(ln, 1e-12), frame.centroid_H, frame.n_raw)
    if len(tmap) < cfg.min_points:
        return RegResult(False, f"only {len(tmap)} map points")
    r = icp_refine(src, tmap.as_frame(), T0_GH, cfg, hazcam)
    r.method = "map"
    if r.ok:
        jump = np.degrees(rotation_angle(T0_GH[:3, :3].T @ r.T[:3, :3]))
        if jump > cfg.prior_max_jump_deg:
            r.ok, r.reason = False, f"map ICP moved {jump:.1f} deg from the prediction"
    return r


# ---------------------------------------------------------------- the front end


class TofFrontEnd:
    """Keyframe-to-keyframe ToF odometry with a constant-rate prior and random loop closures.

    Input: one cloud per keyframe (`process`). Output: `FrameResult`. State: the accepted
    keyframes (features kept for loop closures, bounded), the last accepted relative motion
    (the prior of the next one), a seeded RNG. A frame whose odometry fails is rejected and
    the next one is registered against the same reference with a proportionally longer prior.
    """

    def __init__(self, cfg: RegistrationConfig | None = None, hazcam: HazCamConfig | None = None):
        self.cfg = cfg or RegistrationConfig()
        self.hazcam = hazcam or HazCamConfig()
        self.keyframes: dict[int, Frame] = {}
        self.last_index = -1
        self._last_step: np.ndarray | None = None  # T_ref_cur of the last accepted odometry
        self._last_dt_ns = 0
        self._rng = np.random.default_rng(self.cfg.seed)
        self.rejected = 0
        self.map = TargetMap(self.cfg.map_voxel_m, self.cfg.map_max_weight) if self.cfg.scan_to_map else None
        self.map_used = 0  # odometry measurements that came from the scan-to-map registration

    def insert_map(self, index: int, T_GH: np.ndarray) -> None:
        """Add accepted keyframe `index` to the Target map at the back end's pose estimate T_GH."""
        if self.map is not None and index in self.keyframes:
            self.map.insert(self.keyframes[index], np.asarray(T_GH, float))

    def _prior(self, t_ns: int) -> np.ndarray | None:
        if self._last_step is None or self.last_index < 0 or self._last_dt_ns <= 0:
            return np.eye(4) if self.last_index >= 0 else None
        ref = self.keyframes[self.last_index]
        n = (t_ns - ref.t_ns) / self._last_dt_ns
        if abs(n - 1.0) < 1e-6:
            return self._last_step
        # the constant-rate step to the power n on SE(3) (the camera circles the Target: not linear)
        import gtsam

        xi = gtsam.Pose3.Logmap(gtsam.Pose3(self._last_step))
        return gtsam.Pose3.Expmap(n * xi).matrix()

    def process(
        self,
        t_ns: int,
        cloud_H,
        prior: np.ndarray | None = None,
        loop_priors: dict | None = None,
        T_GH_ref: np.ndarray | None = None,
        cfg: RegistrationConfig | None = None,
    ) -> FrameResult:
        """Register one keyframe cloud. Never raises: a failure is a rejected result.
        `cfg`: this keyframe's registration settings instead of the front end's (a degraded keyframe's,
        `degraded_registration`); the frame is prepared with the front end's own either way.

        `loop_priors` {keyframe index: predicted T_old_cur (H)}: older keyframes the back end
        predicts to overlap; a loop closure is then tried locally (ICP from that prediction)
        instead of by features against a random keyframe.
        `T_GH_ref`: the back end's pose of the reference (last) keyframe in G. With it and a
        non-empty map, the cloud is registered against the map (scan-to-map, seeded by
        T_GH_ref @ prior) and the odometry is T_GH_ref^-1 T_GH; the keyframe-to-keyframe
        registration is the fallback."""
        t0 = time.perf_counter()
        try:
            out = self._process(t_ns, cloud_H, prior, loop_priors, T_GH_ref, cfg)
        except Exception as exc:  # noqa: BLE001 - flight code must not raise into the executive
            out = FrameResult(False, f"front end error: {type(exc).__name__}: {exc}", t_ns=t_ns)
        if not out.accepted:
            self.rejected += 1
        out.elapsed_ms = (time.perf_counter() - t0) * 1e3
        return out

    def _process(
        self, t_ns: int, cloud_H, prior: np.ndarray | None, loop_priors: dict | None = None, T_GH_ref=None,
        reg_cfg: RegistrationConfig | None = None,
    ) -> FrameResult:
        pts, why = crop_cloud(cloud_H, self.cfg, self.hazcam)
        if pts is None:
            return FrameResult(False, why, t_ns=t_ns)
        frame, why = prepare(t_ns, pts, self.cfg)
        cfg = self.cfg if reg_cfg is None else reg_cfg
        if frame is None:
            return FrameResult(False, why, t_ns=t_ns)
        if self.last_index >= 0 and t_ns <= self.keyframes[self.last_index].t_ns:
            return FrameResult(False, "cloud not newer than the last keyframe", t_ns=t_ns)
        c = frame.centroid_H
        rng = float(np.linalg.norm(c))
        out = FrameResult(
            True, "", t_ns=t_ns, centroid_H=c, range_m=rng, bearing_H=c / rng, n_points=len(frame.pts)
        )
        if self.last_index < 0:
            out.index = self._add_keyframe(frame)
            return out
        ref = self.keyframes[self.last_index]
        guess = prior if prior is not None else self._prior(t_ns)
        odom = None
        if T_GH_ref is not None and self.map is not None and len(self.map) >= cfg.min_points and guess is not None:
            T_GH_ref = np.asarray(T_GH_ref, float)
            m = register_to_map(frame, self.map, T_GH_ref @ guess, cfg, self.hazcam)
            if m.ok:
                m.T = np.linalg.inv(T_GH_ref) @ m.T  # right perturbation of T_GH = that of T_ref_cur
                odom = m
                self.map_used += 1
        if odom is None:
            odom = register(frame, ref, cfg, self.hazcam, guess)
        if not odom.ok:
            return FrameResult(False, f"odometry failed: {odom.reason}", t_ns=t_ns, odom=odom)
        out.odom, out.ref_index = odom, self.last_index
        self._last_step = odom.T
        self._last_dt_ns = t_ns - ref.t_ns
        out.index = self._add_keyframe(frame)
        if cfg.loop_closure_every > 0 and out.index % cfg.loop_closure_every == 0:
            guided = {k: T for k, T in (loop_priors or {}).items() if k in self.keyframes}
            guided = {k: T for k, T in guided.items() if k <= out.index - cfg.loop_closure_min_age}
            if guided:
                # a random one of the older keyframes that the estimate says look the same way
                k = int(self._rng.choice(sorted(guided)))
                lc = self.try_loop_closure(frame, self.keyframes[k], guided[k])
            else:
                old = [k for k in self.keyframes if k <= out.index - cfg.loop_closure_min_age]
                k = int(self._rng.choice(old)) if old else -1
                lc = self.try_loop_closure(frame, self.keyframes[k]) if old else None
            if lc is not None:
                out.loops.append(LoopClosure(k, lc))
        return out

    def degraded_registration(self, map_icp_voxel_m: float, icp_max_iters: int,
                              loop_closures: bool) -> RegistrationConfig:  # fmt: skip
        """The front end's settings for a degraded keyframe: the scan-to-map ICP source thinned to
        `map_icp_voxel_m`, at most `icp_max_iters` ICP iterations, loop closures off unless kept."""
        return replace(self.cfg, map_icp_voxel_m=max(self.cfg.map_icp_voxel_m, map_icp_voxel_m),
                       icp_max_iters=min(self.cfg.icp_max_iters, icp_max_iters),
                       loop_closure_every=self.cfg.loop_closure_every if loop_closures else 0)  # fmt: skip

    def try_loop_closure(self, cur: Frame, old: Frame, prior: np.ndarray | None = None) -> RegResult | None:
        g = global_register(cur, old, self.cfg) if prior is None else RegResult(True, T=prior)
        if not g.ok or (prior is None and g.n_inliers < self.cfg.loop_closure_min_inliers):
            return None
        r = icp_refine(cur, old, g.T, self.cfg, self.hazcam)
        if not r.ok or r.fitness < self.cfg.loop_closure_min_fitness:
            return None
        if prior is not None:
            if np.degrees(rotation_angle(prior[:3, :3].T @ r.T[:3, :3])) > self.cfg.prior_max_jump_deg:
                return None
        r.method, r.n_corr, r.n_inliers = "loop", g.n_corr, g.n_inliers
        return r

    def _add_keyframe(self, frame: Frame) -> int:
        self.last_index += 1
        self.keyframes[self.last_index] = frame
        while len(self.keyframes) > self.cfg.max_keyframes_kept:
            del self.keyframes[min(self.keyframes)]
        return self.last_index
