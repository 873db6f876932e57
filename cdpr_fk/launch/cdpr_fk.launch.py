"""
Launch fk_node in /cdpr, optionally with replay_node and compare_node.

    ros2 launch cdpr_fk cdpr_fk.launch.py
    ros2 launch cdpr_fk cdpr_fk.launch.py bag:=/path/run.mcap report_dir:=/tmp/report

Arguments: ``namespace`` (default /cdpr), ``params_file`` (fk_node parameters,
default the installed config/fk_node.yaml), ``bag`` (a recording: if given,
replay_node plays it), ``report_dir`` (if given, compare_node writes its
report there on shutdown), ``expected_samples`` (compare_node: exit 2 if
fewer pose pairs were matched; default 0 = no expectation),
``use_sim_time`` (default: true when a bag is replayed),
``wait_for_subscribers`` (replay_node, s, default 30.0).

No replay into an fk_node that is not ready: replay_node is started only
when fk_node logs its ready line (``cdpr_fk ready``: kernels loaded and
every subscription made). On the first start after an install without
``cdpr_fk_warmup`` that takes ~20 s while the numba kernels compile (fk_node
says so in its log). If fk_node exits, or compare_node has written its report
(SIGINT, ``expected_samples`` reached, or its ``idle_timeout``), the launch
shuts down; compare_node's exit code (2: fewer than ``expected_samples``
matched) is in the launch log.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit, OnProcessIO
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

#: What fk_node logs once it subscribes with its kernels loaded (fk_node.py).
READY_TEXT = 'cdpr_fk ready'


class StartOnReadyLine:
    """
    OnProcessIO callback: the given actions, once, when a line holds ``text``.

    Output arrives in chunks that need not end at a line break; a line split
    over two chunks is still seen.
    """

    def __init__(self, text, actions):
        self.text = text
        self.actions = list(actions)
        self.started = False
        self._tail = ''

    def __call__(self, event):
        if self.started:
            return None
        data = event.text.decode(errors='replace') if isinstance(event.text, bytes) \
            else str(event.text)
        window = self._tail + data
        if self.text in window:
            self.started = True
            self._tail = ''
            return self.actions
        self._tail = window[-len(self.text):]
        return None


def generate_launch_description():
    share = get_package_share_directory('cdpr_fk')
    config = os.path.join(share, 'config')

    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    bag = LaunchConfiguration('bag')
    report_dir = LaunchConfiguration('report_dir')
    use_sim_time = LaunchConfiguration('use_sim_time')
    expected_samples = LaunchConfiguration('expected_samples')
    wait_for_subscribers = LaunchConfiguration('wait_for_subscribers')

    have_bag = PythonExpression(["'", bag, "' != ''"])
    have_report = PythonExpression(["'", report_dir, "' != ''"])
    sim_time = PythonExpression(["'", use_sim_time, "'.lower() == 'true' or ('",
                                 use_sim_time, "' == 'auto' and '", bag, "' != '')"])

    fk_node = Node(
        package='cdpr_fk', executable='fk_node', name='cdpr_fk',
        namespace=namespace, output='screen',
        parameters=[params_file, {'use_sim_time': sim_time}],
    )
    replay_node = Node(
        package='cdpr_fk', executable='replay_node', name='cdpr_replay',
        output='screen',
        parameters=[os.path.join(config, 'replay_node.yaml'),
                    {'bag': bag, 'wait_for_subscribers': wait_for_subscribers}],
        condition=IfCondition(have_bag),
    )
    compare_node = Node(
        package='cdpr_fk', executable='compare_node', name='cdpr_compare',
        namespace=namespace, output='screen',
        parameters=[os.path.join(config, 'compare_node.yaml'),
                    {'report_dir': report_dir, 'use_sim_time': sim_time,
                     'expected_samples': expected_samples}],
        condition=IfCondition(have_report),
    )
    start_replay = StartOnReadyLine(READY_TEXT, [replay_node])

    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='/cdpr',
                              description='Namespace of fk_node and compare_node'),
        DeclareLaunchArgument('params_file', default_value=os.path.join(config, 'fk_node.yaml'),
                              description='fk_node parameter file'),
        DeclareLaunchArgument('bag', default_value='',
                              description='Recording to replay (bag directory, .mcap or .db3); '
                                          'empty = no replay_node'),
        DeclareLaunchArgument('report_dir', default_value='',
                              description='Report directory; empty = no compare_node'),
        DeclareLaunchArgument('expected_samples', default_value='0',
                              description='compare_node: exit 2 if fewer pose pairs matched '
                                          '(count); 0 = no expectation'),
        DeclareLaunchArgument('use_sim_time', default_value='auto',
                              description='true/false, or auto = true when a bag is replayed'),
        DeclareLaunchArgument('wait_for_subscribers', default_value='30.0',
                              description='replay_node: wait up to this long for subscribers '
                                          'once fk_node is ready (s)'),
        fk_node,
        compare_node,
        # replay_node starts on fk_node's ready line, never into a node still compiling
        RegisterEventHandler(
            OnProcessIO(target_action=fk_node, on_stdout=start_replay, on_stderr=start_replay),
            condition=IfCondition(have_bag),
        ),
        RegisterEventHandler(OnProcessExit(
            target_action=fk_node,
            on_exit=[EmitEvent(event=Shutdown(reason='fk_node exited'))])),
        # the report is written: the run is over (its exit code is in the log)
        RegisterEventHandler(OnProcessExit(
            target_action=compare_node,
            on_exit=[EmitEvent(event=Shutdown(reason='compare_node wrote its report'))]),
            condition=IfCondition(have_report)),
    ])
