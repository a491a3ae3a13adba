"""`rdv plant`: run the plant as its own process on the bus (argument parsing and wiring only)."""

from __future__ import annotations

import argparse
import sys

from interfaces.bus import open_bus
from interfaces.config import ConfigError
from interfaces.scenario import (
    add_process_args,
    freeze_startup_heap,
    nonneg_seconds,
    scenario_from_args,
    stop_on_signals,
)

from .config import load_plant_config
from .plant import Plant
from .process import PlantProcess


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rdv plant", description="Simulated plant: truth physics and sensors.")
    add_process_args(ap)  # --scenario, --set, --connect, --listen, --clock
    ap.add_argument("--standalone", action="store_true", help="no flight: zero commands, no lockstep")
    ap.add_argument("--duration-s", type=nonneg_seconds, default=None, help="sim seconds to run (default: scenario)")
    ap.add_argument("--ack-timeout-s", type=nonneg_seconds, default=10.0, help="lockstep wait for flight's TickAck [s]")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        scenario = scenario_from_args(args)
        data = dict(scenario.section("plant"))
        data.setdefault("seed", scenario.common.seed)  # the scenario's one seed, unless overridden
        cfg = load_plant_config(data)
    except ConfigError as exc:
        print(f"rdv plant: {exc}", file=sys.stderr)
        return 2
    duration = scenario.common.duration_s if args.duration_s is None else args.duration_s
    plant = Plant(cfg)
    stop = stop_on_signals()
    bus = open_bus(scenario.common.bus, "plant", sim_time_ns=lambda: plant.t_ns)
    try:
        proc = PlantProcess(
            plant,
            bus,
            clock=scenario.common.clock,
            standalone=args.standalone,
            duration_s=duration,
            ack_timeout_s=args.ack_timeout_s,
            peer_timeout_s=scenario.common.bus.connect_timeout_s or 30.0,
            stop=stop,
            log=lambda s: print(s, file=sys.stderr),
        )
        freeze_startup_heap()
        return proc.run()
    finally:
        bus.close()


if __name__ == "__main__":
    raise SystemExit(main())
