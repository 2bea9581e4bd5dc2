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
