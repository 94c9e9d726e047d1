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
from mobius_formation.model.unicycle import arc_step
from mobius_formation.robot.fleet import FleetModel, FleetOptions
from mobius_formation.robot.loop import ControlLoop
from mobius_formation.sim.safety_filter import (
    SafetyFilter,
    arc_jacobian,
    checkpoint_times,
    clamp_speed_state,
    closing_speed_jacobian,
    filter_commands,
    margin_jacobian,
    predict_pose,
    speed_band,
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


def test_predict_pose_at_its_own_time_follows_the_arc_formula_at_h_zero():
    """A pose measured at the prediction time: every arc has ``h = 0``, so the pose is
    ``x + v (a c - b s)``, ``y + v (a s + b c)``, ``yaw + w 0`` with ``a = b = +0`` (``w > 0``).
    In IEEE arithmetic that is the pose itself, except ``-0.0 + +0.0 = +0.0``, and a NaN
    heading or an infinite command (``inf 0 = NaN``) gives NaN."""
    t, sent_t = 0.5, np.array([0.46, 0.48])
    v, w = np.full((2, 3), 0.2), np.full((2, 3), 1.0)
    x, y, yaw = np.array([-0.0, 0.0, 1.5]), np.array([-0.0, 0.0, -2.0]), np.full(3, 0.3)
    px, py, pth = predict_pose(x, y, yaw, np.full(3, t), t, sent_t, v, w)
    assert np.array_equal(px, [0.0, 0.0, 1.5]) and not np.signbit(px[:2]).any()
    assert np.array_equal(py, [0.0, 0.0, -2.0]) and not np.signbit(py[:2]).any()
    assert np.array_equal(pth, yaw)
    yaw[1] = np.nan
    with np.errstate(invalid="ignore"):
        px, py, pth = predict_pose(x, y, yaw, np.full(3, t), t, sent_t, v, w)
    assert np.isnan(px[1]) and np.isnan(py[1]) and np.isnan(pth[1])
    assert np.array_equal(px[[0, 2]], [0.0, 1.5])
    yaw[1], v[1, 2] = 0.3, np.inf
    with np.errstate(invalid="ignore"):
        px, py, pth = predict_pose(x, y, yaw, np.full(3, t), t, sent_t, v, w)
    assert np.isnan(px[2]) and np.isnan(py[2]) and pth[2] == 0.3
    assert np.array_equal(px[:2], [0.0, 0.0]) and np.array_equal(py[:2], [0.0, 0.0])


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
    with pytest.raises(ValueError, match="safety_filter.min_separation_m"):
        SafetyFilter(min_separation_m=-0.1)
    with pytest.raises(ValueError, match="safety_filter.weight_omega"):
        SafetyFilter(weight_omega=0.0)
    with pytest.raises(ValueError, match="safety_filter.sqp_iterations"):
        SafetyFilter(sqp_iterations=0)
    with pytest.raises(ValueError, match="safety_filter.slack_weight"):
        SafetyFilter(slack_weight=math.nan)
    assert SafetyFilter().separation(KHEPERA4) == pytest.approx(0.16)
    assert SafetyFilter(min_separation_m=0.3).separation(KHEPERA4) == 0.3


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
    at 10 plant substeps per tick (finer than the filter's 4 checkpoints), and the robots apart."""
    from mobius_formation.robot.preflight import preflight

    bare = preflight(problem, KHEPERA4, 50.0, names=NAMES)
    assert bare.crossed_at is not None and 15 < bare.crossed_at < 25
    rep = preflight(problem, KHEPERA4, 50.0, names=NAMES, safety_filter=SafetyFilter())
    s = rep.summary
    assert rep.crossed_at is None and rep.t_end == pytest.approx(problem.t_final - 0.02)
    assert s["min_D_ratio"] > 0.0015  # the floor is 0.002, the live stop 0.001
    assert s["min_fence_clearance_m"] - KHEPERA4.radius_m > 0  # body inside C'
    # every item passes, robot separation included: the QP filter also keeps the robots
    # apart (the grid-search filter before it kept the fence only, and r1, r2 touched at
    # t = 16 s); checked independently on the recorded ticks below
    failed = [it for it in rep.items if not it.ok and not it.advisory]
    assert failed == [], [it.line() for it in failed]
    assert s["safety_filter"]["interventions"] > 0
    # independent check of the body clearance on the recorded trajectory
    a = rep.recorder.tick_arrays()
    clr = problem.geometry.fence_clearance(a["x"] + 1j * a["y"]) - KHEPERA4.radius_m
    assert clr.min() > 0
    p = a["x"] + 1j * a["y"]
    i, j = np.triu_indices(p.shape[1], 1)
    assert np.abs(p[:, i] - p[:, j]).min() > 2 * KHEPERA4.radius_m  # no contact at any tick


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


# ---------------------------------------------------------------- the QP: pairs, box, slack


def _circle_arc(x, y, yaw, v, w, t):
    """Unicycle position after ``t`` under constant ``(v, w)`` by the circle's closed form
    (independent of ``arc_step``): centre ``p0 + i (v/w) e^{i yaw}``, or a straight line."""
    p0 = x + 1j * y
    if abs(w) < 1e-12:
        return p0 + v * t * np.exp(1j * yaw)
    R = v / w
    c = p0 + 1j * R * np.exp(1j * yaw)
    return c - 1j * R * np.exp(1j * (yaw + w * t))


def _in_box(r, profile=KHEPERA4, tol=1e-9):
    half = 0.5 * profile.wheel_base_m
    stop = (r.v == 0) & (r.omega == 0)
    assert np.all(((r.v >= profile.v_min - tol) | stop) & (r.v <= profile.v_max + tol))
    assert np.all(np.abs(r.omega) <= profile.omega_max + tol)
    assert np.all(np.abs(r.v) + np.abs(r.omega) * half <= profile.wheel_speed_max + tol)


def test_nominal_returned_bit_for_bit_when_no_row_is_active(problem):
    """Robots far from the fence and from each other: the nominal arrays come back unchanged
    (same values bit for bit, no QP solved)."""
    ctrl = Controller(problem.geometry, problem.gains, problem.graph)
    x = np.array([0.0, 0.6, -0.6, 0.0])
    y = np.array([-1.0, -0.2, -0.2, 0.5])
    th = np.array([0.1, 1.4, -1.6, 3.0])
    v = np.array([0.3, 0.123456789, 0.2, 0.05])
    w = np.array([0.3, -0.7, 1.0 / 3.0, 0.0])
    r = filter_commands(SafetyFilter(), ctrl, KHEPERA4, x, y, th, v, w, 0.02)
    assert r.iterations == 0 and not r.changed.any() and not r.infeasible.any()
    assert r.v.tobytes() == v.tobytes() and r.omega.tobytes() == w.tobytes()
    assert np.all(r.P_nominal > 0.5) and np.array_equal(r.P_nominal, r.P_filtered)
    # inactive robots keep their command whatever their rows say
    r = filter_commands(SafetyFilter(), ctrl, KHEPERA4, x[:2], y[:2], th[:2], [0.8, 0.8],
                        [0.0, 0.0], 0.02, active=[False, False])  # fmt: skip
    assert r.v.tolist() == [0.8, 0.8] and not r.changed.any()


def test_head_on_pair_is_kept_apart_at_every_checkpoint(problem):
    """Two robots driven head-on at 0.5 m/s for 2 s, tick after tick: the filtered commands
    keep them >= min_separation at every checkpoint and at 20 points of every tick, measured
    on the circle's closed form (not the filter's arcs); without the filter they collide."""
    ctrl = Controller(problem.geometry, problem.gains, problem.graph)
    f = SafetyFilter()
    sep = f.separation(KHEPERA4)
    x, y, th = np.array([-0.3, 0.3]), np.array([-1.0, -1.02]), np.array([0.0, math.pi])
    dt = 0.02
    tt = np.linspace(0.0, dt, 21)[1:]
    worst = np.inf
    for _ in range(100):
        r = filter_commands(f, ctrl, KHEPERA4, x, y, th, [0.5, 0.5], [0.0, 0.05], dt)
        assert not r.infeasible.any()
        _in_box(r)
        pa = _circle_arc(x[0], y[0], th[0], r.v[0], r.omega[0], tt)
        pb = _circle_arc(x[1], y[1], th[1], r.v[1], r.omega[1], tt)
        d = np.abs(pa - pb)
        worst = min(worst, d.min())
        assert d[4::5].min() >= sep - 1e-8  # the 4 checkpoints
        assert d.min() >= sep - 1e-3  # between checkpoints: within the 2 cm margin
        x, y = np.array([pa[-1].real, pb[-1].real]), np.array([pa[-1].imag, pb[-1].imag])
        th = th + r.omega * dt
    assert worst < sep + 0.01  # they did get close: the rows were active
    assert r.v.max() < 0.05  # and slowed down to (nearly) a stop
    # unfiltered, 0.5 m/s each closes the 0.6 m gap within 0.6 s
    assert 0.6 - 2 * 0.5 * 0.6 < sep


def test_infeasible_case_returns_a_slack_solution_not_the_nominal(problem):
    """A robot at the separation floor with an obstacle (an inactive robot) driving into it at
    0.6 m/s: no command in the box keeps the distance, so the QP takes slacks; the result is
    flagged, within the box, and not the nominal command."""
    ctrl = Controller(problem.geometry, problem.gains, problem.graph)
    f = SafetyFilter()
    sep = f.separation(KHEPERA4)
    x = np.array([0.0, sep + 0.001])
    y = np.array([-1.0, -1.0])
    th = np.array([0.0, math.pi])
    r = filter_commands(f, ctrl, KHEPERA4, x, y, th, [0.4, 0.6], [0.0, 0.0], 0.02,
                        active=[True, False])  # fmt: skip
    assert r.infeasible[0] and not r.infeasible[1]
    assert r.changed[0] and (r.v[0], r.omega[0]) != (0.4, 0.0)
    assert r.v[1] == 0.6  # the obstacle keeps its command
    _in_box(r)
    assert r.P_filtered[0] > r.P_nominal[0]  # best effort: better than the nominal


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 6), st.integers(0, 2**31 - 1))
def test_commands_always_within_the_actuator_box(n, seed):
    """Random crowded states near the fence with nominal commands anywhere in the box: every
    returned command is in the box, and every unflagged one passes the exact check."""
    rng = np.random.default_rng(seed)
    p = load_scenario("paper-experiment")
    g = p.geometry
    ctrl = Controller(g, p.gains, p.graph)
    rad = rng.uniform(0.0, g.fence_radius - KHEPERA4.radius_m - 0.003, n)
    ang = rng.uniform(0, 0.6, n)  # a crowded sector
    z = g.fence_center + rad * np.exp(1j * ang)
    th = rng.uniform(-math.pi, math.pi, n)
    v = rng.uniform(0.0, KHEPERA4.v_max, n)
    w = rng.uniform(-1, 1, n) * (KHEPERA4.wheel_speed_max - v) / (0.5 * KHEPERA4.wheel_base_m)
    r = filter_commands(SafetyFilter(), ctrl, KHEPERA4, z.real, z.imag, th, v, w, 0.02)
    _in_box(r)
    ok = ~r.infeasible & ~r.fallback
    assert np.all(r.C_filtered[ok] >= np.minimum(r.C_floor[ok], 0.002) - 2e-6)
    d0 = np.abs(z[:, None] - z[None, :]) + np.diag(np.full(n, np.inf))
    floor = np.minimum(SafetyFilter().separation(KHEPERA4), d0.min(axis=1))
    if not (r.infeasible.any() or r.fallback.any()):
        assert np.all(r.P_filtered >= floor - 2e-6)  # "no worse" up to 1e-6 m


def test_loop_pair_distance_paper_sync_khepera4():
    """The sampled loop (pre-flight: ControlLoop + simulated plant, 10 substeps per tick) on
    paper-sync, which synchronises the robots to one point: without the filter two Kheperas
    overlap within 30 s; with it every pair stays >= 2 * 0.07 + 0.02 m at every tick, with no
    infeasible QP."""
    from mobius_formation.robot.preflight import preflight

    p = load_scenario("paper-sync")

    def min_pair(rep):
        a = rep.recorder.tick_arrays()
        z = a["x"] + 1j * a["y"]
        d = np.abs(z[:, :, None] - z[:, None, :])
        d[:, np.arange(p.n), np.arange(p.n)] = np.inf
        return d.min()

    bare = preflight(p, KHEPERA4, 50.0, duration=30)
    assert min_pair(bare) < 2 * KHEPERA4.radius_m
    rep = preflight(p, KHEPERA4, 50.0, duration=30, safety_filter=SafetyFilter())
    assert min_pair(rep) >= 2 * 0.07 + 0.02 - 1e-5
    s = rep.summary["safety_filter"]
    assert s["interventions"] > 0 and s["infeasible"] == 0
    assert rep.crossed_at is None


def test_inactive_robot_is_a_static_obstacle(problem):
    """A stopped robot (active=False, command zero) in the path of a running one: the running
    robot slows down and never comes closer than min_separation; the stopped one is untouched."""
    ctrl = Controller(problem.geometry, problem.gains, problem.graph)
    f = SafetyFilter()
    sep = f.separation(KHEPERA4)
    x, y, th = np.array([0.0, 0.3]), np.array([-1.0, -1.0]), np.array([0.0, 0.0])
    for _ in range(250):  # the steering row caps the closing speed at (d - floor) / k
        r = filter_commands(f, ctrl, KHEPERA4, x, y, th, [0.4, 0.0], [0.0, 0.0], 0.02,
                            active=[True, False])  # fmt: skip
        assert r.v[1] == 0.0 and r.omega[1] == 0.0 and not r.infeasible.any()
        p = _circle_arc(x[0], y[0], th[0], r.v[0], r.omega[0], np.array([0.005, 0.01, 0.02]))
        assert np.abs(p - (x[1] + 1j * y[1])).min() >= sep - 1e-8
        x[0], y[0], th[0] = p[-1].real, p[-1].imag, th[0] + r.omega[0] * 0.02
    assert abs(x[1] - x[0]) < sep + 0.01


# ---------------------------------------------------------------- closed-form Jacobians


def _arc_p(yaw, v, w, t, x0=0.3, y0=-0.2):
    x, y, _ = arc_step(x0, y0, yaw, v, w, t)
    return x + 1j * y


@settings(max_examples=80, deadline=None)
@given(
    st.floats(-math.pi, math.pi),
    st.floats(0.0, 0.8),
    st.one_of(st.floats(-15.0, 15.0), st.floats(-1e-5, 1e-5)),
    st.floats(1e-3, 1.0),
)
def test_arc_jacobian_matches_finite_differences(yaw, v, w, t):
    """dp/dv and dp/domega of the closed form against central differences of arc_step, over
    turn rates from 0 (the series branch) to 15 rad/s.  (Step 1e-4: arc_step's
    ``(1 - cos(w t)) / w`` loses digits for ``|w t|`` near 1e-6.)"""
    dv, dw = arc_jacobian(yaw, v, w, t)
    e = 1e-4
    fd_v = (_arc_p(yaw, v + e, w, t) - _arc_p(yaw, v - e, w, t)) / (2 * e)
    fd_w = (_arc_p(yaw, v, w + e, t) - _arc_p(yaw, v, w - e, t)) / (2 * e)
    assert abs(dv - fd_v) <= 1e-6 * (1 + abs(fd_v))
    assert abs(dw - fd_w) <= 1e-6 * (1 + abs(fd_w))


@pytest.mark.parametrize("name", ["paper-experiment", "gentle-balancing"])
def test_margin_jacobian_matches_finite_differences(name):
    """d(D/delta_T^2) and d(fence clearance) along random motions (position and heading) of the
    closed form against central differences of Controller.margins, at random positions inside
    the fence."""
    p = load_scenario(name)
    g = p.geometry
    ctrl = Controller(g, p.gains, p.graph)
    rng = np.random.default_rng(7)
    n = 200
    rad = g.fence_radius * np.sqrt(rng.uniform(0.0, 0.95, n))
    pos = g.fence_center + rad * np.exp(1j * rng.uniform(0, 2 * np.pi, n))
    yaw = rng.uniform(-np.pi, np.pi, n)
    dp = np.exp(1j * rng.uniform(0, 2 * np.pi, n)) * rng.uniform(0, 1, n)
    dyaw = rng.uniform(-1, 1, n)
    dD, dC = margin_jacobian(g, pos, yaw, dp[None], dyaw[None])
    e = 1e-6

    def m(s):
        q = pos + s * dp
        return ctrl.margins(q.real, q.imag, np.ones(n), yaw + s * dyaw)

    hi, lo = m(e), m(-e)
    fdD = (hi["D_ratio"] - lo["D_ratio"]) / (2 * e)
    fdC = (hi["fence_clearance_m"] - lo["fence_clearance_m"]) / (2 * e)
    ok = np.isfinite(fdD)
    assert ok.sum() > n // 2
    np.testing.assert_allclose(dD[0][ok], fdD[ok], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dC[0], fdC, rtol=1e-6, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_closing_speed_jacobian_matches_finite_differences(seed):
    """The pair distance rate against a central difference in time along the arcs, and its
    derivatives in (v_i, omega_i, v_j, omega_j) against central differences in the commands."""
    rng = np.random.default_rng(seed)
    yi, yj = rng.uniform(-np.pi, np.pi, 2)
    c = rng.uniform([0.05, -3, 0.05, -3], [0.8, 3, 0.8, 3])
    pj0 = 0.3 + rng.uniform(0.2, 1.0) * np.exp(1j * rng.uniform(0, 2 * np.pi))
    t = 0.5

    def state(c, t=t):
        pi_ = _arc_p(yi, c[0], c[1], t)
        pj_ = _arc_p(yj, c[2], c[3], t, pj0.real, pj0.imag)
        return pi_, pj_, yi + c[1] * t, yj + c[3] * t

    def dist_rate(c):
        pi_, pj_, ti, tj = state(c)
        jac_i = np.array(arc_jacobian(yi, c[0], c[1], t))
        jac_j = np.array(arc_jacobian(yj, c[2], c[3], t))
        dy = np.array([0.0, t])
        return closing_speed_jacobian(pi_, pj_, ti, tj, c[0], c[2], jac_i, jac_j, dy, dy)

    d, d_dot, dd, dd_dot = dist_rate(c)
    e = 1e-6
    hi, lo = state(c, t + e), state(c, t - e)
    assert abs(d_dot - (abs(hi[0] - hi[1]) - abs(lo[0] - lo[1])) / (2 * e)) < 1e-6
    for k in range(4):
        ck = np.zeros(4)
        ck[k] = e
        a, b = dist_rate(c + ck), dist_rate(c - ck)
        assert abs(dd[k] - (a[0] - b[0]) / (2 * e)) < 1e-6 * (1 + abs(dd[k]))
        assert abs(dd_dot[k] - (a[1] - b[1]) / (2 * e)) < 1e-5 * (1 + abs(dd_dot[k]))


def test_head_on_pair_swerves_and_passes_with_the_steering_rows(problem):
    """Two robots driven at each other at 0.3 m/s, 8 cm off a head-on line, for 5 s: with the
    relative-degree-2 steering rows (default) they keep >= min_separation at every checkpoint
    (closed-form circle arcs) and pass each other, still driving; with
    pair_lookahead_s = 0 (distance rows only) they stop nose to nose instead."""
    ctrl = Controller(problem.geometry, problem.gains, problem.graph)
    dt = 0.02
    tt = np.array([0.005, 0.01, 0.015, 0.02])
    finals = {}
    for la in (0.5, 0.0):
        f = SafetyFilter(pair_lookahead_s=la)
        sep = f.separation(KHEPERA4)
        x, y, th = np.array([-0.4, 0.4]), np.array([-1.0, -1.08]), np.array([0.0, math.pi])
        for _ in range(250):
            r = filter_commands(f, ctrl, KHEPERA4, x, y, th, [0.3, 0.3], [0.0, 0.0], dt)
            assert not r.infeasible.any() and not r.fallback.any()
            _in_box(r)
            pa = _circle_arc(x[0], y[0], th[0], r.v[0], r.omega[0], tt)
            pb = _circle_arc(x[1], y[1], th[1], r.v[1], r.omega[1], tt)
            assert np.abs(pa - pb).min() >= sep - 1e-8
            x, y = np.array([pa[-1].real, pb[-1].real]), np.array([pa[-1].imag, pb[-1].imag])
            th = th + r.omega * dt
        finals[la] = (x.copy(), r.v.copy())
    (x, v), (x0, v0) = finals[0.5], finals[0.0]
    assert x[0] > x[1] + 0.1 and v.min() > 0.1  # passed each other, and still driving
    assert x0[0] < x0[1] and np.all(v0 < 0.01)  # distance rows only: stopped before each other


def test_speed_band_keeps_the_transformed_speed_within_the_band(problem):
    """With speed_band_fraction, a robot braked 1 cm from fence contact keeps
    s = |f'(r)| v / r_d within s_d -+ fraction * delta_S (here s_d = delta_S: v > 0) and is not
    flagged; 4 mm from contact the band forbids the stop it would need: the QP has no solution in
    its box, and the stop fallback sends the stop, which the exact check certifies (so not
    flagged infeasible: the band is a box, not a safety row).  Bad settings are refused, naming
    the field."""
    g, gains = problem.geometry, problem.gains
    ctrl = Controller(g, problem.gains, problem.graph)
    fx, fr = g.fence_center, g.fence_radius
    f = SafetyFilter(speed_band_fraction=0.9)
    for gap, ok in ((0.01, True), (0.004, False)):
        x = np.array([fx.real + fr - KHEPERA4.radius_m - gap])
        y = np.array([fx.imag])
        scale = g.orbit_radius / abs(g.f_prime(g.to_normalised(x[0] + 1j * y[0])))
        lo = (gains.s_d - 0.9 * gains.delta_S) * scale
        hi = max((gains.s_d + 0.9 * gains.delta_S) * scale, 0.3)
        r = filter_commands(f, ctrl, KHEPERA4, x, y, [0.0], [0.3], [0.0], 0.02)
        assert r.changed[0]
        if ok:
            assert not r.infeasible[0] and not r.fallback[0]
            assert 0 < lo - 1e-12 <= r.v[0] <= hi + 1e-12
        else:
            assert r.fallback[0] and r.v[0] == 0.0 and not r.infeasible[0]
            assert r.C_filtered[0] >= r.C_floor[0] - 1e-9  # the stop is certified
    with pytest.raises(ValueError, match="safety_filter.speed_band_fraction"):
        SafetyFilter(speed_band_fraction=0.0)
    with pytest.raises(ValueError, match="safety_filter.pair_lookahead_s"):
        SafetyFilter(pair_lookahead_s=-1.0)


def test_robot_driven_at_the_fence_turns_along_it_with_the_steering_rows(problem):
    """A robot 3 cm from body contact, driven straight at 0.2 m/s and 30 degrees outward of the
    fence's tangent, for 4 s: with the fence steering row (default) it keeps the body clearance
    floor at every checkpoint (closed-form circle arcs, clearance from the fence circle) and
    turns along the fence, still driving; with pair_lookahead_s = 0 (clearance rows only:
    braking is first order in v, turning second order) it stops at the fence instead."""
    g = problem.geometry
    ctrl = Controller(g, problem.gains, problem.graph)
    dt = 0.02
    tt = np.array([0.005, 0.01, 0.015, 0.02])
    c, R = complex(g.fence_center), g.fence_radius
    speeds = {}
    for la in (0.5, 0.0):
        f = SafetyFilter(pair_lookahead_s=la)
        p = c + (R - KHEPERA4.radius_m - 0.03)  # east of the centre: the fence's tangent is north
        x, y, th = np.array([p.real]), np.array([p.imag]), np.array([math.radians(60.0)])
        v_hist = []
        for _ in range(200):
            r = filter_commands(f, ctrl, KHEPERA4, x, y, th, [0.2], [0.0], dt)
            assert not r.infeasible.any() and not r.fallback.any()
            _in_box(r)
            pa = _circle_arc(x[0], y[0], th[0], r.v[0], r.omega[0], tt)
            clear = R - np.abs(pa - c) - KHEPERA4.radius_m
            assert clear.min() >= f.min_body_clearance_m - 1e-8
            x, y, th = np.array([pa[-1].real]), np.array([pa[-1].imag]), th + r.omega * dt
            v_hist.append(r.v[0])
        speeds[la] = np.array(v_hist)
    assert speeds[0.5][-100:].mean() > 0.1  # turned along the fence and kept driving
    assert speeds[0.0][-50:].max() < 0.02  # clearance rows only: braked to a stop


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), frac=st.floats(0.05, 1.0))
def test_speed_band_edges_are_the_speed_barrier_fraction(seed, frac):
    """At the band's edges the controller's own margin ``|s~|/delta_S``
    (:meth:`Controller.margins`, a second formulation) equals ``frac``; the clamp leaves a speed
    state inside alone, puts one outside on the nearer edge, keeps NaN, and is off with
    ``None``."""
    from mobius_formation.model.problem import random_feasible_state

    p = load_scenario("paper-experiment")
    ctrl = Controller(p.geometry, p.gains, p.graph)
    s0 = random_feasible_state(p.geometry, p.gains, 4, seed)
    lo, hi = speed_band(ctrl, s0.x, s0.y, frac)
    for edge in (lo, hi):
        m = ctrl.margins(s0.x, s0.y, edge, s0.theta)["speed_error_ratio"]
        np.testing.assert_allclose(m, frac, rtol=1e-12)
    filt = SafetyFilter(speed_state_fraction=frac)
    inside = 0.5 * (lo + hi)
    v = np.array([inside[0], hi[1] + 0.05, lo[2] - 0.05, np.nan])
    got = clamp_speed_state(filt, ctrl, s0.x, s0.y, v)
    assert got[0] == inside[0]
    assert got[1] == hi[1] and got[2] == lo[2] and np.isnan(got[3])
    off = clamp_speed_state(SafetyFilter(speed_state_fraction=None), ctrl, s0.x, s0.y, v)
    np.testing.assert_array_equal(off, v)


def test_speed_state_fraction_is_validated():
    for bad in (0.0, 1.5, -0.1, float("nan")):
        with pytest.raises(ValueError, match="safety_filter.speed_state_fraction"):
            SafetyFilter(speed_state_fraction=bad)
