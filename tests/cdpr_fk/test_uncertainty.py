"""
First-order covariance (cdpr_fk.uncertainty) against independent truth.

Monte Carlo of the core solver (warm-started damped Newton, the exact
solution of the same equations) over every packaged robot file, finite
differences of the solver and of the rotation, closed-form equivalences,
and NEES scoring on synthetic and on simulated noisy-encoder data.
"""
from pathlib import Path

import numpy as np
import pytest

from cdpr_fk import uncertainty as unc
from cdpr_fk.kinetostatics import KinetostaticModel, rotation_matrix
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import InfeasiblePose, simulate_path, spiral_path
from cdpr_fk.solvers import newton_solve

ROBOT_FILES = sorted((Path(unc.__file__).parent / 'robots').glob('*.yaml'))
LENGTH_STD = 1e-4            # m: 0.1 mm, a realistic winch
#: Robots whose FK leaves its linear range at 0.1 mm of length noise: uacdpr_like_4c's nearly
#: flat cables make its yaw and diagonal split so ill-conditioned that under gravity a std is
#: 43 % off the first-order one at 0.1 mm, within 4 % at 0.03 mm (first order is right, the
#: noise is too large for it there).
LENGTH_STD_OF = {'uacdpr_like_4c': 3e-5}
WRENCH_STD = (0.1, 0.01)     # N, N m
SAMPLES = 2000             # std sampling error ~1.6 % (1 sigma); 1000 gives ~2.2 %


def _model(path):
    return KinetostaticModel(load_robot(path))


def _poses(model, k=3, yaw=0.05):
    """Return k valid gravity equilibria (pose, tensions, lengths) along the spiral, yawed."""
    try:
        path = simulate_path(model, spiral_path(model, n=9, yaw=yaw))
    except InfeasiblePose:
        path = simulate_path(model, spiral_path(model, n=9))
    idx = [i for i in np.flatnonzero(path.valid)][::3][:k]
    assert len(idx) >= 2, 'too few valid spiral poses for this robot'
    return [(path.poses[i], path.tensions[i], path.undeformed_lengths[i]) for i in idx]


def _monte_carlo(model, pose, tensions, lengths, wrench, length_std, wrench_std, n, seed):
    """Return errors (n, 6+m): [pose error in the covariance's coordinates, tension error]."""
    rng = np.random.default_rng(seed)
    m = model.num_cables
    ws = unc.expand_wrench_std(wrench_std)
    out = np.empty((n, 6 + m))
    ys = np.empty((n, 6 + m))
    for k in range(n):
        la = lengths + length_std * rng.standard_normal(m)
        w = None if wrench is None else wrench + ws * rng.standard_normal(6)
        y, r, _ = newton_solve(model, la, w, pose, tensions)
        assert r @ r < 1e-20, 'Monte Carlo solve did not converge'
        ys[k] = y
    out[:, :6] = unc.pose_errors(ys[:, :6], pose[None, :])      # rotation vectors, no E used
    out[:, 6:] = ys[:, 6:] - tensions
    return out


def _agreement(predicted: unc.Uncertainty, errors):
    """Return (worst relative std error, Frobenius relative error of the pose covariance)."""
    mc_cov = np.cov(errors.T)
    std_mc = np.sqrt(np.diag(mc_cov))
    std_pred = np.concatenate([predicted.pose_std, predicted.tension_std])
    worst = float(np.max(np.abs(std_mc / std_pred - 1.0)))
    frob = float(np.linalg.norm(mc_cov[:6, :6] - predicted.pose_covariance)
                 / np.linalg.norm(predicted.pose_covariance))
    return worst, frob


@pytest.mark.parametrize('robot_file', ROBOT_FILES, ids=[p.stem for p in ROBOT_FILES])
@pytest.mark.parametrize('mode', ['wrench_input', 'gravity'])
def test_monte_carlo_matches_first_order(robot_file, mode):
    """Every std within 10 %, the pose covariance within 15 % (Frobenius), 2000 draws per pose."""
    model = _model(robot_file)
    length_std = LENGTH_STD_OF.get(robot_file.stem, LENGTH_STD)
    for j, (pose, t, la) in enumerate(_poses(model)):
        if mode == 'wrench_input':        # explicit wrench, noisy lengths and wrench
            wrench, wstd = model.gravity_wrench(pose), WRENCH_STD
        else:                             # gravity at the pose (CoM torque moves), lengths only
            wrench, wstd = None, (0.0, 0.0)
        predicted = unc.solution_uncertainty(model, pose, t, la, wrench, length_std, wstd)
        assert predicted.ok
        errors = _monte_carlo(model, pose, t, la, wrench, length_std, wstd, SAMPLES, seed=j)
        worst, frob = _agreement(predicted, errors)
        assert worst < 0.10, f'{robot_file.stem} pose {j}: a std is off by {worst:.1%}'
        assert frob < 0.15, f'{robot_file.stem} pose {j}: covariance off by {frob:.1%}'


def test_a_wrong_input_sensitivity_fails_the_monte_carlo(monkeypatch):
    """Mutation: F_x without the model's 1/r length normalization must fail the MC check."""
    model = _model(ROBOT_FILES[0])
    pose, t, la = _poses(model)[0]
    wrench = model.gravity_wrench(pose)
    errors = _monte_carlo(model, pose, t, la, wrench, LENGTH_STD, WRENCH_STD, SAMPLES, seed=7)
    good = unc.solution_uncertainty(model, pose, t, la, wrench, LENGTH_STD, WRENCH_STD)
    assert max(_agreement(good, errors)) < 0.15
    real = unc.input_sensitivity

    def no_length_normalization(m):
        out = real(m)
        out[:m.num_cables] = 1.0
        return out

    monkeypatch.setattr(unc, 'input_sensitivity', no_length_normalization)
    bad = unc.solution_uncertainty(model, pose, t, la, wrench, LENGTH_STD, WRENCH_STD)
    worst, frob = _agreement(bad, errors)
    assert not (worst < 0.10 and frob < 0.15), 'the Monte Carlo check cannot see a wrong F_x'


def _fixed_tension_case(model, rpy=(0.2, -0.3, 0.8)):
    """Return a pose far from level (E far from I), tensions, lengths, wrench = W t."""
    centre = model.exit_points.mean(axis=0)
    pose = np.array([centre[0] + 0.1, centre[1] - 0.05, centre[2] - 1.2, *rpy])
    t = np.full(model.num_cables, 30.0)
    wrench = model.wrench_matrix(pose) @ t / model.normalized_wrench(np.ones(6))
    la = model.undeformed_lengths(pose, t)
    return pose, t, la, wrench


@pytest.mark.parametrize('robot_file', ROBOT_FILES, ids=[p.stem for p in ROBOT_FILES])
def test_against_finite_differences_of_the_solver_and_the_rotation(robot_file):
    """
    Covariance equals J_fd Cov(x) J_fd^T from central differences of the solver.

    At a strongly rotated pose; the orientation part of J_fd is the rotation
    vector of R(s(x + h)) R(s(x - h))^T / 2h, so the fixed-axis mapping E is
    checked against the rotation itself.
    """
    model = _model(robot_file)
    pose, t, la, wrench = _fixed_tension_case(model)
    y0, r0, _ = newton_solve(model, la, wrench, pose, t)
    assert r0 @ r0 < 1e-20 and np.allclose(y0[:6], pose, atol=1e-9)
    m = model.num_cables
    sigma = np.concatenate([unc.expand_length_std(LENGTH_STD, m),
                            unc.expand_wrench_std(WRENCH_STD)])
    J = np.empty((6 + m, m + 6))
    for k in range(m + 6):
        dx = np.zeros(m + 6)
        dx[k] = 0.01 * sigma[k]         # 1 um, 1 mN, 0.1 mN m: linear, well above round-off
        plus = newton_solve(model, la + dx[:m], wrench + dx[m:], pose, t)[0]
        minus = newton_solve(model, la - dx[:m], wrench - dx[m:], pose, t)[0]
        J[:3, k] = (plus[:3] - minus[:3]) / (2 * dx[k])
        J[3:6, k] = unc.rotation_error_vector(plus[3:6], minus[3:6])[0] / (2 * dx[k])
        J[6:, k] = (plus[6:] - minus[6:]) / (2 * dx[k])
    cov_fd = J @ np.diag(sigma ** 2) @ J.T
    u = unc.solution_uncertainty(model, pose, t, la, wrench, LENGTH_STD, WRENCH_STD)
    assert u.ok
    np.testing.assert_allclose(u.pose_covariance, cov_fd[:6, :6], rtol=1e-4,
                               atol=1e-6 * np.abs(cov_fd[:6, :6]).max())
    np.testing.assert_allclose(u.tension_covariance, cov_fd[6:, 6:], rtol=1e-4,
                               atol=1e-6 * np.abs(cov_fd[6:, 6:]).max())


def test_fixed_axis_mapping_is_the_angular_velocity_map():
    """Rotation vector of R(a + d) R(a)^T equals E(a) d to first order (finite differences)."""
    from cdpr_fk.kinetostatics import angular_velocity_map
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.uniform(-1.2, 1.2, 3)
        d = 1e-7 * rng.standard_normal(3)
        from scipy.spatial.transform import Rotation
        rv = Rotation.from_matrix(rotation_matrix(a + d) @ rotation_matrix(a).T).as_rotvec()
        np.testing.assert_allclose(rv, angular_velocity_map(a) @ d, rtol=1e-5, atol=1e-13)
        np.testing.assert_allclose(unc.rotation_error_vector(a + d, a)[0], rv, atol=1e-13)


@pytest.mark.parametrize('robot_file', ROBOT_FILES, ids=[p.stem for p in ROBOT_FILES])
def test_rank_deficient_covariance_is_symmetric_psd_and_finite(robot_file):
    """Without wrench noise the pose covariance has rank min(m, 6): symmetric, PSD, no NaN."""
    model = _model(robot_file)
    m = model.num_cables
    for pose, t, la in _poses(model):
        for wrench in (None, model.gravity_wrench(pose)):
            u = unc.solution_uncertainty(model, pose, t, la, wrench, LENGTH_STD, (0.0, 0.0))
            c = u.pose_covariance
            assert u.ok and np.isfinite(c).all() and np.isfinite(u.tension_covariance).all()
            assert np.array_equal(c, c.T)
            w = np.linalg.eigvalsh(c)
            assert w.min() >= -1e-12 * w.max()
            assert int(np.sum(w > 1e-9 * w.max())) == min(m, 6)
            wt = np.linalg.eigvalsh(u.tension_covariance)
            assert wt.min() >= -1e-12 * wt.max()


def test_singular_or_non_finite_jacobian_is_flagged_never_nan():
    """Zero tensions make F_y singular for m < 6; NaN poses too: ok False, zero matrices."""
    model = _model(ROBOT_FILES[0])
    pose, t, la = _poses(model)[0]
    for p, tt in ((pose, np.zeros_like(t)) if model.num_cables < 6 else (pose, t * np.nan),
                  (pose * np.nan, t)):
        u = unc.solution_uncertainty(model, p, tt, la, None, LENGTH_STD, WRENCH_STD)
        assert not u.ok
        assert np.array_equal(u.pose_covariance, np.zeros((6, 6)))
        assert np.isfinite(u.tension_covariance).all() and not u.tension_covariance.any()
    # and the estimator recovers on the next good input
    assert unc.solution_uncertainty(model, pose, t, la, None, LENGTH_STD, WRENCH_STD).ok


def test_per_cable_length_std_and_two_or_six_wrench_values():
    model = _model(ROBOT_FILES[0])
    m = model.num_cables
    pose, t, la = _poses(model)[0]
    a = unc.solution_uncertainty(model, pose, t, la, None, LENGTH_STD, (0.2, 0.03))
    b = unc.solution_uncertainty(model, pose, t, la, None, [LENGTH_STD] * m,
                                 [0.2, 0.2, 0.2, 0.03, 0.03, 0.03])
    np.testing.assert_array_equal(a.pose_covariance, b.pose_covariance)
    # doubling every std quadruples the covariance (linearity in Cov(x))
    c = unc.solution_uncertainty(model, pose, t, la, None, 2 * LENGTH_STD, (0.4, 0.06))
    np.testing.assert_allclose(c.pose_covariance, 4 * a.pose_covariance, rtol=1e-12, atol=1e-24)
    # one noisy cable: only it contributes
    one = np.zeros(m)
    one[0] = LENGTH_STD
    d = unc.solution_uncertainty(model, pose, t, la, None, one, (0.0, 0.0))
    assert np.linalg.matrix_rank(d.pose_covariance, tol=1e-9 * d.pose_covariance.max()) == 1
    with pytest.raises(ValueError, match='length_std.*expected 1 or'):
        unc.expand_length_std([1e-4, 1e-4], m + 1)
    with pytest.raises(ValueError, match=f'length_std: value for {model.robot.cable_names[0]}'):
        unc.expand_length_std(-1.0, m, model.robot.cable_names)
    with pytest.raises(ValueError, match='wrench_std: expected 2'):
        unc.expand_wrench_std([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match='wrench_std'):
        unc.expand_wrench_std([np.nan, 1.0])
    with pytest.raises(ValueError, match=r'length_std: expected numbers \(m\)'):
        unc.expand_length_std(['a'], m)


def test_parameter_term_equals_the_same_noise_as_an_input():
    """
    A parameter with F_theta = dF/dx_lengths and Cov_theta = sigma^2 I is length noise.

    theta = additive offsets of the undeformed lengths: F_theta = I/r in the
    length rows. Lengths exact + that parameter covariance = length noise.
    """
    model = _model(ROBOT_FILES[0])
    m = model.num_cables
    pose, t, la = _poses(model)[0]
    F_theta = np.zeros((m + 6, m))
    F_theta[:m, :m] = np.eye(m) / model.r
    via_param = unc.solution_uncertainty(model, pose, t, la, None, 0.0, WRENCH_STD,
                                         parameter_jacobian=F_theta,
                                         parameter_covariance=LENGTH_STD ** 2 * np.eye(m))
    via_input = unc.solution_uncertainty(model, pose, t, la, None, LENGTH_STD, WRENCH_STD)
    np.testing.assert_allclose(via_param.pose_covariance, via_input.pose_covariance,
                               rtol=1e-10, atol=1e-22)
    both = unc.solution_uncertainty(model, pose, t, la, None, LENGTH_STD, WRENCH_STD,
                                    parameter_jacobian=F_theta,
                                    parameter_covariance=LENGTH_STD ** 2 * np.eye(m))
    noise_only = unc.solution_uncertainty(model, pose, t, la, None, LENGTH_STD, (0.0, 0.0))
    np.testing.assert_allclose(both.pose_covariance - via_input.pose_covariance,
                               noise_only.pose_covariance, rtol=1e-8,
                               atol=1e-10 * noise_only.pose_covariance.max())
    with pytest.raises(ValueError, match='not positive semi-definite'):
        unc.psd_factor(-np.eye(2))


def test_conditioning_scales_as_the_length_noise():
    model = _model(ROBOT_FILES[0])
    pose, t, la = _poses(model)[0]
    cond = unc.conditioning(model, pose, t, la)
    u = unc.solution_uncertainty(model, pose, t, la, None, LENGTH_STD, (0.0, 0.0))
    assert cond.ok
    assert cond.position * LENGTH_STD == pytest.approx(
        np.sqrt(np.linalg.eigvalsh(u.pose_covariance[:3, :3])[-1]), rel=1e-9)
    assert cond.rotation * LENGTH_STD == pytest.approx(
        np.sqrt(np.linalg.eigvalsh(u.pose_covariance[3:, 3:])[-1]), rel=1e-9)
    assert cond.tension * LENGTH_STD == pytest.approx(u.tension_std.max(), rel=1e-9)
    assert cond.position >= u.pose_std[:3].max() / LENGTH_STD * (1 - 1e-12)


# ------------------------------------------------------------------ NEES scoring
def _random_covariance(rng, rank=6, scale=1e-6):
    a = rng.standard_normal((6, rank)) * scale
    u = np.linalg.qr(a)[0]                          # well-conditioned on its range
    return u @ np.diag(rng.uniform(0.1, 1.0, rank) * scale ** 2) @ u.T


def _draw(rng, covs):
    """Return one zero-mean normal draw per covariance (N, 6)."""
    w, v = np.linalg.eigh(covs)
    z = rng.standard_normal(covs.shape[:2]) * np.sqrt(np.clip(w, 0.0, None))
    return np.einsum('nij,nj->ni', v, z)


def test_nees_scores_on_synthetic_data_with_known_answers():
    rng = np.random.default_rng(11)
    n = 4000
    covs = np.stack([_random_covariance(rng) for _ in range(n)])
    errors = _draw(rng, covs)
    s = unc.nees_scores(errors, covs)
    assert s['samples'] == n
    assert s['nees_6dof']['expected'] == 6.0 and s['nees_6dof']['consistent']
    assert abs(s['nees_6dof']['mean'] - 6.0) < 0.2
    assert s['nees_position']['expected'] == 3.0 and s['nees_position']['consistent']
    for k, p in unc.CHI2_3_INSIDE.items():
        assert abs(s['position_inside_sigma'][f'{k}_sigma']['fraction'] - p) < 0.02
    # covariance twice too large: mean NEES halves and is flagged inconsistent
    s2 = unc.nees_scores(errors, 2.0 * covs)
    assert abs(s2['nees_6dof']['mean'] - 3.0) < 0.15 and not s2['nees_6dof']['consistent']
    assert s2['position_inside_sigma']['1_sigma']['fraction'] > 0.35
    # rank 4 covariances (a 4-cable robot without wrench noise): expected value 4
    covs4 = np.stack([_random_covariance(rng, rank=4) for _ in range(n)])
    e4 = _draw(rng, covs4)
    s4 = unc.nees_scores(e4, covs4)
    assert s4['nees_6dof']['expected'] == 4.0 and s4['nees_6dof']['rank_max'] == 4
    assert s4['nees_6dof']['consistent']
    assert s4['nees_6dof']['out_of_range_rms'] < 1e-12
    # the same errors plus a component in the directions the covariances call exact
    # (their null space): the NEES cannot see it, the score must
    null = np.stack([np.linalg.eigh(c)[1][:, 0] for c in covs4])       # smallest eigenvalue
    bad = e4 + 0.5 * s4['nees_6dof']['in_range_rms'] * null
    s_bad = unc.nees_scores(bad, covs4)
    assert s_bad['nees_6dof']['mean'] == pytest.approx(s4['nees_6dof']['mean'], rel=1e-6)
    assert s_bad['nees_6dof']['mean_consistent'] and not s_bad['nees_6dof']['consistent']
    assert s_bad['nees_6dof']['out_of_range_rms'] == pytest.approx(
        0.5 * s4['nees_6dof']['in_range_rms'], rel=1e-6)
    # non-finite samples are skipped and counted
    e4[0, 0] = np.nan
    assert unc.nees_scores(e4, covs4)['skipped_non_finite'] == 1
    assert unc.nees_scores(np.zeros((0, 6)), np.zeros((0, 6, 6)))['nees_6dof'] is None


def test_nees_of_simulated_noisy_encoders_is_consistent():
    """
    Quantized encoders (cdpr_sim's model, no other error): mean NEES matches its expectation.

    Ground truth: the simulator's gravity spiral (craft_like_4c). Lengths
    are quantized like cdpr_sim --noise (15.3 um quantum), so the length
    error is uniform with std q / sqrt(12); the estimate is the warm-started
    solve; the covariance comes from that std alone (rank 4).
    """
    from cdpr_fk.nodes.sim_recording import NoiseSettings
    from cdpr_fk.robot import packaged_robot_path
    model = _model(packaged_robot_path('craft_like_4c'))
    truth = simulate_path(model, spiral_path(model, n=400), check_stability=False)
    q = NoiseSettings(enabled=True).encoder_quantum
    offset = model.robot.length_offset
    measured = np.round((truth.undeformed_lengths - offset) / q) * q + offset
    est = unc.CovarianceEstimator(model, length_std=q / np.sqrt(12.0), wrench_std=(0.0, 0.0))
    poses, covs = [], []
    pose, t = truth.poses[0], truth.tensions[0]
    for la in measured:
        y, r, _ = newton_solve(model, la, None, pose, t)
        assert r @ r < 1e-20
        pose, t = y[:6], y[6:]
        assert est.compute(pose, t, la, None)
        poses.append(pose)
        covs.append(est.pose_covariance.copy())
    errors = unc.pose_errors(np.array(poses), truth.poses)
    s = unc.nees_scores(errors, np.array(covs))
    assert s['nees_6dof']['expected'] == 4.0
    assert s['nees_6dof']['consistent'], s['nees_6dof']
    # the error lies in the covariance's 4-D range, up to second-order terms
    assert s['nees_6dof']['out_of_range_rms'] < 1e-2 * np.sqrt(np.mean(errors ** 2) * 6)
    assert s['nees_position']['consistent'], s['nees_position']
    # and an overconfident claim (std / 2) is caught
    est_bad = unc.CovarianceEstimator(model, length_std=q / np.sqrt(12.0) / 2, wrench_std=(0, 0))
    bad = []
    for p, tt, la in zip(poses, truth.tensions, measured):
        est_bad.compute(p, tt, la, None)
        bad.append(est_bad.pose_covariance.copy())
    sb = unc.nees_scores(unc.pose_errors(np.array(poses), truth.poses), np.array(bad))
    assert not sb['nees_6dof']['consistent'] and sb['nees_6dof']['mean'] > 12.0


def test_calibrated_parameter_term_from_the_robot_files_record(monkeypatch):
    """
    The calibration record's covariance and the parameter Jacobian enter like an input noise.

    cdpr_fk.parameters is replaced by a stand-in whose parameters are length
    offsets (dF/dtheta = I / r in the length rows), so the answer is known.
    """
    import sys
    import types
    model = _model(ROBOT_FILES[0])
    m = model.num_cables
    pose, t, la = _poses(model)[0]
    assert unc.calibrated_parameter_term(model)[0] is None      # packaged files: no record
    names = [f'length_offset.{n}' for n in model.robot.cable_names]
    seen = {}

    def residual_parameter_jacobian(mdl, nm, pose_, tensions_, lengths_, wrench_):
        seen['names'] = list(nm)
        out = np.zeros((m + 6, m))
        out[:m, :m] = np.eye(m) / mdl.r
        return out

    fake = types.ModuleType('cdpr_fk.parameters')
    fake.residual_parameter_jacobian = residual_parameter_jacobian
    monkeypatch.setitem(sys.modules, 'cdpr_fk.parameters', fake)
    model.robot = types.SimpleNamespace(cable_names=model.robot.cable_names, calibration={
        'parameter_names': names, 'standard_deviations': [LENGTH_STD] * m})
    cov, jac, reason = unc.calibrated_parameter_term(model)
    assert reason == '' and cov.shape == (m, m)
    est = unc.CovarianceEstimator(model, 0.0, (0.0, 0.0), parameter_covariance=cov)
    assert est.compute(pose, t, la, None, jac(pose, t, la, None))
    want = unc.solution_uncertainty(model, pose, t, la, None, LENGTH_STD, (0.0, 0.0))
    np.testing.assert_allclose(est.pose_covariance, want.pose_covariance, rtol=1e-10, atol=1e-22)
    assert seen['names'] == names
    model.robot.calibration['standard_deviations'] = [1.0]
    assert 'does not match' in unc.calibrated_parameter_term(model)[2]


def test_parameter_term_matches_a_monte_carlo_of_perturbed_geometry():
    """
    Exit and anchor points drawn from their covariance, solved exactly: the parameter term agrees.

    Uses the calibration's parameter Jacobian and parametrization
    (cdpr_fk.parameters); skipped where that module is not part of the build.
    """
    parameters = pytest.importorskip('cdpr_fk.parameters')
    from cdpr_fk.robot import packaged_robot_path
    robot = load_robot(packaged_robot_path('craft_like_4c'))
    model = KinetostaticModel(robot)
    pose, t, la = _poses(model)[1]
    names = parameters.parameter_names(robot, ('exit_point', 'anchor_point'))
    std = np.where([n.split('.')[2] == 'exit_point' for n in names], 1e-3, 5e-4)   # m
    cov_theta = np.diag(std ** 2)
    F_theta = parameters.residual_parameter_jacobian(model, names, pose, t, la, None)
    u = unc.solution_uncertainty(model, pose, t, la, None, 0.0, (0.0, 0.0),
                                 parameter_jacobian=F_theta, parameter_covariance=cov_theta)
    pset = parameters.ParameterSet(robot, names)
    theta0 = pset.vector(robot)
    rng = np.random.default_rng(4)
    errors = np.empty((1000, 6 + model.num_cables))
    for k in range(len(errors)):
        perturbed = KinetostaticModel(pset.robot(theta0 + std * rng.standard_normal(len(std))))
        y, r, _ = newton_solve(perturbed, la, None, pose, t)
        assert r @ r < 1e-20
        errors[k, :6] = unc.pose_errors(y[None, :6], pose[None])[0]
        errors[k, 6:] = y[6:] - t
    worst, frob = _agreement(u, errors)
    assert worst < 0.10 and frob < 0.15, (worst, frob)


def test_calibrated_stiffness_column_is_relative_to_the_nominal_robot():
    """The record's stiffness factor f is relative to the nominal robot (fitted 1.2 here)."""
    import dataclasses

    from cdpr_fk.solvers import initial_tensions
    from cdpr_fk.uncertainty import calibrated_parameter_term
    nominal = load_robot(packaged_robot_path('craft_like_4c'))
    fitted = 1.2

    def with_factor(f, record=None):
        return dataclasses.replace(nominal, elastic_modulus=nominal.elastic_modulus * f,
                                   calibration=record)

    record = {'parameter_names': ['cable_properties.stiffness_factor'],
              'fitted_values': [fitted], 'covariance': [[1e-4]]}
    model = KinetostaticModel(with_factor(fitted, record))
    pose = np.array([0.1, -0.05, 1.2, 0.01, -0.02, 0.03])
    t = initial_tensions(model, pose)
    la = model.undeformed_lengths(pose, t) * (1 + 1e-4)
    _, jacobian, reason = calibrated_parameter_term(model)
    assert jacobian is not None, reason
    column = jacobian(pose, t, la, None)[:, 0]
    h = 1e-6
    fd = (KinetostaticModel(with_factor(fitted + h)).residuals(pose, t, la)
          - KinetostaticModel(with_factor(fitted - h)).residuals(pose, t, la)) / (2 * h)
    np.testing.assert_allclose(column, fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())
