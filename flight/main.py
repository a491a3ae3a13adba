"""`rdv flight`: run the flight executive as its own process on the bus (parsing and wiring only)."""

from __future__ import annotations

import argparse
import sys
import time

from flight.config import flight_config_from_scenario
from flight.executive.executive import FlightExecutive
from flight.process import FlightProcess
from interfaces.bus import open_bus
from interfaces.config import ConfigError
from interfaces.scenario import (
    add_process_args,
    freeze_startup_heap,
    nonneg_seconds,
    scenario_from_args,
    stop_on_signals,
)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rdv flight", description="Flight executive: LLP/MLP rate groups on the bus.")
    add_process_args(ap)  # --scenario, --set, --connect, --listen, --clock
    ap.add_argument("--duration-s", type=nonneg_seconds, default=None,
                    help="sim seconds to run (default: until the plant ends)")  # fmt: skip
    ap.add_argument("--start", action="store_true", help="start the mission (IDLE -> OBSERVE) at t = 0")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        scenario = scenario_from_args(args)
        cfg = flight_config_from_scenario(scenario.raw)
    except ConfigError as exc:
        print(f"rdv flight: {exc}", file=sys.stderr)
        return 2
    if args.start:
        cfg.coordinator.auto_start = True
    executive = FlightExecutive(cfg, realtime=scenario.common.clock == "realtime", host_clock_s=time.perf_counter,
                                mlp_process=cfg.timing.lockstep_mlp == "process")  # fmt: skip
    # Before the bus announces flight (the lockstep plant starts ticking then): the MLP host's start-up
    # must not compete with the first ticks, nor outlast the plant's ack timeout.
    if not executive.wait_ready(120.0):
        print("rdv flight: the MLP host process did not start; its tasks fail (counted)", file=sys.stderr)
    stop = stop_on_signals()
    holder: dict = {}
    bus = open_bus(scenario.common.bus, "flight", sim_time_ns=lambda: holder["p"].t_ns if "p" in holder else 0)
    try:
        proc = FlightProcess(
            executive,
            bus,
            clock=scenario.common.clock,
            duration_s=args.duration_s,
            peer_timeout_s=max(120.0, scenario.common.bus.connect_timeout_s),  # the plant may start later
            stop=stop,
            log=lambda s: print(s, file=sys.stderr),
        )
        holder["p"] = proc
        freeze_startup_heap()
        return proc.run()
    finally:
        bus.close()


if __name__ == "__main__":
    raise SystemExit(main())
