"""Arena geometry: inscribed circles against closed forms, clearances by a second formulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

shapely = pytest.importorskip("shapely", minversion="2.1")

from mobius_formation.config.arena import (  # noqa: E402
    Arena,
    ArenaError,
    arena_of,
    check_orbit_fits,
    segment_distance,
)
from mobius_formation.config.scenario import ScenarioError, scenario_from_dict, to_problem  # noqa: E402


def _rect(a, b, x0=0.0, y0=0.0, angle=0.0):
    pts = np.array([[0, 0], [a, 0], [a, b], [0, b]], float)
    c, s = math.cos(angle), math.sin(angle)
    rot = pts @ np.array([[c, s], [-s, c]])
    return rot + [x0, y0]


@settings(max_examples=30, deadline=None)
@given(
    a=st.floats(0.5, 20),
    b=st.floats(0.5, 20),
    x0=st.floats(-50, 50),
    y0=st.floats(-50, 50),
    ang=st.floats(0, 2 * math.pi),
)
def test_rectangle_inscribed_circle_closed_form(a, b, x0, y0, ang):
    arena = Arena(_rect(a, b, x0, y0, ang))
    c, r = arena.inscribed_circle()
    assert r == pytest.approx(min(a, b) / 2, rel=1e-6)
    # the centre is on the mid-line parallel to the long side: local coordinates
    cs, sn = math.cos(ang), math.sin(ang)
    dx, dy = c.real - x0, c.imag - y0
    u, v = dx * cs + dy * sn, -dx * sn + dy * cs
    short = min(a, b) / 2
    if a >= b:
        assert v == pytest.approx(b / 2, abs=1e-6 * a)
        assert short - 1e-6 * a <= u <= a - short + 1e-6 * a
    else:
        assert u == pytest.approx(a / 2, abs=1e-6 * b)


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(3, 12),
    rho=st.floats(0.3, 10),
    ang=st.floats(0, 2 * math.pi),
    cx=st.floats(-20, 20),
    cy=st.floats(-20, 20),
)
def test_regular_polygon_inradius(n, rho, ang, cx, cy):
    k = np.arange(n)
    pts = np.column_stack(
        [cx + rho * np.cos(ang + 2 * np.pi * k / n), cy + rho * np.sin(ang + 2 * np.pi * k / n)]
    )
    c, r = Arena(pts).inscribed_circle()
    assert r == pytest.approx(rho * math.cos(math.pi / n), rel=1e-6)
    assert abs(c - complex(cx, cy)) <= 1e-5 * rho


def test_keepout_square_closed_form():
    # 10 x 10 room, 2 x 2 pillar in the middle: the largest circle sits in a corner, tangent to
    # two walls (centre (t, t), radius t) and touching the pillar's corner (4, 4):
    # sqrt(2) (4 - t) = t.
    room = _rect(10, 10)
    pillar = _rect(2, 2, 4, 4)
    c, r = Arena(room, (pillar,)).inscribed_circle()
    t = 4 * math.sqrt(2) / (1 + math.sqrt(2))
    assert r == pytest.approx(t, rel=1e-6)
    assert min(c.real, 10 - c.real) == pytest.approx(t, rel=1e-5)


def test_fence_circle_shrinks_by_body_and_safety():
    arena = Arena(_rect(4, 3), robot_radius=0.07, safety_distance=0.05)
    c, R = arena.fence_circle()
    assert R == pytest.approx(1.5 - 0.12, abs=1e-9)
    # every point of C' keeps a body of radius 0.07 at least 0.05 m from the walls
    phi = np.linspace(0, 2 * np.pi, 2001)
    p = c + R * np.exp(1j * phi)
    assert arena.body_clearance(p.real, p.imag).min() >= 0.05 - 1e-9


@settings(max_examples=40, deadline=None)
@given(
    px=st.floats(-2, 6),
    py=st.floats(-2, 5),
)
def test_segment_distance_against_shapely_and_closed_form(px, py):
    ring = _rect(4, 3)
    d = float(segment_distance(np.array(complex(px, py)), [ring]))
    assert d == pytest.approx(
        shapely.Polygon(ring).exterior.distance(shapely.Point(px, py)), abs=1e-12
    )
    arena = Arena(ring)
    w = float(arena.wall_distance(px, py))
    if 0 < px < 4 and 0 < py < 3:
        assert w == pytest.approx(min(px, 4 - px, py, 3 - py), abs=1e-12)
    elif not (0 <= px <= 4 and 0 <= py <= 3):
        assert w < 0


def test_orbit_body_clearance_matches_sampled_orbit():
    arena = Arena(_rect(4, 3, 1, -2, 0.3), robot_radius=0.07, safety_distance=0.02)
    c, r = arena.best_orbit(orbit_radius=0.9)
    phi = np.linspace(0, 2 * np.pi, 20001)
    p = c + r * np.exp(1j * phi)
    sampled = arena.body_clearance(p.real, p.imag).min()
    assert arena.orbit_body_clearance(c, r) == pytest.approx(sampled, abs=1e-6)
    assert sampled == pytest.approx(1.5 - 0.9 - 0.07, abs=1e-6)


def test_best_orbit_largest_for_clearance():
    arena = Arena(_rect(4, 3), robot_radius=0.07, safety_distance=0.05)
    c, r = arena.best_orbit(clearance=0.3)
    assert r == pytest.approx(1.38 - 0.3, abs=1e-9)
    with pytest.raises(ArenaError, match="orbit.clearance"):
        arena.best_orbit(clearance=2.0)


def test_orbit_too_large_says_by_how_much():
    arena = Arena(_rect(4, 3), robot_radius=0.07, safety_distance=0.05)
    c, _ = arena.fence_circle()
    with pytest.raises(ArenaError) as ei:
        check_orbit_fits(arena, c, 1.5)
    assert ei.value.field == "geometry.orbit_radius"
    assert "0.12 m beyond C'" in str(ei.value)


def test_polygon_too_narrow_names_field():
    with pytest.raises(ArenaError, match=r"geometry.safety_distance.*short by 0.02 m"):
        Arena(_rect(4, 0.2), robot_radius=0.07, safety_distance=0.05).fence_circle()


@pytest.mark.parametrize(
    "poly, field",
    [
        ([[0, 0], [1, 0]], "geometry.fence_polygon"),
        ([[0, 0], [1, 1], [1, 0], [0, 1]], "geometry.fence_polygon"),  # bow-tie
        ([[0, 0], [1, float("nan")], [1, 1]], "geometry.fence_polygon"),
    ],
)
def test_bad_polygons(poly, field):
    with pytest.raises(ArenaError) as ei:
        Arena(np.array(poly, float)).fence_circle()
    assert ei.value.field == field


def _scenario(**geo):
    g = {"orbit_radius": 0.8, **geo}
    return {
        "name": "a",
        "geometry": g,
        "graph": {"kind": "ring"},
        "control": {
            "pattern": "balancing",
            "s_d": 0.06,
            "delta_S": 0.06,
            "kappa1": 0.004,
            "kappa2": 10.0,
            "K": 0.04,
        },
        "agents": {"random": {"count": 4, "seed": 3}},
    }


def test_scenario_polygon_derives_fence_circle():
    d = _scenario(fence_polygon=_rect(4, 3).tolist(), robot_radius=0.07, safety_distance=0.05)
    prob = to_problem(scenario_from_dict(d), source=d)
    g = prob.geometry
    assert g.fence_radius == pytest.approx(1.38, abs=1e-9)
    assert abs(g.orbit_center - g.fence_center) < 1e-12  # placed at the centre of C'
    assert arena_of(prob) is not None
    # the random initial states are inside C', hence bodies >= 5 cm from the walls
    bc = arena_of(prob).body_clearance(prob.initial.x, prob.initial.y)
    assert bc.min() > 0.05


def test_scenario_polygon_errors():
    d = _scenario(fence_polygon=_rect(4, 3).tolist(), robot_radius=0.07, orbit_radius=1.45)
    with pytest.raises(ScenarioError) as ei:
        to_problem(scenario_from_dict(d))
    assert ei.value.errors[0][0] == "geometry.orbit_radius"
    assert "0.02 m beyond" in ei.value.errors[0][1]
    d = _scenario(fence_polygon=_rect(4, 3).tolist(), fence_radius=1.0)
    with pytest.raises(ScenarioError, match="not both"):
        scenario_from_dict(d)
    d = _scenario(fence_center=[0, 0], fence_radius=2.0, robot_radius=0.07)
    with pytest.raises(ScenarioError, match="only apply with fence_polygon"):
        scenario_from_dict(d)
    d = _scenario(fence_polygon=_rect(4, 3).tolist(), fence_polgon=[])
    with pytest.raises(ScenarioError, match="fence_polgon: unknown key"):
        scenario_from_dict(d)
