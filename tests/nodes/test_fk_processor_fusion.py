"""
Fusion through fk_node's processor (in process): what is fused, what is not, and what shows.

The UNIBO-like robot (load cells, inclinometer) at gravity equilibria of the
nominal model (cdpr_fk.simulation), its sensors made from them: the load
cells read the true tensions, the IMU the true up vector through the mount
(built with cdpr_msgs_py's rotation matrices, not cdpr_fk.sensors).
"""
import math

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from cdpr_fk.fusion import FusionProblem
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import gravity_equilibrium
from cdpr_fk.solvers import cold_start
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import motion

G = 9.81
POSES = ([-0.25, -0.13, 1.17, 0.0, 0.0, 0.0058], [0.1, 0.05, 1.2, 0.0, 0.0, 0.0],
         [0.2, -0.2, 1.1, 0.0, 0.0, -0.004])
PER_POSE = 4
STEP_NS = 100_000_000
DIAGONAL = np.array([-1.0, 1.0, -1.0, 1.0])


@pytest.fixture(scope='module')
def robot():
    return load_robot(packaged_robot_path('uacdpr_like_4c'))


@pytest.fixture(scope='module')
def truth(robot):
    model = KinetostaticModel(robot)
    states = [gravity_equilibrium(model, np.array(p)) for p in POSES]
    out = []
    for pose, tensions in states:
        lengths = model.undeformed_lengths(pose, tensions)
        out += [(pose, tensions, lengths)] * PER_POSE
    return out


def joint_state(robot, lengths, stamp_ns):
    msg = JointState(name=list(robot.joint_names),
                     position=robot.positions_from_undeformed_lengths(lengths).tolist())
    cv.ns_to_stamp(stamp_ns, msg.header.stamp)
    return msg


def load_cells(robot, readings, stamp_ns, names=None):
    msg = JointState(name=list(names or robot.cable_names),
                     effort=[float(v) for v in readings])
    cv.ns_to_stamp(stamp_ns, msg.header.stamp)
    return msg


def imu(robot, rpy, stamp_ns, noise=np.zeros(3)):
    """An inclinometer reading at rest: g R_mount^T R^T e_z (+ noise), variance (0.02 deg g)^2."""
    R = cv.rpy_to_matrix(*rpy)
    mount = cv.rpy_to_matrix(*robot.imu.orientation)
    force = G * (mount.T @ R.T @ np.array([0.0, 0.0, 1.0])) + noise
    msg = motion.make_imu_message(robot.imu.frame_id,
                                  specific_force_variance=(G * math.radians(0.02)) ** 2)
    msg.angular_velocity_covariance[0] = -1.0
    return motion.fill_imu_message(msg, force, (0.0, 0.0, 0.0), cv.ns_to_stamp(stamp_ns))


def run(robot, messages, **fields):
    """Feed (kind, msg) pairs to a fresh processor; published poses and tensions (NaN: none)."""
    proc = FkProcessor(robot, solver='newton', **fields)
    poses, tensions = [], []
    for kind, msg in messages:
        if kind == 'imu':
            proc.handle_imu(msg)
        elif kind == 'tensions':
            proc.handle_tensions(msg)
        else:
            out = proc.handle_joint_state(msg)
            est = proc.estimator
            poses.append(est.pose.copy() if out is not None else np.full(6, np.nan))
            tensions.append(est.tensions.copy() if out is not None else np.full(4, np.nan))
    return proc, np.array(poses), np.array(tensions)


def diagnostics(proc):
    return dict(proc.diagnostic_values())


def encoders(robot, truth, lengths_offset=0.0):
    return [('js', joint_state(robot, la + lengths_offset, (k + 1) * STEP_NS))
            for k, (_, _, la) in enumerate(truth)]


def bad_inputs(robot, truth):
    """Bad load-cell and IMU messages of each reason, before each encoder message."""
    names = robot.cable_names
    out = []
    for k, (pose, tensions, la) in enumerate(truth):
        ns = (k + 1) * STEP_NS
        reading = tensions.copy()
        case = k % 4
        if case == 0:
            out.append(('tensions', load_cells(robot, reading[1:], ns, names[1:])))
        elif case == 1:
            reading[2] = math.nan
            out.append(('tensions', load_cells(robot, reading, ns)))
        elif case == 2:
            reading[0] = -3.0
            out.append(('tensions', load_cells(robot, reading, ns)))
        else:
            out.append(('imu', imu(robot, [math.radians(120.0), 0.0, 0.0], ns)))
        out.append(('js', joint_state(robot, la, ns)))
    return out


def test_without_inputs_or_with_bad_or_stale_ones_nothing_is_fused(robot, truth, monkeypatch):
    """Bit-identical results: the fused path never runs (calls of its entry are counted)."""
    plain = encoders(robot, truth)
    stale = []
    for k, ((_, msg), (pose, tensions, _)) in enumerate(zip(plain, truth)):
        old = (k + 1) * STEP_NS - 300_000_000           # 0.3 s before: fusion.max_age is 0.2 s
        stale += [('tensions', load_cells(robot, tensions, old)),
                  ('imu', imu(robot, pose[3:6], old)), ('js', msg)]
    calls = []
    original = FusionProblem.message

    def refuse(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(FusionProblem, 'message', refuse)
    proc0, poses0, tensions0 = run(robot, plain)
    assert not calls and np.isfinite(poses0).all()
    proc1, poses1, tensions1 = run(robot, bad_inputs(robot, truth))
    proc2, poses2, tensions2 = run(robot, stale)
    assert not calls
    for poses, tensions in ((poses1, tensions1), (poses2, tensions2)):
        assert np.array_equal(poses, poses0) and np.array_equal(tensions, tensions0)
    d1 = diagnostics(proc1)
    assert d1['measured_tensions rejected missing_cable'] == '3'
    assert d1['measured_tensions rejected non_finite_effort'] == '3'
    assert d1['measured_tensions rejected negative_tension'] == '3'
    assert d1['imu rejected tilt_beyond_90deg'] == '3'
    assert d1['fused samples'] == '0' and d1['fused inputs'] == 'none'
    d2 = diagnostics(proc2)
    assert d2['measured_tensions stale'] == str(len(truth)) and d2['imu stale'] == str(len(truth))
    assert d2['fused samples'] == '0'
    # and with good inputs of the same stamps the fused path runs and the result moves
    good = []
    for (_, msg), (pose, tensions, _) in zip(plain, truth):
        ns = cv.stamp_to_ns(msg.header.stamp)
        good += [('tensions', load_cells(robot, tensions + 2.0, ns)),
                 ('imu', imu(robot, pose[3:6], ns)), ('js', msg)]
    proc3, poses3, tensions3 = run(robot, good)
    assert calls and diagnostics(proc3)['fused samples'] == str(len(truth))
    assert np.abs(tensions3 - tensions0).max() > 0.01


def test_a_load_cell_with_a_wrong_offset_shows_in_its_normalized_residual(robot, truth):
    rng = np.random.default_rng(5)
    messages = []
    for k, (pose, tensions, la) in enumerate(truth[:PER_POSE]):
        ns = (k + 1) * STEP_NS
        reading = tensions + rng.normal(0.0, 0.3, 4)
        reading[1] += 15.0                                 # cable_2's offset is 15 N off
        messages += [('tensions', load_cells(robot, reading, ns)),
                     ('imu', imu(robot, pose[3:6], ns)), ('js', joint_state(robot, la, ns))]
    proc, poses, _ = run(robot, messages)
    assert np.isfinite(poses).all()
    d = diagnostics(proc)
    assert d['fused inputs'] == 'measured_tensions, imu'
    residual = {c: float(d[f'normalized residual measured_tensions {c}'])
                for c in robot.cable_names}
    assert residual['cable_2'] > 8.0, residual
    assert all(abs(v) < 0.5 * residual['cable_2'] for c, v in residual.items() if c != 'cable_2')
    tilt = [float(v) for v in d['normalized residual imu tilt'].split(',')]
    assert max(abs(v) for v in tilt) < 3.0
    lengths = [abs(float(d[f'normalized residual length {c}'])) for c in robot.cable_names]
    assert max(lengths) < 3.0


def test_the_published_covariance_includes_the_fused_inputs(robot, truth):
    pose, tensions, la = truth[0]
    base = [('js', joint_state(robot, la, STEP_NS))]
    fused = [('tensions', load_cells(robot, tensions, STEP_NS)),
             ('imu', imu(robot, pose[3:6], STEP_NS))] + base
    covariances, tension_std = [], []
    for messages in (base, fused):
        proc, _, _ = run(robot, messages)
        assert proc.covariance_ok
        covariances.append(np.array(proc.pose_cov_msg.pose.covariance).reshape(6, 6))
        d = diagnostics(proc)
        tension_std.append([float(d[f'tension std {c} (N)']) for c in robot.cable_names])
    unfused, with_sensors = covariances
    # the inclinometer and the load cells pin the ill-conditioned tilt / tension split
    assert with_sensors[3, 3] < 0.1 * unfused[3, 3] and with_sensors[4, 4] < 0.1 * unfused[4, 4]
    assert np.all(np.diag(with_sensors) <= np.diag(unfused) * (1 + 1e-9))
    assert np.all(np.array(tension_std[1]) < 0.3 * np.array(tension_std[0]))
    assert np.all(np.linalg.eigvalsh(with_sensors) > 0.0)


def test_near_singular_lengths_publish_with_load_cells_and_name_the_slack_cable_without(
        robot, truth):
    model = KinetostaticModel(robot)
    pose, tensions, la = truth[0]
    off = la + 1e-3 * DIAGONAL                   # lengths alone: no taut equilibrium
    assert not cold_start(model, off).acceptable
    ns = STEP_NS
    proc, poses, _ = run(robot, [('js', joint_state(robot, off, ns))])
    assert np.isnan(poses).all()
    assert 'slack' in proc.last_error and 'cable_4' in proc.last_error
    proc, poses, published = run(robot, [('tensions', load_cells(robot, tensions, ns)),
                                         ('js', joint_state(robot, off, ns))])
    assert np.isfinite(poses).all() and np.all(published > 0.0)
    result, xi, _ = proc.estimator.last_accepted
    assert model.stability_eigenvalue(result.pose, xi) > 0.0
    assert np.abs(result.pose[:3] - pose[:3]).max() < 5e-3
    d = diagnostics(proc)
    assert d['fused inputs'] == 'measured_tensions' and d['fusion cold starts'] == '1'


def test_fused_and_unfused_samples_alternate_and_diagnostics_follow(robot, truth):
    """last_accepted and the diagnostics name whichever path published last."""
    pose, tensions, la = truth[0]
    off = la + 1e-3 * DIAGONAL                   # lengths alone: no taut equilibrium
    ns = [k * STEP_NS for k in range(1, 6)]
    proc = FkProcessor(robot, solver='newton')
    est = proc.estimator
    assert proc.handle_tensions(load_cells(robot, tensions + 3.0, ns[0]))   # a disagreement
    assert proc.handle_joint_state(joint_state(robot, la, ns[0])) is not None
    fused_lengths = est.last_accepted[1].copy()
    assert not np.array_equal(fused_lengths, la)           # the fused state's xi(s, t)
    # an unfused sample (the load cells stale by then) is published by the solver
    assert proc.handle_joint_state(joint_state(robot, la, ns[0] + 10 ** 9)) is not None
    np.testing.assert_array_equal(est.last_accepted[1], la)
    assert diagnostics(proc)['fused inputs'] == 'none'
    # fused again, then an unfused sample that fails: the fused one stays the last published
    assert proc.handle_tensions(load_cells(robot, tensions + 3.0, ns[0] + 2 * 10 ** 9))
    assert proc.handle_joint_state(joint_state(robot, la, ns[0] + 2 * 10 ** 9)) is not None
    published = est.pose.copy()
    assert proc.handle_joint_state(joint_state(robot, off, ns[0] + 3 * 10 ** 9)) is None
    result, xi, _ = est.last_accepted
    np.testing.assert_array_equal(result.pose, published)
    np.testing.assert_array_equal(est.pose, published)
    d = diagnostics(proc)
    assert d['last status'] == 'slack' and d['stable'] == 'true'
    assert 'cable_4' in d['last error']
