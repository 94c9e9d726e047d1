"""Docs: the paper notebook runs end to end (its cells assert the paper's printed values),
and the generated CLI reference covers every command."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_paper_notebook_executes():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(ROOT / "notebooks" / "paper.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3")
    client.execute(cwd=str(ROOT))
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) >= 7  # Möbius map, Figs. 3, 5, 6, 2, 4, baselines


def test_cli_reference_lists_every_command():
    pytest.importorskip("mkdocs")
    spec = importlib.util.spec_from_file_location(
        "cli_reference", ROOT / "docs" / "hooks" / "cli_reference.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = mod.cli_markdown()
    import typer

    from mobius_formation.cli import app

    names = typer.main.get_command(app).commands
    for name in names:
        assert f"`mobius-formation {name}`" in text
    assert "--out" in text and "compare" in text
