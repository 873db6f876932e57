"""Parameter vector <-> Robot round trips; the analytic parameter Jacobian vs differences."""
import numpy as np
import pytest

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.parameters import (ALL_KINDS, has_pulleys, KNOWN_KINDS, model_terms,
                                parameter_names, ParameterError, ParameterSet, PULLEY_KINDS,
                                residual_parameter_jacobian)
from cdpr_fk.robot import load_robot, packaged_robot_path


@pytest.fixture(scope='module')
def robot():
    base = load_robot(packaged_robot_path('asymmetric_3c'))
    # a centre of mass away from P so that its derivative is exercised
    pset = ParameterSet(base, parameter_names(base, ALL_KINDS))
    theta = pset.vector(base)
    theta[pset.names.index('platform.center_of_mass.x')] = 0.01
    theta[pset.names.index('platform.center_of_mass.y')] = -0.02
    theta[pset.names.index('platform.center_of_mass.z')] = -0.03
    return pset.robot(theta)


def _sample(robot):
    rng = np.random.default_rng(3)
    centre = robot.exit_points.mean(axis=0)
    pose = np.array([centre[0] + 0.05, centre[1] - 0.04, 0.9, 0.05, -0.04, 0.1])
    tensions = 20.0 + 10.0 * rng.random(robot.num_cables)
    positions = 1.5 + rng.random(robot.num_cables)
    return pose, tensions, positions


def test_vector_round_trip(robot):
    pset = ParameterSet(robot, parameter_names(robot, ALL_KINDS))
    theta = pset.vector(robot) + 1e-3 * (1 + np.arange(len(pset)))
    again = pset.robot(theta)
    np.testing.assert_allclose(pset.vector(again), theta, rtol=0, atol=1e-15)
    assert not again.exit_points.flags.writeable
    assert robot.exit_points[0, 0] != again.exit_points[0, 0]   # the original is untouched


def test_unknown_names_are_named(robot):
    with pytest.raises(ParameterError, match='cables.nope.exit_point.x'):
        ParameterSet(robot, ['cables.nope.exit_point.x'])
    with pytest.raises(ParameterError, match='platform.wingspan'):
        ParameterSet(robot, ['platform.wingspan'])


@pytest.mark.parametrize('gravity', [True, False])
def test_physical_jacobian_matches_central_differences(robot, gravity):
    pset = ParameterSet(robot, parameter_names(robot, ALL_KINDS))
    pose, tensions, positions = _sample(robot)
    wrench = None if gravity else np.array([1.0, -2.0, -70.0, 0.3, -0.2, 0.1])
    wrenches = None if gravity else wrench[None]
    e, Jx, Jp = model_terms(pset, robot, pose[None], tensions[None], positions[None], wrenches)
    theta = pset.vector(robot)
    for j, name in enumerate(pset.names):
        h = 1e-6 * max(1.0, abs(theta[j]))
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        ep = model_terms(pset, pset.robot(tp), pose[None], tensions[None], positions[None],
                         wrenches, want_parameters=False)[0]
        em = model_terms(pset, pset.robot(tm), pose[None], tensions[None], positions[None],
                         wrenches, want_parameters=False)[0]
        fd = (ep - em)[0] / (2 * h)
        np.testing.assert_allclose(Jp[0, :, j], fd, rtol=1e-5, atol=1e-7 * max(1, abs(fd).max()),
                                   err_msg=name)
    # the state Jacobian is the model kernel's, rescaled: check one column too
    h = 1e-7
    dp = np.zeros(6)
    dp[4] = h
    ep = model_terms(pset, robot, (pose + dp)[None], tensions[None], positions[None], wrenches,
                     want_parameters=False)[0]
    em = model_terms(pset, robot, (pose - dp)[None], tensions[None], positions[None], wrenches,
                     want_parameters=False)[0]
    np.testing.assert_allclose(Jx[0, :, 4], (ep - em)[0] / (2 * h), rtol=1e-5, atol=1e-6)


def test_physical_residuals_are_the_models(robot):
    pset = ParameterSet(robot)
    model = KinetostaticModel(robot)
    pose, tensions, positions = _sample(robot)
    e = model_terms(pset, robot, pose[None], tensions[None], positions[None])[0][0]
    lengths = robot.undeformed_lengths_from_positions(positions)
    length_res, wrench_res = model.split_residuals(model.residuals(pose, tensions, lengths))
    np.testing.assert_allclose(e[:robot.num_cables], length_res, atol=1e-14)
    np.testing.assert_allclose(e[robot.num_cables:], wrench_res, atol=1e-10)


def test_normalized_jacobian_matches_central_differences(robot):
    names = parameter_names(robot, ALL_KINDS)
    model = KinetostaticModel(robot)
    pose, tensions, positions = _sample(robot)
    lengths = robot.undeformed_lengths_from_positions(positions)
    J = residual_parameter_jacobian(model, names, pose, tensions, lengths)
    pset = ParameterSet(robot, names)
    theta = pset.vector(robot)
    for j, name in enumerate(names):
        h = 1e-6 * max(1.0, abs(theta[j]))
        out = []
        for sign in (1, -1):
            t = theta.copy()
            t[j] += sign * h
            rob = pset.robot(t)
            # the encoder positions are the data: lengths follow the perturbed offsets/gains
            out.append(KinetostaticModel(rob).residuals(
                pose, tensions, rob.undeformed_lengths_from_positions(positions)))
        fd = (out[0] - out[1]) / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, rtol=1e-5, atol=1e-7 * max(1, abs(fd).max()),
                                   err_msg=name)


def test_finite_difference_fallback_agrees_with_the_analytic_jacobian(robot):
    # without pulleys the two paths of model_terms must agree
    pset = ParameterSet(robot, parameter_names(robot, ALL_KINDS))
    pose, tensions, positions = _sample(robot)
    analytic = model_terms(pset, robot, pose[None], tensions[None], positions[None])[2]
    numeric = model_terms(pset, robot, pose[None], tensions[None], positions[None],
                          finite_differences=True)[2]
    np.testing.assert_allclose(numeric, analytic, rtol=1e-5, atol=1e-6)
    assert not has_pulleys(robot)


def test_pulley_robot_parameter_jacobian_matches_differences_of_the_model():
    """
    A swivel-pulley robot's parameter Jacobian (the path model_terms takes by default).

    Truth: central differences of KinetostaticModel.residuals of perturbed robots
    (the pulley geometry included), not of model_terms. The straight-cable formulas
    differ from it by far more than the tolerance (7 of 10 rows of cable_1's exit
    point). The pulley path is analytic too; its radius and axis kinds are checked
    against differences of the compiled kernel below.
    """
    robot = load_robot(packaged_robot_path('craft_like_4c_pulley'))
    assert has_pulleys(robot)
    names = parameter_names(robot, ALL_KINDS)
    model = KinetostaticModel(robot)
    pose = np.array([0.3, -0.2, 1.2, 0.04, -0.03, 0.1])
    tensions = np.array([20.0, 25.0, 22.0, 18.0])
    lengths = model.elongated_lengths(pose) * 0.999
    J = residual_parameter_jacobian(model, names, pose, tensions, lengths)
    pset = ParameterSet(robot, names)
    theta = pset.vector(robot)
    positions = robot.positions_from_undeformed_lengths(lengths)
    fd = np.empty_like(J)
    for j in range(len(names)):
        h = 1e-6 * max(1.0, abs(theta[j]))
        out = []
        for sign in (1, -1):
            t = theta.copy()
            t[j] += sign * h
            rob = pset.robot(t)
            out.append(KinetostaticModel(rob).residuals(
                pose, tensions, rob.undeformed_lengths_from_positions(positions)))
        fd[:, j] = (out[0] - out[1]) / (2 * h)
    scale = np.abs(fd).max(axis=0)
    for j, name in enumerate(names):
        np.testing.assert_allclose(J[:, j], fd[:, j], rtol=1e-5,
                                   atol=1e-6 * max(1.0, scale[j]), err_msg=name)


@pytest.mark.parametrize('name', ['craft_like_4c_pulley', 'mixed_pulley_4c'])
def test_pulley_robot_parameter_jacobian_is_analytic_and_matches_differences(name):
    # every kind of a robot with swivel pulleys, radius and axis included, the axes moved off
    # the chart's origin; the reference is central differences of the compiled kernel
    base = load_robot(packaged_robot_path(name))
    kinds = [k for k in KNOWN_KINDS if k != 'imu_orientation']
    pset = ParameterSet(base, parameter_names(base, kinds))
    assert sum(k == 'pulley_radius' for k in pset.kinds) == int((base.pulley_radius > 0).sum())
    theta = pset.vector(base)
    for j, kind in enumerate(pset.kinds):
        if kind == 'pulley_axis':
            theta[j] = 0.03 * (j % 3 - 1)
    robot = pset.robot(theta)
    np.testing.assert_allclose(np.linalg.norm(robot.pulley_axis, axis=1), 1.0)
    pose, tensions, positions = _sample(robot)
    analytic = model_terms(pset, robot, pose[None], tensions[None], positions[None])[2]
    numeric = model_terms(pset, robot, pose[None], tensions[None], positions[None],
                          finite_differences=True)[2]
    assert np.abs(analytic[0, :, [j for j, k in enumerate(pset.kinds)
                                  if k in PULLEY_KINDS]]).max() > 1e-3   # they do enter
    for j, pname in enumerate(pset.names):
        np.testing.assert_allclose(analytic[0, :, j], numeric[0, :, j], rtol=1e-5,
                                   atol=1e-7 * max(1.0, np.abs(numeric[0, :, j]).max()),
                                   err_msg=pname)


def test_new_kinds_round_trip_and_name_what_is_missing():
    base = load_robot(packaged_robot_path('mixed_pulley_4c'))
    pset = ParameterSet(base, parameter_names(base, ['pulley_radius', 'pulley_axis',
                                                     'load_cell_gain', 'load_cell_offset']))
    assert 'cables.cable_4.pulley_radius' not in pset.names      # cable_4 runs straight
    theta = pset.vector(base) + 1e-3 * (1 + np.arange(len(pset)))
    again = pset.robot(theta)
    np.testing.assert_allclose(pset.vector(again), theta, rtol=0, atol=1e-14)
    assert not again.load_cell_gain.flags.writeable
    with pytest.raises(ParameterError, match='cable_4.*has no pulley'):
        ParameterSet(base, ['cables.cable_4.pulley_radius'])
    with pytest.raises(ParameterError, match='no imu'):
        parameter_names(base, ['imu_orientation'])
