"""
The rigid_body estimator (cdpr_fk.rigid_body_estimator) against independent truth.

Truth: scipy's solve_ivp (DOP853, dense output) on the rigid-body model, the
winch lengths a natural cubic spline of static commands at 100 Hz (so the
estimator, which integrates by RK4 with the lengths interpolated linearly
between its own samples, never sees its own discretization); the IMU
reading of the truth at each IMU stamp with seeded Gaussian noise. Encoder
and IMU stamps are chosen freely (jittered, dropped, duplicated, between
each other) because the truth is continuous.
"""
import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from cdpr_fk import dynamic_simulation as ds
from cdpr_fk.dynamics import RigidBodyModel
from cdpr_fk.estimator import ConfigError
from cdpr_fk.nodes.fk_config import FkConfig
from cdpr_fk.rigid_body_estimator import RigidBodyEstimator
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.rotation import angular_velocity_map, rotation_matrix
from cdpr_fk.sensors import imu_reading
from cdpr_msgs_py.sensor_inputs import ImuSample

ROBOT = load_robot(packaged_robot_path('craft_like_4c_dynamic'))
T0 = 1_700_000_000 * 10**9          # ns
ACCEL_STD, GYRO_STD = 0.02, 0.002   # the IMU noise
MIDSWING_TWIST = np.array([0.05, -0.03, 0.0, 0.8, -0.6, 0.1])


@dataclasses.dataclass
class Truth:
    model: RigidBodyModel
    lengths: CubicSpline
    state: object            # t -> (12,)
    duration: float

    def imu(self, t):
        x = self.state(t)
        acc = self.model.accelerations(x[:6], x[6:], self.lengths(t)).accelerations
        return imu_reading(x[:6], x[6:], acc, self.model.robot.imu, self.model.robot.gravity)


def make_truth(robot, duration, moves=(), twist0=np.zeros(6)):
    model = RigidBodyModel(robot)
    times = np.arange(0.0, duration + 0.05, 0.01)
    start = np.concatenate([model.params[:-1, :2].mean(axis=0), [1.0, 0.0, 0.0, 0.0]])
    lengths, path = ds.static_commands(model, ds.path_waypoints(times, start, list(moves)))
    x0 = ds.rest_state(model, lengths[0], path.poses[0])
    x0[6:] += twist0
    spline = CubicSpline(times, lengths, bc_type='natural')
    sol = solve_ivp(lambda t, x: model.state_derivative(x, spline(t)).copy(), (0.0, duration),
                    x0, method='DOP853', dense_output=True, rtol=1e-10, atol=1e-12)
    assert sol.success
    return Truth(model, spline, sol.sol, duration)


@pytest.fixture(scope='module')
def move_truth():
    """At rest, then a 0.12 m minimum-jerk move in x over 0.6 s, then its swing (1.6 s)."""
    return make_truth(ROBOT, 1.6, [ds.Move((0.12, 0.0, 0.0), 0.6, 0.2)])


@pytest.fixture(scope='module')
def swing_truth():
    """Starts mid-swing (twist MIDSWING_TWIST at the rest pose), a 0.05 m move in y (1.5 s)."""
    return make_truth(ROBOT, 1.5, [ds.Move((0.0, 0.05, 0.0), 0.5, 0.6)], MIDSWING_TWIST)


def estimator(robot=ROBOT, **values):
    config = FkConfig.from_values({f'dynamics.{k}': v for k, v in values.items()})
    return RigidBodyEstimator(robot, config)


def imu_sample(reading, stamp_ns, rng):
    s = ImuSample()
    s.stamp_ns = stamp_ns
    s.has_specific_force = s.has_angular_velocity = True
    s.specific_force[:] = reading[:3] + rng.normal(0.0, ACCEL_STD, 3)
    s.angular_velocity[:] = reading[3:] + rng.normal(0.0, GYRO_STD, 3)
    s.specific_force_covariance[:] = ACCEL_STD ** 2 * np.eye(3)
    s.angular_velocity_covariance[:] = GYRO_STD ** 2 * np.eye(3)
    return s


def rotation_error(angles, true_angles):
    """Rotation vector (3,) of R_est R_true^T, rad (base frame)."""
    d = rotation_matrix(angles) @ rotation_matrix(true_angles).T
    return 0.5 * np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]])


def run(est, truth, enc_times, imu_times=(), seed=0, imu_until=math.inf, after_encoder=False):
    """
    Feed encoders at enc_times and the IMU at imu_times (s) in stamp order; errors per encoder.

    ``after_encoder``: an IMU sample stamped like an encoder sample arrives after it.
    Returns dict of arrays: t, position error (m), rotation error (rad), twist errors, NEES.
    """
    rng = np.random.default_rng(seed)
    events = [(t, 1) for t in enc_times] + [(t, 2 if after_encoder else 0) for t in imu_times]
    events.sort()
    out = {k: [] for k in ('t', 'pos', 'rot', 'vel', 'omega', 'nees_pose', 'nees_twist')}
    imu = None
    for t, kind in events:
        stamp = T0 + int(round(t * 1e9))
        if kind != 1:
            if t > imu_until:
                imu = None
                continue
            imu = imu_sample(truth.imu(t), stamp, rng)
            est.add_imu(stamp, imu)
            continue
        status = est.add_lengths(stamp, truth.lengths(t), None, imu, None)
        assert status == 'ok', est.last_error
        x = truth.state(t)
        R = rotation_matrix(x[3:6])
        twist = np.concatenate([R.T @ x[6:9], R.T @ x[9:12]])
        e_pose = np.concatenate([est.pose[:3] - x[:3], rotation_error(est.pose[3:], x[3:6])])
        e_twist = est.twist - twist
        out['t'].append(t)
        out['pos'].append(np.linalg.norm(e_pose[:3]))
        out['rot'].append(np.linalg.norm(e_pose[3:]))
        out['vel'].append(np.linalg.norm(e_twist[:3]))
        out['omega'].append(np.linalg.norm(e_twist[3:]))
        out['nees_pose'].append(e_pose @ np.linalg.solve(est.pose_covariance, e_pose))
        out['nees_twist'].append(e_twist @ np.linalg.solve(est.twist_covariance, e_twist))
    return {k: np.array(v) for k, v in out.items()}


def after(result, t0):
    keep = result['t'] >= t0
    return {k: v[keep] for k, v in result.items()}


def rms(v):
    return float(np.sqrt(np.mean(v ** 2)))


def grid(duration, rate=1000.0, offset=0.0):
    return np.arange(int(round(duration * rate)) + 1) / rate + offset


# ----------------------------------------------------------------------------- accuracy
def test_encoders_only_follows_a_move_and_its_swing_from_rest(move_truth):
    # encoders only, exact robot file, start at rest (issue 15 (a): <= 0.2 mm, 0.05 deg)
    est = estimator()
    r = run(est, move_truth, grid(1.6))
    assert r['pos'].max() <= 2e-5 and math.degrees(r['rot'].max()) <= 0.005
    # the static FK of the same lengths is far off (it does not know the platform moves)
    static = estimator().static
    static_error = []
    for k, t in enumerate(np.arange(0.2, 1.6, 0.05)):
        static.add_lengths(T0 + k, move_truth.lengths(t), None)
        static_error.append(np.linalg.norm(static.pose[:3] - move_truth.state(t)[:3]))
    assert max(static_error) > 1e-3
    assert dict(est.diagnostics())['inputs fused'] == 'joint_states'


def test_imu_recovers_a_platform_that_starts_mid_swing(swing_truth):
    # issue 15 (b) in miniature: <= 1 mm, 0.3 deg after 0.5 s, twist 5 mm/s, 0.01 rad/s rms
    est = estimator(model_accel_std=0.0)
    r = after(run(est, swing_truth, grid(1.5), grid(1.5)), 0.5)
    assert r['pos'].max() <= 1e-4 and math.degrees(r['rot'].max()) <= 0.05
    assert rms(r['vel']) <= 2e-3 and rms(r['omega']) <= 0.005
    # consistent covariance: mean NEES of a 6-vector is 6 (bounds: a factor ~3 either way)
    assert 2.0 <= r['nees_pose'].mean() <= 18.0, r['nees_pose'].mean()
    assert 2.0 <= r['nees_twist'].mean() <= 18.0, r['nees_twist'].mean()
    d = dict(est.diagnostics())
    assert d['inputs fused'] == 'joint_states, imu' and d['imu fusion'] == 'active'
    assert 0.3 < float(d['normalized innovation imu']) < 3.0
    # without the IMU the swing is not seen: the same run is mm off
    blind = after(run(estimator(), swing_truth, grid(1.5)), 0.5)
    assert blind['pos'].max() > 1e-3


def test_wrong_inertia_and_damping_with_imu_noise(swing_truth):
    # the robot file 10 % off in inertia, 50 % in damping (the truth is the exact robot)
    wrong = dataclasses.replace(ROBOT, inertia=ROBOT.inertia * 1.1, damping=ROBOT.damping * 1.5)
    r = after(run(estimator(wrong), swing_truth, grid(1.5), grid(1.5), seed=3), 0.5)
    assert r['pos'].max() <= 1e-3 and math.degrees(r['rot'].max()) <= 0.3
    assert rms(r['vel']) <= 5e-3 and rms(r['omega']) <= 0.01


def test_imu_that_stops_falls_back_to_encoders_only(swing_truth):
    est = estimator()
    r = run(est, swing_truth, grid(1.5), grid(1.5), imu_until=0.8)
    d = dict(est.diagnostics())
    assert d['imu fusion'] == 'stopped: encoders only' and d['imu fused'] == '801'
    assert len(r['t']) == 1501                          # still publishing
    # right after it stopped the model carries the swing it was shown
    assert after(r, 0.5)['pos'][:400].max() <= 2e-4


# ----------------------------------------------------------------------------- stamps
def test_jittered_stamps_and_imu_between_encoder_samples(swing_truth):
    rng = np.random.default_rng(7)
    enc = np.sort(grid(1.5) + rng.uniform(-3e-4, 3e-4, 1501))
    imu = grid(1.49, 2000.0, offset=2.5e-4)             # 2 kHz, between encoder stamps
    est = estimator(model_accel_std=0.0)
    r = after(run(est, swing_truth, enc, imu), 0.5)
    # a sample fused 0.25 ms off its stamp would cost ~alpha * 0.25 ms ~ 3e-3 rad/s
    # (seen to fail when the samples were fused at the encoder stamp)
    assert r['pos'].max() <= 1e-4 and math.degrees(r['rot'].max()) <= 0.02
    assert rms(r['omega']) <= 0.004 and r['nees_twist'].mean() <= 12.0
    d = dict(est.diagnostics())
    assert d['imu late (dropped)'] == '0'
    assert int(d['imu fused']) == len(imu)               # each at its own stamp


def test_imu_arriving_after_the_encoder_sample_of_its_stamp_is_fused_next(swing_truth):
    est = estimator(model_accel_std=0.0)
    r = after(run(est, swing_truth, grid(1.5), grid(1.5), after_encoder=True), 0.5)
    d = dict(est.diagnostics())
    assert d['imu late (dropped)'] == '0' and int(d['imu fused']) >= 1500
    assert r['pos'].max() <= 1e-4


def test_dropped_samples_and_gaps_are_integrated_in_sub_steps(swing_truth):
    rng = np.random.default_rng(2)
    t = grid(1.5)
    keep = rng.uniform(size=t.size) > 0.2               # 20 % dropped
    keep[(t > 0.9) & (t < 0.96)] = False                # and a 60 ms gap
    keep[0] = True
    est = estimator(model_accel_std=0.0)
    r = after(run(est, swing_truth, t[keep], t[keep]), 0.5)
    assert r['pos'].max() <= 1e-4
    d = dict(est.diagnostics())
    assert int(d['integration steps']) >= 1500 and d['re-seeds'] == '0'


def test_duplicate_stamp_publishes_the_same_estimate(swing_truth):
    est = estimator()
    rng = np.random.default_rng(0)
    for k in range(50):
        t = k * 1e-3
        stamp = T0 + k * 10**6
        s = imu_sample(swing_truth.imu(t), stamp, rng)
        est.add_imu(stamp, s)
        assert est.add_lengths(stamp, swing_truth.lengths(t), None, s) == 'ok'
    pose, twist, cov = est.pose.copy(), est.twist.copy(), est.pose_covariance.copy()
    assert est.add_lengths(stamp, swing_truth.lengths(t), None, s) == 'ok'
    assert np.array_equal(est.pose, pose) and np.array_equal(est.twist, twist)
    assert np.array_equal(est.pose_covariance, cov)
    assert dict(est.diagnostics())['duplicate stamps'] == '1'


def test_late_imu_sample_is_dropped_and_counted(swing_truth):
    est = estimator()
    rng = np.random.default_rng(0)
    for k in range(5):
        est.add_lengths(T0 + k * 10**6, swing_truth.lengths(k * 1e-3), None)
    est.add_imu(T0 + 2 * 10**6, imu_sample(swing_truth.imu(2e-3), T0 + 2 * 10**6, rng))
    est.add_lengths(T0 + 5 * 10**6, swing_truth.lengths(5e-3), None)
    d = dict(est.diagnostics())
    assert d['imu late (dropped)'] == '1' and d['imu fused'] == '0'


# ----------------------------------------------------------------------------- seeding
def test_seed_is_the_static_solution_with_zero_twist_and_a_wide_covariance(move_truth):
    est = estimator(initial_pose_std=[0.005, 0.02], initial_twist_std=[0.1, 1.0])
    la = move_truth.lengths(0.0)
    assert est.add_lengths(T0, la, None) == 'ok'
    static = estimator()
    static.static.add_lengths(T0, la, None)
    assert np.array_equal(est.pose, static.static.pose)
    assert np.array_equal(est.twist, np.zeros(6))
    std = np.sqrt(np.diag(est.covariance))
    assert np.all(std[:3] >= 0.005) and np.allclose(std[6:9], 0.1) and np.allclose(std[9:], 1.0)
    # at rest it stays there (a static equilibrium is a dynamic one)
    for k in range(1, 300):
        est.add_lengths(T0 + k * 10**6, la, None)
    assert np.abs(est.pose - static.static.pose).max() <= 1e-9


def test_non_finite_state_and_all_slack_cables_reseed(move_truth):
    est = estimator()
    la = move_truth.lengths(0.0)
    est.add_lengths(T0, la, None)
    est.state[6] = np.nan                               # a state gone bad
    assert est.add_lengths(T0 + 10**6, la, None) == 'ok'
    assert np.all(np.isfinite(est.pose)) and est.reseeds['non_finite'] == 1
    # every cable let out by 0.3 m in 1 ms: after the step all are slack
    assert est.add_lengths(T0 + 2 * 10**6, la + 0.3, None) == 'ok'
    assert est.reseeds['all_cables_slack'] == 1
    assert np.all(est.tensions > 0) and np.array_equal(est.twist, np.zeros(6))
    assert np.array_equal(est.pose, est.static.pose)    # the static solution of those lengths
    d = dict(est.diagnostics())
    assert d['re-seeds all_cables_slack'] == '1' and d['re-seeds non_finite'] == '1'


def test_stamp_backwards_and_long_gap_reseed(move_truth):
    est = estimator(max_gap=0.1)
    la = move_truth.lengths(0.0)
    est.add_lengths(T0, la, None)
    est.add_lengths(T0 + 10**6, la, None)
    est.add_lengths(T0 - 10**9, la, None)
    est.add_lengths(T0 - 10**9 + 2 * 10**8, la, None)
    assert est.reseeds == {'stamp_backwards': 1, 'gap': 1}
    est.request_cold_start()
    est.add_lengths(T0, la, None)
    assert est.reseeds['requested'] == 1 and est.seeds == 4


# ----------------------------------------------------------------------------- rest
@pytest.mark.parametrize('tau', [0.3, 0.0])
def test_rest_relaxation_brings_a_swing_to_the_static_solution(move_truth, tau):
    # damping 0, no IMU: only the rest relaxation can stop the estimate's swing
    undamped = dataclasses.replace(ROBOT, damping=np.zeros(4))
    est = estimator(undamped, rest_time_constant=tau, rest_delay=0.2)
    t = grid(4.5)
    for k, tk in enumerate(t):                         # the move, then still winches
        est.add_lengths(T0 + k * 10**6, move_truth.lengths(min(tk, 1.0)), None)
    static = estimator(undamped)
    static.static.add_lengths(T0, move_truth.lengths(1.0), None)
    # (rotations compared, not angles: a cold start may give an equivalent triple)
    offset = max(np.abs(est.pose[:3] - static.static.pose[:3]).max(),
                 np.abs(rotation_error(est.pose[3:], static.static.pose[3:])).max())
    d = dict(est.diagnostics())
    if tau > 0:    # 3.3 s of relaxation = 11 time constants
        assert d['at rest (winches still)'] == 'true'
        assert offset <= 1e-6 and np.abs(est.twist).max() <= 1e-5
        assert d['rest relaxation'] == 'on'
        assert np.sqrt(est.covariance[6, 6]) < 0.01     # the covariance settles too
    else:          # it swings on as the undamped model does
        assert offset > 1e-4


# ----------------------------------------------------------------------------- outputs
def test_outputs_match_the_state_through_independent_formulas(swing_truth):
    est = estimator()
    run(est, swing_truth, grid(0.3), grid(0.3))
    x, P = est.state, est.covariance
    R = rotation_matrix(x[3:6])
    E = angular_velocity_map(x[3:6])
    assert np.allclose(est.pose, x[:6])
    assert np.allclose(est.twist, np.concatenate([R.T @ x[6:9], R.T @ x[9:]]), atol=1e-15)
    T = np.eye(6)
    T[3:, 3:] = E
    assert np.allclose(est.pose_covariance, T @ P[:6, :6] @ T.T, rtol=1e-10, atol=1e-20)
    # twist covariance: Jacobian of R(angles)^T w by central differences
    J = np.zeros((6, 12))
    for c in range(12):
        d = np.zeros(12)
        d[c] = 1e-7

        def tw(y):
            Ry = rotation_matrix(y[3:6])
            return np.concatenate([Ry.T @ y[6:9], Ry.T @ y[9:]])
        J[:, c] = (tw(x + d) - tw(x - d)) / 2e-7
    assert np.allclose(est.twist_covariance, J @ P @ J.T, rtol=1e-5, atol=1e-14)
    assert np.allclose(est.elongated, est.model.elongated_lengths(est.pose), atol=1e-12)
    acc = est.dynamics.accelerations(x[:6], x[6:], swing_truth.lengths(0.3))
    assert np.allclose(est.tensions, acc.tensions, rtol=1e-9)
    assert np.allclose(est.acceleration, acc.accelerations, rtol=1e-9, atol=1e-9)


def test_load_cells_make_the_swing_observable_without_an_imu(swing_truth):
    est = estimator()
    rng = np.random.default_rng(4)
    errors = []
    for k, t in enumerate(grid(1.5)):
        stamp = T0 + k * 10**6
        x = swing_truth.state(t)
        la = swing_truth.lengths(t)
        ten = est.dynamics.accelerations(x[:6], x[6:], la).tensions + rng.normal(0, 1.0, 4)
        est.add_tensions(stamp, ten, np.ones(4))
        est.add_lengths(stamp, la, None)
        if t >= 0.5:
            errors.append(np.linalg.norm(est.pose[:3] - x[:3]))
    blind = after(run(estimator(), swing_truth, grid(1.5)), 0.5)
    assert max(errors) < 0.3 * blind['pos'].max()
    d = dict(est.diagnostics())
    assert d['measured_tensions fused'] == '1501'
    assert 0.3 < float(d['normalized innovation measured_tensions']) < 3.0


def test_a_robot_without_inertia_is_refused_naming_the_parameter():
    with pytest.raises(ConfigError, match='dynamics.model.*platform.inertia'):
        RigidBodyEstimator(load_robot(packaged_robot_path('craft_like_4c')), FkConfig())


def test_imu_running_ahead_of_the_encoders_is_fused_at_its_stamps(swing_truth):
    # a node catching up on a backlog: 1.2 s of IMU samples arrive before the encoders
    rng = np.random.default_rng(5)
    t = grid(1.2)
    est = estimator(model_accel_std=0.0)
    for k, tk in enumerate(t):
        est.add_imu(T0 + k * 10**6, imu_sample(swing_truth.imu(tk), T0 + k * 10**6, rng))
    errors = []
    for k, tk in enumerate(t):
        assert est.add_lengths(T0 + k * 10**6, swing_truth.lengths(tk), None) == 'ok'
        errors.append(np.linalg.norm(est.pose[:3] - swing_truth.state(tk)[:3]))
    d = dict(est.diagnostics())
    assert d['imu fused'] == str(len(t)) and d['imu buffer overflow'] == '0'
    assert d['imu fusion'] == 'active'
    assert max(errors[500:]) <= 1e-4
    # beyond the buffer's 2 s the oldest samples are dropped, and counted
    for k in range(2100):
        est.add_imu(T0 + (2000 + k) * 10**6, imu_sample(np.zeros(6), T0, rng))
    assert dict(est.diagnostics())['imu buffer overflow'] == '100'


def test_eight_cable_robot_with_inertia_rests_at_the_static_solution():
    # the 8-cable benchmark robot (craft_8c_dynamic.yaml) runs the same filter
    robot = load_robot(packaged_robot_path('craft_8c_dynamic'))
    est = estimator(robot)
    home = np.array([1.78395, 2.22966, 0.86889, 0.0, 0.0, 0.0])   # the file's home pose
    lengths = est.model.elongated_lengths(home) * 0.9995
    assert est.add_lengths(T0, lengths, None) == 'ok'
    seed = est.pose.copy()
    for k in range(1, 200):
        assert est.add_lengths(T0 + k * 10**6, lengths, None) == 'ok'
    assert np.abs(est.pose - seed).max() <= 1e-9 and est.tensions.shape == (8,)
