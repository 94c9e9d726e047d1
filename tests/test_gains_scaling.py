"""feasibility.gains_scaling: what the gains mean in this geometry; warnings that come true."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mobius_formation import load_scenario, simulate
from mobius_formation.analysis.feasibility import check_feasibility, gains_scaling
from mobius_formation.cli.core import app

OFFSET = """
name = "offset-fence"
[geometry]
orbit_center = [3.0, 2.0]
orbit_radius = 0.8
fence_center = [3.4, 2.1]
fence_radius = 2.0
[graph]
kind = "ring"
[control]
pattern = "synchronization"
s_d = 0.06
delta_S = 0.06
kappa1 = 0.004
kappa2 = 10.0
K = -0.04
[agents]
random = { count = 5, seed = 3 }
[simulation]
t_final = 400.0
samples = 2001
"""


@pytest.fixture()
def offset(tmp_path):
    path = tmp_path / "offset.toml"
    path.write_text(OFFSET)
    return path


def test_paper_geometry_in_closed_form():
    # alpha = 1/2: |f'| = |alpha (1 - alpha^2)| / |1 + alpha z|^2 ranges over 3/8 / (9/4, 1/4)
    sc = gains_scaling(load_scenario("paper-sync"), v_max=0.5)
    assert sc["speed_on_orbit_m_s"] == pytest.approx([0.06 / 1.5, 0.06 / (1 / 6)], rel=1e-9)
    assert sc["speed_band_m_s"] == pytest.approx([0.0, 0.12 * 6], abs=1e-12)
    assert sc["metres_per_unit_E"] == pytest.approx([2 / 3, 6.0], rel=1e-9)
    assert sc["orbit_period_s"] == pytest.approx(2 * math.pi * 0.5 / 0.06)
    # nu = -(delta_S^2 - s~^2)(kappa1 B + kappa2 s~): d nu / d s~ = -kappa2 delta_S^2 at s~ = 0
    assert sc["tau_speed_s"] == pytest.approx(1 / (10 * 0.06**2))
    assert sc["tau_barrier_s"] == pytest.approx(2 * 0.132455532**2 / 0.004, rel=1e-6)
    lmax = 2 * (1 - math.cos(4 * math.pi / 5))  # ring of 5
    assert sc["phase_rate_per_s"] == pytest.approx(0.04 * lmax / 0.25, rel=1e-9)
    assert any("0.72 m/s" in w and "0.5 m/s" in w for w in sc["warnings"])


@given(kappa1=st.floats(1e-3, 0.2), K=st.floats(0.005, 0.5), s_d=st.floats(0.02, 0.2))
def test_slow_mode_matches_the_first_order_closed_form(kappa1, K, s_d):
    """``tau_orbit_slow_s`` against the first-order root of ``s^3 + (a + c) s^2 + w0^2 s +
    w0^2 c`` near ``i w0``, ``a w0^2 / (2 (w0^2 + (a + c)^2))``, where that is accurate."""
    from mobius_formation.model.control import Gains

    p = load_scenario("paper-sync")
    p = p.replace(gains=Gains(s_d, s_d, kappa1, 10.0, -K))
    g = p.geometry
    a, w0 = kappa1 / g.delta_T**2, s_d / abs(g.sigma)
    c = K * p.graph.lambda_max / g.sigma**2
    if a * w0 / (w0**2 + (a + c) ** 2) > 0.02:
        return
    rate = a * w0**2 / (2 * (w0**2 + (a + c) ** 2))
    assert gains_scaling(p)["tau_orbit_slow_s"] == pytest.approx(1 / rate, rel=0.05)


def test_the_offset_fence_warns_and_the_warning_comes_true(offset):
    p = load_scenario(str(offset))
    assert abs(p.geometry.sigma) == pytest.approx(0.1045, abs=2e-4)
    rep = check_feasibility(p)
    assert rep.ok  # every hypothesis holds: nothing else would have said anything
    assert any("slow orbit-error mode" in w for w in rep.warnings)
    sc = gains_scaling(p)
    assert sc["tau_orbit_slow_s"] > 10 * p.t_final
    res = simulate(p)
    g = p.geometry
    oe = np.abs(np.abs(res.x + 1j * res.y - g.orbit_center) - g.orbit_radius).max(axis=1)
    assert abs(res.q[-1]) > 0.999  # synchronised ...
    late = res.t > 300
    assert oe[late].max() > 0.3  # ... but 0.3-0.5 m off the orbit at the end
    # |E| decays (measured on the run) with a time constant far longer than the horizon
    E = np.sqrt((res.E_abs**2).sum(axis=1))
    m = res.t >= 100
    tau = -1.0 / np.polyfit(res.t[m], np.log(E[m]), 1)[0]
    assert tau > p.t_final
    assert res.diagnostics.time_to_converge is None


def test_long_horizons_do_not_warn():
    for name in ("paper-balancing", "gentle-balancing"):
        p = load_scenario(name)
        assert not gains_scaling(p)["warnings"], name
        assert gains_scaling(p)["tau_orbit_slow_s"] < p.t_final


def test_check_prints_units_and_meanings(offset):
    r = CliRunner().invoke(app, ["check", "paper-sync"])
    out = r.output
    assert "s_d = 0.06 1/s means physical speeds 0.04 .. 0.36 m/s" in out
    assert "kappa2 = 10: speed errors decay with time constant 1/(kappa2 delta_S^2) = 27.8 s" in out
    assert "kappa1 = 0.004" in out and "K = -0.04: phase coupling" in out
    assert "(m)     (m)  (nrm)  (m/s)   (deg)" in out and "r0 (m)" not in out
    r = CliRunner().invoke(app, ["check", str(offset)])
    assert r.exit_code == 0 and "warning: control:" in r.output
    assert "slow orbit-error mode" in r.output


@settings(max_examples=30, deadline=None)
@given(
    kappa2=st.floats(0.1, 1e5),
    frac=st.floats(0.1, 1.0),
    s_d=st.floats(0.02, 0.2),
    gamma0=st.floats(-math.pi, math.pi),
)
def test_speed_time_constant_is_the_jacobians_speed_rate(kappa2, frac, s_d, gamma0):
    """``tau_speed_s`` against a second formulation: ``-1 / (d nu_k / d s_k)`` of the model's
    own Jacobian (``jac_transformed``, the code's ``nu_k``) at the circular motion (``s = s_d``,
    ``E_k = 0``), for any gains."""
    import dataclasses

    import numpy as np

    from mobius_formation.model.dynamics import jac_transformed

    p = load_scenario("paper-sync")
    p = p.replace(gains=dataclasses.replace(p.gains, s_d=s_d, delta_S=frac * s_d, kappa2=kappa2))
    law = p.law() if callable(p.law) else p.law
    n, sig = p.n, p.geometry.sigma
    gam = gamma0 + np.zeros(n)
    rho = -1j * sig * np.exp(1j * gam)
    y = np.stack([rho.real, rho.imag, np.full(n, s_d), gam], axis=1).ravel()
    J = np.asarray(jac_transformed(law, y, sparse=False))
    rate = -np.array([J[4 * k + 2, 4 * k + 2] for k in range(n)])
    assert gains_scaling(p)["tau_speed_s"] == pytest.approx(1.0 / rate[0], rel=1e-9)
    assert np.allclose(rate, rate[0], rtol=1e-12)
