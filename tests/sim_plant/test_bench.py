"""`rdv bench plant --quick --json`: the last line is JSON with the fields the issue names."""

import json

import pytest

from sim_plant.bench import main


@pytest.mark.slow
def test_bench_quick_json(capsys):
    assert main(["--quick", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in ("energy_rel_drift", "momentum_rel_drift", "hazcam_ms", "realtime_factor"):
        assert k in res
    assert res["energy_rel_drift"] < 1e-9 and res["momentum_rel_drift"] < 1e-9
    assert res["hazcam_ms"] > 0 and res["realtime_factor"] > 0
    assert res["hazcam_frames"] == 100  # 20 s at 5 Hz
