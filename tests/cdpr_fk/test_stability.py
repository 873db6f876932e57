"""
The stability gate: only stable, upright equilibria are accepted, by every solver, warm and cold.

Independent judge: the potential energy at fixed undeformed lengths
(``KinetostaticModel.potential_energy``, elastic plus gravity), its Hessian by
second differences of energy values (no gradient, no Jacobian, no Schur
complement), and R[2, 2] for upright. Constructed robot ("top heavy"): four
cables from the corners of a 2 m square at 2 m height to a 0.2 m square on the
platform, centre of mass h above P. With h = 0 the upright pose is stable and a
twisted one (yaw pi, cables crossing, 0.55 m higher) is an unstable
equilibrium; with h = 0.2 m the upright pose is unstable too, and the only
stable equilibrium is upside down (flipped).
"""
import numpy as np
import pytest

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path, robot_from_dict
from cdpr_fk.simulation import simulate_path, spiral_path
from cdpr_fk.solver_base import STATUS_NAMES, STATUS_UNSTABLE
from cdpr_fk.solvers import cold_start, initial_tensions, make_solver, newton_solve

SOLVERS = [('newton', {}), ('ufknn', {}), ('ufknn', {'optimizer': 'sgd', 'hidden_nodes': 16}),
           ('lsq', {})]


def top_heavy(h: float) -> KinetostaticModel:
    cables = [{'name': f'c{k + 1}', 'joint': f'j{k + 1}', 'exit_point': [sx, sy, 2.0],
               'anchor_point': [0.1 * sx, 0.1 * sy, 0.0]}
              for k, (sx, sy) in enumerate([(1, 1), (-1, 1), (-1, -1), (1, -1)])]
    return KinetostaticModel(robot_from_dict({
        'robot': {'name': 'top_heavy', 'base_frame': 'b', 'platform_frame': 'p'},
        'platform': {'mass': 5.0, 'center_of_mass': [0.0, 0.0, h],
                     'characteristic_length': 0.3},
        'cable_properties': {'elastic_modulus': 100e9, 'diameter': 1e-3, 'tension_min': 0.0,
                             'tension_max': 1000.0},
        'cables': cables}))


def energy_hessian_from_values(model, pose, lengths, step=1e-5):
    """Second differences of the potential energy (values only), (6, 6)."""
    H = np.empty((6, 6))
    e = np.eye(6) * step
    V = model.potential_energy
    for i in range(6):
        for j in range(i, 6):
            H[i, j] = H[j, i] = (V(pose + e[i] + e[j], lengths) - V(pose + e[i] - e[j], lengths)
                                 - V(pose - e[i] + e[j], lengths)
                                 + V(pose - e[i] - e[j], lengths)) / (4 * step * step)
    return H


def judge(model, pose, lengths) -> str:
    """'stable', 'unstable' or 'flipped' by the energy and R[2, 2] alone."""
    if np.cos(pose[3]) * np.cos(pose[4]) <= 0.0:
        return 'flipped'
    eig = np.linalg.eigvalsh(energy_hessian_from_values(model, pose, lengths))
    return 'stable' if eig[0] > 1e-6 * abs(eig).max() else 'unstable'


def equilibrium(model, lengths, start):
    """The equilibrium Newton reaches from a start pose (loss <= 1e-20 checked)."""
    t0 = initial_tensions(model, np.asarray(start, float))
    y, r, _ = newton_solve(model, lengths, None, np.asarray(start, float), t0)
    assert r @ r < 1e-20 and (y[6:] > 0).all()
    return y[:6], y[6:]


@pytest.fixture(scope='module')
def case_two():
    """h = 0: the upright equilibrium is stable, the twisted one unstable."""
    model = top_heavy(0.0)
    upright = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    lengths = model.undeformed_lengths(upright, initial_tensions(model, upright))
    stable = equilibrium(model, lengths, upright)
    twisted = equilibrium(model, lengths, [0.0, 0.0, 1.5, 0.0, 0.0, np.pi])
    assert judge(model, stable[0], lengths) == 'stable'
    assert judge(model, twisted[0], lengths) == 'unstable' and twisted[0][2] > 1.5
    return model, lengths, stable, twisted


@pytest.fixture(scope='module')
def case_none():
    """h = 0.2 m: upright and twisted unstable, the only stable one flipped."""
    model = top_heavy(0.2)
    upright = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    lengths = model.undeformed_lengths(upright, initial_tensions(model, upright))
    unstable = equilibrium(model, lengths, upright)
    flipped = equilibrium(model, lengths, [0.0, 0.0, 1.0, np.pi, 0.0, 0.0])
    assert judge(model, unstable[0], lengths) == 'unstable'
    assert judge(model, flipped[0], lengths) == 'flipped'
    flipped_eig = np.linalg.eigvalsh(energy_hessian_from_values(model, flipped[0], lengths))
    assert flipped_eig[0] > 0.0          # a minimum of the energy, refused only for being flipped
    return model, lengths, unstable, flipped


def test_analytic_hessian_equals_the_finite_difference_reference():
    """stiffness_matrix (Schur complement of J) vs energy_hessian (differences of the gradient)."""
    checked = 0
    for name in ('craft_like_4c', 'craft_like_4c_pulley', 'mixed_pulley_4c', 'asymmetric_3c'):
        model = KinetostaticModel(load_robot(packaged_robot_path(name)))
        truth = simulate_path(model, spiral_path(model, n=12), check_stability=False)
        for pose, t, la, w in zip(truth.poses, truth.tensions, truth.undeformed_lengths,
                                  truth.wrenches):
            # gravity at the centre of mass; the same wrench given (a constant torque has no
            # potential, so only where the centre of mass is at P)
            for wrench in (None,) + (() if model.has_com_offset else (w,)):
                H = model.stiffness_matrix(pose, t, la, wrench)
                ref = model.energy_hessian(pose, la)
                np.testing.assert_allclose(H, ref, rtol=0, atol=1e-6 * np.abs(ref).max(),
                                           err_msg=name)
                checked += 1
    for h, starts in ((0.0, ([0, 0, 1.0, 0, 0, 0], [0, 0, 1.5, 0, 0, np.pi])),
                      (0.2, ([0, 0, 1.0, 0, 0, 0], [0, 0, 1.0, np.pi, 0, 0]))):
        model = top_heavy(h)
        la = model.undeformed_lengths(np.array(starts[0], float),
                                      initial_tensions(model, np.array(starts[0], float)))
        for start in starts:            # stable, unstable and flipped equilibria
            pose, t = equilibrium(model, la, start)
            H = model.stiffness_matrix(pose, t, la)
            ref = energy_hessian_from_values(model, pose, la)
            np.testing.assert_allclose(H, ref, rtol=0, atol=1e-5 * np.abs(ref).max())
            checked += 1
    assert checked >= 4 * 12 + 4


def test_cold_start_returns_the_stable_equilibrium_and_names_the_refused(case_two):
    model, lengths, stable, twisted = case_two
    res = cold_start(model, lengths)
    assert res.acceptable and res.status == 'ok'
    np.testing.assert_allclose(res.pose, stable[0], atol=1e-8)
    assert judge(model, res.pose, lengths) == 'stable' and res.min_hessian_eigenvalue > 0
    assert 'refused' in res.message and 'unstable equilibrium' in res.message
    assert model.potential_energy(res.pose, lengths) < model.potential_energy(twisted[0],
                                                                              lengths)


@pytest.mark.parametrize('kind,settings', SOLVERS)
def test_every_solver_refuses_the_unstable_equilibrium_and_keeps_the_stable(case_two, kind,
                                                                            settings):
    model, lengths, stable, twisted = case_two
    solver = make_solver(kind, model, **settings)
    res = solver.initialize(twisted[0], twisted[1], lengths)
    assert res.status == 'unstable' and not res.acceptable and not solver.initialized
    assert res.converged and res.taut
    np.testing.assert_allclose(res.pose[:3], twisted[0][:3], atol=1e-6)   # refused, not lost
    assert 'not positive definite' in res.message
    res = solver.initialize(stable[0], stable[1], lengths)
    assert res.acceptable and solver.initialized
    for k in range(1, 4):               # warm solves nearby stay on the stable branch
        la = lengths * (1.0 + 2e-6 * k * np.array([1.0, -0.5, 0.3, -0.2]))   # strain 2.5e-4
        res = solver.solve(la)
        assert res.acceptable, res.message
        assert judge(model, res.pose, la) == 'stable'
        code = solver.solve_into(la)
        assert code == 0 and np.allclose(solver.out_pose, res.pose, atol=1e-9)


def test_only_unstable_or_flipped_equilibria_give_status_unstable(case_none):
    model, lengths, unstable, flipped = case_none
    res = cold_start(model, lengths)
    assert res.status == 'unstable' and not res.acceptable
    assert 'no stable upright equilibrium' in res.message and 'taut equilibria found' in res.message
    for kind, settings in SOLVERS:
        for (pose, t), why in ((unstable, 'not positive definite'), (flipped, 'flipped')):
            solver = make_solver(kind, model, **settings)
            res = solver.initialize(pose, t, lengths)
            assert res.status == 'unstable' and why in res.message, (kind, res.message)
            assert not res.acceptable and not solver.initialized
    # the fused entries return the code; the result built from the buffer says why
    solver = make_solver('newton', model)
    solver.set_state((flipped[0], flipped[1]))
    assert solver.solve_into(lengths) == STATUS_UNSTABLE == STATUS_NAMES.index('unstable')
    assert 'flipped' in solver.result_from_output(lengths).message
    assert solver.get_state()[0][3] == pytest.approx(flipped[0][3])      # warm start untouched


def test_a_cable_with_no_taut_equilibrium_is_named():
    """
    One cable 8 cm too long: it is slack at the three-cable equilibrium; the status names it.

    The warm solve converges with that cable in compression (status slack, the cable named
    first); the cold start finds only refused taut equilibria (flipped or unstable: status
    unstable) and names the compressed cable of the other solutions.
    """
    model = KinetostaticModel(load_robot(packaged_robot_path('craft_like_4c')))
    truth = simulate_path(model, spiral_path(model, n=3), check_stability=False)
    la = truth.undeformed_lengths[1].copy()
    la[1] += 0.08
    # independent truth: the robot without cable_2 hangs where cable_2 would be slack
    data = {'robot': {'name': 'three', 'base_frame': 'b', 'platform_frame': 'p'},
            'platform': {'mass': model.robot.mass, 'characteristic_length': model.r},
            'cable_properties': {'elastic_modulus': float(model.robot.elastic_modulus[0]),
                                 'diameter': float(model.robot.diameter[0]),
                                 'tension_min': 0.0, 'tension_max': 1000.0},
            'cables': [{'name': n, 'joint': n, 'exit_point': a.tolist(), 'anchor_point': b.tolist()}
                       for i, (n, a, b) in enumerate(zip(model.robot.cable_names,
                                                         model.exit_points, model.anchor_points))
                       if i != 1]}
    three = KinetostaticModel(robot_from_dict(data))
    hang = cold_start(three, np.delete(la, 1))
    assert hang.acceptable
    assert model.elongated_lengths(hang.pose)[1] < la[1]          # cable_2 would be slack there
    for kind in ('newton', 'lsq'):      # (the UFKNN does not converge there in 50 iterations)
        solver = make_solver(kind, model)
        solver.initialize(truth.poses[1], truth.tensions[1], truth.undeformed_lengths[1])
        assert STATUS_NAMES[solver.solve_into(la)] == 'slack', kind
        res = solver.result_from_output(la)
        assert res.slack_cables[0] == 'cable_2' and 'went slack: cable_2' in res.message, kind
    res = cold_start(model, la)
    assert res.status == 'unstable' and not res.acceptable
    assert 'in compression (cable_2' in res.message


def test_the_fused_solve_refuses_unstable_and_flipped_equilibria(case_none):
    # the load-cell-fused solve (cdpr_fk.fusion) goes through the same gate: started on
    # each refused equilibrium with load cells that agree with it, it publishes nothing
    from cdpr_fk.fusion import FusionProblem, output_size
    model, lengths, unstable, flipped = case_none
    problem = FusionProblem(model)
    for (pose, t), why in ((unstable, 'unstable'), (flipped, 'flipped')):
        published = np.full(output_size(model.num_cables), -7.0)
        status = problem.solve(lengths, None, pose, t, t, np.ones(model.num_cables),
                               published=published)
        assert status == STATUS_UNSTABLE, (why, STATUS_NAMES[status])
        assert (published == -7.0).all(), why          # nothing written for publication
