import numpy as np
import pytest

from mobius_formation import check_feasibility, load_scenario
from mobius_formation.model.graphs import path, ring
from mobius_formation.model.lyapunov import lyapunov_V, post_design_bounds
from mobius_formation.model.planes import to_transformed
from mobius_formation.model.problem import InitialState

# Table II (table_parameter_comparision): |E_k(0)|, |s~_k(0)| (transformed plane) and
# |n_k|, |h_k| (the same quantities by the original-plane formulas), as printed.
TABLE_II = [
    (0.0385, 0.004, 0.0383, 0.0032),
    (0.0639, 0.028, 0.0641, 0.0272),
    (0.0688, 0.003, 0.0686, 0.0030),
    (0.0645, 0.026, 0.0643, 0.0258),
    (0.0426, 0.018, 0.0428, 0.0184),
]


def test_table_II_to_printed_precision():
    """Both printed columns are the same quantity; they differ by the paper's rounding (up to
    ~3e-3, NOTES.md).  A computed value must lie within that spread (plus half a unit of the
    last printed digit) of both columns; agent 2 (index 1) is off by ~1.5e-3 in |E|, as its
    printed Table I state is (NOTES.md)."""
    rep = check_feasibility(load_scenario("paper-balancing"))
    assert rep.ok
    for a, (E_t, s_t, n_o, h_o) in zip(rep.agents, TABLE_II, strict=True):
        assert a["abs_E0"] == pytest.approx(a["abs_n0"], abs=1e-12)  # same quantity
        assert a["abs_s_err0"] == pytest.approx(a["abs_h0"], abs=1e-12)
        spread_E = abs(E_t - n_o) + 5e-5 + (1.5e-3 if a["agent"] == 1 else 0)
        spread_s = abs(s_t - h_o) + 5e-4
        assert abs(a["abs_E0"] - E_t) <= spread_E and abs(a["abs_E0"] - n_o) <= spread_E
        assert abs(a["abs_s_err0"] - s_t) <= spread_s
        assert abs(a["abs_h0"] - h_o) <= 5e-5 + (1e-4 if a["agent"] == 1 else 0)
        assert a["feasible"]
        assert a["abs_E0"] < 0.132456 and a["abs_s_err0"] < 0.06


def test_post_design_bounds_are_consistent():
    p = load_scenario("paper-sync")
    rep = check_feasibility(p)
    b = rep.bounds
    r, v, th = p.initial_normalised()
    rho, s, g = to_transformed(p.geometry, r, v, th)
    assert rep.V0 == pytest.approx(float(lyapunov_V(p.law, rho, s, g)))
    # margin bound in log form: ln(D/delta_T^2) >= -2 V0 / kappa1
    assert b["log_min_D_ratio"] == pytest.approx(-2 * rep.V0 / 0.004)
    assert b["s_range"][0] > 0  # Corollary 1: positive speeds
    # the original-plane disc of eq. position_bound_original_plane_sync is f^-1(|w| <= eta+):
    # check by mapping points of |w| = eta+ back
    geom = p.geometry
    w = b["eta_plus"] * np.exp(1j * np.linspace(0, 2 * np.pi, 100))
    z = geom.f_inv(w)
    c = complex(*b["orbit_disc"]["center"])
    assert np.allclose(np.abs(z - c), b["orbit_disc"]["radius"], rtol=1e-9)
    # with c_s = 1 (underflow of 1 - c^2) the bounds reduce to the barrier band itself
    assert b["E_max"] == pytest.approx(geom.delta_T)


def test_bounds_with_gentle_gains():
    p = load_scenario("gentle-balancing")
    rep = check_feasibility(p)
    b = post_design_bounds(p.law, rep.V0)
    assert b["c"] < 1
    assert b["E_max"] < p.geometry.delta_T
    lo, hi = b["rho_abs_range"]
    assert p.geometry.image_orbit_radius - b["E_max"] == pytest.approx(lo)
    assert p.geometry.image_orbit_radius + b["E_max"] == pytest.approx(hi)


def test_every_violation_is_listed():
    p = load_scenario("paper-balancing")
    bad = InitialState(
        np.array([1.25, 3.0, -0.65, 0.75, 1.0]),
        np.array([0.0, 0.0, -0.9, -1.1, -0.75]),
        np.array([0.4, 0.1, 0.1, 0.2, -0.5]),
        np.radians([90.0, -15.0, 140.0, 25.0, 50.0]),
    )
    rep = check_feasibility(p.replace(initial=bad, graph=path(5)))
    assert not rep.ok
    text = "\n".join(rep.violations)
    assert "agents[1]: starts outside the permitted region" in text
    assert "agents[4]: v0 = -0.5" in text
    assert "agents[2]: |E_k(0)|" in text  # heading reversed: outside W_delta
    assert "graph: balancing is guaranteed only on circulant graphs" in text
    assert rep.V0 is None


def test_noncirculant_balancing_opt_in_and_sync_sign():
    p = load_scenario("paper-balancing").replace(graph=path(5), allow_noncirculant_balancing=True)
    rep = check_feasibility(p)
    assert rep.ok and any("circulant" in w for w in rep.warnings)
    from mobius_formation.model.control import Gains

    q = load_scenario("paper-sync").replace(
        gains=Gains(0.06, 0.07, 0.004, 10.0, 0.04), graph=ring(5)
    )
    rep = check_feasibility(q)
    text = "\n".join(rep.violations)
    assert "control.K: synchronization needs K < 0" in text
    assert "Corollary 1 needs s_d >= delta_S" in text


def test_orbit_fence_clearance_closed_form_and_body_messages():
    """Geofence nesting: the orbit's closest point to C' is at R - (|c_f - c_d| + r_d) on the
    side away from the fence centre (closed form; the paper's circles: sqrt(5/2) - 1.5)."""
    import dataclasses

    from mobius_formation.analysis.feasibility import orbit_body_messages, orbit_fence_clearance
    from mobius_formation.config.robots import KHEPERA4

    p = load_scenario("paper-sync")
    gap, ang = orbit_fence_clearance(p.geometry)
    assert gap == pytest.approx(np.sqrt(5 / 2) - 1.5, abs=1e-6)
    assert ang == pytest.approx(np.pi, abs=np.pi / 2048)
    # Khepera IV (0.07 m): the body clears C' by 0.0111 m < 0.02 m -> a warning, GO otherwise
    v, w = orbit_body_messages(p.geometry, KHEPERA4)
    assert v == [] and len(w) == 1 and "0.01114 m" in w[0]
    rep = check_feasibility(p, robot=KHEPERA4)
    assert rep.ok and any("clears it by only" in x for x in rep.warnings)
    assert not any("clears it by only" in x for x in check_feasibility(p).warnings)
    big = dataclasses.replace(KHEPERA4, name="big", radius_m=0.09)
    rep = check_feasibility(p, robot=big)
    assert not rep.ok and any("body over the line" in x for x in rep.violations)
    small = dataclasses.replace(KHEPERA4, name="small", radius_m=0.05)
    assert orbit_body_messages(p.geometry, small) == ([], [])
