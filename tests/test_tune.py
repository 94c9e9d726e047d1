"""Gain tuner: infeasible margins by closed form, input errors, and a small search whose
outputs are checked independently (constraints recomputed, Pareto front non-dominated, the
winner re-run through preflight())."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

pytest.importorskip("optuna")

from mobius_formation.config.robots import KHEPERA4  # noqa: E402
from mobius_formation.config.scenario import load_scenario, write_scenario  # noqa: E402
from mobius_formation.design.tune import (  # noqa: E402
    StartSets,
    TuneError,
    evaluate,
    precheck,
    tune,
    tuned_scenario,
)
from mobius_formation.robot.preflight import preflight  # noqa: E402


def test_paper_circles_cannot_give_5cm():
    # Example 1: the orbit |z| = 1 is mu - lambda - 1 = sqrt(5/2) - 1/2 - 1 = 0.0811 m from the
    # fence at its narrowest; a Khepera IV body (7 cm) on the orbit keeps 1.1 cm
    p = load_scenario("paper-experiment")
    gap = math.sqrt(2.5) - 0.5 - 1.0 - 0.07
    with pytest.raises(TuneError) as ei:
        precheck(p, KHEPERA4, 0.05, None, False)
    assert ei.value.field == "--margin"
    assert f"{gap:.4g} m" in str(ei.value)
    precheck(p, KHEPERA4, 0.01, None, False)  # 1 cm is not excluded by geometry


@pytest.mark.parametrize("margin", [-0.01, math.nan, math.inf])
def test_bad_margin(margin):
    with pytest.raises(TuneError, match="--margin"):
        precheck(load_scenario("paper-sync"), KHEPERA4, margin, None, False)


def test_start_sets_parse(tmp_path):
    with pytest.raises(TuneError, match="--starts"):
        StartSets.parse("random:0", 5)
    with pytest.raises(TuneError, match="--starts: no such file"):
        StartSets.parse(str(tmp_path / "nope.csv"), 5)
    f = tmp_path / "s.csv"
    f.write_text("start,agent,x,y,theta_deg\n0,0,1,0,90\n0,1,0,1,180\n1,0,1,0,90\n")
    with pytest.raises(TuneError, match="every start set needs 2 robots"):
        StartSets.parse(str(f), 2)
    f.write_text("start,agent,x,y,theta_deg\n0,0,1,0,90\n0,1,0,1,180\n")
    s = StartSets.parse(str(f), 2)
    np.testing.assert_allclose(s.theta, [[math.pi / 2, math.pi]])
    # random sets are reproducible and distinct
    a, b = StartSets.parse("random:3", 5, 1), StartSets.parse("random:3", 5, 1)
    assert a.seeds == b.seeds and len(set(a.seeds)) == 3


@pytest.mark.slow
def test_small_search_consistent(tmp_path):
    base = _small()
    ss = StartSets.parse("random:2", base.n, 4)
    margin = 0.05
    res = tune(
        base, KHEPERA4, ss, margin=margin, rate_hz=20.0, horizon=60.0, trials=5, substeps=2, seed=1
    )
    df = res.trials
    assert len(df) == 5
    # the scenario's own gains (trial 0) converge by ~37 s; the verdict needs the bounds to hold
    # for one orbit period (2 pi / 0.4 = 15.7 s) after that, hence the 60-s horizon
    assert res.best is not None
    # feasibility recomputed from the reported worst cases
    ok = (
        (df["min_body_clearance_m"] >= margin)
        & (df["crossed"] == 0)
        & (df["max_v"] <= KHEPERA4.v_max)
        & (df["max_omega"] <= KHEPERA4.omega_max)
        & (df["max_wheel"] <= KHEPERA4.wheel_speed_max)
        & (df["not_converged"] == 0)
    )
    assert (ok == df["feasible"]).all()
    # Pareto front: sorted by time, clearance strictly increasing, nothing dominates it
    P = res.pareto
    if len(P) > 1:
        assert np.all(np.diff(P["worst_time_to_converge"]) >= 0)
        assert np.all(np.diff(P["min_body_clearance_m"]) > 0)
    # the winner, re-run through the real pre-flight on each start set
    o = res.best_eval["per_start"]
    x, y, th = ss.poses(res.best)
    from mobius_formation.model.problem import InitialState

    g, geom = res.best.gains, res.best.geometry
    for b in range(ss.count):
        v = g.s_d * geom.orbit_radius / np.abs(geom.f_prime(geom.to_normalised(x[b] + 1j * y[b])))
        rep = preflight(
            res.best.replace(initial=InitialState(x[b], y[b], v, th[b])), KHEPERA4, 20.0
        )
        assert rep.summary["min_fence_clearance_m"] == pytest.approx(
            o.min_fence_clearance_m[b], rel=1e-6, abs=1e-9
        )
    assert res.best_eval["worst_time_to_converge"] <= 60.0 - 2 * np.pi / 0.4
    assert res.best_eval["min_body_clearance_m"] >= margin
    data = tuned_scenario(_SMALL, res.best, ss, res.info)
    back = load_scenario(write_scenario(data, tmp_path / "tuned.toml"))
    assert back.gains == res.best.gains
    assert tomllib.loads((tmp_path / "tuned.toml").read_text())["control"]["K"] < 0


_SMALL = {
    "name": "small",
    "geometry": {
        "orbit_center": [0.0, 0.0],
        "orbit_radius": 0.5,
        "fence_center": [0.0, 0.0],
        "fence_radius": 1.0,
    },
    "graph": {"kind": "ring"},
    "control": {
        "pattern": "synchronization",
        "s_d": 0.4,
        "delta_S": 0.3,
        "kappa1": 1.0,
        "kappa2": 5.0,
        "K": -0.3,
    },
    "agents": {"random": {"count": 3, "seed": 1}},
    "simulation": {"t_final": 40.0},
}


def _small():
    from mobius_formation.config.scenario import scenario_from_dict, to_problem

    return to_problem(scenario_from_dict(_SMALL), source=_SMALL)


def test_evaluate_worst_case_is_min_over_starts():
    base = load_scenario("gentle-balancing").replace(t_final=5.0)
    ss = StartSets.parse("random:3", base.n, 2)
    ev = evaluate(base, KHEPERA4, ss, rate_hz=20.0, horizon=5.0)
    per = [evaluate(base, KHEPERA4, _one(ss, b), rate_hz=20.0, horizon=5.0) for b in range(3)]
    assert ev["min_body_clearance_m"] == pytest.approx(min(p["min_body_clearance_m"] for p in per))
    assert ev["max_omega"] == pytest.approx(max(p["max_omega"] for p in per))


def _one(ss: StartSets, b: int) -> StartSets:
    return StartSets(seeds=(ss.seeds[b],))


def test_write_scenario_round_trips_what_toml_can_carry(tmp_path):
    """write_scenario writes TOML that reads back as the table given (checked by the writer
    itself, no longer an ``assert`` that ``python -O`` drops): tuples as lists, NaN, quotes,
    backslashes and control characters in strings (a multi-line description used to make
    invalid TOML), ``None`` entries left out."""
    desc = 'two "lines"\nwith a \\ backslash,\ta tab and \x7f'
    ok = {"name": "x", "description": desc, "geometry": {"c": (0.0, 1.0), "w": math.nan, "n": None}}
    back = tomllib.loads(write_scenario(ok, tmp_path / "ok.toml").read_text())
    assert back["description"] == desc
    assert back["geometry"]["c"] == [0.0, 1.0] and math.isnan(back["geometry"]["w"])
    assert "n" not in back["geometry"]
    with pytest.raises(TypeError, match="cannot write"):
        write_scenario({"name": object()}, tmp_path / "bad.toml")
    assert not (tmp_path / "bad.toml").exists()


def test_search_box_keeps_the_orbit_speed_within_its_band():
    # physical speed on the orbit at transformed speed s: v = s r_d / |f'(z)| (rho = f(z),
    # z = the normalised position); |f'| here by central differences of f, not f_prime
    from mobius_formation.design.tune import search_box

    p = load_scenario("paper-experiment")
    g = p.geometry
    z = g.to_normalised(g.orbit_center + g.orbit_radius * np.exp(1j * np.linspace(0, 6.28, 2000)))
    h = 1e-6
    fp = np.abs(g.f(z + h) - g.f(z - h)) / (2 * h)
    box = search_box(p, KHEPERA4)
    lo, hi, log_scale = box["s_d"]
    assert log_scale
    v_lo = lo * g.orbit_radius / fp
    v_hi = hi * g.orbit_radius / fp
    assert v_lo.min() == pytest.approx(0.05 * KHEPERA4.v_max, rel=1e-4)
    assert v_hi.max() == pytest.approx(0.6 * KHEPERA4.v_max, rel=1e-4)
    # a concentric orbit of radius r: |f'| = 1 on it
    lo_c, hi_c, _ = search_box(p, KHEPERA4, orbit_radius=0.8)["s_d"]
    assert (lo_c * 0.8, hi_c * 0.8) == pytest.approx((0.05 * KHEPERA4.v_max, 0.6 * KHEPERA4.v_max))
    assert box["delta_S_fraction"][1] < 1.0  # Corollary 1: delta_S <= s_d


def test_unknown_sampler_is_refused():
    p = load_scenario("paper-sync")
    with pytest.raises(TuneError) as ei:
        tune(p, KHEPERA4, StartSets.parse("random:1", p.n, 0), margin=0.0, sampler="cma")
    assert ei.value.field == "sampler"
