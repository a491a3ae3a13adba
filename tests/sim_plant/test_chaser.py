"""Chaser rigid body against closed forms."""

import math

import numpy as np

from sim_plant.chaser import ChaserBody
from sim_plant.rotations import quat_exp, quat_to_matrix

M = 9.58  # [kg]
J = np.diag([0.153, 0.143, 0.162])  # [kg m^2]


def test_constant_force_gives_expected_displacement():
    q0 = quat_exp(np.array([0.0, 0.0, -math.pi / 2]))  # C +x along W -y
    b = ChaserBody(M, J, [0.0, 0.75, 0.0], q0, v_WC0=[0.01, 0.0, 0.0])
    F_C = np.array([0.2, -0.05, 0.1])  # [N] in C, no torque: attitude stays fixed
    T, dt = 10.0, 0.016
    for _ in range(int(round(T / dt))):
        b.step(dt, F_C, np.zeros(3))
    a_W = quat_to_matrix(q0) @ F_C / M
    p_expect = np.array([0.0, 0.75, 0.0]) + np.array([0.01, 0.0, 0.0]) * T + 0.5 * a_W * T * T
    np.testing.assert_allclose(b.p, p_expect, atol=1e-12)
    np.testing.assert_allclose(b.v, np.array([0.01, 0, 0]) + a_W * T, atol=1e-13)
    np.testing.assert_allclose(b.specific_force_C, F_C / M, atol=1e-15)


def test_constant_torque_about_principal_axis_gives_uniform_angular_acceleration():
    b = ChaserBody(M, J, np.zeros(3), [0, 0, 0, 1])
    tau = np.array([0.0, 0.0, 0.004])  # [N m]
    T, dt = 5.0, 0.02
    for _ in range(int(round(T / dt))):
        b.step(dt, np.zeros(3), tau)
    alpha = tau[2] / J[2, 2]
    np.testing.assert_allclose(b.w, [0, 0, alpha * T], atol=1e-12)
    angle = 0.5 * alpha * T * T
    R_expect = quat_to_matrix(quat_exp(np.array([0, 0, angle])))
    np.testing.assert_allclose(quat_to_matrix(b.q), R_expect, atol=1e-9)


def test_torque_free_rotation_conserves_energy_and_momentum():
    b = ChaserBody(M, J, np.zeros(3), [0, 0, 0, 1], w_C0=[0.1, 0.3, -0.2])
    L0 = quat_to_matrix(b.q) @ J @ b.w
    E0 = 0.5 * b.w @ J @ b.w
    for _ in range(3750):  # 60 s
        b.step(0.016, np.zeros(3), np.zeros(3))
    L = quat_to_matrix(b.q) @ J @ b.w
    assert np.linalg.norm(L - L0) / np.linalg.norm(L0) < 1e-8
    assert abs(0.5 * b.w @ J @ b.w - E0) / E0 < 1e-8


def test_disturbance_force_in_world_frame():
    b = ChaserBody(M, J, np.zeros(3), quat_exp(np.array([0.0, 0.0, 1.0])))
    F_W = np.array([0.0, 0.0, 0.01])
    for _ in range(625):
        b.step(0.016, np.zeros(3), np.zeros(3), F_W)
    np.testing.assert_allclose(b.p, 0.5 * F_W / M * 100.0, atol=1e-12)
