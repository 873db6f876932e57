"""Static checks of docker/Dockerfile (no Docker engine here, so it is not built)."""
import ast
import json
import re
import shlex

from harness import REPO_ROOT

DOCKERFILE = REPO_ROOT / 'docker' / 'Dockerfile'


def _instructions():
    """(keyword, argument) pairs with line continuations joined, comments dropped."""
    text = DOCKERFILE.read_text()
    lines, buf = [], ''
    for raw in text.splitlines():
        if not buf and raw.lstrip().startswith('#'):
            continue
        if raw.rstrip().endswith('\\'):
            buf += raw.rstrip()[:-1] + ' '
            continue
        buf += raw
        if buf.strip():
            kw, _, arg = buf.strip().partition(' ')
            lines.append((kw.upper(), arg.strip()))
        buf = ''
    return lines


def _console_scripts():
    tree = ast.parse((REPO_ROOT / 'cdpr_fk' / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'entry_points':
            eps = ast.literal_eval(node.value)
            return {s.split('=')[0].strip() for s in eps['console_scripts']}
    raise AssertionError('no entry_points in setup.py')


def _words(arg):
    if arg.startswith('['):
        return json.loads(arg)
    return shlex.split(arg)


def test_base_image_is_official_jazzy():
    froms = [a for k, a in _instructions() if k == 'FROM']
    assert froms and froms[0].split()[0] == 'ros:jazzy'


def test_copy_sources_exist():
    copies = [a for k, a in _instructions() if k in ('COPY', 'ADD')]
    assert copies
    for arg in copies:
        words = [w for w in _words(arg) if not w.startswith('--')]
        for src in words[:-1]:
            assert (REPO_ROOT / src).exists(), f'COPY source {src!r} missing in the repository'
    copied = ' '.join(copies)
    assert 'cdpr_fk' in copied and 'cdpr_msgs_py' in copied


def test_ros2_run_executables_are_console_scripts():
    scripts = _console_scripts()
    assert {'fk_node', 'replay_node', 'compare_node'} <= scripts
    found = []
    for kw, arg in _instructions():
        if kw in ('CMD', 'ENTRYPOINT', 'RUN'):
            text = ' '.join(_words(arg)) if arg.startswith('[') else arg
            found += re.findall(r'ros2\s+run\s+cdpr_fk\s+(\S+)', text)
    assert found, 'no `ros2 run cdpr_fk X` in CMD/ENTRYPOINT/RUN'
    for exe in found:
        assert exe in scripts, f'{exe!r} is not a console script of cdpr_fk'


def test_builds_with_colcon():
    runs = ' '.join(a for k, a in _instructions() if k == 'RUN')
    assert 'colcon build' in runs
