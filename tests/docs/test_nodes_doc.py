"""docs/nodes.md keeps up with the code: every program's exit codes, the covariance keys, the
calibration record's keys."""
import re

import numpy as np

from harness import REPO_ROOT

TEXT = (REPO_ROOT / 'docs' / 'nodes.md').read_text()


def _section(title):
    start = TEXT.index(f'## {title}')
    end = TEXT.find('\n## ', start + 1)
    return TEXT[start:end if end > 0 else None]


def _first_column(section):
    return {m for row in re.findall(r'(?m)^\| (.+?) \|', section)
            for m in re.findall(r'`([^`]+)`', row)}


def test_every_console_script_has_its_exit_codes():
    setup = (REPO_ROOT / 'cdpr_fk' / 'setup.py').read_text()
    scripts = set(re.findall(r"'(\w+) = cdpr_fk\.", setup))
    assert {'fk_node', 'replay_node', 'compare_node'} <= scripts
    assert scripts <= _first_column(_section('Exit codes'))


def test_the_covariance_keys_are_those_compare_node_writes():
    from cdpr_fk.uncertainty import covariance_summary
    n = 20
    rng = np.random.default_rng(1)
    summary = covariance_summary(rng.normal(size=(n, 6)) * 1e-3, np.zeros((n, 6)),
                                 np.tile(np.eye(6) * 1e-6, (n, 1, 1)))
    keys = set(summary) | {'covariances_received', 'figure'}   # compare_node adds these two
    assert _first_column(_section('summary.json: the covariance section')) == keys
    for key in ('nees_6dof', 'nees_position', 'position_inside_sigma', 'std_mean'):
        for sub in summary[key]:
            assert f'`{sub}`' in TEXT, (key, sub)


def test_the_calibration_record_keys_are_those_load_robot_accepts():
    from cdpr_fk import robot
    documented = _first_column(_section("The robot file's `calibration:` record"))
    assert documented == set(robot._CALIBRATION_KEYS)
