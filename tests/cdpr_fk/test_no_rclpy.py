"""The core and fk_node's processor must stay usable without ROS: importing them loads no rclpy."""
import subprocess
import sys

import pytest

NO_ROS = ('rclpy', 'rosidl_runtime_py')


def _imports_without_rclpy(modules, then=''):
    code = ("import sys\n"
            f"import {', '.join(modules)}\n{then}"
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {NO_ROS!r})\n"
            "assert not bad, bad\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_core_imports_no_rclpy():
    done = _imports_without_rclpy([
        'cdpr_fk.robot', 'cdpr_fk.kinetostatics', 'cdpr_fk.solvers', 'cdpr_fk.ufknn',
        'cdpr_fk.simulation', 'cdpr_fk.report', 'cdpr_fk.parameters', 'cdpr_fk.calibration',
        'cdpr_fk.estimator', 'cdpr_fk.static_estimator'])
    assert done.returncode == 0, done.stderr


def test_fk_node_processor_config_and_outputs_import_no_rclpy():
    """fk_node's message handling runs without DDS (cdpr_fk_batch, the tests): the processor
    (with the estimator it builds), the configuration and the output builders."""
    done = _imports_without_rclpy([
        'cdpr_fk.nodes.fk_processor', 'cdpr_fk.nodes.fk_config', 'cdpr_fk.nodes.fk_outputs',
        'cdpr_msgs_py.sensor_inputs'],
        then=("from cdpr_fk.robot import load_robot, packaged_robot_path\n"
              "p = cdpr_fk.nodes.fk_processor.FkProcessor(load_robot(packaged_robot_path()), "
              "solver='newton')\n"
              "p.diagnostic_status()\n"))
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize('module', ['cdpr_fk.nodes.fk_node'])
def test_the_check_sees_rclpy(module):
    """The node itself imports rclpy: the check above would see it (it can fail)."""
    done = _imports_without_rclpy([module])
    assert done.returncode != 0 and 'rclpy' in done.stderr
