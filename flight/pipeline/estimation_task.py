"""The slam task (MLP, 1 Hz): `flight.estimation.slam.Slam` on the IMU and HazCam clouds.

Inputs: IMU samples and clouds in sample-time order (the executive hands over only samples
at least one tick old, so deterministic runs are reproducible). Output per run: the Target's
centre of mass for pointing and safety (`TargetInfo`), the full Target estimate
(`flight.estimation.slam.TargetEstimate`: frame G before the principal axes are found, T
after the "snap"), SLAM's Chaser estimate, and SLAM's event strings. Never raises.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from flight.estimation.config import SlamConfig
from flight.estimation.slam import LOST, VALID, ChaserNav, Slam, TargetEstimate


@dataclass
class EstimationOutput:
    t_ns: int
    target: TargetEstimate | None  # newest estimate (None before the first Target keyframe)
    chaser: ChaserNav | None
    new_keyframe: bool
    events: list[str] = field(default_factory=list)
    counters: dict = field(default_factory=dict)


class EstimationTask:
    """Holds the SLAM estimator; `step(t_ns)` runs a keyframe when one is due."""

    def __init__(self, cfg: SlamConfig, J_T, p_WC0, q_WC0):
        if cfg.J_T is None:  # the Target inertia is known a priori (paper 4.4.1)
            cfg = replace(cfg, J_T=tuple(float(v) for v in np.asarray(J_T, float).ravel()))
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(np.asarray(q_WC0, float)).as_matrix()
        T[:3, 3] = np.asarray(p_WC0, float)
        self.slam = Slam(cfg, T_WC0=T, t0_ns=0)
        self.target: TargetEstimate | None = None
        self.chaser: ChaserNav | None = None
        self.n_estimates = 0  # Target estimates produced (a new one bumps the count)
        self.axes_t_ns: int | None = None  # when the principal axes were first found

    def add_imu(self, t_ns: int, a_C, w_C) -> None:
        self.slam.add_imu(t_ns, a_C, w_C)

    def add_cloud(self, t_ns: int, cloud_H) -> None:
        self.slam.add_cloud(t_ns, cloud_H)

    def step(self, t_ns: int) -> EstimationOutput:
        out = self.slam.step(t_ns)
        if out is None:
            return EstimationOutput(t_ns, self.target, self.chaser, False)
        self.chaser = out.chaser
        if out.target is not None:
            self.target = out.target
            self.n_estimates += 1
            if out.target.axes_found and self.axes_t_ns is None:
                self.axes_t_ns = int(out.target.t_ns)
        return EstimationOutput(t_ns, self.target, self.chaser, True, list(out.events), dict(out.counters))

    @staticmethod
    def usable(est: TargetEstimate | None) -> bool:
        return est is not None and est.health != LOST and bool(np.all(np.isfinite(est.q_WT)))

    @staticmethod
    def chaser_pose_sigma(c: ChaserNav) -> tuple[float, float]:
        """[m], [rad] 1-sigma of SLAM's Chaser pose (largest axis), for the IMU filter's update."""
        cov = np.asarray(c.cov_pose, float)
        s_att = float(np.sqrt(max(np.max(np.diag(cov)[:3]), 0.0)))
        s_p = float(np.sqrt(max(np.max(np.diag(cov)[3:]), 0.0)))
        return s_p, s_att

    @staticmethod
    def chaser_valid(c: ChaserNav | None) -> bool:
        return c is not None and c.health == VALID
