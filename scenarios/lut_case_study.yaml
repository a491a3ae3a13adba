# The warm-start LUT of the case study and the campaign (assets/case_study_lut.npz), built with
#   rdv ground lut build --config scenarios/lut_case_study.yaml --out assets/case_study_lut.npz
# Fields: ground/planning_config.py (LutBuildConfig; the planner section defaults to flight's).
# Target states: attitude uniform on SO(3), |w_T0| uniform over the campaign's range; the
# case-study placement (Target at y = -0.75 m, Chaser start 1.5 m along +y); one minimum-energy
# start per row (no detour multi-start). 200 states x 12 delays = 2400 rows, 1371 feasible:
# the rest have the MP in a wall at arrival or during the hold, or fail the solve.
# Coverage is thin by nature: a close match (distance <= 0.5) needs the attitude within ~0.5 rad
# and the rate within ~0.5 deg/s in 6 dimensions; with 3000 states only ~18 % of campaign-like
# queries would find one (measured on the propagated states alone); against held-out 1-7 deg/s
# queries this table has a close row for 0.3 % (docs/results/planner_lut.md). The planner's own
# convex relaxation screen is what shortens the plans (rdv bench planner); a miss is a declared cold start.
lut:
  n_entries: 200
  seed: 2026
  chunk_size: 10
  n_workers: 2
  rate_min_deg_s: 4.5
  rate_max_deg_s: 5.5
  detour_m: 0.0
