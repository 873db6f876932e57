"""
Rigid-body dynamics of the moving platform on elastic, damped cables (issue 15).

The dynamic counterpart of :mod:`cdpr_fk.kinetostatics`, built on it: the
cable geometry (straight and over swivel pulleys) is the kinetostatic
model's (:func:`cdpr_fk.kinetostatics.cable_state_into`), the rotation is
:mod:`cdpr_fk.rotation`'s. The compiled kernels are in
:mod:`cdpr_fk.rigid_body_kernel`; :class:`RigidBodyModel` wraps them with
preallocated buffers.

State and frames
----------------
* pose ``s = [x, y, z, phi, theta, psi]`` (m, rad), ``R = Rz(psi) Ry(theta)
  Rx(phi)`` maps platform-frame vectors to the base frame (INTERFACE.md);
* twist ``[v_P; omega]`` (m/s, rad/s): the velocity of the reference point
  P and the angular velocity, **both in the base frame** (not the Euler
  rates: ``[phi', theta', psi'] = E^-1 omega``). The base frame makes the
  Newton-Euler equations and the cable rates plain sums; fk_node rotates the
  twist into the platform frame for nav_msgs/Odometry (``R^T v_P, R^T
  omega``);
* the state of the integrators and estimators is ``x = [s; twist]`` (12,);
* accelerations ``[a_P; alpha]`` (m/s^2, rad/s^2), base frame: the second
  derivative of P's position and the derivative of omega.

Model
-----
Cable i (Kelvin-Voigt, INTERFACE.md): ``t_i = max(0, (EA_i (L_i - l_a,i) +
D_i dL_i/dt) / l_a,i)``, ``L_i`` the model's length (pulley arc included),
``dL_i/dt = u_i . v_B,i`` with ``v_B,i = v_P + omega x R b_i`` (straight and
pulley cables alike, since dL_i/dB_i = u_i). At D = 0 and rest this is the
static model's elastic law, so the static equilibrium is a dynamic one.
The cable pulls the platform at B_i with ``-t_i u_i`` (toward its exit).

Newton-Euler about P, with the centre of mass at ``c = R c_body`` (base
frame) and ``I_c = R I R^T`` the inertia about it::

    M(s) [a_P; alpha] = w_cables + w_gravity - h(s, twist)
    M = [[m I3, -m [c]x], [m [c]x, I_c - m [c]x [c]x]]
    w_cables = -sum_i t_i [u_i; R b_i x u_i],  w_gravity = [m g_vec; c x m g_vec]
    h = [m w x (w x c); w x I_c w + m c x (w x (w x c))]

with ``g_vec = [0, 0, -g]``. ``M`` is solved in closed form (Newton-Euler
about the centre of mass: ``alpha = I_c^-1 (tau - c x F)``, ``a_P = F / m +
c x alpha``), with ``I^-1`` computed once. Assumed: a rigid platform,
massless cables without sag or transverse vibration, winches that impose
l_a exactly, no friction in the pulleys (their inertia is neglected).

Energy (:meth:`RigidBodyModel.energy`): ``1/2 m |v_P + w x c|^2 + 1/2 w^T
I_c w`` + gravity ``m g z_c`` + elastic ``sum EA (L - l_a)^2 / (2 l_a)``
over the cables with L > l_a. With D = 0 and fixed l_a it is conserved; with
D > 0 it decreases by the power :meth:`RigidBodyModel.dissipated_power`
(``sum D (dL/dt)^2 / l_a`` over taut cables).

Derivatives
-----------
``rigid_body_into`` and ``state_derivative_into`` give, analytically, the
derivatives with respect to the columns ``[pose (6, the Euler angles as
such), twist (6), l_a (m)]``. A slack cable (t = 0) contributes none.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinetostatics import KinetostaticModel
from .rigid_body_kernel import (BODY_SIZE, mass_matrix_into, rigid_body_into,
                                state_derivative_into, STATE_WORK)
from .robot import Robot
from .rotation import rotation_matrix

STATE_SIZE = 12


class NoInertia(ValueError):
    """The robot file gives no ``platform.inertia``: only the static model can run."""


def body_parameters(robot: Robot) -> np.ndarray:
    """
    Return the ``body`` array of the kernels, shape (:data:`BODY_SIZE`,).

    [mass (kg), g (m/s^2), centre of mass (3, platform frame, m), inertia
    about it (9, platform axes, row-major, kg m^2), its inverse (9)].
    Raises :class:`NoInertia` (naming the file and ``platform.inertia``)
    when the robot file has none.
    """
    if robot.inertia is None:
        raise NoInertia(f'{robot.source}: platform.inertia is needed by the rigid-body model '
                        '(kg m^2 about the centre of mass, platform axes)')
    inertia = np.asarray(robot.inertia, dtype=float)
    body = np.zeros(BODY_SIZE)
    body[0] = robot.mass
    body[1] = robot.gravity
    body[2:5] = robot.center_of_mass
    body[5:14] = inertia.reshape(9)
    body[14:23] = np.linalg.inv(inertia).reshape(9)
    body.setflags(write=False)
    return body


@dataclass
class RigidBodyResult:
    """
    Outputs of :meth:`RigidBodyModel.accelerations` (views of the model's buffers: copy to keep).

    Attributes
    ----------
    accelerations : array, shape (6,)
        [a_P; alpha], base frame, m/s^2 and rad/s^2.
    tensions : array, shape (m,)
        Kelvin-Voigt tensions, N (0 for a slack cable).
    d_accelerations : array, shape (6, 12 + m), or None
        d accelerations / d[pose, twist, l_a].
    d_tensions : array, shape (m, 12 + m), or None
        d tensions / d[pose, twist, l_a].
    degenerate_cable : int
        Index of the first cable with a degenerate pulley geometry, -1 if none.

    """

    accelerations: np.ndarray
    tensions: np.ndarray
    d_accelerations: np.ndarray | None
    d_tensions: np.ndarray | None
    degenerate_cable: int


class RigidBodyModel:
    """
    The rigid-body model of one robot: accelerations, state derivative, mass matrix, energy.

    Every array argument is in SI units and the frames of the module
    docstring; the methods allocate nothing per call except where they
    return a new array (``mass_matrix``, ``energy``...). For a per-message
    loop, call the kernels directly with :attr:`params`, :attr:`body`,
    :attr:`damping` and a work array of :data:`STATE_WORK` floats::

        status = state_derivative_into(x, l_a, model.params, model.body, model.damping,
                                       True, xdot, tensions, work, A, d_tensions)

    Parameters
    ----------
    robot : Robot
        Needs ``platform.inertia`` (:class:`NoInertia` otherwise).
    kinetostatics : KinetostaticModel, optional
        The robot's kinetostatic model (made if not given).

    """

    def __init__(self, robot: Robot, kinetostatics: KinetostaticModel | None = None):
        self.robot = robot
        self.body = body_parameters(robot)
        self.kinetostatics = kinetostatics or KinetostaticModel(robot)
        #: (m+1, 15) cable geometry, EA, centre of mass, gravity force (the kinetostatic model's).
        self.params = self.kinetostatics.params
        #: (m,) Kelvin-Voigt damping D_i, N s.
        self.damping = np.ascontiguousarray(robot.damping, dtype=float)
        self.num_cables = m = robot.num_cables
        self.mass = float(robot.mass)
        self.work = np.zeros(STATE_WORK)
        self._acc = np.empty(6)
        self._xdot = np.empty(STATE_SIZE)
        self._tensions = np.empty(m)
        # d_acc as a strided view: rigid_body_into then always sees the layout it gets from
        # state_derivative_into (a row block of A), and numba compiles it once, not twice
        self._d_acc = np.empty((6, STATE_SIZE + m + 1))[:, :STATE_SIZE + m]
        self._d_ten = np.empty((m, STATE_SIZE + m))
        self._jac = np.empty((STATE_SIZE, STATE_SIZE + m))
        self._dummy = np.empty((1, 1))
        self._dummy_strided = np.empty((1, 2))[:, :1]

    def accelerations(self, pose, twist, lengths, derivatives: bool = False) -> RigidBodyResult:
        """Accelerations and tensions at a state for undeformed lengths l_a (m,)."""
        d_acc, d_ten = ((self._d_acc, self._d_ten) if derivatives
                        else (self._dummy_strided, self._dummy))
        status = rigid_body_into(_vector(pose, 6), _vector(twist, 6),
                                 _vector(lengths, self.num_cables), self.params, self.body,
                                 self.damping, derivatives, self._acc, self._tensions,
                                 self.work, d_acc, d_ten)
        return RigidBodyResult(self._acc, self._tensions, self._d_acc if derivatives else None,
                               self._d_ten if derivatives else None, status - 1)

    def state_derivative(self, state, lengths, jacobian: bool = False):
        """
        Return xdot (12,) and, if ``jacobian``, (A (12, 12 + m), d tensions (m, 12 + m)).

        ``state`` = [pose; twist] (12,); A = d xdot / d[state, l_a]. Views
        of the model's buffers.
        """
        A, d_ten = (self._jac, self._d_ten) if jacobian else (self._dummy, self._dummy)
        state_derivative_into(_vector(state, STATE_SIZE), _vector(lengths, self.num_cables),
                              self.params, self.body, self.damping, jacobian, self._xdot,
                              self._tensions, self.work, A, d_ten)
        return (self._xdot, A, d_ten) if jacobian else self._xdot

    def imu_measurement(self, state, lengths, jacobian: bool = False):
        """
        Return what the robot's IMU reads at a state (6,) [specific force; rate], IMU frame.

        With ``jacobian``, also d reading / d[state, l_a] (6, 12 + m): the
        direct dependence on pose and twist plus that through the
        accelerations (:func:`cdpr_fk.sensors.imu_reading_into`, chained).
        Needs the robot file's ``imu`` mount.
        """
        from .sensors import imu_reading
        if self.robot.imu is None:
            raise ValueError(f'{self.robot.source}: no imu mount in the robot file (key imu)')
        x = _vector(state, STATE_SIZE)
        result = self.accelerations(x[:6], x[6:], lengths, derivatives=jacobian)
        out = imu_reading(x[:6], x[6:], result.accelerations, self.robot.imu,
                          self.robot.gravity, jacobian)
        if not jacobian:
            return out
        reading, J = out
        full = J[:, 12:18] @ result.d_accelerations
        full[:, :12] += J[:, :12]
        return reading, full

    def mass_matrix(self, pose) -> np.ndarray:
        """Return M(s) (6, 6) of the twist [v_P; omega] (base frame): energy tw^T M tw / 2."""
        M = np.empty((6, 6))
        mass_matrix_into(_vector(pose, 6), self.body, self.work, M)
        return M

    def kinetic_energy(self, pose, twist) -> float:
        """1/2 m |v_c|^2 + 1/2 w^T I_c w, J (v_c: velocity of the centre of mass)."""
        pose, twist = np.asarray(pose, float), np.asarray(twist, float)
        R = rotation_matrix(pose[3:6])
        omega = twist[3:6]
        v_c = twist[:3] + np.cross(omega, R @ self.robot.center_of_mass)
        I_c = R @ np.asarray(self.robot.inertia) @ R.T
        return float(0.5 * self.mass * v_c @ v_c + 0.5 * omega @ I_c @ omega)

    def energy(self, pose, twist, lengths) -> float:
        """Kinetic + gravity (m g z_c) + elastic energy of the taut cables, J."""
        return (self.kinetic_energy(pose, twist)
                + self.kinetostatics.potential_energy(pose, lengths))

    def cable_rates(self, pose, twist) -> np.ndarray:
        """dL_i/dt = u_i . (v_P + w x R b_i), m/s, shape (m,)."""
        twist = np.asarray(twist, float)
        _, rb, u, _ = self.kinetostatics.cable_geometry(pose)
        vb = twist[:3] + np.cross(twist[3:6], rb)
        return np.einsum('ij,ij->i', u, vb)

    def dissipated_power(self, pose, twist, lengths) -> float:
        """
        Power the cables take out of the platform's energy, W (>= 0).

        ``sum_i (t_i - EA_i max(L_i - l_a,i, 0) / l_a,i) dL_i/dt``: ``D_i
        (dL_i/dt)^2 / l_a,i`` for each taut cable; also what the max(0, .) of a
        cable going slack takes.
        """
        la = np.asarray(lengths, float)
        tensions = self.accelerations(pose, twist, la).tensions.copy()
        elastic = (self.kinetostatics.axial_stiffness
                   * np.maximum(self.kinetostatics.elongated_lengths(pose) - la, 0.0) / la)
        return float((tensions - elastic) @ self.cable_rates(pose, twist))


def platform_frame_twist(pose, twist) -> np.ndarray:
    """Return the twist [R^T v_P; R^T omega] (6,) in the platform frame (nav_msgs/Odometry)."""
    R = rotation_matrix(np.asarray(pose, dtype=float)[3:6])
    twist = np.asarray(twist, dtype=float)
    return np.concatenate([R.T @ twist[:3], R.T @ twist[3:6]])


def _vector(value, size: int) -> np.ndarray:
    """Return a contiguous float64 (size,) view or copy of ``value``."""
    out = np.ascontiguousarray(value, dtype=np.float64)
    if out.shape != (size,):
        raise ValueError(f'expected shape ({size},), got {out.shape}')
    return out


def warm_up_state(robot: Robot | None = None):
    """(model, pose (6,), lengths (m,)) of a taut pose under the exits, to compile kernels on."""
    from .robot import load_robot, packaged_robot_path
    if robot is None:
        robot = load_robot(packaged_robot_path('craft_like_4c_dynamic'))
    model = RigidBodyModel(robot)
    pose = np.concatenate([model.params[:-1, :2].mean(axis=0), [1.0, 0.0, 0.0, 0.0]])
    return model, pose, model.kinetostatics.elongated_lengths(pose) * 0.999


def warm_up(robot: Robot | None = None) -> None:
    """
    Compile (or load from numba's cache) the rigid-body and IMU kernels.

    :func:`cdpr_fk.solvers.warm_up` (``make kernels``, ``cdpr_fk_warmup``)
    calls it, with the simulator's (:func:`cdpr_fk.dynamic_simulation.warm_up`),
    so that every cached kernel module is fresh after an install; the
    rigid_body estimator calls it at configure (no simulator kernels).
    """
    from .sensors import imu_reading
    model, pose, lengths = warm_up_state(robot)
    robot = model.robot
    state = np.concatenate([pose, np.full(6, 0.01)])
    model.state_derivative(state, lengths, jacobian=True)
    model.state_derivative(state, lengths)
    model.accelerations(pose, state[6:], lengths, derivatives=True)
    model.mass_matrix(pose)
    if robot.imu is not None:
        for jacobian in (True, False):
            imu_reading(pose, state[6:], np.zeros(6), robot.imu, robot.gravity, jacobian)
