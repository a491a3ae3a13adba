"""The flight executive without I/O: components, their rate groups, and the data between them.

`FlightExecutive` owns the components (Chaser navigation filter, PD tracker / tube MPC slot,
attitude law, force allocation, coordinator, safety monitor, watchdog), declares them as
tasks of the emulated LLP and MLP (`Scheduler`), and keeps the blackboard through which task
outputs reach other tasks once they have taken effect. The process wiring (`flight/process.py`)
feeds it sensor data as it arrives and calls `tick(t_ns, wall_ns)` once per plant clock tick;
the returned `TickResult` holds the PMC command to publish (or None), and what to report.

Tasks (config `timing.tasks`):
  LLP  nav      62.5 Hz  Chaser navigation: IMU propagation, corrected by SLAM's keyframe poses or
                         the localization (`pipeline.nav_source`), late ones where they belong
  LLP  ctl      62.5 Hz  attitude law + force allocation -> PMC set point (the command re-sent
                         every tick; the 5 Hz force is held between tracker runs)
  LLP  tracker   5 Hz    station keeping (PD) / approach and MATED hold (tube MPC, pipeline)
  MLP  slam      1 Hz    Target estimate: SLAM + polhode with the pipeline, else the prior
  MLP  coordinator 10 Hz safety monitor + mission state machine (+ the pipeline's phase logic)
  MLP  planner  on demand (the pipeline's planner; without it PLAN completes on an injected event)
  MLP  slam_analysis on demand (with the pipeline and `timing.slam_analysis` task: SLAM's polhode
                         analysis, early t_GT fits and map search, queued by a keyframe and
                         released when that keyframe's output takes effect; its result is handed
                         to the first keyframe released after it has taken effect)
The slam task's degraded function is a degraded keyframe (SlamConfig.degraded: fewer points).

Realtime (`realtime=True`): the MLP's heavy tasks (slam and planner with the pipeline) return an
`Offload` and compute on one MLP host process (built from the same config), so they do not
block the LLP loop (on Astrobee the MLP is another processor). Lockstep with `mlp_process` (and
deterministic timing): the same host process computes them while the loop ticks the LLP, and the
scheduler waits for a result at the tick it takes effect (`join_at_effect`), so a run is the same
whatever the host's speed, on two host cores instead of one; otherwise everything runs on the
loop's thread.

With `pipeline.enabled` (flight/pipeline/mission.py) the phases are real: CHARACTERIZE ends on
SLAM's principal axes, PLAN on the planner's result, BOUND on the ground reply (handed in by the
process: `take_bound_query` / `bound_reply`) and the tube design, MATED after the hold.

Sensor data is used one tick after its sample time (`t_sample <= t - tick`): the plant
publishes a tick's sensors before that tick's clock message, and flight waits for the IMU of
the current tick before running it, so everything up to the previous tick has arrived
whatever the transport's interleaving. That keeps deterministic mode byte-reproducible.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from flight.config import FlightConfig
from flight.control.allocation import ForceAllocator, PmcSetpoint
from flight.control.attitude import AttitudeController
from flight.control.pd_tracker import PdTracker
from flight.estimation.chaser_nav import ChaserNavFilter, NavEstimate
from flight.executive.coordinator import Coordinator, Ev, Mode, State
from flight.executive.safety import SafetyInputs, SafetyMonitor, Watchdog
from flight.executive.scheduler import (
    LLP,
    MLP,
    SEQ,
    HostWorker,
    Offload,
    ProcessHost,
    SchedEvent,
    Scheduler,
    TaskSpec,
    TimingReport,
)
from flight.target_model import load_target_model
from interfaces.timebase import LLP_TICK_NS, s_to_ns

EVENTS_PER_KIND = 5  # scheduler events reported individually per (task, kind), then every 100th


@dataclass
class ForceCommand:
    """Tracker output: force in W, held by the LLP ctl task until the next tracker run."""

    t_ns: int
    F_W: np.ndarray  # [N]
    mode: Mode
    p_ref_W: np.ndarray  # [m]
    saturated: bool


@dataclass
class ControlOutput:
    """ctl task output: the PMC set point and the wrench it stands for."""

    t_ns: int
    setpoint: PmcSetpoint
    F_W: np.ndarray  # [N] requested force in W
    F_C: np.ndarray  # [N] requested force in C
    tau_C: np.ndarray  # [N m] requested torque in C
    pointing_err_rad: float
    mode: Mode


@dataclass
class TargetInfo:
    """slam task output (placeholder): the Target's centre of mass in W."""

    t_ns: int
    p_WT: np.ndarray  # [m]
    v_WT: np.ndarray  # [m/s]
    valid: bool
    source: str = "prior"
    estimate: Any = None  # pipeline: the full `flight.estimation.slam.TargetEstimate`
    analysis_queued: int = 0  # SLAM analyses queued for the slam_analysis task so far (its counter)


@dataclass
class CoordOutput:
    """coordinator task output: the state machine's state and the monitor's verdict."""

    t_ns: int
    state: State
    mode: Mode
    healthy: bool
    active_trips: tuple[str, ...]


@dataclass
class ExecEvent:
    """An event to publish (the shape of `msgs.Event`)."""

    t_ns: int
    severity: str  # "info", "warning", "error", "fatal"
    component: str
    code: str
    reason: str
    data: dict[str, str] = field(default_factory=dict)


@dataclass
class TickResult:
    t_ns: int
    command: PmcSetpoint | None  # None: publish nothing this tick (watchdog expired: fail silent)
    control: ControlOutput | None
    nav: NavEstimate | None
    events: list[ExecEvent]
    status_changed: bool
    outputs: list[tuple[str, Any]] = field(default_factory=list)  # pipeline: ("target"|"plan"|"tube", data)


# 2000 directions spread evenly over the sphere (Fibonacci lattice): the retreat's candidate directions.
_N_DIR = 2000
_GOLDEN = np.pi * (3.0 - np.sqrt(5.0))
_z = 1.0 - 2.0 * (np.arange(_N_DIR) + 0.5) / _N_DIR
_SPHERE_DIRECTIONS = np.column_stack([np.sqrt(1 - _z**2) * np.cos(_GOLDEN * np.arange(_N_DIR)),
                                      np.sqrt(1 - _z**2) * np.sin(_GOLDEN * np.arange(_N_DIR)), _z])  # fmt: skip


class FlightExecutive:
    """Components + scheduler + blackboard; see module docstring. No I/O, no clock reads."""

    def __init__(self, cfg: FlightConfig | None = None, realtime: bool = False,
                 cpu_clock_ns: Callable[[], int] | None = None,
                 host_clock_s: Callable[[], float] | None = None, mlp_process: bool = False):  # fmt: skip
        self.cfg = cfg = cfg or FlightConfig()
        self.realtime = realtime
        self.mlp_process = mlp_process
        self._host_clock_s = host_clock_s
        self.nav = self._build_nav(cfg)
        # With the pipeline the mission declares the start (pipeline.p_WC0 / q_WC0) and that the Chaser is
        # at rest there for nav.rest_prior_s: no force, no torque, and the filter's rest updates.
        self._rest_until_ns = s_to_ns(cfg.nav.rest_prior_s) if cfg.pipeline.enabled else 0
        self.tracker = PdTracker(cfg.station_keeping)
        self.attitude = AttitudeController(cfg.attitude)
        self.alloc = ForceAllocator(cfg.allocation)
        self.coord = Coordinator(observe_ns=s_to_ns(cfg.coordinator.observe_s), auto_start=cfg.coordinator.auto_start)
        self.target_model = load_target_model(cfg.target)  # the a-priori Target model (flight/target_model.py)
        self.monitor = SafetyMonitor(cfg.safety, geometry=self.target_model.geometry)
        self.watchdog = Watchdog(s_to_ns(cfg.safety.watchdog_timeout_s))
        self.p_WT_prior = self.target_model.p_WT_prior.copy()
        self._mate_claim_m: float | None = None  # [m] flight's estimated distance to the MP when it declared MATED
        geom = self.target_model.geometry
        self._swept_radius_m = geom.bounding_radius_m + geom.chaser_radius_m  # [m] Target sphere + Chaser's
        self.p_hold_W: np.ndarray | None = None if cfg.p_WC_hold is None else np.asarray(cfg.p_WC_hold, float)
        self._hold_here_W: np.ndarray | None = None
        self._retreat_W: np.ndarray | None = None
        self._mode_seen: Mode | None = None
        # inputs as they arrive (sample time order is restored by the nav filter)
        self._imu: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._poses: list[tuple] = []  # (t_sample_ns, p_WC, q_WC, sigma_p, sigma_att, cov or None)
        self._commands: list[tuple[str, str]] = []
        self._injected: list[tuple[Ev, str]] = []
        self.plant_hb_t_ns: int | None = None
        self.plant_hb_wall_ns: int | None = None
        self.pmc_rpm: np.ndarray | None = None  # actual impeller speeds from telemetry (reported)
        self._events: list[ExecEvent] = []
        self._event_counts: dict[tuple[str, str], int] = {}
        self._status_changed = True
        self._tracker_stale = False
        self._t_ns = 0
        self.max_ctl_age_ns = 0  # [ns] worst age of the LLP control output seen at a tick (reported)
        self._wall_ns: int | None = None
        self._tick_wall_ns: int | None = None  # host time of the last plant clock tick (the plant was alive)
        # Plug-in points for the later issues (each called inside its task, so it is charged):
        self.planner_fn: Callable[[int], Any] | None = None  # planner: t -> plan (MLP, on demand)
        self.slam_fn: Callable[[int], TargetInfo | None] | None = None  # SLAM: t -> Target estimate
        # tube MPC: (t, nav, mode, p_ref_W) -> ForceCommand; the PD law stays its degraded fallback
        self.tracker_fn: Callable[[int, NavEstimate, Mode, np.ndarray], ForceCommand | None] | None = None
        self._build_scheduler(cpu_clock_ns)
        fc = cfg.faults
        if fc.stall_task and fc.stall_s > 0:
            self.sched.inject_stall(fc.stall_task, s_to_ns(fc.stall_at_s), s_to_ns(fc.stall_s))
        if cfg.tracker == "tube_mpc":
            self._install_tube_mpc()
        # The rendezvous pipeline (flight/pipeline/): SLAM, characterisation, plan, bound, approach.
        # host_clock_s only reports the planner's solve time (it decides nothing).
        self.pipe = None
        if cfg.pipeline.enabled:
            from flight.pipeline.mission import MissionPipeline

            self.pipe = MissionPipeline(self, host_clock_s)

    # ------------------------------------------------------------------ wiring
    def _build_scheduler(self, cpu_clock_ns) -> None:
        tc = self.cfg.timing
        t = tc.tasks

        def spec(name, proc, tcfg, fn, degraded=None, on_effect=None):
            return TaskSpec(
                name=name, processor=proc, period_ns=s_to_ns(tcfg.period_s), budget_ns=s_to_ns(tcfg.budget_s),
                policy=tcfg.policy, fn=fn, degraded_fn=degraded, fixed_cost_ns=int(round(tcfg.fixed_cost_ms * 1e6)),
                degraded_cost_ns=int(round(tcfg.degraded_cost_ms * 1e6)), degrade_cycles=tcfg.degrade_cycles,
                deadline_ns=s_to_ns(tcfg.deadline_s), recover_below=tcfg.recover_below, on_effect=on_effect,
            )  # fmt: skip

        # SLAM's heavy analyses as their own MLP task (TimingConfig.slam_analysis), with the pipeline only.
        self._analysis_task = self.cfg.pipeline.enabled and tc.analysis_in_task()
        self._analysis_released: list[int] = []  # analysis seqs taken effect, for the next keyframe
        self._analysis_done = 0  # highest analysis seq taken effect
        tasks = [
            spec("nav", LLP, t.nav, self._task_nav, self._task_nav_degraded),
            spec("ctl", LLP, t.ctl, self._task_ctl),
            spec("tracker", LLP, t.tracker, self._task_tracker, self._task_tracker_degraded),
            spec("slam", MLP, t.slam, self._task_slam, self._task_slam_degraded,
                 self._slam_effect if self._analysis_task else None),  # fmt: skip
            spec("coordinator", MLP, t.coordinator, self._task_coordinator),
            spec("planner", MLP, t.planner, self._task_planner),
        ]
        if self._analysis_task:
            tasks.append(spec("slam_analysis", MLP, t.slam_analysis, self._task_slam_analysis,
                              on_effect=self._analysis_effect))  # fmt: skip
        kw = {} if cpu_clock_ns is None else {"cpu_clock_ns": cpu_clock_ns}
        self.mlp_host = None
        self._host_ready = None
        lockstep_join = (not self.realtime and self.mlp_process and self.cfg.pipeline.enabled
                         and tc.mode == "deterministic")  # fmt: skip
        if (self.realtime or lockstep_join) and self.cfg.pipeline.enabled:
            # A process of its own: a host thread would share the GIL with the LLP loop, and one
            # long call inside SLAM or the planner holds it (the loop stalled in realtime).
            from flight.pipeline.mission import MlpCompute

            # Niced below the loop and batch (`ProcessHost`): it must not take the LLP's core (realtime),
            # nor delay the lockstep chain's wake-ups (at nice 0 flight's median clock->ack went from
            # 0.3-0.5 ms to 2.1 ms at load 11-17, the scheduler's wake-up granularity against a CPU hog).
            nice = 5
            # Lockstep: forked now, before the bus's threads exist, with the pipeline imported (a spawned
            # host imports it again: 4.5-4.7 s more start-up at load 12); realtime: spawned when first used.
            method = "fork" if lockstep_join else "spawn"
            self.mlp_host = ProcessHost(MlpCompute, (self.cfg, self._host_clock_s), name="flight-mlp-host", nice=nice,
                                        start_method=method)  # fmt: skip
            if lockstep_join:
                self._host_ready = self.mlp_host.start()
        elif self.realtime:
            self.mlp_host = HostWorker("mlp-host")
        if self.mlp_host is not None:
            kw.update(workers={MLP: self.mlp_host}, wait_for_workers=False, join_at_effect=lockstep_join)
        self.sched = Scheduler(tasks, mode=tc.mode, llp_slowdown=tc.llp_slowdown, mlp_slowdown=tc.mlp_slowdown,
                               llp_cores=tc.llp_cores, mlp_cores=tc.mlp_cores, **kw)  # fmt: skip

    def wait_ready(self, timeout_s: float) -> bool:
        """Lockstep with an MLP host process: wait until it has built its state (False: not within
        the timeout, or failed), so that its start-up does not compete with the first ticks."""
        job = self._host_ready
        return job is None or (job.wait(timeout_s) and job.ok)

    def close(self) -> None:
        """End the MLP host (thread or process), after the computation it is running (lockstep: its
        results are not waited for any more, so it is ended within 0.2 s)."""
        if self.mlp_host is not None:
            self.mlp_host.close(timeout_s=1.0 if self.realtime else 0.2)

    def _install_tube_mpc(self) -> None:
        """Station keeping with the tube MPC: a constant reference at the hold point."""
        from flight.control.mpc import TubeMpc
        from flight.control.tube import tighten

        r = tighten(self.cfg.mpc.tube, np.asarray(self.cfg.hold_w_max, float))
        mpc = TubeMpc(self.cfg.mpc, r if r.feasible else None)
        if mpc.design is None:
            self._event("error", "executive", "TUBE_INFEASIBLE", f"station-keeping tube: {r.reason}; using PD")
            return
        N = mpc.N
        u_ref = np.zeros((N, 3))

        def track(t_ns: int, nav: NavEstimate, mode: Mode, p_ref: np.ndarray) -> ForceCommand:
            x_ref = np.tile(np.r_[p_ref, 0.0, 0.0, 0.0], (N + 1, 1))
            out = mpc.step(t_ns, np.r_[nav.p_WC, nav.v_WC], x_ref, u_ref)
            for e in out.events:
                self._event("warning", "tube_mpc", e.code.upper(), e.detail)
            return ForceCommand(t_ns, out.u_W, mode, p_ref.copy(), out.status != "ok")

        self.mpc = mpc
        self.tracker_fn = track

    # ------------------------------------------------------------------ inputs
    def add_imu(self, t_sample_ns: int, a_C: np.ndarray, w_C: np.ndarray) -> None:
        self._imu.append((int(t_sample_ns), np.asarray(a_C, float), np.asarray(w_C, float)))
        if self.pipe is not None:
            self.pipe.add_imu(t_sample_ns, a_C, w_C)

    def add_cloud(self, t_sample_ns: int, cloud_H) -> None:
        """A HazCam cloud (organized (H, W, 3) float32 in H); only the pipeline's SLAM uses it."""
        if self.pipe is not None:
            self.pipe.add_cloud(int(t_sample_ns), cloud_H)

    @property
    def mission_complete(self) -> bool:
        return self.pipe is not None and self.pipe.complete

    @property
    def mission_ended(self) -> bool:
        """Complete, or refused and held (the flight process may end)."""
        return self.pipe is not None and self.pipe.ended

    def take_bound_query(self):
        """The ground uncertainty-bound query to send now (None: nothing to ask)."""
        return None if self.pipe is None else self.pipe.take_bound_query()

    def bound_reply(self, reply) -> None:
        """The ground reply (or the process's timeout reply), taken by the next coordinator run."""
        if self.pipe is not None:
            self.pipe.bound_reply(reply)

    def add_pose(self, t_sample_ns: int, p_WC, q_WC, sigma_p: float = 0.0, sigma_att: float = 0.0) -> None:
        """A map-based localization pose (the plant's stand-in). With nav_source "slam" it goes to SLAM's
        Chaser chain (SlamConfig.localization), whose keyframe poses then correct the navigation."""
        if self.pipe is not None and self.cfg.pipeline.nav_source == "slam":
            self.pipe.add_localization(int(t_sample_ns), p_WC, q_WC)
            return
        self._poses.append((int(t_sample_ns), np.asarray(p_WC, float), np.asarray(q_WC, float), sigma_p, sigma_att,
                            None))  # fmt: skip

    def add_slam_pose(self, t_sample_ns: int, p_WC, q_WC, cov) -> None:
        """SLAM's keyframe Chaser pose with its covariance (6, 6) [attitude in C, position in W], for the
        navigation (nav_source "slam"): taken by the next nav run, at its sample time."""
        self._poses.append((int(t_sample_ns), np.asarray(p_WC, float), np.asarray(q_WC, float), 0.0, 0.0,
                            np.asarray(cov, float)))  # fmt: skip

    def plant_heartbeat(self, t_sample_ns: int, wall_ns: int) -> None:
        self.plant_hb_t_ns = int(t_sample_ns)
        self.plant_hb_wall_ns = int(wall_ns)

    def pmc_telemetry(self, impeller_rpm) -> None:
        self.pmc_rpm = np.asarray(impeller_rpm, float)

    def mission_command(self, name: str, reason: str = "ground") -> None:
        """start / abort / reobserve / resume; taken by the coordinator task at its next run."""
        self._commands.append((name, reason))

    def inject_event(self, event: Ev | str, reason: str) -> None:
        """A pipeline event from a component not wired yet (CHARACTERIZED, PLAN_READY, ...)."""
        self._injected.append((Ev(event), reason))

    # ------------------------------------------------------------------- step
    def tick(self, t_ns: int, wall_ns: int | None = None) -> TickResult:
        """Run one LLP tick: due tasks, outputs that took effect, the command to publish."""
        self._t_ns = t_ns
        self._wall_ns = wall_ns
        if wall_ns is not None:
            self._tick_wall_ns = wall_ns
        self.sched.tick(t_ns)
        self._collect_sched_events()
        # The LLP control loop is supervised every tick (outside the emulated processors, as
        # `check_alive`): the 10 Hz coordinator alone could miss a stall of a few periods.
        ctl_t0 = self.sched.output_time("ctl")
        if ctl_t0 is not None:
            self.max_ctl_age_ns = max(self.max_ctl_age_ns, t_ns - ctl_t0)
        self.monitor.check_loop(t_ns, ctl_t0)
        self._take_trips(t_ns, self.monitor.healthy)
        # Watchdog: serviced only while the executive itself is healthy (monitor fresh, LLP not
        # stalled, plant there). Mission faults put the Chaser in SAFE_HOLD with it still serviced.
        co: CoordOutput | None = self.sched.output("coordinator")
        co_t = self.sched.output_time("coordinator")
        fresh = (
            co is not None
            and co_t is not None
            and t_ns - co_t <= 3 * s_to_ns(self.cfg.timing.tasks.coordinator.period_s)
        )
        bad = {"loop_stall", "plant_lost"}
        was_expired = self.watchdog.expired
        if fresh and not bad & (set(co.active_trips) | set(self.monitor.active)):
            self.watchdog.kick(t_ns)
        expired = self.watchdog.check(t_ns)
        if expired and not was_expired:
            self._event("fatal", "watchdog", "WATCHDOG_EXPIRED", "not serviced: propulsion commands inhibited")
        elif was_expired and not expired:
            self._event("info", "watchdog", "WATCHDOG_SERVICED", "serviced again: commands resume")
        ctl: ControlOutput | None = self.sched.output("ctl")
        ctl_t = self.sched.output_time("ctl")
        cmd: PmcSetpoint | None
        if expired:
            cmd = None
        elif ctl is None or ctl_t is None or t_ns - ctl_t > s_to_ns(self.cfg.safety.stall_fatal_s):
            cmd = self.alloc.allocate(np.zeros(3), np.zeros(3))  # nozzles closed, impellers at speed
        else:
            cmd = ctl.setpoint
        ev, self._events = self._events, []
        changed, self._status_changed = self._status_changed, False
        outs: list = []
        if self.pipe is not None:
            outs, self.pipe.outputs = self.pipe.outputs, []
        return TickResult(t_ns, cmd, ctl, self.sched.output("nav"), ev, changed, outs)

    def timing_report(self) -> TimingReport:
        return self.sched.report(self._t_ns)

    # ------------------------------------------------------------------- tasks
    def _task_nav_degraded(self, t_ns: int) -> NavEstimate | None:
        return self._task_nav(t_ns, coarse=True)

    @staticmethod
    def _build_nav(cfg: FlightConfig) -> ChaserNavFilter:
        """The navigation filter. With the pipeline it starts at the declared start pose, at rest, at t = 0:
        with SLAM's poses unaided by the map-based localization its frame is SLAM's (whose prior sits on that
        same pose), else the map's W (where the placement's accuracy applies: the campaigns place the Chaser up
        to 10 cm off its declared start). Without the pipeline it starts on the first localization pose."""
        nc, pc = cfg.nav, cfg.pipeline
        if not pc.enabled:
            return ChaserNavFilter(nc, source="imu_ekf+localization")
        nav = ChaserNavFilter(nc, source=f"imu_ekf+{pc.nav_source}")
        if pc.nav_source == "slam" and not cfg.slam.localization.enabled:
            # SLAM's frame is its own first keyframe, which its prior puts on the declared start
            nav.start(0, pc.p_WC0, pc.q_WC0, nc.slam_start_pos_sigma, nc.slam_start_att_sigma, nc.start_vel_sigma)
        else:
            nav.start(0, pc.p_WC0, pc.q_WC0, nc.init_pos_sigma, nc.init_att_sigma, nc.start_vel_sigma)
        return nav

    def at_rest(self, t_ns: int) -> bool:
        """Inside the declared rest at the start: flight commands neither force nor torque."""
        return t_ns < self._rest_until_ns

    def _task_nav(self, t_ns: int, coarse: bool = False) -> NavEstimate | None:
        cutoff = t_ns - LLP_TICK_NS
        keep_i, keep_p = [], []
        for s in self._imu:
            (self.nav.add_imu(*s) if s[0] <= cutoff else keep_i.append(s))
        for s in self._poses:
            if s[0] > cutoff:
                keep_p.append(s)
            elif s[5] is not None:
                self.nav.add_pose(s[0], s[1], s[2], cov=s[5])
            else:
                self.nav.add_pose(*s[:5])
        self._imu, self._poses = keep_i, keep_p
        est = self.nav.step(cutoff, coarse=coarse, at_rest=self.at_rest(cutoff))
        if est is not None and self.pipe is not None:
            self.pipe.nav_history.append(est)  # the pipeline places HazCam clouds at their time
        settled = est is not None and float(np.max(est.sigma_p)) <= self.cfg.station_keeping.settle_sigma_m
        if est is not None and self.p_hold_W is None and est.valid and settled and not self.at_rest(t_ns):
            self.p_hold_W = est.p_WC.copy()
            self._event(
                "info",
                "executive",
                "HOLD_POINT",
                f"station keeping at {np.round(est.p_WC, 3).tolist()} m",
                {"p_W": ",".join(repr(float(v)) for v in est.p_WC)},
            )
        return est

    def _fresh_nav(self, t_ns: int) -> NavEstimate | None:
        """The navigation estimate fit for control: finite, not stale, its position sigma within the
        monitor's nav_pos_sigma_max (beyond it no force is steered on it: the Chaser drifts, not driven)."""
        nav: NavEstimate | None = self.sched.output("nav")
        if nav is None or not nav.valid or t_ns - nav.t_ns > s_to_ns(self.cfg.safety.nav_stale_s):
            return None
        if float(np.max(nav.sigma_p)) > self.cfg.safety.nav_pos_sigma_max:
            return None
        return nav

    def _target(self) -> TargetInfo:
        tgt: TargetInfo | None = self.sched.output("slam")
        if tgt is None:
            return TargetInfo(0, self.p_WT_prior, np.zeros(3), True)
        return tgt

    def _reference(self, mode: Mode, nav: NavEstimate) -> np.ndarray:
        if mode != self._mode_seen:
            self._mode_seen = mode
            self._hold_here_W = nav.p_WC.copy()
            self._retreat_W = self._retreat_point(nav.p_WC, self._target().p_WT)
        if mode == Mode.HOLD_HERE:
            # Holding still inside the keep-out radius of a tumbling Target is not safe (campaign
            # case 4: its panel struck a Chaser holding beside it): there SAFE_HOLD backs off as ABORT.
            if np.linalg.norm(self._hold_here_W - self._target().p_WT) < self.cfg.safety.keepout_radius_m:
                return self._retreat_W
            return self._hold_here_W
        if mode == Mode.RETREAT:
            return self._retreat_W
        # HOLD_STANDOFF, and TRACK_PLAN / HOLD_MATE until the tube MPC and planner are wired:
        return self.p_hold_W

    def _retreat_point(self, p_WC: np.ndarray, p_WT: np.ndarray) -> np.ndarray:
        """Where to back off to (ABORT; SAFE_HOLD inside the keep-out radius): inside the JEM box the Chaser's
        centre may occupy (`mpc.tube.p_max_W_m` less `coordinator.wall_margin_m`) and outside the sphere the
        tumbling Target sweeps (its bounding radius, the Chaser's, and the margin), at least
        `abort_retreat_m` from the Target, in the direction nearest to straight away from it; without such a
        point, the box point farthest from the Target. Why: 1.5 m straight out went 0.47 m through the floor
        (case study); clipped into the box instead, it held 0.78 m from a Target whose panel reaches ~1 m,
        and the panel struck it (held-out case 15)."""
        half = np.asarray(self.cfg.mpc.tube.p_max_W_m, float) - self.cfg.coordinator.wall_margin_m
        r = np.asarray(p_WC, float) - p_WT
        away = r / n if (n := float(np.linalg.norm(r))) > 1e-6 else np.array([0.0, 1.0, 0.0])
        reach = max(self.cfg.coordinator.abort_retreat_m, self._swept_radius_m + self.cfg.coordinator.wall_margin_m)
        pts = p_WT + reach * _SPHERE_DIRECTIONS
        inside = np.all(np.abs(pts) <= half, axis=1)
        if np.any(inside):
            cand = np.flatnonzero(inside)
            return pts[cand[np.argmax(_SPHERE_DIRECTIONS[cand] @ away)]]
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        return corners[np.argmax(np.linalg.norm(corners - p_WT, axis=1))]

    def _mode(self) -> Mode:
        co: CoordOutput | None = self.sched.output("coordinator")
        return co.mode if co is not None else Mode.HOLD_STANDOFF

    def _task_tracker(self, t_ns: int, degraded: bool = False) -> ForceCommand | None:
        nav = self._fresh_nav(t_ns)
        mode = self._mode()
        if nav is None:
            return ForceCommand(t_ns, np.zeros(3), mode, np.full(3, np.nan), False)
        if self.p_hold_W is None or self.at_rest(t_ns):  # navigation not settled yet, or the declared rest:
            return ForceCommand(t_ns, np.zeros(3), mode, np.full(3, np.nan), False)  # no force
        if self.pipe is not None and mode in (Mode.TRACK_PLAN, Mode.HOLD_MATE) and not degraded:
            fc = self.pipe.track(t_ns, nav, mode)
            if fc is not None:
                return fc
        p_ref = self._reference(mode, nav)
        if self.tracker_fn is not None and not degraded:
            return self.tracker_fn(t_ns, nav, mode, p_ref)
        out = self.tracker.step(t_ns, nav.p_WC, nav.v_WC, p_ref)
        return ForceCommand(t_ns, out.F_W, mode, p_ref.copy(), out.saturated)

    def _task_tracker_degraded(self, t_ns: int) -> ForceCommand | None:
        # The PD law: the cheap fallback the tube MPC degrades to (and the placeholder until then).
        return self._task_tracker(t_ns, degraded=True)

    def _task_ctl(self, t_ns: int) -> ControlOutput | None:
        nav = self._fresh_nav(t_ns)
        fc: ForceCommand | None = self.sched.output("tracker")
        mode = self._mode()
        if nav is None or self.at_rest(t_ns):
            # no attitude knowledge, or the declared rest: closed nozzles (the tracker asks for no force)
            sp = self.alloc.allocate(np.zeros(3), np.zeros(3))
            return ControlOutput(t_ns, sp, np.zeros(3), np.zeros(3), np.zeros(3), float("nan"), mode)
        fc_t = self.sched.output_time("tracker")
        stale = fc is None or fc_t is None or t_ns - fc_t > 3 * s_to_ns(self.cfg.timing.tasks.tracker.period_s)
        if stale and fc is not None and not self._tracker_stale:
            self._event("warning", "executive", "TRACKER_STALE", "5 Hz force older than 3 periods: no force")
        self._tracker_stale = stale and fc is not None
        F_W = np.zeros(3) if stale else fc.F_W  # zero-order hold of the 5 Hz force, within limits
        tgt = self._target()
        att = self.attitude.step(t_ns, nav.q_WC, nav.w_C, nav.p_WC, tgt.p_WT, nav.v_WC, tgt.v_WT)
        R_WC = Rotation.from_quat(nav.q_WC).as_matrix()
        F_C = R_WC.T @ F_W
        # Allocated at the impeller set point, not the telemetered speed: telemetry arrives
        # asynchronously, and using it would make deterministic runs depend on the transport.
        sp = self.alloc.allocate(F_C, att.tau_C)
        return ControlOutput(t_ns, sp, F_W, F_C, att.tau_C, att.err_rad, mode)

    def _task_slam_degraded(self, t_ns: int) -> TargetInfo | Offload:
        return self._task_slam(t_ns, degraded=True)

    def _task_slam(self, t_ns: int, degraded: bool = False) -> TargetInfo | Offload:
        if self.pipe is not None:
            return self._keyframe_offload(self.pipe.task_slam(t_ns), degraded)
        if self.slam_fn is not None:
            return self.slam_fn(t_ns)
        # PLACEHOLDER until the SLAM issue lands: the configured prior of the Target's centre.
        return TargetInfo(t_ns, self.p_WT_prior.copy(), np.zeros(3), True, "prior")

    def _keyframe_offload(self, off: Offload, degraded: bool) -> Offload:
        """The pipeline's keyframe prefixed with `Slam.prepare_keyframe` (degraded or not, the analysis
        results taken effect, where analyses run), on the same state: here, or on the MLP host."""
        if not isinstance(off, Offload):
            return off
        released, self._analysis_released = tuple(self._analysis_released), []
        args = (degraded, released, self._analysis_task)
        slam = self.pipe.est.slam
        compute0, apply0 = off.compute, off.apply

        def compute():
            slam.prepare_keyframe(*args)
            return compute0()

        def apply(r):
            info = apply0(r)
            if info is not None:
                info.analysis_queued = int(r[0].counters.get("analysis_queued", 0))
            return info

        remote = None if off.remote is None else (SEQ, (("est.slam.prepare_keyframe", args), off.remote))
        return Offload(compute, apply, remote)

    def _task_slam_analysis(self, t_ns: int) -> Offload:
        """The oldest queued SLAM analysis (its result stays in the estimator; the output is its seq)."""
        slam = self.pipe.est.slam
        return Offload(slam.run_analysis, remote=("est.slam.run_analysis", ()))

    def _request_analysis(self, queued: int, t_ns: int) -> None:
        if queued > self._analysis_done and not self.sched.running("slam_analysis"):
            self.sched.request("slam_analysis", t_ns)

    def _slam_effect(self, info: TargetInfo, t_ns: int) -> None:
        """A keyframe took effect: a job it queued is released as the slam_analysis task."""
        self._request_analysis(info.analysis_queued, t_ns)

    def _analysis_effect(self, done, t_ns: int) -> None:
        """An analysis took effect: the next keyframe applies it; a further queued one is released."""
        if done.kind:
            self._analysis_released.append(int(done.seq))
        self._analysis_done = max(self._analysis_done, int(done.seq))
        info = self.sched.output("slam")
        if info is not None:
            self._request_analysis(info.analysis_queued, t_ns)

    def _task_planner(self, t_ns: int) -> Any:
        if self.pipe is not None:
            return self.pipe.task_planner(t_ns)
        return None if self.planner_fn is None else self.planner_fn(t_ns)

    def _safety_inputs(self, t_ns: int, plant_only: bool = False) -> SafetyInputs:
        c = self.coord
        plant = dict(
            plant_hb_t_ns=self.plant_hb_t_ns if self.realtime else t_ns,  # lockstep: sim age not meaningful
            plant_hb_wall_ns=max((w for w in (self.plant_hb_wall_ns, self._tick_wall_ns) if w is not None),
                                 default=None),
        )  # fmt: skip
        if plant_only:
            return SafetyInputs(**plant)
        nav: NavEstimate | None = self.sched.output("nav")
        tgt = self._target()
        est = getattr(tgt, "estimate", None)
        in_T = est is not None and getattr(est, "frame", "") == "T" and getattr(est, "axes_found", False)
        q_T, w_T = (est.q_WT, est.w_T) if in_T else (None, None)
        p_TM = getattr(est, "p_TM", None) if in_T else None
        mp_sigma0 = mp_rate = None
        if in_T and getattr(est, "Sigma_q", None) is not None and getattr(est, "Sigma_w", None) is not None:
            lever = float(np.linalg.norm(self.target_model.p_T_MP))
            mp_sigma0 = lever * float(np.sqrt(max(np.max(np.linalg.eigvalsh(est.Sigma_q)), 0.0)))
            mp_rate = lever * float(np.sqrt(max(np.max(np.linalg.eigvalsh(est.Sigma_w)), 0.0)))
        if nav is None and c.state == State.IDLE:
            # Before the first localization fix (~2 Hz) nothing moves and no estimate is expected:
            # the monitor's "no estimate since start" clock starts when the first one is due.
            self.monitor._t0_ns = t_ns
        return SafetyInputs(
            nav_t_ns=None if nav is None else nav.t_ns,
            p_WC=None if nav is None else nav.p_WC,
            v_WC=None if nav is None else nav.v_WC,
            q_WC=None if nav is None else nav.q_WC,
            pos_sigma_m=None if nav is None else float(np.max(nav.sigma_p)),
            nav_aided_t_ns=None if nav is None else nav.t_aided_ns,
            target_t_ns=tgt.t_ns if self.sched.output("slam") is not None else None,
            p_WT=tgt.p_WT,
            q_WT=q_T,
            w_T=w_T,
            p_TM=p_TM,
            target_mp_sigma0_m=mp_sigma0,
            target_mp_sigma_rate_m_s=mp_rate,
            need_target=c.state in (State.APPROACH, State.MATED),
            approach=c.state in (State.APPROACH, State.MATED),
            ctl_output_t_ns=self.sched.output_time("ctl"),
            **plant,
        )

    def _take_trips(self, t_ns: int, healthy: bool) -> None:
        for trip in self.monitor.drain_trips():
            sev = {"fatal": "error", "warn": "warning", "cleared": "info"}[trip.severity]
            code = f"TRIP_{trip.kind.upper()}" if not trip.cleared else "TRIP_CLEARED"
            self._event(sev, "safety", code, trip.reason, {"kind": trip.kind})
            if trip.severity == "fatal":
                self.coord.handle(t_ns, Ev.FAULT, f"{trip.kind}: {trip.reason}", healthy)
        self._transition_events()

    def _transition_events(self) -> None:
        for tr in self.coord.drain_transitions():
            self._status_changed = True
            sev = "error" if tr.dst == State.SAFE_HOLD else "warning" if tr.dst == State.ABORT else "info"
            data = {"from": tr.src.value, "event": tr.event.value}
            if tr.dst == State.MATED and self._mate_claim_m is not None:
                data["mate_claim_m"] = f"{self._mate_claim_m:.5f}"  # [m] estimated distance to the MP
            self._event(sev, "coordinator", tr.dst.value, tr.reason, data)

    def released_plant(self, wall_ns: int) -> None:
        """Flight acknowledged its tick at host time `wall_ns`: in lockstep the plant cannot tick before
        that, so the wall-clock plant_lost age counts from here (time flight itself spent in the tick,
        e.g. joining the MLP host, is not the plant's silence)."""
        if self._tick_wall_ns is None or wall_ns > self._tick_wall_ns:
            self._tick_wall_ns = int(wall_ns)

    def check_alive(self, wall_ns: int) -> list[ExecEvent]:
        """Between ticks (none arriving): the monitor on the host clock, for a lost plant.

        Sim time stands still in lockstep when the plant dies, so only this check sees it. It
        runs outside the emulated processors (the executive's own supervision), and checks the
        plant only: when it runs depends on the host, which must not change a deterministic run."""
        self._wall_ns = wall_ns
        x = self._safety_inputs(self._t_ns, plant_only=True)
        healthy = self.monitor.check_plant(self._t_ns, wall_ns, x)
        self._take_trips(self._t_ns, healthy)
        ev, self._events = self._events, []
        return ev

    def _task_coordinator(self, t_ns: int) -> CoordOutput:
        c = self.coord
        healthy = self.monitor.step(t_ns, self._wall_ns, self._safety_inputs(t_ns))
        self._take_trips(t_ns, healthy)
        for name, reason in self._commands:
            if not c.command(t_ns, name, reason, healthy):
                self._event("warning", "coordinator", "COMMAND_REJECTED", c.rejected[-1].reason, {"command": name})
        self._commands = []
        for ev, reason in self._injected:
            if not c.handle(t_ns, ev, reason, healthy):
                self._event("warning", "coordinator", "EVENT_REJECTED", c.rejected[-1].reason, {"event": ev.value})
        self._injected = []
        if self.pipe is not None:
            self.pipe.coordinate(t_ns, healthy)
            m = self.pipe.mate_error(t_ns) if c.state == State.APPROACH else None
            # reached: within mate_tol_m of the MP and moving with it (mate_vel_tol_m_s)
            dist = None if m is None or m[1] > self.cfg.pipeline.mate_vel_tol_m_s else m[0]
            c.step(t_ns, healthy, dist, self.cfg.pipeline.mate_tol_m)
            if c.state == State.MATED and dist is not None and self._mate_claim_m is None:
                self._mate_claim_m = float(dist)  # flight's own estimate, compared with truth by the evaluator
        else:
            c.step(t_ns, healthy)
        if c.state == State.PLAN and self.planner_fn is not None:
            self.sched.request("planner", t_ns)
        self._transition_events()
        return CoordOutput(t_ns, c.state, c.mode(), healthy, tuple(sorted(self.monitor.active)))

    # ------------------------------------------------------------------ events
    def _event(self, severity: str, component: str, code: str, reason: str, data: dict | None = None) -> None:
        self._events.append(ExecEvent(self._t_ns, severity, component, code, reason, dict(data or {})))

    def _collect_sched_events(self) -> None:
        for e in self.sched.drain_events():
            self._sched_event(e)

    def _sched_event(self, e: SchedEvent) -> None:
        key = (e.task, e.kind)
        n = self._event_counts.get(key, 0) + 1
        self._event_counts[key] = n
        if n <= EVENTS_PER_KIND or n % 100 == 0:
            sev = {"exception": "error", "deadline_miss": "error", "recovered": "info"}.get(e.kind, "warning")
            self._events.append(ExecEvent(e.t_ns, sev, f"sched.{e.task}", e.kind.upper(), e.detail, {"count": str(n)}))
