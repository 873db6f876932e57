"""
Benchmark: cdpr_calibrate's fit on N samples (no hold averaging), about 40 parameters.

Data: random feasible static poses of a perturbed CRAFT-like robot (the "true" robot of
recordings/craft_like_4c_calibration.mcap), tracker and load-cell noise as the simulator's.
Timed: :func:`cdpr_fk.calibration.calibrate` only (data generation excluded), best of
``--repeats``; plus the whole CLI on the shipped recording without hold averaging (bag reading,
pairing, fit, FK before/after on the calibration data, no validation). Targets: 600 samples
<= 20 s, 1e4 samples <= 120 s on the 2-core machine.

Usage: .venv/bin/python bench/calibration.py [--sizes 600 10000] [--repeats 1]
Writes bench/results/calibration.json and .md.
"""
import argparse
import json
import os
from pathlib import Path
import platform
import subprocess
import sys
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')   # as cdpr_calibrate does
os.environ.setdefault('OMP_NUM_THREADS', '1')

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _poses(model, count, seed):
    from cdpr_fk import simulation as sim
    rng = np.random.default_rng(seed)
    centre = model.exit_points[:, :2].mean(axis=0)
    keep_p, keep_t, keep_l = [], [], []
    while len(keep_p) < count:
        wp = np.zeros(6)
        wp[:2] = centre + rng.uniform([-0.4, -0.3], [0.4, 0.3])
        wp[2], wp[5] = rng.uniform(0.75, 1.45), rng.uniform(-0.04, 0.04)
        try:
            path = sim.simulate_path(model, wp[None], check_stability=False)
        except sim.InfeasiblePose:
            continue
        if path.in_limits.all():
            keep_p.append(path.poses[0])
            keep_t.append(path.tensions[0])
            keep_l.append(path.undeformed_lengths[0])
    return np.array(keep_p), np.array(keep_t), np.array(keep_l)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--sizes', type=int, nargs='+', default=[600, 10000])
    ap.add_argument('--repeats', type=int, default=1)
    args = ap.parse_args()
    from cdpr_fk.calibration import calibrate, Measurements, NoiseModel
    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.robot import load_robot, packaged_robot_path
    nominal = load_robot(packaged_robot_path('craft_like_4c'))
    true = load_robot(REPO / 'recordings' / 'craft_like_4c_calibration_true_robot.yaml')
    model = KinetostaticModel(true)
    rows = []
    # compile the kernels outside the timing
    p, t, la = _poses(model, 20, seed=0)
    warm = Measurements(true.positions_from_undeformed_lengths(la), p, t)
    calibrate(nominal, warm)
    for size in args.sizes:
        rng = np.random.default_rng(size)
        p, t, la = _poses(model, size, seed=size)
        q = true.positions_from_undeformed_lengths(la)
        quantum = NoiseModel().encoder_std * np.sqrt(12)
        q = np.round((la - true.length_offset) / quantum) * quantum / true.length_per_unit
        tp = p.copy()
        tp[:, :3] += rng.normal(0, 10e-6, (size, 3))
        tp[:, 3:] += rng.normal(0, np.radians(0.005), (size, 3))
        meas = Measurements(q, tp, t + rng.normal(0, 1.0, t.shape))
        times = []
        for _ in range(args.repeats):
            started = time.perf_counter()
            result = calibrate(nominal, meas)
            times.append(time.perf_counter() - started)
        err = np.abs(result.robot.exit_points - true.exit_points).max()
        rows.append({'samples': size, 'parameters': len(result.names),
                     'iterations': result.iterations, 'fit_time_s': min(times),
                     'all_times_s': times, 'max_exit_point_error_mm': 1e3 * err})
        print(rows[-1], flush=True)
    out = REPO / 'reports' / 'bench_calibration'
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    done = subprocess.run([str(REPO / '.venv' / 'bin' / 'cdpr_calibrate'), '--robot',
                           str(packaged_robot_path('craft_like_4c')), '--bag',
                           str(REPO / 'recordings' / 'craft_like_4c_calibration.mcap'),
                           '--out', str(out / 'calibrated.yaml'), '--no-hold-averaging',
                           '--quiet'], capture_output=True, text=True)
    cli_time = time.perf_counter() - started
    if done.returncode != 0:
        print(done.stderr, file=sys.stderr)
    cli = {'command': 'cdpr_calibrate --robot craft_like_4c.yaml --bag '
                      'recordings/craft_like_4c_calibration.mcap --no-hold-averaging',
           'samples': 3950, 'wall_time_s': cli_time, 'exit_code': done.returncode,
           'stdout': done.stdout.strip()}
    print(cli)
    result = {'command': 'python bench/calibration.py ' + ' '.join(sys.argv[1:]),
              'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                          'load_average_1_5_15_min_at_end': os.getloadavg(),
                          'processor': platform.processor() or platform.machine()},
              'note': 'fit time of calibrate() only (kernels compiled before); best of '
                      f'{args.repeats}; other helpers share the 2 cores during the run',
              'fits': rows, 'cli_on_shipped_recording': cli}
    results = REPO / 'bench' / 'results'
    (results / 'calibration.json').write_text(json.dumps(result, indent=2))
    lines = ['# Calibration benchmark', '', f'Command: `{result["command"]}`', '',
             result['note'] + f' (load average at the end: {os.getloadavg()[0]:.1f}).', '', '| samples | parameters | iterations | fit time (s) | '
             'max exit-point error (mm) |', '|---|---|---|---|---|']
    for r in rows:
        lines.append(f'| {r["samples"]} | {r["parameters"]} | {r["iterations"]} | '
                     f'{r["fit_time_s"]:.2f} | {r["max_exit_point_error_mm"]:.3f} |')
    lines += ['', f'Whole CLI on the shipped recording, 3950 samples without hold averaging: '
              f'{cli_time:.1f} s wall (exit {done.returncode}).', '']
    (results / 'calibration.md').write_text('\n'.join(lines))


if __name__ == '__main__':
    main()
