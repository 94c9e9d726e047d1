"""The hand-over decision tree and ``auto``'s rule: which engine for which case (the rule
itself, not timings; the timings that justify it are in bench/RESULTS.md)."""

import pytest

from mobius_formation.engines import ENGINES
from mobius_formation.engines.handover import (
    AUTO_MULTIRATE_MIN_AGENTS,
    AUTO_RADAU_FIRST_MIN_AGENTS,
    AUTO_SHARED_STEP_MAX_AGENTS,
    CHARTS_CLOSED,
    chart_engine_after,
    plan_run,
)
from mobius_formation.engines.radau_numba import uses_full_jacobian
from mobius_formation.settings import CHART_HANDOFF, SolverSettings

AUTO = SolverSettings()


def test_thresholds_are_consistent():
    assert uses_full_jacobian(10) and not uses_full_jacobian(11)  # dense LU, then Schur
    assert AUTO_RADAU_FIRST_MIN_AGENTS > AUTO_SHARED_STEP_MAX_AGENTS
    assert AUTO_MULTIRATE_MIN_AGENTS is None or (
        AUTO_MULTIRATE_MIN_AGENTS > AUTO_SHARED_STEP_MAX_AGENTS
    )


@pytest.mark.parametrize(
    "case, n, first, closed, then",
    [
        ("paper-sync / paper-balancing", 5, "chart-numba", False, None),
        ("10 agents, exact Newton", 10, "chart-numba", False, None),
        ("complete-12", 12, "chart-numba", False, None),
        ("ring-24", 24, "chart-numba", False, None),
        ("circulant-40", 40, "chart-numba", False, None),
        ("600 agents", 600, "chart-numba", False, None),
        ("601 agents", 601, "multirate", False, None),
        ("ring-1000", 1000, "multirate", False, None),
        ("ring-10000", 10000, "multirate", False, None),
    ],
)
def test_auto_rule(case, n, first, closed, then):
    plan = plan_run(AUTO, n)
    assert plan.first == first and plan.then == then, case
    assert (plan.first_options.get("enter") == CHARTS_CLOSED) == closed
    # a run that hands over stops its first leg at CHART_HANDOFF, not at the floor
    assert plan.first_floor == (CHART_HANDOFF if then else AUTO.resolution_floor)
    assert plan.label.startswith("auto: ")


def test_retuned_threshold_sends_large_swarms_to_multirate(monkeypatch):
    from mobius_formation.engines import handover

    monkeypatch.setattr(handover, "AUTO_MULTIRATE_MIN_AGENTS", 5000)
    assert plan_run(AUTO, 4999).first == "chart-numba"
    plan = plan_run(AUTO, 5000)
    assert plan.first == "multirate" and plan.then is None and not plan.first_options


@pytest.mark.parametrize(
    "n, first, closed", [(3000, "chart-numba", True), (10000, "radau-numba", False)]
)
def test_two_leg_plan_without_a_multirate_threshold(monkeypatch, n, first, closed):
    from mobius_formation.engines import handover

    monkeypatch.setattr(handover, "AUTO_MULTIRATE_MIN_AGENTS", None)
    plan = plan_run(AUTO, n)
    assert plan.first == first and plan.then == "multirate"
    assert (plan.first_options.get("enter") == CHARTS_CLOSED) == closed
    assert plan.first_floor == CHART_HANDOFF


def test_auto_without_barrier_charts_never_opens_one():
    for n in (5, 40, 10000):
        plan = plan_run(AUTO.replace(barrier_chart=False), n)
        assert plan.then is None and plan.first_options.get("enter") == CHARTS_CLOSED


@pytest.mark.parametrize(
    "method, n, then",
    [
        ("radau", 5, "chart"),
        ("radau", 40, "chart"),
        ("radau-numba", 5, "chart-numba"),
        ("radau-numba", 40, "chart-numba"),
        ("radau-numba", 3000, "multirate"),
        ("chart-numba", 40, None),
        ("multirate", 40, None),
        ("chart", 5, None),
    ],
)
def test_explicit_engines_hand_over_as_documented(method, n, then):
    plan = plan_run(AUTO.replace(method=method), n)
    assert plan.first == method and plan.then == then
    if then is not None:
        assert chart_engine_after(method, n) == then
    assert plan_run(AUTO.replace(method=method, barrier_chart=False), n).then is None


def test_unknown_engine_and_removed_rosenbrock():
    assert "rosenbrock" not in ENGINES
    with pytest.raises(ValueError, match="method: unknown engine 'rosenbrock'"):
        plan_run(AUTO.replace(method="rosenbrock"), 5)


def test_registry_without_compiled_chart_engines_falls_back(monkeypatch):
    monkeypatch.delitem(ENGINES, "chart-numba")
    plan = plan_run(AUTO, 5)
    assert plan.first == "radau-numba" and plan.then == "chart"
