"""The flight executive in closed loop with the plant's truth model, in one process (no bus).

The plant (sim_plant.Plant, the independent truth) is stepped here exactly as the plant
process would, with the executive's tick protocol: sensors published at t_k are handed to
flight, flight ticks, its PMC command is applied over [t_k, t_k+1]. Over Zenoh, the same is
tested in tests/integration/test_flight_plant.py.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from flight.config import flight_config_from_scenario
from flight.executive.coordinator import Ev, Mode, State
from flight.executive.executive import FlightExecutive
from interfaces.config import build
from interfaces.timebase import LLP_TICK_NS
from sim_plant.config import PlantConfig
from sim_plant.plant import Plant
from sim_plant.propulsion import PmcCommand

LLP_TASKS = ("nav", "ctl", "tracker")


def closed_loop(duration_s: float, timing: dict, flight: dict | None = None, *, seed: int = 1,
                hook=None, feed_sensors=lambda t: True, plant: dict | None = None):  # fmt: skip
    """Run plant + executive; returns (executive, hold errors [m], command digest, events)."""
    plant = Plant(build(PlantConfig, {"hazcam": {"enabled": False}, "seed": seed, **(plant or {})}, "plant"))
    ex = FlightExecutive(flight_config_from_scenario({"timing": timing, "flight": flight or {}}))
    out = plant.output()
    h = hashlib.sha256()
    errs, events = [], []
    wall = 0
    for k in range(int(round(duration_s * 1e9 / LLP_TICK_NS))):
        t = k * LLP_TICK_NS
        wall += LLP_TICK_NS
        if feed_sensors(t):
            if out.imu is not None:
                ex.add_imu(out.imu.t_ns, out.imu.accel_C, out.imu.gyro_C)
            if out.localization is not None:
                loc = out.localization
                ex.add_pose(loc.t_ns, loc.p_WC, loc.q_WC, loc.sigma_p_m, loc.sigma_theta_rad)
        ex.plant_heartbeat(t, wall)
        if hook is not None:
            hook(ex, t)
        res = ex.tick(t, wall)
        events += res.events
        cmd = None
        if res.command is not None:
            cmd = PmcCommand(t, res.command.impeller_rpm, res.command.openings)
            h.update(np.int64(t).tobytes() + res.command.openings.tobytes())
        out = plant.step(t, cmd)
        if ex.p_hold_W is not None:
            errs.append(np.linalg.norm(out.truth.p_WC - ex.p_hold_W))
    return ex, np.array(errs), h.hexdigest(), events


def by_name(ex):
    return ex.timing_report().by_name()


def test_station_keeping_at_slowdown_10_has_no_llp_misses_and_holds():
    ex, errs, _, events = closed_loop(30.0, {"mode": "deterministic", "llp_slowdown": 10, "mlp_slowdown": 10})
    r = by_name(ex)
    for name in LLP_TASKS:
        assert r[name].deadline_misses == 0 and r[name].overruns == 0, name
        assert r[name].runs > 0
    assert r["ctl"].max_charged_ms == pytest.approx(4.0)  # 0.4 ms fixed cost x 10
    assert errs.size > 1500 and errs.max() < 0.05
    assert ex.coord.state == State.IDLE and ex.monitor.healthy
    assert any(e.code == "HOLD_POINT" for e in events)


def test_deterministic_mode_gives_identical_commands_twice():
    cfg = {"mode": "deterministic", "llp_slowdown": 10, "mlp_slowdown": 10}
    _, _, d1, _ = closed_loop(10.0, cfg)
    _, _, d2, _ = closed_loop(10.0, cfg)
    assert d1 == d2
    _, _, d3, _ = closed_loop(10.0, cfg, seed=2)  # the digest does depend on the inputs
    assert d3 != d1


def test_overrun_slowdown_counts_misses_policies_act_and_the_chaser_holds():
    # x30: ctl 12 ms > 8 ms budget and with nav (4.5 ms) past the 16 ms tick; tracker 216 ms.
    ex, errs, _, events = closed_loop(30.0, {"mode": "deterministic", "llp_slowdown": 30, "mlp_slowdown": 30})
    r = by_name(ex)
    assert r["ctl"].deadline_misses > 0 and r["ctl"].overruns > 0
    assert r["ctl"].skipped > 0  # skip_next acted
    assert r["tracker"].overruns > 0 and r["tracker"].degraded_runs > 0  # degrade acted
    assert errs.max() < 0.05
    codes = {e.code for e in events}
    assert {"OVERRUN", "DEADLINE_MISS", "SKIPPED"} <= codes


def test_stale_navigation_trips_safe_hold_and_inhibits_force():
    # sensors stop at 12 s: nav goes stale -> SAFE_HOLD with a reason; no force is asked for
    ex, _, _, events = closed_loop(14.0, {"mode": "deterministic"}, feed_sensors=lambda t: t < 12_000_000_000)
    assert ex.coord.state == State.SAFE_HOLD
    assert "nav_stale" in ex.coord.fault
    trip = [e for e in events if e.code == "TRIP_NAV_STALE"]
    assert trip and 12.4e9 < trip[0].t_ns < 12.8e9
    ctl = ex.sched.output("ctl")
    assert np.all(ctl.setpoint.openings == 0.0)


def test_task_exception_is_contained_and_the_watchdog_fails_silent():
    def hook(ex, t):
        if t == 8_000_000_000:

            def broken(t_ns):
                raise RuntimeError("coordinator crashed")

            ex.sched._tasks["coordinator"].spec.fn = broken  # a fault in the MLP supervisor

    ex, _, _, events = closed_loop(10.0, {"mode": "deterministic"}, hook=hook)
    r = by_name(ex)
    assert r["coordinator"].exceptions > 0
    assert any(e.code == "EXCEPTION" and "coordinator crashed" in e.reason for e in events)
    assert any(e.code == "WATCHDOG_EXPIRED" for e in events)
    assert ex.watchdog.expired
    assert ex.tick(10_000_000_000, 10_000_000_000).command is None  # fail silent: no command


def test_mission_commands_and_injected_events_drive_the_coordinator():
    seen = []

    def hook(ex, t):
        if t == 2_000_000_000:
            ex.mission_command("start", "test")
        if t == 4_000_000_000:
            ex.inject_event(Ev.CHARACTERIZED, "axes found (injected)")
        if t == 4_992_000_000:  # (a multiple of the 16 ms tick)
            ex.inject_event(Ev.PLAN_READY, "plan 1 (injected)")
        seen.append(ex.coord.state)

    flight = {"coordinator": {"observe_s": 1.0}}
    ex, errs, _, events = closed_loop(6.0, {"mode": "deterministic"}, flight, hook=hook)
    assert ex.coord.state == State.BOUND
    path = [e.code for e in events if e.component == "coordinator"]
    assert path == ["OBSERVE", "CHARACTERIZE", "PLAN", "BOUND"]
    assert ex.coord.mode() == Mode.HOLD_STANDOFF
    assert errs.max() < 0.05


def test_abort_retreats_to_the_abort_distance():
    def hook(ex, t):
        if t == 992_000_000:
            ex.mission_command("abort", "test")

    flight = {"coordinator": {"abort_retreat_m": 1.7}}
    ex, _, _, _ = closed_loop(40.0, {"mode": "deterministic"}, flight, hook=hook)
    assert ex.coord.state == State.ABORT
    nav = ex.sched.output("nav")
    d = np.linalg.norm(nav.p_WC - np.asarray(ex.cfg.target.p_WT_prior_m))
    assert d == pytest.approx(1.7, abs=0.05)


def test_safe_hold_inside_the_keepout_radius_backs_off_instead_of_holding_still():
    """The Chaser starts 0.9 m from the Target (keep-out radius 1.0 m): the keepout trip puts it in
    SAFE_HOLD, which there retreats to the abort distance (1.5 m) rather than holding beside it."""
    ex, _, _, _ = closed_loop(60.0, {"mode": "deterministic"}, plant={"chaser": {"p_WC0_m": [0.0, 0.15, 0.0]}})
    assert ex.coord.state == State.SAFE_HOLD
    nav = ex.sched.output("nav")
    d = np.linalg.norm(nav.p_WC - np.asarray(ex.cfg.target.p_WT_prior_m))
    assert d == pytest.approx(ex.cfg.coordinator.abort_retreat_m, abs=0.1)


@pytest.mark.parametrize("mode", ["deterministic", "measured"])
def test_injected_300ms_ctl_stall_warns_then_safe_holds_watchdog_not_serviced(mode):
    """Issue 9, scenario 9 (executive level, default safety thresholds): `flight.faults` stalls
    one ctl run by 300 ms of LLP time at 3 s; the monitor warns, trips SAFE_HOLD, and the
    watchdog is not kicked while the trip lasts; afterwards it is, and the Chaser holds."""
    kicks = []

    def hook(ex, t):  # the state the previous tick left
        kicks.append((ex._t_ns, ex.watchdog.last_kick_ns, "loop_stall" in ex.monitor.active))

    flight = {"faults": {"stall_task": "ctl", "stall_at_s": 3.0, "stall_s": 0.3}}
    ex, errs, _, events = closed_loop(6.0, {"mode": mode}, flight, hook=hook)
    ev = [e for e in events if e.code in ("STALL_INJECTED", "TRIP_LOOP_STALL", "SAFE_HOLD", "TRIP_CLEARED")]
    codes = [(e.code, e.severity) for e in ev]
    assert codes[:4] == [("STALL_INJECTED", "warning"), ("TRIP_LOOP_STALL", "warning"), ("TRIP_LOOP_STALL", "error"),
                         ("SAFE_HOLD", "error")], codes  # fmt: skip
    t_stall, t_warn, t_fatal = (e.t_ns for e in ev[:3])
    assert 3e9 <= t_stall < 3e9 + LLP_TICK_NS  # the first ctl release at or after 3 s
    assert 0.1e9 < t_warn - t_stall <= 0.1e9 + 2 * LLP_TICK_NS
    assert 0.25e9 < t_fatal - t_stall <= 0.25e9 + 2 * LLP_TICK_NS
    assert ev[3].t_ns == t_fatal and "loop_stall" in ev[3].reason
    cleared = next(e for e in ev[4:] if e.code == "TRIP_CLEARED")
    assert t_fatal < cleared.t_ns <= t_stall + 0.4e9
    in_trip = [(t, k) for t, k, stalled in kicks if stalled]
    assert in_trip and all(k < t_fatal for _, k in in_trip)  # not serviced while the trip is active
    assert kicks[-1][1] == kicks[-1][0]  # serviced again once healthy
    assert ex.coord.state == State.SAFE_HOLD and ex.monitor.healthy  # holding until ground says RESUME
    assert by_name(ex)["ctl"].max_charged_ms >= 300.0  # the stall is in the timing report
    assert errs.max() < 0.05


def test_scheduler_excludes_garbage_collection_from_charged_time():
    import gc

    from flight.executive.scheduler import LLP, Scheduler, TaskSpec

    def with_gc(t):
        junk = [[i] for i in range(20000)]
        for a, b in zip(junk, junk[1:], strict=False):
            a.append(b)  # reference cycles
        del junk
        gc.collect()
        return 1

    s = Scheduler([TaskSpec("x", LLP, LLP_TICK_NS, 8_000_000, "skip_next", with_gc)], llp_slowdown=1)
    s.tick(0)
    r = s.report().by_name()["x"]
    assert r.gc_excluded_ms > 0.0


def test_failing_tracker_plugin_falls_back_to_the_pd_law():
    def hook(ex, t):
        if t == 0:

            def mpc(t_ns, nav, mode, p_ref):
                raise ValueError("QP infeasible")

            ex.tracker_fn = mpc  # a tube MPC that always fails

    ex, errs, _, events = closed_loop(20.0, {"mode": "deterministic"}, hook=hook)
    r = by_name(ex)["tracker"]
    assert r.exceptions > 0 and r.degraded_runs > 0
    assert r.exceptions + r.degraded_runs >= r.runs  # every release either failed over or ran degraded
    assert any(e.code == "EXCEPTION" and "QP infeasible" in e.reason for e in events)
    assert errs.max() < 0.05 and ex.coord.state == State.IDLE


def test_tube_mpc_station_keeping_option():
    ex, errs, _, _ = closed_loop(20.0, {"mode": "deterministic"}, {"tracker": "tube_mpc"})
    assert ex.mpc.counters["ok"] > 0 and ex.mpc.counters["safe_hold"] == 0
    r = by_name(ex)["tracker"]
    assert r.exceptions == 0 and r.deadline_misses == 0
    assert errs.max() < 0.05


def test_every_coordinator_state_has_a_wire_value():
    from flight.process import mission_state_msg
    from interfaces import msgs

    values = {mission_state_msg(s) for s in State}
    assert len(values) == len(State) and msgs.MissionState.MISSION_UNKNOWN not in values


def test_flight_main_rejects_bad_config_naming_the_field(capsys):
    from flight.main import main

    assert main(["--set", "timing.llp_slowdown=-1"]) == 2
    assert "timing.llp_slowdown" in capsys.readouterr().err
    assert main(["--set", "flight.tracker=lqr"]) == 2
    assert "flight.tracker" in capsys.readouterr().err


def pipeline_loop(duration_s: float, *, realtime: bool = False, workers=None, pace_s: float = 0.0,
                  mlp_process: bool = False):  # fmt: skip
    """The pipeline (SLAM on HazCam clouds) in closed loop with the plant, case_study_short's flight
    and timing sections (deterministic costs); START at 0.5 s; `pace_s`: host seconds per tick (a
    realtime loop). Returns (executive, digest of the commands, events and pipeline outputs, events,
    host seconds of each executive tick)."""
    import time

    from flight.executive.scheduler import MLP, ProcessHost
    from interfaces.scenario import load_scenario
    from sim_plant.config import load_plant_config

    raw = dict(load_scenario("scenarios/case_study_short.yaml").raw)
    # the scenario charges measured host time on two MLP cores; these closed loops compare runs byte for byte
    raw["timing"] = {**(raw.get("timing") or {}), "mode": "deterministic", "mlp_cores": 1}
    plant = Plant(load_plant_config({**(raw.get("plant") or {}), "seed": raw["seed"]}))
    ex = FlightExecutive(flight_config_from_scenario(raw), realtime=realtime, host_clock_s=time.perf_counter,
                         mlp_process=mlp_process)  # fmt: skip
    if workers is not None:  # offloaded, joined at release
        ex.sched._workers = {MLP: workers}
    if realtime and isinstance(ex.mlp_host, ProcessHost):
        # the host process started and built before the paced loop: spawning it imports the
        # pipeline (5-10 s at load 10), which is start-up, not what a realtime run is judged on
        ready = ex.mlp_host.start()
        assert ready.wait(120.0) and ready.ok, f"the MLP host process did not start: {ready.error}"
    out = plant.output()
    h = hashlib.sha256()
    events, tick_s = [], []
    wall0 = time.perf_counter()
    try:
        for k in range(int(round(duration_s * 1e9 / LLP_TICK_NS))):
            if pace_s:
                time.sleep(max(0.0, wall0 + k * pace_s - time.perf_counter()))
            t = k * LLP_TICK_NS
            if out.imu is not None:
                ex.add_imu(out.imu.t_ns, out.imu.accel_C, out.imu.gyro_C)
            if out.localization is not None:
                loc = out.localization
                ex.add_pose(loc.t_ns, loc.p_WC, loc.q_WC, loc.sigma_p_m, loc.sigma_theta_rad)
            if out.hazcam is not None:
                ex.add_cloud(out.hazcam.t_ns, out.hazcam.points_H)
            if k == 31:
                ex.mission_command("start", "test")
            ex.plant_heartbeat(t, t)
            w0 = time.perf_counter()
            res = ex.tick(t, t)
            tick_s.append(time.perf_counter() - w0)
            events += res.events
            for e in res.events:
                h.update(f"{e.t_ns} {e.code} {e.reason}".encode())
            for kind, _ in res.outputs:
                h.update(f"{t} {kind}".encode())
            cmd = None
            if res.command is not None:
                cmd = PmcCommand(t, res.command.impeller_rpm, res.command.openings)
                h.update(np.int64(t).tobytes() + res.command.openings.tobytes())
            out = plant.step(t, cmd)
    finally:
        ex.close()
    return ex, h.hexdigest(), events, np.array(tick_s)


def test_lockstep_pipeline_offloaded_and_joined_is_identical_to_inline():
    """The slam/planner task split (release, computation on a host thread, apply) changes nothing
    in lockstep: the same commands, events and outputs to the byte as all parts run inline.
    (A 140 s run through CHARACTERIZE into PLAN gave the same digest as before the split, too.)"""
    from flight.executive.scheduler import HostWorker

    ex1, d1, ev1, _ = pipeline_loop(7.0)
    w = HostWorker("test-mlp-host")
    try:
        ex2, d2, _, _ = pipeline_loop(7.0, workers=w)
    finally:
        w.close()
    assert d1 == d2
    slam = by_name(ex1)["slam"]
    assert slam.runs == 7 and slam.exceptions == 0 and ex1.sched.output("slam").source == "slam"
    assert any(e.code == "SLAM" for e in ev1) and ex1.coord.state == State.OBSERVE


def test_realtime_pipeline_computes_slam_on_the_mlp_host_process():
    """Realtime, paced at wall-clock rate: slam runs in the MLP host process, its estimates take
    effect, and no executive tick waits for a keyframe (inline, a keyframe tick takes its whole
    computation: 50-300 ms on this code)."""
    ex, _, events, tick_s = pipeline_loop(9.0, realtime=True, pace_s=LLP_TICK_NS / 1e9)
    slam, ctl = by_name(ex)["slam"], by_name(ex)["ctl"]
    assert slam.offloaded == 9 and slam.exceptions == 0
    assert ex.sched.output("slam") is not None and ex.sched.output("slam").source == "slam"
    assert ctl.runs == len(tick_s) and not [e for e in events if e.code == "EXCEPTION"]
    assert tick_s.max() < 0.25, f"an executive tick took {tick_s.max():.3f} s (the fatal loop stall)"


def test_lockstep_plant_silence_counts_from_flights_ack_not_from_the_tick():
    """A tick that kept flight busy for 0.35 s (e.g. joining the MLP host) followed by 0.1 s of plant
    latency is not a lost plant: the plant cannot tick before flight's ack (timeout 0.4 s)."""
    ex = FlightExecutive(flight_config_from_scenario({"flight": {}}))
    S = 1_000_000_000
    ex.tick(LLP_TICK_NS, 100 * S)  # tick arrives at host time 100 s
    ex.released_plant(100 * S + int(0.35 * S))  # acknowledged 0.35 s later
    assert not any("plant_lost" in e.reason for e in ex.check_alive(100 * S + int(0.45 * S)))
    assert any("plant_lost" in e.reason for e in ex.check_alive(100 * S + int(0.80 * S)))


def test_inbox_sensor_messages_wake_the_loop_only_while_it_waits_for_them():
    """Sensor data before the clock must not wake the loop waiting for the clock; during the lockstep
    data wait (`want_data`) it must, or the tick would sit out the IMU wait."""
    import threading
    import time

    from flight.process import _Inbox
    from interfaces import msgs

    class Counting(threading.Condition):
        notifies = 0

        def notify_all(self):
            Counting.notifies += 1
            super().notify_all()

    ib = _Inbox()
    ib.cv = Counting()
    imu = msgs.ImuSample(valid=True)
    imu.header.t_sample_ns = 16
    ib.on_imu(imu)
    ib.on_pose(msgs.LocalizationPose())
    assert Counting.notifies == 0 and ib.newest_imu_ns == 16
    ib.on_tick(msgs.ClockTick(tick=1, t_ns=16))
    assert Counting.notifies == 1

    later = msgs.ImuSample(valid=True)
    later.header.t_sample_ns = 32
    threading.Timer(0.2, ib.on_imu, (later,)).start()
    t0 = time.monotonic()
    with ib.cv:
        ib.want_data = True
        ok = ib.cv.wait_for(lambda: ib.newest_imu_ns >= 32, timeout=5.0)
        ib.want_data = False
    assert ok and time.monotonic() - t0 < 2.0
