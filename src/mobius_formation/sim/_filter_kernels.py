"""Compiled (numba) hot path of the safety filter (:mod:`mobius_formation.sim.safety_filter`).

The readable reference is the numpy class ``safety_filter._Tick``; this module is its compiled
twin, scalar loops over robots, pairs and checkpoints, and ``tests/test_sim_filter_kernels.py``
ties the two over random states (values and rows to rounding, returned commands to ``1e-9``):

===============================  ==========================================================
here                             reference (``mobius_formation.sim.safety_filter``)
===============================  ==========================================================
:func:`arc_point`                :func:`~mobius_formation.model.unicycle.arc_step`
:func:`arc_derivatives`          ``arc_jacobian`` (the exact arc's ``dp/dv``, ``dp/domega``)
:func:`margin_point`             ``Controller.margins`` (``D_k / delta_T^2``, fence clearance)
:func:`margin_derivatives`       ``margin_jacobian``
:func:`closing_speed`            ``closing_speed_jacobian`` (one pair, or a robot and the
                                 fence centre as a static partner)
:func:`evaluate_tick`            ``_Tick.evaluate`` (exact prediction, row slacks, steering
                                 values)
:func:`build_rows`               ``_Tick.build`` + the constraint matrix of ``_Tick.solve``
                                 (``_rows_single``, ``_rows_pair``, ``_stack``, wheel rows)
:func:`tick_setup`               ``_Tick._floors_and_pairs`` (floors, bounds, pair screening)
:func:`qp_groups`,               the groups of ``safety_filter._solve_groups`` (connected
:func:`qp_groups_sparse`         components of "robots sharing a row"), dense or sparse rows
:func:`group_blocks`             each group's QP cut out of the whole one
:func:`finish_solution`          the end of ``_Tick.solve`` (clip to the box, keep nominal)
:func:`worst_values`             ``D.min``, ``C.min`` and ``_Tick.pair_min`` per robot
:func:`nominal_check`            ``_filter``'s "the nominal passes" test for many fleets
                                 (:func:`tick_setup` and :func:`evaluate_tick` per fleet)
===============================  ==========================================================

The Möbius map, the barrier terms and the fence clearance are those of
:mod:`mobius_formation.model.compiled.model` (no third copy of a formula); the scenario comes in
as ``par`` (:func:`~mobius_formation.model.compiled.params.pack_params`).  Positions are
physical [m]; ``crot = conj(exp(i phi0)) / r_d`` and ``oc`` (orbit centre) take them to the
normalised frame exactly as ``Geometry.to_normalised`` does.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
from numba import njit

from mobius_formation.model.compiled.model import barrier_terms, fence_clearance, mobius_map
from mobius_formation.model.compiled.params import (
    P_ALPHA,
    P_CONCENTRIC,
    P_DELTA_T,
    P_PHI0,
    P_SIGMA,
)

_J = dict(cache=True, nogil=True, error_model="numpy")

# the reference's constants (``safety_filter``): passed in where they are tunable, mirrored here
# where they are module constants of the reference (the tie test checks they agree)
TIGHTEN = 2e-6
TIGHTEN_ABS = 3e-7
STEER_ACTIVE = 0.05
INF_BOUND = 1e30
SOFT = 8  # DAQP's soft-row flag


# ---------------------------------------------------------------------------- arcs
@njit(**_J)
def arc_point(x0, y0, c0, s0, yaw0, v, w, h):
    """The exact unicycle arc (``arc_step``) from ``(x0, y0, yaw0)`` (``c0, s0 = cos, sin
    yaw0``) under ``(v, w)`` held for ``h`` [s]; returns ``(x, y, yaw)``."""
    dth = w * h
    if abs(dth) < 1e-9:
        a = h * (1 - dth**2 / 6)
        b = h * dth / 2
    else:
        a = math.sin(dth) / w
        b = (1 - math.cos(dth)) / w
    return x0 + v * (a * c0 - b * s0), y0 + v * (a * s0 + b * c0), yaw0 + dth


@njit(**_J)
def arc_derivatives(e0, v, w, t):
    """``dp/dv = e0 t phi(i w t)`` and ``dp/domega = i v e0 t^2 phi'(i w t)`` of the exact arc
    (``arc_jacobian``; ``e0 = exp(i yaw0)``, ``phi(s) = (e^s - 1) / s``, series below
    ``|s| = 1e-3``); complex."""
    s = 1j * (w * t)
    if abs(s) < 1e-3:
        phi = 1.0 + s / 2 + s * s / 6
        dphi = 0.5 + s / 3 + s * s / 8
    else:
        es = cmath.exp(s)
        phi = (es - 1.0) / s
        dphi = (s * es - es + 1.0) / (s * s)
    return e0 * t * phi, 1j * v * e0 * (t * t) * dphi


# ---------------------------------------------------------------------------- margins
@njit(**_J)
def _transformed(zr, zi, par):
    """``rho = f(z)``, ``f'(z)``, ``g(z)`` (complex) by the compiled Möbius map (the identity
    when the circles are concentric)."""
    if par[P_CONCENTRIC] != 0.0:
        return complex(zr, zi), 1.0 + 0j, 0j
    rr, ri, fr, fi, gr, gi, _, _ = mobius_map(zr, zi, par[P_ALPHA])
    return complex(rr, ri), complex(fr, fi), complex(gr, gi)


@njit(**_J)
def margin_point(x, y, yaw, par, crot, oc):
    """``D_k / delta_T^2`` (``-inf`` if not finite) and the fence clearance [m] of the centre
    at a physical pose (``Controller.margins``)."""
    r = (complex(x, y) - oc) * crot
    rho, fp, _ = _transformed(r.real, r.imag, par)
    gam = yaw - par[P_PHI0] + math.atan2(fp.imag, fp.real)
    dT2 = par[P_DELTA_T] ** 2
    _, _, D, _, _ = barrier_terms(rho.real, rho.imag, math.cos(gam), math.sin(gam),
                                  par[P_SIGMA], dT2)  # fmt: skip
    Dr = D / dT2
    if not math.isfinite(Dr):
        Dr = -math.inf
    return Dr, fence_clearance(r.real, r.imag, par)


@njit(**_J)
def margin_derivatives(x, y, yaw, dpv, dpw, tw, par, crot, oc, fcen, fsign):
    """Derivatives of ``D / delta_T^2`` and of the fence clearance in ``(v, omega)`` along the
    arc (``margin_jacobian`` with ``dp = (dpv, dpw)``, ``dyaw = (0, tw)``).

    Returns ``(dD_v, dD_w, dC_v, dC_w)``."""
    r = (complex(x, y) - oc) * crot
    rho, fp, g = _transformed(r.real, r.imag, par)
    gam = yaw - par[P_PHI0] + math.atan2(fp.imag, fp.real)
    sig = par[P_SIGMA]
    dT2 = par[P_DELTA_T] ** 2
    cg, sg = math.cos(gam), math.sin(gam)
    Er, Ei, _, _, _ = barrier_terms(rho.real, rho.imag, cg, sg, sig, dT2)
    se = sig * complex(cg, sg)
    drv = dpv * crot
    drw = dpw * crot
    dEv = fp * drv - se * (0.0 - (g * drv).imag)
    dEw = fp * drw - se * (tw - (g * drw).imag)
    k = -2.0 / dT2
    dDv = k * (Er * dEv.real + Ei * dEv.imag)
    dDw = k * (Er * dEw.real + Ei * dEw.imag)
    q = complex(x, y) - fcen
    aq = abs(q)
    u = q / (aq if aq > 0 else 1.0)
    dCv = fsign * (u.real * dpv.real + u.imag * dpv.imag)
    dCw = fsign * (u.real * dpw.real + u.imag * dpw.imag)
    return dDv, dDw, dCv, dCw


@njit(**_J)
def closing_speed(qi, qj, yi, yj, vi, vj, dpiv, dpiw, dpjv, dpjw, twi, twj, gd):
    """``d``, ``d_dot`` of a pair and the gradient of ``d + gd d_dot`` in
    ``(v_i, omega_i, v_j, omega_j)`` (``closing_speed_jacobian`` with ``dyaw = (0, tw)``).

    Returns ``(d, d_dot, g0, g1, g2, g3)``."""
    q = qi - qj
    d = abs(q)
    cu = (q / (d if d > 0 else 1.0)).conjugate()
    ei = cmath.exp(1j * yi)
    ej = cmath.exp(1j * yj)
    cw = cu * (vi * ei - vj * ej)
    inv_d = 1.0 / (d if d > 0 else math.inf)
    icw = cw.imag
    dq0, dq1, dq2, dq3 = cu * dpiv, cu * dpiw, cu * (-dpjv), cu * (-dpjw)
    dV1 = ei * (1j * vi * twi)
    dV3 = -ej * (1j * vj * twj)
    g0 = dq0.real + gd * (dq0.imag * icw * inv_d + (cu * ei).real)
    g1 = dq1.real + gd * (dq1.imag * icw * inv_d + (cu * dV1).real)
    g2 = dq2.real + gd * (dq2.imag * icw * inv_d + (cu * -ej).real)
    g3 = dq3.real + gd * (dq3.imag * icw * inv_d + (cu * dV3).real)
    return d, cw.real, g0, g1, g2, g3


# ---------------------------------------------------------------------------- the tick
@njit(**_J)
def evaluate_tick(x0, y0, yaw0, v, w, t_all, T, par, crot, oc, fcen, fsign, fR, radius,
                  bD, bC, pi, pj, bP, si, sj, s_floor, kgain, fi, C_floor):  # fmt: skip
    """Exact prediction under ``(v, w)`` (N,) at the checkpoints ``t_all`` (the first ``T``;
    the last one the steering look-ahead when ``t_all.size > T``): positions, headings, the
    margins, the row slacks (``inf`` where no row) and the steering values.

    Returns ``(X, Y, TH, D, C, sD, sC, sP, psi, psiC, worst)``."""
    n = x0.size
    nt = t_all.size
    X = np.empty((n, nt))
    Y = np.empty((n, nt))
    TH = np.empty((n, nt))
    D = np.empty((n, T))
    C = np.empty((n, T))
    sD = np.empty((n, T))
    sC = np.empty((n, T))
    worst = math.inf
    for k in range(n):
        c0, s0 = math.cos(yaw0[k]), math.sin(yaw0[k])
        for t in range(nt):
            X[k, t], Y[k, t], TH[k, t] = arc_point(x0[k], y0[k], c0, s0, yaw0[k], v[k], w[k],
                                                   t_all[t])  # fmt: skip
        for t in range(T):
            Dr, clr = margin_point(X[k, t], Y[k, t], TH[k, t], par, crot, oc)
            D[k, t] = Dr
            C[k, t] = clr - radius
            sD[k, t] = Dr - bD[k, t] if math.isfinite(bD[k, t]) else math.inf
            sC[k, t] = C[k, t] - bC[k, t] if math.isfinite(bC[k, t]) else math.inf
            worst = min(worst, sD[k, t], sC[k, t])
    P = pi.size
    sP = np.empty((P, T))
    for q in range(P):
        i, j = pi[q], pj[q]
        for t in range(T):
            sP[q, t] = abs(complex(X[i, t] - X[j, t], Y[i, t] - Y[j, t])) - bP[q, t]
            worst = min(worst, sP[q, t])
    S = si.size
    psi = np.empty(S)
    for q in range(S):
        i, j = si[q], sj[q]
        qq = complex(X[i, T], Y[i, T]) - complex(X[j, T], Y[j, T])
        d = abs(qq)
        W = v[i] * cmath.exp(1j * TH[i, T]) - v[j] * cmath.exp(1j * TH[j, T])
        d_dot = (qq.conjugate() * W).real / (d if d > 0 else math.inf)
        psi[q] = d - s_floor[q] + kgain * d_dot
    F = fi.size
    psiC = np.empty(F)
    for q in range(F):
        i = fi[q]
        d, d_dot, _, _, _, _ = closing_speed(complex(X[i, T], Y[i, T]), fcen, TH[i, T], 0.0,
                                             v[i], 0.0, 0j, 0j, 0j, 0j, 0.0, 0.0, 0.0)  # fmt: skip
        Cq = fsign * (d - fR) - radius
        psiC[q] = Cq - C_floor[i] + fsign * kgain * d_dot
    return X, Y, TH, D, C, sD, sC, sP, psi, psiC, worst


@njit(**_J)
def worst_values(D, C, X, Y, T):
    """Per robot: worst ``D / delta_T^2`` and clearance over the checkpoints and the worst
    distance to any other robot (``inf`` alone)."""
    n = D.shape[0]
    Dm = np.empty(n)
    Cm = np.empty(n)
    Pm = np.full(n, math.inf)
    for k in range(n):
        Dm[k] = D[k].min()
        Cm[k] = C[k].min()
    for i in range(n):
        for j in range(i + 1, n):
            for t in range(T):
                d = abs(complex(X[i, t] - X[j, t], Y[i, t] - Y[j, t]))
                if d < Pm[i]:
                    Pm[i] = d
                if d < Pm[j]:
                    Pm[j] = d
    return Dm, Cm, Pm


@njit(**_J)
def _box_drop(g, lo, hi, z):
    """The largest decrease of ``g (z' - z)`` over ``z'`` in ``[lo, hi]`` (one coordinate)."""
    return max(-g * (lo - z), -g * (hi - z))


@njit(**_J)
def _single_row(val, b, dv, dw, zv, zw, lo_v, hi_v, lo_w, hi_w, stop, m, cols, vals, rhs, cnt):
    """One row of a robot's value (``_rows_single``): appended at ``cnt`` unless pruned;
    returns the new count."""
    if not (math.isfinite(val) and math.isfinite(b) and math.isfinite(dv)
            and math.isfinite(dw)):  # fmt: skip
        return cnt
    s = math.hypot(dv, dw)
    if not s > 1e-12:
        return cnt
    drop = _box_drop(dv, lo_v, hi_v, zv) + _box_drop(dw, lo_w, hi_w, zw)
    if val - b > drop + 1e-12:
        return cnt
    tight = min(TIGHTEN_ABS, 0.5 * max(stop - b, 0.0))
    cols[cnt, 0], cols[cnt, 1], cols[cnt, 2], cols[cnt, 3] = 2 * m, 2 * m + 1, -1, -1
    vals[cnt, 0], vals[cnt, 1] = -dv / s, -dw / s
    rhs[cnt] = (val - b - tight - dv * zv - dw * zw) / s
    return cnt + 1


@njit(**_J)
def _pair_row(val, b, g0, g1, g2, g3, i, j, active, colx, lo, hi, v, w, stop,
              cols, vals, rhs, own, cnt):  # fmt: skip
    """One row of a pair (``_rows_pair``): inactive robots' gradients dropped; appended at
    ``cnt`` unless pruned; returns the new count."""
    ai, aj = active[i], active[j]
    if not ai:
        g0, g1 = 0.0, 0.0
    if not aj:
        g2, g3 = 0.0, 0.0
    s = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2 + g3 * g3)
    if not (s > 1e-12 and math.isfinite(val)):
        return cnt
    drop = _box_drop(g0, lo[i, 0], hi[i, 0], v[i]) + _box_drop(g1, lo[i, 1], hi[i, 1], w[i])
    drop += _box_drop(g2, lo[j, 0], hi[j, 0], v[j]) + _box_drop(g3, lo[j, 1], hi[j, 1], w[j])
    if val - b > drop + 1e-12:
        return cnt
    q0, q1, q2, q3 = g0 / s, g1 / s, g2 / s, g3 / s
    tight = min(TIGHTEN_ABS, 0.5 * max(stop - b, 0.0))
    lin = (val - b - tight) / s
    lin -= (q0 * v[i] + q1 * w[i]) + (q2 * v[j] + q3 * w[j])
    cols[cnt, 0] = 2 * colx[i] if ai else -1
    cols[cnt, 1] = 2 * colx[i] + 1 if ai else -1
    cols[cnt, 2] = 2 * colx[j] if aj else -1
    cols[cnt, 3] = 2 * colx[j] + 1 if aj else -1
    vals[cnt, 0], vals[cnt, 1], vals[cnt, 2], vals[cnt, 3] = -q0, -q1, -q2, -q3
    rhs[cnt] = lin
    own[cnt, 0] = i if ai else -1
    own[cnt, 1] = j if aj else -1
    return cnt + 1


@njit(**_J)
def build_rows(X, Y, TH, D, C, psi, v, w, yaw0, t_all, T, par, crot, oc, fcen, fsign, fR,
               radius, idx, colx, lb, ub, lo_all, hi_all, active, bD, bC, D0, C0, pi, pj, bP,
               d0p, si, sj, kgain, fi, C_floor, half, wheel_max, dense=True):  # fmt: skip
    """The QP's constraint rows linearised at ``(v, w)`` (``_Tick.build`` and the matrix of
    ``_Tick.solve``), normalised to unit gradient and tightened, in the reference's order:
    exact rows (margins and clearances per active robot, then pairs), steering rows (pairs,
    then fence), wheel-speed rows.

    Returns ``(A, bu, bl, sense, owner, R, S, cols, vals)``: ``A`` (R + S + 2M, 2M) (no rows
    unless ``dense``), the bounds with the ``2M`` simple bounds first (DAQP's layout),
    ``sense`` flagging the steering rows soft, ``owner`` (R, 2) the robots of each exact row
    (-1: none), ``R`` exact and ``S`` steering rows, and every row's columns and values
    (R + S + 2M, 4) (-1: no column), the matrix in sparse form."""
    n = v.size
    M = idx.size
    nt = t_all.size
    P = pi.size
    S_all = si.size
    F = fi.size
    tw_look = t_all[nt - 1]
    # arc derivatives at every checkpoint (and the look-ahead)
    dpv = np.empty((n, nt), np.complex128)
    dpw = np.empty((n, nt), np.complex128)
    for k in range(n):
        e0 = cmath.exp(1j * yaw0[k])
        for t in range(nt):
            dpv[k, t], dpw[k, t] = arc_derivatives(e0, v[k], w[k], t_all[t])
    cap = M * 2 * T + P * T + S_all + F + 2 * M
    cols = np.empty((cap, 4), np.int64)
    vals = np.zeros((cap, 4))
    rhs = np.empty(cap)
    own = np.full((cap, 2), -1, np.int64)
    cnt = 0
    # exact rows of each active robot: its margins over the checkpoints, then its clearances
    dDv = np.empty(T)
    dDw = np.empty(T)
    dCv = np.empty(T)
    dCw = np.empty(T)
    for m in range(M):
        k = idx[m]
        for t in range(T):
            dDv[t], dDw[t], dCv[t], dCw[t] = margin_derivatives(
                X[k, t], Y[k, t], TH[k, t], dpv[k, t], dpw[k, t], t_all[t], par, crot, oc,
                fcen, fsign,
            )  # fmt: skip
        for t in range(T):
            c0 = cnt
            cnt = _single_row(D[k, t], bD[k, t], dDv[t], dDw[t], v[k], w[k], lb[m, 0], ub[m, 0],
                              lb[m, 1], ub[m, 1], D0[k], m, cols, vals, rhs, cnt)  # fmt: skip
            if cnt > c0:
                own[c0, 0] = k
        for t in range(T):
            c0 = cnt
            cnt = _single_row(C[k, t], bC[k, t], dCv[t], dCw[t], v[k], w[k], lb[m, 0], ub[m, 0],
                              lb[m, 1], ub[m, 1], C0[k], m, cols, vals, rhs, cnt)  # fmt: skip
            if cnt > c0:
                own[c0, 0] = k
    # pair distances
    for q in range(P):
        i, j = pi[q], pj[q]
        for t in range(T):
            qq = complex(X[i, t] - X[j, t], Y[i, t] - Y[j, t])
            d = abs(qq)
            cu = (qq / (d if d > 0 else 1.0)).conjugate()
            g0 = (cu * dpv[i, t]).real
            g1 = (cu * dpw[i, t]).real
            g2 = -(cu * dpv[j, t]).real
            g3 = -(cu * dpw[j, t]).real
            cnt = _pair_row(d, bP[q, t], g0, g1, g2, g3, i, j, active, colx, lo_all, hi_all, v,
                            w, d0p[q], cols, vals, rhs, own, cnt)  # fmt: skip
    R = cnt
    # steering rows of the pairs (soft)
    for q in range(S_all):
        if not psi[q] < STEER_ACTIVE:
            continue
        i, j = si[q], sj[q]
        _, _, g0, g1, g2, g3 = closing_speed(
            complex(X[i, T], Y[i, T]), complex(X[j, T], Y[j, T]), TH[i, T], TH[j, T], v[i], v[j],
            dpv[i, T], dpw[i, T], dpv[j, T], dpw[j, T], tw_look, tw_look, kgain,
        )  # fmt: skip
        cnt = _pair_row(psi[q], 0.0, g0, g1, g2, g3, i, j, active, colx, lo_all, hi_all, v, w,
                        0.0, cols, vals, rhs, own, cnt)  # fmt: skip
    # steering rows of the fence (soft)
    for q in range(F):
        i = fi[q]
        d, d_dot, g0, g1, _, _ = closing_speed(
            complex(X[i, T], Y[i, T]), fcen, TH[i, T], 0.0, v[i], 0.0, dpv[i, T], dpw[i, T],
            0j, 0j, tw_look, 0.0, kgain,
        )  # fmt: skip
        Cq = fsign * (d - fR) - radius
        ps = Cq - C_floor[i] + fsign * kgain * d_dot
        if not ps < STEER_ACTIVE:
            continue
        m = colx[i]
        c0 = cnt
        cnt = _single_row(ps, 0.0, fsign * g0, fsign * g1, v[i], w[i], lb[m, 0], ub[m, 0],
                          lb[m, 1], ub[m, 1], 0.0, m, cols, vals, rhs, cnt)  # fmt: skip
        if cnt > c0:
            own[c0, 0] = i
    S = cnt - R
    # the dense problem in DAQP's layout
    nrow = R + S + 2 * M
    A = np.zeros((nrow if dense else 0, 2 * M))
    bu = np.empty(2 * M + nrow)
    bl = np.empty(2 * M + nrow)
    sense = np.zeros(2 * M + nrow, np.intc)
    for m in range(M):
        bu[2 * m], bu[2 * m + 1] = ub[m, 0], ub[m, 1]
        bl[2 * m], bl[2 * m + 1] = lb[m, 0], lb[m, 1]
    for r in range(R + S):
        if dense:
            for c in range(4):
                if cols[r, c] >= 0:
                    A[r, cols[r, c]] = vals[r, c]
        bu[2 * M + r] = rhs[r] - TIGHTEN
        bl[2 * M + r] = -INF_BOUND
        if r >= R:
            sense[2 * M + r] = SOFT
    for m in range(M):
        e = R + S + 2 * m
        for r, sg in ((e, 1.0), (e + 1, -1.0)):
            cols[r, 0], cols[r, 1], cols[r, 2], cols[r, 3] = 2 * m, 2 * m + 1, -1, -1
            vals[r, 0], vals[r, 1], vals[r, 2], vals[r, 3] = 1.0, sg * half, 0.0, 0.0
            if dense:
                A[r, 2 * m], A[r, 2 * m + 1] = 1.0, sg * half
        bu[2 * M + e], bu[2 * M + e + 1] = wheel_max, wheel_max
        bl[2 * M + e], bl[2 * M + e + 1] = -INF_BOUND, -INF_BOUND
    return A, bu, bl, sense, own[:R].copy(), R, S, cols[:nrow].copy(), vals[:nrow].copy()


@njit(**_J)
def finish_solution(z, v, w, v_nom, w_nom, idx, lb, ub, omega_max, wheel_max, half):
    """The QP's solution ``z`` (2M,) to commands (N,): clipped to the box and the turn-rate
    limit at the clipped speed (``_omega_limit``); robots left at their nominal command (to
    ``1e-10``) keep it bit for bit; the others keep ``(v, w)``."""
    vn = v.copy()
    wn = w.copy()
    for m in range(idx.size):
        k = idx[m]
        vz = min(max(z[2 * m], lb[m, 0]), ub[m, 0])
        wl = max(min(omega_max, (wheel_max - abs(vz)) / half), 0.0)
        wz = min(max(z[2 * m + 1], -wl), wl)
        if abs(vz - v_nom[k]) <= 1e-10 and abs(wz - w_nom[k]) <= 1e-10:
            vn[k], wn[k] = v_nom[k], w_nom[k]
        else:
            vn[k], wn[k] = vz, wz
    return vn, wn


@njit(**_J)
def _union(parent, a, b):
    """Union-find: join the groups of robots ``a`` and ``b`` (path halving; the smaller robot
    becomes the root, so a root is the smallest robot of its group)."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    while parent[b] != b:
        parent[b] = parent[parent[b]]
        b = parent[b]
    if a != b:
        if a < b:
            parent[b] = a
        else:
            parent[a] = b


@njit(**_J)
def _labels(parent, first, M, nrow):
    """``(K, lab (M,), rlab (rows,))`` of a finished union-find: groups numbered in the order
    of their first robot, each robot's and each row's group (-1: a row with no robot)."""
    lab = np.empty(M, np.int64)
    K = 0
    for m in range(M):  # roots are the smallest robot of their group: seen first
        a = m
        while parent[a] != a:
            a = parent[a]
        if a == m:
            lab[m] = K
            K += 1
        else:
            lab[m] = lab[a]
    rlab = np.full(nrow, -1, np.int64)
    for r in range(nrow):
        if first[r] >= 0:
            rlab[r] = lab[first[r]]
    return K, lab, rlab


@njit(**_J)
def qp_groups(A):
    """The independent groups of the QP's rows ``A`` (rows, 2M) (columns ``2m, 2m + 1`` are
    robot ``m``'s): connected components of "robots sharing a row", by union-find.

    Returns ``(K, lab (M,), rlab (rows,))``: the number of groups, numbered in the order of
    their first robot, and each robot's and each row's group (-1: a row of zeros)."""
    nrow, ncol = A.shape
    M = ncol // 2
    parent = np.arange(M)
    first = np.full(nrow, -1, np.int64)
    for r in range(nrow):
        for c in range(ncol):
            if A[r, c] != 0.0:
                m = c // 2
                if first[r] < 0:
                    first[r] = m
                    continue
                _union(parent, first[r], m)
    return _labels(parent, first, M, nrow)


@njit(**_J)
def group_blocks(A, bu, bl, soft, K, lab, rlab, znom, cols_s, vals_s):
    """Each group's QP (:func:`qp_groups`) cut out of the whole one (DAQP's layout: ``bu``,
    ``bl``, ``soft`` with the ``2M`` simple bounds first), in flat buffers: group ``g``'s
    columns are ``cols[ccut[g]:ccut[g + 1]]`` (robot order), its rows
    ``rows[rcut[g]:rcut[g + 1]]`` (row order), its matrix ``Ab[aoff[g]:aoff[g + 1]]`` (row
    major) and its bounds and flags ``bub``, ``blb``, ``sb`` at ``boff[g]:boff[g + 1]`` (its
    simple bounds, then its rows).  ``nominal_ok[g]``: ``znom`` meets every bound and row of
    the group (then it is the group's optimum: the cost's minimum).  The first
    ``cols_s.shape[0]`` rows are read from their sparse form ``cols_s``, ``vals_s``
    (:func:`build_rows`: all rows, and ``A`` may have none; or empty (0, 4) arrays: all from
    ``A``), the others from ``A``.

    Returns ``(cols, ccut, rows, rcut, Ab, aoff, bub, blb, sb, boff, nominal_ok)``."""
    nrow, ncol = rlab.size, A.shape[1]
    M = ncol // 2
    nr = np.zeros(K, np.int64)
    nc = np.zeros(K, np.int64)
    for r in range(nrow):
        if rlab[r] >= 0:
            nr[rlab[r]] += 1
    for m in range(M):
        nc[lab[m]] += 2
    ccut = np.zeros(K + 1, np.int64)
    rcut = np.zeros(K + 1, np.int64)
    aoff = np.zeros(K + 1, np.int64)
    boff = np.zeros(K + 1, np.int64)
    for g in range(K):
        ccut[g + 1] = ccut[g] + nc[g]
        rcut[g + 1] = rcut[g] + nr[g]
        aoff[g + 1] = aoff[g] + nr[g] * nc[g]
        boff[g + 1] = boff[g] + nr[g] + nc[g]
    cols = np.empty(ncol, np.int64)
    rows = np.empty(rcut[K], np.int64)
    fill = ccut[:K].copy()
    for m in range(M):
        g = lab[m]
        cols[fill[g]] = 2 * m
        cols[fill[g] + 1] = 2 * m + 1
        fill[g] += 2
    fill = rcut[:K].copy()
    for r in range(nrow):
        g = rlab[r]
        if g >= 0:
            rows[fill[g]] = r
            fill[g] += 1
    Ab = np.empty(aoff[K])
    bub = np.empty(boff[K])
    blb = np.empty(boff[K])
    sb = np.empty(boff[K], np.intc)
    ok = np.ones(K, np.bool_)
    nsp = cols_s.shape[0]
    pos = np.empty(ncol, np.int64)
    for g in range(K):
        c0, c1 = ccut[g], ccut[g + 1]
        w = c1 - c0
        b = boff[g]
        for j in range(w):
            c = cols[c0 + j]
            bub[b + j], blb[b + j], sb[b + j] = bu[c], bl[c], soft[c]
            if not (bl[c] <= znom[c] <= bu[c]):
                ok[g] = False
        b += w
        for j in range(w):
            pos[cols[c0 + j]] = j
        a = aoff[g]
        for i in range(rcut[g], rcut[g + 1]):
            r = rows[i]
            lhs = 0.0
            if r < nsp:
                for j in range(w):
                    Ab[a + j] = 0.0
                for k in range(4):
                    c = cols_s[r, k]
                    if c >= 0 and vals_s[r, k] != 0.0:
                        Ab[a + pos[c]] = vals_s[r, k]
                        lhs += vals_s[r, k] * znom[c]
            else:
                for j in range(w):
                    c = cols[c0 + j]
                    Ab[a + j] = A[r, c]
                    lhs += A[r, c] * znom[c]
            a += w
            bub[b], blb[b], sb[b] = bu[ncol + r], bl[ncol + r], soft[ncol + r]
            if not (bl[ncol + r] <= lhs <= bu[ncol + r]):
                ok[g] = False
            b += 1
    return cols, ccut, rows, rcut, Ab, aoff, bub, blb, sb, boff, ok


@njit(**_J)
def tick_setup(x0, y0, D0, C0, v_nom, active, times, decay, min_D, min_C, no_worse, sep, v_max,
               steer, steer_fence, reach_gain):  # fmt: skip
    """The floors, the per-checkpoint bounds and the screened pairs of a tick
    (``_Tick._floors_and_pairs``) from the margins ``D0`` (``D / delta_T^2``, ``-inf`` if not
    finite) and body clearances ``C0`` at the start (``decay`` (T,): the barrier condition's
    factor at the checkpoints ``times``; ``reach_gain = pair_lookahead_s +
    pair_speed_gain_s``).

    Returns ``(D_floor, C_floor, bD, bC, pi, pj, d0p, floorp, bP, P_floor, si, sj, s_floor,
    fi)``."""
    n = x0.size
    T = times.size
    Df = np.empty(n)
    Cf = np.empty(n)
    bD = np.empty((n, T))
    bC = np.empty((n, T))
    for k in range(n):
        Df[k] = min(min_D, D0[k])
        Cf[k] = min(min_C, C0[k])
        for t in range(T):
            b = Df[k] + max(D0[k] - Df[k], 0.0) * decay[t]
            b -= no_worse if D0[k] < min_D else 0.0
            bD[k, t] = b if (active[k] and math.isfinite(b)) else math.inf
            b = Cf[k] + max(C0[k] - Cf[k], 0.0) * decay[t]
            b -= no_worse if C0[k] < min_C else 0.0
            bC[k, t] = b if (active[k] and math.isfinite(b)) else math.inf
    P = n * (n - 1) // 2
    pi = np.empty(P, np.int64)
    pj = np.empty(P, np.int64)
    d0p = np.empty(P)
    floorp = np.empty(P)
    bP = np.empty((P, T))
    si = np.empty(P, np.int64)
    sj = np.empty(P, np.int64)
    s_floor = np.empty(P)
    P_floor = np.full(n, math.inf)
    cnt = 0
    scnt = 0
    for i in range(n):
        for j in range(i + 1, n):
            if not (active[i] or active[j]):
                continue
            d0 = abs(complex(x0[i] - x0[j], y0[i] - y0[j]))
            fl = min(sep, d0)
            spi = v_max if active[i] else abs(v_nom[i])
            spj = v_max if active[j] else abs(v_nom[j])
            need = False
            for t in range(T):
                if (d0 - fl) * (1.0 - decay[t]) <= (spi + spj) * times[t] + 1e-12:
                    need = True
                    break
            if need:
                pi[cnt], pj[cnt], d0p[cnt], floorp[cnt] = i, j, d0, fl
                for t in range(T):
                    b = fl + (d0 - fl) * decay[t]
                    bP[cnt, t] = b - (no_worse if d0 < sep else 0.0)
                P_floor[i] = min(P_floor[i], fl)
                P_floor[j] = min(P_floor[j], fl)
                cnt += 1
            if steer:
                reach = ((abs(v_nom[i]) + 0.05) + (abs(v_nom[j]) + 0.05)) * reach_gain + 0.02
                if d0 - fl <= reach:
                    si[scnt], sj[scnt], s_floor[scnt] = i, j, fl
                    scnt += 1
    fi = np.empty(n, np.int64)
    fcnt = 0
    if steer_fence:
        for k in range(n):
            if active[k] and C0[k] - Cf[k] <= (abs(v_nom[k]) + 0.05) * reach_gain + 0.02:
                fi[fcnt] = k
                fcnt += 1
    return (Df, Cf, bD, bC, pi[:cnt].copy(), pj[:cnt].copy(), d0p[:cnt].copy(),
            floorp[:cnt].copy(), bP[:cnt].copy(), P_floor, si[:scnt].copy(), sj[:scnt].copy(),
            s_floor[:scnt].copy(), fi[:fcnt].copy())  # fmt: skip


@njit(**_J)
def qp_groups_sparse(cols, vals, M):
    """:func:`qp_groups` from the rows in sparse form (``cols``, ``vals`` (rows, 4), -1: no
    column; :func:`build_rows`): the same groups without scanning a dense matrix."""
    nrow = cols.shape[0]
    parent = np.arange(M)
    first = np.full(nrow, -1, np.int64)
    for r in range(nrow):
        for k in range(4):
            c = cols[r, k]
            if c < 0 or vals[r, k] == 0.0:
                continue
            m = c // 2
            if first[r] < 0:
                first[r] = m
                continue
            _union(parent, first[r], m)
    return _labels(parent, first, M, nrow)


@njit(**_J)
def _nan_min(a):
    """``a.min(initial=inf)`` as numpy takes it: NaN if some value is NaN."""
    m = math.inf
    for q in range(a.size):
        if a[q] != a[q]:
            return math.nan
        m = min(m, a[q])
    return m


@njit(**_J)
def nominal_check(X0, Y0, YAW0, V, W, D0, C0, times, decay, min_D, min_C, no_worse, sep, v_max,
                  steer, steer_fence, reach_gain, t_all, par, crot, oc, fcen, fsign, fR, radius,
                  kgain):  # fmt: skip
    """The nominal's exact check of ``B`` independent fleets (rows of the (B, N) arrays; every
    robot active): per fleet, :func:`tick_setup` then :func:`evaluate_tick` under the nominal
    ``(V, W)``, as ``safety_filter._CompiledTick`` runs them (the arguments of
    :func:`tick_setup` after ``decay``, then those of :func:`evaluate_tick` that are not
    per-tick arrays).

    Returns ``(worst (B,), steer_min (B,))``: :func:`evaluate_tick`'s ``worst`` and the
    smallest steering value as ``_filter`` computes it (``inf`` if none)."""
    B, n = X0.shape
    T = times.size
    active = np.ones(n, np.bool_)
    worst = np.empty(B)
    steer_min = np.empty(B)
    for b in range(B):
        (_, Cf, bD, bC, pi, pj, _, _, bP, _, si, sj, s_floor, fi) = tick_setup(
            X0[b], Y0[b], D0[b], C0[b], V[b], active, times, decay, min_D, min_C, no_worse,
            sep, v_max, steer, steer_fence, reach_gain,
        )  # fmt: skip
        res = evaluate_tick(X0[b], Y0[b], YAW0[b], V[b], W[b], t_all, T, par, crot, oc, fcen,
                            fsign, fR, radius, bD, bC, pi, pj, bP, si, sj, s_floor, kgain, fi,
                            Cf)  # fmt: skip
        # ``min(psi.min(initial=inf), psiC.min(initial=inf))`` as ``_filter`` takes it: each
        # minimum NaN if a value is NaN, the two combined by Python's ``min`` (the first
        # unless the second is smaller)
        a = _nan_min(res[8])
        c = _nan_min(res[9])
        worst[b] = res[10]
        steer_min[b] = c if c < a else a
    return worst, steer_min
