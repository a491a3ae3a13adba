"""Tube ingredients for robust tube MPC (paper Eq. 4-7 and 24-27, section 3.5).

Error dynamics: the Chaser's translational double integrator in W, x = [p_W, v_W],
x+ = A x + B u + w, w in the box W = {|w_j| <= w_max_j} (Eq. 24). Ancillary law u = v + K (x - z)
with K from a discrete LQR (sign convention: u = K x is stabilising, A_K = A + B K).

Sets, all in support-function form (h_S(d) = max_{x in S} d.x):
- Z: Rakovic et al. (2005) outer approximation of the minimal RPI set,
  Z = (1 - alpha)^-1 F_s, F_s = sum_{i<s} A_K^i W, with s the smallest integer such that
  A_K^s W is inside alpha W and alpha <= eps_rel / (1 + eps_rel). Then
  F_inf <= Z <= F_inf + (alpha / (1 - alpha)) F_s, i.e. in coordinate j, h_Z exceeds the minimal RPI
  set's support by at most eps_abs_j = alpha / (1 - alpha) h_{F_s}(e_j) <= eps_rel h_{F_s}(e_j).
- S: the set the MPC actually enforces (x - z0 in S). Z is a zonotope with ~12 s generators,
  too many rows for a 5 Hz QP, and its bounding box is not invariant. So per axis j, in the
  (p_j, v_j) plane (A_K and W decouple by axis for diagonal Q, R), S is a template polygon
  {e: d_m.e <= h_m}, m = 1..M, grown from h_m = h_Z(d_m) until it is itself RPI (checked
  exactly: h_S(A_K^T d_m) + h_W(d_m) <= h_m for all m).
  S contains Z, so the tightening with S (the one enforced) is slightly more conservative than
  U minus K Z, which is reported alongside.
Tightened boxes: U minus K S, X minus S (support functions of the box facets).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.spatial import HalfspaceIntersection

from flight.control.config import TubeConfig

AXIS_BLOCKS = ((0, 3), (1, 4), (2, 5))  # (p_j, v_j) index pairs of x = [p_W, v_W]
W_FLOOR = 1e-12  # [m or m/s] zero entries of w_max are raised to this (W grows: still an outer bound)


def double_integrator(dt_s: float, mass_kg: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete A (6x6), B (6x3) of paper Eq. 5-6 (zero-order-hold force)."""
    A = np.eye(6)
    A[:3, 3:] = dt_s * np.eye(3)
    B = np.vstack([dt_s**2 / (2.0 * mass_kg) * np.eye(3), dt_s / mass_kg * np.eye(3)])
    return A, B


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete infinite-horizon LQR: K (u = K x, so A + B K is stable) and the Riccati solution P."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def box_support(D: np.ndarray, w_max: np.ndarray) -> np.ndarray:
    """Support function of the symmetric box {|w_j| <= w_max_j} in directions D (..., n)."""
    return np.abs(D) @ w_max


@dataclass(frozen=True)
class RpiApprox:
    """Z = (1 - alpha)^-1 sum_{i<s} A_K^i W (Rakovic et al. 2005) in support-function form."""

    A_K: np.ndarray
    w_max: np.ndarray  # [m, m, m, m/s, m/s, m/s] the (floored) box W used
    s: int
    alpha: float
    eps_rel: float
    eps_abs: np.ndarray  # (6,) coordinate error bound of Z against the minimal RPI set
    extent: np.ndarray  # (6,) h_Z(e_j) (= h_Z(-e_j), Z is symmetric)
    powers: np.ndarray = field(repr=False)  # (s, n, n) A_K^i

    def support(self, D: np.ndarray) -> np.ndarray:
        """h_Z for directions D (k, n) -> (k,); chunked to bound memory."""
        D = np.atleast_2d(np.asarray(D, dtype=float))
        if self.s == 0:
            return np.zeros(len(D))
        out = np.empty(len(D))
        for a in range(0, len(D), 64):
            blk = D[a : a + 64]
            proj = np.einsum("kj,ijl->kil", blk, self.powers)  # d^T A^i
            out[a : a + 64] = np.abs(proj).sum(axis=1) @ self.w_max
        return out / (1.0 - self.alpha)


def mrpi_outer(A_K: np.ndarray, w_max: np.ndarray, eps_rel: float, s_max: int) -> RpiApprox | None:
    """Rakovic outer approximation of the minimal RPI set; None if s_max is not enough."""
    n = A_K.shape[0]
    w = np.asarray(w_max, dtype=float)
    if not np.any(w > 0):
        z = np.zeros(n)
        return RpiApprox(A_K, w.copy(), 0, 0.0, eps_rel, z, z, np.zeros((0, n, n)))
    w = np.where(w > 0, w, W_FLOOR)
    alpha_target = eps_rel / (1.0 + eps_rel)
    powers = [np.eye(n)]
    M = np.eye(n)
    for s in range(1, s_max + 1):
        M = A_K @ M
        alpha = float(np.max(box_support(M, w) / w))  # A^s W inside alpha W, facet by facet
        if alpha <= alpha_target:
            P = np.array(powers)
            h_fs = np.abs(P).sum(axis=0) @ w  # h_{F_s}(e_j)
            eps_abs = alpha / (1.0 - alpha) * h_fs
            return RpiApprox(A_K, w, s, alpha, eps_rel, eps_abs, h_fs / (1.0 - alpha), P)
        powers.append(M)
    return None


def _polygon_vertices(D2: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Vertices of {e in R^2: D2 e <= h} (h > 0, bounded)."""
    hs = HalfspaceIntersection(np.c_[D2, -h], np.zeros(2))
    return hs.intersections


@dataclass(frozen=True)
class TemplateSet:
    """S = product over axes of polygons {e_b: D2_b e_b <= h_b}; rows and vertices per axis."""

    D2: np.ndarray  # (3, M, 2) unit normals in each axis' (p_j, v_j) plane
    h: np.ndarray  # (3, M)
    vertices: tuple  # 3 arrays (nv, 2)
    growth: np.ndarray  # (3,) max over the template rows of h_S / h_Z, per axis

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """G (3M, 6) and g (3M,) such that S = {e: G e <= g}."""
        M = self.D2.shape[1]
        G = np.zeros((3 * M, 6))
        for b, (i, j) in enumerate(AXIS_BLOCKS):
            G[b * M : (b + 1) * M, i] = self.D2[b, :, 0]
            G[b * M : (b + 1) * M, j] = self.D2[b, :, 1]
        return G, self.h.reshape(-1)

    def support(self, D: np.ndarray) -> np.ndarray:
        D = np.atleast_2d(np.asarray(D, dtype=float))
        out = np.zeros(len(D))
        for b, (i, j) in enumerate(AXIS_BLOCKS):
            out += np.max(D[:, [i, j]] @ self.vertices[b].T, axis=1)
        return out

    def contains(self, e: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Membership of points e (..., 6), with a relative tolerance on each facet."""
        G, g = self.rows()
        e = np.asarray(e, dtype=float)
        return np.all(e @ G.T <= g * (1.0 + tol) + 1e-15, axis=-1)


def template_rpi(rpi: RpiApprox, n_dirs: int, inflation: float, max_iter: int) -> TemplateSet | None:
    """Template polygon per axis, grown from Z's support values until it is RPI; None if not reached.

    Iteration h <- max(h, (1 + inflation) T(h)) with T(h)_m = h_P(A_K^T d_m) + h_W(d_m), the support
    of A_K P(h) + W on the template normals; it stops when T(h) <= h, which is exactly the RPI
    condition for the polygon P(h) (its facets are the template rows).
    """
    A_K, w = rpi.A_K, rpi.w_max
    for i, j in AXIS_BLOCKS:
        other = [k for k in range(6) if k not in (i, j)]
        if np.max(np.abs(A_K[np.ix_([i, j], other)])) > 1e-12 * max(1.0, np.max(np.abs(A_K))):
            raise ValueError("A_K does not decouple by axis: template polygons need diagonal Q and R")
    th = 2 * np.pi * (np.arange(n_dirs) + 0.5) / n_dirs
    h_all = np.zeros((3, n_dirs))
    D2_all = np.zeros((3, n_dirs, 2))
    verts: list = []
    growth = np.ones(3)
    for b, (i, j) in enumerate(AXIS_BLOCKS):
        # Normals uniform in angle in this axis' coordinates scaled by Z's extent.
        s0 = np.where(rpi.extent[[i, j]] > 0, rpi.extent[[i, j]], 1.0)
        D2 = np.c_[np.cos(th) / s0[0], np.sin(th) / s0[1]]
        D2 /= np.linalg.norm(D2, axis=1, keepdims=True)
        D2_all[b] = D2
        if rpi.s == 0 or np.all(rpi.extent[[i, j]] == 0):
            verts.append(np.zeros((1, 2)))
            continue
        D6 = np.zeros((n_dirs, 6))
        D6[:, i], D6[:, j] = D2[:, 0], D2[:, 1]
        hz = rpi.support(D6)
        A2 = A_K[np.ix_([i, j], [i, j])]
        hw = box_support(D2, w[[i, j]])
        h = hz.copy()
        for _ in range(max_iter):
            V = _polygon_vertices(D2, h)
            T = np.max((D2 @ A2) @ V.T, axis=1) + hw
            if np.all(T <= h * (1.0 - 1e-12)):
                break
            h = np.maximum(h, (1.0 + inflation) * T)
        else:
            return None
        h_all[b], growth[b] = h, float(np.max(h / hz))
        verts.append(V)
    return TemplateSet(D2_all, h_all, tuple(verts), growth)


@dataclass(frozen=True)
class TubeDesign:
    """Everything the MPC needs from the tube: dynamics, gain, sets, tightened boxes."""

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    rpi: RpiApprox
    S: TemplateSet
    u_hi: np.ndarray  # (3,) tightened input box half-width (enforced, U minus K S) [N]
    x_lo: np.ndarray  # (6,) tightened state box (-inf when X is off)
    x_hi: np.ndarray


@dataclass(frozen=True)
class TighteningResult:
    """Outcome of a tightening attempt and the declared response, as data (never raised).

    action: "accept" (feasible at the requested sigma), "shrink_sigma" (feasible at a lower sigma
    from the bound table), "reobserve" (no level is feasible: ask the coordinator to re-observe),
    "reject_input" (w_max malformed: negative, non-finite, wrong shape).
    margin: the smallest tightened half-width as a fraction of the original (< 0: infeasible).
    """

    feasible: bool
    action: str
    reason: str
    sigma: float | None
    w_max: np.ndarray
    margin: float
    margin_u_N: float
    u_tightened: np.ndarray  # (3,) [N] enforced: U minus K S
    u_tightened_mrpi: np.ndarray  # (3,) [N] U minus K Z (Rakovic set)
    x_tightened: np.ndarray | None  # (6,) tightened state half-widths, None when X is off
    s: int
    alpha: float
    eps_rel: float
    eps_abs: np.ndarray  # (6,)
    z_extent: np.ndarray  # (6,) h_Z(e_j)
    template_growth: np.ndarray  # (3,) h_S / h_Z (>= 1)
    design: TubeDesign | None = field(default=None, repr=False)
    # ((sigma, feasible, margin), ...) in the order tried; for a fast gain, feasible with the margin it needs
    tried: tuple = ()
    tube_hash: str = ""  # sha256 of (config, w_max, K, S rows, tightened boxes); "" when rejected
    R_diag: tuple = ()  # [1/N^2] the ancillary LQR's input weights used (R_diag or a fast_R_levels entry)


def _nan6():
    return np.full(6, np.nan)


def _reject(w, reason, sigma):
    return TighteningResult(False, "reject_input", reason, sigma, np.asarray(w, dtype=float).ravel(),
                            -np.inf, -np.inf, np.full(3, np.nan), np.full(3, np.nan), None, 0, np.nan,
                            np.nan, _nan6(), _nan6(), np.full(3, np.nan))


def tighten(cfg: TubeConfig, w_max, sigma: float | None = None, R_level: float | None = None) -> TighteningResult:
    """Compute K, Z, S and the tightened constraints for the box W of half-widths w_max
    (LQR input weight R_level on every axis when given, else cfg.R_diag)."""
    try:
        w = np.asarray(w_max, dtype=float)
    except (TypeError, ValueError):
        return _reject(np.full(6, np.nan), f"w_max not numeric: {w_max!r}", sigma)
    if w.shape != (6,):
        return _reject(np.full(6, np.nan), f"w_max must have shape (6,), got {w.shape}", sigma)
    if not np.all(np.isfinite(w)):
        return _reject(w, "w_max has non-finite entries", sigma)
    if np.any(w < 0):
        return _reject(w, f"w_max has negative entries at {np.flatnonzero(w < 0).tolist()}", sigma)
    A, B = double_integrator(cfg.dt_s, cfg.mass_kg)
    Q = np.diag(cfg.Q_diag)
    R = np.diag(cfg.R_diag) if R_level is None else float(R_level) * np.eye(3)
    K, P = lqr_gain(A, B, Q, R)
    A_K = A + B @ K
    rpi = mrpi_outer(A_K, w, cfg.rpi_eps_rel, cfg.rpi_s_max)
    if rpi is None:
        return _reject(w, f"RPI approximation did not reach alpha within s_max={cfg.rpi_s_max}", sigma)
    S = template_rpi(rpi, cfg.template_directions, cfg.template_inflation, cfg.template_max_iter)
    if S is None:
        return _reject(w, f"template polygon not RPI after {cfg.template_max_iter} iterations", sigma)
    u_max = np.asarray(cfg.u_max_N, dtype=float)
    u_hi = u_max - S.support(K)  # K S symmetric: same bound on both sides
    u_hi_z = u_max - rpi.support(K)
    frac = list(u_hi / u_max)
    if cfg.state_constraints:
        x_max = np.r_[cfg.p_max_W_m, cfg.v_max_mps]
        x_hw = x_max - S.support(np.eye(6))
        frac += list(x_hw / x_max)
        x_lo, x_hi = -x_hw, x_hw
    else:
        x_hw = None
        x_lo, x_hi = np.full(6, -np.inf), np.full(6, np.inf)
    margin = float(min(frac))
    margin_u = float(np.min(u_hi) - cfg.min_u_margin_N)
    feasible = margin_u > 0 and (x_hw is None or bool(np.all(x_hw > 0)))
    design = TubeDesign(A, B, K, P, Q, R, rpi, S, u_hi, x_lo, x_hi) if feasible else None
    if feasible:
        action, reason = "accept", "tightened constraints non-empty"
    else:
        bad = [f"u{j}" for j in range(3) if u_hi[j] <= cfg.min_u_margin_N]
        if x_hw is not None:
            bad += [f"x{j}" for j in range(6) if x_hw[j] <= 0]
        action, reason = "reobserve", f"tightening infeasible in {bad} (margin {margin:.3g})"
    G, g = S.rows()
    th = _hash(repr(sorted(dataclasses.asdict(cfg).items())), w, K, G, g, u_hi, x_lo, x_hi)
    return TighteningResult(feasible, action, reason, sigma, w, margin, margin_u, u_hi, u_hi_z, x_hw,
                            rpi.s, rpi.alpha, rpi.eps_rel, rpi.eps_abs, rpi.extent, S.growth, design,
                            ((sigma, feasible, margin),), th, tuple(float(r) for r in np.diag(R)))


def _hash(text: str, *arrays) -> str:
    h = hashlib.sha256(text.encode())
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype="<f8")).tobytes())
    return h.hexdigest()


def tighten_with_response(
    cfg: TubeConfig, w_by_sigma: Mapping[float, np.ndarray], sigma: float
) -> TighteningResult:
    """The declared response: tighten at `sigma`; if infeasible, retry each lower level of
    cfg.fallback_sigmas present in `w_by_sigma` ("shrink_sigma"); if none works, "reobserve".
    At each level the faster gains of cfg.fast_R_levels come first, each taken only when its margin
    is at least cfg.fast_gain_min_margin; then R_diag. A lower sigma is never traded for a faster gain."""
    if sigma not in w_by_sigma:
        return _reject(np.full(6, np.nan), f"no bound for sigma {sigma} in table {sorted(w_by_sigma)}", sigma)
    levels = [sigma] + [s for s in cfg.fallback_sigmas if s < sigma and s in w_by_sigma]
    tried: list = []
    first = None
    for s in levels:
        for R in cfg.fast_R_levels:
            r = tighten(cfg, w_by_sigma[s], s, R)
            if r.action == "reject_input":
                break  # the same w_max at R_diag reports it
            tried += [(s, r.feasible and r.margin >= cfg.fast_gain_min_margin, r.margin)]
            if r.feasible and r.margin >= cfg.fast_gain_min_margin:
                return _response(r, s, sigma, first, tried, f"fast ancillary gain R = {R:g}")
        r = tighten(cfg, w_by_sigma[s], s)
        tried += list(r.tried)
        if r.action == "reject_input" and s == sigma:
            return r
        first = r if first is None else first
        if r.feasible:
            return _response(r, s, sigma, first, tried, "")
    return _replace(first, action="reobserve", tried=tuple(tried),
                    reason=first.reason + "; no lower sigma level feasible: re-observe the Target")


def _response(r: TighteningResult, s: float, sigma: float, first: TighteningResult | None, tried: list,
              gain: str) -> TighteningResult:
    """An accepted tightening, as "accept" at the requested level or "shrink_sigma" below it."""
    note = f" with the {gain}" if gain else ""
    if s == sigma:
        return _replace(r, tried=tuple(tried), reason=r.reason + note)
    at = f" (margin {first.margin:.3g})" if first is not None else ""
    return _replace(r, action="shrink_sigma", tried=tuple(tried),
                    reason=f"infeasible at sigma {sigma}{at}; feasible at sigma {s}{note}")


def _replace(r: TighteningResult, **kw) -> TighteningResult:
    return dataclasses.replace(r, **kw)
