"""
The packaged UNIBO-like robot (uacdpr_like_4c.yaml): its stated geometry, stable working poses.

Stability is checked twice: by the energy Hessian's smallest eigenvalue (the
model's own test) and, independently, by the potential energy itself, which
must rise for every small displacement of the pose at the same lengths.
"""
from cdpr_fk import simulation as sim
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.solver_base import initial_tensions
from cdpr_fk.solvers import newton_solve
import numpy as np
import pytest

#: Corners and centre of the working box of the recordings (docs/uacdpr.md), [x, y, z] m.
WORKING = [(x, y, z) for z in (1.05, 1.30) for x, y in
           ((0.0, 0.0), (0.35, 0.35), (-0.35, 0.35), (0.35, -0.35), (0.0, -0.35))]


@pytest.fixture(scope='module')
def model():
    return KinetostaticModel(load_robot(packaged_robot_path('uacdpr_like_4c')))


def test_robot_file_states_the_assumed_geometry(model):
    robot = model.robot
    a = robot.exit_points
    assert robot.num_cables == 4 and robot.mass == 13.0
    np.testing.assert_allclose(robot.center_of_mass, [0.0, 0.0, 0.17])
    np.testing.assert_allclose(np.ptp(a, axis=0), [2.1, 2.3, 0.0])   # 2.1 x 2.3 m frame
    np.testing.assert_allclose(a[:, 2], 1.84)
    np.testing.assert_allclose(robot.pulley_radius, 0.030)
    np.testing.assert_allclose(robot.pulley_axis, np.tile([0.0, 0.0, -1.0], (4, 1)))
    assert np.all(robot.anchor_points[:, 2] > robot.center_of_mass[2])  # hangs from above
    np.testing.assert_array_equal(robot.load_cell_gain, 1.0)
    np.testing.assert_array_equal(robot.load_cell_offset, 0.0)
    assert robot.imu.frame_id == 'inclinometer_link'


@pytest.mark.parametrize('xyz', WORKING, ids=[f'{x}_{y}_{z}' for x, y, z in WORKING])
def test_working_poses_are_stable_equilibria_with_nearly_flat_cables(model, xyz):
    centre = model.exit_points[:, :2].mean(axis=0)
    pose, t = sim.gravity_equilibrium(model, [centre[0] + xyz[0], centre[1] + xyz[1], xyz[2],
                                              0.0, 0.0, 0.0])
    robot = model.robot
    assert np.all(t >= robot.tension_min) and np.all(t <= robot.tension_max)
    assert np.degrees(np.abs(pose[3:5])).max() < 15.0           # upright, a few deg of tilt
    below_horizontal = np.degrees(np.arcsin(-model.cable_geometry(pose)[2][:, 2]))
    assert below_horizontal.min() > 5.0 and below_horizontal.max() < 30.0
    la = model.undeformed_lengths(pose, t)
    assert model.stability_eigenvalue(pose, la) > 0.0
    # independent of the Hessian: the energy rises for any small displacement (1 mm, 1 mrad)
    e0 = model.potential_energy(pose, la)
    rng = np.random.default_rng(7)
    for d in rng.standard_normal((40, 6)):
        d *= 1e-3 / np.linalg.norm(d)
        assert model.potential_energy(pose + d, la) > e0


def test_an_unstable_upside_down_equilibrium_exists_for_working_lengths(model):
    # what the real robot's FK ran into: the same four lengths also hold the platform
    # upside down (P above the anchors), an unstable equilibrium with every cable taut
    pose, t = sim.gravity_equilibrium(model, [0.0, 0.0, 1.2, 0.0, 0.0, 0.0])
    la = model.undeformed_lengths(pose, t)
    start = pose.copy()
    start[4] = np.pi
    y, r, _ = newton_solve(model, la, None, start, initial_tensions(model, start, None))
    assert r @ r < 1e-20 and np.all(y[6:] > 0.0)
    assert np.cos(y[3]) * np.cos(y[4]) < 0.0                      # platform z axis down
    assert model.stability_eigenvalue(y[:6], la) < 0.0
