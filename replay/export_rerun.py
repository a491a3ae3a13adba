"""`rdv replay export SESSION.mcap --rerun OUT.rrd`: a rerun recording of a session, on a `sim` timeline.

Entities (all 3D in W, z up):
- `world/target` the Target's true pose; `world/target/geometry/*` its primitives (boxes,
  cylinders from the Target YAML, in T); `world/target/mating_point`.
- `world/chaser` the Chaser's true pose with a body box; `world/chaser_path/{truth,nav}`.
- `world/hazcam` HazCam clouds moved from H into W with the Chaser's *true* pose at the frame
  time (so the cloud lies on the geometry when the plant is right).
- `world/plan` the latest motion plan's path (x_ref_W); `world/mpc/nominal` the nominal MPC
  horizon z, `world/mpc/tube` the tube cross-sections (boxes z_k +- half-width) and
  `world/mpc/x_ref` the current reference.
- `plots/...` estimates against truth as scalars (`.../est`, `.../truth`), errors, clearance.
- `events` the session's events as text logs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from flight.models.tumble import quat_to_matrix
from replay.report import (
    continuous_quats,
    rotation_error_deg,
    target_estimate_rows,
    target_geometry,
)
from replay.session_data import HazCamCloud, SessionData, interp_rows, load_session, nearest_rows

CHASER_HALF_M = 0.16  # [m] half edge of the Astrobee-sized body box drawn for the Chaser
TIMELINE = "sim"
LEVELS = {"INFO": "INFO", "WARNING": "WARN", "ERROR": "ERROR", "FATAL": "CRITICAL"}


def blueprint() -> rrb.Blueprint:
    """Default layout: the 3D scene beside estimate-vs-truth plots, events below."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="world", name="W (true poses)"),
                         rrb.TextLogView(origin="events", name="events"), row_shares=[4, 1]),
            rrb.Vertical(rrb.TimeSeriesView(origin="plots/chaser", name="Chaser: est vs truth"),
                         rrb.TimeSeriesView(origin="plots/target", name="Target: est vs truth"),
                         rrb.TimeSeriesView(origin="plots/errors", name="errors"),
                         rrb.TimeSeriesView(origin="plots/tube", name="tube MPC")),
            column_shares=[3, 2]),
        collapse_panels=False)


def cloud_in_W(cloud: HazCamCloud, p_WC: np.ndarray, q_WC: np.ndarray) -> np.ndarray:
    """HazCam points (M, 3) from H into W: x_W = p_WC + R_WC (p_CH + R_CH x_H)."""
    R_CH = quat_to_matrix(cloud.q_CH) if np.all(np.isfinite(cloud.q_CH)) else np.eye(3)
    p_CH = cloud.p_CH if np.all(np.isfinite(cloud.p_CH)) else np.zeros(3)
    x_C = p_CH + cloud.xyz_H @ R_CH.T
    return p_WC + x_C @ quat_to_matrix(q_WC).T


def _decimate(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices keeping at most `rate_hz` samples per second (always the first and the last)."""
    if rate_hz <= 0 or len(t) < 3:
        return np.arange(len(t))
    bins = np.floor((t - t[0]) * rate_hz).astype(np.int64)
    keep = np.flatnonzero(np.diff(bins, prepend=bins[0] - 1) != 0)
    return np.unique(np.append(keep, len(t) - 1))


def _sim(t_s) -> np.ndarray:
    """Sim times [s] as exact integer-nanosecond durations (floats would land 1 ns early)."""
    return np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64).astype("timedelta64[ns]")


def _scalars(rec, path: str, t: np.ndarray, values: np.ndarray) -> None:
    ok = np.isfinite(values)
    if ok.any():
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=_sim(t[ok]))],
                         columns=rr.Scalars.columns(scalars=values[ok]))


def _set_time(rec, t_s: float) -> None:
    rec.set_time(TIMELINE, duration=_sim(t_s))


def _static_scene(rec, data: SessionData) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    geom = target_geometry(data)
    for prim in geom.primitives:
        q = Rotation.from_matrix(prim.R_TL).as_quat()
        path = f"world/target/geometry/{prim.name}"
        if prim.kind == "box":
            rec.log(path, rr.Boxes3D(half_sizes=[prim.half], centers=[prim.p_T], quaternions=[rr.Quaternion(xyzw=q)],
                                     colors=[(170, 170, 180)], fill_mode="solid"), static=True)
        else:
            rec.log(path, rr.Cylinders3D(lengths=[2 * prim.half[1]], radii=[prim.half[0]], centers=[prim.p_T],
                                         quaternions=[rr.Quaternion(xyzw=q)], colors=[(200, 180, 120)],
                                         fill_mode="solid"), static=True)
    rec.log("world/target/mating_point", rr.Points3D([geom.p_T_MP], radii=0.02, colors=[(255, 140, 0)],
                                                     labels=["MP"]), static=True)
    rec.log("world/chaser/body", rr.Boxes3D(half_sizes=[[CHASER_HALF_M] * 3], colors=[(80, 140, 255)]), static=True)


def _poses(rec, data: SessionData, rate_hz: float) -> None:
    tr = data.truth
    if tr is None:
        return
    idx = _decimate(tr.t_s, rate_hz)
    t = tr.t_s[idx]
    for ent, p, q in (("world/target", "p_WT", "q_WT"), ("world/chaser", "p_WC", "q_WC")):
        P, Q = tr[p][idx], tr[q][idx]
        ok = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(Q), axis=1)
        if ok.any():
            rec.send_columns(ent, indexes=[rr.TimeColumn(TIMELINE, duration=_sim(t[ok]))],
                             columns=rr.Transform3D.columns(translation=P[ok], quaternion=Q[ok]))
    p = tr["p_WC"][np.all(np.isfinite(tr["p_WC"]), axis=1)]
    if len(p) > 1:
        rec.log("world/chaser_path/truth", rr.LineStrips3D([p], colors=[(255, 255, 255)], radii=0.003), static=True)
    if data.nav is not None:
        pn = data.nav["p_WC"][np.all(np.isfinite(data.nav["p_WC"]), axis=1)]
        if len(pn) > 1:
            rec.log("world/chaser_path/nav", rr.LineStrips3D([pn], colors=[(80, 140, 255)], radii=0.002), static=True)


def _hazcam(rec, data: SessionData) -> int:
    tr = data.truth
    if tr is None or not data.hazcam:
        return 0
    n = 0
    for cloud in data.hazcam:
        if not tr.t_s[0] - 0.1 <= cloud.t_s <= tr.t_s[-1] + 0.1:
            continue
        p_WC = interp_rows(np.clip(cloud.t_s, tr.t_s[0], tr.t_s[-1]), tr.t_s, tr["p_WC"])[0]
        q_WC = nearest_rows(cloud.t_s, tr.t_s, tr["q_WC"])[0]
        if not (np.all(np.isfinite(p_WC)) and np.all(np.isfinite(q_WC))):
            continue
        _set_time(rec, cloud.t_s)
        rec.log("world/hazcam", rr.Points3D(cloud_in_W(cloud, p_WC, q_WC), radii=0.004, colors=[(0, 220, 120)]))
        n += 1
    return n


def _plans_and_tube(rec, data: SessionData) -> None:
    for plan in data.plans:
        p = plan.x_ref_W[:, :3]
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) < 2:
            continue
        _set_time(rec, plan.t_pub_s)
        rec.log("world/plan", rr.LineStrips3D([p], colors=[(255, 200, 0)], radii=0.004,
                                              labels=[f"plan {plan.plan_id}"]))
    tb = data.tube
    if tb is None:
        return
    for i, t in enumerate(tb.t_s):
        _set_time(rec, t)
        zh = data.tube_horizons[i] if i < len(data.tube_horizons) else np.zeros((0, 6))
        zh = zh[np.all(np.isfinite(zh), axis=1)]
        if len(zh) >= 2:
            rec.log("world/mpc/nominal", rr.LineStrips3D([zh[:, :3]], colors=[(0, 200, 0)], radii=0.003))
        else:
            rec.log("world/mpc/nominal", rr.Clear(recursive=False))
        hw = tb["tube_halfwidth"][i, :3]
        if len(zh) and np.all(np.isfinite(hw)):
            rec.log("world/mpc/tube", rr.Boxes3D(centers=zh[:, :3], half_sizes=np.tile(hw, (len(zh), 1)),
                                                 colors=[(0, 200, 0, 60)]))
        else:
            rec.log("world/mpc/tube", rr.Clear(recursive=False))
        xr = tb["x_ref_W"][i, :3]
        if np.all(np.isfinite(xr)):
            rec.log("world/mpc/x_ref", rr.Points3D([xr], radii=0.01, colors=[(255, 255, 255)]))


def _plots(rec, data: SessionData, rate_hz: float) -> None:
    tr = data.truth
    if tr is not None:
        idx = _decimate(tr.t_s, rate_hz)
        t = tr.t_s[idx]
        for key, scale, comps in (("p_WC", 1.0, "xyz"), ("v_WC", 1.0, "xyz"), ("w_T", np.degrees(1.0), "xyz")):
            who = "chaser" if key.endswith("C") else "target"
            for j, c in enumerate(comps):
                _scalars(rec, f"plots/{who}/{key}/{c}/truth", t, tr[key][idx, j] * scale)
        q_t = continuous_quats(tr["q_WT"])
        for j, c in enumerate("xyzw"):
            _scalars(rec, f"plots/target/q_WT/{c}/truth", t, q_t[idx, j])
        _scalars(rec, "plots/truth/clearance_m", t, tr["clearance_m"][idx])
    if data.nav is not None:
        nav = data.nav
        idx = _decimate(nav.t_s, rate_hz)
        for key in ("p_WC", "v_WC"):
            for j, c in enumerate("xyz"):
                _scalars(rec, f"plots/chaser/{key}/{c}/est", nav.t_s[idx], nav[key][idx, j])
        if tr is not None:
            err = rotation_error_deg(nearest_rows(nav.t_s[idx], tr.t_s, tr["q_WC"]), nav["q_WC"][idx])
            _scalars(rec, "plots/errors/chaser_attitude_deg", nav.t_s[idx], err)
            dp = np.linalg.norm(nav["p_WC"][idx] - interp_rows(nav.t_s[idx], tr.t_s, tr["p_WC"]), axis=1)
            _scalars(rec, "plots/errors/chaser_position_m", nav.t_s[idx], dp)
    if data.target_estimate is not None:
        t_e, q_e, w_e = target_estimate_rows(data)
        if tr is not None:
            q_e = continuous_quats(q_e, nearest_rows(t_e, tr.t_s, continuous_quats(tr["q_WT"])))
            _scalars(rec, "plots/errors/target_attitude_deg", t_e,
                     rotation_error_deg(nearest_rows(t_e, tr.t_s, tr["q_WT"]), q_e))
        for j, c in enumerate("xyzw"):
            _scalars(rec, f"plots/target/q_WT/{c}/est", t_e, q_e[:, j])
        for j, c in enumerate("xyz"):
            _scalars(rec, f"plots/target/w_T/{c}/est", t_e, np.degrees(w_e[:, j]))
    if data.tube is not None:
        tb = data.tube
        dev = np.abs(tb["x_W"] - tb["z_W"]) / tb["tube_halfwidth"]
        _scalars(rec, "plots/tube/max_deviation_over_halfwidth", tb.t_s, np.max(dev, axis=1))
        for j, c in enumerate("xyz"):
            _scalars(rec, f"plots/tube/u_W/{c}", tb.t_s, tb["u_W"][:, j])


def _events(rec, data: SessionData) -> None:
    for e in data.events:
        _set_time(rec, e.t_s)
        rec.log("events", rr.TextLog(f"[{e.topic}] {e.component} {e.code}: {e.reason}",
                                     level=LEVELS.get(e.severity, "INFO")))


def export(session: str | Path, out: str | Path, rate_hz: float = 20.0, hazcam_stride: int = 5,
           hazcam_max_points: int = 5000) -> dict:
    """Write the rerun recording; returns counts of what was logged."""
    data = load_session(session, hazcam=True, hazcam_stride=hazcam_stride, hazcam_max_points=hazcam_max_points)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("rdv_replay", recording_id=Path(session).stem)
    rec.set_log_time_enabled(False)  # only the sim timeline: the export is the same whenever it runs
    rec.set_log_tick_enabled(False)
    rec.save(str(out), default_blueprint=blueprint())
    try:
        _static_scene(rec, data)
        _poses(rec, data, rate_hz)
        clouds = _hazcam(rec, data)
        _plans_and_tube(rec, data)
        _plots(rec, data, rate_hz)
        _events(rec, data)
        rec.flush()
    finally:
        rec.disconnect()
    return {"out": str(out), "complete_file": data.complete, "hazcam_frames": clouds, "plans": len(data.plans),
            "tube_steps": 0 if data.tube is None else len(data.tube), "events": len(data.events),
            "bytes": out.stat().st_size if out.exists() else 0}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="rdv replay export", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("session", help="MCAP session file (a cut file is salvaged)")
    parser.add_argument("--rerun", required=True, metavar="OUT.rrd", help="rerun recording to write")
    parser.add_argument("--rate-hz", type=float, default=20.0, help="max rate of poses and scalars (0 = all)")
    parser.add_argument("--hazcam-stride", type=int, default=5,
                        help="keep every N-th HazCam frame (default 5: 1 Hz of the 5 Hz camera)")
    parser.add_argument("--hazcam-max-points", type=int, default=5000, help="points kept per HazCam frame")
    args = parser.parse_args(argv)
    if not Path(args.session).is_file():
        parser.error(f"session file not found: {args.session}")
    if args.hazcam_stride < 1:
        parser.error("--hazcam-stride must be >= 1")
    counts = export(args.session, args.rerun, args.rate_hz, args.hazcam_stride, args.hazcam_max_points)
    print(f"rdv replay export: {counts}")
    return 0
