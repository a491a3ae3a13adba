"""Online reference update: Eq. 10 re-rotation, the looping plan, the updater component."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.control.reference import ReferenceUpdater, looping_plan_T, rerotate
from flight.models.tumble import propagate

J = np.array([[17023.3, 397.1, -2171.4], [397.1, 124825.7, 344.2], [-2171.4, 344.2, 129112.2]])  # [kg m^2]
W0 = np.deg2rad([0.0, 3.53, 3.53])  # [rad/s]


def test_rerotate_identity_and_rotation():
    p, v = np.array([0.1, 1.5, -0.2]), np.array([0.01, 0.0, 0.02])
    x = rerotate(p, v, [0, 0, 0, 1.0], np.zeros(3))
    np.testing.assert_allclose(x, np.r_[p, v])
    q = Rotation.from_euler("z", 90, degrees=True).as_quat()
    x = rerotate(p, v, q, np.zeros(3), p_WT=[1.0, 0, 0])
    np.testing.assert_allclose(x[:3], [1.0 - 1.5, 0.1, -0.2], atol=1e-12)


def test_eq10_velocity_is_time_derivative_of_position():
    t = np.array([1.0 - 1e-3, 1.0, 1.0 + 1e-3])
    q, w = propagate([0, 0, 0, 1.0], W0, J, t, max_step_s=1e-3)
    p, v = looping_plan_T(t)
    x = rerotate(p, v, q, w)
    fd = (x[2, :3] - x[0, :3]) / 2e-3
    np.testing.assert_allclose(x[1, 3:], fd, atol=1e-8)


def test_looping_plan_is_periodic_and_consistent():
    t = np.linspace(0, 120, 1201)
    p, v = looping_plan_T(t)
    np.testing.assert_allclose(p[0], p[-1], atol=1e-12)
    np.testing.assert_allclose(p[0], [0, 1.5, 0])
    fd = np.gradient(p, t, axis=0)
    np.testing.assert_allclose(v[1:-1], fd[1:-1], atol=1e-5)


def make_updater():
    dt = 0.2
    t = np.arange(0, 130.0, dt)
    p, v = looping_plan_T(t)
    ru = ReferenceUpdater(J, mass_kg=9.58)
    assert ru.set_plan(0, dt, p, v)
    return ru, t, p, v


def test_window_matches_direct_rerotation():
    ru, t, p, v = make_updater()
    q0 = Rotation.from_euler("xyz", [10, -20, 5], degrees=True).as_quat()
    assert ru.window(0, 25) is None  # no estimate yet
    assert ru.update_estimate(2_000_000_000, q0, W0)
    x, u = ru.window(3_000_000_000, 25)
    ts = 3.0 + 0.2 * np.arange(26)
    q, w = propagate(q0, W0, J, ts - 2.0)
    x_direct = rerotate(p[15:41], v[15:41], q, w)
    np.testing.assert_allclose(x, x_direct, atol=1e-10)
    np.testing.assert_allclose(u, 9.58 * np.diff(x_direct[:, 3:], axis=0) / 0.2, atol=1e-10)
    # A later window reuses the cache and agrees with a fresh updater.
    x2, _ = ru.window(4_000_000_000, 25)
    np.testing.assert_allclose(x2[:21], x[5:], atol=1e-12)


def test_new_estimate_moves_the_reference_and_backwards_anchor():
    ru, *_ = make_updater()
    ru.update_estimate(0, [0, 0, 0, 1.0], W0)
    x_a, _ = ru.window(5_000_000_000, 10)
    q_true, w_true = propagate([0, 0, 0, 1.0], W0 * 1.01, J, [5.1])
    ru.update_estimate(5_100_000_000, q_true[0], w_true[0])  # stamped after the window start
    x_b, _ = ru.window(5_000_000_000, 10)
    assert np.max(np.abs(x_b - x_a)) > 1e-4  # the reference jumped
    q_ref, w_ref = propagate([0, 0, 0, 1.0], W0 * 1.01, J, [5.0])
    expect = rerotate(ru.plan[2][25], ru.plan[3][25], q_ref[0], w_ref[0])
    np.testing.assert_allclose(x_b[0], expect, atol=1e-9)


def test_bad_estimate_rejected_and_previous_kept():
    ru, *_ = make_updater()
    ru.update_estimate(0, [0, 0, 0, 1.0], W0)
    x_a, _ = ru.window(1_000_000_000, 5)
    assert not ru.update_estimate(1, [np.nan, 0, 0, 1], W0)
    assert not ru.update_estimate(1, [0, 0, 0, 0.0], W0)
    assert not ru.update_estimate(1, [0, 0, 0, 1.0], [1.0, 2.0])
    assert ru.rejected == 3
    x_b, _ = ru.window(1_000_000_000, 5)
    np.testing.assert_array_equal(x_a, x_b)
    assert not ru.set_plan(0, 0.2, np.zeros((3, 2)), np.zeros((3, 2)))


def test_window_beyond_plan_end_holds_last_point():
    ru, t, p, v = make_updater()
    ru.update_estimate(0, [0, 0, 0, 1.0], np.zeros(3))
    x, u = ru.window(int(round(t[-1] * 1e9)), 5)
    np.testing.assert_allclose(x[:, :3], np.tile(p[-1], (6, 1)), atol=1e-12)
    np.testing.assert_allclose(x[1:, 3:], 0.0, atol=1e-12)


@pytest.mark.parametrize("n", [1, 7])
def test_rerotate_broadcasts(n):
    rng = np.random.default_rng(n)
    q = Rotation.random(n, random_state=n).as_quat()
    w = rng.normal(size=(n, 3))
    p, v = rng.normal(size=3), rng.normal(size=3)
    x = rerotate(p, v, q, w)
    R = Rotation.from_quat(q).as_matrix()
    np.testing.assert_allclose(x[:, :3], R @ p, atol=1e-12)
    np.testing.assert_allclose(x[:, 3:], np.einsum("nij,nj->ni", R, v + np.cross(w, p)), atol=1e-12)
