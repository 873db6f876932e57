"""
The geometrico-static model of a suspended CDPR with elastic cables.

This module is the one place where the robot's physics is written down
(Mishra & Caro 2022, sections 2-4); every solver, the UFKNN, the simulator
and the nodes call it:

* inverse kinematics, eqs. (6)-(7): elongated lengths l_i(s);
* the massless elastic cable, eq. (3): undeformed lengths
  xi(s, t) = l(s) / (1 + t / (E_0 A_0));
* the normalized wrench matrix W(s), eq. (5), torque rows divided by r;
* the homogenized loss, eq. (10), written as the squared norm of the m+6
  residuals ``r = [(l_hat - xi) / r ; sqrt(mu) (w_e - W t) / (m_E g)]``;
* analytic Jacobians of those residuals with respect to pose and tensions;
* the potential energy at fixed undeformed lengths (gravity plus elastic),
  its gradient, and its Hessian, for stability.

Conventions (INTERFACE.md): pose ``s = [x, y, z, phi, theta, psi]`` (m, rad),
``R = Rz(psi) Ry(theta) Rx(phi)``; ``u_i`` points from exit point A_i to
anchor point B_i, or, for a cable over a swivel pulley, from the point C_i
where it leaves the pulley (length ``rho beta + |B_i - C_i|``, all of it
stretching; WireX's ``doInverseKinematicsPulleyEx`` geometry); the external
wrench ``w_e = [f; tau]`` (N, N m) acts on the platform at P, base frame, so
that equilibrium reads ``W t = w_e`` with the torque rows of both sides
divided by r. ``wrench=None`` everywhere means "gravity only", including the
torque of a centre of mass away from P, which then depends on the orientation.
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np

from .robot import Robot
# re-exported: the rotation helpers' home is cdpr_fk.rotation
from .rotation import angular_velocity_map, rotation_and_derivatives, rotation_matrix  # noqa: F401

POSE_SIZE = 6


#: Distance (m) from the swivel axis below which an anchor point makes the
#: swivel angle undefined (WireX's threshold).
PULLEY_AXIS_EPS = 1e-6


@njit(cache=True)
def _pulley_core(d, w, e1, rho):
    """
    Swivel-pulley geometry of one cable from d = B_i - A_i (base frame).

    The geometry of WireX's ``CKinematics::doInverseKinematicsPulleyEx``
    (A. Pott). In the pulley plane (radial unit vector ``h`` from the swivel
    axis toward B_i, axial unit ``w``) the pulley centre is M = A_i + rho h,
    the cable arrives at A_i along ``w``, wraps by ``beta`` and leaves at
    C_i = A_i + rho (1 - cos beta) h + rho sin beta w along
    u_i = sin beta h + cos beta w. With (dx, dz) = (|d_h| - rho, d . w) the
    vector M -> B_i: beta = (angle of M -> B_i from w toward h) + asin(rho / |MB|),
    free length lf = sqrt(|MB|^2 - rho^2). This is WireX's
    acos(lf/|MB|) + acos(dz/|MB|) wherever dx >= 0; for dx < 0 (B_i nearer
    the axis than M) WireX's acos folds the angle into [0, pi], ours stays
    continuous (and exceeds pi below the pulley).

    Returns (bad, beta, lf, kappa, h0, h1, h2, cos_beta, sin_beta):
    ``bad`` if B_i is within 2 rho of M or within PULLEY_AXIS_EPS of the
    axis (the values are then finite but clamped); kappa = rho (1 - cos beta)
    / |d_h| is the rate at which C_i turns with B_i about the axis.
    """
    dz = d[0] * w[0] + d[1] * w[1] + d[2] * w[2]
    h0 = d[0] - dz * w[0]
    h1 = d[1] - dz * w[1]
    h2 = d[2] - dz * w[2]
    bxy = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    bad = False
    if bxy < PULLEY_AXIS_EPS:
        bad = True
        if bxy > 0.0:
            h0, h1, h2 = h0 / bxy, h1 / bxy, h2 / bxy
        else:
            h0, h1, h2 = e1[0], e1[1], e1[2]
        radial = PULLEY_AXIS_EPS
    else:
        h0, h1, h2 = h0 / bxy, h1 / bxy, h2 / bxy
        radial = bxy
    dx = bxy - rho
    bm = math.sqrt(dx * dx + dz * dz)
    if bm < 2.0 * rho:
        bad = True
        if bm > 0.0:
            dx, dz = dx * (2.0 * rho / bm), dz * (2.0 * rho / bm)
        else:
            dx, dz = 2.0 * rho, 0.0
        bm = 2.0 * rho
    bm2 = bm * bm
    lf = math.sqrt(bm2 - rho * rho)
    # Angle of M -> B_i from w toward h, in [-pi/2, 3 pi/2): past pi when B_i is
    # below and between the axis and M (its cut, dx < 0 = dz, is inside the pulley).
    beta = 0.5 * math.pi - math.atan2(dz, dx) + math.atan2(rho, lf)
    cos_b = (dz * lf - dx * rho) / bm2
    sin_b = (dx * lf + dz * rho) / bm2
    kappa = rho * (1.0 - cos_b) / radial
    return bad, beta, lf, kappa, h0, h1, h2, cos_b, sin_b


@njit(cache=True)
def _pulley_geometry(d, w, e1, rho, u, nv):
    """
    Pulley cable from d = B_i - A_i: u_i into ``u`` (may be ``d``), plane normal into ``nv``.

    Returns (bad, full length rho beta + lf, free length lf, kappa); see
    :func:`_pulley_core`.
    """
    bad, beta, lf, kappa, h0, h1, h2, cos_b, sin_b = _pulley_core(d, w, e1, rho)
    u[0] = sin_b * h0 + cos_b * w[0]
    u[1] = sin_b * h1 + cos_b * w[1]
    u[2] = sin_b * h2 + cos_b * w[2]
    nv[0] = w[1] * h2 - w[2] * h1          # n = w x h
    nv[1] = w[2] * h0 - w[0] * h2
    nv[2] = w[0] * h1 - w[1] * h0
    return bad, rho * beta + lf, lf, kappa


@njit(cache=True)
def pulley_states(d, params, out):
    """
    Pulley geometry of every cable for d = B_i - A_i (m, 3), into ``out`` (m, 12).

    Row i: [C_i - A_i (3), u_i (3), full length, free length, beta, kappa,
    degenerate (0/1), 0]; straight cables (rho = 0) get C_i = A_i.
    Returns the 1-based index of the first degenerate cable, 0 if none.
    """
    first = 0
    for i in range(d.shape[0]):
        rho = params[i, 8]
        if rho > 0.0:
            w = params[i, 9:12]
            bad, beta, lf, kappa, h0, h1, h2, cos_b, sin_b = _pulley_core(
                d[i], w, params[i, 12:15], rho)
            radial, axial = rho * (1.0 - cos_b), rho * sin_b
            out[i, 0] = radial * h0 + axial * w[0]
            out[i, 1] = radial * h1 + axial * w[1]
            out[i, 2] = radial * h2 + axial * w[2]
            out[i, 3] = sin_b * h0 + cos_b * w[0]
            out[i, 4] = sin_b * h1 + cos_b * w[1]
            out[i, 5] = sin_b * h2 + cos_b * w[2]
            out[i, 6] = rho * beta + lf
            out[i, 7] = lf
            out[i, 8] = beta
            out[i, 9] = kappa
            out[i, 10] = 1.0 if bad else 0.0
            if bad and first == 0:
                first = i + 1
        else:
            length = math.sqrt(d[i, 0] ** 2 + d[i, 1] ** 2 + d[i, 2] ** 2)
            out[i, 0:3] = 0.0
            out[i, 3:6] = d[i] / length
            out[i, 6] = length
            out[i, 7] = length
            out[i, 8:11] = 0.0
        out[i, 11] = 0.0
    return first


@njit(cache=True)
def cable_state_into(p, R, params, i, rb, u, nv):
    """
    Geometry of cable ``i`` at the pose (p, R), written into the caller's (3,) arrays.

    ``p`` (3,): position of P, base frame, m; ``R`` (3, 3): platform to base;
    ``params``: :attr:`KinetostaticModel.params`. Writes R b_i (base frame)
    into ``rb``, the unit u_i (from the leave point C_i toward B_i) into
    ``u`` and the pulley-plane normal n_i into ``nv`` (zero for a straight
    cable). Returns (degenerate, L_i, free length lf_i, kappa_i): the length
    L_i = rho beta + lf (pulley arc included; |B_i - A_i| for a straight
    cable, then lf = L and kappa = 0). dL_i/dB_i = u_i and
    du_i/dB_i = (I - u u^T - kappa n n^T) / lf, for both kinds
    (:func:`_pulley_core`). For kernels outside this module (dynamics) that
    need one cable at a time; no allocation.
    """
    for k in range(3):
        rb[k] = R[k, 0] * params[i, 3] + R[k, 1] * params[i, 4] + R[k, 2] * params[i, 5]
        u[k] = p[k] + rb[k] - params[i, k]
    rho = params[i, 8]
    if rho > 0.0:
        return _pulley_geometry(u, params[i, 9:12], params[i, 12:15], rho, u, nv)
    length = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    for k in range(3):
        u[k] /= length
        nv[k] = 0.0
    return False, length, length, 0.0


@njit(cache=True)
def first_degenerate_pulley(pose, params):
    """
    1-based index of the first cable whose pulley geometry is degenerate at ``pose``, 0 if none.

    Degenerate: B_i within 2 rho_i of the pulley centre or within
    :data:`PULLEY_AXIS_EPS` of the swivel axis (see :func:`_pulley_core`).
    """
    m = params.shape[0] - 1
    phi, theta, psi = pose[3], pose[4], pose[5]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    r00, r01, r02 = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
    r10, r11, r12 = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
    r20, r21, r22 = -st, ct * sf, ct * cf
    d = np.empty(3)
    for i in range(m):
        rho = params[i, 8]
        if rho > 0.0:
            b0, b1, b2 = params[i, 3], params[i, 4], params[i, 5]
            d[0] = pose[0] + r00 * b0 + r01 * b1 + r02 * b2 - params[i, 0]
            d[1] = pose[1] + r10 * b0 + r11 * b1 + r12 * b2 - params[i, 1]
            d[2] = pose[2] + r20 * b0 + r21 * b1 + r22 * b2 - params[i, 2]
            if _pulley_core(d, params[i, 9:12], params[i, 12:15], rho)[0]:
                return i + 1
    return 0


@njit(cache=True)
def evaluate_kernel(pose, t, lengths_hat, wrench_n, use_com, params, want_jacobian, res, J):
    """
    Residuals (m+6,) into ``res`` and, if ``want_jacobian``, their Jacobian into J.

    Compiled (numba) because it runs several times per message at 1 kHz; the
    loop over cables is compiled code. ``params`` is
    :attr:`KinetostaticModel.params` (one array, so that calls stay cheap:
    rows 0..m-1 hold [a_i (0:3), b_i (3:6), |b_i|^2 (6), E A_i (7), rho_i (8),
    swivel axis w_i (9:12), unit e1_i normal to w_i (12:15)], rho_i = 0 for a
    straight cable; row m holds [r, sqrt(mu) / (m_E g), centre of mass,
    gravity force] in columns 0:8); ``wrench_n`` is [f; tau / r];
    ``use_com`` adds the pose-dependent torque of gravity at the centre of mass.

    With a pulley the length is rho beta + lf (arc plus free part) and u_i
    points from the leave point C_i to B_i (:func:`_pulley_core`); since
    dL_i/dB_i = u_i, the length rows keep their form, and du_i/dB_i =
    (I - u u^T - kappa n n^T) / lf adds the swivel of C_i to the wrench rows.

    Returns the 1-based index of the first cable with degenerate pulley
    geometry (values then finite but clamped), 0 if none.

    Derivatives are taken with respect to p and to the angular velocity omega
    (delta (R b_i) = omega x R b_i), then mapped to Euler-angle rates by E, so
    that every block is a 3x3 sum over cables.
    """
    m = params.shape[0] - 1
    a = params[:m, 0:3]
    b = params[:m, 3:6]
    b_sq = params[:m, 6]
    ea = params[:m, 7]
    r = params[m, 0]
    ws = params[m, 1]
    com = params[m, 2:5]
    g = params[m, 5:8]
    phi, theta, psi = pose[3], pose[4], pose[5]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    # One allocation for every small temporary (a dozen np.empty/zeros calls
    # cost more than the arithmetic for m = 4); views below.
    work = np.zeros(9 * 9 + 9 * 3)
    R = work[0:9].reshape((3, 3))
    R[0, 0] = cp * ct
    R[0, 1] = cp * st * sf - sp * cf
    R[0, 2] = cp * st * cf + sp * sf
    R[1, 0] = sp * ct
    R[1, 1] = sp * st * sf + cp * cf
    R[1, 2] = sp * st * cf - cp * sf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf
    dF_dp = work[9:18].reshape((3, 3))
    dF_dw = work[18:27].reshape((3, 3))
    dM_dp = work[27:36].reshape((3, 3))
    dM_dw = work[36:45].reshape((3, 3))
    E = work[45:54].reshape((3, 3))
    dFE = work[54:63].reshape((3, 3))
    dTE = work[63:72].reshape((3, 3))
    dtau = work[72:81].reshape((3, 3))
    force = work[81:84]
    torque = work[84:87]
    rb = work[87:90]
    u = work[90:93]
    mo = work[93:96]
    we3 = work[96:99]
    cm = work[99:102]
    nv = work[102:105]
    qv = work[105:108]
    E[0, 0] = cp * ct
    E[1, 0] = sp * ct
    E[2, 0] = -st
    E[0, 1] = -sp
    E[1, 1] = cp
    E[2, 2] = 1.0
    if want_jacobian:
        J[:, :] = 0.0
    degenerate = 0
    for i in range(m):
        for k in range(3):
            rb[k] = R[k, 0] * b[i, 0] + R[k, 1] * b[i, 1] + R[k, 2] * b[i, 2]
            u[k] = pose[k] + rb[k] - a[i, k]
        rho = params[i, 8]
        if rho > 0.0:
            # Swivel pulley (WireX's doInverseKinematicsPulleyEx): u holds B_i - A_i.
            bad, length, free, kappa = _pulley_geometry(u, params[i, 9:12], params[i, 12:15],
                                                        rho, u, nv)
            if bad and degenerate == 0:
                degenerate = i + 1
        else:
            length = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])   # eq. 7
            u /= length
            free = length
            kappa = 0.0
        mo[0] = rb[1] * u[2] - rb[2] * u[1]                                  # (R b_i) x u_i
        mo[1] = rb[2] * u[0] - rb[0] * u[2]
        mo[2] = rb[0] * u[1] - rb[1] * u[0]
        stretch = 1.0 + t[i] / ea[i]
        res[i] = (lengths_hat[i] - length / stretch) / r                     # eq. 3
        for k in range(3):
            force[k] += t[i] * u[k]
            torque[k] += t[i] * mo[k]
        if want_jacobian:
            tl = t[i] / free
            inv_sr = 1.0 / (stretch * r)
            ub = u[0] * rb[0] + u[1] * rb[1] + u[2] * rb[2]
            for k in range(3):
                J[i, k] = -u[k] * inv_sr
                J[i, 3 + k] = -(mo[0] * E[0, k] + mo[1] * E[1, k] + mo[2] * E[2, k]) * inv_sr
                J[m + k, 6 + i] = -ws * u[k]
                J[m + 3 + k, 6 + i] = -ws / r * mo[k]
                for j in range(3):
                    # sum tl (I - u u^T); -tl skew(rb) - tl u mo^T; tl skew(rb) - tl mo u^T
                    dF_dp[k, j] -= tl * u[k] * u[j]
                    dF_dw[k, j] -= tl * u[k] * mo[j]
                    dM_dp[k, j] -= tl * mo[k] * u[j]
                    # t (rb u^T) - tl (rb rb^T + mo mo^T)
                    dM_dw[k, j] += t[i] * rb[k] * u[j] - tl * (rb[k] * rb[j] + mo[k] * mo[j])
                dF_dp[k, k] += tl
                dM_dw[k, k] += tl * b_sq[i] - t[i] * ub
            # skew(tl rb) parts of dF_dw (minus) and dM_dp (plus)
            dF_dw[0, 1] += tl * rb[2]
            dF_dw[0, 2] -= tl * rb[1]
            dF_dw[1, 0] -= tl * rb[2]
            dF_dw[1, 2] += tl * rb[0]
            dF_dw[2, 0] += tl * rb[1]
            dF_dw[2, 1] -= tl * rb[0]
            dM_dp[0, 1] -= tl * rb[2]
            dM_dp[0, 2] += tl * rb[1]
            dM_dp[1, 0] += tl * rb[2]
            dM_dp[1, 2] -= tl * rb[0]
            dM_dp[2, 0] -= tl * rb[1]
            dM_dp[2, 1] += tl * rb[0]
            if kappa != 0.0:
                # The leave point C_i moves with the swivel angle: du_i/dB_i gains
                # -kappa n n^T / free (n: pulley-plane normal); q = (R b_i) x n.
                tk = tl * kappa
                qv[0] = rb[1] * nv[2] - rb[2] * nv[1]
                qv[1] = rb[2] * nv[0] - rb[0] * nv[2]
                qv[2] = rb[0] * nv[1] - rb[1] * nv[0]
                for k in range(3):
                    for j in range(3):
                        dF_dp[k, j] -= tk * nv[k] * nv[j]
                        dF_dw[k, j] -= tk * nv[k] * qv[j]
                        dM_dp[k, j] -= tk * qv[k] * nv[j]
                        dM_dw[k, j] -= tk * qv[k] * qv[j]
            J[i, 6 + i] = length * inv_sr / (ea[i] * stretch)
    we3[:] = wrench_n[3:6]
    if use_com:
        for k in range(3):
            cm[k] = R[k, 0] * com[0] + R[k, 1] * com[1] + R[k, 2] * com[2]
        we3[0] = (cm[1] * g[2] - cm[2] * g[1]) / r
        we3[1] = (cm[2] * g[0] - cm[0] * g[2]) / r
        we3[2] = (cm[0] * g[1] - cm[1] * g[0]) / r
    for k in range(3):
        res[m + k] = ws * (wrench_n[k] - force[k])
        res[m + 3 + k] = ws * (we3[k] - torque[k] / r)
    if want_jacobian:
        for k in range(3):
            for j in range(3):
                dtau[k, j] = -dM_dw[k, j]
        if use_com:
            # d((R c) x f)/domega = (R c) f^T - (f . R c) I
            gc = g[0] * cm[0] + g[1] * cm[1] + g[2] * cm[2]
            for k in range(3):
                for j in range(3):
                    dtau[k, j] += cm[k] * g[j]
                dtau[k, k] -= gc
        for k in range(3):            # dF_dw E and dtau E (loops: no BLAS call for 3x3)
            for j in range(3):
                dFE[k, j] = dF_dw[k, 0] * E[0, j] + dF_dw[k, 1] * E[1, j] + dF_dw[k, 2] * E[2, j]
                dTE[k, j] = dtau[k, 0] * E[0, j] + dtau[k, 1] * E[1, j] + dtau[k, 2] * E[2, j]
        for k in range(3):
            for j in range(3):
                J[m + k, j] = -ws * dF_dp[k, j]
                J[m + k, 3 + j] = -ws * dFE[k, j]
                J[m + 3 + k, j] = -ws / r * dM_dp[k, j]
                J[m + 3 + k, 3 + j] = ws / r * dTE[k, j]
    return degenerate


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
    n = b.size
    M[:, :] = A
    x[:] = b
    for col in range(n):
        pivot = col
        best = abs(M[col, col])
        for row in range(col + 1, n):
            if abs(M[row, col]) > best:
                best = abs(M[row, col])
                pivot = row
        if not best > 0.0:          # also catches NaN
            return False
        if pivot != col:
            for k in range(n):
                M[col, k], M[pivot, k] = M[pivot, k], M[col, k]
            x[col], x[pivot] = x[pivot], x[col]
        inv = 1.0 / M[col, col]
        for row in range(col + 1, n):
            factor = M[row, col] * inv
            if factor != 0.0:
                for k in range(col, n):
                    M[row, k] -= factor * M[col, k]
                x[row] -= factor * x[col]
    for row in range(n - 1, -1, -1):
        acc = x[row]
        for k in range(row + 1, n):
            acc -= M[row, k] * x[k]
        x[row] = acc / M[row, row]
    return True


def _swivel_frames(axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Return unit vectors e1 and e2 = w x e1 for each swivel axis w, each (m, 3).

    e1 is normal to the axis, from the base x or y axis.
    """
    e1 = np.empty_like(axes)
    for i, w in enumerate(axes):
        ref = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        v = ref - (ref @ w) * w
        e1[i] = v / np.linalg.norm(v)
    return e1, np.cross(axes, e1)


class KinetostaticModel:
    """
    Kinetostatics of one robot, vectorized over its m cables.

    Parameters
    ----------
    robot : Robot
    mu : float
        Weight of the wrench term in the loss, eq. (10) (Table 1: 50).

    """

    def __init__(self, robot: Robot, mu: float = 50.0):
        if not np.isfinite(mu) or mu <= 0:
            raise ValueError(f'mu must be a positive number, got {mu}')
        self.robot = robot
        self.mu = float(mu)
        self.num_cables = robot.num_cables
        self.exit_points = np.asarray(robot.exit_points, dtype=float)      # (m, 3) base
        self.anchor_points = np.asarray(robot.anchor_points, dtype=float)  # (m, 3) platform
        self.axial_stiffness = robot.axial_stiffness                       # (m,) N
        self.r = float(robot.characteristic_length)
        self.weight = float(robot.weight)                                   # m_E g, N
        self.wrench_scale = np.sqrt(self.mu) / self.weight
        self.center_of_mass = np.asarray(robot.center_of_mass, dtype=float)
        self.gravity_force = np.array([0.0, 0.0, -self.weight])
        self.has_com_offset = bool(np.any(self.center_of_mass != 0.0))
        # Torque rows of W and w_e are divided by r (eq. 5).
        self._wrench_norm = np.array([1.0, 1.0, 1.0, 1.0 / self.r, 1.0 / self.r, 1.0 / self.r])
        self._gravity_normalized = np.concatenate([self.gravity_force, np.zeros(3)])
        self._anchor_sq = np.sum(self.anchor_points**2, axis=1)    # |b_i|^2, (m,)
        #: Swivel pulleys: radius rho_i (m,) m (0 = straight cable), unit axis
        #: w_i and an orthonormal swivel frame e1_i, e2_i = w_i x e1_i (m, 3), base frame;
        #: the swivel angle gamma_i is measured from e1_i about w_i.
        self.pulley_radius = np.asarray(robot.pulley_radius, dtype=float)
        self.pulley_axis = np.asarray(robot.pulley_axis, dtype=float)
        self.has_pulleys = bool(np.any(self.pulley_radius > 0.0))
        self._pulley_rows = np.flatnonzero(self.pulley_radius > 0.0)
        self.pulley_e1, self.pulley_e2 = _swivel_frames(self.pulley_axis)
        #: Arrays the compiled kernels need, in :func:`evaluate_kernel`'s order.
        params = np.zeros((self.num_cables + 1, 15))
        params[:-1, 0:3] = self.exit_points
        params[:-1, 3:6] = self.anchor_points
        params[:-1, 6] = self._anchor_sq
        params[:-1, 7] = self.axial_stiffness
        params[:-1, 8] = self.pulley_radius
        params[:-1, 9:12] = self.pulley_axis
        params[:-1, 12:15] = self.pulley_e1
        params[-1, :2] = self.r, self.wrench_scale
        params[-1, 2:5] = self.center_of_mass
        params[-1, 5:8] = self.gravity_force
        params.setflags(write=False)
        self.params = params
        self._no_jacobian = np.empty((1, 1))

    # ------------------------------------------------------------------ basics
    @property
    def num_unknowns(self) -> int:
        """6 pose coordinates + m tensions."""
        return POSE_SIZE + self.num_cables

    def gravity_wrench(self, pose: np.ndarray | None = None) -> np.ndarray:
        """
        Wrench of the platform's weight at P, base frame, shape (6,) [N, N m].

        The torque is that of the centre of mass (platform frame) at the
        orientation of ``pose``; with ``pose=None`` the zero orientation.
        """
        R = np.eye(3) if pose is None else rotation_matrix(np.asarray(pose, float)[3:6])
        torque = np.cross(R @ self.center_of_mass, self.gravity_force)
        return np.concatenate([self.gravity_force, torque])

    def cable_geometry(self, pose: np.ndarray):
        """
        Loop closure (eqs. 1, 6-7) at a pose, the numpy path off the hot loop.

        Returns
        -------
        R : array, shape (3, 3)
        rb : array, shape (m, 3)
            R b_i, base frame.
        u : array, shape (m, 3)
            Unit vectors from C_i to B_i (C_i = A_i without pulley), base frame.
        lengths : array, shape (m,)
            Elongated lengths l_i, m (with a pulley: rho beta + |B_i - C_i|).

        """
        pose = np.asarray(pose, dtype=float)
        R = rotation_matrix(pose[3:6])
        rb = self.anchor_points @ R.T
        v = pose[:3] + rb - self.exit_points
        lengths = np.sqrt(np.einsum('ij,ij->i', v, v))
        u = v / lengths[:, None]
        if self.has_pulleys:
            state = self._pulley_state(v)
            rows = self._pulley_rows
            u[rows] = state[rows, 3:6]
            lengths[rows] = state[rows, 6]
        return R, rb, u, lengths

    def _pulley_state(self, v):
        state = np.empty((self.num_cables, 12))
        pulley_states(np.ascontiguousarray(v), self.params, state)
        return state

    def pulley_geometry(self, pose: np.ndarray) -> dict:
        """
        Where and how each cable runs over its swivel pulley at a pose.

        Returns a dict of arrays: ``leave_points`` (m, 3) C_i, base frame, m
        (= A_i for a straight cable); ``directions`` (m, 3) unit u_i from C_i
        to B_i; ``lengths`` (m,) full elongated length rho beta + lf, m;
        ``free_lengths`` (m,) |B_i - C_i|, m; ``wrap_angles`` (m,) beta, rad;
        ``swivel_angles`` (m,) gamma (about w_i from e1_i), rad; ``degenerate``
        (m,) bool. Straight cables get beta = gamma = 0.
        """
        pose = np.asarray(pose, dtype=float)
        R = rotation_matrix(pose[3:6])
        v = pose[:3] + self.anchor_points @ R.T - self.exit_points
        state = self._pulley_state(v)
        gamma = np.arctan2(np.einsum('ij,ij->i', v, self.pulley_e2),
                           np.einsum('ij,ij->i', v, self.pulley_e1))
        gamma[self.pulley_radius == 0.0] = 0.0
        return {'leave_points': self.exit_points + state[:, 0:3], 'directions': state[:, 3:6],
                'lengths': state[:, 6], 'free_lengths': state[:, 7],
                'wrap_angles': state[:, 8], 'swivel_angles': gamma,
                'degenerate': state[:, 10] != 0.0}

    def cable_leave_points(self, pose: np.ndarray) -> np.ndarray:
        """
        C_i, where each cable leaves its pulley toward B_i, base frame, m, shape (m, 3).

        = A_i (the exit point) for a cable without pulley.
        """
        if not self.has_pulleys:
            return self.exit_points.copy()
        return self.pulley_geometry(pose)['leave_points']

    def degenerate_cables(self, pose: np.ndarray) -> list[int]:
        """
        Return the indices of the cables whose pulley geometry is degenerate at ``pose``.

        Degenerate: B_i within 2 rho_i of the pulley centre, or on the swivel
        axis. Empty without pulleys.
        """
        if not self.has_pulleys:
            return []
        return [int(i) for i in np.flatnonzero(self.pulley_geometry(pose)['degenerate'])]

    def first_degenerate_cable(self, pose: np.ndarray) -> int:
        """
        Return the index of the first cable with degenerate pulley geometry at ``pose``.

        -1 if none (compiled; cheap enough for every message).
        """
        if not self.has_pulleys:
            return -1
        return first_degenerate_pulley(np.ascontiguousarray(pose, dtype=float), self.params) - 1

    def elongated_lengths(self, pose: np.ndarray) -> np.ndarray:
        """Inverse kinematics, eq. (7): elongated cable lengths l_i, m, shape (m,)."""
        return self.cable_geometry(pose)[3]

    def undeformed_lengths(self, pose: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """Return xi(s, t) of section 4.2: the undeformed lengths l_a (eq. 3), shape (m,)."""
        strain = np.asarray(tensions, float) / self.axial_stiffness
        return self.elongated_lengths(pose) / (1.0 + strain)

    def elastic_tensions(self, pose: np.ndarray, undeformed_lengths: np.ndarray) -> np.ndarray:
        """
        Tensions of cables of undeformed lengths l_a stretched to the pose (eq. 2), N, (m,).

        Negative where the cable would be shorter than its rest length (slack).
        """
        la = np.asarray(undeformed_lengths, dtype=float)
        return self.axial_stiffness * (self.elongated_lengths(pose) - la) / la

    def wrench_matrix(self, pose: np.ndarray) -> np.ndarray:
        """Return the normalized wrench matrix W(s), eq. (5), shape (6, m) (torque rows / r)."""
        _, rb, u, _ = self.cable_geometry(pose)
        return np.vstack([u.T, np.cross(rb, u).T / self.r])

    def normalized_wrench(self, wrench: np.ndarray) -> np.ndarray:
        """[f; tau / r] for a wrench [f; tau] (N, N m), shape (6,)."""
        return np.asarray(wrench, dtype=float) * self._wrench_norm

    # -------------------------------------------------------------- residuals
    def residuals(self, pose, tensions, undeformed_lengths, wrench=None) -> np.ndarray:
        """
        Dimensionless residuals whose squared norm is the loss (10), shape (m+6,).

        ``[(l_hat - xi(s, t)) / r ; sqrt(mu) (w_e - W(s) t) / (m_E g)]``,
        w_e with torques divided by r. ``wrench=None``: gravity at ``pose``.
        """
        return self._evaluate(pose, tensions, undeformed_lengths, wrench, jacobian=False)[0]

    def loss(self, pose, tensions, undeformed_lengths, wrench=None) -> float:
        """Return the homogenized loss of eq. (10) (dimensionless)."""
        r = self.residuals(pose, tensions, undeformed_lengths, wrench)
        return float(r @ r)

    def residuals_and_jacobian(self, pose, tensions, undeformed_lengths, wrench=None):
        """Residuals (m+6,) and their Jacobian (m+6, 6+m) w.r.t. ``[pose, tensions]``."""
        return self._evaluate(pose, tensions, undeformed_lengths, wrench, jacobian=True)

    def split_residuals(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals -> (length residuals (m,) in m, wrench residuals (6,) in N and N m)."""
        m = self.num_cables
        length = residuals[:m] * self.r
        wrench = residuals[m:] / self.wrench_scale / self._wrench_norm
        return length, wrench

    def wrench_input(self, wrench) -> tuple[np.ndarray, bool]:
        """Return (normalized wrench [f; tau/r] (6,), whether the kernel adds the CoM torque)."""
        if wrench is None:
            return self._gravity_normalized, self.has_com_offset
        return np.ascontiguousarray(wrench, dtype=float) * self._wrench_norm, False

    def _evaluate(self, pose, tensions, lengths_hat, wrench, jacobian: bool):
        m = self.num_cables
        wrench_n, use_com = self.wrench_input(wrench)
        res = np.empty(m + 6)
        J = np.empty((m + 6, 6 + m)) if jacobian else self._no_jacobian
        evaluate_kernel(np.ascontiguousarray(pose, dtype=float),
                        np.ascontiguousarray(tensions, dtype=float),
                        np.ascontiguousarray(lengths_hat, dtype=float),
                        wrench_n, use_com, self.params, jacobian, res, J)
        return res, (J if jacobian else None)

    # ------------------------------------------------------------------ energy
    def _external_force(self, wrench) -> np.ndarray:
        return self.gravity_force if wrench is None else np.asarray(wrench, float)[:3]

    def potential_energy(self, pose, undeformed_lengths, wrench=None) -> float:
        """
        Potential energy at fixed undeformed lengths, J.

        Elastic energy of the taut cables, ``sum k_i / 2 (l_i - l_ai)^2`` with
        ``k_i = E_0 A_0 / l_ai``, plus the work potential of the external force
        (gravity by default, applied at the centre of mass). A constant
        external torque has no potential in these coordinates and is left out.
        """
        pose = np.asarray(pose, dtype=float)
        la = np.asarray(undeformed_lengths, dtype=float)
        stretch = np.maximum(self.elongated_lengths(pose) - la, 0.0)
        elastic = 0.5 * np.sum(self.axial_stiffness / la * stretch**2)
        f = self._external_force(wrench)
        com = rotation_matrix(pose[3:6]) @ self.center_of_mass if wrench is None else 0.0
        point = pose[:3] + com
        return float(elastic - f @ point)

    def energy_gradient(self, pose, undeformed_lengths, wrench=None) -> np.ndarray:
        """Gradient of :meth:`potential_energy` w.r.t. the pose, shape (6,)."""
        pose = np.asarray(pose, dtype=float)
        la = np.asarray(undeformed_lengths, dtype=float)
        _, dR = rotation_and_derivatives(pose[3:6])
        _, _, u, lengths = self.cable_geometry(pose)
        tension = self.axial_stiffness * np.maximum(lengths - la, 0.0) / la
        dl = np.empty((self.num_cables, 6))
        dl[:, :3] = u
        dl[:, 3:] = np.einsum('ma,kab,mb->mk', u, dR, self.anchor_points)
        grad = tension @ dl
        f = self._external_force(wrench)
        grad[:3] -= f
        if wrench is None:
            grad[3:] -= np.einsum('a,kab,b->k', f, dR, self.center_of_mass)
        return grad

    def energy_hessian(self, pose, undeformed_lengths, wrench=None,
                       step: float = 1e-6) -> np.ndarray:
        """
        Return the Hessian of the potential energy w.r.t. the pose, (6, 6).

        By central differences of the analytic gradient (off the hot path:
        stability checks).
        """
        pose = np.asarray(pose, dtype=float)
        H = np.empty((6, 6))
        for k in range(6):
            dp = np.zeros(6)
            dp[k] = step
            H[:, k] = (self.energy_gradient(pose + dp, undeformed_lengths, wrench)
                       - self.energy_gradient(pose - dp, undeformed_lengths, wrench)) / (2 * step)
        return 0.5 * (H + H.T)

    def stability_eigenvalue(self, pose, undeformed_lengths, wrench=None) -> float:
        """
        Smallest eigenvalue of the energy Hessian; > 0 means a stable equilibrium.

        Units are mixed (N/m, N, N m) as the pose coordinates are; only its sign
        and order of magnitude are meaningful.
        """
        return float(np.linalg.eigvalsh(self.energy_hessian(pose, undeformed_lengths, wrench))[0])
