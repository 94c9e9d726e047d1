import math

import numpy as np
import pytest
from conftest import GEOMETRIES
from paper_reference import paper_rhs
from scipy.integrate import solve_ivp

from mobius_formation import Geometry, InfeasibleProblemError, load_scenario, simulate
from mobius_formation.model.control import Gains
from mobius_formation.model.graphs import circulant, complete, path, ring, star
from mobius_formation.model.problem import InitialState, random_feasible_state
from mobius_formation.sim.engines.radau import BarrierRadau


@pytest.fixture(scope="module")
def sync_run():
    return simulate(load_scenario("paper-sync"), progress=False)


def test_paper_sync_converges_without_touching_the_barrier(sync_run):
    r = sync_run
    d = r.diagnostics
    assert r.status == "success" and r.t[-1] == 300.0
    assert d.max_E_ratio < 1 and d.min_D_ratio > 0
    assert d.min_fence_clearance_m > 0
    assert d.max_speed_error_ratio < 1
    assert d.lyapunov_nonincreasing
    assert np.all(np.diff(r.V) <= d.lyapunov_tolerance)
    # NOTES.md (several independent solvers): closest approach D/delta_T^2 = 4e-7 around
    # t = 40-60 s; |q| = 0.9996 at t = 300 s.
    assert 2e-7 < d.min_D_ratio < 8e-7 and 40 < d.min_D_time < 60
    assert abs(np.abs(r.q[-1]) - 0.9996) < 5e-4
    assert np.all(np.abs(np.abs(r.x[-1] + 1j * r.y[-1]) - 1) < 0.05)  # |r_k| -> 1
    assert r.step_min_D_ratio.min() > 0  # every accepted step
    # positive speeds in both planes (Corollary 1) and Omega -> s_d / sigma = 0.12
    assert np.all(r.v > 0) and np.all(r.s > 0)
    assert np.allclose(r.Omega[-1], 0.12, atol=5e-3)


def test_original_and_transformed_planes_agree(sync_run):
    p = load_scenario("paper-sync").replace(plane="transformed")
    rt = simulate(p, progress=False)
    assert rt.status == "success"
    assert np.allclose(rt.x, sync_run.x, atol=1e-5) and np.allclose(rt.y, sync_run.y, atol=1e-5)
    assert np.allclose(rt.u, sync_run.u, atol=1e-5)
    assert rt.diagnostics.min_D_ratio == pytest.approx(sync_run.diagnostics.min_D_ratio, rel=1e-2)


def test_similarity_of_the_plane_gives_the_transformed_trajectory():
    base = load_scenario("paper-sync").replace(t_final=40.0, samples=81)
    r0 = simulate(base, progress=False)
    c, k, rot = complex(-3.0, 7.5), 2.5, 2.2
    e = np.exp(1j * rot)
    g = base.geometry
    geom = Geometry.from_circles(
        c + k * e * g.orbit_center,
        k * g.orbit_radius,
        c + k * e * g.fence_center,
        k * g.fence_radius,
    )
    p0 = base.initial.x + 1j * base.initial.y
    p1 = c + k * e * p0
    init = InitialState(p1.real, p1.imag, k * base.initial.v, base.initial.theta + rot)
    r1 = simulate(base.replace(geometry=geom, initial=init), progress=False)
    assert np.allclose(r1.x + 1j * r1.y, c + k * e * (r0.x + 1j * r0.y), atol=1e-6 * k)
    assert np.allclose(r1.v, k * r0.v, atol=1e-6 * k)
    assert np.allclose(r1.omega, r0.omega, atol=1e-6)
    assert np.allclose(r1.u, k * r0.u, atol=1e-6 * k)
    assert r1.diagnostics.min_fence_clearance_m == pytest.approx(
        k * r0.diagnostics.min_fence_clearance_m, rel=1e-3
    )


def test_barrier_resolution_lost_is_reported_honestly():
    """Paper balancing: one agent's margin shrinks like e^{-0.6 t} after ~60 s (NOTES.md:
    1.8e-5 at 60 s, 7.4e-8 at 70 s).  Without the barrier chart and with a floor of 1e-6 the
    run must stop between."""
    p = load_scenario("paper-balancing").replace(t_final=100.0, samples=101)
    r = simulate(p, progress=False, resolution_floor=1e-6, barrier_chart=False)
    assert r.status == "barrier_resolution_lost" and not r.success
    assert 60 < r.stop_time < 70
    assert r.stop_agent == r.diagnostics.min_D_agent
    assert "barrier margin" in r.message and f"agent {r.stop_agent}" in r.message
    assert r.t[-1] <= r.stop_time and r.diagnostics.min_D_ratio > 0
    assert r.diagnostics.lyapunov_nonincreasing


@pytest.mark.parametrize("graph", [ring(5), circulant(5, [1, 2])], ids=["ring", "complete5"])
def test_gentle_balancing_converges_to_balance(graph):
    p = load_scenario("gentle-balancing").replace(
        graph=graph, plane="transformed", t_final=800.0, samples=161
    )
    r = simulate(p, progress=False)
    assert r.status == "success"
    assert abs(r.q[-1]) < 5e-3  # |q| -> 0
    assert r.diagnostics.final_max_orbit_error_m < 1e-2  # |r_k| -> 1
    assert r.diagnostics.lyapunov_nonincreasing and r.diagnostics.min_D_ratio > 0.1


def test_refuses_infeasible_problems():
    p = load_scenario("paper-balancing").replace(graph=path(5))
    with pytest.raises(InfeasibleProblemError, match="circulant"):
        simulate(p)
    with pytest.raises(ValueError, match="unknown engine"):
        simulate(load_scenario("paper-sync"), method="euler")


def test_barrier_radau_never_accepts_a_state_outside_the_domain():
    """y' = -1 leaves the domain y > 0.5 at t = 0.5: the solver must refuse to step there."""
    s = BarrierRadau(
        lambda t, y: -np.ones(1),
        0.0,
        np.array([1.0]),
        2.0,
        domain=lambda y: bool(y[0] > 0.5),
        rtol=1e-8,
        atol=1e-10,
        jac=lambda t, y: np.zeros((1, 1)),
    )
    ys = []
    while s.status == "running":
        s.step()
        ys.append(s.y[0])
    assert s.status == "failed"
    assert min(ys) > 0.5 and s.t < 0.5 and s.barrier_rejections > 0


CASES = {
    "shifted-rotated+ring": ("shifted-rotated", ring(5), -0.3),
    "lambda-negative+star": ("lambda-negative", star(5), -0.2),
    "keep-out+complete": ("keep-out", complete(5), 0.1),
    "paper-large+ring": ("paper-large", ring(5), -0.2),
    "paper-cw+circulant": ("paper-cw", circulant(6, [1, 2]), 0.1),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_agrees_with_independent_implementation(name):
    """Other geometries and graphs, integrated by scipy Radau (finite-difference Jacobian) on
    the literal per-agent equations of tests/paper_reference.py, in the normalised frame."""
    gname, graph, K = CASES[name]
    geom = Geometry.from_circles(*GEOMETRIES[gname])
    gains = Gains(0.06, 0.06, 0.05, 2.0, K)
    init = random_feasible_state(geom, gains, graph.n, seed=5, error_fraction=0.5)
    pattern = "balancing" if K > 0 else "synchronization"
    base = load_scenario("paper-sync")
    p = base.replace(
        geometry=geom,
        graph=graph,
        gains=gains,
        initial=init,
        pattern=pattern,
        t_final=20.0,
        samples=21,
    )
    res = simulate(p, progress=False, rtol=1e-10, atol=1e-12)
    assert res.status == "success"
    r, v, th = p.initial_normalised()
    y0 = np.column_stack([r.real, r.imag, v, th]).ravel()
    params = (geom.alpha, geom.sigma, geom.delta_T, 0.06, 0.06, 0.05, 2.0, K, graph.edges.tolist())
    ref = solve_ivp(
        lambda t, y: paper_rhs(params, y),
        (0, 20.0),
        y0,
        method="Radau",
        rtol=1e-10,
        atol=1e-12,
        t_eval=res.t,
    )
    Y = ref.y.T.reshape(len(res.t), graph.n, 4)
    z = Y[..., 0] + 1j * Y[..., 1]
    p_ref = geom.to_physical(z)
    tol = 1e-6 * geom.orbit_radius
    assert np.allclose(res.x, p_ref.real, atol=tol) and np.allclose(res.y, p_ref.imag, atol=tol)
    assert np.allclose(res.v, Y[..., 2] * geom.orbit_radius, atol=tol)
    assert np.allclose(np.exp(1j * res.theta), np.exp(1j * (Y[..., 3] + geom.phi0)), atol=1e-6)


def test_simulation_respects_the_post_design_bounds():
    """Theorems 5 and 6: with gains for which the bounds are not vacuous (c < 1), the
    simulated |E_k|, |rho_k|, s_k and the phasor sum stay inside them."""
    from mobius_formation import check_feasibility

    for name in ("gentle-balancing", "paper-sync"):
        p = load_scenario(name).replace(t_final=150.0, samples=301, plane="transformed")
        if name == "paper-sync":
            p = p.replace(gains=Gains(0.06, 0.06, 0.05, 10.0, -0.04))
        b = check_feasibility(p).bounds
        r = simulate(p, progress=False)
        assert b["c"] < 1
        assert r.E_abs.max() <= b["E_max"] * (1 + 1e-9)
        lo, hi = b["rho_abs_range"]
        assert np.all(np.abs(r.rho) >= lo - 1e-9) and np.all(np.abs(r.rho) <= hi + 1e-9)
        assert np.all(r.s >= b["s_range"][0] - 1e-9) and np.all(r.s <= b["s_range"][1] + 1e-9)
        c = np.exp(1j * r.gamma)
        edges = p.graph.edges
        phasor = (np.abs(c[:, edges[:, 0]] - c[:, edges[:, 1]]) ** 2).sum(axis=1)
        assert np.all(phasor >= b["phasor_sum_range"][0] - 1e-9)
        assert np.all(phasor <= b["phasor_sum_range"][1] + 1e-9)
        # original-plane disc (position_bound_original_plane_*)
        z = p.geometry.to_normalised(r.x + 1j * r.y)
        disc = b["orbit_disc"]
        assert np.all(np.abs(z - complex(*disc["center"])) <= disc["radius"] * (1 + 1e-9))


def test_handover_seam_allows_only_the_rounding_of_the_first_engines_V():
    """At the hand-over to the chart (paper-balancing, t ~ 73 s, D/delta_T^2 ~ 1e-8) the two
    V evaluations of the same state differ by the rounding of D_k in the usual coordinates:
    about 2 eps kappa1 delta_T^2/D_k (measured jump 1.2e-10 at rtol 1e-11, above that rtol's
    10 rtol |V| = 1e-10, so the seam once made the check fail)."""
    p = load_scenario("paper-balancing").replace(t_final=76.0, samples=77)
    r = simulate(p, method="radau-numba", rtol=1e-11, atol=1e-14)
    h = r.diagnostics.handoff
    assert h is not None and 72.0 < h["t"] < 74.0
    # the allowance is the derived bound at the hand-over state: kappa1 = 0.004, one agent
    # at D/delta_T^2 ~ 1e-8 -> 2 * 2.2e-16 * 0.004 / 1e-8 ~ 1.8e-10; the others add ~nothing
    assert 1e-10 < h["V_seam_rounding"] < 5e-10
    assert abs(h["V_jump"]) <= r.diagnostics.lyapunov_tolerance + h["V_seam_rounding"]
    assert r.diagnostics.lyapunov_nonincreasing
    # the second leg's wall time (for the bench's split of the legs) is part of the run's
    assert 0.0 < h["second_leg_wall_s"] < r.diagnostics.wall_time_s


def test_large_swarm_near_its_barrier_runs_in_charts_and_routes_agree():
    """A 40-agent ring whose last agent closes in on its barrier (10^-14.67 by 60 s).
    chart-numba's former block-diagonal Newton above 4N = 40 ignored the neighbour coupling,
    O(1/eps) for an agent in its chart, and failed at rtol 1e-11 (step underflow at ~47.6 s).
    With the exact (Schur) Newton, method="auto" runs chart-numba with its charts open
    throughout and radau-numba hands over to chart-numba.  Independent cross-check: the
    per-agent-step multirate engine on the same problem."""
    from conftest import near_barrier_problem

    p = near_barrier_problem()
    a = simulate(p, method="radau-numba", rtol=1e-11, atol=1e-14, progress=False)
    b = simulate(p, rtol=1e-11, atol=1e-14, progress=False)
    c = simulate(p, method="multirate", rtol=1e-11, atol=1e-14, progress=False)
    assert a.status == b.status == c.status == "success"
    assert a.engine["method"] == "radau-numba+chart-numba" and b.engine["method"] == "chart-numba"
    assert a.engine["first_engine"]["method"] == "radau-numba"
    assert a.diagnostics.handoff["continued_with"] == "chart-numba"
    assert b.diagnostics.handoff is None  # charts open from the start: no hand-over
    # radau-numba hands over where the margin first falls below CHART_HANDOFF = 1e-8
    assert 1e-9 < a.diagnostics.handoff["min_D_ratio_at_handoff"] < 1e-8
    # the three routes agree: closest approach (agent 39) to 1e-4 in log10 -- a minimum over
    # each engine's own accepted steps, so step placement moves it (measured 2e-5) -- and
    # positions to 1e-7 m (different integrators, all at rtol 1e-11)
    for r in (a, c):
        assert r.diagnostics.min_D_agent == b.diagnostics.min_D_agent == 39
        assert abs(r.diagnostics.min_log10_D_ratio - b.diagnostics.min_log10_D_ratio) < 1e-4
        assert np.abs(r.x - b.x).max() < 1e-7 and np.abs(r.y - b.y).max() < 1e-7
        assert r.diagnostics.lyapunov_nonincreasing
    assert b.diagnostics.lyapunov_nonincreasing


@pytest.mark.parametrize("method", ["auto", "radau-numba", "multirate"])
def test_closest_approach_bounds_every_sample(method):
    """Issue 27: the headline closest approach is a bound over the whole output, not only
    over accepted steps: no sample (a point of the dense output) comes closer to the barrier,
    to the fence or to the speed barrier than ``diagnostics`` says."""
    p = load_scenario("paper-sync").replace(t_final=60.0, samples=3001)
    r = simulate(p, method=method, progress=False)
    d = r.diagnostics
    g = r.barrier_gap
    assert d.min_D_ratio <= float(np.min(g * (2.0 - g)))
    assert d.max_E_ratio >= float(np.max(1.0 - g))
    clr = p.geometry.fence_clearance(r.x + 1j * r.y)
    # (up to the rounding of R - |p - c| in metres, which the headline does not count)
    assert d.min_fence_clearance_m <= float(clr.min()) + 8 * np.finfo(float).eps * 3.0
    spr = np.abs(r.s - p.gains.s_d).max() / p.gains.delta_S
    assert d.max_speed_error_ratio >= spr
    # (numpy's and math's log10 may differ in the last bit)
    assert d.min_log10_D_ratio <= math.log10(float(np.min(g * (2.0 - g)))) + 4e-16 * 7
