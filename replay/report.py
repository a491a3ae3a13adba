"""`rdv replay report SESSION.mcap [--out DIR]`: PNG plots of a recorded session and an index.md.

Figures (paper numbering), each skipped with a note when its data is absent:
- `fig10_estimates.png`: Chaser position, velocity and attitude error; Target attitude and
  angular velocity; estimates solid, truth dashed; the principal-axes "snap" marked.
- `fig08_polhode.png`: the Target angular velocity measured in G and rotated into P with the
  estimated R_GP (3D and the three plane projections, with the fitted central conics).
- `fig11_plan.png`: the motion plan in W: position and velocity vs time, 3D path with the Target.
- `fig13_tube.png`: tube MPC tracking: state, nominal z and reference, tube half-widths as
  bands; inputs with the tightened bounds.
- `timing.png`: per task the median / 95th percentile / max charged time against the budget and
  response time against the deadline, and misses, skipped releases and degraded runs over time.
`index.md` lists the figures, the headline numbers (MP error against truth by the success
measure of `replay.evaluate`, minimum clearance, deadline misses, events) and a timing table
per task (releases, runs, charged and response median / p95 / max against budget and deadline,
misses, skips, degraded runs and entries into the degraded mode, overruns).

A figure whose stream is recorded but lacks the data it states (the tube half-width of
`fig13_tube.png`: its containment count would read 0/0) says so in its title, in the headline
and under "Lacking data" in index.md, and the command exits 1 (the report is still written).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from flight.estimation.polhode import KLEIN, principal_axes  # noqa: E402
from flight.models.tumble import propagate, quat_to_matrix  # noqa: E402
from flight.planning.geometry import DEFAULT_GEOMETRY, TargetGeometry, load_geometry  # noqa: E402
from replay import evaluate  # noqa: E402
from replay.session_data import (  # noqa: E402
    SessionData,
    interp_rows,
    load_session,
    nearest_rows,
    scenario_config,
)

# The plant's default Target inertia (paper Eq. 8), used when the session's config names none.
ENVISAT_J_T = ((17023.3, 397.1, -2171.4), (397.1, 124825.7, 344.2), (-2171.4, 344.2, 129112.2))  # [kg m^2]
MP_TOL_M = 0.05  # [m] issue 8 success: within 5 cm of the MP ...
MP_TOL_M_S = 0.01  # [m/s] ... and 1 cm/s (in the Target's rotating frame)
AXES = "xyz"
COLORS = ("tab:red", "tab:green", "tab:blue", "tab:purple")
DPI = 110
FIGURES = {
    "fig10_estimates.png": "Estimates vs truth (paper Fig. 10)",
    "fig08_polhode.png": "Polhode before and after alignment (paper Fig. 8)",
    "fig11_plan.png": "Motion plan in W (paper Fig. 11)",
    "fig13_tube.png": "Tube MPC tracking (paper Fig. 13)",
    "timing.png": "Timing budgets per task",
}


@dataclass
class Report:
    out_dir: Path
    figures: dict[str, str] = field(default_factory=dict)   # written file -> caption
    skipped: dict[str, str] = field(default_factory=dict)   # file -> why not
    headline: dict[str, object] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    timing: list[dict[str, object]] = field(default_factory=list)  # one row per task (`timing_rows`)
    lacking: dict[str, str] = field(default_factory=dict)  # file -> the data it lacks (drawn or not)


# ----------------------------------------------------------------------------- helpers


def target_inertia(data: SessionData) -> np.ndarray:
    J = scenario_config(data).get("plant", {}).get("target", {}).get("inertia_T_kgm2")
    return np.asarray(J if J is not None else ENVISAT_J_T, dtype=float).reshape(3, 3)


def target_geometry(data: SessionData) -> TargetGeometry:
    name = scenario_config(data).get("plant", {}).get("target_file")
    path = DEFAULT_GEOMETRY.parent / name if name else DEFAULT_GEOMETRY
    return load_geometry(path if path.is_file() else DEFAULT_GEOMETRY)


def continuous_quats(q: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """Quaternion rows with signs chosen for continuity (or to agree with `ref` row by row)."""
    q = np.array(q, dtype=float)
    if ref is not None:
        flip = np.einsum("ij,ij->i", q, ref) < 0
        q[flip] *= -1
        return q
    for i in range(1, len(q)):
        if np.all(np.isfinite(q[i])) and np.all(np.isfinite(q[i - 1])) and q[i] @ q[i - 1] < 0:
            q[i] *= -1
    return q


def rotation_error_deg(q_true: np.ndarray, q_est: np.ndarray) -> np.ndarray:
    """Angle of R_true^T R_est per row [deg]; NaN where either is invalid."""
    ok = np.all(np.isfinite(q_true), axis=1) & np.all(np.isfinite(q_est), axis=1)
    out = np.full(len(q_true), np.nan)
    if ok.any():
        rel = Rotation.from_quat(q_true[ok]).inv() * Rotation.from_quat(q_est[ok])
        out[ok] = np.degrees(rel.magnitude())
    return out


X_TURN = np.diag([1.0, -1.0, -1.0])  # the 180 deg turn about T x: it keeps the mating point (on T x)


def target_errors_deg(q_true, w_true, q_est, w_est) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target attitude [deg] and rate [deg/s] errors per row, each taken modulo the 180 deg turn about
    T x (estimate q_true F, F w_true: a relabelling the estimator may make, as the geometry hardly
    tells it apart and the mating point does not move), and the raw attitude error [deg]."""
    raw = rotation_error_deg(q_true, q_est)
    F = Rotation.from_matrix(X_TURN)
    ok = np.all(np.isfinite(q_true), axis=1)
    q_turned = np.full_like(np.asarray(q_true, float), np.nan)
    if ok.any():
        q_turned[ok] = (Rotation.from_quat(q_true[ok]) * F).as_quat()
    turned = rotation_error_deg(q_turned, q_est)
    use = np.nan_to_num(turned, nan=np.inf) < np.nan_to_num(raw, nan=np.inf)
    att = np.where(use, turned, raw)
    w_ref = np.where(use[:, None], w_true @ X_TURN, w_true)
    return att, np.degrees(np.linalg.norm(w_est - w_ref, axis=1)), raw


def mp_state(q_WT: np.ndarray, w_T: np.ndarray, p_WT: np.ndarray, v_WT: np.ndarray, p_T_MP: np.ndarray):
    """Mating point position and velocity in W [m, m/s] from the Target state rows."""
    R = quat_to_matrix(q_WT)
    r_W = R @ p_T_MP
    w_W = np.einsum("...ij,...j->...i", R, w_T)
    return p_WT + r_W, v_WT + np.cross(w_W, r_W)


def mp_errors(data: SessionData, p_T_MP: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t [s], position error [m], velocity error seen in T [m/s]) of the Chaser w.r.t. the MP, from truth
    (`replay.evaluate.mp_errors`, the success measure's own definition)."""
    e_p, e_v = evaluate.mp_errors(data.truth, p_T_MP)
    return data.truth.t_s, e_p, e_v


def mp_error(data: SessionData, t_s: float, p_T_MP: np.ndarray) -> tuple[float, float, float]:
    """(t used [s], position error [m], velocity error seen in T [m/s]) at the truth sample nearest t_s."""
    t, e_p, e_v = mp_errors(data, p_T_MP)
    i = int(np.argmin(np.abs(t - t_s)))
    return float(t[i]), float(e_p[i]), float(e_v[i])


def final_hold_s(t: np.ndarray, ok: np.ndarray) -> float:
    """Length [s] of the last run of `ok` samples that reaches the end of the series (0 if the last is not ok)."""
    if not len(ok) or not ok[-1]:
        return 0.0
    bad = np.flatnonzero(~ok)
    start = t[bad[-1] + 1] if len(bad) else t[0]
    return float(t[-1] - start)


def snap_time(data: SessionData) -> float | None:
    est = data.target_estimate
    if est is None or not np.any(est["axes_found"]):
        return None
    return float(est.t_s[np.argmax(est["axes_found"])])


def target_estimate_rows(data: SessionData):
    """(t, q, w, frame) of the Target estimate: q_WT / w_T once valid, else q_WG / w_G (frame G)."""
    est = data.target_estimate
    q = np.where(np.all(np.isfinite(est["q_WT"]), axis=1, keepdims=True), est["q_WT"], est["q_WG"])
    w = np.where(np.all(np.isfinite(est["w_T"]), axis=1, keepdims=True), est["w_T"], est["w_G"])
    return est.t_s, q, w


def _mark_snap(ax, t_snap: float | None, label: bool = False) -> None:
    if t_snap is not None:
        ax.axvline(t_snap, color="k", lw=0.8, ls=":")
        if label:
            ax.annotate("principal axes found\n(snap)", (t_snap, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(4, -4), textcoords="offset points", va="top", fontsize=7)


def phase_changes(data: SessionData) -> list[tuple[float, str]]:
    """(t [s], new state) at each mission state change of flight/status."""
    st = data.status
    if st is None:
        return []
    names = [str(n).removeprefix("MISSION_") for n in st["state_name"]]
    return [(float(st.t_s[i]), names[i]) for i in range(len(names)) if i == 0 or names[i] != names[i - 1]]


def _mark_phases(ax, phases, label: bool = False) -> None:
    for t, name in phases:
        ax.axvline(t, color="0.6", lw=0.6, ls="-", alpha=0.6, zorder=0)
        if label:
            ax.annotate(name.lower(), (t, 0.0), xycoords=("data", "axes fraction"), xytext=(2, 2),
                        textcoords="offset points", rotation=90, fontsize=6, color="0.4", va="bottom")


def _save(fig, rep: Report, name: str) -> None:
    fig.savefig(rep.out_dir / name, dpi=DPI)
    plt.close(fig)
    rep.figures[name] = FIGURES[name]


def _xyz_lines(ax, t, a, scale=1.0, ls="-", label_prefix="", lw=1.0, alpha=1.0):
    for j in range(a.shape[1]):
        lab = f"{label_prefix}{AXES[j] if a.shape[1] == 3 else 'xyzw'[j]}" if label_prefix is not None else None
        ax.plot(t, a[:, j] * scale, ls=ls, color=COLORS[j], lw=lw, alpha=alpha, label=lab)


# ----------------------------------------------------------------------------- figures


def fig_estimates(data: SessionData, rep: Report) -> None:
    name = "fig10_estimates.png"
    if data.truth is None or (data.nav is None and data.target_estimate is None):
        rep.skipped[name] = "needs plant/truth and flight/nav or flight/target_estimate"
        return
    tr = data.truth
    t_snap = snap_time(data)
    fig, axs = plt.subplots(3, 2, figsize=(12, 9), sharex=True)
    fig.suptitle("Estimates (solid) vs truth (dashed)" + ("" if t_snap is None else f"; snap at {t_snap:.1f} s"))
    if data.nav is not None:
        nav = data.nav
        for ax, key, unit, title in ((axs[0, 0], "p_WC", "m", "Chaser position p_WC in W"),
                                     (axs[1, 0], "v_WC", "m/s", "Chaser velocity v_WC in W")):
            _xyz_lines(ax, nav.t_s, nav[key], label_prefix="est ")
            _xyz_lines(ax, tr.t_s, tr[key], ls="--", label_prefix=None, lw=0.9)
            ax.plot([], [], "k--", lw=0.9, label="truth")
            ax.set_ylabel(f"[{unit}]")
            ax.set_title(title, fontsize=9)
            ax.legend(fontsize=7, ncol=3, loc="best")
        q_true = nearest_rows(nav.t_s, tr.t_s, tr["q_WC"])
        rel = np.full((len(nav), 3), np.nan)
        ok = np.all(np.isfinite(q_true), 1) & np.all(np.isfinite(nav["q_WC"]), 1)
        if ok.any():
            err = Rotation.from_quat(q_true[ok]).inv() * Rotation.from_quat(nav["q_WC"][ok])
            rel[ok] = np.degrees(err.as_rotvec())
        _xyz_lines(axs[2, 0], nav.t_s, rel, label_prefix="Log(R^T R_est) ")
        axs[2, 0].plot(nav.t_s, np.linalg.norm(rel, axis=1), color="k", lw=0.8, label="angle")
        axs[2, 0].set_ylabel("[deg]")
        axs[2, 0].set_title("Chaser attitude error (C frame)", fontsize=9)
        axs[2, 0].legend(fontsize=7, ncol=2)
    else:
        for ax in axs[:, 0]:
            ax.text(0.5, 0.5, "no flight/nav", ha="center", transform=ax.transAxes)
    if data.target_estimate is not None:
        t_e, q_e, w_e = target_estimate_rows(data)
        q_t = continuous_quats(tr["q_WT"])
        q_e = continuous_quats(q_e, nearest_rows(t_e, tr.t_s, q_t))
        ax = axs[0, 1]
        _xyz_lines(ax, t_e, q_e, label_prefix="est q_")
        _xyz_lines(ax, tr.t_s, q_t, ls="--", label_prefix=None, lw=0.9)
        ax.plot([], [], "k--", lw=0.9, label="truth")
        ax.set_ylabel("[1]")
        ax.set_title("Target attitude q_WT (scalar last; q_WG before the snap)", fontsize=9)
        ax.legend(fontsize=7, ncol=4)
        _mark_snap(ax, t_snap, label=True)
        ax = axs[1, 1]
        _xyz_lines(ax, t_e, w_e, scale=180 / np.pi, label_prefix="est w_")
        _xyz_lines(ax, tr.t_s, tr["w_T"], scale=180 / np.pi, ls="--", label_prefix=None, lw=0.9)
        ax.plot([], [], "k--", lw=0.9, label="truth")
        ax.set_ylabel("[deg/s]")
        ax.set_title("Target angular velocity w_T in T (w_G before the snap)", fontsize=9)
        ax.legend(fontsize=7, ncol=3)
        _mark_snap(ax, t_snap)
        ax = axs[2, 1]
        att, werr, raw = target_errors_deg(nearest_rows(t_e, tr.t_s, tr["q_WT"]), interp_rows(t_e, tr.t_s, tr["w_T"]),
                                           q_e, w_e)  # fmt: skip
        ax.semilogy(t_e, np.maximum(raw, 1e-3), color="0.6", lw=0.7, label="attitude error, raw [deg]")
        ax.semilogy(t_e, np.maximum(att, 1e-3), color="tab:orange", label="attitude error [deg]")
        ax.semilogy(t_e, np.maximum(werr, 1e-4), color="tab:cyan", label="rate error [deg/s]")
        ax.set_title("Target estimate error vs truth (modulo the 180 deg turn about T x)", fontsize=9)
        ax.set_ylabel("[deg], [deg/s]")
        ax.legend(fontsize=7)
        _mark_snap(ax, t_snap)
    else:
        for ax in axs[:, 1]:
            ax.text(0.5, 0.5, "no flight/target_estimate", ha="center", transform=ax.transAxes)
    phases = phase_changes(data)
    for ax in axs[2]:
        ax.set_xlabel("sim time [s]")
    for ax in axs.ravel():
        ax.grid(alpha=0.3)
        _mark_phases(ax, phases, label=ax is axs[2, 1])
    if phases:
        fig.text(0.005, 0.005, "grey lines: mission state changes (flight/status)", fontsize=7, color="0.4")
    fig.tight_layout()
    _save(fig, rep, name)


def _fit_central_conic(x: np.ndarray, y: np.ndarray) -> tuple[float, float] | None:
    """a, b of a x^2 + b y^2 = 1 (a central conic) by least squares."""
    A = np.stack([x * x, y * y], axis=1)
    if len(A) < 3:
        return None
    coef, *_ = np.linalg.lstsq(A, np.ones(len(A)), rcond=None)
    return float(coef[0]), float(coef[1])


@dataclass
class Polhode:
    t_s: np.ndarray
    w_G: np.ndarray              # (N, 3) [rad/s] measured, in G
    w_P: np.ndarray              # (N, 3) [rad/s] the same rotated into the estimated P
    truth_P: np.ndarray | None   # (N, 3) [rad/s] true w_T in the true P (sign member matching w_P)
    source: str                  # where R_GP came from
    R_GP: np.ndarray             # estimated principal axes (columns) in G
    R_GP_true: np.ndarray | None = None   # true principal axes in G (via truth and the G estimate)
    axes_err_deg: float = float("nan")    # angle between them, modulo the 180 deg axis symmetry


def true_axes_in_G(data: SessionData, R_GP: np.ndarray, J_T: np.ndarray) -> tuple[np.ndarray | None, float]:
    """True principal axes in G, R_GT R_TP with R_GT = mean of R_WG_est^T R_WT_true, and the axes error."""
    est, tr = data.target_estimate, data.truth
    if tr is None:
        return None, float("nan")
    ok = np.all(np.isfinite(est["q_WG"]), axis=1)
    if ok.sum() < 3:
        return None, float("nan")
    q_true = nearest_rows(est.t_s[ok], tr.t_s, tr["q_WT"])
    good = np.all(np.isfinite(q_true), axis=1)
    if good.sum() < 3:
        return None, float("nan")
    R_GT = (Rotation.from_quat(est["q_WG"][ok][good]).inv() * Rotation.from_quat(q_true[good])).mean().as_matrix()
    _, V = np.linalg.eigh(J_T)
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    cands = [R_GT @ V @ K for K in KLEIN]
    errs = [np.degrees(Rotation.from_matrix(R_GP.T @ c).magnitude()) for c in cands]
    i = int(np.argmin(errs))
    return cands[i], float(errs[i])


def aligned_polhode(data: SessionData) -> tuple[Polhode | None, str]:
    """The polhode before and after alignment (paper Fig. 8), or None and why not."""
    est = data.target_estimate
    if est is None:
        return None, "needs flight/target_estimate"
    ok = np.all(np.isfinite(est["w_G"]), axis=1)
    t, w_G = est.t_s[ok], est["w_G"][ok]
    if len(w_G) < 10:
        return None, f"only {len(w_G)} angular velocity samples in G"
    q_gp = est["q_GP"][np.all(np.isfinite(est["q_GP"]), axis=1)]
    J_T = target_inertia(data)
    if len(q_gp):
        R_GP = Rotation.from_quat(q_gp[-1]).as_matrix()
        source = "R_GP from the flight estimate (q_GP)"
    else:
        res = principal_axes(t, w_G, J_T)
        if not res.ok:
            return None, f"no q_GP in the session and the polhode fit failed: {res.reason}"
        R_GP = res.R_GP
        source = "R_GP recomputed here (flight.estimation.polhode)"
    w_P = w_G @ R_GP
    truth_P = None
    if data.truth is not None:
        _, V = np.linalg.eigh(J_T)
        if np.linalg.det(V) < 0:
            V[:, 2] = -V[:, 2]
        wt = interp_rows(t, data.truth.t_s, data.truth["w_T"])
        good = np.all(np.isfinite(wt), axis=1)
        if good.sum() >= 3:
            # the principal frame is defined up to 180 deg turns: pick the one matching the estimate
            cands = [wt @ V @ K for K in KLEIN]
            errs = [np.nanmean(np.linalg.norm(c[good] - w_P[good], axis=1)) for c in cands]
            truth_P = cands[int(np.argmin(errs))]
    R_GP_true, err = true_axes_in_G(data, R_GP, J_T)
    return Polhode(t, w_G, w_P, truth_P, source, R_GP, R_GP_true, err), ""


def conic_kind(x: np.ndarray, y: np.ndarray) -> tuple[str, tuple[float, float] | None]:
    conic = _fit_central_conic(x, y)
    if conic is None:
        return "none", None
    a, b = conic
    return ("ellipse" if a > 0 and b > 0 else ("hyperbola" if a * b < 0 else "none")), conic


def fig_polhode(data: SessionData, rep: Report) -> None:
    name = "fig08_polhode.png"
    ph, why = aligned_polhode(data)
    if ph is None:
        rep.skipped[name] = why
        return
    w_G, w_P, truth_P, source = ph.w_G, ph.w_P, ph.truth_P, ph.source
    k = 180 / np.pi
    fig = plt.figure(figsize=(12, 9))
    err = "" if not np.isfinite(ph.axes_err_deg) else f"; principal axes error {ph.axes_err_deg:.2f} deg"
    fig.suptitle(f"Target polhode (deg/s): measured in G, aligned to P; {source}{err}", fontsize=10)
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    ax.plot(*(w_G * k).T, ".-", color="tab:blue", ms=3, lw=0.6, label="measured w_G (G)")
    ax.plot(*(w_P * k).T, ".-", color="tab:red", ms=3, lw=0.6, label="aligned R_PG w_G (P)")
    if truth_P is not None:
        ax.plot(*(truth_P * k).T, "-", color="tab:orange", lw=1.2, label="truth in true P")
    # principal axes in G: estimated (thin, long) and true (bold, short), as the paper's Fig. 8(C)
    scale = 1.2 * np.max(np.abs(w_G * k))
    for R, lw, f, lab in ((ph.R_GP, 0.8, 1.0, "estimated P axes in G"), (ph.R_GP_true, 2.5, 0.6, "true P axes in G")):
        if R is None:
            continue
        for c in range(3):
            ax.plot(*np.stack([np.zeros(3), R[:, c] * scale * f]).T, color=COLORS[c], lw=lw,
                    label=lab if c == 0 else None)
    ax.set_xlabel("x [deg/s]")
    ax.set_ylabel("y [deg/s]")
    ax.set_zlabel("z [deg/s]")
    ax.legend(fontsize=7)
    for n, (i, j) in enumerate(((0, 1), (1, 2), (0, 2))):
        ax = fig.add_subplot(2, 2, n + 2)
        ax.plot(w_P[:, i] * k, w_P[:, j] * k, "o", color="tab:red", ms=3, label="aligned polhode (P)")
        if truth_P is not None:
            ax.plot(truth_P[:, i] * k, truth_P[:, j] * k, "-", color="tab:orange", lw=1.2, zorder=3,
                    label="truth (true P)")
        kind, conic = conic_kind(w_P[:, i] * k, w_P[:, j] * k)
        if conic is not None:
            a, b = conic
            lim = 1.3 * max(np.max(np.abs(w_P[:, [i, j]] * k)), 1e-6)
            gx, gy = np.meshgrid(np.linspace(-lim, lim, 300), np.linspace(-lim, lim, 300))
            ax.contour(gx, gy, a * gx**2 + b * gy**2, levels=[1.0], colors="k", linewidths=0.8, linestyles="--")
            ax.plot([], [], "k--", lw=0.8, label=f"central conic fit ({kind})")
        ax.axhline(0, color="gray", lw=0.5)
        ax.axvline(0, color="gray", lw=0.5)
        ax.set_xlabel(f"w_P{i + 1} [deg/s]")
        ax.set_ylabel(f"w_P{j + 1} [deg/s]")
        ax.set_title(f"P plane {i + 1}{j + 1}: {kind}", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, rep, name)


def _target_wireframe(ax, geom: TargetGeometry, R_WT: np.ndarray, p_WT: np.ndarray, color="gray") -> None:
    """Draw the Target primitives (boxes, cylinders) at a pose as 3D wireframes."""
    for prim in geom.primitives:
        if prim.kind == "box":
            h = prim.half
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
            edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
            pts = p_WT + (prim.p_T + corners @ prim.R_TL.T) @ R_WT.T
            for a, b in edges:
                ax.plot(*pts[[a, b]].T, color=color, lw=0.8)
        else:
            r, hl = prim.half[0], prim.half[1]
            th = np.linspace(0, 2 * np.pi, 25)
            for zc in (-hl, hl):
                ring = np.stack([r * np.cos(th), r * np.sin(th), np.full_like(th, zc)], axis=1)
                pts = p_WT + (prim.p_T + ring @ prim.R_TL.T) @ R_WT.T
                ax.plot(*pts.T, color=color, lw=0.8)


def _set_equal_3d(ax, pts: np.ndarray) -> None:
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if not len(pts):
        return
    lo, hi = pts.min(0), pts.max(0)
    c, r = 0.5 * (lo + hi), max(0.5 * float(np.max(hi - lo)), 0.1)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)


def plan_mp_path(plan, J_T: np.ndarray, p_T_MP: np.ndarray):
    """(MP positions (K, 3) [m] in W, q_WT (K, 4)) over the plan, from the Target estimate the plan used."""
    if not (np.all(np.isfinite(plan.q_WT0)) and np.all(np.isfinite(plan.w_T0))):
        return None
    q, w = propagate(plan.q_WT0, plan.w_T0, J_T, np.concatenate([[0.0], np.maximum(plan.t_s - plan.t_estimate_s, 0.0)]))
    q, w = q[1:], w[1:]
    p_WT = plan.p_WT if np.all(np.isfinite(plan.p_WT)) else np.zeros(3)
    mp, _ = mp_state(q, w, np.tile(p_WT, (len(q), 1)), np.zeros((len(q), 3)), p_T_MP)
    return mp, q


def fig_plan(data: SessionData, rep: Report, geom: TargetGeometry) -> None:
    name = "fig11_plan.png"
    plans = [p for p in data.plans if len(p.t_s) and np.all(np.isfinite(p.x_ref_W))]
    if not plans:
        rep.skipped[name] = "needs flight/plan (with a valid x_ref_W)"
        return
    plan = plans[-1]
    fig = plt.figure(figsize=(13, 7))
    fig.suptitle(f"Motion plan {plan.plan_id} in W (published {plan.t_pub_s:.1f} s, start {plan.t_start_s:.1f} s, "
                 f"{len(plan.t_s)} x {plan.dt_s:.2f} s; {len(plans)} plan(s) in the session)", fontsize=10)
    a1 = fig.add_subplot(2, 2, 1)
    a2 = fig.add_subplot(2, 2, 3, sharex=a1)
    for old in plans[:-1]:
        _xyz_lines(a1, old.t_s, old.x_ref_W[:, :3], label_prefix=None, lw=0.6, alpha=0.3)
        _xyz_lines(a2, old.t_s, old.x_ref_W[:, 3:], label_prefix=None, lw=0.6, alpha=0.3)
    _xyz_lines(a1, plan.t_s, plan.x_ref_W[:, :3], label_prefix="plan ")
    _xyz_lines(a2, plan.t_s, plan.x_ref_W[:, 3:], label_prefix="plan ")
    tr = data.truth
    if tr is not None:
        sel = (tr.t_s >= plan.t_s[0] - 2) & (tr.t_s <= plan.t_end_s + 2)
        _xyz_lines(a1, tr.t_s[sel], tr["p_WC"][sel], ls=":", label_prefix=None, lw=0.9)
        _xyz_lines(a2, tr.t_s[sel], tr["v_WC"][sel], ls=":", label_prefix=None, lw=0.9)
    a1.set_ylabel("position p_WC [m]")
    a2.set_ylabel("velocity v_WC [m/s]")
    a2.set_xlabel("sim time [s]")
    a1.set_title("(A) position, plan solid" + (", truth dotted" if tr is not None else ""), fontsize=9)
    a2.set_title("(B) velocity", fontsize=9)
    for a in (a1, a2):
        a.legend(fontsize=7, ncol=3)
        a.grid(alpha=0.3)
    ax = fig.add_subplot(1, 2, 2, projection="3d")
    p = plan.x_ref_W[:, :3]
    ax.plot(*p.T, color="tab:blue", lw=1.5, label="planned Chaser path")
    ax.scatter(*p[0], color="tab:blue", marker="o", s=20, label="plan start")
    # the Target at the end of the plan: truth if recorded, else the plan's own tumble prediction
    pts = [p]
    if tr is not None and tr.t_s[0] <= plan.t_end_s <= tr.t_s[-1] + 1.0:
        i = int(np.argmin(np.abs(tr.t_s - plan.t_end_s)))
        R_WT, p_WT = quat_to_matrix(tr["q_WT"][i]), tr["p_WT"][i]
        sel = (tr.t_s >= plan.t_s[0]) & (tr.t_s <= plan.t_end_s)
        mp, _ = mp_state(tr["q_WT"][sel], tr["w_T"][sel], tr["p_WT"][sel], tr["v_WT"][sel], geom.p_T_MP)
        ax.plot(*tr["p_WC"][sel].T, ":", color="k", lw=1, label="Chaser truth")
        who = "truth"
    elif (pred := plan_mp_path(plan, target_inertia(data), geom.p_T_MP)) is not None:
        mp, q = pred
        R_WT, p_WT = quat_to_matrix(q[-1]), mp[-1] - quat_to_matrix(q[-1]) @ geom.p_T_MP
        who = "plan's tumble prediction"
    else:
        R_WT, p_WT, mp, who = None, None, None, ""
    if R_WT is not None:
        _target_wireframe(ax, geom, R_WT, p_WT)
        ax.plot(*mp.T, color="tab:orange", lw=1, label=f"mating point path ({who})")
        ax.scatter(*mp[-1], color="tab:orange", marker="*", s=60, label="MP at plan end")
        pts += [mp, p_WT[None]]
    ax.set_xlabel("x_W [m]")
    ax.set_ylabel("y_W [m]")
    ax.set_zlabel("z_W [m]")
    ax.set_title("(C) 3D path in W, Target at the plan's end", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    _set_equal_3d(ax, np.vstack(pts))
    fig.tight_layout()
    _save(fig, rep, name)


def tube_containment(data: SessionData) -> tuple[int, int]:
    """(rows with |x - z| <= half-width on every axis, rows checked)."""
    tb = data.tube
    dev = np.abs(tb["x_W"] - tb["z_W"])
    ok = np.all(np.isfinite(dev), axis=1) & np.all(np.isfinite(tb["tube_halfwidth"]), axis=1)
    inside = np.all(dev[ok] <= tb["tube_halfwidth"][ok] * (1 + 1e-9), axis=1)
    return int(inside.sum()), int(ok.sum())


def tube_gap(data: SessionData) -> str | None:
    """Why no tube step can be checked for x in z + Z (None: some can, or no tube stream)."""
    tb = data.tube
    if tb is None or tube_containment(data)[1] > 0:
        return None
    m = len(tb)
    hw = int(np.sum(np.all(np.isfinite(tb["tube_halfwidth"]), axis=1)))
    xz = int(np.sum(np.all(np.isfinite(tb["x_W"]) & np.isfinite(tb["z_W"]), axis=1)))
    if hw == 0:
        return f"no tube half-width in any of {m} TubeStatus (tube_halfwidth unset)"
    if xz == 0:
        return f"no finite x_W and z_W in any of {m} TubeStatus"
    return f"no TubeStatus of {m} has both a tube half-width and finite x_W, z_W"


def tube_contained_text(data: SessionData) -> str:
    """The headline's containment figure: "inside/checked" (and the steps not checked), or why none is."""
    why = tube_gap(data)
    if why is not None:
        return f"not checked: {why}"
    inside, n = tube_containment(data)
    m = len(data.tube)
    return f"{inside}/{n}" + (f" ({m - n} of {m} steps without a half-width or state)" if n < m else "")


def fig_tube(data: SessionData, rep: Report) -> None:
    name = "fig13_tube.png"
    tb = data.tube
    if tb is None or len(tb) < 2:
        rep.skipped[name] = "needs flight/tube (tube MPC statuses)"
        return
    t = tb.t_s
    fig, axs = plt.subplots(3, 3, figsize=(13, 9), sharex=True)
    inside, n = tube_containment(data)
    why = tube_gap(data)
    held = f"x in z + Z NOT CHECKED ({why})" if why else f"x in z + Z on {inside}/{n} steps"
    fig.suptitle(f"Tube MPC tracking in W: {held} "
                 "(x solid, nominal z green, reference dashed, band z +- tube half-width)", fontsize=10)
    labels = [("p", "m"), ("v", "m/s")]
    for row in range(2):
        for j in range(3):
            c = 3 * row + j
            ax = axs[row, j]
            z, hw = tb["z_W"][:, c], tb["tube_halfwidth"][:, c]
            ax.fill_between(t, z - hw, z + hw, color="tab:green", alpha=0.2, lw=0, label="z + Z (box)")
            ax.plot(t, tb["x_W"][:, c], color="tab:red", lw=1.2, label="x (measured)")
            ax.plot(t, z, color="tab:green", lw=1, label="z (nominal)")
            ax.plot(t, tb["x_ref_W"][:, c], "k--", lw=0.9, label="x_ref (online-updated)")
            ax.set_ylabel(f"{labels[row][0]}_{AXES[j]} [{labels[row][1]}]")
            ax.grid(alpha=0.3)
    axs[0, 0].legend(fontsize=7)
    bu = tb["u_tightened_N"]
    for j in range(3):
        ax = axs[2, j]
        ax.plot(t, tb["u_W"][:, j], color="tab:red", lw=1.2, label="u = v + K(x - z)")
        ax.plot(t, tb["v_W"][:, j], color="tab:green", lw=1, label="v (nominal MPC)")
        ax.plot(t, tb["u_W"][:, j] - tb["v_W"][:, j], color="tab:purple", lw=0.8, label="K(x - z) (disturbance rej.)")
        if np.any(np.isfinite(bu)):
            ax.step(t, bu[:, j], "k:", where="post", lw=0.9, label="tightened bound")
            ax.step(t, -bu[:, 3 + j], "k:", where="post", lw=0.9)
        ax.set_ylabel(f"u_{AXES[j]} [N]")
        ax.set_xlabel("sim time [s]")
        ax.grid(alpha=0.3)
    axs[2, 0].legend(fontsize=7)
    fig.tight_layout()
    _save(fig, rep, name)


def _last(a) -> float:
    return float(a[-1]) if a is not None and len(a) else float("nan")


def timing_rows(data: SessionData) -> list[dict[str, object]]:
    """Per task, from its last timing report (cumulative over the session): releases, runs, charged and
    response time (median, 95th percentile, max [ms]) against budget and deadline, misses, skips,
    degraded runs and degrade entries, overruns. A v1.0 session has no percentiles, releases or
    deadline (NaN) and its mean charged time stands in."""
    rows = []
    for st in sorted(data.timing.values(), key=lambda x: (x.processor, x.period_s == 0, x.period_s, x.name)):
        ms = 1e3
        deadline = st.deadline_s if np.isfinite(st.deadline_s) else (st.period_s or st.budget_s)
        rows.append({
            "task": st.name, "processor": st.processor, "policy": st.policy,
            "period_ms": st.period_s * ms, "budget_ms": st.budget_s * ms, "deadline_ms": deadline * ms,
            "releases": int(_last(st.releases)) if st.v11 else None, "runs": int(_last(st.runs)),
            "charged_p50_ms": _last(st.p50_charged_s) * ms, "charged_p95_ms": _last(st.p95_charged_s) * ms,
            "charged_max_ms": float(np.nanmax(st.max_charged_s)) * ms if np.any(np.isfinite(st.max_charged_s))
            else float("nan"),
            "charged_mean_ms": _last(st.mean_charged_s) * ms,
            "response_p50_ms": _last(st.p50_response_s) * ms, "response_p95_ms": _last(st.p95_response_s) * ms,
            "response_max_ms": _last(st.max_response_s) * ms,
            "misses": int(_last(st.deadline_misses)), "skipped": int(_last(st.skipped)),
            "degraded_runs": int(_last(st.degraded_runs)) if st.degraded_runs is not None else 0,
            "degrade_entries": int(_last(st.degrade_entries)) if st.degrade_entries is not None else 0,
            "overruns": int(_last(st.overruns)), "errors": int(_last(st.errors)),
        })  # fmt: skip
    return rows


def fig_timing(data: SessionData, rep: Report) -> None:
    name = "timing.png"
    if not data.timing:
        rep.skipped[name] = "needs flight/timing"
        return
    rows = timing_rows(data)
    by = {st.name: st for st in data.timing.values()}
    n = len(rows)
    fig = plt.figure(figsize=(16, 2.6 + 0.45 * n + 2.5))
    gs = fig.add_gridspec(2, 3, height_ratios=[1.2 + 0.45 * n, 2.5], width_ratios=[1.0, 1.0, 0.42])
    a1, a2, a3 = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, :])
    at = fig.add_subplot(gs[0, 2], sharey=a2)
    y = np.arange(n)[::-1]

    def bars(ax, kind: str, limit_key: str, limit_label: str) -> None:
        mx = np.array([r[f"{kind}_max_ms"] for r in rows], float)
        p95 = np.array([r[f"{kind}_p95_ms"] for r in rows], float)
        p50 = np.array([r[f"{kind}_p50_ms"] for r in rows], float)
        if kind == "charged" and not np.any(np.isfinite(p50)):  # a v1.0 session: the mean stands in
            p50 = np.array([r["charged_mean_ms"] for r in rows], float)
        ax.barh(y, mx, height=0.7, color="#f4c28f", label="max")
        ax.barh(y, p95, height=0.5, color="tab:orange", label="95th percentile")
        ax.barh(y, p50, height=0.3, color="tab:blue", label="median")
        ax.scatter([r[limit_key] for r in rows], y, marker="|", s=350, color="k", label=limit_label, zorder=3)
        ax.set_yticks(y, [f"{r['task']} ({r['processor']}, {r['policy'] or '?'})" for r in rows], fontsize=8)
        ax.set_xscale("log")
        ax.set_ylim(-0.6, n - 0.4 + 0.9)  # room above the top task for the legend
        ax.grid(alpha=0.3, axis="x")
        ax.legend(fontsize=7, loc="upper center", ncol=4, frameon=False)

    bars(a1, "charged", "budget_ms", "budget")
    a1.set_xlabel("charged time per run [ms] (host CPU time x slowdown, or the fixed cost)")
    bars(a2, "response", "deadline_ms", "deadline")
    a2.set_xlabel("response time, release to finish [ms]")
    at.axis("off")
    at.text(-0.25, n - 0.4 + 0.45, "releases / runs, misses, skips,\ndegraded runs (entries)", fontsize=7,
            va="center", color="0.3")  # fmt: skip
    for yi, r in zip(y, rows, strict=True):
        rel = "?" if r["releases"] is None else r["releases"]
        text = (f"{rel} / {r['runs']}, {r['misses']} miss, {r['skipped']} skip, "
                f"{r['degraded_runs']} degr ({r['degrade_entries']})")  # fmt: skip
        at.text(-0.25, yi, text, va="center", fontsize=8, color="tab:red" if r["misses"] else "k")
    for i, r in enumerate(rows):
        st, c = by[r["task"]], f"C{i % 10}"
        if np.max(st.deadline_misses) > 0:
            a3.step(st.t_s, st.deadline_misses, where="post", color=c, lw=1.5, label=f"{r['task']} misses")
        if np.max(st.skipped) > 0:
            a3.step(st.t_s, st.skipped, where="post", color=c, ls="--", label=f"{r['task']} skipped")
        if st.degraded_runs is not None and np.max(st.degraded_runs) > 0:
            a3.step(st.t_s, st.degraded_runs, where="post", color=c, ls=":", label=f"{r['task']} degraded runs")
    a3.set_xlabel("sim time [s]")
    a3.set_ylabel("cumulative count [1]")
    a3.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    if a3.get_legend_handles_labels()[0]:
        a3.legend(fontsize=7, ncol=3)
    else:
        a3.text(0.5, 0.5, "no misses, skipped releases or degraded runs", transform=a3.transAxes, ha="center")
    a3.grid(alpha=0.3)
    tm = data.timing_meta
    slow = "" if tm is None else (f" ({tm['mode'][-1]}; LLP slowdown {tm['llp_slowdown'][-1]:g}, "
                                  f"{int(tm['llp_cores'][-1])} core(s); MLP slowdown {tm['mlp_slowdown'][-1]:g}, "
                                  f"{int(tm['mlp_cores'][-1])} core(s))")  # fmt: skip
    fig.suptitle("Timing per task" + slow, fontsize=10)
    fig.tight_layout()
    _save(fig, rep, name)


# ----------------------------------------------------------------------------- headline numbers


def headline(data: SessionData, geom: TargetGeometry) -> dict[str, object]:
    h: dict[str, object] = {}
    t0, t1 = data.t_range_s
    h["session_duration_s"] = round(t1 - t0, 3)
    h["complete_file"] = data.complete
    h["messages"] = sum(data.counts.values())
    t_snap = snap_time(data)
    if t_snap is not None:
        h["snap_t_s"] = round(t_snap, 3)
    tr = data.truth
    plans = [p for p in data.plans if len(p.t_s) and np.isfinite(p.t_end_s)]
    if tr is not None and plans:
        # The success measure (replay.evaluate, the same function as `rdv bench pipeline`): worst error
        # over the 10 s from MATED entry; without MATED, the error at the end of the last plan.
        t_mated = evaluate.mated_time_s(data.events)
        p_T_MP, h["mp_reference"] = evaluate.true_mating_point(tr)  # the Target as built, as the verdict scores
        m = None if t_mated is None else evaluate.mp_hold_errors(tr, t_mated, p_T_MP)
        if m is not None:
            h["mp_t_s"] = round(t_mated, 3)
            h["mp_pos_err_cm"] = round(100 * m["pos_m"], 3)
            h["mp_vel_err_mm_s"] = round(1000 * m["vel_m_s"], 3)
            h["mp_pos_err_at_mate_cm"] = round(100 * m["pos_at_mate_m"], 3)
        else:
            t_used, e_p, e_v = mp_error(data, min(plans[-1].t_end_s, float(tr.t_s[-1])), p_T_MP)
            h["mp_plan_end_t_s"] = round(t_used, 3)
            h["mp_pos_err_plan_end_cm"] = round(100 * e_p, 3)
            h["mp_vel_err_plan_end_mm_s"] = round(1000 * e_v, 3)
        t_used, e_p, e_v = mp_error(data, float(tr.t_s[-1]), p_T_MP)
        h["mp_pos_err_end_cm"] = round(100 * e_p, 2)
        h["mp_vel_err_end_mm_s"] = round(1000 * e_v, 2)
        t_all, ep_all, ev_all = mp_errors(data, p_T_MP)
        ok = (ep_all <= MP_TOL_M) & (ev_all <= MP_TOL_M_S)
        h["mp_hold_s"] = round(final_hold_s(t_all, ok), 3)
    if tr is not None:
        c = tr["clearance_m"]
        if np.any(np.isfinite(c)):
            i = int(np.nanargmin(c))
            h["min_clearance_m"] = round(float(c[i]), 4)
            h["min_clearance_t_s"] = round(float(tr.t_s[i]), 3)
        h["collision_samples"] = int(np.sum(tr["collision"]))
    if data.nav is not None and tr is not None:
        nav = data.nav
        dp = np.linalg.norm(nav["p_WC"] - interp_rows(nav.t_s, tr.t_s, tr["p_WC"]), axis=1)
        dv = np.linalg.norm(nav["v_WC"] - interp_rows(nav.t_s, tr.t_s, tr["v_WC"]), axis=1)
        da = rotation_error_deg(nearest_rows(nav.t_s, tr.t_s, tr["q_WC"]), nav["q_WC"])
        h["chaser_pos_err_median_cm"] = round(100 * float(np.nanmedian(dp)), 2)
        h["chaser_vel_err_median_mm_s"] = round(1000 * float(np.nanmedian(dv)), 2)
        h["chaser_att_err_median_deg"] = round(float(np.nanmedian(da)), 3)
    if data.target_estimate is not None and tr is not None and t_snap is not None:
        t_e, q_e, w_e = target_estimate_rows(data)
        after = t_e >= t_snap
        t_a = t_e[after]
        att, we, raw = target_errors_deg(nearest_rows(t_a, tr.t_s, tr["q_WT"]), interp_rows(t_a, tr.t_s, tr["w_T"]),
                                         q_e[after], w_e[after])  # fmt: skip
        if np.any(np.isfinite(att)):
            h["target_att_err_median_deg"] = round(float(np.nanmedian(att)), 3)
            h["target_att_err_raw_median_deg"] = round(float(np.nanmedian(raw)), 3)
        if np.any(np.isfinite(we)):
            h["target_rate_err_median_deg_s"] = round(float(np.nanmedian(we)), 4)
    try:
        ph, _ = aligned_polhode(data)
    except Exception:  # noqa: BLE001 - a headline number, not worth the report
        ph = None
    if ph is not None and np.isfinite(ph.axes_err_deg):
        h["principal_axes_err_deg"] = round(ph.axes_err_deg, 3)
    if data.tube is not None:
        h["tube_contained_steps"] = tube_contained_text(data)
        h["tube_infeasible_steps"] = int(np.sum(~data.tube["feasible"].astype(bool)))
    if data.timing:
        per = {name: int(np.max(s.deadline_misses)) for name, s in data.timing.items()}
        h["deadline_misses"] = sum(per.values())
        h["deadline_misses_per_task"] = per
        tm = data.timing_meta
        if tm is not None:
            nl, nm = int(tm["llp_cores"][-1]), int(tm["mlp_cores"][-1])
            h["timing_mode"] = (f"{tm['mode'][-1]}; LLP {tm['llp_slowdown'][-1]:g}x, {nl} core{'s' * (nl > 1)}; "
                                f"MLP {tm['mlp_slowdown'][-1]:g}x, {nm} core{'s' * (nm > 1)}")  # fmt: skip
        for key, col in (("skipped_per_task", "skipped"), ("degraded_runs_per_task", "degraded_runs"),
                         ("overruns_per_task", "overruns")):  # fmt: skip
            h[key] = {r["task"]: r[col] for r in timing_rows(data) if r[col]}
    h["events"] = len(data.events)
    warn = [e for e in data.events if e.severity in ("WARNING", "ERROR", "FATAL")]
    h["events_warning_or_worse"] = len(warn)
    if data.status is not None:
        h["final_mission_state"] = str(data.status["state_name"][-1]).removeprefix("MISSION_")
    hashes = artifact_hashes(data)
    if hashes:
        h["ground_artifact_hashes"] = "; ".join(f"{k}: {', '.join(v)}" for k, v in hashes.items())
    return h


def artifact_hashes(data: SessionData) -> dict[str, list[str]]:
    """Content hashes of ground artifacts the flight stamped into its messages, by where they were seen."""
    out: dict[str, list[str]] = {}

    def add(kind: str, values) -> None:
        vals = sorted({str(v) for v in values if str(v)})
        if vals:
            out[kind] = vals

    add("plan lut_hash", [p.lut_hash for p in data.plans])
    if data.tube is not None:
        add("tube tube_hash", data.tube["tube_hash"])
        add("tube ucbound_hash", data.tube["ucbound_hash"])
    if data.status is not None:
        add("status content_hashes", data.status["content_hashes"])
    return out


LABELS = {
    "session_duration_s": "session duration [s]",
    "complete_file": "file complete (False: salvaged)",
    "messages": "messages read",
    "snap_t_s": "principal axes found (snap) [s]",
    "mp_t_s": "MATED entry (the MP hold starts) [s]",
    "mp_reference": "the MP scored against: truth (the Target as built) or the nominal model's",
    "mp_pos_err_cm": "MP position error, worst over the 10 s from MATED [cm]",
    "mp_vel_err_mm_s": "MP velocity error seen in T, worst over the 10 s from MATED [mm/s]",
    "mp_pos_err_at_mate_cm": "MP position error at MATED entry [cm]",
    "mp_plan_end_t_s": "never MATED: MP error evaluated at the end of the last plan [s]",
    "mp_pos_err_plan_end_cm": "MP position error at the end of the last plan [cm]",
    "mp_vel_err_plan_end_mm_s": "MP velocity error seen in T at the end of the last plan [mm/s]",
    "mp_pos_err_end_cm": "MP position error at session end [cm]",
    "mp_hold_s": "held within 5 cm and 1 cm/s of the MP until the end for [s]",
    "mp_vel_err_end_mm_s": "MP velocity error at session end [mm/s]",
    "min_clearance_m": "minimum clearance from truth [m]",
    "min_clearance_t_s": "minimum clearance at [s]",
    "collision_samples": "truth samples in collision",
    "chaser_pos_err_median_cm": "Chaser position error, median [cm]",
    "chaser_vel_err_median_mm_s": "Chaser velocity error, median [mm/s]",
    "chaser_att_err_median_deg": "Chaser attitude error, median [deg]",
    "target_att_err_median_deg": "Target attitude error after snap, modulo the 180 deg turn about T x, median [deg]",
    "target_att_err_raw_median_deg": "Target attitude error after snap, raw, median [deg]",
    "target_rate_err_median_deg_s": "Target rate error after snap, modulo the 180 deg turn about T x, median [deg/s]",
    "principal_axes_err_deg": "principal axes error (R_GP vs truth, mod 180 deg turns) [deg]",
    "tube_contained_steps": "tube MPC steps with x in z + Z",
    "tube_infeasible_steps": "tube MPC infeasible steps",
    "deadline_misses": "deadline misses (all tasks)",
    "deadline_misses_per_task": "deadline misses per task",
    "timing_mode": "timing (mode, slowdown and cores per emulated processor)",
    "skipped_per_task": "skipped releases per task (nonzero)",
    "degraded_runs_per_task": "degraded runs per task (nonzero)",
    "overruns_per_task": "runs charged above budget per task (nonzero)",
    "events": "events",
    "events_warning_or_worse": "events of severity warning or worse",
    "final_mission_state": "final mission state",
    "ground_artifact_hashes": "ground artifact hashes used",
}


def write_index(data: SessionData, rep: Report) -> Path:
    lines = [f"# Session report: `{Path(data.path).name}`", ""]
    if not data.complete:
        lines += [f"**Salvaged** from a cut file ({data.salvage_error}); data up to the last complete chunk.", ""]
    lines += ["## Headline numbers", "", "| quantity | value |", "|---|---|"]
    for k, v in rep.headline.items():
        lines.append(f"| {LABELS.get(k, k)} | {v} |")
    if rep.timing:
        lines += ["", "## Timing per task", "",
                  "Charged: host CPU time x slowdown (or the fixed cost); response: release to finish on the emulated "
                  "processor. Median, 95th percentile, max [ms] over the session.", "",
                  "| task | proc | policy | releases | runs | charged p50 / p95 / max | budget "
                  "| response p50 / p95 / max | deadline | misses | skipped | degraded (entries) | overruns |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in rep.timing:
            rel = "-" if r["releases"] is None else r["releases"]
            lines.append(
                f"| {r['task']} | {r['processor']} | {r['policy']} | {rel} | {r['runs']} | "
                f"{_ms(r['charged_p50_ms'])} / {_ms(r['charged_p95_ms'])} / {_ms(r['charged_max_ms'])} | "
                f"{_ms(r['budget_ms'])} | {_ms(r['response_p50_ms'])} / {_ms(r['response_p95_ms'])} / "
                f"{_ms(r['response_max_ms'])} | {_ms(r['deadline_ms'])} | {r['misses']} | {r['skipped']} | "
                f"{r['degraded_runs']} ({r['degrade_entries']}) | {r['overruns']} |")
    lines += ["", "## Figures", ""]
    for fname, caption in rep.figures.items():
        lines += [f"### {caption}", "", f"![{caption}]({fname})", ""]
    if rep.lacking:
        lines += ["## Lacking data", ""]
        lines += [f"- `{f}` ({FIGURES[f]}): {why}" for f, why in rep.lacking.items()]
        lines.append("")
    if rep.skipped:
        lines += ["## Not drawn", ""]
        lines += [f"- `{f}` ({FIGURES[f]}): skipped, {why}" for f, why in rep.skipped.items()]
        lines.append("")
    if rep.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in rep.notes] + [""]
    lines += ["## Streams", "", "| key | messages |", "|---|---|"]
    lines += [f"| `{k}` | {n} |" for k, n in sorted(data.counts.items())]
    lines += ["", "## Events", ""]
    if data.events:
        lines += ["| t [s] | stream | severity | component | code | reason |", "|---|---|---|---|---|---|"]
        shown = data.events[:200]
        for e in shown:
            reason = e.reason.replace("|", "/").replace("\n", " ")
            lines.append(f"| {e.t_s:.3f} | {e.topic} | {e.severity} | {e.component} | {e.code} | {reason} |")
        if len(data.events) > len(shown):
            lines.append(f"\n({len(data.events) - len(shown)} more events not listed)")
    else:
        lines.append("No events recorded.")
    out = rep.out_dir / "index.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def make_report(session: str | Path, out_dir: str | Path | None = None) -> Report:
    """Write the figures and index.md for one session; returns what was written and skipped."""
    session = Path(session)
    out = Path(out_dir) if out_dir else session.with_name(session.stem + "_report")
    out.mkdir(parents=True, exist_ok=True)
    data = load_session(session)
    rep = Report(out)
    geom = target_geometry(data)
    if data.undecodable:
        rep.notes.append(f"{data.undecodable} messages did not decode and were left out")
    for name, fn in (("fig10_estimates.png", lambda: fig_estimates(data, rep)),
                     ("fig08_polhode.png", lambda: fig_polhode(data, rep)),
                     ("fig11_plan.png", lambda: fig_plan(data, rep, geom)),
                     ("fig13_tube.png", lambda: fig_tube(data, rep)),
                     ("timing.png", lambda: fig_timing(data, rep))):
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - one bad figure must not cost the others
            plt.close("all")
            rep.skipped[name] = f"failed: {type(exc).__name__}: {exc}"
    try:
        rep.timing = timing_rows(data)
    except Exception as exc:  # noqa: BLE001 - a table, not worth the report
        rep.notes.append(f"timing table incomplete: {type(exc).__name__}: {exc}")
    why = tube_gap(data)
    if why is not None:
        rep.lacking["fig13_tube.png"] = why
    try:
        rep.headline = headline(data, geom)
    except Exception as exc:  # noqa: BLE001
        rep.notes.append(f"headline numbers incomplete: {type(exc).__name__}: {exc}")
    write_index(data, rep)
    return rep


def _ms(v) -> str:
    return "-" if not isinstance(v, (int, float)) or not math.isfinite(v) else f"{v:.3g}"


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) and math.isfinite(v) else str(v)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="rdv replay report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("session", help="MCAP session file (a cut file is salvaged)")
    parser.add_argument("--out", default=None, help="output directory (default: <session>_report next to it)")
    args = parser.parse_args(argv)
    if not Path(args.session).is_file():
        parser.error(f"session file not found: {args.session}")
    rep = make_report(args.session, args.out)
    print(f"rdv replay report: {len(rep.figures)} figures in {rep.out_dir} (index.md)")
    for f, why in rep.skipped.items():
        print(f"  skipped {f}: {why}")
    for k in ("mp_pos_err_cm", "mp_vel_err_mm_s", "min_clearance_m", "deadline_misses"):
        if k in rep.headline:
            print(f"  {LABELS[k]}: {_fmt(rep.headline[k])}")
    for f, why in rep.lacking.items():
        print(f"rdv replay report: {f} lacks its data: {why}", file=sys.stderr)
    return 1 if rep.lacking else 0
