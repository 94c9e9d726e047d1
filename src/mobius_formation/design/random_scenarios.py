"""Seeded random *feasible* scenarios, as scenario mappings and TOML text.

A scenario is drawn from a seed alone: the categorical choices first (graph kind, pattern,
Möbius root, direction of rotation, integrated plane, kind of frame, how the agents are
given), uniformly from the tuples passed in, then the continuous parameters (frame, gains,
initial states, horizon), rejection-sampled until the scenario validates
(:func:`~mobius_formation.config.scenario.scenario_from_dict`) and satisfies every hypothesis
(:func:`~mobius_formation.analysis.feasibility.check_feasibility`).  The categorical draw is never
rejected, so over many seeds every kind appears in its share.  Nothing is run and no file
is written: the same seed and ranges always give the same mapping.

>>> from mobius_formation.design.random_scenarios import random_scenario, to_toml
>>> data = random_scenario(7)
>>> text = to_toml(data)  # write it to a file and ``mobius-formation run FILE --out DIR``

Frames (``frame`` in :func:`scenario_features`):

``geofence``
    The fence ``C'`` encloses the orbit ``C`` (centre offset ``lambda r_d``, ``lambda`` in
    ``(0, 0.9)``, log-uniform down to near-concentric offsets).
``keep_out_inside``
    A keep-out disc inside the orbit (``mu < 1 - lambda``).
``keep_out_outside``
    A keep-out disc outside the orbit, beside it (``lambda > 1 + mu``).
``concentric``
    Common centres (the identity map), a geofence or a keep-out disc.
``polygon``
    A polygonal arena (``fence_polygon``, sometimes a keep-out polygon, a robot radius and a
    safety distance); ``C'`` is derived from it (:mod:`mobius_formation.config.arena`, needs
    shapely).

Gains are drawn in physical terms, then converted to the transformed plane of the frame:
the orbit period ``2 pi |sigma| / s_d``, the speed band ``delta_S / s_d``, the barrier's time
constant ``2 delta_T^2 / kappa1``, the speed gain ``kappa2`` and the phase rate
``|K| lambda_max / sigma^2`` (see
:func:`~mobius_formation.analysis.feasibility.gains_scaling`).  The horizon is a few orbit
periods, clipped to ``t_final`` bounds.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = [
    "KINDS",
    "PATTERNS",
    "ROOTS",
    "DIRECTIONS",
    "PLANES",
    "FRAMES",
    "AGENT_FORMS",
    "DEFAULT_RANGES",
    "RandomScenarioError",
    "random_scenario",
    "scenario_features",
    "to_toml",
]

#: Graph kinds of the schema (``[graph] kind``).
KINDS = ("ring", "complete", "path", "star", "circulant", "edges")
#: ``[control] pattern``; synchronization has ``K < 0``, balancing ``K > 0``.
PATTERNS = ("synchronization", "balancing")
#: ``[geometry] root``: the small or the large root of the Möbius map.
ROOTS = ("small", "large")
#: ``[geometry] direction``.
DIRECTIONS = ("ccw", "cw")
#: ``[simulation] plane``.
PLANES = ("original", "transformed")
#: Kinds of frame (see the module docstring).
FRAMES = ("geofence", "keep_out_inside", "keep_out_outside", "concentric", "polygon")
#: ``explicit``: lists ``x, y, v, theta_deg`` (rounded to 10 significant digits, as a user
#: would write them); ``table``: ``random = {count, seed, error_fraction, speed_fraction}``.
AGENT_FORMS = ("explicit", "table")

#: Default ranges of :func:`random_scenario` (each a ``(low, high)`` pair).
DEFAULT_RANGES: dict[str, tuple[float, float]] = {
    "n_agents": (3, 12),  # inclusive
    "orbit_radius_m": (0.1, 20.0),  # log-uniform
    "orbit_center_m": (0.0, 100.0),  # |coordinates| up to a log-uniform scale in this range
    "period_s": (8.0, 120.0),  # orbit period, log-uniform
    "band": (0.1, 1.0),  # delta_S / s_d
    "tau_barrier_s": (2.0, 60.0),  # 2 delta_T^2 / kappa1, log-uniform
    "kappa2": (0.3, 20.0),  # log-uniform
    "phase_rate": (0.01, 2.0),  # |K| lambda_max / sigma^2 [1/s], log-uniform
    "error_fraction": (0.2, 0.97),  # |E_k(0)| / delta_T at most this
    "speed_fraction": (0.1, 0.95),  # |s~_k(0)| / min(delta_S, s_d) at most this
    "periods": (1.5, 4.0),  # horizon in orbit periods
    "t_final_s": (20.0, 240.0),  # the horizon is clipped to this
    "sample_dt_s": (0.1, 1.0),  # spacing of the output samples
    "samples": (51, 1201),  # the number of samples is clipped to this
}


class RandomScenarioError(RuntimeError):
    """No feasible scenario was found within ``max_tries`` draws (ranges too narrow)."""


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _sig(x: float, digits: int = 10) -> float:
    """``x`` rounded to ``digits`` significant digits (what a person types)."""
    return float(f"{x:.{digits}g}")


def _pick(rng: np.random.Generator, options) -> Any:
    options = tuple(options)
    if not options:
        raise ValueError("an empty tuple of choices")
    return options[int(rng.integers(len(options)))]


# ---------------------------------------------------------------------------- graphs
def _graph_table(rng: np.random.Generator, kind: str, n: int) -> dict:
    """A ``[graph]`` table of ``kind`` on ``n`` agents (connected)."""
    from mobius_formation.model import graphs

    if kind == "circulant":
        half = n // 2
        for _ in range(100):
            m = int(rng.integers(1, min(3, half) + 1))
            offs = sorted(int(o) for o in rng.choice(np.arange(1, half + 1), m, replace=False))
            if graphs.circulant(n, offs).is_connected():
                return {"kind": "circulant", "offsets": offs}
        return {"kind": "circulant", "offsets": [1]}
    if kind == "edges":
        if rng.uniform() < 0.4:
            # a circulant graph given edge by edge, in a shuffled order and orientation
            half = n // 2
            offs = {1} | {int(o) for o in rng.integers(1, half + 1, size=int(rng.integers(0, 2)))}
            pairs = {tuple(sorted((k, (k + o) % n))) for k in range(n) for o in offs}
            edges = [list(p) for p in sorted(pairs)]
        else:
            # a random spanning tree plus a few chords
            order = [int(k) for k in rng.permutation(n)]
            pairs = set()
            for i in range(1, n):
                j = order[int(rng.integers(i))]
                pairs.add(tuple(sorted((order[i], j))))
            for _ in range(int(rng.integers(0, n))):
                j, k = (int(x) for x in rng.choice(n, 2, replace=False))
                pairs.add(tuple(sorted((j, k))))
            edges = [list(p) for p in sorted(pairs)]
        rng.shuffle(edges)
        for e in edges:
            if rng.uniform() < 0.5:
                e.reverse()
        return {"kind": "edges", "edges": edges}
    return {"kind": kind}


def _graph_of(table: dict, n: int):
    from mobius_formation.model import graphs

    kind = table["kind"]
    if kind == "circulant":
        return graphs.circulant(n, table["offsets"])
    if kind == "edges":
        return graphs.from_edges(n, table["edges"])
    return {"ring": graphs.ring, "complete": graphs.complete, "path": graphs.path}.get(
        kind, graphs.star
    )(n)


# ---------------------------------------------------------------------------- frames
def _circle_frame(rng: np.random.Generator, frame: str, r: dict) -> dict:
    """``[geometry]`` circles of ``frame`` (not yet checked)."""
    r_d = _log_uniform(rng, *r["orbit_radius_m"])
    lo, hi = r["orbit_center_m"]
    scale = _log_uniform(rng, max(lo, 1e-3), hi) if hi > 0 else 0.0
    c_d = complex(*rng.uniform(-1.0, 1.0, 2)) * scale
    phi = rng.uniform(-math.pi, math.pi)
    if frame == "geofence":
        lam = 0.9 * _log_uniform(rng, 1e-3, 1.0)
        mu = 1.0 + lam + _log_uniform(rng, 0.05, 3.0)
    elif frame == "keep_out_inside":
        lam = rng.uniform(0.02, 0.85)
        mu = (1.0 - lam) * rng.uniform(0.1, 0.9)
    elif frame == "keep_out_outside":
        mu = _log_uniform(rng, 0.05, 3.0)
        lam = 1.0 + mu + _log_uniform(rng, 0.05, 3.0)
    else:  # concentric: a geofence or a keep-out disc
        lam = 0.0
        mu = 1.0 + _log_uniform(rng, 0.05, 3.0) if rng.uniform() < 0.6 else rng.uniform(0.1, 0.9)
    c_b = c_d + lam * r_d * complex(math.cos(phi), math.sin(phi))
    return {
        "orbit_center": [_sig(c_d.real), _sig(c_d.imag)],
        "orbit_radius": _sig(r_d),
        "fence_center": [_sig(c_b.real), _sig(c_b.imag)],
        "fence_radius": _sig(mu * r_d),
    }


def _polygon_frame(rng: np.random.Generator, r: dict) -> dict:
    """``[geometry]`` of a polygonal arena: a random convex polygon (a rectangle or a regular
    polygon, rotated), sometimes a keep-out square near a wall; the orbit fits inside ``C'``
    with a random offset from its centre."""
    from mobius_formation.config.arena import arena_from_geometry_table

    size = _log_uniform(rng, 1.0, 40.0)
    lo, hi = r["orbit_center_m"]
    centre = complex(*rng.uniform(-1.0, 1.0, 2)) * (_log_uniform(rng, max(lo, 1e-3), hi))
    turn = rng.uniform(0, math.pi)
    rot = complex(math.cos(turn), math.sin(turn))
    if rng.uniform() < 0.5:
        w, h = size, size * rng.uniform(0.4, 1.0)
        corners = [complex(-w, -h), complex(w, -h), complex(w, h), complex(-w, h)]
        corners = [c / 2 for c in corners]
    else:
        k = int(rng.integers(5, 9))
        corners = [
            size / 2 * complex(math.cos(2 * math.pi * j / k), math.sin(2 * math.pi * j / k))
            for j in range(k)
        ]
    poly = [centre + rot * c for c in corners]
    g: dict[str, Any] = {"fence_polygon": [[_sig(p.real), _sig(p.imag)] for p in poly]}
    if rng.uniform() < 0.4:
        # a square keep-out near one vertex, a tenth of the size
        v = poly[int(rng.integers(len(poly)))]
        q = centre + 0.7 * (v - centre)
        e = size * 0.05
        sq = [q + e * complex(*d) for d in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        g["keepout_polygons"] = [[[_sig(p.real), _sig(p.imag)] for p in sq]]
    g["robot_radius"] = _sig(size * rng.uniform(0.0, 0.02))
    g["safety_distance"] = _sig(size * rng.uniform(0.0, 0.02))
    arena = arena_from_geometry_table(g)
    c, radius = arena.fence_circle()
    r_d = radius * rng.uniform(0.2, 0.9)
    off = (radius - r_d) * rng.uniform(0.0, 0.9)
    phi = rng.uniform(-math.pi, math.pi)
    oc = c + off * complex(math.cos(phi), math.sin(phi))
    if rng.uniform() < 0.25:  # orbit_center omitted: placed at the centre of C'
        r_d = radius * rng.uniform(0.2, 0.9)
    else:
        g["orbit_center"] = [_sig(oc.real), _sig(oc.imag)]
    g["orbit_radius"] = _sig(r_d)
    return g


# ---------------------------------------------------------------------------- scenario
def _draw(rng: np.random.Generator, seed: int, cat: dict, r: dict) -> dict:
    """One candidate scenario mapping for the categorical choices ``cat``."""
    from mobius_formation.config.scenario import scenario_from_dict, to_problem
    from mobius_formation.model.control import Gains
    from mobius_formation.model.problem import random_feasible_state

    n = cat["n"]
    frame = cat["frame"]
    geom_t = _polygon_frame(rng, r) if frame == "polygon" else _circle_frame(rng, frame, r)
    geom_t["root"] = cat["root"]
    geom_t["direction"] = cat["direction"]
    graph_t = _graph_table(rng, cat["kind"], n)
    graph = _graph_of(graph_t, n)
    sync = cat["pattern"] == "synchronization"
    # A provisional scenario gives the frame (sigma, delta_T) to draw the gains in.
    probe = {
        "name": "probe",
        "geometry": geom_t,
        "graph": graph_t,
        "control": {
            "pattern": cat["pattern"],
            "s_d": 1.0,
            "delta_S": 0.5,
            "kappa1": 1.0,
            "kappa2": 1.0,
            "K": -1.0 if sync else 1.0,
        },
        "agents": {"random": {"count": n, "seed": 0}},
    }
    geom = to_problem(scenario_from_dict(probe)).geometry
    sigma, delta_T = abs(geom.sigma), geom.delta_T
    period = _log_uniform(rng, *r["period_s"])
    s_d = 2.0 * math.pi * sigma / period
    delta_S = s_d * rng.uniform(*r["band"])
    kappa1 = 2.0 * delta_T**2 / _log_uniform(rng, *r["tau_barrier_s"])
    kappa2 = _log_uniform(rng, *r["kappa2"])
    K = _log_uniform(rng, *r["phase_rate"]) * sigma**2 / graph.lambda_max
    control = {
        "pattern": cat["pattern"],
        "s_d": _sig(s_d),
        "delta_S": _sig(delta_S),
        "kappa1": _sig(kappa1),
        "kappa2": _sig(kappa2),
        "K": _sig(-K if sync else K),
    }
    if not sync and not graph.is_circulant():
        control["allow_noncirculant_balancing"] = True
    ef = float(rng.uniform(*r["error_fraction"]))
    sf = float(rng.uniform(*r["speed_fraction"]))
    if cat["agents"] == "table":
        agents: dict[str, Any] = {
            "random": {
                "count": n,
                "seed": int(rng.integers(0, 2**31)),
                "error_fraction": _sig(ef, 4),
                "speed_fraction": _sig(sf, 4),
            }
        }
    else:
        gains = Gains(
            control["s_d"], control["delta_S"], control["kappa1"], control["kappa2"], control["K"]
        )
        st = random_feasible_state(geom, gains, n, int(rng.integers(0, 2**31)), ef, sf)
        agents = {
            "x": [_sig(v) for v in st.x],
            "y": [_sig(v) for v in st.y],
            "v": [_sig(v) for v in st.v],
            "theta_deg": [_sig(v) for v in np.degrees(st.theta)],
        }
    t_final = min(max(rng.uniform(*r["periods"]) * period, r["t_final_s"][0]), r["t_final_s"][1])
    t_final = float(round(t_final, 1))
    samples = int(round(t_final / rng.uniform(*r["sample_dt_s"]))) + 1
    samples = int(min(max(samples, r["samples"][0]), r["samples"][1]))
    desc = (
        f"random scenario, seed {seed}: {frame} frame, {cat['kind']} graph of {n}, "
        f"{cat['pattern']}, {cat['root']} root, {cat['direction']}, {cat['plane']} plane, "
        f"orbit period {period:.3g} s (mobius_formation.design.random_scenarios)"
    )
    return {
        "name": f"random-{seed}",
        "description": desc,
        "geometry": geom_t,
        "graph": graph_t,
        "control": control,
        "agents": agents,
        "simulation": {"t_final": t_final, "samples": samples, "plane": cat["plane"]},
    }


def random_scenario(
    seed: int,
    *,
    kinds: tuple[str, ...] = KINDS,
    patterns: tuple[str, ...] = PATTERNS,
    roots: tuple[str, ...] = ROOTS,
    directions: tuple[str, ...] = DIRECTIONS,
    planes: tuple[str, ...] = PLANES,
    frames: tuple[str, ...] = FRAMES,
    agent_forms: tuple[str, ...] = AGENT_FORMS,
    max_tries: int = 500,
    **ranges: tuple[float, float],
) -> dict:
    """A random scenario mapping that satisfies every hypothesis, from ``seed`` alone.

    Parameters
    ----------
    seed : int
        Non-negative seed (``numpy.random.default_rng``); the same seed and arguments give
        the same mapping.
    kinds, patterns, roots, directions, planes, frames, agent_forms : tuple of str
        The categorical choices, each drawn uniformly (and never rejected): graph kinds
        (:data:`KINDS`), patterns, Möbius roots, directions of rotation, integrated planes,
        kinds of frame (:data:`FRAMES`; ``"polygon"`` needs shapely) and how the agents are
        given (:data:`AGENT_FORMS`).
    max_tries : int
        Draws of the continuous parameters before giving up.
    **ranges : (float, float)
        Overrides of :data:`DEFAULT_RANGES`, e.g. ``n_agents=(3, 5)``, ``t_final_s=(5, 20)``.

    Returns
    -------
    dict
        A scenario mapping (the schema of :mod:`mobius_formation.config.scenario`) with ``name``
        ``"random-<seed>"``; :func:`to_toml` writes it as a file.

    Raises
    ------
    ValueError
        An unknown range name, or an empty choice.
    RandomScenarioError
        No feasible draw in ``max_tries``.
    """
    from mobius_formation.analysis.feasibility import check_feasibility
    from mobius_formation.config.scenario import ScenarioError, scenario_from_dict, to_problem

    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    unknown = sorted(set(ranges) - set(DEFAULT_RANGES))
    if unknown:
        raise ValueError(f"unknown ranges {unknown}; known: {sorted(DEFAULT_RANGES)}")
    r = {**DEFAULT_RANGES, **ranges}
    rng = np.random.default_rng([int(seed), 27])
    cat = {
        "n": int(rng.integers(int(r["n_agents"][0]), int(r["n_agents"][1]) + 1)),
        "kind": _pick(rng, kinds),
        "pattern": _pick(rng, patterns),
        "root": _pick(rng, roots),
        "direction": _pick(rng, directions),
        "plane": _pick(rng, planes),
        "frame": _pick(rng, frames),
        "agents": _pick(rng, agent_forms),
    }
    last = ""
    for _ in range(max_tries):
        try:
            data = _draw(rng, int(seed), cat, r)
            problem = to_problem(scenario_from_dict(data))
        except (ScenarioError, ValueError) as exc:  # frame or draw outside the hypotheses
            last = str(exc)
            continue
        report = check_feasibility(problem)
        if report.ok:
            return data
        last = "; ".join(report.violations)
    raise RandomScenarioError(
        f"seed {seed}: no feasible scenario in {max_tries} draws for {cat} (last: {last})"
    )


def scenario_features(data: dict) -> dict:
    """The categorical features of a scenario mapping (for tallies of a campaign).

    Returns
    -------
    dict
        ``n``, ``kind``, ``pattern``, ``root``, ``direction``, ``plane``, ``frame``
        (``geofence``, ``keep_out_inside``, ``keep_out_outside``, ``concentric`` or
        ``polygon``), ``agents`` (``explicit`` or ``table``), ``noncirculant_balancing``.
    """
    from mobius_formation.model.geometry import Geometry

    g = data["geometry"]
    agents = data["agents"]
    n = agents["random"]["count"] if "random" in agents else len(agents["x"])
    if "fence_polygon" in g:
        frame = "polygon"
    else:
        geom = Geometry.from_circles(
            tuple(g.get("orbit_center", (0.0, 0.0))),
            g["orbit_radius"],
            tuple(g["fence_center"]),
            g["fence_radius"],
            g.get("root", "small"),
            g.get("direction", "ccw"),
        )
        frame = "concentric" if geom.concentric else geom.nesting
    return {
        "n": int(n),
        "kind": data["graph"]["kind"],
        "pattern": data["control"]["pattern"],
        "root": g.get("root", "small"),
        "direction": g.get("direction", "ccw"),
        "plane": data.get("simulation", {}).get("plane", "original"),
        "frame": frame,
        "agents": "table" if "random" in agents else "explicit",
        "noncirculant_balancing": bool(data["control"].get("allow_noncirculant_balancing", False)),
    }


# ---------------------------------------------------------------------------- TOML
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"not a finite number: {v!r}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # JSON's escapes are TOML's
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    ok = k and all(c.isalnum() or c in "_-" for c in k) and k.isascii()
    return k if ok else json.dumps(k)


def to_toml(data: dict) -> str:
    """A scenario mapping as TOML text: top-level keys first, then one table per nested
    mapping (``[geometry]``, ``[graph]``, ...), nested mappings inside those inline.

    Floats are written in ``repr`` form, so ``tomllib.loads(to_toml(d)) == d`` for the
    mappings :func:`random_scenario` returns.

    Parameters
    ----------
    data : dict
        Keys are strings; values booleans, integers, finite floats, strings, lists and
        mappings.

    Returns
    -------
    str
    """
    lines = [
        f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)
    ]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{_toml_key(k)}]")
            lines += [f"{_toml_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"
