#!/usr/bin/env python3
"""
Measure the per-call cost of one warm-started solve on the dense 1 kHz spiral.

The dense gravity path of ``bench/paper_spiral.py`` (craft_like_4c, 0.25 m/s,
1 kHz) is solved by each entry below, the entries interleaved over
``--repeats`` repeats in one process; the table gives the median time per
waypoint (us) of each repeat and the speed-up over ``scipy_lm`` in the same
repeat. Entries: ``<solver>`` is ``Solver.solve`` (an FKResult per call);
``<solver>.solve_into`` is the fused compiled entry the node uses (results
into the solver's preallocated buffers).

``--breakdown`` adds the default ufknn's call overhead (input rejected by
the compiled check) and its cost without an iteration (prediction and first
model evaluation), and the stability gate (also alone: ``--gate``). The
gate of every accepted result is timed in compiled loops over the path's
solutions (no Python per call): the gate itself (energy Hessian from the
residual Jacobian the solver has, 6x6 LDL^T, upright test: what newton and
ufknn sgd add per message), and the residual kernel with and without its
Jacobian: ufknn lm evaluates its trial points with their Jacobian so that
the gate has it, which adds the difference per trial (one trial per message
on the dense path).
Run: ``.venv/bin/python bench/fk_call_cost.py [--repeats 5] [--waypoints 4000]
[--breakdown] [--gate]``.
"""
import os

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'NUMBA_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import time  # noqa: E402

from numba import njit  # noqa: E402
import numpy as np  # noqa: E402

from cdpr_fk.kinetostatics import KinetostaticModel  # noqa: E402
from cdpr_fk.model_kernel import evaluate_kernel_work, MODEL_WORK_SIZE  # noqa: E402
from cdpr_fk.robot import load_robot, packaged_robot_path  # noqa: E402
from cdpr_fk.simulation import densify, simulate_path, spiral_path  # noqa: E402
from cdpr_fk.solvers import make_solver  # noqa: E402
from cdpr_fk.status import STABILITY_PIVOT_MIN  # noqa: E402
from cdpr_fk.stiffness import stability_code, stiffness_work_size  # noqa: E402


@njit
def _gate_loop(poses, tensions, lengths, wrench_n, use_com, params, jacobians, work, repeat):
    """Run the gate on every solution ``repeat`` times; return the number refused."""
    refused = 0
    for _ in range(repeat):
        for k in range(poses.shape[0]):
            refused += stability_code(jacobians[k], poses[k], params, STABILITY_PIVOT_MIN,
                                      work)[0] != 0
    return refused


@njit
def _evaluate_loop(poses, tensions, lengths, wrench_n, use_com, params, jacobians, work, repeat,
                   want_jacobian):
    """Evaluate the residuals (and the Jacobian) at every solution ``repeat`` times."""
    n = tensions.shape[1] + 6
    res = np.empty(n)
    mwork = np.empty(MODEL_WORK_SIZE)
    for _ in range(repeat):
        for k in range(poses.shape[0]):
            evaluate_kernel_work(poses[k], tensions[k], lengths[k], wrench_n, use_com, params,
                                 want_jacobian, res, jacobians[k], mwork)
    return 0


@njit
def _jacobian_loop(poses, tensions, lengths, wrench_n, use_com, params, jacobians, work, repeat):
    return _evaluate_loop(poses, tensions, lengths, wrench_n, use_com, params, jacobians, work,
                          repeat, True)


@njit
def _residual_loop(poses, tensions, lengths, wrench_n, use_com, params, jacobians, work, repeat):
    return _evaluate_loop(poses, tensions, lengths, wrench_n, use_com, params, jacobians, work,
                          repeat, False)


def _time_gate(model, truth, count, repeats, passes=100):
    """Seconds per solution of the gate and of the residual kernel, per repeat (compiled loops).

    ``count`` solutions (cache-resident), each loop run ``passes`` times per repeat.
    """
    poses = np.ascontiguousarray(truth.poses[1:count + 1])
    tensions = np.ascontiguousarray(truth.tensions[1:count + 1])
    lengths = np.ascontiguousarray(truth.undeformed_lengths[1:count + 1])
    n = model.num_unknowns
    jacobians = np.empty((count, n, n))
    wrench_n, use_com = model.wrench_input(None)
    work = np.empty(stiffness_work_size(model.num_cables))
    args = (poses, tensions, lengths, wrench_n, use_com, model.params, jacobians, work)
    _jacobian_loop(*args, 1)
    refused = _gate_loop(*args, 1)
    _residual_loop(*args, 1)
    loops = (('gate', _gate_loop), ('residuals + Jacobian', _jacobian_loop),
             ('residuals only', _residual_loop))
    out = {name: [] for name, _ in loops}
    for _ in range(repeats):                  # interleaved, as the entries above
        for name, loop in loops:
            t0 = time.perf_counter()
            loop(*args, passes)
            out[name].append((time.perf_counter() - t0) / (count * passes))
    return out, refused


def _time_path(model, truth, kind, fused, count, settings=None, bad_input=False):
    """Median seconds per waypoint of one solver over the first ``count`` waypoints."""
    solver = make_solver(kind, model, **(settings or {}))
    solver.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    lengths = truth.undeformed_lengths
    if bad_input:                  # rejected by the compiled check: call overhead only
        lengths = lengths.copy()
        lengths[:, 0] = -1.0
    times = np.empty(count)
    clock = time.perf_counter
    if fused:
        entry = solver.solve_into
        for k in range(1, count + 1):
            t0 = clock()
            entry(lengths[k], None)
            times[k - 1] = clock() - t0
    else:
        entry = solver.solve
        for k in range(1, count + 1):
            t0 = clock()
            entry(lengths[k], None)
            times[k - 1] = clock() - t0
    return float(np.median(times))


def main(argv=None):
    """Run the interleaved per-call timing and print one table."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--robot', default=str(packaged_robot_path('craft_like_4c')))
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--waypoints', type=int, default=4000,
                        help='waypoints of the dense path timed per entry and repeat')
    parser.add_argument('--breakdown', action='store_true',
                        help='also time the default ufknn without iterating and with bad input')
    parser.add_argument('--gate', action='store_true',
                        help='also time the stability gate per accepted result (compiled loops; '
                             'included in --breakdown)')
    args = parser.parse_args(argv)
    model = KinetostaticModel(load_robot(args.robot))
    path = densify(spiral_path(model, n=50), 1000.0, 0.25)
    truth = simulate_path(model, path, check_stability=False)
    count = min(args.waypoints, len(truth) - 1)
    entries = [('ufknn', 'ufknn', False), ('ufknn.solve_into', 'ufknn', True),
               ('newton', 'newton', False), ('newton.solve_into', 'newton', True),
               ('scipy_lm', 'lsq', False)]
    extra = {}
    if args.breakdown:
        # where the default ufknn's time goes: the call alone (input rejected in
        # compiled code), the prediction and first model evaluation (a loss
        # threshold of 1 stops before any iteration), and the whole solve
        entries += [('ufknn.solve_into bad', 'ufknn', True),
                    ('ufknn.solve_into 0 it', 'ufknn', True)]
        extra = {'ufknn.solve_into bad': ({}, True),
                 'ufknn.solve_into 0 it': ({'loss_threshold': 1.0}, False)}
    per_repeat = []
    for _ in range(args.repeats):
        per_repeat.append({name: _time_path(model, truth, kind, fused, count,
                                            *extra.get(name, (None, False)))
                           for name, kind, fused in entries})
    print(f'{count} waypoints of the dense gravity path, {args.repeats} interleaved repeats')
    print(f"{'entry':24s} {'median us':>10s} {'x scipy_lm':>11s}   per repeat (us)")
    for name, _, _ in entries:
        us = [r[name] * 1e6 for r in per_repeat]
        ratio = [r['scipy_lm'] / r[name] for r in per_repeat]
        print(f'{name:24s} {np.median(us):10.2f} {np.median(ratio):10.1f}x   '
              + ' '.join(f'{u:.2f}' for u in us))
    if args.gate or args.breakdown:
        solutions = min(count, 200)
        gate, refused = _time_gate(model, truth, solutions, args.repeats)
        print(f'stability gate per accepted result, compiled loops over {solutions} solutions x '
              f'100 passes ({refused} refused), {model.num_cables} cables; median, min, per repeat:')
        for name, times in gate.items():
            us = [t * 1e6 for t in times]
            print(f'  {name:22s} {np.median(us):8.3f} us {min(us):8.3f} us   '
                  + ' '.join(f'{u:.3f}' for u in us))
        # from the fastest repeat of each (the least disturbed on a shared machine)
        added = (min(gate['gate']) + min(gate['residuals + Jacobian'])
                 - min(gate['residuals only']))
        print(f'  {"ufknn lm adds":22s} {added * 1e6:8.3f} us (from the minima: the gate and the '
              'Jacobian of one trial evaluation; newton and sgd add the gate only)')


if __name__ == '__main__':
    main()
