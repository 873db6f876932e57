"""
The compiled per-message solve of sensor fusion in static mode: weighted least squares.

Unknowns y = [pose (6), tensions (m)], n = m + 6, as every solver's. Rows,
each divided by the standard deviation of what it compares (so that the cost
is a chi-square), all "measured minus predicted":

* the m length and 6 statics residuals of the model
  (:func:`cdpr_fk.model_kernel.evaluate_kernel_work`), times ``row_weights``
  (m+6,) = 1 / (sensitivity * std), which turns the model's normalized
  residual back into metres / newtons and divides by ``uncertainty.length_std``
  and ``uncertainty.wrench_std`` (:mod:`cdpr_fk.fusion`);
* load cells (if given): ``(t_meas_i - t_i) / std_i``, m rows, t_meas the
  readings through gain and offset (:func:`cdpr_fk.sensors.tensions_from_load_cells`);
* an IMU at rest or an inclinometer (if given): the direction of gravity,
  2 rows ``A (u_meas - u(s))``: u the unit up vector in the IMU frame
  (:func:`cdpr_fk.sensors.up_in_imu_into`, through the mount), A = L^-1 T^T
  with T (3, 2) two unit vectors normal to u_meas and L L^T the 2x2
  covariance of u_meas in that plane (:func:`imu_rows_setup`).

Gauss-Newton with a Levenberg-Marquardt fallback (Marquardt scaling) on the
normal equations ``N d = -g``, N = J_w^T J_w, g = J_w^T r_w; converged when
every step component is below ``step_tol`` times its conditional standard
deviation 1 / sqrt(N_kk). The status (:func:`cdpr_fk.fused_output.finish_output`:
finite, no degenerate pulley, converged, taut, plausible strain, stable and
upright) and the output layout are those of the solvers. Covariance of the
estimate: N^-1 at the solution (pose block mapped to rotations about the
fixed axes by E, as :mod:`cdpr_fk.uncertainty`).
"""
from __future__ import annotations

import math

from numba import njit

from .dense_solve import eliminate, solve_small_work
from .fused_output import (finish_output, finish_work_size, message_input_ok, output_size,
                           write_invalid_output)
from .model_kernel import evaluate_kernel_work, MODEL_WORK_SIZE
from .rotation import angular_velocity_map_into, rotation_into
from .sensors import up_in_imu_into, up_in_imu_jacobian_into
from .solver_base import segment, segment2d
from .status import STATUS_OK

#: The convergence threshold handed to finish_output: the fused cost is a chi-square, not
#: the model's loss; convergence is the step test, passed in as loss inf when it failed.
NOT_A_THRESHOLD = 1.7976931348623157e308

#: Bits of the ``flags`` argument of :func:`fused_message`.
HAS_TENSIONS, HAS_IMU, IMU_ORIENTATION, WANT_COVARIANCE, FROM_PUBLISHED, NO_PUBLISH = (
    1, 2, 4, 8, 16, 32)

#: Slots of the settings segment.
(SET_MAX_ITERATIONS, SET_STEP_TOL, SET_MAX_STRAIN, SET_R, SET_USE_COM, SET_TILT_VAR_MIN,
 SET_SIZE) = range(7)
#: Slots of the info segment (written by every call).
(INFO_COST, INFO_ITERATIONS, INFO_CONVERGED, INFO_COVARIANCE_OK, INFO_ROWS, INFO_SIZE) = range(6)

# segments of the packed arrays (cdpr_fk.fusion.FusionProblem builds them in this order)
(SEG_SETTINGS, SEG_CONSTS, SEG_EA, SEG_PARAMS, SEG_ROW_WEIGHTS, SEG_MOUNT, SEG_Y, SEG_OUT,
 SEG_INFO, SEG_MODEL_RESIDUALS, SEG_SENSOR_RESIDUALS, SEG_POSE_COVARIANCE, SEG_WORK,
 SEG_FINISH_WORK) = range(14)


def segment_shapes(m: int, params_shape) -> list[tuple[int, ...]]:
    """Shapes of the packed segments for m cables, in the SEG_* order."""
    n = m + 6
    return [(SET_SIZE,), (2, 6), (m,), tuple(params_shape), (m + 6,), (3, 3), (n,),
            (output_size(m),), (INFO_SIZE,), (m + 6,), (m + 2,), (6, 6),
            (work_size(n),), (finish_work_size(m),)]


def work_size(n: int) -> int:
    """Scratch floats of :func:`fused_message` for n unknowns (layout: :func:`_views`)."""
    return 6 * n * n + 7 * n + MODEL_WORK_SIZE + SMALL_WORK_SIZE + 2 * (n - 6)


#: Scratch floats of the 3-vectors and 3x3 blocks of :func:`_views` (dR 27, Ju, R, E 9 each,
#: up, um, angles, row 3 each, A 6, wrench 6).
SMALL_WORK_SIZE = 27 + 27 + 12 + 12


@njit(cache=True)
def _views(work, n):
    """
    Carve the scratch of :func:`fused_message` (``work_size(n)``) into named views.

    Returns (J, J_try, N, N_try, A_lm, M (n, n); res, res_try, g, g_try,
    y_try, step, rhs (n,); model work; dR (3, 3, 3), Ju, R, E (3, 3); up,
    um, angles, row (3,); A (2, 3); wrench_n (6,); t_w, active (n - 6,)).
    """
    nn = n * n
    J, J_try, N = _square(work, 0, n), _square(work, nn, n), _square(work, 2 * nn, n)
    N_try, A_lm, M = _square(work, 3 * nn, n), _square(work, 4 * nn, n), _square(work, 5 * nn, n)
    o = 6 * nn
    res, res_try, g = work[o:o + n], work[o + n:o + 2 * n], work[o + 2 * n:o + 3 * n]
    g_try, y_try = work[o + 3 * n:o + 4 * n], work[o + 4 * n:o + 5 * n]
    step, rhs = work[o + 5 * n:o + 6 * n], work[o + 6 * n:o + 7 * n]
    o += 7 * n
    mwork = work[o:o + MODEL_WORK_SIZE]
    o += MODEL_WORK_SIZE
    dR = work[o:o + 27].reshape((3, 3, 3))
    Ju, R, E = _square(work, o + 27, 3), _square(work, o + 36, 3), _square(work, o + 45, 3)
    up, um, angles, row = (work[o + 54:o + 57], work[o + 57:o + 60], work[o + 60:o + 63],
                           work[o + 63:o + 66])
    A = work[o + 66:o + 72].reshape((2, 3))
    wrench_n = work[o + 72:o + 78]
    t_w = work[o + 78:o + 78 + n - 6]
    active = work[o + 72 + n:o + 72 + 2 * n - 6]
    return (J, J_try, N, N_try, A_lm, M, res, res_try, g, g_try, y_try, step, rhs, mwork, dR,
            Ju, R, E, up, um, angles, row, A, wrench_n, t_w, active)


@njit(cache=True, inline='always')
def _square(work, start, k):
    return work[start:start + k * k].reshape((k, k))


@njit(cache=True)
def imu_rows_setup(flags, imu_vec, imu_cov, var_min, um, A):
    """
    Write the measured up vector ``um`` (3,), IMU frame, and the whitening ``A`` (2, 3).

    Specific force f (``imu_vec`` (3,), ``imu_cov`` (3, 3) m^2/s^4): um =
    f / |f|, covariance P C_f P^T / |f|^2 with P = I - um um^T (only the
    direction is used). Orientation (bit IMU_ORIENTATION; ``imu_vec`` the unit
    quaternion (x, y, z, w) of the IMU frame in a gravity-aligned frame,
    ``imu_cov`` (3, 3) rad^2 about the fixed X, Y, Z axes): um = R(q)^T e_z
    (row 2 of R(q)), covariance var (I - um um^T) with var the larger of the
    roll and pitch variances (yaw does not move gravity; a correlation or
    anisotropy of the two is dropped, conservatively). In the plane normal to
    um, two unit vectors T = [t1, t2] and C = T^T Cov T + var_min I (2, 2) =
    L L^T; A = L^-1 T^T. Returns False if there is no direction (|f| = 0).
    """
    if flags & IMU_ORIENTATION:
        x, y, z, w = imu_vec[0], imu_vec[1], imu_vec[2], imu_vec[3]
        um[0] = 2.0 * (x * z - w * y)
        um[1] = 2.0 * (y * z + w * x)
        um[2] = 1.0 - 2.0 * (x * x + y * y)
        scale = 1.0
    else:
        um[0], um[1], um[2] = imu_vec[0], imu_vec[1], imu_vec[2]
        scale = math.sqrt(um[0] * um[0] + um[1] * um[1] + um[2] * um[2])
        if not (scale > 0.0 and scale < math.inf):
            return False
    for k in range(3):
        um[k] /= scale
    # t1: the base axis least aligned with um, made normal to it; t2 = um x t1
    axis = 0
    if abs(um[1]) < abs(um[axis]):
        axis = 1
    if abs(um[2]) < abs(um[axis]):
        axis = 2
    t1 = A[0]      # A's rows hold T^T until they are whitened
    t2 = A[1]
    for k in range(3):
        t1[k] = -um[axis] * um[k]
    t1[axis] += 1.0
    norm = math.sqrt(t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2])
    for k in range(3):
        t1[k] /= norm
    t2[0] = um[1] * t1[2] - um[2] * t1[1]
    t2[1] = um[2] * t1[0] - um[0] * t1[2]
    t2[2] = um[0] * t1[1] - um[1] * t1[0]
    if flags & IMU_ORIENTATION:
        var = max(imu_cov[0, 0], imu_cov[1, 1])
        c11 = var
        c12 = 0.0
        c22 = var
    else:
        c11 = c12 = c22 = 0.0
        for a in range(3):
            for b in range(3):
                c11 += t1[a] * imu_cov[a, b] * t1[b]
                c12 += t1[a] * imu_cov[a, b] * t2[b]
                c22 += t2[a] * imu_cov[a, b] * t2[b]
        s2 = scale * scale
        c11 /= s2
        c12 /= s2
        c22 /= s2
    c11 += var_min
    c22 += var_min
    # C = L L^T, L = [[l11, 0], [l21, l22]]; A = L^-1 T^T
    l11 = math.sqrt(c11)
    l21 = c12 / l11
    l22 = math.sqrt(max(c22 - l21 * l21, var_min))
    for k in range(3):
        a0 = t1[k] / l11
        A[1, k] = (t2[k] - l21 * a0) / l22
        A[0, k] = a0
    return True


@njit(cache=True)
def _normal_equations(y, res, J, row_w, flags, t_meas, t_w, um, A, Rm, R, up, Ju, dR, row, N,
                      g):
    """
    Fill N (n, n) and g (n,) of the weighted problem at y; return the cost (sum of squares).

    ``res``, ``J``: the model's residuals (m+6,) and Jacobian (m+6, n) at y;
    ``R``, ``up``, ``Ju``, ``dR``, ``row``: scratch.
    """
    n = y.size
    m = n - 6
    for k in range(n):
        g[k] = 0.0
        for c in range(n):
            N[k, c] = 0.0
    cost = 0.0
    for p in range(m + 6):
        w2 = row_w[p] * row_w[p]
        rp = res[p]
        cost += w2 * rp * rp
        for k in range(n):
            jk = J[p, k]
            if jk != 0.0:
                a = w2 * jk
                g[k] += a * rp
                for c in range(k, n):
                    N[k, c] += a * J[p, c]
    if flags & HAS_TENSIONS:
        for i in range(m):
            rt = t_w[i] * (t_meas[i] - y[6 + i])
            cost += rt * rt
            g[6 + i] -= t_w[i] * rt
            N[6 + i, 6 + i] += t_w[i] * t_w[i]
    if flags & HAS_IMU:
        rotation_into(y[3:6], R)
        up_in_imu_into(R, Rm, up)
        up_in_imu_jacobian_into(y[3:6], Rm, dR, Ju)
        for q in range(2):
            ri = 0.0
            for k in range(3):
                ri += A[q, k] * (um[k] - up[k])
            cost += ri * ri
            for j in range(3):           # d ri / d angle j
                acc = 0.0
                for k in range(3):
                    acc -= A[q, k] * Ju[k, j]
                row[j] = acc
            for j in range(3):
                g[3 + j] += row[j] * ri
                for c in range(j, 3):
                    N[3 + j, 3 + c] += row[j] * row[c]
    for k in range(n):
        for c in range(k):
            N[k, c] = N[c, k]
    return cost


@njit(cache=True)
def sensor_residuals(y, flags, t_meas, t_w, um, A, Rm, R, up, out):
    """Write the normalized sensor residuals at y into ``out`` (m+2,): load cells, IMU (or NaN)."""
    m = y.size - 6
    for i in range(m):
        out[i] = t_w[i] * (t_meas[i] - y[6 + i]) if flags & HAS_TENSIONS else math.nan
    if flags & HAS_IMU:
        rotation_into(y[3:6], R)
        up_in_imu_into(R, Rm, up)
        for q in range(2):
            ri = 0.0
            for k in range(3):
                ri += A[q, k] * (um[k] - up[k])
            out[m + q] = ri
    else:
        out[m] = out[m + 1] = math.nan


@njit(cache=True)
def pose_covariance_into(N, angles, M, X, E, cov, tension_cov):
    """
    Write the covariance N^-1: pose block (6, 6) into ``cov``, tensions into ``tension_cov``.

    Rows and columns 3..5 mapped from roll-pitch-yaw to rotations about the
    fixed X, Y, Z axes (omega = E d angles), the convention of
    ``platform_pose_with_covariance``. ``M``, ``X`` (n, n) and ``E`` (3, 3)
    are scratch. Returns False if N is singular (the matrices then zero).
    """
    n = N.shape[0]
    m = n - 6
    scale = 0.0
    for k in range(n):
        scale = max(scale, abs(N[k, k]))
        for c in range(n):
            M[k, c] = N[k, c]
            X[k, c] = 0.0
        X[k, k] = 1.0
    ok = scale > 0.0 and eliminate(M, X, 1e-14 * scale)
    if ok:
        angular_velocity_map_into(angles, E)
        # T = blockdiag(I, E): first X's rows 3..5, then its columns 3..5 (X symmetric)
        for c in range(n):
            a0, a1, a2 = X[3, c], X[4, c], X[5, c]
            for r in range(3):
                X[3 + r, c] = E[r, 0] * a0 + E[r, 1] * a1 + E[r, 2] * a2
        for r in range(n):
            a0, a1, a2 = X[r, 3], X[r, 4], X[r, 5]
            for c in range(3):
                X[r, 3 + c] = E[c, 0] * a0 + E[c, 1] * a1 + E[c, 2] * a2
        for r in range(6):
            for c in range(6):
                v = 0.5 * (X[r, c] + X[c, r])
                cov[r, c] = v
                if not math.isfinite(v):
                    ok = False
        for r in range(m):
            for c in range(m):
                tension_cov[r, c] = 0.5 * (X[6 + r, 6 + c] + X[6 + c, 6 + r])
    if not ok:
        cov[:, :] = 0.0
        tension_cov[:, :] = 0.0
    return ok


@njit(cache=True)
def _bounded_step(N, g, lam, y, active, bounded, A_lm, rhs, step, M):
    """
    Solve the damped step (N + lam diag N) d = -g into ``step``, t kept >= 0 if ``bounded``.

    Active set: a tension in ``active`` (1.0) stays at 0 (its step brings it
    there); a free one the step would make negative joins the set and the
    step is solved again. Returns False if the system is singular.
    """
    n = y.size
    for _ in range(n - 5):
        for k in range(n):
            rhs[k] = -g[k]
            for c in range(n):
                A_lm[k, c] = N[k, c]
            A_lm[k, k] += lam * max(N[k, k], 1e-300)
        if bounded:
            for i in range(n - 6):
                if active[i] != 0.0:
                    k = 6 + i
                    d = -y[k]
                    for j in range(n):
                        rhs[j] -= A_lm[j, k] * d
                        A_lm[j, k] = 0.0
                        A_lm[k, j] = 0.0
                    A_lm[k, k] = 1.0
                    rhs[k] = d
        if not solve_small_work(A_lm, rhs, step, M):
            return False
        grew = False
        if bounded:
            for i in range(n - 6):
                if active[i] == 0.0 and y[6 + i] + step[6 + i] < 0.0:
                    active[i] = 1.0
                    grew = True
        if not grew:
            return True
    return True


@njit(cache=True)
def _gauss_newton(blob, lengths_hat, wrench_n, use_com, flags, t_meas, t_w, um, A, y, work):
    """
    Minimize the weighted cost from ``y`` (overwritten by the last accepted point).

    Returns (iterations, converged, cost). On return the first buffers of
    :func:`_views` (J, N, res, g) hold the model's Jacobian and residuals
    and the normal equations at y.
    """
    settings = segment(blob, SEG_SETTINGS)
    params = segment2d(blob, SEG_PARAMS)
    row_w = segment(blob, SEG_ROW_WEIGHTS)
    Rm = segment2d(blob, SEG_MOUNT)
    n = y.size
    (J0, J_try0, N0, N_try0, A_lm, M, res0, res_try0, g0, g_try0, y_try, step, rhs, mwork, dR,
     Ju, R, _, up, _, _, row, _, _, _, active) = _views(work, n)
    bounded = (flags & HAS_TENSIONS) != 0
    for i in range(n - 6):         # project the start onto t >= 0 (bounded problem only)
        active[i] = 0.0
        if bounded and not y[6 + i] > 0.0:
            y[6 + i] = 0.0
            active[i] = 1.0
    J, J_try, N, N_try, res, res_try, g, g_try = J0, J_try0, N0, N_try0, res0, res_try0, g0, g_try0
    max_iterations = int(settings[SET_MAX_ITERATIONS])
    step_tol = settings[SET_STEP_TOL]
    evaluate_kernel_work(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, res, J,
                         mwork)
    cost = _normal_equations(y, res, J, row_w, flags, t_meas, t_w, um, A, Rm, R, up, Ju, dR,
                             row, N, g)
    lam = 0.0
    it = 0
    converged = False
    swapped = False
    while it < max_iterations and math.isfinite(cost):
        it += 1
        accepted = False
        if bounded:       # release a tension at its bound if the cost falls as it grows
            for i in range(n - 6):
                if active[i] != 0.0 and g[6 + i] < 0.0:
                    active[i] = 0.0
        for _ in range(12):
            if not _bounded_step(N, g, lam, y, active, bounded, A_lm, rhs, step, M):
                lam = max(10.0 * lam, 1e-9)
                continue
            small = True
            for k in range(n):
                if not abs(step[k]) * math.sqrt(max(N[k, k], 0.0)) <= step_tol:
                    small = False
            if small and lam == 0.0:
                converged = True
                break
            for k in range(n):
                y_try[k] = y[k] + step[k]
            evaluate_kernel_work(y_try[:6], y_try[6:], lengths_hat, wrench_n, use_com, params,
                                 True, res_try, J_try, mwork)
            cost_try = _normal_equations(y_try, res_try, J_try, row_w, flags, t_meas, t_w, um,
                                         A, Rm, R, up, Ju, dR, row, N_try, g_try)
            if cost_try <= cost:
                accepted = True
                break
            if small:          # damped and still no decrease: at the minimum to rounding
                converged = True
                break
            lam = max(10.0 * lam, 1e-9)
        if converged or not accepted:
            break
        y[:] = y_try
        res, res_try = res_try, res
        J, J_try = J_try, J
        N, N_try = N_try, N
        g, g_try = g_try, g
        swapped = not swapped
        cost = cost_try
        lam = 0.0 if lam <= 1e-9 else 0.1 * lam
    if swapped:        # the state at y back into the first buffers, where the caller reads it
        J0[:, :] = J
        N0[:, :] = N
        res0[:] = res
        g0[:] = g
    return it, converged, cost


@njit(cache=True)
def fused_message(blob, lengths_hat, wrench, has_wrench, flags, t_meas, t_var, imu_vec, imu_cov,
                  published, tension_cov):
    """
    One fused sample, checks to results, in one compiled call; returns the status code.

    ``flags``: HAS_TENSIONS (``t_meas``, ``t_var`` (m,) N, N^2), HAS_IMU
    (``imu_vec``, ``imu_cov``, see :func:`imu_rows_setup`), IMU_ORIENTATION,
    WANT_COVARIANCE (pose covariance into the blob's segment, tensions into
    ``tension_cov`` (m, m)), FROM_PUBLISHED (start from ``published[:n]``,
    the last published estimate, else from the blob's y), NO_PUBLISH (leave
    ``published`` and y alone: a cold start's candidate). ``published`` has
    the output layout (:func:`cdpr_fk.fused_output.output_size`); on status
    ok it receives the output and y the solution. The info segment gets the
    cost, iterations, convergence, whether the covariance was computed and
    the number of rows; the residual segments the normalized residuals.
    """
    settings = segment(blob, SEG_SETTINGS)
    consts = segment2d(blob, SEG_CONSTS)
    ea = segment(blob, SEG_EA)
    params = segment2d(blob, SEG_PARAMS)
    row_w = segment(blob, SEG_ROW_WEIGHTS)
    Rm = segment2d(blob, SEG_MOUNT)
    y_state = segment(blob, SEG_Y)
    out = segment(blob, SEG_OUT)
    info = segment(blob, SEG_INFO)
    model_res = segment(blob, SEG_MODEL_RESIDUALS)
    sensor_res = segment(blob, SEG_SENSOR_RESIDUALS)
    cov = segment2d(blob, SEG_POSE_COVARIANCE)
    work = segment(blob, SEG_WORK)
    m = y_state.size - 6
    n = m + 6
    info[INFO_COVARIANCE_OK] = 0.0
    if not message_input_ok(lengths_hat, wrench, has_wrench, m):
        info[INFO_COST] = math.inf
        return write_invalid_output(out, m)
    (J, _, N, _, A_lm, M, res, _, _, _, _, _, _, _, _, _, R, E, up, um, angles, _, A, wrench_n,
     t_w, _) = _views(work, n)
    use_com = False
    if has_wrench:
        for k in range(6):
            wrench_n[k] = wrench[k] * consts[1, k]
    else:
        wrench_n[:] = consts[0]
        use_com = settings[SET_USE_COM] != 0.0
    if flags & HAS_TENSIONS:
        for i in range(m):
            t_w[i] = 1.0 / math.sqrt(t_var[i]) if t_var[i] > 0.0 else 0.0
    if flags & HAS_IMU:
        if not imu_rows_setup(flags, imu_vec, imu_cov, settings[SET_TILT_VAR_MIN], um, A):
            flags &= ~(HAS_IMU | IMU_ORIENTATION)
    y = out[:n]
    if flags & FROM_PUBLISHED:
        y[:] = published[:n]
    else:
        y[:] = y_state
    it, converged, cost = _gauss_newton(blob, lengths_hat, wrench_n, use_com, flags, t_meas,
                                        t_w, um, A, y, work)
    out[n:2 * n] = res
    for p in range(n):
        model_res[p] = row_w[p] * res[p]
    sensor_residuals(y, flags, t_meas, t_w, um, A, Rm, R, up, sensor_res)
    angles[:] = y[3:6]          # before finish_output makes them canonical
    status = finish_output(out, lengths_hat, ea, settings[SET_R],
                           cost if converged else math.inf, it, 0.0, NOT_A_THRESHOLD,
                           settings[SET_MAX_STRAIN], params, J, segment(blob, SEG_FINISH_WORK))
    info[INFO_COST] = cost
    info[INFO_ITERATIONS] = it
    info[INFO_CONVERGED] = 1.0 if converged else 0.0
    info[INFO_ROWS] = m + 6 + (m if flags & HAS_TENSIONS else 0) + (2 if flags & HAS_IMU else 0)
    if status == STATUS_OK:
        if flags & WANT_COVARIANCE:
            ok = pose_covariance_into(N, angles, A_lm, M, E, cov, tension_cov)
            info[INFO_COVARIANCE_OK] = 1.0 if ok else 0.0
        if not flags & NO_PUBLISH:
            y_state[:] = out[:n]
            published[:] = out
    return status
