"""The compiled safety-filter tick (``sim._filter_kernels`` via ``safety_filter._CompiledTick``)
against its readable numpy reference (``safety_filter._Tick``) over random crowded states: the
exact prediction, the QP's rows and the returned commands, on every geometry class, with
active and inactive robots, latency and a look-ahead horizon; and the stop fallback."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from conftest import GEOMETRIES, make_law

from mobius_formation.config.robots import KHEPERA4
from mobius_formation.model.control import Controller
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.graphs import ring
from mobius_formation.model.problem import random_feasible_state
from mobius_formation.sim import _filter_kernels as K
from mobius_formation.sim import safety_filter as sf

SETTINGS = {
    "default": sf.SafetyFilter(),
    "latency-horizon": sf.SafetyFilter(latency_s=0.02, horizon_s=0.1, horizon_points=3),
    "no-steering": sf.SafetyFilter(pair_lookahead_s=0.0),
    "band": sf.SafetyFilter(speed_band_fraction=0.8, checkpoints=6),
}


def _crowded(geom, gains, n, rng):
    """``n`` robots drawn from a random feasible state, the ``n`` nearest to one of them (so
    that pair, margin and fence rows are active), with random commands in the box."""
    c = random_feasible_state(geom, gains, 40 * n, seed=int(rng.integers(2**31)))
    p = c.x + 1j * c.y
    k = np.argsort(np.abs(p - p[rng.integers(p.size)]))[:n]
    v = rng.uniform(0.0, KHEPERA4.v_max, n)
    wl = (KHEPERA4.wheel_speed_max - v) / (0.5 * KHEPERA4.wheel_base_m)
    w = rng.uniform(-1, 1, n) * np.minimum(wl, KHEPERA4.omega_max)
    return c.x[k], c.y[k], c.theta[k], v, w


def _close(a, b, atol, rtol=0.0):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    fin = np.isfinite(a)
    assert np.array_equal(fin, np.isfinite(b))
    assert np.array_equal(a[~fin], b[~fin])  # the same infinities (no row / no margin)
    if fin.any():
        np.testing.assert_allclose(a[fin], b[fin], rtol=rtol, atol=atol)


def test_kernel_constants_are_the_reference_constants():
    assert (K.TIGHTEN, K.TIGHTEN_ABS, K.STEER_ACTIVE, K.INF_BOUND) == (
        sf._TIGHTEN,
        sf._TIGHTEN_ABS,
        sf._STEER_ACTIVE,
        sf._INF,
    )


@pytest.mark.parametrize("name", sorted(GEOMETRIES))
@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_compiled_tick_matches_the_numpy_reference(name, setting):
    """Values at the checkpoints to ~1e-12 and rows to 1e-10 (rounding, on values of
        order 1, the rows are normalised to unit gradient), the same row set in the same order with
        the same owners, and the filtered commands to 1e-6 (absolute and relative: the QP solver
    passes the rows' rounding on, scaled), for N = 2, 5, 12 and 30."""
    geom = Geometry.from_circles(*GEOMETRIES[name])
    filt = SETTINGS[setting]
    rng = np.random.default_rng(zlib.crc32(f"{name}/{setting}".encode()))
    rows_seen = flips = cases = 0
    for n in (2, 5, 12, 30):
        law = make_law(geom, n=n)
        ctrl = Controller(geom, law.gains, ring(n))
        for rep in range(3):
            x, y, th, v, w = _crowded(geom, law.gains, n, rng)
            active = np.ones(n, bool) if rep == 0 else rng.uniform(size=n) < 0.7
            a = sf._Tick(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02, active)
            b = sf._CompiledTick(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02, active)
            # at the nominal commands, and at commands moved inside the box
            for vv, ww in ((v, w), (0.5 * v, -0.5 * w)):
                ea, eb = a.evaluate(vv, ww), b.evaluate(vv, ww)
                _close(ea["p"].real, eb["X"], 1e-12)
                _close(ea["p"].imag, eb["Y"], 1e-12)
                _close(ea["th"], eb["th"], 1e-12)
                for key in ("D", "C", "sD", "sC", "sP", "psi", "psiC"):
                    _close(ea[key], eb[key], 1e-11)
                for ra, rb in zip(a.worst_values(ea), b.worst_values(eb), strict=True):
                    _close(ra, rb, 1e-12)
                if not active.any():
                    continue
                (Ga, ha, oa), (Gsa, hsa, _) = a.build(ea)
                (Gb, hb, ob), (Gsb, hsb, _) = b.build(eb)
                assert np.array_equal(oa, ob)
                _close(Ga, Gb, 1e-10, 1e-10)
                _close(Gsa, Gsb, 1e-10, 1e-10)
                _close(ha, hb, 1e-10, 1e-10)
                _close(hsa, hsb, 1e-10, 1e-10)
                rows_seen += Ga.shape[0] + Gsa.shape[0]
            ra = sf._filter(sf._Tick, filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02, active)
            rb = sf._filter(sf._CompiledTick, filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02, active)
            cases += 1
            if not np.array_equal(ra.infeasible, rb.infeasible):
                # a slack solution (the QP infeasible): DAQP's verdicts on which rows needed a
                # slack are tolerance decisions on rows that differ by rounding, and the two
                # SQP paths part there; allowed rarely, and never for feasible QPs
                assert ra.infeasible.any() or rb.infeasible.any()
                flips += 1
                continue
            assert ra.iterations == rb.iterations
            for f in ("changed", "infeasible", "fallback"):
                assert np.array_equal(getattr(ra, f), getattr(rb, f)), f
            _close(ra.v, rb.v, 1e-6, 1e-6)
            _close(ra.omega, rb.omega, 1e-6, 1e-6)
            for f in ("D_filtered", "C_filtered", "P_filtered", "D_floor", "C_floor", "P_floor"):
                _close(getattr(ra, f), getattr(rb, f), 1e-6, 1e-6)
    assert rows_seen > 0  # the states were crowded enough for rows to exist
    assert flips <= cases // 4, f"{flips} of {cases} slack verdicts differ"


def test_filter_commands_runs_the_compiled_tick_by_default(monkeypatch):
    """``filter_commands`` uses the compiled tick unless ``safety_filter.COMPILED`` is off."""
    geom = Geometry.from_circles(*GEOMETRIES["paper"])
    law = make_law(geom, n=3)
    ctrl = Controller(geom, law.gains, ring(3))
    seen = []
    for cls in (sf._Tick, sf._CompiledTick):
        orig = cls.evaluate

        def spy(self, v, w, orig=orig, cls=cls):
            seen.append(cls)
            return orig(self, v, w)

        monkeypatch.setattr(cls, "evaluate", spy)
    args = ([0.0, 0.3, -0.3], [-1.0, -1.0, -1.0], [0.0, 0.0, 0.0], [0.1] * 3, [0.0] * 3, 0.02)
    sf.filter_commands(sf.SafetyFilter(), ctrl, KHEPERA4, *args)
    assert seen and set(seen) == {sf._CompiledTick}
    seen.clear()
    monkeypatch.setattr(sf, "COMPILED", False)
    sf.filter_commands(sf.SafetyFilter(), ctrl, KHEPERA4, *args)
    assert seen and set(seen) == {sf._Tick}


def test_unflagged_commands_pass_the_exact_check_when_the_sqp_gives_up():
    """One SQP round only (so that the stop fallback runs often), crowded rings of 12 and 30:
    whenever no QP needed a slack, the sent commands pass the exact check of the numpy
    reference at every checkpoint (a stop chain through every robot involved keeps every row),
    and robots are stopped only with the ``fallback`` flag."""
    geom = Geometry.from_circles(*GEOMETRIES["paper"])
    filt = sf.SafetyFilter(sqp_iterations=1)
    rng = np.random.default_rng(7)
    fell_back = 0
    for n in (12, 30):
        law = make_law(geom, n=n)
        ctrl = Controller(geom, law.gains, ring(n))
        for _ in range(20):
            x, y, th, v, w = _crowded(geom, law.gains, n, rng)
            r = sf.filter_commands(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02)
            if r.infeasible.any():
                continue
            tk = sf._Tick(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02, np.ones(n, bool))
            assert tk.evaluate(r.v, r.omega)["worst"] >= -sf._TOL
            fell_back += int(r.fallback.any())
            stop = (r.v == 0) & (r.omega == 0) & ((v != 0) | (w != 0))
            assert np.all(r.fallback[stop] | r.changed[stop])
    assert fell_back > 0  # the fallback did run
