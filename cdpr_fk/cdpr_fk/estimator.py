"""
The estimator interface of fk_node: what turns sensor samples into a pose.

fk_node's processor (:mod:`cdpr_fk.nodes.fk_processor`) converts and
validates messages, then hands arrays to one :class:`Estimator`; it reads
the results from the estimator's output buffers and fills the messages. An
estimator knows no ROS message. Two kinds plug in here:

* ``static`` (:class:`cdpr_fk.static_estimator.StaticEstimator`): each
  encoder sample is a static equilibrium, solved warm-started.
* ``rigid_body`` (issue 15): pose and twist over time from the encoder
  stream, IMU and load cells.

Frames and shapes (INTERFACE.md): a pose is ``[x, y, z, phi, theta, psi]``
(6,) of P in the base frame, m and rad, ``R = Rz(psi) Ry(theta) Rx(phi)``;
a wrench ``[f; tau]`` (6,) on the platform at P, base frame, N and N m;
lengths and tensions are (m,) in the robot file's cable order, m and N;
stamps are integer ns (the message header stamps).

Registering a new estimator: add ``name: 'module:Class'`` to
:data:`ESTIMATORS` (a class whose constructor is ``Class(robot, config,
log)``) and say in :func:`resolve_dynamics_model` when ``auto`` picks it.
"""
from __future__ import annotations

from collections import Counter
import importlib
from typing import Callable, Protocol, runtime_checkable, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:      # the real imports would pull the node package into the core
    from cdpr_msgs_py.sensor_inputs import ImuSample

#: Status of :meth:`Estimator.add_lengths` when a pose is ready to publish.
STATUS_OK = 'ok'
#: A solution that is not a stable equilibrium, or flipped: never published (solver_base).
STATUS_UNSTABLE = 'unstable'
#: No taut equilibrium was found by a cold start.
FAIL_NO_EQUILIBRIUM = 'no_equilibrium'
#: An exception inside a solver (the node keeps running).
FAIL_SOLVER_ERROR = 'solver_error'

#: Log callback of an estimator: ``log(level, key, text)``, level 'info', 'warn' or 'error';
#: ``key`` groups messages for throttling.
LogFn = Callable[[str, str, str], None]


@runtime_checkable
class Estimator(Protocol):
    """
    What fk_node's processor calls (one estimator per configured node).

    Output buffers (read after :meth:`add_lengths` returned ``'ok'``; they
    keep the last published estimate until the next ``'ok'``, so markers and
    TF read them at their own rate):

    ``pose`` (6,) base frame; ``tensions`` (m,) N; ``elongated`` (m,) m, the
    stretched cable lengths; ``pose_covariance`` (6, 6) (x, y, z, rotation
    about the fixed X, Y, Z axes; m^2, rad^2) or None when it was not asked
    for (``want_covariance``) or could not be computed; ``twist`` (6,)
    ``[v; omega]`` of P in the *platform* frame (m/s, rad/s, as
    nav_msgs/Odometry's child frame) or None for a static estimator;
    ``twist_covariance`` (6, 6) or None.

    ``model``: the cdpr_fk.kinetostatics.KinetostaticModel (markers use its
    geometry). ``name``: the ``dynamics.model`` that runs ('static', ...).
    ``provides_twist``: True if ``twist`` is filled (fk_node then publishes
    ``platform_odometry``). ``want_covariance``: set by the processor before
    each add_lengths (True while somebody subscribes to the covariance).
    ``failed``: Counter of the statuses of samples that published nothing;
    ``last_error``: a sentence on the last failure.
    """

    name: str
    model: object
    provides_twist: bool
    want_covariance: bool
    failed: Counter
    last_error: str
    pose: np.ndarray
    tensions: np.ndarray
    elongated: np.ndarray
    pose_covariance: np.ndarray | None
    twist: np.ndarray | None
    twist_covariance: np.ndarray | None

    def add_lengths(self, stamp_ns: int, lengths: np.ndarray, wrench: np.ndarray | None,
                    imu: 'ImuSample | None' = None, tensions=None) -> str:
        """
        Estimate at one encoder sample; return :data:`STATUS_OK` or why nothing is published.

        ``lengths`` (m,) undeformed lengths (validated: finite, > 0; a new
        array per call, which the estimator may keep); ``wrench`` (6,) or
        None (the robot's weight under gravity at the pose). ``imu`` and
        ``tensions`` are the latest validated samples of those inputs no
        older than ``fusion.max_age`` relative to ``stamp_ns``, or None
        (stale or never received): the ones a fusing estimator may use.
        """

    def add_imu(self, stamp_ns: int, sample: 'ImuSample') -> None:
        """Take one validated IMU sample (every one, in arrival order; copy what you keep)."""

    def add_tensions(self, stamp_ns: int, tensions: np.ndarray, variances: np.ndarray) -> None:
        """Take one load-cell sample: cable tensions (m,) N and their variances (m,) N^2."""

    def request_cold_start(self) -> None:
        """Forget the warm start: the next add_lengths starts from a cold start."""

    def request_initial_pose(self, pose: np.ndarray) -> None:
        """Solve the next add_lengths from ``pose`` (6,) (validated finite, base frame)."""

    def configure(self, config) -> None:
        """Apply the live parameters of an FkConfig (ConfigError naming the parameter)."""

    def warm_up(self) -> float:
        """Compile or load every kernel of the per-message path now; seconds taken."""

    def diagnostics(self) -> list[tuple[str, str]]:
        """
        Return key/value pairs of the ``cdpr_fk: solver`` status (off the message path).

        Must hold ``dynamics model`` (the model that runs), ``last status``
        (a status word, or 'no message yet') and ``stable`` ('true', 'false'
        or 'unknown'): the status level is made from them.
        """


#: ``dynamics.model`` name -> ``'module:Class'`` of the estimator that runs it.
ESTIMATORS: dict[str, str] = {
    'static': 'cdpr_fk.static_estimator:StaticEstimator',
    'rigid_body': 'cdpr_fk.rigid_body_estimator:RigidBodyEstimator',
}


class ConfigError(ValueError):
    """A parameter value fk_node cannot run with; the message names the parameter."""


class EstimatorUnavailable(ConfigError):
    """A ``dynamics.model`` that this build cannot run (the message says why)."""


def resolve_dynamics_model(requested: str, robot) -> tuple[str, str]:
    """
    Return ``(model that runs, why)`` for ``dynamics.model`` = ``requested``.

    ``auto``: ``rigid_body`` when it is registered and the robot file has
    ``platform.inertia``, else ``static``. ``rigid_body`` when it is not
    registered: :class:`EstimatorUnavailable`.
    """
    if requested == 'auto':
        if 'rigid_body' not in ESTIMATORS:
            return 'static', 'auto: the rigid_body estimator is not available yet'
        if not robot.has_inertia:
            return 'static', 'auto: the robot file has no platform.inertia'
        return 'rigid_body', 'auto: the robot file has platform.inertia'
    if requested not in ESTIMATORS:
        raise EstimatorUnavailable(
            f'parameter dynamics.model: {requested!r} is not available in this build '
            f"(available: {', '.join(sorted(ESTIMATORS))}, auto)")
    return requested, 'requested'


def make_estimator(name: str, robot, config, log: LogFn | None = None) -> Estimator:
    """Build the estimator registered as ``name`` for ``robot`` and an FkConfig."""
    module, _, cls = ESTIMATORS[name].partition(':')
    factory = getattr(importlib.import_module(module), cls)
    return factory(robot, config, log)
