"""Calibration data: pairing streams in time, cleaning non-finite values, holds and settling."""
import numpy as np

from cdpr_fk.calibration_data import (average_holds, drop_non_finite, Measurements, pair_series,
                                      settled_start)


def test_pairing_interpolates_within_the_gap_else_nearest_within_tolerance():
    keys = np.array([0.0, 0.01, 0.02, 0.05])
    values = np.stack([100 * keys, np.array([3.1, -3.1, 0.0, 0.0])], axis=1)
    stamps = np.array([0.0004, 0.0104, 0.016, 0.035, 0.0502, 0.2, 0.02])
    out = pair_series(stamps, keys, values, tolerance=1e-3, max_gap=0.02, angles=slice(1, 2))
    # interpolated between neighbours <= 20 ms apart; the 30 ms gap is not bridged;
    # past the end the nearest within 1 ms; exact stamps exact
    np.testing.assert_allclose(out[:, 0], [0.04, 1.04, 1.6, np.nan, 5.0, np.nan, 2.0])
    # angles the short way round: 3.1 -> -3.1 passes through pi, not through 0
    step = (2 * np.pi - 6.2) * 0.04
    np.testing.assert_allclose(out[0, 1], 3.1 + step)
    assert np.isnan(out[3]).all() and np.isnan(out[5]).all()


def test_non_finite_values_are_dropped_and_counted_by_kind():
    n = 6
    poses = np.zeros((n, 6))
    poses[1, 0] = np.nan                   # tracker position: sample out
    poses[2, 4] = np.inf                   # one angle: that orientation out
    positions = np.ones((n, 2))
    positions[3, 1] = np.nan               # encoder: sample out
    tensions = np.ones((n, 2))
    tensions[4, 0] = np.nan                # one load cell: that value out
    wrenches = np.zeros((n, 6))
    wrenches[5, 2] = np.nan                # wrench: sample out
    out = drop_non_finite(Measurements(positions, poses, tensions, wrenches))
    assert out.dropped == {'encoder': 1, 'wrench': 1, 'tracker_position': 1,
                           'tracker_orientation': 1, 'load_cells': 1}
    assert len(out) == 3 and out.six_dof
    assert np.isnan(out.tracker_poses[1, 3:]).all() and np.isfinite(out.tracker_poses[0]).all()
    assert np.isnan(out.tensions[2, 0])
    # a tracker with no orientation at all is position-only, nothing "dropped"
    poses[:, 3:] = np.nan
    out = drop_non_finite(Measurements(positions, poses))
    assert 'tracker_orientation' not in out.dropped and not out.six_dof


def test_settling_is_trimmed_from_each_hold():
    # two holds of 40 samples; the platform swings (decaying, 0.3 mm) for the first part of
    # the first hold, then only tracker noise (10 um); the second hold is settled throughout
    rng = np.random.default_rng(1)
    k = np.arange(40)
    swing = 3e-4 * np.exp(-k / 4.0) * np.cos(1.3 * k)
    x = np.concatenate([0.5 + swing, 0.8 + np.zeros(40)]) + rng.normal(0, 1e-5, 80)
    poses = np.zeros((80, 6))
    poses[:, 0] = x
    positions = np.repeat([[1.0, 2.0], [1.2, 2.1]], 40, axis=0)
    deviation = np.abs(swing) / 1e-5
    expected = int(np.flatnonzero(deviation > 3.0)[-1]) + 1     # last clearly unsettled
    meas = Measurements(positions, poses)
    avg, info = average_holds(meas, np.full(2, 1e-5), 5, settle_std=(1e-5, 1.0, 1e-4))
    assert info['holds_used'] == 2
    trimmed = info['settling_samples_trimmed']
    assert expected - 3 <= trimmed <= expected + 5, (trimmed, expected)
    assert avg.counts[0] == 40 - trimmed and avg.counts[1] == 40
    # the trimmed mean is the settled position; the untrimmed one is pulled by the swing
    assert abs(avg.tracker_poses[0, 0] - 0.5) < 5e-6
    whole, _ = average_holds(meas, np.full(2, 1e-5), 5)
    assert abs(whole.tracker_poses[0, 0] - 0.5) > abs(avg.tracker_poses[0, 0] - 0.5)
    # noise alone trims nothing; a hold that never settles is dropped
    assert settled_start(np.abs(rng.normal(0, 1, 50))) == 0
    assert settled_start(np.full(20, 10.0)) == 20


def test_latest_at_or_before_has_no_value_before_the_first_message():
    # Seen to fail with the first message's value given to the samples before it
    from cdpr_fk.calibration_data import latest_at_or_before
    keys = np.array([1.0, 2.0])
    values = np.array([[10.0, 11.0], [20.0, 21.0]])
    out = latest_at_or_before(np.array([0.5, 1.0, 1.5, 2.0, 3.0]), keys, values)
    assert np.isnan(out[0]).all()
    np.testing.assert_array_equal(out[1:], [[10.0, 11.0], [10.0, 11.0], [20.0, 21.0],
                                            [20.0, 21.0]])
