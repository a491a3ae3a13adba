"""`rdv replay report`: figures and headline numbers of a synthetic session; missing topics; cut files."""

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.models.tumble import quat_to_matrix
from replay import evaluate
from replay import main as replay_main
from replay.report import FIGURES, aligned_polhode, conic_kind, final_hold_s, main, make_report, plan_mp_path
from replay.session_data import interp_rows, load_session, nearest_rows
from tests.replay.session_fixture import (
    DEADLINE_MISSES,
    EVENTS,
    J_T,
    P_T_MP,
    P_WT,
    PLAN_N,
    SNAP_S,
    T_END_S,
    build_session,
    cut,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    d = tmp_path_factory.mktemp("full")
    fx = build_session(d / "s.mcap")
    rep = make_report(fx.path, d / "report")
    return fx, rep


def headline_table(index_md: str) -> dict[str, str]:
    """{label: value} of the index's headline table."""
    part = index_md.split("## Headline numbers", 1)[1].split("##", 1)[0]
    rows = re.findall(r"^\| (.+?) \| (.+?) \|$", part, flags=re.M)
    return {k: v for k, v in rows if k not in ("quantity", "---")}


def test_every_figure_is_written_as_a_non_empty_png_and_listed_in_the_index(full):
    fx, rep = full
    assert set(rep.figures) == set(FIGURES) and not rep.skipped
    index = (rep.out_dir / "index.md").read_text()
    for name in FIGURES:
        data = (rep.out_dir / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 20_000, name
        assert f"]({name})" in index


def test_headline_numbers_match_values_computed_from_the_fixture(full):
    fx, rep = full
    h = headline_table((rep.out_dir / "index.md").read_text())
    # MP error: worst over the truth rows from MATED entry (56 s) to 10 s later, from the fixture's own arrays
    t_mated = next(t for t, _s, _v, comp, code in EVENTS if comp == "coordinator" and code == "MATED")
    win = (fx.t_s >= t_mated - 1e-9) & (fx.t_s <= t_mated + 10.0 + 1e-9)
    R = quat_to_matrix(fx.q_WT[win])
    r = fx.p_WC[win] - P_WT
    e_p = np.linalg.norm(r - R @ P_T_MP, axis=1)
    w_W = np.einsum("nij,nj->ni", R, fx.w_T[win])
    e_v = np.linalg.norm(fx.v_WC[win] - np.cross(w_W, r), axis=1)
    assert float(h["MATED entry (the MP hold starts) [s]"]) == t_mated
    p_label = "MP position error, worst over the 10 s from MATED [cm]"
    assert float(h[p_label]) == pytest.approx(100 * e_p.max(), abs=6e-4)
    assert float(h[p_label]) == pytest.approx(2.0, abs=0.01)  # the fixture's offset
    assert float(h["MP position error at MATED entry [cm]"]) == pytest.approx(100 * e_p[0], abs=6e-4)
    v_label = "MP velocity error seen in T, worst over the 10 s from MATED [mm/s]"
    assert float(h[v_label]) == pytest.approx(1000 * e_v.max(), abs=6e-4)
    # the same numbers as the success measure of `rdv bench pipeline` (one function for both)
    m = evaluate.mp_hold_errors(load_session(fx.path).truth, t_mated, P_T_MP)
    assert float(h[p_label]) == round(100 * m["pos_m"], 3)
    # the fixture's Chaser sits 2 cm off the MP from the plan end on; it enters 5 cm / 1 cm/s somewhat earlier
    hold = float(h["held within 5 cm and 1 cm/s of the MP until the end for [s]"])
    assert T_END_S - fx.plan_t_s[-1] <= hold < T_END_S - fx.plan_t_s[0]
    assert float(h["minimum clearance from truth [m]"]) == pytest.approx(fx.clearance_m.min(), abs=6e-5)
    assert float(h["minimum clearance at [s]"]) == pytest.approx(fx.t_s[np.argmin(fx.clearance_m)])
    assert int(h["deadline misses (all tasks)"]) == sum(len(v) for v in DEADLINE_MISSES.values())
    assert int(h["events"]) == len(EVENTS)
    assert int(h["events of severity warning or worse"]) == 1
    assert float(h["principal axes found (snap) [s]"]) == SNAP_S
    assert h["tube MPC steps with x in z + Z"] == f"{PLAN_N}/{PLAN_N}"
    assert h["final mission state"] == "MATED"
    assert h["ground artifact hashes used"] == "plan lut_hash: lut-abc; tube tube_hash: tube-1; tube ucbound_hash: w-1"
    assert float(h["session duration [s]"]) == T_END_S
    # nav noise of the fixture: 1 cm per axis -> median norm about 1.54 cm
    assert 1.2 < float(h["Chaser position error, median [cm]"]) < 1.9


def test_index_lists_the_events(full):
    fx, rep = full
    index = (rep.out_dir / "index.md").read_text()
    for _t, subject, _sev, comp, code in EVENTS:
        assert f"| {subject} |" in index and f"| {comp} | {code} |" in index


def test_polhode_aligned_to_P_has_the_tri_axial_conics_and_matches_truth(full):
    fx, _ = full
    data = load_session(fx.path)
    ph, why = aligned_polhode(data)
    assert ph is not None, why
    assert "q_GP" in ph.source
    # paper Sec. 4.1: central ellipses in the 12 and 23 planes, a hyperbola in 13
    kinds = {f"{i + 1}{j + 1}": conic_kind(ph.w_P[:, i], ph.w_P[:, j])[0] for i, j in ((0, 1), (1, 2), (0, 2))}
    assert kinds == {"12": "ellipse", "23": "ellipse", "13": "hyperbola"}
    # rotated into P, the measured rate lies on the true one (0.05 deg/s noise per axis)
    dev = np.degrees(np.linalg.norm(ph.w_P - ph.truth_P, axis=1))
    assert np.median(dev) < 0.2
    # the estimated axes are the true ones (the fixture publishes the exact R_GP; 1 deg noise on q_WG)
    assert ph.axes_err_deg < 0.5
    # unaligned (in G) it does not
    assert np.median(np.degrees(np.linalg.norm(ph.w_G - ph.truth_P, axis=1))) > 1.0


def test_principal_axes_error_sees_a_wrong_R_GP(full):
    fx, _ = full
    data = load_session(fx.path)
    q = data.target_estimate["q_GP"]
    ok = np.all(np.isfinite(q), axis=1)
    q[ok] = (Rotation.from_quat(q[ok]) * Rotation.from_rotvec(np.radians([0.0, 10.0, 0.0]))).as_quat()
    ph, _ = aligned_polhode(data)
    assert ph.axes_err_deg == pytest.approx(10.0, abs=0.5)


def test_plan_tumble_prediction_puts_the_mating_point_at_the_plan_end(full):
    fx, _ = full
    data = load_session(fx.path)
    mp, _q = plan_mp_path(data.plans[0], J_T, P_T_MP)
    np.testing.assert_allclose(mp[-1], fx.plan_x_W[-1, :3], atol=1e-4)  # the fixture's plan ends on the MP


def test_session_data_arrays_and_invalid_fields(full):
    fx, _ = full
    data = load_session(fx.path)
    assert data.complete and data.truth is not None and len(data.truth) == len(fx.t_s)
    np.testing.assert_allclose(data.truth["p_WC"], fx.p_WC, atol=1e-12)
    est = data.target_estimate
    before = est.t_s < SNAP_S
    assert np.all(np.isnan(est["q_WT"][before])) and np.all(np.isfinite(est["q_WT"][~before]))
    assert not np.any(est["axes_found"][before]) and np.all(est["axes_found"][~before])
    assert len(data.plans) == 1 and data.plans[0].x_ref_W.shape == (PLAN_N, 6)
    np.testing.assert_allclose(data.plans[0].x_ref_W, fx.plan_x_W, atol=1e-12)
    assert data.timing["slam"].deadline_misses[-1] == 2
    assert data.hazcam == []  # clouds only on request
    assert len(load_session(fx.path, hazcam=True).hazcam) == 2


def test_final_hold_counts_the_last_run_only():
    t = np.arange(10.0)
    assert final_hold_s(t, np.array([1, 1, 0, 0, 1, 1, 1, 1, 1, 1], bool)) == 5.0
    assert final_hold_s(t, np.ones(10, bool)) == 9.0
    assert final_hold_s(t, np.array([1] * 9 + [0], bool)) == 0.0


def test_interpolation_helpers():
    t = np.array([0.0, 1.0, 2.0])
    a = np.array([[0.0], [10.0], [20.0]])
    np.testing.assert_allclose(interp_rows([0.5, 1.5], t, a), [[5.0], [15.0]])
    assert np.isnan(interp_rows([3.0], t, a)[0, 0])
    np.testing.assert_array_equal(nearest_rows([0.4, 0.6, 5.0, -1.0], t, a), [[0.0], [10.0], [20.0], [0.0]])


def test_a_session_missing_topics_still_reports_with_notes(tmp_path):
    fx = build_session(tmp_path / "s.mcap", parts=("truth", "nav", "events"))
    rep = make_report(fx.path, tmp_path / "r")
    assert set(rep.figures) == {"fig10_estimates.png"}
    assert set(rep.skipped) == set(FIGURES) - {"fig10_estimates.png"}
    index = (rep.out_dir / "index.md").read_text()
    assert "## Not drawn" in index
    for name in rep.skipped:
        assert f"`{name}`" in index
    h = headline_table(index)
    assert not [k for k in h if k.startswith("MP position error")]  # no plan: no MP error
    assert float(h["minimum clearance from truth [m]"]) == pytest.approx(fx.clearance_m.min(), abs=6e-5)


def test_a_session_with_only_events_reports(tmp_path):
    fx = build_session(tmp_path / "s.mcap", parts=("events",))
    rep = make_report(fx.path, tmp_path / "r")
    assert rep.figures == {} and set(rep.skipped) == set(FIGURES)
    assert int(headline_table((rep.out_dir / "index.md").read_text())["events"]) == len(EVENTS)


def test_a_cut_file_is_salvaged_and_still_reports(full, tmp_path):
    fx, _ = full
    p = cut(fx.path, tmp_path / "cut.mcap", 0.6)
    rep = make_report(p, tmp_path / "r")
    index = (rep.out_dir / "index.md").read_text()
    assert "**Salvaged**" in index
    assert "fig10_estimates.png" in rep.figures
    h = headline_table(index)
    assert h["file complete (False: salvaged)"] == "False"
    assert 10.0 < float(h["session duration [s]"]) < T_END_S


def test_cli_writes_next_to_the_session_by_default_and_dispatches_from_rdv_replay(tmp_path, capsys):
    p = build_session(tmp_path / "x.mcap", parts=("events", "status")).path  # no figures: fast
    assert main([str(p)]) == 0
    assert (tmp_path / "x_report" / "index.md").is_file()
    assert replay_main.main(["report", str(p), "--out", str(tmp_path / "y")]) == 0
    assert "MISSION" not in (tmp_path / "y" / "index.md").read_text().split("## Figures")[0]  # state named plainly
    assert "| final mission state | MATED |" in (tmp_path / "y" / "index.md").read_text()
    assert "0 figures" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing.mcap")])


def test_target_errors_are_taken_modulo_the_180_deg_turn_about_T_x_only():
    from replay.report import X_TURN, target_errors_deg

    rng = np.random.default_rng(3)
    q_true = Rotation.random(6, random_state=4).as_quat()
    w_true = np.radians(rng.normal(0.0, 3.0, (6, 3)))
    small = Rotation.from_rotvec(np.radians([0.0, 2.0, 0.0]))  # a 2 deg estimation error
    dw = np.radians([0.1, 0.0, 0.0])
    # rows 0-2: the estimate in the truth's labelling; rows 3-5: relabelled by the turn about T x
    turned = np.arange(6) >= 3
    R_est = Rotation.from_quat(q_true) * small
    R_est = Rotation.concatenate([R_est[i] * Rotation.from_matrix(X_TURN) if turned[i] else R_est[i] for i in range(6)])
    w_est = np.where(turned[:, None], w_true @ X_TURN, w_true) + dw
    att, werr, raw = target_errors_deg(q_true, w_true, R_est.as_quat(), w_est)
    assert np.allclose(att, 2.0, atol=1e-6) and np.allclose(werr, 0.1, atol=1e-9)
    assert np.allclose(raw[:3], 2.0, atol=1e-6) and np.all(raw[3:] > 170.0)
    # a turn about T y (which moves the mating point) is not forgiven
    R_y = Rotation.from_quat(q_true) * Rotation.from_matrix(np.diag([-1.0, 1.0, -1.0]))
    att_y, _, _ = target_errors_deg(q_true, w_true, R_y.as_quat(), w_true)
    assert np.all(att_y > 170.0)
