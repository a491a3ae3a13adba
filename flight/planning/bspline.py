"""Clamped B-splines on [0, t_f] whose samples and derivatives are linear maps of the free parameters.

One spline per axis of W, all sharing one knot vector and one set of basis matrices. The first
two control points fix the start position and velocity, the last two the end position and
velocity, so the boundary conditions hold exactly for any free parameters. With
`P = [P_fix_start; P_free; P_fix_end]` (N x 3, N = n_free + 4) and the boundary data
`bc = [p0, v0, pf, vf]` (4 x 3), the d-th derivative at the sample times is

    X_d = A_d @ P_free + C_d @ bc            (A_d: m x n_free, C_d: m x 4)

Matrices are computed once per (degree, n_free, t_f, sample times).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline


def clamped_knots(degree: int, n_ctrl: int, t_f: float) -> np.ndarray:
    """Uniform clamped knot vector for `n_ctrl` control points on [0, t_f]."""
    n_inner = n_ctrl - degree - 1
    if n_inner < 0:
        raise ValueError(f"n_ctrl={n_ctrl} too small for degree {degree}")
    inner = np.linspace(0.0, t_f, n_inner + 2)[1:-1]
    return np.concatenate([np.zeros(degree + 1), inner, np.full(degree + 1, t_f)])


def basis_matrix(knots: np.ndarray, degree: int, t: np.ndarray, nu: int) -> np.ndarray:
    """(len(t), n_ctrl) matrix of the nu-th derivative of every basis function at t."""
    n_ctrl = len(knots) - degree - 1
    spl = BSpline(knots, np.eye(n_ctrl), degree, extrapolate=False)
    out = spl(np.clip(t, knots[0], knots[-1]), nu)
    return np.nan_to_num(out)


@dataclass
class SplineBasis:
    """Basis matrices of a clamped spline with pinned position/velocity at both ends."""

    degree: int
    n_free: int
    t_f: float
    t: np.ndarray  # (m,) sample times [s] in [0, t_f]
    knots: np.ndarray
    A: list[np.ndarray]  # A[d]: (m, n_free) for d = 0..3
    C: list[np.ndarray]  # C[d]: (m, 4) maps bc = [p0, v0, pf, vf]
    fix: np.ndarray  # (4, 4): rows -> [P0, P1, P_{N-2}, P_{N-1}] as a map of bc

    @property
    def n_ctrl(self) -> int:
        return self.n_free + 4

    def control_points(self, P_free: np.ndarray, bc: np.ndarray) -> np.ndarray:
        """Full (N, 3) control polygon from the free points (n_free, 3) and bc (4, 3)."""
        fixed = self.fix @ bc
        return np.vstack([fixed[:2], P_free, fixed[2:]])

    def evaluate(self, P_free: np.ndarray, bc: np.ndarray, d: int) -> np.ndarray:
        """d-th derivative (m, 3) at the basis sample times."""
        return self.A[d] @ P_free + self.C[d] @ bc

    def spline(self, P_free: np.ndarray, bc: np.ndarray) -> BSpline:
        """A scipy BSpline of the same curve (an independent evaluator for checks and outputs)."""
        return BSpline(self.knots, self.control_points(P_free, bc), self.degree)


def make_basis(degree: int, n_free: int, t_f: float, t: np.ndarray) -> SplineBasis:
    """Build the basis for samples `t`; the end conditions are solved from the end rows exactly."""
    n_ctrl = n_free + 4
    knots = clamped_knots(degree, n_ctrl, t_f)
    t = np.asarray(t, dtype=float)
    full = [basis_matrix(knots, degree, t, d) for d in range(4)]
    ends = np.array([0.0, t_f])
    e0 = basis_matrix(knots, degree, ends, 0)
    e1 = basis_matrix(knots, degree, ends, 1)
    # p(0) = P0, p'(0) = a P0 + b P1 ; p(tf) = P_{N-1}, p'(tf) = c P_{N-2} + d P_{N-1}
    fix = np.zeros((4, 4))
    M0 = np.array([[e0[0, 0], e0[0, 1]], [e1[0, 0], e1[0, 1]]])
    fix[0:2, 0:2] = np.linalg.inv(M0)
    M1 = np.array([[e0[1, -2], e0[1, -1]], [e1[1, -2], e1[1, -1]]])
    fix[2:4, 2:4] = np.linalg.inv(M1)
    free_cols = slice(2, 2 + n_free)
    A, C = [], []
    for B in full:
        A.append(np.ascontiguousarray(B[:, free_cols]))
        fixed_cols = np.concatenate([B[:, :2], B[:, -2:]], axis=1)  # (m, 4) over [P0, P1, PN-2, PN-1]
        C.append(fixed_cols @ fix)
    return SplineBasis(degree, n_free, float(t_f), t, knots, A, C, fix)


def energy_gram(basis: SplineBasis, n_quad: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact integral of |p''|^2 over [0, t_f] as a quadratic in the free points.

    Returns (H (n_free, n_free), G (n_free, 4), K (4, 4)) with
    integral = sum_axes [x^T H x + 2 x^T G b + b^T K b] for x = P_free[:, a], b = bc[:, a].
    Gauss-Legendre with `n_quad` nodes per knot span is exact for the piecewise polynomial.
    """
    brk = np.unique(basis.knots)
    xg, wg = np.polynomial.legendre.leggauss(n_quad)
    ts, ws = [], []
    for a, b in zip(brk[:-1], brk[1:], strict=True):
        ts.append(0.5 * (b - a) * xg + 0.5 * (a + b))
        ws.append(0.5 * (b - a) * wg)
    tq, wq = np.concatenate(ts), np.concatenate(ws)
    B2 = basis_matrix(basis.knots, basis.degree, tq, 2)
    Af = B2[:, 2 : 2 + basis.n_free]
    Cf = np.concatenate([B2[:, :2], B2[:, -2:]], axis=1) @ basis.fix
    H = Af.T @ (wq[:, None] * Af)
    G = Af.T @ (wq[:, None] * Cf)
    K = Cf.T @ (wq[:, None] * Cf)
    return H, G, K
