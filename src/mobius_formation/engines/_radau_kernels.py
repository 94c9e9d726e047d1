"""Compiled (numba, cached on disk) barrier-safe Radau IIA step loop.

This is scipy's ``Radau`` (3-stage Radau IIA, order 5; ``scipy.integrate._ivp.radau``,
BSD-3-Clause, Copyright (c) 2001-2002 Enthought, Inc. 2003-2024, SciPy Developers) with the
barrier rules of :class:`mobius_formation.engines.radau.BarrierRadau`, transcribed to numba:

* simplified Newton iterations on the collocation system, in the eigenbasis of the Radau
  matrix (one real and one complex linear system per iteration), scipy's convergence-rate
  test and iteration limit (``NEWTON_MAXITER = 6``);
* the Jacobian is re-evaluated only when Newton converged slowly (``n_iter > 2`` and
  ``rate > 1e-3``) or failed with a stale Jacobian; LU factors are reused while the step
  size is unchanged;
* error estimate ``(MU_REAL/h I - J)^{-1} (f + Z^T E / h)`` (refined once after a rejection),
  RMS norm, scipy's ``predict_factor`` step-size controller;
* collocation-polynomial dense output (``Q = Z^T P``), also used to predict Newton's
  starting point;
* barrier: a non-finite stage (some stage outside the domain) fails Newton (step halved); a
  trial end state outside the domain (some ``D_k <= 0`` or ``|s~_k| >= delta_S``) or with a
  non-finite error estimate is rejected (step halved, counted).

Linear algebra.  ``dense = True``: the full Jacobian (``4N x 4N``, assembled from the
per-agent 4x4 blocks of :func:`._kernels.eval_rhs` and the neighbour coupling
:func:`.compiled.model.neighbour_weight`) is factorised
by LU with partial pivoting, real and complex -- exactly scipy's algorithm, ``O(N^3)`` per
factorisation.  ``dense = False``: only the block-diagonal part of the Jacobian enters the
Newton matrices (``N`` real and ``N`` complex 4x4 LUs); the coupling is then seen only by the
residual (inexact simplified Newton) and a step costs ``O(N + |E|)``.

Diagnostics (min margin, speed ratio, geofence clearance, Lyapunov monotonicity, step record)
reuse :func:`._kernels.observe` and :func:`._kernels.record_step`; the run's state, Radau's
step history included, lives in the one slot table of :mod:`.compiled.slots`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import _kernels as shared_step
from .compiled import model
from .compiled.linalg import lu4, lu_dense, solve4, solve_dense
from .compiled.params import P_PLANE
from .compiled.slots import (
    I_CURRENT_JAC,
    I_LU_VALID,
    I_N_NEWTON_FAIL,
    I_N_OUT,
    I_N_REJ_BARRIER,
    I_N_REJ_ERROR,
    I_NFEV,
    I_NJEV,
    I_NLU,
    I_SOL_VALID,
    I_STATUS,
    S_H_ABS,
    S_H_ABS_OLD,
    S_NEWTON_TOL,
    S_RADAU_ERR_OLD,
    S_T,
    S_T_OLD,
)

__all__ = ["advance_radau", "assemble_dense_jacobian"]

_S6 = 6.0**0.5
_C = np.array([(4.0 - _S6) / 10.0, (4.0 + _S6) / 10.0, 1.0])
_E = np.array([-13.0 - 7.0 * _S6, -13.0 + 7.0 * _S6, -1.0]) / 3.0
_MU_REAL = 3.0 + 3.0 ** (2.0 / 3.0) - 3.0 ** (1.0 / 3.0)
_MU_COMPLEX = (
    3.0
    + 0.5 * (3.0 ** (1.0 / 3.0) - 3.0 ** (2.0 / 3.0))
    - 0.5j * (3.0 ** (5.0 / 6.0) + 3.0 ** (7.0 / 6.0))
)
_T = np.array(
    [
        [0.09443876248897524, -0.14125529502095421, 0.03002919410514742],
        [0.25021312296533332, 0.20412935229379994, -0.38294211275726192],
        [1.0, 1.0, 0.0],
    ]
)
_TI = np.array(
    [
        [4.17871859155190428, 0.32768282076106237, 0.52337644549944951],
        [-4.17871859155190428, -0.32768282076106237, 0.47662355450055044],
        [0.50287263494578682, -2.57192694985560522, 0.59603920482822492],
    ]
)
_P = np.array(
    [
        [13.0 / 3.0 + 7.0 * _S6 / 3.0, -23.0 / 3.0 - 22.0 * _S6 / 3.0, 10.0 / 3.0 + 5.0 * _S6],
        [13.0 / 3.0 - 7.0 * _S6 / 3.0, -23.0 / 3.0 + 22.0 * _S6 / 3.0, 10.0 / 3.0 - 5.0 * _S6],
        [1.0 / 3.0, -8.0 / 3.0, 10.0 / 3.0],
    ]
)
_NEWTON_MAXITER = 6
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
_EPS = float(np.finfo(float).eps)


@njit(cache=True, nogil=True, error_model="numpy")
def assemble_dense_jacobian(jac, indptr, indices, par, J):
    """Full Jacobian ``J`` (4N, 4N) from the per-agent data ``jac`` (N, NJAC) of
    :func:`._kernels.eval_rhs`: diagonal 4x4 blocks plus the neighbour coupling
    (:func:`._kernels.neighbour_coupling`)."""
    n = indptr.shape[0] - 1
    m = 4 * n
    orig = par[P_PLANE] == 0.0
    cpl = np.empty(4)
    for i in range(m):
        for j in range(m):
            J[i, j] = 0.0
    for k in range(n):
        o = 4 * k
        for r in range(4):
            for c in range(4):
                J[o + r, o + c] = jac[k, 4 * r + c]
    for k in range(n):
        row = 4 * k + 3
        for p in range(indptr[k], indptr[k + 1]):
            j = indices[p]
            shared_step.neighbour_coupling(jac, k, j, orig, par, cpl)
            o = 4 * j
            if orig:
                J[row, o] += cpl[0]
                J[row, o + 1] += cpl[1]
            J[row, o + 3] += cpl[3]


@njit(cache=True, nogil=True, error_model="numpy")
def _factor(h, dense, J, jac, LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb):
    """LU factors of ``MU_REAL/h I - J`` and ``MU_COMPLEX/h I - J`` (dense or per block)."""
    mr = _MU_REAL / h
    mc = _MU_COMPLEX / h
    if dense:
        m = J.shape[0]
        for i in range(m):
            for j in range(m):
                LUr[i, j] = -J[i, j]
                LUc[i, j] = -J[i, j]
            LUr[i, i] += mr
            LUc[i, i] += mc
        lu_dense(LUr, pivr)
        lu_dense(LUc, pivc)
    else:
        n = jac.shape[0]
        for k in range(n):
            for i in range(16):
                lub[k, i] = -jac[k, i]
                luc[k, i] = -jac[k, i]
            for i in (0, 5, 10, 15):
                lub[k, i] += mr
                luc[k, i] += mc
            lu4(lub[k], pivb[k])
            lu4(luc[k], pivcb[k])


@njit(cache=True, nogil=True, error_model="numpy")
def _solve_r(dense, LUr, pivr, lub, pivb, b):
    if dense:
        solve_dense(LUr, pivr, b)
    else:
        for k in range(lub.shape[0]):
            solve4(lub[k], pivb[k], b, 4 * k)


@njit(cache=True, nogil=True, error_model="numpy")
def _solve_c(dense, LUc, pivc, luc, pivcb, b):
    if dense:
        solve_dense(LUc, pivc, b)
    else:
        for k in range(luc.shape[0]):
            solve4(luc[k], pivcb[k], b, 4 * k)


@njit(cache=True, nogil=True, error_model="numpy")
def _predict_factor(h_abs, h_abs_old, err, err_old):
    """scipy's ``predict_factor`` (NaN ``h_abs_old``/``err_old`` mean ``None``)."""
    if math.isnan(err_old) or math.isnan(h_abs_old) or err == 0.0:
        mult = 1.0
    else:
        mult = h_abs / h_abs_old * (err_old / err) ** 0.25
    if err == 0.0:
        return math.inf
    return min(1.0, mult) * err**-0.25


# ----------------------------------------------------------- pieces of scipy's Radau step
# shared by this loop, the barrier-chart loop (``_chart_kernels``) and the per-agent loop
# (``_multirate_kernels``); ``m = y.shape[0]`` unknowns.


@njit(cache=True, nogil=True, error_model="numpy")
def dense_output(x, y_old, Z, out, o):
    """Collocation dense output ``y_old + Q p(x)`` (scipy's ``RadauDenseOutput``, ``Q = Z^T
    P``) at ``x = (t - t_old)/h`` into ``out[o:o + m]``."""
    x2 = x * x
    x3 = x2 * x
    for q in range(y_old.shape[0]):
        qv = 0.0
        for r in range(3):
            qv += Z[r, q] * (_P[r, 0] * x + _P[r, 1] * x2 + _P[r, 2] * x3)
        out[o + q] = y_old[q] + qv


@njit(cache=True, nogil=True, error_model="numpy")
def newton_start(t, h, t_old, y_old, y, Z, sol_valid, Z0, tmp):
    """Newton's starting stages ``Z0`` (3, m): the previous step's collocation polynomial
    extrapolated to ``t + c_i h`` (zeros without one, or if it is not finite: the barrier
    can make the extrapolation leave the domain).  ``tmp`` (m,) is scratch."""
    m = y.shape[0]
    fin = sol_valid
    if sol_valid:
        hp = t - t_old
        for i in range(3):
            dense_output((t + h * _C[i] - t_old) / hp, y_old, Z, tmp, 0)
            for q in range(m):
                Z0[i, q] = tmp[q] - y[q]
                if not math.isfinite(Z0[i, q]):
                    fin = False
    if not fin:
        for i in range(3):
            for q in range(m):
                Z0[i, q] = 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def error_rhs(Zt, h, f, ZE, err):
    """``ZE = Z^T E / h`` and the error estimate's right-hand side ``err = f + ZE`` (before
    the solve with ``MU_REAL/h I - J``)."""
    for q in range(f.shape[0]):
        ZE[q] = (Zt[0, q] * _E[0] + Zt[1, q] * _E[1] + Zt[2, q] * _E[2]) / h
        err[q] = f[q] + ZE[q]


@njit(cache=True, nogil=True, error_model="numpy")
def scaled_rms(err, y, yn, rtol, atol, scale):
    """RMS norm of ``err`` with ``scale = atol + max(|y|, |yn|) rtol`` (filled)."""
    m = y.shape[0]
    acc = 0.0
    for q in range(m):
        scale[q] = atol + max(abs(y[q]), abs(yn[q])) * rtol
        acc += (err[q] / scale[q]) ** 2
    return math.sqrt(acc / m)


@njit(cache=True, nogil=True, error_model="numpy")
def accepted_factor(n_iter, rate, h_abs, h_abs_old, error_norm, err_old, safety):
    """After an accepted step: ``(recompute_jac, factor, keep_lu)`` by scipy's rules."""
    recompute_jac = n_iter > 2 and rate > 1e-3
    factor = _predict_factor(h_abs, h_abs_old, error_norm, err_old)
    factor = min(_MAX_FACTOR, safety * factor)
    keep_lu = True
    if not recompute_jac and factor < 1.2:
        factor = 1.0
    else:
        keep_lu = False
    return recompute_jac, factor, keep_lu


@njit(cache=True, nogil=True, error_model="numpy")
def collocation_start(Z0, W, Z):
    """Newton's start on the collocation system: ``Z = Z0``, ``W = T^{-1} Z0``."""
    for i in range(3):
        for q in range(Z0.shape[1]):
            W[i, q] = _TI[i, 0] * Z0[0, q] + _TI[i, 1] * Z0[1, q] + _TI[i, 2] * Z0[2, q]
            Z[i, q] = Z0[i, q]


@njit(cache=True, nogil=True, error_model="numpy")
def collocation_residual(F, W, h, fr, fc):
    """Right-hand sides of the real and complex Newton systems from the stage derivatives
    ``F`` (3, m) (scipy's ``solve_collocation_system``)."""
    mr = _MU_REAL / h
    mc = _MU_COMPLEX / h
    for q in range(F.shape[1]):
        fr[q] = _TI[0, 0] * F[0, q] + _TI[0, 1] * F[1, q] + _TI[0, 2] * F[2, q] - mr * W[0, q]
        fre = _TI[1, 0] * F[0, q] + _TI[1, 1] * F[1, q] + _TI[1, 2] * F[2, q]
        fim = _TI[2, 0] * F[0, q] + _TI[2, 1] * F[1, q] + _TI[2, 2] * F[2, q]
        fc[q] = complex(fre, fim) - mc * complex(W[1, q], W[2, q])


@njit(cache=True, nogil=True, error_model="numpy")
def collocation_update(fr, fc, scale, dW, W, Z, dW_norm_old, rate, k, tol):
    """One Newton update from the solved increments ``fr``, ``fc``: scipy's convergence-rate
    test and iteration limit.  Returns ``(code, dW_norm, rate)``; ``code`` 1: converged,
    -1: diverging or not finite (stop), 0: go on."""
    m = fr.shape[0]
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
        rate >= 1.0 or rate ** (_NEWTON_MAXITER - k) / (1.0 - rate) * dW_norm > tol
    ):
        return -1, dW_norm, rate
    if not math.isfinite(dW_norm):
        return -1, dW_norm, rate
    for i in range(3):
        for q in range(m):
            W[i, q] += dW[i, q]
    for i in range(3):
        for q in range(m):
            Z[i, q] = _T[i, 0] * W[0, q] + _T[i, 1] * W[1, q] + _T[i, 2] * W[2, q]
    if dW_norm == 0.0 or (not math.isnan(rate) and rate / (1.0 - rate) * dW_norm < tol):
        return 1, dW_norm, rate
    return 0, dW_norm, rate


@njit(cache=True, nogil=True, error_model="numpy")
def initial_step_probe(y, f, rtol, atol, interval):
    """scipy's ``select_initial_step`` (order 3), first half: ``(h0, d1)``; the caller then
    evaluates ``f`` at ``y + h0 f`` (domain-checked) and calls :func:`initial_step_finish`."""
    m = y.shape[0]
    d0 = 0.0
    d1 = 0.0
    for i in range(m):
        sc = atol + rtol * abs(y[i])
        d0 += (y[i] / sc) ** 2
        d1 += (f[i] / sc) ** 2
    d0 = math.sqrt(d0 / m)
    d1 = math.sqrt(d1 / m)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    return min(h0, interval), d1


@njit(cache=True, nogil=True, error_model="numpy")
def initial_step_finish(y, f, ft, ok1, h0, d1, rtol, atol, interval):
    """scipy's ``select_initial_step``, second half (``ft = f(y + h0 f)``, ``ok1``: that state
    is inside the domain)."""
    m = y.shape[0]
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
    return min(100.0 * h0, h1, interval)


@njit(cache=True, nogil=True, error_model="numpy")
def _collocation(
    y,
    h,
    Z0,
    scale,
    tol,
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
    jn,
    auxt,
    ist,
):
    """scipy's ``solve_collocation_system``.  ``Z`` receives the solution.
    Returns ``(converged, n_iter, rate)`` (``rate`` NaN when undefined)."""
    m = y.shape[0]
    collocation_start(Z0, W, Z)
    dW_norm_old = math.nan
    rate = math.nan
    converged = False
    k = 0
    for k in range(_NEWTON_MAXITER):
        finite = True
        for i in range(3):
            for q in range(m):
                yt[q] = y[q] + Z[i, q]
            ok = shared_step.eval_rhs(yt, par, indptr, indices, F[i], jn, False, auxt)
            ist[I_NFEV] += 1
            if not ok:
                finite = False
                break
        if not finite:
            break
        collocation_residual(F, W, h, fr, fc)
        _solve_r(dense, LUr, pivr, lub, pivb, fr)
        _solve_c(dense, LUc, pivc, luc, pivcb, fc)
        code, dW_norm, rate = collocation_update(fr, fc, scale, dW, W, Z, dW_norm_old, rate, k, tol)
        if code != 0:
            converged = code == 1
            break
        dW_norm_old = dW_norm
    return converged, k + 1, rate


@njit(cache=True, nogil=True, error_model="numpy")
def _start(
    y,
    f,
    jac,
    jn,
    aux,
    auxt,
    par,
    indptr,
    indices,
    t_end,
    rtol,
    atol,
    st,
    ist,
    ys,
    buf_t,
    buf_d,
    yt,
    ft,
    J,
    dense,
):
    """Initial ``f``, ``J``, first observation and scipy's ``select_initial_step`` (order 3).
    Returns ``False`` if ``y`` is outside the domain."""
    ok = shared_step.eval_rhs(y, par, indptr, indices, f, jac, True, aux)
    ist[I_NFEV] += 1
    ist[I_NJEV] += 1
    if not ok:
        st[S_T] = 0.0
        ist[I_STATUS] = 4
        return False
    if dense:
        assemble_dense_jacobian(jac, indptr, indices, par, J)
    shared_step.start_observation(y, par, indptr, aux, rtol, st, ist, ys, buf_t, buf_d)
    m = y.shape[0]
    h0, d1 = initial_step_probe(y, f, rtol, atol, t_end)
    for i in range(m):
        yt[i] = y[i] + h0 * f[i]
    ok1 = shared_step.eval_rhs(yt, par, indptr, indices, ft, jn, False, auxt)
    ist[I_NFEV] += 1
    st[S_H_ABS] = initial_step_finish(y, f, ft, ok1, h0, d1, rtol, atol, t_end)
    st[S_H_ABS_OLD] = math.nan
    st[S_RADAU_ERR_OLD] = math.nan
    st[S_NEWTON_TOL] = max(10.0 * _EPS / rtol, min(0.03, rtol**0.5))
    ist[I_CURRENT_JAC] = 1
    ist[I_LU_VALID] = 0
    ist[I_SOL_VALID] = 0
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def advance_radau(
    y,
    f,
    jac,
    par,
    indptr,
    indices,
    t_samples,
    ys,
    rtol,
    atol,
    floor,
    st,
    ist,
    buf_t,
    buf_d,
    max_steps,
    Z,
    y_old,
    J,
    LUr,
    pivr,
    LUc,
    pivc,
    lub,
    pivb,
    luc,
    pivcb,
    dense,
):  # noqa: C901
    """Integrate from ``st[t]`` towards ``t_samples[-1]`` with barrier-safe Radau IIA, for
    at most ``max_steps`` accepted steps (``<= 0``: unlimited).

    Parameters
    ----------
    y, f : ndarray (4N,)
        State at ``st[t]`` and its derivative (updated in place).
    jac : ndarray (N, 25)
        Per-agent Jacobian data (:func:`._kernels.eval_rhs`) of the current Jacobian.
    par, indptr, indices
        Scenario (:func:`.compiled.params.pack_params`, CSR neighbour lists).
    t_samples : ndarray (S,)
        Output times [s], increasing, ``t_samples[0] == 0``.
    ys : ndarray (S, 4N)
        Output: dense-output states at the sample times reached (``ist[n_out]`` rows).
    rtol, atol : float
        Tolerances (scipy's RMS norm, scale ``atol + rtol max(|y|, |y_new|)``).
    floor : float
        Stop with ``barrier_resolution_lost`` when an accepted step has
        ``min_k D_k/delta_T^2 < floor``.
    st, ist : ndarray
        Run state (:mod:`.compiled.slots`);
        ``ist[n_out] == 0`` starts a run.
    buf_t, buf_d : ndarray (cap,)
        Step record (decimated by pairs when full).
    max_steps : int
    Z : ndarray (3, 4N)
        Stage increments of the last accepted step (dense output).
    y_old : ndarray (4N,)
        State at the start of the last accepted step.
    J : ndarray (4N, 4N) or (1, 1)
        Full Jacobian (dense path only).
    LUr, pivr, LUc, pivc
        Dense LU storage (real, complex), shape (4N, 4N)/(4N,) or (1, 1)/(1,).
    lub, pivb, luc, pivcb
        Block LU storage (real, complex), shape (N, 16)/(N, 4) or dummies.
    dense : bool
        Full-Jacobian (``True``) or block-diagonal (``False``) Newton matrices.

    Returns
    -------
    int
        Status code (:data:`.compiled.slots.STATUS_NAMES`); 0 means "budget exhausted, call again".
    """
    n = indptr.shape[0] - 1
    m = 4 * n
    t_end = t_samples[-1]
    ns = t_samples.shape[0]
    aux = np.empty((shared_step.NAUX, n))
    auxt = np.empty((shared_step.NAUX, n))
    jn = np.empty((n, model.NJAC))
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
    if ist[I_N_OUT] == 0:
        if not _start(
            y,
            f,
            jac,
            jn,
            aux,
            auxt,
            par,
            indptr,
            indices,
            t_end,
            rtol,
            atol,
            st,
            ist,
            ys,
            buf_t,
            buf_d,
            yt,
            ft,
            J,
            dense,
        ):
            return ist[I_STATUS]
        while ist[I_N_OUT] < ns and t_samples[ist[I_N_OUT]] <= 0.0:
            ist[I_N_OUT] += 1
        ist[I_STATUS] = 0
    if ist[I_STATUS] != 0:
        return ist[I_STATUS]
    newton_tol = st[S_NEWTON_TOL]
    t = st[S_T]
    steps = 0
    while True:
        if t >= t_end:
            ist[I_STATUS] = 1
            break
        if max_steps > 0 and steps >= max_steps:
            break
        steps += 1
        # ------------------------------------------------ scipy Radau._step_impl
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
            # starting guess: the previous step's collocation polynomial
            newton_start(t, h, st[S_T_OLD], y_old, y, Z, ist[I_SOL_VALID] != 0, Z0, yt)
            for q in range(m):
                scale[q] = atol + abs(y[q]) * rtol
            converged = False
            while not converged:
                if not lu_ok:
                    _factor(h, dense, J, jac, LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb)
                    ist[I_NLU] += 2
                    lu_ok = True
                converged, n_iter, rate = _collocation(
                    y,
                    h,
                    Z0,
                    scale,
                    newton_tol,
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
                    jn,
                    auxt,
                    ist,
                )
                if not converged:
                    if current_jac:
                        break
                    shared_step.eval_rhs(y, par, indptr, indices, ft, jac, True, auxt)
                    ist[I_NJEV] += 1
                    if dense:
                        assemble_dense_jacobian(jac, indptr, indices, par, J)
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
                okn = shared_step.eval_rhs(yn, par, indptr, indices, fn, jn, False, aux)
            if not (fin and okn):  # barrier: trial end state outside the domain
                ist[I_N_REJ_BARRIER] += 1
                h_abs *= 0.5
                lu_ok = False
                rejected = True
                continue
            error_rhs(Zt, h, f, ZE, err)
            _solve_r(dense, LUr, pivr, lub, pivb, err)
            error_norm = scaled_rms(err, y, yn, rtol, atol, scale)
            safety = 0.9 * (2 * _NEWTON_MAXITER + 1) / (2 * _NEWTON_MAXITER + n_iter)
            if rejected and error_norm > 1.0:
                for q in range(m):
                    yt[q] = y[q] + err[q]
                ok2 = shared_step.eval_rhs(yt, par, indptr, indices, ft, jn, False, auxt)
                ist[I_NFEV] += 1
                if ok2:
                    for q in range(m):
                        err[q] = ft[q] + ZE[q]
                    _solve_r(dense, LUr, pivr, lub, pivb, err)
                    acc = 0.0
                    for q in range(m):
                        acc += (err[q] / scale[q]) ** 2
                    error_norm = math.sqrt(acc / m)
                else:
                    error_norm = math.nan
            if not math.isfinite(error_norm):  # barrier: never accept on a NaN estimate
                h_abs *= 0.5
                lu_ok = False
                rejected = True
                continue
            if error_norm > 1.0:
                ist[I_N_REJ_ERROR] += 1
                factor = _predict_factor(h_abs, h_abs_old, error_norm, err_old)
                h_abs *= max(_MIN_FACTOR, safety * factor)
                lu_ok = False
                rejected = True
            else:
                accepted = True
        if failed:
            ist[I_CURRENT_JAC] = 1 if current_jac else 0
            ist[I_LU_VALID] = 0
            ist[I_STATUS] = 3
            break
        recompute_jac, factor, keep_lu = accepted_factor(
            n_iter, rate, h_abs, h_abs_old, error_norm, err_old, safety
        )
        lu_ok = lu_ok and keep_lu
        ist[I_NFEV] += 1  # f_new (evaluated above, with the domain check)
        if recompute_jac:
            shared_step.eval_rhs(yn, par, indptr, indices, fn, jac, True, aux)
            ist[I_NJEV] += 1
            if dense:
                assemble_dense_jacobian(jac, indptr, indices, par, J)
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
        st[S_T_OLD] = t
        ist[I_SOL_VALID] = 1
        t_old = t
        t = t_new
        st[S_T] = t
        # ------------------------------------------------ dense output at the samples
        hp = t - t_old
        j = ist[I_N_OUT]
        while j < ns and t_samples[j] <= t:
            ts = t_samples[j]
            if ts == t:
                for q in range(m):
                    ys[j, q] = y[q]
            else:
                dense_output((ts - t_old) / hp, y_old, Z, ys[j], 0)
            j += 1
        ist[I_N_OUT] = j
        # ------------------------------------------------ diagnostics, resolution floor
        dmin = shared_step.observe(y, par, indptr, aux, st, ist)
        shared_step.record_step(t, dmin, st, ist, buf_t, buf_d)
        if dmin < floor:
            shared_step.stop_below_floor(t, aux, st, ist)
            break
    st[S_T] = t
    if ist[I_STATUS] != 0:
        shared_step.flush_record(st, ist, buf_t, buf_d)
    return ist[I_STATUS]
