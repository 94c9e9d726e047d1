"""The compiled model (:mod:`mobius_formation.model.compiled.model` and the systems built on
it) against the readable numpy reference, over random states on every geometry class (both
nestings, both roots, both directions, concentric, shifted/rotated frames) and both planes.

Oracles: ``geometry.Geometry`` (f, f', g, g', f^-1, fence clearance), ``control`` (Theorem 1
and Theorems 3/4), ``dynamics`` (right-hand sides and analytic Jacobians), ``lyapunov``
(``V``), ``chart`` (mixed system, its Jacobian, the chart fence gap) -- all written
independently in numpy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import GEOMETRIES, make_law
from hypothesis import given, settings
from hypothesis import strategies as st

from mobius_formation.model.chart import (
    ChartModes,
    MixedTerms,
    chart_fence_gap,
    from_chart,
    jac_mixed,
    p_resolution,
    rhs_mixed,
    to_chart,
)
from mobius_formation.model.compiled import model
from mobius_formation.model.compiled.params import NPAR, PAR_FIELDS, pack_params
from mobius_formation.model.control import (
    ControlLaw,
    controls_original_plane,
    controls_transformed_plane,
)
from mobius_formation.model.dynamics import (
    jac_original,
    jac_transformed,
    rhs_original,
    rhs_transformed,
)
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.graphs import circulant, ring
from mobius_formation.model.lyapunov import lyapunov_V
from mobius_formation.model.planes import physical_to_normalised_state, to_original, to_transformed
from mobius_formation.model.problem import random_feasible_state
from mobius_formation.sim.engines import _chart_kernels as chart_kernels
from mobius_formation.sim.engines import _kernels as shared_step
from mobius_formation.sim.engines import _radau_step as radau_step
from mobius_formation.sim.engines.compiled import slots as sl

SEEDS = st.integers(0, 2**31 - 1)
NAMES = sorted(GEOMETRIES)
PLANES = ("original", "transformed")


def _geom(name: str) -> Geometry:
    return Geometry.from_circles(*GEOMETRIES[name])


def _law(name: str, K: float, n: int = 6, offsets: bool = False):
    graph = ring(n) if K < 0 else circulant(n, [1, 2])
    law = make_law(_geom(name), K=K, graph=graph)
    if offsets:  # offset synchronization: per-agent phase offsets packed after NPAR
        phi = np.random.default_rng(n).uniform(-np.pi, np.pi, n)
        law = ControlLaw(law.geometry, law.gains, law.graph, phi)
    return law


#: (K, phase offsets): synchronization, balancing, offset synchronization
LAWS = [(-0.04, False), (0.04, False), (-0.04, True)]


def _state(law, seed: int, plane: str, error_fraction=0.9):
    geom, gains = law.geometry, law.gains
    s0 = random_feasible_state(geom, gains, law.n, seed=seed, error_fraction=error_fraction)
    r, v, th = physical_to_normalised_state(geom, s0.x, s0.y, s0.v, s0.theta)
    if plane == "transformed":
        rho, s, g = to_transformed(geom, r, v, th)
        return np.column_stack([rho.real, rho.imag, s, g]).ravel()
    return np.column_stack([r.real, r.imag, v, th]).ravel()


def _csr(law):
    ip = np.ascontiguousarray(law.graph.indptr, dtype=np.int64)
    ix = np.ascontiguousarray(law.graph.indices, dtype=np.int64)
    return ip, ix


def test_parameter_layout_is_named():
    assert len(PAR_FIELDS) == NPAR == len(set(PAR_FIELDS))
    law = _law("paper", 0.04)
    par = pack_params(law, "transformed")
    g = law.geometry
    named = dict(zip(PAR_FIELDS, par, strict=True))
    assert named["alpha"] == g.alpha and named["sigma"] == g.sigma
    assert named["K"] == 0.04 and named["kappa1"] == 0.004
    assert named["plane"] == 1.0 and named["lambda_max"] == law.graph.lambda_max
    assert len(sl.FLOAT_SLOTS) == sl.N_FLOAT_SLOTS and len(sl.INT_SLOTS) == sl.N_INT_SLOTS


@pytest.mark.parametrize("name", [n for n in NAMES if n != "concentric"])
@settings(max_examples=15)
@given(seed=SEEDS)
def test_mobius_map_matches_geometry(name, seed):
    geom = _geom(name)
    rng = np.random.default_rng(seed)
    z = complex(*rng.uniform(-1.5, 1.5, 2))
    al = float(geom.alpha)
    rr, ri, fpr, fpi, gr, gi, gpr, gpi = model.mobius_map(z.real, z.imag, al)
    za = np.array([z])
    np.testing.assert_allclose(complex(rr, ri), geom.f(za)[0], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(complex(fpr, fpi), geom.f_prime(za)[0], rtol=1e-13)
    np.testing.assert_allclose(complex(gr, gi), geom.g(za)[0], rtol=1e-13)
    np.testing.assert_allclose(complex(gpr, gpi), geom.g_prime(za)[0], rtol=1e-13)
    w = geom.f(za)[0]
    zr, zi = model.mobius_inverse(w.real, w.imag, al)
    np.testing.assert_allclose(complex(zr, zi), z, rtol=1e-11, atol=1e-12)
    afp = model.mobius_inverse_derivative_abs(w.real, w.imag, al)
    np.testing.assert_allclose(afp, abs(geom.f_inv_prime(np.array([w]))[0]), rtol=1e-11)
    np.testing.assert_allclose(afp * abs(geom.f_prime(za)[0]), 1.0, rtol=1e-11)


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=10)
@given(seed=SEEDS)
def test_fence_clearance_matches_geometry(name, seed):
    law = _law(name, -0.04)
    geom = law.geometry
    par = pack_params(law, "transformed")
    y = _state(law, seed, "transformed").reshape(-1, 4)
    rho = y[:, 0] + 1j * y[:, 1]
    z = rho if geom.concentric else geom.f_inv(rho)
    ref = geom.fence_clearance(geom.to_physical(z))
    got = [model.image_clearance(w.real, w.imag, par) for w in rho]
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
    got_z = [model.fence_clearance(p.real, p.imag, par) for p in z]
    np.testing.assert_allclose(got_z, ref, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("plane", PLANES)
@pytest.mark.parametrize("K,offsets", LAWS)
@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=8)
@given(seed=SEEDS)
def test_shared_step_system_matches_dynamics(name, K, offsets, plane, seed):
    """Right-hand side, block Jacobian, assembled dense Jacobian and controls of the compiled
    shared-step system against ``dynamics`` and ``control``."""
    law = _law(name, K, offsets=offsets)
    n = law.n
    y = _state(law, seed, plane)
    par = pack_params(law, plane)
    ip, ix = _csr(law)
    f = np.empty(4 * n)
    jac = np.empty((n, model.NJAC))
    aux = np.empty((shared_step.NAUX, n))
    assert shared_step.eval_rhs(y, par, ip, ix, f, jac, True, aux)
    if plane == "original":
        rhs, jacf = rhs_original, jac_original
    else:
        rhs, jacf = rhs_transformed, jac_transformed
    f_ref = rhs(law, y)
    J_ref = jacf(law, y, sparse=False)
    scale_f = np.abs(f_ref).max()
    np.testing.assert_allclose(f, f_ref, rtol=1e-10, atol=1e-12 * scale_f)
    J = np.empty((4 * n, 4 * n))
    radau_step.assemble_dense_jacobian(jac, ip, ix, par, J)
    np.testing.assert_allclose(J, J_ref, rtol=1e-9, atol=1e-11 * np.abs(J_ref).max())
    # the transformed-plane law and its original-plane lift
    Y = y.reshape(n, 4)
    if plane == "original":
        r, v, th = Y[:, 0] + 1j * Y[:, 1], Y[:, 2], Y[:, 3]
        rho, s, gam = to_transformed(law.geometry, r, v, th)
        u, om = controls_original_plane(law, r, v, th)
        np.testing.assert_allclose(f[2::4], u, rtol=1e-10, atol=1e-12 * np.abs(u).max())
        np.testing.assert_allclose(f[3::4], om, rtol=1e-10, atol=1e-12 * np.abs(om).max())
    else:
        rho, s, gam = Y[:, 0] + 1j * Y[:, 1], Y[:, 2], Y[:, 3]
    nu, Om = controls_transformed_plane(law, rho, s, gam)
    np.testing.assert_allclose(aux[shared_step.AUX_NU], nu, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(aux[shared_step.AUX_OMEGA], Om, rtol=1e-10, atol=1e-14)
    # V and the fence clearance of the per-step diagnostics
    st_, ist_ = sl.new_state()
    st_[sl.S_MIN_D] = st_[sl.S_MIN_CLR] = 1e300
    st_[sl.S_V_PREV] = math.nan
    shared_step.observe(y, par, ip, aux, 1e-9, st_, ist_)
    V = float(lyapunov_V(law, rho, s, gam))
    assert st_[sl.S_V_FINAL] == pytest.approx(V, rel=1e-10, abs=1e-12)
    # the first observation fixes V0 and the tolerance; a second one at the same state counts
    # a step with no increase
    assert st_[sl.S_V0] == st_[sl.S_V_FINAL] and st_[sl.S_V_TOL] > 0
    assert ist_[sl.I_N_STEPS] == 0
    shared_step.observe(y, par, ip, aux, 1e-9, st_, ist_)
    assert ist_[sl.I_N_STEPS] == 1 and st_[sl.S_MAX_V_INC] == 0.0
    geom = law.geometry
    z = rho if geom.concentric else geom.f_inv(rho)
    assert st_[sl.S_MIN_CLR] == pytest.approx(
        geom.fence_clearance(geom.to_physical(z)).min(), rel=1e-9, abs=1e-12
    )


def _mixed_state(law, seed):
    """A transformed-plane state with about half the agents in their chart (some very deep)."""
    geom = law.geometry
    rng = np.random.default_rng(seed)
    Y = _state(law, seed, "transformed", error_fraction=0.95).reshape(-1, 4).copy()
    n = law.n
    mode = rng.random(n) < 0.5
    mode[rng.integers(n)] = True
    br = np.ones(n)
    for k in np.flatnonzero(mode):
        ell, beta, P, sk, c = to_chart(
            geom.delta_T, geom.sigma, complex(Y[k, 0], Y[k, 1]), Y[k, 2], Y[k, 3]
        )
        Y[k] = (ell - 30.0 * rng.random(), beta, 0.3 * P, sk)
        br[k] = c
    return Y.ravel(), ChartModes(mode, br)


@pytest.mark.parametrize("K,offsets", LAWS)
@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=8)
@given(seed=SEEDS)
def test_mixed_system_matches_chart(name, K, offsets, seed):
    """Mixed ordinary/chart right-hand side, dense and block Jacobian, V and the chart fence
    clearance against ``chart``, ``lyapunov`` and ``geometry``."""
    law = _law(name, K, offsets=offsets)
    n = law.n
    y, md = _mixed_state(law, seed)
    par = pack_params(law, "transformed")
    ip, ix = _csr(law)
    f = np.empty(4 * n)
    tm = np.empty((model.NT, n))
    J = np.empty((4 * n, 4 * n))
    jb = np.empty((n, 16))
    assert chart_kernels.mixed_eval(y, md.mode, md.branch, par, ip, ix, f, tm, True, True, J, jb)
    f_ref = rhs_mixed(law, y, md)
    J_ref = jac_mixed(law, y, md, sparse=False)
    np.testing.assert_allclose(f, f_ref, rtol=1e-10, atol=1e-13 * np.abs(f_ref).max())
    np.testing.assert_allclose(J, J_ref, rtol=1e-9, atol=1e-12 * np.abs(J_ref).max())
    chart_kernels.mixed_eval(y, md.mode, md.branch, par, ip, ix, f, tm, True, False, J, jb)
    for k in range(n):
        blk = J_ref[4 * k : 4 * k + 4, 4 * k : 4 * k + 4]
        np.testing.assert_allclose(
            jb[k].reshape(4, 4), blk, rtol=1e-9, atol=1e-12 * np.abs(J_ref).max()
        )
    # V with S from the log margins, and the clearance of chart agents (accurate gap)
    st_, ist_ = sl.new_state()
    st_[sl.S_MIN_LOG_D] = st_[sl.S_MIN_CLR] = math.inf
    st_[sl.S_V_PREV] = math.nan
    bt, bl = np.empty(1), np.empty(1)
    chart_kernels.observe_mixed(0.0, y, md.mode, md.branch, par, ip, tm, 1e-9, st_, ist_, bt, bl)
    t = MixedTerms(law, y, md)
    geom = law.geometry
    rho = t.rho.copy()
    for k in np.flatnonzero(md.mode):
        rho[k] = from_chart(geom.delta_T, geom.sigma, *y[4 * k : 4 * k + 4], md.branch[k])[0]
    V = float(lyapunov_V(law, rho, t.s, t.gam, log_D_ratio=t.log_D_ratio))
    assert st_[sl.S_V_FINAL] == pytest.approx(V, rel=1e-10, abs=1e-12)
    # the rounding floor of P (the Newton and error scales of the chart kinds)
    sp_ref = p_resolution(t)
    for k in range(n):
        sp = model.chart_p_resolution(
            md.branch[k], tm[model.TM_OMEGA, k], tm[model.TM_W, k], tm[model.TM_C, k],
            tm[model.TM_A, k], tm[model.TM_BB, k], par,
        )  # fmt: skip
        if md.mode[k]:
            assert sp == pytest.approx(sp_ref[k], rel=1e-9), k
    gap = chart_fence_gap(law, y, md)
    for k in range(n):
        got = chart_kernels.agent_clearance(y, 4 * k, k, md.mode[k], md.branch[k], par, tm)
        if md.mode[k] and np.isfinite(gap[k]):
            assert got == pytest.approx(gap[k], rel=1e-9, abs=1e-300)
        else:
            z = rho[k] if geom.concentric else geom.f_inv(np.array([rho[k]]))[0]
            ref = geom.fence_clearance(geom.to_physical(np.array([z])))[0]
            assert got == pytest.approx(ref, rel=1e-9, abs=1e-12)


@settings(max_examples=30)
@given(
    mk=st.booleans(),
    D=st.floats(1e-20, 1.0),
    ell=st.floats(-50.0, 0.0),
    P=st.floats(-1e3, 1e3),
)
def test_chart_switch_rule_is_the_reference_hysteresis(mk, D, ell, P):
    from mobius_formation.sim.engines.chart_radau import ENTER, LEAVE

    to = model.chart_switch(mk, D, ell, P, ENTER, LEAVE)
    if mk:
        leave = D > LEAVE or abs(math.exp(ell) * P) > 0.5
        assert to == (0 if leave else -1)
    else:
        assert to == (1 if D < ENTER else -1)


@pytest.mark.parametrize("name", NAMES)
def test_chart_round_trip_via_apply_switch(name):
    law = _law(name, -0.04)
    par = pack_params(law, "transformed")
    y = _state(law, 3, "transformed", error_fraction=0.99)
    y0 = y.copy()
    c = model.apply_switch(y, 0, 1, 1.0, par)
    ref = to_chart(law.geometry.delta_T, law.geometry.sigma, complex(y0[0], y0[1]), y0[2], y0[3])
    np.testing.assert_allclose(list(y[:4]) + [c], ref, rtol=1e-12, atol=1e-12)
    model.apply_switch(y, 0, 0, c, par)
    np.testing.assert_allclose(y[:2], y0[:2], atol=1e-12)
    assert np.angle(np.exp(1j * (y[3] - y0[3]))) == pytest.approx(0.0, abs=1e-10)


def test_original_state_round_trip_sanity():
    """The helpers above produce states the reference agrees are inside the domain."""
    law = _law("paper", 0.04)
    y = _state(law, 1, "original").reshape(-1, 4)
    rho, s, g = to_transformed(law.geometry, y[:, 0] + 1j * y[:, 1], y[:, 2], y[:, 3])
    r, v, th = to_original(law.geometry, rho, s, g)
    np.testing.assert_allclose(r, y[:, 0] + 1j * y[:, 1], atol=1e-12)
