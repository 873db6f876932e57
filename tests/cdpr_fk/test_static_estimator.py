"""
StaticEstimator (arrays in, arrays out) and the estimator registry of cdpr_fk.estimator.

The stability gate: a warm solve whose status is 'unstable' (the core's
solvers return it for an unstable or flipped solution) is never published
and re-seeds by a cold start at once, not after cold_start_after_failures.
The solver is stubbed to return it, so the gate works before the core does.
"""
from types import SimpleNamespace

import numpy as np
import pytest

from cdpr_fk import estimator as est_mod
from cdpr_fk.estimator import ConfigError, Estimator, make_estimator, resolve_dynamics_model
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes.fk_config import FkConfig
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import simulate_path, spiral_path
from cdpr_fk.static_estimator import StaticEstimator

ROBOT = load_robot(packaged_robot_path())
PATH = simulate_path(KinetostaticModel(ROBOT), spiral_path(KinetostaticModel(ROBOT), n=6))


def _stub_warm_solves(estimator, status):
    """Make every warm solve of ``estimator`` fail with ``status`` (the seeds still solve)."""
    calls = []

    def solve_into(lengths, wrench=None):
        calls.append(1)
        return 99

    def result_from_output(lengths, wrench=None, solve_time=0.0):
        return SimpleNamespace(status=status, message=f'stub: {status}', solve_time=solve_time,
                               acceptable=False, converged=True, iterations=1, loss=0.0)

    estimator.solver.solve_into = solve_into
    estimator.solver.result_from_output = result_from_output
    return calls


@pytest.mark.parametrize('solver', ['newton', 'ufknn'])
def test_unstable_warm_solve_reseeds_at_once_and_is_never_published(solver):
    est = StaticEstimator(ROBOT, FkConfig.from_values({'solver': solver}))
    assert isinstance(est, Estimator)
    la = PATH.undeformed_lengths
    assert est.add_lengths(0, la[0].copy(), None) == 'ok' and est.cold_starts == 1
    published = est.pose.copy()
    calls = _stub_warm_solves(est, 'unstable')
    # the flipped solution is not published: the cold start's pose is
    assert est.add_lengths(1, la[1].copy(), None) == 'ok'
    assert calls == [1] and est.cold_starts == 2, 're-seeded at the first unstable solve'
    assert est.failed['unstable'] == 1
    assert np.abs(est.pose[:3] - PATH.poses[1, :3]).max() < 1e-5
    assert not np.array_equal(est.pose, published)
    keys = dict(est.diagnostics())
    assert keys['failed unstable'] == '1' and keys['dynamics model'] == 'static'


def test_other_failures_reseed_only_after_cold_start_after_failures():
    est = StaticEstimator(ROBOT, FkConfig.from_values({'solver': 'newton',
                                                       'cold_start_after_failures': 3}))
    la = PATH.undeformed_lengths
    assert est.add_lengths(0, la[0].copy(), None) == 'ok'
    _stub_warm_solves(est, 'not_converged')
    assert est.add_lengths(1, la[1].copy(), None) == 'not_converged'
    assert est.add_lengths(2, la[1].copy(), None) == 'not_converged'
    assert est.cold_starts == 1 and est.pose_covariance is None
    assert est.add_lengths(3, la[1].copy(), None) == 'ok' and est.cold_starts == 2
    assert est.failed['not_converged'] == 2       # the re-seeded one is solved after all


def test_covariance_only_when_asked_for():
    est = StaticEstimator(ROBOT, FkConfig.from_values({'solver': 'newton'}))
    est.want_covariance = False
    la = PATH.undeformed_lengths
    assert est.add_lengths(0, la[0].copy(), None) == 'ok'
    assert est.pose_covariance is None and est.covariances_out == 0
    est.want_covariance = True
    assert est.add_lengths(1, la[1].copy(), None) == 'ok'
    assert est.pose_covariance.shape == (6, 6) and est.covariances_out == 1


def test_dynamics_model_resolution_and_registry(monkeypatch):
    assert resolve_dynamics_model('static', ROBOT)[0] == 'static'
    # a build without the rigid_body estimator
    with monkeypatch.context() as mp:
        mp.delitem(est_mod.ESTIMATORS, 'rigid_body')
        name, why = resolve_dynamics_model('auto', ROBOT)
        assert name == 'static' and 'not available' in why
        with pytest.raises(ConfigError, match=r'dynamics.model.*rigid_body.*not available'):
            resolve_dynamics_model('rigid_body', ROBOT)
        with pytest.raises(ConfigError, match='dynamics.model'):
            FkProcessor(ROBOT, dynamics_model='rigid_body')
    # a registered rigid_body estimator: auto takes it for a robot with platform.inertia only
    monkeypatch.setitem(est_mod.ESTIMATORS, 'rigid_body', 'cdpr_fk.static_estimator:'
                                                          'StaticEstimator')
    assert resolve_dynamics_model('auto', ROBOT)[0] == 'static'           # no inertia
    heavy = SimpleNamespace(has_inertia=True)
    assert resolve_dynamics_model('auto', heavy)[0] == 'rigid_body'
    assert isinstance(make_estimator('rigid_body', ROBOT, FkConfig()), StaticEstimator)
    proc = FkProcessor(ROBOT, dynamics_model='static', solver='newton')
    keys = {kv.key: kv.value for kv in proc.diagnostic_status().values}
    assert keys['dynamics model'] == 'static'
