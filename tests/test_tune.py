"""Gain tuner: infeasible margins by closed form, input errors, and a small search whose
outputs are checked independently (constraints recomputed, Pareto front non-dominated, the
winner re-run through preflight())."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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
    # synchronization puts every robot at one point: no separation asked (it is refused,
    # test_separation_refused_for_synchronization)
    res = tune(
        base,
        KHEPERA4,
        ss,
        margin=margin,
        rate_hz=20.0,
        horizon=60.0,
        trials=5,
        substeps=2,
        seed=1,
        separation=0.0,
    )
    df = res.trials
    assert len(df) == 5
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
    x, y, th = res.starts.poses(res.best)  # drawn apart by the separation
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
    period = 2 * np.pi * abs(res.best.geometry.sigma) / res.best.gains.s_d
    assert res.best_eval["worst_time_to_converge"] <= 60.0 - period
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
    from mobius_formation.analysis.convergence import orbit_period
    from mobius_formation.design.tune import SPEED_SHARE, gains_from_physical, search_box

    p = load_scenario("paper-experiment")
    g = p.geometry
    z = g.to_normalised(g.orbit_center + g.orbit_radius * np.exp(1j * np.linspace(0, 6.28, 2000)))
    h = 1e-6
    fp = np.abs(g.f(z + h) - g.f(z - h)) / (2 * h)
    horizon = 300.0
    box = search_box(p, KHEPERA4, rate_hz=50.0, horizon=horizon)
    lo, hi, log_scale = box["orbit_speed_m_s"]
    assert log_scale
    phys = {"barrier_rate_per_s": 1.0, "phase_rate_per_s": 0.1, "speed_tau_s": 1.0}
    phys["delta_S_fraction"] = 0.5
    s_hi = gains_from_physical(p, {**phys, "orbit_speed_m_s": hi}).s_d
    s_lo = gains_from_physical(p, {**phys, "orbit_speed_m_s": lo}).s_d
    # the fastest point of the orbit at the box's top: SPEED_SHARE of the robot's limits on a
    # circle of radius r_d (forward speed; wheels v (1 + b / 2 r_d); turn rate v / r_d)
    b, r = KHEPERA4.wheel_base_m, g.orbit_radius
    cap = min(KHEPERA4.v_max, KHEPERA4.wheel_speed_max / (1 + b / (2 * r)), KHEPERA4.omega_max * r)
    assert (s_hi * g.orbit_radius / fp).max() == pytest.approx(SPEED_SHARE * cap, rel=1e-4)
    # the bottom: four orbit periods fill the horizon
    assert orbit_period(g.sigma, s_lo) == pytest.approx(horizon / 4, rel=1e-9)
    # rates below a tenth of the loop rate; Corollary 1: delta_S <= s_d
    assert box["barrier_rate_per_s"][1] <= 5.0 and box["phase_rate_per_s"][1] <= 5.0
    assert box["delta_S_fraction"][1] < 1.0
    # a horizon too short for four periods at the robot's top speed: refused, naming it
    with pytest.raises(TuneError, match="--horizon") as ei:
        search_box(p, KHEPERA4, horizon=4 * orbit_period(g.sigma, s_hi) * 0.9)
    assert ei.value.field == "--horizon"


def _lab(seed: int, **kw):
    from mobius_formation.config.scenario import scenario_from_dict, to_problem
    from mobius_formation.design.tune import random_lab_arena

    data = random_lab_arena(seed, **kw)
    return to_problem(scenario_from_dict(data), source=data)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 1),
    u=st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5),
)
def test_physical_box_round_trips_through_check(seed, u):
    """Physical parameters -> raw gains (gains_from_physical) -> what `check` prints
    (gains_scaling, via physical_from_gains) gives the parameters back, anywhere in the box;
    and the orbit speed is the fastest point's r_d s_d / |f'| by finite differences."""
    from mobius_formation.design.tune import (
        PHYSICAL,
        gains_from_physical,
        physical_from_gains,
        search_box,
    )

    p = _lab(seed)
    box = search_box(p, KHEPERA4, rate_hz=50.0, horizon=240.0)
    phys = {}
    for name, ui in zip(PHYSICAL, u, strict=True):
        lo, hi, log_scale = box[name]
        phys[name] = lo * (hi / lo) ** ui if log_scale else lo + (hi - lo) * ui
    q = p.replace(gains=gains_from_physical(p, phys))
    back = physical_from_gains(q)
    for name in PHYSICAL:
        assert back[name] == pytest.approx(phys[name], rel=1e-9), name
    g = q.geometry
    z = g.to_normalised(g.orbit_center + g.orbit_radius * np.exp(1j * np.linspace(0, 6.2832, 4000)))
    fp = np.abs(g.f(z + 1e-6) - g.f(z - 1e-6)) / 2e-6
    assert (q.gains.s_d * g.orbit_radius / fp).max() == pytest.approx(
        phys["orbit_speed_m_s"], rel=1e-4
    )
    # the sign of K is the pattern's (Theorem 1): offset synchronization, K < 0
    assert q.gains.K < 0 and q.gains.delta_S <= q.gains.s_d


def test_first_enqueued_trial_is_feasible():
    """On a small random arena (3 robots, 50 Hz, 240-s horizon) the first trial -- the gains
    the linearisation predicts to converge fastest -- is feasible in the sampled loop,
    converges within the horizon, and the prediction is within the horizon too.  (At 20 Hz
    the same gains are not: the sampled loop's orbit error creeps up past 5 % of r_d by
    240 s, a sampling effect the continuous-time linearisation does not model.)"""
    p = _lab(0, robots=(3, 3))
    from mobius_formation.config.arena import arena_of

    ss = StartSets.parse("random:2", p.n, 0)
    res = tune(
        p,
        KHEPERA4,
        ss,
        trials=1,
        search_starts=2,
        substeps=1,
        confirm_substeps=1,
        rate_hz=50.0,
        horizon=240.0,
        arena=arena_of(p),
        separation=0.0,
    )
    row = res.trials.iloc[0]
    first = res.info["first_trials"][0]
    assert row["orbit_speed_m_s"] == pytest.approx(first["orbit_speed_m_s"])
    assert first["predicted_time_to_converge"] < 240.0
    assert bool(row["feasible"]) and res.info["first_feasible_trial"] == 0
    assert row["worst_time_to_converge"] < 240.0
    assert res.best is not None


def test_slot_order_puts_robots_in_the_offsets_order():
    """Random starts for offset synchronization are labelled so that the transformed-plane
    headings have the offsets' cyclic order (no robot must overtake another)."""
    from mobius_formation.model.planes import to_transformed

    p = _lab(1)
    ss = StartSets.parse("random:5", p.n, 3)
    x, y, th = ss.poses(p)
    geom = p.geometry
    for b in range(ss.count):
        r = geom.to_normalised(x[b] + 1j * y[b])
        v = p.gains.s_d * geom.orbit_radius / np.abs(geom.f_prime(r))
        _, _, gam = to_transformed(
            geom, r, v / geom.orbit_radius, geom.heading_to_normalised(th[b])
        )
        # offsets 2 pi k / N increase with k: the headings, unwrapped from robot 0, too
        rel = np.mod(gam - gam[0], 2 * np.pi)
        assert np.all(np.diff(rel) > 0)


def test_separation_constraint_against_the_closest_pair():
    """The separation constraint is `separation - closest centres` over every start set, the
    closest pair recomputed from each start set alone."""
    from mobius_formation.design.tune import CONSTRAINTS, _violations

    base = load_scenario("gentle-balancing").replace(t_final=5.0)
    ss = StartSets.parse("random:3", base.n, 2)
    ev = evaluate(base, KHEPERA4, ss, rate_hz=20.0, horizon=5.0)
    per = [evaluate(base, KHEPERA4, _one(ss, b), rate_hz=20.0, horizon=5.0) for b in range(3)]
    d = min(q["min_pair_distance_m"] for q in per)
    assert ev["min_pair_distance_m"] == pytest.approx(d)
    k = CONSTRAINTS.index("separation")
    assert _violations(ev, KHEPERA4, 0.0, d + 0.01)[k] == pytest.approx(0.01)
    assert _violations(ev, KHEPERA4, 0.0, d - 0.01)[k] < 0
    assert ev["worst_start"]["separation"] == int(
        np.argmin([q["min_pair_distance_m"] for q in per])
    )


def test_separation_refused_for_synchronization():
    p = load_scenario("paper-sync")
    ss = StartSets.parse("random:1", p.n, 0)
    with pytest.raises(TuneError, match="all robots converge to one point") as ei:
        tune(p, KHEPERA4, ss, margin=0.0)  # default separation: 2 * radius (contact)
    assert ei.value.field == "--separation"
    for bad in (-0.1, math.nan):
        with pytest.raises(TuneError, match="--separation"):
            tune(p, KHEPERA4, ss, margin=0.0, separation=bad)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"jobs": 0}, "--jobs"),
        ({"dask": "local:0"}, "--dask"),
        ({"dask": "somewhere"}, "--dask"),
        ({"storage": "/nonexistent-folder/x.journal"}, "--storage"),
        ({"horizon": -1.0}, "--horizon"),
    ],
)
def test_bad_options_refused_before_anything_runs(kw, field):
    p = _small()
    ss = StartSets.parse("random:1", p.n, 0)
    with pytest.raises(TuneError) as ei:
        tune(p, KHEPERA4, ss, margin=0.0, separation=0.0, **kw)
    assert ei.value.field == field


def test_fixed_start_closer_than_the_separation_is_refused():
    from mobius_formation.config.scenario import scenario_from_dict, to_problem

    data = {**_SMALL, "control": {**_SMALL["control"], "pattern": "balancing", "K": 0.3}}
    p = to_problem(scenario_from_dict(data), source=data)  # 3 balanced robots: splay, 0.87 m
    x = np.array([[0.7, 0.75, -0.7]])  # robots 0 and 1: 5 cm apart
    y = np.array([[0.0, 0.0, 0.0]])
    th = np.full((1, 3), np.pi / 2)
    with pytest.raises(TuneError, match="0.05 m apart") as ei:
        tune(p, KHEPERA4, StartSets(x, y, th), margin=0.0, rate_hz=20.0, horizon=60.0)
    assert ei.value.field == "--starts"


def test_dask_address_that_does_not_answer():
    from mobius_formation.design.tune import connect_dask

    with pytest.raises(TuneError, match="--dask") as ei:
        connect_dask("tcp://127.0.0.1:1")
    assert ei.value.field == "--dask"


def test_storage_resumes_and_refuses_other_settings(tmp_path):
    p = _small()
    ss = StartSets.parse("random:1", p.n, 0)
    kw = dict(margin=0.05, rate_hz=20.0, horizon=60.0, substeps=1, separation=0.0)
    st = tmp_path / "study.journal"
    a = tune(p, KHEPERA4, ss, trials=1, storage=st, **kw)
    b = tune(p, KHEPERA4, ss, trials=2, storage=st, **kw)  # one more trial, not two
    assert a.trials["trial"].tolist() == [0]
    assert b.trials["trial"].tolist() == [0, 1]
    assert b.trials.iloc[0]["orbit_speed_m_s"] == a.trials.iloc[0]["orbit_speed_m_s"]
    with pytest.raises(TuneError, match="margin") as ei:
        tune(p, KHEPERA4, ss, trials=2, storage=st, **{**kw, "margin": 0.06})
    assert ei.value.field == "--storage"


def test_failure_reason_counts_constraints():
    import pandas as pd

    from mobius_formation.design.tune import CONSTRAINTS, _failures, _reason

    ss = StartSets(seeds=(11, 22, 33))
    k_conv, k_sep = CONSTRAINTS.index("not_converged"), CONSTRAINTS.index("separation")
    rows = []
    for i in range(4):
        v = [0.0] * len(CONSTRAINTS)
        v[k_conv] = 1.0
        if i < 2:
            v[k_sep] = 0.05
        rows.append(
            {
                "violations": v,
                "worst_start": {"not_converged": 2, "separation": 1},
                "predicted_time_to_converge": 500.0 + i,
            }
        )
    df = pd.DataFrame(rows)
    f = _failures(df, ss)
    assert f["not_converged"] == {"trials": 4, "start": "start set 2 (seed 33)"}
    assert f["separation"] == {"trials": 2, "start": "start set 1 (seed 22)"}
    text = _reason(df, f, 240.0)
    assert "not_converged failed in 4 of 4 trials" in text and "--horizon" in text
    assert "fastest predicted 500 s" in text


def test_unknown_sampler_is_refused():
    p = load_scenario("paper-sync")
    with pytest.raises(TuneError) as ei:
        tune(p, KHEPERA4, StartSets.parse("random:1", p.n, 0), margin=0.0, sampler="cma")
    assert ei.value.field == "sampler"


def test_splay_keeps_its_harmonics_through_the_physical_box():
    """The physical-to-raw map keeps a splay problem's harmonics (floor(N/2), a property of
    the pattern, not a gain): the tuned problem is still valid splay balancing and its
    physical parameters come back."""
    from mobius_formation.design.tune import gains_from_physical, physical_from_gains

    p = load_scenario("splay-balancing")
    phys = physical_from_gains(p)
    g = gains_from_physical(p, phys)
    assert g.harmonics == p.n // 2 == p.gains.harmonics
    q = p.replace(gains=g)
    back = physical_from_gains(q)
    for name, value in phys.items():
        assert back[name] == pytest.approx(value, rel=1e-9), name


def test_tuner_runs_its_trials_through_the_safety_filter():
    """``tune(safety_filter=...)``: the winner's check on every start set is the pre-flight's
    filtered loop (``preflight(..., safety_filter=...)`` on that start set gives the same
    closest pair and intervention count), and the filter's pair floor holds there (the
    random start sets are drawn apart by the separation)."""
    from mobius_formation.sim.safety_filter import SafetyFilter

    data = {**_SMALL, "control": {**_SMALL["control"], "spacing": "even"}}
    from mobius_formation.config.scenario import scenario_from_dict, to_problem

    p = to_problem(scenario_from_dict(data), source=data)
    ss = StartSets.parse("random:2", p.n, 4)
    f = SafetyFilter()
    res = tune(p, KHEPERA4, ss, margin=0.0, rate_hz=20.0, horizon=40.0, trials=2,
               search_starts=2, safety_filter=f)  # fmt: skip
    assert res.safety_filter is f and res.info["safety_filter"] == f.summary()
    assert res.trials["filter_ticks"].notna().all()
    if res.best is None:
        pytest.skip(f"no gains in 2 trials: {res.reason}")
    o = res.best_eval["per_start"]
    x, y, th = res.starts.poses(res.best)  # drawn apart by the separation
    from mobius_formation.model.problem import InitialState

    for b in range(ss.count):
        g, geo = res.best.gains, res.best.geometry
        v = g.s_d * geo.orbit_radius / np.abs(geo.f_prime(geo.to_normalised(x[b] + 1j * y[b])))
        pb = res.best.replace(initial=InitialState(x[b], y[b], v, th[b]))
        ref = preflight(pb, KHEPERA4, 20.0, 40.0, safety_filter=f).summary
        assert o.min_pair_distance_m[b] == pytest.approx(ref["min_pair_distance_m"], rel=1e-7)
        assert o.filter_ticks[b] == ref["safety_filter"]["ticks_with_intervention"]
        assert o.min_pair_distance_m[b] >= f.separation(KHEPERA4) - 1e-4


def test_tuner_with_faults_refuses_a_latency():
    from mobius_formation.config.faults import KHEPERA_MOCAP_LAB

    p = _small()
    ss = StartSets.parse("random:1", p.n, 0)
    with pytest.raises(TuneError, match="must be 0 with faults") as ei:
        tune(p, KHEPERA4, ss, margin=0.0, separation=0.0, latency_s=0.02,
             faults=KHEPERA_MOCAP_LAB)  # fmt: skip
    assert ei.value.field == "--latency"


def test_cli_tune_refuses_an_unknown_fault_profile():
    from typer.testing import CliRunner

    from mobius_formation.cli.core import app

    r = CliRunner().invoke(app, ["tune", "paper-balancing", "--faults", "nope", "--trials", "1"])
    assert r.exit_code == 2, r.output
    assert "--faults: unknown fault profile 'nope'" in r.output
    assert "Traceback" not in r.output


def test_filter_by_default_follows_the_separation():
    """`tune` runs its trials through the safety filter when not told, exactly when two or more
    robots must keep a separation (the default separation is body contact, 2 radius)."""
    import dataclasses

    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.design.tune import filter_by_default

    p = load_scenario("paper-experiment")  # 4 robots
    assert filter_by_default(p, KHEPERA4, None)  # default: 2 x 0.07 m
    assert filter_by_default(p, KHEPERA4, 0.2)
    assert not filter_by_default(p, KHEPERA4, 0.0)  # --separation 0: off
    point = dataclasses.replace(KHEPERA4, radius_m=0.0)
    assert not filter_by_default(p, point, None)  # a point robot: no default separation
    assert filter_by_default(p, point, 0.1)


def test_confirmation_screens_later_candidates_on_the_start_sets_that_failed_faster_ones(
    monkeypatch,
):
    """The winner's confirmation logic, on a stand-in loop: start sets 4 and 5 (outside the
    4 search sets) do not converge for gains with ``s_d`` above a threshold, every other start
    set converges in ``10 / s_d`` s.  The fastest feasible trial then fails on all 6 start sets;
    the later fast ones are screened out on start sets 4 and 5 alone (never run on all 6); the
    fastest slow one passes the screen and the full run and wins.  (The threshold splits the
    feasible trials; the stand-in's numbers are not a model of anything.)"""
    import types

    import mobius_formation.sim.sampled as sampled_mod

    base = _small()
    ss = StartSets.parse("random:6", base.n, 4)
    full = {}  # pose fingerprint -> start-set index, filled on the first call with all 6
    calls = []
    hard_seeds = set(ss.seeds[4:])
    threshold = {}

    def fake(problem, x, y, th, profile, rate_hz, horizon, **kw):
        key = [round(float(a), 9) for a in x[:, 0]]
        if not full:
            x6, _, _ = ss.poses(problem)
            full.update({round(float(a), 9): b for b, a in enumerate(x6[:, 0])})
        idx = [full[k] for k in key]
        calls.append((problem.gains.s_d, tuple(idx)))
        s_d = problem.gains.s_d
        B = len(idx)
        fast = s_d > threshold["s_d"]
        ttc = np.array([np.nan if fast and ss.seeds[i] in hard_seeds else 10.0 / s_d for i in idx])
        one = np.ones(B)
        return types.SimpleNamespace(
            time_to_converge=ttc, crossed_at=np.full(B, np.nan), min_pair_distance_m=one,
            min_body_clearance_m=one, min_fence_clearance_m=one, min_D_ratio=one,
            max_v=0.01 * one, max_omega=0.01 * one, max_wheel=0.01 * one, aborted_at=None,
            filter_ticks=None, filter_infeasible_ticks=None,
        )  # fmt: skip

    monkeypatch.setattr(sampled_mod, "sampled_batch", fake)
    # the threshold: the median s_d of the trials this seed draws (a first search finds it)
    threshold["s_d"] = np.inf
    kw = dict(margin=0.05, rate_hz=20.0, horizon=60.0, trials=8, search_starts=4, seed=1)
    probe = tune(base, KHEPERA4, ss, separation=0.0, **kw)
    from mobius_formation.design.tune import PHYSICAL, gains_from_physical

    sd = sorted(
        gains_from_physical(base, {k: float(r[k]) for k in PHYSICAL}).s_d
        for _, r in probe.trials.iterrows()
    )
    threshold["s_d"] = 0.5 * (sd[3] + sd[4])
    calls.clear()
    res = tune(base, KHEPERA4, ss, separation=0.0, **kw)
    conf = res.info["confirmed"]
    assert conf[0] == {"trial": conf[0]["trial"], "run": "full", "passed": False}
    assert conf[-1]["run"] == "full" and conf[-1]["passed"]
    assert all(c["run"] == "screen" and not c["passed"] for c in conf[1:-1])
    # the screens ran on start sets 4 and 5 only; two runs on all six
    confirm_calls = calls[8:]
    assert [c[1] for c in confirm_calls] == [tuple(range(6))] + [(4, 5)] * (len(conf) - 1) + [
        tuple(range(6))
    ]
    assert res.best is not None and res.best.gains.s_d < threshold["s_d"]
    # the winner is the fastest (highest s_d: ttc = 10 / s_d) of the slow trials
    assert res.best.gains.s_d == pytest.approx(sd[3])
