"""The convex relaxation of an approach window: infeasibility screen, exact optimum, guess and bound."""

from dataclasses import replace

import numpy as np
import pytest

from flight.planning.config import PlannerConfig
from flight.planning.convex import _normals
from flight.planning.geometry import load_geometry
from flight.planning.planner import Planner, PlanQuery

J_ENVISAT = np.array([[17023.3, 397.1, -2171.4], [397.1, 124825.7, 344.2], [-2171.4, 344.2, 129112.2]])
P_WT = np.array([0.0, -0.75, 0.0])  # [m] case-study placement

# These cases were built on the geometry with its mating point at 0.55 m along T x; the asset's is
# 0.60 m since the HazCam's near clip moved it. The windows, screens and guesses they pin are the 0.55 m ones.
GEOM_055 = replace(load_geometry(), p_T_MP=np.array([0.55, 0.0, 0.0]))


def _query(q, w, standoff_m):
    return PlanQuery(0, np.array(q), np.array(w), J_ENVISAT, P_WT, P_WT + np.array([0.0, standoff_m, 0.0]))


# Held-out tumbles of the bench's exploration (|w| 6.5, 1.8 and 6.9 deg/s).
SCREENED = _query([-0.222635, -0.592763, -0.155893, 0.758132], [0.038115, -0.097903, 0.042883], 1.786776)
EXACT = _query([-0.041618, -0.369824, 0.710911, 0.596745], [0.017913, -0.073185, 0.081545], 1.404382)
RELAXED = _query([-0.639919, 0.313097, -0.147296, 0.686133], [0.053297, -0.013205, 0.088627], 1.727460)


@pytest.fixture(scope="module")
def planners():
    cfg = PlannerConfig()
    return Planner(cfg, geom=GEOM_055), Planner(replace(cfg, convex_screen=False), geom=GEOM_055)


def _corner_radius() -> float:
    """Largest |a| over the polytope |n_k . a| <= 1 (its vertices: three active facets)."""
    from itertools import combinations, product

    n = _normals()
    best = 0.0
    for k in combinations(range(len(n)), 3):
        A = n[list(k)]
        if abs(np.linalg.det(A)) < 1e-9:
            continue
        for s in product((1.0, -1.0), repeat=3):
            v = np.linalg.solve(A, np.array(s))
            if np.all(np.abs(n @ v) <= 1 + 1e-9):
                best = max(best, float(np.linalg.norm(v)))
    return best


def _bc(planner, query, delay):
    prep = planner.prepare(query, [delay])
    R, p, v, w = (a[-1] for a in planner._window(prep, delay))
    return planner.boundary(query, R, p, v, w, delay, planner.geom.p_T_MP)


def test_window_with_infeasible_relaxation_is_dropped_and_no_start_solves_it(planners):
    screened, plain = planners
    delay = 36.0
    res = screened.plan(SCREENED, delays=[delay])
    assert res.plan is None and res.report.attempts == 0 and res.report.screened == 1
    assert "convex relaxation infeasible" in res.report.message
    # Without the screen, five starts (minimum energy, four 0.4 m detours) find no plan either.
    s = 0.4
    detours = [None, [s, 0, 0], [-s, 0, 0], [0, 0, s], [0, 0, -s]]
    res = plain.plan(SCREENED, delays=[delay], detours=detours)
    assert res.plan is None and res.report.attempts == 5


def test_relaxation_optimum_meeting_every_row_is_the_nlp_optimum(planners):
    screened, plain = planners
    res = screened.plan(EXACT, delays=[0.0])
    assert res.plan is not None and res.report.guess == "min_energy" and res.report.iterations == 0
    ref = plain.plan(EXACT, delays=[0.0])  # SLSQP from the same point
    assert ref.plan is not None and ref.report.iterations > 0
    np.testing.assert_allclose(res.plan.P_free_rel, ref.plan.P_free_rel, atol=1e-9)


def test_relaxation_guess_meets_the_convex_rows_and_bounds_the_cost(planners):
    screened, _ = planners
    delay = 0.0
    bc = _bc(screened, RELAXED, delay)
    r = screened.convex.solve(bc)
    assert r.status == "solved" and r.violation > 0.0  # the minimum-energy spline breaks a convex row
    cv = screened.convex
    rows = cv.Grows @ r.P_free.ravel() + cv._offsets(bc)
    assert np.all(rows <= cv._hi + 1e-6) and np.all(rows >= cv._lo - 1e-6)
    assert cv.violation(screened.min_energy_guess(bc), bc) == pytest.approx(r.violation)
    # The force ball holds up to the polytope's corners (the relaxation contains the NLP's set).
    a = cv._A2 @ r.P_free + cv._C[2] @ bc
    assert np.max(np.linalg.norm(a, axis=1)) <= _corner_radius() * cv._a_lim * (1 + 1e-6)
    res = screened.plan(RELAXED, delays=[delay])
    assert res.plan is not None and res.report.guess == "convex"
    H, G, K = screened.energy
    P = r.P_free
    relax_cost = float(
        (np.sum(P * (H @ P)) + 2 * np.sum(P * (G @ bc)) + np.sum(bc * (K @ bc))) * screened.cfg.mass_kg**2
    )
    assert relax_cost <= res.report.cost * (1 + 1e-6)  # a lower bound of the NLP's optimum
