"""
The bundled recordings: exact CDR for a strict decoder, rosbag2's MCAP layout, regeneration
(same decoded values within 1e-12 on any CPU, same bytes where the numerics match).

Checked with readers that are not ours: ``rosbags``' AnyReader (types from the
definitions stored in the file, strict CDR decoder that rejects left-over
bytes) and the ``mcap`` library's reader (records as INTERFACE.md states).
"""
import importlib.util
import os
from pathlib import Path
import platform
import subprocess
import sys

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader


RECORDINGS = Path(__file__).resolve().parents[2] / 'recordings'
FILES = sorted(RECORDINGS.glob('*.mcap'))
SPIRAL = RECORDINGS / 'craft_like_4c_spiral.yaml'
CHECK_TOOL = RECORDINGS.parent / 'tools' / 'check_recordings.py'


def test_every_recording_has_a_simulated_sidecar():
    assert {'craft_like_4c_hardware_like.mcap', 'craft_like_4c_spiral.mcap',
            'craft_like_4c_spiral_fixed_tension.mcap', 'craft_like_4c_calibration.mcap',
            'craft_like_4c_validation.mcap'} <= {f.name for f in FILES}
    for f in FILES:
        assert yaml.safe_load(f.with_suffix('.yaml').read_text())['simulated'] is True


@pytest.mark.parametrize('path', FILES, ids=[f.stem for f in FILES])
def test_every_message_decodes_with_the_strict_rosbags_decoder(path):
    side = yaml.safe_load(path.with_suffix('.yaml').read_text())
    count = 0
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():
            # raises "CDR message size mismatch" for a message with bytes left over
            msg = reader.deserialize(raw, connection.msgtype)
            count += 1
            if connection.topic == '/cdpr/joint_states':
                assert len(msg.position) == 4
    assert count == side['messages']


@pytest.mark.parametrize('path', FILES, ids=[f.stem for f in FILES])
def test_rosbag2_mcap_layout(path):
    side = yaml.safe_load(path.with_suffix('.yaml').read_text())
    with open(path, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(side['topics'].values())
    for s in schemas.values():
        assert s.encoding == 'ros2msg'
        assert f"{'=' * 80}\nMSG: std_msgs/Header\n" in s.data.decode()
    for ch in summary.channels.values():
        assert ch.message_encoding == 'cdr'
        (qos,) = yaml.safe_load(ch.metadata['offered_qos_profiles'])
        assert qos['reliability'] == 'reliable' and qos['durability'] == 'volatile'
    assert {c.topic for c in summary.channels.values()} == set(side['topics'])


def _check_recordings_tool():
    spec = importlib.util.spec_from_file_location('check_recordings', CHECK_TOOL)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    return tool


def test_regenerated_recording_has_the_same_values(tmp_path):
    # the smallest recording, from its sidecar's command with --out moved to tmp_path; the
    # byte promise (numerics.yaml) is make check-recordings', not a test's: libm, llvmlite
    # and the CPU give other last bits than the numerics key records
    tool = _check_recordings_tool()
    problems = tool.check(SPIRAL, tmp_path, bytes_promised=False)
    assert problems == [], '\n'.join(problems)


@pytest.mark.skipif(platform.machine() != 'x86_64', reason='OpenBLAS x86-64 kernel names')
def test_regenerated_with_another_cpus_blas_kernels_has_the_same_values(tmp_path):
    # OpenBLAS picks its kernels by CPU: Haswell is what it runs on AMD EPYC (Zen 1-3);
    # the bytes then differ (the 2026 AMD failure), the decoded values must not
    env = dict(os.environ, OPENBLAS_CORETYPE='Haswell')
    done = subprocess.run([sys.executable, str(CHECK_TOOL), '--out', str(tmp_path), str(SPIRAL)],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "'openblas_cores': ['Haswell']" in done.stdout, done.stdout
    assert 'values equal within 1e-12' in done.stdout, done.stdout


def _perturbed_copy(original, out, topic, index, change):
    """A copy of ``original`` with message ``index`` of ``topic`` changed by ``change(msg)``."""
    from cdpr_msgs_py import bags, mcap_io
    seen = 0
    with mcap_io.McapWriter(out) as w:
        for rec in bags.read_messages(original):
            if rec.topic == topic:
                if seen == index:
                    msg = bags.deserialize(rec)
                    change(msg)
                    w.add(rec.topic, msg, rec.log_time)
                    seen += 1
                    continue
                seen += 1
            w.add(rec.topic, rec.data, rec.log_time, type_name=rec.type_name)
    return out


def test_the_value_comparison_catches_a_change_of_1e_9(tmp_path):
    from cdpr_msgs_py.bag_compare import compare_bags
    original = SPIRAL.with_suffix('.mcap')
    same = _perturbed_copy(original, tmp_path / 'same.mcap', '/load_cells/tensions', 7,
                           lambda m: None)
    assert same.read_bytes() != original.read_bytes()        # another file name inside
    assert compare_bags(original, same).differences == []

    def nudge(msg):
        msg.effort = [msg.effort[0], msg.effort[1] + 1e-9, *msg.effort[2:]]
    changed = _perturbed_copy(original, tmp_path / 'changed.mcap', '/load_cells/tensions', 7,
                              nudge)
    result = compare_bags(original, changed)
    assert result.count == 1, result.differences
    assert result.differences[0].startswith('/load_cells/tensions[7].effort[1]: ')
    assert 1e-11 < result.largest < 1e-9     # scaled by the ~40 N tension
