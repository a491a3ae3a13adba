"""rdv replay gains: the counterfactual ancillary law against closed forms and a recorded session."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flight.control.config import TubeConfig
from flight.control.tube import double_integrator, lqr_gain
from replay.gains import control_block, main, resimulate
from tests.replay.session_fixture import build_session

CFG = TubeConfig()
A, B = double_integrator(CFG.dt_s, CFG.mass_kg)


def _gain(R):
    return lqr_gain(A, B, np.diag(CFG.Q_diag), R * np.eye(3))[0]


def _record(R, n_steps, nav_error, disturbance, rng):
    """A closed loop run with gain R on a moving nominal (z, v), as the tube MPC would record it."""
    K = _gain(R)
    t = np.arange(n_steps) * CFG.dt_s
    v = 0.01 * np.c_[np.sin(0.1 * t), np.cos(0.07 * t), np.zeros_like(t)]  # [N]
    z = np.zeros((n_steps, 6))
    for k in range(n_steps - 1):
        z[k + 1] = A @ z[k] + B @ v[k]
    x = np.zeros((n_steps, 6))
    x[0] = z[0] + np.r_[0.05, -0.03, 0.02, 0, 0, 0]
    u = np.zeros((n_steps, 3))
    for k in range(n_steps - 1):
        u[k] = v[k] + K @ (x[k] + nav_error[k] - z[k])
        x[k + 1] = A @ x[k] + B @ u[k] + disturbance[k]
    return t, z, v, u, x, x + nav_error


def test_recorded_gain_reproduces_the_record_exactly():
    rng = np.random.default_rng(3)
    n = 400
    nav_error = np.c_[rng.normal(0, 0.005, (n, 3)), rng.normal(0, 0.002, (n, 3))]
    disturbance = np.c_[rng.normal(0, 1e-4, (n, 3)), rng.normal(0, 1e-4, (n, 3))]
    t, z, v, u, x, x_nav = _record(30.0, n, nav_error, disturbance, rng)
    (g,) = resimulate(t, z, v, u, x, x_nav, [30.0], CFG)
    err = np.linalg.norm(x[1:, :3] - z[1:, :3], axis=1) * 100
    assert g.err_median_cm == pytest.approx(np.median(err), rel=1e-9)
    assert g.err_max_cm == pytest.approx(err.max(), rel=1e-9)
    assert g.K_p_N_m == pytest.approx(-_gain(30.0)[0, 0])


def test_a_navigation_velocity_bias_holds_the_chaser_kv_over_kp_times_it_off():
    n = 2000  # 400 s: many closed-loop time constants
    b = np.array([0.003, 0.0, 0.0])  # [m/s] navigation velocity bias
    nav_error = np.tile(np.r_[0.0, 0.0, 0.0, b], (n, 1))
    t = np.arange(n) * CFG.dt_s
    zeros6, zeros3 = np.zeros((n, 6)), np.zeros((n, 3))
    x_true = zeros6.copy()  # the record itself does not matter here: no disturbance, z = 0, v = 0
    u = zeros3.copy()
    for R in (30.0, 5.0):
        (g,) = resimulate(t, zeros6, zeros3, u, x_true, x_true + nav_error, [R], CFG)
        K = _gain(R)
        assert g.hold_median_cm == pytest.approx(abs(K[0, 3] / K[0, 0]) * b[0] * 100, rel=1e-3)
    slow, fast = resimulate(t, zeros6, zeros3, u, x_true, x_true + nav_error, [30.0, 5.0], CFG)
    assert fast.hold_median_cm < 0.75 * slow.hold_median_cm  # 10.8 s x b against 7.4 s x b


def test_control_block_is_the_longest_run_at_the_control_period():
    t = np.r_[np.arange(0, 10, 1.0), 10 + np.arange(0, 30) * 0.2, 20 + np.arange(0, 5) * 0.2]
    s = control_block(t, 0.2)
    assert s.stop - s.start == 30 and t[s][0] == 10.0


def test_cli_on_a_recorded_session(tmp_path, capsys):
    path = tmp_path / "session.mcap"
    build_session(path)
    assert main([str(path), "--R", "30", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [g["R"] for g in out["levels"]] == [CFG.R_diag[0], 30.0, 5.0]  # recorded (the config's) first
    assert all(np.isfinite(g["err_median_cm"]) for g in out["levels"])
    with pytest.raises(SystemExit):
        main([str(path), "--R", "0"])
