"""The standstill breaker of the safety filter: the free heading against its definition, the
timers, and two robots on a head-on line that the filter alone stops for good."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario
from mobius_formation.model.control import Controller
from mobius_formation.model.unicycle import arc_step
from mobius_formation.sim.safety_filter import SafetyFilter, filter_commands
from mobius_formation.sim.standstill import (
    Standstill,
    StandstillRule,
    free_heading,
    passes_quietly,
)


def _unit(a):
    return np.array([math.cos(a), math.sin(a)])


def test_free_heading_without_rows_is_the_heading():
    assert free_heading(0.7, np.zeros((0, 2))) == 0.7


def test_free_heading_turns_a_quarter_to_the_right_of_an_obstacle_ahead():
    """An obstacle dead ahead (its outward normal points back at the robot): the nearest
    headings with e . n >= 0 are +-90 degrees; the right-hand (clockwise) one is taken."""
    yaw = 0.3
    h = free_heading(yaw, _unit(yaw + math.pi)[None])
    assert math.remainder(h - yaw, 2 * math.pi) == pytest.approx(-math.pi / 2)


def test_free_heading_when_surrounded_maximises_the_worst_row():
    """Normals all around: no free heading; the one returned maximises min_j e . n_j (here
    the bisector of the widest gap between the normals)."""
    normals = np.stack([_unit(a) for a in (0.0, 2.0, 4.0)])
    h = free_heading(0.0, normals, headings=3600)
    grid = np.linspace(0, 2 * math.pi, 20001)
    e = np.stack([np.cos(grid), np.sin(grid)], axis=1)
    best = (e @ normals.T).min(axis=1).max()
    assert (_unit(h) @ normals.T).min() == pytest.approx(best, abs=2e-4)  # 0.1-degree grid


@settings(max_examples=200, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    angles=st.lists(st.floats(-math.pi, math.pi), min_size=1, max_size=4),
    spread=st.floats(0.0, 1.2),
)
def test_free_heading_is_free_and_nearest(yaw, angles, spread):
    """Normals within a cone of half-angle ``spread`` < 90 degrees always leave free headings:
    the one returned is free, and no free candidate of the grid is nearer to the heading."""
    base = angles[0]
    normals = np.stack([_unit(base + spread * math.sin(a)) for a in angles])
    k = 72
    h = free_heading(yaw, normals, k)
    assert (_unit(h) @ normals.T).min() >= -1e-12
    cand = yaw + 2 * math.pi * np.arange(k) / k
    e = np.stack([np.cos(cand), np.sin(cand)], axis=1)
    free = (e @ normals.T).min(axis=1) >= -1e-12
    turn = np.abs(np.remainder(cand - yaw + math.pi, 2 * math.pi) - math.pi)
    assert abs(math.remainder(h - yaw, 2 * math.pi)) <= turn[free].min() + 1e-9


def test_timers_start_an_escape_after_the_blocked_time_and_end_it():
    """Blocked (sent <= 10 % of a driving nominal) for 1 s at 50 Hz: the escape starts at the
    50th tick and lasts 3 s; a tick that is not blocked resets the count."""
    rule = StandstillRule(after_s=1.0, escape_s=3.0)
    s = Standstill(rule, 2, 0.02)
    on = np.ones(2, bool)
    starts = []
    for i in range(60):
        t = i * 0.02
        sent = np.array([0.0, 0.0 if i != 30 else 0.2])  # robot 1 moves once, at tick 30
        starts.append(s.record(t, np.array([0.2, 0.2]), sent, on))
    first = [next((i for i, st_ in enumerate(starts) if st_[k]), None) for k in range(2)]
    assert first == [49, None]
    assert s.escaping(49 * 0.02 + 2.99).tolist() == [True, False]
    assert not s.escaping(49 * 0.02 + 3.01).any()
    assert s.escapes == 1
    with pytest.raises(ValueError, match="standstill.after_s"):
        StandstillRule(after_s=0.0)
    with pytest.raises(ValueError, match="safety_filter.standstill_escape_s"):
        SafetyFilter(standstill_after_s=1.0, standstill_escape_s=-1.0)


def _state(s):
    return (s.blocked_for.tobytes(), s.escape_until.tobytes(), s.escapes)


@pytest.mark.parametrize(
    ("after_s", "v", "active", "escaping"),
    [
        # finite nominal speeds: nobody is blocked, the timers return to 0
        (1.0, [0.0, 1e-4, 0.05, 0.1, -0.02], [1, 1, 1, 1, 1], [0, 0, 0, 0, 0]),
        # an infinite one is blocked (inf <= 0.1 inf): its timer runs on and starts an escape
        (1.0, [0.2, np.inf, np.inf, 0.05, np.nan], [1, 1, 1, 1, 1], [0, 0, 0, 0, 0]),
        # ... unless the robot is escaping or not active
        (1.0, [np.inf, np.inf, np.inf, 0.1, 0.1], [1, 0, 1, 1, 1], [0, 0, 1, 0, 0]),
        # after_s below the 1e-9 slack: a zero timer starts an escape on every tick
        (1e-10, [0.0, 1e-4, 0.05, 0.1, -0.02], [1, 1, 1, 1, 1], [0, 0, 0, 0, 0]),
    ],
)
def test_record_passed_is_record_with_the_nominal_sent(after_s, v, active, escaping):
    """``record_passed(t, v)`` (the filter sent the nominal unchanged) leaves the breaker
    exactly as ``record(t, v, v)`` does, bit for bit, and returns the same escapes."""
    rule = StandstillRule(after_s=after_s)
    v, active = np.array(v), np.array(active, bool)
    a, b = Standstill(rule, 5, 0.02), Standstill(rule, 5, 0.02)
    for s in (a, b):
        s.blocked_for[:] = [0.0, 0.5, 0.99, 0.3, 0.1]
        s.escape_until[np.array(escaping, bool)] = 4.0
        s.escapes = 2
    with np.errstate(invalid="ignore"):
        want = a.record(3.0, v, v.copy(), active)
        got = b.record_passed(3.0, v, active)
    np.testing.assert_array_equal(got, want)
    assert got.dtype == want.dtype == bool
    assert _state(b) == _state(a)
    quiet = passes_quietly(rule, v, active)
    assert bool(quiet) == (not want.any() and not a.blocked_for.any())


def test_passes_quietly_row_by_row():
    """Over a batch of rows: a row is quiet iff ``record(t, v, v)`` from running timers starts
    no escape and leaves every timer at 0."""
    rule = StandstillRule()
    v = np.array([[0.1, 0.2, 0.0], [0.1, np.inf, 0.0], [np.nan, 0.3, -1.0]])
    got = passes_quietly(rule, v, np.ones(3, bool))
    want = []
    for row in v:
        s = Standstill(rule, 3, 0.02)
        s.blocked_for[:] = 0.5
        start = s.record(1.0, row, row, np.ones(3, bool))
        want.append(not start.any() and not s.blocked_for.any())
    assert got.tolist() == want == [True, False, True]


def _drive(filt, ticks):
    """Two robots on one head-on line, nominal 0.3 m/s straight ahead, tick after tick; the
    closest distance at the filter's checkpoints (exact arcs) and the end state."""
    p = load_scenario("paper-experiment")
    ctrl = Controller(p.geometry, p.gains, p.graph)
    dt = 0.02
    x, y, th = np.array([-0.4, 0.4]), np.array([-1.0, -1.0]), np.array([0.0, math.pi])
    rule = filt.standstill_rule()
    brk = None if rule is None else Standstill(rule, 2, dt)
    on = np.ones(2, bool)
    closest = np.inf
    for i in range(ticks):
        v, w = np.array([0.3, 0.3]), np.zeros(2)
        if brk is not None:
            v, w = brk.nominal(i * dt, filt, ctrl, KHEPERA4, x, y, th, v, w, on)
        r = filter_commands(filt, ctrl, KHEPERA4, x, y, th, v, w, dt, on)
        assert not r.infeasible.any()
        if brk is not None:
            brk.record(i * dt, v, r.v, on)
        for tau in (0.005, 0.01, 0.015, 0.02):
            xa, ya, _ = arc_step(x, y, th, r.v, r.omega, tau)
            closest = min(closest, float(np.hypot(xa[0] - xa[1], ya[0] - ya[1])))
        x, y, th = arc_step(x, y, th, r.v, r.omega, dt)
    return closest, x, y, r.v, brk


def test_head_on_standstill_is_broken_and_the_floor_holds():
    """On an exact head-on line the steering rows have no turn-rate gradient: the filter alone
    stops both robots nose to nose for good.  With the breaker (escape after 1 s) they turn
    to the right, drive on, and are far apart after 12 s, never closer than the floor at any
    checkpoint."""
    off = SafetyFilter(standstill_after_s=None)
    closest, x, y, v, _ = _drive(off, 600)
    assert np.all(v < 0.01) and abs(x[0] - x[1]) < off.separation(KHEPERA4) + 0.01
    on = SafetyFilter()  # the default: escape after 1 s
    assert on.standstill_after_s == 1.0
    closest, x, y, v, brk = _drive(on, 600)
    sep = on.separation(KHEPERA4)
    assert closest >= sep - 1e-8
    assert brk.escapes >= 2  # both robots escaped
    assert float(np.hypot(x[0] - x[1], y[0] - y[1])) > sep + 0.3
    assert v.min() > 0.25  # driving again


@pytest.mark.parametrize("value", ["-1", "nan", "inf"])
def test_cli_refuses_a_bad_standstill_time_before_running(value):
    from typer.testing import CliRunner

    from mobius_formation.cli.core import app

    r = CliRunner().invoke(
        app, ["preflight", "paper-experiment", "--safety-filter", "--standstill-after", value]
    )
    assert r.exit_code == 2, r.output
    assert "--standstill-after must be a time >= 0 s (0: off)" in r.output
    assert "Traceback" not in r.output


def test_zero_turns_the_breaker_off():
    assert SafetyFilter(standstill_after_s=0).standstill_rule() is None
    assert SafetyFilter(standstill_after_s=None).standstill_rule() is None
