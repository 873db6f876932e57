"""
Calibration: identify a robot's parameters from encoder, laser-tracker and load-cell data.

Weighted nonlinear least squares over the parameters theta (P,) and, per
sample k, the pose s_k (6,) and tensions t_k (m,). Residuals, each divided by
its standard deviation:

* the model's m+6 equilibrium residuals (:func:`cdpr_fk.parameters.model_terms`):
  lengths with the encoder std, force and torque rows with small stds (the
  statics hold nearly exactly);
* the tracker: position (3) and, for a 6-DOF tracker, the Euler angles (3),
  with a Huber loss (by iteratively reweighted least squares) against
  outliers;
* the load cells (m), if present;
* priors ``(theta - theta_nominal) / prior_std``, so that what the data
  cannot see stays nominal.

The Jacobian is block sparse: each sample's rows depend on its own 6+m
unknowns and on theta. Levenberg-Marquardt steps eliminate the per-sample
unknowns (Schur complement, batched 10x10 solves for m = 4) and solve the
P x P reduced system; the covariance of theta is the inverse of that reduced
matrix at the solution (with the priors). Nothing here imports ROS.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
from typing import Callable, Sequence

import numpy as np

from .kinetostatics import KinetostaticModel
from .parameters import (DEFAULT_KINDS, model_terms, parameter_names, ParameterSet)
from .robot import Robot
from .solvers import cold_start, initial_tensions, NewtonSolver


class CalibrationError(ValueError):
    """Data that cannot calibrate the robot, or a fit that failed; one line, says why."""


@dataclass
class Measurements:
    """
    Paired calibration samples (one per encoder reading or per averaged static hold).

    Attributes
    ----------
    positions : array (N, m)
        Encoder positions, units of ``length_per_unit``, robot cable order.
    tracker_poses : array (N, 6)
        Tracker pose [x, y, z, roll, pitch, yaw] (m, rad), base frame; NaN
        angles for a position-only tracker.
    tensions : array (N, m) or None
        Load-cell tensions, N.
    wrenches : array (N, 6) or None
        Recorded external wrench [N, N m], base frame; None: the robot's weight.
    counts : array (N,)
        Raw samples averaged into each sample (1 without hold averaging).
    stamps : array (N,)
        s.

    """

    positions: np.ndarray
    tracker_poses: np.ndarray
    tensions: np.ndarray | None = None
    wrenches: np.ndarray | None = None
    counts: np.ndarray | None = None
    stamps: np.ndarray | None = None

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=float)
        self.tracker_poses = np.asarray(self.tracker_poses, dtype=float)
        n = len(self.positions)
        if self.counts is None:
            self.counts = np.ones(n)
        if self.stamps is None:
            self.stamps = np.arange(n, dtype=float)

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def six_dof(self) -> bool:
        """Tell whether the tracker gives orientations."""
        return bool(np.isfinite(self.tracker_poses[:, 3:]).all())

    def subset(self, index) -> 'Measurements':
        """Return the samples ``index`` (array of indices or mask)."""
        def pick(a):
            return None if a is None else np.asarray(a)[index]
        return Measurements(self.positions[index], self.tracker_poses[index], pick(self.tensions),
                            pick(self.wrenches), pick(self.counts), pick(self.stamps))


@dataclass
class NoiseModel:
    """
    Standard deviations of the measurements (the weights of the fit).

    Defaults: encoder = quantum / sqrt(12) of a 16384-count encoder on a
    0.04 m drum (15.3 um quantum); tracker = Leica AT901 (15 um + 6 um/m of
    distance from ``tracker_position``, 0.01 deg); load cells 1 N (FUTEK in
    our simulations); the statics nearly hard (1 mN, 0.1 mN m).
    """

    encoder_std: float = 2 * math.pi * 0.04 / 16384 / math.sqrt(12)   # m
    tracker_std: float = 15e-6                 # m
    tracker_std_per_m: float = 6e-6            # m per m of distance
    tracker_position: tuple = (1.5, -1.5, 0.0)  # m, base frame
    tracker_angle_std: float = math.radians(0.01)  # rad
    load_cell_std: float = 1.0                 # N
    force_std: float = 1e-3                    # N
    torque_std: float = 1e-4                   # N m
    huber: float = 3.0                         # tracker residual norm (in std) where Huber starts


@dataclass
class CalibrationResult:
    """What :func:`calibrate` found (see the attributes' comments for units)."""

    robot: Robot                  # the calibrated robot
    names: list
    nominal: np.ndarray           # theta of the nominal robot (P,)
    fitted: np.ndarray            # theta fitted (P,)
    std: np.ndarray               # posterior std (P,)
    prior_std: np.ndarray         # (P,)
    covariance: np.ndarray        # (P, P)
    poses: np.ndarray             # fitted per-sample poses (N, 6)
    tensions: np.ndarray          # fitted per-sample tensions (N, m)
    iterations: int
    cost_initial: float
    cost_final: float
    unidentifiable: list = field(default_factory=list)
    residuals: dict = field(default_factory=dict)
    samples: int = 0
    tracker_weights: np.ndarray | None = None
    residual_count: int = 0       # whitened residuals in the cost (with the priors)


def default_parameter_names(robot: Robot, with_load_cells: bool) -> list[str]:
    """Exit/anchor points, offsets, gains, centre of mass, stiffness; mass with load cells."""
    kinds = DEFAULT_KINDS + (('mass',) if with_load_cells else ())
    return parameter_names(robot, kinds)


def find_holds(positions: np.ndarray, tolerance: np.ndarray, min_samples: int = 5) -> list:
    """
    Find runs of consecutive samples whose positions stay within ``tolerance`` of the run's first.

    positions (N, m), tolerance (m,) in encoder units. Returns a list of index
    arrays, one per run of at least ``min_samples``.
    """
    holds, start = [], 0
    n = len(positions)
    for k in range(1, n + 1):
        if k == n or np.any(np.abs(positions[k] - positions[start]) > tolerance):
            if k - start >= min_samples:
                holds.append(np.arange(start, k))
            start = k
    return holds


def average_holds(meas: Measurements, tolerance: np.ndarray, min_samples: int = 5
                  ) -> Measurements | None:
    """One averaged sample per static hold (see :func:`find_holds`); None if there are none."""
    holds = find_holds(meas.positions, tolerance, min_samples)
    if not holds:
        return None

    def mean(a, angles=False):
        if a is None:
            return None
        out = []
        for h in holds:
            block = a[h]
            if angles:  # mean of angles near each other: unwrap about the first
                block = block[0] + np.angle(np.exp(1j * (block - block[0])))
            out.append(block.mean(axis=0))
        return np.array(out)
    poses = np.concatenate([mean(meas.tracker_poses[:, :3]),
                            mean(meas.tracker_poses[:, 3:], angles=True)], axis=1)
    return Measurements(mean(meas.positions), poses, mean(meas.tensions), mean(meas.wrenches),
                        np.array([len(h) for h in holds], dtype=float),
                        np.array([meas.stamps[h].mean() for h in holds]))


def count_distinct_poses(positions: np.ndarray, radius: float = 0.01,
                         stop_at: int | None = None) -> int:
    """
    Greedy count of tracker positions (N, 3) at least ``radius`` m from each other.

    Stops counting at ``stop_at`` (enough to know there are that many).
    """
    centres = np.empty((0, 3))
    for p in positions:
        if len(centres) == 0 or np.min(np.sum((centres - p) ** 2, axis=1)) >= radius**2:
            centres = np.vstack([centres, p])
            if stop_at is not None and len(centres) >= stop_at:
                break
    return len(centres)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class _Problem:
    """Residuals, Jacobian blocks and LM steps of one calibration problem."""

    def __init__(self, pset: ParameterSet, meas: Measurements, noise: NoiseModel,
                 prior_std: np.ndarray, theta0: np.ndarray):
        self.pset, self.meas, self.noise = pset, meas, noise
        self.prior_std, self.theta0 = prior_std, theta0
        robot = pset.reference
        m = robot.num_cables
        self.m = m
        self.dof = 6 if meas.six_dof else 3
        counts = np.sqrt(meas.counts)
        dist = np.linalg.norm(meas.tracker_poses[:, :3] - np.asarray(noise.tracker_position),
                              axis=1)
        pos_std = (noise.tracker_std + noise.tracker_std_per_m * dist) / counts
        tr_std = np.empty((len(meas), self.dof))
        tr_std[:, :3] = pos_std[:, None]
        if self.dof == 6:
            tr_std[:, 3:] = noise.tracker_angle_std / counts[:, None]
        self.tracker_std = tr_std
        self.model_std = np.concatenate([np.full(m, noise.encoder_std),
                                         np.full(3, noise.force_std),
                                         np.full(3, noise.torque_std)])
        self.cells_std = (None if meas.tensions is None
                          else noise.load_cell_std / counts[:, None] * np.ones((1, m)))
        self.weights = np.ones(len(meas))   # Huber weights of the tracker rows

    def evaluate(self, theta, X, want_jacobian=True, want_parameters=True):
        """Whitened residual blocks (and Jacobian blocks) at (theta, X)."""
        m, meas = self.m, self.meas
        robot = self.pset.robot(theta)
        e, Jx, Jp = model_terms(self.pset, robot, X[:, :6], X[:, 6:], meas.positions,
                                meas.wrenches, want_parameters=want_jacobian and want_parameters)
        rm = e / self.model_std
        tr = X[:, :self.dof] - meas.tracker_poses[:, :self.dof]
        if self.dof == 6:
            tr[:, 3:] = _wrap(tr[:, 3:])
        rt = tr / self.tracker_std * np.sqrt(self.weights)[:, None]
        blocks = [rm, rt]
        if self.cells_std is not None:
            blocks.append((X[:, 6:] - meas.tensions) / self.cells_std)
        r = np.concatenate(blocks, axis=1)
        rp = (theta - self.theta0) / self.prior_std
        if not want_jacobian:
            return r, rp, None, None
        n = len(meas)
        nx = 6 + m
        A = np.zeros((n, r.shape[1], nx))
        A[:, :m + 6] = Jx / self.model_std[None, :, None]
        rows = m + 6
        for j in range(self.dof):
            A[:, rows + j, j] = np.sqrt(self.weights) / self.tracker_std[:, j]
        rows += self.dof
        if self.cells_std is not None:
            for i in range(m):
                A[:, rows + i, 6 + i] = 1.0 / self.cells_std[:, i]
        Bm = None if Jp is None else Jp / self.model_std[None, :, None]
        return r, rp, A, Bm

    def refine_states(self, theta, X, cost, steps=3):
        """
        Gauss-Newton steps on the per-sample states only (theta fixed): back onto the statics.

        The nearly hard wrench rows make the joint steps follow a curved valley; re-solving
        each sample's small block after a joint step keeps the iterations few.
        """
        for _ in range(steps):
            r, rp, A, _ = self.evaluate(theta, X, want_parameters=False)
            Hxx = A.transpose(0, 2, 1) @ A
            idx = np.arange(Hxx.shape[1])
            Hxx[:, idx, idx] += 1e-12
            gx = (A.transpose(0, 2, 1) @ r[..., None])[..., 0]
            dX = -np.linalg.solve(Hxx, gx[..., None])[..., 0]
            new_cost = self.cost(theta, X + dX)
            if not new_cost < cost:
                break
            X, cost = X + dX, new_cost
        return X, cost

    def cost(self, theta, X) -> float:
        r, rp, _, _ = self.evaluate(theta, X, want_jacobian=False)
        return float(np.sum(r * r) + rp @ rp)

    def normal_blocks(self, r, rp, A, Bm):
        m = self.m
        At = A.transpose(0, 2, 1)
        Hxx = At @ A
        Hxt = At[:, :, :m + 6] @ Bm
        P = Bm.shape[2]
        Bf = Bm.reshape(-1, P)
        Htt = Bf.T @ Bf + np.diag(1.0 / self.prior_std**2)
        gx = (At @ r[..., None])[..., 0]
        gt = Bf.T @ r[:, :m + 6].reshape(-1) + rp / self.prior_std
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

    def huber_weights(self, theta, X) -> np.ndarray:
        tr = X[:, :self.dof] - self.meas.tracker_poses[:, :self.dof]
        if self.dof == 6:
            tr[:, 3:] = _wrap(tr[:, 3:])
        z = np.sqrt(np.mean((tr / self.tracker_std) ** 2, axis=1))
        c = self.noise.huber
        return np.where(z <= c, 1.0, c / np.maximum(z, 1e-300))


def initial_states(robot: Robot, meas: Measurements) -> np.ndarray:
    """
    Per-sample [pose, tensions] (N, 6+m) to start the fit from.

    Position from the tracker; orientation from the tracker, or for a
    position-only tracker by Newton FK with ``robot`` from the tracker
    position; tensions from the load cells, else the least-squares statics at
    that pose.
    """
    model = KinetostaticModel(robot)
    m = robot.num_cables
    X = np.empty((len(meas), 6 + m))
    X[:, :6] = meas.tracker_poses
    from .solvers import newton_solve
    for k in range(len(meas)):
        wrench = None if meas.wrenches is None else meas.wrenches[k]
        pose = X[k, :6].copy()
        if not np.isfinite(pose[3:]).all():
            pose[3:] = 0.0
            la = robot.undeformed_lengths_from_positions(meas.positions[k])
            y, _, _ = newton_solve(model, la, wrench, pose, initial_tensions(model, pose, wrench))
            pose[3:] = y[3:6] if np.isfinite(y).all() else 0.0
            X[k, :6] = pose
        X[k, 6:] = (meas.tensions[k] if meas.tensions is not None
                    else initial_tensions(model, pose, wrench))
    return X


def calibrate(nominal: Robot, meas: Measurements, names: Sequence[str] | None = None,
              noise: NoiseModel | None = None, prior_overrides: dict | None = None,
              max_iterations: int = 100, tolerance: float = 1e-10,
              progress: Callable[[int, int, float], None] | None = None) -> CalibrationResult:
    """
    Fit the parameters ``names`` of ``nominal`` to ``meas``.

    Parameters
    ----------
    nominal : Robot
        The prior (nominal) robot; parameters not in ``names`` keep its values.
    meas : Measurements
        Paired samples (tracker poses required).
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

    Raises
    ------
    CalibrationError
        No tracker poses, too few distinct poses, or no convergence.

    """
    noise = noise or NoiseModel()
    if len(meas) == 0 or not np.isfinite(meas.tracker_poses[:, :3]).any():
        raise CalibrationError('no laser-tracker poses paired with encoder readings')
    keep = np.isfinite(meas.tracker_poses[:, :3]).all(axis=1) & np.isfinite(meas.positions).all(1)
    meas = meas.subset(np.flatnonzero(keep))
    if names is None:
        names = default_parameter_names(nominal, meas.tensions is not None)
    pset = ParameterSet(nominal, names)
    P = len(pset)
    dof = 6 if meas.six_dof else 3
    needed = math.ceil(P / dof) + 1
    distinct = count_distinct_poses(meas.tracker_poses[:, :3], stop_at=needed)
    if distinct < needed:
        raise CalibrationError(
            f'{distinct} distinct tracker poses (10 mm apart) are too few for {P} parameters '
            f'with a {dof}-DOF tracker: at least {needed} are needed')
    theta0 = pset.vector(nominal)
    prior_std = pset.prior_std(prior_overrides)
    prob = _Problem(pset, meas, noise, prior_std, theta0)
    theta = theta0.copy()
    X = initial_states(nominal, meas)
    cost = prob.cost(theta, X)
    cost0 = cost
    X, cost = prob.refine_states(theta, X, cost, steps=10)   # best states of the nominal robot
    lam = 1e-3
    iteration = 0
    converged = False
    for _reweight in range(6):
        inner_converged = False
        while iteration < max_iterations:
            iteration += 1
            r, rp, A, Bm = prob.evaluate(theta, X)
            Hxx, Hxt, Htt, gx, gt = prob.normal_blocks(r, rp, A, Bm)
            improved = False
            for _ in range(12):
                S, rhs, Hinv, hg, Y = prob.reduced(Hxx, Hxt, Htt, gx, gt, lam)
                try:
                    dtheta = -np.linalg.solve(S, rhs)
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
                dX = -(hg + Y @ dtheta)
                new_cost = prob.cost(theta + dtheta, X + dX)
                if np.isfinite(new_cost) and new_cost < cost:
                    improved = True
                    break
                lam *= 5.0
            if progress is not None:
                progress(iteration, max_iterations, cost)
            if not improved:
                inner_converged = True   # no descent left at any damping: a minimum
                break
            prev_cost = cost
            theta, X, cost = theta + dtheta, X + dX, new_cost
            X, cost = prob.refine_states(theta, X, cost)
            decrease = (prev_cost - cost) / max(prev_cost, 1e-300)
            lam = max(lam / 10.0, 1e-12)
            if decrease < tolerance or np.max(np.abs(dtheta) / prior_std) < 1e-7:
                inner_converged = True
                break
        if not inner_converged:
            break
        weights = prob.huber_weights(theta, X)
        if np.max(np.abs(weights - prob.weights)) < 1e-3:
            converged = True
            break
        prob.weights = weights
        cost = prob.cost(theta, X)
    if not converged:
        raise CalibrationError(f'the fit did not converge in {max_iterations} iterations '
                               f'(cost {cost:.4g}, started at {cost0:.4g})')
    r, rp, A, Bm = prob.evaluate(theta, X)
    Hxx, Hxt, Htt, gx, gt = prob.normal_blocks(r, rp, A, Bm)
    S = prob.reduced(Hxx, Hxt, Htt, gx, gt, 0.0)[0]
    cov = np.linalg.inv(0.5 * (S + S.T))
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    robot = pset.robot(theta)
    return CalibrationResult(
        robot=dataclasses.replace(robot, source='<calibrated>'), names=list(names),
        nominal=theta0, fitted=theta, std=std, prior_std=prior_std, covariance=cov,
        poses=X[:, :6].copy(), tensions=X[:, 6:].copy(), iterations=iteration,
        cost_initial=cost0, cost_final=cost,
        unidentifiable=unidentifiable_combinations(S, prior_std, names),
        samples=len(meas), tracker_weights=prob.weights.copy(), residual_count=r.size + P)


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
        def stats(v, rms=False):
            v = np.abs(v[np.isfinite(v)])
            if v.size == 0:
                return None
            out = {'mean': float(v.mean()), 'max': float(v.max())}
            if rms:
                out['rms'] = float(np.sqrt(np.mean(v * v)))
            return out
        ori = np.degrees(self.orientation_error)
        return {
            'samples': int(len(self.position_error)),
            'fk_failures': int(self.failures),
            'position_error_mm': stats(1e3 * self.position_error, rms=True),
            'orientation_error_deg': {ax: stats(ori[:, j]) for j, ax in
                                      enumerate(('roll', 'pitch', 'yaw'))},
            'tension_error_N': (None if self.tension_error is None
                                else stats(self.tension_error)),
        }


def fk_errors(robot: Robot, meas: Measurements, start_from_tracker: bool = True) -> FKErrors:
    """
    Run FK (warm-started Newton) with ``robot`` over ``meas``.

    The first sample, and any after a failed solve, starts from the tracker pose
    (as fk_node given ``initial_pose``), or with ``start_from_tracker=False``
    from a cold start. A sample with no acceptable solution (e.g. a cable
    that the robot model says is slack) is NaN and counted in ``failures``.
    Compares to the tracker (positions; orientations if 6-DOF) and the load
    cells. A sample whose solve fails is counted and the next one cold-started.
    """
    model = KinetostaticModel(robot)
    solver = NewtonSolver(model)
    n, m = len(meas), robot.num_cables
    poses = np.full((n, 6), np.nan)
    tensions = np.full((n, m), np.nan)
    failures = 0
    for k in range(n):
        la = robot.undeformed_lengths_from_positions(meas.positions[k])
        wrench = None if meas.wrenches is None else meas.wrenches[k]
        result = None
        if solver.initialized:
            result = solver.solve(la, wrench)
        tracked = start_from_tracker and np.isfinite(meas.tracker_poses[k, :3]).all()
        if (result is None or not result.acceptable) and tracked:
            start = np.nan_to_num(meas.tracker_poses[k])   # position-only: level start
            result = solver.initialize(start, None, la, wrench)
        elif result is None or not result.acceptable:
            result = cold_start(model, la, wrench)
            if result.acceptable:
                solver.set_state((result.pose, result.tensions))
        if result.acceptable:
            poses[k], tensions[k] = result.pose, result.tensions
        else:
            failures += 1
    pos = np.linalg.norm(poses[:, :3] - meas.tracker_poses[:, :3], axis=1)
    ori = _wrap(poses[:, 3:] - meas.tracker_poses[:, 3:])
    ten = None if meas.tensions is None else tensions - meas.tensions
    return FKErrors(poses, tensions, pos, ori, ten, failures)


def fit_residuals(result: CalibrationResult, meas: Measurements) -> dict:
    """Tracker and load-cell residuals of the fitted per-sample states (mm, deg, N)."""
    keep = np.isfinite(meas.tracker_poses[:, :3]).all(axis=1) & np.isfinite(meas.positions).all(1)
    meas = meas.subset(np.flatnonzero(keep))
    d = result.poses - meas.tracker_poses
    out = {'tracker_position_mm': {
        'rms': float(1e3 * np.sqrt(np.mean(np.sum(d[:, :3] ** 2, axis=1)))),
        'max': float(1e3 * np.max(np.linalg.norm(d[:, :3], axis=1)))}}
    if meas.six_dof:
        a = np.degrees(_wrap(d[:, 3:]))
        out['tracker_orientation_deg'] = {'rms': float(np.sqrt(np.mean(a * a))),
                                          'max': float(np.max(np.abs(a)))}
    if meas.tensions is not None:
        t = result.tensions - meas.tensions
        out['load_cells_N'] = {'rms': float(np.sqrt(np.mean(t * t))),
                               'max': float(np.max(np.abs(t)))}
    return out
