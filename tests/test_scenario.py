import copy
import tomllib

import numpy as np
import pytest

from mobius_formation import ScenarioError, check_feasibility, load_scenario
from mobius_formation.config.scenario import (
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


def test_sign_of_K_is_a_hypothesis_named_control_K():
    """The sign of K against the pattern is Theorem 1's hypothesis: reported by
    check_feasibility (with the table), not as invalid input."""
    d = copy.deepcopy(BASE)
    d["control"]["K"] = 0.04
    rep = check_feasibility(to_problem(scenario_from_dict(d)))
    assert [v for v in rep.violations if v.startswith("control.K: synchronization needs K < 0")]
    assert rep.agents  # the per-agent table is there


def test_assumption_1_is_a_hypothesis_and_errors_name_the_file(tmp_path):
    f = tmp_path / "crossing.toml"
    f.write_text(builtin_path("paper-sync").read_text().replace("1.5811388300841898", "1.2"))
    with pytest.raises(ScenarioError) as ei:
        load_scenario(f)
    assert ei.value.hypothesis == "Assumption 1"
    assert ei.value.source == str(f) and str(f) in str(ei.value)
    assert "geometry.fence_radius" in dict(ei.value.errors)


def test_graph_kind_fields():
    d = copy.deepcopy(BASE)
    d["graph"] = {"kind": "circulant"}
    errs, _ = errors_of(d)
    assert "offsets" in errs["graph.offsets"]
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
    import tomllib
    from pathlib import Path

    files = sorted((Path(__file__).parent.parent / "examples").glob("*.toml"))
    # sweep files (a top-level ``scenario`` key, see mobius_formation.design.sweep) are not
    # scenarios
    files = [f for f in files if "scenario" not in tomllib.loads(f.read_text())]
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


# ---------------------------------------------------------------------------- strict types
@pytest.mark.parametrize(
    "section, key, value, field, words",
    [
        ("control", "kappa1", True, "control.kappa1", "valid number"),
        ("simulation", "t_final", True, "simulation.t_final", "valid number"),
        ("simulation", "samples", "11", "simulation.samples", "valid integer"),
        ("simulation", "samples", 11.0, "simulation.samples", "valid integer"),
        ("control", "s_d", "6e-2", "control.s_d", "valid number"),
        ("control", "allow_noncirculant_balancing", 1, "control.allow_noncirculant_balancing", ""),
        ("geometry", "orbit_radius", "1", "geometry.orbit_radius", "valid number"),
        ("geometry", "root", True, "geometry.root", ""),
        ("agents", "x", [1.25, -0.2, -0.65, 0.75, "1"], "agents.x[4]", "valid number"),
        ("geometry", "fence_center", [0.5, False], "geometry.fence_center[1]", "valid number"),
        ("simulation", "rtol", 1e400, "simulation.rtol", "finite"),
    ],
)
def test_values_are_never_coerced(section, key, value, field, words):
    d = copy.deepcopy(BASE)
    d[section][key] = value
    errs, text = errors_of(d)
    assert field in errs, errs
    assert words in errs[field], errs[field]


def test_name_must_be_text():
    d = copy.deepcopy(BASE)
    d["name"] = 5
    assert "name" in errors_of(d)[0]


def test_seed_and_edges_are_never_coerced():
    d = copy.deepcopy(BASE)
    d["agents"] = {"random": {"count": 5, "seed": True}}
    assert "valid integer" in errors_of(d)[0]["agents.random.seed"]
    d["agents"] = {"random": {"count": 5, "seed": 3.0}}
    assert "agents.random.seed" in errors_of(d)[0]
    d = copy.deepcopy(BASE)
    d["graph"] = {"kind": "edges", "edges": [["0", "1"], [2, True]]}
    errs, _ = errors_of(d)
    assert {"graph.edges[0][0]", "graph.edges[0][1]", "graph.edges[1][1]"} <= set(errs), errs
    assert "graph.edges[1][0]" not in errs  # 2 is an integer


def test_integers_are_accepted_where_numbers_are_expected():
    d = copy.deepcopy(BASE)
    d["geometry"]["orbit_radius"] = 1
    d["geometry"]["orbit_center"] = [0, 0]
    d["control"]["kappa2"] = 10
    d["simulation"]["t_final"] = 300
    d["agents"]["v"] = [1, 0.1, 0.1, 0.2, 0.5]
    p = to_problem(scenario_from_dict(d))
    assert p.geometry.orbit_radius == 1.0 and p.gains.kappa2 == 10.0 and p.t_final == 300.0


def test_model_rules_name_the_field():
    d = copy.deepcopy(BASE)
    d["graph"] = {"kind": "ring", "offsets": [1]}
    assert "only for kind 'circulant'" in errors_of(d)[0]["graph.offsets"]
    d["graph"] = {"kind": "edges"}
    assert "needs 'edges'" in errors_of(d)[0]["graph.edges"]


@pytest.mark.parametrize(
    "key, value", [("K", -1e308), ("kappa1", 1e308), ("kappa1", 5e-324), ("kappa2", 1e300)]
)
def test_gains_beyond_double_precision_fail_check_and_run_alike(key, value, tmp_path):
    """K = 1e308 or kappa1 = 1e308: `check` fails naming the field, and `run` refuses the
    same way (before: check exit 0, then run exit 2 naming nothing)."""
    from typer.testing import CliRunner

    from mobius_formation.cli.core import app

    text = builtin_path("paper-sync").read_text()
    old = {"K": "K = -0.04", "kappa1": "kappa1 = 0.004", "kappa2": "kappa2 = 10.0"}[key]
    f = tmp_path / "big.toml"
    f.write_text(text.replace(old, f"{key} = {value!r}"))
    rep = check_feasibility(load_scenario(f))
    assert not rep.ok and any(v.startswith(f"control.{key}:") for v in rep.violations)
    assert rep.V0 is None and rep.bounds is None  # no inf/NaN in the report
    r = CliRunner().invoke(app, ["check", str(f)])
    assert r.exit_code == 1 and f"control.{key}" in r.output, r.output
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and f"control.{key}" in r.output, r.output


def test_start_outside_the_domain_in_floating_point_names_the_gain():
    """The engines refuse a start whose right-hand side overflows; the check names the gain
    (an independent oracle: the engine's own refusal)."""
    import dataclasses

    from mobius_formation.analysis.feasibility import start_domain_violations
    from mobius_formation.sim.simulate import simulate

    p = load_scenario("paper-sync")
    big = p.replace(gains=dataclasses.replace(p.gains, K=-1e308), t_final=1.0, samples=2)
    v = start_domain_violations(big)
    assert len(v) == 1 and v[0].startswith("control.K:"), v
    with pytest.raises(ValueError, match="outside the barrier's domain"):
        simulate(big, check=False, progress=False)
    assert start_domain_violations(p) == []


def test_python_api_refuses_the_same_coercions():
    from mobius_formation.model.problem import ProblemError, random_feasible_state

    p = load_scenario("paper-sync")
    with pytest.raises(ProblemError, match="simulation.t_final"):
        p.replace(t_final=True)
    with pytest.raises(ProblemError, match="agents.random.seed"):
        random_feasible_state(p.geometry, p.gains, 3, seed=-1)
    with pytest.raises(ProblemError, match="agents.random.seed"):
        random_feasible_state(p.geometry, p.gains, 3, seed=True)
    with pytest.raises(ProblemError, match="agents.random.count"):
        random_feasible_state(p.geometry, p.gains, 2.0)
    assert random_feasible_state(p.geometry, p.gains, 3, seed=np.int64(4)).n == 3


def test_read_scenario_table_names_toml_syntax_errors(tmp_path):
    """The public reader used by sweeps and the tuner: a TOML syntax error is a
    ScenarioError on field ``toml`` (also through simulation_settings, which used to let
    tomllib's own exception through)."""
    from mobius_formation.config.scenario import read_scenario_table, simulation_settings

    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\nr_d = 1\n")
    for fn in (read_scenario_table, simulation_settings):
        with pytest.raises(ScenarioError) as ei:
            fn(bad)
        assert [f for f, _ in ei.value.errors] == ["toml"]
    table, source = read_scenario_table("paper-sync")
    assert source == "paper-sync" and table["geometry"]["orbit_radius"] == 1.0
