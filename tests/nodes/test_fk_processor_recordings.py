"""
Every bundled recording through fk_node's processor: no published pose is unstable or flipped.

For each ``recordings/*.mcap`` (the robot file its sidecar names), in process:
each solver (ufknn, newton, lsq) on the encoders (and the recorded
gravity_wrench), and, where the recording has load cells or an IMU, the
fused solve with them (each sample's sensor messages before its encoder
message, as a synchronized system delivers them). Every published pose is
checked with the energy Hessian by finite differences of the energy
gradient (``KinetostaticModel.stability_eigenvalue``, not the solvers'
compiled gate) at the undeformed lengths of the published state (the
measured ones without fusion, the fused state's xi(s, t) with it), and for
being upright (R_zz > 0) with canonical roll and pitch.

Subsampled to keep the scan to ~30 s: every k-th encoder sample, k =
ceil(samples / MAX_SAMPLES) (the sensor and wrench messages of the kept
stamps only), so a long recording is scanned over its whole length with
larger steps between samples, which the warm start must also survive.
"""
from collections import defaultdict
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_msgs_py import bags, topics
from cdpr_msgs_py import conversions as cv

REPO = Path(__file__).resolve().parents[2]
RECORDINGS = sorted((REPO / 'recordings').glob('*.mcap'))
MAX_SAMPLES = 200
SOLVERS = ('ufknn', 'newton', 'lsq')
TENSION_TOPICS = (topics.LOAD_CELLS_TENSIONS,
                  topics.DEFAULT_NAMESPACE + '/' + topics.MEASURED_TENSIONS)
SENSOR_TOPICS = TENSION_TOPICS + (topics.RECORDED_IMU,)
INPUT_TOPICS = SENSOR_TOPICS + (topics.RECORDED_JOINT_STATES, topics.RECORDED_GRAVITY_WRENCH)


def robot_of(bag: Path):
    side = yaml.safe_load(bag.with_suffix('.yaml').read_text()) or {}
    if side.get('robot_file'):
        return load_robot(REPO / side['robot_file'])
    return load_robot(packaged_robot_path(side.get('robot_name', 'craft_like_4c')))


@pytest.fixture(scope='module')
def recordings():
    """Per recording: (robot, [(stamp ns, topic, message)] subsampled, sensors first)."""
    out = {}
    for bag in RECORDINGS:
        by_stamp = defaultdict(list)
        with bags.open_bag(bag) as reader:
            for item in reader.messages():
                if item.topic in INPUT_TOPICS:
                    msg = bags.deserialize(item)
                    by_stamp[cv.stamp_to_ns(msg.header.stamp)].append((item.topic, msg))
        encoder_stamps = [ns for ns in sorted(by_stamp)
                          if any(t == topics.RECORDED_JOINT_STATES for t, _ in by_stamp[ns])]
        step = max(1, math.ceil(len(encoder_stamps) / MAX_SAMPLES))
        events = []
        for ns in encoder_stamps[::step]:
            items = sorted(by_stamp[ns], key=lambda e: e[0] == topics.RECORDED_JOINT_STATES)
            events += [(ns, topic, msg) for topic, msg in items]
        out[bag.name] = (robot_of(bag), events)
    return out


def modes(robot, events):
    """(solver, fusion, dynamics.model) of the scans of a recording."""
    has_sensors = any(topic in SENSOR_TOPICS for _, topic, _ in events)
    static = [(solver, False, 'static') for solver in SOLVERS]
    fused = [('newton', True, 'static')] if has_sensors else []
    # a robot file with inertia: fk_node's default (auto) runs the rigid_body estimator
    moving = [('newton', True, 'rigid_body')] if robot.inertia is not None else []
    return static + fused + moving


def scan(robot, events, solver: str, fusion: bool, dynamics: str = 'static'
         ) -> tuple[int, int, list[str]]:
    """
    Replay; return (encoder messages, published poses, what was wrong with any of them).

    ``dynamics`` 'rigid_body': a moving platform is not at a static equilibrium,
    so only upright, canonical and taut are checked.
    """
    proc = FkProcessor(robot, solver=solver, dynamics_model=dynamics)
    proc.want_covariance = False
    model = KinetostaticModel(robot)
    messages = published = 0
    bad = []
    for ns, topic, msg in events:
        if topic == topics.RECORDED_GRAVITY_WRENCH:
            proc.handle_wrench(msg)
        elif topic in TENSION_TOPICS:
            if fusion:
                proc.handle_tensions(msg)
        elif topic == topics.RECORDED_IMU:
            if fusion:
                proc.handle_imu(msg)
        else:
            messages += 1
            if proc.handle_joint_state(msg) is None:
                continue
            published += 1
            pose = np.asarray(proc.estimator.pose)
            where = f'stamp {ns * 1e-9:.3f} s'
            if dynamics == 'static':
                result, lengths, wrench = proc.estimator.last_accepted
                if not np.array_equal(pose, result.pose):
                    bad.append(f'{where}: last_accepted is not the published pose')
                eig = model.stability_eigenvalue(pose, lengths, wrench)
                if not eig > 0.0:
                    bad.append(f'{where}: unstable (smallest Hessian eigenvalue {eig:.4g})')
            if not math.cos(pose[3]) * math.cos(pose[4]) > 0.0:
                bad.append(f'{where}: flipped (roll {pose[3]:.3f}, pitch {pose[4]:.3f} rad)')
            if not (abs(pose[3]) < 0.5 * math.pi and abs(pose[4]) <= 0.5 * math.pi):
                bad.append(f'{where}: roll/pitch not canonical {pose[3:5].tolist()}')
            if not np.all(proc.estimator.tensions >= 0.0):
                bad.append(f'{where}: a published tension is negative')
    return messages, published, bad


@pytest.mark.parametrize('name', [b.name for b in RECORDINGS])
def test_no_published_pose_of_a_recording_is_unstable_or_flipped(recordings, name):
    robot, events = recordings[name]
    for solver, fusion, dynamics in modes(robot, events):
        messages, published, bad = scan(robot, events, solver, fusion, dynamics)
        label = f'{name} solver={solver} fusion={"on" if fusion else "off"} {dynamics}'
        assert messages > 0, label
        # a mode that publishes nothing would pass the checks below without checking anything
        # (the UNIBO-like recordings with the nominal robot, unfused: ~40 % published)
        assert published >= 0.25 * messages, f'{label}: {published} of {messages} published'
        assert not bad, f'{label}: {len(bad)} of {published} published: {bad[:3]}'
        if fusion and name.startswith('uacdpr_like_4c'):
            # the UNIBO-like recordings with the nominal robot: fusion publishes every sample
            assert published == messages, f'{label}: {published} of {messages} published'
