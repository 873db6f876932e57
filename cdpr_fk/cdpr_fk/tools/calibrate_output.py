"""
cdpr_calibrate's outputs: the ``calibration:`` record, ``calibration.json`` and the figures.

``calibration.json`` keys: the recordings and robot files; ``samples``
(paired, fitted, holds, settling); ``streams`` (per stream: messages, paired,
non-finite values dropped); ``tracker`` (6-DOF / position only / none);
``fit`` (iterations, chi-square, degrees of freedom, chi-square per degree
of freedom, covariance scale, residuals); ``parameters`` (nominal, fitted,
std, prior std, change); ``unidentifiable``; ``notes``; FK errors before and
after on the calibration and validation data.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np


def calibration_record(args, result) -> dict:
    """Return the robot file's ``calibration:`` record (keys :func:`load_robot` accepts)."""
    return {
        'tool': 'cdpr_calibrate',
        'recording': str(args.bag),
        'nominal_robot': str(args.robot),
        'parameter_names': list(result.names),
        'nominal_values': [float(v) for v in result.nominal],
        'fitted_values': [float(v) for v in result.fitted],
        'standard_deviations': [float(v) for v in result.std],
        'covariance': [[float(v) for v in row] for row in result.covariance],
        'notes': 'standard deviations and covariance in the units of each parameter '
                 '(m, m per encoder unit, kg, N, rad, 1), from the fit with priors'
                 + ('' if result.covariance_scale == 1.0 else
                    f', scaled by chi-square per dof ({result.covariance_scale:.4g})'),
    }


def summary(args, result, raw_info, hold_info, meas, fit_time, fk_fit, validation) -> dict:
    """Return the content of ``calibration.json``."""
    from cdpr_fk.calibration import fit_residuals
    tracker = ('none' if not meas.has_tracker else '6-DOF' if meas.six_dof
               else 'position only')
    return {
        'nominal_robot': str(args.robot), 'recording': str(args.bag),
        'calibrated_robot': str(args.out),
        'samples': {'paired': raw_info['encoder_samples'], 'fitted': result.samples,
                    'static_holds_averaged': hold_info is not None and hold_info['holds_used'] > 0,
                    'holds': hold_info},
        'streams': raw_info,
        'dropped_in_fit': result.dropped,
        'tracker': tracker,
        'load_cells': meas.tensions is not None, 'wrench_topic': meas.wrenches is not None,
        'imu': meas.imu is not None,
        'fit': {'iterations': result.iterations, 'cost_initial': result.cost_initial,
                'chi_square': result.cost_final, 'time_s': fit_time,
                'residuals': result.residual_count, 'unknowns': result.unknown_count,
                'degrees_of_freedom': result.degrees_of_freedom,
                # ~1 when the noise model fits the data; >> 1: model error the parameters
                # cannot absorb, or stds set too small
                'chi_square_per_dof': result.chi_square_per_dof,
                'covariance_scale': result.covariance_scale,
                'residuals_after': fit_residuals(result)},
        'parameters': [{'name': n, 'nominal': float(a), 'fitted': float(b), 'std': float(s),
                        'prior_std': float(p), 'change': float(b - a)}
                       for n, a, b, s, p in zip(result.names, result.nominal, result.fitted,
                                                result.std, result.prior_std)],
        'unidentifiable': result.unidentifiable,
        'gauge': result.gauge,
        'registration': None if result.registration is None else {
            k: v for k, v in result.registration.items() if k != 'registration'},
        'notes': result.notes,
        'fk_on_calibration_data': fk_fit,
        'validation': validation,
    }


def compare_node_parameters(result) -> str:
    """
    Return a ROS 2 parameters file for compare_node with the fitted registration.

    The frame and the target carry over to other recordings; the clock is this
    recording's (another one's is its own: estimate it there, ``registration.estimate:
    clock_offset,clock_drift``).
    """
    import yaml
    reg = result.registration['registration']
    params = {'registration.base_from_tracker': [float(v) for v in reg.base_from_tracker],
              'registration.target_offset': [float(v) for v in reg.target_offset],
              'registration.clock_offset': float(reg.clock_offset),
              'registration.clock_drift': float(reg.clock_drift_ppm)}
    return ('# compare_node parameters from cdpr_calibrate (the clock is that of the\n'
            '# calibration recording; for another recording add registration.estimate:\n'
            '# clock_offset,clock_drift)\n'
            + yaml.safe_dump({'cdpr_compare': {'ros__parameters': params}},
                             default_flow_style=None, sort_keys=False))


def lab_validation(nominal, result, meas, lab) -> dict:
    """Return the lab validation (:func:`cdpr_fk.calibration_lab.validate_lab`) with its lines."""
    from cdpr_fk.calibration_lab import validate_lab
    reg = result.registration
    out = validate_lab(nominal, result.robot, reg['registration'], reg['estimated'], meas, lab)

    def stat(entry, key):
        return (entry['position_error_mm'] or {}).get(key, float('nan'))
    n, c = out['nominal'], out['calibrated']
    out['held_out_lines'] = [
        f'tracker readings predicted by FK: {stat(n, "mean"):.3f} -> {stat(c, "mean"):.4f} mm '
        f'mean, {stat(n, "max"):.3f} -> {stat(c, "max"):.4f} mm max ({c["samples"]} samples, '
        f'{c["outliers"]} outliers, {c["dropouts"]} in dropouts)']
    return out


def held_out_summary(nominal, calibrated, meas, noise) -> dict:
    """
    Return the self-calibration's validation: each sensor predicted from encoders + the other.

    Keys ``held_out`` (per prediction, nominal and calibrated: RMS, mean and max
    error, and the sensor's noise), ``held_out_lines`` (what is printed).
    """
    import math
    from cdpr_fk.calibration_states import predict_held_out
    from cdpr_fk.calibration_data import drop_non_finite
    meas = drop_non_finite(dataclasses.replace(meas, tracker_poses=None))
    out = {'held_out': {}, 'held_out_lines': []}
    what = (('load_cells_N', 'load cells from encoders + IMU', 1.0, noise.load_cell_std, 'N'),
            ('imu_tilt_rad', 'roll/pitch from encoders + load cells', math.degrees(1.0),
             math.degrees(noise.imu_std), 'deg'))
    predictions = {label: predict_held_out(robot, meas, noise)
                   for label, robot in (('nominal', nominal), ('calibrated', calibrated))}
    for key, title, scale, std, unit in what:
        if key not in predictions['calibrated']:
            continue
        entry = {'sensor_noise_std': std, 'unit': unit}
        for label, p in predictions.items():
            e = scale * p[key]
            e = np.abs(e[np.isfinite(e)])
            entry[label] = {'rms': float(np.sqrt(np.mean(e * e))), 'mean': float(e.mean()),
                            'max': float(e.max()), 'samples': int(len(meas))}
        unstable = predictions['calibrated'].get('unstable_' + (
            'load_cell' if key == 'load_cells_N' else 'imu') + '_prediction', 0)
        entry['calibrated']['unstable_states'] = unstable
        out['held_out'][key] = entry
        c, n = entry['calibrated'], entry['nominal']
        out['held_out_lines'].append(
            f'{title}: RMS error {n["rms"]:.3g} -> {c["rms"]:.3g} {unit} (mean {c["mean"]:.3g}, '
            f'max {c["max"]:.3g}; sensor noise {std:.3g} {unit}, '
            f'{c["rms"] / std:.2f} x)')
    return out


def figures(report_dir: Path, result, before, after):
    """Write parameter_changes.png and (with a validation) validation_errors.png."""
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
