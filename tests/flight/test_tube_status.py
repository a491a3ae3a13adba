"""TubeStatus v1.1 from a real tube MPC step: every field the schema declares is set by flight (or carries
its declared invalid value), the session's report checks containment on it; a v1.0 TubeStatus still reads."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest

from flight.config import FlightConfig
from flight.control.tube import tighten
from flight.pipeline.approach_task import ApproachTask
from flight.process import FlightProcess
from flight.target_model import J_ENVISAT_T
from interfaces import msgs
from interfaces.topics import topic
from replay.mcap_io import SessionWriter
from replay.report import main as report_main
from replay.report import make_report, tube_containment
from replay.session_data import load_session

W_MAX = [0.005, 0.002, 0.005, 2e-4, 2e-4, 2e-4]  # [m, m/s] a case-study sized bound


class _Plan:
    """Hold 1 m off the Target's centre along T y, co-rotating (the MATED hold's shape)."""

    t_start_ns = 0
    dt_s = 0.2
    t_s = np.arange(301) * 0.2
    x_ref_T = np.tile([0.0, 1.0, 0.0, 0.0, 0.0, 0.0], (301, 1))


def _task(cfg=None, clock=time.perf_counter) -> ApproachTask:
    """A ready approach task (plan, tube, estimate) as the mission sets it up."""
    cfg = cfg or FlightConfig().mpc
    a = ApproachTask(cfg, np.reshape(J_ENVISAT_T, (3, 3)), 9.58, 1.0, 0.0, clock=clock)
    w0 = np.radians([0.0, 3.53, 3.53])
    assert a.set_plan(_Plan(), [0.0, -0.75, 0.0], (0, [0.0, 0.0, 0.0, 1.0], w0))
    assert a.set_tube(tighten(cfg.tube, W_MAX), "ucbound-hash")
    return a


def _steps(a: ApproachTask, n: int) -> list:
    """n MPC steps 0.2 s apart, the Chaser 2 cm off the reference's start and at rest."""
    samples = []
    for k in range(n):
        _, s, _ = a.step(int(k * 0.2e9), [0.02, 0.25 - 0.01, 0.0], [0.0, 0.0, 0.0])
        assert s is not None and s.status == "ok"
        samples.append(s)
    return samples


def _set_fields(m) -> set[str]:
    return {f.name for f, _ in m.ListFields()}


def test_a_tube_mpc_step_sets_every_declared_field_of_tube_status():
    """A field the schema declares without a producer in `_tube_msg` fails here (unset or invalid)."""
    a = _task()
    s = _steps(a, 1)[0]
    m = msgs.decode(msgs.encode(FlightProcess._tube_msg(s)), msgs.TubeStatus)
    declared = {f.name for f in msgs.TubeStatus.DESCRIPTOR.fields}
    assert declared - _set_fields(m) == set()
    assert msgs.unjudged_fields(msgs.TubeStatus) == []  # every declared invalid value is one the check reads
    assert msgs.invalid_fields(m) == {}
    assert len(m.z_horizon_W) == 6 * (a.mpc.N + 1)
    assert 0.0 < m.solve_ms < 10_000.0  # host time of the QP solves, read from time.perf_counter


def test_the_tube_fields_are_the_designs_sets():
    """tube_halfwidth: the box of S (it contains Z's box; |x - z_0| within it, the QP's own constraint);
    x_tightened: b_x of [I; -I] z <= b_x, inf with X off; margin: a fraction."""
    a = _task()
    s = _steps(a, 2)[-1]
    m = FlightProcess._tube_msg(s)
    S = a.mpc.design.S
    np.testing.assert_allclose(m.tube_halfwidth, S.support(np.eye(6)), rtol=1e-12)
    assert np.all(np.asarray(m.tube_halfwidth) >= a.tightening.z_extent)
    assert np.all(np.abs(np.asarray(m.x_W) - np.asarray(m.z_W)) <= np.asarray(m.tube_halfwidth) * (1 + 1e-6))
    assert not a.cfg.tube.state_constraints and list(m.x_tightened) == [math.inf] * 12
    assert 0.0 < m.margin <= 1.0 and m.margin == a.tightening.margin
    assert msgs.field_annotations(msgs.TubeStatus)["margin"][0] == "1"


def test_with_the_state_box_on_x_tightened_is_x_minus_s():
    from dataclasses import replace

    cfg = FlightConfig().mpc
    cfg = replace(cfg, tube=replace(cfg.tube, state_constraints=True, p_max_W_m=(3.0, 3.0, 3.0),
                                    v_max_mps=(0.2, 0.2, 0.2)))  # fmt: skip
    a = _task(cfg)
    m = FlightProcess._tube_msg(_steps(a, 1)[0])
    hw = a.tightening.x_tightened
    assert hw is not None and np.all(hw > 0)
    np.testing.assert_allclose(m.x_tightened, np.r_[hw, hw], rtol=1e-12)
    assert msgs.invalid_fields(m) == {}


def test_without_a_clock_solve_ms_carries_its_declared_invalid_nan():
    m = FlightProcess._tube_msg(_steps(_task(clock=None), 1)[0])
    assert math.isnan(m.solve_ms) and "solve_ms" in _set_fields(m)  # NaN, not proto3's 0.0
    assert msgs.invalid_fields(m) == {"solve_ms": "NaN (v1.0: never set, reads 0)"}


def _write(path, tube_msgs: list[msgs.TubeStatus]) -> None:
    w = SessionWriter(path, {"seed": "0", "config": "{}"})
    for i, m in enumerate(tube_msgs):
        m.header.seq, m.header.source = i + 1, "flight"
        w.write_message(topic("flight/tube").key, m, log_time_ns=m.header.t_sample_ns + 1)
    w.close()


def test_a_session_of_real_tube_statuses_reports_its_containment(tmp_path):
    samples = _steps(_task(), 6)
    path = tmp_path / "s.mcap"
    _write(path, [FlightProcess._tube_msg(s) for s in samples])
    data = load_session(path)
    assert tube_containment(data) == (6, 6)
    assert np.all(np.isfinite(data.tube["solve_ms"])) and np.all(data.tube["solve_ms"] > 0)
    rep = make_report(path, tmp_path / "r")
    assert rep.headline["tube_contained_steps"] == "6/6" and not rep.lacking
    assert report_main([str(path), "--out", str(tmp_path / "r2")]) == 0


def _v10(s) -> msgs.TubeStatus:
    """The TubeStatus a v1.0 flight sent for sample `s`: no tube_halfwidth, x_tightened, solve_ms."""
    m = FlightProcess._tube_msg(s)
    m.ClearField("tube_halfwidth"), m.ClearField("x_tightened"), m.ClearField("solve_ms")
    return m


def test_a_v10_tube_status_still_decodes_and_reads_its_margin_as_the_same_fraction(tmp_path, capsys):
    """v1.0 -> v1.1 changed margin's unit label (N -> 1), not its value; a v1.0 session reads the same margin
    and its report says the containment is not checked (no half-width) instead of 0/0, and exits 1."""
    samples = _steps(_task(), 3)
    spec = msgs.spec_of(msgs.TubeStatus)
    assert spec.minor == 1
    old = _v10(samples[0])
    data = struct.pack("<3sBBI", b"RDV", spec.major, 0, spec.type_id) + old.SerializeToString()
    m = msgs.decode(data, msgs.TubeStatus)
    assert m.margin == samples[0].margin and 0.0 < m.margin <= 1.0
    assert m.solve_ms == 0.0 and not m.tube_halfwidth  # how a v1.0 session reads (annotated in the schema)
    assert set(msgs.invalid_fields(m)) == {"tube_halfwidth", "x_tightened"}
    path = tmp_path / "old.mcap"
    _write(path, [_v10(s) for s in samples])
    d = load_session(path)
    np.testing.assert_array_equal(d.tube["margin"], [s.margin for s in samples])
    rep = make_report(path, tmp_path / "r")
    text = rep.headline["tube_contained_steps"]
    assert text.startswith("not checked") and "tube_halfwidth" in text and "0/0" not in text
    assert "fig13_tube.png" in rep.figures and "fig13_tube.png" in rep.lacking
    index = (tmp_path / "r" / "index.md").read_text()
    assert "## Lacking data" in index and "| tube MPC steps with x in z + Z | not checked" in index
    capsys.readouterr()
    assert report_main([str(path), "--out", str(tmp_path / "r2")]) == 1
    assert "fig13_tube.png lacks its data" in capsys.readouterr().err


@pytest.mark.parametrize("field", ["tube_halfwidth", "x_tightened", "solve_ms", "margin", "status"])
def test_a_producer_that_leaves_a_declared_field_out_is_caught(field):
    """The check above can fail: the message of a step with one field cleared does not pass it."""
    m = FlightProcess._tube_msg(_steps(_task(), 1)[0])
    m.ClearField(field)
    declared = {f.name for f in msgs.TubeStatus.DESCRIPTOR.fields}
    assert field in declared - _set_fields(m)
