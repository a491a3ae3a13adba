"""The Target as built: drawn from the nominal model by `plant.target.model_error` (sim_plant/model_error.py)."""

import numpy as np
import pytest

from sim_plant.assets import load_target_geometry
from sim_plant.config import ENVISAT_INERTIA_T, ModelErrorConfig, load_plant_config
from sim_plant.model_error import draw_true_target, nearest_primitive
from sim_plant.plant import Plant

NOMINAL = load_target_geometry()
J0 = np.asarray(ENVISAT_INERTIA_T, float)
P0 = np.array([0.0, -0.75, 0.0])  # [m] declared placement
ZERO = ModelErrorConfig(0.0, 0.0, 0.0, 0.0, 0.0)


def _draw(err=None, seed=0):
    return draw_true_target(NOMINAL, J0, P0, err or ModelErrorConfig(), seed)


def test_zero_error_is_the_nominal_model():
    t = _draw(ZERO, seed=5)
    np.testing.assert_allclose(t.J_T, J0, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(t.p_WT0, P0)
    np.testing.assert_array_equal(t.p_T_MP, NOMINAL.p_T_MP)
    for a, b in zip(t.geometry.primitives, NOMINAL.primitives, strict=True):
        np.testing.assert_array_equal(a.p_T, b.p_T)
        assert (a.size is None and b.size is None) or np.array_equal(a.size, b.size)
        assert (a.radius, a.length) == (b.radius, b.length)
    assert t.largest_geometry_error_m == 0.0


def test_defaults_are_not_zero_and_the_draw_is_seeded():
    err = ModelErrorConfig()
    assert err.geometry_sigma_m >= 0.01 and err.com_sigma_m >= 0.01
    assert err.moment_rel_sigma >= 0.05 and err.axes_sigma_deg >= 1.0 and err.p_WT_sigma_m >= 0.05
    a, b, c = _draw(seed=3), _draw(seed=3), _draw(seed=4)
    np.testing.assert_array_equal(a.J_T, b.J_T)
    np.testing.assert_array_equal(a.p_T_MP, b.p_T_MP)
    assert not np.array_equal(a.p_WT0, c.p_WT0)


def test_the_errors_have_the_declared_statistics():
    """2000 draws (fixed seeds): each error's sample standard deviation within 5 % of its sigma
    (the standard error of a std estimate at n = 2000 is 1.6 %) and its mean within 4 standard errors of 0."""
    err = ModelErrorConfig(geometry_sigma_m=0.01, com_sigma_m=0.02, moment_rel_sigma=0.05, axes_sigma_deg=1.0,
                           p_WT_sigma_m=0.05)  # fmt: skip
    draws = [_draw(err, seed=s) for s in range(2000)]
    lam0 = np.linalg.eigvalsh(J0)
    samples = {
        "dimension": (np.concatenate([d.dimension_errors_m for d in draws]), err.geometry_sigma_m),
        "centre": (np.concatenate([d.centre_errors_m.ravel() for d in draws]), err.geometry_sigma_m),
        "com": (np.concatenate([d.c_T for d in draws]), err.com_sigma_m),
        "moment": (np.concatenate([d.moment_errors_rel for d in draws]), err.moment_rel_sigma),
        "axes": (np.degrees(np.concatenate([d.axes_error_rad for d in draws])), err.axes_sigma_deg),
        "position": (np.concatenate([d.p_WT_error_m for d in draws]), err.p_WT_sigma_m),
    }
    for name, (x, sigma) in samples.items():
        assert abs(np.std(x) / sigma - 1.0) < 0.05, (name, np.std(x), sigma)
        assert abs(np.mean(x)) < 4 * sigma / np.sqrt(len(x)), (name, np.mean(x))
    # the inertia: positive definite, its moments those drawn
    for d in draws[:50]:
        lam = np.linalg.eigvalsh(d.J_T)
        assert np.all(lam > 0)
        np.testing.assert_allclose(np.sort(lam), np.sort(lam0 * (1 + d.moment_errors_rel)), rtol=1e-9)


def test_the_mating_point_moves_with_the_face_it_mates_to_and_with_the_com():
    """The MP (0.30 m beyond the bus's +x face) moves with the bus centre, with the change of the bus's
    half length along x, and by -c_T (the true T has its origin at the true CoM)."""
    host = nearest_primitive(NOMINAL, NOMINAL.p_T_MP)
    assert NOMINAL.primitives[host].name == "bus"
    t = _draw(ModelErrorConfig(geometry_sigma_m=0.02, com_sigma_m=0.01, moment_rel_sigma=0.0, axes_sigma_deg=0.0,
                               p_WT_sigma_m=0.0), seed=11)  # fmt: skip
    bus0, bus = NOMINAL.primitives[host], t.geometry.primitives[host]
    centre_shift = (bus.p_T + t.c_T) - bus0.p_T  # the bus centre's own error, before the CoM shift
    expected = NOMINAL.p_T_MP + centre_shift - t.c_T
    expected[0] += 0.5 * (bus.size[0] - bus0.size[0])
    np.testing.assert_allclose(t.p_T_MP, expected, atol=1e-12)
    assert np.linalg.norm(t.p_T_MP - NOMINAL.p_T_MP) > 0.005


def test_the_plant_renders_integrates_and_reports_the_target_as_built():
    cfg = load_plant_config({"seed": 8})
    p = Plant(cfg)
    assert p.geometry is p.true_target.geometry
    np.testing.assert_array_equal(p.target.J_T, p.true_target.J_T)
    out = p.output()
    np.testing.assert_array_equal(out.truth.p_T_MP, p.true_target.p_T_MP)
    np.testing.assert_array_equal(out.truth.p_WT, p.true_target.p_WT0)
    # the draw has its own stream: switching sensors off does not change the Target
    quiet = Plant(load_plant_config({"seed": 8, "hazcam": {"enabled": False}, "imu": {"noise": False}}))
    np.testing.assert_array_equal(quiet.true_target.J_T, p.true_target.J_T)
    np.testing.assert_array_equal(quiet.true_target.p_T_MP, p.true_target.p_T_MP)


@pytest.mark.parametrize("field", ["geometry_sigma_m", "moment_rel_sigma", "p_WT_sigma_m"])
def test_a_bad_sigma_names_its_field(field):
    from interfaces.config import ConfigError

    with pytest.raises(ConfigError, match=f"plant.target.model_error.{field}"):
        load_plant_config({"target": {"model_error": {field: -1.0}}})
