"""IMU stand-in statistics (fixed seeds; bounds from the sample size, a 4-sigma chi-square band)."""

import math

import numpy as np
import pytest

from sim_plant.assets import load_astrobee
from sim_plant.imu import ImuModel

DT = 0.016  # [s]
EPSON = load_astrobee().imu
Z = 4.0  # band width in standard deviations of the variance estimate


def _imu(seed=1, **kw):
    p = dict(
        accel_noise_density=EPSON.accel_noise_density,
        accel_bias_random_walk=EPSON.accel_bias_random_walk,
        gyro_noise_density=EPSON.gyro_noise_density,
        gyro_bias_random_walk=EPSON.gyro_bias_random_walk,
    )
    p.update(kw)
    return ImuModel(DT, np.random.default_rng(seed), **p)


def _record(imu, n, f=None, w=None):
    f = np.zeros(3) if f is None else f
    w = np.zeros(3) if w is None else w
    out = [imu.sample(k * 16_000_000, f, w) for k in range(n)]
    return np.array([s.accel_C for s in out]), np.array([s.gyro_C for s in out])


def _assert_variance(x: np.ndarray, sigma: float):
    """Sample variance per column within Z standard errors of sigma^2 (chi-square, large n)."""
    n = x.shape[0]
    ratio = x.var(axis=0, ddof=1) / sigma**2
    tol = Z * math.sqrt(2.0 / (n - 1))
    assert np.all(np.abs(ratio - 1.0) < tol), (ratio, tol)


def test_white_noise_std_matches_density():
    n = 20000
    imu = _imu(accel_bias_random_walk=0.0, gyro_bias_random_walk=0.0)
    a, g = _record(imu, n)
    _assert_variance(a, EPSON.accel_noise_density / math.sqrt(DT))
    _assert_variance(g, EPSON.gyro_noise_density / math.sqrt(DT))
    # white: lag-1 autocorrelation within 4 / sqrt(n) of zero
    for x in (a, g):
        x = x - x.mean(axis=0)
        rho = np.sum(x[1:] * x[:-1], axis=0) / np.sum(x * x, axis=0)
        assert np.all(np.abs(rho) < Z / math.sqrt(n))


def test_bias_random_walk_increments_match_parameter():
    n = 20000
    imu = _imu(accel_noise_density=0.0, gyro_noise_density=0.0)
    a, g = _record(imu, n)
    _assert_variance(np.diff(a, axis=0), EPSON.accel_bias_random_walk * math.sqrt(DT))
    _assert_variance(np.diff(g, axis=0), EPSON.gyro_bias_random_walk * math.sqrt(DT))


def test_combined_first_difference_variance():
    # y_{k+1} - y_k = b increment + n_{k+1} - n_k: variance 2 s_w^2 + s_b^2 (use an inflated
    # walk so both terms matter); successive differences overlap, so take every other one
    n = 40001
    imu = _imu(accel_bias_random_walk=0.05, gyro_bias_random_walk=0.001)
    a, g = _record(imu, n)
    da, dg = np.diff(a, axis=0)[::2], np.diff(g, axis=0)[::2]
    sa = math.sqrt(2 * EPSON.accel_noise_density**2 / DT + 0.05**2 * DT)
    sg = math.sqrt(2 * EPSON.gyro_noise_density**2 / DT + 0.001**2 * DT)
    _assert_variance(da, sa)
    _assert_variance(dg, sg)


def test_truth_passes_through_with_bias_reported():
    f = np.array([0.01, -0.02, 0.03])
    w = np.array([0.1, 0.0, -0.05])
    imu = _imu(accel_bias0=np.array([1e-3, 0, 0]), gyro_bias0=np.array([0, 2e-3, 0]))
    s = imu.sample(0, f, w)
    np.testing.assert_allclose(s.accel_bias_C, [1e-3, 0, 0])
    np.testing.assert_allclose(s.gyro_bias_C, [0, 2e-3, 0])
    a, g = _record(
        _imu(accel_noise_density=0, gyro_noise_density=0, accel_bias_random_walk=0, gyro_bias_random_walk=0),
        3,
        f,
        w,
    )
    np.testing.assert_array_equal(a, np.tile(f, (3, 1)))
    np.testing.assert_array_equal(g, np.tile(w, (3, 1)))


def test_same_seed_identical_other_seed_different():
    a1, g1 = _record(_imu(seed=7), 200)
    a2, g2 = _record(_imu(seed=7), 200)
    a3, _ = _record(_imu(seed=8), 200)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(g1, g2)
    assert not np.array_equal(a1, a3)


def test_saturation_clips_and_flags():
    imu = _imu(gyro_saturation=EPSON.gyro_saturation)
    s = imu.sample(0, np.zeros(3), np.array([10.0, 0, 0]))
    assert s.saturated
    assert s.gyro_C[0] == pytest.approx(EPSON.gyro_saturation)
