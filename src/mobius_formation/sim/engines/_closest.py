"""The closest approach between accepted steps, compiled (numba, cached on disk).

The compiled twin of :mod:`.closest` (the rule -- bound, bracket, search -- and its constants
are there): after every accepted step the compiled engines search each candidate agent's
figures on the step's collocation polynomial (:func:`._radau_step.dense_output`), so that the
reported extremes are over the whole trajectory, not only its step ends.  Written once per
kind of state:

* ``STATE_ORDINARY``: the shared-step state of ``radau-numba`` (original or transformed
  plane, ``par[P_PLANE]``): :func:`ordinary_figures` (``D_k/delta_T^2``, the speed ratio, the
  clearance [m], the arithmetic of :func:`._kernels.eval_rhs` and :func:`._kernels.observe`),
  its value bounds :func:`ordinary_limits` and exact bounds (:func:`margin_candidate`,
  :func:`speed_may_exceed`, :func:`clearance_may_fall`);
* ``STATE_MIXED``: the mixed ordinary/chart state of ``chart-numba`` and of every multirate
  agent: :func:`mixed_figures` (``ln(D_k/delta_T^2)``, the speed ratio, the clearance, as
  :func:`..compiled.model.mixed_terms` and :func:`agent_clearance`), :func:`mixed_limits`
  and, for its ordinary agents the transformed plane's exact bounds, for its chart agents
  :func:`_chart_margin_curvature`, :func:`_chart_clearance_curvature`.

:func:`candidate_flags` is rule 1, :func:`step_extremes` the one search of an agent's step
(any kind); :func:`refine_swarm` runs it over a shared step's agents and updates the run's
table; the multirate agent calls :func:`step_extremes` itself.  Nothing here touches the stepping:
the step's ``y_old``,
``Z`` are only read.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from mobius_formation.model.compiled import model
from mobius_formation.model.compiled.model import NT, TM_C, TM_COS, TM_EPS, TM_S, TM_SIN, TM_X
from mobius_formation.model.compiled.params import (
    P_ALPHA,
    P_CONCENTRIC,
    P_DELTA_S,
    P_DELTA_T,
    P_GEOFENCE,
    P_LAMBDA,
    P_MU,
    P_ORBIT_RADIUS,
    P_PLANE,
    P_S_D,
    P_SIGMA,
)
from mobius_formation.sim.engines import _radau_step as step
from mobius_formation.sim.engines.closest import (
    END_PROBE,
    FIG_CLEARANCE,
    FIG_MARGIN,
    FIG_SPEED,
    FOUR_POINTS,
    MAX_EVALS,
    X_TOL,
)
from mobius_formation.sim.engines.compiled.slots import (
    I_MIN_CLR_AGENT,
    I_MIN_D_AGENT,
    S_MAX_SPR,
    S_MIN_CLR,
    S_MIN_CLR_T,
    S_MIN_D_T,
)

__all__ = [
    "STATE_ORDINARY",
    "STATE_MIXED",
    "NFIG",
    "Scratch",
    "scratch",
    "agent_clearance",
    "ordinary_figures",
    "mixed_figures",
    "ordinary_limits",
    "mixed_limits",
    "swarm_figures",
    "cubic_argmin",
    "candidate_flags",
    "margin_candidate",
    "clearance_may_fall",
    "speed_may_exceed",
    "step_extremes",
    "refine_swarm",
]

STATE_ORDINARY, STATE_MIXED = 0, 1
NFIG = 3
_POLY = step._P  # the dense output's matrix (``y(x) = y_old + Z^T P (x, x^2, x^3)``)
_FOUR = FOUR_POINTS  # 0, c_1, c_2, 1
_PROBES = np.array([END_PROBE, 1.0 - END_PROBE])
_SQRT_EPS = math.sqrt(2.2e-16)  # scipy's constant in the bounded Brent search
_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))

#: Scratch of the search: ``p4`` (4,) a point of one agent's polynomial, ``tm`` (NT, 1) its
#: terms, ``G`` (6, 3) the figures (to minimise) at ``0, c_1, c_2, 1`` and the two end
#: probes, ``best`` (3,) the running extremes, ``out`` (6,) the results (value, x per
#: figure), ``ends`` (2, 3, 1) one agent's figures at its step's start and end (the multirate
#: agent's), ``first`` (3,) int where each figure's smallest value of the four points is;
#: ``d4`` (4, 4), ``c4``, ``c7*``, ``r13*``: polynomial coefficients of the exact bounds.
Scratch = namedtuple(
    "Scratch",
    ["p4", "tm", "G", "best", "out", "ends", "first", "d4", "c4", "c7", "c7b", "c7c", "r13",
     "r13b", "r13c"],
)  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def scratch():
    """A fresh :class:`Scratch`."""
    return Scratch(
        np.empty(4),
        np.empty((NT, 1)),
        np.empty((6, 3)),
        np.empty(3),
        np.empty(6),
        np.empty((2, 3, 1)),
        np.zeros(3, dtype=np.int64),
        np.empty((4, 4)),
        np.empty(4, dtype=np.complex128),
        np.empty(7, dtype=np.complex128),
        np.empty(7, dtype=np.complex128),
        np.empty(7, dtype=np.complex128),
        np.empty(13),
        np.empty(13),
        np.empty(13),
    )


# --------------------------------------------------------------------------- the figures
@njit(cache=True, nogil=True, error_model="numpy")
def agent_clearance(y, o, k, mk, c, par, tm):
    """Fence clearance [m] of agent ``k`` of a mixed state (``tm[:, k]`` evaluated), accurate
    for chart agents (:func:`..compiled.model.chart_fence_clearance`)."""
    if not mk:
        return model.image_clearance(y[o], y[o + 1], par)
    rr, ri, _s, _g = model.from_chart(
        par[P_DELTA_T], par[P_SIGMA], y[o], y[o + 1], y[o + 2], y[o + 3], c
    )
    return model.chart_fence_clearance(rr, ri, c, tm[TM_EPS, k], tm[TM_C, k], tm[TM_X, k], par)


@njit(cache=True, nogil=True, error_model="numpy")
def ordinary_figures(y, o, par):
    """``(D_k/delta_T^2, |s~_k|/delta_S, clearance [m])`` of the agent ``y[o:o+4]`` of an
    ordinary state (plane ``par[P_PLANE]``), with the arithmetic of
    :func:`._kernels.eval_rhs` and :func:`._kernels.observe` (so equal to theirs at a step's
    end)."""
    sig = par[P_SIGMA]
    dT2 = par[P_DELTA_T] * par[P_DELTA_T]
    if par[P_PLANE] != 0.0:
        rr = y[o]
        ri = y[o + 1]
        s = y[o + 2]
        gam = y[o + 3]
        clr = model.image_clearance(rr, ri, par)
    else:
        x0 = y[o]
        x1 = y[o + 1]
        gam = y[o + 3]
        if par[P_CONCENTRIC] != 0.0:
            rr = x0
            ri = x1
            afp = math.hypot(1.0, 0.0)
        else:
            gam = gam + model.heading_phase(x0, x1, par)
            rr, ri, fpr, fpi, _gr, _gi, _gpr, _gpi = model.mobius_map(x0, x1, par[P_ALPHA])
            afp = math.hypot(fpr, fpi)
        s = afp * y[o + 2]
        clr = model.fence_clearance(x0, x1, par)
    _Er, _Ei, D, _m, _B = model.barrier_terms(rr, ri, math.cos(gam), math.sin(gam), sig, dT2)
    return D / dT2, abs(model.speed_error(s, par)) / par[P_DELTA_S], clr


@njit(cache=True, nogil=True, error_model="numpy")
def mixed_figures(y, o, mk, c, par, tm):
    """``(ln(D_k/delta_T^2), |s~_k|/delta_S, clearance [m])`` of the agent ``y[o:o+4]`` of a
    mixed ordinary/chart state (chart mode ``mk``, branch ``c``; ``tm`` (NT, 1) scratch), as
    :func:`..compiled.model.mixed_terms` and :func:`agent_clearance` compute them."""
    model.mixed_heading(y, o, 0, mk, c, tm)
    dT = par[P_DELTA_T]
    if mk:
        ld = model.log_margin_chart(y[o], tm[TM_EPS, 0], dT)
    else:
        dT2 = dT * dT
        _Er, _Ei, D, _m, _B = model.barrier_terms(
            y[o], y[o + 1], tm[TM_COS, 0], tm[TM_SIN, 0], par[P_SIGMA], dT2
        )
        ld = model.log_margin_ordinary(D, dT2)
    q = abs(model.speed_error(tm[TM_S, 0], par)) / par[P_DELTA_S]
    return ld, q, agent_clearance(y, o, 0, mk, c, par, tm)


@njit(cache=True, nogil=True, error_model="numpy")
def _figures(kind, y, o, mk, c, par, tm):
    if kind == STATE_ORDINARY:
        return ordinary_figures(y, o, par)
    return mixed_figures(y, o, mk, c, par, tm)


@njit(cache=True, nogil=True, error_model="numpy")
def swarm_figures(kind, y, mode, branch, par, fig, sc):
    """Every agent's figures at the state ``y`` into ``fig`` (3, N) (the start of a driver
    call: the figures at the start of its first step)."""
    for k in range(fig.shape[1]):
        mk = mode[k] if kind == STATE_MIXED else False
        c = branch[k] if kind == STATE_MIXED else 1.0
        a, b, d = _figures(kind, y, 4 * k, mk, c, par, sc.tm)
        fig[FIG_MARGIN, k] = a
        fig[FIG_SPEED, k] = b
        fig[FIG_CLEARANCE, k] = d


# --------------------------------------------------------------------------- the bounds
@njit(cache=True, nogil=True, error_model="numpy")
def _variation(Z, o, q):
    """``sum_j |a_j|`` of component ``o + q`` (:func:`.closest.variation`)."""
    a0 = Z[0, o + q] * _POLY[0, 0] + Z[1, o + q] * _POLY[1, 0] + Z[2, o + q] * _POLY[2, 0]
    a1 = Z[0, o + q] * _POLY[0, 1] + Z[1, o + q] * _POLY[1, 1] + Z[2, o + q] * _POLY[2, 1]
    a2 = Z[0, o + q] * _POLY[0, 2] + Z[1, o + q] * _POLY[1, 2] + Z[2, o + q] * _POLY[2, 2]
    return abs(a0) + abs(a1) + abs(a2)


@njit(cache=True, nogil=True, error_model="numpy")
def _clearance_lipschitz(w0r, w0i, w1r, w1i, dpos, par):
    """``r_d |(f^{-1})'|`` bounded on the path whose ``rho`` moves by at most ``dpos`` from
    the ends ``w0``, ``w1`` (infinite when the bound reaches the pole ``w = 1``)."""
    rd = par[P_ORBIT_RADIUS]
    if par[P_CONCENTRIC] != 0.0:
        return rd
    al = par[P_ALPHA]
    d = max(math.hypot(w0r - 1.0, w0i), math.hypot(w1r - 1.0, w1i)) - dpos
    if not d > 0.0:
        return math.inf
    return rd * abs(1.0 - al * al) / (abs(al) * d * d)


@njit(cache=True, nogil=True, error_model="numpy")
def ordinary_limits(fo, fn, k, y_old, Z, o, par):
    """``(lower bound of D_k/delta_T^2, upper bound of the speed ratio, lower bound of the
    clearance [m])`` of agent ``k`` (state ``y_old[o:o+4]``) inside the step: the bounds of
    :func:`.closest.limits_ordinary`."""
    W0 = _variation(Z, o, 0)
    W1 = _variation(Z, o, 1)
    W2 = _variation(Z, o, 2)
    W3 = _variation(Z, o, 3)
    Wp = W0 + W1
    sig = abs(par[P_SIGMA])
    dT = par[P_DELTA_T]
    x0 = y_old[o]
    y0 = y_old[o + 1]
    x1 = y_old[o] + Z[2, o]
    y1 = y_old[o + 1] + Z[2, o + 1]
    if par[P_PLANE] != 0.0:
        WE = Wp + sig * W3
        Ws = W2
        Lc = _clearance_lipschitz(x0, y0, x1, y1, Wp, par)
    else:
        F = 1.0
        G = 0.0
        if par[P_CONCENTRIC] == 0.0:
            al = par[P_ALPHA]
            den = max(math.hypot(1.0 + al * x0, al * y0), math.hypot(1.0 + al * x1, al * y1))
            den -= abs(al) * Wp
            F = math.inf
            G = math.inf
            if den > 0.0:
                F = abs(al * (1.0 - al * al)) / (den * den)
                G = 2.0 * abs(al) / den
        WE = F * Wp + sig * (W3 + G * Wp)
        vmax = max(abs(y_old[o + 2]), abs(y_old[o + 2] + Z[2, o + 2])) + W2
        Ws = F * W2 + vmax * F * G * Wp
        Lc = par[P_ORBIT_RADIUS]
    VD = (2.0 * dT * WE + WE * WE) / (dT * dT)
    lb_m = max(fo[FIG_MARGIN, k], fn[FIG_MARGIN, k]) - VD
    ub_q = min(fo[FIG_SPEED, k], fn[FIG_SPEED, k]) + Ws / par[P_DELTA_S]
    lb_c = max(fo[FIG_CLEARANCE, k], fn[FIG_CLEARANCE, k]) - Lc * Wp
    return lb_m, ub_q, lb_c


@njit(cache=True, nogil=True, error_model="numpy")
def _chart_position(y, o, c, dT, sig):
    rr, ri, _s, _g = model.from_chart(dT, sig, y[o], y[o + 1], y[o + 2], y[o + 3], c)
    return rr, ri


@njit(cache=True, nogil=True, error_model="numpy")
def mixed_limits(fo, fn, k, y_old, Z, o, mk, c, par, p4):
    """As :func:`ordinary_limits` for agent ``k`` of the mixed state (chart mode ``mk``,
    branch ``c``; margin ``ln(D_k/delta_T^2)``): the bounds of
    :func:`.closest.limits_mixed` (``p4`` (4,) scratch)."""
    W0 = _variation(Z, o, 0)
    W1 = _variation(Z, o, 1)
    W2 = _variation(Z, o, 2)
    W3 = _variation(Z, o, 3)
    sig_s = par[P_SIGMA]
    sig = abs(sig_s)
    dT = par[P_DELTA_T]
    em = max(fo[FIG_MARGIN, k], fn[FIG_MARGIN, k])
    for q in range(4):
        p4[q] = y_old[o + q] + Z[2, o + q]
    if not mk:
        Wp = W0 + W1
        WE = Wp + sig * W3
        lbD = math.exp(em) - (2.0 * dT * WE + WE * WE) / (dT * dT)
        lb_m = math.log(lbD) if lbD > 0.0 else -math.inf
        Ws = W2
        dpos = Wp
        w0r = y_old[o]
        w0i = y_old[o + 1]
        w1r = p4[0]
        w1i = p4[1]
    else:
        lb_m = em - W0
        Ws = W3
        epsU = math.exp(min(y_old[o], p4[0]) + W0)
        PU = max(abs(y_old[o + 2]), abs(p4[2])) + W2
        Wx = epsU * (PU * W0 + W2)
        xU = min(abs(math.exp(y_old[o]) * y_old[o + 2]), abs(math.exp(p4[0]) * p4[2])) + Wx
        dpos = math.inf
        if xU < 1.0:
            dpos = epsU * W0 + dT * W1 + sig * (W1 + Wx / math.sqrt(1.0 - xU * xU))
        w0r, w0i = _chart_position(y_old, o, c, dT, sig_s)
        w1r, w1i = _chart_position(p4, 0, c, dT, sig_s)
    Lc = _clearance_lipschitz(w0r, w0i, w1r, w1i, dpos, par)
    ub_q = min(fo[FIG_SPEED, k], fn[FIG_SPEED, k]) + Ws / par[P_DELTA_S]
    lb_c = max(fo[FIG_CLEARANCE, k], fn[FIG_CLEARANCE, k]) - Lc * dpos
    return lb_m, ub_q, lb_c


# --------------------------------------------------------------------------- the search
@njit(cache=True, nogil=True, error_model="numpy")
def _objective_at(kind, fig, x, y_old, Z, o, mk, c, par, sc):
    """Figure ``fig`` of the agent at ``x`` of its polynomial, as a quantity to minimise."""
    p4 = sc.p4
    step.dense_output(x, y_old[o : o + 4], Z[:, o : o + 4], p4, 0)
    a, b, d = _figures(kind, p4, 0, mk, c, par, sc.tm)
    if fig == FIG_MARGIN:
        return a
    if fig == FIG_SPEED:
        return -b
    return d


@njit(cache=True, nogil=True, error_model="numpy")
def _bounded_brent(kind, fig, lo, hi, y_old, Z, o, mk, c, par, sc):  # noqa: C901
    """Brent's bounded minimisation of :func:`_objective_at` on ``[lo, hi]``: scipy's
    ``optimize._optimize._minimize_scalar_bounded`` (BSD-3-Clause, Copyright (c) 2001-2002
    Enthought, Inc. 2003-2024, SciPy Developers) transcribed, ``xatol = X_TOL``, at most
    ``MAX_EVALS`` evaluations.  Returns ``(x, value)``."""
    a = lo
    b = hi
    fulc = a + _GOLDEN * (b - a)
    nfc = fulc
    xf = fulc
    rat = 0.0
    e = 0.0
    x = xf
    fx = _objective_at(kind, fig, x, y_old, Z, o, mk, c, par, sc)
    num = 1
    ffulc = fx
    fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = _SQRT_EPS * abs(xf) + X_TOL / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    d = xm - xf
                    si = (1.0 if d > 0 else (-1.0 if d < 0 else 0.0)) + (1.0 if d == 0 else 0.0)
                    rat = tol1 * si
            else:
                golden = True
        if golden:
            if xf >= xm:
                e = a - xf
            else:
                e = b - xf
            rat = _GOLDEN * e
        si = (1.0 if rat > 0 else (-1.0 if rat < 0 else 0.0)) + (1.0 if rat == 0 else 0.0)
        x = xf + si * max(abs(rat), tol1)
        fu = _objective_at(kind, fig, x, y_old, Z, o, mk, c, par, sc)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc = nfc
            ffulc = fnfc
            nfc = xf
            fnfc = fx
            xf = x
            fx = fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc = nfc
                ffulc = fnfc
                nfc = x
                fnfc = fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:
                fulc = x
                ffulc = fu
        xm = 0.5 * (a + b)
        tol1 = _SQRT_EPS * abs(xf) + X_TOL / 3.0
        tol2 = 2.0 * tol1
        if num >= MAX_EVALS:
            break
    return xf, fx


@njit(cache=True, nogil=True, error_model="numpy")
def _set_row(G, row, a, b, d):
    G[row, FIG_MARGIN] = a
    G[row, FIG_SPEED] = -b
    G[row, FIG_CLEARANCE] = d


@njit(cache=True, nogil=True, error_model="numpy")
def _cubic(G, f):
    """Coefficients ``(b_1, b_2, b_3)`` of the cubic through figure ``f``'s values at the
    four points (rows 0-3 of ``G``): ``P^T (g_i - g_0)`` (:func:`.closest.cubic_coefficients`)."""
    d1 = G[1, f] - G[0, f]
    d2 = G[2, f] - G[0, f]
    d3 = G[3, f] - G[0, f]
    b1 = _POLY[0, 0] * d1 + _POLY[1, 0] * d2 + _POLY[2, 0] * d3
    b2 = _POLY[0, 1] * d1 + _POLY[1, 1] * d2 + _POLY[2, 1] * d3
    b3 = _POLY[0, 2] * d1 + _POLY[1, 2] * d2 + _POLY[2, 2] * d3
    return b1, b2, b3


@njit(cache=True, nogil=True, error_model="numpy")
def cubic_argmin(b1, b2, b3, a, b):
    """Where ``b_1 x + b_2 x^2 + b_3 x^3`` is smallest among its stationary points inside
    ``(a, b)`` (:func:`.closest.cubic_argmin`); the midpoint if it has none there."""
    best_x = 0.5 * (a + b)
    best_v = math.inf
    A = 3.0 * b3
    B = 2.0 * b2
    roots = np.empty(2)
    nr = 0
    if A == 0.0:
        if B != 0.0:
            roots[0] = -b1 / B
            nr = 1
    else:
        disc = B * B - 4.0 * A * b1
        if disc >= 0.0:
            sq = math.sqrt(disc)
            roots[0] = (-B - sq) / (2.0 * A)
            roots[1] = (-B + sq) / (2.0 * A)
            nr = 2
    for i in range(nr):
        r = roots[i]
        if a < r < b:
            v = r * (b1 + r * (b2 + r * b3))
            if v < best_v:
                best_v = v
                best_x = r
    return best_x


@njit(cache=True, nogil=True, error_model="numpy")
def _chord_lower(g0, g1, M):
    """:func:`.closest.chord_lower` of one figure."""
    if not M > 0.0:
        return min(g0, g1)
    d = g1 - g0
    xs = min(1.0, max(0.0, 0.5 - d / M))
    return g0 + d * xs - 0.5 * M * xs * (1.0 - xs)


# --------------------------------------------------------------- the exact bounds (rule 1)
@njit(cache=True, nogil=True, error_model="numpy")
def _delta(Z, o, q, out):
    """Coefficients (4, ``x^0`` first) of ``y(x) - y(1)`` of component ``o + q`` into ``out``
    (:func:`.closest._delta_poly`)."""
    a1 = Z[0, o + q] * _POLY[0, 0] + Z[1, o + q] * _POLY[1, 0] + Z[2, o + q] * _POLY[2, 0]
    a2 = Z[0, o + q] * _POLY[0, 1] + Z[1, o + q] * _POLY[1, 1] + Z[2, o + q] * _POLY[2, 1]
    a3 = Z[0, o + q] * _POLY[0, 2] + Z[1, o + q] * _POLY[1, 2] + Z[2, o + q] * _POLY[2, 2]
    out[0] = -(a1 + a2 + a3)
    out[1] = a1
    out[2] = a2
    out[3] = a3


@njit(cache=True, nogil=True, error_model="numpy")
def _psums(c, d):
    """:func:`.closest.poly_sums` of the first ``d`` coefficients of ``c``."""
    W = 0.0
    V1 = 0.0
    V2 = 0.0
    for j in range(1, d):
        a = abs(c[j].real) + abs(c[j].imag)
        W += a
        V1 += j * a
        V2 += j * (j - 1) * a
    return W, V1, V2


@njit(cache=True, nogil=True, error_model="numpy")
def _mul(a, da, b, db, out):
    """``out[:da + db - 1]`` = the product of polynomials ``a[:da]`` and ``b[:db]``."""
    for i in range(da + db - 1):
        out[i] = 0.0 * out[i]
    for i in range(da):
        for j in range(db):
            out[i + j] += a[i] * b[j]


@njit(cache=True, nogil=True, error_model="numpy")
def _fall_below(g0, g1, M, r):
    """:func:`.closest.may_fall_below` of one figure."""
    if abs(g1 - g0) > M:
        return False
    return not (_chord_lower(g0, g1, M) >= r)


@njit(cache=True, nogil=True, error_model="numpy")
def _exceed(c, d):
    """:func:`.closest.may_exceed` of the real polynomial ``c[:d]``."""
    p1 = 0.0
    for j in range(d):
        p1 += c[j]
    return _fall_below(-c[0], -p1, _psums(c, d)[2], 0.0)


@njit(cache=True, nogil=True, error_model="numpy")
def _third_order(K, Wz, Pz1, Pz2):
    """:func:`.closest._third_order`."""
    return (
        K * Wz * Wz * Pz1 / 2.0,
        K * Wz * Wz * Pz1 / 2.0,
        K * (Wz * Pz1 * Pz1 + Wz * Wz * Pz2 / 2.0),
    )


@njit(cache=True, nogil=True, error_model="numpy")
def margin_candidate(original, y_old, Z, o, par, d0, d1, r, sc):  # noqa: C901
    """:func:`.closest.margin_candidates` of one agent of an ordinary state (``original``: the
    original plane's ``[x, y, v, theta]``, non-concentric; else ``[Re rho, Im rho, s,
    gamma]`` or the concentric original plane): whether its ``D_k/delta_T^2`` (end values
    ``d0``, ``d1``) might fall below ``r`` inside the step."""
    sig_s = par[P_SIGMA]
    sig = abs(sig_s)
    dT = par[P_DELTA_T]
    dx, dy, dg = sc.d4[0], sc.d4[1], sc.d4[3]
    _delta(Z, o, 0, dx)
    _delta(Z, o, 1, dy)
    _delta(Z, o, 3, dg)
    dp, Q, Yc, PD = sc.c4, sc.c7, sc.c7b, sc.r13
    for j in range(4):
        dp[j] = complex(dx[j], dy[j])
    p1 = complex(y_old[o] + Z[2, o], y_old[o + 1] + Z[2, o + 1])
    g_end = y_old[o + 3] + Z[2, o + 3]
    if not original:
        e1 = complex(math.cos(g_end), math.sin(g_end))
        _mul(dg, 4, dg, 4, sc.r13b)
        for j in range(7):
            Q[j] = -0.5j * sig_s * e1 * sc.r13b[j]
        for j in range(4):
            Q[j] += dp[j] - sig_s * e1 * dg[j]
        G0, G1, G2 = _psums(dg, 4)
        r0 = sig * G0**3 / 6.0
        r1 = sig * G1 * G0 * G0 / 2.0
        r2 = sig * (G2 * G0 * G0 / 2.0 + G1 * G1 * G0)
        E1 = p1 + 1j * sig_s * e1
    else:
        al = par[P_ALPHA]
        w1 = 1.0 + al * p1
        fp1 = al * (1.0 - al * al) / (w1 * w1)
        g1 = 2.0 * al / w1
        gam1 = g_end + math.atan2(fp1.imag, fp1.real)
        e1 = complex(math.cos(gam1), math.sin(gam1))
        E1 = al * (p1 + al) / w1 + 1j * sig_s * e1
        W0, V10, V20 = _psums(dx, 4)
        W1, V11, V21 = _psums(dy, 4)
        Wz = math.hypot(W0, W1)
        Pz1 = math.hypot(V10, V11)
        Pz2 = math.hypot(V20, V21)
        den = abs(w1) - abs(al) * Wz
        F = math.inf
        G = math.inf
        if den > 0.0:
            F = abs(al * (1.0 - al * al)) / (den * den)
            G = 2.0 * abs(al) / den
        dz2 = sc.c7c
        _mul(dp, 4, dp, 4, dz2)
        dlin = sc.d4[2]
        for j in range(4):
            dlin[j] = dg[j] - (g1 * dp[j]).imag
        d2 = sc.r13c
        for j in range(7):
            d2[j] = (0.25 * g1 * g1 * dz2[j]).imag
        for j in range(4):
            d2[j] += dlin[j]
        _mul(dlin, 4, dlin, 4, sc.r13b)
        for j in range(7):
            Q[j] = -0.5 * g1 * fp1 * dz2[j] - sig_s * e1 * d2[j] - 0.5j * sig_s * e1 * sc.r13b[j]
        for j in range(4):
            Q[j] += fp1 * dp[j]
        Rf0, Rf1, Rf2 = _third_order(1.5 * F * G * G, Wz, Pz1, Pz2)
        Rs0, Rs1, Rs2 = _third_order(0.5 * G**3, Wz, Pz1, Pz2)
        Gl0, Gl1, Gl2 = _psums(dlin, 4)
        Gd0, Gd1, Gd2 = _psums(d2, 7)
        Gd0 += Rs0
        Gd1 += Rs1
        Gd2 += Rs2
        h = 0.25 * G * G
        et0 = h * Wz * Wz + Rs0
        et1 = 2.0 * h * Wz * Pz1 + Rs1
        et2 = 2.0 * h * (Pz1 * Pz1 + Wz * Pz2) + Rs2
        u0 = Gd0 + Gl0
        u1 = Gd1 + Gl1
        u2 = Gd2 + Gl2
        eu0 = et0 * u0
        eu1 = et1 * u0 + et0 * u1
        eu2 = et2 * u0 + 2.0 * et1 * u1 + et0 * u2
        r30 = Gd0**3 / 6.0
        r31 = Gd1 * Gd0 * Gd0 / 2.0
        r32 = Gd2 * Gd0 * Gd0 / 2.0 + Gd1 * Gd1 * Gd0
        r0 = Rf0 + sig * (Rs0 + 0.5 * eu0 + r30)
        r1 = Rf1 + sig * (Rs1 + 0.5 * eu1 + r31)
        r2 = Rf2 + sig * (Rs2 + 0.5 * eu2 + r32)
    Q0, Q1, Q2 = _psums(Q, 7)
    aE1 = abs(E1)
    E0 = Q0 + r0
    dT2 = dT * dT
    if d1 - (2.0 * aE1 * E0 + E0 * E0) / dT2 >= r:
        return False
    for j in range(7):
        Yc[j] = Q[j]
    Yc[0] += E1
    for j in range(13):
        PD[j] = 0.0
    for i in range(7):
        for j in range(7):
            PD[i + j] -= (Yc[i] * Yc[j].conjugate()).real
    M = _psums(PD, 13)[2] + 2.0 * (Q2 * r0 + 2.0 * Q1 * r1 + (aE1 + Q0) * r2)
    M = (M + 2.0 * (r1 * r1 + r0 * r2)) / dT2
    return _fall_below(d0, d1, M, r)


@njit(cache=True, nogil=True, error_model="numpy")
def clearance_may_fall(original_like, y_old, Z, o, par, r, sc):
    """:func:`.closest._clearance_candidates` of one ordinary agent (``original_like``: the
    state's position is ``z``, i.e. the original plane or a concentric geometry; else
    ``rho``)."""
    rd = par[P_ORBIT_RADIUS]
    mu = par[P_MU]
    lam = par[P_LAMBDA]
    geo = par[P_GEOFENCE] != 0.0
    Kd = mu - r / rd if geo else mu + r / rd
    if not Kd > 0.0:
        return True
    dx, dy = sc.d4[0], sc.d4[1]
    _delta(Z, o, 0, dx)
    _delta(Z, o, 1, dy)
    pos = sc.c4
    for j in range(4):
        pos[j] = complex(dx[j], dy[j])
    pos[0] += complex(y_old[o] + Z[2, o], y_old[o + 1] + Z[2, o + 1])
    Phi = sc.r13
    if original_like:
        a = sc.c7
        for j in range(4):
            a[j] = pos[j]
        a[0] -= lam
        for j in range(7):
            Phi[j] = 0.0
        for i in range(4):
            for j in range(4):
                Phi[i + j] += (a[i] * a[j].conjugate()).real
        Phi[0] -= Kd * Kd
    else:
        al = par[P_ALPHA]
        N = sc.c7
        Dn = sc.c7b
        for j in range(4):
            N[j] = -(1.0 + al * lam) * pos[j]
            Dn[j] = al * pos[j]
        N[0] += al * al + al * lam
        Dn[0] -= al
        for j in range(7):
            Phi[j] = 0.0
        K = Kd * Kd
        for i in range(4):
            for j in range(4):
                Phi[i + j] += (N[i] * N[j].conjugate()).real - K * (Dn[i] * Dn[j].conjugate()).real
    if not geo:
        for j in range(7):
            Phi[j] = -Phi[j]
    return _exceed(Phi, 7)


@njit(cache=True, nogil=True, error_model="numpy")
def speed_may_exceed(original, y_old, Z, o, comp, par, r, sc):
    """:func:`.closest._speed_candidates` of one ordinary agent (``original``: the
    non-concentric original plane, ``s = |f'(z)| v``; else ``s`` is component ``comp``)."""
    T = r * par[P_DELTA_S]
    s_d = par[P_S_D]
    Phi = sc.r13
    if original:
        al = par[P_ALPHA]
        dx, dy, dv = sc.d4[0], sc.d4[1], sc.d4[2]
        _delta(Z, o, 0, dx)
        _delta(Z, o, 1, dy)
        _delta(Z, o, 2, dv)
        w = sc.c4
        for j in range(4):
            w[j] = al * complex(dx[j], dy[j])
        w[0] += 1.0 + al * complex(y_old[o] + Z[2, o], y_old[o + 1] + Z[2, o + 1])
        dv[0] += y_old[o + 2] + Z[2, o + 2]
        w2 = sc.r13b
        for j in range(7):
            w2[j] = 0.0
        for i in range(4):
            for j in range(4):
                w2[i + j] += (w[i] * w[j].conjugate()).real
        k = abs(al * (1.0 - al * al))
        for sign in (1.0, -1.0):
            for j in range(7):
                kv = k * dv[j] if j < 4 else 0.0
                Phi[j] = sign * (kv - (s_d + sign * T) * w2[j])
            if _exceed(Phi, 7):
                return True
        return False
    du = sc.d4[2]
    _delta(Z, o, comp, du)
    du[0] += y_old[o + comp] + Z[2, o + comp] - s_d
    for sign in (1.0, -1.0):
        for j in range(4):
            Phi[j] = sign * du[j]
        Phi[0] -= T
        if _exceed(Phi, 4):
            return True
    return False


@njit(cache=True, nogil=True, error_model="numpy")
def _chart_margin_curvature(y_old, Z, o, par, sc):
    """The chart agent's bound of :func:`.closest.candidates_mixed` on ``|d^2/dx^2
    ln(D/delta_T^2)|``."""
    dT = par[P_DELTA_T]
    de = sc.d4[0]
    _delta(Z, o, 0, de)
    W, V1, V2 = _psums(de, 4)
    epsU = math.exp(min(y_old[o], y_old[o] + Z[2, o]) + W)
    if not epsU < dT:
        return math.inf
    return V2 + 2.0 * dT * epsU / (2.0 * dT - epsU) ** 2 * V1 * V1


@njit(cache=True, nogil=True, error_model="numpy")
def _chart_clearance_curvature(y_old, Z, o, c, par, sc):
    """:func:`.closest._chart_clearance_curvature` of one chart agent."""
    sig = abs(par[P_SIGMA])
    sig_s = par[P_SIGMA]
    dT = par[P_DELTA_T]
    d0, d1, d2 = sc.d4[0], sc.d4[1], sc.d4[2]
    _delta(Z, o, 0, d0)
    _delta(Z, o, 1, d1)
    _delta(Z, o, 2, d2)
    W0, V10, V20 = _psums(d0, 4)
    W1, V11, V21 = _psums(d1, 4)
    W2, V12, V22 = _psums(d2, 4)
    l0 = y_old[o]
    l1 = y_old[o] + Z[2, o]
    P0 = y_old[o + 2]
    P1 = y_old[o + 2] + Z[2, o + 2]
    epsU = math.exp(min(l0, l1) + W0)
    e1 = epsU * V10
    e2 = epsU * (V20 + V10 * V10)
    PU = max(abs(P0), abs(P1)) + W2
    X1 = epsU * (V10 * PU + V12)
    X2 = epsU * ((V20 + V10 * V10) * PU + 2.0 * V10 * V12 + V22)
    xU = min(abs(math.exp(l0) * P0), abs(math.exp(l1) * P1)) + X1
    if not (xU < 1.0 and epsU < dT):
        return math.inf
    sq = math.sqrt(1.0 - xU * xU)
    G1 = V11 + X1 / sq
    G2 = V21 + X2 / sq + xU * X1 * X1 / sq**3
    R1 = e1 + dT * V11 + sig * G1
    R2 = e2 + 2.0 * e1 * V11 + dT * (V21 + V11 * V11) + sig * (G2 + G1 * G1)
    p4 = sc.p4
    for q in range(4):
        p4[q] = y_old[o + q] + Z[2, o + q]
    w0r, w0i = _chart_position(y_old, o, c, dT, sig_s)
    w1r, w1i = _chart_position(p4, 0, c, dT, sig_s)
    if par[P_CONCENTRIC] != 0.0:
        h1 = 1.0
        h2 = 0.0
        z0r, z0i, z1r, z1i = w0r, w0i, w1r, w1i
    else:
        al = par[P_ALPHA]
        d = max(math.hypot(w0r - 1.0, w0i), math.hypot(w1r - 1.0, w1i)) - R1
        if not d > 0.0:
            return math.inf
        h1 = abs(1.0 - al * al) / (abs(al) * d * d)
        h2 = 2.0 * h1 / d
        z0r, z0i = model.mobius_inverse(w0r, w0i, al)
        z1r, z1i = model.mobius_inverse(w1r, w1i, al)
    Z1 = h1 * R1
    Z2 = h2 * R1 * R1 + h1 * R2
    lam = par[P_LAMBDA]
    dmin = max(math.hypot(z0r - lam, z0i), math.hypot(z1r - lam, z1i)) - Z1
    if not dmin > 0.0:
        return math.inf
    return par[P_ORBIT_RADIUS] * (Z2 + Z1 * Z1 / dmin)


@njit(cache=True, nogil=True, error_model="numpy")
def _exact_screen(kind, cm, cq, cc, fo, fn, k, y_old, Z, o, mk, c, par, sc):
    """The exact tests of :func:`.closest.candidates_ordinary` and
    :func:`.closest.candidates_mixed` after the value screen: the candidate flags
    ``(margin, speed, clearance)``."""
    best = sc.best
    if kind == STATE_ORDINARY:
        conc = par[P_CONCENTRIC] != 0.0
        original = par[P_PLANE] == 0.0 and not conc
        original_like = par[P_PLANE] == 0.0 or conc
        if cm:
            cm = margin_candidate(
                original, y_old, Z, o, par, fo[FIG_MARGIN, k], fn[FIG_MARGIN, k],
                best[FIG_MARGIN], sc,
            )  # fmt: skip
        if cq:
            cq = speed_may_exceed(original, y_old, Z, o, 2, par, best[FIG_SPEED], sc)
        if cc:
            cc = clearance_may_fall(original_like, y_old, Z, o, par, best[FIG_CLEARANCE], sc)
        return cm, cq, cc
    conc = par[P_CONCENTRIC] != 0.0
    if cm:
        if mk:
            M = _chart_margin_curvature(y_old, Z, o, par, sc)
            cm = _fall_below(fo[FIG_MARGIN, k], fn[FIG_MARGIN, k], M, best[FIG_MARGIN])
        else:
            cm = margin_candidate(
                False, y_old, Z, o, par, math.exp(fo[FIG_MARGIN, k]), math.exp(fn[FIG_MARGIN, k]),
                math.exp(best[FIG_MARGIN]), sc,
            )  # fmt: skip
    if cq:
        cq = speed_may_exceed(False, y_old, Z, o, 3 if mk else 2, par, best[FIG_SPEED], sc)
    if cc:
        if mk:
            M = _chart_clearance_curvature(y_old, Z, o, c, par, sc)
            cc = _fall_below(fo[FIG_CLEARANCE, k], fn[FIG_CLEARANCE, k], M, best[FIG_CLEARANCE])
        else:
            cc = clearance_may_fall(conc, y_old, Z, o, par, best[FIG_CLEARANCE], sc)
    return cm, cq, cc


@njit(cache=True, nogil=True, error_model="numpy")
def candidate_flags(kind, fo, fn, k, y_old, Z, o, mk, c, par, sc):
    """Rule 1 of :mod:`.closest` for agent ``k`` (arguments as :func:`step_extremes`): whether
    the step's interior might make its margin, speed ratio, clearance beat the running
    extremes ``sc.best`` -- the value bounds (:func:`ordinary_limits`, :func:`mixed_limits`),
    then the exact ones (:func:`_exact_screen`)."""
    best = sc.best
    if kind == STATE_ORDINARY:
        lb_m, ub_q, lb_c = ordinary_limits(fo, fn, k, y_old, Z, o, par)
    else:
        lb_m, ub_q, lb_c = mixed_limits(fo, fn, k, y_old, Z, o, mk, c, par, sc.p4)
    cand_m = not (lb_m >= best[FIG_MARGIN])
    cand_q = not (ub_q <= best[FIG_SPEED])
    cand_c = not (lb_c >= best[FIG_CLEARANCE])
    if not (cand_m or cand_q or cand_c):
        return False, False, False
    return _exact_screen(kind, cand_m, cand_q, cand_c, fo, fn, k, y_old, Z, o, mk, c, par, sc)


@njit(cache=True, nogil=True, error_model="numpy")
def step_extremes(kind, fo, fn, k, y_old, Z, o, mk, c, par, sc):  # noqa: C901
    """The extremes of agent ``k``'s figures strictly inside one accepted step (the rule of
    :mod:`.closest`, as :func:`.closest.step_extremes` does it for a whole swarm).

    Parameters
    ----------
    kind : int
        ``STATE_ORDINARY`` or ``STATE_MIXED``.
    fo, fn : ndarray (3, N)
        Figures at the step's start and end (rows ``FIG_...``); ``k`` the agent's column.
    y_old, Z : ndarray (m,), (3, m)
        The step's start state and stage increments; the agent is ``y_old[o:o+4]``.
    mk, c : bool, float
        The agent's chart mode and branch during the step (``STATE_MIXED``).
    par : ndarray
    sc : Scratch
        ``sc.best`` holds the running extremes on entry; ``sc.out`` receives, per figure
        ``f``, ``(value, x)`` in ``out[2f], out[2f + 1]`` (NaN: no bracket; the value in the
        figure's own sense, ``x = (t - t_old)/h``).

    Returns
    -------
    bool
        Whether the agent was a candidate for some figure (its interior looked at).
    """
    out = sc.out
    G = sc.G
    first = sc.first
    for i in range(6):
        out[i] = math.nan
    cand_m, cand_q, cand_c = candidate_flags(kind, fo, fn, k, y_old, Z, o, mk, c, par, sc)
    if not (cand_m or cand_q or cand_c):
        return False
    _set_row(G, 0, fo[FIG_MARGIN, k], fo[FIG_SPEED, k], fo[FIG_CLEARANCE, k])
    _set_row(G, 3, fn[FIG_MARGIN, k], fn[FIG_SPEED, k], fn[FIG_CLEARANCE, k])
    p4 = sc.p4
    for i in range(2):  # the stage values: exact points of the polynomial
        for q in range(4):
            p4[q] = y_old[o + q] + Z[i, o + q]
        a, b, d = _figures(kind, p4, 0, mk, c, par, sc.tm)
        _set_row(G, 1 + i, a, b, d)
    need_lo = False
    need_hi = False
    for f in range(3):
        first[f] = -1
        if not (cand_m if f == 0 else (cand_q if f == 1 else cand_c)):
            continue
        i = 0
        for r in range(1, 4):
            if G[r, f] < G[i, f]:
                i = r
        first[f] = i
        if i == 0:
            need_lo = True
        elif i == 3:
            need_hi = True
    for e in range(2):  # the end probes (rows 4, 5)
        if need_lo if e == 0 else need_hi:
            step.dense_output(_PROBES[e], y_old[o : o + 4], Z[:, o : o + 4], p4, 0)
            a, b, d = _figures(kind, p4, 0, mk, c, par, sc.tm)
            _set_row(G, 4 + e, a, b, d)
    for f in range(3):
        i = first[f]
        if i < 0:
            continue
        v = G[i, f]
        x = _FOUR[i]
        if i == 1 or i == 2:  # inside: its neighbours bracket a minimum
            lo = _FOUR[i - 1]
            hi = _FOUR[i + 1]
        else:  # at an end: a slope into the step there?
            at0 = i == 0
            lo = 0.0 if at0 else _FOUR[2]
            hi = _FOUR[1] if at0 else 1.0
            pr = 4 if at0 else 5
            if G[pr, f] < v:
                v = G[pr, f]
                x = _PROBES[0 if at0 else 1]
            else:
                b1, b2, b3 = _cubic(G, f)
                inward = b1 < 0.0 if at0 else b1 + 2.0 * b2 + 3.0 * b3 > 0.0
                if not inward:
                    continue
                xh = cubic_argmin(b1, b2, b3, lo, hi)
                gh = _objective_at(kind, f, xh, y_old, Z, o, mk, c, par, sc)
                if not gh < v:
                    continue
                v = gh
                x = xh
        xb, gb = _bounded_brent(kind, f, lo, hi, y_old, Z, o, mk, c, par, sc)
        if gb < v:
            v = gb
            x = xb
        out[2 * f] = -v if f == FIG_SPEED else v
        out[2 * f + 1] = x
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def refine_swarm(kind, t_old, h, y_old, Z, mode, branch, par, fig, margin_slot, st, ist, sc):
    """The closest approach inside one accepted shared step ``[t_old, t_old + h]``, into the
    run's table: every agent's :func:`step_extremes`, and where a figure beats the running
    extreme (``st[margin_slot]``: ``S_MIN_D`` or ``S_MIN_LOG_D``; ``S_MAX_SPR``;
    ``S_MIN_CLR``) it becomes the extreme, with its time and agent (the margin's time in
    ``S_MIN_D_T``, as :func:`._kernels.record_observation` keeps it).

    ``fig`` (2, 3, N): the figures at the step's start (``fig[0]``) and end (``fig[1]``, the
    driver's observation); on return ``fig[0]`` is the end's, for the next step.  ``mode``,
    ``branch``: the agents' chart modes during the step (``STATE_MIXED``; unused otherwise).
    """
    best = sc.best
    out = sc.out
    best[FIG_MARGIN] = st[margin_slot]
    best[FIG_SPEED] = st[S_MAX_SPR]
    best[FIG_CLEARANCE] = st[S_MIN_CLR]
    fo = fig[0]
    fn = fig[1]
    n = fo.shape[1]
    for k in range(n):
        mk = mode[k] if kind == STATE_MIXED else False
        c = branch[k] if kind == STATE_MIXED else 1.0
        if not step_extremes(kind, fo, fn, k, y_old, Z, 4 * k, mk, c, par, sc):
            continue
        if out[0] < best[FIG_MARGIN]:
            best[FIG_MARGIN] = out[0]
            st[margin_slot] = out[0]
            st[S_MIN_D_T] = t_old + out[1] * h
            ist[I_MIN_D_AGENT] = k
        if out[2] > best[FIG_SPEED]:
            best[FIG_SPEED] = out[2]
            st[S_MAX_SPR] = out[2]
        if out[4] < best[FIG_CLEARANCE]:
            best[FIG_CLEARANCE] = out[4]
            st[S_MIN_CLR] = out[4]
            st[S_MIN_CLR_T] = t_old + out[5] * h
            ist[I_MIN_CLR_AGENT] = k
    for f in range(3):
        for k in range(n):
            fo[f, k] = fn[f, k]
