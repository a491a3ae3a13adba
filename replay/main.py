"""`rdv replay SESSION.mcap`: re-publish a recorded session onto Zenoh, at its recorded pace or faster.

Messages go out on their recorded keys with their recorded payloads (sequence numbers and
times as recorded), paced by their publish (sim) times divided by `--speed`; `--speed 0` sends
as fast as possible. `--topics` keeps only keys matching any of the given glob patterns (e.g.
`'*/plant/*'`). A replay clock (`rdv/@v1/replay/clock`) ticks the session's sim time as it goes.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import sys
import time
from pathlib import Path

from interfaces import msgs
from interfaces.bus import BusConfig, open_bus
from interfaces.topics import topic_for_key
from replay.mcap_io import read_session, salvage
from replay.rerun import COMPONENTS


def select(records, patterns: list[str] | None):
    for r in records:
        if not patterns or any(fnmatch.fnmatch(r.topic, p) for p in patterns):
            yield r


def republish(path: str | Path, bus_cfg: BusConfig, speed: float = 1.0, patterns: list[str] | None = None,
              wall_clock=time.monotonic, sleep=time.sleep) -> dict:
    """Send a session's messages; returns counts. The clocks are passed in (tests pass fakes)."""
    try:
        records = list(read_session(path))
    except Exception:
        records = salvage(path).messages  # a cut recording still replays up to its last chunk
    records.sort(key=lambda r: (r.publish_time_ns, r.log_time_ns))
    bus = open_bus(bus_cfg, "replay")
    sent, skipped = 0, 0
    raw_pubs: dict[str, object] = {}
    clock = bus.publisher("replay/clock")
    try:
        time.sleep(0.5)  # let subscribers' routes establish
        t0_wall = wall_clock()
        t0_sim = records[0].publish_time_ns if records else 0
        last_tick_ns = None
        for r in select(records, patterns):
            if topic_for_key(r.topic) is None or r.schema_name not in msgs.SPECS:
                skipped += 1
                continue
            if speed > 0:
                due = t0_wall + (r.publish_time_ns - t0_sim) / 1e9 / speed
                delay = due - wall_clock()
                if delay > 0:
                    sleep(delay)
            pub = raw_pubs.get(r.topic)
            if pub is None:
                pub = raw_pubs[r.topic] = bus.raw_publisher(r.topic)
            pub.put(r.payload())
            sent += 1
            if last_tick_ns is None or r.publish_time_ns - last_tick_ns >= 16_000_000:
                last_tick_ns = r.publish_time_ns
                clock.put(msgs.ClockTick(t_ns=r.publish_time_ns, dt_ns=16_000_000), t_pub_ns=r.publish_time_ns)
        time.sleep(0.3)
    finally:
        bus.close()
    return {"sent": sent, "skipped": skipped, "records": len(records)}


def _rerun(component: str, session: str) -> int:
    from replay.rerun import run_component

    if not Path(session).is_file():
        print(f"rdv replay: session file not found: {session}", file=sys.stderr)
        return 2
    try:
        res = run_component(component, session)
    except (ValueError, msgs.DecodeError) as exc:
        print(f"rdv replay: {exc}", file=sys.stderr)
        return 2
    print(f"rdv replay --run {component}: {res.identical} of {res.compared} outputs identical "
          f"({res.recorded} recorded, {res.produced} re-run); largest differences: attitude "
          f"{res.max_att_diff_deg:.3g} deg, rate {res.max_rate_diff_deg_s:.3g} deg/s, "
          f"position {res.max_pos_diff_m:.3g} m")
    for note in res.notes:
        print(f"  {note}")
    print(json.dumps(res.as_dict()))
    return 0 if res.reproduced else 1


def main(argv: list[str]) -> int:
    if argv[:1] == ["export"]:
        from replay.export_rerun import main as export_main

        return export_main(argv[1:])
    if argv[:1] == ["gains"]:
        from replay.gains import main as gains_main

        return gains_main(argv[1:])
    if argv[:1] == ["report"]:
        from replay.report import main as report_main

        return report_main(argv[1:])
    parser = argparse.ArgumentParser(prog="rdv replay", description=__doc__,
                                     epilog="also: rdv replay export SESSION --rerun OUT.rrd; "
                                            "rdv replay report SESSION; rdv replay gains SESSION [--R ...]")
    parser.add_argument("session", help="MCAP session file")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="N times faster than recorded; 0 = as fast as possible")
    parser.add_argument("--topics", action="append", default=[], metavar="GLOB",
                        help="key patterns to keep (repeatable)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--run", choices=COMPONENTS, default=None, metavar="COMPONENT",
                        help=f"instead of re-publishing, re-run a flight component on the recorded inputs and compare "
                             f"its outputs with the recorded ones ({', '.join(COMPONENTS)}); exit 1 on a difference")
    args = parser.parse_args(argv)
    if args.run is not None:
        return _rerun(args.run, args.session)
    if args.speed < 0:
        parser.error("--speed must be >= 0")
    counts = republish(args.session, BusConfig(connect=args.connect, listen=args.listen), args.speed, args.topics)
    print(f"rdv replay: {counts}")
    return 0
