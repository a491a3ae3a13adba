"""Synthetic HazCam data for the estimator tests: a small ray caster over the Target geometry.

Builds an Open3D mesh of `assets/target_envisat.yaml` (in T) and casts the 224x171 HazCam rays
from a camera pose given in T. Returns organized (171, 224, 3) float32 clouds in H, NaN where
a ray misses, with Gaussian depth noise along the ray and optional flying-pixel outliers.
Independent of sim_plant on purpose (tests only).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import yaml
from scipy.spatial.transform import Rotation

ASSETS = Path(__file__).resolve().parents[2] / "assets"

W_PX, H_PX = 224, 171  # [px]
HFOV_DEG, VFOV_DEG = 62.0, 45.0  # [deg]


def target_mesh() -> o3d.geometry.TriangleMesh:
    """Triangle mesh of the Target's virtual geometry, in T."""
    spec = yaml.safe_load((ASSETS / "target_envisat.yaml").read_text())
    mesh = o3d.geometry.TriangleMesh()
    for prim in spec["primitives"]:
        if prim["type"] == "box":
            sx, sy, sz = prim["size_m"]
            m = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
            m.translate((-sx / 2, -sy / 2, -sz / 2))
        elif prim["type"] == "cylinder":
            m = o3d.geometry.TriangleMesh.create_cylinder(prim["radius_m"], prim["length_m"], resolution=32)
        else:
            raise ValueError(prim["type"])
        R = Rotation.from_quat(prim["q_T"]).as_matrix()
        m.rotate(R, center=(0, 0, 0))
        m.translate(prim["p_T_m"])
        mesh += m
    return mesh


def intrinsics():
    fx = (W_PX / 2) / np.tan(np.radians(HFOV_DEG / 2))
    fy = (H_PX / 2) / np.tan(np.radians(VFOV_DEG / 2))
    return fx, fy, (W_PX - 1) / 2, (H_PX - 1) / 2


class TargetCamera:
    """Casts HazCam rays at the Target mesh. `cloud(R_TH, p_TH)` gives the cloud in H."""

    def __init__(self, range_sigma_m: float = 0.01, outlier_frac: float = 0.0, seed: int = 0):
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(target_mesh()))
        fx, fy, cx, cy = intrinsics()
        u, v = np.meshgrid(np.arange(W_PX), np.arange(H_PX))
        self.dirs_H = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], -1)  # z = 1
        self.range_sigma_m = range_sigma_m
        self.outlier_frac = outlier_frac
        self.rng = np.random.default_rng(seed)

    def cloud(self, R_TH: np.ndarray, p_TH: np.ndarray) -> np.ndarray:
        d_T = self.dirs_H.reshape(-1, 3) @ R_TH.T
        rays = np.hstack([np.broadcast_to(p_TH, d_T.shape), d_T]).astype(np.float32)
        t = self.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()  # in units of |dir|
        hit = np.isfinite(t)
        norm = np.linalg.norm(self.dirs_H.reshape(-1, 3), axis=1)
        rng_m = np.where(hit, t * norm, 0.0) + self.rng.normal(0.0, self.range_sigma_m, t.shape)
        pts = self.dirs_H.reshape(-1, 3) / norm[:, None] * rng_m[:, None]
        pts[~hit] = np.nan
        if self.outlier_frac > 0:
            idx = np.flatnonzero(hit)
            k = int(self.outlier_frac * idx.size)
            bad = self.rng.choice(idx, k, replace=False)
            pts[bad] *= self.rng.uniform(0.5, 1.5, (k, 1))  # flying pixels along the ray
        return pts.reshape(H_PX, W_PX, 3).astype(np.float32)


def look_at(p_T: np.ndarray, target_T=(0.0, 0.0, 0.0), up_T=(0.0, 0.0, 1.0)) -> np.ndarray:
    """R_TH of a camera at p_T looking at target_T (+z_H boresight, +y_H down)."""
    z = np.asarray(target_T, float) - np.asarray(p_T, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up_T)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, (1.0, 0.0, 0.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)
