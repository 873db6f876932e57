"""
Dynamic simulation: the rigid platform driven by winch lengths, for moving recordings.

The winches impose the undeformed lengths l_a(t); the platform follows by
the rigid-body model of :mod:`cdpr_fk.dynamics` (inertia, Kelvin-Voigt
cables, gravity). The lengths come either from the static inverse model of
a path (:mod:`cdpr_fk.simulation`: what a simple controller commands) or
from a given history of stamped lengths (CSV or NPZ, :func:`load_length_history`).

Integration: classical fixed-step RK4 (default 0.1 ms), compiled, with the
length commands interpolated by a C2 cubic spline between their samples;
an estimator working at message rate (1 ms) and with its own discretization
therefore does not see its own scheme in the data. Every output sample lies
on the integration grid (no interpolation of the state).

The set-ups are not chaotic: a lightly damped oscillator about a stable
equilibrium, with tensions continuous in the state (also where a cable goes
slack), so a last-bit change of an input stays a last-bit change of the
output (checked in the tests: a relative change of 1e-15 of the lengths
moves a 5 s recording by less than 1e-12).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path

from numba import njit
import numpy as np

from .dynamics import RigidBodyModel, STATE_SIZE
from .rigid_body_kernel import rigid_body_into, RIGID_BODY_WORK, state_derivative_into
from .rigid_body_kernel import STATE_WORK
from .sensors import imu_mount_parameters, imu_reading_into, IMU_WORK

#: Default integration step, s.
DEFAULT_STEP = 1e-4


class LengthHistoryError(ValueError):
    """A length history file that cannot be used; the message names the file and the problem."""


@dataclass
class LengthInput:
    """
    Undeformed lengths l_a(t) as a natural cubic spline (C2) through command samples.

    Attributes
    ----------
    breaks : array, shape (n,)
        Sample times, s (strictly increasing).
    coefficients : array, shape (4, n - 1, m)
        Per interval, l_a = sum_k c[k] (t - t_i)^(3 - k) (scipy's PPoly order).

    Before the first and after the last sample the end values are held. The
    spline is solved by a compiled tridiagonal sweep (no LAPACK), so that it
    gives the same bits on every CPU.

    """

    breaks: np.ndarray
    coefficients: np.ndarray

    @classmethod
    def from_samples(cls, times, lengths) -> 'LengthInput':
        """Spline through ``lengths`` (n, m) at ``times`` (n,), n >= 3."""
        times = np.ascontiguousarray(times, dtype=float)
        lengths = np.ascontiguousarray(lengths, dtype=float)
        if times.ndim != 1 or len(times) < 3 or lengths.shape[0] != len(times):
            raise ValueError('a length input needs >= 3 samples: times (n,), lengths (n, m)')
        if not np.all(np.diff(times) > 0):
            raise ValueError('length input times must be strictly increasing')
        coefficients = np.empty((4, len(times) - 1, lengths.shape[1]))
        _natural_spline(times, lengths, coefficients, np.empty(len(times)),
                        np.empty((len(times), lengths.shape[1])))
        return cls(times, coefficients)

    def __call__(self, t) -> np.ndarray:
        """l_a at time(s) ``t``: (m,) for a scalar, (N, m) for an array."""
        t = np.asarray(t, dtype=float)
        out = np.empty(t.shape + (self.coefficients.shape[2],))
        flat = out.reshape(-1, out.shape[-1])
        for k, tk in enumerate(t.reshape(-1)):
            _spline_into(self.breaks, self.coefficients, tk, 0, flat[k])
        return out


@njit(cache=True)
def _natural_spline(x, y, c, diag, rhs):
    """
    Coefficients ``c`` (4, n-1, m) of the natural cubic spline through (x, y (n, m)).

    Second derivatives s_i from the tridiagonal system h_{i-1} s_{i-1} +
    2 (h_{i-1} + h_i) s_i + h_i s_{i+1} = 6 (slope_i - slope_{i-1}),
    s_0 = s_{n-1} = 0 (Thomas algorithm; ``diag`` (n,), ``rhs`` (n, m) work).
    """
    n, m = y.shape
    for j in range(m):
        rhs[0, j] = 0.0
        rhs[n - 1, j] = 0.0
    diag[0] = 1.0
    for i in range(1, n - 1):
        h0, h1 = x[i] - x[i - 1], x[i + 1] - x[i]
        diag[i] = 2.0 * (h0 + h1)
        for j in range(m):
            rhs[i, j] = 6.0 * ((y[i + 1, j] - y[i, j]) / h1 - (y[i, j] - y[i - 1, j]) / h0)
        if i > 1:                                   # eliminate the sub-diagonal h0
            factor = h0 / diag[i - 1]
            diag[i] -= factor * h0
            for j in range(m):
                rhs[i, j] -= factor * rhs[i - 1, j]
    for i in range(n - 2, 0, -1):                   # back substitution: s_i into rhs
        h1 = x[i + 1] - x[i]
        for j in range(m):
            upper = h1 * rhs[i + 1, j] if i + 1 < n - 1 else 0.0
            rhs[i, j] = (rhs[i, j] - upper) / diag[i]
    for i in range(n - 1):
        h = x[i + 1] - x[i]
        for j in range(m):
            s0, s1 = rhs[i, j], rhs[i + 1, j]
            c[0, i, j] = (s1 - s0) / (6.0 * h)
            c[1, i, j] = 0.5 * s0
            c[2, i, j] = (y[i + 1, j] - y[i, j]) / h - h * (2.0 * s0 + s1) / 6.0
            c[3, i, j] = y[i, j]


@njit(cache=True)
def _spline_into(breaks, coeffs, t, hint, out):
    """Evaluate the length spline at ``t`` into ``out`` (m,); returns the interval index used."""
    n = breaks.shape[0]
    if t <= breaks[0]:
        j, dx = 0, 0.0
    elif t >= breaks[n - 1]:
        j, dx = n - 2, breaks[n - 1] - breaks[n - 2]
    else:
        j = min(max(hint, 0), n - 2)
        while j > 0 and t < breaks[j]:
            j -= 1
        while j < n - 2 and t >= breaks[j + 1]:
            j += 1
        dx = t - breaks[j]
    for i in range(out.shape[0]):
        out[i] = ((coeffs[0, j, i] * dx + coeffs[1, j, i]) * dx + coeffs[2, j, i]) * dx \
            + coeffs[3, j, i]
    return j


@njit(cache=True)
def _rk4_run(state, t0, h, n_out, stride, breaks, coeffs, params, body, damping, out, work):
    """
    Integrate from ``state`` (12,) at t0 with n_out * stride - stride RK4 steps of h.

    Writes the state every ``stride`` steps into ``out`` (n_out, 12), row 0 =
    the initial state. Returns the 1-based index of a cable whose pulley
    geometry went degenerate (first seen), 0 if none.
    """
    m = damping.shape[0]
    x, k1, k2, k3 = work[0:12], work[12:24], work[24:36], work[36:48]
    k4, y, la, ten = work[48:60], work[60:72], work[72:72 + m], work[72 + m:72 + 2 * m]
    kw = work[72 + 2 * m:]
    dummy = np.empty((1, 1))
    no = m < 0      # a run-time False: a literal would compile the kernels once more
    x[:] = state
    out[0] = x
    hint = 0
    bad = 0
    for j in range(1, n_out):
        for s in range(stride):
            step = (j - 1) * stride + s
            t = t0 + step * h
            hint = _spline_into(breaks, coeffs, t, hint, la)
            status = state_derivative_into(x, la, params, body, damping, no, k1, ten, kw,
                                           dummy, dummy)
            for i in range(12):
                y[i] = x[i] + 0.5 * h * k1[i]
            hint = _spline_into(breaks, coeffs, t + 0.5 * h, hint, la)
            state_derivative_into(y, la, params, body, damping, no, k2, ten, kw, dummy, dummy)
            for i in range(12):
                y[i] = x[i] + 0.5 * h * k2[i]
            state_derivative_into(y, la, params, body, damping, no, k3, ten, kw, dummy, dummy)
            for i in range(12):
                y[i] = x[i] + h * k3[i]
            hint = _spline_into(breaks, coeffs, t + h, hint, la)
            state_derivative_into(y, la, params, body, damping, no, k4, ten, kw, dummy, dummy)
            for i in range(12):
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if status != 0 and bad == 0:
                bad = status
        out[j] = x
    return bad


@njit(cache=True)
def _sample_outputs(times, states, breaks, coeffs, params, body, damping, mount, gravity,
                    lengths, accelerations, tensions, imu, work):
    """Per output sample: l_a, accelerations, tensions and (if ``mount`` has 12 values) the IMU."""
    dummy = np.empty((1, 1))
    strided = np.empty((1, 2))[:, :1]       # the d_acc layout rigid_body_into is compiled for
    no = times.shape[0] < 0     # a run-time False (see _rk4_run)
    rb_work = work[0:RIGID_BODY_WORK]
    imu_work = work[RIGID_BODY_WORK:RIGID_BODY_WORK + IMU_WORK]
    hint = 0
    for k in range(times.shape[0]):
        hint = _spline_into(breaks, coeffs, times[k], hint, lengths[k])
        rigid_body_into(states[k, 0:6], states[k, 6:12], lengths[k], params, body, damping,
                        no, accelerations[k], tensions[k], rb_work, strided, dummy)
        if mount.shape[0] == 12:
            imu_reading_into(states[k, 0:6], states[k, 6:12], accelerations[k], mount, gravity,
                             no, imu[k], dummy, imu_work)


@dataclass
class DynamicTrajectory:
    """
    A simulated motion, sampled at the output rate.

    Attributes
    ----------
    times : array, shape (N,)
        s from the start of the simulation.
    states : array, shape (N, 12)
        [pose (6); twist [v_P; omega] (6), base frame].
    lengths : array, shape (N, m)
        Undeformed lengths l_a (what the encoders measure), m.
    accelerations : array, shape (N, 6)
        [a_P; alpha], base frame.
    tensions : array, shape (N, m)
        Kelvin-Voigt tensions, N (0 where slack).
    imu : array, shape (N, 6), or None
        Noise-free IMU reading [specific force; angular rate], IMU frame
        (None without an ``imu`` mount in the robot file).
    degenerate_cable : int
        First cable whose pulley geometry went degenerate, -1 if none.

    """

    times: np.ndarray
    states: np.ndarray
    lengths: np.ndarray
    accelerations: np.ndarray
    tensions: np.ndarray
    imu: np.ndarray | None
    degenerate_cable: int

    @property
    def poses(self) -> np.ndarray:
        return self.states[:, :6]

    @property
    def twists(self) -> np.ndarray:
        return self.states[:, 6:]

    def slack_samples(self) -> np.ndarray:
        """Return a boolean (N,) mask: some cable has zero tension at that sample."""
        return np.any(self.tensions <= 0.0, axis=1)


def simulate(model: RigidBodyModel, lengths: LengthInput, initial_state, duration: float,
             rate: float = 1000.0, step: float = DEFAULT_STEP, t0: float = 0.0,
             imu: bool = True) -> DynamicTrajectory:
    """
    Integrate the platform from ``initial_state`` (12,) at ``t0`` for ``duration`` seconds.

    ``rate`` (Hz) is the output rate; ``step`` (s) the RK4 step, rounded so
    that a whole number of steps falls between outputs. Returns the samples
    at t0 + k / rate, k = 0 .. round(duration * rate).
    """
    if not (rate > 0 and step > 0 and duration > 0):
        raise ValueError(f'rate, step and duration must be positive, got {rate}, {step}, '
                         f'{duration}')
    stride = max(1, int(round(1.0 / (rate * step))))
    h = 1.0 / (rate * stride)
    n_out = int(round(duration * rate)) + 1
    m = model.num_cables
    states = np.empty((n_out, STATE_SIZE))
    work = np.zeros(72 + 2 * m + STATE_WORK)
    x0 = np.ascontiguousarray(initial_state, dtype=float)
    if x0.shape != (STATE_SIZE,) or not np.all(np.isfinite(x0)):
        raise ValueError(f'initial state must be 12 finite values, got {x0}')
    bad = _rk4_run(x0, float(t0), h, n_out, stride, lengths.breaks, lengths.coefficients,
                   model.params, model.body, model.damping, states, work)
    if not np.all(np.isfinite(states)):
        raise FloatingPointError('the simulation diverged (non-finite state)')
    times = t0 + np.arange(n_out) / rate
    mount = (imu_mount_parameters(model.robot.imu) if imu and model.robot.imu is not None
             else np.empty(0))
    la = np.empty((n_out, m))
    acc = np.empty((n_out, 6))
    ten = np.empty((n_out, m))
    reading = np.empty((n_out, 6))
    _sample_outputs(times, states, lengths.breaks, lengths.coefficients, model.params,
                    model.body, model.damping, mount, float(model.robot.gravity), la, acc, ten,
                    reading, np.empty(RIGID_BODY_WORK + IMU_WORK))
    return DynamicTrajectory(times, states, la, acc, ten, reading if mount.size else None,
                             bad - 1)


#: Resolution of the commanded undeformed lengths, m (a winch servo's integer micrometres). The
#: static inverse model's last bits differ between CPUs (LAPACK); rounded commands do not, so
#: the recordings regenerate to the same values everywhere (see the module docstring).
COMMAND_RESOLUTION = 1e-6
#: Grid of the initial rest pose (m, rad), for the same reason; 1e-10 is far below any effect.
INITIAL_POSE_RESOLUTION = 1e-10


@dataclass
class Move:
    """A minimum-jerk translation of P by ``displacement`` (3,) m, base frame."""

    displacement: tuple
    duration: float          # s
    start: float             # s


@dataclass
class Circle:
    """
    A horizontal circle of P: (r sin wt, r (1 - cos wt)) from where it is.

    Radius ``radius`` (m) at ``frequency`` (Hz); its amplitude ramps up
    (smoothstep) over ``ramp`` s from ``start`` and, if ``duration`` > 0,
    back down over the last ``ramp`` s of it.
    """

    radius: float
    frequency: float
    start: float
    ramp: float = 0.5
    duration: float = 0.0


def minimum_jerk(u):
    """Return 10 u^3 - 15 u^4 + 6 u^5 for u clipped to [0, 1] (rest to rest)."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def path_waypoints(times, start_pose, moves=(), circles=()) -> np.ndarray:
    """
    Return the commanded poses (N, 6) at ``times`` (N,): ``start_pose`` plus moves and circles.

    Only x, y, z (and the start's yaw) are prescribed; the static inverse
    model solves roll and pitch. Trigonometry by :mod:`math`, element by
    element, so that the commands do not depend on numpy's SIMD variants.
    """
    times = np.asarray(times, dtype=float)
    poses = np.tile(np.asarray(start_pose, dtype=float), (len(times), 1))
    for move in moves:
        s = minimum_jerk((times - move.start) / move.duration)
        poses[:, :3] += s[:, None] * np.asarray(move.displacement, dtype=float)[None, :]
    for circle in circles:
        local = np.maximum(times - circle.start, 0.0)
        amplitude = _smoothstep(local / circle.ramp)
        if circle.duration > 0:
            amplitude = amplitude * _smoothstep((circle.duration - local) / circle.ramp)
            amplitude[local >= circle.duration] = 0.0
        phase = [2.0 * math.pi * circle.frequency * t for t in local]
        poses[:, 0] += circle.radius * amplitude * np.array([math.sin(p) for p in phase])
        poses[:, 1] += circle.radius * amplitude * (1.0 - np.array([math.cos(p) for p in phase]))
    return poses


def static_commands(model: RigidBodyModel, waypoints, resolution: float = COMMAND_RESOLUTION):
    """
    Return the undeformed lengths (N, m) a static controller commands for poses (N, 6).

    The static inverse model of :func:`cdpr_fk.simulation.simulate_path`
    (gravity; for 4 cables x, y, z and yaw prescribed, roll and pitch
    solved), rounded to ``resolution`` m (0: not rounded), and that path
    (the static poses).
    """
    from .simulation import simulate_path
    path = simulate_path(model.kinetostatics, waypoints, protocol='gravity',
                         check_stability=False)
    bad = np.flatnonzero(~path.in_limits)
    if bad.size:
        raise ValueError(f'{bad.size} commanded poses need tensions out of limits, first at '
                         f'sample {bad[0]}')
    lengths = path.undeformed_lengths
    if resolution > 0:
        lengths = np.round(lengths / resolution) * resolution
    return lengths, path


def rounding_margin(values, resolution: float = COMMAND_RESOLUTION) -> float:
    """
    Return how close (m) any of ``values`` came to a rounding boundary of ``resolution``.

    A last-bit difference (~1e-15 m) of the unrounded static inverse on
    another CPU changes a rounded command only where this is below it.
    """
    scaled = np.asarray(values, dtype=float) / resolution
    return float(np.min(0.5 - np.abs(scaled - np.round(scaled))) * resolution)


def rest_state(model: RigidBodyModel, lengths, guess=None,
               resolution: float = INITIAL_POSE_RESOLUTION) -> np.ndarray:
    """
    Return the platform at rest at the static equilibrium of ``lengths`` (m,): state (12,).

    Newton on the static model from ``guess`` (a pose (6,)), or the static
    FK's cold start (:func:`cdpr_fk.solvers.cold_start`) without one; the
    pose rounded to ``resolution`` (m, rad; 0: not rounded); zero twist.
    """
    from .solvers import cold_start, initial_tensions, newton_solve
    la = np.asarray(lengths, dtype=float)
    km = model.kinetostatics
    if guess is None:
        result = cold_start(km, la)
        if not result.acceptable:
            raise ValueError(f'no static equilibrium for the initial lengths: {result.message}')
        guess = result.pose
    y, res, _ = newton_solve(km, la, None, guess, initial_tensions(km, guess))
    if not (res @ res < 1e-20 and np.all(y[6:] > 0)):
        raise ValueError('no taut static equilibrium near the start pose for the initial lengths')
    pose = y[:6]
    if resolution > 0:
        pose = np.round(pose / resolution) * resolution
    return np.concatenate([pose, np.zeros(6)])


def load_length_history(path, cable_names) -> tuple[np.ndarray, np.ndarray]:
    """
    Read stamped undeformed lengths: (times (N,) s, lengths (N, m) m, cable order).

    CSV: a header row ``time`` (s) and one column per cable name (any
    order; m). NPZ: arrays ``time`` (N,) and ``lengths`` (N, m) in the robot
    file's cable order. Times strictly increasing, lengths finite and > 0.
    """
    path = Path(path)
    m = len(cable_names)
    try:
        if path.suffix == '.npz':
            with np.load(path) as data:
                missing = {'time', 'lengths'} - set(data.files)
                if missing:
                    raise LengthHistoryError(f'{path}: missing array(s) {sorted(missing)}')
                times, lengths = np.asarray(data['time'], float), np.asarray(data['lengths'],
                                                                             float)
        else:
            with open(path) as f:
                header = [h.strip() for h in f.readline().split(',')]
            rows = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)
            if 'time' not in header:
                raise LengthHistoryError(f'{path}: no "time" column in the header')
            absent = [n for n in cable_names if n not in header]
            if absent:
                raise LengthHistoryError(f'{path}: no column for cable(s) {", ".join(absent)}')
            times = rows[:, header.index('time')]
            lengths = np.stack([rows[:, header.index(n)] for n in cable_names], axis=1)
    except (OSError, ValueError) as exc:
        if isinstance(exc, LengthHistoryError):
            raise
        raise LengthHistoryError(f'{path}: cannot read a length history ({exc})') from None
    if lengths.ndim != 2 or lengths.shape[1] != m or times.shape != (lengths.shape[0],):
        raise LengthHistoryError(f'{path}: expected time (N,) and lengths (N, {m}), got '
                                 f'{times.shape} and {lengths.shape}')
    if len(times) < 4:
        raise LengthHistoryError(f'{path}: needs at least 4 samples, got {len(times)}')
    if not (np.all(np.isfinite(times)) and np.all(np.diff(times) > 0)):
        raise LengthHistoryError(f'{path}: time must be finite and strictly increasing')
    if not (np.all(np.isfinite(lengths)) and np.all(lengths > 0)):
        k = int(np.argwhere(~(np.isfinite(lengths) & (lengths > 0)))[0, 1])
        raise LengthHistoryError(f'{path}: cable {cable_names[k]}: lengths must be finite '
                                 'and > 0 m')
    return times, lengths


def warm_up(robot=None) -> None:
    """Compile (or load from numba's cache) the simulator's kernels (a 2 ms run)."""
    from .dynamics import warm_up_state
    model, pose, lengths = warm_up_state(robot)
    simulate(model, LengthInput.from_samples([0.0, 0.01, 0.02], np.tile(lengths, (3, 1))),
             np.concatenate([pose, np.zeros(6)]), 0.002)
