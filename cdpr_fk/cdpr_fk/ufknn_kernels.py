"""
The compiled arithmetic of the UFKNN: the network's layers and its two optimizers.

The one-hidden-layer sigmoid network of eq. (18) (:mod:`cdpr_fk.ufknn`
holds the class and the per-message entry) as flat row-major arrays, the
vectorizable sigmoid, and one message's training by the weight-space
Gauss-Newton / Levenberg-Marquardt step (:func:`_lm_core`) or the paper's
gradient descent, eqs. (15)-(17) (:func:`_sgd_core`).
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np

from .dense_solve import solve_small_work
from .model_kernel import evaluate_kernel_work, MODEL_WORK_SIZE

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


@njit(cache=True)
def jacobian_view(work, n, h):
    """Return the model Jacobian (n, n) in the cores' scratch: after 8 h-vectors and n x h."""
    o = 8 * h + n * h
    return work[o:o + n * n].reshape((n, n))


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
    message with, accepted steps (0: the buffers were not written), the
    model Jacobian at y: a view of ``work``). Trial points are evaluated with
    their Jacobian (into a spare buffer), so that the stability gate has the
    Jacobian at the accepted point without another evaluation.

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
    Jy = jacobian_view(work, n, h)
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
    o += 8 * n + MODEL_WORK_SIZE
    J_trial = work[o:o + n * n].reshape((n, n))     # the Jacobian at the trial point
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
    jacobian = Jy                                 # the Jacobian at y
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
                                 True, r_new, J_trial, mwork)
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
        jacobian = J_trial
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
        # the trial point's Jacobian is the one at the new y (evaluated there just above):
        # swap the buffers instead of evaluating the model again
        Jy, J_trial = J_trial, Jy
        jacobian = Jy
    return it, loss, lam, steps, jacobian


@njit(cache=True, fastmath=_FAST)
def _sgd_core(WT_in, B_in, V_in, WT, B, V, lengths_hat, wrench_in, x_ref, x_scale, y_ref, S,
              wrench_n, use_com, params, loss_threshold, max_iterations, alpha, work, out):
    """
    Run the paper's gradient-descent update, eqs. (15)-(17), on the buffers W^T, B, V.

    Arguments as :func:`_lm_core`. Returns (iterations, loss, the model Jacobian at y).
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
    Jy = jacobian_view(work, n, h)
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
            return it, loss, Jy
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
