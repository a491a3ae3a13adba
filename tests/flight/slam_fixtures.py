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


# ---------------------------------------------------------------- a synthetic observation scenario

J_ENVISAT = np.array([[17023.3, 397.1, -2171.4], [397.1, 124825.7, 344.2], [-2171.4, 344.2, 129112.2]])  # [kg m^2]
IMU_RATE_HZ = 62.5  # [Hz]


def chaser_look_at_W(p_WC: np.ndarray, target_W=(0.0, 0.0, 0.0)) -> np.ndarray:
    """R_WC with +x_C towards the target and +z_C roughly along -z_W (Astrobee-like, z down)."""
    x = np.asarray(target_W, float) - p_WC
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, -1.0])
    z = z - x * (x @ z)
    z /= np.linalg.norm(z)
    return np.stack([x, np.cross(z, x), z], axis=1)


class Scenario:
    """Target tumbling at the W origin, Chaser holding (or moving on an arc) 1.5 m away on -y.

    Truth at IMU rate: t_s, q_WT, w_T, p_WC, v_WC, R_WC, w_C, a_W. `imu(seed)` gives noisy samples
    with constant biases; `T_TH(i)` the camera pose in T at sample i (for ray casting).
    """

    def __init__(
        self,
        duration_s=30.0,
        w0_deg=(0.0, 3.53, 3.53),
        J_T=J_ENVISAT,
        arc_m=0.0,
        arc_period_s=60.0,
        q_WT0=(0.0, 0.0, 0.0, 1.0),
    ):
        from flight.estimation.config import HazCamConfig

        n = int(round(duration_s * IMU_RATE_HZ)) + 1
        self.t_s = np.arange(n) / IMU_RATE_HZ
        self.J_T = J_T
        from flight.models.tumble import propagate

        q, w = propagate(np.asarray(q_WT0, float), np.radians(w0_deg), J_T, self.t_s, max_step_s=0.016)
        self.q_WT, self.w_T = q, w
        om = 2 * np.pi / arc_period_s
        ph = om * self.t_s
        # starts at rest (the graph's prior): x = A (1 - cos), z = 0.3 A (1 - cos 2)
        self.p_WC = np.stack([arc_m * (1 - np.cos(ph)), -1.5 + 0 * ph, 0.3 * arc_m * (1 - np.cos(2 * ph))], 1)
        self.v_WC = np.stack([arc_m * om * np.sin(ph), 0 * ph, 0.6 * arc_m * om * np.sin(2 * ph)], 1)
        self.a_W = np.stack([arc_m * om**2 * np.cos(ph), 0 * ph, 1.2 * arc_m * om**2 * np.cos(2 * ph)], 1)
        self.R_WC = np.array([chaser_look_at_W(p) for p in self.p_WC])
        rel = np.einsum("nji,njk->nik", self.R_WC[:-1], self.R_WC[1:])
        wc = Rotation.from_matrix(rel).as_rotvec() * IMU_RATE_HZ
        self.w_C = np.vstack([wc, wc[-1:]])  # body rate, forward difference
        hz = HazCamConfig()
        self.R_CH = Rotation.from_quat(hz.q_CH).as_matrix()
        self.p_CH = np.array(hz.p_CH_m)

    def T_WC(self, i: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R_WC[i], self.p_WC[i]
        return T

    def R_WT(self, i: int) -> np.ndarray:
        return Rotation.from_quat(self.q_WT[i]).as_matrix()

    def T_TH(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        R_TW = self.R_WT(i).T
        R_TH = R_TW @ self.R_WC[i] @ self.R_CH
        p_TH = R_TW @ (self.p_WC[i] + self.R_WC[i] @ self.p_CH)  # Target CoM at the W origin
        return R_TH, p_TH

    def imu(
        self,
        seed=0,
        gyro_density=3.4907e-05,
        accel_density=9.8067e-04,
        gyro_bias=(1e-3, -5e-4, 8e-4),
        accel_bias=(1e-3, -5e-4, 5e-4),
    ):
        """Noisy IMU samples (Epson densities of assets/astrobee.yaml) with constant biases."""
        rng = np.random.default_rng(seed)
        sq = np.sqrt(IMU_RATE_HZ)
        a_C = np.einsum("nji,nj->ni", self.R_WC, self.a_W) + np.asarray(accel_bias)
        a_C = a_C + rng.normal(0, accel_density * sq, a_C.shape)
        w_C = self.w_C + np.asarray(gyro_bias) + rng.normal(0, gyro_density * sq, self.w_C.shape)
        return a_C, w_C
