"""Writing a results folder (:func:`write_results`): ``summary.json``, ``scenario.json``,
``trajectory.csv``, ``steps.csv``, ``results.nc``, ``results.mat`` and ``manifest.json``, atomically
(:mod:`.atomic`), never losing a finished result to one field or one file.

``trajectory.csv`` is long format, one row per output time and agent, columns exactly
``t,agent,x,y,v,theta,u,omega,rho_x,rho_y,s,gamma``: physical frame for ``x..omega``
(m, m/s, rad, m/s^2, rad/s), transformed plane of the normalised frame for ``rho..gamma``;
``agent`` is 0-based.  ``steps.csv`` has one row per accepted integrator step:
``t,min_D_ratio`` (the barrier margin ``min_k D_k/delta_T^2`` over every accepted step).
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mobius_formation.results.data import SimulationResult, _full_summary, json_safe
from mobius_formation.results.export import (
    TRAJECTORY_COLUMNS,
    trajectory_table,
    write_mat,
    write_netcdf,
)

if TYPE_CHECKING:  # pragma: no cover
    pass

__all__ = [
    "write_results",
    "RESULT_FILES",
]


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
