"""
Tests of the solver base module and of the import order of the solver modules.

The solver modules must import downward only: ``solver_base`` and ``ufknn``
never load ``cdpr_fk.solvers``, so either can be imported first in a fresh
interpreter.
"""
import subprocess
import sys


def _run(code):
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_ufknn_imports_first_without_solvers():
    _run('import sys\n'
         'import cdpr_fk.ufknn\n'
         "assert 'cdpr_fk.solvers' not in sys.modules, 'ufknn imports solvers'\n"
         'import cdpr_fk.solvers\n')


def test_solver_base_imports_neither_solver_module():
    _run('import sys\n'
         'import cdpr_fk.solver_base\n'
         "bad = [m for m in ('cdpr_fk.solvers', 'cdpr_fk.ufknn') if m in sys.modules]\n"
         'assert not bad, bad\n')


def test_public_names_still_importable_from_solvers():
    _run('from cdpr_fk.solvers import (DEFAULT_ACCEPT_LOSS, MAX_STRAIN, FKResult, Solver, '
         'cold_start, initial_tensions, invalid_input, make_result, make_solver, warm_up)\n'
         'import cdpr_fk.solver_base as base\n'
         'assert FKResult is base.FKResult and Solver is base.Solver\n')
