"""The LUT warm start with the real solver: a close row's guess is used and saves NLP iterations."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.planning.geometry import load_geometry
from flight.planning.lut import Lut
from flight.planning.planner import Planner, PlanQuery
from ground import lut_build
from ground.planning_config import LutBuildConfig
from interfaces.config import to_dict

# A tumble whose window at 30 s has a binding non-convex row (neither the minimum-energy spline nor
# the convex relaxation's optimum is the NLP's optimum), so the guess matters there.
Q_ROW = np.array([0.645404, -0.311887, -0.598371, 0.357956])  # q_WT0, scalar last
W_ROW = np.array([-0.021971, 0.048642, -0.076578])  # [rad/s] w_T0 (5.3 deg/s)
DELAY_S = 30.0  # [s]

# These cases were built on the geometry with its mating point at 0.55 m along T x; the asset's is
# 0.60 m since the HazCam's near clip moved it. The windows, screens and guesses they pin are the 0.55 m ones.
GEOM_055 = replace(load_geometry(), p_T_MP=np.array([0.55, 0.0, 0.0]))


@pytest.fixture(scope="module")
def setup():
    cfg = LutBuildConfig(n_entries=1, build_delays_s=[DELAY_S], detour_m=0.0)
    with pytest.MonkeyPatch.context() as mp:  # the offline solve of one LUT row, for the same geometry
        mp.setattr(lut_build, "Planner", lambda pcfg: Planner(pcfg, geom=GEOM_055))
        rows = lut_build.solve_entries(to_dict(cfg), Q_ROW[None], W_ROW[None])
    assert rows["feasible"].all()
    planner = Planner(cfg.planner, geom=GEOM_055)
    p_WT, p_WC0 = np.asarray(cfg.p_WT), np.asarray(cfg.p_WC0)
    const = {"J_T": np.asarray(cfg.J_T), "p_T_MP": planner.geom.p_T_MP, "t_f_s": np.array(cfg.planner.t_f_s),
             "degree": np.array(cfg.planner.degree), "n_free": np.array(cfg.planner.n_free),
             "p_WC0_rel": p_WC0 - p_WT}  # fmt: skip
    lut = Lut.from_entries({**rows, **const})
    # The query: the row's Target attitude off by 0.05 rad (normalised LUT distance 0.05; the match limit is 0.5).
    q = (Rotation.from_rotvec([0.05, 0.0, 0.0]) * Rotation.from_quat(Q_ROW)).as_quat()
    query = PlanQuery(0, q, W_ROW, np.asarray(cfg.J_T), p_WT, p_WC0)
    return planner, lut, query


def test_lut_guess_used_for_a_query_close_to_a_row(setup):
    planner, lut, query = setup
    dist = lut.candidates(query.q_WT0, query.w_T0, query.J_T, [DELAY_S])["dist"][0]
    assert dist == pytest.approx(0.05, abs=1e-3)
    res = planner.plan(query, lut=lut, delays=[DELAY_S])
    assert res.plan is not None, res.report.message
    assert res.report.guess == "lut" and res.report.warm
    assert res.plan.lut_hash == lut.hash
    cold = planner.plan(query, delays=[DELAY_S])
    assert cold.plan is not None and cold.report.guess != "lut" and not cold.report.warm and cold.plan.lut_hash == ""


def test_warm_start_from_a_matching_row_takes_fewer_iterations_than_cold(setup):
    """Fewer NLP iterations than both cold starts: the convex relaxation's optimum (flight's cold
    start here) and the minimum-energy spline (the cold start without the screen)."""
    planner, lut, query = setup
    plain = Planner(replace(planner.cfg, convex_screen=False), geom=GEOM_055)
    warm = planner.plan(query, lut=lut, delays=[DELAY_S])
    colds = [planner.plan(query, delays=[DELAY_S]), plain.plan(query, delays=[DELAY_S])]
    assert [c.report.guess for c in colds] == ["convex", "min_energy"]
    assert warm.plan is not None and all(c.plan is not None for c in colds)
    assert warm.report.attempts == 1 and all(c.report.attempts == 1 for c in colds)
    its = [c.report.iterations for c in colds]
    assert warm.report.iterations < min(its), (warm.report.iterations, its)
    # Same local optimum: the warm start changes the time to the answer, not the answer.
    for c in colds:
        assert warm.report.cost == pytest.approx(c.report.cost, rel=1e-3)


def test_corrected_row_guess_is_closer_to_the_solution_than_the_cold_guesses(setup):
    """The row's solution corrected for the query's boundary conditions starts nearer the optimum."""
    planner, lut, query = setup
    prep = planner.prepare(query, [DELAY_S])
    R, p, v, w = (a[-1] for a in planner._window(prep, DELAY_S))
    bc = planner.boundary(query, R, p, v, w, DELAY_S, planner.geom.p_T_MP)
    sol = planner.plan(query, delays=[DELAY_S]).plan.P_free_rel + query.p_WT
    row = lut.candidates(query.q_WT0, query.w_T0, query.J_T, [DELAY_S])["row"][0]
    guesses = {
        "lut": planner._lut_guess(query, bc, lut.warm_row(int(row), DELAY_S, 0.0)),
        "lut_uncorrected": lut.arrays["P_free_rel"][row] + query.p_WT,
        "min_energy": planner.min_energy_guess(bc),
        "convex": planner.convex.solve(bc).P_free,
    }
    err = {k: float(np.abs(g - sol).max()) for k, g in guesses.items()}  # [m]
    assert err["lut"] < min(err["lut_uncorrected"], err["min_energy"], err["convex"]), err


def test_lut_does_not_change_the_order_of_start_delays(setup):
    planner, lut, query = setup
    delays = [0.0, 6.0, 30.0, 60.0]
    prep = planner.prepare(query, delays)
    order_warm, rows = planner.delay_order(query, prep, planner.geom.p_T_MP, delays, lut)
    order_cold, none = planner.delay_order(query, prep, planner.geom.p_T_MP, delays, None)
    assert set(rows) == {DELAY_S} and none == {}
    assert order_warm == order_cold
