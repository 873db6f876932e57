"""
The stiffness of an equilibrium: the residual Jacobian with the tensions eliminated.

The length rows of the residual Jacobian F_y = [[Jls, D], [Jws, Jwt]]
(:func:`cdpr_fk.model_kernel.evaluate_kernel`) hold one tension entry each,
the diagonal D; eliminating the tensions leaves the 6x6 Schur complement
``S = Jws - Jwt D^-1 Jls``. It is the linearized equilibrium at fixed
undeformed lengths, so it serves both the first-order covariance
(:mod:`cdpr_fk.uncertainty`) and the stability gate: the energy Hessian
(:func:`stiffness_into`), its positive definiteness, the upright test and
the canonical roll/pitch (:func:`stability_code`, :func:`canonical_angles_into`).
"""
from __future__ import annotations

import math

from numba import njit

from .dense_solve import ldl_min_pivot
from .model_kernel import angular_velocity_map_inline


@njit(cache=True)
def tension_schur(J, m, invd, W, S):
    """
    S = Jws - Jwt D^-1 Jls into ``S``, W = Jwt D^-1 into ``W``, 1/D into ``invd``.

    ``J`` is the (m+6, 6+m) residual Jacobian; ``S`` (36,) and ``W`` (6 m,)
    are flat, row-major (6, 6) and (6, m) (flat: a numba reshape costs as
    much as this whole function's arithmetic). Returns the largest |S_ij|, or
    -1.0 if an entry of D is zero or not finite (``S`` then not written).
    """
    for i in range(m):
        d = J[i, 6 + i]
        if not (abs(d) > 0.0 and abs(d) < math.inf):
            return -1.0
        invd[i] = 1.0 / d
    for r in range(6):
        for i in range(m):
            W[r * m + i] = J[m + r, 6 + i] * invd[i]
    scale = 0.0
    for r in range(6):
        for c in range(6):
            acc = J[m + r, c]
            for i in range(m):
                acc -= W[r * m + i] * J[i, c]
            S[r * 6 + c] = acc
            if abs(acc) > scale:
                scale = abs(acc)
    return scale


@njit(cache=True)
def stiffness_work_size(m):
    """Scratch floats of :func:`stiffness_into` and :func:`stability_code` for m cables."""
    return 7 * m + 36 + 9 + 36 + 6


@njit(cache=True)
def stiffness_into(J, pose, params, work, H):
    """
    Energy Hessian at fixed undeformed lengths into ``H`` (36,), flat (6, 6), from J.

    At an equilibrium the gradient of the potential energy (elastic plus
    gravity) is ``g = -(1/ws) T G`` with G the wrench residuals, T =
    diag(I, r E^T) and ws = sqrt(mu) / (m_E g) (the model's normalization),
    and the tensions follow the elongation t(s) with dt/ds = -D^-1 Jls (the
    length rows), so the Hessian is ``-(1/ws) T S`` with S the Schur complement
    of :func:`tension_schur`; symmetrized (it is symmetric at an exact
    equilibrium). Rows and columns in pose coordinates [x, y, z, phi, theta,
    psi]: N/m, N/rad, N m/rad^2. ``J`` (m+6, 6+m) must be the Jacobian at the
    solution, ``work`` (:func:`stiffness_work_size`) is overwritten. Returns
    False if the tension block is singular (``H`` then not written).
    """
    m = params.shape[0] - 1
    invd = work[0:m]
    W = work[m:7 * m]
    S = work[7 * m:7 * m + 36]
    if not tension_schur(J, m, invd, W, S) >= 0.0:
        return False
    E = work[7 * m + 36:7 * m + 45].reshape((3, 3))
    angular_velocity_map_inline(pose[3:6], E)
    a = -1.0 / params[m, 1]
    b = -params[m, 0] / params[m, 1]
    for c in range(6):
        for k in range(3):
            H[k * 6 + c] = a * S[k * 6 + c]
            H[(3 + k) * 6 + c] = b * (E[0, k] * S[18 + c] + E[1, k] * S[24 + c]
                                      + E[2, k] * S[30 + c])
    for k in range(6):
        for c in range(k):
            v = 0.5 * (H[k * 6 + c] + H[c * 6 + k])
            H[k * 6 + c] = v
            H[c * 6 + k] = v
    return True


@njit(cache=True)
def stability_code(J, pose, params, pivot_min, work):
    """
    Whether the equilibrium at ``pose`` is stable and upright: (code, value).

    code 0: stable and upright; 1: flipped (the platform's z axis points
    down, R[2, 2] = cos(theta) cos(phi) <= 0; value R[2, 2]); 2: the energy
    Hessian (:func:`stiffness_into`) is not positive definite (value: the
    smallest relative pivot d_j / H_jj of its LDL^T factorization,
    :func:`cdpr_fk.dense_solve.ldl_min_pivot`, below ``pivot_min``) or cannot
    be computed (value -inf). ``J`` is the residual Jacobian at the solution;
    ``work`` (:func:`stiffness_work_size`) is overwritten.
    """
    up = math.cos(pose[4]) * math.cos(pose[3])
    if not up > 0.0:
        return 1, up
    m = params.shape[0] - 1
    H = work[7 * m + 45:7 * m + 81]
    d = work[7 * m + 81:7 * m + 87]
    if not stiffness_into(J, pose, params, work, H):
        return 2, -math.inf
    pivot = ldl_min_pivot(H, 6, d)
    if not pivot >= pivot_min:
        return 2, pivot
    return 0, pivot


@njit(cache=True)
def _wrap_angle(a):
    """Wrap an angle to (-pi, pi]; unchanged (to the bit) when already inside."""
    if a > math.pi or a <= -math.pi:
        a = a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))
        if a <= -math.pi:
            a += 2.0 * math.pi
    return a


@njit(cache=True)
def canonical_angles_into(angles):
    """
    Rewrite [phi, theta, psi] in place as the canonical triple of the same rotation.

    (phi, theta, psi) and (phi + pi, pi - theta, psi + pi) are the same
    rotation; every angle is wrapped to (-pi, pi] and, where the pitch is
    beyond +-pi/2, the other triple is taken, so that the pitch lies in
    [-pi/2, pi/2] and, for an upright platform, the roll in (-pi/2, pi/2).
    Angles already canonical are left unchanged to the bit.
    """
    phi = _wrap_angle(angles[0])
    theta = _wrap_angle(angles[1])
    psi = _wrap_angle(angles[2])
    if theta > 0.5 * math.pi or theta < -0.5 * math.pi:
        phi = _wrap_angle(phi + math.pi)
        theta = _wrap_angle(math.pi - theta)
        psi = _wrap_angle(psi + math.pi)
    angles[0] = phi
    angles[1] = theta
    angles[2] = psi
