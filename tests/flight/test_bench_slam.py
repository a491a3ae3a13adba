"""`rdv bench slam` scoring: medians of the causal estimates against the truth, and the smoothed diagnostic."""

import numpy as np

from flight import bench_slam as bs
from flight.estimation.slam import ChaserNav, SlamOutput


def _out(t_ns: int, p, v) -> SlamOutput:
    c = ChaserNav(
        t_ns, np.asarray(p, float), np.asarray(v, float), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3),
        np.eye(6), np.eye(3), np.eye(3), np.zeros(6),
    )
    return SlamOutput(c, None)


def test_score_medians_and_the_smoothed_velocity_are_over_the_same_keyframes():
    run = bs.Run("synthetic")
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for i, dv in enumerate([1.0, 2.0, 3.0, 10.0]):  # [mm/s] causal velocity errors along x
        t = (i + 1) * 1_000_000_000
        run.outputs.append(_out(t, [0.01 * i, 0.0, 0.0], [dv * 1e-3, 0.0, 0.0]))
        run.truth[t] = bs.Truth(np.zeros(3), np.zeros(3), q, np.zeros(3), np.zeros(3), q, np.zeros(3))
        run.v_smoothed[t] = np.array([0.0, 0.5e-3, 0.0])  # [m/s] the final graph's: 0.5 mm/s off
    run.outputs.append(_out(9_000_000_000, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))  # no truth: not scored
    s = bs.score(run, np.diag([1.0, 2.0, 3.0]), np.eye(3), np.zeros(3))
    assert np.isclose(s["chaser_vel_mm_s"], 2.5) and np.isclose(s["chaser_pos_cm"], 1.5)
    assert np.isclose(s["chaser_vel_smoothed_mm_s"], 0.5)
    assert s["keyframes"] == 5 and np.isnan(s["target_att_deg"])


def test_a_live_run_waits_for_the_truth_of_its_last_keyframe():
    """The truth of the last tick may arrive after the run's last step: it is taken from the inbox
    (and one still missing after the timeout leaves the keyframe unscored, without an error)."""
    import threading

    from interfaces import msgs

    run = bs.Run("live")
    feeder = bs._Feeder.__new__(bs._Feeder)  # only its truth decoding is used here
    feeder.run, feeder.rec = run, None
    t_last = 5_000_000_000
    run.outputs.append(_out(t_last, np.zeros(3), np.zeros(3)))
    late = msgs.TruthState()
    late.header.t_sample_ns = t_last
    late.q_WC.w = late.q_WT.w = 1.0
    newer = msgs.TruthState()
    newer.header.t_sample_ns = t_last + 16_000_000
    inbox = [(2, late), (2, newer), (0, msgs.ImuSample())]
    lock = threading.Lock()
    bs._drain_last_truth(run, feeder, inbox, lock, timeout_s=0.5)
    assert t_last in run.truth and len(inbox) == 2  # the newer truth and the IMU sample stay
    run.outputs.append(_out(t_last + 1_000_000_000, np.zeros(3), np.zeros(3)))
    bs._drain_last_truth(run, feeder, [], lock, timeout_s=0.05)
    assert t_last + 1_000_000_000 not in run.truth
