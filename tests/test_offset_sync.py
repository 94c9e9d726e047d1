"""Offset synchronization (docs/spaced-targets.md): the potential acts on
``z_k = e^{i (gamma_k - phi_k)}``.

Oracles: the gradient written as the paper's sine sum on the offset phases (eq. ``gradient``),
an independent double loop; ``dV/dt`` along the flow by central differences against the
closed form ``Vs_derivative_final`` (the paper's proof, carried over) and its sign; the
analytic Jacobians against finite differences; the five engines against each other; the
steady state (phases ``gamma_k - phi_k`` equal, robots at the offsets' gaps on the orbit).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_law
from hypothesis import given, settings
from hypothesis import strategies as st
from test_control import fd_jacobian

from mobius_formation import load_scenario, simulate
from mobius_formation.config.scenario import ScenarioError, scenario_from_dict, to_problem
from mobius_formation.model.chart import ChartModes, jac_mixed, rhs_mixed
from mobius_formation.model.control import ControlLaw, GainsError, transformed_terms
from mobius_formation.model.dynamics import (
    jac_original,
    jac_transformed,
    rhs_original,
    rhs_transformed,
)
from mobius_formation.model.graphs import circulant, ring
from mobius_formation.model.lyapunov import (
    Vs_derivative_final,
    lyapunov_V,
    shifted_order_parameter,
)
from mobius_formation.model.planes import to_original, to_transformed


def _random_feasible(geom, n, seed, frac=0.8):
    rng = np.random.default_rng(seed)
    E = frac * geom.delta_T * np.sqrt(rng.uniform(size=n)) * np.exp(1j * rng.uniform(0, 7, n))
    gam = rng.uniform(-np.pi, np.pi, n)
    s = 0.06 + 0.05 * frac * rng.uniform(-1, 1, n)
    return E - 1j * geom.sigma * np.exp(1j * gam), s, gam


def _offset_law(geometry, seed, n=5, graph=None, K=-0.04):
    base = make_law(geometry, K=K, n=n, graph=graph or ring(n), kappa1=0.05)
    phi = np.random.default_rng(seed + 1).uniform(-np.pi, np.pi, n)
    return ControlLaw(base.geometry, base.gains, base.graph, phi)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 2), K=st.sampled_from([-0.04, -0.4]))
def test_gradient_is_the_sine_sum_on_the_offset_phases(geometry, seed, K):
    """``tau_k = -sum_{j in N_k} sin(psi_j - psi_k)``, ``psi = gamma - phi`` (eq.
    ``gradient`` on ``z``), written as a double loop over the edges."""
    law = _offset_law(geometry, seed, n=6, graph=circulant(6, [1, 2]), K=K)
    rho, s, gam = _random_feasible(geometry, 6, seed)
    t = transformed_terms(law, rho, s, gam)
    psi = gam - law.phase_offsets
    ref = np.zeros(6)
    for j, k in law.graph.edges:
        ref[k] -= np.sin(psi[j] - psi[k])
        ref[j] -= np.sin(psi[k] - psi[j])
    np.testing.assert_allclose(t.tau, ref, rtol=1e-12, atol=1e-14)
    # zero offsets are the paper's law, bit for bit
    zero = ControlLaw(law.geometry, law.gains, law.graph, np.zeros(6))
    paper = ControlLaw(law.geometry, law.gains, law.graph)
    a, b = transformed_terms(zero, rho, s, gam), transformed_terms(paper, rho, s, gam)
    np.testing.assert_allclose(a.Omega, b.Omega, rtol=1e-15, atol=1e-17)
    # a common shift of every offset changes nothing (only the gaps phi_k - phi_j matter)
    shifted = ControlLaw(law.geometry, law.gains, law.graph, law.phase_offsets + 1.234)
    np.testing.assert_allclose(
        transformed_terms(shifted, rho, s, gam).Omega, t.Omega, rtol=1e-12, atol=1e-15
    )


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 2), K=st.sampled_from([-0.04, -0.4]))
def test_lyapunov_derivative_with_offsets(geometry, seed, K):
    """dV/dt along the flow (central differences, both planes) equals the paper's closed form
    ``Vs_derivative_final`` with ``tau`` on the offset phases, and is <= 0: the proof of
    Theorem 1(a) carries over."""
    law = _offset_law(geometry, seed, K=K)
    rho, s, gam = _random_feasible(geometry, 5, seed)
    Y = np.column_stack([rho.real, rho.imag, s, gam]).ravel()
    F = rhs_transformed(law, Y)
    h = 1e-6

    def V_of(Yv):
        Z = Yv.reshape(-1, 4)
        return float(lyapunov_V(law, Z[:, 0] + 1j * Z[:, 1], Z[:, 2], Z[:, 3]))

    fd = (V_of(Y + h * F) - V_of(Y - h * F)) / (2 * h)
    exact = float(Vs_derivative_final(law, rho, s, gam))
    assert exact <= 0
    assert fd == pytest.approx(exact, rel=1e-5, abs=1e-9)
    r, v, th = to_original(geometry, rho, s, gam)
    X = np.column_stack([r.real, r.imag, v, th]).ravel()
    G = rhs_original(law, X)

    def V_orig(Xv):
        Z = Xv.reshape(-1, 4)
        a, b, c = to_transformed(geometry, Z[:, 0] + 1j * Z[:, 1], Z[:, 2], Z[:, 3])
        return float(lyapunov_V(law, a, b, c))

    fd2 = (V_orig(X + h * G) - V_orig(X - h * G)) / (2 * h)
    assert fd2 == pytest.approx(exact, rel=1e-5, abs=1e-9)


def test_analytic_jacobians_with_offsets_match_finite_differences(geometry):
    law = _offset_law(geometry, 3)
    rho, s, gam = _random_feasible(geometry, 5, 7, frac=0.9)
    Y = np.column_stack([rho.real, rho.imag, s, gam]).ravel()
    Jt = jac_transformed(law, Y)
    Jn = fd_jacobian(lambda y: rhs_transformed(law, y), Y)
    assert np.allclose(Jt, Jn, rtol=1e-5, atol=1e-6 * np.abs(Jt).max())
    r, v, th = to_original(geometry, rho, s, gam)
    X = np.column_stack([r.real, r.imag, v, th]).ravel()
    Jo = jac_original(law, X)
    Jn = fd_jacobian(lambda y: rhs_original(law, y), X)
    assert np.allclose(Jo, Jn, rtol=1e-5, atol=1e-6 * np.abs(Jo).max())
    # the mixed (chart) system, every agent ordinary: same right-hand side and Jacobian
    md = ChartModes(np.zeros(5, bool), np.ones(5))
    np.testing.assert_allclose(rhs_mixed(law, Y, md), rhs_transformed(law, Y), rtol=1e-12)
    Jm = jac_mixed(law, Y, md, sparse=False)
    assert np.allclose(Jm, Jt, rtol=1e-10, atol=1e-12 * np.abs(Jt).max())


def test_offsets_bad_input_names_the_field():
    base = load_scenario("paper-sync")
    with pytest.raises(GainsError, match="control.phase_offsets_deg: needs one offset per agent"):
        ControlLaw(base.geometry, base.gains, base.graph, np.zeros(3))
    with pytest.raises(GainsError, match="control.phase_offsets_deg: must be finite"):
        ControlLaw(base.geometry, base.gains, base.graph, np.array([0, 1, np.nan, 0, 0]))
    data = load_scenario("offset-sync").source
    wrong = dict(data, control=dict(data["control"], phase_offsets_deg=[0.0, 72.0]))
    with pytest.raises(ScenarioError, match="phase_offsets_deg"):
        to_problem(scenario_from_dict(wrong))
    both = dict(data, control=dict(data["control"], phase_offsets_deg=[0.0] * 5))
    with pytest.raises(ScenarioError, match="spacing"):
        to_problem(scenario_from_dict(both))
    bal = load_scenario("paper-balancing").source
    bad = dict(bal, control=dict(bal["control"], spacing="even"))
    with pytest.raises(ScenarioError, match="pattern 'synchronization'"):
        to_problem(scenario_from_dict(bad))


@pytest.fixture(scope="module")
def offset_runs():
    p = load_scenario("offset-sync").replace(t_final=60.0, samples=121)
    kw = dict(check=False, progress=False)
    return p, {
        m: simulate(p, method=m, **kw)
        for m in ("radau", "chart", "radau-numba", "chart-numba", "multirate")
    }


def test_every_engine_integrates_the_same_offset_law(offset_runs):
    """The numpy references and the compiled engines (neighbour sums of ``z_j`` rotated to
    each agent's heading, the coupling Jacobian on ``z``; multirate's Hermitian input
    weighting; chart-numba's band order carrying the offsets) agree, V non-increasing."""
    p, runs = offset_runs
    ref = runs["radau"]
    for m, r in runs.items():
        assert r.status == "success", (m, r.message)
        assert r.diagnostics.lyapunov_nonincreasing, m
        tol = 1e-5 if m == "multirate" else 1e-6
        assert np.abs(r.x - ref.x).max() < tol, m
        assert np.abs(r.y - ref.y).max() < tol, m


def test_offset_sync_keeps_the_gaps_where_plain_sync_meets():
    """paper-sync's robots meet at one point; with even offsets they keep their gaps: at the
    end of a long run the offset phases are synchronised (|q| of ``gamma - phi`` near 1), the
    transformed-plane headings keep gaps of 72 degrees, and no two robots are closer than
    a quarter metre, while plain synchronization brings them within centimetres."""
    p = load_scenario("offset-sync").replace(t_final=900.0, samples=901)
    res = simulate(p, check=False, progress=False)
    assert res.status == "success" and res.diagnostics.lyapunov_nonincreasing
    assert res.diagnostics.final_order_parameter > 0.999
    law = p.law
    r = p.geometry.to_normalised(res.x[-1] + 1j * res.y[-1])
    v = res.v[-1] / p.geometry.orbit_radius
    th = p.geometry.heading_to_normalised(res.theta[-1])
    _, _, gam = to_transformed(p.geometry, r, v, th)
    gaps = np.angle(np.exp(1j * (gam - gam[0])))
    want = np.angle(np.exp(1j * law.phase_offsets))
    np.testing.assert_allclose(np.exp(1j * gaps), np.exp(1j * want), atol=2e-2)
    q = shifted_order_parameter(gam, law.phase_offsets)
    assert abs(q) > 0.999
    pos = res.x[-100:] + 1j * res.y[-100:]
    i, j = np.triu_indices(p.n, 1)
    assert np.abs(pos[:, i] - pos[:, j]).min() > 0.25
    plain = simulate(load_scenario("paper-sync").replace(t_final=900.0, samples=901), check=False)
    pos0 = plain.x[-100:] + 1j * plain.y[-100:]
    assert np.abs(pos0[:, i] - pos0[:, j]).min() < 0.05


# ---------------------------------------------------------------- slots in the start order
def _on_orbit(geom, angles, radius_fraction=1.0):
    """Physical positions whose transformed-plane position is ``sigma e^{i angle}``."""
    rho = radius_fraction * geom.sigma * np.exp(1j * np.asarray(angles))
    p = geom.to_physical(geom.f_inv(rho))
    return p.real, p.imag


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(3, 9),
    seed=st.integers(0, 10_000),
    c=st.floats(-np.pi, np.pi),
)
def test_offsets_in_start_order_recover_a_placed_pattern(n, seed, c):
    """Robots placed at the pattern's own orbit angles ``c + phi_{pi(k)}`` (any permutation
    ``pi``) get exactly ``phi_{pi(k)}`` back: the start is already the steady state."""
    from mobius_formation.model.problem import offsets_in_start_order

    geom = load_scenario("offset-sync").geometry
    rng = np.random.default_rng(seed)
    gaps = rng.uniform(0.3, 1.0, n)  # distinct, uneven gaps: one rotation fits
    phi = np.cumsum(gaps / gaps.sum() * 2 * np.pi) - gaps[0]
    perm = rng.permutation(n)
    x, y = _on_orbit(geom, c + phi[perm])
    got = offsets_in_start_order(geom, x, y, phi)
    np.testing.assert_allclose(got, phi[perm], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 9), seed=st.integers(0, 10_000))
def test_offsets_in_start_order_follow_the_robots_order(n, seed):
    """Any start: the offsets are a permutation of the given ones, and along the robots'
    start order on the orbit (``arg rho_k``) the slots advance by one even gap each."""
    from mobius_formation.model.problem import offsets_in_start_order

    geom = load_scenario("offset-sync").geometry
    rng = np.random.default_rng(seed)
    phi = 2 * np.pi * np.arange(n) / n
    x, y = _on_orbit(geom, rng.uniform(-np.pi, np.pi, n), rng.uniform(0.7, 1.3, n))
    got = offsets_in_start_order(geom, x, y, phi)
    np.testing.assert_allclose(np.sort(got), phi)
    psi = np.angle(geom.f(geom.to_normalised(x + 1j * y)))
    order = np.argsort(np.mod(psi, 2 * np.pi))
    step = np.mod(np.diff(got[order]), 2 * np.pi)
    np.testing.assert_allclose(step, 2 * np.pi / n, atol=1e-12)


def test_offsets_in_start_order_bad_length_names_the_field():
    from mobius_formation.model.problem import offsets_in_start_order

    geom = load_scenario("offset-sync").geometry
    with pytest.raises(ValueError, match="phase_offsets: one per robot"):
        offsets_in_start_order(geom, [0.0, 0.1], [0.0, 0.1], [0.0, 1.0, 2.0])


def _cyclic_order(geom, x, y):
    psi = np.mod(np.angle(geom.f(geom.to_normalised(x + 1j * y))), 2 * np.pi)
    o = np.argsort(psi)
    return list(np.roll(o, -int(np.argmin(o))))


def test_offset_order_start_keeps_the_robots_order_on_the_builtin_scenario():
    """``control.offset_order = "start"`` on ``offset-sync`` (Table I's start): the robots end
    in the order they started in along the orbit, as their slots say; with the offsets by
    index they end in index order, which needs overtaking (the test can tell the two apart)."""
    import tomllib
    from importlib.resources import files

    src = files("mobius_formation.config") / "scenarios" / "offset-sync.toml"
    d = tomllib.loads(src.read_text())
    ends = {}
    for order in ("index", "start"):
        d["control"]["offset_order"] = order
        p = to_problem(scenario_from_dict(d)).replace(t_final=600.0, samples=601)
        r = simulate(p)
        g = p.geometry
        start = _cyclic_order(g, r.x[0], r.y[0])
        ends[order] = (start, _cyclic_order(g, r.x[-1], r.y[-1]), r.summary())
    start, end, s = ends["start"]
    assert end == start != list(range(5))
    assert s["time_to_converge"] is not None
    assert ends["index"][1] == list(range(5))


def test_offset_order_needs_offsets():
    import tomllib
    from importlib.resources import files

    src = files("mobius_formation.config") / "scenarios" / "offset-sync.toml"
    d = tomllib.loads(src.read_text())
    d["control"].pop("spacing")
    d["control"]["offset_order"] = "start"
    with pytest.raises(ScenarioError, match="control.offset_order"):
        scenario_from_dict(d)


def _kick_decay_time_constant(name: str) -> tuple[float, float]:
    """(fitted, linearised) time constant [s] of the orbit error after a 2 cm outward radial
    kick of robot 0 in the converged formation of ``name``: the fit is of the log of the
    per-orbit-period maximum orbit error (from the second period on, while above 1e-6 m) of
    the continuous-time closed loop; the linearised one is check's ``tau_orbit_slow_s``."""
    from mobius_formation.analysis.convergence import orbit_period
    from mobius_formation.analysis.feasibility import gains_scaling
    from mobius_formation.model.problem import InitialState

    p = load_scenario(name).replace(t_final=1500.0, samples=1501)
    r = simulate(p, check=False, progress=False)
    c, rd = p.geometry.orbit_center, p.geometry.orbit_radius
    z = r.x[-1] + 1j * r.y[-1] - c
    z[0] *= 1 + 0.02 / rd
    p2 = p.replace(
        initial=InitialState((z + c).real, (z + c).imag, r.v[-1], r.theta[-1]),
        t_final=900.0,
        samples=1801,
    )
    r2 = simulate(p2, check=False, progress=False)
    err = np.abs(np.abs(r2.x + 1j * r2.y - c) - rd).max(axis=1)
    per = orbit_period(p.geometry.sigma, p.gains.s_d)
    t0 = np.arange(0.0, 900.0 - per, per)
    env = np.array([err[(r2.t >= a) & (r2.t < a + per)].max() for a in t0])
    keep = np.arange(env.size) >= 1
    keep &= env > 1e-6
    slope = np.polyfit(t0[keep], np.log(env[keep]), 1)[0]
    return -1.0 / slope, gains_scaling(p)["tau_orbit_slow_s"]


def test_robots_gains_shorten_the_slow_orbit_error_mode_check_predicts():
    """The slow orbit-error mode of ``check`` (``gains_scaling``'s linearisation) is what an
    orbit error left behind by a swerve decays with: after a 2 cm kick in the converged
    formation the nonlinear closed loop's error envelope decays with a time constant within
    a factor 2 of the linearised one, for the paper's coupling (``offset-sync``, ~400 s) and
    the weakened one of ``offset-sync-robots`` (~60 s), which is several times faster."""
    fit_r, lin_r = _kick_decay_time_constant("offset-sync-robots")
    fit_p, lin_p = _kick_decay_time_constant("offset-sync")
    assert 0.5 * lin_r < fit_r < 2.0 * lin_r
    assert 0.5 * lin_p < fit_p < 2.0 * lin_p
    assert fit_p > 3.0 * fit_r and lin_r < 100.0


def _twisted_start(p, m: int, jitter: float, seed: int):
    """Robots on the orbit (``E_k = 0``), at the desired speed, with transformed-plane phases
    ``gamma_k - phi_k = 2 pi m k / N`` plus a uniform jitter of ``+-jitter`` [rad]."""
    from mobius_formation.model.planes import normalised_to_physical_state, to_original
    from mobius_formation.model.problem import InitialState

    n = p.n
    rng = np.random.default_rng(seed)
    phi = np.zeros(n) if p.phase_offsets is None else np.asarray(p.phase_offsets)
    gamma = phi + 2 * np.pi * m * np.arange(n) / n + rng.uniform(-jitter, jitter, n)
    rho = -1j * p.geometry.sigma * np.exp(1j * gamma)
    r, v, th = to_original(p.geometry, rho, np.full(n, p.gains.s_d), gamma)
    x, y, vp, thp = normalised_to_physical_state(p.geometry, r, v, th)
    return InitialState(x, y, vp, np.angle(np.exp(1j * thp)))


def test_ring_twisted_state_is_stable_where_check_warns_and_the_complete_graph_escapes():
    """check warns that on a ring of N >= 5 the twisted state m = 1 is stable (its Hessian is
    cos(2 pi m / N) L, cos 72 deg > 0): started next to it, the 5-ring under the robots'
    gains stays twisted (|q| of gamma - phi small) to the end, while the complete graph with
    the same start synchronises the offset phases; N = 4 (cos 90 deg = 0) draws no warning."""
    from mobius_formation import check_feasibility
    from mobius_formation.model.graphs import complete
    from mobius_formation.model.problem import InitialState

    base = load_scenario("offset-sync-robots")
    ring5 = base.replace(graph=ring(5), t_final=1200.0, samples=1201)
    assert any("twisted states" in w for w in check_feasibility(ring5).warnings)
    assert not any("twisted states" in w for w in check_feasibility(base).warnings)
    ps = load_scenario("paper-sync")
    i = ps.initial
    four = ps.replace(graph=ring(4), initial=InitialState(i.x[:4], i.y[:4], i.v[:4], i.theta[:4]))
    assert not any("twisted states" in w for w in check_feasibility(four).warnings)
    assert any("twisted states" in w for w in check_feasibility(ps).warnings)
    start = _twisted_start(ring5, 1, 0.1, 3)
    twisted = simulate(ring5.replace(initial=start), check=False, progress=False)
    assert twisted.status == "success"
    assert twisted.diagnostics.final_order_parameter < 0.05
    full = simulate(ring5.replace(graph=complete(5), initial=start), check=False, progress=False)
    assert full.diagnostics.final_order_parameter > 0.99
