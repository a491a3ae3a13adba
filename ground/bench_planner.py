"""`rdv bench planner [--quick] [--json]`: planner speed and success, warm (LUT) vs cold, plus placement test.

1. Builds LUT entries on Dask (embedded LocalCluster) with 1 and with 2 workers (the same
   entries, separate outputs; the whole quick LUT, a 40-entry subset in full mode) and reports
   both wall times; then the full LUT (200 entries) on 2 workers (`lut_build_s`).
2. Random Target queries (same distribution as the LUT: attitude uniform, |w| uniform in the
   configured range, other seed): each solved warm (nearest LUT entry) and cold (no LUT).
3. Placement test (paper 4.2): warm queries with the Chaser start perturbed by up to 10 cm
   (x only, y only, z only, or a random direction, a quarter of the queries each).
Success = the planner returned a plan, i.e. the independent fine-grid check passed; rates are
fractions in [0, 1]; times are host wall time per query (planner incl. LUT lookup and check).
The last stdout line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from flight.planning.lut import Lut, load_lut
from flight.planning.planner import Planner, PlanQuery
from ground.lut_build import build_lut, sample_tumbles
from ground.planning_config import LutBuildConfig


def _stats(times: list[float]) -> tuple[float, float, float]:
    a = np.asarray(times, dtype=float)
    if len(a) == 0:
        return float("nan"), float("nan"), float("nan")
    return float(a.mean()), float(3.0 * a.std()), float(a.max())


def run_queries(
    planner: Planner, lut: Lut | None, cfg: LutBuildConfig, n: int, seed: int, perturb: bool = False
) -> dict:
    q, w = sample_tumbles(n, seed, cfg.rate_min_deg_s, cfg.rate_max_deg_s)
    rng = np.random.default_rng(seed + 7)
    J = np.asarray(cfg.J_T, dtype=float)
    times, cpu, ok, first_try, iters, costs, failures, lut_used = [], [], [], [], [], [], [], []
    for i in range(n):
        p0 = np.asarray(cfg.p_WC0, dtype=float).copy()
        if perturb:
            mode = i % 4
            mag = rng.uniform(0.0, 0.10)  # [m]
            if mode < 3:
                p0[mode] += mag * rng.choice([-1.0, 1.0])
            else:
                d = rng.standard_normal(3)
                p0 += mag * d / np.linalg.norm(d)
        query = PlanQuery(0, q[i], w[i], J, np.asarray(cfg.p_WT, dtype=float), p0)
        t0, c0 = time.perf_counter(), time.process_time()
        res = planner.plan(query, lut=lut)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        ok.append(res.plan is not None)
        first_try.append(res.plan is not None and res.report.attempts == 1)
        lut_used.append(res.plan is not None and res.report.warm)
        iters.append(res.report.iterations)
        if res.plan is not None:
            costs.append(res.report.cost)
        else:
            failures.append({"query": i, "p_WC0": p0.round(4).tolist(), "message": res.report.message[:400]})
    mean, s3, mx = _stats(times)
    cmean, cs3, _ = _stats(cpu)
    return {
        "n": n,
        "mean_s": mean,
        "3sigma_s": s3,
        "max_s": mx,
        "cpu_mean_s": cmean,
        "cpu_3sigma_s": cs3,
        "success": float(np.mean(ok)),
        "first_try": float(np.mean(first_try)),
        "evals_mean": float(np.mean(iters)),
        "cost_mean": float(np.mean(costs)) if costs else float("nan"),
        "lut_guess_used": float(np.mean(lut_used)),
        "failures": failures[:5],
    }


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="rdv bench planner")
    ap.add_argument("--quick", action="store_true", help="small LUT and few queries (< 60 s)")
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--queries", type=int, help="number of random Target queries")
    ap.add_argument("--lut-entries", type=int, help="LUT size")
    ap.add_argument("--lut", help="use this LUT file instead of building one (no build timing)")
    ap.add_argument("--save-lut", help="also write the built LUT to this path")
    args = ap.parse_args(argv)
    quick = args.quick
    cfg = LutBuildConfig()
    if quick:
        # Small enough for 60 s on two shared cores: 4 states x 2 delays, no detour multi-start.
        cfg.n_entries, cfg.chunk_size, cfg.build_delays_s, cfg.detour_m = 4, 1, [0.0, 30.0], 0.0
        n_q = 10
    else:
        cfg.n_entries, cfg.chunk_size = 200, 4
        n_q = 1000
    if args.lut_entries:
        cfg.n_entries = args.lut_entries
    if args.queries:
        n_q = args.queries
    log = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    build_s: dict[int, float] = {}
    scaling_entries = min(cfg.n_entries, 4 if quick else 40)
    with tempfile.TemporaryDirectory(prefix="rdv_lut_") as tmp:
        lut_build_s, same_hash = None, None
        if args.lut:
            lut = load_lut(args.lut)
        else:
            # Scaling: the same entries on 1 and on 2 workers (separate output, nothing resumed).
            full_n = cfg.n_entries
            cfg.n_entries = scaling_entries
            hashes = {}
            for nw in (1, 2):
                cfg.n_workers = nw
                lut, build_s[nw] = build_lut(cfg, out=Path(tmp) / f"scaling_{nw}w.npz", log=log)
                hashes[nw] = lut.hash
            same_hash = hashes[1] == hashes[2]
            cfg.n_entries, cfg.n_workers = full_n, 2
            if full_n != scaling_entries:
                lut, lut_build_s = build_lut(cfg, out=Path(tmp) / "lut.npz", log=log)
            else:
                lut_build_s = build_s[2]
            if args.save_lut:
                lut.save(args.save_lut)
        planner = Planner(cfg.planner, clock=time.perf_counter)
        lut.check_scenario(np.asarray(cfg.J_T), cfg.planner.t_f_s, cfg.planner.n_free, cfg.planner.degree)
        # Warm-up: build the compiled CasADi functions outside the timed queries.
        run_queries(planner, None, cfg, 1, 999)
        warm = run_queries(planner, lut, cfg, n_q, 12345)
        log(f"[bench] warm: {warm}")
        cold = run_queries(planner, None, cfg, n_q, 12345)
        log(f"[bench] cold: {cold}")
        pert = run_queries(planner, lut, cfg, n_q, 54321, perturb=True)
        log(f"[bench] perturbed: {pert}")
    out = {
        "queries": n_q,
        "quick": quick,
        "solver": "nlopt_slsqp",
        "warm_mean_s": warm["mean_s"],
        "warm_3sigma_s": warm["3sigma_s"],
        "warm_max_s": warm["max_s"],
        "warm_success": warm["success"],
        "warm_first_try": warm["first_try"],
        "warm_cpu_mean_s": warm["cpu_mean_s"],
        "warm_cpu_3sigma_s": warm["cpu_3sigma_s"],
        "cold_mean_s": cold["mean_s"],
        "cold_3sigma_s": cold["3sigma_s"],
        "cold_max_s": cold["max_s"],
        "cold_success": cold["success"],
        "cold_cpu_mean_s": cold["cpu_mean_s"],
        "cold_cpu_3sigma_s": cold["cpu_3sigma_s"],
        "perturbed_queries": pert["n"],
        "perturbed_failure_rate": 1.0 - pert["success"],
        "perturbed_mean_s": pert["mean_s"],
        "warm_lut_guess_used": warm["lut_guess_used"],
        "warm_cost_mean_N2s": warm["cost_mean"],
        "cold_cost_mean_N2s": cold["cost_mean"],
        "lut_entries": lut.n_states,
        "lut_rows": lut.n_entries,
        "lut_feasible_rows": int(lut.arrays["feasible"].sum()),
        "lut_build_s": lut_build_s,
        "lut_build_workers": 2,
        "lut_build_1w_s": build_s.get(1),
        "lut_build_2w_s": build_s.get(2),
        "lut_scaling_entries": scaling_entries if build_s else None,
        "lut_1w_2w_same_hash": same_hash,
        "lut_hash": lut.hash,
        "sigma_convention": "3sigma = 3 * std of per-query time; *_s wall, *_cpu_* process CPU",
        "load_avg_1min": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
    }
    if quick:
        out["note"] = (
            f"quick mode: {lut.n_states}-state LUT ({lut.n_entries} rows), {n_q} queries per set; "
            "not the 1000-query figure"
        )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
