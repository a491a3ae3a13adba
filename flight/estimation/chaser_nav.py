"""Chaser navigation for control: an error-state EKF on the IMU, corrected by absolute Chaser poses.

A 15-state error-state EKF (position, velocity, attitude, gyro bias, accelerometer bias): IMU
samples (62.5 Hz, specific force and rate in C; no gravity in the ISS frame) propagate it, each
sample held over the tick that ends at its time (the plant's IMU reports the mean specific force
of the last tick); absolute poses of the Chaser correct it: SLAM's keyframe poses (1 Hz, with
their covariance, ~1 s late) or the plant's localization stand-in (~2 Hz). Attitude error is
right-multiplied: R_WC = R_hat exp([dtheta]x), dtheta in C.

Start: from a declared pose at a declared time (the placement the mission set; the Chaser at
rest) with the covariance the caller declares, or, without one, from the first pose. While the
caller says the Chaser is at rest (`step(..., at_rest=True)`: the mission declares it so and
flight commands neither force nor torque), a pseudo-measurement every `rest_update_s`: zero
velocity, and the mean gyro reading since the last one is the gyro bias (zero rate).

Latency: a measurement whose sample time is older than the filter's state is applied where it
belongs. The filter keeps its state after each input of the last `history_s`; it goes back to
the state before the measurement's time, applies it, and runs the later inputs again, so the
result is that of a filter that got every input in sample-time order. Inputs older than the
history are dropped and counted (`n_too_old`).

Inputs: `add_imu(t_ns, accel_C, gyro_C)`, `add_pose(t_ns, p_WC, q_WC, sigma_p, sigma_att, cov)`
(sample times, any arrival order); `step(t_ns, coarse, at_rest)` processes everything with sample
time <= t_ns. Output: `NavEstimate`. No I/O, no clock.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from flight.config import NavConfig
from flight.control.attitude import matrix_to_quat
from flight.models.tumble import quat_to_matrix
from interfaces.timebase import LLP_TICK_NS, s_to_ns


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
    source: str = "imu_ekf"
    t_aided_ns: int | None = None  # [ns] sample time of the last accepted pose or rest update (None: never)


_I3 = np.eye(3)
_I3.flags.writeable = False
_H_POSE = np.zeros((6, 15))
_H_POSE[0:3, 6:9] = np.eye(3)  # rows: attitude (in C), position (in W); the pose covariance's order
_H_POSE[3:6, 0:3] = np.eye(3)
_H_POSE.flags.writeable = False
_H_REST = np.zeros((6, 15))
_H_REST[0:3, 3:6] = np.eye(3)  # velocity
_H_REST[3:6, 9:12] = np.eye(3)  # gyro bias
_H_REST.flags.writeable = False

# Sort order of inputs with the same sample time: the IMU sample brings the state to that time first.
_IMU, _REST, _POSE = 0, 1, 2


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


class ChaserNavFilter:
    """Error-state EKF on the IMU + absolute poses, with latency handling; see the module docstring."""

    def __init__(self, cfg: NavConfig | None = None, source: str = "imu_ekf"):
        self.cfg = c = cfg or NavConfig()
        self.source = source
        self.initialized = False
        self.t_ns: int | None = None  # [ns] time of the nominal state
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.R = np.eye(3)
        self.bg = np.zeros(3)
        self.ba = np.zeros(3)
        self.P = np.eye(15)
        self.w_C = np.zeros(3)
        self._last_imu: tuple[np.ndarray, np.ndarray] | None = None
        self.t_aided_ns: int | None = None
        self._gated = 0  # consecutive gated poses
        self.counts = dict.fromkeys(("imu", "pose", "gated", "reinit", "rest", "rest_gated"), 0)
        # Input counters (counted once, when an input arrives or is dropped):
        self.n_rejected = 0  # malformed inputs
        self.n_late = 0  # inputs older than the state when they were processed: applied by going back
        self.n_too_old = 0  # inputs older than the history: dropped
        self._pending: list[tuple] = []  # (t_ns, order, seq, payload) not yet processed
        self._log: list[tuple] = []  # processed inputs of the last history_s, in order
        self._states: list[tuple] = []  # the filter state after each of them
        self._base: tuple = ()  # the state before the first kept input (set below)
        self._seq = 0
        self._next_rest_ns: int | None = None
        self._history_ns = s_to_ns(c.history_s)
        self._rest_ns = s_to_ns(c.rest_update_s)
        self._imu_dt_s = LLP_TICK_NS * 1e-9  # [s] the IMU's sample period (62.5 Hz)
        self._F = np.eye(15)
        self._Q_rate = np.diag(  # continuous-time process noise densities, squared
            [0.0] * 3 + [c.accel_noise**2] * 3 + [c.gyro_noise**2] * 3 + [c.gyro_bias_walk**2] * 3
            + [c.accel_bias_walk**2] * 3
        )  # fmt: skip
        self._base = self._snapshot()

    # ------------------------------------------------------------------ start
    def start(self, t_ns: int, p_WC, q_WC, sigma_p: float, sigma_att: float, sigma_v: float) -> None:
        """Initialise at a declared pose at rest: position, attitude, velocity sigmas as declared,
        biases with the configured (data-sheet) sigmas."""
        c = self.cfg
        self.p = np.asarray(p_WC, float).copy()
        self.R = quat_to_matrix(np.asarray(q_WC, float) / np.linalg.norm(q_WC))
        self.v = np.zeros(3)
        self.P = np.diag([sigma_p**2] * 3 + [sigma_v**2] * 3 + [sigma_att**2] * 3
                         + [c.init_gyro_bias_sigma**2] * 3 + [c.init_accel_bias_sigma**2] * 3)  # fmt: skip
        self.t_ns = int(t_ns)
        self.initialized = True
        self._base = self._snapshot()

    # ------------------------------------------------------------------ inputs
    def add_imu(self, t_ns: int, accel_C: np.ndarray, gyro_C: np.ndarray) -> None:
        a, g = np.asarray(accel_C, float), np.asarray(gyro_C, float)
        if a.shape != (3,) or g.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(g))):
            self.n_rejected += 1
            return
        self._add(int(t_ns), _IMU, (a, g))

    def add_pose(self, t_ns: int, p_WC: np.ndarray, q_WC: np.ndarray, sigma_p: float = 0.0, sigma_att: float = 0.0,
                 cov: np.ndarray | None = None) -> None:  # fmt: skip
        """An absolute pose. Its covariance: `cov` (6, 6) [attitude error in C rad^2, position in W m^2],
        else per-axis sigmas [m], [rad]; sigmas <= 0 mean the configured localization ones."""
        p, q = np.asarray(p_WC, float), np.asarray(q_WC, float)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            self.n_rejected += 1
            return
        nq = np.linalg.norm(q)
        if abs(nq - 1.0) > 1e-2:
            self.n_rejected += 1
            return
        if cov is not None:
            Rn = np.asarray(cov, float)
            if Rn.shape != (6, 6) or not np.all(np.isfinite(Rn)) or np.any(np.linalg.eigvalsh(0.5 * (Rn + Rn.T)) <= 0):
                self.n_rejected += 1
                return
            Rn = 0.5 * (Rn + Rn.T)
        else:
            sp = sigma_p if np.isfinite(sigma_p) and sigma_p > 0 else self.cfg.loc_pos_sigma
            sa = sigma_att if np.isfinite(sigma_att) and sigma_att > 0 else self.cfg.loc_att_sigma
            Rn = np.diag([sa**2] * 3 + [sp**2] * 3)
        self._add(int(t_ns), _POSE, (p, q / nq, Rn))

    def _add(self, t_ns: int, order: int, payload) -> None:
        self._seq += 1
        bisect.insort(self._pending, (t_ns, order, self._seq, payload), key=lambda e: e[:3])

    # ------------------------------------------------------------------- step
    def step(self, t_ns: int, coarse: bool = False, at_rest: bool = False) -> NavEstimate | None:
        """Process every input with sample time <= t_ns, in sample-time order; None until initialised.

        `at_rest`: the Chaser is declared at rest now (a zero-velocity update at t_ns, at most every
        `rest_update_s`). `coarse` (the degraded mode when the task overruns): the new IMU samples
        between consecutive poses are merged into one propagation step with their mean specific force
        and rate, so the cost no longer grows with the backlog."""
        k = bisect.bisect_right(self._pending, (t_ns, _POSE + 1), key=lambda e: e[:2])
        new, self._pending = self._pending[:k], self._pending[k:]
        if at_rest and self.initialized and (self._next_rest_ns is None or t_ns >= self._next_rest_ns):
            self._next_rest_ns = (t_ns // self._rest_ns + 1) * self._rest_ns  # on a fixed grid
            self._seq += 1
            new.append((int(t_ns), _REST, self._seq, None))
            new.sort(key=lambda e: e[:3])
        if coarse:
            new = self._merged(new)
        if new:
            self._process(new)
        if not self.initialized:
            return None
        return self.estimate()

    def _process(self, new: list[tuple]) -> None:
        """Apply `new` (sorted) after the kept inputs; go back first if one belongs before them."""
        first = new[0][:3]
        t_base = self._base[0] if self._base[0] is not None else -1
        if self._log and first < self._log[-1][:3]:
            if new[0][0] < t_base:
                self.n_too_old += sum(1 for e in new if e[0] < t_base)
                new = [e for e in new if e[0] >= t_base]
                if not new:
                    return
                first = new[0][:3]
            i = bisect.bisect_left(self._log, first, key=lambda e: e[:3])
            self.n_late += sum(1 for e in new if e[:3] < self._log[-1][:3])
            again = self._log[i:]
            self._restore(self._states[i - 1] if i > 0 else self._base)
            del self._log[i:], self._states[i:]
            new = sorted(again + new, key=lambda e: e[:3])
        elif not self._log and new[0][0] < t_base:
            self.n_too_old += sum(1 for e in new if e[0] < t_base)
            new = [e for e in new if e[0] >= t_base]
        for e in new:
            self._apply(e)
            self._log.append(e)
            self._states.append(self._snapshot())
        self._trim()

    def _trim(self) -> None:
        """Keep the inputs of the last history_s (by sample time) and the state before them."""
        if self.t_ns is None or not self._log:
            return
        horizon = self.t_ns - self._history_ns
        n = bisect.bisect_left(self._log, (horizon,), key=lambda e: e[:1])
        if n > 0:
            self._base = self._states[n - 1]
            del self._log[:n], self._states[:n]

    def _merged(self, new: list[tuple]) -> list[tuple]:
        """The runs of IMU samples between the other inputs replaced by one sample each: their mean."""
        out, run = [], []

        def flush():
            if len(run) > 1:
                a = np.mean([r[3][0] for r in run], axis=0)
                g = np.mean([r[3][1] for r in run], axis=0)
                out.append((run[-1][0], _IMU, run[-1][2], (a, g)))
            else:
                out.extend(run)
            run.clear()

        for e in new:
            if e[1] == _IMU:
                run.append(e)
            else:
                flush()
                out.append(e)
        flush()
        return out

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
            source=self.source,
            t_aided_ns=self.t_aided_ns,
        )

    @property
    def n_pose(self) -> int:
        """Poses accepted (state of the filter, so a re-run does not count twice)."""
        return self.counts["pose"]

    @property
    def n_gated(self) -> int:
        return self.counts["gated"]

    @property
    def n_reinit(self) -> int:
        return self.counts["reinit"]

    # -------------------------------------------------------------- internals
    def _snapshot(self) -> tuple:
        return (self.t_ns, self.p.copy(), self.v.copy(), self.R.copy(), self.bg.copy(), self.ba.copy(), self.P.copy(),
                self.w_C.copy(), self._last_imu, self.initialized, self._gated, self.t_aided_ns,
                dict(self.counts))  # fmt: skip

    def _restore(self, s: tuple) -> None:
        (self.t_ns, p, v, R, bg, ba, P, w, self._last_imu, self.initialized, self._gated, self.t_aided_ns, n) = s
        self.p, self.v, self.R, self.bg, self.ba, self.P, self.w_C = (p.copy(), v.copy(), R.copy(), bg.copy(),
                                                                    ba.copy(), P.copy(), w.copy())  # fmt: skip
        self.counts = dict(n)

    def _apply(self, e: tuple) -> None:
        t, order, _, payload = e
        if order == _IMU:
            self._imu_step(t, *payload)
        elif order == _POSE:
            self._pose_update(t, *payload)
        else:
            self._rest_update(t)

    def _imu_step(self, t_ns: int, a_m: np.ndarray, w_m: np.ndarray) -> None:
        self.counts["imu"] += 1
        if self.initialized and self.t_ns is not None and t_ns > self.t_ns:
            self._propagate(t_ns, a_m, w_m)
        elif not self.initialized:
            self.t_ns = t_ns
        self._last_imu = (a_m, w_m)

    def _to(self, t_ns: int) -> None:
        """Bring the state to t_ns (at or after it) with the last IMU sample held."""
        if t_ns > self.t_ns and self._last_imu is not None:
            self._propagate(t_ns, *self._last_imu)

    def _propagate(self, t_ns: int, a_m: np.ndarray, w_m: np.ndarray) -> None:
        """Integrate from self.t_ns to t_ns with the sample (a_m, w_m) held over the interval."""
        dt = (t_ns - self.t_ns) * 1e-9
        w = w_m - self.bg
        a = a_m - self.ba
        Ra = self.R @ a
        self.p = self.p + self.v * dt + 0.5 * Ra * dt * dt
        self.v = self.v + Ra * dt
        F = self._F
        F[0:3, 3:6] = _I3 * dt
        F[3:6, 6:9] = -(self.R @ _skew(a)) * dt
        F[3:6, 12:15] = -self.R * dt
        dR = _exp(w * dt)
        F[6:9, 6:9] = dR.T
        F[6:9, 9:12] = -_I3 * dt
        self.R = self.R @ dR
        self.w_C = w
        self.P = F @ self.P @ F.T + self._Q_rate * dt
        self.t_ns = t_ns

    def _correct(self, H: np.ndarray, r: np.ndarray, Rn: np.ndarray, gate: float) -> bool:
        """Kalman update with residual r = z - h(x) (Joseph form); False when the innovation is gated."""
        S = H @ self.P @ H.T + Rn
        Sinv = np.linalg.inv(S)
        if float(r @ Sinv @ r) > gate:
            return False
        K = self.P @ H.T @ Sinv
        dx = K @ r
        self.p = self.p + dx[0:3]
        self.v = self.v + dx[3:6]
        self.R = self.R @ _exp(dx[6:9])
        self.bg = self.bg + dx[9:12]
        self.ba = self.ba + dx[12:15]
        I_KH = np.eye(15) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ Rn @ K.T
        return True

    def _rest_update(self, t_ns: int) -> None:
        """The Chaser declared at rest: zero velocity, and the mean gyro reading over the last
        rest_update_s is the gyro bias (its sigma: the gyro's white noise over that time, and the rate
        the rest allows)."""
        if not self.initialized:
            return
        self._to(t_ns)
        c = self.cfg
        gyro = []
        for e in reversed(self._log):  # the inputs before this one, newest first
            if e[0] <= t_ns - self._rest_ns:
                break
            if e[1] == _IMU:
                gyro.append(e[3][1])
        if not gyro:  # no gyro reading in the window: velocity only
            H, r, Rn = _H_REST[0:3], -self.v, _I3 * c.rest_speed_sigma**2
        else:
            T = len(gyro) * self._imu_dt_s
            H = _H_REST
            r = np.concatenate([-self.v, np.mean(gyro, axis=0) - self.bg])
            Rn = np.diag([c.rest_speed_sigma**2] * 3 + [c.gyro_noise**2 / T + c.rest_rate_sigma**2] * 3)
        if self._correct(H, r, Rn, c.rest_gate_chi2):
            self.counts["rest"] += 1
            self.t_aided_ns = t_ns
        else:
            self.counts["rest_gated"] += 1

    def _pose_update(self, t_ns: int, p_m: np.ndarray, q_m: np.ndarray, Rn: np.ndarray) -> None:
        c = self.cfg
        R_m = quat_to_matrix(q_m)
        if not self.initialized:
            self._init_from_pose(t_ns, p_m, R_m, Rn)
            return
        self._to(t_ns)
        r = np.concatenate([_log(self.R.T @ R_m), p_m - self.p])
        if not self._correct(_H_POSE, r, Rn, c.gate_chi2):
            self.counts["gated"] += 1
            self._gated += 1
            if self._gated >= c.max_gated:  # the filter, not the poses, is wrong: start again from this one
                self._gated = 0
                self.counts["reinit"] += 1
                self._init_from_pose(t_ns, p_m, R_m, Rn, keep_motion=True)
            return
        self._gated = 0
        self.counts["pose"] += 1
        self.t_aided_ns = t_ns

    def _init_from_pose(self, t_ns: int, p_m: np.ndarray, R_m: np.ndarray, Rn: np.ndarray,
                        keep_motion: bool = False) -> None:  # fmt: skip
        """Start (again) at a measured pose: its covariance, velocity unknown to init_vel_sigma. A re-start
        after gated poses (`keep_motion`) keeps the IMU-propagated velocity and biases, their sigmas at least
        the initial ones: the poses said the position or attitude was wrong, not the motion (tuning case 12:
        restarted at rest while moving at 0.15 m/s, the estimate was 57 cm off 3 s later and the Chaser ran
        through a wall)."""
        c = self.cfg
        v = self.v.copy() if keep_motion else np.zeros(3)
        P_old = self.P
        self.p, self.v, self.R = p_m.copy(), v, R_m.copy()
        P = np.diag([0.0] * 3 + [c.init_vel_sigma**2] * 3 + [0.0] * 3 + [c.init_gyro_bias_sigma**2] * 3
                    + [c.init_accel_bias_sigma**2] * 3)  # fmt: skip
        if keep_motion:
            P[3:6, 3:6] = np.maximum(P[3:6, 3:6], P_old[3:6, 3:6] * np.eye(3))
        P[6:9, 6:9], P[0:3, 0:3] = Rn[0:3, 0:3], Rn[3:6, 3:6]
        P[6:9, 0:3], P[0:3, 6:9] = Rn[0:3, 3:6], Rn[3:6, 0:3]
        self.P = P
        self.t_ns = t_ns if self.t_ns is None else max(self.t_ns, t_ns)
        self.initialized = True
        self.counts["pose"] += 1
        self.t_aided_ns = t_ns
