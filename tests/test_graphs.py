import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mobius_formation import graphs
from mobius_formation.graphs import GraphError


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
