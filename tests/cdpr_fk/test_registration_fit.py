"""
Registration estimation on synthetic data with a known answer.

The truth is an analytic platform motion (sums of sines) sampled by a
"tracker" at its own rate on its own clock, in its own frame, measuring a
target off P, with Gaussian noise; the tracker's stamps are made by inverting
the clock model directly (tau = ref + (s - ref - offset) / (1 + drift)).
Recovered parameters must be within a few of their reported standard
deviations of the truth; fits that leave a parameter out must be visibly
wrong (so the tests can fail).
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cdpr_fk.registration import predict_tracker, Registration, RegistrationError
from cdpr_fk.registration_fit import fit_registration
from cdpr_fk.registration_interpolation import TrackerSamples

ALL = ['base_from_tracker', 'target_offset', 'clock_offset', 'clock_drift']
TRUE = Registration([0.04, -0.03, 0.02, 0.02, -0.015, 0.05], [0.02, -0.03, 0.05], 0.0037, 20.0)


def motion(t, scale=1.0):
    """Platform poses (N, 6) along a smooth path, t in s; ``scale`` slows it down."""
    t = np.asarray(t) * scale
    return np.column_stack([0.3 * np.sin(0.5 * t), 0.2 * np.sin(0.7 * t + 1),
                            1.0 + 0.2 * np.sin(0.3 * t), 0.03 * np.sin(0.9 * t),
                            0.02 * np.sin(1.1 * t + 0.3), 0.1 * np.sin(0.4 * t)])


def tracker_readings(reg, duration, rate, noise, seed, scale=1.0, six_dof=False,
                     angle_noise=0.0):
    """Stamps on the tracker clock, readings in the tracker frame (zero quaternions: 3-DOF)."""
    rng = np.random.default_rng(seed)
    stamps = np.arange(-0.5, duration + 0.5, 1.0 / rate)
    tau = reg.clock_reference + (stamps - reg.clock_reference - reg.clock_offset) / (
        1.0 + 1e-6 * reg.clock_drift_ppm)
    y, q = predict_tracker(motion(tau, scale), reg)
    y = y + rng.normal(0.0, noise, y.shape)
    if six_dof:
        q = (Rotation.from_rotvec(rng.normal(0.0, angle_noise, y.shape))
             * Rotation.from_quat(q)).as_quat()
    else:
        q = np.zeros_like(q)
    return stamps, y, q


def _check(fit, truth, names, within=4.0):
    got, want = fit.registration.vector(names), truth.vector(names)
    err = (got - want) / np.array([fit.std_of(n) for n in names])
    assert np.all(np.abs(err) < within), dict(zip(names, err.round(2)))
    return err


def test_recovers_registration_target_and_clock_with_noise():
    est_t = np.arange(0.0, 30.0, 0.01)                 # encoders at 100 Hz
    stamps, y, q = tracker_readings(TRUE, 30.0, 250.0, 10e-6, seed=1)
    fit = fit_registration(est_t, motion(est_t), TrackerSamples.from_readings(stamps, y, q),
                           Registration(), ALL)
    assert fit.converged and fit.outliers == 0 and not fit.orientation_used
    assert fit.samples == len(est_t)
    _check(fit, TRUE, fit.names)
    assert fit.std_of('clock_offset') < 1e-5 and fit.std_of('base_from_tracker.x') < 1e-5
    assert 0.8 < fit.chi2_per_dof < 1.2
    # interpolating between two noisy readings averages them: sigma sqrt(2/3) on average
    assert fit.scale[0] == pytest.approx(10e-6 * np.sqrt(2 / 3), rel=0.1)


def test_outliers_are_rejected_and_counted():
    rng = np.random.default_rng(3)
    est_t = np.arange(0.0, 24.0, 0.01)
    stamps, y, q = tracker_readings(TRUE, 24.0, 250.0, 10e-6, seed=2)
    bad = rng.choice(len(stamps), 18, replace=False)          # 3 per mille
    direction = rng.normal(size=(18, 3))
    y[bad] += direction / np.linalg.norm(direction, axis=1)[:, None] * rng.uniform(
        0.005, 0.03, 18)[:, None]
    tracker = TrackerSamples.from_readings(stamps, y, q)
    fit = fit_registration(est_t, motion(est_t), tracker, Registration(), ALL)
    _check(fit, TRUE, fit.names)
    # each bad reading spoils the estimates interpolated from it (1 or 2 of them), no others
    t_bad = stamps[bad]
    near = np.array([np.any(np.abs(tau - t_bad) < 0.004) for tau in TRUE.truth_stamps(est_t)])
    assert fit.outliers == near.sum()
    assert np.array_equal(fit.outlier_mask, near)
    # least squares (no robust loss, no rejection) is pulled off by them
    plain = fit_registration(est_t, motion(est_t), tracker, Registration(), ALL, huber=1e9,
                             outlier_threshold=0.0)
    assert plain.outliers == 0
    assert np.abs(plain.registration.vector(fit.names) - TRUE.vector(fit.names)).max() > \
        10 * np.abs(fit.registration.vector(fit.names) - TRUE.vector(fit.names)).max()
    # the Huber loss alone (no rejection) bounds their pull
    huber_only = fit_registration(est_t, motion(est_t), tracker, Registration(), ALL,
                                  outlier_threshold=0.0)
    assert huber_only.outliers == 0
    _check(huber_only, TRUE, fit.names)


def test_least_squares_std_is_the_classical_one_scaled_by_chi2():
    """Without the robust loss: the optimum and covariance of scipy's least_squares."""
    from scipy.optimize import least_squares

    from cdpr_fk.registration_interpolation import interpolate_truth
    rng = np.random.default_rng(7)
    est_t = np.arange(0.0, 6.0, 0.02)
    stamps, y, q = tracker_readings(TRUE, 6.0, 100.0, 0.0, seed=1)
    y += rng.laplace(0.0, 10e-6, y.shape)      # heavy tails: chi-square/dof is not 1
    tracker = TrackerSamples.from_readings(stamps, y, q)
    fit = fit_registration(est_t, motion(est_t), tracker, Registration(), ALL[:3], huber=1e9,
                           outlier_threshold=0.0)

    def residuals(x):
        reg = fit.registration.with_vector(fit.names, x)
        truth = interpolate_truth(tracker, reg.truth_stamps(est_t))
        return (truth.positions - predict_tracker(motion(est_t), reg)[0]).ravel()

    sol = least_squares(residuals, fit.registration.vector(fit.names), method='lm',
                        x_scale='jac')
    n, p = sol.jac.shape
    cov = np.linalg.inv(sol.jac.T @ sol.jac) * (sol.fun @ sol.fun) / (n - p)
    assert abs(fit.chi2_per_dof - 1.0) > 0.1
    assert np.allclose(sol.x, fit.registration.vector(fit.names), rtol=0, atol=1e-3 * fit.std)
    assert np.allclose(np.sqrt(np.diag(cov)), fit.std, rtol=2e-3)


def test_drift_fit_removes_the_bias_of_a_constant_offset():
    # 20 ppm over 10 minutes: 12 ms at the end; a slow motion (at most 0.045 m/s)
    reg = Registration(TRUE.base_from_tracker, TRUE.target_offset, 0.0037, 20.0)
    est_t = np.arange(0.0, 600.0, 0.2)
    stamps, y, q = tracker_readings(reg, 600.0, 25.0, 10e-6, seed=4, scale=0.3)
    tracker = TrackerSamples.from_readings(stamps, y, q)
    with_drift = fit_registration(est_t, motion(est_t, 0.3), tracker, Registration(), ALL)
    _check(with_drift, reg, with_drift.names)
    offset_only = fit_registration(est_t, motion(est_t, 0.3), tracker, Registration(),
                                   ALL[:3])
    geometry = [n for n in offset_only.names if '.' in n]
    err = offset_only.registration.vector(geometry) - reg.vector(geometry)
    # a constant offset biases the frames by tenths of a millimetre here (measured 0.22 mm),
    # more than 5 of its own (inflated) sigmas, and leaves residuals ten times the noise
    assert np.abs(err[:3]).max() > 1e-4
    assert np.max(np.abs(err) / [offset_only.std_of(n) for n in geometry]) > 5
    assert offset_only.scale[0] > 5 * with_drift.scale[0]
    assert np.abs(with_drift.registration.vector(geometry) - reg.vector(geometry))[:3].max() \
        < 1e-5


def test_six_dof_marker_body_with_orientation_residuals():
    reg = Registration([0.5, -1.0, 0.1, 0.1, -0.05, 1.2], [0.03, 0.01, 0.06, 0.2, -0.1, 0.4],
                       -0.002, 0.0)
    est_t = np.arange(0.0, 15.0, 0.01)
    stamps, y, q = tracker_readings(reg, 15.0, 100.0, 10e-6, seed=5, six_dof=True,
                                    angle_noise=np.radians(0.005))
    fit = fit_registration(est_t, motion(est_t), TrackerSamples.from_readings(stamps, y, q),
                           Registration(target_offset=np.zeros(6)), ALL[:3])
    assert fit.orientation_used
    assert fit.scale[1] == pytest.approx(np.radians(0.005) * np.sqrt(2 / 3), rel=0.15)
    assert len(fit.names) == 13
    _check(fit, reg, fit.names)


def test_far_tracker_frame_and_clock_from_the_closed_form_start():
    # a tracker upside down and turned (roll 2.8, yaw 3.1 rad), 2.5 m away, clocks 0.2 s apart
    reg = Registration([1.5, -2.0, 0.3, 2.8, 0.3, 3.1], [0.03, 0.01, 0.06], 0.2, 0.0)
    est_t = np.arange(0.0, 10.0, 0.01)
    stamps, y, q = tracker_readings(reg, 10.0, 100.0, 10e-6, seed=5)
    fit = fit_registration(est_t, motion(est_t), TrackerSamples.from_readings(stamps, y, q),
                           Registration(), ALL[:3])
    _check(fit, reg, fit.names)
    assert fit.iterations < 20        # Levenberg-Marquardt from identity needs ~90


def test_given_values_are_kept_and_too_few_samples_refused():
    est_t = np.arange(0.0, 5.0, 0.01)
    stamps, y, q = tracker_readings(TRUE, 5.0, 250.0, 10e-6, seed=6)
    tracker = TrackerSamples.from_readings(stamps, y, q)
    given = TRUE.with_vector(['clock_offset', 'clock_drift'], [0.0037, 20.0])
    fit = fit_registration(est_t, motion(est_t), tracker, given, ['target_offset'])
    assert fit.names == ['target_offset.x', 'target_offset.y', 'target_offset.z']
    assert np.array_equal(fit.registration.base_from_tracker, TRUE.base_from_tracker)
    assert fit.registration.clock_offset == 0.0037
    with pytest.raises(RegistrationError, match='matched samples'):
        fit_registration(est_t[:2], motion(est_t[:2]), tracker, Registration(), ALL)
    with pytest.raises(RegistrationError, match='unknown'):
        fit_registration(est_t, motion(est_t), tracker, Registration(), ['tracker'])
