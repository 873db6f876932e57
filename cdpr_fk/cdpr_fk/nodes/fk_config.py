"""
Every fk_node parameter in one validated dataclass, built from one table of specs.

No rclpy here: fk_node declares its ROS parameters from :data:`PARAMETER_SPECS`
(descriptors with unit, range and read-only flag), and an offline tool
builds the same :class:`FkConfig` from ``-p name:=value`` overrides and a
``--params-file`` without DDS::

    values = read_params_file('fk_node.yaml')            # {parameter name: value}
    values.update(dict(parse_override(text) for text in ('solver:=newton',)))
    config = FkConfig.from_values(values)                # ConfigError naming the parameter

Each field of :class:`FkConfig` carries its :class:`ParameterSpec` in the
field metadata; :data:`PARAMETER_SPECS` is read from there, so the table and
the dataclass cannot drift apart. Field names are the parameter names with
``.`` replaced by ``_`` (``fusion.max_age`` -> ``fusion_max_age``). Array
values are tuples (the dataclass is frozen and hashable).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
import math
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from cdpr_fk.estimator import ConfigError

#: Node name of fk_node (also the key of its section in a params file).
NODE_NAME = 'cdpr_fk'

SOLVERS = ('ufknn', 'newton', 'lsq')
OPTIMIZERS = ('lm', 'sgd')
EXECUTORS = ('lean', 'rclpy')
RELIABILITIES = ('reliable', 'best_effort')
DYNAMICS_MODELS = ('static', 'rigid_body', 'auto')

#: Kinds of parameter value (the ROS type fk_node declares).
STRING, BOOL, INTEGER, DOUBLE, DOUBLE_ARRAY, DOUBLES = (
    'string', 'bool', 'integer', 'double', 'double_array', 'double_or_double_array')


@dataclass(frozen=True)
class ParameterSpec:
    """
    One fk_node parameter: what ``ros2 param describe`` shows and what is accepted.

    ``low``/``high`` bound a number (inclusive unless ``low_open``);
    ``choices`` lists the accepted strings; ``sizes`` the accepted array
    lengths (empty: any); ``read_only`` parameters take effect at start only
    (configure), the others live; ``check`` adds a reason of its own.
    """

    name: str
    default: Any
    kind: str
    unit: str
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    choices: tuple[str, ...] = ()
    sizes: tuple[int, ...] = ()
    read_only: bool = False
    check: Callable[[Any], str] | None = None

    @property
    def attribute(self) -> str:
        """Return the FkConfig field name (dots replaced by underscores)."""
        return self.name.replace('.', '_')

    def text(self) -> str:
        """Return the description with unit and default (ROS descriptor ``description``)."""
        default = list(self.default) if isinstance(self.default, tuple) else self.default
        if self.name == 'robot_description':
            default = "'' (the packaged robot)"
        return f'{self.description}. Unit: {self.unit}. Default: {default}'

    def constraints(self) -> str:
        """Return the accepted values in words (descriptor ``additional_constraints``)."""
        parts = []
        if self.choices:
            parts.append('one of ' + ', '.join(self.choices))
        if self.low is not None or self.high is not None:
            lo = '' if self.low is None else f"{'>' if self.low_open else '>='} {self.low:g}"
            hi = '' if self.high is None else f'<= {self.high:g}'
            parts.append(' and '.join(p for p in (lo, hi) if p))
        if self.sizes:
            parts.append(' or '.join(str(n) for n in self.sizes) + ' values')
        return '; '.join(parts)

    def reason(self, value: Any) -> str:
        """Return why ``value`` is refused ('' if it is accepted)."""
        why = _type_reason(self, value)
        if why:
            return why
        values = value if isinstance(value, (list, tuple)) else [value]
        if self.choices and value not in self.choices:
            return f"{value!r} is not one of {', '.join(self.choices)}"
        if self.kind in (DOUBLE_ARRAY, DOUBLES) and self.sizes and isinstance(
                value, (list, tuple)) and len(value) not in self.sizes:
            return (f"expected {' or '.join(str(n) for n in self.sizes)} values, "
                    f'got {len(value)}')
        if self.kind in (INTEGER, DOUBLE, DOUBLE_ARRAY, DOUBLES):
            for v in values:
                if not math.isfinite(v):
                    return f'expected finite numbers ({self.unit}), got {value!r}'
                if self.low is not None and (v < self.low or self.low_open and v == self.low):
                    return f'must be {self.constraints()} ({self.unit}), got {value!r}'
                if self.high is not None and v > self.high:
                    return f'must be {self.constraints()} ({self.unit}), got {value!r}'
        return self.check(value) if self.check is not None else ''


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _type_reason(spec: ParameterSpec, value: Any) -> str:
    kind = spec.kind
    if kind == STRING and not isinstance(value, str):
        return f'expected a string, got {value!r}'
    if kind == BOOL and not isinstance(value, bool):
        return f'expected true or false, got {value!r}'
    if kind == INTEGER and not (isinstance(value, int) and not isinstance(value, bool)):
        return f'expected an integer ({spec.unit}), got {value!r}'
    if kind == DOUBLE and not _is_number(value):
        return f'expected a number ({spec.unit}), got {value!r}'
    if kind == DOUBLE_ARRAY and not (isinstance(value, (list, tuple))
                                     and all(_is_number(v) for v in value)):
        return f'expected a list of numbers ({spec.unit}), got {value!r}'
    if kind == DOUBLES and not (_is_number(value) or isinstance(value, (list, tuple)) and value
                                and all(_is_number(v) for v in value)):
        return f'expected a number or a list of numbers ({spec.unit}), got {value!r}'
    return ''


def _coerce(spec: ParameterSpec, value: Any) -> Any:
    """Return the value as FkConfig stores it (floats for doubles, tuples for arrays)."""
    if spec.kind == DOUBLE:
        return float(value)
    if spec.kind == DOUBLE_ARRAY or spec.kind == DOUBLES and isinstance(value, (list, tuple)):
        return tuple(float(v) for v in value)
    if spec.kind == DOUBLES:
        return (float(value),)
    return value


def _p(name, default, kind, unit, description, **kw):
    """Return a dataclass field that carries its ParameterSpec."""
    spec = ParameterSpec(name, default, kind, unit, description, **kw)
    return field(default=default, metadata={'spec': spec})


@dataclass(frozen=True)
class FkConfig:
    """
    Every fk_node parameter (defaults as declared; docs/fk_node.md has the table).

    Build it with :meth:`from_values` (validated); change live values with
    :meth:`with_values`. ``robot_description`` '' means the packaged robot.
    """

    # --- read at start (configure) only
    robot_description: str = _p(
        'robot_description', '', STRING, 'path',
        'Robot description YAML; empty = the packaged craft_like_4c robot', read_only=True)
    solver: str = _p('solver', 'ufknn', STRING, 'name', 'Forward-kinematics solver',
                     choices=SOLVERS, read_only=True)
    ufknn_hidden_nodes: int = _p('ufknn.hidden_nodes', 160, INTEGER, 'count',
                                 'UFKNN hidden-layer width', low=1, high=100000, read_only=True)
    ufknn_optimizer: str = _p('ufknn.optimizer', 'lm', STRING, 'name',
                              'UFKNN training optimizer', choices=OPTIMIZERS, read_only=True)
    ufknn_learning_rate: float = _p('ufknn.learning_rate', 1e-4, DOUBLE, 'dimensionless',
                                    'UFKNN sgd learning rate', low=0.0, high=1.0, low_open=True,
                                    read_only=True)
    ufknn_mu: float = _p('ufknn.mu', 50.0, DOUBLE, 'dimensionless',
                         'Weight mu of the wrench residuals in the loss, eq. 10 (all solvers)',
                         low=0.0, high=1e9, low_open=True, read_only=True)
    ufknn_loss_threshold: float = _p(
        'ufknn.loss_threshold', 0.0, DOUBLE, 'dimensionless',
        'UFKNN stops training at or below this loss (eq. 10); 0 = optimizer default '
        '(lm 1e-12, sgd 0.0015)', low=0.0, high=1.0, read_only=True)
    ufknn_max_iterations: int = _p(
        'ufknn.max_iterations', 0, INTEGER, 'count',
        'UFKNN iteration cap per message; 0 = optimizer default (lm 50, sgd 20000)',
        low=0, high=10_000_000, read_only=True)
    initial_pose: tuple = _p(
        'initial_pose', (), DOUBLE_ARRAY, 'm, rad',
        'Pose [x, y, z, roll, pitch, yaw] the first message is solved from; empty = cold '
        'start (the node finds the stable equilibrium itself)', sizes=(0, 6), read_only=True)
    input_reliability: str = _p('input_reliability', 'reliable', STRING, 'name',
                                'Reliability of the joint_states, imu and measured_tensions '
                                'subscriptions (best_effort for SensorDataQoS drivers)',
                                choices=RELIABILITIES, read_only=True)
    executor: str = _p('executor', 'lean', STRING, 'name',
                       "Spin loop: 'lean' (the hot inputs taken from one reused wait set; lower "
                       "latency and CPU at 1 kHz) or 'rclpy' (rclpy.spin)",
                       choices=EXECUTORS, read_only=True)
    dynamics_model: str = _p('dynamics.model', 'auto', STRING, 'name',
                             "Estimator: 'static' (each message a static equilibrium), "
                             "'rigid_body' (pose and twist over time) or 'auto' (rigid_body "
                             'when available and the robot file has platform.inertia, else '
                             'static)', choices=DYNAMICS_MODELS, read_only=True)
    autostart: bool = _p('autostart', True, BOOL, 'bool',
                         'Configure and activate the lifecycle node at start; false = start '
                         'unconfigured and wait for ~/change_state', read_only=True)
    # --- live (take effect while the node runs)
    diagnostics_period: float = _p('diagnostics_period', 1.0, DOUBLE, 's',
                                   'Period of the /diagnostics status', low=0.0, high=3600.0,
                                   low_open=True)
    stale_wrench_timeout: float = _p(
        'stale_wrench_timeout', 1.0, DOUBLE, 's',
        'Warn when the latest gravity_wrench stamp is older than the latest joint_states '
        'stamp by more than this; 0 = never', low=0.0, high=1e6)
    cold_start_after_failures: int = _p(
        'cold_start_after_failures', 5, INTEGER, 'count',
        'Consecutive failed solves after which the warm start is re-seeded by a cold start',
        low=1, high=1_000_000)
    markers_rate: float = _p('markers_rate', 30.0, DOUBLE, 'Hz',
                             'Rate of the cable_markers MarkerArray (only while somebody '
                             'subscribes); 0 = no markers', low=0.0, high=1000.0)
    publish_tf: bool = _p('publish_tf', True, BOOL, 'bool',
                          'Broadcast base_frame -> platform_frame on /tf (needs tf2_msgs)')
    tf_rate: float = _p('tf_rate', 30.0, DOUBLE, 'Hz',
                        'Rate of the /tf broadcast of the latest pose (each pose sent once)',
                        low=0.0, high=1000.0, low_open=True)
    uncertainty_length_std: tuple = _p(
        'uncertainty.length_std', (1.0e-4,), DOUBLES, 'm',
        'Standard deviation of each measured undeformed cable length: one value for every '
        'cable or one per cable in robot file order', low=0.0)
    uncertainty_wrench_std: tuple = _p(
        'uncertainty.wrench_std', (0.1, 0.01), DOUBLE_ARRAY, 'N, N m',
        'Standard deviation of the wrench input: [force, torque] or 6 values '
        '[fx, fy, fz, tx, ty, tz]', low=0.0, sizes=(2, 6))
    uncertainty_include_model_parameters: bool = _p(
        'uncertainty.include_model_parameters', False, BOOL, 'bool',
        'Add the model-parameter covariance of a calibrated robot file to the covariance')
    fusion_tension_std: float = _p(
        'fusion.tension_std', 1.0, DOUBLE, 'N',
        'Standard deviation of a load-cell reading on measured_tensions', low=0.0, high=1e6,
        low_open=True)
    fusion_tilt_std: float = _p(
        'fusion.tilt_std', 1.0e-3, DOUBLE, 'rad',
        'Standard deviation of the roll and pitch (tilt) an IMU or inclinometer gives, '
        'where its message carries no covariance', low=0.0, high=3.2, low_open=True)
    fusion_accel_std: float = _p(
        'fusion.accel_std', 0.05, DOUBLE, 'm/s^2',
        'Standard deviation of each specific-force component of the IMU, where its message '
        'carries no covariance', low=0.0, high=1e3, low_open=True)
    fusion_gyro_std: float = _p(
        'fusion.gyro_std', 5.0e-3, DOUBLE, 'rad/s',
        'Standard deviation of each angular-rate component of the IMU, where its message '
        'carries no covariance', low=0.0, high=1e3, low_open=True)
    fusion_max_age: float = _p(
        'fusion.max_age', 0.2, DOUBLE, 's',
        'An imu or measured_tensions sample further than this from the stamp of the '
        'joint_states being solved is not used (counted stale)', low=0.0, high=1e6,
        low_open=True)

    # --- rigid_body estimator (dynamics.model rigid_body; docs/dynamics_estimator.md)
    dynamics_process_noise_linear: float = _p(
        'dynamics.process_noise_linear', 0.01, DOUBLE, 'm/s^2/sqrt(Hz)',
        'rigid_body: white linear-acceleration noise of the process model (what the model '
        'does not know: forces, inertia and damping errors), square root of its spectral '
        'density', low=0.0, high=1e4, low_open=True)
    dynamics_process_noise_angular: float = _p(
        'dynamics.process_noise_angular', 0.1, DOUBLE, 'rad/s^2/sqrt(Hz)',
        'rigid_body: white angular-acceleration noise of the process model, square root of '
        'its spectral density', low=0.0, high=1e5, low_open=True)
    dynamics_model_accel_std: float = _p(
        'dynamics.model_accel_std', 0.15, DOUBLE, 'm/s^2',
        "rigid_body: the model's error in predicting the specific force at the imu "
        '(tensions, inertia), added in quadrature to the imu noise of each component',
        low=0.0, high=1e3)
    dynamics_initial_pose_std: tuple = _p(
        'dynamics.initial_pose_std', (0.005, 0.02), DOUBLE_ARRAY, 'm, rad',
        'rigid_body: [position, rotation] standard deviation of the seed beyond the static '
        "solution's own (how far a platform that already swings may be from it)",
        low=0.0, sizes=(2,))
    dynamics_initial_twist_std: tuple = _p(
        'dynamics.initial_twist_std', (0.1, 1.0), DOUBLE_ARRAY, 'm/s, rad/s',
        'rigid_body: [velocity, angular velocity] standard deviation of the seed (its twist '
        'is zero)', low=0.0, sizes=(2,))
    dynamics_max_step: float = _p(
        'dynamics.max_step', 1e-3, DOUBLE, 's',
        'rigid_body: longest integration sub-step between two stamps', low=1e-5, high=0.1)
    dynamics_jacobian_interval: float = _p(
        'dynamics.jacobian_interval', 0.004, DOUBLE, 's',
        'rigid_body: the model Jacobian (covariance propagation, measurement matrices) is '
        'evaluated again once this old; slopes and predicted measurements always are; '
        '0 = at every sub-step', low=0.0, high=1.0)
    dynamics_max_gap: float = _p(
        'dynamics.max_gap', 0.5, DOUBLE, 's',
        'rigid_body: a joint_states gap longer than this re-seeds from the static solution '
        'instead of being integrated', low=0.0, high=60.0, low_open=True)
    dynamics_rest_time_constant: float = _p(
        'dynamics.rest_time_constant', 10.0, DOUBLE, 's',
        'rigid_body: without an active imu and with the winches still, a swing of the '
        'estimate decays with this time constant (damping beyond the robot file); 0 = never',
        low=0.0, high=1e6)
    dynamics_rest_delay: float = _p(
        'dynamics.rest_delay', 2.0, DOUBLE, 's',
        'rigid_body: the winches count as still once their lengths stayed within '
        'dynamics.still_tolerance for this long', low=0.0, high=1e6)
    dynamics_still_tolerance: float = _p(
        'dynamics.still_tolerance', 1e-5, DOUBLE, 'm',
        'rigid_body: largest change of any undeformed length that still counts as still',
        low=0.0, high=1.0)
    dynamics_innovation_gate: float = _p(
        'dynamics.innovation_gate', 0.0, DOUBLE, 'dimensionless',
        'rigid_body: an imu or measured_tensions sample whose normalized innovation squared '
        'per row exceeds this is not fused (counted gated); 0 = fuse every sample',
        low=0.0, high=1e12)

    @classmethod
    def from_values(cls, values: Mapping[str, Any] | None = None) -> 'FkConfig':
        """
        Return the configuration of ``{parameter name: value}`` (missing names: defaults).

        Raises :class:`ConfigError` ``parameter <name>: <reason>`` for an
        unknown name or a refused value (the first in table order).
        """
        return cls().with_values(values or {})

    def with_values(self, values: Mapping[str, Any]) -> 'FkConfig':
        """Return a copy with ``{parameter name: value}`` applied, validated like from_values."""
        unknown = sorted(set(values) - set(SPECS_BY_NAME))
        if unknown:
            raise ConfigError(f'parameter {unknown[0]}: not an fk_node parameter '
                              f'(known: {", ".join(SPECS_BY_NAME)})')
        changes = {}
        for spec in PARAMETER_SPECS:
            if spec.name in values:
                value = values[spec.name]
                why = parameter_reason(spec.name, value)
                if why:
                    raise ConfigError(f'parameter {spec.name}: {why}')
                changes[spec.attribute] = _coerce(spec, value)
        return replace(self, **changes)

    def value(self, name: str) -> Any:
        """Return the value of parameter ``name`` (e.g. ``'fusion.max_age'``)."""
        return getattr(self, SPECS_BY_NAME[name].attribute)

    def as_values(self) -> dict[str, Any]:
        """Return ``{parameter name: value}`` of every parameter (arrays as lists, for ROS)."""
        out = {}
        for spec in PARAMETER_SPECS:
            value = self.value(spec.name)
            out[spec.name] = list(value) if isinstance(value, tuple) else value
        return out

    def solver_settings(self) -> dict:
        """Return the ``ufknn.*`` settings as the UFKNN constructor names them (0 = default)."""
        settings = {'hidden_nodes': self.ufknn_hidden_nodes, 'optimizer': self.ufknn_optimizer,
                    'learning_rate': self.ufknn_learning_rate}
        if self.ufknn_loss_threshold > 0:
            settings['loss_threshold'] = self.ufknn_loss_threshold
        if self.ufknn_max_iterations > 0:
            settings['max_iterations'] = self.ufknn_max_iterations
        return settings


#: The table of every fk_node parameter, in declaration order.
PARAMETER_SPECS: tuple[ParameterSpec, ...] = tuple(f.metadata['spec'] for f in fields(FkConfig))
SPECS_BY_NAME: dict[str, ParameterSpec] = {s.name: s for s in PARAMETER_SPECS}
#: Parameters that can be set while the node runs.
LIVE_PARAMETERS = tuple(s.name for s in PARAMETER_SPECS if not s.read_only)


def parameter_reason(name: str, value: Any) -> str:
    """Return why fk_node refuses ``value`` for parameter ``name`` ('' if accepted)."""
    spec = SPECS_BY_NAME.get(name)
    if spec is None:
        return 'not an fk_node parameter'
    return spec.reason(value)


# --------------------------------------------------------------- without DDS: CLI and files
def parse_override(text: str) -> tuple[str, Any]:
    """
    Return ``(name, value)`` of one ``name:=value`` override, as ``-p`` gives it to a node.

    The value is read as YAML, as rcl does: ``1.0e-4`` is a number, ``1e-4`` a
    string (YAML 1.1), ``[0.1, 0.01]`` a list.
    """
    import yaml
    name, sep, raw = text.partition(':=')
    if not sep or not name.strip():
        raise ConfigError(f'parameter override {text!r}: expected name:=value')
    try:
        value = yaml.safe_load(raw) if raw.strip() else ''
    except yaml.YAMLError as exc:
        raise ConfigError(f'parameter {name.strip()}: value {raw!r} is not YAML: {exc}') from None
    return name.strip(), '' if value is None else value


def _flatten(d: Mapping, prefix: str = '') -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[prefix + str(k)] = v
    return out


def params_file_keys(node_name: str = NODE_NAME, namespace: str = '') -> tuple[str, ...]:
    """Return the node keys of a params file that apply to ``namespace/node_name``."""
    ns = namespace.rstrip('/')
    return ('/**', '**', node_name, '/' + node_name, f'/**/{node_name}',
            f'{ns}/{node_name}' if ns else '/' + node_name, f'{ns}/**' if ns else '/**')


def read_params_file(path: str | Path, node_name: str = NODE_NAME,
                     namespace: str = '') -> dict[str, Any]:
    """
    Return ``{parameter name: value}`` of a ROS 2 params file for fk_node.

    Sections ``/**``, ``**``, ``cdpr_fk``, ``/cdpr_fk``, ``/**/cdpr_fk`` and
    ``<namespace>/cdpr_fk`` apply, in file order (a later one wins, as in
    rcl); nested keys are joined with ``.``. Values are not validated here
    (:meth:`FkConfig.from_values` does); an unreadable file is a ConfigError.
    """
    import yaml
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f'params file {path}: {exc}') from None
    if not isinstance(data, Mapping):
        raise ConfigError(f'params file {path}: expected a mapping of node names')
    keys = set(params_file_keys(node_name, namespace))
    values: dict[str, Any] = {}
    for key, section in data.items():
        if key not in keys:
            continue
        params = section.get('ros__parameters') if isinstance(section, Mapping) else None
        if not isinstance(params, Mapping):
            raise ConfigError(f'params file {path}: {key}: expected a ros__parameters mapping')
        values.update(_flatten(params))
    return values


def config_from_arguments(params_files: Iterable[str | Path] = (),
                          overrides: Iterable[str] = (), namespace: str = '') -> FkConfig:
    """Return the FkConfig of ``--params-file`` files then ``-p name:=value`` overrides."""
    values: dict[str, Any] = {}
    for path in params_files:
        values.update(read_params_file(path, namespace=namespace))
    for text in overrides:
        name, value = parse_override(text)
        values[name] = value
    if values.get('initial_pose') == '':     # "-p initial_pose:=" as in rcl: not set
        values['initial_pose'] = []
    return FkConfig.from_values(values)


# --------------------------------------------------------------- docs/fk_node.md
def parameters_markdown() -> str:
    """Return the parameter table of docs/fk_node.md (generated from the specs)."""
    rows = ['| parameter | default | unit | range / values | when | description |',
            '|---|---|---|---|---|---|']
    for spec in PARAMETER_SPECS:
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        if isinstance(default, bool):
            default = str(default).lower()
        elif spec.name == 'robot_description':
            default = "'' (packaged craft_like_4c)"
        rows.append(f'| `{spec.name}` | `{default}` | {spec.unit} | {spec.constraints() or "-"} '
                    f"| {'start (read-only)' if spec.read_only else 'live'} "
                    f'| {spec.description} |')
    return '\n'.join(rows) + '\n'


if __name__ == '__main__':      # python -m cdpr_fk.nodes.fk_config: the table of docs/fk_node.md
    print(parameters_markdown(), end='')
