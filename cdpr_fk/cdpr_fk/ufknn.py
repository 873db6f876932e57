"""
The Unsupervised Forward Kinematics Neural Network (UFKNN) of Mishra & Caro 2022.

A one-hidden-layer sigmoid network (eq. 18)

    y = y_ref + S * (V sigma(W x_n + B)),   x_n = (x - x_ref) / x_scale,

maps the input ``x = [l_hat (m), w_e (6)]`` to ``y = [s (6), t (m)]``. It is
trained without labels on the geometrico-static loss (eq. 10) of the current
message only, and its weights are kept from one message to the next
(Algorithm 1: the warm start is the network itself).

Normalization (the paper's "(A)" on the input is not specified): inputs are
offsets from the first message scaled by r (lengths), m_E g (forces) and
m_E g r (torques); outputs are offsets from the first solution scaled by r
(position), 1 rad (angles) and m_E g / m (tensions). ``y_ref`` and ``x_ref``
are fixed at :meth:`UFKNN.initialize`; the weights are random (seeded) with V
projected so that the first output is exactly ``y_ref``.

Optimizers:

* ``sgd`` — the paper's update, eqs. (15)-(17): theta <- theta - alpha dL/dtheta,
  stopped when L <= loss_threshold (Table 1: alpha 1e-4, mu 50,
  threshold 0.0015, h 160) or after ``max_iterations``.
* ``lm`` (default) — Gauss-Newton / Levenberg-Marquardt in weight space. With
  J_theta = J_y dy/dtheta ((m+6) x n_theta) the minimum-norm damped step is
  d_theta = -J_theta^T (J_theta J_theta^T + lambda I)^-1 r, and
  J_theta J_theta^T = J_y K J_y^T with the network's (m+6) x (m+6) kernel
  K = dy/dtheta dy/dtheta^T, which has a closed form for one input:
  K = S (|sigma|^2 I + (1 + |x_n|^2) V diag(sigma'^2) V^T) S.
  So each iteration needs one (m+6) x (m+6) solve; as lambda -> 0 the
  output moves by the Newton step -J_y^-1 r.
"""
from __future__ import annotations

from numba import njit
import numpy as np

from .kinetostatics import KinetostaticModel
from .model_kernel import MODEL_WORK_SIZE
from .solver_base import (
    as_length_array,
    DEFAULT_ACCEPT_LOSS,
    finish_output,
    finish_work_size,
    FKResult,
    FusedSolver,
    initial_tensions,
    MAX_STRAIN,
    message_input_ok,
    output_size,
    PackedArrays,
    segment,
    segment2d,
    STATUS_OK,
    write_invalid_output,
)
# the compiled layers and optimizers (re-exported: their home is cdpr_fk.ufknn_kernels)
from .ufknn_kernels import (  # noqa: F401
    _FAST, _gram_lower, _hidden, _lm_core, _normalized_input, _output, _sgd_core, _sigmoid,
    _sigmoid_vector)

#: Table 1 of the paper.
PAPER_SETTINGS = {'hidden_nodes': 160, 'optimizer': 'sgd', 'learning_rate': 1e-4,
                  'mu': 50.0, 'loss_threshold': 0.0015}

_DEFAULT_THRESHOLD = {'lm': 1e-12, 'sgd': PAPER_SETTINGS['loss_threshold']}
_DEFAULT_MAX_ITERATIONS = {'lm': 50, 'sgd': 20000}


class UFKNN(FusedSolver):
    """
    Warm-started UFKNN solver (Algorithm 1) with ``sgd`` or ``lm`` updates.

    Parameters
    ----------
    model : KinetostaticModel
        Supplies the loss and its Jacobian. If ``mu`` is given and differs
        from ``model.mu``, a model with that mu is used.
    hidden_nodes : int
        h (Table 1: 160).
    optimizer : {"lm", "sgd"}
    learning_rate : float
        alpha of eqs. (15)-(17), used by ``sgd`` (Table 1: 1e-4).
    loss_threshold : float
        Stop when the loss (10) is at or below it; a result is converged when
        its loss is at most this (or 1e-12 if larger). Defaults: 1e-12 for
        ``lm`` (length residuals <= 0.4 um, wrench residuals <= 1e-5 N; on the
        dense spiral the measured pose error at this threshold is below 1e-4 mm),
        0.0015 for ``sgd`` (Table 1).
    max_iterations : int
        Iteration cap per message (defaults: 50 ``lm``, 20000 ``sgd``).
    step_tolerance : float
        ``lm`` also stops when the output step is below this, relative.
    seed : int
        Seed of the random initial weights.

    The settings are read at construction. All state (two weight sets, the
    normalization, the damping) lives in one packed array that the compiled
    per-message entry :func:`_ufknn_message` reads and updates.

    """

    name = 'ufknn'

    def __init__(self, model: KinetostaticModel, hidden_nodes: int = 160, optimizer: str = 'lm',
                 learning_rate: float = 1e-4, mu: float | None = None,
                 loss_threshold: float | None = None, max_iterations: int | None = None,
                 step_tolerance: float = 1e-13, seed: int = 0,
                 accept_loss: float = DEFAULT_ACCEPT_LOSS):
        if mu is not None and float(mu) != model.mu:
            model = KinetostaticModel(model.robot, mu=float(mu))
        if optimizer not in ('lm', 'sgd'):
            raise ValueError(f'unknown UFKNN optimizer {optimizer!r} (expected lm or sgd)')
        if int(hidden_nodes) < 1:
            raise ValueError(f'hidden_nodes must be >= 1, got {hidden_nodes}')
        threshold = (_DEFAULT_THRESHOLD[optimizer] if loss_threshold is None
                     else float(loss_threshold))
        self._ready = False
        super().__init__(model, accept_loss=max(threshold, accept_loss))
        self.name = 'ufknn' if optimizer == 'lm' else 'ufknn_sgd'
        self.hidden_nodes = h = int(hidden_nodes)
        self.optimizer = optimizer
        self.learning_rate = float(learning_rate)
        self.loss_threshold = threshold
        self.max_iterations = int(_DEFAULT_MAX_ITERATIONS[optimizer] if max_iterations is None
                                  else max_iterations)
        self.step_tolerance = float(step_tolerance)
        self.seed = int(seed)
        m = model.num_cables
        n = model.num_unknowns
        r, weight = model.r, model.weight
        self.x_scale = np.concatenate([np.full(m, r), np.full(3, weight), np.full(3, weight * r)])
        self.y_scale = np.concatenate([np.full(3, r), np.ones(3), np.full(m, weight / m)])
        self._gravity_input = model.gravity_wrench()
        set_size = 2 * n * h + h
        packed = PackedArrays([(10,), (18,), (m,), model.params.shape, (n,), (n,), (n,), (n,),
                               (2,), (set_size,), (set_size,), (_workspace_size(n, h),),
                               (output_size(m),)])
        self._blob = packed.blob
        # one compiled call per message (Algorithm 1's loop): it reads the current weights and
        # trains the spare set, which becomes the current one only if the result is acceptable,
        # so a bad message never poisons the warm start (and nothing is copied in Python)
        self._kernel = _ufknn_message
        (settings, consts, ea, params, self._x_ref, x_scale, self._y_ref, y_scale, self._state,
         set0, set1, _, out) = packed.views
        self._sets = (set0, set1)
        wrench_n, use_com = model.wrench_input(None)
        settings[:] = (0.0 if optimizer == 'lm' else 1.0, threshold, self.max_iterations,
                       self.step_tolerance, self.learning_rate, self.accept_loss, MAX_STRAIN,
                       model.r, float(use_com), h)
        consts[:] = np.concatenate([self._gravity_input, wrench_n,
                                    model.normalized_wrench(np.ones(6))])
        ea[:] = model.axial_stiffness
        params[:] = model.params
        x_scale[:] = self.x_scale
        y_scale[:] = self.y_scale
        self._state[:] = (0.0, 1e-9)
        self._use_output(out)

    # ----------------------------------------------------------- state
    @property
    def _lam(self) -> float:
        """Damping the next ``lm`` message starts with."""
        return float(self._state[1])

    def _weights(self, which: int = 0):
        """Return views (W^T (n, h), B (h,), V (n, h)) of the current (0) or spare (1) set."""
        n, h = self.model.num_unknowns, self.hidden_nodes
        row = self._sets[int(self._state[0]) if which == 0 else 1 - int(self._state[0])]
        return (row[:n * h].reshape(n, h), row[n * h:n * h + h], row[n * h + h:].reshape(n, h))

    def get_state(self):
        """(W (h, n), B (h,), V (m+6, h), x_ref, y_ref), copies; None before initialize."""
        if not self._ready:
            return None
        WT, B, V = self._weights()
        return (WT.T.copy(), B.copy(), V.copy(), self._x_ref.copy(), self._y_ref.copy())

    def set_state(self, state) -> None:
        self._set_net(state)

    def _set_net(self, net) -> None:
        if net is None:
            self._ready = False
            return
        W, B, V, x_ref, y_ref = net
        WT_c, B_c, V_c = self._weights()
        WT_c[:] = np.asarray(W).T
        B_c[:] = B
        V_c[:] = V
        self._x_ref[:] = x_ref
        self._y_ref[:] = y_ref
        self._ready = True

    def _wrench_input(self, wrench) -> np.ndarray:
        """Return the wrench part of the network input: the weight at zero orientation if None."""
        return self._gravity_input if wrench is None else np.asarray(wrench, float)

    def _input(self, undeformed_lengths, wrench) -> np.ndarray:
        return np.concatenate([np.asarray(undeformed_lengths, float), self._wrench_input(wrench)])

    def initialize(self, pose, tensions, undeformed_lengths, wrench=None) -> FKResult:
        """
        Draw random weights, output centred on the given first pose, then train.

        Training on the first message is the paper's "pre-iterations".
        """
        pose = np.asarray(pose, dtype=float)
        if tensions is None:
            tensions = initial_tensions(self.model, pose, wrench)
        rng = np.random.default_rng(self.seed)
        n_in = self.model.num_unknowns
        h = self.hidden_nodes
        W = rng.normal(0.0, 1.0 / np.sqrt(n_in), (h, n_in))
        B = rng.normal(0.0, 1.0, h)
        V = rng.normal(0.0, 1.0 / np.sqrt(h), (n_in, h))
        x_ref = self._input(undeformed_lengths, wrench)
        y_ref = np.concatenate([pose, np.asarray(tensions, float)])
        sig = np.empty(h)
        _sigmoid_vector(B, sig, np.empty(h))             # the hidden layer at x_n = 0
        V -= np.outer(V @ sig, sig) / (sig @ sig)        # output offset 0 at the first input
        self._set_net((W, B, V, x_ref, y_ref))
        self._state[1] = 1e-9
        result = self.solve(undeformed_lengths, wrench)
        if not result.acceptable:
            self._set_net(None)
        return result

    # ----------------------------------------------------------- network
    def predict(self, undeformed_lengths, wrench=None) -> np.ndarray:
        """Return the network's output y = [s, t] (6+m,) for an input, without training."""
        y = np.empty(self.model.num_unknowns)
        _ufknn_predict(self._blob, as_length_array(undeformed_lengths),
                       np.ascontiguousarray(self._wrench_input(wrench), dtype=float), y)
        return y


@njit(cache=True)
def _core_workspace_size(n, h):
    """Scratch floats of the optimizers: 8 h-vectors, n x h, 4 n x n, 8 n, the model's, n x n."""
    return 8 * h + n * h + 4 * n * n + 8 * n + MODEL_WORK_SIZE + n * n


def _workspace_size(n: int, h: int) -> int:
    """Scratch floats of the per-message kernels: 6, the optimizers', finish_output's."""
    return 6 + _core_workspace_size(n, h) + finish_work_size(n - 6)


# segments of the UFKNN's packed arrays
(_SETTINGS, _CONSTS, _EA, _PARAMS, _XREF, _XSCALE, _YREF, _YSCALE, _STATE, _SET0, _SET1, _WORK,
 _OUT) = range(13)


@njit(cache=True)
def _weight_set(blob, which, n, h):
    """Flat views W^T (n h,), B (h,), V (n h,) of weight set ``which`` (0 or 1)."""
    w = segment(blob, _SET0 + which)
    return w[:n * h], w[n * h:n * h + h], w[n * h + h:]


@njit(cache=True)
def _ufknn_predict(blob, lengths_hat, wrench_in, y):
    """Compute the current network's output for one input, into ``y`` (n,)."""
    work = segment(blob, _WORK)
    h = int(segment(blob, _SETTINGS)[9])
    n = y.size
    WT, B, V = _weight_set(blob, int(segment(blob, _STATE)[0]), n, h)
    xn = work[:n]
    z = work[n:n + h]
    _normalized_input(lengths_hat, wrench_in, segment(blob, _XREF), segment(blob, _XSCALE), xn)
    _hidden(WT, B, xn, z)
    _sigmoid_vector(z, z, work[n + h:n + 2 * h])
    _output(V, z, segment(blob, _YREF), segment(blob, _YSCALE), y)


@njit(cache=True)
def _ufknn_message(blob, lengths_hat, wrench, has_wrench):
    """
    One message of :class:`UFKNN`, input checks to results, in one compiled call.

    ``blob`` segments (:class:`PackedArrays`): settings [optimizer (0 lm,
    1 sgd), loss_threshold, max_iterations, step_tolerance, learning_rate,
    accept_loss, max_strain, r, use_com (gravity), h]; constants (18,): the
    network's wrench input without a wrench (the weight at zero orientation),
    the normalized gravity wrench, the wrench normalization; the axial
    stiffness (m,); the model's params; x_ref, x_scale, y_ref, y_scale (n,
    each); state [current weight set (0/1), damping]; the two weight sets
    (W^T, B, V flat); scratch memory; the output (:func:`output_size`). The
    spare set is trained; it becomes the current one only if the result is
    acceptable.
    Returns the status code.
    """
    settings = segment(blob, _SETTINGS)
    consts = segment(blob, _CONSTS)
    state = segment(blob, _STATE)
    work = segment(blob, _WORK)
    out = segment(blob, _OUT)
    m = segment(blob, _EA).size
    n = m + 6
    if not message_input_ok(lengths_hat, wrench, has_wrench, m):
        return write_invalid_output(out, m)
    h = int(settings[9])
    wrench_n = work[:6]
    use_com = False
    if has_wrench:
        wrench_in = wrench
        for k in range(6):
            wrench_n[k] = wrench[k] * consts[12 + k]
    else:
        wrench_in = consts[0:6]
        wrench_n[:] = consts[6:12]
        use_com = settings[8] != 0.0
    current = int(state[0])
    WT_in, B_in, V_in = _weight_set(blob, current, n, h)
    WT, B, V = _weight_set(blob, 1 - current, n, h)
    params = segment2d(blob, _PARAMS)
    x_ref, x_scale = segment(blob, _XREF), segment(blob, _XSCALE)
    y_ref, S = segment(blob, _YREF), segment(blob, _YSCALE)
    core_size = _core_workspace_size(n, h)
    rest = work[6:6 + core_size]
    if settings[0] == 0.0:
        it, loss, lam, steps, jacobian = _lm_core(
            WT_in, B_in, V_in, WT, B, V, lengths_hat, wrench_in, x_ref, x_scale, y_ref, S,
            wrench_n, use_com, params, settings[1], int(settings[2]), settings[3], state[1],
            rest, out)
        state[1] = min(max(lam, 1e-12), 1e-3)
    else:
        it, loss, jacobian = _sgd_core(WT_in, B_in, V_in, WT, B, V, lengths_hat, wrench_in,
                                       x_ref, x_scale, y_ref, S, wrench_n, use_com, params,
                                       settings[1], int(settings[2]), settings[4], rest, out)
        steps = it
    status = finish_output(out, lengths_hat, segment(blob, _EA), settings[7], loss, it, steps,
                           settings[5], settings[6], params, jacobian, work[6 + core_size:])
    if status == STATUS_OK and steps > 0:
        state[0] = 1 - current
    return status
