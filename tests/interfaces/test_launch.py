"""`rdv run`: its report step (a real `rdv replay report` subprocess) and its clean stop on a signal."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from interfaces.launch import RunResult, classify, summarise, write_report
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


# --------------------------------------------------------------------------- issue 21: outcome and exit code


def _outcome(tmp_path, codes=None, **session) -> dict:
    """summarise() of a written session (the real evaluator, a subprocess) with these process exit codes."""
    from tests.replay.test_evaluate import write_outcome_session

    path = tmp_path / "s.mcap"
    write_outcome_session(path, **session)
    return summarise(RunResult(tmp_path, path, codes or {"recorder": 0, "flight": 0, "plant": 0}, 10.0))


def test_a_successful_mate_is_outcome_mated_exit_0(tmp_path):
    s = _outcome(tmp_path, codes={"recorder": 0, "flight": 0, "plant": -signal.SIGINT, "ground": 130})
    assert (s["outcome"], s["exit_code"], s["outcome_why"]) == ("mated", 0, []) and s["success"] is True


def test_a_run_that_never_mates_is_outcome_failed_exit_1(tmp_path):
    s = _outcome(tmp_path, mated=False)
    assert (s["outcome"], s["exit_code"]) == ("failed", 1) and "never MATED" in s["outcome_why"]


def test_a_declared_refusal_is_outcome_refused_exit_3_with_its_reason(tmp_path):
    s = _outcome(tmp_path, mated=False, refusal=("cannot_characterise", "no principal axes in 3 windows"))
    assert (s["outcome"], s["exit_code"]) == ("refused", 3)
    assert s["refused"] is True and s["refusal_reason"] == "cannot_characterise"
    assert s["refusal_text"] == "no principal axes in 3 windows" and "cannot_characterise" in s["outcome_why"][0]


def test_a_refusal_with_a_collision_is_a_failure(tmp_path):
    s = _outcome(tmp_path, mated=False, refusal=("other", "x"), collision_s=(12.0,))
    assert (s["outcome"], s["exit_code"]) == ("failed", 1) and s["collisions"] == 1


def test_a_process_that_crashed_or_was_killed_makes_the_run_crashed_exit_4_even_when_it_mated(tmp_path):
    s = _outcome(tmp_path, codes={"recorder": 0, "flight": 0, "plant": -signal.SIGKILL})
    assert (s["outcome"], s["exit_code"]) == ("crashed", 4) and s["success"] is True
    assert s["outcome_why"] == [f"plant exited {-signal.SIGKILL}"]
    s = _outcome(tmp_path, codes={"recorder": 0, "flight": 3, "plant": 0})
    assert s["outcome"] == "crashed" and s["outcome_why"] == ["flight exited 3"]


def test_a_timeout_a_stop_no_session_or_a_failed_evaluation_is_crashed(tmp_path):
    from tests.replay.test_evaluate import write_outcome_session

    path = tmp_path / "s.mcap"
    write_outcome_session(path)
    s = summarise(RunResult(tmp_path, path, {"plant": 0}, 10.0, timed_out=True))
    assert s["outcome"] == "crashed" and "wall-clock limit" in s["outcome_why"][0]
    s = summarise(RunResult(tmp_path, path, {"plant": 0}, 10.0, stopped=True))
    assert s["outcome"] == "crashed" and s["outcome_why"] == ["stopped by a signal"]
    s = summarise(RunResult(tmp_path, tmp_path / "none.mcap", {"plant": 0}, 10.0))
    assert (s["session"], s["outcome"], s["exit_code"]) == (None, "crashed", 4)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    s = summarise(RunResult(tmp_path, bad, {"plant": 0}, 10.0))
    assert s["outcome"] == "crashed" and s["outcome_why"][0].startswith("session unreadable: InvalidMagic")
    # the evaluator's own failure (a timeout, a traceback) as summarise records it
    s = classify({"session": str(path), "success": True, "evaluation_error": ["ValueError: boom"]},
                 RunResult(tmp_path, path, {"plant": 0}, 10.0))  # fmt: skip
    assert (s["outcome"], s["exit_code"]) == ("crashed", 4) and "boom" in s["outcome_why"][0]


def test_a_process_that_refused_its_configuration_gives_exit_2(tmp_path):
    s = _outcome(tmp_path, codes={"recorder": 0, "flight": 130, "plant": 2})
    assert (s["outcome"], s["exit_code"]) == ("config_error", 2)
    assert s["outcome_why"] == ["plant exited 2 (its configuration or arguments refused)"]


def _rdv_run(tmp_path, *args, timeout_s=240):
    cmd = [sys.executable, "-m", "interfaces.cli", "run", *args, "--out-dir", str(tmp_path / "run"),
           "--insecure", "--no-report"]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)


def test_a_bad_scenario_value_exits_2_naming_the_field_before_starting_anything(tmp_path, repo_root):
    cp = _rdv_run(tmp_path, str(repo_root / "scenarios" / "case_study.yaml"), "--set", "duration_s=-5")
    assert cp.returncode == 2 and "duration_s" in cp.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.integration
def test_rdv_run_exit_codes_of_real_runs_failed_config_error_and_crashed(tmp_path, repo_root):
    """Real processes: a 3 s run without the pipeline never mates (1); a plant field out of range is refused
    by the plant (2, the field named); SIGKILL to the plant mid-run is a crash (4)."""
    scenario = str(repo_root / "scenarios" / "case_study_short.yaml")
    base = [scenario, "--processes", "recorder,flight,plant", "--set", "flight.pipeline.enabled=false"]
    cp = _rdv_run(tmp_path / "a", *base, "--set", "duration_s=3")
    summary = json.loads((tmp_path / "a" / "run" / "summary.json").read_text())
    assert cp.returncode == 1, cp.stdout[-2000:] + cp.stderr[-2000:]
    assert (summary["outcome"], summary["exit_code"]) == ("failed", 1) and summary["sim_time_s"] > 2.5
    assert summary["nav_pos_err_cm"] is not None and summary["refused"] is False

    cp = _rdv_run(tmp_path / "b", *base, "--set", "plant.hazcam.rate_hz=1000")
    assert cp.returncode == 2 and "plant.hazcam.rate_hz" in cp.stderr, cp.stderr[-2000:]

    cmd = [sys.executable, "-m", "interfaces.cli", "run", *base, "--set", "duration_s=300", "--out-dir",
           str(tmp_path / "c"), "--insecure", "--no-report"]  # fmt: skip
    rdv = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (tmp_path / "c" / "session.mcap").exists():
            time.sleep(0.2)
        time.sleep(8.0)  # the plant is ticking
        plant = [k for k in _children(rdv.pid) if "plant" in Path(f"/proc/{k}/cmdline").read_text()]
        assert len(plant) == 1
        os.kill(plant[0], signal.SIGKILL)
        out, _ = rdv.communicate(timeout=120)
    finally:
        if rdv.poll() is None:
            rdv.kill()
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert rdv.returncode == 4, out[-2000:]
    assert summary["outcome"] == "crashed" and f"plant exited {-signal.SIGKILL}" in summary["outcome_why"]
    assert "rdv run: plant exited -9" in out


@pytest.mark.integration
def test_rdv_run_exits_3_when_flight_refuses_the_mission(tmp_path, repo_root):
    """Real processes: the pipeline gets 1 s to characterise after a 5 s observation and refuses on its first
    failure (flight's MISSION_REFUSED, then SAFE_HOLD and its own exit); rdv run reads it back from the session."""
    cp = _rdv_run(tmp_path, str(repo_root / "scenarios" / "case_study_short.yaml"), "--processes",
                  "recorder,flight,plant", "--set", "flight.coordinator.auto_start=true", "--set",
                  "flight.coordinator.observe_s=5", "--set", "flight.pipeline.characterize_timeout_s=1", "--set",
                  "flight.pipeline.refuse_after_failures=1", "--set", "duration_s=120")  # fmt: skip
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert cp.returncode == 3, cp.stdout[-2000:] + cp.stderr[-2000:]
    assert (summary["outcome"], summary["exit_code"], summary["refused"]) == ("refused", 3, True)
    assert summary["refusal_reason"] == "cannot_characterise" and "no characterised Target" in summary["refusal_text"]
    assert summary["final_state"] == "MISSION_SAFE_HOLD" and summary["collisions"] == 0
    assert summary["sim_time_s"] < 100.0  # flight ended the run itself, long before the plant's 120 s
    assert "outcome refused (exit 3)" in cp.stdout
