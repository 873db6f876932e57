"""
The cold start: the stable, upright, lowest-energy equilibrium without an initial pose.

Damped Newton (:func:`cdpr_fk.newton.newton_solve`) from 20 starting poses
spread under the exit points; the first message of a node without a usable
initial pose, and the re-seed after failures or an unstable result, go
through :func:`cold_start`.
"""
from __future__ import annotations

import time

import numpy as np

from .kinetostatics import KinetostaticModel
from .newton import newton_solve
from .solver_base import (as_length_array, DEFAULT_ACCEPT_LOSS, FKResult, initial_tensions,
                          invalid_input, make_result, MAX_STRAIN)
from .stiffness import canonical_angles_into


def _start_poses(model: KinetostaticModel, undeformed_lengths) -> list[np.ndarray]:
    """
    Return starting poses spread over the workspace under the exit points.

    Positions: the centroid of the exit points' footprint and four points
    halfway to its edges; at each, the height that best matches the measured
    lengths with the platform level; yaw 0 and a quarter and half turn.
    """
    a = model.exit_points
    la = np.asarray(undeformed_lengths, float)
    centre = a[:, :2].mean(axis=0)
    half_span = 0.25 * (a[:, :2].max(axis=0) - a[:, :2].min(axis=0))
    offsets = [np.zeros(2), np.array([half_span[0], 0.0]), np.array([-half_span[0], 0.0]),
               np.array([0.0, half_span[1]]), np.array([0.0, -half_span[1]])]
    b = model.anchor_points
    poses = []
    for yaw in (0.0, 0.5 * np.pi, -0.5 * np.pi, np.pi):
        c, s = np.cos(yaw), np.sin(yaw)
        rb = b @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        for off in offsets:
            xy = centre + off
            # height per cable if it alone set z: z = a_z - sqrt(l^2 - d_xy^2) - (R b)_z
            dxy = xy + rb[:, :2] - a[:, :2]
            under = la**2 - np.einsum('ij,ij->i', dxy, dxy)
            z_each = a[:, 2] - rb[:, 2] - np.sqrt(np.maximum(under, 0.0))
            poses.append(np.array([xy[0], xy[1], float(np.max(z_each)), 0.0, 0.0, yaw]))
    return poses


def cold_start(model: KinetostaticModel, undeformed_lengths, wrench=None,
               accept_loss: float = DEFAULT_ACCEPT_LOSS, max_iterations: int = 60) -> FKResult:
    """
    Find the physically right equilibrium for given lengths, without an initial pose.

    Method: damped Newton/LM (:func:`newton_solve`) from each pose of
    :func:`_start_poses`, tensions started from W t = w_e. A converged,
    distinct solution (angles canonical) is a candidate if every cable is
    taut, no strain exceeds MAX_STRAIN and no pulley is degenerate; only the
    candidates that pass the stability gate (stable, upright:
    :meth:`KinetostaticModel.instability`) are kept, those with tensions in
    [t_min, t_max] preferred, and of these the one of lowest potential
    energy is returned (``min_hessian_eigenvalue``: the smallest eigenvalue
    of its analytic energy Hessian).

    When none is kept the result is not acceptable and says why: status
    ``unstable`` if taut candidates were found (the lowest-energy one; the
    message names how many and why each was refused, and the cables in
    compression of any other solution), else ``slack`` if some start
    converged only with cables in compression (the message names them, most
    compressed first), else ``converged=False`` (no start converged; NaN pose).
    """
    started = time.perf_counter()
    la = as_length_array(undeformed_lengths)
    m = model.num_cables
    problem = invalid_input(model, la, wrench)
    if problem:
        return make_result(model, np.full(6, np.nan), np.full(m, np.nan), np.full(m, np.nan),
                           None, 0, started, 'cold_start', accept_loss,
                           message=f'invalid input: {problem}')
    candidates, refused, slack = [], [], []
    total_iterations = 0
    with np.errstate(all='ignore'):
        for pose0 in _start_poses(model, la):
            t0 = initial_tensions(model, pose0, wrench)
            y, r, it = newton_solve(model, la, wrench, pose0, t0, max_iterations=max_iterations)
            total_iterations += it
            loss = float(r @ r)
            pose, t = y[:6].copy(), y[6:]
            canonical_angles_into(pose[3:6])
            if not (np.isfinite(loss) and loss <= accept_loss and np.isfinite(y).all()):
                continue
            seen = candidates + refused + slack
            if any(np.allclose(pose, c[0], atol=1e-6) for c in seen):
                continue
            if not np.all(t >= 0.0):
                slack.append((pose, t, loss))
                continue
            if not (np.all(t <= MAX_STRAIN * model.axial_stiffness)
                    and model.first_degenerate_cable(pose) < 0):
                continue
            energy = model.potential_energy(pose, la, wrench)
            reason, _ = model.instability(pose, t, la, wrench)
            if reason:
                refused.append((pose, t, energy, reason))
                continue
            in_range = bool(np.all(t >= model.robot.tension_min)
                            and np.all(t <= model.robot.tension_max))
            candidates.append((pose, t, in_range, energy))
    if candidates:
        best = min(candidates, key=lambda c: (not c[2], c[3]))
        result = make_result(model, best[0], best[1], la, wrench, total_iterations, started,
                             'cold_start', accept_loss,
                             message=f'{_count(len(candidates), "stable equilibri")} found'
                                     f'{_refusals(refused)}; lowest-energy one kept')
        H = model.stiffness_matrix(result.pose, result.tensions, la, wrench)
        result.min_hessian_eigenvalue = float(np.linalg.eigvalsh(H)[0])
        return result
    if refused:
        best = min(refused, key=lambda c: c[2])
        result = make_result(model, best[0], best[1], la, wrench, total_iterations, started,
                             'cold_start', accept_loss)
        result.message = (f'no stable upright equilibrium: '
                          f'{_count(len(refused), "taut equilibri")} found, every one '
                          f'refused{_refusals(refused)}{_compressed(model, slack)}')
        return result
    if slack:
        best = min(slack, key=lambda c: c[2])
        return make_result(model, best[0], best[1], la, wrench, total_iterations, started,
                           'cold_start', accept_loss,
                           message=f'no taut equilibrium: {_count(len(slack), "equilibri")} '
                                   'found, each with a cable in compression')
    return make_result(model, np.full(6, np.nan), np.full(m, np.nan), la, wrench,
                       total_iterations, started, 'cold_start', accept_loss,
                       message='no equilibrium found from any start')


def _refusals(refused) -> str:
    """': #1 at (x, y, z, roll, pitch) ...: reason; ...' for the refused candidates, or ''."""
    if not refused:
        return ''
    items = [f'#{k + 1} at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f} m, roll '
             f'{np.degrees(p[3]):.1f}, pitch {np.degrees(p[4]):.1f} deg): {reason}'
             for k, (p, _, _, reason) in enumerate(refused)]
    return f' (refused: {"; ".join(items)})'


def _count(k: int, stem: str) -> str:
    """'1 stable equilibrium', '3 stable equilibria'."""
    return f'{k} {stem}{"um" if k == 1 else "a"}'


def _compressed(model: KinetostaticModel, slack) -> str:
    """'; k more with cables in compression (names)' for the slack solutions, or ''."""
    if not slack:
        return ''
    cables = model.robot.cable_names
    names = sorted({cables[i] for _, t, _ in slack for i in np.flatnonzero(t < 0)})
    return (f'; {_count(len(slack), "other equilibri")} with a cable in compression '
            f'({", ".join(names)})')
