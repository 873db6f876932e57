"""
The fused static solve (cdpr_fk.fusion, cdpr_fk.fusion_kernel) against independent truth.

* the same weighted least squares written out with numpy and scipy
  (scipy.optimize.least_squares, bounds t >= 0 with load cells): the model's
  residuals through KinetostaticModel.split_residuals divided by the stds,
  the load cells, and the IMU as a Mahalanobis distance of the up vector
  with the pseudo-inverse of its rank-2 covariance (scipy's Rotation for the
  up vector, not cdpr_fk.rotation / sensors);
* the covariance against a Monte Carlo of the input noise (errors in fixed
  axes through scipy's Rotation), and, with no sensor row, against the
  first-order covariance of cdpr_fk.uncertainty (the square system);
* the IMU whitening against the pseudo-inverse of the projected covariance;
* near-singular lengths of the UNIBO-like robot: no taut equilibrium from the
  lengths alone; with the load cells or the IMU a stable one; with the IMU
  and lengths far off, the status names the slack cable.
"""
import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from cdpr_fk.covariance_scoring import pose_errors
from cdpr_fk.fusion import FusionProblem, noise_weights
from cdpr_fk.fusion_kernel import HAS_IMU, IMU_ORIENTATION, imu_rows_setup
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import gravity_equilibrium
from cdpr_fk.solvers import cold_start
from cdpr_fk.uncertainty import CovarianceEstimator

G = 9.81
LENGTH_STD, WRENCH_STD = 1e-4, (0.1, 0.01)
TENSION_STD = 1.0
TILT_STD = np.radians(0.02)
DIAGONAL = np.array([-1.0, 1.0, -1.0, 1.0])     # moves the weight between the diagonals


@pytest.fixture(scope='module')
def case():
    robot = load_robot(packaged_robot_path('uacdpr_like_4c'))
    model = KinetostaticModel(robot)
    pose, tensions = gravity_equilibrium(model, np.array([-0.25, -0.13, 1.17, 0.0, 0.0, 0.0058]))
    lengths = model.undeformed_lengths(pose, tensions)
    mount = Rotation.from_euler('xyz', robot.imu.orientation).as_matrix()
    return robot, model, pose, tensions, lengths, mount


def up_in_imu(rpy, mount):
    """Base e_z in the IMU frame, with scipy's rotations (extrinsic xyz = Rz Ry Rx)."""
    return mount.T @ Rotation.from_euler('xyz', rpy).as_matrix().T @ np.array([0.0, 0.0, 1.0])


def imu_reading(rpy, mount, noise=np.zeros(3)):
    """A specific-force reading at rest (+g up) and its covariance (m^2/s^4)."""
    return (HAS_IMU, G * up_in_imu(rpy, mount) + noise, np.eye(3) * (G * TILT_STD) ** 2)


def scipy_fused(model, mount, lengths, y0, measured=None, imu=None):
    """The fused weighted least squares written out independently: (solution y (6+m,), cost)."""
    m = model.num_cables
    stds = np.concatenate([np.full(m, LENGTH_STD), np.repeat(WRENCH_STD, 3)])
    if imu is not None:
        f, cov = imu[1], imu[2]
        um = f / np.linalg.norm(f)
        proj = np.eye(3) - np.outer(um, um)
        w, v = np.linalg.eigh(proj @ cov @ proj / (f @ f))
        keep = w > 1e-6 * w.max()
        whiten = (v[:, keep] / np.sqrt(w[keep])).T          # whiten^T whiten = pinv(cov_u)

    def fun(y):
        length, wrench = model.split_residuals(model.residuals(y[:6], y[6:], lengths))
        out = [np.concatenate([length, wrench]) / stds]
        if measured is not None:
            out.append((measured - y[6:]) / TENSION_STD)
        if imu is not None:
            out.append(whiten @ (um - up_in_imu(y[3:6], mount)))
        return np.concatenate(out)

    lower = np.full(6 + m, -np.inf)
    if measured is not None:
        lower[6:] = 0.0
    y0 = np.array(y0, dtype=float)
    y0[6:] = np.maximum(y0[6:], lower[6:])
    sol = least_squares(fun, y0, bounds=(lower, np.inf), method='trf', x_scale='jac',
                        xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    return sol.x, 2.0 * sol.cost


@pytest.mark.parametrize('offset_mm, inputs', [(1.0, 'both'), (1.0, 'imu'), (0.3, 'tensions'),
                                               (8.0, 'tensions')])
def test_fused_solve_is_the_weighted_least_squares_of_the_stated_rows(case, offset_mm, inputs):
    robot, model, pose, tensions, lengths, mount = case
    la = lengths + 1e-3 * offset_mm * DIAGONAL          # lengths that disagree with the rest
    measured = tensions + np.array([0.8, -0.5, 0.3, -0.9]) if inputs != 'imu' else None
    imu = imu_reading(pose[3:6], mount, np.array([0.002, -0.001, 0.0])) \
        if inputs != 'tensions' else None
    problem = FusionProblem(model, robot.imu)
    problem.set_noise(LENGTH_STD, WRENCH_STD)
    status = problem.solve(la, None, pose, tensions, measured,
                           None if measured is None else np.full(4, TENSION_STD ** 2), imu)
    assert problem.converged and status == 0, problem.result(la).message
    reference, cost = scipy_fused(model, mount, la, np.concatenate([pose, tensions]), measured,
                                  imu)
    y = problem.out[:10]
    assert problem.cost <= cost * (1.0 + 1e-10)                  # at least as low as scipy's
    assert np.abs(y[:3] - reference[:3]).max() < 1e-7            # m
    assert np.abs(y[3:6] - reference[3:6]).max() < 1e-7          # rad
    assert np.abs(y[6:] - reference[6:]).max() < 1e-4            # N (std ~1 N)
    if offset_mm == 8.0:      # far off: the bound holds cable_4 at zero tension
        assert y[9] == 0.0 and reference[9] == pytest.approx(0.0, abs=1e-9)


def test_imu_whitening_is_the_pseudo_inverse_of_the_projected_covariance():
    rng = np.random.default_rng(3)
    for flags in (HAS_IMU, HAS_IMU | IMU_ORIENTATION):
        for _ in range(5):
            um_true = rng.normal(size=3)
            um_true /= np.linalg.norm(um_true)
            B = rng.normal(size=(3, 3))
            cov = B @ B.T * 1e-3
            if flags & IMU_ORIENTATION:
                q = Rotation.random(random_state=rng)
                vec = q.as_quat()                               # (x, y, z, w)
                um_true = q.as_matrix()[2]                      # R^T e_z = row 2 of R
                var = max(cov[0, 0], cov[1, 1])
                cov_u = var * (np.eye(3) - np.outer(um_true, um_true))
            else:
                vec = 7.0 * um_true
                proj = np.eye(3) - np.outer(um_true, um_true)
                cov_u = proj @ cov @ proj / 49.0
            um, A = np.empty(3), np.empty((2, 3))
            assert imu_rows_setup(flags, vec, cov, 0.0, um, A)
            np.testing.assert_allclose(um, um_true, atol=1e-12)
            np.testing.assert_allclose(A.T @ A, np.linalg.pinv(cov_u, rcond=1e-9),
                                       rtol=1e-7, atol=1e-6 * np.abs(A.T @ A).max())
            np.testing.assert_allclose(A @ um, 0.0, atol=1e-9 * np.abs(A).max())


def test_without_sensor_rows_the_covariance_is_the_first_order_one_of_uncertainty(case):
    robot, model, pose, tensions, lengths, mount = case
    problem = FusionProblem(model, robot.imu)
    problem.set_noise(LENGTH_STD, WRENCH_STD)
    assert problem.solve(lengths, None, pose, tensions, want_covariance=True) == 0
    np.testing.assert_allclose(problem.out[:6], pose, atol=1e-9)
    np.testing.assert_allclose(problem.out[6:10], tensions, atol=1e-6)
    est = CovarianceEstimator(model, LENGTH_STD, WRENCH_STD)
    assert est.compute(pose, tensions, lengths, None)
    np.testing.assert_allclose(problem.pose_covariance, est.pose_covariance, rtol=1e-6,
                               atol=1e-9 * np.abs(est.pose_covariance).max())
    np.testing.assert_allclose(problem.tension_covariance, est.tension_covariance, rtol=1e-6,
                               atol=1e-9 * np.abs(est.tension_covariance).max())


def test_covariance_of_the_fused_estimate_matches_a_monte_carlo(case):
    """NEES of 400 noisy solves near 6 and the per-axis variances within 25 %."""
    robot, model, pose, tensions, lengths, mount = case
    wrench = model.gravity_wrench(pose)           # a wrench input, so that it can be noisy
    problem = FusionProblem(model, robot.imu)
    problem.set_noise(LENGTH_STD, WRENCH_STD)
    variances = np.full(4, TENSION_STD ** 2)
    assert problem.solve(lengths, wrench, pose, tensions, tensions, variances,
                         imu_reading(pose[3:6], mount), want_covariance=True) == 0
    predicted = problem.pose_covariance.copy()
    rng = np.random.default_rng(11)
    wrench_std = np.repeat(WRENCH_STD, 3)
    estimates = []
    for _ in range(400):
        imu = imu_reading(pose[3:6], mount, rng.normal(0.0, G * TILT_STD, 3))
        status = problem.solve(lengths + rng.normal(0.0, LENGTH_STD, 4),
                               wrench + rng.normal(0.0, 1.0, 6) * wrench_std, pose, tensions,
                               tensions + rng.normal(0.0, TENSION_STD, 4), variances, imu)
        assert status == 0
        estimates.append(problem.out[:6].copy())
    errors = pose_errors(np.array(estimates), np.tile(pose, (400, 1)))
    nees = np.einsum('ni,ij,nj->n', errors, np.linalg.inv(predicted), errors)
    assert abs(nees.mean() - 6.0) < 0.8
    ratio = np.diag(np.cov(errors.T)) / np.diag(predicted)
    assert np.all((ratio > 0.75) & (ratio < 1.33)), ratio


def test_weights_divide_the_model_rows_by_the_stated_stds(case):
    robot, model, pose, tensions, lengths, _ = case
    w = noise_weights(model, 2e-4, (0.5, 0.05))
    res = model.residuals(pose, tensions + 1.0, lengths + 1e-3)
    length, wrench = model.split_residuals(res)
    np.testing.assert_allclose(w * res, np.concatenate([length / 2e-4, wrench[:3] / 0.5,
                                                        wrench[3:] / 0.05]), rtol=1e-12)
    with pytest.raises(ValueError, match='uncertainty.length_std'):
        noise_weights(model, [1e-4, 1e-4], (0.1, 0.01))


def test_near_singular_lengths_are_solved_with_the_fused_inputs(case):
    """Lengths alone: no taut equilibrium; with load cells or the IMU: a stable, upright one."""
    robot, model, pose, tensions, lengths, mount = case
    la = lengths + 1e-3 * DIAGONAL
    alone = cold_start(model, la)
    assert alone.status == 'slack' and 'cable_4' in alone.message
    problem = FusionProblem(model, robot.imu)
    for measured, imu in ((tensions, None), (None, imu_reading(pose[3:6], mount))):
        status = problem.solve(la, None, pose, tensions, measured,
                               None if measured is None else np.full(4, TENSION_STD ** 2), imu)
        result = problem.result(la)
        assert status == 0 and result.acceptable, result.message
        xi = model.undeformed_lengths(result.pose, result.tensions)
        assert model.stability_eigenvalue(result.pose, xi) > 0.0
        assert np.cos(result.pose[3]) * np.cos(result.pose[4]) > 0.0
        assert np.all(result.tensions > 0.0)
        assert np.abs(result.pose[:3] - pose[:3]).max() < 5e-3


def test_where_nothing_works_the_status_names_the_slack_cable(case):
    robot, model, pose, tensions, lengths, mount = case
    la = lengths + 8e-3 * DIAGONAL
    problem = FusionProblem(model, robot.imu)
    status = problem.solve(la, None, pose, tensions, imu=imu_reading(pose[3:6], mount))
    result = problem.result(la)
    assert result.status == 'slack' and status == 4
    assert 'cable_4' in result.message and 'slack' in result.message
