"""cdpr_calibrate on the shipped calibration recording, then replay -> fk_node -> compare_node.

The calibrated robot file goes to the real fk_node, which runs on the held-out validation
recording (a continuous spiral of the same simulated "true" robot); compare_node scores it
against the recorded laser tracker and load cells. Those references carry the simulated
sensor noise (tracker sigma ~10 um per axis, 0.005 deg; load cells sigma 1 N), so the
measured errors include it: the position and orientation targets (0.05 mm mean, 0.15 mm max,
0.05 deg) are checked as they are; the tension error against 1 N load cells cannot go below
their noise (mean |N(0, 1)| = 0.80 N), so here it is bounded by 1.0 N and the 0.2 N target is
checked in-process against noise-free tensions in tests/tools/test_calibrate.py.
"""
import json

import pytest

from harness import (REPLAY_WAIT_FOR_PIPELINE, REPO_ROOT, ros_environment, start_node, stop_node,
                     wait_for)

from cdpr_fk.robot import packaged_robot_path
from cdpr_fk.tools.calibrate import main as calibrate_main
from cdpr_msgs_py import bags

pytestmark = pytest.mark.ros

RECORDINGS = REPO_ROOT / 'recordings'
VALIDATION = RECORDINGS / 'craft_like_4c_validation.mcap'


def _pipeline(bag, robot, report_dir, extra=()):
    with bags.open_bag(bag) as b:
        expected = b.topics['/laser_tracker/pose'].message_count
    with ros_environment() as env:
        env = dict(env, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
        fk = start_node('fk_node', ['--ros-args', '-r', '__ns:=/cdpr', '-p',
                                    f'robot_description:={robot}', *extra], env=env)
        cmp_ = start_node('compare_node', [
            '--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={report_dir}',
            '-p', f'robot_description:={robot}', '-p', f'expected_samples:={expected}',
            '-p', 'idle_timeout:=30.0'], env=env)
        rep = start_node('replay_node', ['--ros-args', '-p', f'bag:={bag}', '-p', 'rate:=1.0',
                                         '-p', 'wait_for_subscribers:=20.0']
                         + REPLAY_WAIT_FOR_PIPELINE, env=env)
        try:
            assert wait_for(lambda: cmp_.poll() is not None, 120.0)
        finally:
            rc_rep, out_rep = stop_node(rep)
            rc_cmp, out_cmp = stop_node(cmp_, timeout=30)
            rc_fk, out_fk = stop_node(fk)
    assert rc_rep == 0 and rc_cmp == 0 and rc_fk == 0, (out_rep, out_cmp, out_fk)
    for out in (out_rep, out_cmp, out_fk):
        assert 'Traceback' not in out, out
    return expected, json.loads((report_dir / 'summary.json').read_text())


def test_calibrated_robot_file_in_the_real_nodes(tmp_path):
    calibrated = tmp_path / 'calibrated.yaml'
    code = calibrate_main(['--robot', str(packaged_robot_path('craft_like_4c')), '--bag',
                           str(RECORDINGS / 'craft_like_4c_calibration.mcap'), '--out',
                           str(calibrated), '--quiet'])
    assert code == 0
    (tmp_path / 'after').mkdir()
    n, s = _pipeline(VALIDATION, calibrated, tmp_path / 'after')
    info = {k: s[k] for k in ('samples', 'unmatched_fk', 'unmatched_ground_truth')}
    assert s['samples'] >= 0.9 * n, info           # fk_node may drop some during its cold start
    p = s['position_error_mm']
    assert p['mean'] <= 0.05 and p['max'] <= 0.15, p
    for ax in ('roll', 'pitch', 'yaw'):
        assert s['orientation_error_deg'][ax]['max'] <= 0.05, s['orientation_error_deg']
    assert s['tension_error_N']['mean'] < 1.0, s['tension_error_N']
    # the nominal file on the same data, started at the first tracker pose: model error
    with bags.open_bag(VALIDATION) as b:
        first = next(b.messages(['/laser_tracker/pose']))
    from cdpr_msgs_py.conversions import pose_stamped_to_array
    pose = pose_stamped_to_array(bags.deserialize(first))
    (tmp_path / 'before').mkdir()
    _, s0 = _pipeline(VALIDATION, packaged_robot_path('craft_like_4c'), tmp_path / 'before',
                      ['-p', 'initial_pose:=[' + ','.join(f'{v:.6f}' for v in pose) + ']'])
    assert s0['position_error_mm']['mean'] > 10.0, s0['position_error_mm']
    assert max(v['max'] for v in s0['orientation_error_deg'].values()) > 1.0
    print(json.dumps({'calibrated': s, 'nominal': s0}))
