"""The comparison of one scenario: :func:`compare` runs the paper's controller and the
baselines (:data:`~mobius_formation.design.baselines.runs.METHODS`) side by side and returns a
:class:`Comparison`, whose rows, ``pandas`` table and Markdown table are the comparison table
of ``docs/baselines.md``; its figure is
:func:`mobius_formation.plotting.baselines.fig_compare`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from mobius_formation.design.baselines.cbf import CBFParams
from mobius_formation.design.baselines.runs import (
    METHODS,
    BaselineRun,
    run_cbf,
    run_concentric,
    run_paper,
    run_spl,
)
from mobius_formation.design.baselines.spl import SPLGains
from mobius_formation.model.problem import Problem

__all__ = ["Comparison", "compare"]


_COLUMNS = (
    ("method", "method"),
    ("status", "status"),
    ("min_fence_clearance_m", "closest to fence [m]"),
    ("time_to_converge", "converged at [s]"),
    ("peak_abs_u", "peak |u| [m/s²]"),
    ("peak_abs_omega", "peak |ω| [rad/s]"),
    ("control_effort", "effort ∫u²+ω² dt"),
)


@dataclass
class Comparison:
    """The runs of :func:`compare` on one scenario."""

    problem: Problem
    runs: list[BaselineRun]

    def __getitem__(self, method: str) -> BaselineRun:
        for r in self.runs:
            if r.method == method:
                return r
        raise KeyError(method)

    def rows(self) -> list[dict[str, Any]]:
        """One plain-data row per method: scenario, method, status and the metrics."""
        out = []
        for r in self.runs:
            row = {"scenario": self.problem.name, "method": r.method, "status": r.status}
            for key, _ in _COLUMNS[2:]:
                row[key] = r.metrics.get(key)
            row["message"] = r.message
            for k, val in r.metrics.items():
                if k not in row and isinstance(val, int | float | bool | str | type(None)):
                    row[k] = val
            out.append(row)
        return out

    def table(self):
        """The rows as a ``pandas.DataFrame``."""
        import pandas as pd

        return pd.DataFrame(self.rows())

    def to_markdown(self) -> str:
        """The comparison table as Markdown (the columns of the issue)."""
        head = "| " + " | ".join(h for _, h in _COLUMNS) + " |"
        lines = [head, "|" + "---|" * len(_COLUMNS)]
        for row in self.rows():
            cells = []
            for key, _ in _COLUMNS:
                val = row.get(key)
                cells.append(_fmt(val, key))
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def plot(self):
        """:func:`~mobius_formation.plotting.baselines.fig_compare` of this comparison."""
        from mobius_formation.design.baselines.concentric import concentric_fence_radius
        from mobius_formation.plotting.baselines import fig_compare

        return fig_compare(self, concentric_fence_radius(self.problem.geometry))


def _fmt(val, key: str = "") -> str:
    if val is None:
        return "—" if key != "time_to_converge" else "not converged"
    if isinstance(val, float):
        if not math.isfinite(val):
            return str(val)
        return f"{val:.3g}"
    return str(val)


def compare(
    problem: Problem,
    methods: tuple[str, ...] = METHODS,
    *,
    spl: SPLGains | None = None,
    cbf: CBFParams | None = None,
    simulate_kwargs: dict | None = None,
) -> Comparison:
    """Run the paper's controller and the baselines on one scenario.

    Parameters
    ----------
    problem : Problem
        Horizon and samples are ``problem.t_final`` and ``problem.samples`` for every method.
    methods : tuple of str
        Any of :data:`METHODS`.
    spl : SPLGains, optional
        Default :meth:`SPLGains.from_problem`.
    cbf : CBFParams, optional
    simulate_kwargs : dict, optional
        Passed to :func:`simulate` for ``paper`` and ``concentric``.

    Returns
    -------
    Comparison
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"methods: unknown {unknown}; choose from {', '.join(METHODS)}")
    kw = dict(simulate_kwargs or {})
    spl = spl or SPLGains.from_problem(problem)
    runs = []
    for m in methods:
        if m == "paper":
            runs.append(run_paper(problem, **kw))
        elif m == "spl":
            runs.append(run_spl(problem, spl))
        elif m == "concentric":
            runs.append(run_concentric(problem, **kw))
        else:
            runs.append(run_cbf(problem, spl, cbf))
    return Comparison(problem, runs)
