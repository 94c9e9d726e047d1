"""CLI commands for robots (``preflight``, ``robots``, ``fleet-sim``).

Exit codes: 0 success / GO / interrupted; 1 NO-GO pre-flight or refused start (NO-GO
pre-flight without ``--force``, infeasible initial state); 2 invalid input; 3 safety stop;
4 no poses (no pose publisher or no valid pose within ``--wait``); 5 no command subscriber;
6 another writer on a command topic (one controller per fleet); 7 internal error.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Annotated

import typer

ScenarioArg = Annotated[
    str,
    typer.Argument(metavar="SCENARIO", help="Built-in scenario name or path to a TOML file."),
]
RobotOpt = Annotated[str, typer.Option("--robot", help="Robot profile: 'khepera4' or a .toml.")]
RateOpt = Annotated[float, typer.Option("--rate", help="Control loop rate [Hz].")]
TransportOpt = Annotated[
    str,
    typer.Option(
        "--transport",
        help="ros2 (Cyclone DDS, no ROS install), rclpy (a ROS 2 node; needs a Python with "
        "rclpy, e.g. .venv-rclpy) or ros1.",
    ),
]
RobotsOpt = Annotated[
    str | None,
    typer.Option(
        "--robots", help="Comma-separated robot names in agent order (default k1,k2,...)."
    ),
]
PoseStyleOpt = Annotated[
    str,
    typer.Option(
        "--pose-style",
        help="vrpn_client_ros (/vrpn_client_node/<name>/pose) or vrpn_mocap "
        "(/vrpn_mocap/<name>/pose).",
    ),
]
PosePatternOpt = Annotated[
    str | None,
    typer.Option("--pose-topic", help="Pose topic pattern with {name}; overrides --pose-style."),
]
CmdPatternOpt = Annotated[
    str, typer.Option("--cmd-topic", help="Command topic pattern with {name}.")
]
TopicOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--topic", help="Per-robot override ROBOT.pose=TOPIC or ROBOT.cmd=TOPIC (repeatable)."
    ),
]


FilterOpt = Annotated[
    bool,
    typer.Option(
        "--safety-filter/--no-safety-filter",
        help="Sampled-data safety filter: predict each robot over the next tick (exact unicycle "
        "arc, plus --latency) and replace commands that would bring the barrier margin or the "
        "body clearance below their floors by the nearest admissible one.",
    ),
]
FilterMarginOpt = Annotated[
    float,
    typer.Option(
        "--filter-margin",
        help="Safety filter floor of the predicted barrier margin D/delta_T^2 [-].",
    ),
]
FilterClearanceOpt = Annotated[
    float,
    typer.Option(
        "--filter-clearance",
        help="Safety filter floor of the predicted body clearance to the geofence [m] "
        "(robot centre clearance minus the profile's radius).",
    ),
]
FilterStandstillOpt = Annotated[
    float,
    typer.Option(
        "--standstill-after",
        help="Safety filter: a robot held at a stop this long [s] while its nominal command "
        "drives turns towards a free heading for 3 s (breaks deadlocks; 0: off).",
    ),
]
LatencyOpt = Annotated[
    float,
    typer.Option(
        "--latency",
        help="Command latency [s]: simulated in preflight, and the bound the safety filter "
        "predicts with.",
    ),
]


LeaveAfterOpt = Annotated[
    float | None,
    typer.Option(
        "--leave-after",
        help="Remove a robot from the graph after this long without a valid pose [s] (the "
        "others re-form the target; it gets zeros and stays an obstacle at its last pose).",
    ),
]
RejoinOpt = Annotated[
    bool,
    typer.Option(
        "--rejoin",
        help="With --leave-after: add a removed robot back when its poses return and the new "
        "formation passes the feasibility check.",
    ),
]
KillOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--kill",
        help="ROBOT@T - the robot dies T s after the first command: no poses, it does not "
        "move (repeatable).",
    ),
]
ReviveOpt = Annotated[
    list[str] | None,
    typer.Option("--revive", help="ROBOT@T - a killed robot comes back at T s (repeatable)."),
]


def _membership(leave_after: float | None, rejoin: bool, problem):
    if leave_after is not None and problem.phase_offsets is not None:
        _err(
            "error: --leave-after: phase offsets (offset synchronization) are not supported "
            "with robots leaving and rejoining the graph"
        )
    if leave_after is None:
        if rejoin:
            _err("error: --rejoin needs --leave-after S (when a robot leaves the graph)")
        return None
    from mobius_formation.robot.loop import MembershipRule

    try:
        return MembershipRule(leave_after, rejoin)
    except ValueError as exc:
        _err(f"error: {exc}")


def _kills(kill: list[str] | None, revive: list[str] | None, names: list[str]):
    from mobius_formation.robot.fleet import KillSchedule

    try:
        return KillSchedule.parse(kill or [], revive or [], names)
    except ValueError as exc:
        _err(f"error: {exc}")


def _min_separation(value: float | None, profile) -> float:
    """``--min-separation``: default twice the body radius; refused without a radius."""
    if value is None:
        if not profile.radius_m > 0:
            _err(
                f"error: --min-separation: robot profile {profile.name!r} has no radius_m (body "
                "radius [m]) for the default 2*radius; give --min-separation M (0: off)"
            )
        return 2.0 * profile.radius_m
    if not (value >= 0 and value < float("inf")):
        _err(f"error: --min-separation must be a distance >= 0 m (0: off), got {value}")
    return value


def _filter(on: bool, margin: float, clearance: float, latency: float, standstill: float = 1.0):
    if not on:
        return None
    from mobius_formation.sim.safety_filter import SafetyFilter

    if not (standstill >= 0 and standstill < float("inf")):
        _err(f"error: --standstill-after must be a time >= 0 s (0: off), got {standstill}")
    try:
        return SafetyFilter(
            min_barrier_margin=margin, min_body_clearance_m=clearance, latency_s=latency,
            standstill_after_s=standstill or None,
        )  # fmt: skip
    except ValueError as exc:
        _err(f"error: {exc}")


def _rclpy_topics(transport: str, topics) -> None:
    """``--transport rclpy``: every topic must be a valid ROS 2 name (checked before anything
    runs)."""
    if transport != "rclpy":
        return
    from mobius_formation.robot.transports.rclpy_transport import check_topics

    try:
        check_topics(topics)
    except ValueError as exc:
        _err(f"error: {exc}")


def _domain(transport: str, domain: int | None) -> None:
    """ROS 2 domain (``--domain`` or ``ROS_DOMAIN_ID``): an integer 0..232 (the largest that
    the DDS port mapping allows)."""
    import os

    if transport == "ros1":
        return
    src = "--domain" if domain is not None else "ROS_DOMAIN_ID"
    val = domain if domain is not None else os.environ.get("ROS_DOMAIN_ID", "0")
    try:
        d = int(val)
    except ValueError:
        d = -1
    if not 0 <= d <= 232:
        _err(f"error: {src}: a ROS 2 domain is an integer from 0 to 232, got {val!r}")


def _transport(transport: str, lockstep: bool) -> None:
    """Check ``--transport`` (and that rclpy imports for ``rclpy``, before anything runs); the
    ``--lockstep`` combination."""
    from mobius_formation.robot.transports import LOCKSTEP_TRANSPORTS, TRANSPORTS

    if transport not in TRANSPORTS:
        _err(f"error: --transport {transport!r}: use one of {', '.join(TRANSPORTS)}")
    if lockstep and transport not in LOCKSTEP_TRANSPORTS:
        _err(f"error: --lockstep works over --transport {' or '.join(LOCKSTEP_TRANSPORTS)} only")
    if transport == "rclpy":
        try:
            import mobius_formation.robot.transports.rclpy_transport  # noqa: F401
        except ImportError as exc:
            _err(f"error: {exc}")


#: The ROS 2 node name whose section of a ``--params`` file ``robots`` reads.
CONTROLLER_NODE = "mobius_formation_controller"


def _params_file(ctx, value: Path | None):
    """``--params FILE.yaml``: the ROS 2 parameter-file section of the node (``--node-name``,
    default :data:`CONTROLLER_NODE`: ``mobius_formation_controller: ros__parameters: {...}``,
    or the ``/**`` wildcard) becomes the command's defaults, so flags given on the command line
    win.  Keys are the options' names with underscores (``pose_style``, ``min_margin``, ...).

    Not eager: click processes the options given on the command line in their order and the
    others after them, so every option not given is read after this callback has set
    ``ctx.default_map``; ``--node-name`` is eager, known here."""
    if value is None or ctx.resilient_parsing:
        return value
    node_name = ctx.params.get("node_name") or CONTROLLER_NODE
    try:
        import yaml
    except ImportError:
        _err(f"error: --params {value}: reading a YAML file needs PyYAML (pip install pyyaml)")

    try:
        doc = yaml.safe_load(Path(value).read_text())
    except (OSError, yaml.YAMLError) as exc:
        _err(f"error: --params {value}: {exc}")
    if not isinstance(doc, dict):
        _err(f"error: --params {value}: expected a mapping of node names, got {type(doc).__name__}")
    found: dict = {}
    sections = ("/**", node_name, "/" + node_name)
    for node in sections:  # later wins, as in ROS 2
        sec = doc.get(node)
        if sec is None:
            continue
        if not isinstance(sec, dict) or not isinstance(sec.get("ros__parameters"), dict):
            _err(f"error: --params {value}: {node}: expected a 'ros__parameters:' mapping")
        found.update(sec["ros__parameters"])
    if not any(n in doc for n in sections):
        _err(
            f"error: --params {value}: no section for node {node_name!r} (or '/**'); "
            f"found {', '.join(map(str, doc)) or 'none'}"
        )
    known = {p.name: p for p in ctx.command.params if p.name not in ("params", "node_name")}
    for key, val in found.items():
        if key not in known:
            _err(
                f"error: --params {value}: unknown parameter {key!r} in {node_name}; "
                f"known: {', '.join(sorted(known))}"
            )
        if val is None or isinstance(val, dict):
            _err(f"error: --params {value}: parameter {key!r}: expected a value, got {val!r}")
        multiple = getattr(known[key], "multiple", False)
        if multiple and not isinstance(val, list):
            val = [val]
        if not multiple and isinstance(val, list):
            _err(f"error: --params {value}: parameter {key!r}: expected one value, got a list")
        found[key] = [str(v) for v in val] if multiple else val
        try:
            known[key].process_value(ctx, found[key])  # the flag's own conversion and checks
        except Exception as exc:  # noqa: BLE001 - click's or the option's own check
            msg = getattr(exc, "message", None) or str(exc)
            _err(f"error: --params {value}: parameter {key!r}: {val!r}: {msg}")
    ctx.default_map = {**(ctx.default_map or {}), **found}
    return value


NodeNameOpt = Annotated[
    str,
    typer.Option(
        "--node-name",
        is_eager=True,
        help="ROS 2 node name of the controller with --transport rclpy (and the section of "
        "--params it reads); `--ros-args -r __node:=NAME` sets it too.",
    ),
]


def _node_name(name: str) -> str:
    from mobius_formation.robot.transports.rclpy_transport import check_node_name

    try:
        return check_node_name(name)
    except ValueError as exc:
        _err(f"error: {exc}")


def ros_args_to_options(argv: list[str]) -> list[str]:
    """Translate the ROS 2 command-line arguments ``--ros-args ... [--]`` that ``ros2 run``
    users and ``launch_ros``'s ``Node`` (which always appends ``--ros-args``) pass: ``-r
    __node:=NAME`` -> ``--node-name NAME``, ``--params-file FILE`` -> ``--params FILE``; an
    empty block is dropped.  Anything else in a block (``-p``, topic remaps, ``--log-level``,
    ...) raises :class:`ValueError` naming it and what to use instead."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a != "--ros-args":
            out.append(a)
            i += 1
            continue
        i += 1
        while i < len(argv) and argv[i] != "--ros-args":
            r = argv[i]
            if r == "--":
                i += 1
                break
            val = argv[i + 1] if i + 1 < len(argv) else None
            if (
                r in ("-r", "--remap")
                and val is not None
                and val.split(":=")[0]
                in (
                    "__node",
                    "__name",
                )
            ):
                out += ["--node-name", val.split(":=", 1)[1]]
            elif r == "--params-file" and val is not None:
                if "--params" in out:
                    raise ValueError(
                        f"--ros-args --params-file {val}: one parameter file only (--params "
                        "or --params-file)"
                    )
                out += ["--params", val]
            elif r in ("-r", "--remap"):
                raise ValueError(
                    f"--ros-args {r} {val}: only the node name (__node:=NAME) can be remapped; "
                    "topics: --pose-topic / --cmd-topic / --topic ROBOT.pose=TOPIC"
                )
            else:
                raise ValueError(
                    f"--ros-args {r}: not supported (supported: -r __node:=NAME, --params-file "
                    "FILE); parameters: --params FILE or the options themselves"
                )
            i += 2
    return out


ParamsOpt = Annotated[
    Path | None,
    typer.Option(
        "--params",
        callback=_params_file,
        help=f"ROS 2 parameter file (YAML): '{CONTROLLER_NODE}: ros__parameters:' with the "
        "options by name (rate, robot, pose_style, ...; also scenario); command-line flags win.",
    ),
]


def _err(msg: str, code: int = 2):
    typer.echo(msg, err=True)
    raise typer.Exit(code)


def _setup(scenario: str, robot: str, robots: str | None):
    from mobius_formation.config.robots import ProfileError, get_profile
    from mobius_formation.config.scenario import ScenarioError, load_scenario

    try:
        problem = load_scenario(scenario)
    except ScenarioError as exc:
        _err(f"error: {exc}")
    try:
        profile = get_profile(robot)
    except ProfileError as exc:
        _err(f"error: {exc}")
    names = (
        [n.strip() for n in robots.split(",") if n.strip()]
        if robots
        else [f"k{k + 1}" for k in range(problem.n)]
    )
    if len(names) != problem.n:
        _err(
            f"error: --robots gives {len(names)} names ({', '.join(names)}) but scenario "
            f"{problem.name!r} has {problem.n} agents"
        )
    return problem, profile, names


def _topics(names, pose_style, pose_topic, cmd_topic, topic):
    from mobius_formation.robot.transports import default_topics

    over = {}
    for t in topic or []:
        key, eq, val = t.partition("=")
        if not eq:
            _err(f"error: --topic {t!r}: expected ROBOT.pose=TOPIC or ROBOT.cmd=TOPIC")
        over[key] = val
    try:
        return default_topics(names, pose_style, pose_topic, cmd_topic, over)
    except ValueError as exc:
        _err(f"error: {exc}")


def _safety(pose_timeout, min_margin, min_clearance, min_separation=0.0):
    from mobius_formation.robot.loop import SafetyConfig

    try:
        return SafetyConfig(
            pose_timeout_s=pose_timeout,
            min_barrier_margin=min_margin,
            min_fence_clearance_m=min_clearance,
            min_separation_m=min_separation,
        )
    except ValueError as exc:
        _err(f"error: {exc}")


def _logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(message)s",
    )


def _monte_carlo(problem, profile, names, rate, duration, safety, fm, trials, seed, max_risk,
                 json_out, out, filt=None) -> None:  # fmt: skip
    """``preflight --trials``: the Monte-Carlo report, the worst episode re-run and written."""
    from mobius_formation.results import json_safe
    from mobius_formation.results.atomic import ResultsFolderError, atomic_folder
    from mobius_formation.robot.fleet import FleetOptions
    from mobius_formation.robot.preflight import format_monte_carlo, monte_carlo_preflight
    from mobius_formation.robot.preflight import preflight as run_preflight

    if out is not None:
        from mobius_formation.results.atomic import check_output_folder

        try:
            check_output_folder(out, overwrite=True)
        except ResultsFolderError as exc:
            _err(f"error: --out: {exc}")
    rep = monte_carlo_preflight(
        problem, profile, rate, fm, trials, seed, duration=duration, max_risk=max_risk,
        safety=safety, names=names, on_progress=lambda m: typer.echo(m, err=True),
        safety_filter=filt,
    )  # fmt: skip
    typer.echo(format_monte_carlo(problem, rep))
    data = {
        "ok": rep.ok, "trials": rep.trials, "seed": rep.seed, "max_risk": rep.max_risk,
        "faults": rep.faults, "items": rep.items, "worst": rep.worst,
        "feasible": rep.feasible.__dict__, **rep.summary,
    }  # fmt: skip
    if json_out is not None:
        json_out.write_text(json.dumps(json_safe(data), indent=2) + "\n")
    if out is not None:
        import csv

        from mobius_formation.results import write_results
        from mobius_formation.robot.record import run_to_result

        with atomic_folder(out, overwrite=True, manifest={"kind": "preflight monte carlo"}) as tmp:
            (tmp / "report.json").write_text(json.dumps(json_safe(data), indent=2) + "\n")
            cols = rep.episodes
            with open(tmp / "episodes.csv", "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(list(cols))
                for row in zip(*cols.values(), strict=True):
                    w.writerow([int(v) if v is True or v is False else v for v in row])
            if rep.worst:
                opts = FleetOptions(faults=fm, seed=rep.worst["seed"], cmd_timeout_s=1e9)
                one = run_preflight(
                    problem, profile, rate, duration, safety, names, fleet_options=opts,
                    safety_filter=filt,
                )  # fmt: skip
                if len(one.recorder.ticks) > 1:
                    write_results(run_to_result(problem, one.recorder), tmp / "worst")
        typer.echo(f"report, episodes and the worst episode's run written to {out}")
    raise typer.Exit(0 if rep.ok else 1)


def register(app: typer.Typer) -> None:
    """Add the robot commands to ``app``."""

    @app.command()
    def preflight(
        scenario: ScenarioArg,
        robot: RobotOpt = "khepera4",
        rate: RateOpt = 50.0,
        duration: Annotated[
            float | None, typer.Option(help="Horizon [s] (default: the scenario's t_final).")
        ] = None,
        robots: RobotsOpt = None,
        pose_timeout: Annotated[float, typer.Option(help="Pose watchdog [s].")] = 0.2,
        min_margin: Annotated[
            float, typer.Option(help="Stop-all barrier margin D/delta_T^2.")
        ] = 1e-3,
        min_clearance: Annotated[
            float, typer.Option(help="Stop-all geofence clearance [m].")
        ] = 0.0,
        latency: LatencyOpt = 0.0,
        safety_filter: FilterOpt = False,
        filter_margin: FilterMarginOpt = 0.002,
        filter_clearance: FilterClearanceOpt = 0.002,
        standstill_after: FilterStandstillOpt = 1.0,
        json_out: Annotated[Path | None, typer.Option("--json", help="Write the numbers.")] = None,
        out: Annotated[
            Path | None,
            typer.Option(
                help="Write the simulated sampled-data run in the results format here (with "
                "--trials: the report and the worst episode's run)."
            ),
        ] = None,
        trials: Annotated[
            int,
            typer.Option(
                help="Monte-Carlo episodes under the lab's faults (0: one deterministic run; "
                "with faults, the one episode of --seed)."
            ),
        ] = 0,
        seed: Annotated[int, typer.Option(help="Fault seed of the first episode.")] = 0,
        max_risk: Annotated[
            float, typer.Option(help="GO only if every item's 95 % upper bound is below this.")
        ] = 0.01,
        faults: Annotated[
            str | None,
            typer.Option(
                help="Fault profile: 'khepera-mocap-lab', 'none' or a .toml (default: the "
                "robot profile's [faults], else none)."
            ),
        ] = None,
        pose_sigma: Annotated[float | None, typer.Option(help="MoCap position noise [m].")] = None,
        yaw_sigma_deg: Annotated[float | None, typer.Option(help="MoCap yaw noise [deg].")] = None,
        noise_corr: Annotated[float | None, typer.Option(help="Noise correlation [s].")] = None,
        pose_drop: Annotated[float | None, typer.Option(help="Pose drop probability.")] = None,
        pose_delay: Annotated[float | None, typer.Option(help="Pose age at receipt [s].")] = None,
        jitter: Annotated[float | None, typer.Option(help="Latency jitter, +/- [s].")] = None,
        late_tick_prob: Annotated[float | None, typer.Option(help="Late-tick probability.")] = None,
        late_tick_max: Annotated[float | None, typer.Option(help="Largest lateness [s].")] = None,
        slip: Annotated[float | None, typer.Option(help="Wheel slip fraction [0, 1).")] = None,
        actuator_tau: Annotated[float | None, typer.Option(help="Actuator lag [s].")] = None,
        wheel_base_error: Annotated[
            float | None, typer.Option(help="Relative wheel-base error bound.")
        ] = None,
        kill: KillOpt = None,
        revive: ReviveOpt = None,
        leave_after: LeaveAfterOpt = None,
        rejoin: RejoinOpt = False,
    ) -> None:
        """Simulate the sampled-data loop under the robot's limits; a GO / NO-GO checklist."""
        import math

        from mobius_formation.config.faults import FaultError, FaultModel, get_faults
        from mobius_formation.robot.fleet import FleetOptions
        from mobius_formation.robot.preflight import format_report
        from mobius_formation.robot.preflight import preflight as run_preflight

        problem, profile, names = _setup(scenario, robot, robots)
        safety = _safety(pose_timeout, min_margin, min_clearance)
        if not latency >= 0:
            _err(f"error: --latency must be >= 0 s, got {latency}")
        membership = _membership(leave_after, rejoin, problem)
        kills = _kills(kill, revive, names)
        over = {
            "pose_sigma_m": pose_sigma,
            "yaw_sigma_rad": None if yaw_sigma_deg is None else math.radians(yaw_sigma_deg),
            "noise_corr_s": noise_corr,
            "pose_drop_probability": pose_drop,
            "pose_delay_s": pose_delay,
            "cmd_jitter_s": jitter,
            "late_tick_probability": late_tick_prob,
            "late_tick_max_s": late_tick_max,
            "slip": slip,
            "actuator_tau_s": actuator_tau,
            "wheel_base_error": wheel_base_error,
        }
        names_ = "pose-sigma yaw-sigma-deg noise-corr pose-drop pose-delay jitter late-tick-prob"
        names_ += " late-tick-max slip actuator-tau wheel-base-error"
        flags = {f: "--" + o for f, o in zip(over, names_.split(), strict=True)}
        flags["cmd_latency_s"] = "--latency"
        over = {k: v for k, v in over.items() if v is not None}
        try:
            fm = get_faults(faults) if faults is not None else profile.faults
            if latency and (over or fm is not None):
                over["cmd_latency_s"] = latency
            if over:
                fm = (fm or FaultModel()).replace(**over)
            if fm is not None:
                fm.check_rate(rate)
        except FaultError as exc:
            msg = str(exc)
            for f, opt in flags.items():
                msg = msg.replace(f"faults: {f} ", f"faults: {f} ({opt}) ")
            _err(f"error: {msg}")
        if not (0 < max_risk < 1):
            _err(f"error: --max-risk must be in (0, 1), got {max_risk}")
        if trials < 0:
            _err(f"error: --trials must be >= 0, got {trials}")
        faulty = fm is not None and fm.any
        lat = fm.cmd_latency_s if faulty else latency
        filt = _filter(safety_filter, filter_margin, filter_clearance, lat, standstill_after)
        if trials > 0:
            if not faulty:
                _err("error: --trials needs faults (--faults or a fault flag): without them "
                     "every episode is the same")  # fmt: skip
            if membership is not None or kills.windows:
                _err("error: --trials with --kill/--revive/--leave-after: the vectorised loop "
                     "has no membership schedule; run single episodes with it")  # fmt: skip
            _monte_carlo(problem, profile, names, rate, duration, safety, fm, trials, seed,
                         max_risk, json_out, out, filt)  # fmt: skip
        opts = (
            FleetOptions(faults=fm, seed=seed, cmd_timeout_s=1e9)
            if faulty
            else FleetOptions(cmd_latency_s=latency, cmd_timeout_s=1e9)
        )
        rep = run_preflight(
            problem,
            profile,
            rate,
            duration,
            safety,
            names,
            fleet_options=opts,
            safety_filter=filt,
            membership=membership,
            kills=kills,
        )
        if faulty:
            typer.echo(
                f"one episode under faults {fm.name!r}, seed {seed} (--trials N: Monte Carlo)"
            )
        typer.echo(format_report(problem, rep))
        if json_out is not None:
            from mobius_formation.results import json_safe

            json_out.write_text(
                json.dumps(
                    json_safe(
                        {"ok": rep.ok, "items": [it.__dict__ for it in rep.items], **rep.summary}
                    ),
                    indent=2,
                )
                + "\n"
            )
        if out is not None and len(rep.recorder.ticks) > 1:
            from mobius_formation.results import write_results
            from mobius_formation.robot.record import run_to_result

            write_results(run_to_result(problem, rep.recorder), out, overwrite=True)
            typer.echo(f"sampled-data run written to {out}")
        raise typer.Exit(0 if rep.ok else 1)

    @app.command()
    def robots(
        scenario: ScenarioArg,
        params: ParamsOpt = None,
        node_name: NodeNameOpt = CONTROLLER_NODE,
        transport: TransportOpt = "ros2",
        robots: RobotsOpt = None,
        robot: RobotOpt = "khepera4",
        rate: RateOpt = 50.0,
        duration: Annotated[
            float | None, typer.Option(help="Stop after this long [s] (default: run until Ctrl-C).")
        ] = None,
        record: Annotated[
            Path | None,
            typer.Option(help="Record to this directory: bag/ (MCAP), results/, events.jsonl."),
        ] = None,
        pose_style: PoseStyleOpt = "vrpn_client_ros",
        pose_topic: PosePatternOpt = None,
        cmd_topic: CmdPatternOpt = "/{name}/cmd_vel",
        topic: TopicOpt = None,
        pose_timeout: Annotated[float, typer.Option(help="Pose watchdog [s].")] = 0.2,
        min_margin: Annotated[
            float, typer.Option(help="Stop-all barrier margin D/delta_T^2.")
        ] = 1e-3,
        min_clearance: Annotated[
            float, typer.Option(help="Stop-all geofence clearance [m].")
        ] = 0.0,
        wait: Annotated[
            float, typer.Option(help="Wait this long for endpoints and first poses [s].")
        ] = 30.0,
        domain: Annotated[
            int | None, typer.Option(help="ROS 2 domain (default ROS_DOMAIN_ID or 0).")
        ] = None,
        frame_id: Annotated[str, typer.Option(help="Frame of the poses.")] = "world",
        safety_filter: FilterOpt = False,
        filter_margin: FilterMarginOpt = 0.002,
        filter_clearance: FilterClearanceOpt = 0.002,
        standstill_after: FilterStandstillOpt = 1.0,
        latency: LatencyOpt = 0.0,
        lockstep: Annotated[
            bool,
            typer.Option(
                "--lockstep",
                help="ROS 2 (ros2 or rclpy) only, against `fleet-sim --lockstep`: run on the "
                "simulated fleet's clock, one tick per frame (no wall-clock timing; for CI).",
            ),
        ] = False,
        force: Annotated[
            bool,
            typer.Option(
                "--force",
                help="Start even if the pre-flight check (run before every start) says NO-GO; "
                "warns loudly, the live safety stops stay on.",
            ),
        ] = False,
        min_separation: Annotated[
            float | None,
            typer.Option(
                "--min-separation",
                help="Stop all robots when two measured centres come closer than this [m] "
                "(default: twice the profile's radius_m, where the bodies touch; 0: off).",
            ),
        ] = None,
        leave_after: LeaveAfterOpt = None,
        rejoin: RejoinOpt = False,
        verbose: Annotated[
            bool, typer.Option("--verbose", "-v", help="More log output (INFO level) on stderr.")
        ] = False,
    ) -> None:
        """Run the controller on robots (or on `fleet-sim`) over ROS 2 or ROS 1."""
        from mobius_formation.robot.runner import RunOptions, run_controller

        _logging(verbose)
        _transport(transport, lockstep)
        _domain(transport, domain)
        problem, profile, names = _setup(scenario, robot, robots)
        topics = _topics(names, pose_style, pose_topic, cmd_topic, topic)
        _rclpy_topics(transport, topics)
        safety = _safety(
            pose_timeout, min_margin, min_clearance, _min_separation(min_separation, profile)
        )
        filt = _filter(safety_filter, filter_margin, filter_clearance, latency, standstill_after)
        membership = _membership(leave_after, rejoin, problem)
        kw = {"domain": domain} if transport != "ros1" else {}
        if transport == "rclpy":
            kw["node_name"] = _node_name(node_name)
        elif node_name != CONTROLLER_NODE:
            _err(f"error: --node-name {node_name!r}: only with --transport rclpy (a ROS 2 node)")
        opts = RunOptions(
            rate_hz=rate,
            safety=safety,
            duration=duration,
            record_dir=record,
            wait_timeout_s=wait,
            frame_id=frame_id,
            io_kwargs=kw,
            safety_filter=filt,
            force=force,
            lockstep=lockstep,
            membership=membership,
        )
        outcome = run_controller(
            problem,
            transport,
            names,
            topics,
            profile,
            opts,
            on_start=lambda m: typer.echo(m, err=True),
            on_progress=lambda m: typer.echo(m, err=True),
        )
        typer.echo(f"{outcome.status}: {outcome.message}")
        for name, p in outcome.files.items():
            typer.echo(f"  {name}: {p}")
        raise typer.Exit(outcome.exit_code)

    @app.command("fleet-sim")
    def fleet_sim(
        scenario: ScenarioArg,
        transport: TransportOpt = "ros2",
        robots: RobotsOpt = None,
        robot: RobotOpt = "khepera4",
        mocap_rate: Annotated[float, typer.Option(help="Pose publishing rate [Hz].")] = 100.0,
        pose_style: PoseStyleOpt = "vrpn_client_ros",
        pose_topic: PosePatternOpt = None,
        cmd_topic: CmdPatternOpt = "/{name}/cmd_vel",
        topic: TopicOpt = None,
        noise: Annotated[float, typer.Option(help="Pose noise std [m].")] = 0.0,
        yaw_noise: Annotated[float, typer.Option(help="Yaw noise std [rad].")] = 0.0,
        latency: Annotated[float, typer.Option(help="Command latency [s].")] = 0.0,
        drop: Annotated[float, typer.Option(help="Pose drop probability (0 to 1).")] = 0.0,
        blackout: Annotated[
            list[str] | None,
            typer.Option(
                help="ROBOT:T0:T1 - no poses for ROBOT from T0 to T1 s after the first command "
                "(repeatable)."
            ),
        ] = None,
        invalid_pose: Annotated[
            list[str] | None,
            typer.Option(
                "--invalid-pose",
                help="ROBOT:T0:T1 - publish NaN poses for ROBOT from T0 to T1 [s] after the "
                "first command, as a motion-capture system does for a lost body (repeatable).",
            ),
        ] = None,
        duration: Annotated[float | None, typer.Option(help="Stop after [s].")] = None,
        log: Annotated[Path | None, typer.Option(help="Write a JSON log here on exit.")] = None,
        seed: Annotated[int | None, typer.Option(help="Noise seed.")] = None,
        domain: Annotated[int | None, typer.Option(help="ROS 2 domain.")] = None,
        frame_id: Annotated[str, typer.Option(help="Frame of the poses.")] = "world",
        lockstep: Annotated[
            float | None,
            typer.Option(
                "--lockstep",
                help="ROS 2 (ros2 or rclpy) only: lock-step with `robots --lockstep` at this "
                "control rate [Hz] "
                "instead of real time (one frame per tick; waits for the commands).",
            ),
        ] = None,
        kill: KillOpt = None,
        revive: ReviveOpt = None,
        faults: Annotated[
            str | None,
            typer.Option(
                help="Lab faults: 'khepera-mocap-lab' or a .toml (the pre-flight's fault model: "
                "noise, dropouts, delay, latency + jitter, slip, lag; replaces --noise, "
                "--yaw-noise, --latency, --drop)."
            ),
        ] = None,
        fault_rate: Annotated[
            float, typer.Option(help="Controller rate the faults are drawn for [Hz].")
        ] = 50.0,
        verbose: Annotated[
            bool, typer.Option("--verbose", "-v", help="More log output (INFO level) on stderr.")
        ] = False,
    ) -> None:
        """Simulated robots + MoCap: follow cmd_vel, publish PoseStamped (stand-in for a lab)."""
        from mobius_formation.robot.fleet import FleetOptions
        from mobius_formation.robot.runner import Blackout, run_fleet

        _logging(verbose)
        _transport(transport, lockstep is not None)
        _domain(transport, domain)
        problem, profile, names = _setup(scenario, robot, robots)
        topics = _topics(names, pose_style, pose_topic, cmd_topic, topic)
        _rclpy_topics(transport, topics)
        try:
            bl = [Blackout.parse(b) for b in blackout or []]
            nan_windows = [Blackout.parse(b) for b in invalid_pose or []]
        except ValueError as exc:
            _err(f"error: {exc}")
        for b in bl + nan_windows:
            if b.robot not in names:
                _err(f"error: blackout robot {b.robot!r} is not one of {names}")
        kills = _kills(kill, revive, names)
        if lockstep is not None and not lockstep > 0:
            _err(f"error: --lockstep needs a rate > 0 Hz, got {lockstep}")
        if faults is None:
            opts = FleetOptions(
                pose_noise_m=noise,
                yaw_noise_rad=yaw_noise,
                cmd_latency_s=latency,
                drop_probability=drop,
                seed=seed,
            )
        else:
            from mobius_formation.config.faults import FaultError, get_faults

            given = [o for o, v in (("--noise", noise), ("--yaw-noise", yaw_noise),
                                    ("--latency", latency), ("--drop", drop)) if v]  # fmt: skip
            if given:
                _err(f"error: --faults replaces {', '.join(given)}: give the fault profile alone")
            if not (0 < fault_rate < float("inf")):
                _err(f"error: --fault-rate must be a rate > 0 Hz, got {fault_rate}")
            try:
                fm = get_faults(faults)
                fm.check_rate(fault_rate)
            except FaultError as exc:
                _err(f"error: --faults: {exc}")
            opts = FleetOptions(faults=fm, fault_rate_hz=fault_rate, seed=seed)
        kw = {"domain": domain} if transport != "ros1" else {}
        out = run_fleet(
            problem,
            transport,
            names,
            topics,
            profile,
            mocap_rate,
            options=opts,
            blackouts=bl,
            duration=duration,
            log_path=log,
            invalid=nan_windows,
            frame_id=frame_id,
            io_kwargs=kw,
            lockstep_rate_hz=lockstep,
            kills=kills,
        )
        typer.echo(
            f"fleet-sim stopped; commands received per robot: "
            f"{dict(zip(names, out['n_commands'], strict=True))}"
        )
