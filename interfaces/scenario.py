"""A scenario file: one YAML with a section per process plus the settings all processes share.

    name: case_study
    seed: 7              # the one random seed; each process derives its streams from it
    clock: lockstep      # or realtime
    duration_s: 300
    bus: {...}           # BusConfig (rdv run fills in per-process endpoints)
    plant: {...}         # sim_plant.config.PlantConfig
    flight: {...}        # flight.config.FlightConfig
    timing: {...}        # flight's emulated processors (timing.llp_slowdown, ...)
    ground: {...}        # ground.config.GroundConfig
    recorder: {...}      # replay.record.RecorderConfig

`base: other.yaml` (a path relative to this file) starts from that scenario: this file's
mappings are merged into the base's key by key, its other values (lists included) replace the
base's. A shortened variant then states only what it changes.

`--set a.b=value` overrides apply to the whole tree before any section is built, so a typo
in a key is reported with its dotted path.
"""

from __future__ import annotations

import argparse
import gc
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from interfaces.bus import BusConfig
from interfaces.config import ConfigError, apply_overrides, build, load_yaml, nonneg

SECTIONS = ("name", "seed", "clock", "duration_s", "bus", "plant", "flight", "timing", "ground", "recorder")
REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = REPO_ROOT / "scenarios" / "case_study.yaml"


@dataclass
class CommonConfig:
    name: str = "case_study"
    seed: int = field(default=0, metadata={"range": (0, 2**63 - 1)})
    clock: Literal["lockstep", "realtime"] = "lockstep"
    duration_s: float = field(default=300.0, metadata=nonneg("s"))
    bus: BusConfig = field(default_factory=BusConfig)


@dataclass
class Scenario:
    """The raw tree (for sections a process builds itself) and the common settings."""

    path: str
    raw: dict[str, Any]
    common: CommonConfig

    def section(self, name: str) -> dict[str, Any]:
        value = self.raw.get(name) or {}
        if not isinstance(value, dict):
            raise ConfigError(name, f"must be a mapping, got {type(value).__name__}")
        return value


def merge_tree(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over` merged into a copy of `base`: mappings key by key, anything else replaced."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge_tree(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_scenario_tree(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The scenario file's tree with its `base:` chain resolved (see the module docstring)."""
    path = Path(path).resolve()
    if path in _chain:
        raise ConfigError("base", f"{path.name} is its own base (chain: {[p.name for p in _chain + (path,)]})")
    raw = load_yaml(path)
    base = raw.pop("base", None)
    if base is None:
        return raw
    if not isinstance(base, str) or not base:
        raise ConfigError("base", f"must be a scenario file name, got {base!r} in {path.name}")
    return merge_tree(load_scenario_tree(path.parent / base, _chain + (path,)), raw)


def load_scenario(path: str | Path | None = None, overrides: list[str] | None = None) -> Scenario:
    path = Path(path) if path else DEFAULT_SCENARIO
    raw = apply_overrides(load_scenario_tree(path), overrides)
    unknown = sorted(set(raw) - set(SECTIONS))
    if unknown:
        raise ConfigError(unknown[0], f"unknown top-level section in {path.name}; allowed: {list(SECTIONS)}")
    common = build(CommonConfig, {k: raw[k] for k in ("name", "seed", "clock", "duration_s", "bus") if k in raw})
    return Scenario(str(path), raw, common)


def nonneg_seconds(text: str) -> float:
    """argparse type for a duration in seconds: a finite number >= 0, else a message naming the range."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (value >= 0.0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"{text} s is outside the allowed range [0, inf)")
    return value


def add_process_args(parser: argparse.ArgumentParser) -> None:
    """The arguments every process takes."""
    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario YAML file")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario value, e.g. --set timing.llp_slowdown=10 (repeatable)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--clock", choices=["lockstep", "realtime"], default=None, help="override the clock mode")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """Load the scenario named by the process arguments, with --set/--clock/--connect/--listen applied."""
    overrides = list(args.overrides)
    if args.clock:
        overrides.append(f"clock={args.clock}")
    scenario = load_scenario(args.scenario, overrides)
    if args.connect:
        scenario.common.bus.connect = list(args.connect)
    if args.listen:
        scenario.common.bus.listen = list(args.listen)
    scenario.common.bus.validate()
    return scenario


def freeze_startup_heap() -> None:
    """Collect once, then move everything built at start-up (imports, config, wiring) to the
    permanent generation, so the loop's cyclic collections scan only what the loop allocates.
    A full collection of the flight process's start-up heap (~136k objects) costs 60-77 ms of CPU,
    four LLP ticks of a realtime loop; after the freeze it costs under 0.1 ms."""
    gc.collect()
    gc.freeze()


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (a process main's clean stop); handlers only in the main thread."""
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    return stop
