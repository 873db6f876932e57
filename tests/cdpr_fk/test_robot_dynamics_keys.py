"""Robot-file keys of the moving platform and its extra sensors (cdpr_fk.robot).

``platform.inertia``, ``cable_properties.damping`` (per-cable override),
``load_cell_gain`` / ``load_cell_offset`` and the ``imu`` mount
(INTERFACE.md, "Optional keys for a moving platform and for more sensors").
"""
import numpy as np
import pytest
import yaml

from cdpr_fk.robot import load_robot, packaged_robot_path, robot_from_dict, RobotFileError, \
    save_robot

BASE = """
robot: {name: test, base_frame: base, platform_frame: plat}
platform:
  mass: 2.0
  inertia: [[0.0215, 0, 0], [0, 0.0326, 0], [0, 0, 0.0406]]
cable_properties: {elastic_modulus: 45.0e9, diameter: 0.7e-3, tension_min: 1.0,
                   tension_max: 86.0, damping: 6.0}
cables:
  - {name: c1, joint: j1, exit_point: [1.0, 0.0, 3.0], anchor_point: [0.1, 0.0, 0.0],
     load_cell_gain: 1.02, load_cell_offset: -0.5}
  - {name: c2, joint: j2, exit_point: [-1.0, 0.0, 3.0], anchor_point: [-0.1, 0.0, 0.0],
     damping: 2.5}
imu:
  frame_id: imu_link
  position: [0.03, -0.02, 0.05]
  orientation: [0.0, 0.0, 1.5708]
"""


def _data():
    return yaml.safe_load(BASE)


def test_keys_are_read_with_their_defaults_and_overrides():
    robot = robot_from_dict(_data())
    assert robot.has_inertia
    np.testing.assert_array_equal(robot.inertia, np.diag([0.0215, 0.0326, 0.0406]))
    assert robot.damping.tolist() == [6.0, 2.5]                 # shared, then per-cable override
    assert robot.load_cell_gain.tolist() == [1.02, 1.0]         # default gain 1
    assert robot.load_cell_offset.tolist() == [-0.5, 0.0]       # default offset 0
    assert robot.imu.frame_id == 'imu_link'
    assert robot.imu.position.tolist() == [0.03, -0.02, 0.05]
    assert robot.imu.orientation.tolist() == [0.0, 0.0, 1.5708]
    for a in (robot.inertia, robot.damping, robot.load_cell_gain, robot.imu.position):
        assert not a.flags.writeable


@pytest.mark.parametrize('name', ['craft_like_4c', 'craft_like_4c_pulley', 'craft_8c'])
def test_files_without_the_keys_get_the_defaults(name):
    robot = load_robot(packaged_robot_path(name))
    m = robot.num_cables
    assert robot.inertia is None and not robot.has_inertia and robot.imu is None
    assert robot.damping.tolist() == [0.0] * m
    assert robot.load_cell_gain.tolist() == [1.0] * m
    assert robot.load_cell_offset.tolist() == [0.0] * m


def test_round_trip_keeps_every_key(tmp_path):
    robot = robot_from_dict(_data())
    again = load_robot(save_robot(robot, tmp_path / 'r.yaml'))
    for key in ('inertia', 'damping', 'load_cell_gain', 'load_cell_offset'):
        np.testing.assert_array_equal(getattr(again, key), getattr(robot, key), key)
    assert again.imu.frame_id == robot.imu.frame_id
    np.testing.assert_array_equal(again.imu.position, robot.imu.position)
    np.testing.assert_array_equal(again.imu.orientation, robot.imu.orientation)


def test_round_trip_of_a_file_without_the_keys_adds_none(tmp_path):
    robot = load_robot(packaged_robot_path('craft_like_4c'))
    text = save_robot(robot, tmp_path / 'r.yaml').read_text()
    for key in ('inertia', 'damping', 'load_cell', 'imu'):
        assert key not in text


def _set(path, value):
    def mutate(d):
        target = d
        for k in path[:-1]:
            target = target[k]
        target[path[-1]] = value
    return mutate


def _drop(path):
    def mutate(d):
        target = d
        for k in path[:-1]:
            target = target[k]
        del target[path[-1]]
    return mutate


@pytest.mark.parametrize('mutate,expected', [
    (_set(('platform', 'inertia'), [0.1, 0.1, 0.1]), 'platform.inertia: must be 3 rows of 3'),
    (_set(('platform', 'inertia'), [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
     'platform.inertia: must be symmetric'),
    (_set(('platform', 'inertia'), [[1, 0, 0], [0, -1, 0], [0, 0, 1]]),
     'platform.inertia: must be positive definite'),
    (_set(('platform', 'inertia'), [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.5]]),
     'triangle inequality'),
    (_set(('platform', 'inertia'), [[1, 0, 0], [0, 'x', 0], [0, 0, 1]]),
     'platform.inertia: must be a number'),
    (_set(('cable_properties', 'damping'), -1.0), 'cables[0] (c1).damping: must be >= 0'),
    (_set(('cables', 1, 'damping'), float('nan')), 'cables[1] (c2).damping: must be finite'),
    (_set(('cables', 0, 'load_cell_gain'), 0.0), 'cables[0] (c1).load_cell_gain: must be > 0'),
    (_set(('cables', 0, 'load_cell_offset'), 'a'), 'load_cell_offset: must be a number'),
    (_set(('imu', 'colour'), 1), 'imu.colour: unknown key'),
    (_drop(('imu', 'frame_id')), 'imu.frame_id: missing required key'),
    (_drop(('imu', 'position')), 'imu.position: missing required key'),
    (_drop(('imu', 'orientation')), 'imu.orientation: missing required key'),
    (_set(('imu', 'position'), [0, 0]), 'imu.position: must be a list of 3'),
    (_set(('imu',), [1, 2, 3]), 'imu: must be a mapping'),
])
def test_bad_values_name_the_key(tmp_path, mutate, expected):
    data = _data()
    mutate(data)
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RobotFileError) as err:
        load_robot(path)
    assert str(path) in str(err.value) and expected in str(err.value)
