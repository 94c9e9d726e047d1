"""Result files: ``summary.json``, ``trajectory.csv``, ``steps.csv`` and the scenario as given.

``trajectory.csv`` is long format, one row per output time and agent, columns exactly
``t,agent,x,y,v,theta,u,omega,rho_x,rho_y,s,gamma``: physical frame for ``x..omega``
(m, m/s, rad, m/s^2, rad/s), transformed plane of the normalised frame for ``rho..gamma``;
``agent`` is 0-based.  ``steps.csv`` has one row per accepted integrator step:
``t,min_D_ratio`` (the barrier margin ``min_k D_k/delta_T^2`` over every accepted step).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .simulate import SimulationResult

__all__ = ["TRAJECTORY_COLUMNS", "write_results", "trajectory_table", "json_safe"]

TRAJECTORY_COLUMNS = ("t", "agent", "x", "y", "v", "theta", "u", "omega", "rho_x", "rho_y",
                      "s", "gamma")


def json_safe(obj: Any) -> Any:
    """Recursively convert numpy scalars/arrays and non-finite floats (to ``None``)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    return obj


def trajectory_table(res: SimulationResult) -> np.ndarray:
    """The long-format table of ``trajectory.csv`` as an array, shape ``(T*N, 12)``."""
    T, n = res.x.shape
    cols = [
        np.repeat(res.t, n), np.tile(np.arange(n), T), res.x.ravel(), res.y.ravel(),
        res.v.ravel(), res.theta.ravel(), res.u.ravel(), res.omega.ravel(),
        res.rho.real.ravel(), res.rho.imag.ravel(), res.s.ravel(), res.gamma.ravel(),
    ]
    return np.column_stack(cols)


def write_results(res: SimulationResult, out_dir: str | Path) -> dict[str, Path]:
    """Write ``summary.json``, ``trajectory.csv``, ``steps.csv`` and ``scenario.json``.

    Returns the paths written, by name.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    summary = res.summary()
    summary["geometry"] = res.problem.geometry.summary()
    summary["graph"] = res.problem.graph.summary()
    summary["gains"] = {k: getattr(res.problem.gains, k)
                        for k in ("s_d", "delta_S", "kappa1", "kappa2", "K")}
    summary["units"] = {"x": "m", "y": "m", "v": "m/s", "theta": "rad", "u": "m/s^2",
                        "omega": "rad/s", "rho": "normalised", "s": "normalised 1/s",
                        "gamma": "rad", "t": "s"}
    p = out / "summary.json"
    p.write_text(json.dumps(json_safe(summary), indent=2) + "\n")
    paths["summary"] = p
    p = out / "scenario.json"
    p.write_text(json.dumps(json_safe(res.problem.source or {}), indent=2) + "\n")
    paths["scenario"] = p
    table = trajectory_table(res)
    fmt = ["%.10g", "%d"] + ["%.17g"] * 10
    p = out / "trajectory.csv"
    np.savetxt(p, table, delimiter=",", header=",".join(TRAJECTORY_COLUMNS), comments="",
               fmt=fmt)
    paths["trajectory"] = p
    if res.step_t is not None:
        p = out / "steps.csv"
        np.savetxt(p, np.column_stack([res.step_t, res.step_min_D_ratio]), delimiter=",",
                   header="t,min_D_ratio", comments="", fmt="%.17g")
        paths["steps"] = p
    return paths
