"""The support of a solve as the app draws it: its rim as a curve, which vertices are inside it, and
the displacement colours (grey outside, jet inside)."""
from __future__ import annotations

import numpy as np


def support_boundary(F, moved, V, min_share=0.02):
    """The outer boundary of the moved region as a curve: (node positions, edges) or None."""
    b = boundary_indices(F, moved, min_share)
    return None if b is None else (V[b[0]], b[1])


def boundary_indices(F, moved, min_share=0.02):
    """The outer boundary of the moved region as (node vertex indices, edges into them), or None.

    The exact solution can have isolated exact zeros just inside its rim (the
    field changes sign there); those small islands of still vertices are not
    drawn. Only still regions holding at least ``min_share`` of the still
    vertices (or the largest one) count as "outside".
    """
    return region_parts(F, moved, min_share)[0]


def region_parts(F, moved, min_share=0.02):
    """(:func:`boundary_indices`, the still vertices inside the region: the islands it does not draw)."""
    still = ~moved
    if not moved.any() or not still.any():
        return None, np.zeros(0, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    outside = _large_parts(e, still, min_share)
    islands = np.flatnonzero(still & ~outside)
    return rim_edges(F, moved, outside), islands


def _large_parts(e, mask, min_share):
    """The vertices of ``mask`` in its connected parts (along the edges ``e`` with both ends in the
    mask) that hold at least ``min_share`` of the mask's vertices, or in the largest part."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    n = len(mask)
    es = e[mask[e[:, 0]] & mask[e[:, 1]]]
    A = sp.coo_matrix((np.ones(len(es)), (es[:, 0], es[:, 1])), shape=(n, n))
    _, lab = connected_components(A, directed=False)
    sizes = np.bincount(lab[mask], minlength=lab.max() + 1)
    big = (sizes >= min_share * mask.sum()) | (sizes == sizes.max())
    return mask & big[lab]


def rim_edges(F, moved, outside):
    """The rim of the moved region against ``outside`` (bool per vertex) as (node vertex indices,
    edges into them): edges between moved vertices on triangles that touch ``outside``; or None."""
    touch = outside[F].any(axis=1) & moved[F].any(axis=1)
    mixed = F[touch]
    edges = np.concatenate([mixed[:, [0, 1]], mixed[:, [1, 2]], mixed[:, [2, 0]]])
    edges = edges[moved[edges[:, 0]] & moved[edges[:, 1]]]
    if not len(edges):
        return None
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    nodes, inv = np.unique(edges, return_inverse=True)
    return nodes, inv.reshape(-1, 2)


def support_inside(F, moved, min_share=0.02):
    """Which vertices are inside the support (bool per vertex): everything but the "did not move" area.

    The solution has exact zeros where the field changes sign: single
    vertices, broken rings and thin runs just inside the rim, some of them
    touching the still part of the mesh. They are inside. "Outside" is the
    still part with its thin features opened away: the still vertices with no
    moved neighbour, in connected parts holding at least ``min_share`` of
    them (or the largest part), and the still vertices next to those. So the
    outside reaches up to the moved rim, and no patch of exact zeros that is
    enclosed, or one vertex wide, is drawn as "not moved".
    """
    moved = np.asarray(moved, dtype=bool)
    n = len(moved)
    if not moved.any():
        return np.zeros(n, dtype=bool)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])                 # both directions (a boundary edge is in one face)
    star = moved.copy()
    star[e[moved[e[:, 0]], 1]] = True
    far = ~star
    if not far.any():
        return np.ones(n, dtype=bool)
    outside = _large_parts(e, far, min_share)
    grow = ~moved & ~outside
    outside[e[outside[e[:, 0]] & grow[e[:, 1]], 1]] = True
    return ~outside


def displacement_colors(magnitude, inside):
    """Per-vertex colours of the app's displacement view, (n, 3) floats in [0, 1].

    Outside the support: the figures' "not moved" grey (:data:`lqh.viz.colours.ZERO_GREY`).
    Inside: jet over (0, max |u|], from its darkest blue at 0; no vertex inside gets the grey,
    and as vertex colours (not one colour scale with a grey band at its foot) a triangle inside
    never blends towards it.
    """
    from lqh.viz.colours import ZERO_GREY, jet
    mag = np.asarray(magnitude, dtype=float)
    inside = np.asarray(inside, dtype=bool)
    top = float(mag.max()) if mag.size and mag.max() > 0 else 1.0
    c = np.empty((len(mag), 3))
    c[~inside] = ZERO_GREY
    c[inside] = jet(mag[inside] / top)
    return c
