"""Offline LUT build on Dask: a tiny in-process LocalCluster build, resume, CLI errors."""

import numpy as np

from flight.planning.lut import load_lut
from ground.lut_build import build_lut, cli, sample_tumbles
from ground.planning_config import LutBuildConfig


def test_sample_tumbles_distribution():
    q, w = sample_tumbles(500, 3, 1.0, 5.0)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0) and np.all(q[:, 3] >= 0)
    rate = np.rad2deg(np.linalg.norm(w, axis=1))
    assert rate.min() >= 1.0 and rate.max() <= 5.0
    assert abs(np.mean(w[:, 0] / np.linalg.norm(w, axis=1))) < 0.1


def test_tiny_dask_build_and_resume(tmp_path):
    cfg = LutBuildConfig(n_entries=2, chunk_size=1, n_workers=1, build_delays_s=[0.0, 20.0, 40.0, 60.0], detour_m=0.0)
    out = tmp_path / "lut.npz"
    logs = []
    lut, wall = build_lut(cfg, out=out, processes=False, log=logs.append)
    assert lut.n_entries == 8 and lut.n_states == 2 and lut.arrays["feasible"].any()  # 2 states x 4 delays
    ok = lut.arrays["feasible"]
    assert np.all(np.isfinite(lut.arrays["cost"][ok])) and np.all(np.isnan(lut.arrays["cost"][~ok]))
    np.testing.assert_array_equal(lut.arrays["delay_s"], [0.0, 20.0, 40.0, 60.0] * 2)
    np.testing.assert_array_equal(lut.arrays["entry"], [0, 0, 0, 0, 1, 1, 1, 1])
    back = load_lut(out, expected_hash=lut.hash)
    assert back.meta["config"]["n_entries"] == 2
    # Resume: every chunk is on disk, nothing is solved again, same content hash.
    logs2 = []
    lut2, _ = build_lut(cfg, out=out, processes=False, log=logs2.append)
    assert lut2.hash == lut.hash and "0 to solve" in logs2[0]


def test_cli_bad_config_names_field(tmp_path, capsys):
    rc = cli(["--set", "lut.n_entries=0", "--out", str(tmp_path / "x.npz")])
    assert rc == 2 and "lut.n_entries" in capsys.readouterr().err


def test_cli_config_file_unknown_key_names_field(tmp_path, capsys):
    cfgfile = tmp_path / "lut.yaml"
    cfgfile.write_text("lut:\n  n_entries: 2\n  planner:\n    t_f_seconds: 60\n")
    rc = cli(["--config", str(cfgfile)])
    assert rc == 2 and "lut.planner.t_f_seconds" in capsys.readouterr().err


def test_lut_row_warm_starts_the_planner_only_for_its_chaser_start():
    """A row solved offline for a Target state warm-starts the online plan of that state; a LUT built
    for a Chaser start on the other side of the Target (old layout) is not used (declared cold)."""
    from flight.planning.lut import Lut
    from flight.planning.planner import Planner, PlanQuery
    from ground.lut_build import solve_entries
    from interfaces.config import to_dict

    cfg = LutBuildConfig(n_entries=1, build_delays_s=[0.0], detour_m=0.0)
    q, w = np.array([[0.0, 0.0, 0.0, 1.0]]), np.deg2rad([[0.0, 3.53, 3.53]])
    rows = solve_entries(to_dict(cfg), q, w)
    assert rows["feasible"].all()
    planner = Planner(cfg.planner)
    p_WT, p_WC0 = np.asarray(cfg.p_WT), np.asarray(cfg.p_WC0)
    const = {"J_T": np.asarray(cfg.J_T), "p_T_MP": planner.geom.p_T_MP, "t_f_s": np.array(cfg.planner.t_f_s),
             "degree": np.array(cfg.planner.degree), "n_free": np.array(cfg.planner.n_free)}  # fmt: skip
    query = PlanQuery(0, q[0], w[0], np.asarray(cfg.J_T), p_WT, p_WC0)
    same = Lut.from_entries({**rows, **const, "p_WC0_rel": p_WC0 - p_WT})
    res = planner.plan(query, lut=same, delays=[0.0])
    assert res.plan is not None and res.report.warm
    other = Lut.from_entries({**rows, **const, "p_WC0_rel": -(p_WC0 - p_WT)})
    res = planner.plan(query, lut=other, delays=[0.0])
    assert res.plan is not None and not res.report.warm
