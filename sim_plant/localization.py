"""Localization stand-in: Astrobee's map-based localization (NavCam features on a pre-built map of the
ISS module) as flight would receive it: a world pose of the Chaser at a low rate whose error drifts
slowly and which drops out in bursts.

Error model (per axis, seeded):
  p = p_WC + b_p + n_p;  q = q_WC * exp(b_th + n_th)  (attitude error in C);
  b_p, b_th: first-order Gauss-Markov biases (stationary sigma `bias_sigma_*`, correlation time
             `bias_tau_s`): the map's local registration error, which changes as the view changes;
  n_p, n_th: white, N(0, sigma^2) per sample;
  dropouts:  a burst starts at a sample with probability `dropout_start_prob` and lasts a geometric
             number of samples of mean `dropout_mean_s` (no features matched: no pose at all).
The pose reports its sigma as the stationary total sqrt(white^2 + bias^2) per axis, what a consumer
should assume for one pose (the correlation over time is not in the message). The biases keep
evolving through a dropout. With every sigma and the dropout probability zero the pose is the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .rotations import quat_exp, quat_mul, quat_normalize


@dataclass(frozen=True)
class LocalizationPose:
    t_ns: int  # sample time [ns]
    p_WC: np.ndarray  # (3,) [m]
    q_WC: np.ndarray  # (4,) scalar last
    sigma_p_m: float  # [m] 1-sigma per axis (stationary total: white and bias)
    sigma_theta_rad: float  # [rad] 1-sigma per axis, attitude error in C


class LocalizationStandIn:
    """Inputs: `sample(t_ns, p_WC, q_WC)` truth, at the stand-in's rate. Output: `LocalizationPose`, or
    None during a dropout. State: the RNG, the two biases, the dropout burst."""

    def __init__(self, rng: np.random.Generator, sigma_p_m: float, sigma_theta_rad: float,
                 bias_sigma_p_m: float = 0.0, bias_sigma_theta_rad: float = 0.0, bias_tau_s: float = 60.0,
                 dropout_start_prob: float = 0.0, dropout_mean_s: float = 1.0, rate_hz: float = 2.0):  # fmt: skip
        self.rng = rng
        self.sigma_p = float(sigma_p_m)
        self.sigma_th = float(sigma_theta_rad)
        self.bias_sigma_p = float(bias_sigma_p_m)
        self.bias_sigma_th = float(bias_sigma_theta_rad)
        self.tau_s = float(bias_tau_s)
        self.p_start = float(dropout_start_prob)
        # a burst continues at each next sample with probability 1 - 1/L (geometric, mean L samples)
        L = max(1.0, float(dropout_mean_s) * float(rate_hz))
        self.p_continue = 1.0 - 1.0 / L
        # the biases start at a draw from their stationary distribution
        self.b_p = self.bias_sigma_p * rng.standard_normal(3)
        self.b_th = self.bias_sigma_th * rng.standard_normal(3)
        self._t_ns: int | None = None
        self.in_dropout = False
        self.n_samples = 0
        self.n_dropped = 0
        self.sigma_p_total = math.hypot(self.sigma_p, self.bias_sigma_p)
        self.sigma_th_total = math.hypot(self.sigma_th, self.bias_sigma_th)

    @classmethod
    def from_config(cls, rng: np.random.Generator, cfg) -> LocalizationStandIn:
        """From `sim_plant.config.LocalizationConfig`."""
        return cls(rng, cfg.sigma_p_m, cfg.sigma_theta_rad, cfg.bias_sigma_p_m, cfg.bias_sigma_theta_rad,
                   cfg.bias_tau_s, cfg.dropout_start_prob, cfg.dropout_mean_s, cfg.rate_hz)  # fmt: skip

    def _advance(self, t_ns: int) -> None:
        """Gauss-Markov step of both biases to t_ns (exact discretisation: b <- phi b + sqrt(1-phi^2) s w)."""
        if self._t_ns is not None and t_ns > self._t_ns and self.tau_s > 0:
            phi = math.exp(-(t_ns - self._t_ns) * 1e-9 / self.tau_s)
            k = math.sqrt(max(0.0, 1.0 - phi * phi))
            w = self.rng.standard_normal(6)
            self.b_p = phi * self.b_p + k * self.bias_sigma_p * w[:3]
            self.b_th = phi * self.b_th + k * self.bias_sigma_th * w[3:]
        self._t_ns = int(t_ns)

    def sample(self, t_ns: int, p_WC, q_WC) -> LocalizationPose | None:
        self._advance(int(t_ns))
        self.n_samples += 1
        u = self.rng.random()
        self.in_dropout = u < (self.p_continue if self.in_dropout else self.p_start)
        n = self.rng.standard_normal(6)  # drawn in a dropout too: the stream of draws does not depend on it
        if self.in_dropout:
            self.n_dropped += 1
            return None
        p = np.asarray(p_WC, dtype=float) + self.b_p + self.sigma_p * n[:3]
        q = quat_normalize(quat_mul(np.asarray(q_WC, dtype=float), quat_exp(self.b_th + self.sigma_th * n[3:])))
        return LocalizationPose(int(t_ns), p, q, self.sigma_p_total, self.sigma_th_total)
