"""
What a calibration can tell: identifiability of the parameters, residuals, FK errors.

* :func:`unidentifiable_combinations`: parameter combinations the data leave
  to the priors (eigen-analysis of the reduced information matrix);
* :func:`fit_residuals`: the sensors' residuals of the fitted per-sample states;
* :func:`fk_errors`: FK with a robot over a recording, against its tracker
  and load cells (the errors before and after a calibration);
* :func:`gauge_directions`, :func:`gauge_report`: the frames the data leave free
  (exit points and a tracker's frame; anchor points, centre of mass, target)
  and what fixes them.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from .calibration_data import Measurements, wrap_angle
from .kinetostatics import KinetostaticModel
from .report import summary_stat
from .robot import Robot
from .sensors import load_cell_reading
from .solvers import cold_start, NewtonSolver


def unidentifiable_combinations(S: np.ndarray, prior_std: np.ndarray, names: Sequence[str],
                                threshold: float = 1.0, top: int = 4) -> list[dict]:
    """
    Parameter combinations whose information comes mostly from the prior.

    With the parameters scaled by their prior std, the reduced information
    matrix is ``I + D``: D the data's share. Eigenvectors of ``D S D`` whose
    eigenvalue is below ``1 + threshold`` carry at most ``threshold`` times the
    prior's information. Each is named by its largest components.
    """
    Sn = S * prior_std[:, None] * prior_std[None, :]
    values, vectors = np.linalg.eigh(0.5 * (Sn + Sn.T))
    out = []
    for value, vec in zip(values, vectors.T):
        data_share = value - 1.0
        if data_share >= threshold:
            continue
        order = np.argsort(-np.abs(vec))[:top]
        comps = [{'parameter': names[j], 'weight': float(vec[j])} for j in order
                 if abs(vec[j]) >= 0.2]
        out.append({'data_information_over_prior': float(max(data_share, 0.0)),
                    'posterior_std_over_prior_std': float(1.0 / math.sqrt(max(value, 1e-300))),
                    'components': comps,
                    'description': ' '.join(f'{c["weight"]:+.2f} {c["parameter"]}'
                                            for c in comps)})
    return out


@dataclass
class FKErrors:
    """FK with one robot over a recording, against the tracker (and load cells)."""

    poses: np.ndarray             # FK poses (N, 6), NaN where no solution
    tensions: np.ndarray          # (N, m)
    position_error: np.ndarray    # (N,) m, |p_fk - p_tracker|
    orientation_error: np.ndarray  # (N, 3) rad, wrapped angle differences
    tension_error: np.ndarray | None  # (N, m) N
    failures: int

    def summary(self) -> dict:
        """Mean/rms/max in mm, deg, N (finite samples only)."""
        ori = np.degrees(self.orientation_error)
        return {
            'samples': int(len(self.position_error)),
            'fk_failures': int(self.failures),
            'position_error_mm': summary_stat(1e3 * self.position_error, rms=True),
            'orientation_error_deg': {ax: summary_stat(ori[:, j]) for j, ax in
                                      enumerate(('roll', 'pitch', 'yaw'))},
            'tension_error_N': (None if self.tension_error is None
                                else summary_stat(self.tension_error)),
        }


def fk_errors(robot: Robot, meas: Measurements, start_from_tracker: bool = True) -> FKErrors:
    """
    Run FK (warm-started Newton) with ``robot`` over ``meas``.

    The first sample, and any after a failed solve, starts from the tracker pose
    (as fk_node given ``initial_pose``), or with ``start_from_tracker=False``
    from a cold start. A sample with no acceptable solution (e.g. a cable
    that the robot model says is slack) is NaN and counted in ``failures``.
    Compares to the tracker (positions; orientations if 6-DOF) and the load
    cells (through the robot's load-cell gains and offsets).
    """
    model = KinetostaticModel(robot)
    solver = NewtonSolver(model)
    n, m = len(meas), robot.num_cables
    poses = np.full((n, 6), np.nan)
    tensions = np.full((n, m), np.nan)
    tracker = (meas.tracker_poses if meas.has_tracker else np.full((n, 6), np.nan))
    failures = 0
    for k in range(n):
        la = robot.undeformed_lengths_from_positions(meas.positions[k])
        wrench = None if meas.wrenches is None else meas.wrenches[k]
        result = None
        if solver.initialized:
            result = solver.solve(la, wrench)
        tracked = start_from_tracker and np.isfinite(tracker[k, :3]).all()
        if (result is None or not result.acceptable) and tracked:
            start = np.nan_to_num(tracker[k])   # position-only: level start
            result = solver.initialize(start, None, la, wrench)
        elif result is None or not result.acceptable:
            result = cold_start(model, la, wrench)
            if result.acceptable:
                solver.set_state((result.pose, result.tensions))
        if result.acceptable:
            poses[k], tensions[k] = result.pose, result.tensions
        else:
            failures += 1
    pos = np.linalg.norm(poses[:, :3] - tracker[:, :3], axis=1)
    ori = wrap_angle(poses[:, 3:] - tracker[:, 3:])
    ten = None if meas.tensions is None else (
        load_cell_reading(tensions, robot.load_cell_gain, robot.load_cell_offset) - meas.tensions)
    return FKErrors(poses, tensions, pos, ori, ten, failures)


class _UnitStd:
    """Unit standard deviations (the residual blocks then give raw differences)."""

    imu_std = 1.0


NOISE_FREE = _UnitStd()


def X_of(result) -> np.ndarray:
    """Return the fitted per-sample states [pose, tensions] (N, 6+m) of a calibration result."""
    return np.concatenate([result.poses, result.tensions], axis=1)


def fit_residuals(result, meas: Measurements | None = None) -> dict:
    """Tracker, load-cell and IMU residuals of the fitted per-sample states (mm, deg, N)."""
    meas = result.measurements if meas is None else meas
    robot = result.robot
    out = {}
    if meas.has_tracker:
        d = result.poses - meas.tracker_poses
        dist = np.linalg.norm(d[:, :3], axis=1)
        out['tracker_position_mm'] = {'rms': float(1e3 * np.sqrt(np.mean(dist**2))),
                                      'max': float(1e3 * np.max(dist))}
        if meas.six_dof:
            a = np.degrees(wrap_angle(d[:, 3:]))
            a = a[np.isfinite(a).all(axis=1)]
            out['tracker_orientation_deg'] = {'rms': float(np.sqrt(np.mean(a * a))),
                                              'max': float(np.max(np.abs(a)))}
    if meas.tensions is not None:
        t = (load_cell_reading(result.tensions, robot.load_cell_gain, robot.load_cell_offset)
             - meas.tensions)
        t = t[np.isfinite(t)]
        out['load_cells_N'] = {'rms': float(np.sqrt(np.mean(t * t))),
                               'max': float(np.max(np.abs(t)))}
    if meas.imu is not None and robot.imu is not None:
        from .calibration_models import ImuResiduals
        from .parameters import ParameterSet
        imu = ImuResiduals(ParameterSet(robot, []), meas, NOISE_FREE)
        e = np.degrees(np.einsum('nka,na->nk', imu.basis, imu.predicted(robot, X_of(result))
                                 - imu.values))[imu.mask > 0]
        out['imu_tilt_deg'] = {'rms': float(np.sqrt(np.mean(e * e))),
                               'max': float(np.max(np.abs(e)))}
    return out


def gauge_directions(names: Sequence[str], robot) -> dict:
    """
    Return where the fitted parameters put the base and the platform frames, as functionals.

    {label: (w (P,), unit)} over the robot parameters ``names``: the mean exit
    point (x, y, z, m) and the set's rotation about x, y, z (rad), where the
    exit points are free; the same of the anchor points where they are free.
    Moving the base frame moves every exit point (and a
    tracker's frame) together; moving the platform frame moves every anchor
    point (and the centre of mass, a target) together: if the data see neither
    (no tracker, or a tracker whose frame is estimated too), only the priors
    fix them, and :func:`gauge_report` says so.
    """
    index = {n: j for j, n in enumerate(names)}
    m = robot.num_cables
    out = {}

    def functional(entries, unit):
        w = np.zeros(len(names))
        for name, value in entries:
            if name not in index:
                return None
            w[index[name]] = value
        return w, unit

    axes = ('x', 'y', 'z')
    for kind, frame, points in (('exit_point', 'base', robot.exit_points),
                                ('anchor_point', 'platform', robot.anchor_points)):
        for axis in axes:
            f = functional([(f'cables.{c}.{kind}.{axis}', 1.0 / m) for c in robot.cable_names],
                           'm')
            if f is not None:
                out[f'{frame} frame translation {axis}'] = f
        # the least-squares rotation of the point set about each axis through the origin:
        # phi = sum_i (e x p_i) . dp_i / sum_i |e x p_i|^2
        for e, axis in zip(np.eye(3), axes):
            tangents = np.cross(e, points)
            norm = float(np.sum(tangents**2))
            f = functional([(f'cables.{c}.{kind}.{axes[k]}', tangents[i, k] / norm)
                            for i, c in enumerate(robot.cable_names) for k in range(3)
                            if tangents[i, k] != 0.0], 'rad')
            if f is not None and norm > 0:
                out[f'{frame} frame rotation about {axis}'] = f
    return out


def gauge_report(covariance: np.ndarray, prior_std: np.ndarray, directions: dict) -> list[dict]:
    """
    Return, for each frame functional, how well it is known and what fixes it.

    ``covariance`` (P, P) of the robot parameters, ``prior_std`` (P,),
    ``directions`` from :func:`gauge_directions`. For a functional w:
    ``posterior_std`` = sqrt(w^T C w) (its unit), ``prior_std`` =
    sqrt(sum w_i^2 prior_i^2), ``posterior_std_over_prior_std``, and
    ``data_over_prior`` = prior variance / posterior variance - 1 (the data's
    information on it in units of the priors'): < 1, the priors fix the frame
    (the data cannot); otherwise the data do.
    """
    out = []
    for label, (w, unit) in directions.items():
        prior_var = float(np.sum(w * w * prior_std**2))
        post_var = max(float(w @ covariance @ w), 1e-300)
        data = max(prior_var / post_var - 1.0, 0.0)
        priors = ('the exit-point priors' if label.startswith('base')
                  else 'the anchor-point priors')
        out.append({'direction': label, 'unit': unit, 'posterior_std': math.sqrt(post_var),
                    'prior_std': math.sqrt(prior_var), 'data_over_prior': data,
                    'posterior_std_over_prior_std': math.sqrt(post_var / prior_var),
                    'fixed_by': priors if data < 1.0 else 'the data'})
    return out
