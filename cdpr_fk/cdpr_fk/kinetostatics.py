"""
The geometrico-static model of a suspended CDPR with elastic cables.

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
anchor point B_i, or, for a cable over a swivel pulley, from the point C_i
where it leaves the pulley (length ``rho beta + |B_i - C_i|``, all of it
stretching; WireX's ``doInverseKinematicsPulleyEx`` geometry); the external
wrench ``w_e = [f; tau]`` (N, N m) acts on the platform at P, base frame, so
that equilibrium reads ``W t = w_e`` with the torque rows of both sides
divided by r. ``wrench=None`` everywhere means "gravity only", including the
torque of a centre of mass away from P, which then depends on the orientation.
"""
from __future__ import annotations

import numpy as np

# The compiled pieces live in modules of their own and are re-exported here, so that
# ``from cdpr_fk.kinetostatics import ...`` keeps working for every public name.
from .dense_solve import solve_small, solve_small_work  # noqa: F401
from .model_kernel import evaluate_kernel
from .pulleys import (  # noqa: F401
    _pulley_core, _pulley_geometry, _swivel_frames, cable_state_into, first_degenerate_pulley,
    PULLEY_AXIS_EPS, pulley_states)
from .robot import Robot
from .rotation import angular_velocity_map, rotation_and_derivatives, rotation_matrix  # noqa: F401
from .status import STABILITY_PIVOT_MIN
from .stiffness import stability_code, stiffness_into, stiffness_work_size

POSE_SIZE = 6


class KinetostaticModel:
    """
    Kinetostatics of one robot, vectorized over its m cables.

    Parameters
    ----------
    robot : Robot
    mu : float
        Weight of the wrench term in the loss, eq. (10) (Table 1: 50).

    """

    def __init__(self, robot: Robot, mu: float = 50.0):
        if not np.isfinite(mu) or mu <= 0:
            raise ValueError(f'mu must be a positive number, got {mu}')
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
        #: Swivel pulleys: radius rho_i (m,) m (0 = straight cable), unit axis
        #: w_i and an orthonormal swivel frame e1_i, e2_i = w_i x e1_i (m, 3), base frame;
        #: the swivel angle gamma_i is measured from e1_i about w_i.
        self.pulley_radius = np.asarray(robot.pulley_radius, dtype=float)
        self.pulley_axis = np.asarray(robot.pulley_axis, dtype=float)
        self.has_pulleys = bool(np.any(self.pulley_radius > 0.0))
        self._pulley_rows = np.flatnonzero(self.pulley_radius > 0.0)
        self.pulley_e1, self.pulley_e2 = _swivel_frames(self.pulley_axis)
        #: Arrays the compiled kernels need, in :func:`evaluate_kernel`'s order.
        params = np.zeros((self.num_cables + 1, 15))
        params[:-1, 0:3] = self.exit_points
        params[:-1, 3:6] = self.anchor_points
        params[:-1, 6] = self._anchor_sq
        params[:-1, 7] = self.axial_stiffness
        params[:-1, 8] = self.pulley_radius
        params[:-1, 9:12] = self.pulley_axis
        params[:-1, 12:15] = self.pulley_e1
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
        """
        Wrench of the platform's weight at P, base frame, shape (6,) [N, N m].

        The torque is that of the centre of mass (platform frame) at the
        orientation of ``pose``; with ``pose=None`` the zero orientation.
        """
        R = np.eye(3) if pose is None else rotation_matrix(np.asarray(pose, float)[3:6])
        torque = np.cross(R @ self.center_of_mass, self.gravity_force)
        return np.concatenate([self.gravity_force, torque])

    def cable_geometry(self, pose: np.ndarray):
        """
        Loop closure (eqs. 1, 6-7) at a pose, the numpy path off the hot loop.

        Returns
        -------
        R : array, shape (3, 3)
        rb : array, shape (m, 3)
            R b_i, base frame.
        u : array, shape (m, 3)
            Unit vectors from C_i to B_i (C_i = A_i without pulley), base frame.
        lengths : array, shape (m,)
            Elongated lengths l_i, m (with a pulley: rho beta + |B_i - C_i|).

        """
        pose = np.asarray(pose, dtype=float)
        R = rotation_matrix(pose[3:6])
        rb = self.anchor_points @ R.T
        v = pose[:3] + rb - self.exit_points
        lengths = np.sqrt(np.einsum('ij,ij->i', v, v))
        u = v / lengths[:, None]
        if self.has_pulleys:
            state = self._pulley_state(v)
            rows = self._pulley_rows
            u[rows] = state[rows, 3:6]
            lengths[rows] = state[rows, 6]
        return R, rb, u, lengths

    def _pulley_state(self, v):
        state = np.empty((self.num_cables, 12))
        pulley_states(np.ascontiguousarray(v), self.params, state)
        return state

    def pulley_geometry(self, pose: np.ndarray) -> dict:
        """
        Where and how each cable runs over its swivel pulley at a pose.

        Returns a dict of arrays: ``leave_points`` (m, 3) C_i, base frame, m
        (= A_i for a straight cable); ``directions`` (m, 3) unit u_i from C_i
        to B_i; ``lengths`` (m,) full elongated length rho beta + lf, m;
        ``free_lengths`` (m,) |B_i - C_i|, m; ``wrap_angles`` (m,) beta, rad;
        ``swivel_angles`` (m,) gamma (about w_i from e1_i), rad; ``degenerate``
        (m,) bool. Straight cables get beta = gamma = 0.
        """
        pose = np.asarray(pose, dtype=float)
        R = rotation_matrix(pose[3:6])
        v = pose[:3] + self.anchor_points @ R.T - self.exit_points
        state = self._pulley_state(v)
        gamma = np.arctan2(np.einsum('ij,ij->i', v, self.pulley_e2),
                           np.einsum('ij,ij->i', v, self.pulley_e1))
        gamma[self.pulley_radius == 0.0] = 0.0
        return {'leave_points': self.exit_points + state[:, 0:3], 'directions': state[:, 3:6],
                'lengths': state[:, 6], 'free_lengths': state[:, 7],
                'wrap_angles': state[:, 8], 'swivel_angles': gamma,
                'degenerate': state[:, 10] != 0.0}

    def cable_leave_points(self, pose: np.ndarray) -> np.ndarray:
        """
        C_i, where each cable leaves its pulley toward B_i, base frame, m, shape (m, 3).

        = A_i (the exit point) for a cable without pulley.
        """
        if not self.has_pulleys:
            return self.exit_points.copy()
        return self.pulley_geometry(pose)['leave_points']

    def degenerate_cables(self, pose: np.ndarray) -> list[int]:
        """
        Return the indices of the cables whose pulley geometry is degenerate at ``pose``.

        Degenerate: B_i within 2 rho_i of the pulley centre, or on the swivel
        axis. Empty without pulleys.
        """
        if not self.has_pulleys:
            return []
        return [int(i) for i in np.flatnonzero(self.pulley_geometry(pose)['degenerate'])]

    def first_degenerate_cable(self, pose: np.ndarray) -> int:
        """
        Return the index of the first cable with degenerate pulley geometry at ``pose``.

        -1 if none (compiled; cheap enough for every message).
        """
        if not self.has_pulleys:
            return -1
        return first_degenerate_pulley(np.ascontiguousarray(pose, dtype=float), self.params) - 1

    def elongated_lengths(self, pose: np.ndarray) -> np.ndarray:
        """Inverse kinematics, eq. (7): elongated cable lengths l_i, m, shape (m,)."""
        return self.cable_geometry(pose)[3]

    def undeformed_lengths(self, pose: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """Return xi(s, t) of section 4.2: the undeformed lengths l_a (eq. 3), shape (m,)."""
        strain = np.asarray(tensions, float) / self.axial_stiffness
        return self.elongated_lengths(pose) / (1.0 + strain)

    def elastic_tensions(self, pose: np.ndarray, undeformed_lengths: np.ndarray) -> np.ndarray:
        """
        Tensions of cables of undeformed lengths l_a stretched to the pose (eq. 2), N, (m,).

        Negative where the cable would be shorter than its rest length (slack).
        """
        la = np.asarray(undeformed_lengths, dtype=float)
        return self.axial_stiffness * (self.elongated_lengths(pose) - la) / la

    def wrench_matrix(self, pose: np.ndarray) -> np.ndarray:
        """Return the normalized wrench matrix W(s), eq. (5), shape (6, m) (torque rows / r)."""
        _, rb, u, _ = self.cable_geometry(pose)
        return np.vstack([u.T, np.cross(rb, u).T / self.r])

    def normalized_wrench(self, wrench: np.ndarray) -> np.ndarray:
        """[f; tau / r] for a wrench [f; tau] (N, N m), shape (6,)."""
        return np.asarray(wrench, dtype=float) * self._wrench_norm

    # -------------------------------------------------------------- residuals
    def residuals(self, pose, tensions, undeformed_lengths, wrench=None) -> np.ndarray:
        """
        Dimensionless residuals whose squared norm is the loss (10), shape (m+6,).

        ``[(l_hat - xi(s, t)) / r ; sqrt(mu) (w_e - W(s) t) / (m_E g)]``,
        w_e with torques divided by r. ``wrench=None``: gravity at ``pose``.
        """
        return self._evaluate(pose, tensions, undeformed_lengths, wrench, jacobian=False)[0]

    def loss(self, pose, tensions, undeformed_lengths, wrench=None) -> float:
        """Return the homogenized loss of eq. (10) (dimensionless)."""
        r = self.residuals(pose, tensions, undeformed_lengths, wrench)
        return float(r @ r)

    def residuals_and_jacobian(self, pose, tensions, undeformed_lengths, wrench=None):
        """Residuals (m+6,) and their Jacobian (m+6, 6+m) w.r.t. ``[pose, tensions]``."""
        return self._evaluate(pose, tensions, undeformed_lengths, wrench, jacobian=True)

    def residual_scales(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the residuals' row scales: to physical units, to the model's normalization.

        The model's residuals are the physical ones ``[l_hat - xi (m); f_e - F
        (N); tau_e - T (N m)]`` times ``[1/r (m); ws (3); ws/r (3)]`` with
        ws = sqrt(mu) / (m_E g) (eq. 10); the first array is the inverse
        ``[r; 1/ws; r/ws]``, written out rather than divided so that both
        are exact to the last bit where they can be. Both (m+6,).
        """
        m = self.num_cables
        ws, r = self.wrench_scale, self.r
        to_physical = np.concatenate([np.full(m, r), np.full(3, 1.0 / ws), np.full(3, r / ws)])
        to_normalized = np.concatenate([np.full(m, 1.0 / r), np.full(3, ws), np.full(3, ws / r)])
        return to_physical, to_normalized

    def split_residuals(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals -> (length residuals (m,) in m, wrench residuals (6,) in N and N m)."""
        m = self.num_cables
        length = residuals[:m] * self.r
        wrench = residuals[m:] / self.wrench_scale / self._wrench_norm
        return length, wrench

    def wrench_input(self, wrench) -> tuple[np.ndarray, bool]:
        """Return (normalized wrench [f; tau/r] (6,), whether the kernel adds the CoM torque)."""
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
        """
        Potential energy at fixed undeformed lengths, J.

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
        com = rotation_matrix(pose[3:6]) @ self.center_of_mass if wrench is None else 0.0
        point = pose[:3] + com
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
        dl[:, 3:] = np.einsum('ma,kab,mb->mk', u, dR, self.anchor_points)
        grad = tension @ dl
        f = self._external_force(wrench)
        grad[:3] -= f
        if wrench is None:
            grad[3:] -= np.einsum('a,kab,b->k', f, dR, self.center_of_mass)
        return grad

    def energy_hessian(self, pose, undeformed_lengths, wrench=None,
                       step: float = 1e-6) -> np.ndarray:
        """
        Return the Hessian of the potential energy w.r.t. the pose, (6, 6).

        By central differences of the analytic gradient (off the hot path:
        stability checks).
        """
        pose = np.asarray(pose, dtype=float)
        H = np.empty((6, 6))
        for k in range(6):
            dp = np.zeros(6)
            dp[k] = step
            H[:, k] = (self.energy_gradient(pose + dp, undeformed_lengths, wrench)
                       - self.energy_gradient(pose - dp, undeformed_lengths, wrench)) / (2 * step)
        return 0.5 * (H + H.T)

    def stability_eigenvalue(self, pose, undeformed_lengths, wrench=None) -> float:
        """
        Smallest eigenvalue of the energy Hessian; > 0 means a stable equilibrium.

        Units are mixed (N/m, N, N m) as the pose coordinates are; only its sign
        and order of magnitude are meaningful.
        """
        return float(np.linalg.eigvalsh(self.energy_hessian(pose, undeformed_lengths, wrench))[0])

    def stiffness_matrix(self, pose, tensions, undeformed_lengths, wrench=None) -> np.ndarray:
        """
        Energy Hessian at fixed undeformed lengths, analytic, (6, 6), at an equilibrium.

        From the residual Jacobian with the tensions eliminated
        (:func:`cdpr_fk.stiffness.stiffness_into`): the same matrix as
        :meth:`energy_hessian` (finite differences) where (pose, tensions)
        solve the model for these lengths and this wrench; pose coordinates
        [x, y, z, phi, theta, psi] (N/m, N/rad, N m/rad^2). NaN if the
        tension block is singular.
        """
        pose = np.ascontiguousarray(pose, dtype=float)
        J = self.residuals_and_jacobian(pose, tensions, undeformed_lengths, wrench)[1]
        H = np.empty(36)
        if not stiffness_into(J, pose, self.params, np.empty(stiffness_work_size(self.num_cables)),
                              H):
            H[:] = np.nan
        return H.reshape(6, 6)

    def instability(self, pose, tensions, undeformed_lengths, wrench=None) -> tuple[str, float]:
        """
        Why an equilibrium is refused by the stability gate: ('' if stable and upright, ...).

        The gate of the compiled entries (:func:`cdpr_fk.stiffness.stability_code`):
        flipped (the platform's z axis points down), or an energy Hessian
        (:meth:`stiffness_matrix`) that is not positive definite. Returns the
        reason (one sentence with the value, '' when it passes) and the
        smallest eigenvalue of the Hessian (nan when it passes: not computed).
        """
        pose = np.ascontiguousarray(pose, dtype=float)
        J = self.residuals_and_jacobian(pose, tensions, undeformed_lengths, wrench)[1]
        code, value = stability_code(J, pose, self.params, STABILITY_PIVOT_MIN,
                                     np.empty(stiffness_work_size(self.num_cables)))
        if code == 0:
            return '', float('nan')
        H = self.stiffness_matrix(pose, tensions, undeformed_lengths, wrench)
        eig = float(np.linalg.eigvalsh(H)[0]) if np.isfinite(H).all() else float('nan')
        if code == 1:
            return (f"flipped: the platform's z axis points down (R[2,2] = {value:.3f}, "
                    f'roll {np.degrees(pose[3]):.1f} deg, pitch {np.degrees(pose[4]):.1f} deg)',
                    eig)
        return (f'unstable equilibrium: the energy Hessian is not positive definite (smallest '
                f'eigenvalue {eig:.4g} in pose coordinates N/m, N/rad, N m/rad^2)', eig)
