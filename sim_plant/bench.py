"""`rdv bench plant [--quick] [--json]`: conservation of the Target tumble, HazCam frame cost,
and the plant's speed standalone with all sensors on.

Last stdout line: one JSON object with `energy_rel_drift`, `momentum_rel_drift` (600 s Envisat
tumble, case-study initial state), `hazcam_ms` (mean wall time per frame), `realtime_factor`
(sim seconds per wall second, plant standalone, zero commands, IMU + HazCam + localization +
truth checks on), plus the thrust model's maximum force per axis at the nominal impeller speed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from interfaces.timebase import LLP_TICK_NS

from .config import load_plant_config
from .plant import Plant
from .propulsion import PmcCommand, ThrustModel
from .tumble import TargetTumble


def tumble_drift(duration_s: float = 600.0) -> dict:
    cfg = load_plant_config({})
    tc = cfg.target
    J = np.asarray(tc.inertia_T_kgm2)
    tb = TargetTumble(J, np.asarray(tc.q_WT0), np.radians(tc.w_T0_deg_s), max_step_s=tc.max_step_s)
    from .rotations import quat_to_matrix

    def invariants():
        _, _, q, w = tb.state()
        return 0.5 * w @ J @ w, quat_to_matrix(q) @ (J @ w)

    E0, L0 = invariants()
    n = int(round(duration_s * 1e9 / LLP_TICK_NS))
    t0 = time.perf_counter()
    for k in range(1, n + 1):
        tb.step(k * LLP_TICK_NS)
    wall = time.perf_counter() - t0
    E, L = invariants()
    return {
        "energy_rel_drift": float(abs(E - E0) / E0),
        "momentum_rel_drift": float(np.linalg.norm(L - L0) / np.linalg.norm(L0)),
        "tumble_duration_s": duration_s,
        "tumble_us_per_tick": wall / n * 1e6,
    }


def plant_speed(duration_s: float) -> dict:
    plant = Plant(load_plant_config({}))
    n = int(round(duration_s * 1e9 / LLP_TICK_NS))
    zero = np.zeros(12)
    cam_wall = 0.0
    frames = 0
    render = plant.hazcam.render

    def timed_render(*a, **k):
        nonlocal cam_wall, frames
        t = time.perf_counter()
        out = render(*a, **k)
        cam_wall += time.perf_counter() - t
        frames += 1
        return out

    plant.hazcam.render = timed_render
    t0 = time.perf_counter()
    c0 = time.process_time()
    for _ in range(n):
        plant.step(plant.t_ns, PmcCommand(plant.t_ns, 2500.0, zero))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "realtime_factor": duration_s / wall,
        "realtime_factor_cpu": duration_s / cpu,  # sim s per CPU s of this process (load-independent)
        "load_avg_1min": os.getloadavg()[0],
        "hazcam_ms": cam_wall / max(frames, 1) * 1e3,
        "hazcam_frames": frames,
        "plant_duration_s": duration_s,
        "tick_ms": wall / n * 1e3,
    }


def force_limits(speed_rpm: float) -> list[float]:
    """Max force along +x, +y, +z of C with every nozzle pushing that way fully open [N]."""
    from .assets import load_astrobee

    m = ThrustModel(load_astrobee().propulsion)
    out = []
    for ax in range(3):
        u = (m.force_dirs_C[:, ax] > 0.5).astype(float)
        out.append(round(float(m.wrench_from_openings(u, speed_rpm)[ax]), 4))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rdv bench plant", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter plant run (the tumble stays 600 s)")
    ap.add_argument("--json", action="store_true", help="only the JSON line")
    args = ap.parse_args(argv)
    res = {}
    res.update(tumble_drift(600.0))
    res.update(plant_speed(20.0 if args.quick else 120.0))
    res["force_max_C_N_2500rpm"] = force_limits(2500.0)
    res["force_max_C_N_2800rpm"] = force_limits(2800.0)
    res["paper_force_C_N"] = [0.452, 0.216, 0.257]
    res["quick"] = bool(args.quick)
    if not args.json:
        e, m = res["energy_rel_drift"], res["momentum_rel_drift"]
        print(f"tumble 600 s: energy drift {e:.2e}, momentum drift {m:.2e}")
        print(f"plant: realtime factor {res['realtime_factor']:.1f}, HazCam {res['hazcam_ms']:.2f} ms/frame")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
