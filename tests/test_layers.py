"""The layers of the package (issue 22): imports point down only, held by import-linter's
contracts in pyproject.toml (``lint-imports``; scripts/test.sh runs it too), and every layer
says in its ``__init__`` what it may import."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("model", "config", "analysis", "results", "sim", "robot", "plotting", "design", "cli")


def test_import_contracts_are_kept():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail("lint-imports is not installed (the test extra has import-linter)")
    out = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


@pytest.mark.parametrize("layer", LAYERS)
def test_every_layer_says_what_it_may_import(layer):
    mod = importlib.import_module(f"mobius_formation.{layer}")
    assert mod.__doc__ and "import" in mod.__doc__, layer
