import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mobius_formation.model.geometry import Geometry, GeometryError, delta_transformed, mobius_roots


def paper() -> Geometry:
    return Geometry.from_circles((0, 0), 1.0, (0.5, 0), math.sqrt(2.5))


def test_example_1_closed_form():
    g = paper()
    assert g.lam == pytest.approx(0.5, abs=1e-15)
    assert g.mu == pytest.approx(math.sqrt(2.5), abs=1e-15)
    assert g.alpha_small == pytest.approx(0.5, abs=1e-14)
    assert g.alpha_large == pytest.approx(2.0, abs=1e-14)
    assert g.image_orbit_radius == pytest.approx(0.5, abs=1e-14)
    assert g.image_fence_radius == pytest.approx(math.sqrt(2 / 5), abs=1e-14)
    assert g.delta_T == pytest.approx(math.sqrt(2 / 5) - 0.5, abs=1e-14)
    assert round(g.delta_T, 4) == 0.1325  # printed in Section VII
    assert g.sigma == pytest.approx(0.5)
    # f_s(z) = (2z + 1)/(2z + 4) (Example 1)
    z = np.array([0.3 + 0.2j, -0.7j, 1.1])
    assert np.allclose(g.f(z), (2 * z + 1) / (2 * z + 4), rtol=1e-14)
    gl = Geometry.from_circles((0, 0), 1.0, (0.5, 0), math.sqrt(2.5), root="large")
    assert np.allclose(gl.f(z), (2 * z + 4) / (2 * z + 1), rtol=1e-14)
    assert gl.image_orbit_radius == pytest.approx(2.0)
    assert gl.image_fence_radius == pytest.approx(math.sqrt(5 / 2))
    assert gl.sigma == pytest.approx(-2.0)  # large root reverses the sense


def disjoint_circles():
    """(lam, mu) for a geofence, a keep-out disc inside, or one beside the orbit."""
    lam = st.floats(0.01, 3.0)
    return st.one_of(
        st.tuples(lam, st.floats(0.02, 3.0)).map(lambda t: (t[0], 1 + t[0] + t[1])),
        st.tuples(st.floats(0.01, 0.9), st.floats(0.05, 0.95)).map(
            lambda t: (t[0], (1 - t[0]) * t[1])
        ),
        st.tuples(st.floats(1.2, 4.0), st.floats(0.05, 0.95)).map(
            lambda t: (t[0], (t[0] - 1) * t[1])
        ),
    )


@given(disjoint_circles())
def test_roots_product_is_one_and_both_solve(lm):
    lam, mu = lm
    a_s, a_l = mobius_roots(lam, mu)
    assume(abs(abs(a_s) - 1) > 1e-6)
    assert a_s * a_l == pytest.approx(1.0, rel=1e-10)  # Corollary 1(a)
    assert abs(a_s) < 1 < abs(a_l)
    for a in (a_s, a_l):
        assert abs(lam * a * a + (lam * lam - mu * mu + 1) * a + lam) <= 1e-9 * max(1, a * a)


@settings(max_examples=60)
@given(
    disjoint_circles(),
    st.sampled_from(["small", "large"]),
    st.floats(-math.pi, math.pi),
    st.floats(0.2, 5.0),
    st.floats(-5, 5),
    st.floats(-5, 5),
)
def test_circles_map_to_concentric_circles(lm, root, phi, rd, cx, cy):
    lam, mu = lm
    a_s, _ = mobius_roots(lam, mu)
    assume(abs(abs(a_s) - 1) > 1e-3 and abs(a_s) > 1e-3)
    cd = complex(cx, cy)
    cb = cd + rd * lam * complex(math.cos(phi), math.sin(phi))
    g = Geometry.from_circles(cd, rd, cb, rd * mu, root=root)
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    orbit = g.to_normalised(cd + rd * np.exp(1j * t))
    fence = g.to_normalised(cb + rd * mu * np.exp(1j * t))
    assert np.allclose(np.abs(orbit), 1.0, rtol=1e-12)
    assert np.allclose(np.abs(g.f(orbit)), g.image_orbit_radius, rtol=1e-7)
    assert np.allclose(np.abs(g.f(fence)), g.image_fence_radius, rtol=1e-7)
    assert g.delta_T == pytest.approx(delta_transformed(g.alpha, lam, mu))
    # f o f^-1 = id and f^-1 o f = id
    w = 0.3 * np.exp(1j * t) * g.image_orbit_radius + 0.1
    assert np.allclose(g.f(g.f_inv(w)), w, rtol=1e-9, atol=1e-12)
    z = orbit * 0.9 + 0.05j
    assert np.allclose(g.f_inv(g.f(z)), z, rtol=1e-9, atol=1e-12)
    # derivative: f' matches a finite difference; g = -f''/f' likewise
    h = 1e-6
    assert np.allclose(g.f_prime(z), (g.f(z + h) - g.f(z - h)) / (2 * h), rtol=1e-6)
    fpp = (g.f_prime(z + h) - g.f_prime(z - h)) / (2 * h)
    assert np.allclose(g.g(z), -fpp / g.f_prime(z), rtol=1e-6)
    assert np.allclose(g.f_inv_prime(g.f(z)) * g.f_prime(z), 1.0, rtol=1e-10)


@settings(max_examples=40)
@given(disjoint_circles(), st.sampled_from(["small", "large"]))
def test_permitted_region_maps_to_permitted_side(lm, root):
    """Points strictly on the permitted side of C' map to the permitted side of f(C')."""
    lam, mu = lm
    a_s, _ = mobius_roots(lam, mu)
    assume(abs(abs(a_s) - 1) > 1e-3 and abs(a_s) > 1e-3)
    g = Geometry.from_circles(0, 1.0, lam, mu, root=root)
    t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    # points of the annulus-like region just inside the permitted side, near C'
    sign = -1 if g.permitted_side_physical == "inside" else 1
    z = lam + (mu * (1 + sign * 1e-3)) * np.exp(1j * t)
    zp = z[np.abs(1 + g.alpha * z) > 1e-6]
    w = np.abs(g.f(zp))
    if g.permitted_side == "inside":
        assert np.all(w < g.image_fence_radius)
    else:
        assert np.all(w > g.image_fence_radius)


@pytest.mark.parametrize(
    "root,direction,expected",
    [("small", "ccw", 1), ("small", "cw", -1), ("large", "ccw", -1), ("large", "cw", 1)],
)
def test_sense_of_rotation(root, direction, expected):
    """Lemma thm_velcoty_direction_transformed_plane: the small root keeps the sense of
    rotation, the large root reverses it; sign(sigma) is the sense in the transformed plane."""
    g = Geometry.from_circles((0, 0), 1.0, (0.5, 0), math.sqrt(2.5), root=root, direction=direction)
    assert np.sign(g.sigma) == expected
    # ccw motion on C: angle of f(r) advances with sign = sense kept (+1) / reversed (-1)
    t = np.linspace(0, 2 * np.pi, 400)
    w = g.f(np.exp(1j * t))
    dphase = np.diff(np.unwrap(np.angle(w)))
    sense = 1 if root == "small" else -1
    assert np.all(np.sign(dphase) == sense)


def test_concentric_is_identity():
    g = Geometry.from_circles((1.0, 2.0), 2.0, (1.0, 2.0), 3.0)
    assert g.concentric and g.alpha is None
    z = np.array([0.1 + 0.2j, -0.5])
    assert np.array_equal(g.f(z), z) and np.all(g.f_prime(z) == 1) and np.all(g.g(z) == 0)
    assert g.delta_T == pytest.approx(0.5)  # |mu - 1|
    assert g.sigma == 1.0


def test_normalised_frame_round_trip():
    g = Geometry.from_circles((2.0, -1.0), 1.5, (1.4, -1.8), 2.6)
    p = np.array([2.1 - 0.3j, 0.5 - 1.0j])
    assert np.allclose(g.to_physical(g.to_normalised(p)), p, rtol=1e-14)
    # the fence centre lands on the positive real axis at lambda
    assert g.to_normalised(g.fence_center) == pytest.approx(g.lam)
    assert g.lam > 0


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(fence_center=(0.5, 0), fence_radius=1.2), "geometry.fence_radius"),  # intersect
        (dict(fence_center=(0.5, 0), fence_radius=1.5), "geometry.fence_radius"),  # touch
        (dict(fence_center=(0.5, 0), fence_radius=0.5), "geometry.fence_radius"),  # touch inside
        (dict(fence_center=(0.5, 0), fence_radius=-1.0), "geometry.fence_radius"),
        (dict(fence_center=(0.5, 0), fence_radius=float("nan")), "geometry.fence_radius"),
        (dict(fence_center=(0.5,), fence_radius=2.0), "geometry.fence_center"),
        (dict(fence_center=(0.5, 0), fence_radius=2.0, root="middle"), "geometry.root"),
        (dict(fence_center=(0.5, 0), fence_radius=2.0, direction="up"), "geometry.direction"),
    ],
)
def test_invalid_geometry_names_the_field(kw, field):
    args = dict(orbit_center=(0, 0), orbit_radius=1.0)
    args.update(kw)
    with pytest.raises(GeometryError) as ei:
        Geometry.from_circles(**args)
    assert ei.value.field == field
    assert field in str(ei.value)


def test_intersecting_message_is_clear():
    with pytest.raises(GeometryError, match="intersect or touch"):
        Geometry.from_circles((0, 0), 1.0, (0.5, 0), 1.2)


def test_fence_clearance_signs():
    g = Geometry.from_circles((0, 0), 1.0, (0.5, 0), 2.0)
    assert g.fence_clearance(np.array([0.5 + 0j]))[0] == pytest.approx(2.0)
    k = Geometry.from_circles((0, 0), 1.0, (0.2, 0), 0.3)
    assert k.nesting == "keep_out_inside"
    assert k.fence_clearance(np.array([1.0 + 0j]))[0] == pytest.approx(0.5)
