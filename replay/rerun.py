"""`rdv replay SESSION --run estimation`: re-run flight's Target estimation on a session's recorded inputs.

The component is the pipeline's `EstimationTask` (SLAM, polhode, model refinement, tumble
filter), built from the session's own configuration (the scenario in its MCAP metadata). It is
fed as the flight's slam task feeds it: at each release of the 1 Hz task (its period and offset
from the timing config), every recorded IMU sample at least one LLP tick old, the newest such
HazCam cloud, and the recorded navigation estimates for placing that cloud. Each estimate it
produces is encoded as flight encodes it and compared, field by field, with the recorded
`flight/target_estimate` in order (headers aside). A deterministic session reproduces to the
bit; any difference is reported with the first sim time it appears at.

Valid until the first re-observation: the replay follows the task, not the coordinator.
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from interfaces import msgs
from interfaces.convert import np3, npq, unpack_f32
from interfaces.timebase import LLP_TICK_NS, NS_PER_S, ceil_to_tick, s_to_ns
from interfaces.topics import topic
from replay.mcap_io import read_metadata, read_session

COMPONENTS = ("estimation",)
NAV_HISTORY = 128  # navigation estimates flight keeps for placing clouds (MissionPipeline.nav_history)
_KEYS = {name: topic(name).key for name in ("plant/imu", "plant/hazcam", "plant/localization", "flight/nav",
                                            "flight/target_estimate", "flight/status")}  # fmt: skip


class _Nav(NamedTuple):
    """A recorded flight/nav estimate, in the fields flight's cloud placement reads."""

    t_ns: int
    valid: bool
    p_WC: np.ndarray
    q_WC: np.ndarray


@dataclass
class RerunResult:
    component: str
    compared: int = 0  # estimates compared (recorded and re-run, in order)
    identical: int = 0
    recorded: int = 0
    produced: int = 0
    first_difference_t_s: float | None = None
    max_att_diff_deg: float = 0.0  # largest attitude difference over the compared estimates
    max_pos_diff_m: float = 0.0
    max_rate_diff_deg_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def reproduced(self) -> bool:
        return self.compared > 0 and self.identical == self.compared == self.recorded

    def as_dict(self) -> dict:
        d = {k: v for k, v in vars(self).items()}
        d["reproduced"] = self.reproduced
        return d


def _stripped(m: msgs.TargetEstimate) -> bytes:
    c = msgs.TargetEstimate()
    c.CopyFrom(m)
    c.ClearField("header")
    return c.SerializeToString(deterministic=True)


def _angle_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    if not (np.all(np.isfinite(q1)) and np.all(np.isfinite(q2))) or not q1.any() or not q2.any():
        return 0.0
    if np.array_equal(q1, q2):
        return 0.0  # acos of a rounded unit dot product would say ~1e-6 deg
    d = abs(float(np.dot(q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2))))
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def compare(result: RerunResult, recorded: msgs.TargetEstimate, produced: msgs.TargetEstimate) -> None:
    """Fold one (recorded, re-run) pair into `result`: bitwise identity and the largest differences."""
    result.compared += 1
    same = _stripped(recorded) == _stripped(produced) and recorded.header.t_sample_ns == produced.header.t_sample_ns
    if same:
        result.identical += 1
    elif result.first_difference_t_s is None:
        result.first_difference_t_s = produced.header.t_sample_ns / NS_PER_S
    for qa, qb, wa, wb in ((recorded.q_WT, produced.q_WT, recorded.w_T, produced.w_T),
                           (recorded.q_WG, produced.q_WG, recorded.w_G, produced.w_G)):  # fmt: skip
        result.max_att_diff_deg = max(result.max_att_diff_deg, _angle_deg(npq(qa), npq(qb)))
        dw = np3(wa) - np3(wb)
        if np.all(np.isfinite(dw)):
            result.max_rate_diff_deg_s = max(result.max_rate_diff_deg_s, math.degrees(float(np.linalg.norm(dw))))
    dp = np3(recorded.p_WT) - np3(produced.p_WT)
    if np.all(np.isfinite(dp)):
        result.max_pos_diff_m = max(result.max_pos_diff_m, float(np.linalg.norm(dp)))


def rerun_estimation(session: str | Path) -> RerunResult:
    from flight.config import flight_config_from_scenario
    from flight.pipeline.mission import MlpCompute
    from flight.process import FlightProcess

    meta = read_metadata(session).get("rdv.session", {})
    if "config" not in meta:
        raise ValueError(f"{session}: no scenario configuration in the MCAP metadata (rdv.session/config)")
    cfg = flight_config_from_scenario(json.loads(meta["config"]))
    mlp = MlpCompute(cfg)  # the estimator exactly as flight builds it

    imu, clouds, locs, navs, recorded = [], [], [], [], []
    slam_locs = cfg.pipeline.nav_source == "slam"  # the localization poses go to SLAM's Chaser chain
    reobserve_ns = None
    for r in read_session(session, topics=list(_KEYS.values())):
        m = r.decode()
        t = int(m.header.t_sample_ns)
        if r.topic == _KEYS["plant/imu"]:
            if m.valid:
                imu.append((t, np3(m.a_C), np3(m.w_C)))
        elif r.topic == _KEYS["plant/localization"]:
            if slam_locs:
                locs.append((t, np3(m.p_WC), npq(m.q_WC)))
        elif r.topic == _KEYS["plant/hazcam"]:
            clouds.append((t, unpack_f32(m.xyz_H, (int(m.height), int(m.width), 3))))
        elif r.topic == _KEYS["flight/nav"]:
            navs.append(_Nav(t, m.health == msgs.Health.HEALTH_VALID, np3(m.p_WC), npq(m.q_WC)))
        elif r.topic == _KEYS["flight/target_estimate"]:
            recorded.append(m)
        elif (reobserve_ns is None and m.state == msgs.MissionState.MISSION_OBSERVE
              and m.previous not in (msgs.MissionState.MISSION_IDLE, msgs.MissionState.MISSION_UNKNOWN)):  # fmt: skip
            reobserve_ns = t
    imu.sort(key=lambda s: s[0])
    clouds.sort(key=lambda c: c[0])
    locs.sort(key=lambda c: c[0])
    navs.sort(key=lambda n: n.t_ns)
    result = RerunResult("estimation", recorded=len(recorded))
    if not recorded:
        result.notes.append("the session has no flight/target_estimate to compare with")
        return result
    if reobserve_ns is not None:
        recorded = [m for m in recorded if m.header.t_sample_ns < reobserve_ns]
        result.recorded = len(recorded)
        result.notes.append(f"compared up to the re-observation at {reobserve_ns / NS_PER_S:.2f} s")
    nav_t = [n.t_ns for n in navs]

    period = s_to_ns(cfg.timing.tasks.slam.period_s)  # releases at k * period (phase 0), each on a tick
    t_end = imu[-1][0] + LLP_TICK_NS if imu else 0  # the session's last tick
    i_imu = i_cloud = i_loc = 0
    k = 0
    produced: list[msgs.TargetEstimate] = []
    while True:
        t_rel = ceil_to_tick(k * period, LLP_TICK_NS)
        if t_rel > t_end or len(produced) >= len(recorded):
            break
        k += 1
        cutoff = t_rel - LLP_TICK_NS
        i0 = i_imu
        while i_imu < len(imu) and imu[i_imu][0] <= cutoff:
            i_imu += 1
        newest = None
        while i_cloud < len(clouds) and clouds[i_cloud][0] <= cutoff:
            newest = clouds[i_cloud]
            i_cloud += 1
        l0 = i_loc
        while i_loc < len(locs) and locs[i_loc][0] <= cutoff:
            i_loc += 1
        i_nav = bisect.bisect_right(nav_t, t_rel)  # flight's nav history: the newest NAV_HISTORY estimates
        out, _ = mlp.slam(t_rel, imu[i0:i_imu], newest, navs[max(0, i_nav - NAV_HISTORY):i_nav], locs[l0:i_loc])
        if out.new_keyframe and out.target is not None:
            produced.append(FlightProcess._target_msg(out.target))
    result.produced = len(produced)
    for rec, new in zip(recorded, produced, strict=False):
        compare(result, rec, new)
    if result.produced < result.recorded:
        result.notes.append(f"the re-run produced {result.produced} estimates, the session holds {result.recorded}")
    return result


def run_component(name: str, session: str | Path) -> RerunResult:
    if name not in COMPONENTS:
        raise ValueError(f"unknown component {name!r}; choose from {list(COMPONENTS)}")
    return rerun_estimation(session)
