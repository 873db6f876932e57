"""
fk_node's ROS parameters: descriptors from the spec table, declaration, the on-set check.

:data:`cdpr_fk.nodes.fk_config.PARAMETER_SPECS` is the one table; here it
becomes ``ParameterDescriptor`` s (description with unit and default, range,
``read_only``, ``additional_constraints``), so ``ros2 param describe``
shows what the table says. :func:`check_parameters` is what the node's
on-set callback answers: the new FkConfig, or the reason a value is refused
(then rclpy keeps the old value).
"""
from __future__ import annotations

import array

from cdpr_fk.nodes import fk_config
from cdpr_fk.nodes.fk_config import ConfigError, FkConfig, PARAMETER_SPECS, SPECS_BY_NAME
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter


def parameter_descriptor(spec) -> ParameterDescriptor:
    """Return the ROS descriptor of a ParameterSpec: description with unit, range, read-only."""
    d = ParameterDescriptor(description=spec.text(), additional_constraints=spec.constraints(),
                            read_only=spec.read_only)
    if spec.kind == fk_config.INTEGER:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                        step=0)]
    elif spec.kind == fk_config.DOUBLE:
        # dynamic typing: "-p markers_rate:=10" (an integer) is accepted, then checked
        d.dynamic_typing = True
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                     to_value=float(spec.high), step=0.0)]
    elif spec.kind in (fk_config.DOUBLES, fk_config.DOUBLE_ARRAY) \
            and spec.name != 'initial_pose':
        d.dynamic_typing = True
    return d


def plain_value(value):
    """Return a parameter value as FkConfig takes it (rclpy's arrays as lists)."""
    if isinstance(value, (array.array, tuple, list)) or type(value).__name__ == 'ndarray':
        return [v.item() if hasattr(v, 'item') else v for v in value]
    return value


def declare_parameters(node, robot_default: str) -> FkConfig:
    """
    Declare every fk_node parameter on ``node``; return their FkConfig (ConfigError if bad).

    ``robot_default`` is the declared default of ``robot_description`` (the
    packaged robot's path); ``initial_pose`` is a double array that may be
    left unset (= []).
    """
    values = {}
    for spec in PARAMETER_SPECS:
        descriptor = parameter_descriptor(spec)
        if spec.name == 'initial_pose':
            node.declare_parameter(spec.name, Parameter.Type.DOUBLE_ARRAY, descriptor)
            try:
                value = node.get_parameter(spec.name).value
            except ParameterUninitializedException:   # not set, or [] in a params file
                value = []
            if value is None or isinstance(value, str) and value.strip() in ('', '[]'):
                value = []
        else:
            default = robot_default if spec.name == 'robot_description' else spec.default
            node.declare_parameter(spec.name, list(default) if isinstance(default, tuple)
                                   else default, descriptor)
            value = node.get_parameter(spec.name).value
        values[spec.name] = plain_value(value)
    return FkConfig.from_values(values)


def check_parameters(config: FkConfig, parameters) -> tuple[FkConfig | None, str]:
    """
    Return ``(new config, '')`` for rclpy Parameters to set, or ``(None, reason)``.

    Names that are not fk_node's (``use_sim_time``, ...) are left to rclpy.
    The reason names the parameter (``parameter fusion.max_age: must be > 0 ...``).
    """
    values = {p.name: plain_value(p.value) for p in parameters if p.name in SPECS_BY_NAME}
    if not values:
        return config, ''
    try:
        return config.with_values(values), ''
    except ConfigError as exc:
        return None, str(exc)


def result(successful: bool, reason: str = '') -> SetParametersResult:
    """Return a SetParametersResult."""
    return SetParametersResult(successful=successful, reason=reason)
