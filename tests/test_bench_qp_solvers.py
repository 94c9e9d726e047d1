"""bench.qp_solvers.slack_qp: DAQP's soft rows as slack variables, against a hand derivation.

The QP: ``min 0.5 sum_i h_i (z_i - c_i)^2`` (``H = diag(h)``, ``f = -H c``) with one soft row
``a' z <= b`` that the unconstrained optimum ``c`` violates, and box bounds far away.  With the
slack penalty ``s^2 / (2 rho w)`` (``w = a' H^-1 a``) and the row active (``a' z - s = b``),
stationarity gives ``z = c - lam H^-1 a`` and ``s = rho w lam``, so
``a' c - lam w - rho w lam = b``:

    lam = (a' c - b) / (w (1 + rho)),   z = c - lam H^-1 a,   a' z - b = (a' c - b) rho / (1 + rho).

Without the scaling (``w = 1`` in the penalty only): ``lam = (a' c - b) / (w + rho)``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: bench

from bench.qp_solvers import INF, slack_qp, violation  # noqa: E402

daqp = pytest.importorskip("daqp")

H = np.array([2.0, 0.02])  # the filter's weights (2 weight_v, 2 weight_omega)
C = np.array([0.5, 1.0])
A_ROW = np.array([1.0, 0.3])
B = 0.2  # a' c = 0.8 > b: violated at c


def _hand(rho, scaled=True):
    w = float((A_ROW**2 / H).sum())
    lam = (A_ROW @ C - B) / (w * (1.0 + rho) if scaled else w + rho)
    return C - lam * A_ROW / H


def _filter_layout(extra_rows=()):
    """The QP in the filter's DAQP layout: simple bounds first, then the rows."""
    A = np.vstack([A_ROW, *[r[0] for r in extra_rows]])
    bu = np.concatenate([[10.0, 10.0], [B], [r[1] for r in extra_rows]])
    bl = np.concatenate([[-10.0, -10.0], np.full(A.shape[0], -INF)])
    sense = np.zeros(bu.size, np.intc)
    sense[2] = 8
    return A, bu, bl, sense


def _solve_slack(P, q, G, h, lb, ub):
    """The slack problem (hard rows only) by DAQP: a second, independent route."""
    bu = np.concatenate([np.where(np.isfinite(ub), ub, INF), h])
    bl = np.concatenate([np.where(np.isfinite(lb), lb, -INF), np.full(h.size, -INF)])
    x, _, flag, _ = daqp.solve(np.diag(P), q, G, bu, bl, np.zeros(bu.size, np.intc))
    assert flag > 0
    return np.asarray(x)


@pytest.mark.parametrize("rho", [1.0, 1e-3])
def test_daqp_soft_row_is_the_row_scaled_penalty(rho):
    """DAQP's own soft row (the filter's call) gives the hand solution with w = a' H^-1 a."""
    A, bu, bl, sense = _filter_layout()
    z, _, flag, _ = daqp.solve(np.diag(H), -H * C, A, bu, bl, sense, rho_soft=rho)
    assert flag > 0
    np.testing.assert_allclose(z, _hand(rho), rtol=0, atol=1e-10)
    # the violation left is the fraction rho / (1 + rho) of the nominal's
    assert A_ROW @ z - B == pytest.approx((A_ROW @ C - B) * rho / (1 + rho), abs=1e-10)


@pytest.mark.parametrize("rho", [1.0, 1e-3])
def test_slack_formulation_matches_hand_solution(rho):
    A, bu, bl, sense = _filter_layout()
    P, q, G, h, lb, ub = slack_qp(H, -H * C, A, bu, bl, sense, rho)
    assert G.shape == (1, 3) and G[0, 2] == -1.0
    # the slack's weight: 1 / (rho w), w = 1/2 + 0.09/0.02 = 5
    assert P[2] == pytest.approx(1.0 / (rho * 5.0))
    x = _solve_slack(P, q, G, h, lb, ub)
    np.testing.assert_allclose(x[:2], _hand(rho), rtol=0, atol=1e-10)
    assert x[2] == pytest.approx(A_ROW @ x[:2] - B, abs=1e-10)  # the slack is the violation


def test_unscaled_penalty_is_a_different_problem():
    A, bu, bl, sense = _filter_layout()
    rho = 1e-3
    P, q, G, h, lb, ub = slack_qp(H, -H * C, A, bu, bl, sense, rho, daqp_scaled=False)
    x = _solve_slack(P, q, G, h, lb, ub)
    np.testing.assert_allclose(x[:2], _hand(rho, scaled=False), rtol=0, atol=1e-10)
    assert np.abs(x[:2] - _hand(rho)).max() > 1e-3


def test_hard_rows_absent_rows_and_violation():
    # a hard row z_1 <= 0.4 (active at the answer) and a row with no bound (dropped)
    A, bu, bl, sense = _filter_layout([(np.array([1.0, 0.0]), 0.4), (np.array([0.0, 1.0]), INF)])
    P, q, G, h, lb, ub = slack_qp(H, -H * C, A, bu, bl, sense, 1e-3)
    assert G.shape == (2, 3) and np.isinf(lb[2]) and np.isinf(ub[2])
    x = _solve_slack(P, q, G, h, lb, ub)
    assert x[0] <= 0.4 + 1e-12
    assert violation({"H": H, "A": A, "bu": bu, "bl": bl, "sense": sense}, x[:2]) <= 1e-12
    bad = x[:2] + np.array([0.1, 0.0])  # 0.1 past the hard row
    assert violation({"H": H, "A": A, "bu": bu, "bl": bl, "sense": sense}, bad) == pytest.approx(
        bad[0] - 0.4
    )


def test_unsupported_layouts_are_refused_by_name():
    A, bu, bl, sense = _filter_layout()
    bl2 = bl.copy()
    bl2[2] = -1.0
    with pytest.raises(ValueError, match="blower"):
        slack_qp(H, -H * C, A, bu, bl2, sense, 1e-3)
    s2 = sense.copy()
    s2[0] = 8
    with pytest.raises(ValueError, match="sense"):
        slack_qp(H, -H * C, A, bu, bl, s2, 1e-3)
