"""The result of a run and its files: the data model (``SimulationResult``,
``Diagnostics``), atomic results folders, writers and readers (JSON, CSV, NetCDF, MAT), the
``summary.json`` schema and run comparison.  May import: ``model``, ``config``, ``analysis``.
"""

from mobius_formation.results.data import (  # noqa: F401
    RESULT_FILES,
    TRAJECTORY_COLUMNS,
    VARIABLES,
    Diagnostics,
    SimulationResult,
    compare_runs,
    error_actual_plane,
    from_xarray,
    json_safe,
    load_results,
    log10_barrier_gap,
    safety_headline,
    to_pandas,
    to_xarray,
    trajectory_table,
    write_mat,
    write_netcdf,
    write_results,
)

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
