# Monte Carlo campaign over the case study (issue 8 item 5): `rdv campaign [--n 20] [--quick]`.
# Fields: ground/campaign_config.py. Case i's parameters derive from (seed, i) only, so
# `rdv campaign --rerun i` repeats case i exactly; each case row also holds its `rdv run` command.
campaign:
  scenario: case_study.yaml      # base scenario, relative to this file
  n: 20                          # cases of the full campaign
  seed: 2026                     # master seed
  workers: null                  # LocalCluster workers; null: cores // 2 (a case keeps ~2 cores busy)
  case_timeout_s: 3600.0         # [s] wall-clock limit of one case (rdv run --timeout-s)
  processes: [recorder, ground, flight, plant]
  # Scenario --set applied to every case. Cases run several to a machine, in lockstep: there a
  # stalled plant stops sim time and does no harm, but at load 11-14 on 2 cores a live plant went
  # unscheduled for 0.41-0.42 s and flight's wall-clock plant_lost check (0.4 s, sized for
  # detecting a frozen plant, issue 9 scenario 2) put two cases in SAFE_HOLD (measured
  # 2026-12-14). A dead plant is still caught, 2 s after its last message.
  overrides: [flight.safety.heartbeat_wall_timeout_s=2.0]
  keep_sessions: all             # all | failed (delete session.mcap of passed cases)
  tumble:                        # Target w_T0 (in T)
    axis: sphere                 # sphere: uniform direction | cone: within cone_half_angle_deg of axis_T | fixed
    axis_T: [0.0, 0.7071067811865476, 0.7071067811865476]  # the case study's direction
    cone_half_angle_deg: 30.0    # [deg]
    rate_deg_s: [4.5, 5.5]       # [deg/s] |w_T0| uniform; the range of assets/case_study_lut.npz (case study: 4.99)
  target_attitude: identity      # q_WT0: identity (the case study's) | uniform on SO(3)
  chaser:
    p_WC0_nominal_m: [0.0, 0.75, 0.0]     # [m] the case study's start (plant.chaser.p_WC0_m)
    offset_half_width_m: [0.1, 0.1, 0.1]  # [m] uniform offset box around it, in W
  quick:                         # --quick: a smoke test of the machinery, not of the mission
    n: 2
    overrides: [duration_s=5]
