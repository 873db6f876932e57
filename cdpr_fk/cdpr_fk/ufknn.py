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

import math

from numba import njit
import numpy as np

from .dense_solve import solve_small_work
from .kinetostatics import KinetostaticModel
from .model_kernel import evaluate_kernel_work, MODEL_WORK_SIZE
from .solver_base import (
    as_length_array,
    DEFAULT_ACCEPT_LOSS,
    finish_output,
    FKResult,
    FusedSolver,
    initial_tensions,
    MAX_STRAIN,
    message_input_ok,
    output_size,
    PackedArrays,
    segment,
    segment2d,
)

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


# Reassociation lets the compiler vectorize the reductions over hidden nodes
# (without it each sum is latency-bound); no "finite-math" flags, because the
# loops must still see NaN and inf.
_FAST = {'reassoc', 'contract'}


@njit(cache=True, fastmath=_FAST)
def _sigmoid(z):
    """Eq. (11), written with exp of -|z| so that it never overflows (scalar reference)."""
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    ez = math.exp(z)
    return ez / (1.0 + ez)


_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e+00


@njit(cache=True, fastmath=_FAST)
def _sigmoid_vector(z, sig, scratch):
    """
    Eq. (11) for every entry: sig = 1 / (1 + exp(-z)), vectorizable.

    libm's exp is a scalar call that keeps the loop from being vectorized;
    here exp(x) = 2^k exp(r), k = round(x / ln 2), |r| <= ln(2) / 2, exp(r)
    by its Taylor series to r^13 (truncation below 1e-17) and 2^k built from
    its bits, so the loop over hidden nodes runs on vector registers.
    Relative error below 1e-15 (a test checks it against :func:`_sigmoid`);
    x is clamped to [-708, 708], so sigma is about 3e-308 instead of 0 below
    z = -708 (no overflow); a NaN stays NaN. ``scratch`` (z.size,) is
    overwritten.
    """
    bits = scratch.view(np.int64)
    for j in range(z.size):
        x = -z[j]
        xc = min(max(x, -708.0), 708.0)
        kf = math.floor(xc * _INV_LN2 + 0.5)
        r = (xc - kf * _LN2_HI) - kf * _LN2_LO
        p = 1.0 + r * (1.0 + r * (1.0 / 2 + r * (1.0 / 6 + r * (1.0 / 24 + r * (
            1.0 / 120 + r * (1.0 / 720 + r * (1.0 / 5040 + r * (1.0 / 40320 + r * (
                1.0 / 362880 + r * (1.0 / 3628800 + r * (1.0 / 39916800 + r * (
                    1.0 / 479001600))))))))))))
        bits[j] = (np.int64(kf) + 1023) << 52
        sig[j] = p if x == x else x        # NaN stays NaN (the clamp would drop it)
    for j in range(z.size):
        sig[j] = 1.0 / (1.0 + sig[j] * scratch[j])


# Matrices in the compiled code are flat row-major arrays, read a row slice at
# a time (a numba reshape costs ~50 ns, as much as 500 multiply-adds; a slice
# ~1 ns, and indexing a slice by the loop variable keeps the loop vectorized).
@njit(cache=True, fastmath=_FAST)
def _output(V, sig, y_ref, S, y):
    """Output layer, eq. (18): y = y_ref + S (V sigma), into ``y``; V flat (n h,)."""
    h = sig.size
    for k in range(y.size):
        acc = 0.0
        v = V[k * h:(k + 1) * h]
        for j in range(h):
            acc += v[j] * sig[j]
        y[k] = y_ref[k] + S[k] * acc


@njit(cache=True, fastmath=_FAST)
def _hidden(WT, B, xn, z):
    """Hidden-layer pre-activation z = W x_n + B into ``z``; W^T flat (n h,)."""
    h = B.size
    for j in range(h):
        z[j] = B[j]
    for i in range(xn.size):
        xi = xn[i]
        w = WT[i * h:(i + 1) * h]
        for j in range(h):
            z[j] += w[j] * xi


@njit(cache=True)
def _normalized_input(lengths_hat, wrench_in, x_ref, x_scale, xn):
    """
    x_n = (x - x_ref) / x_scale for x = [lengths_hat, wrench_in] into ``xn``.

    Returns 1 + |x_n|^2.
    """
    m = lengths_hat.size
    xx1 = 1.0
    for i in range(m + 6):
        xi = lengths_hat[i] if i < m else wrench_in[i - m]
        xn[i] = (xi - x_ref[i]) / x_scale[i]
        xx1 += xn[i] * xn[i]
    return xx1


def _workspace_size(n: int, h: int) -> int:
    """Scratch floats of the per-message kernels: 8 h-vectors, n x h, 4 n x n, 8 n, 6, model."""
    return 8 * h + n * h + 4 * n * n + 8 * n + 6 + MODEL_WORK_SIZE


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
    tail = 2 * n + m
    if not message_input_ok(lengths_hat, wrench, has_wrench, m):
        out[:] = np.nan
        out[tail] = np.inf
        out[tail + 1] = 0.0
        out[tail + 2] = 1.0
        out[tail + 3] = 0.0
        return 1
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
    rest = work[6:]
    if settings[0] == 0.0:
        it, loss, lam, steps = _lm_core(WT_in, B_in, V_in, WT, B, V, lengths_hat, wrench_in,
                                        x_ref, x_scale, y_ref, S, wrench_n, use_com, params,
                                        settings[1], int(settings[2]), settings[3], state[1],
                                        rest, out)
        state[1] = min(max(lam, 1e-12), 1e-3)
    else:
        it, loss = _sgd_core(WT_in, B_in, V_in, WT, B, V, lengths_hat, wrench_in, x_ref,
                             x_scale, y_ref, S, wrench_n, use_com, params, settings[1],
                             int(settings[2]), settings[4], rest, out)
        steps = it
    status = finish_output(out, lengths_hat, segment(blob, _EA), settings[7], loss, it, steps,
                           settings[5], settings[6], params)
    if status == 0 and steps > 0:
        state[0] = 1 - current
    return status


@njit(cache=True, fastmath=_FAST)
def _gram_lower(X, n, h, G):
    """
    G = X X^T for X (n, h) flat row-major, into G (n n,) flat, symmetric.

    Two rows against two rows per pass (each row read half as often as one
    dot product at a time): this is the O(h n^2) part of an LM iteration.
    """
    for k in range(0, n - 1, 2):
        a0 = X[k * h:(k + 1) * h]
        a1 = X[(k + 1) * h:(k + 2) * h]
        for col in range(0, k + 1, 2):
            b0 = X[col * h:(col + 1) * h]
            b1 = X[(col + 1) * h:(col + 2) * h]
            s00 = 0.0
            s01 = 0.0
            s10 = 0.0
            s11 = 0.0
            for j in range(h):
                s00 += a0[j] * b0[j]
                s01 += a0[j] * b1[j]
                s10 += a1[j] * b0[j]
                s11 += a1[j] * b1[j]
            G[k * n + col] = s00
            G[k * n + col + 1] = s01
            G[(k + 1) * n + col] = s10
            G[(k + 1) * n + col + 1] = s11
    if n % 2 == 1:                      # last row of an odd n
        k = n - 1
        a = X[k * h:(k + 1) * h]
        for col in range(n):
            b = X[col * h:(col + 1) * h]
            acc = 0.0
            for j in range(h):
                acc += a[j] * b[j]
            G[k * n + col] = acc
    for k in range(n):                  # mirror the lower triangle
        for col in range(k):
            G[col * n + k] = G[k * n + col]


@njit(cache=True, fastmath=_FAST)
def _lm_core(WT_in, B_in, V_in, WT, B, V, lengths_hat, wrench_in, x_ref, x_scale, y_ref, S,
             wrench_n, use_com, params, loss_threshold, max_iterations, step_tolerance, lam, work,
             out):
    """
    Gauss-Newton / LM in weight space (module docstring), for one message.

    Reads the current weights W_in^T, B_in, V_in (left unchanged) and writes
    the trained ones into W^T, B, V (flat; W is stored transposed, (n, h), so
    that every loop over hidden nodes is contiguous). The input is
    x = [lengths_hat, wrench_in], the output y = y_ref + S V sigma. ``work``:
    scratch (:func:`_workspace_size`); y (n,) and the residuals (n,) go to
    ``out[:2n]``. Returns (iterations, loss, damping to start the next
    message with, accepted steps; 0: the buffers were not written).

    Cost per message, where it matters at 1 kHz: no allocation; a trial step
    is evaluated without building the trial weights (W x + B moves by
    -q (1 + |x_n|^2), V sigma by -e (sigma . sigma_new)); weights are written
    once per accepted step, straight from the current set into the buffers;
    the model Jacobian is only computed when another iteration follows; the
    kernel K is built from its lower triangle and Jy K Jy^T from its lower
    triangle (both symmetric); the sigmoid is vectorized.
    """
    h = B_in.size
    n = S.size
    z = work[0:h]
    sig = work[h:2 * h]
    z_new = work[2 * h:3 * h]
    sig_new = work[3 * h:4 * h]
    dsig = work[4 * h:5 * h]
    q = work[5 * h:6 * h]
    scratch = work[6 * h:7 * h]
    o = 8 * h
    Vd = work[o:o + n * h]
    o += n * h
    Jy = work[o:o + n * n].reshape((n, n))
    K = work[o + n * n:o + 2 * n * n]
    A = work[o + 2 * n * n:o + 3 * n * n].reshape((n, n))
    M = work[o + 3 * n * n:o + 4 * n * n].reshape((n, n))
    o += 4 * n * n
    xn = work[o:o + n]
    y_new = work[o + n:o + 2 * n]
    r_new = work[o + 2 * n:o + 3 * n]
    g = work[o + 3 * n:o + 4 * n]
    e = work[o + 4 * n:o + 5 * n]
    JK_row = work[o + 5 * n:o + 6 * n]
    mwork = work[o + 8 * n:o + 8 * n + MODEL_WORK_SIZE]
    y = out[:n]
    r = out[n:2 * n]
    xx1 = _normalized_input(lengths_hat, wrench_in, x_ref, x_scale, xn)
    _hidden(WT_in, B_in, xn, z)
    _sigmoid_vector(z, sig, scratch)
    _output(V_in, sig, y_ref, S, y)
    WTc, Bc, Vc = WT_in, B_in, V_in            # the current weights
    evaluate_kernel_work(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, r, Jy, mwork)
    loss = r @ r
    it = 0
    steps = 0
    while it < max_iterations and loss > loss_threshold and np.isfinite(loss):
        it += 1
        # network kernel K = S (|sig|^2 I + (1+|x|^2) V diag(sig'^2) V^T) S
        sig2 = 0.0
        for j in range(h):
            dsig[j] = sig[j] * (1.0 - sig[j])
            sig2 += sig[j] * sig[j]
        for k in range(n):
            vd = Vd[k * h:(k + 1) * h]
            v = Vc[k * h:(k + 1) * h]
            for j in range(h):
                vd[j] = v[j] * dsig[j]
        _gram_lower(Vd, n, h, K)        # K = Vd Vd^T (n, n), flat, both triangles
        for k in range(n):
            for col in range(k + 1):
                val = S[k] * S[col] * xx1 * K[k * n + col]
                if k == col:
                    val += S[k] * S[k] * sig2
                K[k * n + col] = val
                K[col * n + k] = val
        # A = Jy K Jy^T, row by row, lower triangle mirrored
        trace = 0.0
        for k in range(n):
            jk = Jy[k]
            for col in range(n):
                JK_row[col] = 0.0
            for p in range(n):          # row k of Jy K: contiguous rows of K
                c = jk[p]
                kp = K[p * n:(p + 1) * n]
                for col in range(n):
                    JK_row[col] += c * kp[col]
            for col in range(k + 1):
                acc = 0.0
                jl = Jy[col]
                for p in range(n):
                    acc += JK_row[p] * jl[p]
                A[k, col] = acc
                A[col, k] = acc
            trace += A[k, k]
        scale = trace / n
        accepted = False
        loss_new = loss
        for _ in range(12):
            for k in range(n):
                A[k, k] += lam * scale
            ok = solve_small_work(A, r, g, M)
            for k in range(n):
                A[k, k] -= lam * scale
            if not ok:
                lam *= 100.0
                continue
            for p in range(n):            # e = S * (Jy^T g): output-space step
                acc = 0.0
                for k in range(n):
                    acc += Jy[k, p] * g[k]
                e[p] = S[p] * acc
            for j in range(h):            # back-propagation to the hidden layer
                q[j] = 0.0
            for k in range(n):
                ek = e[k]
                v = Vc[k * h:(k + 1) * h]
                for j in range(h):
                    q[j] += v[j] * ek
            for j in range(h):
                q[j] *= dsig[j]
                z_new[j] = z[j] - q[j] * xx1
            _sigmoid_vector(z_new, sig_new, scratch)
            overlap = 0.0                 # sigma . sigma_new
            for j in range(h):
                overlap += sig[j] * sig_new[j]
            _output(Vc, sig_new, y_ref, S, y_new)
            for k in range(n):
                y_new[k] -= S[k] * e[k] * overlap
            evaluate_kernel_work(y_new[:6], y_new[6:], lengths_hat, wrench_n, use_com, params,
                                 False, r_new, Jy, mwork)
            loss_new = r_new @ r_new
            if loss_new < loss:
                accepted = True
                lam = max(lam * 0.1, 1e-12)
                break
            lam *= 100.0
        if not accepted:
            break
        # commit the step: W -= q x_n^T, B -= q, V -= e sigma^T (read current, write buffers)
        for i in range(n):
            xi = xn[i]
            w_new = WT[i * h:(i + 1) * h]
            w = WTc[i * h:(i + 1) * h]
            for j in range(h):
                w_new[j] = w[j] - xi * q[j]
        for j in range(h):
            B[j] = Bc[j] - q[j]
        for k in range(n):
            ek = e[k]
            v_new = V[k * h:(k + 1) * h]
            v = Vc[k * h:(k + 1) * h]
            for j in range(h):
                v_new[j] = v[j] - ek * sig[j]
        WTc, Bc, Vc = WT, B, V
        steps += 1
        small = True
        for k in range(n):
            if abs(y_new[k] - y[k]) > step_tolerance * (1.0 + abs(y_new[k])):
                small = False
        y[:] = y_new
        r[:] = r_new
        z, z_new = z_new, z
        sig, sig_new = sig_new, sig
        loss = loss_new
        if small or loss <= loss_threshold or it >= max_iterations:
            break
        evaluate_kernel_work(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, r, Jy,
                             mwork)
    return it, loss, lam, steps


@njit(cache=True, fastmath=_FAST)
def _sgd_core(WT_in, B_in, V_in, WT, B, V, lengths_hat, wrench_in, x_ref, x_scale, y_ref, S,
              wrench_n, use_com, params, loss_threshold, max_iterations, alpha, work, out):
    """
    Run the paper's gradient-descent update, eqs. (15)-(17), on the buffers W^T, B, V.

    Arguments as :func:`_lm_core`. Returns (iterations, loss).
    """
    h = B_in.size
    n = S.size
    WT[:] = WT_in
    B[:] = B_in
    V[:] = V_in
    sig = work[0:h]
    q = work[h:2 * h]
    scratch = work[2 * h:3 * h]
    o = 8 * h + n * h
    Jy = work[o:o + n * n].reshape((n, n))
    o += 4 * n * n
    xn = work[o:o + n]
    e = work[o + n:o + 2 * n]
    mwork = work[o + 8 * n:o + 8 * n + MODEL_WORK_SIZE]
    y = out[:n]
    r = out[n:2 * n]
    _normalized_input(lengths_hat, wrench_in, x_ref, x_scale, xn)
    it = 0
    while True:
        _hidden(WT, B, xn, sig)
        _sigmoid_vector(sig, sig, scratch)
        _output(V, sig, y_ref, S, y)
        evaluate_kernel_work(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, r, Jy,
                             mwork)
        loss = r @ r
        if loss <= loss_threshold or it >= max_iterations or not np.isfinite(loss):
            return it, loss
        it += 1
        for p in range(n):                        # dL/d(V sigma), eqs. (20)-(22)
            acc = 0.0
            for k in range(n):
                acc += Jy[k, p] * r[k]
            e[p] = S[p] * 2.0 * acc
        for j in range(h):
            q[j] = 0.0
        for k in range(n):
            ek = e[k]
            v = V[k * h:(k + 1) * h]
            for j in range(h):
                q[j] += v[j] * ek
        for j in range(h):
            q[j] *= sig[j] * (1.0 - sig[j])
        for k in range(n):                        # eq. (16)
            ek = alpha * e[k]
            v = V[k * h:(k + 1) * h]
            for j in range(h):
                v[j] -= ek * sig[j]
        for j in range(h):                        # eq. (17)
            B[j] -= alpha * q[j]
        for i in range(n):                        # eq. (15)
            xi = alpha * xn[i]
            w = WT[i * h:(i + 1) * h]
            for j in range(h):
                w[j] -= xi * q[j]
