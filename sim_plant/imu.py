"""IMU stand-in (Astrobee's Epson M-G362): accelerometer and gyro with white noise, bias random
walk and saturation, seeded.

Model per sample k at period dt (discrete equivalent of the continuous densities):
    b_{k+1} = b_k + sigma_rw * sqrt(dt) * n_b,          n_b ~ N(0, I)
    y_k     = clip(x_k + b_k + sigma_d / sqrt(dt) * n_y, +-saturation)
where x is the truth (specific force in C [m/s^2], angular rate of C [rad/s]; the IMU frame is C
at the CoM). The bias used for sample k is the one before the update, so `bias` returned with a
sample is the bias that corrupted it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImuSample:
    t_ns: int  # sample time [ns]
    accel_C: np.ndarray  # (3,) measured specific force [m/s^2]
    gyro_C: np.ndarray  # (3,) measured angular rate [rad/s]
    accel_bias_C: np.ndarray  # (3,) truth bias in this sample [m/s^2] (for evaluation only)
    gyro_bias_C: np.ndarray  # (3,) truth bias [rad/s]
    saturated: bool


class ImuModel:
    """Inputs: `sample(t_ns, specific_force_C, w_C)` at the IMU rate. Output: `ImuSample`.
    State: accel and gyro biases, the RNG. `dt_s` is the sample period the densities refer to."""

    def __init__(
        self,
        dt_s: float,
        rng: np.random.Generator,
        *,
        accel_noise_density: float,
        accel_bias_random_walk: float,
        gyro_noise_density: float,
        gyro_bias_random_walk: float,
        accel_bias0: np.ndarray | None = None,
        gyro_bias0: np.ndarray | None = None,
        accel_saturation: float = math.inf,
        gyro_saturation: float = math.inf,
    ):
        self.dt = float(dt_s)
        self.rng = rng
        self.sig_a = accel_noise_density / math.sqrt(self.dt)  # [m/s^2] per sample
        self.sig_g = gyro_noise_density / math.sqrt(self.dt)  # [rad/s] per sample
        self.sig_ba = accel_bias_random_walk * math.sqrt(self.dt)  # [m/s^2] per sample
        self.sig_bg = gyro_bias_random_walk * math.sqrt(self.dt)  # [rad/s] per sample
        self.b_a = np.zeros(3) if accel_bias0 is None else np.asarray(accel_bias0, dtype=float).copy()
        self.b_g = np.zeros(3) if gyro_bias0 is None else np.asarray(gyro_bias0, dtype=float).copy()
        self.sat_a = float(accel_saturation)
        self.sat_g = float(gyro_saturation)

    def sample(self, t_ns: int, specific_force_C: np.ndarray, w_C: np.ndarray) -> ImuSample:
        n = self.rng.standard_normal(12)
        a = np.asarray(specific_force_C, dtype=float) + self.b_a + self.sig_a * n[0:3]
        g = np.asarray(w_C, dtype=float) + self.b_g + self.sig_g * n[3:6]
        sat = bool(np.any(np.abs(a) > self.sat_a) or np.any(np.abs(g) > self.sat_g))
        out = ImuSample(
            t_ns=int(t_ns),
            accel_C=np.clip(a, -self.sat_a, self.sat_a),
            gyro_C=np.clip(g, -self.sat_g, self.sat_g),
            accel_bias_C=self.b_a.copy(),
            gyro_bias_C=self.b_g.copy(),
            saturated=sat,
        )
        self.b_a = self.b_a + self.sig_ba * n[6:9]
        self.b_g = self.b_g + self.sig_bg * n[9:12]
        return out
