"""Compiled (numba, cached on disk) driver of the ``radau-numba`` engine (algorithm and
linear algebra: :mod:`.radau_numba`).

:func:`advance_radau` integrates the shared-step system of :func:`._kernels.eval_rhs` with
the one barrier-safe Radau IIA step of :mod:`._radau_step` (kind ``KIND_ORDINARY``) and adds
what is the engine's own: dense output at the sample times, the diagnostics and the step
record (:func:`._kernels.observe`, :func:`._kernels.record_step`; the closest approach
between the steps too, :func:`._closest.refine_swarm`) and the resolution floor;
the run's state lives in the slot table of :mod:`.compiled.slots`.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from mobius_formation.sim.engines import _closest as closest
from mobius_formation.sim.engines import _kernels as shared_step
from mobius_formation.sim.engines import _radau_step as step
from mobius_formation.sim.engines._kernels import LINEAR_BLOCK, LINEAR_DENSE
from mobius_formation.sim.engines.compiled.slots import I_N_OUT, I_STATUS, S_MIN_D, S_T

__all__ = ["advance_radau", "RadauWork"]


#: Work arrays of :func:`advance_radau`, kept between calls: ``f`` (4N,) the derivative at
#: ``y``; ``jac`` (N, NJAC) the per-agent Jacobian data (:func:`._kernels.eval_rhs`); ``Z``
#: (3, 4N) and ``y_old`` (4N,) the stage increments and start state of the last accepted
#: step (dense output); ``J`` the full Jacobian (4N, 4N) on the dense path, else (1, 1);
#: ``lu`` the factor storage (:func:`._radau_step.lu_storage`).
RadauWork = namedtuple("RadauWork", ["f", "jac", "Z", "y_old", "J", "lu"])


@njit(cache=True, nogil=True, error_model="numpy")
def advance_radau(y, st, ist, scenario, tol, t_samples, ys, record, work, dense, max_steps):
    """Integrate from ``st[t]`` towards ``t_samples[-1]`` with barrier-safe Radau IIA, for
    at most ``max_steps`` accepted steps (``<= 0``: unlimited).

    Parameters
    ----------
    y : ndarray (4N,)
        State at ``st[t]`` (updated in place).
    st, ist : ndarray
        Run state (:mod:`.compiled.slots`); ``ist[n_out] == 0`` starts a run.
    scenario, tol, record : namedtuple
        :class:`.compiled.slots.Scenario`, :class:`~.compiled.slots.Tolerances`,
        :class:`~.compiled.slots.StepRecord` (decimated by pairs when full).
    t_samples : ndarray (S,)
        Output times [s], increasing, ``t_samples[0] == 0``.
    ys : ndarray (S, 4N)
        Output: dense-output states at the sample times reached (``ist[n_out]`` rows).
    work : RadauWork
    dense : bool
        Full-Jacobian (``True``) or block-diagonal (``False``) Newton matrices.
    max_steps : int

    Returns
    -------
    int
        Status code (:data:`.compiled.slots.STATUS_NAMES`); 0 means "budget exhausted, call again".
    """
    par, indptr, indices = scenario
    rtol, atol, floor = tol
    buf_t, buf_d = record
    f, jac, Z, y_old, J, lu = work
    n = indptr.shape[0] - 1
    m = 4 * n
    t_end = t_samples[-1]
    ns = t_samples.shape[0]
    aux = np.empty((shared_step.NAUX, n))
    d1 = np.empty(1)
    linear = LINEAR_DENSE if dense else LINEAR_BLOCK
    sys = step.system(
        step.KIND_ORDINARY, linear, 0, scenario,
        np.zeros(1, dtype=np.bool_), d1,  # modes, branches: unused
        (aux, aux, np.empty((shared_step.NAUX, n))),  # terms: current = trial end, scratch
        (jac, J), lu,
        (d1, np.empty((4, 1)), np.empty((3, 20))),  # multirate window: unused
    )  # fmt: skip
    ws = step.workspace(m)
    nomode = np.zeros(n, dtype=np.bool_)
    fig = np.empty((2, closest.NFIG, n))  # figures at the step's start and end
    csc = closest.scratch()
    if ist[I_N_OUT] == 0:
        if not step.radau_start(sys, ws, 0.0, t_end, y, f, rtol, atol, st, ist, True):
            st[S_T] = 0.0
            ist[I_STATUS] = 4
            return ist[I_STATUS]
        shared_step.start_observation(y, par, indptr, aux, rtol, st, ist, ys, buf_t, buf_d)
        while ist[I_N_OUT] < ns and t_samples[ist[I_N_OUT]] <= 0.0:
            ist[I_N_OUT] += 1
        ist[I_STATUS] = 0
    if ist[I_STATUS] != 0:
        return ist[I_STATUS]
    t = st[S_T]
    steps = 0
    closest.swarm_figures(closest.STATE_ORDINARY, y, nomode, d1, par, fig[0], csc)
    while True:
        t_old = t
        go, t = step.next_step(
            sys, ws, t, t_end, y, f, y_old, Z, rtol, atol, st, ist, steps, max_steps, False
        )
        if not go:
            break
        steps += 1
        # ------------------------------------------------ dense output at the samples
        hp = t - t_old
        ist[I_N_OUT] = step.write_samples(t_samples, ist[I_N_OUT], t_old, t, hp, y, y_old, Z, ys, 0)
        # ------------------------------------------------ diagnostics, resolution floor
        dmin = shared_step.observe(y, par, indptr, aux, rtol, st, ist, fig[1])
        closest.refine_swarm(
            closest.STATE_ORDINARY, t_old, hp, y_old, Z, nomode, d1, par, fig, S_MIN_D, st, ist,
            csc,
        )  # fmt: skip
        shared_step.record_step(t, dmin, st, ist, buf_t, buf_d)
        if dmin < floor:
            shared_step.stop_below_floor(t, aux, st, ist)
            break
        ks = shared_step.speed_floor_agent(fig[1][1])
        if ks >= 0:
            shared_step.stop_at(t, ks, 3, st, ist)
            break
    st[S_T] = t
    if ist[I_STATUS] != 0:
        shared_step.flush_record(st, ist, buf_t, buf_d)
    return ist[I_STATUS]
