"""Compiled barrier-safe Radau IIA engine, ``method="radau-numba"``.

The same algorithm as the reference :func:`mobius_formation.sim.engines.radau.integrate_radau`
(scipy's Radau IIA of order 5 with the barrier rules of
:class:`~mobius_formation.sim.engines.radau.BarrierRadau`), with the whole step loop compiled
(:mod:`._radau_kernels`, driving the one step of the compiled engines, :mod:`._radau_step`):
right-hand side and analytic Jacobian from :mod:`._kernels` (the formulas of
:mod:`..compiled.model`), simplified Newton iterations with one real and one complex LU,
scipy's Jacobian-reuse logic, error estimate, step-size controller and collocation dense
output, and the per-step diagnostics of the engine contract
(:mod:`mobius_formation.sim.engines.base`).

For ``4N <= DENSE_MAX`` (``N <= 10``) the Newton matrices use the full Jacobian (dense LU, exactly
scipy's method; results agree with the reference to rounding-level differences amplified by
the flow).  For larger systems they use its block-diagonal part (per-agent 4x4 LUs, the graph
coupling entering through the residual only: an inexact simplified Newton method), so a step
costs ``O(N + |E|)``.  The converged collocation solution is the same either way; only the
Newton iteration counts (hence step-size decisions) may differ.

Python regains control every ``chunk`` accepted steps (progress bar, ``max_wall_time``).
Compiled code is cached on disk (numba ``cache=True``); see :func:`warm_up`.
"""

from __future__ import annotations

import time as _time

import numpy as np

from mobius_formation.model.compiled import model
from mobius_formation.model.compiled.params import pack_params
from mobius_formation.model.control import ControlLaw
from mobius_formation.sim.engines import _radau_kernels as radau_kernels
from mobius_formation.sim.engines._radau_step import lu_storage
from mobius_formation.sim.engines.base import (
    EngineOptions,
    EngineRun,
    chunk_size,
    drive,
    engine,
    read_run,
)
from mobius_formation.sim.engines.compiled import slots as sl

__all__ = ["integrate_radau_numba", "warm_up", "DENSE_MAX"]

#: Largest system size ``4N`` for which the full Jacobian is LU-factorised (N <= 10).  Above
#: it the block-diagonal Newton matrices are faster, with the same step counts (measured on
#: rings: ``bench/RESULTS.md``, "radau-numba: dense against block Newton").
DENSE_MAX = 40


#: The barrier's domain, for the message when the initial state is outside it.
_DOMAIN = "some D_k <= 0 or |s~_k| >= delta_S"

#: Step-record capacity (``EngineRun.step_t``); longer runs are decimated by pairs, keeping
#: the closest approach of each pair.
RECORD_CAPACITY = 1 << 16


@engine
def integrate_radau_numba(
    law: ControlLaw,
    plane: str,
    y0: np.ndarray,
    t_samples: np.ndarray,
    opts: EngineOptions,
    *,
    linear: str = "auto",
    chunk: int | None = None,
    record_capacity: int = RECORD_CAPACITY,
) -> EngineRun:
    """Barrier-safe Radau IIA (order 5), compiled.

    Parameters
    ----------
    law : ControlLaw
    plane : {"original", "transformed"}
    y0 : ndarray, shape (4N,)
        Initial state, normalised frame, agent-major.
    t_samples : ndarray, shape (S,)
        Output times [s], increasing, starting at 0.
    rtol, atol : float
        Local error tolerances (scipy's RMS norm; ``atol`` in normalised units).
    resolution_floor : float
        Stop with ``barrier_resolution_lost`` when ``min_k D_k/delta_T^2`` < this at an
        accepted step.
    progress : object with ``update(dt)`` or None
    max_wall_time : float or None
        [s] of wall time, checked every ``chunk`` accepted steps.
    stop : callable or None
        Stop with status ``interrupted`` when ``stop()`` is true (checked as
        ``max_wall_time``).
    linear : {"auto", "dense", "block"}
        Newton matrices from the full Jacobian (dense LU, ``O(N^3)``) or its block-diagonal
        part (``O(N)``); ``"auto"``: dense when ``4N <= DENSE_MAX``.
    chunk : int or None
        Accepted steps between returns to Python (default about ``2e5 / (N + |E|)``; only
        used with ``progress`` or ``max_wall_time``).
    record_capacity : int
        Capacity of the step record.

    Returns
    -------
    EngineRun
    """
    rtol, atol, resolution_floor, progress, max_wall_time, stop = opts
    wall0 = _time.perf_counter()
    y = np.array(y0, dtype=float)
    m = y.size
    n = m // 4
    if linear == "auto":
        dense = m <= DENSE_MAX
    elif linear in ("dense", "block"):
        dense = linear == "dense"
    else:
        raise ValueError(f"linear: expected 'auto', 'dense' or 'block', got {linear!r}")
    par = pack_params(law, plane)
    indptr = np.ascontiguousarray(law.graph.indptr, dtype=np.int64)
    indices = np.ascontiguousarray(law.graph.indices, dtype=np.int64)
    scenario = sl.Scenario(par, indptr, indices)
    tol = sl.Tolerances(rtol, atol, resolution_floor)
    ts = np.ascontiguousarray(t_samples, dtype=float)
    ys = np.empty((ts.size, m))
    st, ist = sl.new_state()
    buf_t = np.empty(record_capacity)
    buf_d = np.empty(record_capacity)
    record = sl.StepRecord(buf_t, buf_d)
    md = m if dense else 1
    nbk = 1 if dense else n
    work = radau_kernels.RadauWork(
        f=np.empty(m), jac=np.empty((n, model.NJAC)), Z=np.zeros((3, m)), y_old=np.zeros(m),
        J=np.zeros((md, md)), lu=lu_storage(md, md, nbk),
    )  # fmt: skip
    chunk = chunk_size(chunk, n, indices.size, progress, max_wall_time, stop)

    def advance():
        return radau_kernels.advance_radau(
            y, st, ist, scenario, tol, ts, ys, record, work, dense, chunk
        )

    status = drive(advance, st, 0.0, _DOMAIN, wall0, progress, max_wall_time, stop)
    n_out = int(ist[sl.I_N_OUT])
    nb = int(ist[sl.I_NBUF])
    run = EngineRun(status, ys[:n_out], n_out, buf_t[:nb].copy(), buf_d[:nb].copy())
    run.min_D_ratio = float(st[sl.S_MIN_D])
    read_run(run, st, ist)
    run.y_last = y.copy()
    run.info = {
        "method": "radau-numba",
        "rtol": rtol,
        "atol": atol,
        "scheme": "Radau IIA (3 stages, order 5), scipy's step control",
        "jacobian": "analytic, full (dense LU)"
        if dense
        else "analytic, block-diagonal 4x4 per agent (inexact Newton)",
        "rhs": "numba",
        "linear": "dense" if dense else "block",
        "n_rejected_error": int(ist[sl.I_N_REJ_ERROR]),
        "n_newton_failures": int(ist[sl.I_N_NEWTON_FAIL]),
        "record_stride": int(ist[sl.I_STRIDE]),
    }
    return run


def warm_up() -> float:
    """Compile (or load from the on-disk cache) the kernels; returns the seconds taken."""
    t0 = _time.perf_counter()
    from mobius_formation.sim.engines.base import warm_up_case

    law, y0, _ = warm_up_case()
    for lin in ("dense", "block"):
        integrate_radau_numba(law, "original", y0, np.array([0.0, 0.1]), linear=lin)
    return _time.perf_counter() - t0
