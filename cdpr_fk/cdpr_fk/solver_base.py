"""
The shared base of every forward solver: result type, interface, input checks.

:class:`FKResult`, :class:`Solver`, :func:`make_result`, :func:`invalid_input`,
:func:`initial_tensions`, the acceptance constants and the small compiled
helpers they use. Below both :mod:`cdpr_fk.solvers` (newton, lsq, cold
start) and :mod:`cdpr_fk.ufknn`; it imports only :mod:`cdpr_fk.kinetostatics`,
so the solver modules import downward and never each other in a cycle.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import time

from numba import njit
import numpy as np

from .kinetostatics import first_degenerate_pulley, KinetostaticModel

#: Loss at or below which a solve counts as converged. Loss 1e-12 bounds the
#: length residuals by r * 1e-6 = 0.4 um and the wrench residuals by
#: 1e-6 m_E g / sqrt(mu) = 1e-5 N (CRAFT-like robot): two to three orders of
#: magnitude below the 0.01 mm / 0.01 N accuracy targets.
DEFAULT_ACCEPT_LOSS = 1e-12

#: Largest cable strain t / (E_0 A_0) of an acceptable solution. Steel and
#: polymer cables leave their linear elastic range well below 5 %.
MAX_STRAIN = 0.05

#: Outcome codes of the fused entries (:meth:`Solver.solve_into`), index = code;
#: the names are those of :attr:`FKResult.status`. Precedence (first that applies):
#: invalid_input, non_finite, degenerate_pulley, not_converged, slack, overstretched.
STATUS_NAMES = ('ok', 'invalid_input', 'non_finite', 'not_converged', 'slack', 'overstretched',
                'degenerate_pulley')
STATUS_OK = 0
STATUS_INVALID_INPUT = 1
STATUS_DEGENERATE_PULLEY = 6


def as_length_array(undeformed_lengths) -> np.ndarray:
    """
    Return the lengths as the one array type the compiled kernels are built for.

    Contiguous, writable float64 (m,): a read-only array (e.g. a robot's
    frozen arrays) is another numba type and would compile the kernels again
    on its first message (~10 s measured).
    """
    la = np.ascontiguousarray(undeformed_lengths, dtype=float)
    return la if la.flags.writeable else la.copy()


def output_size(num_cables: int) -> int:
    """
    Length of a solver's output buffer (:attr:`Solver.out`) for m cables.

    Layout, n = m + 6: y = [pose (6), tensions (m)] at [0, n), the residuals
    at [n, 2n), the elongated lengths (m, m) at [2n, 2n + m), then the loss,
    the iterations, the status code and the accepted steps (UFKNN) or 0.
    """
    return 3 * num_cables + 16


@dataclass(eq=False)
class FKResult:
    """
    Outcome of one forward geometrico-static solve (any solver).

    Attributes
    ----------
    pose : array, shape (6,)
        [x, y, z, phi, theta, psi] of P in the base frame, m and rad.
    tensions : array, shape (m,)
        Cable tensions, N.
    iterations : int
        Solver iterations (function evaluations for ``lsq``).
    loss : float
        Final loss, eq. (10).
    converged : bool
        loss at most the solver's threshold.
    residuals : array, shape (m+6,)
        The model's dimensionless residuals at the solution.
    min_hessian_eigenvalue : float
        Smallest eigenvalue of the energy Hessian (> 0: stable); nan if not computed.

    Derived (properties): ``elongated_lengths`` (m,) m; ``length_residuals``
    (m,) m = l_hat - xi(s, t); ``wrench_residuals`` (6,) N and N m = w_e - W t;
    ``slack``, ``below_min``, ``above_max`` (m,) bool; ``max_strain``;
    ``taut``, ``finite``, ``plausible``, ``status``. ``acceptable`` (converged,
    finite, taut and plausible: the only results a node publishes) is computed
    at construction.

    """

    pose: np.ndarray
    tensions: np.ndarray
    iterations: int
    loss: float
    converged: bool
    residuals: np.ndarray
    undeformed_lengths: np.ndarray = field(repr=False)
    model: KinetostaticModel = field(repr=False)
    solve_time: float = 0.0
    solver: str = ''
    message: str = ''
    min_hessian_eigenvalue: float = float('nan')
    acceptable: bool = field(init=False)
    #: Index of the first cable whose pulley geometry is degenerate at ``pose``, -1 if none.
    degenerate_cable: int = field(init=False)

    def __post_init__(self):
        # Computed once, in compiled code: this is checked for every message at 1 kHz.
        self.acceptable = bool(self.converged) and _finite_taut_plausible(
            self.pose, self.tensions, self.model.axial_stiffness, MAX_STRAIN)
        self._check_pulleys()

    def _check_pulleys(self) -> None:
        # A pose whose anchor point is inside or on the axis of a pulley: the model
        # clamps there, so such a "solution" is not one (status degenerate_pulley).
        # (compiled; a NaN pose is not degenerate)
        self.degenerate_cable = self.model.first_degenerate_cable(self.pose)
        if self.degenerate_cable >= 0:
            self.acceptable = False
            self.message += (f'; degenerate pulley geometry at cable '
                             f'{self.model.robot.cable_names[self.degenerate_cable]} '
                             '(anchor point within 2 pulley radii of the pulley centre, '
                             'or on the swivel axis)')

    @classmethod
    def from_output(cls, model: KinetostaticModel, out: np.ndarray, undeformed_lengths,
                    solver: str, accept_loss: float, solve_time: float,
                    message: str = '') -> 'FKResult':
        """
        Build a result from a fused entry's output buffer (see :func:`output_size`).

        One copy of the buffer (pose, tensions and residuals are views of it);
        ``acceptable`` is the status code the compiled entry computed, the same
        test as :meth:`__post_init__` (a test checks that they agree).
        """
        m = model.num_cables
        n = m + 6
        c = out.copy()
        tail = 2 * n + m
        loss, iterations, status = c[tail:tail + 3].tolist()
        converged = status != STATUS_INVALID_INPUT and loss <= accept_loss
        if not message:
            message = 'converged' if converged else 'loss above threshold'
        result = object.__new__(cls)
        result.__dict__ = {
            'pose': c[:6], 'tensions': c[6:n], 'iterations': int(iterations), 'loss': loss,
            'converged': converged, 'residuals': c[n:2 * n],
            'undeformed_lengths': undeformed_lengths, 'model': model, 'solve_time': solve_time,
            'solver': solver, 'message': message, 'min_hessian_eigenvalue': math.nan,
            'acceptable': status == STATUS_OK}
        result._check_pulleys()
        return result

    @property
    def length_residuals(self) -> np.ndarray:
        return self.residuals[:self.model.num_cables] * self.model.r

    @property
    def wrench_residuals(self) -> np.ndarray:
        return self.model.split_residuals(self.residuals)[1]

    @property
    def elongated_lengths(self) -> np.ndarray:
        """l_i(s) (eq. 7), from xi = l_hat - length residual and eq. 3 (no second IK)."""
        with np.errstate(all='ignore'):
            return ((self.undeformed_lengths - self.length_residuals)
                    * (1.0 + self.tensions / self.model.axial_stiffness))

    @property
    def slack(self) -> np.ndarray:
        return self.tensions < 0.0

    @property
    def below_min(self) -> np.ndarray:
        return self.tensions < self.model.robot.tension_min

    @property
    def above_max(self) -> np.ndarray:
        return self.tensions > self.model.robot.tension_max

    @property
    def max_strain(self) -> float:
        with np.errstate(all='ignore'):
            strain = float(np.max(self.tensions / self.model.axial_stiffness, initial=0.0))
        return strain if np.isfinite(strain) else float('inf')

    @property
    def taut(self) -> bool:
        """No cable is slack (every tension >= 0)."""
        return bool(self.tensions.min(initial=0.0) >= 0.0) and not np.isnan(self.tensions).any()

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.pose).all() and np.isfinite(self.tensions).all())

    @property
    def plausible(self) -> bool:
        """
        Cable strains t / (E_0 A_0) at most :data:`MAX_STRAIN`.

        A converged solution may need cables stretched far beyond any real
        cable's elastic range (e.g. lengths far too short for the frame); the
        massless linear-elastic model means nothing there.
        """
        return self.max_strain <= MAX_STRAIN

    @property
    def status(self) -> str:
        """
        Return one word for diagnostics.

        One of ok, invalid_input, non_finite, degenerate_pulley, not_converged,
        slack or overstretched.
        """
        if self.message.startswith('invalid input'):
            return 'invalid_input'
        if not self.finite:
            return 'non_finite'
        if self.degenerate_cable >= 0:
            return 'degenerate_pulley'
        if not self.converged:
            return 'not_converged'
        if not self.taut:
            return 'slack'
        if not self.plausible:
            return 'overstretched'
        return 'ok'


@njit(cache=True)
def _finite_taut_plausible(pose, tensions, axial_stiffness, max_strain):
    """
    Every pose and tension finite, every tension >= 0, every strain <= max_strain.

    (A NaN fails every comparison, so it is caught by the tension tests.)
    """
    if tensions.size == 0:
        return False
    for k in range(pose.size):
        if not math.isfinite(pose[k]):
            return False
    for i in range(tensions.size):
        if not (tensions[i] >= 0.0 and tensions[i] <= max_strain * axial_stiffness[i]):
            return False
    return True


def make_result(model: KinetostaticModel, pose, tensions, undeformed_lengths, wrench,
                iterations: int, started: float, solver: str, accept_loss: float,
                message: str = '', residuals: np.ndarray | None = None,
                loss: float | None = None) -> FKResult:
    """Assemble an :class:`FKResult` from a solution (residuals and loss computed if not given)."""
    pose = np.asarray(pose, dtype=float)
    tensions = np.asarray(tensions, dtype=float)
    if residuals is None:
        with np.errstate(all='ignore'):
            residuals = model.residuals(pose, tensions, undeformed_lengths, wrench)
    if loss is None:
        loss = float(residuals @ residuals)
    if loss != loss:      # NaN
        loss = float('inf')
    converged = loss <= accept_loss
    if not message:
        message = 'converged' if converged else 'loss above threshold'
    return FKResult(pose=pose, tensions=tensions, iterations=int(iterations), loss=loss,
                    converged=converged, residuals=residuals,
                    undeformed_lengths=undeformed_lengths, model=model,
                    solve_time=time.perf_counter() - started, solver=solver, message=message)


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
def finish_output(out, lengths_hat, axial_stiffness, r, loss, iterations, steps, accept_loss,
                  max_strain, params):
    """
    Write the loss, iterations, status code and elongated lengths into ``out``.

    ``out`` (:func:`output_size`) holds y and the residuals already. The status
    code follows :attr:`FKResult.status` (non-finite, degenerate pulley, not converged,
    slack, overstretched); 0 is exactly :attr:`FKResult.acceptable`. Elongated
    lengths (m) are l_i = (l_hat - r res_i) (1 + t_i / (E_0 A_0)_i), eq. 3.
    Returns the status code.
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
    status = 0
    if not finite:
        status = 2
    elif first_degenerate_pulley(out[:6], params) > 0:
        status = STATUS_DEGENERATE_PULLEY
    elif not loss <= accept_loss:
        status = 3
    else:
        for i in range(m):
            if not out[6 + i] >= 0.0:
                status = 4
                break
        if status == 0:
            for i in range(m):
                if not out[6 + i] <= max_strain * axial_stiffness[i]:
                    status = 5
                    break
    for i in range(m):
        out[2 * n + i] = ((lengths_hat[i] - out[n + i] * r)
                          * (1.0 + out[6 + i] / axial_stiffness[i]))
    out[tail] = loss
    out[tail + 1] = iterations
    out[tail + 2] = status
    out[tail + 3] = steps
    return status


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


@njit(cache=True, inline='always')
def segment(blob, k):
    """Segment k of a :class:`PackedArrays` blob, 1-D view."""
    start = int(blob[3 * k])
    return blob[start:start + int(blob[3 * k + 1])]


@njit(cache=True, inline='always')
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
        out[2 * n + m] = result.loss
        out[2 * n + m + 1] = result.iterations
        code = STATUS_NAMES.index(result.status) if not result.acceptable else STATUS_OK
        out[2 * n + m + 2] = code
        out[2 * n + m + 3] = 0.0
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
        m = self.model.num_cables
        tail = 2 * (m + 6) + m
        self.out[:] = np.nan
        self.out[tail:tail + 4] = (np.inf, 0.0, STATUS_INVALID_INPUT, 0.0)
        return STATUS_INVALID_INPUT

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
                                    time.perf_counter() - started)

    def result_from_output(self, undeformed_lengths, wrench=None,
                           solve_time: float = 0.0) -> FKResult:
        m = self.model.num_cables
        if self.out[2 * (m + 6) + m + 2] == STATUS_INVALID_INPUT:
            la = as_length_array(undeformed_lengths)
            problem = invalid_input(self.model, la, wrench)
            return FKResult.from_output(self.model, self.out, np.full(m, np.nan), self.name,
                                        self.accept_loss, solve_time,
                                        message=f'invalid input: {problem}')
        return FKResult.from_output(self.model, self.out, undeformed_lengths, self.name,
                                    self.accept_loss, solve_time)
