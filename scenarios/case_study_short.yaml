# A shortened case study for CI: 60 s observation (polhode after 45 s), otherwise the
# section 4.4 case study of scenarios/case_study.yaml (60 s approach, LUT warm start, ground bound).
name: case_study_short
seed: 7
clock: lockstep            # lockstep (deterministic, faster than real time) or realtime
duration_s: 420.0          # [s] plant end (flight ends the run at MATED + 10 s)
bus:
  heartbeat_period_s: 0.1  # [s]
timing:
  llp_slowdown: 10.0       # emulated ARM slowdown of the LLP (paper's assumption)
  mlp_slowdown: 10.0
  # Fixed task costs (flight/config.py, the paper's times) keep lockstep runs reproducible.
  mode: deterministic
  tasks:
    # SLAM takes ~80 % of the emulated MLP, so the 11.2 s plan finishes ~60 s after its
    # request: the planner's budget is declared for that response time.
    planner: {period_s: 0.0, budget_s: 90.0, policy: skip_next, fixed_cost_ms: 1120.0}
recorder:
  flush_period_s: 0.5      # [s] a recorder crash loses at most about this much data
flight:
  pipeline:
    enabled: true
    # Chaser navigation for control: Astrobee's map-based localization with the IMU filter
    # (1 cm / 0.01 rad); SLAM's Chaser estimate is ~2 cm (bench slam), so it is the Target
    # that SLAM estimates here. nav_source: slam feeds SLAM's Chaser poses instead.
    nav_source: localization
    # Built by `rdv ground lut build --config scenarios/lut_case_study.yaml` (200 random tumbles x 12
    # delays, the case-study placement). A plan starts from a row only when the Target state at a
    # candidate start is close to the row's; otherwise the plan is a declared cold start.
    lut_path: assets/case_study_lut.npz
    lut_sha256: 6aa6a1fb514af6373d55b7f5afbe8971be919c95e92546eb04d3d049bec8023a
    plan_lead_s: 75.0      # [s] plan response on the loaded MLP + the ground bound
    # SLAM's Target pose refined against the known geometry at each keyframe (SLAM alone: 5-9 cm
    # CoM and ~10 deg attitude error against truth, which no 5 cm mating tolerance survives).
    model_refinement: true
    # The refined poses feed a Kalman filter on the tumble (torque-free, known inertia) and the CoM;
    # its estimate moves the reference as it is (gain 1.0): on plant data the rate error drops from
    # ~0.15 deg/s (raw refined, 10 s fit) to ~0.05 deg/s and the MP predicted 20 s ahead from
    # ~1.9 cm to ~1.3 cm (median).
    tumble_filter: true
    reference_update_gain: 1.0
    # The plan is made from an estimate a plan lead (60-140 s) before its start; under the newest
    # estimate its first point is 4-11 cm (measured) from the holding Chaser: faded out over 20 s.
    start_fade_s: 20.0
  mpc:
    tube:
      # Ancillary gain: the paper's R = 1000 gives K ~ 0.03 N/m, which leaves the Chaser ~7 cm off
      # the MP under mN-level force biases (measured); R = 30 gives ~0.18 N/m with a feasible
      # tightening for the case study's 3-sigma bound (margin ~0.12).
      R_diag: [30.0, 30.0, 30.0]
      fast_R_levels: [5.0]   # R = 5 when the tightening keeps half of U (scenarios/case_study.yaml)
  coordinator:
    observe_s: 60.0        # [s] shortened (paper: 120 s)
    auto_start: false      # ground sends START (ground.mission.start_at_s)
  slam:
    geometry_turn_search: rejected   # as scenarios/case_study.yaml
    graph:
      prior_p_WT_m: [0.0, -0.75, 0.0]   # [m] where the Target was placed
    polhode:
      min_observation_s: 45.0   # [s] shortened (default 60 s)
      min_samples: 20
