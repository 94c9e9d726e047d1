"""Compiled (numba, cached on disk) barrier-chart kernels and Radau IIA loop.

The mixed ordinary/chart system of :mod:`mobius_formation.chart` compiled: agents in
ordinary mode carry ``[Re rho, Im rho, s, gamma]`` (transformed plane), agents in the chart
``[ell, beta, P, s]`` with branch ``c = +-1`` (``docs/barrier_chart.md``).  The right-hand
side (:func:`mixed_eval`) and its analytic Jacobian (4x4 blocks per agent plus the neighbour
coupling through ``gamma``, over the CSR lists; unit weights as in :mod:`._kernels`) assemble
the per-agent formulas of :mod:`.compiled.model` (``mixed_heading``, ``mixed_terms``,
``mixed_block``), the compiled twins of :class:`~mobius_formation.chart.MixedTerms`,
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

from . import _radau_kernels as radau
from .compiled import model
from .compiled.linalg import lu_band, solve4, solve_band, solve_dense
from .compiled.model import (
    NT,
    TM_B,
    TM_C,
    TM_COS,
    TM_D_RATIO,
    TM_EPS,
    TM_LC_IM,
    TM_LC_RE,
    TM_LOG_D,
    TM_SIN,
    TM_SPEED_ERR,
    TM_X,
)
from .compiled.params import P_DELTA_S, P_DELTA_T, P_SIGMA
from .compiled.slots import (
    I_CURRENT_JAC,
    I_LU_VALID,
    I_LYAP_OK,
    I_MIN_CLR_AGENT,
    I_MIN_D_AGENT,
    I_N_NEWTON_FAIL,
    I_N_OUT,
    I_N_REJ_BARRIER,
    I_N_REJ_ERROR,
    I_N_STEPS,
    I_N_SWITCH,
    I_NBUF,
    I_NFEV,
    I_NJEV,
    I_NLU,
    I_SOL_VALID,
    I_STARTED,
    I_STATUS,
    I_STOP_AGENT,
    I_STOP_KIND,
    S_H_ABS,
    S_H_ABS_OLD,
    S_MAX_SPR,
    S_MAX_V_INC,
    S_MIN_CLR,
    S_MIN_CLR_T,
    S_MIN_D_T,
    S_MIN_LOG_D,
    S_NEWTON_TOL,
    S_RADAU_ERR_OLD,
    S_STOP_T,
    S_T,
    S_T_OLD,
    S_V0,
    S_V_FINAL,
    S_V_PREV,
    S_V_TOL,
)

#: Newton-matrix storage of :func:`advance_chart`: 4x4 diagonal blocks only (inexact Newton),
#: the full Jacobian dense, the full Jacobian banded (agents ordered for a small band), or the
#: full Jacobian through its graph structure (:func:`_factor_mixed`, Schur complement).
LINEAR_BLOCK, LINEAR_DENSE, LINEAR_BAND, LINEAR_SCHUR = 0, 1, 2, 3

__all__ = ["NT", "mixed_eval", "advance_chart", "sample_terms", "observe_mixed", "switch_modes"]


@njit(cache=True, nogil=True, error_model="numpy")
def mixed_eval(y, mode, branch, par, indptr, indices, f, tm, want_jac, linear, J, jb):
    """Right-hand side ``f`` of the mixed system at ``y`` (and, with ``want_jac``, its
    analytic Jacobian: the 4x4 diagonal blocks ``jb`` (N, 16), row-major, and unless
    ``linear == LINEAR_BLOCK`` the whole matrix ``J``, dense (4N, 4N) or banded).  ``tm``
    (NT, N) receives the per-agent terms.

    Returns ``True`` when every agent is strictly inside the domain (ordinary ``D > 0``,
    ``|s~| < delta_S``, chart ``|eps P| < 1``, all finite).  ``f`` is computed regardless."""
    n = indptr.shape[0] - 1
    ok = True
    for k in range(n):
        if not model.mixed_heading(y, 4 * k, k, mode[k], branch[k], tm):
            ok = False
    for k in range(n):
        sr = 0.0
        si = 0.0
        for p in range(indptr[k], indptr[k + 1]):
            j = indices[p]
            sr += tm[TM_COS, j]
            si += tm[TM_SIN, j]
        deg = indptr[k + 1] - indptr[k]
        if not model.mixed_terms(y, 4 * k, k, mode[k], branch[k], par, deg, sr, si, f, tm):
            ok = False
    if want_jac:
        _mixed_jac(mode, branch, par, indptr, indices, tm, linear, J, jb)
    return ok


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _jadd(J, band, kl, i, j, v):
    """``J[i, j] += v`` in dense or band storage (:mod:`.compiled.linalg`)."""
    if band:
        J[i, j - i + kl] += v
    else:
        J[i, j] += v


@njit(cache=True, nogil=True, error_model="numpy")
def _mixed_jac(mode, branch, par, indptr, indices, tm, linear, J, jb):
    """The analytic Jacobian: diagonal blocks into ``jb`` and, unless ``linear`` is
    ``LINEAR_BLOCK``, the whole matrix (blocks and neighbour coupling) into ``J``, dense or
    banded (the agents' order must then keep every edge within the band)."""
    n = indptr.shape[0] - 1
    dgam = np.zeros((n, 4))
    coef = np.zeros((n, 4))
    blk = np.zeros(16)
    wk = np.zeros(20)
    full = linear == LINEAR_DENSE or linear == LINEAR_BAND
    band = linear == LINEAR_BAND
    schur = linear == LINEAR_SCHUR
    kl = (J.shape[1] - 1) // 3 if band else 0
    if full:
        for i in range(J.shape[0]):
            for j in range(J.shape[1]):
                J[i, j] = 0.0
    for k in range(n):
        model.mixed_block(k, mode[k], branch[k], par, tm, blk, dgam[k], coef[k], wk)
        o = 4 * k
        for i in range(16):
            jb[k, i] = blk[i]
        if schur:
            for i in range(4):
                J[0, 4 * k + i] = dgam[k, i]
                J[0, 4 * n + 4 * k + i] = coef[k, i]
        if full:
            for r in range(4):
                for q in range(4):
                    _jadd(J, band, kl, o + r, o + q, blk[4 * r + q])
    if full or schur:
        for r in range(n):
            crr = tm[TM_COS, r]
            cir = tm[TM_SIN, r]
            for p in range(indptr[r], indptr[r + 1]):
                q = indices[p]
                dtdg = model.tau_neighbour_derivative(crr, cir, tm[TM_COS, q], tm[TM_SIN, q])
                if schur:
                    J[0, 8 * n + p] = dtdg
                    continue
                for eq in range(4):
                    cf = coef[r, eq] * dtdg
                    if cf != 0.0:
                        for comp in range(4):
                            _jadd(J, band, kl, 4 * r + eq, 4 * q + comp, cf * dgam[q, comp])


@njit(cache=True, nogil=True, error_model="numpy")
def _schur_factor(jb, J, lub, pivb, LU, piv, indptr, indices):
    """Factor ``mu I - J`` (one of the two Radau shifts, in ``lub``) through the graph
    structure of the coupling, ``J = blockdiag(B_k) + Cf A Dg^T`` (``Cf``: the coefficients
    ``d f_k / d tau_k``, ``Dg``: ``d gamma_q / d X_q``, ``A``: ``d tau_r / d gamma_q`` on the
    edges): with ``M = mu I - blockdiag(B_k)`` (4x4 LUs ``lub``), ``u_k = M_k^{-1} Cf_k`` and
    ``S_k = Dg_k . u_k``, the system reduces to the N x N system ``(I - A S) w = A Dg^T M^{-1}
    b``, which has the graph's pattern and is LU-factorised in band storage (``O(N b^2)``).
    ``LU`` (N, 4 + band_width(b)): ``u_k`` then the band factors."""
    n = jb.shape[0]
    kl = (LU.shape[1] - 5) // 3
    S = np.empty(n, dtype=LU.dtype)
    u = np.empty(4, dtype=LU.dtype)
    for k in range(n):
        for i in range(4):
            u[i] = J[0, 4 * n + 4 * k + i]
        solve4(lub[k], pivb[k], u, 0)
        acc = 0.0 * u[0]
        for i in range(4):
            LU[k, i] = u[i]
            acc += J[0, 4 * k + i] * u[i]
        S[k] = acc
    for r in range(n):
        for j in range(4, LU.shape[1]):
            LU[r, j] = 0.0
        LU[r, 4 + kl] = 1.0
        for p in range(indptr[r], indptr[r + 1]):
            q = indices[p]
            LU[r, 4 + q - r + kl] -= J[0, 8 * n + p] * S[q]
    lu_band(LU[:, 4:], piv, kl)


@njit(cache=True, nogil=True, error_model="numpy")
def _schur_solve(LU, piv, lub, pivb, b, J, indptr, indices):
    """Solve ``(mu I - J) x = b`` in place with the factors of :func:`_schur_factor`."""
    n = lub.shape[0]
    kl = (LU.shape[1] - 5) // 3
    for k in range(n):
        solve4(lub[k], pivb[k], b, 4 * k)
    g = np.empty(n, dtype=b.dtype)
    for k in range(n):
        acc = 0.0 * b[0]
        for i in range(4):
            acc += J[0, 4 * k + i] * b[4 * k + i]
        g[k] = acc
    w = np.empty(n, dtype=b.dtype)
    for r in range(n):
        acc = 0.0 * b[0]
        for p in range(indptr[r], indptr[r + 1]):
            acc += J[0, 8 * n + p] * g[indices[p]]
        w[r] = acc
    solve_band(LU[:, 4:], piv, kl, w)
    for k in range(n):
        for i in range(4):
            b[4 * k + i] += w[k] * LU[k, i]


@njit(cache=True, nogil=True, error_model="numpy")
def _factor_mixed(h, linear, J, jb, LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb, indptr, indices):
    """LU factors of ``MU_REAL/h I - J`` and ``MU_COMPLEX/h I - J``: banded
    (``LINEAR_BAND``), through the graph structure (``LINEAR_SCHUR``), dense or per 4x4 block
    (:func:`._radau_kernels._factor`)."""
    if linear == LINEAR_SCHUR:
        radau._factor(h, False, J, jb, LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb)
        _schur_factor(jb, J, lub, pivb, LUr, pivr, indptr, indices)
        _schur_factor(jb, J, luc, pivcb, LUc, pivc, indptr, indices)
        return
    if linear != LINEAR_BAND:
        radau._factor(h, linear == LINEAR_DENSE, J, jb, LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb)
        return
    mr = radau._MU_REAL / h
    mc = radau._MU_COMPLEX / h
    kl = (J.shape[1] - 1) // 3
    for i in range(J.shape[0]):
        for j in range(J.shape[1]):
            LUr[i, j] = -J[i, j]
            LUc[i, j] = -J[i, j]
        LUr[i, kl] += mr
        LUc[i, kl] += mc
    lu_band(LUr, pivr, kl)
    lu_band(LUc, pivc, kl)


@njit(cache=True, nogil=True, error_model="numpy")
def _solve_mixed(linear, LU, piv, lub, pivb, b, J, indptr, indices):
    """Solve with the factors of :func:`_factor_mixed` (real or complex ones)."""
    if linear == LINEAR_SCHUR:
        _schur_solve(LU, piv, lub, pivb, b, J, indptr, indices)
    elif linear == LINEAR_BAND:
        solve_band(LU, piv, (LU.shape[1] - 1) // 3, b)
    elif linear == LINEAR_DENSE:
        solve_dense(LU, piv, b)
    else:
        for k in range(lub.shape[0]):
            solve4(lub[k], pivb[k], b, 4 * k)


@njit(cache=True, nogil=True, error_model="numpy")
def agent_clearance(y, o, k, mk, c, par, tm):
    """Fence clearance [m] of agent ``k`` of a mixed state (``tm[:, k]`` evaluated), accurate
    for chart agents (:func:`.compiled.model.chart_fence_clearance`)."""
    if not mk:
        return model.image_clearance(y[o], y[o + 1], par)
    rr, ri, _s, _g = model.from_chart(
        par[P_DELTA_T], par[P_SIGMA], y[o], y[o + 1], y[o + 2], y[o + 3], c
    )
    return model.chart_fence_clearance(rr, ri, c, tm[TM_EPS, k], tm[TM_C, k], tm[TM_X, k], par)


@njit(cache=True, nogil=True, error_model="numpy")
def observe_mixed(t, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l):
    """The reference engine's ``observe`` at an accepted state (``tm`` evaluated there):
    smallest log margin, speed ratio, clearance, ``V`` (``S`` from the log margins) and one
    step record.  Returns the index of the agent with the smallest log margin."""
    n = indptr.shape[0] - 1
    dS = par[P_DELTA_S]
    lmin = math.inf
    kmin = 0
    spr = 0.0
    cmin = math.inf
    cag = 0
    S = 0.0
    H = 0.0
    U = 0.0
    for k in range(n):
        ld = tm[TM_LOG_D, k]
        if ld < lmin:
            lmin = ld
            kmin = k
        q = abs(tm[TM_SPEED_ERR, k]) / dS
        if q > spr:
            spr = q
        clr = agent_clearance(y, 4 * k, k, mode[k], branch[k], par, tm)
        if clr < cmin:
            cmin = clr
            cag = k
        dS_, dH, dU = model.lyapunov_agent_terms(
            ld, q, tm[TM_COS, k], tm[TM_SIN, k], tm[TM_LC_RE, k], tm[TM_LC_IM, k]
        )
        S += dS_
        H += dH
        U += dU
    if lmin < st[S_MIN_LOG_D]:
        st[S_MIN_LOG_D] = lmin
        st[S_MIN_D_T] = t
        ist[I_MIN_D_AGENT] = kmin
    if spr > st[S_MAX_SPR]:
        st[S_MAX_SPR] = spr
    if cmin < st[S_MIN_CLR]:
        st[S_MIN_CLR] = cmin
        st[S_MIN_CLR_T] = t
        ist[I_MIN_CLR_AGENT] = cag
    V = model.lyapunov_V(S, H, U, n, par)
    if math.isnan(st[S_V_PREV]):
        st[S_V0] = V
        st[S_V_TOL] = model.v_tolerance(V, rtol)
    else:
        inc = V - st[S_V_PREV]
        if inc > st[S_MAX_V_INC]:
            st[S_MAX_V_INC] = inc
        if inc > st[S_V_TOL]:
            ist[I_LYAP_OK] = 0
        ist[I_N_STEPS] += 1
    st[S_V_PREV] = V
    st[S_V_FINAL] = V
    nb = ist[I_NBUF]
    buf_t[nb] = t
    buf_l[nb] = lmin
    ist[I_NBUF] = nb + 1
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
    linear,
    J,
    jb,
    st,
    ist,
    yt,
    ft,
    tmt,
):
    """A fresh solver at ``(t, y)``: ``f``, Jacobian, scipy's initial step (order 3), no
    step history, no LU.  Returns ``False`` if ``y`` is outside the domain."""
    ok = mixed_eval(y, mode, branch, par, indptr, indices, f, tm, True, linear, J, jb)
    ist[I_NFEV] += 1
    ist[I_NJEV] += 1
    if not ok:
        return False
    m = y.shape[0]
    interval = t_end - t
    h0, d1 = radau.initial_step_probe(y, f, rtol, atol, interval)
    for i in range(m):
        yt[i] = y[i] + h0 * f[i]
    ok1 = mixed_eval(yt, mode, branch, par, indptr, indices, ft, tmt, False, linear, J, jb)
    ist[I_NFEV] += 1
    st[S_H_ABS] = radau.initial_step_finish(y, f, ft, ok1, h0, d1, rtol, atol, interval)
    st[S_H_ABS_OLD] = math.nan
    st[S_RADAU_ERR_OLD] = math.nan
    st[S_NEWTON_TOL] = max(10.0 * radau._EPS / rtol, min(0.03, rtol**0.5))
    ist[I_CURRENT_JAC] = 1
    ist[I_LU_VALID] = 0
    ist[I_SOL_VALID] = 0
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def switch_modes(t, y, mode, branch, par, tm, enter, leave, first, sw_t, sw_a, sw_to, sw_d, ist):
    """Apply the hysteresis rule (:func:`.compiled.model.chart_switch`) at an accepted state
    (``tm`` evaluated there).  Returns ``True`` when some agent switched (or ``first``)."""
    changed = first
    for k in range(mode.shape[0]):
        o = 4 * k
        D = tm[TM_D_RATIO, k]
        to = model.chart_switch(mode[k], D, y[o], y[o + 2], enter, leave)
        if to >= 0:
            branch[k] = model.apply_switch(y, o, to, branch[k], par)
            mode[k] = to == 1
            changed = True
            log_switch(t, k, to, D, sw_t, sw_a, sw_to, sw_d, ist)
    return changed


@njit(cache=True, nogil=True, error_model="numpy")
def log_switch(t, k, to, D, sw_t, sw_a, sw_to, sw_d, ist):
    i = ist[I_N_SWITCH]
    if i < sw_t.shape[0]:
        sw_t[i] = t
        sw_a[i] = k
        sw_to[i] = to
        sw_d[i] = D
    ist[I_N_SWITCH] = i + 1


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
    linear,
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
    radau.collocation_start(Z0, W, Z)
    dW_norm_old = math.nan
    rate = math.nan
    converged = False
    k = 0
    for k in range(radau._NEWTON_MAXITER):
        finite = True
        for i in range(3):
            for q in range(m):
                yt[q] = y[q] + Z[i, q]
            ok = mixed_eval(yt, mode, branch, par, indptr, indices, F[i], tmt, False, linear, J, jb)
            ist[I_NFEV] += 1
            if not ok:
                finite = False
                break
        if not finite:
            break
        radau.collocation_residual(F, W, h, fr, fc)
        _solve_mixed(linear, LUr, pivr, lub, pivb, fr, J, indptr, indices)
        _solve_mixed(linear, LUc, pivc, luc, pivcb, fc, J, indptr, indices)
        code, dW_norm, rate = radau.collocation_update(
            fr, fc, scale, dW, W, Z, dW_norm_old, rate, k, tol
        )
        if code != 0:
            converged = code == 1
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
    Z,
    y_old,
    tm,
    linear,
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
    if ist[I_STARTED] == 0:
        t = t_samples[0]
        st[S_T] = t
        st[S_MIN_LOG_D] = math.inf
        st[S_MAX_SPR] = 0.0
        st[S_MIN_CLR] = math.inf
        st[S_V_PREV] = math.nan
        st[S_MAX_V_INC] = 0.0
        st[S_STOP_T] = math.nan
        ist[I_LYAP_OK] = 1
        ist[I_STOP_AGENT] = -1
        ist[I_STARTED] = 1
        mixed_eval(y, mode, branch, par, indptr, indices, f, tm, False, linear, J, jb)
        if buf_t.shape[0] < 1:
            ist[I_STATUS] = 5
            return 5
        observe_mixed(t, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l)
        for q in range(m):
            ys[0, q] = y[q]
        for k in range(n):
            smode[0, k] = mode[k]
            sbranch[0, k] = branch[k]
        ist[I_N_OUT] = 1
        while ist[I_N_OUT] < ns and t_samples[ist[I_N_OUT]] <= t:
            ist[I_N_OUT] += 1
        switch_modes(t, y, mode, branch, par, tm, enter, leave, first, sw_t, sw_a, sw_to, sw_d, ist)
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
            linear,
            J,
            jb,
            st,
            ist,
            yt,
            ft,
            tmt,
        ):
            ist[I_STATUS] = 4
            return 4
        ist[I_STATUS] = 0
    if ist[I_STATUS] != 0 and ist[I_STATUS] != 5:
        return ist[I_STATUS]
    ist[I_STATUS] = 0
    newton_tol = st[S_NEWTON_TOL]
    t = st[S_T]
    steps = 0
    cap = buf_t.shape[0]
    while True:
        if t >= t_end:
            ist[I_STATUS] = 1
            break
        if max_steps > 0 and steps >= max_steps:
            break
        if ist[I_NBUF] >= cap:
            ist[I_STATUS] = 5
            break
        steps += 1
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h_abs = st[S_H_ABS]
        h_abs_old = st[S_H_ABS_OLD]
        err_old = st[S_RADAU_ERR_OLD]
        if h_abs < min_step:
            h_abs = min_step
            h_abs_old = math.nan
            err_old = math.nan
        current_jac = ist[I_CURRENT_JAC] != 0
        lu_ok = ist[I_LU_VALID] != 0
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
            radau.newton_start(t, h, st[S_T_OLD], y_old, y, Z, ist[I_SOL_VALID] != 0, Z0, yt)
            for q in range(m):
                scale[q] = atol + abs(y[q]) * rtol
            converged = False
            while not converged:
                if not lu_ok:
                    _factor_mixed(
                        h,
                        linear,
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
                        indptr,
                        indices,
                    )
                    ist[I_NLU] += 2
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
                    linear,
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
                    mixed_eval(y, mode, branch, par, indptr, indices, ft, tmt, True, linear, J, jb)
                    ist[I_NJEV] += 1
                    current_jac = True
                    lu_ok = False
            if not converged:
                ist[I_N_NEWTON_FAIL] += 1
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
                    yn, mode, branch, par, indptr, indices, fn, tmn, False, linear, J, jb
                )
            if not (fin and okn):
                ist[I_N_REJ_BARRIER] += 1
                h_abs *= 0.5
                lu_ok = False
                rejected = True
                continue
            radau.error_rhs(Zt, h, f, ZE, err)
            _solve_mixed(linear, LUr, pivr, lub, pivb, err, J, indptr, indices)
            error_norm = radau.scaled_rms(err, y, yn, rtol, atol, scale)
            safety = 0.9 * (2 * radau._NEWTON_MAXITER + 1) / (2 * radau._NEWTON_MAXITER + n_iter)
            if rejected and error_norm > 1.0:
                for q in range(m):
                    yt[q] = y[q] + err[q]
                ok2 = mixed_eval(
                    yt, mode, branch, par, indptr, indices, ft, tmt, False, linear, J, jb
                )
                ist[I_NFEV] += 1
                if ok2:
                    for q in range(m):
                        err[q] = ft[q] + ZE[q]
                    _solve_mixed(linear, LUr, pivr, lub, pivb, err, J, indptr, indices)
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
                ist[I_N_REJ_ERROR] += 1
                factor = radau._predict_factor(h_abs, h_abs_old, error_norm, err_old)
                h_abs *= max(radau._MIN_FACTOR, safety * factor)
                lu_ok = False
                rejected = True
            else:
                accepted = True
        if failed:
            ist[I_CURRENT_JAC] = 1 if current_jac else 0
            ist[I_LU_VALID] = 0
            ist[I_STATUS] = 3
            break
        recompute_jac, factor, keep_lu = radau.accepted_factor(
            n_iter, rate, h_abs, h_abs_old, error_norm, err_old, safety
        )
        lu_ok = lu_ok and keep_lu
        ist[I_NFEV] += 1
        if recompute_jac:
            mixed_eval(yn, mode, branch, par, indptr, indices, fn, tmn, True, linear, J, jb)
            ist[I_NJEV] += 1
            current_jac = True
        else:
            current_jac = False
        st[S_H_ABS_OLD] = st[S_H_ABS]
        st[S_RADAU_ERR_OLD] = error_norm
        st[S_H_ABS] = h_abs * factor
        ist[I_CURRENT_JAC] = 1 if current_jac else 0
        ist[I_LU_VALID] = 1 if lu_ok else 0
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
        st[S_T_OLD] = t
        ist[I_SOL_VALID] = 1
        t_old = t
        t = t_new
        st[S_T] = t
        # ------------------------------------------------ diagnostics, dense output
        kmin = observe_mixed(t, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l)
        hp = t - t_old
        j = ist[I_N_OUT]
        while j < ns and t_samples[j] <= t:
            tsj = t_samples[j]
            if tsj == t:
                for q in range(m):
                    ys[j, q] = y[q]
            else:
                radau.dense_output((tsj - t_old) / hp, y_old, Z, ys[j], 0)
            for k in range(n):
                smode[j, k] = mode[k]
                sbranch[j, k] = branch[k]
            j += 1
        ist[I_N_OUT] = j
        if tm[TM_LOG_D, kmin] < log_floor:
            ist[I_STATUS] = 2
            ist[I_STOP_KIND] = 1
            st[S_STOP_T] = t
            ist[I_STOP_AGENT] = kmin
            break
        low = -1
        for k in range(n):
            if not mode[k] and tm[TM_D_RATIO, k] < floor:
                low = k
                break
        if low >= 0:
            ist[I_STATUS] = 2
            ist[I_STOP_KIND] = 2
            st[S_STOP_T] = t
            ist[I_STOP_AGENT] = low
            break
        # ------------------------------------------------ mode switches: restart
        if t < t_end:
            if switch_modes(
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
                    linear,
                    J,
                    jb,
                    st,
                    ist,
                    yt,
                    ft,
                    tmt,
                ):
                    ist[I_STATUS] = 3
                    break
    st[S_T] = t
    return ist[I_STATUS]


@njit(cache=True, nogil=True, error_model="numpy")
def sample_terms(ys, smode, sbranch, par, indptr, indices, yo, gap, sB, slogD):
    """Per sample: ordinary transformed state ``yo``, accurate gap ``1 - |E|/delta_T``, and
    (chart agents; NaN elsewhere) the barrier term ``B`` and ``ln(D/delta_T^2)``."""
    ns = ys.shape[0]
    n = indptr.shape[0] - 1
    m = 4 * n
    dT = par[P_DELTA_T]
    dT2 = dT * dT
    sig = par[P_SIGMA]
    tm = np.empty((NT, n))
    f = np.empty(m)
    J = np.empty((1, 1))
    jb = np.empty((1, 16))
    for i in range(ns):
        mixed_eval(
            ys[i], smode[i], sbranch[i], par, indptr, indices, f, tm, False, LINEAR_BLOCK, J, jb
        )
        for k in range(n):
            o = 4 * k
            if smode[i, k]:
                rr, ri, s, gam = model.from_chart(
                    dT, sig, ys[i, o], ys[i, o + 1], ys[i, o + 2], ys[i, o + 3], sbranch[i, k]
                )
                yo[i, o] = rr
                yo[i, o + 1] = ri
                yo[i, o + 2] = s
                yo[i, o + 3] = gam
                gap[i, k] = math.exp(ys[i, o]) / dT
                sB[i, k] = tm[TM_B, k]
                slogD[i, k] = tm[TM_LOG_D, k]
            else:
                for q in range(4):
                    yo[i, o + q] = ys[i, o + q]
                cg = math.cos(ys[i, o + 3])
                sg = math.sin(ys[i, o + 3])
                Er, Ei, _D, _m, _B = model.barrier_terms(ys[i, o], ys[i, o + 1], cg, sg, sig, dT2)
                gap[i, k] = 1.0 - math.hypot(Er, Ei) / dT
                sB[i, k] = math.nan
                slogD[i, k] = math.nan
