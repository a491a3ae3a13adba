"""Configuration of flight's estimator (ToF front end, factor graph, polhode analysis).

Defaults are the paper's sensor facts (HazCam 224x171 at 5 Hz, IMU 62.5 Hz, keyframes 1 Hz)
and the noise densities of the sensors; none of them is tuned against truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from interfaces.config import ConfigError, nonneg, pos, within


@dataclass
class HazCamConfig:
    """What flight knows about the HazCam: image size, field of view, mounting, noise."""

    width_px: int = field(default=224, metadata=within(1, None, "px"))
    height_px: int = field(default=171, metadata=within(1, None, "px"))
    hfov_deg: float = field(default=62.0, metadata=within(1.0, 179.0, "deg"))
    vfov_deg: float = field(default=45.0, metadata=within(1.0, 179.0, "deg"))
    range_min_m: float = field(default=0.1, metadata=nonneg("m"))
    range_max_m: float = field(default=4.0, metadata=pos("m"))
    range_sigma_m: float = field(default=0.01, metadata=nonneg("m"))  # per-pixel depth noise (1 sigma)
    p_CH_m: tuple[float, float, float] = field(default=(0.1328, 0.0362, -0.0826), metadata={"units": "m"})
    # H axes in C: +z_H = +x_C (boresight), +x_H = -y_C, +y_H = -z_C.
    q_CH: tuple[float, float, float, float] = field(default=(-0.5, 0.5, -0.5, 0.5), metadata={"units": ""})

    def validate(self) -> None:
        if self.range_max_m <= self.range_min_m:
            raise ConfigError("hazcam.range_max_m", "must exceed range_min_m")
        n = sum(v * v for v in self.q_CH) ** 0.5
        if abs(n - 1.0) > 1e-6:
            raise ConfigError("hazcam.q_CH", f"must be a unit quaternion, norm {n}")


@dataclass
class RegistrationConfig:
    """ToF front end: cropping, downsampling, FPFH, robust global registration, ICP."""

    # Range gate about the Target. Its near end is the HazCam's near clip (0.2 m, assets/astrobee.yaml): at
    # 0.3 m the last 5-10 s before the mating point lost most of the face in view (tuning case 9 replayed:
    # the Chaser relative to the mating point over the last 20 s, 3.63 -> 3.13 cm median).
    gate_min_m: float = field(default=0.2, metadata=nonneg("m"))
    gate_max_m: float = field(default=3.0, metadata=pos("m"))
    cluster: bool = True  # Euclidean clustering drops stray returns
    cluster_min_fraction: float = field(default=0.02, metadata=within(0.0, 1.0, ""))  # of the largest
    voxel_m: float = field(default=0.015, metadata=pos("m"))  # clustering / feature scale
    icp_voxel_m: float = field(default=0.01, metadata=nonneg("m"))  # ICP cloud; 0 = full resolution
    cluster_eps_m: float = field(default=0.045, metadata=pos("m"))  # DBSCAN neighbourhood
    normal_radius_m: float = field(default=0.045, metadata=pos("m"))
    fpfh_radius_voxels: float = field(default=6.0, metadata=pos(""))
    min_points: int = field(default=150, metadata=within(3, None, ""))  # after downsampling
    global_method: str = field(default="gnc_tls", metadata={"choices": ("gnc_tls", "ransac")})
    noise_bound_m: float = field(default=0.03, metadata=pos("m"))  # TLS inlier bound on correspondences
    min_inliers: int = field(default=12, metadata=within(3, None, ""))
    gnc_factor: float = field(default=1.4, metadata=pos(""))
    gnc_max_iters: int = field(default=100, metadata=within(1, None, ""))
    icp_max_dist_m: float = field(default=0.04, metadata=pos("m"))
    icp_max_iters: int = field(default=30, metadata=within(1, None, ""))
    # ICP stops when its Gauss-Newton step [rad, m] is shorter than this (see icp_point_to_plane).
    # Measured on replayed plant records (seeds 0/1, both scenarios): 1e-3 saved ~6 ms CPU per keyframe
    # but raised the Chaser velocity median in 4 of 4 runs (+0.2-0.5 mm/s); running ICP to full
    # convergence (80 iterations) did not lower the ToF tie error either.
    icp_step_tol: float = field(default=5e-4, metadata=pos(""))
    # > 0: an ICP pair counts only if its source and target normals agree within this angle (0 = off):
    # the far side of a thin part (the 2 cm solar array, the dish) is otherwise matched to the near side's
    # map cells. Measured (bench slam records, 3 seeds x case study / inspection, at bad7a1b): 60 deg
    # against off, Chaser position 2.28 -> 1.98 cm (mean; better in 5 of 6), Target attitude 1.69 -> 1.44
    # deg, rate 0.19 -> 0.17 deg/s, principal axes 1.86 -> 1.69 deg, Chaser velocity 4.49 -> 4.44 mm/s;
    # scan-to-map odometry error (default seed, case study) rms 0.56 -> 0.48 deg, 11.6 -> 9.8 mm.
    icp_normal_max_angle_deg: float = field(default=60.0, metadata=within(0.0, 180.0, "deg"))
    icp_fitness_min: float = field(default=0.5, metadata=within(0.0, 1.0, ""))
    icp_rmse_max_m: float = field(default=0.02, metadata=pos("m"))
    prior_max_jump_deg: float = field(default=10.0, metadata=pos("deg"))  # ICP result this far from prior: distrust
    loop_closure_every: int = field(default=5, metadata=within(0, None, "keyframes"))  # 0 = off
    loop_closure_min_inliers: int = field(default=25, metadata=within(3, None, ""))
    loop_closure_min_fitness: float = field(default=0.8, metadata=within(0.0, 1.0, ""))
    loop_closure_max_turn_deg: float = field(default=20.0, metadata=pos("deg"))  # predicted view change
    loop_closure_min_age: int = field(default=10, metadata=within(1, None, "keyframes"))
    # a loop closure whose relative rotation is this far from the graph's is a false match (the
    # Target's box-like bus matches itself turned 90/180 deg) and is dropped (slam.py, counted)
    loop_closure_max_disagree_deg: float = field(default=30.0, metadata=pos("deg"))
    # scan-to-map: register each cloud against the accumulated Target map in G (voxel map of the
    # registered clouds); keyframe-to-keyframe registration is the fallback
    scan_to_map: bool = True
    map_voxel_m: float = field(default=0.01, metadata=pos("m"))
    map_icp_voxel_m: float = field(default=0.02, metadata=nonneg("m"))  # source thinning for scan-to-map ICP
    # a map cell's weight is capped at this many insertions (1: each new view counts as much as the
    # cell so far, as Open3D's re-voxelisation of map + cloud did)
    map_max_weight: float = field(default=1.0, metadata=within(1.0, None, ""))
    max_keyframes_kept: int = field(default=400, metadata=within(1, None, ""))
    # neighbouring points share normals (estimated over ~3 voxels), so ICP residuals are not
    # independent: the information-based covariance is inflated by this factor
    icp_cov_inflation: float = field(default=4.0, metadata=within(1.0, None, ""))
    odom_sigma_rot_floor_rad: float = field(default=0.003, metadata=nonneg("rad"))
    odom_sigma_trans_floor_m: float = field(default=0.003, metadata=nonneg("m"))
    seed: int = 0
    # > 0: the HazCam's clouds between keyframes (5 Hz against 1 Hz keyframes) are also registered to the
    # map (local ICP seeded by interpolating the keyframe's odometry), at most this many per keyframe,
    # and the keyframe's Eq. 18 tie becomes the mean of all these clouds' ties (slam.py, graph.py): the
    # part of the tie error that is independent between clouds averages down; the graph's tie model
    # (kinematic_sigma_m) is unchanged. 0 = off (one cloud per keyframe, the paper's).
    # Measured (bench slam records at 5894ef7, seeds 0/1/2, case study / inspection): the scan-to-map error of
    # the implied Target CoM in H (seed 0) is mostly slow: 7.8 / 16.3 mm rms, consecutive clouds differ by
    # 2.6 / 3.3 mm, keyframe to keyframe 3.55 / 5.44 mm, group means of 5 clouds 2.48 / 4.07 (x0.70 / 0.75,
    # not the x0.45 of independent errors). With 4: Chaser velocity 3.64/4.09, 5.19/5.23, 4.83/4.62 ->
    # 3.44/3.75, 4.41/4.76, 4.48/4.35 mm/s (smoothed 2.05/2.10, 2.74/2.56, 2.65/2.76 -> 1.50/1.70, 1.77/1.91,
    # 1.72/1.68), but position 1.68/2.61, 2.47/2.89, 2.73/2.39 -> 2.39/3.10, 2.70/3.59, 2.86/3.31 cm and the
    # keyframe thread CPU ~2.5x (95-126 -> 279-296 ms, replays at load 7-13): off by default. A variant that kept the
    # keyframe's own tie at full weight through G(k) and added the other clouds only as a mean shift lost the
    # velocity gain (seed 0: 3.87 / 4.04 mm/s, position 1.55 / 2.45 cm): G(k) absorbed the shift.
    subframe_clouds: int = field(default=0, metadata=within(0, 10, ""))

    def validate(self) -> None:
        if self.gate_max_m <= self.gate_min_m:
            raise ConfigError("registration.gate_max_m", "must exceed gate_min_m")


@dataclass
class ImuConfig:
    """IMU noise (continuous-time densities): the Epson facts of assets/astrobee.yaml."""

    gyro_noise_density: float = field(default=3.4907e-05, metadata=nonneg("rad/s/sqrt(Hz)"))
    accel_noise_density: float = field(default=9.8067e-04, metadata=nonneg("m/s^2/sqrt(Hz)"))
    # Bias random walks: the data sheet's (assets/astrobee.yaml, what the plant simulates). Earlier
    # 3-7x floors were there because iSAM2's Cholesky reported an indeterminate system with a bias
    # chain this stiff; graph.py uses QR, which solved 2 x 116 keyframes of plant data with them.
    gyro_bias_rw: float = field(default=1.4083e-06, metadata=nonneg("rad/s^2/sqrt(Hz)"))
    accel_bias_rw: float = field(default=2.9238e-05, metadata=nonneg("m/s^3/sqrt(Hz)"))
    gyro_bias_prior_sigma: float = field(default=1.7453e-03, metadata=nonneg("rad/s"))  # 0.1 deg/s initial bias
    accel_bias_prior_sigma: float = field(default=2.0e-03, metadata=nonneg("m/s^2"))  # 2x the 0.1 mg instability
    max_gap_s: float = field(default=0.1, metadata=pos("s"))  # a larger gap is bridged and counted
    # The Chaser starts at rest (paper 4.4.1): the first keyframe waits this long and the bias
    # priors are centred on the mean IMU reading (specific force is zero at rest in free fall),
    # with sigma = density / sqrt(duration), as Astrobee's bias initialiser does. 0 = off.
    rest_init_s: float = field(default=5.0, metadata=nonneg("s"))
    # Rest is checked, not assumed: the calibration is skipped (data-sheet priors, first keyframe at
    # once) when the means over consecutive windows of this length differ from the first window's by
    # more than this many noise sigmas (white noise alone: ~1e-5 false alarms per start at 5 sigma).
    rest_window_s: float = field(default=0.5, metadata=pos("s"))
    rest_motion_sigmas: float = field(default=5.0, metadata=pos(""))


@dataclass
class GraphConfig:
    """Factor graph (paper Fig. 5) and the priors that fix its gauge."""

    # 1 Hz as the paper. Measured (replayed plant records, case study): more frequent ToF ties do not
    # lower the Chaser velocity error, they raise it (median 3.65 mm/s at 1 s, 3.73 at 0.5 s, 3.87 at
    # 0.2 s, 4.67 at 0.2 s with the keyframe-counted windows scaled), as the ties' errors are correlated over
    # seconds (scan-to-map CoM-in-H error ~1 cm, autocorrelation 0.6-0.85 at 5 s) and N ties carry
    # far less than N times the information the graph credits them with.
    keyframe_period_s: float = field(default=1.0, metadata=pos("s"))
    prior_p_WC_sigma_m: float = field(default=0.05, metadata=nonneg("m"))  # Chaser placement
    prior_att_WC_sigma_rad: float = field(default=0.02, metadata=nonneg("rad"))
    prior_v_WC_sigma_m_s: float = field(default=0.005, metadata=nonneg("m/s"))  # starts at rest
    prior_t_GT_sigma_m: float = field(default=0.5, metadata=nonneg("m"))  # CoM offset from the first centroid
    # Range-bearing is to the centroid of the visible surface, which wanders from the CoM by up to
    # the Target's half-extent (~0.3 m of the 1.1 m body at 1.5 m): sigmas of that size. Tighter
    # values let the moving centroid drag the Chaser (measured: 9 cm position error at 0.04 rad).
    range_sigma_m: float = field(default=0.2, metadata=pos("m"))
    bearing_sigma_rad: float = field(default=0.2, metadata=pos("rad"))
    # That wander is a slowly varying bias, not white noise: N factors carry about the information
    # of one, yet the graph counted them as N and the periodic pull went into the Chaser position
    # (measured on plant data: 10 cm median error with a factor at every keyframe, 4 cm without).
    # Range-bearing factors are added only on the first N ToF keyframes (they place the Target CoM
    # before the tumble makes t_GT observable through Eq. 18); -1 = every keyframe.
    range_bearing_keyframes: int = field(default=5, metadata=within(-1, None, "keyframes"))
    # Eq. 18 (Target translationally stationary): "relative" is the paper's factor between
    # consecutive keyframes; "absolute" ties each keyframe's implied Target CoM to the one P_WT
    # variable (Eq. 18 summed), which also bounds slow Chaser attitude and position drift.
    kinematic_form: str = field(default="absolute", metadata={"choices": ("absolute", "relative", "gauss_markov")})
    kinematic_sigma_m: float = field(default=0.01, metadata=pos("m"))  # per keyframe
    # "gauss_markov": the tie error is a first-order Gauss-Markov process (stationary sigma
    # kinematic_sigma_m) whose correlation decays with the view change (scan-to-map errors persist while the
    # same part of the map is in view): a = exp(-view turn / this angle) between consecutive ToF keyframes,
    # default the HazCam's horizontal field of view. Not the default: measured on bench records (default
    # seed) it lowered the Chaser velocity median 3.61 -> 3.30 (case study), 3.46 -> 3.35 mm/s (inspection)
    # but raised the inspection position error 1.66 -> 2.25 cm (over the 2 cm bar); with the early t_GT
    # prior below, seeds 0/1/2: 3.12/3.17, 4.40/4.72, 4.59/4.45 against 3.42/3.94, 4.47/4.75, 4.61/4.44 mm/s.
    tie_correlation_angle_deg: float = field(default=62.0, metadata=pos("deg"))
    # the Target rate (Eq. 20) of each keyframe's output is taken over this many ToF keyframes
    # (1 = the paper's consecutive poses); the rate is that of the window's midpoint
    rate_window_keyframes: int = field(default=4, metadata=within(1, None, "keyframes"))
    # the Chaser rate from the bias-corrected gyro mean over this window before the keyframe
    # (0 = Eq. 19 from consecutive poses, which lags by half a keyframe period while the Chaser turns)
    chaser_rate_gyro_window_s: float = field(default=0.2, metadata=nonneg("s"))
    # > 0: from this long after the first ToF keyframe until the principal axes are found, a provisional
    # polhode answer checked by the known geometry (SlamConfig.use_known_geometry) gives only a prior on
    # t_GT, every `geometry_t_GT_early_every` keyframes. 0 = off (t_GT from Eq. 18 alone until the axes).
    # Before the axes Eq. 18 leaves t_GT 6-9 cm off (the graph's own sigma 3-7 cm: over a part turn of the
    # Target the CoM offset trades against the accelerometer bias), the implied Chaser circles and its
    # velocity error is ~6-7 mm/s. Measured with 30 s (bench records, seeds 0/1/2 x case study/inspection;
    # geometry-confirmed answers from 37-45 s): velocity before the axes 6.8/6.9, 5.2/5.4, 6.2/5.5 ->
    # 4.0/4.1, 4.4/4.8, 5.8/4.7 mm/s; Chaser position relative to the Target CoM 6.5/6.8, 2.7/5.2, 5.0/5.0 ->
    # 1.9/2.3, 1.4/2.1, 2.3/2.3 cm; but on the default seed's inspection run the velocity median rose
    # 3.46 -> 3.94 mm/s, the W position 1.66 -> 2.05 cm and the Target rate 0.19 -> 0.29 deg/s: it was off.
    # With the model ties (SlamConfig.geometry_model_tie) an early answer also seeds them, and 30 s is the
    # default: on the same six records (seeds 0/1/2 x case study/inspection) the Chaser velocity went
    # 3.69/3.31, 5.10/5.17, 4.85/4.52 (neither) -> 2.78/2.84, 3.82/3.99, 3.41/3.52 (model ties from the axes
    # at 65 s) -> 2.47/2.56, 3.34/3.24, 3.09/3.06 mm/s (from the first confirmed early answer, 31-50 s), the
    # position 1.06/1.32, 1.99/2.44, 2.59/2.50 -> 0.69/0.81, 0.60/0.84, 1.05/0.71 cm.
    geometry_t_GT_early_s: float = field(default=30.0, metadata=nonneg("s"))
    geometry_t_GT_early_every: int = field(default=5, metadata=within(1, None, "keyframes"))
    geometry_t_GT_early_min_samples: int = field(default=10, metadata=within(10, None, ""))
    isam_relinearize_threshold: float = field(default=0.01, metadata=pos(""))
    robust_tof: bool = True  # Huber on ToF odometry and loop closures


@dataclass
class PolhodeConfig:
    """Principal axes by polhode analysis."""

    min_samples: int = field(default=40, metadata=within(10, None, ""))
    min_observation_s: float = field(default=60.0, metadata=nonneg("s"))
    max_residual: float = field(default=0.2, metadata=pos(""))  # relative conic-fit residual accepted
    rate_baseline: int = field(default=10, metadata=within(1, None, "keyframes"))  # Eq. 20 over this many


@dataclass
class DegradedKeyframeConfig:
    """A degraded keyframe: what the slam task runs after a keyframe overran its budget (the task's
    degrade policy, flight/config.py TasksConfig). Fewer points and less work, same estimator: the
    scan-to-map ICP on a thinner source with fewer iterations, no loop-closure attempt, one iSAM2
    update instead of two that relinearizes only the last `relinearize_last` keyframes' states (not
    the older ones nor the Target's CoM variables, whose relinearization re-eliminates most of the
    graph: its cost grew with the run), the model tie on fewer points, and only every
    `map_insert_every`-th degraded keyframe inserted into the Target map (the insertion rebuilds
    the map's k-d tree)."""

    map_icp_voxel_m: float = field(default=0.03, metadata=pos("m"))  # nominal: registration.map_icp_voxel_m
    icp_max_iters: int = field(default=15, metadata=within(1, None, ""))
    loop_closures: bool = False
    map_insert_every: int = field(default=2, metadata=within(1, None, "keyframes"))
    second_update: bool = False  # the nominal keyframe's second (relinearizing) iSAM2 update
    # the update relinearizes only the states of the last this many keyframes (graph.add_keyframe; -1: all)
    relinearize_last: int = field(default=10, metadata=within(-1, None, "keyframes"))
    model_points: int = field(default=200, metadata=within(20, None, ""))


@dataclass
class LocalizationAidConfig:
    """Astrobee's map-based localization as factors on SLAM's Chaser chain (nav_source "slam").

    Each keyframe takes the localization pose nearest its time (within `max_dt_s`, moved to the
    keyframe's time by the predicted velocity). Its error is white noise plus a bias that drifts as
    a first-order Gauss-Markov process per axis: the bias is a state L(k) of each aided keyframe,
    tied to the previous one by L(k) - a L(k-1), a = exp(-dt / bias_tau_s). Counted as independent
    1 Hz samples the bias would be averaged away and the graph would trust the map over the Target.
    The values are the sensor's declared characteristics (flight's copy of the data sheet)."""

    enabled: bool = True
    white_pos_sigma_m: float = field(default=0.005, metadata=pos("m"))
    white_att_sigma_rad: float = field(default=0.002, metadata=pos("rad"))
    bias_pos_sigma_m: float = field(default=0.01, metadata=pos("m"))  # stationary, per axis
    bias_att_sigma_rad: float = field(default=0.005, metadata=pos("rad"))
    bias_tau_s: float = field(default=60.0, metadata=pos("s"))
    # the 2 Hz poses at or before the keyframe's cloud: up to 0.5 s and a tick old (at 0.3 s, 278 of 588 keyframes
    # were aided, case study); moved by the velocity, a 3 mm/s error costs 1.5 mm
    max_dt_s: float = field(default=0.6, metadata=pos("s"))
    # the Chaser is valid while an aided keyframe is this recent, whatever the ToF
    valid_for_s: float = field(default=5.0, metadata=pos("s"))


@dataclass
class SlamConfig:
    hazcam: HazCamConfig = field(default_factory=HazCamConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    polhode: PolhodeConfig = field(default_factory=PolhodeConfig)
    localization: LocalizationAidConfig = field(default_factory=LocalizationAidConfig)
    lost_after_s: float = field(default=5.0, metadata=pos("s"))  # no accepted ToF this long: lost
    # polhode analysis in a worker thread, applied this many keyframes later (0 = in the keyframe).
    # Off by default: measured on plant data, two replays of the same inputs with 2 gave slightly
    # different estimates (Target attitude medians 3.7 vs 2.7 deg; the cause, presumably thread
    # scheduling inside the native libraries, is not found), while 0 replays bit for bit.
    polhode_join_keyframes: int = field(default=0, metadata=within(0, None, "keyframes"))
    # Known Target geometry (geometry_check.py, a declared departure from the paper): resolves the
    # 180 deg sign ambiguity of R_GP and gives a prior on t_GT. It and J_T (T is defined by it) come
    # from the a-priori Target model (flight/target_model.py) the estimator is given.
    use_known_geometry: bool = True
    geometry_t_GT_prior: bool = True
    # a re-fit replaces the t_GT prior only when its t_GT moved by more than this (Mahalanobis distance^2 under
    # its own covariance; 2.37: the median of chi^2 with 3 dof): a new prior costs a near-full re-elimination
    geometry_t_GT_prior_min_chi2: float = field(default=2.37, metadata=nonneg(""))
    geometry_clip_m: float = field(default=0.05, metadata=pos("m"))  # point-to-surface truncation
    # a new polhode result whose surface cost exceeds this multiple of the axes in use is rejected,
    # and so is one whose best sign variant leaves the map this far from the surface (truncated
    # mean distance; a map on the right axes sits at ~0.01 m, wrong axes at 0.03-0.04 m, plant data)
    geometry_reject_ratio: float = field(default=1.05, metadata=within(1.0, None, ""))
    geometry_accept_cost_m: float = field(default=0.02, metadata=pos("m"))
    # a re-fit changes the labelling in use (a 180 deg turn of the axes) only if the other sign
    # variant's surface cost is this much lower (relative). The turn about T x is nearly a symmetry
    # of the bus: on campaign records (cases 0, 9) the turned labelling cost 0.89-1.29 times the one
    # in use at each re-fit (26 re-fits), lower in 17, while the one in use was right (filter
    # within 1.5 deg of truth); each switch resets the tumble filter and its innovation statistics
    geometry_relabel_margin: float = field(default=0.3, metadata=within(0.0, 1.0, ""))
    # > 0 searches the turn of R_GP about the minor principal axis within +- this, by the known
    # geometry: for a near-symmetric body (Envisat: J2, J3 3 % apart) the polhode and momentum
    # conservation leave that one angle weakly determined (measured on plant data: 4-15 deg off at
    # the first answers), and it dominates the Target attitude and rate errors in T. This makes the
    # geometry an estimator of that one angle (declared; the minor axis itself and the other two
    # angles stay the polhode's). 0 = off (the paper's path).
    geometry_refine_minor_turn_deg: float = field(default=20.0, metadata=nonneg("deg"))
    # The whole turn about a first answer's minor axis (and that axis's sign), searched by the known geometry
    # (geometry_check.search_minor_axis_turn). For a Target nearly symmetric about its minor axis (Envisat: J_yy,
    # J_zz 3 % apart) the polhode holds the minor axis but may leave the other two anywhere about it. Replayed
    # on the campaign sessions of cases 0-3 (a348a66) and 16 (bf9580e), 40 fits in the first 130 s: the polhode's
    # axes were more than 5 deg off in 33 (up to 88). In the 35 fits where the searched turn fitted below 0.014 m,
    # its axes were 2.7 deg off (median; at most 6.2), the polhode's 10.6 (median; at most 88). Case 16's first
    # answer, accepted at 0.0184 m, was 88 deg off; the searched turn fitted at 0.0097 m, 2.2 deg off.
    # "off": the polhode's answer (and its sign variants) as it is; "rejected": searched only when no sign
    # variant fits (geometry_accept_cost_m); "first": every answer while no axes are in use takes the searched
    # turn when it fits. Re-fits never turn: they are checked against the axes in use. Off by default: with
    # "rejected" at bf9580e case 16 mated (1.61 cm) but cases 3 and 9 failed (5.23 cm / 11.8 mm/s, 13.4 cm;
    # both in the labelling turned about T x that the estimation task's labelling test now undoes); with
    # "first" at 7bb678e case 16 mated (1.50 cm) but case 9 failed (10.8 cm, a close pose re-acquired near the
    # plan's end) and case 18 touched the Target (26 cm); at 63c30b6, on for re-fits too, case 9's re-fits
    # turned by 9-19 deg before a 9.4 cm hold. The case study sets "rejected" (scenarios/case_study.yaml): at
    # 2d0fd87, re-run on the 9 campaign cases with a rejected first answer, case 16 mated (2.0 cm, off: never),
    # cases 1, 7, 10, 11 ran identically (no fitting turn), 3, 9, 15 moved 2.12 -> 2.38, 3.58 -> 2.06,
    # 1.97 -> 3.70 cm, all mated, and 18 failed as before (26.95 cm, identically); the labelling test about
    # T x now undoes the bf9580e failures.
    geometry_turn_search: str = field(default="off", metadata={"choices": ("off", "rejected", "first")})
    # Once the model ties have a seed (the map search below, or the geometry fit of a polhode answer), each
    # keyframe's cloud is registered to the known geometry itself (geometry_check.register_to_model, seeded by
    # the keyframe's G pose and the Target's pose in G) and the Target CoM it places in C ties the Chaser to
    # P_WT directly: a tie that does not drift
    # with the G chain (docs/results/slam_bench.md: the G chain's drift against the body is what limits the
    # Chaser velocity). A declared departure, like the rest of the known-geometry use. The fit's covariance is
    # inflated by registration.icp_cov_inflation and the model's own accuracy `geometry_model_sigma_m` (1 sigma
    # per axis, an assumption about the geometry file, not measured against the plant) is added. The plant
    # renders the same geometry file, so on the bench the model is exact: there the fit places the CoM in H
    # to ~1 mm (plant records, from seeds 1 deg / 1 cm off); a real Target's model would be worse.
    geometry_model_tie: bool = True
    geometry_model_sigma_m: float = field(default=0.005, metadata=pos("m"))
    geometry_model_points: int = field(default=400, metadata=within(20, None, ""))  # of the keyframe's ICP points
    geometry_model_iters: int = field(default=5, metadata=within(1, None, ""))
    # From this long after the first ToF keyframe (0 = off), until the model ties have a seed, every
    # `geometry_acquire_every` keyframes: the Target's pose in G by a search of the map against the known
    # geometry alone (geometry_check.search_pose), before any principal axes. Taken as the seed (and a t_GT
    # prior) when its surface cost is under geometry_accept_cost_m and no other pose, turned by more than
    # 20 deg, fits within `geometry_acquire_ambiguity` (relative cost) with its CoM farther than
    # geometry_model_gate_m (the tie needs only the CoM: the bus's near symmetry about T x leaves it in place).
    # Candidates that put the body in front of the newest keyframe's view are discarded first
    # (geometry_check.free_space_violation; campaign case 3 at 728c22c took the pose mirrored through the seen
    # surface without it).
    # Measured on the six bench records at 10 s: rotation 0.2-1.2 deg, CoM 1.6-3.5 mm off, 0.6 s per search.
    geometry_acquire_s: float = field(default=5.0, metadata=nonneg("s"))
    geometry_acquire_every: int = field(default=5, metadata=within(1, None, "keyframes"))
    geometry_acquire_ambiguity: float = field(default=0.1, metadata=within(0.0, 1.0, ""))
    # a fit farther than this from its seed is not used (a wrong convergence or a changed labelling), counted
    geometry_model_gate_m: float = field(default=0.05, metadata=pos("m"))
    geometry_model_gate_deg: float = field(default=10.0, metadata=pos("deg"))
    geometry_model_max_rejects: int = field(default=3, metadata=within(1, None, "keyframes"))  # in a row: re-seed
    # What a degraded keyframe leaves out (the slam task's degrade policy; nominal keyframes are unchanged).
    degraded: DegradedKeyframeConfig = field(default_factory=DegradedKeyframeConfig)
