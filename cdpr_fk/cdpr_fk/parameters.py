"""
Identifiable robot parameters as a named vector, and the model's parameter Jacobian.

A :class:`ParameterSet` maps a subset of a robot's geometric and static
parameters to a flat vector ``theta`` (P,) and back. Names:

* ``cables.<cable>.exit_point.{x,y,z}`` (m, base frame),
* ``cables.<cable>.anchor_point.{x,y,z}`` (m, platform frame),
* ``cables.<cable>.length_offset`` (m), ``cables.<cable>.length_per_unit`` (m per unit),
* ``platform.center_of_mass.{x,y,z}`` (m, platform frame), ``platform.mass`` (kg),
* ``cable_properties.stiffness_factor`` (1): every cable's elastic modulus is the
  reference robot's times this factor.

:func:`model_terms` evaluates, for N samples at once, the m+6 equilibrium
residuals of :mod:`cdpr_fk.kinetostatics` in physical units
``e = [l_hat - xi(s, t) (m); f_e - F (N); tau_e - T (N m)]``, their Jacobian
with respect to ``[pose, tensions]`` (from the model's compiled kernel) and
with respect to ``theta`` (analytic, below). :func:`residual_parameter_jacobian`
gives the same derivative for the model's own normalized residuals
(:meth:`KinetostaticModel.residuals`), one sample.

The analytic parameter derivatives are those of the straight-cable model
(no pulley): with ``v_i = p + R b_i - a_i``, ``L_i = |v_i|``, ``u_i = v_i / L_i``,
``P_i = (I - u_i u_i^T) / L_i`` and ``s_i = 1 + t_i / (k E A_i)``:
``d e_len_i / d a_i = u_i / s_i``, ``d e_len_i / d b_i = -u_i^T R / s_i``,
``d e_f / d a_i = t_i P_i``, ``d e_f / d b_i = -t_i P_i R``,
``d e_tau / d a_i = t_i [R b_i]x P_i``,
``d e_tau / d b_i = t_i ([u_i]x R - [R b_i]x P_i R)``; offsets and gains enter
``l_hat = o + g q`` linearly; mass and centre of mass enter the gravity wrench.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

from numba import njit
import numpy as np

from .kinetostatics import KinetostaticModel
from .model_kernel import evaluate_kernel_work, MODEL_WORK_SIZE
from .robot import Robot
from .rotation import rotation_into

AXES = ('x', 'y', 'z')

#: Default prior standard deviations per parameter kind (units of the parameter;
#: ``length_per_unit`` and ``mass`` relative to the nominal value).
DEFAULT_PRIOR_STD = {
    'exit_point': 0.010,         # m
    'anchor_point': 0.005,       # m
    'length_offset': 0.010,      # m
    'length_per_unit': 0.01,     # relative (1 %)
    'center_of_mass': 0.010,     # m
    'mass': 0.02,                # relative (2 %)
    'stiffness_factor': 0.20,    # factor (20 %)
}

#: Parameter kinds identified by default (mass only when load cells are present).
DEFAULT_KINDS = ('exit_point', 'anchor_point', 'length_offset', 'length_per_unit',
                 'center_of_mass', 'stiffness_factor')
ALL_KINDS = DEFAULT_KINDS + ('mass',)


class ParameterError(ValueError):
    """An unknown parameter name or kind; the message names it."""


def parameter_names(robot: Robot, kinds: Sequence[str] = DEFAULT_KINDS) -> list[str]:
    """
    Names of every parameter of the given kinds, in the canonical order.

    Per cable (exit_point, anchor_point, length_offset, length_per_unit), then
    the platform (center_of_mass, mass), then the stiffness factor.
    """
    unknown = [k for k in kinds if k not in ALL_KINDS]
    if unknown:
        raise ParameterError(f'unknown parameter kind {unknown[0]!r} '
                             f'(known: {", ".join(ALL_KINDS)})')
    names = []
    for cable in robot.cable_names:
        for kind in ('exit_point', 'anchor_point'):
            if kind in kinds:
                names += [f'cables.{cable}.{kind}.{a}' for a in AXES]
        for kind in ('length_offset', 'length_per_unit'):
            if kind in kinds:
                names.append(f'cables.{cable}.{kind}')
    if 'center_of_mass' in kinds:
        names += [f'platform.center_of_mass.{a}' for a in AXES]
    if 'mass' in kinds:
        names.append('platform.mass')
    if 'stiffness_factor' in kinds:
        names.append('cable_properties.stiffness_factor')
    return names


def _parse(robot: Robot, name: str) -> tuple[str, int, int]:
    """Name -> (kind, cable index or -1, axis index or -1); ParameterError names it."""
    parts = name.split('.')
    if parts[0] == 'cables' and len(parts) in (3, 4):
        if parts[1] not in robot.cable_names:
            raise ParameterError(f'parameter {name!r}: no cable {parts[1]!r} '
                                 f'(cables: {", ".join(robot.cable_names)})')
        i = robot.cable_names.index(parts[1])
        if len(parts) == 4 and parts[2] in ('exit_point', 'anchor_point') and parts[3] in AXES:
            return parts[2], i, AXES.index(parts[3])
        if len(parts) == 3 and parts[2] in ('length_offset', 'length_per_unit'):
            return parts[2], i, -1
    elif name == 'platform.mass':
        return 'mass', -1, -1
    elif len(parts) == 3 and parts[:2] == ['platform', 'center_of_mass'] and parts[2] in AXES:
        return 'center_of_mass', -1, AXES.index(parts[2])
    elif name == 'cable_properties.stiffness_factor':
        return 'stiffness_factor', -1, -1
    raise ParameterError(f'unknown parameter name {name!r}')


class ParameterSet:
    """
    A named parameter vector of a robot, relative to a reference (nominal) robot.

    Parameters
    ----------
    reference : Robot
        The nominal robot; the stiffness factor is relative to its moduli, and
        every parameter not in ``names`` keeps its value.
    names : sequence of str
        The parameters (see the module docstring); default :func:`parameter_names`.

    """

    def __init__(self, reference: Robot, names: Sequence[str] | None = None):
        self.reference = reference
        self.names = list(parameter_names(reference) if names is None else names)
        if len(set(self.names)) != len(self.names):
            dup = next(n for n in self.names if self.names.count(n) > 1)
            raise ParameterError(f'parameter {dup!r} given twice')
        self.parsed = [_parse(reference, n) for n in self.names]
        self.kinds = [p[0] for p in self.parsed]

    def __len__(self) -> int:
        return len(self.names)

    def vector(self, robot: Robot) -> np.ndarray:
        """Robot -> theta (P,), in the units of each name."""
        out = np.empty(len(self.names))
        for j, (kind, i, ax) in enumerate(self.parsed):
            if kind == 'exit_point':
                out[j] = robot.exit_points[i, ax]
            elif kind == 'anchor_point':
                out[j] = robot.anchor_points[i, ax]
            elif kind == 'length_offset':
                out[j] = robot.length_offset[i]
            elif kind == 'length_per_unit':
                out[j] = robot.length_per_unit[i]
            elif kind == 'center_of_mass':
                out[j] = robot.center_of_mass[ax]
            elif kind == 'mass':
                out[j] = robot.mass
            else:
                out[j] = float(np.mean(robot.elastic_modulus / self.reference.elastic_modulus))
        return out

    def robot(self, theta: np.ndarray, base: Robot | None = None) -> Robot:
        """Return a new Robot: ``base`` (or the reference) with theta (P,), arrays read-only."""
        base = base or self.reference
        exits = np.array(base.exit_points, dtype=float)
        anchors = np.array(base.anchor_points, dtype=float)
        offset = np.array(base.length_offset, dtype=float)
        gain = np.array(base.length_per_unit, dtype=float)
        com = np.array(base.center_of_mass, dtype=float)
        modulus = np.array(base.elastic_modulus, dtype=float)
        mass = base.mass
        for value, (kind, i, ax) in zip(np.asarray(theta, dtype=float), self.parsed):
            if kind == 'exit_point':
                exits[i, ax] = value
            elif kind == 'anchor_point':
                anchors[i, ax] = value
            elif kind == 'length_offset':
                offset[i] = value
            elif kind == 'length_per_unit':
                gain[i] = value
            elif kind == 'center_of_mass':
                com[ax] = value
            elif kind == 'mass':
                mass = float(value)
            else:
                modulus = self.reference.elastic_modulus * float(value)
        for a in (exits, anchors, offset, gain, com, modulus):
            a.setflags(write=False)
        return dataclasses.replace(base, exit_points=exits, anchor_points=anchors,
                                   length_offset=offset, length_per_unit=gain,
                                   center_of_mass=com, elastic_modulus=modulus, mass=mass)

    def prior_std(self, overrides: dict | None = None) -> np.ndarray:
        """
        Prior standard deviation of each parameter (P,), units of the parameter.

        ``overrides`` maps a kind to its std (relative for length_per_unit and
        mass, as :data:`DEFAULT_PRIOR_STD`).
        """
        table = dict(DEFAULT_PRIOR_STD)
        for k, v in (overrides or {}).items():
            if k not in table:
                raise ParameterError(f'unknown parameter kind {k!r} in prior overrides')
            table[k] = float(v)
        nominal = self.vector(self.reference)
        std = np.empty(len(self.names))
        for j, kind in enumerate(self.kinds):
            std[j] = table[kind] * (abs(nominal[j]) if kind in ('length_per_unit', 'mass')
                                    else 1.0)
        return std


@njit(cache=True)
def _batch_kernel(poses, tensions, lengths_hat, wrenches_n, use_com, params, res, J):
    """Evaluate the model kernel for N samples into res (N, m+6) and J (N, m+6, 6+m)."""
    work = np.empty(MODEL_WORK_SIZE)
    for k in range(poses.shape[0]):
        evaluate_kernel_work(poses[k], tensions[k], lengths_hat[k], wrenches_n[k], use_com,
                             params, True, res[k], J[k], work)


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]x for v (..., 3) -> (..., 3, 3)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


@njit(cache=True)
def _rotations_kernel(angles, R):
    for k in range(angles.shape[0]):
        rotation_into(angles[k], R[k])


def rotation_matrices(angles: np.ndarray) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) for angles (N, 3) -> (N, 3, 3) (:mod:`cdpr_fk.rotation`)."""
    R = np.empty((len(angles), 3, 3))
    _rotations_kernel(np.ascontiguousarray(angles, dtype=float), R)
    return R


def has_pulleys(robot: Robot) -> bool:
    """
    Tell whether the robot has swivel pulleys (:attr:`Robot.has_pulleys`).

    The analytic geometry derivatives below are those of the straight cable,
    so with pulleys :func:`model_terms` differentiates numerically.
    """
    return robot.has_pulleys


def _finite_difference_parameters(pset, robot, poses, tensions, positions, wrenches):
    """Differentiate e by theta with central differences of the compiled kernel, (N, m+6, P)."""
    theta = pset.vector(robot)
    n, m = len(poses), robot.num_cables
    out = np.empty((n, m + 6, len(pset)))
    for j in range(len(pset)):
        h = 1e-6 * max(1.0, abs(theta[j]))
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        ep = model_terms(pset, pset.robot(tp, robot), poses, tensions, positions, wrenches,
                         want_parameters=False)[0]
        em = model_terms(pset, pset.robot(tm, robot), poses, tensions, positions, wrenches,
                         want_parameters=False)[0]
        out[:, :, j] = (ep - em) / (2.0 * h)
    return out


def model_terms(pset: ParameterSet, robot: Robot, poses, tensions, positions, wrenches=None,
                want_parameters: bool = True, finite_differences: bool | None = None):
    """
    Physical equilibrium residuals and their Jacobians for N samples.

    Parameters
    ----------
    pset : ParameterSet
        The parameters theta (the columns of the parameter Jacobian).
    robot : Robot
        The robot at the current parameter values (``pset.robot(theta)``).
    poses : array (N, 6)
        Platform poses [x, y, z, phi, theta, psi] (m, rad).
    tensions : array (N, m), N
        Cable tensions.
    positions : array (N, m)
        Encoder positions (units of ``length_per_unit``).
    wrenches : array (N, 6) or None
        External wrench [N, N m], base frame; None: the weight of ``robot`` at
        its centre of mass (then mass and centre of mass enter the residuals).
    want_parameters : bool
        Also compute the parameter Jacobian.
    finite_differences : bool or None
        Parameter Jacobian by central differences of the compiled kernel instead of the
        analytic straight-cable formulas; None: only for a robot with pulleys.

    Returns
    -------
    e : array (N, m+6)
        ``[l_hat - xi (m); f_e - F (N); tau_e - T (N m)]``.
    Jx : array (N, m+6, 6+m)
        d e / d [pose, tensions] (Euler-angle columns as the pose).
    Jp : array (N, m+6, P) or None
        d e / d theta.

    """
    model = KinetostaticModel(robot)
    m = robot.num_cables
    poses = np.ascontiguousarray(poses, dtype=float)
    tensions = np.ascontiguousarray(tensions, dtype=float)
    positions = np.asarray(positions, dtype=float)
    n = len(poses)
    lengths_hat = np.ascontiguousarray(robot.length_offset + robot.length_per_unit * positions)
    if wrenches is None:
        wrenches_n = np.repeat(model._gravity_normalized[None, :], n, axis=0)
        use_com = True
    else:
        wrenches_n = np.ascontiguousarray(np.asarray(wrenches, dtype=float)
                                          * model._wrench_norm)
        use_com = False
    res = np.empty((n, m + 6))
    J = np.empty((n, m + 6, 6 + m))
    _batch_kernel(poses, tensions, lengths_hat, wrenches_n, use_com, model.params, res, J)
    # kernel scaling -> physical units: length rows * r, force rows / ws, torque rows * r / ws
    row_scale = model.residual_scales()[0]
    e = res * row_scale
    Jx = J * row_scale[None, :, None]
    if not want_parameters:
        return e, Jx, None
    if finite_differences is None:
        finite_differences = has_pulleys(robot)
    if finite_differences:
        return e, Jx, _finite_difference_parameters(pset, robot, poses, tensions, positions,
                                                    wrenches)
    Jp = np.zeros((n, m + 6, len(pset)))
    R = rotation_matrices(poses[:, 3:6])
    rb = np.einsum('nkj,ij->nik', R, robot.anchor_points)              # (N, m, 3)
    v = poses[:, None, :3] + rb - robot.exit_points[None]
    length = np.linalg.norm(v, axis=2)                                  # (N, m)
    u = v / length[..., None]
    ea = robot.axial_stiffness
    strain = tensions / ea[None]                                        # t / (k E A)
    stretch = 1.0 + strain
    proj = (np.eye(3)[None, None] - u[..., :, None] * u[..., None, :]) / length[..., None, None]
    tp = tensions[..., None, None] * proj                               # t_i P_i (N, m, 3, 3)
    skew_rb = _skew(rb)
    kappa = float(np.mean(robot.elastic_modulus / pset.reference.elastic_modulus))
    weight_dir = np.array([0.0, 0.0, -robot.gravity])
    for j, (kind, i, ax) in enumerate(pset.parsed):
        col = Jp[:, :, j]
        if kind == 'exit_point':
            col[:, i] = u[:, i, ax] / stretch[:, i]
            col[:, m:m + 3] = tp[:, i, :, ax]
            col[:, m + 3:] = np.einsum('nab,nb->na', skew_rb[:, i], tp[:, i, :, ax])
        elif kind == 'anchor_point':
            r_col = R[:, :, ax]                                         # R e_ax (N, 3)
            col[:, i] = -np.einsum('na,na->n', u[:, i], r_col) / stretch[:, i]
            dfa = np.einsum('nab,nb->na', tp[:, i], r_col)              # t P R e_ax
            col[:, m:m + 3] = -dfa
            col[:, m + 3:] = (tensions[:, i, None] * np.cross(u[:, i], r_col)
                              - np.einsum('nab,nb->na', skew_rb[:, i], dfa))
        elif kind == 'length_offset':
            col[:, i] = 1.0
        elif kind == 'length_per_unit':
            col[:, i] = positions[:, i]
        elif kind == 'stiffness_factor':
            col[:, :m] = -length * strain / (kappa * stretch**2)
        elif wrenches is None and kind == 'mass':
            col[:, m:m + 3] = weight_dir
            com_base = np.einsum('nab,b->na', R, robot.center_of_mass)
            col[:, m + 3:] = np.cross(com_base, weight_dir)
        elif wrenches is None and kind == 'center_of_mass':
            force = weight_dir * robot.mass
            col[:, m + 3:] = np.cross(R[:, :, ax], force)               # d (R c) x f / d c_ax
    return e, Jx, Jp


def residual_parameter_jacobian(model: KinetostaticModel, names: Sequence[str], pose, tensions,
                                lengths_hat, wrench=None,
                                reference: Robot | None = None) -> np.ndarray:
    """
    Jacobian (m+6, P) of ``model.residuals(pose, tensions, lengths_hat, wrench)`` w.r.t. names.

    The residuals are the model's normalized ones (length rows / r, wrench
    rows sqrt(mu) / (m_E g), torques / r); ``lengths_hat`` (m,) are undeformed
    lengths, m (the encoder positions follow from the model's offsets and
    gains); ``wrench`` None means gravity at the centre of mass. ``reference``
    is the robot the stiffness factor is relative to (default: the model's
    robot, i.e. the factor's current value is 1). The characteristic length r
    is held fixed.
    """
    robot = model.robot
    pset = ParameterSet(reference or robot, names)
    positions = robot.positions_from_undeformed_lengths(np.asarray(lengths_hat, dtype=float))
    wrenches = None if wrench is None else np.asarray(wrench, dtype=float)[None]
    e, _, Jp = model_terms(pset, robot, np.asarray(pose, float)[None],
                           np.asarray(tensions, float)[None], positions[None], wrenches)
    m = robot.num_cables
    scale = model.residual_scales()[1]
    out = Jp[0] * scale[:, None]
    for j, kind in enumerate(pset.kinds):
        if kind == 'mass':
            # the wrench rows are normalized by sqrt(mu) / (m_E g)
            out[m:, j] -= scale[m:] * e[0, m:] / robot.mass
    return out
