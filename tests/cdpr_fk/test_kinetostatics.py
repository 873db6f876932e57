"""The geometrico-static model against closed forms and finite differences."""
import math

import numpy as np
import pytest

from cdpr_fk.kinetostatics import KinetostaticModel, angular_velocity_map, rotation_and_derivatives, rotation_matrix
from cdpr_fk.robot import load_robot, packaged_robot_path, robot_from_dict

ROBOTS = ["craft_like_4c", "asymmetric_3c", "craft_8c"]


def model(name, mu=50.0):
    return KinetostaticModel(load_robot(packaged_robot_path(name)), mu=mu)


def rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def test_rotation_is_rz_ry_rx_and_derivatives_match_fd():
    angles = np.array([0.3, -0.4, 1.2])
    R, dR = rotation_and_derivatives(angles)
    assert R == pytest.approx(rz(1.2) @ ry(-0.4) @ rx(0.3), abs=1e-15)
    assert R @ R.T == pytest.approx(np.eye(3), abs=1e-15)
    h = 1e-7
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        assert dR[k] == pytest.approx((rotation_matrix(angles + d) - rotation_matrix(angles - d)) / (2 * h), abs=1e-8)
    # omega = E angle_rates: skew(omega) = dR/dt R^T
    rates = np.array([0.7, -0.2, 0.5])
    omega = angular_velocity_map(angles) @ rates
    skew = np.einsum("kab,k->ab", dR, rates) @ R.T
    assert np.array([skew[2, 1], skew[0, 2], skew[1, 0]]) == pytest.approx(omega, abs=1e-14)


@pytest.mark.parametrize("name", ROBOTS)
def test_inverse_kinematics_closed_form(name):
    mdl = model(name)
    pose = np.array([0.2, -0.1, 1.1, 0.0, 0.0, 0.0])
    expected = np.linalg.norm(pose[:3] + mdl.anchor_points - mdl.exit_points, axis=1)
    assert mdl.elongated_lengths(pose) == pytest.approx(expected, abs=1e-14)
    # rotated platform: l_i = |p + R b_i - a_i| (eq. 7)
    pose[3:] = [0.1, -0.05, 0.7]
    R = rz(0.7) @ ry(-0.05) @ rx(0.1)
    expected = np.linalg.norm(pose[:3] + mdl.anchor_points @ R.T - mdl.exit_points, axis=1)
    assert mdl.elongated_lengths(pose) == pytest.approx(expected, abs=1e-14)


def single_vertical_cable(mass=3.0, height=3.0):
    return KinetostaticModel(robot_from_dict({
        "robot": {"name": "one", "base_frame": "b", "platform_frame": "p"},
        "platform": {"mass": mass, "characteristic_length": 0.1},
        "cable_properties": {"elastic_modulus": 2.0e11, "diameter": 1.0e-3, "tension_min": 0.0,
                             "tension_max": 1000.0},
        "cables": [{"name": "c", "joint": "j", "exit_point": [0.0, 0.0, height],
                    "anchor_point": [0.0, 0.0, 0.0]}]}))


def test_single_vertical_cable_closed_form():
    mdl = single_vertical_cable()
    weight = 3.0 * 9.81
    ea = 2.0e11 * math.pi * 1e-6 / 4
    undeformed = 2.0
    # hanging: tension = weight, elongation = t l_a / (E A) (eq. 2)
    elongated = undeformed * (1 + weight / ea)
    pose = np.array([0.0, 0.0, 3.0 - elongated, 0.0, 0.0, 0.0])
    assert mdl.elongated_lengths(pose) == pytest.approx([elongated], abs=1e-15)
    assert mdl.undeformed_lengths(pose, [weight]) == pytest.approx([undeformed], abs=1e-15)
    assert mdl.elastic_tensions(pose, [undeformed]) == pytest.approx([weight], rel=1e-9)
    assert mdl.loss(pose, [weight], [undeformed]) == pytest.approx(0.0, abs=1e-28)
    assert mdl.wrench_matrix(pose)[:, 0] == pytest.approx([0, 0, -1, 0, 0, 0])
    # 1 mm too long a cable: length residual -1 mm, and the loss is (1e-3 / r)^2
    assert mdl.loss(pose, [weight], [undeformed + 1e-3]) == pytest.approx((1e-3 / 0.1) ** 2, rel=1e-9)


def test_symmetric_pose_gives_equal_tensions():
    mdl = model("craft_like_4c")
    pose = np.array([0.0, 0.0, 1.2, 0.0, 0.0, 0.0])
    W = mdl.wrench_matrix(pose)
    # By symmetry all four cables carry weight / (4 cos(angle to vertical)).
    v = pose[:3] + mdl.anchor_points - mdl.exit_points
    cos_vertical = -v[:, 2] / np.linalg.norm(v, axis=1)
    t = np.full(4, mdl.weight / 4 / cos_vertical[0])
    assert np.allclose(cos_vertical, cos_vertical[0])
    assert W @ t == pytest.approx(mdl.normalized_wrench(mdl.gravity_wrench()), abs=1e-12)
    assert mdl.residuals(pose, t, mdl.undeformed_lengths(pose, t))[4:] == pytest.approx(np.zeros(6), abs=1e-14)


def independent_loss(mdl, pose, t, lengths_hat, wrench):
    """Eq. (10) written from the paper with numpy only (independent of the kernel)."""
    R = rz(pose[5]) @ ry(pose[4]) @ rx(pose[3])
    rb = mdl.anchor_points @ R.T
    v = pose[:3] + rb - mdl.exit_points
    lengths = np.linalg.norm(v, axis=1)
    u = v / lengths[:, None]
    W = np.vstack([u.T, np.cross(rb, u).T / mdl.r])
    ea = mdl.robot.elastic_modulus * math.pi * mdl.robot.diameter**2 / 4
    xi = lengths / (1 + t / ea)
    we = np.concatenate([wrench[:3], wrench[3:] / mdl.r])
    return (np.sum((lengths_hat - xi) ** 2) / mdl.r**2
            + mdl.mu * (np.linalg.norm(-W @ t + we) / (mdl.robot.mass * 9.81)) ** 2)


@pytest.mark.parametrize("name", ROBOTS)
def test_loss_is_equation_10(name):
    mdl = model(name, mu=37.0)
    rng = np.random.default_rng(1)
    m = mdl.num_cables
    pose = np.array([0.3, -0.2, 1.0, 0.05, -0.08, 0.4])
    t = rng.uniform(5, 40, m)
    lengths_hat = rng.uniform(1.5, 3.0, m)
    wrench = np.array([1.0, -2.0, -60.0, 0.4, -0.3, 0.2])
    assert mdl.loss(pose, t, lengths_hat, wrench) == pytest.approx(
        independent_loss(mdl, pose, t, lengths_hat, wrench), rel=1e-12)
    assert mdl.wrench_matrix(pose) @ t == pytest.approx(
        mdl.normalized_wrench(wrench) - mdl.residuals(pose, t, lengths_hat, wrench)[m:] / mdl.wrench_scale)


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("wrench", [None, np.array([3.0, -1.0, -70.0, 0.5, 0.2, -0.3])])
def test_jacobian_matches_finite_differences(name, wrench):
    mdl = model(name)
    rng = np.random.default_rng(2)
    m = mdl.num_cables
    for _ in range(3):
        pose = np.concatenate([rng.uniform(-0.4, 0.4, 2), rng.uniform(0.6, 1.6, 1), rng.uniform(-0.5, 0.5, 3)])
        t = rng.uniform(2, 60, m)
        la = rng.uniform(1.5, 3.5, m)
        r, J = mdl.residuals_and_jacobian(pose, t, la, wrench)
        assert r == pytest.approx(mdl.residuals(pose, t, la, wrench), abs=0)
        y = np.concatenate([pose, t])
        J_fd = np.empty_like(J)
        for k in range(len(y)):
            step = 1e-6 * max(1.0, abs(y[k]))
            d = np.zeros(len(y))
            d[k] = step
            J_fd[:, k] = (mdl.residuals((y + d)[:6], (y + d)[6:], la, wrench)
                          - mdl.residuals((y - d)[:6], (y - d)[6:], la, wrench)) / (2 * step)
        assert np.abs(J - J_fd).max() <= 1e-7 * max(1.0, np.abs(J).max())


def test_centre_of_mass_torque_depends_on_orientation():
    mdl = model("asymmetric_3c")
    assert mdl.has_com_offset
    pose = np.array([0.0, 0.0, 1.0, 0.2, -0.1, 0.3])
    R = rz(0.3) @ ry(-0.1) @ rx(0.2)
    expected_torque = np.cross(R @ mdl.robot.center_of_mass, [0, 0, -mdl.weight])
    assert mdl.gravity_wrench(pose) == pytest.approx(np.concatenate([[0, 0, -mdl.weight], expected_torque]))
    t = np.array([10.0, 12.0, 9.0])
    la = np.array([2.0, 2.5, 2.2])
    # wrench=None (pose-dependent gravity) equals the explicit wrench at that pose
    assert mdl.residuals(pose, t, la, None) == pytest.approx(mdl.residuals(pose, t, la, mdl.gravity_wrench(pose)), abs=1e-14)


@pytest.mark.parametrize("name", ["craft_like_4c", "asymmetric_3c"])
def test_energy_gradient_matches_fd_and_vanishes_at_equilibrium(name):
    from cdpr_fk.simulation import gravity_equilibrium
    mdl = model(name)
    pose, t = gravity_equilibrium(mdl, np.array([0.1, 0.05, 1.2, 0.0, 0.0, 0.02]))
    la = mdl.undeformed_lengths(pose, t)
    # at an equilibrium of W t = w_e with l_a from eq. 3, the energy is stationary
    g0 = mdl.energy_gradient(pose, la)
    assert np.abs(g0).max() < 1e-7 * mdl.weight
    probe = pose + np.array([0.003, -0.002, 0.001, 0.01, -0.02, 0.015])
    g = mdl.energy_gradient(probe, la)
    h = 1e-7
    g_fd = np.array([(mdl.potential_energy(probe + h * e, la) - mdl.potential_energy(probe - h * e, la)) / (2 * h)
                     for e in np.eye(6)])
    assert g == pytest.approx(g_fd, rel=1e-5, abs=1e-5)
    assert mdl.stability_eigenvalue(pose, la) > 0.0


def test_invalid_mu():
    with pytest.raises(ValueError, match="mu"):
        model("craft_like_4c", mu=-1.0)


def test_rotation_helpers_against_elementary_rotations():
    """cdpr_fk.rotation against Rz Ry Rx built from elementary rotations (independent form)."""
    from cdpr_fk import rotation

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    rng = np.random.default_rng(4)
    for angles in rng.uniform(-3.0, 3.0, (20, 3)):
        expected = rz(angles[2]) @ ry(angles[1]) @ rx(angles[0])
        np.testing.assert_allclose(rotation.rotation_matrix(angles), expected, atol=1e-15)
        R, dR = rotation.rotation_and_derivatives(angles)
        np.testing.assert_allclose(R, expected, atol=1e-15)
        h = 1e-6
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            fd = (rz((angles + d)[2]) @ ry((angles + d)[1]) @ rx((angles + d)[0])
                  - rz((angles - d)[2]) @ ry((angles - d)[1]) @ rx((angles - d)[0])) / (2 * h)
            np.testing.assert_allclose(dR[k], fd, atol=1e-9)
        # omega from skew(omega) = dR/dt R^T for angle rates `rates`
        rates = rng.normal(size=3)
        skew = sum(dR[k] * rates[k] for k in range(3)) @ R.T
        omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        np.testing.assert_allclose(rotation.angular_velocity_map(angles) @ rates, omega,
                                   atol=1e-13)
