"""
Calibration: identify a robot's parameters from encoders and a laser tracker, load cells, IMU.

Weighted nonlinear least squares over the parameters theta (P,) and, per
sample k, the pose s_k (6,) and tensions t_k (m,). Residuals, each divided by
its standard deviation (:mod:`cdpr_fk.calibration_models`): the model's m+6
equilibrium equations; the tracker (position, and orientation for a 6-DOF
tracker, with a Huber loss against outliers); the load cells through their
gains and offsets; the direction of gravity seen by an IMU / inclinometer;
and priors ``(theta - theta_nominal) / prior_std``, so that what the data
cannot see stays nominal. Without a tracker the same problem self-calibrates
from the redundancy of the other sensors.

The Jacobian is block sparse: each sample's rows depend on its own 6+m
unknowns and on theta. Levenberg-Marquardt steps eliminate the per-sample
unknowns (Schur complement, batched (6+m)x(6+m) solves) and solve the P x P
reduced system; the covariance of theta is the inverse of that reduced
matrix at the solution (with the priors). The fit quality is chi-square per
degree of freedom (:attr:`CalibrationResult.chi_square_per_dof`). A fit that
cannot start, cannot leave the nominal values or diverges raises
:class:`CalibrationError`. Data handling lives in
:mod:`cdpr_fk.calibration_data`, the identifiability analysis and FK errors in
:mod:`cdpr_fk.calibration_report`. Nothing here imports ROS.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
from typing import Callable, Sequence

import numpy as np

from .calibration_data import (  # noqa: F401 - the public API of the calibration
    average_holds, count_distinct_poses, drop_non_finite, find_holds, Measurements)
from .calibration_lab import (  # noqa: F401
    detect_position_only, lab_result, lab_start, LabTracker)
from .calibration_models import sensor_blocks
from .calibration_report import (  # noqa: F401
    fit_residuals, fk_errors, FKErrors, gauge_directions, gauge_report,
    unidentifiable_combinations)
from .calibration_states import start_without_tracker, unstable_samples
from .kinetostatics import KinetostaticModel
from .parameters import DEFAULT_KINDS, parameter_names, ParameterSet, PULLEY_KINDS
from .registration import matrices_to_quaternions, orientation_status, platform_rotations
from .robot import Robot
from .sensors import tensions_from_load_cells
from .solvers import cold_start, initial_tensions, newton_solve


class CalibrationError(ValueError):
    """Data that cannot calibrate the robot, or a fit that failed; one line, says why."""


@dataclass
class NoiseModel:
    """
    Standard deviations of the measurements (the weights of the fit).

    Defaults: encoder = quantum / sqrt(12) of a 16384-count encoder on a
    0.04 m drum (15.3 um quantum); tracker = Leica AT901 (15 um + 6 um/m of
    distance from ``tracker_position``, 0.01 deg); load cells 1 N (FUTEK in
    our simulations); IMU / inclinometer 0.01 deg per tilt axis; the statics
    nearly hard (1 mN, 0.1 mN m).
    """

    encoder_std: float = 2 * math.pi * 0.04 / 16384 / math.sqrt(12)   # m
    tracker_std: float = 15e-6                 # m
    tracker_std_per_m: float = 6e-6            # m per m of distance
    tracker_position: tuple = (1.5, -1.5, 0.0)  # m, base frame
    tracker_angle_std: float = math.radians(0.01)  # rad
    load_cell_std: float = 1.0                 # N
    imu_std: float = math.radians(0.01)        # rad, per tilt axis
    force_std: float = 1e-3                    # N
    torque_std: float = 1e-4                   # N m
    huber: float = 3.0                         # tracker residual norm (in std) where Huber starts

    def __post_init__(self):
        for name in ('encoder_std', 'tracker_angle_std', 'load_cell_std', 'imu_std',
                     'force_std', 'torque_std', 'huber'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise CalibrationError(f'{name} must be a positive number, got {value}')
        if not (self.tracker_std > 0 and self.tracker_std_per_m >= 0):
            raise CalibrationError('tracker_std must be positive and tracker_std_per_m >= 0')


@dataclass
class CalibrationResult:
    """What :func:`calibrate` found (see the attributes' comments for units)."""

    robot: Robot                  # the calibrated robot
    names: list
    nominal: np.ndarray           # theta of the nominal robot (P,)
    fitted: np.ndarray            # theta fitted (P,)
    std: np.ndarray               # posterior std (P,), scaled as covariance_scale says
    prior_std: np.ndarray         # (P,)
    covariance: np.ndarray        # (P, P)
    poses: np.ndarray             # fitted per-sample poses (N, 6)
    tensions: np.ndarray          # fitted per-sample tensions (N, m)
    iterations: int
    cost_initial: float
    cost_final: float             # chi-square: sum of squared normalized residuals (priors in)
    unidentifiable: list = field(default_factory=list)
    residuals: dict = field(default_factory=dict)
    samples: int = 0
    tracker_weights: np.ndarray | None = None
    residual_count: int = 0       # normalized residuals in the cost (measured rows + priors)
    unknown_count: int = 0        # unknowns: N (6 + m) states + P parameters
    dropped: dict = field(default_factory=dict)   # kind -> non-finite values left out
    notes: list = field(default_factory=list)     # what the data made the fit decide
    covariance_scale: float = 1.0  # factor applied to the covariance (chi2: chi2 per dof)
    measurements: Measurements | None = None      # the samples fitted (after cleaning)
    registration: dict | None = None  # a lab tracker's: calibration_lab.lab_result
    gauge: list = field(default_factory=list)      # calibration_report.gauge_report

    @property
    def degrees_of_freedom(self) -> int:
        """Residuals minus unknowns (per-sample states included)."""
        return self.residual_count - self.unknown_count

    @property
    def chi_square_per_dof(self) -> float:
        """Chi-square per degree of freedom: about 1 when the noise model fits the data."""
        return self.cost_final / max(self.degrees_of_freedom, 1)


def default_parameter_names(robot: Robot, with_load_cells: bool, with_imu: bool = False,
                            with_tracker: bool = True) -> list[str]:
    """
    Return the default parameter set for the data at hand.

    With a tracker: exit/anchor points, offsets, gains, centre of mass,
    stiffness, pulley radius and axis (robots with pulleys), mass with load
    cells. Without a tracker (self-calibration): the same with the mass, plus
    the load cells' gains and offsets and the IMU mount for the sensors present
    (what the data cannot separate is left to the priors and reported).
    """
    kinds = DEFAULT_KINDS + (PULLEY_KINDS if robot.has_pulleys else ())
    if with_load_cells or not with_tracker:
        kinds += ('mass',)
    if not with_tracker:
        kinds += (('load_cell_gain', 'load_cell_offset') if with_load_cells else ()) + (
            ('imu_orientation',) if with_imu and robot.imu is not None else ())
    return parameter_names(robot, kinds)


class _Problem:
    """Residual blocks, their normal equations and the Schur-complement LM step."""

    def __init__(self, pset: ParameterSet, meas: Measurements, noise: NoiseModel,
                 prior_std: np.ndarray, theta0: np.ndarray, use_tracker: bool = True,
                 lab=None):
        self.pset, self.meas, self.noise = pset, meas, noise
        self.prior_std, self.theta0 = prior_std, theta0
        self.m = pset.reference.num_cables
        self.blocks = sensor_blocks(pset, meas, noise, use_tracker=use_tracker, lab=lab)
        self.tracker = next((b for b in self.blocks if b.name == 'tracker'), None)

    def evaluate(self, theta, X, want_jacobian=True, want_parameters=True):
        """
        Whitened residuals r (N, K), priors rp (P,), state Jacobian A (N, K, 6+m), and B.

        B, the parameter Jacobian, is a list of row blocks ``(first_row, array (N, k,
        P))``: only the blocks where a parameter enters (:meth:`dense_parameters` joins them).
        """
        robot = self.pset.robot(theta[:len(self.pset)])
        parts = [b.evaluate(theta, robot, X, want_jacobian, want_parameters)
                 for b in self.blocks]
        r = np.concatenate([p[0] for p in parts], axis=1)
        rp = (theta - self.theta0) / self.prior_std
        if not want_jacobian:
            return r, rp, None, None
        A = np.concatenate([p[1] for p in parts], axis=1)
        B = None
        if want_parameters:
            B, row = [], 0
            for p in parts:
                if p[2] is not None and np.any(p[2]):
                    block = p[2]
                    if block.shape[2] < len(theta):   # robot columns only: pad
                        block = np.concatenate([block, np.zeros(
                            block.shape[:2] + (len(theta) - block.shape[2],))], axis=2)
                    B.append((row, block))
                row += p[0].shape[1]
        return r, rp, A, B

    @staticmethod
    def dense_parameters(B, shape) -> np.ndarray:
        """Return the row blocks of :meth:`evaluate`'s B as one array (N, K, P)."""
        out = np.zeros(shape)
        for row, block in B:
            out[:, row:row + block.shape[1]] = block
        return out

    def cost(self, theta, X) -> float:
        r, rp, _, _ = self.evaluate(theta, X, want_jacobian=False)
        return float(np.sum(r * r) + rp @ rp)

    def used_rows(self) -> int:
        """Measured residual rows plus the P prior rows."""
        return sum(b.used_rows() for b in self.blocks) + len(self.theta0)

    def unknowns(self) -> int:
        return len(self.meas) * (6 + self.m) + len(self.theta0)

    def non_finite(self, theta, X) -> str:
        """Say which residuals are not finite (for the error message)."""
        robot = self.pset.robot(theta[:len(self.pset)])
        for b in self.blocks:
            r = b.evaluate(theta, robot, X, False, False)[0]
            bad = ~np.isfinite(r).all(axis=1)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                return (f'the {b.name} residuals are not finite at {int(bad.sum())} of '
                        f'{len(bad)} samples (first at stamp {self.meas.stamps[k]:.6f} s)')
        return 'the prior residuals are not finite'

    def refine_states(self, theta, X, cost=None, steps=3):
        """
        Gauss-Newton steps on the per-sample states only (theta fixed): back onto the statics.

        The nearly hard wrench rows make the joint steps follow a curved valley; re-solving
        each sample's small block after a joint step keeps the iterations few. With theta
        fixed the samples are independent: each takes its step where it lowers its own cost.
        """
        r, rp, A, _ = self.evaluate(theta, X, want_parameters=False)
        per_sample = np.sum(r * r, axis=1)
        idx = np.arange(A.shape[2])
        for _ in range(steps):
            Hxx = A.transpose(0, 2, 1) @ A
            Hxx[:, idx, idx] += 1e-12
            gx = (A.transpose(0, 2, 1) @ r[..., None])[..., 0]
            dX = -np.linalg.solve(Hxx, gx[..., None])[..., 0]
            r_new = self.evaluate(theta, X + dX, want_jacobian=False)[0]
            with np.errstate(invalid='ignore'):
                new = np.sum(r_new * r_new, axis=1)
                better = new < per_sample
            if not better.any():
                break
            X = np.where(better[:, None], X + dX, X)
            per_sample = np.where(better, new, per_sample)
            if _ < steps - 1:
                r, rp, A, _unused = self.evaluate(theta, X, want_parameters=False)
        return X, float(per_sample.sum() + rp @ rp)

    def normal_blocks(self, r, rp, A, B):
        At = A.transpose(0, 2, 1)
        Hxx = At @ A
        gx = (At @ r[..., None])[..., 0]
        P = len(self.theta0)
        Hxt = np.zeros((len(r), A.shape[2], P))
        Htt = np.diag(1.0 / self.prior_std**2)
        gt = rp / self.prior_std
        for row, block in B:
            rows = slice(row, row + block.shape[1])
            Hxt += At[:, :, rows] @ block
            Bf = block.reshape(-1, P)
            Htt = Htt + Bf.T @ Bf
            gt = gt + Bf.T @ r[:, rows].reshape(-1)
        return Hxx, Hxt, Htt, gx, gt

    @staticmethod
    def reduced(Hxx, Hxt, Htt, gx, gt, lam, lam_states=0.0):
        """Schur complement on theta with LM damping ``lam`` on theta (and ``lam_states`` on X)."""
        nx = Hxx.shape[1]
        idx = np.arange(nx)
        Hd = Hxx.copy()
        Hd[:, idx, idx] *= 1.0 + lam_states
        Hd[:, idx, idx] += 1e-12
        Hinv = np.linalg.inv(Hd)
        Y = Hinv @ Hxt                                  # (N, nx, P)
        P = Htt.shape[0]
        S = Htt.copy()
        S[np.arange(P), np.arange(P)] *= 1.0 + lam
        S -= Hxt.reshape(-1, P).T @ Y.reshape(-1, P)
        hg = (Hinv @ gx[..., None])[..., 0]
        rhs = gt - Hxt.reshape(-1, P).T @ hg.reshape(-1)
        return S, rhs, Hinv, hg, Y


def initial_states(robot: Robot, meas: Measurements) -> np.ndarray:
    """
    Per-sample [pose, tensions] (N, 6+m) to start the fit from.

    With a tracker: position from the tracker; orientation from the tracker,
    or where it has none by Newton FK with ``robot`` from the tracker
    position. Without a tracker: FK with ``robot`` from the encoders (cold
    start). Tensions from the load cells (through their gains and offsets), else
    from the statics at that pose.
    """
    model = KinetostaticModel(robot)
    m = robot.num_cables
    X = np.full((len(meas), 6 + m), np.nan)
    for k in range(len(meas)):
        wrench = None if meas.wrenches is None else meas.wrenches[k]
        la = robot.undeformed_lengths_from_positions(meas.positions[k])
        if not meas.has_tracker:
            result = cold_start(model, la, wrench)
            X[k, :6], X[k, 6:] = result.pose, result.tensions
            continue
        pose = meas.tracker_poses[k].copy()
        if not np.isfinite(pose[3:]).all():
            pose[3:] = 0.0
            y, _, _ = newton_solve(model, la, wrench, pose, initial_tensions(model, pose, wrench))
            pose[3:] = y[3:6] if np.isfinite(y).all() else 0.0
        X[k, :6] = pose
        cells = None if meas.tensions is None else tensions_from_load_cells(
            meas.tensions[k], robot.load_cell_gain, robot.load_cell_offset)
        X[k, 6:] = (cells if cells is not None and np.isfinite(cells).all()
                    else initial_tensions(model, pose, wrench))
    return X


def _check_data(nominal: Robot, meas: Measurements, pset: ParameterSet, tracker_dof: int):
    """Raise CalibrationError for data that cannot identify ``pset``; returns None."""
    P = len(pset)
    if meas.has_tracker:
        needed = math.ceil(P / tracker_dof) + 1
        finite = np.isfinite(meas.tracker_poses[:, :3]).all(axis=1)
        distinct = count_distinct_poses(meas.tracker_poses[finite, :3], stop_at=needed)
        what = f'distinct tracker poses (10 mm apart) are too few for {P} parameters with a ' \
               f'{tracker_dof}-DOF tracker'
    else:
        dof = (nominal.num_cables if meas.tensions is not None else 0) + (
            2 if meas.imu is not None else 0)
        needed = math.ceil(P / dof) + 1
        lengths = nominal.undeformed_lengths_from_positions(meas.positions)
        distinct = count_distinct_poses(lengths, stop_at=needed)
        what = f'distinct encoder configurations (10 mm apart) are too few for {P} parameters ' \
               f'from {dof} redundant sensor values per sample'
    if distinct < needed:
        raise CalibrationError(f'{distinct} {what}: at least {needed} are needed')


def _prepare(nominal: Robot, meas: Measurements, use_tracker: bool, notes: list,
             lab) -> Measurements:
    """Clean the samples, choose the sensors, detect a placeholder-quaternion tracker."""
    if not use_tracker:
        meas = dataclasses.replace(meas, tracker_poses=None)
    meas = drop_non_finite(meas, require_tracker=lab is None)
    if meas.has_tracker and (len(meas) == 0 or not np.isfinite(meas.tracker_poses[:, :3]).any()):
        raise CalibrationError('no laser-tracker poses paired with encoder readings')
    if len(meas) == 0:
        raise CalibrationError('no sample with finite encoder positions')
    if not meas.has_tracker and meas.tensions is None and meas.imu is None:
        raise CalibrationError('without a tracker, load cells or an IMU are needed '
                               '(none in the data)')
    if lab is None and meas.six_dof:
        # every orientation the same (e.g. identity) while the platform turns: position-only
        pos_only = dataclasses.replace(meas, tracker_poses=meas.tracker_poses.copy())
        pos_only.tracker_poses[:, 3:] = np.nan
        finite = np.isfinite(meas.tracker_poses[:, 3:]).all(axis=1)
        quaternions = np.zeros((len(meas), 4))
        quaternions[finite] = matrices_to_quaternions(platform_rotations(
            meas.tracker_poses[finite, 3:]))
        status = orientation_status(quaternions, initial_states(nominal, pos_only)[:, 3:6]
                                    if np.ptp(quaternions[finite], axis=0).max() <= 1e-12
                                    else None)
        if status.position_only:
            notes.append(f'tracker: {status.reason}')
            meas = pos_only
    return meas


def calibrate(nominal: Robot, meas: Measurements, names: Sequence[str] | None = None,
              noise: NoiseModel | None = None, prior_overrides: dict | None = None,
              max_iterations: int = 100, tolerance: float = 1e-10,
              progress: Callable[[int, int, float], None] | None = None,
              use_tracker: bool = True, covariance_scale: str = 'none',
              divergence_limit: float = 50.0, lab=None) -> CalibrationResult:
    """
    Fit the parameters ``names`` of ``nominal`` to ``meas``.

    Parameters
    ----------
    nominal : Robot
        The prior (nominal) robot; parameters not in ``names`` keep its values.
    meas : Measurements
        Paired samples; non-finite values are dropped and counted
        (:func:`cdpr_fk.calibration_data.drop_non_finite`).
    names : list of str or None
        Parameters to identify (default :func:`default_parameter_names`).
    noise : NoiseModel or None
        Standard deviations of the measurements (default :class:`NoiseModel`).
    prior_overrides : dict or None
        Kind -> prior std (see :func:`cdpr_fk.parameters.ParameterSet.prior_std`).
    max_iterations : int
        Levenberg-Marquardt iterations in all (over the Huber reweightings).
    tolerance : float
        Relative cost decrease below which an iteration counts as converged.
    progress : callable or None
        ``progress(iteration, max_iterations, cost)`` after every iteration.
    use_tracker : bool
        False: ignore the tracker and self-calibrate from the other sensors.
    covariance_scale : str
        ``'none'``, or ``'chi2'``: scale the covariance by chi-square per dof.
    divergence_limit : float
        A parameter that moves more than this many prior std has diverged.
    lab : LabTracker or None
        The tracker is a lab's (:mod:`cdpr_fk.calibration_lab`): its readings in
        its own frame and clock, its registration given or estimated with the
        robot; ``meas.tracker_poses`` then hold its readings at the encoder
        stamps (tracker frame; for the data checks and holds only).

    Raises
    ------
    CalibrationError
        No usable samples, too few distinct poses, a fit that cannot start,
        cannot leave the nominal values, does not converge or diverges.

    """
    noise = noise or NoiseModel()
    if covariance_scale not in ('none', 'chi2'):
        raise CalibrationError(f'covariance_scale must be none or chi2, got {covariance_scale!r}')
    notes = []
    meas = _prepare(nominal, meas, use_tracker, notes, lab)
    if names is None:
        names = default_parameter_names(nominal, meas.tensions is not None, meas.imu is not None,
                                        meas.has_tracker)
    pset = ParameterSet(nominal, names)
    if lab is not None:
        lab = detect_position_only(nominal, meas, lab, notes)
    _check_data(nominal, meas, pset, 6 if (meas.six_dof if lab is None
                                           else not lab.position_only) else 3)
    theta0 = pset.vector(nominal)
    prior_std = pset.prior_std(prior_overrides)
    if lab is not None:
        lab, X, theta0 = lab_start(nominal, meas, lab, noise, notes, theta0)
        prior_std = np.concatenate([prior_std, lab.prior_std()])
    else:
        X = (initial_states(nominal, meas) if meas.has_tracker
             else start_without_tracker(pset, meas, noise))
    prob = _Problem(pset, meas, noise, prior_std, theta0, lab=lab)
    theta = theta0.copy()
    if lab is not None:      # gross outliers of the start out before the first step
        prob.tracker.weights = prob.tracker.huber_weights(X, noise.huber, theta)
    cost = prob.cost(theta, X)
    if not np.isfinite(cost):
        raise CalibrationError('the fit cannot start from the nominal robot: '
                               + prob.non_finite(theta, X))
    cost0 = cost
    X, cost = prob.refine_states(theta, X, steps=10)   # best states of the nominal robot
    theta, X, cost, iteration, accepted, predicted = _levenberg_marquardt(
        prob, theta, X, cost, max_iterations, tolerance, progress, cost0)
    if accepted == 0 and predicted > max(1e-6 * cost, 1.0):
        raise CalibrationError(
            f'the fit cannot leave the nominal values: no step lowers the cost {cost:.6g} '
            f'although the linearized model predicts a decrease of {predicted:.3g} '
            '(data inconsistent with the model)')
    _check_divergence(pset, theta, theta0, prior_std, X, divergence_limit)
    P = len(pset)
    unstable = unstable_samples(pset.robot(theta[:P]), meas, X)
    if len(unstable):
        raise CalibrationError(
            f'the fitted states are not stable equilibria at {len(unstable)} of {len(X)} '
            f'samples (first at stamp {meas.stamps[unstable[0]]:.6f} s): a wrong branch')
    r, rp, A, B = prob.evaluate(theta, X)
    Hxx, Hxt, Htt, gx, gt = prob.normal_blocks(r, rp, A, B)
    S = prob.reduced(Hxx, Hxt, Htt, gx, gt, 0.0)[0]
    full_cov = np.linalg.inv(0.5 * (S + S.T))
    cov = full_cov[:P, :P]
    result = CalibrationResult(
        robot=dataclasses.replace(pset.robot(theta[:P]), source='<calibrated>'),
        names=list(names), nominal=theta0[:P], fitted=theta[:P], std=np.zeros(P),
        prior_std=prior_std[:P], covariance=cov, poses=X[:, :6].copy(),
        tensions=X[:, 6:].copy(), iterations=iteration, cost_initial=cost0, cost_final=cost,
        unidentifiable=unidentifiable_combinations(
            S, prior_std, list(names) + ([] if lab is None else lab.names)),
        samples=len(meas), tracker_weights=None if prob.tracker is None
        else prob.tracker.weights.copy(), residual_count=prob.used_rows(),
        unknown_count=prob.unknowns(), dropped=dict(meas.dropped), notes=notes,
        measurements=meas)
    if covariance_scale == 'chi2':
        result.covariance_scale = result.chi_square_per_dof
        result.covariance = cov * result.covariance_scale
    result.std = np.sqrt(np.clip(np.diag(result.covariance), 0.0, None))
    if lab is not None:
        result.registration = lab_result(prob, lab, theta, X, full_cov * result.covariance_scale,
                                         P)
    result.gauge = gauge_report(result.covariance, result.prior_std,
                                gauge_directions(names, nominal))
    return result


def _levenberg_marquardt(prob: _Problem, theta, X, cost, max_iterations, tolerance, progress,
                         cost0):
    """
    LM iterations with Huber reweighting; returns (theta, X, cost, iterations, steps, predicted).

    ``predicted``: the decrease of the cost that the first undamped Gauss-Newton
    step promised (a fit that takes no step although this is large cannot leave
    the nominal values). Raises CalibrationError when it does not converge.
    """
    lam = 1e-3
    iteration = accepted = 0
    predicted = 0.0
    converged = False
    for reweight in range(8):
        inner_converged = False
        # with a tracker the first rounds only get near (10 iterations at most) before its
        # weights are updated: gross outliers go before they pull the fit far
        early = reweight < 2 and prob.tracker is not None
        round_tolerance = max(tolerance, 1e-5) if early else tolerance
        round_end = iteration + 10 if early else max_iterations
        while iteration < min(max_iterations, round_end):
            iteration += 1
            r, rp, A, B = prob.evaluate(theta, X)
            Hxx, Hxt, Htt, gx, gt = prob.normal_blocks(r, rp, A, B)
            if iteration == 1:
                S0, rhs0 = prob.reduced(Hxx, Hxt, Htt, gx, gt, 0.0)[:2]
                with np.errstate(all='ignore'):
                    predicted = float(rhs0 @ np.linalg.lstsq(S0, rhs0, rcond=None)[0])
            improved = False
            for _ in range(12):
                S, rhs, Hinv, hg, Y = prob.reduced(Hxx, Hxt, Htt, gx, gt, lam)
                try:
                    dtheta = -np.linalg.solve(S, rhs)
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
                # the states of the trial back onto the statics before it is judged: the
                # linear state update leaves the nearly hard wrench rows' curved valley
                X_trial, new_cost = prob.refine_states(theta + dtheta, X - (hg + Y @ dtheta),
                                                       steps=2)
                if np.isfinite(new_cost) and new_cost < cost:
                    improved = True
                    break
                lam *= 5.0
            if progress is not None:
                progress(iteration, max_iterations, cost)
            if not improved:
                inner_converged = True   # no descent left at any damping: a minimum
                break
            accepted += 1
            prev_cost = cost
            theta, X, cost = theta + dtheta, X_trial, new_cost
            decrease = (prev_cost - cost) / max(prev_cost, 1e-300)
            lam = max(lam / 10.0, 1e-12)
            if decrease < round_tolerance or np.max(np.abs(dtheta) / prob.prior_std) < 1e-7:
                inner_converged = True
                break
        if iteration >= max_iterations and not inner_converged:
            break
        if prob.tracker is None:
            converged = inner_converged
            break
        weights = prob.tracker.huber_weights(X, prob.noise.huber, theta)
        if np.max(np.abs(weights - prob.tracker.weights)) < 1e-3:
            if inner_converged and not early:
                converged = True
                break
            continue
        prob.tracker.weights = weights
        cost = prob.cost(theta, X)
    if not converged:
        raise CalibrationError(f'the fit did not converge in {max_iterations} iterations '
                               f'(cost {cost:.4g}, started at {cost0:.4g})')
    return theta, X, cost, iteration, accepted, predicted


def _check_divergence(pset: ParameterSet, theta, theta0, prior_std, X, limit: float):
    """Raise CalibrationError if a parameter ran away or the fitted states lost taut cables."""
    P = len(pset)
    z = np.abs(theta[:P] - theta0[:P]) / prior_std[:P]
    j = int(np.argmax(z))
    if not np.isfinite(theta).all() or z[j] > limit:
        raise CalibrationError(
            f'the fit diverged: {pset.names[j]} moved {z[j]:.3g} prior std from its nominal '
            f'value ({theta0[j]:.6g} -> {theta[j]:.6g}); the data do not fit this robot '
            '(wrong frame, cable order or units?)')
    m = pset.reference.num_cables
    slack = (X[:, 6:6 + m] <= 0.0).any(axis=1)
    if slack.any():
        raise CalibrationError(f'the fit diverged: the fitted states have a slack cable '
                               f'(tension <= 0) at {int(slack.sum())} of {len(X)} samples')
