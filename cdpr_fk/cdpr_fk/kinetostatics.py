"""The geometrico-static model of a suspended CDPR with elastic cables.

This module is the one place where the robot's physics is written down
(Mishra & Caro 2022, sections 2-4); every solver, the UFKNN, the simulator
and the nodes call it:

* inverse kinematics, eqs. (6)-(7): elongated lengths l_i(s);
* the massless elastic cable, eq. (3): undeformed lengths
  xi(s, t) = l(s) / (1 + t / (E_0 A_0));
* the normalized wrench matrix W(s), eq. (5), torque rows divided by r;
* the homogenized loss, eq. (10), written as the squared norm of the m+6
  residuals ``r = [(l_hat - xi) / r ; sqrt(mu) (w_e - W t) / (m_E g)]``;
* analytic Jacobians of those residuals with respect to pose and tensions;
* the potential energy at fixed undeformed lengths (gravity plus elastic),
  its gradient, and its Hessian, for stability.

Conventions (INTERFACE.md): pose ``s = [x, y, z, phi, theta, psi]`` (m, rad),
``R = Rz(psi) Ry(theta) Rx(phi)``; ``u_i`` points from exit point A_i to
anchor point B_i; the external wrench ``w_e = [f; tau]`` (N, N m) acts on the
platform at P, base frame, so that equilibrium reads ``W t = w_e`` with the
torque rows of both sides divided by r. ``wrench=None`` everywhere means
"gravity only", including the torque of a centre of mass away from P, which
then depends on the orientation.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .robot import Robot

POSE_SIZE = 6


def rotation_matrix(angles: np.ndarray) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) for ``angles = [phi, theta, psi]``, shape (3, 3)."""
    return rotation_and_derivatives(angles)[0]


def rotation_and_derivatives(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R and its partial derivatives with respect to phi, theta, psi.

    Returns
    -------
    R : array, shape (3, 3)
    dR : array, shape (3, 3, 3)
        ``dR[k]`` is dR / d angles[k].
    """
    # Written out element by element: this runs several times per message and
    # building six 3x3 factors and multiplying them costs ~10x more.
    phi, theta, psi = float(angles[0]), float(angles[1]), float(angles[2])
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    out = np.array([
        # R
        cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
        sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
        -st, ct * sf, ct * cf,
        # dR/dphi
        0.0, cp * st * cf + sp * sf, -cp * st * sf + sp * cf,
        0.0, sp * st * cf - cp * sf, -sp * st * sf - cp * cf,
        0.0, ct * cf, -ct * sf,
        # dR/dtheta
        -cp * st, cp * ct * sf, cp * ct * cf,
        -sp * st, sp * ct * sf, sp * ct * cf,
        -ct, -st * sf, -st * cf,
        # dR/dpsi
        -sp * ct, -sp * st * sf - cp * cf, -sp * st * cf + cp * sf,
        cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
        0.0, 0.0, 0.0,
    ]).reshape(4, 3, 3)
    return out[0], out[1:]


def angular_velocity_map(angles: np.ndarray) -> np.ndarray:
    """E such that omega = E [phi', theta', psi'] for R = Rz(psi) Ry(theta) Rx(phi).

    omega (base frame) = psi' e_z + theta' Rz(psi) e_y + phi' Rz(psi) Ry(theta) e_x.
    """
    theta, psi = float(angles[1]), float(angles[2])
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([[cp * ct, -sp, 0.0], [sp * ct, cp, 0.0], [-st, 0.0, 1.0]])


@njit(cache=True)
def evaluate_kernel(pose, t, lengths_hat, wrench_n, use_com, params, want_jacobian, res, J):
    """Residuals (m+6,) into ``res`` and, if ``want_jacobian``, their Jacobian into J.

    Compiled (numba) because it runs several times per message at 1 kHz; the
    loop over cables is compiled code. ``params`` is
    :attr:`KinetostaticModel.params` (one array, so that calls stay cheap:
    rows 0..m-1 hold [a_i, b_i, |b_i|^2, E A_i], row m holds
    [r, sqrt(mu) / (m_E g), centre of mass, gravity force]); ``wrench_n`` is [f; tau / r];
    ``use_com`` adds the pose-dependent torque of gravity at the centre of mass.

    Derivatives are taken with respect to p and to the angular velocity omega
    (delta (R b_i) = omega x R b_i), then mapped to Euler-angle rates by E, so
    that every block is a 3x3 sum over cables.
    """
    m = params.shape[0] - 1
    a = params[:m, 0:3]
    b = params[:m, 3:6]
    b_sq = params[:m, 6]
    ea = params[:m, 7]
    r = params[m, 0]
    ws = params[m, 1]
    com = params[m, 2:5]
    g = params[m, 5:8]
    phi, theta, psi = pose[3], pose[4], pose[5]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    # One allocation for every small temporary (a dozen np.empty/zeros calls
    # cost more than the arithmetic for m = 4); views below.
    work = np.zeros(9 * 9 + 7 * 3)
    R = work[0:9].reshape((3, 3))
    R[0, 0] = cp * ct
    R[0, 1] = cp * st * sf - sp * cf
    R[0, 2] = cp * st * cf + sp * sf
    R[1, 0] = sp * ct
    R[1, 1] = sp * st * sf + cp * cf
    R[1, 2] = sp * st * cf - cp * sf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf
    dF_dp = work[9:18].reshape((3, 3))
    dF_dw = work[18:27].reshape((3, 3))
    dM_dp = work[27:36].reshape((3, 3))
    dM_dw = work[36:45].reshape((3, 3))
    E = work[45:54].reshape((3, 3))
    dFE = work[54:63].reshape((3, 3))
    dTE = work[63:72].reshape((3, 3))
    dtau = work[72:81].reshape((3, 3))
    force = work[81:84]
    torque = work[84:87]
    rb = work[87:90]
    u = work[90:93]
    mo = work[93:96]
    we3 = work[96:99]
    cm = work[99:102]
    E[0, 0] = cp * ct
    E[1, 0] = sp * ct
    E[2, 0] = -st
    E[0, 1] = -sp
    E[1, 1] = cp
    E[2, 2] = 1.0
    if want_jacobian:
        J[:, :] = 0.0
    for i in range(m):
        for k in range(3):
            rb[k] = R[k, 0] * b[i, 0] + R[k, 1] * b[i, 1] + R[k, 2] * b[i, 2]
            u[k] = pose[k] + rb[k] - a[i, k]
        length = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])       # eq. 7
        u /= length
        mo[0] = rb[1] * u[2] - rb[2] * u[1]                                  # (R b_i) x u_i
        mo[1] = rb[2] * u[0] - rb[0] * u[2]
        mo[2] = rb[0] * u[1] - rb[1] * u[0]
        stretch = 1.0 + t[i] / ea[i]
        res[i] = (lengths_hat[i] - length / stretch) / r                     # eq. 3
        for k in range(3):
            force[k] += t[i] * u[k]
            torque[k] += t[i] * mo[k]
        if want_jacobian:
            tl = t[i] / length
            inv_sr = 1.0 / (stretch * r)
            ub = u[0] * rb[0] + u[1] * rb[1] + u[2] * rb[2]
            for k in range(3):
                J[i, k] = -u[k] * inv_sr
                J[i, 3 + k] = -(mo[0] * E[0, k] + mo[1] * E[1, k] + mo[2] * E[2, k]) * inv_sr
                J[m + k, 6 + i] = -ws * u[k]
                J[m + 3 + k, 6 + i] = -ws / r * mo[k]
                for j in range(3):
                    # sum tl (I - u u^T); -tl skew(rb) - tl u mo^T; tl skew(rb) - tl mo u^T
                    dF_dp[k, j] -= tl * u[k] * u[j]
                    dF_dw[k, j] -= tl * u[k] * mo[j]
                    dM_dp[k, j] -= tl * mo[k] * u[j]
                    # t (rb u^T) - tl (rb rb^T + mo mo^T)
                    dM_dw[k, j] += t[i] * rb[k] * u[j] - tl * (rb[k] * rb[j] + mo[k] * mo[j])
                dF_dp[k, k] += tl
                dM_dw[k, k] += tl * b_sq[i] - t[i] * ub
            # skew(tl rb) parts of dF_dw (minus) and dM_dp (plus)
            dF_dw[0, 1] += tl * rb[2]
            dF_dw[0, 2] -= tl * rb[1]
            dF_dw[1, 0] -= tl * rb[2]
            dF_dw[1, 2] += tl * rb[0]
            dF_dw[2, 0] += tl * rb[1]
            dF_dw[2, 1] -= tl * rb[0]
            dM_dp[0, 1] -= tl * rb[2]
            dM_dp[0, 2] += tl * rb[1]
            dM_dp[1, 0] += tl * rb[2]
            dM_dp[1, 2] -= tl * rb[0]
            dM_dp[2, 0] -= tl * rb[1]
            dM_dp[2, 1] += tl * rb[0]
            J[i, 6 + i] = length * inv_sr / (ea[i] * stretch)
    we3[:] = wrench_n[3:6]
    if use_com:
        for k in range(3):
            cm[k] = R[k, 0] * com[0] + R[k, 1] * com[1] + R[k, 2] * com[2]
        we3[0] = (cm[1] * g[2] - cm[2] * g[1]) / r
        we3[1] = (cm[2] * g[0] - cm[0] * g[2]) / r
        we3[2] = (cm[0] * g[1] - cm[1] * g[0]) / r
    for k in range(3):
        res[m + k] = ws * (wrench_n[k] - force[k])
        res[m + 3 + k] = ws * (we3[k] - torque[k] / r)
    if want_jacobian:
        for k in range(3):
            for j in range(3):
                dtau[k, j] = -dM_dw[k, j]
        if use_com:
            # d((R c) x f)/domega = (R c) f^T - (f . R c) I
            gc = g[0] * cm[0] + g[1] * cm[1] + g[2] * cm[2]
            for k in range(3):
                for j in range(3):
                    dtau[k, j] += cm[k] * g[j]
                dtau[k, k] -= gc
        for k in range(3):            # dF_dw E and dtau E (loops: no BLAS call for 3x3)
            for j in range(3):
                dFE[k, j] = dF_dw[k, 0] * E[0, j] + dF_dw[k, 1] * E[1, j] + dF_dw[k, 2] * E[2, j]
                dTE[k, j] = dtau[k, 0] * E[0, j] + dtau[k, 1] * E[1, j] + dtau[k, 2] * E[2, j]
        for k in range(3):
            for j in range(3):
                J[m + k, j] = -ws * dF_dp[k, j]
                J[m + k, 3 + j] = -ws * dFE[k, j]
                J[m + 3 + k, j] = -ws / r * dM_dp[k, j]
                J[m + 3 + k, 3 + j] = ws / r * dTE[k, j]


@njit(cache=True)
def solve_small(A, b, x):
    """Solve A x = b (small dense system) by Gaussian elimination with partial
    pivoting, into ``x``. Returns False if A is singular or not finite.

    Hand-written rather than np.linalg.solve: for 10x10 systems the LAPACK
    call costs more than the arithmetic, and it makes compilation much slower.
    """
    return solve_small_work(A, b, x, np.empty_like(A))


@njit(cache=True)
def solve_small_work(A, b, x, M):
    """:func:`solve_small` with a caller's (n, n) work matrix ``M`` (overwritten):
    no allocation, for the solvers' per-message kernels. ``A`` is left unchanged."""
    n = b.size
    M[:, :] = A
    x[:] = b
    for col in range(n):
        pivot = col
        best = abs(M[col, col])
        for row in range(col + 1, n):
            if abs(M[row, col]) > best:
                best = abs(M[row, col])
                pivot = row
        if not best > 0.0:          # also catches NaN
            return False
        if pivot != col:
            for k in range(n):
                M[col, k], M[pivot, k] = M[pivot, k], M[col, k]
            x[col], x[pivot] = x[pivot], x[col]
        inv = 1.0 / M[col, col]
        for row in range(col + 1, n):
            factor = M[row, col] * inv
            if factor != 0.0:
                for k in range(col, n):
                    M[row, k] -= factor * M[col, k]
                x[row] -= factor * x[col]
    for row in range(n - 1, -1, -1):
        acc = x[row]
        for k in range(row + 1, n):
            acc -= M[row, k] * x[k]
        x[row] = acc / M[row, row]
    return True


class KinetostaticModel:
    """Kinetostatics of one robot, vectorized over its m cables.

    Parameters
    ----------
    robot : Robot
    mu : float
        Weight of the wrench term in the loss, eq. (10) (Table 1: 50).
    """

    def __init__(self, robot: Robot, mu: float = 50.0):
        if not np.isfinite(mu) or mu <= 0:
            raise ValueError(f"mu must be a positive number, got {mu}")
        self.robot = robot
        self.mu = float(mu)
        self.num_cables = robot.num_cables
        self.exit_points = np.asarray(robot.exit_points, dtype=float)      # (m, 3) base
        self.anchor_points = np.asarray(robot.anchor_points, dtype=float)  # (m, 3) platform
        self.axial_stiffness = robot.axial_stiffness                       # (m,) N
        self.r = float(robot.characteristic_length)
        self.weight = float(robot.weight)                                   # m_E g, N
        self.wrench_scale = np.sqrt(self.mu) / self.weight
        self.center_of_mass = np.asarray(robot.center_of_mass, dtype=float)
        self.gravity_force = np.array([0.0, 0.0, -self.weight])
        self.has_com_offset = bool(np.any(self.center_of_mass != 0.0))
        # Torque rows of W and w_e are divided by r (eq. 5).
        self._wrench_norm = np.array([1.0, 1.0, 1.0, 1.0 / self.r, 1.0 / self.r, 1.0 / self.r])
        self._gravity_normalized = np.concatenate([self.gravity_force, np.zeros(3)])
        self._anchor_sq = np.sum(self.anchor_points**2, axis=1)    # |b_i|^2, (m,)
        #: Arrays the compiled kernels need, in :func:`evaluate_kernel`'s order.
        params = np.zeros((self.num_cables + 1, 8))
        params[:-1, 0:3] = self.exit_points
        params[:-1, 3:6] = self.anchor_points
        params[:-1, 6] = self._anchor_sq
        params[:-1, 7] = self.axial_stiffness
        params[-1, :2] = self.r, self.wrench_scale
        params[-1, 2:5] = self.center_of_mass
        params[-1, 5:8] = self.gravity_force
        params.setflags(write=False)
        self.params = params
        self._no_jacobian = np.empty((1, 1))

    # ------------------------------------------------------------------ basics
    @property
    def num_unknowns(self) -> int:
        """6 pose coordinates + m tensions."""
        return POSE_SIZE + self.num_cables

    def gravity_wrench(self, pose: np.ndarray | None = None) -> np.ndarray:
        """Wrench of the platform's weight at P, base frame, shape (6,) [N, N m].

        The torque is that of the centre of mass (platform frame) at the
        orientation of ``pose``; with ``pose=None`` the zero orientation.
        """
        R = np.eye(3) if pose is None else rotation_matrix(np.asarray(pose, float)[3:6])
        torque = np.cross(R @ self.center_of_mass, self.gravity_force)
        return np.concatenate([self.gravity_force, torque])

    def cable_geometry(self, pose: np.ndarray):
        """Loop closure (eqs. 1, 6-7) at a pose, the numpy path off the hot loop.

        Returns
        -------
        R : array, shape (3, 3)
        rb : array, shape (m, 3)
            R b_i, base frame.
        u : array, shape (m, 3)
            Unit vectors from A_i to B_i.
        lengths : array, shape (m,)
            Elongated lengths l_i.
        """
        pose = np.asarray(pose, dtype=float)
        R = rotation_matrix(pose[3:6])
        rb = self.anchor_points @ R.T
        v = pose[:3] + rb - self.exit_points
        lengths = np.sqrt(np.einsum("ij,ij->i", v, v))
        return R, rb, v / lengths[:, None], lengths

    def elongated_lengths(self, pose: np.ndarray) -> np.ndarray:
        """Inverse kinematics, eq. (7): elongated cable lengths l_i, m, shape (m,)."""
        return self.cable_geometry(pose)[3]

    def undeformed_lengths(self, pose: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """The mapping xi(s, t) of section 4.2: undeformed lengths l_a (eq. 3), shape (m,)."""
        return self.elongated_lengths(pose) / (1.0 + np.asarray(tensions, float) / self.axial_stiffness)

    def elastic_tensions(self, pose: np.ndarray, undeformed_lengths: np.ndarray) -> np.ndarray:
        """Tensions of cables of undeformed lengths l_a stretched to the pose (eq. 2), N, (m,).

        Negative where the cable would be shorter than its rest length (slack).
        """
        la = np.asarray(undeformed_lengths, dtype=float)
        return self.axial_stiffness * (self.elongated_lengths(pose) - la) / la

    def wrench_matrix(self, pose: np.ndarray) -> np.ndarray:
        """Normalized wrench matrix W(s), eq. (5), shape (6, m) (torque rows / r)."""
        _, rb, u, _ = self.cable_geometry(pose)
        return np.vstack([u.T, np.cross(rb, u).T / self.r])

    def normalized_wrench(self, wrench: np.ndarray) -> np.ndarray:
        """[f; tau / r] for a wrench [f; tau] (N, N m), shape (6,)."""
        return np.asarray(wrench, dtype=float) * self._wrench_norm

    # -------------------------------------------------------------- residuals
    def residuals(self, pose, tensions, undeformed_lengths, wrench=None) -> np.ndarray:
        """Dimensionless residuals whose squared norm is the loss (10), shape (m+6,).

        ``[(l_hat - xi(s, t)) / r ; sqrt(mu) (w_e - W(s) t) / (m_E g)]``,
        w_e with torques divided by r. ``wrench=None``: gravity at ``pose``.
        """
        return self._evaluate(pose, tensions, undeformed_lengths, wrench, jacobian=False)[0]

    def loss(self, pose, tensions, undeformed_lengths, wrench=None) -> float:
        """The homogenized loss of eq. (10) (dimensionless)."""
        r = self.residuals(pose, tensions, undeformed_lengths, wrench)
        return float(r @ r)

    def residuals_and_jacobian(self, pose, tensions, undeformed_lengths, wrench=None):
        """Residuals (m+6,) and their Jacobian (m+6, 6+m) w.r.t. ``[pose, tensions]``."""
        return self._evaluate(pose, tensions, undeformed_lengths, wrench, jacobian=True)

    def split_residuals(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals -> (length residuals (m,) in m, wrench residuals (6,) in N and N m)."""
        m = self.num_cables
        length = residuals[:m] * self.r
        wrench = residuals[m:] / self.wrench_scale / self._wrench_norm
        return length, wrench

    def wrench_input(self, wrench) -> tuple[np.ndarray, bool]:
        """(normalized wrench [f; tau/r] (6,), whether the CoM torque is added in the kernel)."""
        if wrench is None:
            return self._gravity_normalized, self.has_com_offset
        return np.ascontiguousarray(wrench, dtype=float) * self._wrench_norm, False

    def _evaluate(self, pose, tensions, lengths_hat, wrench, jacobian: bool):
        m = self.num_cables
        wrench_n, use_com = self.wrench_input(wrench)
        res = np.empty(m + 6)
        J = np.empty((m + 6, 6 + m)) if jacobian else self._no_jacobian
        evaluate_kernel(np.ascontiguousarray(pose, dtype=float),
                        np.ascontiguousarray(tensions, dtype=float),
                        np.ascontiguousarray(lengths_hat, dtype=float),
                        wrench_n, use_com, self.params, jacobian, res, J)
        return res, (J if jacobian else None)

    # ------------------------------------------------------------------ energy
    def _external_force(self, wrench) -> np.ndarray:
        return self.gravity_force if wrench is None else np.asarray(wrench, float)[:3]

    def potential_energy(self, pose, undeformed_lengths, wrench=None) -> float:
        """Potential energy at fixed undeformed lengths, J.

        Elastic energy of the taut cables, ``sum k_i / 2 (l_i - l_ai)^2`` with
        ``k_i = E_0 A_0 / l_ai``, plus the work potential of the external force
        (gravity by default, applied at the centre of mass). A constant
        external torque has no potential in these coordinates and is left out.
        """
        pose = np.asarray(pose, dtype=float)
        la = np.asarray(undeformed_lengths, dtype=float)
        stretch = np.maximum(self.elongated_lengths(pose) - la, 0.0)
        elastic = 0.5 * np.sum(self.axial_stiffness / la * stretch**2)
        f = self._external_force(wrench)
        point = pose[:3] + (rotation_matrix(pose[3:6]) @ self.center_of_mass if wrench is None else 0.0)
        return float(elastic - f @ point)

    def energy_gradient(self, pose, undeformed_lengths, wrench=None) -> np.ndarray:
        """Gradient of :meth:`potential_energy` w.r.t. the pose, shape (6,)."""
        pose = np.asarray(pose, dtype=float)
        la = np.asarray(undeformed_lengths, dtype=float)
        _, dR = rotation_and_derivatives(pose[3:6])
        _, _, u, lengths = self.cable_geometry(pose)
        tension = self.axial_stiffness * np.maximum(lengths - la, 0.0) / la
        dl = np.empty((self.num_cables, 6))
        dl[:, :3] = u
        dl[:, 3:] = np.einsum("ma,kab,mb->mk", u, dR, self.anchor_points)
        grad = tension @ dl
        f = self._external_force(wrench)
        grad[:3] -= f
        if wrench is None:
            grad[3:] -= np.einsum("a,kab,b->k", f, dR, self.center_of_mass)
        return grad

    def energy_hessian(self, pose, undeformed_lengths, wrench=None, step: float = 1e-6) -> np.ndarray:
        """Hessian of the potential energy w.r.t. the pose, (6, 6), by central
        differences of the analytic gradient (off the hot path: stability checks)."""
        pose = np.asarray(pose, dtype=float)
        H = np.empty((6, 6))
        for k in range(6):
            dp = np.zeros(6)
            dp[k] = step
            H[:, k] = (self.energy_gradient(pose + dp, undeformed_lengths, wrench)
                       - self.energy_gradient(pose - dp, undeformed_lengths, wrench)) / (2 * step)
        return 0.5 * (H + H.T)

    def stability_eigenvalue(self, pose, undeformed_lengths, wrench=None) -> float:
        """Smallest eigenvalue of the energy Hessian; > 0 means a stable equilibrium.

        Units are mixed (N/m, N, N m) as the pose coordinates are; only its sign
        and order of magnitude are meaningful.
        """
        return float(np.linalg.eigvalsh(self.energy_hessian(pose, undeformed_lengths, wrench))[0])
