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

import numpy as np
from scipy.optimize import least_squares

from .cold_start import _start_poses, cold_start  # noqa: F401
from .kinetostatics import first_degenerate_pulley, KinetostaticModel
# newton and the shared base, re-exported: every public name stays importable from here
from .newton import (  # noqa: F401
    _newton_core, _newton_kernel, _newton_message, newton_solve, newton_workspace,
    newton_workspace_size, NewtonSolver)
from .solver_base import (  # noqa: F401
    _finite, _finite_taut_plausible, _positive_and_finite, as_length_array, DEFAULT_ACCEPT_LOSS,
    finish_output, finish_work_size, FKResult, FusedSolver, initial_tensions, invalid_input,
    make_result, MAX_STRAIN, message_input_ok, output_size, PackedArrays, segment, segment2d,
    Solver, STATUS_INVALID_INPUT, STATUS_NAMES, STATUS_OK, STATUS_UNSTABLE, write_invalid_output)
from .ufknn import UFKNN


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
    # the stability gate of the Python paths (lsq, the cold start's candidates)
    model.instability(pose, tensions, lengths)
    model.stiffness_matrix(pose, tensions, lengths)
    model.energy_gradient(pose, lengths)    # the finite-difference reference's (diagnostics)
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
    from .fusion import warm_up as fusion_warm_up     # fk_node's fused static solve
    fusion_warm_up(model)
    dynamics.warm_up()
    from .dynamic_simulation import warm_up as simulator_warm_up     # cdpr_sim --dynamics
    simulator_warm_up()
    from .rigid_body_estimator import warm_up_kernels     # the rigid_body estimator's filter
    warm_up_kernels()
    return time.perf_counter() - started
