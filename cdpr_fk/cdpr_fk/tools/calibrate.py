"""
cdpr_calibrate: identify a robot's parameters from a laser-tracker recording.

``cdpr_calibrate --robot NOMINAL.yaml --bag RECORDING --out CALIBRATED.yaml
[--report-dir DIR] [--validation-bag BAG] [--parameters ...]``

Reads the encoder JointStates, the tracker poses and, if present, the load
cells, the IMU and the wrench from the recording, pairs them in time
(:mod:`cdpr_fk.tools.calibrate_bag`), averages static holds, fits with
:func:`cdpr_fk.calibration.calibrate` and writes the calibrated robot file
(atomically) with a ``calibration:`` record and the report
(:mod:`cdpr_fk.tools.calibrate_output`).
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


def parse_args(argv=None):
    """Command-line options (defaults in docs/calibration.md)."""
    from cdpr_fk.calibration import NoiseModel
    from cdpr_fk.parameters import DEFAULT_PRIOR_STD, KNOWN_KINDS
    noise = NoiseModel()
    ap = argparse.ArgumentParser(
        prog='cdpr_calibrate',
        description='Identify a CDPR robot file from encoder + laser-tracker (+ load-cell, IMU) '
                    'data, or without a tracker from the load cells and IMU (--no-tracker).')
    ap.add_argument('--robot', required=True, help='nominal robot YAML file')
    ap.add_argument('--bag', required=True, help='calibration recording (.mcap)')
    ap.add_argument('--out', required=True, help='calibrated robot YAML to write')
    ap.add_argument('--report-dir', default=None, help='write calibration.json and figures here')
    ap.add_argument('--validation-bag', default=None,
                    help='held-out recording: FK errors before/after in the report')
    ap.add_argument('--parameters', nargs='+', default=None, metavar='KIND_OR_NAME',
                    help='parameter kinds (' + ', '.join(KNOWN_KINDS) + ') or full names to '
                    'identify (default: all geometric kinds but mass, pulleys where there are '
                    'some; mass too with load cells)')
    ap.add_argument('--prior', action='append', default=[], metavar='KIND=STD',
                    help='prior std of a kind (defaults: ' + ', '.join(
                        f'{k}={v}' for k, v in DEFAULT_PRIOR_STD.items())
                    + '; length_per_unit, mass and load_cell_gain relative)')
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
    ap.add_argument('--imu-std', type=float, default=math.degrees(noise.imu_std),
                    help='IMU / inclinometer tilt std per axis, deg (default 0.01)')
    ap.add_argument('--huber', type=float, default=noise.huber,
                    help=f'Huber threshold on tracker residuals, in std (default {noise.huber})')
    ap.add_argument('--position-only', action='store_true',
                    help='use only the tracker positions (a 3-DOF tracker)')
    ap.add_argument('--tracker-registration', default=None,
                    metavar='estimate|identity|X,Y,Z,ROLL,PITCH,YAW',
                    help='the tracker frame in the base frame (m, rad): estimated with the robot, '
                    'or given (default: the tracker measures in the base frame)')
    ap.add_argument('--target-offset', default=None, metavar='estimate|X,Y,Z',
                    help='the tracker target (reflector) in the platform frame, m: estimated or '
                    'given (default: P itself)')
    ap.add_argument('--clock-offset', default=None, metavar='estimate|SECONDS',
                    help='tracker clock minus encoder clock at the first encoder stamp, s: '
                    'estimated with the drift, or given (default: the same clock)')
    ap.add_argument('--clock-drift', type=float, default=0.0, metavar='PPM',
                    help='with a given --clock-offset: the drift of the tracker clock, ppm '
                    '(default 0)')
    ap.add_argument('--moving-samples', type=int, default=1000,
                    help='with --clock-offset estimate and hold averaging: also fit up to this '
                    'many samples between the holds (the clock is seen only in motion; they '
                    'must be quasi-static), default 1000')
    ap.add_argument('--no-tracker', action='store_true',
                    help='self-calibrate from encoders with load cells and/or an IMU (gravity)')
    ap.add_argument('--no-load-cells', action='store_true', help='ignore load-cell messages')
    ap.add_argument('--no-imu', action='store_true', help='ignore IMU messages')
    ap.add_argument('--no-hold-averaging', action='store_true',
                    help='fit every paired sample instead of one average per static hold')
    ap.add_argument('--hold-tolerance', type=float, default=5e-5,
                    help='hold: every encoder length within this of the first, m (default 5e-5)')
    ap.add_argument('--hold-min-samples', type=int, default=5,
                    help='shortest static hold, samples (default 5)')
    ap.add_argument('--no-settling-trim', action='store_true',
                    help='average whole holds (default: leave out the part where the platform '
                    'still settles)')
    ap.add_argument('--max-iterations', type=int, default=100,
                    help='Levenberg-Marquardt iterations (default 100)')
    ap.add_argument('--covariance-scale', choices=('none', 'chi2'), default='none',
                    help='chi2: scale the reported covariance by chi-square per dof')
    ap.add_argument('--stamp-tolerance', type=float, default=1e-3,
                    help='pair with the nearest message within this when none is on both '
                    'sides, s (default 0.001)')
    ap.add_argument('--max-gap', type=float, default=0.05,
                    help='interpolate a stream between two messages at most this far apart, s '
                    '(default 0.05)')
    ap.add_argument('--joint-states-topic', default='/cdpr/joint_states')
    ap.add_argument('--tracker-topic', default='/laser_tracker/pose')
    ap.add_argument('--load-cells-topic', default='/load_cells/tensions')
    ap.add_argument('--wrench-topic', default='/cdpr/gravity_wrench')
    ap.add_argument('--imu-topic', default='/cdpr/imu')
    ap.add_argument('--quiet', action='store_true', help='no progress bar')
    return ap.parse_args(argv)


def _names(robot, spec, meas, with_tracker):
    from cdpr_fk.calibration import default_parameter_names
    from cdpr_fk.parameters import KNOWN_KINDS, parameter_names, ParameterError, ParameterSet
    if spec is None:
        return default_parameter_names(robot, meas.tensions is not None, meas.imu is not None,
                                       with_tracker)
    kinds = [s for s in spec if s in KNOWN_KINDS]
    names = parameter_names(robot, kinds)
    for s in spec:
        if s not in KNOWN_KINDS:
            if s.split('.')[0] not in ('cables', 'platform', 'cable_properties', 'imu'):
                raise ParameterError(f'--parameters: unknown kind or name {s!r} '
                                     f'(kinds: {", ".join(KNOWN_KINDS)})')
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


def _noise(args, cal):
    return cal.NoiseModel(encoder_std=args.encoder_std, tracker_std=args.tracker_std,
                          tracker_std_per_m=args.tracker_std_per_m,
                          tracker_position=tuple(args.tracker_position),
                          tracker_angle_std=math.radians(args.tracker_angle_std),
                          load_cell_std=args.load_cell_std,
                          imu_std=math.radians(args.imu_std), huber=args.huber)


def _fit(args, nominal, priors):
    """Read, pair, average and fit; returns everything the outputs need."""
    from cdpr_fk import calibration as cal
    from cdpr_fk.tools.calibrate_bag import measurements_from_bag
    noise = _noise(args, cal)
    raw, raw_info, lab = measurements_from_bag(args.bag, nominal, args)
    meas, hold_info = raw, None
    if not args.no_hold_averaging:
        tol = args.hold_tolerance / np.abs(nominal.length_per_unit)
        settle = None if args.no_settling_trim else (
            noise.tracker_std + noise.tracker_std_per_m * 3.0, noise.load_cell_std,
            noise.imu_std)
        moving = args.moving_samples if lab is not None and any(
            g.startswith('clock') for g in lab.estimate) else 0
        holds, hold_info = cal.average_holds(raw, tol, args.hold_min_samples, settle, moving)
        if holds is not None:
            meas = holds
    names = _names(nominal, args.parameters, meas, not args.no_tracker)
    started = time.perf_counter()
    result = cal.calibrate(nominal, meas, names, noise, priors, args.max_iterations,
                           progress=_progress(args.quiet), use_tracker=not args.no_tracker,
                           covariance_scale=args.covariance_scale, lab=lab)
    fit_time = time.perf_counter() - started
    if not args.quiet:
        sys.stderr.write('\n')
    fitted = result.measurements
    fk_fit = before = after = validation = None
    if fitted.has_tracker and lab is None:
        fk_fit = {'nominal': cal.fk_errors(nominal, fitted).summary(),
                  'calibrated': cal.fk_errors(result.robot, fitted).summary()}
    if args.validation_bag:
        vmeas, _, vlab = measurements_from_bag(args.validation_bag, nominal, args, False)
        if lab is not None:
            from cdpr_fk.tools.calibrate_output import lab_validation
            validation = lab_validation(nominal, result, vmeas, vlab)
        elif args.no_tracker:
            from cdpr_fk.tools.calibrate_output import held_out_summary
            validation = held_out_summary(nominal, result.robot, vmeas, noise)
        else:
            before = cal.fk_errors(nominal, vmeas)
            after = cal.fk_errors(result.robot, vmeas)
            validation = {'nominal': before.summary(), 'calibrated': after.summary()}
        validation['recording'] = str(args.validation_bag)
    return result, raw_info, hold_info, fit_time, fk_fit, validation, before, after


def run(args) -> int:
    """Calibrate as the options say; returns the exit code."""
    from cdpr_fk import calibration as cal
    from cdpr_fk.parameters import ParameterError
    from cdpr_fk.robot import load_robot, RobotFileError, save_robot
    from cdpr_fk.tools import calibrate_output as output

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
        (result, raw_info, hold_info, fit_time, fk_fit, validation, before,
         after) = _fit(args, nominal, priors)
    except (RobotFileError, ParameterError, cal.CalibrationError) as exc:
        return fail(str(exc))
    except Exception as exc:  # noqa: B902 - never a traceback for a recording we cannot use
        return fail(f'{args.bag}: {exc.__class__.__name__}: {exc}')
    try:
        save_robot(result.robot, args.out, calibration=output.calibration_record(args, result),
                   header=(f'Calibrated by cdpr_calibrate from {Path(args.bag).name} '
                           f'(nominal {Path(args.robot).name}).'))
    except OSError as exc:
        return fail(f'{args.out}: cannot write ({exc.strerror or exc})')
    meas = result.measurements
    if args.report_dir:
        report_dir = Path(args.report_dir)
        summary = output.summary(args, result, raw_info, hold_info, meas, fit_time, fk_fit,
                                 validation)
        (report_dir / 'calibration.json').write_text(json.dumps(summary, indent=2))
        if result.registration is not None:
            (report_dir / 'compare_node_registration.yaml').write_text(
                output.compare_node_parameters(result))
        output.figures(report_dir, result, before, after)
    _print_summary(args, result, raw_info, fit_time, fk_fit, validation)
    return 0


def _print_summary(args, result, raw_info, fit_time, fk_fit, validation):
    def stat(errors, key):
        # null when every FK solve failed: printed as nan, never a traceback
        return (errors.get('position_error_mm') or {}).get(key, float('nan'))

    line = (f'cdpr_calibrate: wrote {args.out}: {len(result.names)} parameters from '
            f'{result.samples} samples in {fit_time:.1f} s, chi-square per dof '
            f'{result.chi_square_per_dof:.3g}')
    if fk_fit:
        line += (f'; FK position error on the calibration data '
                 f'{stat(fk_fit["nominal"], "mean"):.3f} -> '
                 f'{stat(fk_fit["calibrated"], "mean"):.3f} mm mean')
    print(line)
    dropped = {**raw_info.get('non_finite_dropped', {})}
    for kind, count in result.dropped.items():
        dropped[kind] = max(dropped.get(kind, 0), count)
    if dropped:
        print('cdpr_calibrate: dropped as non-finite (never fitted): '
              + ', '.join(f'{k} {v}' for k, v in sorted(dropped.items())))
    for note in result.notes:
        print(f'cdpr_calibrate: note: {note}')
    if validation and 'held_out_lines' in validation:
        for line in validation['held_out_lines']:
            print(f'cdpr_calibrate: validation {Path(args.validation_bag).name}: {line}')
    elif validation:
        vb, va = validation['nominal'], validation['calibrated']
        print(f'cdpr_calibrate: validation {Path(args.validation_bag).name}: position '
              f'{stat(vb, "mean"):.3f} -> {stat(va, "mean"):.3f} mm mean, '
              f'{stat(vb, "max"):.3f} -> {stat(va, "max"):.3f} mm max')
    if result.unidentifiable:
        print(f'cdpr_calibrate: {len(result.unidentifiable)} parameter combination(s) mostly '
              'set by the priors (see calibration.json "unidentifiable")')


def main(argv=None) -> int:
    """Entry point of ``cdpr_calibrate``."""
    args = parse_args(argv)
    return run(args)


if __name__ == '__main__':
    sys.exit(main())
