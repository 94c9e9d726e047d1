"""Compiled (numba, cached on disk) barrier-chart engine: its driver and diagnostics.

The mixed ordinary/chart system of :mod:`mobius_formation.model.chart` compiled: agents in
ordinary mode carry ``[Re rho, Im rho, s, gamma]`` (transformed plane), agents in the chart
``[ell, beta, P, s]`` with branch ``c = +-1`` (``docs/barrier_chart.md``).  Its right-hand
side and analytic Jacobian are :func:`._kernels.mixed_eval` (re-exported here with the
``LINEAR_...`` storage codes); the Newton linear algebra is :func:`._radau_step.factor`.

:func:`advance_chart` drives the one barrier-safe Radau IIA step of :mod:`._radau_step`
(kind ``KIND_CHART``) with the per-agent mode switching of the reference
(:func:`..compiled.model.chart_switch` after each accepted step); at a switch the state is
converted and the integrator restarts (:func:`._radau_step.radau_start`: fresh ``f``,
Jacobian, LU, initial step, no step history), as the reference restarts scipy's solver.
Diagnostics (:func:`observe_mixed`) follow the reference's ``observe``; the closest approach
between the steps is :func:`._closest.refine_swarm`'s (before a step's mode switches: the
step's polynomial is in its modes' coordinates).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from mobius_formation.model.compiled import model
from mobius_formation.model.compiled.model import (
    NT,
    TM_B,
    TM_COS,
    TM_D_RATIO,
    TM_LC_IM,
    TM_LC_RE,
    TM_LOG_D,
    TM_SIN,
    TM_SPEED_ERR,
)
from mobius_formation.model.compiled.params import P_DELTA_S, P_DELTA_T, P_SIGMA
from mobius_formation.sim.engines import _closest as closest
from mobius_formation.sim.engines import _kernels as systems
from mobius_formation.sim.engines import _radau_step as step
from mobius_formation.sim.engines._closest import agent_clearance
from mobius_formation.sim.engines._kernels import (
    LINEAR_BLOCK,
    LINEAR_DENSE,
    LINEAR_SCHUR,
    mixed_eval,
)
from mobius_formation.sim.engines.compiled.slots import (
    I_LYAP_OK,
    I_N_OUT,
    I_N_SWITCH,
    I_NBUF,
    I_STARTED,
    I_STATUS,
    I_STOP_AGENT,
    S_MAX_SPR,
    S_MAX_V_INC,
    S_MIN_CLR,
    S_MIN_LOG_D,
    S_STOP_T,
    S_T,
    S_V_PREV,
)

__all__ = [
    "NT",
    "LINEAR_BLOCK",
    "LINEAR_DENSE",
    "LINEAR_SCHUR",
    "mixed_eval",
    "advance_chart",
    "ChartRule",
    "ChartSamples",
    "SwitchLog",
    "ChartWork",
    "sample_terms",
    "observe_mixed",
    "agent_clearance",
    "switch_modes",
]


@njit(cache=True, nogil=True, error_model="numpy")
def observe_mixed(t, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l, fig=None):
    """The reference engine's ``observe`` at an accepted state (``tm`` evaluated there):
    smallest log margin, speed ratio, clearance, ``V`` (``S`` from the log margins) and one
    step record.  Returns the index of the agent with the smallest log margin.  With ``fig``
    (3, N), every agent's log margin, speed ratio and clearance [m] go there (the step end's
    figures, for :func:`._closest.refine_swarm`)."""
    n = indptr.shape[0] - 1
    dS = par[P_DELTA_S]
    lmin, kmin, spr, cmin, cag = math.inf, 0, 0.0, math.inf, 0
    S = H = U = 0.0
    for k in range(n):
        ld = tm[TM_LOG_D, k]
        q = abs(tm[TM_SPEED_ERR, k]) / dS
        clr = agent_clearance(y, 4 * k, k, mode[k], branch[k], par, tm)
        lmin, kmin, spr, cmin, cag = systems.fold_agent(
            k, ld, q, clr, lmin, kmin, spr, cmin, cag, fig
        )
        dS_, dH, dU = model.lyapunov_agent_terms(
            ld, q, tm[TM_COS, k], tm[TM_SIN, k], tm[TM_LC_RE, k], tm[TM_LC_IM, k]
        )
        S += dS_
        H += dH
        U += dU
    V = model.lyapunov_V(S, H, U, n, par)
    systems.record_observation(t, lmin, S_MIN_LOG_D, kmin, spr, cmin, cag, V, rtol, st, ist)
    nb = ist[I_NBUF]
    buf_t[nb] = t
    buf_l[nb] = lmin
    ist[I_NBUF] = nb + 1
    return kmin


@njit(cache=True, nogil=True, error_model="numpy")
def switch_modes(t, y, mode, branch, par, tm, enter, leave, first, sw_t, sw_a, sw_to, sw_d, ist):
    """Apply the hysteresis rule (:func:`..compiled.model.chart_switch`) at an accepted state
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


#: The hysteresis margins of the chart switch (:func:`..compiled.model.chart_switch`) and
#: the smallest ``ln(D/delta_T^2)`` the chart represents:
ChartRule = namedtuple("ChartRule", ["enter", "leave", "log_floor"])
#: Output of :func:`advance_chart`: sample times ``t`` (S,), *mixed* sample states ``ys``
#: (S, 4N) with their modes and branches (S, N):
ChartSamples = namedtuple("ChartSamples", ["t", "ys", "mode", "branch"])
#: The switch log (capacity ``len(t)``; ``ist[n_switch]`` counts every switch):
SwitchLog = namedtuple("SwitchLog", ["t", "agent", "to", "D_ratio"])
#: Work arrays kept between calls: ``f`` (4N,) the derivative at ``y``; ``Z`` (3, 4N),
#: ``y_old`` (4N,) the last accepted step (dense output); ``tm`` (NT, N) the per-agent terms;
#: ``J``, ``jb``, ``lu`` the Jacobian and factor storage of ``linear``.
ChartWork = namedtuple("ChartWork", ["f", "Z", "y_old", "tm", "J", "jb", "lu"])


@njit(cache=True, nogil=True, error_model="numpy")
def advance_chart(  # noqa: C901
    y, mode, branch, st, ist, scenario, tol, rule, samples, record, switches, work, linear, first,
    max_steps,
):  # fmt: skip
    """Integrate the mixed system from ``st[t]`` to ``samples.t[-1]`` with barrier-safe
    Radau IIA and per-agent chart switching, for at most ``max_steps`` accepted steps
    (``<= 0``: unlimited).  ``ist[started] == 0`` starts a run at ``samples.t[0]`` with the
    modes ``mode``/``branch`` given; ``first``: apply the switch rule there (as the reference
    does unless it resumes from given modes).

    ``scenario``, ``tol``, ``record`` as for :func:`._radau_kernels.advance_radau` (the record
    one entry per step, with the smallest log margin; the loop returns status 5 when it is
    full, to be grown and the call repeated); ``rule``: :class:`ChartRule`; ``samples``:
    :class:`ChartSamples`; ``switches``: :class:`SwitchLog`; ``work``: :class:`ChartWork`.
    Returns the status code (:data:`.compiled.slots.STATUS_NAMES`).
    """
    par, indptr, indices = scenario
    rtol, atol, floor = tol
    enter, leave, log_floor = rule
    t_samples, ys, smode, sbranch = samples
    buf_t, buf_l = record
    sw_t, sw_a, sw_to, sw_d = switches
    f, Z, y_old, tm, J, jb, lu = work
    n = indptr.shape[0] - 1
    m = 4 * n
    t_end = t_samples[-1]
    ns = t_samples.shape[0]
    d1 = np.empty(1)
    sys = step.system(
        step.KIND_CHART, linear, 0, scenario, mode, branch,
        (tm, np.empty((NT, n)), np.empty((NT, n))),  # terms: current, trial end, scratch
        (jb, J), lu,
        (d1, np.empty((4, 1)), np.empty((3, 20))),  # multirate window: unused
    )  # fmt: skip
    ws = step.workspace(m)
    fig = np.empty((2, closest.NFIG, n))  # figures at the step's start and end
    csc = closest.scratch()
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
        step.evaluate(sys, t, y, f, False, step.SLOT_CURRENT)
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
        if not step.radau_start(sys, ws, t, t_end, y, f, rtol, atol, st, ist, True):
            ist[I_STATUS] = 4
            return 4
        ist[I_STATUS] = 0
    if ist[I_STATUS] != 0 and ist[I_STATUS] != 5:
        return ist[I_STATUS]
    ist[I_STATUS] = 0
    t = st[S_T]
    steps = 0
    cap = buf_t.shape[0]
    closest.swarm_figures(closest.STATE_MIXED, y, mode, branch, par, fig[0], csc)
    while True:
        t_old = t
        full = ist[I_NBUF] >= cap
        go, t = step.next_step(
            sys, ws, t, t_end, y, f, y_old, Z, rtol, atol, st, ist, steps, max_steps, full
        )
        if not go:
            break
        steps += 1
        # ------------------------------------------------ diagnostics, dense output
        kmin = observe_mixed(
            t, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l, fig[1]
        )
        hp = t - t_old
        closest.refine_swarm(
            closest.STATE_MIXED, t_old, hp, y_old, Z, mode, branch, par, fig, S_MIN_LOG_D, st,
            ist, csc,
        )  # fmt: skip
        j0 = ist[I_N_OUT]
        j = step.write_samples(t_samples, j0, t_old, t, hp, y, y_old, Z, ys, 0)
        for i in range(j0, j):
            for k in range(n):
                smode[i, k] = mode[k]
                sbranch[i, k] = branch[k]
        ist[I_N_OUT] = j
        if tm[TM_LOG_D, kmin] < log_floor:
            systems.stop_at(t, kmin, 1, st, ist)
            break
        low = -1
        for k in range(n):
            if not mode[k] and tm[TM_D_RATIO, k] < floor:
                low = k
                break
        if low >= 0:
            systems.stop_at(t, low, 2, st, ist)
            break
        ks = systems.speed_floor_agent(fig[1][1])
        if ks >= 0:
            systems.stop_at(t, ks, 3, st, ist)
            break
        # ------------------------------------------------ mode switches: restart
        if t < t_end:
            if switch_modes(
                t, y, mode, branch, par, tm, enter, leave, False, sw_t, sw_a, sw_to, sw_d, ist
            ):
                if not step.radau_start(sys, ws, t, t_end, y, f, rtol, atol, st, ist, True):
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
