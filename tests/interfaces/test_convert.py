"""interfaces.convert: the fast path of set_vec3 / set_quat writes what float() of each element wrote."""

import numpy as np
import pytest

from interfaces import msgs
from interfaces.convert import set_quat, set_vec3


def _reference(field, a, names):
    for n, v in zip(names, (float(v) for v in a), strict=True):
        setattr(field, n, v)


@pytest.mark.parametrize(
    "a",
    [
        np.array([0.1, -2.0 / 3.0, 1e-300]),
        np.array([np.pi, np.e, -0.0], dtype=np.float32),
        np.array([1, 2, 3]),  # integers: the slow path
        [0.5, 2, np.float64(1e308)],
        (np.float32(0.1), 0.2, 3),
        np.arange(6.0)[::2],  # a strided view
    ],
)
def test_set_vec3_writes_the_same_bytes(a):
    fast, ref = msgs.ChaserNav(), msgs.ChaserNav()
    set_vec3(fast.p_WC, a)
    _reference(ref.p_WC, a, "xyz")
    assert fast.SerializeToString() == ref.SerializeToString()


def test_set_quat_writes_the_same_bytes_and_bad_lengths_still_fail():
    q = np.array([0.1, 0.2, 0.3, np.sqrt(1 - 0.14)])
    fast, ref = msgs.ChaserNav(), msgs.ChaserNav()
    set_quat(fast.q_WC, q)
    _reference(ref.q_WC, q, "xyzw")
    assert fast.SerializeToString() == ref.SerializeToString()
    with pytest.raises(ValueError):
        set_vec3(fast.p_WC, np.zeros(4))
    with pytest.raises(ValueError):
        set_quat(fast.q_WC, [1.0, 0.0])
