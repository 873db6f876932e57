"""`colcon test` in ros_ws runs each package's ament linter tests, and they pass."""
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from harness import REPO_ROOT

VENV_BIN = Path(sys.executable).absolute().parent


def test_colcon_test_runs_flake8_and_pep257_in_both_packages(tmp_path):
    colcon = VENV_BIN / 'colcon'
    if not colcon.exists():
        pytest.skip('colcon not installed in the venv')
    env = dict(os.environ, PATH=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    env.pop('PYTHONPATH', None)
    # the linters need no compiled kernels (test_colcon_build checks those): ~1 min less
    env['CDPR_FK_SKIP_KERNELS'] = '1'
    bases = ['--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
             '--base-paths', str(REPO_ROOT / 'ros_ws' / 'src')]
    for verb in ('build', 'test'):
        proc = subprocess.run([str(colcon), '--log-base', str(tmp_path / 'log'), verb, *bases],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        # colcon test exits 0 with failing tests; the results are in the junit files
        assert proc.returncode == 0, proc.stdout + proc.stderr
    for pkg in ('cdpr_fk', 'cdpr_msgs_py'):
        suite = ET.parse(tmp_path / 'build' / pkg / 'pytest.xml').getroot()
        if suite.tag == 'testsuites':
            suite = suite.find('testsuite')
        names = {case.get('name') for case in suite.iter('testcase')}
        assert {'test_flake8', 'test_pep257'} <= names, (pkg, names)
        problems = [(case.get('name'), (child.get('message') or '')[:2000])
                    for case in suite.iter('testcase') for child in case
                    if child.tag in ('failure', 'error')]
        assert not problems, (pkg, problems)
