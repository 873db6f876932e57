"""
The compiled residual kernel of the model: residuals (m+6,) and their Jacobian.

:func:`evaluate_kernel` is the model's hot path (several calls per message at
1 kHz); :class:`cdpr_fk.kinetostatics.KinetostaticModel` documents the
equations and wraps it for numpy callers.
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np

from .pulleys import _pulley_geometry
from .rotation import angular_velocity_map_into, rotation_into

# The rotation helpers inlined into the kernel at numba-IR level (the same source as
# cdpr_fk.rotation's): the machine code is then that of a kernel written out by hand,
# which a call to the compiled helper is not, to the last bit, inside the fastmath
# callers of the UFKNN.
rotation_inline = njit(inline='always')(rotation_into.py_func)
angular_velocity_map_inline = njit(inline='always')(angular_velocity_map_into.py_func)


#: The residual kernel's scratch memory, one float64 buffer of MODEL_WORK_SIZE
#: carved into these named views: (name, shape), in order. The offsets below are
#: computed from it once; :func:`model_work_views` is the one place that slices.
MODEL_WORK_LAYOUT = (
    ('R', (3, 3)), ('dF_dp', (3, 3)), ('dF_dw', (3, 3)), ('dM_dp', (3, 3)), ('dM_dw', (3, 3)),
    ('E', (3, 3)), ('dFE', (3, 3)), ('dTE', (3, 3)), ('dtau', (3, 3)),
    ('force', (3,)), ('torque', (3,)), ('rb', (3,)), ('u', (3,)), ('mo', (3,)), ('we3', (3,)),
    ('cm', (3,)), ('nv', (3,)), ('qv', (3,)))


def layout_offsets(layout) -> tuple[tuple[int, ...], int]:
    """Return the start of each (name, shape) of ``layout`` when packed in order, and the total."""
    starts, total = [], 0
    for _, shape in layout:
        starts.append(total)
        total += int(np.prod(shape))
    return tuple(starts), total


(_R, _DF_DP, _DF_DW, _DM_DP, _DM_DW, _E, _DFE, _DTE, _DTAU, _FORCE, _TORQUE, _RB, _U, _MO, _WE3,
 _CM, _NV, _QV), MODEL_WORK_SIZE = layout_offsets(MODEL_WORK_LAYOUT)


@njit(inline='always')
def _mat3(work, start):
    return work[start:start + 9].reshape((3, 3))


@njit(inline='always')
def _vec3(work, start):
    return work[start:start + 3]


@njit(cache=True)
def model_work_views(work):
    """Return the views of a (MODEL_WORK_SIZE,) buffer, in the order of MODEL_WORK_LAYOUT."""
    return (_mat3(work, _R), _mat3(work, _DF_DP), _mat3(work, _DF_DW), _mat3(work, _DM_DP),
            _mat3(work, _DM_DW), _mat3(work, _E), _mat3(work, _DFE), _mat3(work, _DTE),
            _mat3(work, _DTAU), _vec3(work, _FORCE), _vec3(work, _TORQUE), _vec3(work, _RB),
            _vec3(work, _U), _vec3(work, _MO), _vec3(work, _WE3), _vec3(work, _CM),
            _vec3(work, _NV), _vec3(work, _QV))


@njit(cache=True)
def evaluate_kernel(pose, t, lengths_hat, wrench_n, use_com, params, want_jacobian, res, J):
    """
    Run :func:`evaluate_kernel_work` with a work buffer of its own (one allocation).

    For callers off the per-message path; the per-message kernels pass a
    preallocated buffer to :func:`evaluate_kernel_work`.
    """
    return evaluate_kernel_work(pose, t, lengths_hat, wrench_n, use_com, params, want_jacobian,
                                res, J, np.empty(MODEL_WORK_SIZE))


@njit(cache=True)
def evaluate_kernel_work(pose, t, lengths_hat, wrench_n, use_com, params, want_jacobian, res, J,
                         work):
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

    ``work`` (:data:`MODEL_WORK_SIZE`,) is scratch memory (overwritten), laid
    out by :data:`MODEL_WORK_LAYOUT`.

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
    R, dF_dp, dF_dw, dM_dp, dM_dw, E, dFE, dTE, dtau, force, torque, rb, u, mo, we3, cm, nv, qv = (
        model_work_views(work))
    angles = pose[3:6]
    rotation_inline(angles, R)
    angular_velocity_map_inline(angles, E)
    # the accumulators start at zero; every other view is written before it is read
    force[:] = 0.0
    torque[:] = 0.0
    if want_jacobian:
        J[:, :] = 0.0
        dF_dp[:, :] = 0.0
        dF_dw[:, :] = 0.0
        dM_dp[:, :] = 0.0
        dM_dw[:, :] = 0.0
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
