"""Target virtual geometry for the planner: signed distance of the Chaser sphere to each primitive.

Two implementations of one quantity:
- `sphere_sdf` (analytic, vectorised over via points and primitives, exact gradient w.r.t. the
  sphere centre): used inside the NLP, where it is evaluated thousands of times per solve;
- `FclTarget` (python-fcl `distance` with signed distance / penetration depth, gradient from the
  nearest-point normal): used by the independent fine-grid feasibility check and available to
  the NLP through `collision_backend: fcl`.
The shape comes from `assets/target_envisat.yaml` (primitives in T, the MP, the sphere radius).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from flight.models.tumble import quat_to_matrix

ASSETS = Path(__file__).resolve().parents[2] / "assets"
DEFAULT_GEOMETRY = ASSETS / "target_envisat.yaml"


@dataclass
class Primitive:
    name: str
    kind: str  # "box" | "cylinder"
    half: np.ndarray  # box: half edge lengths (3,); cylinder: (radius, half length, 0)
    p_T: np.ndarray  # (3,) centre in T [m]
    R_TL: np.ndarray  # (3, 3) local -> T


@dataclass
class TargetGeometry:
    primitives: list[Primitive]
    p_T_MP: np.ndarray  # (3,) mating point in T [m]
    chaser_radius_m: float
    digest: str  # sha256 of the geometry file's text

    @property
    def bounding_radius_m(self) -> float:
        """Radius of a ball about the T origin containing every primitive."""
        r = 0.0
        for p in self.primitives:
            ext = np.linalg.norm(p.half) if p.kind == "box" else float(np.hypot(p.half[0], p.half[1]))
            r = max(r, float(np.linalg.norm(p.p_T)) + ext)
        return r


def load_geometry(path: str | Path = DEFAULT_GEOMETRY) -> TargetGeometry:
    """Read the Target geometry YAML; unknown primitive types raise a ValueError naming them."""
    text = Path(path).read_text()
    data = yaml.safe_load(text)
    prims = []
    for i, d in enumerate(data["primitives"]):
        R = quat_to_matrix(np.asarray(d.get("q_T", [0, 0, 0, 1]), dtype=float))
        p = np.asarray(d["p_T_m"], dtype=float)
        if d["type"] == "box":
            half = 0.5 * np.asarray(d["size_m"], dtype=float)
        elif d["type"] == "cylinder":
            half = np.array([float(d["radius_m"]), 0.5 * float(d["length_m"]), 0.0])
        else:
            raise ValueError(f"geometry primitives[{i}].type: unknown primitive type {d['type']!r}")
        prims.append(Primitive(str(d.get("name", f"prim{i}")), d["type"], half, p, R))
    return TargetGeometry(
        prims,
        np.asarray(data["p_T_MP_m"], dtype=float),
        float(data["chaser_radius_m"]),
        hashlib.sha256(text.encode()).hexdigest(),
    )


def _box_sdf(c: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance of points c (..., 3) (box-local) to a box with half extents h, and its gradient."""
    q = np.abs(c) - h
    qp = np.maximum(q, 0.0)
    out = np.sqrt(np.sum(qp * qp, axis=-1))
    inside = np.max(q, axis=-1)
    sd = np.where(out > 0, out, inside)
    s = np.where(c >= 0, 1.0, -1.0)
    g_out = s * qp / np.maximum(out, 1e-300)[..., None]
    g_in = s * (q == inside[..., None])
    grad = np.where((out > 0)[..., None], g_out, g_in)
    return sd, grad


def _cyl_sdf(c: np.ndarray, radius: float, half_len: float) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance of points c (..., 3) (local, axis z) to a solid cylinder, and its gradient."""
    rho = np.hypot(c[..., 0], c[..., 1])
    qx = rho - radius
    qz = np.abs(c[..., 2]) - half_len
    px, pz = np.maximum(qx, 0.0), np.maximum(qz, 0.0)
    out = np.hypot(px, pz)
    inside = np.maximum(qx, qz)
    sd = np.where(out > 0, out, inside)
    safe_rho = np.maximum(rho, 1e-12)
    er = np.stack([c[..., 0] / safe_rho, c[..., 1] / safe_rho, np.zeros_like(rho)], axis=-1)
    ez = np.zeros_like(er)
    ez[..., 2] = np.where(c[..., 2] >= 0, 1.0, -1.0)
    safe_out = np.maximum(out, 1e-300)
    g_out = (px / safe_out)[..., None] * er + (pz / safe_out)[..., None] * ez
    g_in = np.where((qx >= qz)[..., None], er, ez)
    grad = np.where((out > 0)[..., None], g_out, g_in)
    return sd, grad


def union_sdf(geom: TargetGeometry, p_T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance [m] of points p_T (..., 3) in T to the union of the primitives (the nearest one)
    and its gradient in T (..., 3): the known surface, without the Chaser's radius."""
    best_sd, best_g = None, None
    for pr in geom.primitives:
        c_L = (p_T - pr.p_T) @ pr.R_TL
        if pr.kind == "box":
            sd, g_L = _box_sdf(c_L, pr.half)
        else:
            sd, g_L = _cyl_sdf(c_L, pr.half[0], pr.half[1])
        g_T = g_L @ pr.R_TL.T
        if best_sd is None:
            best_sd, best_g = sd, g_T
        else:
            closer = sd < best_sd
            best_sd = np.where(closer, sd, best_sd)
            best_g = np.where(closer[..., None], g_T, best_g)
    return best_sd, best_g


def sphere_sdf(
    geom: TargetGeometry, p_W: np.ndarray, R_WT: np.ndarray, p_WT: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance [m] of the Chaser sphere at p_W (m, 3) to each primitive, and d/dp_W.

    R_WT (m, 3, 3) and p_WT (m, 3) give the Target pose at each sample. Returns
    sd (m, n_prim) (negative = penetration depth) and grad (m, n_prim, 3) in W.
    """
    c_T = np.einsum("kji,kj->ki", R_WT, p_W - p_WT)  # R_TW (p - p_WT)
    sds, grads = [], []
    for pr in geom.primitives:
        c_L = (c_T - pr.p_T) @ pr.R_TL  # R_LT c
        if pr.kind == "box":
            sd, g_L = _box_sdf(c_L, pr.half)
        else:
            sd, g_L = _cyl_sdf(c_L, pr.half[0], pr.half[1])
        g_T = g_L @ pr.R_TL.T
        g_W = np.einsum("kij,kj->ki", R_WT, g_T)
        sds.append(sd - geom.chaser_radius_m)
        grads.append(g_W)
    return np.stack(sds, axis=1), np.stack(grads, axis=1)


class FclTarget:
    """python-fcl model of the Target primitives and the Chaser sphere (signed distance queries)."""

    def __init__(self, geom: TargetGeometry):
        import fcl

        self._fcl = fcl
        self.geom = geom
        self._objs = []
        for pr in geom.primitives:
            if pr.kind == "box":
                shape = fcl.Box(*(2.0 * pr.half))
            else:
                shape = fcl.Cylinder(pr.half[0], 2.0 * pr.half[1])
            self._objs.append((pr, fcl.CollisionObject(shape, fcl.Transform())))
        self._sphere = fcl.CollisionObject(fcl.Sphere(geom.chaser_radius_m), fcl.Transform())
        self._brad = [
            float(np.linalg.norm(pr.half)) if pr.kind == "box" else float(np.hypot(pr.half[0], pr.half[1]))
            for pr in geom.primitives
        ]
        self._req = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)

    def distances(
        self, p_W: np.ndarray, R_WT: np.ndarray, p_WT: np.ndarray, skip_beyond_m: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Same contract as `sphere_sdf`, computed by fcl; gradient = unit normal from the nearest point.

        With `skip_beyond_m`, a primitive whose bounding ball is farther than that from the sphere
        is not queried: its entry is the bounding-ball distance, a lower bound of the true one.
        """
        fcl = self._fcl
        m = len(p_W)
        sd = np.empty((m, len(self._objs)))
        grad = np.zeros((m, len(self._objs), 3))
        for k in range(m):
            self._sphere.setTransform(fcl.Transform(np.asarray(p_W[k], dtype=float)))
            for j, (pr, obj) in enumerate(self._objs):
                if skip_beyond_m is not None:
                    c_W = R_WT[k] @ pr.p_T + p_WT[k]
                    gap = float(np.linalg.norm(p_W[k] - c_W)) - self._brad[j] - self.geom.chaser_radius_m
                    if gap > skip_beyond_m:
                        sd[k, j] = gap
                        continue
                obj.setTransform(fcl.Transform(R_WT[k] @ pr.R_TL, R_WT[k] @ pr.p_T + p_WT[k]))
                res = fcl.DistanceResult()
                d = fcl.distance(self._sphere, obj, self._req, res)
                sd[k, j] = d
                n = p_W[k] - np.asarray(res.nearest_points[1])
                nn = np.linalg.norm(n)
                if nn > 1e-9:
                    # The sphere centre lies inside the primitive when the penetration exceeds the radius.
                    sign = 1.0 if d + self.geom.chaser_radius_m > 0 else -1.0
                    grad[k, j] = sign * n / nn
        return sd, grad
