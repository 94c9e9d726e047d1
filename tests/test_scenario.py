import copy
import tomllib

import numpy as np
import pytest

from mobius_formation import ScenarioError, check_feasibility, load_scenario
from mobius_formation.scenario import (
    builtin_path,
    builtin_scenarios,
    scenario_from_dict,
    to_problem,
)

BASE = tomllib.loads(builtin_path("paper-sync").read_text())


def errors_of(data):
    with pytest.raises(ScenarioError) as ei:
        to_problem(scenario_from_dict(data))
    return dict(ei.value.errors), str(ei.value)


def test_builtins_load_by_name_and_by_path(tmp_path):
    assert {"paper-sync", "paper-balancing", "paper-experiment", "gentle-balancing"} <= set(
        builtin_scenarios()
    )
    a = load_scenario("paper-sync")
    f = tmp_path / "mine.toml"
    f.write_text(builtin_path("paper-sync").read_text())
    b = load_scenario(f)
    assert np.array_equal(a.initial.x, b.initial.x) and a.gains == b.gains
    assert a.n == 5 and a.graph.kind == "ring" and a.t_final == 300.0
    assert a.source["control"]["K"] == -0.04  # the user's data is kept


def test_unknown_key_is_an_error():
    d = copy.deepcopy(BASE)
    d["control"]["kappa_1"] = 0.1
    d["geometry"]["centre"] = [0, 0]
    errs, text = errors_of(d)
    assert "control.kappa_1" in errs and "geometry.centre" in errs
    assert "unknown key" in errs["control.kappa_1"]


@pytest.mark.parametrize(
    "section,key,value,field,words",
    [
        ("control", "K", 0.04, "control", "needs K < 0"),
        ("control", "kappa1", -1.0, "control.kappa1", "greater than 0"),
        ("geometry", "fence_radius", 1.2, "geometry.fence_radius", "intersect"),
        ("geometry", "root", "medium", "geometry.root", "small"),
        ("graph", "kind", "tree", "graph.kind", "ring"),
        ("simulation", "samples", 1, "simulation.samples", "greater than or equal to 2"),
        ("simulation", "t_final", float("inf"), "simulation.t_final", "finite"),
        ("agents", "v", [0.4, 0.1], "agents", "equal lengths"),
    ],
)
def test_bad_values_name_field_and_rule(section, key, value, field, words):
    d = copy.deepcopy(BASE)
    d[section][key] = value
    errs, text = errors_of(d)
    assert field in errs, errs
    assert words in errs[field], errs[field]


def test_graph_kind_fields():
    d = copy.deepcopy(BASE)
    d["graph"] = {"kind": "circulant"}
    errs, _ = errors_of(d)
    assert "offsets" in errs["graph"]
    d["graph"] = {"kind": "edges", "edges": [[0, 1], [1, 7]]}
    errs, _ = errors_of(d)
    assert "graph.edges[1]" in errs


def test_random_agents_are_feasible():
    d = copy.deepcopy(BASE)
    d["agents"] = {"random": {"count": 12, "seed": 3}}
    d["graph"] = {"kind": "complete"}
    p = to_problem(scenario_from_dict(d))
    assert p.n == 12
    rep = check_feasibility(p)
    assert rep.ok, rep.violations
    d["agents"]["random"]["seed"] = 4
    assert not np.array_equal(to_problem(scenario_from_dict(d)).initial.x, p.initial.x)


def test_unknown_name_and_bad_toml(tmp_path):
    with pytest.raises(ScenarioError, match="neither a file nor a built-in"):
        load_scenario("no-such-scenario")
    f = tmp_path / "bad.toml"
    f.write_text("name = \n")
    with pytest.raises(ScenarioError, match="toml"):
        load_scenario(f)


def test_example_files_are_valid_and_feasible():
    from pathlib import Path

    files = sorted((Path(__file__).parent.parent / "examples").glob("*.toml"))
    assert len(files) >= 3
    for f in files:
        p = load_scenario(f)
        rep = check_feasibility(p)
        assert rep.ok, (f.name, rep.violations)


def test_optional_keys_reject_wrong_values():
    for section, key, value, field in (
        ("control", "allow_noncirculant_balancing", "yes", "control.allow_noncirculant_balancing"),
        ("simulation", "rtol", -1.0, "simulation.rtol"),
        ("simulation", "resolution_floor", 2.0, "simulation.resolution_floor"),
        ("simulation", "converge_orbit_tol", 0.0, "simulation.converge_orbit_tol"),
        ("simulation", "converge_q_tol", "x", "simulation.converge_q_tol"),
    ):
        d = copy.deepcopy(BASE)
        d[section][key] = value
        errs, _ = errors_of(d)
        assert field in errs, (field, errs)
    d = copy.deepcopy(BASE)
    d["agents"] = {"random": {"count": 3, "error_fraction": 1.5}}
    assert "agents.random.error_fraction" in errors_of(d)[0]
