"""
Swivel-pulley geometry of the cables (WireX's ``doInverseKinematicsPulleyEx``).

A cable over a swivel pulley leaves it at C_i toward the anchor point B_i;
its length is ``rho beta + |B_i - C_i|`` (docs/pulleys.md). The compiled
kernels here are called by the residual kernel
(:func:`cdpr_fk.model_kernel.evaluate_kernel`) and by
:class:`cdpr_fk.kinetostatics.KinetostaticModel`; ``params`` is the model's
:attr:`~cdpr_fk.kinetostatics.KinetostaticModel.params`.
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np

from . import warmup  # noqa: F401  (first: drops cached kernels built from older sources)
from .rotation import rotation_into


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


#: Scratch floats of :func:`first_degenerate_pulley_work`: R (9) and B_i - A_i (3).
DEGENERATE_WORK_SIZE = 12


@njit(cache=True)
def first_degenerate_pulley(pose, params):
    """
    1-based index of the first cable whose pulley geometry is degenerate at ``pose``, 0 if none.

    Degenerate: B_i within 2 rho_i of the pulley centre or within
    :data:`PULLEY_AXIS_EPS` of the swivel axis (see :func:`_pulley_core`).
    Allocates its scratch; per-message kernels call
    :func:`first_degenerate_pulley_work`.
    """
    return first_degenerate_pulley_work(pose, params, np.empty(DEGENERATE_WORK_SIZE))


@njit(cache=True)
def first_degenerate_pulley_work(pose, params, work):
    """Run :func:`first_degenerate_pulley` with scratch ``work`` (DEGENERATE_WORK_SIZE,)."""
    m = params.shape[0] - 1
    R = work[0:9].reshape((3, 3))
    d = work[9:12]
    rotation_into(pose[3:6], R)
    for i in range(m):
        rho = params[i, 8]
        if rho > 0.0:
            b0, b1, b2 = params[i, 3], params[i, 4], params[i, 5]
            d[0] = pose[0] + R[0, 0] * b0 + R[0, 1] * b1 + R[0, 2] * b2 - params[i, 0]
            d[1] = pose[1] + R[1, 0] * b0 + R[1, 1] * b1 + R[1, 2] * b2 - params[i, 1]
            d[2] = pose[2] + R[2, 0] * b0 + R[2, 1] * b1 + R[2, 2] * b2 - params[i, 2]
            if _pulley_core(d, params[i, 9:12], params[i, 12:15], rho)[0]:
                return i + 1
    return 0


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
