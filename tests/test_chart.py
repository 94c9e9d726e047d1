"""The barrier chart (issue: resolve the barrier exactly)."""

import math

import mpmath as mp
import numpy as np
import pytest
from conftest import GEOMETRIES, make_law
from hypothesis import given, settings
from hypothesis import strategies as st
from mp_reference import radau5

from mobius_formation import Geometry, load_scenario, simulate
from mobius_formation.model.chart import ChartModes, from_chart, jac_mixed, rhs_mixed, to_chart
from mobius_formation.model.dynamics import rhs_transformed
from mobius_formation.model.graphs import star
from mobius_formation.sim.engines.chart_radau import integrate_chart


def near_barrier_state(geom, rng, n=5, fracs=(0.5, 1 - 1e-3, 0.3, 1 - 1e-4, 0.7)):
    E = np.array(fracs) * geom.delta_T * np.exp(1j * rng.uniform(0, 6, n))
    gam = np.angle(E) + np.pi / 2 * np.sign(rng.uniform(-1, 1, n)) + rng.uniform(-0.3, 0.3, n)
    s = 0.06 + 0.02 * rng.uniform(-1, 1, n)
    rho = E - 1j * geom.sigma * np.exp(1j * gam)
    return rho, s, gam


def mixed(geom, rho, s, gam, mode):
    Y = np.column_stack([rho.real, rho.imag, s, gam])
    branch = np.ones(len(rho))
    for k in np.flatnonzero(mode):
        ell, beta, P, ss, c = to_chart(geom.delta_T, geom.sigma, rho[k], s[k], gam[k])
        Y[k] = (ell, beta, P, ss)
        branch[k] = c
    return Y, ChartModes(np.asarray(mode), branch)


@settings(max_examples=30)
@given(
    st.sampled_from(sorted(set(GEOMETRIES) - {"concentric"})),
    st.integers(0, 10**6),
    st.floats(-14, -1),
)
def test_chart_round_trip(gname, seed, log_gap):
    geom = Geometry.from_circles(*GEOMETRIES[gname])
    rng = np.random.default_rng(seed)
    eps = 10**log_gap * geom.delta_T
    E = (geom.delta_T - eps) * np.exp(1j * rng.uniform(-3, 3))
    gam = np.angle(E) + rng.choice([-1, 1]) * np.pi / 2 + rng.uniform(-0.5, 0.5) * 1e-2
    rho = E - 1j * geom.sigma * np.exp(1j * gam)
    ell, beta, P, s, c = to_chart(geom.delta_T, geom.sigma, rho, 0.05, gam)
    assert math.exp(ell) == pytest.approx(eps, rel=1e-15 / 10**log_gap + 1e-9)
    rho2, s2, g2 = from_chart(geom.delta_T, geom.sigma, ell, beta, P, s, c)
    assert abs(rho2 - rho) < 1e-13 and abs(np.exp(1j * g2) - np.exp(1j * gam)) < 1e-13


@pytest.mark.parametrize("gname", ["paper", "paper-large", "keep-out", "paper-cw", "concentric"])
def test_chart_equations_equal_the_ordinary_flow(gname):
    """Where both charts are valid: the chart right-hand side equals the derivative of the
    chart coordinates along the ordinary flow (central differences), and the analytic
    Jacobian of the mixed system equals finite differences."""
    geom = Geometry.from_circles(*GEOMETRIES[gname])
    law = make_law(geom, K=0.04, n=5, graph=star(5), kappa1=0.01)
    rho, s, gam = near_barrier_state(geom, np.random.default_rng(0))
    mode = np.array([False, True, False, True, False])
    Y, modes = mixed(geom, rho, s, gam, mode)
    y = Y.ravel()
    fm = rhs_mixed(law, y, modes).reshape(-1, 4)
    yo = np.column_stack([rho.real, rho.imag, s, gam]).ravel()
    fo = rhs_transformed(law, yo)
    assert np.allclose(fm[~mode], fo.reshape(-1, 4)[~mode], rtol=1e-13, atol=1e-16)
    h = 1e-10

    def chart_of(yy):
        Z = yy.reshape(-1, 4)
        return np.array(
            [
                to_chart(geom.delta_T, geom.sigma, Z[k, 0] + 1j * Z[k, 1], Z[k, 2], Z[k, 3])[:4]
                for k in np.flatnonzero(mode)
            ]
        )

    fd = (chart_of(yo + h * fo) - chart_of(yo - h * fo)) / (2 * h)
    assert np.allclose(fm[mode], fd, rtol=1e-5)
    J = jac_mixed(law, y, modes)
    Jn = np.zeros_like(J)
    for i in range(y.size):
        e = np.zeros_like(y)
        e[i] = 1e-7 * max(1.0, abs(y[i]))
        Jn[:, i] = (rhs_mixed(law, y + e, modes) - rhs_mixed(law, y - e, modes)) / (2 * e[i])
    assert np.allclose(J, Jn, rtol=1e-5, atol=1e-7 * np.abs(Jn).max())


def test_chart_engine_agrees_with_ordinary_engine_where_both_are_valid():
    """Paper balancing to t = 70 s (margins down to ~7e-8, still resolved by both)."""
    p = load_scenario("paper-balancing").replace(t_final=70.0, samples=71, plane="transformed")
    a = simulate(p, method="radau", progress=False, barrier_chart=False)
    b = simulate(p, method="chart", progress=False)
    assert a.status == b.status == "success"
    assert len(b.diagnostics.chart_switches) >= 2  # the chart was really used
    assert np.allclose(a.x, b.x, atol=1e-7) and np.allclose(a.y, b.y, atol=1e-7)
    assert np.allclose(a.s, b.s, atol=1e-9)
    assert b.diagnostics.min_D_ratio == pytest.approx(a.diagnostics.min_D_ratio, rel=1e-3)
    assert np.allclose(a.barrier_gap, b.barrier_gap, rtol=1e-3, atol=1e-12)


@pytest.fixture(scope="module")
def balancing_run():
    return simulate(load_scenario("paper-balancing"), progress=False)


def test_paper_balancing_converges_and_reports_its_closest_approach(balancing_run):
    r = balancing_run
    d = r.diagnostics
    assert r.status == "success" and r.t[-1] == r.problem.t_final
    assert abs(r.q[-1]) < 2e-3  # |q| -> 0
    assert np.all(np.abs(np.abs(r.x[-1] + 1j * r.y[-1]) - 1) < 5e-3)  # |r_k| -> 1
    # in barrier charts (auto: chart-numba throughout; explicit engines hand over to one)
    assert r.engine["barrier_charts"] and any(s["to"] == "chart" for s in d.chart_switches)
    # closest approach: far below what the usual coordinates can resolve, never crossed
    assert -17.5 < d.min_log10_D_ratio < -15 and 85 < d.min_D_time < 110
    assert 0 < d.min_barrier_gap < 1e-15
    assert 0 < d.min_fence_clearance_m < 1e-12
    # V non-increasing over every accepted step, through the hand-over and chart switches
    assert d.lyapunov_nonincreasing
    assert np.all(np.diff(r.V) <= d.lyapunov_tolerance)
    assert np.all(np.isfinite(r.u)) and np.all(np.isfinite(r.omega))
    # NOTES.md, measured with independent solvers: D/delta_T^2 = 1.8e-5 (60 s), 7.4e-8
    # (70 s), 9.6e-11 (80 s) for the agent nearest the barrier
    D = r.barrier_gap * (2 - r.barrier_gap)
    for t, expected in ((60, 1.8e-5), (70, 7.4e-8), (80, 9.6e-11)):
        i = int(np.searchsorted(r.t, t))
        assert D[i].min() == pytest.approx(expected, rel=0.06)


@pytest.mark.slow
def test_extended_precision_window():
    """Where only the chart is valid (t = 95 s, D/delta_T^2 ~ 1e-16 for one agent): a 0.2-s
    window from the same state, integrated at 50 digits in the ordinary transformed
    coordinates by an independent Radau IIA in mpmath (tests/mp_reference.py), agrees with
    the chart engine, margin included."""
    p = load_scenario("paper-balancing").replace(plane="transformed")
    law, geom, g = p.law, p.geometry, p.gains
    r0, v0, th0 = p.initial_normalised()
    from mobius_formation.model.planes import to_transformed

    rho0, s0, g0 = to_transformed(geom, r0, v0, th0)
    y0 = np.column_stack([rho0.real, rho0.imag, s0, g0]).ravel()
    a = integrate_chart(law, "transformed", y0, np.array([0.0, 95.0]), rtol=1e-10, atol=1e-13)
    modes, ym = a.resume.modes, a.resume.mixed_state
    Ym = ym.reshape(-1, 4)
    assert modes.mode.any()
    k_min = int(np.flatnonzero(modes.mode)[np.argmin(Ym[modes.mode, 0])])
    assert Ym[k_min, 0] < math.log(1e-14 * geom.delta_T)  # beyond ordinary coordinates
    steps, T = 8, 0.2
    from mp_reference import C_NODES

    stage_t = sorted(
        {round(95.0 + (i + c) * T / steps, 12) for i in range(steps) for c in C_NODES} | {95.0}
    )
    b = integrate_chart(
        law, "transformed", ym, np.array(stage_t), rtol=1e-12, atol=1e-15, initial_modes=modes
    )
    Yb = b.resume.mixed_state.reshape(-1, 4)
    assert np.array_equal(b.resume.modes.mode, modes.mode)
    with mp.workdps(50):
        dT, sig = mp.mpf(geom.delta_T), mp.mpf(geom.sigma)

        def to_mp(Y, mode, branch):
            yy = []
            for k in range(p.n):
                if mode[k]:
                    ell, beta, P, s = (mp.mpf(float(x)) for x in Y[k])
                    eps = mp.exp(ell)
                    gam = beta + branch[k] * mp.pi / 2 + mp.asin(eps * P)
                    E = (dT - eps) * mp.expj(beta)
                    rho = E - 1j * sig * mp.expj(gam)
                    yy += [mp.re(rho), mp.im(rho), s, gam]
                else:
                    yy += [mp.mpf(float(x)) for x in Y[k]]
            return yy

        yy = to_mp(Ym, modes.mode, modes.branch)
        st_arr = np.array(stage_t)

        def guess(t):  # Newton's start only: the double-precision chart solution
            i = int(np.argmin(np.abs(st_arr - float(t))))
            return to_mp(
                b.info["sample_mixed"][i].reshape(-1, 4),
                b.info["sample_mode"][i],
                b.info["sample_branch"][i],
            )

        nbrs = [
            list(law.graph.indices[law.graph.indptr[k] : law.graph.indptr[k + 1]])
            for k in range(p.n)
        ]
        par = (
            sig,
            dT,
            mp.mpf(g.s_d),
            mp.mpf(g.delta_S),
            mp.mpf(g.kappa1),
            mp.mpf(g.kappa2),
            mp.mpf(g.K),
            nbrs,
        )
        ye = radau5(par, yy, 95.0, 95.0 + T, steps=steps, guess=guess)
        for k in range(p.n):
            rho = mp.mpc(ye[4 * k], ye[4 * k + 1])
            s, gam = ye[4 * k + 2], ye[4 * k + 3]
            E = rho + 1j * sig * mp.expj(gam)
            eps_mp = dT - abs(E)
            if modes.mode[k]:
                eps_chart = math.exp(Yb[k, 0])
                assert float(eps_mp) == pytest.approx(eps_chart, rel=1e-5), k
                rc, sc, gc = from_chart(geom.delta_T, geom.sigma, *Yb[k], modes.branch[k])
            else:
                rc, sc, gc = complex(Yb[k, 0], Yb[k, 1]), Yb[k, 2], Yb[k, 3]
            assert abs(complex(rho) - rc) < 1e-9 and abs(float(s) - sc) < 1e-10
            assert abs(float(gam) - gc) < 1e-8


@pytest.mark.parametrize("K", [-0.04, 0.04])
@pytest.mark.parametrize("gname", ["paper", "paper-large", "keep-out", "paper-cw", "concentric"])
def test_p_resolution_is_the_rounding_floor_of_the_slow_manifold(gname, K):
    """``p_resolution`` (docs/barrier_chart.md, "The resolution of P") against two measured
    quantities, deep in the chart (``eps`` 1e-20 ... 1e-200), where it matters:

    * its slope ``dG/dP = -kappa1 (c a/sigma + C)/b`` equals the central difference of the
      full ``G = Omega - c w C/a`` (every term, the coupling through ``tau`` included);
    * float64's scatter of ``G`` over 101 neighbouring ``P`` (4 ulp apart, the linear part
      removed) stays within four times the noise scale ``4 u (|Omega| + |w| C/a)`` behind
      ``sigma_P``, and reaches a tenth of it: the floor is real, not vacuous.
    """
    from mobius_formation.model.chart import MixedTerms, p_resolution

    geom = Geometry.from_circles(*GEOMETRIES[gname])
    law = make_law(geom, K=K)
    u = 2.0**-53
    seen = 0.0
    for seed in range(4):
        rng = np.random.default_rng(seed)
        rho, s, gam = near_barrier_state(geom, rng)
        Y, md = mixed(geom, rho, s, gam, np.ones(5, bool))
        Y[:, 0] = np.log(geom.delta_T) - rng.uniform(46, 460, 5)  # eps 1e-20 ... 1e-200
        y = Y.ravel()
        t = MixedTerms(law, y, md)
        sp = p_resolution(t)
        g = law.gains
        for k in range(5):
            c = md.branch[k]
            slope = -g.kappa1 * (c * t.a[k] / t.sig + t.C[k]) / t.b[k]
            P0 = y[4 * k + 2]
            h = 1e-6 * max(1.0, abs(P0))
            yp, ym = y.copy(), y.copy()
            yp[4 * k + 2] += h
            ym[4 * k + 2] -= h
            fd = (MixedTerms(law, yp, md).G[k] - MixedTerms(law, ym, md).G[k]) / (2 * h)
            assert fd == pytest.approx(slope, rel=1e-5)
            noise_scale = 4 * u * (abs(t.Omega[k]) + abs(t.w[k]) * t.C[k] / t.a[k])
            assert sp[k] == pytest.approx(noise_scale / abs(slope), rel=1e-12)
            dP = (np.arange(-50, 51) * 4) * np.spacing(abs(P0))
            G = np.empty(dP.size)
            for j, d in enumerate(dP):
                yy = y.copy()
                yy[4 * k + 2] = P0 + d
                G[j] = MixedTerms(law, yy, md).G[k]
            resid = G - G[50] - slope * dP
            spread = np.abs(resid - np.median(resid)).max() / noise_scale
            assert spread <= 4.0, (seed, k, spread)
            seen = max(seen, spread)
    assert seen >= 0.1
