"""UFKNN (Algorithm 1): warm start, the weight-space Gauss-Newton step, the paper's SGD."""
import numpy as np
import pytest

from cdpr_fk import ufknn as ufknn_module
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import densify, simulate_path, spiral_path
from cdpr_fk.ufknn import PAPER_SETTINGS, UFKNN


@pytest.fixture(scope="module")
def craft():
    mdl = KinetostaticModel(load_robot(packaged_robot_path("craft_like_4c")))
    dense = simulate_path(mdl, densify(spiral_path(mdl), rate_hz=1000, speed=0.5)[:400], check_stability=False)
    return mdl, dense


def test_warm_start_along_a_dense_path(craft):
    mdl, truth = craft
    net = UFKNN(mdl)
    assert net.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0]).acceptable
    iterations = []
    for k in range(1, len(truth)):
        res = net.solve(truth.undeformed_lengths[k])
        assert res.acceptable
        iterations.append(res.iterations)
        assert np.linalg.norm(res.pose[:3] - truth.poses[k, :3]) < 1e-5 * 1e-3 * 1e3   # 0.01 mm
        assert np.abs(res.tensions - truth.tensions[k]).max() < 0.01
    # warm-started from the previous message the default needs one or two updates
    assert np.median(iterations) <= 2


def test_weights_persist_between_messages(craft):
    mdl, truth = craft
    net = UFKNN(mdl)
    net.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    before = net.get_state()
    net.solve(truth.undeformed_lengths[5])
    after = net.get_state()
    assert not np.array_equal(before[2], after[2])        # V was trained
    assert np.array_equal(before[3], after[3])            # x_ref fixed at initialize
    # prediction without training uses the stored weights
    pred = net.predict(truth.undeformed_lengths[5])
    assert pred[:6] == pytest.approx(net.solve(truth.undeformed_lengths[5]).pose, abs=1e-6)


def test_lm_step_moves_output_by_the_newton_step(craft):
    """With a tiny damping, one weight-space step changes y by -J_y^-1 r (to first order)."""
    mdl, truth = craft
    net = UFKNN(mdl)
    net.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    la = truth.undeformed_lengths[40]                     # 20 mm along the path
    y0 = net.predict(la)
    r, J = mdl.residuals_and_jacobian(y0[:6], y0[6:], la)
    newton_y = y0 - np.linalg.solve(J, r)
    one_step = UFKNN(mdl, loss_threshold=0.0, max_iterations=1, step_tolerance=0.0)
    one_step.set_state(net.get_state())
    one_step._state[1] = 1e-14                            # the damping of the next message
    one_step.solve_into(la)
    n = mdl.num_unknowns
    out = one_step.out
    tail = 2 * n + mdl.num_cables                         # loss, iterations, status, steps
    assert out[tail + 1] == 1 and out[tail + 3] == 1     # one iteration, one accepted step
    y1 = out[:n]
    assert np.abs(y1 - newton_y).max() < 1e-3 * np.abs(newton_y - y0).max()


def test_trained_weights_reproduce_the_reported_solution(craft):
    """The LM kernel evaluates trial steps without building the trial weights
    (W x + B and V sigma are shifted in place); the weights it then stores must
    give, through the plain forward pass, exactly the output it reported."""
    mdl, truth = craft
    net = UFKNN(mdl)
    net.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    iterations = set()
    for k in (10, 30, 60, 120, 399):                    # 5 mm to 0.2 m along the path: 1 to several steps
        res = net.solve(truth.undeformed_lengths[k])
        assert res.acceptable
        iterations.add(res.iterations)
        y = np.concatenate([res.pose, res.tensions])
        assert np.abs(net.predict(truth.undeformed_lengths[k]) - y).max() <= 1e-12 * np.abs(y).max()
        assert res.loss == pytest.approx(mdl.loss(res.pose, res.tensions, truth.undeformed_lengths[k]), rel=1e-9)
    assert max(iterations) > 1                          # the multi-step path was exercised


def test_paper_sgd_settings_run_and_reduce_the_loss(craft):
    mdl, truth = craft
    net = UFKNN(mdl, hidden_nodes=PAPER_SETTINGS["hidden_nodes"], optimizer="sgd",
                learning_rate=PAPER_SETTINGS["learning_rate"], mu=PAPER_SETTINGS["mu"],
                loss_threshold=PAPER_SETTINGS["loss_threshold"], max_iterations=20000)
    assert net.accept_loss == 0.0015
    first = net.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    assert first.acceptable
    # 10 cm away the first prediction is far above the threshold; SGD brings it under
    far = simulate_path(mdl, truth.poses[:1] + np.array([0.1, 0, 0, 0, 0, 0]))
    start_loss = mdl.loss(*np.split(net.predict(far.undeformed_lengths[0]), [6]), far.undeformed_lengths[0])
    res = net.solve(far.undeformed_lengths[0])
    assert start_loss > 0.0015
    assert res.loss <= 0.0015 and res.iterations > 1


def test_sgd_iteration_cap_is_not_converged(craft):
    mdl, truth = craft
    net = UFKNN(mdl, optimizer="sgd", loss_threshold=1e-12, max_iterations=5)
    res = net.initialize(truth.poses[0] + np.array([0.05, 0, 0, 0, 0, 0]), truth.tensions[0],
                         truth.undeformed_lengths[0])
    assert res.iterations == 5 and not res.converged and not net.initialized


def test_mu_changes_the_model_loss(craft):
    mdl, _ = craft
    net = UFKNN(mdl, mu=10.0)
    assert net.model.mu == 10.0 and mdl.mu == 50.0
