"""Offline warm-start LUT build on Dask distributed (paper section 3.3).

Samples Target initial tumble states (attitude uniform on SO(3); angular velocity with a
uniform random direction and a magnitude uniform in [rate_min, rate_max]), solves each with
multi-start cold solves at every candidate start delay ({minimum-energy spline, four mid-course
detours} each), keeps per delay the cheapest independently feasible solution (one LUT row per
state and delay, keyed by the Target state at the approach start), and writes a
`flight.planning.lut` file.

Scale-out: an embedded `LocalCluster` (`n_workers` processes) by default, `--scheduler ADDRESS`
for a real cluster. Work is split into chunks of `chunk_size` entries; each finished chunk is
written to `<out>.parts/chunk_NNNNN.npz` with the build key, and a rerun skips chunks already on
disk (resumable). Progress is printed as text lines.

CLI (wired by the lead as `rdv ground lut build`):
    cli(["--config", "lut.yaml", "--scheduler", "tcp://host:8786", "--out", "lut.npz"])
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from flight.planning.config import PlannerConfig
from flight.planning.lut import Lut, canonical_quat
from flight.planning.planner import Planner, PlanQuery
from flight.planning.target_motion import propagate_fast
from ground.planning_config import LutBuildConfig
from interfaces.config import ConfigError, apply_overrides, build, load_yaml, to_dict


def sample_tumbles(n: int, seed: int, rate_min_deg_s: float, rate_max_deg_s: float):
    """n Target initial states: q_WT0 (n, 4) uniform on SO(3), w_T0 (n, 3) [rad/s]."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((n, 4))
    q = canonical_quat(q)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    mag = np.deg2rad(rng.uniform(rate_min_deg_s, rate_max_deg_s, n))
    return q, d * mag[:, None]


def build_key(cfg: LutBuildConfig) -> str:
    """Digest of everything that determines the entries (chunks of another build are not reused)."""
    data = to_dict(cfg)
    data.pop("n_workers")
    data.pop("out")
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def solve_entries(cfg_dict: dict, q: np.ndarray, w: np.ndarray, first_index: int = 0) -> dict[str, np.ndarray]:
    """Multi-start solves for a block of Target states (runs on a Dask worker).

    One row per (state, start delay): the cheapest independently feasible solution over the
    guesses {the planner's base start, four mid-course detours}, or an infeasible record. With the
    planner's `convex_screen` a delay whose relaxation is infeasible is recorded infeasible without
    a solve, and one whose relaxation optimum is exact is not multi-started (nothing can be cheaper).
    """
    cfg = build(LutBuildConfig, cfg_dict, "lut")
    pcfg: PlannerConfig = cfg.planner
    planner = Planner(pcfg)
    J = np.asarray(cfg.J_T, dtype=float)
    p_WT = np.asarray(cfg.p_WT, dtype=float)
    p_WC0 = np.asarray(cfg.p_WC0, dtype=float)
    delays = cfg.build_delays_s if cfg.build_delays_s is not None else list(pcfg.start_delays_s)
    s = cfg.detour_m
    detours = [None] + ([[s, 0.0, 0.0], [-s, 0.0, 0.0], [0.0, 0.0, s], [0.0, 0.0, -s]] if s > 0 else [])
    k = len(q) * len(delays)
    out = {
        "entry": np.zeros(k, dtype=np.int64),
        "q_WT0": np.zeros((k, 4)),
        "w_T0": np.zeros((k, 3)),
        "delay_s": np.zeros(k),
        "q_WT_start": np.zeros((k, 4)),
        "w_T_start": np.zeros((k, 3)),
        "P_free_rel": np.zeros((k, pcfg.n_free, 3)),
        "bc_rel": np.zeros((k, 4, 3)),
        "cost": np.full(k, np.nan),
        "feasible": np.zeros(k, dtype=bool),
    }
    r = 0
    for i in range(len(q)):
        query = PlanQuery(0, q[i], w[i], J, p_WT, p_WC0)
        qs, ws = propagate_fast(q[i], w[i], J, sorted(delays))
        for j, d in enumerate(sorted(delays)):
            out["entry"][r] = first_index + i
            out["q_WT0"][r], out["w_T0"][r] = q[i], w[i]
            out["delay_s"][r] = d
            out["q_WT_start"][r], out["w_T_start"][r] = canonical_quat(qs[j]), ws[j]
            res = planner.plan(query, detours=detours, delays=[d])
            if res.plan is not None:
                out["P_free_rel"][r] = res.plan.P_free_rel
                bc = res.plan.bc_W.copy()
                bc[[0, 2]] -= p_WT
                out["bc_rel"][r] = bc
                out["cost"][r] = res.report.cost
                out["feasible"][r] = True
            r += 1
    return out


def _chunk_path(parts: Path, i: int) -> Path:
    return parts / f"chunk_{i:05d}.npz"


def _load_chunk(path: Path, key: str) -> dict | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["build_key"]) != key:
                return None
            return {k: z[k] for k in z.files if k != "build_key"}
    except (OSError, KeyError, ValueError):
        return None


def build_lut(
    cfg: LutBuildConfig,
    out: str | Path | None = None,
    scheduler: str | None = None,
    processes: bool = True,
    log=print,
) -> tuple[Lut, float]:
    """Build (or resume) the LUT; returns it and the wall time [s] of the distributed part."""
    from dask.distributed import Client, LocalCluster, as_completed

    out = Path(out or cfg.out)
    parts = out.with_suffix(out.suffix + ".parts")
    parts.mkdir(parents=True, exist_ok=True)
    key = build_key(cfg)
    q, w = sample_tumbles(cfg.n_entries, cfg.seed, cfg.rate_min_deg_s, cfg.rate_max_deg_s)
    chunks = [
        (i, slice(a, min(a + cfg.chunk_size, cfg.n_entries)))
        for i, a in enumerate(range(0, cfg.n_entries, cfg.chunk_size))
    ]
    results: dict[int, dict] = {}
    for i, _ in chunks:
        done = _load_chunk(_chunk_path(parts, i), key)
        if done is not None:
            results[i] = done
    todo = [(i, sl) for i, sl in chunks if i not in results]
    log(f"[lut] {len(chunks)} chunks of <= {cfg.chunk_size} entries; {len(results)} already done, {len(todo)} to solve")
    cfg_dict = to_dict(cfg)
    t0 = time.perf_counter()
    if todo:
        if scheduler:
            cluster, client = None, Client(scheduler)
        else:
            cluster = LocalCluster(
                n_workers=cfg.n_workers, threads_per_worker=1, processes=processes, dashboard_address=None
            )
            client = Client(cluster)
        try:
            futs = {client.submit(solve_entries, cfg_dict, q[sl], w[sl], sl.start, pure=False): i for i, sl in todo}
            n_done = 0
            for fut in as_completed(futs):
                i = futs[fut]
                res = fut.result()
                np.savez(_chunk_path(parts, i), build_key=np.array(key), **res)
                results[i] = res
                n_done += 1
                el = time.perf_counter() - t0
                log(
                    f"[lut] chunk {n_done}/{len(todo)} done, {el:.1f} s elapsed, "
                    f"~{el / n_done * (len(todo) - n_done):.0f} s to go"
                )
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    wall = time.perf_counter() - t0
    pc = cfg.planner
    rows = ("entry", "q_WT0", "w_T0", "delay_s", "q_WT_start", "w_T_start", "P_free_rel", "bc_rel", "cost", "feasible")
    arrays = {k: np.concatenate([results[i][k] for i, _ in chunks]) for k in rows}
    arrays.update(
        {
            "J_T": np.asarray(cfg.J_T, dtype=float),
            "p_T_MP": Planner(pc).geom.p_T_MP,
            "p_WC0_rel": np.asarray(cfg.p_WC0, float) - np.asarray(cfg.p_WT, float),
            "t_f_s": np.array(pc.t_f_s),
            "degree": np.array(pc.degree),
            "n_free": np.array(pc.n_free),
        }
    )
    # Execution resources (workers, output path) stay out of the content: 1 and 2 workers give one hash.
    content_cfg = {k: v for k, v in cfg_dict.items() if k not in ("n_workers", "out")}
    meta = {"build_key": key, "config": content_cfg, "geometry_sha256": Planner(pc).geom.digest}
    lut = Lut.from_entries(arrays, meta)
    lut.save(out)
    n_ok = int(arrays["feasible"].sum())
    log(
        f"[lut] wrote {out}: {cfg.n_entries} Target states x {lut.n_entries // max(cfg.n_entries, 1)} delays "
        f"= {lut.n_entries} rows ({n_ok} feasible), hash {lut.hash}, {wall:.1f} s"
    )
    return lut, wall


def cli(argv: list[str]) -> int:
    """`rdv ground lut build --config FILE [--scheduler ADDR] [--out PATH] [--set key=value ...]`."""
    ap = argparse.ArgumentParser(prog="rdv ground lut build", description=__doc__.split("\n")[0])
    ap.add_argument("--config", help="YAML file with a top-level `lut:` section (optional)")
    ap.add_argument("--scheduler", help="Dask scheduler address; default: an embedded LocalCluster")
    ap.add_argument("--out", help="output .npz path (default: lut.out)")
    ap.add_argument("--workers", type=int, help="LocalCluster worker count (overrides lut.n_workers)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override, e.g. lut.n_entries=50")
    args = ap.parse_args(argv)
    try:
        data = load_yaml(args.config) if args.config else {}
        data = apply_overrides(data, args.set)
        cfg = build(LutBuildConfig, data.get("lut", {}), "lut")
        if args.workers is not None:
            cfg.n_workers = args.workers
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    build_lut(cfg, out=args.out, scheduler=args.scheduler)
    return 0


if __name__ == "__main__":
    raise SystemExit(cli(sys.argv[1:]))
