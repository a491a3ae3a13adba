"""Adapters that turn the algorithm components into executive tasks (issue 8).

estimation_task: SLAM (IMU + HazCam) -> Target estimate (and optionally Chaser poses);
planning_task: the planner with its LUT warm start; bound_client: the ground bound query as
data (and its wire form, for flight/process.py); approach_task: tube MPC on the re-rotated
plan; mission: the phase logic the coordinator task runs (CHARACTERIZE .. MATED).
"""
