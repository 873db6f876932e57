"""
fk_node's parameters over its real parameter services (no ros2 CLI here: a test client).

Descriptors say unit, range and read-only; a live change takes effect (the
covariance scales exactly with length_std^2 when the wrench is exact, a
closed form); a read-only parameter and bad values are refused with their
reason and the old value kept. The covariance costs nothing while nobody
subscribes to it (counter 0), and is computed once somebody does.
"""
from pathlib import Path
import sys

from geometry_msgs.msg import PoseWithCovarianceStamped
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters

from harness import ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import qos

sys.path.insert(0, str(Path(__file__).resolve().parent))   # importlib mode: the sibling modules
from test_fk_node import Client, joint_state, NS_ARGS  # noqa: E402
from test_fk_node_lifecycle import _positions  # noqa: E402

pytestmark = pytest.mark.ros
NODE = '/cdpr/cdpr_fk'


def _value(v) -> ParameterValue:
    if isinstance(v, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=v)
    if isinstance(v, list):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=v)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(v))


def test_live_read_only_and_refused_parameters_and_covariance_on_demand():
    robot, positions = _positions()
    names = list(robot.joint_names)
    stamps = iter(range(1_000_000_000, 2_000_000_000, 1_000_000))
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', 'solver:=newton',
                                                '-p', 'uncertainty.wrench_std:=[0.0, 0.0]'],
                          env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            setter = node.create_client(SetParameters, NODE + '/set_parameters')
            getter = node.create_client(GetParameters, NODE + '/get_parameters')
            describer = node.create_client(DescribeParameters, NODE + '/describe_parameters')
            assert wait_for(lambda: setter.service_is_ready() and getter.service_is_ready()
                            and describer.service_is_ready(), 10, spin)

            def call(client, request):
                future = client.call_async(request)
                assert wait_for(future.done, 10, spin)
                return future.result()

            def set_one(name, value):
                r = call(setter, SetParameters.Request(
                    parameters=[Parameter(name=name, value=_value(value))])).results[0]
                return r.successful, r.reason

            def get(name):
                v = call(getter, GetParameters.Request(names=[name])).values[0]
                return {ParameterType.PARAMETER_STRING: v.string_value,
                        ParameterType.PARAMETER_DOUBLE: v.double_value,
                        ParameterType.PARAMETER_DOUBLE_ARRAY: list(v.double_array_value)}[v.type]

            d = {x.name: x for x in call(describer, DescribeParameters.Request(
                names=['markers_rate', 'solver', 'fusion.max_age'])).descriptors}
            assert 'Unit: Hz' in d['markers_rate'].description
            assert d['markers_rate'].floating_point_range[0].to_value == 1000.0
            assert d['solver'].read_only and not d['markers_rate'].read_only
            assert 'Unit: s' in d['fusion.max_age'].description

            ok, why = set_one('solver', 'lsq')
            assert not ok and 'read-only' in why
            assert get('solver') == 'newton'
            for name, bad, reason in [('markers_rate', 'fast', 'expected a number'),
                                      ('fusion.max_age', 0.0, '> 0'),
                                      ('markers_rate', -5.0, 'out of range'),
                                      ('uncertainty.length_std', [1e-4, 2e-4],
                                       'expected 1 or 4')]:
                before = get(name)
                ok, why = set_one(name, bad)
                assert not ok and name in why and reason in why, (name, why)
                assert get(name) == before

            # no covariance subscriber: the covariance is not computed
            c.send(joint_state(names, positions, next(stamps)), expect_pose=True)
            c.wait_status('messages out', '1')
            assert c.latest_status()['covariances out'] == '0'
            covs = []
            node.create_subscription(PoseWithCovarianceStamped,
                                     '/cdpr/platform_pose_with_covariance', covs.append,
                                     qos.OUTPUT)

            def covariance_for_next_pose():
                n = len(covs)
                for _ in range(50):      # until the node has seen the subscriber match
                    c.send(joint_state(names, positions, next(stamps)), expect_pose=True)
                    if wait_for(lambda: len(covs) > n, 0.2, spin):
                        return cv.pose_with_covariance_to_arrays(covs[-1])[1]
                raise AssertionError('no covariance with a subscriber')

            cov1 = covariance_for_next_pose()
            assert set_one('uncertainty.length_std', [2e-4]) == (True, '')
            assert get('uncertainty.length_std') == [2e-4]
            cov2 = covariance_for_next_pose()
            np.testing.assert_allclose(cov2, 4.0 * cov1, rtol=1e-9, atol=1e-30)
            assert set_one('markers_rate', 5.0)[0] and get('markers_rate') == 5.0
            c.wait_status('covariances out', str(len(covs)))
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'Traceback' not in out and 'parameters set: uncertainty.length_std' in out
