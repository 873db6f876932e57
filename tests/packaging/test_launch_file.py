"""
The launch file, run against stand-ins for launch and launch_ros.

launch and launch_ros are not on PyPI, so ``ros2 launch`` cannot run here.
These stand-ins record what the launch file builds; the test evaluates its
OpaqueFunction with given launch arguments (as launch does at start) and then
drives the event handlers the way launch does: fk_node's ``active``
transition, its output as ProcessIO events whose ``text`` is bytes in
arbitrary chunks, and replay_node's exit.
"""
import importlib.util
import sys
import types

import pytest

from harness import REPO_ROOT

LAUNCH_FILE = REPO_ROOT / 'cdpr_fk' / 'launch' / 'cdpr_fk.launch.py'
SHARE = '/opt/ws/install/cdpr_fk/share/cdpr_fk'
NAMES = ('LaunchDescription', 'DeclareLaunchArgument', 'EmitEvent', 'LogInfo', 'OpaqueFunction',
         'RegisterEventHandler', 'TimerAction', 'OnProcessExit', 'OnProcessIO', 'Shutdown',
         'ShutdownProcess', 'Node', 'LifecycleNode', 'OnStateTransition')


class _Recorded:
    """Any launch entity: keeps its positional and keyword arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub(name, **attrs):
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    return module


@pytest.fixture
def launch(monkeypatch):
    c = {n: type(n, (_Recorded,), {}) for n in NAMES}
    c['LifecycleNode'] = type('LifecycleNode', (c['Node'],), {})

    def matches_action(target):
        matcher = lambda action: action is target  # noqa: E731
        matcher.target = target
        return matcher

    def pick(*names):
        return {n: c[n] for n in names}
    stubs = {
        'launch': _stub('launch', LaunchDescription=c['LaunchDescription']),
        'launch.actions': _stub('launch.actions', **pick(
            'DeclareLaunchArgument', 'EmitEvent', 'LogInfo', 'OpaqueFunction',
            'RegisterEventHandler', 'TimerAction')),
        'launch.event_handlers': _stub('launch.event_handlers',
                                       **pick('OnProcessExit', 'OnProcessIO')),
        'launch.events': _stub('launch.events', Shutdown=c['Shutdown'],
                               matches_action=matches_action),
        'launch.events.process': _stub('launch.events.process', **pick('ShutdownProcess')),
        'launch_ros': _stub('launch_ros'),
        'launch_ros.actions': _stub('launch_ros.actions', **pick('Node', 'LifecycleNode')),
        'launch_ros.event_handlers': _stub('launch_ros.event_handlers',
                                           **pick('OnStateTransition')),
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
    return module, module.generate_launch_description(), c


def _entities(entities, cls):
    return [e for e in entities if isinstance(e, cls)]


def _declared(ld, c):
    return {e.args[0]: e.kwargs['default_value']
            for e in _entities(ld.args[0], c['DeclareLaunchArgument'])}


def _evaluate(launch, **arguments):
    """The entities launch gets from the OpaqueFunction with these launch arguments."""
    _, ld, c = launch
    (opaque,) = _entities(ld.args[0], c['OpaqueFunction'])
    context = types.SimpleNamespace(launch_configurations={**_declared(ld, c), **arguments})
    return opaque.kwargs['function'](context, *opaque.kwargs.get('args', []))


def _nodes(entities, c):
    return {e.kwargs['executable']: e for e in _entities(entities, c['Node'])}


def _handlers(entities, c, cls):
    return [h.args[0] for h in _entities(entities, c['RegisterEventHandler'])
            if isinstance(h.args[0], c[cls])]


def _explicit(node):
    """The parameters a node gets from the launch arguments (the dict after the files)."""
    (given,) = [p for p in node.kwargs['parameters'] if isinstance(p, dict)]
    return given


class _ProcessIO:
    def __init__(self, text: bytes):
        self.text = text


@pytest.fixture
def robot_file(tmp_path):
    path = tmp_path / 'my_robot.yaml'
    path.write_text('robot: {}\n')
    return path


def test_arguments_and_defaults(launch):
    _, ld, c = launch
    args = _declared(ld, c)
    assert {'namespace', 'robot_description', 'params_file', 'bag', 'report_dir',
            'expected_samples', 'idle_timeout', 'use_sim_time', 'wait_for_subscribers'} \
        <= set(args)
    assert args['namespace'] == '/cdpr' and args['bag'] == '' and args['report_dir'] == ''
    assert args['robot_description'] == '' and args['expected_samples'] == '0'
    assert float(args['wait_for_subscribers']) >= 30.0 and float(args['idle_timeout']) == 0.0
    assert args['params_file'] == f'{SHARE}/config/fk_node.yaml'
    nodes = _nodes(_evaluate(launch), c)
    assert set(nodes) == {'fk_node'}   # no bag, no report: fk_node alone
    assert isinstance(nodes['fk_node'], c['LifecycleNode'])
    assert nodes['fk_node'].kwargs['name'] == 'cdpr_fk'
    assert nodes['fk_node'].kwargs['namespace'] == '/cdpr'


def test_robot_description_reaches_fk_node_and_compare_node(launch, robot_file):
    c = launch[2]
    nodes = _nodes(_evaluate(launch, robot_description=str(robot_file), bag='run.mcap',
                             report_dir='/tmp/r'), c)
    assert set(nodes) == {'fk_node', 'compare_node'}   # replay_node: only once fk is active
    for name in ('fk_node', 'compare_node'):
        assert _explicit(nodes[name])['robot_description'] == str(robot_file), name
    # not given: no override, so params_file's robot_description (or fk_node's default) holds
    nodes = _nodes(_evaluate(launch, bag='run.mcap', report_dir='/tmp/r'), c)
    assert all('robot_description' not in _explicit(n) for n in nodes.values())


def test_a_robot_file_that_does_not_exist_is_one_clear_error(launch, tmp_path):
    missing = tmp_path / 'nope.yaml'
    with pytest.raises(RuntimeError, match=f'robot_description:={missing}: no such file'):
        _evaluate(launch, robot_description=str(missing))
    with pytest.raises(RuntimeError, match="expected_samples:='many' is not a number"):
        _evaluate(launch, expected_samples='many')


def test_params_file_reaches_every_node_after_its_packaged_defaults(launch):
    c = launch[2]
    entities = _evaluate(launch, params_file='/lab/cdpr.yaml', bag='run.mcap',
                         report_dir='/tmp/r', expected_samples='1450', idle_timeout='5')
    nodes = _nodes(entities, c)
    (handler,) = [h for h in _handlers(entities, c, 'OnStateTransition')
                  if h.kwargs.get('goal_state') == 'active']
    nodes['replay_node'] = handler.kwargs['entities'][0].kwargs['function'](None)[1]
    assert nodes['fk_node'].kwargs['parameters'][0] == '/lab/cdpr.yaml'
    for name in ('compare_node', 'replay_node'):
        files = [p for p in nodes[name].kwargs['parameters'] if isinstance(p, str)]
        assert files == [f'{SHARE}/config/{name}.yaml', '/lab/cdpr.yaml'], name
    compare = _explicit(nodes['compare_node'])
    assert compare['report_dir'] == '/tmp/r' and compare['expected_samples'] == 1450
    assert compare['idle_timeout'] == 5.0 and compare['use_sim_time'] is True
    replay = _explicit(nodes['replay_node'])
    assert replay['bag'] == 'run.mcap' and replay['clock'] is True   # sim time needs /clock
    # fk_node's inputs, and the truth topics because compare_node subscribes them
    assert replay['wait_for_topics'] == ['/cdpr/joint_states', '/laser_tracker/pose',
                                         '/laser_tracker/twist', '/load_cells/tensions']
    replay = _explicit(_evaluate_replay(launch, bag='run.mcap'))
    assert replay['wait_for_topics'] == ['/cdpr/joint_states']


def _evaluate_replay(launch, **arguments):
    entities = _evaluate(launch, **arguments)
    (handler,) = [h for h in _handlers(entities, launch[2], 'OnStateTransition')
                  if h.kwargs.get('goal_state') == 'active']
    return handler.kwargs['entities'][0].kwargs['function'](None)[1]


def test_replay_starts_when_fk_node_is_active_or_on_its_ready_line_once(launch):
    module, _, c = launch
    entities = _evaluate(launch, bag='run.mcap')
    fk = _nodes(entities, c)['fk_node']
    (active,) = [h for h in _handlers(entities, c, 'OnStateTransition')
                 if h.kwargs.get('goal_state') == 'active']
    assert active.kwargs['target_lifecycle_node'] is fk
    (io,) = _handlers(entities, c, 'OnProcessIO')
    assert io.kwargs['target_action'] is fk
    on_stderr, on_stdout = io.kwargs['on_stderr'], io.kwargs['on_stdout']
    assert on_stderr == on_stdout, 'rclpy logs to stderr; stdout is watched too'
    # the compile warning and other lines do not start the replay
    assert on_stderr(_ProcessIO(b'[WARN] [cdpr.cdpr_fk]: compiling numba kernels (...)\n')) is None
    assert on_stderr(_ProcessIO(b'[INFO] [cdpr.cdpr_fk]: publish_tf: ...\n[INFO] [cdpr.cdpr_f'))\
        is None
    # the transition event starts it ...
    started = active.kwargs['entities'][0].kwargs['function'](None)
    assert [type(a).__name__ for a in started] == ['LogInfo', 'Node']
    assert started[1].kwargs['executable'] == 'replay_node'
    # ... once: the ready line after it starts nothing
    assert on_stderr(_ProcessIO(b'k]: cdpr_fk re')) is None
    assert on_stderr(_ProcessIO(b'ady: robot ...\n')) is None
    assert module.READY_TEXT == 'cdpr_fk ready'


def test_the_ready_line_is_the_fallback_split_over_chunks(launch):
    c = launch[2]
    entities = _evaluate(launch, bag='run.mcap')
    (io,) = _handlers(entities, c, 'OnProcessIO')
    (active,) = [h for h in _handlers(entities, c, 'OnStateTransition')
                 if h.kwargs.get('goal_state') == 'active']
    on_output = io.kwargs['on_stderr']
    assert on_output(_ProcessIO(b'[INFO] [cdpr.cdpr_fk]: cdpr_fk re')) is None
    started = on_output(_ProcessIO(b'ady: robot craft_like_4c ...\n'))
    assert started[1].kwargs['executable'] == 'replay_node'
    assert active.kwargs['entities'][0].kwargs['function'](None) is None   # missed event: once


def test_the_ready_text_is_what_fk_node_logs():
    nodes = REPO_ROOT / 'cdpr_fk' / 'cdpr_fk' / 'nodes'
    assert any('"cdpr_fk ready: ' in p.read_text() or "'cdpr_fk ready: " in p.read_text()
               for p in nodes.glob('*.py'))


@pytest.mark.parametrize('report', [True, False])
def test_a_bag_run_ends_by_itself_when_the_replay_finishes(launch, report):
    module, _, c = launch
    entities = _evaluate(launch, bag='run.mcap', **({'report_dir': '/tmp/r'} if report else {}))
    nodes = _nodes(entities, c)
    replay = _evaluate_replay(launch, bag='run.mcap',
                              **({'report_dir': '/tmp/r'} if report else {}))
    exits = {h.kwargs['target_action'].kwargs['executable']: h
             for h in _handlers(entities, c, 'OnProcessExit')}
    assert set(exits) == {'fk_node', 'replay_node'} | ({'compare_node'} if report else set())
    assert exits['replay_node'].kwargs['target_action'].kwargs == replay.kwargs
    # replay_node exits 0 after its last message: after the grace, compare_node gets SIGINT
    # (it writes its report) or, without a report, the launch shuts down
    log, timer = exits['replay_node'].kwargs['on_exit'](types.SimpleNamespace(returncode=0), None)
    assert isinstance(log, c['LogInfo']) and isinstance(timer, c['TimerAction'])
    assert timer.kwargs['period'] == module.END_GRACE_S > 0
    (then,) = timer.kwargs['actions']
    if report:
        event = then.kwargs['event']
        assert isinstance(event, c['ShutdownProcess'])
        assert event.kwargs['process_matcher'].target is nodes['compare_node']
        # the report is written on SIGINT before launch escalates to SIGTERM
        assert float(nodes['compare_node'].kwargs['sigterm_timeout']) >= 30.0
        _assert_shuts_down_once(lambda ctx: exits['compare_node'].kwargs['on_exit'](None, ctx), c)
    else:
        _assert_shuts_down_once(lambda ctx: _run_opaque(then, ctx), c)
    _assert_shuts_down_once(lambda ctx: exits['fk_node'].kwargs['on_exit'](None, ctx), c)


def _run_opaque(action, context):
    return action.kwargs['function'](context, *action.kwargs.get('args', []))


def _assert_shuts_down_once(handler, c):
    """The handler emits Shutdown, unless launch is shutting down already (launch_ros fails
    on a second one: 'Cannot shutdown a ROS adapter that is not running', exit code 1)."""
    (emit,) = handler(types.SimpleNamespace(is_shutdown=False))
    assert isinstance(emit.kwargs['event'], c['Shutdown'])
    assert handler(types.SimpleNamespace(is_shutdown=True)) is None


def test_a_failed_configure_ends_the_launch(launch):
    c = launch[2]
    entities = _evaluate(launch)
    fk = _nodes(entities, c)['fk_node']
    failed = [h for h in _handlers(entities, c, 'OnStateTransition')
              if h.kwargs.get('goal_state') == 'unconfigured']
    assert {h.kwargs['start_state'] for h in failed} == {'configuring', 'errorprocessing'}
    for h in failed:
        assert h.kwargs['target_lifecycle_node'] is fk
        _assert_shuts_down_once(lambda ctx: _run_opaque(h.kwargs['entities'][-1], ctx), c)
