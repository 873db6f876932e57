"""
Outcome of a forward solve: the status table and the acceptance constants.

One table for Python (:attr:`cdpr_fk.solver_base.FKResult.status`, the
nodes' diagnostics) and the compiled entries (numba freezes the integer
codes below into the kernels at compile time). A code is the index of its
name in :data:`STATUS_NAMES`; precedence (the first that applies):
invalid_input, non_finite, degenerate_pulley, not_converged, slack,
overstretched, unstable. 0 (``ok``) is exactly ``FKResult.acceptable``.
"""
from __future__ import annotations

#: Every outcome of a solve, index = status code.
STATUS_NAMES = ('ok', 'invalid_input', 'non_finite', 'not_converged', 'slack', 'overstretched',
                'degenerate_pulley', 'unstable')

STATUS_OK = STATUS_NAMES.index('ok')
#: A length or wrench of the message is missing, NaN/inf or a length <= 0.
STATUS_INVALID_INPUT = STATUS_NAMES.index('invalid_input')
#: The solution has a NaN or inf.
STATUS_NON_FINITE = STATUS_NAMES.index('non_finite')
#: The loss stayed above the solver's threshold.
STATUS_NOT_CONVERGED = STATUS_NAMES.index('not_converged')
#: A converged solution needs a negative (compressive) tension: the cable went slack.
STATUS_SLACK = STATUS_NAMES.index('slack')
#: A cable strain above MAX_STRAIN.
STATUS_OVERSTRETCHED = STATUS_NAMES.index('overstretched')
#: An anchor point within 2 pulley radii of its pulley's centre or on its swivel axis.
STATUS_DEGENERATE_PULLEY = STATUS_NAMES.index('degenerate_pulley')
#: An equilibrium that is not stable (energy Hessian not positive definite) or flipped
#: (platform z axis pointing down, R[2, 2] <= 0).
STATUS_UNSTABLE = STATUS_NAMES.index('unstable')

#: Loss at or below which a solve counts as converged. Loss 1e-12 bounds the
#: length residuals by r * 1e-6 = 0.4 um and the wrench residuals by
#: 1e-6 m_E g / sqrt(mu) = 1e-5 N (CRAFT-like robot): two to three orders of
#: magnitude below the 0.01 mm / 0.01 N accuracy targets.
DEFAULT_ACCEPT_LOSS = 1e-12

#: Largest cable strain t / (E_0 A_0) of an acceptable solution. Steel and
#: polymer cables leave their linear elastic range well below 5 %.
MAX_STRAIN = 0.05

#: Smallest relative pivot d_j / H_jj of the LDL^T factorization of the energy
#: Hessian (:func:`cdpr_fk.dense_solve.ldl_min_pivot`) of a stable equilibrium:
#: below it the Hessian is taken as not positive definite. These are the pivots
#: of the Hessian scaled to a unit diagonal, in (0, 1] when it is positive
#: definite; the bound only keeps rounding noise of a singular (neutral)
#: Hessian from passing as stable.
STABILITY_PIVOT_MIN = 1e-10
