"""The flight process on the bus: the executive loop, in lockstep with the plant's clock.

Per plant clock tick k at sim time t_k:
  1. wait (wall clock, bounded) until the IMU sample of t_k has arrived: the plant publishes a
     tick's sensors before its clock, in one priority class, so once IMU(t_k) is here every
     sensor message up to t_{k-1} is too (the executive uses sensor data one tick late);
  2. hand the sensor data received so far to the executive and run the due tasks
     (`FlightExecutive.tick`);
  3. publish flight/pmc_cmd (header.t_sample_ns = t_k), then flight/tick_ack for tick k
     (lockstep: the plant steps only after the ack);
  4. publish telemetry: ft_cmd and nav every tick, status on change and at the report period,
     timing reports at the report period, events as they happen.
Realtime clock: the same, except that the plant does not wait; when flight falls behind it
runs only the newest tick and counts the ones it dropped. The MLP's heavy tasks compute on
the executive's MLP host thread and the ground bound query waits on its own thread, so neither
blocks the LLP loop (in lockstep both block the tick: sim time pauses, runs stay deterministic).

Nothing raises out of the loop: a failed publish or an error in the executive is counted and
reported as an event, and the loop goes on. This module owns the wall-clock reads of flight
(the bounded waits, the safety monitor's host clock for a lost plant); components never read
a clock.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flight.control.allocation import PmcSetpoint
from flight.executive.command_gate import CommandGate
from flight.executive.coordinator import State
from flight.executive.executive import ExecEvent, FlightExecutive, TickResult
from interfaces import msgs
from interfaces.bus import Bus
from interfaces.convert import matrix, np3, npq, set_quat, set_vec3, unpack_f32
from interfaces.security import CommandAuthenticator
from interfaces.timebase import NS_PER_S

_SEVERITY = {
    "info": msgs.Severity.SEVERITY_INFO,
    "warning": msgs.Severity.SEVERITY_WARNING,
    "error": msgs.Severity.SEVERITY_ERROR,
    "fatal": msgs.Severity.SEVERITY_FATAL,
}
_MISSION_CMD = {
    msgs.MissionCommandKind.MISSION_CMD_START: "start",
    msgs.MissionCommandKind.MISSION_CMD_ABORT: "abort",
    msgs.MissionCommandKind.MISSION_CMD_REOBSERVE: "reobserve",
    msgs.MissionCommandKind.MISSION_CMD_RESUME: "resume",
}


def mission_state_msg(state: State) -> int:
    return getattr(msgs.MissionState, f"MISSION_{state.value}")


@dataclass
class ProcessStats:
    ticks: int = 0
    ticks_dropped: int = 0  # realtime: ticks skipped because flight fell behind
    imu_wait_timeouts: int = 0
    loop_errors: int = 0
    publish_errors: int = 0
    bad_frames: int = 0
    bound_queries: int = 0
    slow_ticks: int = 0  # realtime: ticks that took longer than SLOW_TICK_S on the host (logged)
    # [s] host time of the ticks (lockstep: the rest of the loop's wall time is waiting for the plant)
    inputs_wall_s: float = 0.0  # waiting for the tick's sensor data, draining the inbox
    exec_wall_s: float = 0.0  # the executive (with any wait for the MLP host's results)
    exec_cpu_s: float = 0.0  # the same, the loop thread's CPU time
    publish_wall_s: float = 0.0


SLOW_TICK_S = 0.1  # [s] host time of one realtime tick beyond which the loop logs where it went


def _gc_collections() -> int:
    import gc

    return sum(st["collections"] for st in gc.get_stats())


class _Inbox:
    """Sensor and command messages from Zenoh threads, drained by the loop (thread safe)."""

    def __init__(self):
        self.cv = threading.Condition()
        self.ticks: list[msgs.ClockTick] = []
        self.imu: list[msgs.ImuSample] = []
        self.poses: list[msgs.LocalizationPose] = []
        self.commands: list[msgs.MissionCommand] = []
        self.newest_imu_ns = -1
        self.hazcam_seq = 0  # newest header.seq received (the clock names each tick's seqs)
        self.loc_seq = 0
        self.hb: tuple[int, int] | None = None  # (plant sim time, host monotonic ns)
        self.plant_done: str | None = None  # the plant's RUN_COMPLETE / RUN_STOPPED reason
        self.rpm: list[float] | None = None
        self.hazcam: list[msgs.HazCamFrame] = []  # decoded by the loop (SLAM uses one per keyframe)
        # The loop is waiting for a tick's sensor data (lockstep `_step`): only then do sensor
        # messages wake it. The plant sends them before its clock, so while the loop waits for
        # the clock each would be a wake and a GIL hand-off for nothing.
        self.want_data = False

    def on_hazcam(self, m: msgs.HazCamFrame) -> None:
        with self.cv:
            self.hazcam.append(m)
            del self.hazcam[:-8]
            self.hazcam_seq = max(self.hazcam_seq, int(m.header.seq))
            if self.want_data:
                self.cv.notify_all()

    def on_tick(self, m: msgs.ClockTick) -> None:
        with self.cv:
            self.ticks.append(m)
            self.cv.notify_all()

    def on_imu(self, m: msgs.ImuSample) -> None:
        with self.cv:
            self.imu.append(m)
            self.newest_imu_ns = max(self.newest_imu_ns, int(m.header.t_sample_ns))
            if self.want_data:
                self.cv.notify_all()

    def on_pose(self, m: msgs.LocalizationPose) -> None:
        with self.cv:
            self.poses.append(m)
            self.loc_seq = max(self.loc_seq, int(m.header.seq))
            if self.want_data:
                self.cv.notify_all()

    def on_command(self, m: msgs.MissionCommand) -> None:
        with self.cv:
            self.commands.append(m)

    def on_heartbeat(self, m: msgs.Heartbeat) -> None:
        with self.cv:
            self.hb = (int(m.header.t_sample_ns), time.monotonic_ns())

    def on_plant_event(self, m: msgs.Event) -> None:
        if m.code in ("RUN_COMPLETE", "RUN_STOPPED"):
            with self.cv:
                self.plant_done = f"{m.code}: {m.reason}"
                self.cv.notify_all()

    def on_telemetry(self, m: msgs.PmcTelemetry) -> None:
        with self.cv:
            self.rpm = list(m.impeller_speed_rpm)


# Event data keys that name a ground artifact's content hash, and the artifact they name.
ARTIFACT_KEYS = {"lut_hash": "lut", "ucbound_hash": "ucbound", "tube_hash": "tube"}


def format_hashes(artifacts: dict[str, str]) -> str:
    """`MissionStatus.content_hashes`: "lut=<sha256>;tube=<sha256>;ucbound=<sha256>" (sorted)."""
    return ";".join(f"{k}={v}" for k, v in sorted(artifacts.items()))


class FlightProcess:
    """Runs a `FlightExecutive` over a `Bus`. `run()` returns a process exit code."""

    def __init__(
        self,
        executive: FlightExecutive,
        bus: Bus,
        *,
        clock: str = "lockstep",
        duration_s: float | None = None,
        imu_wait_s: float = 0.5,
        idle_exit_s: float = 10.0,
        linger_s: float = 2.0,
        peer_timeout_s: float = 30.0,
        stop: threading.Event | None = None,
        log: Callable[[str], None] = print,
    ):
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock must be lockstep or realtime, got {clock!r}")
        self.ex = executive
        self.bus = bus
        self.lockstep = clock == "lockstep"
        self.end_ns = None if duration_s is None else int(round(duration_s * NS_PER_S))
        self.imu_wait_s = imu_wait_s
        self.idle_exit_s = idle_exit_s
        self.linger_s = linger_s
        self.peer_timeout_s = peer_timeout_s
        self.stop = stop or threading.Event()
        self.log = log
        self.stats = ProcessStats()
        self.t_ns = 0
        self.inbox = _Inbox()
        self.command_gate = CommandGate()
        self._versions_reported: set[str] = set()
        self.on_tick_result: Callable[[TickResult], None] | None = None  # tests and benches
        self._report_ns = int(round(executive.cfg.timing.report_period_s * NS_PER_S))
        self._next_report_ns = 0
        self._pub = {
            s: bus.publisher(f"flight/{s}")
            for s in ("pmc_cmd", "tick_ack", "nav", "ft_cmd", "timing", "status", "events", "target_estimate",
                      "plan", "tube")
        }
        self._plan_id = 0
        self._bound_lock = threading.Lock()
        self._bound_replies: list = []  # realtime: (reply, events) from the query thread, for the loop
        self.artifacts: dict[str, str] = {}  # ground artifact -> content hash in use, from the events
        # authenticated runs: each PMC command carries an HMAC tag the plant checks (security.py)
        auth = CommandAuthenticator.for_bus(getattr(bus, "cfg", None))
        if auth is not None:
            self._pub["pmc_cmd"].signer = auth.tag
        ib = self.inbox
        bus.subscribe("plant/clock", ib.on_tick)
        bus.subscribe("plant/imu", ib.on_imu)
        bus.subscribe("plant/localization", ib.on_pose)
        bus.subscribe("plant/heartbeat", ib.on_heartbeat)
        bus.subscribe("plant/pmc_telemetry", ib.on_telemetry)
        bus.subscribe("ground/mission_cmd", ib.on_command)
        bus.subscribe("plant/events", ib.on_plant_event)
        if executive.pipe is not None:
            bus.subscribe("plant/hazcam", ib.on_hazcam)
        bus.state_fn = self._process_state

    # ---------------------------------------------------------------- loop
    def run(self) -> int:
        self.bus.start_heartbeat()
        self._publish_events([ExecEvent(0, "info", "flight", "STARTED", self._started_text())])
        last_tick_wall = time.monotonic()
        seen_tick = False
        done_wall: float | None = None
        while not self.stop.is_set():
            with self.inbox.cv:
                self.inbox.cv.wait_for(
                    lambda: bool(self.inbox.ticks) or self.stop.is_set() or self.inbox.plant_done is not None,
                    timeout=0.05,  # the monitor sees a lost plant within its wall timeout + 50 ms
                )
                ticks, self.inbox.ticks = self.inbox.ticks, []
                done = self.inbox.plant_done
            if not ticks and done is not None:
                # Let the plant close first (a launcher that stops everything when flight exits
                # would otherwise interrupt the plant's shutdown).
                if done_wall is None:
                    done_wall = time.monotonic()
                if time.monotonic() - done_wall > self.linger_s:
                    self.log(f"flight: the plant ended the run ({done}); exiting")
                    break
                continue
            if not ticks:
                self._idle(seen_tick)
                waited = time.monotonic() - last_tick_wall
                if seen_tick and waited > self.idle_exit_s:
                    self.log(f"flight: no clock tick for {waited:.1f} s: the plant has gone; exiting")
                    break
                if not seen_tick and waited > self.peer_timeout_s:
                    self.log(f"flight: no clock tick within {self.peer_timeout_s} s; exiting")
                    return 3
                continue
            seen_tick = True
            last_tick_wall = time.monotonic()
            ticks.sort(key=lambda m: m.tick)
            if not self.lockstep and len(ticks) > 1:
                self.stats.ticks_dropped += len(ticks) - 1
                ticks = ticks[-1:]
            for tk in ticks:
                if int(tk.t_ns) < self.t_ns or (self.stats.ticks and int(tk.t_ns) == self.t_ns):
                    continue  # a duplicate or stale tick
                self._step(tk)
                if self.end_ns is not None and self.t_ns >= self.end_ns:
                    self.stop.set()
                if self.ex.mission_ended and self.ex.cfg.pipeline.exit_when_complete:
                    how = "complete" if self.ex.mission_complete else "refused"
                    self.log(f"flight: mission {how} at sim {self.t_ns / NS_PER_S:.3f} s; exiting")
                    self._publish_status(self.t_ns)
                    self.stop.set()
                    break
        self.ex.close()
        self._publish_timing(self.t_ns)
        summary = self._summary()
        self._publish_events([ExecEvent(self.t_ns, "info", "flight", "STOPPED", summary)])
        self.log(f"flight: stopped: {summary}")
        return 0

    def _step(self, tk: msgs.ClockTick) -> None:
        t = int(tk.t_ns)
        self.t_ns = t
        wq = time.perf_counter()
        if self.lockstep:
            ib = self.inbox
            want_cam = int(tk.hazcam_seq) if self.ex.pipe is not None else 0
            want_loc = int(tk.localization_seq)
            with ib.cv:
                # The IMU of this tick, and the HazCam frame and localization pose the clock names
                # (other QoS classes: Zenoh orders nothing across keys), so the data used is the
                # same whatever the transport's timing: deterministic runs stay reproducible.
                ib.want_data = True
                try:
                    ok = ib.cv.wait_for(lambda: ib.newest_imu_ns >= t and ib.hazcam_seq >= want_cam
                                        and ib.loc_seq >= want_loc, timeout=self.imu_wait_s)  # fmt: skip
                finally:
                    ib.want_data = False
            if not ok:
                self.stats.imu_wait_timeouts += 1
        w0, c0, g0 = time.perf_counter(), time.thread_time(), _gc_collections()
        self.stats.inputs_wall_s += w0 - wq
        self._drain_inputs()
        self._take_bound_replies()
        w1, c1 = time.perf_counter(), time.thread_time()
        try:
            res = self.ex.tick(t, time.monotonic_ns())
        except Exception as exc:  # noqa: BLE001 - the loop never dies on an executive error
            self.stats.loop_errors += 1
            text = traceback.format_exception_only(type(exc), exc)[-1].strip()
            res = TickResult(t, None, None, None, [ExecEvent(t, "error", "flight", "LOOP_ERROR", text)], False)
        w2, c2 = time.perf_counter(), time.thread_time()
        self._bound_query(t)
        self._put("pmc_cmd", self._pmc_msg(res.command, t) if res.command is not None else None, t)
        ack = msgs.TickAck(tick=tk.tick, t_ns=t)
        ack.header.t_sample_ns = t
        self._put("tick_ack", ack, t)
        if self.lockstep:
            self.ex.released_plant(time.monotonic_ns())
        self.stats.ticks += 1
        self._publish_telemetry(res)
        w3, c3 = time.perf_counter(), time.thread_time()
        st = self.stats
        st.inputs_wall_s += w1 - w0
        st.exec_wall_s += w2 - w1
        st.exec_cpu_s += c2 - c1
        st.publish_wall_s += w3 - w2
        if not self.lockstep and w3 - w0 > SLOW_TICK_S:
            # Where a slow realtime tick went (wall/CPU of this thread: CPU well below wall is time
            # the thread waited: for the GIL or for a core).
            self.stats.slow_ticks += 1
            parts = ((w1 - w0, c1 - c0), (w2 - w1, c2 - c1), (w3 - w2, c3 - c2))
            ms = [f"{1e3 * w:.0f}/{1e3 * c:.0f}" for w, c in parts]
            self.log(f"flight: slow tick at {t / NS_PER_S:.3f} s: inputs {ms[0]} ms, executive {ms[1]} ms, "
                     f"publish {ms[2]} ms (wall/CPU), gc collections {_gc_collections() - g0}")  # fmt: skip
        if self.on_tick_result is not None:
            self.on_tick_result(res)

    def _idle(self, plant_running: bool) -> None:
        """No tick: let the monitor see the host clock (a dead plant stops sim time in lockstep).

        Only once the plant has ticked: before its first tick it is starting up (imports, scene
        set-up, which can hold its heartbeat thread off for longer than the wall timeout on a
        loaded host), and `peer_timeout_s` bounds that wait instead."""
        self._drain_inputs()
        if not plant_running:
            return
        try:
            trips = self.ex.check_alive(time.monotonic_ns())
        except Exception:  # noqa: BLE001
            self.stats.loop_errors += 1
            return
        if trips:
            self._publish_events(trips)

    def _drain_inputs(self) -> None:
        ib = self.inbox
        with ib.cv:
            imu, ib.imu = ib.imu, []
            poses, ib.poses = ib.poses, []
            cmds, ib.commands = ib.commands, []
            hb, rpm = ib.hb, ib.rpm
            cams, ib.hazcam = ib.hazcam, []
        for cam in cams:
            try:
                cloud = unpack_f32(cam.xyz_H, (int(cam.height), int(cam.width), 3))
                self.ex.add_cloud(int(cam.header.t_sample_ns), cloud)
            except Exception:  # noqa: BLE001 - a malformed frame is dropped and counted
                self.stats.bad_frames += 1
        for m in imu:
            if m.valid:
                self.ex.add_imu(m.header.t_sample_ns, np3(m.a_C), np3(m.w_C))
        for m in poses:
            self.ex.add_pose(m.header.t_sample_ns, np3(m.p_WC), npq(m.q_WC), m.sigma_p_m, m.sigma_att_rad)
        for m in cmds:
            name = _MISSION_CMD.get(m.kind)
            refusal = None if name is not None else f"unknown mission command kind {m.kind}"
            if refusal is None:
                refusal = self.command_gate.check(m.header.source, int(m.command_id), int(m.header.t_sample_ns),
                                                  self.t_ns)
            if refusal is not None:
                self._publish_events([ExecEvent(self.t_ns, "warning", "flight", "COMMAND_REJECTED", refusal)])
            else:
                self.ex.mission_command(name, m.reason or f"ground command {m.command_id}")
        if hb is not None:
            self.ex.plant_heartbeat(*hb)
        if rpm is not None:
            self.ex.pmc_telemetry(rpm)

    # ----------------------------------------------------------- messages
    def _put(self, subject: str, msg, t_ns: int) -> None:
        if msg is None:
            return
        try:
            self._pub[subject].put(msg, t_pub_ns=t_ns)
        except Exception:  # noqa: BLE001 - a publish failure must not stop the loop
            self.stats.publish_errors += 1

    @staticmethod
    def _pmc_msg(sp: PmcSetpoint, t_ns: int) -> msgs.PmcCommand:
        m = msgs.PmcCommand(impeller_speed_rpm=float(sp.impeller_rpm), nozzle_open=[float(u) for u in sp.openings])
        m.header.t_sample_ns = t_ns
        return m

    def _publish_telemetry(self, res: TickResult) -> None:
        t = res.t_ns
        if res.control is not None:
            c = res.control
            m = msgs.ForceTorqueCommand(mode=c.mode.value, saturated=bool(c.setpoint.saturated))
            set_vec3(m.F_C, c.F_C)
            set_vec3(m.tau_C, c.tau_C)
            set_vec3(m.F_W, c.F_W)
            m.header.t_sample_ns = c.t_ns
            self._put("ft_cmd", m, t)
        if res.nav is not None:
            n = res.nav
            m = msgs.ChaserNav(source_estimator=n.source)
            set_vec3(m.p_WC, n.p_WC)
            set_vec3(m.v_WC, n.v_WC)
            set_quat(m.q_WC, n.q_WC)
            set_vec3(m.w_C, n.w_C)
            set_vec3(m.sigma_p_W, n.sigma_p)
            set_vec3(m.sigma_v_W, n.sigma_v)
            set_vec3(m.sigma_att_C, n.sigma_att)
            m.health = msgs.Health.HEALTH_VALID if n.valid else msgs.Health.HEALTH_LOST
            m.header.t_sample_ns = n.t_ns
            self._put("nav", m, t)
        self._publish_events(res.events)
        if res.outputs:
            self._publish_pipeline(res.outputs, t)
        if res.status_changed or t >= self._next_report_ns:
            self._publish_status(t)
        if t >= self._next_report_ns:
            self._publish_timing(t)
            self._next_report_ns = t + self._report_ns

    def _bound_query(self, t: int) -> None:
        """BOUND: ask ground's ucbound queryable and hand the reply (or a timeout) to the executive.

        In lockstep this blocks the tick (the plant waits for the ack, so sim time pauses while
        ground computes) and the run stays deterministic; in realtime the query waits on a
        thread of its own and the reply is handed to the executive at the first tick after it."""
        q = self.ex.take_bound_query()
        if q is None:
            return
        self.stats.bound_queries += 1
        if self.lockstep:
            reply, events = self._ask_bound(q, t)
            self._publish_events(events)
            self.ex.bound_reply(reply)
            return

        def ask():
            got = self._ask_bound(q, t)
            with self._bound_lock:
                self._bound_replies.append(got)

        threading.Thread(target=ask, name="ucbound-query", daemon=True).start()

    def _ask_bound(self, q, t: int):
        """(BoundReply, events): ground's answer to `q`, or the declared missing reply."""
        from flight.pipeline.bound_client import query_msg, reply_from_msg

        events = []
        try:
            reply = self.bus.query("ground/ucbound", query_msg(q), timeout_s=q.timeout_s)
        except Exception as exc:  # noqa: BLE001 - a failed query is a missing reply (declared fallback)
            events.append(ExecEvent(t, "warning", "flight", "UCBOUND_QUERY_ERROR", repr(exc)))
            reply = None
        return reply_from_msg(reply, q.request_id), events

    def _take_bound_replies(self) -> None:
        """Realtime: bound replies that arrived on the query thread, to the executive."""
        if not self._bound_replies:
            return
        with self._bound_lock:
            got, self._bound_replies = self._bound_replies, []
        for reply, events in got:
            self._publish_events(events)
            self.ex.bound_reply(reply)

    def _publish_pipeline(self, outputs, t: int) -> None:
        for kind, data in outputs:
            try:
                if kind == "target":
                    self._put("target_estimate", self._target_msg(data), t)
                elif kind == "plan":
                    from flight.planning.messages import plan_to_msg

                    self._plan_id += 1
                    m = plan_to_msg(data, self._plan_id)
                    m.header.t_sample_ns = int(data.t_estimate_ns)
                    self._put("plan", m, t)
                elif kind == "tube":
                    self._put("tube", self._tube_msg(data), t)
            except Exception:  # noqa: BLE001
                self.stats.publish_errors += 1

    @staticmethod
    def _target_msg(e) -> msgs.TargetEstimate:
        m = msgs.TargetEstimate(axes_found=bool(e.axes_found))
        if e.frame == "T":
            set_quat(m.q_WT, e.q_WT)
            set_vec3(m.w_T, e.w_T)
            if e.R_GP is not None:
                from scipy.spatial.transform import Rotation

                set_quat(m.q_GP, Rotation.from_matrix(e.R_GP).as_quat())
        else:
            set_quat(m.q_WG, e.q_WT)
            set_vec3(m.w_G, e.w_T)
        set_vec3(m.p_WT, e.p_WT)
        m.cov_att_T.CopyFrom(matrix(np.asarray(e.Sigma_q, float)))
        m.cov_w_T.CopyFrom(matrix(np.asarray(e.Sigma_w, float)))
        if e.J_ratios is not None:
            set_vec3(m.inertia_ratios, e.J_ratios)
        m.health = {"valid": msgs.Health.HEALTH_VALID, "degraded": msgs.Health.HEALTH_DEGRADED,
                    "lost": msgs.Health.HEALTH_LOST}.get(e.health, msgs.Health.HEALTH_UNKNOWN)  # fmt: skip
        m.header.t_sample_ns = int(e.t_ns)
        return m

    @staticmethod
    def _tube_msg(s) -> msgs.TubeStatus:
        """TubeStatus v1.1 from a `TubeSample`: every field the schema declares (tests/flight/test_tube_status.py)."""
        m = msgs.TubeStatus(tube_hash=s.tube_hash, ucbound_hash=s.ucbound_hash, feasible=bool(s.feasible),
                            margin=float(s.margin), solve_ms=float(s.solve_ms), status=s.status)  # fmt: skip
        m.z_W.extend(np.asarray(s.z_W, float).tolist())
        m.x_W.extend(np.asarray(s.x_W, float).tolist())
        m.x_ref_W.extend(np.asarray(s.x_ref_W, float).tolist())
        m.v_W.extend(np.asarray(s.v_W, float).tolist())
        m.u_W.extend(np.asarray(s.u_W, float).tolist())
        m.w_max.extend(np.asarray(s.w_max, float).tolist())
        u = np.asarray(s.u_tightened, float)
        m.u_tightened_N.extend(np.r_[u, u].tolist())
        m.tube_halfwidth.extend(np.asarray(s.tube_halfwidth, float).tolist())
        m.x_tightened.extend(np.asarray(s.x_tightened, float).tolist())
        if s.z_horizon_W is not None:
            m.z_horizon_W.extend(np.asarray(s.z_horizon_W, float).ravel().tolist())
        m.header.t_sample_ns = int(s.t_ns)
        return m

    def _version_refusals(self, t: int) -> bool:
        """Report each stream that carried a refused major version once (an event); True if any did.

        A peer speaking another major version refuses arming: its messages are never decoded."""
        refused = [subject for (subject, kind) in list(self.bus.stats.first_errors) if kind == "version"]
        for subject in refused:
            if subject not in self._versions_reported:
                self._versions_reported.add(subject)
                text = self.bus.stats.first_errors[(subject, "version")]
                self._publish_events([ExecEvent(t, "error", "flight", "VERSION_REFUSED",
                                                f"{subject}: {text}; arming refused")])  # fmt: skip
        return bool(refused)

    def _publish_status(self, t: int) -> None:
        st = self.ex.coord.status(t)
        hist = self.ex.coord.history
        version_refused = self._version_refusals(t)
        m = msgs.MissionStatus(
            state=mission_state_msg(st.state),
            previous=mission_state_msg(hist[-1].src) if hist else msgs.MissionState.MISSION_UNKNOWN,
            since_ns=st.entered_ns,
            reason=st.fault or st.last_reason,
            armed=st.state not in (State.SAFE_HOLD, State.ABORT) and self.ex.monitor.healthy and not version_refused,
            content_hashes=format_hashes(self.artifacts),
        )
        m.header.t_sample_ns = t
        self._put("status", m, t)

    def _publish_timing(self, t: int) -> None:
        m = timing_msg(self.ex.timing_report())
        m.header.t_sample_ns = t
        self._put("timing", m, t)

    def _publish_events(self, events: list[ExecEvent]) -> None:
        for e in events:
            if e.component in ("coordinator", "pipeline"):
                self.log(f"flight: {e.t_ns / NS_PER_S:.2f} s {e.code}: {e.reason[:200]}")
            m = msgs.Event(severity=_SEVERITY.get(e.severity, msgs.Severity.SEVERITY_UNKNOWN),
                           component=e.component, code=e.code, reason=e.reason)  # fmt: skip
            for k, v in e.data.items():
                m.data[str(k)] = str(v)
                if str(k) in ARTIFACT_KEYS and str(v):
                    self.artifacts[ARTIFACT_KEYS[str(k)]] = str(v)
            m.header.t_sample_ns = e.t_ns
            self._put("events", m, self.t_ns)

    # ------------------------------------------------------------- health
    def _process_state(self) -> int:
        if self.ex.watchdog.expired:
            return msgs.ProcessState.PROCESS_FAULT
        if not self.ex.monitor.healthy or self.ex.coord.state == State.SAFE_HOLD:
            return msgs.ProcessState.PROCESS_DEGRADED
        return msgs.ProcessState.PROCESS_OK

    def _started_text(self) -> str:
        t = self.ex.cfg.timing
        clock = "lockstep" if self.lockstep else "realtime"
        return (
            f"flight executive: clock {clock}, timing {t.mode}, slowdown LLP {t.llp_slowdown} "
            f"MLP {t.mlp_slowdown}; navigation: "
            + (f"pipeline, Chaser nav from {self.ex.cfg.pipeline.nav_source}, SLAM for the Target"
               if self.ex.pipe is not None else "PLACEHOLDER (IMU + localization)")
        )

    def _summary(self) -> str:
        s = self.stats
        rep = self.ex.timing_report()
        misses = {t.name: t.deadline_misses for t in rep.tasks}
        skips = {t.name: t.skipped for t in rep.tasks if t.skipped}
        degraded = {t.name: t.degraded_runs for t in rep.tasks if t.degraded_runs}
        late = {t.name: f"{t.host_late}/{t.offloaded} (max {t.max_host_late_ms:.0f} ms)" for t in rep.tasks
                if t.offloaded}  # fmt: skip
        return (
            f"{s.ticks} ticks, sim {self.t_ns / NS_PER_S:.3f} s, misses {misses}, skipped {skips}, degraded runs "
            f"{degraded}, imu waits timed out "
            f"{s.imu_wait_timeouts}, dropped {s.ticks_dropped}, errors {s.loop_errors}, "
            f"max LLP control-output age {self.ex.max_ctl_age_ns / 1e6:.0f} ms, slow ticks {s.slow_ticks}"
            + (f", MLP host results late/offloaded {late}" if late else "")
            + f", navigation {self.ex.nav.counts}"
            + (f", slam {self.ex.pipe.est.slam.counters}"
               if self.ex.pipe is not None and self.ex.mlp_host is None else "")
            + f"; loop host time: inputs {s.inputs_wall_s:.1f} s, executive {s.exec_wall_s:.1f} s "
            f"({s.exec_cpu_s:.1f} s CPU), publish {s.publish_wall_s:.1f} s"
        )


def timing_msg(rep) -> msgs.TimingReport:
    """The wire form (TimingReport v1.1, header not set) of a scheduler `TimingReport`."""
    m = msgs.TimingReport(llp_slowdown=rep.llp_slowdown, mlp_slowdown=rep.mlp_slowdown, mode=rep.mode,
                          llp_utilization=rep.llp_utilization, mlp_utilization=rep.mlp_utilization,
                          llp_cores=rep.llp_cores, mlp_cores=rep.mlp_cores)  # fmt: skip

    def ns(ms: float) -> int:
        return int(round(ms * 1e6))

    for tt in rep.tasks:
        m.tasks.add(
            name=tt.name, processor=tt.processor, period_ns=ns(tt.period_ms), budget_ns=ns(tt.budget_ms),
            runs=tt.runs, max_charged_ns=ns(tt.max_charged_ms), mean_charged_ns=ns(tt.mean_charged_ms),
            last_charged_ns=ns(tt.last_charged_ms), deadline_misses=tt.deadline_misses, overruns=tt.overruns,
            skipped=tt.skipped, errors=tt.exceptions, policy=tt.policy, max_response_ns=ns(tt.max_response_ms),
            cancelled=tt.cancelled, degraded_runs=tt.degraded_runs, gc_excluded_ns=ns(tt.gc_excluded_ms),
            releases=tt.releases, p50_charged_ns=ns(tt.p50_charged_ms), p95_charged_ns=ns(tt.p95_charged_ms),
            p50_response_ns=ns(tt.p50_response_ms), p95_response_ns=ns(tt.p95_response_ms),
            degrade_entries=tt.degrade_entries, deadline_ns=ns(tt.deadline_ms),
        )  # fmt: skip
    return m


def hold_error_m(p_WC: np.ndarray, p_hold_W: np.ndarray | None) -> float:
    """[m] distance of the Chaser from its hold point (NaN before there is one)."""
    if p_hold_W is None:
        return float("nan")
    return float(np.linalg.norm(np.asarray(p_WC, float) - p_hold_W))
