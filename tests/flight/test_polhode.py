"""Polhode analysis on synthetic angular-velocity histories from flight.models.tumble.propagate.

w_G = R_GT w_T + noise at 1 Hz for 120 s (the paper's observation), R_GT random. Axis errors
are angles between lines (a principal axis has no sign). Noise 0.1 deg/s is about the Eq. 20
rate error of a 1 Hz keyframe pair with ~0.1 deg attitude noise per keyframe.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.estimation.polhode import (
    central_conic_residual,
    euler_coefficients,
    inertia_from_euler,
    principal_axes,
)
from flight.models.tumble import propagate
from tests.flight.slam_fixtures import J_ENVISAT


def _history(J_T, w0_deg, noise_deg_s, seed, duration_s=120.0):
    t = np.arange(0.0, duration_s + 1e-9, 1.0)
    _, w_T = propagate(np.array([0.0, 0.0, 0.0, 1.0]), np.radians(w0_deg), J_T, t)
    R_GT = Rotation.random(random_state=seed).as_matrix()
    rng = np.random.default_rng(seed)
    w_G = w_T @ R_GT.T + rng.normal(0.0, np.radians(noise_deg_s), w_T.shape)
    ev, R_TP = np.linalg.eigh(J_T)
    return t, w_G, R_GT @ R_TP, ev


def _axis_errors_deg(R_est, R_true):
    return np.degrees(np.arccos(np.clip(np.abs(np.sum(R_est * R_true, axis=0)), 0, 1)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_envisat_case_study_tumble_axes_within_3_deg(seed):
    t, w_G, R_GP_true, _ = _history(J_ENVISAT, [0.0, 3.53, 3.53], 0.1, seed)
    r = principal_axes(t, w_G, J_ENVISAT)
    assert r.ok, r.reason
    assert np.all(_axis_errors_deg(r.R_GP, R_GP_true) < 3.0)
    # the paper's Fig. 8: ellipses in the 1-2 and 2-3 planes, a hyperbola in 1-3
    assert r.conics == {"12": "ellipse", "23": "ellipse", "13": "hyperbola"}
    assert np.isclose(np.linalg.det(r.R_GP), 1.0)


def test_noise_free_tumble_is_exact_and_conic_residual_vanishes():
    t, w_G, R_GP_true, ev = _history(J_ENVISAT, [0.0, 3.53, 3.53], 0.0, 5)
    r = principal_axes(t, w_G, None)
    assert r.ok and r.axis_from == "euler"
    assert np.all(_axis_errors_deg(r.R_GP, R_GP_true) < 0.01)
    assert r.residual < 1e-6
    assert np.allclose(r.J_ratios, ev / ev[2], atol=2e-3)  # inertia ratios without knowing J


@pytest.mark.parametrize("w0", [[2.0, 1.0, 4.0], [4.0, 1.0, 1.0]])
def test_triaxial_without_inertia_orders_axes_by_euler_fit(w0):
    J = np.diag([0.10, 0.15, 0.20])  # [kg m^2]
    t, w_G, R_GP_true, ev = _history(J, w0, 0.05, 3)
    r = principal_axes(t, w_G, None)
    assert r.ok, r.reason
    assert np.all(_axis_errors_deg(r.R_GP, R_GP_true) < 3.0)
    assert np.allclose(r.J_ratios, ev / ev[2], atol=0.03)


def test_near_symmetric_body_finds_the_symmetry_axis():
    """J2 ~ J3 (5 % apart): the minor (symmetry) axis is sharp; the transverse pair is poorly
    conditioned by nature (their conic is nearly a circle), so only the minor axis is bounded tight."""
    J = np.diag([0.10, 0.19, 0.20])
    t, w_G, R_GP_true, _ = _history(J, [1.0, 3.0, 3.0], 0.05, 4)
    r = principal_axes(t, w_G, J)
    assert r.ok, r.reason
    err = _axis_errors_deg(r.R_GP, R_GP_true)
    assert err[0] < 2.0
    assert np.all(err < 20.0)


def test_flat_spin_is_degenerate_but_gives_the_spin_axis():
    J = np.diag([0.10, 0.15, 0.20])
    t, w_G, R_GP_true, _ = _history(J, [0.0, 0.0, 5.0], 0.05, 6)
    r = principal_axes(t, w_G, J)
    assert r.ok and r.degenerate
    assert _axis_errors_deg(r.R_GP, R_GP_true)[2] < 1.0
    assert np.all(np.diag(r.cov_R_GP) > 1.0)  # the rotation about the spin axis is unknown


def test_conic_residual_is_zero_only_in_the_principal_frame():
    t, w_G, R_GP_true, _ = _history(J_ENVISAT, [0.0, 3.53, 3.53], 0.0, 7)
    u = w_G / np.median(np.linalg.norm(w_G, axis=1))
    res_true, _ = central_conic_residual(R_GP_true, u)
    res_off, _ = central_conic_residual(R_GP_true @ Rotation.from_rotvec([0.1, 0.05, -0.08]).as_matrix(), u)
    assert res_true < 1e-6 < 1e-3 < res_off


def test_euler_fit_gives_the_inertia_ratios():
    J = np.diag([0.10, 0.15, 0.20])
    t = np.arange(0.0, 120.0, 0.5)
    _, w = propagate(np.array([0.0, 0.0, 0.0, 1.0]), np.radians([2.0, 1.0, 4.0]), J, t)
    k = euler_coefficients(t, w)
    assert np.allclose(k, [(0.15 - 0.2) / 0.1, (0.2 - 0.1) / 0.15, (0.1 - 0.15) / 0.2], atol=0.01)
    assert np.allclose(inertia_from_euler(k), [0.5, 0.75, 1.0], atol=0.01)


def test_bad_input_fails_without_raising():
    assert not principal_axes(np.arange(5.0), np.zeros((5, 3))).ok
    assert not principal_axes(np.arange(50.0), np.zeros((50, 2))).ok
    assert not principal_axes(np.zeros(50), np.ones((50, 3))).ok  # times not increasing
    w = np.full((50, 3), np.nan)
    r = principal_axes(np.arange(50.0), w)
    assert not r.ok and r.reason


def test_momentum_conservation_resolves_the_close_axes_of_envisat():
    """Start from R_GP with the two close axes (J2 ~ J3) swapped and 2 deg off: the angular
    momentum in W, constant for the true axes, picks the order and refines the orientation.
    The swap changes |L_W| by only ~3 % over the run, so the rates must be good to ~0.5 %:
    0.02 deg/s here (at 0.1 deg/s the criterion no longer separates the close axes)."""
    from flight.estimation.polhode import momentum_spread, refine_with_momentum

    t = np.arange(0.0, 120.0, 1.0)
    q, w_T = propagate(np.array([0.0, 0.0, 0.0, 1.0]), np.radians([0.0, 3.53, 3.53]), J_ENVISAT, t)
    R_TG = Rotation.random(random_state=11).as_matrix()
    R_WG = Rotation.from_quat(q).as_matrix() @ R_TG
    rng = np.random.default_rng(11)
    w_G = w_T @ R_TG + rng.normal(0, np.radians(0.02), w_T.shape)  # R_GT w_T, row-wise
    ev, R_TP = np.linalg.eigh(J_ENVISAT)
    R_GP_true = R_TG.T @ R_TP
    wrong = R_GP_true[:, [0, 2, 1]] @ Rotation.from_rotvec(np.radians([2.0, 0.0, 0.0])).as_matrix()
    R, s0, s1 = refine_with_momentum(wrong, R_WG, w_G, J_ENVISAT)
    assert s1 < s0
    assert np.all(_axis_errors_deg(R, R_GP_true) < 1.0)
    assert momentum_spread(R_GP_true, R_WG, w_G, ev) < 0.02


@pytest.mark.parametrize("w0", [[0.730, -2.415, 4.153], [0.549, -4.331, 3.187]])
def test_momentum_refinement_recovers_from_a_start_far_from_the_axes(w0):
    """The campaign's tumbles (cases 0001, 0000): from a start 60 deg off the axes (a poor polhode
    answer on a short arc) the local search alone stalls (measured: spread 0.49 -> 0.48 and
    0.45 -> 0.44); the linear momentum solution gives a global start (-> 0.013, 0.012). The minor axis comes
    out within 1 deg; the turn about it (J2, J3 3 % apart) only within a few degrees (measured
    4.4 deg here), the angle slam.py leaves to the known geometry."""
    from flight.estimation.polhode import momentum_axes_linear, refine_with_momentum

    t = np.arange(0.0, 65.0, 1.0)
    q, w_T = propagate(np.array([0.0, 0.0, 0.0, 1.0]), np.radians(w0), J_ENVISAT, t)
    R_TG = Rotation.random(random_state=3).as_matrix()
    R_WG = Rotation.from_quat(q).as_matrix() @ R_TG
    w_G = w_T @ R_TG + np.random.default_rng(1).normal(0, np.radians(0.05), w_T.shape)
    ev, R_TP = np.linalg.eigh(J_ENVISAT)
    R_GP_true = R_TG.T @ R_TP
    assert np.all(_axis_errors_deg(momentum_axes_linear(R_WG, w_G, ev), R_GP_true)[:1] < 3.0)
    start = R_GP_true @ Rotation.from_rotvec(np.radians([40.0, 30.0, -30.0])).as_matrix()
    R, s0, s1 = refine_with_momentum(start, R_WG, w_G, J_ENVISAT)
    assert s1 < 0.03 < s0
    err = _axis_errors_deg(R, R_GP_true)
    assert err[0] < 1.0 and np.all(err < 6.0), err
