"""The composed plant: clock and sensor schedule, determinism, standalone, bad commands."""

import numpy as np

from sim_plant.config import load_plant_config
from sim_plant.plant import Plant
from sim_plant.propulsion import PmcCommand
from sim_plant.rotations import quat_to_matrix

TICK = 16_000_000


def _run(plant, n, cmd_fn=lambda t: None):
    outs = []
    for _ in range(n):
        outs.append(plant.step(plant.t_ns, cmd_fn(plant.t_ns)))
    return outs


def test_sensor_schedule_on_the_tick_grid():
    p = Plant(load_plant_config({}))
    outs = [p.output()] + _run(p, 80)
    assert all(o.imu is not None and o.imu.t_ns == o.t_ns for o in outs)
    cam = [o.t_ns // 1_000_000 for o in outs if o.hazcam is not None]
    assert cam == [0, 208, 400, 608, 800, 1008, 1200]
    assert all(o.hazcam.t_ns == o.t_ns for o in outs if o.hazcam is not None)
    loc = [o.t_ns // 1_000_000 for o in outs if o.localization is not None]
    assert loc == [0, 512, 1008]
    assert all(o.t_ns % TICK == 0 for o in outs)


def test_same_seed_same_outputs_other_seed_differs():
    def trace(seed):
        p = Plant(load_plant_config({"seed": seed, "disturbance": {"enabled": True, "noise_std_N": 1e-3}}))
        outs = _run(p, 30)
        return (
            np.array([o.imu.accel_C for o in outs]),
            [o.hazcam.points_H for o in outs if o.hazcam is not None],
            outs[-1].truth.p_WC,
        )

    a, b, c = trace(3), trace(3), trace(4)
    np.testing.assert_array_equal(a[0], b[0])
    for x, y in zip(a[1], b[1], strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a[2], b[2])
    assert not np.array_equal(a[0], c[0])


def test_standalone_zero_commands_keep_chaser_at_rest():
    p = Plant(load_plant_config({}))
    outs = _run(p, 200, lambda t: PmcCommand(t, 2500.0, np.zeros(12)))
    np.testing.assert_array_equal(outs[-1].truth.p_WC, [0.0, 0.75, 0.0])
    assert not outs[-1].pmc.timed_out
    assert all(not o.events for o in outs)
    # the Target tumbles and holds where the model error put it (5 cm sigma about its declared place)
    assert np.linalg.norm(outs[-1].truth.w_T - np.radians([0, 3.53, 3.53])) > 0
    np.testing.assert_array_equal(outs[-1].truth.p_WT, p.true_target.p_WT0)
    assert 0 < np.linalg.norm(p.true_target.p_WT0 - [0.0, -0.75, 0.0]) < 0.3


def test_thrust_moves_the_chaser_and_imu_senses_it():
    p = Plant(load_plant_config({"imu": {"noise": False}}))
    u = np.zeros(12)
    u[[1, 6]] = 1.0  # Rx- and Lx-: force along C +x
    outs = _run(p, 100, lambda t: PmcCommand(t, 2500.0, u))
    o = outs[-1]
    assert o.truth.F_C[0] > 0.3
    np.testing.assert_allclose(o.imu.accel_C, o.truth.F_C / 9.58, rtol=1e-9, atol=1e-12)
    # C +x is W -y: the Chaser moves towards the Target
    assert o.truth.v_WC[1] < -0.01


def test_bad_command_rejected_reported_no_crash():
    p = Plant(load_plant_config({}))
    p.step(0, PmcCommand(0, 2500.0, np.zeros(12)))
    o = p.step(TICK, PmcCommand(TICK, 2500.0, np.full(12, np.nan)))
    assert o.pmc.commands_rejected == 1 and o.pmc.reject_reasons == {"not_finite": 1}
    assert [e.kind for e in o.events] == ["pmc_command_rejected"]
    o = p.step(2 * TICK, PmcCommand(2 * TICK, 2500.0, np.full(12, 3.0)))
    assert o.pmc.commands_rejected == 2


def test_timeout_reported_as_event():
    p = Plant(load_plant_config({"propulsion": {"timeout_s": 0.1}}))
    outs = _run(p, 20)
    kinds = [e.kind for o in outs for e in o.events]
    assert kinds == ["pmc_timeout_begin"]
    assert outs[-1].pmc.timed_out


def test_scripted_motion_points_at_target_and_is_consistent():
    p = Plant(load_plant_config({"scripted_motion": {"enabled": True}, "imu": {"noise": False}}))
    outs = _run(p, 1500)  # 24 s: inside the lateral arc
    for o in outs[::50]:
        tr = o.truth
        x_W = quat_to_matrix(tr.q_WC) @ [1, 0, 0]
        los = (tr.p_WT - tr.p_WC) / np.linalg.norm(tr.p_WT - tr.p_WC)
        np.testing.assert_allclose(x_W, los, atol=1e-12)
    # velocity consistent with the positions, IMU gyro equal to the truth rate
    p0, p1 = outs[-2].truth.p_WC, outs[-1].truth.p_WC
    v_mid = 0.5 * (outs[-2].truth.v_WC + outs[-1].truth.v_WC)
    np.testing.assert_allclose((p1 - p0) / 0.016, v_mid, atol=1e-6)
    np.testing.assert_allclose(outs[-1].imu.gyro_C, outs[-1].truth.w_C)
    assert np.linalg.norm(outs[-1].truth.w_C) > 1e-3  # it is turning
    assert not any(o.truth.clearance.wall_collision for o in outs)


def test_imu_parameters_from_astrobee_file_unless_overridden():
    import math

    from sim_plant.assets import load_astrobee

    epson = load_astrobee().imu
    p = Plant(load_plant_config({}))
    assert p.imu.sig_g == epson.gyro_noise_density / math.sqrt(0.016)
    assert p.imu.sig_ba == epson.accel_bias_random_walk * math.sqrt(0.016)
    q = Plant(load_plant_config({"imu": {"gyro_noise_density": 1e-3}}))
    assert q.imu.sig_g == 1e-3 / math.sqrt(0.016)
    r = Plant(load_plant_config({"imu": {"noise": False}}))
    assert r.imu.sig_a == 0.0 and not np.any(r.imu.b_g)
