"""The live rules of the control loop without middleware: the ``--min-separation`` stop, robots
leaving and rejoining the graph (``--leave-after``, ``--rejoin``), the kill schedule of
``fleet-sim`` and the pre-flight of a schedule, and the bad input of their CLI options.

The loop is fed by hand (poses and receive times per tick), so every tick is exact.
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from mobius_formation.cli.core import app
from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario
from mobius_formation.model import graphs
from mobius_formation.model.control import Controller
from mobius_formation.model.topology import TopologySchedule
from mobius_formation.robot.fleet import FleetModel, KillSchedule
from mobius_formation.robot.loop import ControlLoop, MembershipRule, SafetyConfig
from mobius_formation.robot.preflight import preflight

RATE = 50.0
DT = 1.0 / RATE
NAMES = ["k1", "k2", "k3", "k4"]


def _pose(problem):
    i = problem.initial
    return np.array(i.x, float), np.array(i.y, float), np.array(i.theta, float)


class _Feed:
    """Feeds a loop fixed poses tick by tick; robots in ``hide`` send none (their receive
    time stays at their last pose).  ``v_before[i]``: the speed state tick ``i`` started with
    (what the controller saw)."""

    def __init__(self, loop, x, y, yaw):
        self.loop, self.x, self.y, self.yaw = loop, x, y, yaw
        self.t_rx = np.full(len(x), np.nan)
        self.i = 0
        self.v_before: dict[int, np.ndarray] = {}

    def ticks(self, n_ticks, hide=(), x=None):
        outs = []
        for _ in range(n_ticks):
            t = self.i * DT
            for k in range(len(self.x)):
                if k not in hide:
                    self.t_rx[k] = t
            self.v_before[self.i] = self.loop.v_state.copy()
            xs = self.x if x is None else x
            outs.append(self.loop.step(t, xs, self.y, self.yaw, self.t_rx.copy()))
            self.i += 1
        return outs


def _ticks(loop, n_ticks, x, y, yaw, hide=()):
    feed = loop.__dict__.setdefault("_test_feed", _Feed(loop, x, y, yaw))
    return feed.ticks(n_ticks, hide)


def _kinds(loop, *kinds):
    return [(round(e.t * RATE), e.kind, e.robot) for e in loop.events if e.kind in kinds]


# ---------------------------------------------------------------- min separation
def _measure(min_sep):
    """Only the separation rule (robots moved by hand leave the barrier domain)."""
    return SafetyConfig(1e9, -1e9, 1e9, -1e9, min_separation_m=min_sep)


def test_min_separation_stop_names_the_pair_and_distance():
    """Slide k3 towards k2 by hand: the first tick at which their centres are closer than M
    stops all robots (latched), naming the pair and the distance hypot(dx, dy)."""
    p = load_scenario("paper-experiment")
    x, y, yaw = _pose(p)
    d0 = np.hypot(x[2] - x[1], y[2] - y[1])
    M = 0.3
    loop = ControlLoop(p, NAMES, KHEPERA4, RATE, _measure(M))
    steps = np.linspace(0.0, 1.0, 11)
    first = None
    for i, f in enumerate(steps):
        xs, ys = x.copy(), y.copy()
        xs[2] = x[2] + f * 0.9 * (x[1] - x[2])
        ys[2] = y[2] + f * 0.9 * (y[1] - y[2])
        out = loop.step(i * DT, xs, ys, yaw, np.full(4, i * DT))
        d = np.hypot(xs[2] - xs[1], ys[2] - ys[1])
        others = [np.hypot(xs[a] - xs[b], ys[a] - ys[b]) for a in range(4) for b in range(a + 1, 4)
                  if (a, b) != (1, 2)]  # fmt: skip
        if first is None:
            assert min(others) >= M  # only the pair k2-k3 comes closer than M
        if first is None and d < M:
            first, d_first = i, d
        if first is None:
            assert loop.stop_all is None
        else:
            assert np.all(out.v == 0) and np.all(out.omega == 0)
    # (1 - 0.9 f) d0 < M first at f = 0.5 (d0 = 0.515 m)
    assert first == 5 and (1 - 0.9 * 0.4) * d0 > M
    ev = loop.stop_all
    assert round(ev.t * RATE) == first and ev.kind == "stop_all"
    assert ev.data["pair"] == ["k2", "k3"]
    assert ev.data["distance_m"] == pytest.approx(d_first, abs=1e-12) and d_first < M < d0
    assert "robots k2 and k3" in ev.message and f"{d_first:.4g} m" in ev.message


def test_min_separation_zero_is_off_and_negative_refused():
    p = load_scenario("paper-experiment")
    x, y, yaw = _pose(p)
    loop = ControlLoop(p, NAMES, KHEPERA4, RATE, _measure(0.0))
    x2 = x.copy()
    x2[1] = x[0]
    y2 = y.copy()
    y2[1] = y[0]  # two robots at one point: not judged with 0
    loop.step(0.0, x2, y2, yaw, np.zeros(4))
    assert loop.stop_all is None
    with pytest.raises(ValueError, match="min_separation_m"):
        SafetyConfig(min_separation_m=-0.1)


# ---------------------------------------------------------------- leave / rejoin
def _orbit_order(p, x, y, agents):
    """Agents sorted by their angle about the orbit centre in the sense of motion (by hand)."""
    g = p.geometry
    ang = np.angle(x + 1j * y - g.orbit_center)
    sign = 1.0 if g.direction == "ccw" else -1.0
    return sorted(agents, key=lambda a: sign * ang[a])


def test_leave_rebuilds_the_ring_over_the_survivors_and_rejoin_restores_it():
    """k2 sends no pose from tick 10 on: stopped at the watchdog, removed once its last pose
    is 0.5 s old (tick 9 + 25 = 34); the three others are then driven by the paper's law on a
    ring over them in orbit order (relabel = "orbit"), k2 gets zeros; its poses back at tick
    60: it rejoins at that tick and all four are driven by the law on the 4-ring again."""
    p = load_scenario("paper-experiment")
    p = p.replace(schedule=TopologySchedule((), "refuse", "orbit"))
    x, y, yaw = _pose(p)
    loop = ControlLoop(p, NAMES, KHEPERA4, RATE, membership=MembershipRule(0.5, rejoin=True))
    _ticks(loop, 10, x, y, yaw)
    outs = _ticks(loop, 50, x, y, yaw, hide={1})
    assert _kinds(loop, "pose_stale", "robot_left") == [
        (20, "pose_stale", "k2"),  # 0.22 s > 0.2 s (tick 19 is 0.2 s: not older)
        (34, "robot_left", "k2"),
    ]
    out = outs[-1]  # tick 59: k2 out of the graph
    order = _orbit_order(p, x, y, [0, 2, 3])
    ev = next(e for e in loop.events if e.kind == "robot_left")
    assert ev.data["robots"] == [NAMES[a] for a in order] and ev.data["graph"] == "ring"
    ctrl3 = Controller(p.geometry, p.gains, graphs.ring(3))
    idx = np.array(order)
    v59 = loop._test_feed.v_before[59]
    u3, w3 = ctrl3(x[idx], y[idx], v59[idx], yaw[idx])
    assert np.allclose(out.omega_raw[idx], w3, rtol=1e-12, atol=1e-12)
    assert np.isnan(out.u[1]) and out.v[1] == 0 and out.omega[1] == 0 and out.stopped[1]
    assert np.all(out.v[idx] > 0)
    # the old 4-ring law differs for the survivors (the removal changed the coupling)
    _, w4 = Controller(p.geometry, p.gains, p.graph)(x, y, v59, yaw)
    assert not np.allclose(w4[idx], w3)
    outs = _ticks(loop, 5, x, y, yaw)
    assert _kinds(loop, "pose_resumed", "robot_rejoined") == [
        (60, "pose_resumed", "k2"),
        (60, "robot_rejoined", "k2"),
    ]
    ev = next(e for e in loop.events if e.kind == "robot_rejoined")
    order4 = [NAMES.index(nm) for nm in ev.data["robots"]]
    assert sorted(order4) == [0, 1, 2, 3]
    out = outs[-1]
    v64 = loop._test_feed.v_before[64]
    _, w = Controller(p.geometry, p.gains, graphs.ring(4))(
        x[order4], y[order4], v64[order4], yaw[order4]
    )
    assert np.allclose(out.omega_raw[order4], w, rtol=1e-12, atol=1e-12)
    assert np.all(out.v > 0)


def test_rejoin_refused_outside_the_feasible_set_reported_once():
    """k2 comes back outside the geofence: the feasibility check refuses it (naming it),
    one event however many ticks, zeros to it, the others go on."""
    p = load_scenario("paper-experiment")
    x, y, yaw = _pose(p)
    loop = ControlLoop(p, NAMES, KHEPERA4, RATE, membership=MembershipRule(0.3, rejoin=True))
    _ticks(loop, 5, x, y, yaw)
    _ticks(loop, 30, x, y, yaw, hide={1})
    assert _kinds(loop, "robot_left") == [(19, "robot_left", "k2")]  # 4 + 0.3 s
    far = x.copy()
    far[1] = p.geometry.orbit_center.real + 50.0  # far outside any fence
    outs = loop._test_feed.ticks(10, x=far)
    ref = [e for e in loop.events if e.kind == "rejoin_refused"]
    assert len(ref) == 1 and ref[0].robot == "k2" and "robot k2" in ref[0].message
    assert all(o.v[1] == 0 and o.omega[1] == 0 for o in outs)
    assert all(np.all(o.v[[0, 2, 3]] > 0) for o in outs)
    assert not loop.present[1] and loop.stop_all is None


def _star_sync():
    """paper-sync (synchronization) with an explicit star graph 0-{1,2,3,4} plus edge 1-2."""
    p = load_scenario("paper-sync")
    g = graphs.from_edges(5, [(0, 1), (0, 2), (0, 3), (0, 4), (1, 2)])
    return p.replace(graph=g, schedule=None)


@pytest.mark.parametrize("rule", ["refuse", "components"])
def test_a_removal_that_disconnects_follows_on_disconnect(rule):
    p = _star_sync()
    p = p.replace(schedule=TopologySchedule((), rule, "min_jump"))
    names = [f"r{k}" for k in range(5)]
    x, y, yaw = _pose(p)
    loop = ControlLoop(p, names, KHEPERA4, RATE, membership=MembershipRule(0.2))
    _ticks(loop, 2, x, y, yaw)
    outs = _ticks(loop, 15, x, y, yaw, hide={0})
    comps = [[1, 2], [3], [4]]
    if rule == "refuse":
        ev = loop.stop_all
        assert ev is not None and ev.kind == "stop_all" and ev.robot == "r0"
        assert round(ev.t * RATE) == 11  # last pose at tick 1, 0.2 s old at tick 11
        assert str(comps) in ev.message and "on_disconnect" in ev.message
        assert np.all(outs[-1].v == 0)
    else:
        assert loop.stop_all is None
        ev = next(e for e in loop.events if e.kind == "robot_left")
        assert sorted(sorted(c) for c in ev.data["components"]) == [
            [names[a] for a in c] for c in comps
        ]
        out = outs[-1]
        vb = loop._test_feed.v_before[16]
        assert np.all(np.isfinite(out.u[1:])) and np.all(out.v[1:] > 0) and out.v[0] == 0
        # each component on its own: r3 and r4 alone have no phase coupling, r1-r2 a pair
        _, w_pair = Controller(p.geometry, p.gains, graphs.from_edges(2, [(0, 1)]))(
            x[[1, 2]], y[[1, 2]], vb[[1, 2]], yaw[[1, 2]]
        )
        assert np.allclose(np.sort(out.omega_raw[[1, 2]]), np.sort(w_pair), atol=1e-12)
        _, w_one = Controller(p.geometry, p.gains, graphs.from_edges(1, []))(
            x[[3]], y[[3]], vb[[3]], yaw[[3]]
        )
        assert np.allclose(out.omega_raw[3], w_one, atol=1e-12)


def test_rejoin_into_a_disconnected_graph_under_components():
    """Under on_disconnect = "components" a robot may rejoin while the graph stays split: r0
    (the star's hub) leaves (components {r1, r2}, {r3}, {r4}), r4 leaves, r4 returns while r0
    is still away.  The segment's graph rules are the schedule's, not the start check's
    connectivity: r4 is added back, nobody is stopped."""
    p = _star_sync().replace(schedule=TopologySchedule((), "components", "min_jump"))
    names = [f"r{k}" for k in range(5)]
    x, y, yaw = _pose(p)
    loop = ControlLoop(p, names, KHEPERA4, RATE, membership=MembershipRule(0.2, rejoin=True))
    _ticks(loop, 2, x, y, yaw)
    _ticks(loop, 15, x, y, yaw, hide={0})
    _ticks(loop, 15, x, y, yaw, hide={0, 4})
    _ticks(loop, 5, x, y, yaw, hide={0})
    assert _kinds(loop, "robot_left", "robot_rejoined", "rejoin_refused") == [
        (11, "robot_left", "r0"),
        (26, "robot_left", "r4"),  # last pose at tick 16, 0.2 s old at tick 26
        (32, "robot_rejoined", "r4"),  # its first fresh pose again
    ]
    assert loop.stop_all is None
    assert loop.present.tolist() == [False, True, True, True, True]


def test_rejoin_refused_below_the_loops_own_thresholds():
    """A returning robot inside the barrier's domain but with a barrier margin below the
    safety layer's threshold is refused (as the start check refuses such a start), not
    admitted and then stopped with all the others at the next tick."""
    p = load_scenario("paper-experiment")
    x, y, yaw = _pose(p)
    safety = SafetyConfig(min_barrier_margin=0.1)
    loop = ControlLoop(
        p, NAMES, KHEPERA4, RATE, safety=safety, membership=MembershipRule(0.3, rejoin=True)
    )
    _ticks(loop, 5, x, y, yaw)
    _ticks(loop, 30, x, y, yaw, hide={1})
    back = x.copy()
    back[1] += 0.29  # towards the fence: 0 < D/delta_T^2 < 0.1 at k2's held speed state
    d_ratio = loop.ctrl.margins(back, y, loop.v_state, yaw)["D_ratio"]
    assert 0 < d_ratio[1] < 0.1 and np.all(d_ratio[[0, 2, 3]] > 0.1)  # the set-up
    loop._test_feed.ticks(5, x=back)
    ref = [e for e in loop.events if e.kind == "rejoin_refused"]
    assert len(ref) == 1 and "barrier margin" in ref[0].message and "threshold" in ref[0].message
    assert not loop.present[1] and loop.stop_all is None


def test_fewer_than_two_robots_left_stops_all():
    p = load_scenario("paper-experiment")
    x, y, yaw = _pose(p)
    loop = ControlLoop(p, NAMES, KHEPERA4, RATE, membership=MembershipRule(0.1))
    _ticks(loop, 2, x, y, yaw)
    _ticks(loop, 10, x, y, yaw, hide={0, 1, 2})
    left = _kinds(loop, "robot_left")
    assert left == [(6, "robot_left", "k1"), (6, "robot_left", "k2")]
    assert loop.stop_all is not None and loop.stop_all.robot == "k3"
    assert "at least 2 must remain" in loop.stop_all.message


def test_membership_rule_and_offsets_refused():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="--leave-after"):
            MembershipRule(bad)
    p = load_scenario("paper-experiment")
    off = p.replace(phase_offsets=np.zeros(4), pattern="synchronization")
    with pytest.raises(ValueError, match="phase offsets"):
        ControlLoop(off, NAMES, KHEPERA4, RATE, membership=MembershipRule(1.0))


# ---------------------------------------------------------------- kills and pre-flight
def test_kill_schedule_windows_and_bad_input():
    ks = KillSchedule.parse(["k2@3", "k2@9", "k4@1"], ["k2@5"], NAMES)
    assert sorted(ks.windows) == [("k2", 3.0, 5.0), ("k2", 9.0, np.inf), ("k4", 1.0, np.inf)]
    assert list(ks.killed(NAMES, 2.99)) == [False, False, False, True]
    assert list(ks.killed(NAMES, 3.0)) == [False, True, False, True]
    assert list(ks.killed(NAMES, 5.0 - 1e-12)) == [False, False, False, True]  # rounding
    assert not ks.killed(NAMES, None).any()
    for kills, revives, match in (
        (["k9@3"], [], "--kill 'k9@3': robot 'k9' is not one of"),
        (["k2"], [], "--kill 'k2': expected ROBOT@T"),
        (["k2@0"], [], "--kill 'k2@0': the time must be a number > 0"),
        (["k2@x"], [], "--kill 'k2@x': the time must be"),
        ([], ["k2@5"], "--revive 'k2@5': robot 'k2' is not killed before"),
        (["k2@5"], ["k2@4"], "--revive 'k2@4': robot 'k2' is not killed before"),
        (["k2@5"], ["k2@5"], "--revive 'k2@5': must come after its --kill 'k2@5'"),
        (["k2@1", "k2@2"], [], "--kill 'k2@2': robot 'k2' is already killed"),
    ):
        with pytest.raises(ValueError, match=match.replace("(", r"\(").replace("[", r"\[")):
            KillSchedule.parse(kills, revives, NAMES)


def test_frozen_robot_does_not_move():
    f = FleetModel([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], KHEPERA4)
    f.command(0, 0.1, 0.0)
    f.command(1, 0.1, 0.0)
    f.frozen[1] = True
    for _ in range(10):
        f.advance(0.01)
    assert f.x[0] == pytest.approx(0.01) and f.x[1] == 1.0


def test_preflight_simulates_the_kill_schedule_at_the_ticks_derived_by_hand():
    """k3 dies at 1 s (last pose at 0.98 s) and comes back at 2.5 s; with --leave-after 0.5:
    stale at 1.20 s (older than 0.2 s), removed at 1.48 s, back at 2.50 s; k3 does not move
    while dead."""
    p = load_scenario("paper-experiment")
    rep = preflight(p, KHEPERA4, RATE, 3.0, None, NAMES, membership=MembershipRule(0.5, True),
                    kills=KillSchedule.parse(["k3@1"], ["k3@2.5"], NAMES))  # fmt: skip
    ev = [(round(e.t * RATE), e.kind, e.robot) for e in rep.recorder.events
          if not e.kind.startswith("safety")]  # fmt: skip
    assert ev == [
        (60, "pose_stale", "k3"),
        (74, "robot_left", "k3"),
        (125, "pose_resumed", "k3"),
        (125, "robot_rejoined", "k3"),
    ]
    assert [e["kind"] for e in rep.summary["membership_events"]] == ["robot_left", "robot_rejoined"]
    a = rep.recorder.tick_arrays()
    dead = (a["t"] > 1.0 + 1e-9) & (a["t"] < 2.5 - 1e-9)
    assert np.ptp(a["x"][dead, 2]) == 0.0 and np.ptp(a["x"][dead, 0]) > 0.01
    # without kills, the same run has no such event and no stale pose
    rep0 = preflight(p, KHEPERA4, RATE, 1.0, None, NAMES, membership=MembershipRule(0.5, True))
    assert not [e for e in rep0.recorder.events if not e.kind.startswith("safety")]


# ---------------------------------------------------------------- CLI bad input
@pytest.mark.parametrize(
    "args, match",
    [
        (
            ["robots", "paper-experiment", "--leave-after", "0"],
            "--leave-after): must be a number > 0",
        ),
        (["robots", "paper-experiment", "--rejoin"], "--rejoin needs --leave-after"),
        (["robots", "paper-experiment", "--min-separation", "-1"], "--min-separation must be"),
        (["preflight", "paper-experiment", "--leave-after", "-2"], "--leave-after"),
        (["preflight", "paper-experiment", "--kill", "k7@2"], "--kill 'k7@2': robot 'k7'"),
        (["fleet-sim", "paper-experiment", "--revive", "k2@2"], "--revive 'k2@2'"),
        (["fleet-sim", "paper-experiment", "--kill", "k2@3", "--revive", "k2@1"], "--revive"),
        (
            ["fleet-sim", "paper-experiment", "--faults", "khepera-mocap-lab", "--latency", "0.1"],
            "--faults replaces --latency",
        ),
        (["fleet-sim", "paper-experiment", "--faults", "nope"], "--faults: unknown fault profile"),
        (
            ["fleet-sim", "paper-experiment", "--faults", "khepera-mocap-lab", "--fault-rate", "0"],
            "--fault-rate must be a rate > 0 Hz",
        ),
    ],
)
def test_cli_bad_input_names_the_option(args, match):
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    assert match in r.output


def test_cli_min_separation_refused_without_a_radius(tmp_path):
    prof = tmp_path / "bot.toml"
    prof.write_text(
        'name = "bot"\nv_max = 0.5\nomega_max = 3.0\nwheel_base_m = 0.1\nwheel_speed_max = 0.6\n'
    )
    r = CliRunner().invoke(app, ["robots", "paper-experiment", "--robot", str(prof)])
    assert r.exit_code == 2, r.output
    assert "--min-separation: robot profile 'bot' has no radius_m" in r.output


def test_preflight_reports_a_removal_the_graph_cannot_take():
    """The centre of a star dies: under on_disconnect = "refuse" the simulated loop stops all
    robots there, a FAIL of "no safety stop expected" naming it (not a barrier crossing)."""
    p = _star_sync()
    names = [f"r{k}" for k in range(5)]
    rep = preflight(p, KHEPERA4, RATE, 2.0, None, names, membership=MembershipRule(0.3),
                    kills=KillSchedule.parse(["r0@0.5"], [], names))  # fmt: skip
    item = next(it for it in rep.items if it.name == "no safety stop expected")
    assert not item.ok and "robot r0 leaves the graph" in item.detail
    assert rep.crossed_at is None and rep.safety_stop_at == pytest.approx(0.78)  # 0.48 + 0.3
    info = next(it for it in rep.items if it.name.startswith("robots leaving"))
    assert info.advisory and "no change" in info.detail  # stopped: nobody left


def test_a_removed_robot_is_a_static_obstacle_for_the_safety_filter(monkeypatch):
    """After k2 leaves, the filter is given k2 as not running (an obstacle), at its last pose
    (predicted with zero commands: it does not move), and the others as running."""
    import mobius_formation.robot.loop as loop_mod
    from mobius_formation.sim.safety_filter import SafetyFilter

    seen = []
    real = loop_mod.filter_commands

    def spy(f, ctrl, profile, xp, yp, thp, v, w, dt, run):
        seen.append((xp.copy(), yp.copy(), run.copy()))
        return real(f, ctrl, profile, xp, yp, thp, v, w, dt, run)

    monkeypatch.setattr(loop_mod, "filter_commands", spy)
    p = load_scenario("paper-experiment")
    x, y, yaw = _pose(p)
    loop = ControlLoop(p, NAMES, KHEPERA4, RATE, safety_filter=SafetyFilter(),
                       membership=MembershipRule(0.2))  # fmt: skip
    _ticks(loop, 3, x, y, yaw)
    _ticks(loop, 20, x, y, yaw, hide={1})
    assert _kinds(loop, "robot_left") == [(12, "robot_left", "k2")]  # last pose at tick 2
    xp, yp, run = seen[-1]
    assert list(run) == [True, False, True, True]
    assert xp[1] == pytest.approx(x[1], abs=1e-12) and yp[1] == pytest.approx(y[1], abs=1e-12)


def test_preflight_predicts_the_min_separation_stop():
    """The pre-flight's "no safety stop expected" applies the live rule --min-separation to
    the measured centres: with 0.5 m it FAILs at the first tick whose recorded poses put two
    robots closer than 0.5 m (found here by a brute-force pass over the recorder's ticks)."""
    p = load_scenario("paper-experiment")
    rep = preflight(p, KHEPERA4, RATE, 14.0, SafetyConfig(min_separation_m=0.5), NAMES)
    item = next(it for it in rep.items if it.name == "no safety stop expected")
    assert not item.ok and "minimum separation 0.5 m" in item.detail
    a = rep.recorder.tick_arrays()  # without faults the measured poses are the true ones
    d = np.hypot(a["x"][:, :, None] - a["x"][:, None, :], a["y"][:, :, None] - a["y"][:, None, :])
    d[:, np.arange(4), np.arange(4)] = np.inf
    close = np.flatnonzero(d.min(axis=(1, 2)) < 0.5)
    first = float(a["t"][close[0]]) if close.size else None
    assert first is not None and rep.safety_stop_at == pytest.approx(first, abs=1e-9)


def test_splay_survivors_use_the_harmonics_of_the_robots_present():
    """Live splay balancing (splay-balancing: 4 robots, complete graph, M = 2): when k1
    leaves, the three survivors run the splay law of 3 robots, M = floor(3/2) = 1, on the
    complete graph of 3 -- the turn rates equal an independent Controller built that way."""
    import dataclasses

    p = load_scenario("splay-balancing")
    x, y, yaw = _pose(p)
    loop = ControlLoop(p, NAMES, KHEPERA4, RATE, membership=MembershipRule(0.2))
    _ticks(loop, 2, x, y, yaw)
    outs = _ticks(loop, 15, x, y, yaw, hide={0})
    assert _kinds(loop, "robot_left") == [(11, "robot_left", "k1")]
    vb = loop._test_feed.v_before[16]
    g3 = dataclasses.replace(p.gains, harmonics=1)
    order = list(loop.topo.agents)  # the survivors in the re-formed labelling
    _, w = Controller(p.geometry, g3, graphs.complete(3))(x[order], y[order], vb[order], yaw[order])
    np.testing.assert_allclose(outs[-1].omega_raw[order], w, atol=1e-12)
