"""colcon builds ros_ws/ (as on a controller PC) and the installed fk_node runs."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from harness import REPO_ROOT, ros_client, ros_environment, stop_node, wait_for

from cdpr_msgs_py import qos

VENV_BIN = Path(sys.executable).absolute().parent


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    colcon = VENV_BIN / 'colcon'
    if not colcon.exists():
        pytest.skip('colcon not installed in the venv')
    tmp = tmp_path_factory.mktemp('ws')
    env = dict(os.environ, PATH=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    env.pop('PYTHONPATH', None)
    proc = subprocess.run(
        [str(colcon), '--log-base', str(tmp / 'log'), 'build',
         '--build-base', str(tmp / 'build'), '--install-base', str(tmp / 'install'),
         '--base-paths', str(REPO_ROOT / 'ros_ws' / 'src')],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return tmp / 'install'


def test_symlinks_are_relative():
    for pkg in ('cdpr_fk', 'cdpr_msgs_py'):
        link = REPO_ROOT / 'ros_ws' / 'src' / pkg
        assert link.is_symlink() and not os.path.isabs(os.readlink(link))
        assert (link / 'package.xml').exists()


def test_install_layout(install):
    lib = install / 'cdpr_fk' / 'lib' / 'cdpr_fk'
    for exe in ('fk_node', 'replay_node', 'compare_node', 'cdpr_calibrate', 'cdpr_fk_batch'):
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe
    share = install / 'cdpr_fk' / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'cdpr_fk').is_file()
    assert (share / 'cdpr_fk' / 'package.xml').is_file()
    assert (share / 'cdpr_fk' / 'launch' / 'cdpr_fk.launch.py').is_file()
    assert (share / 'cdpr_fk' / 'config' / 'fk_node.yaml').is_file()
    assert (share / 'cdpr_fk' / 'config' / 'cdpr_fk.rviz').is_file()
    assert (share / 'cdpr_fk' / 'config' / 'cdpr_fk.foxglove.json').is_file()
    assert (lib / 'cdpr_fk_warmup').is_file()
    assert (install / 'cdpr_msgs_py' / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'cdpr_msgs_py').is_file()
    assert list(install.glob('cdpr_fk/lib/python3*/site-packages/cdpr_fk/robots/craft_like_4c.yaml'))


def test_build_compiled_the_kernels_into_the_install_space(install):
    """setup.py's install step ran cdpr_fk_warmup: the first fk_node loads, not compiles."""
    (pkg,) = install.glob('cdpr_fk/lib/python3*/site-packages/cdpr_fk')
    site = [str(p) for p in install.glob('*/lib/python3*/site-packages')]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(site))
    env.pop('NUMBA_CACHE_DIR', None)
    code = ('import cdpr_fk.warmup as w, sys; m = w.kernel_modules(); '
            'print(w.__file__, [p.name for p in m], w.kernel_cache_missing())')
    out = subprocess.run([sys.executable, '-c', code], env=env, cwd=install, text=True,
                         capture_output=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert str(pkg) in out.stdout, 'the installed copy was checked'
    assert "'newton.py'" in out.stdout and out.stdout.rstrip().endswith('[]'), out.stdout
    assert list((pkg / '__pycache__').glob('newton.*.nbi'))


@pytest.mark.ros
def test_installed_fk_node_starts_and_exits_zero(install):
    site = [str(p) for p in install.glob('*/lib/python3*/site-packages')]
    with ros_environment() as env:
        env = dict(env, PYTHONPATH=os.pathsep.join(site))
        # run from a directory without the sources, so the installed copy is imported
        proc = subprocess.Popen(
            [str(install / 'cdpr_fk' / 'lib' / 'cdpr_fk' / 'fk_node'), '--ros-args',
             '-p', 'solver:=newton', '-p', 'diagnostics_period:=0.1',
             '--params-file', str(install / 'cdpr_fk' / 'share' / 'cdpr_fk' / 'config' / 'fk_node.yaml')],
            env=env, cwd=install, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        with ros_client() as (node, spin):
            diags = []
            node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, qos.DIAGNOSTICS)
            # colcon build compiled the numba kernels (test above); generous all the
            # same (a loaded machine), not a performance check
            assert wait_for(lambda: diags or proc.poll() is not None, 120, spin)
        rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'cdpr_fk ready' in out and 'Traceback' not in out
    assert str(install) in out, 'the packaged robot should come from the install space'
    assert 'compiling numba kernels' not in out, 'colcon build compiled them already'
