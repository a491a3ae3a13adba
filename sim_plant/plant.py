"""The plant: Target tumble, Chaser rigid body, propulsion, IMU, HazCam, localization and the
workspace truth checks composed on one integer-nanosecond clock. No I/O, no clock reads.

Timing (LLP tick = 16 ms): the plant holds its state at time t. `step(t, cmd)` takes the PMC
command received at t, advances everything to t + tick and returns the outputs *at t + tick*:
the IMU sample (every tick; specific force = mean over the tick just simulated, rate at the
tick), a HazCam frame at the first tick at or after each 1/rate boundary (0, 200 ms, 400 ms, ...:
208, 400, 608, 800 ms, stamped with that tick's time, the true sample time), a localization
pose likewise at its rate, PMC telemetry, the truth and events. `output()` gives the outputs
at the current time without stepping (t = 0 at start).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from interfaces.timebase import LLP_TICK_NS, NS_PER_S

from .assets import AstrobeeFacts, TargetGeometry, load_astrobee, load_target_geometry
from .chaser import ChaserBody
from .config import PlantConfig
from .faults import SensorFaults
from .hazcam import HazCam, HazCamFrame
from .imu import ImuModel, ImuSample
from .localization import LocalizationPose, LocalizationStandIn
from .model_error import draw_true_target
from .propulsion import PmcCommand, PmcTelemetry, PropulsionModule
from .scripted import ScriptedMotion, Segment
from .tumble import TargetTumble
from .workspace import ClearanceReport, PlantEvent, Workspace


class RateSchedule:
    """Due at the first tick at or after each multiple of `period_ns` (starting at 0)."""

    def __init__(self, period_ns: int):
        self.period = int(period_ns)
        self.next = 0

    def due(self, t_ns: int) -> bool:
        if t_ns >= self.next:
            self.next = (t_ns // self.period + 1) * self.period
            return True
        return False


@dataclass(frozen=True)
class TruthState:
    """Exact state of both bodies (evaluation only; flight must not read it)."""

    t_ns: int
    p_WC: np.ndarray
    v_WC: np.ndarray
    q_WC: np.ndarray
    w_C: np.ndarray
    specific_force_C: np.ndarray  # [m/s^2] mean over the last tick
    F_C: np.ndarray  # [N] applied over the last tick (propulsion)
    tau_C: np.ndarray  # [N m]
    F_dist_W: np.ndarray  # [N] disturbance over the last tick
    p_WT: np.ndarray
    v_WT: np.ndarray
    q_WT: np.ndarray
    w_T: np.ndarray
    clearance: ClearanceReport
    accel_bias_C: np.ndarray  # IMU truth biases of the latest sample
    gyro_bias_C: np.ndarray
    p_T_MP: np.ndarray  # [m] the true mating point in T (the Target as built)
    model_geometry_error_m: float  # [m] the largest geometry error of the Target as built (model_error)


@dataclass
class PlantOutput:
    t_ns: int
    truth: TruthState
    pmc: PmcTelemetry
    imu: ImuSample | None = None
    hazcam: HazCamFrame | None = None
    localization: LocalizationPose | None = None
    events: list[PlantEvent] = field(default_factory=list)
    late: list[tuple[str, Any]] = field(default_factory=list)  # injected delays: (sensor, sample)


class Plant:
    """Composition of the plant's components. Inputs: `step(t_ns, pmc_command | None)`.
    Outputs: `PlantOutput`. State: the components' states and the sim time `t_ns`."""

    def __init__(
        self,
        cfg: PlantConfig | None = None,
        astrobee: AstrobeeFacts | None = None,
        geometry: TargetGeometry | None = None,
        tick_ns: int = LLP_TICK_NS,
    ):
        self.cfg = cfg = cfg or PlantConfig()
        self.facts = astrobee or load_astrobee(cfg.astrobee_file)
        self.nominal_geometry = geometry or load_target_geometry(cfg.target_file)
        tc = cfg.target
        self.true_target = draw_true_target(self.nominal_geometry, np.asarray(tc.inertia_T_kgm2, float),
                                            np.asarray(tc.p_WT0_m, float), tc.model_error, cfg.seed)  # fmt: skip
        self.geometry = self.true_target.geometry  # the Target as built: ray cast and collided
        self.tick_ns = int(tick_ns)
        self.dt_s = self.tick_ns / NS_PER_S
        self.t_ns = 0
        # independent seeded streams, fixed order
        ss = np.random.SeedSequence(cfg.seed).spawn(5)  # the first four as before the fault stream
        rng_imu, rng_cam, rng_loc, rng_dist, rng_faults = (np.random.default_rng(s) for s in ss)
        self.rng_dist = rng_dist

        self.target = TargetTumble(
            self.true_target.J_T,
            np.asarray(tc.q_WT0),
            np.radians(np.asarray(tc.w_T0_deg_s)),
            self.true_target.p_WT0,
            np.asarray(tc.v_WT0_m_s),
            max_step_s=tc.max_step_s,
        )
        cc = cfg.chaser
        self.chaser = ChaserBody(
            self.facts.mass if cc.mass_kg is None else cc.mass_kg,
            self.facts.inertia_C if cc.inertia_C_kgm2 is None else np.asarray(cc.inertia_C_kgm2),
            np.asarray(cc.p_WC0_m),
            np.asarray(cc.q_WC0),
            np.asarray(cc.v_WC0_m_s),
            np.asarray(cc.w_C0_rad_s),
        )
        pc = cfg.propulsion
        self.propulsion = PropulsionModule(
            self.facts.propulsion,
            timeout_s=pc.timeout_s,
            spinup_time_constant_s=pc.spinup_time_constant_s,
            max_speed_rpm=pc.max_impeller_speed_rpm,
            initial_speed_rpm=pc.initial_impeller_speed_rpm,
            idle_speed_rpm=pc.idle_impeller_speed_rpm,
            thrust_scale=pc.thrust_scale,
            set_points_only=pc.set_points_only,
        )
        ic, fi = cfg.imu, self.facts.imu

        def pick(v, default):
            return default if v is None else v

        a0 = pick(ic.accel_bias0_std, fi.accel_bias_instability)
        g0 = pick(ic.gyro_bias0_std, fi.gyro_bias_instability)
        self.imu = ImuModel(
            self.dt_s,
            rng_imu,
            accel_noise_density=pick(ic.accel_noise_density, fi.accel_noise_density) if ic.noise else 0.0,
            accel_bias_random_walk=pick(ic.accel_bias_random_walk, fi.accel_bias_random_walk) if ic.noise else 0.0,
            gyro_noise_density=pick(ic.gyro_noise_density, fi.gyro_noise_density) if ic.noise else 0.0,
            gyro_bias_random_walk=pick(ic.gyro_bias_random_walk, fi.gyro_bias_random_walk) if ic.noise else 0.0,
            accel_bias0=rng_imu.standard_normal(3) * a0 if ic.noise else None,
            gyro_bias0=rng_imu.standard_normal(3) * g0 if ic.noise else None,
            accel_saturation=fi.accel_saturation,
            gyro_saturation=fi.gyro_saturation,
        )
        hc = cfg.hazcam
        self.hazcam = HazCam(
            self.facts.hazcam,
            self.geometry,
            rng_cam,
            sigma_0=hc.sigma_0_m,
            sigma_k=hc.sigma_k_per_m,
            dropout=hc.dropout,
            max_incidence_rad=np.radians(hc.max_incidence_deg),
            noise=hc.noise,
        )
        self._cam_sched = RateSchedule(round(NS_PER_S / hc.rate_hz))
        lc = cfg.localization
        self.localization = LocalizationStandIn.from_config(rng_loc, lc)
        self._loc_sched = RateSchedule(round(NS_PER_S / lc.rate_hz))
        wc = cfg.workspace
        self.workspace = Workspace(self.geometry, np.asarray(wc.size_m), np.asarray(wc.center_W_m), wc.chaser_radius_m)
        sm = cfg.scripted_motion
        self.scripted = (
            ScriptedMotion(
                [Segment(s.kind, s.duration_s, s.amplitude) for s in sm.segments],
                np.asarray(cc.p_WC0_m),
                self.true_target.p_WT0,
                sm.z_ref_W,
            )
            if sm.enabled
            else None
        )
        self.faults = SensorFaults(cfg.faults, rng_faults, self.tick_ns)
        self._F_dist_W = np.zeros(3)
        self._last_imu: ImuSample | None = None
        self._prev_timed_out = False
        self._prev_rejected = 0
        if self.scripted is not None:
            self._apply_scripted(0)
        self._current = self._outputs(initial=True)

    # -- helpers -------------------------------------------------------------------------------
    def _apply_scripted(self, t_ns: int) -> None:
        p_WT, v_WT, _, _ = self.target.state()
        p, v, q, w, f = self.scripted.pose(t_ns / NS_PER_S, p_WT, v_WT)
        self.chaser.set_state(p, v, q, w, f)

    def _disturbance(self) -> np.ndarray:
        d = self.cfg.disturbance
        if not d.enabled:
            return np.zeros(3)
        return np.asarray(d.constant_W_N, dtype=float) + d.noise_std_N * self.rng_dist.standard_normal(3)

    def _outputs(self, initial: bool = False) -> PlantOutput:
        t = self.t_ns
        cfg = self.cfg
        p_WC, v_WC, q_WC, w_C = self.chaser.state()
        p_WT, v_WT, q_WT, w_T = self.target.state()
        events: list[PlantEvent] = []
        rep, ev = self.workspace.check(t, p_WC, p_WT, q_WT)
        events += ev
        imu = None
        if cfg.imu.enabled:
            imu = self.imu.sample(t, self.chaser.specific_force_C, w_C)
            self._last_imu = imu
        cam = None
        if cfg.hazcam.enabled and self._cam_sched.due(t):
            cam = self.hazcam.render(t, p_WC, q_WC, p_WT, q_WT)
        loc = None
        if cfg.localization.enabled and self._loc_sched.due(t):
            loc = self.localization.sample(t, p_WC, q_WC)
        pmc = self.propulsion.telemetry(t)
        if pmc.timed_out != self._prev_timed_out:
            kind = "pmc_timeout_begin" if pmc.timed_out else "pmc_timeout_end"
            msg = (
                "no PMC command within the timeout: nozzles closing, impellers idling"
                if pmc.timed_out
                else "PMC commands resumed"
            )
            last_rx_ns = self.propulsion.s.last_rx_ns
            last_rx_s = float("nan") if last_rx_ns is None else last_rx_ns / 1e9  # when the last command came in
            events.append(PlantEvent(t, kind, "warning" if pmc.timed_out else "info", msg, last_rx_s))
            self._prev_timed_out = pmc.timed_out
        if pmc.commands_rejected != self._prev_rejected:
            events.append(
                PlantEvent(
                    t,
                    "pmc_command_rejected",
                    "warning",
                    f"rejected PMC command ({pmc.last_reject}); total {pmc.commands_rejected}",
                    float(pmc.commands_rejected),
                )
            )
            self._prev_rejected = pmc.commands_rejected
        last = self._last_imu
        truth = TruthState(
            t_ns=t,
            p_WC=p_WC,
            v_WC=v_WC,
            q_WC=q_WC,
            w_C=w_C,
            specific_force_C=self.chaser.specific_force_C.copy(),
            F_C=np.zeros(3) if self.scripted is not None else pmc.F_C,  # scripted: nothing applied
            tau_C=np.zeros(3) if self.scripted is not None else pmc.tau_C,
            F_dist_W=self._F_dist_W.copy(),
            p_WT=p_WT,
            v_WT=v_WT,
            q_WT=q_WT,
            w_T=w_T,
            clearance=rep,
            accel_bias_C=last.accel_bias_C if last else np.zeros(3),
            gyro_bias_C=last.gyro_bias_C if last else np.zeros(3),
            p_T_MP=self.true_target.p_T_MP,
            model_geometry_error_m=self.true_target.largest_geometry_error_m,
        )
        return self.faults.apply(PlantOutput(t, truth, pmc, imu, cam, loc, events))

    # -- API ------------------------------------------------------------------------------------
    def output(self) -> PlantOutput:
        """Outputs at the current time (those of the last step, or of t = 0)."""
        return self._current

    def step(self, t_ns: int, pmc_command: PmcCommand | None) -> PlantOutput:
        """Take `pmc_command` (None: nothing received) at t_ns == the current time, advance one
        tick, return the outputs at t_ns + tick. A bad command is rejected and counted."""
        if int(t_ns) != self.t_ns:
            raise ValueError(f"plant is at t = {self.t_ns} ns, asked to step from {t_ns} ns")
        t = self.t_ns
        if pmc_command is not None:
            self.propulsion.submit(pmc_command, t)
        F_C, tau_C = self.propulsion.step(t, self.tick_ns)
        t_next = t + self.tick_ns
        self.target.step(t_next)
        if self.scripted is not None:
            self._F_dist_W = np.zeros(3)
            self.t_ns = t_next
            self._apply_scripted(t_next)
        else:
            self._F_dist_W = self._disturbance()
            self.chaser.step(self.dt_s, F_C, tau_C, self._F_dist_W)
            self.t_ns = t_next
        self._current = self._outputs()
        return self._current
