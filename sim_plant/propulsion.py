"""Propulsion stand-in for Astrobee's two impeller propulsion modules (PMC), and its thrust model.

`ThrustModel` is the pure physics (assets/astrobee.yaml, "THE THRUST MODEL"): nozzle flap angles
and impeller speeds -> per-nozzle thrust -> force and torque on the Chaser in C. Each module's
plenum pressure depends on the total open area of its own six nozzles (one fan curve per module),
so the thrusts of one module's nozzles are coupled.

`PropulsionModule` is the stateful PMC: it takes a `PmcCommand` (impeller speed set point and 12
nozzle openings in [0, 1]), spins the impellers towards the set point (first-order response,
acceleration bounded by motor torque / rotor inertia; the set point must be 0 or one of
Astrobee's speeds unless `set_points_only` is off), moves the nozzle flaps at the servo rate
limit, and with no accepted command for the PMC timeout it closes the nozzles and idles the
impellers, flagged in its telemetry. Bad commands (NaN, wrong size, out of range, stale) are
rejected and counted by reason; nothing raises out of `submit` or `step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from interfaces.timebase import NS_PER_S

from .assets import PropulsionFacts

RPM_TO_RAD_S = 2.0 * math.pi / 60.0  # [(rad/s)/rpm]


def _horner(coeffs: list[float], x: float) -> float:
    """Polynomial value, highest power first (numpy.polyval order), on plain floats."""
    acc = 0.0
    for c in coeffs:
        acc = acc * x + c
    return acc


class ThrustModel:
    """Nozzle geometry + blower aerodynamics. Pure functions of (flap angles, impeller speeds).

    Inputs: flap angles theta (12,) [rad] or openings u (12,) in [0, 1]; impeller speeds (2,) [rad/s].
    Outputs: nozzle thrusts (12,) [N] (>= 0), force F_C (3,) [N], torque tau_C (3,) [N m] about the CoM.
    """

    def __init__(self, facts: PropulsionFacts, thrust_scale: tuple[float, float] = (1.0, 1.0)):
        self.f = facts
        self.thrust_scale = np.asarray(thrust_scale, dtype=float)
        self.force_dirs_C = -facts.exhaust_C  # (12, 3) unit force direction of each nozzle
        # wrench matrix: [F; tau] = B @ T
        self.B = np.vstack([self.force_dirs_C.T, np.cross(facts.p_C, self.force_dirs_C).T])  # (6, 12)
        self._mods = [np.flatnonzero(facts.module == k) for k in (0, 1)]
        # fan curve: module area as a function of the flow coefficient, tabulated for inversion
        self._cq = np.linspace(0.0, facts.max_cq, 4001)
        self._cp = np.polyval(facts.cq2cp_poly, self._cq)
        if np.any(self._cp <= 0):
            raise ValueError("fan curve Cp(Cq) must stay positive on [0, max_cq]")
        self._area = self._cq * facts.impeller_diameter * facts.impeller_height / np.sqrt(2.0 * self._cp)
        if np.any(np.diff(self._area) <= 0):
            raise ValueError("fan curve area(Cq) must increase on [0, max_cq]")
        self._poly = [float(c) for c in facts.cq2cp_poly]
        self._dpoly = [float(c) for c in np.polyder(facts.cq2cp_poly)]
        self._k = facts.impeller_diameter * facts.impeller_height
        self._area_k = facts.flap_count * facts.width * facts.flap_length  # (12,) [m^2]
        self._cos_min = math.cos(facts.min_angle)
        self._max_cq = float(facts.max_cq)

    # -- geometry ------------------------------------------------------------------------
    def angle_of_opening(self, u: np.ndarray) -> np.ndarray:
        f = self.f
        return f.min_angle + np.asarray(u, dtype=float) * (f.max_angle - f.min_angle)

    def opening_of_angle(self, theta: np.ndarray) -> np.ndarray:
        f = self.f
        return (np.asarray(theta, dtype=float) - f.min_angle) / (f.max_angle - f.min_angle)

    def nozzle_area(self, theta: np.ndarray) -> np.ndarray:
        """Open area [m^2] of each nozzle at flap angle theta [rad]: exactly 0 at the closed angle.

        flap_count * width * flap_length * (cos(min_angle) - cos(theta)); Astrobee writes it as
        flap_count * width * (intake_height - flap_length * cos(theta)), the same up to the
        2e-5 in by which its intake height differs from flap_length * cos(min_angle)."""
        a = self._area_k * (self._cos_min - np.cos(theta))
        return np.maximum(a, 0.0)

    # -- aerodynamics ----------------------------------------------------------------------
    def pressure_coefficient(self, module_area: float) -> float:
        """Cp at the fan operating point whose effective area is `module_area` [m^2]."""
        if module_area >= self._area[-1]:
            return float(self._cp[-1])
        if module_area <= 0.0:
            return float(self._cp[0])
        k = self._k
        cq = float(np.interp(module_area, self._area, self._cq))
        for _ in range(2):  # Newton polish of area(cq) = module_area
            cp = _horner(self._poly, cq)
            dcp = _horner(self._dpoly, cq)
            s = math.sqrt(2.0 * cp)
            g = cq * k / s - module_area
            dg = k / s - cq * k * dcp / (s * 2.0 * cp)
            cq = min(max(cq - g / dg, 0.0), self._max_cq)
        return _horner(self._poly, cq)

    def thrusts(self, theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Thrust [N] of each of the 12 nozzles at flap angles theta [rad], impeller speeds omega [rad/s]."""
        f = self.f
        area = self.nozzle_area(theta)
        out = np.zeros(12)
        for k, idx in enumerate(self._mods):
            cda = f.cd[idx] * area[idx]
            a_mod = f.zero_thrust_area[k] + float(cda.sum())
            dp = self.pressure_coefficient(a_mod) * f.rho * (omega[k] * f.impeller_diameter) ** 2  # [Pa]
            out[idx] = self.thrust_scale[k] * 2.0 * f.cd[idx] * cda * dp
        return out

    def thrusts_from_openings(self, u: np.ndarray, speed_rpm: float | np.ndarray) -> np.ndarray:
        omega = np.broadcast_to(np.asarray(speed_rpm, dtype=float) * RPM_TO_RAD_S, (2,))
        return self.thrusts(self.angle_of_opening(np.clip(u, 0.0, 1.0)), omega)

    def wrench(self, thrust: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F_C [N], tau_C [N m]) of nozzle thrusts (12,)."""
        w = self.B @ thrust
        return w[:3], w[3:]

    def wrench_from_openings(self, u: np.ndarray, speed_rpm: float) -> np.ndarray:
        """[F_C; tau_C] (6,) at steady state for openings u (12,) and impeller speed [rpm]."""
        return self.B @ self.thrusts_from_openings(u, speed_rpm)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PmcCommand:
    """Flight's command to the propulsion: impeller speed set point and 12 nozzle openings.

    t_ns: the command's sample time (sim ns). impeller_speed_rpm: one set point for both modules,
    or two (PM1, PM2) [rpm]. nozzle_openings: (12,) in [0, 1] in assets/astrobee.yaml order.
    """

    t_ns: int
    impeller_speed_rpm: float | tuple[float, float]
    nozzle_openings: np.ndarray


@dataclass
class PmcTelemetry:
    """What the PMC reports each tick (hardware-like telemetry plus the applied wrench)."""

    t_ns: int
    impeller_speed_rpm: np.ndarray  # (2,) actual [rpm]
    impeller_setpoint_rpm: np.ndarray  # (2,) [rpm]
    nozzle_openings: np.ndarray  # (12,) actual flap positions as openings in [0, 1]
    nozzle_thrust_N: np.ndarray  # (12,) [N]
    F_C: np.ndarray  # (3,) [N] mean over the last interval
    tau_C: np.ndarray  # (3,) [N m]
    timed_out: bool  # no accepted command within the PMC timeout: nozzles closing, impellers idling
    commands_accepted: int
    commands_rejected: int
    reject_reasons: dict[str, int]
    last_reject: str  # "" when none
    timeout_events: int  # transitions into the timed-out state


@dataclass
class _State:
    omega: np.ndarray  # (2,) [rad/s]
    theta: np.ndarray  # (12,) [rad]
    omega_sp: np.ndarray  # (2,) [rad/s] commanded set point
    u_cmd: np.ndarray  # (12,) commanded openings
    last_rx_ns: int | None = None
    last_cmd_t_ns: int | None = None
    timed_out: bool = False
    accepted: int = 0
    rejected: int = 0
    reasons: dict[str, int] = field(default_factory=dict)
    last_reject: str = ""
    timeout_events: int = 0
    F_C: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tau_C: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thrust: np.ndarray = field(default_factory=lambda: np.zeros(12))


class PropulsionModule:
    """The PMC stand-in: command handling, impeller spin-up, servo rate limits, timeout.

    Inputs: `submit(cmd, now_ns)` at any time; `step(t_ns, dt_ns)` advances [t, t + dt].
    Outputs: `step` returns (F_C, tau_C), the mean wrench over the interval (constant in C for
    the rigid-body integrator); `telemetry(t_ns)`.
    State: impeller speeds, flap angles, set points, time of the last accepted command, counters.
    """

    def __init__(
        self,
        facts: PropulsionFacts,
        *,
        timeout_s: float | None = None,
        spinup_time_constant_s: float = 1.0,
        max_speed_rpm: float | None = None,
        initial_speed_rpm: float = 0.0,
        idle_speed_rpm: float = 0.0,
        thrust_scale: tuple[float, float] = (1.0, 1.0),
        set_points_only: bool = True,
    ):
        self.facts = facts
        # Astrobee's PMC runs its impellers at the flight modes' speeds; 0 stops them
        self.set_points = (0.0, *facts.impeller_speeds_rpm) if set_points_only else None
        self.model = ThrustModel(facts, thrust_scale)
        self.timeout_ns = int(round((facts.command_timeout_s if timeout_s is None else timeout_s) * NS_PER_S))
        self.tau_spin = float(spinup_time_constant_s)  # [s]
        self.alpha_max = facts.motor_torque / facts.rotor_inertia  # [rad/s^2]
        self.max_speed_rpm = float(max(facts.impeller_speeds_rpm) if max_speed_rpm is None else max_speed_rpm)
        self.idle_omega = idle_speed_rpm * RPM_TO_RAD_S
        w0 = initial_speed_rpm * RPM_TO_RAD_S
        theta_closed = np.full(12, facts.min_angle)
        self.s = _State(omega=np.full(2, w0), theta=theta_closed.copy(), omega_sp=np.full(2, w0), u_cmd=np.zeros(12))
        self._update_thrust_cache()

    # -- commands ------------------------------------------------------------------------------
    def _reject(self, reason: str) -> bool:
        s = self.s
        s.rejected += 1
        s.reasons[reason] = s.reasons.get(reason, 0) + 1
        s.last_reject = reason
        return False

    def submit(self, cmd: object, now_ns: int) -> bool:
        """Validate and take a command received at sim time `now_ns`. Returns False if rejected."""
        try:
            if not isinstance(cmd, PmcCommand):
                return self._reject("not_a_command")
            if not isinstance(cmd.t_ns, (int, np.integer)) or isinstance(cmd.t_ns, bool):
                return self._reject("bad_timestamp")
            if cmd.t_ns > now_ns:
                return self._reject("from_the_future")
            if self.s.last_cmd_t_ns is not None and cmd.t_ns < self.s.last_cmd_t_ns:
                return self._reject("stale")
            u = np.asarray(cmd.nozzle_openings, dtype=float)
            sp = np.asarray(cmd.impeller_speed_rpm, dtype=float)
            if u.shape != (12,) or sp.shape not in ((), (2,)):
                return self._reject("bad_shape")
            lo, hi = float(u.min()), float(u.max())  # NaN propagates into both
            speeds = [float(v) for v in sp.ravel()]
            if not (math.isfinite(lo) and math.isfinite(hi) and all(math.isfinite(v) for v in speeds)):
                return self._reject("not_finite")
            if lo < 0.0 or hi > 1.0:
                return self._reject("opening_out_of_range")
            if any(v < 0.0 or v > self.max_speed_rpm for v in speeds):
                return self._reject("speed_out_of_range")
            if self.set_points is not None and not all(
                any(abs(v - sp_ok) < 1e-6 for sp_ok in self.set_points) for v in speeds
            ):
                return self._reject("speed_not_a_set_point")
        except (TypeError, ValueError):
            return self._reject("malformed")
        s = self.s
        s.u_cmd = u.copy()
        s.omega_sp = np.broadcast_to(sp * RPM_TO_RAD_S, (2,)).copy()
        s.last_rx_ns = int(now_ns)
        s.last_cmd_t_ns = int(cmd.t_ns)
        s.accepted += 1
        return True

    # -- dynamics -----------------------------------------------------------------------------
    def _spin(self, omega: float, target: float, dt: float) -> float:
        """Exact solution over dt of d(omega)/dt = clip((target - omega)/tau, +-alpha_max)."""
        e = target - omega
        sgn = 1.0 if e >= 0 else -1.0
        e = abs(e)
        a, tau = self.alpha_max, self.tau_spin
        if tau <= 0:
            step = min(e, a * dt)
            return omega + sgn * step
        e_lin = a * tau  # below this error the response is exponential
        if e > e_lin:
            t_ramp = (e - e_lin) / a
            if t_ramp >= dt:
                return omega + sgn * a * dt
            e = e_lin
            dt -= t_ramp
        e_end = e * math.exp(-dt / tau)
        return target - sgn * e_end

    def _update_thrust_cache(self) -> None:
        key = (self.s.theta.tobytes(), self.s.omega.tobytes())
        if key != getattr(self, "_thrust_key", None):  # actuators moved: recompute
            self.s.thrust = self.model.thrusts(self.s.theta, self.s.omega)
            self._thrust_key = key

    def step(self, t_ns: int, dt_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Advance actuators over [t_ns, t_ns + dt_ns]; return the mean (F_C, tau_C) over it."""
        s = self.s
        f = self.facts
        last = 0 if s.last_rx_ns is None else s.last_rx_ns
        timed_out = (t_ns - last) > self.timeout_ns
        if timed_out and not s.timed_out:
            s.timeout_events += 1
        s.timed_out = timed_out
        if timed_out:
            omega_target = np.full(2, self.idle_omega)
            theta_target = np.full(12, f.min_angle)
        else:
            omega_target = s.omega_sp
            theta_target = self.model.angle_of_opening(s.u_cmd)
        dt = dt_ns / NS_PER_S
        thrust_0 = s.thrust
        s.omega = np.array([self._spin(float(s.omega[k]), float(omega_target[k]), dt) for k in range(2)])
        dmax = f.max_flap_rate * dt
        s.theta = s.theta + np.clip(theta_target - s.theta, -dmax, dmax)
        self._update_thrust_cache()
        mean_thrust = 0.5 * (thrust_0 + s.thrust)  # trapezoid over the interval
        s.F_C, s.tau_C = self.model.wrench(mean_thrust)
        return s.F_C.copy(), s.tau_C.copy()

    def telemetry(self, t_ns: int) -> PmcTelemetry:
        s = self.s
        return PmcTelemetry(
            t_ns=int(t_ns),
            impeller_speed_rpm=s.omega / RPM_TO_RAD_S,
            impeller_setpoint_rpm=(np.full(2, self.idle_omega) if s.timed_out else s.omega_sp) / RPM_TO_RAD_S,
            nozzle_openings=self.model.opening_of_angle(s.theta),
            nozzle_thrust_N=s.thrust.copy(),
            F_C=s.F_C.copy(),
            tau_C=s.tau_C.copy(),
            timed_out=s.timed_out,
            commands_accepted=s.accepted,
            commands_rejected=s.rejected,
            reject_reasons=dict(s.reasons),
            last_reject=s.last_reject,
            timeout_events=s.timeout_events,
        )
