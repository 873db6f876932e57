"""
Sensor fusion in the static per-message solve: load cells and an IMU / inclinometer at rest.

:class:`FusionProblem` is the weighted least-squares problem of one robot
(docs/fusion.md; rows, weights and the solve: :mod:`cdpr_fk.fusion_kernel`):
unknowns [pose (6), tensions (m)], rows the model's m length and 6 statics
residuals (divided by ``uncertainty.length_std`` and ``uncertainty.wrench_std``),
one row per load cell (``(t_meas - t) / std``, t_meas through the robot's
gains and offsets) and 2 rows for the direction of gravity seen by the IMU
through its mount. :class:`StaticFusion` runs it for fk_node's static
estimator (:class:`cdpr_fk.static_estimator.StaticEstimator`) whenever a
load-cell or IMU sample no older than ``fusion.max_age`` comes with an
encoder sample; without one the estimator's own solve runs, unchanged.

The IMU rule (sensor_msgs/Imu, REP 145): in static mode only the direction
of gravity is fused (roll and pitch; yaw is not observable). It is taken
from ``linear_acceleration`` when that field is provided (the specific force
at rest points up; its direction only, its covariance projected onto the
plane normal to it), else from ``orientation`` (up = R(q)^T e_z; variance:
the larger of the roll and pitch variances), never from both: an IMU's
orientation at rest comes from the same accelerometer, and an inclinometer
writes one reading into both fields (counting it twice would halve its
variance). This is the field fk_node's processor checks for a tilt beyond
90 deg. ``angular_velocity`` is not used in static mode.

Pose and tensions are those of an equilibrium of the model: the stability
gate runs on the residual Jacobian at the fused state, i.e. at the
undeformed lengths the fused state implies, xi(s, t) (they differ from the
measured ones by the length residuals).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .estimator import FAIL_NO_EQUILIBRIUM, FAIL_SOLVER_ERROR, STATUS_OK
from .fused_output import output_size
from .fusion_kernel import (
    FROM_PUBLISHED, fused_message, HAS_IMU, HAS_TENSIONS, IMU_ORIENTATION, INFO_CONVERGED,
    INFO_COST, INFO_COVARIANCE_OK, INFO_ITERATIONS, INFO_ROWS, NO_PUBLISH, NOT_A_THRESHOLD,
    segment_shapes, SET_MAX_ITERATIONS, SET_MAX_STRAIN, SET_R, SET_STEP_TOL, SET_TILT_VAR_MIN,
    SET_USE_COM, WANT_COVARIANCE)
from .kinetostatics import KinetostaticModel
from .sensors import mount_rotation
from .solver_base import as_length_array, initial_tensions, PackedArrays
from .status import MAX_STRAIN, STATUS_NAMES, STATUS_SLACK, STATUS_UNSTABLE
from .status import STATUS_OK as CODE_OK
from .uncertainty import expand_length_std, expand_wrench_std, input_sensitivity

#: Floors of the input standard deviations in the weights (a 0 in ``uncertainty.*`` means
#: "exact", which a weighted least squares cannot take): m, N, N m.
LENGTH_STD_MIN, FORCE_STD_MIN, TORQUE_STD_MIN = 1e-6, 1e-3, 1e-4
#: Variance added to each tilt direction (rad^2): keeps a zero IMU covariance finite.
TILT_VARIANCE_MIN = 1e-14
#: Converged when every step component is below this many conditional standard deviations.
STEP_TOLERANCE = 1e-5
#: Iteration limits of a warm-started solve and of each start of a cold start.
WARM_ITERATIONS, COLD_ITERATIONS = 60, 100
#: FKResult.solver of a fused solve.
SOLVER_NAME = 'fusion'
#: Labels of the inputs in diagnostics (those of fk_node's processor).
TENSIONS_LABEL, IMU_LABEL = 'measured_tensions', 'imu'


def imu_measurement(sample):
    """
    Return ``(flags, vector, covariance)`` of an ImuSample by the IMU rule, or None.

    ``linear_acceleration`` when provided (flags HAS_IMU), else
    ``orientation`` (HAS_IMU | IMU_ORIENTATION), else None (angular rate
    only: nothing to fuse at rest).
    """
    if sample.has_specific_force:
        return HAS_IMU, sample.specific_force, sample.specific_force_covariance
    if sample.has_orientation:
        return HAS_IMU | IMU_ORIENTATION, sample.orientation, sample.orientation_covariance
    return None


def noise_weights(model: KinetostaticModel, length_std, wrench_std) -> np.ndarray:
    """
    Weights (m+6,) of the model's residual rows: 1 / (d residual / d input * std).

    The model's length residual (l_hat - xi) / r and statics residual
    sqrt(mu) / (m_E g) (w_e - W t) (torques / r) become (l_hat - xi) /
    length_std and (w_e - W t) / wrench_std; stds below the floors
    (:data:`LENGTH_STD_MIN`, ...) are raised to them. ValueError naming the
    parameter for a bad value (:func:`cdpr_fk.uncertainty.expand_length_std`).
    """
    m = model.num_cables
    lengths = np.maximum(expand_length_std(length_std, m, model.robot.cable_names),
                         LENGTH_STD_MIN)
    wrench = np.maximum(expand_wrench_std(wrench_std), [FORCE_STD_MIN] * 3 + [TORQUE_STD_MIN] * 3)
    return 1.0 / (input_sensitivity(model) * np.concatenate([lengths, wrench]))


def warm_up(model: KinetostaticModel) -> None:
    """Compile or load the fused kernel (:func:`cdpr_fk.solvers.warm_up` calls it)."""
    pose = np.concatenate([model.exit_points[:, :2].mean(axis=0),
                           [model.exit_points[:, 2].mean() - 1.0], np.zeros(3)])
    t = initial_tensions(model, pose)
    la = model.undeformed_lengths(pose, t)
    FusionProblem(model).solve(la, None, pose, t, t, np.ones_like(t), want_covariance=True)


def _info_slot(slot: int, kind, doc: str):
    """Return a read-only property: slot ``slot`` of the info segment the solve writes."""
    return property(lambda self: kind(self.info[slot]), doc=doc)


class FusionProblem:
    """
    The fused weighted least squares of one robot, packed for the compiled solve.

    ``FusionProblem(model, imu_mount=None)``: ``imu_mount`` the robot's
    :class:`cdpr_fk.robot.ImuMount` (needed to fuse an IMU). After
    :meth:`set_noise`, :meth:`solve` solves one sample. Results of the last
    call: ``out`` (the solvers' output layout: pose, tensions, the model's
    residuals, elongated lengths, loss = the cost, iterations, status),
    ``model_residuals`` (m+6,) and ``sensor_residuals`` (m+2,) normalized
    (measured minus predicted, over their std; NaN for an absent input),
    ``pose_covariance`` (6, 6) (x, y, z, rotation about the fixed X, Y, Z
    axes; m^2, rad^2) and ``tension_covariance`` (m, m) N^2 when asked for,
    ``cost``, ``iterations``, ``converged``, ``rows``.
    """

    def __init__(self, model: KinetostaticModel, imu_mount=None):
        self.model = model
        m = model.num_cables
        self.num_cables = m
        packed = PackedArrays(segment_shapes(m, model.params.shape))
        self.blob = packed.blob
        (self.settings, consts, ea, params, self.row_weights, mount, self.y, self.out,
         self.info, self.model_residuals, self.sensor_residuals, self.pose_covariance, _,
         _) = packed.views
        self.settings[SET_MAX_ITERATIONS] = WARM_ITERATIONS
        self.settings[SET_STEP_TOL] = STEP_TOLERANCE
        self.settings[SET_MAX_STRAIN] = MAX_STRAIN
        self.settings[SET_R] = model.r
        self.settings[SET_USE_COM] = float(model.wrench_input(None)[1])
        self.settings[SET_TILT_VAR_MIN] = TILT_VARIANCE_MIN
        consts[:] = (model.wrench_input(None)[0], model.normalized_wrench(np.ones(6)))
        ea[:] = model.axial_stiffness
        params[:] = model.params
        mount[:] = np.eye(3) if imu_mount is None else mount_rotation(imu_mount.orientation)
        self.has_imu_mount = imu_mount is not None
        self.tension_covariance = np.zeros((m, m))
        self._none_m = np.zeros(m)
        self._none_3 = np.zeros(3)
        self._none_33 = np.zeros((3, 3))
        self._no_wrench = np.zeros(6)
        self.set_noise(1e-4, (0.1, 0.01))

    def set_noise(self, length_std, wrench_std) -> None:
        """Set the weights of the model's rows (:func:`noise_weights`; ValueError if bad)."""
        self.row_weights[:] = noise_weights(self.model, length_std, wrench_std)

    # ------------------------------------------------------------- one solve
    def message(self, lengths, wrench, flags, t_meas, t_var, imu_vec, imu_cov, published,
                tension_cov) -> int:
        """
        Solve one sample in one compiled call (:func:`cdpr_fk.fusion_kernel.fused_message`).

        ``lengths`` contiguous float64 (m,); ``wrench`` (6,) or None; absent
        inputs as any arrays of the right type. Returns the status code.
        """
        if wrench is None:
            return fused_message(self.blob, lengths, self._no_wrench, False, flags, t_meas,
                                 t_var, imu_vec, imu_cov, published, tension_cov)
        return fused_message(self.blob, lengths, np.ascontiguousarray(wrench, dtype=float), True,
                             flags, t_meas, t_var, imu_vec, imu_cov, published, tension_cov)

    def solve(self, lengths, wrench=None, pose=None, tensions=None, measured_tensions=None,
              tension_variances=None, imu=None, want_covariance=False,
              published=None) -> int:
        """
        Solve one sample from ``pose`` (6,) and ``tensions`` (m,) (or the last solution).

        ``measured_tensions`` (m,) N with ``tension_variances`` (m,) N^2:
        load cells (already through gain and offset); ``imu``: an ImuSample
        or ``(flags, vector, covariance)`` (:func:`imu_measurement`).
        ``tensions`` None: the measured ones if given, else W t = w_e.
        ``published`` (output layout) receives the output on success.
        Returns the status code (the results in the attributes).
        """
        la = as_length_array(lengths)
        flags, t, tv, vec, cov = self.inputs(imu, measured_tensions, tension_variances)
        if want_covariance:
            flags |= WANT_COVARIANCE
        if pose is not None:
            self.set_start(pose, tensions, wrench, t if flags & HAS_TENSIONS else None)
        if published is None:
            published = np.empty(output_size(self.num_cables))
        return self.message(la, wrench, flags, t, tv, vec, cov, published,
                            self.tension_covariance)

    def inputs(self, imu, measured_tensions, tension_variances):
        """Return (flags, t_meas, t_var, imu vector, imu covariance) for the compiled call."""
        flags = 0
        t, tv = self._none_m, self._none_m
        if measured_tensions is not None:
            flags |= HAS_TENSIONS
            t = np.ascontiguousarray(measured_tensions, dtype=float)
            tv = np.ascontiguousarray(tension_variances, dtype=float)
        vec, cov = self._none_3, self._none_33
        if imu is not None and self.has_imu_mount:
            reading = imu if isinstance(imu, tuple) else imu_measurement(imu)
            if reading is not None:
                imu_flags, vec, cov = reading
                flags |= imu_flags
        return flags, t, tv, vec, cov

    def set_start(self, pose, tensions=None, wrench=None, measured_tensions=None) -> None:
        """Set the start of the next solve without FROM_PUBLISHED: pose and tensions."""
        self.y[:6] = pose
        if tensions is None:
            robot = self.model.robot
            tensions = (np.clip(measured_tensions, robot.tension_min, robot.tension_max)
                        if measured_tensions is not None
                        else initial_tensions(self.model, np.asarray(pose, float), wrench))
        self.y[6:] = tensions

    # ------------------------------------------------------------- cold start
    def cold_start(self, lengths, wrench, flags, t, tv, vec, cov, published, tension_cov):
        """
        Solve the fused problem from the cold start's poses; ``(status code, message)``.

        From each start pose of :func:`cdpr_fk.cold_start._start_poses`
        (tensions: the load cells, else W t = w_e) a solve of up to
        :data:`COLD_ITERATIONS`; of the acceptable results (converged, taut,
        stable, upright, ...) the one of lowest cost is solved once more and
        published. None acceptable: the best refused one stays in ``out``
        (a slack one preferred, so that the status names the slack cable).
        """
        from .cold_start import _start_poses
        m = self.num_cables
        found, refused = [], []
        self.settings[SET_MAX_ITERATIONS] = COLD_ITERATIONS
        try:
            with np.errstate(all='ignore'):
                for pose0 in _start_poses(self.model, lengths):
                    self.set_start(pose0, None, wrench, t if flags & HAS_TENSIONS else None)
                    candidate = (flags | NO_PUBLISH) & ~(FROM_PUBLISHED | WANT_COVARIANCE)
                    status = self.message(lengths, wrench, candidate, t, tv, vec, cov, published,
                                          tension_cov)
                    entry = (float(self.info[INFO_COST]), self.out.copy(), status)
                    (found if status == CODE_OK else refused).append(entry)
        finally:
            self.settings[SET_MAX_ITERATIONS] = WARM_ITERATIONS
        if found:
            cost, best, _ = min(found, key=lambda e: e[0])
            self.y[:] = best[:m + 6]
            status = self.message(lengths, wrench, flags & ~(FROM_PUBLISHED | NO_PUBLISH), t, tv,
                                  vec, cov, published, tension_cov)
            return status, (f'fused cold start: {len(found)} of {len(found) + len(refused)} '
                            f'starts acceptable, the lowest cost ({cost:.4g}) kept')
        converged = [e for e in refused if e[2] in (STATUS_SLACK, STATUS_UNSTABLE)]
        pick = min(converged or refused, key=lambda e: (e[2] != STATUS_SLACK, e[0]))
        self.out[:] = pick[1]
        counts = {}
        for e in refused:
            counts[STATUS_NAMES[e[2]]] = counts.get(STATUS_NAMES[e[2]], 0) + 1
        summary = ', '.join(f'{k} {v}' for k, v in sorted(counts.items()))
        return pick[2], f'fused cold start: no start acceptable ({summary})'

    # ------------------------------------------------------------- results
    cost = _info_slot(INFO_COST, float, 'Sum of the squared normalized residuals at the last '
                      'solution (a chi-square).')
    iterations = _info_slot(INFO_ITERATIONS, int, 'Gauss-Newton iterations of the last solve.')
    converged = _info_slot(INFO_CONVERGED, bool, 'Whether the last solve met the step test.')
    covariance_ok = _info_slot(INFO_COVARIANCE_OK, bool, 'Whether the last solve wrote the '
                               'covariance (asked for, status ok, N regular).')
    rows = _info_slot(INFO_ROWS, int, 'Residual rows of the last solve (m+6, + m load cells, '
                      '+ 2 for an IMU).')

    def result(self, lengths, wrench=None, solve_time: float = 0.0, out=None):
        """Return the FKResult of the last solve (or of ``out``): status, message, residuals."""
        from .fk_result import FKResult
        return FKResult.from_output(self.model, self.out if out is None else out, lengths,
                                    SOLVER_NAME, NOT_A_THRESHOLD, solve_time, wrench=wrench)


class StaticFusion:
    """
    Fusion for a :class:`~cdpr_fk.static_estimator.StaticEstimator` (``estimator.sensor_fusion``).

    :meth:`add_lengths` replaces the estimator's solve for a sample that
    comes with load cells or an IMU reading (:meth:`usable`). Warm start:
    the estimator's last published estimate (fused or from lengths alone);
    the first sample, a cold-start or initialpose request, an unstable
    result and ``cold_start_after_failures`` failures in a row go through
    :meth:`FusionProblem.cold_start` (an initial pose first, if one is
    pending). A failure never changes the published estimate. The
    estimator's counters (failed by status, cold starts, solve times, the
    covariance counts) count fused samples too.
    """

    def __init__(self, estimator):
        self.est = estimator
        robot = estimator.robot
        self.problem = FusionProblem(estimator.model, robot.imu)
        self.owns_last = False            # the estimator's last sample was fused
        self.samples = 0                  # fused samples published
        self.cold_starts = 0
        self.consecutive_failures = 0
        self.last_inputs = 0              # flags of the last fused sample
        self._last = None                 # (lengths, wrench, solve time) of the last sample
        self._accepted = None             # the same of the last published fused sample
        self._result = None
        self._accepted_result = None
        self._dummy_tension_cov = np.zeros((robot.num_cables, robot.num_cables))

    def configure(self, config) -> None:
        """Take the weights of the length and statics rows from the estimator's uncertainty.*."""
        cov = self.est.covariance
        self.problem.set_noise(cov.length_std, cov.wrench_std)

    def usable(self, imu, tensions) -> bool:
        """Tell whether a sample with these inputs (either may be None) has anything to fuse."""
        return tensions is not None or (imu is not None and self.problem.has_imu_mount
                                        and (imu.has_specific_force or imu.has_orientation))

    # ------------------------------------------------------------- one sample
    def add_lengths(self, stamp_ns: int, lengths, wrench, imu, tensions) -> str:
        """Solve one sample with its fused inputs; 'ok' (estimator's buffers filled) or why not."""
        est = self.est
        problem = self.problem
        self.owns_last = True
        la = as_length_array(lengths)
        flags, t, tv, vec, cov = problem.inputs(
            imu, None if tensions is None else tensions.tensions,
            None if tensions is None else tensions.variances)
        tension_cov = self._dummy_tension_cov
        if est.want_covariance:
            flags |= WANT_COVARIANCE
            tension_cov = est.covariance.tension_covariance
        self.last_inputs = flags
        started = time.perf_counter()
        try:
            if est._seed_request is not None or not math.isfinite(est._fast_out[0]):
                status, why = self._seed(la, wrench, flags, t, tv, vec, cov, tension_cov)
            else:
                status = problem.message(la, wrench, flags | FROM_PUBLISHED, t, tv, vec, cov,
                                         est._fast_out, tension_cov)
                why = ''
                if status != CODE_OK:
                    status, why = self._after_failure(status, la, wrench, flags, t, tv, vec, cov,
                                                      tension_cov)
        except Exception as exc:  # a solver bug must not kill the node
            est._fail(FAIL_SOLVER_ERROR, f'fusion: {type(exc).__name__}: {exc}')
            est.pose_covariance = None
            return est.last_status
        elapsed = time.perf_counter() - started
        est.solve_times.append(elapsed)
        self._last = (la, wrench, elapsed)
        self._result = None
        if status != CODE_OK:
            self._fail(status, why, la, wrench, elapsed)
            est.pose_covariance = None
            return est.last_status
        self.consecutive_failures = 0
        self.samples += 1
        self._accepted = self._last
        self._accepted_result = None
        # the estimator's own record of its last publication is older now (its
        # last_accepted returns this one until its solver publishes again)
        est._fast_inputs = est._fast_result = est._last_accepted = None
        est._last_is_fast = False
        est.last_status = STATUS_OK
        if flags & WANT_COVARIANCE:
            self._covariance()
        else:
            est.pose_covariance = None
        return STATUS_OK

    def _covariance(self) -> None:
        """Point the estimator's covariance at the fused one (None if not computed); count it."""
        est, ok = self.est, self.problem.covariance_ok
        est.pose_covariance = self.problem.pose_covariance if ok else None
        if ok:
            est.covariances_out += 1
            return
        est.covariance_failed += 1
        est._log('warn', 'covariance', 'no covariance published: the fused normal matrix is '
                 'singular or not finite')

    def _fail(self, status: int, why: str, la, wrench, elapsed) -> None:
        result = self.problem.result(la, wrench, elapsed)
        name = (FAIL_NO_EQUILIBRIUM if status not in (STATUS_SLACK, STATUS_UNSTABLE)
                and why.startswith('fused cold start') else STATUS_NAMES[status])
        self.est._fail(name, f'fusion: {result.message}{"; " + why if why else ""}')

    def _seed(self, la, wrench, flags, t, tv, vec, cov, tension_cov):
        """Seed from a pending initial pose (request or parameter), else by a fused cold start."""
        est = self.est
        from .static_estimator import SEED_COLD_START
        request = est._seed_request
        pose = None
        if request is not None and request is not SEED_COLD_START:
            pose = request
        elif request is None and est.initial_pose is not None:
            pose = est.initial_pose
        if pose is not None:
            self.problem.set_start(pose, None, wrench, t if flags & HAS_TENSIONS else None)
            status = self.problem.message(la, wrench, flags, t, tv, vec, cov, est._fast_out,
                                          tension_cov)
            if status == CODE_OK:
                if request is pose:
                    est.initial_poses_used += 1
                est._seed_request = None
                return status, ''
            est._log('warn', 'fusion_initial_pose', 'fused solve from the initial pose: '
                     f'{STATUS_NAMES[status]}; trying a cold start')
        return self._cold_start(la, wrench, flags, t, tv, vec, cov, tension_cov)

    def _cold_start(self, la, wrench, flags, t, tv, vec, cov, tension_cov):
        est = self.est
        est.cold_starts += 1
        self.cold_starts += 1
        status, why = self.problem.cold_start(la, wrench, flags, t, tv, vec, cov, est._fast_out,
                                              tension_cov)
        if status == CODE_OK:
            est._seed_request = None
            est._log('info', 'fusion_cold_start', why)
        return status, why

    def _after_failure(self, status, la, wrench, flags, t, tv, vec, cov, tension_cov):
        """Re-seed at once after an unstable result, else after cold_start_after_failures."""
        est = self.est
        name = STATUS_NAMES[status]
        if status != STATUS_UNSTABLE:
            self.consecutive_failures += 1
            if self.consecutive_failures < est.cold_start_after_failures:
                return status, ''
        else:     # counted ('failed unstable'), as the estimator counts its own
            est.failed[name] += 1
        self.consecutive_failures = 0
        est._log('warn', 'fusion_re_seed', f'fused solve {name}: re-seeding by a cold start')
        return self._cold_start(la, wrench, flags, t, tv, vec, cov, tension_cov)

    # ------------------------------------------------------------- results, diagnostics
    @property
    def last_result(self):
        """Return the FKResult of the last fused sample (built on demand), None before one."""
        if self._result is None and self._last is not None:
            la, wrench, elapsed = self._last
            out = self.est._fast_out if self._last is self._accepted else None
            self._result = self.problem.result(la, wrench, elapsed, out)
        return self._result

    @property
    def last_accepted(self):
        """Return (FKResult, the state's undeformed lengths xi(s, t), wrench) last published."""
        if self._accepted is None:
            return None
        if self._accepted_result is None:
            la, wrench, elapsed = self._accepted
            result = self.problem.result(la, wrench, elapsed, self.est._fast_out)
            xi = self.problem.model.undeformed_lengths(result.pose, result.tensions)
            self._accepted_result = (result, xi, None if wrench is None else wrench.copy())
        return self._accepted_result

    def diagnostics(self) -> list[tuple[str, str]]:
        """Return key/value pairs: the inputs the last sample fused, its cost and residuals."""
        p = self.problem
        fused = self.last_inputs if self.owns_last else 0
        names = [label for bit, label in ((HAS_TENSIONS, TENSIONS_LABEL), (HAS_IMU, IMU_LABEL))
                 if fused & bit]
        values = [('fused inputs', ', '.join(names) or 'none'),
                  ('fused samples', str(self.samples)),
                  ('fusion cold starts', str(self.cold_starts))]
        if not fused:
            return values
        m = p.num_cables
        cables = p.model.robot.cable_names
        values += [('fusion cost (chi-square)', f'{p.cost:.4g}'),
                   ('fusion degrees of freedom', str(p.rows - (m + 6))),
                   ('fusion iterations', str(p.iterations))]
        r = p.model_residuals
        for i, name in enumerate(cables):
            values.append((f'normalized residual length {name}', f'{r[i]:.3g}'))
        values.append(('normalized residual wrench max', f'{np.abs(r[m:]).max():.3g}'))
        s = p.sensor_residuals
        if fused & HAS_TENSIONS:
            at_bound = [name for name, t in zip(cables, p.out[6:6 + m]) if t == 0.0]
            values.append(('fusion cables held at zero tension', ', '.join(at_bound) or 'none'))
            for i, name in enumerate(cables):
                values.append((f'normalized residual {TENSIONS_LABEL} {name}', f'{s[i]:.3g}'))
        if fused & HAS_IMU:
            values.append((f'normalized residual {IMU_LABEL} tilt', f'{s[m]:.3g}, {s[m + 1]:.3g}'))
        return values
