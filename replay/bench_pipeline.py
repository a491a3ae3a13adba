"""`rdv bench pipeline [--quick] [--json]`: the whole case study through real processes, scored on truth.

Runs `rdv run` (plant, ground, flight, recorder as separate OS processes over loopback Zenoh,
lockstep, the emulated ARM slowdown on) on scenarios/case_study.yaml, or with `--quick` on
scenarios/case_study_short.yaml, and prints the truth-based verdict of `replay.evaluate`. The
last stdout line is one JSON object: what the run was honest about (nav_source, timing_mode, the
largest model error of the Target as built model_error_geometry_cm, the Target-position prior's error
prior_error_cm), success and outcome, mp_pos_err_cm, mp_vel_err_mm_s (against the true MP), flight's
MATED claim error, min_clearance_m, collisions, constraint_violations, deadline_misses, realtime_factor
(sim s per wall s over the whole run, process start-up included), the Chaser navigation error, mcap_bytes,
plus wall_s, sim_time_s and the reasons.

In lockstep flight computes slam and the planner on its MLP host process in parallel with the LLP
loop (`--set timing.lockstep_mlp=inline` runs them on the loop, the A/B); flight.log ends with the
loop's host time (inputs, executive wall and CPU, publish): executive wall above its CPU is mostly
the loop waiting for the host's results.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from interfaces.launch import run, summarise
from interfaces.scenario import REPO_ROOT

FIELDS = ("nav_source", "timing_mode", "model_error_geometry_cm", "prior_error_cm", "success", "outcome",
          "mp_pos_err_cm", "mp_vel_err_mm_s", "mate_claim_error_cm", "mate_claim_flagged", "min_clearance_m",
          "collisions", "constraint_violations", "deadline_misses", "realtime_factor", "nav_pos_err_cm",
          "nav_vel_err_mm_s", "tube_containment", "tube_exits", "mcap_bytes")  # fmt: skip


def run_case_study(quick: bool, out_dir: Path | None = None, overrides: list[str] | None = None,
                   timeout_s: float = 1800.0) -> dict:  # fmt: skip
    name = "case_study_short.yaml" if quick else "case_study.yaml"
    scenario = str(REPO_ROOT / "scenarios" / name)
    out = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="rdv_bench_pipeline_"))
    result = run(scenario, list(overrides or []), out.resolve(), timeout_s)
    summary = summarise(result)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="rdv bench pipeline", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the shortened case study (CI)")
    ap.add_argument("--json", action="store_true", help="only the JSON line")
    ap.add_argument("--out-dir", default=None, help="run directory (default: a temporary one)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    s = run_case_study(args.quick, Path(args.out_dir) if args.out_dir else None, args.overrides)
    line = {k: s.get(k) for k in FIELDS}
    line.update(wall_s=s.get("wall_s"), sim_time_s=s.get("sim_time_s"), final_state=s.get("final_state"),
                artifacts=s.get("artifacts"), why=s.get("why"), run_dir=s.get("run_dir"),
                scenario="case_study_short" if args.quick else "case_study")  # fmt: skip
    if not args.json:
        for k, v in line.items():
            print(f"{k}: {v}")
    print(json.dumps(line))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
