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

Run: ``.venv/bin/python bench/fk_call_cost.py [--repeats 5] [--waypoints 4000]``.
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


def _time_path(model, truth, kind, fused, count):
    """Median seconds per waypoint of one solver over the first ``count`` waypoints."""
    solver = make_solver(kind, model)
    solver.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    lengths = truth.undeformed_lengths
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
    args = parser.parse_args(argv)
    model = KinetostaticModel(load_robot(args.robot))
    path = densify(spiral_path(model, n=50), 1000.0, 0.25)
    truth = simulate_path(model, path, check_stability=False)
    count = min(args.waypoints, len(truth) - 1)
    entries = [('ufknn', 'ufknn', False), ('ufknn.solve_into', 'ufknn', True),
               ('newton', 'newton', False), ('newton.solve_into', 'newton', True),
               ('scipy_lm', 'lsq', False)]
    entries = [e for e in entries if not e[2] or hasattr(make_solver(e[1], model), 'solve_into')]
    per_repeat = []
    for _ in range(args.repeats):
        per_repeat.append({name: _time_path(model, truth, kind, fused, count)
                           for name, kind, fused in entries})
    print(f'{count} waypoints of the dense gravity path, {args.repeats} interleaved repeats')
    print(f"{'entry':20s} {'median us':>10s} {'x scipy_lm':>11s}   per repeat (us)")
    for name, _, _ in entries:
        us = [r[name] * 1e6 for r in per_repeat]
        ratio = [r['scipy_lm'] / r[name] for r in per_repeat]
        print(f'{name:20s} {np.median(us):10.2f} {np.median(ratio):10.1f}x   '
              + ' '.join(f'{u:.2f}' for u in us))


if __name__ == '__main__':
    main()
