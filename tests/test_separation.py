"""Robot-robot separation (issue 23 item 3): the closest pair over samples, the steady-state
spacing of a pattern, and where they show (simulate's diagnostics, summary.json, check,
preflight)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from typer.testing import CliRunner

from mobius_formation.analysis.separation import (
    closest_pair,
    min_pair_distance,
    separation_verdict,
    splay_positions,
    splay_spacing,
    steady_state_spacing,
)
from mobius_formation.cli.core import app
from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario
from mobius_formation.model.geometry import Geometry

runner = CliRunner()
coords = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)


def _brute(x, y):
    """Double loop over samples and pairs: (distance, i, j) of the first minimum."""
    T, n = x.shape
    out = []
    for s in range(T):
        best = (math.inf, -1, -1)
        for i in range(n):
            for j in range(i + 1, n):
                d = math.hypot(x[s, i] - x[s, j], y[s, i] - y[s, j])
                if d < best[0]:
                    best = (d, i, j)
        out.append(best)
    return out


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 6).flatmap(
        lambda T: st.integers(2, 7).flatmap(
            lambda n: st.tuples(
                arrays(float, (T, n), elements=coords), arrays(float, (T, n), elements=coords)
            )
        )
    )
)
def test_min_pair_distance_against_a_double_loop(xy):
    x, y = xy
    ref = _brute(x, y)
    got = min_pair_distance(x, y)
    np.testing.assert_allclose(got.distance_m, [r[0] for r in ref], rtol=1e-12, atol=1e-12)
    # the pair attains the minimum (ties may pick another pair of the same distance)
    T = x.shape[0]
    d_at = np.hypot(x[np.arange(T), got.i] - x[np.arange(T), got.j],
                    y[np.arange(T), got.i] - y[np.arange(T), got.j])  # fmt: skip
    np.testing.assert_allclose(d_at, got.distance_m, rtol=1e-12, atol=1e-12)
    assert (got.i < got.j).all()
    # complex input, and the overall minimum with its time and pair
    same = min_pair_distance(x + 1j * y)
    np.testing.assert_array_equal(same.distance_m, got.distance_m)
    t = np.arange(T) * 0.5
    cp = closest_pair(t, x, y)
    k = int(np.argmin([r[0] for r in ref]))
    assert cp.distance_m == pytest.approx(ref[k][0], rel=1e-12, abs=1e-12)
    assert cp.time == t[int(np.argmin(got.distance_m))]
    assert cp.gap_m(0.07) == pytest.approx(cp.distance_m - 0.14)


def test_one_agent_and_non_finite_positions():
    one = closest_pair(np.arange(3.0), np.zeros((3, 1)), np.zeros((3, 1)))
    assert one.distance_m == math.inf and one.time is None and one.pair is None
    x = np.array([[0.0, 1.0, np.nan], [np.nan, np.nan, 0.0]])
    got = min_pair_distance(x, np.zeros_like(x))
    assert got.distance_m[0] == 1.0 and (got.i[0], got.j[0]) == (0, 1)
    assert got.distance_m[1] == math.inf and got.i[1] == -1
    with pytest.raises(TypeError, match="complex"):
        min_pair_distance(np.zeros((2, 3)))


@pytest.mark.parametrize("n", [2, 3, 4, 5, 7])
def test_splay_spacing_concentric_is_the_chord(n):
    """Concentric circles: the map is the identity and evenly spaced phases sit on the orbit
    at angles 2 pi k / n, so neighbours are a chord 2 R sin(pi / n) apart."""
    R = 1.3
    geom = Geometry.from_circles(0.4 + 0.2j, R, 0.4 + 0.2j, 2.0, "small", "ccw")
    assert geom.concentric
    assert splay_spacing(geom, n) == pytest.approx(2 * R * math.sin(math.pi / n), rel=1e-12)


def test_splay_positions_lie_on_the_orbit_non_concentric():
    """The transformed-plane steady state mapped back lands on C (|p - c_d| = r_d), and the
    Möbius map bunches the agents: the spacing is below the concentric chord."""
    geom = load_scenario("paper-balancing").geometry
    assert not geom.concentric
    p = splay_positions(geom, 5, np.linspace(0, 2 * np.pi, 50))
    np.testing.assert_allclose(np.abs(p - geom.orbit_center), geom.orbit_radius, rtol=1e-12)
    assert 0 < splay_spacing(geom, 5) < 2 * geom.orbit_radius * math.sin(math.pi / 5)


def test_steady_state_spacing_by_pattern():
    geom = load_scenario("paper-sync").geometry
    sync = steady_state_spacing(geom, 5, "synchronization")
    assert sync.guaranteed_m == 0.0 and sync.collapses
    verdict, msg = separation_verdict(sync, KHEPERA4.radius_m)
    assert verdict == "collide" and "one point" in msg and "0.16 m" in msg
    three = steady_state_spacing(geom, 3, "balancing")
    assert three.guaranteed_m == three.splay_m == splay_spacing(geom, 3) > 0
    assert separation_verdict(three, KHEPERA4.radius_m)[0] == "ok"
    four = steady_state_spacing(geom, 4, "balancing")
    assert four.guaranteed_m == 0.0 and four.splay_m > 0.16
    assert separation_verdict(four, KHEPERA4.radius_m)[0] == "warn"
    assert separation_verdict(four, four.splay_m)[0] == "collide"  # bodies too big for splay
    assert steady_state_spacing(geom, 1, "synchronization").guaranteed_m == math.inf


@pytest.fixture(scope="module")
def sync_run():
    from mobius_formation import simulate

    p = load_scenario("paper-sync").replace(t_final=7.0, samples=351)
    return simulate(p, progress=False)


def test_paper_sync_diagnostics_show_contact(sync_run, tmp_path):
    """Synchronization drives the robots together: centres closer than 2 x 0.07 m from about
    t = 4.6 s, 0.013 m apart near t = 6 s (issue 23's figures, as loose checks)."""
    from mobius_formation.results import load_results, write_results
    from mobius_formation.results.read import _diagnostics_from_summary
    from mobius_formation.results.schema import validate_summary

    res = sync_run
    d = res.diagnostics
    assert d.min_pair_distance_m < 0.03
    assert 5.5 < d.min_pair_distance_time <= 7.0
    i, j = d.min_pair_distance_pair
    assert 0 <= i < j < 5
    # independent: the pair's distance at that sample, from the sample arrays
    k = int(np.argmin(np.abs(res.t - d.min_pair_distance_time)))
    assert math.hypot(res.x[k, i] - res.x[k, j], res.y[k, i] - res.y[k, j]) == pytest.approx(
        d.min_pair_distance_m
    )
    per = min_pair_distance(res.x, res.y).distance_m
    first = res.t[np.argmax(per < 2 * KHEPERA4.radius_m)]
    assert 4.0 < first < 5.0
    assert per[np.argmin(np.abs(res.t - 6.0))] < 0.03
    # summary.json and back
    write_results(res, tmp_path / "out")
    sm = json.loads((tmp_path / "out" / "summary.json").read_text())
    validate_summary(sm)
    assert sm["min_pair_distance_m"] == pytest.approx(d.min_pair_distance_m)
    assert sm["min_pair_distance_pair"] == [i, j]
    back = load_results(tmp_path / "out").diagnostics
    assert back.min_pair_distance_m == pytest.approx(d.min_pair_distance_m)
    assert back.min_pair_distance_time == pytest.approx(d.min_pair_distance_time)
    assert back.min_pair_distance_pair == [i, j]
    # a summary written before the fields existed still loads (and validates)
    old = {k: v for k, v in sm.items() if not k.startswith("min_pair_distance")}
    old["diagnostics"] = {
        k: v for k, v in sm["diagnostics"].items() if not k.startswith("min_pair_distance")
    }
    validate_summary(old)
    od = _diagnostics_from_summary(old)
    assert od.min_pair_distance_m == math.inf and od.min_pair_distance_pair is None
    # one agent: null in JSON, +inf back
    one = dict(sm, min_pair_distance_m=None, min_pair_distance_time=None)
    one["diagnostics"] = dict(sm["diagnostics"], min_pair_distance_m=None)
    one["diagnostics"]["min_pair_distance_pair"] = None
    one["diagnostics"]["min_pair_distance_time"] = None
    validate_summary(one)
    assert _diagnostics_from_summary(one).min_pair_distance_m == math.inf


def test_batch_row_has_the_separation(sync_run):
    from mobius_formation.sim.batch import simulate_batch

    out = simulate_batch([sync_run.problem])
    row = out.summaries[0]
    d = sync_run.diagnostics
    assert row["min_pair_distance_m"] == pytest.approx(d.min_pair_distance_m, rel=1e-6)
    assert row["min_pair_distance_pair"] == d.min_pair_distance_pair


def test_check_refuses_synchronization_with_bodies(tmp_path):
    r = runner.invoke(app, ["check", "paper-sync", "--robot", "khepera4"])
    assert r.exit_code == 1, r.output
    assert "all robots converge to one point" in r.output and "will collide" in r.output
    assert "0.16 m" in r.output
    r = runner.invoke(app, ["check", "paper-sync", "--robot", "khepera4", "--json"])
    assert r.exit_code == 1
    d = json.loads(r.output)
    assert d["ok"] is False and d["separation"]["verdict"] == "collide"
    # without a robot: the spacing as information, exit 0
    r = runner.invoke(app, ["check", "paper-sync"])
    assert r.exit_code == 0 and "steady-state spacing 0 m" in r.output
    r = runner.invoke(app, ["check", "paper-balancing"])
    assert r.exit_code == 0 and "evenly spaced phases would be" in r.output
    # balancing with 5 robots on the built-in profile: a warning, not a refusal
    r = runner.invoke(app, ["check", "paper-balancing", "--robot", "khepera4"])
    assert r.exit_code == 0 and "warning: balancing with 5 robots" in r.output
    # a profile without a radius: invalid input naming the field
    prof = tmp_path / "noradius.toml"
    prof.write_text("wheel_base_m = 0.1\nv_max = 1.0\nomega_max = 1.0\nwheel_speed_max = 1.0\n")
    r = runner.invoke(app, ["check", "paper-balancing", "--robot", str(prof)])
    assert r.exit_code == 2 and "radius_m" in r.output


def test_preflight_paper_sync_is_no_go_for_collision():
    from mobius_formation.robot.preflight import format_report, preflight

    p = load_scenario("paper-sync")
    rep = preflight(p, KHEPERA4, 50.0, duration=6.5, names=[f"k{i}" for i in range(5)])
    text = format_report(p, rep)
    assert not rep.ok and "NO-GO" in text
    sep = [it for it in rep.items if it.name.startswith("robot separation")]
    assert len(sep) == 1 and not sep[0].ok, text
    assert "COLLIDE" in sep[0].detail and sep[0].margin < 0
    s = rep.summary
    assert 4.0 < s["first_contact_time"] < 5.0
    assert all(r.startswith("k") for r in s["first_contact_robots"])
    assert f"{s['first_contact_robots'][0]} and {s['first_contact_robots'][1]}" in sep[0].detail
    assert s["min_pair_distance_m"] < 2 * KHEPERA4.radius_m
    # the other items are what they were: separation is the only failure
    assert [it.name for it in rep.items if not it.ok and not it.advisory] == [sep[0].name]


def test_pair_distance_panel(sync_run):
    """The safety figure's separation panel: the per-sample minimum (the data of
    ``plotting.derived.pair_distance``), the closest approach marked, the contact line."""
    import matplotlib

    matplotlib.use("Agg")
    from mobius_formation.plotting import fig_safety, pair_distance, plot_pair_distance

    res = sync_run
    d = pair_distance(res)
    np.testing.assert_allclose(d, min_pair_distance(res.x, res.y).distance_m)
    fig = fig_safety(res, radius=KHEPERA4.radius_m)
    (ax,) = [a for a in fig.axes if a.get_gid() == "pair_distance"]
    (contact,) = [c for c in ax.get_children() if c.get_gid() == "contact"]
    assert contact.get_ydata()[0] == pytest.approx(0.14)
    (mk,) = [c for c in ax.get_children() if c.get_gid() == "min_pair"]
    assert mk.get_ydata()[0] == pytest.approx(res.diagnostics.min_pair_distance_m)
    assert plot_pair_distance(res).get_gid() == "pair_distance"


def test_offset_spacing_of_even_offsets_is_the_splay_spacing():
    """Offset synchronization with even offsets is the splay formation: the full-turn minimum
    equals the one-period minimum of ``splay_spacing`` (a rotation by 2 pi/N relabels), and in
    the concentric case both are 2 r_d sin(pi/N)."""
    import numpy as np

    from mobius_formation import load_scenario
    from mobius_formation.analysis.separation import offset_spacing, splay_spacing
    from mobius_formation.model.geometry import Geometry

    geom = load_scenario("offset-sync").geometry
    even = 2 * np.pi * np.arange(5) / 5
    assert offset_spacing(geom, even, samples=3600) == pytest.approx(
        splay_spacing(geom, 5, samples=720), rel=1e-3
    )
    conc = Geometry.from_circles((0.0, 0.0), 1.0, (0.0, 0.0), 1.5, "small", "ccw")
    assert offset_spacing(conc, even) == pytest.approx(2 * np.sin(np.pi / 5), rel=1e-9)
    # two equal offsets put two robots at one point
    assert offset_spacing(geom, np.array([0.0, 0.0, 1.0, 2.0, 3.0])) == pytest.approx(0, abs=1e-12)


def test_check_accepts_offset_sync_for_khepera(tmp_path):
    from typer.testing import CliRunner

    from mobius_formation.cli.core import app

    out = CliRunner().invoke(app, ["check", "offset-sync", "--robot", "khepera4"])
    assert out.exit_code == 0, out.output
    assert "offset synchronization" in out.output and "REFUSED" not in out.output
