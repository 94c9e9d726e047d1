"""The engine panel's cases (issue 10 item 5): built once here, used by ``python -m bench
panel`` (and :func:`ring_with_chords` by ``scripts/bench_dense.py``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from mobius_formation import load_scenario
from mobius_formation.model.graphs import Graph, circulant, complete, from_edges, ring
from mobius_formation.model.problem import Problem, random_feasible_state


def _paper_sync() -> Problem:
    return load_scenario("paper-sync")


def _paper_balancing() -> Problem:
    return load_scenario("paper-balancing")


def _complete_12() -> Problem:
    """12 agents, complete graph, balancing, random feasible start, T = 800 s."""
    base = load_scenario("paper-balancing")
    init = random_feasible_state(base.geometry, base.gains, 12, seed=12)
    return Problem(
        base.geometry, complete(12), base.gains, init, "balancing", 800.0, 161, name="complete-12"
    )


def _circulant_40() -> Problem:
    """40 agents, circulant {1, 3}, balancing, kappa1 = 0.05, T = 400 s."""
    base = load_scenario("paper-balancing")
    gains = dataclasses.replace(base.gains, kappa1=0.05)
    init = random_feasible_state(base.geometry, gains, 40, seed=40)
    return Problem(
        base.geometry,
        circulant(40, [1, 3]),
        gains,
        init,
        "balancing",
        400.0,
        81,
        name="circulant-40",
    )


def _ring_24() -> Problem:
    """24 agents, ring, the paper's (synchronisation) gains, random feasible start, T = 120 s."""
    base = load_scenario("paper-sync")
    init = random_feasible_state(base.geometry, base.gains, 24, seed=24)
    return Problem(
        base.geometry, ring(24), base.gains, init, "synchronization", 120.0, 121, name="ring-24"
    )


def _ring(n: int) -> Callable[[], Problem]:
    def make() -> Problem:
        """Ring of ``n`` (swarm-ring-1000's recipe: paper-sync, 5 % errors), T = 100 s."""
        base = load_scenario("paper-sync")
        init = random_feasible_state(
            base.geometry, base.gains, n, seed=n, error_fraction=0.05, speed_fraction=0.05
        )
        return Problem(
            base.geometry, ring(n), base.gains, init, "synchronization", 100.0, 11, name=f"ring-{n}"
        )

    return make


def _circulant_300() -> Problem:
    """300 agents, circulant {1, ..., 5} (degree 10), swarm-ring-1000's recipe (paper-sync,
    5 % errors), T = 100 s: a denser graph, where the shared step's Schur complement widens."""
    base = load_scenario("paper-sync")
    init = random_feasible_state(
        base.geometry, base.gains, 300, seed=300, error_fraction=0.05, speed_fraction=0.05
    )
    return Problem(
        base.geometry,
        circulant(300, [1, 2, 3, 4, 5]),
        base.gains,
        init,
        "synchronization",
        100.0,
        11,
        name="circulant-300",
    )


def ring_with_chords(n: int, degree: float, seed: int) -> Graph:
    """A ring plus ``round(n (degree - 2) / 2)`` distinct random chords: connected, sparse
    (mean degree about ``degree``), without the circulants' band structure (its reverse
    Cuthill-McKee band is a third of ``n`` or more)."""
    if not (n >= 3 and 2.0 <= degree <= n - 1):  # also refuses NaN
        raise ValueError(f"degree: must be from 2 to n - 1 = {n - 1} (n >= 3), got {degree!r}")
    rng = np.random.default_rng(seed)
    edges = {(min(k, (k + 1) % n), max(k, (k + 1) % n)) for k in range(n)}
    target = len(edges) + int(round(n * (degree - 2.0) / 2.0))
    while len(edges) < target:
        a, b = sorted(int(x) for x in rng.integers(0, n, 2))
        if a != b:
            edges.add((a, b))
    return from_edges(n, sorted(edges), kind="random")


def _random_300() -> Problem:
    """300 agents, a ring plus random chords (mean degree 4, seed 300), swarm-ring-1000's
    recipe (paper-sync, 5 % errors), T = 100 s: sparse, but its band is wide (116 agents), so
    the shared step's Schur complement is expensive."""
    base = load_scenario("paper-sync")
    init = random_feasible_state(
        base.geometry, base.gains, 300, seed=300, error_fraction=0.05, speed_fraction=0.05
    )
    graph = ring_with_chords(300, 4.0, seed=300)
    return Problem(
        base.geometry, graph, base.gains, init, "synchronization", 100.0, 11, name="random-300"
    )


#: name -> builder of the panel's problems, in the order of the panel.
CASES: dict[str, Callable[[], Problem]] = {
    "paper-sync": _paper_sync,
    "paper-balancing": _paper_balancing,
    "complete-12": _complete_12,
    "circulant-40": _circulant_40,
    "ring-24": _ring_24,
    "circulant-300": _circulant_300,
    "random-300": _random_300,
    "ring-1000": _ring(1000),
    "ring-10000": _ring(10000),
}
