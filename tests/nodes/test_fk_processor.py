"""FkProcessor (fk_node's message handling) driven directly, without ROS spinning."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes.fk_processor import ConfigError, FkProcessor
from cdpr_fk.static_estimator import solver_kwargs
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import simulate_path, spiral_path
from cdpr_msgs_py import conversions as cv

ROBOT = load_robot(packaged_robot_path())
MODEL = KinetostaticModel(ROBOT)
PATH = simulate_path(MODEL, spiral_path(MODEL, n=10))
GOOD = [(la - ROBOT.length_offset) / ROBOT.length_per_unit for la in PATH.undeformed_lengths]


def js(names, positions, stamp_ns=0):
    m = JointState()
    m.name = list(names)
    m.position = [float(v) for v in positions]
    cv.ns_to_stamp(stamp_ns, m.header.stamp)
    return m


def check_output(out):
    if out is None:
        return
    pose = cv.pose_stamped_to_array(out[0])
    q = out[0].pose.orientation
    assert np.isfinite(pose).all()
    assert abs(math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2) - 1) < 1e-9
    assert np.isfinite(out[1].effort).all() and np.isfinite(out[1].position).all()
    assert min(out[1].effort) >= 0.0          # never a slack cable


def test_warm_started_path_and_state_restored_after_failure():
    p = FkProcessor(ROBOT, solver='ufknn')
    for k in range(5):
        out = p.handle_joint_state(js(ROBOT.joint_names, GOOD[k], k))
        assert out is not None
        assert np.abs(cv.pose_stamped_to_array(out[0])[:3] - PATH.poses[k, :3]).max() < 1e-5
    state = p.estimator.solver.get_state()
    assert p.handle_joint_state(js(ROBOT.joint_names, GOOD[5] * 3.0, 5)) is None   # all slack
    after = p.estimator.solver.get_state()
    assert all(np.array_equal(a, b) for a, b in zip(state, after)), 'warm start poisoned'
    assert sum(p.estimator.failed.values()) == 1
    out = p.handle_joint_state(js(ROBOT.joint_names, GOOD[5], 6))
    assert out is not None and p.messages_out == 6


def test_reseeds_by_cold_start_after_repeated_failures():
    p = FkProcessor(ROBOT, solver='newton', cold_start_after_failures=2)
    assert p.handle_joint_state(js(ROBOT.joint_names, GOOD[0])) is not None
    assert p.estimator.cold_starts == 1
    for _ in range(2):
        assert p.handle_joint_state(js(ROBOT.joint_names, GOOD[1] * 3.0)) is None
    assert p.estimator.cold_starts == 2
    assert p.handle_joint_state(js(ROBOT.joint_names, GOOD[9])) is not None


def test_initial_pose_used_and_validated():
    p = FkProcessor(ROBOT, solver='newton', initial_pose=PATH.poses[0])
    assert p.handle_joint_state(js(ROBOT.joint_names, GOOD[0])) is not None
    assert p.estimator.cold_starts == 0
    with pytest.raises(ConfigError):
        FkProcessor(ROBOT, initial_pose=[1.0, 2.0])
    with pytest.raises(ConfigError):
        FkProcessor(ROBOT, solver='magic')


def test_solver_kwargs_only_for_ufknn():
    s = {'hidden_nodes': 20, 'optimizer': 'lm', 'learning_rate': 1e-4, 'max_iterations': 30}
    assert solver_kwargs('newton', s) == {}
    assert solver_kwargs('ufknn', s) == s
    p = FkProcessor(ROBOT, solver='ufknn', ufknn_hidden_nodes=20, ufknn_max_iterations=30)
    assert p.estimator.solver.hidden_nodes == 20 and p.estimator.solver.max_iterations == 30


def test_diagnostics_content():
    p = FkProcessor(ROBOT, solver='newton', stale_wrench_timeout=0.5)
    st0 = p.diagnostic_status()
    assert st0.name == 'cdpr_fk: solver'
    p.handle_joint_state(js(ROBOT.joint_names, GOOD[0], 0))
    w = cv.array_to_wrench_stamped(MODEL.gravity_wrench(), cv.ns_to_stamp(0))
    assert p.handle_wrench(w)
    p.handle_joint_state(js(ROBOT.joint_names, GOOD[1], 2_000_000_000))
    p.handle_joint_state(js(ROBOT.joint_names[:2], GOOD[1][:2], 2_000_000_000))
    st = p.diagnostic_status()
    values = {kv.key: kv.value for kv in st.values}
    assert values['messages in'] == '3' and values['messages out'] == '2'
    assert values['rejected missing_cable'] == '1'
    assert values['stale wrench'] == 'true' and 'stale' in st.message
    assert float(values['stability (min Hessian eigenvalue)']) > 0
    assert values['solver'] == 'newton' and values['converged'] == 'true'


finite = st.floats(min_value=-10, max_value=10, allow_nan=False)
any_float = st.one_of(finite, st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e300]))
names = st.sampled_from(list(ROBOT.joint_names) + ['extra', 'winch_9', ''])


@st.composite
def messages(draw):
    if draw(st.booleans()):
        w = WrenchStamped()
        vals = draw(st.lists(st.one_of(any_float, st.floats(-100, 100)), min_size=6, max_size=6))
        f, t = w.wrench.force, w.wrench.torque
        f.x, f.y, f.z, t.x, t.y, t.z = vals
        return w
    kind = draw(st.integers(0, 2))
    if kind == 0:    # near a simulated sample: exercises the warm-started solver
        k = draw(st.integers(0, len(GOOD) - 1))
        pos = GOOD[k] + np.array(draw(st.lists(st.floats(-0.05, 0.05), min_size=4, max_size=4)))
        nm = list(ROBOT.joint_names)
        if draw(st.booleans()):
            pos = list(pos) + [draw(any_float)]
            nm = nm + ['extra']
        return js(nm, pos, draw(st.integers(0, 10 ** 12)))
    n = draw(st.integers(0, 6))
    nm = draw(st.lists(names, min_size=n, max_size=n))
    pos = draw(st.lists(st.one_of(any_float, st.floats(0.5, 4.0)), min_size=0, max_size=7))
    return js(nm, pos, draw(st.integers(0, 10 ** 12)))


PROCESSOR = FkProcessor(ROBOT, solver='ufknn', cold_start_after_failures=3)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(messages(), min_size=1, max_size=6))
def test_property_never_raises_never_publishes_non_finite(msgs):
    for msg in msgs:
        if isinstance(msg, WrenchStamped):
            ok = PROCESSOR.handle_wrench(msg)
            vals = [msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z,
                    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z]
            assert ok == all(math.isfinite(v) for v in vals)
        else:
            check_output(PROCESSOR.handle_joint_state(msg))
    PROCESSOR.diagnostic_status()


@pytest.mark.parametrize('solver', ['ufknn', 'newton', 'lsq'])
def test_every_bad_input_then_good_messages_solved_exactly_as_before(solver):
    """Issue 5's list of bad inputs, each followed by good messages: the poses
    equal those of a processor that only ever saw the good messages."""
    names = list(ROBOT.joint_names)
    reference = FkProcessor(ROBOT, solver=solver)
    tested = FkProcessor(ROBOT, solver=solver)
    jump = GOOD[2].copy()
    jump[0] += 0.10 / ROBOT.length_per_unit[0]              # a sudden 10 cm jump in one cable
    wrench = WrenchStamped()
    wrench.wrench.force.z = math.nan
    bad = [js(names, [math.nan] + list(GOOD[2][1:])), js(names, [math.inf] + list(GOOD[2][1:])),
           js(names[1:], GOOD[2][1:]),                       # a missing cable
           js(['elbow', 'wrist'], [0.1, 0.2]),               # unknown names only
           js([], []), js(names, GOOD[2][:2]),               # empty, short arrays
           js(names, -np.abs(GOOD[2])),                      # non-positive undeformed lengths
           js(names, GOOD[2] * 3.0),                         # all cables slack: no taut equilibrium
           js(names, jump)]
    for k in range(len(GOOD)):
        expected = reference.handle_joint_state(js(names, GOOD[k], k))
        expected = cv.pose_stamped_to_array(expected[0]).copy()
        if k == 2:
            for msg in bad:
                out = tested.handle_joint_state(msg)
                check_output(out)
            assert not tested.handle_wrench(wrench)
            # a stamp going backwards is accepted
            out = tested.handle_joint_state(js(names, GOOD[k], 0))
            assert out is not None and tested.stamp_backwards >= 1
        got = tested.handle_joint_state(js(names, GOOD[k], 100 + k))
        assert got is not None
        pose = cv.pose_stamped_to_array(got[0])
        # exactly as before, except after the (accepted, if solvable) jump: then within accuracy
        assert np.abs(pose - expected).max() < (1e-12 if k < 2 else 1e-8)
    assert tested.rejected['non_finite_position'] >= 2
    assert tested.rejected['missing_cable'] >= 2
    assert tested.rejected['non_finite_wrench'] == 1
