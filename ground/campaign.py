"""`rdv campaign`: Monte Carlo campaigns of full multi-process runs on Dask (issue 8 item 5).

    rdv campaign [--n N] [--seed S] [--spec|--config scenarios/campaign.yaml] [--scheduler ADDRESS]
                 [--workers K] [--out DIR] [--rerun CASE_ID] [--force] [--quick] [--set KEY=VALUE]

Cases. The spec (`campaign:` section, `ground.campaign_config.CampaignSpec`) randomises the
Target's tumble (w_T0: direction and magnitude), optionally its initial attitude, the Chaser's
initial position (a box around the nominal start; optionally a nominal start at a random standoff
from the Target, which flight's placement prior can be told) and the scenario seed (which the plant's
own random draws, its Target model error among them, derive from). Case i's parameters are
drawn from a generator seeded by (master seed, i) alone, always in the same order and always all
of them, so a case is re-runnable by itself (`--rerun 17`) and does not change when N changes.
Each case becomes scenario overrides (`--set plant.target.w_T0_deg_s=[...]`), so ground never
imports the plant.

Execution. Each case is one `rdv run` (its own OS processes, its own free loopback ports) in
`DIR/cases/case_NNNN/`, executed as a Dask task: on an embedded `LocalCluster` by default
(`--workers` processes, one case at a time each; a case itself runs 4 OS processes, so about
cores // 2 workers), or on a running scheduler (`--scheduler tcp://host:8786`; its workers need
this repository and the output directory at the same paths). `--workers 0` runs the cases one by
one in this process (debugging). A progress line is printed per finished case.

Outcomes. A case's directory keeps `summary.json` (written by `rdv run`), one log per process,
`run.log` (rdv run's own output) and `session.mcap`. Two outcome fields are kept apart:
- `success`: the run's own verdict, copied from summary.json's `success` key (the pipeline
  measures it against truth, `replay.evaluate`, with its reasons in `why`); empty when the
  summary has none. The campaign never invents one.
- `completed`: the run ended by itself (not by the wall-clock limit), no process failed (exit
  code 0 or stopped by SIGINT), the session is readable and rdv run exited with a mission outcome
  (0 mated, 1 failed, 3 refused; interfaces/launch.py).
`outcome` is rdv run's (mated, failed, refused, crashed, config_error); `refused` and `reason` say
whether flight declared a refusal (MISSION_REFUSED) and why. `status` is `success` / `refused` /
`failure` when `success` is known (`refused`: the run's outcome is refused), otherwise `completed` /
`incomplete`; `error` when `rdv run` did not produce a summary at all. A case `passed` when it
succeeded, or, without a verdict, completed. The success rate is over the cases that report
`success`, and again over the feasible ones (those not refused); the completion rate over all cases.
The exit code is 0 only when every case in the table passed.

Table. `DIR/campaign.json` (header, rates, one record per case) and `DIR/campaign.csv` (one row
per case: id (`case_id`, `case`), status, the headline columns `seed`, `success`, `refused`, `reason`,
`mp_pos_err_cm`, `collisions`, `nav_pos_err_cm`, `nav_vel_err_mm_s`, parameters, outcome, every
other scalar field of the run summary as `summary.<key>`, wall time, run dir and the `rdv run`
command, run from the repository root, that reproduces the case). Both are rewritten after every
finished case, so an interrupted campaign resumes: cases already in the table are skipped unless
`--force`.
The table belongs to one campaign (master seed, randomisation, base scenario content, common
overrides, processes: the `campaign_key`); a different one is refused unless `--force`, which
then starts a new table.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ground.campaign_config import (
    KEY_FLIGHT_P_WC0,
    KEY_P_WC0,
    KEY_Q_WT0,
    KEY_SEED,
    KEY_W_T0,
    PREFIX,
    CampaignSpec,
    ChaserSpec,
)
from interfaces.config import ConfigError, apply_overrides, build, load_yaml, to_dict
from interfaces.launch import EXIT_CRASHED, EXIT_FAILED, EXIT_MATED, EXIT_REFUSED, STOPPED_OK
from interfaces.scenario import REPO_ROOT, load_scenario

DEFAULT_SPEC = REPO_ROOT / "scenarios" / "campaign.yaml"
TABLE_JSON = "campaign.json"
TABLE_CSV = "campaign.csv"
STOP_GRACE_S = 120.0  # [s] after rdv run's own limit (its stop takes up to 4 x 20 s), before we stop it
OK_EXIT = STOPPED_OK  # a process stopped by rdv run's SIGINT did not fail
MISSION_EXITS = (EXIT_MATED, EXIT_FAILED, EXIT_REFUSED, None)  # rdv run measured the mission's outcome


# --------------------------------------------------------------------------- case generation


@dataclass(frozen=True)
class Case:
    """One case's randomised inputs (what goes into the scenario) and derived descriptors."""

    case_id: int
    seed: int  # the scenario's one seed
    w_T0_deg_s: tuple[float, float, float]  # [deg/s] in T
    q_WT0: tuple[float, float, float, float]  # scalar last
    p_WC0_m: tuple[float, float, float]  # [m] in W
    rate_deg_s: float  # [deg/s] |w_T0|
    chaser_offset_m: tuple[float, float, float]  # [m] p_WC0_m - nominal
    p_WC0_nominal_m: tuple[float, float, float] = (0.0, 0.75, 0.0)  # [m] in W, the nominal start
    standoff_m: float = 1.5  # [m] |p_WC0_nominal_m - the Target's nominal position|
    flight_p_WC0_m: tuple[float, float, float] | None = None  # [m] flight's placement prior; None: the scenario's

    def overrides(self) -> list[str]:
        out = [
            f"{KEY_SEED}={self.seed}",
            f"{KEY_W_T0}={_fmt_list(self.w_T0_deg_s)}",
            f"{KEY_Q_WT0}={_fmt_list(self.q_WT0)}",
            f"{KEY_P_WC0}={_fmt_list(self.p_WC0_m)}",
        ]
        if self.flight_p_WC0_m is not None:
            out.append(f"{KEY_FLIGHT_P_WC0}={_fmt_list(self.flight_p_WC0_m)}")
        return out

    def params(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("case_id")
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def _fmt_list(v) -> str:
    # fixed point, never an exponent (YAML 1.1 reads "1e-05" as a string)
    return "[" + ", ".join(f"{x:.9f}" for x in v) + "]"


def _round(v, ndigits: int = 9) -> tuple[float, ...]:
    return tuple(float(round(float(x), ndigits)) + 0.0 for x in v)  # + 0.0: no "-0.0"


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _cap_direction(axis: np.ndarray, half_angle_rad: float, u1: float, u2: float) -> np.ndarray:
    """Uniform direction in the spherical cap of the given half angle around `axis`."""
    a = _unit(axis)
    cos_t = 1.0 - u1 * (1.0 - math.cos(half_angle_rad))
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * math.pi * u2
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit(np.cross(a, helper))
    e2 = np.cross(a, e1)
    return cos_t * a + sin_t * (math.cos(phi) * e1 + math.sin(phi) * e2)


def draw_case(spec: CampaignSpec, master_seed: int, case_id: int) -> Case:
    """Case `case_id`'s parameters: a pure function of (spec, master seed, case id).

    Every draw is made for every case in a fixed order, whether the spec uses it or not, so
    switching one option (say the attitude) leaves the other parameters of each case unchanged.
    """
    if case_id < 0:
        raise ValueError(f"case id must be >= 0, got {case_id}")
    rng = np.random.default_rng([int(master_seed), int(case_id)])
    seed = int(rng.integers(0, 2**31 - 1))
    g_axis = rng.standard_normal(3)
    u_cap = rng.random(2)
    u_rate = float(rng.random())
    g_quat = rng.standard_normal(4)
    u_off = rng.random(3)
    u_standoff = float(rng.random())  # drawn last: the cases of specs without a standoff are as before

    t = spec.tumble
    if t.axis == "sphere":
        axis = _unit(g_axis)
    elif t.axis == "cone":
        axis = _cap_direction(np.asarray(t.axis_T, float), math.radians(t.cone_half_angle_deg), *u_cap)
    else:
        axis = _unit(np.asarray(t.axis_T, float))
    lo, hi = t.rate_deg_s
    rate = lo + (hi - lo) * u_rate
    w = _round(rate * axis)

    if spec.target_attitude == "uniform":
        q = _unit(g_quat)
        q = -q if q[3] < 0 else q
    else:
        q = np.array([0.0, 0.0, 0.0, 1.0])

    c = spec.chaser
    p_WT0 = np.asarray(c.p_WT0_m, float)
    if c.standoff_m is None:
        nominal = _round(c.p_WC0_nominal_m)
    else:
        lo, hi = c.standoff_m
        nominal = _round(p_WT0 + (lo + (hi - lo) * u_standoff) * _unit(np.asarray(c.direction_W, float)))
    half = np.asarray(c.offset_half_width_m, float)
    offset = _round((2.0 * u_off - 1.0) * half)
    p = _round(np.asarray(nominal) + np.asarray(offset))
    standoff = round(float(np.linalg.norm(np.asarray(nominal) - p_WT0)), 9)
    prior = nominal if c.flight_prior == "nominal" else None
    return Case(case_id, seed, w, _round(q), p, float(np.linalg.norm(w)), offset, nominal, standoff, prior)


# --------------------------------------------------------------------------- spec and keys


def load_spec(path: str | Path | None = None) -> tuple[CampaignSpec, Path]:
    path = Path(path) if path else DEFAULT_SPEC
    raw = load_yaml(path)
    unknown = sorted(set(raw) - {PREFIX})
    if unknown:
        raise ConfigError(unknown[0], f"unknown top-level section in {path.name}; allowed: ['{PREFIX}']")
    return build(CampaignSpec, raw.get(PREFIX), PREFIX), path


def scenario_path(spec: CampaignSpec, spec_path: Path) -> Path:
    p = Path(spec.scenario)
    if not p.is_absolute():
        p = spec_path.resolve().parent / p
    if not p.is_file():
        raise ConfigError(f"{PREFIX}.scenario", f"file not found: {p}")
    return p.resolve()


def campaign_key(spec: CampaignSpec, master_seed: int, scenario: Path, common: list[str]) -> str:
    """What makes two tables the same campaign: everything that decides a case's inputs."""
    blob = json.dumps(
        {
            "master_seed": master_seed,
            "tumble": to_dict(spec.tumble),
            "target_attitude": spec.target_attitude,
            "chaser": _chaser_key(spec.chaser),
            "scenario_sha256": hashlib.sha256(scenario.read_bytes()).hexdigest(),
            "overrides": common,
            "processes": sorted(spec.processes),
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _chaser_key(c: ChaserSpec) -> dict[str, Any]:
    """The Chaser randomisation as the key sees it: without the standoff fields while they are unused, so
    the tables of campaigns from before they existed keep their key (and resume)."""
    d = to_dict(c)
    if c.standoff_m is None and c.flight_prior == "scenario":
        for k in ("standoff_m", "direction_W", "p_WT0_m", "flight_prior"):
            d.pop(k)
    return d


def _display_path(p: Path) -> str:
    try:
        return str(p.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(p)


# --------------------------------------------------------------------------- one case (a Dask task)


def case_job(
    case: Case, scenario: Path, common: list[str], late: list[str], out: Path, spec: CampaignSpec
) -> dict[str, Any]:
    """Everything a worker needs to run one case (plain data: it travels to the worker)."""
    overrides = list(common) + case.overrides() + list(late)
    run_dir = out.resolve() / "cases" / f"case_{case.case_id:04d}"
    argv = [
        "run",
        str(scenario),
        "--out-dir",
        str(run_dir),
        "--timeout-s",
        f"{spec.case_timeout_s:g}",
        "--processes",
        ",".join(spec.processes),
    ]
    for o in overrides:
        argv += ["--set", o]
    shown = ["rdv", "run", _display_path(scenario), "--out-dir", _display_path(run_dir)] + argv[4:]
    return {
        "case_id": case.case_id,
        "params": case.params(),
        "argv": argv,
        "command": shlex.join(shown),
        "run_dir": str(run_dir),
        "timeout_s": spec.case_timeout_s,
        "keep_sessions": spec.keep_sessions,
    }


def run_case(job: dict[str, Any]) -> dict[str, Any]:
    """Run one case as `python -m interfaces.cli run ...` and read its summary into a table row."""
    run_dir = Path(job["run_dir"])
    if run_dir.exists():
        shutil.rmtree(run_dir)  # a rerun: the new run's files only
    run_dir.mkdir(parents=True)
    cmd = [sys.executable, "-m", "interfaces.cli", *job["argv"]]
    t0 = time.monotonic()
    killed = False
    with open(run_dir / "run.log", "w") as log:
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, cwd=str(REPO_ROOT), env=dict(os.environ, PYTHONUNBUFFERED="1")
        )
        try:
            rc = proc.wait(timeout=job["timeout_s"] + STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            killed = True
            proc.send_signal(signal.SIGINT)  # rdv run then stops its processes itself
            try:
                rc = proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait()
    wall = time.monotonic() - t0
    summary = None
    summary_path = run_dir / "summary.json"
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
        except ValueError:
            summary = None
    row = {
        "case_id": job["case_id"],
        **outcome(summary, rc, job["timeout_s"], killed, run_dir),
        "wall_s": round(wall, 2),
        "worker_host": socket.gethostname(),
        "run_dir": job["run_dir"],
        "command": job["command"],
        "params": job["params"],
    }
    if job["keep_sessions"] == "failed" and row["passed"]:
        (run_dir / "session.mcap").unlink(missing_ok=True)
    return row


def _log_tail(path: Path, n: int = 5) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(lines[-n:])


def outcome(summary: dict | None, rc: int | None, timeout_s: float, killed: bool, run_dir: Path) -> dict[str, Any]:
    """A run summary (or its absence) into the outcome fields of a row (see the module docstring)."""
    errors: list[str] = []
    if killed:
        errors.append(f"rdv run did not stop within {timeout_s + STOP_GRACE_S:g} s; interrupted")
    if summary is None:
        errors.append(f"rdv run exited {rc} without summary.json: {_log_tail(run_dir / 'run.log')}")
        return {
            "status": "error",
            "success": None,
            "outcome": None,
            "refused": None,
            "refusal_reason": None,
            "completed": False,
            "passed": False,
            "final_state": None,
            "final_reason": None,
            "why": [],
            "sim_time_s": None,
            "run_wall_s": None,
            "rdv_run_exit": rc,
            "errors": errors,
            "metrics": {},
        }
    codes = summary.get("returncodes") or {}
    for name, code in codes.items():
        if code not in OK_EXIT:
            errors.append(f"{name} exited {code}: {_log_tail(run_dir / f'{name}.log', 3)}")
    run_wall = summary.get("wall_s")
    timed_out = killed or (isinstance(run_wall, (int, float)) and run_wall >= timeout_s)
    if timed_out and not killed:
        errors.append(f"wall-clock limit {timeout_s:g} s reached")
    if summary.get("session") is None:
        errors.append("no session recorded")
    if summary.get("session_error"):
        errors.append(f"session unreadable: {summary['session_error']}")
    completed = not errors and rc in MISSION_EXITS
    if rc not in MISSION_EXITS and not errors:
        why_not = [str(w) for w in summary.get("outcome_why") or []] if rc == EXIT_CRASHED else []
        errors += [f"rdv run exited {rc}: {w}" for w in why_not] or [f"rdv run exited {rc}"]

    success = summary.get("success")
    if isinstance(success, dict):  # a verdict with its measurements
        success = success.get("success")
    if not isinstance(success, bool):
        success = None
    why = summary.get("why")  # the pipeline's reasons for its verdict
    metrics = summary_metrics(summary)
    refused = summary.get("refused") if isinstance(summary.get("refused"), bool) else None
    if success is not None:
        status = "success" if success else ("refused" if summary.get("outcome") == "refused" else "failure")
        passed = success
    else:
        status, passed = ("completed" if completed else "incomplete"), completed
    return {
        "status": status,
        "success": success,
        "outcome": summary.get("outcome"),
        "refused": refused,
        "refusal_reason": summary.get("refusal_reason"),
        "completed": completed,
        "passed": passed,
        "final_state": summary.get("final_state"),
        "final_reason": summary.get("final_reason"),
        "why": [str(w) for w in why] if isinstance(why, list) else ([str(why)] if why else []),
        "sim_time_s": summary.get("sim_time_s"),
        "run_wall_s": run_wall,
        "rdv_run_exit": rc,
        "errors": errors,
        "metrics": metrics,
    }


NOT_METRICS = {
    "run_dir",
    "session",
    "session_error",
    "final_state",
    "final_reason",
    "sim_time_s",
    "wall_s",
    "returncodes",
    "messages",
    "events",
    "why",
    "outcome_why",
}


def summary_metrics(summary: dict[str, Any]) -> dict[str, Any]:
    """The run summary's other scalar fields (and lists of scalars), one level of mappings flattened (`a.b`).

    Whatever measurements the pipeline adds to summary.json (errors at the MP, clearance,
    violations, deadline misses) thus reach the table without the campaign knowing them.
    """
    out: dict[str, Any] = {}
    for k, v in summary.items():
        if k in NOT_METRICS:
            continue
        if isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items() if _plain(vv) and not (k == kk == "success")})
        elif _plain(v) and k != "success":
            out[k] = v
    return out


def _scalar(v: Any) -> bool:
    return v is None or isinstance(v, (bool, int, float, str))


def _plain(v: Any) -> bool:
    return _scalar(v) or (isinstance(v, list) and all(_scalar(x) for x in v))


# --------------------------------------------------------------------------- the table


def load_table(out: Path) -> dict[str, Any] | None:
    p = Path(out) / TABLE_JSON
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except ValueError as exc:
        raise ConfigError(str(p), f"campaign table is not valid JSON ({exc}); move it away or use --force") from None


def rates(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts and rates of the table; `refused` is rdv run's outcome (a refusal without a collision), and the
    feasible cases are the measured ones that were not refused."""
    measured = [r for r in rows if r.get("success") is not None]
    n_ok = sum(1 for r in measured if r["success"])
    refused = [r for r in measured if r.get("outcome") == "refused"]
    n_feasible = len(measured) - len(refused)
    n_comp = sum(1 for r in rows if r.get("completed"))
    walls = [r["wall_s"] for r in rows if isinstance(r.get("wall_s"), (int, float))]
    return {
        "n_cases": len(rows),
        "n_success_measured": len(measured),
        "n_success": n_ok,
        "success_rate": round(n_ok / len(measured), 4) if measured else None,
        "n_refused": len(refused),
        "refusal_reasons": dict(sorted(Counter(str(r.get("refusal_reason")) for r in refused).items())),
        "n_feasible": n_feasible,
        "success_rate_feasible": round(n_ok / n_feasible, 4) if n_feasible else None,
        "n_completed": n_comp,
        "completion_rate": round(n_comp / len(rows), 4) if rows else None,
        "n_passed": sum(1 for r in rows if r.get("passed")),
        "by_status": dict(sorted(Counter(str(r.get("status")) for r in rows).items())),
        "failed_case_ids": [r["case_id"] for r in rows if not r.get("passed")],
        "wall_s_mean": round(float(np.mean(walls)), 2) if walls else None,
        "wall_s_max": round(float(np.max(walls)), 2) if walls else None,
    }


CSV_HEAD = (
    "case_id",
    "status",
    "outcome",
    "success",
    "completed",
    "final_state",
    "final_reason",
    "why",
    "sim_time_s",
    "wall_s",
    "run_wall_s",
)
CSV_PARAMS = (
    "seed",
    "rate_deg_s",
    "w_T0_deg_s",
    "q_WT0",
    "p_WC0_m",
    "chaser_offset_m",
    "standoff_m",
    "p_WC0_nominal_m",
)
CSV_TAIL = ("errors", "rdv_run_exit", "worker_host", "run_dir", "command")
# The headline columns issue 21 names (after case_id): column -> (where in the row, key); the summary's
# own copies stay in their `summary.<key>` columns too.
CSV_HEADLINE = {
    "case": ("row", "case_id"),
    "seed": ("params", "seed"),
    "success": ("row", "success"),
    "refused": ("row", "refused"),
    "reason": ("row", "refusal_reason"),
    "mp_pos_err_cm": ("metrics", "mp_pos_err_cm"),
    "collisions": ("metrics", "collisions"),
    "nav_pos_err_cm": ("metrics", "nav_pos_err_cm"),
    "nav_vel_err_mm_s": ("metrics", "nav_vel_err_mm_s"),
}


def write_table(out: Path, header: dict[str, Any], rows_by_id: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """Rewrite campaign.json and campaign.csv (atomically each); returns the rates."""
    rows = [rows_by_id[k] for k in sorted(rows_by_id)]
    stats = rates(rows)
    doc = {"campaign": header, "rates": stats, "cases": rows}
    _atomic_write(out / TABLE_JSON, json.dumps(doc, indent=1))
    metric_keys = sorted({k for r in rows for k in r.get("metrics", {})})
    head = [c for c in CSV_HEAD if c not in CSV_HEADLINE]
    params = [c for c in CSV_PARAMS if c not in CSV_HEADLINE]
    cols = head[:1] + list(CSV_HEADLINE) + head[1:] + params + [f"summary.{k}" for k in metric_keys] + list(CSV_TAIL)
    tmp = out / (TABLE_CSV + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            rec = {c: _cell(r.get(c)) for c in head + list(CSV_TAIL)}
            rec.update({c: _cell(r["params"].get(c)) for c in params})
            src = {"row": r, "params": r["params"], "metrics": r.get("metrics", {})}
            rec.update({c: _cell(src[where].get(k)) for c, (where, k) in CSV_HEADLINE.items()})
            rec.update({f"summary.{k}": _cell(r.get("metrics", {}).get(k)) for k in metric_keys})
            w.writerow(rec)
    os.replace(tmp, out / TABLE_CSV)
    return stats


def _cell(v: Any) -> Any:
    if v is None or v == []:
        return ""
    if isinstance(v, list):
        return "; ".join(str(x) for x in v) if v and isinstance(v[0], str) else json.dumps(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- the campaign


def default_workers() -> int:
    return max(1, (os.cpu_count() or 2) // 2)  # a case keeps about two cores busy


def run_campaign(
    spec: CampaignSpec,
    spec_path: Path,
    out: Path,
    n: int | None = None,
    master_seed: int | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    rerun: list[int] | None = None,
    force: bool = False,
    quick: bool = False,
    extra_overrides: list[str] | None = None,
    log=print,
) -> dict[str, Any]:
    """Draw, run (skipping what the table already has) and tabulate; returns the JSON document."""
    master_seed = spec.seed if master_seed is None else master_seed
    n = n if n is not None else (spec.quick.n if quick else spec.n)
    scenario = scenario_path(spec, spec_path)
    common = list(spec.overrides) + (list(spec.quick.overrides) if quick else [])
    late = list(extra_overrides or [])
    # validate the base scenario with every override before starting anything
    probe = draw_case(spec, master_seed, 0)
    load_scenario(scenario, common + probe.overrides() + late)

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = campaign_key(spec, master_seed, scenario, common + late)
    header = {
        "campaign_key": key,
        "master_seed": master_seed,
        "spec": _display_path(spec_path),
        "scenario": _display_path(scenario),
        "quick": quick,
        "overrides": common,
        "late_overrides": late,
        "randomisation": {
            "tumble": to_dict(spec.tumble),
            "target_attitude": spec.target_attitude,
            "chaser": to_dict(spec.chaser),
        },
        "processes": list(spec.processes),
        "case_timeout_s": spec.case_timeout_s,
    }
    table = load_table(out)
    rows: dict[int, dict[str, Any]] = {}
    if table is not None:
        old_key = table.get("campaign", {}).get("campaign_key")
        if old_key == key:
            rows = {int(r["case_id"]): r for r in table.get("cases", [])}
        elif not force:
            raise ConfigError(
                str(out / TABLE_JSON),
                f"holds another campaign (key {old_key}, this one {key}: "
                "different seed, randomisation, scenario or overrides); use another --out, or "
                "--force to start a new table",
            )
        else:
            log(f"[campaign] {out / TABLE_JSON} held another campaign ({old_key}); starting a new table")

    ids = sorted(set(rerun)) if rerun else list(range(n))
    todo = [i for i in ids if rerun or force or i not in rows]
    skipped = len(ids) - len(todo)
    jobs = [case_job(draw_case(spec, master_seed, i), scenario, common, late, out, spec) for i in todo]
    k = default_workers() if workers is None else workers
    where = f"scheduler {scheduler}" if scheduler else ("this process" if k == 0 else f"LocalCluster, {k} workers")
    log(
        f"[campaign] {len(ids)} cases (master seed {master_seed}, key {key}); {skipped} already in the table, "
        f"{len(todo)} to run on {where}; table {out / TABLE_CSV}"
    )
    stats = write_table(out, header, rows)
    if jobs:
        stats = _execute(jobs, scheduler, k, out, header, rows, log)
    log(_rate_line(stats))
    return {"campaign": header, "rates": stats, "cases": [rows[i] for i in sorted(rows)]}


def _execute(jobs, scheduler, workers, out, header, rows, log) -> dict[str, Any]:
    t0 = time.monotonic()
    stats: dict[str, Any] = {}

    def done(row: dict[str, Any], n_done: int) -> None:
        nonlocal stats
        rows[row["case_id"]] = row
        stats = write_table(out, header, rows)
        el = time.monotonic() - t0
        left = el / n_done * (len(jobs) - n_done)
        note = (row["errors"] or row.get("why") or [""])[0]
        err = f"; {note[:160]}" if note else ""
        log(
            f"[campaign] {n_done}/{len(jobs)} case {row['case_id']}: {row['status']} "
            f"(final state {row['final_state']}, sim {row['sim_time_s']} s, wall {row['wall_s']} s){err}; "
            f"{el:.0f} s elapsed, ~{left:.0f} s to go"
        )

    if not scheduler and workers == 0:
        for i, job in enumerate(jobs, 1):
            done(run_case(job), i)
        return stats

    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(cluster)
    try:
        futs = {
            client.submit(
                run_case, job, key=f"campaign-{header['campaign_key']}-case-{job['case_id']}", pure=False, retries=0
            ): job
            for job in jobs
        }
        for n_done, fut in enumerate(as_completed(futs), 1):
            job = futs[fut]
            try:
                row = fut.result()
            except Exception as exc:  # the task itself failed (worker lost, ...): a row all the same
                row = {
                    "case_id": job["case_id"],
                    **outcome(None, None, job["timeout_s"], False, Path(job["run_dir"])),
                    "wall_s": None,
                    "worker_host": None,
                    "run_dir": job["run_dir"],
                    "command": job["command"],
                    "params": job["params"],
                }
                row["errors"] = [f"task failed: {type(exc).__name__}: {exc}"]
            done(row, n_done)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return stats


def _rate_line(s: dict[str, Any]) -> str:
    if s.get("success_rate") is None:
        succ = f"success rate: not measured (0 of {s['n_cases']} runs report `success`)"
    else:
        succ = f"success rate {s['success_rate']:.1%} ({s['n_success']}/{s['n_success_measured']})"
        if s.get("n_refused"):
            feas = "n/a" if s["success_rate_feasible"] is None else f"{s['success_rate_feasible']:.1%}"
            succ += (
                f"; refused {s['n_refused']} {s['refusal_reasons']}; over the feasible (not refused) "
                f"{feas} ({s['n_success']}/{s['n_feasible']})"
            )
        else:
            succ += "; refused 0"
    comp = "" if s.get("completion_rate") is None else f"completed {s['n_completed']}/{s['n_cases']}"
    failed = s.get("failed_case_ids") or []
    tail = f"; not passed: {failed[:20]}{' ...' if len(failed) > 20 else ''}" if failed else ""
    return f"[campaign] {succ}; {comp}; mean wall {s.get('wall_s_mean')} s per case{tail}"


def _case_ids(texts: list[str]) -> list[int]:
    out = []
    for t in texts:
        for part in t.split(","):
            part = part.strip()
            if not part:
                continue
            if not part.isdigit():
                raise ConfigError("--rerun", f"case id {part!r} is not a non-negative integer")
            out.append(int(part))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="rdv campaign",
        description=__doc__.split("\n")[0],
        epilog="Outcome fields and resume rules: see ground/campaign.py.",
    )
    ap.add_argument("--n", type=int, help="number of cases (default: the spec's n, or quick.n with --quick)")
    ap.add_argument("--seed", type=int, help="master seed (default: the spec's seed)")
    ap.add_argument(
        "--spec",
        "--config",
        dest="spec",
        default=str(DEFAULT_SPEC),
        help="randomisation spec YAML (a `campaign:` section), e.g. scenarios/campaign_heldout.yaml",
    )
    ap.add_argument(
        "--scenario", help="base scenario YAML instead of the spec's (e.g. scenarios/case_study_short.yaml)"
    )
    ap.add_argument("--scheduler", help="Dask scheduler address; default: an embedded LocalCluster")
    ap.add_argument("--workers", type=int, help="LocalCluster workers (default: spec, else cores // 2; 0: serial)")
    ap.add_argument("--out", help="output directory (default runs/campaign[-quick]-s<seed>)")
    ap.add_argument(
        "--rerun",
        action="append",
        default=[],
        metavar="CASE_ID",
        help="run exactly these cases again (repeatable or comma-separated), replacing their rows",
    )
    ap.add_argument("--force", action="store_true", help="re-run cases already in the table")
    ap.add_argument("--quick", action="store_true", help="the spec's quick mode: few cases, short scenario")
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override for every case, applied last (e.g. duration_s=30)",
    )
    ap.add_argument("--list", action="store_true", help="print the cases' parameters and commands; run nothing")
    args = ap.parse_args(argv)
    try:
        spec, spec_path = load_spec(args.spec)
        if args.scenario:
            spec = replace(spec, scenario=str(Path(args.scenario).resolve()))
        if args.n is not None and args.n < 1:
            raise ConfigError("--n", f"must be >= 1, got {args.n}")
        if args.workers is not None and args.workers < 0:
            raise ConfigError("--workers", f"must be >= 0, got {args.workers}")
        if args.seed is not None and args.seed < 0:
            raise ConfigError("--seed", f"must be >= 0, got {args.seed}")
        apply_overrides({}, args.overrides)  # syntax check with the key named
        rerun = _case_ids(args.rerun)
        seed = spec.seed if args.seed is None else args.seed
        out = Path(args.out) if args.out else Path("runs") / f"campaign{'-quick' if args.quick else ''}-s{seed}"
        if args.list:
            scenario = scenario_path(spec, spec_path)
            common = list(spec.overrides) + (list(spec.quick.overrides) if args.quick else [])
            n = args.n or (spec.quick.n if args.quick else spec.n)
            for i in rerun or range(n):
                job = case_job(draw_case(spec, seed, i), scenario, common, args.overrides, out, spec)
                print(json.dumps({"case_id": i, **job["params"], "command": job["command"]}))
            return 0
        workers = args.workers if args.workers is not None else spec.workers
        doc = run_campaign(
            spec,
            spec_path,
            out,
            n=args.n,
            master_seed=seed,
            scheduler=args.scheduler,
            workers=workers,
            rerun=rerun,
            force=args.force,
            quick=args.quick,
            extra_overrides=args.overrides,
        )
    except ConfigError as exc:
        print(f"rdv campaign: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"out": str(out), **doc["rates"]}))
    return 0 if not doc["rates"]["failed_case_ids"] else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
