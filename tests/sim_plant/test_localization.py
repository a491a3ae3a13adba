"""Localization stand-in: error statistics match the configured sigmas; seeded."""

import math

import numpy as np

from sim_plant.localization import LocalizationStandIn
from sim_plant.rotations import quat_conj, quat_exp, quat_log, quat_mul


def test_error_statistics_and_seed():
    q = quat_exp(np.array([0.1, -0.4, 1.0]))
    p = np.array([0.0, 0.75, 0.0])
    loc = LocalizationStandIn(np.random.default_rng(4), 0.01, 0.005)
    n = 5000
    ep = np.empty((n, 3))
    eth = np.empty((n, 3))
    for k in range(n):
        s = loc.sample(k, p, q)
        ep[k] = s.p_WC - p
        eth[k] = quat_log(quat_mul(quat_conj(q), s.q_WC))
        assert abs(np.linalg.norm(s.q_WC) - 1) < 1e-12
    tol = 4 * math.sqrt(2 / (n - 1))
    assert np.all(np.abs(ep.var(axis=0, ddof=1) / 0.01**2 - 1) < tol)
    assert np.all(np.abs(eth.var(axis=0, ddof=1) / 0.005**2 - 1) < tol)
    assert np.all(np.abs(ep.mean(axis=0)) < 4 * 0.01 / math.sqrt(n))
    a = LocalizationStandIn(np.random.default_rng(9), 0.01, 0.005).sample(0, p, q)
    b = LocalizationStandIn(np.random.default_rng(9), 0.01, 0.005).sample(0, p, q)
    np.testing.assert_array_equal(a.p_WC, b.p_WC)
    np.testing.assert_array_equal(a.q_WC, b.q_WC)
