"""A small synthetic session (60 s of sim time) written with the real SessionWriter.

Truth: the Target tumbles torque-free with Envisat's inertia from w_T0 = [0, 3.53, 3.53] deg/s
(flight.models.tumble), holding its position; the Chaser waits 1.5 m away, then follows a
plan to the mating point and ends `MP_OFFSET_W` off it. Nav = truth + noise; the Target
estimate is in an arbitrary G frame until the principal axes are "found" at `SNAP_S`, then in T
(the snap). Plus a plan, tube statuses, timing reports with a known number of deadline
misses, mission status, events, and two HazCam frames of points on the Target bus.
`build_session` returns the arrays it wrote so tests compute expected numbers independently.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from flight.models.tumble import propagate, quat_to_matrix
from interfaces import msgs
from interfaces.convert import pack_f32, set_quat, set_vec3
from interfaces.timebase import s_to_ns
from interfaces.topics import topic
from replay.mcap_io import SessionWriter

J_T = np.array([[17023.3, 397.1, -2171.4], [397.1, 124825.7, 344.2], [-2171.4, 344.2, 129112.2]])  # [kg m^2]
W_T0 = np.radians([0.0, 3.53, 3.53])  # [rad/s]
P_WT = np.array([0.0, -0.75, 0.0])  # [m]
P_WC0 = np.array([0.0, 0.75, 0.0])  # [m]
P_T_MP = np.array([0.60, 0.0, 0.0])  # [m] as assets/target_envisat.yaml
MP_OFFSET_W = np.array([0.02, 0.0, 0.0])  # [m] where the Chaser ends relative to the MP
T_END_S = 60.0  # [s]
SNAP_S = 30.0  # [s]
PLAN_PUB_S, PLAN_T0_S, PLAN_DT_S, PLAN_N = 35.0, 40.0, 0.2, 81  # [s], [s], [s], [1]
TRUTH_DT_S = 0.1  # [s]
HALFWIDTH = np.array([0.05, 0.05, 0.05, 0.01, 0.01, 0.01])  # [m, m/s]
B_U = np.array([0.3, 0.3, 0.3, 0.3, 0.3, 0.3])  # [N] tightened input bound b_u
DEADLINE_MISSES = {"slam": (20.0, 45.0), "tube_mpc": (50.0,)}  # [s] when each miss happened
EVENTS = [  # (t [s], subject, severity, component, code)
    (0.0, "flight/events", msgs.SEVERITY_INFO, "flight", "STARTED"),
    (20.0, "flight/events", msgs.SEVERITY_WARNING, "executive", "DEADLINE_MISS"),
    (SNAP_S, "flight/events", msgs.SEVERITY_INFO, "slam", "AXES_FOUND"),
    (PLAN_PUB_S, "flight/events", msgs.SEVERITY_INFO, "planner", "PLAN_READY"),
    (37.0, "ground/events", msgs.SEVERITY_INFO, "ucbound", "UCBOUND_DONE"),
    (56.0, "flight/events", msgs.SEVERITY_INFO, "coordinator", "MATED"),
]
STATES = [(0.0, msgs.MISSION_IDLE), (1.0, msgs.MISSION_OBSERVE), (SNAP_S, msgs.MISSION_CHARACTERIZE),
          (33.0, msgs.MISSION_PLAN), (PLAN_PUB_S, msgs.MISSION_BOUND), (38.0, msgs.MISSION_WAIT_FOR_START),
          (PLAN_T0_S, msgs.MISSION_APPROACH), (56.0, msgs.MISSION_MATED)]
ALL_PARTS = ("truth", "nav", "target_estimate", "plan", "tube", "timing", "status", "events", "hazcam")


@dataclass
class Fixture:
    path: Path
    t_s: np.ndarray
    p_WC: np.ndarray
    v_WC: np.ndarray
    q_WC: np.ndarray
    q_WT: np.ndarray
    w_T: np.ndarray
    clearance_m: np.ndarray
    plan_t_s: np.ndarray
    plan_x_W: np.ndarray
    R_GT: np.ndarray
    R_TP: np.ndarray
    hazcam_points_W: list[np.ndarray] = field(default_factory=list)
    parts: tuple[str, ...] = ALL_PARTS


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _mp(q_WT, w_T):
    R = quat_to_matrix(q_WT)
    r_W = R @ P_T_MP
    w_W = np.einsum("...ij,...j->...i", R, w_T)
    return P_WT + r_W, np.cross(w_W, r_W)


def _hdr(m, t_s: float, seq: int, source: str):
    m.header.seq = seq
    m.header.t_sample_ns = s_to_ns(t_s)
    m.header.t_pub_ns = s_to_ns(t_s)
    m.header.source = source


def _R_TP() -> np.ndarray:
    _, V = np.linalg.eigh(J_T)
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    return V


def build_session(path: str | Path, parts: tuple[str, ...] = ALL_PARTS, seed: int = 0,
                  chunk_size: int = 16 * 1024) -> Fixture:
    """Write the session to `path` (only the streams named in `parts`) and return what was written."""
    path = Path(path)
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(0.0, T_END_S + 1e-9, TRUTH_DT_S), 9)
    q_WT, w_T = propagate(np.array([0.0, 0.0, 0.0, 1.0]), W_T0, J_T, t, max_step_s=0.05)
    p_MP, _ = _mp(q_WT, w_T)
    # Chaser: rest, then a smoothstep to the (moving) MP plus the final offset
    plan_t = PLAN_T0_S + PLAN_DT_S * np.arange(PLAN_N)
    t_f = plan_t[-1]
    s = _smoothstep((t - PLAN_T0_S) / (t_f - PLAN_T0_S))[:, None]
    p_WC = (1 - s) * P_WC0 + s * (p_MP + MP_OFFSET_W)
    v_WC = np.gradient(p_WC, t, axis=0)
    q_WC = np.tile(Rotation.from_euler("z", -90, degrees=True).as_quat(), (len(t), 1))  # facing -y
    clearance = np.linalg.norm(p_WC - P_WT, axis=1) - 0.2  # [m] a stand-in for the true distance
    # plan: the same path without the offset
    q_p, w_p = propagate(np.array([0.0, 0.0, 0.0, 1.0]), W_T0, J_T, plan_t, max_step_s=0.05)
    mp_p, _ = _mp(q_p, w_p)
    sp = _smoothstep((plan_t - PLAN_T0_S) / (t_f - PLAN_T0_S))[:, None]
    plan_p = (1 - sp) * P_WC0 + sp * mp_p
    plan_x = np.hstack([plan_p, np.gradient(plan_p, plan_t, axis=0)])
    R_GT = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    R_TP = _R_TP()

    out: list[tuple[float, str, object]] = []
    seq = {"n": 0}

    def add(t_s, subject, m, source):
        seq["n"] += 1
        _hdr(m, t_s, seq["n"], source)
        out.append((t_s, topic(subject).key, m))

    if "truth" in parts:
        for i, ti in enumerate(t):
            m = msgs.TruthState(clearance_m=float(clearance[i]), wall_clearance_m=0.5, collision=False)
            set_vec3(m.p_WC, p_WC[i]), set_vec3(m.v_WC, v_WC[i]), set_quat(m.q_WC, q_WC[i])
            set_vec3(m.w_C, np.zeros(3)), set_vec3(m.p_WT, P_WT), set_vec3(m.v_WT, np.zeros(3))
            set_quat(m.q_WT, q_WT[i]), set_vec3(m.w_T, w_T[i])
            add(ti, "plant/truth", m, "plant")
    if "nav" in parts:
        for i, ti in enumerate(t):
            m = msgs.ChaserNav(health=msgs.HEALTH_VALID)
            set_vec3(m.p_WC, p_WC[i] + rng.normal(0, 0.01, 3))
            set_vec3(m.v_WC, v_WC[i] + rng.normal(0, 0.002, 3))
            dq = Rotation.from_rotvec(rng.normal(0, np.radians(0.5), 3))
            set_quat(m.q_WC, (Rotation.from_quat(q_WC[i]) * dq).as_quat())
            set_vec3(m.w_C, rng.normal(0, 1e-3, 3))
            add(ti, "flight/nav", m, "flight")
    if "target_estimate" in parts:
        q_TG = Rotation.from_matrix(R_GT.T)
        q_GP = Rotation.from_matrix(R_GT @ R_TP).as_quat()
        for i in range(10, len(t), 5):  # 2 Hz from 1 s
            ti = t[i]
            m = msgs.TargetEstimate()
            R_WT = Rotation.from_quat(q_WT[i])
            noise = Rotation.from_rotvec(rng.normal(0, np.radians(1.0), 3))
            set_quat(m.q_WG, (R_WT * q_TG * noise).as_quat())
            set_vec3(m.w_G, R_GT @ w_T[i] + rng.normal(0, np.radians(0.05), 3))
            set_vec3(m.p_WT, P_WT + rng.normal(0, 0.005, 3))
            if ti >= SNAP_S:
                m.axes_found = True
                set_quat(m.q_WT, (R_WT * noise).as_quat())
                set_vec3(m.w_T, w_T[i] + rng.normal(0, np.radians(0.05), 3))
                set_quat(m.q_GP, q_GP)
            add(ti, "flight/target_estimate", m, "flight")
    if "plan" in parts:
        m = msgs.MotionPlan(plan_id=1, t_start_ns=s_to_ns(PLAN_T0_S), dt_s=PLAN_DT_S, n_steps=PLAN_N,
                            lut_hash="lut-abc", t_estimate_ns=s_to_ns(PLAN_PUB_S))
        m.x_ref_W.extend(plan_x.ravel().tolist())
        m.x_ref_T.extend(np.zeros(6 * PLAN_N).tolist())
        m.u_ref_W.extend(np.zeros(3 * PLAN_N).tolist())
        m.q_WC_ref.extend(np.tile(q_WC[0], PLAN_N).tolist())
        m.report.solver, m.report.status, m.report.feasible = "ipopt", "Solve_Succeeded", True
        m.report.solve_time_s = 0.9
        i35 = int(round(PLAN_PUB_S / TRUTH_DT_S))
        set_quat(m.q_WT0, q_WT[i35]), set_vec3(m.w_T0, w_T[i35]), set_vec3(m.p_WT, P_WT)
        add(PLAN_PUB_S, "flight/plan", m, "flight")
    if "tube" in parts:
        for k in range(0, PLAN_N, 1):
            ti = plan_t[k]
            i = int(round(ti / TRUTH_DT_S))
            x = np.hstack([p_WC[i], v_WC[i]])
            z = plan_x[k] + 0.3 * (x - plan_x[k])
            m = msgs.TubeStatus(feasible=True, margin=0.1, solve_ms=7.0, status="ok", tube_hash="tube-1",
                                ucbound_hash="w-1")
            m.z_W.extend(z.tolist()), m.x_W.extend(x.tolist()), m.x_ref_W.extend(plan_x[k].tolist())
            m.z_horizon_W.extend(plan_x[k : k + 26].ravel().tolist())
            m.tube_halfwidth.extend(HALFWIDTH.tolist()), m.u_tightened_N.extend(B_U.tolist())
            m.x_tightened.extend([2.0] * 12), m.w_max.extend([0.01] * 6)
            v = np.array([0.01, -0.02, 0.0])
            m.v_W.extend(v.tolist()), m.u_W.extend((v + 0.005).tolist())
            add(ti, "flight/tube", m, "flight")
    if "timing" in parts:
        specs = [("imu_nav", "LLP", 0.016, 0.004, 0.001), ("slam", "MLP", 1.0, 0.5, 0.2),
                 ("tube_mpc", "MLP", 0.2, 0.1, 0.03)]
        for ti in np.arange(1.0, T_END_S + 1e-9, 1.0):
            m = msgs.TimingReport(llp_slowdown=10.0, mlp_slowdown=10.0, mode="deterministic")
            for name, proc, period, budget, mean in specs:
                misses = sum(1 for tm in DEADLINE_MISSES.get(name, ()) if tm <= ti)
                tk = m.tasks.add(name=name, processor=proc, period_ns=s_to_ns(period), budget_ns=s_to_ns(budget),
                                 runs=int(ti / period), mean_charged_ns=s_to_ns(mean),
                                 max_charged_ns=s_to_ns(budget * (1.3 if misses else 0.8)),
                                 deadline_misses=misses, policy="skip")
                tk.last_charged_ns = s_to_ns(mean)
            add(float(ti), "flight/timing", m, "flight")
    if "status" in parts:
        for ti in np.arange(0.0, T_END_S + 1e-9, 1.0):
            st = [s for t0, s in STATES if t0 <= ti][-1]
            add(float(ti), "flight/status", msgs.MissionStatus(state=st, armed=True), "flight")
    if "events" in parts:
        for ti, subject, sev, comp, code in EVENTS:
            add(ti, subject, msgs.Event(severity=sev, component=comp, code=code, reason=f"{code.lower()} at {ti}"),
                subject.split("/")[0])
    hz_W = []
    if "hazcam" in parts:
        R_CH = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # H z = C x, H y = -C z
        p_CH = np.array([0.1, 0.0, 0.0])
        for ti in (10.0, 20.0):
            i = int(round(ti / TRUTH_DT_S))
            pts_T = rng.uniform(-1, 1, (300, 3)) * np.array([0.25, 0.13, 0.13])
            pts_T[:, 1] = 0.13  # the +y face of the bus
            pts_W = P_WT + pts_T @ quat_to_matrix(q_WT[i]).T
            R_WC = quat_to_matrix(q_WC[i])
            pts_C = (pts_W - p_WC[i]) @ R_WC
            pts_H = (pts_C - p_CH) @ R_CH
            cloud = np.vstack([pts_H, np.full((20, 3), np.nan)])  # invalid pixels are NaN
            m = msgs.HazCamFrame(width=16, height=20, xyz_H=pack_f32(cloud), range_max_m=4.0, frame_id=int(ti))
            set_vec3(m.p_CH, p_CH), set_quat(m.q_CH, Rotation.from_matrix(R_CH).as_quat())
            add(ti, "plant/hazcam", m, "plant")
            hz_W.append(pts_W)

    out.sort(key=lambda r: r[0])
    w = SessionWriter(path, {"seed": str(seed), "config": "{}"}, chunk_size=chunk_size)
    next_flush = 5.0
    for ti, key, m in out:
        if ti >= next_flush:
            w.flush()
            next_flush += 5.0
        w.write_message(key, m, log_time_ns=s_to_ns(ti) + 1)
    w.close()
    return Fixture(path, t, p_WC, v_WC, q_WC, q_WT, w_T, clearance, plan_t, plan_x, R_GT, R_TP, hz_W, tuple(parts))


def cut(src: Path, dst: Path, fraction: float = 0.6) -> Path:
    """A copy of a session cut at `fraction` of its bytes (a recorder killed mid-write)."""
    data = Path(src).read_bytes()
    Path(dst).write_bytes(data[: int(len(data) * fraction)])
    return Path(dst)
