"""The Unsupervised Forward Kinematics Neural Network (UFKNN) of Mishra & Caro 2022.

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
import time

import numpy as np
from numba import njit

from .kinetostatics import KinetostaticModel, evaluate_kernel, solve_small
from .solver_base import DEFAULT_ACCEPT_LOSS, FKResult, Solver, initial_tensions, make_result

#: Table 1 of the paper.
PAPER_SETTINGS = {"hidden_nodes": 160, "optimizer": "sgd", "learning_rate": 1e-4,
                  "mu": 50.0, "loss_threshold": 0.0015}

_DEFAULT_THRESHOLD = {"lm": 1e-12, "sgd": PAPER_SETTINGS["loss_threshold"]}
_DEFAULT_MAX_ITERATIONS = {"lm": 50, "sgd": 20000}


class UFKNN(Solver):
    """Warm-started UFKNN solver (Algorithm 1) with ``sgd`` or ``lm`` updates.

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
    """

    name = "ufknn"

    def __init__(self, model: KinetostaticModel, hidden_nodes: int = 160, optimizer: str = "lm",
                 learning_rate: float = 1e-4, mu: float | None = None,
                 loss_threshold: float | None = None, max_iterations: int | None = None,
                 step_tolerance: float = 1e-13, seed: int = 0,
                 accept_loss: float = DEFAULT_ACCEPT_LOSS):
        if mu is not None and float(mu) != model.mu:
            model = KinetostaticModel(model.robot, mu=float(mu))
        if optimizer not in ("lm", "sgd"):
            raise ValueError(f"unknown UFKNN optimizer {optimizer!r} (expected lm or sgd)")
        if int(hidden_nodes) < 1:
            raise ValueError(f"hidden_nodes must be >= 1, got {hidden_nodes}")
        threshold = _DEFAULT_THRESHOLD[optimizer] if loss_threshold is None else float(loss_threshold)
        super().__init__(model, accept_loss=max(threshold, accept_loss))
        self.name = "ufknn" if optimizer == "lm" else "ufknn_sgd"
        self.hidden_nodes = int(hidden_nodes)
        self.optimizer = optimizer
        self.learning_rate = float(learning_rate)
        self.loss_threshold = threshold
        self.max_iterations = int(_DEFAULT_MAX_ITERATIONS[optimizer] if max_iterations is None
                                  else max_iterations)
        self.step_tolerance = float(step_tolerance)
        self.seed = int(seed)
        m = model.num_cables
        r, weight = model.r, model.weight
        self.x_scale = np.concatenate([np.full(m, r), np.full(3, weight), np.full(3, weight * r)])
        self.y_scale = np.concatenate([np.full(3, r), np.ones(3), np.full(m, weight / m)])
        self._gravity_input = model.gravity_wrench()
        self._net = None     # (W, B, V, x_ref, y_ref)
        self._spare = None   # buffers the next message is trained into
        self._lam = 1e-9

    # ----------------------------------------------------------- state
    @property
    def initialized(self) -> bool:
        return self._net is not None

    def get_state(self):
        return None if self._net is None else tuple(a.copy() for a in self._net)

    def set_state(self, state) -> None:
        self._set_net(None if state is None else tuple(a.copy() for a in state))

    def _set_net(self, net) -> None:
        self._net = net
        self._spare = None if net is None else tuple(np.empty_like(a) for a in net[:3])
        # x_ref, x_scale, y_ref, y_scale in one array: one kernel argument, not four
        self._norm = None if net is None else np.stack([net[3], self.x_scale, net[4], self.y_scale])

    def _wrench_input(self, wrench) -> np.ndarray:
        """The wrench part of the network input: the weight at zero orientation if None."""
        return self._gravity_input if wrench is None else np.asarray(wrench, float)

    def _input(self, undeformed_lengths, wrench) -> np.ndarray:
        return np.concatenate([np.asarray(undeformed_lengths, float), self._wrench_input(wrench)])

    def initialize(self, pose, tensions, undeformed_lengths, wrench=None) -> FKResult:
        """Random weights, output centred on the given first pose, then train on
        the first message (the paper's "pre-iterations")."""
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
        sig, offset = np.empty(h), np.empty(n_in)
        _forward(W, B, V, np.zeros(n_in), np.zeros(n_in), np.ones(n_in), sig, offset)
        V -= np.outer(offset, sig) / (sig @ sig)    # output offset 0 at the first input (x_n = 0)
        self._set_net((W, B, V, x_ref, y_ref))
        self._lam = 1e-9
        result = self.solve(undeformed_lengths, wrench)
        if not result.acceptable:
            self._set_net(None)
        return result

    # ----------------------------------------------------------- network
    def predict(self, undeformed_lengths, wrench=None) -> np.ndarray:
        """The network's output y = [s, t] (6+m,) for an input, without training."""
        W, B, V, x_ref, y_ref = self._net
        xn = _normalized_input(np.ascontiguousarray(undeformed_lengths, dtype=float),
                               self._wrench_input(wrench), self._norm)
        y = np.empty_like(y_ref)
        _forward(W, B, V, xn, y_ref, self.y_scale, np.empty(len(B)), y)
        return y

    def _solve(self, undeformed_lengths, wrench, started) -> FKResult:
        """Train on this message until the loss threshold (Algorithm 1's loop).

        The kernels read the current weights and train a second set of
        buffers; the two are swapped only if the result is acceptable, so a
        bad message never poisons the warm start (and nothing is copied in
        Python per message).
        """
        W, B, V, x_ref, y_ref = self._net
        W_out, B_out, V_out = self._spare
        model = self.model
        n = model.num_unknowns
        out = np.empty(2 * n + 3)        # y, residuals, loss, damping, accepted steps
        wrench_n, use_com = model.wrench_input(wrench)
        args = (W, B, V, W_out, B_out, V_out, undeformed_lengths, self._wrench_input(wrench),
                self._norm, wrench_n, use_com, model.params, self.loss_threshold, self.max_iterations)
        if self.optimizer == "lm":
            it = _lm_kernel(*args, self.step_tolerance, self._lam, out)
        else:
            it = _sgd_kernel(*args, self.learning_rate, out)
        loss, lam, steps = out[2 * n:].tolist()
        if self.optimizer == "lm":
            self._lam = min(max(lam, 1e-12), 1e-3)
        result = make_result(model, out[:6], out[6:n], undeformed_lengths, wrench, it, started,
                             self.name, self.accept_loss, residuals=out[n:2 * n], loss=loss)
        if result.acceptable and steps:
            self._net = (W_out, B_out, V_out, x_ref, y_ref)
            self._spare = (W, B, V)
        return result


# Reassociation lets the compiler vectorize the reductions over hidden nodes
# (without it each sum is latency-bound); no "finite-math" flags, because the
# loops must still see NaN and inf.
_FAST = {"reassoc", "contract"}


@njit(cache=True, fastmath=_FAST)
def _sigmoid(z):
    """Eq. (11), written with exp of -|z| so that it never overflows."""
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    ez = math.exp(z)
    return ez / (1.0 + ez)


@njit(cache=True, fastmath=_FAST)
def _output(V, sig, y_ref, S, y):
    """Output layer, eq. (18): y = y_ref + S (V sigma), into ``y``."""
    h = sig.size
    for k in range(y.size):
        acc = 0.0
        for j in range(h):
            acc += V[k, j] * sig[j]
        y[k] = y_ref[k] + S[k] * acc


@njit(cache=True, fastmath=_FAST)
def _hidden(W, B, xn, z, sig):
    """Hidden layer: pre-activation z = W x_n + B and sigma(z), into ``z`` and ``sig``
    (which may be the same array when z is not needed)."""
    h, n_in = W.shape
    for j in range(h):
        acc = B[j]
        for i in range(n_in):
            acc += W[j, i] * xn[i]
        z[j] = acc
        sig[j] = _sigmoid(acc)


@njit(cache=True, fastmath=_FAST)
def _forward(W, B, V, xn, y_ref, S, sig, y):
    """Hidden layer sigma(W x_n + B) into ``sig`` and output (eq. 18) into ``y``.

    The one evaluation of the network (training, prediction, initialization);
    the LM kernel uses its two parts (:func:`_hidden`, :func:`_output`).
    """
    _hidden(W, B, xn, sig, sig)
    _output(V, sig, y_ref, S, y)


@njit(cache=True)
def _normalized_input(lengths_hat, wrench_in, norm):
    """x_n = (x - x_ref) / x_scale for x = [lengths_hat, wrench_in]; ``norm`` rows
    0 and 1 are x_ref and x_scale."""
    m = lengths_hat.size
    xn = np.empty(m + 6)
    for i in range(m + 6):
        xi = lengths_hat[i] if i < m else wrench_in[i - m]
        xn[i] = (xi - norm[0, i]) / norm[1, i]
    return xn


@njit(cache=True, fastmath=_FAST)
def _lm_kernel(W_in, B_in, V_in, W, B, V, lengths_hat, wrench_in, norm, wrench_n, use_com, params,
               loss_threshold, max_iterations, step_tolerance, lam, out):
    """Gauss-Newton / LM in weight space (module docstring), for one message.

    Reads the current weights W_in, B_in, V_in (left unchanged) and writes the
    trained ones into the buffers W, B, V. ``norm`` rows are x_ref, x_scale,
    y_ref, S; the input is x = [lengths_hat, wrench_in].

    ``out`` (2 n + 3,) receives y (n,), the residuals (n,), then the loss, the
    damping to start the next message with, and the number of accepted steps
    (0: the buffers were not written and the current weights still hold).
    Returns the number of iterations.

    Cost per message, where it matters at 1 kHz: a trial step is evaluated
    without building the trial weights (W x + B moves by -q (1 + |x_n|^2),
    V sigma by -e (sigma . sigma_new)); weights are written once per accepted
    step, straight from the current set into the buffers; the model Jacobian
    is only computed when another iteration follows. Explicit loops over
    preallocated buffers: for these sizes (h = 160, n = m + 6 = 10) BLAS calls
    and temporaries cost more than the flops.
    """
    h, n = W_in.shape
    y_ref, S = norm[2], norm[3]
    xn = _normalized_input(lengths_hat, wrench_in, norm)
    xx1 = 1.0
    for i in range(n):
        xx1 += xn[i] * xn[i]
    z = np.empty(h)
    sig = np.empty(h)
    z_new = np.empty(h)
    sig_new = np.empty(h)
    dsig = np.empty(h)
    q = np.empty(h)
    y = out[:n]
    r = out[n:2 * n]
    y_new = np.empty(n)
    r_new = np.empty(n)
    Jy = np.empty((n, n))
    K = np.empty((n, n))
    Vd = np.empty((n, h))
    JK = np.empty((n, n))
    A = np.empty((n, n))
    g = np.empty(n)
    e = np.empty(n)
    _hidden(W_in, B_in, xn, z, sig)
    _output(V_in, sig, y_ref, S, y)
    Wc, Bc, Vc = W_in, B_in, V_in            # the current weights
    evaluate_kernel(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, r, Jy)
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
            for j in range(h):
                Vd[k, j] = Vc[k, j] * dsig[j]
        for k in range(n):
            for l in range(k + 1):
                acc = 0.0
                for j in range(h):
                    acc += Vd[k, j] * Vd[l, j]
                val = S[k] * S[l] * xx1 * acc
                if k == l:
                    val += S[k] * S[k] * sig2
                K[k, l] = val
                K[l, k] = val
        # A = Jy K Jy^T
        for k in range(n):
            for l in range(n):
                acc = 0.0
                for p in range(n):
                    acc += Jy[k, p] * K[p, l]
                JK[k, l] = acc
        trace = 0.0
        for k in range(n):
            for l in range(n):
                acc = 0.0
                for p in range(n):
                    acc += JK[k, p] * Jy[l, p]
                A[k, l] = acc
            trace += A[k, k]
        scale = trace / n
        accepted = False
        loss_new = loss
        for _ in range(12):
            for k in range(n):
                A[k, k] += lam * scale
            ok = solve_small(A, r, g)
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
                for j in range(h):
                    q[j] += Vc[k, j] * e[k]
            overlap = 0.0                 # sigma . sigma_new
            for j in range(h):
                q[j] *= dsig[j]
                z_new[j] = z[j] - q[j] * xx1
                sig_new[j] = _sigmoid(z_new[j])
                overlap += sig[j] * sig_new[j]
            _output(Vc, sig_new, y_ref, S, y_new)
            for k in range(n):
                y_new[k] -= S[k] * e[k] * overlap
            evaluate_kernel(y_new[:6], y_new[6:], lengths_hat, wrench_n, use_com, params, False,
                            r_new, Jy)
            loss_new = r_new @ r_new
            if loss_new < loss:
                accepted = True
                lam = max(lam * 0.1, 1e-12)
                break
            lam *= 100.0
        if not accepted:
            break
        # commit the step: W -= q x_n^T, B -= q, V -= e sigma^T (read current, write buffers)
        for j in range(h):
            for i in range(n):
                W[j, i] = Wc[j, i] - q[j] * xn[i]
            B[j] = Bc[j] - q[j]
        for k in range(n):
            for j in range(h):
                V[k, j] = Vc[k, j] - e[k] * sig[j]
        Wc, Bc, Vc = W, B, V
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
        evaluate_kernel(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, r, Jy)
    out[2 * n] = loss
    out[2 * n + 1] = lam
    out[2 * n + 2] = steps
    return it


@njit(cache=True)
def _sgd_kernel(W_in, B_in, V_in, W, B, V, lengths_hat, wrench_in, norm, wrench_n, use_com, params,
                loss_threshold, max_iterations, alpha, out):
    """The paper's gradient-descent update, eqs. (15)-(17), on the buffers W, B, V.

    Arguments and ``out`` as :func:`_lm_kernel` (its damping slot is left as 0).
    """
    W[:, :] = W_in
    B[:] = B_in
    V[:, :] = V_in
    xn = _normalized_input(lengths_hat, wrench_in, norm)
    y_ref, S = norm[2], norm[3]
    n_out = y_ref.size
    y = out[:n_out]
    r = out[n_out:2 * n_out]
    Jy = np.empty((n_out, n_out))
    sig = np.empty(B.size)
    it = 0
    while True:
        _forward(W, B, V, xn, y_ref, S, sig, y)
        evaluate_kernel(y[:6], y[6:], lengths_hat, wrench_n, use_com, params, True, r, Jy)
        loss = r @ r
        if loss <= loss_threshold or it >= max_iterations or not np.isfinite(loss):
            out[2 * n_out] = loss
            out[2 * n_out + 1] = 0.0
            out[2 * n_out + 2] = it
            return it
        it += 1
        e = S * (2.0 * (Jy.T @ r))                # dL/d(V sigma), eqs. (20)-(22)
        q = (sig * (1.0 - sig)) * (V.T @ e)
        V -= alpha * np.outer(e, sig)             # eq. (16)
        B -= alpha * q                            # eq. (17)
        W -= alpha * np.outer(q, xn)              # eq. (15)
