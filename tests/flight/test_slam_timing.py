"""SLAM's timing knobs: the heavy analyses as the slam_analysis task, and the degraded keyframe."""

import numpy as np
from gtsam.symbol_shorthand import X

from flight.estimation import geometry_check
from flight.estimation.config import PolhodeConfig, SlamConfig
from flight.estimation.graph import K_PWT
from flight.estimation.slam import VALID, Slam
from interfaces.timebase import LLP_TICK_NS
from tests.flight.slam_fixtures import IMU_RATE_HZ, Scenario, TargetCamera
from tests.flight.test_slam import _known, _true_T_GT


def _drive(sc: Scenario, cfg: SlamConfig, task: bool, release_after: int = 2, degraded_from: int | None = None):
    """Steps a Slam at its keyframes as the slam task does, each preceded by `prepare_keyframe`. With
    `task`, the analyses a keyframe queues are computed right after it (`run_analysis`, as the task
    released at its effect) and released `release_after` keyframes later. Returns (slam, outputs,
    keyframe index at which each analysis seq was computed / released)."""
    a_C, w_C = sc.imu(seed=1)
    cam = TargetCamera(range_sigma_m=0.01, seed=2)
    slam = Slam(cfg, T_WC0=sc.T_WC(0), t0_ns=0, model=_known(sc))
    outs, pending, log = [], [], {"computed": {}, "released": {}}
    for i in range(len(sc.t_s)):
        t_ns = int(round(sc.t_s[i] * 1e9))
        slam.add_imu(t_ns, a_C[i], w_C[i])
        if i % 62 == 0:
            slam.add_cloud(t_ns, cam.cloud(*sc.T_TH(i)))
        if t_ns < slam.next_kf_ns:
            continue
        n = len(outs)
        due = [seq for seq, at in pending if at <= n]
        pending = [(seq, at) for seq, at in pending if at > n]
        for seq in due:
            log["released"][seq] = n
        slam.prepare_keyframe(degraded_from is not None and n >= degraded_from, tuple(due), task)
        out = slam.step(t_ns)
        if out is None:
            continue
        outs.append(out)
        while task and slam._aq().jobs:
            done = slam.run_analysis()
            log["computed"][done.seq] = n
            pending.append((done.seq, n + 1 + release_after))
    return slam, outs, log


def test_the_map_search_runs_as_the_analysis_task_and_applies_only_once_released(monkeypatch):
    """The keyframe that starts the map search only queues it; `run_analysis` computes it (the only
    call of the search) and its pose seeds the model ties at the first keyframe after its release,
    not before, as close to the truth as the search inside the keyframe."""
    calls = []
    search = geometry_check.search_pose

    def counted(*a, **kw):
        calls.append(in_analysis[0])
        return search(*a, **kw)

    in_analysis = [False]
    run_analysis = Slam.run_analysis

    def marked(self):
        in_analysis[0] = True
        try:
            return run_analysis(self)
        finally:
            in_analysis[0] = False

    monkeypatch.setattr(geometry_check, "search_pose", counted)
    monkeypatch.setattr(Slam, "run_analysis", marked)
    sc = Scenario(duration_s=20.0)
    cfg = SlamConfig(polhode=PolhodeConfig(min_observation_s=1000.0))
    slam, outs, log = _drive(sc, cfg, task=True, release_after=2)
    assert calls and all(calls), calls  # searched only inside the analysis task
    assert slam.counters["analysis_queued"] == len(log["computed"]) >= 1
    first = min(log["released"])
    at = next(k for k, o in enumerate(outs) if any("Target pose acquired" in e for e in o.events))
    assert at == log["released"][first]  # applied at the keyframe it was released to, not when computed
    assert log["computed"][first] < at
    assert slam._model_seed_fit is not None and slam.counters.get("model_ties", 0) >= 5
    assert np.linalg.norm(slam._model_seed_fit.t_GT - _true_T_GT(sc, slam)[:3, 3]) < 0.01
    _, outs_kf, _ = _drive(sc, cfg, task=False)  # the search inside the keyframe: acquired earlier
    at_kf = next(k for k, o in enumerate(outs_kf) if any("Target pose acquired" in e for e in o.events))
    assert at_kf < at


def test_a_graph_restart_drops_the_analyses_of_the_old_frame():
    slam = Slam(SlamConfig())
    applied = []
    slam._polhode_inputs = lambda: {"pts": None}
    slam._polhode_compute = lambda job, min_samples=None: {"res": None, "events": [], "accept": False, "fit": None}
    slam._apply_polhode = lambda out: applied.append(out)
    slam.prepare_keyframe(task=True)
    slam._queue_analysis("polhode", {})
    slam._queue_analysis("early", {"min_samples": 10, "obs_s": 30.0})
    done = slam.run_analysis()  # the polhode: computed in the old frame
    assert (done.seq, done.kind) == (1, "polhode")
    slam._drop_analyses()  # as `_reset_graph` does
    assert slam.run_analysis().kind == "early"  # queued in the old frame: not computed
    assert slam.run_analysis().kind == ""  # nothing left
    slam.prepare_keyframe(released=(1, 2), task=True)
    slam._apply_analyses()
    assert not applied
    assert sum("previous G frame dropped" in e for e in slam._events) == 2
    assert not slam._aq().inflight  # a new analysis of either kind may be queued


def test_degraded_keyframes_keep_tracking_with_fewer_map_insertions():
    """From the 6th keyframe on every keyframe is degraded: the estimator keeps its health and its
    Chaser estimate (within 3 cm here, as the nominal run), counts them, and inserts every second
    one into the Target map."""
    sc = Scenario(duration_s=16.0)
    cfg = SlamConfig(polhode=PolhodeConfig(min_observation_s=1000.0), geometry_acquire_s=0.0)
    runs = {}
    for name, deg in (("nominal", None), ("degraded", 5)):
        slam, outs, _ = _drive(sc, cfg, task=True, degraded_from=deg)
        err = [np.linalg.norm(o.chaser.p_WC - sc.p_WC[int(round(o.chaser.t_ns * 1e-9 * IMU_RATE_HZ))])
               for o in outs[1:]]  # fmt: skip
        runs[name] = (slam, outs, np.max(err))
    slam, outs, err = runs["degraded"]
    n_deg = len(outs) - 5
    assert slam.counters["degraded_keyframes"] == n_deg >= 6
    assert all(o.chaser.health == VALID for o in outs[1:]) and slam.counters["errors"] == 0
    assert err < 0.03 and runs["nominal"][2] < 0.03, (err, runs["nominal"][2])
    n_map = len(runs["nominal"][0].front.map.keys)
    assert len(slam.front.map.keys) < n_map  # fewer views inserted (every second degraded keyframe)
    assert slam.counters["tof_accepted"] == runs["nominal"][0].counters["tof_accepted"]


def test_a_windowed_update_freezes_the_older_states_and_the_target_com():
    sc = Scenario(duration_s=12.0)
    slam, outs, _ = _drive(sc, SlamConfig(polhode=PolhodeConfig(min_observation_s=1000.0)), task=True)
    g = slam.graph
    assert g.k >= 6
    frozen = set(g._frozen_keys(g.k - 3))
    assert X(0) in frozen and X(g.k - 4) in frozen and K_PWT in frozen
    assert X(g.k - 3) not in frozen and X(g.k) not in frozen


def test_the_executive_releases_an_analysis_at_the_keyframes_effect_and_hands_it_to_a_later_keyframe():
    """The executive's wiring with the pipeline's keyframe and the estimator faked (deterministic costs,
    two MLP cores): the keyframe at 0 s queues analysis 1; its output takes effect at 0.8 s (80 ms x 10),
    the slam_analysis task is released then: 300 ms x 10 of its own, plus 48 ms preempted by the 10 Hz
    coordinator (2 ms each) while the keyframes at 1, 2 and 3 s hold the other core (8 runs each), so it
    finishes at 3.848 s, takes effect at the next tick (3.856 s) and the keyframe released at 4 s is the
    first told to apply it."""
    from flight.config import flight_config_from_scenario
    from flight.estimation.slam import AnalysisDone
    from flight.executive.executive import FlightExecutive, TargetInfo
    from flight.executive.scheduler import Offload

    class FakeSlam:
        def __init__(self):
            self.prepared, self.queued, self.taken = [], 0, 0

        def prepare_keyframe(self, degraded, released, task):
            self.prepared.append((degraded, tuple(released), task))

        def run_analysis(self):
            self.taken += 1
            return AnalysisDone(self.taken, "polhode")

    class Out:
        def __init__(self, n):
            self.counters = {"analysis_queued": n}

    cfg = flight_config_from_scenario({"timing": {"mode": "deterministic", "slam_analysis": "task", "mlp_cores": 2,
                                                  "lockstep_mlp": "inline"},
                                       "flight": {"pipeline": {"enabled": True}}})  # fmt: skip
    ex = FlightExecutive(cfg)
    slam = ex.pipe.est.slam = FakeSlam()
    kf = []

    def task_slam(t_ns):
        def compute():
            kf.append(t_ns)
            return Out(1), None  # every keyframe reports the one job queued so far

        return Offload(compute, lambda r: TargetInfo(t_ns, np.zeros(3), np.zeros(3), True, "slam"))

    ex.pipe.task_slam = task_slam
    try:
        for k in range(int(4.5e9 / LLP_TICK_NS)):
            ex.tick(k * LLP_TICK_NS)
    finally:
        ex.close()
    assert kf == [0, 1_008_000_000, 2_000_000_000, 3_008_000_000, 4_000_000_000]
    assert [p[1] for p in slam.prepared] == [(), (), (), (), (1,)]
    assert all(p[2] and not p[0] for p in slam.prepared)
    a = ex.timing_report().by_name()["slam_analysis"]
    assert a.runs == 1 and a.releases == 1 and a.max_response_ms == 3048.0 and a.deadline_misses == 0
    assert ex.sched.output_time("slam_analysis") == 3_856_000_000
    assert slam.taken == 1  # not released again: nothing more queued
