"""The plant as a process on the bus: the tick loop, lockstep with flight, realtime pacing.

Per tick k at sim time t_k (integer ns, t_k = k * 16 ms):
  1. publish the outputs at t_k: plant/imu, plant/hazcam and plant/localization when due,
     plant/pmc_telemetry, plant/truth, plant/events (all with header.t_sample_ns = t_k);
  2. publish plant/clock ClockTick(tick=k, t_ns=t_k, dt_ns, lockstep);
  3. lockstep: wait for flight/tick_ack TickAck(tick=k) (flight publishes its flight/pmc_cmd for
     tick k before acknowledging it); realtime: sleep until the wall clock reaches t_k + dt;
  4. take the latest PMC command received since the last step (None if none), step to t_{k+1}.
     In lockstep, after the ack the plant waits up to `cmd_grace_s` (wall) for a command stamped
     t_k if the newest one is older (see `_Latest.take_cmd`); flight should command every tick.
Standalone (no flight): zero commands (nominal impeller speed, nozzles closed) are applied
internally every tick and nothing is awaited.

A missing acknowledgement is not fatal: after `ack_timeout_s` (wall) the plant steps on
without a fresh command (the PMC's own timeout then idles the propulsion, as hardware would),
counts it and publishes a LOCKSTEP_ACK_TIMEOUT event. This module owns the wall-clock reads.

Command authentication (authenticated runs, interfaces/security.py): a PMC command is applied
only if its payload carries flight's HMAC tag under the run's command key and its seq is newer
than the last one accepted. Every refused attempt is counted (by reason, in the heartbeat's
`rejected_messages` and the RUN_COMPLETE reason) and reported as PMC_CMD_REFUSED events (the
first, then every 100th).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from interfaces import msgs
from interfaces.bus import Bus
from interfaces.security import CommandAuthenticator
from interfaces.timebase import NS_PER_S

from . import wire
from .plant import Plant, PlantOutput
from .propulsion import PmcCommand


class _Latest:
    """The newest PMC command message received (taken once), and the highest acknowledged tick."""

    def __init__(self):
        self._cv = threading.Condition()
        self._cmd: msgs.PmcCommand | None = None
        self.acked = -1
        self.acked_cmd_seq = 0  # PmcCommand seq the latest TickAck vouches for (0 = none)
        self.commands_received = 0
        self._cmd_waiters = 0  # threads in `take_cmd`'s wait (a command wakes only those)

    def on_cmd(self, m: msgs.PmcCommand) -> None:
        with self._cv:
            self._cmd = m
            self.commands_received += 1
            # Flight sends its command just before the ack: waking the loop (waiting for the ack)
            # for it would be a wake and a GIL hand-off per tick for nothing.
            if self._cmd_waiters:
                self._cv.notify_all()

    def on_ack(self, m: msgs.TickAck) -> None:
        with self._cv:
            if int(m.tick) >= self.acked:
                self.acked = int(m.tick)
                self.acked_cmd_seq = int(m.pmc_cmd_seq)
            self._cv.notify_all()

    def take_cmd(self, t_ns: int | None = None, grace_s: float = 0.0) -> msgs.PmcCommand | None:
        """The newest command (then cleared). With t_ns, first wait up to grace_s for the command the
        ack names (its `pmc_cmd_seq`), or, if the ack names none, one stamped at or after t_ns: Zenoh
        runs the ack and command callbacks on different threads, so the command flight sent before
        its ack may still be on its way into this process."""
        with self._cv:
            if t_ns is not None and grace_s > 0:
                want = self.acked_cmd_seq
                self._cmd_waiters += 1
                try:
                    if want:
                        self._cv.wait_for(lambda: self._cmd is not None and self._cmd.header.seq >= want,
                                          timeout=grace_s)  # fmt: skip
                    else:
                        self._cv.wait_for(
                            lambda: self._cmd is not None and self._cmd.header.t_sample_ns >= t_ns, timeout=grace_s
                        )
                finally:
                    self._cmd_waiters -= 1
            m, self._cmd = self._cmd, None
            return m

    def wait_ack(self, tick: int, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Wait until `tick` is acknowledged (True), the timeout passes or `stop` is set (False; checked
        every 0.1 s: a stopped run need not sit out the ack timeout when flight has gone)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                remaining = deadline - time.monotonic()
                if self._cv.wait_for(lambda: self.acked >= tick, timeout=max(0.0, min(0.1, remaining))):
                    return True
                if remaining <= 0.1 or (stop is not None and stop.is_set()):
                    return False


class PlantProcess:
    """Drives a `Plant` over a `Bus`. `run()` returns a process exit code."""

    def __init__(
        self,
        plant: Plant,
        bus: Bus,
        *,
        clock: str = "lockstep",
        standalone: bool = False,
        duration_s: float = 300.0,
        ack_timeout_s: float = 10.0,
        cmd_grace_s: float = 0.05,
        peer_timeout_s: float = 30.0,
        stop: threading.Event | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        log: Callable[[str], None] = print,
    ):
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock must be lockstep or realtime, got {clock!r}")
        self.plant, self.bus = plant, bus
        self.lockstep = clock == "lockstep"
        self.standalone = standalone
        self.end_ns = int(round(duration_s * NS_PER_S))
        self.ack_timeout_s = ack_timeout_s
        self.cmd_grace_s = cmd_grace_s
        self._acked_this_tick = False
        self.peer_timeout_s = peer_timeout_s
        self.stop = stop or threading.Event()
        self.monotonic, self.sleep, self.log = monotonic, sleep, log
        self.ack_timeouts = 0
        self.ticks = 0
        self._frame_id = 0
        self._latest = _Latest()
        b = bus
        self.pub = {
            s: b.publisher(f"plant/{s}")
            for s in ("imu", "hazcam", "localization", "pmc_telemetry", "truth", "events", "clock")
        }
        # PMC command authentication: on whenever the run has a command key (rdv run's secure default)
        self.auth = None if standalone else CommandAuthenticator.for_bus(getattr(bus, "cfg", None))
        self._refused_reported = 0
        if not standalone:
            if self.auth is None:
                b.subscribe("flight/pmc_cmd", self._latest.on_cmd)
            else:
                b.subscribe("flight/pmc_cmd", self._on_signed_cmd, verify=self.auth.check)
            b.subscribe("flight/tick_ack", self._latest.on_ack)

    def _on_signed_cmd(self, m: msgs.PmcCommand) -> None:
        """A command whose tag checked out: applied unless it replays one already accepted."""
        if not self.auth.accept_seq(m.header.source, int(m.header.seq)):
            self._latest.on_cmd(m)

    # -- publishing ------------------------------------------------------------------------------
    def _event(self, t_ns: int, code: str, severity: int, reason: str, data: dict | None = None) -> None:
        m = msgs.Event(severity=severity, component="plant", code=code, reason=reason)
        for k, v in (data or {}).items():
            m.data[k] = str(v)
        m.header.t_sample_ns = t_ns
        self.pub["events"].put(m, t_pub_ns=t_ns)

    def _report_refused(self, t_ns: int) -> None:
        """PMC_CMD_REFUSED for the first refused command, then every 100th (counted by the Zenoh threads)."""
        if self.auth is None:
            return
        n = self.auth.refused_total()
        if n > self._refused_reported and (self._refused_reported == 0 or n // 100 > self._refused_reported // 100):
            self._refused_reported = n
            counts = dict(self.auth.refused)
            self._event(t_ns, "PMC_CMD_REFUSED", msgs.Severity.SEVERITY_WARNING,
                        f"{n} PMC command(s) refused and not applied: {counts}", {"refused": n, **counts})  # fmt: skip

    def _auth_text(self) -> str:
        if self.auth is None:
            return ""
        return f", {self.auth.accepted} authenticated commands, refused {self.auth.refused}"

    def publish(self, out: PlantOutput, tick: int) -> None:
        t = out.t_ns
        p = self.pub
        tk = msgs.ClockTick(tick=tick, t_ns=t, dt_ns=self.plant.tick_ns, lockstep=self.lockstep)
        if out.imu is not None:
            tk.imu_seq = p["imu"].put(wire.imu_msg(out.imu), t_pub_ns=t)
        if out.hazcam is not None:
            self._frame_id += 1
            tk.hazcam_seq = p["hazcam"].put(wire.hazcam_msg(out.hazcam, self._frame_id, self.plant.hazcam.rmax),
                                            t_pub_ns=t)
        if out.localization is not None:
            tk.localization_seq = p["localization"].put(wire.localization_msg(out.localization), t_pub_ns=t)
        for name, sample in out.late:  # injected delays (sim_plant/faults.py): original sample time
            if name == "imu":
                tk.imu_seq = p["imu"].put(wire.imu_msg(sample), t_pub_ns=t)
            elif name == "hazcam":
                self._frame_id += 1
                tk.hazcam_seq = p["hazcam"].put(wire.hazcam_msg(sample, self._frame_id, self.plant.hazcam.rmax),
                                                t_pub_ns=t)
            elif name == "localization":
                tk.localization_seq = p["localization"].put(wire.localization_msg(sample), t_pub_ns=t)
        p["pmc_telemetry"].put(wire.pmc_telemetry_msg(out.pmc), t_pub_ns=t)
        p["truth"].put(wire.truth_msg(out.truth), t_pub_ns=t)
        for e in out.events:
            p["events"].put(wire.event_msg(e), t_pub_ns=t)
        tk.header.t_sample_ns = t
        p["clock"].put(tk, t_pub_ns=t)

    # -- loop -------------------------------------------------------------------------------------
    def _wait_for_flight(self) -> bool:
        if not self.bus.wait_for_peer("flight", self.peer_timeout_s):
            self.log(f"plant: flight did not appear within {self.peer_timeout_s} s")
            return False
        problems = self.bus.check_peers(["flight"])
        if problems:
            self.log("plant: refusing to run: " + "; ".join(problems))
            return False
        return True

    def _command(self, t_ns: int) -> PmcCommand | None:
        if self.standalone:
            return PmcCommand(t_ns, self.plant.facts.propulsion.nominal_speed_rpm, np.zeros(12))
        if self.lockstep and self._acked_this_tick:
            m = self._latest.take_cmd(t_ns, self.cmd_grace_s)
        else:
            m = self._latest.take_cmd()
        return None if m is None else wire.pmc_command_from_msg(m)

    def run(self) -> int:
        plant = self.plant
        if not self.standalone and self.lockstep and not self._wait_for_flight():
            self._event(
                plant.t_ns,
                "FLIGHT_NOT_READY",
                msgs.Severity.SEVERITY_ERROR,
                "flight absent or schema mismatch",
            )
            return 3
        self.bus.start_heartbeat()
        if not self.standalone:
            self._event(plant.t_ns, "COMMAND_AUTH", msgs.Severity.SEVERITY_INFO if self.auth else
                        msgs.Severity.SEVERITY_WARNING, "PMC commands need flight's HMAC-SHA256 tag" if self.auth
                        else "PMC commands are not authenticated (no command key: insecure run)")  # fmt: skip
        wall0 = self.monotonic()
        out = plant.output()
        tick = 0
        missing = False
        while not self.stop.is_set():
            self.publish(out, tick)
            if plant.t_ns >= self.end_ns:
                break
            if self.lockstep and not self.standalone:
                self._acked_this_tick = self._latest.wait_ack(tick, self.ack_timeout_s, self.stop)
                if not self._acked_this_tick and self.stop.is_set():
                    break  # stopped while waiting (the launcher ends the run after flight): no extra tick
                if not self._acked_this_tick:
                    self.ack_timeouts += 1
                    if not missing:
                        self._event(
                            plant.t_ns,
                            "LOCKSTEP_ACK_TIMEOUT",
                            msgs.Severity.SEVERITY_WARNING,
                            f"no TickAck for tick {tick} within {self.ack_timeout_s} s; stepping without a command",
                        )
                    missing = True
                else:
                    missing = False
            elif not self.lockstep:
                lag = (plant.t_ns + plant.tick_ns) / NS_PER_S - (self.monotonic() - wall0)
                if lag > 0:
                    self.sleep(lag)
            out = plant.step(plant.t_ns, self._command(plant.t_ns))
            self._report_refused(plant.t_ns)
            tick += 1
            self.ticks = tick
        self._event(
            plant.t_ns,
            "RUN_COMPLETE" if not self.stop.is_set() else "RUN_STOPPED",
            msgs.Severity.SEVERITY_INFO,
            f"sim time {plant.t_ns / NS_PER_S:.3f} s, {tick} ticks, {self.ack_timeouts} ack timeouts"
            + self._auth_text(),
        )
        return 0
