"""Launch fk_node in /cdpr, optionally with replay_node and compare_node.

    ros2 launch cdpr_fk cdpr_fk.launch.py
    ros2 launch cdpr_fk cdpr_fk.launch.py bag:=/path/run.mcap report_dir:=/tmp/report

Arguments: ``namespace`` (default /cdpr), ``params_file`` (fk_node parameters,
default the installed config/fk_node.yaml), ``bag`` (a recording: if given,
replay_node plays it), ``report_dir`` (if given, compare_node writes its
report there on shutdown), ``use_sim_time`` (default: true when a bag is
replayed).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory('cdpr_fk')
    config = os.path.join(share, 'config')

    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    bag = LaunchConfiguration('bag')
    report_dir = LaunchConfiguration('report_dir')
    use_sim_time = LaunchConfiguration('use_sim_time')

    have_bag = PythonExpression(["'", bag, "' != ''"])
    have_report = PythonExpression(["'", report_dir, "' != ''"])
    sim_time = PythonExpression(["'", use_sim_time, "'.lower() == 'true' or ('",
                                 use_sim_time, "' == 'auto' and '", bag, "' != '')"])

    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='/cdpr',
                              description='Namespace of fk_node and compare_node'),
        DeclareLaunchArgument('params_file', default_value=os.path.join(config, 'fk_node.yaml'),
                              description='fk_node parameter file'),
        DeclareLaunchArgument('bag', default_value='',
                              description='Recording (.mcap) to replay; empty = no replay_node'),
        DeclareLaunchArgument('report_dir', default_value='',
                              description='Report directory; empty = no compare_node'),
        DeclareLaunchArgument('use_sim_time', default_value='auto',
                              description="true/false, or auto = true when a bag is replayed"),
        Node(
            package='cdpr_fk', executable='fk_node', name='cdpr_fk',
            namespace=namespace, output='screen',
            parameters=[params_file, {'use_sim_time': sim_time}],
        ),
        Node(
            package='cdpr_fk', executable='compare_node', name='cdpr_compare',
            namespace=namespace, output='screen',
            parameters=[os.path.join(config, 'compare_node.yaml'),
                        {'report_dir': report_dir, 'use_sim_time': sim_time}],
            condition=IfCondition(have_report),
        ),
        Node(
            package='cdpr_fk', executable='replay_node', name='cdpr_replay',
            output='screen',
            parameters=[os.path.join(config, 'replay_node.yaml'), {'bag': bag}],
            condition=IfCondition(have_bag),
        ),
    ])
