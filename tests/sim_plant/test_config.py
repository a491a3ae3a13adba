"""Plant configuration: case-study defaults and errors that name the field."""

import numpy as np
import pytest

from interfaces.config import ConfigError, apply_overrides
from sim_plant.config import ENVISAT_INERTIA_T, load_plant_config
from sim_plant.rotations import quat_to_matrix


def test_defaults_are_the_case_study():
    c = load_plant_config({})
    np.testing.assert_array_equal(c.target.inertia_T_kgm2, ENVISAT_INERTIA_T)
    assert c.target.w_T0_deg_s == (0.0, 3.53, 3.53)
    d = np.subtract(c.chaser.p_WC0_m, c.target.p_WT0_m)
    np.testing.assert_allclose(d, [0.0, 1.5, 0.0])  # 1.5 m along W y
    # Chaser faces port (-y, towards the Target); Target faces +x
    np.testing.assert_allclose(quat_to_matrix(np.array(c.chaser.q_WC0)) @ [1, 0, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(np.array(c.target.q_WT0)) @ [1, 0, 0], [1, 0, 0])
    # both inside the JEM box, the Chaser's sphere clear of the walls
    half = np.array(c.workspace.size_m) / 2
    assert np.all(np.abs(c.chaser.p_WC0_m) + 0.2 < half)
    assert np.all(np.abs(c.target.p_WT0_m) < half)
    assert not c.scripted_motion.enabled and not c.disturbance.enabled


@pytest.mark.parametrize(
    "data, field",
    [
        ({"target": {"inertia_T_kgm2": [[1, 0, 0], [0, -2, 0], [0, 0, 3]]}}, "plant.target.inertia_T_kgm2"),
        ({"target": {"inertia_T_kgm2": [[1, 0.5, 0], [0, 2, 0], [0, 0, 3]]}}, "plant.target.inertia_T_kgm2"),
        ({"target": {"inertia_T_kgm2": [[1, 0, 0], [0, 1, 0], [0, 0, 5]]}}, "plant.target.inertia_T_kgm2"),
        ({"target": {"inertia_T_kgm2": [[1, 0], [0, 1]]}}, "plant.target.inertia_T_kgm2"),
        (
            {"chaser": {"inertia_C_kgm2": [[0, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]}},
            "plant.chaser.inertia_C_kgm2",
        ),  # noqa: E501
        ({"chaser": {"mass_kg": -1.0}}, "plant.chaser.mass_kg"),
        ({"chaser": {"q_WC0": [0, 0, 0, 0]}}, "plant.chaser.q_WC0"),
        ({"target": {"w_T0_deg_s": [0, 1]}}, "plant.target.w_T0_deg_s"),
        ({"imu": {"gyro_noise_density": -1e-5}}, "plant.imu.gyro_noise_density"),
        ({"imu": {"accel_noise_density": float("nan")}}, "plant.imu.accel_noise_density"),
        ({"hazcam": {"dropout": 1.5}}, "plant.hazcam.dropout"),
        ({"hazcam": {"rate_hz": 0}}, "plant.hazcam.rate_hz"),
        ({"workspace": {"size_m": [1.4, 2.8]}}, "plant.workspace.size_m"),
        ({"propulsion": {"initial_impeller_speed_rpm": 9000}}, "plant.propulsion.initial_impeller_speed_rpm"),
        ({"scripted_motion": {"segments": [{"kind": "loop"}]}}, "plant.scripted_motion.segments[0].kind"),
        ({"imu": {"gyro_noize": 1.0}}, "plant.imu.gyro_noize"),
        ({"astrobee_file": "no_such_robot.yaml"}, "plant.astrobee_file"),
    ],
)
def test_bad_config_names_the_field(data, field):
    with pytest.raises(ConfigError) as ei:
        load_plant_config(data)
    assert ei.value.field_path == field


def test_overrides_apply():
    sets = ["target.w_T0_deg_s=[1.0, 2.0, 3.0]", "seed=7", "scripted_motion.enabled=true"]
    data = apply_overrides({}, sets)
    c = load_plant_config(data)
    assert c.target.w_T0_deg_s == (1.0, 2.0, 3.0) and c.seed == 7 and c.scripted_motion.enabled


def test_case_study_mating_point_approach_fits_the_jem_box():
    # the Chaser holding the mating point (fixed in T) for the whole 600 s tumble stays inside
    # the box: centre at the MP plus the Chaser radius, on every axis
    from sim_plant.assets import load_target_geometry
    from sim_plant.tumble import TargetTumble

    c = load_plant_config({})
    g = load_target_geometry()
    tb = TargetTumble(
        np.array(c.target.inertia_T_kgm2), c.target.q_WT0, np.radians(c.target.w_T0_deg_s), p_WT0=c.target.p_WT0_m
    )
    half = np.array(c.workspace.size_m) / 2
    for k in range(1, 1501):
        tb.step(k * 400_000_000)
        p, _, q, _ = tb.state()
        mp = p + quat_to_matrix(q) @ g.p_T_MP
        assert np.all(np.abs(mp) + g.chaser_radius < half)
