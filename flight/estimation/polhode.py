"""Principal axes of the Target from its angular-velocity history (polhode analysis).

Setterfield et al. (2018b), as the paper (Sec. 3.2.3) uses it: find R_GP such that the angular
velocity history rotated into P projects onto the three principal planes as *central* conics
(no cross or linear terms), then name the axes from the conic types.

Derivation used here. In P, torque-free motion conserves 2T = sum J_i w_i^2 and
|L|^2 = sum J_i^2 w_i^2, so the squares s_i = w_i^2 lie on a straight line in s-space, and
the samples w_G lie on the intersection of two central quadrics that are diagonal in P.
1. Fit that pencil in G: least squares null space (SVD) of the monomials
   [w1^2, w2^2, w3^2, 2w1w2, 2w1w3, 2w2w3, 1]; its two smallest right singular vectors.
2. Jointly diagonalise the two 3x3 quadric matrices (Jacobi sweeps): their common eigenvectors
   are the principal axes. Refine R by the paper's criterion: in P, the residual of the
   diagonal-only (central conic) fit [s1, s2, s3, 1] is minimised.
3. The line direction d in s-space is proportional to J x J^2 = (J2 J3 (J3-J2),
   J1 J3 (J1-J3), J1 J2 (J2-J1)): for J1 < J2 < J3 its middle entry has the odd sign. Plane
   (i, j) shows an ellipse when d_i d_j < 0, a hyperbola otherwise: two ellipses and one
   hyperbola, and the axis outside the hyperbola's plane is the intermediate one.
4. The polhode alone cannot tell the minor from the major axis (the dual inertia
   J_i (sum J / 2 - J_i) has the same polhode with J1, J3 swapped). Resolved with the known
   inertia when given (the assignment that keeps 2T and |L|^2 constant), otherwise with the
   time information: Euler's equations dw_i/dt = k_i w_j w_k fitted in integral form give
   k_i = (J_j - J_k) / J_i, hence the inertia ratios and their order.
The result is unique only up to 180 deg turns about a principal axis (the inertia ellipsoid's
symmetry; no angular-velocity history can resolve it): the convention picks the member for
which the first well-conditioned sample has w_P1 >= 0 and w_P3 >= 0. Flat spins (w constant)
determine only the spin axis: flagged `degenerate`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

KLEIN = [np.diag(d) for d in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))]


@dataclass
class PolhodeResult:
    ok: bool
    reason: str = ""
    R_GP: np.ndarray = field(default_factory=lambda: np.eye(3))  # columns: minor, intermediate, major axis in G
    cov_R_GP: np.ndarray = field(default_factory=lambda: np.eye(3))  # [rad^2] right perturbation of R_GP
    conics: dict = field(default_factory=dict)  # plane "12", "23", "13" in P -> "ellipse" / "hyperbola"
    J_ratios: np.ndarray | None = None  # (J1, J2, J3) / J3 from the Euler fit (None if not estimated)
    residual: float = float("nan")  # relative residual of the central-conic fit in P
    degenerate: bool = False  # flat spin: only the spin axis (third column) is determined
    axis_from: str = ""  # "inertia" or "euler": what resolved minor vs major


def _sym(x: np.ndarray) -> np.ndarray:
    return np.array([[x[0], x[3], x[4]], [x[3], x[1], x[5]], [x[4], x[5], x[2]]])


def _monomials(u: np.ndarray) -> np.ndarray:
    x, y, z = u.T
    return np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, np.ones_like(x)], axis=1)


def fit_pencil(u: np.ndarray, wt: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two quadric matrices spanning the fitted pencil, and the singular values of the fit."""
    M = _monomials(u)
    if wt is not None:
        M = M * wt[:, None]
    M = M / np.linalg.norm(M, axis=0, keepdims=True)
    _, sv, Vt = np.linalg.svd(M, full_matrices=False)
    return _sym(Vt[-1][:6]), _sym(Vt[-2][:6]), sv


def joint_diagonalize(mats: list[np.ndarray], sweeps: int = 30) -> np.ndarray:
    """Orthogonal V making every V^T A V as diagonal as possible (Jacobi / Cardoso-Souloumiac)."""
    A = [m / (np.linalg.norm(m) or 1.0) for m in mats]
    # start from the eigenvectors of the combination with the widest eigenvalue gaps
    best, V = -1.0, np.eye(3)
    for lam in np.linspace(-2.0, 2.0, 9):
        B = A[0] + lam * A[1] if len(A) > 1 else A[0]
        ev, vec = np.linalg.eigh(B)
        gap = np.min(np.diff(ev)) / (np.ptp(ev) or 1.0)
        if gap > best:
            best, V = gap, vec
    A = [V.T @ a @ V for a in A]
    for _ in range(sweeps):
        moved = 0.0
        for p, q in ((0, 1), (0, 2), (1, 2)):
            h = np.array([[a[p, p] - a[q, q], 2 * a[p, q]] for a in A])
            G = h.T @ h
            _, vec = np.linalg.eigh(G)
            c2, s2 = vec[:, -1]
            if c2 < 0:
                c2, s2 = -c2, -s2
            th = 0.5 * np.arctan2(s2, c2)
            c, s = np.cos(th), np.sin(th)
            J = np.eye(3)
            J[p, p] = J[q, q] = c
            J[p, q], J[q, p] = -s, s
            A = [J.T @ a @ J for a in A]
            V = V @ J
            moved = max(moved, abs(th))
        if moved < 1e-12:
            break
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    return V


def central_conic_residual(R: np.ndarray, u: np.ndarray, wt: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Relative residual of the diagonal (central conic) fit in the frame R, and the line direction d.

    In P the rows [s1, s2, s3, 1] (s = w_P^2) span only 2 dimensions; the residual is the
    energy in the remaining directions, relative to the total.
    """
    s = (u @ R) ** 2
    M = np.hstack([s, np.ones((len(s), 1))])
    if wt is not None:
        M = M * wt[:, None]
    M = M / np.linalg.norm(M, axis=0, keepdims=True)
    _, sv, Vt = np.linalg.svd(M, full_matrices=False)
    res = float(np.sqrt((sv[2] ** 2 + sv[3] ** 2) / np.sum(sv**2)))
    # the line direction: s varies along d, d orthogonal to both pencil diagonals
    a, b = Vt[-1][:3], Vt[-2][:3]
    d = np.cross(a, b)
    return res, d / (np.linalg.norm(d) or 1.0)


def euler_coefficients(t_s: np.ndarray, w_P: np.ndarray) -> np.ndarray:
    """k_i of dw_i/dt = k_i w_j w_k (i, j, k cyclic), least squares on the integrated form."""
    k = np.zeros(3)
    for i in range(3):
        j, m = (i + 1) % 3, (i + 2) % 3
        prod = w_P[:, j] * w_P[:, m]
        integ = np.concatenate([[0.0], np.cumsum(0.5 * (prod[1:] + prod[:-1]) * np.diff(t_s))])
        X = np.stack([integ, np.ones_like(integ)], axis=1)
        coef, *_ = np.linalg.lstsq(X, w_P[:, i], rcond=None)
        k[i] = coef[0]
    return k


def inertia_from_euler(k: np.ndarray) -> np.ndarray | None:
    """Inertia (J1, J2, J3) up to scale from k_i = (J_j - J_k) / J_i; None if not physical."""
    M = np.array([[k[0], -1.0, 1.0], [1.0, k[1], -1.0], [-1.0, 1.0, k[2]]])
    _, _, Vt = np.linalg.svd(M)
    J = Vt[-1]
    J = J * np.sign(J.sum())
    if np.any(J <= 0):
        return None
    return J / J.max()


def _sign_convention(R: np.ndarray, u: np.ndarray) -> np.ndarray:
    w_P = u @ R
    mag = np.linalg.norm(u, axis=1)
    good = np.flatnonzero((np.abs(w_P[:, 0]) > 0.1 * mag) & (np.abs(w_P[:, 2]) > 0.1 * mag))
    i = good[0] if good.size else int(np.argmax(np.abs(w_P[:, 0] * w_P[:, 2])))
    for K in KLEIN:
        wp = w_P[i] @ K
        if wp[0] >= 0 and wp[2] >= 0:
            return R @ K
    return R


def _solve_axes(u: np.ndarray, wt: np.ndarray | None = None) -> tuple[np.ndarray, float, np.ndarray]:
    A1, A2, _ = fit_pencil(u, wt)
    V = joint_diagonalize([A1, A2])

    def cost(rv):
        return central_conic_residual(V @ Rotation.from_rotvec(rv).as_matrix(), u, wt)[0]

    opt = minimize(cost, np.zeros(3), method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": 400})
    R = V @ Rotation.from_rotvec(opt.x).as_matrix()
    res, d = central_conic_residual(R, u, wt)
    return R, res, d


def _order_axes(
    R: np.ndarray, d: np.ndarray, u: np.ndarray, t_s: np.ndarray, J_P: np.ndarray | None
) -> tuple[np.ndarray | None, str, np.ndarray | None, str]:
    """Columns of R reordered to (minor, intermediate, major)."""
    if J_P is not None:
        # with the inertia known, every axis order is scored by how constant it keeps 2T and
        # |L|^2 (more robust on noisy data than reading the intermediate axis off the signs of d)
        best, best_score = None, np.inf
        for order in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
            Rc = R[:, list(order)].copy()
            if np.linalg.det(Rc) < 0:
                Rc[:, 2] = -Rc[:, 2]
            w2 = (u @ Rc) ** 2
            e, L2 = w2 @ J_P, w2 @ (J_P**2)
            sc = np.std(e) / np.mean(e) + np.std(L2) / np.mean(L2)
            if sc < best_score:
                best, best_score = Rc, sc
        return best, "", inertia_from_euler(euler_coefficients(t_s, u @ best)), "inertia"
    sg = np.sign(d)
    odd = [i for i in range(3) if np.sum(sg == sg[i]) == 1]
    if len(odd) != 1 or np.min(np.abs(d)) < 1e-9:
        return None, "conic types undetermined (symmetric body or degenerate polhode)", None, ""
    mid = odd[0]
    ends = [i for i in range(3) if i != mid]
    options = [(ends[0], mid, ends[1]), (ends[1], mid, ends[0])]
    cands = []
    for order in options:
        Rc = R[:, list(order)].copy()
        if np.linalg.det(Rc) < 0:
            Rc[:, 2] = -Rc[:, 2]
        cands.append(Rc)
    k = euler_coefficients(t_s, u @ cands[0])
    J_est = inertia_from_euler(k)
    if J_est is None:
        return None, "Euler fit gives no physical inertia; cannot order the axes", None, ""
    if J_est[0] < J_est[2]:
        return cands[0], "", J_est, "euler"
    Rc = cands[1]
    J2 = inertia_from_euler(euler_coefficients(t_s, u @ Rc))
    return Rc, "", J2, "euler"


def principal_axes(
    t_s: np.ndarray,
    w_G: np.ndarray,
    J_T: np.ndarray | None = None,
    min_samples: int = 20,
    max_residual: float = 0.2,
    n_bootstrap: int = 16,
    seed: int = 0,
    sigma_w: np.ndarray | None = None,
) -> PolhodeResult:
    """R_GP from an angular-velocity history `w_G` (N, 3) [rad/s] at times `t_s` (N,) [s].

    `J_T` (3x3, optional) is the known inertia in any body frame: only its eigenvalues are used
    here (to tell the minor from the major axis). `sigma_w` (N,) [rad/s], optional: per-sample
    rate uncertainty; rows are weighted by 1/sigma (a degenerate ToF view gives a poor rate).
    Never raises: bad input is a failed result.
    """
    try:
        t_s = np.asarray(t_s, float).ravel()
        w = np.asarray(w_G, float)
        if w.ndim != 2 or w.shape[1] != 3 or len(t_s) != len(w):
            return PolhodeResult(False, f"need t_s (N,) and w_G (N, 3); got {t_s.shape}, {w.shape}")
        keep = np.all(np.isfinite(w), axis=1) & np.isfinite(t_s)
        wt = None
        if sigma_w is not None:
            sw = np.asarray(sigma_w, float).ravel()
            if len(sw) != len(keep):
                return PolhodeResult(False, f"sigma_w has {len(sw)} entries for {len(keep)} samples")
            keep &= np.isfinite(sw) & (sw > 0)
            wt = 1.0 / sw[keep]
            wt = wt / wt.max()
        t_s, w = t_s[keep], w[keep]
        if len(w) < min_samples:
            return PolhodeResult(False, f"{len(w)} samples < {min_samples}")
        if np.any(np.diff(t_s) <= 0):
            return PolhodeResult(False, "times not strictly increasing")
        scale = float(np.median(np.linalg.norm(w, axis=1)))
        if scale <= 0:
            return PolhodeResult(False, "angular velocity is zero")
        u = w / scale
        J_P = None
        if J_T is not None:
            J_P = np.sort(np.linalg.eigvalsh(np.asarray(J_T, float)))
        # flat spin: w nearly constant -> only the spin axis is known
        spread = np.linalg.svd(u - u.mean(0), compute_uv=False) / np.sqrt(len(u))
        if spread[0] < 0.02:
            return _flat_spin(u)
        R, res, d = _solve_axes(u, wt)
        Rc, why, J_est, how = _order_axes(R, d, u, t_s * scale, J_P)
        if Rc is None:
            return PolhodeResult(False, why, R_GP=R, residual=res)
        Rc = _sign_convention(Rc, u)
        out = PolhodeResult(True, "", R_GP=Rc, residual=res, J_ratios=J_est, axis_from=how)
        _, dP = central_conic_residual(Rc, u, wt)
        for a, b in ((0, 1), (1, 2), (0, 2)):
            out.conics[f"{a + 1}{b + 1}"] = "ellipse" if dP[a] * dP[b] < 0 else "hyperbola"
        if res > max_residual:
            out.ok, out.reason = False, f"central-conic residual {res:.3f} > {max_residual}"
        out.cov_R_GP = _bootstrap_cov(u, Rc, n_bootstrap, seed)
        return out
    except Exception as exc:  # noqa: BLE001 - flight code reports, never raises
        return PolhodeResult(False, f"polhode error: {type(exc).__name__}: {exc}")


def momentum_spread(R_GP: np.ndarray, R_WG: np.ndarray, w_G: np.ndarray, J_P: np.ndarray) -> float:
    """Relative spread of the angular momentum in W, L_W = R_WG R_GP J_P R_GP^T w_G, over the
    samples: zero for the true axes (torque-free motion). Uses the attitude history as well."""
    J_G = R_GP @ np.diag(J_P) @ R_GP.T
    L = np.einsum("nij,nj->ni", R_WG, w_G @ J_G.T)
    m = L.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum((L - m) ** 2, axis=1))) / (np.linalg.norm(m) or 1.0))


def refine_with_momentum(
    R_GP: np.ndarray, R_WG: np.ndarray, w_G: np.ndarray, J_T: np.ndarray, max_turn_deg: float = 30.0
) -> tuple[np.ndarray, float, float]:
    """With the inertia known, pick the axis order and refine R_GP so that L_W stays constant.

    The polhode fixes the axes up to order (and, for a near-symmetric body like Envisat, only
    loosely between the two close inertias); conservation of angular momentum in W resolves
    that. Returns (R_GP, spread before, spread after). Sign flips (KLEIN) leave L_W unchanged.
    """
    J_P = np.sort(np.linalg.eigvalsh(np.asarray(J_T, float)))
    best, best_s = R_GP, momentum_spread(R_GP, R_WG, w_G, J_P)
    s0 = best_s
    for order in ((0, 2, 1), (1, 0, 2), (2, 1, 0), (1, 2, 0), (2, 0, 1)):
        Rc = R_GP[:, list(order)].copy()
        if np.linalg.det(Rc) < 0:
            Rc[:, 2] = -Rc[:, 2]
        sc = momentum_spread(Rc, R_WG, w_G, J_P)
        if sc < best_s:
            best, best_s = Rc, sc

    # the local search below can stall far from the axes when the polhode's answer is poor (short
    # arc of a thin polhode: measured on campaign replays, spread 1.15 -> 0.23 where 0.02 is reached
    # ten seconds later); a second start from the linear solution `momentum_axes_linear` is global
    starts = [best]
    R_lin = momentum_axes_linear(R_WG, w_G, J_P)
    if R_lin is not None:
        starts.append(R_lin)
    for R0 in starts:

        def cost(rv, R0=R0):
            return momentum_spread(R0 @ Rotation.from_rotvec(rv).as_matrix(), R_WG, w_G, J_P)

        opt = minimize(cost, np.zeros(3), method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 300})
        if opt.fun < best_s and np.degrees(np.linalg.norm(opt.x)) <= max_turn_deg:
            best, best_s = R0 @ Rotation.from_rotvec(opt.x).as_matrix(), float(opt.fun)
    return best, s0, best_s


def momentum_axes_linear(R_WG: np.ndarray, w_G: np.ndarray, J_P: np.ndarray) -> np.ndarray | None:
    """R_GP (columns minor, intermediate, major) from L_W = R_WG J_G w_G constant, solved linearly:
    the 6 entries of the symmetric J_G and L_W (3) are the null vector of the stacked equations;
    J_G's eigenvectors (ascending) are the axes: a start for `refine_with_momentum`, which needs none."""
    w = np.asarray(w_G, float)
    sc = float(np.median(np.linalg.norm(w, axis=1))) or 1.0
    x, y, z = (w / sc).T
    o = np.zeros_like(x)
    rows = [np.stack(r, 1) for r in ((x, o, o, y, z, o), (o, y, o, x, o, z), (o, o, z, o, x, y))]
    Mw = np.stack(rows, 1)  # (N, 3, 6): J_G w = Mw j
    RM = np.einsum("nij,njk->nik", np.asarray(R_WG, float), Mw)
    A = np.concatenate([RM, -np.broadcast_to(np.eye(3), (len(w), 3, 3))], 2)
    _, _, Vt = np.linalg.svd(A.reshape(-1, 9), full_matrices=False)
    v = Vt[-1]
    J_G = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    if np.trace(J_G) < 0:
        J_G = -J_G
    ev, V = np.linalg.eigh(J_G)
    if not np.all(np.isfinite(ev)):
        return None
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    return V


def _flat_spin(u: np.ndarray) -> PolhodeResult:
    axis = u.mean(0)
    axis /= np.linalg.norm(axis)
    helper = np.eye(3)[np.argmin(np.abs(axis))]
    e1 = np.cross(helper, axis)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    R = np.stack([e1, e2, axis], axis=1)
    cov = np.diag([np.pi**2, np.pi**2, np.pi**2])  # rotation about the spin axis unknown
    return PolhodeResult(
        True,
        "flat spin: only the spin (major) axis is determined",
        R_GP=R,
        cov_R_GP=cov,
        degenerate=True,
        residual=0.0,
    )


def _bootstrap_cov(u: np.ndarray, R_ref: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Covariance of R_GP by resampling the samples (rotation errors mod the axis symmetry)."""
    if n <= 1:
        return np.zeros((3, 3))
    rng = np.random.default_rng(seed)
    errs = []
    for _ in range(n):
        idx = np.sort(rng.integers(0, len(u), len(u)))
        A1, A2, _ = fit_pencil(u[idx])
        V = joint_diagonalize([A1, A2])
        # match V's columns to R_ref's (permutation and signs), then take the rotation error
        C = R_ref.T @ V
        perm = np.argmax(np.abs(C), axis=1)
        if len(set(perm)) < 3:
            continue
        Vm = V[:, perm] * np.sign(C[np.arange(3), perm])
        errs.append(Rotation.from_matrix(R_ref.T @ Vm).as_rotvec())
    if len(errs) < 2:
        return np.eye(3) * np.pi**2
    e = np.array(errs)
    return np.cov(e.T) + np.eye(3) * 1e-8
