"""``mobius-formation tune``: the command over :func:`mobius_formation.design.tune.tune` (options,
the pre-flight text of the winner, the tuned scenario file).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np

from mobius_formation.config.robots import RobotProfile
from mobius_formation.config.scenario import write_scenario
from mobius_formation.design.tune import StartSets, TuneError, TuneResult, tune, tuned_scenario


def _opt(help: str):
    import typer

    return typer.Option(help=help)


def _arg(help: str):
    import typer

    return typer.Argument(help=help)


def cli_tune(
    scenario: Annotated[str, _arg("Scenario: built-in name or TOML path.")],
    robot: Annotated[str, _opt("Robot profile: khepera4 or a TOML file.")] = "khepera4",
    rate: Annotated[float, _opt("Loop rate [Hz] of the sampled loop.")] = 50.0,
    margin: Annotated[float, _opt("Required worst-case body clearance to the walls [m].")] = 0.05,
    starts: Annotated[
        str, _opt("random:B (B random feasible start sets) or a CSV start,agent,x,y,theta_deg.")
    ] = "random:100",
    out: Annotated[Path, _opt("Output folder.")] = Path("out/tune"),
    trials: Annotated[int, _opt("Optuna trials.")] = 40,
    search_starts: Annotated[
        int, _opt("Start sets used during the search (the winner is checked on all).")
    ] = 16,
    horizon: Annotated[float | None, _opt("Converge within this [s] (default t_final).")] = None,
    latency: Annotated[float, _opt("Command latency [s].")] = 0.0,
    tune_orbit: Annotated[bool, _opt("Also search the orbit radius (concentric with C').")] = False,
    seed: Annotated[int, _opt("Seed of the sampler and of random starts.")] = 0,
    timeout: Annotated[float | None, _opt("Wall-time budget of the search [s].")] = None,
    verify_preflight: Annotated[
        int, _opt("Run preflight() itself on this many tightest start sets.")
    ] = 3,
) -> None:
    """Tune gains for a body margin in the sampled loop; write tuned.toml, trials.csv,
    pareto.csv, pareto.png, preflight.txt (and arena.png) to --out."""

    import typer

    from mobius_formation.config.arena import ArenaError, arena_of
    from mobius_formation.config.robots import ProfileError, get_profile
    from mobius_formation.config.scenario import ScenarioError, load_scenario, read_scenario_table

    try:
        problem = load_scenario(scenario)
        base = read_scenario_table(scenario)[0]
        profile = get_profile(robot)
        if not (math.isfinite(rate) and rate > 0):
            raise TuneError(f"must be > 0 Hz, got {rate}", "--rate")
        if trials < 1:
            raise TuneError(f"must be >= 1, got {trials}", "--trials")
        ss = StartSets.parse(starts, problem.n, seed)
        arena = arena_of(problem)
        res = tune(
            problem,
            profile,
            ss,
            margin=margin,
            rate_hz=rate,
            horizon=horizon,
            latency_s=latency,
            trials=trials,
            search_starts=search_starts,
            tune_orbit=tune_orbit,
            seed=seed,
            timeout_s=timeout,
            arena=arena,
            progress=False,
            log=lambda r: typer.echo(
                f"trial {r['trial']:3d}: worst time to converge "
                f"{r['worst_time_to_converge']:.4g} s, worst body clearance "
                f"{r['min_body_clearance_m']:.4g} m, crossed {r['crossed']}, "
                f"{'feasible' if r['feasible'] else 'infeasible'}",
                err=True,
            ),
        )
    except (ScenarioError, ProfileError, TuneError, ArenaError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    out.mkdir(parents=True, exist_ok=True)
    res.trials.to_csv(out / "trials.csv", index=False)
    res.pareto.to_csv(out / "pareto.csv", index=False)
    from mobius_formation.plotting.sweep import pareto_figure

    pareto_figure(res.trials, res.pareto, margin, out / "pareto.png")
    typer.echo(
        f"{len(res.trials)} trials in {res.wall_time_s:.1f} s on {res.info['search_starts']} "
        f"start sets; Pareto front: {len(res.pareto)} points ({out / 'pareto.csv'})"
    )
    if res.best is None:
        typer.echo(f"no gains found: {res.reason}")
        raise typer.Exit(1)
    data = tuned_scenario(base, res.best, ss, res.info)
    write_scenario(data, out / "tuned.toml")
    if arena is not None:
        from mobius_formation.plotting.sweep import arena_figure

        x, y, _ = ss.poses(res.best)
        arena_figure(arena, res.best.geometry, out / "arena.png", x.ravel(), y.ravel())
    text = preflight_text(res, ss, profile, verify_preflight, arena)
    (out / "preflight.txt").write_text(text)
    typer.echo(text)
    typer.echo(f"wrote {out / 'tuned.toml'}, {out / 'preflight.txt'}")


def preflight_text(
    res: TuneResult, starts: StartSets, profile: RobotProfile, k: int, arena=None
) -> str:
    """The winner's report: worst case over every start set in the vectorised sampled loop,
    and :func:`~mobius_formation.robot.preflight.preflight` itself on the ``k`` start sets
    with the smallest body clearance."""
    from mobius_formation.robot.preflight import format_report, preflight

    best, ev, info = res.best, res.best_eval, res.info
    g = best.gains
    o = ev["per_start"]
    lines = [
        f"tuned gains: kappa1 = {g.kappa1:.6g}, kappa2 = {g.kappa2:.6g}, K = {g.K:.6g}, "
        f"s_d = {g.s_d:.6g}, delta_S = {g.delta_S:.6g}; orbit radius "
        f"{best.geometry.orbit_radius:.6g} m",
        f"sampled loop at {info['rate_hz']:g} Hz (latency {info['latency_s']:g} s), "
        f"{profile.name}, {info['starts']} start sets, horizon {info['horizon']:g} s:",
        f"  worst body clearance {ev['min_body_clearance_m']:.4g} m (margin {info['margin']:g} m)",
        f"  time to converge: worst {ev['worst_time_to_converge']:.4g} s, median "
        f"{ev['median_time_to_converge']:.4g} s",
        f"  barrier crossed in {ev['crossed']} start sets; min D/delta_T^2 = "
        f"{ev['min_D_ratio']:.3g}",
        f"  requested |v| <= {ev['max_v']:.4g} m/s (limit {profile.v_max:g}), |omega| <= "
        f"{ev['max_omega']:.4g} rad/s (limit {profile.omega_max:.4g}), wheels <= "
        f"{ev['max_wheel']:.4g} m/s (limit {profile.wheel_speed_max:g})",
    ]
    order = np.argsort(o.min_body_clearance_m)[:k]
    x, y, th = starts.poses(best)
    from mobius_formation.model.problem import InitialState

    pf_profile = profile
    if arena is not None:
        # C' is already shrunk by the robot radius (+ safety distance): for the pre-flight it
        # is the boundary of the robot *centres*, so its body item is checked with radius 0;
        # the body clearance to the polygon's walls is the sampled loop's, above
        import dataclasses

        pf_profile = dataclasses.replace(profile, radius_m=0.0)
        lines.append(
            "  (pre-flight below: C' bounds robot centres -- it is the arena polygon shrunk by "
            f"robot_radius {arena.robot_radius:g} m + safety_distance {arena.safety_distance:g} "
            "m -- so its body item uses radius 0)"
        )
    verdicts = []
    for b in order:
        r = best.geometry.to_normalised(x[b] + 1j * y[b])
        v = g.s_d * best.geometry.orbit_radius / np.abs(best.geometry.f_prime(r))
        pb = best.replace(initial=InitialState(x[b], y[b], v, th[b]), name=f"start set {b}")
        rep = preflight(pb, pf_profile, info["rate_hz"], info["horizon"])
        verdicts.append(rep.ok)
        lines.append("")
        lines.append(format_report(pb, rep))
    lines.append("")
    lines.append(
        f"preflight on the {len(order)} tightest start sets: "
        f"{sum(verdicts)} GO, {len(verdicts) - sum(verdicts)} NO-GO"
    )
    return "\n".join(lines)
