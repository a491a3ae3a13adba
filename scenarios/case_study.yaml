# The paper's section 4.4 case study. Defaults of every section are the case study's values
# (see the config dataclasses of each package); this file names what a user most often changes.
name: case_study
seed: 7
clock: lockstep            # lockstep (deterministic, faster than real time) or realtime
duration_s: 600.0          # [s] sim time after which the plant ends the run (flight ends it at MATED + 10 s)
bus:
  heartbeat_period_s: 0.1  # [s]
timing:
  llp_slowdown: 10.0       # emulated ARM slowdown of the LLP (paper's assumption)
  mlp_slowdown: 10.0
  # Each task is charged its host thread CPU time x the slowdown (docs/results/timing_measured.md).
  # `deterministic` charges the fixed costs below instead (the paper's times): for bit-exact
  # regression runs only (tests/integration/test_case_study.py sets it).
  mode: measured
  mlp_cores: 2             # Astrobee's MLP is quad-core; flight's MLP tasks claim two (one: 60 slam misses)
  tasks:
    # Deterministic: SLAM takes ~80 % of the emulated MLP, so the 11.2 s plan finishes ~60 s after its
    # request: the planner's budget is declared for that response time. Measured: 0.3-0.4 s.
    planner: {period_s: 0.0, budget_s: 90.0, policy: skip_next, fixed_cost_ms: 1120.0}
recorder:
  flush_period_s: 0.5      # [s] a recorder crash loses at most about this much data
flight:
  pipeline:
    enabled: true
    # Chaser navigation for control (docs/navigation.md): the IMU filter (flight/estimation/chaser_nav.py)
    # corrected by Astrobee's map-based localization (the plant's stand-in: per-axis Gauss-Markov biases of
    # 1 cm / 5 mrad, white noise, dropout bursts). nav_source: slam corrects it with SLAM's keyframe poses
    # instead, whose Chaser chain fuses the IMU, the Target-relative ToF ties and the same localization (its
    # bias a state of the graph). Measured at 1b643fc-6585716, slam steers worse: held-out campaign 14 of 34
    # feasible cases mated and 1 collision (localization at 7819183: 17 of 34, none); this case study in the
    # regression configuration, 4.36 cm, 5.09 cm or the MP not reached (3.1 cm, over the 3 cm tolerance) over
    # three commits, against 2.83 cm with localization. The default stays localization until slam beats it.
    nav_source: localization
    # Built by `rdv ground lut build --config scenarios/lut_case_study.yaml` (200 random tumbles x 12
    # delays, the case-study placement). A row gives the NLP its guess only when the Target state at a
    # candidate start is close to the row's: 0.3 % of held-out 1-7 deg/s queries, 1 % of its own range,
    # so it rarely acts. What speeds the plan is the planner's convex relaxation screen (p95 0.13x of a
    # cold plan on 300 held-out queries, same success; docs/results/planner_lut.md).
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
      # Faster gain when the bound leaves room (margin >= 0.5): R = 5, ~0.43 N/m. A slow navigation
      # velocity error b holds the Chaser |K_v / K_p| b off the reference: 10.8 s x b at R = 30, 7.4 s at 5.
      fast_R_levels: [5.0]
  coordinator:
    observe_s: 120.0       # [s] paper 4.4.2
    auto_start: false      # ground sends START (ground.mission.start_at_s)
  slam:
    # A first polhode answer that no sign variant fits takes the whole turn about its minor axis that the
    # known geometry finds, when that fits (flight/estimation/config.py). Campaign case 16 (29 first answers
    # rejected at 0.024-0.028 m) never mated without it; with it (2d0fd87) it mated at 2.0 cm.
    geometry_turn_search: rejected
  # The a-priori Target model (flight/target_model.py): all flight knows of the Target. The plant's
  # Target is drawn from the same nominal values with errors flight never sees (plant.target.model_error).
  target:
    geometry_file: target_envisat.yaml
    p_WT_prior_m: [0.0, -0.75, 0.0]   # [m] where the team placed the Target (the truth is ~5 cm off)
plant:
  target:
    # The Target as built differs from the a-priori model (sim_plant/model_error.py; 1-sigma, per
    # coordinate, drawn from the seed): each geometry dimension and centre, the CoM, each principal
    # moment, the principal axes, and its position against the declared placement.
    model_error:
      geometry_sigma_m: 0.01
      com_sigma_m: 0.01
      moment_rel_sigma: 0.05
      axes_sigma_deg: 1.0
      p_WT_sigma_m: 0.05
