"""The vectorised sampled-data loop against the pre-flight (one start set at a time)."""

from __future__ import annotations

import numpy as np
import pytest

from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario
from mobius_formation.model.problem import random_feasible_state
from mobius_formation.robot.fleet import FleetOptions
from mobius_formation.robot.preflight import preflight
from mobius_formation.sim.sampled import convergence_time, sampled_batch


def _pf(problem, **kw):
    rep = preflight(problem, KHEPERA4, 50.0, **kw)
    return rep.summary


@pytest.mark.parametrize("latency", [0.0, 0.03])
def test_matches_preflight_number_for_number(latency):
    base = load_scenario("paper-experiment").replace(t_final=6.0)
    starts = [random_feasible_state(base.geometry, base.gains, 4, seed) for seed in (1, 2)]
    starts.append(base.initial)
    x = np.stack([s.x for s in starts])
    y = np.stack([s.y for s in starts])
    th = np.stack([s.theta for s in starts])
    v = np.stack([s.v for s in starts])
    out = sampled_batch(base, x, y, th, KHEPERA4, 50.0, v0=v, latency_s=latency)
    for b, s in enumerate(starts):
        ref = _pf(
            base.replace(initial=s),
            fleet_options=FleetOptions(cmd_timeout_s=1e9, cmd_latency_s=latency),
        )
        assert ref["crossed_at"] is None and np.isnan(out.crossed_at[b])
        for mine, theirs in (
            (out.min_D_ratio, "min_D_ratio"),
            (out.min_fence_clearance_m, "min_fence_clearance_m"),
            (out.max_speed_error_ratio, "max_speed_error_ratio"),
            (out.max_v, "max_requested_v"),
            (out.max_omega, "max_requested_omega"),
            (out.max_wheel, "max_requested_wheel_speed"),
        ):
            assert mine[b] == pytest.approx(ref[theirs], rel=1e-9, abs=1e-12), theirs
        # robot-robot separation: the same ticks and substeps, the same pair
        assert out.min_pair_distance_m[b] == pytest.approx(
            ref["min_pair_distance_m"], rel=1e-9, abs=1e-12
        )
        assert out.min_pair_distance_time[b] == pytest.approx(ref["min_pair_distance_time"])
        names = [f"r{k}" for k in out.min_pair_distance_pair[b]]
        assert names == ref["min_pair_distance_robots"]
        assert out.min_body_clearance_m[b] == pytest.approx(
            ref["min_fence_clearance_m"] - KHEPERA4.radius_m, abs=1e-12
        )


def test_crossing_of_paper_experiment_found():
    # the pre-flight finds the 50 Hz loop of the paper's experiment crossing at t ~ 19.2 s;
    # near the barrier the loop amplifies rounding (1e-17 -> 1e-12 by t = 19 s between the two
    # array layouts), so the crossing time agrees to a few ticks, not to the bit
    p = load_scenario("paper-experiment").replace(t_final=22.0)
    ref = _pf(p)
    i = p.initial
    out = sampled_batch(p, i.x[None], i.y[None], i.theta[None], KHEPERA4, 50.0, v0=i.v[None])
    assert ref["crossed_at"] is not None
    assert out.crossed_at[0] == pytest.approx(ref["crossed_at"], abs=0.06)
    assert out.min_D_ratio[0] <= 0
    assert np.isnan(out.time_to_converge[0])


def test_convergence_time_rule():
    """The package's one rule: bounds hold to the end, for at least one orbit period."""
    t = np.arange(51.0)  # 1 s apart: exactly the 20 samples per 20-s period the rule needs
    good = np.ones((51, 4), bool)
    good[:11, 0] = False  # good from t = 11 s, held 39 s >= 20 s
    good[:40, 2] = False  # good from t = 40 s, held only 10 s: not yet known
    good[-1, 3] = False  # bad at the end: not converged
    got = convergence_time(t, good, period=20.0)
    np.testing.assert_array_equal(got[:2], [11.0, 0.0])
    assert np.isnan(got[2]) and np.isnan(got[3])


def test_zero_faults_is_the_ideal_loop():
    """The fault path with every fault at zero is the ideal loop, bit for bit (a second
    formulation of the plant: measured = true pose, commands at the tick's latency)."""
    from mobius_formation.config.faults import FaultModel

    p = load_scenario("paper-experiment").replace(t_final=3.0)
    starts = [random_feasible_state(p.geometry, p.gains, 4, seed) for seed in (5, 6)]
    x = np.stack([s.x for s in starts])
    y = np.stack([s.y for s in starts])
    th = np.stack([s.theta for s in starts])
    a = sampled_batch(p, x, y, th, KHEPERA4, 50.0)
    b = sampled_batch(p, x, y, th, KHEPERA4, 50.0, faults=FaultModel(), seeds=[1, 2])
    for k, va in a.as_columns().items():
        np.testing.assert_array_equal(va, b.as_columns()[k], err_msg=k)


@pytest.mark.parametrize(
    "latency, clamp, T", [(0.0, None, 24.0), (0.02, None, 24.0), (0.0, 0.05, 12.0)]
)
def test_matches_preflight_with_the_safety_filter(latency, clamp, T):
    """With the safety filter, the batch filters every start set's commands as the robot loop
    does: the paper's experiment at 50 Hz (the unfiltered loop crosses at t ~ 19 s) keeps the
    same margins, pair distances and intervention counts as the pre-flight's loop, start set by
    start set, and the filter's floors hold."""
    from mobius_formation.sim.safety_filter import SafetyFilter

    base = load_scenario("paper-experiment").replace(t_final=T)
    # clamp: the speed-state anti-windup, tight enough to act at hundreds of ticks (tied below;
    # 12 s: later, at the floors, the two layouts' rounding grows past the tolerance)
    filt = SafetyFilter(latency_s=latency, speed_state_fraction=clamp)
    starts = [base.initial, random_feasible_state(base.geometry, base.gains, 4, 3)]
    x = np.stack([s.x for s in starts])
    y = np.stack([s.y for s in starts])
    th = np.stack([s.theta for s in starts])
    v = np.stack([s.v for s in starts])
    out = sampled_batch(base, x, y, th, KHEPERA4, 50.0, v0=v, latency_s=latency, safety_filter=filt)
    assert out.filter_ticks[0] > 0  # it acted where the unfiltered loop crosses
    if clamp is None:
        assert out.filter_escapes.sum() > 0  # and the standstill breaker acted: tied below too
    assert (out.filter_clamps.sum() > 100) == (clamp is not None)
    for b, s in enumerate(starts):
        ref = _pf(
            base.replace(initial=s),
            fleet_options=FleetOptions(cmd_timeout_s=1e9, cmd_latency_s=latency),
            safety_filter=filt,
        )
        assert ref["crossed_at"] is None and np.isnan(out.crossed_at[b])
        for mine, theirs in (
            (out.min_D_ratio, "min_D_ratio"),
            (out.min_fence_clearance_m, "min_fence_clearance_m"),
            (out.max_speed_error_ratio, "max_speed_error_ratio"),
            (out.min_pair_distance_m, "min_pair_distance_m"),
        ):
            # the two layouts differ by rounding (as without the filter); at a floor the QP
            # turns that into ~1e-9: agreement to 1e-7
            assert mine[b] == pytest.approx(ref[theirs], rel=1e-7, abs=1e-9), theirs
        sf = ref["safety_filter"]
        assert out.filter_ticks[b] == sf["ticks_with_intervention"]
        assert out.filter_escapes[b] == sf["standstill_escapes"]
        assert out.filter_clamps[b] == sf["speed_state_clamps"]
        assert out.filter_infeasible_ticks[b] == 0 and sf["infeasible"] == 0
        if out.filter_ticks[b]:
            assert out.filter_last_t[b] == pytest.approx(sf["last_intervention_t"])
        # the floors: D/delta_T^2 >= 0.002 up to the motion between checkpoints; the body
        # "no worse" than at the start if it started closer than the floor (random starts do)
        body0 = base.geometry.fence_clearance(s.x + 1j * s.y).min() - KHEPERA4.radius_m
        assert out.min_D_ratio[b] > 0.0015
        assert out.min_body_clearance_m[b] >= min(body0, filt.min_body_clearance_m) - 1e-4


def test_a_stop_at_the_speed_barrier_keeps_the_measured_min_D():
    """A start set whose speed state is outside the speed barrier (``|s~| >= delta_S``) is
    stopped at once by the run's rule, with ``D > 0``: ``crossed_at`` is 0 and its ``min D``
    is the measured one (the start's own margin, :meth:`Controller.margins`), not forced to
    0 as for a barrier crossing."""
    from mobius_formation.model.control import Controller

    p = load_scenario("paper-experiment").replace(t_final=1.0)
    i = p.initial
    ctrl = Controller(p.geometry, p.gains, p.graph)
    g = p.geometry
    # speeds at 1.5 delta_S above s_d: |s~| / delta_S = 1.5
    v_bad = (
        (p.gains.s_d + 1.5 * p.gains.delta_S)
        * g.orbit_radius
        / np.abs(g.f_prime(g.to_normalised(i.x + 1j * i.y)))
    )
    out = sampled_batch(p, i.x[None], i.y[None], i.theta[None], KHEPERA4, 50.0, v0=v_bad[None])
    D0 = ctrl.margins(i.x, i.y, v_bad, i.theta)["D_ratio"].min()
    assert out.crossed_at[0] == 0.0
    assert out.max_speed_error_ratio[0] == pytest.approx(1.5)
    assert out.min_D_ratio[0] == pytest.approx(D0, rel=1e-12) and D0 > 0


def test_speed_not_led_by_one_tick():
    """The held speed is the speed state at the tick, the one the turn rate was computed for
    (ControlLoop.step does the same; tied above).  On an off-centre orbit, where the speed
    varies around the lap, sending the state advanced by one tick made the 50 Hz loop's orbit
    error grow with time (bench/RESULTS.md, "Sampled loop: the one-tick speed lead"); an
    error of order ``dt`` vanishes as the rate grows, so the independent reference is the same
    loop at 4x the rate: the 50 Hz loop must end within a tenth of the convergence tolerance
    of it (the old loop: 0.0114 m against 0.0031 m at 150 s, a gap of 0.3 tolerances)."""
    from mobius_formation.config.scenario import scenario_from_dict, to_problem
    from mobius_formation.design.tune import _with, first_trials, random_lab_arena

    data = random_lab_arena(0)
    p = to_problem(scenario_from_dict(data), source=data)
    q = _with(p, first_trials(p, KHEPERA4, horizon=240.0)[0][0])
    i = q.initial
    args = (q, i.x[None], i.y[None], i.theta[None], KHEPERA4)
    e50 = sampled_batch(*args, 50.0, 120.0, substeps=1).final_orbit_error_m[0]
    e200 = sampled_batch(*args, 200.0, 120.0, substeps=1).final_orbit_error_m[0]
    tol = 0.05 * q.geometry.orbit_radius
    assert np.isfinite(e50) and abs(e50 - e200) < 0.1 * tol
