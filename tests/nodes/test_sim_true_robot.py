"""cdpr_sim with a "true" robot: perturbed by stated tolerances, or a second robot file."""
import numpy as np
import pytest
import yaml

from cdpr_fk.nodes.sim_recording import DEFAULT_TOLERANCES, generate, main, perturbed_robot
from cdpr_fk.parameters import ALL_KINDS, parameter_names, ParameterSet
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_msgs_py import bags

NOMINAL = str(packaged_robot_path('craft_like_4c'))


def test_perturbation_follows_the_tolerances():
    nominal = load_robot(NOMINAL)
    pset = ParameterSet(nominal, parameter_names(nominal, ALL_KINDS))
    draws = np.array([pset.vector(perturbed_robot(nominal, DEFAULT_TOLERANCES, seed))
                      - pset.vector(nominal) for seed in range(200)])
    nominal_values = pset.vector(nominal)
    for j, kind in enumerate(pset.kinds):
        expected = DEFAULT_TOLERANCES[kind] * (abs(nominal_values[j])
                                               if kind in ('length_per_unit', 'mass') else 1.0)
        assert 0.8 * expected < draws[:, j].std() < 1.2 * expected, pset.names[j]
    again = perturbed_robot(nominal, DEFAULT_TOLERANCES, 5)
    np.testing.assert_array_equal(again.exit_points,
                                  perturbed_robot(nominal, DEFAULT_TOLERANCES, 5).exit_points)


def test_true_robot_recording_and_sidecar(tmp_path):
    out = tmp_path / 'cal.mcap'
    side = generate(NOMINAL, path='calibration-poses', poses=6, hold=0.1, transition=0.1,
                    rate=20.0, out=out, perturb_seed=4, wrench_topic=False)
    true_file = tmp_path / 'cal_true_robot.yaml'
    true = load_robot(true_file)
    assert true_file.read_text().startswith('# SIMULATED')
    assert side['true_robot_file'] == true_file.name and side['simulated'] is True
    assert side['gravity_wrench_topic'] is False
    assert len(side['static_pose_sample_ranges']) == 6
    with bags.open_bag(out) as bag:
        topics = bag.topics
    assert '/cdpr/gravity_wrench' not in topics and '/laser_tracker/pose' in topics
    # the encoders follow the TRUE robot: positions -> lengths with its offsets and gains
    assert np.abs(true.exit_points - load_robot(NOMINAL).exit_points).max() > 1e-4
    side2 = generate(NOMINAL, path='spiral', n=5, out=tmp_path / 'v.mcap',
                     true_robot_path=str(true_file))
    assert side2['true_robot_file'] == str(true_file)
    assert yaml.safe_load((tmp_path / 'v.yaml').read_text())['gravity_wrench_topic'] is True


def test_unknown_tolerance_kind_is_an_error(tmp_path, capsys):
    code = main(['--out', str(tmp_path / 'x.mcap'), '--perturb-seed', '1', '--tolerance',
                 'wingspan=0.1'])
    assert code == 1 and 'wingspan' in capsys.readouterr().err
    assert not (tmp_path / 'x.mcap').exists()


@pytest.mark.parametrize('kind', ['exit_point', 'mass'])
def test_zero_tolerance_keeps_the_kind_nominal(kind):
    nominal = load_robot(NOMINAL)
    rob = perturbed_robot(nominal, {**DEFAULT_TOLERANCES, kind: 0.0}, seed=2)
    if kind == 'exit_point':
        np.testing.assert_array_equal(rob.exit_points, nominal.exit_points)
    else:
        assert rob.mass == nominal.mass
