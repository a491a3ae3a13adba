# The paper's section 4.4 case study. Defaults of every section are the case study's values
# (see the config dataclasses of each package); this file names what a user most often changes.
name: case_study
seed: 7
clock: lockstep            # lockstep (deterministic, faster than real time) or realtime
duration_s: 300.0          # [s] sim time after which the plant ends the run
bus:
  heartbeat_period_s: 0.1  # [s]
timing:
  llp_slowdown: 10.0       # emulated ARM slowdown of the LLP (paper's assumption)
  mlp_slowdown: 10.0
recorder:
  flush_period_s: 0.5      # [s] a recorder crash loses at most about this much data
