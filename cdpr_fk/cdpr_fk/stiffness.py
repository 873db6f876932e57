"""
The pose block of the residual Jacobian with the tensions eliminated.

The length rows of the residual Jacobian F_y = [[Jls, D], [Jws, Jwt]]
(:func:`cdpr_fk.model_kernel.evaluate_kernel`) hold one tension entry each,
the diagonal D; eliminating the tensions leaves the 6x6 Schur complement
``S = Jws - Jwt D^-1 Jls``. It is the linearized equilibrium at fixed
undeformed lengths, so it serves both the first-order covariance
(:mod:`cdpr_fk.uncertainty`) and the stiffness of the stability gate.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def tension_schur(J, m, invd, W, S):
    """
    S = Jws - Jwt D^-1 Jls (6, 6) into ``S``, W = Jwt D^-1 (6, m) into ``W``, 1/D into ``invd``.

    ``J`` is the (m+6, 6+m) residual Jacobian. Returns the largest |S_ij|, or
    -1.0 if an entry of D is zero or not finite (``S`` then not written).
    """
    for i in range(m):
        d = J[i, 6 + i]
        if not (abs(d) > 0.0 and abs(d) < math.inf):
            return -1.0
        invd[i] = 1.0 / d
    for r in range(6):
        for i in range(m):
            W[r, i] = J[m + r, 6 + i] * invd[i]
    scale = 0.0
    for r in range(6):
        for c in range(6):
            acc = J[m + r, c]
            for i in range(m):
                acc -= W[r, i] * J[i, c]
            S[r, c] = acc
            if abs(acc) > scale:
                scale = abs(acc)
    return scale
