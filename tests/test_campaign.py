"""The random-scenario generator and a CI-sized slice of the campaign (``scripts/campaign.py``).

The generator is tested without running anything (determinism, TOML round trip, every draw
feasible, coverage of every categorical choice over 200 seeds).  The slice runs a handful of
short random scenarios through the real CLI in subprocesses, forcing every engine
(``--method``) in both planes, and checks what the campaign checks: no crash, a results
folder that ``load_results`` reads, an exit code that matches the status (0 success, 3
``barrier_resolution_lost``, 4 ``step_failed`` / ``wall_time_exceeded``).  Its counts by
status are printed (``pytest -s``).
"""

from __future__ import annotations

import copy
import importlib.util
import json
import tomllib
from collections import Counter
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mobius_formation import check_feasibility
from mobius_formation.cli.core import app
from mobius_formation.config.scenario import scenario_from_dict, to_problem
from mobius_formation.design.random_scenarios import (
    AGENT_FORMS,
    DIRECTIONS,
    FRAMES,
    KINDS,
    PATTERNS,
    PLANES,
    ROOTS,
    RandomScenarioError,
    random_scenario,
    scenario_features,
    to_toml,
)

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("campaign", ROOT / "scripts" / "campaign.py")
campaign = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(campaign)

COVERAGE_SEEDS = range(200)
ENGINES = ("auto", "chart-numba", "radau-numba", "multirate", "radau", "chart")
#: short, small scenarios for the slice (the scipy-stepped references are slow)
SLICE_RANGES = {"n_agents": (3, 5), "t_final_s": (4.0, 8.0), "samples": (21, 81)}


def _problem(data: dict):
    """The problem of a mapping after a trip through its TOML text."""
    return to_problem(scenario_from_dict(tomllib.loads(to_toml(data))))


# ---------------------------------------------------------------------------- generator
def test_same_seed_same_scenario():
    for seed in (0, 1, 12345):
        a, b = random_scenario(seed), random_scenario(seed)
        assert a == b
        assert to_toml(a) == to_toml(b)
    assert random_scenario(0) != random_scenario(1)


def test_toml_round_trip_and_name():
    for seed in range(20):
        data = random_scenario(seed)
        assert tomllib.loads(to_toml(data)) == data
        assert data["name"] == f"random-{seed}"


@pytest.fixture(scope="module")
def generated():
    return {seed: random_scenario(seed) for seed in COVERAGE_SEEDS}


def test_every_generated_scenario_is_feasible(generated):
    for seed, data in generated.items():
        problem = _problem(data)
        report = check_feasibility(problem)
        assert report.ok, (seed, report.violations)
        K = data["control"]["K"]
        assert (K < 0) == (data["control"]["pattern"] == "synchronization"), seed
        lo, hi = 3, 12
        assert lo <= problem.n <= hi


def test_coverage_of_every_choice(generated):
    feats = [scenario_features(d) for d in generated.values()]
    for key, options in (
        ("kind", KINDS),
        ("pattern", PATTERNS),
        ("root", ROOTS),
        ("direction", DIRECTIONS),
        ("plane", PLANES),
        ("frame", FRAMES),
        ("agents", AGENT_FORMS),
    ):
        seen = Counter(f[key] for f in feats)
        assert set(seen) == set(options), (key, seen)
        # drawn uniformly and never rejected: each about 200 / len(options)
        assert min(seen.values()) >= 200 / len(options) / 2, (key, seen)
    # both patterns on every graph kind, and balancing on a non-circulant graph with its flag
    pairs = Counter((f["kind"], f["pattern"]) for f in feats)
    assert all(pairs[(k, p)] > 0 for k in KINDS for p in PATTERNS), pairs
    assert any(f["noncirculant_balancing"] for f in feats)
    assert {f["n"] for f in feats} == set(range(3, 13))


def test_restricted_choices_and_ranges():
    data = random_scenario(3, kinds=("star",), planes=("transformed",), n_agents=(4, 4))
    f = scenario_features(data)
    assert (f["kind"], f["plane"], f["n"]) == ("star", "transformed", 4)
    data = random_scenario(3, t_final_s=(5.0, 6.0))
    assert 5.0 <= data["simulation"]["t_final"] <= 6.0
    with pytest.raises(ValueError, match="unknown ranges"):
        random_scenario(0, horizon=(1, 2))
    with pytest.raises(ValueError):
        random_scenario(-1)
    with pytest.raises(RandomScenarioError):  # no frame is feasible with a zero band
        random_scenario(0, band=(0.0, 0.0), max_tries=3)


def test_cli_check_accepts_generated_files(tmp_path):
    runner = CliRunner()
    for seed in (0, 5):
        path = tmp_path / f"s{seed}.toml"
        path.write_text(to_toml(random_scenario(seed)))
        res = runner.invoke(app, ["check", str(path)])
        assert res.exit_code == 0, res.output


# ---------------------------------------------------------------------------- the slice
def _slice_cases():
    """(seed, method, plane): every engine in both planes, seeds chosen in order."""
    cases = []
    seed = 0
    for method in ENGINES:
        for plane in PLANES:
            cases.append((seed, method, plane))
            seed += 1
    return cases


@pytest.fixture(scope="module")
def slice_records(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    records = []
    for seed, method, plane in _slice_cases():
        data = random_scenario(seed, planes=(plane,), **SLICE_RANGES)
        rec = campaign.run_seed(
            seed, out / method, method=method, scenario=data, keep="all", timeout=300
        )
        rec["requested_plane"] = plane
        records.append(rec)
    campaign.report(records)
    return out, records


def _check_record(rec: dict, out: Path) -> None:
    assert not rec["outcome"].startswith("crash"), rec.get("error")
    assert rec["outcome"] in campaign.STATUSES, rec
    assert rec["results_exist"] and rec["loads"], rec.get("error")
    expected = {"success": 0, "barrier_resolution_lost": 3}.get(rec["status"], 4)
    assert rec["exit_code"] == expected == rec["expected_exit_code"], rec
    assert rec["exit_code_ok"] is True
    for key in ("sample_min_D_ratio", "sample_min_fence_clearance_m"):
        assert key in rec, rec.get("error")


def test_slice_every_engine_both_planes(slice_records):
    out, records = slice_records
    assert len(records) == len(ENGINES) * len(PLANES)
    for rec in records:
        _check_record(rec, out)
        assert rec["plane"] == rec["requested_plane"]
        summary = json.loads(
            (out / rec["method"] / "runs" / f"seed-{rec['seed']:06d}" / "summary.json").read_text()
        )
        eng = summary["engine"]
        assert eng["requested_method"] == rec["method"]
        first = eng["method"].split("+")[0]
        if rec["method"] == "auto":
            assert eng["choice"].startswith("auto")
        else:
            assert first == rec["method"], eng["method"]
        assert summary["plane"] == rec["requested_plane"]
    print(Counter((r["method"], r["plane"], r["outcome"]) for r in records))


def test_exit_code_of_barrier_resolution_lost(tmp_path):
    """A resolution floor above the start's margin stops every engine at once: exit 3."""
    data = copy.deepcopy(random_scenario(100, agent_forms=("table",), **SLICE_RANGES))
    data["agents"]["random"]["error_fraction"] = 0.9  # D/delta_T^2 down to 0.19 at t = 0
    data["simulation"]["resolution_floor"] = 0.99
    rec = campaign.run_seed(100, tmp_path, scenario=data, method="chart-numba", keep="all")
    _check_record(rec, tmp_path)
    assert rec["status"] == "barrier_resolution_lost" and rec["exit_code"] == 3


def test_exit_code_of_wall_time_exceeded(tmp_path):
    """``--max-wall`` of a microsecond is spent by the first step (the scipy reference asks
    after every accepted step; a compiled engine's first chunk may finish a short run): exit 4.
    """
    data = random_scenario(101, **SLICE_RANGES)
    rec = campaign.run_seed(101, tmp_path, scenario=data, method="radau", max_wall=1e-6, keep="all")
    _check_record(rec, tmp_path)
    assert rec["status"] == "wall_time_exceeded" and rec["exit_code"] == 4


def test_campaign_main_writes_and_resumes(tmp_path, capsys):
    argv = ["--seeds", "200:202", "--out", str(tmp_path), "--range", "t_final_s=4:6"]
    argv += ["--range", "n_agents=3:4"]
    assert campaign.main(argv) == 0
    doc = json.loads((tmp_path / "campaign.json").read_text())
    assert [r["seed"] for r in doc["records"]] == [200, 201]
    lines = (tmp_path / "campaign.csv").read_text().splitlines()
    assert lines[0].split(",")[:4] == ["seed", "method", "outcome", "status"] and len(lines) == 3
    for rec in doc["records"]:
        assert rec["exit_code_ok"] is True and rec["loads"] is True
        if rec["outcome"] == "success":  # --keep failed: successful folders are removed
            assert not (tmp_path / "runs" / f"seed-{rec['seed']:06d}").exists()
    text = capsys.readouterr().out
    assert "by outcome:" in text and "by exit code:" in text and "by engine path:" in text
    # --resume: nothing left to run
    assert campaign.main([*argv, "--resume"]) == 0
    assert "0 seeds to run (2 done)" in capsys.readouterr().out


# ---------------------------------------------------------------------------- helpers
def test_campaign_helpers():
    assert campaign.parse_seeds("0:3,7, 9") == [0, 1, 2, 7, 9]
    tb = (
        "Traceback (most recent call last):\n  File x, line 1\n"
        "TypeError: Object of type ChartModes is not JSON serializable\n"
    )
    assert campaign.classify(None, None, tb, False) == "crash_after_handover"
    assert campaign.exception_line(tb).startswith("TypeError: Object of type ChartModes")
    other = "Traceback (most recent call last):\nImportError: cannot import name 'X'\n"
    other += "internal error: ImportError: cannot import name 'X'\nThis is a bug.\n"
    assert campaign.classify(70, None, other, False) == "crash"
    assert campaign.exception_line(other) == "ImportError: cannot import name 'X'"
    assert campaign.classify(1, None, "refusing to run", False) == "refused"
    assert campaign.classify(2, None, "error: bad", False) == "invalid"
    assert campaign.classify(4, {"status": "step_failed"}, "", False) == "step_failed"
    summary = {
        "engine": {"method": "chart-numba+multirate", "choice": "auto: chart-numba"},
        "handoff": {
            "engine": "chart-numba",
            "reason": "step_failed",
            "continued_with": "multirate",
        },
    }
    assert campaign.engine_path(summary) == (
        "auto: chart-numba+multirate [chart-numba step_failed -> multirate]"
    )
    assert campaign.engine_path({"engine": {"method": "radau", "requested_method": "radau"}}) == (
        "radau"
    )


# ------------------------------------------------------- runs that finish (issue 27.4)
#: Seeds whose ``auto`` run stopped with ``step_failed`` in the 1,000-seed campaign of
#: 5893e88 (bench/RESULTS.md): the shared chart step and then the multirate rescue could not
#: meet a tolerance below the rounding floor of a chart agent's ``P``.
FORMERLY_STEP_FAILED = (8, 205, 368, 407, 517, 690, 747, 922)


@pytest.mark.parametrize("seed", FORMERLY_STEP_FAILED)
def test_formerly_failing_seeds_finish(seed):
    """With the chart's ``P`` floor and RADAU5's small-correction rule each runs to its
    ``t_final``, V non-increasing over every accepted step."""
    from mobius_formation import simulate

    problem = _problem(random_scenario(seed))
    res = simulate(problem, check=False)
    assert res.status == "success", (seed, res.message)
    assert res.t[-1] == pytest.approx(problem.t_final)
    assert res.diagnostics.lyapunov_nonincreasing


@pytest.mark.parametrize("seed", (101, 318))
def test_chart_floor_stops_are_the_class_the_theorem_allows(seed):
    """The seeds that stop with ``barrier_resolution_lost`` in the chart are those whose
    post-design bound ``ln(D/delta_T^2) >= -2 V(0)/kappa1`` (Theorems 5, 6) lies below the
    chart's floor: the theorem allows a margin that float64 cannot hold.  The run stops
    there, honestly, and never below the bound."""
    import numpy as np

    from mobius_formation import simulate
    from mobius_formation.config.settings import CHART_LOG_FLOOR
    from mobius_formation.model.lyapunov import lyapunov_V, post_design_bounds
    from mobius_formation.model.planes import to_transformed

    problem = _problem(random_scenario(seed))
    law = problem.law
    rho, s, gamma = to_transformed(problem.geometry, *problem.initial_normalised())
    bound = post_design_bounds(law, float(np.sum(lyapunov_V(law, rho, s, gamma))))
    assert bound["log_min_D_ratio"] < CHART_LOG_FLOOR
    res = simulate(problem, check=False)
    assert res.status == "barrier_resolution_lost" and res.stop_kind == "chart_floor"
    ln_min = res.diagnostics.min_log10_D_ratio * np.log(10.0)
    assert bound["log_min_D_ratio"] <= ln_min < CHART_LOG_FLOOR + 1.0
    assert res.diagnostics.lyapunov_nonincreasing


#: seed 427: kappa1 = 6.6e5 and K = 4.6e6 drive an agent's speed error to delta_S within
#: 0.67 s; before the speed floor a run made ten million steps in five minutes there.
SPEED_SEED = 427


@pytest.fixture(scope="module")
def speed_problem():
    return _problem(random_scenario(SPEED_SEED))


@pytest.mark.parametrize("method", ENGINES)
def test_speed_floor_stops_every_engine(method, speed_problem, tmp_path):
    """Every engine stops with ``barrier_resolution_lost`` (``stop_kind`` ``speed_floor``)
    when a speed margin ``1 - |s~|/delta_S`` falls below ``SPEED_MARGIN_FLOOR``, at about
    the same time (independent integrators of the same trajectory), with the margin in the
    summary; ``auto`` does not hand such a stop to a barrier chart; the stop survives a
    round trip through the results folder."""
    from mobius_formation import simulate
    from mobius_formation.config.settings import SPEED_MARGIN_FLOOR
    from mobius_formation.results import load_results, write_results

    res = simulate(speed_problem, method=method, check=False)
    assert res.status == "barrier_resolution_lost", res.message
    assert res.stop_kind == "speed_floor" and res.stop_agent == 0
    assert 0.6 < res.stop_time < 0.75
    assert "speed margin" in res.message
    assert 1.0 - res.diagnostics.max_speed_error_ratio < 10 * SPEED_MARGIN_FLOOR
    assert res.diagnostics.handoff is None
    write_results(res, tmp_path / "r")
    back = load_results(tmp_path / "r")
    assert back.stop_kind == "speed_floor" and back.status == res.status
