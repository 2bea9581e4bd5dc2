"""The large-region method (lqh.solvers.interior): interior point on a window, exact polish.

The method is forced on small meshes (its threshold set to 0) so that an
independent reference (Clarabel on the whole mesh) is affordable; every case
checks that the method itself produced the certified field (not the
active-set method the local solver falls back to).
"""
import numpy as np
import pytest

from lqh.core.energy import kkt_certificate, kkt_residual, objective
from lqh.core.fields import LocalizedField
from lqh.core.shapes import grid, icosphere
from lqh.solvers import base, interior
from lqh.solvers.local import lam_for_radius

from reference import assert_matches_reference


@pytest.fixture
def forced(monkeypatch):
    """The method for every cold solve; yields the list of its results (one per call)."""
    calls = []
    real = interior.solve_cold

    def spy(*args, **kwargs):
        r = real(*args, **kwargs)
        calls.append(r)
        return r

    monkeypatch.setattr(interior, "solve_cold", spy)
    monkeypatch.setattr(interior.SETTINGS, "min_guess", 0)
    monkeypatch.setattr(interior.SETTINGS, "max_guess_share", 1.0)      # forced, whatever the guess covers
    return calls


def _check(field, handles, values, lam, calls, fixed=None):
    res = field.solve(handles, values, lam, fixed=fixed)
    assert calls and calls[-1].status == "solved", "the large-region method did not certify"
    assert res.status == "solved" and res.solver == "local"
    prob = field.problem(handles, values, lam, fixed=fixed)
    assert kkt_residual(prob.Q, prob.w, prob.lam, res.u, prob.free) <= prob.tol
    assert_matches_reference(prob, res.u)
    return res


def _lam(field, handle, p, fraction):
    E = field.E
    return lam_for_radius(E, handle, p, np.sqrt(fraction * E.area / np.pi))


@pytest.mark.parametrize("energy", ["biharmonic", "harmonic"])
@pytest.mark.parametrize("disc", ["consistent", "paper"])
def test_matches_clarabel_both_energies_and_discretizations(forced, energy, disc):
    V, F = icosphere(3)
    field = LocalizedField(V, F, energy, disc)
    lam = _lam(field, 0, 1.0, 0.3)
    res = _check(field, [0], [1.0], lam, forced)
    assert 0 < res.support.size < len(V)
    assert forced[-1].ipm_iterations > 0


def test_mixed_sign_handles_and_fixed_vertices(forced):
    V, F = icosphere(4)
    field = LocalizedField(V, F)
    far = int(np.argmin(V @ V[0]))
    lam = _lam(field, 0, 1.0, 0.15)
    res = _check(field, [0, far, 5], [1.0, -0.7, 0.4], lam, forced, fixed=[100, 200])
    assert (res.u > 0).any() and (res.u < 0).any()
    assert res.u[100] == 0 and res.u[200] == 0


def test_boundaries_and_several_components(forced):
    V1, F1 = grid(30, 30)                                    # one boundary loop
    V2, F2 = icosphere(3)
    V = np.vstack([V1, V2 + [3.0, 0, 0]])
    F = np.vstack([F1, F2 + len(V1)])
    field = LocalizedField(V, F)
    corner_side = int(np.argmin(np.linalg.norm(V[:len(V1)] - [0.1, 0.5, 0], axis=1)))
    lam = _lam(field, corner_side, 1.0, 0.1)
    res = _check(field, [corner_side, len(V1)], [1.0, -0.5], lam, forced)
    assert np.any(res.u[:len(V1)] != 0) and np.any(res.u[len(V1):] != 0)


def _spy_starts(monkeypatch):
    """A list that gets each interior-point run's ``start`` (None: Mehrotra's point)."""
    starts = []
    real_ipm = interior.interior_point

    def spy(*args, **kwargs):
        starts.append(kwargs.get("start"))
        return real_ipm(*args, **kwargs)
    monkeypatch.setattr(interior, "interior_point", spy)
    return starts


def _too_small(monkeypatch):
    """A field whose guess is far too small (window 1.0x of it): the support reaches the window's edge."""
    monkeypatch.setattr(interior.SETTINGS, "window_size", 1.0)
    monkeypatch.setattr(interior.SETTINGS, "margin", 1)
    V, F = icosphere(4)
    field = LocalizedField(V, F)
    lam = _lam(field, 0, 1.0, 0.2)
    monkeypatch.setattr(field.backend("local"), "guess_shrink", 0.3)
    return field, lam


@pytest.mark.parametrize("carry_growth", [0.0, np.inf])
def test_a_window_too_small_is_regrown(carry_growth, forced, monkeypatch):
    """The window grows around the support and the field still matches the reference. A grown window
    goes on from the last one's checkpoint only when the edge polish added at most ``carry_growth`` of
    new vertices: never at 0, always at inf."""
    field, lam = _too_small(monkeypatch)
    monkeypatch.setattr(interior.SETTINGS, "carry_growth", carry_growth)
    starts = _spy_starts(monkeypatch)
    _check(field, [0], [1.0], lam, forced)
    assert len(forced[-1].windows) > 1
    assert starts[0] is None
    if carry_growth == 0:
        assert all(s is None for s in starts)
    else:
        assert starts[1] is not None


def test_a_carried_start_that_does_not_converge_starts_afresh(forced, monkeypatch):
    """A grown window's carried run that does not converge within its budget (forced: two iterations)
    is followed by a fresh one on the same window, and the field still matches the reference."""
    field, lam = _too_small(monkeypatch)
    monkeypatch.setattr(interior.SETTINGS, "carry_growth", np.inf)
    runs = []
    real_ipm = interior.interior_point

    def short(Qw, q, lw, max_iter, *args, **kwargs):
        carried = kwargs.get("start") is not None
        run = real_ipm(Qw, q, lw, 2 if carried else max_iter, *args, **kwargs)
        runs.append((Qw.shape[0], carried, run.converged))
        return run

    monkeypatch.setattr(interior, "interior_point", short)
    _check(field, [0], [1.0], lam, forced)
    carried = [i for i, r in enumerate(runs) if r[1]]
    assert carried
    for i in carried:
        assert not runs[i][2]
        assert runs[i + 1][0] == runs[i][0] and not runs[i + 1][1] and runs[i + 1][2]


def test_an_iterate_carried_to_a_larger_window_keeps_its_values_and_centres_the_new_vertices():
    a, b, za, zb = (np.array(v, dtype=float) for v in ([1.0, 2.0, 3.0], [0.5, 0.1, 0.2], [0.1, 0.2, 0.3], [4.0, 5.0, 6.0]))
    it = interior.Iterate(a, b, za, zb)
    assert it.mu == pytest.approx((a @ za + b @ zb) / 6)
    lw = np.array([7.0, 8.0, 9.0, 10.0])
    out = it.on(np.array([2, 5, 9]), np.array([1, 2, 9, 11]), lw)
    np.testing.assert_array_equal(out.a[[1, 2]], a[[0, 2]])
    np.testing.assert_array_equal(out.zb[[1, 2]], zb[[0, 2]])
    for j in (0, 3):                               # new vertices: at zero, multipliers lw, a za = b zb = mu
        assert out.a[j] == out.b[j] and out.za[j] == out.zb[j] == lw[j]
        assert out.a[j] * out.za[j] == pytest.approx(it.mu)


def test_without_cholmod_the_other_factors_serve(forced, monkeypatch):
    monkeypatch.setattr(base, "_CVX", [None])
    assert not interior.available()
    V, F = icosphere(3)
    field = LocalizedField(V, F)
    _check(field, [0], [1.0], _lam(field, 0, 1.0, 0.3), forced)


def test_a_failed_polish_hands_over_to_the_active_set_method(forced, monkeypatch):
    monkeypatch.setattr(interior.SETTINGS, "polish_iter", 0)
    V, F = icosphere(3)
    field = LocalizedField(V, F)
    lam = _lam(field, 0, 1.0, 0.3)
    res = field.solve([0], [1.0], lam)
    assert forced and forced[-1].status != "solved"
    assert res.status == "solved" and res.solver == "local"
    assert_matches_reference(field.problem([0], [1.0], lam), res.u)


def test_deterministic_counts(forced):
    V, F = icosphere(4)
    field = LocalizedField(V, F)
    lam = _lam(field, 0, 1.0, 0.2)
    a = LocalizedField(V, F, E=field.E).solve([0], [1.0], lam)
    b = LocalizedField(V, F, E=field.E).solve([0], [1.0], lam)
    assert np.array_equal(a.u, b.u) and a.iterations == b.iterations and a.factorizations == b.factorizations


def test_cancel_stops_the_solve(forced):
    from lqh.errors import Cancelled
    V, F = icosphere(3)
    field = LocalizedField(V, F)
    field.should_stop = lambda: True
    with pytest.raises(Cancelled):
        field.solve([0], [1.0], _lam(field, 0, 1.0, 0.3))


def test_threshold_leaves_small_supports_to_the_active_set_method(monkeypatch):
    calls = []
    monkeypatch.setattr(interior, "solve_cold", lambda *a, **k: calls.append(1))
    V, F = icosphere(4)
    field = LocalizedField(V, F)
    res = field.solve([0], [1.0], _lam(field, 0, 1.0, 0.05))
    assert res.status == "solved" and not calls


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.14, 0.3])
def test_large_support_matches_the_active_set_method(fraction):
    """40k icosphere, supports of ~6k and ~13k: the method (default threshold) against the
    active-set method on the same problem: same support, objective to 1e-9, both certified."""
    V, F = icosphere(6)
    field = LocalizedField(V, F)
    lam = _lam(field, 0, 0.3, fraction)
    calls = []
    real = interior.solve_cold

    def spy(*a, **k):
        r = real(*a, **k)
        calls.append(r)
        return r

    mp = pytest.MonkeyPatch()
    mp.setattr(interior, "solve_cold", spy)
    try:
        res = field.solve([0], [0.3], lam)
    finally:
        mp.undo()
    assert calls and calls[-1].status == "solved"
    mp.setattr(interior.SETTINGS, "min_guess", 10 ** 9)
    try:
        ref = LocalizedField(V, F, E=field.E).solve([0], [0.3], lam)
    finally:
        mp.undo()
    prob = field.problem([0], [0.3], lam)
    for r in (res, ref):
        assert r.status == "solved"
        assert kkt_residual(prob.Q, prob.w, prob.lam, r.u, prob.free) <= prob.tol
    np.testing.assert_array_equal(res.support, ref.support)
    o1, o2 = objective(prob.Q, prob.w, lam, res.u), objective(prob.Q, prob.w, lam, ref.u)
    assert abs(o1 - o2) <= 1e-9 * abs(o2)


def test_converged_short_of_tol_is_reported_with_its_residual(forced, monkeypatch):
    """A tol below double precision's reach, and no rounding floor to allow for it (the floor would
    certify this field; docs/method.md §3): the polish converges (support and signs settled) but
    cannot certify; the backend reports that field as inaccurate with its residual, as the
    active-set method does, without running the active-set method on top."""
    from lqh.solvers import interior
    from lqh.solvers.local import LocalBackend
    monkeypatch.setattr(interior, "rounding_gamma", lambda k: np.zeros(len(k)))
    runs = []
    real_run = LocalBackend._run
    monkeypatch.setattr(LocalBackend, "_run", lambda self, *a, **k: runs.append(1) or real_run(self, *a, **k))
    V, F = icosphere(3)
    field = LocalizedField(V, F)
    lam = _lam(field, 0, 1.0, 0.3)
    prob = field.problem([0], [1.0], lam, tol=1e-17)
    out = field.backend("local").solve(prob)
    assert forced[-1].converged and forced[-1].status == "inaccurate" and not runs
    assert out.status == "inaccurate" and out.kkt is not None and out.kkt > 1e-17
    ref = field.solve([0], [1.0], lam)                      # the same support at the default tol
    np.testing.assert_array_equal(out.support, ref.support)


def test_a_warm_solve_from_a_large_support_solves_cold():
    """From a support of LocalSettings.warm_max_support vertices or more, a lam change is solved cold (the
    large-region method) instead of following the path from the last optimum, which measured several
    times a cold solve there: the field is bit for bit a fresh cold solve's, and certified."""
    from lqh.solvers.settings import LocalSettings
    V, F = icosphere(6)
    warm = LocalizedField(V, F)
    lam = lam_for_radius(warm.E, 0, 1.0, 0.8)
    first = warm.solve([0], [1.0], lam)
    assert len(first.support) >= LocalSettings().warm_max_support
    again = warm.solve([0], [1.0], lam * 1.1)
    cold = LocalizedField(V, F, E=warm.E).solve([0], [1.0], lam * 1.1)
    assert again.status == cold.status == "solved"
    np.testing.assert_array_equal(again.u, cold.u)
    assert again.iterations == cold.iterations


@pytest.mark.parametrize("lam", [1.0, 0.1])
def test_a_guess_covering_most_of_the_mesh_is_solved_by_the_active_set_method(lam):
    """The camel head, biharmonic, consistent: at lam 1 and 0.1 the support is the whole mesh. A window
    would be the mesh; from the guess PDAS takes one step, where the interior point and its polish take
    seven factorisations."""
    from conftest import shared_mesh
    import lqh
    m = lqh.read_mesh(shared_mesh("camelhead.off"))
    res = LocalizedField(m.V, m.F).solve([0], [1.0], lam)
    assert res.status == "solved" and res.iterations <= 3, (res.status, res.iterations)
    assert len(res.support) == len(m.V)


def test_a_guess_covering_most_of_the_mesh_that_overshoots_the_support():
    """The horse (48,485 vertices) at a lam where the scaling-law guess covers over 90% of the free
    vertices, yet the support is about two thirds of the mesh (found through `lqh deform horse.ply
    --radius 0.5`): the active-set method's few steps from the guess do not settle it, the interior
    point on the whole mesh does. Before, the active-set method ran 1,116 iterations to an
    uncertified field. Checked by the whole-mesh certificate, recomputed here."""
    from conftest import shared_mesh
    from lqh.core.energy import kkt_certificate
    import lqh
    m = lqh.read_mesh(shared_mesh("horse.ply"))
    field = LocalizedField(m.V, m.F)
    lam = 471.95486691802387
    backend = field.backend("local")
    prob = field.problem([100], [1.0], lam)
    backend._bind(prob)
    guess, _ = backend._guess(prob)
    assert len(guess) > interior.SETTINGS.max_guess_share * len(prob.free)
    res = field.solve([100], [1.0], lam)
    assert res.status == "solved" and res.solver == "local", res.message
    assert 0.5 * len(m.V) < len(res.support) < 0.8 * len(m.V)
    assert res.iterations < 60
    cert = kkt_certificate(prob.Q, prob.w, prob.lam, res.u, prob.free)
    assert cert.certifies(prob.tol)


def test_a_re_solve_of_a_large_region_grows_its_window_from_the_last_support(forced, monkeypatch):
    """A large region re-solved at lam +10%, back, p +5% and lam -10%: each cold solve of the method
    is seeded by the last optimum's support (its window holds that support, and is grown by the
    scaling law's area ratio when the region grows), and each field matches the reference."""
    seen = []
    real = interior.solve_cold

    def spy(*args, **kwargs):
        seen.append(kwargs.get("previous"))
        return real(*args, **kwargs)

    monkeypatch.setattr(interior, "solve_cold", spy)
    V, F = icosphere(4)
    field = LocalizedField(V, F)
    backend = field.backend("local")
    monkeypatch.setattr(backend.settings, "warm_max_support", 0)     # every re-solve of this region cold
    lam = _lam(field, 0, 1.0, 0.3)
    last = field.solve([0], [1.0], lam)
    assert seen == [None]                                   # the first solve: the scaling-law guess
    for p, lam_k, grows in ((1.0, 1.1 * lam, False), (1.0, lam, True), (1.05, lam, True), (1.05, lam / 1.1, True)):
        prob = field.problem([0], [p], lam_k)
        res = field.solve([0], [p], lam_k)
        assert res.status == "solved"
        assert_matches_reference(prob, res.u)
        previous = seen[-1]
        assert previous is not None
        np.testing.assert_array_equal(previous[0], np.setdiff1d(last.support, [0]))
        assert (previous[1] > 1.0) == grows
        first = forced[-1].windows[0]
        assert first >= len(previous[0])
        last = res
    # a region shrinking below previous_min_growth of its area: the guess's window again
    field.solve([0], [1.05], 4 * lam)
    assert seen[-1] is None


@pytest.mark.parametrize("disc", ["consistent", "paper"])
def test_the_interior_points_signs_hold_when_the_values_dwarf_lam_w(disc):
    """At lam 1e-9, with handles +1 and -1 at opposite poles, the support is the whole sphere and
    the values dwarf lam w by ~1e13 in the method's scaled variables. The interior point's sign test compares each value with its
    multiplier in units that balance the two, so its signs are those of the certified optimum (the
    active-set method's) wherever that is not faint. Compared raw, as before, every vertex came out
    zero."""
    V, F = icosphere(4)
    field = LocalizedField(V, F, "biharmonic", disc)
    lam, handles, values = 1e-9, [0, int(np.argmin(V @ V[0]))], [1.0, -1.0]
    ref = field.solve(handles, values, lam)
    prob = field.problem(handles, values, lam)
    assert ref.status == "solved"
    assert kkt_certificate(prob.Q, prob.w, lam, ref.u, prob.free).certifies(prob.tol)
    free = prob.free
    Qff = prob.Q[free][:, free].tocsr()
    uC = np.zeros(prob.n)
    uC[prob.C] = prob.p
    run = interior.interior_point(Qff, 2.0 * (prob.Q @ uC)[free], lam * prob.w[free], 60)
    u = ref.u[free]
    clear = np.abs(u) > 1e-3 * np.abs(u).max()
    assert clear.sum() > 0.9 * len(free) and (u[clear] > 0).any() and (u[clear] < 0).any()
    np.testing.assert_array_equal(run.signs[clear], np.sign(u[clear]))


def test_the_polish_breaks_a_cycle_of_a_few_changes(monkeypatch):
    """A four-unknown problem on which undamped PDAS from the empty support cycles (found by a random
    search): the polish halves its changes, down to one, once a state repeats, and certifies the
    optimum, checked against every sign pattern's minimiser."""
    Q4 = np.array([[7.494818840293332, 3.7855478165304994, 2.5067514155234414, -2.438859049152241],
                   [3.7855478165304994, 4.642378935915506, 0.3678990904672795, -4.165587946685438],
                   [2.5067514155234414, 0.3678990904672795, 2.6325905054047167, 1.49952221449679],
                   [-2.438859049152241, -4.165587946685438, 1.49952221449679, 5.327597252191557]])
    q = np.array([2.123308272319595, -8.166371549175278, 0.4150681188965364, 6.4931609390425225])
    lw = np.array([0.7093337571039768, 0.5018684888788331, 0.6828462093606521, 0.9497349825755516])
    # vertex 4 is the handle, p = 1: its column carries q (the linear term is 2 Q_fC p)
    Q = np.zeros((5, 5))
    Q[:4, :4] = Q4
    Q[:4, 4] = Q[4, :4] = q / 2
    Q[4, 4] = 100.0
    import scipy.sparse as sp
    from lqh.solvers.base import Problem
    w = np.append(lw, 1.0)
    prob = Problem(Q=sp.csr_matrix(Q), w=w, lam=1.0, C=np.array([4]), p=np.array([1.0]),
                   free=np.arange(4), tol=1e-9, key=(4,))
    best = None
    for signs in np.array(np.meshgrid(*[[-1, 0, 1]] * 4)).T.reshape(-1, 4):
        S = np.flatnonzero(signs)
        u = np.zeros(5)
        u[4] = 1.0
        u[S] = np.linalg.solve(Q4[np.ix_(S, S)], -0.5 * (q[S] + lw[S] * signs[S])) if len(S) else []
        if np.all(np.sign(u[S]) == signs[S]):
            f = objective(prob.Q, w, 1.0, u)
            best = (f, u) if best is None or f < best[0] else best
    pm = np.full(5, -1, dtype=np.int64)
    is_free = np.array([True] * 4 + [False])
    res = interior.polish(prob, np.zeros(0, dtype=np.int64), np.zeros(0), is_free, pm, np.array([4]),
                          interior.SETTINGS, interior.LargeResult(np.zeros(0, dtype=np.int64), np.zeros(0)))
    assert res.status == "solved"
    u = np.zeros(5)
    u[4] = 1.0
    u[res.S] = res.x
    assert kkt_residual(prob.Q, w, 1.0, u, prob.free) <= 1e-9
    np.testing.assert_allclose(u, best[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("lam", [1.0, 0.1])
def test_the_method_on_a_whole_mesh_support_of_a_real_scan(forced, monkeypatch, lam):
    """The camel head at lam 1 and 0.1, the interior point forced on the whole mesh (the support is
    all 11,381 vertices): certified by the whole-mesh certificate, recomputed here, in a few
    factorisations, with the objective of the active-set method's solve from the guess. Before the
    sign test weighed the two ratios, the interior point called most vertices zero and the polish
    went out of its budget."""
    from conftest import shared_mesh
    import lqh
    m = lqh.read_mesh(shared_mesh("camelhead.off"))
    field = LocalizedField(m.V, m.F)
    res = field.solve([0], [1.0], lam)
    assert forced and forced[-1].status == "solved" and forced[-1].ipm_iterations > 0
    assert res.status == "solved" and res.factorizations <= 12 and len(res.support) == len(m.V)
    prob = field.problem([0], [1.0], lam)
    assert kkt_certificate(prob.Q, prob.w, lam, res.u, prob.free).certifies(prob.tol)
    forced.clear()
    monkeypatch.setattr(interior.SETTINGS, "max_guess_share", 0.9)     # the default route: one PDAS step from the guess
    ref = LocalizedField(m.V, m.F, E=field.E).solve([0], [1.0], lam)
    assert ref.status == "solved" and not forced
    o1, o2 = objective(prob.Q, prob.w, lam, res.u), objective(prob.Q, prob.w, lam, ref.u)
    assert abs(o1 - o2) <= 1e-9 * abs(o2)


@pytest.mark.slow
def test_a_region_of_most_of_a_refined_scan_is_certified():
    """The horse refined once by libigl's upsample (193,934 vertices) at lam 111, radius ~0.5: the
    support is all but one free vertex. Certified (whole-mesh certificate, recomputed here). Before
    the sign test weighed the two ratios, this solve failed after ~65 s."""
    import igl
    from conftest import shared_mesh
    import lqh
    m = lqh.read_mesh(shared_mesh("horse.ply"))
    V, F = igl.upsample(m.V, m.F)
    field = LocalizedField(V, F)
    from lqh.bench.solver import pick_handle
    h = pick_handle(V)
    res = field.solve([h], [1.0], 111.0)
    assert res.status == "solved" and len(res.support) > 0.99 * len(V), res.message
    prob = field.problem([h], [1.0], 111.0)
    assert kkt_certificate(prob.Q, prob.w, prob.lam, res.u, prob.free).certifies(prob.tol)


def test_a_deeply_cut_window_of_a_rotated_patch_starts_its_grown_window_afresh(monkeypatch):
    """The scalar field of a rotated patch's displacement lengths (values from 0.015 to 1 on 50
    vertices of icosphere(5)): its first window cuts the 7.6k-vertex support deeply (the edge polish
    adds 6% of new vertices), so the grown window starts from Mehrotra's point. Certified in 41
    factorisations; carried from the checkpoint anyway (``carry_growth`` inf) the grown window's
    interior point does not converge, restarts, and the solve takes 59 (85 without that restart)."""
    from lqh.bench.rotate import handle_patch
    from lqh.deform.deformer import rotation_matrix
    from lqh.core.energy import kkt_certificate
    V, F = icosphere(5)
    H = handle_patch(V, 50)
    c = V[H].mean(axis=0)
    p = np.linalg.norm((V[H] - c) @ (rotation_matrix([0, 0, 1], 0.2) - np.eye(3)).T, axis=1)
    p /= p.max()
    assert p.min() < 0.1
    starts = _spy_starts(monkeypatch)
    field = LocalizedField(V, F)
    res = field.solve(H, p, 4.64e3)
    assert res.status == "solved" and res.support.size > 7000
    assert len(starts) == 2 and starts[1] is None
    assert res.factorizations <= 50
    prob = field.problem(H, p, 4.64e3)
    assert kkt_certificate(prob.Q, prob.w, prob.lam, res.u, prob.free).certifies(1e-6)
