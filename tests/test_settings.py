import dataclasses

import pytest

from mobius_formation import load_scenario, simulate
from mobius_formation.config.scenario import SimulationSettings
from mobius_formation.config.settings import DEFAULT_SOLVER, SolverSettings, lyapunov_tolerance


def test_one_set_of_defaults():
    """simulate, the scenario table and the CLI read the same object (batch: test_batch)."""
    assert (DEFAULT_SOLVER.rtol, DEFAULT_SOLVER.atol) == (1e-9, 1e-12)
    t = SimulationSettings()
    assert (t.rtol, t.atol, t.resolution_floor) == (
        DEFAULT_SOLVER.rtol,
        DEFAULT_SOLVER.atol,
        DEFAULT_SOLVER.resolution_floor,
    )
    r = simulate(load_scenario("paper-sync").replace(t_final=2.0, samples=3), progress=False)
    assert r.engine["rtol"] == DEFAULT_SOLVER.rtol and r.engine["atol"] == DEFAULT_SOLVER.atol
    assert r.engine["requested_method"] == DEFAULT_SOLVER.method == "auto"


def test_keyword_overrides_and_settings_object_agree():
    p = load_scenario("paper-sync").replace(t_final=5.0, samples=6)
    a = simulate(p, settings=SolverSettings(method="radau-numba", rtol=1e-10), progress=False)
    b = simulate(p, method="radau-numba", rtol=1e-10, progress=False)
    assert a.engine["rtol"] == b.engine["rtol"] == 1e-10
    assert (a.x == b.x).all()


def test_frozen_and_replace_ignores_none():
    s = SolverSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.rtol = 1.0  # type: ignore[misc]
    assert s.replace(rtol=None, method="radau") == SolverSettings(method="radau")


@pytest.mark.parametrize(
    "field, value",
    [
        ("rtol", 0.0),
        ("rtol", float("nan")),
        ("atol", 1.0),
        ("resolution_floor", 2.0),
        ("rtol", True),
        ("rtol", "1e-9"),
        ("barrier_chart", 1),
        ("method", 3),
    ],
)
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"^{field}:"):
        SolverSettings(**{field: value})


def test_lyapunov_tolerance_formula():
    assert lyapunov_tolerance(1e-9, 0.5) == pytest.approx(1e-8)
    assert lyapunov_tolerance(1e-9, -40.0) == pytest.approx(4e-7)
