"""Interaction graphs: undirected, connected, optionally circulant (Section II-A).

A :class:`Graph` holds the edge list (0-based agents), the Laplacian ``L = B B^T`` as a sparse
CSR matrix and as CSR neighbour arrays, and answers the questions the theorems ask:
connected (Theorem 1 needs it), circulant (Theorem 1(b), balancing, needs it).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

__all__ = ["GraphError", "Graph", "ring", "complete", "path", "star", "circulant", "from_edges"]


class GraphError(ValueError):
    """Invalid interaction graph.  ``field`` names the scenario field."""

    def __init__(self, message: str, field: str = "graph"):
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class Graph:
    """Undirected interaction graph on ``n`` agents.

    Attributes
    ----------
    n : int
        Number of agents.
    edges : ndarray, shape (E, 2), int
        Undirected edges ``{j, k}`` with ``j < k``, sorted, unique.
    kind : str
        How it was built (``ring``, ``complete``, ``path``, ``star``, ``circulant``,
        ``edges``).
    laplacian : scipy.sparse.csr_array, shape (n, n)
        ``L = D - A`` (unit weights).
    indptr, indices : ndarray
        CSR neighbour lists: the neighbours of ``k`` are ``indices[indptr[k]:indptr[k+1]]``.
    """

    n: int
    edges: np.ndarray
    kind: str = "edges"
    laplacian: sp.csr_array = field(init=False, repr=False)
    indptr: np.ndarray = field(init=False, repr=False)
    indices: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n, e = self.n, self.edges
        rows = np.concatenate([e[:, 0], e[:, 1]])
        cols = np.concatenate([e[:, 1], e[:, 0]])
        adj = sp.csr_array((np.ones(rows.size), (rows, cols)), shape=(n, n))
        adj.sort_indices()
        deg = np.asarray(adj.sum(axis=1)).ravel()
        lap = (sp.diags_array(deg) - adj).tocsr()
        lap.sort_indices()
        object.__setattr__(self, "laplacian", lap)
        object.__setattr__(self, "indptr", adj.indptr.astype(np.int64))
        object.__setattr__(self, "indices", adj.indices.astype(np.int64))

    # ------------------------------------------------------------------ queries
    @property
    def num_edges(self) -> int:
        """``|E|``, the number of undirected edges."""
        return int(self.edges.shape[0])

    @property
    def degrees(self) -> np.ndarray:
        """Vertex degrees, shape (n,)."""
        return np.diff(self.indptr)

    def laplacian_times(self, c: np.ndarray) -> np.ndarray:
        """``L c`` for one instant (shape ``(n,)``) or time-major samples (``(T, n)``)."""
        return self.laplacian @ c if c.ndim == 1 else (self.laplacian @ c.T).T

    def is_connected(self) -> bool:
        """Whether the graph is connected (contains a spanning tree)."""
        if self.n == 1:
            return True
        ncomp, _ = connected_components(self.laplacian, directed=False)
        return ncomp == 1

    def components(self) -> list[list[int]]:
        """Connected components as sorted lists of agents."""
        _, labels = connected_components(self.laplacian, directed=False)
        return [sorted(np.flatnonzero(labels == c).tolist()) for c in np.unique(labels)]

    def is_circulant(self) -> bool:
        """Whether the Laplacian is a circulant matrix in this agent labelling.

        ``L[j, k]`` must depend only on ``(k - j) mod n``.  (A graph that is circulant only
        after relabelling is reported as not circulant: relabel the agents.)
        """
        lap = self.laplacian.toarray()
        first = lap[0]
        idx = (np.arange(self.n)[None, :] - np.arange(self.n)[:, None]) % self.n
        return bool(np.array_equal(lap, first[idx]))

    def laplacian_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``L`` in ascending order (dense; for analysis, not hot paths)."""
        return np.linalg.eigvalsh(self.laplacian.toarray())

    @property
    def lambda_max(self) -> float:
        """Largest Laplacian eigenvalue ``lambda_max`` (Lemma ``lem_critical_points``).

        For circulant graphs this is computed from the closed form
        ``lambda_l = sum_j c_j (1 - cos(2 pi l j / n))``; otherwise by a dense eigensolver.
        """
        if self.is_circulant():
            c = -self.laplacian.toarray()[0]
            c[0] = 0.0
            j = np.arange(self.n)
            lam = (c[None, :] * (1.0 - np.cos(2.0 * np.pi * np.outer(j, j) / self.n))).sum(1)
            return float(lam.max())
        return float(self.laplacian_eigenvalues()[-1])

    def summary(self) -> dict:
        """Plain-data description."""
        return {
            "kind": self.kind,
            "n": self.n,
            "num_edges": self.num_edges,
            "connected": self.is_connected(),
            "circulant": self.is_circulant(),
            "lambda_max": self.lambda_max,
            "edges": self.edges.tolist(),
        }


# ---------------------------------------------------------------------- constructors
def _check_n(n: int, minimum: int = 1) -> int:
    if isinstance(n, bool) or int(n) != n or n < minimum:
        raise GraphError(f"number of agents must be an integer >= {minimum}, got {n!r}", "agents")
    return int(n)


def from_edges(n: int, edges: Iterable[Sequence[int]], kind: str = "edges") -> Graph:
    """Graph from an explicit undirected edge list (0-based).

    Raises
    ------
    GraphError
        On self-loops, out-of-range agents or malformed pairs (naming ``graph.edges[i]``).
        Duplicate edges (either orientation) are merged.
    """
    n = _check_n(n)
    pairs = []
    for i, e in enumerate(edges):
        try:
            j, k = (int(x) for x in e)
        except (TypeError, ValueError) as exc:
            raise GraphError(
                f"must be a pair of agent indices, got {e!r}", f"graph.edges[{i}]"
            ) from exc
        if any(x != int(x) for x in e):
            raise GraphError(f"agent indices must be integers, got {e!r}", f"graph.edges[{i}]")
        if not (0 <= j < n and 0 <= k < n):
            raise GraphError(f"agent index out of range 0..{n - 1}: {e!r}", f"graph.edges[{i}]")
        if j == k:
            raise GraphError(f"self-loop {e!r} is not allowed", f"graph.edges[{i}]")
        pairs.append((min(j, k), max(j, k)))
    arr = np.array(sorted(set(pairs)), dtype=np.int64).reshape(-1, 2)
    return Graph(n, arr, kind)


def ring(n: int) -> Graph:
    """Ring ``0-1-...-(n-1)-0`` (circulant with offset 1; a path for ``n = 2``)."""
    n = _check_n(n, 2)
    return circulant(n, [1], kind="ring")


def complete(n: int) -> Graph:
    """Complete graph (circulant)."""
    n = _check_n(n, 2)
    j, k = np.triu_indices(n, 1)
    return from_edges(n, zip(j.tolist(), k.tolist(), strict=True), kind="complete")


def path(n: int) -> Graph:
    """Path ``0-1-...-(n-1)`` (not circulant for ``n > 2``)."""
    n = _check_n(n, 2)
    return from_edges(n, [(k, k + 1) for k in range(n - 1)], kind="path")


def star(n: int) -> Graph:
    """Star with hub 0 (not circulant for ``n > 3``)."""
    n = _check_n(n, 2)
    return from_edges(n, [(0, k) for k in range(1, n)], kind="star")


def circulant(n: int, offsets: Sequence[int], kind: str = "circulant") -> Graph:
    """Circulant graph: ``k`` is joined to ``k +- o (mod n)`` for every offset ``o``.

    Raises
    ------
    GraphError
        If an offset is not an integer in ``1..n-1`` (field ``graph.offsets``).
    """
    n = _check_n(n, 2)
    offs = list(offsets)
    if not offs:
        raise GraphError("must list at least one offset", "graph.offsets")
    edges = []
    for i, o in enumerate(offs):
        if isinstance(o, bool) or int(o) != o or not (1 <= int(o) <= n - 1):
            raise GraphError(
                f"offset must be an integer in 1..{n - 1}, got {o!r}", f"graph.offsets[{i}]"
            )
        edges += [(k, (k + int(o)) % n) for k in range(n)]
    return from_edges(n, edges, kind=kind)
