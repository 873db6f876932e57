"""
Small dense linear solves in compiled code (no LAPACK call, no allocation).

For systems of m+6 unknowns (about 10) the LAPACK call of
``np.linalg.solve`` costs more than the arithmetic and makes compilation
much slower; every kernel of the package solves through
:func:`eliminate` (Gaussian elimination with partial pivoting, one or many
right-hand sides) or factors through :func:`cholesky_min_pivot`.
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np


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
def cholesky_min_pivot(H, L):
    """
    Cholesky-factor the symmetric ``H`` (n, n) scaled to a unit diagonal; return the least pivot.

    The factor is that of D^-1/2 H D^-1/2 with D = diag(H) (into the lower
    triangle of ``L``), so the pivots lie in (0, 1] for a positive-definite
    H whatever the units of its rows; H is positive definite exactly when
    every pivot is > 0. Stops at the first pivot that is not > 0 and returns
    it (a non-positive diagonal entry of H is returned as is; NaN as -inf).
    Only the lower triangle of H is read.
    """
    n = H.shape[0]
    for i in range(n):
        if not (H[i, i] > 0.0 and H[i, i] < math.inf):
            return H[i, i] if H[i, i] == H[i, i] else -math.inf
        L[i, i] = 1.0 / math.sqrt(H[i, i])
    for i in range(n):
        for j in range(i):
            L[i, j] = H[i, j] * L[i, i] * L[j, j]
    smallest = math.inf
    for j in range(n):
        acc = 1.0
        for p in range(j):
            acc -= L[j, p] * L[j, p]
        if not acc > 0.0:
            return acc if acc == acc else -math.inf
        smallest = min(smallest, acc)
        d = math.sqrt(acc)
        L[j, j] = d
        for i in range(j + 1, n):
            acc = L[i, j]
            for p in range(j):
                acc -= L[i, p] * L[j, p]
            L[i, j] = acc / d
    return smallest
