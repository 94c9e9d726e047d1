"""One barrier-safe Radau IIA step for every compiled engine (numba, cached on disk).

This is scipy's ``Radau`` (3-stage Radau IIA, order 5; ``scipy.integrate._ivp.radau``,
BSD-3-Clause, Copyright (c) 2001-2002 Enthought, Inc. 2003-2024, SciPy Developers) with the
barrier rules of :class:`mobius_formation.sim.engines.radau.BarrierRadau`, transcribed to numba
once and used by the three compiled engines:

* :func:`radau_start` (fresh ``f``, Jacobian and, if asked, scipy's ``select_initial_step``
  of order 3: :func:`initial_step`), :func:`radau_resume` (fresh ``f`` only: the multirate
  agent continued into a new window), :func:`radau_step` (one step, attempted until accepted
  or failed) and the collocation driver :func:`_collocation` (simplified Newton in the
  eigenbasis of the Radau matrix: one real and one complex linear system per iteration,
  scipy's convergence-rate test and ``NEWTON_MAXITER = 6``);
* the Jacobian is re-evaluated only when Newton converged slowly (``n_iter > 2`` and
  ``rate > 1e-3``) or failed with a stale Jacobian; LU factors are reused while the step
  size is unchanged;
* error estimate ``(MU_REAL/h I - J)^{-1} (f + Z^T E / h)`` (refined once after a rejection),
  RMS norm, scipy's ``predict_factor`` step-size controller;
* collocation-polynomial dense output (:func:`dense_output`, ``Q = Z^T P``), also Newton's
  starting point;
* barrier: a non-finite stage (some stage outside the domain) fails Newton (step halved); a
  trial end state outside the domain (the evaluation returns ``False``: some ``D_k <= 0``,
  ``|s~_k| >= delta_S``, chart ``|eps P| >= 1``) or with a non-finite error estimate is
  rejected (step halved, counted); a NaN is never accepted.

No first-class functions (numba would refuse to cache the callers): the system a step works
on is the tuple ``sys`` of :func:`system`, one type for all three kinds, and the
engine-specific parts sit behind one runtime dispatch on its ``kind``:

* ``KIND_ORDINARY``: the shared-step system of :func:`._kernels.eval_rhs` (original or
  transformed plane), Newton matrices dense (``LINEAR_DENSE``, the full Jacobian assembled by
  :func:`assemble_dense_jacobian`) or block-diagonal (``LINEAR_BLOCK``, inexact Newton);
* ``KIND_CHART``: the mixed ordinary/chart system of :func:`._kernels.mixed_eval`, Newton
  matrices per block, dense or through the graph's Schur complement
  (:func:`factor`);
* ``KIND_AGENT``: one agent (4 unknowns) of the multirate engine, its neighbours' input
  interpolated on a window (:func:`._kernels.agent_eval`), Newton matrices its 4x4 block.

:func:`evaluate` writes the per-agent terms into one of three tables (``SLOT_CURRENT``,
``SLOT_END``: the trial end state, kept and copied to the current table on acceptance,
``SLOT_SCRATCH``).  The step's own state (``h_abs``, ``h_abs_old``, ``radau_err_old``,
``t_old``, ``newton_tol``; the flags ``current_jac``, ``lu_valid``, ``sol_valid``; the counters
``nfev``, ``njev``, ``nlu``, ``n_newton_fail``, ``n_rej_barrier``, ``n_rej_error``) is the
leading slots of both the run table and the per-agent table (:mod:`.compiled.slots`), so
``st``/``ist`` is a run's table or one agent's row.  Scratch lives in one tuple
(:func:`workspace`).  Inside the step every array is *borrowed* (:func:`borrow`: the
caller's data without its reference count): numba increments and decrements the count of
every array a call passes, unpacks or slices, atomically, and on a 4-unknown agent those
atomics were over half the step's time.

Two rules keep the multirate engine's behaviour (``KIND_AGENT`` only): a trial end state's
evaluation is counted when made (the shared-step engines count it on acceptance, as
scipy's ``f_new``), and its step history is the accepted step (``h_abs_old``: the step
taken; a step cut short to land on the window's end keeps the proposal it had).  The
shared-step engines keep scipy's rule (``h_abs_old``: the step proposed).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit
from numba.core import cgutils, types
from numba.extending import intrinsic

from mobius_formation.config.settings import SMALL_CORRECTION
from mobius_formation.model.compiled.model import (
    TM_A,
    TM_BB,
    TM_C,
    TM_OMEGA,
    TM_W,
    chart_p_resolution,
)
from mobius_formation.model.compiled.params import P_PLANE
from mobius_formation.sim.engines import _kernels as systems
from mobius_formation.sim.engines._kernels import LINEAR_DENSE, LINEAR_SCHUR
from mobius_formation.sim.engines.compiled.linalg import (
    lu4,
    lu_band,
    lu_dense,
    solve4,
    solve_band,
    solve_dense,
)
from mobius_formation.sim.engines.compiled.slots import (
    I_CURRENT_JAC,
    I_LU_VALID,
    I_N_NEWTON_FAIL,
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

__all__ = [
    "KIND_ORDINARY",
    "KIND_CHART",
    "KIND_AGENT",
    "SLOT_CURRENT",
    "SLOT_END",
    "SLOT_SCRATCH",
    "system",
    "workspace",
    "evaluate",
    "radau_start",
    "radau_resume",
    "radau_step",
    "dense_output",
    "assemble_dense_jacobian",
]

KIND_ORDINARY, KIND_CHART, KIND_AGENT = 0, 1, 2
SLOT_CURRENT, SLOT_END, SLOT_SCRATCH = 0, 1, 2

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


def _borrow_value(context, builder, ty, val):
    if isinstance(ty, types.Array):
        a = context.make_array(ty)(context, builder, value=val)
        a.meminfo = cgutils.get_null_value(a.meminfo.type)
        return a._getvalue()
    if isinstance(ty, types.BaseTuple):
        items = [
            _borrow_value(context, builder, t, builder.extract_value(val, i))
            for i, t in enumerate(ty)
        ]
        return context.make_tuple(builder, ty, items)
    return val


@intrinsic
def borrow(typingctx, x):
    """``x`` (an array or a tuple of arrays, nested) without its memory-manager handle: the
    same data, shape and strides, not reference-counted (no atomic increments and decrements
    when it is passed, unpacked or sliced).  The caller must keep the original alive while
    the borrowed value is used (an argument of the calling function is)."""

    def codegen(context, builder, sig, args):
        return _borrow_value(context, builder, sig.args[0], args[0])

    return x(x), codegen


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
def resolution_scale(pb, tm, scale, newton_tol):
    """Chart agents (chart and agent kinds): add ``sigma_P / (SMALL_CORRECTION newton_tol)``
    to the scale of each chart agent's ``P`` (:func:`.model.compiled.model.chart_p_resolution`
    of the terms ``tm``), so that an error at the rounding floor of ``P`` counts as a small
    fraction of the tolerance instead of a tolerance no arithmetic can meet.  Returns whether
    a floor was added."""
    if pb.kind == KIND_ORDINARY:
        return False
    added = False
    for k in range(pb.mode.shape[0]):
        if pb.mode[k]:
            sp = chart_p_resolution(
                pb.branch[k],
                tm[TM_OMEGA, k],
                tm[TM_W, k],
                tm[TM_C, k],
                tm[TM_A, k],
                tm[TM_BB, k],
                pb.par,
            )
            if sp > 0.0 and math.isfinite(sp):
                scale[4 * k + 2] += sp / (SMALL_CORRECTION * newton_tol)
                added = True
    return added


@njit(cache=True, nogil=True, error_model="numpy")
def rms_norm(err, scale):
    """RMS norm of ``err / scale``."""
    acc = 0.0
    for q in range(err.shape[0]):
        acc += (err[q] / scale[q]) ** 2
    return math.sqrt(acc / err.shape[0])


@njit(cache=True, nogil=True, error_model="numpy")
def _apply_correction(dW, W, Z):
    """``W += dW`` and ``Z = T W`` (scipy's update of the transformed stage increments)."""
    m = W.shape[1]
    for i in range(3):
        for q in range(m):
            W[i, q] += dW[i, q]
    for i in range(3):
        for q in range(m):
            Z[i, q] = _T[i, 0] * W[0, q] + _T[i, 1] * W[1, q] + _T[i, 2] * W[2, q]


@njit(cache=True, nogil=True, error_model="numpy")
def collocation_update(fr, fc, scale, dW, W, Z, dW_norm_old, rate, k, tol, small):
    """One Newton update from the solved increments ``fr``, ``fc``: scipy's convergence-rate
    test and iteration limit; with ``small``, a finite correction below
    ``SMALL_CORRECTION tol`` is applied and has converged (RADAU5's rule, the chart kinds:
    at the rounding floor the rate test sees noise).  Returns ``(code, dW_norm, rate)``;
    ``code`` 1: converged, -1: diverging or not finite (stop), 0: go on."""
    m = fr.shape[0]
    acc = 0.0
    for q in range(m):
        dW[0, q] = fr[q]
        dW[1, q] = fc[q].real
        dW[2, q] = fc[q].imag
        s = scale[q]
        acc += (fr[q] / s) ** 2 + (fc[q].real / s) ** 2 + (fc[q].imag / s) ** 2
    dW_norm = math.sqrt(acc / (3 * m))
    if small and dW_norm <= SMALL_CORRECTION * tol:  # also false on NaN
        _apply_correction(dW, W, Z)
        return 1, dW_norm, rate
    if not math.isnan(dW_norm_old):
        rate = dW_norm / dW_norm_old
    if not math.isnan(rate) and (
        rate >= 1.0 or rate ** (_NEWTON_MAXITER - k) / (1.0 - rate) * dW_norm > tol
    ):
        return -1, dW_norm, rate
    if not math.isfinite(dW_norm):
        return -1, dW_norm, rate
    _apply_correction(dW, W, Z)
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


# ------------------------------------------------------------ linear algebra of the kinds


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
            systems.neighbour_coupling(jac, k, j, orig, par, cpl)
            o = 4 * j
            if orig:
                J[row, o] += cpl[0]
                J[row, o + 1] += cpl[1]
            J[row, o + 3] += cpl[3]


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
def _factor_blocks(h, B, lub, pivb, luc, pivcb):
    """4x4 LUs of ``MU_REAL/h I - B_k`` and ``MU_COMPLEX/h I - B_k`` per agent (``B[k, :16]``:
    its diagonal block, row-major)."""
    mr = _MU_REAL / h
    mc = _MU_COMPLEX / h
    for k in range(lub.shape[0]):
        for i in range(16):
            lub[k, i] = -B[k, i]
            luc[k, i] = -B[k, i]
        for i in (0, 5, 10, 15):
            lub[k, i] += mr
            luc[k, i] += mc
        lu4(lub[k], pivb[k])
        lu4(luc[k], pivcb[k])


@njit(cache=True, nogil=True, error_model="numpy")
def _factor_full(h, J, LUr, pivr, LUc, pivc):
    """LU of ``MU_REAL/h I - J`` and ``MU_COMPLEX/h I - J``, ``J`` dense."""
    mr = _MU_REAL / h
    mc = _MU_COMPLEX / h
    for i in range(J.shape[0]):
        for j in range(J.shape[1]):
            LUr[i, j] = -J[i, j]
            LUc[i, j] = -J[i, j]
        LUr[i, i] += mr
        LUc[i, i] += mc
    lu_dense(LUr, pivr)
    lu_dense(LUc, pivc)


@njit(cache=True, nogil=True, error_model="numpy")
def factor(sys, h):
    """Newton matrices ``MU_REAL/h I - J`` and ``MU_COMPLEX/h I - J`` of ``sys`` into its
    ``lu`` storage, factorised as ``problem.linear`` says: per 4x4 block (``LINEAR_BLOCK``;
    the first 16 columns of ``jac.blocks``), dense, or through the graph structure
    (``LINEAR_SCHUR``, :func:`_schur_factor`)."""
    pb, jac, lu = sys.problem, sys.jac, sys.lu
    if pb.linear == LINEAR_DENSE:
        _factor_full(h, jac.J, lu.LUr, lu.pivr, lu.LUc, lu.pivc)
    else:
        _factor_blocks(h, jac.blocks, lu.lub, lu.pivb, lu.luc, lu.pivcb)
        if pb.kind != KIND_ORDINARY and pb.linear == LINEAR_SCHUR:
            _schur_factor(
                jac.blocks, jac.J, lu.lub, lu.pivb, lu.LUr, lu.pivr, pb.indptr, pb.indices
            )
            _schur_factor(
                jac.blocks, jac.J, lu.luc, lu.pivcb, lu.LUc, lu.pivc, pb.indptr, pb.indices
            )


@njit(cache=True, nogil=True, error_model="numpy")
def _solve(linear, J, indptr, indices, LU, piv, lub, pivb, b):
    """Solve in place with the factors of :func:`factor` (the real ones ``LUr, pivr, lub,
    pivb`` of :class:`Factors` or the complex ones).  Arrays, not the groups: it runs twice
    per Newton iteration, and passing ``sys`` whole was measured 3-6% slower on the small
    systems (numba passes every field of a tuple argument)."""
    if linear == LINEAR_SCHUR:
        _schur_solve(LU, piv, lub, pivb, b, J, indptr, indices)
    elif linear == LINEAR_DENSE:
        solve_dense(LU, piv, b)
    else:
        for k in range(lub.shape[0]):
            solve4(lub[k], pivb[k], b, 4 * k)


# ------------------------------------------------------------------ the system and its scratch

#: What is integrated: ``kind`` (``KIND_...``), ``linear`` (Newton-matrix storage,
#: ``LINEAR_...`` of :mod:`._kernels`), ``deg`` (agent kind: its degree), the scenario
#: ``par, indptr, indices`` (:func:`..compiled.params.pack_params`, CSR neighbour lists) and
#: the chart ``mode, branch`` (N,) bool, float (the agent kind: its own, shape (1,)).
Problem = namedtuple(
    "Problem", ["kind", "linear", "deg", "par", "indptr", "indices", "mode", "branch"]
)
#: Per-agent term tables ``current``, ``end`` (the trial end state, copied to ``current`` on
#: acceptance), ``scratch``: the ordinary kind's ``aux`` (NAUX, N) (``end`` is ``current``:
#: scipy's loop evaluates the trial end state into the current table), the chart and agent
#: kinds' ``tm`` (NT, N).
Terms = namedtuple("Terms", ["current", "end", "scratch"])
#: Jacobian storage: ``blocks`` the per-agent data (the ordinary kind's ``jac`` (N, NJAC), the
#: others' 4x4 blocks ``jb`` (N, 16); the first 16 columns are the diagonal block,
#: row-major), ``J`` the full Jacobian (dense) or the Schur data
#: (:func:`._kernels.mixed_eval`).
Jacobian = namedtuple("Jacobian", ["blocks", "J"])
#: Factor storage of the Newton matrices (:func:`lu_storage`), kept between calls.
Factors = namedtuple("Factors", ["LUr", "pivr", "LUc", "pivc", "lub", "pivb", "luc", "pivcb"])
#: Agent kind's window: ``span`` (2,) start ``t0`` [s] and length ``H`` [s]; ``wtab`` (4, M)
#: nodes (fractions of ``H``), barycentric weights, neighbour input (real, imaginary part) at
#: the nodes; ``wk2`` (3, 20) scratch of :func:`..compiled.model.mixed_block`.
Window = namedtuple("Window", ["span", "wtab", "wk2"])
#: The system a step works on (:func:`system`).
System = namedtuple("System", ["problem", "terms", "jac", "lu", "window"])
#: Scratch of :func:`radau_step` (:func:`workspace`).
Workspace = namedtuple(
    "Workspace",
    ["yt", "ft", "fn", "yn", "err", "scale", "fr", "fc", "Z0", "Zt", "W", "F", "dW", "ZE"],
)


@njit(cache=True, nogil=True, error_model="numpy")
def system(kind, linear, deg, scenario, mode, branch, terms, jac, lu, window):
    """The one :class:`System` type the step works on (arrays a kind does not use: dummies of
    size 1), from plain tuples or the named groups.

    Parameters
    ----------
    kind, linear, deg : int
        ``KIND_...``, ``LINEAR_...``, the agent kind's degree (:class:`Problem`).
    scenario : tuple
        ``(par, indptr, indices)`` (:class:`..compiled.slots.Scenario`).
    mode, branch : ndarray
        Chart modes and branches (:class:`Problem`).
    terms : tuple
        ``(current, end, scratch)`` term tables (:class:`Terms`).
    jac : tuple
        ``(blocks, J)`` Jacobian storage (:class:`Jacobian`).
    lu : tuple
        Factor storage (:func:`lu_storage`), kept between calls: LU factors are reused while
        the step size is unchanged.
    window : tuple
        ``(span, wtab, wk2)``: the agent kind's window (:class:`Window`).
    """
    par, indptr, indices = scenario
    current, end, scratch = terms
    blocks, J = jac
    LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb = lu
    span, wtab, wk2 = window
    return System(
        Problem(
            np.int64(kind), np.int64(linear), np.int64(deg), par, indptr, indices, mode, branch
        ),
        Terms(current, end, scratch),
        Jacobian(blocks, J),
        Factors(LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb),
        Window(span, wtab, wk2),
    )


def lu_storage(rows: int, cols: int, blocks: int) -> Factors:
    """Factor storage of the Newton matrices ``MU_REAL/h I - J`` and ``MU_COMPLEX/h I - J``:
    ``(LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb)``: the full real and complex LUs with
    their pivots (dense ``rows x rows``, or for the Schur path its ``rows x cols`` band
    factors), then ``blocks`` real and complex 4x4 block LUs (size-1 dummies where a storage
    is not used)."""
    return Factors(
        np.zeros((rows, cols)),
        np.zeros(rows, dtype=np.int64),
        np.zeros((rows, cols), dtype=np.complex128),
        np.zeros(rows, dtype=np.int64),
        np.zeros((blocks, 16)),
        np.zeros((blocks, 4), dtype=np.int64),
        np.zeros((blocks, 16), dtype=np.complex128),
        np.zeros((blocks, 4), dtype=np.int64),
    )


@njit(cache=True, nogil=True, error_model="numpy")
def workspace(m):
    """Scratch of :func:`radau_step` for ``m`` unknowns (:class:`Workspace`)."""
    return Workspace(
        np.empty(m),
        np.empty(m),
        np.empty(m),
        np.empty(m),
        np.empty(m),
        np.empty(m),
        np.empty(m),
        np.empty(m, dtype=np.complex128),
        np.empty((3, m)),
        np.empty((3, m)),
        np.empty((3, m)),
        np.empty((3, m)),
        np.empty((3, m)),
        np.empty(m),
    )


@njit(cache=True, nogil=True, error_model="numpy")
def _evaluate(pb, jac, win, terms, t, y, f, want_jac):
    """The dispatch on ``pb.kind`` (:class:`Problem`), given the term table to fill.  Its
    callers pass only the groups it reads: numba copies every array a call passes."""
    if pb.kind == KIND_ORDINARY:
        ok = systems.eval_rhs(y, pb.par, pb.indptr, pb.indices, f, jac.blocks, want_jac, terms)
        if want_jac and pb.linear == LINEAR_DENSE:
            assemble_dense_jacobian(jac.blocks, pb.indptr, pb.indices, pb.par, jac.J)
        return ok
    if pb.kind == KIND_CHART:
        return systems.mixed_eval(
            y, pb.mode, pb.branch, pb.par, pb.indptr, pb.indices, f, terms, want_jac,
            pb.linear, jac.J, jac.blocks,
        )  # fmt: skip
    return systems.agent_eval(
        t, y, pb.mode[0], pb.branch[0], pb.par, pb.deg, win.span[0], win.span[1], win.wtab, f,
        terms, want_jac, jac.blocks[0], win.wk2,
    )  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def evaluate(sys, t, y, f, want_jac, slot):
    """Right-hand side ``f`` of ``sys`` (:func:`system`) at ``(t, y)`` (and, with
    ``want_jac``, its Jacobian in the storage of ``sys``), the per-agent terms into table
    ``slot``.  Returns ``True`` when ``y`` is strictly inside the domain."""
    tms = sys.terms
    tm = tms.current if slot == SLOT_CURRENT else (tms.end if slot == SLOT_END else tms.scratch)
    return _evaluate(sys.problem, sys.jac, sys.window, tm, t, y, f, want_jac)


@njit(cache=True, nogil=True, error_model="numpy")
def _accept_terms(kind, terms, terms_end):
    """The trial end state's terms become the current ones (chart and agent kinds; the
    ordinary kind evaluates the trial end into its current table)."""
    if kind == KIND_ORDINARY:
        return
    for i in range(terms.shape[0]):
        for k in range(terms.shape[1]):
            terms[i, k] = terms_end[i, k]


# ------------------------------------------------------------------------------ the step


@njit(cache=True, nogil=True, error_model="numpy")
def _collocation(sys, ws, t, y, h, tol, ist):
    """scipy's ``solve_collocation_system`` from the starting stages ``ws.Z0``; the stages
    into ``ws.Zt`` (terms into the scratch table).  Returns ``(converged, n_iter, rate)``
    (``rate`` NaN when undefined); a stage outside the domain stops it unconverged."""
    kind, linear, deg, par, indptr, indices, mode, branch = sys.problem
    jb, J = sys.jac
    span, wtab, wk2 = sys.window
    LUr, pivr, LUc, pivc, lub, pivb, luc, pivcb = sys.lu
    terms = sys.terms.scratch
    yt, fr, fc, Z0, Z, W, F, dW = ws.yt, ws.fr, ws.fc, ws.Z0, ws.Zt, ws.W, ws.F, ws.dW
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
            # the dispatch of :func:`_evaluate` written out: the stages are most of the
            # evaluations, and a call through it would copy its array arguments again
            if kind == KIND_ORDINARY:
                ok = systems.eval_rhs(yt, par, indptr, indices, F[i], jb, False, terms)
            elif kind == KIND_CHART:
                ok = systems.mixed_eval(
                    yt, mode, branch, par, indptr, indices, F[i], terms, False, linear, J, jb
                )
            else:
                ok = systems.agent_eval(
                    t + _C[i] * h, yt, mode[0], branch[0], par, deg, span[0], span[1], wtab,
                    F[i], terms, False, jb[0], wk2,
                )  # fmt: skip
            ist[I_NFEV] += 1
            if not ok:
                finite = False
                break
        if not finite:
            break
        collocation_residual(F, W, h, fr, fc)
        _solve(linear, J, indptr, indices, LUr, pivr, lub, pivb, fr)
        _solve(linear, J, indptr, indices, LUc, pivc, luc, pivcb, fc)
        code, dW_norm, rate = collocation_update(
            fr, fc, ws.scale, dW, W, Z, dW_norm_old, rate, k, tol, kind != KIND_ORDINARY
        )
        if code != 0:
            converged = code == 1
            break
        dW_norm_old = dW_norm
    return converged, k + 1, rate


@njit(cache=True, nogil=True, error_model="numpy")
def initial_step(sys, ws, t, t_end, y, f, rtol, atol, ist):
    """scipy's ``select_initial_step`` (order 3) towards ``t_end``, its probe state
    domain-checked (outside: the second-derivative estimate is NaN, the step falls back to
    the first-derivative one)."""
    yt, ft = ws.yt, ws.ft
    interval = t_end - t
    h0, d1 = initial_step_probe(y, f, rtol, atol, interval)
    for i in range(y.shape[0]):
        yt[i] = y[i] + h0 * f[i]
    ok1 = evaluate(sys, t + h0, yt, ft, False, SLOT_SCRATCH)
    ist[I_NFEV] += 1
    return initial_step_finish(y, f, ft, ok1, h0, d1, rtol, atol, interval)


@njit(cache=True, nogil=True, error_model="numpy")
def _newton_tol(rtol):
    """scipy's Newton tolerance ``max(10 eps / rtol, min(0.03, rtol^0.5))``."""
    return max(10.0 * _EPS / rtol, min(0.03, rtol**0.5))


@njit(cache=True, nogil=True, error_model="numpy")
def radau_start(sys, ws, t, t_end, y, f, rtol, atol, st, ist, new_h):
    """A fresh solver at ``(t, y)``: ``f`` and the Jacobian (terms into the current table),
    no LU, no collocation polynomial; with ``new_h`` scipy's initial step and no step
    history (else ``st`` keeps them).  Returns ``False`` if ``y`` is outside the domain."""
    ok = evaluate(sys, t, y, f, True, SLOT_CURRENT)
    ist[I_NFEV] += 1
    ist[I_NJEV] += 1
    if not ok:
        return False
    if new_h:
        st[S_H_ABS] = initial_step(sys, ws, t, t_end, y, f, rtol, atol, ist)
        st[S_H_ABS_OLD] = math.nan
        st[S_RADAU_ERR_OLD] = math.nan
    st[S_NEWTON_TOL] = _newton_tol(rtol)
    ist[I_CURRENT_JAC] = 1
    ist[I_LU_VALID] = 0
    ist[I_SOL_VALID] = 0
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def radau_resume(sys, t, y, f, rtol, st, ist):
    """Continue a solver at ``(t, y)`` whose right-hand side changed there (the multirate
    agent at a new window: the same state, a new neighbour input): ``f`` afresh (terms into
    the current table); the Jacobian in the storage of ``sys``, the step history in ``st``
    and the last step's collocation polynomial (``y_old``, ``Z``, ``st[S_T_OLD]``: Newton's
    starting point) are the caller's, kept from before.  The Jacobian counts as not current
    (a Newton failure re-evaluates it); no LU.  Returns ``False`` if ``y`` is outside the
    domain."""
    ok = evaluate(sys, t, y, f, False, SLOT_CURRENT)
    ist[I_NFEV] += 1
    if not ok:
        return False
    st[S_NEWTON_TOL] = _newton_tol(rtol)
    ist[I_CURRENT_JAC] = 0
    ist[I_LU_VALID] = 0
    ist[I_SOL_VALID] = 1
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def radau_step(sys, ws, t, t_end, y, f, y_old, Z, rtol, atol, st, ist):  # noqa: C901
    """One step of scipy's ``Radau._step_impl`` with the barrier rules, from ``t`` towards
    ``t_end``, attempted until accepted or failed (step below ``10 ulp(t)``).

    Parameters
    ----------
    sys, ws : tuple
        The system (:func:`system`) and scratch (:func:`workspace`).
    t, t_end : float
        Current time and the end of the interval [s] (the step is clipped to it).
    y, f : ndarray (m,)
        State at ``t`` and its derivative; on acceptance the new ones.
    y_old, Z : ndarray (m,), (3, m)
        On acceptance: the step's start state and stage increments (dense output,
        :func:`dense_output`; also Newton's next starting point).
    rtol, atol : float
        Tolerances (scipy's RMS norm, scale ``atol + rtol max(|y|, |y_new|)``).
    st, ist : ndarray
        Step state and counters (:data:`.compiled.slots.STEP_FLOAT_SLOTS`,
        :data:`.compiled.slots.STEP_INT_SLOTS`), a run's table or one agent's row.

    Returns
    -------
    (bool, float)
        Accepted and the new time, or ``(False, t)`` when the step size underflowed.
    """
    sys, ws, y, f, y_old, Z, st, ist = borrow((sys, ws, y, f, y_old, Z, st, ist))
    pb, jac, win, terms, lu = sys.problem, sys.jac, sys.window, sys.terms, sys.lu
    yt, ft, fn, yn, err, scale, Zt, ZE = ws.yt, ws.ft, ws.fn, ws.yn, ws.err, ws.scale, ws.Zt, ws.ZE
    LUr, pivr, lub, pivb = lu.LUr, lu.pivr, lu.lub, lu.pivb  # the error estimate's solves
    agent = pb.kind == KIND_AGENT
    m = y.shape[0]
    newton_tol = st[S_NEWTON_TOL]
    min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
    h_abs = st[S_H_ABS]
    h_abs_old = st[S_H_ABS_OLD]
    err_old = st[S_RADAU_ERR_OLD]
    if h_abs < min_step:
        h_abs = min_step
        h_abs_old = math.nan
        err_old = math.nan
    h_prop = h_abs
    current_jac = ist[I_CURRENT_JAC] != 0
    lu_ok = ist[I_LU_VALID] != 0
    rejected = False
    n_iter = 0
    rate = math.nan
    error_norm = 0.0
    safety = 0.0
    t_new = t
    while True:
        if h_abs < min_step:
            ist[I_CURRENT_JAC] = 1 if current_jac else 0
            ist[I_LU_VALID] = 0
            if agent:
                st[S_H_ABS] = h_abs
                st[S_H_ABS_OLD] = h_abs_old
                st[S_RADAU_ERR_OLD] = err_old
            return False, t
        h = h_abs
        t_new = t + h
        if t_new > t_end:
            t_new = t_end
        h = t_new - t
        h_abs = abs(h)
        # starting guess: the previous step's collocation polynomial
        newton_start(t, h, st[S_T_OLD], y_old, y, Z, ist[I_SOL_VALID] != 0, ws.Z0, yt)
        for q in range(m):
            scale[q] = atol + abs(y[q]) * rtol
        resolution_scale(pb, terms.current, scale, newton_tol)
        converged = False
        while not converged:
            if not lu_ok:
                factor(sys, h)
                ist[I_NLU] += 2
                lu_ok = True
            converged, n_iter, rate = _collocation(sys, ws, t, y, h, newton_tol, ist)
            if not converged:
                if current_jac:
                    break
                _evaluate(pb, jac, win, terms.scratch, t, y, ft, True)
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
            okn = _evaluate(pb, jac, win, terms.end, t_new, yn, fn, False)
            if agent:
                ist[I_NFEV] += 1
        if not (fin and okn):  # barrier: trial end state outside the domain
            ist[I_N_REJ_BARRIER] += 1
            h_abs *= 0.5
            lu_ok = False
            rejected = True
            continue
        error_rhs(Zt, h, f, ZE, err)
        _solve(pb.linear, jac.J, pb.indptr, pb.indices, LUr, pivr, lub, pivb, err)
        error_norm = scaled_rms(err, y, yn, rtol, atol, scale)
        if resolution_scale(pb, terms.current, scale, newton_tol):
            error_norm = rms_norm(err, scale)
        safety = 0.9 * (2 * _NEWTON_MAXITER + 1) / (2 * _NEWTON_MAXITER + n_iter)
        if rejected and error_norm > 1.0:
            for q in range(m):
                yt[q] = y[q] + err[q]
            ok2 = _evaluate(pb, jac, win, terms.scratch, t, yt, ft, False)
            ist[I_NFEV] += 1
            if ok2:
                for q in range(m):
                    err[q] = ft[q] + ZE[q]
                _solve(pb.linear, jac.J, pb.indptr, pb.indices, LUr, pivr, lub, pivb, err)
                error_norm = rms_norm(err, scale)
            else:
                error_norm = math.nan
        if not math.isfinite(error_norm):  # barrier: never accept on a NaN estimate
            h_abs *= 0.5
            lu_ok = False
            rejected = True
            continue
        if error_norm > 1.0:
            ist[I_N_REJ_ERROR] += 1
            fac = _predict_factor(h_abs, h_abs_old, error_norm, err_old)
            h_abs *= max(_MIN_FACTOR, safety * fac)
            lu_ok = False
            rejected = True
        else:
            break
    recompute_jac, fac, keep_lu = accepted_factor(
        n_iter, rate, h_abs, h_abs_old, error_norm, err_old, safety
    )
    lu_ok = lu_ok and keep_lu
    if not agent:
        ist[I_NFEV] += 1  # f_new (evaluated above, with the domain check)
    if recompute_jac:
        _evaluate(pb, jac, win, terms.end, t_new, yn, fn, True)
        ist[I_NJEV] += 1
        current_jac = True
    else:
        current_jac = False
    if agent:
        st[S_H_ABS_OLD] = h_abs
        st[S_RADAU_ERR_OLD] = error_norm
        h_next = h_abs * fac
        if t_new == t_end and h_abs < h_prop and not rejected and h_next < h_prop:
            # cut short only to land on the window's end: keep the proposal it had
            h_next = h_prop
            st[S_H_ABS_OLD] = math.nan
            st[S_RADAU_ERR_OLD] = math.nan
        st[S_H_ABS] = h_next
    else:
        st[S_H_ABS_OLD] = st[S_H_ABS]
        st[S_RADAU_ERR_OLD] = error_norm
        st[S_H_ABS] = h_abs * fac
    ist[I_CURRENT_JAC] = 1 if current_jac else 0
    ist[I_LU_VALID] = 1 if lu_ok else 0
    for q in range(m):
        y_old[q] = y[q]
        y[q] = yn[q]
        f[q] = fn[q]
    for i in range(3):
        for q in range(m):
            Z[i, q] = Zt[i, q]
    _accept_terms(pb.kind, terms.current, terms.end)
    st[S_T_OLD] = t
    ist[I_SOL_VALID] = 1
    return True, t_new


# ------------------------------------------------------- the compiled drivers' shared pieces


@njit(cache=True, nogil=True, error_model="numpy")
def next_step(sys, ws, t, t_end, y, f, y_old, Z, rtol, atol, st, ist, steps, max_steps, full):
    """The head of a shared-step driver's loop (radau-numba, chart-numba): one accepted
    :func:`radau_step` from ``t``, or why the loop ends.

    Parameters
    ----------
    sys, ws, t, t_end, y, f, y_old, Z, rtol, atol, st, ist
        As :func:`radau_step`.
    steps, max_steps : int
        Steps taken in this call of the driver, and its budget (0: none).
    full : bool
        The step record is full (status 5: the caller grows it and calls again).

    Returns
    -------
    go : bool
        A step was accepted (``st[S_T]`` set to its end); ``False``: the loop ends, with
        ``ist[I_STATUS]`` 1 (``t >= t_end``), 5 (``full``), 3 (the step failed) or unchanged
        (budget spent).
    t : float
        The time reached (the failed step's as :func:`radau_step` returns it).
    """
    if t >= t_end:
        ist[I_STATUS] = 1
        return False, t
    if max_steps > 0 and steps >= max_steps:
        return False, t
    if full:
        ist[I_STATUS] = 5
        return False, t
    accepted, t_new = radau_step(sys, ws, t, t_end, y, f, y_old, Z, rtol, atol, st, ist)
    if not accepted:
        ist[I_STATUS] = 3
        return False, t_new
    st[S_T] = t_new
    return True, t_new


@njit(cache=True, nogil=True, error_model="numpy")
def write_samples(t_samples, j, t_old, t, hp, y, y_old, Z, ys, o):
    """Dense output of the accepted step ``(t_old, t]`` (length ``hp = t - t_old``) at the
    samples ``t_samples[j:]`` it reaches, into ``ys[j, o:o + len(y)]`` (the step end's ``y``
    itself at a sample equal to ``t``).

    Parameters
    ----------
    t_samples : ndarray (S,)
        Output times, increasing.
    j : int
        The first sample not yet written.
    t_old, t, hp : float
        The step's start, end and length.
    y, y_old, Z : ndarray
        The step's end state, start state and collocation corrections (:func:`dense_output`).
    ys : ndarray (S, M)
        Sampled states.
    o : int
        First column of ``y`` in ``ys`` (0, or an agent's ``4 k``).

    Returns
    -------
    int
        The first sample not yet written after this step.
    """
    ns = t_samples.shape[0]
    while j < ns and t_samples[j] <= t:
        ts = t_samples[j]
        if ts == t:
            for q in range(y.shape[0]):
                ys[j, o + q] = y[q]
        else:
            dense_output((ts - t_old) / hp, y_old, Z, ys[j], o)
        j += 1
    return j
