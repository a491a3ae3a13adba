"""The Slam component end to end on ray-cast HazCam clouds and a synthetic IMU, plus bad input."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.estimation.config import ImuConfig, PolhodeConfig, SlamConfig
from flight.estimation.slam import LOST, VALID, Slam
from flight.target_model import UNKNOWN_TARGET, TargetModel, TargetModelConfig, load_target_model
from tests.flight.slam_fixtures import IMU_RATE_HZ, Scenario, TargetCamera


def _known(sc: Scenario):
    """The a-priori model these tests give: the scenario's inertia, the default geometry, the CoM prior
    near the W origin (0.3 m)."""
    return load_target_model(TargetModelConfig(J_T=tuple(sc.J_T.ravel()), p_WT_prior_m=(0.0, 0.0, 0.0)))


def _run(
    sc: Scenario,
    cfg: SlamConfig,
    clouds=True,
    drop_clouds_after_s=None,
    bad=False,
    cloud_every=62,
    every_tick=True,
    on_output=None,
    model=UNKNOWN_TARGET,
):
    a_C, w_C = sc.imu(seed=1)
    cam = TargetCamera(range_sigma_m=0.01, seed=2)
    slam = Slam(cfg, T_WC0=sc.T_WC(0), t0_ns=0, model=model)
    outs = []
    R_TG = None
    for i in range(len(sc.t_s)):
        t_ns = int(round(sc.t_s[i] * 1e9))
        slam.add_imu(t_ns, a_C[i], w_C[i])
        if bad and i == 100:
            assert not slam.add_imu(t_ns - 5_000_000, a_C[i], w_C[i])  # out of order
            assert not slam.add_imu(t_ns + 1, [np.nan, 0, 0], w_C[i])
            assert not slam.add_imu(t_ns + 2, [1.0, 2.0], w_C[i])
        if clouds and i % cloud_every == 0 and (drop_clouds_after_s is None or sc.t_s[i] < drop_clouds_after_s):
            R_TH, p_TH = sc.T_TH(i)
            slam.add_cloud(t_ns, cam.cloud(R_TH, p_TH))
        if bad and i == 310:
            slam.add_cloud(t_ns, np.full((171, 224, 3), np.nan, np.float32))
        out = slam.step(t_ns) if every_tick or t_ns >= slam.next_kf_ns else None
        if out is not None:
            if R_TG is None:  # G axes = H axes at the first keyframe's cloud
                R_TG = sc.T_TH(int(round(out.chaser.t_ns * 1e-9 * IMU_RATE_HZ)))[0]
            outs.append(out)
            if on_output is not None:
                on_output(slam, out)
    return slam, outs, R_TG


def _errors(sc, outs, R_TG):
    e = []
    for o in outs[1:]:
        j = int(round(o.chaser.t_ns * 1e-9 * IMU_RATE_HZ))
        ep = np.linalg.norm(o.chaser.p_WC - sc.p_WC[j])
        ea = np.degrees(Rotation.from_matrix(sc.R_WC[j].T @ Rotation.from_quat(o.chaser.q_WC).as_matrix()).magnitude())
        tg = o.target
        R_true = sc.R_WT(j) @ R_TG if tg.frame == "G" else sc.R_WT(j)
        et = np.degrees(Rotation.from_matrix(R_true.T @ Rotation.from_quat(tg.q_WT).as_matrix()).magnitude())
        e.append((ep, ea, et))
    return np.array(e)


def test_slam_tracks_chaser_and_target_for_20_s():
    sc = Scenario(duration_s=20.0)
    slam, outs, R_TG = _run(sc, SlamConfig())
    # 5 s of bias calibration at rest, then a keyframe per second from 4.96 s (that cloud) to 19 s
    assert len(outs) == 16 and slam.counters["tof_accepted"] == 16
    assert all(o.chaser.health == VALID for o in outs[1:])
    med = np.median(_errors(sc, outs, R_TG), axis=0)
    # Bounds: position from the ToF-tied chain (measured ~1.3 cm); Chaser attitude drifts with the
    # gyro bias (1.4e-3 rad/s here, not observable in 20 s while holding): ~0.08 deg/s * 10 s median;
    # Target attitude in G: ICP 0.25-0.4 deg rms per axis per pair (test_registration) random-walks.
    assert med[0] < 0.05, f"Chaser position {med[0]:.3f} m"
    assert med[1] < 1.5, f"Chaser attitude {med[1]:.2f} deg"
    assert med[2] < 4.0, f"Target attitude (G) {med[2]:.2f} deg"


def test_subframe_clouds_average_their_ties_into_the_keyframe():
    """registration.subframe_clouds: clouds at ~5 Hz, those between keyframes registered to the map and
    their Eq. 18 ties averaged with the keyframe's; the estimate stays as good as the 1 Hz one's bound."""
    from flight.estimation.config import RegistrationConfig

    sc = Scenario(duration_s=12.0)
    slam, outs, R_TG = _run(sc, SlamConfig(registration=RegistrationConfig(subframe_clouds=4)), cloud_every=12)
    n_kf = slam.counters["tof_accepted"]
    assert n_kf == len(outs) >= 7
    # every keyframe after the first two (map, odometry) has 4 clouds (0.19 s apart) before it
    assert slam.counters.get("subframe_ties", 0) >= 4 * (n_kf - 2) - 2, slam.counters
    assert slam.counters.get("subframe_failed", 0) <= 2, slam.counters
    med = np.median(_errors(sc, outs, R_TG), axis=0)
    assert med[0] < 0.05, f"Chaser position {med[0]:.3f} m"
    assert med[2] < 4.0, f"Target attitude (G) {med[2]:.2f} deg"


def test_bad_input_is_counted_and_never_raises():
    sc = Scenario(duration_s=8.0)
    slam, outs, _ = _run(sc, SlamConfig(imu=ImuConfig(rest_init_s=0.0)), bad=True)
    assert slam.counters["imu_rejected"] == 3
    assert slam.counters["clouds_rejected"] >= 1
    assert slam.counters["errors"] == 0
    assert any("cloud rejected" in ev for o in outs for ev in o.events)


def test_losing_the_target_turns_health_lost():
    sc = Scenario(duration_s=14.0)
    cfg = SlamConfig(lost_after_s=5.0, imu=ImuConfig(rest_init_s=0.0))
    _, outs, _ = _run(sc, cfg, drop_clouds_after_s=4.0)
    assert outs[2].target.health == VALID
    assert outs[-1].target.health == LOST and outs[-1].chaser.health == LOST


def test_imu_gap_is_bridged_and_counted():
    sc = Scenario(duration_s=5.0)
    a_C, w_C = sc.imu(seed=0)
    slam = Slam(SlamConfig(imu=ImuConfig(rest_init_s=0.0)), T_WC0=sc.T_WC(0))
    n_out = 0
    for i in range(len(sc.t_s)):
        if 100 <= i < 130:  # ~0.5 s without IMU
            continue
        t_ns = int(round(sc.t_s[i] * 1e9))
        slam.add_imu(t_ns, a_C[i], w_C[i])
        n_out += slam.step(t_ns) is not None
    assert (
        slam.counters["imu_gaps"] >= 1 and n_out == 5
    )  # keyframes at 0..4 s; the one due in the gap is late, not lost


@pytest.mark.slow
def test_principal_axes_snap_after_the_observation():
    # the paper's path (no known-geometry check): the polhode's answer is taken as it comes
    sc = Scenario(duration_s=80.0)
    cfg = SlamConfig(polhode=PolhodeConfig(min_observation_s=60.0), use_known_geometry=False)
    _, outs, _ = _run(sc, cfg, model=_known(sc))
    events = [ev for o in outs for ev in o.events]
    assert any("principal axes found" in ev for ev in events), events[-5:]
    assert outs[-1].target.frame == "T" and outs[-1].target.axes_found


@pytest.mark.slow
def test_known_geometry_holds_back_axes_it_cannot_confirm():
    """With the known-geometry check (default), the 20 s-of-tumble polhode answer of this short
    scenario leaves the map off the known surface under every sign variant (truncated mean
    distance ~3.5 cm vs ~1 cm for right axes): it is rejected with an event, the estimate stays
    in G; had it been taken, the Target attitude would be far off."""
    sc = Scenario(duration_s=80.0)
    cfg = SlamConfig(polhode=PolhodeConfig(min_observation_s=60.0))
    _, outs, _ = _run(sc, cfg, model=_known(sc))
    events = [ev for o in outs for ev in o.events]
    rejected = [ev for ev in events if "rejected by the known geometry" in ev]
    found = [ev for ev in events if "principal axes found" in ev]
    assert rejected and not found, events[-5:]
    assert outs[-1].target.frame == "G" and not outs[-1].target.axes_found


def test_euler_propagate_matches_the_tumble_model():
    from flight.estimation.slam import euler_propagate

    sc = Scenario(duration_s=4.0)
    i = int(round(3.0 * IMU_RATE_HZ))
    w = euler_propagate(sc.w_T[0], sc.J_T, sc.t_s[i])
    assert np.linalg.norm(w - sc.w_T[i]) < 1e-6 * np.linalg.norm(sc.w_T[0])
    assert np.linalg.norm(sc.w_T[i] - sc.w_T[0]) > 1e-3 * np.linalg.norm(sc.w_T[0])  # the rate did change


def _digest(outs) -> bytes:
    b = b""
    for o in outs:
        b += o.chaser.p_WC.tobytes() + o.chaser.v_WC.tobytes() + o.chaser.q_WC.tobytes()
        if o.target is not None:
            b += o.target.q_WT.tobytes() + o.target.w_T.tobytes() + o.target.frame.encode()
        b += repr(o.events).encode()
    return b


def test_map_update_waits_for_the_step_after_the_keyframe_and_changes_nothing():
    """The keyframe's cloud goes into the Target map at the next step between keyframes (off the
    keyframe's path), or first thing in the next keyframe when no step came between: the same
    estimates either way."""
    sc = Scenario(duration_s=12.0)
    cfg = SlamConfig(imu=ImuConfig(rest_init_s=2.0))
    a_C, w_C = sc.imu(seed=1)
    cam = TargetCamera(range_sigma_m=0.01, seed=2)
    slam = Slam(cfg, T_WC0=sc.T_WC(0), t0_ns=0)
    seen = []  # (map cells right after a keyframe, after the next step)
    after_kf = None
    for i in range(len(sc.t_s)):
        t_ns = int(round(sc.t_s[i] * 1e9))
        slam.add_imu(t_ns, a_C[i], w_C[i])
        if i % 62 == 0:
            slam.add_cloud(t_ns, cam.cloud(*sc.T_TH(i)))
        out = slam.step(t_ns)
        if after_kf is not None:
            seen.append((after_kf, len(slam.front.map.keys)))
            after_kf = None
        if out is not None and slam.counters["tof_accepted"] >= 2:
            after_kf = len(slam.front.map.keys)
    assert len(seen) >= 5
    assert all(n1 > n0 for n0, n1 in seen), seen  # each step after a keyframe added its cloud
    assert slam.counters["errors"] == 0
    _, every, _ = _run(sc, cfg)
    _, due_only, _ = _run(sc, cfg, every_tick=False)
    assert len(every) == len(due_only) >= 9
    assert _digest(every) == _digest(due_only)


def test_threaded_polhode_replays_bit_for_bit():
    """polhode_join_keyframes > 0 (the analysis in a worker thread, applied n keyframes later):
    two runs on the same inputs give identical outputs (it was not so with Open3D's ICP)."""
    sc = Scenario(duration_s=26.0)
    cfg = SlamConfig(
        polhode=PolhodeConfig(min_observation_s=12.0, min_samples=10),
        polhode_join_keyframes=2,
        imu=ImuConfig(rest_init_s=2.0),
    )
    runs = []
    for _ in range(2):
        slam, outs, _ = _run(sc, cfg, model=_known(sc))
        assert slam.counters["errors"] == 0
        assert any("principal axes" in ev or "polhode" in ev for o in outs for ev in o.events)
        runs.append(_digest(outs))
    assert runs[0] == runs[1]


def _imu_only_start(w_of_t, seed=0, duration_s=6.0):
    """Slam fed only a synthetic IMU (noise at the data-sheet densities, small constant biases):
    (first output, its events)."""
    imu = ImuConfig()
    rng = np.random.default_rng(seed)
    b_g, b_a = np.array([2e-5, -1e-5, 3e-5]), np.array([1e-4, 0.0, -1e-4])
    slam = Slam(SlamConfig(), T_WC0=np.eye(4), t0_ns=0)
    for i in range(int(duration_s * IMU_RATE_HZ) + 1):
        t = i / IMU_RATE_HZ
        w = w_of_t(t) + b_g + imu.gyro_noise_density * np.sqrt(IMU_RATE_HZ) * rng.standard_normal(3)
        a = b_a + imu.accel_noise_density * np.sqrt(IMU_RATE_HZ) * rng.standard_normal(3)
        t_ns = int(round(t * 1e9))
        slam.add_imu(t_ns, a, w)
        out = slam.step(t_ns)
        if out is not None:
            return t, out.events
    return None, []


def test_rest_calibration_only_when_the_imu_shows_rest():
    """At rest (noise only, 5 seeds): biases calibrated over 5 s, first keyframe then. Turning from
    t = 0 (a campaign start offset: the hold controller turns the Chaser at up to ~0.9 deg/s), the
    mean reading is not a bias: calibration skipped, first keyframe within ~1 s while T_WC0 holds."""
    for seed in range(5):
        t, ev = _imu_only_start(lambda t: np.zeros(3), seed)
        assert t is not None and t >= 5.0, (seed, t)
        assert any("IMU biases initialised at rest" in e for e in ev), ev
    turn = np.radians([0.0, 0.3, -0.6])  # [rad/s^2 * s] rate ramping up over the first second
    t, ev = _imu_only_start(lambda t: turn * min(t, 1.0), 0)
    assert t is not None and t < 1.6, t
    assert any("calibration skipped" in e for e in ev) and not any("initialised at rest" in e for e in ev), ev


def test_a_loop_closure_far_from_the_graphs_relative_pose_is_dropped():
    """A global match of the symmetric bus turned 180 deg (fitness alone accepts it) must not reach the graph;
    one that agrees with the graph to a few degrees does. The graph's poses are faked (this tests the gate)."""
    from flight.estimation.registration import FrameResult, LoopClosure, RegResult

    s = Slam(SlamConfig())
    poses = {}
    for k in range(3):  # camera poses in G: turning 10 deg per keyframe about z
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", 10.0 * k, degrees=True).as_matrix()
        T[:3, 3] = [0.1 * k, 0.0, 0.0]
        poses[k] = T
    s._T_GH = lambda k: poses[k]
    s._kf_of_tof = {0: 0, 1: 1, 2: 2, 3: 3}
    odom = np.linalg.inv(poses[2]) @ poses[2]  # the new frame (index 3) at the reference's pose
    true_rel = np.linalg.inv(poses[0]) @ poses[2] @ odom
    near = true_rel.copy()
    near[:3, :3] = near[:3, :3] @ Rotation.from_euler("x", 3.0, degrees=True).as_matrix()
    flipped = np.linalg.inv(poses[1]) @ poses[2] @ odom
    flipped[:3, :3] = flipped[:3, :3] @ Rotation.from_euler("x", 180.0, degrees=True).as_matrix()
    cov = np.eye(6) * 1e-4
    tof = FrameResult(True, index=3, ref_index=2, odom=RegResult(True, T=odom))
    tof.loops = [LoopClosure(0, RegResult(True, T=near, cov=cov)), LoopClosure(1, RegResult(True, T=flipped, cov=cov))]
    loops = s._consistent_loops(2, tof)
    assert [k for k, _, _ in loops] == [0]
    assert s.counters["loop_closures_rejected"] == 1
    assert any("loop closure dropped" in e for e in s._events)


def test_early_t_GT_prior_takes_only_geometry_confirmed_answers_and_never_the_axes():
    """Before the principal axes (GraphConfig.geometry_t_GT_early_s): a provisional polhode answer gives
    the graph a t_GT prior only when the known geometry confirms it, every `geometry_t_GT_early_every`
    keyframes, and the estimate stays in G. The analysis and the graph are faked (this tests the gate)."""
    from flight.estimation.config import GraphConfig
    from flight.estimation.geometry_check import GeometryFit
    from flight.estimation.graph import GraphEstimate

    cfg = SlamConfig(graph=GraphConfig(geometry_t_GT_early_s=30.0, geometry_t_GT_early_every=5))
    s = Slam(cfg, model=TargetModel(None, np.diag([3.0, 2.0, 1.0]), np.zeros(3), 0.3))
    s.geom = object()  # known geometry "loaded"
    priors, answers = [], []
    s.graph.set_t_GT_prior = lambda t, c: priors.append((np.asarray(t), np.asarray(c)))
    s._polhode_inputs = lambda: dict(pts=np.zeros((60, 3)))
    fit = GeometryFit(True, t_GT=np.array([0.01, -0.02, 0.1]), cov_t_GT=np.eye(3) * 1e-4, costs=np.full(4, 0.008))

    def compute(job, min_samples=None):
        answers.append(min_samples)
        ok = len(answers) >= 2  # the first answer is one the geometry rejects
        return dict(res=None, events=[], accept=ok, fit=fit if ok else None)

    s._polhode_compute = compute
    s._first_tof_ns = 0
    for k in range(60):
        s._maybe_polhode(GraphEstimate(k=k, t_ns=int(k * 1e9), T_WC=np.eye(4), v_WC=np.zeros(3), bias=np.zeros(6),
                                       cov_WC=np.eye(6), cov_v=np.eye(3)))  # fmt: skip
    assert answers == [cfg.graph.geometry_t_GT_early_min_samples] * 6  # at 30, 35, ..., 55 s; none from 60 s
    assert len(priors) == 5 and np.allclose(priors[0][0], fit.t_GT) and np.allclose(priors[0][1], fit.cov_t_GT)
    assert s.axes is None  # only the prior: the estimate stays in G
    assert sum("t_GT prior from the known geometry" in e for e in s._events) == 5


def _true_T_GT(sc: Scenario, slam: Slam) -> np.ndarray:
    """The Target's pose in G: G is H at the first ToF keyframe, its origin at that cloud's centroid."""
    f0 = slam.front.keyframes[min(slam.front.keyframes)]
    R_TH, p_TH = sc.T_TH(int(round(f0.t_ns * 1e-9 * IMU_RATE_HZ)))
    T_GH0, T_TH = np.eye(4), np.eye(4)
    T_GH0[:3, 3] = -f0.centroid_H
    T_TH[:3, :3], T_TH[:3, 3] = R_TH, p_TH
    return T_GH0 @ np.linalg.inv(T_TH)


def _with_model_seed(sc: Scenario, turn_deg: float, at_keyframe: int = 6):
    """Runs 20 s, giving the Slam a geometry fit (as the polhode's check would) at `at_keyframe`: the
    true pose of T in G, turned by `turn_deg` about T z."""
    from flight.estimation.geometry_check import GeometryFit

    def hook(slam, out):
        if slam.counters["keyframes"] == at_keyframe:
            T = _true_T_GT(sc, slam)
            R = T[:3, :3] @ Rotation.from_rotvec(np.radians(turn_deg) * np.array([0.0, 0.0, 1.0])).as_matrix()
            slam._seed_model_ties(GeometryFit(True, R_GT=R, t_GT=T[:3, 3]))

    cfg = SlamConfig(polhode=PolhodeConfig(min_observation_s=1000.0), geometry_acquire_s=0.0)
    return _run(sc, cfg, on_output=hook, model=_known(sc))


def test_model_ties_follow_a_geometry_seed_and_place_the_chaser_relative_to_the_target():
    """Seeded with the Target's pose in G, every later keyframe's cloud is registered to the known
    geometry and ties the Chaser to the Target CoM: the Chaser relative to the CoM is then held to
    a few mm, without the G chain's drift."""
    sc = Scenario(duration_s=20.0)
    slam, outs, _ = _with_model_seed(sc, 0.0)
    n_after = len(outs) - 6
    assert slam.counters.get("model_ties", 0) == n_after and not slam.counters.get("model_ties_rejected")
    e_rel = []
    for o in outs[8:]:
        j = int(round(o.chaser.t_ns * 1e-9 * IMU_RATE_HZ))
        e_rel.append(np.linalg.norm((o.chaser.p_WC - o.target.p_WT) - sc.p_WC[j]))  # true CoM at the W origin
    assert np.median(e_rel) < 0.006, e_rel


def test_a_model_fit_far_from_its_seed_is_refused_and_counted():
    """A seed turned by 30 deg about T z: each fit leaves it by more than the gate, is refused with an
    event and adds no tie; after three in a row the seed is dropped (here nothing gives a new one:
    neither the map search nor the polhode runs). The estimator carries on."""
    sc = Scenario(duration_s=20.0)
    slam, outs, _ = _with_model_seed(sc, 30.0)
    assert slam.counters.get("model_ties", 0) == 0
    assert slam.counters["model_ties_rejected"] == 3
    events = [ev for o in outs for ev in o.events]
    assert sum("model tie rejected" in ev for ev in events) == 3
    assert any("model ties lost after 3 rejections" in ev for ev in events)
    assert slam._model_seed_fit is None
    assert all(o.chaser.health == VALID for o in outs[1:])


def test_the_target_pose_is_acquired_from_the_map_and_the_known_geometry_alone():
    """No principal axes (polhode never runs here): 5 s after the first ToF keyframe the map is
    searched against the known geometry, the pose found seeds the model ties, and from then on the
    Chaser relative to the Target CoM is held to a few mm."""
    sc = Scenario(duration_s=20.0)
    cfg = SlamConfig(polhode=PolhodeConfig(min_observation_s=1000.0))
    slam, outs, _ = _run(sc, cfg, model=_known(sc))
    events = [ev for o in outs for ev in o.events]
    assert any("Target pose acquired from the known geometry" in ev for ev in events), events
    assert slam.axes is None and slam.counters.get("model_ties", 0) >= 8
    T_true = _true_T_GT(sc, slam)
    assert np.linalg.norm(slam._model_seed_fit.t_GT - T_true[:3, 3]) < 0.01
    e_rel = [
        np.linalg.norm((o.chaser.p_WC - o.target.p_WT) - sc.p_WC[int(round(o.chaser.t_ns * 1e-9 * IMU_RATE_HZ))])
        for o in outs[-6:]
    ]
    assert np.median(e_rel) < 0.006, e_rel
