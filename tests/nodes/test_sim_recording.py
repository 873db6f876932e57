"""
The bundled recordings: exact CDR for a strict decoder, rosbag2's MCAP layout, regeneration.

Checked with readers that are not ours: ``rosbags``' AnyReader (types from the
definitions stored in the file, strict CDR decoder that rejects left-over
bytes) and the ``mcap`` library's reader (records as INTERFACE.md states).
"""
import shlex
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from cdpr_fk.nodes import sim_recording

RECORDINGS = Path(__file__).resolve().parents[2] / 'recordings'
FILES = sorted(RECORDINGS.glob('*.mcap'))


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


def test_regenerating_from_the_sidecar_gives_the_same_bytes(tmp_path):
    # the smallest recording; its sidecar command with --out moved to tmp_path (same name)
    original = RECORDINGS / 'craft_like_4c_spiral.mcap'
    side = yaml.safe_load(original.with_suffix('.yaml').read_text())
    argv = shlex.split(side['generator']['command'])
    out = tmp_path / original.name
    argv[argv.index('--out') + 1] = str(out)
    sidecar = tmp_path / 'craft_like_4c_spiral.yaml'
    side_tmp = dict(side, generator=dict(side['generator'], command=shlex.join(argv)))
    sidecar.write_text(yaml.safe_dump(side_tmp))
    assert sim_recording.main(['--regenerate', str(sidecar)]) == 0
    assert out.read_bytes() == original.read_bytes()
    regenerated = yaml.safe_load(sidecar.read_text())
    assert regenerated == side_tmp
