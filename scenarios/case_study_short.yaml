# A shortened case study for CI: 60 s observation (polhode after 45 s), otherwise the section 4.4
# case study of scenarios/case_study.yaml (60 s approach, LUT warm start, ground bound), which this
# file extends: only what differs is here.
base: case_study.yaml
name: case_study_short
duration_s: 420.0          # [s] plant end (flight ends the run at MATED + 10 s)
flight:
  coordinator:
    observe_s: 60.0        # [s] shortened (paper: 120 s)
  slam:
    polhode:
      min_observation_s: 45.0   # [s] shortened (default 60 s)
      min_samples: 20
