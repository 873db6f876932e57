"""Robot file loading and validation (cdpr_fk.robot)."""
import math

import numpy as np
import pytest
import yaml

from cdpr_fk.robot import RobotFileError, load_robot, packaged_robot_path

GOOD = """
robot: {name: test, base_frame: base, platform_frame: plat}
platform: {mass: 2.0}
cable_properties: {elastic_modulus: 45.0e9, diameter: 0.7e-3, tension_min: 1.0, tension_max: 86.0}
cables:
  - {name: c1, joint: j1, exit_point: [1.0, 0.0, 3.0], anchor_point: [0.1, 0.0, 0.0]}
  - {name: c2, joint: j2, exit_point: [-1.0, 0.0, 3.0], anchor_point: [-0.1, 0.0, 0.0],
     length_offset: 0.5, length_per_unit: -0.02, diameter: 1.0e-3}
"""


def write(tmp_path, data):
    path = tmp_path / "robot.yaml"
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("name,m", [("craft_like_4c", 4), ("asymmetric_3c", 3), ("craft_8c", 8),
                                    ("craft_like_4c_pulley", 4), ("mixed_pulley_4c", 4)])
def test_packaged_robots_load(name, m):
    robot = load_robot(packaged_robot_path(name))
    assert robot.num_cables == m
    assert robot.exit_points.shape == (m, 3) and robot.anchor_points.shape == (m, 3)
    assert np.all(robot.tension_min < robot.tension_max)


def test_craft_like_values_are_the_papers():
    robot = load_robot(packaged_robot_path("craft_like_4c"))
    assert robot.mass == 7.515 and robot.characteristic_length == 0.396
    # E_0 A_0 = 45 GPa * pi (0.7 mm)^2 / 4
    assert robot.axial_stiffness == pytest.approx(np.full(4, 45e9 * math.pi * 0.7e-3**2 / 4))
    assert np.all(robot.tension_min == 1.0) and np.all(robot.tension_max == 86.0)


def test_defaults_overrides_and_characteristic_length(tmp_path):
    robot = load_robot(write(tmp_path, GOOD))
    assert robot.diameter.tolist() == [0.7e-3, 1.0e-3]         # per-cable override
    assert robot.length_offset.tolist() == [0.0, 0.5]
    assert robot.center_of_mass.tolist() == [0.0, 0.0, 0.0]
    # eq. 5: r^2 = mean |b_i|^2 = 0.01
    assert robot.characteristic_length == pytest.approx(0.1)
    assert robot.undeformed_lengths_from_positions([2.0, 10.0]).tolist() == pytest.approx([2.0, 0.3])
    assert robot.positions_from_undeformed_lengths([2.0, 0.3]) == pytest.approx([2.0, 10.0])


def _good_dict():
    return yaml.safe_load(GOOD)


@pytest.mark.parametrize("mutate,expected", [
    (lambda d: d.__setitem__("extra", 1), "extra: unknown key"),
    (lambda d: d["platform"].__setitem__("colour", "red"), "platform.colour: unknown key"),
    (lambda d: d["cables"][0].__setitem__("sheave", 1), "cables[0].sheave: unknown key"),
    (lambda d: d["cables"][0].__setitem__("pulley", 1), "cables[0] (c1).pulley: must be a mapping"),
    (lambda d: d.pop("platform"), "platform: missing required key"),
    (lambda d: d["platform"].pop("mass"), "platform.mass: missing required key"),
    (lambda d: d["cables"][1].pop("exit_point"), "cables[1] (c2).exit_point: missing required key"),
    (lambda d: d["cable_properties"].pop("diameter"), "cables[0] (c1).diameter: missing required key"),
    (lambda d: d["platform"].__setitem__("mass", -1.0), "platform.mass: must be > 0"),
    (lambda d: d["platform"].__setitem__("mass", "heavy"), "platform.mass: must be a number"),
    (lambda d: d["cables"][0].__setitem__("exit_point", [1, 2]), "cables[0] (c1).exit_point: must be a list of 3"),
    (lambda d: d["cables"][1].__setitem__("name", "c1"), "duplicate name"),
    (lambda d: d["cables"][1].__setitem__("joint", "j1"), "duplicate joint"),
    (lambda d: d["cables"][0].__setitem__("tension_min", 90.0), "tension_min"),
    (lambda d: d["cables"][0].__setitem__("length_per_unit", 0.0), "length_per_unit: must be non-zero"),
    (lambda d: d.__setitem__("cables", []), "cables: must be a non-empty list"),
])
def test_malformed_files_name_file_and_key(tmp_path, mutate, expected):
    data = _good_dict()
    mutate(data)
    path = write(tmp_path, data)
    with pytest.raises(RobotFileError) as err:
        load_robot(path)
    assert str(path) in str(err.value)
    assert expected in str(err.value)


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(RobotFileError, match="cannot read robot file"):
        load_robot(tmp_path / "missing.yaml")
    with pytest.raises(RobotFileError, match="not valid YAML"):
        load_robot(write(tmp_path, "robot: [unclosed"))
    with pytest.raises(RobotFileError, match="empty robot file"):
        load_robot(write(tmp_path, ""))
    with pytest.raises(RobotFileError, match="no packaged robot 'nope'"):
        packaged_robot_path("nope")
