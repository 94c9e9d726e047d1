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


def _apart_starts(problem, n, seeds, separation=0.18, margin=0.01):
    """Random feasible starts (the paper's feasible set) with the robots apart: candidates
    kept greedily when every pair is ``separation + margin`` apart and the body ``margin``
    inside the fence (as the filter campaign's starts)."""
    g = problem.geometry
    out = []
    for seed in seeds:
        c = random_feasible_state(g, problem.gains, 60 * n, seed=seed)
        p = c.x + 1j * c.y
        clear = g.fence_clearance(p) - KHEPERA4.radius_m
        keep: list[int] = []
        for k in range(p.size):
            if clear[k] >= margin and (not keep or np.abs(p[keep] - p[k]).min() >= separation):
                keep.append(k)
            if len(keep) == n:
                break
        assert len(keep) == n
        out.append([a[keep] for a in (c.x, c.y, c.theta, c.v)])
    return [np.stack(z) for z in zip(*out, strict=True)]


def _target(name, n):
    from mobius_formation.model.graphs import complete, ring
    from mobius_formation.model.problem import segment_gains

    base = load_scenario(name)
    offsets = None if base.phase_offsets is None else 2 * np.pi * np.arange(n) / n
    graph = complete(n) if base.pattern == "splay" else ring(n)
    return base.replace(
        graph=graph, phase_offsets=offsets, gains=segment_gains(base.gains, base.pattern, n)
    )


@pytest.mark.parametrize(
    "name, n, latency, clamp, T, faults",
    [
        ("splay-balancing", 4, 0.0, None, 14.0, False),  # the breaker escapes (asserted)
        ("splay-balancing", 4, 0.02, 0.05, 10.0, False),
        ("offset-sync", 5, 0.02, None, 10.0, False),
        ("offset-sync", 5, 0.0, 0.05, 10.0, False),
        ("splay-balancing", 4, 0.0, None, 6.0, True),  # faults: per-start predictions
    ],
)
def test_batched_pass_check_is_the_per_start_filter_bit_for_bit(name, n, latency, clamp, T, faults):
    """The batched pass-check (``nominal_passes`` for all due start sets, the per-start filter
    only where the nominal does not pass or an escape is in force) gives the outcome of the
    per-start path exactly: every field, every start set."""
    from mobius_formation.config.faults import FaultModel
    from mobius_formation.sim.safety_filter import SafetyFilter

    p = _target(name, n)
    x, y, th, v = _apart_starts(p, n, range(3))
    filt = SafetyFilter(latency_s=latency, speed_state_fraction=clamp)
    kw = {"latency_s": latency}
    if faults:
        fm = FaultModel(pose_sigma_m=0.002, pose_drop_probability=0.1, late_tick_probability=0.2,
                        late_tick_max_s=0.01, cmd_latency_s=0.01, cmd_jitter_s=0.005)  # fmt: skip
        kw = {"faults": fm, "seeds": [1, 2, 3]}
    outs = [
        sampled_batch(
            p,
            x,
            y,
            th,
            KHEPERA4,
            50.0,
            T,
            v0=v,
            substeps=4,
            safety_filter=filt,
            _batched_check=bc,
            **kw,
        )  # fmt: skip
        for bc in (False, True)
    ]
    ref, new = (o.as_columns() for o in outs)
    assert ref.keys() == new.keys()
    for k in ref:
        np.testing.assert_array_equal(new[k], ref[k], err_msg=k)  # NaN == NaN here
    assert outs[0].t_end == outs[1].t_end and outs[0].aborted_at == outs[1].aborted_at
    # both paths were taken: ticks with and without an intervention
    ticks = int(round(T * 50))
    assert 0 < outs[1].filter_ticks.sum() < 3 * ticks * 0.9
    if name == "splay-balancing" and latency == 0.0 and not faults:
        assert outs[1].filter_escapes.sum() > 0


def test_nominal_passes_is_the_filters_own_pass_test():
    """``nominal_passes`` is True exactly where ``filter_commands`` returns the nominal
    without a QP (``iterations == 0``), on spread and crowded fleets."""
    from mobius_formation.model.control import Controller
    from mobius_formation.sim.safety_filter import SafetyFilter, filter_commands, nominal_passes

    p = _target("splay-balancing", 4)
    ctrl = Controller(p.geometry, p.gains, p.graph, p.phase_offsets)
    filt = SafetyFilter()
    x, y, th, v = _apart_starts(p, 4, range(6))
    crowd = [random_feasible_state(p.geometry, p.gains, 4, s) for s in range(6)]
    x = np.vstack([x, [c.x for c in crowd]])
    y = np.vstack([y, [c.y for c in crowd]])
    th = np.vstack([th, [c.theta for c in crowd]])
    v = np.vstack([v, [np.minimum(c.v, KHEPERA4.v_max) for c in crowd]])
    w = np.random.default_rng(0).uniform(-1.0, 1.0, x.shape)
    got = nominal_passes(filt, ctrl, KHEPERA4, x, y, th, v, w, 0.02)
    want = [
        filter_commands(filt, ctrl, KHEPERA4, x[b], y[b], th[b], v[b], w[b], 0.02).iterations == 0
        for b in range(x.shape[0])
    ]
    np.testing.assert_array_equal(got, want)
    assert got.any() and not got.all()


def test_predict_pose_at_its_own_time_is_the_pose():
    """What the batched check relies on at latency 0: a pose measured at the prediction time
    comes back bit for bit (every arc has ``h = 0``: ``x + v (0 c -+ 0 s) = x`` for finite,
    nonzero ``x``)."""
    from mobius_formation.sim.safety_filter import predict_pose

    rng = np.random.default_rng(3)
    x, y, yaw = rng.normal(size=(3, 7))
    t = 1.26
    sent_t = np.array([1.2, 1.22, 1.24])
    sv, sw = rng.uniform(-0.5, 0.5, (3, 7)), rng.uniform(-3.0, 3.0, (3, 7))
    got = predict_pose(x, y, yaw, np.full(7, t), t, sent_t, sv, sw, 0.0)
    for a, b in zip(got, (x, y, yaw), strict=True):
        assert np.array_equal(a, b) and not np.shares_memory(a, b)


def test_standstill_record_of_an_unchanged_command_resets_the_timers():
    """What the batched check relies on for the start sets whose nominal passed: ``record``
    with the command sent equal to the nominal blocks no robot (``v <= 0.1 v`` fails for
    ``v > v_min > 0``), so every timer returns to 0 and no escape starts."""
    from mobius_formation.sim.standstill import Standstill, StandstillRule

    rule = StandstillRule()
    st = Standstill(rule, 5, 0.02)
    st.blocked_for[:] = [0.0, 0.5, 0.98, 0.3, 0.1]
    v = np.array([0.0, 1e-4, 0.05, 0.1, -0.02])
    start = st.record(3.0, v, v.copy(), np.ones(5, bool))
    assert not start.any() and st.escapes == 0
    np.testing.assert_array_equal(st.blocked_for, 0.0)
    np.testing.assert_array_equal(st.escape_until, -np.inf)
