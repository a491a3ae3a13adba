"""`rdv run`: its report step (a real `rdv replay report` subprocess) and its clean stop on a signal."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from interfaces.launch import RunResult, summarise, write_report
from tests.replay.session_fixture import EVENTS, build_session


def test_the_report_of_a_session_is_written_and_its_index_returned(tmp_path):
    fx = build_session(tmp_path / "s.mcap")
    index = write_report(fx.path, tmp_path / "report")
    assert index == tmp_path / "report" / "index.md" and index.exists()
    assert len(list((tmp_path / "report").glob("*.png"))) >= 4


def test_a_file_that_is_no_session_gives_no_report_and_says_why(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert write_report(bad, tmp_path / "report") is None
    assert "no report" in capsys.readouterr().err


def test_summary_of_a_session_counts_every_topic_and_has_the_last_status_events_and_verdict(tmp_path):
    fx = build_session(tmp_path / "s.mcap")
    s = summarise(RunResult(tmp_path, fx.path, {"plant": 0}, 12.0))
    with open(fx.path, "rb") as f:
        counts: dict = {}
        for _s, ch, _m in make_reader(f).iter_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
    assert s["messages"] == dict(sorted(counts.items())) and "session_error" not in s
    assert s["final_state"] == "MISSION_MATED"
    assert s["events"] == [f"{sub.split('/')[0]}:{code}: {code.lower()} at {t}" for t, sub, _sev, _c, code in EVENTS]
    assert "evaluation_error" not in s and s["sim_time_s"] == 60.0 and s["realtime_factor"] == 5.0
    assert s["mp_pos_err_cm"] == pytest.approx(2.0, abs=0.05)  # the fixture ends MP_OFFSET_W = 2 cm off


def test_summary_of_a_cut_session_says_what_failed_and_still_evaluates_the_salvaged_part(tmp_path):
    fx = build_session(tmp_path / "s.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(fx.path.read_bytes()[: fx.path.stat().st_size // 2])
    s = summarise(RunResult(tmp_path, cut, {"plant": 0}, 12.0))
    assert "session_error" in s and "evaluation_error" not in s
    assert 0 < s["sim_time_s"] < 60.0 and s["success"] is False


def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:  # the field after the state is the parent pid
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.integration
def test_sigterm_to_rdv_run_stops_every_process_it_started(tmp_path, repo_root):
    scenario = str(repo_root / "scenarios" / "case_study_short.yaml")
    cmd = [sys.executable, "-m", "interfaces.cli", "run", scenario, "--out-dir", str(tmp_path / "run"),
           "--processes", "recorder,flight,plant", "--insecure", "--no-report"]  # fmt: skip
    rdv = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))  # as a background job
    try:
        deadline = time.monotonic() + 60.0
        while len(_children(rdv.pid)) < 3 and time.monotonic() < deadline:
            time.sleep(0.2)
        kids = _children(rdv.pid)
        assert len(kids) == 3, kids
        time.sleep(3.0)  # the processes are importing and connecting
        rdv.send_signal(signal.SIGTERM)
        out, _ = rdv.communicate(timeout=90)
    finally:
        if rdv.poll() is None:
            rdv.kill()
    assert "stopped by a signal" in out, out[-2000:]
    assert not [k for k in kids if _alive(k)], "processes left running after SIGTERM"


def test_run_processes_get_one_openblas_thread_unless_the_caller_set_it(monkeypatch):
    from interfaces.launch import process_env

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    env = process_env()
    assert env["OPENBLAS_NUM_THREADS"] == "1" and env["PYTHONUNBUFFERED"] == "1"
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    assert process_env()["OPENBLAS_NUM_THREADS"] == "2"
