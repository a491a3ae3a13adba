"""Flight and plant as separate OS processes over loopback Zenoh, in lockstep.

`rdv plant` and `rdv flight` are started by `flight.bench_timing.run_plant_and_flight`, which
watches them from a third session (truth, commands, timing reports, events).
"""

from __future__ import annotations

import pytest

from flight.bench_timing import run_plant_and_flight, summarize

pytestmark = pytest.mark.integration

LLP_TASKS = ("nav", "ctl", "tracker")
PLANT = ["plant.hazcam.enabled=false"]  # no SLAM yet: the HazCam costs the plant time for nothing


def _check_run(obs):
    assert obs.returncodes == {"plant": 0, "flight": 0}, obs.logs
    assert obs.timing is not None and obs.hold_point is not None


@pytest.mark.slow
def test_station_keeping_60s_at_slowdown_10_has_no_llp_misses():
    obs = run_plant_and_flight(60.0, ["timing.llp_slowdown=10", "timing.mlp_slowdown=10"], PLANT)
    _check_run(obs)
    s = summarize(obs, 10.0, 60.0, "measured")
    assert obs.sim_s == pytest.approx(60.0)
    for name in LLP_TASKS:
        assert s["misses"][name] == 0, s
    assert s["hold_error_cm"] < 5.0, s
    assert not s["safe_hold"], [e.reason for e in obs.events if e.severity >= 3]


def test_station_keeping_short_run_over_zenoh():
    """The quick version of the above (20 s), for the default test run."""
    obs = run_plant_and_flight(20.0, ["timing.llp_slowdown=10", "timing.mlp_slowdown=10"], PLANT)
    _check_run(obs)
    s = summarize(obs, 10.0, 20.0, "measured")
    for name in LLP_TASKS:
        assert s["misses"][name] == 0, s
    assert s["hold_error_cm"] < 5.0, s
    # every tick was commanded: the plant saw one PMC command per tick
    ticks = {t for t, _, _ in obs.commands}
    assert len(ticks) >= 0.99 * 20.0 / 0.016


def test_overrun_slowdown_counts_misses_policy_acts_chaser_holds():
    # Deterministic costs x30: ctl (12 ms) over its 8 ms budget and, after nav, past the tick;
    # the tracker (216 ms) past its 200 ms period. skip_next / degrade act; the hold survives.
    ov = ["timing.mode=deterministic", "timing.llp_slowdown=30", "timing.mlp_slowdown=30"]
    obs = run_plant_and_flight(30.0, ov, PLANT)
    _check_run(obs)
    s = summarize(obs, 30.0, 30.0, "deterministic")
    assert s["misses"]["ctl"] > 0 and s["skipped"]["ctl"] > 0
    assert s["overruns"]["tracker"] > 0
    assert s["hold_error_cm"] < 5.0, s
    codes = {e.code for e in obs.events}
    assert {"OVERRUN", "DEADLINE_MISS", "SKIPPED"} <= codes


def test_deterministic_mode_twice_gives_identical_control_outputs():
    ov = ["timing.mode=deterministic", "timing.llp_slowdown=10", "timing.mlp_slowdown=10"]
    a = run_plant_and_flight(10.0, ov, PLANT)
    b = run_plant_and_flight(10.0, ov, PLANT)
    _check_run(a)
    _check_run(b)
    assert len(a.commands) >= 600
    assert sorted(a.commands) == sorted(b.commands)


def test_flight_started_before_the_plant_does_not_take_its_start_up_for_a_lost_plant(tmp_path, repo_root):
    """`rdv run` starts flight before the plant, which then imports and builds its scene for
    seconds: the wall-clock plant_lost check is armed by the first clock tick, not before."""
    from interfaces.launch import run, summarise

    scenario = str(repo_root / "scenarios" / "case_study_short.yaml")
    res = run(scenario, ["duration_s=4", "plant.hazcam.enabled=false", "flight.pipeline.enabled=false"],
              tmp_path, timeout_s=120.0, processes=("recorder", "flight", "plant"))  # fmt: skip
    summary = summarise(res)
    assert res.returncodes == {"recorder": 0, "flight": 0, "plant": 0}, (tmp_path / "flight.log").read_text()
    assert summary["sim_time_s"] >= 3.9, summary
    trips = [e for e in summary["events"] if "SAFE_HOLD" in e or "plant_lost" in e]
    assert not trips and summary["final_state"] == "MISSION_IDLE", (trips, summary["final_state"])  # no ground
