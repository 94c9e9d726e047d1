"""The one compiled Radau IIA step (:mod:`mobius_formation.sim.engines._radau_step`).

Oracles: scipy's own ``Radau`` step (through the numpy reference
:class:`~mobius_formation.sim.engines.radau.BarrierRadau` on the numpy right-hand side and
Jacobian of :mod:`mobius_formation.model.dynamics`), step by step; and the same isolated agent
stepped as a one-agent chart system and as a multirate agent with zero neighbour input (two
kinds of the dispatch, two evaluation routines, one system).
"""

import numpy as np
import pytest

from mobius_formation import load_scenario
from mobius_formation.model.compiled import model
from mobius_formation.model.compiled.params import pack_params
from mobius_formation.model.dynamics import jac_transformed, margins_transformed, rhs_transformed
from mobius_formation.model.planes import to_transformed
from mobius_formation.sim.engines import _kernels as systems
from mobius_formation.sim.engines import _radau_step as step
from mobius_formation.sim.engines.compiled import slots as sl
from mobius_formation.sim.engines.radau import BarrierRadau


def test_step_slots_lead_both_tables():
    """The step indexes a run's table and an agent's row with the same constants."""
    n_f, n_i = len(sl.STEP_FLOAT_SLOTS), len(sl.STEP_INT_SLOTS)
    assert sl.FLOAT_SLOTS[:n_f] == sl.AGENT_FLOAT_SLOTS[:n_f] == sl.STEP_FLOAT_SLOTS
    assert sl.INT_SLOTS[:n_i] == sl.AGENT_INT_SLOTS[:n_i] == sl.STEP_INT_SLOTS
    for name in ("NFEV", "NJEV", "NLU", "N_NEWTON_FAIL", "N_REJ_BARRIER", "N_REJ_ERROR"):
        assert getattr(sl, "I_" + name) == getattr(sl, "A_" + name)
    assert sl.I_STATUS == sl.A_STATUS == 0
    assert len(set(sl.FLOAT_SLOTS)) == len(sl.FLOAT_SLOTS)
    assert len(set(sl.INT_SLOTS)) == len(sl.INT_SLOTS)


def _d(*shape, dtype=float):
    return np.zeros(shape, dtype=dtype)


def _ordinary_system(law, dense):
    par = pack_params(law, "transformed")
    indptr = np.ascontiguousarray(law.graph.indptr, dtype=np.int64)
    indices = np.ascontiguousarray(law.graph.indices, dtype=np.int64)
    n = indptr.size - 1
    m = 4 * n
    md, nb = (m, 1) if dense else (1, n)
    aux = _d(systems.NAUX, n)
    linear = systems.LINEAR_DENSE if dense else systems.LINEAR_BLOCK
    return step.system(
        step.KIND_ORDINARY, linear, 0, (par, indptr, indices), _d(1, dtype=bool), _d(1),
        step.Terms(aux, aux, _d(systems.NAUX, n)), step.Jacobian(_d(n, model.NJAC), _d(md, md)),
        step.lu_storage(md, md, nb), step.Window(_d(1), _d(4, 1), _d(3, 20)),
    )  # fmt: skip


@pytest.mark.parametrize("scenario", ["paper-sync", "paper-balancing"])
def test_ordinary_steps_follow_scipy_radau(scenario):
    """Dense Newton matrices: scipy's algorithm, so each accepted step is scipy's
    ``Radau.step`` on the numpy reference system: the same evaluation, Jacobian and LU counts,
    step sizes equal to the rounding of the error estimate (measured: <= 3e-8 relative over
    40 steps), states far inside the tolerance (measured <= 5e-9)."""
    p = load_scenario(scenario)
    r0, v0, th0 = p.initial_normalised()
    rho, s, g = to_transformed(p.geometry, r0, v0, th0)
    y0 = np.column_stack([rho.real, rho.imag, s, g]).ravel()
    rtol, atol, t_end = 1e-8, 1e-11, 50.0
    law = p.law

    def domain(yy):
        d, spr = margins_transformed(law, yy)
        return bool(np.all(d > 0.0) and np.all(spr < 1.0))

    ref = BarrierRadau(
        lambda t, yy: rhs_transformed(law, yy), 0.0, y0.copy(), t_end, domain=domain,
        rtol=rtol, atol=atol, jac=lambda t, yy: jac_transformed(law, yy),
    )  # fmt: skip
    sys = _ordinary_system(law, dense=True)
    m = y0.size
    ws = step.workspace(m)
    y, f, y_old, Z = y0.copy(), np.empty(m), np.zeros(m), np.zeros((3, m))
    st, ist = sl.new_state()
    assert step.radau_start(sys, ws, 0.0, t_end, y, f, rtol, atol, st, ist, True)
    assert st[sl.S_H_ABS] == pytest.approx(ref.h_abs, rel=1e-12)
    t = 0.0
    for _ in range(40):
        ref.step()
        ok, t = step.radau_step(sys, ws, t, t_end, y, f, y_old, Z, rtol, atol, st, ist)
        assert ok
        assert t == pytest.approx(ref.t, rel=1e-6)
        assert np.abs(y - ref.y).max() < 1e-7
        assert np.isfinite(y).all() and domain(y)
    assert ist[sl.I_N_REJ_BARRIER] == ref.barrier_rejections
    assert (ist[sl.I_NFEV], ist[sl.I_NJEV], ist[sl.I_NLU]) == (ref.nfev, ref.njev, ref.nlu)


def _lone_agent_y0():
    p = load_scenario("paper-balancing")
    r0, v0, th0 = p.initial_normalised()
    rho, s, g = to_transformed(p.geometry, r0, v0, th0)
    k = int(np.argmin(np.abs(rho)))  # any agent; its neighbours' influence switched off
    return p, np.array([rho[k].real, rho[k].imag, s[k], g[k]])


def test_agent_kind_and_chart_kind_step_the_same_lone_agent():
    """One agent without neighbours: as a one-agent chart system (``mixed_eval``, CSR
    without edges) and as a multirate agent whose interpolated neighbour input is zero
    (``agent_eval``), the first steps coincide (same arithmetic up to the neighbour sum 0)."""
    p, y0 = _lone_agent_y0()
    par = pack_params(p.law, "transformed")
    rtol, atol, t_end = 1e-8, 1e-11, 5.0
    no_edges = np.zeros(2, dtype=np.int64)

    def make(kind, wtab):
        return step.system(
            kind, systems.LINEAR_BLOCK, 0, (par, no_edges, no_edges[:0].copy()),
            _d(1, dtype=bool), np.ones(1),
            step.Terms(_d(model.NT, 1), _d(model.NT, 1), _d(model.NT, 1)),
            step.Jacobian(_d(1, 16), _d(1, 1)), step.lu_storage(1, 1, 1),
            step.Window(np.array([0.0, t_end]), wtab, _d(3, 20)),
        )  # fmt: skip

    # nodes 0, 1/2, 1 with their barycentric weights; zero neighbour input at each
    wtab = np.array([[0.0, 0.5, 1.0], [0.5, -1.0, 0.5], [0.0] * 3, [0.0] * 3])
    runs = []
    for sys in (make(step.KIND_CHART, _d(4, 1)), make(step.KIND_AGENT, wtab)):
        ws = step.workspace(4)
        y, f, y_old, Z = y0.copy(), np.empty(4), np.zeros(4), np.zeros((3, 4))
        st, ist = sl.new_state()
        assert step.radau_start(sys, ws, 0.0, t_end, y, f, rtol, atol, st, ist, True)
        out = [st[sl.S_H_ABS]]
        t = 0.0
        for _ in range(3):
            ok, t = step.radau_step(sys, ws, t, t_end, y, f, y_old, Z, rtol, atol, st, ist)
            assert ok
            out += [t, *y]
        runs.append((np.array(out), ist[sl.I_N_REJ_BARRIER] + ist[sl.I_N_REJ_ERROR]))
    (a, rej_a), (b, rej_b) = runs
    assert rej_a == rej_b == 0  # no rejection: the kinds' history rules coincide
    assert np.abs(a - b).max() <= 1e-13 * (1.0 + np.abs(a).max())
    assert a[1] > 0.0


def test_borrow_is_the_same_memory():
    """``borrow`` hands out the caller's arrays (writes land in them, slices of the views see
    them, nested tuples keep their shape and scalars), repeatedly."""
    from numba import njit

    @njit
    def touch(x, pair):
        xb, (a, k, b) = step.borrow((x, pair))
        for i in range(xb.shape[0]):
            xb[i] += 1.0
        row = b[1]
        row[0] -= 7.0
        return a.sum() + k + row.shape[0] + b[1, 0]

    x = np.arange(5.0)
    a = np.ones(3)
    b = np.zeros((2, 4))
    assert touch(x, (a, 2, b)) == 3.0 + 2 + 4 - 7.0
    for _ in range(9):
        touch(x, (a, 2, b))
    np.testing.assert_array_equal(x, np.arange(5.0) + 10.0)
    assert b[1, 0] == -70.0 and b.sum() == -70.0
