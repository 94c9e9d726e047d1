"""The orbit / sweep / tune commands (thin shells): outputs, files and exit codes."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

pytest.importorskip("shapely", minversion="2.1")

from mobius_formation.cli.core import app  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
runner = CliRunner()


def test_check_shows_arena():
    r = runner.invoke(app, ["check", str(EXAMPLES / "arena-rectangle.toml")])
    assert r.exit_code == 0, r.output
    assert "largest inscribed circle: centre (1.5, 1.5) m, radius 1.5 m" in r.output
    assert "radius 1.41 m" in r.output  # 1.5 - 0.07 - 0.02
    assert "body margin of a robot on the orbit to the walls 0.58 m" in r.output


def test_orbit_command(tmp_path):
    out = tmp_path / "o.toml"
    r = runner.invoke(
        app,
        [
            "orbit",
            str(EXAMPLES / "arena-rectangle.toml"),
            "--clearance",
            "0.3",
            "--write",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "radius 1.11 m" in r.output  # 1.41 - 0.3
    d = tomllib.loads(out.read_text())
    assert d["geometry"]["orbit_radius"] == pytest.approx(1.11)
    r = runner.invoke(app, ["check", str(out)])
    assert r.exit_code == 0, r.output
    png = tmp_path / "arena.png"
    r = runner.invoke(app, ["orbit", str(out), "--plot", str(png)])
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = runner.invoke(app, ["orbit", str(EXAMPLES / "arena-rectangle.toml"), "--radius", "1.5"])
    assert r.exit_code == 2
    assert "geometry.orbit_radius" in r.output and "0.09 m beyond C'" in r.output
    r = runner.invoke(app, ["orbit", "paper-sync"])
    assert r.exit_code == 2 and "geometry.fence_polygon" in r.output


def test_sweep_command(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(
        'name = "c"\nscenario = "paper-sync"\nreplicates = 2\nengine = "sampled"\n'
        '[grid]\n"simulation.t_final" = [3.0]\n"control.kappa2" = [5.0, 10.0]\n'
    )
    r = runner.invoke(app, ["sweep", str(f), "--out", str(tmp_path / "o"), "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "4 runs in 1 chunks (1 computed now, 0 resumed)" in r.output
    assert (tmp_path / "o" / "results.parquet").exists()
    assert (tmp_path / "o" / "margin_heatmap.png").exists() is False  # one numeric axis only
    assert (tmp_path / "o" / "distributions.png").exists()
    f.write_text('name = "c"\nscenario = "paper-sync"\n[grid]\n"control.kappa1" = []\n')
    r = runner.invoke(app, ["sweep", str(f), "--out", str(tmp_path / "p")])
    assert r.exit_code == 2 and 'grid."control.kappa1": empty list' in r.output


def test_tune_refuses_infeasible_margin():
    r = runner.invoke(app, ["tune", "paper-experiment", "--margin", "0.05"])
    assert r.exit_code == 2
    assert "--margin: infeasible" in r.output and "0.01114 m" in r.output
    r = runner.invoke(app, ["tune", "paper-experiment", "--starts", "random:x"])
    assert r.exit_code == 2 and "--starts" in r.output
