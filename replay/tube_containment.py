"""The tube guarantee against TRUTH: is the plant's true Chaser state inside z + S at every MPC step?

Robust tube MPC promises x in z + S (S the RPI set the MPC enforces, which contains Z) for every
disturbance in W. Flight's own check compares its navigation estimate with z, which the QP already
forces into S: it cannot fail. This one compares the plant's truth, per axis of the state
x = [p_W, v_W], with the nominal z and the half-widths the same TubeStatus carries (v1.1).

  `tube_containment`: the fraction of MPC steps (TubeStatus rows with z and half-widths) at which the
      true state is inside the box on all six axes; None without such rows.
  `tube_steps`: how many steps it is over.
  `tube_exits`: the episodes of consecutive steps outside, each {t_s, duration_s, axis, size, unit,
      cause}: the first step's time, the axis with the largest excess over the half-width and that
      excess (its largest over the episode), and the cause: "navigation" when flight's own estimate x
      was inside z + S (the state left the tube by navigation error, which the tube's W must then cover),
      "disturbance" when the estimate had left it too. `tube_exit_count`: their number (campaign tables).
"""

from __future__ import annotations

import numpy as np

from replay.session_data import Series, interp_rows

AXES = ("p_x", "p_y", "p_z", "v_x", "v_y", "v_z")
UNITS = ("m", "m", "m", "m/s", "m/s", "m/s")
FIELDS = ("tube_containment", "tube_steps", "tube_exits", "tube_exit_count")


def containment(tube: Series | None, truth: Series | None) -> dict:
    """The FIELDS above from the `tube` and `truth` series of `replay.session_data.load_session`."""
    out: dict = {"tube_containment": None, "tube_steps": 0, "tube_exits": [], "tube_exit_count": 0}
    if tube is None or truth is None or not len(tube) or len(truth) < 2:
        return out
    z = np.asarray(tube["z_W"], float)
    hw = np.asarray(tube["tube_halfwidth"], float)
    x_nav = np.asarray(tube["x_W"], float)
    t = np.asarray(tube.t_s, float)
    t_tr = np.asarray(truth.t_s, float)
    x_tr = np.hstack([interp_rows(t, t_tr, np.asarray(truth["p_WC"], float)),
                      interp_rows(t, t_tr, np.asarray(truth["v_WC"], float))])  # fmt: skip
    ok = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(hw), axis=1) & np.all(np.isfinite(x_tr), axis=1)
    if not np.any(ok):
        return out
    t, z, hw, x_nav, x_tr = t[ok], z[ok], hw[ok], x_nav[ok], x_tr[ok]
    excess = np.abs(x_tr - z) - hw  # > 0: outside on that axis
    outside = np.any(excess > 0.0, axis=1)
    nav_inside = np.all(np.abs(x_nav - z) <= hw * (1 + 1e-9), axis=1) & np.all(np.isfinite(x_nav), axis=1)
    out["tube_steps"] = int(len(t))
    out["tube_containment"] = round(float(1.0 - outside.mean()), 5)
    exits = []
    k = 0
    while k < len(t):
        if not outside[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(t) and outside[j + 1]:
            j += 1
        ep = excess[k : j + 1]
        i, a = np.unravel_index(int(np.argmax(ep)), ep.shape)
        exits.append({"t_s": round(float(t[k]), 3), "duration_s": round(float(t[j] - t[k]), 3), "axis": AXES[a],
                      "size": round(float(ep[i, a]), 5), "unit": UNITS[a],
                      "cause": "navigation" if bool(np.all(nav_inside[k : j + 1])) else "disturbance"})  # fmt: skip
        k = j + 1
    out["tube_exits"] = exits
    out["tube_exit_count"] = len(exits)  # a scalar for the campaign tables
    return out
