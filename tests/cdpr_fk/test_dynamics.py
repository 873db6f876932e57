"""
The rigid-body model (cdpr_fk.dynamics) against independent truth.

* Newton-Euler: a rigid body made of point masses, whose total force and
  moment about P must equal the sum of m_k a_k and of rho_k x m_k a_k built
  from the kernel's accelerations (gyroscopic and centre-of-mass terms
  included), with the cable forces computed in numpy from the kinetostatic
  geometry and the Kelvin-Voigt law written out again here;
* the mass matrix against the point masses' kinetic energy;
* the analytic derivatives against central finite differences, on a straight
  robot with an off-P centre of mass and a full inertia tensor, on a
  swivel-pulley robot, and with a slack cable;
* the static limit: at the static equilibrium the accelerations vanish;
* the helpers it adds: the angle rates E^-1 omega, one cable's geometry.
"""
import dataclasses

import numpy as np
import pytest

from cdpr_fk.dynamics import body_parameters, NoInertia, RigidBodyModel
from cdpr_fk.kinetostatics import cable_state_into, KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.rotation import angular_velocity_map, euler_rates_into, rotation_matrix
from cdpr_fk.simulation import gravity_equilibrium


def point_masses(seed=0):
    """A rigid body of 7 point masses (platform frame): masses, positions; its m, c, I."""
    rng = np.random.default_rng(seed)
    masses = rng.uniform(0.5, 1.5, 7)
    points = rng.uniform(-0.15, 0.15, (7, 3))
    mass = masses.sum()
    points += np.array([0.004, -0.006, -0.02]) - masses @ points / mass
    com = masses @ points / mass
    rel = points - com
    inertia = sum(mk * (r @ r * np.eye(3) - np.outer(r, r)) for mk, r in zip(masses, rel))
    return masses, points, mass, com, inertia


def with_body(name, seed=0, damping=5.0):
    """A packaged robot given the point-mass body (off-P centre of mass, full inertia)."""
    _, _, mass, com, inertia = point_masses(seed)
    robot = load_robot(packaged_robot_path(name))
    m = robot.num_cables
    return dataclasses.replace(robot, mass=mass, center_of_mass=com, inertia=inertia,
                               damping=np.linspace(damping, 2 * damping, m))


@pytest.fixture(scope='module')
def straight():
    return RigidBodyModel(with_body('craft_like_4c'))


@pytest.fixture(scope='module')
def pulley():
    return RigidBodyModel(with_body('craft_like_4c_pulley', seed=1))


def equilibrium(model, z=1.0):
    centre = model.params[:-1, :2].mean(axis=0)
    pose, t = gravity_equilibrium(model.kinetostatics, np.array([*centre, z, 0.0, 0.0, 0.02]))
    return pose, model.kinetostatics.undeformed_lengths(pose, t)


def moving_state(model, seed=3, slack=None):
    """A state near equilibrium with a twist, lengths; cable ``slack`` made 2 % too long."""
    rng = np.random.default_rng(seed)
    pose, la = equilibrium(model)
    pose = pose + rng.normal(0.0, [1e-3, 1e-3, 5e-4, 0.02, 0.02, 0.02])
    twist = rng.normal(0.0, [0.1, 0.1, 0.05, 0.4, 0.4, 0.3])
    la = la * (1.0 + rng.normal(0.0, 5e-5, la.shape))
    if slack is not None:
        la[slack] *= 1.02
    return pose, twist, la


def numpy_cable_forces(model, pose, twist, la):
    """Force on the platform at each B_i (m, 3) and B_i (m, 3): numpy, from kinetostatics."""
    km = model.kinetostatics
    geometry = km.pulley_geometry(pose)
    R = rotation_matrix(pose[3:6])
    rb = km.anchor_points @ R.T
    u, length = geometry['directions'], geometry['lengths']
    vb = twist[:3] + np.cross(twist[3:6], rb)
    rate = np.einsum('ij,ij->i', u, vb)
    t = np.maximum(0.0, (km.axial_stiffness * (length - la) + model.damping * rate) / la)
    return -t[:, None] * u, rb, t


@pytest.mark.parametrize('fixture', ['straight', 'pulley'])
@pytest.mark.parametrize('slack', [None, 2])
def test_newton_euler_of_a_body_of_point_masses(request, fixture, slack):
    model = request.getfixturevalue(fixture)
    masses, points, mass, com, _ = point_masses(0 if fixture == 'straight' else 1)
    pose, twist, la = moving_state(model, slack=slack)
    result = model.accelerations(pose, twist, la)
    a_p, alpha = result.accelerations[:3], result.accelerations[3:]
    forces, rb, t = numpy_cable_forces(model, pose, twist, la)
    np.testing.assert_allclose(result.tensions, t, rtol=1e-12, atol=1e-9)
    if slack is not None:
        assert t[slack] == 0.0 and result.tensions[slack] == 0.0
    R = rotation_matrix(pose[3:6])
    omega = twist[3:]
    rho = (points - 0.0) @ R.T                           # from P, base frame
    acc_k = a_p + np.cross(alpha, rho) + np.cross(omega, np.cross(omega, rho))
    g = np.array([0.0, 0.0, -model.robot.gravity])
    force = forces.sum(axis=0) + mass * g
    moment = np.cross(rb, forces).sum(axis=0) + np.cross(rho, masses[:, None] * g).sum(axis=0)
    np.testing.assert_allclose((masses[:, None] * acc_k).sum(axis=0), force, atol=1e-9)
    np.testing.assert_allclose(np.cross(rho, masses[:, None] * acc_k).sum(axis=0), moment,
                               atol=1e-9)


def test_mass_matrix_gives_the_kinetic_energy_of_the_point_masses(straight):
    masses, points, _, _, _ = point_masses(0)
    rng = np.random.default_rng(4)
    for _ in range(5):
        pose, twist = rng.normal(0, 0.5, 6), rng.normal(0, 1.0, 6)
        M = straight.mass_matrix(pose)
        rho = points @ rotation_matrix(pose[3:6]).T
        v = twist[:3] + np.cross(twist[3:], rho)
        energy = 0.5 * np.sum(masses * np.einsum('ij,ij->i', v, v))
        assert 0.5 * twist @ M @ twist == pytest.approx(energy, rel=1e-12)
        assert straight.kinetic_energy(pose, twist) == pytest.approx(energy, rel=1e-12)
        np.testing.assert_allclose(M, M.T, atol=1e-15)
        assert np.linalg.eigvalsh(M)[0] > 0


def test_accelerations_solve_the_mass_matrix_equation(straight):
    pose, twist, la = moving_state(straight)
    acc = straight.accelerations(pose, twist, la).accelerations.copy()
    # the same right-hand side with zero twist (no bias, no damping): M acc = wrench
    rest = straight.accelerations(pose, np.zeros(6), la).accelerations.copy()
    forces, rb, _ = numpy_cable_forces(straight, pose, np.zeros(6), la)
    R = rotation_matrix(pose[3:6])
    c = R @ straight.robot.center_of_mass
    w = straight.mass * np.array([0.0, 0.0, -straight.robot.gravity])
    wrench = np.concatenate([forces.sum(0) + w, np.cross(rb, forces).sum(0) + np.cross(c, w)])
    np.testing.assert_allclose(straight.mass_matrix(pose) @ rest, wrench, atol=1e-9)
    assert not np.allclose(acc, rest)


def fd_check(model, pose, twist, la, h=1e-6):
    """Return analytic and central-difference d[xdot, tensions]/d[state, l_a]."""
    x = np.concatenate([pose, twist])
    _, A, dT = (a.copy() for a in model.state_derivative(x, la, jacobian=True))
    z = np.concatenate([x, la])
    A_fd, T_fd = np.empty_like(A), np.empty_like(dT)
    for k in range(z.size):
        cols = []
        for sign in (1.0, -1.0):
            zk = z.copy()
            zk[k] += sign * h
            xdot = model.state_derivative(zk[:12], zk[12:]).copy()
            cols.append((xdot, model.accelerations(zk[:6], zk[6:12], zk[12:]).tensions.copy()))
        A_fd[:, k] = (cols[0][0] - cols[1][0]) / (2 * h)
        T_fd[:, k] = (cols[0][1] - cols[1][1]) / (2 * h)
    return A, A_fd, dT, T_fd


@pytest.mark.parametrize('fixture', ['straight', 'pulley'])
@pytest.mark.parametrize('slack', [None, 1])
def test_derivatives_against_finite_differences(request, fixture, slack):
    model = request.getfixturevalue(fixture)
    pose, twist, la = moving_state(model, seed=5, slack=slack)
    A, A_fd, dT, T_fd = fd_check(model, pose, twist, la)
    scale = np.abs(A_fd).max(axis=1, keepdims=True) + 1.0
    np.testing.assert_allclose(A / scale, A_fd / scale, atol=2e-9)
    t_scale = np.abs(T_fd).max(axis=1, keepdims=True) + 1.0
    np.testing.assert_allclose(dT / t_scale, T_fd / t_scale, atol=2e-9)
    if slack is not None:
        assert np.all(dT[slack] == 0.0) and np.all(A[6:, 12 + slack] == 0.0)
    else:
        assert np.all(model.accelerations(pose, twist, la).tensions > 0.0)


def test_accelerations_vanish_at_the_static_equilibrium(straight, pulley):
    for model in (straight, pulley):
        pose, la = equilibrium(model)
        result = model.accelerations(pose, np.zeros(6), la)
        np.testing.assert_allclose(result.accelerations, 0.0, atol=1e-9)
        # at rest, damping plays no part: the static model's elastic law
        np.testing.assert_allclose(result.tensions,
                                   model.kinetostatics.elastic_tensions(pose, la), rtol=1e-12)


def test_damping_adds_d_dl_dt_over_la(straight):
    """dL/dt by a finite difference of the kinetostatic lengths along the motion."""
    pose, twist, la = moving_state(straight, seed=7)
    h = 1e-6
    E = angular_velocity_map(pose[3:6])
    pose_rate = np.concatenate([twist[:3], np.linalg.solve(E, twist[3:])])
    km = straight.kinetostatics
    rate = (km.elongated_lengths(pose + h * pose_rate)
            - km.elongated_lengths(pose - h * pose_rate)) / (2 * h)
    t = straight.accelerations(pose, twist, la).tensions
    np.testing.assert_allclose(t, km.elastic_tensions(pose, la) + straight.damping * rate / la,
                               rtol=1e-8)
    np.testing.assert_allclose(straight.cable_rates(pose, twist), rate, rtol=1e-8)


def test_euler_rates_invert_the_angular_velocity_map():
    rng = np.random.default_rng(8)
    rates, E_inv, d_rates = np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    for _ in range(10):
        angles, omega = rng.uniform(-1.2, 1.2, 3), rng.normal(size=3)
        euler_rates_into(angles, omega, rates, E_inv, d_rates)
        E = angular_velocity_map(angles)
        np.testing.assert_allclose(E @ rates, omega, atol=1e-13)
        np.testing.assert_allclose(E_inv @ E, np.eye(3), atol=1e-13)
        analytic = d_rates.copy()
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1e-6
            fd = (np.linalg.solve(angular_velocity_map(angles + d), omega)
                  - np.linalg.solve(angular_velocity_map(angles - d), omega)) / 2e-6
            np.testing.assert_allclose(analytic[:, k], fd, atol=1e-8)


@pytest.mark.parametrize('name', ['craft_like_4c', 'craft_like_4c_pulley', 'mixed_pulley_4c'])
def test_cable_state_is_the_kinetostatic_geometry(name):
    model = KinetostaticModel(load_robot(packaged_robot_path(name)))
    pose = np.array([*model.exit_points[:, :2].mean(axis=0), 1.1, 0.05, -0.04, 0.2])
    geometry = model.pulley_geometry(pose)
    R = rotation_matrix(pose[3:6])
    rb, u, nv = np.empty(3), np.empty(3), np.empty(3)
    for i in range(model.num_cables):
        bad, length, free, _ = cable_state_into(pose, R, model.params, i, rb, u, nv)
        assert not bad
        np.testing.assert_allclose(rb, R @ model.anchor_points[i], atol=1e-15)
        np.testing.assert_allclose(u, geometry['directions'][i], atol=1e-14)
        assert length == pytest.approx(geometry['lengths'][i], abs=1e-14)
        assert free == pytest.approx(geometry['free_lengths'][i], abs=1e-14)


def test_a_robot_without_inertia_is_refused_by_name():
    with pytest.raises(NoInertia, match='platform.inertia'):
        body_parameters(load_robot(packaged_robot_path('craft_like_4c')))
    assert load_robot(packaged_robot_path('craft_like_4c_dynamic')).has_inertia


def test_imu_measurement_jacobian_chains_the_accelerations():
    model = RigidBodyModel(load_robot(packaged_robot_path('craft_like_4c_dynamic')))
    pose, twist, la = moving_state(model, seed=9)
    x = np.concatenate([pose, twist])
    _, J = model.imu_measurement(x, la, jacobian=True)
    z, h = np.concatenate([x, la]), 1e-6
    for k in range(z.size):
        d = np.zeros(z.size)
        d[k] = h
        fd = (model.imu_measurement((z + d)[:12], (z + d)[12:])
              - model.imu_measurement((z - d)[:12], (z - d)[12:])) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, atol=2e-6 * (1 + np.abs(fd).max()))
