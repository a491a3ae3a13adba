"""`load_session(streams=...)`: only the series asked for are decoded, the same as a full load,
and every topic is still counted (complete file: one chunk scan; cut file: salvage)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from mcap.reader import make_reader

from replay.session_data import load_session
from tests.replay.session_fixture import build_session


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    return build_session(tmp_path_factory.mktemp("sd") / "s.mcap")


def _library_counts(path) -> dict:
    with open(path, "rb") as f:
        return dict(Counter(ch.topic for _s, ch, _m in make_reader(f).iter_messages()))


def test_only_the_streams_asked_for_are_decoded_and_they_equal_a_full_load(fx):
    full = load_session(fx.path)
    part = load_session(fx.path, streams=("truth", "timing", "events"))
    assert part.nav is None and part.target_estimate is None and part.tube is None and part.status is None
    assert part.plans == [] and part.hazcam == [] and part.ft_cmd is None
    assert np.array_equal(part.truth.t_s, full.truth.t_s)
    for name in full.truth.fields:
        assert np.array_equal(part.truth[name], full.truth[name], equal_nan=True), name
    assert part.events == full.events and len(part.events) == 6
    assert part.timing.keys() == full.timing.keys()
    assert np.array_equal(part.timing["slam"].deadline_misses, full.timing["slam"].deadline_misses)
    assert part.counts == full.counts == _library_counts(fx.path)  # every topic, decoded or not
    assert part.metadata == full.metadata and part.metadata["rdv.session"]["seed"] == "0"


def test_an_unknown_stream_is_refused_by_name(fx):
    with pytest.raises(ValueError, match="truht"):
        load_session(fx.path, streams=("truht",))


def test_a_cut_file_is_salvaged_with_the_streams_asked_for(fx, tmp_path):
    with open(fx.path, "rb") as f:
        ends = sorted(c.chunk_start_offset + c.chunk_length for c in make_reader(f).get_summary().chunk_indexes)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(fx.path.read_bytes()[: ends[len(ends) // 2] + 10])  # half the chunks and a bit
    d = load_session(cut, streams=("truth",))
    assert not d.complete and d.salvage_error
    assert d.nav is None and 0 < len(d.truth) < len(fx.t_s)
    assert d.counts["rdv/@v1/flight/nav"] > 0  # counted though not decoded
