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
from flight.estimation.slam import DEGRADED, LOST, VALID, ChaserNav, Slam, TargetEstimate
from flight.models.tumble import propagate
from flight.pipeline.tumble_filter import TumbleFilter, rate_between
from flight.planning.geometry import TargetGeometry, sphere_sdf
from flight.target_model import TargetModel

N_INNOVATIONS = 30  # consecutive-update innovations kept for the update-error statistics
N_FIT_CLOUDS = 5  # keyframe clouds kept (in G) for the principal-axis sign choice
N_FIT_POINTS = 400  # points per cloud used for it
FIT_CLIP_M = 0.3  # [m] point-to-surface distances clipped here (a point far off counts, not unboundedly)
FIT_HYSTERESIS = 0.3  # the other x sign must fit this much better (relative) to switch
# [m] ... and fit at all: at most this mean distance. Every switch seen in the campaigns (cases 1 and 4 at
# 63c30b6 and a348a66) came in the last metres of the approach, from close partial views that fit neither
# sign (0.042-0.047 m against 0.061-0.070 m); each turned the mating point to the far end of the bus.
FIT_SWITCH_MAX_M = 0.03
RATE_FIT_KEYFRAMES = 11  # refined attitudes spanning the rate fit (10 s at 1 Hz keyframes)
# A lost tumble track (refused poses in a row) is re-initialised on the newest pose only if it agrees
# within REINIT_AGREE_DEG with the last refused one carried to its time (refined poses scatter ~1-2 deg);
# after REINIT_MAX_DEFERRALS disagreeing runs it is re-initialised anyway (the filter's rate may be wrong).
REINIT_AGREE_DEG = 5.0
REINIT_MAX_DEFERRALS = 3
# [deg] SLAM's pose this far from the tumble filter's prediction is a relabelling (a 180 deg turn),
# not drift (measured drift: up to ~60 deg, campaign case 18)
RELABEL_MIN_DEG = 120.0
# The labelling test about T x (`EstimationTask._x_turn_test`). The known geometry is symmetric under a 180 deg
# turn about T x, the bus's long axis (all but the small antenna: refits of either labelling are equally good,
# measured), the dynamics are not (Envisat's products of inertia put P x 1.1 deg from T x). In the labelling
# turned about T x the config's J_T is wrong: the torque-free prediction leaves the true attitude by 1.6-2 deg
# in 20 s and 3.5-4.8 deg in 30 s (campaign cases 4 and 8 at a348a66, which held 5.6 cm off in that labelling).
# A second filter runs on the measurements turned about T x, and the labelling whose filter predicts better
# wins once the log-likelihood ratio of their innovations passes the pipeline's `filter_x_turn_llr`.
RX_T = np.diag([1.0, -1.0, -1.0])  # the 180 deg turn about T x
X_TURN_MAX_UPDATES = 120  # undecided after this many joint updates: the labelling in use stays


def x_turn_offset_rad(J_T: np.ndarray) -> float:
    """[rad] the angle between T x and the principal axis nearest it. The turn RX_T flips the products of
    inertia J_xy and J_xz, which tilt that axis: this tilt is what lets the dynamics tell T from T turned about x."""
    _, R_TP = np.linalg.eigh(np.asarray(J_T, float))
    return float(np.arccos(min(1.0, float(np.max(np.abs(R_TP[0]))))))
# The 180 deg turns about principal axes that no angular-velocity history can tell apart.
AXIS_FLIPS = (np.diag([1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
              np.diag([-1.0, -1.0, 1.0]))  # fmt: skip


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

    def __init__(self, cfg: SlamConfig, model: TargetModel, p_WC0, q_WC0, model_refinement: bool = False,
                 tumble_filter: dict | None = None):  # fmt: skip
        """`model`: the a-priori Target model (flight/target_model.py; its inertia and geometry are known,
        paper 4.4.1). `tumble_filter` (with `model_refinement`): None = the refined poses as they are (rate
        from a 10 s fit); else the keyword arguments of `TumbleFilter` plus `meas_scale` (the refinement's
        attitude covariance is multiplied by it) and `sigma_p_m` (a refined centre of mass, 1-sigma)."""
        if model.J_T is None or model.geometry is None:
            raise ValueError("EstimationTask needs an a-priori Target model with inertia and geometry")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(np.asarray(q_WC0, float)).as_matrix()
        T[:3, 3] = np.asarray(p_WC0, float)
        self.slam = Slam(cfg, T_WC0=T, t0_ns=0, model=model)
        self.T_WC0 = T  # the declared start pose: SLAM's prior on its first keyframe fixes its frame there
        self.target: TargetEstimate | None = None
        self.chaser: ChaserNav | None = None
        self.n_estimates = 0  # Target estimates produced (a new one bumps the count)
        self.axes_t_ns: int | None = None  # when the principal axes were first found
        self.J_T = np.asarray(model.J_T, float).reshape(3, 3)
        self.innovations: list[np.ndarray] = []  # (6,) [rad, rad/s] new estimate minus prediction, in T
        # Principal-axis sign choice by the known Target geometry (see `_choose_flip`).
        self.geom = model.geometry
        self.R_CH = Rotation.from_quat(np.asarray(cfg.hazcam.q_CH, float)).as_matrix()
        self.p_CH = np.asarray(cfg.hazcam.p_CH_m, float)
        _, R_TP = np.linalg.eigh(self.J_T)
        if np.linalg.det(R_TP) < 0:
            R_TP[:, 2] *= -1
        self.R_TP = R_TP
        self.flip = 0  # index into AXIS_FLIPS applied to SLAM's T frame
        self.flip_scores: np.ndarray | None = None
        self._fit_pts_G: list[np.ndarray] = []
        self._fit_pts_W: list[tuple[int, np.ndarray]] = []  # the same points in W at their cloud's time
        self._last_cloud: tuple[int, np.ndarray] | None = None
        self.events: list[str] = []
        self._rng = np.random.default_rng(0)
        self.model_refinement = model_refinement
        self.refinement: dict | None = None  # the last accepted model fit (for events and tests)
        self._last_fit = None
        self._att_hist: list[tuple[int, np.ndarray, float]] = []  # refined (t_ns, q_WT, sigma [rad])
        tf = dict(tumble_filter) if tumble_filter is not None else None
        self.meas_scale = float(tf.pop("meas_scale", 1.0)) if tf is not None else 1.0
        self.sigma_p_m = float(tf.pop("sigma_p_m", 0.01)) if tf is not None else 0.01
        self.x_turn_llr = float(tf.pop("x_turn_llr", 0.0)) if tf is not None else 0.0  # 0: no labelling test
        self.coast_max_sigma_rad = np.radians(float(tf.pop("coast_max_sigma_deg", 0.0))) if tf is not None else 0.0
        self._coasting = False  # the last output was a coasted prediction
        if self.x_turn_llr > 0 and 3.0 * model.J_axes_sigma_rad >= x_turn_offset_rad(self.J_T):
            # The test tells the labellings apart by the principal axes' small offset from T's (products of
            # inertia); an a-priori inertia whose axes are known no better than that offset cannot: no test.
            self.x_turn_llr = 0.0
            tilt, sig = np.degrees(x_turn_offset_rad(self.J_T)), np.degrees(model.J_axes_sigma_rad)
            self.events.append(f"labelling test about T x off: the principal axis nearest T x is {tilt:.2f} deg from "
                               f"it, within 3 sigma of the a-priori axes ({sig:.2f} deg); the labelling in use stays")
        if tf is not None and tf.pop("estimate_inertia", False):  # J_T is a guess: the filter learns it
            tf.update(inertia_sigma_rel=model.J_moment_rel_sigma, axes_sigma_rad=model.J_axes_sigma_rad)
        if tf is not None and tf.pop("estimate_com_offset", False):  # so is the CoM's place in the geometry
            tf.update(com_offset_sigma_m=model.com_sigma_m)
        self.filter: TumbleFilter | None = TumbleFilter(self.J_T, **tf) if tf is not None else None
        # The labelling test about T x (RX_T): the filter of the other labelling, the evidence, the decision.
        self._x_shadow = TumbleFilter(self.J_T, **tf) if tf is not None and self.x_turn_llr > 0 else None
        self._x_turn = False  # the estimates are SLAM's chosen T turned by RX_T
        self.x_llr, self.x_updates = 0.0, 0
        self.x_turn_decided = self._x_shadow is None
        # The 180 deg turns about the principal axes, in T (a relabelling for the tumble filter).
        self._turns = [self.R_TP @ D @ self.R_TP.T for D in AXIS_FLIPS[1:]]
        self.innovation_min_updates = 10  # accepted filter updates before innovations count
        self._track_restarted = False
        self.turn_log: list[tuple[int, np.ndarray]] = []  # (t_ns, F): relabellings q -> q F, w -> F w
        self._new_fit_sample = False
        self._flip_changed = False  # the x-sign choice changed at this keyframe
        self._reinit_deferred = 0  # lost-track re-initialisations deferred in a row (REINIT_MAX_DEFERRALS)

    def add_imu(self, t_ns: int, a_C, w_C) -> None:
        self.slam.add_imu(t_ns, a_C, w_C)

    def add_localization(self, t_ns: int, p_WC, q_WC) -> None:
        self.slam.add_localization(t_ns, p_WC, q_WC)

    def add_cloud(self, t_ns: int, cloud_H) -> None:
        self.slam.add_cloud(t_ns, cloud_H)
        self._last_cloud = (int(t_ns), cloud_H)

    def step(self, t_ns: int, chaser_pose=None) -> EstimationOutput:
        """`chaser_pose(t_ns) -> (p_WC, q_WC) | None`: the control navigation's pose at a cloud's
        time, used (when given) to place its points for the geometry fits (more accurate than
        SLAM's own Chaser estimate)."""
        out = self.slam.step(t_ns)
        if out is None:
            return EstimationOutput(t_ns, self.target, self.chaser, False)
        self.chaser = out.chaser
        events, self.events = self.events + list(out.events), []
        if out.target is not None and out.target.frame == "T" and out.target.R_GP is not None:
            self._new_fit_sample = False
            self._fit_sample(out.target, out.chaser, chaser_pose)
            flip_events = self._choose_flip()
            self._flip_changed = bool(flip_events)
            events += flip_events
            tgt = self._flipped(out.target)
            if self.model_refinement:
                tgt, ev = self._refined(tgt)
                events += ev
        else:
            tgt = out.target
            if out.target is not None and out.target.frame == "G":
                self._fit_pts_G, self._fit_pts_W = [], []
        tgt, ev = self._coasted(tgt, out.chaser)
        events += ev
        if tgt is not None and tgt is not self.target:
            self._innovation(self.target, tgt)
            self.target = tgt
            self.n_estimates += 1
            if out.target.axes_found and self.axes_t_ns is None:
                self.axes_t_ns = int(out.target.t_ns)
        return EstimationOutput(t_ns, self.target, self.chaser, True, events, dict(out.counters))

    def _coasted(self, tgt: TargetEstimate | None, chaser: ChaserNav | None) -> tuple[TargetEstimate | None, list[str]]:
        """A keyframe without a new Target observation (SLAM's estimate older than the keyframe): with a
        tracking tumble filter, its torque-free prediction at the keyframe, health DEGRADED, while its
        attitude sigma stays within `coast_max_sigma_rad`; else SLAM's estimate as it is. Why: at the mating
        point the bus face is ~0.17 m from the HazCam, inside its 0.2 m near clip, so the clouds empty in the
        last centimetres of every approach (case study: LOST 5 s later, the mission fell back to the prior
        Target position and tripped the keep-out); the filter's prediction is good to ~1 deg over 20 s."""
        f = self.filter
        if tgt is not None and chaser is not None and int(chaser.t_ns) <= int(tgt.t_ns):
            self._coasting = False  # observed again
        if (tgt is None or chaser is None or f is None or self.coast_max_sigma_rad <= 0 or tgt.frame != "T"
                or not f.initialised or f.lost or int(chaser.t_ns) <= int(tgt.t_ns) or int(chaser.t_ns) < f.t_ns):
            return tgt, []  # fmt: skip
        t = int(chaser.t_ns)
        # Carried to the keyframe, whether the prediction is used or not: the next keyframe predicts from
        # here. A gap-long prediction cost 64-86 ms a keyframe, and once the sigma passed the coast limit
        # (the Chaser backed off in SAFE_HOLD, tuning case 12) it grew with the gap: 0.3-0.5 s host at 500-600 s.
        f.advance(t)
        q, w, P = f.q.copy(), f.w.copy(), f.P.copy()
        sigma = float(np.sqrt(np.max(np.linalg.eigvalsh(P[:3, :3]))))
        if sigma > self.coast_max_sigma_rad:
            return tgt, []
        events = [] if self._coasting else [f"Target coasted on the tumble filter (no new observation since "
                                              f"{tgt.t_ns / 1e9:.1f} s; attitude sigma {np.degrees(sigma):.2f} deg)"]
        self._coasting = True
        return replace(tgt, t_ns=t, q_WT=q, w_T=w, p_WT=f.p.copy(), Sigma_q=P[:3, :3], Sigma_w=P[3:6, 3:6],
                       J_T=f.J.copy(), p_TM=f.p_TM.copy() if f.estimate_offset else None,
                       health=DEGRADED), events  # fmt: skip

    # ---------------------------------------------------- principal-axis signs
    def _R_GT(self, est: TargetEstimate) -> np.ndarray:
        return est.R_GP @ self.R_TP.T

    def _fit_sample(self, est: TargetEstimate, chaser: ChaserNav | None, pose=None) -> None:
        """Target points of this keyframe's cloud, in G (fixed to the Target's body)."""
        lc = self._last_cloud
        if lc is None or (chaser is None and pose is None) or lc[0] != int(est.t_ns):
            return
        pose = pose(lc[0]) if callable(pose) else pose
        if pose is None and chaser is None:
            return
        p_WC, q_WC = (chaser.p_WC, chaser.q_WC) if pose is None else pose
        pts = np.asarray(lc[1], float).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) < 20:
            return
        R_WC = Rotation.from_quat(q_WC).as_matrix()
        p_W = p_WC + (pts @ self.R_CH.T + self.p_CH) @ R_WC.T
        p_WT = np.asarray(est.p_WT, float)
        near = np.linalg.norm(p_W - p_WT, axis=1) < 1.2 * self.geom.bounding_radius_m
        p_W = p_W[near]
        if len(p_W) < 20:
            return
        if len(p_W) > N_FIT_POINTS:
            p_W = p_W[self._rng.choice(len(p_W), N_FIT_POINTS, replace=False)]
        R_WT = Rotation.from_quat(est.q_WT).as_matrix()  # SLAM's (unflipped) T
        p_T = (p_W - p_WT) @ R_WT
        self._fit_pts_G.append(p_T @ self._R_GT(est).T)
        self._fit_pts_W.append((lc[0], p_W))
        self._new_fit_sample = True
        del self._fit_pts_G[:-N_FIT_CLOUDS]
        del self._fit_pts_W[:-N_FIT_CLOUDS]
        self._fit_R_GT = self._R_GT(est)

    def _choose_flip(self) -> list[str]:
        """Choose the sign of the principal axis T x (the mating point's side) by the known geometry.

        The Target is strongly asymmetric along x (the solar array beyond -x), so under the wrong
        sign the array's points land where there is no surface. Score per variant: the mean
        point-to-surface distance clipped at FIT_CLIP_M over the last clouds. Only the x sign is
        chosen (variants 0 / 2); the 180 deg turn about x (variants 0 / 1, which the geometry
        hardly tells apart) keeps SLAM's convention. A switch needs the other sign to fit better
        by FIT_HYSTERESIS (the plan and the tube are built in one frame choice) and to fit within
        FIT_SWITCH_MAX_M (a view that fits neither sign decides nothing); an event."""
        if not self._fit_pts_G:
            return []
        p_T = np.vstack(self._fit_pts_G) @ self._fit_R_GT  # G -> SLAM's T
        scores = []
        n = len(p_T)
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        for D in AXIS_FLIPS:
            F = self.R_TP @ D @ self.R_TP.T
            sd, _ = sphere_sdf(self.geom, p_T @ F, eye, np.zeros((n, 3)))  # F^T p_T, F symmetric
            d = np.abs(np.min(sd + self.geom.chaser_radius_m, axis=1))
            scores.append(float(np.mean(np.minimum(d, FIT_CLIP_M))))
        self.flip_scores = np.asarray(scores)
        keep = min(scores[0], scores[1]) if self.flip == 0 else min(scores[2], scores[3])
        other = min(scores[2], scores[3]) if self.flip == 0 else min(scores[0], scores[1])
        if not (other < (1.0 - FIT_HYSTERESIS) * keep and other <= FIT_SWITCH_MAX_M):
            return []
        best = 2 if self.flip == 0 else 0
        old, self.flip = self.flip, best
        self._last_fit = None  # a correction of the other labelling (neither a start nor a fallback)
        return [f"principal-axis signs by the Target geometry: variant {old} -> {best} "
                f"(median surface distance [m] {np.round(scores, 4).tolist()})"]  # fmt: skip

    def _refined(self, est: TargetEstimate) -> tuple[TargetEstimate, list[str]]:
        """Model-based refinement of the Target pose: the observed points (last clouds, in the
        chosen T) aligned to the known geometry by Gauss-Newton on the point-to-surface distance
        (6 dof, trimmed). p_T* = R_c p_T + t_c gives R_WT* = R_WT R_c^T, p_WT* = p_WT - R_WT* t_c,
        w_T* = R_c w_T; the attitude covariance becomes the fit's (residual^2 (J^T J)^-1, x4 for
        correlated points). Refused (estimate unchanged, an event) if the fit is poor."""
        if not self._fit_pts_G:
            return est, []
        p = self._carried_points(est)
        if p is None:
            F = self.R_TP @ AXIS_FLIPS[self.flip] @ self.R_TP.T
            p = (np.vstack(self._fit_pts_G) @ self._fit_R_GT) @ F  # points in the chosen T, by SLAM's poses
        # From the tumble filter's prediction first, then the last accepted correction, then from
        # scratch. SLAM's T drifts from the body: as the principal axes are re-fitted (for a
        # near-symmetric tumble by 20-40 deg, measured), and in a near-flat spin its Target chain
        # lost 60 deg in 10 s (campaign case 18), while the filter's torque-free prediction stayed
        # within 2-5 deg over 25 s without updates. The prediction is the seed that tracks the body.
        fit = None
        seed = self._predicted_correction(est)
        if seed is not None:
            fit = refine_to_geometry(self.geom, p, R0=seed[0], t0=seed[1], max_total_deg=None)
        if fit is None and self._last_fit is not None:
            fit = refine_to_geometry(self.geom, p, R0=self._last_fit[0], t0=self._last_fit[1])
        if fit is None:
            fit = refine_to_geometry(self.geom, p)
        events = []
        if fit is None:
            if self._last_fit is None:
                return est, ["model refinement refused: poor fit to the Target geometry"]
            # The correction of SLAM's frame changes slowly: keep the last accepted one (SLAM's raw
            # pose is ~10 deg / 5 cm off, and switching to it and back would jump the reference).
            fit = self._last_fit
            events.append("model refinement refused: poor fit; the last accepted correction is kept")
        self._last_fit = fit
        R_c, t_c, cov_th, rms = fit
        if events:  # a kept correction: no new attitude information for the rate fit
            self._att_hist = []
        R_WT = Rotation.from_quat(est.q_WT).as_matrix() @ R_c.T
        p_WT = np.asarray(est.p_WT, float) - R_WT @ t_c
        self.refinement = dict(angle_deg=float(np.degrees(np.linalg.norm(Rotation.from_matrix(R_c).as_rotvec()))),
                               t_c=t_c, rms_m=rms)  # fmt: skip
        w_T, Sigma_w = R_c @ est.w_T, R_c @ est.Sigma_w @ R_c.T
        q_WT = Rotation.from_matrix(R_WT).as_quat()
        if self.filter is not None:
            out, ev = self._filtered(est, q_WT, p_WT, w_T, Sigma_w, 4.0 * cov_th, measured=not events)
            return out, events + ev
        if not events:
            self._att_hist.append((int(est.t_ns), q_WT, float(np.sqrt(np.max(np.diag(4.0 * cov_th))))))
            del self._att_hist[:-RATE_FIT_KEYFRAMES]
            rf = self._rate_fit(w_T)
            if rf is not None:
                w_T, Sigma_w = rf
        out = replace(est, q_WT=q_WT, p_WT=p_WT, w_T=w_T, Sigma_q=4.0 * cov_th, Sigma_w=Sigma_w)
        return out, events

    def _carried_points(self, est: TargetEstimate) -> np.ndarray | None:
        """The kept clouds' points in the chosen T at `est`'s time, each carried from its cloud's time by the
        tumble filter's torque-free motion (about the filter's centre of mass) and placed by SLAM's pose
        of `est`; None without a tracking filter. Why: SLAM's Target chain turns 3-5 deg wrong over the 4 s
        the clouds span (campaign case 18, median, against truth), which smears the clouds placed by it
        and biases the fit; the filter's motion is good to ~0.05 deg/s. Not before the labelling test about
        T x has decided: points carried by the motion of the labelling in use would fit that labelling's
        dynamics better and bias the test (replayed on campaign case 8, the test that had turned the
        labelling at 140 s no longer decided in 120 keyframes)."""
        f = self.filter
        if f is None or not f.initialised or f.lost or self._flip_changed or not self._fit_pts_W:
            return None
        if not self.x_turn_decided:
            return None
        t_new = int(est.t_ns)
        R_new = Rotation.from_quat(f.attitude_at(t_new)).as_matrix()
        rows = []
        for t_k, p_W in self._fit_pts_W:
            R_k = R_new if t_k == t_new else Rotation.from_quat(f.attitude_at(t_k)).as_matrix()
            rows.append((p_W - f.p) @ R_k @ R_new.T + f.p)  # b = R_k^T (p - p_f), carried: R_new b + p_f
        R_est = Rotation.from_quat(est.q_WT).as_matrix()
        return (np.vstack(rows) - np.asarray(est.p_WT, float)) @ R_est

    def _predicted_correction(self, est: TargetEstimate) -> tuple[np.ndarray, np.ndarray] | None:
        """(R_c, t_c) that moves SLAM's pose `est` (in the chosen T) onto the tumble filter's prediction
        at its time; None without a tracking filter, or when the two differ by a relabelling (more than
        RELABEL_MIN_DEG: a 180 deg turn of SLAM's or of the x-sign choice, which the filter takes as a
        measurement first, `_filtered`) rather than by SLAM's drift."""
        f = self.filter
        if f is None or not f.initialised or f.lost or self._flip_changed:
            return None
        t = int(est.t_ns)
        if t < f.t_ns:
            return None
        q_pred, _, _ = f.predict(t)
        R_pred = Rotation.from_quat(q_pred).as_matrix()
        origin = f.model_origin_W(R_pred)  # where the model's origin is (the fit places the model, not the CoM)
        if self._x_turn:
            R_pred = R_pred @ RX_T  # the prediction in SLAM's chosen T
        R_c = R_pred.T @ Rotation.from_quat(est.q_WT).as_matrix()
        if np.degrees(Rotation.from_matrix(R_c).magnitude()) > RELABEL_MIN_DEG:
            return None
        return R_c, R_pred.T @ (np.asarray(est.p_WT, float) - origin)

    def _filtered(self, est, q_WT, p_WT, w_T, Sigma_w, Sigma_q, measured: bool) -> tuple[TargetEstimate, list[str]]:
        """The refined pose through the tumble filter: a measurement when this keyframe's own cloud was
        fitted (`measured` and a new cloud), else the filter's prediction to the keyframe's time.
        Initialised on the first refined pose with SLAM's rate; a switch between the 180 deg axis
        conventions (SLAM's or the x sign here) relabels the filter state; a lost track (attitudes
        refused in a row) re-initialises the attitude on the newest measured pose (`TumbleFilter.reacquire`:
        the rate predicted to its time, unless the refused poses need another), if that pose agrees with
        the last refused one (else the prediction is kept, at most REINIT_MAX_DEFERRALS times in a row).
        After a relabelling or re-initialisation the innovation statistics restart (one track)."""
        if self._x_turn:
            q_WT, w_T, Sigma_q, Sigma_w = _turned(RX_T, q_WT, w_T, Sigma_q, Sigma_w)
        f, t, events = self.filter, int(est.t_ns), []
        Sq = Sigma_q * self.meas_scale
        Sp = np.eye(3) * self.sigma_p_m**2
        x_meas = (t, q_WT, w_T, Sq, Sigma_w, p_WT, Sp)
        if not f.initialised:
            f.reset(t, q_WT, w_T, Sq, Sigma_w, p_WT, Sp)
            self._x_turn_restart(x_meas)
        elif f.lost and measured and self._new_fit_sample:
            apart = f.disagreement_with_last_refused_deg(t, q_WT)
            if apart > REINIT_AGREE_DEG and self._reinit_deferred < REINIT_MAX_DEFERRALS:
                # The refused poses disagree with each other: the measurements, not the track, are lost
                # (campaign cases 15 and 18: re-initialised on a pose 15-22 deg off while the prediction
                # was within 2 deg). Keep predicting; the refusal run starts over.
                f.defer_reinit()
                self._reinit_deferred += 1
                events.append(f"tumble filter kept: the newest pose is {apart:.1f} deg from the last refused "
                              f"one ({f.max_refused} refused in a row)")  # fmt: skip
            else:
                self._reinit_deferred = 0
                refit = f.reacquire(t, q_WT, Sq, p_WT, Sp)
                self.innovations, self._track_restarted = [], True
                rate = "rate re-fitted from the refused poses" if refit else "rate kept"
                events.append(f"tumble filter re-initialised on the newest pose ({f.max_refused} refused in a row; "
                              f"{rate})")  # fmt: skip
                _, q_f, w_f, Sq_f, Sw_f, p_f, Sp_f = f.state()
                self._x_turn_restart((t, q_f, w_f, Sq_f, Sw_f, p_f, Sp_f))
        elif measured and self._new_fit_sample:
            accepted = f.update(t, q_WT, Sq, p_WT, Sp, turns=self._turns)
            if accepted:
                self._reinit_deferred = 0
            if f.turned is not None:
                self.innovations, self._track_restarted = [], True
                self.turn_log.append((t, self._turns[f.turned]))
                f.n_updates = 0  # characterise only on a labelling that has held for a while
                events.append("tumble filter relabelled: the Target axes switched by a 180 deg turn")
                _, q_f, w_f, Sq_f, Sw_f, _, _ = f.state()
                self._x_turn_restart((t, q_f, w_f, Sq_f, Sw_f, p_WT, Sp))
            elif not self.x_turn_decided:
                events += self._x_turn_test(x_meas, f.last_nis, accepted)
            f = self.filter
        if t >= f.t_ns:
            q, w, P = f.predict(t)
            return replace(est, q_WT=q, w_T=w, p_WT=f.p.copy(), Sigma_q=P[:3, :3], Sigma_w=P[3:6, 3:6],
                           J_T=f.J.copy(), p_TM=f.p_TM.copy() if f.estimate_offset else None), events
        return est, events  # an estimate older than the filter's state (not expected): unchanged

    def _x_turn_restart(self, meas) -> None:
        """(Re)start the labelling test from a state (t, q, w, Sigma_q, Sigma_w, p, Sigma_p) of the filter in use."""
        if self.x_turn_decided:
            return
        t, q, w, Sq, Sw, p, Sp = meas
        qx, wx, Sqx, Swx = _turned(RX_T, q, w, Sq, Sw)
        self._x_shadow.reset(t, qx, wx, Sqx, Swx, p, Sp)
        self.x_llr, self.x_updates = 0.0, 0

    def _x_turn_test(self, meas, nis_in_use: float, accepted: bool) -> list[str]:
        """One measurement for the labelling test about T x: the shadow filter takes it turned by RX_T, and
        the log-likelihood ratio of the shadow's labelling against the one in use grows by half the
        difference of their innovations' NIS (each clipped at the filter's gate). At +x_turn_llr the
        shadow's labelling is taken (a relabelling in `turn_log`, as the filter's own), at -x_turn_llr or
        after X_TURN_MAX_UPDATES the one in use stays. Decided once: the characterisation waits for it
        (`converged`), and the plan follows."""
        t, q, w, Sq, Sw, p, Sp = meas
        sh, f = self._x_shadow, self.filter
        qx, _, Sqx, _ = _turned(RX_T, q, w, Sq, Sw)
        sh.update(t, qx, Sqx, p, Sp)
        nis_other = sh.last_nis
        if not accepted:
            return []
        self.x_llr += 0.5 * (min(nis_in_use, f.gate) - min(nis_other, sh.gate))  # evidence for the shadow
        self.x_updates += 1
        if self.x_llr >= self.x_turn_llr:
            self.filter, self._x_shadow = sh, f
            self._x_turn = not self._x_turn
            self.turn_log.append((t, RX_T))
            self.innovations, self._track_restarted = [], True
            self.x_turn_decided = True
            return [f"Target labelling turned 180 deg about T x by the dynamics: the turned labelling's filter "
                    f"predicts better (log-likelihood ratio {self.x_llr:.1f} "
                    f"over {self.x_updates} keyframes)"]  # fmt: skip
        if self.x_llr <= -self.x_turn_llr or self.x_updates >= X_TURN_MAX_UPDATES:
            self.x_turn_decided = True
            return [f"Target labelling about T x kept: log-likelihood ratio {self.x_llr:.1f} over "
                    f"{self.x_updates} keyframes"]  # fmt: skip
        return []

    def turn_since(self, t_ns: int) -> np.ndarray:
        """The relabelling F (3, 3) of the estimates after `t_ns` relative to those at `t_ns`: an estimate
        (q, w) of now is (q F, F w) in the labelling of then (F a 180 deg turn, F = F^T = F^-1)."""
        F = np.eye(3)
        for t, Fi in self.turn_log:
            if t > t_ns:
                F = F @ Fi
        return F

    def converged(self, min_updates: int) -> bool:
        """True when the Target estimate is fit to characterise on: without the tumble filter always;
        with it, after `min_updates` accepted keyframe attitudes on the current track and labelling, and
        once the labelling test about T x has decided."""
        return self.filter is None or (self.filter.n_updates >= min_updates and self.x_turn_decided)

    def _rate_fit(self, w_guess: np.ndarray):
        """Rate from the refined attitudes: the torque-free motion from the oldest kept attitude
        that reaches the newest (shooting, 3 Newton-like steps), propagated to the newest time.
        Its sigma: the attitude sigmas of both ends over the baseline."""
        h = self._att_hist
        if len(h) < RATE_FIT_KEYFRAMES:
            return None
        (t0, q0, s0), (t1, q1, s1) = h[0], h[-1]
        dt = (t1 - t0) * 1e-9
        if dt <= 0:
            return None
        s = np.hypot(s0, s1) / dt
        return rate_between(q0, q1, dt, self.J_T, w_guess), np.eye(3) * s * s

    def _flipped(self, est: TargetEstimate) -> TargetEstimate:
        if self.flip == 0:
            return est
        D = AXIS_FLIPS[self.flip]
        q, w, Sq, Sw = _turned(self.R_TP @ D @ self.R_TP.T, est.q_WT, est.w_T, est.Sigma_q, est.Sigma_w)
        return replace(est, q_WT=q, w_T=w, Sigma_q=Sq, Sigma_w=Sw, R_GP=est.R_GP @ D)

    def _innovation(self, prev: TargetEstimate | None, new: TargetEstimate) -> None:
        """New T-frame estimate minus the previous one propagated to its time (rotation vector in T)."""
        if prev is None or prev.frame != "T" or new.frame != "T" or new.t_ns <= prev.t_ns:
            return
        if not (self.usable(prev) and self.usable(new)):
            return
        if self._track_restarted:  # the previous estimate belongs to another track (or labelling)
            self._track_restarted = False
            return
        if self.filter is not None and self.filter.n_updates < self.innovation_min_updates:
            return  # the filter's start-up corrections are not the update error of a converged track
        qs, ws = propagate(prev.q_WT, prev.w_T, self.J_T, np.array([0.0, (new.t_ns - prev.t_ns) * 1e-9]))
        R_pred = Rotation.from_quat(qs[-1])
        d_th = (R_pred.inv() * Rotation.from_quat(new.q_WT)).as_rotvec()
        d_w = np.asarray(new.w_T, float) - ws[-1]
        self.innovations.append(np.r_[d_th, d_w])
        del self.innovations[:-N_INNOVATIONS]

    def update_covariance(self, min_samples: int = 5) -> tuple[np.ndarray, np.ndarray] | None:
        """Error covariance of each online estimate, from the consecutive-update innovations.

        If each estimate's error were independent with covariance S, the innovation would have
        2 S; so S = E[d d^T] / 2 (second moment: a drift between updates counts too). Includes
        the jumps of the principal-axes re-fits. None until `min_samples` innovations exist."""
        if len(self.innovations) < min_samples:
            return None
        D = np.asarray(self.innovations)
        M = D.T @ D / len(D) / 2.0
        return M[:3, :3].copy(), M[3:, 3:].copy()

    @staticmethod
    def usable(est: TargetEstimate | None) -> bool:
        return est is not None and est.health != LOST and bool(np.all(np.isfinite(est.q_WT)))

    @staticmethod
    def chaser_pose_sigma(c: ChaserNav) -> tuple[float, float]:
        """[m], [rad] 1-sigma of SLAM's Chaser pose (largest axis; its marginal, prior included)."""
        cov = np.asarray(c.cov_pose, float)
        s_att = float(np.sqrt(max(np.max(np.diag(cov)[:3]), 0.0)))
        s_p = float(np.sqrt(max(np.max(np.diag(cov)[3:]), 0.0)))
        return s_p, s_att

    def chaser_pose_measurement(self, c: ChaserNav, floor_p_m: float, floor_att_rad: float):
        """SLAM's keyframe Chaser pose as a measurement for the control navigation, in SLAM's frame:
        (p_WC [m], q_WC, cov (6, 6) [attitude error in C rad^2, position in W m^2]).

        SLAM's frame is fixed by its prior on the first keyframe (the declared start pose); nothing
        observes that prior's error, so SLAM's marginal covariance holds it forever (5 cm, 20 mrad: the
        prior's sigmas, measured on the case study). Relative to its own frame (the frame the Target is
        estimated in, and the navigation's) a pose is known better: the prior's part, carried to the pose
        (T_k = T_0 D: a right perturbation xi_0 of T_0 is Ad(D^-1) xi_0 of T_k), is taken out, and what
        remains is floored at (floor_att_rad, floor_p_m) in every direction. After a graph restart SLAM's
        new prior is its last marginal, inflated: the remainder keeps the inflation (not the old prior).

        With map-based localization factors (SlamConfig.localization) the frame is the map's W, which they
        observe: the marginal is then the pose's uncertainty in W as it is (floored), nothing taken out."""
        g = self.slam.cfg.graph
        R_k = Rotation.from_quat(np.asarray(c.q_WC, float)).as_matrix()
        rel = np.asarray(c.cov_pose, float)
        if not c.map_aided:
            T_k = np.eye(4)
            T_k[:3, :3], T_k[:3, 3] = R_k, np.asarray(c.p_WC, float)
            D_inv = np.linalg.inv(T_k) @ self.T_WC0  # D^-1 = T_k^-1 T_0
            R_d, p_d = D_inv[:3, :3], D_inv[:3, 3]
            Ad = np.zeros((6, 6))  # GTSAM's Pose3 adjoint, tangent [rot, trans] with trans in the body frame
            Ad[:3, :3] = R_d
            Ad[3:, 3:] = R_d
            Ad[3:, :3] = np.array([[0.0, -p_d[2], p_d[1]], [p_d[2], 0.0, -p_d[0]], [-p_d[1], p_d[0], 0.0]]) @ R_d
            P0 = np.diag([g.prior_att_WC_sigma_rad**2] * 3 + [g.prior_p_WC_sigma_m**2] * 3)
            rel = rel - Ad @ P0 @ Ad.T
        d = np.array([floor_att_rad] * 3 + [floor_p_m] * 3)
        M = 0.5 * (rel + rel.T) / np.outer(d, d)  # in units of the floor
        w, V = np.linalg.eigh(M)
        rel = (V * np.maximum(w, 1.0)) @ V.T * np.outer(d, d)
        J = np.eye(6)
        J[3:, 3:] = R_k  # translation from C (GTSAM's body frame) to W
        return np.asarray(c.p_WC, float).copy(), np.asarray(c.q_WC, float).copy(), J @ rel @ J.T

    @staticmethod
    def chaser_valid(c: ChaserNav | None) -> bool:
        return c is not None and c.health == VALID


def _turned(F: np.ndarray, q_WT, w_T, Sigma_q, Sigma_w):
    """An estimate in the labelling turned by F (a 180 deg turn in T): q F, F w, F S F^T."""
    q = Rotation.from_matrix(Rotation.from_quat(q_WT).as_matrix() @ F).as_quat()
    return q, F @ np.asarray(w_T, float), F @ np.asarray(Sigma_q, float) @ F.T, F @ np.asarray(Sigma_w, float) @ F.T


def refine_to_geometry(geom: TargetGeometry, p_T: np.ndarray, iters: int = 10, trim_m: tuple = (0.15, 0.05, 0.03),
                       max_angle_deg: float = 20.0, max_shift_m: float = 0.15, min_inliers: float = 0.5,
                       R0: np.ndarray | None = None, t0: np.ndarray | None = None,
                       max_total_deg: float | None = 60.0):  # fmt: skip
    """Rigid (R, t) with R p + t on the geometry's surface (Gauss-Newton, trimmed); None if poor.

    Starts from (R0, t0) (default: none); poor = the rotation moved more than `max_angle_deg`
    from the start, or the whole rotation exceeds `max_total_deg` (None: no bound; for a start
    that already holds SLAM's drift), or |t| > `max_shift_m`, or
    fewer than `min_inliers` of the points fit. Returns (R, t, cov_theta (3, 3) [rad^2], rms [m])."""
    n = len(p_T)
    if n < 50:
        return None
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    R = np.eye(3) if R0 is None else np.array(R0, float)
    t = np.zeros(3) if t0 is None else np.array(t0, float)
    R_start = R.copy()
    cov, rms, frac = np.eye(3), np.inf, 0.0
    for it in range(iters):
        q = p_T @ R.T + t
        sd, grad = sphere_sdf(geom, q, eye, np.zeros((n, 3)))
        d = sd + geom.chaser_radius_m
        k = np.argmin(d, axis=1)
        r = d[np.arange(n), k]
        g = grad[np.arange(n), k]
        tr = trim_m[min(it, len(trim_m) - 1)]
        m = np.abs(r) < tr
        frac = float(np.mean(m))
        if m.sum() < 30:
            return None
        Jr = np.hstack([np.cross(q[m], g[m]), g[m]])  # d r / d(theta, t): g . (theta x q) = (q x g) . theta
        H = Jr.T @ Jr + 1e-9 * np.eye(6)
        dx = -np.linalg.solve(H, Jr.T @ r[m])
        R = Rotation.from_rotvec(dx[:3]).as_matrix() @ R
        t = Rotation.from_rotvec(dx[:3]).as_matrix() @ t + dx[3:]
        rms = float(np.sqrt(np.mean(r[m] ** 2)))
        cov = rms**2 * np.linalg.inv(H)[:3, :3]
    step = np.degrees(np.linalg.norm(Rotation.from_matrix(R @ R_start.T).as_rotvec()))
    total = np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec()))
    too_far = max_total_deg is not None and total > max_total_deg
    if step > max_angle_deg or too_far or np.linalg.norm(t) > max_shift_m or frac < min_inliers:
        return None
    return R, t, cov, rms
