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
``omega = psi' e_z + theta' Rz(psi) e_y + phi' Rz(psi) Ry(theta) e_x``.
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
