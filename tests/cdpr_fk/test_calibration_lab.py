"""
The joint calibration of robot and a lab tracker's registration (frame, target, clock), in-process.

Data: a perturbed "true" robot held at random poses with quasi-static transitions, simulated
finely; a position-only tracker in its own frame (rotated, shifted), at its own rate, on its own
clock (offset and drift), measuring a reflector off P, with noise, a dropout and two outliers.
The readings are generated from the true pose at each tracker stamp through the true
registration (cdpr_fk.registration.predict_tracker, an independent path from the fit's).
"""
import numpy as np
import pytest

from cdpr_fk import simulation as sim
from cdpr_fk.calibration import calibrate, LabTracker, Measurements, NoiseModel
from cdpr_fk.calibration_data import pair_series
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes.sim_recording import (calibration_pose_waypoints, DEFAULT_TOLERANCES,
                                         perturbed_robot)
from cdpr_fk.parameters import ParameterSet
from cdpr_fk.registration import GROUPS, predict_tracker, Registration
from cdpr_fk.registration_fit import kabsch
from cdpr_fk.registration_interpolation import TrackerSamples
from cdpr_fk.robot import load_robot, packaged_robot_path

TRUE_REGISTRATION = Registration([1.2, -0.8, 0.05, 0.002, -0.003, 0.6], [0.03, -0.02, 0.12],
                                 clock_offset=0.0123, clock_drift_ppm=20.0)
NOISE = NoiseModel(tracker_std=10e-6, tracker_std_per_m=0.0)


def lab_recording(true, reg, poses=10, rate=50.0, tracker_rate=200.0, fine=4, seed=0,
                  faults=True):
    """Encoders at ``rate`` and tracker readings at its own rate and clock (see the module)."""
    model = KinetostaticModel(true)
    wp, _ = calibration_pose_waypoints(model, poses, seed, rate * fine, 0.3, 0.8)
    fine_truth = sim.simulate_path(model, wp, rate_hz=rate * fine)
    t_fine = np.arange(len(fine_truth)) / (rate * fine)
    truth = sim.simulate_path(model, wp[::fine], rate_hz=rate)
    t = np.arange(len(truth)) / rate
    rng = np.random.default_rng(seed)
    quantum = NoiseModel().encoder_std * np.sqrt(12)
    positions = (np.round((truth.undeformed_lengths - true.length_offset) / quantum) * quantum
                 / true.length_per_unit)
    # a reading stamped tau (tracker clock) sees the pose at the encoders' time t(tau)
    tau = np.arange(reg.truth_stamps(t[0]), reg.truth_stamps(t[-1]), 1.0 / tracker_rate)
    t_of = reg.clock_reference + (tau - reg.clock_offset - reg.clock_reference) / (
        1.0 + 1e-6 * reg.clock_drift_ppm)
    seen = np.stack([np.interp(t_of, t_fine, fine_truth.poses[:, c]) for c in range(6)], axis=1)
    y, _ = predict_tracker(seen, reg)
    y += rng.normal(0.0, NOISE.tracker_std, y.shape)
    keep = np.ones(len(tau), dtype=bool)
    if faults:
        y[[60, 300]] += [0.005, -0.003, 0.002]                     # two glitches
        keep = ~((t_of > 2.0) & (t_of < 2.3))                      # a dropout of 0.3 s
    samples = TrackerSamples.from_readings(tau[keep], y[keep], np.zeros((keep.sum(), 4)))
    meas = Measurements(positions, np.full((len(t), 6), np.nan), stamps=t)
    # the readings at the encoder stamps (tracker frame): for the data checks only
    meas.tracker_poses[:, :3] = pair_series(t, samples.stamps, samples.positions, 1e-3, 0.05)
    return meas, samples, truth


@pytest.fixture(scope='module')
def fitted():
    nominal = load_robot(packaged_robot_path('craft_like_4c'))
    true = perturbed_robot(nominal, DEFAULT_TOLERANCES, seed=3)
    meas, samples, truth = lab_recording(true, TRUE_REGISTRATION)
    lab = LabTracker(samples, Registration(), tuple(GROUPS))
    return nominal, true, truth, calibrate(nominal, meas, noise=NOISE, lab=lab)


def test_registration_clock_and_target_are_estimated_with_the_robot(fitted):
    nominal, true, truth, result = fitted
    reg = result.registration
    assert reg['position_only'] and reg['outliers'] == 2 and reg['dropouts'] > 0
    values = dict(zip(reg['names'], reg['values']))
    std = dict(zip(reg['names'], reg['std']))
    truth_values = dict(zip(reg['names'], TRUE_REGISTRATION.vector(reg['names'])))
    print({n: (round(values[n] - truth_values[n], 7), round(std[n], 7)) for n in values})
    # the clock: offset to a fraction of the 0.3 ms target, drift to ~1 ppm
    assert abs(values['clock_offset'] - 0.0123) < 3e-5
    assert abs(values['clock_drift'] - 20.0) < 1.0
    for name in values:
        assert abs(values[name] - truth_values[name]) < 4 * std[name], name
    assert 0.7 < result.chi_square_per_dof < 1.3
    pset = ParameterSet(nominal, result.names)
    z = (result.fitted - pset.vector(true)) / result.std
    assert np.all(np.abs(z) < 4.5), dict(zip(result.names, z.round(1)))


def test_the_gauge_is_fixed_by_the_priors_and_reported(fitted):
    # with the tracker's frame estimated too, nothing in the data fixes where the base frame
    # is (all exit points and the tracker frame moved together) or the platform frame (all
    # anchor points, centre of mass and target together): the priors do, the report says so,
    # and the frames stay where the priors put them instead of wandering
    nominal, true, truth, result = fitted
    gauge = {g['direction']: g for g in result.gauge}
    for axis in 'xyz':
        for frame, points in (('base', 'exit'), ('platform', 'anchor')):
            g = gauge[f'{frame} frame translation {axis}']
            assert g['fixed_by'] == f'the {points}-point priors' and g['data_over_prior'] < 0.2, g
    assert gauge['base frame rotation about z']['fixed_by'] == 'the exit-point priors'
    shift = (result.robot.exit_points - nominal.exit_points).mean(axis=0)
    assert np.all(np.abs(shift) < 2 * gauge['base frame translation x']['posterior_std'])
    # the registration is then off by the rigid motion that takes the true exit points to
    # the fitted ones (unknowable from these data), not by more
    R, t = kabsch(true.exit_points, result.robot.exit_points)
    expected = R @ TRUE_REGISTRATION.base_from_tracker[:3] + t
    fitted_position = np.array(result.registration['base_from_tracker'][:3])
    assert np.abs(fitted_position - expected).max() < 1e-3, (fitted_position - expected)


def test_lab_residual_jacobians_match_finite_differences():
    # the block's state and registration (frame, target, clock) columns against central
    # differences of its own residuals, on a short recording without faults
    from cdpr_fk.calibration_lab import LabTrackerResiduals
    from cdpr_fk.registration import pose_jacobian
    true = perturbed_robot(load_robot(packaged_robot_path('craft_like_4c')), DEFAULT_TOLERANCES,
                           seed=3)
    meas, samples, truth = lab_recording(true, TRUE_REGISTRATION, poses=3, faults=False)
    lab = LabTracker(samples, TRUE_REGISTRATION, tuple(GROUPS), position_only=True)
    block = LabTrackerResiduals(lab, meas, NOISE, 0, len(lab.names))
    X = np.concatenate([truth.poses, truth.tensions], axis=1)
    X[:, 3:6] += 0.01
    theta = TRUE_REGISTRATION.vector(lab.names)
    r, A, B = block.evaluate(theta, true, X, True, True)
    inner = slice(2, len(X) - 2)            # a member at the span's ends flips with the clock
    # the pose columns are cdpr_fk.registration.pose_jacobian's, scaled
    scale = np.abs(A[:, 0, 0] / TRUE_REGISTRATION.rotation.T[0, 0])
    np.testing.assert_allclose(A[:, :, :6], scale[:, None, None] * pose_jacobian(
        X[:, :6], TRUE_REGISTRATION), rtol=1e-9, atol=1e-9 * np.abs(A).max())

    def residuals(th, states):
        return block.evaluate(th, true, states, False, False)[0][inner]
    for j in range(6):
        h = 1e-7
        dx = np.zeros_like(X)
        dx[:, j] = h
        fd = (residuals(theta, X + dx) - residuals(theta, X - dx)) / (2 * h)
        np.testing.assert_allclose(A[inner, :, j], fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())
    for j, name in enumerate(lab.names):
        h = 1e-3 if name == 'clock_drift' else 1e-7
        dt = np.zeros_like(theta)
        dt[j] = h
        fd = (residuals(theta + dt, X) - residuals(theta - dt, X)) / (2 * h)
        np.testing.assert_allclose(B[inner, :, j], fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max(),
                                   err_msg=name)
