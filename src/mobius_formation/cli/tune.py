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
from mobius_formation.design.tune import (
    StartSets,
    TuneError,
    TuneResult,
    filter_by_default,
    tune,
    tuned_scenario,
)


def _opt(help: str):
    import typer

    return typer.Option(help=help)


def _flag(decls: str, help: str):
    import typer

    return typer.Option(decls, help=help)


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
    separation: Annotated[
        float | None,
        _opt(
            "Reject trials that bring two robot centres closer than this [m] "
            "(default 2 * the robot's radius: contact; 0: off)."
        ),
    ] = None,
    jobs: Annotated[int, _opt("Trials evaluated at once in local worker processes.")] = 1,
    dask: Annotated[
        str | None, _opt("Evaluate trials on Dask: local:N (a LocalCluster) or tcp://host:port.")
    ] = None,
    storage: Annotated[
        Path | None, _opt("Optuna journal file; running again with it resumes the study.")
    ] = None,
    safety_filter: Annotated[
        bool | None,
        _flag(
            "--safety-filter/--no-safety-filter",
            "Tune for the loop with the QP safety filter (robots --safety-filter): every trial's "
            "start sets run through it. Default: on when two or more robots keep a "
            "--separation (the default, body contact), off otherwise.",
        ),
    ] = None,
    faults: Annotated[
        str | None,
        _opt(
            "Tune under a lab's faults: 'khepera-mocap-lab' or a .toml (the pre-flight's fault "
            "model; start set b draws seed + b). --latency must then be 0."
        ),
    ] = None,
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
        if dask is not None:  # an address that does not answer: refused before anything runs
            from mobius_formation.design.tune import connect_dask, parse_dask

            if parse_dask(dask)[0] == "address":
                connect_dask(dask).close()
        ss = StartSets.parse(starts, problem.n, seed)
        arena = arena_of(problem)
        filt = fm = None
        if safety_filter is None:
            safety_filter = filter_by_default(problem, profile, separation)
        if safety_filter:
            from mobius_formation.sim.safety_filter import SafetyFilter

            filt = SafetyFilter(latency_s=latency)
        if faults is not None:
            from mobius_formation.config.faults import FaultError, get_faults

            try:
                fm = get_faults(faults)
            except (FaultError, ValueError, OSError) as exc:
                raise TuneError(str(exc), "--faults") from None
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
            separation=separation,
            jobs=jobs,
            dask=dask,
            storage=storage,
            log=lambda r: typer.echo(_trial_line(r), err=True),
            safety_filter=filt,
            faults=fm,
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
    for p in res.info.get("first_trials", []):
        typer.echo(
            f"enqueued first (linearisation predicts convergence in "
            f"{p['predicted_time_to_converge']:.4g} s): orbit speed {p['orbit_speed_m_s']:.3g} "
            f"m/s, barrier rate {p['barrier_rate_per_s']:.3g}/s, phase rate "
            f"{p['phase_rate_per_s']:.3g}/s, speed time constant {p['speed_tau_s']:.3g} s"
        )
    ff = res.info.get("first_feasible_trial")
    typer.echo(f"first feasible trial: {ff if ff is not None else 'none'}")
    if res.best is None:
        typer.echo(f"no gains found: {res.reason}")
        raise typer.Exit(1)
    ss = res.starts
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


def _trial_line(r: dict) -> str:
    if "error" in r:
        return f"trial {r['trial']:3d}: invalid ({r['error']})"
    return (
        f"trial {r['trial']:3d}: worst time to converge {r['worst_time_to_converge']:.4g} s "
        f"(linearised {r['predicted_time_to_converge']:.4g} s), worst body clearance "
        f"{r['min_body_clearance_m']:.4g} m, closest centres {r['min_pair_distance_m']:.4g} m, "
        f"crossed {r['crossed']:g}, {'feasible' if r['feasible'] else 'infeasible'}"
    )


def preflight_text(
    res: TuneResult, starts: StartSets, profile: RobotProfile, k: int, arena=None
) -> str:
    """The winner's report: worst case over every start set in the vectorised sampled loop,
    and :func:`~mobius_formation.robot.preflight.preflight` itself on the ``k`` start sets
    with the smallest body clearance."""
    from mobius_formation.robot.preflight import format_report

    best, ev, info = res.best, res.best_eval, res.info
    g = best.gains
    lines = [
        f"tuned gains: kappa1 = {g.kappa1:.6g}, kappa2 = {g.kappa2:.6g}, K = {g.K:.6g}, "
        f"s_d = {g.s_d:.6g}, delta_S = {g.delta_S:.6g}; orbit radius "
        f"{best.geometry.orbit_radius:.6g} m",
        f"sampled loop at {info['rate_hz']:g} Hz (latency {info['latency_s']:g} s), "
        f"{profile.name}, {info['starts']} start sets, horizon {info['horizon']:g} s:",
        f"  worst body clearance {ev['min_body_clearance_m']:.4g} m (margin {info['margin']:g} m)",
        f"  time to converge: worst {ev['worst_time_to_converge']:.4g} s, median "
        f"{ev['median_time_to_converge']:.4g} s",
        f"  closest two robot centres {ev['min_pair_distance_m']:.4g} m (separation "
        f"{info['separation']:g} m)",
        f"  barrier crossed in {ev['crossed']} start sets; min D/delta_T^2 = "
        f"{ev['min_D_ratio']:.3g}",
        f"  requested |v| <= {ev['max_v']:.4g} m/s (limit {profile.v_max:g}), |omega| <= "
        f"{ev['max_omega']:.4g} rad/s (limit {profile.omega_max:.4g}), wheels <= "
        f"{ev['max_wheel']:.4g} m/s (limit {profile.wheel_speed_max:g})",
    ]
    if arena is not None:
        lines.append(
            "  (pre-flight below: C' bounds robot centres -- it is the arena polygon shrunk by "
            f"robot_radius {arena.robot_radius:g} m + safety_distance {arena.safety_distance:g} "
            "m -- so its body item uses radius 0; contact between robots is judged here with "
            f"the {profile.name} radius {profile.radius_m:g} m)"
        )
    checks = preflight_verdicts(res, profile, k, arena)
    for c in checks:
        lines.append("")
        lines.append(format_report(c["problem"], c["report"]))
        if arena is not None and profile.radius_m > 0:
            lines.append(
                f"robot contact (radius {profile.radius_m:g} m): closest centres "
                f"{c['min_pair_distance_m']:.4g} m vs 2*radius {2 * profile.radius_m:.4g} m: "
                f"{'ok' if c['no_contact'] else 'CONTACT'}"
            )
        lines.append(f"verdict {c['label']}: {'GO' if c['go'] else 'NO-GO'}")
    go = sum(c["go"] for c in checks)
    lines.append("")
    lines.append(
        f"preflight on the {len(checks)} tightest start sets: {go} GO, {len(checks) - go} NO-GO"
    )
    return "\n".join(lines)


def preflight_verdicts(res: TuneResult, profile: RobotProfile, k: int, arena=None) -> list[dict]:
    """:func:`~mobius_formation.robot.preflight.preflight` itself on the winner's ``k``
    tightest start sets (smallest body clearance, closest pair, slowest convergence, in turn).

    GO is the pre-flight's verdict and, for an arena (where the pre-flight runs with radius 0
    because ``C'`` already bounds the robot centres), no two centres closer than twice the
    robot's radius over its run.

    Returns
    -------
    list of dict
        ``start`` (index), ``label``, ``problem``, ``report``, ``min_pair_distance_m``,
        ``no_contact``, ``go``.
    """
    import dataclasses

    from mobius_formation.model.problem import InitialState
    from mobius_formation.robot.preflight import preflight

    best, info = res.best, res.info
    o = res.best_eval["per_start"]
    starts = res.starts
    picks: list[int] = []
    rankings = (
        np.argsort(o.min_body_clearance_m),
        np.argsort(o.min_pair_distance_m),
        np.argsort(-np.nan_to_num(o.time_to_converge, nan=np.inf)),
    )
    for depth in range(starts.count):
        for r in rankings:
            b = int(r[depth])
            if b not in picks and len(picks) < k:
                picks.append(b)
        if len(picks) >= k:
            break
    from mobius_formation.robot.fleet import FleetOptions

    x, y, th = starts.poses(best)
    g = best.gains
    pf_profile = dataclasses.replace(profile, radius_m=0.0) if arena is not None else profile
    filt = res.safety_filter  # the loop the trials ran (widened for faults by preflight)
    if filt is not None:
        filt = dataclasses.replace(filt, latency_s=max(filt.latency_s, info["latency_s"]))
        if arena is not None:
            filt = dataclasses.replace(filt, min_separation_m=filt.separation(profile))
    out = []
    for b in picks:
        r = best.geometry.to_normalised(x[b] + 1j * y[b])
        v = g.s_d * best.geometry.orbit_radius / np.abs(best.geometry.f_prime(r))
        pb = best.replace(initial=InitialState(x[b], y[b], v, th[b]), name=f"start set {b}")
        opts = None
        if res.faults is not None:  # start set b's faults, as the trials drew them
            seed = int(info.get("fault_seed", 0)) + b
            opts = FleetOptions(faults=res.faults, seed=seed, cmd_timeout_s=1e9)
        elif info["latency_s"]:
            opts = FleetOptions(cmd_latency_s=info["latency_s"], cmd_timeout_s=1e9)
        rep = preflight(
            pb, pf_profile, info["rate_hz"], info["horizon"], safety_filter=filt,
            fleet_options=opts,
        )  # fmt: skip
        d = float(rep.summary.get("min_pair_distance_m", math.inf))
        no_contact = profile.radius_m <= 0 or d >= 2 * profile.radius_m
        out.append(
            {
                "start": b,
                "label": starts.label(b),
                "problem": pb,
                "report": rep,
                "min_pair_distance_m": d,
                "no_contact": no_contact,
                "go": bool(rep.ok and no_contact),
            }
        )
    return out
