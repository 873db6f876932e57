"""
The damped Newton / Levenberg-Marquardt solver, warm-started, fused into one compiled call.

:func:`newton_solve` (also the cold start's) and :class:`NewtonSolver`, the
``newton`` of :func:`cdpr_fk.solvers.make_solver`, on the m+6 residuals of
:class:`~cdpr_fk.kinetostatics.KinetostaticModel` with their analytic Jacobian.
"""
from __future__ import annotations

from numba import njit
import numpy as np

from .dense_solve import solve_small_work
from .kinetostatics import KinetostaticModel
from .model_kernel import evaluate_kernel_work, MODEL_WORK_SIZE
from .solver_base import (
    as_length_array, DEFAULT_ACCEPT_LOSS, finish_output, finish_work_size, FusedSolver,
    MAX_STRAIN, message_input_ok, output_size, PackedArrays, segment, segment2d, STATUS_OK,
    write_invalid_output)


@njit(cache=True)
def newton_workspace_size(n):
    """Scratch floats of :func:`_newton_core` for n = m + 6 unknowns."""
    return 6 * n * n + 6 * n + MODEL_WORK_SIZE


def newton_workspace(n: int) -> np.ndarray:
    """Scratch memory of :func:`_newton_core` for n = m + 6 unknowns."""
    return np.empty(newton_workspace_size(n))


@njit(cache=True)
def _newton_core(y0, lengths_hat, wrench_n, use_com, params, max_iterations, loss_tolerance,
                 step_tolerance, damping, work, out):
    """
    Damped Newton / LM (:func:`newton_solve`) from y0, allocation-free.

    ``work``: :func:`newton_workspace`; y (n,) goes to ``out[:n]`` and the
    residuals to ``out[n:2n]``. Returns the number of iterations and the
    Jacobian at y (a view of ``work``).
    """
    n = y0.size
    nn = n * n
    y = out[:n]
    r_out = out[n:2 * n]
    J = work[0:nn].reshape((n, n))
    J_new = work[nn:2 * nn].reshape((n, n))
    JTJ = work[2 * nn:3 * nn].reshape((n, n))
    A = work[3 * nn:4 * nn].reshape((n, n))
    M = work[4 * nn:5 * nn].reshape((n, n))
    o = 6 * nn
    r = work[o:o + n]
    r_new = work[o + n:o + 2 * n]
    step = work[o + 2 * n:o + 3 * n]
    y_new = work[o + 3 * n:o + 4 * n]
    grad = work[o + 4 * n:o + 5 * n]
    scaling = work[o + 5 * n:o + 6 * n]
    mwork = work[o + 6 * n:o + 6 * n + MODEL_WORK_SIZE]
    y[:] = y0
    y_new[:] = y0
    step[:] = 0.0
    loss_new = np.inf
    evaluate_kernel_work(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, r, J, mwork)
    loss = r @ r
    lam = damping
    it = 0
    while it < max_iterations and loss > loss_tolerance and np.isfinite(loss):
        it += 1
        accepted = False
        # the full Newton step J d = -r, unless J is singular
        for k in range(n):
            grad[k] = -r[k]
        ok = solve_small_work(J, grad, step, M)
        if ok and np.all(np.isfinite(step)):
            for k in range(n):
                y_new[k] = y[k] + step[k]
            evaluate_kernel_work(y_new[:6], y_new[6:], lengths_hat, wrench_n, use_com, params,
                                 True, r_new, J_new, mwork)
            loss_new = r_new @ r_new
            accepted = loss_new < loss
        if not accepted:
            # Levenberg-Marquardt with Marquardt scaling, adaptive damping
            for k in range(n):
                acc = 0.0
                for p in range(n):
                    acc += J[p, k] * r[p]
                grad[k] = -acc
                for col in range(n):
                    acc = 0.0
                    for p in range(n):
                        acc += J[p, k] * J[p, col]
                    JTJ[k, col] = acc
                scaling[k] = max(JTJ[k, k], 1e-12)
            for _ in range(30):
                A[:, :] = JTJ
                for k in range(n):
                    A[k, k] += lam * scaling[k]
                if not solve_small_work(A, grad, step, M):
                    lam *= 10.0
                    continue
                for k in range(n):
                    y_new[k] = y[k] + step[k]
                evaluate_kernel_work(y_new[:6], y_new[6:], lengths_hat, wrench_n, use_com, params,
                                     True, r_new, J_new, mwork)
                loss_new = r_new @ r_new
                if loss_new < loss:
                    lam = max(lam / 10.0, 1e-12)
                    accepted = True
                    break
                lam *= 10.0
            if not accepted:
                break
        small = True
        for k in range(n):
            if abs(step[k]) > step_tolerance * (1.0 + abs(y_new[k])):
                small = False
        y[:] = y_new
        r, r_new = r_new, r
        J, J_new = J_new, J
        loss = loss_new
        if small:
            break
    r_out[:] = r
    return it, J


@njit(cache=True)
def _newton_kernel(y, lengths_hat, wrench_n, use_com, params, max_iterations, loss_tolerance,
                   step_tolerance, damping):
    n = y.size
    out = np.empty(2 * n)
    it = _newton_core(y, lengths_hat, wrench_n, use_com, params, max_iterations, loss_tolerance,
                      step_tolerance, damping, np.empty(newton_workspace_size(n)), out)[0]
    return out[:n].copy(), out[n:].copy(), it


# segments of NewtonSolver's packed arrays
_SETTINGS, _CONSTS, _EA, _PARAMS, _Y, _WORK, _OUT = range(7)


@njit(cache=True)
def _newton_message(blob, lengths_hat, wrench, has_wrench):
    """
    One message of :class:`NewtonSolver`, checks to results, in one compiled call.

    ``blob`` (:class:`PackedArrays`) segments: settings [max_iterations,
    loss_tolerance, step_tolerance, damping, accept_loss, max_strain, r,
    use_com (gravity)]; constants (2, 6): the normalized gravity wrench
    [f; tau / r] and the wrench normalization [1, 1, 1, 1/r, 1/r, 1/r]; the
    axial stiffness (m,); the model's params; the warm start y (n,), replaced
    by the solution when it is acceptable; scratch memory; the output
    (:func:`output_size`). Returns the status code.
    """
    settings = segment(blob, _SETTINGS)
    consts = segment2d(blob, _CONSTS)
    axial_stiffness = segment(blob, _EA)
    params = segment2d(blob, _PARAMS)
    y_state = segment(blob, _Y)
    work = segment(blob, _WORK)
    out = segment(blob, _OUT)
    m = y_state.size - 6
    n = m + 6
    if not message_input_ok(lengths_hat, wrench, has_wrench, m):
        return write_invalid_output(out, m)
    wrench_n = work[:6]
    use_com = False
    if has_wrench:
        for k in range(6):
            wrench_n[k] = wrench[k] * consts[1, k]
    else:
        wrench_n[:] = consts[0]
        use_com = settings[7] != 0.0
    core_size = newton_workspace_size(n)
    core = work[6:6 + core_size]
    it, jacobian = _newton_core(y_state, lengths_hat, wrench_n, use_com, params,
                                int(settings[0]), settings[1], settings[2], settings[3], core,
                                out)
    residual = out[n:2 * n]
    loss = residual @ residual
    status = finish_output(out, lengths_hat, axial_stiffness, settings[6], loss, it, 0.0,
                           settings[4], settings[5], params, jacobian, work[6 + core_size:])
    if status == STATUS_OK:
        y_state[:] = out[:n]
    return status


def newton_solve(model: KinetostaticModel, undeformed_lengths, wrench, pose0, tensions0,
                 max_iterations: int = 100, loss_tolerance: float = 1e-24,
                 step_tolerance: float = 1e-13, damping: float = 1e-3):
    """
    Damped Newton / Levenberg-Marquardt on the square system of m+6 equations.

    Each iteration tries the full Newton step J d = -r (quadratic convergence
    near the solution); if it does not lower the loss, Levenberg-Marquardt
    steps with Marquardt scaling and adaptive damping are taken instead.
    Stops when the loss is at most ``loss_tolerance``, the step is below
    ``step_tolerance`` (relative), or after ``max_iterations``.

    Returns
    -------
    y : array, shape (6+m,)
        [pose, tensions] at the end.
    residuals : array, shape (m+6,)
    iterations : int

    """
    y0 = np.concatenate([np.asarray(pose0, float), np.asarray(tensions0, float)])
    wrench_n, use_com = model.wrench_input(wrench)
    return _newton_kernel(y0, as_length_array(undeformed_lengths), wrench_n,
                          use_com, model.params, int(max_iterations), float(loss_tolerance),
                          float(step_tolerance), float(damping))


class NewtonSolver(FusedSolver):
    """
    Damped Newton / LM (:func:`newton_solve`), warm-started from the last solution.

    One compiled call per message (:func:`_newton_message`); the warm start
    [pose, tensions] lives in one buffer that the compiled code updates.
    """

    name = 'newton'

    def __init__(self, model, accept_loss=DEFAULT_ACCEPT_LOSS, max_iterations: int = 100,
                 loss_tolerance: float = 1e-24, step_tolerance: float = 1e-13):
        n = model.num_unknowns
        m = model.num_cables
        packed = PackedArrays([(8,), (2, 6), (m,), model.params.shape, (n,),
                               (6 + newton_workspace_size(n) + finish_work_size(m),),
                               (output_size(m),)])
        self._blob = packed.blob
        self._kernel = _newton_message
        settings, consts, ea, params, self._y, _, out = packed.views
        self._ready = False
        super().__init__(model, accept_loss)
        self.max_iterations = int(max_iterations)
        self.loss_tolerance = float(loss_tolerance)
        self.step_tolerance = float(step_tolerance)
        consts[:] = (model.wrench_input(None)[0], model.normalized_wrench(np.ones(6)))
        ea[:] = model.axial_stiffness
        params[:] = model.params
        settings[:] = (self.max_iterations, self.loss_tolerance, self.step_tolerance, 1e-3,
                       self.accept_loss, MAX_STRAIN, model.r, float(model.wrench_input(None)[1]))
        self._use_output(out)

    # the base class's warm start (pose, tensions) as views of the compiled state buffer
    @property
    def _pose(self):
        return self._y[:6] if self._ready else None

    @_pose.setter
    def _pose(self, value):
        if value is None:
            self._ready = False
        else:
            self._y[:6] = value
            self._ready = True

    @property
    def _tensions(self):
        return self._y[6:] if self._ready else None

    @_tensions.setter
    def _tensions(self, value):
        if value is None:
            self._ready = False
        else:
            self._y[6:] = value

    def get_state(self):
        return (None, None) if not self._ready else (self._y[:6].copy(), self._y[6:].copy())

    def set_state(self, state) -> None:
        pose, tensions = state
        if pose is None:
            self._ready = False
        else:
            self._y[:6] = pose
            self._y[6:] = tensions
            self._ready = True
