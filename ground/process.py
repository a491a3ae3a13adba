"""Ground process wiring: serve the uncertainty bound, send the mission script's commands at sim times."""

from __future__ import annotations

import threading

from ground.config import GroundConfig
from ground.ucbound_wire import UcBoundServer
from interfaces import msgs
from interfaces.bus import Bus
from interfaces.timebase import s_to_ns


class MissionCommander:
    """Inputs: sim time, flight's mission state. Outputs: the mission commands to send now.

    Each scripted command gets a unique id. Until flight's status shows it taken (START: any
    state past IDLE; ABORT: ABORT) it is sent again every `resend_period_s` with the same id and
    sample time, for at most `resend_for_s`: flight's command gate executes an id at most once,
    so a flight that subscribed late (realtime start-up) still gets the command, exactly once."""

    def __init__(self, cfg: GroundConfig):
        m = cfg.mission
        self._due = []
        if m.start_at_s >= 0:
            self._due.append((s_to_ns(m.start_at_s), msgs.MISSION_CMD_START, "mission script"))
        if m.abort_at_s >= 0:
            self._due.append((s_to_ns(m.abort_at_s), msgs.MISSION_CMD_ABORT, "mission script"))
        self._due.sort()
        self._next_id = 1
        self._period_ns, self._for_ns = s_to_ns(m.resend_period_s), s_to_ns(m.resend_for_s)
        self._pending: list[list] = []  # [command, first sent at, next send at]
        self._lock = threading.Lock()

    def acknowledge(self, state: int) -> None:
        """Flight's mission state (from its status): drop the commands it shows taken."""
        with self._lock:
            self._pending = [p for p in self._pending if not _taken(p[0].kind, state)]

    def step(self, t_ns: int) -> list[msgs.MissionCommand]:
        out = []
        with self._lock:
            while self._due and self._due[0][0] <= t_ns:
                _, kind, reason = self._due.pop(0)
                cmd = msgs.MissionCommand(kind=kind, command_id=self._next_id, reason=reason)
                cmd.header.t_sample_ns = t_ns
                self._next_id += 1
                out.append(cmd)
                if self._for_ns > 0:
                    self._pending.append([cmd, t_ns, t_ns + self._period_ns])
            for p in self._pending:
                if t_ns >= p[2]:
                    out.append(p[0])
                    p[2] = t_ns + self._period_ns
            self._pending = [p for p in self._pending if t_ns - p[1] < self._for_ns]
        return out


def _taken(kind: int, state: int) -> bool:
    if kind == msgs.MISSION_CMD_START:
        return state not in (msgs.MissionState.MISSION_IDLE, msgs.MissionState.MISSION_UNKNOWN)
    if kind == msgs.MISSION_CMD_ABORT:
        return state == msgs.MissionState.MISSION_ABORT
    return True


class GroundProcess:
    def __init__(self, bus: Bus, cfg: GroundConfig, server: UcBoundServer, sim_time: list[int]):
        self._bus = bus
        self._sim_time = sim_time
        self._commander = MissionCommander(cfg)
        self._cmd_pub = bus.publisher("ground/mission_cmd")
        self._events = bus.publisher("ground/events")
        bus.serve("ground/ucbound", self._serve_ucbound(server))
        bus.subscribe("plant/clock", self._on_tick)
        bus.subscribe("flight/status", lambda m: self._commander.acknowledge(m.state))

    def _serve_ucbound(self, server: UcBoundServer):
        def handle(req: msgs.UcBoundRequest) -> msgs.UcBoundReply:
            reply = server.handle(req)
            ev = msgs.Event(severity=msgs.SEVERITY_INFO if reply.ok else msgs.SEVERITY_WARNING,
                            component="ground.ucbound", code="UCBOUND_REPLY" if reply.ok else "UCBOUND_FAILED",
                            reason=reply.error or f"w_max at {reply.sigma_level} sigma, hash {reply.content_hash[:12]}")
            ev.data["content_hash"] = reply.content_hash
            ev.data["compute_s"] = f"{reply.compute_s:.3f}"
            self._events.put(ev)
            return reply

        return handle

    def _on_tick(self, tick: msgs.ClockTick) -> None:
        self._sim_time[0] = tick.t_ns
        for cmd in self._commander.step(tick.t_ns):
            self._cmd_pub.put(cmd)

    def close(self) -> None:
        pass
