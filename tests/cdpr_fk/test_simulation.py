"""Ground-truth generation: the inverse geometrico-static problem and paths."""
import numpy as np
import pytest

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import (InfeasiblePose, densify, gravity_equilibrium, prescribed_coordinates,
                                simulate_path, spiral_path)


def model(name):
    return KinetostaticModel(load_robot(packaged_robot_path(name)))


@pytest.mark.parametrize("name", ["craft_like_4c", "asymmetric_3c", "craft_8c"])
def test_gravity_equilibrium_keeps_prescribed_coordinates_and_balances(name):
    mdl = model(name)
    guess = np.array([0.05, -0.04, 1.1, 0.0, 0.0, 0.0]) + np.r_[mdl.exit_points[:, :2].mean(0), 0, 0, 0, 0]
    pose, t = gravity_equilibrium(mdl, guess)
    fixed = list(prescribed_coordinates(mdl.num_cables))
    assert pose[fixed] == pytest.approx(guess[fixed], abs=0)
    # independent check: W t equals the weight's wrench (force and CoM torque)
    assert mdl.wrench_matrix(pose) @ t == pytest.approx(
        mdl.normalized_wrench(mdl.gravity_wrench(pose)), abs=1e-9)
    assert np.all(t > 0)


def test_infeasible_yaw_is_reported():
    # a quarter turn of yaw cannot be held by four positive tensions
    with pytest.raises(InfeasiblePose, match="no (gravity|taut) equilibrium"):
        gravity_equilibrium(model("craft_like_4c"), np.array([0.0, 0.0, 1.2, 0.0, 0.0, 0.6]))


def test_spiral_ground_truth_is_feasible_and_stable():
    mdl = model("craft_like_4c")
    path = simulate_path(mdl, spiral_path(mdl, n=50))
    assert len(path) == 50 and path.valid.all()
    assert path.tensions.min() >= mdl.robot.tension_min[0] and path.tensions.max() <= mdl.robot.tension_max[0]
    # undeformed lengths are the IK of the truth through eq. 3
    for k in (0, 25, 49):
        assert mdl.undeformed_lengths(path.poses[k], path.tensions[k]) == pytest.approx(
            path.undeformed_lengths[k], abs=1e-15)
    # the spiral's centre is under the exit points' centroid and it climbs
    assert path.poses[:, :2].mean(0) == pytest.approx(mdl.exit_points[:, :2].mean(0), abs=0.05)
    assert np.all(np.diff(path.poses[:, 2]) > 0)


def test_fixed_tension_protocol_wrench_is_W_t():
    mdl = model("craft_like_4c")
    wps = spiral_path(mdl, n=10)
    tensions = np.array([20.0, 22.0, 19.0, 21.0])
    path = simulate_path(mdl, wps, protocol="fixed_tension", tensions=tensions)
    assert np.all(path.tensions == tensions)
    assert path.poses == pytest.approx(wps)
    for k in range(10):
        assert mdl.normalized_wrench(path.wrenches[k]) == pytest.approx(mdl.wrench_matrix(wps[k]) @ tensions)
    with pytest.raises(ValueError, match="shape"):
        simulate_path(mdl, wps, protocol="fixed_tension", tensions=np.ones(3))
    with pytest.raises(ValueError, match="unknown protocol"):
        simulate_path(mdl, wps, protocol="magic")


def test_densify_spacing():
    wps = np.zeros((3, 6))
    wps[1, 0] = 1.0
    wps[2, :2] = [1.0, 1.0]
    dense = densify(wps, rate_hz=1000.0, speed=0.5)
    steps = np.linalg.norm(np.diff(dense[:, :3], axis=0), axis=1)
    assert steps.max() == pytest.approx(0.5e-3, rel=1e-9)
    assert dense[0] == pytest.approx(wps[0]) and dense[-1] == pytest.approx(wps[-1])
    assert len(dense) == 4001
