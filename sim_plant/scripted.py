"""Scripted Chaser motion: a kinematic inspection path for sensor and SLAM benchmarks without
a flight process (paper Section 4.1: lateral arc, vertical arc, approach/recede).

The path is given in spherical coordinates about the Target's centre of mass: range r,
azimuth about W z and elevation from the W x-y plane, starting from the Chaser's initial
position. Each segment moves one coordinate out by `amplitude` and back,
offset(tau) = amplitude * (1 - cos(2 pi tau / duration)) / 2, so velocity is continuous and
zero at the segment ends. The attitude keeps C +x on the Target's centre of mass with C y
horizontal (perpendicular to `z_ref_W`). Velocity, acceleration and angular velocity come from
central differences of the exact path (h = 1 ms; errors ~1e-9 of the signal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .rotations import cross3, matrix_to_quat, quat_conj, quat_log, quat_mul, quat_to_matrix


@dataclass(frozen=True)
class Segment:
    kind: str  # "hold" | "lateral_arc" | "vertical_arc" | "radial"
    duration_s: float  # [s]
    amplitude: float  # [rad] for arcs, [m] for radial (negative = approach)


class ScriptedMotion:
    """Inputs: `pose(t_s, p_WT)`: time since start [s], Target CoM position [m].
    Outputs: (p_WC, v_WC, q_WC, w_C, specific_force_C). Stateless after construction."""

    H = 1e-3  # [s] finite-difference step

    def __init__(self, segments: list[Segment], p_WC0: np.ndarray, p_WT0: np.ndarray, z_ref_W=(0.0, 0.0, 1.0)):
        self.segments = list(segments)
        self.starts = np.cumsum([0.0] + [s.duration_s for s in self.segments])
        d = np.asarray(p_WC0, dtype=float) - np.asarray(p_WT0, dtype=float)
        self.r0 = float(np.linalg.norm(d))
        if self.r0 <= 0:
            raise ValueError("scripted motion needs the Chaser away from the Target centre")
        self.az0 = math.atan2(d[1], d[0])
        self.el0 = math.asin(d[2] / self.r0)
        self.z_ref = np.asarray(z_ref_W, dtype=float) / np.linalg.norm(z_ref_W)

    def _offsets(self, t: float) -> tuple[float, float, float]:
        dr = daz = del_ = 0.0
        for seg, t0 in zip(self.segments, self.starts[:-1], strict=True):
            tau = t - t0
            if 0.0 <= tau <= seg.duration_s and seg.duration_s > 0:
                off = seg.amplitude * 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / seg.duration_s))
                if seg.kind == "lateral_arc":
                    daz += off
                elif seg.kind == "vertical_arc":
                    del_ += off
                elif seg.kind == "radial":
                    dr += off
        return dr, daz, del_

    def _position(self, t: float, p_WT: np.ndarray) -> np.ndarray:
        dr, daz, del_ = self._offsets(t)
        r, az, el = self.r0 + dr, self.az0 + daz, self.el0 + del_
        return p_WT + r * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    def _attitude(self, p_WC: np.ndarray, p_WT: np.ndarray) -> np.ndarray:
        x = p_WT - p_WC
        x /= math.sqrt(float(x @ x))
        y = cross3(self.z_ref, x)
        y /= math.sqrt(float(y @ y))
        z = cross3(x, y)
        return matrix_to_quat(np.array([x, y, z]).T)

    def pose(self, t_s: float, p_WT: np.ndarray, v_WT: np.ndarray | None = None):
        """Kinematic truth at t_s [s]; the Target moves with constant velocity v_WT [m/s]."""
        p_WT = np.asarray(p_WT, dtype=float)
        v_WT = np.zeros(3) if v_WT is None else np.asarray(v_WT, dtype=float)
        h = self.H
        pT = {k: p_WT + k * h * v_WT for k in (-1, 0, 1)}
        pm, p0, pp = (self._position(t_s + k * h, pT[k]) for k in (-1, 0, 1))
        v = (pp - pm) / (2 * h)
        a = (pp - 2 * p0 + pm) / (h * h)
        qm, q0, qp = self._attitude(pm, pT[-1]), self._attitude(p0, pT[0]), self._attitude(pp, pT[1])
        w_C = quat_log(quat_mul(quat_conj(qm), qp)) / (2 * h)
        f_C = quat_to_matrix(q0).T @ a  # no gravity in the JEM: specific force = acceleration
        return p0, v, q0, w_C, f_C
