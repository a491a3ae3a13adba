"""`rdv bench slam`: the estimator on the plant's sensor data, scored against the plant's truth.

Live (default): starts the plant process (`python -m sim_plant.main`, localization stand-in off)
in lockstep, subscribes as "flight" to plant/clock, plant/imu, plant/hazcam and plant/truth
over Zenoh, feeds `flight.estimation.slam.Slam` tick by tick (after the IMU and HazCam messages
the tick names have arrived, so a live run is reproducible) and acknowledges each tick. No
thrust is commanded (impellers nominal, nozzles closed, every tick): in the case study the
Chaser holds; in the inspection run the plant's scripted path (lateral arc, vertical arc,
approach/recede) moves it kinematically.
`--from-mcap FILE` runs the same estimator on a recorded session instead (plant/* channels).
`--seed N` sets the plant's noise seed of the live runs (the Chaser metrics differ much between seeds).

Scores (paper Table 1 style, medians over keyframes of the L2 error): Chaser position,
velocity, attitude, rate; Target attitude and rate in T (after the principal axes are found;
compared modulo the 180 deg turns about principal axes that no angular-velocity history can
resolve, see polhode.py; `target_att_signed_deg` is the same error without that modulo,
small only when the known-geometry check picked the truth's sign convention); principal-axes
error (largest angle between estimated and true axis lines in W at the last keyframe).
`chaser_vel_before_axes_mm_s` / `_after_axes_`: the velocity median over the keyframes before /
after the principal axes were found (diagnostic; the scored `chaser_vel_mm_s` is over all).
`chaser_vel_smoothed_mm_s`: the velocity median of the graph's final (end-of-run, smoothed) estimate at
the same keyframes (diagnostic: what the graph's information gives in hindsight; the scored figure is
the causal estimate at each newest keyframe).
`chaser_rel_pos_cm`: the Chaser position relative to the Target CoM (what the sensors observe;
the W position is that plus the P_WT error, fixed by the initial placement prior).
Keyframe time is host wall time of `Slam.step` calls that made a keyframe (registration + graph
update + read-out, and the polhode analysis when it runs);
`map_update_ms_median`: the first `Slam.step` after each keyframe, which inserts that keyframe's cloud
into the Target map and rebuilds the map's k-d tree (deferred there: the keyframe's output does not need it);
`keyframe_cpu_ms_median` is the process CPU time of the same calls (host load inflates wall time);
in a live run it includes the bus's own threads (Zenoh) while the call runs.
`keyframe_thread_cpu_ms_median`: the CPU time of the calling thread only, the estimator's own (it runs
in that thread; Open3D's FPFH, used only by global registration and loop closures, may use more).
Last stdout line: one JSON object. Each field is the worse of the scenarios run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from flight.estimation.config import PolhodeConfig, RegistrationConfig, SlamConfig
from flight.estimation.polhode import KLEIN
from flight.estimation.slam import Slam
from flight.target_model import TargetModelConfig, load_target_model
from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from interfaces.convert import np3, npq, unpack_f32

# What flight knows of the case study (paper 4.4.1; scenarios/case_study.yaml, plant defaults):
J_ENVISAT_T = (17023.3, 397.1, -2171.4, 397.1, 124825.7, 344.2, -2171.4, 344.2, 129112.2)  # [kg m^2] Eq. 8
P_WT_PLACED = (0.0, -0.75, 0.0)  # [m] where the Target was placed (its CoM holds there)
# The a-priori Target model the estimator is given: the nominal one, placed as declared.
A_PRIORI = load_target_model(TargetModelConfig(J_T=J_ENVISAT_T, p_WT_prior_m=P_WT_PLACED))
P_WC_PLACED = (0.0, 0.75, 0.0)  # [m] Chaser placement, 1.5 m along W y
Q_WC_PLACED = (0.0, 0.0, -0.7071067811865476, 0.7071067811865476)  # C +x towards the Target
NOMINAL_RPM = 2500.0  # [rpm] assets/astrobee.yaml nominal impeller speed
TABLE1_HALF = dict(
    chaser_pos_cm=2.0,
    chaser_vel_mm_s=2.6,
    chaser_att_deg=0.5,
    chaser_omega_deg_s=0.04,
    target_att_deg=3.6,
    target_omega_deg_s=0.31,
    principal_axes_deg=3.0,
)


@dataclass
class Truth:
    p_WC: np.ndarray
    v_WC: np.ndarray
    q_WC: np.ndarray
    w_C: np.ndarray
    p_WT: np.ndarray
    q_WT: np.ndarray
    w_T: np.ndarray


@dataclass
class Run:
    name: str
    outputs: list = field(default_factory=list)
    truth: dict = field(default_factory=dict)
    kf_ms: list = field(default_factory=list)
    kf_cpu_ms: list = field(default_factory=list)
    kf_thread_ms: list = field(default_factory=list)
    map_ms: list = field(default_factory=list)  # the first step after each keyframe (the deferred map update)
    first_tof_ns: int | None = None
    events: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    R_GP_final: np.ndarray | None = None
    v_smoothed: dict = field(default_factory=dict)  # keyframe t_ns -> the final graph's v_WC [m/s]


GEOMETRY_REFINE_DEG = SlamConfig().geometry_refine_minor_turn_deg  # [deg] --geometry-refine overrides it
SUBFRAME_CLOUDS = RegistrationConfig().subframe_clouds  # --subframe-clouds overrides it


def slam_config(quick: bool) -> SlamConfig:
    return SlamConfig(
        geometry_refine_minor_turn_deg=GEOMETRY_REFINE_DEG,
        registration=RegistrationConfig(subframe_clouds=SUBFRAME_CLOUDS),
        # quick: 40 s of tumble (25 s were enough for a polhode answer, but not for one that the
        # known-geometry check confirms)
        polhode=PolhodeConfig(min_observation_s=40.0, min_samples=20) if quick else PolhodeConfig(),
    )


def _T_WC0() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(Q_WC_PLACED).as_matrix()
    T[:3, 3] = P_WC_PLACED
    return T


class _Feeder:
    """Feeds Slam from decoded plant messages and times its keyframes."""

    def __init__(self, run: Run, cfg: SlamConfig, record: list | None = None):
        self.run = run
        self.slam = Slam(cfg, T_WC0=_T_WC0(), t0_ns=0, model=A_PRIORI)
        self.rec = record  # when a list: every decoded input is appended (see `replay_record`)
        self._after_kf = False

    def imu(self, m: msgs.ImuSample) -> None:
        if m.valid:
            self.add_imu(int(m.header.t_sample_ns), np3(m.a_C), np3(m.w_C))

    def add_imu(self, t_ns: int, a_C, w_C) -> None:
        if self.rec is not None:
            self.rec.append(("imu", t_ns, a_C, w_C))
        self.slam.add_imu(t_ns, a_C, w_C)

    def hazcam(self, m: msgs.HazCamFrame) -> None:
        self.add_cloud(int(m.header.t_sample_ns), unpack_f32(m.xyz_H, (int(m.height), int(m.width), 3)))

    def add_cloud(self, t_ns: int, cloud) -> None:
        if self.rec is not None:
            self.rec.append(("cloud", t_ns, cloud))
        self.slam.add_cloud(t_ns, cloud)

    def truth(self, m: msgs.TruthState) -> None:
        self.add_truth(
            int(m.header.t_sample_ns),
            Truth(np3(m.p_WC), np3(m.v_WC), npq(m.q_WC), np3(m.w_C), np3(m.p_WT), npq(m.q_WT), np3(m.w_T)),
        )

    def add_truth(self, t_ns: int, tr: Truth) -> None:
        if self.rec is not None:
            self.rec.append(("truth", t_ns, tuple(vars(tr).values())))
        self.run.truth[t_ns] = tr

    def step(self, t_ns: int) -> None:
        if self.rec is not None:
            self.rec.append(("step", t_ns))
        t0, c0, h0 = time.perf_counter(), time.process_time(), time.thread_time()
        out = self.slam.step(t_ns)
        if out is not None:
            self.run.kf_ms.append((time.perf_counter() - t0) * 1e3)
            self.run.kf_cpu_ms.append((time.process_time() - c0) * 1e3)
            self.run.kf_thread_ms.append((time.thread_time() - h0) * 1e3)
            self.run.outputs.append(out)
            self.run.events += [(out.chaser.t_ns, e) for e in out.events]
        elif self._after_kf:
            self.run.map_ms.append((time.perf_counter() - t0) * 1e3)
        self._after_kf = out is not None

    def finish(self) -> None:
        s = self.slam
        self.run.counters = dict(s.counters)
        self.run.R_GP_final = None if s.axes is None else s.axes.R_GP
        from gtsam.symbol_shorthand import V

        for k, t in s.graph.t_ns.items():
            if s.graph.estimate.exists(V(k)):
                self.run.v_smoothed[t] = np.asarray(s.graph.estimate.atVector(V(k)), float)
        keys = s.graph.tof_keys
        self.run.first_tof_ns = s.graph.t_ns[keys[0]] if keys else None
        self.run.first_centroid_H = s.front.keyframes[min(s.front.keyframes)].centroid_H if s.front.keyframes else None


def run_live(
    name: str, duration_s: float, scripted: bool, quick: bool, log, record: list | None = None, seed: int | None = None
) -> Run:
    """Plant process in lockstep over Zenoh; this process is "flight". `seed`: the plant's noise seed
    (None: the plant's default, the scenario's seed)."""
    run = Run(name)
    feeder = _Feeder(run, slam_config(quick), record)
    ep = free_local_endpoint()
    bus = open_bus(BusConfig(listen=[ep]), "flight")
    lock = threading.Lock()
    inbox: list[tuple[int, object]] = []
    ticks: list[msgs.ClockTick] = []
    cv = threading.Condition()

    seen: set[tuple[int, int]] = set()  # (kind, seq) of received sensor messages

    def push(kind):
        def cb(m):
            with lock:
                inbox.append((kind, m))
                seen.add((kind, int(m.header.seq)))
            with cv:
                cv.notify_all()

        return cb

    def arrived(tk) -> bool:
        # Zenoh orders nothing across keys: the tick names the sensor messages published for it
        with lock:
            return all(s == 0 or (kind, s) in seen for kind, s in ((0, int(tk.imu_seq)), (1, int(tk.hazcam_seq))))

    def on_tick(m):
        with cv:
            ticks.append(m)
            cv.notify_all()

    bus.subscribe("plant/imu", push(0))
    bus.subscribe("plant/hazcam", push(1))
    bus.subscribe("plant/truth", push(2))
    bus.subscribe("plant/clock", on_tick)
    ack = bus.publisher("flight/tick_ack")
    pmc = bus.publisher("flight/pmc_cmd")
    sets = [
        "plant.localization.enabled=false",
        f"plant.scripted_motion.enabled={'true' if scripted else 'false'}",
    ] + ([] if seed is None else [f"plant.seed={int(seed)}"])
    cmd = [sys.executable, "-m", "sim_plant.main", "--connect", ep, "--duration-s", str(duration_s)]
    for s in sets:
        cmd += ["--set", s]
    plant = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    end_ns = int(round(duration_s * 1e9))
    last_wall = time.monotonic()
    try:
        while True:
            with cv:
                cv.wait_for(lambda: bool(ticks), timeout=1.0)
                batch, ticks[:] = list(ticks), []
            if not batch:
                if plant.poll() is not None or time.monotonic() - last_wall > 60.0:
                    break
                continue
            last_wall = time.monotonic()
            for tk in sorted(batch, key=lambda m: m.tick):
                t = int(tk.t_ns)
                with cv:
                    if not cv.wait_for(lambda tk=tk: arrived(tk), timeout=10.0):
                        log(f"tick {tk.tick}: its sensor messages did not arrive within 10 s; going on")
                with lock:  # a later tick's messages (if the plant ran ahead) wait for that tick
                    items = [x for x in inbox if x[1].header.t_sample_ns <= t]
                    inbox[:] = [x for x in inbox if x[1].header.t_sample_ns > t]
                for kind, m in sorted(items, key=lambda x: (x[1].header.t_sample_ns, x[0])):
                    (feeder.imu, feeder.hazcam, feeder.truth)[kind](m)
                feeder.step(t)
                # hold: impellers at the nominal set point, nozzles closed (no thrust), every tick
                c = msgs.PmcCommand(impeller_speed_rpm=NOMINAL_RPM, nozzle_open=[0.0] * 12)
                c.header.t_sample_ns = t
                pmc.put(c, t_pub_ns=t)
                a = msgs.TickAck(tick=tk.tick, t_ns=t)
                a.header.t_sample_ns = t
                ack.put(a, t_pub_ns=t)
                if t >= end_ns:
                    break
            if int(batch[-1].t_ns) >= end_ns:
                break
        _drain_last_truth(run, feeder, inbox, lock)
    finally:
        try:
            plant.wait(timeout=20)
        except subprocess.TimeoutExpired:
            plant.kill()
        err = plant.stderr.read() if plant.stderr else ""
        if plant.returncode not in (0, None):
            log(f"plant exited {plant.returncode}: {err[-500:]}")
        bus.close()
    feeder.finish()
    return run


def _drain_last_truth(run: Run, feeder: _Feeder, inbox: list, lock, timeout_s: float = 2.0) -> None:
    """The truth of the last ticks may still be on the bus when the run ends (no tick names it, so it
    is not waited for): wait for it, so that the last keyframes are scored too (without this, two
    live runs of identical estimates scored a keyframe more or less)."""
    last = max((o.chaser.t_ns for o in run.outputs), default=None)
    deadline = time.monotonic() + timeout_s
    while last is not None and last not in run.truth and time.monotonic() < deadline:
        with lock:
            late = [m for kind, m in inbox if kind == 2 and m.header.t_sample_ns <= last]
            inbox[:] = [x for x in inbox if not (x[0] == 2 and x[1].header.t_sample_ns <= last)]
        for m in late:
            feeder.truth(m)
        if last not in run.truth:
            time.sleep(0.01)


def replay_record(name: str, record: list, quick: bool) -> Run:
    """The estimator on the inputs of an earlier live run (`--record`), in the same order:
    for developing the estimator on the plant's data without re-running the plant."""
    run = Run(name)
    feeder = _Feeder(run, slam_config(quick))
    for item in record:
        kind = item[0]
        if kind == "imu":
            feeder.add_imu(*item[1:])
        elif kind == "cloud":
            feeder.add_cloud(*item[1:])
        elif kind == "truth":
            tr = item[2]
            feeder.add_truth(item[1], tr if isinstance(tr, Truth) else Truth(*tr))
        else:
            feeder.step(item[1])
    feeder.finish()
    return run


def run_mcap(path: str, quick: bool) -> Run:
    """The estimator on a recorded session's plant/imu, plant/hazcam, plant/truth channels."""
    from mcap.reader import make_reader

    run = Run(path)
    feeder = _Feeder(run, slam_config(quick))
    kinds = {
        "imu": (msgs.ImuSample, feeder.imu),
        "hazcam": (msgs.HazCamFrame, feeder.hazcam),
        "truth": (msgs.TruthState, feeder.truth),
        "clock": (msgs.ClockTick, None),
    }
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            parts = channel.topic.split("/")
            if len(parts) < 2 or parts[-2] != "plant" or parts[-1] not in kinds:
                continue
            cls, fn = kinds[parts[-1]]
            m = cls.FromString(message.data)
            if fn is None:
                feeder.step(int(m.t_ns))
            else:
                fn(m)
    feeder.finish()
    return run


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R).magnitude()))


def score(run: Run, J_T: np.ndarray, R_CH: np.ndarray, p_CH: np.ndarray) -> dict:
    """Median errors of one run against the truth at each keyframe's sample time."""
    _, R_TP = np.linalg.eigh(J_T)
    if np.linalg.det(R_TP) < 0:
        R_TP[:, 2] *= -1
    ch = {"p": [], "v": [], "a": [], "w": [], "rel": [], "v_G": [], "v_T": [], "v_sm": []}
    tg = {"a": [], "w": [], "a_signed": []}
    for out in run.outputs:
        tr = run.truth.get(out.chaser.t_ns)
        if tr is None:
            continue
        c = out.chaser
        R_WC = Rotation.from_quat(tr.q_WC).as_matrix()
        ch["p"].append(np.linalg.norm(c.p_WC - tr.p_WC) * 100)
        ch["v"].append(np.linalg.norm(c.v_WC - tr.v_WC) * 1000)
        if out.chaser.t_ns in run.v_smoothed:
            ch["v_sm"].append(np.linalg.norm(run.v_smoothed[out.chaser.t_ns] - tr.v_WC) * 1000)
        # split at the snap (the known-geometry prior on t_GT arrives with it)
        ch["v_T" if out.target is not None and out.target.frame == "T" else "v_G"].append(ch["v"][-1])
        ch["a"].append(_angle_deg(R_WC.T @ Rotation.from_quat(c.q_WC).as_matrix()))
        ch["w"].append(np.degrees(np.linalg.norm(c.w_C - tr.w_C)))
        t = out.target
        if t is not None:
            # what the ToF can see: the Chaser relative to the Target CoM (the W position adds the
            # error of the initial placement prior and of P_WT, which nothing measures afterwards)
            ch["rel"].append(np.linalg.norm((c.p_WC - t.p_WT) - (tr.p_WC - tr.p_WT)) * 100)
        if t is not None and t.frame == "T":
            R_WT = Rotation.from_quat(tr.q_WT).as_matrix()
            R_est = Rotation.from_quat(t.q_WT).as_matrix()
            Ks = [R_TP @ K @ R_TP.T for K in KLEIN]
            K = min(Ks, key=lambda K: _angle_deg(R_WT.T @ R_est @ K))
            tg["a"].append(_angle_deg(R_WT.T @ R_est @ K))
            tg["a_signed"].append(_angle_deg(R_WT.T @ R_est))
            tg["w"].append(np.degrees(np.linalg.norm(K.T @ t.w_T - tr.w_T)))
    # principal axes in W at the last keyframe (R_WG R_GP vs R_WT R_TP): independent of how the
    # estimated G frame itself has drifted from the first cloud's camera frame
    pa = float("nan")
    last = [o for o in run.outputs if o.target is not None and o.target.frame == "T" and o.chaser.t_ns in run.truth]
    if last:
        o = last[-1]
        R_WP_est = Rotation.from_quat(o.target.q_WT).as_matrix() @ R_TP
        R_WP_true = Rotation.from_quat(run.truth[o.chaser.t_ns].q_WT).as_matrix() @ R_TP
        cosang = np.abs(np.sum(R_WP_est * R_WP_true, axis=0))
        pa = float(np.degrees(np.arccos(np.clip(cosang, 0.0, 1.0))).max())

    def med(x):
        return float(np.median(x)) if x else float("nan")

    return dict(
        chaser_pos_cm=med(ch["p"]),
        chaser_vel_mm_s=med(ch["v"]),
        chaser_att_deg=med(ch["a"]),
        chaser_omega_deg_s=med(ch["w"]),
        target_att_deg=med(tg["a"]),
        target_omega_deg_s=med(tg["w"]),
        principal_axes_deg=pa,
        # without the modulo: right only if the sign convention matches the truth's T (known geometry)
        target_att_signed_deg=med(tg["a_signed"]),
        chaser_rel_pos_cm=med(ch["rel"]),
        chaser_vel_before_axes_mm_s=med(ch["v_G"]),
        chaser_vel_after_axes_mm_s=med(ch["v_T"]),
        chaser_vel_smoothed_mm_s=med(ch["v_sm"]),
        keyframes=len(run.outputs),
        target_keyframes_in_T=len(tg["a"]),
    )


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="rdv bench slam", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="case study only, 75 s (polhode after 40 s)")
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--seed", type=int, default=None, help="the plant's noise seed (live runs; default: the plant's)")
    ap.add_argument("--from-mcap", action="append", default=[], metavar="FILE", help="recorded session(s)")
    ap.add_argument("--record", metavar="DIR", help="save each live run's decoded inputs to DIR/<scenario>.pkl")
    ap.add_argument("--from-record", action="append", default=[], metavar="FILE", help="replay a --record file")
    ap.add_argument(
        "--geometry-refine",
        type=float,
        default=SlamConfig().geometry_refine_minor_turn_deg,
        metavar="DEG",
        help="refine R_GP's turn about the minor axis by the known geometry within +-DEG (0 = off, the paper's path)",
    )
    ap.add_argument(
        "--subframe-clouds",
        type=int,
        default=RegistrationConfig().subframe_clouds,
        metavar="N",
        help="also register up to N clouds between keyframes and average their Eq. 18 ties (0 = off)",
    )
    args = ap.parse_args(argv)
    global GEOMETRY_REFINE_DEG, SUBFRAME_CLOUDS
    GEOMETRY_REFINE_DEG = float(args.geometry_refine)
    SUBFRAME_CLOUDS = int(args.subframe_clouds)

    def log(s: str) -> None:
        print(s, file=sys.stderr)

    cfg = slam_config(args.quick)
    R_CH = Rotation.from_quat(cfg.hazcam.q_CH).as_matrix()
    p_CH = np.array(cfg.hazcam.p_CH_m)
    J_T = np.array(J_ENVISAT_T).reshape(3, 3)
    t0 = time.monotonic()
    runs = []
    live = (
        [("case_study_hold", 75.0, False)]
        if args.quick
        else [
            ("case_study_hold", 120.0, False),
            ("inspection", 120.0, True),
        ]
    )
    if args.from_mcap:
        runs = [run_mcap(p, args.quick) for p in args.from_mcap]
    elif args.from_record:
        import pickle
        from pathlib import Path

        runs = []
        for p in args.from_record:
            with open(p, "rb") as f:
                runs.append(replay_record(Path(p).stem, pickle.load(f), args.quick))
    else:
        runs = []
        for name, dur, scripted in live:
            rec = [] if args.record else None
            runs.append(run_live(name, dur, scripted, args.quick, log, rec, args.seed))
            if rec is not None:
                import pickle
                from pathlib import Path

                Path(args.record).mkdir(parents=True, exist_ok=True)
                with open(Path(args.record) / f"{name}.pkl", "wb") as f:
                    pickle.dump(rec, f, protocol=pickle.HIGHEST_PROTOCOL)
    scores = {r.name: score(r, J_T, R_CH, p_CH) for r in runs}
    for name, s in scores.items():
        log(f"{name}: " + ", ".join(f"{k}={v:.3g}" for k, v in s.items()))
    for r in runs:
        snaps = [t * 1e-9 for t, e in r.events if "principal axes found" in e]
        log(f"{r.name}: counters {r.counters}; principal axes found at {snaps[:1]} s")
    kf = np.concatenate([np.asarray(r.kf_ms, float) for r in runs]) if runs else np.zeros(0)
    fields = list(TABLE1_HALF)
    result = {}
    for k in fields:
        vals = [s[k] for s in scores.values()]
        result[k] = float(np.nanmax(vals)) if np.any(np.isfinite(vals)) else None
    rel = [s["chaser_rel_pos_cm"] for s in scores.values()]
    result["chaser_rel_pos_cm"] = float(np.nanmax(rel)) if np.any(np.isfinite(rel)) else None
    result["keyframe_ms_median"] = float(np.median(kf)) if kf.size else None
    result["keyframe_ms_p95"] = float(np.percentile(kf, 95)) if kf.size else None
    # process CPU time of the same calls (all threads of this process): less sensitive to a shared host
    cpu = np.concatenate([np.asarray(r.kf_cpu_ms, float) for r in runs]) if runs else np.zeros(0)
    result["keyframe_cpu_ms_median"] = float(np.median(cpu)) if cpu.size else None
    thr = np.concatenate([np.asarray(r.kf_thread_ms, float) for r in runs]) if runs else np.zeros(0)
    result["keyframe_thread_cpu_ms_median"] = float(np.median(thr)) if thr.size else None
    mp = np.concatenate([np.asarray(r.map_ms, float) for r in runs]) if runs else np.zeros(0)
    result["map_update_ms_median"] = float(np.median(mp)) if mp.size else None
    result["targets"] = dict(TABLE1_HALF, keyframe_ms_median=50.0)
    result["scenarios"] = scores
    result["quick"] = bool(args.quick)
    result["seed"] = args.seed
    result["wall_s"] = round(time.monotonic() - t0, 1)
    result["load_avg_1min"] = round(os.getloadavg()[0], 2)  # the host is shared: wall times scale with it
    print(json.dumps(result))
    return 0 if runs and all(r.outputs for r in runs) else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
