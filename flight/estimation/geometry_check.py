"""Known Target geometry as a disambiguation and check of the polhode's principal axes.

A DEPARTURE from the paper (Sec. 3.2.3), declared: the paper's estimator is the factor graph and
the polhode analysis, and they stay so. The polhode gives R_GP only up to the 180 deg turns about
the principal axes (the Klein group; no angular-velocity history resolves them, see polhode.py),
and the range-bearing/Eq. 18 chain leaves the Target CoM in G (t_GT) weakly determined while the
Chaser barely moves. The Target's virtual geometry is known onboard (`assets/target_envisat.yaml`,
primitives in T, the planner reads it too), so:
1. for each of the four sign variants K of R_GP, the implied R_GT = R_GP K R_TP^T places the
   accumulated G-frame map (registration.TargetMap) in T; the translation t_GT is fitted by
   Gauss-Newton on the point-to-surface distance (truncated at `clip_m`);
2. the variant with the lowest truncated cost is the sign convention (the Target is strongly
   asymmetric along x: the solar array beyond -x, the antenna on +z);
3. its t_GT, with a covariance from the fit, can be given to the graph as a prior on T_GT;
4. (SlamConfig.geometry_refine_minor_turn_deg, on by default) the one angle a near-symmetric body
   leaves weakly determined, R_GP's turn about the minor axis, is searched by the same cost
   (`refine_minor_axis_turn`); the minor axis and the other angles stay the polhode's;
5. (SlamConfig.geometry_model_tie) each keyframe's cloud is registered to the geometry itself
   (`register_to_model`), and the Target CoM it places in the camera frame ties the Chaser to the
   Target around the G chain's drift;
6. (SlamConfig.geometry_acquire_s) the first pose of T in G for those ties is searched from the map
   alone (`search_pose`), before any principal axes. The axes output stays the polhode's.
Inputs: points in G (or H), candidate rotations or a seed pose. Outputs: `GeometryFit`, `ModelFit`.
Pure computation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flight.estimation.graph import skew
from flight.estimation.polhode import KLEIN
from flight.estimation.registration import se3_step
from flight.planning.geometry import TargetGeometry, union_sdf


@dataclass
class GeometryFit:
    ok: bool
    reason: str = ""
    variant: int = 0  # index into polhode.KLEIN (in P) of the chosen sign convention
    R_GT: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_GT: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m] Target CoM in G
    cov_t_GT: np.ndarray = field(default_factory=lambda: np.eye(3))  # [m^2]
    costs: np.ndarray = field(default_factory=lambda: np.zeros(4))  # truncated mean distance [m] per variant
    rmse_m: float = float("nan")  # of the inliers of the chosen variant


def surface_distance(geom: TargetGeometry, p_T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance [m] of points in T to the Target's surface (union of primitives) and its
    gradient in T (unit normal of the nearest primitive)."""
    return union_sdf(geom, np.asarray(p_T, float))


def fit_translation(
    geom: TargetGeometry, p_G: np.ndarray, R_GT: np.ndarray, t0: np.ndarray, clip_m: float, iters: int = 20
) -> tuple[np.ndarray, float, np.ndarray, float]:
    """t_GT minimising the truncated squared surface distance of R_TG (p_G - t_GT).
    Returns (t_GT, truncated mean |d| [m], information (3, 3) of t at unit noise, inlier rmse)."""
    t = np.asarray(t0, float).copy()
    R_TG = R_GT.T
    for _ in range(iters):
        d, g_T = surface_distance(geom, (p_G - t) @ R_TG.T)
        inl = np.abs(d) < clip_m
        if inl.sum() < 10:
            break
        J = -(g_T[inl] @ R_TG)  # d d / d t_GT
        H = J.T @ J + 1e-9 * np.eye(3)
        dt = -np.linalg.solve(H, J.T @ d[inl])
        t += dt
        if np.linalg.norm(dt) < 1e-5:
            break
    d, g_T = surface_distance(geom, (p_G - t) @ R_TG.T)
    inl = np.abs(d) < clip_m
    cost = float(np.mean(np.minimum(np.abs(d), clip_m)))
    J = -(g_T[inl] @ R_TG)
    rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
    return t, cost, J.T @ J, rmse


def resolve_with_geometry(
    geom: TargetGeometry,
    p_G: np.ndarray,
    R_GP: np.ndarray,
    R_TP: np.ndarray,
    t0_GT: np.ndarray,
    clip_m: float = 0.05,
    max_points: int = 1500,
    seed: int = 0,
    corr_points: float = 50.0,
    prefer: int | None = None,
    prefer_margin: float = 0.0,
) -> GeometryFit:
    """Sign variant of R_GP and t_GT that best place the G-frame points `p_G` on the known surface.

    `prefer` (a KLEIN index) is kept unless the best variant's cost is below (1 - prefer_margin)
    times its cost: a hysteresis for re-fits, whose sign the geometry may hardly tell apart.

    The covariance of t_GT is the Gauss-Newton one with the inlier rmse as noise, inflated by
    `corr_points` (map points are not independent: neighbouring voxels share registration errors),
    and never below (1 cm)^2 per axis: a principal-axis error of a few degrees moves the fit."""
    p_G = np.asarray(p_G, float)
    if len(p_G) < 50:
        return GeometryFit(False, f"only {len(p_G)} map points")
    if len(p_G) > max_points:
        p_G = p_G[np.random.default_rng(seed).choice(len(p_G), max_points, replace=False)]
    fits = []
    for K in KLEIN:
        R_GT = R_GP @ K @ R_TP.T
        fits.append((R_GT, *fit_translation(geom, p_G, R_GT, t0_GT, clip_m)))
    costs = np.array([f[2] for f in fits])
    v = int(np.argmin(costs))
    if prefer is not None and v != prefer and not costs[v] < (1.0 - prefer_margin) * costs[prefer]:
        v = int(prefer)
    R_GT, t, cost, info, rmse = fits[v]
    if not np.isfinite(rmse):
        return GeometryFit(False, "no inliers for any sign variant", costs=costs)
    try:
        cov = corr_points * rmse**2 * np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return GeometryFit(False, "translation not determined by the geometry", costs=costs)
    cov = 0.5 * (cov + cov.T) + np.eye(3) * 0.01**2
    return GeometryFit(True, "", v, R_GT, t, cov, costs, rmse)


def search_minor_axis_turn(
    geom: TargetGeometry,
    p_G: np.ndarray,
    R_GP: np.ndarray,
    R_TP: np.ndarray,
    t0_GT: np.ndarray,
    clip_m: float = 0.05,
    step_deg: float = 15.0,
    max_points: int = 1000,
    coarse_points: int = 300,
) -> tuple[np.ndarray, float, GeometryFit]:
    """The whole turn about R_GP's minor axis and both signs of that axis, searched by the surface cost:
    for a Target nearly symmetric about its minor axis (Envisat: J_yy, J_zz 3 % apart) the polhode's
    intermediate and major axes may be swapped or turned anywhere about it, while its minor axis holds.
    Coarse grid of `step_deg` on `coarse_points` of the map, then `refine_minor_axis_turn` about the best
    on `max_points`; returns (R_GP' (the best, a proper rotation), its turn from R_GP K [rad], the fit there)."""
    p_G = np.asarray(p_G, float)
    if len(p_G) > max_points:
        p_G = p_G[np.random.default_rng(0).choice(len(p_G), max_points, replace=False)]
    p_coarse = p_G[np.random.default_rng(1).choice(len(p_G), coarse_points, replace=False)] \
        if len(p_G) > coarse_points else p_G
    best = None
    for K in (KLEIN[0], KLEIN[2]):  # x sign +, - (the turn covers the other two members)
        for th in np.radians(np.arange(-180.0, 180.0, step_deg)):
            c, s = np.cos(th), np.sin(th)
            R = R_GP @ K @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
            cost = fit_translation(geom, p_coarse, R @ R_TP.T, t0_GT, clip_m, iters=5)[1]
            if best is None or cost < best[0]:
                best = (cost, R, th)
    R, th_fine, fit = refine_minor_axis_turn(geom, p_G, best[1], R_TP, t0_GT, step_deg, clip_m, max_points)
    return R, best[2] + th_fine, fit


def nearest_variant(R_GP: np.ndarray, R_ref: np.ndarray) -> int:
    """The KLEIN index K for which R_GP K is the nearest rotation to R_ref (largest trace of R_ref^T R_GP K)."""
    M = np.asarray(R_ref, float).T @ np.asarray(R_GP, float)
    return int(np.argmax([np.trace(M @ K) for K in KLEIN]))


def refine_minor_axis_turn(
    geom: TargetGeometry,
    p_G: np.ndarray,
    R_GP: np.ndarray,
    R_TP: np.ndarray,
    t0_GT: np.ndarray,
    max_deg: float,
    clip_m: float = 0.05,
    max_points: int = 1000,
) -> tuple[np.ndarray, float, GeometryFit]:
    """(SlamConfig.geometry_refine_minor_turn_deg, 0 = off) the turn theta of
    R_GP about its first (minor) axis within +-max_deg that best places the map on the known
    surface, coarse-to-fine; returns (R_GP Rx(theta), theta [rad], the fit there)."""
    p_G = np.asarray(p_G, float)
    if len(p_G) > max_points:
        p_G = p_G[np.random.default_rng(0).choice(len(p_G), max_points, replace=False)]

    def rx(th):
        c, s = np.cos(th), np.sin(th)
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])

    def cost(th):
        t, c, _, _ = fit_translation(geom, p_G, R_GP @ rx(th) @ R_TP.T, t0_GT, clip_m, iters=8)
        return c

    best, lim = 0.0, np.radians(max_deg)
    for step in (lim / 3.0, lim / 12.0, lim / 48.0, lim / 192.0):
        grid = best + step * np.arange(-3, 4)
        grid = grid[np.abs(grid) <= lim + 1e-12]
        best = float(grid[int(np.argmin([cost(th) for th in grid]))])
    R = R_GP @ rx(best)
    R_GT = R @ R_TP.T
    t, c, info, rmse = fit_translation(geom, np.asarray(p_G), R_GT, t0_GT, clip_m)
    cov = 50.0 * rmse**2 * np.linalg.inv(info + 1e-12 * np.eye(3)) + np.eye(3) * 0.01**2
    return R, best, GeometryFit(True, "", 0, R_GT, t, 0.5 * (cov + cov.T), np.array([c, np.nan, np.nan, np.nan]), rmse)


@dataclass
class ModelFit:
    """One cloud registered to the known geometry: the Target's pose in the camera frame H."""

    ok: bool
    reason: str = ""
    T_HT: np.ndarray = field(default_factory=lambda: np.eye(4))
    p_HT: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m] the Target CoM in H
    cov_p_HT: np.ndarray = field(default_factory=lambda: np.eye(3))  # [m^2] Gauss-Newton, residual-scaled
    inlier_fraction: float = 0.0
    rmse_m: float = float("nan")  # of the inliers
    iterations: int = 0


def register_to_model(
    geom: TargetGeometry,
    pts_H: np.ndarray,
    T_HT0: np.ndarray,
    clip_m: float = 0.05,
    iters: int = 6,
    min_inlier_fraction: float = 0.6,
) -> ModelFit:
    """The pose T_HT that places the cloud `pts_H` on the known surface, by Gauss-Newton on the
    point-to-surface distance truncated at `clip_m`, from `T_HT0`.

    The perturbation is T_TH exp(xi) with xi = (w, v) in H, so a point's distance moves by
    n_H . (w x p_H + v); the CoM in H, p_HT, then moves by skew(p_HT) w - v. Its covariance is the
    Gauss-Newton one scaled by the inlier residual variance (the caller inflates it and adds the
    model's own accuracy). Pure computation."""
    pts_H = np.asarray(pts_H, float)
    T_TH = np.linalg.inv(np.asarray(T_HT0, float))
    H_info = np.zeros((6, 6))
    n_it, inl, d = 0, np.zeros(len(pts_H), bool), np.zeros(len(pts_H))
    for n_it in range(1, iters + 1):
        p_T = pts_H @ T_TH[:3, :3].T + T_TH[:3, 3]
        d, n_T = surface_distance(geom, p_T)
        inl = np.abs(d) < clip_m
        if inl.sum() < 10:
            return ModelFit(False, f"{int(inl.sum())} points within {clip_m} m of the surface", iterations=n_it)
        n_H = n_T[inl] @ T_TH[:3, :3]
        J = np.hstack([np.cross(pts_H[inl], n_H), n_H])
        H_info = J.T @ J
        try:
            xi = -np.linalg.solve(H_info + 1e-12 * np.eye(6), J.T @ d[inl])
        except np.linalg.LinAlgError:
            return ModelFit(False, "pose not determined by the cloud", iterations=n_it)
        T_TH = T_TH @ se3_step(xi)
        if np.linalg.norm(xi[:3]) < 1e-5 and np.linalg.norm(xi[3:]) < 1e-5:
            break
    T_HT = np.linalg.inv(T_TH)
    frac = float(inl.mean())
    rmse = float(np.sqrt(np.mean(d[inl] ** 2)))
    if frac < min_inlier_fraction:
        return ModelFit(False, f"{frac:.2f} of the points on the surface", T_HT=T_HT, inlier_fraction=frac, rmse_m=rmse)
    p = T_HT[:3, 3]
    J_c = np.hstack([skew(p), -np.eye(3)])
    try:
        cov_xi = rmse**2 * np.linalg.inv(H_info)
    except np.linalg.LinAlgError:
        return ModelFit(False, "pose not determined by the cloud", T_HT=T_HT, inlier_fraction=frac, rmse_m=rmse)
    cov = J_c @ cov_xi @ J_c.T
    return ModelFit(True, "", T_HT, p.copy(), 0.5 * (cov + cov.T), frac, rmse, n_it)


def search_pose(
    geom: TargetGeometry,
    p_G: np.ndarray,
    n_rotations: int = 1500,
    coarse_points: int = 60,
    fine_points: int = 800,
    n_refine: int = 8,
    clip_m: float = 0.05,
    distinct_deg: float = 20.0,
    view: tuple[np.ndarray, np.ndarray] | None = None,
    max_free_space_violation: float = 0.1,
) -> tuple[GeometryFit, GeometryFit | None]:
    """The Target's pose in G from the accumulated map alone, by search: for each of `n_rotations`
    rotations R_GT (a fixed pseudo-random set covering SO(3), ~25 deg apart), the translation by
    Gauss-Newton with a shrinking truncation; the `n_refine` best refined in 6 degrees of freedom
    (register_to_model with G in the place of H). Returns (the best fit, the best fit whose
    rotation differs from it by more than `distinct_deg`, or None): the caller judges ambiguity by
    their costs and CoMs. `view` = (camera position in G, points of one cloud in G): a candidate that
    puts the body in front of what that camera saw (more than `max_free_space_violation` of the points
    5 and 10 cm towards the camera inside the model; see `free_space_violation`) is discarded. Fixed
    seeds: deterministic. Pure computation."""
    from scipy.spatial.transform import Rotation

    p_G = np.asarray(p_G, float)
    if len(p_G) < 50:
        return GeometryFit(False, f"only {len(p_G)} map points"), None
    rng = np.random.default_rng(0)
    pc = p_G[rng.choice(len(p_G), min(coarse_points, len(p_G)), replace=False)]
    pf = p_G[rng.choice(len(p_G), min(fine_points, len(p_G)), replace=False)]
    R = Rotation.random(n_rotations, random_state=1).as_matrix()  # R_GT candidates (M, 3, 3)
    t = np.broadcast_to(pc.mean(axis=0), (len(R), 3)).copy()
    for clip in (0.3, 0.15, 0.08, clip_m, clip_m):
        q = np.einsum("mji,mnj->mni", R, pc[None] - t[:, None])  # points in T
        d, g_T = union_sdf(geom, q)
        w = (np.abs(d) < clip).astype(float)
        J = -np.einsum("mij,mnj->mni", R, g_T)  # d d / d t_GT
        H = np.einsum("mn,mni,mnj->mij", w, J, J) + 1e-9 * np.eye(3)
        b = np.einsum("mn,mni,mn->mi", w, J, d)
        t = t - np.linalg.solve(H, b[..., None])[..., 0]
    q = np.einsum("mji,mnj->mni", R, pc[None] - t[:, None])
    cost = np.mean(np.minimum(np.abs(union_sdf(geom, q)[0]), clip_m), axis=1)
    fits = []
    for m in np.argsort(cost)[:n_refine]:
        T0 = np.eye(4)
        T0[:3, :3], T0[:3, 3] = R[m], t[m]
        f = register_to_model(geom, pf, T0, clip_m=clip_m, iters=15, min_inlier_fraction=0.0)
        if not f.ok:
            continue
        R_GT, t_GT = f.T_HT[:3, :3], f.T_HT[:3, 3]
        if view is not None and free_space_violation(geom, R_GT, t_GT, *view) > max_free_space_violation:
            continue
        c = float(np.mean(np.minimum(np.abs(surface_distance(geom, (pf - t_GT) @ R_GT)[0]), clip_m)))
        cov = 50.0 * f.cov_p_HT + np.eye(3) * 0.01**2  # as resolve_with_geometry: map points are correlated
        fits.append(GeometryFit(True, "", 0, R_GT, t_GT, cov, np.array([c, np.nan, np.nan, np.nan]), f.rmse_m))
    if not fits:
        return GeometryFit(False, "no candidate pose fitted (or all in front of the camera's view)"), None
    fits.sort(key=lambda f: f.costs[0])
    best = fits[0]
    lim = np.radians(distinct_deg)
    other = next(
        (f for f in fits[1:] if np.arccos(np.clip((np.trace(best.R_GT.T @ f.R_GT) - 1) / 2, -1, 1)) > lim), None
    )
    return best, other


def free_space_violation(
    geom: TargetGeometry, R_GT: np.ndarray, t_GT: np.ndarray, cam_G: np.ndarray, pts_G: np.ndarray,
    offsets_m: tuple[float, ...] = (0.05, 0.1), inside_m: float = 0.01,
) -> float:
    """Fraction of free-space samples (each seen point moved `offsets_m` towards the camera at `cam_G`,
    where the ray passed through empty space) that the model at (R_GT, t_GT) puts more than `inside_m`
    inside itself. Near 0 for the right pose; a pose with the body in front of the seen surface (for
    instance mirrored through it) fills the free space."""
    pts_G = np.asarray(pts_G, float)
    u = pts_G - np.asarray(cam_G, float)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    q = np.vstack([pts_G - d * u for d in offsets_m])
    sd = surface_distance(geom, (q - t_GT) @ R_GT)[0]
    return float(np.mean(sd < -inside_m))
