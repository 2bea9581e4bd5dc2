"""Discrete operators on triangle meshes.

Sign convention: **the cotangent Laplacian here is positive semidefinite**,
``L_ii = sum_k w_ik`` and ``L_ij = -w_ij`` with ``w_ij = (cot a_ij + cot b_ij)/2``.
``igl.cotmatrix`` returns ``-L``.

Both operators are assembled with vectorised numpy: a few array passes over
the faces, no per-face Python loop.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lqh.core.geometry import face_areas as geometry_face_areas, normalized

__all__ = ["cotangent_laplacian", "mass_matrix", "laplacian_and_mass", "laplacian_and_unit_mass", "face_areas",
           "adjacency"]


def _corner_cotangents(V, F):
    """Cotangent of the angle at each corner, (m,3) (column k is the corner at F[:,k]), and twice
    the face areas, both computed on :func:`~lqh.core.geometry.normalized` coordinates.

    The cotangents are scale invariant; the areas are those of the mesh scaled
    to unit bounding-box diagonal (multiply by ``d**2`` for the mesh's own).
    Returns ``(cot, dblarea, d)``.
    """
    Vn, d = normalized(V)
    p = Vn[np.asarray(F, dtype=np.int64)]      # (m,3,3)
    # Edge opposite corner k goes from corner k+1 to corner k+2.
    e = [p[:, (k + 2) % 3] - p[:, (k + 1) % 3] for k in range(3)]
    dblarea = np.linalg.norm(np.cross(e[0], e[1]), axis=1)
    cot = np.empty((len(F), 3))
    for k in range(3):
        a = -e[(k + 2) % 3]                    # corner k -> corner k+1
        b = e[(k + 1) % 3]                     # corner k -> corner k+2
        cot[:, k] = np.einsum("ij,ij->i", a, b) / dblarea
    return cot, dblarea, d


def face_areas(V, F):
    """Triangle areas, (m,) float64, accurate at any coordinate scale (:func:`lqh.core.geometry.face_areas`)."""
    return geometry_face_areas(V, F)


def cotangent_laplacian(V, F):
    """Positive semidefinite cotangent Laplacian.

    Parameters
    ----------
    V : (n,3) or (n,2) float array
    F : (m,3) int array

    Returns
    -------
    L : (n,n) scipy.sparse.csr_matrix, symmetric, rows sum to zero.

    Examples
    --------
    >>> import igl, numpy as np
    >>> V, F = igl.icosahedron()
    >>> L = cotangent_laplacian(V, F)
    >>> bool(abs(L.sum(axis=1)).max() < 1e-12)
    True
    """
    V, F = _as_arrays(V, F)
    cot, _, _ = _corner_cotangents(V, F)
    return _laplacian_from_cot(F, cot, len(V))


def _as_arrays(V, F):
    V = np.asarray(V, dtype=np.float64)
    if V.shape[1] == 2:
        V = np.column_stack([V, np.zeros(len(V))])
    return V, np.asarray(F, dtype=np.int64)


def _laplacian_from_cot(F, cot, n):
    # The edge opposite corner k joins F[:,k+1] and F[:,k+2], weight cot/2.
    # (COO of one direction, W + W^T, then the diagonal: measured fastest of three assemblies at 1M vertices.)
    i = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    j = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    w = 0.5 * np.concatenate([cot[:, 0], cot[:, 1], cot[:, 2]])
    W = sp.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    W = W + W.T
    L = sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W
    L = L.tocsr()
    L.sum_duplicates()
    L.sort_indices()
    return L


def laplacian_and_mass(V, F):
    """``(cotangent_laplacian(V, F), mass_matrix(V, F))`` with the corner cotangents computed once."""
    L, m, d = laplacian_and_unit_mass(V, F)
    with np.errstate(over="ignore", under="ignore"):
        return L, sp.diags((m * d) * d)


def laplacian_and_unit_mass(V, F):
    """``(L, m, d)``: the cotangent Laplacian, the Voronoi masses of the mesh scaled to unit
    bounding-box diagonal, and that diagonal ``d`` (the mesh's own masses are ``m * d**2``).

    Every number here is of order one whatever the coordinates' scale, which
    is what the energies need: they depend on the masses only through ratios.
    """
    V, F = _as_arrays(V, F)
    cot, dblarea, d = _corner_cotangents(V, F)
    Vn, _ = normalized(V)
    m = _mass_from_cot(Vn, F, cot, dblarea)
    return _laplacian_from_cot(F, cot, len(V)), m, d


def mass_matrix(V, F):
    """Lumped Voronoi mass matrix, identical to ``igl.massmatrix(V, F, MASSMATRIX_TYPE_VORONOI)``.

    Mixed Voronoi areas (Meyer et al. 2003): for a non-obtuse triangle each
    corner gets its Voronoi area, for an obtuse one the obtuse corner gets
    half the area and the others a quarter.

    Returns
    -------
    M : (n,n) scipy.sparse.dia_matrix, diagonal, positive on referenced vertices.
    """
    _, m, d = laplacian_and_unit_mass(V, F)
    with np.errstate(over="ignore", under="ignore"):
        return sp.diags((m * d) * d)


def _mass_from_cot(V, F, cot, dblarea):
    n = len(V)
    p = V[F]
    # squared length of the edge opposite each corner
    l2 = np.stack([np.sum((p[:, (k + 2) % 3] - p[:, (k + 1) % 3]) ** 2, axis=1) for k in range(3)], axis=1)
    area = 0.5 * dblarea
    # Voronoi share of corner k: (l_{k+1}^2 cot_{k+1} + l_{k+2}^2 cot_{k+2}) / 8
    vor = np.stack([(l2[:, (k + 1) % 3] * cot[:, (k + 1) % 3] + l2[:, (k + 2) % 3] * cot[:, (k + 2) % 3]) / 8.0
                    for k in range(3)], axis=1)
    # igl's rule: a corner is obtuse when the opposite squared edge exceeds the
    # sum of the other two squared edges.
    obtuse = np.stack([l2[:, k] > l2[:, (k + 1) % 3] + l2[:, (k + 2) % 3] for k in range(3)], axis=1)
    any_obtuse = obtuse.any(axis=1)
    share = np.where(any_obtuse[:, None], np.where(obtuse, 0.5, 0.25) * area[:, None], vor)
    return np.bincount(F.ravel(), weights=share.ravel(), minlength=n)


def adjacency(F, n):
    """Vertex adjacency as a CSR pattern (n,n), symmetric, no diagonal, data = 1."""
    F = np.asarray(F, dtype=np.int64)
    i = np.concatenate([F[:, 0], F[:, 1], F[:, 2], F[:, 1], F[:, 2], F[:, 0]])
    j = np.concatenate([F[:, 1], F[:, 2], F[:, 0], F[:, 0], F[:, 1], F[:, 2]])
    A = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    A.data[:] = 1.0
    return A
