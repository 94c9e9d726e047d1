"""Arena geometry: a polygonal geofence (metres), keep-out polygons and the robot's body.

The paper's controller keeps each robot *centre* inside a circle ``C'`` (the geofence of
Assumption 1).  A lab's arena is a polygon, and a robot is a disc of radius ``robot_radius``
that must stay ``safety_distance`` away from every wall.  This module derives the circle the
controller uses,

    C' = the largest circle inside  (fence polygon - keep-out polygons)  shrunk by
         robot_radius + safety_distance,

i.e. the maximum inscribed circle of the permitted region (``shapely.maximum_inscribed_circle``,
shapely >= 2.1, the ``arena`` extra) with its radius reduced by ``robot_radius +
safety_distance``.  Every point of ``C'`` is then at least ``robot_radius + safety_distance``
from every wall, so a robot centre inside ``C'`` keeps its body ``safety_distance`` from the
walls.  The module also measures body clearances to the polygon edges directly (numpy point-
to-segment distances), places an orbit for the most clearance, and checks that an orbit fits
(Assumption 1), saying by how many metres it does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ArenaError",
    "Arena",
    "arena_from_geometry_table",
    "arena_of",
    "arena_fence_circle",
    "check_orbit_fits",
    "segment_distance",
    "describe_arena",
]


class ArenaError(ValueError):
    """Invalid arena data; ``field`` names the scenario field (e.g. ``geometry.fence_polygon``)."""

    def __init__(self, message: str, field: str = "geometry.fence_polygon"):
        super().__init__(f"{field}: {message}")
        self.field = field


def _shapely():
    try:
        import shapely
    except ImportError:  # pragma: no cover - exercised only without the extra
        raise ArenaError(
            "polygon arenas need shapely >= 2.1: pip install 'mobius-formation[arena]'"
        ) from None
    if not hasattr(shapely, "maximum_inscribed_circle"):  # pragma: no cover
        raise ArenaError(
            f"polygon arenas need shapely >= 2.1 (found {shapely.__version__}): "
            "pip install -U 'shapely>=2.1'"
        )
    return shapely


def _ring(points, field: str) -> np.ndarray:
    try:
        a = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ArenaError("must be a list of [x, y] points in metres", field) from None
    if a.ndim != 2 or a.shape[1] != 2:
        raise ArenaError(f"must be a list of [x, y] points, got shape {a.shape}", field)
    if not np.all(np.isfinite(a)):
        raise ArenaError("coordinates must be finite numbers", field)
    if len(a) >= 2 and np.array_equal(a[0], a[-1]):
        a = a[:-1]  # a closed ring repeats its first point
    if len(a) < 3:
        raise ArenaError(f"a polygon needs at least 3 distinct vertices, got {len(a)}", field)
    return a


def segment_distance(points: np.ndarray, rings: list[np.ndarray]) -> np.ndarray:
    """Distance [m] from points to the nearest edge of any ring (point-to-segment, numpy).

    Parameters
    ----------
    points : complex ndarray, any shape
        Positions ``x + i y`` [m].
    rings : list of ndarray (M, 2)
        Polygon vertices (not closed); the edge from the last vertex to the first is included.

    Returns
    -------
    ndarray, shape of ``points``
        Unsigned Euclidean distance to the polygon boundaries.
    """
    p = np.asarray(points, dtype=complex)
    flat = p.reshape(-1, 1)
    best = np.full(flat.shape[0], np.inf)
    for ring in rings:
        a = ring[:, 0] + 1j * ring[:, 1]
        b = np.roll(a, -1)
        ab = b - a
        L2 = np.maximum((ab * ab.conj()).real, 1e-300)
        t = np.clip(((flat - a) * ab.conj()).real / L2, 0.0, 1.0)
        d = np.abs(flat - (a + t * ab)).min(axis=1)
        best = np.minimum(best, d)
    return best.reshape(p.shape)


@dataclass(frozen=True)
class Arena:
    """A polygonal arena and the robots' body size.

    Parameters
    ----------
    fence_polygon : array_like (M, 2)
        Vertices of the geofence polygon [m] (either orientation; not closed, or closed).
    keepout_polygons : sequence of array_like (K_j, 2)
        Obstacles inside the fence [m].
    robot_radius : float
        Body radius of a robot [m] (``>= 0``).
    safety_distance : float
        Extra distance every body must keep from the walls [m] (``>= 0``).
    """

    fence_polygon: np.ndarray
    keepout_polygons: tuple = ()
    robot_radius: float = 0.0
    safety_distance: float = 0.0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "fence_polygon", _ring(self.fence_polygon, "geometry.fence_polygon")
        )
        kos = tuple(
            _ring(k, f"geometry.keepout_polygons[{j}]")
            for j, k in enumerate(self.keepout_polygons or ())
        )
        object.__setattr__(self, "keepout_polygons", kos)
        for name in ("robot_radius", "safety_distance"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ArenaError(f"must be a finite number of metres >= 0, got {v!r}", name)
            object.__setattr__(self, name, float(v))

    # ------------------------------------------------------------------ shapes
    @property
    def region(self):
        """The permitted region (shapely geometry): fence polygon minus keep-outs."""
        if "region" in self._cache:
            return self._cache["region"]
        shapely = _shapely()
        fence = shapely.Polygon(self.fence_polygon)
        if not fence.is_valid:
            raise ArenaError(
                f"not a simple polygon ({shapely.is_valid_reason(fence)}); list the vertices "
                "in order around the boundary, without self-intersections"
            )
        if fence.area <= 0:
            raise ArenaError("the polygon has zero area")
        region = fence
        for j, k in enumerate(self.keepout_polygons):
            ko = shapely.Polygon(k)
            if not ko.is_valid or ko.area <= 0:
                raise ArenaError(
                    f"not a simple polygon of positive area ({shapely.is_valid_reason(ko)})",
                    f"geometry.keepout_polygons[{j}]",
                )
            region = region.difference(ko)
        if region.is_empty:
            raise ArenaError("the keep-out polygons cover the whole fence polygon")
        self._cache["region"] = region
        return region

    @property
    def rings(self) -> list[np.ndarray]:
        """Every wall as a vertex ring: the fence first, then the keep-outs."""
        return [self.fence_polygon, *self.keepout_polygons]

    @property
    def body_offset(self) -> float:
        """``robot_radius + safety_distance`` [m]: how much the region is shrunk."""
        return self.robot_radius + self.safety_distance

    def inscribed_circle(self, tolerance: float | None = None) -> tuple[complex, float]:
        """Largest circle inside the permitted region (before the body shrink).

        Returns
        -------
        center : complex
            [m]
        radius : float
            Exact distance [m] from ``center`` to the nearest wall; shapely's search stops at
            ``tolerance`` (default ``1e-7`` of the polygon's size), so this is within that of
            the true maximum and never larger than the distance to the walls.
        """
        key = ("mic", tolerance)
        if key in self._cache:
            return self._cache[key]
        shapely = _shapely()
        region = self.region
        size = float(np.ptp(self.fence_polygon, axis=0).max())
        tol = 1e-7 * size if tolerance is None else tolerance
        parts = list(region.geoms) if hasattr(region, "geoms") else [region]
        best = None
        for part in parts:
            line = shapely.maximum_inscribed_circle(part, tol)
            (cx, cy), _ = line.coords
            c = complex(cx, cy)
            r = float(segment_distance(np.array(c), self.rings))
            if best is None or r > best[1]:
                best = (c, r)
        self._cache[key] = best
        return best

    def fence_circle(self) -> tuple[complex, float]:
        """The geofence circle ``C'`` for the controller: centre [m] and radius [m].

        The inscribed circle shrunk by ``robot_radius + safety_distance``.

        Raises
        ------
        ArenaError
            If the polygon is too narrow for a robot body plus the safety distance.
        """
        c, r = self.inscribed_circle()
        R = r - self.body_offset
        if not R > 0:
            raise ArenaError(
                f"the largest circle inside the polygon has radius {r:.4g} m, not more than "
                f"robot_radius + safety_distance = {self.body_offset:.4g} m: no room for a "
                f"robot (short by {-R:.4g} m)",
                "geometry.safety_distance" if self.safety_distance > 0 else "geometry.robot_radius",
            )
        return c, R

    # ------------------------------------------------------------------ clearances
    def wall_distance(self, x, y) -> np.ndarray:
        """Signed distance [m] of robot centres to the nearest wall: positive inside the
        permitted region, negative outside (numpy point-to-segment distances)."""
        from matplotlib.path import Path as _Path

        p = np.asarray(x, dtype=float) + 1j * np.asarray(y, dtype=float)
        if "halfplanes" not in self._cache:
            self._cache["halfplanes"] = self._halfplanes()
        hp = self._cache["halfplanes"]
        if hp is not None:
            # convex fence, no keep-outs: for a point inside, the distance to the boundary is
            # the smallest distance to the edges' lines; points outside get the exact
            # point-to-segment distance below
            a, nrm = hp
            d_in = ((p[..., None] - a) * nrm.conj()).real.min(axis=-1)
            if (d_in > 0).all():
                return d_in
            out = d_in <= 0
            d_in = np.array(d_in)
            d_in[out] = -segment_distance(p[out], self.rings)
            return d_in
        d = segment_distance(p, self.rings)
        pts = np.column_stack([p.real.ravel(), p.imag.ravel()])
        inside = _Path(self.fence_polygon).contains_points(pts)
        for k in self.keepout_polygons:
            inside &= ~_Path(k).contains_points(pts)
        return np.where(inside.reshape(p.shape), d, -d)

    def _halfplanes(self):
        """``(vertices, inward unit normals)`` of a convex fence without keep-outs, else None."""
        if self.keepout_polygons:
            return None
        a = self.fence_polygon[:, 0] + 1j * self.fence_polygon[:, 1]
        e = np.roll(a, -1) - a
        cross = (e.conj() * np.roll(e, -1)).imag
        if not ((cross > 0).all() or (cross < 0).all()):
            return None
        sign = 1.0 if cross[0] > 0 else -1.0  # counter-clockwise: inward normal is +i e
        nrm = sign * 1j * e / np.abs(e)
        return a, nrm

    def body_clearance(self, x, y) -> np.ndarray:
        """Distance [m] from each robot *body* to the nearest wall (negative: touching or
        through it): ``wall_distance - robot_radius``."""
        return self.wall_distance(x, y) - self.robot_radius

    def orbit_body_clearance(self, orbit_center: complex, orbit_radius: float) -> float:
        """Body clearance [m] of a robot exactly on the orbit: ``min over walls of
        dist(centre, wall) - r_d - robot_radius`` (valid when the orbit is inside the region)."""
        d = float(segment_distance(np.array(complex(orbit_center)), self.rings))
        return d - orbit_radius - self.robot_radius

    def best_orbit(
        self, orbit_radius: float | None = None, clearance: float | None = None
    ) -> tuple[complex, float]:
        """An orbit for this arena.

        Parameters
        ----------
        orbit_radius : float or None
            Given ``r_d`` [m]: placed for the most clearance to ``C'`` (concentric with it, at
            the centre of the inscribed circle, so every point of the orbit is
            ``R' - r_d`` from ``C'``).
        clearance : float or None
            Without ``orbit_radius``: the largest orbit whose distance to ``C'`` is this
            [m] (``r_d = R' - clearance``; the barrier band the robots may use).

        Returns
        -------
        (center, radius) : (complex, float)

        Raises
        ------
        ArenaError
            If the orbit cannot fit (the message says by how many metres).
        """
        c, R = self.fence_circle()
        if orbit_radius is None:
            if clearance is None or not (math.isfinite(clearance) and clearance > 0):
                raise ArenaError(
                    f"give an orbit radius or a clearance > 0 m, got clearance = {clearance!r}",
                    "orbit.clearance",
                )
            if clearance >= R:
                raise ArenaError(
                    f"clearance {clearance:.4g} m leaves no orbit inside C' (radius {R:.4g} m)",
                    "orbit.clearance",
                )
            return c, R - clearance
        if not (math.isfinite(orbit_radius) and orbit_radius > 0):
            raise ArenaError(f"must be > 0 m, got {orbit_radius!r}", "geometry.orbit_radius")
        check_orbit_fits(self, c, orbit_radius)
        return c, float(orbit_radius)

    def summary(self) -> dict:
        """Polygon, derived circle and margins as plain data."""
        c, r = self.inscribed_circle()
        out = {
            "fence_polygon": self.fence_polygon.tolist(),
            "keepout_polygons": [k.tolist() for k in self.keepout_polygons],
            "robot_radius_m": self.robot_radius,
            "safety_distance_m": self.safety_distance,
            "inscribed_circle": {"center": [c.real, c.imag], "radius": r},
        }
        try:
            cc, R = self.fence_circle()
            out["fence_circle"] = {"center": [cc.real, cc.imag], "radius": R}
        except ArenaError as exc:
            out["fence_circle_error"] = str(exc)
        return out


def check_orbit_fits(arena: Arena, orbit_center: complex, orbit_radius: float) -> float:
    """Check that the orbit lies strictly inside ``C'`` (Assumption 1); return the gap [m].

    Raises
    ------
    ArenaError
        Naming ``geometry.orbit_radius`` and by how many metres the orbit sticks out.
    """
    c, R = arena.fence_circle()
    off = abs(complex(orbit_center) - c)
    gap = R - off - orbit_radius
    tol = 1e-9 * max(R, 1.0)
    if gap <= tol:
        raise ArenaError(
            f"the orbit (centre ({orbit_center.real:.4g}, {orbit_center.imag:.4g}) m, radius "
            f"{orbit_radius:.4g} m) does not fit strictly inside the fence circle C' derived "
            f"from the polygon (centre ({c.real:.4g}, {c.imag:.4g}) m, radius {R:.4g} m = "
            f"inscribed {R + arena.body_offset:.4g} m - robot_radius - safety_distance): it "
            f"reaches {-gap:.4g} m beyond C' (Assumption 1); reduce orbit_radius by more than "
            f"that, move orbit_center towards C' (offset now {off:.4g} m) or enlarge the arena",
            "geometry.orbit_radius",
        )
    return gap


def arena_from_geometry_table(g) -> Arena | None:
    """The :class:`Arena` of a ``[geometry]`` table (mapping or pydantic model), or ``None``
    when it has no ``fence_polygon``."""
    get = g.get if isinstance(g, dict) else (lambda k, d=None: getattr(g, k, d))
    poly = get("fence_polygon", None)
    if poly is None:
        return None
    return Arena(
        np.asarray(poly, dtype=float),
        tuple(np.asarray(k, dtype=float) for k in (get("keepout_polygons", None) or ())),
        float(get("robot_radius", 0.0) or 0.0),
        float(get("safety_distance", 0.0) or 0.0),
    )


def arena_fence_circle(g) -> tuple[tuple[float, float], tuple[float, float], float]:
    """For a ``[geometry]`` table with ``fence_polygon``: ``(orbit_center, fence_center,
    fence_radius)`` of the circles to build the problem from.  ``orbit_center`` defaults to
    the centre of ``C'`` (the placement with the most clearance); the orbit is checked to fit
    (:func:`check_orbit_fits`).

    Raises
    ------
    ArenaError
    """
    arena = arena_from_geometry_table(g)
    get = g.get if isinstance(g, dict) else (lambda k, d=None: getattr(g, k, d))
    c, R = arena.fence_circle()
    oc = get("orbit_center", None)
    oc = c if oc is None else complex(oc[0], oc[1])
    check_orbit_fits(arena, oc, float(get("orbit_radius")))
    return (oc.real, oc.imag), (c.real, c.imag), R


def arena_of(problem) -> Arena | None:
    """The arena a :class:`~mobius_formation.model.problem.Problem` was built from (from its
    scenario ``source``), or ``None``."""
    src = getattr(problem, "source", None) or {}
    g = src.get("geometry") if isinstance(src, dict) else None
    if not g:
        return None
    return arena_from_geometry_table(g)


def describe_arena(problem) -> list[str]:
    """Lines for ``check``: polygon, derived ``C'``, and the body margins (empty for a circle
    scenario)."""
    arena = arena_of(problem)
    if arena is None:
        return []
    c, r = arena.inscribed_circle()
    cc, R = arena.fence_circle()
    geom = problem.geometry
    pts = ", ".join(f"({x:g}, {y:g})" for x, y in arena.fence_polygon)
    lines = [f"arena: fence polygon [{pts}] m"]
    if arena.keepout_polygons:
        lines.append(f"  {len(arena.keepout_polygons)} keep-out polygon(s)")
    lines.append(
        f"  largest inscribed circle: centre ({c.real:.4g}, {c.imag:.4g}) m, radius {r:.4g} m"
    )
    lines.append(
        f"  fence circle C' = inscribed - robot_radius {arena.robot_radius:g} m - "
        f"safety_distance {arena.safety_distance:g} m: centre ({cc.real:.4g}, {cc.imag:.4g}) "
        f"m, radius {R:.4g} m"
    )
    oc = geom.orbit_center
    lines.append(
        f"  orbit centre ({oc.real:.4g}, {oc.imag:.4g}) m, radius {geom.orbit_radius:.4g} m; "
        f"gap orbit -> C' {R - abs(oc - cc) - geom.orbit_radius:.4g} m; body margin of a "
        f"robot on the orbit to the walls {arena.orbit_body_clearance(oc, geom.orbit_radius):.4g}"
        " m"
    )
    init = problem.initial
    bc = arena.body_clearance(init.x, init.y)
    k = int(np.argmin(bc))
    lines.append(f"  initial body clearance to the walls: min {bc[k]:.4g} m (agent {k})")
    return lines
