"""Force allocation round trip against a forward thrust model written here from assets/astrobee.yaml."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.optimize import brentq

from flight.config import AllocationConfig
from flight.control.allocation import ForceAllocator

YAML = Path(__file__).resolve().parents[2] / "assets" / "astrobee.yaml"


class ForwardModel:
    """The thrust model of assets/astrobee.yaml, steps 1-7, written independently for the test."""

    def __init__(self, path: Path = YAML):
        d = yaml.safe_load(path.read_text())["propulsion"]
        self.nz = d["nozzles"]
        self.g = d["nozzle_geometry"]
        self.imp = d["impeller"]
        self.rho = d["air_density_kgm3"]

    def wrench(self, u: np.ndarray, rpm: float) -> tuple[np.ndarray, np.ndarray]:
        g, imp = self.g, self.imp
        omega = rpm * 2 * np.pi / 60  # [rad/s]
        D, h = imp["diameter_m"], imp["height_m"]
        area = []
        for i, n in enumerate(self.nz):
            th = g["min_open_angle_rad"] + u[i] * (g["max_open_angle_rad"] - g["min_open_angle_rad"])
            area.append(g["flap_count"] * n["width_m"] * (g["intake_height_m"] - g["flap_length_m"] * np.cos(th)))
        F, tau = np.zeros(3), np.zeros(3)
        for k in range(2):
            idx = [i for i, n in enumerate(self.nz) if n["module"] == k]
            A_k = imp["zero_thrust_area_m2"][k] + sum(self.nz[i]["discharge_coeff"] * area[i] for i in idx)

            def cp(cq):
                return np.polyval(imp["cq2cp_poly"], cq)

            cq = brentq(lambda c, A_k=A_k: c * D * h / np.sqrt(2 * cp(c)) - A_k, 1e-12, imp["max_cq"])
            dP = cp(cq) * self.rho * omega**2 * D**2
            for i in idx:
                n = self.nz[i]
                T = 2 * n["discharge_coeff"] ** 2 * area[i] * dP
                f = -T * np.asarray(n["exhaust_dir_C"], float)
                F += f
                tau += np.cross(n["p_C_m"], f)
        return F, tau


@pytest.fixture(scope="module")
def alloc():
    return ForceAllocator(AllocationConfig())


@pytest.fixture(scope="module")
def fwd():
    return ForwardModel()


def test_round_trip_within_the_envelope(alloc, fwd):
    rng = np.random.default_rng(4)
    for _ in range(40):
        F = rng.uniform(-0.12, 0.12, 3)  # [N]
        tau = rng.uniform(-0.008, 0.008, 3)  # [N m]
        sp = alloc.allocate(F, tau)
        assert not sp.saturated and sp.scale == 1.0
        assert np.all((sp.openings >= 0) & (sp.openings <= 1))
        F2, tau2 = fwd.wrench(sp.openings, sp.impeller_rpm)
        np.testing.assert_allclose(F2, F, atol=2e-4)  # [N]
        np.testing.assert_allclose(tau2, tau, atol=2e-5)  # [N m]


def test_zero_wrench_closes_every_nozzle(alloc, fwd):
    sp = alloc.allocate(np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(sp.openings, 0.0)
    F, tau = fwd.wrench(sp.openings, sp.impeller_rpm)
    assert np.linalg.norm(F) < 1e-4 and np.linalg.norm(tau) < 1e-5


def test_saturation_scales_the_wrench_keeping_its_direction(alloc, fwd):
    F = np.array([1.0, 0.5, 0.0])  # [N] far beyond the ~0.3 N capability
    tau = np.array([0.0, 0.0, 0.01])
    sp = alloc.allocate(F, tau)
    assert sp.saturated and 0.0 < sp.scale < 1.0
    F2, tau2 = fwd.wrench(sp.openings, sp.impeller_rpm)
    np.testing.assert_allclose(F2, sp.scale * F, atol=1e-3)
    np.testing.assert_allclose(tau2, sp.scale * tau, atol=1e-4)
    assert np.max(sp.openings) > 0.99  # at least one nozzle wide open: the scale is the largest feasible


def test_single_axis_capability_is_near_the_documented_force_check(alloc):
    # assets/astrobee.yaml: zero-torque force along each +axis at 2500 rpm about [0.352, 0.246,
    # 0.311] N (optimised for the extreme). The least-thrust split scaled to the limit does not
    # seek the extreme of the envelope, so it may come out a little under it. The file gives no
    # number for the -axes (other nozzles, other discharge coefficients); they must still give
    # most of it (measured: -y is the weakest, Ay+ has Cd 0.79).
    doc = np.array([0.352, 0.246, 0.311])
    for ax in range(3):
        for sign in (1.0, -1.0):
            e = np.zeros(3)
            e[ax] = sign * 10.0
            sp = alloc.allocate(e, np.zeros(3))
            got = abs(sp.F_C[ax])
            lo = 0.85 if sign > 0 else 0.75
            assert lo * doc[ax] < got <= doc[ax] * 1.1, (ax, sign, got)
            np.testing.assert_allclose(np.delete(sp.F_C, ax), 0.0, atol=1e-9)
            np.testing.assert_allclose(sp.tau_C, 0.0, atol=1e-9)


def test_slower_impeller_means_less_authority(alloc):
    F = np.array([0.2, 0.0, 0.0])
    assert not alloc.allocate(F, np.zeros(3)).saturated
    sp = alloc.allocate(F, np.zeros(3), impeller_rpm=[1000.0, 1000.0])
    assert sp.saturated and sp.scale < 0.5
    sp0 = alloc.allocate(F, np.zeros(3), impeller_rpm=0.0)
    assert sp0.scale == 0.0 and np.all(sp0.openings == 0.0)


def test_bad_wrench_gives_a_closed_command_not_an_exception(alloc):
    sp = alloc.allocate(np.array([np.nan, 0.0, 0.0]), np.zeros(3))
    assert sp.saturated and np.all(sp.openings == 0.0)
    sp = alloc.allocate(np.zeros(2), np.zeros(3))
    assert sp.saturated and np.all(sp.openings == 0.0)


def test_wrench_at_the_end_of_the_fan_curve_does_not_raise():
    """Regression: a capacity within rounding of the curve's last point indexed past its end."""
    from flight.control.allocation import ForceAllocator

    a = ForceAllocator()
    F = np.array([-0.09281473187879452, 0.10888499957495837, 0.01932384633617823])
    tau = np.array([-0.0003100211530749925, 0.00797647530496969, -0.008279751278779947])
    sp = a.allocate(F, tau)
    assert np.all((sp.openings >= 0) & (sp.openings <= 1))
    rng = np.random.default_rng(0)
    for _ in range(2000):
        sp = a.allocate(rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.02, 0.02, 3))
        assert np.all(np.isfinite(sp.openings))
