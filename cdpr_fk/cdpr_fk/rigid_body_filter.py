"""
Compiled extended Kalman filter of the ``rigid_body`` estimator (the numba part).

:class:`cdpr_fk.rigid_body_estimator.RigidBodyEstimator` documents the
filter and calls :func:`run_interval` once per encoder sample; this module
holds only compiled code, allocates nothing and calls the one model:
:func:`cdpr_fk.rigid_body_kernel.state_derivative_into` (accelerations,
tensions and their analytic Jacobian), :func:`cdpr_fk.sensors.imu_reading_into`
(the IMU at its mount), :func:`cdpr_fk.kinetostatics.cable_state_into`
(cable lengths), :mod:`cdpr_fk.rotation` and :func:`cdpr_fk.dense_solve.eliminate`.

State ``x = [pose (6: p, Euler angles); twist (6: v_P, omega, base frame)]``
(12,) and its covariance ``P`` (12, 12), as in :mod:`cdpr_fk.dynamics`.

Time: the filter is at ``t_ns`` (int64 ns, a message stamp); an interval
runs it to the next encoder stamp. Inside it the undeformed lengths are
interpolated linearly between the two encoder samples and the buffered
measurements are applied at their own stamps, in stamp order, the model
integrated between them by classical RK4 in equal sub-steps of at most
``max_step``. Covariance: ``P <- F P F^T + Q`` per sub-step with ``F = I +
h A + (h A)^2 / 2`` (``A`` = d xdot / d x; the second-order term keeps an
undamped mode's covariance from growing by (omega h)^2 / 2 a step) and ``Q``
white angular and linear acceleration noise on the twist.

To save model evaluations, the Jacobian ``A`` that starts a sub-step may be
the one evaluated just before a measurement update at that time (the update
moves the state by little); the slope ``k1`` is always evaluated exactly.
"""
from __future__ import annotations

import math

from numba import njit

from .dense_solve import eliminate
from .kinetostatics import cable_state_into
from .rigid_body_kernel import state_derivative_into, STATE_WORK
from .rotation import angular_velocity_map_into, rotation_into
from .sensors import imu_reading_into, IMU_WORK

N = 12
# ---- settings (float64 array) ----------------------------------------------------------------
#: Spectral density of the linear acceleration noise, (m/s^2)^2 / Hz.
SET_Q_LINEAR = 0
#: Spectral density of the angular acceleration noise, (rad/s^2)^2 / Hz.
SET_Q_ANGULAR = 1
#: Longest integration sub-step, s.
SET_MAX_STEP = 2
#: Damping rate of the twist while the rest relaxation is on, 1/s (0: off).
SET_REST_RATE = 3
#: g, m/s^2 (the IMU model).
SET_GRAVITY = 4
#: Normalized-innovation gate: a measurement whose NIS / rows exceeds this is not fused (0: off).
SET_GATE = 5
#: Age, s, up to which the model Jacobian is reused instead of evaluated again (0: every time).
SET_JACOBIAN_INTERVAL = 6
#: Weight of a new sample in the running means of the normalized innovations.
SET_NIS_WEIGHT = 7
#: fusion.max_age, s: an IMU counts as active while a sample this close to the stamp came.
SET_MAX_AGE = 8
#: The winches are still once every length stayed within SET_STILL_TOLERANCE (m) this long, s.
SET_REST_DELAY = 9
SET_STILL_TOLERANCE = 10
SETTINGS_SIZE = 11
#: Floats per buffered IMU sample: reading (6), covariance (36), provided flags (2).
IMU_ROW = 44
# ---- statistics (float64 array, accumulated by run_interval; the caller resets them) ---------
STAT_IMU_USED = 0
STAT_IMU_LATE = 1
STAT_IMU_GATED = 2
STAT_IMU_NIS = 3          # running mean of NIS / rows of the fused IMU samples (NaN: none)
STAT_TENSIONS_USED = 4
STAT_TENSIONS_LATE = 5
STAT_TENSIONS_GATED = 6
STAT_TENSIONS_NIS = 7     # the same for the load cells
STAT_STEPS = 8
STAT_SINGULAR = 9         # innovation covariances that could not be solved
STAT_JACOBIANS = 10       # model Jacobians evaluated
STATS_SIZE = 11
# ---- status of run_interval ------------------------------------------------------------------
STATUS_OK = 0
STATUS_NON_FINITE = 1
STATUS_ALL_SLACK = 2


def work_size(m: int) -> int:
    """Length of the ``work`` array of :func:`run_interval` for ``m`` cables."""
    return (STATE_WORK + IMU_WORK + 12 * N            # model, IMU, 12 vectors of 12
            + 5 * N * N + N * (N + m) + m * (N + m)   # 5 (12, 12), A, d tensions
            + 6 * 18 + (6 + m) * (N + 1) * 2 + (6 + m) ** 2 + 9 * m + 64)


@njit(cache=True)
def _take(work, offset, size):
    """Return (view of ``size`` floats at ``offset``, next offset)."""
    return work[offset:offset + size], offset + size


@njit(cache=True)
def _slope(x, la, params, body, damping, k1, ten, model_work, A, dT, dummy, age, interval,
           stats):
    """
    Evaluate the slope k1 and tensions at (x, la); the Jacobian A, dT too if older than interval.

    ``age`` (1,): seconds since A and dT were evaluated (reset here when they are).
    """
    if age[0] >= interval - 1e-9:
        state_derivative_into(x, la, params, body, damping, True, k1, ten, model_work, A, dT)
        age[0] = 0.0
        stats[STAT_JACOBIANS] += 1
    else:
        state_derivative_into(x, la, params, body, damping, False, k1, ten, model_work, dummy,
                              dummy)


@njit(cache=True)
def _running_mean(stats, index, value, weight):
    old = stats[index]
    stats[index] = value if old != old else old + weight * (value - old)


@njit(cache=True)
def _interpolate(la0, la1, fraction, out):
    for i in range(out.shape[0]):
        out[i] = la0[i] + (la1[i] - la0[i]) * fraction


@njit(cache=True)
def _product_into(A, B, out):
    """Out = A B for (12, >= 12) A and (12, 12) B, skipping A's zeros (A's top rows are sparse)."""
    for i in range(N):
        for j in range(N):
            s = 0.0
            for k in range(N):
                a = A[i, k]
                if a != 0.0:
                    s += a * B[k, j]
            out[i, j] = s


@njit(cache=True)
def _propagate_covariance(P, A, h, q_linear, q_angular, F, T):
    """P <- F P F^T + Q, F = I + h A + (h A)^2 / 2 (A: the first 12 columns of d xdot / d x)."""
    _product_into(A, A, F)
    for i in range(N):
        for j in range(N):
            F[i, j] = h * A[i, j] + 0.5 * h * h * F[i, j]
        F[i, i] += 1.0
    _product_into(F, P, T)
    for i in range(N):
        for j in range(i, N):
            s = 0.0
            for k in range(N):
                s += T[i, k] * F[j, k]
            P[i, j] = s
            P[j, i] = s
    for k in range(6, 9):
        P[k, k] += q_linear * h
    for k in range(9, 12):
        P[k, k] += q_angular * h


@njit(cache=True)
def _damp_twist(x, P, factor):
    """Scale the twist and its covariance rows/columns by ``factor`` (the rest relaxation)."""
    for i in range(6, N):
        x[i] *= factor
        for j in range(N):
            P[i, j] *= factor
            P[j, i] *= factor


@njit(cache=True)
def _rk4_step(x, la_a, la_m, la_b, h, params, body, damping, k1, k2, k3, k4, y, ten,
              model_work, dummy):
    """Advance x by one RK4 step of h; ``k1`` (the slope at x, la_a) is given."""
    for i in range(N):
        y[i] = x[i] + 0.5 * h * k1[i]
    state_derivative_into(y, la_m, params, body, damping, False, k2, ten, model_work, dummy,
                          dummy)
    for i in range(N):
        y[i] = x[i] + 0.5 * h * k2[i]
    state_derivative_into(y, la_m, params, body, damping, False, k3, ten, model_work, dummy,
                          dummy)
    for i in range(N):
        y[i] = x[i] + h * k3[i]
    state_derivative_into(y, la_b, params, body, damping, False, k4, ten, model_work, dummy,
                          dummy)
    for i in range(N):
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True)
def _update(x, P, H, r, R, k, gate, S, X, PHt):
    """
    Fuse k rows: innovation ``r`` (k,), H (k, 12), R (k, k); return NIS (-1: singular, -2: gated).

    Standard EKF update, K = P H^T S^-1 with S = H P H^T + R solved by
    Gaussian elimination (``S`` (k, k), ``X`` (k, 13), ``PHt`` (12, k) work).
    """
    for i in range(N):
        for j in range(k):
            s = 0.0
            for c in range(N):
                s += P[i, c] * H[j, c]
            PHt[i, j] = s
    for i in range(k):
        for j in range(k):
            s = R[i, j]
            for c in range(N):
                s += H[i, c] * PHt[c, j]
            S[i, j] = s
        for j in range(N):            # X = [H P | r]
            X[i, j] = PHt[j, i]
        X[i, N] = r[i]
    for i in range(k):                # symmetric: average against rounding
        for j in range(i + 1, k):
            s = 0.5 * (S[i, j] + S[j, i])
            S[i, j] = s
            S[j, i] = s
    if not eliminate(S[:k, :k], X[:k, :], 0.0):
        return -1.0
    nis = 0.0
    for i in range(k):
        nis += r[i] * X[i, N]
    if gate > 0.0 and nis > gate * k:
        return -2.0
    for i in range(N):
        s = 0.0
        for j in range(k):
            s += PHt[i, j] * X[j, N]
        x[i] += s
    for i in range(N):
        for j in range(i, N):
            s = 0.0
            for c in range(k):
                s += PHt[i, c] * X[c, j]
            P[i, j] -= s
            if j != i:
                P[j, i] = P[i, j]
    return nis


@njit(cache=True)
def _imu_rows(x, x_lin, zhat, J, A, z, cov, mask, H, r, R):
    """Rows of the IMU update linearized at x_lin (the innovation corrected to x); returns k."""
    k = 0
    for block in range(2):
        if mask[block] == 0.0:
            continue
        for a_ in range(3):
            row = 3 * block + a_
            for c in range(N):
                s = J[row, c]
                for b_ in range(6):
                    s += J[row, 12 + b_] * A[6 + b_, c]
                H[k + a_, c] = s
            e = z[row] - zhat[row]
            for c in range(N):
                e -= H[k + a_, c] * (x[c] - x_lin[c])
            r[k + a_] = e
        for a_ in range(3):
            for b_ in range(3):
                R[k + a_, k + b_] = cov[3 * block + a_, 3 * block + b_]
        k += 3
    return k


@njit(cache=True)
def _tension_rows(x, x_lin, ten_lin, dT, z, var, H, r, R):
    """Rows of the load-cell update linearized at x_lin; returns k (= m)."""
    m = z.shape[0]
    for i in range(m):
        e = z[i] - ten_lin[i]
        for c in range(N):
            H[i, c] = dT[i, c]
            e -= dT[i, c] * (x[c] - x_lin[c])
        r[i] = e
        for j in range(m):
            R[i, j] = 0.0
        R[i, i] = var[i]
    return m


@njit(cache=True)
def run_interval(x, P, t_ns, stamp_ns, la0, la1, rest, settings, params, body, damping, mount,
                 imu_stamps, imu_data, ten_stamps, ten_data, ring, stats, k1, A, age, have_k1,
                 ten_out, work, dummy):
    """
    Run the filter (x (12,), P (12, 12), in place) from ``t_ns`` to ``stamp_ns`` (>= t_ns).

    ``la0`` / ``la1`` (m,): undeformed lengths at t_ns / stamp_ns; ``rest``:
    apply the rest relaxation (``settings[SET_REST_RATE]``). Buffered IMU
    samples ``imu_stamps`` (n,) int64 ns, ``imu_data`` (n, :data:`IMU_ROW`):
    [specific force; rate] (6, IMU frame), their covariance (36, 6 x 6 block
    diagonal, row-major), provided flags (2: specific force, rate); load
    cells ``ten_stamps``, ``ten_data`` (n, 2 m): tensions N, variances N^2.
    Both are ring buffers in
    arrival (= stamp) order: ``ring`` (int64) = [imu head, imu count, load-cell
    head, load-cell count, stamp of the last fused IMU sample (ns)], updated
    here. Pending samples stamped in [t_ns, stamp_ns] are fused at their
    stamps, older ones counted late and dropped, newer ones kept.
    ``k1`` (12,), ``A`` (12, 12 + m): the slope and Jacobian at (x, la0),
    valid if ``have_k1``; ``age`` (1,) seconds since A was evaluated (it is
    again once older than ``settings[SET_JACOBIAN_INTERVAL]``). On return
    they hold those at (x, la1) for the next interval (A possibly older, or
    at the state before the last update), and ``ten_out`` (m,) the tensions
    at (x, la1). ``stamp_ns ==
    t_ns`` fuses what is stamped then and integrates nothing (``la0`` must
    then be ``la1``). ``mount`` (12,) IMU mount, empty without one.
    Returns the status.
    """
    m = la0.shape[0]
    off = 0
    model_work, off = _take(work, off, STATE_WORK)
    imu_work, off = _take(work, off, IMU_WORK)
    k2, off = _take(work, off, N)
    k3, off = _take(work, off, N)
    k4, off = _take(work, off, N)
    y, off = _take(work, off, N)
    x_lin, off = _take(work, off, N)
    zhat, off = _take(work, off, 6)
    ten, off = _take(work, off, m)
    ten_lin, off = _take(work, off, m)
    la_now, off = _take(work, off, m)
    la_m, off = _take(work, off, m)
    la_b, off = _take(work, off, m)
    buf, off = _take(work, off, N * N)
    F = buf.reshape((N, N))
    buf, off = _take(work, off, N * N)
    T = buf.reshape((N, N))
    buf, off = _take(work, off, m * (N + m))
    dT = buf.reshape((m, N + m))
    buf, off = _take(work, off, 6 * 18)
    J = buf.reshape((6, 18))
    kmax = 6 if m < 6 else m
    buf, off = _take(work, off, kmax * N)
    H = buf.reshape((kmax, N))
    r, off = _take(work, off, kmax)
    buf, off = _take(work, off, kmax * kmax)
    R = buf.reshape((kmax, kmax))
    buf, off = _take(work, off, kmax * kmax)
    S = buf.reshape((kmax, kmax))
    buf, off = _take(work, off, kmax * (N + 1))
    X = buf.reshape((kmax, N + 1))
    buf, off = _take(work, off, N * kmax)
    PHt = buf.reshape((N, kmax))

    q_lin, q_ang = settings[SET_Q_LINEAR], settings[SET_Q_ANGULAR]
    max_step, gate, gravity = settings[SET_MAX_STEP], settings[SET_GATE], settings[SET_GRAVITY]
    rest_rate = settings[SET_REST_RATE] if rest else 0.0
    has_mount = mount.shape[0] == 12
    total = (stamp_ns - t_ns) * 1e-9
    # drop late samples (stamped before the filter's time): they cannot be fused any more
    cap_imu, cap_ten = imu_stamps.shape[0], ten_stamps.shape[0]
    while ring[1] > 0 and imu_stamps[ring[0]] < t_ns:
        stats[STAT_IMU_LATE] += 1
        ring[0] = (ring[0] + 1) % cap_imu
        ring[1] -= 1
    while ring[3] > 0 and ten_stamps[ring[2]] < t_ns:
        stats[STAT_TENSIONS_LATE] += 1
        ring[2] = (ring[2] + 1) % cap_ten
        ring[3] -= 1
    jac_interval = settings[SET_JACOBIAN_INTERVAL]
    la_now[:] = la0
    if not have_k1:
        age[0] = math.inf
        _slope(x, la_now, params, body, damping, k1, ten, model_work, A, dT, dummy, age,
               jac_interval, stats)
    s_now = 0.0
    lin_valid = False                      # x_lin, zhat, J, ten_lin, dT, A are at the time s_now
    while True:
        # next event: the earlier of the pending IMU and load-cell samples within the interval
        ev_ns = stamp_ns + 1
        kind = 0
        i_imu, i_ten = ring[0], ring[2]
        if ring[1] > 0 and imu_stamps[i_imu] <= stamp_ns and has_mount:
            ev_ns = imu_stamps[i_imu]
            kind = 1
        if ring[3] > 0 and ten_stamps[i_ten] <= stamp_ns and ten_stamps[i_ten] < ev_ns:
            ev_ns = ten_stamps[i_ten]
            kind = 2
        s_target = total if kind == 0 else (ev_ns - t_ns) * 1e-9
        span = s_target - s_now
        if span > 0.0:                     # integrate from s_now to s_target in equal sub-steps
            n_steps = int(math.ceil(span / max_step - 1e-9))
            if n_steps < 1:
                n_steps = 1
            h = span / n_steps
            for step in range(n_steps):
                s0 = s_now + step * h
                _interpolate(la0, la1, (s0 + 0.5 * h) / total, la_m)
                _interpolate(la0, la1, (s0 + h) / total, la_b)
                if step > 0:               # the slope (and Jacobian) at the sub-step's start
                    _slope(x, la_now, params, body, damping, k1, ten, model_work, A, dT, dummy,
                           age, jac_interval, stats)
                _rk4_step(x, la_now, la_m, la_b, h, params, body, damping, k1, k2, k3, k4, y,
                          ten, model_work, dummy)
                _propagate_covariance(P, A, h, q_lin, q_ang, F, T)
                if rest_rate > 0.0:
                    _damp_twist(x, P, math.exp(-rest_rate * h))
                la_now[:] = la_b
                age[0] += h
                stats[STAT_STEPS] += 1
            s_now = s_target
            lin_valid = False
            # slope (and Jacobian) at the new point, for an update there and the next step
            _slope(x, la_now, params, body, damping, k1, ten, model_work, A, dT, dummy, age,
                   jac_interval, stats)
        if kind == 0:
            break
        if not lin_valid:               # linearize the measurements at this state
            for c in range(N):
                x_lin[c] = x[c]
            for i in range(m):
                ten_lin[i] = ten[i]
            if has_mount:
                imu_reading_into(x[0:6], x[6:12], k1[6:12], mount, gravity, True, zhat, J,
                                 imu_work)
            lin_valid = True
        if kind == 1:
            row = imu_data[i_imu]
            k = _imu_rows(x, x_lin, zhat, J, A, row[0:6], row[6:42].reshape((6, 6)),
                          row[42:44], H, r, R)
            nis = _update(x, P, H, r, R, k, gate, S, X, PHt) if k > 0 else -3.0
            if nis >= 0.0:
                stats[STAT_IMU_USED] += 1
                _running_mean(stats, STAT_IMU_NIS, nis / k, settings[SET_NIS_WEIGHT])
            elif nis == -2.0:
                stats[STAT_IMU_GATED] += 1
            elif nis == -1.0:
                stats[STAT_SINGULAR] += 1
            ring[4] = imu_stamps[i_imu]
            ring[0] = (i_imu + 1) % cap_imu
            ring[1] -= 1
        else:
            k = _tension_rows(x, x_lin, ten_lin, dT, ten_data[i_ten, 0:m],
                              ten_data[i_ten, m:2 * m], H, r, R)
            nis = _update(x, P, H, r, R, k, gate, S, X, PHt)
            if nis >= 0.0:
                stats[STAT_TENSIONS_USED] += 1
                _running_mean(stats, STAT_TENSIONS_NIS, nis / k, settings[SET_NIS_WEIGHT])
            elif nis == -2.0:
                stats[STAT_TENSIONS_GATED] += 1
            else:
                stats[STAT_SINGULAR] += 1
            ring[2] = (i_ten + 1) % cap_ten
            ring[3] -= 1
        # the exact slope (and tensions) at the updated state; A stays the one at x_lin
        state_derivative_into(x, la_now, params, body, damping, False, k1, ten, model_work,
                              dummy, dummy)
    for i in range(m):
        ten_out[i] = ten[i]
    while not has_mount and ring[1] > 0 and imu_stamps[ring[0]] <= stamp_ns:
        ring[0] = (ring[0] + 1) % cap_imu      # no mount: nothing to fuse them with
        ring[1] -= 1
    for c in range(N):
        if not math.isfinite(x[c]):
            return STATUS_NON_FINITE
        for j in range(N):
            if not math.isfinite(P[c, j]):
                return STATUS_NON_FINITE
    taut = False
    for i in range(m):
        if ten[i] > 0.0:
            taut = True
    if not taut:
        return STATUS_ALL_SLACK
    return STATUS_OK


@njit(cache=True)
def outputs_into(x, P, k1, params, pose, elongated, acceleration, twist, pose_cov, twist_cov,
                 work):
    """
    Write the published quantities of the state (x, P).

    ``pose`` (6,); ``acceleration`` (6,) [a_P; alpha] (base frame) copied
    from the last model evaluation (``k1[6:12]``); ``elongated`` (m,) the
    cable lengths L_i (pulley arc included); ``twist`` (6,) [R^T v_P; R^T omega] (platform frame);
    ``pose_cov`` (6, 6) in (x, y, z, rotation about the fixed X, Y, Z axes);
    ``twist_cov`` (6, 6) of ``twist`` (first order, through R(angles) too).
    ``work`` (>= 300,).
    """
    m = elongated.shape[0]
    R = work[0:9].reshape((3, 3))
    E = work[9:18].reshape((3, 3))
    Jt = work[18:90].reshape((6, 12))
    Jp = work[90:162].reshape((6, 12))
    tmp = work[162:234].reshape((6, 12))
    rb, u, nv = work[234:237], work[237:240], work[240:243]
    for c in range(6):
        pose[c] = x[c]
        acceleration[c] = k1[6 + c]
    rotation_into(x[3:6], R)
    angular_velocity_map_into(x[3:6], E)
    for i in range(m):
        bad, length, free, kappa = cable_state_into(x[0:3], R, params, i, rb, u, nv)
        elongated[i] = length
    v, om = x[6:9], x[9:12]
    # twist in the platform frame: d(R^T w)/d theta = R^T [w]x (small rotation, base frame)
    Jt[:, :] = 0.0
    Jp[:, :] = 0.0
    for a_ in range(3):
        twist[a_] = R[0, a_] * v[0] + R[1, a_] * v[1] + R[2, a_] * v[2]
        twist[3 + a_] = R[0, a_] * om[0] + R[1, a_] * om[1] + R[2, a_] * om[2]
        for b_ in range(3):
            Jt[a_, 6 + b_] = R[b_, a_]
            Jt[3 + a_, 9 + b_] = R[b_, a_]
        Jp[a_, a_] = 1.0
        for b_ in range(3):
            Jp[3 + a_, 3 + b_] = E[a_, b_]
    for blk in range(2):
        w = x[6 + 3 * blk:9 + 3 * blk]
        # R^T [w]x E: column j = R^T (w x E e_j)
        for j in range(3):
            c0 = w[1] * E[2, j] - w[2] * E[1, j]
            c1 = w[2] * E[0, j] - w[0] * E[2, j]
            c2 = w[0] * E[1, j] - w[1] * E[0, j]
            for a_ in range(3):
                Jt[3 * blk + a_, 3 + j] = R[0, a_] * c0 + R[1, a_] * c1 + R[2, a_] * c2
    _sandwich(Jp, P, tmp, pose_cov)
    _sandwich(Jt, P, tmp, twist_cov)


@njit(cache=True)
def _sandwich(J, P, tmp, out):
    """Out = J P J^T for J (6, 12), P (12, 12); ``tmp`` (6, 12) work."""
    for i in range(6):
        for j in range(N):
            s = 0.0
            for c in range(N):
                s += J[i, c] * P[c, j]
            tmp[i, j] = s
    for i in range(6):
        for j in range(i, 6):
            s = 0.0
            for c in range(N):
                s += tmp[i, c] * J[j, c]
            out[i, j] = s
            out[j, i] = s
