"""replay_node -> fk_node -> compare_node on the bundled (simulated) recordings.

Bounds:
* noise-free spiral (gravity protocol, 50 poses): the FK must reproduce the
  model's ground truth: max position error < 0.05 mm, max orientation error
  < 0.01 deg, max tension error < 0.05 N (measured: ~0, below 1e-4 everywhere).
* hardware-like recording (10 static poses, sensor noise): the error is
  dominated by the simulated laser-tracker noise, per-axis sigma =
  (10 um + 5 um/m * d) / 2 with d ~ 2.1..2.6 m -> ~11 um, so the mean of the
  3-D error norm is ~1.6 sigma ~ 0.017-0.018 mm (measured 0.018 mm); bound
  0.008 < mean < 0.030 mm, max < 0.1 mm. Load cells: sigma 1 N -> mean |e|
  ~0.8 N (measured 0.80 N): bound 0.6 < mean < 1.0 N. Orientation: tracker
  sigma 0.005 deg -> mean |e| ~0.004 deg: bound mean < 0.01 deg per axis.
"""
import json

import pytest

from harness import (REPLAY_WAIT_FOR_PIPELINE, REPO_ROOT, ros_environment, start_node, stop_node,
                     wait_for)

from cdpr_fk.robot import packaged_robot_path
from cdpr_msgs_py import bags

pytestmark = pytest.mark.ros

RECORDINGS = REPO_ROOT / 'recordings'


def _pipeline(bag, report_dir, rate=1.0, robot_name='craft_like_4c'):
    with bags.open_bag(bag) as b:
        expected = b.topics['/laser_tracker/pose'].message_count
    robot = str(packaged_robot_path(robot_name))
    with ros_environment() as env:
        # One BLAS thread per process: with OpenBLAS's default thread pool, three busy
        # processes on a 2-core machine made fk_node's first (cold-start) solve take
        # 10-15 s instead of ~0.5 s, and its input queue overflowed meanwhile.
        env = dict(env, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
        fk = start_node('fk_node', ['--ros-args', '-r', '__ns:=/cdpr',
                                    '-p', f'robot_description:={robot}'], env=env)
        cmp_ = start_node('compare_node', [
            '--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={report_dir}',
            '-p', f'robot_description:={robot}', '-p', f'expected_samples:={expected}',
            # idle_timeout only as a safety net: it must outlast fk_node's cold start on a
            # loaded machine (the report would otherwise be written before the FK answers)
            '-p', 'idle_timeout:=30.0'], env=env)
        rep = start_node('replay_node', ['--ros-args', '-p', f'bag:={bag}', '-p', f'rate:={rate}',
                                         '-p', 'wait_for_subscribers:=20.0']
                         + REPLAY_WAIT_FOR_PIPELINE, env=env)
        try:
            assert wait_for(lambda: cmp_.poll() is not None, 90.0)
        finally:
            rc_rep, out_rep = stop_node(rep)
            rc_cmp, out_cmp = stop_node(cmp_, timeout=30)
            rc_fk, out_fk = stop_node(fk)
    assert rc_rep == 0, out_rep
    assert rc_cmp == 0, out_cmp
    assert rc_fk == 0, out_fk
    for out in (out_rep, out_cmp, out_fk):
        assert 'Traceback' not in out, out
    return expected, json.loads((report_dir / 'summary.json').read_text())


@pytest.mark.parametrize('robot_name', ['craft_like_4c', 'craft_like_4c_pulley'])
def test_noise_free_spiral(tmp_path, robot_name):
    # craft_like_4c_pulley: swivel pulleys in the recording, fk_node (cold start) and
    # compare_node's cable-length error
    bag = RECORDINGS / ('craft_like_4c_spiral.mcap' if robot_name == 'craft_like_4c'
                        else 'craft_like_4c_pulley_spiral.mcap')
    n, s = _pipeline(bag, tmp_path, rate=2.0, robot_name=robot_name)
    assert n == 50 and s['samples'] == 50
    assert s['unmatched_fk'] == 0 and s['unmatched_ground_truth'] == 0
    assert s['position_error_mm']['max'] < 0.05
    for ax in ('roll', 'pitch', 'yaw'):
        assert s['orientation_error_deg'][ax]['max'] < 0.01
    assert s['tension_error_N']['max'] < 0.05
    assert s['cable_length_error_mm']['max'] < 0.05


def test_hardware_like_recording(tmp_path):
    # recorded speed: fk_node's cold start (~0.5 s) must fit in its 100-message input queue
    n, s = _pipeline(RECORDINGS / 'craft_like_4c_hardware_like.mcap', tmp_path, rate=1.0)
    info = {k: s[k] for k in ('samples', 'unmatched_fk', 'unmatched_ground_truth',
                              'messages_received')}
    # Every ground-truth sample is accounted for. fk_node may drop the first messages
    # while its cold start runs (its input queue holds 100 = 1 s here) on a loaded
    # machine; allow that, but no more than 10 %.
    assert n == 1450
    assert s['samples'] >= 0.9 * n, info
    assert s['unmatched_fk'] == 0 and s['samples'] + s['unmatched_ground_truth'] == n, info
    p = s['position_error_mm']
    assert 0.008 < p['mean'] < 0.030 and p['max'] < 0.1
    assert 0.6 < s['tension_error_N']['mean'] < 1.0
    for ax in ('roll', 'pitch', 'yaw'):
        assert s['orientation_error_deg'][ax]['mean'] < 0.01
