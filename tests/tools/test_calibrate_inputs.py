"""cdpr_calibrate on recordings as labs make them: non-finite values, own stamps, quaternions."""
import json
import math

import pytest

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.tools.calibrate import main
from cdpr_msgs_py import bags, conversions as conv, mcap_io

NOMINAL = str(packaged_robot_path('craft_like_4c'))


def _rewrite(src, dst, edit, extra=None):
    """
    Copy a recording, ``edit(topic, msg, index_in_topic)`` changing messages in place.

    ``extra(topic, msg, index)`` may return (topic, msg) pairs to write before it.
    """
    seen = {}
    with bags.open_bag(src) as reader, mcap_io.McapWriter(dst) as writer:
        for record in reader.messages():
            msg = bags.deserialize(record)
            k = seen[record.topic] = seen.get(record.topic, -1) + 1
            for topic, added in (extra(record.topic, msg, k) if extra else ()):
                writer.add(topic, added, record.log_time)
            edit(record.topic, msg, k)
            writer.add(record.topic, msg, record.log_time)
    return dst


def _calibrate(bag, tmp_path, *extra):
    out = tmp_path / 'out.yaml'
    code = main(['--robot', NOMINAL, '--bag', str(bag), '--out', str(out), '--report-dir',
                 str(tmp_path / 'report'), '--quiet', *extra])
    report = None
    if code == 0:
        report = json.loads((tmp_path / 'report' / 'calibration.json').read_text())
    return code, out, report


def test_non_finite_values_of_every_kind_are_dropped_and_counted(pair, tmp_path, capsys):
    nan = math.nan

    def edit(topic, msg, k):
        if topic == '/cdpr/joint_states' and k == 5:
            msg.position = [nan] + list(msg.position[1:])
        elif topic == '/laser_tracker/pose' and k == 40:
            msg.pose.position.y = nan
        elif topic == '/laser_tracker/pose' and k == 77:
            msg.pose.orientation.z = nan         # one quaternion component
        elif topic == '/load_cells/tensions' and k == 90:
            msg.effort = [msg.effort[0], nan] + list(msg.effort[2:])

    # the recording has no wrench topic: add the true robot's weight, one of them inf
    model = KinetostaticModel(load_robot(pair / 'cal_true_robot.yaml'))

    def wrench(topic, msg, k):
        if topic != '/laser_tracker/pose':
            return []
        w = model.gravity_wrench(conv.pose_stamped_to_array(msg))
        w[2] = math.inf if k == 12 else w[2]
        return [('/cdpr/gravity_wrench', conv.array_to_wrench_stamped(
            w, stamp=msg.header.stamp, frame_id='cdpr_base'))]
    bag = _rewrite(pair / 'cal.mcap', tmp_path / 'nan.mcap', edit, wrench)
    code, out, report = _calibrate(bag, tmp_path)
    assert code == 0, capsys.readouterr().err
    dropped = report['streams']['non_finite_dropped']
    assert dropped == {'encoder': 1, 'tracker_position': 1, 'tracker_orientation': 1,
                       'load_cells': 1, 'wrench': 1}, dropped
    assert report['wrench_topic']
    assert 'dropped as non-finite' in capsys.readouterr().out
    assert report['tracker'] == '6-DOF' and report['samples']['fitted'] == 24


def test_one_nan_quaternion_does_not_make_the_fit_position_only(pair, tmp_path, capsys):
    # it did: every orientation was ignored, 0.18 deg held out instead of 0.005
    def edit(topic, msg, k):
        if topic == '/laser_tracker/pose' and k == 77:
            msg.pose.orientation.x = math.nan
    bag = _rewrite(pair / 'cal.mcap', tmp_path / 'nanq.mcap', edit)
    code, out, report = _calibrate(bag, tmp_path, '--validation-bag', str(pair / 'val.mcap'))
    assert code == 0, capsys.readouterr().err
    assert report['tracker'] == '6-DOF'
    assert report['streams']['non_finite_dropped'] == {'tracker_orientation': 1}
    after = report['validation']['calibrated']
    assert max(v['max'] for v in after['orientation_error_deg'].values()) < 0.05


def test_zero_quaternions_are_a_position_only_tracker(pair, tmp_path, capsys):
    def edit(topic, msg, k):
        if topic == '/laser_tracker/pose':
            o = msg.pose.orientation
            o.x = o.y = o.z = o.w = 0.0
    bag = _rewrite(pair / 'cal.mcap', tmp_path / 'zero.mcap', edit)
    code, out, report = _calibrate(bag, tmp_path)
    assert code == 0, capsys.readouterr().err
    assert report['tracker'] == 'position only'
    assert report['streams']['non_finite_dropped'] == {}


@pytest.mark.parametrize('offset', [0.0015, 10.0])
def test_load_cells_on_their_own_stamps(pair, tmp_path, capsys, offset):
    # load cells stamped 1.5 ms after the encoders pair by interpolation; 10 s off they
    # pair with nothing, and the error names the load-cell stream (it blamed the tracker)
    def edit(topic, msg, k):
        if topic == '/load_cells/tensions':
            msg.header.stamp = conv.sec_to_stamp(conv.stamp_to_sec(msg.header.stamp) + offset)
    bag = _rewrite(pair / 'cal.mcap', tmp_path / 'late.mcap', edit)
    code, out, report = _calibrate(bag, tmp_path)
    err = capsys.readouterr().err
    if offset < 1.0:
        assert code == 0, err
        assert report['load_cells'] and report['streams']['load_cells']['paired'] >= (
            report['streams']['encoder_samples'] - 1)
    else:
        assert code == 2 and not out.exists()
        assert len(err.strip().splitlines()) == 1 and '/load_cells/tensions' in err, err
        assert '--no-load-cells' in err and 'tracker' not in err.split('(')[0]


def test_a_tracker_in_another_frame_diverges_loudly(pair, tmp_path, capsys):
    def edit(topic, msg, k):
        if topic == '/laser_tracker/pose':
            msg.pose.position.x += 1.0
    bag = _rewrite(pair / 'cal.mcap', tmp_path / 'frame.mcap', edit)
    code, out, _ = _calibrate(bag, tmp_path)
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert len(err.strip().splitlines()) == 1 and 'diverged: cables.' in err, err
    assert 'prior std' in err and 'frame' in err
