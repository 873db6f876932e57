"""
Per-sample states of the calibration: solved with fixed parameters, started, checked.

A sample's state is ``X_k = [pose (6), tensions (m)]``. With the parameters
fixed, each sample's residual rows (statics and whichever sensors are used)
depend on its own state only, so :func:`solve_states` runs one small damped
Gauss-Newton (Levenberg-Marquardt) per sample, all samples at once.

* :func:`start_without_tracker`: where a fit with no tracker starts: the
  position from the lengths (level platform, straight cables), roll and pitch
  from the IMU through its mount, tensions from the load cells through their
  gains and offsets, then the states solved with every sensor on the nominal
  robot. On a robot whose lengths alone admit no taut equilibrium with the
  nominal geometry (near-flat cables), the redundant sensors still fix a state.
* :func:`unstable_samples`: states that are not stable equilibria (energy
  Hessian not positive definite, :meth:`KinetostaticModel.stability_eigenvalue`).
* :func:`predict_held_out`: the self-calibration's validation: states from the
  encoders and one sensor, the other sensor predicted.
"""
from __future__ import annotations

import numpy as np

from .calibration_data import Measurements
from .calibration_models import (ImuResiduals, LoadCellResiduals, StaticsResiduals,
                                 tangent_bases)
from .kinetostatics import KinetostaticModel
from .parameters import ParameterSet
from .robot import Robot
from .sensors import load_cell_reading, mount_rotation, tensions_from_load_cells, tilt_angles
from .solvers import initial_tensions


class StateProblem:
    """Residual blocks of the per-sample states at fixed parameters (for :func:`solve_states`)."""

    def __init__(self, robot: Robot, blocks: list):
        self.robot, self.blocks = robot, blocks

    def evaluate(self, X, jacobian: bool = True):
        """Return whitened residuals (N, K) and, with ``jacobian``, d/dX (N, K, 6+m)."""
        parts = [b.evaluate(None, self.robot, X, jacobian, False) for b in self.blocks]
        r = np.concatenate([p[0] for p in parts], axis=1)
        return r, (np.concatenate([p[1] for p in parts], axis=1) if jacobian else None)


def solve_states(problem: StateProblem, X: np.ndarray, iterations: int = 40,
                 tolerance: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """
    Levenberg-Marquardt on each sample's state (parameters fixed), batched.

    Returns (X (N, 6+m), per-sample cost (N,)). Each sample keeps its own
    damping; a step is taken where it lowers that sample's cost.
    """
    X = np.array(X, dtype=float)
    n, nx = X.shape
    lam = np.full(n, 1e-3)
    r, A = problem.evaluate(X)
    cost = np.sum(r * r, axis=1)
    idx = np.arange(nx)
    for _ in range(iterations):
        H = A.transpose(0, 2, 1) @ A
        g = (A.transpose(0, 2, 1) @ r[..., None])[..., 0]
        Hd = H.copy()
        Hd[:, idx, idx] += lam[:, None] * np.diagonal(H, axis1=1, axis2=2) + 1e-12
        with np.errstate(all='ignore'):
            dX = -np.linalg.solve(Hd, g[..., None])[..., 0]
            r_new, _ = problem.evaluate(X + dX, jacobian=False)
            new_cost = np.sum(r_new * r_new, axis=1)
        better = np.isfinite(new_cost) & (new_cost < cost)
        if not better.any() and np.all(lam > 1e6):
            break
        X[better] += dX[better]
        decrease = np.where(better, (cost - new_cost) / np.maximum(cost, 1e-300), 0.0)
        cost = np.where(better, new_cost, cost)
        lam = np.where(better, np.maximum(lam / 5.0, 1e-9), lam * 4.0)
        if np.all(decrease[better] < tolerance) and better.all():
            break
        r, A = problem.evaluate(X)
    return X, cost


def _positions_from_lengths(robot: Robot, lengths: np.ndarray, iterations: int = 20):
    """
    Position of P (N, 3) of a level platform whose straight cables have ``lengths`` (N, m).

    Gauss-Newton on ``|p + b_i - a_i| - l_i`` (stretch and pulley arcs neglected:
    a start, not a solution), from below the centre of the exit points.
    """
    a, b = robot.exit_points, robot.anchor_points
    p = np.empty((len(lengths), 3))
    p[:, :2] = a[:, :2].mean(axis=0)
    p[:, 2] = a[:, 2].mean() - np.mean(lengths, axis=1)
    for _ in range(iterations):
        v = p[:, None, :] + (b - a)[None]                         # (N, m, 3)
        dist = np.linalg.norm(v, axis=2)
        J = v / dist[..., None]
        res = dist - lengths
        H = J.transpose(0, 2, 1) @ J + 1e-9 * np.eye(3)
        p -= np.linalg.solve(H, (J.transpose(0, 2, 1) @ res[..., None]))[..., 0]
    return p


def start_without_tracker(pset: ParameterSet, meas: Measurements, noise) -> np.ndarray:
    """
    States (N, 6+m) to start a fit without a tracker (see the module docstring).

    The states are solved with every sensor the data have, on the reference
    (nominal) robot.
    """
    robot = pset.reference
    model = KinetostaticModel(robot)
    n, m = len(meas), robot.num_cables
    lengths = robot.undeformed_lengths_from_positions(meas.positions)
    X = np.zeros((n, 6 + m))
    X[:, :3] = _positions_from_lengths(robot, lengths)
    if meas.imu is not None:
        platform_up = meas.imu @ mount_rotation(robot.imu.orientation).T
        for k in range(n):
            if np.isfinite(platform_up[k]).all():
                X[k, 3:5] = tilt_angles(platform_up[k])
    for k in range(n):
        wrench = None if meas.wrenches is None else meas.wrenches[k]
        cells = None if meas.tensions is None else tensions_from_load_cells(
            meas.tensions[k], robot.load_cell_gain, robot.load_cell_offset)
        X[k, 6:] = (cells if cells is not None and np.isfinite(cells).all()
                    else initial_tensions(model, X[k, :6], wrench))
    blocks = [StaticsResiduals(pset, meas, noise)]
    if meas.tensions is not None:
        blocks.append(LoadCellResiduals(pset, meas, noise))
    if meas.imu is not None:
        blocks.append(ImuResiduals(pset, meas, noise))
    X, _ = solve_states(StateProblem(robot, blocks), X, iterations=60)
    return X


def unstable_samples(robot: Robot, meas: Measurements, X: np.ndarray) -> np.ndarray:
    """
    Return the samples whose state is not a stable equilibrium (or has a slack cable).

    Stable: positive-definite energy Hessian at the state's pose with the
    sample's undeformed lengths (:meth:`KinetostaticModel.stability_eigenvalue`).
    """
    model = KinetostaticModel(robot)
    bad = []
    for k in range(len(X)):
        la = robot.undeformed_lengths_from_positions(meas.positions[k])
        wrench = None if meas.wrenches is None else meas.wrenches[k]
        if np.any(X[k, 6:] <= 0) or not model.stability_eigenvalue(X[k, :6], la, wrench) > 0:
            bad.append(k)
    return np.array(bad, dtype=int)


def _tilt_errors(up_predicted: np.ndarray, up_measured: np.ndarray) -> np.ndarray:
    """Roll/pitch differences (N, 2) rad of two up vectors in the IMU frame."""
    basis = tangent_bases(up_measured)
    return np.einsum('nka,na->nk', basis, up_predicted - up_measured)


def predict_held_out(robot: Robot, meas: Measurements, noise, start: np.ndarray | None = None
                     ) -> dict:
    """
    Predict each extra sensor of ``meas`` from the encoders and the other one, with ``robot``.

    * load cells from encoders + IMU (or encoders alone without an IMU):
      errors of ``gain t + offset`` against the readings, N;
    * IMU from encoders + load cells (or encoders alone): roll/pitch errors of
      the predicted direction of gravity in the IMU frame, rad.

    The states are solved per sample (:func:`solve_states`) from ``start``
    (default :func:`start_without_tracker` on ``robot``); the errors include
    the held-out sensor's own noise. Returns {'load_cells_N': (N, m) errors,
    'imu_tilt_rad': (N, 2) errors, 'unstable': count} (a key is absent when
    the data lack that sensor).
    """
    pset = ParameterSet(robot, [])
    X0 = start_without_tracker(pset, meas, noise) if start is None else start
    statics = StaticsResiduals(pset, meas, noise)
    out = {}
    if meas.tensions is not None:
        blocks = [statics] + ([ImuResiduals(pset, meas, noise)] if meas.imu is not None else [])
        X, _ = solve_states(StateProblem(robot, blocks), X0)
        out['load_cells_N'] = (load_cell_reading(X[:, 6:], robot.load_cell_gain,
                                                 robot.load_cell_offset) - meas.tensions)
        out['unstable_load_cell_prediction'] = len(unstable_samples(robot, meas, X))
    if meas.imu is not None:
        blocks = [statics] + ([LoadCellResiduals(pset, meas, noise)]
                              if meas.tensions is not None else [])
        X, _ = solve_states(StateProblem(robot, blocks), X0)
        imu = ImuResiduals(pset, meas, noise)
        up = imu.predicted(robot, X)
        out['imu_tilt_rad'] = _tilt_errors(up, meas.imu)
        out['unstable_imu_prediction'] = len(unstable_samples(robot, meas, X))
    return out
