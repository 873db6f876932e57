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
model evaluation). Run:
``.venv/bin/python bench/fk_call_cost.py [--repeats 5] [--waypoints 4000] [--breakdown]``.
"""
import os

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'NUMBA_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from cdpr_fk.kinetostatics import KinetostaticModel  # noqa: E402
from cdpr_fk.robot import load_robot, packaged_robot_path  # noqa: E402
from cdpr_fk.simulation import densify, simulate_path, spiral_path  # noqa: E402
from cdpr_fk.solvers import make_solver  # noqa: E402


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


if __name__ == '__main__':
    main()
