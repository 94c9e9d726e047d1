"""A formation problem: geometry, graph, gains, initial state and horizon.

:class:`Problem` is what :func:`mobius_formation.simulate` consumes.  Build one in Python
directly, or from a scenario file with :func:`mobius_formation.config.scenario.load_scenario`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from mobius_formation.model.control import ControlLaw, Gains
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.graphs import Graph
from mobius_formation.model.planes import (
    normalised_to_physical_state,
    physical_to_normalised_state,
    to_original,
)
from mobius_formation.model.topology import ScheduleError, TopologySchedule

__all__ = [
    "InitialState",
    "Problem",
    "ProblemError",
    "random_feasible_state",
    "random_ring_problem",
    "offsets_in_start_order",
    "splay_harmonics",
    "segment_gains",
]

Pattern = Literal["balancing", "synchronization", "splay"]


def splay_harmonics(n: int) -> int:
    """``floor(N/2)`` (at least 1): the harmonics splay balancing cancels
    (:class:`~mobius_formation.model.control.Gains` ``harmonics``)."""
    return max(1, int(n) // 2)


def segment_gains(gains: Gains, pattern: str, n: int) -> Gains:
    """The gains on ``n`` agents: for splay balancing the harmonics follow the number of
    agents present (``floor(n/2)``, :func:`splay_harmonics`); every other pattern's gains do
    not depend on ``n``.  A topology segment and a live re-formed graph use it."""
    if pattern != "splay" or gains.harmonics == splay_harmonics(n):
        return gains
    from dataclasses import replace

    return replace(gains, harmonics=splay_harmonics(n))


def offsets_in_start_order(geometry: Geometry, x, y, phase_offsets) -> np.ndarray:
    """The phase offsets given to the robots in the cyclic order of their start positions.

    At offset synchronization's steady state ``E_k = 0`` (eq.
    ``error_transformed_plane``), so ``rho_k = sigma e^{i (gamma_k - pi/2)}``: robot ``k``
    sits at the transformed-plane orbit angle ``gamma_k - pi/2 = c + phi_k``, and the offsets
    set the order of the robots along the orbit.  Given by robot index, that order is
    unrelated to where the robots start, so most starts need robots to overtake one another
    on the way (the encounters a safety filter has to resolve).  This keeps the set of
    offsets and hands them out so that the robots' order along the orbit at the start,
    ``psi_k = arg rho_k(0)``, is the order of their slots; of the ``N`` cyclic rotations of
    that assignment it picks the one with the least circular spread of ``psi_k - phi_k``
    (the least phase travel to the pattern).  No robot has to pass another if each keeps its
    place; the phase dynamics do not promise that, so this is a heuristic (measured in
    bench/RESULTS.md, not proved).

    Parameters
    ----------
    geometry : Geometry
    x, y : array_like, shape (N,)
        Start positions [m].
    phase_offsets : array_like, shape (N,)
        The offsets ``phi_k`` [rad] (any order).

    Returns
    -------
    ndarray, shape (N,)
        ``phi`` permuted: entry ``k`` is robot ``k``'s offset.
    """
    phi = np.asarray(phase_offsets, dtype=float)
    p = np.asarray(x, dtype=float) + 1j * np.asarray(y, dtype=float)
    if phi.shape != p.shape or phi.ndim != 1:
        raise ValueError(f"phase_offsets: one per robot ({p.size}), got shape {phi.shape}")
    n = phi.size
    psi = np.angle(geometry.f(geometry.to_normalised(p)))
    robots = np.argsort(np.mod(psi, 2 * np.pi), kind="stable")
    slot_idx = np.argsort(np.mod(phi, 2 * np.pi), kind="stable")  # which offset each slot is
    slots = np.mod(phi, 2 * np.pi)[slot_idx]
    best, best_spread = None, np.inf
    for rot in range(n):
        take = np.roll(np.arange(n), -rot)
        d = psi[robots] - slots[take]
        z = np.exp(1j * d)
        spread = float(np.sum(np.abs(z - np.mean(z)) ** 2))  # circular spread of psi - phi
        if spread < best_spread - 1e-12:
            best, best_spread = take, spread
    out = np.empty(n)
    out[robots] = phi[slot_idx[best]]
    return out


class ProblemError(ValueError):
    """Invalid problem data; ``field`` names the offending scenario field."""

    def __init__(self, message: str, field: str):
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class InitialState:
    """Initial state in the physical frame: ``x, y`` [m], ``v`` [m/s], ``theta`` [rad],
    each shape ``(N,)``."""

    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    theta: np.ndarray

    def __post_init__(self) -> None:
        arrs = {}
        for name in ("x", "y", "v", "theta"):
            try:
                a = np.asarray(getattr(self, name), dtype=float).ravel()
            except (TypeError, ValueError) as exc:
                raise ProblemError(f"must be a list of numbers ({exc})", f"agents.{name}") from exc
            if not np.all(np.isfinite(a)):
                bad = int(np.flatnonzero(~np.isfinite(a))[0])
                raise ProblemError(f"entry {bad} is not finite ({a[bad]!r})", f"agents.{name}")
            arrs[name] = a
        n = {k: v.size for k, v in arrs.items()}
        if len(set(n.values())) != 1:
            raise ProblemError(f"x, y, v, theta must have the same length, got {n}", "agents")
        if arrs["x"].size == 0:
            raise ProblemError("at least one agent is needed", "agents")
        for k, v in arrs.items():
            object.__setattr__(self, k, v)

    @property
    def n(self) -> int:
        return int(self.x.size)


@dataclass(frozen=True)
class Problem:
    """Everything a simulation needs.

    Attributes
    ----------
    geometry, graph, gains : Geometry, Graph, Gains
    initial : InitialState
        Physical frame.
    pattern : {"balancing", "synchronization", "splay"}
        Requested phase pattern; must match the sign of ``gains.K``.  ``"splay"``: splay
        balancing (docs/spaced-targets.md), ``gains.harmonics`` must be
        :func:`splay_harmonics` of the number of agents (``1`` for the other patterns).
    t_final : float
        Horizon [s].
    samples : int
        Number of evenly spaced output times (both ends included).
    plane : {"original", "transformed"}
        Which model is integrated: the original plane under ``u, omega`` (the paper's way) or
        the transformed plane under ``nu, Omega``.
    allow_noncirculant_balancing : bool
        Balancing on a non-circulant graph is not covered by Theorem 1(b); it is refused
        unless this is ``True``.
    phase_offsets : ndarray (N,) or None
        Offset synchronization: constant offsets ``phi_k`` [rad] of the transformed-plane
        phases (:class:`~mobius_formation.model.control.ControlLaw`); ``None``: the paper.
    name : str
    source : dict or None
        The scenario as the user gave it (kept for provenance in results).
    schedule : TopologySchedule or None
        Dynamic topology (:mod:`mobius_formation.model.topology`): robots leave and join,
        links drop, at the schedule's switch times; ``None`` or no events: the paper's fixed
        graph.  Validated against the graph and horizon on construction.
    """

    geometry: Geometry
    graph: Graph
    gains: Gains
    initial: InitialState
    pattern: Pattern = "synchronization"
    t_final: float = 300.0
    samples: int = 3001
    plane: Literal["original", "transformed"] = "original"
    allow_noncirculant_balancing: bool = False
    phase_offsets: np.ndarray | None = field(default=None, compare=False)
    name: str = "unnamed"
    source: dict | None = field(default=None, repr=False, compare=False)
    schedule: TopologySchedule | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not (
            isinstance(self.t_final, int | float)
            and not isinstance(self.t_final, bool)
            and math.isfinite(self.t_final)
            and self.t_final > 0
        ):
            raise ProblemError(
                f"must be a finite number of seconds > 0, got {self.t_final!r}",
                "simulation.t_final",
            )
        if isinstance(self.samples, bool) or int(self.samples) != self.samples or self.samples < 2:
            raise ProblemError(
                f"must be an integer >= 2, got {self.samples!r}", "simulation.samples"
            )
        if self.plane not in ("original", "transformed"):
            raise ProblemError(
                f"must be 'original' or 'transformed', got {self.plane!r}", "simulation.plane"
            )
        if self.pattern not in ("balancing", "synchronization", "splay"):
            raise ProblemError(
                f"must be 'balancing', 'synchronization' or 'splay', got {self.pattern!r}",
                "control.pattern",
            )
        want = splay_harmonics(self.graph.n) if self.pattern == "splay" else 1
        if self.gains.harmonics != want:
            raise ProblemError(
                f"pattern {self.pattern!r} with {self.graph.n} agents acts on {want} phase "
                f"harmonic(s) (gains.harmonics = {want}), got gains.harmonics = "
                f"{self.gains.harmonics}",
                "control.pattern",
            )
        if self.phase_offsets is not None:
            if self.pattern != "synchronization":
                raise ProblemError(
                    "phase offsets act with synchronization (offset synchronization); "
                    f"the pattern is {self.pattern!r}",
                    "control.phase_offsets_deg",
                )
            self.law  # validates the offsets (length, finite)  # noqa: B018
        if self.initial.n != self.graph.n:
            raise ProblemError(
                f"the graph has {self.graph.n} agents but {self.initial.n} initial states were "
                "given",
                "agents",
            )

        if self.schedule is not None and self.schedule.events:
            if self.phase_offsets is not None:
                raise ProblemError(
                    "phase offsets are not supported with a topology schedule (events)",
                    "control.phase_offsets_deg",
                )
            try:
                self.schedule.validate(
                    self.graph,
                    float(self.t_final),
                    int(self.samples),
                    self.pattern,
                    self.allow_noncirculant_balancing,
                )
            except ScheduleError as exc:
                raise ProblemError(str(exc).split(": ", 1)[-1], exc.field) from None

    @property
    def n(self) -> int:
        return self.graph.n

    @property
    def dynamic(self) -> bool:
        """Whether the problem carries a schedule with at least one event."""
        return self.schedule is not None and bool(self.schedule.events)

    @property
    def law(self) -> ControlLaw:
        return ControlLaw(self.geometry, self.gains, self.graph, self.phase_offsets)

    def initial_normalised(self):
        """Initial ``(r, v, theta)`` in the normalised frame (``r`` complex)."""
        s = self.initial
        return physical_to_normalised_state(self.geometry, s.x, s.y, s.v, s.theta)

    def replace(self, **changes) -> Problem:
        """A copy with some fields changed (``dataclasses.replace``)."""
        import dataclasses

        return dataclasses.replace(self, **changes)


def random_feasible_state(
    geometry: Geometry,
    gains: Gains,
    count: int,
    seed: int | None = None,
    error_fraction: float = 0.6,
    speed_fraction: float = 0.6,
) -> InitialState:
    """Draw ``count`` initial states inside the feasible set ``W_delta`` of Theorem 1.

    Sampled in the transformed plane, where the set is explicit: ``E_k`` uniform in the disc
    ``|E| <= error_fraction * delta_T``, ``s~_k`` uniform in
    ``[-speed_fraction, speed_fraction] * min(delta_S, s_d)`` (so ``s_k > 0``) and ``gamma_k``
    uniform; then ``rho_k = E_k - i sigma e^{i gamma_k}`` and the state is mapped back with
    ``inverse_mobius_transformation`` and ``r_k_theta_k``.  Every draw is feasible; none is
    rejected.  Returns physical-frame states.
    """
    if not (0.0 < error_fraction < 1.0):
        raise ProblemError(
            f"must be in (0, 1), got {error_fraction!r}", "agents.random.error_fraction"
        )
    if not (0.0 < speed_fraction < 1.0):
        raise ProblemError(
            f"must be in (0, 1), got {speed_fraction!r}", "agents.random.speed_fraction"
        )
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise ProblemError(f"must be an integer >= 1, got {count!r}", "agents.random.count")
    if seed is not None and (
        isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0
    ):
        raise ProblemError(
            f"must be a non-negative integer (or omitted), got {seed!r}", "agents.random.seed"
        )
    rng = np.random.default_rng(seed)
    rad = error_fraction * geometry.delta_T * np.sqrt(rng.uniform(size=count))
    E = rad * np.exp(1j * rng.uniform(0, 2 * np.pi, size=count))
    gamma = rng.uniform(-np.pi, np.pi, size=count)
    s = gains.s_d + speed_fraction * min(gains.delta_S, gains.s_d) * rng.uniform(-1, 1, size=count)
    rho = E - 1j * geometry.sigma * np.exp(1j * gamma)
    r, v, theta = to_original(geometry, rho, s, gamma)
    x, y, vp, thp = normalised_to_physical_state(geometry, r, v, theta)
    thp = np.angle(np.exp(1j * thp))
    return InitialState(x, y, vp, thp)


def random_ring_problem(seed: int, t_final: float = 120.0, samples: int = 1201) -> Problem:
    """A random feasible scenario (the random set of ``docs/baselines.md``).

    Geofence geometry drawn from ``seed`` (desired radius ``r_d`` in [0.5, 3] m, geofence
    centre offset ``lambda r_d`` with ``lambda`` in [0.05, 0.8], geofence radius
    ``mu r_d`` with ``mu - 1 - lambda`` in [0.15, 1.5], so the desired orbit lies inside), 3-6
    agents on a ring graph, synchronization or balancing (``K = -+0.04``), the paper's other
    gains, initial states from :func:`random_feasible_state` (inside ``W_delta``).

    Parameters
    ----------
    seed : int
        Seed of every draw (``numpy.random.default_rng``).
    t_final : float
        Horizon [s].
    samples : int
        Number of output samples.
    """
    from mobius_formation.model import graphs

    rng = np.random.default_rng(seed)
    r_d = float(rng.uniform(0.5, 3.0))
    lam = float(rng.uniform(0.05, 0.8))
    mu = 1.0 + lam + float(rng.uniform(0.15, 1.5))
    phi = float(rng.uniform(-np.pi, np.pi))
    c_d = complex(*rng.uniform(-2, 2, 2))
    geom = Geometry.from_circles(c_d, r_d, c_d + lam * r_d * np.exp(1j * phi), mu * r_d)
    n = int(rng.integers(3, 7))
    sync = bool(rng.integers(0, 2))
    gains = Gains(0.06, 0.06, 0.004, 10.0, -0.04 if sync else 0.04)
    return Problem(
        geom,
        graphs.ring(n),
        gains,
        random_feasible_state(geom, gains, n, seed=seed),
        pattern="synchronization" if sync else "balancing",
        t_final=t_final,
        samples=samples,
        name=f"random-{seed}",
    )
