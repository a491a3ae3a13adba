"""GTSAM iSAM2 back end of paper Fig. 5: Chaser chain, Target chain, rotation kinematic factors.

Variables (keyframe k):
  X(k) Pose3 W_T_C, V(k) v_WC [m/s], B(k) IMU bias  -- the Chaser chain (CombinedImuFactor)
  G(k) Pose3 G_T_C (the Chaser seen in the Target's geometric frame) -- the Target chain
       (BetweenFactorPose3 from ToF odometry and loop closures), only at keyframes with ToF
  T_GT Point3 (one variable): the Target centre of mass in G   (paper's constant offset t_GT)
  P_WT Point3 (one variable): the Target centre of mass in W  (range-bearing factors, Eq. 17)
  L(k) Vector6 [attitude rad (in C), position m (in W)]: the map-based localization's drifting bias at
       keyframe k, only at keyframes aided by a localization pose (loc_error, _loc_bias_cb)
Factors: priors on X(0), V(0), B(0) (the Chaser starts placed and at rest), G(0) (the gauge of G:
H at the first keyframe, origin at that cloud's centroid), P_WT (Target near the W origin), T_GT;
CombinedImuFactor between consecutive keyframes (no gravity: the ISS is in free fall); ToF odometry;
range-bearing from X(k) to P_WT; and Eq. 18 between consecutive ToF keyframes as a CustomFactor
with analytic Jacobians (the Target's centre of mass does not move in W).
Noise comes from the sensor configuration and the front end's ICP information, never from truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, G, L, V, X

from flight.estimation.config import GraphConfig, HazCamConfig, ImuConfig

K_TGT = gtsam.symbol("t", 0)  # T_GT
K_PWT = gtsam.symbol("w", 0)  # P_WT


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def kinematic_error(Xi: gtsam.Pose3, Xj: gtsam.Pose3, Gi: gtsam.Pose3, Gj: gtsam.Pose3, t_GT: np.ndarray, H=None):
    """Eq. 18: p_WT(j) - p_WT(i), with p_WT = p_WC + R_WC R_GC^T (t_GT - p_GC). Jacobians in H."""
    R_WCi, R_WCj = Xi.rotation().matrix(), Xj.rotation().matrix()
    R_GCi, R_GCj = Gi.rotation().matrix(), Gj.rotation().matrix()
    yi = Gi.translation() - t_GT
    yj = Gj.translation() - t_GT
    ui, uj = R_GCi.T @ yi, R_GCj.T @ yj
    e = R_WCi @ ui - R_WCj @ uj + (Xj.translation() - Xi.translation())
    if H is not None:
        H[0] = np.hstack([-R_WCi @ skew(ui), -R_WCi])
        H[1] = np.hstack([R_WCj @ skew(uj), R_WCj])
        H[2] = np.hstack([R_WCi @ skew(ui), R_WCi])
        H[3] = np.hstack([-R_WCj @ skew(uj), -R_WCj])
        H[4] = R_WCj @ R_GCj.T - R_WCi @ R_GCi.T
    return e


def com_error(X: gtsam.Pose3, Gp: gtsam.Pose3, t_GT: np.ndarray, p_WT: np.ndarray, H=None):
    """Eq. 18 in absolute form: p_WC + R_WC R_GC^T (t_GT - p_GC) - p_WT (the Target CoM implied by
    keyframe k against the one constant P_WT). Summing consecutive differences gives Eq. 18."""
    R_WC, R_GC = X.rotation().matrix(), Gp.rotation().matrix()
    u = R_GC.T @ (Gp.translation() - t_GT)
    e = X.translation() - R_WC @ u - p_WT
    if H is not None:
        H[0] = np.hstack([R_WC @ skew(u), R_WC])
        H[1] = np.hstack([-R_WC @ skew(u), -R_WC])
        H[2] = R_WC @ R_GC.T
        H[3] = -np.eye(3)
    return e


def gm_com_error(
    Xi: gtsam.Pose3, Gi: gtsam.Pose3, Xj: gtsam.Pose3, Gj: gtsam.Pose3, t_GT: np.ndarray, p_WT: np.ndarray,
    a: float, H=None,
):
    """Whitened first-order Gauss-Markov tie error: com_error(j) - a com_error(i). With independent
    increments of sigma_s sqrt(1 - a^2) this is the exact information of an AR(1) tie error of
    stationary sigma sigma_s (the joint precision of AR(1) is tridiagonal: these factors plus one
    absolute tie), without a state per keyframe."""
    Hi = [None] * 4 if H is not None else None
    Hj = [None] * 4 if H is not None else None
    ei = com_error(Xi, Gi, t_GT, p_WT, Hi)
    ej = com_error(Xj, Gj, t_GT, p_WT, Hj)
    if H is not None:
        H[0], H[1] = -a * Hi[0], -a * Hi[1]
        H[2], H[3] = Hj[0], Hj[1]
        H[4] = Hj[2] - a * Hi[2]
        H[5] = (a - 1.0) * np.eye(3)
    return ej - a * ei


def _gm_com_cb(a: float, this: gtsam.CustomFactor, values: gtsam.Values, jac):
    k = this.keys()
    P = values.atPose3
    return gm_com_error(
        P(k[0]), P(k[1]), P(k[2]), P(k[3]), values.atPoint3(k[4]), values.atPoint3(k[5]), a, jac
    )


def model_com_error(X: gtsam.Pose3, c_C: np.ndarray, p_WT: np.ndarray, H=None):
    """The Target CoM measured in C (a cloud registered to the known geometry) against P_WT:
    p_WC + R_WC c_C - p_WT. Jacobians in the order X, P_WT."""
    R = X.rotation().matrix()
    e = X.translation() + R @ c_C - p_WT
    if H is not None:
        H[0] = np.hstack([-R @ skew(c_C), R])
        H[1] = -np.eye(3)
    return e


def _model_com_cb(c_C: np.ndarray, this: gtsam.CustomFactor, values: gtsam.Values, jac):
    k = this.keys()
    return model_com_error(values.atPose3(k[0]), c_C, values.atPoint3(k[1]), jac)


def _com_cb(this: gtsam.CustomFactor, values: gtsam.Values, jac):
    k = this.keys()
    return com_error(values.atPose3(k[0]), values.atPose3(k[1]), values.atPoint3(k[2]), values.atPoint3(k[3]), jac)


def mean_com_error(
    X: gtsam.Pose3, V: np.ndarray, Gp: gtsam.Pose3, t_GT: np.ndarray, p_WT: np.ndarray, subs: list, H=None
):
    """Eq. 18 tie averaged over the keyframe's cloud and `subs`, the clouds registered between
    keyframes: each (dt_s before the keyframe, A, b) implies the Target CoM
    p_WC - v_WC dt + R_WC (b + A t_GT) (its Chaser pose carried back from the keyframe by the IMU:
    A = R_CkCi R_GCi^T, b = delta_i - A p_GCi, delta_i the accelerometer's displacement term in C_k).
    Residual: the mean implied CoM minus p_WT. Jacobians in the order X, V, G, T_GT, P_WT."""
    n = len(subs) + 1
    Hk = [None] * 4 if H is not None else None
    e = com_error(X, Gp, t_GT, p_WT, Hk)
    R, p = X.rotation().matrix(), X.translation()
    JX = np.zeros((3, 6)) if H is None else Hk[0].copy()
    JV = np.zeros((3, 3))
    JT = np.zeros((3, 3)) if H is None else Hk[2].copy()
    for dt, A, b in subs:
        w = b + A @ t_GT
        e = e + p - V * dt + R @ w - p_WT
        if H is not None:
            JX += np.hstack([-R @ skew(w), R])
            JV -= dt * np.eye(3)
            JT += R @ A
    if H is not None:
        H[0], H[1], H[2], H[3], H[4] = JX / n, JV / n, Hk[1] / n, JT / n, -np.eye(3)
    return e / n


def _mean_com_cb(subs: list, this: gtsam.CustomFactor, values: gtsam.Values, jac):
    k = this.keys()
    return mean_com_error(
        values.atPose3(k[0]), values.atVector(k[1]), values.atPose3(k[2]), values.atPoint3(k[3]),
        values.atPoint3(k[4]), subs, jac,
    )


def loc_error(X: gtsam.Pose3, L: np.ndarray, R_m: np.ndarray, p_m: np.ndarray, H=None):
    """A localization pose (R_m, p_m) of keyframe X with bias L = [dtheta (in C), dp (in W)]:
    [Log(R_m^T R_WC) - L_theta, p_WC - p_m - L_p]. Jacobians in the order X (tangent: rotation, then
    translation in C), L."""
    R = X.rotation().matrix()
    e_r = gtsam.Rot3.Logmap(gtsam.Rot3(np.asarray(R_m).T @ R))
    e = np.r_[e_r - L[:3], X.translation() - p_m - L[3:]]
    if H is not None:
        Hx = np.zeros((6, 6))
        Hx[:3, :3] = right_jacobian_inv(e_r)
        Hx[3:, 3:] = R
        H[0] = Hx
        H[1] = -np.eye(6)
    return e


def _loc_cb(R_m: np.ndarray, p_m: np.ndarray, this: gtsam.CustomFactor, values: gtsam.Values, jac):
    k = this.keys()
    return loc_error(values.atPose3(k[0]), values.atVector(k[1]), R_m, p_m, jac)


def _loc_bias_cb(a: float, this: gtsam.CustomFactor, values: gtsam.Values, jac):
    """L(j) - a L(i): the Gauss-Markov bias increment."""
    k = this.keys()
    if jac is not None:
        jac[0] = -a * np.eye(6)
        jac[1] = np.eye(6)
    return values.atVector(k[1]) - a * values.atVector(k[0])


def _kinematic_cb(this: gtsam.CustomFactor, values: gtsam.Values, jac):
    k = this.keys()
    e = kinematic_error(
        values.atPose3(k[0]),
        values.atPose3(k[1]),
        values.atPose3(k[2]),
        values.atPose3(k[3]),
        values.atPoint3(k[4]),
        jac,
    )
    return e


def so3_log(R: np.ndarray) -> np.ndarray:
    return gtsam.Rot3.Logmap(gtsam.Rot3(R))


def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(phi)
    S = skew(phi)
    if th < 1e-6:
        return np.eye(3) + 0.5 * S
    return np.eye(3) + 0.5 * S + (1.0 / th**2 - (1 + np.cos(th)) / (2 * th * np.sin(th))) * S @ S


def rate_from_rotations(R_i: np.ndarray, R_j: np.ndarray, dt_s: float, cov_rel: np.ndarray):
    """Eq. 19/20: body rate over [i, j] and its covariance from that of the relative rotation."""
    phi = so3_log(R_i.T @ R_j)
    Jr = right_jacobian_inv(phi)
    return phi / dt_s, Jr @ cov_rel @ Jr.T / dt_s**2


@dataclass
class GraphEstimate:
    """The latest keyframe's smoothed estimate."""

    k: int
    t_ns: int
    T_WC: np.ndarray  # (4, 4)
    v_WC: np.ndarray  # [m/s]
    bias: np.ndarray  # (6,) accel [m/s^2], gyro [rad/s]
    cov_WC: np.ndarray  # (6, 6) [rot, trans] right perturbation
    cov_v: np.ndarray  # (3, 3)
    R_WG: np.ndarray | None = None
    cov_R_WG: np.ndarray | None = None  # (3, 3) right perturbation
    t_GT: np.ndarray | None = None  # [m]
    p_WT: np.ndarray | None = None  # [m]
    w_C: np.ndarray | None = None  # [rad/s] Eq. 19 over the last interval
    cov_w_C: np.ndarray | None = None
    w_G: np.ndarray | None = None  # [rad/s] Eq. 20 over the last ToF keyframes (GraphConfig.rate_window_keyframes)
    cov_w_G: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def imu_params(imu: ImuConfig) -> gtsam.PreintegrationCombinedParams:
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(0.0)  # free fall: no gravity in W
    p.setGyroscopeCovariance(np.eye(3) * imu.gyro_noise_density**2)
    p.setAccelerometerCovariance(np.eye(3) * imu.accel_noise_density**2)
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    p.setBiasOmegaCovariance(np.eye(3) * imu.gyro_bias_rw**2)
    p.setBiasAccCovariance(np.eye(3) * imu.accel_bias_rw**2)
    return p


class TargetChaserGraph:
    """Incremental smoother over the two pose chains. Pure computation; the caller gives the time."""

    def __init__(
        self, cfg: GraphConfig | None = None, imu: ImuConfig | None = None, hazcam: HazCamConfig | None = None
    ):
        self.cfg = cfg or GraphConfig()
        self.imu = imu or ImuConfig()
        self.hazcam = hazcam or HazCamConfig()
        self.params = imu_params(self.imu)
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.cfg.isam_relinearize_threshold)
        p.relinearizeSkip = 1
        # QR: with Cholesky the stiff IMU bias chain next to the loose Target chain was reported
        # as an indeterminate system after ~60-90 keyframes; QR solves the same graph
        p.setFactorization("QR")
        self.isam = gtsam.ISAM2(p)
        q = np.asarray(self.hazcam.q_CH)
        self.T_CH = gtsam.Pose3(gtsam.Rot3.Quaternion(q[3], q[0], q[1], q[2]), np.asarray(self.hazcam.p_CH_m))
        self.k = -1
        self.t_ns: dict[int, int] = {}
        self.tof_keys: list[int] = []  # keyframes that have a G variable, ascending
        self.loc_keys: list[int] = []  # keyframes that have an L variable (a localization factor), ascending
        self.imu_rot_cov: dict[int, np.ndarray] = {}  # k -> preintegrated rotation covariance over (k-1, k]
        self.tof_rot_cov: dict[int, np.ndarray] = {}  # k -> ToF relative rotation covariance (ref, k]
        self.estimate = gtsam.Values()
        self.n_loops = 0
        self.t_GT_prior: tuple[np.ndarray, np.ndarray] | None = None  # (mean [m], cov [m^2]) of the external prior

    # ------------------------------------------------------------------ helpers
    def new_pim(self, bias: np.ndarray | None = None) -> gtsam.PreintegratedCombinedMeasurements:
        b = gtsam.imuBias.ConstantBias() if bias is None else gtsam.imuBias.ConstantBias(bias[:3], bias[3:])
        return gtsam.PreintegratedCombinedMeasurements(self.params, b)

    def current_bias(self) -> np.ndarray:
        if self.k < 0 or not self.estimate.exists(B(self.k)):
            return np.zeros(6)
        return self.estimate.atConstantBias(B(self.k)).vector()

    def odom_in_C(self, T_HrHc: np.ndarray, cov_H: np.ndarray) -> tuple[gtsam.Pose3, np.ndarray]:
        """ToF odometry of H to the Chaser body: T_CrCc = T_CH T_HrHc T_HC, covariance by the adjoint."""
        T = self.T_CH.compose(gtsam.Pose3(T_HrHc)).compose(self.T_CH.inverse())
        Ad = self.T_CH.AdjointMap()
        return T, Ad @ cov_H @ Ad.T

    def _tof_noise(self, cov: np.ndarray):
        g = gtsam.noiseModel.Gaussian.Covariance(cov)
        if self.cfg.robust_tof:
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), g)
        return g

    # ------------------------------------------------------------------ keyframes
    def add_keyframe(
        self,
        t_ns: int,
        pim: gtsam.PreintegratedCombinedMeasurements | None = None,
        T_WC0: np.ndarray | None = None,
        init: tuple | None = None,
        bias_prior: tuple[np.ndarray, np.ndarray] | None = None,
        tof_first_centroid_H: np.ndarray | None = None,
        tof_odom: tuple[int, np.ndarray, np.ndarray] | None = None,
        range_bearing_H: tuple[float, np.ndarray] | None = None,
        loops: list[tuple[int, np.ndarray, np.ndarray]] | None = None,
        sub_ties: list[tuple[float, np.ndarray, np.ndarray]] | None = None,
        model_com_C: tuple[np.ndarray, np.ndarray] | None = None,
        p_WT_prior: tuple[np.ndarray, float] = (np.zeros(3), 0.3),
        localization: tuple[np.ndarray, np.ndarray] | None = None,
        loc_cfg=None,
        second_update: bool = True,
        relinearize_last: int = -1,
    ) -> GraphEstimate:
        """Add keyframe k = previous + 1.

        The first keyframe needs `T_WC0` (the Chaser's placement prior). Later ones need `pim`
        (IMU preintegrated since the previous keyframe). ToF: `tof_first_centroid_H` starts the
        Target chain (first accepted cloud), `tof_odom` = (ref keyframe, T_HrefHk, cov in H)
        continues it; `loops` are more (ref, T, cov) constraints. `range_bearing_H` = (range [m],
        unit bearing in H) to the cloud centroid. `sub_ties`: (dt_s, A, b) of the clouds registered
        between keyframes (see mean_com_error); with kinematic_form "absolute" the keyframe's tie is
        then their mean with its own. `model_com_C` = (the Target CoM in C [m], its covariance [m^2])
        from the cloud registered to the known geometry: a tie of X(k) to P_WT that does not pass
        through the G chain (model_com_error). `localization` = (p_WC [m], R_WC) of the map-based
        localization at the keyframe's time, with `loc_cfg` (LocalizationAidConfig): a factor on X(k) and
        its bias L(k), chained to the previous aided keyframe's bias. `p_WT_prior` = (mean [m], 1-sigma per
        axis [m]) of the Target CoM, from the a-priori Target model (flight/target_model.py); the first
        keyframe's prior on P_WT (its mean replaced by the previous estimate on a re-initialisation).
        `second_update` False: one iSAM2 update instead of two (a degraded keyframe: the second relinearizes once more).
        `relinearize_last` >= 0: this update may relinearize only the states of the last that many keyframes
        (a degraded keyframe): older states and the Target's CoM variables (t_GT, P_WT, which every keyframe's
        ties touch) keep their linearization point. Relinearizing any of those re-eliminates most of the
        Bayes tree, so the update's cost grows with the graph (measured on a replayed case study: 28, 60,
        128 ms median at 120-200, 200-300, 300-600 s; with the last 10 only, ~2 ms). -1: all (iSAM2's rule).
        """
        cfg = self.cfg
        k = self.k + 1
        graph = gtsam.NonlinearFactorGraph()
        vals = gtsam.Values()
        if k == 0:
            if T_WC0 is None:
                raise ValueError("first keyframe needs T_WC0")
            pose0 = gtsam.Pose3(T_WC0)
            if init is None:  # the Chaser placed at rest
                v0, b0 = np.zeros(3), np.zeros(6)
                sa, sp = cfg.prior_att_WC_sigma_rad, cfg.prior_p_WC_sigma_m
                pose_noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[[sa] * 3, [sp] * 3])
                v_noise = gtsam.noiseModel.Isotropic.Sigma(3, cfg.prior_v_WC_sigma_m_s)
                bs = np.r_[[self.imu.accel_bias_prior_sigma] * 3, [self.imu.gyro_bias_prior_sigma] * 3]
                p_WT0 = np.asarray(p_WT_prior[0], float)
                pwt_noise = gtsam.noiseModel.Isotropic.Sigma(3, float(p_WT_prior[1]))
            else:  # re-initialisation from a previous graph's estimate: (v0, bias0, cov_pose, cov_v, p_WT)
                v0, b0, cov_pose, cov_v, p_WT0 = init
                pose_noise = gtsam.noiseModel.Gaussian.Covariance(cov_pose)
                v_noise = gtsam.noiseModel.Gaussian.Covariance(cov_v)
                bs = np.r_[[self.imu.accel_bias_prior_sigma] * 3, [self.imu.gyro_bias_prior_sigma] * 3]
                pwt_noise = gtsam.noiseModel.Isotropic.Sigma(3, float(p_WT_prior[1]))
            if bias_prior is not None and init is None:
                b0, bs = np.asarray(bias_prior[0], float), np.asarray(bias_prior[1], float)
            bias0 = gtsam.imuBias.ConstantBias(b0[:3], b0[3:])
            graph.add(gtsam.PriorFactorPose3(X(0), pose0, pose_noise))
            graph.add(gtsam.PriorFactorVector(V(0), v0, v_noise))
            graph.add(gtsam.PriorFactorConstantBias(B(0), bias0, gtsam.noiseModel.Diagonal.Sigmas(bs)))
            graph.add(gtsam.PriorFactorPoint3(K_PWT, p_WT0, pwt_noise))
            vals.insert(X(0), pose0)
            vals.insert(V(0), v0)
            vals.insert(B(0), bias0)
            vals.insert(K_PWT, p_WT0)
        else:
            if pim is None:
                raise ValueError("keyframe after the first needs preintegrated IMU")
            graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
            nav = gtsam.NavState(self.estimate.atPose3(X(k - 1)), self.estimate.atVector(V(k - 1)))
            bias = self.estimate.atConstantBias(B(k - 1))
            pred = pim.predict(nav, bias)
            vals.insert(X(k), pred.pose())
            vals.insert(V(k), pred.velocity())
            vals.insert(B(k), bias)
            self.imu_rot_cov[k] = np.asarray(pim.preintMeasCov())[:3, :3]
        x_guess = vals.atPose3(X(k))

        if tof_first_centroid_H is not None and not self.tof_keys:
            T_GH0 = gtsam.Pose3(gtsam.Rot3(), -np.asarray(tof_first_centroid_H, float))
            G0 = T_GH0.compose(self.T_CH.inverse())
            graph.add(gtsam.PriorFactorPose3(G(k), G0, gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))  # gauge of G
            graph.add(
                gtsam.PriorFactorPoint3(K_TGT, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, cfg.prior_t_GT_sigma_m))
            )
            vals.insert(G(k), G0)
            vals.insert(K_TGT, np.zeros(3))
            self.tof_keys.append(k)
            self._add_com_factor(graph, k)
        elif tof_odom is not None and self.tof_keys:
            ref, T_H, cov_H = tof_odom
            T_C, cov_C = self.odom_in_C(T_H, cov_H)
            graph.add(gtsam.BetweenFactorPose3(G(ref), G(k), T_C, self._tof_noise(cov_C)))
            vals.insert(G(k), self.estimate.atPose3(G(ref)).compose(T_C))
            self.tof_rot_cov[k] = cov_C[:3, :3]
            prev = self.tof_keys[-1]
            kin = gtsam.CustomFactor(
                gtsam.noiseModel.Isotropic.Sigma(3, cfg.kinematic_sigma_m),
                [X(prev), X(k), G(prev), G(k), K_TGT],
                partial(_kinematic_cb),
            )
            if cfg.kinematic_form == "relative":
                graph.add(kin)
            self.tof_keys.append(k)
            if cfg.kinematic_form == "gauss_markov":
                # the view turns by the relative rotation of the Chaser in G; the map-relative
                # registration error decorrelates over `tie_correlation_angle_deg` of view change
                R_rel = self.estimate.atPose3(G(prev)).rotation().between(vals.atPose3(G(k)).rotation())
                th = float(np.linalg.norm(gtsam.Rot3.Logmap(R_rel)))
                a = float(np.exp(-th / np.radians(cfg.tie_correlation_angle_deg)))
                sw = cfg.kinematic_sigma_m * np.sqrt(max(1.0 - a * a, 1e-6))
                graph.add(
                    gtsam.CustomFactor(
                        gtsam.noiseModel.Isotropic.Sigma(3, sw),
                        [X(prev), G(prev), X(k), G(k), K_TGT, K_PWT],
                        partial(_gm_com_cb, a),
                    )
                )
            else:
                self._add_com_factor(graph, k, sub_ties)
            for ref_l, T_l, cov_l in loops or []:
                if ref_l in self.tof_keys and self.estimate.exists(G(ref_l)):
                    Tl_C, covl_C = self.odom_in_C(T_l, cov_l)
                    graph.add(gtsam.BetweenFactorPose3(G(ref_l), G(k), Tl_C, self._tof_noise(covl_C)))
                    self.n_loops += 1
        n_rb = cfg.range_bearing_keyframes
        if range_bearing_H is not None and (n_rb < 0 or len(self.tof_keys) <= n_rb):
            rng, b_H = range_bearing_H
            c_C = self.T_CH.transformFrom(np.asarray(b_H, float) * rng)
            r_C = float(np.linalg.norm(c_C))
            sb, sr = cfg.bearing_sigma_rad, cfg.range_sigma_m
            graph.add(
                gtsam.BearingRangeFactor3D(
                    X(k),
                    K_PWT,
                    gtsam.Unit3(c_C / r_C),
                    r_C,
                    gtsam.noiseModel.Diagonal.Sigmas(np.array([sb, sb, sr])),
                )
            )
        if model_com_C is not None:
            c_C, cov_c = model_com_C
            graph.add(
                gtsam.CustomFactor(
                    self._tof_noise(np.asarray(cov_c, float)),
                    [X(k), K_PWT],
                    partial(_model_com_cb, np.asarray(c_C, float).copy()),
                )
            )
        if localization is not None and loc_cfg is not None:
            self._add_loc(graph, vals, k, int(t_ns), localization, loc_cfg)
        del x_guess
        frozen = None if relinearize_last < 0 or k == 0 else self._frozen_keys(k - int(relinearize_last))
        if frozen is None:
            self.isam.update(graph, vals)
        else:
            self.isam.update(graph, vals, [], None, frozen)
        if second_update:
            if frozen is None:
                self.isam.update()
            else:
                self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, frozen)
        self.estimate = self.isam.calculateEstimate()
        self.k = k
        self.t_ns[k] = int(t_ns)
        return self.latest()

    def _add_loc(self, graph, vals, k: int, t_ns: int, loc: tuple, lc) -> None:
        p_m, R_m = np.asarray(loc[0], float), np.asarray(loc[1], float)
        white = np.r_[[lc.white_att_sigma_rad] * 3, [lc.white_pos_sigma_m] * 3]
        bias = np.r_[[lc.bias_att_sigma_rad] * 3, [lc.bias_pos_sigma_m] * 3]
        graph.add(gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(white), [X(k), L(k)],
                                     partial(_loc_cb, R_m.copy(), p_m.copy())))  # fmt: skip
        prev = self.loc_keys[-1] if self.loc_keys else None
        if prev is not None and self.estimate.exists(L(prev)):
            a = float(np.exp(-(t_ns - self.t_ns[prev]) * 1e-9 / lc.bias_tau_s))
            sw = bias * np.sqrt(max(1.0 - a * a, 1e-6))
            graph.add(gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(sw), [L(prev), L(k)],
                                         partial(_loc_bias_cb, a)))  # fmt: skip
            vals.insert(L(k), a * self.estimate.atVector(L(prev)))
        else:
            graph.add(gtsam.PriorFactorVector(L(k), np.zeros(6), gtsam.noiseModel.Diagonal.Sigmas(bias)))
            vals.insert(L(k), np.zeros(6))
        self.loc_keys.append(k)

    def _frozen_keys(self, k_min: int) -> gtsam.KeyList:
        """The variables of the graph not to relinearize: the states of keyframes before `k_min`, t_GT, P_WT."""
        keep = {sym(j) for j in range(max(0, k_min), self.k + 1) for sym in (X, V, B, G, L)}
        frozen = gtsam.KeyList()
        for key in self.estimate.keys():
            if key not in keep:
                frozen.push_back(key)
        return frozen

    def set_t_GT_prior(self, t_GT: np.ndarray, cov: np.ndarray) -> None:
        """Replace the (previous) external prior on the Target CoM in G (from the known geometry:
        geometry_check.py); the older one is removed, so repeated checks are not counted twice."""
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPoint3(K_TGT, np.asarray(t_GT, float), gtsam.noiseModel.Gaussian.Covariance(cov)))
        self.t_GT_prior = (np.asarray(t_GT, float).copy(), np.asarray(cov, float).copy())
        old = [self._t_GT_prior_index] if getattr(self, "_t_GT_prior_index", None) is not None else []
        res = self.isam.update(graph, gtsam.Values(), old)
        self._t_GT_prior_index = int(res.getNewFactorsIndices()[0])
        self.isam.update()
        self.estimate = self.isam.calculateEstimate()

    # ------------------------------------------------------------------ read-out
    def latest(self) -> GraphEstimate:
        k, est = self.k, self.estimate
        T_WC = est.atPose3(X(k))
        cov = self.isam.marginalCovariance(X(k))
        out = GraphEstimate(
            k=k,
            t_ns=self.t_ns.get(k, 0),
            T_WC=T_WC.matrix(),
            v_WC=est.atVector(V(k)),
            bias=est.atConstantBias(B(k)).vector(),
            cov_WC=cov,
            cov_v=self.isam.marginalCovariance(V(k)),
        )
        if k >= 1:
            dt = (self.t_ns[k] - self.t_ns[k - 1]) * 1e-9
            Ri, Rj = est.atPose3(X(k - 1)).rotation().matrix(), T_WC.rotation().matrix()
            out.w_C, out.cov_w_C = rate_from_rotations(Ri, Rj, dt, self.imu_rot_cov.get(k, np.eye(3) * 1e-4))
        if self.tof_keys and self.tof_keys[-1] == k:
            R_WG = self.R_WG(k)
            out.R_WG = R_WG
            Rgc = est.atPose3(G(k)).rotation().matrix()
            try:
                cx = out.cov_WC[:3, :3]
                cg = self.isam.marginalCovariance(G(k))[:3, :3]
                out.cov_R_WG = Rgc @ (cx + cg) @ Rgc.T
            except RuntimeError:
                out.cov_R_WG = None
            out.t_GT = est.atPoint3(K_TGT)
            out.p_WT = est.atPoint3(K_PWT)
            if len(self.tof_keys) >= 2:
                # Eq. 20 over the last `rate_window_keyframes` ToF keyframes (the body rate changes
                # slowly along the polhode, a per-keyframe attitude error enters divided by m dt)
                m = min(max(1, int(self.cfg.rate_window_keyframes)), len(self.tof_keys) - 1)
                i = self.tof_keys[-1 - m]
                dt = (self.t_ns[k] - self.t_ns[i]) * 1e-9
                cov_tof = sum((self.tof_rot_cov.get(q, np.eye(3) * 1e-4) for q in self.tof_keys[-m:]), np.zeros((3, 3)))
                cov_rel = Rgc @ (self._imu_rot_cov_between(i, k) + cov_tof) @ Rgc.T
                out.w_G, out.cov_w_G = rate_from_rotations(self.R_WG(i), R_WG, dt, cov_rel)
        return out

    def _add_com_factor(self, graph: gtsam.NonlinearFactorGraph, k: int, sub_ties: list | None = None) -> None:
        if self.cfg.kinematic_form not in ("absolute", "gauss_markov"):
            return
        if sub_ties:
            self.n_sub_ties = getattr(self, "n_sub_ties", 0) + len(sub_ties)
            graph.add(
                gtsam.CustomFactor(
                    gtsam.noiseModel.Isotropic.Sigma(3, self.cfg.kinematic_sigma_m),
                    [X(k), V(k), G(k), K_TGT, K_PWT],
                    partial(_mean_com_cb, list(sub_ties)),
                )
            )
            return
        graph.add(
            gtsam.CustomFactor(
                gtsam.noiseModel.Isotropic.Sigma(3, self.cfg.kinematic_sigma_m), [X(k), G(k), K_TGT, K_PWT], _com_cb
            )
        )

    def _imu_rot_cov_between(self, i: int, j: int) -> np.ndarray:
        return sum((self.imu_rot_cov.get(m, np.zeros((3, 3))) for m in range(i + 1, j + 1)), np.zeros((3, 3)))

    def R_WG(self, k: int) -> np.ndarray:
        """Target (geometric frame) attitude at keyframe k: R_WC R_GC^T."""
        return self.estimate.atPose3(X(k)).rotation().matrix() @ self.estimate.atPose3(G(k)).rotation().matrix().T

    def target_attitude_at_rates(self, baseline: int = 1) -> np.ndarray:
        """R_WG (N, 3, 3) at the midpoints of the intervals of `target_rate_history(baseline)`."""
        keys, m = self.tof_keys, max(1, int(baseline))
        out = []
        for n in range(len(keys) - m):
            Ri, Rj = self.R_WG(keys[n]), self.R_WG(keys[n + m])
            out.append(Ri @ gtsam.Rot3.Expmap(0.5 * so3_log(Ri.T @ Rj)).matrix())
        return np.array(out).reshape(-1, 3, 3)

    def target_rate_history(self, baseline: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_s, w_G (N, 3) [rad/s], sigma (N,) [rad/s]) from the current smoothed Target chain (Eq. 20).

        `baseline` m > 1 takes each rate over m ToF keyframes (the rate changes slowly along the
        polhode, while a per-keyframe attitude error enters divided by m dt). Sigma from the ToF
        and IMU relative-rotation covariances along the baseline.
        """
        ts, ws, sg = [], [], []
        keys = self.tof_keys
        m = max(1, int(baseline))
        for n in range(len(keys) - m):
            i, j = keys[n], keys[n + m]
            dt = (self.t_ns[j] - self.t_ns[i]) * 1e-9
            ws.append(so3_log(self.R_WG(i).T @ self.R_WG(j)) / dt)
            ts.append(0.5 * (self.t_ns[i] + self.t_ns[j]) * 1e-9)
            cov = self._imu_rot_cov_between(i, j) + sum(
                (self.tof_rot_cov.get(keys[q], np.eye(3) * 1e-4) for q in range(n + 1, n + m + 1)), np.zeros((3, 3))
            )
            sg.append(np.sqrt(np.trace(cov)) / dt)
        return np.array(ts), np.array(ws).reshape(-1, 3), np.array(sg)
