"""
Compiled Newton-Euler kernels of the moving platform (the numba part of :mod:`cdpr_fk.dynamics`).

Conventions, shapes and units: see :mod:`cdpr_fk.dynamics`, which documents
the model and wraps these kernels; this module holds only the compiled code.
Every kernel writes into the caller's arrays and allocates nothing, so an
estimator can call it for every message.

Derivatives with respect to the orientation are first taken with respect to
a small rotation ``d theta`` of the platform (base frame: ``R -> (I + [d
theta]x) R``, ``delta(R x) = d theta x R x``), then mapped to the Euler
angles by ``E`` (``dR/d angle_k = [E e_k]x R``), as
:func:`cdpr_fk.kinetostatics.evaluate_kernel` does.
"""
from __future__ import annotations

from numba import njit

from .kinetostatics import cable_state_into
from .rotation import angular_velocity_map_into, euler_rates_into, rotation_into

#: Length of the ``body`` array: [mass (kg), g (m/s^2), centre of mass c (3, platform frame, m),
#: inertia about the centre of mass I (9, platform axes, row-major, kg m^2), I^-1 (9)].
BODY_SIZE = 23
#: Length of the ``work`` array :func:`rigid_body_into` needs (any m).
RIGID_BODY_WORK = 300
#: Length of the ``work`` array :func:`state_derivative_into` needs (any m).
STATE_WORK = RIGID_BODY_WORK + 21


@njit(cache=True)
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def _skew(v, S):
    """[v]x, so that [v]x y = v x y."""
    S[0, 0] = 0.0
    S[0, 1] = -v[2]
    S[0, 2] = v[1]
    S[1, 0] = v[2]
    S[1, 1] = 0.0
    S[1, 2] = -v[0]
    S[2, 0] = -v[1]
    S[2, 1] = v[0]
    S[2, 2] = 0.0


@njit(cache=True)
def _mm(A, B, out):
    """Write A B into ``out`` (3x3; ``out`` must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _mv(A, x, out):
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]


@njit(cache=True)
def _rotate_tensor(R, B, tmp, out):
    """Write R B R^T into ``out`` (3x3)."""
    for i in range(3):
        for j in range(3):
            tmp[i, j] = R[i, 0] * B[0, j] + R[i, 1] * B[1, j] + R[i, 2] * B[2, j]
    for i in range(3):
        for j in range(3):
            out[i, j] = tmp[i, 0] * R[j, 0] + tmp[i, 1] * R[j, 1] + tmp[i, 2] * R[j, 2]


@njit(cache=True)
def _block(work, k):
    """Return the k-th 3x3 block of a work array (a view)."""
    return work[9 * k:9 * k + 9].reshape((3, 3))


@njit(cache=True)
def _apply_inverse_mass(mass, c, Ic_inv, F, tau, a, alpha, tmp):
    """
    Write [a; alpha] = M^-1 [F; tau], by the Newton-Euler equations about the centre of mass.

    M [a; alpha] = [m a - m c x alpha; m c x a + (I_c - m [c]x^2) alpha] is
    solved in closed form: alpha = I_c^-1 (tau - c x F), a = F / m + c x alpha.
    ``a``, ``alpha`` may alias ``F``, ``tau``; ``tmp`` (3,) is work.
    """
    _cross(c, F, tmp)
    for k in range(3):
        tmp[k] = tau[k] - tmp[k]
    f0, f1, f2 = F[0], F[1], F[2]
    _mv(Ic_inv, tmp, alpha)
    _cross(c, alpha, tmp)
    a[0] = f0 / mass + tmp[0]
    a[1] = f1 / mass + tmp[1]
    a[2] = f2 / mass + tmp[2]


@njit(cache=True)
def platform_inertia_into(pose, body, R, c, Ic, Ic_inv, tmp):
    """
    Write R, c = R c_body, I_c = R I R^T and I_c^-1 (base frame) at ``pose`` into the buffers.

    ``tmp`` is a (3, 3) work array.
    """
    rotation_into(pose[3:6], R)
    _mv(R, body[2:5], c)
    _rotate_tensor(R, body[5:14].reshape((3, 3)), tmp, Ic)
    _rotate_tensor(R, body[14:23].reshape((3, 3)), tmp, Ic_inv)


@njit(cache=True)
def mass_matrix_into(pose, body, work, M):
    """
    Write the 6x6 mass matrix M(s) of the twist [v_P; omega] (base frame) into ``M``.

    M = [[m I, -m [c]x], [m [c]x, I_c - m [c]x [c]x]], c = R c_body, I_c = R I
    R^T: symmetric positive definite, kinetic energy = twist^T M twist / 2.
    ``work`` (>= 48,).
    """
    R, Ic, Ic_inv = _block(work, 0), _block(work, 1), _block(work, 2)
    tmp, S, c = _block(work, 3), _block(work, 4), work[45:48]
    platform_inertia_into(pose, body, R, c, Ic, Ic_inv, tmp)
    _skew(c, S)
    _mm(S, S, tmp)
    mass = body[0]
    for i in range(3):
        for j in range(3):
            M[i, j] = mass if i == j else 0.0
            M[i, 3 + j] = -mass * S[i, j]
            M[3 + i, j] = mass * S[i, j]
            M[3 + i, 3 + j] = Ic[i, j] - mass * tmp[i, j]


@njit(cache=True)
def _skew_product_into(a, b, S_a, S_b, out):
    """Write [a]x [b]x into ``out`` (S_a, S_b: work, overwritten)."""
    _skew(a, S_a)
    _skew(b, S_b)
    _mm(S_a, S_b, out)


@njit(cache=True)
def _add_dynamic_derivatives(mass, c, om, Ic, acc, work, d_acc, d_rot):
    """
    Subtract the derivatives of the bias and of M(theta) acc from the right-hand sides.

    Bias h = [m r; w x I_c w + m c x r], r = w x (w x c): d h / d omega from
    the twist columns 9:12 of ``d_acc`` (6, 12 + m); d h / d theta and
    d(M acc) / d theta (M through c and I_c) from ``d_rot`` (6, 3), rotation
    -vector columns. ``work`` (>= 108,).
    """
    S_c, S_w, A, B, C, D = (_block(work, 0), _block(work, 1), _block(work, 2),
                            _block(work, 3), _block(work, 4), _block(work, 5))
    q, r, iw, ia, ca = work[54:57], work[57:60], work[60:63], work[63:66], work[66:69]
    X, Y, Z, W = _block(work, 8), _block(work, 9), _block(work, 10), _block(work, 11)
    _cross(om, c, q)
    _cross(om, q, r)
    _mv(Ic, om, iw)
    _skew(c, S_c)
    _skew(om, S_w)
    # omega: dr/dw = -[q]x - [w]x [c]x
    _skew(q, A)
    _mm(S_w, S_c, B)
    for i in range(3):
        for j in range(3):
            A[i, j] = -A[i, j] - B[i, j]
    _mm(S_c, A, B)                  # [c]x dr/dw
    _mm(S_w, Ic, C)                 # [w]x I_c
    _skew(iw, D)                    # [I_c w]x
    for i in range(3):
        for j in range(3):
            d_acc[i, 9 + j] -= mass * A[i, j]
            d_acc[3 + i, 9 + j] -= C[i, j] - D[i, j] + mass * B[i, j]
    # theta, bias: dr/dtheta = -[w]x [w]x [c]x; bottom [w]x (I_c [w]x - [I_c w]x)
    #              + m ([r]x [c]x + [c]x dr/dtheta)
    _mm(S_w, S_c, A)
    _mm(S_w, A, B)
    for i in range(3):
        for j in range(3):
            B[i, j] = -B[i, j]          # dr/dtheta
    _mm(S_c, B, C)                  # [c]x dr/dtheta
    _mm(Ic, S_w, A)
    for i in range(3):
        for j in range(3):
            A[i, j] -= D[i, j]          # I_c [w]x - [I_c w]x
    _mm(S_w, A, X)
    _skew(r, A)
    _mm(A, S_c, Y)                  # [r]x [c]x
    # theta, M acc: top -m [alpha]x [c]x; bottom m [a]x [c]x - [I_c alpha]x + I_c [alpha]x
    #               - m ([c x alpha]x + [c]x [alpha]x) [c]x
    alpha = acc[3:6]
    _skew_product_into(alpha, c, A, D, Z)          # [alpha]x [c]x
    _skew_product_into(acc[0:3], c, A, D, W)       # [a]x [c]x
    _mv(Ic, alpha, ia)
    _cross(c, alpha, ca)
    _skew(alpha, A)                 # [alpha]x
    for i in range(3):
        for j in range(3):
            d_rot[i, j] -= mass * B[i, j] - mass * Z[i, j]
            d_rot[3 + i, j] -= X[i, j] + mass * (Y[i, j] + C[i, j] + W[i, j])
    _mm(Ic, A, B)                   # I_c [alpha]x
    _skew(ia, C)                    # [I_c alpha]x
    _mm(S_c, A, D)                  # [c]x [alpha]x
    _skew(ca, A)
    for i in range(3):
        for j in range(3):
            A[i, j] += D[i, j]          # [c x alpha]x + [c]x [alpha]x
    _mm(A, S_c, D)
    for i in range(3):
        for j in range(3):
            d_rot[3 + i, j] -= B[i, j] - C[i, j] - mass * D[i, j]


@njit(cache=True)
def rigid_body_into(pose, twist, lengths, params, body, damping, want_derivatives,
                    acc, tensions, work, d_acc, d_tensions):
    """
    Accelerations [a_P; alpha] (6,) of the platform and the cable tensions (m,).

    ``pose`` (6,) [p, phi, theta, psi]; ``twist`` (6,) [v_P; omega], base
    frame; ``lengths`` (m,) undeformed l_a; ``params`` the kinetostatic
    model's (m+1, 15); ``body`` (:data:`BODY_SIZE`,); ``damping`` (m,) N s;
    ``work`` (:data:`RIGID_BODY_WORK`,). Writes ``acc`` (6,) base frame,
    ``tensions`` (m,) N and, if ``want_derivatives``, ``d_acc`` (6, 12 + m)
    and ``d_tensions`` (m, 12 + m), columns [pose (6: p, then the Euler
    angles), twist (6), l_a (m)] (else they are not touched and may be
    (1, 1) dummies). Returns the 1-based index of the first cable with a
    degenerate pulley geometry (values finite but clamped), 0 if none.
    """
    m = params.shape[0] - 1
    mass = body[0]
    R, E, Ic, Ic_inv, G, S_rb, S_u = (_block(work, 0), _block(work, 1), _block(work, 2),
                                      _block(work, 3), _block(work, 4), _block(work, 5),
                                      _block(work, 6))
    T1, T2, T3, T4 = _block(work, 7), _block(work, 8), _block(work, 9), _block(work, 10)
    d_rot = work[99:117].reshape((6, 3))
    vecs = work[117:159]
    c, rb, u, nv, vb, gv, mo = (vecs[0:3], vecs[3:6], vecs[6:9], vecs[9:12], vecs[12:15],
                                vecs[15:18], vecs[18:21])
    dtp, dtr, force, torque, v3, tmp, fg = (vecs[21:24], vecs[24:27], vecs[27:30], vecs[30:33],
                                            vecs[33:36], vecs[36:39], vecs[39:42])
    v, om = twist[0:3], twist[3:6]
    platform_inertia_into(pose, body, R, c, Ic, Ic_inv, T1)
    fg[0], fg[1], fg[2] = 0.0, 0.0, -mass * body[1]
    force[:] = fg
    _cross(c, fg, torque)
    if want_derivatives:
        angular_velocity_map_into(pose[3:6], E)
        d_acc[:, :] = 0.0
        d_tensions[:, :] = 0.0
        d_rot[:, :] = 0.0
        _skew_product_into(fg, c, T1, T2, T3)       # d(c x m g)/d theta = [m g]x [c]x
        d_rot[3:6, :] = T3
    degenerate = 0
    for i in range(m):
        bad, length, free, kappa = cable_state_into(pose, R, params, i, rb, u, nv)
        if bad and degenerate == 0:
            degenerate = i + 1
        _cross(om, rb, vb)
        for k in range(3):
            vb[k] += v[k]                                       # v_B = v_P + w x R b_i
        rate = u[0] * vb[0] + u[1] * vb[1] + u[2] * vb[2]      # dL/dt = u . v_B
        la, ea, dmp = lengths[i], params[i, 7], damping[i]
        raw = (ea * (length - la) + dmp * rate) / la           # Kelvin-Voigt
        t = raw if raw > 0.0 else 0.0
        tensions[i] = t
        _cross(rb, u, mo)
        for k in range(3):
            force[k] -= t * u[k]                                # the cable pulls toward C_i
            torque[k] -= t * mo[k]
        if want_derivatives and t > 0.0:
            _cable_derivatives(i, t, la, ea, dmp, free, kappa, om, rb, u, nv, vb, mo, E, G,
                               S_rb, S_u, T1, T2, T3, T4, gv, dtp, dtr, v3, tmp,
                               d_acc, d_rot, d_tensions)
    # bias h = [m w x (w x c); w x I_c w + m c x (w x (w x c))]
    _cross(om, c, v3)
    _cross(om, v3, gv)
    _mv(Ic, om, v3)
    _cross(om, v3, dtp)
    _cross(c, gv, dtr)
    for k in range(3):
        force[k] -= mass * gv[k]
        torque[k] -= dtp[k] + mass * dtr[k]
    _apply_inverse_mass(mass, c, Ic_inv, force, torque, acc[0:3], acc[3:6], tmp)
    if not want_derivatives:
        return degenerate
    _add_dynamic_derivatives(mass, c, om, Ic, acc, work[159:], d_acc, d_rot)
    for col in range(d_acc.shape[1]):
        if col < 3 or col >= 6:
            _apply_inverse_mass(mass, c, Ic_inv, d_acc[0:3, col], d_acc[3:6, col],
                                d_acc[0:3, col], d_acc[3:6, col], tmp)
    for col in range(3):
        _apply_inverse_mass(mass, c, Ic_inv, d_rot[0:3, col], d_rot[3:6, col],
                            d_rot[0:3, col], d_rot[3:6, col], tmp)
    for a_ in range(6):
        for b_ in range(3):
            d_acc[a_, 3 + b_] = (d_rot[a_, 0] * E[0, b_] + d_rot[a_, 1] * E[1, b_]
                                 + d_rot[a_, 2] * E[2, b_])
    return degenerate


@njit(cache=True)
def _cable_derivatives(i, t, la, ea, dmp, free, kappa, om, rb, u, nv, vb, mo, E, G, S_rb, S_u,
                       T1, T2, T3, T4, gv, dtp, dtr, v3, tmp, d_acc, d_rot, d_tensions):
    """
    Add the derivatives of the taut cable i's tension and wrench to the right-hand sides.

    Wrench -t [u; rb x u]; du/dB = G = (I - u u^T - kappa n n^T) / lf;
    dB = dp + d theta x rb; dt from t = (EA (L - l_a) + D u . v_B) / l_a.
    """
    for a_ in range(3):
        for b_ in range(3):
            G[a_, b_] = -(u[a_] * u[b_] + kappa * nv[a_] * nv[b_]) / free
        G[a_, a_] += 1.0 / free
    _mv(G, vb, gv)
    _cross(rb, gv, dtr)                  # d(u . v_B)/d theta through u: rb x (G v_B)
    _cross(om, u, v3)
    _cross(rb, v3, tmp)                  # ... through w x rb: -rb x (w x u)
    for k in range(3):
        dtp[k] = (ea * u[k] + dmp * gv[k]) / la
        dtr[k] = (ea * mo[k] + dmp * (dtr[k] - tmp[k])) / la
    dt_dla = -(ea + t) / la
    for k in range(3):
        d_tensions[i, k] = dtp[k]
        d_tensions[i, 3 + k] = dtr[0] * E[0, k] + dtr[1] * E[1, k] + dtr[2] * E[2, k]
        d_tensions[i, 6 + k] = dmp * u[k] / la
        d_tensions[i, 9 + k] = dmp * mo[k] / la
    d_tensions[i, 12 + i] = dt_dla
    _skew(rb, S_rb)
    _skew(u, S_u)
    _mm(S_rb, G, T1)                     # d(rb x u)/dp = [rb]x G
    _mm(G, S_rb, T2)                     # du/dtheta = -G [rb]x
    _mm(T1, S_rb, T3)                    # [rb]x G [rb]x
    _mm(S_u, S_rb, T4)                   # d(rb x u)/dtheta = [u]x [rb]x - [rb]x G [rb]x
    for a_ in range(3):
        for b_ in range(3):
            d_acc[a_, b_] -= u[a_] * dtp[b_] + t * G[a_, b_]
            d_acc[3 + a_, b_] -= mo[a_] * dtp[b_] + t * T1[a_, b_]
            d_rot[a_, b_] -= u[a_] * dtr[b_] - t * T2[a_, b_]
            d_rot[3 + a_, b_] -= mo[a_] * dtr[b_] + t * (T4[a_, b_] - T3[a_, b_])
            d_acc[a_, 6 + b_] -= dmp * u[a_] * u[b_] / la
            d_acc[a_, 9 + b_] -= dmp * u[a_] * mo[b_] / la
            d_acc[3 + a_, 6 + b_] -= dmp * mo[a_] * u[b_] / la
            d_acc[3 + a_, 9 + b_] -= dmp * mo[a_] * mo[b_] / la
        d_acc[a_, 12 + i] = -u[a_] * dt_dla
        d_acc[3 + a_, 12 + i] = -mo[a_] * dt_dla


@njit(cache=True)
def state_derivative_into(state, lengths, params, body, damping, want_jacobian, xdot,
                          tensions, work, A, d_tensions):
    """
    Time derivative of the state x = [pose (6); twist (6)] (12,), and its Jacobian.

    xdot = [v_P; E^-1 omega; a_P; alpha]; ``A`` (12, 12 + m) = d xdot /
    d[x, l_a] if ``want_jacobian`` (else a (1, 1) dummy) and ``d_tensions``
    (m, 12 + m) as in :func:`rigid_body_into`. ``work``
    (:data:`STATE_WORK`,). Returns what :func:`rigid_body_into` returns.
    """
    status = rigid_body_into(state[0:6], state[6:12], lengths, params, body, damping,
                             want_jacobian, xdot[6:12], tensions, work,
                             A[6:12, :] if want_jacobian else A, d_tensions)
    kin = work[RIGID_BODY_WORK:STATE_WORK]
    E_inv = kin[0:9].reshape((3, 3))
    d_rates = kin[9:18].reshape((3, 3))
    xdot[0:3] = state[6:9]
    euler_rates_into(state[3:6], state[9:12], xdot[3:6], E_inv, d_rates)
    if want_jacobian:
        A[0:6, :] = 0.0
        for k in range(3):
            A[k, 6 + k] = 1.0
            for j in range(3):
                A[3 + k, 3 + j] = d_rates[k, j]
                A[3 + k, 9 + j] = E_inv[k, j]
    return status
