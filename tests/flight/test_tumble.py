"""Flight's torque-free tumble model against closed forms and conservation laws."""

from __future__ import annotations

import numpy as np
import pytest

from flight.models.tumble import propagate, quat_to_matrix

J_ENVISAT = np.array([[17023.3, 397.1, -2171.4], [397.1, 124825.7, 344.2], [-2171.4, 344.2, 129112.2]])  # [kg m^2]


def test_spin_about_a_principal_axis_is_a_constant_rate_rotation():
    J = np.diag([1.0, 2.0, 3.0])
    w = np.array([0.0, 0.0, 0.1])  # [rad/s] about the major axis: a pure spin
    t = np.array([0.0, 5.0, 31.4])
    q, w_t = propagate(np.array([0.0, 0.0, 0.0, 1.0]), w, J, t)
    for k, tk in enumerate(t):
        ang = 0.1 * tk
        assert q[k] == pytest.approx([0.0, 0.0, np.sin(ang / 2), np.cos(ang / 2)], abs=1e-12)
        assert w_t[k] == pytest.approx(w, abs=1e-15)


def test_energy_and_momentum_in_W_are_conserved_over_600_s():
    q0 = np.array([0.1, 0.2, 0.3, 0.9]) / np.linalg.norm([0.1, 0.2, 0.3, 0.9])
    w0 = np.radians([0.0, 3.53, 3.53])
    t = np.linspace(0.0, 600.0, 61)
    q, w = propagate(q0, w0, J_ENVISAT, t)
    E = 0.5 * np.einsum("ki,ij,kj->k", w, J_ENVISAT, w)
    H_W = np.einsum("kij,kj->ki", quat_to_matrix(q), w @ J_ENVISAT.T)
    assert np.max(np.abs(E / E[0] - 1.0)) < 1e-9
    assert np.max(np.linalg.norm(H_W - H_W[0], axis=1)) / np.linalg.norm(H_W[0]) < 1e-9
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)


def test_the_single_state_fast_path_matches_the_batch_path():
    rng = np.random.default_rng(3)
    q0 = rng.normal(size=4)
    q0 /= np.linalg.norm(q0)
    w0 = np.radians(rng.normal(size=3) * 3.0)
    t = np.array([0.0, 0.013, 2.5, 10.0, 47.3])
    q1, w1 = propagate(q0, w0, J_ENVISAT, t)  # one state: plain-float RK4
    qb, wb = propagate(q0[None], w0[None], J_ENVISAT, t)  # a batch of one: numpy RK4
    assert q1.shape == (5, 4) and w1.shape == (5, 3)
    assert np.max(np.abs(q1 - qb[:, 0])) < 1e-12 and np.max(np.abs(w1 - wb[:, 0])) < 1e-14


def test_descending_times_are_refused_on_both_paths():
    for q0, w0 in ((np.array([0.0, 0, 0, 1]), np.zeros(3)), (np.array([[0.0, 0, 0, 1]]), np.zeros((1, 3)))):
        with pytest.raises(ValueError, match="ascending"):
            propagate(q0, w0, np.eye(3), np.array([0.0, 2.0, 1.0]))


def test_one_quaternion_and_a_batch_give_the_same_rotation_matrix():
    rng = np.random.default_rng(5)
    q = rng.normal(size=(7, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    batch = quat_to_matrix(q)
    for k in range(7):
        R = quat_to_matrix(q[k])
        assert np.array_equal(R, batch[k])
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-14) and np.linalg.det(R) == pytest.approx(1.0)


def test_advance_one_matches_the_batch_step_forwards_and_back():
    from flight.models.tumble import advance_one, rk4_step

    q0 = np.array([0.1, -0.3, 0.2, 0.9])
    q0 /= np.linalg.norm(q0)
    w0 = np.radians([0.3, 4.6, 0.5])
    J = np.asarray(J_ENVISAT, float)
    Ji = np.linalg.inv(J)
    q1, w1 = advance_one(q0, w0, J, Ji, 7.3, 0.05)
    qb, wb = q0[None], w0[None]
    for _ in range(146):  # 7.3 s in 0.05 s steps
        qb, wb = rk4_step(qb, wb, J, 0.05, Ji)
    assert np.max(np.abs(q1 - qb[0])) < 1e-12 and np.max(np.abs(w1 - wb[0])) < 1e-14
    q2, w2 = advance_one(q1, w1, J, Ji, -7.3, 0.05)  # and back
    assert np.max(np.abs(q2 - q0)) < 1e-9 and np.max(np.abs(w2 - w0)) < 1e-11
