"""
Derivatives of the cable geometry for the parameter Jacobian (:mod:`cdpr_fk.parameters`).

The geometry itself is the model's (:mod:`cdpr_fk.kinetostatics`: the
straight cable and the swivel pulley of WireX's
``doInverseKinematicsPulleyEx``); this module evaluates it for N samples at
once through the compiled :func:`cdpr_fk.kinetostatics.pulley_states` and
adds what the calibration needs beyond the kernel's state Jacobian: how the
length and direction of a cable over a pulley change with the pulley's
radius and swivel axis. Shapes: N samples, m cables, p pulleys.
"""
from __future__ import annotations

from numba import njit
import numpy as np

from .kinetostatics import KinetostaticModel
from .pulleys import pulley_states


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x for v (..., 3) -> (..., 3, 3)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


# Compiled at its first call in each process, not cached on disk: the install-time warm-up
# (cdpr_fk.warmup) compiles the per-message kernels, and an uncompiled disk-cached kernel
# here would make fk_node report a missing cache. Calibration only: ~1 s once per run.
@njit
def _batch_pulley_states(d, params, out):
    """:func:`cdpr_fk.kinetostatics.pulley_states` for N samples: d (N, m, 3) -> out (N, m, 12)."""
    for k in range(d.shape[0]):
        pulley_states(d[k], params, out[k])


class CableTerms:
    """
    Per sample and cable: direction, length and the derivative of u by B_i, for the Jacobian.

    ``u`` (N, m, 3) from the leave point to B_i, ``length`` (N, m) the full
    elongated length (pulley arc included), ``proj`` (N, m, 3, 3) = du/dB_i:
    ``(I - u u^T) / L`` for a straight cable, ``(I - u u^T - kappa n n^T) / lf``
    over a pulley (the kernel's). For pulley cables also the pulley plane
    (``h`` radial, ``w`` axis), ``beta``, ``lf``, and ``dz = d . w``, ``dx =
    |d_h| - rho`` of :func:`cdpr_fk.kinetostatics._pulley_core`.
    """

    def __init__(self, model: KinetostaticModel, v: np.ndarray):
        n, m = v.shape[:2]
        self.length = np.linalg.norm(v, axis=2)
        self.u = v / self.length[..., None]
        outer = self.u[..., :, None] * self.u[..., None, :]
        self.proj = (np.eye(3) - outer) / self.length[..., None, None]
        self.rows = np.flatnonzero(model.pulley_radius > 0.0)
        if not len(self.rows):
            return
        state = np.empty((n, m, 12))
        _batch_pulley_states(np.ascontiguousarray(v), model.params, state)
        rows = self.rows
        w = model.pulley_axis[rows][None]                                # (1, p, 3)
        d = v[:, rows]
        self.dz = np.einsum('npa,npa->np', d, np.broadcast_to(w, d.shape))
        radial = d - self.dz[..., None] * w
        self.bxy = np.linalg.norm(radial, axis=2)
        self.h = radial / self.bxy[..., None]
        self.w = np.broadcast_to(w, d.shape)
        self.d = d
        self.rho = model.pulley_radius[rows][None]
        self.dx = self.bxy - self.rho
        u = state[:, rows, 3:6]
        self.lf, self.beta, kappa = state[:, rows, 7], state[:, rows, 8], state[:, rows, 9]
        normal = np.cross(self.w, self.h)
        self.u[:, rows] = u
        self.length[:, rows] = state[:, rows, 6]
        self.proj[:, rows] = ((np.eye(3) - u[..., :, None] * u[..., None, :]
                               - kappa[..., None, None] * normal[..., :, None]
                               * normal[..., None, :]) / self.lf[..., None, None])

    def pulley_terms(self, col: int):
        """
        Differentiate (L, u) of pulley ``self.rows[col]`` by its radius and its axis.

        Returns dL/drho (N,), du/drho (N, 3), dL/dw (N, 3), du/dw (N, 3, 3) (w
        moved freely in R^3; the chart of ``pulley_axis`` is applied by the
        caller). With the angle of M -> B_i, the tangent condition and
        ``L = rho beta + lf`` of :func:`cdpr_fk.kinetostatics._pulley_core`:
        ``dL/drho = beta - sin beta`` (the leave point moves along the cable).
        """
        dz, dx, lf, beta = self.dz[:, col], self.dx[:, col], self.lf[:, col], self.beta[:, col]
        rho, h, w, d = self.rho[0, col], self.h[:, col], self.w[:, col], self.d[:, col]
        bm2 = dx * dx + dz * dz
        cb, sb = np.cos(beta), np.sin(beta)
        turn = cb[:, None] * h - sb[:, None] * w                          # du / dbeta
        dlf_drho = (-dx - rho) / lf
        dbeta_drho = (-dz + lf - rho * dlf_drho) / bm2
        dL_drho = beta - sb
        du_drho = dbeta_drho[:, None] * turn
        # through dx (= |d_h| - rho) and dz (= d . w): d dz / dw = d, d dx / dw = -dz h
        dbeta_ddx = (dz - rho * dx / lf) / bm2
        dbeta_ddz = (-dx - rho * dz / lf) / bm2
        grad_dx = -dz[:, None] * h
        dbeta_dw = dbeta_ddx[:, None] * grad_dx + dbeta_ddz[:, None] * d
        dL_dw = (rho * dbeta_dw + (dx / lf)[:, None] * grad_dx + (dz / lf)[:, None] * d)
        eye = np.eye(3)[None]
        dh_dw = -(w[:, :, None] * d[:, None, :]
                  + dz[:, None, None] * (eye - h[:, :, None] * h[:, None, :])) / self.bxy[
                      :, col, None, None]
        du_dw = (turn[:, :, None] * dbeta_dw[:, None, :] + sb[:, None, None] * dh_dw
                 + cb[:, None, None] * eye)
        return dL_drho, du_drho, dL_dw, du_dw
