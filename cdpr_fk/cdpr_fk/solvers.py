"""
Forward geometrico-static solvers sharing one model and one result type.

* ``newton``: damped Newton / Levenberg-Marquardt on the m+6 residuals of
  :class:`~cdpr_fk.kinetostatics.KinetostaticModel` with its analytic Jacobian;
* ``lsq``: ``scipy.optimize.least_squares(method="lm")`` (MINPACK) with the same
  residuals and Jacobian, the counterpart of MATLAB's lsqnonlin in the paper;
* ``ufknn``: the unsupervised network of the paper (:mod:`cdpr_fk.ufknn`).

All are warm-started from their last accepted solution (Algorithm 1's
protocol); :func:`cold_start` finds the first one when no pose is known.
"""
from __future__ import annotations

import time

from numba import njit
import numpy as np
from scipy.optimize import least_squares

from .dense_solve import solve_small_work
from .kinetostatics import first_degenerate_pulley, KinetostaticModel
from .model_kernel import evaluate_kernel_work, MODEL_WORK_SIZE
# The shared base, re-exported: every public name stays importable from here.
from .solver_base import (  # noqa: F401
    _finite, _finite_taut_plausible, _positive_and_finite, as_length_array, DEFAULT_ACCEPT_LOSS,
    finish_output,
    FKResult, FusedSolver, initial_tensions, invalid_input, make_result, MAX_STRAIN,
    message_input_ok, output_size, PackedArrays, segment, segment2d, Solver, STATUS_NAMES,
    STATUS_OK)
from .ufknn import UFKNN


def newton_workspace_size(n: int) -> int:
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
    residuals to ``out[n:2n]``. Returns the number of iterations.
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
    return it


@njit(cache=True)
def _newton_kernel(y, lengths_hat, wrench_n, use_com, params, max_iterations, loss_tolerance,
                   step_tolerance, damping):
    n = y.size
    out = np.empty(2 * n)
    it = _newton_core(y, lengths_hat, wrench_n, use_com, params, max_iterations, loss_tolerance,
                      step_tolerance, damping, np.empty(6 * n * n + 6 * n + MODEL_WORK_SIZE), out)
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
        out[:] = np.nan
        tail = 2 * n + m
        out[tail] = np.inf
        out[tail + 1] = 0.0
        out[tail + 2] = 1.0
        out[tail + 3] = 0.0
        return 1
    wrench_n = work[:6]
    use_com = False
    if has_wrench:
        for k in range(6):
            wrench_n[k] = wrench[k] * consts[1, k]
    else:
        wrench_n[:] = consts[0]
        use_com = settings[7] != 0.0
    it = _newton_core(y_state, lengths_hat, wrench_n, use_com, params, int(settings[0]),
                      settings[1], settings[2], settings[3], work[6:], out)
    residual = out[n:2 * n]
    loss = residual @ residual
    status = finish_output(out, lengths_hat, axial_stiffness, settings[6], loss, it, 0.0,
                           settings[4], settings[5], params)
    if status == 0:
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
        packed = PackedArrays([(8,), (2, 6), (model.num_cables,), model.params.shape, (n,),
                               (6 + newton_workspace_size(n),), (output_size(model.num_cables),)])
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


class LeastSquaresSolver(Solver):
    """
    ``scipy.optimize.least_squares(method="lm")`` with the analytic Jacobian.

    Defaults are the paper's lsqnonlin settings (Table 1): at most 2e5
    evaluations, tolerance 1e-10 (xtol, ftol and gtol).
    """

    name = 'lsq'

    def __init__(self, model, accept_loss=DEFAULT_ACCEPT_LOSS, max_iterations: int = 200000,
                 tolerance: float = 1e-10):
        super().__init__(model, accept_loss)
        self.max_iterations = int(max_iterations)
        self.tolerance = float(tolerance)

    def _solve(self, undeformed_lengths, wrench, started) -> FKResult:
        model = self.model

        def fun(y):
            return model.residuals(y[:6], y[6:], undeformed_lengths, wrench)

        def jac(y):
            return model.residuals_and_jacobian(y[:6], y[6:], undeformed_lengths, wrench)[1]

        y0 = np.concatenate([self._pose, self._tensions])
        with np.errstate(all='ignore'):
            sol = least_squares(fun, y0, jac=jac, method='lm', xtol=self.tolerance,
                                ftol=self.tolerance, gtol=self.tolerance,
                                max_nfev=self.max_iterations)
        result = make_result(model, sol.x[:6], sol.x[6:], undeformed_lengths, wrench, sol.nfev,
                             started, self.name, self.accept_loss, residuals=sol.fun)
        self._remember(result)
        return result


def make_solver(name: str, model: KinetostaticModel, **settings) -> Solver:
    """
    Build a solver by name: ``ufknn`` (default in the nodes), ``newton`` or ``lsq``.

    ``settings`` are passed to the solver's constructor; see :class:`NewtonSolver`,
    :class:`LeastSquaresSolver` and :class:`cdpr_fk.ufknn.UFKNN`.
    """
    if name == 'newton':
        return NewtonSolver(model, **settings)
    if name == 'lsq':
        return LeastSquaresSolver(model, **settings)
    if name == 'ufknn':
        return UFKNN(model, **settings)
    raise ValueError(f'unknown solver {name!r} (expected ufknn, newton or lsq)')


def stability_eigenvalue(model: KinetostaticModel, pose, undeformed_lengths, wrench=None) -> float:
    """Smallest eigenvalue of the potential-energy Hessian at the pose (> 0: stable)."""
    return model.stability_eigenvalue(pose, undeformed_lengths, wrench)


# --------------------------------------------------------------- cold start
def _start_poses(model: KinetostaticModel, undeformed_lengths) -> list[np.ndarray]:
    """
    Return starting poses spread over the workspace under the exit points.

    Positions: the centroid of the exit points' footprint and four points
    halfway to its edges; at each, the height that best matches the measured
    lengths with the platform level; yaw 0 and a quarter and half turn.
    """
    a = model.exit_points
    la = np.asarray(undeformed_lengths, float)
    centre = a[:, :2].mean(axis=0)
    half_span = 0.25 * (a[:, :2].max(axis=0) - a[:, :2].min(axis=0))
    offsets = [np.zeros(2), np.array([half_span[0], 0.0]), np.array([-half_span[0], 0.0]),
               np.array([0.0, half_span[1]]), np.array([0.0, -half_span[1]])]
    b = model.anchor_points
    poses = []
    for yaw in (0.0, 0.5 * np.pi, -0.5 * np.pi, np.pi):
        c, s = np.cos(yaw), np.sin(yaw)
        rb = b @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        for off in offsets:
            xy = centre + off
            # height per cable if it alone set z: z = a_z - sqrt(l^2 - d_xy^2) - (R b)_z
            dxy = xy + rb[:, :2] - a[:, :2]
            under = la**2 - np.einsum('ij,ij->i', dxy, dxy)
            z_each = a[:, 2] - rb[:, 2] - np.sqrt(np.maximum(under, 0.0))
            poses.append(np.array([xy[0], xy[1], float(np.max(z_each)), 0.0, 0.0, yaw]))
    return poses


def cold_start(model: KinetostaticModel, undeformed_lengths, wrench=None,
               accept_loss: float = DEFAULT_ACCEPT_LOSS, max_iterations: int = 60) -> FKResult:
    """
    Find the physically right equilibrium for given lengths, without an initial pose.

    Method: damped Newton/LM (:func:`newton_solve`) from each pose of
    :func:`_start_poses`, tensions started from W t = w_e; among the converged
    solutions keep those with every cable taut, preferring those whose
    tensions lie in [t_min, t_max], then those with a positive-definite energy
    Hessian (stable), and of these the one of lowest potential energy. A
    candidate that fails a test is only used if no candidate passes it; the
    result's flags and ``min_hessian_eigenvalue`` say what was found.
    ``converged`` is False when no start converged to a taut equilibrium.
    """
    started = time.perf_counter()
    la = as_length_array(undeformed_lengths)
    robot = model.robot
    problem = invalid_input(model, la, wrench)
    if problem:
        m = model.num_cables
        return make_result(model, np.full(6, np.nan), np.full(m, np.nan), np.full(m, np.nan),
                           None, 0, started, 'cold_start', accept_loss,
                           message=f'invalid input: {problem}')
    candidates = []
    total_iterations = 0
    with np.errstate(all='ignore'):
        for pose0 in _start_poses(model, la):
            t0 = initial_tensions(model, pose0, wrench)
            y, r, it = newton_solve(model, la, wrench, pose0, t0, max_iterations=max_iterations)
            total_iterations += it
            loss = float(r @ r)
            t = y[6:]
            if not (np.isfinite(loss) and loss <= accept_loss and np.all(t >= 0.0)
                    and np.all(t <= MAX_STRAIN * model.axial_stiffness)
                    and model.first_degenerate_cable(y[:6]) < 0):
                continue
            pose = y[:6].copy()
            pose[3:] = (pose[3:] + np.pi) % (2 * np.pi) - np.pi   # wrap angles
            if any(np.allclose(pose, c[0], atol=1e-6) for c in candidates):
                continue
            in_range = bool(np.all(t >= robot.tension_min) and np.all(t <= robot.tension_max))
            eig = model.stability_eigenvalue(pose, la, wrench)
            energy = model.potential_energy(pose, la, wrench)
            candidates.append((pose, t, in_range, eig, energy))
    if not candidates:
        result = make_result(model, np.full(6, np.nan), np.full(model.num_cables, np.nan), la,
                             wrench, total_iterations, started, 'cold_start', accept_loss,
                             message='no taut equilibrium found from any start')
        return result
    best = min(candidates, key=lambda c: (not c[2], not c[3] > 0.0, c[4]))
    result = make_result(model, best[0], best[1], la, wrench, total_iterations, started,
                         'cold_start', accept_loss,
                         message=f'{len(candidates)} taut equilibria found; lowest-energy '
                                 f"{'stable' if best[3] > 0 else 'UNSTABLE'} one kept")
    result.min_hessian_eigenvalue = best[3]
    return result


def warm_up(model: KinetostaticModel | None = None) -> float:
    """
    Compile (or load from numba's on-disk cache) every kernel of the solve path.

    The first call of a numba kernel in a process compiles it, several
    seconds for all of them, or loads the cached machine code (~0.5 s). Nodes
    call this before they subscribe, so no message waits for a compiler;
    ``make kernels`` (run by ``make test``, ``demo`` and ``bench``) fills the
    cache. Returns seconds taken.
    """
    from .robot import load_robot, packaged_robot_path

    started = time.perf_counter()
    if model is None:
        model = KinetostaticModel(load_robot(packaged_robot_path('craft_like_4c')))
    pose = np.concatenate([model.exit_points[:, :2].mean(axis=0),
                           [model.exit_points[:, 2].mean() - 1.5], np.zeros(3)])
    tensions = initial_tensions(model, pose)
    lengths = model.undeformed_lengths(pose, tensions)
    from .uncertainty import CovarianceEstimator    # fk_node's per-message covariance kernel
    CovarianceEstimator(model).compute(pose, tensions, lengths, None)
    for solver in (NewtonSolver(model), UFKNN(model, hidden_nodes=4),
                   UFKNN(model, hidden_nodes=4, optimizer='sgd', max_iterations=2)):
        solver.initialize(pose, tensions, lengths)
    model.residuals_and_jacobian(pose, tensions, lengths, np.zeros(6))
    # the cold start's Newton kernel is not the fused entry's: without this the
    # first message of a fresh install compiled it (~11 s measured)
    cold_start(model, lengths, max_iterations=2)
    # FKResult's acceptance test, whatever the solves above returned
    _finite_taut_plausible(np.ascontiguousarray(pose), np.ascontiguousarray(tensions),
                           np.ascontiguousarray(model.axial_stiffness), MAX_STRAIN)
    # the pulley kernels too (a straight model skips them), so `make kernels` caches them
    first_degenerate_pulley(pose, model.params)
    model.pulley_geometry(pose)
    # the calibration / model-parameter covariance batch kernel, so that every cached
    # kernel module is fresh after `cdpr_fk_warmup` (fk_node checks all of them)
    from .parameters import _batch_kernel
    n = model.num_unknowns
    wrench_n, use_com = model.wrench_input(None)
    _batch_kernel(pose[None].copy(), tensions[None].copy(), lengths[None].copy(),
                  wrench_n[None].copy(), use_com, model.params, np.empty((1, n)),
                  np.empty((1, n, n)))
    # the sensor models (fk_node's imu checks, fusion) and the rigid-body kernels
    from . import dynamics, sensors
    sensors.up_in_imu(pose[3:6], np.eye(3))
    sensors.up_in_imu_jacobian(pose[3:6], np.eye(3))
    sensors.tilt_angles(np.array([0.0, 0.0, 9.81]))
    dynamics.warm_up()
    from .rigid_body_estimator import warm_up_kernels     # the rigid_body estimator's filter
    warm_up_kernels()
    return time.perf_counter() - started
