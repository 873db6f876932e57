"""
Launch fk_node in /cdpr, optionally with replay_node and compare_node.

    ros2 launch cdpr_fk cdpr_fk.launch.py robot_description:=my_robot.yaml
    ros2 launch cdpr_fk cdpr_fk.launch.py bag:=/path/run.mcap report_dir:=/tmp/report

Arguments (``ros2 launch cdpr_fk cdpr_fk.launch.py --show-args``):
``namespace`` (/cdpr), ``robot_description`` (robot file for fk_node and
compare_node; empty: fk_node's ``params_file`` decides, else its packaged
robot), ``params_file`` (given to every node after its packaged defaults;
default the installed config/fk_node.yaml), ``bag`` (if given, replay_node
plays it), ``report_dir`` (if given, compare_node writes its report there),
``expected_samples``, ``idle_timeout`` (compare_node), ``use_sim_time``,
``wait_for_subscribers`` (replay_node).

Step by step:

1. fk_node starts as a managed node (``LifecycleNode``); its ``autostart``
   (default true) configures and activates it.
2. compare_node (with ``report_dir``) starts at once and subscribes.
3. replay_node (with ``bag``) starts when fk_node reaches ``active`` (its
   ``~/transition_event``), or on its ``cdpr_fk ready`` line if that comes
   first (the fallback): never into a node still loading or compiling. It
   waits for fk_node's inputs (and the truth topics when compare_node runs),
   not for topics nobody subscribes to, and publishes /clock with sim time.
4. The run ends by itself: when replay_node exits (after its last message),
   compare_node gets SIGINT after :data:`END_GRACE_S` (the last poses are in),
   writes its report and exits; then everything is shut down (SIGINT), exit
   codes in the log (compare_node: 2 if fewer than ``expected_samples``
   matched). compare_node finishing by itself (``expected_samples`` reached,
   ``idle_timeout``), fk_node exiting or failing to configure also end it.
"""
import os

from ament_index_python.packages import get_package_share_directory
from cdpr_msgs_py import topics
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction,
                            RegisterEventHandler, TimerAction)
from launch.event_handlers import OnProcessExit, OnProcessIO
from launch.events import matches_action, Shutdown
from launch.events.process import ShutdownProcess
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition

#: What fk_node logs once it is active (subscribed, kernels loaded): the fallback trigger.
READY_TEXT = 'cdpr_fk ready'
#: After replay_node's exit: time for fk_node's last poses to reach compare_node (s).
END_GRACE_S = 3.0
#: compare_node's time to write its report after SIGINT before launch escalates (s).
REPORT_WRITE_TIMEOUT_S = 60.0
#: The truth topics compare_node subscribes (absolute), waited for only when it runs.
TRUTH_TOPICS = (topics.LASER_TRACKER_POSE, topics.LASER_TRACKER_TWIST, topics.LOAD_CELLS_TENSIONS)

ARGUMENTS = (
    ('namespace', '/cdpr', 'Namespace of fk_node and compare_node'),
    ('robot_description', '',
     'Robot file (path) for fk_node and compare_node; empty = as params_file says (fk_node: '
     'else its packaged CRAFT-like robot; compare_node: no cable-length error)'),
    ('params_file', None,
     'Parameter file given to every node after its packaged defaults (sections /**, '
     'cdpr_fk, cdpr_compare, cdpr_replay); default the installed config/fk_node.yaml'),
    ('bag', '', 'Recording to replay (bag directory, .mcap or .db3); empty = no replay_node'),
    ('report_dir', '', 'Report directory; empty = no compare_node'),
    ('expected_samples', '0',
     'compare_node: finish after this many matched pose pairs, exit 2 if fewer (count); '
     '0 = no expectation'),
    ('idle_timeout', '0.0',
     'compare_node: finish after this long without messages (s); 0 = off (a bag run ends '
     'when the replay does)'),
    ('use_sim_time', 'auto', 'true/false, or auto = true when a bag is replayed (/clock)'),
    ('wait_for_subscribers', '30.0',
     "replay_node: wait up to this long (s) for the subscribers of fk_node's inputs (and "
     'of the truth topics with a report) once fk_node is active'),
)


class StartOnce:
    """
    The given actions, once: on fk_node's ``active`` transition or its ready line.

    ``on_active`` is an OpaqueFunction body (the transition event);
    ``on_output`` an OnProcessIO callback. Output arrives in chunks that need
    not end at a line break; a line split over two chunks is still seen.
    """

    def __init__(self, text, actions):
        self.text = text
        self.actions = list(actions)
        self.started = False
        self._tail = ''

    def _start(self, why):
        if self.started:
            return None
        self.started = True
        return [LogInfo(msg=f'fk_node {why}: starting replay_node'), *self.actions]

    def on_active(self, context, *args, **kwargs):
        return self._start('is active')

    def on_output(self, event):
        if self.started:
            return None
        data = event.text.decode(errors='replace') if isinstance(event.text, bytes) \
            else str(event.text)
        window = self._tail + data
        if self.text in window:
            self._tail = ''
            return self._start(f'logged "{self.text}"')
        self._tail = window[-len(self.text):]
        return None


def shutdown(context, reason):
    """
    Shut the launch down (an OpaqueFunction body), unless it already is.

    A second Shutdown event makes launch_ros fail ("Cannot shutdown a ROS adapter
    that is not running", launch exit code 1): fk_node exits *because* of the first.
    """
    if context.is_shutdown:
        return None
    return [EmitEvent(event=Shutdown(reason=reason))]


def _on_exit_shutdown(reason):
    """Return an OnProcessExit body (event, context) that calls :func:`shutdown`."""
    return lambda _event, context: shutdown(context, reason)


def _argument(context, name):
    return str(context.launch_configurations.get(name, '')).strip()


def _number(context, name, kind):
    text = _argument(context, name)
    try:
        value = kind(text)
    except ValueError:
        raise RuntimeError(f'launch argument {name}:={text!r} is not a number') from None
    if value < 0:
        raise RuntimeError(f'launch argument {name}:={text} must be >= 0')
    return value


def _robot_file(context):
    path = _argument(context, 'robot_description')
    if not path:
        return {}
    path = os.path.abspath(os.path.expanduser(path))
    if not os.path.isfile(path):
        raise RuntimeError(f'launch argument robot_description:={path}: no such file')
    return {'robot_description': path}


def _use_sim_time(context, bag):
    text = _argument(context, 'use_sim_time').lower()
    if text not in ('auto', 'true', 'false'):
        raise RuntimeError(f'launch argument use_sim_time:={text!r}: expected true, false or '
                           'auto')
    return text == 'true' or (text == 'auto' and bool(bag))


def _nodes(context, config):
    """Build the nodes and their event wiring from the launch arguments (see the module doc)."""
    namespace = _argument(context, 'namespace')
    params_files = [f for f in [_argument(context, 'params_file')] if f]
    bag, report_dir = _argument(context, 'bag'), _argument(context, 'report_dir')
    robot = _robot_file(context)
    sim_time = _use_sim_time(context, bag)
    expected = _number(context, 'expected_samples', int)
    idle_timeout = _number(context, 'idle_timeout', float)
    wait = _number(context, 'wait_for_subscribers', float)

    fk_node = LifecycleNode(
        package='cdpr_fk', executable='fk_node', name='cdpr_fk', namespace=namespace,
        output='screen', parameters=[*params_files, {'use_sim_time': sim_time, **robot}])
    entities = [
        fk_node,
        RegisterEventHandler(OnProcessExit(
            target_action=fk_node, on_exit=_on_exit_shutdown('fk_node exited'))),
    ]
    # a failed configure (autostart or by hand) leaves fk_node unconfigured: nothing to run
    for failed_from in ('configuring', 'errorprocessing'):
        entities.append(RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=fk_node, start_state=failed_from, goal_state='unconfigured',
            entities=[LogInfo(msg='fk_node could not configure (see its error line)'),
                      OpaqueFunction(function=shutdown,
                                     args=['fk_node could not configure'])])))
    compare_node = None
    if report_dir:
        compare_node = Node(
            package='cdpr_fk', executable='compare_node', name='cdpr_compare',
            namespace=namespace, output='screen',
            sigterm_timeout=str(REPORT_WRITE_TIMEOUT_S),
            parameters=[os.path.join(config, 'compare_node.yaml'), *params_files,
                        {'report_dir': report_dir, 'use_sim_time': sim_time,
                         'expected_samples': expected, 'idle_timeout': idle_timeout, **robot}])
        entities += [
            compare_node,
            # the report is written: the run is over (its exit code is in the log)
            RegisterEventHandler(OnProcessExit(
                target_action=compare_node,
                on_exit=_on_exit_shutdown('compare_node wrote its report'))),
        ]
    if bag:
        # fk_node's encoder input; its other inputs (gravity_wrench, imu, ...) are waited
        # for by replay_node's graph rule: they show up in the graph with the encoders'
        prefix = '/' + namespace.strip('/') if namespace.strip('/') else ''
        fk_inputs = [f'{prefix}/{topics.JOINT_STATES}']
        replay_node = Node(
            package='cdpr_fk', executable='replay_node', name='cdpr_replay', output='screen',
            parameters=[os.path.join(config, 'replay_node.yaml'), *params_files,
                        {'bag': bag, 'clock': sim_time, 'wait_for_subscribers': wait,
                         'wait_for_topics': fk_inputs + (list(TRUTH_TOPICS) if report_dir
                                                         else [])}])
        start = StartOnce(READY_TEXT, [replay_node])

        def end_run(event, _context):
            then = ([EmitEvent(event=ShutdownProcess(
                process_matcher=matches_action(compare_node)))] if compare_node is not None
                    else [OpaqueFunction(function=shutdown, args=['replay finished'])])
            return [LogInfo(msg=f'replay_node exited ({event.returncode}): ending the run in '
                                f'{END_GRACE_S:g} s'),
                    TimerAction(period=END_GRACE_S, actions=then)]

        entities += [
            RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=fk_node, goal_state='active',
                entities=[OpaqueFunction(function=start.on_active)])),
            RegisterEventHandler(OnProcessIO(
                target_action=fk_node, on_stdout=start.on_output, on_stderr=start.on_output)),
            RegisterEventHandler(OnProcessExit(target_action=replay_node, on_exit=end_run)),
        ]
    return entities


def generate_launch_description():
    config = os.path.join(get_package_share_directory('cdpr_fk'), 'config')
    defaults = {'params_file': os.path.join(config, 'fk_node.yaml')}
    return LaunchDescription([
        *[DeclareLaunchArgument(name, default_value=defaults.get(name, default),
                                description=text) for name, default, text in ARGUMENTS],
        OpaqueFunction(function=_nodes, args=[config]),
    ])
