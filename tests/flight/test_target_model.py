"""Flight knows the Target only through its a-priori model (flight/target_model.py), never the plant's truth."""

import ast
from pathlib import Path

import numpy as np
import pytest
import yaml

from flight.config import flight_config_from_scenario
from flight.target_model import J_ENVISAT_T, TargetModelConfig, load_target_model
from interfaces.config import ConfigError
from interfaces.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
FLIGHT = REPO / "flight"


def test_flight_config_ignores_the_plant_section_whatever_it_holds():
    """The plant's Target (its file, inertia, placement, model error) changes nothing flight builds."""
    base = load_scenario(REPO / "scenarios" / "case_study.yaml").raw
    other = yaml.safe_load(yaml.safe_dump(base))
    other.setdefault("plant", {}).setdefault("target", {}).update(
        inertia_T_kgm2=[[1.0, 0, 0], [0, 2.0, 0], [0, 0, 2.5]], p_WT0_m=[0.3, -0.2, 0.1],
        model_error={"geometry_sigma_m": 0.05, "com_sigma_m": 0.05},
    )
    a, b = flight_config_from_scenario(base), flight_config_from_scenario(other)
    assert a == b
    ma, mb = load_target_model(a.target), load_target_model(b.target)
    np.testing.assert_array_equal(ma.J_T, np.reshape(J_ENVISAT_T, (3, 3)))
    np.testing.assert_array_equal(ma.J_T, mb.J_T)
    assert ma.geometry.digest == mb.geometry.digest


def _sources():
    """Flight's modules; its benchmarks (bench_*.py) are evaluators that score flight against the truth."""
    return [p for p in FLIGHT.rglob("*.py") if "__pycache__" not in p.parts and not p.name.startswith("bench_")]


def _is_plant(node) -> bool:
    return isinstance(node, ast.Constant) and node.value == "plant"


def test_no_flight_module_reaches_the_plant_or_its_truth():
    """No import of sim_plant; no read of the scenario's `plant` section; no subscription to plant/truth;
    no mention of the model error that draws the truth."""
    bad = []
    for path in _sources():
        text = path.read_text()
        tree = ast.parse(text)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "sim_plant":
                bad.append(f"{path.name}: from {node.module} import")
            elif isinstance(node, ast.Import) and any(a.name.split(".")[0] == "sim_plant" for a in node.names):
                bad.append(f"{path.name}: import sim_plant")
            elif isinstance(node, ast.Constant) and node.value in ("plant/truth", "model_error"):
                bad.append(f"{path.name}:{node.lineno}: {node.value!r}")
            elif isinstance(node, ast.Subscript) and _is_plant(node.slice):
                bad.append(f"{path.name}:{node.lineno}: [\"plant\"]")
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
                  and node.args and _is_plant(node.args[0])):  # fmt: skip
                bad.append(f"{path.name}:{node.lineno}: .get(\"plant\")")
    assert not bad, bad


def test_the_old_places_of_the_model_are_refused_with_the_new_one():
    for tree, where in (
        ({"flight": {"pipeline": {"J_T": list(J_ENVISAT_T)}}}, "flight.target.J_T"),
        ({"flight": {"slam": {"graph": {"prior_p_WT_m": [0, 0, 0]}}}}, "flight.target.p_WT_prior_m"),
        ({"flight": {"p_WT_prior": [0, 0, 0]}}, "flight.target.p_WT_prior_m"),
        ({"flight": {"slam": {"geometry_file": "x.yaml"}}}, "flight.target.geometry_file"),
    ):
        with pytest.raises(ConfigError, match=where.replace(".", r"\.")):
            flight_config_from_scenario(tree)
    with pytest.raises(ConfigError, match=r"flight\.target\.geometry_file"):
        flight_config_from_scenario({"flight": {"target": {"geometry_file": "no_such_target.yaml"}}})
    with pytest.raises(ConfigError, match=r"flight\.target\.J_T"):
        TargetModelConfig(J_T=(1.0,) * 9).validate()


def test_every_consumer_reads_the_one_model(tmp_path):
    """With flight.target naming another geometry file and inertia, the SLAM, the estimation task, the
    planner and the mission's mating point all use it."""
    from flight.executive.executive import FlightExecutive

    geom = yaml.safe_load((REPO / "assets" / "target_envisat.yaml").read_text())
    geom["primitives"][0]["size_m"] = [0.52, 0.25, 0.27]
    geom["p_T_MP_m"] = [0.56, 0.0, 0.0]
    path = tmp_path / "other_target.yaml"
    path.write_text(yaml.safe_dump(geom))
    J = np.diag([20000.0, 120000.0, 130000.0])
    cfg = flight_config_from_scenario({"flight": {"pipeline": {"enabled": True},
                                                  "target": {"geometry_file": str(path), "J_T": J.ravel().tolist(),
                                                             "p_WT_prior_m": [0.01, -0.7, 0.02]}}})  # fmt: skip
    ex = FlightExecutive(cfg)
    pipe = ex.pipe
    digest = load_target_model(cfg.target).geometry.digest
    assert pipe.est.slam.geom.digest == digest
    assert pipe.est.geom.digest == digest
    assert pipe.planning.planner.geom.digest == digest
    np.testing.assert_array_equal(pipe.p_T_MP, [0.56, 0.0, 0.0])
    for J_used in (pipe.est.J_T, pipe.est.slam.J_T, pipe.planning.J_T, pipe.J_T):
        np.testing.assert_array_equal(J_used, J)
    np.testing.assert_array_equal(pipe.est.slam.model.p_WT_prior, [0.01, -0.7, 0.02])
    np.testing.assert_array_equal(ex.p_WT_prior, [0.01, -0.7, 0.02])
