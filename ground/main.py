"""`rdv ground`: the ground process (uncertainty-bound service, mission commands), and `rdv ground lut build`."""

from __future__ import annotations

import argparse
import time

from interfaces.bus import open_bus
from interfaces.config import build
from interfaces.scenario import (
    add_process_args,
    freeze_startup_heap,
    nonneg_seconds,
    scenario_from_args,
    stop_on_signals,
)


def main(argv: list[str]) -> int:
    if argv[:2] == ["lut", "build"]:
        from ground.lut_build import cli

        return cli(argv[2:])
    parser = argparse.ArgumentParser(prog="rdv ground", description=__doc__,
                                     epilog="rdv ground lut build --help: the offline LUT build")
    add_process_args(parser)
    parser.add_argument("--duration-s", type=nonneg_seconds, default=None, help="stop after this many wall seconds")
    args = parser.parse_args(argv)
    scenario = scenario_from_args(args)

    from ground.config import GroundConfig
    from ground.process import GroundProcess
    from ground.ucbound import UcBoundService
    from ground.ucbound_wire import UcBoundServer

    cfg = build(GroundConfig, scenario.section("ground"), "ground")
    stop = stop_on_signals()
    sim_time = [-1]
    bus = open_bus(scenario.common.bus, "ground", sim_time_ns=lambda: sim_time[0])
    server = UcBoundServer(UcBoundService(cfg.ucbound.max_trials, cfg.ucbound.cache_size), time.monotonic)
    proc = GroundProcess(bus, cfg, server, sim_time)
    bus.start_heartbeat()
    freeze_startup_heap()
    print("rdv ground: serving ground/ucbound, mission script", cfg.mission, flush=True)
    stop.wait(args.duration_s)
    proc.close()
    bus.close()
    return 0
