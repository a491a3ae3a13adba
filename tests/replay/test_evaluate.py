"""`replay.evaluate`: the truth-based verdict of a small written session, and its force episodes
read from flight/ft_cmd (the one stream besides truth, timing and events that it decodes)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from flight.planning.config import F_MAX_C
from flight.planning.geometry import load_geometry
from interfaces import msgs
from interfaces.convert import set_quat, set_vec3
from interfaces.timebase import s_to_ns
from interfaces.topics import topic
from replay import evaluate
from replay.mcap_io import SessionWriter

T_MATED_S, T_END_S, DT_S = 15.0, 26.0, 0.1  # [s]


def _write(path, force_spikes_s=(), absent_force_s=(), offset_m=0.0) -> None:
    """The Target at rest at the origin, the Chaser on the mating point (+ `offset_m` along T y);
    ft_cmd of 10 mN except above the thrust box at `force_spikes_s`, and without F_C at `absent_force_s`."""
    p_T_MP = np.asarray(load_geometry().p_T_MP, float)
    w = SessionWriter(path, {"seed": "0"}, chunk_size=4096)
    seq = 0

    def put(subject, m, t_s):
        nonlocal seq
        seq += 1
        m.header.seq, m.header.t_sample_ns, m.header.t_pub_ns = seq, s_to_ns(t_s), s_to_ns(t_s)
        w.write_message(topic(subject).key, m, log_time_ns=s_to_ns(t_s) + 1)

    bound = {"bound_source": "ground", "ucbound_hash": "w-1", "tube_hash": "t-1"}
    events = [(0.0, "flight", "LUT_LOADED", {"lut_hash": "lut-1"}), (5.0, "coordinator", "BOUND_READY", bound),
              (T_MATED_S, "coordinator", "MATED", {}), (T_MATED_S + 10.5, "coordinator", "MISSION_COMPLETE", {})]
    for t_s, comp, code, data in events:
        ev = msgs.Event(severity=msgs.SEVERITY_INFO, component=comp, code=code, reason=code.lower())
        ev.data.update(data)
        put("flight/events", ev, t_s)
    for t_s in np.round(np.arange(0.0, T_END_S + 1e-9, DT_S), 9):
        m = msgs.TruthState(clearance_m=0.1, wall_clearance_m=0.5, collision=False)
        set_vec3(m.p_WC, p_T_MP + [0.0, offset_m, 0.0]), set_vec3(m.v_WC, np.zeros(3))
        set_vec3(m.p_WT, np.zeros(3)), set_vec3(m.v_WT, np.zeros(3)), set_vec3(m.w_T, np.zeros(3))
        set_quat(m.q_WT, [0.0, 0.0, 0.0, 1.0]), set_quat(m.q_WC, [0.0, 0.0, 0.0, 1.0])
        put("plant/truth", m, t_s)
        c = msgs.ForceTorqueCommand(mode="tube_mpc")
        if not any(abs(t_s - a) < 1e-6 for a in absent_force_s):
            spike = any(abs(t_s - s) < 0.15 for s in force_spikes_s)
            set_vec3(c.F_C, [0.01, -1.5 * F_MAX_C[1] if spike else 0.0, 0.0])
        put("flight/ft_cmd", c, t_s)
        put("flight/nav", msgs.ChaserNav(health=msgs.HEALTH_VALID), t_s)
    tr = msgs.TimingReport(llp_slowdown=10.0, mlp_slowdown=10.0, mode="deterministic")
    tr.tasks.add(name="ctl", processor="LLP", period_ns=s_to_ns(0.016), budget_ns=s_to_ns(0.004), deadline_misses=2)
    put("flight/timing", tr, T_END_S)
    w.close()


def test_a_clean_hold_on_the_mating_point_succeeds(tmp_path):
    p = tmp_path / "s.mcap"
    _write(p, absent_force_s=(3.0, 3.1))
    r = evaluate.evaluate(p, wall_s=13.0)
    assert r["success"], r["why"]
    assert r["mp_pos_err_cm"] == pytest.approx(0.0, abs=1e-9) and r["mp_vel_err_mm_s"] == pytest.approx(0.0, abs=1e-9)
    assert r["violations"] == {"speed": 0, "force": 0, "workspace": 0}  # commands without F_C count as none
    assert r["deadline_misses"] == 2 and r["realtime_factor"] == pytest.approx(2.0)
    assert r["artifacts"] == {"lut": "lut-1", "ucbound": "w-1", "tube": "t-1"}


def test_each_force_excursion_above_the_thrust_box_is_one_episode(tmp_path):
    p = tmp_path / "s.mcap"
    _write(p, force_spikes_s=(4.0, 9.0))
    r = evaluate.evaluate(p)
    assert r["violations"]["force"] == 2 and r["constraint_violations"] == 2
    assert not r["success"] and any("constraint violations" in w for w in r["why"])


def test_an_offset_from_the_mating_point_above_5_cm_fails_and_the_cli_prints_the_same_json(tmp_path):
    p = tmp_path / "s.mcap"
    _write(p, offset_m=0.06)
    r = evaluate.evaluate(p, wall_s=5.0)
    assert r["mp_pos_err_cm"] == pytest.approx(6.0) and not r["success"]
    cp = subprocess.run([sys.executable, "-m", "replay.evaluate", str(p), "--wall-s", "5.0", "--json"],
                        capture_output=True, text=True, check=True)  # fmt: skip
    assert json.loads(cp.stdout.splitlines()[-1]) == json.loads(evaluate.to_json(r))


def test_rotation_matrices_match_scipy_for_unnormalised_quaternions():
    from scipy.spatial.transform import Rotation

    q = np.random.default_rng(3).normal(size=(200, 4)) * 3.0
    assert np.allclose(evaluate.rotation_matrices(q), Rotation.from_quat(q).as_matrix(), atol=1e-14, rtol=0)
