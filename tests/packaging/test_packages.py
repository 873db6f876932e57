"""Package metadata, launch file and parameter files agree with the code."""
import ast
import xml.etree.ElementTree as ET

import yaml

from harness import REPO_ROOT

from cdpr_fk.nodes import fk_config

PKG = REPO_ROOT / 'cdpr_fk'


def _setup_kwargs(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', '') == 'setup':
            return {kw.arg: kw.value for kw in node.keywords}
    raise AssertionError('no setup() call')


def test_package_xml_format3_and_dependencies():
    for pkg in ('cdpr_fk', 'cdpr_msgs_py'):
        root = ET.parse(REPO_ROOT / pkg / 'package.xml').getroot()
        assert root.get('format') == '3'
        assert root.findtext('name') == pkg
        assert root.find('export/build_type').text == 'ament_python'
        assert (REPO_ROOT / pkg / 'resource' / pkg).is_file()
        cfg = (REPO_ROOT / pkg / 'setup.cfg').read_text()
        assert f'script_dir=$base/lib/{pkg}' in cfg and f'install_scripts=$base/lib/{pkg}' in cfg
    root = ET.parse(PKG / 'package.xml').getroot()
    deps = {e.text for e in root if e.tag.endswith('depend') and e.tag != 'test_depend'}
    assert {'rclpy', 'sensor_msgs', 'geometry_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
            'python3-numpy', 'python3-scipy', 'python3-yaml', 'python3-matplotlib', 'python3-numba',
            'launch', 'launch_ros', 'ament_index_python', 'rcl_interfaces', 'std_srvs',
            'visualization_msgs', 'tf2_msgs'} <= deps
    assert 'python3-pytest' in {e.text for e in root.findall('test_depend')}


def test_console_scripts():
    kw = _setup_kwargs(PKG / 'setup.py')
    scripts = ast.literal_eval(kw['entry_points'])['console_scripts']
    assert sorted(scripts) == sorted([
        'fk_node = cdpr_fk.nodes.fk_node:main',
        'replay_node = cdpr_fk.nodes.replay_node:main',
        'compare_node = cdpr_fk.nodes.compare_node:main',
        'cdpr_sim = cdpr_fk.nodes.sim_recording:main',
        'cdpr_calibrate = cdpr_fk.tools.calibrate:main',
        'cdpr_fk_warmup = cdpr_fk.warmup:main',
        'cdpr_fk_batch = cdpr_fk.tools.fk_batch:main',
    ])
    assert ast.literal_eval(kw['packages']) == ['cdpr_fk', 'cdpr_fk.nodes', 'cdpr_fk.tools']


def test_launch_file_declares_arguments_and_nodes():
    text = (PKG / 'launch' / 'cdpr_fk.launch.py').read_text()
    tree = ast.parse(text)
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
               for n in tree.body)
    for needle in ("'bag'", "'report_dir'", "executable='fk_node'", "executable='replay_node'",
                   "executable='compare_node'", "'/cdpr'"):
        assert needle in text, needle


def _params(name):
    data = yaml.safe_load((PKG / 'config' / name).read_text())
    flat = {}

    def walk(d, prefix=''):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, prefix + k + '.')
            else:
                flat[prefix + k] = v
    walk(data['/**']['ros__parameters'])
    return flat


def test_fk_node_yaml_matches_declared_parameters_and_defaults():
    flat = _params('fk_node.yaml')
    assert set(flat) == {spec.name for spec in fk_config.PARAMETER_SPECS}
    defaults = fk_config.FkConfig().as_values()
    for name, default in defaults.items():
        assert flat[name] == default, name
    assert flat['initial_pose'] == []
    # the file is what the node reads: through the params-file reader, the defaults
    values = fk_config.read_params_file(PKG / 'config' / 'fk_node.yaml')
    assert fk_config.FkConfig.from_values(values) == fk_config.FkConfig()
    text = (PKG / 'config' / 'fk_node.yaml').read_text()
    assert text.count('#') > 2 * len(flat), 'every parameter is documented'


def test_replay_and_compare_yaml_cover_interface_parameters():
    assert {'bag', 'rate', 'loop', 'topics', 'clock', 'wait_for_subscribers'} <= set(
        _params('replay_node.yaml'))
    assert {'stamp_tolerance', 'report_dir'} <= set(_params('compare_node.yaml'))


def test_compare_yaml_defaults_match_node():
    from cdpr_fk.nodes import compare_node
    flat = _params('compare_node.yaml')
    defaults = getattr(compare_node, 'DEFAULTS', None)
    if defaults is not None:
        assert flat == defaults
