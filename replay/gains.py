"""`rdv replay gains SESSION.mcap [--R 30 5 2] [--json]`: what other ancillary gains would have done.

The tube MPC applies u = v + K (x_nav - z) with the nominal (z, v) recorded at every control step. In
the Mayne formulation used here z_0 sits on the reference wherever S reaches, so (z, v) do not depend
on where the Chaser is, and the approach can be re-simulated with another K on the recorded data:

    x+ = A x + B (v + K (x + n - z)) + w,    n = x_nav - x_true,    w = x_true+ - (A x_true + B u)

with the recorded navigation error n and the plant disturbance w implied by the record (thruster
noise, allocation, what the double integrator leaves out). At the recorded gain it reproduces the
record to the disturbance model's accuracy (the check printed as `recorded`). What it leaves out:
a different path changes the HazCam's views and so the Target estimate, hence the reference; the
first-order effect, the ancillary law against the same reference, is what it measures.

Outputs per R level (on all three axes) over the 5 Hz approach-and-hold block: K_p, K_v, the
median / p90 / max of |x_true - z_0| [cm] (the tracking error against truth), its median in the
last 10 s (the hold) with the largest velocity error there [mm/s], and the largest |u| per axis [N].
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from flight.control.config import TubeConfig, TubeMpcConfig
from flight.control.tube import double_integrator, lqr_gain
from interfaces.config import ConfigError, build
from replay.session_data import SessionData, interp_rows, load_session, scenario_config

HOLD_S = 10.0  # [s] the success measure's hold


@dataclass(frozen=True)
class GainReplay:
    """One gain's re-simulation: tracking error |x_true - z_0| [cm] statistics and the input it takes."""

    R: float
    K_p_N_m: float
    K_v_N_s_m: float
    err_median_cm: float
    err_p90_cm: float
    err_max_cm: float
    hold_median_cm: float
    hold_vel_max_mm_s: float  # max |v_true - v_z0| over the hold (the success measure's velocity, against z)
    u_max_N: float


def control_block(t_s: np.ndarray, dt_s: float, tol_s: float = 0.02) -> slice:
    """The longest run of consecutive rows spaced dt_s apart (the approach at the control rate)."""
    ok = np.abs(np.diff(t_s) - dt_s) < tol_s
    best, start, best_range = 0, None, (0, 0)
    for i, good in enumerate(np.r_[ok, False]):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start > best:
                best, best_range = i - start, (start, i + 1)
            start = None
    return slice(*best_range)


def resimulate(t_s, z_W, v_W, u_W, x_true_W, x_nav_W, R_levels, cfg: TubeConfig) -> list[GainReplay]:
    """Re-run the ancillary law at each R level on one recorded block (rows at cfg.dt_s spacing).
    Arrays: z_W, x_true_W, x_nav_W (n, 6) [m, m/s]; v_W, u_W (n, 3) [N]; t_s (n,) [s]."""
    A, B = double_integrator(cfg.dt_s, cfg.mass_kg)
    Q = np.diag(cfg.Q_diag)
    n_err = x_nav_W - x_true_W
    w = x_true_W[1:] - (x_true_W[:-1] @ A.T + u_W[:-1] @ B.T)
    hold = t_s[1:] >= t_s[-1] - HOLD_S
    out = []
    for R in R_levels:
        K, _ = lqr_gain(A, B, Q, float(R) * np.eye(3))
        x = x_true_W[0].copy()
        err, verr, u_max = np.empty(len(t_s) - 1), np.empty(len(t_s) - 1), 0.0
        for k in range(len(t_s) - 1):
            u = v_W[k] + K @ (x + n_err[k] - z_W[k])
            u_max = max(u_max, float(np.abs(u).max()))
            x = A @ x + B @ u + w[k]
            err[k] = np.linalg.norm(x[:3] - z_W[k + 1, :3])
            verr[k] = np.linalg.norm(x[3:] - z_W[k + 1, 3:])
        err *= 100.0
        out.append(GainReplay(float(R), float(-K[0, 0]), float(-K[0, 3]), float(np.median(err)),
                              float(np.percentile(err, 90)), float(err.max()), float(np.median(err[hold])),
                              float(verr[hold].max() * 1000.0), u_max))
    return out


def session_block(data: SessionData, dt_s: float):
    """(t_s, z_W, v_W, u_W, x_true_W, x_nav_W) on the tube rows of the approach block; None if absent."""
    tb, tr, nv = data.tube, data.truth, data.nav
    if tb is None or tr is None or nv is None or len(tb.t_s) < 3:
        return None
    s = control_block(np.asarray(tb.t_s, float), dt_s)
    t = np.asarray(tb.t_s, float)[s]
    if len(t) < 3:
        return None
    x_true = interp_rows(t, tr.t_s, np.c_[tr["p_WC"], tr["v_WC"]])
    x_nav = interp_rows(t, nv.t_s, np.c_[nv["p_WC"], nv["v_WC"]])
    rows = (t, tb["z_W"][s], tb["v_W"][s], tb["u_W"][s], x_true, x_nav)
    keep = np.all([np.all(np.isfinite(np.asarray(a, float).reshape(len(t), -1)), axis=1) for a in rows[1:]], axis=0)
    first_bad = np.flatnonzero(~keep)
    end = int(first_bad[0]) if first_bad.size else len(t)
    return None if end < 3 else tuple(np.asarray(a, float)[:end] for a in rows)


def recorded_R(data: SessionData, cfg: TubeConfig) -> float:
    """The ancillary R the run used: its BOUND_READY event's, else the scenario's R_diag."""
    for e in data.events:
        if e.code == "BOUND_READY" and e.data.get("R_diag"):
            return float(e.data["R_diag"].split(",")[0])
    return float(cfg.R_diag[0])


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="rdv replay gains", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("session", help="MCAP session file")
    parser.add_argument("--R", type=float, nargs="+", default=[30.0, 10.0, 5.0, 2.0], metavar="R",
                        help="LQR input weights [1/N^2] to compare (the recorded one is added)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args(argv)
    if not Path(args.session).is_file():
        parser.error(f"session file not found: {args.session}")
    if any(not r > 0 for r in args.R):
        parser.error(f"--R levels must be > 0, got {args.R}")
    data = load_session(args.session, streams=["truth", "nav", "tube", "events"])
    try:
        cfg = build(TubeMpcConfig, scenario_config(data).get("flight", {}).get("mpc", {}), "flight.mpc").tube
    except ConfigError as e:
        parser.error(f"session config: {e}")
    block = session_block(data, cfg.dt_s)
    if block is None:
        print(f"rdv replay gains: no tube rows at {cfg.dt_s} s with truth and navigation in {args.session}")
        return 1
    r_rec = recorded_R(data, cfg)
    levels = [r_rec] + [r for r in args.R if r != r_rec]
    results = resimulate(*block, levels, cfg)
    t, z = block[0], block[1]
    rec = np.linalg.norm(block[4][1:, :3] - z[1:, :3], axis=1) * 100.0
    print(f"rdv replay gains: {len(t)} control steps, {t[0]:.1f}-{t[-1]:.1f} s; recorded R {r_rec:g}: "
          f"|x_true - z_0| median {np.median(rec):.2f} cm, max {rec.max():.2f}")
    for g in results:
        tag = " (recorded gain, re-simulated)" if g.R == r_rec else ""
        print(f"  R {g.R:6.2f}  K_p {g.K_p_N_m:.3f} N/m  K_v {g.K_v_N_s_m:.3f} N s/m  |x_true - z_0| median "
              f"{g.err_median_cm:.2f} cm, p90 {g.err_p90_cm:.2f}, max {g.err_max_cm:.2f}, "
              f"hold {g.hold_median_cm:.2f} cm and at most {g.hold_vel_max_mm_s:.1f} mm/s; "
              f"max |u| {g.u_max_N:.3f} N{tag}")
    if args.json:
        print(json.dumps({"recorded_R": r_rec, "recorded_err_median_cm": float(np.median(rec)),
                          "levels": [asdict(g) for g in results]}))
    return 0
