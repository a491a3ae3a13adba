"""Sensor fault injection (sim_plant/faults.py) inside the plant, without the bus."""

from __future__ import annotations

import numpy as np
import pytest

from interfaces.config import ConfigError
from interfaces.timebase import LLP_TICK_NS
from sim_plant.config import load_plant_config
from sim_plant.plant import Plant


def _plant(**faults) -> Plant:
    return Plant(load_plant_config({"seed": 3, "faults": faults}))


def _run(plant: Plant, seconds: float):
    outs = []
    for _ in range(round(seconds * 1e9 / LLP_TICK_NS)):
        outs.append(plant.step(plant.t_ns, None))
    return outs


def _codes(outs) -> list[str]:
    return [e.kind for o in outs for e in o.events if e.kind.startswith("fault_")]


def test_no_faults_by_default_and_truth_streams_unchanged():
    a, b = _plant(), Plant(load_plant_config({"seed": 3}))
    oa, ob = _run(a, 1.0), _run(b, 1.0)
    assert not _codes(oa)
    assert all(np.array_equal(x.imu.accel_C, y.imu.accel_C) for x, y in zip(oa, ob, strict=True))


def test_hazcam_drop_rate_and_one_event_per_dropped_frame():
    outs = _run(_plant(hazcam_drop_p=0.3), 40.0)  # 200 frames due
    due = sum(1 for o in outs if o.hazcam is not None) + _codes(outs).count("fault_hazcam_drop")
    dropped = _codes(outs).count("fault_hazcam_drop")
    assert due == 200
    assert 0.3 * due - 3 * np.sqrt(due * 0.21) < dropped < 0.3 * due + 3 * np.sqrt(due * 0.21)


def test_stuck_imu_repeats_last_good_sample_with_fresh_stamps():
    outs = _run(_plant(imu_stuck_at_s=0.5, imu_stuck_for_s=0.5), 1.5)
    t = np.array([o.t_ns for o in outs])
    stuck = (t >= 500_000_000) & (t < 1_000_000_000)
    last_good = outs[int(np.argmax(stuck)) - 1].imu
    for o in np.array(outs, dtype=object)[stuck]:
        assert np.array_equal(o.imu.gyro_C, last_good.gyro_C) and o.imu.t_ns == o.t_ns
    after = [o.imu.gyro_C for o in np.array(outs, dtype=object)[t >= 1_000_000_000]]
    assert not np.array_equal(after[0], after[1])  # moving again (noise)
    assert _codes(outs) == ["fault_imu_stuck_begin", "fault_imu_stuck_end"]


def test_nan_burst_covers_the_configured_ticks():
    outs = _run(_plant(nan_burst_at_s=[0.2, 0.8], nan_burst_ticks=4), 1.2)
    nan = [o.t_ns for o in outs if not np.all(np.isfinite(o.imu.gyro_C))]
    assert len(nan) == 8
    assert _codes(outs).count("fault_nan_burst_begin") == 2


def test_delay_releases_messages_late_with_original_sample_time():
    outs = _run(_plant(delay_s=0.2, delay_from_s=0.5, delay_until_s=2.0), 3.0)
    late = [(o.t_ns, name, s.t_ns) for o in outs for name, s in o.late]
    assert late and {n for _, n, _ in late} == {"hazcam", "localization"}
    for t_pub, _, t_sample in late:
        assert t_pub - t_sample == 13 * LLP_TICK_NS  # ceil(200 ms / 16 ms) ticks
    assert all(o.hazcam is None for o in outs if 500_000_000 <= o.t_ns < 2_000_000_000)
    assert _codes(outs) == ["fault_delay_begin", "fault_delay_end"]


@pytest.mark.parametrize(
    ("faults", "field"),
    [
        ({"hazcam_drop_p": 1.5}, "plant.faults.hazcam_drop_p"),
        ({"delay_s": -0.1}, "plant.faults.delay_s"),
        ({"nan_sensors": ["gps"]}, "plant.faults.nan_sensors[0]"),
        ({"delay_from_s": 2.0, "delay_until_s": 1.0}, "plant.faults.delay_until_s"),
    ],
)
def test_bad_fault_config_names_the_field(faults, field):
    with pytest.raises(ConfigError) as ei:
        load_plant_config({"faults": faults})
    assert ei.value.field_path == field
