"""Compiled barrier-safe Rosenbrock-W engine (the default), ``method="rosenbrock"``.

The whole step loop runs in numba-compiled code (:mod:`._kernels`): right-hand side and
block-diagonal analytic Jacobian, ROS34PW2 (a 4-stage, order-3, L-stable, stiffly accurate
Rosenbrock-W method), per-agent 4x4 LU factorisations, graph coupling through CSR neighbour
lists, Hermite dense output and the per-step diagnostics of the engine contract
(:mod:`mobius_formation.engines.base`).  A step costs ``O(N + |E|)``.

Python regains control only every ``chunk`` step attempts, to update a progress bar and to
honour ``max_wall_time``.  Compiled code is cached on disk (numba ``cache=True``), so only
the first use after installation pays the JIT compilation (see :func:`warm_up`).
"""

from __future__ import annotations

import math
import time as _time

import numpy as np

from ..control import ControlLaw
from . import _kernels as kn
from .base import EngineRun
from .compiled.slots import read_stats

__all__ = ["integrate_rosenbrock", "warm_up"]

#: Step-record capacity (``EngineRun.step_t``); longer runs are decimated by pairs, keeping
#: the closest approach of each pair.
RECORD_CAPACITY = 1 << 16
#: Default Rosenbrock scheme (see ``_kernels.SCHEMES``).
DEFAULT_SCHEME = "rodas5p"


def _csr(law: ControlLaw) -> tuple[np.ndarray, np.ndarray]:
    g = law.graph
    return (
        np.ascontiguousarray(g.indptr, dtype=np.int64),
        np.ascontiguousarray(g.indices, dtype=np.int64),
    )


def integrate_rosenbrock(
    law: ControlLaw,
    plane: str,
    y0: np.ndarray,
    t_samples: np.ndarray,
    *,
    rtol: float = 1e-9,
    atol: float = 1e-12,
    resolution_floor: float = 1e-12,
    progress=None,
    max_wall_time: float | None = None,
    h_max: float = math.inf,
    chunk: int | None = None,
    record_capacity: int = RECORD_CAPACITY,
    margin_control: bool = False,
    scheme: str = DEFAULT_SCHEME,
) -> EngineRun:
    """Compiled engine: ROS34PW2 with the block-diagonal analytic Jacobian.

    Parameters
    ----------
    law : ControlLaw
    plane : {"original", "transformed"}
    y0 : ndarray, shape (4N,)
        Initial state, normalised frame, agent-major.
    t_samples : ndarray, shape (S,)
        Output times [s], increasing, starting at 0.
    rtol, atol : float
        Local error tolerances (RMS norm, as scipy's).  ROS34PW2 is of order 3, Radau IIA of
        order 5: at equal ``rtol`` this engine's global error is somewhat larger; see
        ``docs/performance.md`` for the tolerance giving a target error.
    resolution_floor : float
        Stop with ``barrier_resolution_lost`` when ``min_k D_k/delta_T^2`` < this.
    progress : object with ``update(dt)`` or None
    max_wall_time : float or None
        [s] of wall time, checked every ``chunk`` step attempts.
    h_max : float
        Largest step [s].
    chunk : int or None
        Step attempts between returns to Python (default: about 5e5 / (N + |E|)).
    record_capacity : int
        Capacity of the step record.

    Returns
    -------
    EngineRun
    """
    wall0 = _time.perf_counter()
    tg, ta, tc, tp = kn.scheme_arrays(scheme)
    y = np.array(y0, dtype=float)
    n = y.size // 4
    par = kn.pack_params(law, plane)
    indptr, indices = _csr(law)
    ts = np.ascontiguousarray(t_samples, dtype=float)
    ys = np.empty((ts.size, y.size))
    f = np.empty_like(y)
    jac = np.empty((n, 25))
    st = np.zeros(16)
    ist = np.zeros(16, dtype=np.int64)
    buf_t = np.empty(record_capacity)
    buf_d = np.empty(record_capacity)
    if chunk is None:
        chunk = max(200, int(5e5 / (n + indices.size)))
    if progress is None and max_wall_time is None:
        chunk = 0
    status_code = 0
    t_prev = 0.0
    status = None
    while True:
        status_code = kn.advance(
            y,
            f,
            jac,
            par,
            indptr,
            indices,
            ts,
            ys,
            rtol,
            atol,
            resolution_floor,
            st,
            ist,
            buf_t,
            buf_d,
            chunk,
            h_max,
            margin_control,
            tg,
            ta,
            tc,
            tp,
        )
        if progress is not None:
            progress.update(st[0] - t_prev)
            t_prev = st[0]
        if status_code != 0:
            break
        if max_wall_time is not None and _time.perf_counter() - wall0 > max_wall_time:
            status = "wall_time_exceeded"
            break
    if status_code == 4:
        raise ValueError(
            "initial state is outside the barrier's domain (some D_k <= 0 or |s~_k| >= delta_S)"
        )
    if status is None:
        status = kn.STATUS_NAMES[int(status_code)]
    n_out = int(ist[1])
    nb = int(ist[11])
    run = EngineRun(
        status=status,
        ys=ys[:n_out],
        n_out=n_out,
        step_t=buf_t[:nb].copy(),
        step_min_D=buf_d[:nb].copy(),
    )
    run.min_D_ratio, run.min_D_time, run.min_D_agent = float(st[3]), float(st[4]), int(ist[7])
    read_stats(run, st, ist)
    if status == "barrier_resolution_lost":
        run.stop_time, run.stop_agent = float(st[12]), int(ist[10])
    elif status == "wall_time_exceeded":
        run.stop_time = float(st[0])
    if status == "step_failed":
        run.message = f"step size underflow at t = {st[0]:.6g} s"
    run.info = {
        "method": "rosenbrock",
        "scheme": "ROS34PW2 (Rosenbrock-W, order 3(2), L-stable)",
        "jacobian": "analytic, block-diagonal 4x4 per agent",
        "rhs": "numba",
        "rtol": rtol,
        "atol": atol,
        "n_rejected_error": int(ist[14]),
        "record_stride": int(ist[12]),
    }
    return run


def warm_up() -> float:
    """Compile (or load from the on-disk cache) every kernel; returns the seconds taken."""
    t0 = _time.perf_counter()
    from .base import warm_up_case

    law, y0, _ = warm_up_case()
    integrate_rosenbrock(law, "original", y0, np.array([0.0, 0.1]))
    return _time.perf_counter() - t0
