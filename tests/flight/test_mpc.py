"""Nominal tube MPC: KKT conditions at the PIQP solution, agreement with CasADi, closed loop, fallbacks."""

import numpy as np
import pytest

from flight.control.config import MpcConfig, TubeMpcConfig
from flight.control.mpc import STATUS_HOLD, STATUS_OK, STATUS_SAFE_HOLD, TubeMpc, build_qp, qp_vectors
from flight.control.tube import tighten

W43 = np.array([0.05, 0.05, 0.05, 5e-5, 5e-5, 5e-5])  # [m, m/s]
N = 25


def _cfg(**mpc) -> TubeMpcConfig:
    """The MPC without the nominal box (its test references leave it: the box is tested on its own)."""
    return TubeMpcConfig(mpc=MpcConfig(**{"nominal_box": False, **mpc}))


@pytest.fixture(scope="module")
def tres():
    return tighten(TubeMpcConfig().tube, W43)


def consistent_reference(d, u_ref, x0=None, n=N):
    x = np.zeros((n + 1, 6)) if x0 is None else np.tile(x0, (n + 1, 1)).astype(float)
    for i in range(n):
        x[i + 1] = d.A @ x[i] + d.B @ u_ref[i]
    return x


def saturating_case(d):
    """Reference input above the tightened bound: the input constraints become active."""
    ur = np.tile([0.3, -0.1, 0.0], (N, 1))
    xr = consistent_reference(d, ur)
    x = xr[0] + np.array([0.3, -0.2, 0.1, 0.05, 0.0, -0.02])
    return x, xr, ur


def test_kkt_conditions_at_piqp_solution(tres):
    d = tres.design
    w0 = 10.0  # MpcConfig.z0_weight: the KKT check covers the z_0 term
    mpc = TubeMpc(_cfg(z0_weight=w0), tres)
    x, xr, ur = saturating_case(d)
    out = mpc.step(0, x, xr, ur)
    assert out.status == STATUS_OK
    H, Aeq, G, gS, x_l, x_u = build_qp(d, N, "equality", z0_weight=w0)
    c, b, h_l = qp_vectors(d, N, "equality", x, xr, ur, G[:, :6].toarray(), gS, w0)
    r = mpc._solver.result
    y, lam = np.asarray(r.x), np.asarray(r.y)
    zl, zu, zbl, zbu = (np.asarray(a) for a in (r.z_l, r.z_u, r.z_bl, r.z_bu))
    scale = max(1.0, np.max(np.abs(c)))
    # Primal feasibility.
    assert np.max(np.abs(Aeq @ y - b)) < 1e-8
    assert np.all(G @ y >= h_l - 1e-8)
    assert np.all(y >= x_l - 1e-9) and np.all(y <= x_u + 1e-9)
    # Stationarity (PIQP's sign convention) and dual feasibility.
    st = H @ y + c + Aeq.T @ lam + G.T @ (zu - zl) + (zbu - zbl)
    assert np.max(np.abs(st)) < 1e-6 * scale
    assert min(zl.min(), zbl.min(), zbu.min()) >= -1e-9
    # Complementary slackness.
    fin_u, fin_l = np.isfinite(x_u), np.isfinite(x_l)
    assert np.max(np.abs(zl * (G @ y - h_l))) < 1e-7
    assert np.max(np.abs(zbu[fin_u] * (x_u[fin_u] - y[fin_u]))) < 1e-7
    assert np.max(np.abs(zbl[fin_l] * (y[fin_l] - x_l[fin_l]))) < 1e-7
    # Some input bounds really are active, so the test exercises inequality multipliers.
    assert np.max(zbu) > 1e-3
    # Applied input: u = v + K (x - z).
    np.testing.assert_allclose(out.u_W, out.v + d.K @ (x - out.z), atol=1e-12)


def test_piqp_and_casadi_agree(tres):
    from flight.control.mpc_casadi import CasadiMpc

    d = tres.design
    mpc = TubeMpc(_cfg(z0_weight=10.0), tres)
    cas = CasadiMpc(d, N, z0_weight=mpc.cfg.mpc.z0_weight)
    rng = np.random.default_rng(3)
    cases = [saturating_case(d)]
    for _ in range(2):
        ur = rng.uniform(-0.2, 0.2, size=(N, 3))
        xr = consistent_reference(d, ur, np.r_[0.0, 1.5, 0.0, 0.01, 0.0, 0.0])
        cases.append((xr[0] + rng.normal(size=6) * [0.2, 0.2, 0.2, 0.01, 0.01, 0.01], xr, ur))
    for x, xr, ur in cases:
        out = mpc.step(0, x, xr, ur)
        Z, V, ok = cas.solve(x, xr, ur)
        assert ok and out.status == STATUS_OK
        assert np.max(np.abs(Z - out.z_plan)) < 1e-6
        assert np.max(np.abs(V - out.v_plan)) < 1e-6


def test_closed_loop_stays_in_tube_and_inside_U(tres):
    d = tres.design
    cfg = _cfg()
    mpc = TubeMpc(cfg, tres)
    n = 60
    ur = np.tile([0.02, -0.01, 0.005], (n + N, 1))
    xr = consistent_reference(d, ur, np.r_[0.0, 1.5, 0.0, 0.0, 0.0, 0.0], n + N)
    rng = np.random.default_rng(4)
    x = xr[0].copy()
    for k in range(n):
        out = mpc.step(k * 200_000_000, x, xr[k : k + N + 1], ur[k : k + N])
        assert out.status == STATUS_OK
        assert np.all(np.abs(out.u_W) <= 0.4 + 1e-12)
        assert d.S.contains(x - out.z)
        x = d.A @ x + d.B @ out.u_W + rng.uniform(-W43, W43)
        assert d.S.contains(x - out.z_plan[1])


def test_bad_state_holds_plan_then_requests_safe_hold(tres):
    d = tres.design
    cfg = _cfg(hold_steps_max=2)
    mpc = TubeMpc(cfg, tres)
    ur = np.zeros((N, 3))
    xr = consistent_reference(d, ur, np.r_[0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    good = mpc.step(0, xr[0], xr, ur)
    assert good.status == STATUS_OK
    o1 = mpc.step(1, np.full(6, np.nan), xr, ur)
    assert o1.status == STATUS_HOLD and not o1.safe_hold_request
    assert o1.events[0].code == "bad_state"
    np.testing.assert_allclose(o1.z, good.z_plan[1])
    o2 = mpc.step(2, xr[0], np.full((N + 1, 6), np.inf), ur)
    assert o2.status == STATUS_HOLD and o2.events[0].code == "bad_reference"
    o3 = mpc.step(3, xr[0], xr[:5], ur)  # wrong shape
    assert o3.status == STATUS_SAFE_HOLD and o3.safe_hold_request
    assert {e.code for e in o3.events} >= {"bad_reference", "safe_hold_request"}
    assert np.all(np.isfinite(o3.u_W)) and np.all(np.abs(o3.u_W) <= 0.4)
    ok = mpc.step(4, xr[0], xr, ur)  # recovers when the input is good again
    assert ok.status == STATUS_OK
    assert mpc.counters["bad_input"] == 3


def test_unreachable_terminal_point_is_recovered_without_the_equality(tres):
    d = tres.design
    mpc = TubeMpc(_cfg(), tres)
    ur = np.zeros((N, 3))
    xr = consistent_reference(d, ur, np.r_[0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    assert mpc.step(0, xr[0], xr, ur).status == STATUS_OK
    far = xr.copy()
    far[-1, :3] += 50.0  # terminal point unreachable in 5 s within the tightened input box
    out = mpc.step(1, xr[0], far, ur)
    assert out.status == STATUS_OK and out.events[0].code == "terminal_relaxed"
    assert mpc.counters["terminal_relaxed"] == 1 and mpc.counters["solver_failure"] == 0
    # the recovered plan still keeps the tightened input box and heads for the far point
    assert np.all(np.abs(out.v_plan) <= d.u_hi + 1e-7)
    assert np.linalg.norm(out.z_plan[-1, :3] - far[-1, :3]) < np.linalg.norm(xr[0, :3] - far[-1, :3])


def test_solver_failure_falls_back(tres):
    d = tres.design
    ok = TubeMpc(_cfg(), tres)
    ur = np.zeros((N, 3))
    xr = consistent_reference(d, ur, np.r_[0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    x, xs, us = saturating_case(d)
    assert ok.step(0, xr[0], xr, ur).status == STATUS_OK
    starved = TubeMpc(_cfg(max_iter=1), tres)  # neither solve can converge
    starved._plan, starved._hold = ok._plan, 0
    out = starved.step(1, x, xs, us)
    assert out.status == STATUS_HOLD
    assert out.events[0].code == "solver_failure"
    assert starved.counters["solver_failure"] == 1


def test_no_tube_and_garbage_never_raise():
    mpc = TubeMpc(TubeMpcConfig())
    out = mpc.step(0, np.zeros(6), np.zeros((N + 1, 6)), np.zeros((N, 3)))
    assert out.status == STATUS_SAFE_HOLD and out.safe_hold_request
    bad = tighten(TubeMpcConfig().tube, [-1.0, 0, 0, 0, 0, 0])
    assert bad.action == "reject_input"
    assert mpc.set_tube(bad) is False
    out = mpc.step(1, "not a state", None, object())
    assert out.status == STATUS_SAFE_HOLD
    assert np.all(np.isfinite(out.u_W))


def test_update_bound_keeps_good_tube_on_bad_or_infeasible_w(tres):
    mpc = TubeMpc(TubeMpcConfig())
    r, ev = mpc.update_bound(0, W43, 1.0)
    assert r.feasible and ev[0].code == "tube_installed" and mpc.tube_hash == r.tube_hash
    good_hash = mpc.tube_hash
    r, ev = mpc.update_bound(1, [0.01, -0.01, 0, 0, 0, 0])
    assert r.action == "reject_input" and ev[0].code == "tube_rejected"
    r, ev = mpc.update_bound(2, [0.147, 0.0385, 0.1236, 0.0053, 0.0049, 0.0016])
    assert r.action == "reobserve" and ev[0].code == "tightening_infeasible"
    assert mpc.tube_hash == good_hash
    ur = np.zeros((N, 3))
    xr = consistent_reference(mpc.design, ur, np.r_[0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    out = mpc.step(3, xr[0], xr, ur)
    assert out.status == STATUS_OK and out.tube_hash == good_hash


def test_output_plan_is_not_overwritten_by_the_next_solve(tres):
    """PIQP's result buffer is reused; the held plan and returned arrays must be copies."""
    d = tres.design
    mpc = TubeMpc(_cfg(), tres)
    ur = np.zeros((N, 3))
    xr = consistent_reference(d, ur, np.r_[0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    a = mpc.step(0, xr[0], xr, ur)
    z_copy = a.z_plan.copy()
    mpc.step(1, xr[0] + 0.3, xr + 0.1, ur + 0.01)
    np.testing.assert_array_equal(a.z_plan, z_copy)


def test_nominal_box_keeps_the_nominal_inside_the_walls_when_the_reference_leaves_them(tres):
    """Campaign cases 7/18: the re-rotated reference ran past the floor and the ceiling. With the
    nominal box the nominal plan and the closed loop stay inside the walls less the sphere less the
    margin; without it they follow the reference through the floor."""
    d = tres.design
    zmin = -(0.5 - MpcConfig().nominal_wall_margin_m)  # floor for the Chaser centre [m]
    n = 80
    ur = np.zeros((n + N, 3))
    xr = np.zeros((n + N + 1, 6))
    xr[:, 2] = np.linspace(-0.40, -0.62, n + N + 1)  # reference sinking 12 cm below the floor bound
    xr[:, 5] = (xr[1, 2] - xr[0, 2]) / 0.2
    results = {}
    for box in (True, False):
        mpc = TubeMpc(_cfg(nominal_box=box), tres)
        x = xr[0].copy()
        lo = 0.0
        for k in range(n):
            out = mpc.step(k * 200_000_000, x, xr[k : k + N + 1], ur[k : k + N])
            assert out.status == STATUS_OK
            if box:
                assert np.all(out.z_plan[:, 2] >= zmin - 1e-7)
                assert np.all(np.abs(out.z_plan[:, 3:]) <= 0.1 + 1e-7)
            x = d.A @ x + d.B @ out.u_W
            lo = min(lo, x[2])
        results[box] = (lo, mpc.counters)
    assert results[True][0] >= zmin - 0.005  # the state settles on the bound (ancillary lag: mm)
    assert results[True][1]["ref_clipped"] > 0 and results[True][1]["terminal_relaxed"] == 0
    assert results[False][0] < zmin - 0.05  # without the box it follows the reference out


def test_nominal_box_is_the_configured_walls_less_the_margin():
    cfg = TubeMpcConfig(mpc=MpcConfig(nominal_wall_margin_m=0.04))
    lo, hi = TubeMpc(cfg).box
    np.testing.assert_allclose(hi, [1.16, 1.46, 0.46, 0.1, 0.1, 0.1])
    np.testing.assert_allclose(lo, -hi)
    assert TubeMpc(_cfg()).box is None


def test_predicted_state_rows_are_the_ancillary_closed_loop_without_disturbance(tres):
    from flight.control.mpc import predicted_state_rows

    d = tres.design
    rng = np.random.default_rng(3)
    Z = rng.normal(size=(N + 1, 6))
    V = rng.normal(size=(N, 3))
    x = rng.normal(size=6)
    Gb, Pb = predicted_state_rows(d, N)
    got = (Gb @ np.r_[Z.ravel(), V.ravel()] + Pb @ x).reshape(N, 3)
    A_K = d.A + d.B @ d.K
    e = x - Z[0]
    for i in range(1, N + 1):
        e = A_K @ e
        np.testing.assert_allclose(got[i - 1], (Z[i] + e)[:3], atol=1e-12)


def test_state_beyond_the_box_moving_out_is_recovered_without_the_predicted_rows(tres):
    """Navigation puts the Chaser 4 cm past the floor bound, still sinking: the predicted-position rows
    cannot hold; the last recovery (nominal box bounds only) solves instead of a hold or SAFE_HOLD,
    and the command pushes back up."""
    mpc = TubeMpc(_cfg(nominal_box=True), tres)
    ur = np.zeros((N, 3))
    xr = np.zeros((N + 1, 6))
    xr[:, 2] = -0.40
    x = np.r_[0.0, 0.0, -0.51, 0.0, 0.0, -0.08]
    out = mpc.step(0, x, xr, ur)
    assert out.status == STATUS_OK and [e.code for e in out.events] == ["box_relaxed"]
    assert mpc.counters["box_relaxed"] == 1 and out.u_W[2] > 0
    assert np.all(out.z_plan[:, 2] >= -0.47 - 1e-7)


def test_z0_weight_tracks_a_force_bias_closer_and_keeps_the_tube():
    """A constant 5 mN force bias per axis (the plant's thrust-model mismatch is mN-level): with z_0 free
    in x minus S only the ancillary gain pulls back and the Chaser settles centimetres off the reference;
    with z0_weight the nominal starts at the Chaser and its terminal equality brings it back."""
    from dataclasses import replace

    tube = replace(TubeMpcConfig().tube, R_diag=(30.0, 30.0, 30.0))  # the case study's ancillary design
    tres_w = tighten(tube, np.array([0.0037, 0.0019, 0.0082, 3e-4, 1e-4, 2e-4]))  # campaign case 4's bound
    d = tres_w.design
    n = 150  # 30 s
    ur = np.zeros((n + N, 3))
    xr = consistent_reference(d, ur, np.r_[0.0, 1.5, 0.0, 0.0, 0.0, 0.0], n + N)
    bias = np.array([0.005, -0.005, 0.005])  # [N]
    settled = {}
    for w in (0.0, 1000.0):
        mpc = TubeMpc(replace(_cfg(z0_weight=w), tube=tube), tres_w)
        x = xr[0].copy()
        errs = []
        for k in range(n):
            out = mpc.step(k * 200_000_000, x, xr[k : k + N + 1], ur[k : k + N])
            assert out.status == STATUS_OK and np.all(np.abs(out.u_W) <= 0.4 + 1e-12)
            x = d.A @ x + d.B @ (out.u_W + bias)
            assert d.S.contains(x - out.z_plan[1])
            errs.append(np.linalg.norm(x[:3] - xr[k + 1, :3]))
        settled[w] = float(np.median(errs[n // 2 :]))
    assert settled[0.0] > 0.02  # [m] the plain formulation: bias / K, K ~ 0.2 N/m per axis
    assert settled[1000.0] < 0.3 * settled[0.0]


class _TickClock:
    """A host clock that advances 1 ms at each read: the solve time counts the reads around the QP."""

    def __init__(self):
        self.t, self.reads = 0.0, 0

    def __call__(self) -> float:
        self.reads += 1
        self.t += 1e-3
        return self.t


def test_solve_ms_is_read_around_the_qp_solves_and_nan_without_a_clock_or_a_solve(tres):
    d = tres.design
    ur = np.zeros((N, 3))
    xr = consistent_reference(d, ur, np.r_[0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    clock = _TickClock()
    mpc = TubeMpc(_cfg(), tres, clock=clock)
    out = mpc.step(0, xr[0], xr, ur)
    assert out.status == STATUS_OK and out.solve_ms == pytest.approx(1.0) and clock.reads == 2
    assert np.isnan(TubeMpc(_cfg(), tres).step(0, xr[0], xr, ur).solve_ms)  # no clock: NaN
    bad = mpc.step(1, "not a state", xr, ur)  # no QP solved: NaN
    assert bad.status == STATUS_HOLD and np.isnan(bad.solve_ms) and clock.reads == 2
    starved = TubeMpc(_cfg(max_iter=1), tres, clock=clock)  # the failed solves are timed too
    x, xs, us = saturating_case(d)
    failed = starved.step(2, x, xs, us)
    assert failed.events[0].code == "solver_failure" and failed.solve_ms == pytest.approx(1.0)


def test_the_tube_halfwidth_and_tightened_state_box_come_with_the_design(tres):
    mpc = TubeMpc(_cfg())
    assert np.all(np.isnan(mpc.tube_halfwidth)) and np.all(np.isnan(mpc.x_tightened))  # no tube yet
    assert mpc.set_tube(tres)
    np.testing.assert_allclose(mpc.tube_halfwidth, tres.design.S.support(np.eye(6)))
    assert np.all(mpc.tube_halfwidth >= tres.z_extent)  # S contains Z
    assert list(mpc.x_tightened) == [np.inf] * 12  # X off: no state box
