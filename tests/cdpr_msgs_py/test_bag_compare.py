"""cdpr_msgs_py.bag_compare: decoded values within a tolerance, everything else exactly."""
import math

import pytest
from sensor_msgs.msg import JointState

from cdpr_msgs_py import mcap_io
from cdpr_msgs_py.bag_compare import compare_bags, compare_values

T0 = 1_700_000_000 * 10**9


def _bag(path, positions=(1.0, 2.0, 3.0), names=('winch_1',), times=None, extra=False):
    times = times or [T0 + k * 10**7 for k in range(len(positions))]
    with mcap_io.McapWriter(path) as w:
        for t, p in zip(times, positions):
            js = JointState()
            js.name, js.position = list(names), [p] * len(names)
            w.add('/cdpr/joint_states', js, t)
        if extra:
            w.add('/other', JointState(), times[-1])
    return path


@pytest.fixture
def reference(tmp_path):
    return _bag(tmp_path / 'a.mcap')


@pytest.mark.parametrize('kwargs, where', [
    ({'positions': (1.0, 2.0 + 1e-10, 3.0)}, '/cdpr/joint_states[1].position[0]'),
    ({'names': ('winch_2',)}, '/cdpr/joint_states[0].name'),
    ({'times': [T0, T0 + 1, T0 + 2 * 10**7]}, '/cdpr/joint_states[1]: log time'),
    ({'positions': (1.0, 2.0)}, '/cdpr/joint_states: 3 messages != 2'),
    ({'extra': True}, 'topics'),
])
def test_each_kind_of_difference_is_found_and_named(reference, tmp_path, kwargs, where):
    result = compare_bags(reference, _bag(tmp_path / 'b.mcap', **kwargs), 1e-12)
    assert result.differences and result.differences[0].startswith(where), result.differences


def test_agreement_within_the_tolerance_relative_above_one(reference, tmp_path):
    # 3.0 -> 3.0 + 2e-12: scaled 6.7e-13 <= 1e-12 (absolute it would be 2e-12 > 1e-12)
    other = _bag(tmp_path / 'b.mcap', positions=(1.0, 2.0, 3.0 + 2e-12))
    result = compare_bags(reference, other, 1e-12)
    assert result.differences == [] and 0 < result.largest <= 1e-12
    assert compare_bags(reference, other, 1e-13).count == 1


def test_plain_values_and_nan():
    assert compare_values({'a': [1.0, math.nan], 'b': 'x'}, {'a': [1.0, math.nan], 'b': 'x'}
                          ).differences == []
    result = compare_values({'a': [1.0, 2.0], 'n': 3}, {'a': [1.0, 2.5], 'n': 4})
    assert result.count == 2 and result.largest == pytest.approx(0.25)
    with pytest.raises(ValueError, match='tolerance'):
        compare_bags('x', 'y', tolerance=-1.0)
