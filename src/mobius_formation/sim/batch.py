"""Many independent scenarios in one call, in parallel over cores, streamed as they finish.

>>> from mobius_formation.sim.batch import simulate_batch, iter_batch     # doctest: +SKIP
>>> res = simulate_batch(problems, max_wall_per_scenario=60.0)        # doctest: +SKIP
>>> res.summaries[0]["min_D_ratio"], res.status                        # doctest: +SKIP
>>> for i, row in iter_batch(problems, max_wall=3600.0):               # doctest: +SKIP
...     save(i, row)                                                   # as each one finishes

Each scenario is one :func:`mobius_formation.simulate` call -- the same engine choice, the
same barrier-chart hand-over (:mod:`mobius_formation.sim.engines.handover`) and the same solver
defaults (:data:`mobius_formation.config.settings.DEFAULT_SOLVER`) -- run on a pool of threads (the
compiled engines release the GIL), so a batch scenario and a single run of the same problem
give the same numbers.  Results stream out as scenarios finish (:func:`iter_batch`, or the
``on_result`` callback of :func:`simulate_batch`), so one slow scenario holds only itself;
``max_wall_per_scenario`` and ``max_wall`` bound the time, and a scenario stopped by a limit
keeps what it computed (status ``wall_time_exceeded``, ``t_reached``).
"""

from __future__ import annotations

import math
import threading
import time as _time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np

from mobius_formation.config.settings import DEFAULT_SOLVER, SolverSettings
from mobius_formation.model.problem import Problem

__all__ = ["BatchResult", "BatchItem", "simulate_batch", "iter_batch", "NOT_STARTED"]

#: Status of a scenario that ``max_wall`` (or ``stop``) left no time to start.
NOT_STARTED = "not_started"


@dataclass
class BatchItem:
    """One finished scenario of a batch.

    Attributes
    ----------
    index : int
        Position in the input list.
    summary : dict
        The summary row (keys in :class:`BatchResult`).
    final_state : ndarray (N, 4)
        Physical ``x, y`` [m], ``v`` [m/s], ``theta`` [rad] at the last sample reached
        (NaN if the scenario did not start).
    t : ndarray (S,)
        Requested sample times [s].
    trajectory : ndarray (S, N, 4) or None
        Physical states at the sample times (``trajectories=True``); rows after the last
        sample reached are NaN.
    """

    index: int
    summary: dict
    final_state: np.ndarray
    t: np.ndarray
    trajectory: np.ndarray | None = None


@dataclass
class BatchResult:
    """Per-scenario outcomes of :func:`simulate_batch`, in the order of the input.

    Attributes
    ----------
    summaries : list of dict
        One per scenario: ``status`` (as :class:`~mobius_formation.SimulationResult`, or
        ``"not_started"``), ``success``, ``scenario``, ``method`` (the engine(s) used),
        ``t_reached`` [s] (where the integration stopped), ``t_last_sample`` [s] (the last
        sample reached; ``final_states`` are there), ``min_D_ratio`` (``min_k D_k/delta_T^2`` over
        every accepted step), ``min_log10_D_ratio``, ``max_E_ratio``, ``min_D_time`` [s],
        ``min_D_agent``, ``max_speed_error_ratio``, ``min_fence_clearance_m`` [m],
        ``min_fence_clearance_time`` [s], ``min_fence_clearance_agent``,
        ``min_pair_distance_m`` [m] (closest two agent centres over the samples; ``inf`` with
        one agent), ``min_pair_distance_time`` [s], ``min_pair_distance_pair`` (``[i, j]``
        or ``None``), ``V_initial``,
        ``V_final``, ``max_V_increase``, ``lyapunov_nonincreasing``, ``n_steps``,
        ``n_rejected_barrier``, ``n_rejected_error``, ``rhs_evaluations``, ``stop_time``,
        ``stop_agent``, ``stop_kind``, ``handoff_time`` (``None`` if no hand-over),
        ``final_order_parameter`` (``|q|``), ``final_max_orbit_error_m`` [m],
        ``time_to_converge`` [s] (``None`` if not converged or not yet known, as
        ``simulate``'s diagnostics), ``wall_time_s`` and ``message``.
    final_states : list of ndarray (N, 4)
        Physical ``x, y`` [m], ``v`` [m/s], ``theta`` [rad] at ``t_last_sample``.
    trajectories : list of ndarray (S, N, 4) or None
        Physical states at the sample times (only with ``trajectories=True``; rows after
        ``t_last_sample`` are NaN).
    t : list of ndarray (S,)
        Sample times of each scenario [s].
    wall_time_s : float
    """

    summaries: list[dict]
    final_states: list[np.ndarray]
    trajectories: list[np.ndarray] | None
    t: list[np.ndarray]
    wall_time_s: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def status(self) -> list[str]:
        """Status of each scenario."""
        return [s["status"] for s in self.summaries]

    def column(self, name: str) -> np.ndarray:
        """One summary field for all scenarios, as an array."""
        return np.array([s[name] for s in self.summaries])


def _row(problem: Problem, res) -> dict:
    """The summary row of one scenario's :class:`~mobius_formation.SimulationResult`."""
    d = res.diagnostics
    return {
        "status": res.status,
        "success": res.success,
        "scenario": problem.name,
        "method": res.engine.get("method"),
        "t_reached": float(res.stop_time)
        if res.stop_time is not None
        else float(res.t[-1] if res.t.size else 0.0),
        "t_last_sample": float(res.t[-1]) if res.t.size else 0.0,
        "min_D_ratio": d.min_D_ratio,
        "min_log10_D_ratio": d.min_log10_D_ratio,
        "max_E_ratio": d.max_E_ratio,
        "min_D_time": d.min_D_time,
        "min_D_agent": d.min_D_agent,
        "max_speed_error_ratio": d.max_speed_error_ratio,
        "min_fence_clearance_m": d.min_fence_clearance_m,
        "min_fence_clearance_time": d.min_fence_clearance_time,
        "min_fence_clearance_agent": d.min_fence_clearance_agent,
        "min_pair_distance_m": d.min_pair_distance_m,
        "min_pair_distance_time": d.min_pair_distance_time,
        "min_pair_distance_pair": d.min_pair_distance_pair,
        "V_initial": d.V_initial,
        "V_final": d.V_final,
        "max_V_increase": d.max_lyapunov_increase,
        "lyapunov_nonincreasing": d.lyapunov_nonincreasing,
        "n_steps": d.n_steps,
        "n_rejected_barrier": d.n_rejected_barrier,
        "n_rejected_error": int(res.engine.get("n_rejected_error", 0)),
        "rhs_evaluations": d.rhs_evaluations,
        "stop_time": res.stop_time,
        "stop_agent": res.stop_agent,
        "stop_kind": res.stop_kind,
        "handoff_time": None if d.handoff is None else d.handoff["t"],
        "final_order_parameter": d.final_order_parameter,
        "final_max_orbit_error_m": d.final_max_orbit_error_m,
        "time_to_converge": d.time_to_converge,
        "wall_time_s": d.wall_time_s,
        "message": res.message,
    }


def _empty_row(problem: Problem, status: str, message: str) -> dict:
    nan = math.nan
    return {
        "status": status,
        "success": False,
        "scenario": problem.name,
        "method": None,
        "t_reached": 0.0,
        "t_last_sample": nan,
        "min_D_ratio": nan,
        "min_log10_D_ratio": nan,
        "max_E_ratio": nan,
        "min_D_time": nan,
        "min_D_agent": -1,
        "max_speed_error_ratio": nan,
        "min_fence_clearance_m": nan,
        "min_fence_clearance_time": nan,
        "min_fence_clearance_agent": -1,
        "min_pair_distance_m": nan,
        "min_pair_distance_time": None,
        "min_pair_distance_pair": None,
        "V_initial": nan,
        "V_final": nan,
        "max_V_increase": nan,
        "lyapunov_nonincreasing": False,
        "n_steps": 0,
        "n_rejected_barrier": 0,
        "n_rejected_error": 0,
        "rhs_evaluations": 0,
        "stop_time": None,
        "stop_agent": None,
        "stop_kind": None,
        "handoff_time": None,
        "final_order_parameter": nan,
        "final_max_orbit_error_m": nan,
        "time_to_converge": None,
        "wall_time_s": 0.0,
        "message": message,
    }


def iter_batch(
    problems: list[Problem],
    *,
    settings: SolverSettings | None = None,
    method: str | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    resolution_floor: float | None = None,
    barrier_chart: bool | None = None,
    trajectories: bool = False,
    threads: int | None = None,
    max_wall_per_scenario: float | None = None,
    max_wall: float | None = None,
    stop: Callable[[], bool] | None = None,
    tolerance_check: bool = False,
) -> Iterator[BatchItem]:
    """Simulate independent problems in parallel; yield each as it finishes.

    Parameters
    ----------
    problems : list of Problem
    settings, method, rtol, atol, resolution_floor, barrier_chart
        As :func:`mobius_formation.simulate` (one set of defaults:
        :data:`mobius_formation.config.settings.DEFAULT_SOLVER`).
    trajectories : bool
        Also return the sampled trajectories (memory ``S * N * 4 * 8`` bytes per scenario).
    threads : int or None
        Scenarios run at once (default: numba's thread count, i.e. the cores).  Each
        scenario's own engine then runs on one thread.
    max_wall_per_scenario : float or None
        [s] of wall time for each scenario; a scenario over it stops with
        ``wall_time_exceeded`` and keeps what it computed.
    max_wall : float or None
        [s] for the whole batch: running scenarios stop with ``wall_time_exceeded`` at the
        deadline (keeping what they computed); scenarios not started by then are yielded with
        status ``"not_started"``.
    stop : callable or None
        When it returns true, running scenarios stop with ``interrupted`` and the others are
        yielded as ``"not_started"``.
    tolerance_check : bool
        Run every scenario again at 10x tighter ``rtol`` and ``atol`` and put
        :func:`mobius_formation.results.compare_runs` of the two into its row
        (``row["tolerance_check"]``: final-state differences and whether the verdicts agree),
        as ``mobius-formation run --tolerance-check`` does.  Doubles the cost at least.

    Yields
    ------
    BatchItem
        In order of completion (``item.index`` is the position in ``problems``).
    """
    import numba

    from mobius_formation.sim.engines.handover import check_method
    from mobius_formation.sim.simulate import simulate

    cfg = (settings or DEFAULT_SOLVER).replace(
        method=method,
        rtol=rtol,
        atol=atol,
        resolution_floor=resolution_floor,
        barrier_chart=barrier_chart,
    )
    for name, val in (("max_wall_per_scenario", max_wall_per_scenario), ("max_wall", max_wall)):
        if val is not None and not (isinstance(val, int | float) and val > 0):
            raise ValueError(f"{name}: must be a positive number of seconds, got {val!r}")
    if not isinstance(tolerance_check, bool):
        raise ValueError(f"tolerance_check: must be True or False, got {tolerance_check!r}")
    check_method(cfg)  # an unknown engine is the caller's error, not a scenario's failure
    workers = int(threads) if threads is not None else numba.get_num_threads()
    if workers < 1:
        raise ValueError(f"threads: must be a positive integer, got {threads!r}")
    deadline = None if max_wall is None else _time.perf_counter() + float(max_wall)
    halted = threading.Event()

    def halt() -> bool:
        if halted.is_set():
            return True
        if stop is not None and stop():
            halted.set()
            return True
        return False

    def one(i: int) -> BatchItem:
        p = problems[i]
        ts = np.linspace(0.0, p.t_final, p.samples)
        limit = max_wall_per_scenario
        if deadline is not None:
            left = deadline - _time.perf_counter()
            limit = left if limit is None else min(limit, left)
        if halt() or (limit is not None and limit <= 0):
            why = "stopped" if halted.is_set() else "the batch's max_wall was reached"
            row = _empty_row(p, NOT_STARTED, f"not started: {why}")
            traj = np.full((p.samples, p.n, 4), np.nan) if trajectories else None
            return BatchItem(i, row, np.full((p.n, 4), np.nan), ts, traj)
        numba.set_num_threads(1)  # per thread: the scenarios are the parallelism
        try:
            res = simulate(
                p, settings=cfg, check=False, progress=False, max_wall_time=limit, stop=halt
            )
        except ValueError as exc:  # e.g. an initial state outside the barrier's domain
            row = _empty_row(p, "step_failed", str(exc))
            traj = np.full((p.samples, p.n, 4), np.nan) if trajectories else None
            return BatchItem(i, row, np.full((p.n, 4), np.nan), ts, traj)
        phys = np.stack([res.x, res.y, res.v, res.theta], axis=-1)  # (T, N, 4)
        traj = None
        if trajectories:
            traj = np.full((p.samples, p.n, 4), np.nan)
            traj[: phys.shape[0]] = phys
        row = _row(p, res)
        if tolerance_check and not halt():
            from mobius_formation.results import compare_runs

            tight = cfg.replace(rtol=cfg.rtol / 10, atol=cfg.atol / 10)
            try:
                res2 = simulate(
                    p, settings=tight, check=False, progress=False, max_wall_time=limit, stop=halt
                )
                row["tolerance_check"] = compare_runs(res, res2)
            except ValueError as exc:  # the first run is kept whatever the rerun does
                row["tolerance_check"] = {"error": str(exc), "rtol": [cfg.rtol, tight.rtol]}
        return BatchItem(i, row, phys[-1].copy(), ts, traj)

    with ThreadPoolExecutor(max_workers=max(1, min(workers, len(problems) or 1))) as ex:
        pending = {ex.submit(one, i) for i in range(len(problems))}
        try:
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield fut.result()
        finally:  # the consumer stopped early (or an error): stop the rest quickly
            if pending:
                halted.set()
                for fut in pending:
                    fut.cancel()


def simulate_batch(
    problems: list[Problem],
    *,
    settings: SolverSettings | None = None,
    method: str | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    resolution_floor: float | None = None,
    barrier_chart: bool | None = None,
    trajectories: bool = False,
    threads: int | None = None,
    max_wall_per_scenario: float | None = None,
    max_wall: float | None = None,
    stop: Callable[[], bool] | None = None,
    on_result: Callable[[int, dict], None] | None = None,
    tolerance_check: bool = False,
) -> BatchResult:
    """Simulate independent problems in parallel (see :func:`iter_batch` for the
    parameters); ``on_result(index, summary_row)`` is called as each scenario finishes, so a
    caller can save results while the batch runs.

    Returns
    -------
    BatchResult
        In the order of ``problems``.
    """
    wall0 = _time.perf_counter()
    cfg = (settings or DEFAULT_SOLVER).replace(
        method=method,
        rtol=rtol,
        atol=atol,
        resolution_floor=resolution_floor,
        barrier_chart=barrier_chart,
    )
    n = len(problems)
    summaries: list[dict] = [None] * n  # type: ignore[list-item]
    finals: list[np.ndarray] = [None] * n  # type: ignore[list-item]
    trajs: list[np.ndarray] | None = [None] * n if trajectories else None  # type: ignore
    times: list[np.ndarray] = [None] * n  # type: ignore[list-item]
    for item in iter_batch(
        problems,
        settings=cfg,
        trajectories=trajectories,
        threads=threads,
        max_wall_per_scenario=max_wall_per_scenario,
        max_wall=max_wall,
        stop=stop,
        tolerance_check=tolerance_check,
    ):
        i = item.index
        summaries[i], finals[i], times[i] = item.summary, item.final_state, item.t
        if trajs is not None:
            trajs[i] = item.trajectory
        if on_result is not None:
            on_result(i, item.summary)
    return BatchResult(
        summaries,
        finals,
        trajs,
        times,
        _time.perf_counter() - wall0,
        dict(
            cfg.as_dict(),
            threads=threads,
            max_wall_per_scenario=max_wall_per_scenario,
            max_wall=max_wall,
        ),
    )
