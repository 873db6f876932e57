"""Calibration core on small synthetic data sets from a perturbed "true" robot."""
import numpy as np
import pytest

from cdpr_fk import simulation as sim
from cdpr_fk.calibration import (_Problem, average_holds, calibrate, CalibrationError,
                                 default_parameter_names, fk_errors, Measurements, NoiseModel)
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes.sim_recording import DEFAULT_TOLERANCES, perturbed_robot
from cdpr_fk.parameters import parameter_names, ParameterSet
from cdpr_fk.robot import load_robot, packaged_robot_path

TRACKER_STD = 10e-6          # m, per axis (the sim's Leica-like noise)
ANGLE_STD = np.radians(0.005)
CELL_STD = 1.0               # N


@pytest.fixture(scope='module')
def nominal():
    return load_robot(packaged_robot_path('craft_like_4c'))


@pytest.fixture(scope='module')
def true_robot(nominal):
    return perturbed_robot(nominal, DEFAULT_TOLERANCES, seed=3)


def _random_poses(model, count, seed):
    rng = np.random.default_rng(seed)
    centre = model.exit_points[:, :2].mean(axis=0)
    out = []
    while len(out) < count:
        wp = np.zeros(6)
        wp[:2] = centre + rng.uniform([-0.4, -0.3], [0.4, 0.3])
        wp[2], wp[5] = rng.uniform(0.75, 1.45), rng.uniform(-0.04, 0.04)
        try:
            if sim.simulate_path(model, wp[None]).valid.all():
                out.append(wp)
        except sim.InfeasiblePose:
            pass
    return sim.simulate_path(model, np.array(out))


def _measure(robot, path, seed, cells=True):
    rng = np.random.default_rng(seed)
    n = len(path)
    # quantized encoders (15.3 um, the NoiseModel default's quantum): the fit's encoder std
    quantum = NoiseModel().encoder_std * np.sqrt(12)
    la = path.undeformed_lengths - robot.length_offset
    q = np.round(la / quantum) * quantum / robot.length_per_unit
    poses = path.poses.copy()
    poses[:, :3] += rng.normal(0, TRACKER_STD, (n, 3))
    poses[:, 3:] += rng.normal(0, ANGLE_STD, (n, 3))
    ten = path.tensions + rng.normal(0, CELL_STD, path.tensions.shape) if cells else None
    return Measurements(q, poses, ten)


NOISE = NoiseModel(tracker_std=TRACKER_STD, tracker_std_per_m=0.0,
                   tracker_angle_std=ANGLE_STD, load_cell_std=CELL_STD)


@pytest.fixture(scope='module')
def fitted(nominal, true_robot):
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 30, seed=1), seed=2)
    return meas, calibrate(nominal, meas, noise=NOISE)


def test_recovers_the_true_robot_within_its_uncertainty(nominal, true_robot, fitted):
    meas, result = fitted
    pset = ParameterSet(nominal, result.names)
    error = result.fitted - pset.vector(true_robot)
    z = error / result.std
    # every parameter within 4.5 sigma and the normalized errors of unit size on average:
    # a wrong Jacobian, weight or covariance breaks one of these
    assert np.all(np.abs(z) < 4.5), dict(zip(result.names, z.round(2)))
    assert 0.1 < np.mean(z**2) < 3.0
    # and far closer than the nominal was
    assert np.abs(error).max() < 0.1 * np.abs(result.nominal - pset.vector(true_robot)).max()


def test_reported_std_matches_monte_carlo(nominal, true_robot):
    # 24 noise realizations of the tracker and load cells on the same poses: the spread of
    # the fitted parameters against the std the fit reports (which also counts the encoder
    # quantization, the same in every realization here, so the ratio sits a little below 1)
    model = KinetostaticModel(true_robot)
    path = _random_poses(model, 30, seed=1)
    fits = []
    for k in range(24):
        result = calibrate(nominal, _measure(true_robot, path, seed=100 + k), noise=NOISE)
        fits.append(result.fitted)
    ratio = np.std(fits, axis=0, ddof=1) / result.std
    assert 0.65 < np.mean(ratio) < 1.2, ratio.round(2)
    assert np.all(ratio < 1.8), dict(zip(result.names, ratio.round(2)))


def test_calibrated_fk_meets_the_targets_on_held_out_data(nominal, true_robot, fitted):
    _, result = fitted
    model = KinetostaticModel(true_robot)
    path = sim.simulate_path(model, sim.densify(sim.spiral_path(model, n=30), 20.0, 0.2))
    truth = Measurements(true_robot.positions_from_undeformed_lengths(path.undeformed_lengths),
                         path.poses, path.tensions)
    before = fk_errors(nominal, truth).summary()
    after = fk_errors(result.robot, truth).summary()
    assert before['position_error_mm']['mean'] > 10.0
    assert after['position_error_mm']['mean'] < 0.05
    assert after['position_error_mm']['max'] < 0.15
    assert max(v['max'] for v in after['orientation_error_deg'].values()) < 0.05
    assert after['tension_error_N']['mean'] < 0.2
    assert after['fk_failures'] == 0


def test_schur_step_equals_the_dense_normal_equations(nominal, true_robot):
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 8, seed=5), seed=6)
    names = default_parameter_names(nominal, True)
    pset = ParameterSet(nominal, names)
    prob = _Problem(pset, meas, NOISE, pset.prior_std(), pset.vector(nominal))
    from cdpr_fk.calibration import initial_states
    X = initial_states(nominal, meas)
    theta = pset.vector(nominal) + 1e-4
    r, rp, A, B = prob.evaluate(theta, X)
    Hxx, Hxt, Htt, gx, gt = prob.normal_blocks(r, rp, A, B)
    S, rhs, _, hg, Y = prob.reduced(Hxx, Hxt, Htt, gx, gt, 0.0)
    dtheta = -np.linalg.solve(S, rhs)
    dX = -(hg + np.einsum('nij,j->ni', Y, dtheta))
    # the full sparse Jacobian written out densely
    n, nr, nx = A.shape
    P = len(names)
    J = np.zeros((n * nr + P, n * nx + P))
    Bd = prob.dense_parameters(B, (n, nr, P))
    res = np.concatenate([r.ravel(), rp])
    for k in range(n):
        J[k * nr:(k + 1) * nr, k * nx:(k + 1) * nx] = A[k]
        J[k * nr:(k + 1) * nr, n * nx:] = Bd[k]
    J[n * nr:, n * nx:] = np.diag(1.0 / prob.prior_std)
    step = np.linalg.lstsq(J, -res, rcond=None)[0]
    # (normal equations vs QR: agreement to the conditioning, far below any real error)
    np.testing.assert_allclose(dtheta, step[n * nx:], rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(dX.ravel(), step[:n * nx], rtol=1e-4, atol=1e-6)


def test_tracker_outliers_are_down_weighted(nominal, true_robot):
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 30, seed=1), seed=2)
    meas.tracker_poses[[3, 11, 20], 0] += 0.005           # 5 mm glitches
    result = calibrate(nominal, meas, noise=NOISE)
    assert np.all(result.tracker_weights[[3, 11, 20]] < 0.05)
    after = fk_errors(result.robot, _measure(true_robot, _random_poses(model, 10, seed=9),
                                             seed=10)).summary()
    assert after['position_error_mm']['mean'] < 0.06


def test_mass_against_stiffness_is_reported_without_load_cells(nominal, true_robot):
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 30, seed=1), seed=2, cells=False)
    names = default_parameter_names(nominal, True)          # mass asked for, no load cells
    result = calibrate(nominal, meas, names, noise=NOISE)
    described = [set(c['parameter'] for c in u['components']) for u in result.unidentifiable]
    # the data fix mass / stiffness only; with the stiffness prior 10x wider (relative)
    # than the mass prior, the weak direction is nearly pure mass: it stays at its prior
    assert any('platform.mass' in d for d in described), result.unidentifiable
    j = result.names.index('platform.mass')
    assert result.std[j] > 0.7 * result.prior_std[j]
    with_cells = calibrate(nominal, _measure(true_robot, _random_poses(model, 30, seed=1),
                                             seed=2), names, noise=NOISE)
    assert not any('platform.mass' in set(c['parameter'] for c in u['components'])
                   for u in with_cells.unidentifiable)
    assert with_cells.std[j] < 0.2 * with_cells.prior_std[j]


def test_position_only_tracker_works_and_says_what_is_weak(nominal, true_robot):
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 30, seed=1), seed=2)
    meas.tracker_poses[:, 3:] = np.nan
    result = calibrate(nominal, meas, noise=NOISE)
    assert result.unidentifiable                     # anchor-point rotations
    held = _measure(true_robot, _random_poses(model, 10, seed=9), seed=10)
    assert fk_errors(result.robot, held).summary()['position_error_mm']['mean'] < 0.1


def test_bad_data_raise_one_clear_error(nominal, true_robot):
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 4, seed=1), seed=2)
    with pytest.raises(CalibrationError, match=r'4 distinct .* at least 8 are needed'):
        calibrate(nominal, meas, noise=NOISE)
    none = Measurements(meas.positions, np.full((4, 6), np.nan))
    with pytest.raises(CalibrationError, match='no laser-tracker poses'):
        calibrate(nominal, none)
    many = _measure(true_robot, _random_poses(model, 30, seed=1), seed=2)
    with pytest.raises(CalibrationError, match='did not converge in 2 iterations'):
        calibrate(nominal, many, noise=NOISE, max_iterations=2)


def test_static_holds_are_averaged():
    rng = np.random.default_rng(0)
    levels = np.array([[1.0, 2.0], [1.5, 2.5], [1.2, 2.2]])
    positions = np.vstack([np.repeat(levels[0:1], 10, 0),
                           np.linspace(levels[0], levels[1], 5)[1:-1],
                           np.repeat(levels[1:2], 8, 0), np.repeat(levels[2:3], 3, 0)])
    positions = positions + rng.normal(0, 1e-6, positions.shape)
    poses = np.zeros((len(positions), 6))
    poses[:, 0] = np.arange(len(positions))
    avg, info = average_holds(Measurements(positions, poses), np.full(2, 1e-5), min_samples=5)
    assert len(avg) == 2                              # the 3-sample hold is too short
    np.testing.assert_allclose(avg.positions, levels[:2], atol=1e-6)
    np.testing.assert_allclose(avg.counts, [10, 8])
    np.testing.assert_allclose(avg.tracker_poses[:, 0], [4.5, 16.5])


def test_chi_square_per_dof_counts_the_states_as_unknowns(fitted):
    # a fit whose noise model is the data's: chi-square per degree of freedom ~ 1
    # (residuals minus unknowns; the per-sample states absorb the m+6 model rows: dof =
    # 30 samples x (6 tracker + 4 load-cell rows)); dividing by all residuals gave 0.44
    _, result = fitted
    assert result.degrees_of_freedom == 30 * (6 + 4)
    assert 0.75 < result.chi_square_per_dof < 1.3, result.chi_square_per_dof


def test_a_nan_wrench_sample_is_dropped_not_the_whole_fit(nominal, true_robot):
    model = KinetostaticModel(true_robot)
    path = _random_poses(model, 30, seed=1)
    meas = _measure(true_robot, path, seed=2)
    meas.wrenches = np.array([model.gravity_wrench(p) for p in path.poses])
    meas.wrenches[7, 2] = np.nan
    names = default_parameter_names(nominal, False)          # the wrench is given: no mass
    result = calibrate(nominal, meas, names, noise=NOISE)
    assert result.dropped == {'wrench': 1} and result.samples == 29
    pset = ParameterSet(nominal, names)
    truth = pset.vector(true_robot)
    # fitted, not returned as nominal "converged" (what one NaN did before)
    assert np.abs(result.fitted - truth).max() < 0.1 * np.abs(result.nominal - truth).max()


def test_identity_quaternions_of_a_position_only_tracker(nominal, true_robot):
    # a position-only tracker that sends identity quaternions while the platform turns
    # (yaw +-0.04 rad here) is taken as position-only, and says so
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 30, seed=1), seed=2)
    meas.tracker_poses[:, 3:] = 0.0
    result = calibrate(nominal, meas, noise=NOISE)
    assert any('[0.0, 0.0, 0.0, 1.0]' in n and 'position-only' in n for n in result.notes), \
        result.notes
    assert not result.measurements.six_dof
    held = _measure(true_robot, _random_poses(model, 10, seed=9), seed=10)
    assert fk_errors(result.robot, held).summary()['position_error_mm']['mean'] < 0.1


def test_covariance_scaled_by_chi_square_on_request(nominal, true_robot):
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 30, seed=1), seed=2)
    # the tracker is 3x noisier than the noise model says: chi-square per dof >> 1
    rng = np.random.default_rng(5)
    meas.tracker_poses[:, :3] += rng.normal(0, 3 * TRACKER_STD, (len(meas), 3))
    plain = calibrate(nominal, meas, noise=NOISE)
    scaled = calibrate(nominal, meas, noise=NOISE, covariance_scale='chi2')
    assert plain.chi_square_per_dof > 2.0 and plain.covariance_scale == 1.0
    assert scaled.covariance_scale == pytest.approx(plain.chi_square_per_dof)
    np.testing.assert_allclose(scaled.std, plain.std * np.sqrt(plain.chi_square_per_dof),
                               rtol=1e-9)


def test_a_fit_that_diverges_or_cannot_move_is_an_error(nominal, true_robot, monkeypatch):
    model = KinetostaticModel(true_robot)
    meas = _measure(true_robot, _random_poses(model, 30, seed=1), seed=2)
    moved = Measurements(meas.positions, meas.tracker_poses + [1.0, 0, 0, 0, 0, 0],
                         meas.tensions)          # a tracker in another frame, 1 m away
    with pytest.raises(CalibrationError, match='diverged: cables.* moved .* prior std'):
        calibrate(nominal, moved, noise=NOISE)
    # data that make every step non-finite: the fit cannot leave the nominal values
    import cdpr_fk.calibration as cal
    real_evaluate = cal._Problem.evaluate

    def evaluate(self, theta, X, *args, **kwargs):
        out = real_evaluate(self, theta, X, *args, **kwargs)
        return out if np.array_equal(theta, self.theta0) else (out[0] * np.nan,) + out[1:]
    monkeypatch.setattr(cal._Problem, 'evaluate', evaluate)
    with pytest.raises(CalibrationError, match='cannot leave the nominal values'):
        calibrate(nominal, meas, noise=NOISE)


def test_pulley_radius_and_axis_are_identified_where_the_data_allow():
    # the swivel-pulley robot, its true pulleys off by ~1 mm in radius and ~0.01 rad in axis
    nominal = load_robot(packaged_robot_path('craft_like_4c_pulley'))
    true = perturbed_robot(nominal, DEFAULT_TOLERANCES, seed=3)
    pulleys = ParameterSet(true, parameter_names(true, ['pulley_radius', 'pulley_axis']))
    rng = np.random.default_rng(4)
    theta = pulleys.vector(true) + rng.normal(size=len(pulleys)) * np.where(
        np.array(pulleys.kinds) == 'pulley_radius', 1e-3, 1e-2)
    true = pulleys.robot(theta)
    model = KinetostaticModel(true)
    result = calibrate(nominal, _measure(true, _random_poses(model, 40, seed=1), seed=2),
                       noise=NOISE)
    assert sum(k in ('pulley_radius', 'pulley_axis') for k in ParameterSet(
        nominal, result.names).kinds) == 12              # in the default set of a pulley robot
    z = (result.fitted - ParameterSet(nominal, result.names).vector(true)) / result.std
    assert np.all(np.abs(z) < 4.5), dict(zip(result.names, z.round(2)))
    radius = [j for j, n in enumerate(result.names) if n.endswith('pulley_radius')]
    assert np.all(result.std[radius] < 0.7 * result.prior_std[radius])   # the data see them
    # the axes' tilts trade with the exit points: reported as weak combinations
    weak = [c['parameter'] for u in result.unidentifiable for c in u['components']]
    assert weak and all('pulley_axis' in w for w in weak), result.unidentifiable
    path = sim.simulate_path(model, sim.densify(sim.spiral_path(model, n=30), 20.0, 0.2))
    truth = Measurements(true.positions_from_undeformed_lengths(path.undeformed_lengths),
                         path.poses, path.tensions)
    after = fk_errors(result.robot, truth).summary()
    assert after['position_error_mm']['max'] < 0.05 and after['fk_failures'] == 0
