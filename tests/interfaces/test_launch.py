"""`rdv run`'s report step: the PNG report written by a real `rdv replay report` subprocess."""

from __future__ import annotations

from interfaces.launch import write_report
from tests.replay.session_fixture import build_session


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
