"""Success of a rendezvous session against TRUTH (plant/truth; flight never reads it).

Criteria (issue 8, paper 4.4):
  - mated: flight entered MATED (its transition event), and the truth covers the 10 s hold;
  - at the end of the approach (MATED entry) and throughout the following `hold_s`, the Chaser's
    centre is within `pos_tol_m` (5 cm) and `vel_tol_m_s` (1 cm/s) of the mating point in the
    Target's rotating frame T: p_T = R_WT^T (p_WC - p_WT), v_T = R_WT^T (v_WC - v_WT) - w_T x p_T;
    `mp_pos_err_cm` / `mp_vel_err_mm_s` are the worst values over that window. The MP is the Target
    as built (truth `p_T_MP`), not the a-priori model flight aims at; flight's own claim at MATED is
    set beside it (`mate_claim_cm`, `mate_claim_error_cm`, `mate_claim_flagged` beyond 2 cm);
  - no collision (truth collision flag: rising edges counted), minimum clearance reported;
  - no constraint violation, counted as episodes (rising edges) per kind:
      speed     |v_WC| per axis of W above v_max (0.1 m/s, paper 2.3), truth;
      force     commanded F_C (flight/ft_cmd) above the thrust box F_MAX_C per axis of C;
      workspace truth wall clearance below 0 (the Chaser sphere outside the JEM walls);
  - every ground artifact used is named by its hash in the log: the LUT (when one was loaded),
    the uncertainty bound (when it came from ground) and the tube design.
  - not refused: flight declared no MISSION_REFUSED event (`refused`, `refusal_reason` its data
    `reason`, `refusal_text`); the Chaser navigation error against truth (`replay.nav_metrics`);
    the true state against the tube z + S at every MPC step (`tube_containment`, `tube_exits`:
    `replay.tube_containment`; reported, not part of the verdict).
`evaluate(path, wall_s)` returns the summary fields; `python -m replay.evaluate SESSION
[--wall-s S] [--json]` prints them (the last line is JSON), as `rdv run`'s summary uses it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from flight.planning.config import F_MAX_C
from flight.planning.geometry import load_geometry
from flight.target_model import TargetModelConfig
from replay.nav_metrics import nav_errors
from replay.session_data import load_session, scenario_config
from replay.tube_containment import containment

V_MAX_M_S = 0.1  # [m/s] per axis of W (paper 2.3)
POS_TOL_M = 0.05  # [m]
VEL_TOL_M_S = 0.01  # [m/s]
HOLD_S = 10.0  # [s]
CLAIM_TOL_M = 0.02  # [m] flight's MATED claim (its distance to the MP) this far from the truth is flagged
# The only series the verdict reads: the session's other channels are not decoded.
STREAMS = ("truth", "timing", "events", "ft_cmd", "nav", "tube")
# flight's declared refusal (issue 21): event MISSION_REFUSED with data `reason` one of these
REFUSAL_REASONS = ("no_feasible_plan", "cannot_characterise", "beyond_authority", "other")


def _episodes(flags: np.ndarray) -> int:
    f = np.asarray(flags, bool)
    if f.size == 0:
        return 0
    return int(f[0]) + int(np.count_nonzero(f[1:] & ~f[:-1]))


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) matrices of (N, 4) scalar-last quaternions, each normalised first (as scipy's
    `Rotation.from_quat(q).as_matrix()`, whose import alone took ~0.6 s of the evaluation)."""
    q = np.asarray(q, float)
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    xx, yy, zz, ww = x * x, y * y, z * z, w * w
    xy, xz, xw, yz, yw, zw = x * y, x * z, x * w, y * z, y * w, z * w
    return np.stack([np.stack([xx - yy - zz + ww, 2 * (xy - zw), 2 * (xz + yw)], -1),
                     np.stack([2 * (xy + zw), -xx + yy - zz + ww, 2 * (yz - xw)], -1),
                     np.stack([2 * (xz - yw), 2 * (yz + xw), -xx - yy + zz + ww], -1)], -2)  # fmt: skip


def mp_errors(truth, p_T_MP: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[m], [m/s] Chaser distance to the MP and speed relative to the rotating frame T, per truth row."""
    R_WT = rotation_matrices(truth["q_WT"])
    R_TW = np.transpose(R_WT, (0, 2, 1))
    p_T = np.einsum("kij,kj->ki", R_TW, truth["p_WC"] - truth["p_WT"])
    v_T = np.einsum("kij,kj->ki", R_TW, truth["v_WC"] - truth["v_WT"]) - np.cross(truth["w_T"], p_T)
    return np.linalg.norm(p_T - p_T_MP, axis=1), np.linalg.norm(v_T, axis=1)


def true_mating_point(truth) -> tuple[np.ndarray, str]:
    """[m] the mating point in T of the Target as built (TruthState v1.1 `p_T_MP`) and where it came
    from; a session recorded before v1.1 has only the nominal model's, and says so."""
    mp = np.asarray(truth["p_T_MP"], float) if "p_T_MP" in truth.fields else np.zeros((0, 3))
    ok = np.all(np.isfinite(mp), axis=1) if len(mp) else np.zeros(0, bool)
    if np.any(ok):
        return mp[np.flatnonzero(ok)[-1]], "truth"
    return np.asarray(load_geometry().p_T_MP, float), "nominal model (the session carries no truth MP)"


def mate_claim(events, true_dist_m: float) -> dict:
    """Flight's own MATED claim (its estimated distance to the MP, MATED event data `mate_claim_m`)
    against the truth at that instant; a claim more than CLAIM_TOL_M from the truth is flagged."""
    e = next((e for e in events if e.component == "coordinator" and e.code == "MATED"), None)
    try:
        claim = float(e.data["mate_claim_m"]) if e is not None else math.nan
    except (KeyError, ValueError):
        claim = math.nan
    if not math.isfinite(claim):
        return {"mate_claim_cm": None, "mate_claim_error_cm": None, "mate_claim_flagged": None}
    err = true_dist_m - claim
    return {"mate_claim_cm": round(claim * 100, 3), "mate_claim_error_cm": round(err * 100, 3),
            "mate_claim_flagged": bool(abs(err) > CLAIM_TOL_M)}  # fmt: skip


def run_conditions(d, events) -> dict:
    """What the run was honest about: flight's navigation source and timing mode (its own reports), the
    largest error of the Target as built against the a-priori model, and how far flight's prior on the
    Target position (the recorded scenario's `flight.target.p_WT_prior_m`) was from the truth."""
    nav = next((e.data.get("nav_source") for e in events if e.code == "NAV_SOURCE"), None)
    tm = d.timing_meta
    mode = str(tm["mode"][-1]) if tm is not None and len(tm) else None
    tr = d.truth
    geo_cm = prior_cm = None
    if tr is not None and len(tr):
        if "p_T_MP" in tr.fields and np.all(np.isfinite(tr["p_T_MP"][-1])):  # v1.1: the model error is recorded
            geo_cm = round(100 * float(tr["model_geometry_error_m"][-1]), 3)
        target = (scenario_config(d).get("flight") or {}).get("target") or {}
        prior = np.asarray(target.get("p_WT_prior_m", TargetModelConfig().p_WT_prior_m), float)
        prior_cm = round(100 * float(np.linalg.norm(tr["p_WT"][0] - prior)), 3)
    return {"nav_source": nav, "timing_mode": mode, "model_error_geometry_cm": geo_cm, "prior_error_cm": prior_cm}


def mated_time_s(events) -> float | None:
    """[s] when flight entered MATED (the coordinator's transition event), None if it never did."""
    return next((e.t_s for e in events if e.topic == "flight/events" and e.component == "coordinator"
                 and e.code == "MATED"), None)  # fmt: skip


def mp_hold_errors(truth, t_mated_s: float, p_T_MP: np.ndarray, hold_s: float = HOLD_S) -> dict | None:
    """The success measure at the MP (issue 8: "at the end of the approach within 5 cm and 1 cm/s of
    the MP, and holds there for 10 s"): over the truth rows from MATED entry to `hold_s` later, the
    worst position error `pos_m` [m] and speed in T `vel_m_s` [m/s], the position error at MATED
    entry `pos_at_mate_m`, and whether the truth covers the whole hold (`covered`). None if no
    truth row falls in the window. Used by `evaluate` and by `rdv replay report`."""
    pe, ve = mp_errors(truth, p_T_MP)
    t = np.asarray(truth.t_s, float)
    win = (t >= t_mated_s - 1e-9) & (t <= t_mated_s + hold_s + 1e-9)
    if not np.any(win):
        return None
    i0 = int(np.argmax(win))
    return {"pos_m": float(np.max(pe[win])), "vel_m_s": float(np.max(ve[win])), "pos_at_mate_m": float(pe[i0]),
            "covered": bool(t[-1] >= t_mated_s + hold_s - 0.02)}  # fmt: skip


def evaluate(path: str | Path, wall_s: float | None = None, hold_s: float = HOLD_S) -> dict:
    path = str(path)
    d = load_session(path, streams=STREAMS)
    out: dict = {"success": False, "mp_pos_err_cm": None, "mp_vel_err_mm_s": None, "min_clearance_m": None,
                 "collisions": None, "constraint_violations": None, "deadline_misses": None,
                 "realtime_factor": None, "mcap_bytes": Path(path).stat().st_size}  # fmt: skip
    why: list[str] = []
    ev = [e for e in d.events if e.topic == "flight/events"]
    t_mated = mated_time_s(ev)
    complete = any(e.code == "MISSION_COMPLETE" for e in ev)
    tr = d.truth
    sim_s = float(tr.t_s[-1]) if tr is not None and len(tr) else 0.0
    out["sim_time_s"] = round(sim_s, 3)
    out.update(run_conditions(d, ev))
    if wall_s:
        out["realtime_factor"] = round(sim_s / wall_s, 3)
    if tr is None or not len(tr):
        out["why"] = ["no truth in the session"]
        return out
    clr = tr["clearance_m"]
    out["min_clearance_m"] = None if not np.any(np.isfinite(clr)) else round(float(np.nanmin(clr)), 4)
    out["collisions"] = _episodes(tr["collision"])
    v = np.abs(tr["v_WC"])
    F = d.ft_cmd["F_C"] if d.ft_cmd is not None else np.zeros((0, 3))  # NaN rows (absent F_C) never count
    viol = {
        "speed": _episodes(np.any(v > V_MAX_M_S, axis=1)),
        "force": _episodes(np.any(np.abs(F) > np.asarray(F_MAX_C) * (1 + 1e-9), axis=1)) if len(F) else 0,
        "workspace": _episodes(np.nan_to_num(tr["wall_clearance_m"], nan=1.0) < 0.0),
    }
    out["constraint_violations"] = int(sum(viol.values()))
    out["violations"] = viol
    out["max_speed_m_s"] = round(float(np.max(v)), 4)
    misses = {name: int(ts.deadline_misses[-1]) for name, ts in d.timing.items() if len(ts.deadline_misses)}
    out["deadline_misses"] = int(sum(misses.values()))
    out["deadline_misses_by_task"] = misses
    # ground artifacts used, from the flight events
    arts: dict[str, str] = {}
    for e in ev:
        if e.code == "LUT_LOADED":
            arts["lut"] = e.data.get("lut_hash", "")
        elif e.code == "LUT_COLD_START":
            arts.setdefault("lut", "none (cold start, declared)")
        elif e.code == "BOUND_READY":
            src = e.data.get("bound_source", "")
            arts["ucbound"] = e.data.get("ucbound_hash", "") if src == "ground" else f"none ({src}, declared)"
            arts["tube"] = e.data.get("tube_hash", "")
    out["artifacts"] = arts
    missing = [k for k in ("lut", "ucbound", "tube") if not arts.get(k)]
    if missing:
        why.append(f"artifact hashes missing from the log: {missing}")
    if t_mated is None:
        why.append("never MATED")
    else:
        p_T_MP, out["mp_reference"] = true_mating_point(tr)
        m = mp_hold_errors(tr, t_mated, p_T_MP, hold_s)
        out["t_mated_s"] = round(t_mated, 3)
        if m is not None:
            out["mp_pos_err_cm"] = round(m["pos_m"] * 100, 3)
            out["mp_vel_err_mm_s"] = round(m["vel_m_s"] * 1000, 3)
            out["mp_pos_err_at_mate_cm"] = round(m["pos_at_mate_m"] * 100, 3)
            out.update(mate_claim(ev, m["pos_at_mate_m"]))
        if m is None or not m["covered"]:
            why.append(f"truth ends {tr.t_s[-1] - t_mated:.2f} s after MATED: hold of {hold_s} s not covered")
        if out["mp_pos_err_cm"] is None or out["mp_pos_err_cm"] > POS_TOL_M * 100:
            why.append(f"position error {out['mp_pos_err_cm']} cm > {POS_TOL_M * 100} cm")
        if out["mp_vel_err_mm_s"] is None or out["mp_vel_err_mm_s"] > VEL_TOL_M_S * 1000:
            why.append(f"velocity error {out['mp_vel_err_mm_s']} mm/s > {VEL_TOL_M_S * 1000} mm/s")
    if not complete:
        why.append("no MISSION_COMPLETE event")
    if out["collisions"]:
        why.append(f"{out['collisions']} collisions")
    if out["constraint_violations"]:
        why.append(f"constraint violations {viol}")
    refusal = next((e for e in ev if e.code == "MISSION_REFUSED"), None)
    out.update(refused=refusal is not None, refusal_reason=refusal.data.get("reason") if refusal else None,
               refusal_text=refusal.reason if refusal else None)
    if refusal:
        why.append(f"flight refused the mission ({out['refusal_reason']}): {refusal.reason}")
        if out["refusal_reason"] not in REFUSAL_REASONS:
            why.append(f"refusal reason {out['refusal_reason']!r} is not one of {list(REFUSAL_REASONS)}")
    out.update(nav_errors(d.nav, tr))
    out.update(containment(d.tube, tr))
    out["success"] = not why
    out["why"] = why
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m replay.evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("session")
    ap.add_argument("--wall-s", type=float, default=None, help="wall-clock duration of the run [s]")
    ap.add_argument("--json", action="store_true", help="only the JSON line")
    args = ap.parse_args(argv)
    res = evaluate(args.session, args.wall_s)
    if not args.json:
        for k, v in res.items():
            print(f"{k}: {v}")
    print(to_json(res))
    return 0


def to_json(res: dict) -> str:
    """The JSON line of a verdict (what `rdv run`'s summary reads back)."""
    return json.dumps(res, default=lambda x: None if isinstance(x, float) and math.isnan(x) else str(x))


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
