"""
Robot description: loading and validating the robot YAML file.

The schema is the one in INTERFACE.md (``robot``, ``platform``,
``cable_properties``, ``cables``, and the optional ``imu``). Every error names
the file and the key, so a lab editing its own robot file is told exactly what
to fix.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

GRAVITY = 9.81  # m/s^2, the paper's g (eq. 10)

_ROBOTS_DIR = Path(__file__).resolve().parent / 'robots'

_TOP_KEYS = {'robot', 'platform', 'cable_properties', 'cables', 'calibration', 'imu'}
#: Keys of the optional ``calibration:`` record written by cdpr_calibrate.
_CALIBRATION_KEYS = {'parameter_names', 'nominal_values', 'fitted_values', 'standard_deviations',
                     'covariance', 'tool', 'recording', 'nominal_robot', 'simulated', 'notes'}
_ROBOT_KEYS = {'name', 'base_frame', 'platform_frame'}
_PLATFORM_KEYS = {'mass', 'center_of_mass', 'characteristic_length', 'inertia'}
_CABLE_PROPERTY_KEYS = {'elastic_modulus', 'diameter', 'tension_min', 'tension_max', 'damping',
                        'load_cell_gain', 'load_cell_offset'}
_CABLE_KEYS = {'name', 'joint', 'exit_point', 'anchor_point', 'length_offset',
               'length_per_unit', 'pulley'} | _CABLE_PROPERTY_KEYS
_PULLEY_KEYS = {'radius', 'axis'}
_IMU_KEYS = {'frame_id', 'position', 'orientation'}
#: Optional per-cable properties (cable_properties or the cable) and their defaults.
_OPTIONAL_CABLE_DEFAULTS = {'damping': 0.0, 'load_cell_gain': 1.0, 'load_cell_offset': 0.0}


@dataclass(frozen=True, eq=False)
class ImuMount:
    """
    Where a platform IMU or inclinometer sits (robot file key ``imu``).

    Attributes
    ----------
    frame_id : str
        ``header.frame_id`` of its sensor_msgs/Imu messages.
    position : array, shape (3,)
        Origin of the IMU frame, platform frame, m.
    orientation : array, shape (3,)
        [roll, pitch, yaw] (rad) of the IMU axes in the platform frame,
        R_mount = Rz(yaw) Ry(pitch) Rx(roll) maps IMU-frame vectors to the
        platform frame.

    """

    frame_id: str
    position: np.ndarray
    orientation: np.ndarray


class RobotFileError(ValueError):
    """A robot description file that cannot be used; the message names file and key."""


@dataclass(frozen=True, eq=False)
class Robot:
    """
    A suspended CDPR with m elastic cables.

    Attributes
    ----------
    exit_points : array, shape (m, 3)
        Cable exit points a_i, base frame, m.
    anchor_points : array, shape (m, 3)
        Cable anchor points b_i, platform frame (relative to P), m.
    elastic_modulus, diameter : array, shape (m,)
        E_0 in Pa and d_0 in m of each cable.
    tension_min, tension_max : array, shape (m,)
        Admissible tension range, N.
    length_offset, length_per_unit : array, shape (m,)
        Encoder model: undeformed length = length_offset + length_per_unit * position.
    characteristic_length : float
        r (m) homogenizing torques and the loss (eq. 5, eq. 10).
    pulley_radius : array, shape (m,)
        Swivel-pulley radius rho_i, m (axle to cable centreline); 0 = no
        pulley, the cable runs straight from its exit point.
    pulley_axis : array, shape (m, 3)
        Unit swivel axis of each pulley, base frame, pointing the way the
        cable travels when it reaches the exit point from the winch
        ([0, 0, 1] where there is no pulley; unused there).
    inertia : array, shape (3, 3), or None
        Platform inertia tensor about the centre of mass, platform axes,
        kg m^2 (``platform.inertia``); None when the file gives none (then
        only the static model can run).
    damping : array, shape (m,)
        Kelvin-Voigt cable damping D_i, N s (default 0): tension
        t_i = max(0, (E A_i (L_i - l_a,i) + D_i dL_i/dt) / l_a,i).
    load_cell_gain, load_cell_offset : array, shape (m,)
        Load-cell model: measured tension = gain * t + offset (N); defaults 1, 0.
    imu : ImuMount or None
        The platform IMU / inclinometer mount (robot file key ``imu``).

    """

    name: str
    base_frame: str
    platform_frame: str
    mass: float
    center_of_mass: np.ndarray
    cable_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    exit_points: np.ndarray
    anchor_points: np.ndarray
    elastic_modulus: np.ndarray
    diameter: np.ndarray
    tension_min: np.ndarray
    tension_max: np.ndarray
    length_offset: np.ndarray
    length_per_unit: np.ndarray
    characteristic_length: float
    pulley_radius: np.ndarray = None
    pulley_axis: np.ndarray = None
    gravity: float = GRAVITY
    source: str = field(default='<memory>')
    #: The file's ``calibration:`` record (dict) when it was written by cdpr_calibrate, else None.
    calibration: dict | None = None
    inertia: np.ndarray | None = None
    damping: np.ndarray = None
    load_cell_gain: np.ndarray = None
    load_cell_offset: np.ndarray = None
    imu: ImuMount | None = None

    def __post_init__(self):
        # Robots built in code without pulleys, damping or load-cell models: the defaults.
        m = len(self.cable_names)
        defaults = {'pulley_radius': np.zeros(m), 'pulley_axis': np.tile([0.0, 0.0, 1.0], (m, 1)),
                    'damping': np.full(m, _OPTIONAL_CABLE_DEFAULTS['damping']),
                    'load_cell_gain': np.full(m, _OPTIONAL_CABLE_DEFAULTS['load_cell_gain']),
                    'load_cell_offset': np.full(m, _OPTIONAL_CABLE_DEFAULTS['load_cell_offset'])}
        for key, value in defaults.items():
            if getattr(self, key) is None:
                value.setflags(write=False)
                object.__setattr__(self, key, value)

    @property
    def num_cables(self) -> int:
        return len(self.cable_names)

    @property
    def has_pulleys(self) -> bool:
        """Tell whether any cable runs over a swivel pulley (radius > 0)."""
        return bool(np.any(self.pulley_radius > 0.0))

    @property
    def has_inertia(self) -> bool:
        """Tell whether the file gives ``platform.inertia`` (rigid-body dynamics possible)."""
        return self.inertia is not None

    @property
    def axial_stiffness(self) -> np.ndarray:
        """E_0 A_0 of each cable, N, shape (m,)."""
        return self.elastic_modulus * (math.pi * self.diameter**2 / 4.0)

    @property
    def weight(self) -> float:
        """m_E g, N: the force scale of the homogenized loss (eq. 10)."""
        return self.mass * self.gravity

    def undeformed_lengths_from_positions(self, positions: np.ndarray) -> np.ndarray:
        """Convert encoder positions (m,) to undeformed lengths l_a (m,), m."""
        return self.length_offset + self.length_per_unit * np.asarray(positions, dtype=float)

    def positions_from_undeformed_lengths(self, lengths: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`undeformed_lengths_from_positions`."""
        return (np.asarray(lengths, dtype=float) - self.length_offset) / self.length_per_unit


def packaged_robot_path(name: str = 'craft_like_4c') -> Path:
    """
    Return the path of a robot file shipped with the package.

    Packaged robots: ``craft_like_4c``, ``asymmetric_3c``, ``craft_8c``,
    ``craft_like_4c_pulley``, ``mixed_pulley_4c``.
    """
    path = _ROBOTS_DIR / f'{name}.yaml'
    if not path.is_file():
        available = sorted(p.stem for p in _ROBOTS_DIR.glob('*.yaml'))
        raise RobotFileError(f"no packaged robot {name!r}; available: {', '.join(available)}")
    return path


def load_robot(path: str | Path) -> Robot:
    """Load and validate a robot description file (schema in INTERFACE.md)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise RobotFileError(f'{path}: cannot read robot file ({exc.strerror or exc})') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RobotFileError(f'{path}: not valid YAML ({exc})') from None
    return robot_from_dict(data, source=str(path))


def robot_from_dict(data: Any, source: str = '<memory>') -> Robot:
    """Validate a parsed robot description (see :func:`load_robot`)."""
    where = source

    def fail(key: str, why: str) -> RobotFileError:
        return RobotFileError(f'{where}: {key}: {why}')

    def mapping(value: Any, key: str, allowed: set[str]) -> dict:
        if not isinstance(value, dict):
            raise fail(key, 'must be a mapping')
        for k in value:
            if k not in allowed:
                raise fail(f'{key}.{k}' if key else str(k),
                           f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return value

    def required(d: dict, key: str, prefix: str) -> Any:
        if key not in d:
            raise fail(f'{prefix}.{key}' if prefix else key, 'missing required key')
        return d[key]

    def number(value: Any, key: str, positive: bool = False) -> float:
        if isinstance(value, str):
            # PyYAML follows YAML 1.1, where `45.0e9` (no exponent sign) is a
            # string; INTERFACE.md writes it that way, so accept it as a number.
            try:
                value = float(value)
            except ValueError:
                raise fail(key, f'must be a number, got {value!r}') from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise fail(key, f'must be a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value):
            raise fail(key, 'must be finite')
        if positive and value <= 0.0:
            raise fail(key, f'must be > 0, got {value}')
        return value

    def vector3(value: Any, key: str) -> np.ndarray:
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise fail(key, f'must be a list of 3 numbers, got {value!r}')
        return np.array([number(v, key) for v in value])

    def text(value: Any, key: str) -> str:
        if not isinstance(value, str) or not value:
            raise fail(key, f'must be a non-empty string, got {value!r}')
        return value

    if data is None:
        raise RobotFileError(f'{where}: empty robot file')
    top = mapping(data, '', _TOP_KEYS)
    rob = mapping(required(top, 'robot', ''), 'robot', _ROBOT_KEYS)
    plat = mapping(required(top, 'platform', ''), 'platform', _PLATFORM_KEYS)
    shared = mapping(required(top, 'cable_properties', ''), 'cable_properties',
                     _CABLE_PROPERTY_KEYS)
    cables = required(top, 'cables', '')
    if not isinstance(cables, list) or not cables:
        raise fail('cables', 'must be a non-empty list (m >= 1)')

    name = text(required(rob, 'name', 'robot'), 'robot.name')
    base_frame = text(required(rob, 'base_frame', 'robot'), 'robot.base_frame')
    platform_frame = text(required(rob, 'platform_frame', 'robot'), 'robot.platform_frame')
    mass = number(required(plat, 'mass', 'platform'), 'platform.mass', positive=True)
    com = vector3(plat.get('center_of_mass', [0.0, 0.0, 0.0]), 'platform.center_of_mass')
    inertia = _inertia(plat['inertia'], fail, number) if 'inertia' in plat else None
    for k in _CABLE_PROPERTY_KEYS:
        if k in shared:
            number(shared[k], f'cable_properties.{k}')
    imu = None
    if 'imu' in top:
        mount = mapping(top['imu'], 'imu', _IMU_KEYS)
        # every key required: a mount assumed at P would be a silent wrong answer
        imu = ImuMount(frame_id=text(required(mount, 'frame_id', 'imu'), 'imu.frame_id'),
                       position=vector3(required(mount, 'position', 'imu'), 'imu.position'),
                       orientation=vector3(required(mount, 'orientation', 'imu'),
                                           'imu.orientation'))
        for a in (imu.position, imu.orientation):
            a.setflags(write=False)

    names, joints, exits, anchors, radii, axes = [], [], [], [], [], []
    props = {k: [] for k in ('elastic_modulus', 'diameter', 'tension_min', 'tension_max',
                             'length_offset', 'length_per_unit', *_OPTIONAL_CABLE_DEFAULTS)}
    for i, cable in enumerate(cables):
        prefix = f'cables[{i}]'
        cable = mapping(cable, prefix, _CABLE_KEYS)
        names.append(text(required(cable, 'name', prefix), f'{prefix}.name'))
        prefix = f'cables[{i}] ({names[-1]})'
        joints.append(text(required(cable, 'joint', prefix), f'{prefix}.joint'))
        exits.append(vector3(required(cable, 'exit_point', prefix), f'{prefix}.exit_point'))
        anchors.append(vector3(required(cable, 'anchor_point', prefix), f'{prefix}.anchor_point'))
        radius, axis = 0.0, np.array([0.0, 0.0, 1.0])
        if 'pulley' in cable:
            key = f'{prefix}.pulley'
            pulley = mapping(cable['pulley'], key, _PULLEY_KEYS)
            radius = number(required(pulley, 'radius', key), f'{key}.radius')
            if radius < 0.0:
                raise fail(f'{key}.radius', f'must be >= 0, got {radius}')
            axis = vector3(required(pulley, 'axis', key), f'{key}.axis')
            norm = float(np.linalg.norm(axis))
            if not norm > 1e-12:
                raise fail(f'{key}.axis', 'must be a non-zero vector')
            axis = axis / norm
        radii.append(radius)
        axes.append(axis)
        for k in ('elastic_modulus', 'diameter', 'tension_min', 'tension_max'):
            if k in cable:
                value = cable[k]
            elif k in shared:
                value = shared[k]
            else:
                raise fail(f'{prefix}.{k}', 'missing required key '
                           '(set it in cable_properties or on the cable)')
            props[k].append(number(value, f'{prefix}.{k}', positive=k != 'tension_min'))
        for k, default in _OPTIONAL_CABLE_DEFAULTS.items():
            value = number(cable.get(k, shared.get(k, default)), f'{prefix}.{k}')
            if k == 'damping' and value < 0.0:
                raise fail(f'{prefix}.damping', f'must be >= 0 N s, got {value}')
            if k == 'load_cell_gain' and value <= 0.0:
                raise fail(f'{prefix}.load_cell_gain', f'must be > 0, got {value}')
            props[k].append(value)
        props['length_offset'].append(number(cable.get('length_offset', 0.0),
                                             f'{prefix}.length_offset'))
        lpu = number(cable.get('length_per_unit', 1.0), f'{prefix}.length_per_unit')
        if lpu == 0.0:
            raise fail(f'{prefix}.length_per_unit', 'must be non-zero')
        props['length_per_unit'].append(lpu)
        if props['tension_min'][-1] < 0 or props['tension_min'][-1] >= props['tension_max'][-1]:
            raise fail(f'{prefix}.tension_min', 'must satisfy 0 <= tension_min < tension_max')

    for label, values in (('name', names), ('joint', joints)):
        seen = set()
        for i, v in enumerate(values):
            if v in seen:
                raise fail(f'cables[{i}].{label}', f'duplicate {label} {v!r}')
            seen.add(v)

    anchors_arr = np.array(anchors)
    if 'characteristic_length' in plat:
        r = number(plat['characteristic_length'], 'platform.characteristic_length', positive=True)
    else:
        # eq. 5: r^2 = (1/m) sum ||b_i||^2
        r = float(np.sqrt(np.mean(np.sum(anchors_arr**2, axis=1))))
        if r <= 0.0:
            raise fail('platform.characteristic_length',
                       'all anchor points are at P, so r cannot be derived: set it')

    def arr(v):
        a = np.array(v, dtype=float)
        a.setflags(write=False)
        return a

    calibration = None
    if 'calibration' in top:
        calibration = _check_calibration(mapping(top['calibration'], 'calibration',
                                                 _CALIBRATION_KEYS), fail)
    exits_arr = np.array(exits)
    for a in (exits_arr, anchors_arr, com):
        a.setflags(write=False)
    return Robot(name=name, base_frame=base_frame, platform_frame=platform_frame, mass=mass,
                 center_of_mass=com, cable_names=tuple(names), joint_names=tuple(joints),
                 exit_points=exits_arr, anchor_points=anchors_arr,
                 elastic_modulus=arr(props['elastic_modulus']), diameter=arr(props['diameter']),
                 tension_min=arr(props['tension_min']), tension_max=arr(props['tension_max']),
                 length_offset=arr(props['length_offset']),
                 length_per_unit=arr(props['length_per_unit']),
                 characteristic_length=r, pulley_radius=arr(radii), pulley_axis=arr(axes),
                 source=source, calibration=calibration, inertia=inertia,
                 damping=arr(props['damping']), load_cell_gain=arr(props['load_cell_gain']),
                 load_cell_offset=arr(props['load_cell_offset']), imu=imu)


def _inertia(value: Any, fail, number) -> np.ndarray:
    """
    Validate ``platform.inertia``: a symmetric, positive-definite 3x3 (kg m^2).

    The principal moments must satisfy the triangle inequality (a rigid body's
    I_1 + I_2 >= I_3), so a typo in one entry is caught here, not as a
    diverging simulation.
    """
    key = 'platform.inertia'
    if not (isinstance(value, (list, tuple)) and len(value) == 3
            and all(isinstance(row, (list, tuple)) and len(row) == 3 for row in value)):
        raise fail(key, f'must be 3 rows of 3 numbers (kg m^2), got {value!r}')
    inertia = np.array([[number(v, key) for v in row] for row in value])
    if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-12):
        raise fail(key, 'must be symmetric')
    inertia = 0.5 * (inertia + inertia.T)
    moments = np.linalg.eigvalsh(inertia)
    if not moments[0] > 0.0:
        raise fail(key, f'must be positive definite (principal moments {moments.tolist()})')
    if moments[0] + moments[1] < moments[2] * (1.0 - 1e-9):
        raise fail(key, 'principal moments violate the triangle inequality I1 + I2 >= I3 '
                        f'({moments.tolist()} kg m^2): not a rigid body')
    inertia.setflags(write=False)
    return inertia


def _check_calibration(record: dict, fail) -> dict:
    """Validate the ``calibration:`` record: names, stds and covariance of one size P."""
    names = record.get('parameter_names')
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise fail('calibration.parameter_names', 'must be a list of parameter names')
    size = len(names)
    for key in ('nominal_values', 'fitted_values', 'standard_deviations'):
        if key in record:
            v = record[key]
            if not isinstance(v, list) or len(v) != size:
                raise fail(f'calibration.{key}', f'must be a list of {size} numbers '
                           '(one per parameter name)')
    if 'covariance' in record:
        c = record['covariance']
        if not isinstance(c, list) or len(c) != size or any(
                not isinstance(row, list) or len(row) != size for row in c):
            raise fail('calibration.covariance', f'must be {size} rows of {size} numbers')
    return record


def robot_to_dict(robot: Robot, calibration: dict | None = None) -> dict:
    """
    Return the robot-file mapping (INTERFACE.md schema) of a Robot, full float precision.

    Cable properties equal on every cable go under ``cable_properties``, the
    others on each cable; ``characteristic_length`` is always written so that
    the file means the same model after a change of the anchor points.
    """
    def fl(v):
        return [float(x) for x in v]

    shared, per_cable = {}, []
    for key in ('elastic_modulus', 'diameter', 'tension_min', 'tension_max',
                *_OPTIONAL_CABLE_DEFAULTS):
        values = np.asarray(getattr(robot, key), dtype=float)
        if np.all(values == values[0]):
            # optional keys at their default are not written: the file stays as it was
            if values[0] != _OPTIONAL_CABLE_DEFAULTS.get(key):
                shared[key] = float(values[0])
        else:
            per_cable.append(key)
    cables = []
    for i, name in enumerate(robot.cable_names):
        cable = {'name': name, 'joint': robot.joint_names[i],
                 'exit_point': fl(robot.exit_points[i]),
                 'anchor_point': fl(robot.anchor_points[i]),
                 'length_offset': float(robot.length_offset[i]),
                 'length_per_unit': float(robot.length_per_unit[i])}
        for key in per_cable:
            cable[key] = float(getattr(robot, key)[i])
        if robot.pulley_radius[i] > 0.0:
            # a calibrated pulley robot must keep its pulleys
            cable['pulley'] = {'radius': float(robot.pulley_radius[i]),
                               'axis': fl(robot.pulley_axis[i])}
        cables.append(cable)
    data = {'robot': {'name': robot.name, 'base_frame': robot.base_frame,
                      'platform_frame': robot.platform_frame},
            'platform': {'mass': float(robot.mass),
                         'center_of_mass': fl(robot.center_of_mass),
                         'characteristic_length': float(robot.characteristic_length)},
            'cable_properties': shared, 'cables': cables}
    if robot.inertia is not None:
        data['platform']['inertia'] = [fl(row) for row in robot.inertia]
    if robot.imu is not None:
        data['imu'] = {'frame_id': robot.imu.frame_id, 'position': fl(robot.imu.position),
                       'orientation': fl(robot.imu.orientation)}
    record = calibration if calibration is not None else robot.calibration
    if record is not None:
        data['calibration'] = record
    return data


def save_robot(robot: Robot, path: str | Path, calibration: dict | None = None,
               header: str = '') -> Path:
    """
    Write ``robot`` as a robot file readable by :func:`load_robot`, atomically.

    ``calibration`` (or ``robot.calibration``) becomes the top-level
    ``calibration:`` record; ``header`` is written first as ``#`` comment lines.
    The file is written to a temporary file beside ``path`` and renamed.
    """
    import os
    import tempfile
    path = Path(path)
    data = robot_to_dict(robot, calibration)
    robot_from_dict(data, source=str(path))          # what we write must load
    comment = ''.join(f'# {line}\n' for line in header.splitlines())
    text = comment + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent or '.')
    try:
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, 'w') as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
