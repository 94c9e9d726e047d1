"""Every command's --help, rendered: units survive, every option is explained."""

import re

import pytest
import typer
from typer.testing import CliRunner

from mobius_formation.cli.core import app

runner = CliRunner()
COMMANDS = sorted(typer.main.get_command(app).commands)


def _help(*args: str) -> str:
    res = runner.invoke(app, [*args, "--help"], env={"COLUMNS": "100"})
    assert res.exit_code == 0, res.output
    return res.output


def test_every_command_is_covered():
    assert {"scenarios", "check", "run", "plot", "animate", "preflight", "robots"} <= set(COMMANDS)


@pytest.mark.parametrize("name", COMMANDS)
def test_help_keeps_every_unit_and_explains_every_option(name):
    text = _help(name)
    flat = " ".join(text.split())  # the formatter wraps lines
    cmd = typer.main.get_command(app).commands[name]
    for p in cmd.params:
        h = getattr(p, "help", None)
        assert h, f"{name} {p.opts}: no help text"
        # each bracketed unit of the source text is in the rendered help, e.g. "[s]"
        for unit in re.findall(r"\[[^\]]+\]", h):
            assert unit in flat, f"{name} {p.opts}: {unit} lost in --help"
        assert " ".join(h.split())[:40] in flat
    assert "<bool>" not in text
    assert not re.search(r" \.(\s|$)", flat)  # "Override the horizon ." (a unit eaten)


@pytest.mark.parametrize(
    "name, phrase",
    [
        ("run", "Override the horizon [s]."),
        ("animate", "Frame width [px]."),
        ("animate", "Trail length [s]"),
        ("preflight", "Stop-all geofence clearance [m]."),
        ("preflight", "Control loop rate [Hz]."),
        ("fleet-sim", "Yaw noise std [rad]."),
    ],
)
def test_known_units_appear(name, phrase):
    assert phrase in " ".join(_help(name).split())


def test_progress_and_verbose_have_help():
    assert "progress bar" in _help("run")
    for name in ("robots", "fleet-sim"):
        assert re.search(r"--verbose\s+More log output", _help(name))
