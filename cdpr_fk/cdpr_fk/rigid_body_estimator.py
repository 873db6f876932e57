"""
The ``rigid_body`` estimator: pose, twist and acceleration of the moving platform over time.

An extended Kalman filter over the rigid-body model of :mod:`cdpr_fk.dynamics`
(arrays in, arrays out, no ROS; the compiled part is
:mod:`cdpr_fk.rigid_body_filter`). It implements
:class:`cdpr_fk.estimator.Estimator`; docs/dynamics_estimator.md has the
design, its parameters and the measured figures.

State and process model
-----------------------
``x = [pose (6: p, Euler angles); twist (6: v_P, omega, base frame)]`` with
covariance ``P`` (12, 12). The encoder lengths l_a are the *inputs* that
drive the platform (Newton-Euler with Kelvin-Voigt cables, gravity, inertia
and centre of mass of the robot file); between two encoder samples they are
interpolated linearly. The model is integrated by RK4 from stamp to stamp
(sub-steps of at most ``dynamics.max_step``); ``P`` is propagated with the
model's analytic Jacobian and white linear / angular acceleration noise
(``dynamics.process_noise_linear`` / ``_angular``: what the model does not
know, e.g. inertia or damping errors).

Measurements
------------
* IMU (``imu``, REP 145): specific force and angular rate at the mount,
  predicted from the state and the model's accelerations
  (:func:`cdpr_fk.sensors.imu_reading_into`, chained Jacobian), fused at
  each sample's own stamp; covariances of the message, else ``fusion.*``.
* Load cells (``measured_tensions``): the Kelvin-Voigt tensions of the state
  (the processor has removed gains and offsets), fused at their stamps.

Time
----
Message stamps, never arrival times. Samples are buffered; an encoder
sample at ``t_k`` runs the filter from ``t_{k-1}`` to ``t_k`` through every
buffered sample stamped in between (at its stamp), keeps the later ones for
the next interval, and drops (counts) the ones stamped before ``t_{k-1}``
(late: the filter has passed them). So an IMU sample stamped at or before
``t_k`` that arrived before the encoder sample is in the estimate published
for ``t_k``; one that arrives after it, in the next (no added latency, no
sample lost unless it is older than the previous encoder stamp). A
duplicate encoder stamp integrates nothing and publishes the estimate at
that stamp again (with any sample of that stamp that arrived since). A gap
is integrated in sub-steps; a gap longer than ``dynamics.max_gap``, or a
stamp that goes backwards, re-seeds.

Seeding and rest
----------------
The first sample (and ``~/reset``, ``initialpose``, a re-seed) is solved by
the static estimator (:class:`cdpr_fk.static_estimator.StaticEstimator`:
initial pose or cold start, its first-order covariance); the filter starts
there with zero twist and the prior ``dynamics.initial_pose_std`` /
``initial_twist_std`` (the platform may already swing). An estimate whose
state or covariance is not finite, or whose cables are all slack, is never
published: the filter is re-seeded from the static solution of that sample.

Encoders alone do not observe a swing. When no IMU is active and the
winches have been still (within ``dynamics.still_tolerance``) for
``dynamics.rest_delay``, the twist is damped so that a swing decays as
``exp(-t / dynamics.rest_time_constant)``: the damping a real platform has
beyond the robot file's (air, pulleys, cable hysteresis). This is what makes
the estimate converge to the static solution at rest when the robot file
says damping 0 and no IMU arrives (the model's own cable damping barely
damps the pendulum modes); with rest_time_constant 0 a swing goes on as in
the undamped model.
"""
from __future__ import annotations

from collections import Counter
import math
import time

import numpy as np

from . import rigid_body_filter as rbf
from . import rigid_body_step as rbs
from .estimator import ConfigError, LogFn, STATUS_OK

#: Capacity of the IMU / load-cell sample buffers: 2 s at 1 kHz (an input that runs ahead of
#: joint_states, e.g. while the node catches up on a backlog, is still fused at its stamps).
BUFFER_CAPACITY = 2000
#: Re-seed reasons (diagnostics "re-seeds <reason>").
RESEED_NON_FINITE = 'non_finite'
RESEED_ALL_SLACK = 'all_cables_slack'
RESEED_BACKWARDS = 'stamp_backwards'
RESEED_GAP = 'gap'
RESEED_REQUESTED = 'requested'
RESEED_REASONS = (RESEED_NON_FINITE, RESEED_ALL_SLACK, RESEED_BACKWARDS, RESEED_GAP,
                  RESEED_REQUESTED)
_STEP_RESEED = {rbf.STATUS_NON_FINITE: RESEED_NON_FINITE, rbf.STATUS_ALL_SLACK: RESEED_ALL_SLACK,
                rbs.STATUS_BACKWARDS: RESEED_BACKWARDS, rbs.STATUS_GAP: RESEED_GAP}
#: Weight of a new sample in the running means of the normalized innovations.
NIS_WEIGHT = 0.01


class RigidBodyEstimator:
    """
    :class:`cdpr_fk.estimator.Estimator` of ``dynamics.model`` ``rigid_body``.

    ``RigidBodyEstimator(robot, config, log)``: ``robot`` with
    ``platform.inertia`` (else ConfigError naming dynamics.model), ``config``
    an FkConfig (the static estimator's parameters for seeding, and
    ``dynamics.*``), ``log(level, key, text)``.

    Output buffers (views of one preallocated block, see
    :mod:`cdpr_fk.rigid_body_step`), besides the protocol's: ``acceleration``
    (6,) [a_P; alpha], base frame, m/s^2 and rad/s^2; ``state`` (12,) and
    ``covariance`` (12, 12), the filter's. ``pose_covariance`` is always
    filled (the odometry carries it).
    """

    name = 'rigid_body'
    provides_twist = True

    def __init__(self, robot, config, log: LogFn | None = None):
        from .dynamics import NoInertia, RigidBodyModel
        from .sensors import imu_mount_parameters
        from .static_estimator import StaticEstimator
        if not robot.has_inertia:
            raise ConfigError(f'parameter dynamics.model: rigid_body needs platform.inertia in '
                              f'the robot file {robot.source}')
        self._log = log or (lambda level, key, text: None)
        self.robot = robot
        self.static = StaticEstimator(robot, config, log)
        self.model = self.static.model
        try:
            self.dynamics = RigidBodyModel(robot, self.model)
        except NoInertia as exc:
            raise ConfigError(f'parameter dynamics.model: {exc}') from None
        m = self.num_cables = robot.num_cables
        # writable contiguous copies: one compiled signature whatever flags the model's have
        # (a read-only array is another numba type, compiled again on first use)
        self._params = np.array(self.dynamics.params, dtype=float, order='C')
        self._body = np.array(self.dynamics.body, dtype=float)
        self._damping = np.array(self.dynamics.damping, dtype=float)
        self.mount = np.array(imu_mount_parameters(robot.imu) if robot.imu is not None
                              else np.zeros(0), dtype=float)
        self._arrays = make_arrays(m, BUFFER_CAPACITY)
        (self._block, self._ints, self._imu_stamps, self._imu_data, self._ten_stamps,
         self._ten_data, self._stats, self._work, self._dummy) = self._arrays
        o = rbs.block_offsets(m)
        b = self._block
        self.state = b[o[0]:o[0] + 12]
        self.covariance = b[o[1]:o[1] + 144].reshape(12, 12)
        self.pose = b[o[5]:o[5] + 6]
        self.elongated = b[o[6]:o[6] + m]
        self.acceleration = b[o[7]:o[7] + 6]
        self.twist = b[o[8]:o[8] + 6]
        self.pose_covariance = b[o[9]:o[9] + 36].reshape(6, 6)
        self.twist_covariance = b[o[10]:o[10] + 36].reshape(6, 6)
        self.tensions = b[o[11]:o[11] + m]
        self._lengths = b[o[13]:o[13] + m]
        self._settings = np.zeros(rbf.SETTINGS_SIZE)
        self.want_covariance = True
        self.failed: Counter[str] = Counter()
        self.last_error = ''
        self.last_status: str | None = None
        self._seeded = False
        self._reseed_reason: str | None = None
        self.reseeds: Counter[str] = Counter()
        self.seeds = 0
        self.duplicates = 0
        self.imu_received = 0
        self.imu_overflow = 0
        self.tensions_overflow = 0
        from .static_estimator import RingBuffer
        self.step_times = RingBuffer(1000)          # s, per encoder sample
        self.configure(config)

    # ------------------------------------------------------------- configuration
    def configure(self, config) -> None:
        """Apply the live parameters (the static estimator's own, then ``dynamics.*``)."""
        self.static.configure(config)      # may refuse (ConfigError): then nothing changes
        s = self._settings
        s[rbf.SET_Q_LINEAR] = config.dynamics_process_noise_linear ** 2
        s[rbf.SET_Q_ANGULAR] = config.dynamics_process_noise_angular ** 2
        s[rbf.SET_MAX_STEP] = config.dynamics_max_step
        rest_tau = config.dynamics_rest_time_constant
        # a velocity damping c gives an underdamped mode the decay rate c / 2: c = 2 / tau
        s[rbf.SET_REST_RATE] = 2.0 / rest_tau if rest_tau > 0 else 0.0
        s[rbf.SET_GRAVITY] = self.robot.gravity
        s[rbf.SET_GATE] = config.dynamics_innovation_gate
        s[rbf.SET_JACOBIAN_INTERVAL] = config.dynamics_jacobian_interval
        s[rbf.SET_NIS_WEIGHT] = NIS_WEIGHT
        s[rbf.SET_MAX_AGE] = config.fusion_max_age
        s[rbf.SET_REST_DELAY] = config.dynamics_rest_delay
        s[rbf.SET_STILL_TOLERANCE] = config.dynamics_still_tolerance
        self._model_accel_variance = config.dynamics_model_accel_std ** 2
        self.initial_pose_std = tuple(config.dynamics_initial_pose_std)
        self.initial_twist_std = tuple(config.dynamics_initial_twist_std)
        self.max_gap_ns = int(round(config.dynamics_max_gap * 1e9))

    def warm_up(self) -> float:
        """Compile or load the static solve path and the filter kernels; seconds taken."""
        started = time.perf_counter()
        self.static.warm_up()
        from .dynamics import warm_up
        warm_up(self.robot)
        warm_up_kernels(self.robot)
        return time.perf_counter() - started

    # ------------------------------------------------------------- inputs
    def add_imu(self, stamp_ns: int, sample) -> None:
        """Buffer one validated IMU sample (specific force and rate where provided)."""
        self.imu_received += 1
        self.imu_overflow += rbs.store_imu(
            self._imu_stamps, self._imu_data, self._ints, stamp_ns, sample.specific_force,
            sample.specific_force_covariance, sample.angular_velocity,
            sample.angular_velocity_covariance, sample.has_specific_force,
            sample.has_angular_velocity, self._model_accel_variance)

    def add_tensions(self, stamp_ns: int, tensions, variances) -> None:
        """Buffer one load-cell sample: tensions (m,) N, variances (m,) N^2."""
        self.tensions_overflow += rbs.store_tensions(self._ten_stamps, self._ten_data,
                                                     self._ints, stamp_ns, tensions, variances)

    def request_cold_start(self) -> None:
        """Forget the estimate: the next sample re-seeds from a cold start."""
        self.static.request_cold_start()
        self._reseed_reason = RESEED_REQUESTED

    def request_initial_pose(self, pose) -> None:
        """Re-seed the next sample from the static solve started at ``pose`` (6,)."""
        self.static.request_initial_pose(pose)
        self._reseed_reason = RESEED_REQUESTED

    # ------------------------------------------------------------- per encoder sample
    def add_lengths(self, stamp_ns: int, lengths, wrench, imu=None, tensions=None) -> str:
        """Run the filter to ``stamp_ns``; 'ok' (outputs filled) or why nothing is published."""
        if not self._seeded or self._reseed_reason is not None:
            return self._seed(stamp_ns, lengths, wrench, self._reseed_reason)
        if stamp_ns == self._ints[rbs.INT_T_NS]:
            self.duplicates += 1
        started = time.perf_counter()
        status = self._step(stamp_ns, lengths, self.max_gap_ns)
        self.step_times.append(time.perf_counter() - started)
        if status != rbf.STATUS_OK:
            reason = _STEP_RESEED[status]
            if status in (rbf.STATUS_NON_FINITE, rbf.STATUS_ALL_SLACK):
                self._log('warn', f'reseed_{reason}', f'rigid_body estimate dropped ({reason}):'
                                                      ' re-seeding from the static solution')
            return self._seed(stamp_ns, lengths, wrench, reason)
        self.last_status = STATUS_OK
        return STATUS_OK

    def _step(self, stamp_ns, lengths, max_gap_ns) -> int:
        return rbs.step(self._block, self._ints, stamp_ns, lengths, max_gap_ns, self._settings,
                        self._params, self._body, self._damping, self.mount, self._imu_stamps,
                        self._imu_data, self._ten_stamps, self._ten_data, self._stats,
                        self._work, self._dummy)

    # ------------------------------------------------------------- seeding
    def _seed(self, stamp_ns: int, lengths, wrench, reason: str | None) -> str:
        """Start the filter from the static solution of this sample (twist zero)."""
        if reason is not None:
            self.reseeds[reason] += 1
            if reason != RESEED_REQUESTED:
                # the static warm start is as old as the last seed: start it afresh
                self.static.request_cold_start()
        self.static.want_covariance = True
        status = self.static.add_lengths(stamp_ns, lengths, wrench)
        if status != STATUS_OK:
            self.failed[status] += 1
            self.last_status = status
            self.last_error = f'seed: {self.static.last_error}'
            return status
        self._reseed_reason = None
        self.seeds += 1
        self._set_seed_state(self.static.pose, self.static.pose_covariance)
        ints = self._ints
        # the buffered samples of a time line that went backwards are forgotten, else those
        # stamped before the seed
        keep_from = np.iinfo(np.int64).max if reason == RESEED_BACKWARDS else stamp_ns
        rbs.drop_before(self._imu_stamps, ints, rbs.INT_IMU_HEAD, keep_from)
        rbs.drop_before(self._ten_stamps, ints, rbs.INT_TEN_HEAD, keep_from)
        ints[rbs.INT_IMU_LAST] = 0
        ints[rbs.INT_T_NS] = stamp_ns
        ints[rbs.INT_HAVE_K1] = 0
        ints[rbs.INT_MOVING] = 0
        self._lengths[:] = lengths
        # fuse what is stamped at the seed's instant; integrate nothing
        if self._step(stamp_ns, lengths, self.max_gap_ns) != rbf.STATUS_OK:
            # a sample at the seed's instant broke it: seed again without the buffered ones
            self._set_seed_state(self.static.pose, self.static.pose_covariance)
            rbs.drop_before(self._imu_stamps, ints, rbs.INT_IMU_HEAD, np.iinfo(np.int64).max)
            rbs.drop_before(self._ten_stamps, ints, rbs.INT_TEN_HEAD, np.iinfo(np.int64).max)
            ints[rbs.INT_HAVE_K1] = 0
            status = self._step(stamp_ns, lengths, self.max_gap_ns)
            if status != rbf.STATUS_OK:   # nothing of this sample is published; re-seed next
                self._seeded = False
                self.failed[status] += 1
                self.last_status = status
                self.last_error = f'seed: the first filter step failed ({status})'
                return status
        self._seeded = True
        self._log('info', 'seed', 'rigid_body filter seeded from the static solution'
                                  f"{' (' + reason + ')' if reason else ''}")
        self.last_status = STATUS_OK
        return STATUS_OK

    def _set_seed_state(self, pose, static_covariance) -> None:
        """X = [pose, 0]; P = the static covariance + the swing prior (Euler angles)."""
        from .rotation import angular_velocity_map_inverse
        x, P = self.state, self.covariance
        x[:6] = pose
        x[6:] = 0.0
        P[:] = 0.0
        e_inv = angular_velocity_map_inverse(x[3:6])
        t = np.eye(6)
        t[3:, 3:] = e_inv                 # rotation vector -> Euler angles
        if static_covariance is not None:
            P[:6, :6] = t @ static_covariance @ t.T
        sp, sa = self.initial_pose_std
        sv, sw = self.initial_twist_std
        P[:3, :3] += sp ** 2 * np.eye(3)
        P[3:6, 3:6] += sa ** 2 * (e_inv @ e_inv.T)
        P[6:, 6:] = np.diag([sv ** 2] * 3 + [sw ** 2] * 3)

    # ------------------------------------------------------------- diagnostics
    @property
    def at_rest(self) -> bool:
        """Tell whether the winches were still for dynamics.rest_delay at the last sample."""
        return bool(self._ints[rbs.INT_AT_REST])

    @property
    def imu_active(self) -> bool:
        """Tell whether an IMU sample was fused or is pending within fusion.max_age."""
        return bool(self._ints[rbs.INT_IMU_ACTIVE])

    def diagnostics(self) -> list[tuple[str, str]]:
        """Key/value pairs of the ``cdpr_fk: solver`` status (docs/dynamics_estimator.md)."""
        st = self._stats
        fused = [label for label, i in (('imu', rbf.STAT_IMU_USED),
                                        ('measured_tensions', rbf.STAT_TENSIONS_USED))
                 if st[i] > 0]
        imu_state = ('none yet' if self.imu_received == 0 else
                     'active' if self.imu_active else 'stopped: encoders only')
        if self.mount.size == 0:
            imu_state = 'no imu mount in the robot file: encoders only'
        std = np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
        values = [
            ('dynamics model', self.name),
            ('last status', self.last_status or 'no message yet'),
            ('stable', 'unknown'),
            ('solver (seed)', self.static.solver_name),
            ('inputs fused', ', '.join(['joint_states'] + fused)),
            ('imu fusion', imu_state),
            ('at rest (winches still)', str(self.at_rest).lower()),
            ('rest relaxation', 'on' if self.at_rest and not self.imu_active else 'off'),
            ('imu fused', str(int(st[rbf.STAT_IMU_USED]))),
            ('imu late (dropped)', str(int(st[rbf.STAT_IMU_LATE]))),
            ('imu gated', str(int(st[rbf.STAT_IMU_GATED]))),
            ('imu buffer overflow', str(self.imu_overflow)),
            ('normalized innovation imu', f'{st[rbf.STAT_IMU_NIS]:.3g}'),
            ('measured_tensions fused', str(int(st[rbf.STAT_TENSIONS_USED]))),
            ('measured_tensions late (dropped)', str(int(st[rbf.STAT_TENSIONS_LATE]))),
            ('measured_tensions gated', str(int(st[rbf.STAT_TENSIONS_GATED]))),
            ('measured_tensions buffer overflow', str(self.tensions_overflow)),
            ('normalized innovation measured_tensions', f'{st[rbf.STAT_TENSIONS_NIS]:.3g}'),
            ('innovation solves failed', str(int(st[rbf.STAT_SINGULAR]))),
            ('filter step time p50 (ms)', f'{self.step_times.percentile(50) * 1e3:.3f}'),
            ('filter step time p99 (ms)', f'{self.step_times.percentile(99) * 1e3:.3f}'),
            ('integration steps', str(int(st[rbf.STAT_STEPS]))),
            ('model jacobians', str(int(st[rbf.STAT_JACOBIANS]))),
            ('duplicate stamps', str(self.duplicates)),
            ('seeds', str(self.seeds)),
            ('re-seeds', str(sum(self.reseeds.values()))),
            ('position std max (mm)', f'{std[:3].max() * 1e3:.4g}'),
            ('velocity std max (mm/s)', f'{std[6:9].max() * 1e3:.4g}'),
            ('angular velocity std max (rad/s)', f'{std[9:].max():.4g}'),
        ]
        values += [(f're-seeds {reason}', str(self.reseeds.get(reason, 0)))
                   for reason in RESEED_REASONS]
        values += [(f'failed {status}', str(n)) for status, n in sorted(self.failed.items())]
        return values


def make_arrays(m: int, capacity: int) -> tuple:
    """
    Allocate the estimator's arrays for m cables and rings of ``capacity`` samples.

    (block, ints, imu stamps, imu data, load-cell stamps, load-cell data,
    stats, work, dummy), as :func:`cdpr_fk.rigid_body_step.step` takes them.
    """
    stats = np.zeros(rbf.STATS_SIZE)
    stats[rbf.STAT_IMU_NIS] = stats[rbf.STAT_TENSIONS_NIS] = math.nan
    return (np.zeros(rbs.block_offsets(m)[-1]), np.zeros(rbs.INTS_SIZE, dtype=np.int64),
            np.zeros(capacity, dtype=np.int64), np.zeros((capacity, rbf.IMU_ROW)),
            np.zeros(capacity, dtype=np.int64), np.zeros((capacity, 2 * m)), stats,
            np.zeros(rbf.work_size(m)), np.zeros((1, 1)))


def warm_up_kernels(robot=None) -> None:
    """
    Compile (or load from numba's cache) the kernels of the estimator's per-message path.

    The compiled signatures do not depend on the robot (writable float64
    arrays, as the estimator passes them); ``robot`` defaults to the
    packaged craft_like_4c_dynamic.
    """
    from .dynamics import RigidBodyModel
    from .robot import load_robot, packaged_robot_path
    from .sensors import imu_mount_parameters
    if robot is None:
        robot = load_robot(packaged_robot_path('craft_like_4c_dynamic'))
    model = RigidBodyModel(robot)
    m = model.num_cables
    params, body = np.array(model.params), np.array(model.body)
    damping = np.array(model.damping)
    mount = np.array(imu_mount_parameters(robot.imu) if robot.imu is not None else np.zeros(0))
    block, ints, imu_stamps, imu_data, ten_stamps, ten_data, stats, work, dummy = \
        make_arrays(m, 4)
    o = rbs.block_offsets(m)
    pose = np.concatenate([params[:-1, :2].mean(axis=0), [1.0, 0.0, 0.0, 0.0]])
    la = model.kinetostatics.elongated_lengths(pose) * 0.999
    block[o[0]:o[0] + 6] = pose
    block[o[1]:o[1] + 144] = np.eye(12).reshape(144) * 1e-6
    block[o[13]:o[13] + m] = la
    settings = np.zeros(rbf.SETTINGS_SIZE)
    settings[rbf.SET_MAX_STEP] = 1e-3
    eye = np.eye(3)
    for k, rest in enumerate((0.0, 2.0)):
        settings[rbf.SET_REST_RATE] = rest
        stamp = (k + 1) * 1_000_000
        rbs.store_imu(imu_stamps, imu_data, ints, stamp, np.array([0.0, 0.0, 9.81]), eye,
                      np.zeros(3), eye, True, True, 0.0)
        rbs.store_tensions(ten_stamps, ten_data, ints, stamp, np.ones(m), np.ones(m))
        rbs.step(block, ints, stamp, la, 10**9, settings, params, body, damping, mount,
                 imu_stamps, imu_data, ten_stamps, ten_data, stats, work, dummy)
    rbs.drop_before(imu_stamps, ints, rbs.INT_IMU_HEAD, 0)
