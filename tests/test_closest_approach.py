"""The closest approach over the whole trajectory, not only at the accepted steps (issue 27,
item 3): every engine's reported smallest margin ``D_k/delta_T^2``, smallest geofence
clearance and largest speed ratio ``|s~_k|/delta_S`` are the extremes of its own dense output
(at least as close as every sample of it) and agree with an independent fine integration; the
compiled search (:mod:`mobius_formation.sim.engines._closest`) and the Python one
(:mod:`mobius_formation.sim.engines.closest`) agree, and their bounds are bounds.

The cases are built so that the extremes fall strictly between accepted steps:

* ``near_barrier``: ``paper-sync`` from its state at t = 43 s (original plane), 6 s with 6,001
  samples: the paper's closest approach (``D/delta_T^2 = 4.0196e-7`` at t = 47.04 s, the
  smallest clearance 2.94e-8 m at t = 44.79 s) inside steps of 0.3-0.7 s at ``rtol = 1e-7``;
* ``speed_peak``: ``paper-sync`` started at the desired speed (transformed plane), 30 s with
  3,001 samples: the speed error grows from 0 to its largest ``|s~|/delta_S = 0.0372`` at
  t = 17.59 s, inside a step of about 1.5 s at ``rtol = 1e-5``.

Before the refinement these tests fail: the step ends missed the sampled minimum margin by
7e-14 to 1e-11 (relative 2e-7 to 2e-4) and the clearance by up to 1.1e-10 m.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_law
from hypothesis import given, settings
from hypothesis import strategies as st

from mobius_formation import load_scenario
from mobius_formation.model.chart import (
    ChartModes,
    chart_fence_gap,
    from_chart,
    margins_mixed,
    to_chart,
)
from mobius_formation.model.compiled.params import pack_params
from mobius_formation.model.dynamics import margins_original, margins_transformed
from mobius_formation.model.planes import to_original, to_transformed
from mobius_formation.sim.engines import ENGINES
from mobius_formation.sim.engines import _closest as cc
from mobius_formation.sim.engines import closest as pc

ENGINE_NAMES = ("radau", "radau-numba", "chart", "chart-numba", "multirate")
#: engines whose state is the mixed ordinary/chart one (the margin is a chart coordinate)
MIXED = ("chart", "chart-numba", "multirate")
FLOOR = 1e-14


def _initial(p, plane):
    r0, v0, th0 = p.initial_normalised()
    if plane == "transformed":
        rho, s, g = to_transformed(p.geometry, r0, v0, th0)
        return np.column_stack([rho.real, rho.imag, s, g]).ravel()
    return np.column_stack([r0.real, r0.imag, v0, th0]).ravel()


def sample_extremes(law, run, plane):
    """``(min D/delta_T^2, max |s~|/delta_S, min clearance [m])`` over a run's samples, each
    evaluated by the numpy formulas in the run's own coordinates (mixed runs: the mixed
    samples, whose chart agents carry the margin without cancellation)."""
    geom = law.geometry
    d_min, q_max, c_min = np.inf, 0.0, np.inf
    info = run.info
    if "sample_mixed" in info:
        samples = zip(info["sample_mixed"], info["sample_mode"], info["sample_branch"], strict=True)
        for y, mode, branch in samples:
            md = ChartModes(np.asarray(mode, bool), np.asarray(branch, float))
            _, logD, q, _ = margins_mixed(law, y, md)
            Y = y.reshape(-1, 4).copy()
            for k in np.flatnonzero(md.mode):
                rho, s, g = from_chart(geom.delta_T, geom.sigma, *Y[k], md.branch[k])
                Y[k] = (rho.real, rho.imag, s, g)
            clr = geom.fence_clearance(geom.to_physical(geom.f_inv(Y[:, 0] + 1j * Y[:, 1])))
            acc = chart_fence_gap(law, y, md)
            clr = np.where(np.isfinite(acc), acc, clr)
            d_min = min(d_min, float(np.exp(logD.min())))
            q_max, c_min = max(q_max, float(q.max())), min(c_min, float(clr.min()))
        return d_min, q_max, c_min
    margins = margins_transformed if plane == "transformed" else margins_original
    for y in run.ys:
        d, q = margins(law, y)
        Y = y.reshape(-1, 4)
        z = Y[:, 0] + 1j * Y[:, 1]
        if plane == "transformed":
            z = geom.f_inv(z)
        clr = geom.fence_clearance(geom.to_physical(z))
        d_min, q_max, c_min = min(d_min, d.min()), max(q_max, q.max()), min(c_min, clr.min())
    return float(d_min), float(q_max), float(c_min)


def _fine(law, plane, y0, ts):
    """The independent fine integration: the barrier-chart state at ``rtol = 1e-11``, its
    samples evaluated by :func:`sample_extremes`.  (Not scipy's ``radau`` at 1e-11: in the
    ordinary coordinates ``D = delta_T^2 - |E|^2`` carries the cancellation of NOTES.md, and on
    ``near_barrier`` that run's margin is 1e-5 off; chart-numba and multirate at 1e-9 to 1e-13
    agree on 4.0196103431e-7 to all ten digits.)"""
    ref = ENGINES["chart-numba"](law, plane, y0, ts, rtol=1e-11, atol=1e-13, resolution_floor=FLOOR)
    assert ref.status == "success"
    return sample_extremes(law, ref, plane)


@pytest.fixture(scope="module")
def near_barrier():
    p = load_scenario("paper-sync")
    law = p.law
    y_start = _initial(p, "original")
    to43 = ENGINES["chart-numba"](
        law, "original", y_start, np.array([0.0, 43.0]), rtol=1e-11, atol=1e-13,
        resolution_floor=FLOOR,
    )  # fmt: skip
    y0 = to43.ys[-1]
    ts = np.linspace(0.0, 6.0, 6001)
    return law, "original", y0, ts, _fine(law, "original", y0, ts)


@pytest.fixture(scope="module")
def speed_peak():
    p = load_scenario("paper-sync")
    law = p.law
    Y = _initial(p, "transformed").reshape(-1, 4).copy()
    Y[:, 2] = law.gains.s_d
    y0 = Y.ravel()
    ts = np.linspace(0.0, 30.0, 3001)
    return law, "transformed", y0, ts, _fine(law, "transformed", y0, ts)


def _run(engine, case, rtol):
    law, plane, y0, ts, fine = case
    run = ENGINES[engine](law, plane, y0, ts, rtol=rtol, atol=1e-12, resolution_floor=FLOOR)
    assert run.status == "success"
    return run, sample_extremes(law, run, plane), fine


#: Slack of "at least as close as every sample" for the rounding of the figures' formulas at a
#: sample's state, in the figure's units: ordinary state ``D/delta_T^2 = 1 - |E|^2/delta_T^2``
#: and ``r_d (mu - |z - lambda|)`` have absolute rounding of a few ulp of 1 (1e-15); the chart
#: state's are relative (1e-12).  Before the refinement the misses were 7e-14 to 1e-11.
def _slack(engine, value):
    return 1e-12 * abs(value) if engine in MIXED else 1e-15


@pytest.mark.parametrize("engine", ENGINE_NAMES)
def test_min_margin_is_the_trajectorys_and_the_fine_integrations(engine, near_barrier):
    run, (d_smp, _, _), (d_fine, _, _) = _run(engine, near_barrier, 1e-7)
    assert run.min_D_ratio <= d_smp + _slack(engine, d_smp)
    assert 45.0 - 43.0 < run.min_D_time < 49.0 - 43.0
    # Against the fine integration, relative.  Chart state: the margin is a coordinate (ell),
    # its error follows the local error control -- measured 1e-9 (chart) to 1.2e-8
    # (multirate) at rtol 1e-7, so 10 rtol; the step ends had missed it by 2e-4 to 5e-4.
    # Ordinary state: D/delta_T^2 = 4e-7 is a difference of O(1) quantities, so an error of
    # 1e-11 in |E|/delta_T (this trajectory's, after the stiff pass) moves it by 5e-5
    # relative: measured 2.5e-5 (NOTES.md: these coordinates lose the margin's digits).
    tol = 10 * 1e-7 if engine in MIXED else 1e-4
    assert abs(run.min_D_ratio - d_fine) <= tol * d_fine


@pytest.mark.parametrize("engine", ENGINE_NAMES)
def test_min_clearance_is_the_trajectorys_and_the_fine_integrations(engine, near_barrier):
    run, (_, _, c_smp), (_, _, c_fine) = _run(engine, near_barrier, 1e-7)
    assert run.min_fence_clearance_m <= c_smp + _slack(engine, c_smp)
    assert 1.0 < run.min_fence_clearance_time < 2.5
    # 2.94e-8 m: in the chart state accurate (chart_fence_gap; measured 1.3e-9 to 1e-8
    # relative at rtol 1e-7, so 10 rtol); in the ordinary state the difference mu - |z - lambda|
    # of O(1) normalised quantities, as exact as the position: this trajectory's 1.1e-10 m
    # (3.7e-3) after the pass.
    tol = 10 * 1e-7 if engine in MIXED else 1e-2
    assert abs(run.min_fence_clearance_m - c_fine) <= tol * c_fine


@pytest.mark.parametrize("engine", ENGINE_NAMES)
def test_max_speed_ratio_is_the_trajectorys_and_the_fine_integrations(engine, speed_peak):
    run, (_, q_smp, _), (_, q_fine, _) = _run(engine, speed_peak, 1e-5)
    assert run.max_speed_error_ratio >= q_smp * (1.0 - 1e-12)
    # |s~|/delta_S = 0.0372, a regular state function (no cancellation): measured 1.8e-7 (shared
    # step) to 5e-7 (multirate) at rtol 1e-5, so 10 rtol.
    assert abs(run.max_speed_error_ratio - q_fine) <= 10 * 1e-5 * q_fine


# ------------------------------------------------------------ the two helpers, and the bounds
KINDS = ("original", "transformed", "mixed")


def _figures_of(law, kind, modes):
    """The Python figures (the reference engines' ``figures``) of a state of ``kind``."""
    geom = law.geometry

    def ordinary(y):
        d, q = (margins_original if kind == "original" else margins_transformed)(law, y)
        Y = y.reshape(-1, 4)
        z = Y[:, 0] + 1j * Y[:, 1]
        if kind == "transformed":
            z = geom.f_inv(z)
        return d, q, geom.fence_clearance(geom.to_physical(z))

    def mixed(y):
        _, logD, q, _ = margins_mixed(law, y, modes)
        Y = y.reshape(-1, 4).copy()
        for k in np.flatnonzero(modes.mode):
            rho, s, g = from_chart(geom.delta_T, geom.sigma, *Y[k], modes.branch[k])
            Y[k] = (rho.real, rho.imag, s, g)
        clr = geom.fence_clearance(geom.to_physical(geom.f_inv(Y[:, 0] + 1j * Y[:, 1])))
        acc = chart_fence_gap(law, y, modes)
        return logD, q, np.where(np.isfinite(acc), acc, clr)

    return mixed if kind == "mixed" else ordinary


def _random_step(geom, seed: int, kind: str):
    """A law, a state of ``kind`` (3 agents near the barrier, agent 0 in its chart for
    ``"mixed"``) and a step's stage increments ``Z`` (3, 12) whose polynomial stays inside the
    domain, from ``seed``."""
    rng = np.random.default_rng(seed)
    law = make_law(geom, n=3)
    dT, sig, g = geom.delta_T, geom.sigma, law.gains
    n = 3
    gap = 10.0 ** rng.uniform(-8, -1, n)  # 1 - |E|/delta_T
    beta = rng.uniform(0, 2 * np.pi, n)
    gam = beta + np.pi / 2 * rng.choice([-1, 1], n) + rng.uniform(-1.2, 1.2, n)
    rho = dT * (1 - gap) * np.exp(1j * beta) - 1j * sig * np.exp(1j * gam)
    s = g.s_d + g.delta_S * rng.uniform(-0.8, 0.8, n)
    modes = ChartModes(np.zeros(n, bool), np.ones(n))
    if kind == "original":
        r, v, th = to_original(geom, rho, s, gam)
        Y = np.column_stack([r.real, r.imag, v, th])
    else:
        Y = np.column_stack([rho.real, rho.imag, s, gam])
    scale = np.abs(Y) * 1e-3 + 1e-4
    scale[:, :2] = np.minimum(scale[:, :2], 0.05 * dT * gap[:, None])  # stay inside
    scale[:, 3] = np.minimum(scale[:, 3], 0.05 * dT * gap / abs(sig))
    if kind == "mixed":
        modes.mode[0] = True
        ell, b, P, s0, c = to_chart(dT, sig, complex(rho[0]), s[0], gam[0])
        modes.branch[0] = c
        Y[0] = (ell, b, P, s0)
        scale[0] = (0.3, 1e-3, 1e-3 * (abs(P) + 1.0), 1e-4)
    # a path that turns: increments c_i a + c_i^2 b per component (plus noise)
    a = rng.normal(size=Y.shape) * scale
    b = rng.normal(size=Y.shape) * scale * 2.0
    Z = np.array([ci * a + ci * ci * b for ci in pc.NODES]).reshape(3, -1)
    return law, Y.ravel(), Z, modes


def _python_limits(law, kind, modes):
    if kind == "mixed":
        return lambda fo, fn, y_old, Z: pc.limits_mixed(law, modes, fo, fn, y_old, Z)
    return lambda fo, fn, y_old, Z: pc.limits_ordinary(law, kind, fo, fn, y_old, Z)


def _python_candidates(law, kind, modes):
    def candidates(fo, fn, best, y_old, Z):
        if kind == "mixed":
            return pc.candidates_mixed(law, modes, fo, fn, best, y_old, Z)
        return pc.candidates_ordinary(law, kind, fo, fn, best, y_old, Z)

    return candidates


def _compiled(law, kind):
    par = pack_params(law, "original" if kind == "original" else "transformed")
    return par, (cc.STATE_MIXED if kind == "mixed" else cc.STATE_ORDINARY), cc.scratch()


def _ends_best(fo, fn, tie=1e-9):
    """Running extremes at the ends' own (``tie`` beyond them, relative, so that no candidate
    decision rests on rounding): no value bound can rule an agent out, and an interior beyond
    the ends is a new extreme."""
    m, q, c = (
        min(fo[0].min(), fn[0].min()),
        max(fo[1].max(), fn[1].max()),
        min(fo[2].min(), fn[2].min()),
    )
    return [m - tie * abs(m), q * (1 + tie), c - tie * abs(c)]


@settings(max_examples=6)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS))
def test_compiled_and_python_search_agree(geometry, seed, kind):
    law, y_old, Z, modes = _random_step(geometry, seed, kind)
    figures = _figures_of(law, kind, modes)
    fo = np.array(figures(y_old), float)
    fn = np.array(figures(y_old + Z[2]), float)
    best = _ends_best(fo, fn)
    found = pc.step_extremes(figures, _python_candidates(law, kind, modes), fo, fn, best, y_old, Z)
    py = {(f, k): (v, x) for f, k, v, x in found}
    par, state, sc = _compiled(law, kind)
    lims = _python_limits(law, kind, modes)(fo, fn, y_old, Z)
    cand = _python_candidates(law, kind, modes)(fo, fn, best, y_old, Z)
    compiled = {}
    for k in range(3):
        mk, c = bool(modes.mode[k]), float(modes.branch[k])
        if state == cc.STATE_MIXED:
            lim = cc.mixed_limits(fo, fn, k, y_old, Z, 4 * k, mk, c, par, sc.p4)
        else:
            lim = cc.ordinary_limits(fo, fn, k, y_old, Z, 4 * k, par)
        np.testing.assert_allclose(lim, [lims[0][k], lims[1][k], lims[2][k]], rtol=1e-9)
        sc.best[:] = best
        flags = cc.candidate_flags(state, fo, fn, k, y_old, Z, 4 * k, mk, c, par, sc)
        assert list(flags) == list(cand[:, k])
        cc.step_extremes(state, fo, fn, k, y_old, Z, 4 * k, mk, c, par, sc)
        for f in range(3):
            if np.isfinite(sc.out[2 * f]):
                compiled[(f, k)] = (sc.out[2 * f], sc.out[2 * f + 1])
    # a bracket decided by rounding (a probe END_PROBE inside an end, level with it to the
    # last digits) may be found by one helper only; then the extreme is the end's value
    for f, k in compiled.keys() ^ py.keys():
        v = (compiled.get((f, k)) or py[(f, k)])[0]
        end = max(fo[f, k], fn[f, k]) if f == pc.FIG_SPEED else min(fo[f, k], fn[f, k])
        assert v == pytest.approx(end, rel=1e-9, abs=1e-12)
    for f, k in compiled.keys() & py.keys():
        v, x = py[(f, k)]
        vc, xc = compiled[(f, k)]
        # to the rounding of the figures' formulas (numpy and numba round differently): the
        # ordinary state's D/delta_T^2 = 1 - |E|^2/delta_T^2 and clearance r_d (mu - |z -
        # lambda|) to a few ulp of 1/delta_T^2 and of r_d (absolute), the rest relative
        if f == pc.FIG_MARGIN and kind == "mixed":
            v, vc = np.exp(v), np.exp(vc)
        assert vc == pytest.approx(v, rel=1e-9, abs=1e-12 if f != pc.FIG_SPEED else 0.0)
        # the compiled (value, x) is a point of the polynomial (where a flat extreme lies is
        # fixed only to ~ sqrt(rounding / curvature), so x itself is not compared)
        at = figures(pc.polynomial(xc, y_old, Z))[f][k]
        if f == pc.FIG_MARGIN and kind == "mixed":
            at = np.exp(at)
        assert at == pytest.approx(vc, rel=1e-9, abs=1e-12 if f != pc.FIG_SPEED else 0.0)
        assert 0.0 <= xc <= 1.0 and 0.0 <= x <= 1.0
        # an interior extreme is at least as extreme as both ends (in the figure's sense)
        sign = -1.0 if f == pc.FIG_SPEED else 1.0
        assert sign * compiled[(f, k)][0] <= min(sign * fo[f, k], sign * fn[f, k])


@settings(max_examples=6)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS))
def test_bounds_hold_on_the_polynomial(geometry, seed, kind):
    """The value bounds bound the figures on the whole polynomial, and an agent whose figure
    goes beyond its ends' inside the step (by more than rounding) is a candidate."""
    law, y_old, Z, modes = _random_step(geometry, seed, kind)
    figures = _figures_of(law, kind, modes)
    fo = np.array(figures(y_old), float)
    fn = np.array(figures(y_old + Z[2]), float)
    lb_m, ub_q, lb_c = _python_limits(law, kind, modes)(fo, fn, y_old, Z)
    vals = np.array([figures(pc.polynomial(x, y_old, Z)) for x in np.linspace(0, 1, 401)])
    assert np.all(lb_m <= vals[:, 0].min(axis=0) + 1e-12 * np.abs(lb_m))
    assert np.all(ub_q >= vals[:, 1].max(axis=0) * (1 - 1e-12))
    assert np.all(lb_c <= vals[:, 2].min(axis=0) + 1e-12 * np.abs(lb_c))
    for k in range(3):  # one agent at a time, the running extremes its own ends'
        best = _ends_best(fo[:, k : k + 1], fn[:, k : k + 1])
        cand = _python_candidates(law, kind, modes)(fo, fn, best, y_old, Z)[:, k]
        inside = (vals[:, 0, k].min(), vals[:, 1, k].max(), vals[:, 2, k].min())
        slack = (1e-12 * abs(best[0]) + 1e-13, 1e-12 * best[1], 1e-12 * abs(best[2]) + 1e-13)
        assert cand[0] or inside[0] >= best[0] - slack[0]
        assert cand[1] or inside[1] <= best[1] + slack[1]
        assert cand[2] or inside[2] >= best[2] - slack[2]
