"""MkDocs hook: generate ``reference/cli.md`` from the typer app at build time.

The page is the ``--help`` text of every command (and sub-command) of
``mobius_formation.cli.core.app``, as click renders it, so it cannot drift from the code.
"""

from __future__ import annotations

from mkdocs.structure.files import File


def _walk(cmd, path: list[str]):
    yield path, cmd
    # duck-typed: typer may bring its own copy of click
    for name in getattr(cmd, "commands", {}):
        yield from _walk(cmd.commands[name], [*path, name])


#: Exit codes of ``check``, ``run``, ``plot``, ``animate`` and the other simulation commands
#: (``mobius_formation.cli.core``'s module docstring; 70 is read from ``EXIT_INTERNAL_ERROR``).
EXIT_CODES = [
    (0, "success: `check` found every hypothesis to hold; `run` reached `t_final`"),
    (
        1,
        "the scenario breaks a hypothesis of the theorems (Assumption 1, Corollary 1, W_δ, the "
        "sign of K, connectivity, a circulant graph for balancing, the gain range, the implied "
        "orbit speed, a start outside the barrier's domain); `check` lists them all, `run` "
        "refuses to start",
    ),
    (
        2,
        "invalid input: the scenario file (unknown key, wrong type, out-of-range value, not "
        "UTF-8, TOML syntax, unknown name), an option, or an unusable `--out` (named with the "
        "reason)",
    ),
    (
        3,
        "`run` stopped with `barrier_resolution_lost` (the trajectory up to then is a true "
        "solution)",
    ),
    (
        4,
        "`run` stopped because the integrator failed (`step_failed`) or hit its wall-time "
        "limit (`--max-wall`)",
    ),
    (
        "EXIT_INTERNAL_ERROR",
        "internal error: a bug in mobius-formation, not in the scenario or the options "
        "(printed with its traceback; results already written are kept); never exit 1",
    ),
    (
        130,
        "`run` was interrupted (Ctrl-C, SIGTERM): it finishes the current chunk of steps and "
        "writes the partial result up to the time reached first",
    ),
]

#: What each status of the robot commands means (their codes: ``robot.runner.EXIT_CODES``).
ROBOT_STATUS = {
    "completed": "done (`--duration` reached)",
    "interrupted": "interrupted (Ctrl-C or SIGTERM; also while waiting for the robots)",
    "refused": "refused to start: a NO-GO pre-flight (without `--force`) or an infeasible "
    "start; `preflight` itself exits 1 on NO-GO",
    "safety_stop": "safety stop: every robot got zero twists, latched",
    "no_poses": "no poses: no pose publisher or no valid pose within `--wait` (the message "
    "names the topics)",
    "no_subscribers": "no command subscriber (the message names the topics)",
    "conflict": "another writer on a command topic (one controller per fleet)",
    "error": "internal error",
}


def exit_code_markdown() -> list[str]:
    from mobius_formation.cli.core import EXIT_INTERNAL_ERROR
    from mobius_formation.robot.runner import EXIT_CODES as ROBOT_CODES

    lines = [
        "## Exit codes",
        "",
        "Of `check`, `run`, `plot`, `animate` and the other simulation commands:",
        "",
        "| code | meaning |",
        "|---|---|",
    ]
    for code, meaning in EXIT_CODES:
        code = EXIT_INTERNAL_ERROR if code == "EXIT_INTERNAL_ERROR" else code
        lines.append(f"| {code} | {meaning} |")
    lines += [
        "",
        "Every error names the scenario file and the dotted field (`control.K`, `agents.x[4]`, "
        "`graph.edges[1][1]`).",
        "",
        "Of the robot commands `robots` and `fleet-sim` (`mobius_formation.robot.runner."
        "EXIT_CODES`; 2 is invalid input there too; "
        "[robots how-to](../how-to/robots.md)):",
        "",
        "| code | status | meaning |",
        "|---|---|---|",
    ]
    for status, code in sorted(ROBOT_CODES.items(), key=lambda kv: (kv[1], kv[0])):
        lines.append(f"| {code} | `{status}` | {ROBOT_STATUS.get(status, status)} |")
    return [*lines, ""]


def cli_markdown() -> str:
    import typer
    import typer.core

    from mobius_formation.cli.core import app

    typer.core.HAS_RICH = False  # plain click help text, no terminal boxes

    root = typer.main.get_command(app)
    lines = [
        "# Command line reference",
        "",
        "Generated from the typer app (`mobius_formation.cli.core.app`) on every docs build: the "
        "exit codes, then the `--help` text of each command.",
        "",
        *exit_code_markdown(),
    ]
    for path, cmd in _walk(root, ["mobius-formation"]):
        if cmd.hidden:
            continue
        name = " ".join(path)
        ctx_cls = cmd.context_class
        with ctx_cls(cmd, info_name=name, terminal_width=100, max_content_width=100) as ctx:
            text = cmd.get_help(ctx)
        level = "##" if len(path) <= 2 else "###"
        title = "`" + name + "`"
        lines += [f"{level} {title}", "", "```text", text, "```", ""]
    return "\n".join(lines)


def on_files(files, config):
    files.append(File.generated(config, "reference/cli.md", content=cli_markdown()))
    return files
