"""`rdv run SCENARIO`: start the processes of a scenario as separate OS processes, wait, stop, summarise.

Each process gets its own loopback listen endpoint and connects to the ones started before it,
so the mesh does not depend on discovery. Output goes to a run directory
(`runs/<scenario>-<UTC time>/` by default): `session.mcap` from the recorder, one log file per
process and `summary.json`. The run ends when the plant ends (its `duration_s`), or when flight
exits; the rest are then stopped with SIGINT, and killed if they do not stop.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from interfaces.bus import free_local_endpoint
from interfaces.scenario import REPO_ROOT, load_scenario, nonneg_seconds, stop_on_signals
from interfaces.security import RunCredentials, generate_run_credentials

EXIT_CODES_HELP = """exit codes (summary.json: `outcome`, `exit_code`, and `outcome_why`):
  0  mated     the evaluation against truth succeeded (MATED, 10 s hold within 5 cm and 1 cm/s, ...)
  1  failed    ran to its end without a successful mate (never mated, MP error over tolerance,
               collision, constraint violation, ...)
  2  usage     bad arguments or scenario, refused before anything started (the field is named), or
               a process refused its configuration at start-up (it exited 2; outcome `config_error`)
  3  refused   flight declared a refusal (event MISSION_REFUSED) and there was no collision
  4  crashed   a process exited abnormally or was killed, the run hit --timeout-s or was stopped by a
               signal, no session was recorded or it is unreadable, or the evaluation errored
A crash takes precedence over the mission's outcome (its evaluation is then not trusted)."""

START_ORDER = ("recorder", "ground", "flight", "plant")
POLL_S = 0.05  # [s] how often the launcher checks whether the run has ended (it counts in the run's wall time)
# `rdv run`'s exit code per outcome (EXIT_CODES_HELP); 2 is argparse's and the processes' usage/config error.
EXIT_MATED, EXIT_FAILED, EXIT_USAGE, EXIT_REFUSED, EXIT_CRASHED = 0, 1, 2, 3, 4
EXIT_OF = {"mated": EXIT_MATED, "failed": EXIT_FAILED, "config_error": EXIT_USAGE, "refused": EXIT_REFUSED,
           "crashed": EXIT_CRASHED}  # fmt: skip
# A process's own exit codes that are no failure: 0, None (never seen: it was waited for), and rdv run's
# SIGINT stop (-SIGINT; 130 when it arrived before the process installed its handler, KeyboardInterrupt).
STOPPED_OK = (0, None, -signal.SIGINT, 128 + signal.SIGINT)


@dataclass
class RunningProcess:
    name: str
    popen: subprocess.Popen
    log_path: Path
    endpoint: str


@dataclass
class RunResult:
    run_dir: Path
    session: Path
    returncodes: dict[str, int | None] = field(default_factory=dict)
    wall_s: float = 0.0
    timed_out: bool = False  # ended by the wall-clock limit, not by itself
    stopped: bool = False  # ended by a stop signal


def _command(name: str, scenario: str, overrides: list[str], listen: str, connect: list[str],
             run_dir: Path, extra: dict[str, list[str]]) -> list[str]:
    cmd = [sys.executable, "-m", "interfaces.cli", name, "--scenario", scenario, "--listen", listen]
    for ep in connect:
        cmd += ["--connect", ep]
    for o in overrides:
        cmd += ["--set", o]
    if name == "recorder":
        cmd[3] = "record"
        cmd += ["--out", str(run_dir / "session.mcap")]
    cmd += extra.get(name, [])
    return cmd


def secure_extra(run_dir: Path, processes, extra: dict[str, list[str]] | None) -> tuple[RunCredentials, dict]:
    """Fresh credentials under `run_dir/secrets`, and each process's `--set bus.*` arguments (paths only)."""
    creds = generate_run_credentials(run_dir, [p for p in START_ORDER if p in processes])
    merged = {k: list(v) for k, v in (extra or {}).items()}
    for name, c in creds.processes.items():
        merged[name] = merged.get(name, []) + [a for o in c.overrides() for a in ("--set", o)]
    return creds, merged


def process_env() -> dict[str, str]:
    """The environment of the run's processes: this one's, unbuffered output, and one OpenBLAS thread unless
    the caller set a number. The processes do linear algebra on small matrices (3-12 rows), where OpenBLAS's
    threads only contend for the cores: on a 2-core machine at load ~2, scipy's expm of a 6 x 6 matrix took
    5.1 ms with the default threads and 12 us with one, and `rdv bench pipeline --quick` ran in 0.80x the
    wall time (RTF 3.09 -> 3.87, the same result)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


def start_processes(scenario: str, overrides: list[str], run_dir: Path, processes=START_ORDER,
                    extra: dict[str, list[str]] | None = None) -> list[RunningProcess]:
    run_dir.mkdir(parents=True, exist_ok=True)
    env = process_env()
    started: list[RunningProcess] = []
    for name in [p for p in START_ORDER if p in processes]:
        ep = free_local_endpoint()
        cmd = _command(name, scenario, overrides, ep, [p.endpoint for p in started], run_dir, extra or {})
        log_path = run_dir / f"{name}.log"
        log = open(log_path, "w")
        popen = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=str(REPO_ROOT),
                                 start_new_session=True)
        log.close()
        started.append(RunningProcess(name, popen, log_path, ep))
    return started


def stop_processes(procs: list[RunningProcess], grace_s: float = 15.0) -> dict[str, int | None]:
    """SIGINT in reverse start order (the recorder last), then SIGKILL what is left."""
    for p in reversed(procs):
        if p.popen.poll() is None:
            p.popen.send_signal(signal.SIGINT)
            try:
                p.popen.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait(timeout=5)
    return {p.name: p.popen.returncode for p in procs}


def run(scenario: str, overrides: list[str], run_dir: Path, timeout_s: float,
        processes=START_ORDER, extra: dict[str, list[str]] | None = None, secure: bool = False,
        stop: threading.Event | None = None) -> RunResult:  # fmt: skip
    """Start, wait, stop. `secure`: per-run Zenoh credentials and access control (interfaces/security.py).
    `stop`: set (by a signal handler) to end the run early; the processes are stopped all the same."""
    t0 = time.monotonic()
    creds = None
    if secure:
        creds, extra = secure_extra(run_dir, processes, extra)
    try:
        procs = start_processes(scenario, overrides, run_dir, processes, extra)
    except BaseException:
        if creds is not None:
            creds.remove_secrets()
        raise
    by_name = {p.name: p for p in procs}
    ender = by_name.get("plant") or by_name.get("flight") or procs[-1]
    ended = False
    try:
        while ender.popen.poll() is None and time.monotonic() - t0 < timeout_s and not (stop and stop.is_set()):
            if "flight" in by_name and by_name["flight"].popen.poll() is not None:
                break
            time.sleep(POLL_S)
        ended = ender.popen.poll() is not None or ("flight" in by_name and by_name["flight"].popen.poll() is not None)
    finally:
        stopped = bool(stop and stop.is_set())
        codes = stop_processes(procs)
        if creds is not None:
            creds.remove_secrets()
    return RunResult(run_dir, run_dir / "session.mcap", codes, time.monotonic() - t0,
                     timed_out=not ended and not stopped, stopped=stopped)  # fmt: skip


def summarise(result: RunResult) -> dict:
    """What a user wants first: did it run, for how long, what was published, how it ended.
    The truth-based evaluation runs as a subprocess alongside this process's pass over the
    session (two cores: the two passes overlap)."""
    summary: dict = {"run_dir": str(result.run_dir), "returncodes": result.returncodes,
                     "wall_s": round(result.wall_s, 2)}
    if not result.session.exists():
        summary["session"] = None
        summary.update(classify(summary, result))
        return summary
    from interfaces import msgs  # the reader side only needs the contract

    evaluation = _Evaluation(result.session, result.wall_s)
    counts, t_max, statuses, events, error = _overview(result.session)
    last_status = None
    ev_lines = []
    try:
        if statuses:
            last_status = msgs.MissionStatus.FromString(statuses[-1])
        for pb in events:
            ev = msgs.Event.FromString(pb)
            ev_lines.append(f"{ev.header.source}:{ev.code}: {ev.reason}")
    except Exception as exc:
        error = error or f"{type(exc).__name__}: {exc}"
    if error:
        summary["session_error"] = error
    summary.update({
        "session": str(result.session),
        "session_bytes": result.session.stat().st_size,
        "sim_time_s": t_max / 1e9,
        "messages": dict(sorted(counts.items())),
        "final_state": msgs.MissionState.Name(last_status.state) if last_status else None,
        "final_reason": last_status.reason if last_status else None,
        "events": ev_lines,
    })
    summary.update(evaluation.result())
    summary.update(classify(summary, result))
    return summary


def classify(summary: dict, result: RunResult) -> dict:
    """The run's `outcome`, `exit_code` and `outcome_why` (EXIT_CODES_HELP) from its summary so far (the
    evaluation's `success`, `refused`, `collisions`) and how its processes ended."""
    config = [f"{n} exited 2 (its configuration or arguments refused)" for n, c in result.returncodes.items()
              if c == EXIT_USAGE]  # fmt: skip
    crash = [f"{n} exited {c}" for n, c in result.returncodes.items() if c not in STOPPED_OK and c != EXIT_USAGE]
    if result.timed_out:
        crash.append(f"wall-clock limit reached after {result.wall_s:.1f} s (--timeout-s)")
    if result.stopped:
        crash.append("stopped by a signal")
    if summary.get("session") is None:
        crash.append("no session recorded")
    if summary.get("session_error"):
        crash.append(f"session unreadable: {summary['session_error']}")
    if summary.get("evaluation_error"):
        crash.append(f"evaluation failed: {summary['evaluation_error']}")
    if config:
        outcome, why = "config_error", config + crash
    elif crash:
        outcome, why = "crashed", crash
    elif summary.get("success") is True:
        outcome, why = "mated", []
    elif summary.get("refused") is True and not summary.get("collisions"):
        outcome, why = "refused", [f"flight refused: {summary.get('refusal_reason')}: {summary.get('refusal_text')}"]
    else:
        outcome, why = "failed", [str(w) for w in summary.get("why") or []]
    return {"outcome": outcome, "exit_code": EXIT_OF[outcome], "outcome_why": why}


_STATUS_SCHEMA, _EVENT_SCHEMA, _MAX_EVENTS = "rdv.v1.MissionStatus", "rdv.v1.Event", 50


def _overview(session: Path) -> tuple[dict, int, list[bytes], list[bytes], str]:
    """(messages per topic, latest publish time [ns], the MissionStatus payloads, the first 50 Event
    payloads, error). One scan of a complete file's chunks; the mcap reader for a cut file, where
    what was read before the error counts."""
    from interfaces.session_scan import scan_session

    try:
        scan = scan_session(session, schemas=(_STATUS_SCHEMA, _EVENT_SCHEMA))
    except Exception:  # noqa: BLE001 - the reader below reads what it can and says what failed
        scan = None
    if scan is not None:
        statuses = [m.data for m in scan.messages if m.schema_name == _STATUS_SCHEMA]
        events = [m.data for m in scan.messages if m.schema_name == _EVENT_SCHEMA][:_MAX_EVENTS]
        return scan.counts, scan.publish_time_max_ns, statuses[-1:], events, ""
    counts: Counter = Counter()
    statuses, events = [], []
    t_max = 0
    try:
        from mcap.reader import make_reader

        with open(session, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                counts[channel.topic] += 1
                t_max = max(t_max, message.publish_time)
                if schema.name == _STATUS_SCHEMA:
                    statuses[:] = [message.data]
                elif schema.name == _EVENT_SCHEMA and len(events) < _MAX_EVENTS:
                    events.append(message.data)
    except Exception as exc:
        return counts, t_max, statuses, events, f"{type(exc).__name__}: {exc}"
    return counts, t_max, statuses, events, ""


class _Evaluation:
    """Truth-based success fields (`replay.evaluate`), run as a subprocess: the dependency
    direction forbids interfaces from importing replay, and a subprocess keeps the launcher's
    own imports light. Started at construction; `result()` waits, and returns
    {"evaluation_error": ...} when it fails."""

    def __init__(self, session: Path, wall_s: float, timeout_s: float = 600.0):
        cmd = [sys.executable, "-m", "replay.evaluate", str(session), "--wall-s", repr(float(wall_s)), "--json"]
        self.timeout_s = timeout_s
        self.error = None
        self.popen = None
        try:
            self.popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                          cwd=str(REPO_ROOT))  # fmt: skip
        except OSError as exc:
            self.error = {"evaluation_error": f"{type(exc).__name__}: {exc}"}
        self.t0 = time.monotonic()

    def result(self) -> dict:
        if self.popen is None:
            return self.error
        try:
            remaining = max(0.0, self.timeout_s - (time.monotonic() - self.t0))
            out, err = self.popen.communicate(timeout=remaining)
        except subprocess.TimeoutExpired as exc:
            self.popen.kill()
            self.popen.communicate()
            return {"evaluation_error": f"{type(exc).__name__}: {exc}"}
        lines = [ln for ln in out.splitlines() if ln.strip()]
        if self.popen.returncode != 0 or not lines:
            return {"evaluation_error": (err or out).strip().splitlines()[-1:]}
        try:
            return json.loads(lines[-1])
        except json.JSONDecodeError as exc:
            return {"evaluation_error": f"{type(exc).__name__}: {exc}"}


def evaluate_session(session: Path, wall_s: float, timeout_s: float = 600.0) -> dict:
    """Truth-based success fields of a session (`replay.evaluate` as a subprocess, see `_Evaluation`)."""
    return _Evaluation(session, wall_s, timeout_s).result()


def write_report(session: Path, out_dir: Path, timeout_s: float = 600.0) -> Path | None:
    """PNG plots of the session (`rdv replay report`), as a subprocess like `evaluate_session`.
    Returns the report's index, or None (and says why on stderr) when it could not be written."""
    cmd = [sys.executable, "-m", "interfaces.cli", "replay", "report", str(session), "--out", str(out_dir)]
    try:
        cp = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=str(REPO_ROOT))
    except (subprocess.TimeoutExpired, OSError) as exc:
        print(f"rdv run: no report: {type(exc).__name__}: {exc}", file=sys.stderr)
        return None
    index = out_dir / "index.md"
    lacking = cp.returncode == 1 and index.exists() and "## Lacking data" in index.read_text()
    if not index.exists() or not any(out_dir.glob("*.png")) or not (cp.returncode == 0 or lacking):
        print(f"rdv run: no report: {(cp.stderr or cp.stdout).strip()[-300:]}", file=sys.stderr)
        return None
    if lacking:  # written, but a figure lacks its data (the report says which)
        print(f"rdv run: report written, lacking data: {(cp.stderr or cp.stdout).strip()[-300:]}", file=sys.stderr)
    return index


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="rdv run", description=__doc__, epilog=EXIT_CODES_HELP,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenario", nargs="?", default=str(REPO_ROOT / "scenarios" / "case_study.yaml"))
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--clock", choices=["lockstep", "realtime"], default=None)
    parser.add_argument("--out-dir", default=None, help="run directory (default runs/<name>-<UTC time>)")
    parser.add_argument("--timeout-s", type=nonneg_seconds, default=3600.0, help="wall-clock limit of the whole run")
    parser.add_argument("--processes", default=",".join(START_ORDER), help="comma-separated subset to start")
    parser.add_argument("--no-report", action="store_true", help="skip the PNG report (rdv replay report)")
    parser.add_argument("--insecure", action="store_true",
                        help="no Zenoh authentication or access control (docs/security.md)")
    args = parser.parse_args(argv)
    overrides = list(args.overrides) + ([f"clock={args.clock}"] if args.clock else [])
    scenario = load_scenario(args.scenario, overrides)  # validate before starting anything
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    run_dir = Path(args.out_dir) if args.out_dir else Path("runs") / f"{scenario.common.name}-{stamp}"
    processes = tuple(p.strip() for p in args.processes.split(",") if p.strip())
    unknown = set(processes) - set(START_ORDER)
    if unknown:
        parser.error(f"unknown process {sorted(unknown)}; choose from {list(START_ORDER)}")
    print(f"rdv run: {scenario.common.name} ({scenario.common.clock}) -> {run_dir}", flush=True)
    if not args.insecure:
        print(f"rdv run: Zenoh user/password authentication and access control on (credentials in "
              f"{run_dir / 'secrets'}, removed at the end; --insecure to turn off)", flush=True)
    stop = stop_on_signals()  # SIGINT or SIGTERM: stop every process cleanly (they run in their own sessions)
    result = run(str(Path(args.scenario).resolve()), overrides, run_dir.resolve(), args.timeout_s, processes,
                 secure=not args.insecure, stop=stop)
    if stop.is_set():
        print("rdv run: stopped by a signal; processes stopped", flush=True)
    summary = summarise(result)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "messages"}, indent=2))
    print(f"rdv run: summary in {run_dir / 'summary.json'}; session {summary.get('session')}")
    session = summary.get("session")
    if not args.no_report and session and Path(session).exists():
        index = write_report(Path(session), run_dir.resolve() / "report")
        if index is not None:
            print(f"rdv run: report (estimates vs truth, polhode, plan, tube, timing) in {index}")
    for name, code in result.returncodes.items():  # a failing process is named, with its last log line
        if code not in STOPPED_OK:
            print(f"rdv run: {name} exited {code}: {_last_line(run_dir / f'{name}.log')}", file=sys.stderr)
    print(f"rdv run: outcome {summary['outcome']} (exit {summary['exit_code']})"
          + (f": {'; '.join(summary['outcome_why'])[:500]}" if summary["outcome_why"] else ""), flush=True)
    return int(summary["exit_code"])


def _last_line(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "(no log)"
    return lines[-1][:300] if lines else "(empty log)"
