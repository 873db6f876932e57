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

import numpy as np

from . import rigid_body_filter as rbf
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
#: Weight of a new sample in the running means of the normalized innovations.
_EXPONENTIAL_WEIGHT = 0.01      # of the running mean of the normalized innovations


class _SampleBuffer:
    """
    Stamped samples not yet fused: a preallocated ring (the oldest dropped when full).

    ``ring`` (int64) holds [head, count] at ``ring[offset:offset + 2]`` (the
    filter kernel advances them as it fuses).
    """

    def __init__(self, capacity: int, shape_z, shape_cov, ring, offset: int, shape_mask=None):
        self.stamps = np.zeros(capacity, dtype=np.int64)
        self.z = np.zeros((capacity,) + shape_z)
        self.cov = np.zeros((capacity,) + shape_cov)
        self.mask = np.zeros((capacity,) + shape_mask, dtype=np.int64) if shape_mask else None
        self._ring, self._head, self._count = ring, offset, offset + 1
        self.overflow = 0
        self.received = 0

    @property
    def count(self) -> int:
        """Return the number of pending samples."""
        return int(self._ring[self._count])

    @property
    def newest(self) -> int:
        """Return the index of the newest pending sample (count > 0)."""
        return int((self._ring[self._head] + self._ring[self._count] - 1) % len(self.stamps))

    def slot(self, stamp_ns: int) -> int:
        """Return the index to fill for a new sample (dropping the oldest if full)."""
        self.received += 1
        ring, capacity = self._ring, len(self.stamps)
        if ring[self._count] == capacity:
            self.overflow += 1
            ring[self._head] = (ring[self._head] + 1) % capacity
            ring[self._count] -= 1
        k = int((ring[self._head] + ring[self._count]) % capacity)
        ring[self._count] += 1
        self.stamps[k] = stamp_ns
        return k

    def drop_before(self, stamp_ns: int | None) -> None:
        """Forget the samples stamped before ``stamp_ns`` (all of them for None)."""
        ring, capacity = self._ring, len(self.stamps)
        while ring[self._count] > 0 and (stamp_ns is None
                                         or self.stamps[ring[self._head]] < stamp_ns):
            ring[self._head] = (ring[self._head] + 1) % capacity
            ring[self._count] -= 1


class RigidBodyEstimator:
    """
    :class:`cdpr_fk.estimator.Estimator` of ``dynamics.model`` ``rigid_body``.

    ``RigidBodyEstimator(robot, config, log)``: ``robot`` with
    ``platform.inertia`` (else ConfigError naming dynamics.model), ``config``
    an FkConfig (the static estimator's parameters for seeding, and
    ``dynamics.*``), ``log(level, key, text)``.

    Output buffers (besides the protocol's): ``acceleration`` (6,) [a_P;
    alpha], base frame, m/s^2 and rad/s^2; ``state`` (12,) and
    ``covariance`` (12, 12), the filter's.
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
        self.want_covariance = True
        self.failed: Counter[str] = Counter()
        self.last_error = ''
        self.last_status: str | None = None
        # filter state
        self.state = np.zeros(12)
        self.covariance = np.zeros((12, 12))
        self._k1 = np.zeros(12)
        self._A = np.zeros((12, 12 + m))
        self._have_k1 = False
        self._jacobian_age = np.zeros(1)
        self._t_ns = 0
        self._lengths = np.zeros(m)
        self._seeded = False
        self._reseed_reason: str | None = None
        self._work = rbf.FilterWork(m)
        self._settings = np.zeros(rbf.SETTINGS_SIZE)
        self._stats = np.zeros(rbf.STATS_SIZE)
        # [imu head, imu count, load-cell head, load-cell count, last fused imu stamp]
        self._ring = np.zeros(5, dtype=np.int64)
        self._imu = _SampleBuffer(BUFFER_CAPACITY, (6,), (6, 6), self._ring, 0, (2,))
        self._ten = _SampleBuffer(BUFFER_CAPACITY, (m,), (m,), self._ring, 2)
        # outputs
        self.pose = np.full(6, np.nan)
        self.tensions = np.full(m, np.nan)
        self.elongated = np.full(m, np.nan)
        self.acceleration = np.full(6, np.nan)
        self.twist = None
        self.twist_covariance = None
        self.pose_covariance = None
        self._twist = np.zeros(6)
        self._twist_cov = np.zeros((6, 6))
        self._pose_cov = np.zeros((6, 6))
        self._out_work = np.zeros(300)
        # rest detection (winches still) and statistics
        self._still_ref = np.zeros(m)
        self._still_since_ns: int | None = None
        self.at_rest = False
        self.imu_active = False
        self.reseeds: Counter[str] = Counter()
        self.seeds = 0
        self.duplicates = 0
        self.samples_out = 0
        self.mean_nis = {'imu': math.nan, 'measured_tensions': math.nan}
        self._fused_ever = {'imu': 0, 'measured_tensions': 0}
        self.configure(config)

    # ------------------------------------------------------------- configuration
    def configure(self, config) -> None:
        """Apply the live parameters (``dynamics.*``; the static estimator's own)."""
        self.static.configure(config)
        s = self._settings
        s[rbf.SET_Q_LINEAR] = config.dynamics_process_noise_linear ** 2
        s[rbf.SET_Q_ANGULAR] = config.dynamics_process_noise_angular ** 2
        s[rbf.SET_MAX_STEP] = config.dynamics_max_step
        rest_tau = config.dynamics_rest_time_constant
        # velocity damping c halves into the decay rate of an underdamped mode: c = 2 / tau
        s[rbf.SET_REST_RATE] = 2.0 / rest_tau if rest_tau > 0 else 0.0
        s[rbf.SET_GRAVITY] = self.robot.gravity
        s[rbf.SET_GATE] = config.dynamics_innovation_gate
        s[rbf.SET_JACOBIAN_INTERVAL] = config.dynamics_jacobian_interval
        self._model_accel_variance = config.dynamics_model_accel_std ** 2
        self.initial_pose_std = tuple(config.dynamics_initial_pose_std)
        self.initial_twist_std = tuple(config.dynamics_initial_twist_std)
        self.max_gap_ns = int(round(config.dynamics_max_gap * 1e9))
        self.max_age_ns = int(round(config.fusion_max_age * 1e9))
        self.rest_delay_ns = int(round(config.dynamics_rest_delay * 1e9))
        self.still_tolerance = config.dynamics_still_tolerance
        self.rest_time_constant = rest_tau

    def warm_up(self) -> float:
        """Compile or load the static solve path and the filter kernels; seconds taken."""
        import time
        started = time.perf_counter()
        self.static.warm_up()
        from .dynamics import warm_up
        warm_up(self.robot)
        warm_up_kernels(self.robot)
        return time.perf_counter() - started

    # ------------------------------------------------------------- inputs
    def add_imu(self, stamp_ns: int, sample) -> None:
        """Buffer one validated IMU sample (specific force and rate where provided)."""
        buf = self._imu
        k = buf.slot(stamp_ns)
        z, cov, mask = buf.z[k], buf.cov[k], buf.mask[k]
        cov[:] = 0.0
        mask[0] = sample.has_specific_force
        mask[1] = sample.has_angular_velocity
        if sample.has_specific_force:
            z[:3] = sample.specific_force
            cov[:3, :3] = sample.specific_force_covariance
            for i in range(3):
                cov[i, i] += self._model_accel_variance
        if sample.has_angular_velocity:
            z[3:] = sample.angular_velocity
            cov[3:, 3:] = sample.angular_velocity_covariance

    def add_tensions(self, stamp_ns: int, tensions, variances) -> None:
        """Buffer one load-cell sample: tensions (m,) N, variances (m,) N^2."""
        buf = self._ten
        k = buf.slot(stamp_ns)
        buf.z[k] = tensions
        buf.cov[k] = variances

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
        self.imu_active = self._imu_alive(stamp_ns)
        if not self._seeded or self._reseed_reason is not None:
            return self._seed(stamp_ns, lengths, wrench, self._reseed_reason)
        dt_ns = stamp_ns - self._t_ns
        if dt_ns < 0:
            return self._seed(stamp_ns, lengths, wrench, RESEED_BACKWARDS)
        if dt_ns > self.max_gap_ns:
            return self._seed(stamp_ns, lengths, wrench, RESEED_GAP)
        la0 = self._lengths
        if dt_ns == 0:
            self.duplicates += 1
            if not np.array_equal(la0, lengths):
                self._have_k1 = False     # new lengths at the same instant: slope again
            la0 = lengths
        self._update_rest(stamp_ns, lengths)
        status = self._run(stamp_ns, la0, lengths, self.at_rest and not self.imu_active)
        if status != rbf.STATUS_OK:
            reason = RESEED_NON_FINITE if status == rbf.STATUS_NON_FINITE else RESEED_ALL_SLACK
            self._log('warn', f'reseed_{reason}', f'rigid_body estimate dropped ({reason}): '
                                                  're-seeding from the static solution')
            return self._seed(stamp_ns, lengths, wrench, reason)
        self._t_ns = stamp_ns
        self._lengths = lengths
        return self._publish()

    def _imu_alive(self, stamp_ns: int) -> bool:
        """
        Tell whether IMU samples come: one fused or pending within fusion.max_age of the stamp.

        Not the processor's ``imu`` argument: samples that run ahead of the
        encoders (a backlog being caught up) are still fused at their stamps.
        """
        oldest = stamp_ns - self.max_age_ns
        buf = self._imu
        if buf.count and buf.stamps[buf.newest] >= oldest:
            return True
        return self._ring[4] != 0 and self._ring[4] >= oldest

    def _run(self, stamp_ns, la0, la1, rest: bool) -> int:
        imu, ten = self._imu, self._ten
        stats = self._stats
        before_imu, before_ten = stats[rbf.STAT_IMU_USED], stats[rbf.STAT_TENSIONS_USED]
        nis_imu, nis_ten = stats[rbf.STAT_IMU_NIS], stats[rbf.STAT_TENSIONS_NIS]
        with np.errstate(all='ignore'):
            status = rbf.run_interval(
                self.state, self.covariance, self._t_ns, stamp_ns, la0, la1, rest,
                self._settings, self._params, self._body, self._damping, self.mount, imu.stamps,
                imu.z, imu.cov, imu.mask, ten.stamps, ten.z, ten.cov, self._ring, stats,
                self._k1, self._A, self._jacobian_age, self._have_k1, self.tensions,
                self._work.work, self._work.dummy)
        self._have_k1 = True
        self._running_nis('imu', stats[rbf.STAT_IMU_USED] - before_imu,
                          stats[rbf.STAT_IMU_NIS] - nis_imu)
        self._running_nis('measured_tensions', stats[rbf.STAT_TENSIONS_USED] - before_ten,
                          stats[rbf.STAT_TENSIONS_NIS] - nis_ten)
        return status

    def _running_nis(self, label: str, used: float, nis_sum: float) -> None:
        if used <= 0:
            return
        self._fused_ever[label] += int(used)
        mean = nis_sum / used
        old = self.mean_nis[label]
        self.mean_nis[label] = mean if math.isnan(old) else (
            old + _EXPONENTIAL_WEIGHT * (mean - old))

    def _update_rest(self, stamp_ns: int, lengths) -> None:
        """Track whether the winches have been still for rest_delay (stamp time)."""
        if (self._still_since_ns is None
                or np.max(np.abs(lengths - self._still_ref)) > self.still_tolerance):
            self._still_ref[:] = lengths
            self._still_since_ns = stamp_ns
        self.at_rest = (self.rest_time_constant > 0
                        and stamp_ns - self._still_since_ns >= self.rest_delay_ns)

    def _publish(self) -> str:
        with np.errstate(all='ignore'):
            rbf.outputs_into(self.state, self.covariance, self._k1, self._params,
                             self.pose, self.elongated, self.acceleration, self._twist,
                             self._pose_cov, self._twist_cov, self._out_work)
        self.twist = self._twist
        self.twist_covariance = self._twist_cov
        # always computed (the odometry carries it); the processor publishes
        # platform_pose_with_covariance only while somebody subscribes
        self.pose_covariance = self._pose_cov
        self.last_status = STATUS_OK
        self.samples_out += 1
        return STATUS_OK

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
            self.twist = self.twist_covariance = self.pose_covariance = None
            return status
        self._reseed_reason = None
        self.seeds += 1
        x, P = self.state, self.covariance
        x[:6] = self.static.pose
        x[6:] = 0.0
        P[:] = 0.0
        from .rotation import angular_velocity_map
        e_inv = np.linalg.inv(angular_velocity_map(x[3:6]))
        if self.static.pose_covariance is not None:
            c = self.static.pose_covariance
            t = np.eye(6)
            t[3:, 3:] = e_inv                 # rotation vector -> Euler angles
            P[:6, :6] = t @ c @ t.T
        sp, sa = self.initial_pose_std
        sv, sw = self.initial_twist_std
        P[:6, :6] += np.diag([sp ** 2] * 3 + [0.0] * 3)
        P[3:6, 3:6] += sa ** 2 * (e_inv @ e_inv.T)
        P[6:, 6:] = np.diag([sv ** 2] * 3 + [sw ** 2] * 3)
        self._t_ns = stamp_ns
        self._lengths = lengths
        self._have_k1 = False
        # a stamp that went backwards (a replay restarting): the buffered samples are of the
        # old time line
        keep_from = None if reason == RESEED_BACKWARDS else stamp_ns
        self._imu.drop_before(keep_from)
        self._ten.drop_before(keep_from)
        self._ring[4] = 0
        self._still_ref[:] = lengths
        self._still_since_ns = stamp_ns
        self.at_rest = False
        # fuse what is stamped at the seed's instant; integrate nothing
        status = self._run(stamp_ns, lengths, lengths, False)
        if status != rbf.STATUS_OK:       # the static solution itself: publish it as seeded
            x[:6] = self.static.pose
            x[6:] = 0.0
        self._seeded = True
        self._log('info', 'seed', f'rigid_body filter seeded from the static solution'
                                  f"{' (' + reason + ')' if reason else ''}")
        return self._publish()

    # ------------------------------------------------------------- diagnostics
    def diagnostics(self) -> list[tuple[str, str]]:
        """Key/value pairs of the ``cdpr_fk: solver`` status (docs/dynamics_estimator.md)."""
        st = self._stats
        fused = [label for label, n in self._fused_ever.items() if n > 0]
        imu_state = ('none yet' if self._imu.received == 0 else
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
            ('imu buffer overflow', str(self._imu.overflow)),
            ('normalized innovation imu', f"{self.mean_nis['imu']:.3g}"),
            ('measured_tensions fused', str(int(st[rbf.STAT_TENSIONS_USED]))),
            ('measured_tensions late (dropped)', str(int(st[rbf.STAT_TENSIONS_LATE]))),
            ('measured_tensions gated', str(int(st[rbf.STAT_TENSIONS_GATED]))),
            ('normalized innovation measured_tensions',
             f"{self.mean_nis['measured_tensions']:.3g}"),
            ('innovation solves failed', str(int(st[rbf.STAT_SINGULAR]))),
            ('integration steps', str(int(st[rbf.STAT_STEPS]))),
            ('model jacobians', str(int(st[rbf.STAT_JACOBIANS]))),
            ('duplicate stamps', str(self.duplicates)),
            ('seeds', str(self.seeds)),
            ('re-seeds', str(sum(self.reseeds.values()))),
            ('position std max (mm)', f'{std[:3].max() * 1e3:.4g}'),
            ('velocity std max (mm/s)', f'{std[6:9].max() * 1e3:.4g}'),
            ('angular velocity std max (rad/s)', f'{std[9:].max():.4g}'),
        ]
        for reason in (RESEED_NON_FINITE, RESEED_ALL_SLACK, RESEED_BACKWARDS, RESEED_GAP,
                       RESEED_REQUESTED):
            values.append((f're-seeds {reason}', str(self.reseeds.get(reason, 0))))
        values += [(f'failed {status}', str(n)) for status, n in sorted(self.failed.items())]
        return values


def warm_up_kernels(robot=None) -> None:
    """
    Compile (or load from numba's cache) the filter kernels of :mod:`cdpr_fk.rigid_body_filter`.

    The compiled signature does not depend on the robot (writable float64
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
    x = np.zeros(12)
    x[:6] = np.concatenate([params[:-1, :2].mean(axis=0), [1.0, 0.0, 0.0, 0.0]])
    la = model.kinetostatics.elongated_lengths(x[:6]) * 0.999
    ring = np.zeros(5, dtype=np.int64)
    imu = _SampleBuffer(2, (6,), (6, 6), ring, 0, (2,))
    ten = _SampleBuffer(2, (m,), (m,), ring, 2)
    imu.slot(1)
    imu.mask[0] = (1, 1)
    imu.cov[0] = np.eye(6)
    ten.slot(1)
    ten.cov[0] = 1.0
    settings = np.zeros(rbf.SETTINGS_SIZE)
    settings[rbf.SET_MAX_STEP] = 1e-3
    for rest in (False, True):
        with np.errstate(all='ignore'):
            rbf.run_interval(x, np.eye(12) * 1e-6, 0, 1_000_000, la, la, rest, settings, params,
                             body, damping, mount, imu.stamps, imu.z, imu.cov, imu.mask,
                             ten.stamps, ten.z, ten.cov, ring, np.zeros(rbf.STATS_SIZE),
                             np.zeros(12), np.zeros((12, 12 + m)), np.zeros(1), False,
                             np.zeros(m), rbf.FilterWork(m).work, np.zeros((1, 1)))
    rbf.outputs_into(x, np.eye(12), np.zeros(12), params, np.zeros(6), np.zeros(m), np.zeros(6),
                     np.zeros(6), np.zeros((6, 6)), np.zeros((6, 6)), np.zeros(300))
