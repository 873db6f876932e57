"""
The output buffer of a fused per-message entry, and the compiled code that fills it.

A fused entry (:class:`cdpr_fk.solver_base.FusedSolver`) checks the message
(:func:`message_input_ok`), solves, and ends with :func:`finish_output`:
status code (:mod:`cdpr_fk.status`, the stability gate included),
canonical roll/pitch, elongated lengths. An input it refuses gets
:func:`write_invalid_output`. Layout of the buffer: :func:`output_size`.
"""
from __future__ import annotations

import math

from numba import njit

from .pulleys import DEGENERATE_WORK_SIZE, first_degenerate_pulley_work
from .status import (
    STABILITY_PIVOT_MIN, STATUS_DEGENERATE_PULLEY, STATUS_INVALID_INPUT, STATUS_NON_FINITE,
    STATUS_NOT_CONVERGED, STATUS_OK, STATUS_OVERSTRETCHED, STATUS_SLACK, STATUS_UNSTABLE)
from .stiffness import canonical_angles_into, stability_code, stiffness_work_size

#: Offsets from :func:`output_tail` of the scalars at the end of the output buffer.
OUT_LOSS, OUT_ITERATIONS, OUT_STATUS, OUT_STEPS = range(4)


def output_size(num_cables: int) -> int:
    """
    Length of a solver's output buffer (:attr:`Solver.out`) for m cables.

    Layout, n = m + 6: y = [pose (6), tensions (m)] at [0, n), the residuals
    at [n, 2n), the elongated lengths (m, m) at [2n, 2n + m), then (from
    :func:`output_tail`) the loss, the iterations, the status code and the
    accepted steps (UFKNN) or 0.
    """
    return 3 * num_cables + 16


def output_tail(num_cables: int) -> int:
    """Index of the loss in the output buffer (then iterations, status, steps)."""
    return 2 * (num_cables + 6) + num_cables


@njit(cache=True)
def finish_work_size(num_cables):
    """Scratch floats of :func:`finish_output` for m cables."""
    return DEGENERATE_WORK_SIZE + stiffness_work_size(num_cables)


@njit(cache=True)
def _positive_and_finite(values):
    for v in values:
        if not (v > 0.0 and v < math.inf):     # NaN fails both
            return False
    return True


@njit(cache=True)
def _finite(values):
    for v in values:
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def message_input_ok(lengths_hat, wrench, has_wrench, num_cables):
    """
    Check one message in compiled code: as :func:`invalid_input` returning ''.

    m lengths, each finite and > 0; if ``has_wrench``, 6 finite wrench values.
    """
    if lengths_hat.size != num_cables or not _positive_and_finite(lengths_hat):
        return False
    return not has_wrench or (wrench.size == 6 and _finite(wrench))


@njit(cache=True)
def write_invalid_output(out, num_cables):
    """Mark ``out`` as the answer to an invalid input (NaN, loss inf); return the status code."""
    tail = 2 * (num_cables + 6) + num_cables
    out[:] = math.nan
    out[tail + OUT_LOSS] = math.inf
    out[tail + OUT_ITERATIONS] = 0.0
    out[tail + OUT_STATUS] = STATUS_INVALID_INPUT
    out[tail + OUT_STEPS] = 0.0
    return STATUS_INVALID_INPUT


@njit(cache=True)
def finish_output(out, lengths_hat, axial_stiffness, r, loss, iterations, steps, accept_loss,
                  max_strain, params, J, work):
    """
    Write the loss, iterations, status code and elongated lengths into ``out``.

    ``out`` (:func:`output_size`) holds y and the residuals already. The status
    code follows :attr:`FKResult.status` (non-finite, degenerate pulley, not
    converged, slack, overstretched, unstable); 0 is exactly
    :attr:`FKResult.acceptable`. A result that passes everything else goes
    through the stability gate (:func:`cdpr_fk.stiffness.stability_code`:
    positive-definite energy Hessian, upright) with ``J``, the residual
    Jacobian at y (the solvers have it: no evaluation here). Then the angles are made
    canonical (:func:`cdpr_fk.stiffness.canonical_angles_into`, a no-op for
    canonical ones). Elongated lengths (m) are
    l_i = (l_hat - r res_i) (1 + t_i / (E_0 A_0)_i), eq. 3. ``work``
    (:func:`finish_work_size`) is scratch. Returns the status code.
    """
    m = lengths_hat.size
    n = m + 6
    tail = 2 * n + m
    if loss != loss:
        loss = math.inf
    finite = True
    for k in range(n):
        if not math.isfinite(out[k]):
            finite = False
    degenerate_work = work[0:DEGENERATE_WORK_SIZE]
    gate_work = work[DEGENERATE_WORK_SIZE:]
    status = STATUS_OK
    if not finite:
        status = STATUS_NON_FINITE
    elif first_degenerate_pulley_work(out[:6], params, degenerate_work) > 0:
        status = STATUS_DEGENERATE_PULLEY
    elif not loss <= accept_loss:
        status = STATUS_NOT_CONVERGED
    else:
        for i in range(m):
            if not out[6 + i] >= 0.0:
                status = STATUS_SLACK
                break
        if status == STATUS_OK:
            for i in range(m):
                if not out[6 + i] <= max_strain * axial_stiffness[i]:
                    status = STATUS_OVERSTRETCHED
                    break
    if status == STATUS_OK and stability_code(J, out[:6], params, STABILITY_PIVOT_MIN,
                                              gate_work)[0] != 0:
        status = STATUS_UNSTABLE
    canonical_angles_into(out[3:6])
    for i in range(m):
        out[2 * n + i] = ((lengths_hat[i] - out[n + i] * r)
                          * (1.0 + out[6 + i] / axial_stiffness[i]))
    out[tail + OUT_LOSS] = loss
    out[tail + OUT_ITERATIONS] = iterations
    out[tail + OUT_STATUS] = status
    out[tail + OUT_STEPS] = steps
    return status
