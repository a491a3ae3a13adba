"""LUT file format: content hash, format version refusal, nearest neighbour, start-state warm start."""

import json

import numpy as np
import pytest

from flight.planning import lut as lutmod
from flight.planning.lut import FORMAT_VERSION, Lut, LutError, load_lut
from flight.planning.target_motion import propagate_fast

J = np.diag([17023.3, 124825.7, 129112.2])


def _arrays(n=5, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = rng.uniform(-0.08, 0.08, (n, 3))
    return {
        "entry": np.arange(n),
        "q_WT0": q,
        "w_T0": w,
        "delay_s": np.zeros(n),
        "q_WT_start": q.copy(),
        "w_T_start": w.copy(),
        "P_free_rel": rng.standard_normal((n, 8, 3)),
        "bc_rel": rng.standard_normal((n, 4, 3)),
        "cost": rng.uniform(size=n),
        "feasible": np.ones(n, dtype=bool),
        "J_T": J,
        "p_T_MP": np.array([0.55, 0, 0]),
        "p_WC0_rel": np.array([0, -1.5, 0.0]),
        "t_f_s": np.array(60.0),
        "degree": np.array(5),
        "n_free": np.array(8),
    }


def test_round_trip_and_hash(tmp_path):
    lut = Lut.from_entries(_arrays(), {"note": "test"})
    path = lut.save(tmp_path / "lut.npz")
    back = load_lut(path, expected_hash=lut.hash)
    assert back.hash == lut.hash and back.n_entries == 5
    np.testing.assert_array_equal(back.arrays["P_free_rel"], lut.arrays["P_free_rel"])
    other = Lut.from_entries(_arrays(seed=1))
    assert other.hash != lut.hash


def test_bytes_round_trip_for_ground_transport():
    lut = Lut.from_entries(_arrays())
    back = lutmod.lut_from_bytes(lut.to_bytes(), expected_hash=lut.hash)
    assert back.hash == lut.hash
    with pytest.raises(LutError):
        lutmod.lut_from_bytes(b"not a lut")


def test_tampered_content_refused_naming_both_hashes(tmp_path):
    lut = Lut.from_entries(_arrays())
    path = lut.save(tmp_path / "lut.npz")
    with np.load(path) as z:
        files = {k: z[k] for k in z.files}
    files["cost"] = files["cost"] + 1.0
    np.savez(path, **files)
    with pytest.raises(LutError) as exc:
        load_lut(path)
    msg = str(exc.value)
    assert (
        lut.hash in msg
        and lutmod.content_hash({k: files[k] for k in lutmod.ARRAY_KEYS}, str(files["meta_json"])) in msg
    )


def test_wrong_expected_hash_refused(tmp_path):
    lut = Lut.from_entries(_arrays())
    path = lut.save(tmp_path / "lut.npz")
    with pytest.raises(LutError) as exc:
        load_lut(path, expected_hash="0" * 64)
    assert "0" * 64 in str(exc.value) and lut.hash in str(exc.value)


def test_wrong_format_version_refused(tmp_path):
    lut = Lut.from_entries(_arrays())
    path = lut.save(tmp_path / "lut.npz")
    with np.load(path) as z:
        files = {k: z[k] for k in z.files}
    meta = json.loads(str(files["meta_json"]))
    meta["format_version"] = FORMAT_VERSION + 1
    files["meta_json"] = np.array(json.dumps(meta, sort_keys=True))
    np.savez(path, **files)
    with pytest.raises(LutError) as exc:
        load_lut(path)
    assert f"format_version {FORMAT_VERSION + 1}" in str(exc.value) and f"reads {FORMAT_VERSION}" in str(exc.value)


def test_nearest_neighbour_and_quaternion_sign():
    arr = _arrays(n=20)
    lut = Lut.from_entries(arr)
    for i in (0, 7, 19):
        q = -arr["q_WT0"][i]  # same attitude, other sign
        w = arr["w_T0"][i] + 1e-5
        assert lut.nearest(q, w) == i
    arr["feasible"][7] = False
    lut = Lut.from_entries(arr)
    assert lut.nearest(arr["q_WT0"][7], arr["w_T0"][7]) != 7


def test_distance_normalisation():
    arr = _arrays(n=2)
    arr["q_WT0"] = np.array([[0, 0, 0, 1.0], [0, 0, np.sin(0.05), np.cos(0.05)]])
    arr["w_T0"] = np.zeros((2, 3))
    lut = Lut.from_entries(arr)
    d = lut.distances(np.array([0, 0, 0, 1.0]), np.array([0.001, 0, 0]))
    np.testing.assert_allclose(d, [60 * 0.001, np.hypot(0.1, 0.06)], rtol=1e-9)


def test_warm_start_matches_approach_start_state():
    arr = _arrays(n=10)
    q0 = np.array([0.1, 0.2, -0.3, 0.9])
    w0 = np.array([0.0, 0.06, 0.06])
    qs, ws = propagate_fast(q0, w0, J, [0.0, 6.0, 12.0, 18.0])
    arr["q_WT_start"][4], arr["w_T_start"][4] = qs[2], ws[2]  # entry 4 = this tumble 12 s later
    lut = Lut.from_entries(arr)
    ws_ = lut.warm_start(q0, w0, J, [0.0, 6.0, 12.0, 18.0])
    assert ws_.delay_s == 12.0 and ws_.distance < 1e-6
    np.testing.assert_array_equal(ws_.P_free_rel, arr["P_free_rel"][4])
    assert ws_.lut_hash == lut.hash


def test_scenario_mismatch_refused():
    lut = Lut.from_entries(_arrays())
    lut.check_scenario(3.0 * J, 60.0, 8, 5)  # inertia up to scale is fine
    with pytest.raises(LutError):
        lut.check_scenario(np.diag([1.0, 2.0, 3.0]), 60.0, 8, 5)
    with pytest.raises(LutError):
        lut.check_scenario(J, 30.0, 8, 5)


def test_warm_start_prefers_cheapest_well_matched_delay():
    arr = _arrays(n=10)
    q0 = np.array([0.1, 0.2, -0.3, 0.9])
    w0 = np.array([0.0, 0.06, 0.06])
    delays = [0.0, 6.0, 12.0, 18.0]
    qs, ws = propagate_fast(q0, w0, J, delays)
    for row, k, cost in ((2, 1, 5.0), (6, 3, 1.0)):  # rows matching the query 6 s and 18 s later
        arr["q_WT_start"][row], arr["w_T_start"][row], arr["cost"][row] = qs[k], ws[k], cost
    lut = Lut.from_entries(arr)
    ws_ = lut.warm_start(q0, w0, J, delays)
    assert ws_.delay_s == 18.0 and ws_.distance < 1e-6
    np.testing.assert_array_equal(ws_.P_free_rel, arr["P_free_rel"][6])
