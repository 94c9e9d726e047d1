"""CLI commands for figures and animations (``plot``, ``animate``) and ``run --plots``.

``mobius-formation plot DIR`` re-plots a saved results folder (no simulation);
``mobius-formation animate DIR`` writes a GIF (and an MP4 when ffmpeg is present);
``mobius-formation run SCENARIO --out DIR --plots`` writes the figure set to ``DIR/figures``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

ProgressOpt = Annotated[
    bool | None,
    typer.Option(
        "--progress/--no-progress",
        help="Show a progress bar (default: when stderr is a terminal).",
    ),
]


def _wrote(paths: list[Path]) -> str:
    """``wrote 1 file: a.png`` / ``wrote 12 files to DIR``."""
    if len(paths) == 1:
        return f"wrote 1 file: {paths[0]}"
    return f"wrote {len(paths)} files to {paths[0].parent}"


_FIG_HELP = (
    "Figure to make (repeatable; default: all): fig_original_plane, "
    "fig_transformed_plane, fig_speeds, fig_safety, fig_mobius_mapping, fig_overview."
)


def _load(results_dir: Path, source: str):
    from mobius_formation.config.scenario import ScenarioError
    from mobius_formation.results import load_results

    try:
        return load_results(results_dir, source)  # type: ignore[arg-type]
    except (FileNotFoundError, ValueError, KeyError, ScenarioError) as exc:
        typer.echo(f"error: cannot load results from {results_dir}: {exc}", err=True)
        raise typer.Exit(2) from None


def write_figures(
    res,
    out_dir: Path,
    figures: list[str] | None = None,
    formats: tuple[str, ...] = ("png", "pdf"),
    dpi: float | None = None,
    progress: bool | None = None,
) -> list[Path]:
    """Write the figure set of ``res`` to ``out_dir``; returns the files written."""
    from mobius_formation.plotting.figures import FIGURES, plot_result

    names = list(figures) if figures else list(FIGURES)
    plot_result(res, out_dir, figures=names, formats=formats, dpi=dpi, progress=progress)
    return [Path(out_dir) / f"{n}.{f}" for n in names for f in formats]


def register(app: typer.Typer) -> None:
    """Add the figure commands to ``app``."""

    @app.command()
    def plot(
        results_dir: Annotated[
            Path, typer.Argument(metavar="RESULTS_DIR", help="Results folder written by `run`.")
        ],
        out: Annotated[
            Path | None,
            typer.Option("--out", "-o", help="Figure folder (default: RESULTS_DIR/figures)."),
        ] = None,
        figure: Annotated[list[str] | None, typer.Option("--figure", "-f", help=_FIG_HELP)] = None,
        fmt: Annotated[
            list[str] | None,
            typer.Option("--format", help="File format (repeatable; default: png and pdf)."),
        ] = None,
        dpi: Annotated[float | None, typer.Option(help="PNG resolution (default 150).")] = None,
        source: Annotated[str, typer.Option(help="auto | netcdf | mat | csv")] = "auto",
        progress: ProgressOpt = None,
    ) -> None:
        """Re-plot a saved result (the paper's Figs. 2-6, safety and Möbius-map figures)."""
        from mobius_formation.plotting.figures import FIGURES

        unknown = [f for f in (figure or []) if f not in FIGURES]
        if unknown:
            typer.echo(
                f"error: unknown figure(s) {unknown}; available: {', '.join(FIGURES)}", err=True
            )
            raise typer.Exit(2)
        res = _load(results_dir, source)
        paths = write_figures(
            res,
            out or results_dir / "figures",
            figure,
            tuple(fmt or ("png", "pdf")),
            dpi,
            progress,
        )
        typer.echo(_wrote(paths))

    @app.command()
    def animate(
        results_dir: Annotated[
            Path, typer.Argument(metavar="RESULTS_DIR", help="Results folder written by `run`.")
        ],
        out: Annotated[
            Path | None,
            typer.Option(
                "--out",
                "-o",
                help="GIF path (default: RESULTS_DIR/animation.gif); the MP4 goes next to it.",
            ),
        ] = None,
        frames: Annotated[int, typer.Option(min=1, help="Number of frames.")] = 120,
        fps: Annotated[int, typer.Option(min=1, help="Frames per second.")] = 15,
        width: Annotated[int, typer.Option(min=200, help="Frame width [px].")] = 900,
        colors: Annotated[int, typer.Option(min=8, max=255, help="GIF palette size.")] = 64,
        trail: Annotated[
            float | None,
            typer.Option(help="Trail length [s] (default: one orbit period; 0: whole history)."),
        ] = None,
        mp4: Annotated[
            bool | None,
            typer.Option(
                "--mp4/--no-mp4", help="Also write an MP4 (default: when ffmpeg is found)."
            ),
        ] = None,
        source: Annotated[str, typer.Option(help="auto | netcdf | mat | csv")] = "auto",
        progress: ProgressOpt = None,
    ) -> None:
        """Animate a saved result: both planes side by side (GIF; MP4 with ffmpeg)."""
        from mobius_formation.plotting.animation import animate_result

        res = _load(results_dir, source)
        try:
            paths = animate_result(
                res,
                out or results_dir / "animation.gif",
                frames=frames,
                fps=fps,
                width_px=width,
                colors=colors,
                trail=trail,
                mp4=mp4,
                progress=progress,
            )
        except RuntimeError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo("wrote " + ", ".join(str(p) for p in paths))


def after_run(result, out: Path) -> None:
    """Called by ``run --plots`` after the results are written: figures to ``out/figures``."""
    paths = write_figures(result, Path(out) / "figures")
    typer.echo(_wrote(paths))
