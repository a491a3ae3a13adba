"""rdv campaign: deterministic case generation within the spec, outcome fields, and real tiny campaigns."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ground import campaign as cp
from ground.campaign_config import CampaignSpec, ChaserSpec, TumbleSpec
from interfaces.config import ConfigError, build


def _spec(**kw) -> CampaignSpec:
    return replace(cp.load_spec()[0], **kw)


def test_repository_spec_loads():
    spec, path = cp.load_spec()
    assert spec.n >= 20 and path.name == "campaign.yaml"
    assert cp.scenario_path(spec, path).name == "case_study.yaml"


def test_cases_are_deterministic_and_within_the_spec():
    spec = _spec(
        tumble=TumbleSpec(axis="sphere", rate_deg_s=(1.5, 4.0)),
        chaser=ChaserSpec(p_WC0_nominal_m=(0.0, 0.75, 0.0), offset_half_width_m=(0.1, 0.05, 0.0)),
    )
    a = [cp.draw_case(spec, 11, i) for i in range(300)]
    b = [cp.draw_case(spec, 11, i) for i in reversed(range(300))][::-1]
    assert a == b  # a pure function of (spec, master seed, id): order and N do not matter
    assert a != [cp.draw_case(spec, 12, i) for i in range(300)]
    w = np.array([c.w_T0_deg_s for c in a])
    rate = np.linalg.norm(w, axis=1)
    assert np.all(rate >= 1.5 - 1e-8) and np.all(rate <= 4.0 + 1e-8)
    assert np.allclose(rate, [c.rate_deg_s for c in a])
    off = np.array([c.chaser_offset_m for c in a])
    assert np.all(np.abs(off) <= np.array([0.1, 0.05, 0.0]) + 1e-12)
    assert np.allclose(np.array([c.p_WC0_m for c in a]) - off, [0.0, 0.75, 0.0], atol=2e-9)
    assert all(c.q_WT0 == (0.0, 0.0, 0.0, 1.0) for c in a)
    assert len({c.seed for c in a}) == 300
    # directions cover the sphere: mean near zero, every octant hit
    d = w / rate[:, None]
    assert np.linalg.norm(d.mean(axis=0)) < 0.2
    assert len({tuple(np.sign(x)) for x in d}) == 8


def test_cone_fixed_and_uniform_attitude_modes():
    axis = (0.0, 0.0, 1.0)
    cone = _spec(tumble=TumbleSpec(axis="cone", axis_T=axis, cone_half_angle_deg=20.0, rate_deg_s=(3.0, 3.0)))
    ang = [
        math.degrees(math.acos(c.w_T0_deg_s[2] / c.rate_deg_s)) for c in (cp.draw_case(cone, 3, i) for i in range(200))
    ]
    assert max(ang) <= 20.0 + 1e-4 and max(ang) > 15.0
    fixed = _spec(tumble=TumbleSpec(axis="fixed", axis_T=(0.0, 2.0, 2.0), rate_deg_s=(3.53 * math.sqrt(2),) * 2))
    assert np.allclose(cp.draw_case(fixed, 3, 5).w_T0_deg_s, [0.0, 3.53, 3.53], atol=1e-8)
    uni = _spec(target_attitude="uniform")
    qs = np.array([cp.draw_case(uni, 3, i).q_WT0 for i in range(200)])
    assert np.allclose(np.linalg.norm(qs, axis=1), 1.0, atol=1e-8) and np.all(qs[:, 3] >= 0)
    # switching the attitude option leaves the other draws of each case unchanged
    base = cp.draw_case(_spec(), 3, 7)
    other = cp.draw_case(uni, 3, 7)
    assert (base.seed, base.w_T0_deg_s, base.p_WC0_m) == (other.seed, other.w_T0_deg_s, other.p_WC0_m)


def test_case_overrides_parse_back_to_the_drawn_values():
    from interfaces.config import parse_override

    c = cp.draw_case(_spec(target_attitude="uniform"), 5, 2)
    got = dict((".".join(k), v) for k, v in map(parse_override, c.overrides()))
    assert got["seed"] == c.seed
    assert got["plant.target.w_T0_deg_s"] == list(c.w_T0_deg_s)
    assert got["plant.target.q_WT0"] == list(c.q_WT0)
    assert got["plant.chaser.p_WC0_m"] == list(c.p_WC0_m)


def test_bad_spec_names_the_field():
    with pytest.raises(ConfigError, match=r"campaign\.tumble\.rate_deg_s"):
        build(CampaignSpec, {"tumble": {"rate_deg_s": [5.0, 2.0]}}, "campaign")
    with pytest.raises(ConfigError, match=r"campaign\.tumble\.axs"):
        build(CampaignSpec, {"tumble": {"axs": "sphere"}}, "campaign")
    with pytest.raises(ConfigError, match=r"campaign\.processes"):
        build(CampaignSpec, {"processes": ["plant", "planner"]}, "campaign")
    assert cp.main(["--rerun", "x"]) == 2


def test_rerun_lists_exactly_the_same_case(capsys):
    assert cp.main(["--list", "--n", "20"]) == 0
    all_cases = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert cp.main(["--list", "--rerun", "17"]) == 0
    again = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert again == [all_cases[17]]
    spec, _ = cp.load_spec()
    assert again[0]["w_T0_deg_s"] == list(cp.draw_case(spec, spec.seed, 17).w_T0_deg_s)


def _summary(**kw):
    s = {
        "run_dir": "x",
        "returncodes": {"recorder": 0, "ground": 0, "flight": 0, "plant": 0},
        "wall_s": 10.0,
        "session": "x/session.mcap",
        "session_bytes": 100,
        "sim_time_s": 2.0,
        "final_state": "MISSION_OBSERVE",
        "final_reason": "r",
        "events": [],
        "messages": {"a": 1},
    }
    s.update(kw)
    return s


def test_outcome_keeps_success_and_completion_apart(tmp_path):
    o = cp.outcome(_summary(), 0, 100.0, False, tmp_path)
    assert (o["status"], o["success"], o["completed"], o["passed"], o["errors"]) == ("completed", None, True, True, [])
    assert o["metrics"] == {"session_bytes": 100}
    o = cp.outcome(_summary(success=False, mp_pos_err_cm=7.5), 0, 100.0, False, tmp_path)
    assert (o["status"], o["success"], o["completed"], o["passed"]) == ("failure", False, True, False)
    assert o["metrics"]["mp_pos_err_cm"] == 7.5
    o = cp.outcome(_summary(success={"success": True, "min_clearance_m": 0.2}), 0, 100.0, False, tmp_path)
    assert o["status"] == "success" and o["metrics"]["success.min_clearance_m"] == 0.2
    o = cp.outcome(
        _summary(verdict={"collisions": 0, "path": [1, 2], "deep": {"x": 1}}, why=["never MATED"]),
        0,
        100.0,
        False,
        tmp_path,
    )
    assert o["metrics"] == {"session_bytes": 100, "verdict.collisions": 0, "verdict.path": [1, 2]}  # no counts
    assert o["why"] == ["never MATED"]
    (tmp_path / "plant.log").write_text("Traceback\nValueError: boom\n")
    o = cp.outcome(_summary(returncodes={"plant": 1, "flight": -2}), 1, 100.0, False, tmp_path)
    assert o["status"] == "incomplete" and not o["completed"]
    assert len(o["errors"]) == 1 and "plant exited 1" in o["errors"][0] and "boom" in o["errors"][0]
    o = cp.outcome(_summary(wall_s=100.5), 0, 100.0, False, tmp_path)
    assert o["status"] == "incomplete" and "limit" in o["errors"][0]
    o = cp.outcome(_summary(session_error="McapError: cut"), 0, 100.0, False, tmp_path)
    assert not o["completed"] and "unreadable" in o["errors"][0]
    o = cp.outcome(None, 2, 100.0, False, tmp_path)
    assert o["status"] == "error" and "exited 2" in o["errors"][0]


def test_rates_count_only_measured_successes():
    rows = [
        {"case_id": 0, "success": True, "completed": True, "passed": True, "wall_s": 2.0},
        {"case_id": 1, "success": None, "completed": True, "passed": True, "wall_s": 4.0},
        {"case_id": 2, "success": False, "completed": True, "passed": False, "wall_s": 3.0},
    ]
    r = cp.rates(rows)
    assert r["success_rate"] == 0.5 and r["n_success_measured"] == 2
    assert r["completion_rate"] == 1.0 and r["failed_case_ids"] == [2] and r["wall_s_mean"] == 3.0
    assert r["by_status"] == {"None": 3}  # rows without a status are counted too
    for row, status in zip(rows, ("success", "completed", "failure"), strict=True):
        row["status"] = status
    assert cp.rates(rows)["by_status"] == {"completed": 1, "failure": 1, "success": 1}
    assert cp.rates(rows[1:2])["success_rate"] is None


def _read_csv(out: Path) -> list[dict]:
    with open(out / "campaign.csv", newline="") as f:
        return list(csv.DictReader(f))


def _expected_status(summary: dict, completed: bool) -> str:
    if isinstance(summary.get("success"), bool):
        return "success" if summary["success"] else "failure"
    return "completed" if completed else "incomplete"


def test_tiny_campaign_on_a_local_cluster_then_resume(tmp_path, capsys):
    """Two real 4-process runs of 2 s sim time on a 1-worker LocalCluster; resuming runs nothing.

    The flight pipeline is switched off: this tests the campaign machinery, not the mission."""
    out = tmp_path / "camp"
    common = ["--n", "2", "--out", str(out), "--set", "duration_s=2", "--set", "flight.pipeline.enabled=false"]
    args = common + ["--seed", "5"]
    rc = cp.main(args + ["--workers", "1"])
    doc = json.loads((out / "campaign.json").read_text())
    assert rc == (0 if doc["rates"]["n_passed"] == 2 else 1)
    assert doc["rates"]["n_cases"] == 2 and doc["rates"]["n_completed"] == 2
    spec, _ = cp.load_spec()
    for row in doc["cases"]:
        case = cp.draw_case(spec, 5, row["case_id"])
        assert row["params"]["w_T0_deg_s"] == list(case.w_T0_deg_s)
        run_dir = Path(row["run_dir"])
        summary = json.loads((run_dir / "summary.json").read_text())
        assert row["completed"] and row["errors"] == []
        assert row["success"] == (summary["success"] if isinstance(summary.get("success"), bool) else None)
        assert row["status"] == _expected_status(summary, True)
        assert row["sim_time_s"] == pytest.approx(2.0, abs=0.05) and row["final_state"] is not None
        assert (run_dir / "session.mcap").stat().st_size > 0
        assert f"seed={case.seed}" in row["command"] and row["wall_s"] > 0
    rows = _read_csv(out)
    assert [r["case_id"] for r in rows] == ["0", "1"]
    assert [r["status"] for r in rows] == [r["status"] for r in doc["cases"]]
    first = (out / "campaign.csv").read_text()
    capsys.readouterr()

    cp.main(args + ["--workers", "0"])  # resume: both cases are in the table
    assert "2 already in the table, 0 to run" in capsys.readouterr().out
    assert (out / "campaign.csv").read_text() == first
    assert cp.main(common + ["--seed", "6", "--workers", "0"]) == 2  # another campaign in this table: refused


def test_a_failing_case_keeps_its_directory_and_reruns_alone(tmp_path):
    """A plant config error: tabulated as not completed, logs kept; `--rerun 0` repeats exactly it."""
    out = tmp_path / "bad"
    args = ["--n", "1", "--out", str(out), "--workers", "0", "--set", "duration_s=1"]
    args += ["--set", "plant.hazcam.rate_hz=1000"]
    assert cp.main(args) == 1
    row = json.loads((out / "campaign.json").read_text())["cases"][0]
    assert not row["completed"] and not row["passed"] and row["status"] in ("failure", "incomplete")
    assert any("plant exited" in e and "rate_hz" in e for e in row["errors"]), row["errors"]
    assert "rate_hz" in (Path(row["run_dir"]) / "plant.log").read_text()

    (Path(row["run_dir"]) / "marker").write_text("old run")
    assert cp.main(args + ["--rerun", "0"]) == 1
    again = json.loads((out / "campaign.json").read_text())["cases"]
    assert len(again) == 1 and again[0]["params"] == row["params"] and again[0]["command"] == row["command"]
    assert not (Path(row["run_dir"]) / "marker").exists()  # a fresh run directory


# --------------------------------------------------------------------------- issue 21: the held-out campaign

HELDOUT = Path(__file__).resolve().parents[2] / "scenarios" / "campaign_heldout.yaml"


def test_heldout_spec_is_wider_and_from_another_master_seed():
    spec, _ = cp.load_spec(HELDOUT)
    tuning, _ = cp.load_spec()
    assert spec.n == 40 and spec.seed != tuning.seed == 2026
    assert (spec.tumble.axis, spec.tumble.rate_deg_s, spec.target_attitude) == ("sphere", (1.0, 7.0), "uniform")
    assert spec.chaser.standoff_m == (1.2, 2.0) and spec.chaser.flight_prior == "nominal"
    # the seeds of its cases are none of the tuning campaign's (its 40 cases and well beyond)
    held = {cp.draw_case(spec, spec.seed, i).seed for i in range(spec.n)}
    tuned = {cp.draw_case(tuning, tuning.seed, i).seed for i in range(1000)}
    assert len(held) == spec.n and not held & tuned


def test_heldout_draws_hold_their_ranges_and_keep_the_chaser_in_the_room():
    from flight.planning.geometry import load_geometry

    spec, _ = cp.load_spec(HELDOUT)
    cases = [cp.draw_case(spec, spec.seed, i) for i in range(2000)]
    w = np.array([c.w_T0_deg_s for c in cases])
    rate = np.linalg.norm(w, axis=1)
    assert np.all(rate >= 1.0 - 1e-8) and np.all(rate <= 7.0 + 1e-8) and rate.min() < 1.1 and rate.max() > 6.9
    assert len({tuple(np.sign(x)) for x in w}) == 8  # any axis
    q = np.array([c.q_WT0 for c in cases])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-8) and np.linalg.norm(q[:, :3].mean(axis=0)) < 0.1
    p_WT0 = np.array([0.0, -0.75, 0.0])
    nominal = np.array([c.p_WC0_m for c in cases]) - np.array([c.chaser_offset_m for c in cases])
    d = np.array([c.standoff_m for c in cases])
    assert np.all(d >= 1.2 - 1e-9) and np.all(d <= 2.0 + 1e-9) and d.min() < 1.25 and d.max() > 1.95
    assert np.allclose(nominal, p_WT0 + np.outer(d, [0.0, 1.0, 0.0]), atol=2e-9)  # +y of the Target
    assert np.allclose(nominal, [c.p_WC0_nominal_m for c in cases], atol=2e-9)
    off = np.array([c.chaser_offset_m for c in cases])
    assert np.all(np.abs(off[:, [0, 2]]) <= 0.1 + 1e-12) and np.all(off[:, 1] == 0.0)  # lateral only
    # the Chaser sphere inside the JEM box, and clear of the Target's swept sphere
    p = np.array([c.p_WC0_m for c in cases])
    half = np.array([2.8, 3.4, 1.4]) / 2
    assert np.all(np.abs(p) + 0.2 <= half + 1e-12) and p[:, 1].max() <= 1.5
    g = load_geometry()
    assert np.linalg.norm(p - p_WT0, axis=1).min() > g.bounding_radius_m + g.chaser_radius_m
    # flight is told the nominal start, never the offset
    assert all(c.flight_p_WC0_m == c.p_WC0_nominal_m for c in cases)


def test_heldout_case_overrides_reach_the_plant_and_flight_configs():
    from flight.config import flight_config_from_scenario
    from interfaces.config import parse_override
    from interfaces.scenario import load_scenario
    from sim_plant.config import load_plant_config

    spec, path = cp.load_spec(HELDOUT)
    c = cp.draw_case(spec, spec.seed, 7)
    got = dict((".".join(k), v) for k, v in map(parse_override, c.overrides()))
    assert got["flight.pipeline.p_WC0"] == list(c.p_WC0_nominal_m) != list(c.p_WC0_m)
    sc = load_scenario(cp.scenario_path(spec, path), list(spec.overrides) + c.overrides())
    data = dict(sc.section("plant"))
    data.setdefault("seed", sc.common.seed)  # as sim_plant/main.py: the scenario's one seed, unless plant sets one
    plant = load_plant_config(data)
    assert "seed" not in sc.section("plant") and plant.seed == c.seed
    assert plant.chaser.p_WC0_m == c.p_WC0_m and plant.target.w_T0_deg_s == c.w_T0_deg_s
    assert tuple(flight_config_from_scenario(sc.raw).pipeline.p_WC0) == c.p_WC0_nominal_m


def test_the_tuning_campaign_draws_and_key_are_unchanged_by_the_standoff_option():
    spec, path = cp.load_spec()
    c = cp.draw_case(spec, 2026, 3)  # its values before the option existed (commit bcdfb0d)
    assert (c.seed, c.w_T0_deg_s, c.p_WC0_m) == (1187655065, (0.325727013, 4.579664668, 0.502837044),
                                                 (0.069539722, 0.828487553, 0.034932577))  # fmt: skip
    assert c.flight_p_WC0_m is None and not any(o.startswith("flight.pipeline.p_WC0") for o in c.overrides())
    assert "standoff_m" not in cp._chaser_key(spec.chaser)
    assert "standoff_m" in cp._chaser_key(cp.load_spec(HELDOUT)[0].chaser)


def test_standoffs_outside_the_room_or_inside_the_target_are_refused_naming_the_field():
    from ground.campaign_config import ROOM_SIZE_M
    from sim_plant.config import WorkspaceConfig

    assert tuple(WorkspaceConfig().size_m) == ROOM_SIZE_M
    ok = {"standoff_m": [1.2, 2.0], "offset_half_width_m": [0.1, 0.0, 0.1]}
    build(CampaignSpec, {"chaser": ok}, "campaign")
    for bad, why in (({"standoff_m": [1.2, 2.3]}, "outside the room"), ({"standoff_m": [1.1, 2.0]}, "swept sphere"),
                     ({"standoff_m": [2.0, 1.2]}, "lower bound"), ({"offset_half_width_m": [0.1, 0.0, 0.55]}, "room"),
                     ({"direction_W": [0.0, 0.0, 0.0]}, "non-zero")):  # fmt: skip
        with pytest.raises(ConfigError, match=r"campaign\.chaser\.(standoff_m|direction_W).*" + why):
            build(CampaignSpec, {"chaser": {**ok, **bad}}, "campaign")
    with pytest.raises(ConfigError, match=r"campaign\.chaser\.standoff_m"):
        build(CampaignSpec, {"chaser": {"standoff_m": [-1.0, 2.0]}}, "campaign")


def test_outcome_and_rates_count_refusals_apart_and_the_csv_has_the_headline_columns(tmp_path):
    def row(i, **summary):
        s = _summary(**summary)
        return {"case_id": i, **cp.outcome(s, s.get("exit_code", 0), 100.0, False, tmp_path), "wall_s": 1.0,
                "worker_host": "h", "run_dir": "d", "command": "c", "params": {"seed": 100 + i}}  # fmt: skip

    metrics = {"mp_pos_err_cm": 2.5, "collisions": 0, "nav_pos_err_cm": 0.8, "nav_vel_err_mm_s": 1.9}
    rows = {
        0: row(0, success=True, outcome="mated", exit_code=0, refused=False, **metrics),
        1: row(1, success=False, outcome="refused", exit_code=3, refused=True, refusal_reason="beyond_authority"),
        2: row(2, success=False, outcome="failed", exit_code=1, refused=False, mp_pos_err_cm=7.0, collisions=0),
        3: row(3, success=False, outcome="crashed", exit_code=4, outcome_why=["evaluation failed: boom"]),
    }
    assert [rows[i]["status"] for i in range(4)] == ["success", "refused", "failure", "failure"]
    assert [rows[i]["completed"] for i in range(4)] == [True, True, True, False]
    assert rows[3]["errors"] == ["rdv run exited 4: evaluation failed: boom"]
    r = cp.rates(list(rows.values()))
    assert (r["n_success"], r["n_success_measured"], r["n_refused"], r["n_feasible"]) == (1, 4, 1, 3)
    assert r["success_rate"] == 0.25 and r["success_rate_feasible"] == pytest.approx(0.3333, abs=1e-4)
    assert r["refusal_reasons"] == {"beyond_authority": 1}
    line = cp._rate_line(r)
    assert "refused 1 {'beyond_authority': 1}" in line and "over the feasible (not refused) 33.3% (1/3)" in line
    cp.write_table(tmp_path, {"campaign_key": "k"}, rows)
    csv_rows = _read_csv(tmp_path)
    head = list(csv_rows[0])
    assert head[:10] == ["case_id", "case", "seed", "success", "refused", "reason", "mp_pos_err_cm", "collisions",
                         "nav_pos_err_cm", "nav_vel_err_mm_s"]  # fmt: skip
    assert "summary.mp_pos_err_cm" in head and "outcome" in head
    assert [(x["case"], x["seed"], x["refused"], x["reason"]) for x in csv_rows[:2]] == [
        ("0", "100", "False", ""), ("1", "101", "True", "beyond_authority")]  # fmt: skip
    assert (csv_rows[0]["mp_pos_err_cm"], csv_rows[0]["nav_pos_err_cm"], csv_rows[0]["nav_vel_err_mm_s"]) == (
        "2.5", "0.8", "1.9")  # fmt: skip


CASE_STUDY_NAV = "localization"  # scenarios/case_study.yaml's flight.pipeline.nav_source


@pytest.mark.parametrize("spec_path", [HELDOUT, None])
def test_the_case_study_and_every_campaign_case_run_on_measured_timing_against_the_target_as_built(spec_path):
    """Measured timing, the Target as built and the case study's navigation in every case (issue 21); SLAM's
    localization aid on whichever nav_source steers (scenarios/case_study.yaml says why it is localization)."""
    from flight.config import flight_config_from_scenario
    from interfaces.scenario import load_scenario
    from sim_plant.config import load_plant_config

    spec, path = cp.load_spec(spec_path) if spec_path else cp.load_spec()
    for i in (0, 1):
        c = cp.draw_case(spec, spec.seed, i)
        sc = load_scenario(cp.scenario_path(spec, path), list(spec.overrides) + c.overrides())
        fc = flight_config_from_scenario(sc.raw)
        assert fc.pipeline.nav_source == CASE_STUDY_NAV and fc.slam.localization.enabled
        assert fc.timing.mode == "measured"
        data = dict(sc.section("plant"))
        data.setdefault("seed", sc.common.seed)
        me = load_plant_config(data).target.model_error
        assert me.geometry_sigma_m >= 0.01 and me.com_sigma_m >= 0.01 and me.p_WT_sigma_m >= 0.05
        assert me.moment_rel_sigma >= 0.05 and me.axes_sigma_deg >= 1.0
