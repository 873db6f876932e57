"""
The tracker's measurement model, its interpolation and Jacobians, against independent truth.

Truth: scipy's Slerp and Rotation (an implementation that is not ours), 4x4
homogeneous transforms built from scipy's Euler angles, central finite
differences.
"""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from cdpr_fk.registration import (orientation_status, parameter_names, platform_truth,
                                  predict_tracker, Registration, RegistrationError,
                                  rotation_residuals, tracker_jacobians)
from cdpr_fk.registration_interpolation import (clock_jacobian, interpolate_truth, slerp,
                                                TrackerSamples)

REG = Registration([0.04, -0.03, 0.02, 0.02, -0.015, 0.05], [0.02, -0.03, 0.05],
                   0.0037, 20.0, 1.5)
MARKER = Registration(REG.base_from_tracker, [0.02, -0.03, 0.05, 0.1, -0.2, 0.3])


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.4, 0.4, (n, 2)), rng.uniform(0.7, 1.4, n),
                            rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(-3, 3, n)])


def _transform(pose):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler('xyz', pose[3:]).as_matrix()   # extrinsic xyz = Rz Ry Rx
    T[:3, 3] = pose[:3]
    return T


def test_slerp_matches_scipy():
    rng = np.random.default_rng(1)
    a = Rotation.random(200, random_state=2)
    b = Rotation.random(200, random_state=3)
    u = rng.uniform(0, 1, 200)
    got = slerp(a.as_quat(), -b.as_quat(), u)      # a sign flip must not change the result
    for k in range(200):
        want = Slerp([0.0, 1.0], Rotation.concatenate([a[k], b[k]]))([u[k]])
        assert (Rotation.from_quat(got[k]) * want.inv()).magnitude()[0] < 1e-12
    # nearly identical rotations (the small-angle branch) and the end points
    c = (Rotation.from_rotvec([1e-10, 0, 0]) * a[:1]).as_quat()
    assert np.allclose(slerp(a.as_quat()[:1], c, [0.5]), a.as_quat()[:1], atol=1e-12)
    assert np.allclose(np.abs(slerp(a.as_quat()[:3], b.as_quat()[:3], [0, 0, 0])),
                       np.abs(a.as_quat()[:3]), atol=1e-14)


def test_interpolation_positions_orientations_gaps_and_snapping():
    t = np.array([0.0, 0.004, 0.008, 0.012, 0.2, 0.204])      # a 188 ms dropout
    p = np.column_stack([t * 2.0, -t, t * t])
    rot = Rotation.from_rotvec(np.column_stack([t * 3, t, -2 * t]) * 10)
    q = rot.as_quat()
    samples = TrackerSamples.from_readings(t[::-1], p[::-1], q[::-1])   # any order in
    query = np.array([-0.001, 0.0, 0.001, 0.006, 0.012, 0.1, 0.202, 0.204, 0.3])
    out = interpolate_truth(samples, query, max_gap=0.05)
    assert out.valid.tolist() == [False, True, True, True, True, False, True, True, False]
    v = out.valid
    assert np.allclose(out.positions[v, 0], 2 * query[v], atol=1e-15)
    # positions are linear between samples, not the quadratic itself
    assert out.positions[2, 2] == pytest.approx(0.25 * 0.004 ** 2, rel=1e-12)
    want = Slerp(t, rot)(query[v])
    assert np.all((Rotation.from_quat(out.quaternions[v]) * want.inv()).magnitude() < 1e-12)
    assert np.allclose(out.linear_velocity[2], [2.0, -1.0, 0.004])
    w = Rotation.from_quat(q[1]) * Rotation.from_quat(q[0]).inv()
    assert np.allclose(out.angular_velocity[2], w.as_rotvec() / 0.004)
    # exactly on the last sample before the dropout: matched although the gap is too long
    assert interpolate_truth(samples, [0.012], max_gap=0.001).valid[0]
    # snapping: within the tolerance the sample is taken as it is
    snap = interpolate_truth(samples, [0.00405], max_gap=0.05, snap_tolerance=1e-4)
    assert np.array_equal(snap.positions[0], p[1])
    assert not np.array_equal(interpolate_truth(samples, [0.00405]).positions[0], p[1])
    # zero quaternions: no orientation, position still interpolated
    q0 = q.copy()
    q0[2] = 0.0
    z = interpolate_truth(TrackerSamples.from_readings(t, p, q0), [0.006, 0.002])
    assert z.valid.all() and z.has_orientation.tolist() == [False, True]


def test_from_readings_drops_non_finite_and_repeated_stamps():
    t = np.array([0.0, 0.01, 0.01, 0.02, 0.03])
    p = np.ones((5, 3))
    p[3, 1] = np.nan
    q = np.tile([0, 0, 0, 1.0], (5, 1))
    q[4, 2] = np.inf
    s = TrackerSamples.from_readings(t, p, q)
    assert s.dropped == {'non_finite': 1, 'duplicate_stamp': 1}
    assert s.stamps.tolist() == [0.0, 0.01, 0.03]
    assert s.carries_orientation.tolist() == [True, True, False]


@pytest.mark.parametrize('reg', [REG, MARKER], ids=['reflector', 'marker_body'])
def test_prediction_against_homogeneous_transforms(reg):
    poses = _poses(20)
    y, q = predict_tracker(poses, reg)
    T_bt = _transform(reg.base_from_tracker)
    d = np.zeros(6)
    d[:len(reg.target_offset)] = reg.target_offset
    for k, s in enumerate(poses):
        T = np.linalg.inv(T_bt) @ _transform(s) @ _transform(d)   # target in the tracker
        assert np.allclose(y[k], T[:3, 3], atol=1e-14)
        assert (Rotation.from_quat(q[k]) * Rotation.from_matrix(T[:3, :3]).inv()).magnitude() \
            < 1e-12


def _rotation_fd(f, x, h):
    """Columns of log(Q(x + h e_j) Q(x - h e_j)^T) / 2h."""
    cols = []
    for j in range(len(x)):
        e = np.zeros(len(x))
        e[j] = h
        a, b = Rotation.from_quat(f(x + e)), Rotation.from_quat(f(x - e))
        cols.append((a * b.inv()).as_rotvec() / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize('reg', [REG, MARKER], ids=['reflector', 'marker_body'])
def test_jacobians_against_finite_differences(reg):
    poses = _poses(4, seed=5)
    J_pose, J_reg = tracker_jacobians(poses, reg, orientation=True)
    names = parameter_names(('base_from_tracker', 'target_offset'), reg.marker_body)
    assert J_reg.shape == (4, 6, len(names)) and J_pose.shape == (4, 6, 6)
    h = 1e-6
    for k, s in enumerate(poses):
        def pos_of_pose(x):
            return predict_tracker(x[None], reg)[0][0]

        def rot_of_pose(x):
            return predict_tracker(x[None], reg)[1][0]

        def pos_of_reg(x):
            return predict_tracker(s[None], reg.with_vector(names, x))[0][0]

        def rot_of_reg(x):
            return predict_tracker(s[None], reg.with_vector(names, x))[1][0]

        x = reg.vector(names)
        fd_pose = np.stack([(pos_of_pose(s + h * e) - pos_of_pose(s - h * e)) / (2 * h)
                            for e in np.eye(6)], axis=1)
        fd_reg = np.stack([(pos_of_reg(x + h * e) - pos_of_reg(x - h * e)) / (2 * h)
                           for e in np.eye(len(x))], axis=1)
        assert np.allclose(J_pose[k, :3], fd_pose, atol=1e-8)
        assert np.allclose(J_reg[k, :3], fd_reg, atol=1e-8)
        assert np.allclose(J_pose[k, 3:], _rotation_fd(rot_of_pose, s, h), atol=1e-8)
        assert np.allclose(J_reg[k, 3:], _rotation_fd(rot_of_reg, x, h), atol=1e-8)
    # position-only: the first three rows
    J3, R3 = tracker_jacobians(poses, reg)
    assert np.array_equal(J3, J_pose[:, :3]) and np.array_equal(R3, J_reg[:, :3])


def test_clock_jacobian_against_finite_differences():
    t = np.arange(0.0, 2.0, 0.004)
    p = np.column_stack([np.sin(3 * t), t * t, np.cos(t)])
    q = Rotation.from_rotvec(np.column_stack([np.sin(t), t, 0.2 * t])).as_quat()
    samples = TrackerSamples.from_readings(t, p, q)
    est = np.array([0.3011, 0.9017, 1.5023])        # not near a sample or a segment end
    reg = Registration(clock_offset=0.0003, clock_drift_ppm=50.0, clock_reference=0.1)
    truth = interpolate_truth(samples, reg.truth_stamps(est))
    J = clock_jacobian(truth, est, reg, orientation=True)
    for j, (name, h) in enumerate((('clock_offset', 1e-7), ('clock_drift', 1e-2))):
        x = reg.vector([name])[0]
        a = interpolate_truth(samples, reg.with_vector([name], [x + h]).truth_stamps(est))
        b = interpolate_truth(samples, reg.with_vector([name], [x - h]).truth_stamps(est))
        assert np.allclose(J[:, :3, j], (a.positions - b.positions) / (2 * h), rtol=1e-6)
        rot = (Rotation.from_quat(a.quaternions) * Rotation.from_quat(b.quaternions).inv())
        assert np.allclose(J[:, 3:, j], rot.as_rotvec() / (2 * h), rtol=1e-5, atol=1e-12)


def test_platform_truth_inverts_the_prediction():
    poses = _poses(30, seed=7)
    for reg in (REG, MARKER):
        y, q = predict_tracker(poses, reg)
        back = platform_truth(y, q, reg, np.zeros_like(poses))
        assert np.allclose(back[:, :3], poses[:, :3], atol=1e-13)
        d = Rotation.from_euler('xyz', back[:, 3:]) * Rotation.from_euler('xyz', poses[:, 3:]).inv()
        assert d.magnitude().max() < 1e-12
    # position-only: P from the estimated orientation, angles NaN
    y, _ = predict_tracker(poses, REG)
    back = platform_truth(y, np.zeros((30, 4)), REG, poses)
    assert np.allclose(back[:, :3], poses[:, :3], atol=1e-13) and np.isnan(back[:, 3:]).all()
    # and it needs that orientation: a level platform puts P elsewhere
    level = poses.copy()
    level[:, 3:] = 0.0
    assert np.abs(platform_truth(y, np.zeros((30, 4)), REG, level)[:, :3] - poses[:, :3]).max() \
        > 1e-3


def test_rotation_residuals_are_the_rotation_between():
    a = Rotation.random(5, random_state=4)
    e = Rotation.from_rotvec(np.full((5, 3), 1e-3))
    r = rotation_residuals((e * a).as_quat(), a.as_matrix())
    assert np.allclose(r, 1e-3, atol=1e-15)


def test_orientation_status_zero_identity_and_real():
    n = 50
    moving = np.column_stack([np.linspace(0, 0.01, n), np.zeros(n), np.linspace(0, 0.05, n)])
    still = np.zeros((n, 3))
    zeros = np.zeros((n, 4))
    ident = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    s = orientation_status(zeros, moving)
    assert s.position_only and 'zero' in s.reason and not s.has_orientation.any()
    s = orientation_status(ident, moving)
    assert s.position_only and 'position-only' in s.reason and 'deg' in s.reason
    assert not s.has_orientation.any()
    # an identity that agrees with a platform that does not turn is a 6-DOF reading
    s = orientation_status(ident, still)
    assert not s.position_only and s.has_orientation.all() and s.reason is None
    real = Rotation.from_euler('xyz', moving).as_quat()
    assert not orientation_status(real, moving).position_only


def test_bad_values_name_the_field():
    with pytest.raises(RegistrationError, match='base_from_tracker'):
        Registration([0, 0, 0])
    with pytest.raises(RegistrationError, match='target_offset'):
        Registration(target_offset=[0, 0, math.nan])
    with pytest.raises(RegistrationError, match='clock_drift_ppm'):
        Registration(clock_drift_ppm=math.inf)
    with pytest.raises(RegistrationError, match='unknown registration group'):
        parameter_names(['base_from_tracker', 'tracker_frame'])
