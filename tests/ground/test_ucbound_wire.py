"""The uncertainty-bound service on the wire: conversion, errors, and a real `rdv ground` process."""

import subprocess
import sys
import time

import numpy as np
import pytest

from ground.ucbound import UcBoundService
from ground.ucbound_wire import UcBoundServer, request_from_wire
from interfaces import msgs
from interfaces.bus import BusConfig, free_local_endpoint, open_bus
from interfaces.convert import set_quat, set_vec3

J_ENVISAT = [17023.3, 397.1, -2171.4, 397.1, 124825.7, 344.2, -2171.4, 344.2, 129112.2]


def _request(n_trials=200, cov=1e-4):
    t = np.arange(0, 20.0, 0.2)
    p = np.stack([0.6 + 0.5 * np.cos(t / 10), 0.5 * np.sin(t / 10), 0 * t], axis=1)
    v = np.gradient(p, 0.2, axis=0)
    m = msgs.UcBoundRequest(request_id=7, dt_s=0.2, n_steps=len(t), n_trials=n_trials, sigma_level=3.0,
                            update_period_s=1.0, seed=1, J_T=J_ENVISAT,
                            cov_att_T=list((cov * np.eye(3)).ravel()), cov_w_T=list((cov * 1e-2 * np.eye(3)).ravel()))
    m.x_ref_T.extend(np.hstack([p, v]).ravel().tolist())
    set_quat(m.q_WT0, [0, 0, 0, 1])
    set_vec3(m.w_T0, np.deg2rad([0, 3.53, 3.53]))
    m.sigma_levels.extend([3.0, 2.0, 1.0])
    return m


def test_wire_request_converts_and_reply_carries_every_sigma_level():
    server = UcBoundServer(UcBoundService(), time.monotonic)
    reply = server.handle(_request())
    assert reply.ok, reply.error
    assert list(reply.sigma_levels) == [float("inf"), 3.0, 2.0, 1.0]  # inf: the maximum over trials
    table = np.asarray(reply.w_table).reshape(4, 6)
    assert np.all(np.diff(table, axis=0) <= 0), "bound must not grow as sigma falls"
    assert list(reply.w_max) == list(table[1]) and reply.sigma_level == 3.0 and reply.content_hash


def test_zero_covariance_gives_zero_bound():
    reply = UcBoundServer(UcBoundService(), time.monotonic).handle(_request(cov=0.0))
    assert reply.ok and max(reply.w_max) == 0.0


def test_bad_request_names_the_field_and_does_not_raise():
    m = _request()
    del m.J_T[:]
    reply = UcBoundServer(UcBoundService(), time.monotonic).handle(m)
    assert not reply.ok and "J_T" in reply.error
    with pytest.raises(ValueError, match="x_ref_T"):
        bad = _request()
        bad.n_steps = 3
        request_from_wire(bad)


@pytest.mark.integration
def test_ground_process_serves_the_bound_and_sends_the_mission_script(repo_root):
    ep = free_local_endpoint()
    bus = open_bus(BusConfig(listen=[ep]), "plant")
    flight = open_bus(BusConfig(connect=[ep]), "flight")
    cmds = flight.queue("ground/mission_cmd")
    proc = subprocess.Popen([sys.executable, "-m", "interfaces.cli", "ground", "--connect", ep,
                             "--scenario", str(repo_root / "scenarios" / "case_study.yaml"),
                             "--set", "ground.mission.start_at_s=0.032"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert flight.wait_for_peer("ground", 30.0)
        reply = flight.query("ground/ucbound", _request(), timeout_s=30.0)
        assert reply is not None and reply.ok and reply.request_id == 7
        clock = bus.publisher("plant/clock")
        time.sleep(0.3)
        for k in range(5):
            clock.put(msgs.ClockTick(tick=k, t_ns=k * 16_000_000, dt_ns=16_000_000), t_pub_ns=k * 16_000_000)
        deadline = time.monotonic() + 5
        got = []
        while time.monotonic() < deadline and not got:
            got = cmds.drain()
            time.sleep(0.05)
        assert [c.kind for c in got] == [msgs.MISSION_CMD_START]
        assert flight.check_peers(["ground"]) == []
    finally:
        proc.send_signal(2)
        out, _ = proc.communicate(timeout=20)
        flight.close()
        bus.close()
    assert proc.returncode == 0, out
