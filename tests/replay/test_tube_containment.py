"""The tube check against truth: inside, an exit by navigation error, an exit with the estimate out too,
and no verdict without the half-widths (a v1.0 session)."""

import numpy as np

from replay.session_data import Series
from replay.tube_containment import containment


def _series(n=50, exit_at=(), est_out_at=(), hw=0.02):
    t = np.arange(n) * 0.2
    z = np.zeros((n, 6))
    z[:, 1] = 0.01 * t  # the nominal moves along W y at 1 cm/s
    z[:, 4] = 0.01
    x_true = z.copy()
    x_nav = z.copy()
    for k in exit_at:
        x_true[k, 2] += hw + 0.005  # 5 mm outside along p_z
    for k in est_out_at:
        x_true[k, 4] += 0.01 + hw  # the estimate out too (a failed solve)
        x_nav[k, 4] += 0.01 + hw
    halfw = np.full((n, 6), hw)
    tube = Series(t, {"z_W": z, "x_W": x_nav, "tube_halfwidth": halfw})
    truth = Series(t, {"p_WC": x_true[:, :3], "v_WC": x_true[:, 3:]})
    return tube, truth


def test_a_true_state_inside_the_tube_is_all_contained():
    r = containment(*_series())
    assert r["tube_containment"] == 1.0 and r["tube_steps"] == 50 and r["tube_exits"] == []


def test_exits_are_episodes_with_axis_size_and_cause():
    r = containment(*_series(exit_at=(10, 11, 12), est_out_at=(30,)))
    assert r["tube_containment"] == round(1 - 4 / 50, 5)
    e1, e2 = r["tube_exits"]
    assert e1["t_s"] == 2.0 and abs(e1["duration_s"] - 0.4) < 1e-9 and e1["axis"] == "p_z" and e1["unit"] == "m"
    assert abs(e1["size"] - 0.005) < 1e-6 and e1["cause"] == "navigation"  # the estimate stayed inside
    assert e2["axis"] == "v_y" and e2["cause"] == "disturbance"


def test_without_half_widths_there_is_no_verdict():
    tube, truth = _series()
    tube.fields["tube_halfwidth"] = np.full((50, 6), np.nan)  # v1.0: never set
    r = containment(tube, truth)
    assert r["tube_containment"] is None and r["tube_steps"] == 0
