"""`rdv bench timing [--quick] [--json]`: the flight executive's timing budget with the plant over Zenoh.

Starts the plant (`rdv plant`) and flight (`rdv flight`) as separate OS processes on loopback
Zenoh, in lockstep, and watches them from a third session: the plant's truth, flight's timing
reports and events. Station keeping for `--duration-s` of sim time (60 s) at the given
slowdown (default: the scenario's, 10). The hold error is the truth distance of the Chaser
from the hold point flight chose (its HOLD_POINT event), over the run after the hold point
was set.

Last stdout line: one JSON object with `slowdown`, `misses` (per task), `max_charged_ms` (per
task), `p50_charged_ms` / `p95_charged_ms` / `p95_response_ms`, `releases`, `degraded_runs` (per
task; TimingReport v1.1), `hold_error_cm` (max over the run: truth against the hold point, which is
flight's estimate when it was taken), `hold_drift_cm` (max: truth against truth at the hold's start),
`hold_error_rms_cm`, `nav_error_rms_cm` (flight's navigation against truth), `overruns`, `skipped`, `wall_s`,
`realtime_factor`, the load average over the run (`load_1min`, from /proc/loadavg where there is one:
host CPU time inflates on a loaded machine) and the run conditions. `--mlp-cores` sets
`timing.mlp_cores`. `--quick` runs 20 s of sim time instead of 60 s.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from interfaces.convert import np3

REPO_ROOT = Path(__file__).resolve().parents[1]


@dataclass
class RunObservation:
    """What an observer saw of one plant + flight run."""

    returncodes: dict[str, int | None] = field(default_factory=dict)
    wall_s: float = 0.0
    sim_s: float = 0.0
    hold_point: np.ndarray | None = None
    hold_set_ns: int | None = None
    truth: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (t, p_WC)
    commands: list[tuple[int, float, tuple[float, ...]]] = field(default_factory=list)  # (t, rpm, openings)
    nav: dict[int, np.ndarray] = field(default_factory=dict)  # t_sample -> flight's p_WC estimate
    timing: msgs.TimingReport | None = None
    events: list[msgs.Event] = field(default_factory=list)
    states: list[int] = field(default_factory=list)
    logs: dict[str, str] = field(default_factory=dict)
    load_1min: tuple[float, float] | None = None  # /proc/loadavg's 1-minute load at the start and the end

    def hold_errors_m(self) -> np.ndarray:
        if self.hold_point is None:
            return np.array([])
        t0 = self.hold_set_ns or 0
        return np.array([np.linalg.norm(p - self.hold_point) for t, p in self.truth if t >= t0])

    def hold_drift_m(self) -> np.ndarray:
        """|truth - truth at the hold's start| while holding: how far the Chaser moved in truth, free of the
        navigation's offset when the hold point was taken (the map-based localization's bias is in it)."""
        if self.hold_point is None:
            return np.array([])
        t0 = self.hold_set_ns or 0
        held = [p for t, p in self.truth if t >= t0]
        return np.array([np.linalg.norm(p - held[0]) for p in held]) if held else np.array([])

    def nav_errors_m(self) -> np.ndarray:
        """|estimate - truth| of flight's navigation at the sample times both exist."""
        truth = dict(self.truth)
        return np.array([np.linalg.norm(p - truth[t]) for t, p in self.nav.items() if t in truth])

    def per_task(self, field_name: str) -> dict:
        if self.timing is None:
            return {}
        return {t.name: getattr(t, field_name) for t in self.timing.tasks}


def _load_1min() -> float | None:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _cmd(name: str, args: list[str]) -> list[str]:
    return [sys.executable, "-m", "interfaces.cli", name, *args]


def run_plant_and_flight(
    duration_s: float = 60.0,
    overrides: list[str] | None = None,
    plant_overrides: list[str] | None = None,
    flight_args: list[str] | None = None,
    timeout_s: float = 300.0,
    log_dir: Path | None = None,
) -> RunObservation:
    """Run `rdv plant` and `rdv flight` as OS processes in lockstep and observe them."""
    overrides = list(overrides or [])
    sets = [a for o in overrides for a in ("--set", o)]
    psets = [a for o in (plant_overrides or []) for a in ("--set", o)]
    ep = free_local_endpoint()
    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="rdv-timing-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    obs = RunObservation()
    lock = threading.Lock()
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    logs = {n: open(log_dir / f"{n}.log", "w") for n in ("plant", "flight")}  # noqa: SIM115
    plant = subprocess.Popen(
        _cmd("plant", ["--listen", ep, "--duration-s", str(duration_s), *sets, *psets]),
        stdout=logs["plant"], stderr=subprocess.STDOUT, cwd=REPO_ROOT, env=env,
    )  # fmt: skip
    procs = {"plant": plant}
    bus = None
    t_wall0 = time.monotonic()
    try:
        deadline = time.monotonic() + 30.0
        while bus is None:
            try:
                bus = open_bus(BusConfig(connect=[ep]), "ground")
            except Exception:
                if time.monotonic() > deadline or plant.poll() is not None:
                    raise
                time.sleep(0.2)

        def on_truth(m: msgs.TruthState) -> None:
            with lock:
                obs.truth.append((int(m.header.t_sample_ns), np3(m.p_WC)))
                obs.sim_s = max(obs.sim_s, m.header.t_sample_ns / 1e9)

        def on_cmd(m: msgs.PmcCommand) -> None:
            with lock:
                obs.commands.append((int(m.header.t_sample_ns), m.impeller_speed_rpm, tuple(m.nozzle_open)))

        def on_nav(m: msgs.ChaserNav) -> None:
            with lock:
                obs.nav[int(m.header.t_sample_ns)] = np3(m.p_WC)

        def on_timing(m: msgs.TimingReport) -> None:
            with lock:
                obs.timing = m

        def on_event(m: msgs.Event) -> None:
            with lock:
                obs.events.append(m)
                if m.code == "HOLD_POINT" and "p_W" in m.data:
                    obs.hold_point = np.array([float(v) for v in m.data["p_W"].split(",")])
                    obs.hold_set_ns = int(m.header.t_sample_ns)

        def on_status(m: msgs.MissionStatus) -> None:
            with lock:
                if not obs.states or obs.states[-1] != m.state:
                    obs.states.append(m.state)

        bus.subscribe("plant/truth", on_truth)
        bus.subscribe("flight/pmc_cmd", on_cmd)
        bus.subscribe("flight/timing", on_timing)
        bus.subscribe("flight/nav", on_nav)
        bus.subscribe("flight/events", on_event)
        bus.subscribe("flight/status", on_status)
        bus.wait_for_peer("plant", 30.0)
        time.sleep(0.5)  # let the subscriptions reach the plant before flight makes it start
        procs["flight"] = subprocess.Popen(
            _cmd("flight", ["--connect", ep, *sets, *(flight_args or [])]),
            stdout=logs["flight"], stderr=subprocess.STDOUT, cwd=REPO_ROOT, env=env,
        )  # fmt: skip
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and plant.poll() is None:
            time.sleep(0.1)
        obs.wall_s = time.monotonic() - t_wall0
        # flight exits once the plant stops ticking (its idle timeout); give it time for the last report
        try:
            procs["flight"].wait(timeout=20.0)
        except subprocess.TimeoutExpired:
            pass
        time.sleep(0.3)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        if bus is not None:
            bus.close()
        for f in logs.values():
            f.close()
    obs.returncodes = {n: p.returncode for n, p in procs.items()}
    obs.logs = {n: (log_dir / f"{n}.log").read_text() for n in logs}
    return obs


def summarize(obs: RunObservation, slowdown: float, duration_s: float, mode: str) -> dict:
    err = obs.hold_errors_m()
    drift = obs.hold_drift_m()
    nav = obs.nav_errors_m()
    return {
        "slowdown": slowdown,
        "misses": obs.per_task("deadline_misses"),
        "max_charged_ms": {k: v / 1e6 for k, v in obs.per_task("max_charged_ns").items()},
        "p50_charged_ms": {k: v / 1e6 for k, v in obs.per_task("p50_charged_ns").items()},
        "p95_charged_ms": {k: v / 1e6 for k, v in obs.per_task("p95_charged_ns").items()},
        "p95_response_ms": {k: v / 1e6 for k, v in obs.per_task("p95_response_ns").items()},
        "releases": obs.per_task("releases"),
        "degraded_runs": obs.per_task("degraded_runs"),
        "hold_error_cm": float(np.max(err) * 100) if err.size else None,
        "hold_error_rms_cm": float(np.sqrt(np.mean(err**2)) * 100) if err.size else None,
        "hold_drift_cm": float(np.max(drift) * 100) if drift.size else None,
        "nav_error_rms_cm": float(np.sqrt(np.mean(nav**2)) * 100) if nav.size else None,  # placeholder nav
        "overruns": obs.per_task("overruns"),
        "skipped": obs.per_task("skipped"),
        "timing_mode": mode,
        "duration_s": duration_s,
        "sim_s": obs.sim_s,
        "wall_s": round(obs.wall_s, 2),
        "realtime_factor": round(obs.sim_s / obs.wall_s, 2) if obs.wall_s > 0 else None,
        "returncodes": obs.returncodes,
        "load_1min": obs.load_1min,
        "safe_hold": any(m.code == "SAFE_HOLD" for m in obs.events),
    }


def plot(obs: RunObservation, path: Path, title: str) -> None:
    """PNG: charged time per task against budget and period; hold error over the run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.5))
    if obs.timing is not None:
        tasks = [t for t in obs.timing.tasks if t.runs > 0]
        x = np.arange(len(tasks))
        ax0.bar(x - 0.2, [t.mean_charged_ns / 1e6 for t in tasks], 0.4, label="mean charged")
        ax0.bar(x + 0.2, [t.max_charged_ns / 1e6 for t in tasks], 0.4, label="max charged")
        ax0.scatter(x, [t.budget_ns / 1e6 for t in tasks], marker="_", s=900, c="k", label="budget")
        ax0.scatter(x, [t.period_ns / 1e6 for t in tasks], marker="_", s=900, c="r", label="period")
        ax0.set_xticks(x, [f"{t.processor} {t.name}\nmiss {t.deadline_misses}" for t in tasks])
        ax0.set_yscale("log")
        ax0.set_ylabel("sim time [ms]")
        ax0.legend(fontsize=8)
        ax0.set_title(f"charged time ({obs.timing.mode}, slowdown {obs.timing.llp_slowdown:g})")
    if obs.hold_point is not None and obs.truth:
        t0 = obs.hold_set_ns or 0
        tt = np.array([t for t, _ in obs.truth if t >= t0]) / 1e9
        ax1.plot(tt, obs.hold_errors_m() * 100)
        ax1.axhline(5.0, color="r", ls="--", label="5 cm")
        ax1.set_xlabel("sim time [s]")
        ax1.set_ylabel("|p_WC - hold point| (truth) [cm]")
        ax1.legend()
        ax1.set_title("station keeping")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rdv bench timing", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 s of sim time instead of 60 s")
    ap.add_argument("--json", action="store_true", help="only the JSON line on stdout")
    ap.add_argument("--slowdown", type=float, default=10.0, help="LLP and MLP slowdown factor")
    ap.add_argument("--mode", choices=["measured", "deterministic"], default="measured")
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--mlp-cores", type=int, default=1, help="cores of the emulated MLP (timing.mlp_cores)")
    ap.add_argument("--plot", type=Path, default=None, help="write a PNG of the timing budget and hold error")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    duration = args.duration_s or (20.0 if args.quick else 60.0)
    overrides = [
        f"timing.llp_slowdown={args.slowdown}",
        f"timing.mlp_slowdown={args.slowdown}",
        f"timing.mode={args.mode}",
        f"timing.mlp_cores={args.mlp_cores}",
    ]
    load0 = _load_1min()
    obs = run_plant_and_flight(duration, overrides, plant_overrides=["plant.hazcam.enabled=false"])
    load1 = _load_1min()
    obs.load_1min = None if load0 is None or load1 is None else (load0, load1)
    out = summarize(obs, args.slowdown, duration, args.mode)
    if args.plot is not None:
        plot(obs, args.plot, f"rdv bench timing: {duration:g} s station keeping, plant + flight over Zenoh")
        out["plot"] = str(args.plot)
    if not args.json:
        print(f"plant rc {obs.returncodes.get('plant')}, flight rc {obs.returncodes.get('flight')}")
        print(f"{obs.sim_s:.1f} s sim in {obs.wall_s:.1f} s wall (load {obs.load_1min}); hold error max "
              f"{out['hold_error_cm']} cm")  # fmt: skip
        for name in out["misses"]:
            print(f"  {name:12s} misses {out['misses'][name]:4d}  charged p50 {out['p50_charged_ms'][name]:8.3f} "
                  f"p95 {out['p95_charged_ms'][name]:8.3f} max {out['max_charged_ms'][name]:8.3f} ms")  # fmt: skip
    print(json.dumps(out))
    return 0 if obs.returncodes.get("plant") == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
