"""CLI command ``compare``: the paper's controller and the baselines on one scenario.

``mobius-formation compare SCENARIO`` prints the table of :mod:`mobius_formation.design.baselines`
(closest approach to the fence, time to converge, peak ``|u|`` and ``|omega|``, control
effort, status); ``--out DIR`` also writes ``compare.csv``, ``compare.md``, ``compare.json``
and the trajectories figure ``compare.png``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add ``compare`` to ``app``."""

    @app.command()
    def compare(
        scenario: Annotated[
            str, typer.Argument(help="Built-in scenario name or path to a TOML file.")
        ],
        method: Annotated[
            list[str] | None,
            typer.Option(
                "--method",
                "-m",
                help="Method to run (repeatable; default all): paper, spl, concentric, cbf.",
            ),
        ] = None,
        t_final: Annotated[
            float | None, typer.Option(help="Horizon [s] (default: the scenario's).")
        ] = None,
        samples: Annotated[
            int | None, typer.Option(min=2, help="Output samples (default: the scenario's).")
        ] = None,
        out: Annotated[
            Path | None, typer.Option("--out", "-o", help="Write table and figure here.")
        ] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print the rows as JSON.")] = False,
    ) -> None:
        """Run the paper's controller and the baselines (SPL, concentric BLF, CBF-QP) side by
        side on one scenario and print the comparison table."""
        from mobius_formation.config.scenario import ScenarioError, load_scenario
        from mobius_formation.design.baselines import METHODS
        from mobius_formation.design.baselines import compare as run_compare
        from mobius_formation.model.problem import ProblemError
        from mobius_formation.results import json_safe

        try:
            problem = load_scenario(scenario)
            changes = {}
            if t_final is not None:
                changes["t_final"] = t_final
            if samples is not None:
                changes["samples"] = samples
            if changes:
                problem = problem.replace(**changes)
        except (ScenarioError, ProblemError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        methods = tuple(method or METHODS)
        bad = [m for m in methods if m not in METHODS]
        if bad:
            typer.echo(
                f"error: --method: unknown {bad}; choose from {', '.join(METHODS)}", err=True
            )
            raise typer.Exit(2)
        comp = run_compare(problem, methods)
        rows = comp.rows()
        if as_json:
            typer.echo(json.dumps(json_safe(rows), indent=2))
        else:
            typer.echo(f"scenario {problem.name}, horizon {problem.t_final:g} s")
            typer.echo(comp.to_markdown())
            for r in comp.runs:
                typer.echo(f"{r.method}: {r.message.splitlines()[0] if r.message else ''}")
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            comp.table().to_csv(out / "compare.csv", index=False)
            (out / "compare.md").write_text(comp.to_markdown() + "\n")
            (out / "compare.json").write_text(json.dumps(json_safe(rows), indent=2))
            comp.plot().savefig(out / "compare.png", dpi=130, bbox_inches="tight")
            if not as_json:
                typer.echo(f"wrote compare.csv, compare.md, compare.json, compare.png to {out}")
