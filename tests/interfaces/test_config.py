"""Typed config: errors name the field; overrides; ranges."""

from dataclasses import dataclass, field
from typing import Literal

import pytest

from interfaces.config import ConfigError, apply_overrides, build, pos, within
from interfaces.scenario import load_scenario


@dataclass
class Imu:
    rate_hz: float = field(default=62.5, metadata=pos("Hz"))
    axes: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata={"length": 3})


@dataclass
class Top:
    seed: int = 0
    mode: Literal["a", "b"] = "a"
    gain: float = field(default=1.0, metadata=within(0.0, 2.0, "1"))
    imu: Imu = field(default_factory=Imu)


def test_defaults_and_nested_values():
    cfg = build(Top, {"imu": {"rate_hz": 10}}, "plant")
    assert cfg.imu.rate_hz == 10.0 and cfg.mode == "a"


@pytest.mark.parametrize(
    "data, path, words",
    [
        ({"gain": 3.0}, "plant.gain", "outside allowed range [0.0, 2.0]"),
        ({"imu": {"rate_hz": -1}}, "plant.imu.rate_hz", "[Hz]"),
        ({"imu": {"rate_hz": "fast"}}, "plant.imu.rate_hz", "must be a number"),
        ({"imu": {"axes": [1, 2]}}, "plant.imu.axes", "must have 3 entries"),
        ({"mode": "c"}, "plant.mode", "not one of"),
        ({"seed": 1.5}, "plant.seed", "must be an integer"),
        ({"gian": 1.0}, "plant.gian", "unknown key"),
        ({"gain": float("nan")}, "plant.gain", "finite"),
    ],
)
def test_errors_name_the_field(data, path, words):
    with pytest.raises(ConfigError) as err:
        build(Top, data, "plant")
    assert err.value.field_path == path
    assert words in str(err.value)


def test_overrides_parse_yaml_values_and_create_sections():
    raw = apply_overrides({"timing": {"llp_slowdown": 10}}, ["timing.llp_slowdown=20", "plant.imu.axes=[1, 2, 3]"])
    assert raw["timing"]["llp_slowdown"] == 20
    assert raw["plant"]["imu"]["axes"] == [1, 2, 3]


def test_override_into_a_value_is_an_error():
    with pytest.raises(ConfigError, match="timing.llp_slowdown"):
        apply_overrides({"timing": {"llp_slowdown": 10}}, ["timing.llp_slowdown.x=1"])


def test_case_study_scenario_loads(repo_root):
    sc = load_scenario(repo_root / "scenarios" / "case_study.yaml", ["seed=5"])
    assert sc.common.seed == 5 and sc.common.clock == "lockstep"


def test_unknown_scenario_section_is_named(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("plnat: {}\n")
    with pytest.raises(ConfigError, match="plnat"):
        load_scenario(p)
