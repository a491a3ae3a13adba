"""Fault scenarios of issue 9: real `rdv plant` / `rdv flight` / `rdv record` processes over
loopback Zenoh, killed, frozen or fed bad traffic; each checked against truth (`plant/truth`) or
against what a test-side subscriber saw, bounded in time.

The `Rig` starts the processes with `sys.executable -m interfaces.cli ...` (plant listening,
the others connecting), and watches everything from a test-side session ("ground"), stamping
each message with the host monotonic time it arrived. Flight runs with the placeholder
navigation (no pipeline, no HazCam) unless a scenario says otherwise; the LLP/MLP slowdown is
the scenario's (10). The slow scenarios are `@pytest.mark.slow` (run by `rdv bench faults`).
A scenario that needs flight behaviour which does not exist yet is a strict xfail naming it.
"""

from __future__ import annotations

import functools
import gc
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import types
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from interfaces.convert import np3
from interfaces.topics import topic

pytestmark = pytest.mark.integration

REPO_ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000
TICK_NS = 16_000_000  # [ns] LLP tick
# flight with the placeholder navigation, station keeping at its start point
FLIGHT = ["flight.pipeline.enabled=false"]
PLANT = ["plant.hazcam.enabled=false"]
SAFE_HOLD = msgs.MissionState.MISSION_SAFE_HOLD


@dataclass
class Seen:
    """What the test-side session saw, each with its host monotonic arrival time [s]."""

    truth: list[tuple[float, msgs.TruthState]] = field(default_factory=list)
    clock: list[tuple[float, msgs.ClockTick]] = field(default_factory=list)
    pmc_cmd: list[tuple[float, msgs.PmcCommand]] = field(default_factory=list)
    pmc_tel: list[tuple[float, msgs.PmcTelemetry]] = field(default_factory=list)
    plant_events: list[tuple[float, msgs.Event]] = field(default_factory=list)
    flight_events: list[tuple[float, msgs.Event]] = field(default_factory=list)
    status: list[tuple[float, msgs.MissionStatus]] = field(default_factory=list)
    nav: list[tuple[float, msgs.ChaserNav]] = field(default_factory=list)
    plant_hb: list[tuple[float, msgs.Heartbeat]] = field(default_factory=list)
    flight_hb: list[tuple[float, msgs.Heartbeat]] = field(default_factory=list)
    target: list[tuple[float, msgs.TargetEstimate]] = field(default_factory=list)
    raw: list[tuple[float, str, str, int]] = field(default_factory=list)  # (wall, key, source, seq)


class Rig:
    """Plant (+ flight, + recorder) as OS processes and a test-side observer session."""

    SUBS = {
        "plant/truth": "truth", "plant/clock": "clock", "flight/pmc_cmd": "pmc_cmd",
        "plant/pmc_telemetry": "pmc_tel", "plant/events": "plant_events", "flight/events": "flight_events",
        "flight/status": "status", "flight/nav": "nav", "plant/heartbeat": "plant_hb",
        "flight/heartbeat": "flight_hb", "flight/target_estimate": "target",
    }  # fmt: skip

    def __init__(self, duration_s: float = 60.0, plant: list[str] | None = None, flight: list[str] | None = None,
                 plant_args: list[str] | None = None, flight_args: list[str] | None = None,
                 recorder: bool = False, raw_observer: bool = False, start_flight: bool = True,
                 scenario: str | None = None, ground: bool = False, secure: bool = False):  # fmt: skip
        self.dir = Path(tempfile.mkdtemp(prefix="rdv-faults-"))
        # secure: per-run credentials, ACL and command key as `rdv run` makes them (the observer
        # dials the plant as ground, without a policy of its own: it only subscribes)
        self.creds = None
        if secure:
            from interfaces.security import generate_run_credentials

            self.creds = generate_run_credentials(self.dir, ("plant", "flight", "ground", "recorder"))
        self.ep = free_local_endpoint()
        self.duration_s = duration_s
        # a named scenario runs as configured; the default one with the placeholder flight
        self.scenario = ["--scenario", str(REPO_ROOT / scenario)] if scenario else []
        # every process waits long enough for the others to start (flight's pipeline imports are slow)
        self.common = ["bus.connect_timeout_s=120"]
        auth = {n: (self.creds[n].overrides() if self.creds else []) for n in ("plant", "flight")}
        self.plant_sets = self.common + auth["plant"] + ([] if scenario else PLANT) + list(plant or [])
        self.flight_sets = self.common + auth["flight"] + ([] if scenario else FLIGHT) + list(flight or [])
        self.want_ground = ground
        self.plant_args = list(plant_args or [])
        self.flight_args = list(flight_args or [])
        self.want_recorder = recorder
        self.raw_observer = raw_observer
        self.start_flight = start_flight
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, object] = {}
        self.seen = Seen()
        self.lock = threading.Lock()
        self.bus = None
        self.session_file = self.dir / "session.mcap"

    # ----------------------------------------------------------------- processes
    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen:
        env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        log = self.logs[name] = open(self.dir / f"{name}.log", "w")  # noqa: SIM115
        cmd = [sys.executable, "-m", "interfaces.cli", name, *args]
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO_ROOT, env=env)
        self.procs[name] = p
        return p

    @staticmethod
    def _sets(values: list[str]) -> list[str]:
        return [a for v in values for a in ("--set", v)]

    def start(self) -> Rig:
        self._spawn("plant", ["--listen", self.ep, "--duration-s", str(self.duration_s), *self.scenario,
                              *self._sets(self.plant_sets), *self.plant_args])  # fmt: skip
        deadline = time.monotonic() + 60.0
        observer = {}
        if self.creds is not None:
            observer = {k: v for k, v in self.creds["ground"].bus_fields().items() if k != "acl_file"}
        while self.bus is None:
            try:
                self.bus = open_bus(BusConfig(connect=[self.ep], **observer), "ground")
            except Exception:
                if time.monotonic() > deadline or self.procs["plant"].poll() is not None:
                    raise
                time.sleep(0.2)
        for subject, name in self.SUBS.items():
            self.bus.subscribe(subject, self._cb(name))
        if self.raw_observer:
            self.bus.subscribe_raw("rdv/@v1/**", self._raw)
        assert self.bus.wait_for_peer("plant", 60.0), self.log("plant")
        if self.want_recorder:
            self._spawn("record", ["--connect", self.ep, "--out", str(self.session_file), *self.scenario,
                                   *self._sets(self.common), "--set", "recorder.flush_period_s=0.5"])  # fmt: skip
            assert self.bus.wait_for_peer("recorder", 60.0), self.log("record")
        if self.want_ground:
            self._spawn("ground", ["--connect", self.ep, *self.scenario, *self._sets(self.common)])
            assert self.bus.wait_for_peer("ground", 60.0), self.log("ground")
        time.sleep(0.5)  # subscriptions reach the plant before flight makes it start
        if self.start_flight:
            self.launch_flight()
        return self

    def launch_flight(self) -> None:
        self._spawn("flight", ["--connect", self.ep, *self.scenario, *self._sets(self.flight_sets), *self.flight_args])

    def signal(self, name: str, sig: int) -> float:
        """Send `sig` to one of our processes (by its pid); returns the host monotonic time [s]."""
        os.kill(self.procs[name].pid, sig)
        return time.monotonic()

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGCONT)  # a frozen process cannot handle SIGTERM
                    p.terminate()
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        for f in self.logs.values():
            f.close()

    def __enter__(self) -> Rig:
        # The observer is the instrument that times arrivals: its own cyclic garbage collections
        # must not show up as bus latency. Late in a full test session a gen-2 collection in this
        # process took 560-700 ms at load 11 and read as a 376 ms flight heartbeat gap.
        self._gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.disable()
        try:
            return self.start()
        except BaseException:
            self.close()
            raise

    def __exit__(self, *exc) -> None:
        self.close()
        if self._gc_was_enabled:
            gc.enable()

    def log(self, name: str) -> str:
        f = self.logs.get(name)
        if f is not None:
            f.flush()
        p = self.dir / f"{name}.log"
        return p.read_text()[-4000:] if p.exists() else ""

    # ---------------------------------------------------------------- observing
    def _cb(self, name: str):
        def on(m) -> None:
            with self.lock:
                getattr(self.seen, name).append((time.monotonic(), m))

        return on

    def _raw(self, key: str, payload: bytes) -> None:
        try:
            h = msgs.decode(payload).header
        except msgs.DecodeError:
            return
        with self.lock:
            self.seen.raw.append((time.monotonic(), key, h.source, int(h.seq)))

    def snapshot(self, name: str) -> list:
        with self.lock:
            return list(getattr(self.seen, name))

    def wait_until(self, pred, timeout_s: float, what: str) -> float:
        """Poll `pred()` until true; returns the host time [s] it became true (fails on timeout)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if pred():
                return time.monotonic()
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}\nplant:\n{self.log('plant')}\n"
                             f"flight:\n{self.log('flight')}")  # fmt: skip

    def sim_s(self) -> float:
        tr = self.snapshot("truth")
        return tr[-1][1].header.t_sample_ns / NS if tr else 0.0

    def wait_sim(self, t_s: float, timeout_s: float = 90.0) -> float:
        return self.wait_until(lambda: self.sim_s() >= t_s, timeout_s, f"sim time {t_s} s")

    def flight_codes(self) -> list[str]:
        return [m.code for _, m in self.snapshot("flight_events")]

    def states(self) -> list[int]:
        return [m.state for _, m in self.snapshot("status")]

    def mission_cmd(self, kind: int, command_id: int, t_sample_ns: int = 0, reason: str = "test") -> None:
        m = msgs.MissionCommand(kind=kind, command_id=command_id, reason=reason)
        m.header.t_sample_ns = t_sample_ns
        if not hasattr(self, "_cmd_pub"):
            self._cmd_pub = self.bus.publisher("ground/mission_cmd")
        self._cmd_pub.put(m, t_pub_ns=t_sample_ns)


def _first(items, pred):
    for it in items:
        if pred(it):
            return it
    return None


# ==================================================================== 1. kill the plant
def test_kill_plant_flight_safe_holds_within_half_a_second_and_recording_salvages():
    from replay.mcap_io import salvage

    with Rig(duration_s=120.0, recorder=True) as rig:
        rig.wait_sim(4.0)
        t_kill = rig.signal("plant", signal.SIGKILL)
        rig.procs["plant"].wait(timeout=10)
        t_hold = rig.wait_until(lambda: "SAFE_HOLD" in rig.flight_codes(), 15.0, "flight SAFE_HOLD")
        time.sleep(0.3)
        last_plant = max(m.header.t_sample_ns for _, m in rig.snapshot("truth"))
        ev = _first([m for _, m in rig.snapshot("flight_events")], lambda m: m.code == "SAFE_HOLD")
        trip = _first([m for _, m in rig.snapshot("flight_events")], lambda m: m.code == "TRIP_PLANT_LOST")
        rig.signal("record", signal.SIGTERM)
        rig.procs["record"].wait(timeout=20)
        flight_alive = rig.procs["flight"].poll() is None
    # sim time stops with the plant in lockstep: SAFE_HOLD at (flight's) sim time within 0.5 s
    # of the last plant message; on the host clock within flight's wall timeout (0.4 s) + its
    # 50 ms idle poll + delivery to the observer
    assert trip is not None and "plant_lost" in ev.reason, rig.flight_codes()
    assert abs(ev.header.t_sample_ns - last_plant) <= 0.5 * NS, (ev.header.t_sample_ns, last_plant)
    assert t_hold - t_kill < 0.5 + 0.1, t_hold - t_kill
    assert flight_alive  # flight detected the loss and kept running (it exits after its idle timeout)
    res = salvage(rig.session_file)
    assert res.complete, res.error
    truth_t = [m.decode().header.t_sample_ns for m in res.messages if m.topic.endswith("plant/truth")]
    assert truth_t and max(truth_t) >= last_plant - 1 * NS
    assert any(m.topic.endswith("flight/events") and m.decode().code == "SAFE_HOLD" for m in res.messages)


# ==================================================================== 2. freeze the plant
def test_freeze_plant_2s_stale_detected_fresh_samples_only_resume_on_ground_command():
    # flight's default wall timeout (0.4 s, flight.safety.heartbeat_wall_timeout_s)
    with Rig(duration_s=120.0) as rig:
        rig.wait_sim(4.0)
        t_stop = rig.signal("plant", signal.SIGSTOP)
        try:
            t_trip = rig.wait_until(lambda: "TRIP_PLANT_LOST" in rig.flight_codes(), 3.0, "plant_lost trip")
            time.sleep(max(0.0, t_stop + 2.0 - time.monotonic()))
        finally:
            rig.signal("plant", signal.SIGCONT)
        last_plant = max(w for w, _ in rig.snapshot("plant_hb") + rig.snapshot("clock") if w < t_stop)
        rig.wait_until(lambda: "TRIP_CLEARED" in rig.flight_codes(), 10.0, "trip cleared after SIGCONT")
        t_cont_sim = rig.sim_s()
        rig.wait_sim(t_cont_sim + 3.0)
        held = rig.states()[-1]
        n_resume_before = rig.flight_codes().count("OBSERVE")
        rig.mission_cmd(msgs.MissionCommandKind.MISSION_CMD_RESUME, 1, int(t_cont_sim * NS))
        rig.wait_until(lambda: rig.states() and rig.states()[-1] != SAFE_HOLD, 15.0, "leaving SAFE_HOLD on RESUME")
        nav = rig.snapshot("nav")
    # the last plant message (heartbeat or tick) -> detection, both on the observer's clock
    assert t_trip - last_plant < 0.5, t_trip - last_plant
    assert held == SAFE_HOLD  # healthy again, but still holding until ground says RESUME
    assert n_resume_before == 0
    # no navigation output built on a sample older than its age limit (nav_stale_s = 0.5 s)
    ages = [(m.header.t_pub_ns - m.header.t_sample_ns) / NS for _, m in nav]
    assert ages and max(ages) <= 0.5, max(ages)


# ==================================================================== 4. kill flight
def test_kill_flight_pmc_timeout_idles_propulsion_chaser_drifts_plant_runs_on():
    # the plant's lockstep ack timeout is short here, so sim time moves on without flight
    with Rig(duration_s=9.0, plant_args=["--ack-timeout-s", "0.02"]) as rig:
        rig.wait_sim(4.0)
        rig.signal("flight", signal.SIGKILL)
        rig.procs["flight"].wait(timeout=10)
        time.sleep(0.2)
        last_cmd = max(m.header.t_sample_ns for _, m in rig.snapshot("pmc_cmd"))
        rig.procs["plant"].wait(timeout=120)
        time.sleep(0.3)
        rc = rig.procs["plant"].returncode
        tel = [m for _, m in rig.snapshot("pmc_tel")]
        truth = [m for _, m in rig.snapshot("truth")]
        pev = [m for _, m in rig.snapshot("plant_events")]
    assert rc == 0, rig.log("plant")
    assert any(e.code == "LOCKSTEP_ACK_TIMEOUT" for e in pev)
    begin = _first(pev, lambda e: e.code == "PMC_TIMEOUT_BEGIN")
    assert begin is not None
    # PMC max_timeout 2 s after the last accepted command (the plant's own record: this observer
    # may miss the last commands flight sent before it was killed), to within a tick
    assert begin.data["value"], begin
    last_rx_ns = round(float(begin.data["value"]) * NS)
    assert last_rx_ns >= last_cmd, (last_rx_ns, last_cmd)  # the plant took every command the observer saw
    dt_ns = begin.header.t_sample_ns - last_rx_ns
    assert 2 * NS <= dt_ns <= 2 * NS + 2 * TICK_NS, dt_ns
    after = [m for m in tel if m.header.t_sample_ns > begin.header.t_sample_ns]
    assert after and all(m.timed_out and max(m.nozzle_open) == 0.0 for m in after)
    drift = [m for m in truth if m.header.t_sample_ns > begin.header.t_sample_ns + int(0.1 * NS)]
    assert drift and drift[-1].header.t_sample_ns >= 8.9 * NS  # the plant kept publishing to its end
    assert all(np.linalg.norm(np3(m.F_C)) < 1e-9 for m in drift)  # no thrust: free drift
    v = np.array([np3(m.v_WC) for m in drift])
    assert np.max(np.linalg.norm(v - v[0], axis=1)) < 1e-9  # constant velocity (no disturbance)


# ==================================================================== 5. kill the recorder
def test_kill_recorder_salvage_loses_at_most_one_chunk_system_unaffected():
    from replay.mcap_io import salvage

    with Rig(duration_s=12.0, recorder=True, raw_observer=True) as rig:
        rig.wait_sim(5.0)
        time.sleep(1.0)
        t_kill = rig.signal("record", signal.SIGKILL)
        rig.procs["record"].wait(timeout=10)
        rig.procs["plant"].wait(timeout=120)
        rig.procs["flight"].wait(timeout=30)
        rcs = {n: p.returncode for n, p in rig.procs.items()}
        raw = rig.snapshot("raw")
        codes = rig.flight_codes()
    res = salvage(rig.session_file)
    assert not res.complete and res.chunks > 0
    got = set()
    for m in res.messages:
        h = m.decode().header
        got.add((m.topic, h.source, int(h.seq)))
    seen = [(w, (k, s, q)) for w, k, s, q in raw if w < t_kill and not k.endswith("recorder/heartbeat")]
    missing = [w for w, key in seen if key not in got]
    # everything but the last chunk (closed at least every flush_period_s = 0.5 s) is recovered
    assert len(got) > 0.5 * len(seen)
    assert not missing or min(missing) >= t_kill - 0.5 - 0.5, (len(missing), t_kill - min(missing))
    assert rcs["plant"] == 0 and rcs["flight"] == 0, (rcs, rig.log("flight"))
    assert "SAFE_HOLD" not in codes


# ==================================================================== 7. duplicated / replayed commands
def test_duplicated_reordered_replayed_mission_commands_execute_at_most_once():
    with Rig(duration_s=60.0) as rig:
        rig.wait_sim(2.0)
        now = int(rig.sim_s() * NS)
        start = msgs.MissionCommandKind.MISSION_CMD_START
        abort = msgs.MissionCommandKind.MISSION_CMD_ABORT
        rig.mission_cmd(start, 10, now, "start")
        rig.mission_cmd(start, 10, now, "start (duplicate)")
        rig.mission_cmd(abort, 9, now - 1 * NS, "abort older than the start (reordered)")
        rig.mission_cmd(start, 3, now - 10 * NS, "an old start replayed")
        rig.wait_until(lambda: rig.flight_codes().count("COMMAND_REJECTED") >= 3, 6.0, "three refusals")
        time.sleep(0.5)
        events = [m for _, m in rig.snapshot("flight_events")]
    assert [m.code for m in events].count("OBSERVE") == 1
    assert "ABORT" not in [m.code for m in events]
    refused = [m.reason.lower() for m in events if m.code == "COMMAND_REJECTED"]
    assert len(refused) == 3
    assert all(("duplicate" in r or "stale" in r or "replay" in r or "command_id" in r) for r in refused), refused


# ==================================================================== 8. telemetry flood
def _flood(ep: str, rate_hz: float, duration_s: float) -> subprocess.Popen:
    code = (
        "import sys, time\n"
        "from interfaces import msgs\n"
        "from interfaces.bus import BusConfig, open_bus\n"
        "from interfaces.topics import topic\n"
        f"bus = open_bus(BusConfig(connect=['{ep}']), 'ground')\n"
        "raw = bus.raw_publisher(topic('ground/events').key)\n"
        "m = msgs.Event(component='flood', code='FLOOD', reason='x' * 1500)\n"
        "m.header.source = 'ground'\n"
        "p = msgs.encode(m)\n"
        f"period, end = 1.0 / {rate_hz}, time.monotonic() + {duration_s}\n"
        "t0 = t = time.monotonic()\n"
        "n = 0\n"
        "while t < end:\n"
        "    raw.put(p)\n"
        "    n += 1\n"
        "    t += period\n"
        "    ahead = t - time.monotonic()\n"
        "    if ahead > 0.001:\n"
        "        time.sleep(ahead)\n"
        "print(n / (time.monotonic() - t0), flush=True)\n"
        "bus.close()\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, text=True)


def _control_latency_ms(rig: Rig, w0: float, w1: float) -> np.ndarray:
    """Tick -> command response seen by the observer: arrival of flight/pmc_cmd(t_k) minus plant/clock(t_k)."""
    clock = {m.t_ns: w for w, m in rig.snapshot("clock") if w0 <= w < w1}
    return np.array([(w - clock[m.header.t_sample_ns]) * 1e3 for w, m in rig.snapshot("pmc_cmd")
                     if m.header.t_sample_ns in clock])  # fmt: skip


def _hb_gap_ms(rig: Rig, name: str, w0: float, w1: float) -> np.ndarray:
    w = np.array([w for w, _ in rig.snapshot(name) if w0 <= w < w1])
    return np.diff(w) * 1e3


def test_telemetry_flood_keeps_control_and_heartbeat_latency_in_budget():
    # The normal telemetry rate: plant/truth, one per tick, as fast as lockstep runs (measured, wall
    # time); the flood: 10x that on ground/events (telemetry class, data priority), 1.5 kB each.
    with Rig(duration_s=400.0) as rig:
        rig.wait_sim(3.0)
        w0 = time.monotonic()
        time.sleep(6.0)
        w1 = time.monotonic()
        ticks_per_s = len([1 for w, _ in rig.snapshot("clock") if w0 <= w < w1]) / (w1 - w0)
        flood = _flood(rig.ep, 10 * ticks_per_s, 8.0)
        try:
            time.sleep(1.5)
            w2 = time.monotonic()
            time.sleep(6.0)
            w3 = time.monotonic()
            flood_hz = float(flood.communicate(timeout=30)[0].split()[-1])
        finally:
            if flood.poll() is None:
                flood.kill()
                flood.wait()
        base, load = _control_latency_ms(rig, w0, w1), _control_latency_ms(rig, w2, w3)
        hb_base, hb_load = _hb_gap_ms(rig, "flight_hb", w0, w1), _hb_gap_ms(rig, "flight_hb", w2, w3)
        codes = rig.flight_codes()
    p99 = {k: round(float(np.percentile(v, 99)), 2) for k, v in
           {"ctl": base, "ctl_flood": load, "hb": hb_base, "hb_flood": hb_load}.items()}  # fmt: skip
    print(f"flood: p99 [ms] {p99}, {ticks_per_s:.1f} ticks/s, flood {flood_hz:.0f} msg/s")
    assert len(load) > 50 and ticks_per_s > 5, (len(load), ticks_per_s)
    assert flood_hz >= 0.9 * 10 * ticks_per_s, (flood_hz, ticks_per_s)
    # budget: the command within the 16 ms LLP tick, and not worse than 5 ms over the unloaded p99;
    # heartbeats (0.1 s period) never more than one period late
    assert p99["ctl_flood"] <= max(16.0, p99["ctl"] + 5.0), p99
    assert p99["hb_flood"] <= 200.0, p99
    assert "SAFE_HOLD" not in codes


# ==================================================================== 9. stalled flight task
def test_flight_ctl_task_stalled_past_fatal_warns_then_safe_holds_watchdog_not_serviced():
    # Deterministic mode: ctl charged 50 ms x slowdown 10 = 500 ms per run, i.e. the LLP control
    # loop stalls past stall_fatal_s (0.25 s) every run. Watchdog 0.1 s so that a trip lasting
    # longer than that shows whether the executive keeps servicing it.
    flight = ["timing.mode=deterministic", "timing.tasks.ctl.fixed_cost_ms=50", "flight.safety.watchdog_timeout_s=0.1"]
    with Rig(duration_s=6.0, flight=flight) as rig:
        rig.procs["plant"].wait(timeout=120)
        time.sleep(0.5)
        ev = [m for _, m in rig.snapshot("flight_events") if not m.component.startswith("sched")]
        cmd_ticks = {m.header.t_sample_ns for _, m in rig.snapshot("pmc_cmd")}
        clock_ticks = [m.t_ns for _, m in rig.snapshot("clock")]
    warn = _first(ev, lambda m: m.code == "TRIP_LOOP_STALL" and m.severity == msgs.Severity.SEVERITY_WARNING)
    fatal = _first(ev, lambda m: m.code == "TRIP_LOOP_STALL" and m.severity == msgs.Severity.SEVERITY_ERROR)
    hold = _first(ev, lambda m: m.code == "SAFE_HOLD")
    assert warn and fatal and hold, [m.code for m in ev]
    assert warn.header.t_sample_ns < fatal.header.t_sample_ns <= hold.header.t_sample_ns
    assert "loop_stall" in hold.reason
    # the watchdog expires only when a loop_stall trip has lasted its timeout: not serviced while
    # unhealthy (its last kick is the tick before the trip, checked every tick; the expiry may
    # fall on the tick the trip clears)
    wd_ns = int(0.1 * NS)
    trip_t, cleared_t, expired, in_trip = None, None, [], []
    for m in ev:
        t = m.header.t_sample_ns
        if m.code == "TRIP_LOOP_STALL" and m.severity == msgs.Severity.SEVERITY_ERROR:
            trip_t, cleared_t = t, None
        elif m.code == "TRIP_CLEARED" and "LLP control" in m.reason:
            cleared_t = t
        elif m.code == "WATCHDOG_EXPIRED":
            expired.append(t)
            in_trip.append(trip_t is not None and t - (trip_t - TICK_NS) > wd_ns
                           and (cleared_t is None or cleared_t == t))  # fmt: skip
    assert expired and all(in_trip), list(zip(expired, in_trip, strict=True))
    # ... and then flight falls silent: ticks without any PMC command
    assert any(t not in cmd_ticks for t in clock_ticks if t >= expired[0])


def test_flight_task_stalled_300ms_warns_then_safe_holds_watchdog_not_serviced():
    # flight.faults: the first ctl run at or after 3 s is charged 300 ms more on the emulated LLP
    # (sim time, deterministic), with the default safety thresholds (warn 0.1 s, SAFE_HOLD 0.25 s,
    # checked every tick). The watchdog is shortened to 32 ms so that the ~64 ms the trip lasts is
    # long enough to show whether the executive keeps servicing it (it is kicked every tick when healthy).
    flight = ["timing.mode=deterministic", "flight.faults.stall_task=ctl", "flight.faults.stall_at_s=3.0",
              "flight.faults.stall_s=0.3", "flight.safety.watchdog_timeout_s=0.032"]  # fmt: skip
    with Rig(duration_s=6.0, flight=flight) as rig:
        rig.procs["plant"].wait(timeout=120)
        time.sleep(0.5)
        ev = [m for _, m in rig.snapshot("flight_events")]
        cmd_ticks = {m.header.t_sample_ns for _, m in rig.snapshot("pmc_cmd")}
        clock_ticks = [m.t_ns for _, m in rig.snapshot("clock")]
        truth = [m for _, m in rig.snapshot("truth")]
        flight_alive = rig.procs["flight"].poll() in (None, 0)
    stall = _first(ev, lambda m: m.code == "STALL_INJECTED")
    warn = _first(ev, lambda m: m.code == "TRIP_LOOP_STALL" and m.severity == msgs.Severity.SEVERITY_WARNING)
    fatal = _first(ev, lambda m: m.code == "TRIP_LOOP_STALL" and m.severity == msgs.Severity.SEVERITY_ERROR)
    hold = _first(ev, lambda m: m.code == "SAFE_HOLD")
    assert stall and warn and fatal and hold, [m.code for m in ev]
    t0 = stall.header.t_sample_ns
    assert 3 * NS <= t0 < 3 * NS + TICK_NS
    # the monitor warns (0.1 s) and then trips SAFE_HOLD (0.25 s) during the 300 ms stall
    assert 0.1 * NS < warn.header.t_sample_ns - t0 <= 0.1 * NS + 2 * TICK_NS
    assert 0.25 * NS < fatal.header.t_sample_ns - t0 <= 0.3 * NS
    assert hold.header.t_sample_ns == fatal.header.t_sample_ns and "loop_stall" in hold.reason
    cleared = _first(ev, lambda m: m.code == "TRIP_CLEARED" and "LLP control" in m.reason)
    expired = _first(ev, lambda m: m.code == "WATCHDOG_EXPIRED")
    serviced = _first(ev, lambda m: m.code == "WATCHDOG_SERVICED")
    assert cleared and expired and serviced, [m.code for m in ev]
    # not serviced while unhealthy: it expires inside the trip, exactly its timeout after the
    # last kick (the tick before the trip), and is serviced again only once the trip has cleared
    assert fatal.header.t_sample_ns < expired.header.t_sample_ns <= cleared.header.t_sample_ns
    assert expired.header.t_sample_ns - (fatal.header.t_sample_ns - TICK_NS) <= 0.032 * NS + TICK_NS
    assert serviced.header.t_sample_ns >= cleared.header.t_sample_ns
    # fail silent while expired: ticks without any PMC command, and commands again afterwards
    silent = [t for t in clock_ticks if expired.header.t_sample_ns <= t < serviced.header.t_sample_ns]
    assert silent and not cmd_ticks & set(silent)
    assert any(t in cmd_ticks for t in clock_ticks if t > serviced.header.t_sample_ns)
    # against truth: the Chaser held still through it (SAFE_HOLD holds where it is)
    p = np.array([np3(m.p_WC) for m in truth if m.header.t_sample_ns >= t0])
    assert p.size and np.max(np.linalg.norm(p - p[0], axis=1)) < 0.05
    assert flight_alive, rig.log("flight")


# ==================================================================== 10. newer major version
def _v2_start(command_id: int) -> bytes:
    spec = msgs.MessageSpec(msgs.MissionCommand, major=msgs.MAJOR + 1)
    m = msgs.MissionCommand(kind=msgs.MissionCommandKind.MISSION_CMD_START, command_id=command_id, reason="v2 peer")
    m.header.source = "ground"
    return msgs.envelope(spec) + m.SerializeToString()


@functools.cache
def _v2_rig_run(n: int = 3):
    """One plant + flight run fed n v2 START commands (shared by the two tests below)."""
    with Rig(duration_s=400.0) as rig:
        rig.wait_sim(2.0)
        raw = rig.bus.raw_publisher(topic("ground/mission_cmd").key)
        rej0 = max((m.rejected_messages for _, m in rig.snapshot("flight_hb")), default=0)
        for i in range(n):
            raw.put(_v2_start(100 + i))
        rig.wait_until(lambda: max((m.rejected_messages for _, m in rig.snapshot("flight_hb")), default=0) >= rej0 + n,
                       10.0, "flight counting the v2 payloads")  # fmt: skip
        rig.wait_sim(rig.sim_s() + 2.0)
        return rig.states(), [m for _, m in rig.snapshot("flight_events")], [m for _, m in rig.snapshot("status")]


def test_newer_major_version_refused_without_decoding():
    states, events, _ = _v2_rig_run()
    # the v2 START never reached the coordinator: still IDLE, no command seen at all
    assert states and all(s == msgs.MissionState.MISSION_IDLE for s in states)
    assert not [e for e in events if e.code in ("OBSERVE", "COMMAND_REJECTED")]


def test_newer_major_version_one_event_and_arming_refused():
    _, events, status = _v2_rig_run()
    ev = [e for e in events if "VERSION" in e.code]
    assert len(ev) == 1
    assert status and not status[-1].armed


# ==================================================================== security: no permission
_INTRUDER = r"""
import hashlib, hmac, json, sys, time
from interfaces import msgs
from interfaces.bus import BusConfig, open_bus
from interfaces.topics import topic

a = json.loads(sys.argv[1])
bus = open_bus(BusConfig(**a["bus"]), "ground")
sim = [0]
bus.subscribe("plant/clock", lambda tk: sim.__setitem__(0, tk.t_ns))
deadline = time.monotonic() + 120
while sim[0] < 2 * 10**9 and time.monotonic() < deadline:  # the plant dialled us and is running with flight
    time.sleep(0.05)
peers = len(list(bus.session.info.peers_zid()))  # now: a fast lockstep run may have ended when the sends have
pub = bus.session.declare_publisher(topic("flight/pmc_cmd").key)
sent = {"untagged": 0, "bad_tag": 0}
for i in range(a["n"]):
    m = msgs.PmcCommand(impeller_speed_rpm=2500.0, nozzle_open=[1.0] * 12)  # every nozzle wide open
    m.header.source, m.header.seq, m.header.t_sample_ns = "flight", 10**9 + i, sim[0]  # claims to be flight, now
    p = msgs.encode(m)
    if i % 2:
        pub.put(p, attachment=hmac.new(b"a guessed key" * 3, p, hashlib.sha256).digest())
        sent["bad_tag"] += 1
    else:
        pub.put(p)
        sent["untagged"] += 1
    time.sleep(0.005)  # 0.5 s for all: at 0.02 s a quiet machine's lockstep plant ended its 30 s first (44 of 50)
time.sleep(1.0)
print("RESULT " + json.dumps({"sent": sent, "peers": peers, "sim_ns": sim[0]}), flush=True)
bus.close()
"""


def test_valid_credentials_without_permission_cannot_command_the_chaser_plant_counts():
    """`rdv plant` / `rdv flight` with rdv run's credentials, ACL and command key. The intruder
    has ground's valid credentials and no permission to command; the plant dials it, as
    `rdv run`'s plant dials ground, so Zenoh's ACL cannot name it on that link and its
    commands reach the plant: untagged, or tagged with a guessed key. The plant applies none
    of them (checked against its PMC telemetry and truth) and counts every one."""
    n = 100
    rig = Rig(duration_s=30.0, secure=True)
    ep_i = free_local_endpoint()
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    bus_i = dict(rig.creds["ground"].bus_fields(), listen=[ep_i], acl_file="")  # a compromised ground: no policy
    intruder = subprocess.Popen([sys.executable, "-c", _INTRUDER, json.dumps({"bus": bus_i, "n": n})], cwd=REPO_ROOT,
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    rig.plant_args += ["--connect", ep_i]
    try:
        with rig:
            out, _ = intruder.communicate(timeout=180)
            rig.procs["plant"].wait(timeout=300)
            time.sleep(0.5)
            pev = [m for _, m in rig.snapshot("plant_events")]
            tel = [m for _, m in rig.snapshot("pmc_tel")]
            truth = [m for _, m in rig.snapshot("truth")]
            hb = [m for _, m in rig.snapshot("plant_hb")]
    finally:
        if intruder.poll() is None:
            intruder.kill()
            intruder.wait()
    res = json.loads(next(ln for ln in out.splitlines() if ln.startswith("RESULT "))[len("RESULT "):])
    # it was connected and sending while the plant ran (sim time past 2 s)
    assert res["peers"] >= 1 and sum(res["sent"].values()) == n and res["sim_ns"] >= 2 * NS, res
    # never applied: a refused command is dropped before decoding, so the exact refusal counts
    # below are the decisive check (in lockstep a forged command would win only when it lands
    # between flight's command and the plant's step: measured, without the check the nozzles and
    # the Chaser barely show it); these are sanity checks: flight keeps the Chaser on station
    assert tel and max(max(m.nozzle_open) for m in tel) < 0.9 and not any(m.timed_out for m in tel)
    p = np.array([np3(m.p_WC) for m in truth])
    assert truth[-1].header.t_sample_ns >= 29 * NS and np.max(np.linalg.norm(p - p[0], axis=1)) < 0.05
    auth = _first(pev, lambda m: m.code == "COMMAND_AUTH")
    assert auth is not None and auth.severity == msgs.Severity.SEVERITY_INFO, [m.code for m in pev]
    # counted: every attempt, by reason (the plant's own account at the end of its run),
    done = _first(pev, lambda m: m.code == "RUN_COMPLETE")
    assert done is not None and f"'untagged': {res['sent']['untagged']}" in done.reason, done.reason
    assert f"'bad_tag': {res['sent']['bad_tag']}" in done.reason and "'replayed': 0" in done.reason, done.reason
    refused = [m for m in pev if m.code == "PMC_CMD_REFUSED"]
    assert refused and int(refused[0].data["refused"]) >= 1
    assert max(m.rejected_messages for m in hb) >= n  # and visible in its heartbeat


# ==================================================================== 3, 6: the pipeline (slow)
SHORT = "scenarios/case_study_short.yaml"
BOUND = msgs.MissionState.MISSION_BOUND


class _QueryTap:
    """A second queryable on ground/ucbound in the observer's session: it never answers, and
    kills ground (SIGKILL, from Zenoh's callback thread) the moment flight's first query
    reaches it, i.e. while ground is computing its reply (measured 0.1-0.27 s of compute).

    The query is held unanswered, so flight's request stays open until its own timeout."""

    def __init__(self, rig: Rig):
        self.rig = rig
        self.held: list = []
        self.t_arrival: float | None = None
        self.t_kill: float | None = None
        self._q = rig.bus.session.declare_queryable(topic("ground/ucbound").key, self._on_query)

    def _on_query(self, query) -> None:
        self.held.append(query)  # keep it open (a dropped query is finalised with no reply)
        if self.t_arrival is None:
            self.t_arrival = time.monotonic()
            self.t_kill = self.rig.signal("ground", signal.SIGKILL)

    def close(self) -> None:
        self.held.clear()
        self._q.undeclare()


@pytest.mark.slow
def test_kill_ground_during_ucbound_query_flight_takes_declared_fallback():
    # Ground is killed when flight's uncertainty-bound query reaches ground/ucbound (seen by a
    # tap, `_QueryTap`), before it can answer. In lockstep flight asks inside a tick, so the plant
    # clock stands still while it waits; flight waits bound.timeout_s (wall; shortened) and takes
    # its declared fallback (the configured conservative w_max).
    timeout_s = 5.0
    with Rig(duration_s=330.0, scenario=SHORT, ground=True,
             flight=[f"flight.pipeline.bound.timeout_s={timeout_s}"]) as rig:  # fmt: skip
        ground_ev: list = []
        rig.bus.subscribe("ground/events", lambda m: ground_ev.append(m))
        tap = _QueryTap(rig)
        try:
            rig.wait_until(lambda: tap.t_kill is not None or BOUND in rig.states()
                           or any(p.poll() is not None for p in rig.procs.values()),
                           900.0, "the bound query")  # fmt: skip
            assert tap.t_kill is not None, ("no query seen", rig.states()[-3:], rig.log("flight"))
            rig.procs["ground"].wait(timeout=10)
            rig.wait_until(lambda: {"BOUND_FALLBACK", "BOUND_FAILED", "BOUND_READY"} & set(rig.flight_codes()),
                           120.0, "flight's answer to the missing bound")  # fmt: skip
            t_answer = time.monotonic()
            clock_w = np.array([w for w, _ in rig.snapshot("clock") if tap.t_kill <= w <= t_answer])
            rig.wait_until(lambda: rig.states()[-1] != BOUND, 60.0, "leaving BOUND")
            time.sleep(2.0)
        finally:
            tap.close()
        ev = [m for _, m in rig.snapshot("flight_events")]
        alive = rig.procs["flight"].poll() is None and rig.procs["plant"].poll() is None
    codes = [m.code for m in ev]
    # ground was killed with the query in flight: it never answered it
    assert tap.t_kill - tap.t_arrival < 0.05 and not [m for m in ground_ev if m.code.startswith("UCBOUND")]
    assert "BOUND_REQUESTED" in codes
    i = codes.index("BOUND_FALLBACK") if "BOUND_FALLBACK" in codes else None
    assert i is not None, codes  # the declared fallback: the configured conservative w_max
    nxt = _first(ev[i:], lambda m: m.code in ("BOUND_READY", "TUBE_INFEASIBLE", "BOUND_LATE"))
    assert nxt is not None and (nxt.code != "BOUND_READY" or nxt.data.get("bound_source") == "fallback"), codes
    # flight blocked for its reply timeout (the longest clock stall before its answer), not a hang
    stall = float(np.max(np.diff(np.r_[tap.t_kill, clock_w, t_answer])))
    assert timeout_s - 0.5 <= stall <= timeout_s + 5.0, stall
    assert "TRIP_PLANT_LOST" not in codes  # the paused sim time is not a lost plant
    assert alive


@pytest.mark.slow
def test_sensor_faults_during_approach_degraded_no_keepout_violation_every_fault_an_event():
    from flight.config import SafetyConfig

    faults = ["plant.faults.hazcam_drop_p=0.3", "plant.faults.imu_stuck_at_s=150.0", "plant.faults.imu_stuck_for_s=2.0",
              "plant.faults.nan_burst_at_s=[100.0,160.0,200.0]", "plant.faults.nan_burst_ticks=5",
              "plant.faults.nan_sensors=[imu,localization]", "plant.faults.delay_s=0.2",
              "plant.faults.delay_from_s=140.0", "plant.faults.delay_until_s=190.0"]  # fmt: skip
    # flight holds at the mating point to the plant's end (a flight that exits on completion
    # leaves the lockstep plant waiting out its ack timeout on every remaining tick)
    with Rig(duration_s=330.0, scenario=SHORT, ground=True, recorder=True, plant=faults,
             flight=["flight.pipeline.exit_when_complete=false"]) as rig:  # fmt: skip
        rig.procs["plant"].wait(timeout=1500)
        rig.procs["flight"].wait(timeout=60)
        time.sleep(0.5)
        pev = [m for _, m in rig.snapshot("plant_events")]
        fev = [m for _, m in rig.snapshot("flight_events")]
        truth = [m for _, m in rig.snapshot("truth")]
        health = [(m.header.t_sample_ns, m.health) for _, m in rig.snapshot("target")]
        health += [(m.header.t_sample_ns, m.health) for _, m in rig.snapshot("nav")]
    kinds = {m.code for m in pev if m.code.startswith("FAULT_")}
    assert {"FAULT_HAZCAM_DROP", "FAULT_IMU_STUCK_BEGIN", "FAULT_NAN_BURST_BEGIN", "FAULT_DELAY_BEGIN"} <= kinds, kinds
    drops = sum(m.code == "FAULT_HAZCAM_DROP" for m in pev)
    assert drops > 0.2 * 5 * truth[-1].header.t_sample_ns / NS  # ~30 % of the 5 Hz frames, each an event
    # the estimators report degraded: a Target estimate or Chaser navigation not VALID after a fault
    t_fault = min(m.header.t_sample_ns for m in pev if m.code.startswith("FAULT_"))
    bad = [h for t, h in health if t >= t_fault and h in (msgs.Health.HEALTH_DEGRADED, msgs.Health.HEALTH_LOST)]
    assert bad, (sorted({h for _, h in health}), sorted({m.code for m in fev}))
    # completed or aborted, never closer to the Target centre than the approach keep-out radius
    r = SafetyConfig().approach_keepout_radius_m
    d = min(np.linalg.norm(np3(m.p_WC) - np3(m.p_WT)) for m in truth)
    assert d >= r and not any(m.collision_target for m in truth), d


# ==================================================================== bad input: config and CLI
def _bad_values(cls, path: str):
    """(dotted path, out-of-range or ill-typed value, optional?) for every checked leaf of a config tree."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, p, meta = hints[f.name], f"{path}.{f.name}", f.metadata
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = typing.get_origin(tp) in (typing.Union, types.UnionType) and len(args) == 1
        base = args[0] if optional else tp
        if dataclasses.is_dataclass(base):
            yield from _bad_values(base, p)
            continue
        rng = meta.get("range")
        if rng is not None and base in (int, float):
            lo, hi = rng
            bad = (int(lo) - 1 if base is int else (-1.0 if lo > 0 else lo - 1.0)) if lo is not None else hi + 1
            yield p, bad, optional
        elif meta.get("choices") or typing.get_origin(base) is typing.Literal:
            yield p, "no-such-choice", optional
        elif base is bool:
            yield p, "maybe", optional


def _load_all(overrides: list[str]) -> None:
    """Every process's config loading path, as `rdv <process> --set ...` runs it."""
    from flight.config import flight_config_from_scenario
    from ground.config import GroundConfig
    from interfaces.config import build
    from interfaces.scenario import load_scenario
    from replay.record import RecorderConfig
    from sim_plant.config import load_plant_config

    sc = load_scenario(None, overrides)
    sc.common.bus.validate()
    data = dict(sc.section("plant"))
    data.setdefault("seed", sc.common.seed)
    load_plant_config(data)
    flight_config_from_scenario(sc.raw)
    build(GroundConfig, sc.section("ground"), "ground")
    build(RecorderConfig, sc.section("recorder"), "recorder")


def _config_cases() -> list[tuple[str, object, bool]]:
    """(field path, bad value, optional) over the config trees of every process."""
    import dataclasses

    from flight.config import FlightConfig, TimingConfig
    from ground.config import GroundConfig
    from interfaces.scenario import CommonConfig
    from replay.record import RecorderConfig
    from sim_plant.config import PlantConfig

    roots = [(PlantConfig, "plant"), (FlightConfig, "flight"), (TimingConfig, "timing"), (GroundConfig, "ground"),
             (RecorderConfig, "recorder"), (CommonConfig, "")]  # fmt: skip
    cases = []
    for cls, prefix in roots:
        for path, value, optional in _bad_values(cls, prefix):
            path = path.lstrip(".")
            if not path.startswith("flight.timing."):  # flight's timing is the top-level section
                cases.append((path, value, optional))
    assert {f.name for f in dataclasses.fields(FlightConfig)} >= {"timing"}
    return cases


def _try_bad(path: str, value) -> str | None:
    """None when loading refused the value naming `path`; else what went wrong."""
    import yaml

    from interfaces.config import ConfigError

    try:
        _load_all([f"{path}={yaml.safe_dump(value).strip().removesuffix('...').strip()}"])
    except ConfigError as exc:
        if not exc.field_path.startswith(path):
            return f"named {exc.field_path!r}: {exc}"
        if not any(w in str(exc) for w in ("range", "not one of", "true or false")):
            return f"no allowed range / choices in: {exc}"
        return None
    return "accepted"


def test_every_checked_config_field_rejects_a_bad_value_naming_the_field_and_range():
    """Every field with a range, choices or a bool type, of every process, through `--set`."""
    cases = [(p, v) for p, v, optional in _config_cases() if not optional]
    assert len(cases) > 200
    wrong = [(p, v, why) for p, v in cases if (why := _try_bad(p, v)) is not None]
    assert not wrong, wrong


def test_optional_config_fields_name_the_allowed_range_too():
    cases = [(p, v) for p, v, optional in _config_cases() if optional]
    assert cases
    wrong = [(p, v, why) for p, v in cases if (why := _try_bad(p, v)) is not None]
    assert all("matches none" not in why for _, _, why in wrong) and not wrong, wrong


def _cli(args: list[str], timeout_s: float = 20.0) -> tuple[int | None, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-m", "interfaces.cli", *args], cwd=REPO_ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        out, _ = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        out, _ = p.communicate()
        return None, out
    return p.returncode, out


def test_cli_config_override_out_of_range_exits_2_naming_field_and_range():
    rc, out = _cli(["plant", "--standalone", "--set", "plant.faults.hazcam_drop_p=1.5"])
    assert rc == 2 and "plant.faults.hazcam_drop_p" in out and "[0.0, 1.0]" in out, out


@pytest.mark.parametrize("args", [
    ["plant", "--standalone", "--duration-s", "-1"],
    ["plant", "--standalone", "--duration-s", "1", "--ack-timeout-s", "-1"],
    ["flight", "--duration-s", "-1", "--connect", "tcp/127.0.0.1:9"],
    ["record", "--duration-s", "-1", "--out", "{tmp}/x.mcap"],
])  # fmt: skip
def test_cli_numbers_out_of_range_exit_2_naming_the_option(args, tmp_path):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    opt = next(a for a in args if a.startswith("--") and a.endswith("-s") and args[args.index(a) + 1] == "-1")
    rc, out = _cli(args, timeout_s=8.0)
    assert rc == 2 and opt in out, (rc, out[-500:])
