"""
Small dense linear solves in compiled code (no LAPACK call, no allocation).

For systems of m+6 unknowns (about 10) the LAPACK call of
``np.linalg.solve`` costs more than the arithmetic and makes compilation
much slower; every kernel of the package solves through
:func:`eliminate` (Gaussian elimination with partial pivoting, one or many
right-hand sides) or factors through :func:`ldl_min_pivot`.
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np

from . import warmup  # noqa: F401  (first: drops cached kernels built from older sources)


@njit(cache=True)
def eliminate(M, X, tiny):
    """
    Solve M Z = X in place: Gaussian elimination with partial pivoting, Z into ``X``.

    ``M`` (n, n) is overwritten by its row-reduced form, ``X`` (n, k) by the
    solution (k right-hand sides). Returns False (``X`` then partly
    overwritten) if a pivot is not above ``tiny`` in magnitude, or is not
    finite (also catches NaN).
    """
    n = M.shape[0]
    k = X.shape[1]
    for col in range(n):
        pivot = col
        best = abs(M[col, col])
        for row in range(col + 1, n):
            if abs(M[row, col]) > best:
                best = abs(M[row, col])
                pivot = row
        if not (best > tiny and best < math.inf):
            return False
        if pivot != col:
            for j in range(n):
                M[col, j], M[pivot, j] = M[pivot, j], M[col, j]
            for j in range(k):
                X[col, j], X[pivot, j] = X[pivot, j], X[col, j]
        inv = 1.0 / M[col, col]
        for row in range(col + 1, n):
            factor = M[row, col] * inv
            if factor != 0.0:
                for j in range(col, n):
                    M[row, j] -= factor * M[col, j]
                for j in range(k):
                    X[row, j] -= factor * X[col, j]
    for row in range(n - 1, -1, -1):
        for j in range(k):
            acc = X[row, j]
            for c in range(row + 1, n):
                acc -= M[row, c] * X[c, j]
            X[row, j] = acc / M[row, row]
    return True


@njit(cache=True)
def solve_small(A, b, x):
    """
    Solve A x = b (small dense system) into ``x`` by Gaussian elimination.

    With partial pivoting. Returns False if A is singular or not finite.

    Hand-written rather than np.linalg.solve: for 10x10 systems the LAPACK
    call costs more than the arithmetic, and it makes compilation much slower.
    """
    return solve_small_work(A, b, x, np.empty_like(A))


@njit(cache=True)
def solve_small_work(A, b, x, M):
    """
    Run :func:`solve_small` with a caller's (n, n) work matrix ``M`` (overwritten).

    No allocation, for the solvers' per-message kernels. ``A`` is left unchanged.
    """
    M[:, :] = A
    x[:] = b
    return eliminate(M, x.reshape((x.size, 1)), 0.0)


@njit(cache=True)
def ldl_min_pivot(H, n, d):
    """
    Factor the symmetric ``H`` (n n,) flat (n, n) as L D L^T in place; return the least d_j / H_jj.

    The relative pivots d_j / H_jj are those of the Cholesky factorization of
    H scaled to a unit diagonal, D^-1/2 H D^-1/2, so they lie in (0, 1] for a
    positive-definite H whatever the units of its rows; H is positive
    definite exactly when every pivot is > 0. The strictly lower triangle of
    ``H`` is overwritten by L, ``d`` (n,) by the pivots; no square root.
    Stops at the first relative pivot that is not > 0 and returns it (a
    non-positive or NaN diagonal entry gives -inf).
    """
    smallest = math.inf
    for j in range(n):
        hjj = H[j * n + j]
        if not (hjj > 0.0 and hjj < math.inf):
            return -math.inf
        acc = hjj
        for p in range(j):
            acc -= H[j * n + p] * H[j * n + p] * d[p]
        rel = acc / hjj
        if not rel > 0.0:
            return rel if rel == rel else -math.inf
        smallest = min(smallest, rel)
        d[j] = acc
        inv = 1.0 / acc
        for i in range(j + 1, n):
            acc2 = H[i * n + j]
            for p in range(j):
                acc2 -= H[i * n + p] * H[j * n + p] * d[p]
            H[i * n + j] = acc2 * inv
    return smallest
