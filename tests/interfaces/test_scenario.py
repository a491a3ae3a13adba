"""interfaces.scenario: scenario files (with a base) and process start-up helpers."""

import gc
import textwrap

import pytest

from interfaces.config import ConfigError, apply_overrides
from interfaces.scenario import REPO_ROOT, freeze_startup_heap, load_scenario


def test_freeze_startup_heap_moves_the_start_up_objects_out_of_the_collected_generations():
    gc.unfreeze()
    keep = [[i] for i in range(10_000)]  # a start-up heap: long-lived containers
    try:
        freeze_startup_heap()
        assert gc.get_freeze_count() >= len(keep)
        assert sum(gc.get_count()) < 100  # nothing left for the next collections to scan
    finally:
        gc.unfreeze()


def _write(p, text):
    p.write_text(textwrap.dedent(text))
    return p


def test_a_base_scenario_is_merged_key_by_key_and_lists_are_replaced(tmp_path):
    _write(tmp_path / "full.yaml", """
        name: full
        seed: 3
        flight:
          coordinator: {observe_s: 120.0, auto_start: false}
          mpc: {tube: {R_diag: [30.0, 30.0, 30.0]}}
        """)
    short = _write(tmp_path / "short.yaml", """
        base: full.yaml
        name: short
        flight:
          coordinator: {observe_s: 60.0}
          mpc: {tube: {R_diag: [5.0, 5.0, 5.0]}}
        """)
    raw = load_scenario(short, ["flight.coordinator.auto_start=true"]).raw
    assert raw["name"] == "short" and raw["seed"] == 3 and "base" not in raw
    assert raw["flight"]["coordinator"] == {"observe_s": 60.0, "auto_start": True}
    assert raw["flight"]["mpc"]["tube"]["R_diag"] == [5.0, 5.0, 5.0]
    assert load_scenario(tmp_path / "full.yaml").raw["flight"]["coordinator"]["observe_s"] == 120.0


def test_a_base_chain_that_loops_or_a_bad_base_is_refused_by_name(tmp_path):
    _write(tmp_path / "a.yaml", "base: b.yaml\nname: a\n")
    _write(tmp_path / "b.yaml", "base: a.yaml\nname: b\n")
    with pytest.raises(ConfigError, match="base.*own base"):
        load_scenario(tmp_path / "a.yaml")
    _write(tmp_path / "c.yaml", "base: [x]\n")
    with pytest.raises(ConfigError, match="base"):
        load_scenario(tmp_path / "c.yaml")
    _write(tmp_path / "d.yaml", "base: missing.yaml\n")
    with pytest.raises(ConfigError, match="missing.yaml.*not found"):
        load_scenario(tmp_path / "d.yaml")


def test_the_short_case_study_is_the_case_study_with_its_name_and_four_changes():
    full = load_scenario(REPO_ROOT / "scenarios" / "case_study.yaml").raw
    short = load_scenario(REPO_ROOT / "scenarios" / "case_study_short.yaml").raw
    changes = [
        "name=case_study_short",
        "duration_s=420.0",
        "flight.coordinator.observe_s=60.0",
        "flight.slam.polhode.min_observation_s=45.0",
        "flight.slam.polhode.min_samples=20",
    ]
    assert short == apply_overrides(full, changes)
