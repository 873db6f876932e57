"""FkConfig: one validated dataclass for every fk_node parameter, built without DDS."""
import math

import pytest

from cdpr_fk.nodes import fk_config
from cdpr_fk.nodes.fk_config import (ConfigError, config_from_arguments, FkConfig,
                                     parameter_reason, parse_override, PARAMETER_SPECS,
                                     read_params_file)

INTERFACE_NAMES = {   # every fk_node parameter INTERFACE.md names
    'robot_description', 'solver', 'initial_pose', 'uncertainty.length_std',
    'uncertainty.wrench_std', 'markers_rate', 'publish_tf', 'tf_rate', 'stale_wrench_timeout',
    'cold_start_after_failures', 'autostart', 'dynamics.model', 'fusion.tension_std',
    'fusion.tilt_std', 'fusion.accel_std', 'fusion.gyro_std', 'fusion.max_age',
    'ufknn.hidden_nodes', 'ufknn.optimizer', 'ufknn.learning_rate', 'ufknn.mu',
    'ufknn.loss_threshold', 'ufknn.max_iterations'}


def _bad_values(spec):
    """Values each spec must refuse (wrong type, outside its range, not a choice)."""
    wrong_type = {'string': 3, 'bool': 'yes', 'integer': 2.5, 'double': 'fast',
                  'double_array': 'x', 'double_or_double_array': [1.0, 'a']}[spec.kind]
    bad = [wrong_type]
    if spec.choices:
        bad.append('magic')
    if spec.low is not None:
        bad.append(spec.low if spec.low_open else spec.low - 1)
    if spec.high is not None:
        bad.append(spec.high * 2 + 1)
    if spec.kind == 'double':
        bad += [math.nan, math.inf, True]
    if spec.kind in ('double_array', 'double_or_double_array') and spec.low is not None:
        bad = [[v] * max(spec.sizes or (1,)) if not isinstance(v, (str, list)) else v
               for v in bad]
    return bad


def test_every_interface_parameter_has_a_spec_with_unit_and_text():
    names = {s.name for s in PARAMETER_SPECS}
    assert INTERFACE_NAMES <= names
    for spec in PARAMETER_SPECS:
        assert spec.unit and spec.description and f'Unit: {spec.unit}' in spec.text()
        assert FkConfig().value(spec.name) == (tuple(spec.default) if isinstance(
            spec.default, list) else spec.default)
    read_only = {s.name for s in PARAMETER_SPECS if s.read_only}
    assert {'robot_description', 'solver', 'executor', 'input_reliability', 'dynamics.model',
            'autostart', 'initial_pose', 'ufknn.hidden_nodes'} <= read_only
    assert {'markers_rate', 'tf_rate', 'publish_tf', 'diagnostics_period', 'fusion.max_age',
            'uncertainty.length_std', 'stale_wrench_timeout',
            'cold_start_after_failures'}.isdisjoint(read_only)


@pytest.mark.parametrize('spec', PARAMETER_SPECS, ids=lambda s: s.name)
def test_each_parameter_refuses_bad_values_with_a_reason_naming_it(spec):
    assert parameter_reason(spec.name, spec.default) == ''
    for value in _bad_values(spec):
        reason = parameter_reason(spec.name, value)
        assert reason, (spec.name, value)
        with pytest.raises(ConfigError, match=rf'^parameter {spec.name}: '):
            FkConfig.from_values({spec.name: value})


def test_values_are_coerced_and_round_trip():
    c = FkConfig.from_values({'markers_rate': 10, 'uncertainty.length_std': 2e-4,
                              'uncertainty.wrench_std': [0, 0], 'initial_pose': [0, 0, 1, 0, 0, 0]})
    assert c.markers_rate == 10.0 and isinstance(c.markers_rate, float)
    assert c.uncertainty_length_std == (2e-4,) and c.uncertainty_wrench_std == (0.0, 0.0)
    assert FkConfig.from_values(c.as_values()) == c
    assert c.with_values({'fusion.max_age': 1.5}).fusion_max_age == 1.5
    with pytest.raises(ConfigError, match='parameter fusion.maxage: not an fk_node parameter'):
        c.with_values({'fusion.maxage': 1.0})
    with pytest.raises(ConfigError, match=r'initial_pose: expected 0 or 6 values'):
        FkConfig.from_values({'initial_pose': [1.0, 2.0]})
    assert FkConfig().solver_settings() == {'hidden_nodes': 160, 'optimizer': 'lm',
                                            'learning_rate': 1e-4}


def test_overrides_are_read_as_yaml_like_rcl():
    assert parse_override('uncertainty.length_std:=1.0e-4') == ('uncertainty.length_std', 1e-4)
    assert parse_override('ufknn.learning_rate:=1e-4') == ('ufknn.learning_rate', '1e-4')
    assert parse_override('uncertainty.wrench_std:=[0.1, 0.01]')[1] == [0.1, 0.01]
    assert parse_override('publish_tf:=false') == ('publish_tf', False)
    with pytest.raises(ConfigError, match='expected name:=value'):
        parse_override('solver=newton')
    # YAML 1.1: 1e-4 is a string, so the value is refused with the parameter named
    with pytest.raises(ConfigError, match='parameter ufknn.learning_rate: expected a number'):
        config_from_arguments(overrides=['ufknn.learning_rate:=1e-4'])


def test_params_file_sections_for_the_node_in_file_order(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text(
        '/**:\n  ros__parameters:\n    solver: newton\n    fusion:\n      max_age: 0.5\n'
        'other_node:\n  ros__parameters:\n    solver: lsq\n'
        '/cdpr/cdpr_fk:\n  ros__parameters:\n    markers_rate: 5.0\n'
        'cdpr_fk:\n  ros__parameters:\n    solver: ufknn\n')
    values = read_params_file(path, namespace='/cdpr')
    assert values == {'solver': 'ufknn', 'fusion.max_age': 0.5, 'markers_rate': 5.0}
    assert 'markers_rate' not in read_params_file(path, namespace='/other')
    c = config_from_arguments([path], ['solver:=lsq', 'tf_rate:=10'], namespace='/cdpr')
    assert (c.solver, c.fusion_max_age, c.markers_rate, c.tf_rate) == ('lsq', 0.5, 5.0, 10.0)
    (tmp_path / 'bad.yaml').write_text('cdpr_fk: [1, 2]\n')
    with pytest.raises(ConfigError, match='ros__parameters'):
        read_params_file(tmp_path / 'bad.yaml')
    with pytest.raises(ConfigError, match='params file'):
        read_params_file(tmp_path / 'missing.yaml')


def test_packaged_params_file_gives_the_defaults():
    from harness import REPO_ROOT
    values = read_params_file(REPO_ROOT / 'cdpr_fk' / 'config' / 'fk_node.yaml')
    assert set(values) == set(fk_config.SPECS_BY_NAME)
    assert FkConfig.from_values(values) == FkConfig()


def test_docs_parameter_table_is_the_spec_table():
    """docs/fk_node.md holds the table generated from PARAMETER_SPECS, unchanged."""
    from harness import REPO_ROOT
    text = (REPO_ROOT / 'docs' / 'fk_node.md').read_text()
    begin = text.index('<!-- BEGIN parameters (python -m cdpr_fk.nodes.fk_config) -->\n')
    end = text.index('<!-- END parameters -->')
    table = text[begin:end].split('\n', 1)[1]
    assert table == fk_config.parameters_markdown(), (
        'docs/fk_node.md is out of date: paste `python -m cdpr_fk.nodes.fk_config` into it')
    for spec in PARAMETER_SPECS:
        assert f'| `{spec.name}` |' in table
