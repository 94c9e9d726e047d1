"""The compiled Rosenbrock engine against the scipy Radau reference (short horizons).

Tolerance: both engines run at rtol = 1e-10 (atol 1e-13) on horizons where the flow is not
yet past a close barrier approach; their local errors are then ~1e-10 and the sampled states
agree to ~1e-8 (checked with margin: 1e-6).
"""

import numpy as np
import pytest

from mobius_formation import load_scenario
from mobius_formation.control import Gains
from mobius_formation.dynamics import jac_original, jac_transformed, rhs_original, rhs_transformed
from mobius_formation.engines import ENGINES
from mobius_formation.engines import _kernels as kn
from mobius_formation.geometry import Geometry
from mobius_formation.graphs import circulant, complete, ring
from mobius_formation.planes import to_transformed
from mobius_formation.problem import Problem, random_feasible_state

TOL = 1e-6


def _states(res):
    return np.stack([res.x, res.y, res.v, res.theta], -1)


def _both(problem, rtol=1e-10):
    from mobius_formation import simulate

    a = simulate(problem, method="radau", rtol=rtol, atol=rtol * 1e-3, progress=False)
    b = simulate(problem, method="rosenbrock", rtol=rtol, atol=rtol * 1e-3, progress=False)
    return a, b


def test_registered():
    assert "rosenbrock" in ENGINES


@pytest.mark.parametrize("plane", ["original", "transformed"])
def test_rhs_and_block_jacobian_match_numpy(plane):
    p = load_scenario("paper-sync")
    law = p.law
    r0, v0, th0 = p.initial_normalised()
    if plane == "original":
        y = np.column_stack([r0.real, r0.imag, v0, th0]).ravel()
        fr, Jr = rhs_original(law, y), jac_original(law, y, sparse=False)
    else:
        rho, s, g = to_transformed(law.geometry, r0, v0, th0)
        y = np.column_stack([rho.real, rho.imag, s, g]).ravel()
        fr, Jr = rhs_transformed(law, y), jac_transformed(law, y, sparse=False)
    f = np.empty(20)
    jac = np.empty((5, 25))
    aux = np.empty((8, 5))
    ok = kn.eval_rhs(
        y, kn.pack_params(law, plane), law.graph.indptr, law.graph.indices, f, jac, True, aux
    )
    assert ok
    np.testing.assert_allclose(f, fr, rtol=1e-13, atol=1e-15)
    for k in range(5):
        np.testing.assert_allclose(
            jac[k, :16].reshape(4, 4),
            Jr[4 * k : 4 * k + 4, 4 * k : 4 * k + 4],
            rtol=1e-12,
            atol=1e-14,
        )


@pytest.mark.parametrize("plane", ["original", "transformed"])
def test_paper_sync_short(plane):
    p = load_scenario("paper-sync").replace(t_final=30.0, samples=31, plane=plane)
    a, b = _both(p)
    assert a.status == b.status == "success"
    assert np.abs(_states(a) - _states(b)).max() < TOL
    assert b.diagnostics.lyapunov_nonincreasing
    assert b.diagnostics.min_D_ratio > 0


def test_paper_balancing_short():
    p = load_scenario("paper-balancing").replace(t_final=20.0, samples=21)
    a, b = _both(p)
    assert a.status == b.status == "success"
    assert np.abs(_states(a) - _states(b)).max() < TOL


def _geometries():
    return [
        Geometry.from_circles((2.0, -1.0), 2.0, (2.5, -0.2), 3.5),  # shifted/rotated
        Geometry.from_circles((0.0, 0.0), 1.0, (0.2, 0.1), 0.4),  # keep-out inside
        Geometry.from_circles((0.0, 0.0), 1.0, (0.5, 0.0), 2.5**0.5, root="large"),
        Geometry.from_circles((0.0, 0.0), 1.0, (-0.3, 0.4), 1.8, direction="cw"),
    ]


@pytest.mark.parametrize("gi", range(4))
@pytest.mark.parametrize("graph", ["complete", "circulant"])
def test_random_scenarios(gi, graph):
    geom = _geometries()[gi]
    gains = Gains(0.06, 0.06, 0.004, 10.0, -0.04)
    g = complete(5) if graph == "complete" else circulant(6, [1, 2])
    init = random_feasible_state(geom, gains, g.n, seed=gi)
    p = Problem(geom, g, gains, init, pattern=gains.pattern, t_final=5.0, samples=6, name="random")
    a, b = _both(p)
    assert a.status == b.status
    assert np.abs(_states(a) - _states(b)).max() < TOL * geom.orbit_radius * 10


def test_never_accepts_outside_domain():
    """Every accepted step (the step record) has D_k > 0; loose tolerance provokes stage
    rejections."""
    p = load_scenario("paper-sync").replace(t_final=60.0, samples=7)
    from mobius_formation import simulate

    r = simulate(p, method="rosenbrock", rtol=1e-5, atol=1e-8, progress=False)
    assert np.all(r.step_min_D_ratio > 0)
    assert r.diagnostics.min_D_ratio > 0
    assert r.diagnostics.max_speed_error_ratio < 1


def test_ring_large_n_runs():
    from mobius_formation import simulate

    geom = Geometry.from_circles(0j, 1.0, 0.5, 2.5**0.5)
    gains = Gains(0.06, 0.06, 0.004, 10.0, -0.04)
    g = ring(200)
    p = Problem(
        geom, g, gains, random_feasible_state(geom, gains, 200, seed=3), t_final=2.0, samples=3
    )
    r = simulate(p, method="rosenbrock", rtol=1e-8, atol=1e-11, progress=False)
    assert r.status == "success"
