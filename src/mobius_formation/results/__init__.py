"""The result of a run and its files: the data model (``SimulationResult``,
``Diagnostics``), atomic results folders, writers and readers (JSON, CSV, NetCDF, MAT), the
``summary.json`` schema and run comparison.  May import: ``model``, ``config``, ``analysis``.
"""

from mobius_formation.results.compare import (
    compare_runs,
)
from mobius_formation.results.data import (
    Diagnostics,
    SimulationResult,
    Status,
    error_actual_plane,
    json_safe,
    log10_barrier_gap,
    safety_headline,
)
from mobius_formation.results.export import (
    TRAJECTORY_COLUMNS,
    VARIABLES,
    to_pandas,
    to_xarray,
    trajectory_table,
    write_mat,
    write_netcdf,
)
from mobius_formation.results.read import (
    Source,
    from_xarray,
    load_results,
)
from mobius_formation.results.write import (
    RESULT_FILES,
    write_results,
)

__all__ = [
    "SimulationResult",
    "Diagnostics",
    "Status",
    "json_safe",
    "error_actual_plane",
    "safety_headline",
    "log10_barrier_gap",
    "write_results",
    "RESULT_FILES",
    "TRAJECTORY_COLUMNS",
    "VARIABLES",
    "trajectory_table",
    "to_xarray",
    "to_pandas",
    "write_netcdf",
    "write_mat",
    "load_results",
    "from_xarray",
    "Source",
    "compare_runs",
]
