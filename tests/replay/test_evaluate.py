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


def _write(path, force_spikes_s=(), absent_force_s=(), offset_m=0.0, true_mp=None, claim_m=None) -> None:
    """The Target at rest at the origin, the Chaser on the mating point (+ `offset_m` along T y);
    ft_cmd of 10 mN except above the thrust box at `force_spikes_s`, and without F_C at `absent_force_s`.
    `true_mp`: the truth carries this MP of the Target as built (TruthState v1.1; None: a v1.0 truth
    without it); the Chaser then sits on the nominal MP. `claim_m`: flight's MATED claim in the event data."""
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
              (T_MATED_S, "coordinator", "MATED", {} if claim_m is None else {"mate_claim_m": f"{claim_m:.5f}"}),
              (T_MATED_S + 10.5, "coordinator", "MISSION_COMPLETE", {})]
    for t_s, comp, code, data in events:
        ev = msgs.Event(severity=msgs.SEVERITY_INFO, component=comp, code=code, reason=code.lower())
        ev.data.update(data)
        put("flight/events", ev, t_s)
    for t_s in np.round(np.arange(0.0, T_END_S + 1e-9, DT_S), 9):
        m = msgs.TruthState(clearance_m=0.1, wall_clearance_m=0.5, collision=False)
        set_vec3(m.p_WC, p_T_MP + [0.0, offset_m, 0.0]), set_vec3(m.v_WC, np.zeros(3))
        set_vec3(m.p_WT, np.zeros(3)), set_vec3(m.v_WT, np.zeros(3)), set_vec3(m.w_T, np.zeros(3))
        set_quat(m.q_WT, [0.0, 0.0, 0.0, 1.0]), set_quat(m.q_WC, [0.0, 0.0, 0.0, 1.0])
        if true_mp is not None:
            set_vec3(m.p_T_MP, true_mp)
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


# --------------------------------------------------------------------------- issue 21: refusal, navigation error


def write_outcome_session(path, *, mated=True, refusal=None, collision_s=(), nav_offset_m=(0.0, 0.0, 0.0),
                          nav_vel_offset_m_s=(0.0, 0.0, 0.0), nav_valid_from_s=0.0,
                          v_WC=(0.002, 0.0, 0.0)):  # fmt: skip
    """A session with the real SessionWriter: the Target at rest at the origin, the Chaser on the mating point
    moving at `v_WC` (2 cm over the hold: it succeeds when mated); truth at 10 Hz.

    `mated`: MATED at T_MATED_S and MISSION_COMPLETE after the hold (else neither). `refusal`: (reason, text)
    of a MISSION_REFUSED event at 8 s (the contract of issue 21), followed by SAFE_HOLD. `collision_s`: truth
    collision flags. Nav at 62.5 Hz, between the truth rows: truth + `nav_offset_m` / `nav_vel_offset_m_s`,
    health LOST and 1 m off before `nav_valid_from_s`, one NaN row after it."""
    p_T_MP = np.asarray(load_geometry().p_T_MP, float)
    v_WC = np.asarray(v_WC, float)
    w = SessionWriter(path, {"seed": "0"}, chunk_size=4096)
    recs = []

    def put(subject, m, t_s):
        m.header.t_sample_ns, m.header.t_pub_ns = s_to_ns(t_s), s_to_ns(t_s)
        recs.append((t_s, subject, m))

    bound = {"bound_source": "ground", "ucbound_hash": "w-1", "tube_hash": "t-1"}
    events = [(0.0, "flight", "LUT_LOADED", {"lut_hash": "lut-1"}), (5.0, "coordinator", "BOUND_READY", bound)]
    if refusal is not None:
        events += [(8.0, "pipeline", "MISSION_REFUSED", {"reason": refusal[0]}),
                   (8.1, "coordinator", "SAFE_HOLD", {})]  # fmt: skip
    if mated:
        events += [(T_MATED_S, "coordinator", "MATED", {}), (T_MATED_S + 10.5, "coordinator", "MISSION_COMPLETE", {})]
    for t_s, comp, code, data in events:
        sev = msgs.SEVERITY_WARNING if code == "MISSION_REFUSED" else msgs.SEVERITY_INFO
        text = refusal[1] if code == "MISSION_REFUSED" else code.lower()
        ev = msgs.Event(severity=sev, component=comp, code=code, reason=text)
        ev.data.update(data)
        put("flight/events", ev, t_s)

    def p_true(t_s):
        return p_T_MP + v_WC * (t_s - T_MATED_S)

    for t_s in np.round(np.arange(0.0, T_END_S + 1e-9, DT_S), 9):
        hit = any(abs(t_s - c) < 1e-6 for c in collision_s)
        m = msgs.TruthState(clearance_m=-0.01 if hit else 0.1, wall_clearance_m=0.5, collision=hit)
        set_vec3(m.p_WC, p_true(t_s)), set_vec3(m.v_WC, v_WC)
        set_vec3(m.p_WT, np.zeros(3)), set_vec3(m.v_WT, np.zeros(3)), set_vec3(m.w_T, np.zeros(3))
        set_quat(m.q_WT, [0.0, 0.0, 0.0, 1.0]), set_quat(m.q_WC, [0.0, 0.0, 0.0, 1.0])
        put("plant/truth", m, t_s)
        put("flight/ft_cmd", msgs.ForceTorqueCommand(mode="tube_mpc"), t_s)
    nav_t = np.round(np.arange(0.0, T_END_S, 0.016), 9)
    for k, t_s in enumerate(nav_t):
        valid = t_s >= nav_valid_from_s
        m = msgs.ChaserNav(health=msgs.HEALTH_VALID if valid else msgs.HEALTH_LOST)
        off = np.asarray(nav_offset_m, float) if valid else np.array([1.0, 0.0, 0.0])
        p = p_true(t_s) + off
        if valid and k == len(nav_t) // 2:
            p = np.full(3, np.nan)  # an invalid row: left out
        set_vec3(m.p_WC, p), set_vec3(m.v_WC, v_WC + (np.asarray(nav_vel_offset_m_s, float) if valid else 1.0))
        put("flight/nav", m, float(t_s))
    tr = msgs.TimingReport(llp_slowdown=10.0, mlp_slowdown=10.0, mode="deterministic")
    put("flight/timing", tr, T_END_S)
    recs.sort(key=lambda r: r[0])
    for seq, (t_s, subject, m) in enumerate(recs, 1):
        m.header.seq = seq
        w.write_message(topic(subject).key, m, log_time_ns=s_to_ns(t_s) + 1)
    w.close()


def test_nav_error_is_the_known_offset_from_truth_after_the_first_valid_estimate(tmp_path):
    p = tmp_path / "s.mcap"
    write_outcome_session(p, nav_offset_m=(0.03, 0.0, 0.04), nav_vel_offset_m_s=(0.0, 0.002, 0.0),
                          nav_valid_from_s=4.0)  # fmt: skip
    r = evaluate.evaluate(p)
    assert r["success"], r["why"]
    # 5 cm and 2 mm/s at every valid row (truth interpolated between its 10 Hz rows); the LOST rows 1 m off
    # before 4 s and the NaN row are left out, so the 95th percentile is the same
    assert r["nav_pos_err_cm"] == pytest.approx(5.0, abs=1e-3)
    assert r["nav_pos_err_p95_cm"] == pytest.approx(5.0, abs=1e-3)
    assert r["nav_vel_err_mm_s"] == pytest.approx(2.0, abs=1e-3)
    assert r["nav_vel_err_p95_mm_s"] == pytest.approx(2.0, abs=1e-3)
    n_valid = int(np.count_nonzero(np.round(np.arange(0.0, T_END_S, 0.016), 9) >= 4.0))
    assert r["nav_samples"] == n_valid - 1
    assert r["refused"] is False and r["refusal_reason"] is None and r["refusal_text"] is None


def test_nav_error_statistics_are_none_without_a_valid_estimate(tmp_path):
    from replay.nav_metrics import FIELDS, nav_errors
    from replay.session_data import load_session

    p = tmp_path / "s.mcap"
    write_outcome_session(p, nav_valid_from_s=T_END_S + 1.0)  # every nav row LOST
    d = load_session(p, streams=("truth", "nav"))
    assert nav_errors(d.nav, d.truth) == dict.fromkeys(FIELDS)
    assert nav_errors(None, d.truth) == dict.fromkeys(FIELDS)


def test_the_p95_of_the_nav_error_sees_a_tail_the_median_does_not(tmp_path):
    from replay.nav_metrics import nav_errors
    from replay.session_data import Series

    t = np.arange(100.0)
    truth = Series(t, {"p_WC": np.zeros((100, 3)), "v_WC": np.zeros((100, 3))})
    err = np.where(np.arange(100) >= 90, 0.2, 0.01)  # [m] 10 % of the rows 20 cm off, the rest 1 cm
    nav = Series(t, {"p_WC": np.c_[err, np.zeros(100), np.zeros(100)], "v_WC": np.zeros((100, 3)),
                     "health": np.full(100, msgs.HEALTH_VALID)})  # fmt: skip
    r = nav_errors(nav, truth)
    assert r["nav_pos_err_cm"] == pytest.approx(1.0) and r["nav_pos_err_p95_cm"] == pytest.approx(20.0)
    assert r["nav_vel_err_mm_s"] == 0.0 and r["nav_samples"] == 100


@pytest.mark.parametrize("reason", ["no_feasible_plan", "cannot_characterise", "beyond_authority", "other"])
def test_a_declared_refusal_is_read_from_the_flight_event_with_its_reason_and_text(tmp_path, reason):
    p = tmp_path / "s.mcap"
    write_outcome_session(p, mated=False, refusal=(reason, "tumble 7.0 deg/s beyond the planner's authority"))
    r = evaluate.evaluate(p)
    assert r["refused"] is True and r["refusal_reason"] == reason
    assert r["refusal_text"] == "tumble 7.0 deg/s beyond the planner's authority"
    assert not r["success"] and any(w.startswith(f"flight refused the mission ({reason})") for w in r["why"])
    assert not any("is not one of" in w for w in r["why"])


def test_a_refusal_reason_outside_the_contract_is_reported(tmp_path):
    p = tmp_path / "s.mcap"
    write_outcome_session(p, mated=False, refusal=("tired", "no"))
    r = evaluate.evaluate(p)
    assert r["refused"] and r["refusal_reason"] == "tired"
    assert any("'tired' is not one of" in w for w in r["why"])


def test_the_mating_point_is_the_target_as_built_and_a_wrong_claim_is_flagged(tmp_path):
    """The Chaser holds on the a-priori MP while the Target as built has its MP 4 cm further along T x:
    the truth error is 4 cm; flight claimed 0.5 cm, 3.5 cm short of the truth: flagged."""
    nominal = np.asarray(load_geometry().p_T_MP, float)
    p = tmp_path / "s.mcap"
    _write(p, true_mp=nominal + [0.04, 0.0, 0.0], claim_m=0.005)
    r = evaluate.evaluate(p)
    assert r["mp_reference"] == "truth"
    assert r["mp_pos_err_cm"] == pytest.approx(4.0, abs=1e-6) and r["mp_pos_err_at_mate_cm"] == pytest.approx(4.0)
    assert r["mate_claim_cm"] == pytest.approx(0.5) and r["mate_claim_error_cm"] == pytest.approx(3.5, abs=1e-6)
    assert r["mate_claim_flagged"] is True
    q = tmp_path / "honest.mcap"
    _write(q, true_mp=nominal + [0.01, 0.0, 0.0], claim_m=0.005)
    r = evaluate.evaluate(q)
    assert r["mate_claim_flagged"] is False and r["success"], r["why"]


def test_a_truth_before_v1_1_is_scored_against_the_nominal_mp_and_says_so(tmp_path):
    """Translation of TruthState 1.0 (no p_T_MP) to 1.1: the nominal model's MP, named as such."""
    p = tmp_path / "s.mcap"
    _write(p)
    r = evaluate.evaluate(p)
    assert r["mp_reference"].startswith("nominal model") and r["mp_pos_err_cm"] == pytest.approx(0.0, abs=1e-9)
    assert r["mate_claim_cm"] is None and r["mate_claim_flagged"] is None
