"""
The shared base of every forward solver: result type, interface, input checks.

:class:`Solver`, :class:`FusedSolver`, :class:`PackedArrays`,
:func:`invalid_input`, :func:`initial_tensions`; re-exported from the modules
below them: :class:`FKResult` and :func:`make_result` (:mod:`cdpr_fk.fk_result`),
the output buffer and its compiled checks (:mod:`cdpr_fk.fused_output`), the
status table and acceptance constants (:mod:`cdpr_fk.status`). Below both
:mod:`cdpr_fk.solvers` (newton, lsq, cold start) and :mod:`cdpr_fk.ufknn`; it
imports only the model and those modules, so the solver modules import
downward and never each other in a cycle.
"""
from __future__ import annotations

import time

from numba import njit
import numpy as np

# The result type, the output buffer and the status table live in modules of their own
# and are re-exported: every name stays importable from cdpr_fk.solver_base.
from .fk_result import _finite_taut_plausible, FKResult, make_result  # noqa: F401
from .fused_output import (  # noqa: F401
    _finite, _positive_and_finite, finish_output, finish_work_size, message_input_ok,
    OUT_ITERATIONS, OUT_LOSS, OUT_STATUS, OUT_STEPS, output_size, output_tail,
    write_invalid_output)
from .kinetostatics import KinetostaticModel
from .status import (  # noqa: F401
    DEFAULT_ACCEPT_LOSS, MAX_STRAIN, STABILITY_PIVOT_MIN, STATUS_DEGENERATE_PULLEY,
    STATUS_INVALID_INPUT, STATUS_NAMES, STATUS_NON_FINITE, STATUS_NOT_CONVERGED, STATUS_OK,
    STATUS_OVERSTRETCHED, STATUS_SLACK, STATUS_UNSTABLE)


def as_length_array(undeformed_lengths) -> np.ndarray:
    """
    Return the lengths as the one array type the compiled kernels are built for.

    Contiguous, writable float64 (m,): a read-only array (e.g. a robot's
    frozen arrays) is another numba type and would compile the kernels again
    on its first message (~10 s measured).
    """
    la = np.ascontiguousarray(undeformed_lengths, dtype=float)
    return la if la.flags.writeable else la.copy()


def initial_tensions(model: KinetostaticModel, pose, wrench=None) -> np.ndarray:
    """
    Guess the tensions at a pose: least-squares solution of W t = w_e.

    Clipped to the tension range (the equilibrium tensions when the pose is
    right).
    """
    W = model.wrench_matrix(pose)
    w = model.gravity_wrench(pose) if wrench is None else np.asarray(wrench, float)
    t = np.linalg.lstsq(W, model.normalized_wrench(w), rcond=None)[0]
    return np.clip(t, model.robot.tension_min, model.robot.tension_max)


class PackedArrays:
    """
    Named float64 segments of one array: one compiled-call argument instead of many.

    Each argument of a numba call costs ~0.1 us to unbox, as much as a model
    evaluation for ten of them, so a fused entry takes its settings,
    constants, state, scratch memory and output as segments of one array.
    Segment k is described by the header ``blob[3k:3k+3]`` = (start, size,
    rows); compiled code reads it with :func:`segment` / :func:`segment2d`.
    """

    def __init__(self, shapes):
        header = 3 * len(shapes)
        starts, start = [], header
        for shape in shapes:
            starts.append(start)
            start += int(np.prod(shape))
        self.blob = np.zeros(start)
        self.views = []
        for k, shape in enumerate(shapes):
            size = int(np.prod(shape))
            rows = shape[0] if len(shape) == 2 else 1
            self.blob[3 * k:3 * k + 3] = (starts[k], size, rows)
            self.views.append(self.blob[starts[k]:starts[k] + size].reshape(shape))


@njit(inline='always')
def segment(blob, k):
    """Segment k of a :class:`PackedArrays` blob, 1-D view."""
    start = int(blob[3 * k])
    return blob[start:start + int(blob[3 * k + 1])]


@njit(inline='always')
def segment2d(blob, k):
    """Segment k of a :class:`PackedArrays` blob, (rows, size / rows) view."""
    start = int(blob[3 * k])
    size = int(blob[3 * k + 1])
    rows = int(blob[3 * k + 2])
    return blob[start:start + size].reshape((rows, size // rows))


def invalid_input(model: KinetostaticModel, undeformed_lengths: np.ndarray, wrench) -> str:
    """Why an input cannot be solved ('' if it can): shape, NaN/inf, length <= 0."""
    m = model.num_cables
    if (undeformed_lengths.shape == (m,) and undeformed_lengths.dtype == np.float64
            and _positive_and_finite(undeformed_lengths)
            and (wrench is None or np.shape(wrench) == (6,)
                 and _finite(np.ascontiguousarray(wrench, dtype=float)))):
        return ''        # the common case, checked in compiled code
    names = model.robot.cable_names
    if undeformed_lengths.shape != (m,):
        return f'expected {m} undeformed lengths, got shape {undeformed_lengths.shape}'
    for i in np.flatnonzero(~np.isfinite(undeformed_lengths)):
        return f'undeformed length of {names[i]} is {undeformed_lengths[i]}'
    for i in np.flatnonzero(undeformed_lengths <= 0.0):
        return f'undeformed length of {names[i]} is {undeformed_lengths[i]:.6g} m (must be > 0)'
    if wrench is not None:
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,):
            return f'expected a wrench of 6 values, got shape {w.shape}'
        if not np.isfinite(w).all():
            return f'wrench is not finite: {w.tolist()}'
    return ''


class Solver:
    """Common interface of the warm-started solvers (see docs/core_api.md)."""

    name = 'solver'

    def __init__(self, model: KinetostaticModel, accept_loss: float = DEFAULT_ACCEPT_LOSS):
        self.model = model
        self.accept_loss = float(accept_loss)
        self._pose: np.ndarray | None = None
        self._tensions: np.ndarray | None = None
        #: Output buffer of :meth:`solve_into` (layout: :func:`output_size`), rewritten by
        #: every solve; ``out_pose``, ``out_tensions`` and ``out_elongated`` are views of it.
        self._use_output(np.full(output_size(model.num_cables), np.nan))

    def _use_output(self, out: np.ndarray) -> None:
        m = self.model.num_cables
        out[:] = np.nan
        self.out = out
        self.out_pose = out[:6]
        self.out_tensions = out[6:6 + m]
        self.out_elongated = out[2 * m + 12:3 * m + 12]

    @property
    def initialized(self) -> bool:
        return self._pose is not None

    def get_state(self):
        """Opaque snapshot of everything the next solve depends on."""
        return (None if self._pose is None else self._pose.copy(),
                None if self._tensions is None else self._tensions.copy())

    def set_state(self, state) -> None:
        pose, tensions = state
        self._pose = None if pose is None else pose.copy()
        self._tensions = None if tensions is None else tensions.copy()

    def _remember(self, result: FKResult) -> None:
        if result.acceptable:
            self._pose = result.pose.copy()
            self._tensions = result.tensions.copy()

    def initialize(self, pose, tensions, undeformed_lengths, wrench=None) -> FKResult:
        """Solve the first message from a known pose (and tensions, if known)."""
        pose = np.asarray(pose, dtype=float)
        if tensions is None:
            tensions = initial_tensions(self.model, pose, wrench)
        self._pose = pose.copy()
        self._tensions = np.asarray(tensions, dtype=float).copy()
        result = self.solve(undeformed_lengths, wrench)
        if not result.acceptable:
            self._pose = self._tensions = None
        return result

    def solve(self, undeformed_lengths, wrench=None) -> FKResult:
        """
        Solve one message, warm-started from the last accepted solution.

        Non-finite or non-positive lengths and non-finite wrenches are not
        solved: the result says ``invalid input`` and the state is unchanged.
        """
        if not self.initialized:
            raise RuntimeError('solver not initialized: call initialize() or use cold_start()')
        started = time.perf_counter()
        # contiguous float64: the one array type the compiled kernels are built for
        la = as_length_array(undeformed_lengths)
        problem = invalid_input(self.model, la, wrench)
        if problem:
            m = self.model.num_cables
            return FKResult(pose=np.full(6, np.nan), tensions=np.full(m, np.nan), iterations=0,
                            loss=float('inf'), converged=False, residuals=np.full(m + 6, np.nan),
                            undeformed_lengths=np.full(m, np.nan), model=self.model,
                            solve_time=time.perf_counter() - started, solver=self.name,
                            message=f'invalid input: {problem}')
        return self._solve(la, wrench, started)

    def _solve(self, undeformed_lengths, wrench, started) -> FKResult:  # pragma: no cover
        raise NotImplementedError

    def solve_into(self, undeformed_lengths, wrench=None) -> int:
        """
        Solve one message into :attr:`out`; return its status code (0: acceptable).

        The per-message entry of the nodes: results in preallocated buffers,
        no :class:`FKResult`. Codes index :data:`STATUS_NAMES`; the warm start
        is updated exactly as by :meth:`solve`. :meth:`result_from_output`
        builds the :class:`FKResult` of the last call when one is wanted.
        This generic version calls :meth:`solve`; the compiled solvers
        (:class:`FusedSolver`) do it in one compiled call.
        """
        result = self.solve(undeformed_lengths, wrench)
        self._last_result = result
        m = self.model.num_cables
        n = m + 6
        out = self.out
        out[:6] = result.pose
        out[6:n] = result.tensions
        out[n:2 * n] = result.residuals
        with np.errstate(all='ignore'):
            out[2 * n:2 * n + m] = result.elongated_lengths
        code = STATUS_NAMES.index(result.status) if not result.acceptable else STATUS_OK
        tail = output_tail(m)
        out[tail:tail + 4] = (result.loss, result.iterations, code, 0.0)
        return code

    def result_from_output(self, undeformed_lengths, wrench=None,
                           solve_time: float = 0.0) -> FKResult:
        """
        Return the :class:`FKResult` of the last :meth:`solve_into` (its inputs passed again).

        Off the per-message path: the nodes call it only for a failed solve or
        for diagnostics.
        """
        return self._last_result


class FusedSolver(Solver):
    """
    A solver whose whole per-message work is one compiled call.

    Subclasses set ``_kernel``, a compiled ``(blob, lengths, wrench,
    has_wrench) -> status`` that checks the input, solves, updates the warm
    start, writes :attr:`out` and returns the status code
    (:func:`finish_output`), all in compiled code; ``_blob``, its packed
    arrays (:class:`PackedArrays`); and ``_ready``, whether a warm start is
    set.
    """

    def __init__(self, model: KinetostaticModel, accept_loss: float = DEFAULT_ACCEPT_LOSS):
        super().__init__(model, accept_loss)
        self._no_wrench = np.zeros(6)

    @property
    def initialized(self) -> bool:
        return self._ready

    def _entry(self, lengths, wrench, has_wrench) -> int:
        return self._kernel(self._blob, lengths, wrench, has_wrench)

    def _invalid(self) -> int:
        """Mark :attr:`out` as an invalid input found in Python (shape, not values)."""
        return write_invalid_output(self.out, self.model.num_cables)

    def _fused(self, lengths, wrench) -> int:
        if wrench is None:
            if lengths.ndim != 1:
                return self._invalid()
            return self._kernel(self._blob, lengths, self._no_wrench, False)
        w = np.ascontiguousarray(wrench, dtype=float)
        if lengths.ndim != 1 or w.ndim != 1:
            return self._invalid()
        return self._kernel(self._blob, lengths, w, True)

    def solve_into(self, undeformed_lengths, wrench=None) -> int:
        if not self._ready:
            raise RuntimeError('solver not initialized: call initialize() or use cold_start()')
        la = as_length_array(undeformed_lengths)
        if wrench is None and la.ndim == 1:     # the common case: one compiled call
            return self._kernel(self._blob, la, self._no_wrench, False)
        return self._fused(la, wrench)

    def solve(self, undeformed_lengths, wrench=None) -> FKResult:
        if not self._ready:
            raise RuntimeError('solver not initialized: call initialize() or use cold_start()')
        started = time.perf_counter()
        la = as_length_array(undeformed_lengths)
        if wrench is None and la.ndim == 1:
            status = self._kernel(self._blob, la, self._no_wrench, False)
        else:
            status = self._fused(la, wrench)
        if status == STATUS_INVALID_INPUT:
            return self.result_from_output(la, wrench, time.perf_counter() - started)
        return FKResult.from_output(self.model, self.out, la, self.name, self.accept_loss,
                                    time.perf_counter() - started, wrench=wrench)

    def result_from_output(self, undeformed_lengths, wrench=None,
                           solve_time: float = 0.0) -> FKResult:
        m = self.model.num_cables
        if self.out[output_tail(m) + OUT_STATUS] == STATUS_INVALID_INPUT:
            la = as_length_array(undeformed_lengths)
            problem = invalid_input(self.model, la, wrench)
            return FKResult.from_output(self.model, self.out, np.full(m, np.nan), self.name,
                                        self.accept_loss, solve_time,
                                        message=f'invalid input: {problem}')
        return FKResult.from_output(self.model, self.out, undeformed_lengths, self.name,
                                    self.accept_loss, solve_time, wrench=wrench)
