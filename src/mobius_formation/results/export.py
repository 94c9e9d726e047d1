"""The samples of a result in self-describing forms: an ``xarray.Dataset`` (dims ``time`` x
``agent``, each variable with ``units``, ``long_name`` and the paper's equation label), a long
``pandas.DataFrame``, NetCDF-3 (``results.nc``, as xarray's ``scipy`` engine writes it; complex
quantities as two real variables; the scenario and the summary as JSON strings in the global
attributes ``scenario_json`` and ``summary_json``) and MATLAB v5 (``results.mat``, the same
variables as ``(T, N)`` / ``(T, 1)`` matrices, complex ``rho`` and ``q`` kept complex).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mobius_formation.results.data import SimulationResult, _full_summary, json_safe

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    import xarray as xr

__all__ = [
    "TRAJECTORY_COLUMNS",
    "VARIABLES",
    "trajectory_table",
    "to_xarray",
    "to_pandas",
    "write_netcdf",
    "write_mat",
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
        "stop_kind": res.stop_kind,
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
