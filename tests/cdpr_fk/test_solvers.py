"""Forward solvers: round trips through the inverse problem, cold start, bad input."""
import numpy as np
import pytest

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import simulate_path, spiral_path
from cdpr_fk.solvers import cold_start, make_solver

SOLVERS = [("newton", {}), ("lsq", {}), ("ufknn", {})]


def setup_path(name, n=25):
    mdl = KinetostaticModel(load_robot(packaged_robot_path(name)))
    if name == "asymmetric_3c":
        wps = spiral_path(mdl, n=n, radius=0.2, z_start=1.0, z_end=1.6)
    else:
        wps = spiral_path(mdl, n=n)
    return mdl, simulate_path(mdl, wps)


@pytest.fixture(scope="module", params=["craft_like_4c", "asymmetric_3c", "craft_8c"])
def path(request):
    return setup_path(request.param)


@pytest.mark.parametrize("solver,settings", SOLVERS)
def test_round_trip_every_solver(path, solver, settings):
    mdl, truth = path
    s = make_solver(solver, mdl, **settings)
    first = s.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    assert first.acceptable
    for k in range(1, len(truth)):
        res = s.solve(truth.undeformed_lengths[k])
        assert res.acceptable, res.message
        # a converged solve (loss <= 1e-12) is 100x inside the 0.01 mm / 0.01 deg / 0.01 N targets
        assert np.abs(res.pose[:3] - truth.poses[k, :3]).max() < 1e-6
        assert np.abs(res.pose[3:] - truth.poses[k, 3:]).max() < 1e-6
        assert np.abs(res.tensions - truth.tensions[k]).max() < 1e-4
        assert res.elongated_lengths == pytest.approx(truth.elongated_lengths[k], abs=1e-6)
        assert np.abs(res.length_residuals).max() < 1e-6
        assert res.solver in (solver, "ufknn")


def test_solvers_agree_under_fixed_tension_protocol():
    mdl = KinetostaticModel(load_robot(packaged_robot_path("craft_like_4c")))
    truth = simulate_path(mdl, spiral_path(mdl, n=20), protocol="fixed_tension")
    for solver, settings in SOLVERS:
        s = make_solver(solver, mdl, **settings)
        s.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0], truth.wrenches[0])
        for k in range(1, len(truth)):
            res = s.solve(truth.undeformed_lengths[k], truth.wrenches[k])
            assert res.acceptable
            assert np.abs(res.pose - truth.poses[k]).max() < 1e-6
            assert np.abs(res.tensions - truth.tensions[k]).max() < 1e-4


def test_cold_start_recovers_the_stable_pose(path):
    mdl, truth = path
    for k in (0, len(truth) // 2, len(truth) - 1):
        res = cold_start(mdl, truth.undeformed_lengths[k])
        assert res.acceptable, res.message
        assert res.min_hessian_eigenvalue > 0
        assert np.abs(res.pose - truth.poses[k]).max() < 1e-8
        assert np.abs(res.tensions - truth.tensions[k]).max() < 1e-6


def test_cold_start_reports_when_no_taut_equilibrium():
    mdl = KinetostaticModel(load_robot(packaged_robot_path("craft_like_4c")))
    # cables far too short to reach anywhere below the exit points together
    res = cold_start(mdl, np.array([0.2, 0.2, 0.2, 0.2]))
    assert not res.acceptable
    # cables so long that the platform would hang far below the floor still have
    # an equilibrium; the cold start must find the taut, stable one
    res = cold_start(mdl, np.array([6.0, 6.0, 6.0, 6.0]))
    assert res.acceptable and res.taut and res.min_hessian_eigenvalue > 0
    assert res.pose[2] < -2.0 and np.allclose(res.tensions, res.tensions[0], rtol=1e-6)


@pytest.mark.parametrize("solver,settings", SOLVERS)
def test_bad_input_does_not_poison_the_warm_start(solver, settings):
    mdl, truth = setup_path("craft_like_4c", n=10)
    reference = make_solver(solver, mdl, **settings)
    tested = make_solver(solver, mdl, **settings)
    for s in (reference, tested):
        s.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    unsolvable = [np.full(4, np.nan), truth.undeformed_lengths[3] * np.array([1, 1, 1, np.inf]),
                  np.full(4, 0.2)]
    for k in range(1, len(truth)):
        expected = reference.solve(truth.undeformed_lengths[k])
        if k == 3:
            for bad in unsolvable:
                res = tested.solve(bad)
                assert not res.acceptable
            # a 10 cm jump of one cable may have a taut equilibrium: if it is
            # accepted, the warm start moves, but the path is found again
            tested.solve(truth.undeformed_lengths[3] + np.array([0.1, 0, 0, 0]))
        got = tested.solve(truth.undeformed_lengths[k])
        assert got.acceptable
        assert got.pose == pytest.approx(expected.pose, abs=1e-6)
        if k < 3:
            assert got.pose == pytest.approx(expected.pose, abs=1e-15)


def test_make_solver_rejects_unknown_names():
    mdl = KinetostaticModel(load_robot(packaged_robot_path("craft_like_4c")))
    with pytest.raises(ValueError, match="unknown solver"):
        make_solver("magic", mdl)
    with pytest.raises(ValueError, match="optimizer"):
        make_solver("ufknn", mdl, optimizer="adam")
    with pytest.raises(RuntimeError, match="not initialized"):
        make_solver("newton", mdl).solve(np.ones(4))


def test_invalid_input_is_reported_not_solved():
    mdl, truth = setup_path("craft_like_4c", n=3)
    s = make_solver("newton", mdl)
    s.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    state = s.get_state()
    cases = {"shape": np.ones(3), "cable_2 is nan": np.array([2.0, np.nan, 2.0, 2.0]),
             "cable_4 is -1 m": np.array([2.0, 2.0, 2.0, -1.0])}
    for why, lengths in cases.items():
        res = s.solve(lengths)
        assert res.status == "invalid_input" and not res.acceptable
        assert why.split()[0] in res.message
    assert s.solve(truth.undeformed_lengths[1], np.array([0, 0, np.nan, 0, 0, 0])).status == "invalid_input"
    assert all(np.array_equal(a, b) for a, b in zip(state, s.get_state()))
    assert cold_start(mdl, np.array([np.inf, 2, 2, 2])).status == "invalid_input"
