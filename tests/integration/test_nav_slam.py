"""Chaser navigation from SLAM through real processes: the case study's first 20 s with nav_source slam.

Before the navigation started at the declared pose it had no estimate until SLAM's first keyframe (5 s
of bias calibration, then ~1 s of emulated cost) and tripped nav_stale at 1.2 s. Now: the declared rest
(no force, no torque, rest updates), SLAM's late poses where they belong, no navigation trip, and the
estimate against truth within a few cm / mm/s. About 5-30 s of wall time on two cores.
"""

from __future__ import annotations

import pytest

from replay.bench_pipeline import run_case_study
from replay.session_data import load_session

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def run20(tmp_path_factory):
    out = tmp_path_factory.mktemp("nav_slam_20s")
    return run_case_study(quick=False, out_dir=out, overrides=["duration_s=20", "flight.pipeline.nav_source=slam"],
                          timeout_s=300.0)  # fmt: skip


def test_slam_navigation_passes_the_first_20_s_without_a_navigation_trip(run20):
    assert all(c in (0, None, -2) for c in run20["returncodes"].values()), run20["returncodes"]
    assert run20["sim_time_s"] >= 19.9, run20.get("sim_time_s")
    events = load_session(run20["session"], streams=["events"]).events
    codes = [e.code for e in events]
    assert "NAV_SOURCE" in codes and "OBSERVE" in codes
    nav_trips = [f"{e.t_s:.2f} {e.code}: {e.reason}" for e in events if e.code.startswith("TRIP_NAV")]
    assert not nav_trips, nav_trips
    assert "SAFE_HOLD" not in codes
    hold = [e for e in events if e.code == "HOLD_POINT"]
    assert hold and hold[0].t_s >= 5.0  # station keeping only after the declared rest
    assert any("IMU biases initialised at rest" in e.reason for e in events)  # SLAM saw the Chaser at rest


def test_slam_navigation_error_against_truth_in_the_first_20_s(run20):
    """Measured at f9bcd83 (plant Target with its default model error): 1.49 / 4.88 cm, 4.80 / 7.26 mm/s
    (median / p95 over 0-20 s). The estimate follows SLAM's Chaser poses, themselves 4.7 cm off truth at
    20 s (re-run on the session); before SLAM's first pose (the 5 s rest) the error is below 0.2 cm."""
    assert run20["nav_pos_err_cm"] < 3.0 and run20["nav_pos_err_p95_cm"] < 8.0, run20
    assert run20["nav_vel_err_mm_s"] < 8.0 and run20["nav_vel_err_p95_mm_s"] < 12.0, run20
