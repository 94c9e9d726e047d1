"""Banded, dense and 4x4-block LU of :mod:`mobius_formation.sim.engines.compiled.linalg` against
``numpy.linalg.solve`` on random matrices (real and complex, random band widths)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mobius_formation.sim.engines.compiled.linalg import (
    band_width,
    lu4,
    lu_band,
    lu_dense,
    solve4,
    solve_band,
    solve_dense,
)


def _band_matrix(rng, m, kl, cplx):
    A = np.zeros((m, m), complex if cplx else float)
    for i in range(m):
        for j in range(max(0, i - kl), min(m, i + kl + 1)):
            A[i, j] = rng.standard_normal() + (1j * rng.standard_normal() if cplx else 0.0)
    return A


@settings(max_examples=40)
@given(
    seed=st.integers(0, 2**31 - 1),
    m=st.integers(1, 40),
    kl=st.integers(0, 12),
    cplx=st.booleans(),
)
def test_band_lu_solves_like_numpy(seed, m, kl, cplx):
    rng = np.random.default_rng(seed)
    kl = min(kl, max(m - 1, 0))
    A = _band_matrix(rng, m, kl, cplx)
    if np.linalg.cond(A) > 1e8:
        return
    ab = np.zeros((m, band_width(kl)), A.dtype)
    for i in range(m):
        for j in range(max(0, i - kl), min(m, i + kl + 1)):
            ab[i, j - i + kl] = A[i, j]
    piv = np.zeros(m, np.int64)
    lu_band(ab, piv, kl)
    b = rng.standard_normal(m).astype(A.dtype)
    x = b.copy()
    solve_band(ab, piv, kl, x)
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-8, atol=1e-10)


@settings(max_examples=20)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 24), cplx=st.booleans())
def test_dense_and_block_lu_solve_like_numpy(seed, m, cplx):
    rng = np.random.default_rng(seed)
    A = _band_matrix(rng, m, m, cplx) + 3.0 * np.eye(m)
    b = rng.standard_normal(m).astype(A.dtype)
    a = A.copy()
    piv = np.zeros(m, np.int64)
    lu_dense(a, piv)
    x = b.copy()
    solve_dense(a, piv, x)
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-11)
    A4 = A[:4, :4] if m >= 4 else np.eye(4, dtype=A.dtype) * 2.0
    a4 = A4.ravel().copy()
    p4 = np.zeros(4, np.int64)
    lu4(a4, p4)
    b4 = rng.standard_normal(4).astype(A.dtype)
    x4 = b4.copy()
    solve4(a4, p4, x4, 0)
    np.testing.assert_allclose(x4, np.linalg.solve(A4, b4), rtol=1e-9, atol=1e-11)
