"""Sampled-data safety filter: arc prediction against a closed form and fine numerical
integration, the filter's admissibility rules, and the paper's experiment at 50 Hz."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario
from mobius_formation.model.control import Controller
from mobius_formation.robot.fleet import FleetModel, FleetOptions
from mobius_formation.robot.loop import ControlLoop
from mobius_formation.robot.safety_filter import (
    SafetyFilter,
    checkpoint_times,
    filter_commands,
    predict_pose,
)

NAMES = ["k1", "k2", "k3", "k4"]


@pytest.fixture(scope="module")
def problem():
    return load_scenario("paper-experiment")


def _unicycle_ivp(x, y, yaw, t0, t1, cmd_at):
    """Fine RK45 integration of x' = v cos, y' = v sin, yaw' = w with a piecewise command,
    integrated piece by piece (breakpoints given by ``cmd_at``)."""
    times, cmds = cmd_at
    state = np.array([x, y, yaw], float)
    edges = [t0] + [b for b in times if t0 < b < t1] + [t1]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        mid = 0.5 * (a + b)
        j = max([i for i, tb in enumerate(times) if tb <= mid], default=None)
        v, w = (0.0, 0.0) if j is None else cmds[j]
        if b > a:
            sol = solve_ivp(
                lambda t, s, v=v, w=w: [v * math.cos(s[2]), v * math.sin(s[2]), w],
                (a, b),
                state,
                rtol=1e-12,
                atol=1e-13,
            )
            state = sol.y[:, -1]
    return state


def test_single_arc_matches_circle_closed_form():
    """Constant (v, w): the robot runs on the circle of radius v/w centred at
    p0 + i (v/w) e^{i yaw0}; after h it is at c - i (v/w) e^{i (yaw0 + w h)}."""
    rng = np.random.default_rng(3)
    x0, y0, th0 = rng.normal(size=5), rng.normal(size=5), rng.uniform(-3, 3, 5)
    v, w, h = rng.uniform(0.05, 0.8, 5), rng.uniform(-5, 5, 5), 0.37
    x, y, th = predict_pose(x0, y0, th0, np.zeros(5), h, [-1.0], v[None], w[None])
    R = v / w
    c = (x0 + 1j * y0) + 1j * R * np.exp(1j * th0)
    p = c - 1j * R * np.exp(1j * (th0 + w * h))
    assert np.allclose(x + 1j * y, p, atol=1e-12)
    assert np.allclose(th, th0 + w * h, atol=1e-14)
    # straight line (w = 0) and a stopped robot
    x, y, th = predict_pose([0.0, 1.0], [0.0, 2.0], [0.5, 1.0], [0, 0], 2.0, [-1.0],
                            np.array([[0.3, 0.0]]), np.array([[0.0, 0.0]]))  # fmt: skip
    assert np.allclose(x, [0.6 * math.cos(0.5), 1.0]) and np.allclose(y, [0.6 * math.sin(0.5), 2])


@settings(max_examples=25, deadline=None)
@given(
    st.floats(0.0, 0.06),  # latency
    st.floats(0.0, 0.05),  # pose age
    st.lists(st.tuples(st.floats(0.0, 0.8), st.floats(-6.0, 6.0)), min_size=1, max_size=6),
    st.floats(-3.0, 3.0),
)
def test_prediction_with_latency_matches_fine_integration(lat, age, cmds, yaw0):
    """Commands sent every 20 ms act ``lat`` later; the pose was measured ``age`` before the
    tick.  The prediction at t + lat equals a fine RK45 integration of the same schedule."""
    dt = 0.02
    n = len(cmds)
    t_now = n * dt
    sent_t = t_now - dt * np.arange(n, 0, -1)  # the last n ticks
    t_pose = t_now - age
    v = np.array([[c[0]] for c in cmds])
    w = np.array([[c[1]] for c in cmds])
    x, y, th = predict_pose([0.1], [-0.2], [yaw0], [t_pose], t_now + lat, sent_t, v, w, lat)
    ref = _unicycle_ivp(
        0.1, -0.2, yaw0, t_pose, t_now + lat, (list(sent_t + lat), [tuple(c) for c in cmds])
    )
    assert np.allclose([x[0], y[0], th[0]], ref, atol=1e-9)


def test_checkpoints_cover_the_tick():
    f = SafetyFilter(checkpoints=4)
    assert np.allclose(checkpoint_times(f, 0.02), [0.005, 0.01, 0.015, 0.02])
    g = SafetyFilter(checkpoints=2, horizon_s=0.1, horizon_points=2)
    assert np.allclose(checkpoint_times(g, 0.02), [0.01, 0.02, 0.06, 0.1])


def test_settings_are_validated():
    with pytest.raises(ValueError, match="safety_filter.latency_s"):
        SafetyFilter(latency_s=-0.1)
    with pytest.raises(ValueError, match="safety_filter.min_barrier_margin"):
        SafetyFilter(min_barrier_margin=1.5)
    with pytest.raises(ValueError, match="safety_filter.speed_fractions"):
        SafetyFilter(speed_fractions=(0.5,))


def _true_margins(ctrl, x, y, th, v, w, h, n=200):
    """Margins along the held arc at n fine points (independent of the filter's checkpoints)
    by RK45 integration."""
    sol = solve_ivp(
        lambda t, s: [v * math.cos(s[2]), v * math.sin(s[2]), w],
        (0, h),
        [x, y, th],
        t_eval=np.linspace(0, h, n),
        rtol=1e-11,
        atol=1e-12,
    )
    m = ctrl.margins(sol.y[0], sol.y[1], np.full(n, max(v, 1e-3)), sol.y[2])
    return m["D_ratio"], m["fence_clearance_m"] - KHEPERA4.radius_m


def test_filter_keeps_safe_commands_and_corrects_unsafe_ones(problem):
    g = problem.geometry
    ctrl = Controller(g, problem.gains, problem.graph)
    f = SafetyFilter(min_barrier_margin=0.02, min_body_clearance_m=0.002)
    # robot 0: on the orbit heading along it (safe); robot 1: 5 mm of body clearance from the
    # fence, heading straight at it at 0.5 m/s (unsafe within the tick)
    fx, fr = g.fence_center, g.fence_radius
    d = fr - KHEPERA4.radius_m - 0.005
    x = np.array([0.0, fx.real + d])
    y = np.array([-1.0, fx.imag])
    th = np.array([0.0, 0.0])
    v = np.array([0.3, 0.5])
    w = np.array([0.3, 0.0])
    r = filter_commands(f, ctrl, KHEPERA4, x, y, th, v, w, 0.02)
    assert not r.changed[0] and r.v[0] == 0.3 and r.omega[0] == 0.3
    assert r.changed[1] and not r.infeasible[1]
    # the replacement is within the limits and keeps the body clearance along the whole tick,
    # measured by fine integration
    assert 0 <= r.v[1] <= KHEPERA4.v_max and abs(r.omega[1]) <= KHEPERA4.omega_max
    assert r.v[1] + abs(r.omega[1]) * KHEPERA4.wheel_base_m / 2 <= KHEPERA4.wheel_speed_max + 1e-12
    D, C = _true_margins(ctrl, x[1], y[1], th[1], r.v[1], r.omega[1], 0.02)
    assert C.min() >= 0.002 - 1e-6, C.min()
    # the unfiltered command would have left the body outside within the tick
    D0, C0 = _true_margins(ctrl, x[1], y[1], th[1], v[1], w[1], 0.02)
    assert C0.min() < 0


def test_filter_robot_at_rest_is_always_admissible(problem):
    """Stopping keeps both margins where they are: a robot already below a floor gets a
    command that does not make it worse (never 'infeasible' with an exact prediction)."""
    g = problem.geometry
    ctrl = Controller(g, problem.gains, problem.graph)
    f = SafetyFilter(min_body_clearance_m=0.05)  # above the current clearance
    fx, fr = g.fence_center, g.fence_radius
    x = np.array([fx.real + fr - KHEPERA4.radius_m - 0.01])
    r = filter_commands(f, ctrl, KHEPERA4, x, [0.0], [0.3], [0.4], [0.0], 0.02)
    assert r.changed[0] and not r.infeasible[0]
    _, C = _true_margins(ctrl, x[0], 0.0, 0.3, r.v[0], r.omega[0], 0.02)
    assert C.min() >= r.C_floor[0] - 1e-6


def test_loop_logs_interventions_and_keeps_speed_state(problem):
    """Run the paper's experiment against the simulated plant with and without the filter: the
    two loops are identical until the first intervention; there the filter changes only what is
    sent (an event names the robot), not the controller's speed state."""
    i = problem.initial
    loops = [ControlLoop(problem, NAMES, KHEPERA4, 50.0, safety_filter=SafetyFilter())]
    loops.append(ControlLoop(problem, NAMES, KHEPERA4, 50.0))
    fleet = FleetModel(i.x, i.y, i.theta, KHEPERA4, FleetOptions(cmd_timeout_s=1e9))
    for tick in range(1500):
        t = tick * 0.02
        x, y, th, _ = fleet.measured()
        out, ref = (lp.step(t, x, y, th, np.full(4, t)) for lp in loops)
        assert np.array_equal(out.v_state, ref.v_state)
        if out.filtered.any():
            break
        assert np.array_equal(out.v, ref.v) and np.array_equal(out.omega, ref.omega)
        for k in range(4):
            fleet.command(k, out.v[k], out.omega[k], t)
        for _ in range(10):
            fleet.advance(0.002)
    else:
        pytest.fail("no intervention in 30 s")
    assert 5 < t < 19  # before the unfiltered loop crosses the barrier
    ev = [e for e in out.events if e.kind == "safety_filter"]
    assert [e.robot for e in ev] == [NAMES[k] for k in np.flatnonzero(out.filtered)]
    assert "predicted min D/delta_T^2" in ev[0].message
    k = int(np.flatnonzero(out.filtered)[0])
    assert (out.v[k], out.omega[k]) != (ref.v[k], ref.omega[k])


@pytest.mark.slow
def test_paper_experiment_50hz_with_filter_never_crosses(problem):
    """The paper's experiment at 50 Hz: without the filter the sampled loop crosses the barrier
    (t ~ 19 s); with it, the whole 100 s run keeps D > 0 and the body inside the fence, measured
    at 10 plant substeps per tick (finer than the filter's 4 checkpoints)."""
    from mobius_formation.robot.preflight import preflight

    bare = preflight(problem, KHEPERA4, 50.0, names=NAMES)
    assert bare.crossed_at is not None and 15 < bare.crossed_at < 25
    rep = preflight(problem, KHEPERA4, 50.0, names=NAMES, safety_filter=SafetyFilter())
    s = rep.summary
    assert rep.crossed_at is None and rep.t_end == pytest.approx(problem.t_final - 0.02)
    assert s["min_D_ratio"] > 0.0015  # the floor is 0.002, the live stop 0.001
    assert s["min_fence_clearance_m"] - KHEPERA4.radius_m > 0  # body inside C'
    # every item of the barrier and fence passes; the robots themselves collide (balancing
    # allows coincident clusters; issue 23.3's separation item), so that item alone fails
    failed = [it for it in rep.items if not it.ok and not it.advisory]
    assert [it.name for it in failed] == ["robot separation (bodies, radius 0.07 m)"], [
        it.line() for it in failed
    ]
    assert s["safety_filter"]["interventions"] > 0
    # independent check of the body clearance on the recorded trajectory
    a = rep.recorder.tick_arrays()
    clr = problem.geometry.fence_clearance(a["x"] + 1j * a["y"]) - KHEPERA4.radius_m
    assert clr.min() > 0


@pytest.mark.slow
def test_filter_with_latency_on_the_simulated_plant(problem):
    """A plant with 30 ms command latency: the filter predicts with the same bound and the
    body stays inside over 30 s (measured at plant substeps)."""
    from mobius_formation.robot.preflight import preflight

    rep = preflight(
        problem,
        KHEPERA4,
        50.0,
        duration=30,
        names=NAMES,
        fleet_options=FleetOptions(cmd_latency_s=0.03, cmd_timeout_s=1e9),
        safety_filter=SafetyFilter(latency_s=0.03),
    )
    assert rep.crossed_at is None
    assert rep.summary["min_fence_clearance_m"] - KHEPERA4.radius_m > 0


def test_fleet_model_matches_prediction_under_latency(problem):
    """The prediction the filter makes equals what the simulated plant does (same latency)."""
    f = FleetModel([0.0], [0.0], [0.2], KHEPERA4, FleetOptions(cmd_latency_s=0.03))
    sent_t, sv, sw = [], [], []
    for i, (v, w) in enumerate([(0.3, 1.0), (0.4, -2.0), (0.2, 0.5)]):
        f.command(0, v, w, i * 0.02)
        sent_t.append(i * 0.02)
        sv.append([v])
        sw.append([w])
        for _ in range(20):
            f.advance(0.001)
    x, y, th = predict_pose([0.0], [0.0], [0.2], [0.0], f.t, sent_t, np.array(sv), np.array(sw),
                            0.03)  # fmt: skip
    assert np.allclose([x[0], y[0], th[0]], [f.x[0], f.y[0], f.yaw[0]], atol=1e-9)
