"""Compiled (numba, cached on disk) barrier-chart kernels and Radau IIA loop.

The mixed ordinary/chart system of :mod:`mobius_formation.chart` compiled: agents in
ordinary mode carry ``[Re rho, Im rho, s, gamma]`` (transformed plane), agents in the chart
``[ell, beta, P, s]`` with branch ``c = +-1`` (``docs/barrier_chart.md``).  The right-hand
side (:func:`mixed_eval`) and its analytic Jacobian (4x4 blocks per agent plus the neighbour
coupling through ``gamma``, over the CSR lists; unit weights as in :mod:`._kernels`) are
transcriptions of :class:`~mobius_formation.chart.MixedTerms`,
:func:`~mobius_formation.chart.rhs_mixed` and :func:`~mobius_formation.chart.jac_mixed`.

:func:`advance_chart` is the Radau IIA step loop of :mod:`._radau_kernels` (scipy's Radau with
the barrier rules) on the mixed system, with the per-agent mode switching of
:func:`mobius_formation.engines.chart_radau.integrate_chart` inside the compiled loop: after an
accepted step, ordinary agents with ``D/delta_T^2 < enter`` enter the chart, chart agents with
``D/delta_T^2 > leave`` or ``|eps P| > 0.5`` leave it; the state is converted and the
integrator restarts (fresh ``f``, Jacobian, LU, initial step, no step history), as the
reference restarts scipy's solver.  Diagnostics (log margins, speed ratio, geofence clearance
accurate for chart agents, ``V`` with ``S`` from the log margins) follow the reference's
``observe``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import _kernels as kn
from . import _radau_kernels as rk

__all__ = [
    "NT",
    "mixed_eval",
    "to_chart1",
    "from_chart1",
    "advance_chart",
    "sample_terms",
    "CST",
    "CIST",
]

# rows of the per-agent term array ``tm`` (NT, N)
(
    _GAM,
    _CR,
    _CI,
    _LCR,
    _LCI,
    _TAU,
    _DTS,
    _B,
    _LOGD,
    _DRAT,
    _S,
    _SE,
    _Q,
    _NU,
    _OM,
    _W,
    _EPSR,
    _PR,
    _XR,
    _CC,
    _AR,
    _BR,
    _GR,
    _DR,
    _MR,
    _ER,
    _EI,
    _RR,
    _RI,
) = range(29)
NT = 29

#: Float state slots of :func:`advance_chart`.
CST = (
    "t",
    "min_log",
    "min_log_t",
    "max_spr",
    "min_clr",
    "min_clr_t",
    "V_prev",
    "V0",
    "max_V_inc",
    "V_tol",
    "stop_t",
    "V_final",
    "t_end_chunk",
)
#: Integer state slots.
CIST = (
    "status",
    "n_out",
    "n_steps",
    "n_rej_barrier",
    "nfev",
    "njev",
    "nlu",
    "min_agent",
    "min_clr_agent",
    "lyap_ok",
    "stop_agent",
    "nbuf",
    "nsw",
    "started",
    "n_rej_error",
    "n_newton_fail",
    "stop_kind",
)
(
    _T,
    _MINLOG,
    _MINLOGT,
    _MAXSPR,
    _MINCLR,
    _MINCLRT,
    _VPREV,
    _V0,
    _MAXVINC,
    _VTOL,
    _STOPT,
    _VFIN,
    _TCH,
) = range(13)
(
    _STATUS,
    _NOUT,
    _NSTEPS,
    _NREJB,
    _NFEV,
    _NJEV,
    _NLU,
    _MINA,
    _MINCLRA,
    _LYAPOK,
    _STOPA,
    _NBUF,
    _NSW,
    _STARTED,
    _NREJE,
    _NNF,
    _STOPK,
) = range(17)
#: Status codes (0: budget exhausted, call again; 5: a record buffer is full, grow it).
CSTATUS_NAMES = {
    0: "running",
    1: "success",
    2: "barrier_resolution_lost",
    3: "step_failed",
    4: "initial_state_outside_domain",
    5: "buffer_full",
}

# extra parameters appended to ``kn.pack_params``: image fence radius, fence outside f(C)?
_PRF = kn.NPAR
_PFO = kn.NPAR + 1
NCPAR = kn.NPAR + 2

_HALF_PI = 0.5 * math.pi


@njit(cache=True, nogil=True, error_model="numpy")
def to_chart1(dT, sig, rr, ri, s, gam):
    """Ordinary transformed state of one agent -> ``(ell, beta, P, s, c)``."""
    cg = math.cos(gam)
    sg = math.sin(gam)
    Er = rr - sig * sg
    Ei = ri + sig * cg
    aE = math.hypot(Er, Ei)
    eps = dT - aE
    beta = math.atan2(Ei, Er)
    c = 1.0 if math.sin(gam - beta) >= 0 else -1.0
    m = Er * cg + Ei * sg
    P = -c * (m / aE) / eps
    return math.log(eps), beta, P, s, c


@njit(cache=True, nogil=True, error_model="numpy")
def from_chart1(dT, sig, ell, beta, P, s, c):
    """Chart state of one agent -> ordinary ``(Re rho, Im rho, s, gamma)``."""
    eps = math.exp(ell)
    x = eps * P
    if x > 1.0:
        x = 1.0
    elif x < -1.0:
        x = -1.0
    gam = beta + c * _HALF_PI + math.asin(x)
    aE = dT - eps
    rr = aE * math.cos(beta) + sig * math.sin(gam)
    ri = aE * math.sin(beta) - sig * math.cos(gam)
    return rr, ri, s, gam


@njit(cache=True, nogil=True, error_model="numpy")
def agent_heading(y, o, k, mk, c, tm):
    """Heading ``gamma`` of agent ``k`` (mixed state ``y[o:o+4]``, chart mode ``mk``, branch
    ``c``) into ``tm[:, k]`` (``_GAM``, ``_CR``, ``_CI``, ``_S`` and the chart rows).
    Returns ``False`` if a chart agent has ``|eps P| >= 1`` (outside the chart's domain)."""
    ok = True
    if mk:
        eps = math.exp(y[o])
        P = y[o + 2]
        x = eps * P
        if not (abs(x) < 1.0):
            ok = False
        xc = min(1.0, max(-1.0, x))
        gam = y[o + 1] + c * _HALF_PI + math.asin(xc)
        tm[_S, k] = y[o + 3]
        tm[_EPSR, k] = eps
        tm[_PR, k] = P
        tm[_XR, k] = x
        tm[_CC, k] = math.sqrt(max(1.0 - x * x, 0.0))
    else:
        gam = y[o + 3]
        tm[_S, k] = y[o + 2]
    tm[_GAM, k] = gam
    tm[_CR, k] = math.cos(gam)
    tm[_CI, k] = math.sin(gam)
    return ok


@njit(cache=True, nogil=True, error_model="numpy")
def agent_terms(y, o, k, mk, c, par, deg, sr, si, f, tm):  # noqa: C901
    """Right-hand side ``f[o:o+4]`` of agent ``k`` (after :func:`agent_heading`) given its
    degree ``deg`` and the sum ``sr + i si`` of its neighbours' ``e^{i gamma_j}``, which is
    all the graph coupling ``tau_k = Im(conj(c_k) (L c)_k)`` needs.  Fills ``tm[:, k]``.
    Returns ``True`` when the agent is strictly inside the domain and ``f`` is finite."""
    sig = par[3]
    dT = par[4]
    dT2 = dT * dT
    s_d = par[5]
    dS = par[6]
    k1 = par[7]
    k2 = par[8]
    kk = par[9] / sig
    ok = True
    cr = tm[_CR, k]
    ci = tm[_CI, k]
    lcr = deg * cr - sr
    lci = deg * ci - si
    tm[_LCR, k] = lcr
    tm[_LCI, k] = lci
    tm[_TAU, k] = cr * lci - ci * lcr
    tm[_DTS, k] = deg - (cr * lcr + ci * lci)
    if mk:
        eps = tm[_EPSR, k]
        P = tm[_PR, k]
        a = dT - eps
        b = 2.0 * dT - eps
        tm[_AR, k] = a
        tm[_BR, k] = b
        B = -c * a * P / b
        tm[_DRAT, k] = eps * b / dT2
        tm[_LOGD, k] = y[o] + math.log(b) - 2.0 * math.log(dT)
    else:
        rr = y[o]
        ri = y[o + 1]
        Er = rr - sig * ci
        Ei = ri + sig * cr
        D = dT2 - (Er * Er + Ei * Ei)
        m = rr * cr + ri * ci
        B = m / D
        tm[_RR, k] = rr
        tm[_RI, k] = ri
        tm[_ER, k] = Er
        tm[_EI, k] = Ei
        tm[_DR, k] = D
        tm[_MR, k] = m
        tm[_DRAT, k] = D / dT2
        tm[_LOGD, k] = math.log(max(D, 1e-300) / dT2)
        if not (D > 0.0):
            ok = False
    tm[_B, k] = B
    s = tm[_S, k]
    se = s - s_d
    Q = dS * dS - se * se
    if not (Q > 0.0):
        ok = False
    tau = tm[_TAU, k]
    nu = -Q * (k1 * B + k2 * se)
    Om = (s_d + k1 * B + kk * tau) / sig
    w = se - k1 * B - kk * tau
    tm[_SE, k] = se
    tm[_Q, k] = Q
    tm[_NU, k] = nu
    tm[_OM, k] = Om
    tm[_W, k] = w
    if mk:
        C = tm[_CC, k]
        a = tm[_AR, k]
        eps = tm[_EPSR, k]
        P = tm[_PR, k]
        G = Om - c * w * C / a
        tm[_GR, k] = G
        f[o] = c * w * P
        f[o + 1] = c * w * C / a
        f[o + 2] = C * G / eps - c * w * P * P
        f[o + 3] = nu
    else:
        f[o] = s * cr
        f[o + 1] = s * ci
        f[o + 2] = nu
        f[o + 3] = Om
    for i in range(4):
        if not math.isfinite(f[o + i]):
            ok = False
    return ok


@njit(cache=True, nogil=True, error_model="numpy")
def mixed_eval(y, mode, branch, par, indptr, indices, f, tm, want_jac, dense, J, jb):
    """Right-hand side ``f`` of the mixed system at ``y`` (and, with ``want_jac``, its
    analytic Jacobian: full ``J`` (4N, 4N) when ``dense``, else the 4x4 diagonal blocks
    ``jb`` (N, 16), row-major).  ``tm`` (NT, N) receives the per-agent terms.

    Returns ``True`` when every agent is strictly inside the domain (ordinary ``D > 0``,
    ``|s~| < delta_S``, chart ``|eps P| < 1``, all finite).  ``f`` is computed regardless."""
    n = indptr.shape[0] - 1
    ok = True
    for k in range(n):
        if not agent_heading(y, 4 * k, k, mode[k], branch[k], tm):
            ok = False
    for k in range(n):
        sr = 0.0
        si = 0.0
        for p in range(indptr[k], indptr[k + 1]):
            j = indices[p]
            sr += tm[_CR, j]
            si += tm[_CI, j]
        deg = indptr[k + 1] - indptr[k]
        if not agent_terms(y, 4 * k, k, mode[k], branch[k], par, deg, sr, si, f, tm):
            ok = False
    if want_jac:
        _mixed_jac(mode, branch, par, indptr, indices, tm, dense, J, jb)
    return ok


@njit(cache=True, nogil=True, error_model="numpy")
def agent_block(k, mk, c, par, tm, blk, dgk, cfk, wk):  # noqa: C901
    """Own 4x4 Jacobian block ``blk`` (16, row-major) of agent ``k`` (``tm`` evaluated by
    :func:`agent_terms`), the derivatives ``dgk`` (4) of its ``gamma`` w.r.t. its state and
    the coefficients ``cfk`` (4) of ``d f_k / d gamma_j`` per unit ``d tau_k / d gamma_j``
    (the neighbour coupling).  ``wk`` (20) is scratch."""
    sig = par[3]
    dT = par[4]
    k1 = par[7]
    k2 = par[8]
    kk = par[9] / sig
    cr = tm[_CR, k]
    ci = tm[_CI, k]
    s = tm[_S, k]
    eps = 1.0
    P = 0.0
    x = 0.0
    C = 1.0
    a = 1.0
    for i in range(20):
        wk[i] = 0.0
    # wk: dB 0..3, ds 4..7, dnu 8..11, dOm 12..15, dw 16..19
    if mk:
        eps = tm[_EPSR, k]
        P = tm[_PR, k]
        x = tm[_XR, k]
        C = tm[_CC, k]
        a = tm[_AR, k]
        b = tm[_BR, k]
        dgk[0] = x / C
        dgk[1] = 1.0
        dgk[2] = eps / C
        dgk[3] = 0.0
        wk[0] = c * P * eps * dT / (b * b)
        wk[2] = -c * a / b
        wk[7] = 1.0
    else:
        rr = tm[_RR, k]
        ri = tm[_RI, k]
        D = tm[_DR, k]
        m = tm[_MR, k]
        dgk[0] = 0.0
        dgk[1] = 0.0
        dgk[2] = 0.0
        dgk[3] = 1.0
        mD2 = m / (D * D)
        wk[0] = cr / D - mD2 * (-2.0 * tm[_ER, k])
        wk[1] = ci / D - mD2 * (-2.0 * tm[_EI, k])
        wk[3] = (-rr * ci + ri * cr) / D - mD2 * (2.0 * sig * m)
        wk[6] = 1.0
    se = tm[_SE, k]
    Q = tm[_Q, k]
    Bk = tm[_B, k]
    dts = tm[_DTS, k]
    g1 = 2.0 * se * (k1 * Bk + k2 * se)
    for i in range(4):
        dto = dts * dgk[i]
        wk[8 + i] = g1 * wk[4 + i] - Q * (k1 * wk[i] + k2 * wk[4 + i])
        wk[12 + i] = (k1 * wk[i] + kk * dto) / sig
        wk[16 + i] = wk[4 + i] - k1 * wk[i] - kk * dto
    if mk:
        w = tm[_W, k]
        G = tm[_GR, k]
        for i in range(4):
            dx = x if i == 0 else (eps if i == 2 else 0.0)
            dC = -x / C * dx
            da = -eps if i == 0 else 0.0
            dP = 1.0 if i == 2 else 0.0
            dwi = wk[16 + i]
            d_ell = c * (dwi * P + w * dP)
            d_beta = c * (dwi * C / a + w / a * dC - w * C / (a * a) * da)
            dG = wk[12 + i] - d_beta
            de = 1.0 if i == 0 else 0.0
            d_P = (
                G / eps * dC
                + C / eps * dG
                - C * G / eps * de
                - c * (dwi * P * P + 2.0 * w * P * dP)
            )
            blk[i] = d_ell
            blk[4 + i] = d_beta
            blk[8 + i] = d_P
            blk[12 + i] = wk[8 + i]
        dwg = -kk
        dOg = kk / sig
        db = c * C / a * dwg
        cfk[0] = c * P * dwg
        cfk[1] = db
        cfk[2] = C * (dOg - db) / eps - c * P * P * dwg
        cfk[3] = 0.0
    else:
        for i in range(16):
            blk[i] = 0.0
        blk[2] = cr
        blk[3] = -s * ci
        blk[6] = ci
        blk[7] = s * cr
        for i in range(4):
            blk[8 + i] = wk[8 + i]
            blk[12 + i] = wk[12 + i]
        cfk[0] = 0.0
        cfk[1] = 0.0
        cfk[2] = 0.0
        cfk[3] = kk / sig


@njit(cache=True, nogil=True, error_model="numpy")
def _mixed_jac(mode, branch, par, indptr, indices, tm, dense, J, jb):
    n = indptr.shape[0] - 1
    dgam = np.zeros((n, 4))
    coef = np.zeros((n, 4))
    blk = np.zeros(16)
    wk = np.zeros(20)
    if dense:
        m4 = 4 * n
        for i in range(m4):
            for j in range(m4):
                J[i, j] = 0.0
    for k in range(n):
        agent_block(k, mode[k], branch[k], par, tm, blk, dgam[k], coef[k], wk)
        o = 4 * k
        if dense:
            for r in range(4):
                for q in range(4):
                    J[o + r, o + q] = blk[4 * r + q]
        else:
            for i in range(16):
                jb[k, i] = blk[i]
    if dense:
        for r in range(n):
            gr = tm[_GAM, r]
            for p in range(indptr[r], indptr[r + 1]):
                q = indices[p]
                dtdg = -math.cos(tm[_GAM, q] - gr)
                for eq in range(4):
                    cf = coef[r, eq] * dtdg
                    if cf != 0.0:
                        for comp in range(4):
                            J[4 * r + eq, 4 * q + comp] += cf * dgam[q, comp]


@njit(cache=True, nogil=True, error_model="numpy")
def _fence_clearance(par, tm, mode, branch, k, rr, ri):
    """Geofence clearance [m] of agent ``k`` (ordinary transformed position ``rr, ri``),
    accurate for chart agents at the fence-side edge of the band (``chart_fence_gap``)."""
    al = par[2]
    conc = par[1] != 0.0
    lam = par[11]
    mu = par[12]
    rd = par[10]
    if conc:
        zr = rr
        zi = ri
    else:
        wc = complex(rr, ri)
        zc = (al * al - wc) / (al * (wc - 1.0))
        zr = zc.real
        zi = zc.imag
    dist = math.hypot(zr - lam, zi)
    clr = rd * (mu - dist) if par[13] != 0.0 else rd * (dist - mu)
    if mode[k]:
        sig = par[3]
        dT = par[4]
        asig = abs(sig)
        Rf = par[_PRF]
        outer = par[_PFO] != 0.0
        cs = branch[k] * sig
        eps = tm[_EPSR, k]
        C = tm[_CC, k]
        x = tm[_XR, k]
        b = 2.0 * dT - eps
        one_m_cos = x * x / (1.0 + C)
        aE = dT - eps
        gap = math.nan
        if cs > 0 and outer:
            r2 = aE * aE + asig * asig + 2 * asig * aE * C
            num = 2 * asig * dT * one_m_cos + 2 * asig * eps * C + eps * b
            gap = num / (Rf + math.sqrt(r2))
        elif cs < 0 and not outer:
            r2 = aE * aE + asig * asig - 2 * asig * aE * C
            num = 2 * asig * dT * one_m_cos + eps * (2 * asig * C - b)
            gap = num / (Rf + math.sqrt(r2))
        if not math.isnan(gap):
            if conc:
                afp = 1.0
            else:
                d1 = complex(rr - 1.0, ri)
                afp = abs((1.0 - al * al) / (al * d1 * d1))
            acc = rd * afp * gap
            if math.isfinite(acc):
                clr = acc
    return clr


@njit(cache=True, nogil=True, error_model="numpy")
def _observe(t, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l):
    """The reference engine's ``observe`` at an accepted state (``tm`` evaluated there).
    Returns the index of the agent with the smallest log margin."""
    n = indptr.shape[0] - 1
    dT = par[4]
    sig = par[3]
    dS = par[6]
    lmin = math.inf
    kmin = 0
    spr = 0.0
    cmin = math.inf
    cag = 0
    S = 0.0
    H = 0.0
    U = 0.0
    for k in range(n):
        ld = tm[_LOGD, k]
        if ld < lmin:
            lmin = ld
            kmin = k
        q = abs(tm[_SE, k]) / dS
        if q > spr:
            spr = q
        o = 4 * k
        if mode[k]:
            rr, ri, _s, _g = from_chart1(dT, sig, y[o], y[o + 1], y[o + 2], y[o + 3], branch[k])
        else:
            rr = y[o]
            ri = y[o + 1]
        clr = _fence_clearance(par, tm, mode, branch, k, rr, ri)
        if clr < cmin:
            cmin = clr
            cag = k
        S += -0.5 * ld
        H += -0.5 * math.log(1.0 - q * q)
        U += 0.5 * (tm[_CR, k] * tm[_LCR, k] + tm[_CI, k] * tm[_LCI, k])
    if lmin < st[_MINLOG]:
        st[_MINLOG] = lmin
        st[_MINLOGT] = t
        ist[_MINA] = kmin
    if spr > st[_MAXSPR]:
        st[_MAXSPR] = spr
    if cmin < st[_MINCLR]:
        st[_MINCLR] = cmin
        st[_MINCLRT] = t
        ist[_MINCLRA] = cag
    K = par[9]
    if K > 0.0:
        V = par[7] * S + K * (0.5 * n * par[14] - U) + H
    else:
        V = par[7] * S - K * U + H
    if math.isnan(st[_VPREV]):
        st[_V0] = V
        st[_VTOL] = 10.0 * rtol * max(1.0, abs(V))
    else:
        inc = V - st[_VPREV]
        if inc > st[_MAXVINC]:
            st[_MAXVINC] = inc
        if inc > st[_VTOL]:
            ist[_LYAPOK] = 0
        ist[_NSTEPS] += 1
    st[_VPREV] = V
    st[_VFIN] = V
    nb = ist[_NBUF]
    buf_t[nb] = t
    buf_l[nb] = lmin
    ist[_NBUF] = nb + 1
    return kmin


@njit(cache=True, nogil=True, error_model="numpy")
def _restart(
    t,
    t_end,
    y,
    f,
    mode,
    branch,
    par,
    indptr,
    indices,
    tm,
    rtol,
    atol,
    dense,
    J,
    jb,
    rs,
    ris,
    ist,
    yt,
    ft,
    tmt,
):
    """A fresh solver at ``(t, y)``: ``f``, Jacobian, scipy's initial step (order 3), no
    step history, no LU.  Returns ``False`` if ``y`` is outside the domain."""
    ok = mixed_eval(y, mode, branch, par, indptr, indices, f, tm, True, dense, J, jb)
    ist[_NFEV] += 1
    ist[_NJEV] += 1
    if not ok:
        return False
    m = y.shape[0]
    interval = t_end - t
    d0 = 0.0
    d1 = 0.0
    for i in range(m):
        sc = atol + rtol * abs(y[i])
        d0 += (y[i] / sc) ** 2
        d1 += (f[i] / sc) ** 2
    d0 = math.sqrt(d0 / m)
    d1 = math.sqrt(d1 / m)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    for i in range(m):
        yt[i] = y[i] + h0 * f[i]
    ok1 = mixed_eval(yt, mode, branch, par, indptr, indices, ft, tmt, False, dense, J, jb)
    ist[_NFEV] += 1
    d2 = 0.0
    for i in range(m):
        sc = atol + rtol * abs(y[i])
        d2 += ((ft[i] - f[i]) / sc) ** 2
    d2 = math.sqrt(d2 / m) / h0
    if not ok1:
        d2 = math.nan
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        mx = d2 if d2 > d1 else d1
        h1 = (0.01 / mx) ** 0.25
    rs[rk._HABS] = min(100.0 * h0, h1, interval)
    rs[rk._HOLD] = math.nan
    rs[rk._EOLD] = math.nan
    rs[rk._NTOL] = max(10.0 * rk._EPS / rtol, min(0.03, rtol**0.5))
    ris[rk._CURJAC] = 1
    ris[rk._LUOK] = 0
    ris[rk._SOLOK] = 0
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _switch(t, y, mode, branch, par, tm, enter, leave, first, sw_t, sw_a, sw_to, sw_d, ist):
    """Apply the hysteresis rule at an accepted state (``tm`` evaluated there).  Returns
    ``True`` when some agent switched (or ``first``)."""
    n = mode.shape[0]
    dT = par[4]
    sig = par[3]
    changed = first
    for k in range(n):
        o = 4 * k
        D = tm[_DRAT, k]
        if mode[k]:
            x = math.exp(y[o]) * y[o + 2]
            if D > leave or abs(x) > 0.5:
                rr, ri, s, gam = from_chart1(dT, sig, y[o], y[o + 1], y[o + 2], y[o + 3], branch[k])
                y[o] = rr
                y[o + 1] = ri
                y[o + 2] = s
                y[o + 3] = gam
                mode[k] = False
                changed = True
                _log_switch(t, k, 0, D, sw_t, sw_a, sw_to, sw_d, ist)
        elif D < enter:
            ell, beta, P, s, c = to_chart1(dT, sig, y[o], y[o + 1], y[o + 2], y[o + 3])
            y[o] = ell
            y[o + 1] = beta
            y[o + 2] = P
            y[o + 3] = s
            branch[k] = c
            mode[k] = True
            changed = True
            _log_switch(t, k, 1, D, sw_t, sw_a, sw_to, sw_d, ist)
    return changed


@njit(cache=True, nogil=True, error_model="numpy")
def _log_switch(t, k, to, D, sw_t, sw_a, sw_to, sw_d, ist):
    i = ist[_NSW]
    if i < sw_t.shape[0]:
        sw_t[i] = t
        sw_a[i] = k
        sw_to[i] = to
        sw_d[i] = D
    ist[_NSW] = i + 1


@njit(cache=True, nogil=True, error_model="numpy")
def _collocation(
    y,
    h,
    Z0,
    scale,
    tol,
    mode,
    branch,
    par,
    indptr,
    indices,
    dense,
    LUr,
    pivr,
    LUc,
    pivc,
    lub,
    pivb,
    luc,
    pivcb,
    Z,
    W,
    F,
    dW,
    fr,
    fc,
    yt,
    tmt,
    J,
    jb,
    ist,
):
    """scipy's ``solve_collocation_system`` on the mixed system (cf. ``_radau_kernels``)."""
    m = y.shape[0]
    mr = rk._MU_REAL / h
    mc = rk._MU_COMPLEX / h
    TI = rk._TI
    T = rk._T
    for i in range(3):
        for q in range(m):
            W[i, q] = TI[i, 0] * Z0[0, q] + TI[i, 1] * Z0[1, q] + TI[i, 2] * Z0[2, q]
            Z[i, q] = Z0[i, q]
    dW_norm_old = math.nan
    rate = math.nan
    converged = False
    k = 0
    for k in range(rk._NEWTON_MAXITER):
        finite = True
        for i in range(3):
            for q in range(m):
                yt[q] = y[q] + Z[i, q]
            ok = mixed_eval(yt, mode, branch, par, indptr, indices, F[i], tmt, False, dense, J, jb)
            ist[_NFEV] += 1
            if not ok:
                finite = False
                break
        if not finite:
            break
        for q in range(m):
            fr[q] = TI[0, 0] * F[0, q] + TI[0, 1] * F[1, q] + TI[0, 2] * F[2, q] - mr * W[0, q]
            fre = TI[1, 0] * F[0, q] + TI[1, 1] * F[1, q] + TI[1, 2] * F[2, q]
            fim = TI[2, 0] * F[0, q] + TI[2, 1] * F[1, q] + TI[2, 2] * F[2, q]
            fc[q] = complex(fre, fim) - mc * complex(W[1, q], W[2, q])
        rk._solve_r(dense, LUr, pivr, lub, pivb, fr)
        rk._solve_c(dense, LUc, pivc, luc, pivcb, fc)
        acc = 0.0
        for q in range(m):
            dW[0, q] = fr[q]
            dW[1, q] = fc[q].real
            dW[2, q] = fc[q].imag
            s = scale[q]
            acc += (fr[q] / s) ** 2 + (fc[q].real / s) ** 2 + (fc[q].imag / s) ** 2
        dW_norm = math.sqrt(acc / (3 * m))
        if not math.isnan(dW_norm_old):
            rate = dW_norm / dW_norm_old
        if not math.isnan(rate) and (
            rate >= 1.0 or rate ** (rk._NEWTON_MAXITER - k) / (1.0 - rate) * dW_norm > tol
        ):
            break
        if not math.isfinite(dW_norm):
            break
        for i in range(3):
            for q in range(m):
                W[i, q] += dW[i, q]
        for i in range(3):
            for q in range(m):
                Z[i, q] = T[i, 0] * W[0, q] + T[i, 1] * W[1, q] + T[i, 2] * W[2, q]
        if dW_norm == 0.0 or (not math.isnan(rate) and rate / (1.0 - rate) * dW_norm < tol):
            converged = True
            break
        dW_norm_old = dW_norm
    return converged, k + 1, rate


@njit(cache=True, nogil=True, error_model="numpy")
def advance_chart(
    y,
    f,
    mode,
    branch,
    par,
    indptr,
    indices,
    t_samples,
    ys,
    smode,
    sbranch,  # noqa: C901
    rtol,
    atol,
    floor,
    enter,
    leave,
    log_floor,
    st,
    ist,
    buf_t,
    buf_l,
    sw_t,
    sw_a,
    sw_to,
    sw_d,
    max_steps,
    rs,
    ris,
    Z,
    y_old,
    tm,
    dense,
    J,
    jb,
    LUr,
    pivr,
    LUc,
    pivc,
    lub,
    pivb,
    luc,
    pivcb,
    first,
):
    """Integrate the mixed system from ``st[t]`` to ``t_samples[-1]`` with barrier-safe
    Radau IIA and per-agent chart switching, for at most ``max_steps`` accepted steps
    (``<= 0``: unlimited).  ``ist[started] == 0`` starts a run at ``t_samples[0]`` with the
    modes ``mode``/``branch`` given; ``first``: apply the switch rule there (as the reference
    does unless it resumes from given modes).

    ``ys``/``smode``/``sbranch`` receive the *mixed* sample states and their modes;
    ``buf_t``/``buf_l`` the accepted-step times and smallest log margins (one per step; the
    loop returns status 5 when they are full, to be grown and the call repeated);
    ``sw_*`` the switch log.  Returns the status code (:data:`CSTATUS_NAMES`).
    """
    n = indptr.shape[0] - 1
    m = 4 * n
    t_end = t_samples[-1]
    ns = t_samples.shape[0]
    tmt = np.empty((NT, n))
    tmn = np.empty((NT, n))
    yt = np.empty(m)
    ft = np.empty(m)
    fn = np.empty(m)
    yn = np.empty(m)
    err = np.empty(m)
    scale = np.empty(m)
    fr = np.empty(m)
    fc = np.empty(m, dtype=np.complex128)
    Z0 = np.empty((3, m))
    Zt = np.empty((3, m))
    W = np.empty((3, m))
    F = np.empty((3, m))
    dW = np.empty((3, m))
    ZE = np.empty(m)
    if ist[_STARTED] == 0:
        t = t_samples[0]
        st[_T] = t
        st[_MINLOG] = math.inf
        st[_MAXSPR] = 0.0
        st[_MINCLR] = math.inf
        st[_VPREV] = math.nan
        st[_MAXVINC] = 0.0
        st[_STOPT] = math.nan
        ist[_LYAPOK] = 1
        ist[_STOPA] = -1
        ist[_STARTED] = 1
        mixed_eval(y, mode, branch, par, indptr, indices, f, tm, False, dense, J, jb)
        if buf_t.shape[0] < 1:
            ist[_STATUS] = 5
            return 5
        _observe(t, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l)
        for q in range(m):
            ys[0, q] = y[q]
        for k in range(n):
            smode[0, k] = mode[k]
            sbranch[0, k] = branch[k]
        ist[_NOUT] = 1
        while ist[_NOUT] < ns and t_samples[ist[_NOUT]] <= t:
            ist[_NOUT] += 1
        _switch(t, y, mode, branch, par, tm, enter, leave, first, sw_t, sw_a, sw_to, sw_d, ist)
        if not _restart(
            t,
            t_end,
            y,
            f,
            mode,
            branch,
            par,
            indptr,
            indices,
            tm,
            rtol,
            atol,
            dense,
            J,
            jb,
            rs,
            ris,
            ist,
            yt,
            ft,
            tmt,
        ):
            ist[_STATUS] = 4
            return 4
        ist[_STATUS] = 0
    if ist[_STATUS] != 0 and ist[_STATUS] != 5:
        return ist[_STATUS]
    ist[_STATUS] = 0
    newton_tol = rs[rk._NTOL]
    t = st[_T]
    steps = 0
    cap = buf_t.shape[0]
    while True:
        if t >= t_end:
            ist[_STATUS] = 1
            break
        if max_steps > 0 and steps >= max_steps:
            break
        if ist[_NBUF] >= cap:
            ist[_STATUS] = 5
            break
        steps += 1
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h_abs = rs[rk._HABS]
        h_abs_old = rs[rk._HOLD]
        err_old = rs[rk._EOLD]
        if h_abs < min_step:
            h_abs = min_step
            h_abs_old = math.nan
            err_old = math.nan
        current_jac = ris[rk._CURJAC] != 0
        lu_ok = ris[rk._LUOK] != 0
        rejected = False
        accepted = False
        failed = False
        n_iter = 0
        rate = math.nan
        error_norm = 0.0
        safety = 0.0
        t_new = t
        h = h_abs
        while not accepted:
            if h_abs < min_step:
                failed = True
                break
            h = h_abs
            t_new = t + h
            if t_new > t_end:
                t_new = t_end
            h = t_new - t
            h_abs = abs(h)
            rk.newton_start(t, h, rs[rk._TOLD], y_old, y, Z, ris[rk._SOLOK] != 0, Z0, yt)
            for q in range(m):
                scale[q] = atol + abs(y[q]) * rtol
            converged = False
            while not converged:
                if not lu_ok:
                    rk._factor(h, dense, J, jb, LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb)
                    ist[_NLU] += 2
                    lu_ok = True
                converged, n_iter, rate = _collocation(
                    y,
                    h,
                    Z0,
                    scale,
                    newton_tol,
                    mode,
                    branch,
                    par,
                    indptr,
                    indices,
                    dense,
                    LUr,
                    pivr,
                    LUc,
                    pivc,
                    lub,
                    pivb,
                    luc,
                    pivcb,
                    Zt,
                    W,
                    F,
                    dW,
                    fr,
                    fc,
                    yt,
                    tmt,
                    J,
                    jb,
                    ist,
                )
                if not converged:
                    if current_jac:
                        break
                    mixed_eval(y, mode, branch, par, indptr, indices, ft, tmt, True, dense, J, jb)
                    ist[_NJEV] += 1
                    current_jac = True
                    lu_ok = False
            if not converged:
                ris[rk._NNF] += 1
                h_abs *= 0.5
                lu_ok = False
                continue
            fin = True
            for q in range(m):
                yn[q] = y[q] + Zt[2, q]
                if not math.isfinite(yn[q]):
                    fin = False
            okn = False
            if fin:
                okn = mixed_eval(
                    yn, mode, branch, par, indptr, indices, fn, tmn, False, dense, J, jb
                )
            if not (fin and okn):
                ist[_NREJB] += 1
                h_abs *= 0.5
                lu_ok = False
                rejected = True
                continue
            rk.error_rhs(Zt, h, f, ZE, err)
            rk._solve_r(dense, LUr, pivr, lub, pivb, err)
            error_norm = rk.scaled_rms(err, y, yn, rtol, atol, scale)
            safety = 0.9 * (2 * rk._NEWTON_MAXITER + 1) / (2 * rk._NEWTON_MAXITER + n_iter)
            if rejected and error_norm > 1.0:
                for q in range(m):
                    yt[q] = y[q] + err[q]
                ok2 = mixed_eval(
                    yt, mode, branch, par, indptr, indices, ft, tmt, False, dense, J, jb
                )
                ist[_NFEV] += 1
                if ok2:
                    for q in range(m):
                        err[q] = ft[q] + ZE[q]
                    rk._solve_r(dense, LUr, pivr, lub, pivb, err)
                    acc = 0.0
                    for q in range(m):
                        acc += (err[q] / scale[q]) ** 2
                    error_norm = math.sqrt(acc / m)
                else:
                    error_norm = math.nan
            if not math.isfinite(error_norm):
                h_abs *= 0.5
                lu_ok = False
                rejected = True
                continue
            if error_norm > 1.0:
                ist[_NREJE] += 1
                factor = rk._predict_factor(h_abs, h_abs_old, error_norm, err_old)
                h_abs *= max(rk._MIN_FACTOR, safety * factor)
                lu_ok = False
                rejected = True
            else:
                accepted = True
        if failed:
            ris[rk._CURJAC] = 1 if current_jac else 0
            ris[rk._LUOK] = 0
            ist[_STATUS] = 3
            break
        recompute_jac, factor, keep_lu = rk.accepted_factor(
            n_iter, rate, h_abs, h_abs_old, error_norm, err_old, safety
        )
        lu_ok = lu_ok and keep_lu
        ist[_NFEV] += 1
        if recompute_jac:
            mixed_eval(yn, mode, branch, par, indptr, indices, fn, tmn, True, dense, J, jb)
            ist[_NJEV] += 1
            current_jac = True
        else:
            current_jac = False
        rs[rk._HOLD] = rs[rk._HABS]
        rs[rk._EOLD] = error_norm
        rs[rk._HABS] = h_abs * factor
        ris[rk._CURJAC] = 1 if current_jac else 0
        ris[rk._LUOK] = 1 if lu_ok else 0
        for q in range(m):
            y_old[q] = y[q]
            y[q] = yn[q]
            f[q] = fn[q]
        for i in range(3):
            for q in range(m):
                Z[i, q] = Zt[i, q]
        for i in range(NT):
            for k in range(n):
                tm[i, k] = tmn[i, k]
        rs[rk._TOLD] = t
        ris[rk._SOLOK] = 1
        t_old = t
        t = t_new
        st[_T] = t
        # ------------------------------------------------ diagnostics, dense output
        kmin = _observe(t, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l)
        hp = t - t_old
        j = ist[_NOUT]
        while j < ns and t_samples[j] <= t:
            tsj = t_samples[j]
            if tsj == t:
                for q in range(m):
                    ys[j, q] = y[q]
            else:
                rk.dense_output((tsj - t_old) / hp, y_old, Z, ys[j], 0)
            for k in range(n):
                smode[j, k] = mode[k]
                sbranch[j, k] = branch[k]
            j += 1
        ist[_NOUT] = j
        if tm[_LOGD, kmin] < log_floor:
            ist[_STATUS] = 2
            ist[_STOPK] = 1
            st[_STOPT] = t
            ist[_STOPA] = kmin
            break
        low = -1
        for k in range(n):
            if not mode[k] and tm[_DRAT, k] < floor:
                low = k
                break
        if low >= 0:
            ist[_STATUS] = 2
            ist[_STOPK] = 2
            st[_STOPT] = t
            ist[_STOPA] = low
            break
        # ------------------------------------------------ mode switches: restart
        if t < t_end:
            if _switch(
                t, y, mode, branch, par, tm, enter, leave, False, sw_t, sw_a, sw_to, sw_d, ist
            ):
                if not _restart(
                    t,
                    t_end,
                    y,
                    f,
                    mode,
                    branch,
                    par,
                    indptr,
                    indices,
                    tm,
                    rtol,
                    atol,
                    dense,
                    J,
                    jb,
                    rs,
                    ris,
                    ist,
                    yt,
                    ft,
                    tmt,
                ):
                    ist[_STATUS] = 3
                    break
    st[_T] = t
    return ist[_STATUS]


@njit(cache=True, nogil=True, error_model="numpy")
def sample_terms(ys, smode, sbranch, par, indptr, indices, yo, gap, sB, slogD):
    """Per sample: ordinary transformed state ``yo``, accurate gap ``1 - |E|/delta_T``, and
    (chart agents; NaN elsewhere) the barrier term ``B`` and ``ln(D/delta_T^2)``."""
    ns = ys.shape[0]
    n = indptr.shape[0] - 1
    m = 4 * n
    dT = par[4]
    sig = par[3]
    tm = np.empty((NT, n))
    f = np.empty(m)
    J = np.empty((1, 1))
    jb = np.empty((1, 16))
    for i in range(ns):
        mixed_eval(ys[i], smode[i], sbranch[i], par, indptr, indices, f, tm, False, False, J, jb)
        for k in range(n):
            o = 4 * k
            if smode[i, k]:
                rr, ri, s, gam = from_chart1(
                    dT, sig, ys[i, o], ys[i, o + 1], ys[i, o + 2], ys[i, o + 3], sbranch[i, k]
                )
                yo[i, o] = rr
                yo[i, o + 1] = ri
                yo[i, o + 2] = s
                yo[i, o + 3] = gam
                gap[i, k] = math.exp(ys[i, o]) / dT
                sB[i, k] = tm[_B, k]
                slogD[i, k] = tm[_LOGD, k]
            else:
                for q in range(4):
                    yo[i, o + q] = ys[i, o + q]
                cg = math.cos(ys[i, o + 3])
                sg = math.sin(ys[i, o + 3])
                Er = ys[i, o] - sig * sg
                Ei = ys[i, o + 1] + sig * cg
                gap[i, k] = 1.0 - math.hypot(Er, Ei) / dT
                sB[i, k] = math.nan
                slogD[i, k] = math.nan
