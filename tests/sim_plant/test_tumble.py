"""Target tumble against closed forms and conservation laws."""

import math

import numpy as np
import pytest

from sim_plant.config import ENVISAT_INERTIA_T
from sim_plant.rotations import quat_exp, quat_to_matrix
from sim_plant.tumble import TargetTumble, principal_axes

TICK = 16_000_000  # [ns]


def _run(tb: TargetTumble, t_end_s: float, tick_ns: int = TICK) -> None:
    n = int(round(t_end_s * 1e9 / tick_ns))
    for k in range(1, n + 1):
        tb.step(k * tick_ns)


def test_symmetric_top_matches_analytic_precession():
    # axisymmetric body, I1 = I2 = A, I3 = C: in the body frame w_perp rotates at
    # Omega = (C - A) / A * w3 about the symmetry axis, w3 stays constant; in W the symmetry axis
    # cones about the fixed angular momentum at the rate |L| / A.
    A, C = 2.0, 5.0  # [kg m^2]
    J = np.diag([A, A, C])
    w0 = np.array([0.3, 0.0, 0.8])  # [rad/s]
    tb = TargetTumble(J, [0, 0, 0, 1], w0, max_step_s=0.01)
    assert tb.analytic
    T = 20.0  # [s]
    _run(tb, T)
    _, _, q_WT, w_T = tb.state()
    Om = (C - A) / A * w0[2]
    w_expect = np.array([0.3 * math.cos(Om * T), 0.3 * math.sin(Om * T), 0.8])
    np.testing.assert_allclose(w_T, w_expect, atol=1e-10)
    # symmetry axis in W: rotates about L_W (fixed) at |L|/A, keeping its angle to L_W
    L_W = J @ w0  # at t = 0, R_WT = I
    Lhat = L_W / np.linalg.norm(L_W)
    z_W = quat_to_matrix(q_WT) @ np.array([0.0, 0.0, 1.0])
    z0 = np.array([0.0, 0.0, 1.0])
    phi = np.linalg.norm(L_W) / A * T
    z_expect = quat_to_matrix(quat_exp(Lhat * phi)) @ z0
    np.testing.assert_allclose(z_W, z_expect, atol=1e-9)


@pytest.mark.parametrize(
    "w0_deg",
    [
        (0.0, 3.53, 3.53),  # case study
        (4.0, 0.5, 0.2),  # near the minor axis
        (0.3, 0.2, 5.0),  # near the major axis
        (-2.0, 3.0, -1.0),
    ],
)
def test_envisat_energy_and_momentum_conserved_600s(w0_deg):
    J = np.array(ENVISAT_INERTIA_T)
    q0 = quat_exp(np.array([0.3, -0.2, 0.5]))
    tb = TargetTumble(J, q0, np.radians(w0_deg))
    E0, L0 = tb.energy(), tb.momentum_W()
    _, _, q, w = tb.state()
    # energy and momentum also from the public state (T frame), as a user would compute them
    E0_T = 0.5 * w @ J @ w
    assert E0_T == pytest.approx(E0, rel=1e-12)
    _run(tb, 600.0)
    _, _, q, w = tb.state()
    E = 0.5 * w @ J @ w
    L = quat_to_matrix(q) @ (J @ w)
    assert abs(E - E0) / E0 < 1e-9
    assert np.linalg.norm(L - L0) / np.linalg.norm(L0) < 1e-9
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12


def test_case_study_matches_independent_high_accuracy_integration():
    from scipy.integrate import solve_ivp

    J = np.array(ENVISAT_INERTIA_T)
    w0 = np.radians([0.0, 3.53, 3.53])
    tb = TargetTumble(J, [0, 0, 0, 1], w0)
    _run(tb, 60.0)
    _, _, q, w = tb.state()
    Jinv = np.linalg.inv(J)

    def f(_t, y):
        qx, qy, qz, qw = y[:4]
        wx, wy, wz = y[4:]
        qd = 0.5 * np.array(
            [
                qw * wx + qy * wz - qz * wy,
                qw * wy + qz * wx - qx * wz,
                qw * wz + qx * wy - qy * wx,
                -qx * wx - qy * wy - qz * wz,
            ]
        )
        return np.r_[qd, -Jinv @ np.cross(y[4:], J @ y[4:])]

    sol = solve_ivp(f, (0, 60.0), np.r_[0, 0, 0, 1, w0], method="DOP853", rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(w, sol.y[4:, -1], atol=1e-11)
    R_err = quat_to_matrix(q).T @ quat_to_matrix(sol.y[:4, -1] / np.linalg.norm(sol.y[:4, -1]))
    assert math.acos(min(1.0, (np.trace(R_err) - 1) / 2)) < 1e-9


def test_intermediate_axis_spin_falls_back_and_conserves():
    J = np.diag([1.0, 2.0, 3.0])
    w0 = np.array([0.0, 0.5, 0.0])  # exactly on the separatrix: closed form degenerates
    tb = TargetTumble(J, [0, 0, 0, 1], w0)
    assert not tb.analytic
    E0, L0 = tb.energy(), tb.momentum_W()
    _run(tb, 10.0)
    assert abs(tb.energy() - E0) / E0 < 1e-9
    assert np.linalg.norm(tb.momentum_W() - L0) / np.linalg.norm(L0) < 1e-9


def test_principal_axes_right_handed_and_diagonalise():
    J = np.array(ENVISAT_INERTIA_T)
    I, R_TP = principal_axes(J)
    assert np.all(np.diff(I) > 0)
    assert np.linalg.det(R_TP) == pytest.approx(1.0)
    np.testing.assert_allclose(R_TP.T @ J @ R_TP, np.diag(I), atol=1e-8)


def test_position_constant_velocity_and_time_monotonic():
    tb = TargetTumble(np.eye(3), [0, 0, 0, 1], [0, 0, 0.1], p_WT0=[1, 2, 3], v_WT0=[0.01, 0, 0])
    tb.step(2_000_000_000)
    p, v, _, _ = tb.state()
    np.testing.assert_allclose(p, [1.02, 2, 3], atol=1e-15)
    with pytest.raises(ValueError):
        tb.step(1_000_000_000)
