"""The BOUND query on the wire: flight's message decodes on ground's side; replies and their failures."""

from __future__ import annotations

import numpy as np

from flight.config import BoundConfig
from flight.pipeline.bound_client import make_query, query_msg, reply_from_msg
from ground.ucbound_wire import request_from_wire
from interfaces import msgs

J = np.diag([17023.3, 124825.7, 129112.2])  # [kg m^2]


class _Plan:
    t_start_ns = 5_000_000_000
    dt_s = 0.2
    x_ref_T = np.column_stack([np.linspace(1.5, 0.55, 11), np.zeros((11, 5))])


def _query(update_cov=None):
    return make_query(3, _Plan(), np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.06, 0.06]), 0,
                      np.array([0.0, -0.75, 0.0]), np.eye(3) * 1e-4, np.eye(3) * 1e-6, J, BoundConfig(), 1.0, 7,
                      update_cov)  # fmt: skip


def test_query_decodes_on_ground_with_the_state_at_the_plan_start():
    q = _query((np.eye(3) * 4e-6, np.eye(3) * 1e-8))
    req = request_from_wire(msgs.UcBoundRequest.FromString(query_msg(q).SerializeToString()))
    assert req.p_T.shape == (11, 3) and req.dt_s == 0.2 and req.update_period_s == 1.0
    assert req.sigmas == (3.0, 2.0, 1.0)
    np.testing.assert_allclose(req.Sigma_q_update, np.eye(3) * 4e-6)
    # 5 s of tumble about the principal axes from the estimate time to the plan start
    assert np.degrees(2 * np.arccos(min(1.0, abs(req.q_WT0[3])))) > 20.0


def test_without_update_statistics_ground_uses_the_estimate_covariance():
    req = request_from_wire(msgs.UcBoundRequest.FromString(query_msg(_query()).SerializeToString()))
    assert req.Sigma_q_update is None and req.Sigma_w_update is None


def test_replies_timeout_error_and_table():
    assert not reply_from_msg(None, 3).ok and "timeout" in reply_from_msg(None, 3).error
    bad = reply_from_msg(msgs.UcBoundReply(request_id=3, ok=False, error="bad request: x_ref_T"), 3)
    assert not bad.ok and "x_ref_T" in bad.error
    m = msgs.UcBoundReply(request_id=3, ok=True, content_hash="ab" * 32)
    m.sigma_levels.extend([float("inf"), 3.0, 1.0])
    m.w_table.extend(np.arange(18, dtype=float).tolist())
    r = reply_from_msg(m, 3)
    assert r.ok and sorted(r.table) == [1.0, 3.0, float("inf")]
    np.testing.assert_array_equal(r.table[3.0], np.arange(6, 12))
    m.w_table.pop()
    assert not reply_from_msg(m, 3).ok
