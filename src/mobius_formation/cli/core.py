"""Command-line interface: a thin shell over the public Python API.

Exit codes (README "Quickstart: command line"): 0 success; 1 the scenario breaks a hypothesis
of the theorems (``check`` lists every one, ``run`` refuses), Assumption 1 included; 2 invalid
input (scenario file, options, an unusable ``--out``); 3 the run stopped with
``barrier_resolution_lost``; 4 the integrator failed or hit the wall-time limit
(``--max-wall``); 70 an internal error (a bug, reported with its traceback: never exit 1);
130 ``run`` was interrupted (SIGINT/SIGTERM) -- the partial result up to the time reached is
written first.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Annotated

import typer

from mobius_formation.analysis.feasibility import check_feasibility, gains_scaling
from mobius_formation.config.arena import arena_of, describe_arena
from mobius_formation.config.scenario import (
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    simulation_settings,
)
from mobius_formation.config.settings import SolverSettings
from mobius_formation.results import compare_runs, json_safe, write_results
from mobius_formation.results.atomic import ResultsFolderError, check_output_folder
from mobius_formation.sim.simulate import simulate

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    # plain click help: rich markup would eat the units in brackets ("[s]", "[m]", "[px]")
    # and print a "<bool>" type on every flag
    rich_markup_mode=None,
    help="Phase-coordinated circular formations inside a non-concentric geofence "
    "(Singh & Jain), simulated barrier-safely.",
)

ScenarioArg = Annotated[
    str,
    typer.Argument(metavar="SCENARIO", help="Built-in scenario name or path to a TOML file."),
]


def _err(msg: str, code: int = 2):
    typer.echo(msg, err=True)
    raise typer.Exit(code)


def _load(scenario: str, refusing: bool = False, as_json: bool = False):
    """Load a scenario; invalid input exits 2, a broken hypothesis that prevents building the
    problem at all (Assumption 1: the circles intersect) exits 1, as the other hypotheses do."""
    try:
        return load_scenario(scenario)
    except ScenarioError as exc:
        if exc.hypothesis is None:
            _err(f"error: {exc}")
        if as_json:
            violations = [f"{f}: {m}" for f, m in exc.errors]
            out = {"scenario": exc.source, "ok": False, "violations": violations}
            typer.echo(json.dumps(out, indent=2))
            raise typer.Exit(1) from None
        if refusing:
            typer.echo(
                f"refusing to run {exc.source}: it breaks a hypothesis of the theorems:", err=True
            )
        else:
            typer.echo(f"scenario {exc.source}: {len(exc.errors)} broken condition(s):", err=True)
        for field, msg in exc.errors:
            typer.echo(f"  - {field}: {msg}", err=True)
        raise typer.Exit(1) from None


@app.command()
def scenarios() -> None:
    """List the built-in scenarios."""
    for name, desc in builtin_scenarios().items():
        typer.echo(f"{name:20s} {desc}")


def _fmt_check(problem, report) -> str:
    g = problem.geometry
    lines = [
        f"scenario {problem.name}: {problem.n} agents, {problem.graph.kind} graph, "
        f"pattern {problem.pattern}"
    ]
    lines.append(
        f"geometry: {g.nesting}; lambda = {g.lam:.6g}, mu = {g.mu:.6g}, "
        f"phi0 = {math.degrees(g.phi0):.4g} deg"
    )
    if g.concentric:
        lines.append("  concentric circles: identity map")
    else:
        lines.append(
            f"  roots alpha_small = {g.alpha_small:.6g}, alpha_large = "
            f"{g.alpha_large:.6g} (product {g.alpha_small * g.alpha_large:.6g}); "
            f"using alpha = {g.alpha:.6g} ({g.root})"
        )
    lines.append(
        f"  f(C): |w| = {g.image_orbit_radius:.6g}; f(C'): |w| = "
        f"{g.image_fence_radius:.6g}; delta_T = {g.delta_T:.6g}; sigma = {g.sigma:.6g}"
    )
    gn = problem.gains
    sc = gains_scaling(problem)
    v, band, mE = sc["speed_on_orbit_m_s"], sc["speed_band_m_s"], sc["metres_per_unit_E"]
    lines.append(
        f"  on the orbit, s_d = {gn.s_d:g} 1/s means physical speeds {v[0]:.4g} .. {v[1]:.4g} m/s"
        f" (the speed barrier allows {band[0]:.4g} .. {band[1]:.4g} m/s); one orbit takes "
        f"{sc['orbit_period_s']:.4g} s"
    )
    lines.append(
        f"  kappa2 = {gn.kappa2:g}: speed errors decay with time constant "
        f"1/(kappa2 delta_S^2) = {sc['tau_speed_s']:.3g} s"
    )
    lines.append(
        f"  kappa1 = {gn.kappa1:g}: near the orbit the barrier pulls |E| back at "
        f"kappa1/delta_T^2 = {2 / sc['tau_barrier_s']:.3g}/s (|E| decays with time constant "
        f"{sc['tau_barrier_s']:.3g} s); |E| = 0.01 is {0.01 * mE[0] * 100:.3g} .. "
        f"{0.01 * mE[1] * 100:.3g} cm here"
    )
    lines.append(
        f"  K = {gn.K:g}: phase coupling |K| lambda_max/sigma^2 = {sc['phase_rate_per_s']:.3g}/s; "
        f"slowest orbit-error mode ~{sc['tau_orbit_slow_s']:.4g} s (linearised)"
    )
    lines += describe_arena(problem)
    lines.append("")
    lines.append(
        " k |     x0      y0   |z0|     v0  theta0 |  Re rho0 Im rho0  |rho0|      s0  gamma0"
        "    psi0 |   |E0|   |s~0| | feasible"
    )
    lines.append(
        "   |    (m)     (m)  (nrm)  (m/s)   (deg) |    (nrm)   (nrm)   (nrm)   (1/s)   (deg)"
        "   (deg) |  (nrm)   (1/s) |"
    )
    for a in report.agents:
        lines.append(
            f"{a['agent']:2d} | {a['r0'][0]:+7.3f} {a['r0'][1]:+7.3f} {a['abs_r0']:6.3f} "
            f"{a['v0']:6.3f} {a['theta0_deg']:7.2f} | {a['rho0'][0]:+8.4f} {a['rho0'][1]:+7.4f}"
            f" {a['abs_rho0']:7.4f} {a['s0']:7.4f} {a['gamma0_deg']:7.2f} {a['psi0_deg']:7.2f}"
            f" | {a['abs_E0']:6.4f}  {a['abs_s_err0']:6.4f} | {'yes' if a['feasible'] else 'NO'}"
        )
    lines.append(
        "   (nrm: normalised frame, lengths / r_d; |z0| = |p0 - c_d| / r_d; rho, E, s in the "
        "transformed plane)"
    )
    if report.V0 is not None:
        b = report.bounds
        lines.append("")
        lines.append(
            f"V(0) = {report.V0:.6g}; Theorems 5/6 bound the barrier margin by "
            f"D/delta_T^2 >= exp({b['log_min_D_ratio']:.4g})"
        )
    for w in report.warnings:
        lines.append(f"warning: {w}")
    lines.append("")
    if report.ok:
        lines.append("all hypotheses of the theorems hold")
    else:
        lines.append(f"{len(report.violations)} broken condition(s):")
        lines += [f"  - {v}" for v in report.violations]
    return "\n".join(lines)


@app.command()
def check(
    scenario: ScenarioArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot",
            help="Robot profile ('khepera4' or a .toml): also warn where its speed limit "
            "[m/s] or body radius [m] does not fit the design.",
        ),
    ] = None,
) -> None:
    """Geometry summary and the per-agent feasibility table (Tables I and II)."""
    problem = _load(scenario, as_json=as_json)
    profile = None
    if robot is not None:
        from mobius_formation.config.robots import ProfileError, get_profile

        try:
            profile = get_profile(robot)
        except ProfileError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
    report = check_feasibility(problem, robot=profile)
    separation = _separation(problem, profile)
    collide = separation["verdict"] == "collide"
    if as_json:
        out = {
            "scenario": problem.name,
            "ok": report.ok and not collide,
            "violations": report.violations,
            "warnings": report.warnings,
            "geometry": problem.geometry.summary(),
            "arena": (a.summary() if (a := arena_of(problem)) is not None else None),
            "graph": problem.graph.summary(),
            "agents": report.agents,
            "V0": report.V0,
            "bounds": report.bounds,
            "scaling": {k: v for k, v in gains_scaling(problem).items() if k != "warnings"},
            "robot": None if profile is None else profile.name,
            "separation": separation,
        }
        typer.echo(json.dumps(json_safe(out), indent=2))
    else:
        typer.echo(_fmt_check(problem, report))
        typer.echo(_fmt_separation(separation))
    if not report.ok or collide:
        raise typer.Exit(1)


def _separation(problem, profile) -> dict:
    """The steady-state spacing of the target pattern (:mod:`~..analysis.separation`), and
    with a robot profile its verdict against the body radius; a profile without a radius
    is invalid input here (exit 2)."""
    from mobius_formation.analysis.separation import (
        SEPARATION_MARGIN_M,
        separation_verdict,
        steady_state_spacing,
    )

    sp = steady_state_spacing(
        problem.geometry,
        problem.n,
        problem.pattern,
        phase_offsets=problem.phase_offsets,
        graph=problem.graph,
    )
    out = {**sp.summary(), "verdict": "info", "message": sp.explanation}
    if profile is None:
        return out
    if not profile.radius_m > 0:
        _err(
            f"error: robot profile {profile.name!r}: radius_m (body radius [m]) is not set; the "
            "robot separation check needs it"
        )
    verdict, message = separation_verdict(sp, profile.radius_m, SEPARATION_MARGIN_M)
    out.update(
        verdict=verdict,
        message=message,
        radius_m=profile.radius_m,
        margin_m=SEPARATION_MARGIN_M,
        contact_m=2.0 * profile.radius_m,
    )
    return out


def _fmt_separation(sep: dict) -> str:
    head = "robot separation (the theorems keep the geofence, not the robots apart): "
    if sep["verdict"] == "info":
        g = sep["guaranteed_m"]
        return (
            f"{head}steady-state spacing {g:.4g} m (lower bound the pattern guarantees); "
            f"{sep['message']}"
        )
    tag = {"collide": "REFUSED: ", "warn": "warning: ", "ok": ""}[sep["verdict"]]
    return f"{head}{tag}{sep['message']}"


@app.command()
def run(
    scenario: ScenarioArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="Results folder.")] = Path("out"),
    t_final: Annotated[float | None, typer.Option(help="Override the horizon [s].")] = None,
    samples: Annotated[
        int | None,
        typer.Option(help="Override the number of output samples (evenly spaced, both ends)."),
    ] = None,
    plane: Annotated[
        str | None, typer.Option(help="Plane integrated: original | transformed.")
    ] = None,
    method: Annotated[
        str | None,
        typer.Option(
            help="Integration engine: auto (default: chosen by cost, see docs/performance.md), "
            "chart-numba, radau-numba, multirate, radau (scipy reference), chart."
        ),
    ] = None,
    rtol: Annotated[
        float | None, typer.Option(help="Relative local error tolerance (dimensionless).")
    ] = None,
    atol: Annotated[
        float | None, typer.Option(help="Absolute local error tolerance (normalised units).")
    ] = None,
    progress: Annotated[
        bool | None,
        typer.Option(
            "--progress/--no-progress",
            help="Show a progress bar in simulated seconds (default: when stderr is a terminal).",
        ),
    ] = None,
    plots: Annotated[bool, typer.Option("--plots", help="Also write the figure set.")] = False,
    tolerance_check: Annotated[
        bool,
        typer.Option(
            "--tolerance-check",
            help="Run again at 10x tighter rtol and atol; report the final-state difference "
            "and whether the verdicts agree (also in summary.json).",
        ),
    ] = False,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite",
            help="Replace an existing results folder --out as a whole (figures included).",
        ),
    ] = False,
    max_wall: Annotated[
        float | None,
        typer.Option(
            "--max-wall",
            help="Stop after this many seconds of wall time and write the partial result "
            "(status wall_time_exceeded).",
        ),
    ] = None,
) -> None:
    """Simulate a scenario; write its results folder --out (summary.json, scenario.json,
    trajectory.csv, steps.csv, results.nc, results.mat, manifest.json).

    Ctrl-C (SIGINT) or SIGTERM finishes the current step and writes the partial result
    (status interrupted, the time reached) before exiting with code 130.
    """
    problem = _load(scenario, refusing=True)
    try:  # before computing anything: a long run must not be lost to a bad path
        check_output_folder(out, overwrite)
    except ResultsFolderError as exc:
        _err(f"error: --out {exc.path}: {exc.reason}")
    settings = simulation_settings(scenario)
    changes = {
        k: v
        for k, v in (("t_final", t_final), ("samples", samples), ("plane", plane))
        if v is not None
    }
    try:
        if changes:
            problem = problem.replace(**changes)
    except ValueError as exc:
        _err(f"error: {exc}")
    report = check_feasibility(problem)
    if not report.ok:
        typer.echo(f"refusing to run {scenario}: it breaks a hypothesis of the theorems:", err=True)
        for v in report.violations:
            typer.echo(f"  - {v}", err=True)
        raise typer.Exit(1)
    if max_wall is not None and not (math.isfinite(max_wall) and max_wall > 0):
        _err(f"error: --max-wall: must be a positive number of seconds, got {max_wall!r}")
    try:
        solver = SolverSettings(
            rtol=settings.rtol, atol=settings.atol, resolution_floor=settings.resolution_floor
        ).replace(method=method, rtol=rtol, atol=atol)
    except ValueError as exc:
        _err(f"error: {exc}")
    from mobius_formation.sim.engines.cache import compile_notice
    from mobius_formation.sim.engines.handover import choose_plan

    try:  # the plan simulate() will make (a cold auto run: reference engines, see choice;
        # the background compile starts here, so the note says what is happening)
        plan = choose_plan(solver, problem.graph, problem.t_final, background=True)
    except ValueError as exc:
        _err(f"error: {exc}")
    if "cold start" in plan.label:
        typer.echo(f"note: {plan.label.removeprefix('auto: ')}", err=True)
    else:
        notice = compile_notice([plan.first] + ([plan.then] if plan.then else []))
        if notice:
            typer.echo(notice, err=True)
    with _stop_on_signals() as stop:
        typer.echo(
            f"simulating {problem.name} ({problem.n} agents, t_final = "
            f"{problem.t_final:g} s); Ctrl-C stops and keeps the result so far",
            err=True,
        )
        sim_kw = dict(
            check=False,
            progress=progress,
            max_wall_time=max_wall,
            stop=stop,
            orbit_tol=settings.converge_orbit_tol,
            q_tol=settings.converge_q_tol,
        )
        try:
            res = simulate(problem, settings=solver, **sim_kw)
        except ValueError as exc:
            _err(f"error: {exc}")
        if tolerance_check and not stop():
            tight = solver.replace(rtol=solver.rtol / 10, atol=solver.atol / 10)
            try:
                res.tolerance_check = compare_runs(res, simulate(problem, settings=tight, **sim_kw))
            except ValueError as exc:  # the first run is kept whatever the rerun does
                res.tolerance_check = {"error": str(exc), "rtol": [solver.rtol, tight.rtol]}
    try:
        paths = write_results(res, out, overwrite=overwrite)
    except OSError as exc:
        _err(f"error: could not write the results to {out}: {exc}")
    d = res.diagnostics
    typer.echo(
        f"{problem.name}: {res.status} (t = {res.t[-1]:.6g} s of {problem.t_final:g} s, "
        f"{d.wall_time_s:.2f} s wall, {d.rhs_evaluations} RHS evaluations)"
    )
    typer.echo(res.message)
    typer.echo(
        f"  closest to the barrier 1 - |E|/delta_T = {d.min_barrier_gap:.3g}  "
        f"(D/delta_T^2 = 10^{d.min_log10_D_ratio:.2f}, agent {d.min_D_agent}, "
        f"t = {d.min_D_time:.4g} s)"
    )
    typer.echo(
        f"  min geofence clearance {d.min_fence_clearance_m:.4g} m (agent "
        f"{d.min_fence_clearance_agent}, t = {d.min_fence_clearance_time:.4g} s)"
    )
    if d.min_pair_distance_pair is None:
        typer.echo("  closest two agents     none (one agent)")
    else:
        typer.echo(
            f"  closest two agents     {d.min_pair_distance_m:.4g} m apart (centres; agents "
            f"{d.min_pair_distance_pair[0]} and {d.min_pair_distance_pair[1]}, t = "
            f"{d.min_pair_distance_time:.4g} s; not kept apart by the theorems)"
        )
    if d.handoff is not None and d.handoff.get("reason") == "step_failed":
        typer.echo(
            f"  per-agent steps        from t = {d.handoff['t']:.4g} s "
            f"({d.handoff['continued_with']}: the shared step failed there)"
        )
    elif d.handoff is not None:
        typer.echo(
            f"  barrier chart          from t = {d.handoff['t']:.4g} s "
            f"({len(d.chart_switches)} chart switches)"
        )
    typer.echo(f"  max |s~|/delta_S       {d.max_speed_error_ratio:.6f}")
    typer.echo(
        f"  V non-increasing       {d.lyapunov_nonincreasing} "
        f"(V: {d.V_initial:.6g} -> {d.V_final:.6g})"
    )
    typer.echo(f"  final |q|              {d.final_order_parameter:.6f}")
    typer.echo(f"  final orbit error      {d.final_max_orbit_error_m:.4g} m")
    tc = res.tolerance_check
    if tc is not None and "error" in tc:
        typer.echo(f"  tolerance check        rerun failed: {tc['error']}")
    elif tc is not None:
        typer.echo(
            f"  tolerance check        rtol {tc['rtol'][0]:g} vs {tc['rtol'][1]:g}: final "
            f"positions differ by {tc['final_position_difference_m']:.3g} m (max over the run "
            f"{tc['max_position_difference_m']:.3g} m); verdicts "
            + (
                "agree"
                if tc["verdicts_agree"]
                else "DIFFER: "
                + ", ".join(
                    f"{k} {v['a']} vs {v['b']}" for k, v in tc["verdicts"].items() if not v["agree"]
                )
            )
        )
    typer.echo(f"wrote {', '.join(str(p) for p in paths.values())}")
    if plots:
        from mobius_formation.cli import plots as cli_plots

        cli_plots.after_run(res, out)
    code = {"success": 0, "barrier_resolution_lost": 3, "interrupted": 130}.get(res.status, 4)
    raise typer.Exit(code)


@app.command()
def warmup() -> None:
    """Compile the numerical kernels of the compiled engines now (once after installing, e.g.
    in an image or CI), so that no later run waits for it or falls back to the reference
    engines on a cold cache."""
    from mobius_formation.sim.engines.cache import kernels_needing_compile
    from mobius_formation.sim.engines.warmup import COMPILED_ENGINES, main

    cold = kernels_needing_compile(COMPILED_ENGINES)
    typer.echo(
        f"compiling {', '.join(cold)} (about a minute)" if cold else "kernels already compiled",
        err=True,
    )
    raise typer.Exit(main([]))


@contextlib.contextmanager
def _stop_on_signals():
    """Within the block, SIGINT and SIGTERM set a flag (a second SIGINT raises
    KeyboardInterrupt); yields the ``stop`` callable that reads it."""
    flag = threading.Event()

    def handler(signum, frame):
        if flag.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        flag.set()

    sigs = [signal.SIGINT, signal.SIGTERM]
    if threading.current_thread() is not threading.main_thread():
        yield flag.is_set
        return
    old = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield flag.is_set
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _register_subcommands() -> None:
    """Commands living in their own modules (figures; robots)."""
    from mobius_formation.cli import arena as cli_arena
    from mobius_formation.cli import compare as cli_compare
    from mobius_formation.cli import plots as cli_plots
    from mobius_formation.cli import robots as robot_cli

    cli_plots.register(app)
    robot_cli.register(app)
    cli_arena.register(app)
    cli_compare.register(app)


_register_subcommands()


#: Exit code of an internal error (a bug of mobius-formation, not of the scenario or the
#: options): BSD's ``EX_SOFTWARE``, apart from every refusal and run status.
EXIT_INTERNAL_ERROR = 70


def main(argv: list[str] | None = None) -> int:
    """The ``mobius-formation`` command: :data:`app`, with an internal error (any exception
    the commands do not turn into their own exit code) reported as one, exit code
    :data:`EXIT_INTERNAL_ERROR`, and never as exit 1 ("breaks a hypothesis")."""
    import traceback

    from mobius_formation.cli.robots import ros_args_to_options

    try:
        argv = ros_args_to_options(sys.argv[1:] if argv is None else list(argv))
    except ValueError as exc:  # ROS 2 arguments this command does not take
        typer.echo(f"error: {exc}", err=True)
        return 2
    try:
        app(args=argv, standalone_mode=True)
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 2)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        return 130
    except Exception as exc:  # noqa: BLE001 -- the one place that reports a bug as a bug
        typer.echo(traceback.format_exc(), err=True)
        typer.echo(
            f"internal error: {type(exc).__name__}: {exc}\n"
            "This is a bug in mobius-formation, not a problem with your scenario or options "
            "(the traceback is above; please report it). Results already written are kept. "
            f"Exit code {EXIT_INTERNAL_ERROR}.",
            err=True,
        )
        return EXIT_INTERNAL_ERROR
    return 0


def _entry() -> None:  # pragma: no cover -- the console script
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
