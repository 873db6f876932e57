"""
replay_node -> fk_node -> compare_node: the published covariance against the ground truth.

A recording simulated by cdpr_sim's sensor models with encoder quantization
as the only error (laser tracker and load cells exact) is replayed; fk_node
is told the encoder noise (std = quantum / sqrt(12)) and an exact wrench;
compare_node's NEES must be consistent with its expected value (4: a
4-cable robot without wrench noise has a rank-4 pose covariance).
"""
import json

import numpy as np
import pytest

from harness import REPLAY_WAIT_FOR_PIPELINE, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.nodes.sim_recording import NoiseSettings, generate
from cdpr_fk.robot import packaged_robot_path

pytestmark = pytest.mark.ros


def test_nees_of_a_noisy_encoder_recording_is_consistent(tmp_path):
    n = 300
    noise = NoiseSettings(enabled=True, tracker_base_mpe=0.0, tracker_distance_mpe=0.0,
                          tracker_angle_mpe_deg=0.0, load_cell_mpe=0.0)
    bag = tmp_path / 'encoders_only.mcap'
    robot = str(packaged_robot_path('craft_like_4c'))
    generate(robot, path='spiral', n=n, rate=100.0, seed=3, noise=noise, out=bag)
    std = float(noise.encoder_quantum / np.sqrt(12.0))
    report_dir = tmp_path / 'report'
    with ros_environment() as env:
        env = dict(env, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
        fk = start_node('fk_node', ['--ros-args', '-r', '__ns:=/cdpr', '-p', 'solver:=newton',
                                    '-p', f'uncertainty.length_std:=[{std!r}]',
                                    '-p', 'uncertainty.wrench_std:=[0.0, 0.0]'], env=env)
        cmp_ = start_node('compare_node', [
            '--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={report_dir}',
            '-p', f'expected_samples:={n}', '-p', 'idle_timeout:=30.0'], env=env)
        rep = start_node('replay_node', ['--ros-args', '-p', f'bag:={bag}', '-p', 'rate:=1.0',
                                         '-p', 'wait_for_subscribers:=20.0']
                         + REPLAY_WAIT_FOR_PIPELINE, env=env)
        try:
            assert wait_for(lambda: cmp_.poll() is not None, 90.0)
        finally:
            outs = [stop_node(p, timeout=30) for p in (rep, cmp_, fk)]
    for rc, out in outs:
        assert rc == 0 and 'Traceback' not in out, out
    s = json.loads((report_dir / 'summary.json').read_text())
    cov = s['covariance']
    assert cov is not None and cov['samples'] >= 0.9 * n, s.get('messages_received')
    assert cov['nees_6dof']['expected'] == 4.0
    assert cov['nees_6dof']['consistent'], cov['nees_6dof']
    assert cov['nees_position']['consistent'], cov['nees_position']
    # the errors are really there (quantization), and sized as the covariance says
    assert 1e-4 < s['position_error_mm']['mean'] < 0.05
