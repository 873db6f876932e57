"""
Residual models of the calibration, one per sensor, whitened and with their Jacobians.

Each block gives, for N samples at once, its residuals divided by their
standard deviations ``r`` (N, k), their Jacobian with respect to the
per-sample state ``X = [pose (6), tensions (m)]`` ``A`` (N, k, 6+m) and with
respect to the parameters ``theta`` ``B`` (N, k, P). A value that is missing
(NaN in :class:`cdpr_fk.calibration_data.Measurements`) has weight 0: its
row is zero and it is not counted in :meth:`used_rows`.

* :class:`StaticsResiduals`: the model's m+6 equilibrium equations
  (:func:`cdpr_fk.parameters.model_terms`);
* :class:`TrackerResiduals`: the tracker's position (and orientation) with
  Huber weights against outliers;
* :class:`LoadCellResiduals`: ``gain t + offset`` against the load cells
  (:func:`cdpr_fk.sensors.load_cell_reading`);
* :class:`ImuResiduals`: the direction of gravity seen by the IMU /
  inclinometer (:func:`cdpr_fk.sensors.up_in_imu`), in the plane normal to
  the measured direction (2 rows: roll and pitch, no yaw).
"""
from __future__ import annotations

from numba import njit
import numpy as np

from .calibration_data import Measurements, wrap_angle
from .parameters import model_terms, ParameterSet
from .robot import Robot
from .rotation import rotation_and_derivatives, rotation_into
from .sensors import load_cell_reading, mount_rotation, up_in_imu_into, up_in_imu_jacobian_into


def _mask(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values with NaN -> 0, weight 1 where finite else 0)."""
    finite = np.isfinite(values)
    return np.where(finite, values, 0.0), finite.astype(float)


class StaticsResiduals:
    """The m+6 equilibrium residuals: lengths with the encoder std, wrench rows nearly hard."""

    name = 'statics'

    def __init__(self, pset: ParameterSet, meas: Measurements, noise):
        m = pset.reference.num_cables
        self.pset, self.meas = pset, meas
        self.rows = m + 6
        self.std = np.concatenate([np.full(m, noise.encoder_std), np.full(3, noise.force_std),
                                   np.full(3, noise.torque_std)])

    def evaluate(self, theta, robot: Robot, X, jacobian: bool, parameters: bool):
        """Return (r (N, m+6), A (N, m+6, 6+m) or None, B (N, m+6, P) or None)."""
        e, Jx, Jp = model_terms(self.pset, robot, X[:, :6], X[:, 6:], self.meas.positions,
                                self.meas.wrenches, want_parameters=jacobian and parameters,
                                want_state_jacobian=jacobian)
        r = e / self.std
        if not jacobian:
            return r, None, None
        return r, Jx / self.std[None, :, None], (None if Jp is None
                                                 else Jp / self.std[None, :, None])

    def used_rows(self) -> int:
        """Rows in the cost."""
        return len(self.meas) * self.rows


class TrackerResiduals:
    """
    Tracker position (3) and, for a 6-DOF tracker, roll/pitch/yaw (3) against the state's pose.

    Standard deviation ``tracker_std + tracker_std_per_m * distance`` (m) and
    ``tracker_angle_std`` (rad), divided by sqrt of the raw values averaged.
    ``weights`` (N,) are the Huber weights (:meth:`huber_weights`).
    """

    name = 'tracker'

    def __init__(self, meas: Measurements, noise):
        self.meas = meas
        self.dof = 6 if meas.six_dof else 3
        self.rows = self.dof
        self.noise = noise
        self.values, self.mask = _mask(meas.tracker_poses[:, :self.dof])
        counts = np.sqrt(np.maximum(meas.counts_of('tracker_poses')[:, :self.dof], 1.0))
        dist = np.linalg.norm(self.values[:, :3] - np.asarray(noise.tracker_position), axis=1)
        std = np.empty((len(meas), self.dof))
        std[:, :3] = (noise.tracker_std + noise.tracker_std_per_m * dist)[:, None]
        std[:, 3:] = noise.tracker_angle_std
        self.std = std / counts
        self.weights = np.ones(len(meas))

    def _difference(self, X):
        d = X[:, :self.dof] - self.values
        d[:, 3:] = wrap_angle(d[:, 3:])
        return d

    def evaluate(self, theta, robot, X, jacobian: bool, parameters: bool):
        """Return (r (N, dof), A (N, dof, 6+m) or None, None: no parameter enters)."""
        scale = self.mask * np.sqrt(self.weights)[:, None] / self.std
        r = self._difference(X) * scale
        if not jacobian:
            return r, None, None
        A = np.zeros((len(X), self.dof, X.shape[1]))
        idx = np.arange(self.dof)
        A[:, idx, idx] = scale
        return r, A, None

    def used_rows(self) -> int:
        """Rows with a measured value."""
        return int(self.mask.sum())

    def huber_weights(self, X, threshold: float, theta=None) -> np.ndarray:
        """
        Huber weights (N,) of the samples: 1 within ``threshold``, threshold / z beyond.

        z is the sample's RMS normalized residual over its measured rows.
        """
        z2 = (self._difference(X) / self.std) ** 2 * self.mask
        z = np.sqrt(z2.sum(axis=1) / np.maximum(self.mask.sum(axis=1), 1.0))
        return np.where(z <= threshold, 1.0, threshold / np.maximum(z, 1e-300))


class LoadCellResiduals:
    """Load cells: ``gain_i t_i + offset_i`` against the readings, std ``load_cell_std`` (N)."""

    name = 'load_cells'

    def __init__(self, pset: ParameterSet, meas: Measurements, noise):
        self.pset, self.meas = pset, meas
        self.rows = pset.reference.num_cables
        self.values, self.mask = _mask(meas.tensions)
        self.std = noise.load_cell_std / np.sqrt(np.maximum(meas.counts_of('tensions'), 1.0))
        self.columns = [(j, kind, i) for j, (kind, i, _) in enumerate(pset.parsed)
                        if kind in ('load_cell_gain', 'load_cell_offset')]

    def evaluate(self, theta, robot: Robot, X, jacobian: bool, parameters: bool):
        """Return (r (N, m), A (N, m, 6+m) or None, B (N, m, P) or None)."""
        m = self.rows
        tensions = X[:, 6:]
        scale = self.mask / self.std
        predicted = load_cell_reading(tensions, robot.load_cell_gain, robot.load_cell_offset)
        r = (predicted - self.values) * scale
        if not jacobian:
            return r, None, None
        A = np.zeros((len(X), m, X.shape[1]))
        idx = np.arange(m)
        A[:, idx, 6 + idx] = scale * robot.load_cell_gain[None]
        B = None
        if parameters:
            B = np.zeros((len(X), m, len(self.pset)))
            for j, kind, i in self.columns:
                B[:, i, j] = scale[:, i] * (tensions[:, i] if kind == 'load_cell_gain' else 1.0)
        return r, A, B

    def used_rows(self) -> int:
        """Rows with a measured value."""
        return int(self.mask.sum())


# Compiled at its first call in each process, not cached on disk: the install-time warm-up
# (cdpr_fk.warmup) compiles the per-message kernels, and an uncompiled disk-cached kernel
# here would make fk_node report a missing cache. Calibration only: ~1 s once per run.
@njit
def _batch_up_in_imu(angles, R_mount, up, jac):
    """Up vector in the IMU frame (N, 3) and its angle Jacobian (N, 3, 3) for N poses."""
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    for k in range(angles.shape[0]):
        rotation_into(angles[k], R)
        up_in_imu_into(R, R_mount, up[k])
        up_in_imu_jacobian_into(angles[k], R_mount, dR, jac[k])


def tangent_bases(directions: np.ndarray) -> np.ndarray:
    """Two unit vectors normal to each unit direction (N, 3) and to each other, (N, 2, 3)."""
    ref = np.where(np.abs(directions[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = ref - np.sum(ref * directions, axis=1, keepdims=True) * directions
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return np.stack([e1, np.cross(directions, e1)], axis=1)


class ImuResiduals:
    """
    Direction of gravity in the IMU frame: 2 rows, the tangent-plane difference, std in rad.

    The predicted up vector ``R_mount^T R^T e_z`` minus the measured one,
    projected on two unit vectors normal to the measured one (its roll and
    pitch errors for a level sensor); ``imu_std`` (rad) per direction.
    """

    name = 'imu'
    rows = 2

    def __init__(self, pset: ParameterSet, meas: Measurements, noise):
        self.pset, self.meas = pset, meas
        values, mask = _mask(meas.imu)
        self.mask = mask.min(axis=1, keepdims=True) * np.ones((1, 2))
        values[mask.min(axis=1) == 0] = [0.0, 0.0, 1.0]
        self.values = values
        self.basis = tangent_bases(values)                          # (N, 2, 3)
        counts = np.maximum(meas.counts_of('imu').min(axis=1), 1.0)
        self.std = noise.imu_std / np.sqrt(counts)[:, None] * np.ones((1, 2))
        self.columns = [(j, ax) for j, (kind, _, ax) in enumerate(pset.parsed)
                        if kind == 'imu_orientation']

    @staticmethod
    def _up(robot: Robot, X):
        n = len(X)
        R_mount = np.ascontiguousarray(mount_rotation(robot.imu.orientation))
        up, jac = np.empty((n, 3)), np.empty((n, 3, 3))
        _batch_up_in_imu(np.ascontiguousarray(X[:, 3:6]), R_mount, up, jac)
        return R_mount, up, jac

    def predicted(self, robot: Robot, X) -> np.ndarray:
        """Return the up vector in the IMU frame (N, 3) at the states' orientations."""
        return self._up(robot, X)[1]

    def evaluate(self, theta, robot: Robot, X, jacobian: bool, parameters: bool):
        """Return (r (N, 2), A (N, 2, 6+m) or None, B (N, 2, P) or None)."""
        n = len(X)
        R_mount, up, jac = self._up(robot, X)
        scale = self.mask / self.std
        r = np.einsum('nka,na->nk', self.basis, up - self.values) * scale
        if not jacobian:
            return r, None, None
        A = np.zeros((n, 2, X.shape[1]))
        A[:, :, 3:6] = np.einsum('nka,nac->nkc', self.basis, jac) * scale[..., None]
        B = None
        if parameters:
            B = np.zeros((n, 2, len(self.pset)))
            if self.columns:
                # up = R_mount^T v with v = R^T e_z = R_mount up: d up / d alpha_c = dRm_c^T v
                _, dRm = rotation_and_derivatives(robot.imu.orientation)
                v = up @ R_mount.T
                for j, ax in self.columns:
                    d_up = v @ dRm[ax]
                    B[:, :, j] = np.einsum('nka,na->nk', self.basis, d_up) * scale
        return r, A, B

    def used_rows(self) -> int:
        """Rows with a measured value."""
        return int(self.mask.sum())


def sensor_blocks(pset: ParameterSet, meas: Measurements, noise, use_tracker: bool = True,
                  use_load_cells: bool = True, use_imu: bool = True, lab=None) -> list:
    """
    Return the residual blocks of a problem: statics, then each sensor the data have.

    ``lab`` (:class:`cdpr_fk.calibration_lab.LabTracker`): the tracker is a lab's,
    its registration parameters the last of theta.
    """
    blocks = [StaticsResiduals(pset, meas, noise)]
    if lab is not None:
        from .calibration_lab import LabTrackerResiduals
        blocks.append(LabTrackerResiduals(lab, meas, noise, len(pset),
                                          len(pset) + len(lab.names)))
    elif use_tracker and meas.has_tracker:
        blocks.append(TrackerResiduals(meas, noise))
    if use_load_cells and meas.tensions is not None:
        blocks.append(LoadCellResiduals(pset, meas, noise))
    if use_imu and meas.imu is not None:
        if pset.reference.imu is None:
            raise ValueError('IMU data but the robot file has no imu mount')
        blocks.append(ImuResiduals(pset, meas, noise))
    return blocks
