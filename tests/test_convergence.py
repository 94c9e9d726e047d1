"""The convergence rule: bounds hold from the reported time to the end, for >= one orbit."""

import math

import numpy as np
import pytest
from conftest import GEOMETRIES
from hypothesis import given
from hypothesis import strategies as st

from mobius_formation import load_scenario, simulate
from mobius_formation.analysis.convergence import (
    MIN_SAMPLES_PER_PERIOD,
    orbit_period,
    time_to_converge,
)
from mobius_formation.model.geometry import Geometry

TOL, QTOL = 0.05, 0.01


# ---------------------------------------------------------------- the orbit period
@pytest.mark.parametrize("name", sorted(GEOMETRIES))
def test_period_is_the_length_of_f_of_C_over_s_d(name):
    """``2 pi |sigma| / s_d`` against ``oint |f'(z)| |dz| / s_d`` computed from the map itself
    (central differences of ``f`` along the unit circle of the normalised frame)."""
    g = Geometry.from_circles(*GEOMETRIES[name])
    s_d = 0.06
    phi = np.linspace(0.0, 2 * np.pi, 20001)
    z = np.exp(1j * phi)
    w = g.f(z)
    length = np.sum(np.abs(np.diff(w)))  # polygon length of f(C)
    assert orbit_period(g.sigma, s_d) == pytest.approx(length / s_d, rel=1e-6)


def test_period_of_the_paper_example_in_closed_form():
    # alpha_small = 1/2, s_d = 0.06: 2 pi * 0.5 / 0.06 = 52.36 s
    assert orbit_period(0.5, 0.06) == pytest.approx(50 * math.pi / 3, rel=1e-15)
    assert orbit_period(-0.5, 0.06) == orbit_period(0.5, 0.06)


# ---------------------------------------------------------------- synthetic, closed form
def _verdict(t, err, q, period, **kw):
    return time_to_converge(t, err, q, orbit_tol=TOL, q_tol=QTOL, q_target=1.0, period=period, **kw)


def test_exponential_decay_converges_at_the_first_sample_after_the_crossing():
    # err = 0.4 e^{-t/20} crosses 0.05 at t* = 20 ln 8 = 41.59 s; q at its target
    t = np.linspace(0.0, 200.0, 2001)
    err = 0.4 * np.exp(-t / 20.0)
    v = _verdict(t, err, np.ones_like(t), period=50.0)
    t_star = 20.0 * math.log(8.0)
    assert v.status == "converged"
    assert t_star <= v.time < t_star + 0.1 + 1e-9
    assert v.held_for == pytest.approx(200.0 - v.time)


def test_once_per_orbit_spike_moves_the_verdict_past_the_last_spike():
    # a decaying envelope with a narrow spike once per period P = 50 s: spike n (at t = 25 +
    # 50 n) has height 0.4 * 0.7^n; the last above 0.05 is n = 5 (0.0672; n = 6: 0.047)
    P = 50.0
    t = np.linspace(0.0, 600.0, 60001)
    n = np.floor(t / P)
    spike = np.abs(t - (25.0 + P * n)) < 0.5
    err = np.where(spike, 0.4 * 0.7**n, 0.01)
    v = _verdict(t, err, np.ones_like(t), period=P)
    assert v.status == "converged"
    assert v.time == pytest.approx(275.5, abs=0.011)
    # the same signal cut 20 s after the last bad spike: less than one period left
    cut = t <= 295.0
    v2 = _verdict(t[cut], err[cut], np.ones(cut.sum()), period=P)
    assert v2.status == "not_yet_known" and v2.time is None
    assert "not yet known" in v2.reason and "50 s" in v2.reason


def test_q_bound_counts_as_well():
    t = np.linspace(0.0, 300.0, 3001)
    q = np.where(t < 120.0, 0.5, 0.999)
    v = _verdict(t, np.zeros_like(t), q, period=30.0)
    assert v.time == pytest.approx(120.0)
    bal = time_to_converge(
        t, np.zeros_like(t), 1.0 - q, orbit_tol=TOL, q_tol=QTOL, q_target=0.0, period=30.0
    )
    assert bal.time == pytest.approx(120.0)


def test_bad_at_the_end_is_not_converged_and_stopped_runs_are_unknown():
    t = np.linspace(0.0, 100.0, 1001)
    err = np.full_like(t, 0.01)
    err[-1] = 0.2
    v = _verdict(t, err, np.ones_like(t), period=10.0)
    assert v.status == "not_converged" and v.time is None and "0.2 m" in v.reason
    v = _verdict(t, np.zeros_like(t), np.ones_like(t), period=10.0, t_final=150.0)
    assert v.status == "not_yet_known" and "stopped" in v.reason
    err[-1] = np.nan
    assert _verdict(t, err, np.ones_like(t), period=10.0).status == "not_converged"


def test_sparse_samples_give_no_verdict():
    P = 50.0
    t = np.linspace(0.0, 500.0, 11)  # 50 s apart: one sample per orbit
    v = _verdict(t, np.zeros_like(t), np.ones_like(t), period=P)
    assert v.status == "not_yet_known" and "do not resolve" in v.reason
    t = np.linspace(0.0, 500.0, int(500 / (P / MIN_SAMPLES_PER_PERIOD)) + 1)
    assert _verdict(t, np.zeros_like(t), np.ones_like(t), period=P).time == 0.0


@given(
    n=st.integers(2, 400),
    bad=st.lists(st.integers(0, 399), max_size=20),
    period=st.floats(0.1, 50.0),
    per_agent=st.integers(1, 4),
    seed=st.integers(0, 2**16),
)
def test_verdict_holds_over_every_later_sample(n, bad, period, per_agent, seed):
    """Built by construction: samples in ``bad`` break a bound, all others satisfy both.
    The expected answer is read off the construction, not from the rule."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.05, 0.2, n))
    err = rng.uniform(0.0, TOL, (n, per_agent))
    q = 1.0 - rng.uniform(0.0, QTOL, n)
    bad = sorted({b for b in bad if b < n})
    for i in bad:
        if rng.random() < 0.5:
            err[i, rng.integers(per_agent)] = TOL * (1.0 + rng.uniform(1e-6, 5.0))
        else:
            q[i] = 1.0 - QTOL * (1.0 + rng.uniform(1e-6, 5.0))
    v = _verdict(t, err, q, period=period)
    if bad and bad[-1] == n - 1:
        assert v.status == "not_converged"
        return
    t_c = t[bad[-1] + 1] if bad else t[0]
    held = t[-1] - t_c
    sparse = np.max(np.diff(t[t >= t_c]), initial=0.0) > period / MIN_SAMPLES_PER_PERIOD
    if held < period or sparse:
        assert v.status == "not_yet_known" and v.time is None
    else:
        assert v.status == "converged" and v.time == t_c
        after = t >= v.time
        assert np.all(err[after] <= TOL) and np.all(np.abs(q[after] - 1) <= QTOL)


# ---------------------------------------------------------------- paper-sync, both horizons
def _orbit_error_and_q(res):
    """Recomputed from the result's own samples (positions and transformed headings)."""
    g = res.problem.geometry
    p = res.x + 1j * res.y
    err = np.abs(np.abs(p - g.orbit_center) - g.orbit_radius).max(axis=1)
    q = np.abs(np.exp(1j * res.gamma).mean(axis=1))
    return err, q


@pytest.fixture(scope="module")
def sync_1500():
    return simulate(load_scenario("paper-sync").replace(t_final=1500.0, samples=15001))


def test_paper_sync_300s_says_not_yet_known():
    res = simulate(load_scenario("paper-sync"))
    d = res.diagnostics
    assert res.success
    assert d.time_to_converge is None
    assert "not yet known" in d.convergence_note and "not yet known" in res.message
    # the bounds do hold over the last samples (so the old rule said "converged by 290.2 s")
    err, q = _orbit_error_and_q(res)
    assert err[-1] <= TOL and abs(q[-1] - 1) <= QTOL
    assert res.summary()["convergence_note"] == d.convergence_note


def test_paper_sync_1500s_verdict_holds_to_the_end(sync_1500):
    res = sync_1500
    d = res.diagnostics
    tc = d.time_to_converge
    assert tc is not None and d.convergence_note == ""
    err, q = _orbit_error_and_q(res)
    after = res.t >= tc
    assert np.all(err[after] <= TOL) and np.all(np.abs(q[after] - 1.0) <= QTOL)
    i = np.searchsorted(res.t, tc)
    assert err[i - 1] > TOL or abs(q[i - 1] - 1) > QTOL  # the sample before breaks a bound
    assert res.t[-1] - tc >= 2 * math.pi * 0.5 / 0.06
    # the old 300-s verdict, 290.2 s, was false: the orbit after it spikes above tolerance
    assert err[(res.t > 290.2) & (res.t < 342.6)].max() > 4 * TOL
