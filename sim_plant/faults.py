"""Sensor fault injection in the plant (issue 9): dropped HazCam frames, a stuck IMU, NaN bursts,
delayed sensor messages. Configured by `plant.faults` (`FaultsConfig`); off by default.

`SensorFaults.apply(out)` takes the plant's true sensor outputs of one tick and returns the
tick's outputs as the faulty hardware would deliver them:
  - HazCam drop: each frame inside the drop window is lost with probability `hazcam_drop_p`;
  - stuck IMU: from `imu_stuck_at_s` for `imu_stuck_for_s` every IMU sample repeats the values
    of the last good sample (with the current stamp: the sensor keeps ticking, its data freezes);
  - NaN bursts: at each time in `nan_burst_at_s`, `nan_burst_ticks` consecutive samples of the
    sensors in `nan_sensors` carry NaN values;
  - delays: inside the delay window, messages of `delay_sensors` are held back and released
    `ceil(delay_s / tick)` ticks later with their original sample time (`PlantOutput.late`).
Every injected fault is a `PlantEvent` added to the tick's events (published on plant/events):
one per dropped frame (`fault_hazcam_drop`), and a begin/end pair per stuck, NaN or delay
window (`fault_imu_stuck_begin`, ...). Truth is untouched. State: the RNG, the last good IMU
sample, the delay queue, which windows are open. No I/O, no clock reads.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from interfaces.timebase import NS_PER_S

from .config import FaultsConfig
from .workspace import PlantEvent

SENSORS = ("imu", "hazcam", "localization")


def _in(t_ns: int, start_s: float, end_s: float | None) -> bool:
    return t_ns >= round(start_s * NS_PER_S) and (end_s is None or t_ns < round(end_s * NS_PER_S))


class SensorFaults:
    """Inputs: `apply(out)` with a `PlantOutput` (sensor fields as measured). Output: the same
    `PlantOutput` with faulty sensor fields, `late` messages and fault events."""

    def __init__(self, cfg: FaultsConfig, rng: np.random.Generator, tick_ns: int):
        self.cfg = cfg
        self.rng = rng
        self.tick_ns = int(tick_ns)
        self.delay_ticks = math.ceil(round(cfg.delay_s * NS_PER_S) / self.tick_ns) if cfg.delay_s > 0 else 0
        self._queue: deque[tuple[int, str, object]] = deque()  # (release tick time, sensor, sample)
        self._good_imu = None
        self._open: set[str] = set()
        self._nan_left: dict[str, int] = {}
        self._bursts = sorted(round(s * NS_PER_S) for s in cfg.nan_burst_at_s)
        self.counts = {"hazcam_drop": 0, "imu_stuck": 0, "nan": 0, "delayed": 0}

    @property
    def active(self) -> bool:
        c = self.cfg
        return c.hazcam_drop_p > 0 or c.imu_stuck_at_s is not None or bool(c.nan_burst_at_s) or c.delay_s > 0

    def _window(self, t: int, name: str, on: bool, events: list[PlantEvent], what: str) -> None:
        if on and name not in self._open:
            self._open.add(name)
            events.append(PlantEvent(t, f"fault_{name}_begin", "warning", f"injected fault: {what}"))
        elif not on and name in self._open:
            self._open.discard(name)
            events.append(PlantEvent(t, f"fault_{name}_end", "info", f"injected fault over: {what}"))

    def apply(self, out):
        if not self.active:
            return out
        c, t = self.cfg, out.t_ns
        events = list(out.events)
        imu, cam, loc = out.imu, out.hazcam, out.localization
        # --- HazCam frames dropped
        if cam is not None and c.hazcam_drop_p > 0 and _in(t, c.drop_from_s, c.drop_until_s):
            if self.rng.random() < c.hazcam_drop_p:
                self.counts["hazcam_drop"] += 1
                events.append(PlantEvent(t, "fault_hazcam_drop", "warning",
                                         f"injected fault: HazCam frame of t = {t} ns dropped",
                                         float(self.counts["hazcam_drop"])))  # fmt: skip
                cam = None
        # --- stuck IMU: the last good sample's values, restamped
        stuck = c.imu_stuck_at_s is not None and _in(t, c.imu_stuck_at_s, c.imu_stuck_at_s + c.imu_stuck_for_s)
        self._window(t, "imu_stuck", stuck, events, f"IMU stuck for {c.imu_stuck_for_s} s")
        if imu is not None:
            if stuck and self._good_imu is not None:
                g = self._good_imu
                imu = dataclasses.replace(imu, accel_C=g.accel_C.copy(), gyro_C=g.gyro_C.copy())
                self.counts["imu_stuck"] += 1
            elif not stuck:
                self._good_imu = imu
        # --- NaN bursts
        while self._bursts and t >= self._bursts[0]:
            self._bursts.pop(0)
            for s in c.nan_sensors:
                self._nan_left[s] = c.nan_burst_ticks
        nan_on = any(v > 0 for v in self._nan_left.values())
        self._window(t, "nan_burst", nan_on, events,
                     f"NaN burst of {c.nan_burst_ticks} ticks on {', '.join(c.nan_sensors)}")  # fmt: skip
        if nan_on:
            if "imu" in self._nan_left and self._nan_left["imu"] > 0:
                self._nan_left["imu"] -= 1
                if imu is not None:
                    nan = np.full(3, np.nan)
                    imu = dataclasses.replace(imu, accel_C=nan, gyro_C=nan.copy())
                    self.counts["nan"] += 1
            if self._nan_left.get("hazcam", 0) > 0 and cam is not None:
                self._nan_left["hazcam"] -= 1
                cam = dataclasses.replace(cam, points_H=np.full_like(cam.points_H, np.nan), n_valid=0)
                self.counts["nan"] += 1
            if self._nan_left.get("localization", 0) > 0 and loc is not None:
                self._nan_left["localization"] -= 1
                loc = dataclasses.replace(loc, p_WC=np.full(3, np.nan), q_WC=np.full(4, np.nan))
                self.counts["nan"] += 1
        # --- delays: hold back, release with the original sample time
        late: list[tuple[str, object]] = []
        delaying = self.delay_ticks > 0 and _in(t, c.delay_from_s, c.delay_until_s)
        self._window(t, "delay", delaying, events,
                     f"{', '.join(c.delay_sensors)} delayed by {self.delay_ticks} ticks ({c.delay_s} s)")  # fmt: skip
        if delaying:
            release = t + self.delay_ticks * self.tick_ns
            for name, sample in (("imu", imu), ("hazcam", cam), ("localization", loc)):
                if sample is not None and name in c.delay_sensors:
                    self._queue.append((release, name, sample))
                    self.counts["delayed"] += 1
            imu = None if "imu" in c.delay_sensors else imu
            cam = None if "hazcam" in c.delay_sensors else cam
            loc = None if "localization" in c.delay_sensors else loc
        while self._queue and self._queue[0][0] <= t:
            _, name, sample = self._queue.popleft()
            late.append((name, sample))
        return dataclasses.replace(out, imu=imu, hazcam=cam, localization=loc, events=events,
                                   late=list(out.late) + late)  # fmt: skip
