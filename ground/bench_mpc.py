"""`rdv bench mpc [--quick] [--json]`: tube tightening, PIQP vs CasADi, tracking Monte Carlo, ucbound.

1. Section 4.3 inputs (Q, R, dt = 0.2 s, u_max = 0.4 N, w_max = [0.05]*3 + [5e-5]*3): RPI
   parameters (s, alpha, error bound), tightened input bound (enforced U - K S and U - K Z).
2. The raw Monte Carlo bound w_max = [0.147, 0.0385, 0.1236, 0.0053, 0.0049, 0.0016]: the
   tightening is infeasible; the declared response is printed.
3. Monte Carlo tracking (paper Fig. 9): trials of the paper's 120 s looping body-frame
   reference rotated into W with the case-study tumble; w ~ U(-w_max, w_max) added to the true
   state every step; counts of exits of the true state from the tube and of input violations.
   Every PIQP step (update + solve, from Python) is timed.
4. CasADi baselines (same QP; qpOASES, the declared baseline, and OSQP) on a sample of the same
   steps: time and solution difference to PIQP.
5. Uncertainty bound: 10,000 trials over the 120 s plan, timed; its sigma table fed to the
   declared tightening response.
The last stdout line is one JSON object. Timings: wall clock (perf_counter) and, in the *_cpu_ms
fields, the thread's CPU time (less sensitive to other load on a shared machine).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time

import numpy as np

from flight.control.config import MpcConfig, TubeMpcConfig
from flight.control.mpc import STATUS_OK, TubeMpc
from flight.control.reference import looping_plan_T, rerotate
from flight.control.tube import tighten, tighten_with_response
from flight.models.tumble import propagate
from ground.ucbound import UcBoundRequest, uc_bound

W_SEC43 = np.array([0.05, 0.05, 0.05, 5e-5, 5e-5, 5e-5])  # [m, m/s] paper section 4.3
W_RAW = np.array([0.147, 0.0385, 0.1236, 0.0053, 0.0049, 0.0016])  # [m, m/s] paper's raw MC bound
J_ENVISAT = np.array(
    [[17023.3, 397.1, -2171.4], [397.1, 124825.7, 344.2], [-2171.4, 344.2, 129112.2]]
)  # [kg m^2] paper Eq. 8
W_T0 = np.deg2rad([0.0, 3.53, 3.53])  # [rad/s] case-study tumble
Q_WT0 = np.array([0.0, 0.0, 0.0, 1.0])
PLAN_S = 120.0  # [s]
SIGMA_Q_DEG = 1.0  # [deg] 1-sigma attitude error per axis of the estimate used for the bound demo
SIGMA_W_DEG_S = 0.02  # [deg/s] 1-sigma rate error per axis


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (qpOASES prints a banner) without touching Python's sys.stdout."""
    sys.stdout.flush()
    fd = os.dup(1)
    try:
        with open(os.devnull, "w") as nul:
            os.dup2(nul.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


def w_frame_reference(cfg: TubeMpcConfig, n_steps: int):
    """Nominal W-frame reference (n_steps + N + 1, 6) and u_ref (n_steps + N, 3) of the looping plan."""
    dt, N = cfg.tube.dt_s, cfg.mpc.horizon
    t = np.arange(n_steps + N + 1) * dt
    p_T, v_T = looping_plan_T(t)
    q, w = propagate(Q_WT0, W_T0, J_ENVISAT, t, max_step_s=0.05)
    x = rerotate(p_T, v_T, q, w)
    u = cfg.tube.mass_kg * np.diff(x[:, 3:], axis=0) / dt
    return x, u


def tracking_trials(cfg, tres, n_trials, n_steps, w_max, seed=0, casadi=(), casadi_every=0):
    """Closed-loop Monte Carlo of the tube MPC; returns counts and per-step solve times."""
    d = tres.design
    N = cfg.mpc.horizon
    xr, ur = w_frame_reference(cfg, n_steps)
    rng = np.random.default_rng(seed)
    u_max = np.asarray(cfg.tube.u_max_N)
    Zdirs = np.vstack([np.eye(6), -np.eye(6), d.K, -d.K, d.S.rows()[0]])
    hZ = d.rpi.support(Zdirs)
    times, cpu = [], []
    cas_times = [[] for _ in casadi]
    cas_cpu = [[] for _ in casadi]
    diffs = [[] for _ in casadi]
    exits_S = exits_Z = viol = fallbacks = 0
    max_err = np.zeros(6)
    max_u = 0.0
    for trial in range(n_trials):
        mpc = TubeMpc(cfg, tres)
        x = xr[0].copy()
        for k in range(n_steps):
            xk, urk = xr[k : k + N + 1], ur[k : k + N]
            t0, c0 = time.perf_counter(), time.thread_time()
            o = mpc.step(k * 200_000_000, x, xk, urk)
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            if o.status != STATUS_OK:
                fallbacks += 1
            if casadi_every and (trial * n_steps + k) % casadi_every == 0:
                for c, cas in enumerate(casadi):
                    t0, c0 = time.perf_counter(), time.thread_time()
                    Zc, Vc, ok = cas.solve(x, xk, urk)
                    cas_times[c].append(time.perf_counter() - t0)
                    cas_cpu[c].append(time.thread_time() - c0)
                    if ok and o.z_plan is not None:
                        diffs[c].append(max(np.max(np.abs(Zc - o.z_plan)), np.max(np.abs(Vc - o.v_plan))))
                    else:
                        diffs[c].append(np.inf)
            u = o.u_W
            max_u = max(max_u, float(np.max(np.abs(u))))
            if np.any(np.abs(u) > u_max * (1 + 1e-9)):
                viol += 1
            w = rng.uniform(-w_max, w_max)
            x = d.A @ x + d.B @ u + w
            if o.z_plan is not None:
                e = x - o.z_plan[1]  # the true state against the tube around the planned z_1
                max_err = np.maximum(max_err, np.abs(e))
                if not d.S.contains(e):
                    exits_S += 1
                if np.any(Zdirs @ e > hZ * (1 + 1e-9)):
                    exits_Z += 1
    return dict(times=np.array(times), cpu=np.array(cpu), cas_times=[np.array(a) for a in cas_times],
                cas_cpu=[np.array(a) for a in cas_cpu], diffs=[np.array(a) for a in diffs], exits_S=exits_S,
                exits_Z=exits_Z, violations=viol, fallbacks=fallbacks, max_err=max_err, max_u=max_u)


def ucbound_demo(n_trials: int, dt: float):
    t = np.arange(0.0, PLAN_S + 1e-9, dt)
    p_T, v_T = looping_plan_T(t)
    req = UcBoundRequest(p_T, v_T, Q_WT0, W_T0, J_ENVISAT, np.deg2rad(SIGMA_Q_DEG) ** 2 * np.eye(3),
                         np.deg2rad(SIGMA_W_DEG_S) ** 2 * np.eye(3), dt_s=dt, update_period_s=1.0,
                         n_trials=n_trials, sigmas=(3.0, 2.0, 1.0), seed=1)
    t0, c0 = time.perf_counter(), time.thread_time()
    rep = uc_bound(req)
    return rep, time.perf_counter() - t0, time.thread_time() - c0


def _fmt(a):
    return "[" + ", ".join(f"{x:.4g}" for x in np.atleast_1d(a)) + "]"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="rdv bench mpc", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer tracking trials (<= 60 s on two cores)")
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    args = ap.parse_args(argv)
    # The section 4.3 example: a Target at the W origin and a 1.5 m looping plan, which leaves the JEM
    # walls, so the nominal box (a JEM placement constraint, tests/flight/test_mpc) is off here, as in
    # the CasADi models compared against.
    cfg = TubeMpcConfig(mpc=MpcConfig(nominal_box=False))
    trials = 10 if args.quick else 100
    n_steps = int(round(PLAN_S / cfg.tube.dt_s))
    uc_trials = 10_000

    r = tighten(cfg.tube, W_SEC43)
    print("== section 4.3 tightening (Q=diag(1,1,1,10,10,10), R=diag(1000)*3, dt=0.2 s, u_max=0.4 N)")
    print(f"w_max = {_fmt(W_SEC43)}  feasible={r.feasible}  action={r.action}")
    print(f"K row x = {_fmt(r.design.K[0])}" if r.design is not None else "no design")
    print(f"RPI (Rakovic 2005): s = {r.s}, alpha = {r.alpha:.5g}, eps_rel = {r.eps_rel:g}, "
          f"error bound eps_abs = {_fmt(r.eps_abs)} [m, m/s]")
    print(f"Z extent h_Z(e_j) = {_fmt(r.z_extent)}; "
          f"enforced template set S: h_S/h_Z <= {_fmt(r.template_growth)}")
    print(f"tightened input bound: U - K S = +-{_fmt(r.u_tightened)} N (enforced), "
          f"U - K Z = +-{_fmt(r.u_tightened_mrpi)} N")

    raw = tighten_with_response(cfg.tube, {float("inf"): W_RAW}, float("inf"))
    print("== raw Monte Carlo bound (paper section 4.3)")
    print(f"w_max = {_fmt(W_RAW)}  feasible={raw.feasible}  margin={raw.margin:.4g}  "
          f"U - K S = {_fmt(raw.u_tightened)} N")
    print(f"declared response: {raw.action}  ({raw.reason})")

    rep, uc_s, uc_cpu = ucbound_demo(uc_trials, cfg.tube.dt_s)
    print(f"== uncertainty bound: {uc_trials} trials, {PLAN_S:.0f} s plan, updates every 1 s, "
          f"sigma_q = {SIGMA_Q_DEG} deg, sigma_w = {SIGMA_W_DEG_S} deg/s: {uc_s:.3f} s wall, "
          f"{uc_cpu:.3f} s thread CPU")
    for s, ws, we in zip(rep.sigmas, rep.w_step, rep.w_eq11, strict=True):
        print(f"  sigma {s:>4}: stepwise w = {_fmt(ws)}   Eq.11 total = {_fmt(we)}")
    resp = tighten_with_response(cfg.tube, rep.table(), 3.0)
    print(f"  tightening at sigma 3 -> {resp.action} (sigma used {resp.sigma}; tried {resp.tried}); "
          f"{resp.reason}")

    with _quiet_stdout():
        from flight.control.mpc_casadi import CasadiMpc

        cas = CasadiMpc(r.design, cfg.mpc.horizon, cfg.mpc.terminal, "qpoases", cfg.mpc.z0_weight)
        cas.solve(*_warm_inputs(cfg))
        cas_osqp = CasadiMpc(r.design, cfg.mpc.horizon, cfg.mpc.terminal, "osqp", cfg.mpc.z0_weight)
        cas_osqp.solve(*_warm_inputs(cfg))
    cas_every = max(1, (trials * n_steps) // (60 if args.quick else 200))
    t0 = time.perf_counter()
    res = tracking_trials(cfg, r, trials, n_steps, W_SEC43, seed=2, casadi=(cas, cas_osqp),
                          casadi_every=cas_every)
    mc_s = time.perf_counter() - t0
    pm = float(np.median(res["times"]) * 1e3)
    p99 = float(np.percentile(res["times"], 99) * 1e3)
    cm, cm_o = (float(np.median(a) * 1e3) for a in res["cas_times"])
    pm_cpu = float(np.median(res["cpu"]) * 1e3)
    p99_cpu = float(np.percentile(res["cpu"], 99) * 1e3)
    cm_cpu, cm_o_cpu = (float(np.median(a) * 1e3) for a in res["cas_cpu"])
    d_q, d_o = (float(np.max(a)) if len(a) else None for a in res["diffs"])
    print(f"== tracking Monte Carlo: {trials} trials x {n_steps} steps ({mc_s:.1f} s incl. CasADi sample)")
    print(f"tube exits (S, exact) = {res['exits_S']}, exits from Z (support directions) = {res['exits_Z']}, "
          f"input violations = {res['violations']}, fallbacks = {res['fallbacks']}")
    print(f"max |x - z| = {_fmt(res['max_err'])}; max |u| = {res['max_u']:.4g} N")
    print(f"PIQP (update + solve, N={cfg.mpc.horizon}): median {pm:.3f} ms, p99 {p99:.3f} ms; "
          f"CasADi/qpOASES: median {cm:.2f} ms, CasADi/OSQP: median {cm_o:.2f} ms, "
          f"over {len(res['cas_times'][0])} solves (wall clock)")
    print(f"max solution difference to PIQP: qpOASES {d_q:.3g}, OSQP {d_o:.3g} [m, m/s, N]")
    print(f"thread CPU time: PIQP median {pm_cpu:.3f} ms, p99 {p99_cpu:.3f} ms; "
          f"CasADi/qpOASES median {cm_cpu:.2f} ms, CasADi/OSQP median {cm_o_cpu:.2f} ms; "
          f"load average at end {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    out = {
        "piqp_median_ms": round(pm, 4),
        "piqp_p99_ms": round(p99, 4),
        "casadi_median_ms": round(cm, 3),
        "speedup": round(cm / pm, 2),
        "piqp_median_cpu_ms": round(pm_cpu, 4),
        "piqp_p99_cpu_ms": round(p99_cpu, 4),
        "casadi_median_cpu_ms": round(cm_cpu, 3),
        "speedup_cpu": round(cm_cpu / pm_cpu, 2),
        "max_solution_diff": d_q,
        "casadi_osqp_median_ms": round(cm_o, 3),
        "casadi_osqp_median_cpu_ms": round(cm_o_cpu, 3),
        "speedup_vs_casadi_osqp": round(cm_o / pm, 2),
        "speedup_vs_casadi_osqp_cpu": round(cm_o_cpu / pm_cpu, 2),
        "max_solution_diff_osqp": d_o,
        "u_tightened": [round(float(x), 6) for x in r.u_tightened],
        "u_tightened_mrpi": [round(float(x), 6) for x in r.u_tightened_mrpi],
        "rpi_s": r.s,
        "rpi_alpha": r.alpha,
        "rpi_eps_abs": [float(x) for x in r.eps_abs],
        "raw_bound_feasible": raw.feasible,
        "raw_bound_margin": raw.margin,
        "raw_bound_action": raw.action,
        "tube_exits": res["exits_S"],
        "tube_exits_Z_dirs": res["exits_Z"],
        "input_violations": res["violations"],
        "fallbacks": res["fallbacks"],
        "trials": trials,
        "steps_per_trial": n_steps,
        "quick": bool(args.quick),
        "casadi_solver": cas.solver_name,
        "casadi_solves": int(len(res["cas_times"][0])),
        "ucbound_trials": uc_trials,
        "ucbound_s": round(uc_s, 3),
        "ucbound_cpu_s": round(uc_cpu, 3),
        "ucbound_action_sigma3": resp.action,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "timing_clock": "wall (perf_counter); *_cpu_ms: thread CPU time",
    }
    print(json.dumps(out))
    return 0


def _warm_inputs(cfg):
    N = cfg.mpc.horizon
    xr, ur = w_frame_reference(cfg, 1)
    return xr[0], xr[: N + 1], ur[:N]


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
