"""
The platform's orientation: R = Rz(psi) Ry(theta) Rx(phi), its derivatives, omega.

The one place where the rotation of the pose convention (INTERFACE.md, paper
eq. 6) is written out. Angles ``[phi, theta, psi]`` (rad) are roll, pitch and
yaw about the fixed X, Y, Z axes; ``R`` maps platform-frame vectors to the
base frame. Compiled versions (``*_into``, numba, writing into a caller's
array, no allocation) are for the per-message kernels; the plain functions
return new arrays for everything else.

The angular velocity (base frame) of ``R(angles(t))`` is
``omega = E(angles) angles'``, with
``omega = psi' e_z + theta' Rz(psi) e_y + phi' Rz(psi) Ry(theta) e_x``; its
inverse (the angle rates of a twist, for integrating a rigid body) is
:func:`euler_rates_into`.
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np


@njit(cache=True)
def rotation_into(angles, R):
    """Write R = Rz(psi) Ry(theta) Rx(phi) for ``angles = [phi, theta, psi]`` into ``R`` (3, 3)."""
    cf, sf = math.cos(angles[0]), math.sin(angles[0])
    ct, st = math.cos(angles[1]), math.sin(angles[1])
    cp, sp = math.cos(angles[2]), math.sin(angles[2])
    R[0, 0] = cp * ct
    R[0, 1] = cp * st * sf - sp * cf
    R[0, 2] = cp * st * cf + sp * sf
    R[1, 0] = sp * ct
    R[1, 1] = sp * st * sf + cp * cf
    R[1, 2] = sp * st * cf - cp * sf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf


@njit(cache=True)
def rotation_derivatives_into(angles, dR):
    """
    Write dR / d angles[k] into ``dR[k]`` for k = 0, 1, 2; ``dR`` shape (3, 3, 3).

    Written out element by element: this runs several times per message, and
    six 3x3 factors multiplied cost ~10x more.
    """
    cf, sf = math.cos(angles[0]), math.sin(angles[0])
    ct, st = math.cos(angles[1]), math.sin(angles[1])
    cp, sp = math.cos(angles[2]), math.sin(angles[2])
    # d/dphi
    dR[0, 0, 0] = 0.0
    dR[0, 0, 1] = cp * st * cf + sp * sf
    dR[0, 0, 2] = -cp * st * sf + sp * cf
    dR[0, 1, 0] = 0.0
    dR[0, 1, 1] = sp * st * cf - cp * sf
    dR[0, 1, 2] = -sp * st * sf - cp * cf
    dR[0, 2, 0] = 0.0
    dR[0, 2, 1] = ct * cf
    dR[0, 2, 2] = -ct * sf
    # d/dtheta
    dR[1, 0, 0] = -cp * st
    dR[1, 0, 1] = cp * ct * sf
    dR[1, 0, 2] = cp * ct * cf
    dR[1, 1, 0] = -sp * st
    dR[1, 1, 1] = sp * ct * sf
    dR[1, 1, 2] = sp * ct * cf
    dR[1, 2, 0] = -ct
    dR[1, 2, 1] = -st * sf
    dR[1, 2, 2] = -st * cf
    # d/dpsi
    dR[2, 0, 0] = -sp * ct
    dR[2, 0, 1] = -sp * st * sf - cp * cf
    dR[2, 0, 2] = -sp * st * cf + cp * sf
    dR[2, 1, 0] = cp * ct
    dR[2, 1, 1] = cp * st * sf - sp * cf
    dR[2, 1, 2] = cp * st * cf + sp * sf
    dR[2, 2, 0] = 0.0
    dR[2, 2, 1] = 0.0
    dR[2, 2, 2] = 0.0


@njit(cache=True)
def angular_velocity_map_into(angles, E):
    """Write E (3, 3) with omega (base frame) = E [phi', theta', psi'] into ``E``."""
    ct, st = math.cos(angles[1]), math.sin(angles[1])
    cp, sp = math.cos(angles[2]), math.sin(angles[2])
    E[0, 0] = cp * ct
    E[0, 1] = -sp
    E[0, 2] = 0.0
    E[1, 0] = sp * ct
    E[1, 1] = cp
    E[1, 2] = 0.0
    E[2, 0] = -st
    E[2, 1] = 0.0
    E[2, 2] = 1.0


@njit(cache=True)
def euler_rates_into(angles, omega, rates, E_inv, d_rates):
    """
    Angle rates of an angular velocity: [phi', theta', psi'] = E^-1 omega, and their derivatives.

    ``omega`` (3,) base frame, rad/s. Writes ``rates`` (3,), ``E_inv`` (3, 3)
    and ``d_rates`` (3, 3) = d(E^-1 omega) / d[phi, theta, psi] at fixed
    omega (column k = d/d angle k). Singular at cos(theta) = 0, where the
    angles themselves are (a platform pitched by 90 deg).
    """
    ct, st = math.cos(angles[1]), math.sin(angles[1])
    cp, sp = math.cos(angles[2]), math.sin(angles[2])
    inv_ct = 1.0 / ct
    tt = st * inv_ct
    w_c = cp * omega[0] + sp * omega[1]     # omega along Rz(psi) e_x
    w_s = -sp * omega[0] + cp * omega[1]    # omega along Rz(psi) e_y (= theta')
    E_inv[0, 0] = cp * inv_ct
    E_inv[0, 1] = sp * inv_ct
    E_inv[0, 2] = 0.0
    E_inv[1, 0] = -sp
    E_inv[1, 1] = cp
    E_inv[1, 2] = 0.0
    E_inv[2, 0] = tt * cp
    E_inv[2, 1] = tt * sp
    E_inv[2, 2] = 1.0
    rates[0] = w_c * inv_ct
    rates[1] = w_s
    rates[2] = omega[2] + tt * w_c
    d_rates[0, 0] = 0.0
    d_rates[1, 0] = 0.0
    d_rates[2, 0] = 0.0
    d_rates[0, 1] = w_c * tt * inv_ct
    d_rates[1, 1] = 0.0
    d_rates[2, 1] = w_c * inv_ct * inv_ct
    d_rates[0, 2] = w_s * inv_ct
    d_rates[1, 2] = -w_c
    d_rates[2, 2] = tt * w_s


def rotation_matrix(angles) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) for ``angles = [phi, theta, psi]``, shape (3, 3)."""
    R = np.empty((3, 3))
    rotation_into(np.asarray(angles, dtype=np.float64)[:3], R)
    return R


def rotation_and_derivatives(angles) -> tuple[np.ndarray, np.ndarray]:
    """
    Return R and its partial derivatives with respect to phi, theta, psi.

    Returns
    -------
    R : array, shape (3, 3)
    dR : array, shape (3, 3, 3)
        ``dR[k]`` is dR / d angles[k].

    """
    a = np.asarray(angles, dtype=np.float64)[:3]
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    rotation_into(a, R)
    rotation_derivatives_into(a, dR)
    return R, dR


def angular_velocity_map(angles) -> np.ndarray:
    """E (3, 3) such that omega = E [phi', theta', psi'] (omega in the base frame)."""
    E = np.empty((3, 3))
    angular_velocity_map_into(np.asarray(angles, dtype=np.float64)[:3], E)
    return E


def angular_velocity_map_inverse(angles) -> np.ndarray:
    """Return E^-1 (3, 3) (analytic, :func:`euler_rates_into`): angle rates = E^-1 omega."""
    E_inv = np.empty((3, 3))
    euler_rates_into(np.asarray(angles, dtype=float), np.zeros(3), np.empty(3), E_inv,
                     np.empty((3, 3)))
    return E_inv
