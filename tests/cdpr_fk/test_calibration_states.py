"""Per-sample states of the calibration: stability, the batched state solve, held-out prediction."""
import numpy as np
import pytest

from cdpr_fk import simulation as sim
import cdpr_fk.calibration as cal
from cdpr_fk.calibration import calibrate, CalibrationError, Measurements
from cdpr_fk.calibration_states import unstable_samples
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.solvers import initial_tensions, newton_solve


@pytest.fixture(scope='module')
def branches():
    """Upright (stable) and upside-down (unstable) taut equilibria of the same lengths."""
    robot = load_robot(packaged_robot_path('uacdpr_like_4c'))
    model = KinetostaticModel(robot)
    rng = np.random.default_rng(0)
    upright, flipped, lengths = [], [], []
    for _ in range(30):
        pose, t = sim.gravity_equilibrium(model, [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3),
                                                  rng.uniform(1.05, 1.3), 0.0, 0.0, 0.0])
        la = model.undeformed_lengths(pose, t)
        start = pose.copy()
        start[4] = np.pi
        y, r, _ = newton_solve(model, la, None, start, initial_tensions(model, start, None))
        if r @ r < 1e-20 and np.all(y[6:] > 0):
            upright.append(np.r_[pose, t])
            flipped.append(y)
            lengths.append(la)
        if len(flipped) == 3:
            break
    assert len(flipped) == 3
    return robot, np.array(upright), np.array(flipped), np.array(lengths)


def test_unstable_states_are_found(branches):
    robot, upright, flipped, lengths = branches
    both = Measurements(np.vstack([lengths, lengths]), None)     # gains 1, offsets 0
    np.testing.assert_array_equal(unstable_samples(robot, both, np.vstack([upright, flipped])),
                                  [3, 4, 5])


def test_a_fit_on_an_unstable_branch_is_an_error(branches, monkeypatch):
    # load cells that read the upside-down branch's tensions, and the fit started there: it
    # stays on that branch (every residual zero), which is not a stable equilibrium
    robot, _, flipped, lengths = branches
    monkeypatch.setattr(cal, 'start_without_tracker', lambda pset, meas, noise: flipped.copy())
    meas = Measurements(lengths, None, flipped[:, 6:])
    with pytest.raises(CalibrationError, match='not stable equilibria at 3 of 3 samples'):
        calibrate(robot, meas, ['cables.cable_1.length_offset'], use_tracker=False)
