"""Configuration of the robust tube MPC (paper sections 3.5 and 4.3).

Defaults are the paper's values: dt = 0.2 s, N = 25 (5 s horizon), Q = diag(1,1,1,10,10,10),
R = diag(1000,1000,1000), u_max = 0.4 N per axis, Astrobee mass 9.58 kg. Built with
`interfaces.config.build(TubeMpcConfig, data, "flight.mpc")`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from interfaces.config import ConfigError, nonneg, pos, within


@dataclass
class TubeConfig:
    """Error dynamics, ancillary LQR gain, RPI approximation and constraint tightening."""

    dt_s: float = field(default=0.2, metadata=pos("s"))
    mass_kg: float = field(default=9.58, metadata=pos("kg"))
    Q_diag: tuple[float, float, float, float, float, float] = field(
        default=(1.0, 1.0, 1.0, 10.0, 10.0, 10.0), metadata=nonneg("1/m^2, s^2/m^2")
    )
    R_diag: tuple[float, float, float] = field(default=(1000.0, 1000.0, 1000.0), metadata=pos("1/N^2"))
    u_max_N: tuple[float, float, float] = field(default=(0.4, 0.4, 0.4), metadata=pos("N"))
    # State box X: off by default. The paper's section 4.3 example tightens only U; with its
    # w_max the tube's velocity extent (~0.28 m/s) exceeds Astrobee's 0.1 m/s limit.
    state_constraints: bool = False
    # Chaser centre about the JEM centre: the walls (2.8 x 3.4 x 1.4 m) less the 0.2 m sphere.
    p_max_W_m: tuple[float, float, float] = field(default=(1.2, 1.5, 0.5), metadata=pos("m"))
    v_max_mps: tuple[float, float, float] = field(default=(0.1, 0.1, 0.1), metadata=pos("m/s"))
    # Rakovic et al. 2005: Z = (1 - alpha)^-1 F_s with alpha <= eps_rel / (1 + eps_rel), so Z lies
    # within eps_rel times F_s's coordinate extent of the minimal RPI set in every coordinate.
    rpi_eps_rel: float = field(default=0.01, metadata=within(1e-6, 1.0, ""))
    rpi_s_max: int = field(default=20000, metadata={"range": (1, 200000)})
    # Template polygon (per axis, in the (p_j, v_j) plane) used as the MPC's initial-state set.
    template_directions: int = field(default=64, metadata={"range": (4, 1024)})
    template_inflation: float = field(default=1e-3, metadata=within(1e-9, 0.5, ""))
    template_max_iter: int = field(default=5000, metadata={"range": (1, 10**6)})
    # Tightened constraints must leave at least this much of each box half-width [N], [m].
    min_u_margin_N: float = field(default=0.0, metadata=nonneg("N"))
    # Declared response when infeasible: lower sigma levels to retry, in this order.
    fallback_sigmas: tuple[float, ...] = (2.0, 1.0)
    # Faster ancillary gains [1/N^2], each an R on all three axes, tried before R_diag at every sigma level:
    # the first whose tightening keeps at least fast_gain_min_margin of U is used. With z_0 free in x minus S
    # the ancillary law alone pulls the Chaser onto the reference, and a slow navigation velocity error b holds
    # it |K_v / K_p| b off (10.8 s x b at R = 30, 7.4 s at R = 5). Re-simulated on seven recorded approaches
    # (campaign cases 0, 3, 4, 8, 9, 11, 15 with their own navigation errors, nominal and plant disturbance):
    # median |truth - z_0| 1.9-3.8 cm at R = 30 -> 1.5-2.6 at R = 5. A larger bound keeps R_diag (case 16's
    # w_max: margin 0.07 at R = 30, infeasible at 5). () : R_diag only.
    fast_R_levels: tuple[float, ...] = ()
    fast_gain_min_margin: float = field(default=0.5, metadata=within(0.0, 1.0, ""))

    def validate(self) -> None:
        if sum(self.Q_diag[3:]) + sum(self.Q_diag[:3]) <= 0:
            raise ConfigError("Q_diag", "all zero: LQR gain undefined")
        for s in self.fallback_sigmas:
            if not s > 0:
                raise ConfigError("fallback_sigmas", f"sigma levels must be > 0, got {s}")
        for r in self.fast_R_levels:
            if not r > 0:
                raise ConfigError("fast_R_levels", f"R levels must be > 0, got {r}")


@dataclass
class MpcConfig:
    """Nominal MPC horizon and PIQP settings."""

    horizon: int = field(default=25, metadata={"range": (2, 500)})
    eps_abs: float = field(default=1e-9, metadata=pos(""))
    eps_rel: float = field(default=1e-10, metadata=pos(""))
    max_iter: int = field(default=200, metadata={"range": (1, 10000)})
    # After a failure the shifted last feasible plan is used for at most this many steps.
    hold_steps_max: int = field(default=5, metadata={"range": (0, 500)})
    terminal: str = field(default="equality", metadata={"choices": ("equality", "none")})
    # Nominal box (campaign cases 7, 18): the nominal positions z_i stay within the walls less the
    # sphere (tube.p_max_W_m) less this margin, the nominal velocities within tube.v_max_mps, and the
    # reference is clipped into that box (so the terminal equality stays reachable). Not tube-tightened:
    # S's position extent on the campaign bounds is 0.2-2.5 m, wider than the room; the margin covers
    # the measured tracking + navigation error at a wall (<= 2 cm). The re-rotated plan moved 9.5 and
    # 47 cm off the planned path under newer Target estimates and the Chaser touched the walls.
    nominal_box: bool = True
    nominal_wall_margin_m: float = field(default=0.03, metadata=nonneg("m"))
    # Online reference updates (flight.pipeline.approach_task): after the first update of a plan (the
    # re-anchoring on the newest estimate, which may be tens of degrees off the plan's prediction), an
    # estimate whose attitude or rate jumps more than this from the last applied one, propagated, is
    # rejected (campaign case 4: a 156 deg jump at 0.6 m from the Target; measured jumps are <= 0.5 deg).
    update_gate_deg: float = field(default=10.0, metadata=pos("deg"))
    # Cost |z_0 - x|^2 weighted z0_weight Q on the nominal's start. With z_0 free in x minus S (Mayne's
    # tube MPC) the optimum puts z_0 on the reference as far as S reaches, so only the ancillary gain K
    # (~0.18 N/m) pulls the Chaser back and it wanders inside S: campaign case 4 lagged the reference
    # by 11-16 cm (|x - z_0|) late in the approach and by 2.2-2.8 cm in the hold. The weight keeps z_0
    # near x, so the nominal MPC's own tracking (to the terminal equality within the horizon) acts; the
    # constraints, and so the tube's guarantee, are unchanged. Measured on a 60 s hold at the mating
    # point (case 4's tube, R = 30, a 4-5 mN force bias, navigation noise 5 mm / 2 mm/s): median
    # tracking error 4.1 cm at 0, 2.7 at 100, 1.7 at 300, 1.0 at 1000; max |u| 0.043 -> 0.062 N; no
    # tube exits. In the full case 4 at 1000, |x - z_0| fell from 11-16 cm to 0.4-1.3 cm through the
    # approach (the hold's error stayed dominated by the Target estimate, 4.5-5 cm; the mating-point
    # velocity error 5.6 -> 7.9 mm/s, bar 10). At 0, campaign case 3 lagged its nominal by up to 21 cm
    # (|z_0 - x_ref| 27 cm as well) and touched the bus (clearance -1.1 cm). But the 20-case campaign at
    # 1000 (59f6621) touched the bus in case 3 as well (the re-rotated reference left the room by 30 cm and
    # the nominal box clipped it: not a tracking lag), and its successes held worse than at 0: mating-point
    # velocity error median 5.7 mm/s (max 8.8, bar 10) against 3.7 (max 6.6) at 0c49dc0, position median
    # 3.1 cm against 2.6. So off: 0, the plain formulation.
    z0_weight: float = field(default=0.0, metadata=nonneg(""))
    update_gate_w_deg_s: float = field(default=1.0, metadata=pos("deg/s"))
    # Re-acquisition after rejections: when this many rejected estimates in a row agree with each other
    # (each within update_reacquire_agree_deg / _w_deg_s of the one before, propagated), the estimator has
    # moved and the applied estimate is the stale one: the newest is applied and, with a start fade, the
    # reference is faded from the Chaser's state onto it as at the plan's start. 0: never (the gate latches;
    # campaign case 15 at 59f6621 rejected every estimate for the rest of its approach and held 17.7 cm off).
    update_reacquire_after: int = field(default=3, metadata={"range": (0, 1000)})
    update_reacquire_agree_deg: float = field(default=5.0, metadata=pos("deg"))
    update_reacquire_agree_w_deg_s: float = field(default=0.5, metadata=pos("deg/s"))
    # Only jumps up to this are re-acquired: a larger one (a 90-180 deg relabelling of the axes, campaign case 4
    # at 59f6621: 166 deg at 0.3 m from the Target) would put the plan on the other side of the Target.
    update_reacquire_max_deg: float = field(default=60.0, metadata=pos("deg"))
    # [s] No re-acquisition from this long before the plan's end on (and in the hold): there the HazCam sees
    # close partial views, and estimates that agree are more likely one bad pose carried on than a better
    # track (campaign case 9 at 7bb678e: 16 s before the end the tumble filter re-initialised on a pose 10 deg
    # off, its next estimates agreed with it, the gate re-acquired it and the hold ended 10.8 cm off; cases 3
    # and 4 lost their views 12-16 s before the end).
    update_reacquire_end_s: float = field(default=20.0, metadata=nonneg("s"))


@dataclass
class TubeMpcConfig:
    tube: TubeConfig = field(default_factory=TubeConfig)
    mpc: MpcConfig = field(default_factory=MpcConfig)

    def validate(self) -> None:
        if self.mpc.hold_steps_max >= self.mpc.horizon:
            raise ConfigError("mpc.hold_steps_max", "must be below the horizon (the shifted plan runs out)")
