"""Safety monitor and watchdog: the conditions that put the Chaser in SAFE_HOLD.

`SafetyMonitor.step(t_ns, wall_ns, inputs)` checks, in this order:
  - ``nav_invalid``: the Chaser navigation estimate has NaNs, a non-unit quaternion, or a
    position sigma above `nav_pos_sigma_max` (in APPROACH/MATED `approach_nav_sigma_max_m`);
  - ``nav_stale``: no navigation estimate for `nav_stale_s` of sim time (the IMU or the nav task
    stopped);
  - ``nav_unaided``: the estimate's last accepted absolute pose (or rest update) was sampled more
    than `nav_unaided_s` ago (`nav_unaided_approach_s` in APPROACH and MATED, where the HazCam is
    blind near the Target): the IMU alone is steering (its position sigma grows meanwhile, so
    ``nav_invalid`` follows later on its own);
  - ``target_stale``: in states that need it, no Target estimate for `target_stale_s`, unless the
    estimate's predicted error at the mating point is still within `target_predict_sigma_max_m`
    (never beyond `target_stale_max_s`);
  - ``plant_lost``: the plant's application heartbeat (its sim time) is older than
    `heartbeat_timeout_s`, or neither a plant heartbeat nor a clock tick arrived for
    `heartbeat_wall_timeout_s` of wall time (lockstep stops sim time when the plant dies, so
    that check is on the host's monotonic clock, which the process passes in: the monitor
    reads no clock itself);
  - ``keepout``: the Chaser, propagated at constant velocity over `keepout_horizon_s`, comes
    closer to the Target's centre than the keep-out radius of the current phase; in APPROACH/MATED,
    with the Target's attitude known in T, closer to its surface (the a-priori geometry turning at the
    estimated rate) than `approach_keepout_clearance_m`;
  - ``loop_stall``: the LLP control output is older than `stall_fatal_s` (a warning event
    first, at `stall_warn_s`). Besides the 10 Hz `step`, the executive checks this one every
    LLP tick (`check_loop`), so a stall shorter than a few coordinator periods is still seen.
Each condition becomes a `Trip` with its reason when it starts (an event); the monitor is
healthy when none is active. The `Watchdog` is kicked by the executive only while the monitor
is healthy; when it expires, the executive inhibits the propulsion command (fail silent: the
plant's PMC timeout then closes the nozzles).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from flight.config import SafetyConfig
from flight.planning.geometry import TargetGeometry, sphere_sdf
from interfaces.timebase import s_to_ns

TRIP_KINDS = ("nav_invalid", "nav_stale", "nav_unaided", "target_stale", "plant_lost", "keepout", "loop_stall")


@dataclass
class SafetyInputs:
    """What the monitor looks at, each with the sim time it was last refreshed (None: never)."""

    nav_t_ns: int | None = None
    p_WC: np.ndarray | None = None  # [m]
    v_WC: np.ndarray | None = None  # [m/s]
    q_WC: np.ndarray | None = None  # [x, y, z, w]
    pos_sigma_m: float | None = None  # [m] largest position standard deviation
    nav_aided_t_ns: int | None = None  # sample time of the estimate's last accepted pose or rest update
    target_t_ns: int | None = None
    p_WT: np.ndarray | None = None  # [m] Target centre of mass
    q_WT: np.ndarray | None = None  # Target attitude in T's labelling (None: not known in T yet)
    w_T: np.ndarray | None = None  # [rad/s] Target rate, in T
    p_TM: np.ndarray | None = None  # [m] the a-priori geometry's origin in T (None: at the CoM)
    # [m] per second of age, and at age 0: the Target estimate's predicted 1-sigma error at the mating
    # point grows as target_mp_sigma0_m + target_mp_sigma_rate_m_s x age (None: no motion model)
    target_mp_sigma0_m: float | None = None
    target_mp_sigma_rate_m_s: float | None = None
    need_target: bool = False  # the current phase needs a fresh Target estimate
    approach: bool = False  # APPROACH/MATED: the smaller keep-out radius applies
    plant_hb_t_ns: int | None = None  # sim time stamped in the plant's last heartbeat
    plant_hb_wall_ns: int | None = None  # host monotonic time the last heartbeat or clock tick arrived
    ctl_output_t_ns: int | None = None  # when the LLP control output last took effect


@dataclass
class Trip:
    t_ns: int
    kind: str
    severity: str  # "warn" or "fatal"
    reason: str
    cleared: bool = False


@dataclass
class SafetyMonitor:
    """Fault monitor. Outputs: `healthy`, `active` (kinds), new trips via `drain_trips()`."""

    cfg: SafetyConfig = field(default_factory=SafetyConfig)
    geometry: TargetGeometry | None = None  # the a-priori Target geometry: the approach keep-out's surface
    active: dict[str, Trip] = field(default_factory=dict)
    trip_counts: dict[str, int] = field(default_factory=lambda: {k: 0 for k in TRIP_KINDS})
    warned_stall: bool = False
    _new: list[Trip] = field(default_factory=list, repr=False)
    _t0_ns: int | None = None
    _wall0_ns: int | None = None

    @property
    def healthy(self) -> bool:
        return not self.active

    def drain_trips(self) -> list[Trip]:
        new, self._new = self._new, []
        return new

    def step(self, t_ns: int, wall_ns: int | None, x: SafetyInputs) -> bool:
        """Evaluate every condition at sim time `t_ns` (host monotonic `wall_ns`); True if healthy."""
        c = self.cfg
        if self._t0_ns is None:
            self._t0_ns = t_ns
        if self._wall0_ns is None and wall_ns is not None:
            self._wall0_ns = wall_ns
        found: dict[str, str] = {}
        # --- navigation estimate
        if x.nav_t_ns is not None:
            bad = _nav_invalid(x, c.approach_nav_sigma_max_m if x.approach else c.nav_pos_sigma_max)
            if bad:
                found["nav_invalid"] = bad
        age = _age(t_ns, x.nav_t_ns, self._t0_ns)
        if age > s_to_ns(c.nav_stale_s):
            found["nav_stale"] = f"no navigation estimate for {age / 1e9:.2f} s (limit {c.nav_stale_s} s)"
        if x.nav_t_ns is not None:
            age = _age(t_ns, x.nav_aided_t_ns, self._t0_ns)
            limit = c.nav_unaided_approach_s if x.approach else c.nav_unaided_s
            if age > s_to_ns(limit):
                found["nav_unaided"] = f"no navigation pose update for {age / 1e9:.2f} s (limit {limit} s)"
        # --- Target estimate
        if x.need_target:
            age = _age(t_ns, x.target_t_ns, self._t0_ns)
            stale = _target_stale(age * 1e-9, x, c)
            if stale:
                found["target_stale"] = stale
        # --- plant heartbeat: sim-time age of its content, and wall-time age of its arrival
        lost = self._plant_lost(t_ns, wall_ns, x)
        if lost:
            found["plant_lost"] = lost
        # --- predicted keep-out violation
        if x.p_WC is not None and x.p_WT is not None and "nav_invalid" not in found:
            if x.approach and self.geometry is not None and x.q_WT is not None and x.w_T is not None:
                # Near the Target its shape matters: a sphere about the CoM that the MP lies outside of by
                # 10 cm trips on a Chaser 12 cm from the surface that follows the turning MP (case study).
                d, t_hit = _closest_clearance(self.geometry, x.p_WC, x.v_WC, x.p_WT, x.q_WT, x.w_T,
                                              c.keepout_horizon_s, p_TM=x.p_TM)  # fmt: skip
                if d < c.approach_keepout_clearance_m:
                    found["keepout"] = (f"predicted {d:.3f} m from the Target's surface in {t_hit:.2f} s "
                                        f"(keep-out {c.approach_keepout_clearance_m:.3f} m)")  # fmt: skip
            else:
                radius = c.approach_keepout_radius_m if x.approach else c.keepout_radius_m
                d, t_hit = _closest_approach(x.p_WC, x.v_WC, x.p_WT, c.keepout_horizon_s)
                if d < radius:
                    found["keepout"] = (
                        f"predicted {d:.3f} m from the Target centre in {t_hit:.2f} s (keep-out {radius:.2f} m)"
                    )
        # --- LLP control loop stall
        stall = self._loop_stall(t_ns, x.ctl_output_t_ns)
        if stall:
            found["loop_stall"] = stall
        self._update(t_ns, found, TRIP_KINDS)
        return self.healthy

    def check_plant(self, t_ns: int, wall_ns: int, x: SafetyInputs) -> bool:
        """The plant_lost condition alone (between ticks, on the host clock); True if healthy.

        Only this one: the others are evaluated at sim times the scheduler fixes, so a check
        whose timing depends on the host would make deterministic runs differ."""
        if self._t0_ns is None:
            self._t0_ns = t_ns
        if self._wall0_ns is None:
            self._wall0_ns = wall_ns
        lost = self._plant_lost(t_ns, wall_ns, x)
        self._update(t_ns, {"plant_lost": lost} if lost else {}, ("plant_lost",))
        return self.healthy

    def _plant_lost(self, t_ns: int, wall_ns: int | None, x: SafetyInputs) -> str:
        c = self.cfg
        if wall_ns is not None:
            ref = x.plant_hb_wall_ns if x.plant_hb_wall_ns is not None else self._wall0_ns
            wage = wall_ns - ref
            if wage > s_to_ns(c.heartbeat_wall_timeout_s):
                return (f"no plant heartbeat or tick for {wage / 1e9:.2f} s of wall time "
                        f"(limit {c.heartbeat_wall_timeout_s} s)")  # fmt: skip
        age = _age(t_ns, x.plant_hb_t_ns, self._t0_ns)
        if age > s_to_ns(c.heartbeat_timeout_s):
            return f"plant heartbeat {age / 1e9:.2f} s old in sim time (limit {c.heartbeat_timeout_s} s)"
        return ""

    def check_loop(self, t_ns: int, ctl_output_t_ns: int | None) -> bool:
        """The loop-stall condition alone, at LLP tick rate (same thresholds as `step`); True if healthy."""
        if self._t0_ns is None:
            self._t0_ns = t_ns
        stall = self._loop_stall(t_ns, ctl_output_t_ns)
        self._update(t_ns, {"loop_stall": stall} if stall else {}, ("loop_stall",))
        return self.healthy

    def _loop_stall(self, t_ns: int, ctl_output_t_ns: int | None) -> str:
        """Fatal reason when the control output is too old; a warning trip (once per stall) before."""
        c = self.cfg
        age = _age(t_ns, ctl_output_t_ns, self._t0_ns)
        if age > s_to_ns(c.stall_fatal_s):
            return f"LLP control output {age / 1e9:.3f} s old (fatal {c.stall_fatal_s} s)"
        if age > s_to_ns(c.stall_warn_s):
            if not self.warned_stall:
                self.warned_stall = True
                reason = f"LLP control output {age / 1e9:.3f} s old (warn {c.stall_warn_s} s)"
                self._new.append(Trip(t_ns, "loop_stall", "warn", reason))
        else:
            self.warned_stall = False
        return ""

    def _update(self, t_ns: int, found: dict[str, str], kinds) -> None:
        """Start the trips in `found`; clear those of `kinds` that went away."""
        for kind, reason in found.items():
            if kind not in self.active:
                trip = Trip(t_ns, kind, "fatal", reason)
                self.active[kind] = trip
                self.trip_counts[kind] += 1
                self._new.append(trip)
        for kind in [k for k in self.active if k in kinds and k not in found]:
            trip = self.active.pop(kind)
            self._new.append(Trip(t_ns, kind, "cleared", f"cleared: {trip.reason}", cleared=True))


def _age(t_ns: int, t_last: int | None, t0_ns: int) -> int:
    """[ns] age of a quantity; one never received is as old as the monitor's first step."""
    return t_ns - (t_last if t_last is not None else t0_ns)


def _target_stale(age_s: float, x: SafetyInputs, c) -> str:
    """Why the Target estimate is too old to steer on ("" when it is not): older than target_stale_s and,
    with a motion model, its predicted error at the mating point over target_predict_sigma_max_m, or older
    than target_stale_max_s."""
    if age_s <= c.target_stale_s:
        return ""
    if x.target_mp_sigma0_m is None or x.target_mp_sigma_rate_m_s is None:
        return f"no Target estimate for {age_s:.2f} s (limit {c.target_stale_s} s)"
    if age_s > c.target_stale_max_s:
        return f"no Target estimate for {age_s:.2f} s (limit {c.target_stale_max_s} s with its prediction)"
    sigma = x.target_mp_sigma0_m + x.target_mp_sigma_rate_m_s * age_s
    if sigma > c.target_predict_sigma_max_m:
        return (f"no Target estimate for {age_s:.2f} s: its prediction at the mating point is {100 * sigma:.2f} cm "
                f"1-sigma (limit {100 * c.target_predict_sigma_max_m:.2f} cm)")  # fmt: skip
    return ""


def _nav_invalid(x: SafetyInputs, sigma_max: float) -> str:
    for name in ("p_WC", "v_WC", "q_WC"):
        v = getattr(x, name)
        if v is None:
            return f"{name} missing"
        if not np.all(np.isfinite(v)):
            return f"{name} not finite: {np.asarray(v).tolist()}"
    n = float(np.linalg.norm(x.q_WC))
    if abs(n - 1.0) > 1e-3:
        return f"q_WC not a unit quaternion (norm {n:.6f})"
    if x.pos_sigma_m is not None and (not np.isfinite(x.pos_sigma_m) or x.pos_sigma_m > sigma_max):
        return f"position sigma {x.pos_sigma_m:.3f} m above {sigma_max} m"
    return ""


def _closest_approach(p_WC, v_WC, p_WT, horizon_s: float) -> tuple[float, float]:
    """Smallest distance [m] from the Target centre over [0, horizon] at constant velocity, and when [s]."""
    r = np.asarray(p_WC, float) - np.asarray(p_WT, float)
    v = np.zeros(3) if v_WC is None else np.asarray(v_WC, float)
    vv = float(v @ v)
    t = 0.0 if vv == 0.0 else float(np.clip(-(r @ v) / vv, 0.0, horizon_s))
    return float(np.linalg.norm(r + v * t)), t


def _closest_clearance(geom: TargetGeometry, p_WC, v_WC, p_WT, q_WT, w_T, horizon_s: float,
                       n: int = 13, p_TM=None) -> tuple[float, float]:  # fmt: skip
    """Smallest signed distance [m] of the Chaser sphere to the Target geometry over [0, horizon], the Chaser at
    constant velocity, the Target turning at constant body rate about its resting CoM (the geometry's origin
    at p_TM in T), and when [s]."""
    t = np.linspace(0.0, horizon_s, n)
    v = np.zeros(3) if v_WC is None else np.asarray(v_WC, float)
    p = np.asarray(p_WC, float) + t[:, None] * v
    R_WT = (Rotation.from_quat(q_WT) * Rotation.from_rotvec(t[:, None] * np.asarray(w_T, float))).as_matrix()
    origin = np.asarray(p_WT, float) + (0.0 if p_TM is None else R_WT @ np.asarray(p_TM, float))
    sd, _ = sphere_sdf(geom, p, R_WT, np.broadcast_to(origin, (n, 3)).copy())
    d = np.min(sd, axis=1)
    k = int(np.argmin(d))
    return float(d[k]), float(t[k])


@dataclass
class Watchdog:
    """Expires when not kicked for `timeout_ns` of sim time. Kicked only while healthy."""

    timeout_ns: int
    last_kick_ns: int | None = None
    expired: bool = False

    def kick(self, t_ns: int) -> None:
        self.last_kick_ns = t_ns
        self.expired = False

    def check(self, t_ns: int) -> bool:
        """True when expired (first check starts the timer)."""
        if self.last_kick_ns is None:
            self.last_kick_ns = t_ns
        self.expired = t_ns - self.last_kick_ns > self.timeout_ns
        return self.expired
