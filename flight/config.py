"""Flight configuration: the top-level `FlightConfig` and the executive's own sub-configs.

Built from the `flight:` section of a scenario with `interfaces.config.build(FlightConfig,
data, "flight")`; the scenario's top-level `timing:` section (`--set timing.llp_slowdown=20`)
is built into `FlightConfig.timing` by `flight_config_from_scenario`. Defaults are the
paper's and Astrobee's values. The tube MPC (`flight/control/config.py`), the planner
(`flight/planning/config.py`) and SLAM (`flight/estimation/config.py`) own their configs;
they are composed here as `mpc`, `planner` and `slam`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, make_dataclass
from pathlib import Path
from typing import Any

from flight.control.config import TubeMpcConfig
from flight.estimation.config import SlamConfig
from flight.planning.config import PlannerConfig
from flight.target_model import TargetModelConfig
from interfaces.config import ConfigError, build, nonneg, pos, within

REPO_ROOT = Path(__file__).resolve().parents[1]
ASTROBEE_YAML = REPO_ROOT / "assets" / "astrobee.yaml"

POLICY_CHOICES = ("skip_next", "hold_last", "degrade")


@dataclass
class TaskConfig:
    """One task's declaration: period (0 = on demand), budget, overrun policy, fixed cost
    (flight/executive/scheduler.py says what each policy does)."""

    period_s: float = field(default=0.016, metadata=nonneg("s"))
    budget_s: float = field(default=0.008, metadata=pos("s"))
    policy: str = field(default="skip_next", metadata={"choices": POLICY_CHOICES})
    # Deterministic mode: host-equivalent CPU cost per run, multiplied by the slowdown.
    fixed_cost_ms: float = field(default=0.1, metadata=nonneg("ms"))
    degraded_cost_ms: float = field(default=0.05, metadata=nonneg("ms"))
    degrade_cycles: int = field(default=5, metadata={"range": (1, None)})
    # Policy degrade: the task returns to nominal only when a degraded run's charge x the nominal/degraded
    # ratio seen at the entry predicts a nominal run below this fraction of the budget; else it stays
    # degraded for degrade_cycles more releases (0: back to nominal after degrade_cycles regardless).
    recover_below: float = field(default=0.0, metadata=within(0.0, 1.0, ""))
    # [s] relative deadline, 0 = the period (on demand: the budget). Longer than the period: a job may
    # overlap its next release, which is then skipped (counted), and only a job later than this misses.
    deadline_s: float = field(default=0.0, metadata=nonneg("s"))


def _task_config(name: str, period_s, budget_s, policy, cost_ms, degraded_ms=0.05, cycles=5, recover_below=0.0):
    """A TaskConfig subclass whose defaults are one task's, so that a scenario (or `--set
    timing.tasks.slam.budget_s=0.9`) overriding some keys keeps that task's other values."""
    defaults = dict(period_s=period_s, budget_s=budget_s, policy=policy, fixed_cost_ms=cost_ms,
                    degraded_cost_ms=degraded_ms, degrade_cycles=cycles, recover_below=recover_below)  # fmt: skip
    base = {f.name: f for f in fields(TaskConfig)}
    own = [(k, base[k].type, field(default=v, metadata=base[k].metadata)) for k, v in defaults.items()]
    cls = make_dataclass(name, own, bases=(TaskConfig,))
    cls.__doc__ = f"TaskConfig with the defaults of the {name.removesuffix('TaskConfig').lower()} task."
    cls.__module__ = __name__
    return cls


# Deterministic fixed costs (host-equivalent, before the slowdown): tracker 7.2 ms is the paper's MPC
# time (4.4.4), slam 80 ms its factor-graph update (4.4.2), planner 1.12 s its mean plan time (4.4.3);
# nav, ctl and coordinator are about this code's measured medians; slam_analysis 300 ms a polhode
# analysis with its geometry check (measured 240-370 ms host).
NavTaskConfig = _task_config("NavTaskConfig", 0.016, 0.006, "degrade", 0.15, 0.1, 5)
CtlTaskConfig = _task_config("CtlTaskConfig", 0.016, 0.008, "skip_next", 0.40)
TrackerTaskConfig = _task_config("TrackerTaskConfig", 0.2, 0.100, "degrade", 7.2, 0.1, 5)
SlamTaskConfig = _task_config("SlamTaskConfig", 1.0, 0.800, "degrade", 80.0, 50.0, 10, 0.9)
CoordinatorTaskConfig = _task_config("CoordinatorTaskConfig", 0.1, 0.050, "skip_next", 0.2)
PlannerTaskConfig = _task_config("PlannerTaskConfig", 0.0, 30.0, "skip_next", 1120.0)
SlamAnalysisTaskConfig = _task_config("SlamAnalysisTaskConfig", 0.0, 10.0, "skip_next", 300.0)


@dataclass
class TasksConfig:
    """The rate groups. LLP: nav (IMU propagation, 62.5 Hz, as Astrobee's EKF runs on the LLP),
    ctl (attitude + allocation + command re-send, 62.5 Hz), tracker (tube MPC / PD placeholder,
    5 Hz). MLP: slam (1 Hz keyframes), coordinator with the safety monitor (10 Hz), planner (on
    demand), slam_analysis (on demand, with `timing.slam_analysis` "task": SLAM's polhode
    analysis, early t_GT fits and map search, off the keyframe). A period that is not a multiple
    of the 16 ms tick releases at the first tick at or after each nominal release time.

    slam's policy is degrade: a keyframe charged above its budget makes the next ones degraded
    keyframes (fewer points, no loop closure, a windowed graph update: SlamConfig.degraded), until a
    degraded keyframe predicts a nominal one below recover_below x budget (scaled by the ratio seen
    when it degraded). Measured on a replayed case study (load ~5): a nominal keyframe (analyses in
    their own task) 70 / 118 ms host median at 60-120 / 120-240 s and growing with the graph, a
    degraded one ~50-55 ms throughout. Without the pipeline the slam task is the Target prior."""

    nav: NavTaskConfig = field(default_factory=NavTaskConfig)
    ctl: CtlTaskConfig = field(default_factory=CtlTaskConfig)
    tracker: TrackerTaskConfig = field(default_factory=TrackerTaskConfig)
    slam: SlamTaskConfig = field(default_factory=SlamTaskConfig)
    coordinator: CoordinatorTaskConfig = field(default_factory=CoordinatorTaskConfig)
    planner: PlannerTaskConfig = field(default_factory=PlannerTaskConfig)
    slam_analysis: SlamAnalysisTaskConfig = field(default_factory=SlamAnalysisTaskConfig)

    def validate(self) -> None:
        for name in TASK_NAMES:
            tc = getattr(self, name)
            p = tc.period_s
            if 0.0 < p < 0.016:
                raise ConfigError(f"timing.tasks.{name}.period_s", f"{p} s is shorter than the 16 ms LLP tick")
            if p > 0 and 0 < tc.deadline_s < p:
                raise ConfigError(f"timing.tasks.{name}.deadline_s", f"{tc.deadline_s} s is shorter than the period")


@dataclass
class TimingConfig:
    """ARM-slowdown emulation (README, Timing; flight/executive/scheduler.py).

    `measured`: each run is charged its host thread CPU time x the processor's slowdown, in sim
    time; `deterministic`: the fixed costs of `tasks` (bit-exact runs, for regression tests).
    Cores: each emulated processor schedules its tasks over this many cores (global fixed
    priority). Astrobee's MLP is a quad-core ARM board (its LLP runs the control loop on one
    core); the default of 1 is the single-core emulation the deterministic runs were made with."""

    mode: str = field(default="measured", metadata={"choices": ("measured", "deterministic")})
    llp_slowdown: float = field(default=10.0, metadata=within(1e-3, 1e6, ""))
    mlp_slowdown: float = field(default=10.0, metadata=within(1e-3, 1e6, ""))
    llp_cores: int = field(default=1, metadata=within(1, 64, "1"))
    mlp_cores: int = field(default=1, metadata=within(1, 64, "1"))
    # Where SLAM's heavy analyses run (the polhode analysis with its geometry check, the early t_GT fits,
    # the map search: 0.25-0.6 s host each, 2.5-6 s charged at 10x, against the keyframe's 1 s period):
    # "task": queued by the keyframe for the MLP task slam_analysis (on demand, its own budget), their
    # results applied at the first keyframe after they take effect; "keyframe": inside the keyframe that
    # starts them (what `rdv replay --run estimation` re-runs); "auto": task when measured, else keyframe.
    slam_analysis: str = field(default="auto", metadata={"choices": ("auto", "task", "keyframe")})
    tasks: TasksConfig = field(default_factory=TasksConfig)
    report_period_s: float = field(default=1.0, metadata=pos("s"))
    # Lockstep, deterministic mode, `rdv flight`: the MLP's heavy tasks on a host process in parallel
    # with the LLP loop, joined when their results take effect ("process"), or on the loop ("inline").
    lockstep_mlp: str = field(default="process", metadata={"choices": ("process", "inline")})

    def analysis_in_task(self) -> bool:
        """Whether SLAM's analyses run as the slam_analysis task (`slam_analysis`, "auto" resolved)."""
        return self.slam_analysis == "task" or (self.slam_analysis == "auto" and self.mode == "measured")


@dataclass
class AttitudeConfig:
    """Pointing law: +x of C on the Target's centre of mass (flight/control/attitude.py)."""

    tau_max_C: tuple[float, float, float] = (0.0452, 0.0216, 0.0257)  # [N m] per axis of C
    J_C: tuple[float, float, float] = (0.153, 0.143, 0.162)  # [kg m^2] diagonal inertia of C
    omega_n: float = field(default=0.6, metadata=pos("rad/s"))  # closed-loop natural frequency
    zeta: float = field(default=0.9, metadata=pos(""))
    w_max: float = field(default=0.08, metadata=pos("rad/s"))  # rate limit of the outer loop


@dataclass
class StationKeepingConfig:
    """Position PD placeholder for the tube MPC (flight/control/pd_tracker.py)."""

    mass_kg: float = field(default=9.58, metadata=pos("kg"))
    omega_n: float = field(default=0.35, metadata=pos("rad/s"))
    zeta: float = field(default=1.0, metadata=pos(""))
    f_max_W: float = field(default=0.2, metadata=pos("N"))  # norm limit on the commanded force
    v_max: float = field(default=0.1, metadata=pos("m/s"))  # per-axis speed limit (paper 2.3)
    # Without a configured hold point, hold where navigation puts C once its position sigma
    # has settled below this (before that, no force: the Chaser starts at rest). Above the floor of the poses
    # that correct it (nav.slam_pos_sigma_floor 1 cm): at 8 mm, with SLAM's poses every 2-3 s (30x slowdown) the
    # estimate never settled and the Chaser never held.
    settle_sigma_m: float = field(default=0.012, metadata=pos("m"))


@dataclass
class AllocationConfig:
    """Force/torque to PMC command (flight/control/allocation.py), from assets/astrobee.yaml."""

    astrobee_yaml: str = "assets/astrobee.yaml"  # relative to the repository root
    impeller_speed: str = field(default="nominal", metadata={"choices": ("quiet", "nominal", "aggressive")})
    torque_weight: float = field(default=10.0, metadata=pos(""))  # torque rows vs force rows in the fit


@dataclass
class NavConfig:
    """Chaser navigation for control (flight/estimation/chaser_nav.py): the IMU error-state EKF,
    corrected by SLAM's keyframe poses or by the localization stand-in (`pipeline.nav_source`).

    IMU densities default to the Epson M-G362 facts of assets/astrobee.yaml; the localization
    sigmas are used when a pose message carries none."""

    accel_noise: float = field(default=9.8067e-4, metadata=pos("m/s^2/sqrt(Hz)"))
    gyro_noise: float = field(default=3.4907e-5, metadata=pos("rad/s/sqrt(Hz)"))
    accel_bias_walk: float = field(default=2.9238e-5, metadata=pos("m/s^3/sqrt(Hz)"))
    gyro_bias_walk: float = field(default=1.4083e-6, metadata=pos("rad/s^2/sqrt(Hz)"))
    loc_pos_sigma: float = field(default=0.01, metadata=pos("m"))
    loc_att_sigma: float = field(default=0.01, metadata=pos("rad"))
    # The declared start (pipeline.p_WC0 / q_WC0, at rest) in the map's W: the placement's accuracy, the
    # same as SLAM's prior on it (slam.graph.prior_p_WC_sigma_m / prior_att_WC_sigma_rad).
    init_pos_sigma: float = field(default=0.05, metadata=pos("m"))
    init_att_sigma: float = field(default=0.02, metadata=pos("rad"))
    init_vel_sigma: float = field(default=0.01, metadata=pos("m/s"))  # a re-start on a pose: velocity unknown
    start_vel_sigma: float = field(default=0.002, metadata=pos("m/s"))  # the declared start: at rest
    # With nav_source "slam" the navigation frame is SLAM's, which its prior puts on the same declared
    # start pose: the start is off it only by SLAM's re-estimate of its first keyframe (measured, case
    # study: 0.2 cm, 0.2 mrad at 4.8 s).
    slam_start_pos_sigma: float = field(default=0.005, metadata=pos("m"))
    slam_start_att_sigma: float = field(default=0.005, metadata=pos("rad"))
    # SLAM's Chaser pose covariance (without its prior's part, when no map-based localization aids it) is
    # floored here. Measured against truth on replayed tuning cases 9 and 12 (map-aided): attitude error
    # median 0.50-0.53 deg, p95 0.70-0.93 deg, where SLAM's own sigma said ~0.15 deg; position 1.5 cm median
    # (3-D). Floors of per-axis sigmas that match: 6 mrad, 1 cm. At 2 mrad the navigation refused SLAM's
    # poses for their attitude and restarted (tuning case 12).
    slam_pos_sigma_floor: float = field(default=0.01, metadata=pos("m"))
    slam_att_sigma_floor: float = field(default=0.006, metadata=pos("rad"))
    init_accel_bias_sigma: float = field(default=2.0e-3, metadata=pos("m/s^2"))
    init_gyro_bias_sigma: float = field(default=2.0e-3, metadata=pos("rad/s"))  # Epson: 0.1 deg/s
    gate_chi2: float = field(default=30.0, metadata=pos(""))  # 6-dof innovation gate
    max_gated: int = field(default=6, metadata={"range": (1, None)})  # consecutive rejections -> reinit
    # Inputs kept for measurements that arrive late (SLAM's poses take effect ~1 s after their sample
    # time: the slam task's emulated cost); older ones are dropped and counted.
    history_s: float = field(default=4.0, metadata=pos("s"))
    # The mission declares the Chaser at rest for the first rest_prior_s (it is placed at rest, and SLAM
    # calibrates its IMU biases over the same 5 s, slam.imu.rest_init_s): flight commands neither force
    # nor torque then, and every rest_update_s the filter takes zero velocity and zero rate (the mean
    # gyro reading is its bias). Sigmas: what air currents could do to a Chaser left alone.
    rest_prior_s: float = field(default=5.0, metadata=nonneg("s"))
    rest_update_s: float = field(default=0.1, metadata=pos("s"))
    rest_speed_sigma: float = field(default=0.001, metadata=pos("m/s"))
    rest_rate_sigma: float = field(default=2.0e-5, metadata=pos("rad/s"))
    rest_gate_chi2: float = field(default=22.5, metadata=pos(""))  # 6 dof, p = 0.999


@dataclass
class SafetyConfig:
    """Fault monitor and watchdog thresholds (flight/executive/safety.py)."""

    nav_stale_s: float = field(default=0.5, metadata=pos("s"))  # no navigation estimate (IMU or nav task stopped)
    nav_pos_sigma_max: float = field(default=0.10, metadata=pos("m"))
    # In APPROACH/MATED the Chaser is centimetres from the Target (0.15 m at the MP): an estimate with a
    # larger position sigma than this steers it blind; back off instead (the slam case study coasted 24 s
    # on the IMU, its error reached 46 cm and it struck a wall after the late SAFE_HOLD at 10 cm sigma).
    approach_nav_sigma_max_m: float = field(default=0.03, metadata=pos("m"))
    # No accepted absolute pose (nor rest update) for this long, by sample time: the IMU alone is
    # steering. SLAM's poses come at 1 Hz, ~1 s late (their age runs 1-2 s); the localization's declared
    # dropouts (bursts of mean 1.5 s) last 10 s with probability ~5e-4 per burst (the case study at 5 s
    # tripped on a 5.0 s burst at 96.5 s); 10 s on the Epson's 0.1 mg/sqrt(Hz) alone is ~2 cm of position.
    nav_unaided_s: float = field(default=10.0, metadata=pos("s"))
    # The same in APPROACH and MATED: there the HazCam goes blind by design (its near clip is 0.2 m, SLAM's
    # range gate 0.3 m: case study, SLAM's last cloud 8 s before MATED, none through the 10 s hold), so
    # navigation coasts on the IMU until the mission ends. Its position sigma then grows to
    # nav_pos_sigma_max in ~25 s (measured, case study), which this matches.
    nav_unaided_approach_s: float = field(default=25.0, metadata=pos("s"))
    target_stale_s: float = field(default=3.0, metadata=pos("s"))
    # A Target estimate older than target_stale_s is still fit to steer on while its predicted error at
    # the mating point stays small: the tumble is predicted by the estimate's own motion model, its error
    # growing as |p_T_MP| (attitude sigma + rate sigma x age). The slam task's output on the loaded MLP
    # comes every 1-3.1 s (measured timing, case study, 300-330 s); by the filter's own rate sigma (~0.05 deg/s
    # at characterisation) its prediction 3 s ahead moves ~1.6 mm at the 0.6 m MP lever, yet the age alone
    # tripped SAFE_HOLD on it. Never older than
    # target_stale_max_s, whatever the sigma (a model error grows faster than the sigma says).
    target_predict_sigma_max_m: float = field(default=0.01, metadata=pos("m"))
    target_stale_max_s: float = field(default=10.0, metadata=pos("s"))
    heartbeat_timeout_s: float = field(default=1.0, metadata=pos("s"))  # plant application heartbeat
    # No plant heartbeat and no clock tick for this long (wall clock; a tick proves the plant alive):
    # with flight's 50 ms idle poll a frozen plant is seen within the 0.5 s stale budget.
    heartbeat_wall_timeout_s: float = field(default=0.4, metadata=pos("s"))
    # LLP control output age, checked every LLP tick: warn, then SAFE_HOLD (a 300 ms stall of the
    # 62.5 Hz loop trips: 0.25 s is 15 missed periods; the plant's PMC timeout is 2 s)
    stall_warn_s: float = field(default=0.1, metadata=pos("s"))
    stall_fatal_s: float = field(default=0.25, metadata=pos("s"))
    keepout_radius_m: float = field(default=1.0, metadata=pos("m"))  # outside APPROACH/MATED
    approach_keepout_radius_m: float = field(default=0.45, metadata=pos("m"))  # until the Target is known in T
    # APPROACH/MATED with the Target's attitude in T: the predicted Chaser sphere to the a-priori surface. The
    # Chaser holding the MP is 0.15 m from the bus face; the MP estimate is good to ~2 cm (case study).
    approach_keepout_clearance_m: float = field(default=0.03, metadata=within(-0.1, 1.0, "m"))
    keepout_horizon_s: float = field(default=3.0, metadata=nonneg("s"))
    watchdog_timeout_s: float = field(default=0.5, metadata=pos("s"))

    def validate(self) -> None:
        if self.stall_warn_s >= self.stall_fatal_s:
            raise ConfigError("flight.safety.stall_warn_s", f"must be below stall_fatal_s ({self.stall_fatal_s} s)")


TASK_NAMES = ("nav", "ctl", "tracker", "slam", "coordinator", "planner", "slam_analysis")


@dataclass
class FlightFaultsConfig:
    """Faults injected in flight itself (issue 9, scenario 9); none by default.

    `stall_task` stalls once: its first release at or after `stall_at_s` (sim time) is charged
    `stall_s` more on its emulated processor, in sim time, in either timing mode (deterministic)."""

    stall_task: str = field(default="", metadata={"choices": ("", *TASK_NAMES)})
    stall_at_s: float = field(default=0.0, metadata=nonneg("s"))
    stall_s: float = field(default=0.0, metadata=within(0.0, 60.0, "s"))


@dataclass
class CoordinatorConfig:
    """Mission state machine timing (flight/executive/coordinator.py)."""

    observe_s: float = field(default=120.0, metadata=pos("s"))  # paper 4.4.2
    auto_start: bool = False  # start OBSERVE at t = 0 without a ground command
    mated_tol_m: float = field(default=0.02, metadata=pos("m"))
    abort_retreat_m: float = field(default=1.5, metadata=pos("m"))  # distance from the Target after ABORT
    wall_margin_m: float = field(default=0.1, metadata=nonneg("m"))  # a retreat point stays this far inside the walls


@dataclass
class BoundConfig:
    """BOUND phase: the ground uncertainty-bound query and the tube design (paper 3.4-3.5)."""

    sigma: float = field(default=3.0, metadata=pos(""))  # confidence level the tube is designed for
    sigma_levels: tuple[float, ...] = (3.0, 2.0, 1.0)  # table asked of ground (the declared fallbacks)
    n_trials: int = field(default=1000, metadata={"range": (1, 10_000_000)})
    inertia_rel_sigma: float = field(default=0.0, metadata=nonneg(""))
    timeout_s: float = field(default=120.0, metadata=pos("s"))  # wall-clock wait for the ground reply
    # Declared fallback when ground does not answer (or answers ok=false): this conservative
    # W bound [p (3) m, v (3) m/s per MPC step]; an empty tuple re-observes instead.
    fallback_w_max: tuple[float, ...] = (0.01, 0.01, 0.01, 0.003, 0.003, 0.003)


@dataclass
class PipelineConfig:
    """The rendezvous pipeline (flight/pipeline/): SLAM, characterisation, plan, bound, approach.

    Off by default (the executive then runs its placeholders: Target prior, injected events).
    `nav_source` picks what corrects the Chaser's IMU navigation for control (flight/estimation/chaser_nav.py):
    "slam" (SLAM's keyframe Chaser poses, 1 Hz, in SLAM's frame, the one the Target is estimated in) or
    "localization" (the plant's stand-in for Astrobee's map-based localization, a sensor option). Either
    way the filter starts at p_WC0 / q_WC0 at rest. SLAM always estimates the Target."""

    enabled: bool = False
    nav_source: str = field(default="slam", metadata={"choices": ("slam", "localization")})
    p_WC0: tuple[float, float, float] = (0.0, 0.75, 0.0)  # [m] declared Chaser start (SLAM's prior, nav's start)
    q_WC0: tuple[float, float, float, float] = (0.0, 0.0, -0.7071067811865476, 0.7071067811865476)
    characterize_timeout_s: float = field(default=60.0, metadata=pos("s"))  # no axes by then: re-observe
    lut_path: str = ""  # relative to the repository root; "" = cold start (declared, an event)
    lut_sha256: str = ""  # expected content hash of the LUT ("" = accept the file's own hash)
    # The approach starts at least this long after the plan request: the planner's response
    # time on the loaded MLP plus the ground bound round trip (the start delays are offset by it).
    plan_lead_s: float = field(default=75.0, metadata=nonneg("s"))
    bound: BoundConfig = field(default_factory=BoundConfig)
    # Start check (flight/pipeline/mission.py): this long before the plan's start, the plan re-rotated under
    # the newest Target estimate is clipped into the MPC's nominal box (as the MPC clips its reference); if,
    # where it is clipped, the Chaser sphere would come closer to the Target than replan_min_clearance_m, the
    # plan is made again from the newest estimate (event PLAN_STALE), at most max_replans times per
    # characterisation, then the pipeline re-observes instead of starting. Campaign case 3 (a tumble about
    # T y, the intermediate axis, whose prediction errors grow e-fold in ~27 s): the plan made 93 s before its
    # start, under the estimate 10 s before the start, was clipped by up to 7 cm where it passes 3 cm from the
    # Target: the clipped path went 2 cm into it and the Chaser touched the bus. Leaving the box alone is not
    # the test: case 4's plans were clipped by 0.25-0.35 m but 0.38 m from the Target, and it mated.
    replan_check_lead_s: float = field(default=10.0, metadata=nonneg("s"))
    replan_min_clearance_m: float = field(default=0.05, metadata=nonneg("m"))  # 0 = no check
    # ... or when the re-rotated plan leaves the box by more than this, wherever it is clipped: clipped by 0.73 m
    # (tuning case 13, its estimate turned since the plan), the reference was no longer a path the dynamics
    # could follow (every solve without its terminal equality), and the Chaser struck the wall 20 s into the
    # approach. Case 4's plans, clipped by 0.25-0.35 m, mated.
    replan_max_box_excess_m: float = field(default=0.45, metadata=nonneg("m"))
    max_replans: int = field(default=2, metadata=within(0, 100, "1"))
    # Online reference updates (flight/pipeline/approach_task.py): 1 = each SLAM estimate as is
    # (the paper); a < 1 = constant-gain filter, each reference jump shrunk to about a.
    reference_update_gain: float = field(default=1.0, metadata=within(0.01, 1.0, ""))
    # Tumble filter (flight/pipeline/tumble_filter.py, with model_refinement): the refined keyframe
    # poses are measurements of one torque-free trajectory (known inertia) and a CoM at rest.
    tumble_filter: bool = False
    # The refinement's attitude covariance times this is the filter's measurement covariance:
    # measured on plant data, the refined attitude errors (1-3 deg, correlated over keyframes) are
    # ~10x the fit's own sigma (median NEES ~200 for 3 dof), so 100.
    filter_meas_scale: float = field(default=100.0, metadata=pos(""))
    filter_q_w: float = field(default=1e-10, metadata=nonneg("rad^2/s^3"))  # rate random walk
    filter_sigma_p_m: float = field(default=0.01, metadata=pos("m"))  # one refined CoM, 1-sigma
    # The filter also estimates the inertia (moments and axes, from flight.target's declared accuracy of
    # J_T): a 5 % moment error turns a 60 s prediction tens of degrees (flight/pipeline/tumble_filter.py).
    filter_estimate_inertia: bool = True
    # ... and where the model's origin is from the CoM it turns about (flight.target.com_sigma_m's prior): the
    # mating point and the keep-out surface are placed from the CoM by it.
    filter_estimate_com_offset: bool = True
    # A keyframe without a new Target observation (the HazCam's 0.2 m near clip empties the clouds at the
    # mating point) takes the filter's prediction, health DEGRADED, while its attitude sigma is below this. 0 = off.
    filter_coast_max_sigma_deg: float = field(default=2.0, metadata=within(0.0, 30.0, "deg"))
    # The labelling test about T x (flight/pipeline/estimation_task.py, RX_T): the known geometry cannot tell
    # the Target from itself turned 180 deg about T x, its dynamics can. A second tumble filter runs on the
    # measurements so turned; its labelling is taken when the log-likelihood ratio of the two filters'
    # innovations reaches this, the one in use kept at minus this. The characterisation waits for it. 0 = off.
    # Replayed on campaign sessions (cases 3, 4, 8, 11 at a348a66) it decided right in all four (three kept, one
    # turned), 45-73 keyframes after the filter's start (|ratio| 15); the wrong one's ratio then runs to hundreds.
    filter_x_turn_llr: float = field(default=15.0, metadata=nonneg(""))
    # CHARACTERIZED waits for this many filter updates on the current track (its start-up
    # corrections are not the characterised state's error); the characterize timeout still applies.
    characterize_min_updates: int = field(default=20, metadata=within(0, 1000, "1"))
    # [s] The offset between the reference (plan rotated by the newest estimate) and the Chaser at
    # the approach start is faded out over this time (flight/pipeline/approach_task.py); then the
    # first online update is an ordinary one and the bound query's initial covariances are the
    # measured update covariances. 0 = the offset is a jump at the first step (the paper).
    start_fade_s: float = field(default=0.0, metadata=nonneg("s"))
    # Model-based refinement of SLAM's Target pose: the observed points aligned to the known
    # geometry (flight/pipeline/estimation_task.py); its fit covariance replaces Sigma_q.
    model_refinement: bool = False
    mate_tol_m: float = field(default=0.03, metadata=pos("m"))  # estimated distance to the MP at the end
    # ... and the estimated speed relative to the MP: the mission's definition of reaching it is position and
    # velocity (the planner's end condition; the evaluator's 1 cm/s). Flight's velocity estimate errs by 3-4 mm/s
    # (median against truth), so 5 mm/s by the estimate. Without it, MATED was declared at 3 cm while closing at
    # 11 mm/s in truth (the short case study, 6585716).
    mate_vel_tol_m_s: float = field(default=0.005, metadata=pos("m/s"))
    mate_wait_s: float = field(default=20.0, metadata=nonneg("s"))  # after the plan's end, then SAFE_HOLD
    mated_hold_s: float = field(default=10.0, metadata=nonneg("s"))  # hold at the MP, then mission complete
    exit_when_complete: bool = True  # the flight process ends after MATED + hold (rdv run then ends)
    # A phase failing this many times for the same reason (no feasible plan, cannot characterise the
    # Target, the tube beyond the Chaser's authority) refuses the mission instead of re-observing
    # again: event MISSION_REFUSED with the reason, SAFE_HOLD, then the flight process ends. 0 = never.
    refuse_after_failures: int = field(default=2, metadata=within(0, 100, "1"))


@dataclass
class FlightConfig:
    """Everything the flight process needs."""

    seed: int = 0
    timing: TimingConfig = field(default_factory=TimingConfig)
    attitude: AttitudeConfig = field(default_factory=AttitudeConfig)
    station_keeping: StationKeepingConfig = field(default_factory=StationKeepingConfig)
    allocation: AllocationConfig = field(default_factory=AllocationConfig)
    nav: NavConfig = field(default_factory=NavConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    faults: FlightFaultsConfig = field(default_factory=FlightFaultsConfig)
    coordinator: CoordinatorConfig = field(default_factory=CoordinatorConfig)
    # The a-priori Target model (flight/target_model.py): geometry, inertia and the prior on its
    # position, used until SLAM estimates it. Every flight consumer reads it from there.
    target: TargetModelConfig = field(default_factory=TargetModelConfig)
    # The standoff hold point of C in W [m] (None: hold where navigation first puts C).
    p_WC_hold: tuple[float, float, float] | None = None
    # The 5 Hz LLP force law: "pd" (placeholder station keeping) or "tube_mpc" (the tube MPC of
    # flight/control/mpc.py on a constant hold reference, with the PD law as its degraded fallback).
    tracker: str = field(default="pd", metadata={"choices": ("pd", "tube_mpc")})
    # Disturbance bound the station-keeping tube is designed for, [p (3) m, v (3) m/s] per step.
    hold_w_max: tuple[float, float, float, float, float, float] = field(
        default=(0.005, 0.005, 0.005, 0.001, 0.001, 0.001), metadata=nonneg("m, m/s")
    )
    mpc: TubeMpcConfig = field(default_factory=TubeMpcConfig)  # flight/control/config.py
    planner: PlannerConfig = field(default_factory=PlannerConfig)  # flight/planning/config.py
    slam: SlamConfig = field(default_factory=SlamConfig)  # flight/estimation/config.py
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)  # flight/pipeline/


# Keys that held the a-priori Target model before it had one place (flight.target).
MOVED_KEYS = {
    ("p_WT_prior",): "flight.target.p_WT_prior_m",
    ("pipeline", "J_T"): "flight.target.J_T",
    ("slam", "J_T"): "flight.target.J_T",
    ("slam", "geometry_file"): "flight.target.geometry_file",
    ("slam", "graph", "prior_p_WT_m"): "flight.target.p_WT_prior_m",
    ("slam", "graph", "prior_p_WT_sigma_m"): "flight.target.p_WT_prior_sigma_m",
}


def _refuse_moved(flight: dict[str, Any]) -> None:
    for path, new in MOVED_KEYS.items():
        node: Any = flight
        for key in path:
            node = node.get(key) if isinstance(node, dict) else None
            if node is None:
                break
        else:
            raise ConfigError("flight." + ".".join(path), f"moved: the a-priori Target model is set in {new}")


def flight_config_from_scenario(raw: dict[str, Any]) -> FlightConfig:
    """FlightConfig from a scenario tree: the `flight` section, `timing` from the top level, `seed`.
    Nothing of the `plant` section is read: flight knows the Target only through `flight.target`."""
    flight = dict(raw.get("flight") or {})
    if "timing" in flight:
        raise ConfigError("flight.timing", "set the emulated processors in the top-level 'timing' section")
    _refuse_moved(flight)
    cfg = build(FlightConfig, flight, "flight")
    cfg.timing = build(TimingConfig, raw.get("timing") or {}, "timing")
    if "seed" in raw and "seed" not in flight:
        cfg.seed = int(raw["seed"])
    return cfg
