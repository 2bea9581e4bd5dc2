"""Each implementation of the solver kernels (numpy and compiled) against plain numpy/scipy computations
of the same things: set positions and differences, submatrices, ring dilation, the window product."""
import numpy as np
import pytest
import scipy.sparse as sp

import lqh
from lqh.core.energy import build_energy
from lqh.solvers import kernels
from lqh.solvers.kernels import K


@pytest.fixture(params=["numpy", "numba"])
def impl(request):
    with kernels.using(request.param):
        yield request.param


def sorted_set(rng, hi, size):
    return np.sort(rng.choice(hi, size=min(size, hi), replace=False)).astype(np.int64)


@pytest.mark.parametrize("seed", range(4))
def test_set_kernels_against_numpy_set_operations(impl, seed):
    rng = np.random.default_rng(seed)
    W = sorted_set(rng, 300, 120)
    core = rng.random(len(W)) < 0.8
    for S in (sorted_set(rng, 300, 40), W[rng.random(len(W)) < 0.5], np.zeros(0, dtype=np.int64)):
        where = {int(v): i for i, v in enumerate(W)}
        expect = np.array([where.get(int(v), -1) for v in S], dtype=np.int64)
        np.testing.assert_array_equal(K.positions_sorted(W, S), expect)
        pos, inside = K.locate(W, core, S)
        np.testing.assert_array_equal(pos, expect)
        assert inside == bool(np.all(expect >= 0) and np.all(core[expect[expect >= 0]]))
        B = sorted_set(rng, 300, 50)
        _, added, dropped = K.split_sets(B, S)
        np.testing.assert_array_equal(added, np.setdiff1d(S, B))
        np.testing.assert_array_equal(dropped, np.setdiff1d(B, S))
        cols = rng.permutation(len(B)).astype(np.int64)
        colmap = {int(v): int(c) for v, c in zip(B, cols)}
        np.testing.assert_array_equal(K.columns_of(B, cols, S), [colmap.get(int(v), -1) for v in S])


@pytest.mark.parametrize("seed", range(3))
def test_submatrix_and_dilate_against_scipy_on_a_mesh(impl, seed):
    V, F = lqh.icosphere(3)
    Q = build_energy(V, F).Q
    rng = np.random.default_rng(seed)
    S = sorted_set(rng, len(V), 60 + 40 * seed)
    pm = np.full(len(V), -1, dtype=np.int32)
    ptr, idx, val, core = K.submatrix(Q.indptr, Q.indices, Q.data, S, pm)
    A = sp.csr_matrix((val, idx, ptr), shape=(len(S), len(S)))
    assert (A != Q[S][:, S]).nnz == 0
    np.testing.assert_array_equal(core, np.asarray((Q[S] != 0).sum(axis=1)).ravel() == np.diff(ptr))
    pattern = (abs(Q) > 0).astype(np.int64)
    for rings in (1, 3):
        reach = np.zeros(len(V), dtype=np.int64)
        reach[S] = 1
        for _ in range(rings):
            reach = reach + pattern @ reach
        np.testing.assert_array_equal(K.dilate(Q.indptr, Q.indices, S, rings, pm), np.flatnonzero(reach))
    assert np.all(pm == -1)                     # the scratch map is left clean


def test_window_product_and_group_hessian_against_scipy(impl):
    rng = np.random.default_rng(7)
    A = sp.random(80, 80, density=0.06, random_state=7, format="csr")
    A = (A + A.T + sp.identity(80) * 4.0).tocsr()
    A.sort_indices()
    u = rng.standard_normal(80)
    np.testing.assert_allclose(K.matvec(A.indptr, A.indices, A.data, u), A @ u, rtol=1e-13, atol=1e-13)
    V = rng.standard_normal((80, 3))
    N = rng.standard_normal((80, 3))
    N /= np.linalg.norm(N, axis=1)[:, None]
    c = rng.random(80)
    expect = 2.0 * (A @ V) + c[:, None] * (V - N * np.sum(N * V, axis=1)[:, None])
    np.testing.assert_allclose(K.group_hessian(A.indptr, A.indices, A.data, V, c, N), expect, rtol=1e-13, atol=1e-13)
