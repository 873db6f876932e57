"""
Tests of the fused per-message entries (``solve_into``) of newton and the UFKNN.

Checked against code they do not share: the weight-space LM step and the
paper's SGD update written out in numpy with the network's explicit
Jacobian dy/dtheta (not the closed-form kernel K); the model's numpy
inverse kinematics for the elongated lengths; the FKResult properties for
the status code; the Python input checks for the error messages.
"""
import numpy as np
import pytest

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import densify, simulate_path, spiral_path
from cdpr_fk.solver_base import (
    MAX_STRAIN, STATUS_NAMES, FKResult, finish_output, finish_work_size, invalid_input,
    output_size)
from cdpr_fk.solvers import make_solver
from cdpr_fk.ufknn import UFKNN


@pytest.fixture(scope='module', params=['craft_like_4c', 'asymmetric_3c'])
def craft(request):
    mdl = KinetostaticModel(load_robot(packaged_robot_path(request.param)))
    dense = simulate_path(mdl, densify(spiral_path(mdl), rate_hz=1000, speed=0.5)[:60],
                          check_stability=False)
    return mdl, dense


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def _reference_forward(state, x, x_scale, y_scale):
    """y = y_ref + S V sigma(W x_n + B) in numpy; also sigma and x_n."""
    W, B, V, x_ref, y_ref = state
    xn = (x - x_ref) / x_scale
    sig = _sigmoid(W @ xn + B)
    return y_ref + y_scale * (V @ sig), sig, xn


def _reference_output_jacobian(state, sig, xn, y_scale):
    """dy/dtheta (n, n_theta) for theta = [W (h, n) row-major, B, V (n, h) row-major]."""
    W, B, V, _, _ = state
    h, n_in = W.shape
    n = V.shape[0]
    dsig = sig * (1.0 - sig)
    dW = (y_scale[:, None, None] * (V * dsig)[:, :, None]) * xn[None, None, :]   # (n, h, n_in)
    dB = y_scale[:, None] * V * dsig                                          # (n, h)
    dV = np.zeros((n, n, h))
    for k in range(n):
        dV[k, k] = y_scale[k] * sig
    return np.hstack([dW.reshape(n, h * n_in), dB, dV.reshape(n, n * h)])


def test_lm_step_equals_the_weight_space_step_in_numpy(craft):
    """One message, one accepted step: y and the stored weights equal the numpy step to 1e-12."""
    mdl, truth = craft
    net = UFKNN(mdl, max_iterations=1, hidden_nodes=24)
    net.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    la = truth.undeformed_lengths[20]
    state = net.get_state()
    lam = net._lam
    x = np.concatenate([la, mdl.gravity_wrench()])
    y0, sig, xn = _reference_forward(state, x, net.x_scale, net.y_scale)
    r, Jy = mdl.residuals_and_jacobian(y0[:6], y0[6:], la)
    Jt = Jy @ _reference_output_jacobian(state, sig, xn, net.y_scale)
    A = Jt @ Jt.T
    step = -Jt.T @ np.linalg.solve(A + lam * np.trace(A) / len(r) * np.eye(len(r)), r)
    W, B, V, x_ref, y_ref = state
    h, n_in = W.shape
    new_state = (W + step[:h * n_in].reshape(h, n_in), B + step[h * n_in:h * n_in + h],
                 V + step[h * n_in + h:].reshape(V.shape), x_ref, y_ref)
    y1 = _reference_forward(new_state, x, net.x_scale, net.y_scale)[0]
    assert mdl.loss(y1[:6], y1[6:], la) < r @ r           # the first trial is accepted

    status = net.solve_into(la)
    n = mdl.num_unknowns
    tail = 2 * n + mdl.num_cables
    assert net.out[tail + 1] == 1 and net.out[tail + 3] == 1
    assert np.abs(net.out[:n] - y1).max() <= 1e-12 * np.abs(y1).max()
    if status == 0:                                      # accepted: the new weights are stored
        for a, b in zip(net.get_state()[:3], new_state[:3]):
            assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max())


def test_sgd_iterations_equal_the_paper_update_in_numpy(craft):
    """Ten SGD iterations (eqs. 15-17) in numpy give the kernel's weights to 1e-12."""
    mdl, truth = craft
    alpha = 1e-4
    net = UFKNN(mdl, hidden_nodes=16, optimizer='sgd', learning_rate=alpha, max_iterations=10,
                loss_threshold=0.0)
    net.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    la = truth.undeformed_lengths[30]
    W, B, V, x_ref, y_ref = (a.copy() for a in net.get_state())
    before = net.get_state()
    x = np.concatenate([la, mdl.gravity_wrench()])
    for _ in range(10):
        y, sig, xn = _reference_forward((W, B, V, x_ref, y_ref), x, net.x_scale, net.y_scale)
        r, Jy = mdl.residuals_and_jacobian(y[:6], y[6:], la)
        e = net.y_scale * (2.0 * Jy.T @ r)
        q = sig * (1.0 - sig) * (V.T @ e)
        V -= alpha * np.outer(e, sig)
        B -= alpha * q
        W -= alpha * np.outer(q, xn)
    y_final = _reference_forward((W, B, V, x_ref, y_ref), x, net.x_scale, net.y_scale)[0]
    net.solve_into(la)
    n = mdl.num_unknowns
    assert net.out[2 * n + mdl.num_cables + 1] == 10
    assert np.abs(net.out[:n] - y_final).max() <= 1e-12 * np.abs(y_final).max()
    # not converged (threshold 0): the trained weights are not stored
    assert all(np.array_equal(a, b) for a, b in zip(net.get_state(), before))


@pytest.mark.parametrize('name', ['ufknn', 'newton', 'lsq'])
def test_fused_entry_matches_solve_and_the_model(craft, name):
    """
    solve_into finds the simulator's pose; its buffer agrees with the model's numpy path.

    Truth: the simulator's poses and tensions (the inverse problem, not a forward
    solver). The residuals, elongated lengths and status of the buffer agree with
    the model's numpy path and the FKResult built by make_result; solve() run in
    lockstep on a second solver returns the same buffer through FKResult.from_output.
    """
    from cdpr_fk.solver_base import make_result
    mdl, truth = craft
    fused, plain = make_solver(name, mdl), make_solver(name, mdl)
    for s in (fused, plain):
        s.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    n = mdl.num_unknowns
    m = mdl.num_cables
    for k in range(1, 40):
        la = truth.undeformed_lengths[k]
        status = fused.solve_into(la)
        res = plain.solve(la)
        out = fused.out
        assert status == 0
        np.testing.assert_allclose(out[:6], truth.poses[k], rtol=0, atol=1e-6)
        np.testing.assert_allclose(out[6:n], truth.tensions[k], rtol=0, atol=1e-3)
        assert np.array_equal(out[:n], np.r_[res.pose, res.tensions]) and res.acceptable
        ref = make_result(mdl, out[:6].copy(), out[6:n].copy(), la, None, 0, 0.0, name,
                          fused.accept_loss)
        assert np.abs(out[n:2 * n] - ref.residuals).max() <= 1e-12
        assert out[2 * n + m] == pytest.approx(out[n:2 * n] @ out[n:2 * n], rel=1e-12)
        assert STATUS_NAMES[status] == ref.status and (status == 0) == ref.acceptable
        # elongated lengths from the inverse kinematics, not from the residual formula
        np.testing.assert_allclose(fused.out_elongated, mdl.elongated_lengths(out[:6]),
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(fused.out_elongated, res.elongated_lengths, rtol=0, atol=1e-12)


@pytest.mark.parametrize('name', ['ufknn', 'newton', 'lsq'])
def test_bad_input_names_the_cable_and_keeps_the_state(craft, name):
    mdl, truth = craft
    s = make_solver(name, mdl)
    s.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    before = s.get_state()
    good = truth.undeformed_lengths[3]
    cable = mdl.robot.cable_names[1]
    cases = [(np.where(np.arange(mdl.num_cables) == 1, np.nan, good), None),
             (np.where(np.arange(mdl.num_cables) == 1, -0.5, good), None),
             (good[:-1], None), (good.reshape(1, -1), None),
             (good, np.array([0.0, 0.0, np.inf, 0.0, 0.0, 0.0])), (good, np.zeros(5)),
             (good, np.zeros((6, 1)))]
    for lengths, wrench in cases:
        expected = 'invalid input: ' + invalid_input(mdl, np.asarray(lengths, float), wrench)
        assert s.solve_into(lengths, wrench) == STATUS_NAMES.index('invalid_input')
        result = s.result_from_output(lengths, wrench)
        assert result.message == expected and result.status == 'invalid_input'
        assert not result.acceptable and np.isnan(result.pose).all()
        assert s.solve(lengths, wrench).message == expected
        assert all(np.array_equal(a, b) for a, b in zip(before, s.get_state()))
    assert f'undeformed length of {cable} is nan' in s.solve(cases[0][0]).message
    assert cable in s.solve(cases[1][0]).message


@pytest.mark.parametrize('robot_name', ['craft_like_4c', 'craft_like_4c_pulley'])
def test_status_code_follows_the_fkresult_properties(robot_name):
    """finish_output's status against FKResult.status/acceptable on crafted outputs."""
    mdl = KinetostaticModel(load_robot(packaged_robot_path(robot_name)))
    m, n = mdl.num_cables, mdl.num_unknowns
    ea = mdl.axial_stiffness
    rng = np.random.default_rng(3)
    la = np.full(m, 3.0)
    base_t = np.full(m, 100.0)
    variants = {'ok': base_t, 'slack': np.r_[-1e-9, base_t[1:]],
                'overstretched': np.r_[base_t[:-1], MAX_STRAIN * ea[-1] * (1 + 1e-12)],
                'at_limit': np.r_[base_t[:-1], MAX_STRAIN * ea[-1]],
                'zero': np.r_[0.0, base_t[1:]], 'nan': np.r_[np.nan, base_t[1:]]}
    work = np.empty(finish_work_size(m))
    for loss in (1e-15, 1e-12, 2e-12, np.nan):
        for tensions in variants.values():
            out = np.zeros(output_size(m))
            out[:6] = rng.normal(size=6) * 0.1
            out[6:n] = tensions
            out[n:2 * n] = rng.normal(size=n) * 1e-7
            jac = mdl.residuals_and_jacobian(out[:6], np.nan_to_num(out[6:n]), la)[1]
            status = finish_output(out, la, ea, mdl.r, loss, 3, 1, 1e-12, MAX_STRAIN,
                                   mdl.params, jac, work)
            ref = FKResult(pose=out[:6].copy(), tensions=out[6:n].copy(), iterations=3,
                           loss=float('inf') if np.isnan(loss) else loss,
                           converged=bool(loss <= 1e-12), residuals=out[n:2 * n].copy(),
                           undeformed_lengths=la, model=mdl)
            assert STATUS_NAMES[status] == ref.status
            assert (status == 0) == ref.acceptable
            fast = FKResult.from_output(mdl, out, la, 'x', 1e-12, 0.0)
            assert fast.status == ref.status and fast.acceptable == ref.acceptable
            if status != 2:
                np.testing.assert_allclose(fast.elongated_lengths, ref.elongated_lengths,
                                           rtol=1e-15)
    if mdl.has_pulleys:
        # anchor point 1 on its pulley's exit point (on the swivel axis): degenerate
        out = np.zeros(output_size(m))
        out[:3] = mdl.exit_points[0] - mdl.anchor_points[0]
        out[6:n] = base_t
        status = finish_output(out, la, ea, mdl.r, 1e-15, 3, 1, 1e-12, MAX_STRAIN, mdl.params,
                               jac, work)
        assert STATUS_NAMES[status] == 'degenerate_pulley'
        fast = FKResult.from_output(mdl, out, la, 'x', 1e-12, 0.0)
        assert fast.status == 'degenerate_pulley' and not fast.acceptable
        assert fast.degenerate_cable == 0 and mdl.robot.cable_names[0] in fast.message
