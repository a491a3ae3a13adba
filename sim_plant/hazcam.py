"""HazCam stand-in: a time-of-flight camera (pmd pico flexx class) on the Chaser's +x face,
ray cast against the Target's virtual geometry at its true pose.

Each frame casts one ray per pixel (pinhole model of assets/astrobee.yaml) with Open3D's
`RaycastingScene`. The scene holds the Target's primitives as triangle meshes in T, built once;
per frame the rays are moved into T, so nothing is rebuilt. Only the Target is in the scene:
the JEM walls are left out (the background-removed cloud the paper's front end works on).

Range noise grows with range, sigma(r) = sigma_0 + k * r^2, along the ray. A pixel is NaN when
its ray misses, hits outside [range_min, range_max], hits at more than `max_incidence` from the
surface normal, or drops out at random (probability `dropout`). Seeded through the RNG passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .assets import HazCamFacts, TargetGeometry
from .rotations import quat_to_matrix


def primitive_mesh(prim) -> o3d.geometry.TriangleMesh:
    """Legacy triangle mesh of one primitive, placed in T."""
    if prim.kind == "box":
        sx, sy, sz = (float(s) for s in prim.size)
        m = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
        m.translate((-sx / 2, -sy / 2, -sz / 2))
    else:
        m = o3d.geometry.TriangleMesh.create_cylinder(radius=prim.radius, height=prim.length, resolution=48, split=1)
    T = np.eye(4)
    T[:3, :3] = prim.R_T
    T[:3, 3] = prim.p_T
    m.transform(T)
    return m


def target_scene(geometry: TargetGeometry) -> o3d.t.geometry.RaycastingScene:
    """A RaycastingScene with every primitive of the Target, in T."""
    scene = o3d.t.geometry.RaycastingScene()
    for prim in geometry.primitives:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(primitive_mesh(prim)))
    return scene


@dataclass(frozen=True)
class HazCamFrame:
    t_ns: int  # sample time [ns]
    points_H: np.ndarray  # (height, width, 3) float32 [m] in H; NaN where no return
    p_CH: np.ndarray  # (3,) [m] camera extrinsics: H in C
    q_CH: np.ndarray  # (4,) scalar last
    n_valid: int


class HazCam:
    """Inputs: `render(t_ns, p_WC, q_WC, p_WT, q_WT)` truth poses. Output: `HazCamFrame`.
    State: the RNG and the static scene."""

    def __init__(
        self,
        facts: HazCamFacts,
        geometry: TargetGeometry,
        rng: np.random.Generator,
        *,
        sigma_0: float = 0.001,
        sigma_k: float = 0.004,
        dropout: float = 0.0,
        max_incidence_rad: float = math.radians(82.0),
        range_min: float | None = None,
        range_max: float | None = None,
        noise: bool = True,
        nthreads: int = 1,
        roi: bool = True,
    ):
        self.facts = facts
        self.rng = rng
        self.sigma_0, self.sigma_k = float(sigma_0), float(sigma_k)
        self.dropout = float(dropout)
        self.cos_max_inc = math.cos(max_incidence_rad)
        self.rmin = facts.range_min_m if range_min is None else float(range_min)
        self.rmax = facts.range_max_m if range_max is None else float(range_max)
        self.noise = bool(noise)
        self.nthreads = int(nthreads)  # Open3D ray-casting threads (0 = all cores)
        self.W, self.H = facts.width_px, facts.height_px
        self.fx = (self.W / 2) / math.tan(facts.hfov_rad / 2)
        self.fy = (self.H / 2) / math.tan(facts.vfov_rad / 2)
        self.cx, self.cy = (self.W - 1) / 2, (self.H - 1) / 2
        u, v = np.meshgrid(np.arange(self.W), np.arange(self.H))
        d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u, dtype=float)], -1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        self.dirs_H = d.reshape(-1, 3)  # (N, 3) unit, row-major over (v, u)
        self.dirs_H_T32 = np.ascontiguousarray(self.dirs_H.T, dtype=np.float32)  # (3, N)
        self.p_CH = facts.p_CH.copy()
        self.q_CH = facts.q_CH.copy()
        self.R_CH = quat_to_matrix(self.q_CH)
        self.scene = target_scene(geometry)
        self.roi = bool(roi)
        self._pix = np.arange(self.W * self.H).reshape(self.H, self.W)
        corners = []
        for prim in geometry.primitives:
            half = 0.5 * prim.size if prim.kind == "box" else np.array([prim.radius, prim.radius, 0.5 * prim.length])
            signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
            corners.append(prim.p_T + (signs * half) @ prim.R_T.T)
        self._corners_T = np.vstack(corners)  # (8 per primitive, 3) bounding-box corners in T

    def _rays_that_can_hit(self, R_TH: np.ndarray, o_T: np.ndarray) -> np.ndarray | None:
        """Pixel indices inside the image rectangle bounding the projected corners of every
        primitive's bounding box (a ray outside it cannot hit), or None to cast them all
        (a corner at or behind the camera plane). Only speeds up; the frame is the same."""
        c_H = (self._corners_T - o_T) @ R_TH  # rows: R_HT (c - o)
        z = c_H[:, 2]
        if not np.all(z > 1e-3):
            return None
        u = self.fx * c_H[:, 0] / z + self.cx
        v = self.fy * c_H[:, 1] / z + self.cy
        u0, u1 = max(0, math.floor(u.min()) - 1), min(self.W - 1, math.ceil(u.max()) + 1)
        v0, v1 = max(0, math.floor(v.min()) - 1), min(self.H - 1, math.ceil(v.max()) + 1)
        if u0 > u1 or v0 > v1:
            return np.zeros(0, dtype=np.int64)
        return self._pix[v0 : v1 + 1, u0 : u1 + 1].ravel()

    def sigma(self, r: np.ndarray) -> np.ndarray:
        """Range noise standard deviation [m] at range r [m]."""
        return self.sigma_0 + self.sigma_k * np.asarray(r) ** 2

    def render(self, t_ns: int, p_WC, q_WC, p_WT, q_WT) -> HazCamFrame:
        R_WC = quat_to_matrix(q_WC)
        R_WT = quat_to_matrix(q_WT)
        R_TH = R_WT.T @ R_WC @ self.R_CH
        o_T = R_WT.T @ (np.asarray(p_WC) + R_WC @ self.p_CH - np.asarray(p_WT))
        sel = self._rays_that_can_hit(R_TH, o_T) if self.roi else None
        dirs_H_T = self.dirs_H_T32 if sel is None else self.dirs_H_T32[:, sel]
        # (3, N) layout: numpy's small-matrix products and column writes are slow on (N, 3)
        dirs_T = R_TH.astype(np.float32) @ dirs_H_T
        rays = np.concatenate((np.broadcast_to(o_T.astype(np.float32), (dirs_T.shape[1], 3)), dirs_T.T), axis=1)
        hit = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        t_hit = hit["t_hit"].numpy()
        n = self.dirs_H.shape[0]
        j = np.flatnonzero(np.isfinite(t_hit))  # index into the rays cast
        r = t_hit[j].astype(np.float64)
        n_T = hit["primitive_normals"].numpy()[j]
        d_sel = dirs_T[:, j]
        cos_inc = np.abs(n_T[:, 0] * d_sel[0] + n_T[:, 1] * d_sel[1] + n_T[:, 2] * d_sel[2])
        idx = j if sel is None else sel[j]  # pixel index, ascending either way
        ok = (r >= self.rmin) & (r <= self.rmax) & (cos_inc >= self.cos_max_inc)
        idx, r_meas = idx[ok], r[ok]
        if self.noise and idx.size:
            # random numbers only for pixels with a return (the stream stays seeded/deterministic)
            r_meas = r_meas + self.sigma(r_meas) * self.rng.standard_normal(idx.size)
            if self.dropout > 0:
                keep = self.rng.random(idx.size) >= self.dropout
                idx, r_meas = idx[keep], r_meas[keep]
        pts = np.full((n, 3), np.nan, dtype=np.float32)
        pts[idx] = (self.dirs_H[idx] * r_meas[:, None]).astype(np.float32)
        return HazCamFrame(
            t_ns=int(t_ns),
            points_H=pts.reshape(self.H, self.W, 3),
            p_CH=self.p_CH.copy(),
            q_CH=self.q_CH.copy(),
            n_valid=int(idx.size),
        )
