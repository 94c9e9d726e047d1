"""The result of a run (:class:`SimulationResult`, :class:`Diagnostics`) and its files.

Result files: ``summary.json``, ``trajectory.csv``, ``steps.csv`` and the scenario as given.

``trajectory.csv`` is long format, one row per output time and agent, columns exactly
``t,agent,x,y,v,theta,u,omega,rho_x,rho_y,s,gamma``: physical frame for ``x..omega``
(m, m/s, rad, m/s^2, rad/s), transformed plane of the normalised frame for ``rho..gamma``;
``agent`` is 0-based.  ``steps.csv`` has one row per accepted integrator step:
``t,min_D_ratio`` (the barrier margin ``min_k D_k/delta_T^2`` over every accepted step).

Besides those, :func:`write_results` writes every sample in two self-describing formats:

``results.nc``
    NetCDF-3 (as xarray's ``scipy`` engine writes it, written with ``scipy.io`` directly): an
    ``xarray.Dataset`` with dims ``time`` x ``agent`` (and ``step`` for the per-step barrier
    margin); each variable carries ``units``, ``long_name`` and the paper's equation label;
    complex quantities are stored as two real variables (``rho_x``/``rho_y``,
    ``q_re``/``q_im``); the scenario and the summary are JSON strings in the global attributes
    ``scenario_json`` and ``summary_json``.
``results.mat``
    MATLAB v5 (``scipy.io.savemat``): the same variables as ``(T, N)`` / ``(T, 1)`` matrices,
    complex ``rho`` and ``q`` kept complex, plus ``units``, ``scenario_json``, ``summary_json``.

:func:`load_results` rebuilds the same :class:`SimulationResult` from a results folder, from
any of the formats.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    import xarray as xr

    from mobius_formation.model.problem import Problem

__all__ = [
    "SimulationResult",
    "Diagnostics",
    "TRAJECTORY_COLUMNS",
    "VARIABLES",
    "write_results",
    "write_netcdf",
    "write_mat",
    "RESULT_FILES",
    "load_results",
    "to_xarray",
    "to_pandas",
    "from_xarray",
    "trajectory_table",
    "json_safe",
    "error_actual_plane",
    "safety_headline",
    "log10_barrier_gap",
    "compare_runs",
]

TRAJECTORY_COLUMNS = (
    "t",
    "agent",
    "x",
    "y",
    "v",
    "theta",
    "u",
    "omega",
    "rho_x",
    "rho_y",
    "s",
    "gamma",
)


Status = Literal[
    "success", "barrier_resolution_lost", "step_failed", "wall_time_exceeded", "interrupted"
]


@dataclass
class Diagnostics:
    """What a run shows about its own trustworthiness (all over *every accepted step*).

    Attributes
    ----------
    max_E_ratio : float
        ``max_k |E_k| / delta_T``: closest approach to the barrier (``< 1`` always).
    min_D_ratio : float
        ``min_k D_k / delta_T^2 = 1 - |E_k|^2/delta_T^2`` (more resolution than the above).
    min_D_time, min_D_agent : float, int
        When and for which agent (0-based) ``min_D_ratio`` occurred.
    min_log10_D_ratio : float
        ``log10(min_D_ratio)``, exact even where ``min_D_ratio`` is below 1e-300.
    min_barrier_gap : float
        ``1 - max |E_k|/delta_T`` (closest approach as a relative gap, without cancellation).
    chart_switches : list of dict
        Barrier-chart entries and exits (time, agent, margin), if the chart engine ran.
    handoff : dict or None
        Where a run was handed over to the barrier-chart engine.
    min_fence_clearance_m : float
        Smallest distance to ``C'`` [m] (positive: inside the permitted region).
    min_fence_clearance_time, min_fence_clearance_agent : float, int
    max_speed_error_ratio : float
        ``max_k |s~_k| / delta_S`` (``< 1`` always).
    lyapunov_nonincreasing : bool
        ``V`` never increased between accepted steps by more than ``lyapunov_tolerance``
        (at a hand-over to the barrier chart, plus the rounding of the first engine's ``V``
        there, ``2 eps kappa1 sum_k delta_T^2/D_k``; both are in ``handoff``).
    max_lyapunov_increase : float
        Largest increase of ``V`` between consecutive accepted steps (0 if none).
    lyapunov_tolerance : float
    V_initial, V_final : float
    final_order_parameter : float
        ``|q|`` at the last sample.
    final_max_orbit_error_m : float
        ``max_k | |p_k - c_d| - r_d |`` at the last sample [m].
    final_max_error_e_m : float
        ``max_k |e_k|`` (``error_primary``, physical) at the last sample [m].
    time_to_converge : float or None
        First sample time from which, at every later sample to the end of the run, the orbit
        error is at most ``orbit_tol_m`` and ``|q|`` within ``q_tol`` of its target (1 or 0),
        reported only when that has held for at least one orbit period ``2 pi |sigma| / s_d``
        (:func:`mobius_formation.analysis.convergence.time_to_converge`); ``None`` otherwise.
    convergence_note : str
        Why ``time_to_converge`` is ``None`` (not converged, or not yet known); empty if known.
    n_steps, n_rejected_barrier : int
        Accepted steps; trial steps rejected because they left the barrier's domain.
    rhs_evaluations, jacobian_evaluations, lu_decompositions : int
    wall_time_s : float
    """

    max_E_ratio: float = 0.0
    min_D_ratio: float = 1.0
    min_D_time: float = 0.0
    min_D_agent: int = 0
    min_fence_clearance_m: float = math.inf
    min_fence_clearance_time: float = 0.0
    min_fence_clearance_agent: int = 0
    max_speed_error_ratio: float = 0.0
    lyapunov_nonincreasing: bool = True
    max_lyapunov_increase: float = 0.0
    lyapunov_tolerance: float = 0.0
    V_initial: float = math.nan
    V_final: float = math.nan
    final_order_parameter: float = math.nan
    final_max_orbit_error_m: float = math.nan
    final_max_error_e_m: float = math.nan
    time_to_converge: float | None = None
    convergence_note: str = ""
    orbit_tol_m: float = 0.0
    q_tol: float = 0.0
    min_log10_D_ratio: float = 0.0
    min_barrier_gap: float = 1.0
    chart_switches: list = field(default_factory=list)
    handoff: dict | None = None
    n_steps: int = 0
    n_rejected_barrier: int = 0
    rhs_evaluations: int = 0
    jacobian_evaluations: int = 0
    lu_decompositions: int = 0
    wall_time_s: float = 0.0


@dataclass
class SimulationResult:
    """Outcome of :func:`simulate` (modelled on ``scipy.integrate.solve_ivp``'s result).

    Sample arrays are time-major, shape ``(T,)`` or ``(T, N)``; ``T`` is the number of
    samples reached (fewer than requested if the run stopped early).

    Attributes
    ----------
    status : {"success", "barrier_resolution_lost", "step_failed", "wall_time_exceeded"}
    success : bool
        ``status == "success"``: ``t_final`` reached.
    message : str
        Human-readable account, including the closest approach to the barrier.
    problem : Problem
    t : ndarray (T,)
        Sample times [s].
    x, y, v, theta, u, omega : ndarray (T, N)
        Physical frame: metres, m/s, rad, m/s^2, rad/s.
    rho, s, gamma, nu, Omega : ndarray (T, N)
        Transformed plane of the normalised frame (``rho`` complex).
    E_abs : ndarray (T, N)
        ``|E_k|`` (``error_transformed_plane``).
    barrier_gap : ndarray (T, N)
        ``1 - |E_k|/delta_T``, from the barrier chart where an agent was in it (so it keeps
        its relative precision far below 1e-16), else from ``E_abs``.
    step_t, step_min_D_ratio, step_log_D_ratio : ndarray
        Every accepted step: time, ``min_k D_k/delta_T^2`` and its natural log.
    V : ndarray (T,)
        Lyapunov function (``V_s`` or ``V_b``).
    q : ndarray (T,)
        Phase-shifted order parameter (complex).
    diagnostics : Diagnostics
    stop_time, stop_agent : float or None, int or None
        Where a ``barrier_resolution_lost`` stop happened.
    engine : dict
        Method and tolerances used.
    """

    status: Status
    message: str
    problem: Problem
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    omega: np.ndarray
    rho: np.ndarray
    s: np.ndarray
    gamma: np.ndarray
    nu: np.ndarray
    Omega: np.ndarray
    E_abs: np.ndarray
    V: np.ndarray
    q: np.ndarray
    diagnostics: Diagnostics
    engine: dict = field(default_factory=dict)
    stop_time: float | None = None
    stop_agent: int | None = None
    step_t: np.ndarray | None = None
    step_min_D_ratio: np.ndarray | None = None
    step_log_D_ratio: np.ndarray | None = None
    barrier_gap: np.ndarray | None = None
    tolerance_check: dict | None = None

    @property
    def success(self) -> bool:
        return self.status == "success"

    def to_xarray(self):
        """The samples as an ``xarray.Dataset`` (dims ``time`` x ``agent``, with units)."""
        return to_xarray(self)

    def to_pandas(self):
        """The samples as a long-format ``pandas.DataFrame`` (columns of trajectory.csv)."""
        return to_pandas(self)

    def summary(self) -> dict[str, Any]:
        """Plain-data summary (the content of ``summary.json``)."""
        d = self.diagnostics
        geom = self.problem.geometry
        out = {
            "status": self.status,
            "success": self.success,
            "message": self.message,
            "safety": safety_headline(d),
            "scenario": self.problem.name,
            "n_agents": self.problem.n,
            "pattern": self.problem.pattern,
            "plane": self.problem.plane,
            "alpha": geom.alpha,
            "sigma": geom.sigma,
            "lambda": geom.lam,
            "mu": geom.mu,
            "delta_T": geom.delta_T,
            "t_final": self.problem.t_final,
            "t_reached": float(self.t[-1]) if self.t.size else 0.0,
            "stop_time": self.stop_time,
            "stop_agent": self.stop_agent,
            "max_E_ratio": d.max_E_ratio,
            "min_D_ratio": d.min_D_ratio,
            "min_D_time": d.min_D_time,
            "min_D_agent": d.min_D_agent,
            "min_log10_D_ratio": d.min_log10_D_ratio,
            "min_barrier_gap": d.min_barrier_gap,
            "chart_switches": d.chart_switches,
            "handoff": d.handoff,
            "max_speed_error_ratio": d.max_speed_error_ratio,
            "min_fence_clearance_m": d.min_fence_clearance_m,
            "min_fence_clearance_time": d.min_fence_clearance_time,
            "min_fence_clearance_agent": d.min_fence_clearance_agent,
            "lyapunov_nonincreasing": d.lyapunov_nonincreasing,
            "max_lyapunov_increase": d.max_lyapunov_increase,
            "lyapunov_tolerance": d.lyapunov_tolerance,
            "V_initial": d.V_initial,
            "V_final": d.V_final,
            "final_order_parameter": d.final_order_parameter,
            "final_max_orbit_error_m": d.final_max_orbit_error_m,
            "final_max_error_e_m": d.final_max_error_e_m,
            "time_to_converge": d.time_to_converge,
            "convergence_note": d.convergence_note,
            "convergence_criteria": {"orbit_tol_m": d.orbit_tol_m, "q_tol": d.q_tol},
            "n_steps": d.n_steps,
            "n_rejected_barrier": d.n_rejected_barrier,
            "rhs_evaluations": d.rhs_evaluations,
            "jacobian_evaluations": d.jacobian_evaluations,
            "lu_decompositions": d.lu_decompositions,
            "wall_time_s": d.wall_time_s,
            "engine": self.engine,
        }
        if self.tolerance_check is not None:
            out["tolerance_check"] = self.tolerance_check
        return out


def log10_barrier_gap(log10_D_ratio: float) -> float:
    """``log10(1 - |E|/delta_T)`` from ``log10(D/delta_T^2)``, exact at any depth.

    ``1 - |E|/delta_T = d / (1 + sqrt(1 - d))`` with ``d = D/delta_T^2`` (no cancellation);
    in logs ``log10 d - log10(1 + sqrt(1 - d))``, finite also where ``d`` underflows.
    """
    d = 10.0**log10_D_ratio
    return log10_D_ratio - math.log10(1.0 + math.sqrt(max(0.0, 1.0 - d)))


def safety_headline(d: Diagnostics) -> dict[str, Any]:
    """The closest approach to the barrier, as the figures that keep their precision.

    ``barrier_gap`` = ``min_k 1 - |E_k|/delta_T`` and ``log10_D_ratio`` =
    ``log10 min_k D_k/delta_T^2`` over every accepted step, with ``log10_barrier_gap`` exact
    where the gap underflows.  (``max_E_ratio`` = ``1 - barrier_gap`` rounds to exactly 1.0
    once the gap is below 1.1e-16, so it cannot serve as the safety figure.)
    """
    return {
        "barrier_gap": d.min_barrier_gap,
        "log10_barrier_gap": log10_barrier_gap(d.min_log10_D_ratio),
        "log10_D_ratio": d.min_log10_D_ratio,
        "agent": d.min_D_agent,
        "time": d.min_D_time,
        "max_speed_error_ratio": d.max_speed_error_ratio,
        "min_fence_clearance_m": d.min_fence_clearance_m,
    }


def json_safe(obj: Any, problems: list[str] | None = None, _path: str = "$") -> Any:
    """Plain JSON data of ``obj``, total: never raises.

    numpy scalars and arrays become numbers and lists, non-finite floats ``None``, complex
    numbers ``[re, im]``, dataclasses their fields, paths and enums their text or value.  Any
    other object becomes ``None``, and its dotted place (``$.engine.first_engine.modes``) and
    type are appended to ``problems`` when given (:func:`write_results` reports them in
    ``manifest.json`` as ``unwritable_fields``): a field that cannot be written never costs
    the rest of a finished result.
    """
    if obj is None or isinstance(obj, str | bool | int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v, problems, f"{_path}.{k}") for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v, problems, f"{_path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist(), problems, _path)
    if isinstance(obj, np.generic):
        return json_safe(obj.item(), problems, _path)
    if isinstance(obj, complex):
        return [json_safe(obj.real), json_safe(obj.imag)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
        return json_safe(fields, problems, _path)
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, enum.Enum):
        return json_safe(obj.value, problems, _path)
    if problems is not None:
        problems.append(f"{_path}: {type(obj).__name__} is not plain data; written as null")
    return None


def trajectory_table(res: SimulationResult) -> np.ndarray:
    """The long-format table of ``trajectory.csv`` as an array, shape ``(T*N, 12)``."""
    T, n = res.x.shape
    cols = [
        np.repeat(res.t, n),
        np.tile(np.arange(n), T),
        res.x.ravel(),
        res.y.ravel(),
        res.v.ravel(),
        res.theta.ravel(),
        res.u.ravel(),
        res.omega.ravel(),
        res.rho.real.ravel(),
        res.rho.imag.ravel(),
        res.s.ravel(),
        res.gamma.ravel(),
    ]
    return np.column_stack(cols)


#: Per-variable metadata: ``name -> (dims, units, long_name, paper equation label)``.
#: Physical-frame quantities are in SI units; transformed-plane quantities live in the
#: normalised frame (orbit radius 1), where lengths are dimensionless and speeds are 1/s.
VARIABLES: dict[str, tuple[tuple[str, ...], str, str, str]] = {
    "x": (("time", "agent"), "m", "position x (physical frame)", "position_actual_plane"),
    "y": (("time", "agent"), "m", "position y (physical frame)", "position_actual_plane"),
    "v": (("time", "agent"), "m s-1", "speed v_k (physical frame)", "model_actual_plane"),
    "theta": (
        ("time", "agent"),
        "rad",
        "heading theta_k (physical frame, unwrapped)",
        "model_actual_plane",
    ),
    "u": (
        ("time", "agent"),
        "m s-2",
        "acceleration control u_k (physical frame)",
        "u_k_original_plane",
    ),
    "omega": (("time", "agent"), "rad s-1", "turn-rate control omega_k", "omega_k_original_plane"),
    "rho_x": (
        ("time", "agent"),
        "1",
        "Re rho_k, transformed plane (normalised frame)",
        "position_transformed_plane",
    ),
    "rho_y": (
        ("time", "agent"),
        "1",
        "Im rho_k, transformed plane (normalised frame)",
        "position_transformed_plane",
    ),
    "s": (("time", "agent"), "s-1", "speed s_k, transformed plane (normalised frame)", "s_k"),
    "gamma": (
        ("time", "agent"),
        "rad",
        "heading gamma_k, transformed plane (unwrapped)",
        "gamma_k",
    ),
    "nu": (
        ("time", "agent"),
        "s-2",
        "speed control nu_k, transformed plane",
        "velocity_control_transformed_plane",
    ),
    "Omega": (
        ("time", "agent"),
        "rad s-1",
        "turn-rate control Omega_k, transformed plane",
        "curvature_control_transformed_plane",
    ),
    "E_abs": (
        ("time", "agent"),
        "1",
        "|E_k|, position error in the transformed plane",
        "error_transformed_plane",
    ),
    "barrier_gap": (
        ("time", "agent"),
        "1",
        "barrier margin 1 - |E_k|/delta_T (full relative precision, also far below 1e-16)",
        "error_transformed_plane",
    ),
    "V": (("time",), "1", "Lyapunov function V_s or V_b", "V_s / V_b"),
    "q_re": (("time",), "1", "Re q, phase-shifted order parameter", "shifted_order_parameter"),
    "q_im": (("time",), "1", "Im q, phase-shifted order parameter", "shifted_order_parameter"),
}
_STEP_UNITS = {"step_t": "s", "step_min_D_ratio": "1"}


def _full_summary(res: SimulationResult) -> dict[str, Any]:
    """``res.summary()`` plus what is needed to rebuild the problem without scenario.json."""
    pr = res.problem
    summary = res.summary()
    summary["diagnostics"] = dataclasses.asdict(res.diagnostics)
    summary["samples"] = pr.samples
    summary["allow_noncirculant_balancing"] = pr.allow_noncirculant_balancing
    summary["geometry"] = pr.geometry.summary()
    summary["graph"] = pr.graph.summary()
    summary["gains"] = {
        k: getattr(pr.gains, k) for k in ("s_d", "delta_S", "kappa1", "kappa2", "K")
    }
    summary["initial_state"] = {
        k: getattr(pr.initial, k).tolist() for k in ("x", "y", "v", "theta")
    }
    summary["units"] = {
        "x": "m",
        "y": "m",
        "v": "m/s",
        "theta": "rad",
        "u": "m/s^2",
        "omega": "rad/s",
        "rho": "normalised",
        "s": "normalised 1/s",
        "gamma": "rad",
        "t": "s",
    }
    return summary


#: Files a results folder may hold (``manifest.json`` lists those written).
RESULT_FILES = (
    "summary.json",
    "scenario.json",
    "trajectory.csv",
    "steps.csv",
    "results.nc",
    "results.mat",
)


def write_results(
    res: SimulationResult, out_dir: str | Path, *, overwrite: bool = False
) -> dict[str, Path]:
    """Write the result files of one run into ``out_dir``, atomically.

    Files: ``summary.json``, ``scenario.json``, ``trajectory.csv``, ``steps.csv`` (when the
    engine recorded steps), ``results.nc`` (NetCDF-3), ``results.mat`` (MATLAB v5) and
    ``manifest.json`` (every file's size and SHA-256, the package and folder format versions);
    see the module docstring for their content.  They are written into a temporary folder
    beside ``out_dir`` and put in place by one rename only when complete
    (:func:`mobius_formation.results.atomic.atomic_folder`): an error or a kill while writing leaves
    ``out_dir`` as it was.

    Writing a finished result never fails for want of one field or one file: a value that is
    not plain data is written as ``null`` and named in ``manifest.json``'s
    ``unwritable_fields``; a file whose writer raises (anything but ``OSError``, which means
    the disk and propagates) is left out and named with the error in ``write_failures``, and
    every other file is written.  ``summary.json`` follows ``SUMMARY_SCHEMA``
    (:mod:`mobius_formation.results.schema`).

    Parameters
    ----------
    res : SimulationResult
    out_dir : str or Path
        Target folder; created (with its parents) if missing.  Must be missing or empty
        unless ``overwrite``.
    overwrite : bool
        Replace an existing results folder as a whole (figures and any other files in it
        included).

    Returns
    -------
    dict of str to Path
        The paths written (in ``out_dir``), by name.

    Raises
    ------
    mobius_formation.results.atomic.ResultsFolderError
        ``out_dir`` cannot be written (checked before anything is written; see
        :func:`mobius_formation.results.atomic.check_output_folder`).
    """
    from mobius_formation.results.atomic import atomic_folder

    out = Path(out_dir)
    names: dict[str, str] = {}
    unwritable: list[str] = []
    failures: list[dict[str, str]] = []
    extra: dict[str, Any] = {"status": res.status, "scenario": getattr(res.problem, "name", "")}

    def attempt(key: str, name: str, write) -> None:
        # a file that cannot be written (a bug, never the disk: OSError propagates) costs
        # only itself; the rest of a finished result is written and the failure reported
        try:
            write()
        except OSError:
            raise
        except Exception as exc:  # noqa: BLE001 -- reported in manifest.json, not lost
            failures.append({"file": name, "error": f"{type(exc).__name__}: {exc}"})
            with contextlib.suppress(OSError):
                (tmp / name).unlink(missing_ok=True)
        else:
            names[key] = name

    with atomic_folder(out, overwrite, extra) as tmp:

        def summary_file() -> None:
            summary = json_safe(_full_summary(res), unwritable)
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

        def scenario_file() -> None:
            scen = json_safe(res.problem.source or {}, unwritable, "$scenario")
            (tmp / "scenario.json").write_text(json.dumps(scen, indent=2) + "\n")

        def trajectory_file() -> None:
            np.savetxt(
                tmp / "trajectory.csv",
                trajectory_table(res),
                delimiter=",",
                header=",".join(TRAJECTORY_COLUMNS),
                comments="",
                fmt=["%.10g", "%d"] + ["%.17g"] * 10,
            )

        def steps_file() -> None:
            np.savetxt(
                tmp / "steps.csv",
                np.column_stack([res.step_t, res.step_min_D_ratio]),
                delimiter=",",
                header="t,min_D_ratio",
                comments="",
                fmt="%.17g",
            )

        attempt("summary", "summary.json", summary_file)
        attempt("scenario", "scenario.json", scenario_file)
        attempt("trajectory", "trajectory.csv", trajectory_file)
        if res.step_t is not None:
            attempt("steps", "steps.csv", steps_file)
        attempt("netcdf", "results.nc", lambda: write_netcdf(res, tmp / "results.nc"))
        attempt("mat", "results.mat", lambda: write_mat(res, tmp / "results.mat"))
        if unwritable:
            extra["unwritable_fields"] = sorted(set(unwritable))
        if failures:
            extra["write_failures"] = failures
    names["manifest"] = "manifest.json"
    return {k: out / v for k, v in names.items()}


# ---------------------------------------------------------------------------- derived data
def error_actual_plane(res: SimulationResult) -> np.ndarray:
    """Position error ``e_k`` of ``error_primary`` in the physical frame [m], complex (T, N).

    ``e_k = (p_k - c_d) + i r_d e^{i theta_k}`` for anticlockwise motion (``-`` for clockwise);
    in the normalised frame this is ``error_actual_plane`` (``e_k = r_k +- i e^{i theta_k}``)
    scaled by ``r_d``.  ``e_k -> 0`` means agent ``k`` is on the orbit ``C`` moving the right way.
    """
    geom = res.problem.geometry
    sign = 1.0 if geom.direction == "ccw" else -1.0
    p = res.x + 1j * res.y
    return (p - geom.orbit_center) + sign * 1j * geom.orbit_radius * np.exp(1j * res.theta)


_RESULT_FIELDS = {f.name for f in dataclasses.fields(SimulationResult)}


def _barrier_gap(res: SimulationResult) -> np.ndarray:
    """``1 - |E_k|/delta_T`` (T, N): the engine's precise value when it has one."""
    gap = getattr(res, "barrier_gap", None)
    if gap is None:
        gap = 1.0 - np.asarray(res.E_abs) / res.problem.geometry.delta_T
    return np.asarray(gap, dtype=float)


def _step_log_D(res: SimulationResult) -> np.ndarray:
    """``ln(min_k D_k/delta_T^2)`` at every accepted step."""
    v = getattr(res, "step_log_D_ratio", None)
    if v is None:
        v = np.log(np.maximum(np.asarray(res.step_min_D_ratio, dtype=float), 1e-320))
    return np.asarray(v, dtype=float)


# ---------------------------------------------------------------------------- xarray / pandas
def _attr_safe(v: Any) -> Any:
    """NetCDF-3 attributes take strings and numbers only."""
    if isinstance(v, bool):
        return int(v)
    if v is None:
        return "none"
    if isinstance(v, int | float | str):
        return v
    return json.dumps(json_safe(v))


#: One variable of the results dataset: (dims, values, attributes).
_Part = tuple[tuple[str, ...], np.ndarray, dict[str, Any]]


def _dataset_parts(
    res: SimulationResult,
) -> tuple[dict[str, _Part], dict[str, _Part], dict[str, Any]]:
    """The content of :func:`to_xarray` and ``results.nc`` as plain numpy and dicts.

    Returns ``(data_vars, coords, attrs)``: variables and coordinates by name, each
    ``(dims, values, attrs)``; the global attributes already made NetCDF-3 safe
    (:func:`_attr_safe`).  One description for both consumers, so that the file written
    without xarray (:func:`write_netcdf`) and the in-memory dataset cannot drift apart.
    """
    T, n = res.x.shape
    data = {
        "x": res.x,
        "y": res.y,
        "v": res.v,
        "theta": res.theta,
        "u": res.u,
        "omega": res.omega,
        "rho_x": res.rho.real,
        "rho_y": res.rho.imag,
        "s": res.s,
        "gamma": res.gamma,
        "nu": res.nu,
        "Omega": res.Omega,
        "E_abs": res.E_abs,
        "barrier_gap": _barrier_gap(res),
        "V": res.V,
        "q_re": res.q.real,
        "q_im": res.q.imag,
    }
    dvars: dict[str, _Part] = {}
    for name, arr in data.items():
        dims, units, long_name, label = VARIABLES[name]
        dvars[name] = (
            tuple(dims),
            np.asarray(arr, dtype=float),
            {"units": units, "long_name": long_name, "paper_equation": label},
        )
    if res.step_t is not None:
        dvars["step_t"] = (
            ("step",),
            np.asarray(res.step_t, dtype=float),
            {"units": "s", "long_name": "time of each accepted integrator step"},
        )
        dvars["step_min_D_ratio"] = (
            ("step",),
            np.asarray(res.step_min_D_ratio, dtype=float),
            {
                "units": "1",
                "long_name": "barrier margin min_k D_k / delta_T^2 at each "
                "accepted step (D_k = delta_T^2 - |E_k|^2)",
                "paper_equation": "blf",
            },
        )
        dvars["step_log_D_ratio"] = (
            ("step",),
            np.asarray(_step_log_D(res), dtype=float),
            {
                "units": "1",
                "long_name": "natural log of step_min_D_ratio (exact also below 1e-308)",
                "paper_equation": "blf",
            },
        )
    coords: dict[str, _Part] = {
        "time": (("time",), np.asarray(res.t, dtype=float), {"units": "s", "long_name": "time"}),
        "agent": (
            ("agent",),
            np.arange(n, dtype=np.int32),
            {"long_name": "agent index (0-based; the paper's k = agent + 1)"},
        ),
    }
    geom = res.problem.geometry
    attrs = {
        "title": f"mobius-formation result: {res.problem.name}",
        "scenario": res.problem.name,
        "status": res.status,
        "message": res.message,
        "pattern": res.problem.pattern,
        "plane": res.problem.plane,
        "stop_time": res.stop_time,
        "stop_agent": res.stop_agent,
        "delta_T": geom.delta_T,
        "sigma": geom.sigma,
        "alpha": geom.alpha,
        "orbit_radius_m": geom.orbit_radius,
        "fence_radius_m": geom.fence_radius,
        "scenario_json": res.problem.source or {},
        "summary_json": _full_summary(res),
        "Conventions": "CF-1.8 (units strings per UDUNITS)",
    }
    return dvars, coords, {k: _attr_safe(v) for k, v in attrs.items()}


def to_xarray(res: SimulationResult) -> xr.Dataset:
    """The samples as an :class:`xarray.Dataset`.

    Dims ``time`` (T) and ``agent`` (N, 0-based), plus ``step`` for the barrier margin at
    every accepted integrator step (``step_t`` [s], ``step_min_D_ratio`` =
    ``min_k D_k / delta_T^2``).  Variables and their units are listed in :data:`VARIABLES`
    (complex ``rho`` and ``q`` as two real variables each).  Global attributes: scenario
    name, status, message, stop time/agent, ``scenario_json`` (the scenario as given) and
    ``summary_json`` (the content of ``summary.json``), and the main geometry numbers.
    """
    import xarray as xr

    dvars, coords, attrs = _dataset_parts(res)
    return xr.Dataset(
        {k: xr.Variable(*v) for k, v in dvars.items()},
        coords={k: xr.Variable(*v) for k, v in coords.items()},
        attrs=attrs,
    )


def to_pandas(res: SimulationResult) -> pd.DataFrame:
    """The samples as a long-format :class:`pandas.DataFrame`, one row per time and agent.

    Columns: exactly those of ``trajectory.csv`` (:data:`TRAJECTORY_COLUMNS`) first, then the
    transformed-plane controls and error ``nu``, ``Omega``, ``E_abs`` and the barrier margin
    ``barrier_gap`` = ``1 - |E_k|/delta_T``.  Units as in
    :data:`VARIABLES`; ``agent`` is 0-based.
    """
    import pandas as pd

    df = pd.DataFrame(trajectory_table(res), columns=list(TRAJECTORY_COLUMNS))
    df["agent"] = df["agent"].astype(int)
    df["nu"] = res.nu.ravel()
    df["Omega"] = res.Omega.ravel()
    df["E_abs"] = res.E_abs.ravel()
    df["barrier_gap"] = _barrier_gap(res).ravel()
    return df


def _nc3_attr(value: Any) -> Any:
    """An attribute value as NetCDF-3 stores it (what xarray's ``scipy`` engine writes).

    Strings as UTF-8 bytes (type ``NC_CHAR``); numbers as 1-d arrays, Python and 64-bit
    integers as ``int32`` (refused when out of range, as xarray does), floats as ``float64``.
    """
    if isinstance(value, bytes):
        return value
    if isinstance(value, str):
        return value.encode("utf-8")
    arr = np.atleast_1d(np.asarray(value))
    if arr.dtype.kind in "iub":
        cast = arr.astype(np.int32)
        if not np.array_equal(cast, arr):
            raise ValueError(f"attribute value {value!r} does not fit a NetCDF-3 int32")
        arr = cast
    elif arr.dtype.kind == "f":
        arr = arr.astype(np.float64)
    else:  # pragma: no cover - _attr_safe leaves only strings and numbers
        raise TypeError(f"attribute value {value!r} is neither a string nor a number")
    return arr


def write_netcdf(res: SimulationResult, path: str | Path) -> Path:
    """Write :func:`to_xarray` as NetCDF-3 (64-bit offset), without importing xarray.

    The file is what ``to_xarray(res).to_netcdf(path, engine="scipy",
    format="NETCDF3_64BIT")`` writes, written with :class:`scipy.io.netcdf_file` directly
    (importing xarray, pandas and dask's scheduler lookup cost more than a second of every
    ``mobius-formation run``): the same dimensions, variables (big-endian ``float64``; the
    ``agent`` coordinate ``int32``), attributes and global attributes, and xarray's CF
    default ``_FillValue = NaN`` on every floating-point variable.  ``xarray.open_dataset``
    reads it back as :func:`to_xarray` (``tests/test_results.py`` checks both, against a
    file written by xarray itself).
    """
    from scipy.io import netcdf_file

    path = Path(path)
    dvars, coords, attrs = _dataset_parts(res)
    variables = {**dvars, **coords}  # xarray's order (scipy then sorts by shape)
    sizes: dict[str, int] = {}
    for dims, values, _ in variables.values():
        for d, size in zip(dims, values.shape, strict=True):
            if sizes.setdefault(d, size) != size:
                raise ValueError(f"dimension {d!r} has sizes {sizes[d]} and {size}")
    with netcdf_file(path, "w", version=2, mmap=False) as f:
        for d in ("time", "agent", "step"):
            if d in sizes:
                f.createDimension(d, sizes.pop(d))
        for d, size in sizes.items():  # pragma: no cover - no other dimension today
            f.createDimension(d, size)
        for k, v in attrs.items():
            setattr(f, k, _nc3_attr(v))
        for name, (dims, values, vattrs) in variables.items():
            var = f.createVariable(name, values.dtype, dims)
            for k, v in vattrs.items():
                setattr(var, k, _nc3_attr(v))
            if values.dtype.kind == "f":
                var._FillValue = np.atleast_1d(np.float64(np.nan))
            if var.isrec:  # a dimension of length 0 is NetCDF-3's record dimension
                var[:] = values
            else:
                var[...] = values
    return path


def write_mat(res: SimulationResult, path: str | Path) -> Path:
    """Write the samples as a MATLAB v5 ``.mat`` file (``scipy.io.savemat``).

    Matrices ``time`` (T x 1) [s]; ``x, y, v, theta, u, omega, s, gamma, nu, Omega, E_abs,
    barrier_gap`` (T x N); ``rho`` (T x N, complex); ``V`` (T x 1); ``q`` (T x 1, complex);
    ``step_t``, ``step_min_D_ratio``, ``step_log_D_ratio`` (S x 1); the struct ``units``
    (``units.x`` is ``'m'``, one field per variable); strings ``scenario_json``,
    ``summary_json``, ``status``, ``message``; written uncompressed.  (Files before format 2
    named the time ``t`` and stored ``units`` as a JSON string; :func:`load_results` reads
    both.)
    """
    from scipy.io import savemat

    path = Path(path)
    d: dict[str, Any] = {"time": np.asarray(res.t, dtype=float)}
    for name in ("x", "y", "v", "theta", "u", "omega", "s", "gamma", "nu", "Omega", "E_abs"):
        d[name] = np.asarray(getattr(res, name), dtype=float)
    d["rho"] = np.asarray(res.rho, dtype=complex)
    d["barrier_gap"] = np.asarray(_barrier_gap(res), dtype=float)
    d["V"] = np.asarray(res.V, dtype=float)
    d["q"] = np.asarray(res.q, dtype=complex)
    if res.step_t is not None:
        d["step_t"] = np.asarray(res.step_t, dtype=float)
        d["step_min_D_ratio"] = np.asarray(res.step_min_D_ratio, dtype=float)
        d["step_log_D_ratio"] = np.asarray(_step_log_D(res), dtype=float)
    units = {k: v[1] for k, v in VARIABLES.items()}
    units.update(time="s", rho="1 (complex)", q="1 (complex)", step_log_D_ratio="1", **_STEP_UNITS)
    d["units"] = units  # a dict is saved as a MATLAB struct
    d["scenario_json"] = json.dumps(json_safe(res.problem.source or {}))
    d["summary_json"] = json.dumps(json_safe(_full_summary(res)))
    d["status"] = res.status
    d["message"] = res.message
    # uncompressed: zlib shrinks float64 samples by ~8% (paper-sync: 1.84 -> 1.70 MB) and took
    # ~0.11 s, the largest single cost of writing the run folder; loadmat/MATLAB read both
    savemat(path, d, oned_as="column", do_compression=False)
    return path


# ---------------------------------------------------------------------------- loading
Source = Literal["auto", "netcdf", "mat", "csv"]


def _num(v: Any, default: float = math.nan) -> float:
    return default if v is None else float(v)


def _diagnostics_from_summary(sm: dict[str, Any]) -> Diagnostics:
    """Rebuild :class:`Diagnostics` field by field (``summary["diagnostics"]`` when present,
    else the flat summary keys); JSON ``null`` becomes ``nan`` (``inf`` for the clearance)."""
    src = dict(sm)
    src.update(sm.get("convergence_criteria") or {})
    src.update(sm.get("diagnostics") or {})
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(Diagnostics):
        if f.name not in src:
            continue
        v = src[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        if isinstance(default, bool):
            v = bool(v)
        elif isinstance(default, int) and not isinstance(default, bool):
            v = int(v) if v is not None else default
        elif isinstance(default, float) and f.name != "time_to_converge":
            v = (
                (math.inf if f.name == "min_fence_clearance_m" else math.nan)
                if v is None
                else float(v)
            )
        elif f.name == "time_to_converge":
            v = None if v is None else float(v)
        kw[f.name] = v
    return Diagnostics(**kw)


def _problem_from_files(scenario: dict[str, Any], sm: dict[str, Any]) -> Problem:
    """Rebuild the :class:`Problem`: from the scenario as given when there is one, else from
    the geometry, graph, gains and initial state recorded in the summary; then apply the
    horizon, sample count and plane actually used (``run`` may override them)."""
    from mobius_formation.config.scenario import scenario_from_dict, to_problem
    from mobius_formation.model.control import Gains
    from mobius_formation.model.geometry import Geometry
    from mobius_formation.model.graphs import from_edges
    from mobius_formation.model.problem import InitialState, Problem

    if scenario:
        problem = to_problem(scenario_from_dict(scenario, "scenario.json"), source=scenario)
    else:
        g = sm["geometry"]
        geom = Geometry.from_circles(
            g["orbit_center"],
            g["orbit_radius"],
            g["fence_center"],
            g["fence_radius"],
            g["root"],
            g["direction"],
        )
        gr = sm["graph"]
        graph = from_edges(
            int(gr["n"]), [tuple(e) for e in gr["edges"]], kind=gr.get("kind", "edges")
        )
        gains = Gains(**sm["gains"])
        ini = sm["initial_state"]
        init = InitialState(*(np.asarray(ini[k], dtype=float) for k in ("x", "y", "v", "theta")))
        problem = Problem(
            geom,
            graph,
            gains,
            init,
            pattern=sm["pattern"],
            allow_noncirculant_balancing=bool(sm.get("allow_noncirculant_balancing", False)),
            name=sm.get("scenario", "unnamed"),
            source=None,
        )
    changes: dict[str, Any] = {}
    if sm.get("t_final") is not None:
        changes["t_final"] = float(sm["t_final"])
    if sm.get("samples") is not None:
        changes["samples"] = int(sm["samples"])
    if sm.get("plane") is not None:
        changes["plane"] = sm["plane"]
    return problem.replace(**changes) if changes else problem


def _recompute_derived(
    problem: Problem, rho: np.ndarray, s: np.ndarray, gamma: np.ndarray
) -> dict[str, np.ndarray]:
    """``nu, Omega, E_abs, V, q`` from the transformed state (for ``trajectory.csv``)."""
    from mobius_formation.model.control import transformed_terms
    from mobius_formation.model.lyapunov import lyapunov_V, shifted_order_parameter

    law = problem.law
    terms = transformed_terms(law, rho, s, gamma)
    return {
        "nu": terms.nu,
        "Omega": terms.Omega,
        "E_abs": np.abs(terms.E),
        "V": lyapunov_V(law, rho, s, gamma),
        "q": shifted_order_parameter(gamma),
    }


def _nc3_decode_attr(value: Any) -> Any:
    """A NetCDF-3 attribute as xarray's ``scipy`` engine gives it: text as ``str``, a
    one-element number array as its scalar."""
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    arr = np.asarray(value)
    if arr.dtype.kind == "S":
        return arr.tobytes().decode("utf-8", "replace")
    return arr.ravel()[0] if arr.size == 1 else arr


def _arrays_from_netcdf(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read ``results.nc`` with :class:`scipy.io.netcdf_file` (no xarray import): every
    variable as native ``float64`` (values equal to a variable's ``_FillValue`` as NaN, as
    xarray's CF decoding gives them) and the global attributes decoded."""
    from scipy.io import netcdf_file

    values: dict[str, np.ndarray] = {}
    with netcdf_file(path, "r", mmap=False) as f:
        for name, var in f.variables.items():
            a = np.array(var.data, dtype=float)
            fill = var._attributes.get("_FillValue")
            if fill is not None and not np.isnan(np.asarray(fill, dtype=float)).all():
                a[a == np.asarray(fill, dtype=float).ravel()[0]] = np.nan
            values[name] = a
        attrs = {k: _nc3_decode_attr(v) for k, v in f._attributes.items()}
    return _arrays_from_variables(values), attrs


def _arrays_from_variables(var: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The :class:`SimulationResult` arrays from the dataset's variables (by name)."""
    a: dict[str, np.ndarray] = {"t": np.asarray(var["time"]).astype(float)}
    for name in ("x", "y", "v", "theta", "u", "omega", "s", "gamma", "nu", "Omega", "E_abs", "V"):
        a[name] = np.asarray(var[name]).astype(float)
    a["rho"] = np.asarray(var["rho_x"]) + 1j * np.asarray(var["rho_y"])
    a["q"] = np.asarray(var["q_re"]) + 1j * np.asarray(var["q_im"])
    for name in ("barrier_gap", "step_t", "step_min_D_ratio", "step_log_D_ratio"):
        if name in var:
            a[name] = np.asarray(var[name]).astype(float)
    return a


def _arrays_from_dataset(ds: xr.Dataset) -> dict[str, np.ndarray]:
    return _arrays_from_variables({k: v.values for k, v in ds.variables.items()})


def _arrays_from_mat(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    from scipy.io import loadmat

    m = loadmat(path, squeeze_me=False)
    t = np.asarray(m["time"] if "time" in m else m["t"], dtype=float).ravel()  # "t": format 1
    a: dict[str, np.ndarray] = {"t": t}
    T = t.size
    for name in ("x", "y", "v", "theta", "u", "omega", "s", "gamma", "nu", "Omega", "E_abs"):
        a[name] = np.asarray(m[name], dtype=float).reshape(T, -1)
    a["rho"] = np.asarray(m["rho"], dtype=complex).reshape(T, -1)
    a["V"] = np.asarray(m["V"], dtype=float).ravel()
    a["q"] = np.asarray(m["q"], dtype=complex).ravel()
    if "barrier_gap" in m:
        a["barrier_gap"] = np.asarray(m["barrier_gap"], dtype=float).reshape(T, -1)
    for name in ("step_t", "step_min_D_ratio", "step_log_D_ratio"):
        if name in m:
            a[name] = np.asarray(m[name], dtype=float).ravel()

    def _str(key: str) -> str:
        v = m.get(key)
        return "" if v is None or np.size(v) == 0 else str(np.asarray(v).ravel()[0])

    attrs = {"scenario_json": _str("scenario_json"), "summary_json": _str("summary_json")}
    return a, attrs


def _arrays_from_csv(folder: Path, sm: dict[str, Any] | None = None) -> dict[str, np.ndarray]:
    from mobius_formation.results.atomic import ResultsMismatchError

    path = folder / "trajectory.csv"
    try:
        tab = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise ResultsMismatchError(path, f"unreadable ({exc}); truncated?") from None
    if tab.shape[1] != len(TRAJECTORY_COLUMNS):
        raise ResultsMismatchError(
            path, f"{tab.shape[1]} columns, expected {len(TRAJECTORY_COLUMNS)}"
        )
    n = int((sm or {}).get("n_agents") or (int(tab[:, 1].max()) + 1 if tab.size else 1))
    if tab.shape[0] == 0 or tab.shape[0] % n:
        raise ResultsMismatchError(
            path, f"{tab.shape[0]} rows is not a whole number of samples of {n} agents; truncated?"
        )
    T = tab.shape[0] // n
    cols = {c: tab[:, i].reshape(T, n) for i, c in enumerate(TRAJECTORY_COLUMNS)}
    t_reached = (sm or {}).get("t_reached")
    if t_reached is not None and not math.isclose(
        cols["t"][-1, 0], float(t_reached), rel_tol=1e-9, abs_tol=1e-9
    ):
        raise ResultsMismatchError(
            path,
            f"ends at t = {cols['t'][-1, 0]:.10g} s but summary.json says t_reached = "
            f"{float(t_reached):.10g} s: the files do not belong together (or it is truncated)",
        )
    a: dict[str, np.ndarray] = {"t": cols["t"][:, 0].copy()}
    for name in ("x", "y", "v", "theta", "u", "omega", "s", "gamma"):
        a[name] = cols[name]
    a["rho"] = cols["rho_x"] + 1j * cols["rho_y"]
    steps = folder / "steps.csv"
    if steps.is_file():
        try:
            st = np.loadtxt(steps, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as exc:
            raise ResultsMismatchError(steps, f"unreadable ({exc}); truncated?") from None
        a["step_t"], a["step_min_D_ratio"] = st[:, 0].copy(), st[:, 1].copy()
    return a


def load_results(
    folder: str | Path, source: Source = "auto", *, verify: bool = True
) -> SimulationResult:
    """Rebuild the :class:`SimulationResult` of a results folder.

    Parameters
    ----------
    folder : str or Path
        A folder written by :func:`write_results` (``mobius-formation run --out``).
    source : {"auto", "netcdf", "mat", "csv"}
        Which sample file to read.  ``"auto"``: ``results.nc`` if present, else
        ``results.mat``, else ``trajectory.csv`` (+ ``steps.csv``).  From the CSV, which holds
        only the state, ``nu``, ``Omega``, ``E_abs``, ``V`` and ``q`` are recomputed with the
        controller of Theorem 1 (equal to the stored values to rounding).
    verify : bool
        Check that the files belong together before reading them: against ``manifest.json``
        (every listed file present with its size and SHA-256, no result file left over from
        another run); for a folder without a manifest (format 1), ``summary.json`` and
        ``scenario.json`` against the copies inside ``results.nc``/``results.mat`` and the
        CSV's length against the summary.

    Returns
    -------
    SimulationResult
        Samples, problem (rebuilt from ``scenario.json``, or from ``summary.json`` when the
        problem was built in Python), diagnostics, status, message, engine, stop time/agent.

    Raises
    ------
    FileNotFoundError
        No such folder, or nothing to read in it.
    mobius_formation.results.atomic.ResultsMismatchError
        (a ``ValueError``) naming the file that does not belong with the others.
    """
    from mobius_formation.results.atomic import (
        ResultsMismatchError,
        interrupted_copies,
        verify_manifest,
    )

    folder = Path(folder)
    if not folder.is_dir():
        left = interrupted_copies(folder)
        hint = (
            f"; a writer was killed while replacing it: complete results are in {left[0]}"
            if left
            else ""
        )
        raise FileNotFoundError(f"no results folder {folder}{hint}")
    if verify:
        verify_manifest(folder, RESULT_FILES)
    if source == "auto":
        if (folder / "results.nc").is_file():
            source = "netcdf"
        elif (folder / "results.mat").is_file():
            source = "mat"
        else:
            source = "csv"
    summary_path = folder / "summary.json"
    scen_path = folder / "scenario.json"
    try:
        sm: dict[str, Any] = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    except ValueError as exc:
        raise ResultsMismatchError(summary_path, f"unreadable JSON ({exc})") from None
    try:
        scenario: dict[str, Any] = json.loads(scen_path.read_text()) if scen_path.is_file() else {}
    except ValueError as exc:
        raise ResultsMismatchError(scen_path, f"unreadable JSON ({exc})") from None
    if source == "netcdf":
        arrays, attrs = _arrays_from_netcdf(folder / "results.nc")
    elif source == "mat":
        arrays, attrs = _arrays_from_mat(folder / "results.mat")
    elif source == "csv":
        arrays, attrs = _arrays_from_csv(folder, sm if verify else None), {}
    else:
        raise ValueError(f"source: unknown {source!r}; use auto, netcdf, mat or csv")
    binary = folder / ("results.nc" if source == "netcdf" else "results.mat")
    # The self-describing files carry the summary and scenario themselves.
    for key, given, path in (
        ("summary_json", sm, summary_path),
        ("scenario_json", scenario, scen_path),
    ):
        inner = json.loads(attrs[key]) if attrs.get(key) else None
        if verify and given and inner is not None and inner != given:
            raise ResultsMismatchError(
                path,
                f"differs from the copy inside {binary.name}: the folder's files come from "
                "different runs",
            )
    if not sm and attrs.get("summary_json"):
        sm = json.loads(attrs["summary_json"])
    if not scenario and attrs.get("scenario_json"):
        scenario = json.loads(attrs["scenario_json"])
    if not sm:
        raise FileNotFoundError(f"{folder}: summary.json is missing and {source} holds no summary")
    return _assemble(sm, scenario, arrays)


def _assemble(
    sm: dict[str, Any], scenario: dict[str, Any], arrays: dict[str, np.ndarray]
) -> SimulationResult:
    problem = _problem_from_files(scenario, sm)
    if "nu" not in arrays:
        arrays.update(_recompute_derived(problem, arrays["rho"], arrays["s"], arrays["gamma"]))
    extra: dict[str, Any] = {}
    if "barrier_gap" in _RESULT_FIELDS:
        extra["barrier_gap"] = arrays.get(
            "barrier_gap", 1.0 - arrays["E_abs"] / problem.geometry.delta_T
        )
    if "step_log_D_ratio" in _RESULT_FIELDS and arrays.get("step_min_D_ratio") is not None:
        extra["step_log_D_ratio"] = arrays.get(
            "step_log_D_ratio", np.log(np.maximum(arrays["step_min_D_ratio"], 1e-320))
        )
    return SimulationResult(
        **extra,
        tolerance_check=sm.get("tolerance_check"),
        status=sm.get("status", "success"),
        message=sm.get("message", ""),
        problem=problem,
        t=arrays["t"],
        x=arrays["x"],
        y=arrays["y"],
        v=arrays["v"],
        theta=arrays["theta"],
        u=arrays["u"],
        omega=arrays["omega"],
        rho=arrays["rho"],
        s=arrays["s"],
        gamma=arrays["gamma"],
        nu=arrays["nu"],
        Omega=arrays["Omega"],
        E_abs=arrays["E_abs"],
        V=arrays["V"],
        q=arrays["q"],
        diagnostics=_diagnostics_from_summary(sm),
        engine=dict(sm.get("engine") or {}),
        stop_time=None if sm.get("stop_time") is None else float(sm["stop_time"]),
        stop_agent=None if sm.get("stop_agent") is None else int(sm["stop_agent"]),
        step_t=arrays.get("step_t"),
        step_min_D_ratio=arrays.get("step_min_D_ratio"),
    )


def from_xarray(ds: xr.Dataset) -> SimulationResult:
    """Inverse of :func:`to_xarray` (the problem is rebuilt from the dataset's attributes)."""
    sm = json.loads(ds.attrs["summary_json"])
    scen = json.loads(ds.attrs.get("scenario_json", "{}"))
    return _assemble(sm, scen, _arrays_from_dataset(ds))


# ---------------------------------------------------------------------------- tolerance check
def compare_runs(a: SimulationResult, b: SimulationResult) -> dict[str, Any]:
    """How far two runs of one problem (e.g. at two tolerances) differ, and whether their
    verdicts agree.

    Parameters
    ----------
    a, b : SimulationResult
        Runs of the same problem on the same sample grid (``b`` usually at a tighter rtol).

    Returns
    -------
    dict
        ``rtol`` (both), ``t_compared`` [s] (the last sample both reached),
        ``final_position_difference_m`` (``max_k |p_k^a - p_k^b|`` there),
        ``final_speed_difference_m_s``, ``final_heading_difference_rad`` (wrapped to
        ``(-pi, pi]``), ``max_position_difference_m`` (over every common sample),
        ``verdicts`` (``status``, ``lyapunov_nonincreasing``, ``converged``: the pair and
        whether they agree), ``verdicts_agree`` and the closest approach of each
        (``log10_D_ratio``).
    """
    m = min(a.t.size, b.t.size)
    if m == 0 or a.x.shape[1] != b.x.shape[1] or not np.array_equal(a.t[:m], b.t[:m]):
        raise ValueError("compare_runs: the runs are not on the same sample grid and agents")
    i = m - 1
    pa, pb = a.x[:m] + 1j * a.y[:m], b.x[:m] + 1j * b.y[:m]
    dpos = np.abs(pa - pb)
    dth = np.angle(np.exp(1j * (a.theta[i] - b.theta[i])))
    da, db = a.diagnostics, b.diagnostics
    verdicts = {}
    for name, va, vb in (
        ("status", a.status, b.status),
        ("lyapunov_nonincreasing", da.lyapunov_nonincreasing, db.lyapunov_nonincreasing),
        ("converged", da.time_to_converge is not None, db.time_to_converge is not None),
    ):
        verdicts[name] = {"a": va, "b": vb, "agree": va == vb}
    return {
        "rtol": [a.engine.get("rtol"), b.engine.get("rtol")],
        "atol": [a.engine.get("atol"), b.engine.get("atol")],
        "t_compared": float(a.t[i]),
        "final_position_difference_m": float(dpos[i].max()),
        "final_speed_difference_m_s": float(np.abs(a.v[i] - b.v[i]).max()),
        "final_heading_difference_rad": float(np.abs(dth).max()),
        "max_position_difference_m": float(dpos.max()),
        "verdicts": verdicts,
        "verdicts_agree": all(v["agree"] for v in verdicts.values()),
        "log10_D_ratio": [da.min_log10_D_ratio, db.min_log10_D_ratio],
    }
