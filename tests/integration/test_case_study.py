"""The shortened case study (scenarios/case_study_short.yaml) through real processes and Zenoh.

`rdv run` starts plant, ground, flight and the recorder as OS processes; the verdict comes
from the recorded truth (`replay.evaluate`): MP reached within 5 cm and 1 cm/s in the
Target's rotating frame and held 10 s, no collision, no constraint violation, every ground
artifact hash in the log. Takes a few minutes of wall time on two cores.
"""

from __future__ import annotations

import pytest

from replay.bench_pipeline import run_case_study

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    return run_case_study(quick=True, out_dir=tmp_path_factory.mktemp("case_study_short"), timeout_s=900.0)


def test_processes_end_cleanly(summary):
    assert summary["returncodes"].get("flight") == 0, summary["returncodes"]
    assert summary["final_state"] == "MISSION_MATED", (summary["final_state"], summary["final_reason"])


def test_success_against_truth(summary):
    assert summary["success"], summary["why"]
    assert summary["mp_pos_err_cm"] <= 5.0
    assert summary["mp_vel_err_mm_s"] <= 10.0
    assert summary["collisions"] == 0
    assert summary["constraint_violations"] == 0
    assert summary["min_clearance_m"] > 0.0


def test_ground_artifacts_in_the_log(summary):
    arts = summary["artifacts"]
    assert len(arts.get("tube", "")) == 64
    assert arts.get("lut"), arts
    assert arts.get("ucbound"), arts
