"""
The compiled pieces below the model: the residual kernel's work layout, the LDL^T gate, angles.

Truth: numpy (memory overlap, eigenvalues), and the rotation matrix of both
Euler triples (the same rotation).
"""
import numpy as np
import pytest

from cdpr_fk.dense_solve import eliminate, ldl_min_pivot, solve_small
from cdpr_fk.model_kernel import MODEL_WORK_LAYOUT, MODEL_WORK_SIZE, model_work_views
from cdpr_fk.rotation import rotation_matrix
from cdpr_fk.stiffness import canonical_angles_into


def test_the_work_buffer_views_are_disjoint_and_cover_it():
    work = np.zeros(MODEL_WORK_SIZE)
    views = model_work_views(work)
    assert len(views) == len(MODEL_WORK_LAYOUT)
    for (name, shape), view in zip(MODEL_WORK_LAYOUT, views):
        assert view.shape == shape, name
        assert np.shares_memory(view, work), name
    for i, (a, (name_a, _)) in enumerate(zip(views, MODEL_WORK_LAYOUT)):
        for b, (name_b, _) in zip(views[i + 1:], MODEL_WORK_LAYOUT[i + 1:]):
            assert not np.shares_memory(a, b), f'{name_a} and {name_b} share memory'
    for k, view in enumerate(views):         # together they are the whole buffer, once
        view[...] = k + 1
    assert (work > 0).all() and sum(v.size for v in views) == MODEL_WORK_SIZE


def test_ldl_pivots_tell_positive_definite_from_not():
    rng = np.random.default_rng(5)
    d = np.empty(6)
    for k in range(200):
        Q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
        eig = rng.uniform(0.1, 10.0, 6) * 10.0 ** rng.uniform(-3, 4, 6)  # mixed units
        if k % 2:
            eig[rng.integers(6)] *= -1e-3
        H = (Q * eig) @ Q.T
        pivot = ldl_min_pivot(H.ravel().copy(), 6, d)
        assert (pivot > 0) == (np.linalg.eigvalsh(H)[0] > 0)
        if pivot > 0:       # the pivots of H scaled to a unit diagonal (Cholesky of it)
            s = 1.0 / np.sqrt(np.diag(H))
            L = np.linalg.cholesky(H * s[:, None] * s[None, :])
            assert pivot == pytest.approx((np.diag(L) ** 2).min(), rel=1e-9)
    assert ldl_min_pivot(np.diag([1.0, -1.0, 1, 1, 1, 1]).ravel(), 6, d) == -np.inf
    assert ldl_min_pivot(np.full(36, np.nan), 6, d) == -np.inf


def test_elimination_with_many_right_hand_sides_matches_numpy():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(7, 7))
    B = rng.normal(size=(7, 3))
    X = B.copy()
    assert eliminate(A.copy(), X, 0.0)
    np.testing.assert_allclose(X, np.linalg.solve(A, B), rtol=1e-12, atol=1e-12)
    x = np.empty(7)
    assert solve_small(A, B[:, 0].copy(), x)
    np.testing.assert_allclose(x, X[:, 0], rtol=1e-13, atol=1e-13)
    A[3] = A[2]                                       # singular
    assert not eliminate(A.copy(), B.copy(), 1e-13)


def test_canonical_angles_are_the_same_rotation_with_pitch_within_90_degrees():
    rng = np.random.default_rng(8)
    for _ in range(500):
        a = rng.uniform(-3.5 * np.pi, 3.5 * np.pi, 3)
        b = a.copy()
        canonical_angles_into(b)
        np.testing.assert_allclose(rotation_matrix(b), rotation_matrix(a), atol=1e-12)
        assert (b > -np.pi).all() and (b <= np.pi).all()
        assert -np.pi / 2 <= b[1] <= np.pi / 2
        if rotation_matrix(a)[2, 2] > 0:              # upright: roll within 90 degrees too
            assert -np.pi / 2 < b[0] < np.pi / 2
    # the other triple of a level platform, as a solver may converge to it
    other = np.array([np.pi + 0.01, np.pi - 0.02, np.pi + 0.3])
    canonical_angles_into(other)
    np.testing.assert_allclose(other, [0.01, 0.02, 0.3], atol=1e-12)
    keep = np.array([0.1, -1.2, 3.0])
    before = keep.copy()
    canonical_angles_into(keep)
    assert np.array_equal(keep, before)               # canonical ones untouched, to the bit
