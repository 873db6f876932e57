"""tools/lint_fix.py: what it rewrites, that the code means the same after, that ament agrees."""
import ast
import importlib.util
import inspect
import shutil
import subprocess
import sys

import pytest

from harness import REPO_ROOT

TOOL = REPO_ROOT / 'tools' / 'lint_fix.py'
_spec = importlib.util.spec_from_file_location('lint_fix', TOOL)
lint_fix = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lint_fix)


def fix(source):
    return lint_fix.fix_source(inspect.cleandoc(source) + '\n')


def expect(text):
    return inspect.cleandoc(text) + '\n'


@pytest.mark.parametrize('before, after', [
    ('x = "abc"', "x = 'abc'"),
    ('x = r"a\\d" + b"z" + f"{y!r}"', "x = r'a\\d' + b'z' + f'{y!r}'"),
    ('x = "it\'s"', 'x = "it\'s"'),  # would need an escape
    ('x = "say \\"hi\\""', "x = 'say \\\"hi\\\"'"),  # \" means " in both quotes
    ('x = """a\nb"""', 'x = """a\nb"""'),  # triple-quoted: not Q000
    ("x = 'abc'", "x = 'abc'"),
])
def test_quotes(before, after):
    assert fix(before) == expect(after)
    if 'f"' not in before:
        assert ast.literal_eval(before[4:]) == ast.literal_eval(after[4:])


def test_docstring_summary_moves_to_second_line_and_gets_period_and_capital():
    before = '''
        def f():
            """compute the thing

            Args:
                x: the input"""
    '''
    after = '''
        def f():
            """
            Compute the thing.

            Args:
                x: the input

            """
    '''
    assert fix(before) == expect(after)


def test_summary_over_two_lines_is_joined_when_it_fits():
    before = '''
        class A:
            """Solve the system by Gaussian elimination
            with partial pivoting. Returns False if singular.
            More text.
            """
    '''
    after = '''
        class A:
            """
            Solve the system by Gaussian elimination with partial pivoting. Returns False if singular.

            More text.
            """
    '''
    assert fix(before) == expect(after)


def test_summary_too_long_to_join_is_left_without_a_wrong_period():
    long_line = 'Word ' * 18
    before = f'''
        def f():
            """{long_line.strip()}
            and more words ending here.
            """
    '''
    fixed = fix(before)
    assert f'    {long_line.strip()}\n    and more words' in fixed
    assert 'here.' in fixed and f'{long_line.strip()}.' not in fixed


def test_one_line_docstrings_and_the_d200_case():
    assert fix('"""summary"""') == expect('"""Summary."""')
    assert lint_fix.fix_source('def f():\n    """\n    Fits on one line.\n    """\n') == \
        'def f():\n    """Fits on one line."""\n'
    # a first word that is not plain lowercase (QoS, fk_node) keeps its case
    assert fix('"""QoS of the topic"""') == expect('"""QoS of the topic."""')
    assert fix('"""fk_node: the node"""') == expect('"""fk_node: the node."""')
    # a summary ending with a colon is a person's job
    assert fix('"""Return this:"""') == expect('"""Return this:"""')


def test_strings_that_are_not_docstrings_keep_their_triple_quotes():
    source = 'x = 1\n"""not a docstring\nat all"""\n'
    assert lint_fix.fix_source(source) == source


def test_import_order_google_style():
    before = '''
        """Module."""
        from __future__ import annotations

        import sys
        from collections import Counter

        import numpy as np  # numerics
        from cdpr_msgs_py import qos
        from . import sibling
        CONSTANT = 1
    '''
    after = '''
        """Module."""
        from __future__ import annotations

        from collections import Counter
        import sys

        from cdpr_msgs_py import qos
        import numpy as np  # numerics

        from . import sibling
        CONSTANT = 1
    '''
    assert lint_fix.fix_import_order(expect(before)) == expect(after)
    # a comment line inside the block: left alone
    commented = expect('import sys\n# why\nimport os\n')
    assert lint_fix.fix_import_order(commented) == commented


def test_import_names_from_the_linters_message():
    source = 'from x import solve_small, KinetostaticModel, evaluate_kernel\n'
    message = 'Imported names are in the wrong order. Should be evaluate_kernel, ' \
              'KinetostaticModel, solve_small'
    assert lint_fix.fix_import_names(source, [(1, message)]) == \
        'from x import evaluate_kernel, KinetostaticModel, solve_small\n'


def _package_sources():
    return sorted(p for pkg in ('cdpr_fk', 'cdpr_msgs_py')
                  for p in lint_fix.iter_python_files([REPO_ROOT / pkg]))


class _DocstringsNormalized(ast.NodeTransformer):
    """Replace each docstring by its words, without case or a final period."""

    def _normalize(self, node):
        self.generic_visit(node)
        if (node.body and isinstance(node.body[0], ast.Expr)
                and isinstance(node.body[0].value, ast.Constant)
                and isinstance(node.body[0].value.value, str)):
            words = ' '.join(node.body[0].value.value.split()).rstrip('.').lower()
            node.body[0].value.value = words
        return node

    visit_Module = visit_ClassDef = visit_FunctionDef = visit_AsyncFunctionDef = _normalize


def _meaning(source):
    """Return the module's AST dump, docstrings normalized, imports as a sorted multiset."""
    tree = _DocstringsNormalized().visit(ast.parse(source))
    imports = sorted(ast.dump(n) for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom)))
    others = [ast.dump(n) for n in tree.body if not isinstance(n, (ast.Import, ast.ImportFrom))]
    return imports, others


def test_the_packages_mean_the_same_after_the_fix_and_a_second_run_changes_nothing():
    files = _package_sources()
    assert len(files) > 15
    changed = 0
    for path in files:
        source = path.read_text()
        fixed = lint_fix.fix_import_order(lint_fix.fix_source(source))
        changed += fixed != source
        assert _meaning(fixed) == _meaning(source), path
        assert lint_fix.fix_source(fixed) == fixed, f'{path}: not idempotent'
        compile(fixed, str(path), 'exec')
        for line_no, line in enumerate(fixed.splitlines(), 1):
            assert line == line.rstrip(), f'{path}:{line_no}: trailing whitespace'


def _lint(*paths, cwd):
    results = {}
    for linter in ('flake8', 'pep257'):
        code = f'import sys; from ament_{linter}.main import main; sys.exit(main())'
        proc = subprocess.run([sys.executable, '-c', code, *map(str, paths)], cwd=cwd,
                              capture_output=True, text=True, timeout=120)
        results[linter] = (proc.returncode, proc.stdout + proc.stderr)
    return results


MECHANICAL_ONLY = '''\
"""module docstring over
two lines"""
import sys
from pathlib import Path

NAMES = ["a", "b"]


def f(x):
    """compute something

    Parameters
    ----------
    x : str
        the input"""
    return Path(sys.argv[0]) / x
'''


def test_ament_linters_flag_the_sample_and_accept_it_after_the_tool(tmp_path):
    sample = tmp_path / 'sample.py'
    sample.write_text(MECHANICAL_ONLY)
    before = _lint(sample, cwd=tmp_path)
    # the plugins are loaded: these would be missing if flake8-quotes,
    # flake8-import-order or ament's pep257 convention were not in effect
    for code in ('Q000', 'I100', 'D400'):
        assert code in before['flake8'][1], code
    for code in ('D213', 'D209', 'D413', 'D400'):
        assert code in before['pep257'][1], code
    proc = subprocess.run([sys.executable, str(TOOL), str(sample)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    after = _lint(sample, cwd=tmp_path)
    assert after['flake8'][0] == 0 and after['pep257'][0] == 0, after


def test_report_groups_the_remaining_findings_by_file(tmp_path):
    shutil.copy(TOOL, tmp_path / 'lint_fix.py')
    sample = tmp_path / 'pkg' / 'bad.py'
    sample.parent.mkdir()
    sample.write_text('"""Module."""\nl = 1\nx = "' + 'y' * 100 + '"\n')
    proc = subprocess.run([sys.executable, 'lint_fix.py', 'pkg'], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert 'pkg/bad.py: 2' in proc.stdout
    assert 'E741' in proc.stdout and 'E501' in proc.stdout
    assert '2 findings left' in proc.stdout
    assert "x = '" in sample.read_text()


def test_the_tool_itself_passes_ament_flake8_and_pep257():
    results = _lint(TOOL, cwd=REPO_ROOT)
    assert results['flake8'][0] == 0, results['flake8'][1]
    assert results['pep257'][0] == 0, results['pep257'][1]
