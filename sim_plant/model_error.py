"""The plant's true Target, drawn from the nominal (a-priori) model by a seeded, declared error.

Flight and ground know only the nominal model (assets/target_envisat.yaml and the Envisat
inertia): what the Chaser's team would have before flight. The plant renders, collides and
integrates the Target as built, which differs from that model by `plant.target.model_error`:

- each geometry dimension (box edge, cylinder radius and length) and each primitive centre
  coordinate: + N(0, geometry_sigma_m^2);
- the centre of mass: at c_T ~ N(0, com_sigma_m^2 I) in the nominal frame. The true body frame T
  keeps the nominal axes (those of the built geometry) and has its origin at the true CoM, so
  every primitive centre, and the mating point, move by -c_T in T;
- each principal moment: x (1 + N(0, moment_rel_sigma^2)); the principal axes: turned by a
  rotation vector ~ N(0, axes_sigma_deg^2 I);
- the Target's position: the declared placement `plant.target.p_WT0_m` + N(0, p_WT_sigma_m^2 I),
  so flight's prior (the declared placement) is a guess, not the truth.

The mating point is a point at a fixed stand-off from the face it mates to: it moves with the
centre of the primitive it is nearest to and, along each of that primitive's axes where it lies
beyond the face, with the change of that half-size.

The draw uses its own stream of the plant seed (`SeedSequence([seed, MODEL_ERROR_STREAM])`),
apart from the sensor streams, so turning a sensor on or off does not change the Target.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .assets import Primitive, TargetGeometry
from .rotations import quat_exp, quat_to_matrix

MODEL_ERROR_STREAM = 0x7A66  # the model error's own entropy word beside the plant seed
MIN_DIMENSION_FRACTION = 0.5  # a drawn dimension never falls below half its nominal value


@dataclass(frozen=True)
class TrueTarget:
    """The Target as built: what the plant uses, and what the evaluator scores against."""

    geometry: TargetGeometry  # primitives and MP in the true T (origin at the true CoM)
    J_T: np.ndarray  # (3, 3) [kg m^2] true inertia about the true CoM, in T
    p_WT0: np.ndarray  # (3,) [m] true initial CoM position in W
    c_T: np.ndarray  # (3,) [m] true CoM in the nominal frame (the nominal model puts it at 0)
    p_T_MP: np.ndarray  # (3,) [m] true mating point in T
    dimension_errors_m: np.ndarray  # (n,) [m] every drawn dimension error (edges, radii, lengths)
    centre_errors_m: np.ndarray  # (n, 3) [m] primitive centre errors, before the CoM shift
    moment_errors_rel: np.ndarray  # (3,) [1] relative error of each principal moment
    axes_error_rad: np.ndarray  # (3,) [rad] rotation vector that turns the principal axes
    p_WT_error_m: np.ndarray  # (3,) [m] true position minus the declared placement

    @property
    def largest_geometry_error_m(self) -> float:
        """[m] the largest error of any dimension, centre coordinate or of the CoM."""
        parts = [np.abs(self.dimension_errors_m), np.abs(self.centre_errors_m).ravel(), np.abs(self.c_T)]
        return float(max((p.max() for p in parts if p.size), default=0.0))


def _dims(pr: Primitive) -> np.ndarray:
    return np.asarray(pr.size, float) if pr.kind == "box" else np.array([pr.radius, pr.length])


def _with_dims(pr: Primitive, d: np.ndarray, p_T: np.ndarray) -> Primitive:
    if pr.kind == "box":
        return replace(pr, size=d, p_T=p_T)
    return replace(pr, radius=float(d[0]), length=float(d[1]), p_T=p_T)


def _half_extents(pr: Primitive) -> np.ndarray:
    """(3,) half extents along the primitive's local axes (a cylinder's x and y: its radius)."""
    if pr.kind == "box":
        return 0.5 * np.asarray(pr.size, float)
    return np.array([pr.radius, pr.radius, 0.5 * pr.length])


def _mp_shift(nominal: Primitive, built: Primitive, p_T_MP: np.ndarray) -> np.ndarray:
    """[m] in T: how the MP moves with the primitive it mates to (centre, and faces it lies beyond)."""
    R = nominal.R_T
    o_L = R.T @ (p_T_MP - nominal.p_T)
    h0, h1 = _half_extents(nominal), _half_extents(built)
    beyond = np.abs(o_L) > h0
    d_L = np.where(beyond, np.sign(o_L) * (h1 - h0), 0.0)
    return (built.p_T - nominal.p_T) + R @ d_L


def nearest_primitive(geom: TargetGeometry, p_T: np.ndarray) -> int:
    """Index of the primitive whose surface box is nearest `p_T` (the MP's host)."""
    best, best_d = 0, np.inf
    for i, pr in enumerate(geom.primitives):
        o = pr.R_T.T @ (p_T - pr.p_T)
        d = float(np.linalg.norm(np.maximum(np.abs(o) - _half_extents(pr), 0.0)))
        if d < best_d:
            best, best_d = i, d
    return best


def draw_true_target(nominal: TargetGeometry, J_T_nominal: np.ndarray, p_WT0_declared: np.ndarray,
                     err, seed: int) -> TrueTarget:
    """The true Target for `seed` under `err` (a `ModelErrorConfig`); all-zero sigmas give the nominal."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), MODEL_ERROR_STREAM]))
    prims, dim_err, ctr_err = [], [], []
    for pr in nominal.primitives:
        d0 = _dims(pr)
        dd = rng.standard_normal(d0.shape) * err.geometry_sigma_m
        d = np.maximum(d0 + dd, MIN_DIMENSION_FRACTION * d0)
        dc = rng.standard_normal(3) * err.geometry_sigma_m
        prims.append(_with_dims(pr, d, pr.p_T + dc))
        dim_err.append(d - d0)
        ctr_err.append(dc)
    c_T = rng.standard_normal(3) * err.com_sigma_m
    eps = rng.standard_normal(3) * err.moment_rel_sigma
    phi = rng.standard_normal(3) * np.radians(err.axes_sigma_deg)
    dp = rng.standard_normal(3) * err.p_WT_sigma_m

    host = nearest_primitive(nominal, nominal.p_T_MP)
    p_T_MP = nominal.p_T_MP + _mp_shift(nominal.primitives[host], prims[host], nominal.p_T_MP) - c_T
    shifted = tuple(replace(pr, p_T=pr.p_T - c_T) for pr in prims)

    J0 = np.asarray(J_T_nominal, float)
    lam, R_TP = np.linalg.eigh(0.5 * (J0 + J0.T))
    lam_true = lam * np.maximum(1.0 + eps, 0.1)
    R = quat_to_matrix(quat_exp(phi)) @ R_TP
    J_T = R @ np.diag(lam_true) @ R.T
    J_T = 0.5 * (J_T + J_T.T)
    return TrueTarget(
        geometry=replace(nominal, primitives=shifted, p_T_MP=p_T_MP),
        J_T=J_T,
        p_WT0=np.asarray(p_WT0_declared, float) + dp,
        c_T=c_T,
        p_T_MP=p_T_MP,
        dimension_errors_m=np.concatenate(dim_err) if dim_err else np.zeros(0),
        centre_errors_m=np.array(ctr_err).reshape(-1, 3),
        moment_errors_rel=lam_true / lam - 1.0,
        axes_error_rad=phi,
        p_WT_error_m=dp,
    )

