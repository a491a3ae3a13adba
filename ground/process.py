"""Ground process wiring: serve the uncertainty bound, send the mission script's commands at sim times."""

from __future__ import annotations

from ground.config import GroundConfig
from ground.ucbound_wire import UcBoundServer
from interfaces import msgs
from interfaces.bus import Bus
from interfaces.timebase import s_to_ns


class MissionCommander:
    """Inputs: sim time. Outputs: mission commands due (each sent once, with a unique id)."""

    def __init__(self, cfg: GroundConfig):
        self._due = []
        if cfg.mission.start_at_s >= 0:
            self._due.append((s_to_ns(cfg.mission.start_at_s), msgs.MISSION_CMD_START, "mission script"))
        if cfg.mission.abort_at_s >= 0:
            self._due.append((s_to_ns(cfg.mission.abort_at_s), msgs.MISSION_CMD_ABORT, "mission script"))
        self._due.sort()
        self._next_id = 1

    def step(self, t_ns: int) -> list[msgs.MissionCommand]:
        out = []
        while self._due and self._due[0][0] <= t_ns:
            _, kind, reason = self._due.pop(0)
            out.append(msgs.MissionCommand(kind=kind, command_id=self._next_id, reason=reason))
            self._next_id += 1
        return out


class GroundProcess:
    def __init__(self, bus: Bus, cfg: GroundConfig, server: UcBoundServer, sim_time: list[int]):
        self._bus = bus
        self._sim_time = sim_time
        self._commander = MissionCommander(cfg)
        self._cmd_pub = bus.publisher("ground/mission_cmd")
        self._events = bus.publisher("ground/events")
        bus.serve("ground/ucbound", self._serve_ucbound(server))
        bus.subscribe("plant/clock", self._on_tick)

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
            cmd.header.t_sample_ns = tick.t_ns
            self._cmd_pub.put(cmd)

    def close(self) -> None:
        pass
