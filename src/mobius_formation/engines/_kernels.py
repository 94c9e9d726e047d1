"""Compiled kernels (numba, cached on disk): controller, right-hand side, block Jacobian and a
barrier-safe Rosenbrock-W integrator.

Everything here works in the *normalised frame* with the agent-major layout of
:mod:`mobius_formation.dynamics` (``[x, y, v, theta]`` or ``[Re rho, Im rho, s, gamma]`` per
agent) and must agree with the numpy reference (:func:`~mobius_formation.dynamics.rhs_original`,
:func:`~mobius_formation.dynamics.jac_original`, ...) to rounding.

Parameters of a scenario travel as one float64 vector ``par`` (see :data:`PAR_FIELDS` and
:func:`pack_params`); the graph as CSR neighbour lists ``indptr, indices`` (unit weights, so
``(L c)_k = deg_k c_k - sum_{j in N(k)} c_j``).

Integrator
----------
ROS34PW2 (Rang & Angermann, BIT 45, 2005): a 4-stage Rosenbrock-W method of order 3 with an
embedded order-2 solution, L-stable and stiffly accurate.  Being a *W*-method it keeps its
order with any approximation ``A`` of the Jacobian; here ``A`` is the exact *block-diagonal*
part of the Jacobian (one 4x4 block per agent: the stiff barrier terms, ``~ -1/D_k``, are all
in it, including ``d omega_k / d theta_k`` of the coupling), while the smooth graph coupling
``d omega_k / d(x_j, y_j, theta_j)`` is treated explicitly through the right-hand side.  One
step therefore costs ``O(N + |E|)``: four right-hand sides over the CSR lists, ``N`` 4x4 LU
factorisations and ``4 N`` 4x4 triangular solves.

Barrier safety: a trial stage or step whose state has some ``D_k <= 0``, ``|s~_k| >= delta_S``,
is at the pole, or is not finite, is rejected and the step is retried with a quarter of the
step size; such a state is never accepted.  Dense output is the cubic Hermite interpolant of
the accepted step (order 3, matching the method).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = [
    "PAR_FIELDS",
    "NPAR",
    "pack_params",
    "eval_rhs",
    "controls_physical",
    "advance",
    "new_state",
    "batch_run",
    "ST",
    "IST",
    "STATUS_NAMES",
]

#: Layout of the parameter vector ``par``.
PAR_FIELDS = (
    "plane",  # 0: 0 original, 1 transformed
    "concentric",  # 1: 1.0 when the map is the identity
    "alpha",  # 2
    "sigma",  # 3
    "delta_T",  # 4
    "s_d",  # 5
    "delta_S",  # 6
    "kappa1",  # 7
    "kappa2",  # 8
    "K",  # 9
    "r_d",  # 10 orbit radius [m]
    "lam",  # 11
    "mu",  # 12
    "geofence",  # 13: 1.0 when C' encloses C (clearance sign)
    "lambda_max",  # 14: largest Laplacian eigenvalue (for V_b)
    "phi0",  # 15: frame rotation [rad]
    "cdx",  # 16: orbit centre [m]
    "cdy",  # 17
)
NPAR = len(PAR_FIELDS)

#: Names of the float state slots ``st``.
ST = (
    "t",
    "h",
    "err_old",
    "min_D",
    "min_D_t",
    "max_spr",
    "min_clr",
    "min_clr_t",
    "V_prev",
    "V0",
    "max_V_inc",
    "V_tol",
    "stop_t",
    "pend_t",
    "pend_d",
    "V_final",
)
#: Names of the integer state slots ``ist``.
IST = (
    "status",
    "n_out",
    "n_steps",
    "n_rej_barrier",
    "nfev",
    "njev",
    "nlu",
    "min_D_agent",
    "min_clr_agent",
    "lyap_ok",
    "stop_agent",
    "nbuf",
    "stride",
    "pend_n",
    "n_rej_error",
    "pend_valid",
)
#: Integer status codes of ``ist[0]``.
STATUS_NAMES = {
    0: "running",
    1: "success",
    2: "barrier_resolution_lost",
    3: "step_failed",
    4: "initial_state_outside_domain",
}

# float state slots
(
    _T,
    _H,
    _EOLD,
    _MIND,
    _MINDT,
    _MAXSPR,
    _MINCLR,
    _MINCLRT,
    _VPREV,
    _V0,
    _MAXVINC,
    _VTOL,
    _STOPT,
    _PENDT,
    _PENDD,
    _VFIN,
) = range(16)
# int state slots
(
    _STATUS,
    _NOUT,
    _NSTEPS,
    _NREJB,
    _NFEV,
    _NJEV,
    _NLU,
    _MINDA,
    _MINCLRA,
    _LYAPOK,
    _STOPA,
    _NBUF,
    _STRIDE,
    _PENDN,
    _NREJE,
    _PENDV,
) = range(16)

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


_NAUX = 8  # rows of the per-agent scratch array ``aux``


def pack_params(law, plane: str) -> np.ndarray:
    """Pack a :class:`~mobius_formation.control.ControlLaw` into the vector ``par``.

    Parameters
    ----------
    law : ControlLaw
    plane : {"original", "transformed"}

    Returns
    -------
    ndarray, shape (NPAR,)
    """
    geom, g = law.geometry, law.gains
    par = np.zeros(NPAR)
    par[0] = 1.0 if plane == "transformed" else 0.0
    par[1] = 1.0 if geom.concentric else 0.0
    par[2] = 0.0 if geom.concentric else float(geom.alpha)
    par[3] = geom.sigma
    par[4] = geom.delta_T
    par[5], par[6], par[7], par[8], par[9] = g.s_d, g.delta_S, g.kappa1, g.kappa2, g.K
    par[10] = geom.orbit_radius
    par[11], par[12] = geom.lam, geom.mu
    par[13] = 1.0 if geom.nesting == "geofence" else 0.0
    par[14] = law.graph.lambda_max if g.K > 0 else 0.0
    par[15] = geom.phi0
    par[16], par[17] = geom.orbit_center.real, geom.orbit_center.imag
    return par


# ---------------------------------------------------------------------------- model
@njit(cache=True, nogil=True, error_model="numpy")
def eval_rhs(y, par, indptr, indices, f, jac, want_jac, aux):  # noqa: C901
    """Right-hand side (and optionally the block-diagonal Jacobian) at ``y``.

    Parameters
    ----------
    y : ndarray (4N,)
        State, normalised frame, plane ``par[0]``.
    par : ndarray (NPAR,)
    indptr, indices : int64 ndarrays
        CSR neighbour lists of the graph.
    f : ndarray (4N,)
        Output: time derivative [normalised units / s].
    jac : ndarray (N, 25)
        Output when ``want_jac``: columns 0-15 the 4x4 diagonal block of agent ``k``
        (row-major) of the Jacobian, coupling term ``d omega_k / d theta_k`` included;
        columns 16-19 ``cos gamma_k, sin gamma_k, Re g_k, Im g_k``, from which the neighbour
        coupling ``d omega_k / d X_j = -(K/sigma^2) cos(gamma_j - gamma_k) d gamma_j / d X_j``
        (``d gamma_j / d X_j = (-Im g_j, -Re g_j, 0, 1)``) is applied matrix-free; columns
        20-23 the gradient of ``D_k`` w.r.t. the agent's own state and column 24 ``D_k``.
    want_jac : bool
    aux : ndarray (8, N)
        Scratch, on return: rows ``cos gamma``, ``sin gamma``, ``D/delta_T^2``,
        ``|s~|/delta_S``, ``Re (L e^{i gamma})``, ``Im (L e^{i gamma})``, ``nu``, ``Omega``.

    Returns
    -------
    bool
        ``True`` when every agent is strictly inside the barrier's domain (``D_k > 0``,
        ``|s~_k| < delta_S``, finite, away from the pole).  ``f`` is computed regardless.
    """
    n = indptr.shape[0] - 1
    transformed = par[0] != 0.0
    conc = par[1] != 0.0
    al = par[2]
    sig = par[3]
    dT2 = par[4] * par[4]
    s_d = par[5]
    dS = par[6]
    k1 = par[7]
    k2 = par[8]
    K = par[9]
    ok = True
    # pass 1: transformed quantities per agent
    for k in range(n):
        if transformed:
            gam = y[4 * k + 3]
        else:
            if conc:
                gam = y[4 * k + 3]
            else:
                den = complex(1.0 + al * y[4 * k], al * y[4 * k + 1])
                fp = al * (1.0 - al * al) / (den * den)
                gam = y[4 * k + 3] + math.atan2(fp.imag, fp.real)
        aux[0, k] = math.cos(gam)
        aux[1, k] = math.sin(gam)
    # pass 2: L e^{i gamma} over the CSR lists
    for k in range(n):
        sr = 0.0
        si = 0.0
        for p in range(indptr[k], indptr[k + 1]):
            j = indices[p]
            sr += aux[0, j]
            si += aux[1, j]
        deg = indptr[k + 1] - indptr[k]
        aux[4, k] = deg * aux[0, k] - sr
        aux[5, k] = deg * aux[1, k] - si
    # pass 3: controls, derivatives, Jacobian blocks
    for k in range(n):
        cr = aux[0, k]
        ci = aux[1, k]
        lcr = aux[4, k]
        lci = aux[5, k]
        deg = indptr[k + 1] - indptr[k]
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
                fpr = 1.0
                fpi = 0.0
                rr = x0
                ri = x1
                gr = 0.0
                gi = 0.0
                gpr = 0.0
                gpi = 0.0
            else:
                den = complex(1.0 + al * x0, al * x1)
                fpc = al * (1.0 - al * al) / (den * den)
                rhoc = al * complex(x0 + al, x1) / den
                gc = 2.0 * al / den
                gpc = -2.0 * al * al / (den * den)
                fpr = fpc.real
                fpi = fpc.imag
                rr = rhoc.real
                ri = rhoc.imag
                gr = gc.real
                gi = gc.imag
                gpr = gpc.real
                gpi = gpc.imag
            afp = math.hypot(fpr, fpi)
            s = afp * v
        Er = rr - sig * ci
        Ei = ri + sig * cr
        D = dT2 - (Er * Er + Ei * Ei)
        m = rr * cr + ri * ci
        B = m / D
        se = s - s_d
        P = dS * dS - se * se
        tau = cr * lci - ci * lcr
        nu = -P * (k1 * B + k2 * se)
        Om = (s_d + k1 * B + (K / sig) * tau) / sig
        aux[2, k] = D / dT2
        aux[3, k] = abs(se) / dS
        aux[6, k] = nu
        aux[7, k] = Om
        if not (D > 0.0 and P > 0.0 and afp > 0.0 and math.isfinite(afp) and math.isfinite(B)):
            ok = False
        if transformed:
            f[4 * k] = s * cr
            f[4 * k + 1] = s * ci
            f[4 * k + 2] = nu
            f[4 * k + 3] = Om
        else:
            cth = math.cos(th)
            sth = math.sin(th)
            gctr = gr * cth - gi * sth
            gcti = gr * sth + gi * cth
            w = 1.0 / afp
            f[4 * k] = v * cth
            f[4 * k + 1] = v * sth
            f[4 * k + 2] = nu * w + v * v * gctr
            f[4 * k + 3] = Om + v * gcti
        if want_jac:
            # partials w.r.t. (Re rho, Im rho, s, gamma)
            dD0 = -2.0 * Er
            dD1 = -2.0 * Ei
            dD3 = 2.0 * sig * m
            mD2 = m / (D * D)
            dB0 = cr / D - mD2 * dD0
            dB1 = ci / D - mD2 * dD1
            dB3 = (-rr * ci + ri * cr) / D - mD2 * dD3
            dtau = deg - (cr * lcr + ci * lci)
            pk = -P * k1
            dnu0 = pk * dB0
            dnu1 = pk * dB1
            dnu2 = 2.0 * se * (k1 * B + k2 * se) - P * k2
            dnu3 = pk * dB3
            ks = k1 / sig
            dO0 = ks * dB0
            dO1 = ks * dB1
            dO3 = ks * dB3 + (K / (sig * sig)) * dtau
            jac[k, 16] = cr
            jac[k, 17] = ci
            jac[k, 24] = D
            if transformed:
                jac[k, 18] = 0.0
                jac[k, 19] = 0.0
                jac[k, 20] = dD0
                jac[k, 21] = dD1
                jac[k, 22] = 0.0
                jac[k, 23] = dD3
                jac[k, 0] = 0.0
                jac[k, 1] = 0.0
                jac[k, 2] = cr
                jac[k, 3] = -s * ci
                jac[k, 4] = 0.0
                jac[k, 5] = 0.0
                jac[k, 6] = ci
                jac[k, 7] = s * cr
                jac[k, 8] = dnu0
                jac[k, 9] = dnu1
                jac[k, 10] = dnu2
                jac[k, 11] = dnu3
                jac[k, 12] = dO0
                jac[k, 13] = dO1
                jac[k, 14] = 0.0
                jac[k, 15] = dO3
            else:
                # chain rule through J_Phi (rows rho_r, rho_i, s, gamma; cols x, y, v, theta)
                # J_Phi = [[fpr, -fpi, 0, 0], [fpi, fpr, 0, 0], [-s gr, s gi, afp, 0],
                #          [-gi, -gr, 0, 1]]
                nX0 = dnu0 * fpr + dnu1 * fpi - dnu2 * s * gr - dnu3 * gi
                nX1 = -dnu0 * fpi + dnu1 * fpr + dnu2 * s * gi - dnu3 * gr
                nX2 = dnu2 * afp
                nX3 = dnu3
                oX0 = dO0 * fpr + dO1 * fpi - dO3 * gi
                oX1 = -dO0 * fpi + dO1 * fpr - dO3 * gr
                oX3 = dO3
                jac[k, 18] = gr
                jac[k, 19] = gi
                jac[k, 20] = dD0 * fpr + dD1 * fpi - dD3 * gi
                jac[k, 21] = -dD0 * fpi + dD1 * fpr - dD3 * gr
                jac[k, 22] = 0.0
                jac[k, 23] = dD3
                gpctr = gpr * cth - gpi * sth
                gpcti = gpr * sth + gpi * cth
                jac[k, 0] = 0.0
                jac[k, 1] = 0.0
                jac[k, 2] = cth
                jac[k, 3] = -v * sth
                jac[k, 4] = 0.0
                jac[k, 5] = 0.0
                jac[k, 6] = sth
                jac[k, 7] = v * cth
                jac[k, 8] = w * nX0 + nu * w * gr + v * v * gpctr
                jac[k, 9] = w * nX1 - nu * w * gi - v * v * gpcti
                jac[k, 10] = w * nX2 + 2.0 * v * gctr
                jac[k, 11] = w * nX3 - v * v * gcti
                jac[k, 12] = oX0 + v * gpcti
                jac[k, 13] = oX1 + v * gpctr
                jac[k, 14] = gcti
                jac[k, 15] = oX3 + v * gctr
    for i in range(4 * n):
        if not math.isfinite(f[i]):
            ok = False
    return ok


@njit(cache=True, nogil=True, error_model="numpy")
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
        As for :func:`eval_rhs` (``par[0]`` must be 0: original plane).
    out_u, out_omega : ndarray (N,)
        Outputs: acceleration [m/s^2] and turn rate [rad/s].
    ybuf, fbuf : ndarray (4N,); jbuf : ndarray (1, 25); aux : ndarray (8, N)
        Preallocated scratch.

    Returns
    -------
    bool
        Whether the state is inside the barrier's domain (outputs are computed either way).
    """
    n = x.shape[0]
    rd = par[10]
    c0 = math.cos(par[15])
    s0 = math.sin(par[15])
    for k in range(n):
        px = (x[k] - par[16]) / rd
        py = (y[k] - par[17]) / rd
        ybuf[4 * k] = c0 * px + s0 * py
        ybuf[4 * k + 1] = -s0 * px + c0 * py
        ybuf[4 * k + 2] = v[k] / rd
        ybuf[4 * k + 3] = theta[k] - par[15]
    ok = eval_rhs(ybuf, par, indptr, indices, fbuf, jbuf, False, aux)
    for k in range(n):
        out_u[k] = fbuf[4 * k + 2] * rd
        out_omega[k] = fbuf[4 * k + 3]
    return ok


# ---------------------------------------------------------------------------- diagnostics
@njit(cache=True, nogil=True, error_model="numpy")
def _observe(y, par, indptr, aux, st, ist):
    """Update the per-step diagnostics at an accepted state (``aux`` from :func:`eval_rhs`
    at that state).  Returns ``min_k D_k / delta_T^2``."""
    n = indptr.shape[0] - 1
    t = st[_T]
    transformed = par[0] != 0.0
    al = par[2]
    conc = par[1] != 0.0
    lam = par[11]
    mu = par[12]
    rd = par[10]
    geof = par[13] != 0.0
    dmin = 1e300
    kmin = 0
    S = 0.0
    H = 0.0
    U = 0.0
    spr = 0.0
    cmin = 1e300
    cagent = 0
    for k in range(n):
        d = aux[2, k]
        if d < dmin:
            dmin = d
            kmin = k
        q = aux[3, k]
        if q > spr:
            spr = q
        S += -0.5 * math.log(d)
        H += -0.5 * math.log(1.0 - q * q)
        U += 0.5 * (aux[0, k] * aux[4, k] + aux[1, k] * aux[5, k])
        zr = y[4 * k]
        zi = y[4 * k + 1]
        if transformed and not conc:
            # z = (alpha^2 - w) / (alpha (w - 1))
            wc = complex(zr, zi)
            zc = (al * al - wc) / (al * (wc - 1.0))
            zr = zc.real
            zi = zc.imag
        dist = math.hypot(zr - lam, zi)
        clr = rd * (mu - dist) if geof else rd * (dist - mu)
        if clr < cmin:
            cmin = clr
            cagent = k
    K = par[9]
    if K > 0.0:
        V = par[7] * S + K * (0.5 * n * par[14] - U) + H
    else:
        V = par[7] * S - K * U + H
    if dmin < st[_MIND]:
        st[_MIND] = dmin
        st[_MINDT] = t
        ist[_MINDA] = kmin
    if spr > st[_MAXSPR]:
        st[_MAXSPR] = spr
    if cmin < st[_MINCLR]:
        st[_MINCLR] = cmin
        st[_MINCLRT] = t
        ist[_MINCLRA] = cagent
    if not math.isnan(st[_VPREV]):
        inc = V - st[_VPREV]
        if inc > st[_MAXVINC]:
            st[_MAXVINC] = inc
        if inc > st[_VTOL]:
            ist[_LYAPOK] = 0
        ist[_NSTEPS] += 1
    st[_VPREV] = V
    st[_VFIN] = V
    return dmin


@njit(cache=True, nogil=True, error_model="numpy")
def _record(t, d, st, ist, buf_t, buf_d):
    """Append ``(t, min D ratio)`` to the step record, decimating by pairs (keeping the
    closer approach of each pair) when the buffers are full."""
    cap = buf_t.shape[0]
    if cap == 0:
        return
    # aggregate ``stride`` consecutive steps into one record (the one with the smallest D)
    if ist[_PENDV] == 0 or d < st[_PENDD]:
        st[_PENDT] = t
        st[_PENDD] = d
        ist[_PENDV] = 1
    ist[_PENDN] += 1
    if ist[_PENDN] < ist[_STRIDE]:
        return
    nb = ist[_NBUF]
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
        ist[_STRIDE] *= 2
    buf_t[nb] = st[_PENDT]
    buf_d[nb] = st[_PENDD]
    ist[_NBUF] = nb + 1
    ist[_PENDN] = 0
    ist[_PENDV] = 0


@njit(cache=True, nogil=True, error_model="numpy")
def _flush_record(st, ist, buf_t, buf_d):
    """Write a pending (partially aggregated) record, e.g. the last step of a run."""
    if ist[_PENDV] == 0 or buf_t.shape[0] == 0:
        return
    nb = ist[_NBUF]
    if nb == buf_t.shape[0]:
        nb -= 1
        if buf_d[nb] < st[_PENDD]:
            ist[_PENDV] = 0
            return
    buf_t[nb] = st[_PENDT]
    buf_d[nb] = st[_PENDD]
    ist[_NBUF] = nb + 1
    ist[_PENDN] = 0
    ist[_PENDV] = 0


# ---------------------------------------------------------------------------- linear algebra
@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _lu4(a, piv):
    """In-place LU with partial pivoting of a 4x4 row-major matrix ``a`` (16,)."""
    for c in range(4):
        p = c
        big = abs(a[4 * c + c])
        for r in range(c + 1, 4):
            val = abs(a[4 * r + c])
            if val > big:
                big = val
                p = r
        piv[c] = p
        if p != c:
            for j in range(4):
                tmp = a[4 * c + j]
                a[4 * c + j] = a[4 * p + j]
                a[4 * p + j] = tmp
        d = a[4 * c + c]
        for r in range(c + 1, 4):
            lf = a[4 * r + c] / d
            a[4 * r + c] = lf
            for j in range(c + 1, 4):
                a[4 * r + j] -= lf * a[4 * c + j]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _solve4(a, piv, b, o):
    """Solve in place ``b[o:o+4]`` with the LU of :func:`_lu4`."""
    for c in range(4):
        p = piv[c]
        if p != c:
            tmp = b[o + c]
            b[o + c] = b[o + p]
            b[o + p] = tmp
    for r in range(1, 4):
        acc = b[o + r]
        for j in range(r):
            acc -= a[4 * r + j] * b[o + j]
        b[o + r] = acc
    for r in range(3, -1, -1):
        acc = b[o + r]
        for j in range(r + 1, 4):
            acc -= a[4 * r + j] * b[o + j]
        b[o + r] = acc / a[4 * r + r]


# ---------------------------------------------------------------------------- integrator
@njit(cache=True, nogil=True, error_model="numpy")
def new_state(n_float=16, n_int=16):
    """Fresh integrator state vectors ``(st, ist)``."""
    st = np.zeros(n_float)
    ist = np.zeros(n_int, dtype=np.int64)
    return st, ist


@njit(cache=True, nogil=True, error_model="numpy")
def _start(y, f, jac, aux, par, indptr, indices, t_end, rtol, atol, st, ist, ys, buf_t, buf_d):
    """Initialise the integrator at ``t = 0``: evaluate ``f``, ``J``, the first observation
    and an initial step size.  Returns ``False`` if ``y`` is outside the domain."""
    ok = eval_rhs(y, par, indptr, indices, f, jac, True, aux)
    ist[_NFEV] += 1
    ist[_NJEV] += 1
    st[_T] = 0.0
    st[_MIND] = 1e300
    st[_MAXSPR] = 0.0
    st[_MINCLR] = 1e300
    st[_VPREV] = math.nan
    st[_MAXVINC] = 0.0
    st[_EOLD] = 1.0
    ist[_LYAPOK] = 1
    ist[_STRIDE] = 1
    ist[_STOPA] = -1
    st[_STOPT] = math.nan
    if not ok:
        ist[_STATUS] = 4
        return False
    _observe(y, par, indptr, aux, st, ist)
    st[_V0] = st[_VPREV]
    st[_VTOL] = 10.0 * rtol * max(1.0, abs(st[_V0]))
    _record(0.0, st[_MIND], st, ist, buf_t, buf_d)
    for i in range(y.shape[0]):
        ys[0, i] = y[i]
    ist[_NOUT] = 1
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
    st[_H] = min(h0, t_end)
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _wsolve(lu, piv, jac, indptr, indices, b, u, y, rtol, atol, kcoup, orig, tol, maxit):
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
        _solve4(lu[k], piv[k], u, 4 * k)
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
                    dg = -jac[j, 19] * u[4 * j] - jac[j, 18] * u[4 * j + 1] + u[4 * j + 3]
                else:
                    dg = u[4 * j + 3]
                sr += jac[j, 16] * dg
                si += jac[j, 17] * dg
            o = 4 * k
            tmp[0] = b[o]
            tmp[1] = b[o + 1]
            tmp[2] = b[o + 2]
            tmp[3] = b[o + 3] + kcoup * (jac[k, 16] * sr + jac[k, 17] * si)
            _solve4(lu[k], piv[k], tmp, 0)
            for r in range(4):
                d = (tmp[r] - u[o + r]) / (atol + rtol * abs(y[o + r]))
                acc += d * d
                u[o + r] = tmp[r]
        if math.sqrt(acc / (4 * n)) <= tol:
            return it + 1
    return -1


@njit(cache=True, nogil=True, error_model="numpy")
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
    aux = np.empty((_NAUX, n))
    if ist[_NOUT] == 0:
        if not _start(
            y, f, jac, aux, par, indptr, indices, t_end, rtol, atol, st, ist, ys, buf_t, buf_d
        ):
            return ist[_STATUS]
        while ist[_NOUT] < ns and t_samples[ist[_NOUT]] <= 0.0:
            ist[_NOUT] += 1
        ist[_STATUS] = 0
    if ist[_STATUS] != 0:
        return ist[_STATUS]
    orig = par[0] == 0.0
    kcoup = -par[9] / (par[3] * par[3])
    lin_tol = 1e-3
    dT2 = par[4] * par[4]
    ns_stage = tab_a.shape[0]
    kst = np.empty((ns_stage, m))
    yt = np.empty(m)
    rhs = np.empty(m)
    yn = np.empty(m)
    fn = np.empty(m)
    jn = np.empty((n, 25))
    lu = np.empty((n, 16))
    piv = np.empty((n, 4), dtype=np.int64)
    attempts = 0
    t = st[_T]
    h = st[_H]
    while True:
        if t >= t_end:
            ist[_STATUS] = 1
            break
        if max_steps > 0 and attempts >= max_steps:
            break
        attempts += 1
        h = min(h, h_max)
        if t + h > t_end or t + 1.01 * h >= t_end:
            h = t_end - t
        hmin = 10.0 * (np.nextafter(t, np.inf) - t)
        if h < hmin:
            ist[_STATUS] = 3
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
            _lu4(lu[k], piv[k])
        ist[_NLU] += 1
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
                ist[_NFEV] += 1
                if not okst:
                    break
                for q in range(m):
                    acc = 0.0
                    for j in range(i):
                        acc += tab_c[i, j] * kst[j, q]
                    rhs[q] += ih * acc
            if (
                _wsolve(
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
            ist[_NREJB] += 1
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
                    jac[k, 20] * u6[o]
                    + jac[k, 21] * u6[o + 1]
                    + jac[k, 22] * u6[o + 2]
                    + jac[k, 23] * u6[o + 3]
                )
                err += (eD / (rtol * jac[k, 24] + atol * dT2)) ** 2
            err = math.sqrt(err / (m + n))
        else:
            err = math.sqrt(err / m)
        if not (finite and math.isfinite(err)):
            ist[_NREJB] += 1
            h *= 0.25
            continue
        if err > 1.0:
            ist[_NREJE] += 1
            h *= max(0.2, 0.9 * err ** (-1.0 / tab_p))
            continue
        okn = eval_rhs(yn, par, indptr, indices, fn, jn, True, aux)
        ist[_NFEV] += 1
        ist[_NJEV] += 1
        if not okn:
            ist[_NREJB] += 1
            h *= 0.25
            continue
        # accepted: dense output on (t, t + h]
        t_new = t + h
        if t_end - t_new <= 1e-13 * max(1.0, t_end):
            t_new = t_end
        j = ist[_NOUT]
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
        ist[_NOUT] = j
        for i in range(m):
            y[i] = yn[i]
            f[i] = fn[i]
        for k in range(n):
            for i in range(20):
                jac[k, i] = jn[k, i]
        t = t_new
        st[_T] = t
        dmin = _observe(y, par, indptr, aux, st, ist)
        _record(t, dmin, st, ist, buf_t, buf_d)
        # step-size controller (Gustafsson's predictive PI, local error ~ h^4)
        e = max(err, 1e-10)
        fac = 0.9 * e ** (-0.7 / tab_p) * st[_EOLD] ** (0.4 / tab_p)
        fac = min(6.0, max(0.2, fac))
        st[_EOLD] = e
        h *= fac
        if dmin < floor:
            ist[_STATUS] = 2
            st[_STOPT] = t
            kk = 0
            best = 1e300
            for k in range(n):
                if aux[2, k] < best:
                    best = aux[2, k]
                    kk = k
            ist[_STOPA] = kk
            break
    st[_T] = t
    st[_H] = h
    if ist[_STATUS] != 0:
        _flush_record(st, ist, buf_t, buf_d)
    return ist[_STATUS]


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
        jac = np.empty((n, 25))
        st = np.zeros(16)
        ist = np.zeros(16, dtype=np.int64)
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
        row = summary[b]
        row[0] = code
        row[1] = st[_T]
        row[2] = st[_MIND]
        row[3] = st[_MINDT]
        row[4] = ist[_MINDA]
        row[5] = st[_MAXSPR]
        row[6] = st[_MINCLR]
        row[7] = st[_MINCLRT]
        row[8] = ist[_MINCLRA]
        row[9] = st[_V0]
        row[10] = st[_VFIN]
        row[11] = st[_MAXVINC]
        row[12] = ist[_LYAPOK]
        row[13] = ist[_NSTEPS]
        row[14] = ist[_NREJB]
        row[15] = ist[_NREJE]
        row[16] = ist[_NFEV]
        row[17] = st[_STOPT]
        row[18] = ist[_STOPA]
        for i in range(m):
            y_final[b, i] = y[i]
