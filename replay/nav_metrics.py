"""Chaser navigation error against TRUTH: flight's ChaserNav (flight/nav) minus plant/truth (issue 21).

At each nav sample time (`t_sample_ns`, when the estimate was true), the truth p_WC and v_WC are
linearly interpolated and differenced with the estimate; the statistics run over every nav row
from the first valid one (health VALID, finite position and velocity) to the end of the session,
rows with a non-finite estimate or outside the truth's time range left out:
  `nav_pos_err_cm` / `nav_pos_err_p95_cm`: median / 95th percentile of |p_WC_nav - p_WC_truth| [cm];
  `nav_vel_err_mm_s` / `nav_vel_err_p95_mm_s`: the same of |v_WC_nav - v_WC_truth| [mm/s];
  `nav_samples`: the rows they are over.
Every field is None when the session has no nav, no truth, or no valid estimate over the truth.
"""

from __future__ import annotations

import numpy as np

from interfaces import msgs
from replay.session_data import Series, interp_rows

FIELDS = ("nav_pos_err_cm", "nav_pos_err_p95_cm", "nav_vel_err_mm_s", "nav_vel_err_p95_mm_s", "nav_samples")


def nav_errors(nav: Series | None, truth: Series | None) -> dict:
    """The summary fields above, from the `nav` and `truth` series of `replay.session_data.load_session`."""
    out: dict = dict.fromkeys(FIELDS)
    if nav is None or truth is None or not len(nav) or len(truth) < 2:
        return out
    p, v = np.asarray(nav["p_WC"], float), np.asarray(nav["v_WC"], float)
    finite = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(v), axis=1)
    valid = finite & (np.asarray(nav["health"]) == msgs.HEALTH_VALID)
    if not np.any(valid):
        return out
    t = np.asarray(nav.t_s, float)
    keep = finite & (np.arange(len(t)) >= int(np.argmax(valid)))
    t_tr = np.asarray(truth.t_s, float)
    p_tr = interp_rows(t[keep], t_tr, np.asarray(truth["p_WC"], float))
    v_tr = interp_rows(t[keep], t_tr, np.asarray(truth["v_WC"], float))
    e_p = np.linalg.norm(p[keep] - p_tr, axis=1)
    e_v = np.linalg.norm(v[keep] - v_tr, axis=1)
    ok = np.isfinite(e_p) & np.isfinite(e_v)  # NaN outside the truth's time range, or a NaN truth row
    if not np.any(ok):
        return out
    e_p, e_v = e_p[ok], e_v[ok]
    return {
        "nav_pos_err_cm": round(float(np.median(e_p)) * 100, 3),
        "nav_pos_err_p95_cm": round(float(np.percentile(e_p, 95)) * 100, 3),
        "nav_vel_err_mm_s": round(float(np.median(e_v)) * 1000, 3),
        "nav_vel_err_p95_mm_s": round(float(np.percentile(e_v, 95)) * 1000, 3),
        "nav_samples": int(e_p.size),
    }
