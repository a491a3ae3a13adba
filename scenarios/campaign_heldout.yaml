# Held-out Monte Carlo campaign (issue 21): `rdv campaign --spec scenarios/campaign_heldout.yaml [--quick]`.
# Fields: ground/campaign_config.py. Wider than the tuning campaign (scenarios/campaign.yaml, master seed
# 2026, whose cases the configuration was tuned on): any tumble axis at 1-7 deg/s, any Target attitude,
# a Chaser standoff of 1.2-2.0 m. Case i re-runs alone with `--rerun i`.
campaign:
  scenario: case_study.yaml      # base scenario, relative to this file
  n: 40                          # cases of the full campaign
  # Master seed: the date this spec was written (2026-12-24), chosen before any case was run; no
  # configuration value was tuned on its cases. It must stay different from the tuning campaign's 2026.
  seed: 20261224
  workers: null                  # LocalCluster workers; null: cores // 2 (a case keeps ~2 cores busy)
  case_timeout_s: 3600.0         # [s] wall-clock limit of one case (rdv run --timeout-s)
  processes: [recorder, ground, flight, plant]
  # As the tuning campaign (scenarios/campaign.yaml says why): flight's wall-clock plant_lost check at 2 s.
  overrides: [flight.safety.heartbeat_wall_timeout_s=2.0]
  keep_sessions: all             # all | failed (delete session.mcap of passed cases)
  tumble:                        # Target w_T0 (in T)
    axis: sphere                 # direction uniform on the sphere
    rate_deg_s: [1.0, 7.0]       # [deg/s] |w_T0| uniform; the LUT covers 4.5-5.5 (outside it: declared cold starts)
  target_attitude: uniform       # q_WT0 uniform on SO(3)
  # The Target's model errors and its position-prior error are the plant's own draws
  # (plant.target.model_error), from each case's seed: no key here.
  chaser:
    # Nominal start p_WT0_m + d direction_W, d uniform in standoff_m: the case study's +y side of the
    # Target. d = 2.0 m puts the centre at y = 1.25 m, the sphere (0.2 m) 0.25 m inside the +y wall
    # (y <= 1.5 m for the centre in the 2.8 x 3.4 x 1.4 m JEM box); d = 1.2 m leaves 1.4 cm between the
    # Chaser sphere and the Target's swept sphere (0.986 m). The spec refuses standoffs outside both.
    standoff_m: [1.2, 2.0]       # [m]
    direction_W: [0.0, 1.0, 0.0]
    p_WT0_m: [0.0, -0.75, 0.0]   # [m] the Target's nominal position (plant.target.p_WT0_m)
    offset_half_width_m: [0.1, 0.0, 0.1]  # [m] lateral placement error box (W x, z), unknown to flight
    # flight.pipeline.p_WC0 (SLAM's Chaser placement prior) = the case's nominal start: the Chaser's
    # team knows where it put the Chaser (not the offset, and nothing of the Target's truth).
    flight_prior: nominal
  quick:                         # --quick: a smoke test of the machinery, not of the mission
    n: 2
    overrides: [duration_s=5]
