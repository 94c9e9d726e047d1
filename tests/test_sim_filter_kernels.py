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
            if not np.array_equal(ra.fallback, rb.fallback):
                # the stop fallback (no SQP round passed the check): which robots it stops is a
                # chain of threshold decisions (rows at -_TOL, "beats the best so far") on values
                # that differ by rounding (seen on an AMD EPYC at N = 30).  Allowed rarely, and
                # only when both results are certified alike
                assert ra.fallback.any() or rb.fallback.any()
                assert not ra.infeasible.any() and not rb.infeasible.any()
                for r in (ra, rb):
                    assert (r.D_filtered >= r.D_floor - 1e-9).all()
                    assert (r.C_filtered >= r.C_floor - 1e-9).all()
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
    assert flips <= cases // 4, f"{flips} of {cases} slack or fallback verdicts differ"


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


def _one_round_crowds(seed):
    """Crowded rings of 12 and 30 robots (20 states each) filtered with one SQP round only (so
    that the stop fallback runs often): yields ``(n, tick, (x, y, th, v, w), result)`` for the
    states whose sent command needed no slack, ``tick`` the numpy reference's rows."""
    geom = Geometry.from_circles(*GEOMETRIES["paper"])
    filt = sf.SafetyFilter(sqp_iterations=1)
    rng = np.random.default_rng(seed)
    for n in (12, 30):
        law = make_law(geom, n=n)
        ctrl = Controller(geom, law.gains, ring(n))
        for _ in range(20):
            x, y, th, v, w = _crowded(geom, law.gains, n, rng)
            r = sf.filter_commands(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02)
            if r.infeasible.any():
                continue
            tk = sf._Tick(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02, np.ones(n, bool))
            yield n, tk, (x, y, th, v, w), r


def test_unflagged_commands_pass_the_exact_check_when_the_sqp_gives_up():
    """One SQP round only (so that the stop fallback runs often), crowded rings of 12 and 30:
    whenever no QP needed a slack, the sent commands pass the exact check of the numpy
    reference at every checkpoint (a stop chain through every robot involved keeps every row),
    and robots are stopped only with the ``fallback`` flag."""
    fell_back = 0
    for _, tk, (_, _, _, v, w), r in _one_round_crowds(7):
        assert tk.evaluate(r.v, r.omega)["worst"] >= -sf._TOL
        fell_back += int(r.fallback.any())
        stop = (r.v == 0) & (r.omega == 0) & ((v != 0) | (w != 0))
        assert np.all(r.fallback[stop] | r.changed[stop])
    assert fell_back > 0  # the fallback did run


def _clusters(geom, gains, sizes, rng, apart=0.8):
    """Crowded clusters (:func:`_crowded`) of the given sizes, every two at least ``apart`` [m]
    apart (redrawn until they are)."""
    for _ in range(200):
        parts = [_crowded(geom, gains, m, rng) for m in sizes]
        p = [a[0] + 1j * a[1] for a in parts]
        if all(
            np.abs(p[i][:, None] - p[j][None, :]).min() > apart
            for i in range(len(p))
            for j in range(i + 1, len(p))
        ):
            return parts
    raise AssertionError("no far-apart clusters drawn")


@pytest.mark.parametrize("setting", ["default", "latency-horizon"])
def test_split_qp_equals_the_whole_qp(monkeypatch, setting):
    """One QP of a tick solved per independent group (``safety_filter.SPLIT``) and as one QP
    over every active robot, at the nominal commands and at the first solution, over random
    states of crowded clusters (N = 6 to 40, some robots inactive), rows from the compiled
    tick and from the numpy reference: where the solver finds both feasible, the same
    solution (to 1e-6: the optimum is the same, the solver's path is not) and no slack.  A
    group found infeasible makes the whole QP infeasible too.  Where only the whole QP is
    found infeasible (the solver's verdict on the larger, more degenerate problem: seen on
    these states), the split solution meets every exact row to the tightening, so the whole
    QP was feasible."""
    monkeypatch.setattr(sf, "SPLIT_MIN_ROBOTS", 2)
    geom = Geometry.from_circles(*GEOMETRIES["paper"])
    filt = SETTINGS[setting]
    rng = np.random.default_rng(zlib.crc32(f"split/{setting}".encode()))
    failed = []
    orig = sf._daqp

    def spy(*args):
        z = orig(*args)
        failed.append(z is None)
        return z

    monkeypatch.setattr(sf, "_daqp", spy)
    same = whole_only = multi = 0
    for sizes in ((3, 3), (5, 4, 3), (8, 8), (12, 6, 6), (10, 10, 10, 10)):
        n = sum(sizes)
        law = make_law(geom, n=n)
        ctrl = Controller(geom, law.gains, ring(n))
        for rep in range(3):
            parts = _clusters(geom, law.gains, sizes, rng, apart=0.25 if rep else 0.4)
            x, y, th, v, w = (np.concatenate(a) for a in zip(*parts, strict=True))
            active = np.ones(n, bool) if rep < 2 else rng.uniform(size=n) < 0.8
            for cls in (sf._CompiledTick, sf._Tick):
                tk = cls(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02, active)
                M = tk.idx.size
                wts = np.tile([filt.weight_v, filt.weight_omega], M)
                ev = tk.evaluate(v, w)
                for _ in range(2):
                    (G, h, owner), (Gs, hs, _) = tk.build(ev)
                    A, bu, bl, soft, _, R, S = (
                        tk.rows(ev)
                        if cls is sf._CompiledTick
                        else _reference_matrix(tk, G, h, Gs, hs)
                    )
                    znom = tk.znom if cls is sf._CompiledTick else _znom(tk)
                    out = {}
                    for split in (True, False):
                        monkeypatch.setattr(sf, "SPLIT", split)
                        failed.clear()
                        z, slack = sf._solve_groups(filt, 2.0 * wts, -2.0 * wts * znom, znom,
                                                    A.copy(), bu.copy(), bl, soft.copy(), owner,
                                                    R, S, n)  # fmt: skip
                        out[split] = (z, slack, any(failed))
                    (zs, ss, fs), (zw, sw, fw) = out[True], out[False]
                    dense = K.qp_groups(np.ascontiguousarray(A))
                    groups = np.unique(dense[2][:R])
                    if cls is sf._CompiledTick:  # the groups from the sparse rows: the same
                        cols, vals = tk._rows(ev)[7:]
                        sp = K.qp_groups_sparse(cols, vals, M)
                        assert sp[0] == dense[0]
                        np.testing.assert_array_equal(sp[1], dense[1])
                        np.testing.assert_array_equal(sp[2], dense[2])
                    multi += int(groups.size >= 2)
                    if not fs and not fw:
                        np.testing.assert_allclose(zs, zw, rtol=1e-6, atol=1e-6)
                        assert not ss.any() and not sw.any()
                        same += 1
                    elif fs:
                        assert fw  # a group infeasible: so is the whole
                    else:
                        assert (A[:R] @ zs - bu[2 * M : 2 * M + R]).max() <= 1e-9
                        whole_only += 1
                    vv, ww = tk.solve(ev)[:2]
                    ev = tk.evaluate(vv, ww)
    assert multi >= 10, f"only {multi} QPs split into several groups with rows"
    assert same >= 4 * whole_only and same >= 10, (same, whole_only)


def _reference_matrix(tk, G, h, Gs, hs):
    """The QP of the numpy reference's ``solve`` in DAQP's layout."""
    prof = tk.profile
    M = tk.idx.size
    half = 0.5 * prof.wheel_base_m
    Gw = np.zeros((2 * M, 2 * M))
    e = 2 * np.arange(M)
    Gw[e, e] = Gw[e + 1, e] = 1.0
    Gw[e, e + 1], Gw[e + 1, e + 1] = half, -half
    R, S = G.shape[0], Gs.shape[0]
    A = np.vstack([G, Gs, Gw])
    bu = np.concatenate([tk.ub.reshape(-1), h, hs, np.full(2 * M, prof.wheel_speed_max)])
    bl = np.concatenate([tk.lb.reshape(-1), np.full(R + S + 2 * M, -sf._INF)])
    soft = np.zeros(bu.size, dtype=np.intc)
    soft[2 * M + R : 2 * M + R + S] = 8
    return A, bu, bl, soft, None, R, S


def _znom(tk):
    idx = tk.idx
    return np.stack([tk.v_nom[idx], np.clip(tk.w_nom[idx], tk.lb[:, 1], tk.ub[:, 1])], 1).ravel()


def test_far_apart_groups_are_solved_as_separate_qps(monkeypatch):
    """Two crowded clusters of 8 robots, over 0.8 m apart (no pair or steering row between
    them): every solver call holds the variables of one cluster only, each cluster's QP is
    solved (at least one call each), and each cluster's commands are those of the same
    QP solved for that cluster alone (the same rows: the solution to the last bit)."""
    monkeypatch.setattr(sf, "SPLIT_MIN_ROBOTS", 2)
    geom = Geometry.from_circles(*GEOMETRIES["paper"])
    filt = sf.SafetyFilter()
    rng = np.random.default_rng(11)
    law = make_law(geom, n=16)
    ctrl = Controller(geom, law.gains, ring(16))
    calls = []
    orig = sf._daqp

    def spy(H, f, A, *args):
        calls.append(f.size)  # the number of variables
        return orig(H, f, A, *args)

    monkeypatch.setattr(sf, "_daqp", spy)
    checked = 0
    for _ in range(6):
        (a, b) = _clusters(geom, law.gains, (8, 8), rng)
        x, y, th, v, w = (np.concatenate(p) for p in zip(a, b, strict=True))
        tk = sf._CompiledTick(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02, np.ones(16, bool))
        ev = tk.evaluate(v, w)
        calls.clear()
        vv, ww, _ = tk.solve(ev)
        assert calls and max(calls) <= 16  # never both clusters' 2 x 8 variables at once
        alone = []
        for part in (a, b):
            t1 = sf._CompiledTick(filt, ctrl, KHEPERA4, *part, 0.02, np.ones(8, bool))
            e1 = t1.evaluate(part[3], part[4])
            ok = e1["worst"] >= 0 and min(e1["psi"].min(initial=np.inf),
                                          e1["psiC"].min(initial=np.inf)) >= 0  # fmt: skip
            alone.append((t1.solve(e1)[:2], ok))
        if alone[0][1] or alone[1][1]:
            continue  # a cluster needs no QP: not this test's case
        assert len(calls) >= 2 and set(calls) == {16}  # each cluster solved, on its own
        np.testing.assert_array_equal(vv[:8], alone[0][0][0])
        np.testing.assert_array_equal(ww[:8], alone[0][0][1])
        np.testing.assert_array_equal(vv[8:], alone[1][0][0])
        np.testing.assert_array_equal(ww[8:], alone[1][0][1])
        checked += 1
    assert checked >= 2


def test_stop_fallback_keeps_a_turn_in_place_that_passes_the_check():
    """The stop fallback stops a robot's forward speed first and gives it its nominal turn rate;
    only a robot whose rows that turn in place still violates is stopped outright.  Over the
    crowded rings of the test above (one SQP round), wherever a robot is sent ``v = 0`` with a
    turn rate kept, its position over the tick is that of a full stop, so its pair distances and
    fence clearance equal those of the same command with ``omega = 0`` (a second formulation,
    the exact rows of the numpy reference), and the whole command passes the exact check."""
    turning = 0
    for _, tk, (_, _, _, _, w), r in _one_round_crowds(11):
        sent = tk.evaluate(r.v, r.omega)
        assert sent["worst"] >= -sf._TOL
        keep = r.fallback & (r.v == 0) & (r.omega != 0)
        if not keep.any():
            continue
        turning += int(keep.sum())
        assert np.array_equal(r.omega[keep], w[keep])  # the nominal turn rate
        still = tk.evaluate(r.v, np.where(keep, 0.0, r.omega))
        np.testing.assert_allclose(sent["sC"][keep], still["sC"][keep], atol=1e-12)
        both = keep[tk.pi] & keep[tk.pj]
        np.testing.assert_allclose(sent["sP"][both], still["sP"][both], atol=1e-12)
    assert turning > 0  # some fallback kept a turn in place
