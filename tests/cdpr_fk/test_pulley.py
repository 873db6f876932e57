"""Swivel pulleys in the model: closed forms, tangency, finite differences, round trips."""
import copy
import math
import time

import numpy as np
import pytest
import yaml

from cdpr_fk.kinetostatics import evaluate_kernel, KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path, robot_from_dict, RobotFileError
from cdpr_fk.simulation import DegeneratePulley, simulate_path, spiral_path
from cdpr_fk.solvers import cold_start, make_result, make_solver
from cdpr_fk.ufknn import UFKNN

PULLEY_ROBOTS = ['craft_like_4c_pulley', 'mixed_pulley_4c']


def robot_dict(name):
    return yaml.safe_load(packaged_robot_path(name).read_text())


def model(name):
    return KinetostaticModel(load_robot(packaged_robot_path(name)))


def single_cable_model(radius, axis, exit_point=(0.0, 0.0, 0.0)):
    """One cable over a pulley at ``exit_point``, anchor at P."""
    data = {
        'robot': {'name': 'one', 'base_frame': 'b', 'platform_frame': 'p'},
        'platform': {'mass': 1.0, 'characteristic_length': 0.3},
        'cable_properties': {'elastic_modulus': 1e9, 'diameter': 1e-3,
                             'tension_min': 0.0, 'tension_max': 100.0},
        'cables': [{'name': 'c', 'joint': 'j', 'exit_point': list(exit_point),
                    'anchor_point': [0.0, 0.0, 0.0],
                    'pulley': {'radius': radius, 'axis': list(axis)}}],
    }
    return KinetostaticModel(robot_from_dict(data))


def random_poses(mdl, rng, n):
    centre = mdl.exit_points[:, :2].mean(axis=0)
    poses = np.zeros((n, 6))
    poses[:, :2] = centre + rng.uniform(-0.5, 0.5, (n, 2))
    poses[:, 2] = rng.uniform(0.6, 1.8, n)
    poses[:, 3:] = rng.uniform(-0.3, 0.3, (n, 3))
    return poses


# ----------------------------------------------------------------- robot file
def test_pulley_key_is_read_and_normalized():
    robot = load_robot(packaged_robot_path('mixed_pulley_4c'))
    assert robot.pulley_radius.tolist() == [0.02, 0.03, 0.045, 0.0]
    assert np.linalg.norm(robot.pulley_axis, axis=1) == pytest.approx(np.ones(4))
    assert robot.pulley_axis[0] == pytest.approx(np.array([0.2, 0.1, 1.0]) / math.sqrt(1.05))
    assert robot.has_pulleys
    assert not load_robot(packaged_robot_path('craft_like_4c')).has_pulleys
    assert load_robot(packaged_robot_path('craft_like_4c')).pulley_radius.tolist() == [0.0] * 4


@pytest.mark.parametrize('pulley,expected', [
    ({'radius': -0.01, 'axis': [0, 0, 1]}, r'cable_2\).pulley.radius: must be >= 0'),
    ({'radius': float('nan'), 'axis': [0, 0, 1]}, r'pulley.radius: must be finite'),
    ({'radius': 0.02, 'axis': [0, 0, 0]}, r'cable_2\).pulley.axis: must be a non-zero'),
    ({'radius': 0.02, 'axis': [0, 1]}, r'pulley.axis: must be a list of 3 numbers'),
    ({'radius': 0.02}, r'cable_2\).pulley.axis: missing required key'),
    ({'axis': [0, 0, 1]}, r'pulley.radius: missing required key'),
    ({'radius': 0.02, 'axis': [0, 0, 1], 'width': 1}, r'pulley.width: unknown key'),
    ('big', r'cable_2\).pulley: must be a mapping'),
])
def test_bad_pulley_keys_name_file_cable_and_key(tmp_path, pulley, expected):
    data = robot_dict('craft_like_4c_pulley')
    data['cables'][1]['pulley'] = pulley
    path = tmp_path / 'robot.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RobotFileError, match=expected) as info:
        load_robot(path)
    assert str(path) in str(info.value)


# ------------------------------------------------------------ closed forms
@pytest.mark.parametrize('beta0,free0', [(0.3, 0.7), (1.0, 0.7), (math.pi / 2, 0.7), (2.2, 0.7),
                                         (3.0, 0.7), (3.4, 0.15)])
@pytest.mark.parametrize('axis', [[0.0, 0.0, 1.0], [0.3, -0.5, 0.8]])
def test_wrap_angle_and_length_of_a_constructed_planar_cable(beta0, free0, axis):
    """Build B from a chosen wrap angle and free length; the model must give them back.

    (Beyond beta = pi the free part heads back toward the axis, so it is short
    enough here to keep B on the pulley's side of the axis.)
    """
    rho, gamma0 = 0.03, 0.8
    a = np.array([0.4, -0.2, 2.0])
    mdl = single_cable_model(rho, axis, a)
    w = np.array(axis) / np.linalg.norm(axis)
    e1, e2 = mdl.pulley_e1[0], mdl.pulley_e2[0]
    h = math.cos(gamma0) * e1 + math.sin(gamma0) * e2        # radial unit of the pulley plane
    c = a + rho * (1 - math.cos(beta0)) * h + rho * math.sin(beta0) * w
    tangent = math.sin(beta0) * h + math.cos(beta0) * w
    b = c + free0 * tangent
    geo = mdl.pulley_geometry(np.r_[b, 0.0, 0.0, 0.0])
    assert geo['wrap_angles'][0] == pytest.approx(beta0, abs=1e-12)
    assert geo['free_lengths'][0] == pytest.approx(free0, abs=1e-12)
    assert geo['swivel_angles'][0] == pytest.approx(gamma0, abs=1e-12)
    assert geo['leave_points'][0] == pytest.approx(c, abs=1e-12)
    assert geo['directions'][0] == pytest.approx(tangent, abs=1e-12)
    assert mdl.elongated_lengths(np.r_[b, 0, 0, 0])[0] == pytest.approx(rho * beta0 + free0,
                                                                          abs=1e-12)


def test_horizontal_cable_level_with_the_pulley_centre():
    """Axis up, B level with the centre at distance D: beta = pi/2 + asin(rho/D)."""
    rho, dist = 0.025, 1.3
    mdl = single_cable_model(rho, [0, 0, 1])
    pose = np.array([rho + dist, 0.0, 0.0, 0.0, 0.0, 0.0])
    geo = mdl.pulley_geometry(pose)
    beta = math.pi / 2 + math.asin(rho / dist)
    free = math.sqrt(dist**2 - rho**2)
    assert geo['wrap_angles'][0] == pytest.approx(beta, abs=1e-14)
    assert mdl.elongated_lengths(pose)[0] == pytest.approx(rho * beta + free, abs=1e-14)


def test_far_anchor_adds_rho_times_beta_minus_sin_beta():
    """Far from the pulley, L - |B - A| -> rho (beta - sin beta) (issue 9's 31-53 mm)."""
    rho = 0.025
    mdl = single_cable_model(rho, [0, 0, 1])
    for below_deg, expected_mm in ((30.0, 30.7), (60.0, 53.0)):
        ang = math.radians(below_deg)
        far = 3000.0
        b = np.array([far * math.cos(ang), 0.0, -far * math.sin(ang)])
        extra = mdl.elongated_lengths(np.r_[b, 0, 0, 0])[0] - far
        beta = math.pi / 2 + ang
        assert extra == pytest.approx(rho * (beta - math.sin(beta)), abs=1e-6)
        assert extra * 1e3 == pytest.approx(expected_mm, abs=0.1)


@pytest.mark.parametrize('name', PULLEY_ROBOTS)
def test_tangency_at_random_poses(name):
    """|B - C| is the free length, B - C is normal to the radius M -> C, C is on the pulley."""
    mdl = model(name)
    rng = np.random.default_rng(3)
    for pose in random_poses(mdl, rng, 20):
        geo = mdl.pulley_geometry(pose)
        rb = mdl.anchor_points @ mdl.cable_geometry(pose)[0].T
        anchors = pose[:3] + rb
        for i in np.flatnonzero(mdl.pulley_radius > 0):
            rho, w, a = mdl.pulley_radius[i], mdl.pulley_axis[i], mdl.exit_points[i]
            d = anchors[i] - a
            radial = d - (d @ w) * w
            centre = a + rho * radial / np.linalg.norm(radial)
            c = geo['leave_points'][i]
            free = anchors[i] - c
            assert np.linalg.norm(free) == pytest.approx(geo['free_lengths'][i], rel=1e-12)
            assert abs(free @ (c - centre)) < 1e-12 * np.linalg.norm(free)
            assert np.linalg.norm(c - centre) == pytest.approx(rho, rel=1e-12)
            assert abs((c - a) @ np.cross(w, radial)) < 1e-14       # in the pulley plane
            assert geo['directions'][i] == pytest.approx(free / np.linalg.norm(free), abs=1e-12)
        straight = mdl.pulley_radius == 0
        assert np.all(geo['leave_points'][straight] == mdl.exit_points[straight])
        assert np.allclose(mdl.cable_leave_points(pose), geo['leave_points'])


def test_vanishing_radius_reproduces_the_straight_model():
    data = robot_dict('mixed_pulley_4c')
    straight = copy.deepcopy(data)
    for cable in straight['cables']:
        cable.pop('pulley', None)
    for cable in data['cables']:
        if 'pulley' in cable:
            cable['pulley']['radius'] = 1e-12
    tiny = KinetostaticModel(robot_from_dict(data))
    plain = KinetostaticModel(robot_from_dict(straight))
    assert tiny.has_pulleys and not plain.has_pulleys
    rng = np.random.default_rng(5)
    for pose in random_poses(tiny, rng, 10):
        t = rng.uniform(5, 50, 4)
        la = rng.uniform(2.5, 3.5, 4)
        r1, j1 = tiny.residuals_and_jacobian(pose, t, la)
        r2, j2 = plain.residuals_and_jacobian(pose, t, la)
        assert np.abs(r1 - r2).max() < 1e-9 and np.abs(j1 - j2).max() < 1e-9
        assert np.abs(tiny.elongated_lengths(pose) - plain.elongated_lengths(pose)).max() < 1e-9
        assert np.abs(tiny.wrench_matrix(pose) - plain.wrench_matrix(pose)).max() < 1e-9
        assert np.abs(tiny.cable_leave_points(pose) - plain.exit_points).max() < 1e-9


# ------------------------------------------------------ finite differences
def numeric_jacobian(mdl, y, la, wrench, step=1e-6):
    cols = []
    for k in range(y.size):
        dy = np.zeros(y.size)
        dy[k] = step
        plus = mdl.residuals((y + dy)[:6], (y + dy)[6:], la, wrench)
        minus = mdl.residuals((y - dy)[:6], (y - dy)[6:], la, wrench)
        cols.append((plus - minus) / (2 * step))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize('name', PULLEY_ROBOTS)
@pytest.mark.parametrize('with_wrench', [False, True])
def test_jacobian_matches_finite_differences(name, with_wrench):
    mdl = model(name)
    rng = np.random.default_rng(11)
    for pose in random_poses(mdl, rng, 6):
        t = rng.uniform(5, 60, mdl.num_cables)
        la = mdl.undeformed_lengths(pose, t) + rng.normal(0, 1e-3, mdl.num_cables)
        wrench = rng.normal(0, 20, 6) if with_wrench else None
        y = np.r_[pose, t]
        _, jac = mdl.residuals_and_jacobian(pose, t, la, wrench)
        fd = numeric_jacobian(mdl, y, la, wrench)
        assert np.abs(jac - fd).max() < 1e-7 * max(1.0, np.abs(fd).max())


@pytest.mark.parametrize('name', PULLEY_ROBOTS)
def test_length_gradient_is_u_and_energy_gradient_matches_fd(name):
    mdl = model(name)
    rng = np.random.default_rng(2)
    for pose in random_poses(mdl, rng, 5):
        u = mdl.cable_geometry(pose)[2]
        for k in range(3):
            dp = np.zeros(6)
            dp[k] = 1e-6
            fd = (mdl.elongated_lengths(pose + dp) - mdl.elongated_lengths(pose - dp)) / 2e-6
            assert fd == pytest.approx(u[:, k], abs=1e-8)
        la = mdl.elongated_lengths(pose) * 0.999
        grad = mdl.energy_gradient(pose, la)
        fd = np.empty(6)
        for k in range(6):
            dp = np.zeros(6)
            dp[k] = 1e-6
            fd[k] = (mdl.potential_energy(pose + dp, la)
                     - mdl.potential_energy(pose - dp, la)) / 2e-6
        assert grad == pytest.approx(fd, rel=1e-6, abs=1e-5)


# ----------------------------------------------------------------- degenerate
def test_degenerate_geometry_is_finite_and_flagged():
    rho = 0.05
    mdl = single_cable_model(rho, [0, 0, 1])
    for b in ([rho, 0.0, 0.01], [1e-9, 0.0, -1.0], [0.0, 0.0, -1.0], [rho * 1.5, 0.0, 0.0]):
        pose = np.r_[b, 0.0, 0.0, 0.0]
        r, jac = mdl.residuals_and_jacobian(pose, np.array([10.0]), np.array([1.0]))
        assert np.isfinite(r).all() and np.isfinite(jac).all()
        assert mdl.degenerate_cables(pose) == [0] and mdl.first_degenerate_cable(pose) == 0
    assert mdl.degenerate_cables(np.array([0.5, 0.0, -1.0, 0, 0, 0])) == []
    assert mdl.first_degenerate_cable(np.array([0.5, 0.0, -1.0, 0, 0, 0])) == -1


def test_solution_in_degenerate_geometry_is_a_named_failure():
    mdl = single_cable_model(0.05, [0, 0, 1])
    pose = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])        # anchor on the swivel axis
    t = np.array([9.81])
    la = mdl.undeformed_lengths(pose, t)
    # the wrench W t balances the (clamped) model exactly: torques back in N m (r = 0.3 m)
    wrench = mdl.wrench_matrix(pose) @ t * np.array([1, 1, 1, 0.3, 0.3, 0.3])
    res = make_result(mdl, pose, t, la, wrench, 1, time.perf_counter(), 'test', 1e-12)
    assert res.converged and res.taut
    assert res.status == 'degenerate_pulley' and not res.acceptable
    assert res.degenerate_cable == 0 and 'degenerate pulley geometry at cable c' in res.message
    # the compiled kernel says which cable (1-based), 0 when fine
    wrench_n, use_com = mdl.wrench_input(None)
    out, jac = np.empty(7), np.empty((7, 7))
    assert evaluate_kernel(pose, t, la, wrench_n, use_com, mdl.params, True, out, jac) == 1
    pose[0] = 0.1                       # hanging under the pulley's far side: fine
    assert evaluate_kernel(pose, t, la, wrench_n, use_com, mdl.params, True, out, jac) == 0
    # a single hanging cable: the solver finds it hangs from the far side of the pulley.
    # With one cable at P and the centre of mass at P every rotation is free (a zero
    # energy Hessian block): neutral, not stable, so the stability gate refuses it.
    res = make_solver('newton', mdl).initialize(np.array([0.0, 0, -1, 0, 0, 0]), t, la)
    assert res.converged and res.taut and res.status == 'unstable'
    assert res.pose[:3] == pytest.approx([0.1, 0.0, -1.005], abs=1e-3)


def test_simulator_names_the_degenerate_cable():
    mdl = model('mixed_pulley_4c')
    pose = np.r_[mdl.exit_points[1] + [0.0, 0.0, -0.05], 0.0, 0.0, 0.0]
    pose[:3] -= mdl.anchor_points[1]                          # B_2 just under its pulley
    with pytest.raises(DegeneratePulley, match='cable_2'):
        simulate_path(mdl, pose[None, :], protocol='fixed_tension',
                      tensions=np.full(4, 10.0))


# ------------------------------------------------------------- round trips
@pytest.fixture(scope='module', params=PULLEY_ROBOTS)
def pulley_path(request):
    mdl = model(request.param)
    return mdl, simulate_path(mdl, spiral_path(mdl, n=20))


def assert_close(res, truth, k):
    assert res.acceptable, res.message
    assert np.abs(res.pose[:3] - truth.poses[k, :3]).max() < 1e-5             # 0.01 mm
    assert np.degrees(np.abs(res.pose[3:] - truth.poses[k, 3:])).max() < 0.01
    assert np.abs(res.tensions - truth.tensions[k]).max() < 0.01
    assert res.elongated_lengths == pytest.approx(truth.elongated_lengths[k], abs=1e-5)


@pytest.mark.parametrize('solver', ['ufknn', 'newton', 'lsq'])
def test_round_trip_every_solver_with_pulleys(pulley_path, solver):
    mdl, truth = pulley_path
    assert truth.valid.all()
    s = make_solver(solver, mdl)
    assert s.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0]).acceptable
    for k in range(1, len(truth)):
        assert_close(s.solve(truth.undeformed_lengths[k]), truth, k)


def test_round_trip_ufknn_sgd_with_pulleys(pulley_path):
    mdl, truth = pulley_path
    dense = simulate_path(mdl, truth.poses[:1] + np.outer(np.arange(4) * 1e-4, np.eye(6)[0]))
    # the paper's learning rate, a threshold tight enough for the 0.01 mm target
    net = UFKNN(mdl, optimizer='sgd', learning_rate=1e-4, loss_threshold=1e-10,
                max_iterations=20000)
    first = net.initialize(dense.poses[0], dense.tensions[0], dense.undeformed_lengths[0])
    assert first.acceptable
    for k in range(1, len(dense)):
        assert_close(net.solve(dense.undeformed_lengths[k]), dense, k)


def test_cold_start_with_pulleys(pulley_path):
    mdl, truth = pulley_path
    for k in (0, len(truth) - 1):
        res = cold_start(mdl, truth.undeformed_lengths[k])
        assert res.min_hessian_eigenvalue > 0
        assert_close(res, truth, k)


def test_straight_model_on_pulley_lengths_is_centimetres_off():
    """Ignoring the pulleys is a real error (why the model has them)."""
    mdl = model('craft_like_4c_pulley')
    straight = model('craft_like_4c')
    truth = simulate_path(mdl, spiral_path(mdl, n=5))
    for k in range(len(truth)):
        res = cold_start(straight, truth.undeformed_lengths[k])
        assert np.linalg.norm(res.pose[:3] - truth.poses[k, :3]) > 0.01
