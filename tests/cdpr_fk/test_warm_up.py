"""warm_up compiles every kernel the node's message path uses (no compiler after ready).

Checked through numba itself: after ``warm_up``, handling messages (cold
start, warm solves, covariance, diagnostics) must not add a compiled
signature to any dispatcher of the core. A kernel left out of ``warm_up``
made the first message of a fresh install wait ~11 s for the compiler.
"""
import subprocess
import sys

import pytest

SCRIPT = r'''
import sys
import numpy as np
from numba.core.registry import CPUDispatcher
import cdpr_fk
from cdpr_fk import kinetostatics, parameters, solver_base, solvers, ufknn, uncertainty
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.robot import load_robot, packaged_robot_path
from sensor_msgs.msg import JointState

robot = load_robot(packaged_robot_path(sys.argv[1]))
model = KinetostaticModel(robot)
solvers.warm_up(model)
processor = FkProcessor(robot, solver=sys.argv[2])

import importlib
from pathlib import Path
# every module of the core (the split modules included), found on disk
CORE = [importlib.import_module(f'cdpr_fk.{p.stem}')
        for p in sorted(Path(kinetostatics.__file__).parent.glob('*.py'))
        if p.stem not in ('__init__', 'demo', 'report')]


def compiled():
    out = {}
    for mod in CORE:
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher):
                out[f'{mod.__name__}.{name}'] = len(obj.signatures)
    return out

before = compiled()
pose = np.array([0.3, -0.2, 1.2, 0.0, 0.0, 0.0])
la = model.undeformed_lengths(pose, solvers.initial_tensions(model, pose))
msg = JointState()
msg.name = list(robot.joint_names)
for k in range(3):
    pos = (la * (1 + 1e-4 * k) - robot.length_offset) / robot.length_per_unit
    msg.position = [float(v) for v in pos]
    assert processor.handle_joint_state(msg) is not None, processor.last_error
processor.diagnostic_status()
frozen = la.copy()
frozen.setflags(write=False)     # e.g. computed from a robot's read-only arrays
processor.estimator.solver.solve_into(frozen, None)
processor.estimator.solver.solve(frozen)
after = compiled()
new = sorted(k for k in after if after[k] != before.get(k, 0))
print(' '.join(new))
'''


@pytest.mark.parametrize('robot_name,solver', [('craft_like_4c', 'ufknn'),
                                               ('craft_like_4c_pulley', 'newton')])
def test_no_kernel_compiles_after_warm_up(robot_name, solver):
    done = subprocess.run([sys.executable, '-c', SCRIPT, robot_name, solver],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == '', f'compiled after warm_up: {done.stdout.strip()}'
