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
from scipy.sparse.csgraph import connected_components, reverse_cuthill_mckee

__all__ = [
    "GraphError",
    "Graph",
    "MAX_EDGES",
    "ring",
    "complete",
    "path",
    "star",
    "circulant",
    "from_edges",
]

#: Largest number of undirected edges a graph may have (a complete graph on up to 4,472
#: agents).  Checked before anything is built: a complete graph on a million agents would
#: need 5e11 edges.
MAX_EDGES = 10_000_000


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

        ``L[j, k]`` must depend only on ``(k - j) mod n``: with unit weights, every agent has
        the same degree and the neighbour offsets ``(k - j) mod n`` of every agent ``j`` are
        those of agent 0.  (A graph that is circulant only after relabelling is reported as
        not circulant: relabel the agents.)  Sparse: ``O(|E| log deg)``.
        """
        deg = self.degrees
        if deg.size == 0 or not np.all(deg == deg[0]):
            return False
        d = int(deg[0])
        if d == 0:
            return True
        rows = np.repeat(np.arange(self.n, dtype=np.int64), d)
        offs = np.sort(((self.indices - rows) % self.n).reshape(self.n, d), axis=1)
        return bool(np.array_equal(offs, np.broadcast_to(offs[0], offs.shape)))

    def band_order(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Reverse Cuthill-McKee order of the agents, for banded factorisations (computed
        once per graph: ``auto``'s plan and the shared-step engine both ask; the arrays are
        shared, do not modify them).

        Returns
        -------
        perm : ndarray, shape (n,), int64
            Relabelling: new agent ``i`` is agent ``perm[i]``.
        indptr, indices : ndarray, int64
            The CSR neighbour lists in the new labels (sorted).
        b : int
            Half-bandwidth in agents: the largest ``|i - j|`` over the edges in the new
            labels.  The shared-step engines' Schur complement of the graph coupling is
            factorised in this band, ``O(n b^2)`` per factorisation: ``b = 2`` on a ring,
            8 on circulant {1, 2, 3} and 14 on {1..5} (of 300 agents), ``n - 2`` on a star.
        """
        cached = self.__dict__.get("_band_order")
        if cached is not None:
            return cached
        n = self.n
        adj = sp.csr_matrix((np.ones(self.indices.size), self.indices, self.indptr), shape=(n, n))
        perm = np.asarray(reverse_cuthill_mckee(adj, symmetric_mode=True), dtype=np.int64)
        a = adj[perm][:, perm].tocsr()
        a.sort_indices()
        rows = np.repeat(np.arange(n), np.diff(a.indptr))
        b = int(np.abs(rows - a.indices).max()) if a.indices.size else 0
        order = (
            perm,
            np.ascontiguousarray(a.indptr, dtype=np.int64),
            np.ascontiguousarray(a.indices, dtype=np.int64),
            b,
        )
        object.__setattr__(self, "_band_order", order)  # frozen dataclass: a cache, not state
        return order

    def laplacian_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``L`` in ascending order (dense; for analysis, not hot paths)."""
        return np.linalg.eigvalsh(self.laplacian.toarray())

    @property
    def lambda_max(self) -> float:
        """Largest Laplacian eigenvalue ``lambda_max`` (Lemma ``lem_critical_points``).

        For circulant graphs from the closed form ``lambda_l = sum_o (1 - cos(2 pi l o / n))``
        over the neighbour offsets ``o`` of agent 0 (``l = 0..n-1``, in blocks); otherwise
        by a dense eigensolver up to 2,000 agents and by sparse Lanczos (``eigsh``) above.
        """
        n = self.n
        if self.is_circulant():
            o = ((self.indices[self.indptr[0] : self.indptr[1]]) % n).astype(float)
            if o.size == 0:
                return 0.0
            best = 0.0
            block = max(1, 1_000_000 // o.size)
            for l0 in range(0, n, block):
                ell = np.arange(l0, min(n, l0 + block), dtype=float)
                lam = (1.0 - np.cos(2.0 * np.pi * np.outer(ell, o) / n)).sum(axis=1)
                best = max(best, float(lam.max()))
            return best
        if n <= 2000:
            return float(self.laplacian_eigenvalues()[-1])
        from scipy.sparse.linalg import eigsh

        # memory O(n + |E|) instead of the dense n x n matrix
        return float(eigsh(self.laplacian.astype(float), k=1, which="LA", tol=1e-12)[0][0])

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


def _from_pairs(n: int, j: np.ndarray, k: np.ndarray, kind: str) -> Graph:
    """Graph from valid index arrays (built by the constructors below; no self-loops)."""
    lo, hi = np.minimum(j, k).astype(np.int64), np.maximum(j, k).astype(np.int64)
    key = np.sort(lo * n + hi)
    key = key[np.concatenate([[True], key[1:] != key[:-1]])] if key.size else key
    return Graph(n, np.column_stack([key // n, key % n]).astype(np.int64), kind)


def _check_edges(n: int, count: int, kind: str) -> None:
    if count > MAX_EDGES:
        raise GraphError(
            f"a {kind} graph on {n} agents has {count:.3g} edges, above the supported "
            f"{MAX_EDGES:.3g} (graphs.MAX_EDGES); use a ring or a circulant graph with few offsets",
            "graph.kind",
        )


def ring(n: int) -> Graph:
    """Ring ``0-1-...-(n-1)-0`` (circulant with offset 1; a path for ``n = 2``)."""
    n = _check_n(n, 2)
    return circulant(n, [1], kind="ring")


def complete(n: int) -> Graph:
    """Complete graph (circulant)."""
    n = _check_n(n, 2)
    _check_edges(n, n * (n - 1) // 2, "complete")
    j, k = np.triu_indices(n, 1)
    return _from_pairs(n, j, k, "complete")


def path(n: int) -> Graph:
    """Path ``0-1-...-(n-1)`` (not circulant for ``n > 2``)."""
    n = _check_n(n, 2)
    k = np.arange(n - 1)
    return _from_pairs(n, k, k + 1, "path")


def star(n: int) -> Graph:
    """Star with hub 0 (not circulant for ``n > 3``)."""
    n = _check_n(n, 2)
    k = np.arange(1, n)
    return _from_pairs(n, np.zeros_like(k), k, "star")


def circulant(n: int, offsets: Sequence[int], kind: str = "circulant") -> Graph:
    """Circulant graph: ``k`` is joined to ``k +- o (mod n)`` for every offset ``o``.

    Raises
    ------
    GraphError
        If an offset is not an integer in ``1..n-1`` (field ``graph.offsets``), or the graph
        would have more than :data:`MAX_EDGES` edges.
    """
    n = _check_n(n, 2)
    offs = list(offsets)
    if not offs:
        raise GraphError("must list at least one offset", "graph.offsets")
    for i, o in enumerate(offs):
        if isinstance(o, bool) or int(o) != o or not (1 <= int(o) <= n - 1):
            raise GraphError(
                f"offset must be an integer in 1..{n - 1}, got {o!r}", f"graph.offsets[{i}]"
            )
    uniq = sorted({min(int(o), n - int(o)) for o in offs})
    _check_edges(n, n * len(uniq), kind)
    k = np.arange(n, dtype=np.int64)
    j = np.concatenate([k] * len(uniq))
    kk = np.concatenate([(k + o) % n for o in uniq])
    return _from_pairs(n, j, kk, kind)
