"""CLI commands of the arena / sweep / tuner tools: ``orbit``, ``sweep``, ``tune``.

A thin shell over :mod:`mobius_formation.config.arena`, :mod:`mobius_formation.design.sweep` and
:mod:`mobius_formation.design.tune`.  Exit codes as the main CLI: 0 success, 2 invalid input,
1 the tuner found no gains meeting the constraints.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["register"]


def _err(msg: str, code: int = 2):
    typer.echo(msg, err=True)
    raise typer.Exit(code)


def orbit(
    scenario: Annotated[str, typer.Argument(help="Scenario with a [geometry] fence_polygon.")],
    radius: Annotated[
        float | None, typer.Option(help="Orbit radius r_d [m] to place for the most clearance.")
    ] = None,
    clearance: Annotated[
        float | None,
        typer.Option(help="Without --radius: the largest orbit this far [m] inside C'."),
    ] = None,
    write: Annotated[
        Path | None, typer.Option(help="Write the scenario with this orbit to a TOML file.")
    ] = None,
    plot: Annotated[
        Path | None, typer.Option(help="Draw the polygon, C', its body edge and the orbit (PNG).")
    ] = None,
) -> None:
    """Best orbit for a polygonal arena (largest r_d, or a given r_d placed for most clearance)."""
    from mobius_formation.config.arena import ArenaError, arena_from_geometry_table
    from mobius_formation.config.scenario import ScenarioError, read_scenario_table, write_scenario

    try:
        data, src = read_scenario_table(scenario)
    except ScenarioError as exc:
        _err(f"error: {exc}")
    g = data.get("geometry", {})
    try:
        arena = arena_from_geometry_table(g)
        if arena is None:
            _err(f"error: {src}: geometry.fence_polygon: the scenario has no polygon arena")
        c, R = arena.fence_circle()
        if radius is None and clearance is None:
            radius = g.get("orbit_radius")
        oc, r = arena.best_orbit(radius, None if radius is not None else clearance)
    except ArenaError as exc:
        _err(f"error: {exc}")
    typer.echo(f"fence circle C': centre ({c.real:.6g}, {c.imag:.6g}) m, radius {R:.6g} m")
    typer.echo(
        f"orbit: centre ({oc.real:.6g}, {oc.imag:.6g}) m, radius {r:.6g} m; gap to C' "
        f"{R - r:.4g} m; body margin to the walls on the orbit "
        f"{arena.orbit_body_clearance(oc, r):.4g} m"
    )
    if plot is not None:
        from mobius_formation.model.geometry import Geometry
        from mobius_formation.plotting.sweep import arena_figure

        geom = Geometry.from_circles(oc, r, c, R, g.get("root", "small"), g.get("direction", "ccw"))
        typer.echo(f"wrote {arena_figure(arena, geom, plot)}")
    if write is not None:
        data.setdefault("geometry", {})
        data["geometry"]["orbit_center"] = [oc.real, oc.imag]
        data["geometry"]["orbit_radius"] = r
        write_scenario(data, write)
        typer.echo(f"wrote {write}")


def sweep(
    file: Annotated[Path, typer.Argument(help="Sweep file (TOML).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Results folder (resumable).")] = Path(
        "out/sweep"
    ),
    dask: Annotated[
        str | None,
        typer.Option(help="Run on Dask: local:W (LocalCluster of W processes) or tcp://host:port."),
    ] = None,
    threads: Annotated[int | None, typer.Option(help="Local engine threads (default all).")] = None,
    progress: Annotated[
        bool | None,
        typer.Option(
            "--progress/--no-progress",
            help="Show a progress bar (default: when stderr is a terminal).",
        ),
    ] = None,
) -> None:
    """Run a parameter sweep; writes results.parquet and results.csv (one row per run)."""
    from mobius_formation.design.sweep import SweepError, load_sweep, run_sweep

    try:
        plan = load_sweep(file)
        res = run_sweep(plan, out, dask=dask, threads=threads, progress=progress)
    except SweepError as exc:
        _err(f"error: {exc}")
    tab = res["table"]
    typer.echo(
        f"{plan['spec']['name']}: {plan['n_runs']} runs in {res['chunks']} chunks "
        f"({res['computed']} computed now, {res['chunks'] - res['computed']} resumed)"
    )
    st = tab["status"].value_counts().to_dict()
    typer.echo(f"  status: {json.dumps(st)}")
    typer.echo(
        f"  closest body approach {tab['min_body_clearance_m'].min():.4g} m; converged "
        f"{int(tab['time_to_converge'].notna().sum())} of {len(tab)}"
    )
    from mobius_formation.plotting.sweep import sweep_figures

    figs = sweep_figures(tab, plan["keys"], out)
    names = [res["paths"]["parquet"], res["paths"]["csv"], *figs]
    typer.echo("wrote " + ", ".join(map(str, names)))


def register(app: typer.Typer) -> None:
    """Add ``orbit``, ``sweep`` and ``tune`` to the main app."""
    app.command()(orbit)
    app.command()(sweep)
    from mobius_formation.cli.tune import cli_tune

    app.command("tune")(cli_tune)
