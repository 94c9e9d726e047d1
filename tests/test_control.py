import json
from pathlib import Path

import numpy as np
import pytest
from conftest import make_law
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_reference import paper_controls, paper_rhs

from mobius_formation.model.control import (
    Controller,
    Gains,
    GainsError,
    controls_original_plane,
    controls_original_plane_theorem3,
    controls_transformed_plane,
)
from mobius_formation.model.dynamics import (
    jac_original,
    jac_transformed,
    rhs_original,
    rhs_transformed,
)
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.graphs import complete, ring, star
from mobius_formation.model.lyapunov import Vs_derivative_final, lyapunov_V
from mobius_formation.model.planes import to_original, to_transformed

VECTORS = json.loads((Path(__file__).parent / "data" / "controls_paper_geometry.json").read_text())


def paper_geometry():
    return Geometry.from_circles((0, 0), 1.0, (0.5, 0), np.sqrt(2.5))


@pytest.mark.parametrize("case", range(len(VECTORS["cases"])))
def test_independent_test_vectors(case):
    c = VECTORS["cases"][case]
    g = paper_geometry()
    assert g.delta_T == pytest.approx(VECTORS["geometry"]["delta_T"], rel=1e-12)
    law = make_law(g, K=c["K"])
    r = np.array(c["x"]) + 1j * np.array(c["y"])
    v, th = np.array(c["v"]), np.array(c["theta"])
    rho, s, gam = to_transformed(g, r, v, th)
    assert np.allclose(rho.real, c["rho_x"], atol=1e-13)
    assert np.allclose(rho.imag, c["rho_y"], atol=1e-13)
    assert np.allclose(s, c["s"], atol=1e-14)
    assert np.allclose(gam, c["gamma"], atol=1e-12)
    nu, Om = controls_transformed_plane(law, rho, s, gam)
    assert np.allclose(nu, c["nu"], rtol=1e-10, atol=1e-15)
    assert np.allclose(Om, c["Omega"], rtol=1e-10, atol=1e-14)
    u, w = controls_original_plane(law, r, v, th)
    assert np.allclose(u, c["u"], rtol=1e-10, atol=1e-15)
    assert np.allclose(w, c["omega"], rtol=1e-10, atol=1e-14)
    assert float(lyapunov_V(law, rho, s, gam)) == pytest.approx(c["V"], rel=1e-11)


def random_feasible(geom, n, seed, frac=0.95):
    """Random states inside W_delta, drawn in the transformed plane (normalised frame)."""
    rng = np.random.default_rng(seed)
    E = frac * geom.delta_T * np.sqrt(rng.uniform(size=n)) * np.exp(1j * rng.uniform(0, 7, n))
    gam = rng.uniform(-np.pi, np.pi, n)
    s = 0.06 + 0.06 * frac * rng.uniform(-1, 1, n)
    rho = E - 1j * geom.sigma * np.exp(1j * gam)
    return rho, s, gam


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.sampled_from([-0.04, 0.04, -1.0, 0.3]))
def test_theorem3_equals_theorem4_all_geometries(geometry, seed, K):
    law = make_law(geometry, K=K, n=6, graph=complete(6))
    rho, s, gam = random_feasible(geometry, 6, seed)
    r, v, th = to_original(geometry, rho, s, gam)
    u4, w4 = controls_original_plane(law, r, v, th)
    u3, w3 = controls_original_plane_theorem3(law, r, v, th)
    scale_u = np.max(np.abs(u4)) + 1e-12
    assert np.allclose(u3, u4, rtol=1e-8, atol=1e-10 * scale_u)
    assert np.allclose(w3, w4, rtol=1e-8, atol=1e-10 * (np.max(np.abs(w4)) + 1e-12))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.sampled_from([-0.04, 0.04, -0.5, 0.5]))
def test_against_literal_paper_equations(seed, K):
    for name in ("paper", "paper-large", "paper-cw", "lambda-negative", "keep-out"):
        from conftest import GEOMETRIES

        geom = Geometry.from_circles(*GEOMETRIES[name])
        law = make_law(geom, K=K, n=5, graph=star(5))
        rho, s, gam = random_feasible(geom, 5, seed)
        r, v, th = to_original(geom, rho, s, gam)
        u, w = controls_original_plane(law, r, v, th)
        g = law.gains
        ref = paper_controls(
            geom.alpha,
            geom.sigma,
            geom.delta_T,
            g.s_d,
            g.delta_S,
            g.kappa1,
            g.kappa2,
            g.K,
            law.graph.edges.tolist(),
            list(r),
            list(v),
            list(th),
        )
        assert np.allclose(u, ref[0], rtol=1e-9, atol=1e-12), name
        assert np.allclose(w, ref[1], rtol=1e-9, atol=1e-12), name


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.sampled_from([-0.04, 0.04, -0.4, 0.4]))
def test_lyapunov_derivative_by_finite_differences(geometry, seed, K):
    """dV/dt along the flow (central differences, in both planes) equals
    Vs_derivative_final and is <= 0."""
    law = make_law(geometry, K=K, n=5, graph=ring(5), kappa1=0.05)
    rho, s, gam = random_feasible(geometry, 5, seed, frac=0.8)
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
    # same through the original plane
    r, v, th = to_original(geometry, rho, s, gam)
    X = np.column_stack([r.real, r.imag, v, th]).ravel()
    G = rhs_original(law, X)

    def V_orig(Xv):
        Z = Xv.reshape(-1, 4)
        a, b, c = to_transformed(geometry, Z[:, 0] + 1j * Z[:, 1], Z[:, 2], Z[:, 3])
        return float(lyapunov_V(law, a, b, c))

    fd2 = (V_orig(X + h * G) - V_orig(X - h * G)) / (2 * h)
    assert fd2 == pytest.approx(exact, rel=1e-5, abs=1e-9)


def fd_jacobian(fun, y, h=1e-7):
    J = np.zeros((y.size, y.size))
    for i in range(y.size):
        e = np.zeros_like(y)
        e[i] = h * max(1.0, abs(y[i]))
        J[:, i] = (fun(y + e) - fun(y - e)) / (2 * e[i])
    return J


@pytest.mark.parametrize("K", [-0.04, 0.04])
def test_analytic_jacobians_match_finite_differences(geometry, K):
    law = make_law(geometry, K=K, n=5, graph=star(5))
    rho, s, gam = random_feasible(geometry, 5, 7, frac=0.9)
    Y = np.column_stack([rho.real, rho.imag, s, gam]).ravel()
    Jt = jac_transformed(law, Y)
    Jn = fd_jacobian(lambda y: rhs_transformed(law, y), Y)
    assert np.allclose(Jt, Jn, rtol=1e-5, atol=1e-6 * np.abs(Jt).max())
    r, v, th = to_original(geometry, rho, s, gam)
    X = np.column_stack([r.real, r.imag, v, th]).ravel()
    Jo = jac_original(law, X)
    Jn = fd_jacobian(lambda y: rhs_original(law, y), X)
    assert np.allclose(Jo, Jn, rtol=1e-5, atol=1e-6 * np.abs(Jo).max())
    # sparse assembly equals dense
    assert np.allclose(jac_original(law, X, sparse=True).toarray(), Jo)


def test_rhs_matches_literal_reference():
    geom = paper_geometry()
    law = make_law(geom, K=0.04)
    rho, s, gam = random_feasible(geom, 5, 3)
    r, v, th = to_original(geom, rho, s, gam)
    X = np.column_stack([r.real, r.imag, v, th]).ravel()
    g = law.gains
    params = (
        geom.alpha,
        geom.sigma,
        geom.delta_T,
        g.s_d,
        g.delta_S,
        g.kappa1,
        g.kappa2,
        g.K,
        law.graph.edges.tolist(),
    )
    assert np.allclose(rhs_original(law, X), paper_rhs(params, list(X)), rtol=1e-10, atol=1e-14)


def test_rhs_is_nan_outside_the_barrier():
    geom = paper_geometry()
    law = make_law(geom)
    rho, s, gam = random_feasible(geom, 5, 3)
    rho[2] += 2 * geom.delta_T  # |E_2| > delta_T
    Y = np.column_stack([rho.real, rho.imag, s, gam]).ravel()
    assert np.all(np.isnan(rhs_transformed(law, Y)))


def test_controller_physical_units_equal_normalised():
    """A similarity of the plane: the physical controller on a scaled, rotated, shifted
    scenario returns r_d * u and the same omega."""
    base = paper_geometry()
    law = make_law(base, K=0.04)
    rho, s, gam = random_feasible(base, 5, 11)
    r, v, th = to_original(base, rho, s, gam)
    u, w = controls_original_plane(law, r, v, th)
    c, scale, rot = 3.0 - 2.0j, 2.5, 0.7
    geom = Geometry.from_circles(c, scale, c + scale * 0.5 * np.exp(1j * rot), scale * np.sqrt(2.5))
    ctrl = Controller(geom, law.gains, law.graph)
    p = c + scale * np.exp(1j * rot) * r
    u2, w2 = ctrl(p.real, p.imag, scale * v, th + rot)
    assert np.allclose(u2, scale * u, rtol=1e-9, atol=1e-14)
    assert np.allclose(w2, w, rtol=1e-9, atol=1e-14)
    m = ctrl.margins(p.real, p.imag, scale * v, th + rot)
    assert np.all(m["D_ratio"] > 0) and np.all(m["fence_clearance_m"] > 0)


@pytest.mark.parametrize(
    "field,val",
    [("s_d", 0.0), ("delta_S", -1.0), ("kappa1", float("nan")), ("kappa2", float("inf"))],
)
def test_gains_errors_name_the_field(field, val):
    kw = dict(s_d=0.06, delta_S=0.06, kappa1=0.004, kappa2=10.0, K=0.04)
    kw[field] = val
    with pytest.raises(GainsError, match=f"control.{field}"):
        Gains(**kw)
