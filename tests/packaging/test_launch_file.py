"""
The launch file, run against stand-ins for launch and launch_ros.

launch and launch_ros are not on PyPI, so ``ros2 launch`` cannot run here.
These stand-ins record what the launch file builds; the test then drives the
event handler with fk_node output the way launch does (ProcessIO events
whose ``text`` is bytes in arbitrary chunks) and checks that replay_node is
started on fk_node's ready line, and only then.
"""
import importlib.util
import sys
import types

import pytest

from harness import REPO_ROOT

LAUNCH_FILE = REPO_ROOT / 'cdpr_fk' / 'launch' / 'cdpr_fk.launch.py'


class _Recorded:
    """Any launch entity: keeps its positional and keyword arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub(name, **attrs):
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    return module


@pytest.fixture
def launch_description(monkeypatch):
    classes = {n: type(n, (_Recorded,), {}) for n in (
        'LaunchDescription', 'DeclareLaunchArgument', 'EmitEvent', 'RegisterEventHandler',
        'IfCondition', 'OnProcessExit', 'OnProcessIO', 'Shutdown', 'LaunchConfiguration',
        'PythonExpression', 'Node')}
    stubs = {
        'launch': _stub('launch', LaunchDescription=classes['LaunchDescription']),
        'launch.actions': _stub('launch.actions', **{k: classes[k] for k in (
            'DeclareLaunchArgument', 'EmitEvent', 'RegisterEventHandler')}),
        'launch.conditions': _stub('launch.conditions', IfCondition=classes['IfCondition']),
        'launch.event_handlers': _stub('launch.event_handlers', OnProcessExit=classes[
            'OnProcessExit'], OnProcessIO=classes['OnProcessIO']),
        'launch.events': _stub('launch.events', Shutdown=classes['Shutdown']),
        'launch.substitutions': _stub('launch.substitutions', **{k: classes[k] for k in (
            'LaunchConfiguration', 'PythonExpression')}),
        'launch_ros': _stub('launch_ros'),
        'launch_ros.actions': _stub('launch_ros.actions', Node=classes['Node']),
        'ament_index_python': _stub('ament_index_python'),
        'ament_index_python.packages': _stub(
            'ament_index_python.packages',
            get_package_share_directory=lambda pkg: f'/opt/ws/install/{pkg}/share/{pkg}'),
    }
    for name, module in stubs.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('cdpr_fk_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, module.generate_launch_description(), classes


def _entities(description, cls):
    return [e for e in description.args[0] if isinstance(e, cls)]


class _ProcessIO:
    def __init__(self, text: bytes):
        self.text = text


def test_arguments_and_nodes(launch_description):
    _, ld, c = launch_description
    declared = _entities(ld, c['DeclareLaunchArgument'])
    args = {e.args[0]: e.kwargs['default_value'] for e in declared}
    assert args['namespace'] == '/cdpr' and args['bag'] == '' and args['report_dir'] == ''
    assert float(args['wait_for_subscribers']) >= 30.0
    assert args['expected_samples'] == '0'
    assert args['params_file'] == '/opt/ws/install/cdpr_fk/share/cdpr_fk/config/fk_node.yaml'
    nodes = {e.kwargs['executable'] for e in _entities(ld, c['Node'])}
    # replay_node is NOT started with the others: only from the ready-line handler
    assert nodes == {'fk_node', 'compare_node'}


def test_replay_starts_on_fk_nodes_ready_line_only(launch_description):
    module, ld, c = launch_description
    fk = [e for e in _entities(ld, c['Node']) if e.kwargs['executable'] == 'fk_node'][0]
    handlers = [h.args[0] for h in _entities(ld, c['RegisterEventHandler'])
                if isinstance(h.args[0], c['OnProcessIO'])]
    assert len(handlers) == 1
    io = handlers[0].kwargs
    assert io['target_action'] is fk
    on_stderr, on_stdout = io['on_stderr'], io['on_stdout']
    assert on_stderr is on_stdout, 'rclpy logs to stderr; stdout is watched too'
    # the compile warning and other lines do not start the replay
    assert on_stderr(_ProcessIO(b'[WARN] [cdpr.cdpr_fk]: compiling numba kernels (...)\n')) is None
    assert on_stderr(_ProcessIO(b'[INFO] [cdpr.cdpr_fk]: publish_tf: ...\n[INFO] [cdpr.cdpr_f'))\
        is None
    # the ready line, split over two chunks
    assert on_stderr(_ProcessIO(b'k]: cdpr_fk re')) is None
    started = on_stderr(_ProcessIO(b'ady: robot ...\n'))
    assert [a.kwargs['executable'] for a in started] == ['replay_node']
    replay = started[0]
    params = replay.kwargs['parameters'][-1]
    assert set(params) == {'bag', 'wait_for_subscribers'}
    assert replay.kwargs['condition'] is not None, 'no replay without a bag'
    # once only, even if the line shows up again
    assert on_stderr(_ProcessIO(b'cdpr_fk ready\n')) is None
    assert module.READY_TEXT == 'cdpr_fk ready'


def test_ready_text_is_what_fk_node_logs():
    text = (REPO_ROOT / 'cdpr_fk' / 'cdpr_fk' / 'nodes' / 'fk_node.py').read_text()
    assert 'f"cdpr_fk ready: ' in text


def test_launch_shuts_down_when_fk_node_exits_or_the_report_is_written(launch_description):
    _, ld, c = launch_description
    nodes = {e.kwargs['executable']: e for e in _entities(ld, c['Node'])}
    exits = [h.args[0] for h in _entities(ld, c['RegisterEventHandler'])
             if isinstance(h.args[0], c['OnProcessExit'])]
    assert [e.kwargs['target_action'] for e in exits] == [nodes['fk_node'], nodes['compare_node']]
    for handler in exits:
        (emit,) = handler.kwargs['on_exit']
        assert isinstance(emit.kwargs['event'], c['Shutdown'])
