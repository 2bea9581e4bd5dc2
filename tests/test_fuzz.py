"""Property-based fuzzing (issue 7, item 2): random valid meshes, random handles, random lam.

Meshes: Delaunay triangulations of random points in the unit square with the
slivers dropped (so some have holes, several components, bow-tie vertices and
unreferenced vertices), and icospheres with random radial bumps. Every
certificate is checked with an independent whole-mesh computation written
here (the free set from the faces, the KKT residual from the definition),
not with the solver's own numbers.

Issue 20 adds: coordinate scales 1e-200..1e200, odd leading characters in OBJ lines, a write that
fails at any point of a two-output command, and any JSON value in any session field.

Profiles (tests/conftest.py): "ci" by default (25 examples per test, a few
seconds each), "long" with HYPOTHESIS_PROFILE=long or LQH_SLOW=1 (400).
"""
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import assume, given, note, strategies as st
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay

import lqh
from lqh.deform.deformer import Deformer, rotation_matrix
from lqh.errors import LqhError
from reference import clarabel_group_reference, group_kkt

# ---------------------------------------------------------------------------
# strategies
# ---------------------------------------------------------------------------


def planar_triangulation(seed, n_points, sliver):
    rng = np.random.default_rng(seed)
    P = rng.random((n_points, 2))
    F = Delaunay(P).simplices.astype(np.int64)
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    twice = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    longest2 = np.max([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)], axis=0)
    F = F[twice > sliver * longest2]                 # drop slivers: holes, islands, bow ties
    return np.column_stack([P, np.zeros(len(P))]), F


def bumpy_icosphere(seed, k, amplitude):
    rng = np.random.default_rng(seed)
    V, F = lqh.icosphere(k)
    return V * (1.0 + amplitude * rng.uniform(-1, 1, len(V)))[:, None], F


@st.composite
def meshes(draw):
    seed = draw(st.integers(0, 2 ** 32 - 1))
    if draw(st.booleans()):
        V, F = planar_triangulation(seed, draw(st.integers(8, 70)), draw(st.sampled_from([0.0, 0.05, 0.2, 0.4])))
        kind = "planar"
    else:
        V, F = bumpy_icosphere(seed, draw(st.integers(1, 2)), draw(st.sampled_from([0.0, 0.05, 0.3])))
        kind = "sphere"
    assume(len(F) >= 1)
    try:
        lqh.validate_mesh(V, F)
    except lqh.MeshError:
        assume(False)                                # a valid-mesh fuzz: the invalid ones have their catalogue
    note(f"{kind} mesh seed={seed}: {len(V)} vertices, {len(F)} faces")
    return V, F


@st.composite
def problems(draw, max_handles=4):
    V, F = draw(meshes())
    used = np.unique(F)
    h = draw(st.integers(1, min(max_handles, len(used))))
    idx = draw(st.lists(st.integers(0, len(used) - 1), min_size=h, max_size=h, unique=True))
    H = used[idx]
    vals = np.array(draw(st.lists(st.floats(0.05, 2.0) | st.floats(-2.0, -0.05), min_size=h, max_size=h)))
    energy = draw(st.sampled_from(["biharmonic", "harmonic"]))
    disc = draw(st.sampled_from(["consistent", "paper"]))
    lo, hi = (1.0, 1e6) if disc == "consistent" else (1e-3, 1e3)
    lam = float(np.exp(draw(st.floats(np.log(lo), np.log(hi)))))
    note(f"handles={H.tolist()} values={vals.tolist()} energy={energy} disc={disc} lam={lam:.6g}")
    return V, F, H, vals, energy, disc, lam


# ---------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------


def free_set(V, F, C):
    """Unknowns from the faces alone: referenced vertices in a component with a constraint, minus C."""
    n = len(V)
    e = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, comp = connected_components(A, directed=False)
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    mask = used & np.isin(comp, comp[C])
    mask[C] = False
    return np.flatnonzero(mask)


def kkt(Q, w, lam, u, free):
    """Relative KKT residual from the definition (method.md), max over the free vertices."""
    g = 2.0 * (Q @ u)
    worst = 0.0
    for i in free:
        lw = lam * w[i]
        r = abs(g[i] + lw * np.sign(u[i])) / lw if u[i] != 0 else max(abs(g[i]) - lw, 0.0) / lw
        worst = max(worst, r)
    return worst


def kkt_rounding_floor(Q, w, lam, u, free):
    """What rounding alone can put into the relative KKT residual of ``u``: computing g = 2 Q u in
    double precision errs by up to 2 eps (|Q| |u|)_i at vertex i, measured against lam w_i. Where
    this reaches tol, not even the exact optimum rounded to doubles is sure to certify."""
    floor = 2.0 * np.finfo(float).eps * (abs(Q) @ np.abs(u)) / (lam * w)
    return float(floor[free].max(initial=0.0))


def within_rounding_floor(Q, w, lam, u, free, tol):
    """The certificate against the rounding floor (docs/reliability.md), from its definition: at
    every free vertex the violation is within tol lam w_i + gamma_{k_i+2} (|2Q| |u|)_i, where k_i
    is the entries of row i and gamma_k = k u / (1 - k u), u = eps / 2."""
    g = 2.0 * (Q @ u)
    a = 2.0 * (abs(Q) @ np.abs(u))
    k = np.diff(Q.indptr) + 2
    unit = np.finfo(float).eps / 2
    for i in free:
        lw = lam * w[i]
        v = abs(g[i] + lw * np.sign(u[i])) if u[i] != 0 else max(abs(g[i]) - lw, 0.0)
        if not v <= tol * lw + k[i] * unit / (1 - k[i] * unit) * a[i]:
            return False
    return True


def solve_or_lqh_error(field, *args, **kw):
    """The solve, or None when it raised one of lqh's own errors (anything else fails the test)."""
    try:
        return field.solve(*args, **kw)
    except LqhError as exc:                          # allowed, but a valid input should not need it
        note(f"LqhError: {exc}")
        return None


def check_certified(res, E, V, F, H, vals, lam):
    """Handles exact, zeros off the free set, and an independent certificate when solved."""
    assert np.array_equal(res.u[H], vals)                             # handles exact, bit for bit
    free = free_set(V, F, H)
    off = np.setdiff1d(np.arange(len(V)), np.concatenate([free, H]))
    assert np.all(res.u[off] == 0)                                    # other components, unreferenced: 0
    assert np.array_equal(res.support, np.flatnonzero(res.u))
    if res.ok:
        r = kkt(E.Q, E.w, lam, res.u, free)
        if res.certified_by_floor:                # the classic residual above tol, within its rounding floor
            assert r > res.tol and within_rounding_floor(E.Q, E.w, lam, res.u, free, res.tol), \
                f"status {res.status} by the floor, but not within it (KKT residual {r:.3e})"
        else:
            assert r <= res.tol, f"status {res.status} but the independent KKT residual is {r:.3e}"
        assert np.all(np.isfinite(res.u))


# ---------------------------------------------------------------------------
# scalar fields
# ---------------------------------------------------------------------------


@given(problems())
def test_field_certificate_and_handles(case):
    V, F, H, vals, energy, disc, lam = case
    field = lqh.LocalizedField(V, F, energy=energy, discretization=disc)
    res = solve_or_lqh_error(field, H, vals, lam)
    if res is None:
        return
    assert res.status in ("solved", "solved_fallback", "inaccurate", "failed")
    check_certified(res, field.E, V, F, H, vals, lam)


@given(problems(max_handles=1), st.sampled_from([2.0, 4.0, 16.0]))
def test_l1_norm_is_monotone_in_lam(case, factor):
    """Provable for any PSD Q: the weighted l1 norm of the minimiser does not grow with lam,
    and its quadratic part does not shrink (compare the two optimality inequalities)."""
    V, F, H, vals, energy, disc, lam = case
    field = lqh.LocalizedField(V, F, energy=energy, discretization=disc)
    a = solve_or_lqh_error(field, H, vals, lam, tol=1e-9)
    b = solve_or_lqh_error(field, H, vals, lam * factor, tol=1e-9)
    assume(a is not None and b is not None and a.ok and b.ok)
    E = field.E
    l1a, l1b = np.dot(E.w, np.abs(a.u)), np.dot(E.w, np.abs(b.u))
    qa, qb = a.u @ (E.Q @ a.u), b.u @ (E.Q @ b.u)
    assert l1b <= l1a * (1 + 1e-7) + 1e-14
    assert qb >= qa * (1 - 1e-7) - 1e-14


def is_m_matrix(L):
    off = sp.coo_matrix(L)
    return bool(np.all(off.data[off.row != off.col] <= 0))


@given(problems(max_handles=1), st.sampled_from([1.5, 4.0, 16.0]))
def test_support_is_nested_in_lam_for_an_m_matrix(case, factor):
    """With Q = L an M-matrix (every cotangent weight >= 0) and one handle, u(lam) is the least
    element of {u >= 0 : 2 Q u + lam w >= 0} (Cottle-Veinott), a set that grows with lam: so
    |u| shrinks vertex by vertex and the supports are nested. (Not true for the biharmonic Q,
    see test_biharmonic_support_size_is_not_monotone_in_lam.)"""
    V, F, H, vals, energy, disc, lam = case
    field = lqh.LocalizedField(V, F, energy="harmonic", discretization=disc)
    assume(is_m_matrix(field.E.L))
    a = solve_or_lqh_error(field, H, vals, lam, tol=1e-9)
    b = solve_or_lqh_error(field, H, vals, lam * factor, tol=1e-9)
    assume(a is not None and b is not None and a.ok and b.ok)
    assert np.all(np.isin(b.support, a.support))
    assert np.all(np.abs(b.u) <= np.abs(a.u) * (1 + 1e-6) + 1e-12 * abs(vals[0]))


def test_biharmonic_support_size_is_not_monotone_in_lam():
    """Found by the fuzzer: on this 22-vertex planar mesh the biharmonic support GROWS from 18
    to 19 vertices when lam doubles. Clarabel confirms both optima, so it is the problem, not a
    solver bug: "larger lam, smaller region" is a tendency for the biharmonic energy, not a law."""
    from reference import assert_matches_reference
    V, F = planar_triangulation(1, 22, 0.2)          # 22 vertices, 23 faces
    field = lqh.LocalizedField(V, F)
    sizes = []
    for lam in (1.2840254166877414, 2.568050833375483):
        res = field.solve([2], [0.0625], lam, tol=1e-9)
        assert res.status == "solved"
        assert_matches_reference(field.problem([2], [0.0625], lam, tol=1e-9), res.u, tol=1e-9)
        sizes.append(len(res.support))
    assert sizes == [18, 19]


@given(problems())
def test_local_and_osqp_agree(case):
    V, F, H, vals, energy, disc, lam = case
    field = lqh.LocalizedField(V, F, energy=energy, discretization=disc)
    a = solve_or_lqh_error(field, H, vals, lam, solver="local", tol=1e-9)
    b = solve_or_lqh_error(field, H, vals, lam, solver="osqp", tol=1e-9)
    if a is not None:
        check_certified(a, field.E, V, F, H, vals, lam)
    if b is not None:
        check_certified(b, field.E, V, F, H, vals, lam)
    assume(a is not None and b is not None and a.status == "solved" and b.status == "solved")
    assert abs(a.objective - b.objective) <= 1e-7 * max(abs(a.objective), 1e-300)
    # the minimiser is unique; two certificates at 1e-9 may differ only where the value is ~0
    differ = np.setxor1d(a.support, b.support)
    scale = np.abs(a.u).max()
    assert np.all(np.abs(a.u[differ]) <= 1e-6 * scale) and np.all(np.abs(b.u[differ]) <= 1e-6 * scale)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-6 * scale)


@given(problems(), st.lists(st.tuples(st.floats(0.9, 1.1), st.floats(0.93, 1.07)), min_size=2, max_size=5),
       st.booleans())
def test_warm_sequences_on_either_path_are_certified(case, moves, exact):
    """Warm solves after small moves of the values and of lam, with the batched path or with the
    exact path (solvers/homotopy.py) from the first step; every result the certified optimum,
    and after an exact path the certification finds nothing to change."""
    V, F, H, vals, energy, disc, lam = case
    field = lqh.LocalizedField(V, F, energy=energy, discretization=disc)
    backend = field.backend("local")
    if exact:
        backend.exact_batch = 10 ** 9
    res = solve_or_lqh_error(field, H, vals, lam, solver="local")
    assume(res is not None and res.status == "solved")
    for fp, fl in moves:
        vals, lam = vals * fp, lam * fl
        res = solve_or_lqh_error(field, H, vals, lam, solver="local")
        assert res is not None
        check_certified(res, field.E, V, F, H, vals, lam)
        if not res.ok:
            # allowed only where double precision cannot promise tol (a random Delaunay mesh with
            # near-degenerate triangles, lam tiny: seed 3855, 52 vertices, floor 6.4e-6 at tol 1e-6,
            # where Clarabel gets 4.3e-6 and OSQP 2.5e3); then it must say so
            floor = kkt_rounding_floor(field.E.Q, field.E.w, lam, res.u, free_set(V, F, H))
            assert floor >= res.tol, f"{res.message} (rounding floor {floor:.1e})"
            assert res.status == "inaccurate" and res.kkt_residual > res.tol
            note(f"uncertified at the rounding floor {floor:.1e}: {res.message}")
            return
        if backend.exact_done:
            assert backend.exact_final_iterations == 1 and backend.trace[-1][1:] == (0, 0, False)


# ---------------------------------------------------------------------------
# deformation
# ---------------------------------------------------------------------------


@st.composite
def deformations(draw):
    V, F = draw(meshes())
    used = np.unique(F)
    k = draw(st.integers(1, min(2, len(used))))
    idx = draw(st.lists(st.integers(0, len(used) - 1), min_size=k, max_size=k, unique=True))
    groups = [[int(used[i])] for i in idx]
    planar = not np.any(V[:, 2])
    dim = 2 if planar else 3
    offs = np.array(draw(st.lists(st.lists(st.floats(-0.3, 0.3), min_size=dim, max_size=dim),
                                  min_size=k, max_size=k)))
    mode = draw(st.sampled_from(["grouped", "paper", "field"] if k == 1 else ["grouped", "paper"]))
    energy = draw(st.sampled_from(["biharmonic", "harmonic"]))
    lam = float(np.exp(draw(st.floats(np.log(10.0), np.log(1e5)))))
    note(f"groups={groups} offsets={offs.tolist()} mode={mode} energy={energy} lam={lam:.6g}")
    return V, F, groups, offs, mode, energy, lam


@given(deformations())
def test_deformer_modes_handles_exact_and_certified(case):
    V, F, groups, offs, mode, energy, lam = case
    try:
        d = Deformer(V, F, energy=energy, mode=mode).set_handles(groups)
        res = d.deform(offsets=offs, lam=lam)
    except LqhError as exc:
        note(f"LqhError: {exc}")
        return
    H = d.handle_vertices()
    np.testing.assert_allclose(res.V[H, :d.dim], d.X[H] + offs, rtol=0, atol=1e-12)
    out = np.setdiff1d(np.arange(len(V)), res.support)
    assert np.array_equal(res.V[out], V[out])                        # outside the support: bit for bit
    free = free_set(V, F, H)
    off = np.setdiff1d(np.arange(len(V)), np.concatenate([free, H]))
    assert np.all(res.U[off] == 0)
    if not res.ok:
        return
    U = res.U[:, :d.dim] / d.scale
    if mode == "paper":                                               # three independent scalar problems
        for c in range(d.dim):
            assert kkt(d.E.Q, d.E.w, lam, U[:, c], free) <= d.tol
    elif mode == "grouped":
        assert group_kkt(d.E, lam, U, free) <= d.tol


@given(meshes().filter(lambda m: np.any(m[0][:, 2]) and len(m[0]) <= 200), st.integers(0, 2 ** 31 - 1),
       st.sampled_from(["biharmonic", "harmonic"]))
def test_grouped_rotation_matches_clarabel_soc(mesh, seed, energy):
    V, F = mesh
    rng = np.random.default_rng(seed)
    used = np.unique(F)
    h = int(rng.choice(used))
    g = np.unique(F[np.any(F == h, axis=1)])                         # a one-ring group, rotated and moved
    d = Deformer(V, F, energy=energy).set_handles([g])
    R = rotation_matrix(rng.normal(size=3), rng.uniform(0.2, 1.0))
    lam = float(np.exp(rng.uniform(np.log(1e2), np.log(1e4)))) if energy == "biharmonic" else \
        float(np.exp(rng.uniform(np.log(3.0), np.log(300.0))))
    note(f"group={g.tolist()} lam={lam:.6g}")
    res = d.deform(offsets=[rng.uniform(-0.2, 0.2, 3)], rotations=[R], lam=lam)
    assume(res.ok)
    free = free_set(V, F, g)
    U = res.U / d.scale
    assert group_kkt(d.E, lam, U, free) <= d.tol
    _, obj_ref = clarabel_group_reference(d.E, g, U[g], lam, free)
    obj = float(np.einsum("ij,ij->", U, d.E.Q @ U) + lam * np.dot(d.E.w, np.linalg.norm(U, axis=1)))
    assert obj <= obj_ref * (1 + 1e-6)                                # an interior point is never lower
    assert abs(obj - obj_ref) <= 1e-6 * abs(obj_ref)


def test_borderline_local_certificate_is_confirmed_on_the_whole_mesh():
    """Found by the fuzzer (long profile): the local backend measured 9.1e-10 on the support's
    neighbourhood, the whole-mesh residual is 1.21e-9 (tol 1e-9), and the field was reported
    "solved". A borderline certificate is now re-measured on the whole mesh, which decides.
    (The windowed local solver now measures the whole-mesh value exactly, so its own
    certificate must agree with the independent one.)"""
    from lqh.solvers.local import LocalBackend
    V, F = planar_triangulation(26431383, 66, 0.0)
    field = lqh.LocalizedField(V, F)
    prob = field.problem([1], [0.05], 1.0512710963760241, tol=1e-9)
    own = LocalBackend().solve(prob)
    whole = kkt(prob.Q, prob.w, prob.lam, own.u, free_set(V, F, [1]))
    assert (own.status == "solved") == (whole <= 1e-9)              # its own certificate decides alike
    res = field.solve([1], [0.05], 1.0512710963760241, tol=1e-9)
    check_certified(res, field.E, V, F, np.array([1]), np.array([0.05]), 1.0512710963760241)
    assert res.kkt_residual == kkt(prob.Q, prob.w, prob.lam, res.u, free_set(V, F, [1])) or not res.ok


# ---------------------------------------------------------------------------
# issue 20: scales, odd characters, write failures and typed garbage, fuzzed
# ---------------------------------------------------------------------------

_SCALES = st.sampled_from([1e-200, 1e-150, 1e-120, 1e-99, 1e-60, 1e-20, 1e20, 1e60, 1e99, 1e120, 1e150, 1e200])


@given(problems(max_handles=3), _SCALES)
def test_any_coordinate_scale_gives_the_same_field_or_a_one_line_refusal(case, scale):
    """The consistent and paper energies are scale invariant: scaling the mesh by 1e-200..1e200
    gives the unit-scale field (certified against the unit-scale energy, computed independently
    of the scaled run), or one MeshError line when the diagonal leaves 1e-100..1e100."""
    V, F, H, vals, energy, disc, lam = case
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    ref_field = lqh.LocalizedField(V, F, energy=energy, discretization=disc)
    ref = solve_or_lqh_error(ref_field, H, vals, lam)
    assume(ref is not None and ref.ok)
    try:
        field = lqh.LocalizedField(V * scale, F, energy=energy, discretization=disc)
    except lqh.MeshError as exc:
        assert "\n" not in str(exc) and "bounding-box diagonal" in str(exc)
        assert not 1e-100 <= diag * scale <= 1e100
        return
    assert 1e-100 <= diag * scale <= 1e100
    res = field.solve(H, vals, lam)
    assert res.status in ("solved", "solved_fallback"), res.message
    assert np.abs(res.u - ref.u).max() <= 1e-7 * np.abs(vals).max()
    free = free_set(V, F, H)
    assert kkt(ref_field.E.Q, ref_field.E.w, lam, res.u, free) <= 10 * res.tol


_ODD = st.sampled_from(["\ufeff", "\u00a0", "\u200b", "\u2003", "\u3000", "V", "F", "1"])


@given(st.integers(0, 2 ** 32 - 1), _ODD, st.booleans())
def test_odd_leading_characters_never_shift_an_index(seed, odd, bom):
    """A BOM at the start is skipped; anything odd at the start of a later v/f line is an error
    naming that line; never a silently dropped line (which shifts every index after it)."""
    import tempfile
    from pathlib import Path
    rng = np.random.default_rng(seed)
    V, F = bumpy_icosphere(seed, 1, 0.1)
    clean = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    k = int(rng.integers(1, len(clean)))
    odd_lines = list(clean)
    odd_lines[k] = "1 2 3" if odd == "1" else (odd + clean[k][1:] if odd in "VF" else odd + clean[k])
    head = "\ufeff" if bom else ""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "m.obj"
        path.write_bytes((head + "\n".join(odd_lines) + "\n").encode())
        with pytest.raises(lqh.MeshError) as exc:
            lqh.read_mesh(path)
        msg = str(exc.value)
        assert "\n" not in msg and f"line {k + 1}:" in msg, msg
        path.write_bytes((head + "\n".join(clean) + "\n").encode())
        m = lqh.read_mesh(path)
        assert np.array_equal(m.V, V) and np.array_equal(m.F, F)


@given(st.integers(1, 8), st.sampled_from(["EACCES", "ENOSPC", "EIO"]), st.booleans())
def test_a_write_that_fails_at_any_point_replaces_no_output(fail_at, err, field_out):
    """deform -o A --field-out B with the n-th write call of the process failing: exit 2, one line,
    A and B hold their old bytes, and no temporary file is left."""
    import errno
    import io
    import os
    import tempfile
    from pathlib import Path
    from unittest import mock
    from lqh.cli.main import main
    V, F = lqh.icosphere(2)
    calls = {"n": 0}
    real_write = io.BufferedWriter.write

    class Failing(io.BufferedWriter):
        def write(self, b):
            calls["n"] += 1
            if calls["n"] == fail_at:
                raise OSError(getattr(errno, err), os.strerror(getattr(errno, err)))
            return real_write(self, b)

    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        lqh.write_mesh(d / "m.obj", V, F)
        (d / "out.obj").write_bytes(b"old mesh")
        (d / "u.npy").write_bytes(b"old field")
        before = {p.name: p.read_bytes() for p in d.iterdir()}
        real_fdopen = os.fdopen

        def fdopen(fd, mode="r", *a, **kw):
            fh = real_fdopen(fd, mode, *a, **kw)
            return Failing(fh.detach()) if "b" in mode and "w" in mode else fh
        argv = ["deform", str(d / "m.obj"), "--handle", "5", "--offset", "0.01", "0", "0", "-o", str(d / "out.obj")]
        if field_out:
            argv += ["--field-out", str(d / "u.npy")]
        with mock.patch("lqh.core.atomic.os.fdopen", fdopen), \
                mock.patch("sys.stdout", io.StringIO()), mock.patch("sys.stderr", io.StringIO()) as err_out:
            code = main(argv)
        if calls["n"] < fail_at:                     # fewer writes than that: it succeeded
            assert code == 0
            return
        assert code == 2
        msg = err_out.getvalue()
        assert msg.count("\n") == 1 and msg.startswith("lqh: error: cannot write "), msg
        assert {p.name: p.read_bytes() for p in d.iterdir()} == before


def _json_values():
    leaf = (st.none() | st.booleans() | st.integers(-10, 10 ** 6) | st.floats(allow_nan=True, allow_infinity=False)
            | st.text(max_size=5))
    return st.recursive(leaf, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner,
                                                                                            max_size=3), max_leaves=8)


@given(st.sampled_from(["version", "mesh", "mesh_hash", "handles", "fixed", "offset", "rotation", "params",
                        "params.lam", "params.radius", "params.mode", "params.brush", "params.use_radius"]),
       _json_values())
def test_typed_garbage_in_a_session_is_one_line_or_a_session_that_applies(field, value):
    """Any JSON value in any field: Session.read refuses it in one line naming the field, or the
    session applies to a mesh and gives a solve request without raising anything but InputError."""
    import json as json_mod
    import tempfile
    from pathlib import Path
    from lqh.app.session import Session
    from lqh.core.mesh import Mesh, mesh_hash
    from lqh.errors import InputError
    V, F = lqh.icosphere(1)
    data = {"version": 1, "mesh": "m.obj", "mesh_hash": mesh_hash(V, F), "handles": [3], "fixed": [],
            "offset": [0.0, 0.1, 0.0], "rotation": None, "params": {"lam": 1e4, "mode": "grouped"}}
    target, key = data, field
    if "." in field:
        target, key = data["params"], field.split(".")[1]
    target[key] = value
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "s.json"
        path.write_text(json_mod.dumps(data))
        try:
            parsed = Session.read(path)
        except InputError as exc:
            assert "\n" not in str(exc)
            return
        s = Session(Mesh(V, F))
        try:
            s.apply(parsed, str(path))
        except InputError as exc:
            assert "\n" not in str(exc)
            return
        req = s.request()
        assert all(np.isfinite(req.edit.offset)) and all(0 <= h < len(V) for h in req.edit.handles)
        assert req.edit.rotation is None or np.asarray(req.edit.rotation).size == 9
