"""Forward geometrico-static solvers sharing one model and one result type.

* ``newton``: damped Newton / Levenberg-Marquardt on the m+6 residuals of
  :class:`~cdpr_fk.kinetostatics.KinetostaticModel` with its analytic Jacobian;
* ``lsq``: ``scipy.optimize.least_squares(method="lm")`` (MINPACK) with the same
  residuals and Jacobian, the counterpart of MATLAB's lsqnonlin in the paper;
* ``ufknn``: the unsupervised network of the paper (:mod:`cdpr_fk.ufknn`).

All are warm-started from their last accepted solution (Algorithm 1's
protocol); :func:`cold_start` finds the first one when no pose is known.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from numba import njit

from .kinetostatics import KinetostaticModel, evaluate_kernel, solve_small

#: Loss at or below which a solve counts as converged. Loss 1e-12 bounds the
#: length residuals by r * 1e-6 = 0.4 um and the wrench residuals by
#: 1e-6 m_E g / sqrt(mu) = 1e-5 N (CRAFT-like robot): two to three orders of
#: magnitude below the 0.01 mm / 0.01 N accuracy targets.
DEFAULT_ACCEPT_LOSS = 1e-12

#: Largest cable strain t / (E_0 A_0) of an acceptable solution. Steel and
#: polymer cables leave their linear elastic range well below 5 %.
MAX_STRAIN = 0.05


@dataclass(eq=False)
class FKResult:
    """Outcome of one forward geometrico-static solve (any solver).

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
    solver: str = ""
    message: str = ""
    min_hessian_eigenvalue: float = float("nan")
    acceptable: bool = field(init=False)

    def __post_init__(self):
        # Computed once, in compiled code: this is checked for every message at 1 kHz.
        self.acceptable = bool(self.converged) and _finite_taut_plausible(
            self.pose, self.tensions, self.model.axial_stiffness, MAX_STRAIN)

    @property
    def length_residuals(self) -> np.ndarray:
        return self.residuals[:self.model.num_cables] * self.model.r

    @property
    def wrench_residuals(self) -> np.ndarray:
        return self.model.split_residuals(self.residuals)[1]

    @property
    def elongated_lengths(self) -> np.ndarray:
        """l_i(s) (eq. 7), from xi = l_hat - length residual and eq. 3 (no second IK)."""
        with np.errstate(all="ignore"):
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
        with np.errstate(all="ignore"):
            strain = float(np.max(self.tensions / self.model.axial_stiffness, initial=0.0))
        return strain if np.isfinite(strain) else float("inf")

    @property
    def taut(self) -> bool:
        """No cable is slack (every tension >= 0)."""
        return bool(self.tensions.min(initial=0.0) >= 0.0) and not np.isnan(self.tensions).any()

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.pose).all() and np.isfinite(self.tensions).all())

    @property
    def plausible(self) -> bool:
        """Cable strains t / (E_0 A_0) at most :data:`MAX_STRAIN`.

        A converged solution may need cables stretched far beyond any real
        cable's elastic range (e.g. lengths far too short for the frame); the
        massless linear-elastic model means nothing there.
        """
        return self.max_strain <= MAX_STRAIN

    @property
    def status(self) -> str:
        """One word for diagnostics: ok, invalid_input, non_finite, not_converged, slack or overstretched."""
        if self.message.startswith("invalid input"):
            return "invalid_input"
        if not self.finite:
            return "non_finite"
        if not self.converged:
            return "not_converged"
        if not self.taut:
            return "slack"
        if not self.plausible:
            return "overstretched"
        return "ok"


@njit(cache=True)
def _finite_taut_plausible(pose, tensions, axial_stiffness, max_strain):
    """Every pose and tension finite, every tension >= 0, every strain <= max_strain.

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
                message: str = "", residuals: np.ndarray | None = None,
                loss: float | None = None) -> FKResult:
    """Assemble an :class:`FKResult` from a solution (residuals and loss computed if not given)."""
    pose = np.asarray(pose, dtype=float)
    tensions = np.asarray(tensions, dtype=float)
    if residuals is None:
        with np.errstate(all="ignore"):
            residuals = model.residuals(pose, tensions, undeformed_lengths, wrench)
    if loss is None:
        loss = float(residuals @ residuals)
    if loss != loss:      # NaN
        loss = float("inf")
    converged = loss <= accept_loss
    if not message:
        message = "converged" if converged else "loss above threshold"
    return FKResult(pose=pose, tensions=tensions, iterations=int(iterations), loss=loss,
                    converged=converged, residuals=residuals,
                    undeformed_lengths=undeformed_lengths, model=model,
                    solve_time=time.perf_counter() - started, solver=solver, message=message)


def initial_tensions(model: KinetostaticModel, pose, wrench=None) -> np.ndarray:
    """A tension guess at a pose: least-squares solution of W t = w_e, clipped to
    the tension range (the equilibrium tensions when the pose is right)."""
    W = model.wrench_matrix(pose)
    w = model.gravity_wrench(pose) if wrench is None else np.asarray(wrench, float)
    t = np.linalg.lstsq(W, model.normalized_wrench(w), rcond=None)[0]
    return np.clip(t, model.robot.tension_min, model.robot.tension_max)


@njit(cache=True)
def _newton_kernel(y, lengths_hat, wrench_n, use_com, params, max_iterations, loss_tolerance,
                   step_tolerance, damping):
    n = y.size
    r = np.empty(n)
    J = np.empty((n, n))
    r_new = np.empty(n)
    J_new = np.empty((n, n))
    step = np.zeros(n)
    y_new = y.copy()
    loss_new = np.inf
    evaluate_kernel(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, r, J)
    loss = r @ r
    lam = damping
    it = 0
    while it < max_iterations and loss > loss_tolerance and np.isfinite(loss):
        it += 1
        accepted = False
        # the full Newton step J d = -r, unless J is singular
        ok = solve_small(J, -r, step)
        if ok and np.all(np.isfinite(step)):
            y_new = y + step
            evaluate_kernel(y_new[:6], y_new[6:], lengths_hat, wrench_n, use_com, params, True,
                            r_new, J_new)
            loss_new = r_new @ r_new
            accepted = loss_new < loss
        if not accepted:
            # Levenberg-Marquardt with Marquardt scaling, adaptive damping
            JTJ = J.T @ J
            grad = J.T @ r
            scaling = np.maximum(np.diag(JTJ).copy(), 1e-12)
            for _ in range(30):
                A = JTJ.copy()
                for k in range(n):
                    A[k, k] += lam * scaling[k]
                if not solve_small(A, -grad, step):
                    lam *= 10.0
                    continue
                y_new = y + step
                evaluate_kernel(y_new[:6], y_new[6:], lengths_hat, wrench_n, use_com, params,
                                True, r_new, J_new)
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
        y = y_new
        r[:] = r_new
        J[:, :] = J_new
        loss = loss_new
        if small:
            break
    return y, r, it


def newton_solve(model: KinetostaticModel, undeformed_lengths, wrench, pose0, tensions0,
                 max_iterations: int = 100, loss_tolerance: float = 1e-24,
                 step_tolerance: float = 1e-13, damping: float = 1e-3):
    """Damped Newton / Levenberg-Marquardt on the square system of m+6 equations.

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
    return _newton_kernel(y0, np.ascontiguousarray(undeformed_lengths, dtype=float), wrench_n,
                          use_com, model.params, int(max_iterations), float(loss_tolerance),
                          float(step_tolerance), float(damping))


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


def invalid_input(model: KinetostaticModel, undeformed_lengths: np.ndarray, wrench) -> str:
    """Why an input cannot be solved ('' if it can): shape, NaN/inf, length <= 0."""
    m = model.num_cables
    if (undeformed_lengths.shape == (m,) and undeformed_lengths.dtype == np.float64
            and _positive_and_finite(undeformed_lengths)
            and (wrench is None or np.shape(wrench) == (6,)
                 and _finite(np.ascontiguousarray(wrench, dtype=float)))):
        return ""        # the common case, checked in compiled code
    names = model.robot.cable_names
    if undeformed_lengths.shape != (m,):
        return f"expected {m} undeformed lengths, got shape {undeformed_lengths.shape}"
    for i in np.flatnonzero(~np.isfinite(undeformed_lengths)):
        return f"undeformed length of {names[i]} is {undeformed_lengths[i]}"
    for i in np.flatnonzero(undeformed_lengths <= 0.0):
        return f"undeformed length of {names[i]} is {undeformed_lengths[i]:.6g} m (must be > 0)"
    if wrench is not None:
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,):
            return f"expected a wrench of 6 values, got shape {w.shape}"
        if not np.isfinite(w).all():
            return f"wrench is not finite: {w.tolist()}"
    return ""


class Solver:
    """Common interface of the warm-started solvers (see docs/core_api.md)."""

    name = "solver"

    def __init__(self, model: KinetostaticModel, accept_loss: float = DEFAULT_ACCEPT_LOSS):
        self.model = model
        self.accept_loss = float(accept_loss)
        self._pose: np.ndarray | None = None
        self._tensions: np.ndarray | None = None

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
        """Solve one message, warm-started from the last accepted solution.

        Non-finite or non-positive lengths and non-finite wrenches are not
        solved: the result says ``invalid input`` and the state is unchanged.
        """
        if not self.initialized:
            raise RuntimeError("solver not initialized: call initialize() or use cold_start()")
        started = time.perf_counter()
        # contiguous float64: the one array type the compiled kernels are built for
        la = np.ascontiguousarray(undeformed_lengths, dtype=float)
        problem = invalid_input(self.model, la, wrench)
        if problem:
            m = self.model.num_cables
            return FKResult(pose=np.full(6, np.nan), tensions=np.full(m, np.nan), iterations=0,
                            loss=float("inf"), converged=False, residuals=np.full(m + 6, np.nan),
                            undeformed_lengths=np.full(m, np.nan), model=self.model,
                            solve_time=time.perf_counter() - started, solver=self.name,
                            message=f"invalid input: {problem}")
        return self._solve(la, wrench, started)

    def _solve(self, undeformed_lengths, wrench, started) -> FKResult:  # pragma: no cover
        raise NotImplementedError


class NewtonSolver(Solver):
    """Damped Newton / LM (:func:`newton_solve`), warm-started from the last solution."""

    name = "newton"

    def __init__(self, model, accept_loss=DEFAULT_ACCEPT_LOSS, max_iterations: int = 100,
                 loss_tolerance: float = 1e-24, step_tolerance: float = 1e-13):
        super().__init__(model, accept_loss)
        self.max_iterations = int(max_iterations)
        self.loss_tolerance = float(loss_tolerance)
        self.step_tolerance = float(step_tolerance)

    def _solve(self, undeformed_lengths, wrench, started) -> FKResult:
        y, r, it = newton_solve(self.model, undeformed_lengths, wrench, self._pose,
                                self._tensions, self.max_iterations, self.loss_tolerance,
                                self.step_tolerance)
        result = make_result(self.model, y[:6], y[6:], undeformed_lengths, wrench, it, started,
                             self.name, self.accept_loss, residuals=r)
        self._remember(result)
        return result


class LeastSquaresSolver(Solver):
    """``scipy.optimize.least_squares(method="lm")`` with the analytic Jacobian.

    Defaults are the paper's lsqnonlin settings (Table 1): at most 2e5
    evaluations, tolerance 1e-10 (xtol, ftol and gtol).
    """

    name = "lsq"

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
        with np.errstate(all="ignore"):
            sol = least_squares(fun, y0, jac=jac, method="lm", xtol=self.tolerance,
                                ftol=self.tolerance, gtol=self.tolerance,
                                max_nfev=self.max_iterations)
        result = make_result(model, sol.x[:6], sol.x[6:], undeformed_lengths, wrench, sol.nfev,
                             started, self.name, self.accept_loss, residuals=sol.fun)
        self._remember(result)
        return result


def make_solver(name: str, model: KinetostaticModel, **settings) -> Solver:
    """Build a solver by name: ``ufknn`` (default in the nodes), ``newton`` or ``lsq``.

    ``settings`` are passed to the solver's constructor; see :class:`NewtonSolver`,
    :class:`LeastSquaresSolver` and :class:`cdpr_fk.ufknn.UFKNN`.
    """
    if name == "newton":
        return NewtonSolver(model, **settings)
    if name == "lsq":
        return LeastSquaresSolver(model, **settings)
    if name == "ufknn":
        from .ufknn import UFKNN
        return UFKNN(model, **settings)
    raise ValueError(f"unknown solver {name!r} (expected ufknn, newton or lsq)")


def stability_eigenvalue(model: KinetostaticModel, pose, undeformed_lengths, wrench=None) -> float:
    """Smallest eigenvalue of the potential-energy Hessian at the pose (> 0: stable)."""
    return model.stability_eigenvalue(pose, undeformed_lengths, wrench)


# --------------------------------------------------------------- cold start
def _start_poses(model: KinetostaticModel, undeformed_lengths) -> list[np.ndarray]:
    """Starting poses spread over the workspace under the exit points.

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
            under = la**2 - np.einsum("ij,ij->i", dxy, dxy)
            z_each = a[:, 2] - rb[:, 2] - np.sqrt(np.maximum(under, 0.0))
            poses.append(np.array([xy[0], xy[1], float(np.max(z_each)), 0.0, 0.0, yaw]))
    return poses


def cold_start(model: KinetostaticModel, undeformed_lengths, wrench=None,
               accept_loss: float = DEFAULT_ACCEPT_LOSS, max_iterations: int = 60) -> FKResult:
    """The physically right equilibrium for given lengths, without an initial pose.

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
    la = np.ascontiguousarray(undeformed_lengths, dtype=float)
    robot = model.robot
    problem = invalid_input(model, la, wrench)
    if problem:
        m = model.num_cables
        return make_result(model, np.full(6, np.nan), np.full(m, np.nan), np.full(m, np.nan), None,
                           0, started, "cold_start", accept_loss, message=f"invalid input: {problem}")
    candidates = []
    total_iterations = 0
    with np.errstate(all="ignore"):
        for pose0 in _start_poses(model, la):
            t0 = initial_tensions(model, pose0, wrench)
            y, r, it = newton_solve(model, la, wrench, pose0, t0, max_iterations=max_iterations)
            total_iterations += it
            loss = float(r @ r)
            t = y[6:]
            if not (np.isfinite(loss) and loss <= accept_loss and np.all(t >= 0.0)
                    and np.all(t <= MAX_STRAIN * model.axial_stiffness)):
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
                             wrench, total_iterations, started, "cold_start", accept_loss,
                             message="no taut equilibrium found from any start")
        return result
    best = min(candidates, key=lambda c: (not c[2], not c[3] > 0.0, c[4]))
    result = make_result(model, best[0], best[1], la, wrench, total_iterations, started,
                         "cold_start", accept_loss,
                         message=f"{len(candidates)} taut equilibria found; lowest-energy "
                                 f"{'stable' if best[3] > 0 else 'UNSTABLE'} one kept")
    result.min_hessian_eigenvalue = best[3]
    return result


def warm_up(model: KinetostaticModel | None = None) -> float:
    """Compile (or load from numba's on-disk cache) every kernel of the solve path.

    The first call of a numba kernel in a process compiles it, several
    seconds for all of them, or loads the cached machine code (~0.5 s). Nodes
    call this before they subscribe, so no message waits for a compiler;
    ``make kernels`` (run by ``make test``, ``demo`` and ``bench``) fills the cache. Returns seconds taken.
    """
    from .robot import load_robot, packaged_robot_path
    from .ufknn import UFKNN

    started = time.perf_counter()
    if model is None:
        model = KinetostaticModel(load_robot(packaged_robot_path("craft_like_4c")))
    pose = np.concatenate([model.exit_points[:, :2].mean(axis=0), [model.exit_points[:, 2].mean() - 1.5],
                           np.zeros(3)])
    tensions = initial_tensions(model, pose)
    lengths = model.undeformed_lengths(pose, tensions)
    from .uncertainty import CovarianceEstimator    # fk_node's per-message covariance kernel
    CovarianceEstimator(model).compute(pose, tensions, lengths, None)
    for solver in (NewtonSolver(model), UFKNN(model, hidden_nodes=4),
                   UFKNN(model, hidden_nodes=4, optimizer="sgd", max_iterations=2)):
        solver.initialize(pose, tensions, lengths)
    model.residuals_and_jacobian(pose, tensions, lengths, np.zeros(6))
    return time.perf_counter() - started
