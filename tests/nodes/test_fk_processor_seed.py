"""
FkProcessor's seed requests (~/reset, initialpose) without a node.

The branches: an initialpose that converges is used; one that does not falls
back to a cold start; a reset whose cold start finds no equilibrium stays
pending, so the old warm start is never used again.
"""
import math

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from cdpr_fk import solvers
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.robot import load_robot, packaged_robot_path

POSE = np.array([0.3, -0.2, 1.2, 0.0, 0.0, 0.0])


@pytest.fixture(params=['ufknn', 'newton'])
def setup(request):
    robot = load_robot(packaged_robot_path())
    logs = []
    proc = FkProcessor(robot, solver=request.param, log=lambda *a: logs.append(a))
    lengths = proc.model.undeformed_lengths(POSE, solvers.initial_tensions(proc.model, POSE))

    def message(scale=1.0):
        return JointState(name=list(robot.joint_names),
                          position=[float(v) for v in lengths * scale])
    assert proc.handle_joint_state(message()) is not None
    return proc, message, logs


def _z(out):
    return out[0].pose.position.z


def _status(proc):
    return {kv.key: kv.value for kv in proc.diagnostic_status().values}


def test_initialpose_that_does_not_converge_falls_back_to_a_cold_start(setup):
    proc, message, logs = setup
    assert proc.request_initial_pose([5.0, 5.0, 10.0, 1.0, 1.0, 1.0])
    assert _status(proc)['pending seed'] == 'initialpose'
    out = proc.handle_joint_state(message())
    assert _z(out) == pytest.approx(1.1987, abs=1e-3)
    assert proc.estimator.cold_starts == 2 and proc.estimator.initial_poses_used == 0
    assert any(key == 'initialpose' and 'did not converge' in text for _, key, text in logs)
    assert _status(proc)['pending seed'] == 'none'


def test_reset_stays_pending_until_a_cold_start_succeeds(setup):
    proc, message, _ = setup
    proc.request_cold_start()
    assert proc.handle_joint_state(message(3.0)) is None, 'no taut equilibrium: no pose'
    assert _status(proc)['pending seed'] == 'cold start'
    starts = proc.estimator.cold_starts
    assert _z(proc.handle_joint_state(message())) == pytest.approx(1.1987, abs=1e-3)
    assert proc.estimator.cold_starts == starts + 1 and _status(proc)['pending seed'] == 'none'
    assert _status(proc)['resets'] == '1'


@pytest.mark.parametrize('pose, frame', [([0.0, 0.0, math.nan, 0.0, 0.0, 0.0], ''),
                                         ([0.3, -0.2, 2.3, 0.0, 0.0, math.pi], 'map'),
                                         ([0.3, -0.2, 2.3], 'cdpr_base')])
def test_bad_initialpose_is_rejected_and_counted(setup, pose, frame):
    proc, message, _ = setup
    assert not proc.request_initial_pose(pose, frame)
    st = _status(proc)
    assert st['rejected bad_initialpose'] == '1' and st['pending seed'] == 'none'
    assert st['initial poses received'] == '1'
    assert _z(proc.handle_joint_state(message())) == pytest.approx(1.1987, abs=1e-3)
