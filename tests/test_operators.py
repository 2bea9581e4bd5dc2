import igl
import numpy as np
import pytest

import lqh
from lqh.core.operators import cotangent_laplacian, mass_matrix


def perturbed_grid(nx=12, ny=9, seed=0):
    V, F = lqh.grid(nx, ny, 2.0, 1.5)
    rng = np.random.default_rng(seed)
    interior = (V[:, 0] > 0) & (V[:, 0] < 2) & (V[:, 1] > 0) & (V[:, 1] < 1.5)
    V[interior, :2] += rng.uniform(-0.04, 0.04, (interior.sum(), 2))
    return V, F


MESHES = {
    "icosphere": lambda: lqh.icosphere(2),
    "grid": perturbed_grid,
    "bumpy": lambda: (lambda V, F: (V * (1 + 0.1 * np.sin(5 * V[:, :1])), F))(*lqh.icosphere(3)),
}


@pytest.mark.parametrize("name", MESHES)
def test_laplacian_symmetric_psd_zero_rows(name):
    V, F = MESHES[name]()
    L = cotangent_laplacian(V, F)
    assert abs(L - L.T).max() == 0
    np.testing.assert_allclose(np.asarray(L.sum(axis=1)).ravel(), 0, atol=1e-12 * abs(L).max())
    eig = np.linalg.eigvalsh(L.toarray())
    assert eig.min() > -1e-10 * eig.max()


@pytest.mark.parametrize("name", MESHES)
def test_operators_match_libigl(name):
    V, F = MESHES[name]()
    L = cotangent_laplacian(V, F)
    Li = igl.cotmatrix(V, F)
    assert abs(L + Li).max() <= 1e-12 * abs(L).max()       # same up to sign
    m = mass_matrix(V, F).diagonal()
    mi = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    np.testing.assert_allclose(m, mi, rtol=1e-12)
    assert np.isclose(m.sum(), lqh.core.operators.face_areas(V, F).sum())


def test_linear_precision_on_planar_meshes(rng):
    V, F = perturbed_grid()
    L = cotangent_laplacian(V, F)
    interior = (V[:, 0] > 1e-9) & (V[:, 0] < 2 - 1e-9) & (V[:, 1] > 1e-9) & (V[:, 1] < 1.5 - 1e-9)
    for _ in range(3):
        a = rng.normal(size=3)
        f = a[0] * V[:, 0] + a[1] * V[:, 1] + a[2]
        np.testing.assert_allclose((L @ f)[interior], 0, atol=1e-12)


def test_two_column_vertices_are_planar():
    V, F = perturbed_grid()
    L2 = cotangent_laplacian(V[:, :2], F)
    L3 = cotangent_laplacian(V, F)
    assert abs(L2 - L3).max() == 0
