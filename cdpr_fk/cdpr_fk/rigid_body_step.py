"""
One encoder sample of the ``rigid_body`` estimator in one compiled call, and its buffers.

The per-message entry :func:`step` of
:class:`cdpr_fk.rigid_body_estimator.RigidBodyEstimator`: the checks of the
stamp, the rest detection, the IMU's activity, the filter interval
(:func:`cdpr_fk.rigid_body_filter.run_interval`) and the published outputs
(:func:`cdpr_fk.rigid_body_filter.outputs_into`). Calling one kernel with
few arguments, instead of several from Python, is what keeps the cost per
message low (numba dispatch grows with the arguments, numpy's small-array
operations cost more than the arithmetic; bench/estimator_cost.py measures
the whole).

Everything lives in a few preallocated arrays (views of them are the
estimator's output buffers):

* ``block`` (float64, :func:`block_offsets`): state x (12), covariance P
  (144), slope k1 (12), Jacobian A (12 (12 + m)), its age (1), pose (6),
  elongated lengths (m), acceleration (6), platform-frame twist (6), pose
  covariance (36), twist covariance (36), tensions (m), the lengths where
  the winches were last seen moving (m), the previous sample's lengths (m);
* ``ints`` (int64, ``INT_*``): ring heads and counts, the last fused IMU
  stamp, the filter's stamp, when the winches were last seen moving, and
  flags;
* the IMU ring ``imu_stamps`` (C,) / ``imu_data`` (C, IMU_ROW) and the
  load-cell ring ``ten_stamps`` (C,) / ``ten_data`` (C, 2 m).
"""
from __future__ import annotations

from numba import njit
import numpy as np

from . import rigid_body_filter as rbf

N = 12
# ---- ints ------------------------------------------------------------------------------------
INT_IMU_HEAD, INT_IMU_COUNT, INT_TEN_HEAD, INT_TEN_COUNT, INT_IMU_LAST = 0, 1, 2, 3, 4
INT_T_NS = 5           # the filter's stamp, ns
INT_STILL_SINCE = 6    # stamp since which the winches are still, ns
INT_HAVE_K1 = 7        # k1 and A hold the slope and Jacobian at (x, previous lengths)
INT_AT_REST = 8        # out: the winches are still (rest_delay passed)
INT_IMU_ACTIVE = 9     # out: an IMU sample fused or pending within max_age of the stamp
INT_MOVING = 10        # 0 until the first sample of a seed (no still reference yet)
INTS_SIZE = 11
# ---- status of step (besides rigid_body_filter's) --------------------------------------------
STATUS_BACKWARDS = 10
STATUS_GAP = 11


@njit(cache=True)
def block_offsets(m):
    """
    Return the offsets into ``block`` for m cables, and its size.

    (x, P, k1, A, age, pose, elongated, acceleration, twist, pose covariance,
    twist covariance, tensions, still reference, previous lengths, size).
    """
    x = 0
    P = x + N
    k1 = P + N * N
    A = k1 + N
    age = A + N * (N + m)
    pose = age + 1
    elong = pose + 6
    acc = elong + m
    twist = acc + 6
    pcov = twist + 6
    tcov = pcov + 36
    ten = tcov + 36
    still = ten + m
    lprev = still + m
    return x, P, k1, A, age, pose, elong, acc, twist, pcov, tcov, ten, still, lprev, lprev + m


@njit(cache=True)
def _imu_alive(ints, imu_stamps, stamp_ns, max_age_ns):
    oldest = stamp_ns - max_age_ns
    count = ints[INT_IMU_COUNT]
    if count > 0:
        newest = (ints[INT_IMU_HEAD] + count - 1) % imu_stamps.shape[0]
        if imu_stamps[newest] >= oldest:
            return True
    return ints[INT_IMU_LAST] != 0 and ints[INT_IMU_LAST] >= oldest


@njit(cache=True)
def step(block, ints, stamp_ns, lengths, max_gap_ns, settings, params, body, damping, mount,
         imu_stamps, imu_data, ten_stamps, ten_data, stats, work, dummy):
    """
    Run the filter to the encoder sample (``stamp_ns``, ``lengths`` (m,)); return the status.

    ``rigid_body_filter.STATUS_OK`` (the outputs in ``block`` are that
    sample's), ``STATUS_NON_FINITE`` / ``STATUS_ALL_SLACK`` (the estimate is
    not to be published), :data:`STATUS_BACKWARDS` (the stamp is before the
    filter's) or :data:`STATUS_GAP` (more than ``max_gap_ns`` after it): the
    caller re-seeds. A duplicate stamp integrates nothing (new lengths at
    that instant replace the old).
    """
    m = lengths.shape[0]
    (ox, oP, ok1, oA, oage, opose, oelong, oacc, otwist, opcov, otcov, oten, ostill, olprev,
     _) = block_offsets(m)
    t_ns = ints[INT_T_NS]
    if stamp_ns < t_ns:
        return STATUS_BACKWARDS
    if stamp_ns - t_ns > max_gap_ns:
        return STATUS_GAP
    lprev = block[olprev:olprev + m]
    still = block[ostill:ostill + m]
    if stamp_ns == t_ns:
        for i in range(m):
            if lprev[i] != lengths[i]:
                ints[INT_HAVE_K1] = 0       # new lengths at the same instant: slope again
            lprev[i] = lengths[i]
    # the winches are still since the last sample that moved any length beyond the tolerance
    tol = settings[rbf.SET_STILL_TOLERANCE]
    moved = ints[INT_MOVING] == 0
    for i in range(m):
        if abs(lengths[i] - still[i]) > tol:
            moved = True
    if moved:
        still[:] = lengths
        ints[INT_STILL_SINCE] = stamp_ns
        ints[INT_MOVING] = 1
    delay_ns = settings[rbf.SET_REST_DELAY] * 1e9
    at_rest = settings[rbf.SET_REST_RATE] > 0.0 and stamp_ns - ints[INT_STILL_SINCE] >= delay_ns
    imu_active = _imu_alive(ints, imu_stamps, stamp_ns,
                            np.int64(settings[rbf.SET_MAX_AGE] * 1e9))
    ints[INT_AT_REST] = 1 if at_rest else 0
    ints[INT_IMU_ACTIVE] = 1 if imu_active else 0
    x = block[ox:ox + N]
    P = block[oP:oP + N * N].reshape((N, N))
    k1 = block[ok1:ok1 + N]
    A = block[oA:oA + N * (N + m)].reshape((N, N + m))
    status = rbf.run_interval(x, P, t_ns, stamp_ns, lprev, lengths, at_rest and not imu_active,
                              settings, params, body, damping, mount, imu_stamps, imu_data,
                              ten_stamps, ten_data, ints[0:5], stats, k1, A,
                              block[oage:oage + 1], ints[INT_HAVE_K1] != 0,
                              block[oten:oten + m], work, dummy)
    if status != rbf.STATUS_OK:
        return status                   # k1 and A are not valid: the next call evaluates them
    ints[INT_HAVE_K1] = 1
    ints[INT_T_NS] = stamp_ns
    lprev[:] = lengths
    rbf.outputs_into(x, P, k1, params, block[opose:opose + 6], block[oelong:oelong + m],
                     block[oacc:oacc + 6], block[otwist:otwist + 6],
                     block[opcov:opcov + 36].reshape((6, 6)),
                     block[otcov:otcov + 36].reshape((6, 6)), work)
    return status


@njit(cache=True)
def ring_slot(stamps, ints, head_index, stamp_ns):
    """Return the slot of a new sample in a ring (the oldest dropped when full) and 1 if it was."""
    capacity = stamps.shape[0]
    dropped = 0
    if ints[head_index + 1] == capacity:
        ints[head_index] = (ints[head_index] + 1) % capacity
        ints[head_index + 1] -= 1
        dropped = 1
    k = (ints[head_index] + ints[head_index + 1]) % capacity
    ints[head_index + 1] += 1
    stamps[k] = stamp_ns
    return k, dropped


@njit(cache=True)
def store_imu(stamps, data, ints, stamp_ns, force, force_cov, rate, rate_cov, has_force,
              has_rate, model_variance):
    """Buffer one IMU sample (covariance + model variance on the force); 1 if one fell out."""
    k, dropped = ring_slot(stamps, ints, INT_IMU_HEAD, stamp_ns)
    row = data[k]
    row[:] = 0.0
    if has_force:
        for i in range(3):
            row[i] = force[i]
            for j in range(3):
                row[6 + 6 * i + j] = force_cov[i, j]
            row[6 + 7 * i] += model_variance
        row[42] = 1.0
    if has_rate:
        for i in range(3):
            row[3 + i] = rate[i]
            for j in range(3):
                row[6 + 6 * (3 + i) + 3 + j] = rate_cov[i, j]
        row[43] = 1.0
    return dropped


@njit(cache=True)
def store_tensions(stamps, data, ints, stamp_ns, tensions, variances):
    """Buffer one load-cell sample (tensions N, variances N^2); 1 if one fell out."""
    k, dropped = ring_slot(stamps, ints, INT_TEN_HEAD, stamp_ns)
    m = tensions.shape[0]
    for i in range(m):
        data[k, i] = tensions[i]
        data[k, m + i] = variances[i]
    return dropped


@njit(cache=True)
def drop_before(stamps, ints, head_index, stamp_ns):
    """Forget the buffered samples of a ring stamped before ``stamp_ns``."""
    capacity = stamps.shape[0]
    while ints[head_index + 1] > 0 and stamps[ints[head_index]] < stamp_ns:
        ints[head_index] = (ints[head_index] + 1) % capacity
        ints[head_index + 1] -= 1
