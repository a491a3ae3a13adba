"""Pointing control: keep the Chaser's +x axis (the HazCam side) on the Target's centre of mass.

Paper 2.3: a field-of-view constraint; torques are limited to about a tenth of the force
limits, ~[0.0452, 0.0216, 0.0257] N m, which bounds how fast the Chaser can turn.

The law is quaternion feedback in two loops, saturated so it never asks for more torque than
the limit: the attitude error `e` (twice the vector part of the error quaternion, shortest
way) gives a rate command `w_ref = -(Kp/Kd) e`, clipped to `w_max`, plus the line-of-sight
rate feed-forward; the rate loop gives `tau = Kd (w_ref - w) + w x J w`, scaled down as a
whole vector until every axis is within `tau_max_C`. The rate limit keeps the saturated
turn from overshooting: stopping from `w_max` needs only a small angle at the torque limit.

Inputs: navigation (`q_WC`, `w_C`, `p_WC`, `v_WC`) and the Target centre (`p_WT`, `v_WT`).
Output: `tau_C` [N m] and diagnostics. State: none (a pure law).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.config import AttitudeConfig
from flight.models.tumble import quat_to_matrix


@dataclass
class AttitudeOutput:
    tau_C: np.ndarray  # [N m] commanded torque in C
    q_WC_des: np.ndarray  # desired attitude [x, y, z, w]
    err_rad: float  # [rad] pointing error of +x from the line of sight
    saturated: bool


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors (np.cross is slow on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion [x, y, z, w] (w >= 0) of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s])
    q /= math.sqrt(float(q @ q))
    return -q if q[3] < 0 else q


def pointing_attitude(p_WC: np.ndarray, p_WT: np.ndarray, R_WC: np.ndarray) -> np.ndarray:
    """Desired R_WC: x on the line of sight to the Target, roll kept as close to the current one as possible."""
    los = np.asarray(p_WT, float) - np.asarray(p_WC, float)
    n = _norm(los)
    if n < 1e-6:
        return R_WC.copy()
    x = los / n
    z = R_WC[:, 2] - (R_WC[:, 2] @ x) * x
    if _norm(z) < 1e-6:  # current z on the line of sight: use current y to fix roll
        y = R_WC[:, 1] - (R_WC[:, 1] @ x) * x
        y /= _norm(y)
        z = _cross(x, y)
    else:
        z /= _norm(z)
        y = _cross(z, x)
    return np.column_stack([x, y, z])


class AttitudeController:
    """Saturated quaternion-feedback pointing law (see module docstring)."""

    def __init__(self, cfg: AttitudeConfig | None = None):
        cfg = cfg or AttitudeConfig()
        self.cfg = cfg
        self.J = np.diag(cfg.J_C)  # [kg m^2]
        self.tau_max = np.asarray(cfg.tau_max_C, float)  # [N m]
        wn, z = cfg.omega_n, cfg.zeta
        self.Kp = self.J * (wn * wn)  # [N m / rad]
        self.Kd = self.J * (2.0 * z * wn)  # [N m s / rad]
        self.w_max = cfg.w_max  # [rad/s]
        self._kp_kd = np.diag(self.Kp) / np.diag(self.Kd)  # [1/s]

    def step(
        self,
        t_ns: int,
        q_WC: np.ndarray,
        w_C: np.ndarray,
        p_WC: np.ndarray,
        p_WT: np.ndarray,
        v_WC: np.ndarray | None = None,
        v_WT: np.ndarray | None = None,
    ) -> AttitudeOutput:
        q = np.asarray(q_WC, float)
        R_WC = quat_to_matrix(q / math.sqrt(float(q @ q)))
        R_des = pointing_attitude(p_WC, p_WT, R_WC)
        return self.track(R_WC, np.asarray(w_C, float), R_des, self._los_rate(p_WC, p_WT, v_WC, v_WT))

    def track(self, R_WC: np.ndarray, w_C: np.ndarray, R_WC_des: np.ndarray, w_des_W: np.ndarray) -> AttitudeOutput:
        """Torque to bring R_WC to R_WC_des (with desired rate `w_des_W`, in W)."""
        R_err = R_WC_des.T @ R_WC  # current relative to desired, in the desired frame
        q_err = matrix_to_quat(R_err)  # shortest way: w >= 0
        e_C = 2.0 * q_err[:3]  # [rad] small-angle error, in C (≈ desired frame)
        w_ref = -self._kp_kd * e_C
        n = math.sqrt(float(w_ref @ w_ref))
        if n > self.w_max:
            w_ref *= self.w_max / n
        w_ref = w_ref + R_WC.T @ w_des_W
        tau = self.Kd @ (w_ref - w_C) + _cross(w_C, self.J @ w_C)
        scale = float(np.max(np.abs(tau) / self.tau_max))
        saturated = bool(scale > 1.0)
        if saturated:
            tau = tau / scale
        x_C_W = R_WC[:, 0]
        x_des = R_WC_des[:, 0]
        err = math.acos(min(1.0, max(-1.0, float(x_C_W @ x_des))))
        return AttitudeOutput(tau, matrix_to_quat(R_WC_des), err, saturated)

    @staticmethod
    def _los_rate(p_WC, p_WT, v_WC, v_WT) -> np.ndarray:
        """[rad/s] in W: rate of the line of sight, so a moving Chaser keeps pointing without lag."""
        if v_WC is None and v_WT is None:
            return np.zeros(3)
        r = np.asarray(p_WT, float) - np.asarray(p_WC, float)
        v = (np.zeros(3) if v_WT is None else np.asarray(v_WT, float)) - (
            np.zeros(3) if v_WC is None else np.asarray(v_WC, float)
        )
        rr = float(r @ r)
        if rr < 1e-9:
            return np.zeros(3)
        return _cross(r, v) / rr
