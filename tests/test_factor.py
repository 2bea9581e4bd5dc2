"""The factorisations the local solver builds: SuperLU, and CHOLMOD (cholespy) for warm drags' bases."""
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

import lqh
from lqh.core.energy import build_energy
from lqh.solvers.base import CholeskyFactor, factor_spd
from lqh.solvers.local import principal_submatrix, posmap


def support_system(k=3, n=400):
    V, F = lqh.icosphere(k)
    E = build_energy(V, F)
    S = np.arange(n, dtype=np.int64)
    A, _ = principal_submatrix(E.Q, S, posmap(len(V)))
    return A


def test_cholesky_factor_ignores_spare_capacity_past_the_entries():
    """cholespy takes len(data) as the entry count; arrays longer than indptr[-1] must be cut."""
    A = sp.csr_matrix(support_system())
    b = np.random.default_rng(2).normal(size=A.shape[0])
    x = CholeskyFactor(A).solve(b)
    A.indices = np.concatenate([A.indices, np.full(50, 10 ** 6, dtype=A.indices.dtype)])
    A.data = np.concatenate([A.data, np.full(50, np.nan)])
    np.testing.assert_array_equal(CholeskyFactor(A).solve(b), x)


def test_cholesky_factor_solves_like_superlu():
    A = support_system()
    before = (A.indptr.copy(), A.indices.copy(), A.data.copy())
    ch = CholeskyFactor(A.T)               # a CSC, as the local solver's base passes it
    lu = sla.splu(sp.csc_matrix(A))
    rng = np.random.default_rng(0)
    for b in (rng.normal(size=A.shape[0]), rng.normal(size=(A.shape[0], 8)), np.asfortranarray(
            rng.normal(size=(A.shape[0], 3)))):
        x = ch.solve(b)
        assert x.shape == b.shape
        assert np.abs(A @ x - b).max() <= 1e-10 * np.abs(b).max() * np.abs(A).max() * A.shape[0]
        np.testing.assert_allclose(x, lu.solve(b), rtol=0, atol=1e-9 * np.abs(x).max())
    # the caller's arrays are untouched (cholespy sorts and reallocs CSC input in place)
    for a, c in zip(before, (A.indptr, A.indices, A.data)):
        np.testing.assert_array_equal(a, c)


def test_cholesky_factor_of_rows_out_of_order():
    A = sp.csr_matrix(support_system())
    A = sp.csr_matrix((A.data[:A.nnz].copy(), A.indices[:A.nnz].copy(), A.indptr.copy()), shape=A.shape)
    rng = np.random.default_rng(1)
    for r in range(A.shape[0]):                  # shuffle each row's entries
        lo, hi = A.indptr[r], A.indptr[r + 1]
        perm = lo + rng.permutation(hi - lo)
        A.indices[lo:hi], A.data[lo:hi] = A.indices[perm], A.data[perm]
    A.has_sorted_indices = False
    b = rng.normal(size=A.shape[0])
    for M in (A, sp.csc_matrix((A.data, A.indices, A.indptr), shape=A.shape)):   # (symmetric: A^T = A)
        before = (M.indices.copy(), M.data.copy())
        x = CholeskyFactor(M).solve(b)
        assert np.abs(A @ x - b).max() <= 1e-9 * np.abs(b).max()
        # untouched: given CSC, cholespy would sort these arrays in place and realloc() them
        np.testing.assert_array_equal(M.indices, before[0])
        np.testing.assert_array_equal(M.data, before[1])


def test_cholesky_factor_refuses_a_wrong_right_hand_side():
    ch = CholeskyFactor(support_system())
    with pytest.raises(ValueError, match="right-hand side of shape"):
        ch.solve(np.ones(7))
    assert ch.solve(np.zeros((400, 0))).shape == (400, 0)


def test_factor_spd_falls_back_to_superlu():
    A = support_system()
    assert isinstance(factor_spd(A.T, many_solves=True), CholeskyFactor)
    assert not isinstance(factor_spd(A.T), CholeskyFactor)            # cold solves: SuperLU
    indefinite = sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))
    f = factor_spd(indefinite, many_solves=True)
    assert not isinstance(f, CholeskyFactor)
    np.testing.assert_allclose(indefinite @ f.solve(np.ones(2)), np.ones(2))


def test_a_warm_drag_builds_cholesky_bases_and_gets_the_same_optimum():
    """Both factorisations along one drag; each step certified on the whole mesh and equal to 1e-9."""
    V, F = lqh.icosphere(4)
    E = build_energy(V, F)
    runs = {}
    for chol in (True, False):
        field = lqh.LocalizedField(V, F, E=E, solver="local")
        backend = field.backend("local")
        backend.warm_cholesky = chol
        backend.max_border = backend.max_new_columns = 4      # refactor often: warm steps build bases
        kinds, us = set(), []
        for k in range(8):
            res = field.solve([0, 40], [1.0 + 0.05 * k, -0.5], 4e4 * (1 + 0.03 * k))
            assert res.status == "solved", res.message
            assert res.kkt_residual <= 1e-8
            us.append(res.u)
            kinds.add(type(backend._base.lu).__name__)
        runs[chol] = (kinds, us)
    assert "CholeskyFactor" in runs[True][0] and "CholeskyFactor" not in runs[False][0]
    for a, b in zip(runs[True][1], runs[False][1]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())


def test_without_cholespy_everything_is_superlu(monkeypatch):
    from lqh.solvers import base
    monkeypatch.setattr(base, "_cholespy", None)
    assert not isinstance(factor_spd(support_system().T, many_solves=True), CholeskyFactor)


def test_the_group_solvers_preconditioner_is_a_cholesky_factor_and_changes_nothing():
    """A rotation drag (the group solver): the same optimum with either preconditioner factor."""
    from lqh.deform.deformer import Deformer, rotation_matrix
    V, F = lqh.icosphere(4)
    E = build_energy(V, F)
    region = np.flatnonzero(np.linalg.norm(V - V[0], axis=1) < 0.15)
    out = {}
    for chol in (True, False):
        d = Deformer(V, F, mode="grouped", E=E).set_handles([region])
        steps = []
        for k in range(4):
            r = d.deform(offsets=[[0.0, 0.02 * k, 0.1]], rotations=[rotation_matrix([0, 0, 1], 0.3 + 0.02 * k)],
                         lam=3e3)
            if k == 0:
                d._group.cholesky_preconditioner = chol
            assert r.ok, r.status
            steps.append(r.V)
        out[chol] = (type(d._group._scalar_factor[1]).__name__, steps)
    assert out[True][0] == "CholeskyFactor" and out[False][0] == "SuperLU"
    for a, b in zip(out[True][1], out[False][1]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


def test_a_cholesky_base_serves_more_new_border_columns_than_a_superlu_one():
    """A set 100 vertices past the base: a Cholesky base (a warm solve's) borders it, since its
    columns cost a third as much; a SuperLU base refuses (a refactor is cheaper). The bordered
    solution is the direct solve's."""
    import scipy.sparse.linalg as sla
    from lqh.solvers import local
    V, F = lqh.icosphere(4)
    Q = lqh.LocalizedField(V, F).E.Q
    pm = local.posmap(Q.shape[0])
    B = local._dilate(Q, np.array([0]), 6, pm)
    ring = np.setdiff1d(local._dilate(Q, B, 1, pm), B)
    S = np.union1d(B, ring[:100])
    assert len(S) == len(B) + 100
    rhs = np.cos(np.arange(len(S)))
    direct = sla.spsolve(Q[S][:, S].tocsc(), rhs)
    chol = local._Base(Q, B, pm, many_solves=True)
    assert isinstance(chol.lu, CholeskyFactor)
    x = chol.solve(Q, S, rhs, max_border=200)
    assert x is not None and chol.last_bordered
    np.testing.assert_allclose(x, direct, rtol=0, atol=1e-9 * np.abs(direct).max())
    assert local._Base(Q, B, pm, many_solves=False).solve(Q, S, rhs, max_border=200) is None


def test_large_support_systems_factor_with_cholmods_supernodal_cholesky():
    """At CHOLMOD_MIN vertices factor_spd gives cvxopt's CHOLMOD: 1-D and 2-D right-hand sides solve
    to rounding against SuperLU, and an indefinite matrix falls back to SuperLU."""
    from lqh.solvers import base
    if not base.cholmod_available():
        pytest.skip("cvxopt not installed")
    n = base.CHOLMOD_MIN
    V, F = lqh.grid(100, n // 100)
    Q = build_energy(V, F).Q.tocsr()
    A = (Q + sp.identity(Q.shape[0]) * 1e-3 * abs(Q).max()).tocsr()       # n vertices, positive definite
    assert A.shape[0] == n
    f = factor_spd(A.T.tocsc())
    assert isinstance(f, base.SymbolicCholesky)
    small = factor_spd(A[:n - 1][:, :n - 1].T.tocsc())
    assert not isinstance(small, base.SymbolicCholesky)
    rng = np.random.default_rng(0)
    B = rng.standard_normal((A.shape[0], 3))
    ref = sla.splu(A.tocsc()).solve(B)
    np.testing.assert_allclose(f.solve(B), ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(f.solve(B[:, 1]), ref[:, 1], rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    indefinite = (A - sp.identity(A.shape[0]) * 2 * abs(A).max()).tocsr()
    g = factor_spd(indefinite.T.tocsc())
    assert not isinstance(g, base.SymbolicCholesky)
    np.testing.assert_allclose(indefinite @ g.solve(B[:, 0]), B[:, 0], atol=1e-8)
