"""Compiled (numba, cached on disk) per-agent kernels of the multirate engine.

One *window sweep* (:func:`window_sweep`) integrates every agent that needs it over one
window ``[t0, t1]`` of the waveform-relaxation scheme of :mod:`.multirate`, each agent on its
own: its mixed ordinary/chart state (:mod:`._chart_kernels`), its own barrier-safe Radau IIA
(scipy's step, as :mod:`._radau_kernels`, on a 4-dimensional system: one real and one complex
4x4 LU), its own step size and its own chart switches.  The only thing an agent needs from
the rest of the swarm is the sum ``S_k(t) = sum_{j in N(k)} e^{i gamma_j(t)}`` of its
neighbours' transformed headings, given as values at the window's Chebyshev nodes and
evaluated at any stage time by barycentric interpolation.

Each agent returns its own ``e^{i gamma_k}`` at the nodes (collocation dense output), its end
state, its step-size history and its diagnostics over every accepted step (smallest log
margin, speed ratio, geofence clearance, chart switches), and writes the output samples that
fall in the window.  Agents are spread over the cores in blocks (``prange``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import _chart_kernels as chart
from . import _radau_kernels as radau
from .compiled import model
from .compiled.linalg import lu4, solve4
from .compiled.model import (
    NT,
    TM_C,
    TM_COS,
    TM_D_RATIO,
    TM_EPS,
    TM_LOG_D,
    TM_P,
    TM_SIN,
    TM_SPEED_ERR,
)
from .compiled.params import P_DELTA_S
from .compiled.slots import (
    A_MAX_SPR,
    A_MIN_CLR,
    A_MIN_CLR_T,
    A_MIN_LOG,
    A_MIN_LOG_T,
    A_N_NEWTON_FAIL,
    A_N_REJ_BARRIER,
    A_N_REJ_ERROR,
    A_N_STEPS,
    A_N_SWITCH,
    A_NFEV,
    A_NJEV,
    A_NLU,
    A_STATUS,
    A_STOP_KIND,
    A_STOP_T,
    AGENT_INT_SLOTS,
)

__all__ = ["window_sweep", "gamma_rates", "barycentric", "cheb_nodes", "SWM"]
#: switches kept per agent and window (more are counted, not logged)
SWM = 8


def cheb_nodes(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev points of the second kind on [0, 1] (``m + 1`` of them, ends included) and
    their barycentric weights."""
    i = np.arange(m + 1)
    x = 0.5 * (1.0 - np.cos(np.pi * i / m))
    w = (-1.0) ** i
    w[0] *= 0.5
    w[-1] *= 0.5
    return x, w


@njit(cache=True, nogil=True, error_model="numpy")
def barycentric(x, xn, bw, vr, vi):
    """Value at ``x`` of the polynomial interpolating ``vr + i vi`` at the nodes ``xn``
    (barycentric formula of the second kind, weights ``bw``)."""
    num_r = 0.0
    num_i = 0.0
    den = 0.0
    for i in range(xn.shape[0]):
        d = x - xn[i]
        if abs(d) < 1e-14:  # at a node (to rounding): its value; bw/d would overflow
            return vr[i], vi[i]
        q = bw[i] / d
        num_r += q * vr[i]
        num_i += q * vi[i]
        den += q
    return num_r / den, num_i / den


@njit(cache=True, nogil=True, error_model="numpy")
def _ev(t, y, mk, c, par, deg, t0, H, xn, bw, snr, sni, f, tm, want_jac, blk, dg, cf, wk):
    """Right-hand side of one agent at time ``t`` (neighbour input interpolated)."""
    sr, si = barycentric((t - t0) / H, xn, bw, snr, sni)
    ok = model.mixed_heading(y, 0, 0, mk, c, tm)
    ok2 = model.mixed_terms(y, 0, 0, mk, c, par, deg, sr, si, f, tm)
    if want_jac:
        model.mixed_block(0, mk, c, par, tm, blk, dg, cf, wk)
    return ok and ok2


@njit(cache=True, nogil=True, error_model="numpy")
def _gamma_rate(f, o, mk, tm, k):
    """``d gamma / dt`` of agent ``k`` from its right-hand side ``f[o:o+4]`` (``tm[:, k]``
    evaluated)."""
    if not mk:
        return f[o + 3]
    return f[o + 1] + tm[TM_EPS, k] * (tm[TM_P, k] * f[o] + f[o + 2]) / tm[TM_C, k]


@njit(cache=True, nogil=True, error_model="numpy")
def gamma_rates(f, mode, tm, out):
    """``d gamma_k / dt`` of every agent from the mixed right-hand side ``f`` (4N,)."""
    for k in range(mode.shape[0]):
        out[k] = _gamma_rate(f, 4 * k, mode[k], tm, k)


@njit(cache=True, nogil=True, error_model="numpy")
def _initial_step(
    t,
    t_end,
    y,
    f,
    mk,
    c,
    par,
    deg,
    t0,
    H,
    xn,
    bw,
    snr,
    sni,
    rtol,
    atol,
    yt,
    ft,
    tmt,
    blk,
    dg,
    cf,
    wk,
):
    """scipy's ``select_initial_step`` (order 3) for one agent."""
    interval = t_end - t
    h0, d1 = radau.initial_step_probe(y, f, rtol, atol, interval)
    for i in range(4):
        yt[i] = y[i] + h0 * f[i]
    ok1 = _ev(t + h0, yt, mk, c, par, deg, t0, H, xn, bw, snr, sni, ft, tmt, False, blk, dg, cf, wk)
    return radau.initial_step_finish(y, f, ft, ok1, h0, d1, rtol, atol, interval)


@njit(cache=True, nogil=True, error_model="numpy")
def _factor4(h, jb, lur, pivr, luc, pivc):
    mr = radau._MU_REAL / h
    mc = radau._MU_COMPLEX / h
    for i in range(16):
        lur[i] = -jb[i]
        luc[i] = -jb[i]
    for i in (0, 5, 10, 15):
        lur[i] += mr
        luc[i] += mc
    lu4(lur, pivr)
    lu4(luc, pivc)


@njit(cache=True, nogil=True, error_model="numpy")
def _collocation4(
    t,
    y,
    h,
    Z0,
    scale,
    tol,
    mk,
    c,
    par,
    deg,
    t0,
    H,
    xn,
    bw,
    snr,
    sni,
    lur,
    pivr,
    luc,
    pivc,
    Z,
    W,
    F,
    dW,
    fr,
    fc,
    yt,
    tmt,
    blk,
    dg,
    cf,
    wk,
    ist,
    k,
):
    """scipy's ``solve_collocation_system`` for one agent (stage times ``t + c_i h``)."""
    radau.collocation_start(Z0, W, Z)
    dW_norm_old = math.nan
    rate = math.nan
    converged = False
    it = 0
    for it in range(radau._NEWTON_MAXITER):
        finite = True
        for i in range(3):
            for q in range(4):
                yt[q] = y[q] + Z[i, q]
            ok = _ev(
                t + radau._C[i] * h,
                yt,
                mk,
                c,
                par,
                deg,
                t0,
                H,
                xn,
                bw,
                snr,
                sni,
                F[i],
                tmt,
                False,
                blk,
                dg,
                cf,
                wk,
            )
            ist[k, A_NFEV] += 1
            if not ok:
                finite = False
                break
        if not finite:
            break
        radau.collocation_residual(F, W, h, fr, fc)
        solve4(lur, pivr, fr, 0)
        solve4(luc, pivc, fc, 0)
        code, dW_norm, rate = radau.collocation_update(
            fr, fc, scale, dW, W, Z, dW_norm_old, rate, it, tol
        )
        if code != 0:
            converged = code == 1
            break
        dW_norm_old = dW_norm
    return converged, it + 1, rate


@njit(cache=True, nogil=True, error_model="numpy")
def _agent_window(
    k,
    t0,
    t1,
    xn,
    bw,
    Y,
    MODE,
    BR,
    HIST,
    SNR,
    SNI,
    par,
    deg,
    rtol,
    atol,  # noqa: C901
    floor,
    enter,
    leave,
    log_floor,
    t_samples,
    j0,
    Yn,
    MODEn,
    BRn,
    HISTn,
    GD,
    CR,
    CI,
    ys,
    smode,
    sbranch,
    dst,
    ist,
    SW,
    s4,
):
    """Integrate agent ``k`` over ``[t0, t1]`` (see the module docstring).  ``s4`` is the
    block's scratch (a tuple of arrays)."""
    (
        y,
        f,
        yn,
        fn,
        yt,
        ft,
        err,
        scale,
        fr,
        fc,
        Z0,
        Z,
        Zt,
        W,
        F,
        dW,
        ZE,
        y_old,
        yd,
        tm,
        tmn,
        tmt,
        tmd,
        jb,
        blk,
        dg,
        cf,
        wk,
        lur,
        pivr,
        luc,
        pivc,
    ) = s4
    H = t1 - t0
    snr = SNR[k]
    sni = SNI[k]
    dk = deg[k]
    mk = MODE[k]
    c = BR[k]
    for q in range(4):
        y[q] = Y[k, q]
    h_abs = HIST[k, 0]
    h_abs_old = HIST[k, 1]
    err_old = HIST[k, 2]
    dst[k, A_MIN_LOG] = math.inf
    dst[k, A_MIN_LOG_T] = t0
    dst[k, A_MAX_SPR] = 0.0
    dst[k, A_MIN_CLR] = math.inf
    dst[k, A_MIN_CLR_T] = t0
    dst[k, A_STOP_T] = math.nan
    for i in range(len(AGENT_INT_SLOTS)):
        ist[k, i] = 0
    ns = t_samples.shape[0]
    m_nodes = xn.shape[0]
    ok = _ev(t0, y, mk, c, par, dk, t0, H, xn, bw, snr, sni, f, tm, True, blk, dg, cf, wk)
    ist[k, A_NFEV] += 1
    ist[k, A_NJEV] += 1
    if not ok:
        ist[k, A_STATUS] = 4
        return
    for i in range(16):
        jb[i] = blk[i]
    CR[k, 0] = tm[TM_COS, 0]
    CI[k, 0] = tm[TM_SIN, 0]
    inode = 1
    js = j0
    t = t0
    if math.isnan(h_abs):
        h_abs = _initial_step(
            t,
            t1,
            y,
            f,
            mk,
            c,
            par,
            dk,
            t0,
            H,
            xn,
            bw,
            snr,
            sni,
            rtol,
            atol,
            yt,
            ft,
            tmt,
            blk,
            dg,
            cf,
            wk,
        )
        ist[k, A_NFEV] += 1
        h_abs_old = math.nan
        err_old = math.nan
    newton_tol = max(10.0 * radau._EPS / rtol, min(0.03, rtol**0.5))
    current_jac = True
    lu_ok = False
    sol_valid = False
    t_old = t
    while t < t1:
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        if h_abs < min_step:
            h_abs = min_step
            h_abs_old = math.nan
            err_old = math.nan
        rejected = False
        accepted = False
        failed = False
        n_iter = 0
        rate = math.nan
        error_norm = 0.0
        safety = 0.0
        t_new = t
        h = h_abs
        h_prop = h_abs
        while not accepted:
            if h_abs < min_step:
                failed = True
                break
            h = h_abs
            t_new = t + h
            if t_new > t1:
                t_new = t1
            h = t_new - t
            h_abs = abs(h)
            radau.newton_start(t, h, t_old, y_old, y, Z, sol_valid, Z0, yd)
            for q in range(4):
                scale[q] = atol + abs(y[q]) * rtol
            converged = False
            while not converged:
                if not lu_ok:
                    _factor4(h, jb, lur, pivr, luc, pivc)
                    ist[k, A_NLU] += 2
                    lu_ok = True
                converged, n_iter, rate = _collocation4(
                    t,
                    y,
                    h,
                    Z0,
                    scale,
                    newton_tol,
                    mk,
                    c,
                    par,
                    dk,
                    t0,
                    H,
                    xn,
                    bw,
                    snr,
                    sni,
                    lur,
                    pivr,
                    luc,
                    pivc,
                    Zt,
                    W,
                    F,
                    dW,
                    fr,
                    fc,
                    yt,
                    tmt,
                    blk,
                    dg,
                    cf,
                    wk,
                    ist,
                    k,
                )
                if not converged:
                    if current_jac:
                        break
                    _ev(
                        t,
                        y,
                        mk,
                        c,
                        par,
                        dk,
                        t0,
                        H,
                        xn,
                        bw,
                        snr,
                        sni,
                        ft,
                        tmt,
                        True,
                        blk,
                        dg,
                        cf,
                        wk,
                    )
                    for i in range(16):
                        jb[i] = blk[i]
                    ist[k, A_NJEV] += 1
                    current_jac = True
                    lu_ok = False
            if not converged:
                ist[k, A_N_NEWTON_FAIL] += 1
                h_abs *= 0.5
                lu_ok = False
                continue
            fin = True
            for q in range(4):
                yn[q] = y[q] + Zt[2, q]
                if not math.isfinite(yn[q]):
                    fin = False
            okn = False
            if fin:
                okn = _ev(
                    t_new,
                    yn,
                    mk,
                    c,
                    par,
                    dk,
                    t0,
                    H,
                    xn,
                    bw,
                    snr,
                    sni,
                    fn,
                    tmn,
                    False,
                    blk,
                    dg,
                    cf,
                    wk,
                )
                ist[k, A_NFEV] += 1
            if not (fin and okn):
                ist[k, A_N_REJ_BARRIER] += 1
                h_abs *= 0.5
                lu_ok = False
                rejected = True
                continue
            radau.error_rhs(Zt, h, f, ZE, err)
            solve4(lur, pivr, err, 0)
            error_norm = radau.scaled_rms(err, y, yn, rtol, atol, scale)
            safety = 0.9 * (2 * radau._NEWTON_MAXITER + 1) / (2 * radau._NEWTON_MAXITER + n_iter)
            if rejected and error_norm > 1.0:
                for q in range(4):
                    yt[q] = y[q] + err[q]
                ok2 = _ev(
                    t, yt, mk, c, par, dk, t0, H, xn, bw, snr, sni, ft, tmt, False, blk, dg, cf, wk
                )
                ist[k, A_NFEV] += 1
                if ok2:
                    for q in range(4):
                        err[q] = ft[q] + ZE[q]
                    solve4(lur, pivr, err, 0)
                    acc = 0.0
                    for q in range(4):
                        acc += (err[q] / scale[q]) ** 2
                    error_norm = math.sqrt(acc / 4.0)
                else:
                    error_norm = math.nan
            if not math.isfinite(error_norm):
                h_abs *= 0.5
                lu_ok = False
                rejected = True
                continue
            if error_norm > 1.0:
                ist[k, A_N_REJ_ERROR] += 1
                factor = radau._predict_factor(h_abs, h_abs_old, error_norm, err_old)
                h_abs *= max(radau._MIN_FACTOR, safety * factor)
                lu_ok = False
                rejected = True
            else:
                accepted = True
        if failed:
            ist[k, A_STATUS] = 3
            dst[k, A_STOP_T] = t
            break
        recompute_jac, factor, keep_lu = radau.accepted_factor(
            n_iter, rate, h_abs, h_abs_old, error_norm, err_old, safety
        )
        lu_ok = lu_ok and keep_lu
        if recompute_jac:
            _ev(t_new, yn, mk, c, par, dk, t0, H, xn, bw, snr, sni, fn, tmn, True, blk, dg, cf, wk)
            for i in range(16):
                jb[i] = blk[i]
            ist[k, A_NJEV] += 1
            current_jac = True
        else:
            current_jac = False
        h_abs_old = h_abs
        err_old = error_norm
        clipped = t_new == t1 and h_abs < h_prop and not rejected
        h_abs = h_abs * factor
        if clipped and h_abs < h_prop:
            # cut short only to land on the window's end: keep the proposal it had
            h_abs = h_prop
            h_abs_old = math.nan
            err_old = math.nan
        for q in range(4):
            y_old[q] = y[q]
            y[q] = yn[q]
            f[q] = fn[q]
        for i in range(3):
            for q in range(4):
                Z[i, q] = Zt[i, q]
        for i in range(NT):
            tm[i, 0] = tmn[i, 0]
        sol_valid = True
        t_old = t
        t = t_new
        ist[k, A_N_STEPS] += 1
        # ------------------------------------------------------------ diagnostics
        ld = tm[TM_LOG_D, 0]
        if ld < dst[k, A_MIN_LOG]:
            dst[k, A_MIN_LOG] = ld
            dst[k, A_MIN_LOG_T] = t
        spr = abs(tm[TM_SPEED_ERR, 0]) / par[P_DELTA_S]
        if spr > dst[k, A_MAX_SPR]:
            dst[k, A_MAX_SPR] = spr
        clr = chart.agent_clearance(y, 0, 0, mk, c, par, tm)
        if clr < dst[k, A_MIN_CLR]:
            dst[k, A_MIN_CLR] = clr
            dst[k, A_MIN_CLR_T] = t
        # ------------------------------------------------------------ nodes, samples
        hp = t - t_old
        while inode < m_nodes and t0 + xn[inode] * H <= t * (1.0 + 1e-15):
            if inode == m_nodes - 1 or t0 + xn[inode] * H >= t:
                CR[k, inode] = tm[TM_COS, 0]
                CI[k, inode] = tm[TM_SIN, 0]
            else:
                radau.dense_output((t0 + xn[inode] * H - t_old) / hp, y_old, Z, yd, 0)
                model.mixed_heading(yd, 0, 0, mk, c, tmd)
                CR[k, inode] = tmd[TM_COS, 0]
                CI[k, inode] = tmd[TM_SIN, 0]
            inode += 1
        o = 4 * k
        while js < ns and t_samples[js] <= t:
            if t_samples[js] == t:
                for q in range(4):
                    ys[js, o + q] = y[q]
            else:
                radau.dense_output((t_samples[js] - t_old) / hp, y_old, Z, ys[js], o)
            smode[js, k] = mk
            sbranch[js, k] = c
            js += 1
        if ld < log_floor:
            ist[k, A_STATUS] = 2
            ist[k, A_STOP_KIND] = 1
            dst[k, A_STOP_T] = t
            break
        if not mk and tm[TM_D_RATIO, 0] < floor:
            ist[k, A_STATUS] = 2
            ist[k, A_STOP_KIND] = 2
            dst[k, A_STOP_T] = t
            break
        # ------------------------------------------------------------ chart switch
        D = tm[TM_D_RATIO, 0]
        to = model.chart_switch(mk, D, y[0], y[2], enter, leave)
        if to >= 0:
            c = model.apply_switch(y, 0, to, c, par)
            mk = to == 1
            i = ist[k, A_N_SWITCH]
            if i < SWM:
                SW[k, i, 0] = t
                SW[k, i, 1] = to
                SW[k, i, 2] = D
            ist[k, A_N_SWITCH] = i + 1
            # a fresh integrator in the new coordinates (as the reference restarts)
            ok = _ev(t, y, mk, c, par, dk, t0, H, xn, bw, snr, sni, f, tm, True, blk, dg, cf, wk)
            ist[k, A_NFEV] += 1
            ist[k, A_NJEV] += 1
            if not ok:
                ist[k, A_STATUS] = 3
                dst[k, A_STOP_T] = t
                break
            for i in range(16):
                jb[i] = blk[i]
            current_jac = True
            lu_ok = False
            sol_valid = False
            h_abs_old = math.nan
            err_old = math.nan
            if t < t1:
                h_abs = _initial_step(
                    t,
                    t1,
                    y,
                    f,
                    mk,
                    c,
                    par,
                    dk,
                    t0,
                    H,
                    xn,
                    bw,
                    snr,
                    sni,
                    rtol,
                    atol,
                    yt,
                    ft,
                    tmt,
                    blk,
                    dg,
                    cf,
                    wk,
                )
                ist[k, A_NFEV] += 1
            else:
                h_abs = math.nan
    for q in range(4):
        Yn[k, q] = y[q]
    MODEn[k] = mk
    BRn[k] = c
    HISTn[k, 0] = h_abs
    HISTn[k, 1] = h_abs_old
    HISTn[k, 2] = err_old
    GD[k] = _gamma_rate(f, 0, mk, tm, 0)


@njit(cache=True, parallel=True, error_model="numpy")
def window_sweep(
    t0,
    t1,
    xn,
    bw,
    Y,
    MODE,
    BR,
    HIST,
    SNR,
    SNI,
    redo,
    par,
    deg,
    rtol,
    atol,
    floor,
    enter,
    leave,
    log_floor,
    t_samples,
    j0,
    Yn,
    MODEn,
    BRn,
    HISTn,
    GD,
    CR,
    CI,
    ys,
    smode,
    sbranch,
    dst,
    ist,
    SW,
    nblk,
):
    """Integrate every agent ``k`` with ``redo[k]`` over ``[t0, t1]`` given its neighbour
    input at the nodes (``SNR + i SNI``, (N, M)); results into the ``...n`` arrays, ``GD``
    (end ``d gamma/dt``), ``CR + i CI`` (own ``e^{i gamma}`` at the nodes), the samples
    ``t_samples[j0:]`` inside the window, ``dst``/``ist``/``SW`` (diagnostics).  Agents
    without ``redo`` keep their previous results."""
    n = Y.shape[0]
    for b in prange(nblk):
        lo = (b * n) // nblk
        hi = ((b + 1) * n) // nblk
        s4 = (
            np.empty(4),
            np.empty(4),
            np.empty(4),
            np.empty(4),
            np.empty(4),
            np.empty(4),
            np.empty(4),
            np.empty(4),
            np.empty(4),
            np.empty(4, dtype=np.complex128),
            np.empty((3, 4)),
            np.zeros((3, 4)),
            np.empty((3, 4)),
            np.empty((3, 4)),
            np.empty((3, 4)),
            np.empty((3, 4)),
            np.empty(4),
            np.empty(4),
            np.empty(4),
            np.empty((NT, 1)),
            np.empty((NT, 1)),
            np.empty((NT, 1)),
            np.empty((NT, 1)),
            np.empty(16),
            np.empty(16),
            np.empty(4),
            np.empty(4),
            np.empty(20),
            np.empty(16),
            np.empty(4, dtype=np.int64),
            np.empty(16, dtype=np.complex128),
            np.empty(4, dtype=np.int64),
        )
        for k in range(lo, hi):
            if redo[k]:
                _agent_window(
                    k,
                    t0,
                    t1,
                    xn,
                    bw,
                    Y,
                    MODE,
                    BR,
                    HIST,
                    SNR,
                    SNI,
                    par,
                    deg,
                    rtol,
                    atol,
                    floor,
                    enter,
                    leave,
                    log_floor,
                    t_samples,
                    j0,
                    Yn,
                    MODEn,
                    BRn,
                    HISTn,
                    GD,
                    CR,
                    CI,
                    ys,
                    smode,
                    sbranch,
                    dst,
                    ist,
                    SW,
                    s4,
                )
