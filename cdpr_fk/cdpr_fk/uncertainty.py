"""
First-order covariance of the forward geometrico-static solution.

The solution y = [s; t] (pose (6,), tensions (m,)) satisfies the model's m+6
residual equations F(y, x) = 0 (:class:`~cdpr_fk.kinetostatics.KinetostaticModel`),
where x = [undeformed lengths l_hat (m,) in m; external wrench w_e (6,) in
N, N m]. By the implicit function theorem, to first order

    dy/dx = -F_y^-1 F_x,    Cov(y) = (dy/dx) Cov(x) (dy/dx)^T,

with F_y the solver's Jacobian at the solution and F_x diagonal, taken from
the model's own normalization: the length residuals are (l_hat - xi) / r, so
dF/dl_hat = 1 / r; the wrench residuals are sqrt(mu) / (m_E g) (w_e - W t)
with torques divided by r, so dF/dw_e = sqrt(mu) / (m_E g) [1, 1, 1, 1/r,
1/r, 1/r] (:meth:`KinetostaticModel.normalized_wrench` times
:attr:`KinetostaticModel.wrench_scale`).

Orientation: the solver's coordinates are roll, pitch, yaw; the published
covariance is in rotations about the fixed base X, Y, Z axes (small rotation
vector, delta R R^T = skew(omega)), omega = E(rpy) d(rpy) with E the model's
:func:`~cdpr_fk.kinetostatics.angular_velocity_map`. So the 6x6 pose covariance is
in [x, y, z, rot X, rot Y, rot Z] (m^2, m rad, rad^2).

Cov(x) is diagonal (independent length and wrench errors) plus, optionally,
a model-parameter term: with the parameter Jacobian F_theta = dF/dtheta
((m+6, P), at the solution) and the parameter covariance Cov_theta (P, P),
the residual perturbation gains F_theta Cov_theta F_theta^T (same first-order
rule). Internally every source is one factor B (m+6, k) with Cov(dF) = B B^T,
and Cov(y) = A A^T with A = F_y^-1 B, a Gram matrix: symmetric by
construction (upper triangle mirrored) and positive semi-definite up to
rounding (relative eigenvalue error ~1e-15), also when it is rank-deficient
(m < 6 cables and no wrench noise: rank m). A singular or non-finite F_y
gives ``ok = False`` and zero matrices, never NaN.

What it is not: first order in the stated input noise only. Model error
(geometry, stiffness, mass) is not in it unless a parameter covariance is
supplied; nonlinearity matters only for noise far above the mm range.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

from numba import njit
import numpy as np

# the scoring of covariances against truth, re-exported (its home is cdpr_fk.covariance_scoring)
from .covariance_scoring import (  # noqa: F401
    CHI2_3_INSIDE, covariance_summary, nees_scores, pose_errors, rotation_error_vector)
from .dense_solve import eliminate
from .kinetostatics import KinetostaticModel
from .model_kernel import evaluate_kernel_work, MODEL_WORK_SIZE
from .rotation import angular_velocity_map_into
from .stiffness import tension_schur


def covariance_work_size(num_cables: int) -> int:
    """Scratch floats of the covariance kernel: E (9), the model kernel's, W (6 m)."""
    return 9 + MODEL_WORK_SIZE + 6 * num_cables


#: Names of the 6 pose-covariance coordinates, in order.
POSE_COVARIANCE_AXES = ('x', 'y', 'z', 'rot_x', 'rot_y', 'rot_z')


@njit(cache=True)
def _covariance_kernel(pose, tensions, lengths_hat, wrench_n, use_com, params, noise_factor,
                       res, J, S, S_flat, A, work, pose_cov, tension_cov):
    """
    Fill ``pose_cov`` (6, 6) and ``tension_cov`` (m, m); False if F_y is singular.

    ``noise_factor`` B (n, k), n = m+6: Cov(dF) = B B^T. ``res`` (n,), ``J``
    (n, n), ``S`` (6, 6) with ``S_flat`` (36,) a flat view of it, ``A`` (n, k)
    and ``work`` (:func:`covariance_work_size`) are work buffers. Solves
    F_y A = B (the tensions eliminated through the diagonal tension block of
    the length rows, then a 6x6 Gaussian elimination with partial pivoting
    and k right-hand sides, no allocation), maps rows
    3..5 of A from roll-pitch-yaw to fixed-axis rotations by E, then forms A A^T.
    """
    n = res.size
    k = noise_factor.shape[1]
    m = n - 6
    B = noise_factor
    E = work[0:9].reshape((3, 3))
    evaluate_kernel_work(pose, tensions, lengths_hat, wrench_n, use_com, params, True, res, J,
                         work[9:])
    # F_y = [[Jls, D], [Jws, Jwt]]: length rows (m) have one tension entry each, the
    # diagonal D. Eliminating the tensions (stiffness.tension_schur) leaves a 6x6 system:
    # S X = B_w - W B_l with W = Jwt D^-1 (X: pose rows of A), then the tension rows
    # D^-1 (B_l - Jls X). About half the work of the full (m+6) solve.
    invd = res[:m]                   # the residual values are not needed any more
    W = work[9 + MODEL_WORK_SIZE:9 + MODEL_WORK_SIZE + 6 * m]
    scale = tension_schur(J, m, invd, W, S_flat)
    ok = scale > 0.0 and scale < math.inf
    if ok:
        for r in range(6):
            for j in range(k):
                acc = B[m + r, j]
                for i in range(m):
                    acc -= W[r * m + i] * B[i, j]
                A[r, j] = acc
        ok = eliminate(S, A[0:6], 1e-13 * scale)
    if ok:
        for i in range(m):                            # tension rows
            for j in range(k):
                acc = B[i, j]
                for c in range(6):
                    acc -= J[i, c] * A[c, j]
                A[6 + i, j] = acc * invd[i]
        # omega = E rpy' (rotation.angular_velocity_map), applied to rows 3..5
        angular_velocity_map_into(pose[3:6], E)
        for j in range(k):
            a0, a1, a2 = A[3, j], A[4, j], A[5, j]
            for row in range(3):
                A[3 + row, j] = E[row, 0] * a0 + E[row, 1] * a1 + E[row, 2] * a2
        for i in range(6):
            for j in range(i, 6):
                acc = 0.0
                for c in range(k):
                    acc += A[i, c] * A[j, c]
                pose_cov[i, j] = acc
                pose_cov[j, i] = acc
        for i in range(m):
            for j in range(i, m):
                acc = 0.0
                for c in range(k):
                    acc += A[6 + i, c] * A[6 + j, c]
                tension_cov[i, j] = acc
                tension_cov[j, i] = acc
        for i in range(6):
            if not math.isfinite(pose_cov[i, i]):
                ok = False
        for i in range(m):
            if not math.isfinite(tension_cov[i, i]):
                ok = False
        if ok:
            # a NaN can hide off the diagonal only with an infinite diagonal, caught
            # above; check the rest anyway (cheap)
            for i in range(6):
                for j in range(6):
                    if not math.isfinite(pose_cov[i, j]):
                        ok = False
    if not ok:
        pose_cov[:, :] = 0.0
        tension_cov[:, :] = 0.0
    return ok


def _as_floats(values, name: str, unit: str) -> np.ndarray:
    try:
        return np.atleast_1d(np.asarray(values, dtype=float)).ravel()
    except (TypeError, ValueError):
        raise ValueError(f'{name}: expected numbers ({unit}), got {values!r}') from None


def expand_length_std(length_std, num_cables: int, cable_names=None) -> np.ndarray:
    """
    Return the length standard deviations (m,) in m from a scalar or one value per cable.

    Raises ValueError naming the field (and the cable) for a wrong count or a
    negative / non-finite value.
    """
    values = _as_floats(length_std, 'uncertainty.length_std', 'm')
    if values.size == 1:
        values = np.full(num_cables, values[0])
    if values.size != num_cables:
        raise ValueError(f'uncertainty.length_std: expected 1 or {num_cables} values (one per '
                         f'cable), got {values.size}')
    for i, v in enumerate(values):
        if not (math.isfinite(v) and v >= 0.0):
            name = cable_names[i] if cable_names is not None else f'cable {i + 1}'
            raise ValueError(f'uncertainty.length_std: value for {name} is {v} '
                             '(must be a finite number >= 0, m)')
    return values


def expand_wrench_std(wrench_std) -> np.ndarray:
    """
    Return the wrench standard deviations (6,) [N, N, N, N m, N m, N m].

    Accepts 2 values [force N, torque N m] (the same for every axis) or 6.
    """
    values = _as_floats(wrench_std, 'uncertainty.wrench_std', '[N, N m]')
    if values.size == 2:
        values = np.repeat(values, 3)
    if values.size != 6:
        raise ValueError('uncertainty.wrench_std: expected 2 values [force N, torque N m] or 6 '
                         f'[fx, fy, fz, tx, ty, tz], got {values.size}')
    if not (np.isfinite(values).all() and (values >= 0.0).all()):
        raise ValueError(f'uncertainty.wrench_std: values must be finite and >= 0, got '
                         f'{values.tolist()}')
    return values


def input_sensitivity(model: KinetostaticModel) -> np.ndarray:
    """
    Return the diagonal of F_x = dF/dx, shape (m+6,), for x = [l_hat (m); w_e (6)].

    From the model's normalization: 1/r for each length residual (1/m), and
    sqrt(mu)/(m_E g) times [1, 1, 1, 1/r, 1/r, 1/r] for the wrench residuals
    (1/N, 1/(N m)).
    """
    return model.residual_scales()[1]


def psd_factor(covariance: np.ndarray, name: str = 'covariance') -> np.ndarray:
    """
    Return L (P, P) with L L^T = the symmetrized covariance, negative eigenvalues clipped.

    Raises ValueError for a non-square or non-finite matrix, or one with an
    eigenvalue below -1e-9 times the largest (not a covariance).
    """
    c = np.asarray(covariance, dtype=float)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or not np.isfinite(c).all():
        raise ValueError(f'{name}: expected a finite square matrix, got shape {c.shape}')
    c = 0.5 * (c + c.T)
    w, v = np.linalg.eigh(c)
    if w.size and w.min() < -1e-9 * max(w.max(), 0.0) - 1e-300:
        raise ValueError(f'{name}: not positive semi-definite (eigenvalue {w.min():.3g})')
    return v * np.sqrt(np.clip(w, 0.0, None))


@dataclass
class Uncertainty:
    """
    First-order uncertainty of one solution.

    Attributes
    ----------
    ok : bool
        False if F_y was singular or the result not finite (matrices are then zero).
    pose_covariance : array, shape (6, 6)
        [x, y, z, rot X, rot Y, rot Z] (fixed base axes), m^2, m rad, rad^2.
    tension_covariance : array, shape (m, m)
        N^2.
    tension_std : array, shape (m,)
        N.

    """

    ok: bool
    pose_covariance: np.ndarray
    tension_covariance: np.ndarray

    @property
    def tension_std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.tension_covariance), 0.0, None))

    @property
    def pose_std(self) -> np.ndarray:
        """Return the standard deviations (6,): m for x, y, z; rad for rotations about X, Y, Z."""
        return np.sqrt(np.clip(np.diag(self.pose_covariance), 0.0, None))


class CovarianceEstimator:
    """
    Per-message first-order covariance with preallocated buffers.

    Parameters
    ----------
    model : KinetostaticModel
    length_std : float or sequence of m floats
        Standard deviation of each measured undeformed length, m.
    wrench_std : sequence of 2 or 6 floats
        Of the wrench input: [force N, torque N m] or per component.
    parameter_covariance : array (P, P), optional
        Covariance of model parameters theta; then :meth:`compute` takes
        ``parameter_jacobian`` F_theta = dF/dtheta (m+6, P) at the solution.

    :meth:`compute` overwrites :attr:`pose_covariance` (6, 6) and
    :attr:`tension_covariance` (m, m) in place and returns ``ok``; copy them
    to keep them.

    """

    def __init__(self, model: KinetostaticModel, length_std=1e-4, wrench_std=(0.0, 0.0),
                 parameter_covariance=None):
        self.model = model
        m = model.num_cables
        n = m + 6
        self.length_std = expand_length_std(length_std, m, model.robot.cable_names)
        self.wrench_std = expand_wrench_std(wrench_std)
        sigma = np.concatenate([self.length_std, self.wrench_std]) * input_sensitivity(model)
        keep = np.flatnonzero(sigma > 0.0)
        if keep.size == 0:            # no noise at all: one zero column keeps shapes valid
            keep = np.array([0])
        diag = np.zeros((n, keep.size))
        diag[keep, np.arange(keep.size)] = sigma[keep]
        self._diag_factor = diag
        self.parameter_factor = None
        if parameter_covariance is not None:
            self.parameter_factor = psd_factor(parameter_covariance, 'parameter covariance')
            p = self.parameter_factor.shape[0]
            self._full_factor = np.zeros((n, keep.size + p))
            self._full_factor[:, :keep.size] = diag
        self._res = np.empty(n)
        self._J = np.empty((n, n))
        self._A = np.empty((n, keep.size))
        self._work = np.empty(covariance_work_size(m))
        self._S = np.empty((6, 6))
        self._S_flat = self._S.reshape(36)       # the same memory, flat (no reshape per call)
        self._A_full = None if parameter_covariance is None else np.empty(self._full_factor.shape)
        self.pose_covariance = np.zeros((6, 6))
        self.tension_covariance = np.zeros((m, m))
        self._gravity_input = model.wrench_input(None)        # (normalized weight, use CoM)
        self._wrench_norm = model.normalized_wrench(np.ones(6))
        self._wrench_n = np.empty(6)

    def compute(self, pose, tensions, undeformed_lengths, wrench=None,
                parameter_jacobian=None) -> bool:
        """
        Compute the covariance at a solution; True on success.

        ``pose`` (6,), ``tensions`` (m,), ``undeformed_lengths`` (m,) and
        ``wrench`` ((6,) or None = gravity at the pose) exactly as given to
        the solver (contiguous float64). ``parameter_jacobian`` (m+6, P) adds
        the model-parameter term (needs ``parameter_covariance``).
        """
        if wrench is None:
            wrench_n, use_com = self._gravity_input
        else:       # as KinetostaticModel.wrench_input, into a preallocated buffer
            wrench_n, use_com = self._wrench_n, False
            np.multiply(wrench, self._wrench_norm, out=wrench_n)
        factor, A = self._diag_factor, self._A
        if parameter_jacobian is not None:
            if self.parameter_factor is None:
                raise ValueError('parameter_jacobian given but no parameter_covariance')
            factor, A = self._full_factor, self._A_full
            factor[:, self._diag_factor.shape[1]:] = (
                np.asarray(parameter_jacobian, dtype=float) @ self.parameter_factor)
        return _covariance_kernel(pose, tensions, undeformed_lengths, wrench_n, use_com,
                                  self.model.params, factor, self._res, self._J, self._S,
                                  self._S_flat, A, self._work, self.pose_covariance,
                                  self.tension_covariance)

    def uncertainty(self, pose, tensions, undeformed_lengths, wrench=None,
                    parameter_jacobian=None) -> Uncertainty:
        """:meth:`compute`, returned as an :class:`Uncertainty` (copies)."""
        ok = self.compute(np.ascontiguousarray(pose, dtype=float),
                          np.ascontiguousarray(tensions, dtype=float),
                          np.ascontiguousarray(undeformed_lengths, dtype=float),
                          None if wrench is None else np.ascontiguousarray(wrench, dtype=float),
                          parameter_jacobian)
        return Uncertainty(ok=bool(ok), pose_covariance=self.pose_covariance.copy(),
                           tension_covariance=self.tension_covariance.copy())


def solution_uncertainty(model: KinetostaticModel, pose, tensions, undeformed_lengths,
                         wrench=None, length_std=1e-4, wrench_std=(0.0, 0.0),
                         parameter_jacobian=None, parameter_covariance=None) -> Uncertainty:
    """
    Return the first-order :class:`Uncertainty` of one solution (convenience, allocates).

    Arguments as :class:`CovarianceEstimator` and :meth:`CovarianceEstimator.compute`.
    """
    est = CovarianceEstimator(model, length_std, wrench_std, parameter_covariance)
    return est.uncertainty(pose, tensions, undeformed_lengths, wrench, parameter_jacobian)


@dataclass
class Conditioning:
    """
    How much length noise is amplified into the pose, per unit length standard deviation.

    Attributes
    ----------
    position : float
        Largest position standard deviation (any direction) per unit
        independent length noise on every cable, m/m.
    rotation : float
        Largest rotation standard deviation (about any fixed axis), rad/m.
    tension : float
        Largest tension standard deviation, N/m.
    ok : bool

    """

    position: float
    rotation: float
    tension: float
    ok: bool


def conditioning(model: KinetostaticModel, pose, tensions, undeformed_lengths,
                 wrench=None) -> Conditioning:
    """Compute the FK's :class:`Conditioning` at a solution (length noise only, unit std)."""
    u = solution_uncertainty(model, pose, tensions, undeformed_lengths, wrench,
                             length_std=1.0, wrench_std=(0.0, 0.0))
    if not u.ok:
        return Conditioning(math.nan, math.nan, math.nan, False)
    c = u.pose_covariance
    pos = float(np.sqrt(max(np.linalg.eigvalsh(c[:3, :3])[-1], 0.0)))
    rot = float(np.sqrt(max(np.linalg.eigvalsh(c[3:, 3:])[-1], 0.0)))
    ten = float(u.tension_std.max(initial=0.0))
    return Conditioning(pos, rot, ten, True)


def calibrated_parameter_term(model: KinetostaticModel):
    """
    Return the model-parameter term of a calibrated robot file, or why there is none.

    Returns ``(covariance (P, P), jacobian, '')`` where ``jacobian(pose,
    tensions, undeformed_lengths, wrench) -> (m+6, P)`` is dF/dtheta at a
    solution (:func:`cdpr_fk.parameters.residual_parameter_jacobian`, the
    calibration's own parametrization), or ``(None, None, reason)``. The
    parameters and their covariance come from the robot file's
    ``calibration:`` record (``parameter_names`` with ``covariance``, else
    the diagonal of ``standard_deviations``), as cdpr_calibrate writes it.
    """
    record = getattr(model.robot, 'calibration', None)
    if not record:
        return None, None, 'the robot file carries no calibration record'
    names = record.get('parameter_names') or []
    if record.get('covariance') is not None:
        cov = np.asarray(record['covariance'], dtype=float)
    elif record.get('standard_deviations') is not None:
        cov = np.diag(np.asarray(record['standard_deviations'], dtype=float) ** 2)
    else:
        return None, None, 'the calibration record has no covariance or standard deviations'
    if cov.shape != (len(names), len(names)) or not len(names):
        return None, None, (f'calibration covariance of shape {cov.shape} does not match '
                            f'{len(names)} parameter names')
    from .parameters import residual_parameter_jacobian

    # The record's stiffness factor is relative to the nominal robot, the Jacobian's
    # to the calibrated one (factor 1 there): EA = EA_nominal f = EA_calibrated g,
    # so dF/df = dF/dg / f_fitted.
    stiffness_scale = np.ones(len(names))
    fitted = record.get('fitted_values')
    if fitted is not None and 'cable_properties.stiffness_factor' in names:
        j = names.index('cable_properties.stiffness_factor')
        stiffness_scale[j] = 1.0 / float(fitted[j])

    def jacobian(pose, tensions, undeformed_lengths, wrench):
        return residual_parameter_jacobian(model, names, pose, tensions, undeformed_lengths,
                                           wrench) * stiffness_scale

    return cov, jacobian, ''
