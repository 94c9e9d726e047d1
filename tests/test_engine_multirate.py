"""The multirate engine (``method="multirate"``) against independent engines.

Every reference is another engine run at a tighter tolerance (``radau-numba`` or
``chart-numba`` at rtol 1e-11, whose own error is ~1e-11 here), never ``multirate`` itself.
Measured numbers behind each tolerance are in the comments (2 cores, numba cache warm).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import near_barrier_swarm as _near_barrier_swarm
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import polynomial as npoly

from mobius_formation import load_scenario, simulate
from mobius_formation.model.graphs import complete, ring
from mobius_formation.model.planes import to_transformed
from mobius_formation.model.problem import Problem, random_feasible_state
from mobius_formation.sim.engines import ENGINES
from mobius_formation.sim.engines import _multirate_kernels as multirate_kernels
from mobius_formation.sim.engines.chart_numba import integrate_chart_numba
from mobius_formation.sim.engines.chart_numba import warm_up as warm_up_chart
from mobius_formation.sim.engines.multirate import (
    _end_derivative_rows,
    _extrapolate,
    integrate_multirate,
    warm_up,
)
from mobius_formation.sim.engines.radau_numba import integrate_radau_numba
from mobius_formation.sim.engines.radau_numba import warm_up as warm_up_radau

TIGHT = {"rtol": 1e-11, "atol": 1e-14}  # the references' tolerances


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    warm_up()
    warm_up_chart()
    warm_up_radau()


def _wrap(a):
    return np.angle(np.exp(1j * a))


def _y0(p, plane="original"):
    r0, v0, th0 = p.initial_normalised()
    if plane == "transformed":
        rho, s, g = to_transformed(p.geometry, r0, v0, th0)
        return np.column_stack([rho.real, rho.imag, s, g]).ravel()
    return np.column_stack([r0.real, r0.imag, v0, th0]).ravel()


def _state_diff(a, b, n):
    """Largest difference of two engines' sampled states (angles wrapped)."""
    d = (a - b).reshape(a.shape[0], n, 4)
    d[..., 3] = _wrap(d[..., 3])
    return float(np.abs(d).max())


@pytest.fixture(scope="module")
def sync_runs():
    """paper-sync to 60 s (its closest approach, 10^-6.4, is at t ~ 47 s), both planes."""
    out = {}
    for plane in ("original", "transformed"):
        p = load_scenario("paper-sync").replace(t_final=60.0, samples=61, plane=plane)
        out[plane] = (
            p,
            simulate(p, method="multirate", rtol=1e-9, progress=False),
            simulate(p, method="radau-numba", progress=False, **TIGHT),
        )
    return out


@pytest.fixture(scope="module")
def balancing_runs():
    """paper-balancing to 100 s: agents 0, 2, 1 enter the barrier chart, margin 10^-16.1."""
    p = load_scenario("paper-balancing").replace(t_final=100.0, samples=101)
    return (
        p,
        simulate(p, method="multirate", progress=False),
        simulate(p, method="chart-numba", progress=False, **TIGHT),
    )


# --------------------------------------------------------------------- scenarios


def test_registered():
    assert ENGINES["multirate"] is integrate_multirate


@pytest.mark.parametrize("plane", ["original", "transformed"])
def test_paper_sync_matches_radau_numba(sync_runs, plane):
    p, a, b = sync_runs[plane]
    assert a.status == b.status == "success"
    assert a.engine["method"] == "multirate" and a.diagnostics.handoff is None
    # positions [m]: measured 3.0e-10 at t = 60 s and 4.5e-10 over all samples (both
    # planes); 1e-8 leaves a factor ~20 (the reference's own error is ~1e-11)
    for attr in ("x", "y"):
        assert np.abs(getattr(a, attr)[-1] - getattr(b, attr)[-1]).max() < 1e-8
        assert np.abs(getattr(a, attr) - getattr(b, attr)).max() < 1e-8
    assert np.abs(_wrap(a.theta - b.theta)).max() < 2e-8  # measured 8.0e-10
    assert np.abs(a.v - b.v).max() < 2e-9  # measured 7.6e-11
    da, db = a.diagnostics, b.diagnostics
    # closest approach 10^-6.396 at t ~ 47 s, agent 4: measured |d log10| 1.3e-6 to 1.3e-5
    # as the window control changed; the minimum is taken over accepted steps, which fall
    # elsewhere in each engine (radau-numba vs chart-numba, same tolerance: 4e-7), and the
    # agent's steps there are ~0.03 s long, so 5e-5 (1e-4 relative in D)
    assert da.min_log10_D_ratio == pytest.approx(-6.3958, abs=1e-3)
    assert abs(da.min_log10_D_ratio - db.min_log10_D_ratio) < 5e-5
    assert da.min_D_agent == db.min_D_agent == 4
    assert abs(da.min_D_time - db.min_D_time) < 0.2  # measured 0.03 s
    # fence clearance 2.9e-8 m, a minimum over accepted steps like the closest approach:
    # measured relative difference 9e-7 with Jacobi sweeps, 6.0e-5 with Gauss-Seidel ones
    # (1.8e-12 m, where the positions agree to 1e-8 m)
    assert da.min_fence_clearance_m == pytest.approx(db.min_fence_clearance_m, rel=2e-4)
    assert da.max_speed_error_ratio == pytest.approx(db.max_speed_error_ratio, rel=1e-9)
    assert da.lyapunov_nonincreasing and db.lyapunov_nonincreasing
    assert abs(da.V_final - db.V_final) < 1e-8  # measured 1.4e-9
    np.testing.assert_allclose(a.barrier_gap, b.barrier_gap, rtol=1e-4)  # measured 8.5e-6


@pytest.mark.parametrize("seed", [1, 2])
def test_ring_40_matches_chart_numba(seed):
    base = load_scenario("paper-sync")
    geom, gains = base.geometry, base.gains
    init = random_feasible_state(
        geom, gains, 40, seed=seed, error_fraction=0.05, speed_fraction=0.05
    )
    p = Problem(
        geom, ring(40), gains, init, pattern=base.pattern, t_final=30.0, samples=16, name="ring-40"
    )
    a = simulate(p, method="multirate", rtol=1e-8, progress=False)
    b = simulate(p, method="chart-numba", progress=False, **TIGHT)
    assert a.status == b.status == "success"
    assert a.diagnostics.lyapunov_nonincreasing
    # Measured max |difference| over all samples (x, y [m], theta [rad]): seed 1 1.2e-7,
    # seed 2 1.8e-7 (seed 0: 5.4e-8, but there the reference chart-numba at rtol 1e-11
    # needs 1.6e5 steps in its last 0.5 s, 15 s of wall time).  This does not shrink with
    # rtol (1.8e-7 for seed 2 at every rtol from 1e-7 to 1e-11): it is the error of the
    # neighbour-input interpolant over the 1 s first window (see
    # test_first_window_error_is_controlled).  5e-7 bounds that floor with margin ~3;
    # chart-numba at rtol 1e-8 differs from the reference by 3e-9.
    tol = 5e-7
    assert np.abs(a.x - b.x).max() < tol
    assert np.abs(a.y - b.y).max() < tol
    assert np.abs(_wrap(a.theta - b.theta)).max() < tol
    # closest approach (10^-8.24 / 10^-10.23 here): measured |d log10| 7.2e-5 / 1.0e-7,
    # the first-window state error above carried into the approach
    assert abs(a.diagnostics.min_log10_D_ratio - b.diagnostics.min_log10_D_ratio) < 1e-3
    assert a.engine["n_windows"] > 1 and a.engine["n_sweeps"] >= a.engine["n_windows"]


@pytest.mark.parametrize(
    ("graph", "colours"), [(ring(8), 2), (ring(40), 2), (ring(7), 3), (complete(5), 5)]
)
def test_greedy_colouring_separates_neighbours(graph, colours):
    """No agent shares its colour with a neighbour (the graph's edges are the oracle); an
    even ring takes 2 colours, an odd one 3, the complete graph one per agent."""
    indptr = np.asarray(graph.indptr, dtype=np.int64)
    indices = np.asarray(graph.indices, dtype=np.int64)
    colour = multirate_kernels.greedy_colouring(indptr, indices)
    rows = np.repeat(np.arange(graph.n), np.diff(indptr))
    assert np.all(colour[rows] != colour[indices])
    assert colour.min() == 0 and colour.max() + 1 == colours


def test_gauss_seidel_and_jacobi_sweeps_agree():
    """The two sweep orders converge to the same waveforms (both close to the tight
    chart-numba reference); Gauss-Seidel needs fewer agent steps."""
    base = load_scenario("paper-sync")
    init = random_feasible_state(
        base.geometry, base.gains, 40, seed=1, error_fraction=0.05, speed_fraction=0.05
    )
    p = Problem(
        base.geometry, ring(40), base.gains, init, pattern=base.pattern, t_final=20.0,
        samples=11, name="ring-40",
    )  # fmt: skip
    ts = np.linspace(0.0, 20.0, 11)
    y0 = _y0(p)
    gs = integrate_multirate(p.law, "original", y0, ts, rtol=1e-8, atol=1e-11)
    jac = integrate_multirate(p.law, "original", y0, ts, rtol=1e-8, atol=1e-11, gauss_seidel=False)
    ref = integrate_chart_numba(p.law, "original", y0, ts, **TIGHT)
    assert gs.status == jac.status == ref.status == "success"
    # measured: Gauss-Seidel 2.3e-9, Jacobi 3.4e-9 from the reference, 4.3e-9 apart;
    # agent steps over all sweeps 10,944 vs 12,124 (windows aimed at the predictor's accuracy
    # leave few re-integrations to either order)
    assert _state_diff(gs.ys, ref.ys, 40) < 5e-8
    assert _state_diff(jac.ys, ref.ys, 40) < 5e-8
    assert _state_diff(gs.ys, jac.ys, 40) < 5e-8
    assert gs.info["agent_steps_all_sweeps"] < 0.95 * jac.info["agent_steps_all_sweeps"]


def test_paper_balancing_chart_switches_match_chart_numba(balancing_runs):
    p, a, b = balancing_runs
    assert a.status == b.status == "success"
    da, db = a.diagnostics, b.diagnostics
    sa, sb = da.chart_switches, db.chart_switches
    # the same agents enter (0, 2, 1) and leave (0) the chart, in the same order
    assert [(s["agent"], s["to"]) for s in sa] == [(s["agent"], s["to"]) for s in sb]
    assert [(s["agent"], s["to"]) for s in sa][:1] == [(0, "chart")]
    assert {s["agent"] for s in sa if s["to"] == "chart"} == {0, 1, 2}
    # a switch happens at the first accepted step past the threshold, so its time depends
    # on each engine's steps there: measured differences 0.003 .. 0.14 s
    for x, y in zip(sa, sb, strict=True):
        assert abs(x["t"] - y["t"]) < 0.5
        if x["to"] == "chart":
            assert x["D_ratio"] < a.engine["enter"]
        else:
            assert x["D_ratio"] > a.engine["leave"]
    # closest approach 10^-16.144 (agent 1, t ~ 97 s): measured |d log10| 5.5e-5 (3e-6
    # relative); 1e-3 absolute is 6e-5 relative
    assert da.min_log10_D_ratio == pytest.approx(-16.144, abs=0.01)
    assert abs(da.min_log10_D_ratio - db.min_log10_D_ratio) < 1e-3
    assert da.min_D_agent == db.min_D_agent == 1
    # the barrier is never crossed
    assert 0 < da.min_barrier_gap < 1e-16
    assert da.min_barrier_gap == pytest.approx(db.min_barrier_gap, rel=3e-3)  # meas. 1.3e-4
    assert 0 < da.max_speed_error_ratio < 1
    assert da.min_fence_clearance_m > 0
    assert da.min_fence_clearance_m == pytest.approx(db.min_fence_clearance_m, rel=1e-4)
    assert da.lyapunov_nonincreasing
    # samples (in and out of the chart): measured 1.0e-8 in x, y, theta; the per-sample gap
    # down to 3.6e-17 agrees to 3.2e-6 relative
    for attr in ("x", "y"):
        assert np.abs(getattr(a, attr) - getattr(b, attr)).max() < 1e-7
    assert np.abs(_wrap(a.theta - b.theta)).max() < 1e-7
    np.testing.assert_allclose(a.barrier_gap, b.barrier_gap, rtol=1e-4)
    assert np.abs(a.V - b.V).max() < 1e-7  # measured 6.4e-9


def test_agent_near_its_barrier_takes_its_own_steps():
    """Per-agent step sizes really differ: the agent closing in on its barrier takes more
    steps than the typical agent, which takes fewer than a shared-step engine's."""
    law, y0 = _near_barrier_swarm()
    ts = np.linspace(0.0, 40.0, 5)
    r = integrate_multirate(law, "transformed", y0, ts, rtol=1e-8, atol=1e-11)
    shared = integrate_chart_numba(law, "transformed", y0, ts, rtol=1e-8, atol=1e-11)
    ref = integrate_chart_numba(law, "transformed", y0, ts, **TIGHT)
    assert r.status == shared.status == ref.status == "success"
    # independent check that the near agent really is the one that approaches its barrier:
    # 10^-12.7245 in both (measured |d log10| 1e-4)
    assert r.min_D_agent == ref.min_D_agent == 39
    assert abs(r.info["min_log10_D_ratio"] - ref.info["min_log10_D_ratio"]) < 1e-3
    assert r.info["min_log10_D_ratio"] < -12
    assert [(s["agent"], s["to"]) for s in r.info["chart_switches"]] == [(39, "chart")]
    # measured: agent_steps_max 392, median 211 (ratio 1.9; windows aimed at the predictor's
    # accuracy clip the typical agent's steps more often than the near agent's); chart-numba's
    # shared step sequence at the same rtol: 284 steps for every agent (median 0.74 of it)
    e = r.info
    assert e["agent_steps_max"] >= 1.5 * e["agent_steps_median"]
    assert e["agent_steps_median"] <= 0.85 * shared.n_steps
    assert e["agent_steps_max"] <= e["agent_steps_all_sweeps"]
    assert r.n_steps <= e["agent_steps_all_sweeps"]


def test_first_window_error_is_controlled():
    law, y0 = _near_barrier_swarm()
    ts = np.linspace(0.0, 2.0, 3)
    ref = integrate_chart_numba(law, "transformed", y0, ts, rtol=1e-12, atol=1e-15)
    a = integrate_multirate(law, "transformed", y0, ts, rtol=1e-8, atol=1e-11)
    # chart-numba at the same rtol: 2.3e-9; multirate with window=0.01: 3.8e-9 (next
    # test); multirate with the defaults: 4.6e-6 (1.2e-6 at rtol 1e-10)
    assert _state_diff(a.ys, ref.ys, 40) < 1e-7


def test_small_first_window_converges_with_rtol():
    """The same case with a short first window: the error follows rtol."""
    law, y0 = _near_barrier_swarm()
    ts = np.linspace(0.0, 2.0, 3)
    ref = integrate_chart_numba(law, "transformed", y0, ts, rtol=1e-12, atol=1e-15)
    errs = []
    for rtol in (1e-8, 1e-10):
        a = integrate_multirate(
            law, "transformed", y0, ts, rtol=rtol, atol=rtol * 1e-3, window=0.01
        )
        assert a.status == "success"
        errs.append(_state_diff(a.ys, ref.ys, 40))
    # measured 3.8e-9 and 3.4e-10
    assert errs[0] < 1e-7
    assert errs[1] < 1e-8
    assert errs[1] < 0.5 * errs[0]


# --------------------------------------------------------------------- sampling


def test_sampling_invariants(sync_runs, balancing_runs):
    for p, res, _ref in (sync_runs["original"], balancing_runs):
        assert np.array_equal(res.t, np.linspace(0.0, p.t_final, p.samples))
        assert res.x.shape == (p.samples, p.n)
        assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.V))
        assert np.all(res.barrier_gap > 0)
        assert np.all(res.barrier_gap < 1)
        # V from sample to sample (the engine checks it window to window)
        assert np.all(np.diff(res.V) <= res.diagnostics.lyapunov_tolerance)
        assert res.V[0] == pytest.approx(res.diagnostics.V_initial, rel=1e-12)
        assert res.V[-1] == pytest.approx(res.diagnostics.V_final, rel=1e-9)
        assert np.all(np.isfinite(res.step_log_D_ratio))
        assert len(res.step_log_D_ratio) == len(res.step_t)
        assert np.all(np.diff(res.step_t) > 0)


def test_irregular_sample_times_match_radau_numba():
    p = load_scenario("paper-sync")
    ts = np.array([0.0, 1e-3, 0.3333, 7.0, 7.0000001, 41.5, 59.999, 60.0])
    a = integrate_multirate(p.law, "original", _y0(p), ts, rtol=1e-9, atol=1e-12)
    b = integrate_radau_numba(p.law, "original", _y0(p), ts, **TIGHT)
    assert a.status == b.status == "success"
    assert a.n_out == ts.size
    np.testing.assert_allclose(a.ys[0], _y0(p), rtol=0, atol=1e-14)  # via the plane map
    assert _state_diff(a.ys, b.ys, p.n) < 1e-8  # measured 1.6e-9


def test_progress_and_wall_time():
    class Bar:
        total = 0.0

        def update(self, dt):
            self.total += dt

    p = load_scenario("paper-sync")
    ts = np.linspace(0.0, 20.0, 5)
    bar = Bar()
    r = integrate_multirate(p.law, "original", _y0(p), ts, progress=bar)
    assert r.status == "success" and r.t_last == 20.0
    assert bar.total == pytest.approx(20.0)
    r = integrate_multirate(p.law, "original", _y0(p), ts, max_wall_time=0.0)
    assert r.status == "wall_time_exceeded"
    assert r.n_out == 1 and r.ys.shape[0] == 1 and r.stop_time == 0.0


def test_stop_is_polled_between_sweeps_and_keeps_the_last_accepted_window():
    # the second poll comes before the first window's second sweep (a first window needs
    # more than one: the predicted input is not the computed one), so the run stops with no
    # window accepted -- a window of a dense graph can take minutes, a limit must not wait
    p = load_scenario("paper-sync")
    calls = []

    def stop():
        calls.append(1)
        return len(calls) >= 2

    ts = np.linspace(0.0, 20.0, 5)
    r = integrate_multirate(p.law, "original", _y0(p), ts, stop=stop)
    assert r.status == "interrupted" and r.stop_time == 0.0 and r.t_last == 0.0
    assert r.info["n_windows"] == 0 and r.info["n_sweeps"] == 1
    assert r.n_out == 1
    np.testing.assert_allclose(r.ys[0], _y0(p), rtol=0, atol=1e-14)  # via the plane map


def test_blas_runs_on_one_thread_during_the_run_and_is_restored():
    # the driver's numpy products must not leave OpenBLAS workers spinning on the cores the
    # sweep kernel's threads need (multirate._sequential_blas); observed from inside the run
    threadpoolctl = pytest.importorskip("threadpoolctl")
    before = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
    if not before:
        pytest.skip("no BLAS library that threadpoolctl controls is loaded")
    seen = []

    def stop():
        info = threadpoolctl.threadpool_info()
        seen.append([i["num_threads"] for i in info if i["user_api"] == "blas"])
        return False

    p = load_scenario("paper-sync")
    r = integrate_multirate(p.law, "original", _y0(p), np.linspace(0.0, 5.0, 3), stop=stop)
    assert r.status == "success"
    assert seen and all(n == [1] * len(before) for n in seen)
    after = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
    assert after == before


def test_initial_state_outside_domain_raises():
    p = load_scenario("paper-sync")
    y0 = _y0(p)
    y0[0] += 10.0
    with pytest.raises(ValueError, match="outside"):
        integrate_multirate(p.law, "original", y0, np.array([0.0, 1.0]))


# --------------------------------------------------------------------- options


@pytest.mark.parametrize(
    "option, value",
    [
        ("nodes", 1),
        ("nodes", 17),
        ("nodes", 6.0),
        ("nodes", True),
        ("wr_tol", 0),
        ("wr_tol", 0.5),
        ("wr_tol", math.nan),
        ("max_iter", 1),
        ("max_iter", 2.5),
        ("predictor_order", 9),
        ("predictor_order", -1),
        ("window", -1),
        ("window", 0.0),
        ("window", math.inf),
        ("window_max", -1.0),
    ],
)
def test_invalid_options_raise_naming_the_option(option, value):
    from mobius_formation.sim.engines.base import warm_up_case

    law, y_orig, _ = warm_up_case()
    with pytest.raises(ValueError, match=f"^{option}:"):
        integrate_multirate(law, "original", y_orig, np.array([0.0, 0.1]), **{option: value})


# --------------------------------------------------------------------- helpers

_coef = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=60)
@given(
    st.integers(2, 16),
    st.data(),
    st.lists(st.floats(0.0, 1.0, allow_subnormal=False), min_size=1, max_size=8),
)
def test_barycentric_reproduces_polynomials(m, data, xs):
    xn, bw = multirate_kernels.cheb_nodes(m)
    assert xn.size == m + 1 and xn[0] == 0.0 and xn[-1] == 1.0
    assert np.all(np.diff(xn) > 0)
    deg = data.draw(st.integers(0, m))
    c = np.array(data.draw(st.lists(_coef, min_size=deg + 1, max_size=deg + 1)))
    ci = np.array(data.draw(st.lists(_coef, min_size=deg + 1, max_size=deg + 1)))
    vr, vi = npoly.polyval(xn, c), npoly.polyval(xn, ci)
    for x in [*xs, *xn[:2]]:
        gr, gi = multirate_kernels.barycentric(x, xn, bw, vr, vi)
        # measured <= 3e-15 for |coefficients| <= 1 on [0, 1], m <= 16
        assert abs(gr - npoly.polyval(x, c)) < 1e-13
        assert abs(gi - npoly.polyval(x, ci)) < 1e-13


def test_barycentric_next_to_a_node():
    xn, bw = multirate_kernels.cheb_nodes(6)
    v = 1.0 + xn
    gr, gi = multirate_kernels.barycentric(5e-324, xn, bw, v, np.zeros_like(v))
    assert gr == pytest.approx(1.0) and gi == 0.0


@settings(max_examples=40)
@given(st.integers(2, 8), st.data())
def test_end_derivative_rows_are_taylor_coefficients_at_one(m, data):
    xn, bw = multirate_kernels.cheb_nodes(m)
    order = data.draw(st.integers(0, min(m, 6)))
    c = np.array(data.draw(st.lists(_coef, min_size=m + 1, max_size=m + 1)))
    R = _end_derivative_rows(xn, bw, order)
    assert R.shape == (order + 1, m + 1)
    v = npoly.polyval(xn, c)
    for r in range(order + 1):
        exact = npoly.polyval(1.0, npoly.polyder(c, r)) / math.factorial(r)
        # differentiation matrices amplify rounding like m^(2r): measured <= 1.4e-10 (m = 8)
        assert abs(R[r] @ v - exact) < 1e-8, r


def test_end_derivative_rows_known_polynomial():
    xn, bw = multirate_kernels.cheb_nodes(6)
    # p(x) = (x - 1)^3 + 2 (x - 1) + 5: Taylor coefficients at 1 are 5, 2, 0, 1, 0, 0, 0
    v = (xn - 1) ** 3 + 2 * (xn - 1) + 5
    np.testing.assert_allclose(
        _end_derivative_rows(xn, bw, 6) @ v, [5, 2, 0, 1, 0, 0, 0], atol=1e-10
    )


@settings(max_examples=40)
@given(
    st.integers(3, 16),
    st.lists(_coef, min_size=4, max_size=4),
    st.lists(_coef, min_size=4, max_size=4),
    st.floats(0.1, 2.0),
)
def test_extrapolate_cubic_is_exact(m, cr, ci, ratio):
    xn, bw = multirate_kernels.cheb_nodes(m)
    c = np.array(cr) + 1j * np.array(ci)
    prev = np.stack([npoly.polyval(xn, c), npoly.polyval(xn, 2 * c)])  # (N=2, M)
    got = _extrapolate(prev, _end_derivative_rows(xn, bw, 3), xn * ratio)
    want = np.stack([npoly.polyval(1 + xn * ratio, c), npoly.polyval(1 + xn * ratio, 2 * c)])
    # measured <= 2.2e-9 (m = 16), 1e-11 at the default m = 6
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-8)
    # a lower order is not exact for a genuine cubic
    if abs(c[3]) > 0.1:
        low = _extrapolate(prev, _end_derivative_rows(xn, bw, 2), xn * ratio)
        assert np.abs(low - want).max() > 1e-5


# ------------------------------------------------------------- every supported geometry


@pytest.mark.parametrize("K", [-0.04, 0.04])
def test_every_geometry_matches_dense_radau(geometry, K):
    """Shifted/rotated frames, lambda < 0, keep-out discs, the large root, clockwise motion
    and the concentric identity map: multirate (rtol 1e-9) against radau-numba with the full
    Jacobian (exact Newton, 4N = 48; rtol 1e-11), 12 agents on a complete graph (K > 0
    balances, needs a circulant graph: complete is), original plane, T = 20 s."""
    from conftest import make_law

    n = 12
    law = make_law(geometry, K=K, n=n, graph=complete(n), kappa1=0.05, kappa2=2.0)
    init = random_feasible_state(
        geometry, law.gains, n, seed=3, error_fraction=0.5, speed_fraction=0.5
    )
    p = Problem(geometry, law.graph, law.gains, init, t_final=20.0, samples=21)
    r0, v0, th0 = p.initial_normalised()
    y0 = np.column_stack([r0.real, r0.imag, v0, th0]).ravel()
    ts = np.linspace(0.0, 20.0, 21)
    ref = integrate_radau_numba(law, "original", y0, ts, linear="dense", **TIGHT)
    a = integrate_multirate(law, "original", y0, ts, rtol=1e-9, atol=1e-12)
    assert ref.status == a.status == "success"
    # normalised units, headings modulo 2 pi (multirate integrates gamma in the transformed
    # plane and maps back): measured 2.6e-10 .. 5.2e-9 over the 16 cases
    d = (a.ys - ref.ys).reshape(21, n, 4)
    d[..., 3] = _wrap(d[..., 3])
    assert np.abs(d).max() < 5e-8
    # closest approach over accepted steps (each engine's own steps): measured up to 2.8e-4
    # in ln D (lambda-negative, K < 0, margin 6e-7), else <= 1.4e-5
    assert abs(math.log(a.min_D_ratio) - math.log(ref.min_D_ratio)) < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["star-sync", "circulant-balancing", "complete-balancing"])
def test_other_graphs_match_dense_chart_numba(kind):
    """High-degree and non-ring graphs (a hub of degree 59; circulant offsets {1, 7}; the
    complete graph): multirate (rtol 1e-9) against chart-numba with the full Jacobian (exact
    Newton, rtol 1e-11), 60 agents, T = 30 s, 30 % initial errors."""
    from mobius_formation.model.control import Gains
    from mobius_formation.model.graphs import circulant, star

    n = 60
    graph, K = {
        "star-sync": (star(n), -0.04),
        "circulant-balancing": (circulant(n, [1, 7]), 0.04),
        "complete-balancing": (complete(n), 0.04),
    }[kind]
    base = load_scenario("paper-sync")
    g0 = base.gains
    gains = Gains(g0.s_d, g0.delta_S, g0.kappa1, g0.kappa2, K)
    init = random_feasible_state(
        base.geometry, gains, n, seed=5, error_fraction=0.3, speed_fraction=0.3
    )
    p = Problem(base.geometry, graph, gains, init, t_final=30.0, samples=31)
    r0, v0, th0 = p.initial_normalised()
    y0 = np.column_stack([r0.real, r0.imag, v0, th0]).ravel()
    ts = np.linspace(0.0, 30.0, 31)
    ref = integrate_chart_numba(p.law, "original", y0, ts, linear="dense", **TIGHT)
    a = integrate_multirate(p.law, "original", y0, ts, rtol=1e-9, atol=1e-12)
    assert ref.status == a.status == "success"
    d = (a.ys - ref.ys).reshape(31, n, 4)
    d[..., 3] = _wrap(d[..., 3])
    assert np.abs(d).max() < 2e-8  # measured 9.9e-10, 1.7e-9, 9.5e-10
    # closest approach (10^-4.75, 10^-26.9, 10^-0.82): same to 3 significant digits measured
    assert abs(a.info["min_log10_D_ratio"] - ref.info["min_log10_D_ratio"]) < 1e-2


def test_one_sweep_windows_is_the_cost_yardstick():
    """``one_sweep_windows`` replays the given windows with one integration of every agent
    each (the yardstick of ``scripts/bench_ring.py --multirate-cost``); bad lengths are
    refused by name."""
    law, y0 = _near_barrier_swarm()
    ts = np.linspace(0.0, 2.0, 3)
    full = integrate_multirate(law, "transformed", y0, ts, rtol=1e-8, atol=1e-11)
    sizes = full.info["window_sizes"]
    assert sizes.size == full.info["n_windows"]
    assert math.isclose(float(sizes.sum()), 2.0, rel_tol=1e-12)
    one = integrate_multirate(
        law, "transformed", y0, ts, rtol=1e-8, atol=1e-11, one_sweep_windows=sizes
    )
    assert one.status == "success"
    assert one.info["n_windows"] == one.info["n_sweeps"] == sizes.size
    np.testing.assert_array_equal(one.info["window_sizes"], sizes)
    assert one.info["agent_steps_all_sweeps"] == one.n_steps
    short = integrate_multirate(
        law, "transformed", y0, ts, rtol=1e-8, atol=1e-11, one_sweep_windows=sizes[:1]
    )
    assert short.status == "interrupted" and short.t_last == pytest.approx(sizes[0])
    for bad in ([], [0.5, -1.0], [np.nan]):
        with pytest.raises(ValueError, match="one_sweep_windows"):
            integrate_multirate(law, "transformed", y0, ts, one_sweep_windows=bad)
