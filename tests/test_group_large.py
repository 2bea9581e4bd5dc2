"""Large rotation regions (issue 18): the group solver's smoothed start, its direct Newton steps, and the
rounding floor of its certificate, against Clarabel's second-order-cone interior point."""
import numpy as np
import pytest

import lqh
from lqh.core.fields import free_vertices
from lqh.deform.deformer import Deformer, rotation_matrix
from lqh.solvers import group as group_module
from lqh.solvers.group import GroupSolver
from lqh.solvers.group_smooth import GroupLargeSettings, smooth_start
from conftest import shared_mesh
from reference import clarabel_group_reference, group_kkt
from test_certificate import mask


def nearest(V, v, k):
    return np.argsort(np.linalg.norm(V - V[v], axis=1))[:k]


def rotated(V, F, lam, method, handle=0, k=12, energy="biharmonic"):
    """A rotation of the ``k`` vertices nearest ``handle`` by 0.5 rad, with the group solver forced to a
    method: ``"smoothed"`` (the smoothed start and direct Newton steps at every size) or ``"working set"``
    (neither). Returns ``(deformer, result, U / scale)``."""
    d = Deformer(V, F, energy=energy).set_handles([nearest(V, handle, k)])
    d._group = GroupSolver(d.E.Q, d.E.w)
    if method == "smoothed":
        d._group.large, d._group.block_min = GroupLargeSettings(min_guess=1, warm_min=1), 1
    else:
        d._group.large, d._group.block_min = None, 10 ** 9
    res = d.deform(rotations=[rotation_matrix([0, 0, 1], 0.5)], lam=lam)
    return d, res, res.U / d.scale


def objective(d, lam, U):
    return float(np.einsum("ij,ij->", U, d.E.Q @ U) + lam * np.dot(d.E.w, np.linalg.norm(U, axis=1)))


@pytest.mark.parametrize("energy,lam", [("biharmonic", 300.0), ("harmonic", 0.05)])
def test_the_smoothed_start_reaches_the_optimum_clarabel_finds(energy, lam, monkeypatch):
    """A rotation whose region is about half of icosphere(4): certified through the smoothed start, with
    Clarabel's objective and field, and the same support and objective as the working-set method."""
    starts = []
    real = group_module.smooth_start

    def spy(*args, **kwargs):
        starts.append(real(*args, **kwargs))
        return starts[-1]
    monkeypatch.setattr(group_module, "smooth_start", spy)
    V, F = lqh.icosphere(4)
    d, res, U = rotated(V, F, lam, "smoothed", energy=energy)
    assert len(starts) == 1 and starts[0].newton > 0
    assert res.status == "solved" and res.kkt_residual <= 1e-6
    C = d.handle_vertices()
    free = free_vertices(d.E, C)
    assert group_kkt(d.E, lam, U, free) <= 1e-6
    assert 0.2 * len(V) < len(res.support) < len(V)
    # the smoothed start found the support up to its faint rim
    assert abs(len(starts[0].support) + len(C) - len(res.support)) <= 0.02 * len(res.support)
    U_ref, obj_ref = clarabel_group_reference(d.E, C, U[C], lam, free)
    assert abs(objective(d, lam, U) - obj_ref) <= 1e-8 * abs(obj_ref)
    assert np.abs(U - U_ref).max() <= 1e-6 * np.abs(U).max()
    _, plain, U_plain = rotated(V, F, lam, "working set", energy=energy)
    assert plain.status == "solved"
    np.testing.assert_array_equal(res.support, plain.support)
    assert abs(objective(d, lam, U) - objective(d, lam, U_plain)) <= 1e-10 * abs(obj_ref)


def test_a_warm_solve_through_the_smoothed_problem_reaches_the_optimum(monkeypatch):
    """The rotation turned further with the same deformer: a warm solve from the last optimum through the
    smoothed problem (warm_min forced to 1), certified, with Clarabel's objective."""
    starts = []
    real = group_module.smooth_start

    def spy(*args, **kwargs):
        starts.append(kwargs.get("X0", args[5] if len(args) > 5 else None) is not None)
        return real(*args, **kwargs)
    monkeypatch.setattr(group_module, "smooth_start", spy)
    V, F = lqh.icosphere(4)
    d, _, _ = rotated(V, F, 300.0, "smoothed")
    res = d.deform(rotations=[rotation_matrix([0, 0, 1], 0.7)], lam=300.0)
    assert starts == [False, True]
    assert res.status == "solved"
    U = res.U / d.scale
    C = d.handle_vertices()
    _, obj_ref = clarabel_group_reference(d.E, C, U[C], 300.0, free_vertices(d.E, C))
    assert abs(objective(d, 300.0, U) - obj_ref) <= 1e-8 * abs(obj_ref)


def test_the_smoothed_problem_identifies_the_support_of_a_small_group_problem():
    """``smooth_start`` alone, on the whole free mesh of icosphere(3): the rows it keeps hold every
    vertex of the certified optimum's support but its faintest (norms below 1e-6 of the largest), and at
    most 1% more, with values close to Clarabel's."""
    V, F = lqh.icosphere(3)
    d, res, U = rotated(V, F, 300.0, "working set")
    assert res.status == "solved"
    C = d.handle_vertices()
    free = free_vertices(d.E, C)
    Q = d.E.Q.tocsr()
    out = smooth_start(Q[free][:, free].tocsr(), Q[free][:, C] @ U[C], 300.0 * d.E.w[free],
                       float(np.linalg.norm(U[C], axis=1).max()))
    norms = np.linalg.norm(U[free], axis=1)
    exact = np.flatnonzero(norms > 0)
    assert np.all(np.isin(np.flatnonzero(norms > 1e-6 * norms.max()), out.support))
    assert len(np.setdiff1d(out.support, exact)) <= 0.01 * len(exact)
    U_ref, _ = clarabel_group_reference(d.E, C, U[C], 300.0, free)
    assert np.abs(out.X - U_ref[free][out.support]).max() <= 1e-4 * norms.max()


@pytest.mark.parametrize("lam", [1.0, 0.1])
def test_a_group_field_at_the_rounding_floor_is_solved_and_agrees_with_clarabel(lam, monkeypatch):
    """The graded sheet of tests/test_certificate.py, rotated at small lam: the whole sheet moves, and
    the working-set method ends with a classic residual above tol by what rounding explains
    (docs/method.md §3; "inaccurate" before the floor). Its field is "solved", says the floor certified
    it, and has Clarabel's objective; without the floor it is not. The smoothed start may end below
    tol; then it says the floor was not needed."""
    V, F = mask()
    h = int(np.argmin(np.linalg.norm(V[:, :2] - [0.3, 0.2], axis=1)))
    for method in ("smoothed", "working set"):
        d, res, U = rotated(V, F, lam, method, handle=h)
        assert res.status == "solved", res.message
        assert res.certified_by_floor == (res.kkt_residual > 1e-6)
        if method == "working set":               # it ends at the floor, above tol (inaccurate before)
            assert res.certified_by_floor
        C = d.handle_vertices()
        _, obj_ref = clarabel_group_reference(d.E, C, U[C], lam, free_vertices(d.E, C))
        assert abs(objective(d, lam, U) - obj_ref) <= 1e-8 * abs(obj_ref)
    monkeypatch.setattr(group_module, "group_floor", lambda absQ, gamma, rows, U, lw: np.zeros(len(rows)))
    _, res, _ = rotated(V, F, lam, "working set", handle=h)
    assert res.status == "inaccurate"


def test_the_block_newton_step_solves_the_newton_system():
    """The direct Newton step (CHOLMOD with one refinement step) against SuperLU on the same block Hessian."""
    import scipy.sparse as sp
    from lqh.solvers.base import splu_spd
    V, F = lqh.icosphere(3)
    d = Deformer(V, F)
    Q = d.E.Q.tocsr()[:300][:, :300].tocsr()
    rng = np.random.default_rng(0)
    X = rng.standard_normal((300, 3)) * np.logspace(-8, 0, 300)[:, None]
    nx = np.linalg.norm(X, axis=1)
    c = 1e3 * d.E.w[:300] / nx
    Nrm = X / nx[:, None]
    g = rng.standard_normal(900)
    dx = GroupSolver._newton_step_block(Q, c, Nrm, g)
    H = group_module._hessian(Q, c, Nrm)
    ref = splu_spd(sp.csc_matrix(H)).solve(-g)
    assert np.linalg.norm(H @ dx + g) <= 1e-9 * np.linalg.norm(g)
    np.testing.assert_allclose(dx, ref, rtol=0, atol=1e-7 * np.abs(ref).max())


@pytest.mark.slow
def test_a_rotation_over_most_of_the_horse_is_certified():
    """A rotation on the 48k-vertex horse whose region is 35k vertices (lam 60): the working-set method
    alone ran out of Newton steps here; the smoothed start certifies it."""
    m = lqh.read_mesh(shared_mesh("horse.ply"))
    d = Deformer(m.V, m.F).set_handles([nearest(m.V, 20000, 200)])
    res = d.deform(rotations=[rotation_matrix([0, 0, 1], np.deg2rad(10))], lam=60.0)
    assert res.status == "solved", res.message
    assert len(res.support) > 30_000
    C = d.handle_vertices()
    assert group_kkt(d.E, 60.0, res.U / d.scale, free_vertices(d.E, C)) <= 1e-6 or res.certified_by_floor


@pytest.mark.parametrize("axis", [[0, 0, 1], [1, 2, -2]])
def test_a_rotation_about_one_axis_is_solved_in_its_plane(axis, monkeypatch):
    """The displacements of a rotation about one axis lie in the plane across it, so the solver works in
    two columns (``_span``). The field it returns has no component along the axis, is certified, and has
    the objective and field of Clarabel's cone program in all three coordinates."""
    widths = []
    real = group_module._hessian

    def spy(QSS, c, Nrm):
        widths.append(Nrm.shape[1])
        return real(QSS, c, Nrm)
    monkeypatch.setattr(group_module, "_hessian", spy)
    V, F = lqh.icosphere(3)
    lam = 300.0
    d = Deformer(V, F).set_handles([nearest(V, 0, 12)])
    d._group = GroupSolver(d.E.Q, d.E.w)
    d._group.block_min = 1                                # direct steps: _hessian sees the width
    res = d.deform(rotations=[rotation_matrix(axis, 0.5)], lam=lam)
    U = res.U / d.scale
    assert widths and set(widths) == {2}
    assert res.status == "solved" and res.kkt_residual <= 1e-6
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    assert np.abs(U @ a).max() <= 1e-12 * np.abs(U).max()
    C = d.handle_vertices()
    free = free_vertices(d.E, C)
    np.testing.assert_array_equal(U[C], (d.handle_displacements() / d.scale))
    assert group_kkt(d.E, lam, U, free) <= 1e-6
    # Clarabel's default tolerance leaves its field 1.4e-6 (relative) off here; at 1e-12 it agrees to 5e-8
    U_ref, obj_ref = clarabel_group_reference(d.E, C, U[C], lam, free, tol=1e-12)
    assert abs(objective(d, lam, U) - obj_ref) <= 1e-8 * abs(obj_ref)
    assert np.abs(U - U_ref).max() <= 1e-6 * np.abs(U).max()


def test_handle_displacements_of_full_rank_keep_three_columns():
    """A rotation plus a shift along its axis moves the handles in all three directions: no reduction."""
    P = np.random.default_rng(0).normal(size=(12, 3))
    assert group_module._span(P) is None
    Pr = P[:, :2] @ np.array([[1.0, 0.0, 2.0], [0.0, 1.0, -1.0]])      # rank 2 in 3 columns
    B = group_module._span(Pr)
    assert B.shape == (3, 2)
    np.testing.assert_allclose(Pr @ B @ B.T, Pr, atol=1e-12)


def test_the_guess_of_a_cold_rotation_is_near_its_support(monkeypatch):
    """The cold group solve's guess, the support of the scalar field of the handle displacements'
    lengths in the group problem's units, is within 20% of the certified support."""
    guesses = []
    real = GroupSolver.solve

    def spy(self, C, P, lam, is_free, tol=1e-6, guess=None, key=None, canonical=False):
        guesses.append(guess)
        return real(self, C, P, lam, is_free, tol, guess, key, canonical)
    monkeypatch.setattr(GroupSolver, "solve", spy)
    V, F = lqh.icosphere(4)
    d = Deformer(V, F).set_handles([nearest(V, 0, 12)])
    assert abs(np.log(d.scale)) > 1                       # units where lam and lam / scale differ
    res = d.deform(rotations=[rotation_matrix([0, 0, 1], 0.5)], lam=300.0)
    assert res.status == "solved" and guesses[0] is not None
    free_support = np.setdiff1d(res.support, d.handle_vertices())
    overlap = len(np.intersect1d(guesses[0], free_support))
    assert overlap >= 0.8 * len(free_support)
    assert len(guesses[0]) <= 1.2 * len(free_support)


def test_radius_control_of_a_rotation_reuses_its_proxy_field_as_the_guess(monkeypatch):
    """Under radius control the group solve's guess is the radius search's last scalar proxy field,
    found in the cache: every scalar and group solve made is one the result counts."""
    from lqh.core.fields import LocalizedField
    calls = {"scalar": 0, "group": 0}
    real_scalar, real_group = LocalizedField.solve, GroupSolver.solve

    def scalar(self, *args, **kwargs):
        calls["scalar"] += 1
        return real_scalar(self, *args, **kwargs)

    def group(self, *args, **kwargs):
        calls["group"] += 1
        return real_group(self, *args, **kwargs)
    monkeypatch.setattr(LocalizedField, "solve", scalar)
    monkeypatch.setattr(GroupSolver, "solve", group)
    V, F = lqh.icosphere(4)
    d = Deformer(V, F).set_handles([nearest(V, 0, 12)])
    res = d.deform(rotations=[rotation_matrix([0, 0, 1], 0.5)], radius=0.3)
    assert res.status == "solved" and calls["group"] >= 1 and calls["scalar"] >= 1
    assert calls["scalar"] + calls["group"] == res.solves
