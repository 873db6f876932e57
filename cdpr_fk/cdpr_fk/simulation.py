"""
Ground truth: the inverse geometrico-static problem and path generators.

Ground truth must come from the model, but not through the forward solvers
under test: here the pose is (partly) prescribed and the equilibrium is
solved for the remaining coordinates and the tensions; the undeformed
lengths then follow from eq. (3). The forward problem must recover them.

Two protocols:

* ``gravity`` (physically consistent): the external wrench is the platform's
  weight. With m < 6 cables only m pose coordinates can be prescribed, in the
  order x, y, z, psi, theta (m = 4: position and yaw; roll and pitch are
  solved). With m >= 6 the full pose is prescribed and the tensions are the
  least-squares-closest to mid-range satisfying W t = w_e.
* ``fixed_tension`` (the paper's section 6): the full pose and a fixed
  tension vector are prescribed and the wrench is w_e = W(s) t.

Every gravity sample is checked: tensions in [t_min, t_max] and a positive
definite energy Hessian; :attr:`SimulatedPath.valid` says which passed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinetostatics import KinetostaticModel

# Prescribed pose coordinates for m < 6, in order of preference.
_PRESCRIBED_ORDER = (0, 1, 2, 5, 4, 3)


class InfeasiblePose(ValueError):
    """No taut equilibrium exists at a prescribed pose."""


class DegeneratePulley(InfeasiblePose):
    """At a pose some anchor point is within 2 rho of its pulley centre or on its swivel axis."""


def check_pulley_geometry(model: KinetostaticModel, pose) -> None:
    """
    Raise :class:`DegeneratePulley` if the pulley geometry at ``pose`` (6,) is degenerate.

    The exception names the cable(s); nothing for straight cables.
    """
    bad = model.degenerate_cables(pose)
    if bad:
        names = ', '.join(model.robot.cable_names[i] for i in bad)
        raise DegeneratePulley(
            f'pose {np.round(pose, 4).tolist()}: degenerate pulley geometry for cable(s) {names} '
            '(anchor point within 2 pulley radii of the pulley centre, or on the swivel axis)')


@dataclass
class SimulatedPath:
    """
    Ground truth along a path of N samples.

    Attributes
    ----------
    poses : array, shape (N, 6)
    tensions : array, shape (N, m)
    undeformed_lengths : array, shape (N, m)
        What the winch encoders measure (input of the forward problem).
    elongated_lengths : array, shape (N, m)
    wrenches : array, shape (N, 6)
        External wrench [N, N m], base frame.
    stable : array of bool, shape (N,)
        Positive-definite energy Hessian (always True for ``fixed_tension``,
        where no potential exists).
    in_limits : array of bool, shape (N,)
        t_min <= t <= t_max.
    times : array, shape (N,)
        s from the first sample.
    protocol : str

    """

    poses: np.ndarray
    tensions: np.ndarray
    undeformed_lengths: np.ndarray
    elongated_lengths: np.ndarray
    wrenches: np.ndarray
    stable: np.ndarray
    in_limits: np.ndarray
    times: np.ndarray
    protocol: str

    @property
    def valid(self) -> np.ndarray:
        return self.stable & self.in_limits

    def __len__(self) -> int:
        return len(self.poses)


def prescribed_coordinates(num_cables: int) -> tuple[int, ...]:
    """Return the indices of the pose coordinates prescribed under gravity for m cables."""
    return _PRESCRIBED_ORDER[:min(num_cables, 6)]


def gravity_equilibrium(model: KinetostaticModel, pose_guess, tensions_guess=None,
                        max_iterations: int = 50, tolerance: float = 1e-26):
    """
    Solve the inverse geometrico-static problem under gravity.

    The coordinates :func:`prescribed_coordinates` of ``pose_guess`` are kept;
    the others and the tensions are solved from W(s) t = w_e(s).

    Returns
    -------
    pose : array, shape (6,)
    tensions : array, shape (m,)

    Raises
    ------
    DegeneratePulley
        If the pulley geometry at ``pose_guess`` is degenerate (names the cable).
    InfeasiblePose
        If Newton's method does not converge, or converges to negative tensions.

    """
    m = model.num_cables
    pose = np.array(pose_guess, dtype=float)
    check_pulley_geometry(model, pose)
    fixed = prescribed_coordinates(m)
    free = [k for k in range(6) if k not in fixed]
    if m >= 6:
        W = model.wrench_matrix(pose)
        w = model.normalized_wrench(model.gravity_wrench(pose))
        mid = 0.5 * (model.robot.tension_min + model.robot.tension_max)
        # closest to mid-range among W t = w: t = mid + W^+ (w - W mid)
        t = mid + np.linalg.lstsq(W, w - W @ mid, rcond=None)[0]
        if np.abs(W @ t - w).max() > 1e-9 * model.weight:
            raise InfeasiblePose(f'pose {pose.round(4).tolist()}: W t = w_e has no solution')
        return pose, t
    t = (np.array(tensions_guess, dtype=float) if tensions_guess is not None
         else np.full(m, model.weight / m))
    cols = free + list(range(6, 6 + m))
    zeros = np.zeros(m)
    for _ in range(max_iterations):
        r, J = model.residuals_and_jacobian(pose, t, zeros, None)
        res = r[m:]
        if res @ res <= tolerance:
            return _taut(pose, t)
        step = np.linalg.lstsq(J[m:, cols], -res, rcond=None)[0]
        # keep the angular steps bounded: Newton from a poor guess can jump far
        scale = min(1.0, 0.3 / max(np.abs(step[:len(free)]).max(initial=0.0), 1e-12))
        pose[free] += scale * step[:len(free)]
        t += scale * step[len(free):]
    r = model.residuals(pose, t, zeros, None)[m:]
    if r @ r <= 1e-20:
        return _taut(pose, t)
    raise InfeasiblePose(f'pose {pose.round(4).tolist()}: no gravity equilibrium found')


def _taut(pose, tensions):
    if np.any(tensions < 0.0):
        raise InfeasiblePose(f'pose {pose.round(4).tolist()}: the only equilibrium found needs '
                             f'negative tensions {tensions.round(2).tolist()} N '
                             '(no taut equilibrium)')
    return pose, tensions


def spiral_path(model: KinetostaticModel, n: int = 50, radius: float = 0.3,
                z_start: float = 0.7, z_end: float = 1.5, turns: float = 2.0,
                yaw: float = 0.0) -> np.ndarray:
    """
    Return the paper's vertical spiral in the centre of the frame (Fig. 4), shape (n, 6).

    Centred under the centroid of the exit points; roll and pitch are 0 (they
    are solved under the gravity protocol). The paper gives no dimensions:
    radius, heights and turns are ours (within the wrench-feasible workspace
    of the CRAFT-like robot: tensions stay in 1..86 N).
    """
    centre = model.exit_points[:, :2].mean(axis=0)
    u = np.linspace(0.0, 1.0, n)
    angle = 2.0 * np.pi * turns * u
    poses = np.zeros((n, 6))
    poses[:, 0] = centre[0] + radius * np.cos(angle)
    poses[:, 1] = centre[1] + radius * np.sin(angle)
    poses[:, 2] = z_start + (z_end - z_start) * u
    poses[:, 5] = yaw
    return poses


def densify(waypoints: np.ndarray, rate_hz: float, speed: float) -> np.ndarray:
    """
    Resample a polyline of poses (N, 6) at ``rate_hz`` moving at ``speed`` m/s.

    Interpolation is linear in all six coordinates, parametrized by the
    distance travelled by P.
    """
    waypoints = np.asarray(waypoints, dtype=float)
    seg = np.linalg.norm(np.diff(waypoints[:, :3], axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    samples = np.arange(0.0, arc[-1], speed / rate_hz)
    if samples[-1] < arc[-1]:
        samples = np.append(samples, arc[-1])
    return np.stack([np.interp(samples, arc, waypoints[:, k]) for k in range(6)], axis=1)


def simulate_path(model: KinetostaticModel, waypoints: np.ndarray, protocol: str = 'gravity',
                  tensions: np.ndarray | None = None, rate_hz: float | None = None,
                  check_stability: bool = True) -> SimulatedPath:
    """
    Ground truth along waypoints (N, 6) under ``gravity`` or ``fixed_tension``.

    For ``fixed_tension`` the tension vector (m,) defaults to the gravity
    equilibrium tensions at the first waypoint. ``rate_hz`` sets ``times``
    (default: 1 sample per second, as for the paper's 50 static poses).
    """
    waypoints = np.atleast_2d(np.asarray(waypoints, dtype=float))
    n, m = len(waypoints), model.num_cables
    poses = np.empty((n, 6))
    ten = np.empty((n, m))
    wrenches = np.empty((n, 6))
    stable = np.ones(n, dtype=bool)
    if protocol == 'gravity':
        guess_t = None
        guess_free = waypoints[0].copy()
        for k, wp in enumerate(waypoints):
            guess = wp.copy()
            free = [j for j in range(6) if j not in prescribed_coordinates(m)]
            guess[free] = guess_free[free]          # continue from the previous solution
            poses[k], ten[k] = gravity_equilibrium(model, guess, guess_t)
            guess_free, guess_t = poses[k], ten[k]
            wrenches[k] = model.gravity_wrench(poses[k])
    elif protocol == 'fixed_tension':
        if tensions is None:
            tensions = gravity_equilibrium(model, waypoints[0])[1]
        tensions = np.asarray(tensions, dtype=float)
        if tensions.shape != (m,):
            raise ValueError(f'fixed tensions must have shape ({m},), got {tensions.shape}')
        poses[:] = waypoints
        ten[:] = tensions
        for k in range(n):
            wrenches[k] = model.wrench_matrix(poses[k]) @ tensions / model._wrench_norm
    else:
        raise ValueError(f'unknown protocol {protocol!r} (expected gravity or fixed_tension)')
    for k in range(n):
        check_pulley_geometry(model, poses[k])
    elongated = np.stack([model.elongated_lengths(p) for p in poses])
    undeformed = elongated / (1.0 + ten / model.axial_stiffness)
    robot = model.robot
    in_limits = np.all((ten >= robot.tension_min) & (ten <= robot.tension_max), axis=1)
    if protocol == 'gravity' and check_stability:
        stable = np.array([model.stability_eigenvalue(p, la) > 0.0
                           for p, la in zip(poses, undeformed)])
    times = np.arange(n) / (rate_hz if rate_hz else 1.0)
    return SimulatedPath(poses=poses, tensions=ten, undeformed_lengths=undeformed,
                         elongated_lengths=elongated, wrenches=wrenches, stable=stable,
                         in_limits=in_limits, times=times, protocol=protocol)
