"""`rdv bench planner [--quick] [--json]`: planner response time and success, warm vs cold, plus placement test.

1. LUT build on Dask (embedded LocalCluster) with 1 and with 2 workers (the same entries,
   separate outputs; the whole quick LUT, a 40-entry subset in full mode), both wall times and
   whether the hashes agree; then the full LUT (200 entries) on 2 workers (`lut_build_s`).
2. Held-out hard queries (`HELDOUT_SEED`, used for neither building nor tuning): |w_T0| uniform in
   1-7 deg/s about a uniformly random axis, attitude uniform on SO(3), Chaser start 1.2-2.0 m from
   the Target CoM along +y of W. Every query is planned in four modes, one after the other in this
   process (same load):
   - `cold`: no LUT, no convex screen (the minimum-energy start; the baseline of every ratio);
   - `lut`: the flight LUT's close rows (`assets/case_study_lut.npz`, or `--lut`), no screen;
   - `convex`: the convex relaxation's screen and guess (flight/planning/convex.py), no LUT;
   - `warm`: what flight runs (the LUT and the convex screen).
3. Near-row queries: each sampled state of the bench-built LUT with a small state error (a
   normalised distance of `NEAR_DISTANCE` at every start delay), planned over the LUT's delays
   with and without that LUT (no screen): where the LUT has a close row, what its guess buys.
4. Placement test (paper 4.2): flight mode with the Chaser start perturbed by up to 10 cm (x only,
   y only, z only, or a random direction, a quarter of the queries each).
Success = the planner returned a plan (the independent fine-grid check passed). Time = host
thread CPU time per plan (what `timing.mode: measured` charges on the emulated MLP, times its
slowdown), the whole `Planner.plan` call incl. LUT lookup, screen and check; wall time beside it.
Ratios are mode / cold of the same statistic over the same queries. The last stdout line is one
JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from flight.planning.lut import Lut, load_lut
from flight.planning.planner import Planner, PlanQuery
from ground.lut_build import build_lut, sample_tumbles
from ground.planning_config import LutBuildConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
FLIGHT_LUT = "assets/case_study_lut.npz"  # the file scenarios/case_study.yaml loads
HELDOUT_SEED = 20261224  # held-out query seed: not the LUT build's (0, 2026) nor the exploration's
HELDOUT_RATE_DEG_S = (1.0, 7.0)  # [deg/s] |w_T0| of the held-out queries
HARD_RATE_DEG_S = 5.0  # [deg/s] the "hard" subset: |w_T0| at least this
STANDOFF_M = (1.2, 2.0)  # [m] Chaser start distance from the Target CoM (along +y of W)
NEAR_DISTANCE = 0.1  # normalised LUT distance of the near-row queries (rad; the match limit is 0.5)
MODES = ("cold", "lut", "convex", "warm")


def _pct(a, p: float) -> float:
    a = np.asarray(a, dtype=float)
    return float(np.percentile(a, p)) if len(a) else float("nan")


def _ratio(a: float, b: float) -> float:
    return float(a / b) if b > 0 else float("nan")


def heldout_queries(cfg: LutBuildConfig, n: int, seed: int = HELDOUT_SEED) -> list[PlanQuery]:
    """n hard queries: rate 1-7 deg/s about a random axis, uniform attitude, standoff 1.2-2.0 m."""
    q, w = sample_tumbles(n, seed, *HELDOUT_RATE_DEG_S)
    s = np.random.default_rng(seed + 1).uniform(*STANDOFF_M, n)
    p_WT = np.asarray(cfg.p_WT, dtype=float)
    J = np.asarray(cfg.J_T, dtype=float)
    return [PlanQuery(0, q[i], w[i], J, p_WT, p_WT + np.array([0.0, s[i], 0.0])) for i in range(n)]


def near_row_queries(cfg: LutBuildConfig, lut: Lut, seed: int) -> list[PlanQuery]:
    """One query per sampled LUT state: its initial state moved by NEAR_DISTANCE (half attitude, half rate)."""
    rng = np.random.default_rng(seed)
    first = np.unique(lut.arrays["entry"], return_index=True)[1]
    J = np.asarray(cfg.J_T, dtype=float)
    t_f = float(lut.arrays["t_f_s"])
    out = []
    for i in first:
        u, v = rng.standard_normal(3), rng.standard_normal(3)
        a = NEAR_DISTANCE / np.sqrt(2.0)  # [rad] attitude part; the rate part gives the same over t_f
        q = (Rotation.from_rotvec(a * u / np.linalg.norm(u)) * Rotation.from_quat(lut.arrays["q_WT0"][i])).as_quat()
        w = lut.arrays["w_T0"][i] + (a / t_f) * v / np.linalg.norm(v)
        out.append(PlanQuery(0, q, w, J, np.asarray(cfg.p_WT, float), np.asarray(cfg.p_WC0, float)))
    return out


def _one(planner: Planner, query: PlanQuery, lut: Lut | None, delays=None) -> dict:
    t0, c0 = time.perf_counter(), time.thread_time()
    res = planner.plan(query, lut=lut, delays=delays)
    cpu, wall = time.thread_time() - c0, time.perf_counter() - t0
    r = res.report
    return {"ok": res.plan is not None, "cpu": cpu, "wall": wall, "evals": r.iterations, "attempts": r.attempts,
            "lut": res.plan is not None and r.guess == "lut", "screened": r.screened,
            "nlp": r.nlp_time_s, "cost": r.cost if res.plan is not None else float("nan"),
            "msg": "" if res.plan is not None else r.message[:300]}  # fmt: skip


def _summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["ok"]]
    cpu = [r["cpu"] for r in rows]
    return {
        "n": len(rows),
        "success_rate": float(np.mean([r["ok"] for r in rows])) if rows else float("nan"),
        "cpu_median_s": _pct(cpu, 50),
        "cpu_p95_s": _pct(cpu, 95),
        "cpu_mean_s": float(np.mean(cpu)) if rows else float("nan"),
        "cpu_max_s": float(np.max(cpu)) if rows else float("nan"),
        "wall_median_s": _pct([r["wall"] for r in rows], 50),
        "evals_median": _pct([r["evals"] for r in rows], 50),
        "evals_mean": float(np.mean([r["evals"] for r in rows])) if rows else float("nan"),
        "attempts_mean": float(np.mean([r["attempts"] for r in rows])) if rows else float("nan"),
        "screened_mean": float(np.mean([r["screened"] for r in rows])) if rows else float("nan"),
        "nlp_share_median": _pct([r["nlp"] / r["cpu"] for r in rows if r["cpu"] > 0], 50),
        "lut_guess_used": float(np.mean([r["lut"] for r in rows])) if rows else float("nan"),
        "cost_mean_N2s": float(np.mean([r["cost"] for r in ok])) if ok else float("nan"),
    }


def compare(results: dict[str, list[dict]], mask: np.ndarray | None = None) -> dict:
    """Per-mode summaries and ratios against `cold` over the same queries."""
    sel = {k: [r for r, m in zip(v, mask if mask is not None else [True] * len(v), strict=True) if m]
           for k, v in results.items()}  # fmt: skip
    out = {k: _summary(v) for k, v in sel.items()}
    base = out["cold"]
    for s in out.values():
        s["time_ratio_median"] = _ratio(s["cpu_median_s"], base["cpu_median_s"])
        s["time_ratio_p95"] = _ratio(s["cpu_p95_s"], base["cpu_p95_s"])
        s["time_ratio_mean"] = _ratio(s["cpu_mean_s"], base["cpu_mean_s"])
        s["evals_ratio_median"] = _ratio(s["evals_median"], base["evals_median"])
    return out


def run_modes(planners: dict[str, Planner], luts: dict[str, Lut | None], queries: list[PlanQuery], delays=None):
    """Every query in every mode, interleaved (a load change hits all modes alike)."""
    res: dict[str, list[dict]] = {k: [] for k in planners}
    for q in queries:
        for k, p in planners.items():
            res[k].append(_one(p, q, luts[k], delays))
    return res


def run_perturbed(planner: Planner, lut: Lut | None, cfg: LutBuildConfig, n: int, seed: int) -> dict:
    """Placement test: the Chaser start moved by up to 10 cm (x, y, z or random direction)."""
    q, w = sample_tumbles(n, seed, cfg.rate_min_deg_s, cfg.rate_max_deg_s)
    rng = np.random.default_rng(seed + 7)
    J = np.asarray(cfg.J_T, dtype=float)
    rows = []
    for i in range(n):
        p0 = np.asarray(cfg.p_WC0, dtype=float).copy()
        mag = rng.uniform(0.0, 0.10)  # [m]
        if i % 4 < 3:
            p0[i % 4] += mag * rng.choice([-1.0, 1.0])
        else:
            d = rng.standard_normal(3)
            p0 += mag * d / np.linalg.norm(d)
        rows.append(_one(planner, PlanQuery(0, q[i], w[i], J, np.asarray(cfg.p_WT, float), p0), lut))
    return _summary(rows) | {"failures": [r["msg"] for r in rows if not r["ok"]][:5]}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="rdv bench planner")
    ap.add_argument("--quick", action="store_true", help="small LUT and few queries (< 60 s)")
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--queries", type=int, help="number of held-out queries")
    ap.add_argument("--lut-entries", type=int, help="size of the bench-built LUT")
    ap.add_argument("--lut", help="flight LUT for the held-out and placement queries (default: " + FLIGHT_LUT + ")")
    ap.add_argument("--save-lut", help="also write the bench-built LUT to this path")
    args = ap.parse_args(argv)
    quick = args.quick
    cfg = LutBuildConfig()
    if quick:
        # Small enough for 60 s on two shared cores: 4 states x 2 delays, no detour multi-start.
        cfg.n_entries, cfg.chunk_size, cfg.build_delays_s, cfg.detour_m = 4, 1, [0.0, 30.0], 0.0
        n_q, n_pert = 20, 8
    else:
        cfg.n_entries, cfg.chunk_size = 200, 4
        n_q, n_pert = 300, 200
    if args.lut_entries:
        cfg.n_entries = args.lut_entries
    if args.queries:
        n_q = args.queries
    log = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    load_start = os.getloadavg()
    build_s: dict[int, float] = {}
    scaling_entries = min(cfg.n_entries, 4 if quick else 40)
    with tempfile.TemporaryDirectory(prefix="rdv_lut_") as tmp:
        # Scaling: the same entries on 1 and on 2 workers (separate output, nothing resumed).
        full_n = cfg.n_entries
        cfg.n_entries = scaling_entries
        hashes = {}
        for nw in (1, 2):
            cfg.n_workers = nw
            built, build_s[nw] = build_lut(cfg, out=Path(tmp) / f"scaling_{nw}w.npz", log=log)
            hashes[nw] = built.hash
        cfg.n_entries, cfg.n_workers = full_n, 2
        if full_n != scaling_entries:
            built, lut_build_s = build_lut(cfg, out=Path(tmp) / "lut.npz", log=log)
        else:
            lut_build_s = build_s[2]
        if args.save_lut:
            built.save(args.save_lut)
    flight_lut_path = Path(args.lut) if args.lut else REPO_ROOT / FLIGHT_LUT
    flight_lut = load_lut(flight_lut_path) if flight_lut_path.exists() else built
    for lut in (built, flight_lut):
        lut.check_scenario(np.asarray(cfg.J_T), cfg.planner.t_f_s, cfg.planner.n_free, cfg.planner.degree)
    clock = time.thread_time
    plain = Planner(replace(cfg.planner, convex_screen=False), clock=clock)
    screened = Planner(replace(cfg.planner, convex_screen=True), clock=clock)
    planners = {"cold": plain, "lut": plain, "convex": screened, "warm": screened}
    luts = {"cold": None, "lut": flight_lut, "convex": None, "warm": flight_lut}
    # Warm-up: the compiled CasADi functions and first calls outside the timed queries.
    for p in (plain, screened):
        p.plan(heldout_queries(cfg, 1, 999)[0])
    queries = heldout_queries(cfg, n_q)
    t_held = time.perf_counter()
    held = run_modes(planners, luts, queries)
    held_wall = time.perf_counter() - t_held
    rate = np.array([np.rad2deg(np.linalg.norm(q.w_T0)) for q in queries])
    hard = rate >= HARD_RATE_DEG_S
    cmp_all, cmp_hard = compare(held), compare(held, hard)
    log(f"[bench] held-out ({n_q} queries): {json.dumps(cmp_all)}")
    log(f"[bench] held-out, |w| >= {HARD_RATE_DEG_S} deg/s ({int(hard.sum())}): {json.dumps(cmp_hard)}")
    for k in MODES:
        bad = [(i, r["msg"]) for i, r in enumerate(held[k]) if not r["ok"]]
        if bad:
            log(f"[bench] {k} failures: {bad[:5]}")
    near_q = near_row_queries(cfg, built, HELDOUT_SEED + 2)
    delays = sorted(set(float(d) for d in built.arrays["delay_s"]))
    near = compare(run_modes({"cold": plain, "lut": plain}, {"cold": None, "lut": built}, near_q, delays))
    log(f"[bench] near-row ({len(near_q)} queries): {json.dumps(near)}")
    pert = run_perturbed(screened, flight_lut, cfg, n_pert, 54321)
    log(f"[bench] perturbed start: {json.dumps(pert)}")
    load_end = os.getloadavg()
    w, c = cmp_all["warm"], cmp_all["cold"]
    out = {
        "queries": n_q,
        "quick": quick,
        "solver": cfg.planner.solver,
        "query_set": (
            f"held-out seed {HELDOUT_SEED}: |w_T0| {HELDOUT_RATE_DEG_S[0]}-{HELDOUT_RATE_DEG_S[1]} deg/s, "
            f"random axis, uniform attitude, standoff {STANDOFF_M[0]}-{STANDOFF_M[1]} m along +y"
        ),
        "modes": "cold: no LUT, no screen; lut: LUT only; convex: convex screen only; warm: LUT + screen (flight)",
        "time_measure": "host thread CPU per Planner.plan call (what timing.mode measured charges)",
        "warm_lut_guess_used": w["lut_guess_used"],
        "warm_vs_cold_time_ratio_median": w["time_ratio_median"],
        "warm_vs_cold_time_ratio_p95": w["time_ratio_p95"],
        "warm_vs_cold_time_ratio_mean": w["time_ratio_mean"],
        "warm_vs_cold_evals_ratio_median": w["evals_ratio_median"],
        "warm_success_rate": w["success_rate"],
        "cold_success_rate": c["success_rate"],
        "warm_cpu_median_s": w["cpu_median_s"],
        "warm_cpu_p95_s": w["cpu_p95_s"],
        "warm_cpu_max_s": w["cpu_max_s"],
        "cold_cpu_median_s": c["cpu_median_s"],
        "cold_cpu_p95_s": c["cpu_p95_s"],
        "cold_cpu_max_s": c["cpu_max_s"],
        "warm_evals_median": w["evals_median"],
        "cold_evals_median": c["evals_median"],
        "warm_screened_mean": w["screened_mean"],
        "cold_nlp_share_median": c["nlp_share_median"],
        "lut_only_lut_guess_used": cmp_all["lut"]["lut_guess_used"],
        "lut_only_vs_cold_time_ratio_median": cmp_all["lut"]["time_ratio_median"],
        "lut_only_vs_cold_time_ratio_p95": cmp_all["lut"]["time_ratio_p95"],
        "lut_only_success_rate": cmp_all["lut"]["success_rate"],
        "convex_only_vs_cold_time_ratio_median": cmp_all["convex"]["time_ratio_median"],
        "convex_only_vs_cold_time_ratio_p95": cmp_all["convex"]["time_ratio_p95"],
        "convex_only_success_rate": cmp_all["convex"]["success_rate"],
        "warm_vs_cold_cost_ratio_mean": _ratio(w["cost_mean_N2s"], c["cost_mean_N2s"]),
        "hard_min_rate_deg_s": HARD_RATE_DEG_S,
        "hard_queries": int(hard.sum()),
        "hard_warm_success_rate": cmp_hard["warm"]["success_rate"],
        "hard_cold_success_rate": cmp_hard["cold"]["success_rate"],
        "hard_warm_vs_cold_time_ratio_median": cmp_hard["warm"]["time_ratio_median"],
        "hard_warm_vs_cold_time_ratio_p95": cmp_hard["warm"]["time_ratio_p95"],
        "hard_warm_cpu_p95_s": cmp_hard["warm"]["cpu_p95_s"],
        "hard_cold_cpu_p95_s": cmp_hard["cold"]["cpu_p95_s"],
        "hard_warm_lut_guess_used": cmp_hard["warm"]["lut_guess_used"],
        "near_row_queries": near["lut"]["n"],
        "near_row_distance": NEAR_DISTANCE,
        "near_row_lut_guess_used": near["lut"]["lut_guess_used"],
        "near_row_lut_vs_cold_evals_ratio_median": near["lut"]["evals_ratio_median"],
        "near_row_lut_vs_cold_time_ratio_median": near["lut"]["time_ratio_median"],
        "near_row_lut_success_rate": near["lut"]["success_rate"],
        "near_row_cold_success_rate": near["cold"]["success_rate"],
        "perturbed_queries": pert["n"],
        "perturbed_failure_rate": 1.0 - pert["success_rate"],
        "perturbed_cpu_median_s": pert["cpu_median_s"],
        "flight_lut": str(flight_lut_path.relative_to(REPO_ROOT)) if flight_lut is not built else "bench-built",
        "flight_lut_hash": flight_lut.hash,
        "flight_lut_rows": flight_lut.n_entries,
        "lut_entries": built.n_states,
        "lut_rows": built.n_entries,
        "lut_feasible_rows": int(built.arrays["feasible"].sum()),
        "lut_build_s": lut_build_s,
        "lut_build_workers": 2,
        "lut_build_1w_s": build_s.get(1),
        "lut_build_2w_s": build_s.get(2),
        "lut_scaling_entries": scaling_entries,
        "lut_1w_2w_same_hash": hashes[1] == hashes[2],
        "lut_hash": built.hash,
        "heldout_wall_s": held_wall,
        "load_avg_start": list(load_start),
        "load_avg_end": list(load_end),
        "cpu_count": os.cpu_count(),
    }
    if quick:
        out["note"] = (
            f"quick mode: {built.n_states}-state bench LUT ({built.n_entries} rows), {n_q} held-out queries: "
            "p95 over so few lies between the two largest values, not the full-mode figure"
        )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
