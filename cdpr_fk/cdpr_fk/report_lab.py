"""
The lab sections of compare_node's report: tracker, registration, warnings, extra figures.

Functions of a :class:`cdpr_fk.report_collector.Collector` and its ``result()``
(no rclpy); summary.json keys in docs/lab_recordings.md.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import report


def tracker_summary(col, res) -> dict:
    """summary.json["tracker"]: readings, what they carry, how they were paired."""
    status = res['status']
    return {
        'readings': len(col.gt_stamps),
        'dropped': dict(res['tracker'].dropped),
        'position_only': bool(status.position_only),
        'orientation_note': status.reason,
        'pairing': ('interpolated on the truth clock (registration.clock_*)'
                    if col.lab.clock_model else
                    'a reading within stamp_tolerance of the FK stamp, else interpolated'),
        'max_gap_s': col.lab.max_gap,
    }


def _value(values, std):
    v = np.atleast_1d(np.asarray(values, dtype=float)).tolist()
    s = None if std is None else [None if not math.isfinite(x) else float(x)
                                  for x in np.atleast_1d(std)]
    return {'value': v if len(v) > 1 else v[0],
            'std': s if s is None or len(s) > 1 else s[0]}


def registration_summary(col, res) -> dict:
    """summary.json["registration"]: values with standard deviations (null: given)."""
    fit = res['fit']
    reg = res['paired'].registration
    names = fit.names if fit is not None else []

    def group_std(prefix, size):
        if not any(n.startswith(prefix) for n in names):
            return None
        axes = ('x', 'y', 'z', 'roll', 'pitch', 'yaw')[:size]
        return [fit.std_of(n) if n in names else math.nan
                for n in (f'{prefix}.{a}' for a in axes)]

    def scalar_std(name):
        return fit.std_of(name) if name in names else None

    out = {
        'estimated': list(col.lab.estimate),
        'base_from_tracker': {**_value(reg.base_from_tracker,
                                       group_std('base_from_tracker', 6)),
                              'units': 'm, m, m, rad, rad, rad'},
        'target_offset': {**_value(reg.target_offset,
                                   group_std('target_offset', len(reg.target_offset))),
                          'units': 'm (platform frame)' + (', rad' if reg.marker_body else '')},
        'clock_offset_s': _value(reg.clock_offset, scalar_std('clock_offset')),
        'clock_drift_ppm': _value(reg.clock_drift_ppm, scalar_std('clock_drift')),
        'clock_reference_s': col.reference_ns * 1e-9,
    }
    if col.lab.estimate:
        out.update({
            'fit_samples': int(res['fit_rows'].sum()),
            'scored_after_s': (None if not math.isfinite(res['split'])
                               else res['split'] + col.reference_ns * 1e-9),
            'error': res['fit_error'],
        })
    if fit is not None:
        sp, sr = fit.scale
        out.update({
            'fit_outliers': fit.outliers, 'chi2_per_dof': fit.chi2_per_dof,
            'residual_scale': {'position_mm': sp * 1e3,
                               'orientation_deg': None if sr is None else math.degrees(sr)},
            'iterations': fit.iterations, 'converged': fit.converged,
            'unidentifiable': list(fit.unidentifiable),
            'robust_loss': (f'Huber, threshold 3 robust sigmas; outliers above '
                            f'{col.lab.outlier_threshold:g} sigmas (and 0.1 mm / 0.029 deg) '
                            'rejected'),
            'std_note': ('from (J^T W J)^-1 scaled by chi2/dof; errors correlated in time '
                         '(model error) make them optimistic'),
        })
        out['warnings'] = registration_warnings(fit)
    return out


#: Standard deviations above which a fitted registration is called poorly determined.
POOR_STD = {'base_from_tracker.x': 1e-3, 'base_from_tracker.y': 1e-3, 'base_from_tracker.z': 1e-3,
            'base_from_tracker.roll': 1e-3, 'base_from_tracker.pitch': 1e-3,
            'base_from_tracker.yaw': 1e-3, 'target_offset.x': 1e-3, 'target_offset.y': 1e-3,
            'target_offset.z': 1e-3, 'target_offset.roll': 1e-3, 'target_offset.pitch': 1e-3,
            'target_offset.yaw': 1e-3, 'clock_offset': 1e-3, 'clock_drift': 100.0}
#: Robust residual scale (m) above which the registration is absorbing model error.
MODEL_ERROR_SCALE_M = 5e-4


def registration_warnings(fit) -> list:
    """Sentences about a fit not to be trusted (poorly determined, model error absorbed)."""
    out = []
    poor = [f'{n} (+- {s:.3g})' for n, s in zip(fit.names, fit.std)
            if not math.isfinite(s) or s > POOR_STD[n]]
    if poor:
        out.append('poorly determined (std above 1 mm / 1 mrad / 1 ms / 100 ppm): '
                   + ', '.join(poor))
    if fit.unidentifiable:
        out.append(fit.message)
    if fit.scale[0] > MODEL_ERROR_SCALE_M:
        out.append(f'position residuals of {fit.scale[0] * 1e3:.3g} mm (robust sigma) after the '
                   'fit: something not estimated is off (the robot model, or the clock when '
                   'clock_offset is not estimated) and the registration absorbs part of it; '
                   'estimate the clock, or calibrate robot and registration together '
                   '(cdpr_calibrate)')
    return out


def lab_features_used(col) -> bool:
    """Tell whether the report concerns a lab tracker (registration given or estimated)."""
    r = col.lab.registration
    return bool(col.lab.estimate) or r.has_clock_model or bool(
        np.any(r.base_from_tracker) or np.any(r.target_offset))


def write_extra_figures(col, report_dir, warn=None) -> list:
    """
    Write the covariance, registration and twist figures that apply; return their paths.

    A figure that fails is reported through ``warn`` and left out: it never costs the report.
    """
    out = []

    def attempt(name, make):
        try:
            p = make()
            if p is not None:
                out.append(p)
        except Exception as exc:
            if warn is not None:
                warn(f'{name} figure not written: {type(exc).__name__}: {exc}')

    def registration_figure():
        res = col.result()
        v = res['paired'].truth.valid
        if not lab_features_used(col) or not v.any():
            return None
        t = res['paired'].t[v] + col.reference_ns * 1e-9
        err = np.linalg.norm(res['estimates'][v, :3] - res['truth'][v, :3], axis=1) * 1e3
        outliers = res['outliers'].copy()
        if res['fit'] is not None:          # the fit's own rejections, in its half
            rows = np.flatnonzero(res['fit_rows'])[res['fit'].matched]
            outliers[rows[res['fit'].outlier_mask]] = True
        return report.write_registration_figure(report_dir, t, err, res['fit_rows'][v],
                                                outliers[v])

    def covariance_figure():
        name = col.write_covariance_figure(report_dir)
        return None if name is None else report_dir / name

    report_dir = Path(report_dir)
    attempt('covariance', covariance_figure)
    attempt('registration', registration_figure)
    attempt('twist', lambda: report.write_twist_figure(report_dir, *col.twist_samples()))
    return out
