"""PLACEHOLDER Chaser navigation until the SLAM issue lands: not the paper's estimator.

A 15-state error-state EKF (position, velocity, attitude, gyro bias, accelerometer bias):
IMU samples (62.5 Hz, specific force and rate in C; no gravity in the ISS frame) propagate
it; the plant's localization stand-in (a noisy world pose at about 2 Hz, as Astrobee's
map-based localization gives) corrects it. It lets the executive run end to end with the
plant now; the SLAM engineer's estimator replaces it.

Inputs: `add_imu(t_ns, accel_C, gyro_C)`, `add_pose(t_ns, p_WC, q_WC)` (sample times, in any
arrival order within a step), then `step(t_ns)` processes everything up to `t_ns` in sample
time order. Output: `NavEstimate`. State: the nominal state, covariance, and counters.
Attitude error is right-multiplied: R_WC = R_hat exp([dtheta]x), dtheta in C.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from flight.config import NavConfig
from flight.control.attitude import matrix_to_quat
from flight.models.tumble import quat_to_matrix


@dataclass
class NavEstimate:
    """Chaser navigation state (the shape of `msgs.ChaserNav`)."""

    t_ns: int
    p_WC: np.ndarray  # [m]
    v_WC: np.ndarray  # [m/s]
    q_WC: np.ndarray  # [x, y, z, w]
    w_C: np.ndarray  # [rad/s] bias-corrected gyro
    sigma_p: np.ndarray  # [m] per-axis position standard deviation
    sigma_v: np.ndarray  # [m/s]
    sigma_att: np.ndarray  # [rad]
    valid: bool
    source: str = "nav_placeholder"


_I3 = np.eye(3)
_I3.flags.writeable = False


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues), fast for one vector."""
    th2 = float(phi @ phi)
    K = _skew(phi)
    if th2 < 1e-12:
        return _I3 + K + 0.5 * (K @ K)
    th = math.sqrt(th2)
    return _I3 + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / th2) * (K @ K)


def _log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (via its quaternion, w >= 0: the shortest way)."""
    q = matrix_to_quat(R)
    s = math.sqrt(float(q[:3] @ q[:3]))
    if s < 1e-12:
        return 2.0 * q[:3]
    return (2.0 * math.atan2(s, q[3]) / s) * q[:3]


class NavPlaceholder:
    """Error-state EKF on IMU + localization poses (PLACEHOLDER; see module docstring)."""

    def __init__(self, cfg: NavConfig | None = None):
        self.cfg = cfg or NavConfig()
        self.initialized = False
        self.t_ns: int | None = None  # [ns] time of the nominal state
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.R = np.eye(3)
        self.bg = np.zeros(3)
        self.ba = np.zeros(3)
        self.P = np.eye(15)
        self.w_C = np.zeros(3)
        self._imu: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # (t, seq, acc, gyro)
        self._poses: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        self._seq = 0
        self._last_imu: tuple[np.ndarray, np.ndarray] | None = None
        self.n_imu = 0
        self.n_pose = 0
        self.n_rejected = 0
        self.n_late = 0
        self.n_reinit = 0
        self._F = np.eye(15)
        c = self.cfg
        self._Q_rate = np.diag(  # continuous-time process noise densities, squared
            [0.0] * 3 + [c.accel_noise**2] * 3 + [c.gyro_noise**2] * 3 + [c.gyro_bias_walk**2] * 3
            + [c.accel_bias_walk**2] * 3
        )  # fmt: skip
        self._gated = 0

    # ------------------------------------------------------------------ inputs
    def add_imu(self, t_ns: int, accel_C: np.ndarray, gyro_C: np.ndarray) -> None:
        a, g = np.asarray(accel_C, float), np.asarray(gyro_C, float)
        if a.shape != (3,) or g.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(g))):
            self.n_rejected += 1
            return
        self._seq += 1
        bisect.insort(self._imu, (int(t_ns), self._seq, a, g), key=lambda e: (e[0], e[1]))

    def add_pose(
        self, t_ns: int, p_WC: np.ndarray, q_WC: np.ndarray, sigma_p: float = 0.0, sigma_att: float = 0.0
    ) -> None:
        """A localization pose; sigmas <= 0 mean "use the configured ones"."""
        p, q = np.asarray(p_WC, float), np.asarray(q_WC, float)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            self.n_rejected += 1
            return
        nq = np.linalg.norm(q)
        if abs(nq - 1.0) > 1e-2:
            self.n_rejected += 1
            return
        self._seq += 1
        sp = sigma_p if np.isfinite(sigma_p) and sigma_p > 0 else self.cfg.loc_pos_sigma
        sa = sigma_att if np.isfinite(sigma_att) and sigma_att > 0 else self.cfg.loc_att_sigma
        bisect.insort(self._poses, (int(t_ns), self._seq, p, q / nq, sp, sa), key=lambda e: (e[0], e[1]))

    # ------------------------------------------------------------------- step
    def step(self, t_ns: int, coarse: bool = False) -> NavEstimate | None:
        """Process all inputs with sample time <= t_ns in time order; None until initialised.

        `coarse` (the degraded mode when the task overruns): between consecutive poses the
        IMU samples are merged into one propagation step with their mean specific force and
        rate, so the cost no longer grows with the backlog."""
        if coarse:
            self._merge_imu(t_ns)
        while True:
            ti = self._imu[0][0] if self._imu else None
            tp = self._poses[0][0] if self._poses else None
            if (ti is None or ti > t_ns) and (tp is None or tp > t_ns):
                break
            # At equal sample times the IMU goes first: it brings the state to that time.
            if tp is not None and tp <= t_ns and (ti is None or ti > t_ns or tp < ti):
                _, _, p, q, sp, sa = self._poses.pop(0)
                self._pose_update(tp, p, q, sp, sa)
            else:
                _, _, a, g = self._imu.pop(0)
                self._imu_step(ti, a, g)
        if not self.initialized:
            return None
        return self.estimate()

    def _merge_imu(self, t_ns: int) -> None:
        """Replace the runs of IMU samples between poses (up to t_ns) by their means."""
        cuts = sorted({tp for tp, *_ in self._poses if tp <= t_ns} | {t_ns})
        merged, rest, i = [], list(self._imu), 0
        for cut in cuts:
            run = []
            while i < len(rest) and rest[i][0] <= cut:
                run.append(rest[i])
                i += 1
            if len(run) > 1:
                a = np.mean([r[2] for r in run], axis=0)
                g = np.mean([r[3] for r in run], axis=0)
                merged.append((run[-1][0], run[-1][1], a, g))
            else:
                merged += run
        self._imu = merged + rest[i:]

    def estimate(self) -> NavEstimate:
        d = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        ok = bool(np.all(np.isfinite(self.p)) and np.all(np.isfinite(self.P)))
        return NavEstimate(
            t_ns=int(self.t_ns),
            p_WC=self.p.copy(),
            v_WC=self.v.copy(),
            q_WC=matrix_to_quat(self.R),
            w_C=self.w_C.copy(),
            sigma_p=d[0:3],
            sigma_v=d[3:6],
            sigma_att=d[6:9],
            valid=ok,
        )

    # -------------------------------------------------------------- internals
    def _imu_step(self, t_ns: int, a_m: np.ndarray, w_m: np.ndarray) -> None:
        self.n_imu += 1
        if not self.initialized:
            self._last_imu = (a_m, w_m)
            self.t_ns = t_ns
            return
        if t_ns <= self.t_ns:
            self.n_late += 1
            self._last_imu = (a_m, w_m)
            return
        self._propagate(t_ns, a_m, w_m)
        self._last_imu = (a_m, w_m)

    def _propagate(self, t_ns: int, a_m: np.ndarray, w_m: np.ndarray) -> None:
        """Integrate from self.t_ns to t_ns with the sample (a_m, w_m) held over the interval."""
        dt = (t_ns - self.t_ns) * 1e-9
        w = w_m - self.bg
        a = a_m - self.ba
        Ra = self.R @ a
        self.p = self.p + self.v * dt + 0.5 * Ra * dt * dt
        self.v = self.v + Ra * dt
        self.R = self.R @ _exp(w * dt)
        self.w_C = w
        F = self._F
        F[0:3, 3:6] = _I3 * dt
        F[3:6, 6:9] = -(self.R @ _skew(a)) * dt
        F[3:6, 12:15] = -self.R * dt
        F[6:9, 6:9] = _exp(-w * dt)
        F[6:9, 9:12] = -_I3 * dt
        Q = self._Q_rate * dt
        self.P = F @ self.P @ F.T + Q
        self.t_ns = t_ns

    def _pose_update(self, t_ns: int, p_m: np.ndarray, q_m: np.ndarray, sp: float, sa: float) -> None:
        self.n_pose += 1
        c = self.cfg
        R_m = quat_to_matrix(q_m)
        if not self.initialized:
            self.p, self.v, self.R = p_m.copy(), np.zeros(3), R_m
            P = np.zeros(15)
            P[0:3] = c.init_pos_sigma**2
            P[3:6] = c.init_vel_sigma**2
            P[6:9] = c.init_att_sigma**2
            P[9:12] = c.init_gyro_bias_sigma**2
            P[12:15] = c.init_accel_bias_sigma**2
            self.P = np.diag(P)
            self.t_ns = t_ns
            self.initialized = True
            return
        if t_ns > self.t_ns and self._last_imu is not None:
            self._propagate(t_ns, *self._last_imu)  # bring the state to the measurement time
        elif t_ns < self.t_ns:
            self.n_late += 1  # applied at the current time: error ~ v * lateness, small here
        r = np.concatenate([p_m - self.p, _log(self.R.T @ R_m)])
        H = np.zeros((6, 15))
        H[0:3, 0:3] = np.eye(3)
        H[3:6, 6:9] = np.eye(3)
        Rn = np.diag([sp**2] * 3 + [sa**2] * 3)
        S = H @ self.P @ H.T + Rn
        Sinv = np.linalg.inv(S)  # 6 x 6
        if float(r @ Sinv @ r) > c.gate_chi2:
            self.n_rejected += 1
            self._gated += 1
            if self._gated >= c.max_gated:  # the filter, not the poses, is wrong: start again
                self.initialized = False
                self._gated = 0
                self.n_reinit += 1
                self._pose_update(t_ns, p_m, q_m, sp, sa)
            return
        self._gated = 0
        K = self.P @ H.T @ Sinv
        dx = K @ r
        self.p = self.p + dx[0:3]
        self.v = self.v + dx[3:6]
        self.R = self.R @ _exp(dx[6:9])
        self.bg = self.bg + dx[9:12]
        self.ba = self.ba + dx[12:15]
        I_KH = np.eye(15) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ Rn @ K.T
