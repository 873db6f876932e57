"""Fixtures of the cdpr_calibrate tests: a small simulated calibration / validation pair."""
import pytest

from cdpr_fk.nodes.sim_recording import generate, NoiseSettings
from cdpr_fk.robot import packaged_robot_path

NOMINAL = str(packaged_robot_path('craft_like_4c'))


@pytest.fixture(scope='session')
def pair(tmp_path_factory):
    """A small calibration recording (model error, noise) and a noise-free-reference validation."""
    d = tmp_path_factory.mktemp('cal')
    noise = NoiseSettings(enabled=True)
    generate(NOMINAL, path='calibration-poses', poses=24, hold=0.2, transition=0.1, rate=50.0,
             seed=11, noise=noise, out=d / 'cal.mcap', perturb_seed=3, wrench_topic=False)
    true_file = d / 'cal_true_robot.yaml'
    # validation: quantized encoders; tracker and load cells exact, so that the errors
    # below are the calibrated model's and not the references' noise
    exact_refs = NoiseSettings(enabled=True, tracker_base_mpe=0.0, tracker_distance_mpe=0.0,
                               tracker_angle_mpe_deg=0.0, load_cell_mpe=0.0)
    generate(NOMINAL, path='spiral-dense', n=20, speed=0.3, rate=20.0, seed=12,
             noise=exact_refs, out=d / 'val.mcap', true_robot_path=str(true_file),
             wrench_topic=False)
    return d
