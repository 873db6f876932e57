"""The core must stay usable without ROS: importing it loads no rclpy."""
import subprocess
import sys


def test_core_imports_no_rclpy():
    code = ("import sys\n"
            "import cdpr_fk.robot, cdpr_fk.kinetostatics, cdpr_fk.solvers, cdpr_fk.ufknn, "
            "cdpr_fk.simulation, cdpr_fk.report, cdpr_fk.parameters, cdpr_fk.calibration\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py'))\n"
            "assert not bad, bad\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
