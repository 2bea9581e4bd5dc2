"""Per-face geometry and mesh boundaries, computed once for the whole package.

Face areas and normals come from cross products of edge vectors. Taken
naively, ``norm(cross(e0, e1))`` squares coordinates twice: it overflows for
coordinates above about 1e77 and loses every digit below about 1e-77. Here each
face's edge vectors are first divided by their largest component, so the
cross product is of numbers of order one; the scale is put back at the end
(an area that does not fit in a float64 is then ``inf`` or ``0``, the true
rounding of its value, never NaN).

:func:`normalized` maps a mesh to the box centred at the origin with unit
bounding-box diagonal; the cotangent weights are computed there (they are
scale invariant), which keeps them exact at any representable scale.
"""
from __future__ import annotations

import numpy as np

from lqh.errors import MeshError

__all__ = ["row_norms", "normalized", "face_area_terms", "face_areas", "face_normals", "boundary_loops"]


def row_norms(X):
    """Euclidean length of each row of ``X``, (k,), without overflow or underflow in the squares."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 1:
        X = X[:, None]
    if X.size == 0:
        return np.zeros(len(X))
    s = np.abs(X).max(axis=1)
    safe = np.where(s > 0, s, 1.0)
    with np.errstate(over="ignore", invalid="ignore"):
        return s * np.sqrt(((X / safe[:, None]) ** 2).sum(axis=1))


def normalized(V):
    """``(V - c) / d`` and ``d``: centred on the bounding box, unit bounding-box diagonal.

    The diagonal is computed without overflow (its components are scaled
    first). A mesh with all vertices at one point gets ``d = 1``.
    """
    V = np.asarray(V, dtype=np.float64)
    if len(V) == 0:
        return V.copy(), 1.0
    lo, hi = V.min(axis=0), V.max(axis=0)
    c = 0.5 * lo + 0.5 * hi                        # no overflow near the float64 limit
    ext = 0.5 * hi - 0.5 * lo
    big = float(np.abs(ext).max())
    if not np.isfinite(big) or big == 0.0:
        return V - c, 1.0
    d = 2.0 * big * float(np.linalg.norm(ext / big))
    return (V - c) / d, d


def face_area_terms(V, F, chunk: int = 1 << 18):
    """Per face: twice the area and the squared longest edge, both divided by ``s**2``, and ``s``.

    ``s`` is the largest absolute component of the face's two edge vectors
    from its first corner (1 for a face whose corners coincide), so the two
    ratios are of order one whatever the coordinates' magnitude and their
    quotient is the face's shape quality ``2*area / longest_edge**2``.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    m = len(F)
    twice = np.empty(m)
    longest2 = np.empty(m)
    scale = np.empty(m)
    with np.errstate(over="ignore", invalid="ignore"):
        for s in range(0, m, chunk):
            f = F[s:s + chunk]
            p0 = V[f[:, 0]]
            e0 = V[f[:, 1]] - p0
            e1 = V[f[:, 2]] - p0
            sc = np.maximum(np.abs(e0).max(axis=1), np.abs(e1).max(axis=1))
            sc[sc == 0] = 1.0
            e0 /= sc[:, None]
            e1 /= sc[:, None]
            cx = e0[:, 1] * e1[:, 2] - e0[:, 2] * e1[:, 1]
            cy = e0[:, 2] * e1[:, 0] - e0[:, 0] * e1[:, 2]
            cz = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
            cm = np.maximum(np.maximum(np.abs(cx), np.abs(cy)), np.abs(cz))
            cm[cm == 0] = 1.0                      # squares of tiny components would underflow to 0
            cx, cy, cz = cx / cm, cy / cm, cz / cm
            twice[s:s + chunk] = cm * np.sqrt(cx * cx + cy * cy + cz * cz)
            e2 = e1 - e0
            l0 = np.einsum("ij,ij->i", e0, e0)
            l1 = np.einsum("ij,ij->i", e1, e1)
            l2 = np.einsum("ij,ij->i", e2, e2)
            longest2[s:s + chunk] = np.maximum(np.maximum(l0, l1), l2)
            scale[s:s + chunk] = sc
    return twice, longest2, scale


def face_areas(V, F):
    """Triangle areas, (m,) float64, accurate at any coordinate scale (see the module notes)."""
    twice, _, sc = face_area_terms(V, F)
    with np.errstate(over="ignore", under="ignore"):
        return (0.5 * twice * sc) * sc


def face_normals(V, F, unit: bool = True):
    """Face normals ``(p1 - p0) x (p2 - p0)``, (m, 3): unit length (zero for a degenerate face),
    or with ``unit=False`` of length twice the area (``inf`` where that overflows)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    p = V[F]
    e0 = p[:, 1] - p[:, 0]
    e1 = p[:, 2] - p[:, 0]
    sc = np.maximum(np.abs(e0).max(axis=1), np.abs(e1).max(axis=1)) if len(F) else np.zeros(0)
    sc[sc == 0] = 1.0
    with np.errstate(over="ignore", invalid="ignore"):
        n = np.cross(e0 / sc[:, None], e1 / sc[:, None])
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        if unit:
            return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)
        return n * (sc * sc)[:, None]


def boundary_loops(F, V=None, *, name="mesh"):
    """Boundary loops of a triangle mesh, each in the direction of its faces.

    A boundary half-edge is a directed face edge ``a -> b`` whose twin
    ``b -> a`` belongs to no face. Each loop lists its vertices so that
    consecutive ones are such half-edges (the interior lies to the left when
    the faces are seen from their front). The loops are sorted by decreasing
    length when ``V`` is given (ties, and ``V=None``, by smallest vertex);
    each starts at its smallest vertex index.

    Parameters
    ----------
    F : (m, 3) int array
        Triangles.
    V : (n, 3) float array, optional
        Positions, used only to sort the loops by length.
    name : str
        Used in error messages ("source mesh", "target mesh").

    Returns
    -------
    list of (k,) int64 arrays

    Raises
    ------
    MeshError
        If a vertex has more than one outgoing boundary half-edge (two loops
        touch there) or the faces are not consistently oriented along the
        boundary.

    Examples
    --------
    >>> import lqh
    >>> V, F = lqh.grid(3, 3)
    >>> [loop.tolist() for loop in boundary_loops(F)]
    [[0, 1, 2, 5, 8, 7, 6, 3]]
    """
    F = np.asarray(F, dtype=np.int64)
    if F.size == 0:
        return []
    n = int(F.max()) + 1
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = he[:, 0] * n + he[:, 1]
    twin = he[:, 1] * n + he[:, 0]
    skey = np.sort(key)
    pos = np.searchsorted(skey, twin)
    pos[pos >= len(skey)] = 0
    bnd = he[skey[pos] != twin]
    if len(bnd) == 0:
        return []
    starts, counts = np.unique(bnd[:, 0], return_counts=True)
    if np.any(counts > 1):
        v = int(starts[counts > 1][0])
        raise MeshError(f"{name}: boundary vertex {v} is shared by two boundary loops "
                        "(a pinched boundary); split it before merging")
    nxt = np.full(n, -1, dtype=np.int64)
    nxt[bnd[:, 0]] = bnd[:, 1]
    ends = np.zeros(n, dtype=np.int64)
    np.add.at(ends, bnd[:, 1], 1)
    if np.any(ends[bnd[:, 0]] != 1):
        v = int(bnd[:, 0][ends[bnd[:, 0]] != 1][0])
        raise MeshError(f"{name}: the faces around boundary vertex {v} are not consistently oriented")
    seen = np.zeros(n, dtype=bool)
    loops = []
    for s in np.sort(bnd[:, 0]).tolist():
        if seen[s]:
            continue
        loop = [s]
        seen[s] = True
        v = int(nxt[s])
        while v != s:
            loop.append(v)
            seen[v] = True
            v = int(nxt[v])
        loops.append(np.array(loop, dtype=np.int64))
    if V is not None:
        V = np.asarray(V, dtype=np.float64)
        lengths = [_loop_length(V[lp]) for lp in loops]
        order = sorted(range(len(loops)), key=lambda i: (-round(lengths[i], 12), int(loops[i][0])))
        loops = [loops[i] for i in order]
    return loops


def _loop_length(P):
    return float(np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1).sum())
