"""The concentric barrier design (the approach of the paper's ref ``jain2019trajectory``): the
fence shrunk to the largest circle concentric with the orbit inside the permitted region
(:func:`concentric_fence_radius`), the area that gives up (:func:`concentric_area_lost`), and
the barrier-Lyapunov design for that pair as a package :class:`Problem`
(:func:`concentric_problem`; concentric circles take the identity map).
"""

from __future__ import annotations

import math

from mobius_formation.model.control import Gains
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.problem import Problem

__all__ = ["concentric_fence_radius", "concentric_area_lost", "concentric_problem"]


def concentric_fence_radius(geom: Geometry) -> float:
    """Radius [m] of the largest circle concentric with the orbit inside the permitted region.

    With ``d = |c_b - c_d|``: ``R - d`` for a geofence (``C'`` encloses ``C``), ``R + d`` for
    a keep-out disc inside the orbit (the concentric keep-out disc must cover ``C'``), and
    ``d - R`` for a keep-out disc beside the orbit (a concentric geofence that stops short of
    ``C'``).  Assumption 1 makes each lie strictly between the orbit and ``C'``.
    """
    d = abs(geom.fence_center - geom.orbit_center)
    R = geom.fence_radius
    if geom.nesting == "geofence":
        return R - d
    if geom.nesting == "keep_out_inside":
        return R + d
    return d - R


def concentric_area_lost(geom: Geometry) -> dict[str, float]:
    """Area given up by the concentric design.

    Returns
    -------
    dict
        ``radius_m``: :func:`concentric_fence_radius`; ``area_lost_m2``: area of the permitted
        region outside the shrunk one (infinite for a keep-out disc beside the orbit);
        ``permitted_fraction_lost``: that area over the permitted region's for a geofence (the
        disc inside ``C'``); for keep-out discs, whose permitted region is unbounded, the same
        as ``room_fraction_lost``;
        ``room_fraction_lost``: fraction of the *room between the orbit and the boundary*
        (the area between ``C`` and ``C'``, where transients happen) that is lost.
    """
    Rc = concentric_fence_radius(geom)
    R, r = geom.fence_radius, geom.orbit_radius
    if geom.nesting == "geofence":
        lost = math.pi * (R**2 - Rc**2)
        return {
            "radius_m": Rc,
            "area_lost_m2": lost,
            "permitted_fraction_lost": lost / (math.pi * R**2),
            "room_fraction_lost": (R**2 - Rc**2) / (R**2 - r**2),
        }
    if geom.nesting == "keep_out_inside":
        lost = math.pi * (Rc**2 - R**2)
        return {
            "radius_m": Rc,
            "area_lost_m2": lost,
            "permitted_fraction_lost": (Rc**2 - R**2) / (r**2 - R**2),
            "room_fraction_lost": (Rc**2 - R**2) / (r**2 - R**2),
        }
    return {
        "radius_m": Rc,
        "area_lost_m2": math.inf,
        "permitted_fraction_lost": 1.0,
        "room_fraction_lost": 1.0,
    }


def concentric_problem(problem: Problem) -> Problem:
    """The concentric barrier design as a package :class:`Problem`.

    Same orbit, direction, graph, pattern, initial states and horizon; the fence is
    :func:`concentric_fence_radius` about the orbit centre (the identity map, ``sigma = +-1``,
    ``delta_T = |mu' - 1|``).  ``kappa1, kappa2, K`` are the paper's; ``s_d`` and
    ``delta_S`` are divided by ``|sigma|`` of the original geometry so that the orbital period
    (``2 pi |sigma| / s_d``) is the paper's.
    """
    geom, g = problem.geometry, problem.gains
    gc = Geometry.from_circles(
        geom.orbit_center,
        geom.orbit_radius,
        geom.orbit_center,
        concentric_fence_radius(geom),
        root=geom.root,
        direction=geom.direction,
    )
    sc = abs(geom.sigma)
    gains = Gains(g.s_d / sc, g.delta_S / sc, g.kappa1, g.kappa2, g.K)
    return problem.replace(geometry=gc, gains=gains, name=f"{problem.name}-concentric")
