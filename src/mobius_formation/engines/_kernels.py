"""The shared-step system in the original or transformed plane (numba, cached on disk):
right-hand side with the block Jacobian, physical controls, per-step diagnostics, and the
barrier-safe Rosenbrock integrator (RODAS4 / RODAS5P).

Everything here works in the *normalised frame* with the agent-major layout of
:mod:`mobius_formation.dynamics` (``[x, y, v, theta]`` or ``[Re rho, Im rho, s, gamma]`` per
agent); each formula is the one of :mod:`.compiled.model` and agrees with the numpy
reference (:func:`~mobius_formation.dynamics.rhs_original`,
:func:`~mobius_formation.dynamics.jac_original`, ...) to rounding.

Parameters of a scenario travel as one float64 vector ``par`` (:mod:`.compiled.params`); the
graph as CSR neighbour lists ``indptr, indices`` (unit weights, so
``(L c)_k = deg_k c_k - sum_{j in N(k)} c_j``); the run's state in ``st``/``ist``
(:mod:`.compiled.slots`).

Integrator
----------
RODAS4 (Hairer & Wanner) or RODAS5P (Steinebach 2023), stiffly accurate Rosenbrock methods in
the transformed form ``(I/(gamma h) - J) u_i = f(y + sum_j a_ij u_j) + sum_j (c_ij/h) u_j``.
The Newton matrix uses the exact *block-diagonal* part of the Jacobian (one 4x4 LU per
agent); the graph coupling ``d omega_k / d(x_j, y_j, theta_j)`` is added by block
Gauss-Seidel sweeps over the CSR lists (:func:`_coupled_solve`), so one step costs
``O(N + |E|)`` per stage.

Barrier safety: a trial stage or step whose state has some ``D_k <= 0``, ``|s~_k| >= delta_S``,
is at the pole, or is not finite, is rejected and the step is retried with a quarter of the
step size; such a state is never accepted.  Dense output is the cubic Hermite interpolant of
the accepted step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .compiled import model
from .compiled.linalg import lu4, solve4
from .compiled.params import (
    NPAR,
    P_ALPHA,
    P_CENTER_X,
    P_CENTER_Y,
    P_CONCENTRIC,
    P_DELTA_S,
    P_DELTA_T,
    P_K,
    P_ORBIT_RADIUS,
    P_PHI0,
    P_PLANE,
    P_SIGMA,
    PAR_FIELDS,
    pack_params,
)
from .compiled.slots import (
    I_LYAP_OK,
    I_MIN_CLR_AGENT,
    I_MIN_D_AGENT,
    I_N_OUT,
    I_N_REJ_BARRIER,
    I_N_REJ_ERROR,
    I_N_STEPS,
    I_NBUF,
    I_NFEV,
    I_NJEV,
    I_NLU,
    I_PEND_N,
    I_PEND_VALID,
    I_STATUS,
    I_STOP_AGENT,
    I_STRIDE,
    N_FLOAT_SLOTS,
    N_INT_SLOTS,
    S_ERR_OLD,
    S_H,
    S_MAX_SPR,
    S_MAX_V_INC,
    S_MIN_CLR,
    S_MIN_CLR_T,
    S_MIN_D,
    S_MIN_D_T,
    S_PEND_D,
    S_PEND_T,
    S_STOP_T,
    S_T,
    S_V0,
    S_V_FINAL,
    S_V_PREV,
    S_V_TOL,
    STATUS_NAMES,
)

__all__ = [
    "PAR_FIELDS",
    "NPAR",
    "pack_params",
    "eval_rhs",
    "controls_physical",
    "advance",
    "batch_run",
    "STATUS_NAMES",
    "NAUX",
]

_J = dict(cache=True, nogil=True, error_model="numpy")

# rows of the per-agent scratch array ``aux`` (NAUX, N) filled by :func:`eval_rhs`
(AUX_COS, AUX_SIN, AUX_D_RATIO, AUX_SPEED_RATIO, AUX_LC_RE, AUX_LC_IM, AUX_NU, AUX_OMEGA) = range(8)
NAUX = 8

# RODAS4 (Hairer & Wanner, Solving ODEs II, Sec. VI.4; coefficients of ``rodas.f``, METH=1)
# in the transformed form  (I/(gamma h) - J) u_i = f(y + sum_j a_ij u_j) + sum_j (c_ij/h) u_j,
# y1 = y + sum_j a_5j u_j + u_5 + u_6 (stiffly accurate), error estimate u_6.
_GAMMA = 0.25
_A21 = 0.1544000000000000e01
_A31 = 0.9466785280815826e00
_A32 = 0.2557011698983284e00
_A41 = 0.3314825187068521e01
_A42 = 0.2896124015972201e01
_A43 = 0.9986419139977817e00
_A51 = 0.1221224509226641e01
_A52 = 0.6019134481288629e01
_A53 = 0.1253708332932087e02
_A54 = -0.6878860361058950e00
_C21 = -0.5668800000000000e01
_C31 = -0.2430093356833875e01
_C32 = -0.2063599157091915e00
_C41 = -0.1073529058151375e00
_C42 = -0.9594562251023355e01
_C43 = -0.2047028614809616e02
_C51 = 0.7496443313967647e01
_C52 = -0.1024680431464352e02
_C53 = -0.3399990352819905e02
_C54 = 0.1170890893206160e02
_C61 = 0.8083246795921522e01
_C62 = -0.7981132988064893e01
_C63 = -0.3152159432874371e02
_C64 = 0.1631930543123136e02
_C65 = -0.6058818238834054e01


# RODAS5P (Steinebach, BIT 63:27, 2023), same transformed form; 8 stages, order 5(4),
# stiffly accurate, designed to limit order reduction on stiff (Prothero-Robinson) problems.
_R5_GAMMA = 0.21193756319429014
_R5_A = np.zeros((8, 8))
_R5_A[1, 0] = 3.0
_R5_A[2, 0] = 2.849394379747939
_R5_A[2, 1] = 0.45842242204463923
_R5_A[3, 0] = -6.954028509809101
_R5_A[3, 1] = 2.489845061869568
_R5_A[3, 2] = -10.358996098473584
_R5_A[4, 0] = 2.8029986275628964
_R5_A[4, 1] = 0.5072464736228206
_R5_A[4, 2] = -0.3988312541770524
_R5_A[4, 3] = -0.04721187230404641
_R5_A[5, 0] = -7.502846399306121
_R5_A[5, 1] = 2.561846144803919
_R5_A[5, 2] = -11.627539656261098
_R5_A[5, 3] = -0.18268767659942256
_R5_A[5, 4] = 0.030198172008377946
_R5_A[6, :5] = _R5_A[5, :5]
_R5_A[6, 5] = 1.0
_R5_A[7, :5] = _R5_A[5, :5]
_R5_A[7, 5] = 1.0
_R5_A[7, 6] = 1.0
_R5_C = np.zeros((8, 8))
_R5_C[1, 0] = -14.155112264123755
_R5_C[2, 0] = -17.97296035885952
_R5_C[2, 1] = -2.859693295451294
_R5_C[3, 0] = 147.12150275711716
_R5_C[3, 1] = -1.41221402718213
_R5_C[3, 2] = 71.68940251302358
_R5_C[4, 0] = 165.43517024871676
_R5_C[4, 1] = -0.4592823456491126
_R5_C[4, 2] = 42.90938336958603
_R5_C[4, 3] = -5.961986721573306
_R5_C[5, 0] = 24.854864614690072
_R5_C[5, 1] = -3.0009227002832186
_R5_C[5, 2] = 47.4931110020768
_R5_C[5, 3] = 5.5814197821558125
_R5_C[5, 4] = -0.6610691825249471
_R5_C[6, 0] = 30.91273214028599
_R5_C[6, 1] = -3.1208243349937974
_R5_C[6, 2] = 77.79954646070892
_R5_C[6, 3] = 34.28646028294783
_R5_C[6, 4] = -19.097331116725623
_R5_C[6, 5] = -28.087943162872662
_R5_C[7, 0] = 37.80277123390563
_R5_C[7, 1] = -3.2571969029072276
_R5_C[7, 2] = 112.26918849496327
_R5_C[7, 3] = 66.9347231244047
_R5_C[7, 4] = -40.06618937091002
_R5_C[7, 5] = -54.66780262877968
_R5_C[7, 6] = -9.48861652309627

_R4_A = np.zeros((6, 6))
_R4_A[1, 0] = _A21
_R4_A[2, :2] = (_A31, _A32)
_R4_A[3, :3] = (_A41, _A42, _A43)
_R4_A[4, :4] = (_A51, _A52, _A53, _A54)
_R4_A[5, :4] = (_A51, _A52, _A53, _A54)
_R4_A[5, 4] = 1.0
_R4_C = np.zeros((6, 6))
_R4_C[1, 0] = _C21
_R4_C[2, :2] = (_C31, _C32)
_R4_C[3, :3] = (_C41, _C42, _C43)
_R4_C[4, :4] = (_C51, _C52, _C53, _C54)
_R4_C[5, :5] = (_C61, _C62, _C63, _C64, _C65)

#: Available schemes: name -> (gamma, A, C, order of the error estimate's exponent).
SCHEMES = {"rodas4": (_GAMMA, _R4_A, _R4_C, 4.0), "rodas5p": (_R5_GAMMA, _R5_A, _R5_C, 5.0)}


def scheme_arrays(name: str):
    """``(gamma, A, C, p)`` of a scheme in :data:`SCHEMES` (``p``: exponent denominator)."""
    g, A, C, p = SCHEMES[name]
    return g, np.ascontiguousarray(A), np.ascontiguousarray(C), p


# ---------------------------------------------------------------------------- system
@njit(**_J)
def eval_rhs(y, par, indptr, indices, f, jac, want_jac, aux):
    """Right-hand side (and optionally the block-diagonal Jacobian) at ``y``.

    Parameters
    ----------
    y : ndarray (4N,)
        State, normalised frame, plane ``par[P_PLANE]``.
    par : ndarray (NPAR,)
    indptr, indices : int64 ndarrays
        CSR neighbour lists of the graph.
    f : ndarray (4N,)
        Output: time derivative [normalised units / s].
    jac : ndarray (N, model.NJAC)
        Output when ``want_jac`` (columns ``model.J_...``): the 4x4 diagonal block of agent
        ``k`` (row-major), coupling term ``d omega_k / d theta_k`` included; ``cos gamma_k,
        sin gamma_k, Re g_k, Im g_k``, from which the neighbour coupling
        ``d omega_k / d X_j = (K/sigma^2) d tau_k/d gamma_j d gamma_j / d X_j``
        (``d gamma_j / d X_j = (-Im g_j, -Re g_j, 0, 1)``) follows; the gradient of ``D_k``
        w.r.t. the agent's own state and ``D_k``.
    want_jac : bool
    aux : ndarray (NAUX, N)
        Scratch, on return (rows ``AUX_...``): ``cos gamma``, ``sin gamma``,
        ``D/delta_T^2``, ``|s~|/delta_S``, ``Re (L e^{i gamma})``, ``Im (L e^{i gamma})``,
        ``nu``, ``Omega``.

    Returns
    -------
    bool
        ``True`` when every agent is strictly inside the barrier's domain (``D_k > 0``,
        ``|s~_k| < delta_S``, finite, away from the pole).  ``f`` is computed regardless.
    """
    n = indptr.shape[0] - 1
    transformed = par[P_PLANE] != 0.0
    conc = par[P_CONCENTRIC] != 0.0
    al = par[P_ALPHA]
    sig = par[P_SIGMA]
    dT2 = par[P_DELTA_T] * par[P_DELTA_T]
    dS = par[P_DELTA_S]
    ok = True
    # pass 1: transformed headings
    for k in range(n):
        gam = y[4 * k + 3]
        if not transformed and not conc:
            gam = gam + model.heading_phase(y[4 * k], y[4 * k + 1], par)
        aux[AUX_COS, k] = math.cos(gam)
        aux[AUX_SIN, k] = math.sin(gam)
    # pass 2: neighbour sums S_k over the CSR lists (kept in the (L c) rows until pass 3)
    for k in range(n):
        sr = 0.0
        si = 0.0
        for p in range(indptr[k], indptr[k + 1]):
            j = indices[p]
            sr += aux[AUX_COS, j]
            si += aux[AUX_SIN, j]
        aux[AUX_LC_RE, k] = sr
        aux[AUX_LC_IM, k] = si
    # pass 3: controls, derivatives, Jacobian blocks
    for k in range(n):
        cr = aux[AUX_COS, k]
        ci = aux[AUX_SIN, k]
        deg = indptr[k + 1] - indptr[k]
        lcr, lci, tau, dtau = model.graph_terms(cr, ci, deg, aux[AUX_LC_RE, k], aux[AUX_LC_IM, k])
        aux[AUX_LC_RE, k] = lcr
        aux[AUX_LC_IM, k] = lci
        v = 0.0
        th = 0.0
        fpr = 1.0
        fpi = 0.0
        gr = 0.0
        gi = 0.0
        gpr = 0.0
        gpi = 0.0
        if transformed:
            rr = y[4 * k]
            ri = y[4 * k + 1]
            s = y[4 * k + 2]
            afp = 1.0
        else:
            x0 = y[4 * k]
            x1 = y[4 * k + 1]
            v = y[4 * k + 2]
            th = y[4 * k + 3]
            if conc:
                rr = x0
                ri = x1
            else:
                rr, ri, fpr, fpi, gr, gi, gpr, gpi = model.mobius_map(x0, x1, al)
            afp = math.hypot(fpr, fpi)
            s = afp * v
        Er, Ei, D, m, B = model.barrier_terms(rr, ri, cr, ci, sig, dT2)
        se, Q, nu, Om = model.transformed_law(B, s, tau, par)
        aux[AUX_D_RATIO, k] = D / dT2
        aux[AUX_SPEED_RATIO, k] = abs(se) / dS
        aux[AUX_NU, k] = nu
        aux[AUX_OMEGA, k] = Om
        if not (D > 0.0 and Q > 0.0 and afp > 0.0 and math.isfinite(afp) and math.isfinite(B)):
            ok = False
        o = 4 * k
        cth = 1.0
        sth = 0.0
        gctr = 0.0
        gcti = 0.0
        w = 1.0
        if transformed:
            f[o] = s * cr
            f[o + 1] = s * ci
            f[o + 2] = nu
            f[o + 3] = Om
        else:
            cth = math.cos(th)
            sth = math.sin(th)
            u, om, gctr, gcti, w = model.original_lift(nu, Om, v, cth, sth, afp, gr, gi)
            f[o] = v * cth
            f[o + 1] = v * sth
            f[o + 2] = u
            f[o + 3] = om
        if want_jac:
            pt = model.transformed_partials(rr, ri, cr, ci, Er, Ei, D, m, B, se, Q, dtau, par)
            jr = jac[k]
            jr[model.J_COS] = cr
            jr[model.J_SIN] = ci
            jr[model.J_D] = D
            if transformed:
                jr[model.J_G_RE] = 0.0
                jr[model.J_G_IM] = 0.0
                jr[model.J_GRAD_D] = pt[0]
                jr[model.J_GRAD_D + 1] = pt[1]
                jr[model.J_GRAD_D + 2] = 0.0
                jr[model.J_GRAD_D + 3] = pt[2]
                model.transformed_block(
                    jr, s, cr, ci, pt[3], pt[4], pt[5], pt[6], pt[7], pt[8], pt[9]
                )
            else:
                jr[model.J_G_RE] = gr
                jr[model.J_G_IM] = gi
                mob = (fpr, fpi, gr, gi, gpr, gpi, afp)
                model.original_block(jr, v, cth, sth, nu, w, gctr, gcti, mob, pt)
    for i in range(4 * n):
        if not math.isfinite(f[i]):
            ok = False
    return ok


@njit(**_J)
def controls_physical(
    x, y, v, theta, par, indptr, indices, out_u, out_omega, ybuf, fbuf, jbuf, aux
):
    """Theorem 4 controls in physical units, allocation-free.

    Parameters
    ----------
    x, y : ndarray (N,)
        Positions [m], physical frame.
    v : ndarray (N,)
        Speeds [m/s].
    theta : ndarray (N,)
        Headings [rad], physical frame.
    par, indptr, indices
        As for :func:`eval_rhs` (``par[P_PLANE]`` must be 0: original plane).
    out_u, out_omega : ndarray (N,)
        Outputs: acceleration [m/s^2] and turn rate [rad/s].
    ybuf, fbuf : ndarray (4N,); jbuf : ndarray (1, NJAC); aux : ndarray (NAUX, N)
        Preallocated scratch.

    Returns
    -------
    bool
        Whether the state is inside the barrier's domain (outputs are computed either way).
    """
    n = x.shape[0]
    rd = par[P_ORBIT_RADIUS]
    c0 = math.cos(par[P_PHI0])
    s0 = math.sin(par[P_PHI0])
    for k in range(n):
        px = (x[k] - par[P_CENTER_X]) / rd
        py = (y[k] - par[P_CENTER_Y]) / rd
        ybuf[4 * k] = c0 * px + s0 * py
        ybuf[4 * k + 1] = -s0 * px + c0 * py
        ybuf[4 * k + 2] = v[k] / rd
        ybuf[4 * k + 3] = theta[k] - par[P_PHI0]
    ok = eval_rhs(ybuf, par, indptr, indices, fbuf, jbuf, False, aux)
    for k in range(n):
        out_u[k] = fbuf[4 * k + 2] * rd
        out_omega[k] = fbuf[4 * k + 3]
    return ok


@njit(**_J)
def neighbour_coupling(jac, k, j, orig, par, out):
    """``d omega_k / d X_j`` (4,) of neighbour ``j`` from the Jacobian data ``jac``."""
    w = model.neighbour_weight(
        jac[k, model.J_COS], jac[k, model.J_SIN], jac[j, model.J_COS], jac[j, model.J_SIN], par
    )
    out[0] = -w * jac[j, model.J_G_IM] if orig else 0.0
    out[1] = -w * jac[j, model.J_G_RE] if orig else 0.0
    out[2] = 0.0
    out[3] = w


# ---------------------------------------------------------------------------- diagnostics
@njit(**_J)
def observe(y, par, indptr, aux, st, ist):
    """Update the per-step diagnostics at an accepted state (``aux`` from :func:`eval_rhs`
    at that state).  Returns ``min_k D_k / delta_T^2``."""
    n = indptr.shape[0] - 1
    t = st[S_T]
    transformed = par[P_PLANE] != 0.0
    dmin = 1e300
    kmin = 0
    S = 0.0
    H = 0.0
    U = 0.0
    spr = 0.0
    cmin = 1e300
    cagent = 0
    for k in range(n):
        d = aux[AUX_D_RATIO, k]
        if d < dmin:
            dmin = d
            kmin = k
        q = aux[AUX_SPEED_RATIO, k]
        if q > spr:
            spr = q
        dS_, dH, dU = model.lyapunov_agent_terms(
            math.log(d), q, aux[AUX_COS, k], aux[AUX_SIN, k], aux[AUX_LC_RE, k], aux[AUX_LC_IM, k]
        )
        S += dS_
        H += dH
        U += dU
        if transformed:
            clr = model.image_clearance(y[4 * k], y[4 * k + 1], par)
        else:
            clr = model.fence_clearance(y[4 * k], y[4 * k + 1], par)
        if clr < cmin:
            cmin = clr
            cagent = k
    V = model.lyapunov_V(S, H, U, n, par)
    if dmin < st[S_MIN_D]:
        st[S_MIN_D] = dmin
        st[S_MIN_D_T] = t
        ist[I_MIN_D_AGENT] = kmin
    if spr > st[S_MAX_SPR]:
        st[S_MAX_SPR] = spr
    if cmin < st[S_MIN_CLR]:
        st[S_MIN_CLR] = cmin
        st[S_MIN_CLR_T] = t
        ist[I_MIN_CLR_AGENT] = cagent
    if not math.isnan(st[S_V_PREV]):
        inc = V - st[S_V_PREV]
        if inc > st[S_MAX_V_INC]:
            st[S_MAX_V_INC] = inc
        if inc > st[S_V_TOL]:
            ist[I_LYAP_OK] = 0
        ist[I_N_STEPS] += 1
    st[S_V_PREV] = V
    st[S_V_FINAL] = V
    return dmin


@njit(**_J)
def start_observation(y, par, indptr, aux, rtol, st, ist, ys, buf_t, buf_d):
    """Fresh diagnostics at ``t = 0`` (``aux`` evaluated at ``y``): first observation, ``V``
    tolerance, first record and sample."""
    st[S_T] = 0.0
    st[S_MIN_D] = 1e300
    st[S_MAX_SPR] = 0.0
    st[S_MIN_CLR] = 1e300
    st[S_V_PREV] = math.nan
    st[S_MAX_V_INC] = 0.0
    ist[I_LYAP_OK] = 1
    ist[I_STRIDE] = 1
    ist[I_STOP_AGENT] = -1
    st[S_STOP_T] = math.nan
    observe(y, par, indptr, aux, st, ist)
    st[S_V0] = st[S_V_PREV]
    st[S_V_TOL] = model.v_tolerance(st[S_V0], rtol)
    record_step(0.0, st[S_MIN_D], st, ist, buf_t, buf_d)
    for i in range(y.shape[0]):
        ys[0, i] = y[i]
    ist[I_N_OUT] = 1


@njit(**_J)
def stop_below_floor(t, aux, st, ist):
    """Status ``barrier_resolution_lost`` at ``t``, naming the agent of smallest margin."""
    ist[I_STATUS] = 2
    st[S_STOP_T] = t
    kk = 0
    best = 1e300
    for k in range(aux.shape[1]):
        if aux[AUX_D_RATIO, k] < best:
            best = aux[AUX_D_RATIO, k]
            kk = k
    ist[I_STOP_AGENT] = kk


@njit(**_J)
def record_step(t, d, st, ist, buf_t, buf_d):
    """Append ``(t, min D ratio)`` to the step record, decimating by pairs (keeping the
    closer approach of each pair) when the buffers are full."""
    cap = buf_t.shape[0]
    if cap == 0:
        return
    # aggregate ``stride`` consecutive steps into one record (the one with the smallest D)
    if ist[I_PEND_VALID] == 0 or d < st[S_PEND_D]:
        st[S_PEND_T] = t
        st[S_PEND_D] = d
        ist[I_PEND_VALID] = 1
    ist[I_PEND_N] += 1
    if ist[I_PEND_N] < ist[I_STRIDE]:
        return
    nb = ist[I_NBUF]
    if nb == cap:
        half = cap // 2
        for i in range(half):
            a = 2 * i
            b = 2 * i + 1
            if buf_d[b] < buf_d[a]:
                a = b
            buf_t[i] = buf_t[a]
            buf_d[i] = buf_d[a]
        nb = half
        ist[I_STRIDE] *= 2
    buf_t[nb] = st[S_PEND_T]
    buf_d[nb] = st[S_PEND_D]
    ist[I_NBUF] = nb + 1
    ist[I_PEND_N] = 0
    ist[I_PEND_VALID] = 0


@njit(**_J)
def flush_record(st, ist, buf_t, buf_d):
    """Write a pending (partially aggregated) record, e.g. the last step of a run."""
    if ist[I_PEND_VALID] == 0 or buf_t.shape[0] == 0:
        return
    nb = ist[I_NBUF]
    if nb == buf_t.shape[0]:
        nb -= 1
        if buf_d[nb] < st[S_PEND_D]:
            ist[I_PEND_VALID] = 0
            return
    buf_t[nb] = st[S_PEND_T]
    buf_d[nb] = st[S_PEND_D]
    ist[I_NBUF] = nb + 1
    ist[I_PEND_N] = 0
    ist[I_PEND_VALID] = 0


# ---------------------------------------------------------------------------- integrator
@njit(**_J)
def _start(y, f, jac, aux, par, indptr, indices, t_end, rtol, atol, st, ist, ys, buf_t, buf_d):
    """Initialise the integrator at ``t = 0``: evaluate ``f``, ``J``, the first observation
    and an initial step size.  Returns ``False`` if ``y`` is outside the domain."""
    ok = eval_rhs(y, par, indptr, indices, f, jac, True, aux)
    ist[I_NFEV] += 1
    ist[I_NJEV] += 1
    st[S_ERR_OLD] = 1.0
    if not ok:
        st[S_T] = 0.0
        st[S_MIN_D] = 1e300
        ist[I_STATUS] = 4
        return False
    start_observation(y, par, indptr, aux, rtol, st, ist, ys, buf_t, buf_d)
    # initial step (Hairer & Wanner's heuristic, order 3)
    d0 = 0.0
    d1 = 0.0
    m = y.shape[0]
    for i in range(m):
        sc = atol + rtol * abs(y[i])
        d0 += (y[i] / sc) ** 2
        d1 += (f[i] / sc) ** 2
    d0 = math.sqrt(d0 / m)
    d1 = math.sqrt(d1 / m)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    st[S_H] = min(h0, t_end)
    return True


@njit(**_J)
def _coupled_solve(lu, piv, jac, indptr, indices, b, u, y, rtol, atol, kcoup, orig, tol, maxit):
    """Solve ``(I/(gamma h) - J) u = b`` for the *full* Jacobian ``J``.

    ``lu`` holds the LU factors of the diagonal blocks ``I/(gamma h) - J_kk``; the neighbour
    coupling (row ``omega_k``, ``-(K/sigma^2) cos(gamma_j - gamma_k) d gamma_j``) is applied
    matrix-free in block Gauss-Seidel sweeps over the CSR lists until the scaled update is
    below ``tol`` (RMS, scale ``atol + rtol |y|``).  Returns the number of sweeps, or -1 if
    ``maxit`` sweeps did not converge.  Cost ``O(N + |E|)`` per sweep.
    """
    n = indptr.shape[0] - 1
    for i in range(4 * n):
        u[i] = b[i]
    for k in range(n):
        solve4(lu[k], piv[k], u, 4 * k)
    if kcoup == 0.0 or indices.shape[0] == 0:
        return 0
    tmp = np.empty(4)
    for it in range(maxit):
        acc = 0.0
        for k in range(n):
            sr = 0.0
            si = 0.0
            for p in range(indptr[k], indptr[k + 1]):
                j = indices[p]
                if orig:
                    gi = jac[j, model.J_G_IM]
                    dg = -gi * u[4 * j] - jac[j, model.J_G_RE] * u[4 * j + 1] + u[4 * j + 3]
                else:
                    dg = u[4 * j + 3]
                sr += jac[j, model.J_COS] * dg
                si += jac[j, model.J_SIN] * dg
            o = 4 * k
            tmp[0] = b[o]
            tmp[1] = b[o + 1]
            tmp[2] = b[o + 2]
            tmp[3] = b[o + 3] + kcoup * (jac[k, model.J_COS] * sr + jac[k, model.J_SIN] * si)
            solve4(lu[k], piv[k], tmp, 0)
            for r in range(4):
                d = (tmp[r] - u[o + r]) / (atol + rtol * abs(y[o + r]))
                acc += d * d
                u[o + r] = tmp[r]
        if math.sqrt(acc / (4 * n)) <= tol:
            return it + 1
    return -1


@njit(**_J)
def advance(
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
    h_max,
    margin_control,
    tab_g,
    tab_a,
    tab_c,
    tab_p,
):  # noqa: C901
    """Integrate from ``st[t]`` towards ``t_samples[-1]``, for at most ``max_steps`` step
    attempts (``<= 0``: unlimited), filling dense output into ``ys``.

    Parameters
    ----------
    y, f : ndarray (4N,)
        State and its derivative at ``st[t]`` (updated in place).
    jac : ndarray (N, 20)
        Jacobian data at ``y`` (see :func:`eval_rhs`; updated in place).
    par, indptr, indices
        Scenario (see :func:`eval_rhs`).
    t_samples : ndarray (S,)
        Output times [s], increasing, ``t_samples[0] == 0``.
    ys : ndarray (S, 4N)
        Output: states at the sample times reached (``ist[n_out]`` rows).
    rtol, atol : float
        Local error tolerances (RMS norm with scale ``atol + rtol max(|y|, |y_new|)``).
    floor : float
        Stop with ``barrier_resolution_lost`` when ``min_k D_k/delta_T^2`` at an accepted
        step is below it.
    st, ist : ndarray
        Integrator state (see :data:`ST`, :data:`IST`); ``ist[n_out] == 0`` starts a run.
    buf_t, buf_d : ndarray (cap,)
        Step record (decimated when full).
    max_steps : int
    h_max : float
        Largest step [s].
    margin_control : bool
        Add the relative local error of every barrier margin ``D_k`` (scale
        ``rtol D_k + atol delta_T^2``) to the error norm.
    tab_g, tab_a, tab_c, tab_p
        Scheme (:func:`scheme_arrays`): ``gamma``, ``A`` and ``C`` (s x s) of the transformed
        Rosenbrock form, stiffly accurate with ``y1 = Y_s + k_s`` and error ``k_s``, and the
        controller's exponent denominator.

    Returns
    -------
    int
        Status code (:data:`STATUS_NAMES`); 0 means "budget exhausted, call again".
    """
    n = indptr.shape[0] - 1
    m = 4 * n
    t_end = t_samples[-1]
    ns = t_samples.shape[0]
    aux = np.empty((NAUX, n))
    if ist[I_N_OUT] == 0:
        if not _start(
            y, f, jac, aux, par, indptr, indices, t_end, rtol, atol, st, ist, ys, buf_t, buf_d
        ):
            return ist[I_STATUS]
        while ist[I_N_OUT] < ns and t_samples[ist[I_N_OUT]] <= 0.0:
            ist[I_N_OUT] += 1
        ist[I_STATUS] = 0
    if ist[I_STATUS] != 0:
        return ist[I_STATUS]
    orig = par[P_PLANE] == 0.0
    kcoup = -par[P_K] / (par[P_SIGMA] * par[P_SIGMA])
    lin_tol = 1e-3
    dT2 = par[P_DELTA_T] * par[P_DELTA_T]
    ns_stage = tab_a.shape[0]
    kst = np.empty((ns_stage, m))
    yt = np.empty(m)
    rhs = np.empty(m)
    yn = np.empty(m)
    fn = np.empty(m)
    jn = np.empty((n, model.NJAC))
    lu = np.empty((n, 16))
    piv = np.empty((n, 4), dtype=np.int64)
    attempts = 0
    t = st[S_T]
    h = st[S_H]
    while True:
        if t >= t_end:
            ist[I_STATUS] = 1
            break
        if max_steps > 0 and attempts >= max_steps:
            break
        attempts += 1
        h = min(h, h_max)
        if t + h > t_end or t + 1.01 * h >= t_end:
            h = t_end - t
        hmin = 10.0 * (np.nextafter(t, np.inf) - t)
        if h < hmin:
            ist[I_STATUS] = 3
            break
        fac = 1.0 / (tab_g * h)
        # diagonal blocks of W = I/(gamma h) - J
        for k in range(n):
            for i in range(16):
                lu[k, i] = -jac[k, i]
            lu[k, 0] += fac
            lu[k, 5] += fac
            lu[k, 10] += fac
            lu[k, 15] += fac
            lu4(lu[k], piv[k])
        ist[I_NLU] += 1
        ih = 1.0 / h
        okst = True
        for i in range(ns_stage):
            if i == 0:
                for q in range(m):
                    rhs[q] = f[q]
            else:
                for q in range(m):
                    acc = y[q]
                    for j in range(i):
                        acc += tab_a[i, j] * kst[j, q]
                    yt[q] = acc
                okst = eval_rhs(yt, par, indptr, indices, rhs, jn, False, aux)
                ist[I_NFEV] += 1
                if not okst:
                    break
                for q in range(m):
                    acc = 0.0
                    for j in range(i):
                        acc += tab_c[i, j] * kst[j, q]
                    rhs[q] += ih * acc
            if (
                _coupled_solve(
                    lu,
                    piv,
                    jac,
                    indptr,
                    indices,
                    rhs,
                    kst[i],
                    y,
                    rtol,
                    atol,
                    kcoup,
                    orig,
                    lin_tol,
                    50,
                )
                < 0
            ):
                okst = False
                break
        if not okst:
            ist[I_N_REJ_BARRIER] += 1
            h *= 0.25
            continue
        u6 = kst[ns_stage - 1]
        # solution, error estimate
        err = 0.0
        finite = True
        for i in range(m):
            yi = yt[i] + u6[i]
            yn[i] = yi
            sc = atol + rtol * max(abs(y[i]), abs(yi))
            err += (u6[i] / sc) ** 2
            if not math.isfinite(yi):
                finite = False
        if margin_control:
            # local error of the barrier margin D_k (to first order grad D_k . u_6), relative:
            # near the barrier this is the quantity whose error the dynamics amplifies.
            for k in range(n):
                o = 4 * k
                eD = (
                    jac[k, model.J_GRAD_D] * u6[o]
                    + jac[k, model.J_GRAD_D + 1] * u6[o + 1]
                    + jac[k, model.J_GRAD_D + 2] * u6[o + 2]
                    + jac[k, model.J_GRAD_D + 3] * u6[o + 3]
                )
                err += (eD / (rtol * jac[k, model.J_D] + atol * dT2)) ** 2
            err = math.sqrt(err / (m + n))
        else:
            err = math.sqrt(err / m)
        if not (finite and math.isfinite(err)):
            ist[I_N_REJ_BARRIER] += 1
            h *= 0.25
            continue
        if err > 1.0:
            ist[I_N_REJ_ERROR] += 1
            h *= max(0.2, 0.9 * err ** (-1.0 / tab_p))
            continue
        okn = eval_rhs(yn, par, indptr, indices, fn, jn, True, aux)
        ist[I_NFEV] += 1
        ist[I_NJEV] += 1
        if not okn:
            ist[I_N_REJ_BARRIER] += 1
            h *= 0.25
            continue
        # accepted: dense output on (t, t + h]
        t_new = t + h
        if t_end - t_new <= 1e-13 * max(1.0, t_end):
            t_new = t_end
        j = ist[I_N_OUT]
        while j < ns and t_samples[j] <= t_new:
            ts = t_samples[j]
            if ts == t_new:
                for i in range(m):
                    ys[j, i] = yn[i]
            else:
                th = (ts - t) / h
                h00 = (1.0 + 2.0 * th) * (1.0 - th) ** 2
                h10 = th * (1.0 - th) ** 2
                h01 = th * th * (3.0 - 2.0 * th)
                h11 = th * th * (th - 1.0)
                for i in range(m):
                    ys[j, i] = h00 * y[i] + h10 * h * f[i] + h01 * yn[i] + h11 * h * fn[i]
            j += 1
        ist[I_N_OUT] = j
        for i in range(m):
            y[i] = yn[i]
            f[i] = fn[i]
        for k in range(n):
            for i in range(20):
                jac[k, i] = jn[k, i]
        t = t_new
        st[S_T] = t
        dmin = observe(y, par, indptr, aux, st, ist)
        record_step(t, dmin, st, ist, buf_t, buf_d)
        # step-size controller (Gustafsson's predictive PI, local error ~ h^4)
        e = max(err, 1e-10)
        fac = 0.9 * e ** (-0.7 / tab_p) * st[S_ERR_OLD] ** (0.4 / tab_p)
        fac = min(6.0, max(0.2, fac))
        st[S_ERR_OLD] = e
        h *= fac
        if dmin < floor:
            stop_below_floor(t, aux, st, ist)
            break
    st[S_T] = t
    st[S_H] = h
    if ist[I_STATUS] != 0:
        flush_record(st, ist, buf_t, buf_d)
    return ist[I_STATUS]


# ---------------------------------------------------------------------------- batches
#: Columns of the per-scenario summary matrix returned by :func:`batch_run`.
BATCH_COLS = (
    "status",
    "t_reached",
    "min_D_ratio",
    "min_D_time",
    "min_D_agent",
    "max_speed_error_ratio",
    "min_fence_clearance_m",
    "min_fence_clearance_time",
    "min_fence_clearance_agent",
    "V_initial",
    "V_final",
    "max_V_increase",
    "lyapunov_nonincreasing",
    "n_steps",
    "n_rejected_barrier",
    "n_rejected_error",
    "nfev",
    "stop_time",
    "stop_agent",
)


@njit(**_J)
def write_summary(row, code, st, ist):
    """One row of the batch summary (:data:`BATCH_COLS`) from a run's ``(st, ist)``."""
    row[0] = code
    row[1] = st[S_T]
    row[2] = st[S_MIN_D]
    row[3] = st[S_MIN_D_T]
    row[4] = ist[I_MIN_D_AGENT]
    row[5] = st[S_MAX_SPR]
    row[6] = st[S_MIN_CLR]
    row[7] = st[S_MIN_CLR_T]
    row[8] = ist[I_MIN_CLR_AGENT]
    row[9] = st[S_V0]
    row[10] = st[S_V_FINAL]
    row[11] = st[S_MAX_V_INC]
    row[12] = ist[I_LYAP_OK]
    row[13] = ist[I_N_STEPS]
    row[14] = ist[I_N_REJ_BARRIER]
    row[15] = ist[I_N_REJ_ERROR]
    row[16] = ist[I_NFEV]
    row[17] = st[S_STOP_T]
    row[18] = ist[I_STOP_AGENT]


@njit(cache=True, parallel=True, error_model="numpy")
def batch_run(
    pars,
    y0s,
    indptr,
    indices,
    t_samples,
    rtol,
    atol,
    floor,
    h_max,
    keep_traj,
    summary,
    y_final,
    traj,
    margin_control,
    tab_g,
    tab_a,
    tab_c,
    tab_p,
):
    """Run independent scenarios in parallel (``prange`` over scenarios).

    Parameters
    ----------
    pars : ndarray (B, NPAR)
    y0s : ndarray (B, 4N)
        Initial states (normalised frame, plane ``pars[:, 0]``).
    indptr, indices : int64 ndarrays
        The graph, shared by the batch.
    t_samples : ndarray (S,)
    rtol, atol, floor, h_max : float
    keep_traj : bool
        Write the dense output into ``traj`` (shape (B, S, 4N)); otherwise ``traj`` may be
        of shape (B, 1, 4N) and only the last sample is kept.
    summary : ndarray (B, len(BATCH_COLS))
        Output.
    y_final : ndarray (B, 4N)
        Output: state at the last time reached.
    traj : ndarray
        Output, see ``keep_traj``.
    """
    nb = pars.shape[0]
    m = y0s.shape[1]
    n = m // 4
    ns = t_samples.shape[0]
    for b in prange(nb):
        y = y0s[b].copy()
        f = np.empty(m)
        jac = np.empty((n, model.NJAC))
        st = np.zeros(N_FLOAT_SLOTS)
        ist = np.zeros(N_INT_SLOTS, dtype=np.int64)
        if keep_traj:
            ys = traj[b]
        else:
            ys = np.empty((ns, m))
        bt = np.empty(0)
        bd = np.empty(0)
        code = advance(
            y,
            f,
            jac,
            pars[b],
            indptr,
            indices,
            t_samples,
            ys,
            rtol,
            atol,
            floor,
            st,
            ist,
            bt,
            bd,
            0,
            h_max,
            margin_control,
            tab_g,
            tab_a,
            tab_c,
            tab_p,
        )
        write_summary(summary[b], code, st, ist)
        for i in range(m):
            y_final[b, i] = y[i]
