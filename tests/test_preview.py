"""The coarse-proxy preview of a deformation (lqh.deform.preview) against the exact deformation."""
import numpy as np
import pytest

import lqh
from lqh.deform import Deformer
from lqh.deform.preview import CoarseProxy

OFFSET = [[0.0, 0.05, 0.02]]


@pytest.fixture(scope="module")
def sphere10k():
    V, F = lqh.icosphere(5)
    return V, F, CoarseProxy(V, F)


def test_a_small_mesh_is_its_own_proxy_and_previews_the_exact_field():
    V, F = lqh.icosphere(3)
    proxy = CoarseProxy(V, F)
    assert proxy.n_proxy == len(V)
    exact = Deformer(V, F).set_handles([[0]]).deform(offsets=OFFSET, lam=3e3)
    pv = proxy.deform([[0]], OFFSET, lam=3e3)
    np.testing.assert_allclose(pv.U, exact.U, atol=1e-12)


@pytest.mark.parametrize("discretization", ["consistent", "paper"])
def test_the_preview_is_close_to_the_exact_deformation(sphere10k, discretization):
    """A region of ~2.6k vertices (about 700 of the proxy's): at the exact solve's lam, the prolonged proxy
    field is within 20% (relative L2) of the exact one, moves the handle exactly, and covers nearly all of
    the exact region. (Smaller regions span too few proxy vertices to be previewed well; their exact
    solves are fast enough to need no preview.)"""
    V, F, proxy = sphere10k
    assert 2000 <= proxy.n_proxy <= 3000
    exact = Deformer(V, F, discretization=discretization).set_handles([[0]]).deform(offsets=OFFSET, radius=0.3)
    assert exact.status == "solved" and len(exact.support) > 2000
    pv = proxy.deform([[0]], OFFSET, lam=exact.lam, discretization=discretization)
    err = np.linalg.norm(pv.U - exact.U) / np.linalg.norm(exact.U)
    assert err < 0.2, err
    np.testing.assert_allclose(pv.U[0], OFFSET[0], atol=1e-15)
    moved = np.flatnonzero(np.linalg.norm(pv.U, axis=1) > 0)
    assert np.isin(exact.support, moved).mean() > 0.9


def test_the_paper_discretizations_lam_is_carried_to_the_proxys_resolution(sphere10k):
    """The paper energy's lam counts vertices: at the full mesh's lam unchanged the proxy's region is many
    much too big; at the mapped lam its extent is within 15% of the exact one."""
    V, F, proxy = sphere10k
    d = Deformer(V, F, discretization="paper").set_handles([[0]])
    exact = d.deform(offsets=OFFSET, radius=0.3)
    mapped = proxy.deform([[0]], OFFSET, lam=exact.lam, discretization="paper")

    def extent(U):
        moved = np.linalg.norm(U, axis=1) > 1e-6 * np.abs(OFFSET).max()
        return np.linalg.norm(V[moved] - V[0], axis=1).max()
    assert abs(extent(mapped.U) / extent(exact.U) - 1) < 0.15
    Vc, Fc = proxy.Vc, proxy.Fc
    unmapped = Deformer(Vc, Fc, discretization="paper").set_handles([[int(proxy._map([0])[0])]])
    un = unmapped.deform(offsets=OFFSET, lam=exact.lam)
    ext_un = np.linalg.norm(Vc[un.support] - V[0], axis=1).max()
    assert ext_un > 1.5 * extent(exact.U)          # (16x too small a lam: twice the radius, capped by the sphere)


def test_handle_groups_rotations_and_fixed_vertices_map_to_the_proxy(sphere10k):
    V, F, proxy = sphere10k
    g0 = np.flatnonzero(np.linalg.norm(V - V[0], axis=1) < 0.05)
    far = int(np.argmin(np.linalg.norm(V - V[0] * [-1, 1, 1], axis=1) + np.abs(V[:, 2])))
    g1 = np.flatnonzero(np.linalg.norm(V - V[far], axis=1) < 0.05)
    fixed = np.flatnonzero(np.linalg.norm(V + V[0], axis=1) < 0.5)           # around the antipode of g0
    R = lqh.rotation_matrix([0, 0, 1], 10)
    pv = proxy.deform([g0, g1], [[0.0, 0.0, 0.05], [0.02, 0.0, 0.0]], rotations=[R, None], fixed=fixed, lam=3e4)
    c = V[g0].mean(axis=0)
    np.testing.assert_allclose(pv.V[g0], (V[g0] - c) @ R.T + c + [0.0, 0.0, 0.05], atol=1e-12)
    np.testing.assert_allclose(pv.U[g1], np.tile([0.02, 0.0, 0.0], (len(g1), 1)), atol=1e-15)
    assert np.abs(pv.U[fixed]).max() < 1e-3 * 0.05


# -- radius control on the proxy, and whether to preview -------------------------------------------
def fresh(sphere):
    """A proxy of the sphere that has answered nothing yet (the fixture's own proxy is shared)."""
    V, F, proxy = sphere
    return CoarseProxy(V, F, parts=(proxy.Vc, proxy.Fc, proxy.P))


def diagonal(V):
    return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))


def proxy_extent(proxy, h, lam):
    """The extent on the proxy mesh of the field at ``lam``, by a solve of its own: a Deformer with the
    default settings on the proxy's vertices and faces, measured from the proxy vertex nearest to ``h``."""
    from scipy.spatial import cKDTree
    c = int(cKDTree(proxy.Vc).query(proxy.V[h])[1])
    res = Deformer(proxy.Vc, proxy.Fc).set_handles([[c]]).deform(offsets=OFFSET, lam=lam)
    assert res.status == "solved"
    return float(np.linalg.norm(proxy.Vc[res.support] - proxy.Vc[c], axis=1).max())


def test_the_next_radius_trial_interpolates_the_pairs_in_log_log():
    """On an exact power law (the scaling law, extent - r_h = c t^(-1/k)) the log-log interpolation between
    pairs on either side of R, and the law's step from pairs on one side, both land on R's t."""
    from lqh.deform.preview import RADIUS_TOL, next_from_pairs
    k, r_h, c = 4.0, 0.01, 2.0

    def ext(t):
        return r_h + c * t ** (-1.0 / k)
    R = ext(100.0)
    pairs = [(10.0, ext(10.0)), (1e3, ext(1e3)), (3e4, ext(3e4))]
    assert next_from_pairs(pairs, [], R, r_h, k) == pytest.approx(100.0, rel=1e-12)
    assert next_from_pairs([], pairs[1:], R, r_h, k) == pytest.approx(100.0, rel=1e-12)     # one side only
    assert next_from_pairs(pairs[:1], [], R, r_h, 2 * k) == pytest.approx(10.0 * (10.0 ** 2), rel=1e-12)
    # a radius answered before (within the tolerance) starts from its answer, but only at the start
    near = (55.0, R * (1 + 0.5 * RADIUS_TOL))
    assert next_from_pairs(pairs + [near], [], R, r_h, k) == 55.0
    assert next_from_pairs(pairs + [near], [(60.0, ext(60.0))], R, r_h, k) != 55.0
    # nothing to go on: the search's own step
    assert next_from_pairs([], [], R, r_h, k) is None
    assert next_from_pairs(pairs, [(5.0, r_h)], R, r_h, k) is None       # the last trial moved the handles only


def test_a_radius_change_on_known_handles_costs_one_proxy_solve_within_the_tolerance(sphere10k):
    from lqh.deform.preview import RADIUS_TOL
    V, F, _ = sphere10k
    proxy, diag = fresh(sphere10k), diagonal(V)
    for r in (0.2, 0.4):
        proxy.deform([[0]], OFFSET, radius=r)
    first = {}
    for r in (0.3, 0.25, 0.35, 0.3):                  # each between two radii answered before
        pv = proxy.deform([[0]], OFFSET, radius=r)
        assert pv.solves == 1, (r, pv.solves)
        assert abs(proxy_extent(proxy, 0, pv.lam) / diag - r) <= RADIUS_TOL * r
        if r in first:                                # a radius answered before: the same preview
            np.testing.assert_array_equal(pv.U, first[r])
        first[r] = pv.U


def test_the_prediction_decides_a_small_and_a_large_region(sphere10k):
    """The predicted support (the full-mesh vertices the prolonged proxy field moves) against the exact
    solve's support: on the same side of the threshold, and within 25% for the large region."""
    from lqh.deform.preview import wants_preview
    V, F, _ = sphere10k
    proxy, threshold = fresh(sphere10k), 1000
    pv = {}
    for r, large in ((0.05, False), (0.3, True)):
        pv[large] = proxy.deform([[0]], OFFSET, radius=r)
        exact = Deformer(V, F).set_handles([[0]]).deform(offsets=OFFSET, radius=r)
        assert exact.status == "solved" and (len(exact.support) >= threshold) == large
        assert wants_preview(None, pv[large], threshold) == large
    assert abs(pv[True].predicted_support / len(exact.support) - 1) < 0.25
    # the last exact solve's support decides when there was one; 0 (nothing had moved) says nothing
    assert wants_preview(5000, pv[False], threshold) and not wants_preview(10, pv[True], threshold)
    assert wants_preview(0, pv[True], threshold) and not wants_preview(0, pv[False], threshold)
    assert not wants_preview(None, None, threshold)


def test_the_same_requests_give_the_same_previews(sphere10k):
    """Two proxies answer the same sequence (clicks, drags, radius changes, a lam, a rotation, fixed
    vertices, another handle set and back) with the same bits and the same number of solves."""
    V, F, _ = sphere10k
    R = lqh.rotation_matrix([0, 0, 1], 0.3)
    g = [int(i) for i in np.flatnonzero(np.linalg.norm(V - V[0], axis=1) < 0.08)]
    far = [int(np.argmin(V[:, 2]))]
    seq = [dict(groups=[[0]], offsets=[[0.0, 0.0, 0.0]], radius=0.3),
           dict(groups=[[0]], offsets=OFFSET, radius=0.3),
           dict(groups=[[0]], offsets=[[0.0, 0.06, 0.02]], radius=0.3),
           dict(groups=[[0]], offsets=[[0.0, 0.06, 0.02]], radius=0.45),
           dict(groups=[[0]], offsets=[[0.0, 0.06, 0.02]], radius=0.2),
           dict(groups=[g], offsets=OFFSET, rotations=[R], radius=0.3),
           dict(groups=[[7]], offsets=OFFSET, fixed=far, radius=0.25),
           dict(groups=[[0]], offsets=OFFSET, lam=3e3),
           dict(groups=[[0]], offsets=[[0.0, 0.06, 0.02]], radius=0.35)]
    a, b = fresh(sphere10k), fresh(sphere10k)
    for req in seq:
        pa, pb = a.deform(**req), b.deform(**req)
        np.testing.assert_array_equal(pa.U, pb.U)
        assert (pa.solves, pa.lam, pa.predicted_support) == (pb.solves, pb.lam, pb.predicted_support)


def test_a_click_shows_nothing_and_readies_its_first_drag(sphere10k):
    """Handles picked but not dragged: nothing moves in the preview, nothing to preview, and the proxy's
    radius control has found the lam of the coming drag: the drag step makes no solve, and shows what a
    proxy that had seen no click shows."""
    from lqh.deform.preview import wants_preview
    proxy = fresh(sphere10k)
    click = proxy.deform([[0]], [[0.0, 0.0, 0.0]], radius=0.3)
    assert not np.any(click.U) and click.predicted_support == 0 and click.solves >= 1
    assert not wants_preview(None, click, 1)
    drag = proxy.deform([[0]], OFFSET, radius=0.3)
    assert drag.solves == 0 and drag.predicted_support > 0
    np.testing.assert_array_equal(drag.U, fresh(sphere10k).deform([[0]], OFFSET, radius=0.3).U)


def test_the_proxy_forgets_the_least_recently_used_handle_sets(sphere10k, monkeypatch):
    import lqh.deform.preview as preview
    monkeypatch.setattr(preview, "MAX_HANDLE_SETS", 2)
    proxy = fresh(sphere10k)
    for h in (0, 7, 0, 11):                 # 0 used again before 11 comes: 7 is the one forgotten
        proxy.deform([[h]], OFFSET, radius=0.3)
    assert proxy.deform([[0]], OFFSET, radius=0.35).solves == 1     # still known: one interpolated solve
    again, new = proxy.deform([[7]], OFFSET, radius=0.35), fresh(sphere10k).deform([[7]], OFFSET, radius=0.35)
    np.testing.assert_array_equal(again.U, new.U)                    # forgotten: as from a fresh proxy
    assert again.solves == new.solves
