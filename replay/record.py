"""`rdv record`: write every `rdv/**` message on the bus to an MCAP session file.

The Zenoh callback only queues (key, payload, receive time); a writer thread drains the queue
into MCAP and closes a chunk at least every `flush_period_s`, so a crash of the recorder loses
at most about that much data, and the salvage reader recovers the rest.
"""

from __future__ import annotations

import argparse
import dataclasses
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from interfaces import msgs
from interfaces.bus import SOFTWARE_VERSION, Bus, open_bus
from interfaces.config import build, pos
from interfaces.msgs import MAJOR
from interfaces.scenario import (
    add_process_args,
    freeze_startup_heap,
    nonneg_seconds,
    scenario_from_args,
    stop_on_signals,
)
from interfaces.topics import PREFIX, topic
from replay.mcap_io import SessionWriter, session_metadata_from_config


@dataclass
class RecorderConfig:
    out: str = "session.mcap"
    flush_period_s: float = field(default=0.5, metadata=pos("s"))   # chunk closed at least this often
    chunk_size_bytes: int = field(default=1 << 20, metadata={"range": (1024, 1 << 30)})
    compression: str = field(default="zstd", metadata={"choices": ("zstd", "lz4", "none")})
    key_expr: str = f"{PREFIX}/@v{MAJOR}/**"  # a verbatim @v chunk: wildcards never cross it
    # The recorder's Zenoh links: samples wait in its queue holding their receive batch, so small
    # batches from a deep pool (recycled, not allocated and zeroed per batch; docs/bus.md).
    link_batch_bytes: int = field(default=8192, metadata={"range": (0, 65535), "units": "B"})
    link_rx_pool_bytes: int = field(default=4 << 20, metadata={"range": (0, 1 << 30), "units": "B"})


class Recorder:
    """Bus -> MCAP. Input: raw samples of `key_expr`. Output: the session file. Counts what it wrote.

    Samples wait in a Zenoh FIFO channel; one writer thread pulls them, writes them, and closes
    the MCAP chunk at least every `flush_period_s` so a crash loses at most about that much.
    """

    def __init__(self, bus: Bus, cfg: RecorderConfig, metadata: dict[str, str]):
        self.cfg = cfg
        self._writer = SessionWriter(cfg.out, metadata, chunk_size=cfg.chunk_size_bytes,
                                     compression=cfg.compression)
        self._stop = threading.Event()
        self.artifacts: dict[str, str] = {}  # ground artifact -> hash, from flight's MissionStatus
        self._status_key = topic("flight/status").key
        self._sub = bus.subscribe_raw_channel(cfg.key_expr)
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last_flush = time.monotonic()
        w = self._writer
        try_recv = self._sub.try_recv
        while True:
            n = 0
            while n < 10_000:
                try:
                    sample = try_recv()
                except Exception:  # the subscriber was undeclared: nothing more will come
                    sample = None
                if sample is None:
                    break
                key, payload = str(sample.key_expr), sample.payload.to_bytes()
                w.write_payload(key, payload, time.time_ns())
                if key == self._status_key:
                    self._note_artifacts(payload)
                n += 1
            now = time.monotonic()
            if now - last_flush >= self.cfg.flush_period_s:
                w.flush()
                last_flush = now
            if not n:
                if self._stop.is_set():
                    break
                time.sleep(0.002)

    def _note_artifacts(self, payload: bytes) -> None:
        try:
            text = msgs.decode(payload, msgs.MissionStatus).content_hashes
        except msgs.DecodeError:
            return  # written as it came; the file's reader rejects and counts it
        for item in filter(None, text.split(";")):
            name, _, digest = item.partition("=")
            if name and digest:
                self.artifacts[name] = digest

    @property
    def written(self) -> int:
        return self._writer.messages

    @property
    def rejected(self) -> int:
        return self._writer.rejected

    def close(self) -> None:
        """Drain what is queued, then finish the file (summary and footer)."""
        self._stop.set()
        self._thread.join()
        if self.artifacts:  # DESIGN: the hashes of the ground artifacts flight used, in the MCAP metadata
            self._writer.add_metadata("ground_artifacts", self.artifacts)
        self._writer.close()


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="rdv record", description=__doc__)
    add_process_args(parser)
    parser.add_argument("--out", help="session file (default: recorder.out of the scenario)")
    parser.add_argument("--duration-s", type=nonneg_seconds, default=None, help="stop after this many wall seconds")
    args = parser.parse_args(argv)
    scenario = scenario_from_args(args)
    cfg = build(RecorderConfig, scenario.section("recorder"), "recorder")
    if args.out:
        cfg.out = args.out
    Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
    metadata = session_metadata_from_config(scenario.raw, scenario.common.seed, SOFTWARE_VERSION)
    metadata["scenario"] = scenario.path
    stop = stop_on_signals()
    bus_cfg = dataclasses.replace(scenario.common.bus, batch_bytes=cfg.link_batch_bytes,
                                  rx_pool_bytes=cfg.link_rx_pool_bytes)
    bus = open_bus(bus_cfg, "recorder")
    recorder = Recorder(bus, cfg, metadata)
    bus.start_heartbeat()
    freeze_startup_heap()
    print(f"rdv record: writing {cfg.out}", flush=True)
    stop.wait(args.duration_s)
    recorder.close()
    bus.close()
    print(f"rdv record: {recorder.written} messages written, {recorder.rejected} rejected -> {cfg.out}", flush=True)
    return 0
