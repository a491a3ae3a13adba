"""Conversions between the plant's component outputs and the wire messages (interfaces.msgs).

The only place the plant touches protobuf: components stay numpy / dataclasses, as a hardware
driver would publish the same messages.
"""

from __future__ import annotations

import numpy as np

from interfaces import msgs
from interfaces.convert import pack_f32, set_quat, set_vec3

from .hazcam import HazCamFrame
from .imu import ImuSample
from .localization import LocalizationPose
from .plant import TruthState
from .propulsion import PmcCommand, PmcTelemetry
from .workspace import PlantEvent

_SEVERITY = {
    "info": msgs.Severity.SEVERITY_INFO,
    "warning": msgs.Severity.SEVERITY_WARNING,
    "error": msgs.Severity.SEVERITY_ERROR,
}


def imu_msg(s: ImuSample) -> msgs.ImuSample:
    m = msgs.ImuSample(valid=not s.saturated)
    m.header.t_sample_ns = s.t_ns
    set_vec3(m.a_C, s.accel_C)
    set_vec3(m.w_C, s.gyro_C)
    return m


def hazcam_msg(f: HazCamFrame, frame_id: int, range_max_m: float) -> msgs.HazCamFrame:
    h, w, _ = f.points_H.shape
    m = msgs.HazCamFrame(width=w, height=h, xyz_H=pack_f32(f.points_H), range_max_m=range_max_m, frame_id=frame_id)
    m.header.t_sample_ns = f.t_ns
    set_vec3(m.p_CH, f.p_CH)
    set_quat(m.q_CH, f.q_CH)
    return m


def localization_msg(p: LocalizationPose) -> msgs.LocalizationPose:
    m = msgs.LocalizationPose(sigma_p_m=p.sigma_p_m, sigma_att_rad=p.sigma_theta_rad)
    m.header.t_sample_ns = p.t_ns
    set_vec3(m.p_WC, p.p_WC)
    set_quat(m.q_WC, p.q_WC)
    return m


def pmc_telemetry_msg(t: PmcTelemetry) -> msgs.PmcTelemetry:
    status = "timed_out" if t.timed_out else "ok"
    if t.last_reject:
        status += f"; last rejected command: {t.last_reject}"
    m = msgs.PmcTelemetry(
        impeller_speed_rpm=[float(v) for v in t.impeller_speed_rpm],
        nozzle_open=[float(v) for v in t.nozzle_openings],
        timed_out=t.timed_out,
        commands_applied=t.commands_accepted,
        commands_rejected=t.commands_rejected,
        status=status,
    )
    m.header.t_sample_ns = t.t_ns
    set_vec3(m.F_C, t.F_C)
    set_vec3(m.tau_C, t.tau_C)
    return m


def truth_msg(s: TruthState) -> msgs.TruthState:
    c = s.clearance
    m = msgs.TruthState(
        clearance_m=c.target_clearance_m,
        wall_clearance_m=c.wall_clearance_m,
        collision=bool(c.target_collision or c.wall_collision),  # any contact
        collision_target=bool(c.target_collision),
        collision_wall=bool(c.wall_collision),
        model_geometry_error_m=float(s.model_geometry_error_m),
    )
    m.header.t_sample_ns = s.t_ns
    for name in ("p_WC", "v_WC", "w_C", "p_WT", "v_WT", "w_T", "F_C", "tau_C"):
        set_vec3(getattr(m, name), getattr(s, name))
    set_vec3(m.b_acc_C, s.accel_bias_C)
    set_vec3(m.b_gyro_C, s.gyro_bias_C)
    set_vec3(m.f_C, s.specific_force_C)
    set_vec3(m.p_T_MP, s.p_T_MP)
    set_quat(m.q_WC, s.q_WC)
    set_quat(m.q_WT, s.q_WT)
    return m


def event_msg(e: PlantEvent) -> msgs.Event:
    m = msgs.Event(
        severity=_SEVERITY.get(e.severity, msgs.Severity.SEVERITY_UNKNOWN),
        component="plant",
        code=e.kind.upper(),
        reason=e.message,
    )
    m.header.t_sample_ns = e.t_ns
    if np.isfinite(e.value):
        m.data["value"] = repr(float(e.value))
    return m


def pmc_command_from_msg(m: msgs.PmcCommand) -> PmcCommand:
    """Wire command to the component's; validation (NaN, range, count) is the PMC's job."""
    return PmcCommand(
        t_ns=int(m.header.t_sample_ns),
        impeller_speed_rpm=float(m.impeller_speed_rpm),
        nozzle_openings=np.asarray(m.nozzle_open, dtype=float),
    )
