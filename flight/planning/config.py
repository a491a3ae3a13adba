"""Configuration of the online motion planner (paper section 3.3; limits from section 2.3).

Frames and conventions (docs/notation.md): the NLP is posed in W about the Target's centre of
mass; the Target motion is the nominal torque-free propagation of the estimate.

Constraint frames, decided here once:
- position box: the JEM walls (paper: ~1.4 x 2.8 x 3.4 m), an axis-aligned box in W bounding the
  Chaser's centre of mass, shrunk by `box_tightening_m` (room for the tube MPC cross-section) and,
  with `box_includes_radius`, by the Chaser sphere radius; the MP must also stay inside it over
  the hold that follows the approach (`hold_check_s`);
- velocity box: per axis of W, `v_max_mps * vel_fraction`;
- force: a ball |F_W| <= `force_fraction * min(F_MAX_C)`. The thrust box is per axis of C and C
  turns with the pointing rule; the ball is the largest attitude-independent set inside that box,
  so the plan is feasible for any roll the attitude controller picks. The tube MPC keeps the rest;
- torque of the pointing motion: a ball |tau| <= `torque_fraction * min(TAU_MAX_C)`, with the
  conservative bound |J w_dot + w x J w| <= J_max |w_dot| + (J_max - J_min)/2 |w|^2;
- plume: the exhaust direction -F must stay outside a cone of half-angle `plume_half_angle_deg`
  about the line of sight to the Target's centre of mass (thrust below `plume_min_force_N` ignored);
- collision: signed distance of the Chaser sphere to every Target primitive >= `collision_margin_m`
  at the via points (the independent fine-grid check asks for >= 0).
The NLP enforces these at the via points with a little extra margin (`via_margin_*`) so that the
spline between via points stays inside the limits that the independent fine-grid check applies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from interfaces.config import ConfigError, nonneg, pos, within

F_MAX_C = (0.452, 0.216, 0.257)  # [N] per axis of C, impellers at nominal speed (paper 2.3.1)
TAU_MAX_C = (0.0452, 0.0216, 0.0257)  # [N m] about a tenth of the force limits (paper 2.3.1)
J_C = (0.153, 0.143, 0.162)  # [kg m^2] Chaser principal inertia (paper 2.2.3)


@dataclass
class PlannerConfig:
    """Online B-spline NLP planner settings. Defaults follow the paper where it gives a number."""

    t_f_s: float = field(default=60.0, metadata=pos("s"))  # approach duration (case study)
    degree: int = field(default=5, metadata=within(3, 7, "1"))  # B-spline degree (C^{degree-1})
    n_free: int = field(default=8, metadata=within(2, 40, "1"))  # free control points per axis
    m_via: int = field(default=31, metadata=within(4, 400, "1"))  # via points (incl. both ends)
    start_delays_s: list[float] = field(
        default_factory=lambda: [0.0, 6.0, 12.0, 18.0, 24.0, 30.0, 36.0, 42.0, 48.0, 54.0, 60.0, 66.0],
        metadata=nonneg("s"),
    )  # candidate approach start delays after the estimate time
    max_cold_tries: int = field(default=4, metadata=within(1, 100, "1"))  # delays tried on a cold start
    # Drop a delay whose convex relaxation (boxes + force polytope, flight/planning/convex.py) is
    # infeasible before any NLP solve, and start from its optimum where the minimum-energy spline
    # breaks a convex row.
    convex_screen: bool = True
    detour_fallback_m: float = field(default=0.4, metadata=nonneg("m"))  # then detour guesses of this size
    detour_fallback_delays: int = field(default=2, metadata=within(0, 100, "1"))  # ... at this many delays
    mass_kg: float = field(default=9.58, metadata=pos("kg"))  # Chaser mass
    inertia_C: tuple[float, float, float] = field(default=J_C, metadata=pos("kg m^2"))
    f_max_C: tuple[float, float, float] = field(default=F_MAX_C, metadata=pos("N"))
    tau_max_C: tuple[float, float, float] = field(default=TAU_MAX_C, metadata=pos("N m"))
    force_fraction: float = field(default=0.5, metadata=within(0.01, 1.0, "1"))
    torque_fraction: float = field(default=0.5, metadata=within(0.01, 1.0, "1"))
    v_max_mps: float = field(default=0.1, metadata=pos("m/s"))  # per axis of W
    vel_fraction: float = field(default=0.9, metadata=within(0.01, 1.0, "1"))
    # The JEM walls as the plant checks them (sim_plant WorkspaceConfig: centre, size, the Chaser
    # sphere against the walls); a test keeps the two equal.
    jem_center_W: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m]
    jem_size_W: tuple[float, float, float] = field(default=(2.8, 3.4, 1.4), metadata=pos("m"))
    box_tightening_m: float = field(default=0.05, metadata=nonneg("m"))
    box_includes_radius: bool = True  # jem_size_W is the walls: shrink by the Chaser radius too
    # The MP must stay inside the box for this long after the approach ends (the mission holds
    # the MP for 10 s after MATED): a window whose MP then swings into a wall is not usable.
    hold_check_s: float = field(default=15.0, metadata=nonneg("s"))
    hold_check_dt_s: float = field(default=0.5, metadata=pos("s"))
    # LUT rows are used only when the LUT was built for a Chaser start within this distance of the
    # query's (both relative to the Target CoM); the linear boundary correction covers the rest.
    lut_start_tol_m: float = field(default=0.3, metadata=nonneg("m"))
    collision_margin_m: float = field(default=0.03, metadata=nonneg("m"))  # at via points
    via_margin_fraction: float = field(default=0.03, metadata=within(0.0, 0.5, "1"))  # NLP vel/force/torque shrink
    via_margin_m: float = field(default=0.01, metadata=nonneg("m"))  # NLP position-box shrink
    via_margin_plume_deg: float = field(default=2.0, metadata=within(0.0, 30.0, "deg"))  # NLP cone widening
    plume_half_angle_deg: float = field(default=30.0, metadata=within(0.0, 89.0, "deg"))
    plume_min_force_N: float = field(default=0.002, metadata=nonneg("N"))
    solver: str = field(default="nlopt_slsqp", metadata={"choices": ("nlopt_slsqp", "ipopt")})
    collision_backend: str = field(default="analytic", metadata={"choices": ("analytic", "fcl")})
    ftol_rel: float = field(default=1e-6, metadata=pos("1"))
    max_iter: int = field(default=200, metadata=within(1, 100000, "1"))
    max_time_s: float = field(default=2.0, metadata=pos("s"))  # per NLP solve (host time; not in deterministic timing)
    propagation_step_s: float = field(default=0.25, metadata=pos("s"))  # RK4 step of the Target model
    check_dt_s: float = field(default=0.1, metadata=pos("s"))  # independent feasibility grid
    check_tol: float = field(default=1e-4, metadata=pos("1"))  # [m, m/s, N, N m] allowed violation
    final_pos_tol_m: float = field(default=1e-3, metadata=pos("m"))
    final_vel_tol_mps: float = field(default=1e-3, metadata=pos("m/s"))
    plan_dt_s: float = field(default=0.2, metadata=pos("s"))  # reference output step (tube MPC dt)

    def validate(self) -> None:
        if self.m_via < 2 * self.degree:
            raise ConfigError("planning.m_via", f"needs at least 2*degree = {2 * self.degree} via points")
        if not self.start_delays_s:
            raise ConfigError("planning.start_delays_s", "needs at least one candidate delay")
        if sorted(self.start_delays_s) != list(self.start_delays_s):
            raise ConfigError("planning.start_delays_s", "must be ascending")
        if self.plan_dt_s > self.t_f_s:
            raise ConfigError("planning.plan_dt_s", "longer than the approach")
