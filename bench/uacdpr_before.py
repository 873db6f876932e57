#!/usr/bin/env python3
"""
The "before" of issue 16: fk_node's static FK on the UNIBO-like robot's recordings.

Runs fk_node's message handling in-process (``FkProcessor`` with fk_node's
default parameters: ufknn warm start, cold start at the first message and
after 5 failures) over each recording's ``/cdpr/joint_states`` (and
``/cdpr/gravity_wrench`` if recorded), with the NOMINAL robot file, and
reports per recording:

* plausible: a published pose that is a stable equilibrium (smallest eigenvalue
  of the energy Hessian at the published pose and the measured lengths > 0),
  upright (the platform's z axis points up, R_zz > 0) and taut (published at
  all: fk_node publishes only taut solutions);
* no pose: messages without a published pose, by fk_node's status (``slack``,
  ``no_equilibrium`` = the cold start found no taut equilibrium, ...); and,
  independent of the warm start, the messages for which a cold start with the
  nominal geometry finds no taut equilibrium at all (``--no-cold-scan`` skips);
* accepted but unstable, upside down (R_zz < 0), or with roll or pitch beyond
  90 deg as the solver returned them (the issue's count, which also holds
  non-canonical angles of an upright platform);
* tension error: published tensions against the load cells (read with the
  nominal gain 1 and offset 0, as a user without a load-cell calibration does);
* the mass the load cells imply: sum of readings times the cable's u_z / g at
  the published pose (nominal geometry), over plausible samples;
* errors against ``/laser_tracker/pose`` (simulation truth: these robots have
  no tracker; it is in the recordings only to score).

Usage (from the repository root)::

    .venv/bin/python bench/uacdpr_before.py                       # writes bench/results/
    .venv/bin/python bench/uacdpr_before.py --robot R.yaml --bags A.mcap B.mcap --out DIR
"""
from __future__ import annotations

import argparse
from collections import Counter
import json
import math
from pathlib import Path
import shlex
import sys
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ROBOT = REPO / 'cdpr_fk' / 'cdpr_fk' / 'robots' / 'uacdpr_like_4c.yaml'
DEFAULT_BAGS = (REPO / 'recordings' / 'uacdpr_like_4c_calibration.mcap',
                REPO / 'recordings' / 'uacdpr_like_4c_validation.mcap')


def _stats(values) -> dict:
    v = np.abs(np.asarray(values, dtype=float))
    if v.size == 0:
        return {'mean': None, 'max': None}
    return {'mean': float(v.mean()), 'max': float(v.max())}


def _tilt_deg(rpy) -> float:
    """Angle between the platform's z axis and the base's, deg (0: level)."""
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(rpy[0]) * math.cos(rpy[1])))))


def true_tension_model(bag_path: Path):
    """KinetostaticModel of the true robot the sidecar names, or None."""
    import yaml
    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.robot import load_robot
    side = yaml.safe_load(bag_path.with_suffix('.yaml').read_text())
    name = side.get('true_robot_file')
    return None if not name else KinetostaticModel(load_robot(bag_path.parent / Path(name).name))


def true_tensions(model, pose) -> np.ndarray:
    """Tensions (m,) of the true robot at its true pose: W t = w_e by least squares, N."""
    w = model.normalized_wrench(model.gravity_wrench(pose))
    return np.linalg.lstsq(model.wrench_matrix(pose), w, rcond=None)[0]


def run_recording(robot, bag_path: Path, cold_scan: bool = True) -> dict:
    """Replay one recording through fk_node's processor; return the figures (a dict)."""
    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.nodes.fk_processor import FkProcessor
    from cdpr_fk.solvers import cold_start
    from cdpr_msgs_py import bags, topics
    from cdpr_msgs_py import conversions as conv

    processor = FkProcessor(robot)
    model = KinetostaticModel(robot)
    true_model = true_tension_model(bag_path)
    truth, cells = {}, {}
    encoders = []
    with bags.open_bag(bag_path) as bag:
        for item in bag.messages():
            msg = bags.deserialize(item)
            if item.topic == topics.LASER_TRACKER_POSE:
                truth[conv.stamp_to_ns(msg.header.stamp)] = conv.pose_stamped_to_array(msg)
            elif item.topic == topics.LOAD_CELLS_TENSIONS:
                by_name = conv.joint_state_efforts_by_name(msg)
                cells[conv.stamp_to_ns(msg.header.stamp)] = np.array(
                    [by_name[c] for c in robot.cable_names])
            elif item.topic in (topics.RECORDED_JOINT_STATES, topics.RECORDED_GRAVITY_WRENCH):
                encoders.append((item.topic, msg))
    counts = Counter()
    tension_err, true_err, implied, pos_err, tilt_err, yaw_err = [], [], [], [], [], []
    branch_runs, on_bad_branch = 0, False
    started = time.perf_counter()
    for topic, msg in encoders:
        if topic == topics.RECORDED_GRAVITY_WRENCH:
            processor.handle_wrench(msg)
            continue
        counts['messages'] += 1
        failed_before = Counter(processor.failed)
        out = processor.handle_joint_state(msg)
        lengths = robot.undeformed_lengths_from_positions(np.asarray(msg.position))
        if cold_scan and not cold_start(model, lengths).acceptable:
            counts['cold_start_no_taut_equilibrium'] += 1
        if out is None:
            counts['no_pose'] += 1
            for status, n in (processor.failed - failed_before).items():
                counts[f'no_pose_{status}'] += n
            continue
        result = processor.last_accepted[0]
        pose = np.asarray(result.pose, dtype=float)
        stable = model.stability_eigenvalue(pose, lengths) > 0.0
        upright = math.cos(pose[3]) * math.cos(pose[4]) > 0.0
        beyond_90 = abs(pose[3]) > math.pi / 2 or abs(pose[4]) > math.pi / 2
        counts['accepted'] += 1
        counts['accepted_unstable'] += not stable
        counts['accepted_upside_down'] += not upright
        counts['accepted_roll_or_pitch_beyond_90deg'] += beyond_90
        bad = not (stable and upright)
        branch_runs += bad and not on_bad_branch
        on_bad_branch = bad
        if bad:
            continue
        counts['plausible'] += 1
        ns = conv.stamp_to_ns(msg.header.stamp)
        if ns in cells:
            tension_err.extend(np.asarray(result.tensions) - cells[ns])
            up = model.cable_geometry(pose)[2][:, 2]
            implied.append(-float(cells[ns] @ up) / robot.gravity)
        if ns in truth:
            ref = truth[ns]
            if true_model is not None:
                true_err.extend(np.asarray(result.tensions) - true_tensions(true_model, ref))
            pos_err.append(1e3 * np.linalg.norm(pose[:3] - ref[:3]))
            tilt_err.append(_tilt_deg(pose[3:]) - _tilt_deg(ref[3:]))
            yaw_err.append(math.degrees(math.remainder(pose[5] - ref[5], 2 * math.pi)))
    n = counts['messages']
    frac = {k: counts[k] / n for k in ('plausible', 'no_pose', 'cold_start_no_taut_equilibrium',
                                       'accepted_unstable', 'accepted_upside_down',
                                       'accepted_roll_or_pitch_beyond_90deg')}
    return {
        'recording': str(bag_path.relative_to(REPO) if bag_path.is_relative_to(REPO)
                         else bag_path),
        'counts': dict(counts), 'fractions_of_messages': frac,
        'unstable_or_upside_down_runs': branch_runs,
        'tension_error_vs_load_cells_N': _stats(tension_err),
        'tension_error_vs_load_cells_mean_signed_N': (
            float(np.mean(tension_err)) if tension_err else None),
        'tension_error_vs_true_tensions_N': _stats(true_err),
        'load_cells_imply_mass_kg': ({'median': float(np.median(implied)),
                                      'min': float(np.min(implied)),
                                      'max': float(np.max(implied))} if implied else None),
        'nominal_mass_kg': float(robot.mass),
        'plausible_vs_truth': {'position_error_mm': _stats(pos_err),
                               'tilt_error_deg': _stats(tilt_err),
                               'yaw_error_deg': _stats(yaw_err)},
        'wall_time_s': time.perf_counter() - started,
    }


def _fmt(value, digits: int = 1) -> str:
    return '-' if value is None else f'{value:.{digits}f}'


def markdown(results: list[dict], command: str) -> str:
    """The results as a Markdown page."""
    lines = ['# Issue 16 "before": fk_node static FK on the UNIBO-like robot', '',
             'Simulated recordings (`recordings/uacdpr_like_4c_*`, model error from a perturbed '
             '"true" robot), nominal robot file, fk_node\'s processing in-process with its '
             'default parameters. Command (repository root):', '', '```sh', command, '```', '',
             '| | ' + ' | '.join(Path(r['recording']).stem for r in results) + ' |',
             '|---|' + '---|' * len(results)]

    def row(label, fn):
        lines.append(f'| {label} | ' + ' | '.join(fn(r) for r in results) + ' |')

    def pct(key):
        return lambda r: (f"{100 * r['fractions_of_messages'][key]:.1f} % "
                          f"({r['counts'].get(key, 0)})")
    row('encoder messages', lambda r: str(r['counts']['messages']))
    row('plausible pose (stable, upright, taut)', pct('plausible'))
    row('no pose published', pct('no_pose'))
    row('failed solves by status (a message may count twice: warm, then re-seed)',
        lambda r: ', '.join(f'{k[8:]} {v}' for k, v in sorted(r['counts'].items())
                            if k.startswith('no_pose_')) or '-')
    row('cold start finds no taut equilibrium', pct('cold_start_no_taut_equilibrium'))
    row('accepted', lambda r: str(r['counts'].get('accepted', 0)))
    row('accepted but unstable', pct('accepted_unstable'))
    row('accepted upside down (R_zz < 0)', pct('accepted_upside_down'))
    row('accepted with roll or pitch beyond 90 deg', pct('accepted_roll_or_pitch_beyond_90deg'))
    row('runs of unstable/upside-down results', lambda r: str(r['unstable_or_upside_down_runs']))
    row('tension error vs load cells, mean / max (N)',
        lambda r: f"{_fmt(r['tension_error_vs_load_cells_N']['mean'])} / "
                  f"{_fmt(r['tension_error_vs_load_cells_N']['max'])}")
    row('tension error vs the true tensions, mean / max (N)',
        lambda r: f"{_fmt(r['tension_error_vs_true_tensions_N']['mean'])} / "
                  f"{_fmt(r['tension_error_vs_true_tensions_N']['max'])}")
    row('mass the load cells imply, median (min..max) kg',
        lambda r: '-' if r['load_cells_imply_mass_kg'] is None else
        f"{r['load_cells_imply_mass_kg']['median']:.2f} "
        f"({r['load_cells_imply_mass_kg']['min']:.2f}..{r['load_cells_imply_mass_kg']['max']:.2f})"
        f" for {r['nominal_mass_kg']:.1f}")
    row('plausible poses vs truth: position mean / max (mm)',
        lambda r: f"{_fmt(r['plausible_vs_truth']['position_error_mm']['mean'])} / "
                  f"{_fmt(r['plausible_vs_truth']['position_error_mm']['max'])}")
    row('plausible poses vs truth: tilt / yaw max (deg)',
        lambda r: f"{_fmt(r['plausible_vs_truth']['tilt_error_deg']['max'], 2)} / "
                  f"{_fmt(r['plausible_vs_truth']['yaw_error_deg']['max'], 2)}")
    lines += ['', 'Tension error: published tensions minus the load-cell readings taken at face '
              'value (nominal gain 1, offset 0), over plausible samples; against the true '
              'tensions: those of the true robot file beside the recording at the true pose '
              '(statics solved by least squares), simulation truth a real robot does not have. The '
              'recordings\' sidecars give the true robot\'s errors.', '']
    return '\n'.join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--robot', default=str(DEFAULT_ROBOT), help='nominal robot file')
    ap.add_argument('--bags', nargs='+', default=[str(b) for b in DEFAULT_BAGS])
    ap.add_argument('--out', default=str(REPO / 'bench' / 'results'),
                    help='directory for uacdpr_before.json and .md')
    ap.add_argument('--no-cold-scan', dest='cold_scan', action='store_false',
                    help='skip the per-message cold start scan')
    args = ap.parse_args(argv)
    from cdpr_fk.robot import load_robot
    robot = load_robot(args.robot)
    results = [run_recording(robot, Path(b).resolve(), args.cold_scan) for b in args.bags]
    command = '.venv/bin/python bench/uacdpr_before.py' + ''.join(
        f' {shlex.quote(a)}' for a in (sys.argv[1:] if argv is None else argv))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'uacdpr_before.json').write_text(
        json.dumps({'command': command, 'robot': args.robot, 'results': results}, indent=2,
                   default=lambda o: o.item()) + '\n')
    page = markdown(results, command)
    (out / 'uacdpr_before.md').write_text(page + '\n')
    print(page)
    return 0


if __name__ == '__main__':
    sys.exit(main())
