"""MkDocs hook: generate ``reference/cli.md`` from the typer app at build time.

The page is the ``--help`` text of every command (and sub-command) of
``mobius_formation.cli.app``, as click renders it, so it cannot drift from the code.
"""

from __future__ import annotations

from mkdocs.structure.files import File


def _walk(cmd, path: list[str]):
    yield path, cmd
    # duck-typed: typer may bring its own copy of click
    for name in getattr(cmd, "commands", {}):
        yield from _walk(cmd.commands[name], [*path, name])


def cli_markdown() -> str:
    import typer
    import typer.core

    from mobius_formation.cli import app

    typer.core.HAS_RICH = False  # plain click help text, no terminal boxes

    root = typer.main.get_command(app)
    lines = [
        "# Command line reference",
        "",
        "Generated from the typer app (`mobius_formation.cli.app`) on every docs build: the "
        "`--help` text of each command. Exit codes: 0 success; 1 the scenario breaks a "
        "hypothesis of the theorems; 2 invalid input; 3 the run stopped with "
        "`barrier_resolution_lost`; 4 integrator failure or wall-time limit.",
        "",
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
