"""The compiled Radau IIA engine (``radau-numba``) against the scipy reference ``radau``.

Both run the same algorithm (scipy's Radau IIA step with the barrier rules); with the dense
linear algebra the step sequences coincide except where rounding flips a step-size decision,
so the sampled states agree far below the tolerances used here (measured: ~1e-9 on
paper-sync over 300 s, ~1e-10 on paper-balancing over 70 s, at rtol 1e-10).
"""

import numpy as np
import pytest
from conftest import GEOMETRIES

from mobius_formation import load_scenario, simulate
from mobius_formation.model.control import Gains
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.graphs import circulant, complete, ring
from mobius_formation.model.planes import to_transformed
from mobius_formation.model.problem import Problem, random_feasible_state
from mobius_formation.sim.engines import ENGINES
from mobius_formation.sim.engines.radau import integrate_radau
from mobius_formation.sim.engines.radau_numba import integrate_radau_numba


def _y0(p, plane):
    r0, v0, th0 = p.initial_normalised()
    if plane == "transformed":
        rho, s, g = to_transformed(p.geometry, r0, v0, th0)
        return np.column_stack([rho.real, rho.imag, s, g]).ravel()
    return np.column_stack([r0.real, r0.imag, v0, th0]).ravel()


def _pair(p, plane, rtol=1e-10, **kw):
    ts = np.linspace(0.0, p.t_final, p.samples)
    y0 = _y0(p, plane)
    a = integrate_radau(p.law, plane, y0, ts, rtol=rtol, atol=rtol * 1e-3)
    b = integrate_radau_numba(p.law, plane, y0, ts, rtol=rtol, atol=rtol * 1e-3, **kw)
    return a, b


def test_registered():
    assert ENGINES["radau-numba"] is integrate_radau_numba


@pytest.mark.slow
@pytest.mark.parametrize("plane", ["original", "transformed"])
def test_paper_sync_matches_reference(plane):
    p = load_scenario("paper-sync").replace(t_final=300.0, samples=31)
    a, b = _pair(p, plane)
    assert a.status == b.status == "success"
    assert np.abs(a.ys - b.ys).max() < 1e-7
    assert abs(b.min_D_ratio - a.min_D_ratio) < 1e-3 * a.min_D_ratio
    assert abs(b.min_fence_clearance_m - a.min_fence_clearance_m) < 1e-3 * abs(
        a.min_fence_clearance_m
    )
    assert b.lyapunov_nonincreasing and a.lyapunov_nonincreasing
    assert abs(b.V_final - a.V_final) < 1e-8
    assert b.max_speed_error_ratio == pytest.approx(a.max_speed_error_ratio, rel=1e-6)
    assert b.t_last == a.t_last == 300.0
    assert np.abs(b.y_last - a.y_last).max() < 1e-7
    assert np.all(b.step_min_D > 0)
    # same algorithm: step counts agree to within rounding-driven divergence
    assert abs(b.n_steps - a.n_steps) <= 0.05 * a.n_steps


def test_paper_balancing_matches_reference():
    p = load_scenario("paper-balancing").replace(t_final=70.0, samples=15)
    a, b = _pair(p, "original")
    assert a.status == b.status == "success"
    assert np.abs(a.ys - b.ys).max() < 1e-6
    assert b.min_D_ratio == pytest.approx(a.min_D_ratio, rel=1e-3)


@pytest.mark.parametrize("name", sorted(GEOMETRIES))
def test_random_scenarios_other_geometries(name):
    geom = Geometry.from_circles(*GEOMETRIES[name])
    gains = Gains(0.06, 0.06, 0.004, 10.0, -0.04 if len(name) % 2 else 0.04)
    g = complete(5) if "keep" in name else circulant(6, [1, 2])
    init = random_feasible_state(geom, gains, g.n, seed=len(name))
    p = Problem(geom, g, gains, init, pattern=gains.pattern, t_final=6.0, samples=4, name="random")
    for plane in ("original", "transformed"):
        a, b = _pair(p, plane)
        assert a.status == b.status
        assert np.abs(a.ys - b.ys).max() < 1e-7
        assert np.all(b.step_min_D > 0)


def test_block_path_matches_dense_path_ring_200():
    geom = Geometry.from_circles(0j, 1.0, 0.5, 2.5**0.5)
    gains = Gains(0.06, 0.06, 0.004, 10.0, -0.04)
    p = Problem(
        geom,
        ring(200),
        gains,
        random_feasible_state(geom, gains, 200, seed=3),
        t_final=3.0,
        samples=4,
    )
    ts = np.linspace(0.0, p.t_final, p.samples)
    y0 = _y0(p, "original")
    d = integrate_radau_numba(p.law, "original", y0, ts, rtol=1e-9, atol=1e-12, linear="dense")
    b = integrate_radau_numba(p.law, "original", y0, ts, rtol=1e-9, atol=1e-12, linear="block")
    assert d.status == b.status == "success"
    assert d.info["linear"] == "dense" and b.info["linear"] == "block"
    assert np.abs(d.ys - b.ys).max() < 1e-7
    assert b.min_D_ratio == pytest.approx(d.min_D_ratio, rel=1e-5)


def test_never_accepts_outside_domain():
    """Loose tolerances provoke barrier rejections; no accepted step has D_k <= 0."""
    p = load_scenario("paper-sync").replace(t_final=80.0, samples=9)
    for linear in ("dense", "block"):
        ts = np.linspace(0.0, p.t_final, p.samples)
        r = integrate_radau_numba(
            p.law, "original", _y0(p, "original"), ts, rtol=1e-4, atol=1e-7, linear=linear
        )
        assert r.status == "success"
        assert np.all(r.step_min_D > 0)
        assert 0 < r.min_D_ratio < 1
        assert r.max_speed_error_ratio < 1


def test_initial_state_outside_domain_raises():
    p = load_scenario("paper-sync")
    y0 = _y0(p, "original")
    y0[0] += 10.0
    with pytest.raises(ValueError):
        integrate_radau_numba(p.law, "original", y0, np.array([0.0, 1.0]))


def test_progress_and_wall_time():
    class Bar:
        total = 0.0

        def update(self, dt):
            self.total += dt

    p = load_scenario("paper-sync").replace(t_final=20.0, samples=3)
    bar = Bar()
    r = integrate_radau_numba(
        p.law, "original", _y0(p, "original"), np.linspace(0, 20.0, 3), progress=bar, chunk=50
    )
    assert r.status == "success" and bar.total == pytest.approx(20.0)
    r = integrate_radau_numba(
        p.law, "original", _y0(p, "original"), np.linspace(0, 20.0, 3), max_wall_time=0.0, chunk=5
    )
    assert r.status == "wall_time_exceeded" and 0 < r.stop_time < 20.0


def test_handover_to_chart_engine():
    p = load_scenario("paper-balancing").replace(t_final=150.0, samples=151)
    r = simulate(p, method="radau-numba", progress=False)
    assert r.status == "success"
    d = r.diagnostics
    assert d.handoff is not None and d.handoff["engine"] == "radau-numba"
    assert d.min_log10_D_ratio == pytest.approx(-16.1, abs=0.3)
    assert r.engine["method"] == "radau-numba+" + d.handoff["continued_with"]
