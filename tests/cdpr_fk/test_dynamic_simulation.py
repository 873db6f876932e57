"""
The dynamic simulator (cdpr_fk.dynamic_simulation) against independent truth.

Conservation laws (energy with D = 0; energy balance with the dissipated
power for D > 0), the static FK's equilibrium (a platform released there
stays), scipy's solve_ivp on the same equations with scipy's spline of the
same commands, finite differences of the simulated motion for the IMU, the
Kelvin-Voigt law with a slack cable written out in numpy, and the last-bit
robustness of the commands and of the integration.
"""
import dataclasses

import numpy as np
import pytest
from scipy.integrate import simpson, solve_ivp
from scipy.interpolate import CubicSpline

from cdpr_fk import dynamic_simulation as ds
from cdpr_fk.dynamics import RigidBodyModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.rotation import rotation_matrix
from cdpr_fk.sensors import mount_rotation
from cdpr_fk.simulation import gravity_equilibrium
from cdpr_fk.solvers import cold_start

ROBOT = load_robot(packaged_robot_path('craft_like_4c_dynamic'))
# an off-P centre of mass and a full inertia tensor exercise every term
SKEWED = dataclasses.replace(ROBOT, center_of_mass=np.array([0.003, -0.004, -0.015]),
                             inertia=np.array([[0.074, 0.004, -0.002], [0.004, 0.070, 0.003],
                                               [-0.002, 0.003, 0.098]]))


def model_with(damping, robot=SKEWED):
    return RigidBodyModel(dataclasses.replace(robot, damping=np.full(4, float(damping))))


def hold(la, t_end=20.0):
    """A constant length input."""
    return ds.LengthInput.from_samples([0.0, 0.5 * t_end, t_end], np.tile(la, (3, 1)))


def equilibrium(model):
    centre = model.params[:-1, :2].mean(axis=0)
    pose, t = gravity_equilibrium(model.kinetostatics, np.array([*centre, 1.0, 0.0, 0.0, 0.0]))
    return pose, model.kinetostatics.undeformed_lengths(pose, t)


def swinging(model, scale=1.0):
    pose, la = equilibrium(model)
    offset = scale * np.array([2e-3, -1e-3, 5e-4, 0.03, -0.02, 0.01])
    twist = scale * np.array([0.01, 0.02, 0.0, 0.2, -0.1, 0.05])
    return np.concatenate([pose + offset, twist]), pose, la


def energies(model, traj):
    return np.array([model.energy(x[:6], x[6:], la) for x, la in zip(traj.states, traj.lengths)])


def test_energy_is_conserved_without_damping():
    model = model_with(0.0)
    x0, pose, la = swinging(model)
    traj = ds.simulate(model, hold(la), x0, 10.0, rate=50.0, step=5e-4)
    assert not traj.slack_samples().any()
    E = energies(model, traj)
    motion = E[0] - model.kinetostatics.potential_energy(pose, la)   # above the rest state
    assert motion > 0.01
    drift = np.abs(E - E[0]).max() / motion
    assert drift <= 1e-6, drift


def test_energy_decays_by_the_dissipated_power():
    model = model_with(30.0)
    x0, _, la = swinging(model)
    traj = ds.simulate(model, hold(la), x0, 2.0, rate=2000.0, step=1e-4)
    E = energies(model, traj)
    assert np.all(np.diff(E) <= 1e-9 * abs(E[0]))
    power = np.array([model.dissipated_power(x[:6], x[6:], la) for x in traj.states])
    taut = ~traj.slack_samples()
    rates = np.array([model.cable_rates(x[:6], x[6:]) for x in traj.states])
    np.testing.assert_allclose(power[taut], (model.damping * rates**2 / la).sum(axis=1)[taut],
                               rtol=1e-9, atol=1e-12)
    dissipated = E[0] - E[-1]
    assert dissipated > 0.01
    assert simpson(power, x=traj.times) == pytest.approx(dissipated, rel=1e-6)


def test_released_at_the_static_fk_equilibrium_it_stays():
    model = model_with(6.0, ROBOT)
    _, la = equilibrium(model)
    fk = cold_start(model.kinetostatics, la * (1 + 1e-4))
    assert fk.acceptable
    traj = ds.simulate(model, hold(la * (1 + 1e-4)), np.concatenate([fk.pose, np.zeros(6)]),
                       3.0, rate=100.0)
    assert np.abs(traj.poses[:, :3] - fk.pose[:3]).max() <= 1e-9
    assert np.abs(traj.poses[:, 3:] - fk.pose[3:]).max() <= 1e-9


def test_rk4_against_scipy_solve_ivp():
    model = model_with(6.0)
    times = np.arange(0.0, 1.2001, 0.01)
    start = np.concatenate([model.params[:-1, :2].mean(axis=0), [1.0, 0.0, 0.0, 0.02]])
    waypoints = ds.path_waypoints(times, start, [ds.Move((0.05, -0.03, 0.02), 0.6, 0.1)])
    lengths, path = ds.static_commands(model, waypoints)
    x0 = ds.rest_state(model, lengths[0], path.poses[0])
    traj = ds.simulate(model, ds.LengthInput.from_samples(times, lengths), x0, 1.2, rate=100.0)
    spline = CubicSpline(times, lengths, bc_type='natural')
    sol = solve_ivp(lambda t, x: model.state_derivative(x, spline(t)).copy(), (0.0, 1.2), x0,
                    method='DOP853', t_eval=traj.times, rtol=1e-11, atol=1e-12)
    assert sol.success
    assert np.abs(sol.y.T[:, :3] - traj.poses[:, :3]).max() <= 1e-6
    assert np.abs(sol.y.T[:, 3:6] - traj.poses[:, 3:]).max() <= 1e-6
    assert np.abs(traj.poses[-1, :3] - traj.poses[0, :3]).max() > 0.02   # it did move


def test_imu_against_finite_differences_of_the_simulated_motion():
    model = model_with(6.0, ROBOT)
    x0, _, la = swinging(model, scale=3.0)
    traj = ds.simulate(model, hold(la), x0, 0.2, rate=10000.0, step=1e-4)
    h = traj.times[1] - traj.times[0]
    imu = ROBOT.imu
    Rm = mount_rotation(imu.orientation)
    R = np.array([rotation_matrix(p[3:]) for p in traj.poses])
    mount = traj.poses[:, :3] + R @ imu.position
    a_mount = (mount[2:] - 2 * mount[1:-1] + mount[:-2]) / h**2
    to_imu = np.transpose(R[1:-1] @ Rm, (0, 2, 1))
    f = np.einsum('kij,kj->ki', to_imu, a_mount + [0.0, 0.0, ROBOT.gravity])
    np.testing.assert_allclose(traj.imu[1:-1, :3], f, atol=2e-4)
    S = np.einsum('kij,kjl->kil', (R[2:] - R[:-2]) / (2 * h), np.transpose(R[1:-1], (0, 2, 1)))
    omega = np.stack([S[:, 2, 1], S[:, 0, 2], S[:, 1, 0]], axis=1)
    np.testing.assert_allclose(traj.imu[1:-1, 3:], np.einsum('kij,kj->ki', to_imu, omega),
                               atol=1e-5)
    assert np.abs(traj.imu[:, 3:]).max() > 0.3       # a real swing


def test_a_slack_cable_pulls_nothing():
    model = model_with(6.0, ROBOT)
    pose, la = equilibrium(model)
    la = la.copy()
    la[0] += 0.008                # 8 mm (> its 6 mm stretch): slack at first, taut again later
    traj = ds.simulate(model, hold(la), np.concatenate([pose, np.zeros(6)]), 1.0, rate=1000.0)
    km = model.kinetostatics
    L = np.array([km.elongated_lengths(p) for p in traj.poses])
    rates = np.array([model.cable_rates(x[:6], x[6:]) for x in traj.states])
    expected = np.maximum(0.0, (km.axial_stiffness * (L - la) + model.damping * rates) / la)
    np.testing.assert_allclose(traj.tensions, expected, rtol=1e-9, atol=1e-9)
    slack = traj.tensions[:, 0] == 0.0
    assert slack[0] and 0 < slack.sum() < len(slack)
    assert np.all(traj.tensions >= 0.0)


def test_last_bits_of_the_static_inverse_do_not_reach_the_commands():
    model = model_with(6.0, ROBOT)
    times = np.arange(0.0, 0.5, 0.002)
    start = np.concatenate([model.params[:-1, :2].mean(axis=0), [1.0, 0.0, 0.0, 0.0]])
    waypoints = ds.path_waypoints(times, start, [ds.Move((0.1, 0.0, 0.0), 0.4, 0.05)])
    a, _ = ds.static_commands(model, waypoints)
    b, _ = ds.static_commands(model, np.nextafter(waypoints, np.inf))
    raw, _ = ds.static_commands(model, np.nextafter(waypoints, np.inf), resolution=0.0)
    assert not np.array_equal(raw, ds.static_commands(model, waypoints, resolution=0.0)[0])
    np.testing.assert_array_equal(a, b)
    margin = ds.rounding_margin(raw)
    assert 0.0 < margin < 0.5e-6
    assert ds.rounding_margin([1e-6 * (k + 0.5) + 1e-12 for k in range(3)]) == pytest.approx(
        1e-12, abs=1e-15)


def test_a_last_bit_change_of_the_state_is_not_amplified():
    """The swing of the moving recording (resonant circle, a cable slack): no chaos."""
    model = RigidBodyModel(ROBOT)
    times = np.arange(0.0, 5.0005, 0.002)
    start = np.concatenate([model.params[:-1, :2].mean(axis=0), [1.0, 0.0, 0.0, 0.0]])
    waypoints = ds.path_waypoints(times, start, [ds.Move((0.25, 0, 0), 1.0, 0.3)],
                                  [ds.Circle(0.0055, 2.4, 1.6, 0.5, 2.6)])
    lengths, path = ds.static_commands(model, waypoints)
    x0 = ds.rest_state(model, lengths[0], path.poses[0])
    inputs = ds.LengthInput.from_samples(times, lengths)
    a = ds.simulate(model, inputs, x0, 5.0, rate=500.0, step=2e-4)
    b = ds.simulate(model, inputs, np.nextafter(x0, np.inf), 5.0, rate=500.0, step=2e-4)
    assert a.slack_samples().any()
    assert np.abs(a.poses - b.poses).max() <= 1e-12
    assert np.abs(a.twists - b.twists).max() <= 1e-10


def test_length_input_is_scipys_natural_spline():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.5, 1.5, 12))
    y = rng.normal(size=(12, 3))
    fine = np.linspace(t[0], t[-1], 500)
    np.testing.assert_allclose(ds.LengthInput.from_samples(t, y)(fine),
                               CubicSpline(t, y, bc_type='natural')(fine), atol=1e-12)
    np.testing.assert_allclose(ds.LengthInput.from_samples(t, y)(t[-1] + 3.0), y[-1], atol=1e-12)


def test_length_history_files(tmp_path):
    names = ROBOT.cable_names
    t = np.arange(6) * 0.01
    la = 3.0 + np.arange(24).reshape(6, 4) * 1e-4
    csv = tmp_path / 'l.csv'
    header = ['time', *reversed(names)]
    csv.write_text(','.join(header) + '\n' + '\n'.join(
        ','.join(repr(float(v)) for v in [tk, *row[::-1]]) for tk, row in zip(t, la)) + '\n')
    for path in (csv, tmp_path / 'l.npz'):
        if path.suffix == '.npz':
            np.savez(path, time=t, lengths=la)
        times, lengths = ds.load_length_history(path, names)
        np.testing.assert_array_equal(times, t)
        np.testing.assert_array_equal(lengths, la)
    bad = tmp_path / 'bad.csv'
    bad.write_text('time,cable_1\n0,3\n')
    with pytest.raises(ds.LengthHistoryError, match=r'bad\.csv.*cable_2, cable_3, cable_4'):
        ds.load_length_history(bad, names)
    np.savez(tmp_path / 'back.npz', time=t[::-1], lengths=la)
    with pytest.raises(ds.LengthHistoryError, match='strictly increasing'):
        ds.load_length_history(tmp_path / 'back.npz', names)
    with pytest.raises(ds.LengthHistoryError, match='missing.csv'):
        ds.load_length_history(tmp_path / 'missing.csv', names)
