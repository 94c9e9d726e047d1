import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobius_formation.model import graphs
from mobius_formation.model.graphs import (
    GraphError,
    circulant,
    complete,
    from_edges,
    path,
    ring,
    star,
)


def test_ring_laplacian_by_hand():
    L = graphs.ring(5).laplacian.toarray()
    expected = 2 * np.eye(5) - np.roll(np.eye(5), 1, axis=1) - np.roll(np.eye(5), -1, axis=1)
    assert np.array_equal(L, expected)


@pytest.mark.parametrize(
    "make,n,connected,circulant",
    [
        (graphs.ring, 5, True, True),
        (graphs.complete, 6, True, True),
        (graphs.path, 5, True, False),
        (graphs.star, 5, True, False),
        (lambda n: graphs.circulant(n, [1, 3]), 8, True, True),
        (lambda n: graphs.circulant(n, [2]), 6, False, True),
    ],
)
def test_kinds(make, n, connected, circulant):
    g = make(n)
    assert g.n == n
    L = g.laplacian.toarray()
    assert np.allclose(L, L.T) and np.allclose(L.sum(axis=1), 0)
    assert g.is_connected() is connected
    assert g.is_circulant() is circulant
    # L = B B^T with B the incidence matrix
    B = np.zeros((n, g.num_edges))
    for e, (j, k) in enumerate(g.edges):
        B[j, e], B[k, e] = 1, -1
    assert np.allclose(B @ B.T, L)


@given(st.integers(3, 30), st.lists(st.integers(1, 14), min_size=1, max_size=3))
def test_circulant_lambda_max_closed_form(n, offs):
    offs = sorted({o % n for o in offs if o % n})
    if not offs:
        return
    g = graphs.circulant(n, offs)
    assert g.is_circulant()
    assert g.lambda_max == pytest.approx(np.linalg.eigvalsh(g.laplacian.toarray())[-1], abs=1e-9)


def test_neighbour_csr():
    g = graphs.star(4)
    assert list(g.indices[g.indptr[0] : g.indptr[1]]) == [1, 2, 3]
    assert list(g.indices[g.indptr[2] : g.indptr[3]]) == [0]


def test_edges_and_errors():
    g = graphs.from_edges(3, [[0, 1], [1, 0], [2, 1]])
    assert g.edges.tolist() == [[0, 1], [1, 2]]
    with pytest.raises(GraphError, match=r"graph.edges\[0\]"):
        graphs.from_edges(3, [[0, 3]])
    with pytest.raises(GraphError, match="self-loop"):
        graphs.from_edges(3, [[1, 1]])
    with pytest.raises(GraphError, match=r"graph.offsets\[0\]"):
        graphs.circulant(5, [5])
    assert not graphs.from_edges(4, [[0, 1], [2, 3]]).is_connected()
    assert graphs.from_edges(4, [[0, 1], [2, 3]]).components() == [[0, 1], [2, 3]]


# ---------------------------------------------------------------------------- sparsity
@st.composite
def _graphs(draw):
    n = draw(st.integers(2, 12))
    if draw(st.booleans()):
        offs = draw(st.lists(st.integers(1, n - 1), min_size=1, max_size=3))
        g = circulant(n, offs)
        if draw(st.booleans()):  # relabel: circulant only up to a permutation
            perm = np.array(draw(st.permutations(range(n))))
            return from_edges(n, perm[g.edges].tolist())
        return g
    pairs = [(j, k) for j in range(n) for k in range(j + 1, n)]
    chosen = draw(st.lists(st.sampled_from(pairs), max_size=len(pairs), unique=True))
    return from_edges(n, chosen)


@given(_graphs())
@settings(max_examples=150)
def test_sparse_circulant_test_and_lambda_max_match_the_dense_definitions(g):
    lap = g.laplacian.toarray()
    idx = (np.arange(g.n)[None, :] - np.arange(g.n)[:, None]) % g.n
    assert g.is_circulant() == bool(np.array_equal(lap, lap[0][idx]))
    assert g.lambda_max == pytest.approx(np.linalg.eigvalsh(lap)[-1], abs=1e-9)


@given(_graphs())
@settings(max_examples=100)
def test_band_order_relabels_the_graph_and_measures_its_band(g):
    """``band_order``: a permutation; the relabelled CSR lists are the adjacency matrix
    permuted (dense ``P A P^T``); ``b`` is the largest label distance over the edges, computed
    here from the edge list and the inverse permutation."""
    perm, indptr, indices, b = g.band_order()
    assert sorted(perm.tolist()) == list(range(g.n))
    adj = np.zeros((g.n, g.n))
    adj[g.edges[:, 0], g.edges[:, 1]] = adj[g.edges[:, 1], g.edges[:, 0]] = 1.0
    relabelled = np.zeros((g.n, g.n))
    for i in range(g.n):
        relabelled[i, indices[indptr[i] : indptr[i + 1]]] = 1.0
        assert np.all(np.diff(indices[indptr[i] : indptr[i + 1]]) > 0)  # sorted
    np.testing.assert_array_equal(relabelled, adj[np.ix_(perm, perm)])
    inv = np.argsort(perm)
    dist = np.abs(inv[g.edges[:, 0]] - inv[g.edges[:, 1]])
    assert b == (int(dist.max()) if g.num_edges else 0)


def test_band_of_paths_rings_and_stars():
    # a path's band is 1 and a ring's 2 (the smallest possible for a cycle); a star's hub
    # neighbours everyone, so no order beats ceil((n - 1) / 2)
    assert path(500).band_order()[3] == 1
    assert ring(500).band_order()[3] == 2
    assert star(101).band_order()[3] >= 50


def test_large_graphs_are_never_dense(monkeypatch):
    import scipy.sparse as sparse

    def dense(*a, **k):  # pragma: no cover - reached only by a dense code path
        raise AssertionError("an N x N dense array was built")

    monkeypatch.setattr(sparse.csr_array, "toarray", dense)
    g = ring(200_000)
    assert g.is_circulant() and g.lambda_max == pytest.approx(4.0)
    c = circulant(100_000, [1, 3])
    assert c.is_circulant() and c.num_edges == 200_000
    # closed form for circulants: lambda_l = sum over offsets +-1, +-3 of 1 - cos(2 pi l o / n)
    ell = np.arange(100_000)
    expect = 2 * (1 - np.cos(2 * np.pi * ell / 1e5)) + 2 * (1 - np.cos(6 * np.pi * ell / 1e5))
    assert c.lambda_max == pytest.approx(expect.max(), rel=1e-12)
    assert not path(3000).is_circulant()


def test_lambda_max_of_a_large_star_by_lanczos():
    n = 5000  # above the dense limit: sparse eigsh; the star's spectrum is 0, 1 (n-2 times), n
    assert star(n).lambda_max == pytest.approx(float(n), rel=1e-10)


def test_too_many_edges_is_refused_before_building():
    from mobius_formation.model.graphs import MAX_EDGES

    with pytest.raises(GraphError, match=r"graph.kind: a complete graph on 1000000 agents"):
        complete(1_000_000)
    with pytest.raises(GraphError, match="MAX_EDGES"):
        circulant(MAX_EDGES, [1, 2])


def test_band_order_is_computed_once_per_graph():
    g = star(30)
    assert g.band_order() is g.band_order()  # auto's plan and the engine share one order
    assert "_band_order" not in repr(g)  # a cache, not a field
