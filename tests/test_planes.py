import math

import numpy as np
import pytest

from mobius_formation.analysis.feasibility import chi_appendix_form
from mobius_formation.model.planes import (
    mobius_phase_shift,
    physical_to_normalised_state,
    to_original,
    to_transformed,
)


def test_round_trip_both_planes(geometry):
    rng = np.random.default_rng(1)
    w = geometry.sigma * np.exp(1j * rng.uniform(0, 6.3, 20)) * (1 + 0.1 * rng.uniform(-1, 1, 20))
    s = rng.uniform(0.01, 0.1, 20)
    gam = rng.uniform(-3, 3, 20)
    r, v, th = to_original(geometry, w, s, gam)
    rho2, s2, g2 = to_transformed(geometry, r, v, th)
    assert np.allclose(rho2, w, rtol=1e-10, atol=1e-12)
    assert np.allclose(s2, s, rtol=1e-10)
    assert np.allclose(np.exp(1j * g2), np.exp(1j * gam), atol=1e-10)


def test_chi_argument_form_equals_appendix_form(geometry):
    if geometry.concentric:
        pytest.skip("no Möbius map")
    rng = np.random.default_rng(2)
    r = rng.normal(size=50) + 1j * rng.normal(size=50)
    a = mobius_phase_shift(geometry, r)
    b = chi_appendix_form(geometry.alpha, r)
    assert np.allclose(np.exp(1j * a), np.exp(1j * b), atol=1e-12)


# Table I of the paper (table_initial_condition), transformed-plane columns as printed.
TABLE_I = [  # rho, |rho|, s, gamma_deg, psi_deg, phi_deg
    (0.54 + 0.00j, 0.54, 0.056, 90.00, 0.00, 0.00),
    (0.41 - 0.38j, 0.56, 0.032, 50.28, -42.74, -99.84),
    (0.23 - 0.51j, 0.56, 0.057, 27.38, -65.76, -125.83),
    (0.53 - 0.19j, 0.56, 0.034, 68.60, -19.53, -55.71),
    (0.53 - 0.12j, 0.54, 0.078, 78.07, -12.52, -36.87),
]
X = [1.25, -0.20, -0.65, 0.75, 1.00]
Y = [0.00, -1.15, -0.90, -1.10, -0.75]
V = [0.4, 0.1, 0.1, 0.2, 0.5]
TH = [90.0, -15.0, -40.0, 25.0, 50.0]


def test_table_I_to_printed_precision():
    """Each column matches to half a unit of its last printed digit, except where NOTES.md
    says the paper's rounding limits it: the printed positions are themselves rounded (so
    psi is within 0.03 deg and s within 1e-3), and agent 2's printed s, gamma, psi, phi differ
    from a recomputation in the second or third significant digit."""
    from mobius_formation.model.geometry import Geometry

    g = Geometry.from_circles((0, 0), 1.0, (0.5, 0), math.sqrt(2.5))
    r, v, th = physical_to_normalised_state(g, X, Y, V, np.radians(TH))
    rho, s, gam = to_transformed(g, r, v, th)
    for k, (rho_p, arho_p, s_p, g_p, psi_p, phi_p) in enumerate(TABLE_I):
        loose = k == 1
        assert abs(rho[k].real - rho_p.real) <= 0.005 + 1e-9
        assert abs(rho[k].imag - rho_p.imag) <= 0.005 + 1e-9
        assert abs(abs(rho[k]) - arho_p) <= 0.005 + 1e-9
        assert abs(s[k] - s_p) <= (0.0015 if loose else 0.001)
        assert abs(math.degrees(gam[k]) - g_p) <= (0.2 if loose else 0.005 + 1e-9)
        assert abs(math.degrees(np.angle(rho[k])) - psi_p) <= (0.1 if loose else 0.03)
        # phi: the paper sometimes truncates (-125.8377 printed as -125.83): one unit
        assert abs(math.degrees(np.angle(r[k])) - phi_p) <= (0.05 if loose else 0.01)
        assert abs(abs(r[k]) - abs(complex(X[k], Y[k]))) < 1e-12
