"""Localization stand-in: the error statistics of a fixed seed against the declared model (white noise,
Gauss-Markov bias, burst dropouts), the default config, and the seed."""

import math

import numpy as np

from sim_plant.config import LocalizationConfig
from sim_plant.localization import LocalizationStandIn
from sim_plant.rotations import quat_conj, quat_exp, quat_log, quat_mul

Q = quat_exp(np.array([0.1, -0.4, 1.0]))
P = np.array([0.0, 0.75, 0.0])


def errors(loc: LocalizationStandIn, n: int, rate_hz: float = 2.0):
    """(sample index, position error (n, 3), attitude error in C (n, 3)); NaN rows in dropouts."""
    ep = np.full((n, 3), np.nan)
    eth = np.full((n, 3), np.nan)
    for k in range(n):
        s = loc.sample(int(round(k * 1e9 / rate_hz)), P, Q)
        if s is None:
            continue
        ep[k] = s.p_WC - P
        eth[k] = quat_log(quat_mul(quat_conj(Q), s.q_WC))
        assert abs(np.linalg.norm(s.q_WC) - 1) < 1e-12
    return ep, eth


def test_white_noise_statistics_and_seed():
    loc = LocalizationStandIn(np.random.default_rng(4), 0.01, 0.005)
    n = 5000
    ep, eth = errors(loc, n)
    tol = 4 * math.sqrt(2 / (n - 1))
    assert np.all(np.abs(ep.var(axis=0, ddof=1) / 0.01**2 - 1) < tol)
    assert np.all(np.abs(eth.var(axis=0, ddof=1) / 0.005**2 - 1) < tol)
    assert np.all(np.abs(ep.mean(axis=0)) < 4 * 0.01 / math.sqrt(n))
    a = LocalizationStandIn(np.random.default_rng(9), 0.01, 0.005).sample(0, P, Q)
    b = LocalizationStandIn(np.random.default_rng(9), 0.01, 0.005).sample(0, P, Q)
    np.testing.assert_array_equal(a.p_WC, b.p_WC)
    np.testing.assert_array_equal(a.q_WC, b.q_WC)


def test_gauss_markov_bias_has_the_declared_sigma_and_correlation_time():
    """Bias only (no white noise), tau = 2 s at 2 Hz over 20000 samples (5000 tau): stationary variance
    sigma_b^2 and lag autocorrelation exp(-lag / tau), within 4 standard errors (N_eff ~ T / (2 tau))."""
    sb_p, sb_th, tau, rate, n = 0.01, 0.005, 2.0, 2.0, 20000
    loc = LocalizationStandIn(np.random.default_rng(17), 0.0, 0.0, sb_p, sb_th, tau, rate_hz=rate)
    ep, eth = errors(loc, n, rate)
    n_eff = n / rate / (2 * tau)
    tol = 4 * math.sqrt(2 / n_eff)
    assert np.all(np.abs(ep.var(axis=0) / sb_p**2 - 1) < tol), ep.var(axis=0) / sb_p**2
    assert np.all(np.abs(eth.var(axis=0) / sb_th**2 - 1) < tol), eth.var(axis=0) / sb_th**2
    assert np.all(np.abs(ep.mean(axis=0)) < 4 * sb_p / math.sqrt(n_eff))
    for lag in (1, 4):  # 0.5 s and 2 s
        r = np.mean([np.corrcoef(ep[:-lag, i], ep[lag:, i])[0, 1] for i in range(3)])
        assert abs(r - math.exp(-lag / rate / tau)) < 4 / math.sqrt(3 * n_eff), (lag, r)


def test_dropouts_come_in_bursts_of_the_declared_length_and_frequency():
    """Two-state chain: a burst starts with probability p and continues with 1 - 1/L (L = mean length in
    samples); the fraction of samples lost is p / (p + 1/L). Seeded, 40000 samples."""
    p_start, mean_s, rate, n = 0.02, 1.5, 2.0, 40000
    loc = LocalizationStandIn(np.random.default_rng(23), 0.005, 0.002, 0.01, 0.005, 60.0, p_start, mean_s, rate)
    lost = np.array([loc.sample(int(k * 5e8), P, Q) is None for k in range(n)])
    L = mean_s * rate
    frac = p_start / (p_start + 1.0 / L)
    assert abs(lost.mean() - frac) < 0.2 * frac, (lost.mean(), frac)
    edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
    bursts = edges[1::2] - edges[0::2]
    assert abs(bursts.mean() - L) < 0.15 * L, bursts.mean()
    assert bursts.max() > 2 * L  # geometric: long bursts happen (not a fixed length)
    assert loc.n_dropped == lost.sum() and loc.n_samples == n


def test_reported_sigma_is_the_total_and_default_config_drifts_and_drops():
    cfg = LocalizationConfig()
    assert cfg.bias_sigma_p_m > 0 and cfg.bias_sigma_theta_rad > 0 and cfg.dropout_start_prob > 0
    loc = LocalizationStandIn.from_config(np.random.default_rng(5), cfg)
    poses = [s for s in (loc.sample(int(k * 5e8), P, Q) for k in range(200)) if s is not None]
    assert 0 < len(poses) < 200
    assert poses[0].sigma_p_m == math.hypot(cfg.sigma_p_m, cfg.bias_sigma_p_m)
    assert poses[0].sigma_theta_rad == math.hypot(cfg.sigma_theta_rad, cfg.bias_sigma_theta_rad)
    # same seed, same stream (dropouts included); another seed differs
    again = LocalizationStandIn.from_config(np.random.default_rng(5), cfg)
    b = [again.sample(int(k * 5e8), P, Q) for k in range(200)]
    assert [s.t_ns for s in b if s is not None] == [s.t_ns for s in poses]
    np.testing.assert_array_equal([s.p_WC for s in b if s is not None], [s.p_WC for s in poses])
    other = LocalizationStandIn.from_config(np.random.default_rng(6), cfg)
    o = [s for s in (other.sample(int(k * 5e8), P, Q) for k in range(200)) if s is not None]
    assert not np.allclose(o[0].p_WC, poses[0].p_WC)


def test_zero_model_is_the_truth():
    loc = LocalizationStandIn(np.random.default_rng(1), 0.0, 0.0)
    s = loc.sample(0, P, Q)
    np.testing.assert_array_equal(s.p_WC, P)
    np.testing.assert_allclose(s.q_WC, Q, atol=1e-15)
