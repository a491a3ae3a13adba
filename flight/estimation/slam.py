"""The estimator component: IMU + HazCam clouds in, Chaser navigation and Target estimate out.

Inputs: `add_imu(t_ns, a_C, w_C)` (62.5 Hz, specific force [m/s^2] and rate [rad/s] in C),
`add_cloud(t_ns, cloud_H)` (organized (171, 224, 3) float32, NaN = no return).
`step(t_ns)` makes a keyframe when one is due (every `keyframe_period_s`): the newest buffered
cloud sets the keyframe time, the IMU is preintegrated up to it (zero-order hold; gaps bridged
and counted), the ToF front end registers the cloud against the accumulated Target map in G
(scan-to-map; the previous keyframe is the fallback), the graph (graph.py) is updated, the Target
rate comes from the graph's poses over a few keyframes (Eq. 20), the Chaser rate from the
bias-corrected gyro (Eq. 19 from poses when that is off), and after `min_observation_s` of Target
chain the polhode analysis gives R_GP: the estimate then "snaps" from G to T (Eq. 21a-b), an event.
Declared departure from the paper: the known Target geometry (geometry_check.py) picks the sign
convention of R_GP, rejects polhode answers it cannot confirm, gives a prior on t_GT (optionally
already before the axes, on a provisional polhode answer it confirms) and (by default) refines R_GP's
turn about the minor axis; the factor graph and the polhode remain the
estimator of everything else. The Target rate of the window's midpoint is carried to the
keyframe time by Euler's equations when the inertia is known. Output dataclasses; health valid / degraded / lost.
State: IMU buffer, latest cloud, front end, graph, counters. No I/O, no clock; never raises.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from flight.estimation.config import SlamConfig
from flight.estimation.graph import GraphEstimate, TargetChaserGraph, skew, so3_log
from flight.estimation.polhode import PolhodeResult, _sign_convention, principal_axes, refine_with_momentum
from flight.estimation.registration import TofFrontEnd
from flight.target_model import UNKNOWN_TARGET, TargetModel
from interfaces.timebase import s_to_ns

VALID, DEGRADED, LOST = "valid", "degraded", "lost"


@dataclass
class ChaserNav:
    t_ns: int
    p_WC: np.ndarray  # [m]
    v_WC: np.ndarray  # [m/s]
    q_WC: np.ndarray  # scalar last
    w_C: np.ndarray  # [rad/s]
    cov_pose: np.ndarray  # (6, 6) [rot rad^2, trans m^2], right perturbation
    cov_v: np.ndarray  # (3, 3) [m^2/s^2]
    cov_w: np.ndarray  # (3, 3) [rad^2/s^2]
    bias: np.ndarray  # (6,) accel [m/s^2], gyro [rad/s]
    health: str = VALID
    map_aided: bool = False  # a localization pose has aided the graph: the frame is the map's W


@dataclass
class TargetEstimate:
    """Target attitude and rate. `frame` is "G" before the principal axes are found, then "T"."""

    t_ns: int
    frame: str
    q_WT: np.ndarray  # q_WG while frame == "G"
    w_T: np.ndarray  # [rad/s] in T (or G)
    p_WT: np.ndarray  # [m] Target centre of mass in W
    Sigma_q: np.ndarray  # (3, 3) [rad^2] attitude, right perturbation
    Sigma_w: np.ndarray  # (3, 3) [rad^2/s^2]
    R_GP: np.ndarray | None = None
    axes_found: bool = False
    J_ratios: np.ndarray | None = None
    J_T: np.ndarray | None = None  # (3, 3) [kg m^2] the inertia this estimate's motion uses (None: the a-priori one)
    p_TM: np.ndarray | None = None  # [m] the a-priori model's origin in T (T's origin: the CoM); None: at the CoM
    health: str = VALID


@dataclass
class SlamOutput:
    chaser: ChaserNav
    target: TargetEstimate | None
    events: list[str] = field(default_factory=list)
    counters: dict = field(default_factory=dict)


@dataclass
class AnalysisDone:
    """What one run of the slam_analysis task did (its output): the job's sequence number and kind
    ("" when the queue was empty). The result itself stays in the estimator until a keyframe is told
    it has taken effect (`Slam.prepare_keyframe`)."""

    seq: int
    kind: str = ""


@dataclass
class _Analyses:
    """The heavy analyses queued for the slam_analysis task (`Slam.prepare_keyframe(task=True)`):
    jobs (seq, kind, epoch, parameters), results by seq, the seqs the executive has released."""

    task: bool = False  # queue them (the executive runs them as a task) instead of computing in the keyframe
    degraded: bool = False  # the next keyframe is a degraded one
    degraded_kfs: int = 0  # degraded keyframes made
    seq: int = 0  # jobs queued so far
    taken: int = 0  # highest seq taken by `run_analysis`
    epoch: int = 0  # bumped by a graph restart: older jobs and results are dropped
    jobs: deque = field(default_factory=deque)
    done: dict = field(default_factory=dict)  # seq -> (kind, epoch, result, inputs)
    released: set = field(default_factory=set)
    inflight: set = field(default_factory=set)  # kinds queued or computed, not yet applied


def euler_propagate(w_T: np.ndarray, J_T: np.ndarray, dt_s: float, max_step_s: float = 0.25) -> np.ndarray:
    """Body rate after dt_s of torque-free motion, J dw/dt = -w x (J w) (RK4), J_T in the same body frame."""
    w = np.asarray(w_T, float).copy()
    if dt_s <= 0:
        return w
    Ji = np.linalg.inv(J_T)
    n = max(1, int(np.ceil(dt_s / max_step_s)))
    h = dt_s / n

    def f(x):
        return -Ji @ np.cross(x, J_T @ x)

    for _ in range(n):
        k1 = f(w)
        k2 = f(w + 0.5 * h * k1)
        k3 = f(w + 0.5 * h * k2)
        k4 = f(w + h * k3)
        w = w + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return w


def imu_back(segs: list, t_i: int, b_a: np.ndarray, b_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Chaser's motion from t_i back to the end of the held IMU intervals `segs` [(t0_ns, t1_ns,
    a_C, w_C)] (ascending, ending at the keyframe k): R_CkCi and delta = int (s - t_i) R_CkCs (a - b_a) ds
    in C_k, so that p_WC(t_i) = p_WC(k) - v_WC(k) (t_k - t_i) + R_WC(k) delta (free fall, no gravity)."""
    R, delta = np.eye(3), np.zeros(3)
    for s0, s1, a, w in reversed(segs):
        if s1 <= t_i:
            break
        s0 = max(s0, t_i)
        dt = (s1 - s0) * 1e-9
        delta += R @ (np.asarray(a) - b_a) * (0.5 * (s0 + s1) - t_i) * 1e-9 * dt
        R = R @ Rotation.from_rotvec((np.asarray(b_g) - w) * dt).as_matrix()
    return R, delta


class Slam:
    """Factor-graph SLAM of Chaser and Target with principal-axes estimation (paper Sec. 3.2)."""

    def __init__(self, cfg: SlamConfig | None = None, T_WC0: np.ndarray | None = None, t0_ns: int = 0,
                 model: TargetModel = UNKNOWN_TARGET):  # fmt: skip
        """`model`: the a-priori Target model (flight/target_model.py): its inertia defines T and lets the
        polhode find the principal axes, its geometry resolves their signs and ties the clouds, its
        position prior fixes P_WT. UNKNOWN_TARGET: none of that (the Target chain in G only)."""
        self.cfg = cfg or SlamConfig()
        self.model = model
        self.T_WC0 = np.eye(4) if T_WC0 is None else np.asarray(T_WC0, float)
        self.front = TofFrontEnd(self.cfg.registration, self.cfg.hazcam)
        self.graph = TargetChaserGraph(self.cfg.graph, self.cfg.imu, self.cfg.hazcam)
        self.period_ns = s_to_ns(self.cfg.graph.keyframe_period_s)
        self.next_kf_ns = int(t0_ns)
        self._imu: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._imu_last: tuple[int, np.ndarray, np.ndarray] | None = None
        self._gyro_recent: list[tuple[int, np.ndarray]] = []  # integrated samples, for the Chaser rate
        self._imu_last_added_ns: int | None = None
        self._cursor_ns: int | None = None
        self._cloud: tuple[int, np.ndarray] | None = None
        self._mid: list[tuple[int, np.ndarray]] = []  # clouds between keyframes (registration.subframe_clouds)
        self._imu_seg: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # ZOH intervals since the last keyframe
        self._last_kf_ns: int | None = None
        self._last_tof_ns: int | None = None
        self._first_tof_ns: int | None = None
        self._pim = None
        self._kf_of_tof: dict[int, int] = {}  # front-end keyframe index -> graph keyframe
        self._init = None  # re-initialisation priors after a graph failure
        self.t0_ns = int(t0_ns)
        self._rest_done = False
        self._bias_prior = None  # (mean (6,), sigma (6,)) from the rest calibration
        self.J_T = None if model.J_T is None else np.array(model.J_T, float).reshape(3, 3)
        self.R_TP = None
        if self.J_T is not None:
            _, self.R_TP = np.linalg.eigh(self.J_T)
            if np.linalg.det(self.R_TP) < 0:
                self.R_TP[:, 2] *= -1
        self.axes: PolhodeResult | None = None
        self.geom = None
        self.geometry_fit = None  # last geometry_check.GeometryFit
        if self.cfg.use_known_geometry and self.R_TP is not None:
            self.geom = model.geometry
        self._model_T_GT: np.ndarray | None = None  # the Target's pose in G from the last model tie
        self._model_seed_fit = None  # the geometry fit that seeds the model ties
        self._model_rejects = 0  # model ties rejected in a row
        self._map_pending: tuple[int, np.ndarray] | None = None  # (front-end keyframe, T_GH) for the map
        self._last_polhode_k = -(10**9)
        self._last_early_k = -(10**9)
        self._last_acquire_k = -(10**9)
        self._pending = None  # (keyframe to apply at, future) of a polhode analysis in the worker
        self._executor = None
        self.counters = dict(
            imu_rejected=0,
            imu_gaps=0,
            clouds_rejected=0,
            keyframes=0,
            tof_accepted=0,
            loop_closures=0,
            loop_candidates=0,
            loop_closures_rejected=0,
            errors=0,
            clouds_unused=0,
            loc_factors=0,
            loc_rejected=0,
        )
        self._events: list[str] = []
        self.last_output: SlamOutput | None = None
        self._locs: list[tuple[int, np.ndarray, np.ndarray]] = []  # (t_ns, p_WC, R_WC): localization poses
        self._last_loc_kf_ns: int | None = None  # the last keyframe aided by a localization pose

    # ------------------------------------------------------------------ inputs
    def add_localization(self, t_ns: int, p_WC, q_WC) -> bool:
        """Buffer one map-based localization pose (nav_source "slam"); non-finite ones are rejected and
        counted. Used by the keyframe nearest in time (SlamConfig.localization)."""
        try:
            p = np.asarray(p_WC, float).reshape(3)
            q = np.asarray(q_WC, float).reshape(4)
        except (ValueError, TypeError):
            self.counters["loc_rejected"] += 1
            return False
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))) or np.linalg.norm(q) < 0.5:
            self.counters["loc_rejected"] += 1
            return False
        self._locs.append((int(t_ns), p, Rotation.from_quat(q).as_matrix()))
        if len(self._locs) > 32:
            del self._locs[:-32]
        return True

    @property
    def loc_aided(self) -> bool:
        """A localization pose has aided a keyframe: SLAM's frame is the map's W."""
        return self._last_loc_kf_ns is not None

    def _localization_at(self, t_kf: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The localization pose nearest `t_kf` (within max_dt_s), moved to t_kf along the last velocity."""
        lc = self.cfg.localization
        if not lc.enabled or not self._locs:
            return None
        t, p, R = min(self._locs, key=lambda s: abs(s[0] - t_kf))
        dt = (t_kf - t) * 1e-9
        if abs(dt) > lc.max_dt_s:
            return None
        self._locs = [s for s in self._locs if s[0] > t_kf]
        v = self.last_output.chaser.v_WC if self.last_output is not None else np.zeros(3)
        return p + np.asarray(v, float) * dt, R

    def add_imu(self, t_ns: int, a_C, w_C) -> bool:
        """Buffer one IMU sample; out-of-order or non-finite samples are rejected and counted."""
        try:
            a = np.asarray(a_C, float).reshape(3)
            w = np.asarray(w_C, float).reshape(3)
        except (ValueError, TypeError):
            self.counters["imu_rejected"] += 1
            return False
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(w))) or (
            self._imu_last_added_ns is not None and t_ns <= self._imu_last_added_ns
        ):
            self.counters["imu_rejected"] += 1
            return False
        self._imu_last_added_ns = int(t_ns)
        self._imu.append((int(t_ns), a, w))
        return True

    def add_cloud(self, t_ns: int, cloud_H) -> bool:
        """Keep the newest cloud; it is processed at the next keyframe (older ones are dropped)."""
        if self._cloud is not None:
            self.counters["clouds_unused"] += 1
            n = int(self.cfg.registration.subframe_clouds)
            if n > 0:
                self._mid = (self._mid + [self._cloud])[-(n + 1) :]
        if self._last_kf_ns is not None and t_ns <= self._last_kf_ns:
            self.counters["clouds_rejected"] += 1
            return False
        self._cloud = (int(t_ns), cloud_H)
        return True

    # ------------------------------------------------------------------ keyframes
    def step(self, t_ns: int) -> SlamOutput | None:
        """Make a keyframe if one is due at `t_ns`; returns its output (None when none is due)."""
        if t_ns < self.next_kf_ns:
            self._flush_map()  # between keyframes: the map maintenance the last keyframe left
            return None
        if self.graph.k < 0 and self._init is None and not self._rest_done:
            rest_ns = s_to_ns(self.cfg.imu.rest_init_s)
            moving = self._motion_seen(t_ns) if rest_ns > 0 else None
            if rest_ns > 0 and t_ns - self.t0_ns < rest_ns and moving is None:
                return None  # still calibrating the biases at rest
            if moving is None:
                self._rest_calibration(t_ns)
            else:
                # not at rest: the mean reading holds the Chaser's own turn (campaign cases with a
                # start offset turn at 0.3-0.9 deg/s from t = 0; taken as gyro bias it drifted the
                # Chaser and the G frame ~0.5 deg/s and the polhode failed). The data-sheet bias
                # priors stay, and the first keyframe is made now, while T_WC0 still holds.
                self._rest_done = True
                self._events.append(
                    f"IMU bias calibration skipped: the Chaser is not at rest ({moving}); data-sheet bias priors"
                )
        try:
            out = self._keyframe(t_ns)
        except Exception as exc:  # noqa: BLE001 - the estimator never raises into the executive
            import traceback

            self.counters["errors"] += 1
            self._events.append(f"slam error: {type(exc).__name__}: {exc}".splitlines()[0])
            self.last_traceback = traceback.format_exc()
            self._reset_graph()
            out = self.last_output
            if out is not None:
                out.chaser.health = LOST
                if out.target is not None:
                    out.target.health = LOST
                out.events = self._events
                self._events = []
        while self.next_kf_ns <= t_ns:
            self.next_kf_ns += self.period_ns
        return out

    def _motion_seen(self, t_ns: int) -> str | None:
        """Whether the IMU samples so far contradict rest: the means over consecutive
        `rest_window_s` windows differ from the first window's by more than `rest_motion_sigmas`
        times what the noise densities allow (sigma of a window mean = density / sqrt(window)).
        None while consistent with rest (or too few samples to tell), else a description."""
        imu = self.cfg.imu
        win_ns = s_to_ns(imu.rest_window_s)
        samples = [x for x in self._imu if x[0] <= t_ns]
        if win_ns <= 0 or len(samples) < 4:
            return None
        t = np.array([x[0] for x in samples], np.int64)
        idx = (t - t[0]) // win_ns
        n_full = int(idx[-1])  # windows before the last (possibly partial) one
        if n_full < 2:
            return None
        sig = {"gyro": (2, imu.gyro_noise_density, "deg/s"), "accel": (1, imu.accel_noise_density, "m/s^2")}
        for name, (col, nd, unit) in sig.items():
            x = np.array([s[col] for s in samples])
            means = np.array([x[idx == i].mean(axis=0) for i in range(n_full)])
            tol = imu.rest_motion_sigmas * nd * np.sqrt(2.0 / imu.rest_window_s)
            dev = np.abs(means[1:] - means[0]).max()
            if dev > tol:
                f = np.degrees if name == "gyro" else (lambda v: v)
                return f"{name} window means differ by {f(dev):.3g} {unit} > {f(tol):.3g}"
        return None

    def _rest_calibration(self, t_ns: int) -> None:
        """Bias priors from the mean IMU reading while at rest (before the first keyframe)."""
        self._rest_done = True
        samples = [x for x in self._imu if x[0] <= t_ns]
        if len(samples) < 10:
            return
        a = np.mean([x[1] for x in samples], axis=0)
        w = np.mean([x[2] for x in samples], axis=0)
        T = (samples[-1][0] - samples[0][0]) * 1e-9
        imu = self.cfg.imu
        sa = imu.accel_noise_density / np.sqrt(T) + imu.accel_bias_rw * np.sqrt(T)
        sg = imu.gyro_noise_density / np.sqrt(T) + imu.gyro_bias_rw * np.sqrt(T)
        self._bias_prior = (np.r_[a, w], np.r_[[sa] * 3, [sg] * 3])
        self._events.append(f"IMU biases initialised at rest over {T:.1f} s")

    def _integrate_to(self, t_kf: int) -> None:
        gap_ns = s_to_ns(self.cfg.imu.max_gap_s)
        rest = []
        for s in self._imu:
            if s[0] > t_kf:
                rest.append(s)
                continue
            if self._cursor_ns is None or s[0] <= self._cursor_ns:
                self._imu_last = s
                continue
            self._zoh(s[0], gap_ns)
            self._imu_last = s
            self._gyro_recent.append((s[0], s[2]))
        self._imu = rest
        win_ns = s_to_ns(self.cfg.graph.chaser_rate_gyro_window_s)
        self._gyro_recent = [g for g in self._gyro_recent if g[0] > t_kf - win_ns]
        if self._cursor_ns is not None and t_kf > self._cursor_ns:
            self._zoh(t_kf, gap_ns)

    def _zoh(self, t_to: int, gap_ns: int) -> None:
        dt_ns = t_to - self._cursor_ns
        if self._imu_last is None:
            self.counters["imu_gaps"] += 1
            self._events.append("imu: no sample to hold; interval integrated as zero")
            a, w = np.zeros(3), np.zeros(3)
        else:
            a, w = self._imu_last[1], self._imu_last[2]
            if t_to - self._imu_last[0] > gap_ns:
                self.counters["imu_gaps"] += 1
                self._events.append(
                    f"imu gap {(t_to - self._imu_last[0]) * 1e-9:.3f} s bridged by holding the last sample"
                )
        self._pim.integrateMeasurement(a, w, dt_ns * 1e-9)
        if self.cfg.registration.subframe_clouds > 0:
            self._imu_seg.append((self._cursor_ns, t_to, a, w))
        self._cursor_ns = t_to

    def _keyframe(self, t_ns: int) -> SlamOutput:
        self._flush_map()  # no step between the keyframes: the map must hold the last one first
        aq = self._aq()
        degraded, aq.degraded = aq.degraded, False
        dk = self.cfg.degraded
        if degraded:
            aq.degraded_kfs += 1
            self.counters["degraded_keyframes"] = aq.degraded_kfs
        cloud = None
        if (
            self._cloud is not None
            and self._cloud[0] <= t_ns
            and (self._last_kf_ns is None or self._cloud[0] > self._last_kf_ns)
        ):
            cloud = self._cloud
        self._cloud = None
        t_kf = cloud[0] if cloud is not None else int(t_ns)
        first = self.graph.k < 0
        self._imu_seg = []
        if not first:
            self._integrate_to(t_kf)
        tof = None
        if cloud is not None:
            priors = self._loop_priors()
            self.counters["loop_candidates"] += len(priors)
            T_GH_ref = self._T_GH_ref()
            prior = None if first or T_GH_ref is None else self._motion_prior(t_kf, T_GH_ref)
            reg = None
            if degraded:
                reg = self.front.degraded_registration(dk.map_icp_voxel_m, dk.icp_max_iters, dk.loop_closures)
            tof = self.front.process(t_kf, cloud[1], prior=prior, loop_priors=priors, T_GH_ref=T_GH_ref, cfg=reg)
            if not tof.accepted:
                self.counters["clouds_rejected"] += 1
                self._events.append(f"cloud rejected: {tof.reason}")
                tof = None
        kwargs = {}
        if tof is not None:
            rb = (tof.range_m, tof.bearing_H)
            if tof.odom is None and not self.graph.tof_keys:
                kwargs = dict(tof_first_centroid_H=tof.centroid_H, range_bearing_H=rb)
            elif tof.odom is not None and self.graph.tof_keys:
                ref_k = self._kf_of_tof[tof.ref_index]
                loops = self._consistent_loops(ref_k, tof)
                kwargs = dict(tof_odom=(ref_k, tof.odom.T, tof.odom.cov), range_bearing_H=rb, loops=loops)
                self.counters["loop_closures"] += len(loops)
                if self.cfg.registration.subframe_clouds > 0 and tof.odom.method == "map" and T_GH_ref is not None:
                    kwargs["sub_ties"] = self._sub_ties(t_kf, tof, T_GH_ref)
        if tof is not None and kwargs.get("tof_odom") is not None and T_GH_ref is not None:
            tie = self._model_tie(tof, T_GH_ref @ tof.odom.T, dk.model_points if degraded else None)
            if tie is not None:
                kwargs["model_com_C"] = tie
        loc = self._localization_at(t_kf)
        if loc is not None:
            kwargs["localization"] = loc
            kwargs["loc_cfg"] = self.cfg.localization
            self._last_loc_kf_ns = t_kf
            self.counters["loc_factors"] += 1
        if first:
            init, self._init = self._init, None
            prior = (self.model.p_WT_prior, self.model.p_WT_prior_sigma_m)
            est = self.graph.add_keyframe(t_kf, T_WC0=self.T_WC0, init=init, bias_prior=self._bias_prior,
                                          p_WT_prior=prior, **kwargs)  # fmt: skip
            self._cursor_ns = t_kf
        else:
            relin = dk.relinearize_last if degraded else -1
            est = self.graph.add_keyframe(t_kf, pim=self._pim, second_update=not degraded or dk.second_update,
                                          relinearize_last=relin, **kwargs)  # fmt: skip
        if tof is not None and (kwargs.get("tof_odom") is not None or kwargs.get("tof_first_centroid_H") is not None):
            self._kf_of_tof[tof.index] = est.k
            if not degraded or aq.degraded_kfs % max(1, int(dk.map_insert_every)) == 0:
                self._defer_map_insert(tof.index, est.k)
            self.counters["tof_accepted"] += 1
            self._last_tof_ns = t_kf
            if self._first_tof_ns is None:
                self._first_tof_ns = t_kf
        self._pim = self.graph.new_pim(est.bias)
        self._last_kf_ns = t_kf
        self._mid = [c for c in self._mid if c[0] > t_kf]
        self.counters["keyframes"] += 1
        self._maybe_polhode(est)
        out = SlamOutput(self._chaser(est), self._target(est), self._events, dict(self.counters))
        self._events = []
        self.last_output = out
        return out

    def _sub_ties(self, t_kf: int, tof, T_GH_ref: np.ndarray) -> list:
        """Eq. 18 ties of the clouds between the previous keyframe and this one
        (registration.subframe_clouds): each is registered to the map (local ICP seeded by this
        keyframe's odometry interpolated to its time) and its Chaser pose is carried back from the
        keyframe by the IMU samples in between (bias-corrected gyro and accelerometer, the last bias
        estimate). Returns [(dt_s, A, b)] for graph.mean_com_error; clouds that fail are counted."""
        import gtsam

        from flight.estimation.registration import crop_cloud, prepare, register_to_map

        rc, hz = self.cfg.registration, self.cfg.hazcam
        lo_ns = self._last_kf_ns if self._last_kf_ns is not None else -1
        mids = [c for c in self._mid if lo_ns < c[0] < t_kf][-int(rc.subframe_clouds) :]
        ref = self.front.keyframes.get(tof.ref_index)
        if not mids or ref is None or t_kf <= ref.t_ns or self.front.map is None:
            return []
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(tof.odom.T))
        bias = self.graph.current_bias()
        b_a, b_g = bias[:3], bias[3:]
        T_HC = self.graph.T_CH.inverse().matrix()
        segs = sorted(self._imu_seg, key=lambda x: x[0])
        out = []
        for t_i, cloud in mids:
            pts, _ = crop_cloud(cloud, rc, hz)
            frame = prepare(t_i, pts, rc)[0] if pts is not None else None
            f = (t_i - ref.t_ns) / (t_kf - ref.t_ns)
            r = None
            if frame is not None:
                r = register_to_map(frame, self.front.map, T_GH_ref @ gtsam.Pose3.Expmap(f * xi).matrix(), rc, hz)
            if r is None or not r.ok:
                self.counters["subframe_failed"] = self.counters.get("subframe_failed", 0) + 1
                continue
            T_GC = r.T @ T_HC
            R, delta = imu_back(segs, t_i, b_a, b_g)
            A = R @ T_GC[:3, :3].T
            out.append(((t_kf - t_i) * 1e-9, A, delta - A @ T_GC[:3, 3]))
        self.counters["subframe_ties"] = self.counters.get("subframe_ties", 0) + len(out)
        return out

    def _model_tie(self, tof, T_GH: np.ndarray, n_points: int | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """The Target CoM in C from this keyframe's cloud registered to the known geometry
        (SlamConfig.geometry_model_tie), with its covariance. Seeded by the last tie's pose of T in G,
        or without one by the seed fit (the map search or a geometry fit of the polhode's axes). None
        without a seed, or when the fit fails or leaves its seed by more than the gate (counted, an
        event); after `geometry_model_max_rejects` in a row the track and the seed are dropped, and a
        new seed is sought."""
        from flight.estimation.geometry_check import register_to_model
        from flight.estimation.registration import rotation_angle

        cfg = self.cfg
        seed = self._model_seed_fit
        if not cfg.geometry_model_tie or self.geom is None or seed is None:
            return None
        frame = self.front.keyframes.get(tof.index)
        if frame is None or len(frame.pts) < 20:
            return None
        T_GT = self._model_T_GT
        if T_GT is None:
            T_GT = np.eye(4)
            T_GT[:3, :3], T_GT[:3, 3] = seed.R_GT, seed.t_GT
        T_HT0 = np.linalg.inv(T_GH) @ T_GT
        pts = frame.pts
        n = int(cfg.geometry_model_points if n_points is None else n_points)
        if len(pts) > n:
            pts = pts[np.linspace(0, len(pts) - 1, n).astype(int)]
        fit = register_to_model(self.geom, pts, T_HT0, cfg.geometry_clip_m, int(cfg.geometry_model_iters))
        reason = fit.reason
        if fit.ok:
            d_m = float(np.linalg.norm(fit.T_HT[:3, 3] - T_HT0[:3, 3]))
            d_deg = float(np.degrees(rotation_angle(T_HT0[:3, :3].T @ fit.T_HT[:3, :3])))
            if d_m > cfg.geometry_model_gate_m or d_deg > cfg.geometry_model_gate_deg:
                reason = f"{d_m * 100:.1f} cm / {d_deg:.1f} deg from its seed"
        if reason:
            self.counters["model_ties_rejected"] = self.counters.get("model_ties_rejected", 0) + 1
            self._model_rejects += 1
            self._events.append(f"model tie rejected: {reason}")
            if self._model_rejects >= cfg.geometry_model_max_rejects:
                self._model_T_GT, self._model_seed_fit = None, None
                self._events.append(f"model ties lost after {self._model_rejects} rejections: a new seed is sought")
                self._model_rejects = 0
            return None
        self._model_rejects = 0
        self._model_T_GT = T_GH @ fit.T_HT
        self.counters["model_ties"] = self.counters.get("model_ties", 0) + 1
        R_CH, p_CH = self.graph.T_CH.rotation().matrix(), self.graph.T_CH.translation()
        # the fit places the geometry's origin; the CoM is known in it only to the model's com_sigma_m
        cov_H = (cfg.registration.icp_cov_inflation * fit.cov_p_HT
                 + np.eye(3) * (cfg.geometry_model_sigma_m**2 + self.model.com_sigma_m**2))  # fmt: skip
        return R_CH @ fit.p_HT + p_CH, R_CH @ cov_H @ R_CH.T

    def _consistent_loops(self, ref_k: int, tof) -> list:
        """The frame's loop closures as graph factors (old keyframe, T_old_cur, cov), without those whose
        rotation is more than `loop_closure_max_disagree_deg` from the graph's (T_GH of the old keyframe
        vs the reference's composed with this odometry): a false match on the Target's symmetric bus,
        which the graph would follow (campaign case 8: one loop 179 deg off turned the G frame by
        175 deg over 8 keyframes and bent its history; no principal axes in 600 s). Counted, an event."""
        from flight.estimation.registration import rotation_angle

        out = []
        lim = np.radians(self.cfg.registration.loop_closure_max_disagree_deg)
        for lc in tof.loops:
            k_old = self._kf_of_tof.get(lc.ref_index)
            if k_old is None:
                continue
            try:
                pred = np.linalg.inv(self._T_GH(k_old)) @ self._T_GH(ref_k) @ tof.odom.T
            except RuntimeError:
                pred = None
            if pred is not None:
                d = rotation_angle(pred[:3, :3].T @ lc.result.T[:3, :3])
                if d > lim:
                    self.counters["loop_closures_rejected"] += 1
                    self._events.append(f"loop closure dropped: {np.degrees(d):.1f} deg from the graph's relative pose")
                    continue
            out.append((k_old, lc.result.T, lc.result.cov))
        return out

    def _T_GH(self, k: int) -> np.ndarray:
        from gtsam.symbol_shorthand import G

        return self.graph.estimate.atPose3(G(k)).compose(self.graph.T_CH).matrix()

    def _T_GH_ref(self) -> np.ndarray | None:
        """The back end's pose (in G) of the front end's reference keyframe, for scan-to-map."""
        k = self._kf_of_tof.get(self.front.last_index)
        if k is None or not self.cfg.registration.scan_to_map:
            return None
        try:
            return self._T_GH(k)
        except RuntimeError:
            return None

    def _motion_prior(self, t_kf: int, T_GH_ref: np.ndarray) -> np.ndarray | None:
        """Predicted T_ref_cur (H) of the new cloud: the Chaser pose from the IMU preintegrated to
        t_kf, the Target attitude extrapolated at its rate over the last ToF keyframes (Eq. 20), the
        camera position in G from the Target CoM staying put (Eq. 18). Seeds ICP much closer than a
        repeat of the last registration step (measured: ~1 deg / 2.7 cm prior errors then). None
        before two ToF keyframes (the front end's constant-rate prior is used)."""
        import gtsam
        from gtsam.symbol_shorthand import B, G, V, X

        g = self.graph
        if len(g.tof_keys) < 2 or self._pim is None:
            return None
        try:
            est, k = g.estimate, g.k
            j = g.tof_keys[-1]
            i = g.tof_keys[max(0, len(g.tof_keys) - 1 - max(1, int(self.cfg.graph.rate_window_keyframes)))]
            nav = gtsam.NavState(est.atPose3(X(k)), est.atVector(V(k)))
            X_pred = self._pim.predict(nav, est.atConstantBias(B(k))).pose()
            R_WG_j, R_WG_i = g.R_WG(j), g.R_WG(i)
            w_G = so3_log(R_WG_i.T @ R_WG_j) / ((g.t_ns[j] - g.t_ns[i]) * 1e-9)
            R_WG_new = R_WG_j @ gtsam.Rot3.Expmap(w_G * (t_kf - g.t_ns[j]) * 1e-9).matrix()
            from flight.estimation.graph import K_PWT

            p_WT = est.atPoint3(K_PWT)
            Gj = est.atPose3(G(j))
            p_GC = Gj.translation() + R_WG_new.T @ (X_pred.translation() - p_WT) - R_WG_j.T @ (
                est.atPose3(X(j)).translation() - p_WT
            )
            T_GC = np.eye(4)
            T_GC[:3, :3] = R_WG_new.T @ X_pred.rotation().matrix()
            T_GC[:3, 3] = p_GC
            T_GH_new = T_GC @ g.T_CH.matrix()
            return np.linalg.inv(T_GH_ref) @ T_GH_new
        except RuntimeError:
            return None

    def _defer_map_insert(self, index: int, k: int) -> None:
        """Queue keyframe `index` for the Target map at the graph's pose of it now. The insertion and
        the rebuild of the map's ICP target (k-d tree) run at the next `step` between keyframes: the
        next keyframe needs them, this one's output does not (7-8 ms off each keyframe, bench slam)."""
        if not self.cfg.registration.scan_to_map:
            return
        try:
            self._map_pending = (index, self._T_GH(k))
        except RuntimeError:
            self._map_pending = None

    def _flush_map(self) -> None:
        """Insert the queued keyframe into the Target map and prepare the map's ICP target."""
        pending, self._map_pending = self._map_pending, None
        if pending is None:
            return
        try:
            self.front.insert_map(*pending)
            if self.front.map is not None:
                self.front.map.prepare_target()
        except Exception as exc:  # noqa: BLE001 - the estimator never raises into the executive
            self.counters["errors"] += 1
            self._events.append(f"map update error: {type(exc).__name__}: {exc}".splitlines()[0])

    def _loop_priors(self) -> dict:
        """Older keyframes whose view the current estimate says is within a few tens of degrees of
        the next one (constant-rate prediction of the Chaser pose in G), with predicted T_old_cur in H."""
        g, cfg = self.graph, self.cfg.registration
        if cfg.loop_closure_every <= 0 or len(g.tof_keys) < 2:
            return {}
        import gtsam
        from gtsam.symbol_shorthand import G

        try:
            k1, k0 = g.tof_keys[-1], g.tof_keys[-2]
            P1, P0 = g.estimate.atPose3(G(k1)), g.estimate.atPose3(G(k0))
            pred = P1.compose(P0.between(P1))  # G_T_C at the next keyframe
            out = {}
            inv_front = {v: k for k, v in self._kf_of_tof.items()}
            for k in g.tof_keys[: -cfg.loop_closure_min_age]:
                rel = g.estimate.atPose3(G(k)).between(pred)
                if np.degrees(np.linalg.norm(gtsam.Rot3.Logmap(rel.rotation()))) < cfg.loop_closure_max_turn_deg:
                    T_H = g.T_CH.inverse().compose(rel).compose(g.T_CH).matrix()
                    if k in inv_front:
                        out[inv_front[k]] = T_H
            return out
        except RuntimeError:
            return {}

    def _reset_graph(self) -> None:
        """After a back-end failure: restart the graph from the last good Chaser estimate (covariance
        inflated) and restart the Target chain (a new G frame, so the principal axes are redone)."""
        self.graph = TargetChaserGraph(self.cfg.graph, self.cfg.imu, self.cfg.hazcam)
        self.front = TofFrontEnd(self.cfg.registration, self.cfg.hazcam)
        self._kf_of_tof = {}
        self.axes = None
        self._first_tof_ns = None
        self._last_polhode_k = -(10**9)
        self._last_early_k = -(10**9)
        self._last_acquire_k = -(10**9)
        self._pending = None  # a running analysis of the old G frame is dropped
        self._drop_analyses()  # and those queued for the slam_analysis task
        self._map_pending = None  # a keyframe of the old front end
        self._model_T_GT = None  # a pose in the old G frame
        self._model_seed_fit = None
        self._model_rejects = 0
        self._init = None
        last = self.last_output
        if last is not None:
            c = last.chaser
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(c.q_WC).as_matrix()
            T[:3, 3] = c.p_WC
            self.T_WC0 = T
            p_WT = last.target.p_WT if last.target is not None else self.model.p_WT_prior
            self._init = (c.v_WC, c.bias, 4.0 * c.cov_pose + 1e-8 * np.eye(6), 4.0 * c.cov_v + 1e-8 * np.eye(3), p_WT)
        self._events.append("graph restarted from the last estimate; Target chain restarted in a new G frame")

    # ------------------------------------------------------------------ outputs
    def _chaser_health(self, t_kf: int) -> str:
        """The ToF's health (`_health`), or valid while localization poses aid the keyframes."""
        t_loc = self._last_loc_kf_ns
        if t_loc is not None and (t_kf - t_loc) * 1e-9 <= self.cfg.localization.valid_for_s:
            return VALID
        return self._health(t_kf)

    def _health(self, t_kf: int) -> str:
        if self._last_tof_ns is None:
            return DEGRADED
        age = (t_kf - self._last_tof_ns) * 1e-9
        if age > self.cfg.lost_after_s:
            return LOST
        if age > 1.5 * self.cfg.graph.keyframe_period_s:
            return DEGRADED
        return VALID

    def _chaser(self, est: GraphEstimate) -> ChaserNav:
        R = est.T_WC[:3, :3]
        w = est.w_C if est.w_C is not None else np.zeros(3)
        cw = est.cov_w_C if est.cov_w_C is not None else np.eye(3)
        win_s = self.cfg.graph.chaser_rate_gyro_window_s
        if win_s > 0 and self._gyro_recent:
            # bias-corrected gyro mean: white noise over the window plus the bias uncertainty
            n = len(self._gyro_recent)
            w = np.mean([g[1] for g in self._gyro_recent], axis=0) - est.bias[3:]
            T = max(n / 62.5, 1e-3)  # [s] the IMU's 62.5 Hz
            sb = self._bias_prior[1][3:] if self._bias_prior is not None else [self.cfg.imu.gyro_bias_prior_sigma] * 3
            cw = np.eye(3) * self.cfg.imu.gyro_noise_density**2 / T + np.diag(np.asarray(sb, float) ** 2)
        return ChaserNav(
            est.t_ns,
            est.T_WC[:3, 3].copy(),
            est.v_WC,
            Rotation.from_matrix(R).as_quat(),
            w,
            est.cov_WC,
            est.cov_v,
            cw,
            est.bias,
            self._chaser_health(est.t_ns),
            self.loc_aided,
        )

    def _maybe_polhode(self, est: GraphEstimate) -> None:
        """Every 10 keyframes after `min_observation_s`: the polhode analysis (and the known-geometry
        check). With `polhode_join_keyframes` n > 0 it runs in a worker thread on a snapshot of
        its inputs, off the keyframe path (between keyframes the main thread is idle), and its
        result is applied at keyframe k + n exactly (waiting for it if need be), so the estimate is
        meant not to depend on host speed (but see SlamConfig.polhode_join_keyframes: measured not
        bit-exact). n = 0 (default): in the keyframe."""
        pc = self.cfg.polhode
        if self._pending is not None and est.k >= self._pending[0]:
            _, fut = self._pending
            self._pending = None
            self._apply_polhode(fut.result())
        self._apply_analyses()
        if self._first_tof_ns is None:
            return
        obs_s = (est.t_ns - self._first_tof_ns) * 1e-9
        self._maybe_acquire(est, obs_s)
        if obs_s < pc.min_observation_s:
            self._maybe_early_t_GT(est, obs_s)
            return
        if est.k - self._last_polhode_k < 10 or self._pending is not None or "polhode" in self._aq().inflight:
            return
        self._last_polhode_k = est.k
        if self._aq().task:
            self._queue_analysis("polhode", {})
            return
        job = self._polhode_inputs()
        n = int(self.cfg.polhode_join_keyframes)
        if n <= 0:
            self._apply_polhode(self._polhode_compute(job))
            return
        if self._executor is None:
            from concurrent.futures import ThreadPoolExecutor

            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="polhode")
        self._pending = (est.k + n, self._executor.submit(self._polhode_compute, job))

    # ------------------------------------------------------- analyses as an MLP task
    def _aq(self) -> _Analyses:
        aq = self.__dict__.get("_analyses")
        if aq is None:
            aq = self._analyses = _Analyses()
        return aq

    def prepare_keyframe(self, degraded: bool = False, released: tuple = (), task: bool = False) -> None:
        """Before a slam task run (the executive): whether the next keyframe is a degraded one, the
        analysis results that have taken effect (their seqs: applied at that keyframe), and whether
        analyses go to the slam_analysis task (`task`) or run inside the keyframe that starts them."""
        aq = self._aq()
        aq.task, aq.degraded = bool(task), bool(degraded)
        aq.released.update(int(s) for s in released)

    def run_analysis(self) -> AnalysisDone:
        """The slam_analysis task's computation: the oldest queued job, on a snapshot of the graph and
        the map taken now, at the task's release (so the keyframe that queued it does not pay for the
        snapshot: it grows with the graph). The estimator's state is not changed (but for the map
        insertion due anyway before the next keyframe); the result waits for `prepare_keyframe` to
        release it. Never raises."""
        from flight.estimation.geometry_check import search_pose

        aq = self._aq()
        if not aq.jobs:
            return AnalysisDone(aq.taken)
        seq, kind, epoch, inputs = aq.jobs.popleft()
        aq.taken = seq
        out = None
        try:
            if epoch != aq.epoch:
                pass  # of a G frame restarted since: dropped when released
            elif kind == "acquire":
                self._flush_map()
                if self.front.map is not None and len(self.front.map) >= 50:
                    out = search_pose(self.geom, self.front.map.points, clip_m=self.cfg.geometry_clip_m,
                                      view=self._last_view())  # fmt: skip
            else:
                job = self._polhode_inputs()
                if kind == "polhode" or job["pts"] is not None:
                    out = self._polhode_compute(job, min_samples=inputs.get("min_samples"))
        except Exception as exc:  # noqa: BLE001 - the estimator never raises into the executive
            out = exc
        aq.done[seq] = (kind, epoch, out, inputs)
        return AnalysisDone(seq, kind)

    def _queue_analysis(self, kind: str, inputs: dict) -> None:
        aq = self._aq()
        aq.seq += 1
        aq.jobs.append((aq.seq, kind, aq.epoch, inputs))
        aq.inflight.add(kind)
        self.counters["analysis_queued"] = aq.seq

    def _drop_analyses(self) -> None:
        """A graph restart: queued and computed analyses of the old G frame are not applied."""
        aq = self._aq()
        aq.epoch += 1
        aq.inflight.clear()

    def _apply_analyses(self) -> None:
        """Apply the released analysis results, in queue order (a result of an older G frame is dropped)."""
        aq = self._aq()
        for seq in sorted(q for q in aq.done if q in aq.released):
            kind, epoch, out, inputs = aq.done.pop(seq)
            aq.released.discard(seq)
            if epoch != aq.epoch:
                self._events.append(f"{kind} analysis of the previous G frame dropped")
                continue
            aq.inflight.discard(kind)
            if out is None:
                continue  # nothing to fit yet (a map too small)
            if isinstance(out, Exception):
                self.counters["errors"] += 1
                self._events.append(f"{kind} analysis error: {type(out).__name__}: {out}".splitlines()[0])
            elif kind == "polhode":
                self._apply_polhode(out)
            elif kind == "early" and self.axes is None:
                self._apply_early(out, inputs["obs_s"])
            elif kind == "acquire" and self._model_seed_fit is None:
                self._apply_acquire(out, inputs["obs_s"])
            else:
                self._events.append(f"{kind} analysis result not used: superseded while it ran")

    def _maybe_acquire(self, est: GraphEstimate, obs_s: float) -> None:
        """Before the model ties have a seed: the Target's pose in G from the map and the known geometry
        alone (SlamConfig.geometry_acquire_s), as their seed and a t_GT prior. Never the axes."""
        from flight.estimation.geometry_check import search_pose

        cfg = self.cfg
        if not cfg.geometry_model_tie or self.geom is None or self._model_seed_fit is not None:
            return
        if cfg.geometry_acquire_s <= 0 or obs_s < cfg.geometry_acquire_s:
            return
        if est.k - self._last_acquire_k < max(1, int(cfg.geometry_acquire_every)) or "acquire" in self._aq().inflight:
            return
        self._last_acquire_k = est.k
        if self._aq().task:
            self._queue_analysis("acquire", {"obs_s": obs_s})
            return
        self._flush_map()
        if self.front.map is None or len(self.front.map) < 50:
            return
        self._apply_acquire(search_pose(self.geom, self.front.map.points, clip_m=cfg.geometry_clip_m,
                                        view=self._last_view()), obs_s)  # fmt: skip

    def _apply_acquire(self, found, obs_s: float) -> None:
        """The map search's answer (best, other) taken or refused as the model ties' seed."""
        cfg = self.cfg
        best, other = found
        why = best.reason
        if best.ok and best.costs[0] > cfg.geometry_accept_cost_m:
            why = f"surface cost {best.costs[0]:.4f} m > {cfg.geometry_accept_cost_m} m"
        elif best.ok and other is not None:
            d_com = float(np.linalg.norm(other.t_GT - best.t_GT))
            close = other.costs[0] < (1.0 + cfg.geometry_acquire_ambiguity) * best.costs[0]
            if close and d_com > cfg.geometry_model_gate_m:
                why = f"ambiguous: another pose fits at {other.costs[0]:.4f} m with its CoM {d_com * 100:.1f} cm away"
        if why:
            self._events.append(f"Target pose not acquired from the known geometry ({obs_s:.0f} s): {why}")
            return
        self._seed_model_ties(best)
        if cfg.geometry_t_GT_prior:
            self.graph.set_t_GT_prior(best.t_GT, best.cov_t_GT)
        self._events.append(
            f"Target pose acquired from the known geometry ({obs_s:.0f} s): t_GT {np.round(best.t_GT, 3).tolist()} m, "
            f"cost {best.costs[0]:.4f} m"
        )

    def _last_view(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(camera position, cloud points) in G of the newest ToF keyframe, for the free-space check."""
        k = self._kf_of_tof.get(self.front.last_index)
        frame = self.front.keyframes.get(self.front.last_index)
        if k is None or frame is None:
            return None
        try:
            T_GH = self._T_GH(k)
        except RuntimeError:
            return None
        pts = frame.pts[:: max(1, len(frame.pts) // 300)]
        return T_GH[:3, 3].copy(), pts @ T_GH[:3, :3].T + T_GH[:3, 3]

    def _maybe_early_t_GT(self, est: GraphEstimate, obs_s: float) -> None:
        """Before the principal axes: a t_GT prior from the known geometry on a provisional polhode
        answer (GraphConfig.geometry_t_GT_early_s), and the fit's pose of T in G as the seed of the model
        ties. The axes are never output from it; an answer the geometry does not confirm (surface cost
        above geometry_accept_cost_m) gives neither."""
        gc = self.cfg.graph
        early_s, every = gc.geometry_t_GT_early_s, max(1, int(gc.geometry_t_GT_early_every))
        if early_s <= 0 or obs_s < early_s or self.axes is not None or self.geom is None or self.J_T is None:
            return
        if not self.cfg.geometry_t_GT_prior or est.k - self._last_early_k < every or "early" in self._aq().inflight:
            return
        self._last_early_k = est.k
        if self._aq().task:
            self._queue_analysis("early", {"min_samples": gc.geometry_t_GT_early_min_samples, "obs_s": obs_s})
            return
        job = self._polhode_inputs()
        if job["pts"] is None:
            return
        self._apply_early(self._polhode_compute(job, min_samples=gc.geometry_t_GT_early_min_samples), obs_s)

    def _apply_early(self, out: dict, obs_s: float) -> None:
        """An early polhode answer confirmed by the geometry: a t_GT prior and the model ties' seed
        (its analysis events are not reported: it is provisional)."""
        fit = out["fit"]
        if out["accept"] and fit is not None:
            self._seed_model_ties(fit)
            self.graph.set_t_GT_prior(fit.t_GT, fit.cov_t_GT)
            self._events.append(
                f"t_GT prior from the known geometry before the principal axes ({obs_s:.0f} s): "
                f"{np.round(fit.t_GT, 3).tolist()} m, cost {fit.costs[fit.variant]:.4f} m"
            )

    def _polhode_inputs(self) -> dict:
        from flight.estimation.graph import K_TGT

        self._flush_map()  # the map with this keyframe's cloud
        pc = self.cfg.polhode
        t_s, w_G, sigma = self.graph.target_rate_history(pc.rate_baseline)
        job = dict(t_s=t_s, w_G=w_G, sigma=sigma, R_WG=None, pts=None, t0=None)
        job["R_axes"] = None if self.axes is None else self.axes.R_GP.copy()
        if self.J_T is not None:
            job["R_WG"] = self.graph.target_attitude_at_rates(pc.rate_baseline)
        if self.geom is not None and self.front.map is not None and len(self.front.map) >= 50:
            job["pts"] = self.front.map.points.copy()
            job["t0"] = np.asarray(self.graph.estimate.atPoint3(K_TGT)).copy()
        return job

    def _polhode_compute(self, job: dict, min_samples: int | None = None) -> dict:
        """Pure: principal axes from the snapshot (no graph or front-end access; thread-safe)."""
        pc, events = self.cfg.polhode, []
        out = dict(res=None, events=events, accept=False, fit=None)
        try:
            w_G = job["w_G"]
            res = principal_axes(
                job["t_s"],
                w_G,
                self.J_T,
                min_samples=pc.min_samples if min_samples is None else int(min_samples),
                max_residual=pc.max_residual,
                sigma_w=job["sigma"],
            )
            out["res"] = res
            if res.ok and not res.degenerate and self.J_T is not None:
                res.R_GP, s0, s1 = refine_with_momentum(res.R_GP, job["R_WG"], w_G, self.J_T)
                res.R_GP = _sign_convention(res.R_GP, w_G)
                events.append(f"principal axes refined by momentum conservation: spread {s0:.3f} -> {s1:.3f}")
            if res.ok and not res.degenerate:
                out["accept"] = True
                if self.geom is not None and job["pts"] is not None:
                    out["accept"], out["fit"] = self._check_geometry(res, job, events)
        except Exception as exc:  # noqa: BLE001 - the estimator never raises into the executive
            events.append(f"polhode analysis error: {type(exc).__name__}: {exc}".splitlines()[0])
            out["accept"] = False
        return out

    def _apply_polhode(self, out: dict) -> None:
        self._events += out["events"]
        res = out["res"]
        if out["accept"]:
            if out["fit"] is not None:
                fit = self.geometry_fit = out["fit"]
                self._seed_model_ties(fit)
                if self.cfg.geometry_t_GT_prior and self._t_GT_prior_moved(fit):
                    self.graph.set_t_GT_prior(fit.t_GT, fit.cov_t_GT)
            if self.axes is None:
                self._events.append("principal axes found: Target estimate snaps from G to T")
            self.axes = res
        elif self.axes is None and res is not None and not res.ok:
            self._events.append(f"principal axes not yet found: {res.reason}")

    def _t_GT_prior_moved(self, fit) -> bool:
        """Whether a re-fit's t_GT is worth a new prior: the first one, or one that moved beyond its own
        sigma (Mahalanobis distance^2 over `geometry_t_GT_prior_min_chi2`). Replacing the prior
        relinearizes t_GT, which every keyframe's ties touch: the keyframe re-eliminates most of the graph
        (measured, campaign case 7: a 2.6 s keyframe at 10x, 199 s, and SAFE_HOLD on the stale Target)."""
        prev = self.graph.t_GT_prior
        if prev is None:
            return True
        d = np.asarray(fit.t_GT, float) - prev[0]
        try:
            m2 = float(d @ np.linalg.solve(np.asarray(fit.cov_t_GT, float), d))
        except np.linalg.LinAlgError:
            return True
        if m2 <= self.cfg.geometry_t_GT_prior_min_chi2:
            self.counters["t_GT_priors_kept"] = self.counters.get("t_GT_priors_kept", 0) + 1
            return False
        return True

    def _seed_model_ties(self, fit) -> None:
        """A geometry fit in use becomes the model ties' seed (SlamConfig.geometry_model_tie). It is used
        only while no tie is tracked: a track follows the body, while a fit's pose in G ages with the G
        chain's drift (and a polhode fit may be turned about T x, which the CoM does not notice)."""
        self._model_seed_fit = fit

    def _check_geometry(self, res: PolhodeResult, job: dict, events: list) -> tuple[bool, object]:
        """Sign convention of R_GP (and the t_GT for a prior) from the known geometry: geometry_check.py.

        Also a check: a new polhode result is rejected (False; the old axes stay) when no sign
        variant places the map on the known surface (truncated mean distance above
        `geometry_accept_cost_m`), or when it fits worse than the axes in use re-fitted on the same
        map (by `geometry_reject_ratio`): of the polhode's answers, the one the geometry confirms best stays."""
        from flight.estimation.geometry_check import nearest_variant, refine_minor_axis_turn, resolve_with_geometry
        from flight.estimation.polhode import KLEIN

        pts, t0, clip = job["pts"], job["t0"], self.cfg.geometry_clip_m
        # A re-fit keeps the labelling in use (the variant nearest the axes in use) unless another
        # fits clearly better: the polhode's own sign is arbitrary per fit.
        prefer = None if job["R_axes"] is None else nearest_variant(res.R_GP, job["R_axes"])
        fit = resolve_with_geometry(self.geom, pts, res.R_GP, self.R_TP, t0, clip_m=clip, prefer=prefer,
                                    prefer_margin=self.cfg.geometry_relabel_margin)  # fmt: skip
        if prefer is not None and fit.ok and fit.variant != prefer:
            events.append(f"principal axes relabelled by the known geometry: variant {fit.variant} fits "
                          f"{fit.costs[fit.variant]:.4f} m, the one in use {fit.costs[prefer]:.4f} m")  # fmt: skip
        if not fit.ok:
            events.append(f"known geometry check failed: {fit.reason}")
            return True, None
        # only for a first answer: on a re-fit the rejection keeps the confirmed axes in use (campaign
        # case 4: re-fits turned by 157-159 deg relabelled the Target and lost the filter's track)
        mode, first = self.cfg.geometry_turn_search, job["R_axes"] is None
        if first and mode == "first":
            fit = self._turn_from_geometry(res, pts, fit, events) or fit
        if fit.costs[fit.variant] > self.cfg.geometry_accept_cost_m:
            search = first and mode == "rejected"
            turned = self._turn_from_geometry(res, pts, fit, events) if search else None
            if turned is None:
                events.append(
                    f"polhode result rejected by the known geometry: no sign variant puts the map on the surface "
                    f"(best cost {fit.costs[fit.variant]:.4f} m > {self.cfg.geometry_accept_cost_m} m)"
                )
                return False, None
            fit = turned
        if job["R_axes"] is not None:
            cur = resolve_with_geometry(self.geom, pts, job["R_axes"], self.R_TP, t0, clip_m=clip)
            if cur.ok and fit.costs[fit.variant] > self.cfg.geometry_reject_ratio * cur.costs[cur.variant]:
                events.append(
                    f"polhode result rejected by the known geometry: surface cost {fit.costs[fit.variant]:.4f} m "
                    f"vs {cur.costs[cur.variant]:.4f} m of the axes in use"
                )
                return False, None
        K = KLEIN[fit.variant]
        res.R_GP = res.R_GP @ K
        res.cov_R_GP = K.T @ res.cov_R_GP @ K
        if self.cfg.geometry_refine_minor_turn_deg > 0:
            res.R_GP, th, fit = refine_minor_axis_turn(
                self.geom, pts, res.R_GP, self.R_TP, fit.t_GT, self.cfg.geometry_refine_minor_turn_deg, clip
            )
            events.append(f"minor-axis turn of R_GP refined by the known geometry: {np.degrees(th):.2f} deg")
        events.append(
            f"principal-axis signs by the known geometry: variant {fit.variant}, costs [m] "
            f"{np.round(fit.costs, 4).tolist()}, t_GT {np.round(fit.t_GT, 3).tolist()} m, rmse {fit.rmse_m:.4f} m"
        )
        return True, fit

    def _turn_from_geometry(self, res: PolhodeResult, pts, fit, events: list):
        """The turn about the polhode's minor axis searched whole by the geometry
        (`geometry_check.search_minor_axis_turn`; SlamConfig.geometry_turn_search says for which answers).
        On a fit within `geometry_accept_cost_m`,
        `res.R_GP` becomes that rotation (variant 0) and the fit is returned; else None."""
        from flight.estimation.geometry_check import search_minor_axis_turn

        clip, lim = self.cfg.geometry_clip_m, self.cfg.geometry_accept_cost_m
        R, th, tfit = search_minor_axis_turn(self.geom, pts, res.R_GP, self.R_TP, fit.t_GT, clip)
        cost = float(tfit.costs[0])
        if cost > lim:
            events.append(f"minor-axis turn searched by the known geometry: best {np.degrees(th):.1f} deg, "
                          f"cost {cost:.4f} m > {lim} m")  # fmt: skip
            return None
        events.append(f"polhode's intermediate and major axes turned {np.degrees(th):.1f} deg about its minor axis "
                      f"by the known geometry: cost {fit.costs[fit.variant]:.4f} -> {cost:.4f} m")  # fmt: skip
        res.R_GP = R
        tfit.variant = 0
        return tfit

    def _rate_lag_s(self, est: GraphEstimate) -> float:
        """[s] from the midpoint of the graph's Target-rate window (GraphEstimate.w_G) to the keyframe."""
        keys = self.graph.tof_keys
        if len(keys) < 2 or keys[-1] != est.k:
            return 0.0
        m = min(max(1, int(self.cfg.graph.rate_window_keyframes)), len(keys) - 1)
        return 0.5 * (est.t_ns - self.graph.t_ns[keys[-1 - m]]) * 1e-9

    def _target(self, est: GraphEstimate) -> TargetEstimate | None:
        if est.R_WG is None:
            prev = self.last_output.target if self.last_output is not None else None
            if prev is not None:
                prev.health = self._health(est.t_ns)
            return prev
        R_WG = est.R_WG
        w_G = est.w_G if est.w_G is not None else np.zeros(3)
        S_g = est.cov_R_WG if est.cov_R_WG is not None else np.eye(3)
        S_w = est.cov_w_G if est.cov_w_G is not None else np.eye(3)
        p_WT = est.p_WT if est.p_WT is not None else np.zeros(3)
        health = self._health(est.t_ns)
        if self.axes is None:
            return TargetEstimate(
                est.t_ns, "G", Rotation.from_matrix(R_WG).as_quat(), w_G, p_WT, S_g, S_w, health=health
            )
        R_GP = self.axes.R_GP
        R_TP = self.R_TP if self.R_TP is not None else np.eye(3)  # without inertia T := P
        R_GT = R_GP @ R_TP.T
        R_TG = R_GT.T
        R_WT = R_WG @ R_GT
        w_T = R_TG @ w_G  # Eq. 21b
        if self.J_T is not None and est.w_G is not None:
            # the window's rate is that of its midpoint: carried to the keyframe by Euler's
            # equations with the known inertia (torque-free; measured: a 2 s lag of the 4-keyframe
            # window cost ~0.1 deg/s of the Target rate, the body rate drifting ~0.05 deg/s^2)
            w_T = euler_propagate(w_T, self.J_T, self._rate_lag_s(est))
        S_p = self.axes.cov_R_GP
        Sigma_q = R_TG @ S_g @ R_TG.T + R_TP @ S_p @ R_TP.T
        Wx = skew(w_T)
        Sigma_w = R_TG @ S_w @ R_TG.T + Wx @ R_TP @ S_p @ R_TP.T @ Wx.T
        return TargetEstimate(
            est.t_ns,
            "T",
            Rotation.from_matrix(R_WT).as_quat(),
            w_T,
            p_WT,
            Sigma_q,
            Sigma_w,
            R_GP=R_GP,
            axes_found=True,
            J_ratios=self.axes.J_ratios,
            health=health,
        )
