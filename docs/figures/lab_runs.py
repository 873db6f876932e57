"""
The committed runs of docs/lab_recordings.md: replay_node -> fk_node -> compare_node.

Four runs on ``recordings/craft_like_4c_lab_validation.mcap`` (SIMULATED lab
recording), each in a reserved ROS domain, as a user would run the nodes:

* ``true_all``: the true robot file, ``registration.estimate:=all``;
* ``true_none``: the true robot file, no registration (tracker taken as P, base frame);
* ``true_no_clock``: the true robot file, frames estimated, the clock not;
* ``nominal_all``: the nominal robot file, ``registration.estimate:=all``.

Writes ``docs/figures/lab_runs.json`` (each run's command and summary numbers)
and copies the figures used by the page (``lab_*.png``). Run from the
repository root: ``.venv/bin/python docs/figures/lab_runs.py`` (about 4 min;
reports under ``reports/lab_runs/``).
"""
import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

import domain_coordinator

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
BAG = ROOT / 'recordings' / 'craft_like_4c_lab_validation.mcap'
TRUE = ROOT / 'recordings' / 'craft_like_4c_lab_calibration_true_robot.yaml'
NOMINAL = ROOT / 'cdpr_fk' / 'cdpr_fk' / 'robots' / 'craft_like_4c.yaml'
RUNS = {
    'true_all': (TRUE, ['registration.estimate:=all']),
    'true_none': (TRUE, []),
    'true_no_clock': (TRUE, ['registration.estimate:=[base_from_tracker, target_offset]']),
    'nominal_all': (NOMINAL, ['registration.estimate:=all']),
}
FIGURES = {('true_all', 'registration_residuals.png'): 'lab_true_all_residuals.png',
           ('true_no_clock', 'registration_residuals.png'): 'lab_true_no_clock_residuals.png',
           ('true_none', 'position_error.png'): 'lab_true_none_position_error.png'}


def run(name, robot, extra, out):
    """Run the three nodes once; return the commands and compare_node's exit code."""
    out.mkdir(parents=True, exist_ok=True)
    rel = os.path.relpath
    fk = ['fk_node', '--ros-args', '-r', '__ns:=/cdpr', '-p', f'robot_description:={rel(robot)}']
    cmp_ = (['compare_node', '--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={rel(out)}',
             '-p', f'robot_description:={rel(robot)}', '-p', 'idle_timeout:=15.0']
            + sum((['-p', e] for e in extra), []))
    rep = ['replay_node', '--ros-args', '-p', f'bag:={rel(BAG)}', '-p',
           'wait_for_subscribers:=20.0']
    with domain_coordinator.domain_id() as domain:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                   FASTDDS_BUILTIN_TRANSPORTS='UDPv4', OPENBLAS_NUM_THREADS='1',
                   PYTHONUNBUFFERED='1')
        logs = {k: open(out / f'{k}.log', 'w') for k in ('fk', 'compare', 'replay')}
        procs = {k: subprocess.Popen([str(BIN / c[0])] + c[1:], env=env, stdout=logs[k],
                                     stderr=subprocess.STDOUT, cwd=ROOT)
                 for k, c in (('fk', fk), ('compare', cmp_))}
        replay = subprocess.run([str(BIN / rep[0])] + rep[1:], env=env, stdout=logs['replay'],
                                stderr=subprocess.STDOUT, cwd=ROOT, timeout=300)
        code = procs['compare'].wait(timeout=300)
        procs['fk'].send_signal(signal.SIGINT)
        procs['fk'].wait(timeout=30)
    return {'commands': [' '.join(c) for c in (fk, cmp_, rep)], 'compare_exit': code,
            'replay_exit': replay.returncode}


def main() -> int:
    results = {}
    for name, (robot, extra) in RUNS.items():
        out = ROOT / 'reports' / 'lab_runs' / name
        info = run(name, robot, extra, out)
        s = json.loads((out / 'summary.json').read_text())
        reg = s['registration']
        info.update({k: s[k] for k in ('samples', 'samples_matched', 'unmatched_fk',
                                       'unmatched_ground_truth', 'position_error_mm',
                                       'position_error_all_samples_mm', 'outliers', 'tracker',
                                       'tension_error_N')})
        info['registration'] = {k: reg.get(k) for k in (
            'estimated', 'base_from_tracker', 'target_offset', 'clock_offset_s',
            'clock_drift_ppm', 'fit_samples', 'fit_outliers', 'chi2_per_dof', 'residual_scale',
            'warnings')}
        results[name] = info
        print(f"{name}: position mean {s['position_error_mm']['mean']:.4f} mm, "
              f"max {s['position_error_mm']['max']:.4f} mm", flush=True)
    for (name, fig), target in FIGURES.items():
        shutil.copy(ROOT / 'reports' / 'lab_runs' / name / fig, Path(__file__).parent / target)
    (Path(__file__).parent / 'lab_runs.json').write_text(json.dumps(results, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
