import numpy as np
import pytest

import lqh
from lqh.core.energy import kkt_residual, objective
from lqh.errors import InputError
from reference import assert_matches_reference

from lqh.solvers.local import lam_for_radius


def sphere_angle(V, handle, support):
    """Largest angle (degrees) between the handle and a support vertex on the unit sphere."""
    c = V[support] @ V[handle] / (np.linalg.norm(V[support], axis=1) * np.linalg.norm(V[handle]))
    return np.degrees(np.arccos(np.clip(c.min(), -1, 1)))


# ---- global fields against analytic solutions ---------------------------------

def boundary_rings(V, F, rings):
    L = lqh.cotangent_laplacian(V, F)
    b = np.zeros(len(V), dtype=bool)
    x, y = V[:, 0], V[:, 1]
    b[(x <= x.min() + 1e-12) | (x >= x.max() - 1e-12) | (y <= y.min() + 1e-12) | (y >= y.max() - 1e-12)] = True
    for _ in range(rings):
        b |= (abs(L) @ b.astype(float)) != 0
    return np.flatnonzero(b)


def test_harmonic_reproduces_linear_functions():
    V, F = lqh.grid(15, 11, 3.0, 2.0)
    f = 0.3 * V[:, 0] - 1.7 * V[:, 1] + 0.5
    B = boundary_rings(V, F, 0)
    u = lqh.harmonic_field(V, F, B, f[B])
    np.testing.assert_allclose(u, f, atol=1e-12)


@pytest.mark.parametrize("discretization", ["consistent", "paper"])
def test_biharmonic_reproduces_linear_functions(discretization):
    V, F = lqh.grid(15, 11, 3.0, 2.0)
    f = -0.8 * V[:, 0] + 0.25 * V[:, 1] + 2.0
    B = boundary_rings(V, F, 1)                 # boundary plus one ring: L f = 0 beyond it
    u = lqh.biharmonic_field(V, F, B, f[B], discretization=discretization)
    np.testing.assert_allclose(u, f, atol=1e-10)


def test_global_field_many_right_hand_sides():
    V, F = lqh.grid(12, 10)
    B = boundary_rings(V, F, 1)
    G = lqh.GlobalField(V, F, "biharmonic")
    P = np.column_stack([V[B, 0], V[B, 1], V[B, 0] * 0 + 1])
    U = G.solve(B, P)
    np.testing.assert_allclose(U, np.column_stack([V[:, 0], V[:, 1], np.ones(len(V))]), atol=1e-10)


# ---- localized fields against Clarabel ---------------------------------------------

def _cases():
    sphere = lqh.icosphere(3)
    bar = lqh.bar(41, 6)
    out = []
    for mesh_name, (V, F), handle in [("sphere", sphere, 0), ("bar", bar, 2 * 41 + 40)]:
        for energy in ("biharmonic", "harmonic"):
            for disc in ("consistent", "paper"):
                out.append(pytest.param(V, F, handle, energy, disc, id=f"{mesh_name}-{energy}-{disc}"))
    return out


@pytest.mark.parametrize("V,F,handle,energy,disc", _cases())
@pytest.mark.parametrize("solver", ["local", "osqp"])
def test_localized_matches_clarabel(V, F, handle, energy, disc, solver):
    field = lqh.LocalizedField(V, F, energy=energy, discretization=disc, solver=solver)
    E = field.E
    diag = np.sqrt(E.area)
    for frac in (0.15, 0.3, 0.5):
        lam = lam_for_radius(E, handle, 1.0, frac * diag)
        res = field.solve([handle], [1.0], lam)
        assert res.status == "solved", res.message
        assert res.kkt_residual <= 1e-6
        assert res.u[handle] == 1.0
        assert 1 < len(res.support) < E.n
        assert_matches_reference(field.problem([handle], [1.0], lam), res.u)


def test_several_handles_and_fixed_match_clarabel():
    V, F = lqh.icosphere(3)
    for solver in ("local", "osqp"):
        field = lqh.LocalizedField(V, F, solver=solver)
        res = field.solve([0, 5, 9], [1.0, -0.5, 0.7], 3e4, fixed=[30, 31], fixed_values=[0.2, 0.0])
        assert res.status == "solved"
        np.testing.assert_array_equal(res.u[[0, 5, 9, 30, 31]], [1.0, -0.5, 0.7, 0.2, 0.0])
        assert_matches_reference(field.problem([0, 5, 9], [1.0, -0.5, 0.7], 3e4, [30, 31], [0.2, 0.0]), res.u)


def test_warm_started_solves_match_cold_reference():
    V, F = lqh.icosphere(3)
    field = lqh.LocalizedField(V, F)
    for p, lam in [(1.0, 2e4), (1.05, 2e4), (1.05, 2.2e4), (0.9, 1.8e4), (0.9, 1.8e4)]:
        res = field.solve([7], [p], lam)
        assert res.status == "solved"
        assert_matches_reference(field.problem([7], [p], lam), res.u)


@pytest.mark.parametrize("energy", ["biharmonic", "harmonic"])
@pytest.mark.parametrize("disc", ["consistent", "paper"])
def test_support_shrinks_as_lam_grows(energy, disc):
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, energy=energy, discretization=disc)
    lam0 = lam_for_radius(field.E, 0, 1.0, 0.6)
    sizes = []
    for lam in lam0 * np.geomspace(0.2, 50, 9):
        res = field.solve([0], [1.0], lam)
        assert res.status == "solved"
        sizes.append(len(res.support))
    assert sizes == sorted(sizes, reverse=True)
    assert sizes[0] > sizes[-1]


def test_consistent_is_resolution_invariant_and_paper_is_not():
    coarse, fine = lqh.icosphere(4), lqh.icosphere(5)        # 2,562 and 10,242 vertices
    ang = {}
    for disc, lam in [("consistent", 4.7e4), ("paper", 0.3)]:
        for name, (V, F) in [("coarse", coarse), ("fine", fine)]:
            res = lqh.LocalizedField(V, F, discretization=disc).solve([0], [0.3], lam)
            assert res.status == "solved"
            ang[disc, name] = sphere_angle(V, 0, res.support)
    c = ang["consistent", "coarse"], ang["consistent", "fine"]
    assert abs(c[0] - c[1]) <= 0.10 * max(c)
    p = ang["paper", "coarse"], ang["paper", "fine"]
    assert p[1] < 0.6 * p[0]                   # the paper's region shrinks with the mesh size


def test_consistent_is_scale_invariant():
    V, F = lqh.icosphere(4)
    a = lqh.LocalizedField(V, F).solve([3], [1.0], 5e4)
    b = lqh.LocalizedField(10.0 * V, F).solve([3], [1.0], 5e4)
    np.testing.assert_array_equal(a.support, b.support)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-9, atol=1e-12)


def test_component_without_handle_stays_zero():
    V1, F1 = lqh.icosphere(2)
    V = np.vstack([V1, V1 + [3.0, 0, 0]])
    F = np.vstack([F1, F1 + len(V1)])
    res = lqh.LocalizedField(V, F).solve([0], [1.0], 1e3)
    assert res.status == "solved"
    assert np.all(res.u[len(V1):] == 0)
    g = lqh.biharmonic_field(V, F, [0, 1], [1.0, 0.0])
    assert np.all(g[len(V1):] == 0)


# ---- paper Fig. 1 -------------------------------------------------------------------

def test_fig1_bar_fields():
    mesh = lqh.read_mesh(__import__("pathlib").Path(__file__).resolve().parents[1] / "assets" / "bar.obj")
    V, F = mesh.V, mesh.F
    x = V[:, 0]
    left, right = np.flatnonzero(x == x.min()), np.flatnonzero(x == x.max())
    C = np.concatenate([left, right])
    vals = np.concatenate([np.zeros(len(left)), np.ones(len(right))])
    for u in (lqh.harmonic_field(V, F, C, vals), lqh.biharmonic_field(V, F, C, vals)):
        inner = (x > x.min()) & (x < x.max())
        assert np.all(u[inner] > 0) and np.all(u[inner] < 1)      # spans the whole domain
    # lam = 1 in the paper's discretization (the setting), and lam = 100
    # in the consistent one, where both fields reach well into the bar.
    for disc, lam in (("paper", 1.0), ("consistent", 100.0)):
        supports = {}
        for energy in ("harmonic", "biharmonic"):
            res = lqh.LocalizedField(V, F, energy=energy, discretization=disc).solve(right, 1.0, lam=lam)
            assert res.status == "solved"
            supports[energy] = x[res.support].min()
            assert np.count_nonzero(res.u) < 0.6 * len(V)         # zero over a large part
        assert supports["harmonic"] > supports["biharmonic"]      # narrower quasi-harmonic support


# ---- errors ---------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs,match", [
    (dict(handles=[0], values=[1.0], lam=0.0), "lam must be positive"),
    (dict(handles=[0], values=[1.0], lam=-1.0), "lam must be positive"),
    (dict(handles=[0], values=[1.0], lam=float("nan")), "lam must be positive"),
    (dict(handles=[0], values=[1.0], lam=float("inf")), "lam must be positive"),
    (dict(handles=[0, 0], values=[1.0, 1.0], lam=1.0), "listed twice"),
    (dict(handles=[999], values=[1.0], lam=1.0), "out of range"),
    (dict(handles=[-1], values=[1.0], lam=1.0), "out of range"),
    (dict(handles=[0, 1], values=[1.0, 2.0, 3.0], lam=1.0), "has 3 entries"),
    (dict(handles=[0], values=[float("nan")], lam=1.0), "must be finite"),
    (dict(handles=[0], values=[1.0], lam=1.0, fixed=[0]), "both a handle and a fixed"),
    (dict(handles=[], values=[], lam=1.0), "at least one handle"),
    (dict(handles=[0.5], values=[1.0], lam=1.0), "integer"),
])
def test_solve_errors(kwargs, match):
    V, F = lqh.icosphere(1)
    with pytest.raises(InputError, match=match):
        lqh.LocalizedField(V, F).solve(**kwargs)


def test_bad_choices():
    V, F = lqh.icosphere(1)
    with pytest.raises(InputError, match="energy must be one of"):
        lqh.LocalizedField(V, F, energy="triharmonic")
    with pytest.raises(InputError, match="discretization must be one of"):
        lqh.LocalizedField(V, F, discretization="fancy")
    with pytest.raises(InputError, match="solver must be one of"):
        lqh.LocalizedField(V, F, solver="mosek")


def test_warm_path_following_matches_reference():
    """Large warm moves (p +25%, lam x1.4, several handles and a fixed vertex) take several
    continuation steps; every result must be the certified optimum (Clarabel, whole-mesh KKT)."""
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local")
    # moves this large start cold, or from the last optimum without the path, by default (faster);
    # follow the path anyway, to test it
    field.backend("local").warm_limit = 1.0
    field.backend("local").path_share = float("inf")
    C, fixed = [0, 40], [7]
    steps = []
    for p, lam in [(1.0, 6e4), (1.25, 6e4), (1.25, 8.4e4), (0.8, 8.4e4), (0.8, 5e4), (-0.6, 5e4)]:
        vals = [p, -0.5 * p]
        res = field.solve(C, vals, lam, fixed=fixed, fixed_values=[0.1])
        assert res.status == "solved", res.message
        assert res.solver == "local"
        steps.append(field.backend("local").path_steps)
        prob = field.problem(C, vals, lam, fixed, [0.1])
        u_ref = assert_matches_reference(prob, res.u)
        assert abs(res.objective - objective(prob.Q, prob.w, lam, u_ref)) <= 1e-6 * abs(res.objective)
        np.testing.assert_array_equal(res.support, np.flatnonzero(res.u))
    assert max(steps) > 1                       # the continuation really ran in several steps


def test_small_moves_follow_the_path_and_large_ones_start_cold():
    """A move whose first prediction crosses few events follows the path; one crossing many
    (over path_share of the support) runs the full method from the last optimum; a jump beyond
    warm_limit starts cold. Every result is the certified optimum."""
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local")
    backend = field.backend("local")
    field.solve([0], [1.0], 6e4)
    # (a support of ~380 vertices: p +1% crosses 5 events, lam +10% about 60)
    for p, lam, route in [(1.01, 6e4, "path"), (1.01, 6.6e4, "optimum"), (1.01, 1e5, "cold"),
                          (1.6, 1e5, "cold")]:
        res = field.solve([0], [p], lam)
        assert res.status == "solved"
        got = "path" if backend.path_steps > 0 else "optimum" if backend.from_optimum else "cold"
        assert got == route, (p, lam, got)
        assert_matches_reference(field.problem([0], [p], lam), res.u)


def test_warm_state_is_per_field_on_a_shared_energy():
    """One Energy, two fields (as for two coordinates): alternating solves stay exact."""
    V, F = lqh.icosphere(3)
    a = lqh.LocalizedField(V, F)
    b = lqh.LocalizedField(V, F, E=a.E)
    for k in range(4):
        pa, pb = 1.0 + 0.05 * k, -0.7 - 0.03 * k
        ra = a.solve([3], [pa], 2e4)
        rb = b.solve([100], [pb], 2.5e4)
        assert ra.status == rb.status == "solved"
        assert_matches_reference(a.problem([3], [pa], 2e4), ra.u)
        assert_matches_reference(b.problem([100], [pb], 2.5e4), rb.u)
        # the residual measured in the window is the whole-mesh one, to the last bit
        assert kkt_residual(a.E.Q, a.E.w, 2e4, ra.u, a.problem([3], [pa], 2e4).free) == ra.kkt_residual


def test_warm_path_budget_and_large_jumps_still_exact():
    """A path cut short (tiny budget) hands over to the full method from the last optimum
    reached; a large jump in lam starts cold. Both must give the certified optimum."""
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local")
    field.solve([5], [1.0], 6e4)
    field.backend("local").path_iter = 2
    for p, lam in [(1.3, 6e4), (1.3, 4.5e4), (1.3, 4e5), (1.3, 3e4)]:
        res = field.solve([5], [p], lam)
        assert res.status == "solved" and res.solver == "local", res.message
        assert_matches_reference(field.problem([5], [p], lam), res.u)


def test_the_same_problem_again_returns_the_certified_optimum_without_a_solve():
    from lqh.solvers import local
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F)
    first = field.solve([0, 9], [1.0, -0.3], 3e3, fixed=[300])
    calls = []
    real = local._Base.solve

    def counting(self, *args):
        calls.append(1)
        return real(self, *args)
    local._Base.solve = counting
    try:
        again = field.solve([0, 9], [1.0, -0.3], 3e3, fixed=[300])
        assert not calls and again.iterations == 0
        np.testing.assert_array_equal(again.u, first.u)
        assert again.status == "solved" and again.kkt_residual == first.kkt_residual
        # a tighter tolerance, or any other change, is solved (by the active-set method's factor, or, for
        # this 2.2k-vertex region, by the large-region method, which does not go through it)
        tighter = field.solve([0, 9], [1.0, -0.3], 3e3, fixed=[300], tol=1e-9)
        assert tighter.iterations > 0 and tighter.kkt_residual <= 1e-9
    finally:
        local._Base.solve = real
    free = np.setdiff1d(np.arange(len(V)), [0, 9, 300])
    assert kkt_residual(field.E.Q, field.E.w, 3e3, again.u, free) <= 1e-6


@pytest.mark.parametrize("energy,discretization", [("biharmonic", "consistent"), ("biharmonic", "paper"),
                                                   ("harmonic", "consistent")])
def test_the_exact_path_lands_on_the_optimum(energy, discretization):
    """Warm solves that follow the whole path one event at a time (solvers/homotopy.py) end on
    the optimum itself: its certification takes a single solve with nothing to change, and
    Clarabel on the whole mesh agrees. Moves of p and lam, two handles and a fixed vertex."""
    from lqh.solvers.local import lam_for_radius
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, energy=energy, discretization=discretization, solver="local")
    backend = field.backend("local")
    backend.exact_batch = 10 ** 9                # exact from the first continuation step
    lam = lam_for_radius(field.E, 0, 1.0, 0.45)
    C, fixed = [0, 40], [7]
    events = []
    for p, f in [(1.0, 1.0), (1.03, 1.0), (1.06, 1.0), (1.06, 1.08), (1.04, 1.03), (1.07, 0.97)]:
        vals = [p, -0.5 * p]
        res = field.solve(C, vals, lam * f, fixed=fixed, fixed_values=[0.05])
        assert res.status == "solved", res.message
        prob = field.problem(C, vals, lam * f, fixed, [0.05])
        assert_matches_reference(prob, res.u)
        if len(events) or p != 1.0:
            assert backend.path_steps > 0
            if backend.exact_done:
                assert backend.exact_final_iterations == 1, backend.trace
                assert [step[1:] for step in backend.trace] == [(0, 0, False)]     # no sign wrong, none entering
            events.append((backend.exact_events, backend.exact_done))
        else:
            events.append(None)
    done = [e for e in events[1:] if e[1]]
    assert len(done) >= 4 and sum(e[0] for e in done) >= 20, events     # it really ran, through events


def test_the_exact_path_lands_on_the_optimum_on_a_horse_leg():
    """The case the exact path is for: a ~2k-vertex support around the horse's leg, whose rim
    is a ring round the leg with tightly coupled events (batches of 1-8 settle). Each 2% step
    crosses tens of events; every one must land on the optimum (certified in one solve, and
    by the whole-mesh KKT residual computed independently of the solver)."""
    from conftest import shared_mesh
    mesh = lqh.read_mesh(shared_mesh("horse.ply"))
    field = lqh.LocalizedField(mesh.V, mesh.F, discretization="consistent")
    backend = field.backend("local")
    backend.exact_batch = 10 ** 9
    h = int(np.argmax(np.linalg.norm(mesh.V - mesh.V.mean(axis=0), axis=1)))     # a hoof
    p, lam = 0.0426, 1805.0                                 # a 2,156-vertex support
    field.solve([h], [p], lam)
    free = np.setdiff1d(np.arange(len(mesh.V)), [h])
    events = []
    for k in range(1, 7):
        res = field.solve([h], [p * 1.02 ** k], lam)
        assert res.status == "solved", res.message
        assert kkt_residual(field.E.Q, field.E.w, lam, res.u, free) <= 1e-6
        assert backend.exact_done and backend.exact_final_iterations == 1, backend.trace
        events.append(backend.exact_events)
    assert len(res.support) > 2000 and min(events) >= 20, (len(res.support), events)


def _exact_path_field(**kw):
    from lqh.solvers.local import lam_for_radius
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local", **kw)
    backend = field.backend("local")
    backend.exact_batch = 10 ** 9                # exact from the first continuation step
    return field, backend, lam_for_radius(field.E, 0, 1.0, 0.45)


def test_an_exact_path_end_is_certified_without_a_solve_and_agrees_with_a_solved_one(monkeypatch):
    """The path's own end values are the result when they pass the whole-mesh certificate: no
    support solve is made for it, and the field is the one a fresh bordered solve gives (to
    the solver's accuracy) and the one Clarabel gives."""
    from lqh.solvers import local
    steps = [(1.0, 1.0), (1.03, 1.0), (1.06, 1.0), (1.06, 1.08), (1.09, 1.05)]
    fields = {}
    for as_is in (True, False):
        field, backend, lam = _exact_path_field()
        backend.certify_path_end = as_is
        out = []
        for p, f in steps:
            solves = []
            real = local.LocalBackend._solve_S
            monkeypatch.setattr(local.LocalBackend, "_solve_S", lambda self, *a: solves.append(1) or real(self, *a))
            ends = []
            real_certify = local.LocalBackend._certify_as_is
            monkeypatch.setattr(local.LocalBackend, "_certify_as_is",
                                lambda self, *a: ends.append(real_certify(self, *a)) or ends[-1])
            res = field.solve([0], [p], lam * f)
            monkeypatch.setattr(local.LocalBackend, "_solve_S", real)
            monkeypatch.setattr(local.LocalBackend, "_certify_as_is", real_certify)
            assert res.status == "solved", res.message
            if out:
                assert backend.exact_done, backend.trace
                if as_is:
                    # certified as it stands: no support solve at all (the path needs none)
                    assert ends and ends[-1] is not None and res.kkt_residual <= 0.05 * 1e-6
                    assert not solves
                else:
                    assert not ends and solves
            out.append(res.u)
        fields[as_is] = out
        assert_matches_reference(field.problem([0], [steps[-1][0]], lam * steps[-1][1]), out[-1])
    for a, b in zip(fields[True], fields[False]):
        np.testing.assert_array_equal(a != 0, b != 0)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())


def test_an_exact_path_end_that_fails_its_certificate_is_solved_as_before(monkeypatch):
    """End values off by 1e-4 of the largest do not pass: the end is solved (and certified)
    the usual way, with the same result as without the path-end certificate."""
    from lqh.solvers import homotopy
    field, backend, lam = _exact_path_field()
    field.solve([0], [1.0], lam)
    real = homotopy.ExactPath.end_values

    def off(self):
        x = real(self)
        return x + 1e-4 * np.abs(x).max()
    monkeypatch.setattr(homotopy.ExactPath, "end_values", off)
    from lqh.solvers import local
    ends = []
    real_certify = local.LocalBackend._certify_as_is
    monkeypatch.setattr(local.LocalBackend, "_certify_as_is",
                        lambda self, *a: ends.append(real_certify(self, *a)) or ends[-1])
    res = field.solve([0], [1.04], lam)
    assert res.status == "solved" and backend.exact_done, (res.message, backend.trace)
    assert ends == [None] and res.kkt_residual <= 1e-6           # refused, then solved
    assert_matches_reference(field.problem([0], [1.04], lam), res.u)


def test_a_border_grown_past_its_limit_is_refactored_at_the_path_end():
    """With no solve at the end of a path, the base is refactored there once the border passes
    max_border (what a solve would have done): the next path starts from a fresh base."""
    field, backend, lam = _exact_path_field()
    backend.max_border = 4
    field.solve([0], [1.0], lam)
    fresh = 0
    for k in range(1, 6):
        before = backend._base
        res = field.solve([0], [1.0 + 0.03 * k], lam)
        assert res.status == "solved" and backend.exact_done, (res.message, backend.trace)
        base, S = backend._base, np.setdiff1d(res.support, [0])
        border = len(np.setxor1d(base.B, S))
        if base is not before:                   # refactored at the end point
            assert np.array_equal(base.B, S) and base.ncol == 0
            fresh += 1
        else:
            assert border <= backend.max_border, border
    assert fresh >= 2


def test_batch_probes_that_fail_back_off_on_a_horse_leg():
    """On the horse's leg batches never hold, so each probe of them (every exact_probe-th exact
    solve) falls back to the exact path: the interval to the next probe doubles, up to
    max_probe. Every solve is still certified."""
    from conftest import shared_mesh
    mesh = lqh.read_mesh(shared_mesh("horse.ply"))
    field = lqh.LocalizedField(mesh.V, mesh.F, discretization="consistent")
    backend = field.backend("local")
    h = int(np.argmax(np.linalg.norm(mesh.V - mesh.V.mean(axis=0), axis=1)))     # a hoof
    p, lam = 0.0426, 1805.0
    field.solve([h], [p], lam)
    free = np.setdiff1d(np.arange(len(mesh.V)), [h])
    probes, intervals = [], []
    for k in range(1, 61):
        probing = backend._probing
        res = field.solve([h], [p * 1.02 ** k], lam)
        assert res.status == "solved", res.message
        assert kkt_residual(field.E.Q, field.E.w, lam, res.u, free) <= 1e-6
        if probing:
            probes.append(k)
            assert backend.exact_done and not backend._probing      # the probe fell back to exact
        intervals.append(backend._probe_every)
    gaps = np.diff(probes)
    assert len(gaps) >= 2 and np.all(gaps[1:] > gaps[:-1]), probes     # each gap longer than the last
    assert max(intervals) > backend.exact_probe


def test_a_batch_probe_that_holds_resets_the_probe_interval():
    """Where batches hold (a round icosphere patch), a probe that runs in batches to the end
    brings the interval back to exact_probe."""
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local")
    backend = field.backend("local")
    lam = lam_for_radius(field.E, 0, 1.0, 0.45)
    field.solve([0], [1.0], lam)
    backend._probing, backend._probe_every, backend._batch = True, 32, 2 * backend.exact_batch + 1
    res = field.solve([0], [1.03], lam)
    assert res.status == "solved" and not backend.exact_done, backend.trace
    assert not backend._probing and backend._probe_every == backend.exact_probe
    assert_matches_reference(field.problem([0], [1.03], lam), res.u)


def test_the_exact_path_through_window_regrowth_and_a_full_column_cache(monkeypatch):
    """A window of one ring of Q (every entering vertex is at its edge, so the window grows on the
    way) and a column cache of 24 (the path passes it; the base is refactored after): the
    path still lands on the optimum, which Clarabel confirms."""
    from lqh.solvers import homotopy
    regrown = []
    real = homotopy.ExactPath._regrow

    def counting(self, v):
        regrown.append(v)
        return real(self, v)
    monkeypatch.setattr(homotopy.ExactPath, "_regrow", counting)
    columns = []
    real_column = homotopy.ExactPath._column

    def recording(self, v, add):
        col = real_column(self, v, add)
        columns.append(self.base.ncol)
        return col
    monkeypatch.setattr(homotopy.ExactPath, "_column", recording)
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local")
    backend = field.backend("local")
    backend.exact_batch = 10 ** 9
    backend.margin = 1
    backend.max_columns = 24
    lam = lam_for_radius(field.E, 0, 1.0, 0.8)             # a ~340-vertex support
    for p in (1.0, 1.05, 1.1, 1.15):
        res = field.solve([0], [p], lam)
        assert res.status == "solved", res.message
        assert_matches_reference(field.problem([0], [p], lam), res.u)
        if p > 1.0:
            assert backend.exact_done and backend.exact_final_iterations == 1, backend.trace
    assert regrown and max(columns) > 30, (regrown, columns)         # past the column map's first size


def test_a_superseded_exact_path_stops_and_leaves_nothing_half_done():
    """The app's worker cancels a solve that a newer drag superseded; the exact path checks
    every 16 events, and the next solve starts afresh."""
    from lqh.errors import Cancelled
    from lqh.solvers import homotopy
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local")
    backend = field.backend("local")
    backend.exact_batch = 10 ** 9
    lam = lam_for_radius(field.E, 0, 1.0, 0.6)
    field.solve([0], [1.0], lam)
    field.solve([0], [1.05], lam)
    assert backend.exact_done and backend._ep is not None
    calls = []
    field.should_stop = lambda: calls.append(1) or len(calls) > 1      # at the path's second check
    events = []
    real = homotopy.ExactPath.run

    def run(self):
        try:
            return real(self)
        finally:
            events.append(self.events)
    homotopy.ExactPath.run = run
    try:
        with pytest.raises(Cancelled):
            field.solve([0], [1.15], lam)
    finally:
        homotopy.ExactPath.run = real
    assert len(calls) == 2 and events == [16], (calls, events)          # inside the path
    field.should_stop = None
    res = field.solve([0], [1.15], lam)
    assert res.status == "solved"
    assert_matches_reference(field.problem([0], [1.15], lam), res.u)


def test_a_singular_border_in_the_exact_path_hands_over_to_the_batched_path(monkeypatch):
    """Fault injection: the Schur block's inverse fails (singular) when the exact path starts
    and, in a second run, in the middle of the path. The batched path goes on; the result is
    the certified optimum."""
    from lqh.solvers import homotopy
    V, F = lqh.icosphere(4)
    lam = lam_for_radius(lqh.LocalizedField(V, F).E, 0, 1.0, 0.6)
    for fail_at in (0, 1):
        field = lqh.LocalizedField(V, F, solver="local")
        backend = field.backend("local")
        backend.exact_batch = 10 ** 9
        backend.path_refresh = 4 if fail_at else 64
        field.solve([0], [1.0], lam)
        calls = []
        real_inv = np.linalg.inv

        def singular(a):
            calls.append(1)
            if len(calls) > fail_at:
                raise np.linalg.LinAlgError("Singular matrix")
            return real_inv(a)
        monkeypatch.setattr(homotopy.np.linalg, "inv", singular)
        try:
            res = field.solve([0], [1.1], lam)
        finally:
            monkeypatch.setattr(homotopy.np.linalg, "inv", real_inv)
        assert len(calls) > fail_at and not backend.exact_done
        assert res.status == "solved", res.message
        assert_matches_reference(field.problem([0], [1.1], lam), res.u)


def test_a_new_constraint_set_or_a_cold_solve_starts_the_probe_afresh():
    """The probe interval a long drag backed off to (and its batch size) belong to that region:
    new handles, or a cold solve, start from exact_probe again."""
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local")
    backend = field.backend("local")
    lam = lam_for_radius(field.E, 0, 1.0, 0.45)
    field.solve([0], [1.0], lam)
    backend._probe_every, backend._exact_streak, backend._probing, backend._batch = 64, 5, True, 4
    field.solve([7], [1.0], lam)                                 # new handles
    assert (backend._probe_every, backend._exact_streak, backend._probing) == (backend.exact_probe, 0, False)
    assert backend._batch > backend.exact_batch
    backend._probe_every, backend._exact_streak, backend._probing = 64, 5, True
    field.solve([7], [1.0], 3 * lam)                             # a jump past warm_limit: cold
    assert backend.path_steps == 0
    assert (backend._probe_every, backend._exact_streak, backend._probing) == (backend.exact_probe, 0, False)


def test_a_path_end_refactors_when_the_column_cache_is_full(monkeypatch):
    """The column cache bounds the kept columns' memory: a certified path end whose border
    would not fit in it any more refactors, as a solve would have (found in review: only the
    border's width was checked, and the cache grew past max_columns)."""
    field, backend, lam = _exact_path_field()
    backend.max_columns = 40
    field.solve([0], [1.0], lam)
    for k in range(1, 9):
        res = field.solve([0], [1.0 + 0.04 * k], lam)
        assert res.status == "solved" and backend.exact_done, (res.message, backend.trace)
        assert backend._base.ncol <= 40, backend._base.ncol      # at each certified end
        assert backend._ep is None or backend._ep.base is backend._base
    assert_matches_reference(field.problem([0], [1.32], lam), res.u)


def test_a_backend_certificate_is_confirmed_on_the_whole_mesh_once_and_only_when_borderline(monkeypatch):
    """A backend's own KKT residual within CONFIRM_BELOW of tol stands; above it, the whole-mesh
    certificate is measured, once per solve (it was measured twice), and decides."""
    import lqh.core.fields as fields
    V, F = lqh.icosphere(3)
    field = lqh.LocalizedField(V, F, solver="local")
    real = field.backend("local")
    measure = fields.kkt_certificate
    calls = []
    monkeypatch.setattr(fields, "kkt_certificate", lambda *a: calls.append(1) or measure(*a))

    class Claims:
        """The local backend, claiming a residual of ``share * tol``."""
        name, should_stop = "local", None

        def __init__(self, share):
            self.share = share

        def solve(self, prob):
            out = real.solve(prob)
            out.kkt = self.share * prob.tol
            return out
    for share in (0.5 * fields.CONFIRM_BELOW, 2 * fields.CONFIRM_BELOW, 3.0):
        field._backends["local"] = Claims(share)
        calls.clear()
        res = field.solve([0], [1.0], 300.0)
        prob = field.problem([0], [1.0], 300.0)
        if share < fields.CONFIRM_BELOW:
            assert not calls and res.kkt_residual == share * 1e-6 and res.ok
        else:          # measured once; the true residual (far below tol) decides, even against a claim of 3 tol
            assert len(calls) == 1 and res.ok
            assert res.kkt_residual == measure(prob.Q, prob.w, prob.lam, res.u, prob.free).residual < 1e-6
