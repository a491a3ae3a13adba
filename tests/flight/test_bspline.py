"""Clamped B-spline basis: derivatives vs finite differences, boundary conditions, energy integral."""

import numpy as np
import pytest

from flight.planning.bspline import energy_gram, make_basis


@pytest.fixture
def setup():
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 60.0, 31)
    basis = make_basis(5, 8, 60.0, t)
    P = rng.uniform(-1, 1, (8, 3))
    bc = np.array([[0.0, -1.5, 0.0], [0.01, 0.0, -0.02], [0.5, 0.1, 0.2], [0.03, -0.04, 0.01]])
    return basis, P, bc


def test_derivatives_match_finite_differences(setup):
    basis, P, bc = setup
    h = 1e-4
    t = np.linspace(0.5, 59.5, 40)
    bp = make_basis(5, 8, 60.0, t + h)
    bm = make_basis(5, 8, 60.0, t - h)
    b0 = make_basis(5, 8, 60.0, t)
    for d in range(3):
        fd = (bp.evaluate(P, bc, d) - bm.evaluate(P, bc, d)) / (2 * h)
        an = b0.evaluate(P, bc, d + 1)
        assert np.abs(fd - an).max() < 1e-6 * max(1.0, np.abs(an).max())


def test_boundary_conditions_exact(setup):
    basis, P, bc = setup
    p, v = basis.evaluate(P, bc, 0), basis.evaluate(P, bc, 1)
    np.testing.assert_allclose(p[0], bc[0], atol=1e-12)
    np.testing.assert_allclose(v[0], bc[1], atol=1e-12)
    np.testing.assert_allclose(p[-1], bc[2], atol=1e-12)
    np.testing.assert_allclose(v[-1], bc[3], atol=1e-12)


def test_matches_scipy_spline(setup):
    basis, P, bc = setup
    spl = basis.spline(P, bc)
    for d in range(4):
        np.testing.assert_allclose(spl(basis.t, d), basis.evaluate(P, bc, d), atol=1e-10)


def test_energy_gram_matches_quadrature(setup):
    basis, P, bc = setup
    H, G, K = energy_gram(basis)
    exact = sum(
        P[:, a] @ H @ P[:, a] + 2 * P[:, a] @ G @ bc[:, a] + bc[:, a] @ K @ bc[:, a] for a in range(3)
    )
    t = np.linspace(0.0, 60.0, 200001)
    a2 = np.sum(basis.spline(P, bc)(t, 2) ** 2, axis=1)
    num = np.sum(0.5 * (a2[1:] + a2[:-1]) * np.diff(t))
    assert abs(exact - num) < 1e-6 * abs(exact)
