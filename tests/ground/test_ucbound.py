"""Monte Carlo uncertainty bound: vectorised vs loop-per-trial, zero covariance, monotonicity, service."""

import dataclasses
import math

import numpy as np
import pytest

from flight.control.reference import looping_plan_T, rerotate
from flight.models.tumble import propagate, quat_multiply, rk4_step, rk4_step_soa
from ground.ucbound import (
    UcBoundRequest,
    UcBoundService,
    _validate,
    draws,
    grid_indices,
    initial_truth,
    rerotate_soa,
    rotvec_to_quat,
    sigma_to_quantile,
    uc_bound,
)

J = np.array([[17023.3, 397.1, -2171.4], [397.1, 124825.7, 344.2], [-2171.4, 344.2, 129112.2]])  # [kg m^2]
W0 = np.deg2rad([0.0, 3.53, 3.53])  # [rad/s]


def request(n=50, T=20.0, **kw):
    t = np.arange(0.0, T + 1e-9, 0.2)
    p, v = looping_plan_T(t)
    base = dict(p_T=p, v_T=v, q_WT0=np.array([0.0, 0.0, 0.0, 1.0]), w_T0=W0, J_T=J,
                Sigma_q=np.deg2rad(1.0) ** 2 * np.eye(3), Sigma_w=np.deg2rad(0.05) ** 2 * np.eye(3),
                n_trials=n, seed=7)
    base.update(kw)
    return UcBoundRequest(**base)


def loop_reference(req):
    """Loop over trials, one tumble at a time with flight's propagate/rerotate: the definition."""
    V = _validate(req)
    p, v, u, n = V["p"], V["v"], V["u"], req.n_trials
    ks = grid_indices(len(p), u)
    online = req.online_updates and req.update_period_s > 0
    e0, ups = draws(req, len(ks) - 1 if online else 0)
    qt0, wt0, Jt = initial_truth(req, V, e0)
    t_grid = ks * req.dt_s
    qn, wn = propagate(V["q0"], V["w0"], V["J"], t_grid, max_step_s=req.max_step_s)
    out = np.zeros((3, n, 6))
    for i in range(n):
        Ji = Jt[i] if req.sigma_J_rel > 0 else V["J"]
        qt, wt = propagate(qt0[i], wt0[i], Ji, t_grid, max_step_s=req.max_step_s)
        qe, we = V["q0"].copy(), V["w0"].copy()
        for j, k in enumerate(ks):
            r_true = rerotate(p[k], v[k], qt[j], wt[j])
            r_nom = rerotate(p[k], v[k], qn[j], wn[j])
            r_held = rerotate(p[k], v[k], qe, we)
            out[1, i] = np.maximum(out[1, i], np.abs(r_true - r_nom))
            if online and j >= 1:
                e = ups[j - 1][i]
                qe = quat_multiply(qt[j], rotvec_to_quat(V["Lqu"] @ e[:3]))
                we = wt[j] + V["Lwu"] @ e[3:]
                r_post = rerotate(p[k], v[k], qe, we)
                out[0, i] = np.maximum(out[0, i], np.abs(r_post - r_held))
                r_held = r_post
            out[2, i] = np.maximum(out[2, i], np.abs(r_true - r_held))
            if j + 1 < len(ks):
                qq, ww = propagate(qe, we, V["J"], [0.0, u * req.dt_s], max_step_s=req.max_step_s)
                qe, we = qq[1], ww[1]
    return out


@pytest.mark.parametrize(
    "kw",
    [{}, {"sigma_J_rel": 0.05, "update_period_s": 0.6}, {"online_updates": False}, {"update_period_s": 0.0}],
)
def test_vectorised_equals_loop_per_trial(kw):
    req = request(n=6, T=10.0, **kw)
    rep = uc_bound(req)
    ref = loop_reference(req)
    ps = [sigma_to_quantile(s) for s in rep.sigmas]
    for a, name in enumerate(("w_step", "w_eq11", "w_track")):
        expect = np.stack([np.quantile(ref[a], pp, axis=0, method="higher") for pp in ps])
        np.testing.assert_allclose(getattr(rep, name), expect, rtol=1e-9, atol=1e-12)


def test_zero_covariance_gives_exactly_zero():
    rep = uc_bound(request(n=20, Sigma_q=np.zeros((3, 3)), Sigma_w=np.zeros((3, 3))))
    assert rep.ok
    assert np.all(rep.w_step == 0) and np.all(rep.w_eq11 == 0) and np.all(rep.w_track == 0)


def test_monotone_in_sigma_and_positive():
    rep = uc_bound(request(n=300, sigmas=(1.0, 2.0, 3.0)))
    assert rep.sigmas == (math.inf, 3.0, 2.0, 1.0)
    for arr in (rep.w_step, rep.w_eq11):
        assert np.all(np.diff(arr, axis=0) <= 0)
        assert np.all(arr[-1] > 0)
    np.testing.assert_array_equal(rep.w_max(2.0), rep.w_step[2])
    assert set(rep.table()) == set(rep.sigmas)


@pytest.mark.parametrize("kw", [{"online_updates": False}, {"update_period_s": 0.0}])
def test_no_online_updates_means_no_jumps_but_drift(kw):
    rep = uc_bound(request(n=30, **kw))
    assert rep.n_updates == 0 and np.all(rep.w_step == 0)
    assert np.all(rep.w_eq11[0] > 0)
    np.testing.assert_array_equal(rep.w_track, rep.w_eq11)


def test_larger_covariance_larger_bound():
    a = uc_bound(request(n=200))
    b = uc_bound(request(n=200, Sigma_q=4 * np.deg2rad(1.0) ** 2 * np.eye(3)))
    assert np.all(b.w_step[0][:3] > a.w_step[0][:3])


def test_content_hash_deterministic_and_sensitive():
    r1, r2 = uc_bound(request(n=10)), uc_bound(request(n=10))
    assert r1.content_hash == r2.content_hash and len(r1.content_hash) == 64
    assert uc_bound(request(n=10, seed=8)).content_hash != r1.content_hash
    assert uc_bound(request(n=10, w_T0=W0 * 1.001)).input_hash != r1.input_hash


def test_rerotate_soa_and_rk4_soa_match_flight_versions():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(9, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = rng.normal(size=(9, 3)) * 0.05
    p, v = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(rerotate_soa(p, v, q.T, w.T).T, rerotate(p, v, q, w), atol=1e-14)
    qa, wa = rk4_step(q, w, J, 0.5)
    qb, wb = rk4_step_soa(q.T, w.T, J, np.linalg.inv(J), 0.5)
    np.testing.assert_allclose(qb.T, qa, atol=1e-14)
    np.testing.assert_allclose(wb.T, wa, atol=1e-16)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("Sigma_q", -np.eye(3), "Sigma_q"),
        ("Sigma_w", np.full((3, 3), np.nan), "Sigma_w"),
        ("update_period_s", 0.3, "update_period_s"),
        ("update_period_s", -1.0, "update_period_s"),
        ("p_T", np.zeros((5, 2)), "p_T"),
        ("q_WT0", np.zeros(4), "q_WT0"),
        ("n_trials", 0, "n_trials"),
        ("J_T", -np.eye(3), "J_T"),
    ],
)
def test_service_rejects_bad_requests_with_named_field(field, value, match):
    svc = UcBoundService()
    rep = svc.handle(dataclasses.replace(request(n=5), **{field: value}))
    assert not rep.ok and match in rep.error
    assert svc.counters["errors"] == 1


def test_service_caches_and_never_raises():
    svc = UcBoundService(max_trials=100)
    a = svc.handle(request(n=10, request_id="a"))
    b = svc.handle(request(n=10, request_id="b"))
    assert a.ok and b.ok and b.request_id == "b" and a.content_hash == b.content_hash
    assert svc.counters["cache_hits"] == 1
    assert not svc.handle(request(n=1000)).ok  # over the service limit
    assert not svc.handle("not a request").ok
