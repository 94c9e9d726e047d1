"""Robot-robot separation: the closest pair of agents over samples, and the steady-state
spacing a target pattern implies.

The theorems keep every agent's *centre* inside the geofence; nothing in them keeps two
agents apart.  Synchronization on one orbit drives every agent to one point (at convergence
``E_k = 0`` fixes each agent's transformed-plane position by its heading,
``rho_k = -i sigma e^{i gamma_k}``, so equal headings mean the same point), and balancing
cancels only the first phase harmonic (``sum_k e^{i gamma_k} = 0``), which coincident
clusters satisfy too for ``N >= 4``.  Two bodies of radius ``a`` touch when their centres are
closer than ``2 a``; the *body gap* is ``distance - 2 a``.

* :func:`min_pair_distance` -- per sample, the smallest centre distance and its pair;
* :func:`closest_pair` -- the overall minimum over samples, with its time and pair;
* :func:`splay_spacing` -- the smallest spacing of evenly spaced phases on the orbit, in
  metres of the original plane, over a full rotation of the formation;
* :func:`steady_state_spacing` -- what the target pattern guarantees at steady state, and
  :func:`separation_verdict` -- that against a body radius.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from mobius_formation.model.geometry import Geometry

__all__ = [
    "SEPARATION_MARGIN_M",
    "PairDistances",
    "ClosestPair",
    "SteadyStateSpacing",
    "min_pair_distance",
    "closest_pair",
    "splay_positions",
    "splay_spacing",
    "steady_state_spacing",
    "formation_positions",
    "offset_spacing",
    "separation_verdict",
    "contact_distance",
]

#: Clearance [m] asked for beyond body contact (``2 radius``) at steady state by ``check``.
SEPARATION_MARGIN_M = 0.02

# pair distances evaluated per block of samples: bounds the temporary (block, N (N-1) / 2)
_BLOCK_ELEMENTS = 1 << 21


@dataclass(frozen=True)
class PairDistances:
    """Per-sample closest pair (:func:`min_pair_distance`).

    Attributes
    ----------
    distance_m : ndarray, shape ``(...)``
        Smallest centre distance over all pairs [m] (``+inf`` with fewer than two agents or
        no finite pair).
    i, j : ndarray of int, shape ``(...)``
        The pair (``i < j``, 0-based); ``-1`` where there is none.
    """

    distance_m: np.ndarray
    i: np.ndarray
    j: np.ndarray


@dataclass(frozen=True)
class ClosestPair:
    """The closest approach of two agents over a run (:func:`closest_pair`).

    Attributes
    ----------
    distance_m : float
        Smallest centre distance [m]; ``+inf`` with fewer than two agents.
    time : float or None
        When it occurred [s]; ``None`` with fewer than two agents.
    pair : tuple of int or None
        The two agents ``(i, j)``, ``i < j``, 0-based; ``None`` with fewer than two agents.
    """

    distance_m: float = math.inf
    time: float | None = None
    pair: tuple[int, int] | None = None

    def gap_m(self, radius_m: float) -> float:
        """Body gap [m]: ``distance_m - 2 radius_m`` (negative: the bodies overlap)."""
        return self.distance_m - 2.0 * radius_m


def _complex_positions(positions, y=None) -> np.ndarray:
    if y is None:
        p = np.asarray(positions)
        if not np.iscomplexobj(p):
            raise TypeError("positions: give complex positions x + i y, or x and y as two arrays")
        return p.astype(complex, copy=False)
    x = np.asarray(positions, dtype=float)
    yy = np.asarray(y, dtype=float)
    if x.shape != yy.shape:
        raise ValueError(f"positions: x has shape {x.shape} but y has shape {yy.shape}")
    return x + 1j * yy


@functools.lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n, 1)``, cached (the sampled loop asks at every substep)."""
    ii, jj = np.triu_indices(n, 1)
    ii.flags.writeable = False
    jj.flags.writeable = False
    return ii, jj


def contact_distance(radius_m: float) -> float:
    """Centre distance [m] at which two bodies of radius ``radius_m`` [m] touch: ``2 radius``."""
    return 2.0 * float(radius_m)


def min_pair_distance(positions: np.ndarray, y: np.ndarray | None = None) -> PairDistances:
    """Smallest pairwise centre distance at each sample, and its pair.

    Parameters
    ----------
    positions : ndarray, shape ``(..., N)``
        Agent positions [m]: complex ``x + i y``, or the ``x`` coordinates when ``y`` is given.
        The last axis is the agent; any leading axes (time, batch) are kept.
    y : ndarray, shape ``(..., N)``, or None
        The ``y`` coordinates [m] when ``positions`` holds ``x``.

    Returns
    -------
    PairDistances
        ``distance_m``, ``i``, ``j`` of shape ``(...)``.  Pairs with a non-finite position
        (e.g. samples after a batch run stopped) are ignored; a sample with no finite pair
        has distance ``+inf`` and pair ``(-1, -1)``.
    """
    p = _complex_positions(positions, y)
    if p.ndim == 0:
        raise ValueError("positions: need an agent axis (shape (..., N))")
    lead, n = p.shape[:-1], p.shape[-1]
    if n < 2:
        return PairDistances(
            np.full(lead, np.inf), np.full(lead, -1, dtype=np.int64), np.full(lead, -1, np.int64)
        )
    ii, jj = _pairs(n)
    flat = p.reshape(-1, n)
    rows = flat.shape[0]
    dist = np.empty(rows)
    arg = np.empty(rows, dtype=np.int64)
    block = max(1, _BLOCK_ELEMENTS // ii.size)
    for s in range(0, rows, block):
        blk = flat[s : s + block]
        d = np.abs(blk[:, ii] - blk[:, jj])
        d = np.where(np.isfinite(d), d, np.inf)
        k = np.argmin(d, axis=1)
        arg[s : s + block] = k
        dist[s : s + block] = d[np.arange(d.shape[0]), k]
    none = ~np.isfinite(dist)
    i = np.where(none, -1, ii[arg])
    j = np.where(none, -1, jj[arg])
    return PairDistances(dist.reshape(lead), i.reshape(lead), j.reshape(lead))


def closest_pair(t: np.ndarray, positions: np.ndarray, y: np.ndarray | None = None) -> ClosestPair:
    """The closest approach of two agents over samples.

    Parameters
    ----------
    t : ndarray, shape ``(T,)``
        Sample times [s].
    positions : ndarray, shape ``(T, N)``
        Complex positions [m], or ``x`` [m] with ``y`` given.
    y : ndarray, shape ``(T, N)``, or None

    Returns
    -------
    ClosestPair
        The first sample attaining the minimum; ``ClosestPair()`` (``+inf``, ``None``,
        ``None``) with fewer than two agents, no samples, or no finite pair.
    """
    t = np.asarray(t, dtype=float)
    per = min_pair_distance(positions, y)
    d = np.atleast_1d(per.distance_m)
    if d.ndim != 1 or d.shape[0] != t.shape[0]:
        raise ValueError(
            f"positions: expected shape (T, N) with T = {t.shape[0]} samples, got "
            f"{np.shape(positions)}"
        )
    if d.size == 0 or not np.isfinite(d).any():
        return ClosestPair()
    k = int(np.argmin(d))
    i, j = int(np.atleast_1d(per.i)[k]), int(np.atleast_1d(per.j)[k])
    return ClosestPair(float(d[k]), float(t[k]), (i, j))


# ------------------------------------------------------------------- steady state
def formation_positions(
    geom: Geometry, phases: np.ndarray, rotation: np.ndarray | float = 0.0
) -> np.ndarray:
    """Physical steady-state positions of agents at transformed-plane phases ``phases`` (N,)
    [rad] on the orbit, the formation turned by ``rotation``: ``rho_k = -i sigma
    e^{i (rotation + phases_k)}`` (``E_k = 0``) mapped back through ``f^{-1}`` to metres.
    Shapes as :func:`splay_positions` (which is this with ``phases = 2 pi k / n``)."""
    phi = np.asarray(rotation, dtype=float)
    gamma = phi[..., None] + np.asarray(phases, dtype=float)
    rho = -1j * geom.sigma * np.exp(1j * gamma)
    return geom.to_physical(geom.f_inv(rho))


def offset_spacing(geom: Geometry, phases: np.ndarray, samples: int = 720) -> float:
    """Smallest pairwise distance [m] of offset synchronization's steady state (agents at the
    transformed-plane phase offsets ``phases`` (N,) [rad]) over a full turn of the formation
    (``samples`` angles in ``[0, 2 pi)``: the Möbius map makes the gaps vary as it turns)."""
    phases = np.asarray(phases, dtype=float)
    if phases.size < 2:
        return math.inf
    if samples < 1:
        raise ValueError(f"samples: must be >= 1, got {samples}")
    rot = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    return float(np.min(min_pair_distance(formation_positions(geom, phases, rot)).distance_m))


def splay_positions(geom: Geometry, n: int, rotation: np.ndarray | float = 0.0) -> np.ndarray:
    """Physical steady-state positions of ``n`` evenly spaced phases on the orbit.

    At convergence ``E_k = 0`` puts agent ``k`` at ``rho_k = -i sigma e^{i gamma_k}`` in the
    transformed plane; with ``gamma_k = phi + 2 pi k / n`` these points are mapped back
    through ``f^{-1}`` and the normalised frame to metres.

    Parameters
    ----------
    geom : Geometry
    n : int
        Number of agents.
    rotation : float or ndarray, shape ``(M,)``
        Common rotation ``phi`` of the formation [rad].

    Returns
    -------
    ndarray, complex, shape ``(M, n)`` (``(n,)`` for a scalar ``rotation``)
        Positions ``x + i y`` [m], physical frame.
    """
    return formation_positions(geom, 2.0 * np.pi * np.arange(n) / n, rotation)


def splay_spacing(geom: Geometry, n: int, samples: int = 720) -> float:
    """Smallest pairwise distance [m] of evenly spaced phases on the orbit, over a rotation.

    The formation of :func:`splay_positions` is rotated by ``phi`` through one period of its
    configurations (``[0, 2 pi / n)``: a rotation by ``2 pi / n`` only relabels the agents,
    so this covers a full turn) at ``samples`` evenly spaced angles, and the smallest centre
    distance over all of them is returned.  In the concentric case it is ``2 r_d sin(pi/n)``
    at every angle; otherwise the Möbius map bunches the agents on the side of the orbit
    nearest the fence.

    Parameters
    ----------
    geom : Geometry
    n : int
        Number of agents (``+inf`` for ``n < 2``).
    samples : int
        Rotation angles sampled.

    Returns
    -------
    float
        Metres.
    """
    if n < 2:
        return math.inf
    if samples < 1:
        raise ValueError(f"samples: must be >= 1, got {samples}")
    phi = np.linspace(0.0, 2.0 * np.pi / n, samples, endpoint=False)
    return float(np.min(min_pair_distance(splay_positions(geom, n, phi)).distance_m))


@dataclass(frozen=True)
class SteadyStateSpacing:
    """What the target pattern implies for the robots' spacing at steady state.

    Attributes
    ----------
    pattern : str
        ``"synchronization"``, ``"balancing"`` or ``"splay"``.
    n : int
    guaranteed_m : float
        Lower bound on the steady-state pairwise centre distance that the pattern guarantees
        [m]: 0 for synchronization (one point) and for balancing with ``n >= 4`` (coincident
        clusters are balanced too), the splay spacing for balancing with ``n = 2, 3`` (the
        only balanced states), ``+inf`` for one agent.
    splay_m : float or None
        Smallest spacing of evenly spaced phases [m] (:func:`splay_spacing`); ``None`` for
        synchronization.
    collapses : bool
        The guaranteed steady state puts every agent at one point (synchronization, ``n >= 2``).
    explanation : str
        One sentence: why ``guaranteed_m`` is what it is.
    """

    pattern: str
    n: int
    guaranteed_m: float
    splay_m: float | None
    collapses: bool
    explanation: str

    def summary(self) -> dict:
        """Plain data."""
        return {
            "pattern": self.pattern,
            "n": self.n,
            "guaranteed_m": self.guaranteed_m,
            "splay_m": self.splay_m,
            "collapses": self.collapses,
            "explanation": self.explanation,
        }


def steady_state_spacing(
    geom: Geometry, n: int, pattern: str, samples: int = 720, phase_offsets=None, graph=None
) -> SteadyStateSpacing:
    """The steady-state spacing the target ``pattern`` implies on ``geom``'s orbit.

    Parameters
    ----------
    geom : Geometry
    n : int
        Number of agents.
    pattern : {"synchronization", "balancing", "splay"}
        ``"splay"``: splay balancing, whose steady state is evenly spaced phases, spacing
        :func:`splay_spacing` (on a concentric orbit of radius ``r``: ``2 r sin(pi/N)``).
    samples : int
        Rotation angles for :func:`splay_spacing`.
    phase_offsets : ndarray (N,) or None
        Offset synchronization's ``phi_k`` [rad]: the steady state keeps these gaps
        (:func:`offset_spacing`, docs/spaced-targets.md).
    graph : Graph or None
        Splay balancing's interaction graph: only on the complete graph is the evenly spaced
        state ``V``'s global minimum; on any other graph (or ``None``) the spacing is not
        guaranteed (``guaranteed_m = 0``; ``splay_m`` is what evenly spaced phases give).

    Returns
    -------
    SteadyStateSpacing
    """
    if pattern not in ("synchronization", "balancing", "splay"):
        raise ValueError(
            f"pattern: must be 'synchronization', 'balancing' or 'splay', got {pattern!r}"
        )
    if n < 2:
        return SteadyStateSpacing(pattern, n, math.inf, None, False, "one agent: no pair")
    if pattern == "synchronization" and phase_offsets is not None:
        d = offset_spacing(geom, phase_offsets, samples)
        return SteadyStateSpacing(
            pattern,
            n,
            d,
            None,
            d == 0.0,
            "offset synchronization: the robots keep the offsets' gaps on the orbit; the "
            f"smallest steady-state distance over a full turn of the formation is {d:.4g} m",
        )
    if pattern == "synchronization":
        return SteadyStateSpacing(
            pattern,
            n,
            0.0,
            None,
            True,
            "synchronization: all robots converge to one point (equal headings on one orbit "
            "give the same position, rho_k = -i sigma e^{i gamma_k})",
        )
    splay = splay_spacing(geom, n, samples)
    if pattern == "splay":
        if graph is not None and graph.num_edges == n * (n - 1) // 2:
            return SteadyStateSpacing(
                pattern,
                n,
                splay,
                splay,
                False,
                f"splay balancing on the complete graph: evenly spaced phases (every harmonic "
                f"m = 1..{max(1, n // 2)} cancelled) are V's global minimum, steady-state "
                f"spacing {splay:.4g} m (docs/spaced-targets.md)",
            )
        return SteadyStateSpacing(
            pattern,
            n,
            0.0,
            splay,
            False,
            "splay balancing on a graph that is not complete: the evenly spaced state is an "
            "equilibrium, but other stable states are not excluded (measured on some circulant "
            "graphs, docs/spaced-targets.md; steady-state spacing lower bound 0 m); evenly "
            f"spaced phases would be {splay:.4g} m apart",
        )
    if n <= 3:
        return SteadyStateSpacing(
            pattern,
            n,
            splay,
            splay,
            False,
            f"balancing with {n} robots: the only balanced state is evenly spaced phases "
            f"(splay), steady-state spacing {splay:.4g} m",
        )
    return SteadyStateSpacing(
        pattern,
        n,
        0.0,
        splay,
        False,
        f"balancing guarantees only the first harmonic (|sum e^(i gamma_k)| = 0), which "
        f"coincident clusters of {n} robots satisfy too (steady-state spacing lower bound 0 m); "
        f"evenly spaced phases would be {splay:.4g} m apart",
    )


def separation_verdict(
    spacing: SteadyStateSpacing, radius_m: float, margin_m: float = SEPARATION_MARGIN_M
) -> tuple[str, str]:
    """The steady-state spacing against two bodies of radius ``radius_m`` [m] plus a margin.

    Parameters
    ----------
    spacing : SteadyStateSpacing
    radius_m : float
        Body radius [m].
    margin_m : float
        Clearance asked for beyond contact [m].

    Returns
    -------
    verdict : {"ok", "warn", "collide"}
        ``"collide"`` when the steady state the pattern fixes (synchronization; balancing
        with ``n <= 3``) brings centres closer than ``2 radius_m + margin_m``, or when even
        evenly spaced phases would (balancing, ``n >= 4``); ``"warn"`` for balancing with
        ``n >= 4`` otherwise (clusters are possible, the start decides); else ``"ok"``.
        Splay balancing: ``"collide"`` when evenly spaced phases bring two centres closer
        than that, ``"warn"`` on a graph that is not complete (not guaranteed), else ``"ok"``.
        Offset synchronization: ``"collide"`` when its offsets' steady state brings two
        centres closer than that, else ``"ok"``.
    message : str
        One line for ``check``.
    """
    need = contact_distance(radius_m) + margin_m
    s = spacing
    if s.n < 2:
        return "ok", "one robot: no separation to keep"
    limit = f"2*radius + margin = {need:.4g} m"
    if s.pattern == "synchronization" and not s.collapses:  # offset synchronization
        if s.guaranteed_m < need:
            return "collide", (
                f"offset synchronization: the offsets put two robots {s.guaranteed_m:.4g} m "
                f"apart at the closest (< {limit}): the robots will collide"
            )
        return "ok", (
            f"offset synchronization: steady-state spacing {s.guaranteed_m:.4g} m >= {limit} "
            "(the transient is not covered: see the separation in `run` and `preflight`)"
        )
    if s.collapses:
        return "collide", (
            f"synchronization: all robots converge to one point (steady-state spacing 0 m < "
            f"{limit}): the robots will collide"
        )
    if s.pattern == "splay":
        splay = s.splay_m if s.splay_m is not None else math.inf
        if splay < need:
            return "collide", (
                f"splay balancing: evenly spaced phases put two robots {splay:.4g} m "
                f"apart at the closest (< {limit}): the robots will collide"
            )
        if s.guaranteed_m < need:
            return "warn", (
                f"splay balancing: evenly spaced phases would be {splay:.4g} m apart (>= "
                f"{limit}), but on this graph they are not guaranteed (only the complete "
                "graph makes them V's global minimum): see the separation in `run` and "
                "`preflight`"
            )
        return "ok", (
            f"splay balancing: evenly spaced phases, steady-state spacing "
            f"{s.guaranteed_m:.4g} m >= {limit} (the transient is not covered: see the "
            "separation in `run` and `preflight`)"
        )
    if s.n <= 3:
        if s.guaranteed_m < need:
            return "collide", (
                f"balancing with {s.n} robots: evenly spaced phases are {s.guaranteed_m:.4g} m "
                f"apart at the closest (< {limit}): the robots will collide"
            )
        return "ok", (
            f"balancing with {s.n} robots: evenly spaced phases, steady-state spacing "
            f"{s.guaranteed_m:.4g} m >= {limit}"
        )
    splay = s.splay_m if s.splay_m is not None else math.inf
    if splay < need:
        return "collide", (
            f"balancing with {s.n} robots: even evenly spaced phases are only {splay:.4g} m "
            f"apart at the closest (< {limit}): the robots will collide"
        )
    return "warn", (
        f"balancing with {s.n} robots guarantees only |sum e^(i gamma_k)| = 0: coincident "
        f"clusters are balanced too (steady-state spacing lower bound 0 m < {limit}); evenly "
        f"spaced phases would be {splay:.4g} m apart. Whether the robots collide depends on "
        "the start: see the separation in `run` and `preflight`"
    )
