"""
cdpr_calibrate: identify a robot's parameters from a laser-tracker recording.

``cdpr_calibrate --robot NOMINAL.yaml --bag RECORDING --out CALIBRATED.yaml
[--report-dir DIR] [--validation-bag BAG] [--parameters ...]``

Reads the encoder JointStates, the tracker poses and, if present, the load
cells and the wrench from the recording, pairs them by ``header.stamp``,
averages static holds, fits with :func:`cdpr_fk.calibration.calibrate` and
writes the calibrated robot file (atomically) with a ``calibration:`` record.
A recording it cannot use: one error line, exit 2, no output file. Options
and defaults: ``docs/calibration.md``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import sys
import time

# The fit multiplies many small matrices: BLAS threads only add overhead (and are 20-100x
# slower when the cores are shared). Set before numpy loads; an explicit setting wins.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

import numpy as np  # noqa: E402

EXIT_BAD_INPUT = 2


def read_bag(path: str, topics: list) -> dict:
    """
    Every message of ``topics`` in the recording ``path``, decoded: {topic: [msg, ...]}.

    The one place that opens recordings: every bag form ``replay_node`` reads
    (:mod:`cdpr_msgs_py.bags`); messages in log-time order per topic.
    """
    from cdpr_msgs_py import bags
    out = {t: [] for t in topics}
    with bags.open_bag(path) as bag:
        present = [t for t in topics if t in bag.topics]
        classes = {t: bags.message_class(bag.topics[t].type_name) for t in present}
        for record in bag.messages(present):
            out[record.topic].append(bags.deserialize(record, classes[record.topic]))
    return out


def _nearest(stamps: np.ndarray, keys: np.ndarray, tolerance: float) -> np.ndarray:
    """Index into sorted ``keys`` of the nearest stamp within ``tolerance`` (s), else -1."""
    if len(keys) == 0:
        return np.full(len(stamps), -1)
    j = np.clip(np.searchsorted(keys, stamps), 1, len(keys) - 1) if len(keys) > 1 else \
        np.zeros(len(stamps), dtype=int)
    if len(keys) > 1:
        left = keys[j - 1]
        use_left = np.abs(stamps - left) <= np.abs(keys[j] - stamps)
        j = np.where(use_left, j - 1, j)
    return np.where(np.abs(keys[j] - stamps) <= tolerance, j, -1)


def measurements_from_bag(path: str, robot, args, calibration_data: bool = True):
    """
    Paired :class:`cdpr_fk.calibration.Measurements` from a recording (raw, not averaged).

    ``--position-only`` and ``--no-load-cells`` apply to the calibration data only.
    """
    from cdpr_fk.calibration import CalibrationError, Measurements
    from cdpr_msgs_py import conversions as conv
    topics = [args.joint_states_topic, args.tracker_topic, args.load_cells_topic,
              args.wrench_topic]
    try:
        msgs = read_bag(path, topics)
    except Exception as exc:  # the reader's own errors name the file
        raise CalibrationError(f'{path}: cannot read recording ({exc})') from None
    js = msgs[args.joint_states_topic]
    if not js:
        raise CalibrationError(f'{path}: no encoder messages on {args.joint_states_topic}')
    if not msgs[args.tracker_topic]:
        raise CalibrationError(f'{path}: no laser-tracker poses on {args.tracker_topic} '
                               '(calibration needs the tracker)')
    matcher = conv.JointNameMatcher(robot.joint_names, robot.cable_names)
    stamps, positions = [], []
    for msg in js:
        values, rejection = matcher.match(msg, 'position')
        if values is not None:
            stamps.append(conv.stamp_to_sec(msg.header.stamp))
            positions.append(values)
    if not positions:
        raise CalibrationError(f'{path}: no usable encoder message on {args.joint_states_topic} '
                               f'({rejection})')
    stamps = np.array(stamps)
    positions = np.array(positions)

    def series(msgs_, convert):
        keys, values = [], []
        for msg in msgs_:
            v = convert(msg)
            if v is not None:
                keys.append(conv.stamp_to_sec(msg.header.stamp))
                values.append(v)
        order = np.argsort(keys)
        return np.array(keys)[order], np.array(values)[order] if values else np.empty((0,))

    tk, tv = series(msgs[args.tracker_topic], conv.pose_stamped_to_array)
    idx = _nearest(stamps, tk, args.stamp_tolerance)
    if np.all(idx < 0):
        raise CalibrationError(f'{path}: no laser-tracker pose within {args.stamp_tolerance} s '
                               f'of an encoder stamp')
    poses = np.full((len(stamps), 6), np.nan)
    poses[idx >= 0] = tv[idx[idx >= 0]]
    if args.position_only and calibration_data:
        poses[:, 3:] = np.nan
    tensions = None
    if msgs[args.load_cells_topic] and not (args.no_load_cells and calibration_data):
        cell_matcher = conv.JointNameMatcher(robot.cable_names)
        ck, cv = series(msgs[args.load_cells_topic],
                        lambda m: cell_matcher.match(m, 'effort')[0])
        cidx = _nearest(stamps, ck, args.stamp_tolerance)
        if len(ck):
            tensions = np.full((len(stamps), robot.num_cables), np.nan)
            tensions[cidx >= 0] = cv[cidx[cidx >= 0]]
    wrenches = None
    if msgs[args.wrench_topic]:
        wk, wv = series(msgs[args.wrench_topic], lambda m: conv.wrench_stamped_to_array(m)[0])
        # the latest wrench at or before each encoder stamp (as fk_node uses it)
        widx = np.searchsorted(wk, stamps + 1e-9, side='right') - 1
        wrenches = wv[np.clip(widx, 0, None)]
        wrenches[widx < 0] = wv[0]
    keep = np.isfinite(poses[:, :3]).all(axis=1)
    if tensions is not None:
        keep &= np.isfinite(tensions).all(axis=1)
    meas = Measurements(positions, poses, tensions, wrenches, stamps=stamps)
    return meas.subset(np.flatnonzero(keep))


def parse_args(argv=None):
    """Command-line options (defaults in docs/calibration.md)."""
    from cdpr_fk.calibration import NoiseModel
    from cdpr_fk.parameters import ALL_KINDS, DEFAULT_PRIOR_STD
    noise = NoiseModel()
    ap = argparse.ArgumentParser(
        prog='cdpr_calibrate',
        description='Identify a CDPR robot file from encoder + laser-tracker (+ load-cell) data.')
    ap.add_argument('--robot', required=True, help='nominal robot YAML file')
    ap.add_argument('--bag', required=True, help='calibration recording (.mcap)')
    ap.add_argument('--out', required=True, help='calibrated robot YAML to write')
    ap.add_argument('--report-dir', default=None, help='write calibration.json and figures here')
    ap.add_argument('--validation-bag', default=None,
                    help='held-out recording: FK errors before/after in the report')
    ap.add_argument('--parameters', nargs='+', default=None, metavar='KIND_OR_NAME',
                    help='parameter kinds (' + ', '.join(ALL_KINDS) + ') or full names to '
                    'identify (default: all kinds but mass; mass too with load cells)')
    ap.add_argument('--prior', action='append', default=[], metavar='KIND=STD',
                    help='prior std of a kind (defaults: ' + ', '.join(
                        f'{k}={v}' for k, v in DEFAULT_PRIOR_STD.items())
                    + '; length_per_unit and mass relative)')
    ap.add_argument('--encoder-std', type=float, default=noise.encoder_std,
                    help=f'undeformed-length std, m (default {noise.encoder_std:.3g})')
    ap.add_argument('--tracker-std', type=float, default=noise.tracker_std,
                    help=f'tracker position std, m (default {noise.tracker_std})')
    ap.add_argument('--tracker-std-per-m', type=float, default=noise.tracker_std_per_m,
                    help='tracker std growth per m of distance '
                    f'(default {noise.tracker_std_per_m})')
    ap.add_argument('--tracker-position', type=float, nargs=3, default=noise.tracker_position,
                    metavar=('X', 'Y', 'Z'), help='tracker location, m, base frame '
                    f'(default {" ".join(map(str, noise.tracker_position))})')
    ap.add_argument('--tracker-angle-std', type=float, default=math.degrees(
        noise.tracker_angle_std), help='tracker orientation std, deg (default 0.01)')
    ap.add_argument('--load-cell-std', type=float, default=noise.load_cell_std,
                    help=f'load-cell std, N (default {noise.load_cell_std})')
    ap.add_argument('--huber', type=float, default=noise.huber,
                    help=f'Huber threshold on tracker residuals, in std (default {noise.huber})')
    ap.add_argument('--position-only', action='store_true',
                    help='use only the tracker positions (a 3-DOF tracker)')
    ap.add_argument('--no-load-cells', action='store_true', help='ignore load-cell messages')
    ap.add_argument('--no-hold-averaging', action='store_true',
                    help='fit every paired sample instead of one average per static hold')
    ap.add_argument('--hold-tolerance', type=float, default=5e-5,
                    help='hold: every encoder length within this of the first, m (default 5e-5)')
    ap.add_argument('--hold-min-samples', type=int, default=5,
                    help='shortest static hold, samples (default 5)')
    ap.add_argument('--max-iterations', type=int, default=100,
                    help='Levenberg-Marquardt iterations (default 100)')
    ap.add_argument('--stamp-tolerance', type=float, default=1e-3,
                    help='pairing tolerance of header stamps, s (default 0.001)')
    ap.add_argument('--joint-states-topic', default='/cdpr/joint_states')
    ap.add_argument('--tracker-topic', default='/laser_tracker/pose')
    ap.add_argument('--load-cells-topic', default='/load_cells/tensions')
    ap.add_argument('--wrench-topic', default='/cdpr/gravity_wrench')
    ap.add_argument('--quiet', action='store_true', help='no progress bar')
    return ap.parse_args(argv)


def _names(robot, spec, with_cells):
    from cdpr_fk.calibration import default_parameter_names
    from cdpr_fk.parameters import ALL_KINDS, parameter_names, ParameterError, ParameterSet
    if spec is None:
        return default_parameter_names(robot, with_cells)
    kinds = [s for s in spec if s in ALL_KINDS]
    names = parameter_names(robot, kinds)
    for s in spec:
        if s not in ALL_KINDS:
            if s.split('.')[0] not in ('cables', 'platform', 'cable_properties'):
                raise ParameterError(f'--parameters: unknown kind or name {s!r} '
                                     f'(kinds: {", ".join(ALL_KINDS)})')
            if s not in names:
                names.append(s)
    ParameterSet(robot, names)     # names every unknown one
    return names


def _progress(quiet):
    if quiet:
        return None
    started = time.perf_counter()

    def show(it, total, cost):
        width = 30
        fill = int(width * min(it, total) / total)
        sys.stderr.write(f'\rcdpr_calibrate: fitting [{"#" * fill}{"." * (width - fill)}] '
                         f'iteration {it}, cost {cost:.6g}, {time.perf_counter() - started:.1f} s')
        sys.stderr.flush()
    return show


def _figures(report_dir: Path, result, before, after):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from cdpr_fk.parameters import ParameterSet
    kinds = ParameterSet(result.robot, result.names).kinds
    scale = np.array([1e3 if k in ('exit_point', 'anchor_point', 'length_offset',
                                   'center_of_mass') else 1.0 for k in kinds])
    fig, ax = plt.subplots(figsize=(max(8, 0.25 * len(result.names)), 4.5))
    x = np.arange(len(result.names))
    ax.errorbar(x, (result.fitted - result.nominal) * scale, yerr=result.std * scale, fmt='o',
                ms=3, capsize=2)
    ax.axhline(0, color='k', lw=0.5)
    ax.set_xticks(x, result.names, rotation=90, fontsize=6)
    ax.set_ylabel('fitted - nominal (mm for points/offsets/CoM; 1 for gains, kg, factor)')
    ax.set_title('parameter changes with 1-sigma error bars')
    fig.tight_layout()
    fig.savefig(report_dir / 'parameter_changes.png', dpi=120)
    plt.close(fig)
    if before is None:
        return
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for label, e in (('nominal', before), ('calibrated', after)):
        axes[0].plot(1e3 * e.position_error, label=label, lw=0.8)
        axes[1].plot(np.degrees(np.linalg.norm(e.orientation_error, axis=1)), label=label,
                     lw=0.8)
        if e.tension_error is not None:
            axes[2].plot(np.abs(e.tension_error).mean(axis=1), label=label, lw=0.8)
    axes[0].set_ylabel('position error, mm')
    axes[1].set_ylabel('orientation error, deg')
    axes[2].set_ylabel('mean |tension error|, N')
    axes[2].set_xlabel('validation sample')
    for a in axes:
        if a.lines and any(np.nanmax(line.get_ydata(), initial=0) > 0 for line in a.lines):
            a.set_yscale('log')
            a.legend()
    axes[0].set_title('FK on the validation recording, before and after calibration')
    fig.tight_layout()
    fig.savefig(report_dir / 'validation_errors.png', dpi=120)
    plt.close(fig)


def run(args) -> int:
    """Calibrate as the options say; returns the exit code."""
    from cdpr_fk import calibration as cal
    from cdpr_fk.parameters import ParameterError
    from cdpr_fk.robot import load_robot, RobotFileError, save_robot

    def fail(message):
        print(f'cdpr_calibrate: error: {message}', file=sys.stderr)
        return EXIT_BAD_INPUT

    if args.report_dir:
        try:
            Path(args.report_dir).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return fail(f'{args.report_dir}: cannot create report directory ({exc.strerror})')
    if not Path(args.out).resolve().parent.is_dir():
        return fail(f'{args.out}: its directory does not exist')
    try:
        nominal = load_robot(args.robot)
        priors = {}
        for item in args.prior:
            kind, _, value = item.partition('=')
            try:
                priors[kind] = float(value)
            except ValueError:
                return fail(f'--prior {item}: {value!r} is not a number')
        noise = cal.NoiseModel(encoder_std=args.encoder_std, tracker_std=args.tracker_std,
                               tracker_std_per_m=args.tracker_std_per_m,
                               tracker_position=tuple(args.tracker_position),
                               tracker_angle_std=math.radians(args.tracker_angle_std),
                               load_cell_std=args.load_cell_std, huber=args.huber)
        raw = measurements_from_bag(args.bag, nominal, args)
        meas = raw
        holds = None
        if not args.no_hold_averaging:
            tol = args.hold_tolerance / np.abs(nominal.length_per_unit)
            holds = cal.average_holds(raw, tol, args.hold_min_samples)
            if holds is not None:
                meas = holds
        names = _names(nominal, args.parameters, meas.tensions is not None)
        started = time.perf_counter()
        result = cal.calibrate(nominal, meas, names, noise, priors, args.max_iterations,
                               progress=_progress(args.quiet))
        fit_time = time.perf_counter() - started
        if not args.quiet:
            sys.stderr.write('\n')
        before_fit = cal.fk_errors(nominal, meas).summary()
        after_fit = cal.fk_errors(result.robot, meas).summary()
        validation = before = after = None
        if args.validation_bag:
            vmeas = measurements_from_bag(args.validation_bag, nominal, args, False)
            before = cal.fk_errors(nominal, vmeas)
            after = cal.fk_errors(result.robot, vmeas)
            validation = {'recording': str(args.validation_bag), 'nominal': before.summary(),
                          'calibrated': after.summary()}
    except (RobotFileError, ParameterError, cal.CalibrationError) as exc:
        return fail(str(exc))
    except Exception as exc:  # noqa: B902 - never a traceback for a recording we cannot use
        return fail(f'{args.bag}: {exc.__class__.__name__}: {exc}')
    record = {
        'tool': 'cdpr_calibrate',
        'recording': str(args.bag),
        'nominal_robot': str(args.robot),
        'parameter_names': list(result.names),
        'nominal_values': [float(v) for v in result.nominal],
        'fitted_values': [float(v) for v in result.fitted],
        'standard_deviations': [float(v) for v in result.std],
        'covariance': [[float(v) for v in row] for row in result.covariance],
        'notes': 'standard deviations and covariance in the units of each parameter '
                 '(m, m per encoder unit, kg, 1), from the fit with priors',
    }
    try:
        save_robot(result.robot, args.out, calibration=record, header=(
            f'Calibrated by cdpr_calibrate from {Path(args.bag).name} '
            f'(nominal {Path(args.robot).name}).'))
    except OSError as exc:
        return fail(f'{args.out}: cannot write ({exc.strerror or exc})')
    summary = {
        'nominal_robot': str(args.robot), 'recording': str(args.bag),
        'calibrated_robot': str(args.out),
        'samples': {'paired': len(raw), 'fitted': result.samples,
                    'static_holds_averaged': holds is not None},
        'tracker': '6-DOF' if meas.six_dof else 'position only',
        'load_cells': meas.tensions is not None, 'wrench_topic': meas.wrenches is not None,
        'fit': {'iterations': result.iterations, 'cost_initial': result.cost_initial,
                'cost_final': result.cost_final, 'time_s': fit_time,
                # ~1 when the noise model fits the data; >> 1: model error the parameters
                # cannot absorb, or stds set too small
                'cost_per_residual': result.cost_final / max(result.residual_count, 1),
                'residuals_after': cal.fit_residuals(result, meas)},
        'parameters': [{'name': n, 'nominal': float(a), 'fitted': float(b), 'std': float(s),
                        'prior_std': float(p), 'change': float(b - a)}
                       for n, a, b, s, p in zip(result.names, result.nominal, result.fitted,
                                                result.std, result.prior_std)],
        'unidentifiable': result.unidentifiable,
        'fk_on_calibration_data': {'nominal': before_fit, 'calibrated': after_fit},
        'validation': validation,
    }
    if args.report_dir:
        report_dir = Path(args.report_dir)
        report_dir.mkdir(parents=True, exist_ok=True)
        (report_dir / 'calibration.json').write_text(json.dumps(summary, indent=2))
        _figures(report_dir, result, before, after)

    def stat(errors, key):
        # null when every FK solve failed: printed as nan, never a traceback
        return (errors.get('position_error_mm') or {}).get(key, float('nan'))

    print(f'cdpr_calibrate: wrote {args.out}: {len(result.names)} parameters from '
          f'{result.samples} samples in {fit_time:.1f} s; FK position error on the calibration '
          f'data {stat(before_fit, "mean"):.3f} -> {stat(after_fit, "mean"):.3f} mm mean')
    if validation:
        vb, va = validation['nominal'], validation['calibrated']
        print(f'cdpr_calibrate: validation {Path(args.validation_bag).name}: position '
              f'{stat(vb, "mean"):.3f} -> {stat(va, "mean"):.3f} mm mean, '
              f'{stat(vb, "max"):.3f} -> {stat(va, "max"):.3f} mm max')
    if result.unidentifiable:
        print(f'cdpr_calibrate: {len(result.unidentifiable)} parameter combination(s) mostly '
              'set by the priors (see calibration.json "unidentifiable")')
    return 0


def main(argv=None) -> int:
    """Entry point of ``cdpr_calibrate``."""
    args = parse_args(argv)
    return run(args)


if __name__ == '__main__':
    sys.exit(main())
