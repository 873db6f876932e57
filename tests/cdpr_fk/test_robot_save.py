"""save_robot / robot_to_dict round trips and the calibration record of robot files."""
import os

import numpy as np
import pytest
import yaml

from cdpr_fk.parameters import ALL_KINDS, parameter_names, ParameterSet
from cdpr_fk.robot import load_robot, packaged_robot_path, RobotFileError, save_robot


@pytest.mark.parametrize('name', ['craft_like_4c', 'asymmetric_3c', 'craft_8c',
                                  'craft_like_4c_pulley', 'mixed_pulley_4c'])
def test_round_trip_is_exact(tmp_path, name):
    robot = load_robot(packaged_robot_path(name))
    pset = ParameterSet(robot, parameter_names(robot, ALL_KINDS))
    changed = pset.robot(pset.vector(robot) * (1 + 1e-3 * np.sin(np.arange(len(pset)))))
    path = save_robot(changed, tmp_path / 'r.yaml', header='a test\nfile')
    again = load_robot(path)
    assert path.read_text().startswith('# a test\n# file\n')
    for field in ('exit_points', 'anchor_points', 'length_offset', 'length_per_unit',
                  'elastic_modulus', 'diameter', 'tension_min', 'tension_max',
                  'center_of_mass', 'pulley_radius'):
        np.testing.assert_array_equal(getattr(again, field), getattr(changed, field), field)
    # the axis is normalized again when read: equal to the last bit or two
    np.testing.assert_allclose(again.pulley_axis, changed.pulley_axis, rtol=0, atol=1e-15)
    assert again.mass == changed.mass
    assert again.characteristic_length == robot.characteristic_length
    assert again.cable_names == robot.cable_names and again.joint_names == robot.joint_names
    assert again.calibration is None
    assert [p.name for p in tmp_path.iterdir()] == ['r.yaml']      # no temporary left
    assert oct(os.stat(path).st_mode & 0o777) == '0o644'


def test_calibration_record_is_kept_and_checked(tmp_path):
    robot = load_robot(packaged_robot_path('craft_like_4c'))
    record = {'parameter_names': ['platform.mass'], 'standard_deviations': [0.01],
              'covariance': [[1e-4]], 'tool': 'cdpr_calibrate', 'recording': 'x.mcap'}
    again = load_robot(save_robot(robot, tmp_path / 'c.yaml', calibration=record))
    assert again.calibration == record
    data = yaml.safe_load((tmp_path / 'c.yaml').read_text())
    data['calibration']['colour'] = 'red'
    (tmp_path / 'bad.yaml').write_text(yaml.safe_dump(data))
    with pytest.raises(RobotFileError, match=r'bad.yaml: calibration.colour: unknown key'):
        load_robot(tmp_path / 'bad.yaml')
    del data['calibration']['colour']
    data['calibration']['covariance'] = [[1.0, 2.0]]
    (tmp_path / 'bad.yaml').write_text(yaml.safe_dump(data))
    with pytest.raises(RobotFileError, match=r'calibration.covariance: must be 1 rows of 1'):
        load_robot(tmp_path / 'bad.yaml')


def test_a_failed_write_leaves_no_file(tmp_path):
    robot = load_robot(packaged_robot_path('craft_like_4c'))
    bad = {'parameter_names': ['a', 'b'], 'standard_deviations': [1.0]}   # sizes differ
    with pytest.raises(RobotFileError, match='standard_deviations'):
        save_robot(robot, tmp_path / 'x.yaml', calibration=bad)
    assert list(tmp_path.iterdir()) == []
