"""Compiled (numba, cached on disk) per-agent kernels of the multirate engine.

One *window sweep* (:func:`window_sweep`) integrates every agent that needs it over one
window ``[t0, t1]`` of the waveform-relaxation scheme of :mod:`.multirate`, each agent on its
own: its mixed ordinary/chart state (:mod:`._chart_kernels`), the one barrier-safe Radau IIA
step of :mod:`._radau_step` (kind ``KIND_AGENT``: a 4-dimensional system, one real and one
complex 4x4 LU, :func:`._kernels.agent_eval`), its own step size and its own chart switches.
The only thing an agent needs from the rest of the swarm is the sum
``S_k(t) = sum_{j in N(k)} e^{i gamma_j(t)}`` of its neighbours' transformed headings, given
as values at the window's Chebyshev nodes and evaluated at any stage time by barycentric
interpolation (:func:`._kernels.barycentric`).

An agent's integrator is continued from window to window (``WARM``, kept for the accepted
window like the step history ``HIST``): the next window starts from the last step's
collocation polynomial (Newton's starting point for its first step) and Jacobian block, with
``f`` evaluated afresh for the new neighbour input (:func:`._radau_step.radau_resume`); a
fresh start (:func:`._radau_step.radau_start`) only at the first window or after a chart
switch at a window's end.  Within a window every array is used borrowed
(:func:`._radau_step.borrow`).

Each agent returns its own ``e^{i gamma_k}`` at the nodes (collocation dense output), its end
state, its step-size history and its diagnostics over every accepted step and between its
steps (smallest log margin, speed ratio, geofence clearance: :mod:`._closest`; chart
switches), and writes the output samples that
fall in the window.  Agents are spread over the cores in blocks (``prange``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from mobius_formation.config.settings import SPEED_MARGIN_FLOOR
from mobius_formation.model.compiled import model
from mobius_formation.model.compiled.model import (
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
from mobius_formation.model.compiled.params import P_DELTA_S
from mobius_formation.sim.engines import _chart_kernels as chart
from mobius_formation.sim.engines import _closest as closest
from mobius_formation.sim.engines import _radau_step as step
from mobius_formation.sim.engines._kernels import LINEAR_BLOCK, barycentric
from mobius_formation.sim.engines.compiled.slots import (
    A_MAX_SPR,
    A_MIN_CLR,
    A_MIN_CLR_T,
    A_MIN_LOG,
    A_MIN_LOG_T,
    A_N_STEPS,
    A_N_SWITCH,
    A_STATUS,
    A_STOP_KIND,
    A_STOP_T,
    AGENT_INT_SLOTS,
    I_SOL_VALID,
    S_H_ABS,
    S_H_ABS_OLD,
    S_RADAU_ERR_OLD,
    S_T_OLD,
)

__all__ = [
    "window_sweep",
    "gamma_rates",
    "greedy_colouring",
    "barycentric",
    "cheb_nodes",
    "SWM",
    "NWARM",
]
#: switches kept per agent and window (more are counted, not logged)
SWM = 8
#: an agent's integrator carried from window to window (rows of ``WARM``): the last step's
#: start state and stages (collocation polynomial), its start time (NaN: none, start
#: afresh) and the Jacobian block
W_Y_OLD, W_Z, W_T_OLD, W_JAC = 0, 4, 16, 17
NWARM = 33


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
def greedy_colouring(indptr, indices):
    """Colour of every agent (0, 1, ...): the smallest not taken by its neighbours
    (``indices[indptr[k]:indptr[k + 1]]``) of lower index -- 2 colours on an even ring."""
    n = indptr.shape[0] - 1
    colour = np.full(n, -1, dtype=np.int64)
    taken = np.full(n + 1, -1, dtype=np.int64)
    for k in range(n):
        for p in range(indptr[k], indptr[k + 1]):
            c = colour[indices[p]]
            if c >= 0:
                taken[c] = k
        c = 0
        while taken[c] == k:
            c += 1
        colour[k] = c
    return colour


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
def _agent_window(  # noqa: C901
    k, t0, t1, nodes, now, inp, scen, tol, rule, samples, out, diag, best, s4
):
    """Integrate agent ``k`` over ``[t0, t1]`` (see the module docstring) with the Radau step
    of :mod:`._radau_step` (kind ``KIND_AGENT``; its step state and counters are the
    agent's rows ``dst[k]``, ``ist[k]``), its diagnostics over every accepted step and inside
    it (:func:`._closest.step_extremes`, against the run's extremes ``best`` (3,) before the
    window and the agent's own in it).  The arguments of :func:`window_sweep` in groups:
    ``nodes = (xn, bw)``, ``now = (Y, MODE, BR, HIST, WARM)``, ``inp = (SNR, SNI)``,
    ``scen = (par, deg)``, ``tol = (rtol, atol)``, ``rule = (floor, enter, leave,
    log_floor)``, ``samples = (t_samples, j0, ys, smode, sbranch)``, ``out = (Yn, MODEn, BRn,
    HISTn, WARMn, GD, CR, CI)``, ``diag = (dst, ist, SW)``; ``s4`` is the block's scratch
    (:func:`_scratch`).  Every array is used borrowed (:func:`._radau_step.borrow`; the
    caller owns them)."""
    nodes, now, inp, scen, samples, out, diag, s4 = step.borrow(
        (nodes, now, inp, scen, samples, out, diag, s4)
    )
    xn, bw = nodes
    Y, MODE, BR, HIST, WARM = now
    SNR, SNI = inp
    par, deg = scen
    rtol, atol = tol
    floor, enter, leave, log_floor = rule
    t_samples, j0, ys, smode, sbranch = samples
    Yn, MODEn, BRn, HISTn, WARMn, GD, CR, CI = out
    dst, ist, SW = diag
    (y, f, y_old, yd, Z, tm, tmn, tmt, tmd, jb, lub, pivb, luc, pivcb, mode, branch) = s4[:16]
    win, wtab, wk2, ws, dint, dJ, dJc, csc = s4[16:]
    ends = csc.ends  # the agent's figures at its step's start and end
    H = t1 - t0
    mk = MODE[k]
    c = BR[k]
    mode[0] = mk
    branch[0] = c
    win[0] = t0
    win[1] = H
    for i in range(xn.shape[0]):
        wtab[0, i] = xn[i]
        wtab[1, i] = bw[i]
        wtab[2, i] = SNR[k, i]
        wtab[3, i] = SNI[k, i]
    sys = step.system(
        step.KIND_AGENT, LINEAR_BLOCK, deg[k], (par, dint, dint), mode, branch,
        (tm, tmn, tmt),  # terms: current, trial end, scratch
        (jb, dJ), (dJ, dint, dJc, dint, lub, pivb, luc, pivcb),  # Jacobian, LU: 4x4 blocks
        (win, wtab, wk2),
    )  # fmt: skip
    st = dst[k]
    it = ist[k]
    for q in range(4):
        y[q] = Y[k, q]
    st[S_H_ABS] = HIST[k, 0]
    st[S_H_ABS_OLD] = HIST[k, 1]
    st[S_RADAU_ERR_OLD] = HIST[k, 2]
    st[A_MIN_LOG] = math.inf
    st[A_MIN_LOG_T] = t0
    st[A_MAX_SPR] = 0.0
    st[A_MIN_CLR] = math.inf
    st[A_MIN_CLR_T] = t0
    st[A_STOP_T] = math.nan
    for i in range(len(AGENT_INT_SLOTS)):
        it[i] = 0
    m_nodes = xn.shape[0]
    if math.isnan(HIST[k, 0]) or math.isnan(WARM[k, W_T_OLD]):
        started = step.radau_start(
            sys, ws, t0, t1, y, f, rtol, atol, st, it, math.isnan(HIST[k, 0])
        )
    else:  # continue the previous window's integrator (see the module docstring)
        for q in range(4):
            y_old[q] = WARM[k, W_Y_OLD + q]
            for i in range(3):
                Z[i, q] = WARM[k, W_Z + 4 * i + q]
        for i in range(16):
            jb[0, i] = WARM[k, W_JAC + i]
        st[S_T_OLD] = WARM[k, W_T_OLD]
        started = step.radau_resume(sys, t0, y, f, rtol, st, it)
    if not started:
        it[A_STATUS] = 4
        return
    CR[k, 0] = tm[TM_COS, 0]
    CI[k, 0] = tm[TM_SIN, 0]
    ends[0, 0, 0] = tm[TM_LOG_D, 0]
    ends[0, 1, 0] = abs(tm[TM_SPEED_ERR, 0]) / par[P_DELTA_S]
    ends[0, 2, 0] = chart.agent_clearance(y, 0, 0, mk, c, par, tm)
    inode = 1
    js = j0
    t = t0
    while t < t1:
        t_old = t
        accepted, t = step.radau_step(sys, ws, t, t1, y, f, y_old, Z, rtol, atol, st, it)
        if not accepted:
            it[A_STATUS] = 3
            st[A_STOP_T] = t
            break
        it[A_N_STEPS] += 1
        # ------------------------------------------------------------ diagnostics
        ld = tm[TM_LOG_D, 0]
        if ld < st[A_MIN_LOG]:
            st[A_MIN_LOG] = ld
            st[A_MIN_LOG_T] = t
        spr = abs(tm[TM_SPEED_ERR, 0]) / par[P_DELTA_S]
        if spr > st[A_MAX_SPR]:
            st[A_MAX_SPR] = spr
        clr = chart.agent_clearance(y, 0, 0, mk, c, par, tm)
        if clr < st[A_MIN_CLR]:
            st[A_MIN_CLR] = clr
            st[A_MIN_CLR_T] = t
        hp = t - t_old
        # ------------------------------------------------------------ inside the step
        ends[1, 0, 0] = ld
        ends[1, 1, 0] = spr
        ends[1, 2, 0] = clr
        csc.best[0] = min(best[0], st[A_MIN_LOG])
        csc.best[1] = max(best[1], st[A_MAX_SPR])
        csc.best[2] = min(best[2], st[A_MIN_CLR])
        if closest.step_extremes(
            closest.STATE_MIXED, ends[0], ends[1], 0, y_old, Z, 0, mk, c, par, csc
        ):
            xo = csc.out
            if xo[0] < st[A_MIN_LOG]:
                st[A_MIN_LOG] = xo[0]
                st[A_MIN_LOG_T] = t_old + xo[1] * hp
            if xo[2] > st[A_MAX_SPR]:
                st[A_MAX_SPR] = xo[2]
            if xo[4] < st[A_MIN_CLR]:
                st[A_MIN_CLR] = xo[4]
                st[A_MIN_CLR_T] = t_old + xo[5] * hp
        for i in range(3):
            ends[0, i, 0] = ends[1, i, 0]
        # ------------------------------------------------------------ nodes, samples
        while inode < m_nodes and t0 + xn[inode] * H <= t * (1.0 + 1e-15):
            if inode == m_nodes - 1 or t0 + xn[inode] * H >= t:
                CR[k, inode] = tm[TM_COS, 0]
                CI[k, inode] = tm[TM_SIN, 0]
            else:
                step.dense_output((t0 + xn[inode] * H - t_old) / hp, y_old, Z, yd, 0)
                model.mixed_heading(yd, 0, 0, mk, c, tmd)
                CR[k, inode] = tmd[TM_COS, 0]
                CI[k, inode] = tmd[TM_SIN, 0]
            inode += 1
        o = 4 * k
        j1 = step.write_samples(t_samples, js, t_old, t, hp, y, y_old, Z, ys, o)
        for i in range(js, j1):
            smode[i, k] = mk
            sbranch[i, k] = c
        js = j1
        if ld < log_floor:
            it[A_STATUS] = 2
            it[A_STOP_KIND] = 1
            st[A_STOP_T] = t
            break
        if not mk and tm[TM_D_RATIO, 0] < floor:
            it[A_STATUS] = 2
            it[A_STOP_KIND] = 2
            st[A_STOP_T] = t
            break
        if 1.0 - spr < SPEED_MARGIN_FLOOR:
            it[A_STATUS] = 2
            it[A_STOP_KIND] = 3
            st[A_STOP_T] = t
            break
        # ------------------------------------------------------------ chart switch
        D = tm[TM_D_RATIO, 0]
        to = model.chart_switch(mk, D, y[0], y[2], enter, leave)
        if to >= 0:
            c = model.apply_switch(y, 0, to, c, par)
            mk = to == 1
            mode[0] = mk
            branch[0] = c
            i = it[A_N_SWITCH]
            if i < SWM:
                SW[k, i, 0] = t
                SW[k, i, 1] = to
                SW[k, i, 2] = D
            it[A_N_SWITCH] = i + 1
            # a fresh integrator in the new coordinates (as the reference restarts)
            if not step.radau_start(sys, ws, t, t1, y, f, rtol, atol, st, it, t < t1):
                it[A_STATUS] = 3
                st[A_STOP_T] = t
                break
            if not t < t1:
                st[S_H_ABS] = math.nan
                st[S_H_ABS_OLD] = math.nan
                st[S_RADAU_ERR_OLD] = math.nan
    for q in range(4):
        Yn[k, q] = y[q]
    MODEn[k] = mk
    BRn[k] = c
    HISTn[k, 0] = st[S_H_ABS]
    HISTn[k, 1] = st[S_H_ABS_OLD]
    HISTn[k, 2] = st[S_RADAU_ERR_OLD]
    WARMn[k, W_T_OLD] = math.nan
    if it[I_SOL_VALID] != 0 and not math.isnan(st[S_H_ABS]):
        WARMn[k, W_T_OLD] = st[S_T_OLD]
        for q in range(4):
            WARMn[k, W_Y_OLD + q] = y_old[q]
            for i in range(3):
                WARMn[k, W_Z + 4 * i + q] = Z[i, q]
        for i in range(16):
            WARMn[k, W_JAC + i] = jb[0, i]
    GD[k] = _gamma_rate(f, 0, mk, tm, 0)


@njit(cache=True, nogil=True, error_model="numpy")
def _scratch(m_nodes):
    """One block's scratch for :func:`_agent_window` (4 unknowns, one agent's term tables,
    its 4x4 LUs, its window data, and dummies for what the agent kind does not use)."""
    return (
        np.empty(4),
        np.empty(4),
        np.empty(4),
        np.empty(4),
        np.zeros((3, 4)),
        np.empty((NT, 1)),
        np.empty((NT, 1)),
        np.empty((NT, 1)),
        np.empty((NT, 1)),
        np.empty((1, 16)),
        np.empty((1, 16)),
        np.empty((1, 4), dtype=np.int64),
        np.empty((1, 16), dtype=np.complex128),
        np.empty((1, 4), dtype=np.int64),
        np.zeros(1, dtype=np.bool_),
        np.empty(1),
        np.empty(2),
        np.empty((4, m_nodes)),
        np.empty((3, 20)),
        step.workspace(4),
        np.zeros(2, dtype=np.int64),
        np.empty((1, 1)),
        np.empty((1, 1), dtype=np.complex128),
        closest.scratch(),
    )


@njit(cache=True, parallel=True, error_model="numpy")
def window_sweep(t0, t1, nodes, now, inp, redo, scen, tol, rule, samples, out, diag, best, nblk):
    """Integrate every agent ``k`` with ``redo[k]`` over ``[t0, t1]`` given its neighbour
    input at the nodes (``inp = (SNR, SNI)``: ``S_k`` at the nodes, real and imaginary part,
    (N, M)); results into the ``out`` arrays (``Yn, MODEn, BRn, HISTn, WARMn``: the end
    state, ``GD``: end ``d gamma/dt``, ``CR + i CI``: own ``e^{i gamma}`` at the nodes), the
    samples ``t_samples[j0:]`` inside the window and ``diag = (dst, ist, SW)``; ``best``
    (3,): the run's closest approach before the window (smallest log margin, largest speed
    ratio, smallest clearance).  The other groups as :func:`_agent_window` takes them; ``nblk``
    blocks of agents over the cores.
    Agents without ``redo`` keep their previous results."""
    n = now[0].shape[0]
    m_nodes = nodes[0].shape[0]
    for b in prange(nblk):
        lo = (b * n) // nblk
        hi = ((b + 1) * n) // nblk
        s4 = _scratch(m_nodes)
        for k in range(lo, hi):
            if redo[k]:
                _agent_window(
                    k, t0, t1, nodes, now, inp, scen, tol, rule, samples, out, diag, best, s4
                )
