"""
The static estimator: every encoder sample is a static equilibrium, solved warm-started.

Arrays in, arrays out (no ROS message): :class:`StaticEstimator` implements
:class:`cdpr_fk.estimator.Estimator` with the solvers of :mod:`cdpr_fk.solvers`
and :mod:`cdpr_fk.ufknn`. Per sample: a warm-started solve in one compiled
call (results in the solver's buffers, no FKResult); the first sample, a
``request_cold_start`` or ``request_initial_pose``, and
``cold_start_after_failures`` consecutive failures seed the solver (initial
pose, else a cold start, :func:`cdpr_fk.solvers.cold_start`). A warm solve
that returns ``unstable`` (an unstable or flipped equilibrium) is re-seeded
by a cold start at once. A failed solve never changes the warm start.

The first-order pose covariance (:mod:`cdpr_fk.uncertainty`) is computed
only while ``want_covariance`` is set.
"""
from __future__ import annotations

from collections import Counter
import inspect
import math
import time

import numpy as np

from .estimator import (ConfigError, FAIL_NO_EQUILIBRIUM, FAIL_SOLVER_ERROR, LogFn, STATUS_OK,
                        STATUS_UNSTABLE)

#: Pending seed request of request_cold_start: solve the next sample by a cold start.
SEED_COLD_START = 'cold_start'
#: Samples between two evaluations of the model-parameter Jacobian (include_model_parameters).
PARAMETER_JACOBIAN_EVERY = 20
#: Returned by StaticEstimator._solve for an accepted fast-path solve (results in _fast_out).
_FAST = object()


class RingBuffer:
    """Fixed-size float ring buffer (solve times) with percentiles."""

    def __init__(self, size: int = 1000):
        self._data = np.zeros(size)
        self._n = 0

    def append(self, value: float) -> None:
        self._data[self._n % len(self._data)] = value
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, len(self._data))

    def percentile(self, q: float) -> float:
        n = len(self)
        return float(np.percentile(self._data[:n], q)) if n else math.nan


def _solver_class(name: str):
    from . import solvers
    if name == 'newton':
        return solvers.NewtonSolver
    if name == 'lsq':
        return solvers.LeastSquaresSolver
    from .ufknn import UFKNN
    return UFKNN


def solver_kwargs(name: str, settings: dict) -> dict:
    """
    Return the ``ufknn.*`` settings the chosen solver's constructor accepts.

    ``ufknn.*`` settings go to the UFKNN only (newton/lsq keep their own
    defaults, tuned for them); ``loss_threshold`` maps to ``accept_loss`` if
    the constructor names it that way.
    """
    if name != 'ufknn':
        return {}
    try:
        params = inspect.signature(_solver_class(name).__init__).parameters
    except (ImportError, AttributeError, ValueError, TypeError):
        return dict(settings)
    if any(p.kind == p.VAR_KEYWORD for p in params.values()):
        return dict(settings)
    out = {}
    for key, value in settings.items():
        if key in params:
            out[key] = value
        elif key == 'loss_threshold' and 'accept_loss' in params:
            out['accept_loss'] = value
    return out


class StaticEstimator:
    """
    :class:`cdpr_fk.estimator.Estimator` of ``dynamics.model`` ``static``.

    ``StaticEstimator(robot, config, log)``: ``config`` an FkConfig
    (:mod:`cdpr_fk.nodes.fk_config`; solver, ufknn.*, initial_pose,
    cold_start_after_failures, uncertainty.* are used), ``log(level, key,
    text)`` as :data:`cdpr_fk.estimator.LogFn`. Raises ConfigError naming
    the parameter for a value the robot cannot take (e.g. a length_std per
    cable of the wrong count).
    """

    name = 'static'
    provides_twist = False
    twist = None
    twist_covariance = None

    def __init__(self, robot, config, log: LogFn | None = None):
        from .kinetostatics import KinetostaticModel
        from .solver_base import FKResult
        from .solvers import make_solver
        self._result_from_output = FKResult.from_output
        self.robot = robot
        self.model = KinetostaticModel(robot, mu=config.ufknn_mu)
        self.solver_name = config.solver
        self.solver = make_solver(config.solver, self.model,
                                  **solver_kwargs(config.solver, config.solver_settings()))
        self.initial_pose = np.asarray(config.initial_pose, dtype=float) \
            if len(config.initial_pose) else None
        self._log = log or (lambda level, key, text: None)
        self.want_covariance = True
        self.failed: Counter[str] = Counter()      # samples that published nothing, by status
        self.cold_starts = 0
        self.consecutive_failures = 0
        self.solve_times = RingBuffer(1000)
        self.last_status: str | None = None
        self.last_error = ''
        self._last_result = None                   # last FKResult unless the fast path's
        self._last_accepted = None                 # (FKResult, undeformed lengths, wrench)
        # The fast path (one compiled call per sample, results in the solver's
        # buffers) builds no FKResult: an accepted solve's output is copied here
        # and the FKResult made only when diagnostics ask for it.
        self._fast_out = np.empty_like(self.solver.out)
        self._fast_inputs = None                   # (lengths, wrench, solve time) or None
        self._fast_result = None                   # FKResult built from _fast_out
        self._last_is_fast = False
        # the output buffers are views of _fast_out (a seed's result is copied into them)
        m = self.model.num_cables
        self._fast_out[:] = np.nan
        self.pose = self._fast_out[:6]
        self.tensions = self._fast_out[6:6 + m]
        self.elongated = self._fast_out[2 * m + 12:3 * m + 12]
        self.pose_covariance = None
        self._seed_request = None                  # None, SEED_COLD_START or a (6,) pose
        self.resets = 0
        self.initial_poses_used = 0
        self.covariance = None
        self.covariances_out = 0
        self.covariance_failed = 0
        self._uncertainty_key = None
        self.cold_start_after_failures = 1
        from .fusion import StaticFusion           # load cells / IMU in the solve (issue 16)
        self.sensor_fusion = StaticFusion(self)
        self.configure(config)

    # ------------------------------------------------------------- Estimator interface
    def add_lengths(self, stamp_ns: int, lengths, wrench, imu=None, tensions=None) -> str:
        """Solve one sample; ``'ok'`` (outputs filled) or the status that published nothing."""
        if (imu is not None or tensions is not None) and self.sensor_fusion.usable(imu, tensions):
            return self.sensor_fusion.add_lengths(stamp_ns, lengths, wrench, imu, tensions)
        self.sensor_fusion.owns_last = False
        result = self._solve(lengths, wrench)
        if result is None:
            self.pose_covariance = None
            return self.last_status
        if result is not _FAST:
            np.copyto(self.pose, result.pose)
            np.copyto(self.tensions, result.tensions)
            np.copyto(self.elongated, result.elongated_lengths)
        self.last_status = STATUS_OK
        if self.want_covariance:
            self._update_covariance(self.pose, self.tensions, lengths, wrench)
        else:
            self.pose_covariance = None
        return STATUS_OK

    def add_imu(self, stamp_ns: int, sample) -> None:
        """Nothing to buffer: the processor passes the fresh sample to add_lengths."""

    def add_tensions(self, stamp_ns: int, tensions, variances) -> None:
        """Nothing to buffer: the processor passes the fresh sample to add_lengths."""

    def request_cold_start(self) -> None:
        """Forget the warm start: the next sample is solved by a cold start."""
        self.resets += 1
        self._seed_request = SEED_COLD_START

    def request_initial_pose(self, pose) -> None:
        """Solve the next sample from ``pose`` (6,), base frame (finite: checked by the caller)."""
        self._seed_request = np.array(pose, dtype=float).reshape(6)

    def configure(self, config) -> None:
        """
        Apply the live parameters (uncertainty.*, cold_start_after_failures, fusion.*).

        All or nothing: a refused value (ConfigError naming it) changes nothing.
        """
        key = (config.uncertainty_length_std, config.uncertainty_wrench_std,
               config.uncertainty_include_model_parameters)
        if key != self._uncertainty_key:
            saved = (self.covariance, getattr(self, '_parameter_jacobian', None))
            try:
                self._configure_uncertainty_from(config)
            except ConfigError:
                self.covariance, self._parameter_jacobian = saved
                self._parameter_jacobian_value = None
                raise
            self._uncertainty_key = key
        self.cold_start_after_failures = max(1, int(config.cold_start_after_failures))
        self.sensor_fusion.configure(config)      # weights of the fused rows (validated above)

    def warm_up(self) -> float:
        """Compile or load every kernel of the solve path (cdpr_fk.solvers.warm_up)."""
        from .solvers import warm_up
        return warm_up(self.model)

    # ------------------------------------------------------------- solving
    def _fail(self, status: str, text: str) -> None:
        self.failed[status] += 1
        self.last_status = status
        self.last_error = f'{status}: {text}'
        self._log('warn', status, f'no pose published: {status}: {text}')

    def _seed(self, lengths, wrench, use_initial_pose: bool):
        """Initialize the solver (initial pose, else cold start); acceptable result or None."""
        from .solvers import cold_start
        if use_initial_pose and self.initial_pose is not None:
            result = self.solver.initialize(self.initial_pose, None, lengths, wrench)
            self._record(result)
            if result.acceptable:
                return result
            self._log('warn', 'initial_pose',
                      f'initial_pose {self._seed_failure(result)}; trying a cold start')
        self.cold_starts += 1
        cs = cold_start(self.model, lengths, wrench)
        self._record(cs)
        if not cs.acceptable:
            self._fail(FAIL_NO_EQUILIBRIUM if not cs.converged else cs.status,
                       f'cold start: {cs.message}')
            return None
        result = self.solver.initialize(cs.pose, cs.tensions, lengths, wrench)
        self._record(result)
        if result.acceptable:
            self._log('info', 'cold_start', f'{self.solver_name} initialized by a cold start '
                                            f'({cs.message})')
            return result
        self._log('warn', 'cold_start', f'{self.solver_name} did not reproduce the cold-start '
                                        f'pose ({result.message}); publishing the cold start')
        return cs

    def _seed_failure(self, result) -> str:
        """Say why a seed pose gave nothing to publish (an unstable landing is counted)."""
        if result.status == STATUS_UNSTABLE:
            self.failed[STATUS_UNSTABLE] += 1
            return f'led to an unstable equilibrium, not published ({result.message})'
        return f'did not converge ({result.message})'

    def _record(self, result) -> None:
        self._last_result = result
        self._last_is_fast = False
        if math.isfinite(result.solve_time):
            self.solve_times.append(result.solve_time)

    def _fast_accepted(self):
        """Return the FKResult of the last accepted fast-path solve (built once, on demand)."""
        if self._fast_result is None:
            lengths, wrench, elapsed = self._fast_inputs
            self._fast_result = self._result_from_output(
                self.model, self._fast_out, lengths, self.solver.name, self.solver.accept_loss,
                elapsed, wrench=wrench)
        return self._fast_result

    @property
    def last_result(self):
        """Return the last solve's FKResult (any outcome), None before the first sample."""
        if self.sensor_fusion.owns_last:
            return self.sensor_fusion.last_result
        return self._fast_accepted() if self._last_is_fast else self._last_result

    @property
    def last_accepted(self):
        """(FKResult, undeformed lengths, wrench or None) of the last published solve."""
        if self._last_accepted is None and self._fast_inputs is None:
            fused = self.sensor_fusion.last_accepted   # published after the solver's last
            if fused is not None:
                return fused
        if self._last_accepted is None and self._fast_inputs is not None:
            lengths, wrench, _ = self._fast_inputs
            return self._fast_accepted(), lengths, wrench
        return self._last_accepted

    def _solve(self, lengths, wrench):
        try:
            with np.errstate(all='ignore'):   # bad inputs overflow; the result says so
                if self._seed_request is not None:
                    result = self._solve_seed_request(lengths, wrench)
                elif not self.solver.initialized:
                    result = self._seed(lengths, wrench, use_initial_pose=True)
                else:
                    result = self._warm_solve(lengths, wrench)
        except Exception as exc:  # a solver bug must not kill the node
            self._fail(FAIL_SOLVER_ERROR, f'{type(exc).__name__}: {exc}')
            return None
        if result is None:
            return None
        if result is _FAST:
            self.consecutive_failures = 0
            return result
        if not result.acceptable:   # converged, finite pose and tensions, taut, stable
            self._fail(result.status, result.message)
            return None
        self.consecutive_failures = 0
        self._last_accepted = (result, lengths.copy(), None if wrench is None else wrench.copy())
        self._fast_inputs = None
        # a seed (cold start, initialpose, re-seed) may have changed branch: the
        # cached model-parameter Jacobian belongs to the old pose
        self._parameter_jacobian_value = None
        return result

    def _warm_solve(self, lengths, wrench):
        # The solvers keep their warm start unless a result is acceptable (a
        # documented guarantee of cdpr_fk.solvers), so nothing is copied here.
        # One compiled call; an FKResult is only built for a failure.
        started = time.perf_counter()
        status = self.solver.solve_into(lengths, wrench)
        elapsed = time.perf_counter() - started
        if status == 0:     # solver_base.STATUS_OK
            self.solve_times.append(elapsed)
            # lengths is a new array per sample and a wrench is replaced, never
            # written in place, so references suffice
            np.copyto(self._fast_out, self.solver.out)
            self._fast_inputs = (lengths, wrench, elapsed)
            self._fast_result = None
            self._last_accepted = None
            self._last_is_fast = True
            return _FAST
        result = self.solver.result_from_output(lengths, wrench, elapsed)
        self._record(result)
        self._fail(result.status, result.message)
        if result.status == STATUS_UNSTABLE:
            # an unstable or flipped branch: the warm start would follow it, so
            # re-seed now (the unstable solve stays counted: "failed unstable")
            self.consecutive_failures = 0
            self._log('warn', 're_seed_unstable', 'unstable solution: re-seeding by a cold start')
            return self._seed(lengths, wrench, use_initial_pose=False)
        self.consecutive_failures += 1
        if self.consecutive_failures >= self.cold_start_after_failures:
            self.consecutive_failures = 0
            self._log('warn', 're_seed', f'{self.cold_start_after_failures} consecutive failed '
                                         'solves: re-seeding by a cold start')
            reseed = self._seed(lengths, wrench, use_initial_pose=False)
            if reseed is not None:
                # the failure of this sample was counted; it is solved after all
                self.failed[result.status] -= 1
                if self.failed[result.status] <= 0:
                    del self.failed[result.status]
                return reseed
        return None

    def _solve_seed_request(self, lengths, wrench):
        """
        Solve from the requested initial pose, else by a cold start; result or None.

        A pose that does not converge falls back to a cold start; the request
        is cleared once a sample is solved (a failed cold start leaves a cold
        start pending: the old warm start stays forgotten).
        """
        # the old warm start is never used again: initialize() replaces it
        request, self._seed_request = self._seed_request, SEED_COLD_START
        if request is not SEED_COLD_START:
            result = self.solver.initialize(request, None, lengths, wrench)
            self._record(result)
            if result.acceptable:
                self.initial_poses_used += 1
                self._seed_request = None
                self._log('info', 'initialpose', f'solved from initialpose ({result.message})')
                return result
            self._log('warn', 'initialpose',
                      f'initialpose {self._seed_failure(result)}; trying a cold start')
        result = self._seed(lengths, wrench, use_initial_pose=False)
        if result is not None:
            self._seed_request = None
        return result

    @property
    def pending_seed(self) -> str:
        """Return 'none', 'cold start' or 'initialpose' (the request the next sample takes)."""
        pending = self._seed_request
        return 'none' if pending is None else (
            'cold start' if pending is SEED_COLD_START else 'initialpose')

    # ------------------------------------------------------------- covariance
    def _configure_uncertainty_from(self, config) -> None:
        """Set the covariance's input noise from uncertainty.* (ConfigError naming it)."""
        try:
            self.configure_uncertainty(config.uncertainty_length_std,
                                       config.uncertainty_wrench_std)
        except ConfigError as exc:
            raise ConfigError(f'parameter {exc}') from None
        est = self.covariance
        self._log('info', 'uncertainty', 'platform_pose_with_covariance: length std '
                  f'{est.length_std.tolist()} m, wrench std {est.wrench_std.tolist()} [N, N m]')
        if not config.uncertainty_include_model_parameters:
            return
        from .uncertainty import calibrated_parameter_term
        cov, jacobian, reason = calibrated_parameter_term(self.model)
        if cov is None:
            self._log('info', 'uncertainty_parameters',
                      f'uncertainty.include_model_parameters is true but {reason}: the '
                      'covariance holds the length and wrench noise only')
            return
        try:
            self.configure_uncertainty(config.uncertainty_length_std,
                                       config.uncertainty_wrench_std,
                                       parameter_covariance=cov, parameter_jacobian=jacobian)
        except ConfigError as exc:
            raise ConfigError(f'robot_description calibration record: {exc}') from None
        self._log('info', 'uncertainty_parameters', 'platform_pose_with_covariance includes the '
                  f'covariance of {len(cov)} calibrated model parameters')

    def configure_uncertainty(self, length_std, wrench_std, parameter_covariance=None,
                              parameter_jacobian=None) -> None:
        """
        Set the input noise of the covariance (ConfigError naming the parameter if bad).

        ``length_std`` m (one value or one per cable), ``wrench_std`` [N, N m]
        (2 or 6 values). ``parameter_covariance`` (P, P) with
        ``parameter_jacobian(pose, tensions, lengths, wrench) -> (m+6, P)``
        adds the model-parameter term (cdpr_fk.uncertainty). The old setting
        is kept when the new one is refused.
        """
        from .uncertainty import CovarianceEstimator
        try:
            est = CovarianceEstimator(self.model, length_std, wrench_std, parameter_covariance)
        except (TypeError, ValueError) as exc:
            raise ConfigError(str(exc)) from None
        self._parameter_jacobian = parameter_jacobian if parameter_covariance is not None else None
        self._parameter_jacobian_value = None
        self._parameter_age = 0
        # compile or load the kernel for the array types of the message path now
        pose = np.zeros(6)
        pose[2] = float(np.mean(self.model.exit_points[:, 2])) - 1.0
        m = self.model.num_cables
        est.compute(pose, np.ones(m), np.ones(m), None)
        est.compute(pose, np.ones(m), np.ones(m), np.zeros(6))
        self.covariance = est

    def _update_covariance(self, pose, tensions, lengths, wrench) -> None:
        est = self.covariance
        try:
            jac = None
            if self._parameter_jacobian is not None:
                # dF/dtheta costs ~1 ms (36 parameters): refreshed every
                # PARAMETER_JACOBIAN_EVERY samples, it moves little in between
                self._parameter_age += 1
                if self._parameter_jacobian_value is None \
                        or self._parameter_age >= PARAMETER_JACOBIAN_EVERY:
                    self._parameter_jacobian_value = self._parameter_jacobian(
                        pose, tensions, lengths, wrench)
                    self._parameter_age = 0
                jac = self._parameter_jacobian_value
            ok = est.compute(pose, tensions, lengths, wrench, jac)
        except Exception as exc:  # the covariance must never cost the pose
            ok = False
            self.last_error = f'covariance: {type(exc).__name__}: {exc}'
        if ok:
            self.pose_covariance = est.pose_covariance
            self.covariances_out += 1
        else:
            self.pose_covariance = None
            self.covariance_failed += 1
            self._log('warn', 'covariance', 'no covariance published: the Jacobian at the '
                                            'solution is singular or not finite')

    # ------------------------------------------------------------- diagnostics
    def diagnostics(self) -> list[tuple[str, str]]:
        """Key/value pairs of the solver (stability computed here, not per sample)."""
        from .solvers import stability_eigenvalue
        res = self.last_result
        stability = math.nan
        accepted = self.last_accepted
        if accepted is not None:
            acc, la, w = accepted
            stability = acc.min_hessian_eigenvalue
            if not math.isfinite(stability):
                try:
                    stability = float(stability_eigenvalue(self.model, acc.pose, la, w))
                except Exception:  # diagnostics must never fail
                    stability = math.nan
                acc.min_hessian_eigenvalue = stability
        values = [
            ('solver', self.solver_name),
            ('dynamics model', self.name),
            ('converged', str(bool(res is not None and res.converged)).lower()),
            ('last status', res.status if res is not None else 'no message yet'),
            ('iterations', str(res.iterations) if res is not None else '0'),
            ('loss', f'{res.loss:.3e}' if res is not None else 'nan'),
            ('solve time p50 (ms)', f'{self.solve_times.percentile(50) * 1e3:.3f}'),
            ('solve time p99 (ms)', f'{self.solve_times.percentile(99) * 1e3:.3f}'),
            ('cold starts', str(self.cold_starts)),
            ('stability (min Hessian eigenvalue)', f'{stability:.6g}'),
            ('stable', str(bool(stability > 0)).lower() if math.isfinite(stability)
             else 'unknown'),
            ('resets', str(self.resets)),
            ('initial poses used', str(self.initial_poses_used)),
            ('pending seed', self.pending_seed),
        ]
        values += [(f'failed {status}', str(n)) for status, n in sorted(self.failed.items())]
        values += self.uncertainty_diagnostics()
        values += self.sensor_fusion.diagnostics()
        return values

    def uncertainty_diagnostics(self) -> list[tuple[str, str]]:
        """Key/value pairs: covariance counts, tension stds, FK conditioning (last pose)."""
        values = [('covariances out', str(self.covariances_out)),
                  ('covariance failed', str(self.covariance_failed))]
        est = self.covariance
        if est is None or self.last_accepted is None:
            return values
        try:
            from .uncertainty import conditioning
            acc, la, w = self.last_accepted
            if self.pose_covariance is not None:
                std = np.sqrt(np.clip(np.diag(est.tension_covariance), 0.0, None))
                pstd = np.sqrt(np.clip(np.diag(est.pose_covariance), 0.0, None))
                values.append(('position std max (mm)', f'{pstd[:3].max() * 1e3:.4g}'))
                values.append(('rotation std max (deg)', f'{math.degrees(pstd[3:].max()):.4g}'))
                for name, s in zip(self.robot.cable_names, std):
                    values.append((f'tension std {name} (N)', f'{s:.4g}'))
            cond = conditioning(self.model, acc.pose, acc.tensions, la, w)
            values.append(('conditioning position (m/m)', f'{cond.position:.4g}'))
            values.append(('conditioning rotation (rad/m)', f'{cond.rotation:.4g}'))
            values.append(('conditioning tension (N/m)', f'{cond.tension:.4g}'))
        except Exception as exc:  # diagnostics must never fail
            values.append(('uncertainty error', f'{type(exc).__name__}: {exc}'))
        return values
