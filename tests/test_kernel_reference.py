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


def exact_state(rng, m, nM, ncol, cap, nj0):
    """A window of ``m`` rows, 70% of them in the base B, a support that differs from B on about
    ``nj0`` rows (the border columns J, one cache column per row), and the exact path's
    buffers, as :class:`lqh.solvers.homotopy.ExactPath` passes them to ``exact_update``."""
    A = sp.random(m, m, density=6.0 / m, random_state=rng, format="csr")
    A = (A + A.T + sp.identity(m)).tocsr()
    A.sort_indices()
    inB = np.sort(rng.choice(m, int(0.7 * m), replace=False))
    nb = len(inB)
    bposW = np.full(m, -1, dtype=np.int64)
    bposW[inB] = np.arange(nb)
    inS = bposW >= 0
    inS[rng.choice(m, nj0, replace=False)] ^= True
    sW = np.where(inS, rng.choice([-1.0, 1.0], m), 0.0)
    col_of = rng.permutation(ncol)[:m].astype(np.int64)     # each row's cache column
    G = rng.normal(size=(nM, nM))
    M = G @ G.T / nM + np.eye(nM)
    joined = np.flatnonzero(inS != (bposW >= 0))
    nj = len(joined)
    J = np.zeros(cap, dtype=np.int64)
    J[:nj] = col_of[joined]
    colpos = np.full(nM, -1, dtype=np.int64)
    colpos[J[:nj]] = np.arange(nj)
    arow = np.full(cap, -1, dtype=np.int64)
    arow[:nj] = np.where(bposW[joined] < 0, joined, -1)
    rJ = np.zeros((cap, 2))
    rJ[:nj] = np.where(arow[:nj, None] >= 0, rng.normal(size=(nj, 2)), 0.0)
    H = np.zeros((cap, cap))
    H[:nj, :nj] = np.linalg.inv(M[np.ix_(J[:nj], J[:nj])])
    sB = np.where(inS[inB], sW[inB], rng.choice([-1.0, 1.0], nb))
    state = dict(inS=inS, sW=sW, wt=np.zeros(m, dtype=bool), ot=np.zeros(m, dtype=bool), bposW=bposW,
                 wbuf=np.zeros(m, dtype=np.int64), ZWb=np.zeros((m, cap)), zWb=np.zeros((m, 2)),
                 obuf=np.zeros(m, dtype=np.int64), grb=np.zeros(A.nnz, dtype=np.int64),
                 gcb=np.zeros(A.nnz, dtype=np.int64), gvb=np.zeros(A.nnz), J=J, rJ=rJ, arow=arow,
                 colpos=colpos, H=H, M=M, Zt=np.asfortranarray(rng.normal(size=(nb, nM))).T,
                 z=rng.normal(size=(nb, 2)), ktz=rng.normal(size=(ncol, 2)), sB=sB, wB=rng.random(nb) + 0.5,
                 cnt=np.array([nj, 0, 0, 0], dtype=np.int64))
    return A, rng.random(m) < 0.9, col_of, state


def same_bits(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    ba, bb = np.frombuffer(a.tobytes(), np.uint8), np.frombuffer(b.tobytes(), np.uint8)
    assert np.array_equal(ba, bb), np.unique(np.flatnonzero(ba != bb) // max(a.itemsize, 1))[:10]


@pytest.mark.parametrize("seed", range(2))
def test_exact_update_numpy_matches_the_loops_on_large_states(seed):
    """numpy's whole-array ``exact_update`` against the loops of _exact_apply.py run uncompiled
    (the source the compiled kernel is made from), bit for bit in every array and count after
    every call: watch calls of both kinds (rows repeated, some watched already) and a long run
    of events of the four kinds, the border growing to ~200 columns and shrinking again, and a
    column singular against the border (returns 1, changes nothing)."""
    import copy
    from lqh.solvers import _exact_apply
    from lqh.solvers import _kernels_np as NP
    rng = np.random.default_rng(100 + seed)
    m, cap = 480, 256
    ncol = m + 8
    nM = ncol + 16                                           # the column cache has room to spare
    A, free, col_of, state = exact_state(rng, m, nM, ncol, cap, 50)
    # a column that duplicates a row's own: singular against a border holding that row's
    dup_row, dup = int(np.flatnonzero(state["inS"] != (state["bposW"] >= 0))[0]), ncol + 3
    M = state["M"]
    M[:, dup] = M[:, col_of[dup_row]]
    M[dup, :] = M[col_of[dup_row], :]
    order = list(state)
    ref, new = state, copy.deepcopy(state)
    Q = (A.indptr, A.indices, A.data, free)

    def call(mode, i=-1, sg=0.0, col=-1, rj=(0.0, 0.0), rows=np.zeros(0, dtype=np.int64), lam0=1.5, dlam=0.2,
             states=(ref, new)):
        outs = [f(mode, i, sg, col, rj[0], rj[1], rows, lam0, dlam, *Q, *[st[k] for k in order])
                for f, st in zip((_exact_apply.exact_update, NP.exact_update), states)]
        assert outs[0] == outs[1]
        for k in order:
            same_bits(states[0][k], states[1][k])
        return outs[0]

    seen = set()
    call(2, rows=rng.choice(np.flatnonzero(~ref["inS"]), 30).astype(np.int64))   # with repeats
    call(1, rows=rng.choice(np.flatnonzero(ref["inS"]), 30).astype(np.int64))
    singular = 0
    for step in range(280):
        inS, bposW, cnt = ref["inS"], ref["bposW"], ref["cnt"]
        if rng.random() < 0.1:
            pick = rng.choice(m, 12).astype(np.int64)
            mode = int(rng.integers(1, 3))
            call(mode, rows=pick[inS[pick] if mode == 1 else ~inS[pick]] if rng.random() < 0.5 else pick)
            seen.add(("watch", mode))
            continue
        joined = inS != (bposW >= 0)
        grow = rng.random() < (0.9 if step < 170 else 0.2)
        pool = np.flatnonzero(~joined if (grow and cnt[0] < 200) or cnt[0] < 2 else joined)
        i = int(rng.choice(pool))
        sg = 0.0 if inS[i] else float(rng.choice([-1.0, 1.0]))
        bp = bposW[i]
        rj = tuple(rng.normal(size=2)) if sg != 0.0 and bp < 0 else (0.0, 0.0)
        if not joined[i] and ref["colpos"][col_of[dup_row]] >= 0 and step % 10 == 0:
            # the duplicate column instead: the border would be singular
            trial = (copy.deepcopy(ref), copy.deepcopy(new))
            out = call(0, i, sg, dup, rj, states=trial)
            if out == 1:
                singular += 1
                for k in order:
                    same_bits(trial[0][k], ref[k])
        lam0, dlam = (1.5, 0.2) if step % 3 else (0.7, -0.4)
        last = ref["colpos"][col_of[i]] == cnt[0] - 1
        before_sB = ref["sB"][bp] if bp >= 0 else None
        assert call(0, i, sg, int(col_of[i]), rj, lam0=lam0, dlam=dlam) == 0
        kind = ("join" if not joined[i] else "leave", "B" if bp >= 0 else "added", "enters" if sg else "leaves")
        seen.add(kind)
        if joined[i]:
            seen.add(("last column" if last else "swapped", bp >= 0))
        if bp >= 0 and sg != 0.0:
            seen.add(("r_B changes", sg != before_sB))
        seen.add(("wide", ref["cnt"][0] >= 150))
    assert seen >= {("join", "B", "leaves"), ("join", "added", "enters"), ("leave", "B", "enters"),
                    ("leave", "added", "leaves"), ("swapped", True), ("swapped", False),
                    ("r_B changes", True), ("r_B changes", False), ("watch", 1), ("watch", 2), ("wide", True)}
    assert singular > 0
    assert ref["cnt"][1] > 100 and ref["cnt"][2] > 50                  # many rows watched
    k = ref["cnt"][0]
    Jk = ref["J"][:k]
    np.testing.assert_allclose(ref["H"][:k, :k] @ M[np.ix_(Jk, Jk)], np.eye(k), atol=1e-8)


def test_exact_update_numpy_keeps_the_loops_signed_zeros():
    """A column with no coupling to the border (its entries of M are -0.0): every term of the
    loop's sums is -0.0, which the loop, starting from 0.0, sums to +0.0; so must numpy."""
    import copy
    from lqh.solvers import _exact_apply
    from lqh.solvers import _kernels_np as NP
    rng = np.random.default_rng(3)
    m, cap = 40, 32
    ncol = nM = m
    A, free, col_of, state = exact_state(rng, m, nM, ncol, cap, 6)
    d = rng.random(nM) + 1.0
    state["M"][:] = -0.0
    state["M"][np.diag_indices(nM)] = d
    k = state["cnt"][0]
    state["H"][:] = 0.0
    state["H"][np.arange(k), np.arange(k)] = 1.0 / d[state["J"][:k]]
    order = list(state)
    ref, new = state, copy.deepcopy(state)
    for _ in range(4):
        joined = ref["inS"] != (ref["bposW"] >= 0)
        i = int(np.flatnonzero(~joined)[0])
        sg = 0.0 if ref["inS"][i] else 1.0
        outs = [f(0, i, sg, int(col_of[i]), 0.0, 0.0, np.zeros(0, dtype=np.int64), 1.5, 0.2,
                  A.indptr, A.indices, A.data, free, *[st[k] for k in order])
                for f, st in ((_exact_apply.exact_update, ref), (NP.exact_update, new))]
        assert outs == [0, 0]
        for name in order:
            same_bits(ref[name], new[name])
    k = ref["cnt"][0]
    assert np.signbit(ref["H"][k - 1, :k - 1]).all()       # -u * inv with the loop's u = +0.0
