"""The engine registry (``engines/__init__.py``): a lazy mapping name -> integrate function,
and the modules a command imports (start-up: only what it needs)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import mobius_formation.sim.engines as engines

NAMES = {"radau", "radau-numba", "chart", "chart-numba", "multirate"}

#: Heavy optional libraries that neither ``import mobius_formation`` nor a ``run`` that writes
#: no figures may import.
NOT_AT_START = (
    "matplotlib",
    "xarray",
    "pandas",
    "dask",
    "distributed",
    "cyclonedds",
    "shapely",
    "pyarrow",
    "optuna",
    "rosbags",
)


def _modules_after(code: str) -> set[str]:
    """The modules loaded after running ``code`` in a fresh interpreter."""
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport json, sys; print(json.dumps(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return set(json.loads(out.strip().splitlines()[-1]))


def _top(mods: set[str], names) -> set[str]:
    return {m for m in names if m in mods or any(x.startswith(m + ".") for x in mods)}


def test_registry_is_a_mapping_of_every_engine():
    from mobius_formation.sim.engines.chart_numba import integrate_chart_numba
    from mobius_formation.sim.engines.chart_radau import integrate_chart
    from mobius_formation.sim.engines.multirate import integrate_multirate
    from mobius_formation.sim.engines.radau import integrate_radau
    from mobius_formation.sim.engines.radau_numba import integrate_radau_numba

    assert set(engines.ENGINES) == NAMES == set(engines.ENGINES.keys())
    assert len(engines.ENGINES) == 5 and "auto" not in engines.ENGINES
    expect = {
        "radau": integrate_radau,
        "radau-numba": integrate_radau_numba,
        "chart": integrate_chart,
        "chart-numba": integrate_chart_numba,
        "multirate": integrate_multirate,
    }
    assert dict(engines.ENGINES.items()) == expect
    for name, fn in expect.items():
        assert engines.ENGINES[name] is fn and engines.ENGINES.get(name) is fn
    # the package's re-exports are the same objects
    assert engines.integrate_radau is integrate_radau
    assert engines.integrate_multirate is integrate_multirate
    from mobius_formation.sim.engines import BarrierRadau
    from mobius_formation.sim.engines.radau import BarrierRadau as direct

    assert BarrierRadau is direct
    with pytest.raises(KeyError):
        engines.ENGINES["rosenbrock"]
    with pytest.raises(AttributeError):
        engines.no_such_name  # noqa: B018


def test_registry_entries_can_be_removed_and_restored(monkeypatch):
    fn = engines.ENGINES["chart-numba"]
    monkeypatch.delitem(engines.ENGINES, "chart-numba")
    assert "chart-numba" not in engines.ENGINES and set(engines.ENGINES) == NAMES - {"chart-numba"}
    with pytest.raises(KeyError):
        engines.ENGINES["chart-numba"]
    monkeypatch.undo()
    assert engines.ENGINES["chart-numba"] is fn and set(engines.ENGINES) == NAMES


def test_engine_modules_load_only_when_asked_for():
    """Looking at the registry's names imports no engine; asking for one imports that one
    (``chart-numba`` does not bring the scipy reference engines nor ``scipy.integrate``)."""
    mods = _modules_after(
        "import mobius_formation.sim.engines as e\n"
        "assert sorted(e.ENGINES) and 'radau' in e.ENGINES"
    )
    engine_modules = {
        f"mobius_formation.sim.engines.{m}"
        for m in ("radau", "radau_numba", "chart_radau", "chart_numba", "multirate")
    }
    kernel_modules = {m for m in mods if m.startswith("mobius_formation.sim.engines._")}
    assert not engine_modules & mods and not kernel_modules
    assert "scipy.integrate" not in mods and "numba" not in mods
    mods = _modules_after("import mobius_formation.sim.engines as e\ne.ENGINES['chart-numba']")
    assert "mobius_formation.sim.engines.chart_numba" in mods
    assert (
        not {"mobius_formation.sim.engines.radau", "mobius_formation.sim.engines.chart_radau"}
        & mods
    )
    assert "scipy.integrate" not in mods
    mods = _modules_after("import mobius_formation.sim.engines as e\ne.ENGINES['radau']")
    assert {"mobius_formation.sim.engines.radau", "scipy.integrate"} <= mods


def test_package_import_loads_no_heavy_optional_library():
    mods = _modules_after("import mobius_formation")
    assert not _top(mods, NOT_AT_START + ("numba", "scipy.integrate", "scipy.io", "typer"))


def test_run_command_imports_only_what_it_needs(tmp_path):
    """``mobius-formation run`` (no ``--plots``) writes every result file, results.nc
    included, without xarray, pandas, matplotlib, dask or the scipy reference engines."""
    out = tmp_path / "run"
    mods = _modules_after(
        "from mobius_formation.cli.core import app\n"
        f"app(['run', 'paper-sync', '--t-final', '2', '--no-progress', '-o', {str(out)!r}],"
        " standalone_mode=False)"
    )
    assert (out / "results.nc").is_file() and (out / "manifest.json").is_file()
    assert not _top(mods, NOT_AT_START + ("scipy.integrate",))
