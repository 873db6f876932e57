"""
Scoring and report of FK estimates against ground truth (no rclpy).

compare_node collects matched samples and calls these functions. Errors are
``estimate - truth``: positions in mm (the reported statistic is the
Euclidean norm), roll/pitch/yaw in degrees wrapped to [-180, 180),
tensions in N per cable, cable lengths in mm per cable. ``mean`` and ``max``
are over absolute values; ``rms`` of the position error norm.
"""
from __future__ import annotations

import bisect
import csv
from dataclasses import dataclass
import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

AXES = ('roll', 'pitch', 'yaw')


def wrap_angle(a):
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass
class Samples:
    """
    Matched samples, one row per pose pair (arrays of equal length N).

    ``est_tensions`` / ``true_tensions`` / length arrays are (N, m) with NaN
    where that sample has no value (no tension pair, or no robot model).
    """

    stamps: np.ndarray                      # (N,) s
    est_poses: np.ndarray                   # (N, 6) [x y z roll pitch yaw] m, rad
    true_poses: np.ndarray                  # (N, 6)
    cable_names: tuple = ()
    est_tensions: np.ndarray | None = None  # (N, m) N
    true_tensions: np.ndarray | None = None
    est_lengths: np.ndarray | None = None   # (N, m) m, elongated, from the estimated pose
    true_lengths: np.ndarray | None = None  # (N, m) m, elongated, from the true pose

    def __post_init__(self):
        self.stamps = np.asarray(self.stamps, dtype=np.float64).reshape(-1)
        n = self.stamps.shape[0]
        self.est_poses = np.asarray(self.est_poses, dtype=np.float64).reshape(n, 6)
        self.true_poses = np.asarray(self.true_poses, dtype=np.float64).reshape(n, 6)
        self.cable_names = tuple(self.cable_names)
        m = len(self.cable_names)
        for name in ('est_tensions', 'true_tensions', 'est_lengths', 'true_lengths'):
            v = getattr(self, name)
            if v is None:
                v = np.full((n, m), np.nan)
            setattr(self, name, np.asarray(v, dtype=np.float64).reshape(n, m))

    @property
    def n(self) -> int:
        return int(self.stamps.shape[0])


@dataclass
class Errors:
    position_mm: np.ndarray       # (N, 3) est - true
    position_norm_mm: np.ndarray  # (N,)
    orientation_deg: np.ndarray   # (N, 3) wrapped est - true
    tension_N: np.ndarray         # (N, m) NaN where unknown
    length_mm: np.ndarray         # (N, m) NaN where unknown


def compute_errors(s: Samples) -> Errors:
    dp = (s.est_poses[:, :3] - s.true_poses[:, :3]) * 1e3
    do = np.degrees(wrap_angle(s.est_poses[:, 3:6] - s.true_poses[:, 3:6]))
    return Errors(position_mm=dp,
                  position_norm_mm=np.linalg.norm(dp, axis=1) if len(dp) else np.zeros(0),
                  orientation_deg=do,
                  tension_N=s.est_tensions - s.true_tensions,
                  length_mm=(s.est_lengths - s.true_lengths) * 1e3)


def summary_stat(values, rms: bool = False) -> dict | None:
    """{mean, max} (and rms) of |values| over the finite entries; None when there are none."""
    v = np.abs(np.asarray(values, dtype=np.float64).ravel())
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    out = {'mean': float(v.mean())}
    if rms:
        out['rms'] = float(np.sqrt(np.mean(v * v)))
    out['max'] = float(v.max())
    return out


def compute_summary(s: Samples, unmatched_fk: int = 0, unmatched_ground_truth: int = 0,
                    load_cells_seen: bool | None = None, extra: dict | None = None) -> dict:
    """
    Compute the summary.json mapping (INTERFACE keys first, then per-cable details).

    ``tension_error_N`` is None when no load-cell (ground-truth tension) value
    reached any sample (or ``load_cells_seen`` is False).
    ``cable_length_error_mm`` is None without robot model lengths.
    """
    e = compute_errors(s)
    # No matched sample: every error is None (null), never a 0.0 that reads as perfect.
    summary: dict = {
        'samples': s.n,
        'unmatched_fk': int(unmatched_fk),
        'unmatched_ground_truth': int(unmatched_ground_truth),
        'position_error_mm': summary_stat(e.position_norm_mm, rms=True) if s.n else None,
        'orientation_error_deg': {
            ax: summary_stat(e.orientation_deg[:, i])
            for i, ax in enumerate(AXES)} if s.n else None,
    }
    has_truth_tension = bool(np.isfinite(s.true_tensions).any())
    if load_cells_seen is False or not has_truth_tension:
        summary['tension_error_N'] = None
    else:
        summary['tension_error_N'] = summary_stat(e.tension_N) or None
    summary['position_error_axes_mm'] = {
        ax: summary_stat(e.position_mm[:, i]) for i, ax in enumerate('xyz')} if s.n else None
    summary['tension_error_per_cable_N'] = (
        None if summary['tension_error_N'] is None else
        {name: summary_stat(e.tension_N[:, j]) for j, name in enumerate(s.cable_names)})
    summary['tension_samples'] = int(np.isfinite(e.tension_N).all(axis=1).sum()) \
        if s.cable_names else 0
    length = summary_stat(e.length_mm)
    summary['cable_length_error_mm'] = None if length is None else {
        **length,
        'per_cable': {name: summary_stat(e.length_mm[:, j])
                      for j, name in enumerate(s.cable_names)}}
    if s.n:
        summary['time_span_s'] = [float(s.stamps.min()), float(s.stamps.max())]
    if extra:
        summary.update(extra)
    return summary


# ---------------------------------------------------------------------------
# files
def write_csv(path: str | Path, s: Samples) -> Path:
    """samples.csv: one row per matched sample, estimate, truth and error columns."""
    e = compute_errors(s)
    path = Path(path)
    names = list(s.cable_names)
    header = (['stamp_s']
              + [f'est_{k}' for k in ('x', 'y', 'z', 'roll', 'pitch', 'yaw')]
              + [f'true_{k}' for k in ('x', 'y', 'z', 'roll', 'pitch', 'yaw')]
              + ['err_x_mm', 'err_y_mm', 'err_z_mm', 'err_pos_mm',
                 'err_roll_deg', 'err_pitch_deg', 'err_yaw_deg']
              + [f'est_tension_{n}_N' for n in names] + [f'true_tension_{n}_N' for n in names]
              + [f'err_tension_{n}_N' for n in names] + [f'err_length_{n}_mm' for n in names])
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(header)
        for i in range(s.n):
            row = ([s.stamps[i]] + list(s.est_poses[i]) + list(s.true_poses[i])
                   + list(e.position_mm[i]) + [e.position_norm_mm[i]] + list(e.orientation_deg[i])
                   + list(s.est_tensions[i]) + list(s.true_tensions[i])
                   + list(e.tension_N[i]) + list(e.length_mm[i]))
            w.writerow(['' if (isinstance(v, float) and math.isnan(v)) else repr(float(v))
                        for v in row])
    return path


def write_figures(report_dir: str | Path, s: Samples) -> list[Path]:
    """PNG figures in the spirit of the paper's Fig. 11 (errors along the trajectory)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    report_dir = Path(report_dir)
    e = compute_errors(s)
    t = s.stamps - s.stamps[0] if s.n else s.stamps
    out = []

    def save(fig, name):
        p = report_dir / name
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        out.append(p)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i, k in enumerate('xyz'):
        ax.plot(t, e.position_mm[:, i], lw=0.8, label=f'e_{k}')
    ax.plot(t, e.position_norm_mm, 'k', lw=1.2, label='|e_p|')
    ax.set_xlabel('time (s)')
    ax.set_ylabel('position error (mm)')
    ax.set_title('Position error (estimate - ground truth)')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='upper right', fontsize=8)
    save(fig, 'position_error.png')

    if np.isfinite(e.orientation_deg).any():        # not for a position-only tracker
        fig, axs = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
        for i, axn in enumerate(AXES):
            axs[i].plot(t, e.orientation_deg[:, i], lw=0.8)
            axs[i].set_ylabel(f'{axn} (deg)')
            axs[i].grid(True, alpha=0.3)
        axs[0].set_title('Orientation error (estimate - ground truth)')
        axs[-1].set_xlabel('time (s)')
        save(fig, 'orientation_error.png')

    def per_cable(values, ylabel, title, filename):
        if not np.isfinite(values).any():
            return
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for j, name in enumerate(s.cable_names):
            ax.plot(t, values[:, j], lw=0.8, label=name)
        ax.set_xlabel('time (s)')
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
        save(fig, filename)

    per_cable(e.tension_N, 'tension error (N)', 'Cable tension error (estimate - load cell)',
              'tension_error.png')
    per_cable(e.length_mm, 'cable length error (mm)',
              'Elongated cable length error (IK of estimate - IK of ground truth)',
              'cable_length_error.png')
    return out


def format_table(summary: dict) -> str:
    """Human-readable error table of a summary."""
    def f(v, unit):
        if v is None:
            return '-'
        return f'{v:.4f} {unit}' if (v == 0 or 1e-3 <= abs(v) < 1e5) else f'{v:.3e} {unit}'
    lines = [f"samples: {summary['samples']}   unmatched FK: {summary['unmatched_fk']}   "
             f"unmatched ground truth: {summary['unmatched_ground_truth']}",
             f"{'error':<26}{'mean':>16}{'rms':>16}{'max':>16}"]
    p = summary['position_error_mm'] or {}
    if not summary['samples']:
        lines.append(f"{'position, orientation':<26}{'(no matched samples)':>48}")
    lines.append(f"{'position':<26}{f(p.get('mean'), 'mm'):>16}{f(p.get('rms'), 'mm'):>16}"
                 f"{f(p.get('max'), 'mm'):>16}")
    for ax in AXES:
        o = (summary['orientation_error_deg'] or {}).get(ax) or {}
        lines.append(f"{ax:<26}{f(o.get('mean'), 'deg'):>16}{'':>16}"
                     f"{f(o.get('max'), 'deg'):>16}")
    t = summary.get('tension_error_N')
    if t is None:
        lines.append(f"{'tension':<26}{'(no load-cell data)':>48}")
    else:
        lines.append(f"{'tension (all cables)':<26}{f(t['mean'], 'N'):>16}{'':>16}"
                     f"{f(t['max'], 'N'):>16}")
        for name, st in (summary.get('tension_error_per_cable_N') or {}).items():
            if st:
                lines.append(f"{'  ' + name:<26}{f(st['mean'], 'N'):>16}{'':>16}"
                             f"{f(st['max'], 'N'):>16}")
    c = summary.get('cable_length_error_mm')
    if c is not None:
        lines.append(f"{'cable length (all)':<26}{f(c['mean'], 'mm'):>16}{'':>16}"
                     f"{f(c['max'], 'mm'):>16}")
    lines.extend(_lab_lines(summary, f))
    return '\n'.join(lines)


def _lab_lines(summary: dict, f) -> list:
    """Table lines of the lab ground truth, the twist and the dynamics model (when present)."""
    lines = []
    tracker = summary.get('tracker') or {}
    if tracker.get('position_only'):
        lines.append(f"{'orientation':<26}{'(position-only tracker: not scored)':>48}")
    out = summary.get('outliers') or {}
    if out.get('count'):
        a = summary.get('position_error_all_samples_mm') or {}
        lines.append(f"{'position, with outliers':<26}{f(a.get('mean'), 'mm'):>16}"
                     f"{f(a.get('rms'), 'mm'):>16}{f(a.get('max'), 'mm'):>16}")
        lines.append(f"outliers left out: {out['count']} (error > "
                     f"{f(out.get('position_limit_mm'), 'mm')})")
    tw = summary.get('twist_error')
    if tw and tw.get('linear_mm_s'):
        for key, label, unit in (('linear_mm_s', 'twist linear', 'mm/s'),
                                 ('angular_rad_s', 'twist angular', 'rad/s')):
            st = tw[key]
            lines.append(f"{label:<26}{f(st['mean'], unit):>16}{f(st['rms'], unit):>16}"
                         f"{f(st['max'], unit):>16}")
    if summary.get('dynamics_model'):
        lines.append(f"dynamics model (fk_node): {summary['dynamics_model']}")
    reg = summary.get('registration') or {}
    if reg.get('estimated'):
        lines.append(f"registration estimated on {reg.get('fit_samples')} samples, errors above "
                     f"on the {summary['samples']} after them"
                     + (f": {reg['error']}" if reg.get('error') else ''))
        for key in ('base_from_tracker', 'target_offset', 'clock_offset_s', 'clock_drift_ppm'):
            v = reg[key]
            std = v['std']
            if std is None:
                continue
            vals = np.atleast_1d(v['value'])
            stds = np.atleast_1d(np.array(std, dtype=float))
            lines.append(f'  {key}: ' + ', '.join(f'{a:.6g} +- {b:.2g}'
                                                  for a, b in zip(vals, stds)))
        lines.extend(f'  warning: {w}' for w in reg.get('warnings') or [])
    return lines


def write_report(report_dir: str | Path, s: Samples, summary: dict,
                 extra_figures: Sequence = ()) -> dict:
    """
    Write summary.json, samples.csv and the figures; returns {kind: path}.

    ``extra_figures``: paths (or names in ``report_dir``) of figures written before
    (covariance, registration, twist): listed with the others.
    """
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    paths: dict = {}
    paths['samples_csv'] = write_csv(report_dir / 'samples.csv', s)
    paths['figures'] = write_figures(report_dir, s) if s.n else []
    paths['figures'] += [report_dir / Path(p).name for p in extra_figures if p]
    summary = dict(summary)
    summary['files'] = {'samples_csv': 'samples.csv',
                        'figures': [p.name for p in paths['figures']]}
    p = report_dir / 'summary.json'
    tmp = p.with_suffix('.json.part')
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + '\n')
    tmp.replace(p)
    paths['summary_json'] = p
    return paths


# ---------------------------------------------------------------------------
# pairing by stamp (pure, used by compare_node)
class StampMatcher:
    """
    Pair two streams by time stamp within a tolerance (ns).

    ``add_a`` / ``add_b`` return the matched (a, b) payload pair or None when the
    item waits for its partner (closest pending stamp within the tolerance;
    equal stamps pair first-in first-out, so a replay loop repeating stamps
    still pairs). Left-over items are the unmatched ones: nothing is dropped.
    """

    def __init__(self, tolerance_ns: int):
        self.tol = max(0, int(tolerance_ns))
        self._keys = ([], [])                 # sorted pending stamps of a and b
        self._items = ({}, {})                # stamp -> list of payloads

    def _add(self, side: int, stamp: int, payload):
        other = 1 - side
        keys, items = self._keys[other], self._items[other]
        i = bisect.bisect_left(keys, stamp - self.tol)
        best = None
        while i < len(keys) and keys[i] <= stamp + self.tol:
            if best is None or abs(keys[i] - stamp) < abs(keys[best] - stamp):
                best = i
            i += 1
        if best is None:
            k = self._keys[side]
            lst = self._items[side].setdefault(stamp, [])
            if not lst:
                bisect.insort(k, stamp)
            lst.append(payload)
            return None
        key = keys[best]
        lst = items[key]
        partner = lst.pop(0)
        if not lst:
            del items[key]
            keys.pop(best)
        return (payload, partner) if side == 0 else (partner, payload)

    def add_a(self, stamp: int, payload):
        return self._add(0, int(stamp), payload)

    def add_b(self, stamp: int, payload):
        return self._add(1, int(stamp), payload)

    def pending(self, side: int) -> list:
        return [p for k in self._keys[side] for p in self._items[side][k]]

    @property
    def unmatched_a(self) -> int:
        return sum(len(v) for v in self._items[0].values())

    @property
    def unmatched_b(self) -> int:
        return sum(len(v) for v in self._items[1].values())


def tensions_by_name(names: Sequence[str], values: Sequence[float],
                     cable_names: Sequence[str]) -> np.ndarray:
    """Values ordered as ``cable_names`` (NaN for a cable that is missing)."""
    d = dict(zip(names, values))
    return np.array([float(d.get(n, np.nan)) for n in cable_names])


# ---------------------------------------------------------------------------
# covariance scoring (platform_pose_with_covariance, issue 11)
def write_covariance_figure(report_dir: str | Path, stamps, est_poses, true_poses,
                            covariances, filename: str = 'covariance_nees.png') -> Path | None:
    """
    Write the NEES figure: per-sample NEES (6-DOF, position) and the sigma-ellipsoid fractions.

    Inputs as :func:`cdpr_fk.uncertainty.covariance_summary` with ``stamps``
    (N,) s. Returns the path, or None without samples.
    """
    from scipy.stats import chi2

    from .uncertainty import CHI2_3_INSIDE, nees_scores, pose_errors
    if len(stamps) == 0:
        return None
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    scores = nees_scores(pose_errors(est_poses, true_poses), covariances)
    if scores['samples'] == 0:
        return None
    per = scores['per_sample']
    good = np.isfinite(np.asarray(est_poses, float)).all(axis=1)
    t = np.asarray(stamps, float)
    t = (t - t[0])[good] if len(t) else t
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.6), gridspec_kw={'width_ratios': [2, 2, 1]})
    for ax, key, title in ((axs[0], 'nees_6dof', '6-DOF NEES (pseudo-inverse)'),
                           (axs[1], 'nees_position', 'position NEES (3 DOF)')):
        dof = per['rank'] if key == 'nees_6dof' else np.full(len(per[key]), 3)
        ax.semilogy(t[:len(per[key])], np.maximum(per[key], 1e-6), '.', ms=2, alpha=0.5,
                    label='per sample')
        k = int(np.round(np.median(dof)))
        ax.axhline(scores[key]['mean'], color='k', lw=1.2,
                   label=f"mean {scores[key]['mean']:.2f}")
        ax.axhline(k, color='g', ls='--', lw=1.0, label=f'expected {k}')
        ax.axhline(chi2.ppf(0.975, k), color='r', ls=':', lw=1.0, label='97.5 % of chi2')
        ax.set_xlabel('time (s)')
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc='upper right')
    inside = scores['position_inside_sigma']
    labels = list(inside)
    got = [100 * (inside[k]['fraction'] or 0.0) for k in labels]
    want = [100 * CHI2_3_INSIDE[int(k[0])] for k in labels]
    x = np.arange(len(labels))
    axs[2].bar(x - 0.2, got, 0.4, label='observed')
    axs[2].bar(x + 0.2, want, 0.4, label='chi2(3)')
    axs[2].set_xticks(x, [k.replace('_', ' ') for k in labels])
    axs[2].set_ylabel('position errors inside (%)')
    axs[2].set_ylim(0, 105)
    axs[2].legend(fontsize=7, loc='upper left')
    axs[2].grid(True, alpha=0.3, axis='y')
    p = Path(report_dir) / filename
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


# ---------------------------------------------------------------------------
# lab ground truth and twist figures
def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def write_registration_figure(report_dir: str | Path, stamps, errors_mm, fit_rows, outliers,
                              title: str = '', filename: str = 'registration_residuals.png'
                              ) -> Path | None:
    """
    Position error norm (mm, log scale) along time: fit half, scored half, outliers.

    ``stamps`` (N,) s, ``errors_mm`` (N,), masks ``fit_rows`` and ``outliers`` (N,) of
    the matched samples. None without samples.
    """
    t = np.asarray(stamps, dtype=float)
    if t.size == 0:
        return None
    plt = _pyplot()
    e = np.maximum(np.asarray(errors_mm, dtype=float), 1e-6)
    fit, out = np.asarray(fit_rows, bool), np.asarray(outliers, bool)
    t = t - t[0]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.semilogy(t[fit & ~out], e[fit & ~out], '.', ms=2, color='0.6', label='fit (first half)')
    ax.semilogy(t[~fit & ~out], e[~fit & ~out], '.', ms=2, label='scored (second half)')
    if out.any():
        ax.semilogy(t[out], e[out], 'rx', ms=5, label=f'outliers, rejected ({int(out.sum())})')
    ax.set_xlabel('time (s)')
    ax.set_ylabel('|position error| (mm)')
    ax.set_title(title or 'Position error after registration')
    ax.grid(True, alpha=0.3, which='both')
    ax.legend(loc='center right', fontsize=8, framealpha=0.9)
    p = Path(report_dir) / filename
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def write_twist_figure(report_dir: str | Path, stamps, est_twists, true_twists,
                       filename: str = 'twist_error.png') -> Path | None:
    """Twist error norms along time: linear (mm/s) and angular (rad/s); None without samples."""
    t = np.asarray(stamps, dtype=float)
    if t.size == 0:
        return None
    plt = _pyplot()
    d = np.asarray(est_twists, float) - np.asarray(true_twists, float)
    t = t - t[0]
    fig, axs = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
    axs[0].plot(t, np.linalg.norm(d[:, :3], axis=1) * 1e3, lw=0.8)
    axs[0].set_ylabel('|v error| (mm/s)')
    axs[1].plot(t, np.linalg.norm(d[:, 3:], axis=1), lw=0.8)
    axs[1].set_ylabel('|w error| (rad/s)')
    axs[1].set_xlabel('time (s)')
    axs[0].set_title('Twist error (platform_odometry - /laser_tracker/twist), base frame')
    for ax in axs:
        ax.grid(True, alpha=0.3)
    p = Path(report_dir) / filename
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
