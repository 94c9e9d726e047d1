"""Small LU factorisations for the Newton matrices of the compiled Radau steps (numba).

``lu4``/``solve4``: one 4x4 block (an agent's own block), row-major in a (16,) array;
``lu_dense``/``solve_dense``: a full (m, m) matrix.  All with partial pivoting, real or
complex (numba compiles one version per dtype).
"""

from __future__ import annotations

from numba import njit

_J = dict(cache=True, nogil=True, error_model="numpy")


@njit(inline="always", **_J)
def lu4(a, piv):
    """In-place LU with partial pivoting of a 4x4 row-major matrix ``a`` (16,)."""
    for c in range(4):
        p = c
        big = abs(a[4 * c + c])
        for r in range(c + 1, 4):
            val = abs(a[4 * r + c])
            if val > big:
                big = val
                p = r
        piv[c] = p
        if p != c:
            for j in range(4):
                tmp = a[4 * c + j]
                a[4 * c + j] = a[4 * p + j]
                a[4 * p + j] = tmp
        d = a[4 * c + c]
        for r in range(c + 1, 4):
            lf = a[4 * r + c] / d
            a[4 * r + c] = lf
            for j in range(c + 1, 4):
                a[4 * r + j] -= lf * a[4 * c + j]


@njit(inline="always", **_J)
def solve4(a, piv, b, o):
    """Solve in place ``b[o:o+4]`` with the LU of :func:`lu4`."""
    for c in range(4):
        p = piv[c]
        if p != c:
            tmp = b[o + c]
            b[o + c] = b[o + p]
            b[o + p] = tmp
    for r in range(1, 4):
        acc = b[o + r]
        for j in range(r):
            acc -= a[4 * r + j] * b[o + j]
        b[o + r] = acc
    for r in range(3, -1, -1):
        acc = b[o + r]
        for j in range(r + 1, 4):
            acc -= a[4 * r + j] * b[o + j]
        b[o + r] = acc / a[4 * r + r]


@njit(**_J)
def lu_dense(a, piv):
    """In-place LU with partial pivoting (``a`` (m, m), real or complex)."""
    m = a.shape[0]
    for c in range(m):
        p = c
        big = abs(a[c, c])
        for r in range(c + 1, m):
            val = abs(a[r, c])
            if val > big:
                big = val
                p = r
        piv[c] = p
        if p != c:
            for j in range(m):
                tmp = a[c, j]
                a[c, j] = a[p, j]
                a[p, j] = tmp
        d = a[c, c]
        if d == 0.0:
            continue
        for r in range(c + 1, m):
            lf = a[r, c] / d
            a[r, c] = lf
            if lf != 0.0:
                for j in range(c + 1, m):
                    a[r, j] -= lf * a[c, j]


@njit(**_J)
def solve_dense(a, piv, b):
    """Solve in place ``b`` with the LU of :func:`lu_dense`."""
    m = a.shape[0]
    for c in range(m):
        p = piv[c]
        if p != c:
            tmp = b[c]
            b[c] = b[p]
            b[p] = tmp
    for r in range(1, m):
        acc = b[r]
        for j in range(r):
            acc -= a[r, j] * b[j]
        b[r] = acc
    for r in range(m - 1, -1, -1):
        acc = b[r]
        for j in range(r + 1, m):
            acc -= a[r, j] * b[j]
        b[r] = acc / a[r, r]


# ---------------------------------------------------------------------------- banded LU
# A band matrix with ``kl`` sub- and ``kl`` super-diagonals is stored row-major as
# ``a[i, j - i + kl]`` in an (m, 3 kl + 1) array: the extra ``kl`` columns on the right hold
# the fill that partial pivoting adds to U (LAPACK's ``gbtrf`` layout, by rows).


def band_width(kl: int) -> int:
    """Columns of the band storage for ``kl`` sub-/super-diagonals (room for the fill)."""
    return 3 * kl + 1


@njit(**_J)
def lu_band(a, piv, kl):
    """In-place LU with partial pivoting of a band matrix (storage above; real or complex).

    Cost ``O(m kl^2)``.  Row interchanges are applied to the trailing columns only, so the
    solve (:func:`solve_band`) applies them step by step (as LAPACK's ``gbtrs``)."""
    m = a.shape[0]
    for c in range(m):
        rlast = min(m - 1, c + kl)
        jlast = min(m - 1, c + 2 * kl)
        p = c
        big = abs(a[c, kl])
        for r in range(c + 1, rlast + 1):
            val = abs(a[r, c - r + kl])
            if val > big:
                big = val
                p = r
        piv[c] = p
        if p != c:
            for j in range(c, jlast + 1):
                tmp = a[c, j - c + kl]
                a[c, j - c + kl] = a[p, j - p + kl]
                a[p, j - p + kl] = tmp
        d = a[c, kl]
        if d == 0.0:
            continue
        for r in range(c + 1, rlast + 1):
            lf = a[r, c - r + kl] / d
            a[r, c - r + kl] = lf
            if lf != 0.0:
                for j in range(c + 1, jlast + 1):
                    a[r, j - r + kl] -= lf * a[c, j - c + kl]


@njit(**_J)
def solve_band(a, piv, kl, b):
    """Solve in place ``b`` with the LU of :func:`lu_band`."""
    m = a.shape[0]
    for c in range(m):
        p = piv[c]
        if p != c:
            tmp = b[c]
            b[c] = b[p]
            b[p] = tmp
        bc = b[c]
        for r in range(c + 1, min(m - 1, c + kl) + 1):
            b[r] -= a[r, c - r + kl] * bc
    for r in range(m - 1, -1, -1):
        acc = b[r]
        for j in range(r + 1, min(m - 1, r + 2 * kl) + 1):
            acc -= a[r, j - r + kl] * b[j]
        b[r] = acc / a[r, kl]
