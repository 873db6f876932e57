"""
Tests of the solver base module and of the import order of the solver modules.

The solver modules must import downward only: ``solver_base`` and ``ufknn``
never load ``cdpr_fk.solvers``, so either can be imported first in a fresh
interpreter. The shared pieces (status table, packed arrays, the invalid
output, the input checks, the initial tensions, the generic buffer) against
independent truth: names and indices, numpy views, the simulator.
"""
import subprocess
import sys

import numpy as np
import pytest

from cdpr_fk import solver_base as base
from cdpr_fk import status
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import simulate_path, spiral_path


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


# ------------------------------------------------------------- the shared pieces themselves

@pytest.fixture(scope='module')
def craft():
    model = KinetostaticModel(load_robot(packaged_robot_path('craft_like_4c')))
    return model, simulate_path(model, spiral_path(model, n=4), check_stability=False)


def test_status_codes_are_one_table():
    names = status.STATUS_NAMES
    assert len(set(names)) == len(names)
    for name in names:          # every name has its constant, equal to its index
        assert getattr(status, f'STATUS_{name.upper()}') == names.index(name)
        assert getattr(base, f'STATUS_{name.upper()}') == names.index(name)
    assert status.STATUS_OK == 0 and names[status.STATUS_UNSTABLE] == 'unstable'


def test_packed_arrays_segments_are_disjoint_views_read_back_by_the_kernels():
    shapes = [(3,), (2, 4), (5,), (1, 1)]
    packed = base.PackedArrays(shapes)
    for k, (shape, view) in enumerate(zip(shapes, packed.views)):
        assert view.shape == shape and np.shares_memory(view, packed.blob)
        view[...] = np.arange(view.size).reshape(shape) + 10 * k
        flat = base.segment(packed.blob, k)
        assert np.array_equal(flat, view.ravel()) and np.shares_memory(flat, view)
        if len(shape) == 2:
            assert np.array_equal(base.segment2d(packed.blob, k), view)
    for i in range(len(shapes)):
        for j in range(i + 1, len(shapes)):
            assert not np.shares_memory(packed.views[i], packed.views[j])


def test_invalid_output_and_lengths_array(craft):
    model, _ = craft
    m = model.num_cables
    out = np.zeros(base.output_size(m))
    assert base.write_invalid_output(out, m) == base.STATUS_INVALID_INPUT
    tail = base.output_tail(m)
    assert np.isnan(out[:tail]).all() and out[tail] == np.inf
    assert out[tail + base.OUT_STATUS] == base.STATUS_INVALID_INPUT
    frozen = np.full(m, 2.0)
    frozen.setflags(write=False)
    la = base.as_length_array(frozen)
    assert la.flags.writeable and la.flags.c_contiguous and la.dtype == np.float64
    assert base.invalid_input(model, la, None) == ''
    la[2] = -1.0
    assert model.robot.cable_names[2] in base.invalid_input(model, la, None)
    assert 'wrench' in base.invalid_input(model, np.full(m, 2.0), np.full(6, np.inf))


def test_initial_tensions_are_the_equilibrium_tensions_at_the_true_pose(craft):
    model, truth = craft
    for pose, t in zip(truth.poses, truth.tensions):
        np.testing.assert_allclose(base.initial_tensions(model, pose), t, rtol=1e-9)


def test_the_generic_solve_into_fills_the_buffer_as_the_fused_ones(craft):
    """lsq's solve_into (Python) writes the layout of output_size like the compiled entries."""
    model, truth = craft
    m, n = model.num_cables, model.num_unknowns
    from cdpr_fk.solvers import make_solver
    solver = make_solver('lsq', model)
    solver.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    code = solver.solve_into(truth.undeformed_lengths[1])
    out = solver.out
    assert code == base.STATUS_OK == out[base.output_tail(m) + base.OUT_STATUS]
    np.testing.assert_allclose(solver.out_pose, truth.poses[1], atol=1e-8)
    np.testing.assert_allclose(solver.out_tensions, truth.tensions[1], atol=1e-6)
    np.testing.assert_allclose(solver.out_elongated, truth.elongated_lengths[1], atol=1e-9)
    assert out[base.output_tail(m) + base.OUT_LOSS] == pytest.approx(out[n:2 * n] @ out[n:2 * n])
