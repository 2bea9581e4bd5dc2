"""The compiled (numba) solver kernels against their numpy versions, against plain numpy/scipy computations
of the same things, and the choice between them."""
import os
import subprocess
import sys

import numpy as np
import pytest

import lqh
from lqh.core.energy import build_energy, kkt_residual
from lqh.solvers import _kernels as JIT
from lqh.solvers import _kernels_np as NP
from lqh.solvers import kernels

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sorted_set(rng, hi, size):
    return np.sort(rng.choice(hi, size=min(size, hi), replace=False)).astype(np.int64)


def same(a, b):
    if isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            same(x, y)
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape and a.dtype.kind == np.asarray(b).dtype.kind
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
    else:
        assert a == pytest.approx(b, rel=1e-13, abs=1e-13)


def same_bits(a, b):
    """Same shape, dtype and bytes (signed zeros included)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    ba, bb = np.frombuffer(a.tobytes(), np.uint8), np.frombuffer(b.tobytes(), np.uint8)
    assert np.array_equal(ba, bb), np.unique(np.flatnonzero(ba != bb) // max(a.itemsize, 1))[:10]


@pytest.mark.parametrize("seed", range(6))
def test_set_kernels_match_numpy(seed):
    rng = np.random.default_rng(seed)
    W = sorted_set(rng, 300, 120)
    core = rng.random(len(W)) < 0.8
    for S in (sorted_set(rng, 300, 40), W[rng.random(len(W)) < 0.5], np.zeros(0, dtype=np.int64)):
        same(JIT.locate(W, core, S), NP.locate(W, core, S))
        same(JIT.positions_sorted(W, S), NP.positions_sorted(W, S))
        B = sorted_set(rng, 300, 50)
        same(JIT.split_sets(B, S), NP.split_sets(B, S))
        cols = rng.permutation(len(B)).astype(np.int64)
        same(JIT.columns_of(B, cols, S), NP.columns_of(B, cols, S))
        keep = rng.random(len(S)) < 0.7
        flip = rng.random(len(S)) < 0.2
        s = rng.choice([-1.0, 1.0], len(S))
        Wn = np.setdiff1d(sorted_set(rng, 300, 15), S).astype(np.int64)
        sn = rng.choice([-1.0, 1.0], len(Wn))
        same(JIT.merge_signed(S, s, keep, flip, Wn, sn), NP.merge_signed(S, s, keep, flip, Wn, sn))


def window_problem(seed, m=80):
    """A symmetric sparse window matrix (CSR arrays) and an iterate on it."""
    import scipy.sparse as sp
    rng = np.random.default_rng(seed)
    A = sp.random(m, m, density=0.06, random_state=seed, format="csr")
    A = (A + A.T + sp.identity(m) * 4.0).tocsr()
    A.sort_indices()
    Sl = sorted_set(rng, m, 30)
    return (A.indptr, A.indices, A.data), rng, Sl


@pytest.mark.parametrize("seed", range(4))
def test_submatrix_and_dilate_match_numpy_on_a_mesh(seed):
    V, F = lqh.icosphere(3)
    Q = build_energy(V, F).Q
    rng = np.random.default_rng(seed)
    S = sorted_set(rng, len(V), 60 + 40 * seed)
    pm = np.full(len(V), -1, dtype=np.int32)
    for a, b in zip(JIT.submatrix(Q.indptr, Q.indices, Q.data, S, pm), NP.submatrix(Q.indptr, Q.indices, Q.data, S, pm)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    for rings in (1, 3):
        np.testing.assert_array_equal(JIT.dilate(Q.indptr, Q.indices, S, rings, pm),
                                      NP.dilate(Q.indptr, Q.indices, S, rings, pm))
    assert np.all(pm == -1)                     # the scratch map is left clean
    # against scipy's own indexing
    ptr, idx, val, core = JIT.submatrix(Q.indptr, Q.indices, Q.data, S, pm)
    import scipy.sparse as sp
    A = sp.csr_matrix((val, idx, ptr), shape=(len(S), len(S)))
    assert (A != Q[S][:, S]).nnz == 0
    np.testing.assert_array_equal(core, np.asarray((Q[S] != 0).sum(axis=1)).ravel() == np.diff(ptr))


@pytest.mark.parametrize("nh", [1, 3])
def test_guess_region_matches_numpy(nh):
    V, F = lqh.icosphere(4)
    L = build_energy(V, F).L
    rng = np.random.default_rng(nh)
    H = rng.choice(len(V), nh, replace=False).astype(np.int64)
    r = rng.uniform(0.2, 0.6, nh)
    sign = rng.choice([-1.0, 1.0], nh)
    free = rng.random(len(V)) < 0.97
    free[H] = False
    pm = np.full(len(V), -1, dtype=np.int32)
    a = JIT.guess_region(L.indptr, L.indices, V, H, r, sign, free, pm)
    b = NP.guess_region(L.indptr, L.indices, V, H, r, sign, free, pm)
    assert len(a[0]) > 50
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert np.all(pm == -1)


@pytest.mark.parametrize("seed", range(4))
def test_bordered_and_window_kernels_match_numpy(seed):
    Q, rng, Sl = window_problem(seed)
    m = len(Q[0]) - 1
    u = rng.standard_normal(m)
    same(JIT.matvec(*Q, u), NP.matvec(*Q, u))
    x = rng.standard_normal(len(Sl))
    s = np.where(rng.random(len(Sl)) < 0.8, np.sign(x), -np.sign(x))
    uC = np.where(rng.random(m) < 0.05, 1.0, 0.0)
    lw = rng.random(m) + 0.5
    w = rng.random(m) + 0.5
    free = rng.random(m) < 0.9
    same(JIT.evaluate(*Q, uC, Sl, x, s, lw, w, free, 1e-9), NP.evaluate(*Q, uC, Sl, x, s, lw, w, free, 1e-9))
    x1 = x + 0.3 * rng.standard_normal(len(Sl))
    Wv = np.arange(m, dtype=np.int64) * 3
    args = (Sl, Wv[Sl], s, x, x1, Wv, w, free, 0.05, 0.055, 1e-9)
    same(JIT.path_events(*Q, uC.copy(), uC.copy(), *args), NP.path_events(*Q, uC.copy(), uC.copy(), *args))
    # the bordered-solve bookkeeping
    pos = np.where(rng.random(len(Sl)) < 0.7, rng.permutation(len(Sl)), -1).astype(np.int64)
    rhs = rng.standard_normal(len(Sl))
    k = int((pos < 0).sum()) + 3
    rB, top = JIT.bordered_rhs(len(Sl), k, pos, rhs)
    same((rB, top), NP.bordered_rhs(len(Sl), k, pos, rhs))
    rows = rng.integers(0, len(Sl), 40)
    cj = np.sort(rng.integers(0, k, 40))
    vals = rng.standard_normal(40)
    z = rng.standard_normal(len(Sl))
    t1, t2 = top.copy(), top.copy()
    JIT.sub_scatter(t1, cj, rows, vals, z)
    NP.sub_scatter(t2, cj, rows, vals, z)
    same(t1, t2)
    r1, r2 = rB.copy(), rB.copy()
    JIT.sub_scatter(r1, rows, cj, vals, t1)
    NP.sub_scatter(r2, rows, cj, vals, t1)
    same(r1, r2)
    same(JIT.bordered_x(pos, r1, t1), NP.bordered_x(pos, r1, t1))
    Kc = np.sort(rng.integers(0, 12, 50))
    J = rng.permutation(12)[:5].astype(np.int64)
    Kr = rng.integers(0, 30, 50)
    Kv = rng.standard_normal(50)
    same(JIT.select_columns(Kr, Kc, Kv, J, 12), NP.select_columns(Kr, Kc, Kv, J, 12))
    for ncols in (1, 4):
        Z = rng.standard_normal((30, ncols))
        np.testing.assert_array_equal(JIT.kt_times(Kr, Kc, Kv, Z, 14), NP.kt_times(Kr, Kc, Kv, Z, 14))
    V = rng.standard_normal((m, 3))
    N = rng.standard_normal((m, 3))
    N /= np.linalg.norm(N, axis=1)[:, None]
    c = rng.random(m)
    same(JIT.group_hessian(*Q, V, c, N), NP.group_hessian(*Q, V, c, N))


def solve_sequence():
    V, F = lqh.icosphere(4)
    E = build_energy(V, F)
    field = lqh.LocalizedField(V, F, E=E)
    out = []
    for p, lam in ((1.0, 3e3), (1.05, 3e3), (1.05, 3.3e3), (1.0, 600.0)):   # cold, warm dp, warm dlam, cold
        r = field.solve([0, 9], [p, -0.4 * p], lam, fixed=[300])
        out.append((r, lam))
    return E, out


def test_both_implementations_solve_the_same_fields_and_certify():
    results = {}
    try:
        for name in ("numpy", "numba"):
            kernels.use(name)
            results[name] = solve_sequence()
    finally:
        kernels.use("numpy")
    (E, a), (_, b) = results["numpy"], results["numba"]
    for (ra, lam), (rb, _) in zip(a, b):
        assert ra.status == rb.status == "solved"
        assert np.array_equal(np.sort(ra.support), np.sort(rb.support))
        # the same arithmetic in the same order: the same bits (the CLI, on numpy, and the library agree)
        np.testing.assert_array_equal(ra.u, rb.u)
        for r in (ra, rb):                      # the whole-mesh certificate, recomputed here
            free = np.setdiff1d(np.arange(E.n), [0, 9, 300])
            assert kkt_residual(E.Q, E.w, lam, r.u, free) <= 1e-6


def run(code, env=None):
    e = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    e.pop("LQH_JIT", None)
    e.update(env or {})
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, cwd=ROOT,
                          timeout=300)


def test_importing_lqh_and_one_shot_commands_do_not_load_numba(tmp_path):
    out = tmp_path / "out.obj"
    code = ("import sys, lqh; print('numba' in sys.modules);"
            "from lqh.cli.main import main;"
            f"rc = main(['deform', 'assets/blob.obj', '--handle', '0', '--offset', '0.05', '0', '0', '-o', r'{out}']);"
            "print(rc, 'numba' in sys.modules)")
    p = run(code)
    assert p.returncode == 0, p.stderr
    toks = p.stdout.split()                     # the command prints its summary in between
    assert toks[0] == "False" and toks[-2:] == ["0", "False"]
    assert out.exists()
    # the library's default (numpy: no second of loading on a first solve), and LQH_JIT=1 overriding it
    code = ("import sys, lqh; V, F = lqh.icosphere(2); lqh.LocalizedField(V, F).solve([0], [1.0], 300.0);"
            "print('numba' in sys.modules)")
    assert run(code).stdout.split() == ["False"]
    assert run(code, {"LQH_JIT": "1"}).stdout.split() == ["True"]


@pytest.mark.skipif("LQH_JIT" in os.environ, reason="LQH_JIT overrides the choice")
def test_the_cli_choice_does_not_outlive_the_command(tmp_path, monkeypatch):
    from lqh.cli.main import main
    monkeypatch.chdir(ROOT)
    seen = []
    real = kernels.use

    def spy(name):
        seen.append(name)
        real(name)
    monkeypatch.setattr(kernels, "use", spy)
    kernels.use("numba")                         # a long-lived process that chose the compiled kernels
    try:
        assert main(["deform", "assets/blob.obj", "--handle", "0", "--offset", "0.05", "0", "0",
                     "-o", str(tmp_path / "o.obj")]) == 0
        assert seen == ["numba", "numpy", "numba"] and kernels.chosen() == "numba"
    finally:
        kernels.use("numpy")


def test_compile_in_background_serves_numpy_until_the_compiled_kernels_are_ready():
    """The app's solver process: numpy at once (no wait for numba), the compiled kernels once a child has
    filled the cache and a thread has loaded them; a solve meanwhile is certified either way."""
    code = ("import sys, threading, lqh; from lqh.solvers import kernels;"
            "ready = threading.Event(); t = kernels.compile_in_background(lambda impl: ready.set());"
            "print(kernels.chosen(), 'numba' in sys.modules);"
            "V, F = lqh.icosphere(3); r = lqh.LocalizedField(V, F).solve([0], [1.0], 300.0); print(r.status);"
            "t.join(600); print(ready.is_set(), kernels.chosen());"
            "r = lqh.LocalizedField(V, F).solve([0], [1.0], 300.0); print(r.status)")
    p = run(code)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["numpy", "False", "solved", "True", "numba", "solved"], p.stdout
    p = run(code, {"LQH_JIT": "0"})            # the user's choice stands: no compile, no switch
    assert p.stdout.split() == ["numpy", "False", "solved", "True", "numpy", "solved"], p.stdout


@pytest.mark.parametrize("seed", range(6))
def test_exact_path_kernels_match_numpy(seed):
    """The exact path's event search, bit for bit (and the scratch XW left zero)."""
    rng = np.random.default_rng(seed)
    m = 60
    inS = rng.random(m) < 0.6
    sW = np.where(inS, rng.choice([-1.0, 1.0], m), 0.0)
    bposW = np.where(rng.random(m) < 0.8, rng.integers(0, 50, m), -1).astype(np.int64)
    Srows = np.flatnonzero(inS)
    wrows = np.sort(rng.choice(Srows[bposW[Srows] >= 0], 12, replace=False)).astype(np.int64)
    added = Srows[bposW[Srows] < 0]
    k = len(added) + 3
    arow = np.concatenate([added, -np.ones(3, dtype=np.int64)]).astype(np.int64)
    rng.shuffle(arow)
    orows = np.sort(rng.choice(np.flatnonzero(~inS), 10, replace=False)).astype(np.int64)
    orows = np.concatenate([orows, wrows[:2]])          # rows that left stay watched
    gr = np.repeat(np.arange(len(orows)), 5).astype(np.int64)
    gc = rng.integers(0, m, len(gr)).astype(np.int64)
    gv = rng.normal(size=len(gr))
    XB = rng.normal(size=(len(wrows), 2))
    Y = rng.normal(size=(k, 2))
    qc = rng.normal(size=(m, 2))
    wW = rng.random(m) + 0.5
    for t, lam0, dlam in ((0.0, 3.0, 0.0), (0.3, 2.0, 0.5), (0.1, 4.0, -0.3)):
        XW = [np.zeros((m, 2)), np.zeros((m, 2))]
        out = [f(t, XB, Y, arow, wrows, inS, sW, gr, gc, gv, orows, qc, wW, lam0, dlam, bposW, xw, 6)
               for f, xw in zip((JIT.path_next, NP.path_next), XW)]
        assert len(out[0]) == len(out[1])
        for a, b in zip(out[0], out[1]):
            same_bits(a, b)
        assert not XW[0].any() and not XW[1].any()


@pytest.mark.parametrize("seed", range(4))
def test_exact_update_compiled_matches_uncompiled(seed):
    """The exact path's state update gives the same bits compiled (the loops of _exact_apply.py),
    in numpy (the whole-array version of _kernels_np) and as the loops run uncompiled, through
    watch calls and the four kinds of event."""
    import copy
    import scipy.sparse as sp
    from lqh.solvers import _exact_apply
    rng = np.random.default_rng(seed)
    m, nb, ncol = 30, 20, 12
    A = sp.random(m, m, density=0.15, random_state=seed, format="csr")
    A = (A + A.T + sp.identity(m)).tocsr()
    A.sort_indices()
    inS = rng.random(m) < 0.6
    sW = np.where(inS, rng.choice([-1.0, 1.0], m), 0.0)
    bposW = np.full(m, -1, dtype=np.int64)
    inB = np.flatnonzero(rng.random(m) < 0.7)[:nb]
    bposW[inB] = np.arange(len(inB))
    G = rng.normal(size=(ncol, ncol))
    M = G @ G.T + ncol * np.eye(ncol)
    cap = 8
    J = np.zeros(cap, dtype=np.int64)
    J[:2] = [0, 1]
    colpos = np.full(ncol, -1, dtype=np.int64)
    colpos[[0, 1]] = [0, 1]
    H = np.zeros((cap, cap))
    H[:2, :2] = np.linalg.inv(M[:2, :2])
    state = dict(inS=inS, sW=sW, wt=np.zeros(m, dtype=bool), ot=np.zeros(m, dtype=bool), bposW=bposW,
                 wbuf=np.zeros(m, dtype=np.int64), ZWb=np.zeros((m, cap)), zWb=np.zeros((m, 2)),
                 obuf=np.zeros(m, dtype=np.int64), grb=np.zeros(A.nnz, dtype=np.int64),
                 gcb=np.zeros(A.nnz, dtype=np.int64), gvb=np.zeros(A.nnz), J=J, rJ=np.zeros((cap, 2)),
                 arow=np.full(cap, -1, dtype=np.int64), colpos=colpos, H=H, M=M,
                 Z=np.asfortranarray(rng.normal(size=(nb, ncol))).T, z=rng.normal(size=(nb, 2)),
                 ktz=rng.normal(size=(ncol, 2)), sB=rng.choice([-1.0, 0.0, 1.0], nb), wB=rng.random(nb) + 0.5,
                 cnt=np.array([2, 0, 0, 0], dtype=np.int64))
    order = list(state)
    impls = (JIT.exact_update, NP.exact_update, _exact_apply.exact_update)
    assert NP.exact_update is not _exact_apply.exact_update
    runs = [copy.deepcopy(state) for _ in impls]
    off = np.flatnonzero(~inS)
    sup_b = np.flatnonzero(inS & (bposW >= 0))
    off_a = off[bposW[off] < 0]
    e = np.zeros(0, dtype=np.int64)
    calls = [(2, -1, 0.0, -1, 0.0, 0.0, off[:4].astype(np.int64)),
             (1, -1, 0.0, -1, 0.0, 0.0, sup_b[:3].astype(np.int64)),
             (0, int(sup_b[-1]), 0.0, 2, 0.0, 0.0, e)]              # a row of B leaves: column 2 joins
    if len(off_a):
        calls.append((0, int(off_a[0]), 1.0, 3, 0.3, -0.1, e))      # a new vertex enters: column 3
        calls.append((0, int(off_a[0]), 0.0, 3, 0.0, 0.0, e))       # and leaves again: column 3 goes
    calls.append((0, int(sup_b[-1]), -1.0, 2, 0.0, 0.0, e))         # the row of B comes back
    for call in calls:
        outs = [f(*call, 1.5, 0.2, A.indptr, A.indices, A.data, np.ones(m, dtype=bool),
                  *[st[k] for k in order]) for f, st in zip(impls, runs)]
        assert outs[0] == outs[1] == outs[2] == 0
        for k in order:
            same_bits(runs[0][k], runs[2][k])
            same_bits(runs[1][k], runs[2][k])
    assert runs[0]["cnt"][1] > 0 and runs[0]["cnt"][2] > 0            # rows were watched
    # and the Schur inverse is still the inverse of M on the border
    k = runs[0]["cnt"][0]
    Jk = runs[0]["J"][:k]
    np.testing.assert_allclose(runs[0]["H"][:k, :k] @ M[np.ix_(Jk, Jk)], np.eye(k), atol=1e-9)


def test_warm_up_compiles_what_an_exact_drag_uses():
    """The app runs warm_up at start-up so that the first drag does not wait for numba: an
    exact-path drag afterwards must not compile another specialisation (array layouts)."""
    from lqh.solvers.local import lam_for_radius
    JIT.warm_up()
    before = (len(JIT.exact_update.signatures), len(JIT.path_next.signatures))
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F)
    backend = field.backend("local")
    backend.exact_batch = 10 ** 9
    lam = lam_for_radius(field.E, 0, 1.0, 0.6)
    events = 0
    with kernels.using("numba"):
        for p in (1.0, 1.05, 1.1, 1.15):
            assert field.solve([0], [p], lam).status == "solved"
            events += backend.exact_events
    assert backend.exact_done and events > 0
    assert (len(JIT.exact_update.signatures), len(JIT.path_next.signatures)) == before == (1, 1)
