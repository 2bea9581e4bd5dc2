"""Deformation (issue 4): exact handles, exact stillness, the modes, radius control, paper figures."""
import numpy as np
import pytest

import lqh
from lqh.deform import deformer
from lqh.deform.deformer import Deformer, rotation_matrix
from lqh.errors import InputError
from lqh.core.fields import free_vertices
from conftest import shared_mesh
from reference import assert_matches_reference, clarabel_group_reference, group_kkt


def ring(F, v):
    return np.unique(F[np.any(F == v, axis=1)])


def face_normals(V, F):
    V = V if V.shape[1] == 3 else np.column_stack([V, np.zeros(len(V))])
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def check_basic(d, res, V):
    """Handles on target to 1e-9, vertices outside the support bit-for-bit unchanged."""
    H = d.handle_vertices()
    target = d.X[H] + d.handle_displacements()
    np.testing.assert_allclose(res.V[H, :d.dim], target, atol=1e-9, rtol=0)
    out = np.setdiff1d(np.arange(len(V)), res.support)
    assert np.array_equal(res.V[out], V[out])
    assert res.ok and res.kkt_residual <= d.tol


@pytest.fixture(scope="module")
def sphere():
    return lqh.icosphere(3)


@pytest.mark.parametrize("energy", ["biharmonic", "harmonic"])
@pytest.mark.parametrize("rotate", [False, True])
def test_grouped_matches_clarabel_soc(energy, rotate):
    V, F = lqh.icosphere(2)
    d = Deformer(V, F, energy=energy)
    g0, g1 = ring(F, 0), ring(F, 100)
    d.set_handles([g0, g1])
    rot = [rotation_matrix([1, 2, 0], 0.6), None] if rotate else None
    lam = 3e3 if energy == "biharmonic" else 30.0
    res = d.deform(offsets=[[0, 0, 0.2], [0.15, 0, 0]], rotations=rot, lam=lam)
    check_basic(d, res, V)
    C = np.concatenate([g0, g1])
    free = free_vertices(d.E, C)
    U = res.U / d.scale
    assert group_kkt(d.E, lam, U, free) <= 1e-6
    U_ref, obj_ref = clarabel_group_reference(d.E, C, U[C], lam, free)
    obj = float(np.einsum("ij,ij->", U, d.E.Q @ U) + lam * np.dot(d.E.w, np.linalg.norm(U, axis=1)))
    assert abs(obj - obj_ref) <= 1e-6 * abs(obj_ref)
    assert 0 < len(res.support) < len(V)


def test_grouped_translation_is_the_scalar_field_and_matches_clarabel():
    V, F = lqh.icosphere(2)
    d = Deformer(V, F)
    H = ring(F, 5)
    d.set_handles([H], fixed=ring(F, 120))
    off = np.array([0.1, -0.2, 0.05])
    res = d.deform(offsets=[off], lam=2e3)
    check_basic(d, res, V)
    C = np.concatenate([H, d.fixed])
    free = free_vertices(d.E, C)
    U = res.U / d.scale
    assert group_kkt(d.E, 2e3, U, free) <= 1e-6
    _, obj_ref = clarabel_group_reference(d.E, C, U[C], 2e3, free)
    obj = float(np.einsum("ij,ij->", U, d.E.Q @ U) + 2e3 * np.dot(d.E.w, np.linalg.norm(U, axis=1)))
    assert abs(obj - obj_ref) <= 1e-6 * abs(obj_ref)
    # one support, and every moved vertex moves along the drag direction
    cross = np.cross(res.U[res.support], off)
    assert np.abs(cross).max() <= 1e-12 * np.abs(res.U).max()


def test_paper_mode_is_three_certified_scalar_fields(sphere):
    V, F = sphere
    d = Deformer(V, F, mode="paper")
    d.set_handles([[7]])
    off = [0.05, 0.1, 0.2]
    res = d.deform(offsets=[off], lam=2e3)
    check_basic(d, res, V)
    for k in range(3):
        prob = d._field(f"coord{k}").problem([7], off[k] / d.scale, 2e3)
        assert_matches_reference(prob, res.U[:, k] / d.scale, window_rings=8)
    supports = [np.count_nonzero(res.U[:, k]) for k in range(3)]
    assert len(set(supports)) == 3          # three different regions: not rotation invariant


def test_grouped_is_rotation_invariant_and_paper_is_not(sphere):
    V, F = sphere
    rng = np.random.default_rng(3)
    Rr = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    Rr *= np.sign(np.linalg.det(Rr))
    H = ring(F, 11)
    off = np.array([0.1, 0.2, -0.1])
    rot = rotation_matrix([0, 1, 1], 0.4)
    out = {}
    for mode in ("grouped", "paper"):
        a = Deformer(V, F, mode=mode).set_handles([H])
        ra = a.deform(offsets=[off], rotations=[rot], lam=2e3)
        b = Deformer(V @ Rr.T, F, mode=mode).set_handles([H])
        rb = b.deform(offsets=[Rr @ off], rotations=[Rr @ rot @ Rr.T], lam=2e3)
        assert ra.ok and rb.ok
        out[mode] = np.abs(rb.V @ Rr - ra.V).max()
    assert out["grouped"] <= 1e-6
    assert out["paper"] > 1e-3


def test_field_mode_costs_no_solve_per_drag(sphere):
    V, F = sphere
    d = Deformer(V, F, mode="field").set_handles([[3]])
    first = d.deform(offsets=[[0, 0, 0.1]], lam=1e3)
    assert first.solves == 1
    for t in np.linspace(0.1, 0.3, 5):
        res = d.deform(offsets=[[0, t, 0.1]], lam=1e3)
        assert res.solves == 0
        check_basic(d, res, V)
        np.testing.assert_array_equal(res.support, first.support)


def test_warm_drag_matches_cold_solves(sphere):
    V, F = sphere
    H = ring(F, 20)
    warm = Deformer(V, F).set_handles([H])
    for step in range(6):
        off = [[0.0, 0.02 * step, 0.2 * 1.02 ** step]]
        rot = [rotation_matrix([1, 0, 0], 0.05 * step)]
        rw = warm.deform(offsets=off, rotations=rot, lam=3e3)
        rc = Deformer(V, F).set_handles([H]).deform(offsets=off, rotations=rot, lam=3e3)
        assert rw.ok and rc.ok
        np.testing.assert_array_equal(rw.support, rc.support)
        np.testing.assert_allclose(rw.V, rc.V, atol=1e-9, rtol=0)


def test_no_flipped_triangles_at_moderate_lam(sphere):
    V, F = sphere
    n0 = face_normals(V, F)
    for mode in ("grouped", "paper"):
        d = Deformer(V, F, mode=mode).set_handles([ring(F, 0)])
        res = d.deform(offsets=[[0.1, 0.1, 0.3]], radius=0.5)
        n1 = face_normals(res.V, F)
        assert np.all(np.einsum("ij,ij->i", n0, n1) > 0), mode
        # smooth: no vertex moves more than the handle does
        assert res.max_displacement <= np.linalg.norm([0.1, 0.1, 0.3]) * (1 + 1e-9)


def test_radius_control_on_the_sphere():
    V, F = lqh.icosphere(4)
    for mode in ("grouped", "paper", "field"):
        d = Deformer(V, F, mode=mode).set_handles([[0]])
        for R in (0.15, 0.3, 0.5):
            res = d.deform(offsets=[[0.02, 0.0, 0.1]], radius=R)
            assert res.ok and abs(res.radius - R) <= 0.05 * R, (mode, R, res.radius)


@pytest.mark.parametrize("name,handle", [("bunny.off", 100), ("spot.obj", 1000), ("fertility.off", 2000)])
def test_radius_control_on_real_meshes(name, handle):
    mesh = lqh.read_mesh(shared_mesh(name))
    d = Deformer(mesh.V, mesh.F).set_handles([[handle]])
    for R in (0.1, 0.2):
        res = d.deform(offsets=[[0.0, 0.0, 0.03 * d.diagonal]], radius=R)
        assert res.ok, res.message
        assert abs(res.radius - R) <= 0.05 * R, (name, R, res.radius)
        check_basic(d, res, mesh.V)


def test_radius_at_fixed_radius_the_drag_reuses_the_field(sphere):
    V, F = sphere
    d = Deformer(V, F).set_handles([[0]])
    a = d.deform(offsets=[[0, 0, 0.1]], radius=0.3)
    b = d.deform(offsets=[[0, 0, 0.15]], radius=0.3)
    assert b.solves == 0 and np.array_equal(a.support, b.support)
    assert b.lam == pytest.approx(a.lam * 1.5)


def test_fig2_planar_local_versus_global():
    V, F = lqh.grid(41, 21, 4.0, 2.0)
    V2 = V[:, :2]
    h = 20 * 41 + 40                         # the top-right corner
    off = [0.3, 0.4]
    for mode in ("grouped", "paper"):
        d = Deformer(V2, F, mode=mode).set_handles([[h]])
        res = d.deform(offsets=[off], lam=1e3)
        check_basic(d, res, V2)
        assert res.V.shape == V2.shape
        assert 1 < len(res.support) < 0.5 * len(V2), mode
    g = Deformer(V2, F, mode="global").set_handles([[h]]).deform(offsets=[off])
    np.testing.assert_allclose(g.U, np.broadcast_to(off, g.U.shape), atol=1e-9)     # rigid translation
    left = np.flatnonzero(V2[:, 0] == 0)
    g2 = Deformer(V2, F, mode="global").set_handles([[h]], fixed=left).deform(offsets=[off])
    assert np.abs(g2.U[left]).max() == 0 and np.count_nonzero(np.abs(g2.U).sum(1)) > 0.9 * (len(V2) - len(left))


def test_fig2_on_woody():
    mesh = lqh.read_mesh(shared_mesh("woody.obj"))
    d = Deformer(mesh.V, mesh.F).set_handles([[int(np.argmax(mesh.V[:, 1]))]])
    res = d.deform(offsets=[[0.05 * d.diagonal, 0.0]], radius=0.2)
    assert res.ok and res.V.shape == mesh.V.shape
    assert np.all(res.V[:, 2] == 0)
    check_basic(d, res, mesh.V)


def test_fig6_sphere_lambda_sweep():
    V, F = lqh.icosphere(3)
    sizes = []
    for lam in (10, 1, 0.1, 0.01):
        d = Deformer(V, F, discretization="paper").set_handles([[0]])
        res = d.deform(offsets=[[0, 0, 0.3]], lam=lam)
        assert res.ok
        sizes.append(len(res.support))
    assert sizes == sorted(sizes) and sizes[0] < sizes[-1]
    csizes = []
    for lam in (1e5, 1e4, 1e3, 1e2):
        res = Deformer(V, F).set_handles([[0]]).deform(offsets=[[0, 0, 0.3]], lam=lam)
        assert res.ok
        csizes.append(len(res.support))
    assert csizes == sorted(csizes) and csizes[0] < csizes[-1]


def test_fig3_surface_far_parts_exactly_zero():
    mesh = lqh.read_mesh(shared_mesh("bunny.off"))
    V, F = mesh.V, mesh.F
    top = int(np.argmax(V[:, 1]))
    H = np.unique(F[np.isin(F, ring(F, top)).any(axis=1)])
    d = Deformer(V, F).set_handles([H])
    res = d.deform(offsets=[[0.0, 0.05 * d.diagonal, 0.0]], rotations=[rotation_matrix([0, 0, 1], 0.2)],
                   radius=0.25)
    check_basic(d, res, V)
    assert len(res.support) < 0.5 * len(V)
    far = np.linalg.norm(V - V[top], axis=1) > 0.5 * d.diagonal
    assert far.any() and np.all(res.U[far] == 0)


def test_errors(sphere):
    V, F = sphere
    d = Deformer(V, F)
    with pytest.raises(InputError, match="set_handles"):
        d.deform(lam=1.0)
    with pytest.raises(InputError, match="out of range"):
        d.set_handles([[len(V)]])
    with pytest.raises(InputError, match="listed twice"):
        d.set_handles([[1, 2], [2, 3]])
    d.set_handles([[0]])
    with pytest.raises(InputError, match="not both"):
        d.deform(lam=1.0, radius=0.2)
    with pytest.raises(InputError, match="finite"):
        d.deform(offsets=[[np.nan, 0, 0]], lam=1.0)
    with pytest.raises(InputError, match="not planar"):
        d.deform(offsets=[[1.0, 0.0]], lam=1.0)
    with pytest.raises(InputError, match="rotation matrix"):
        d.deform(offsets=[[1.0, 0, 0]], rotations=[np.eye(3) * 2], lam=1.0)
    with pytest.raises(InputError, match="lam must be positive"):
        d.deform(offsets=[[1.0, 0, 0]], lam=-1.0)
    with pytest.raises(InputError, match="mode must be"):
        Deformer(V, F, mode="wobbly")
    with pytest.raises(InputError, match="field mode"):
        Deformer(V, F, mode="field").set_handles([[0], [5]]).deform(lam=1.0)
    with pytest.raises(InputError, match="both a handle and a fixed"):
        d.set_handles([[0]], fixed=[0]).deform(offsets=[[0, 0, 1.0]], lam=1.0)


@pytest.mark.parametrize("mode,rotate", [("grouped", False), ("paper", False), ("grouped", True)])
def test_canonical_results_do_not_depend_on_history(sphere, mode, rotate):
    V, F = sphere
    H = ring(F, 9)
    rot = [rotation_matrix([0, 1, 0], 0.3)] if rotate else None
    a = Deformer(V, F, mode=mode).set_handles([H])
    for t in (0.05, 0.3, 0.12, 0.2):                     # a history of drags and radius changes
        a.deform(offsets=[[0, t, 0.1]], rotations=rot, radius=0.2 + t)
    ra = a.deform(offsets=[[0, 0.1, 0.2]], rotations=rot, radius=0.3, canonical=True)
    rb = Deformer(V, F, mode=mode).set_handles([H]).deform(offsets=[[0, 0.1, 0.2]], rotations=rot, radius=0.3,
                                                            canonical=True)
    assert ra.ok and rb.ok and ra.lam == rb.lam
    assert np.array_equal(ra.V, rb.V)


def test_a_canonical_radius_solve_reuses_its_search(sphere):
    """At a fixed radius a translated group's canonical lam depends on the handles and the radius only, so
    the canonical solve the app makes after every drag finds it without searching again (one field solve),
    with the same bits as a fresh Deformer's search."""
    V, F = sphere
    H = ring(F, 9)
    a = Deformer(V, F).set_handles([H])
    a.deform(offsets=[[0, 0.1, 0.2]], radius=0.3, canonical=True)
    for t in (0.05, 0.3, 0.12):                          # a drag
        a.deform(offsets=[[0, t, 0.1]], radius=0.3)
    again = a.deform(offsets=[[0, 0.2, 0.05]], radius=0.3, canonical=True)
    fresh = Deformer(V, F).set_handles([H]).deform(offsets=[[0, 0.2, 0.05]], radius=0.3, canonical=True)
    assert again.ok and fresh.ok and fresh.solves > 1    # (a search of several solves)
    assert again.solves == 1
    assert again.lam == fresh.lam and np.array_equal(again.V, fresh.V)
    other = a.deform(offsets=[[0, 0.2, 0.05]], radius=0.25, canonical=True)     # another radius: a search
    assert other.solves > 1 and other.ok


def test_group_block_step_fixes_a_small_row_far_from_stationary():
    """A rim row with a tiny norm, pointing the right way but of the wrong size, is a
    state where damped Newton stalls (a blob rotation drag stopped at KKT 7e-2 so): the
    block-coordinate pass must move it to its exact block optimum and lower the energy."""
    from lqh.solvers.group import GroupSolver, group_objective
    V, F = lqh.icosphere(3)
    d = Deformer(V, F)
    d.set_handles([ring(F, 0)])
    lam = 3e3
    res = d.deform(offsets=[[0, 0.05, 0.1]], rotations=[rotation_matrix([0, 0, 1], 0.5)], lam=lam)
    assert res.ok
    E, C = d.E, ring(F, 0)
    U = res.U / d.scale
    S = np.setdiff1d(res.support, C)
    QSS = E.Q[S][:, S].tocsr()
    B = E.Q[S][:, C] @ U[C]
    lw, dq = lam * E.w[S], E.Q.diagonal()[S]
    X = U[S].copy()
    xn = np.linalg.norm(X, axis=1)
    i = int(np.argmin(xn / (lw / (2 * dq))))             # the smallest row relative to lw / (2 Q_ii)
    X[i] *= 0.05 * lw[i] / (2 * dq[i]) / xn[i]           # small, same direction, far from stationary
    h = 2.0 * (QSS @ X + B)[i] - 2.0 * dq[i] * X[i]
    assert np.linalg.norm(h) > lw[i]                     # its block optimum is not zero
    optimum = -((np.linalg.norm(h) - lw[i]) / (2.0 * dq[i]) / np.linalg.norm(h)) * h
    assert np.linalg.norm(X[i] - optimum) > 0.5 * np.linalg.norm(optimum)
    X2, keep = GroupSolver._drop(QSS, B, X, lw, dq)
    np.testing.assert_allclose(X2[i], optimum, rtol=1e-12, atol=0)
    assert keep[i]

    def energy(Xs):
        W = U.copy()
        W[S] = Xs
        return group_objective(E.Q, E.w, lam, W)
    assert energy(X2) < energy(X)


def test_group_line_search_sees_progress_below_the_objectives_rounding():
    """A step that only mends a rim row with norm ~1e-9 changes the objective by ~1e-19 against
    ~1: comparing two values of f cannot see it, the change computed as differences does."""
    import scipy.sparse as sp
    from lqh.solvers.group import GroupSolver
    Q = sp.identity(3, format="csr")
    gs = GroupSolver(Q, np.ones(3))
    lw = np.array([0.1, 1e-10, 1e-10])
    B = np.array([[-1.0, 0, 0], [-1e-9, 0, 0], [-1e-9, 0, 0]])
    # row 0 at its optimum; rows 1 and 2 off theirs, (0.95e-9, 0, 0); the step mends row 1 only,
    # so the largest relative gradient (row 2's) does not fall either
    X = np.array([[0.95, 0, 0], [0.3e-9, 0.3e-9, 0], [0.3e-9, 0.3e-9, 0]])
    step = np.array([[0, 0, 0], [0.65e-9, -0.3e-9, 0], [0, 0, 0]])
    grad = 2.0 * (Q @ X + B) + (lw / np.linalg.norm(X, axis=1))[:, None] * X
    assert gs._f(Q, B, X + step, lw) == gs._f(Q, B, X, lw)    # f cannot tell the two apart
    Xt = gs._line_search(Q, B, X, step, grad, lw)
    assert Xt is not X
    np.testing.assert_allclose(Xt[1], [0.95e-9, 0, 0], rtol=0, atol=1e-20)


@pytest.mark.slow
@pytest.mark.parametrize("lam, steps", [(1805.0, 9), (2200.3117489874576, 18)])
def test_rotation_drag_with_a_large_support_stays_certified(lam, steps):
    """A horse rotation drag with a 2.4-2.8k support: Newton once cycled on rim rows with norms
    ~1e-8 (the objective could not see them) and returned KKT 0.4-2.0 as 'inaccurate' (from step 5
    at the first lam); at the second, a 6-row cluster held KKT 5.8 at step 17."""
    mesh = lqh.read_mesh(shared_mesh("horse.ply"))
    V, F = mesh.V, mesh.F
    h = int(np.argmax(np.linalg.norm(V - V.mean(axis=0), axis=1)))
    d = Deformer(V, F, mode="grouped")
    region = np.flatnonzero(np.linalg.norm(V - V[h], axis=1) < 0.02 * d.diagonal)
    d.set_handles([region])
    off = np.array([0.3, 0.2, 1.0]) * 0.03 * d.diagonal
    for k in range(steps):
        res = d.deform(offsets=[off * 1.02 ** k], rotations=[rotation_matrix([0, 0, 1], np.deg2rad(20) * 1.02 ** k)],
                       lam=lam)
        assert res.status == "solved" and res.kkt_residual <= d.tol, (k, res.status, res.kkt_residual)
        assert group_kkt(d.E, lam, res.U / d.scale, free_vertices(d.E, region)) <= 1e-6   # written out apart
        assert len(res.support) > 2000


def test_the_radius_caches_know_field_mode_before_a_drag_and_the_groups(sphere):
    """Two cases a radius cache must not mix up (found in review): field mode before a drag, where
    nothing moves and a search measures no extent, and handle groups that hold the same vertices
    ([[a], [b]] against [[a, b]]: other centroids, so another extent for the same lam)."""
    V, F = sphere
    H = ring(F, 9)
    a = Deformer(V, F, mode="field").set_handles([H])
    a.deform(offsets=[[0, 0, 0]], radius=0.25, canonical=True)          # the app's solve at a Ctrl+click
    a.deform(offsets=[[0, 0.05, 0.1]], radius=0.25)                     # a drag
    got = a.deform(offsets=[[0, 0.05, 0.1]], radius=0.25, canonical=True)
    ref = Deformer(V, F, mode="field").set_handles([H]).deform(offsets=[[0, 0.05, 0.1]], radius=0.25,
                                                               canonical=True)
    assert got.ok and got.lam == ref.lam and np.array_equal(got.V, ref.V)
    assert abs(got.radius - 0.25) <= 0.05 * 0.25
    i, j = 9, int(np.argmin(V[:, 2]))                                   # two far-apart vertices
    off = [[0, 0.05, 0.1], [0, 0.05, 0.1]]
    b = Deformer(V, F).set_handles([[i], [j]])
    b.deform(offsets=off, radius=0.3, canonical=True)
    b.set_handles([[i, j]])
    got = b.deform(offsets=[off[0]], radius=0.3, canonical=True)
    ref = Deformer(V, F).set_handles([[i, j]]).deform(offsets=[off[0]], radius=0.3, canonical=True)
    assert got.ok and got.lam == ref.lam and np.array_equal(got.V, ref.V)


def test_radius_control_stops_at_a_jump_of_the_extent_without_bisecting_it_to_nothing():
    """On the bunny from vertex 100, the region's extent jumps over 0.25 between two lams (it reaches the
    ear): the search stops once its bracket is within 1% of lam, with the same closest radius a 1e-4
    bracket finds (0.2367), in 8 solves where the fine bracket took 14."""
    m = lqh.read_mesh(shared_mesh("bunny.off"))
    d = Deformer(m.V, m.F, mode="grouped").set_handles([[100]])
    r = d.deform(offsets=[[0.0, 0.03, 0.01]], radius=0.25)
    assert r.status == "solved"
    assert abs(r.radius - 0.2367) < 5e-4 and r.solves <= 10, (r.radius, r.solves)
    assert "closest this mesh allows" in r.message


def _plant_failure(monkeypatch, nth, status):
    """Make the ``nth`` field solve (1-based) report ``status`` with the message "planted failure";
    returns the list of every solve's real status, in order."""
    from lqh.core.fields import LocalizedField
    real = LocalizedField.solve
    calls = []

    def solve(self, *args, **kwargs):
        res = real(self, *args, **kwargs)
        calls.append(res.status)
        if len(calls) == nth:
            res.status, res.message = status, "planted failure"
        return res

    monkeypatch.setattr(LocalizedField, "solve", solve)
    return calls


def test_radius_control_keeps_the_closest_certified_step_and_says_why_it_stopped(monkeypatch):
    """A search step whose solve is not certified ends the search: the result is the closest certified
    step (here the first), not the uncertified one, and the message names the stop instead of blaming
    the mesh. (Found on the horse at radius 0.5: a second, uncertified step was returned as the answer.)"""
    from lqh.core.fields import LocalizedField
    V, F = lqh.icosphere(4)
    real = LocalizedField.solve
    calls = _plant_failure(monkeypatch, 2, "inaccurate")
    d = Deformer(V, F, mode="grouped").set_handles([[0]])
    r = d.deform(offsets=[[0.0, 0.0, 0.05]], radius=0.6)
    assert len(calls) == 2, calls                       # the first step misses 0.6 by more than 2%
    assert r.status == "solved" and r.solves == 2
    assert "radius control stopped where the next step's solve was inaccurate (planted failure)" in r.message
    monkeypatch.setattr(LocalizedField, "solve", real)
    one = Deformer(V, F, mode="grouped").set_handles([[0]])
    first = one.deform(offsets=[[0.0, 0.0, 0.05]], lam=r.lam)
    # the answer is the first step's field (its lam, through lam -> scalar lam, to the last bits)
    np.testing.assert_allclose(first.U, r.U, rtol=1e-12, atol=1e-15)


def test_radius_control_stops_once_its_region_reaches_the_farthest_vertex():
    """A radius beyond every vertex (0.9 of the diagonal on a sphere, whose farthest vertex from the handle
    is at 0.577): every smaller lam gives the same extent, so the search stops at the first field that
    reaches the antipode, with the radius that vertex is at and the field of a plain solve at its lam."""
    V, F = lqh.icosphere(3)
    off = [[0.0, 0.0, 0.1]]
    res = Deformer(V, F).set_handles([[0]]).deform(offsets=off, radius=0.9)
    far = np.linalg.norm(V - V[0], axis=1).max() / np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    assert res.ok and res.radius == pytest.approx(far, rel=1e-12) and res.solves <= 2, (res.radius, res.solves)
    assert "closest this mesh allows" in res.message
    ref = Deformer(V, F).set_handles([[0]]).deform(offsets=off, lam=res.lam)
    np.testing.assert_allclose(res.U, ref.U, atol=1e-12, rtol=0)


def test_radius_guess_picks_the_trials_and_radius_tol_ends_the_search():
    """``radius_guess`` is asked for every trial with the trials so far, in lam per unit drag
    (``lam * scale / |d|`` for a translated group), and ``radius_tol`` is where the search stops."""
    V, F = lqh.icosphere(4)
    d = Deformer(V, F).set_handles([[0]])
    seen = []

    def guess(trials):
        seen.append(list(trials))
        return 3e4 if not trials else None              # then the search's own steps
    off = np.array([0.0, 0.0, 0.1])
    res = d.deform(offsets=[off], radius=0.3, radius_guess=guess, radius_tol=0.05)
    assert res.ok and res.radius_trials[0][0] == 3e4
    assert [len(s) for s in seen] == list(range(len(res.radius_trials)))   # asked before every trial
    assert seen[-1] == res.radius_trials[:-1]
    assert abs(res.radius - 0.3) <= 0.05 * 0.3
    R = 0.3 * d.diagonal
    t, e = min(res.radius_trials, key=lambda p: abs(p[1] - R))
    assert e == pytest.approx(res.extent, rel=1e-12)
    assert res.lam == pytest.approx(t * np.linalg.norm(off) / d.scale, rel=1e-12)
    # a plain search to the default 2% from the scaling law, on another deformer
    plain = Deformer(V, F).set_handles([[0]]).deform(offsets=[off], radius=0.3)
    assert plain.radius_trials[0][0] != 3e4 and abs(plain.radius - 0.3) <= 0.02 * 0.3


def test_radius_control_stopped_by_its_first_step_does_not_blame_the_mesh(monkeypatch):
    """A first step whose solve is not certified, and steps back to smaller regions that are not either,
    end the search, and the message says so (the 194k-vertex refined horse at radius 0.5 said "the
    closest this mesh allows")."""
    from lqh.core.fields import LocalizedField
    V, F = lqh.icosphere(4)
    real = LocalizedField.solve

    def fails(self, *args, **kwargs):
        res = real(self, *args, **kwargs)
        res.status, res.message = "inaccurate", "planted failure"
        return res

    monkeypatch.setattr(LocalizedField, "solve", fails)
    r = Deformer(V, F, mode="grouped").set_handles([[0]]).deform(offsets=[[0.0, 0.0, 0.05]], radius=0.6)
    assert r.status == "inaccurate" and r.solves == 1 + deformer.STEP_BACKS
    assert "radius control stopped at its first step" in r.message and "closest this mesh allows" not in r.message
    assert f"nor were {deformer.STEP_BACKS} steps back" in r.message
    # the answer is the first step's (uncertified) field, not a later step back
    assert r.radius_trials[0][0] * deformer.STEP_BACK ** deformer.STEP_BACKS == pytest.approx(r.radius_trials[-1][0])


def test_radius_control_steps_back_to_the_largest_region_it_can_certify(monkeypatch):
    """A first step whose solve is not certified (planted here): the search steps back to
    lam * STEP_BACK, whose certified field is the answer, at a smaller radius, and the message says
    why; the field is a plain solve's at its lam."""
    from lqh.core.fields import LocalizedField
    V, F = lqh.icosphere(4)
    real = LocalizedField.solve
    calls = _plant_failure(monkeypatch, 1, "failed")
    off = [[0.0, 0.0, 0.05]]
    r = Deformer(V, F, mode="grouped").set_handles([[0]]).deform(offsets=off, radius=0.6)
    assert r.status == "solved" and r.solves == 2 and len(calls) == 2
    assert r.radius_trials[1][0] == pytest.approx(deformer.STEP_BACK * r.radius_trials[0][0])
    assert r.extent < r.radius_trials[0][1]                 # a smaller region than the first step's
    assert "stepped back to a smaller region" in r.message and "failed (planted failure)" in r.message
    monkeypatch.setattr(LocalizedField, "solve", real)
    plain = Deformer(V, F, mode="grouped").set_handles([[0]]).deform(offsets=off, lam=r.lam)
    np.testing.assert_allclose(plain.U, r.U, rtol=1e-12, atol=1e-15)
