"""Baselines (mobius_formation.design.baselines) against independent oracles.

Oracles: the SPL law's known equilibria (a circle of radius v0/|omega0| about the beacon,
synchronised or balanced phases) in closed form and as the limit of an integration; the
closed-form CBF-QP against a QP solver (qpsolvers + DAQP) and the KKT conditions; the CBF
constraint against finite differences of h along the unicycle flow; the concentric shrink
radius R - |c_b - c_d| and the area lost in closed form; the metrics on an exact circular
motion.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mobius_formation import Gains, Geometry, InitialState, Problem, load_scenario
from mobius_formation.design.baselines import (
    CBFParams,
    SPLGains,
    cbf_constraints,
    compare,
    concentric_area_lost,
    concentric_fence_radius,
    concentric_problem,
    run_cbf,
    run_concentric,
    run_metrics,
    run_spl,
    solve_qp_2d,
    spl_center,
    spl_controls,
    unicycle_zoh_step,
)
from mobius_formation.model import graphs

PAPER = Geometry.from_circles(0.0, 1.0, 0.5, math.sqrt(2.5))


# ------------------------------------------------------------------------------ SPL law
def _on_circle(center, radius, phases, omega0):
    """Positions on the circle and tangent headings for motion at rate omega0."""
    p = center + radius * np.exp(1j * phases)
    theta = phases + math.copysign(math.pi / 2, omega0)
    return p, theta


@pytest.mark.parametrize("omega0", [0.25, -0.4])
def test_spl_synchronised_circle_is_an_equilibrium(omega0):
    g = SPLGains(omega0=omega0, v0=0.2, kappa=1.3, K=-0.1, k_v=0.05)
    center = 0.3 - 0.2j
    radius = g.v0 / abs(omega0)
    # synchronised: every agent at the same point, same heading
    p, th = _on_circle(center, radius, np.full(4, 0.7), omega0)
    u, w = spl_controls(g, graphs.ring(4), center, p, np.full(4, g.v0), th)
    np.testing.assert_allclose(u, 0.0, atol=1e-15)
    np.testing.assert_allclose(w, omega0, rtol=1e-13)
    # the circle centre of each agent is the beacon
    np.testing.assert_allclose(spl_center(g, p, th), center, atol=1e-14)


def test_spl_balanced_circle_is_an_equilibrium_on_a_ring():
    g = SPLGains(omega0=0.3, v0=0.15, kappa=1.0, K=0.2, k_v=0.05)
    n = 5
    phases = 2 * np.pi * np.arange(n) / n
    p, th = _on_circle(0.0, g.v0 / g.omega0, phases, g.omega0)
    # order along the ring does not matter for the equilibrium: tau_k = 0 when the ring's
    # neighbours are evenly spaced in phase; shuffle by a circulant relabelling (k -> 2k)
    perm = (2 * np.arange(n)) % n
    u, w = spl_controls(g, graphs.ring(n), 0.0, p[perm], np.full(n, g.v0), th[perm])
    np.testing.assert_allclose(u, 0.0, atol=1e-15)
    np.testing.assert_allclose(w, g.omega0, rtol=1e-12)
    assert abs(np.exp(1j * th).mean()) < 1e-14


def test_spl_off_circle_is_not_an_equilibrium():
    g = SPLGains(omega0=0.3, v0=0.15, kappa=1.0, K=-0.2, k_v=0.05)
    p, th = _on_circle(0.0, 1.2 * g.v0 / g.omega0, np.zeros(3), g.omega0)
    # heading 0.3 rad off the tangent: <p, e> != 0, so the turn rate must differ from omega0
    _, w = spl_controls(g, graphs.complete(3), 0.0, p, np.full(3, g.v0), th + 0.3)
    assert np.all(np.abs(w - g.omega0) > 1e-3)


def _free_problem(n=5, K=-0.04, t_final=400.0, seed=2):
    """A roomy geofence so that the SPL law converges without touching it."""
    geom = Geometry.from_circles(0.0, 1.0, 0.2, 6.0)
    gains = Gains(0.06, 0.06, 0.004, 10.0, K)
    rng = np.random.default_rng(seed)
    init = InitialState(
        rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n), rng.uniform(0.1, 0.3, n),
        rng.uniform(-np.pi, np.pi, n),
    )  # fmt: skip
    return Problem(
        geom,
        graphs.ring(n),
        gains,
        init,
        pattern="synchronization" if K < 0 else "balancing",
        t_final=t_final,
        samples=801,
    )


@pytest.mark.parametrize("K, target", [(-0.05, 1.0), (0.05, 0.0)])
def test_spl_converges_to_radius_speed_over_omega0_and_the_pattern(K, target):
    prob = _free_problem(K=K)
    # a circle of radius 0.8 m (not the scenario's orbit): v0 / |omega0| = 0.2 / 0.25
    g = SPLGains(omega0=0.25, v0=0.2, kappa=1.5, K=K, k_v=0.2)
    run = run_spl(prob, g)
    dist = np.abs(run.x[-1] + 1j * run.y[-1])
    np.testing.assert_allclose(dist, 0.8, atol=1e-5)
    np.testing.assert_allclose(run.v[-1], 0.2, atol=1e-6)
    assert abs(abs(np.exp(1j * run.theta[-1]).mean()) - target) < 1e-6
    assert run.status == "inside"


def test_spl_gains_from_paper_problem():
    prob = load_scenario("paper-sync")
    g = SPLGains.from_problem(prob)
    # sigma = alpha_s = 1/2: omega0 = s_d / |sigma| = 0.12 rad/s (the paper's Omega_k)
    assert g.omega0 == pytest.approx(0.12, rel=1e-12)
    assert g.v0 == pytest.approx(0.12, rel=1e-12)
    assert g.K == pytest.approx(-0.04 / 0.25, rel=1e-12)
    assert g.k_v == pytest.approx(10 * 0.06**2, rel=1e-12)


# ------------------------------------------------------------------------------ CBF-QP
def _random_qp(rng, n, m=2):
    x_nom = rng.normal(size=(n, 2))
    w = rng.uniform(0.1, 5.0, size=(n, 2))
    G = rng.normal(size=(n, m, 2))
    b = rng.normal(size=(n, m))
    return x_nom, w, G, b


@pytest.mark.parametrize("m", [1, 2, 5])
def test_qp_closed_form_matches_a_qp_solver(m):
    qpsolvers = pytest.importorskip("qpsolvers")
    if "daqp" not in qpsolvers.available_solvers:
        pytest.skip("DAQP not installed")
    rng = np.random.default_rng(7 + m)
    x_nom, w, G, b = _random_qp(rng, 400, m)
    x, ok = solve_qp_2d(x_nom, w, G, b)
    n_checked = 0
    for k in range(400):
        P = np.diag(2 * w[k])
        q = -2 * w[k] * x_nom[k]
        ref = qpsolvers.solve_qp(P, q, G[k], b[k], solver="daqp")
        if ref is None:
            assert not ok[k]
            continue
        assert ok[k]
        np.testing.assert_allclose(x[k], ref, rtol=1e-7, atol=1e-8)
        n_checked += 1
    assert n_checked > 150


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_qp_closed_form_satisfies_kkt(seed):
    rng = np.random.default_rng(seed)
    x_nom, w, G, b = _random_qp(rng, 1, 2)
    x, ok = solve_qp_2d(x_nom, w, G, b)
    if not ok[0]:
        # two half-planes in R^2 are disjoint only if their normals are opposite
        cos = G[0, 0] @ G[0, 1] / (np.linalg.norm(G[0, 0]) * np.linalg.norm(G[0, 1]))
        assert cos < -1 + 1e-6
        return
    slack = b[0] - G[0] @ x[0]
    assert np.all(slack >= -1e-9 * (1 + np.abs(b[0])))
    # stationarity: 2 W (x - x_nom) = -G^T lambda with lambda >= 0 on active constraints
    grad = 2 * w[0] * (x[0] - x_nom[0])
    active = np.abs(slack) <= 1e-9 * (1 + np.abs(b[0]))
    if not active.any():
        np.testing.assert_allclose(grad, 0.0, atol=1e-12)
        return
    lam, *_ = np.linalg.lstsq(G[0][active].T, -grad, rcond=None)
    np.testing.assert_allclose(G[0][active].T @ lam, -grad, atol=1e-7 * (1 + np.abs(grad).max()))
    assert np.all(lam >= -1e-7)


def test_qp_parallel_opposite_constraints_are_infeasible():
    G = np.array([[[1.0, 0.0], [-1.0, 0.0]]])
    b = np.array([[-1.0, -1.0]])  # x0 <= -1 and x0 >= 1
    x, ok = solve_qp_2d(np.zeros((1, 2)), np.ones(2), G, b)
    assert not ok[0]
    assert x[0, 0] == pytest.approx(-1.0)  # the fence constraint (row 0) alone


@pytest.mark.parametrize("geom", [PAPER, Geometry.from_circles(0.0, 1.0, 0.3, 0.4)])
def test_cbf_constraint_is_the_exponential_cbf_by_finite_differences(geom):
    rng = np.random.default_rng(3)
    prm = CBFParams(alpha1=0.7, alpha2=0.3, alpha_v=0.5, v_min_fraction=0.2)
    n = 6
    p = rng.uniform(-1.2, 1.2, n) + 1j * rng.uniform(-1.2, 1.2, n)
    v = rng.uniform(0.1, 0.5, n)
    th = rng.uniform(-np.pi, np.pi, n)
    u = rng.normal(size=n) * 0.1
    w = rng.normal(size=n) * 0.5
    sgn = 1.0 if geom.permitted_side_physical == "inside" else -1.0

    def h_at(t):  # h along the flow with constant inputs (exact unicycle solution by RK4)
        y = np.concatenate([p.real, p.imag, v, th])

        def f(y):
            return np.concatenate([y[2*n:3*n] * np.cos(y[3*n:]), y[2*n:3*n] * np.sin(y[3*n:]),
                                   u, w])  # fmt: skip

        steps = 200
        dt = t / steps
        for _ in range(steps):
            k1 = f(y)
            k2 = f(y + dt / 2 * k1)
            k3 = f(y + dt / 2 * k2)
            k4 = f(y + dt * k3)
            y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = y[:n] + 1j * y[n : 2 * n]
        return sgn * (geom.fence_radius**2 - np.abs(q - geom.fence_center) ** 2)

    e = 1e-3
    hm, h0, hp = h_at(-e), h_at(0.0), h_at(e)
    hd = (hp - hm) / (2 * e)
    hdd = (hp - 2 * h0 + hm) / e**2
    psi = hdd + (prm.alpha1 + prm.alpha2) * hd + prm.alpha1 * prm.alpha2 * h0
    G, b = cbf_constraints(geom, prm, 0.03, p, v, th)
    lhs = G[:, 0, 0] * u + G[:, 0, 1] * w - b[:, 0]  # <= 0  <=>  psi >= 0
    np.testing.assert_allclose(lhs, -psi, atol=1e-5)
    np.testing.assert_allclose(-G[:, 1, 0] * u + b[:, 1], u + 0.5 * (v - 0.03), atol=1e-15)


def test_zoh_step_is_the_exact_unicycle_motion():
    from scipy.integrate import solve_ivp

    rng = np.random.default_rng(0)
    n = 8
    p = rng.normal(size=n) + 1j * rng.normal(size=n)
    v = rng.uniform(0.1, 1, n)
    th = rng.uniform(-3, 3, n)
    u = rng.normal(size=n) * 0.1
    w = np.r_[rng.normal(size=n - 3), 0.0, 1e-4, 0.1]  # both branches of the closed form
    h = 0.4
    pn, vn, tn = unicycle_zoh_step(p, v, th, u, w, h)

    def f(_t, y):
        return np.r_[y[2 * n : 3 * n] * np.cos(y[3 * n :]), y[2 * n : 3 * n] * np.sin(y[3 * n :]),
                     u, w]  # fmt: skip

    sol = solve_ivp(f, (0, h), np.r_[p.real, p.imag, v, th], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(pn.real, sol.y[:n, -1], atol=1e-12)
    np.testing.assert_allclose(pn.imag, sol.y[n : 2 * n, -1], atol=1e-12)
    np.testing.assert_allclose(vn, v + u * h, rtol=1e-15)
    np.testing.assert_allclose(tn, th + w * h, rtol=1e-15)


# ------------------------------------------------------------------------------ concentric
@settings(max_examples=100, deadline=None)
@given(
    st.floats(-3, 3), st.floats(-3, 3), st.floats(0.2, 3.0), st.floats(0.0, 2 * np.pi),
    st.floats(0.05, 0.95), st.floats(0.05, 2.0),
)  # fmt: skip
def test_concentric_radius_is_R_minus_offset_for_a_geofence(cx, cy, r_d, phi, frac, extra):
    c_d = complex(cx, cy)
    d = frac * r_d
    R = r_d + d + extra * r_d
    geom = Geometry.from_circles(c_d, r_d, c_d + d * np.exp(1j * phi), R)
    Rc = concentric_fence_radius(geom)
    assert Rc == pytest.approx(R - d, rel=1e-12)
    # tangent to the true fence from inside: the clearance over the shrunk circle has
    # minimum 0 (at the point facing away from c_b) and is never negative
    ang = np.linspace(0, 2 * np.pi, 20001)
    clear = geom.fence_clearance(c_d + Rc * np.exp(1j * ang))
    assert clear.min() == pytest.approx(0.0, abs=1e-6 * R)
    assert clear.min() >= -1e-9 * R
    area = concentric_area_lost(geom)
    assert area["permitted_fraction_lost"] == pytest.approx(1 - (R - d) ** 2 / R**2, rel=1e-9)


def test_concentric_radius_keep_out_inside():
    geom = Geometry.from_circles(0.0, 2.0, 0.5, 0.7)
    assert concentric_fence_radius(geom) == pytest.approx(1.2)
    area = concentric_area_lost(geom)
    assert area["room_fraction_lost"] == pytest.approx((1.44 - 0.49) / (4 - 0.49))


def test_concentric_paper_geometry_numbers():
    area = concentric_area_lost(PAPER)
    R = math.sqrt(2.5)
    assert area["radius_m"] == pytest.approx(R - 0.5, rel=1e-14)
    assert area["permitted_fraction_lost"] == pytest.approx(1 - (R - 0.5) ** 2 / 2.5)
    assert area["room_fraction_lost"] == pytest.approx((2.5 - (R - 0.5) ** 2) / 1.5)
    prob = load_scenario("paper-sync")
    pc = concentric_problem(prob)
    assert pc.geometry.concentric
    assert pc.geometry.delta_T == pytest.approx(R - 0.5 - 1.0, rel=1e-12)
    assert pc.gains.s_d == pytest.approx(0.12)


def test_concentric_start_does_not_fit_on_the_paper_scenario():
    prob = load_scenario("paper-sync")
    run = run_concentric(prob)
    # every Table I position lies beyond R - d = 1.0811 m from the orbit centre
    radii = np.abs(prob.initial.x + 1j * prob.initial.y)
    assert np.all(radii > math.sqrt(2.5) - 0.5)
    assert run.status == "start_does_not_fit"
    assert run.metrics["agents_inside_shrunk_fence"] == 0
    assert not run.ran


def test_concentric_runs_when_the_start_fits():
    prob = _free_problem(K=-0.04, t_final=20.0)
    geom = Geometry.from_circles(0.0, 1.0, 0.1, 1.5)
    gains = Gains(0.06, 0.06, 0.004, 10.0, -0.04)
    pc_try = prob.replace(geometry=geom, gains=gains)
    # start on the orbit, tangent, at the speed the concentric design asks for
    sc = abs(geom.sigma)
    phases = np.linspace(0, 1, 5)
    init = InitialState(np.cos(phases), np.sin(phases), np.full(5, 0.06 / sc), phases + np.pi / 2)
    run = run_concentric(pc_try.replace(initial=init))
    assert run.ran and run.status == "inside"
    assert run.metrics["min_fence_clearance_m"] > 0.3


# ------------------------------------------------------------------------------ metrics, runs
def test_metrics_on_an_exact_circular_motion():
    geom = PAPER
    t = np.linspace(0, 50, 5001)
    w0 = 0.12
    phases = np.array([0.0, 2.0])
    ang = phases[None, :] + w0 * t[:, None]
    x, y = np.cos(ang), np.sin(ang)
    u = np.zeros_like(x)
    om = np.full_like(x, w0)
    m = run_metrics(geom, t, x, y, u, om, ang + np.pi / 2, 0.0, 50.0, q_tol=0.6)
    # closest point of |p| = 1 to |z - 1/2| = sqrt(5/2): R - (d + r_d)
    assert m["min_fence_clearance_m"] == pytest.approx(math.sqrt(2.5) - 1.5, abs=1e-6)
    assert m["control_effort"] == pytest.approx(2 * w0**2 * 50, rel=1e-12)
    assert m["peak_abs_omega"] == pytest.approx(w0)
    assert m["time_to_converge"] == 0.0
    assert not m["left_geofence"]


def test_spl_leaves_and_cbf_keeps_the_paper_geofence():
    prob = load_scenario("paper-sync").replace(t_final=60.0, samples=601)
    spl = run_spl(prob)
    cbf = run_cbf(prob)
    assert spl.status == "left_geofence"
    assert spl.metrics["min_fence_clearance_m"] < -0.5
    assert cbf.metrics["min_fence_clearance_m"] > 0
    assert cbf.metrics["qp_infeasible_samples"] == 0
    assert cbf.metrics["start_in_cbf_safe_set"] == 5
    # forward motion kept by the speed-floor CBF
    assert cbf.v.min() > 0


def test_compare_rows_and_markdown():
    prob = load_scenario("paper-sync").replace(t_final=10.0, samples=101)
    comp = compare(prob, ("spl", "concentric", "cbf"))
    rows = comp.rows()
    assert [r["method"] for r in rows] == ["spl", "concentric", "cbf"]
    md = comp.to_markdown()
    assert "start_does_not_fit" in md and "left_geofence" in md
    fig = comp.plot()
    assert len(fig.axes) == 3
    with pytest.raises(ValueError, match="methods"):
        compare(prob, ("nope",))


def test_cli_compare(tmp_path):
    from mobius_formation.cli.core import app

    res = CliRunner().invoke(
        app,
        ["compare", "paper-sync", "-m", "spl", "-m", "concentric", "--t-final", "5",
         "--samples", "51", "--out", str(tmp_path)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "left_geofence" in res.output
    for f in ("compare.csv", "compare.md", "compare.json", "compare.png"):
        assert (tmp_path / f).exists()
    bad = CliRunner().invoke(app, ["compare", "paper-sync", "-m", "pid"])
    assert bad.exit_code == 2
