"""Localization stand-in: a noisy world pose of the Chaser, as Astrobee's own localization
(mapped visual landmarks) would give flight, at a low rate.

p = p_WC + N(0, sigma_p^2 I); q = q_WC * exp(N(0, sigma_theta^2 I)) (error in C). Seeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import quat_exp, quat_mul, quat_normalize


@dataclass(frozen=True)
class LocalizationPose:
    t_ns: int  # sample time [ns]
    p_WC: np.ndarray  # (3,) [m]
    q_WC: np.ndarray  # (4,) scalar last
    sigma_p_m: float  # [m] 1-sigma per axis
    sigma_theta_rad: float  # [rad] 1-sigma per axis, attitude error in C


class LocalizationStandIn:
    """Inputs: `sample(t_ns, p_WC, q_WC)` truth. Output: `LocalizationPose`. State: the RNG."""

    def __init__(self, rng: np.random.Generator, sigma_p_m: float, sigma_theta_rad: float):
        self.rng = rng
        self.sigma_p = float(sigma_p_m)
        self.sigma_th = float(sigma_theta_rad)

    def sample(self, t_ns: int, p_WC, q_WC) -> LocalizationPose:
        n = self.rng.standard_normal(6)
        p = np.asarray(p_WC, dtype=float) + self.sigma_p * n[:3]
        q = quat_normalize(quat_mul(np.asarray(q_WC, dtype=float), quat_exp(self.sigma_th * n[3:])))
        return LocalizationPose(int(t_ns), p, q, self.sigma_p, self.sigma_th)
