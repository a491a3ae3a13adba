"""Tube ingredients: LQR gain, RPI sets, tightening, infeasibility and the declared response."""

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import linprog

from flight.control.config import TubeConfig, TubeMpcConfig
from flight.control.tube import (
    box_support,
    double_integrator,
    lqr_gain,
    mrpi_outer,
    tighten,
    tighten_with_response,
)
from interfaces.config import ConfigError, build

W43 = np.array([0.05, 0.05, 0.05, 5e-5, 5e-5, 5e-5])  # [m, m/s]
W_RAW = np.array([0.147, 0.0385, 0.1236, 0.0053, 0.0049, 0.0016])  # [m, m/s]


@pytest.fixture(scope="module")
def res43():
    return tighten(TubeConfig(), W43)


def test_double_integrator_is_exact_zoh():
    dt, m = 0.2, 9.58
    A, B = double_integrator(dt, m)
    Ac = np.zeros((9, 9))
    Ac[:3, 3:6] = np.eye(3)
    Ac[3:6, 6:9] = np.eye(3) / m
    E = scipy.linalg.expm(Ac * dt)
    np.testing.assert_allclose(A, E[:6, :6], atol=1e-14)
    np.testing.assert_allclose(B, E[:6, 6:], atol=1e-14)


def test_lqr_gain_matches_riccati_iteration_and_scipy():
    A, B = double_integrator(0.2, 9.58)
    Q, R = np.diag([1, 1, 1, 10, 10, 10.0]), np.diag([1000.0] * 3)
    K, P = lqr_gain(A, B, Q, R)
    P_sp = scipy.linalg.solve_discrete_are(A, B, Q, R)
    np.testing.assert_allclose(P, P_sp, rtol=1e-12)
    # Independent: value iteration of the Riccati recursion to its fixed point.
    Pi = Q.copy()
    for _ in range(20000):
        Ki = np.linalg.solve(R + B.T @ Pi @ B, B.T @ Pi @ A)
        Pn = Q + A.T @ Pi @ (A - B @ Ki)
        if np.max(np.abs(Pn - Pi)) < 1e-12 * np.max(np.abs(Pi)):
            break
        Pi = Pn
    np.testing.assert_allclose(K, -np.linalg.solve(R + B.T @ Pi @ B, B.T @ Pi @ A), rtol=1e-7)
    assert np.max(np.abs(np.linalg.eigvals(A + B @ K))) < 1.0
    assert K[0, 0] < 0 and K[0, 3] < 0  # u = K x pushes back towards zero


def test_rpi_invariance_on_many_directions(res43):
    rpi = res43.design.rpi
    rng = np.random.default_rng(0)
    D = np.vstack([np.eye(6), -np.eye(6), res43.design.K, rng.normal(size=(400, 6))])
    D[12 + 3 :] /= np.array([1.0, 1.0, 1.0, 0.04, 0.04, 0.04])  # also directions weighting velocity
    lhs = rpi.support(D @ rpi.A_K) + box_support(D, rpi.w_max)  # h_{A_K Z + W}(d)
    rhs = rpi.support(D)
    assert np.all(lhs <= rhs * (1 + 1e-9))


def test_rpi_error_bound_against_long_partial_sum(res43):
    """F_s_big (s_big >> s) is inside F_inf: Z must contain it and exceed it by at most eps_abs."""
    rpi = res43.design.rpi
    big = mrpi_outer(rpi.A_K, rpi.w_max, 1e-9, 50000)
    h_inf_lower = big.support(np.eye(6)) * (1 - big.alpha)  # F_s_big support (a lower bound of F_inf)
    hz = rpi.support(np.eye(6))
    assert np.all(hz >= h_inf_lower * (1 - 1e-12))
    assert np.all(hz - h_inf_lower <= rpi.eps_abs * (1 + 1e-9) + 1e-15)
    assert rpi.alpha <= rpi.eps_rel / (1 + rpi.eps_rel)


def test_template_set_is_rpi_and_contains_Z(res43):
    d = res43.design
    S, rpi = d.S, d.rpi
    G, g = S.rows()
    lhs = S.support(G @ rpi.A_K) + box_support(G, rpi.w_max)
    assert np.all(lhs <= g * (1 + 1e-9))  # exact RPI test on the polytope's own facets
    rng = np.random.default_rng(1)
    D = rng.normal(size=(300, 6)) / np.array([1, 1, 1, 0.04, 0.04, 0.04])
    assert np.all(S.support(D) >= rpi.support(D) * (1 - 1e-9))


def test_tightening_against_brute_force(res43):
    d = res43.design
    G, g = d.S.rows()
    for j in range(3):
        lp = linprog(-d.K[j], A_ub=G, b_ub=g, bounds=[(None, None)] * 6, method="highs")
        assert lp.status == 0
        assert res43.u_tightened[j] == pytest.approx(0.4 + lp.fun, abs=1e-9)
    # Z: sampled points never exceed the support, and the maximising disturbance sequence attains it.
    rpi = d.rpi
    rng = np.random.default_rng(2)
    signs = rng.choice([-1.0, 1.0], size=(200, rpi.s, 6)) * rng.uniform(0, 1, size=(200, rpi.s, 1))
    pts = np.einsum("ijk,nik->nj", rpi.powers, signs * rpi.w_max) / (1 - rpi.alpha)
    hKZ = rpi.support(d.K)
    assert np.all(np.abs(pts @ d.K.T) <= hKZ * (1 + 1e-12))
    worst = np.sign(np.einsum("j,ijk->ik", d.K[0], rpi.powers)) * rpi.w_max
    e_star = np.einsum("ijk,ik->j", rpi.powers, worst) / (1 - rpi.alpha)
    assert d.K[0] @ e_star == pytest.approx(hKZ[0], rel=1e-10)
    assert res43.u_tightened_mrpi[0] == pytest.approx(0.4 - hKZ[0], rel=1e-12)


def test_section43_tightening_is_feasible(res43):
    assert res43.feasible and res43.action == "accept"
    assert len(res43.tube_hash) == 64 and res43.tube_hash == tighten(TubeConfig(), W43).tube_hash
    assert tighten(TubeConfig(), W43 * 0.9).tube_hash != res43.tube_hash
    assert np.all(res43.u_tightened > 0) and np.all(res43.u_tightened < 0.4)
    assert np.all(res43.u_tightened <= res43.u_tightened_mrpi + 1e-12)  # S contains Z


def test_raw_bound_is_infeasible_and_response_declared():
    cfg = TubeConfig()
    r = tighten(cfg, W_RAW)
    assert not r.feasible and r.margin < 0 and r.margin_u_N < 0 and r.design is None
    assert r.action == "reobserve"
    table = {float("inf"): W_RAW, 2.0: W_RAW * 0.8, 1.0: W43}
    resp = tighten_with_response(cfg, table, float("inf"))
    assert resp.feasible and resp.action == "shrink_sigma" and resp.sigma == 1.0
    assert [t[0] for t in resp.tried] == [float("inf"), 2.0, 1.0]
    none = tighten_with_response(cfg, {3.0: W_RAW, 2.0: W_RAW}, 3.0)
    assert not none.feasible and none.action == "reobserve"


# Campaign bounds measured at R = 30 (f866068): case 9's (margin 0.70) and case 16's (0.07).
W_CASE9 = np.array([7.19e-3, 2.73e-3, 11.75e-3, 0.98e-3, 0.28e-3, 0.59e-3])
W_CASE16 = np.array([28.7e-3, 10.84e-3, 30.63e-3, 2.56e-3, 0.57e-3, 1.94e-3])


def test_fast_gain_is_used_when_its_margin_allows_and_is_faster():
    cfg = TubeConfig(R_diag=(30.0,) * 3, fast_R_levels=(5.0,), fast_gain_min_margin=0.5)
    r = tighten_with_response(cfg, {3.0: W_CASE9}, 3.0)
    base = tighten(TubeConfig(R_diag=(30.0,) * 3), W_CASE9, 3.0)
    assert r.feasible and r.action == "accept" and r.sigma == 3.0 and r.R_diag == (5.0,) * 3
    assert "R = 5" in r.reason and r.tube_hash != base.tube_hash
    assert np.array_equal(r.design.R, 5.0 * np.eye(3))
    # Faster: the closed loop's slowest decay rate, and a smaller steady offset per navigation velocity bias.
    def decay(d):
        return -np.log(np.max(np.abs(np.linalg.eigvals(d.A + d.B @ d.K)))) / 0.2
    assert decay(r.design) > 1.3 * decay(base.design)
    assert abs(r.design.K[0, 3] / r.design.K[0, 0]) < 0.75 * abs(base.design.K[0, 3] / base.design.K[0, 0])
    assert 0.5 <= r.margin < base.margin  # the faster gain costs input authority


def test_fast_gain_below_its_margin_keeps_r_diag_and_never_trades_sigma():
    cfg = TubeConfig(R_diag=(30.0,) * 3, fast_R_levels=(5.0,), fast_gain_min_margin=0.5)
    r = tighten_with_response(cfg, {3.0: W_CASE16, 2.0: W_CASE16 / 1.5}, 3.0)
    assert r.feasible and r.action == "accept" and r.sigma == 3.0 and r.R_diag == (30.0,) * 3
    assert [(t[0], t[1]) for t in r.tried] == [(3.0, False), (3.0, True)]
    # Infeasible at 3 sigma with either gain: 2 sigma, where the fast gain fits.
    big = tighten_with_response(cfg, {3.0: W_CASE16 * 4, 2.0: W_CASE9}, 3.0)
    assert big.action == "shrink_sigma" and big.sigma == 2.0 and big.R_diag == (5.0,) * 3
    assert [t[0] for t in big.tried] == [3.0, 3.0, 2.0]
    bad = tighten_with_response(cfg, {3.0: -W_CASE9}, 3.0)
    assert not bad.feasible and bad.action == "reject_input"


def test_fast_gain_levels_are_validated():
    from interfaces.config import ConfigError, build

    with pytest.raises(ConfigError, match="fast_R_levels"):
        build(TubeConfig, {"fast_R_levels": [5.0, 0.0]}, "flight.mpc.tube")


def test_state_tightening_reports_velocity_infeasible():
    cfg = TubeConfig(state_constraints=True)
    r = tighten(cfg, W43)
    assert not r.feasible
    assert r.x_tightened is not None and np.all(r.x_tightened[3:] < 0)  # |v| limit 0.1 m/s < Z extent
    r_small = tighten(cfg, W43 * 1e-3)
    assert r_small.feasible and np.all(r_small.x_tightened > 0)


@pytest.mark.parametrize(
    "w", [[-0.01, 0, 0, 0, 0, 0], [np.nan] * 6, [0.1] * 5, "abc", [np.inf, 0, 0, 0, 0, 0]]
)
def test_bad_w_is_rejected_not_raised(w):
    r = tighten(TubeConfig(), w)
    assert not r.feasible and r.action == "reject_input" and r.reason


def test_zero_w_gives_point_tube():
    r = tighten(TubeConfig(), np.zeros(6))
    assert r.feasible and r.s == 0
    np.testing.assert_allclose(r.u_tightened, 0.4)


def test_partially_zero_w_is_handled():
    r = tighten(TubeConfig(), [0.01, 0, 0, 0, 0, 0])
    assert r.feasible and r.u_tightened[1] == pytest.approx(0.4, abs=1e-6)
    assert r.u_tightened[0] < 0.4


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="flight.mpc.tube.dt_s"):
        build(TubeMpcConfig, {"tube": {"dt_s": -0.2}}, "flight.mpc")
    with pytest.raises(ConfigError, match="mpc.hold_steps_max"):
        build(TubeMpcConfig, {"mpc": {"horizon": 5, "hold_steps_max": 5}}, "flight.mpc")
    with pytest.raises(ConfigError, match="R_diag"):
        build(TubeMpcConfig, {"tube": {"R_diag": [1.0, 2.0]}}, "flight.mpc")
