"""
The shipped RViz config and Foxglove layout show what fk_node publishes.

Topic and service names are built from cdpr_msgs_py.topics and the node name
in the usual namespace, so a rename in the node breaks this test, not the
user's RViz.
"""
import json

import yaml

from harness import REPO_ROOT

from cdpr_fk.nodes.fk_node import NODE_NAME
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_msgs_py import topics

CONFIG = REPO_ROOT / 'cdpr_fk' / 'config'
NS = topics.DEFAULT_NAMESPACE
MARKERS = f'{NS}/{topics.CABLE_MARKERS}'
INITIAL_POSE = f'{NS}/{topics.INITIAL_POSE}'
RESET = f"{NS}/{NODE_NAME}/{topics.RESET_SERVICE.lstrip('~/')}"


def _topic(entry):
    topic = entry.get('Topic')
    return topic.get('Value') if isinstance(topic, dict) else topic


def test_rviz_config_shows_cables_platform_and_sends_initialpose():
    cfg = yaml.safe_load((CONFIG / 'cdpr_fk.rviz').read_text())
    manager = cfg['Visualization Manager']
    base_frames = {load_robot(packaged_robot_path(n)).base_frame for n in ('craft_like_4c',
                                                                             'craft_8c')}
    assert base_frames == {manager['Global Options']['Fixed Frame']}
    displays = {d['Class']: d for d in manager['Displays']}
    markers = displays['rviz_default_plugins/MarkerArray']
    assert _topic(markers) == MARKERS and markers['Enabled']
    assert markers['Namespaces'] == {'cables': True, 'platform': True}
    assert _topic(displays['rviz_default_plugins/Pose']) == f'{NS}/{topics.PLATFORM_POSE}'
    assert 'rviz_default_plugins/TF' in displays
    tools = {t['Class']: t for t in manager['Tools']}
    assert _topic(tools['rviz_default_plugins/SetInitialPose']) == INITIAL_POSE


def _panel_ids(layout):
    if isinstance(layout, str):
        return {layout}
    return _panel_ids(layout['first']) | _panel_ids(layout['second'])


def test_foxglove_layout_shows_cables_and_wires_initialpose_and_reset():
    layout = json.loads((CONFIG / 'cdpr_fk.foxglove.json').read_text())
    panels = layout['configById']
    assert _panel_ids(layout['layout']) == set(panels), 'every panel placed, none missing'
    scene = panels['3D!cdpr']
    assert scene['topics'][MARKERS]['visible']
    assert scene['topics'][f'{NS}/{topics.PLATFORM_POSE}']['visible']
    assert scene['followTf'] == load_robot(packaged_robot_path()).base_frame
    assert scene['publish']['poseEstimateTopic'] == INITIAL_POSE
    assert panels['CallService!reset']['serviceName'] == RESET
    plot = [p['value'] for p in panels['Plot!tensions']['paths']]
    assert all(v.startswith(f'{NS}/{topics.CABLE_TENSIONS}.effort[') for v in plot)
    assert panels['DiagnosticStatusPanel!solver']['selectedName'] == topics.FK_DIAGNOSTIC_NAME
