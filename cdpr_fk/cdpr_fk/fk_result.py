"""
The outcome of one forward solve (:class:`FKResult`) and how one is assembled.

Every solver returns an :class:`FKResult`; the fused entries build theirs
from their output buffer (:meth:`FKResult.from_output`), the others through
:func:`make_result`. ``acceptable`` (the only results a node publishes) is
the status ``ok`` of :mod:`cdpr_fk.status`: converged, finite, taut,
plausible strain, no degenerate pulley, and a stable, upright equilibrium.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import time

from numba import njit
import numpy as np

from .fused_output import OUT_ITERATIONS, OUT_LOSS, OUT_STATUS, output_tail
from .kinetostatics import KinetostaticModel
from .status import (MAX_STRAIN, STATUS_DEGENERATE_PULLEY, STATUS_INVALID_INPUT, STATUS_OK,
                     STATUS_SLACK, STATUS_UNSTABLE)
from .stiffness import canonical_angles_into


@dataclass(eq=False)
class FKResult:
    """
    Outcome of one forward geometrico-static solve (any solver).

    Attributes
    ----------
    pose : array, shape (6,)
        [x, y, z, phi, theta, psi] of P in the base frame, m and rad.
    tensions : array, shape (m,)
        Cable tensions, N.
    iterations : int
        Solver iterations (function evaluations for ``lsq``).
    loss : float
        Final loss, eq. (10).
    converged : bool
        loss at most the solver's threshold.
    residuals : array, shape (m+6,)
        The model's dimensionless residuals at the solution.
    min_hessian_eigenvalue : float
        Smallest eigenvalue of the energy Hessian (> 0: stable); nan if not computed.
    wrench : array (6,) or None
        The external wrench the solve used (None: gravity at the centre of mass).
    unstable_reason : str
        Why the stability gate refused the equilibrium ('' if it passed or was
        not reached): flipped, or a Hessian that is not positive definite
        (:meth:`KinetostaticModel.instability`).

    Derived (properties): ``elongated_lengths`` (m,) m; ``length_residuals``
    (m,) m = l_hat - xi(s, t); ``wrench_residuals`` (6,) N and N m = w_e - W t;
    ``slack``, ``below_min``, ``above_max`` (m,) bool; ``max_strain``;
    ``taut``, ``finite``, ``plausible``, ``status``, ``slack_cables``.
    ``acceptable`` (converged, finite, taut, plausible, and a stable, upright
    equilibrium: the only results a node publishes) is computed at construction.

    """

    pose: np.ndarray
    tensions: np.ndarray
    iterations: int
    loss: float
    converged: bool
    residuals: np.ndarray
    undeformed_lengths: np.ndarray = field(repr=False)
    model: KinetostaticModel = field(repr=False)
    solve_time: float = 0.0
    solver: str = ''
    message: str = ''
    min_hessian_eigenvalue: float = float('nan')
    wrench: np.ndarray | None = field(default=None, repr=False)
    acceptable: bool = field(init=False)
    #: Index of the first cable whose pulley geometry is degenerate at ``pose``, -1 if none
    #: (for a result of :meth:`from_output`: also -1 where a failure of higher precedence,
    #: invalid input or a non-finite value, stopped the checks first).
    degenerate_cable: int = field(init=False)
    unstable_reason: str = field(init=False, default='')

    def __post_init__(self):
        # Computed once, in compiled code: this is checked for every message at 1 kHz.
        self.acceptable = bool(self.converged) and _finite_taut_plausible(
            self.pose, self.tensions, self.model.axial_stiffness, MAX_STRAIN)
        self._check_pulleys(self.model.first_degenerate_cable(self.pose))
        if self.acceptable:
            self._gate()
        self._explain()

    def _check_pulleys(self, cable: int) -> None:
        # A pose whose anchor point is inside or on the axis of a pulley: the model
        # clamps there, so such a "solution" is not one (status degenerate_pulley).
        # (compiled; a NaN pose is not degenerate)
        self.degenerate_cable = cable
        if self.degenerate_cable >= 0:
            self.acceptable = False
            self.message += (f'; degenerate pulley geometry at cable '
                             f'{self.model.robot.cable_names[self.degenerate_cable]} '
                             '(anchor point within 2 pulley radii of the pulley centre, '
                             'or on the swivel axis)')

    def _gate(self) -> None:
        """Run the stability gate (flipped, not positive definite) and say why it refused."""
        reason, eig = self.model.instability(self.pose, self.tensions, self.undeformed_lengths,
                                             self.wrench)
        self.unstable_reason = reason
        if reason:
            self.acceptable = False
            self.min_hessian_eigenvalue = eig
            self.message += f'; {reason}'

    def _explain(self) -> None:
        """Name the slack cables in the message of a converged result that needs them."""
        if self.converged and not self.acceptable and self.status == 'slack':
            self.message += f'; {self.slack_cables_text()}'

    @classmethod
    def from_output(cls, model: KinetostaticModel, out: np.ndarray, undeformed_lengths,
                    solver: str, accept_loss: float, solve_time: float,
                    message: str = '', wrench=None) -> 'FKResult':
        """
        Build a result from a fused entry's output buffer (see :func:`output_size`).

        One copy of the buffer (pose, tensions and residuals are views of it);
        ``acceptable`` is the status code the compiled entry computed, the same
        test as :meth:`__post_init__` (a test checks that they agree), and the
        checks are not run again: only a failed one is explained (the
        degenerate cable, the slack cables, why the gate refused, from
        ``wrench``, the wrench of the solve, None for gravity).
        """
        m = model.num_cables
        n = m + 6
        c = out.copy()
        tail = output_tail(m)
        loss = float(c[tail + OUT_LOSS])
        iterations = int(c[tail + OUT_ITERATIONS])
        status = int(c[tail + OUT_STATUS])
        converged = status != STATUS_INVALID_INPUT and loss <= accept_loss
        if not message:
            message = 'converged' if converged else 'loss above threshold'
        result = object.__new__(cls)
        result.__dict__ = {
            'pose': c[:6], 'tensions': c[6:n], 'iterations': iterations, 'loss': loss,
            'converged': converged, 'residuals': c[n:2 * n],
            'undeformed_lengths': undeformed_lengths, 'model': model, 'solve_time': solve_time,
            'solver': solver, 'message': message, 'min_hessian_eigenvalue': math.nan,
            'wrench': wrench, 'acceptable': status == STATUS_OK, 'unstable_reason': ''}
        result._check_pulleys(model.first_degenerate_cable(result.pose)
                              if status == STATUS_DEGENERATE_PULLEY else -1)
        if status == STATUS_UNSTABLE:
            result._gate()
            if not result.unstable_reason:    # borderline: the compiled gate's Hessian decided
                result.unstable_reason = 'unstable equilibrium (at the limit of the gate)'
                result.message += f'; {result.unstable_reason}'
        elif status == STATUS_SLACK:
            result._explain()
        return result

    @property
    def slack_cables(self) -> list[str]:
        """Names of the cables with a negative tension (the model's cable pushes), worst first."""
        names = self.model.robot.cable_names
        return [names[i] for i in self._slack_order()]

    def _slack_order(self) -> np.ndarray:
        """Return the indices of the negative tensions, most negative first."""
        slack = np.flatnonzero(self.tensions < 0.0)
        return slack[np.argsort(self.tensions[slack], kind='stable')]

    def slack_cables_text(self) -> str:
        """Return one clause naming the slack cables and their tensions."""
        names = self.model.robot.cable_names
        items = ', '.join(f'{names[i]} ({self.tensions[i]:.3g} N)' for i in self._slack_order())
        return f'no taut equilibrium: cable(s) went slack: {items}'

    @property
    def length_residuals(self) -> np.ndarray:
        return self.residuals[:self.model.num_cables] * self.model.r

    @property
    def wrench_residuals(self) -> np.ndarray:
        return self.model.split_residuals(self.residuals)[1]

    @property
    def elongated_lengths(self) -> np.ndarray:
        """l_i(s) (eq. 7), from xi = l_hat - length residual and eq. 3 (no second IK)."""
        with np.errstate(all='ignore'):
            return ((self.undeformed_lengths - self.length_residuals)
                    * (1.0 + self.tensions / self.model.axial_stiffness))

    @property
    def slack(self) -> np.ndarray:
        return self.tensions < 0.0

    @property
    def below_min(self) -> np.ndarray:
        return self.tensions < self.model.robot.tension_min

    @property
    def above_max(self) -> np.ndarray:
        return self.tensions > self.model.robot.tension_max

    @property
    def max_strain(self) -> float:
        with np.errstate(all='ignore'):
            strain = float(np.max(self.tensions / self.model.axial_stiffness, initial=0.0))
        return strain if np.isfinite(strain) else float('inf')

    @property
    def taut(self) -> bool:
        """No cable is slack (every tension >= 0)."""
        return bool(self.tensions.min(initial=0.0) >= 0.0) and not np.isnan(self.tensions).any()

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.pose).all() and np.isfinite(self.tensions).all())

    @property
    def plausible(self) -> bool:
        """
        Cable strains t / (E_0 A_0) at most :data:`MAX_STRAIN`.

        A converged solution may need cables stretched far beyond any real
        cable's elastic range (e.g. lengths far too short for the frame); the
        massless linear-elastic model means nothing there.
        """
        return self.max_strain <= MAX_STRAIN

    @property
    def status(self) -> str:
        """
        Return one word for diagnostics.

        One of :data:`STATUS_NAMES`: ok, invalid_input, non_finite,
        degenerate_pulley, not_converged, slack, overstretched or unstable.
        """
        if self.message.startswith('invalid input'):
            return 'invalid_input'
        if not self.finite:
            return 'non_finite'
        if self.degenerate_cable >= 0:
            return 'degenerate_pulley'
        if not self.converged:
            return 'not_converged'
        if not self.taut:
            return 'slack'
        if not self.plausible:
            return 'overstretched'
        if self.unstable_reason:
            return 'unstable'
        return 'ok'


@njit(cache=True)
def _finite_taut_plausible(pose, tensions, axial_stiffness, max_strain):
    """
    Every pose and tension finite, every tension >= 0, every strain <= max_strain.

    (A NaN fails every comparison, so it is caught by the tension tests.)
    """
    if tensions.size == 0:
        return False
    for k in range(pose.size):
        if not math.isfinite(pose[k]):
            return False
    for i in range(tensions.size):
        if not (tensions[i] >= 0.0 and tensions[i] <= max_strain * axial_stiffness[i]):
            return False
    return True


def make_result(model: KinetostaticModel, pose, tensions, undeformed_lengths, wrench,
                iterations: int, started: float, solver: str, accept_loss: float,
                message: str = '', residuals: np.ndarray | None = None,
                loss: float | None = None) -> FKResult:
    """
    Assemble an :class:`FKResult` from a solution (residuals and loss computed if not given).

    The angles are made canonical (:func:`cdpr_fk.stiffness.canonical_angles_into`:
    the same rotation, pitch in [-pi/2, pi/2], every angle in (-pi, pi]) and
    the result goes through the stability gate with ``wrench``.
    """
    pose = np.array(pose, dtype=float)
    tensions = np.asarray(tensions, dtype=float)
    if residuals is None:
        with np.errstate(all='ignore'):
            residuals = model.residuals(pose, tensions, undeformed_lengths, wrench)
    canonical_angles_into(pose[3:6])
    if loss is None:
        loss = float(residuals @ residuals)
    if loss != loss:      # NaN
        loss = float('inf')
    converged = loss <= accept_loss
    if not message:
        message = 'converged' if converged else 'loss above threshold'
    return FKResult(pose=pose, tensions=tensions, iterations=int(iterations), loss=loss,
                    converged=converged, residuals=residuals,
                    undeformed_lengths=undeformed_lengths, model=model,
                    solve_time=time.perf_counter() - started, solver=solver, message=message,
                    wrench=None if wrench is None else np.asarray(wrench, dtype=float))
