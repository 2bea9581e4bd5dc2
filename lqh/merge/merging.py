"""Poisson-style mesh merging with a localized correction field (paper §5.2).

A *source* mesh S with an open boundary loop is joined to a *target* mesh at
one of the target's boundary loops (docs/method.md §7):

1. **Correspondence.** Each loop is parameterised by normalised arc length.
   The best direction and cyclic shift are found by an FFT over all shifts of
   uniformly resampled, centred loops, refined by a few ICP rounds (Kabsch
   rotation, then the best shift again), so the loops may differ in vertex
   count, direction, starting point and by a moderate rigid motion.
2. **Boundary difference.** ``d = f* - h`` on the source loop, where ``h`` is
   the source position and ``f*`` the matched point on the target side.
3. **Correction.** ``d`` is propagated into S by a field that equals ``d`` on
   the loop: the harmonic field (``L u = 0``, the paper's global baseline) or
   the localized quasi-harmonic field
   ``min u^T L u + lam sum_i w_i |u_i|`` (the paper's), which is *exactly*
   zero beyond an influence band along the seam.
4. **Stitching** into one mesh: target vertices first, unchanged and in their
   order, then the corrected source vertices. When both loops have the same
   number of vertices and the one-to-one match gives a valid mesh, the seam
   vertices are welded (the source loop vertices *become* the target's).
   Otherwise the corrected source loop is placed one edge length beyond the
   target loop, on the target's tangent continuation, and a strip of triangles
   fills the band between the two loops.

The localized correction is solved **per coordinate** (three scalar
problems, as in the paper), not by a scalar-magnitude trick. Each problem is
the certified optimum of a convex energy (a KKT residual is reported), the
correction equals ``d`` on the seam exactly, and each component's band widens
with the size of its own mismatch (``r ~ sqrt(|d|/lam)``), so a large mismatch
is spread further than a small one. A magnitude trick (one field ``phi`` with
``phi = |d|`` on the seam, times a direction) needs a direction field inside
the band, which is a second, global solve and not an optimum of anything.

The coordinates are, by default, the **principal axes of the mismatch** (the
eigenvectors of ``sum_i d_i d_i^T``) rather than x, y, z
(``frame="principal"``). The paper's per-axis problems depend on how the
meshes happen to be oriented in space; in the mismatch's own axes the merge is
rotation equivariant (rotating both inputs rotates the output; tested), and a
mismatch that is mostly one translation gets one wide band instead of three.
``frame="xyz"`` is the paper's choice, through :func:`correction_field`.

Examples
--------
>>> import lqh
>>> body, head = lqh.core.shapes.merge_demo_pair()
>>> out, rep = lqh.merge(head, body)
>>> rep.edge_manifold, rep.boundary_loops, rep.seam_max_gap, rep.seam_mode
(True, 0, 0.0, 'strip')
>>> rep.moved_source_vertices < rep.source_vertices
True
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from lqh.errors import InputError, MeshError, SolverError
from lqh.core.geometry import boundary_loops, face_areas, face_normals
from lqh.core.mesh import Mesh, read_mesh, validate_mesh

__all__ = ["merge", "MergeReport", "boundary_loops", "match_loops", "LoopMatch", "loop_lam_for_radius",
           "correction_field", "loop_partner", "triangle_quality", "edge_manifold", "FIELDS", "ALIGNS",
           "DEFAULT_MAX_DISTANCE", "DEFAULT_RADIUS_FRACTION"]

log = logging.getLogger(__name__)

FIELDS = ("localized", "harmonic")
ALIGNS = ("none", "rigid")

#: Loops whose matched points are farther apart than this, relative to the
#: mean loop length, are rejected as having no meaningful correspondence.
DEFAULT_MAX_DISTANCE = 0.5

#: Default influence radius of the localized field, as a fraction of the mean loop length.
DEFAULT_RADIUS_FRACTION = 0.15

#: The default radius is also at least this many times the largest mismatch,
#: which keeps the correction's steepest slope ``2 |d| / r`` at most 2/3.
_RADIUS_PER_MISMATCH = 3.0


# --------------------------------------------------------------------------
# Boundary loops
# --------------------------------------------------------------------------


def _loop_length(P):
    return float(np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1).sum())


def _arc_params(P):
    """Normalised arc length (k,) in [0, 1) of each vertex of the closed polyline P, and its length."""
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    total = float(seg.sum())
    if not total > 0:
        raise MeshError("a boundary loop has zero length")
    return np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / total, total


def _at_params(P, s, t):
    """Points of the closed polyline P (vertex params s) at params t (any real, taken mod 1).

    Returns the points (len(t), 3), the index of the segment each lies on and
    the fraction along it.
    """
    t = np.mod(t, 1.0)
    k = np.searchsorted(s, t, side="right") - 1
    k = np.clip(k, 0, len(s) - 1)
    s_next = np.append(s[1:], 1.0)
    frac = (t - s[k]) / np.maximum(s_next[k] - s[k], 1e-300)
    frac = np.clip(frac, 0.0, 1.0)
    a, b = P[k], P[(k + 1) % len(P)]
    return a + frac[:, None] * (b - a), k, frac


def _choose_loop(loops, V, which, name, option):
    if not loops:
        raise InputError(f"the {name} mesh has no boundary loop (it is closed); merging joins two meshes "
                         "along open boundaries")
    if which is None:
        if len(loops) == 1:
            return 0
        desc = "; ".join(f"{i}: {len(lp)} vertices, length {_loop_length(V[lp]):.4g}" for i, lp in enumerate(loops))
        raise InputError(f"the {name} mesh has {len(loops)} boundary loops; pick one with {option} K "
                         f"({desc})")
    try:
        k = int(which)
        if k != which:
            raise ValueError
    except (TypeError, ValueError):
        raise InputError(f"{option} must be an integer loop index, got {which!r}") from None
    if not 0 <= k < len(loops):
        raise InputError(f"{option} {k} is out of range: the {name} mesh has {len(loops)} boundary "
                         f"loop{'s' if len(loops) != 1 else ''} (0..{len(loops) - 1})")
    return k


# --------------------------------------------------------------------------
# Correspondence
# --------------------------------------------------------------------------


@dataclass
class LoopMatch:
    """The correspondence of a source loop P onto a target loop Q.

    Attributes
    ----------
    target_params : (k_s,) float
        For each source loop vertex, its matched normalised arc-length
        parameter on the target loop (in the target's vertex order, [0, 1)).
    points : (k_s, 3) float
        The matched points ``f*`` on the target polyline.
    same_direction : bool
        True when the source loop, in its own order, runs the same way as the
        target loop in its order (the two meshes then face opposite ways
        across the seam and the source faces must be flipped).
    R : (3, 3) float, t : (3,) float
        The rigid motion ``x -> R x + t`` that best maps the source loop onto
        its matched target points (Kabsch).
    residual : float
        RMS distance between the rigidly moved source loop and its matched
        points (uniform arc-length samples).
    vertex_map : (k_s,) int or None
        When the loops have the same vertex count: the position in the target
        loop of the vertex matched to each source loop vertex (a cyclic
        shift, possibly reversed).
    """

    target_params: np.ndarray
    points: np.ndarray
    same_direction: bool
    R: np.ndarray
    t: np.ndarray
    residual: float
    vertex_map: np.ndarray | None = None


def _kabsch(X, Y, w=None):
    """Rotation R and translation t minimising sum w |R x + t - y|^2 (uniform weights by default)."""
    w = np.full(len(X), 1.0 / len(X)) if w is None else w / w.sum()
    cx, cy = w @ X, w @ Y
    H = (X - cx).T @ (w[:, None] * (Y - cy))
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cy - R @ cx


def _best_shift(A, B):
    """Best circular shift j (fractional) minimising sum_k |A_k - B_{k+j}|^2, and its cost.

    A, B : (K, 3), already centred. All K shifts at once by FFT; the minimum
    is refined by a parabola through its two neighbours.
    """
    K = len(A)
    fa = np.fft.rfft(A, axis=0)
    fb = np.fft.rfft(B, axis=0)
    cross = np.fft.irfft(np.conj(fa) * fb, n=K, axis=0).sum(axis=1)     # sum_k A_k . B_{k+j}
    cost = (A * A).sum() + (B * B).sum() - 2.0 * cross
    j = int(np.argmin(cost))
    c0, cm, cp = cost[j], cost[(j - 1) % K], cost[(j + 1) % K]
    den = cm - 2.0 * c0 + cp
    frac = 0.5 * (cm - cp) / den if den > 0 else 0.0
    return j + float(np.clip(frac, -0.5, 0.5)), float(c0)


def _canonical(P):
    """A start and direction of a closed polyline that depend on its geometry only.

    The start is the lexicographically smallest vertex (x, then y, then z)
    and the walk goes towards the smaller of its two neighbours, so any
    cyclic shift or reversal of the same points gives the same walk.
    Returns the index array of the walk and whether it runs backwards.
    """
    n = len(P)
    i0 = int(np.lexsort((P[:, 2], P[:, 1], P[:, 0]))[0])
    nxt, prv = P[(i0 + 1) % n], P[(i0 - 1) % n]
    forward = tuple(nxt) <= tuple(prv)
    k = np.arange(n)
    return ((i0 + k) % n if forward else (i0 - k) % n), not forward


def match_loops(P, Q, *, samples=None, icp_rounds=20):
    """Match a closed source polyline P to a closed target polyline Q.

    Both loops are resampled at ``K`` uniform arc-length parameters. For both
    directions of Q, every cyclic shift is scored at once by FFT on the
    centred samples; the best (direction, shift) is refined by ICP rounds
    that rotate the source samples by the Kabsch fit and search again, which
    recovers a moderate rotation (a twist about the loop axis included)
    without being misled by it.

    Parameters
    ----------
    P : (k_s, 3) float
        Source loop vertices in order.
    Q : (k_t, 3) float
        Target loop vertices in order.
    samples : int, optional
        Number ``K`` of arc-length samples (default ``4 * max(k_s, k_t)``,
        between 256 and 8192).
    icp_rounds : int
        At most this many rotate-and-search rounds.

    Returns
    -------
    LoopMatch

    Notes
    -----
    The result does not depend on where either loop starts or on its
    direction, beyond floating-point rounding (both are tested): a shifted
    or reversed Q gives the same matched points.
    """
    P = np.asarray(P, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    # work on canonical walks, so the answer cannot depend on where or which way the loops were listed
    ip, rev_p = _canonical(P)
    iq, rev_q = _canonical(Q)
    m = _match_canonical(P[ip], Q[iq], samples, icp_rounds)
    sQ, _ = _arc_params(Q)
    r = iq[0]
    tp = np.empty(len(P))
    tp[ip] = np.mod(sQ[r] - m.target_params if rev_q else m.target_params + sQ[r], 1.0)
    pts = np.empty_like(P)
    pts[ip] = m.points
    vmap = None
    if m.vertex_map is not None:
        vmap = np.empty(len(P), dtype=np.int64)
        vmap[ip] = iq[m.vertex_map]
        tp[ip] = sQ[vmap[ip]]
    return LoopMatch(target_params=tp, points=pts, same_direction=bool(m.same_direction ^ rev_p ^ rev_q),
                     R=m.R, t=m.t, residual=m.residual, vertex_map=vmap)


def _match_canonical(P, Q, samples, icp_rounds):
    sP, _ = _arc_params(P)
    sQ, _ = _arc_params(Q)
    K = int(samples or np.clip(4 * max(len(P), len(Q)), 256, 8192))
    u = np.arange(K) / K
    Ps, _, _ = _at_params(P, sP, u)
    Qs, _, _ = _at_params(Q, sQ, u)
    Qdir = {+1: Qs, -1: Qs[(-np.arange(K)) % K]}      # Qdir[-1][k] = Q at param -u_k
    Qc = {d: q - q.mean(axis=0) for d, q in Qdir.items()}
    R, t = np.eye(3), np.zeros(3)
    state = None
    for _ in range(max(1, icp_rounds)):
        X = Ps @ R.T + t
        X = X - X.mean(axis=0)
        best = min(((_best_shift(X, Qc[d]), d) for d in (+1, -1)), key=lambda r: r[0][1])
        (j, _), d = best
        new = (d, round(j, 6))
        # matched target samples for the current shift (fractional: interpolate in Q)
        Y, _, _ = _at_params(Q, sQ, d * (u + j / K))
        R, t = _kabsch(Ps, Y)
        if new == state:
            break
        state = new
    d, j = state[0], state[1]

    # The exact objective, minimised near the sampled optimum: the rigid fit of the source *vertices*
    # (weighted by their share of the loop length) onto the target polyline after a continuous shift.
    # It involves no resampling, so its optimum does not depend on where either loop starts or on
    # the frame the loops are given in.
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    wP = 0.5 * (seg + np.roll(seg, 1))
    wP = wP / wP.sum()

    def procrustes(off):
        Y, _, _ = _at_params(Q, sQ, d * (sP + off))
        R, t = _kabsch(P, Y, wP)
        return float(np.sum(wP * np.sum((P @ R.T + t - Y) ** 2, axis=1))), R, t

    from scipy.optimize import minimize_scalar
    opt = minimize_scalar(lambda off: procrustes(off)[0], bounds=((j - 1) / K, (j + 1) / K), method="bounded",
                          options={"xatol": 1e-12})
    off = float(opt.x) if opt.fun <= procrustes(j / K)[0] else j / K
    cost, R, t = procrustes(off)
    residual = float(np.sqrt(cost))
    tp = np.mod(d * (sP + off), 1.0)
    pts, _, _ = _at_params(Q, sQ, tp)
    vmap = None
    if len(P) == len(Q):
        # one-to-one: the best discrete shift of the vertices themselves, in the found direction
        n = len(P)
        X = P @ R.T + t
        Qd = Q if d == 1 else Q[(-np.arange(n)) % n]
        jj, _ = _best_shift(X - X.mean(axis=0), Qd - Qd.mean(axis=0))
        J = int(round(jj)) % n
        vmap = (d * (np.arange(n) + J)) % n
        pts = Q[vmap]
        tp = sQ[vmap]
        R, t = _kabsch(P, pts)                 # the rigid fit of the vertex pairs themselves
        residual = float(np.sqrt(np.mean(np.sum((P @ R.T + t - pts) ** 2, axis=1))))
    return LoopMatch(target_params=tp, points=pts, same_direction=(d == 1), R=R, t=t, residual=residual,
                     vertex_map=vmap)


# --------------------------------------------------------------------------
# The correction field
# --------------------------------------------------------------------------


def loop_lam_for_radius(p, radius, area):
    """The lam whose localized quasi-harmonic band along a loop is ``radius`` wide.

    For a handle *curve* with value ``p``, the 1-D problem across it,
    ``min int u'^2 + lam |u|`` with ``u(0) = p``, has the exact solution
    ``u = lam/4 (r - x)^2`` for ``x < r`` and 0 beyond, with
    ``r = 2 sqrt(p / lam)``. On the unit-area mesh of the ``consistent``
    discretization (lengths and displacements divided by ``sqrt(A)``) this
    gives ``lam = 4 p sqrt(A) / r^2`` in mesh units.

    Parameters
    ----------
    p : float
        Largest boundary value (a length, mesh units).
    radius : float
        Wanted band width (mesh units).
    area : float
        Total surface area ``A`` of the mesh.

    Returns
    -------
    float

    Examples
    --------
    >>> round(loop_lam_for_radius(0.1, 0.5, 4.0), 6)
    3.2
    """
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"radius must be positive and finite, got {radius}")
    return float(4.0 * p * np.sqrt(area) / radius ** 2)


def correction_field(V, F, C, D, field="localized", lam=None, *, frame="principal", E=None, tol=1e-6):
    """Propagate the boundary difference D at vertices C into the mesh.

    Parameters
    ----------
    V : (n, 3) float, F : (m, 3) int
        The source mesh.
    C : (c,) int
        The seam vertices.
    D : (c, 3) float
        The boundary difference (a length) at each seam vertex.
    field : {"localized", "harmonic"}
    lam : float
        The l1 weight of the localized field (consistent discretization);
        required for ``"localized"``.
    frame : {"principal", "xyz"}
        The axes of the three scalar localized problems: the principal axes
        of D (rotation equivariant, the default) or the coordinate axes (the
        paper). Ignored by the harmonic field, which is linear.
    E : lqh.core.energy.Energy, optional
        A prebuilt harmonic energy of the mesh.
    tol : float
        Relative KKT tolerance of each localized solve.

    Returns
    -------
    U : (n, 3) float
        The correction; ``U[C] == D`` exactly, and for the localized field
        exactly zero outside its support.
    info : dict
        ``status``, ``kkt_residual`` (largest over the coordinates),
        ``support`` (vertices with a non-zero correction), ``seconds``.
    """
    from lqh.core.energy import build_energy
    from lqh.core.fields import GlobalField, LocalizedField

    if frame not in ("principal", "xyz"):
        raise InputError(f"frame must be principal or xyz; got {frame!r}")
    if E is None:
        E = build_energy(V, F, "harmonic", "consistent")
    D = np.asarray(D, dtype=np.float64)
    U = np.zeros((E.n, 3))
    t0 = time.perf_counter()
    kkt, status = None, "solved"
    if field == "harmonic":
        U = GlobalField(V, F, "harmonic", E=E).solve(C, D)
    else:
        # consistent discretization: displacements are lengths on the unit-area mesh
        s = np.sqrt(E.area)
        solver = LocalizedField(V, F, "harmonic", "consistent", E=E)
        kkt = 0.0
        if frame == "principal":
            # eigenvectors of sum_i d_i d_i^T, largest first: the mismatch's own axes
            _, vec = np.linalg.eigh(D.T @ D)
            B = vec[:, ::-1]
        else:
            B = np.eye(3)
        Dp = D @ B
        Up = np.zeros((E.n, 3))
        for c in range(3):
            if not np.any(Dp[:, c]):
                continue
            res = solver.solve(C, Dp[:, c] / s, lam, tol=tol)
            if not res.ok:
                raise SolverError(f"the localized correction (component {c}) was not solved: "
                                  f"{res.status} ({res.message})")
            if res.status != "solved":
                status = res.status
            kkt = max(kkt, res.kkt_residual)
            Up[:, c] = res.u * s
        U = Up @ B.T
        U[Up.any(axis=1) == 0] = 0.0          # exact zeros stay exact after the rotation
    U[C] = D                      # the field equals d on the seam; drop the rounding of the scaling
    seconds = time.perf_counter() - t0
    return U, {"status": status, "kkt_residual": kkt, "support": int(np.count_nonzero(np.any(U != 0, axis=1))),
               "seconds": seconds}


# --------------------------------------------------------------------------
# Mesh checks
# --------------------------------------------------------------------------


def triangle_quality(V, F):
    """Shape quality ``4 sqrt(3) area / sum of squared edge lengths`` of each triangle.

    1 for an equilateral triangle, 0 for a degenerate one.

    Parameters
    ----------
    V : (n, 3) float, F : (m, 3) int

    Returns
    -------
    (m,) float
    """
    p = np.asarray(V, dtype=np.float64)[np.asarray(F, dtype=np.int64)]
    e2 = sum(np.sum((p[:, (k + 1) % 3] - p[:, k]) ** 2, axis=1) for k in range(3))
    area = face_areas(V, F)
    return 4.0 * np.sqrt(3.0) * area / np.maximum(e2, 1e-300)


def edge_manifold(F):
    """True when no undirected edge is used by more than two faces."""
    F = np.asarray(F, dtype=np.int64)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return _max_multiplicity(e) <= 2


def _oriented(F):
    """True when no directed edge appears twice (consistent orientation)."""
    F = np.asarray(F, dtype=np.int64)
    return _max_multiplicity(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])) <= 1


def _max_multiplicity(pairs):
    """How often the most frequent row of an (k, 2) int array occurs."""
    if len(pairs) == 0:
        return 0
    key = np.sort(pairs[:, 0] * (int(pairs.max()) + 1) + pairs[:, 1])
    starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1], [True]]))
    return int(np.diff(starts).max())


def _normals(V, F):
    return face_normals(V, F)


# --------------------------------------------------------------------------
# Stitching
# --------------------------------------------------------------------------


def _outward(V, F, loop):
    """Unit outward directions at the loop vertices, in the surface's tangent plane.

    For each boundary edge ``a -> b`` of face ``(a, b, c)`` the outward
    direction is the part of ``midpoint(a, b) - c`` orthogonal to ``b - a``;
    a vertex averages those of its two boundary edges.
    """
    n = len(V)
    a, b = loop, np.roll(loop, -1)
    # the face holding each boundary half-edge a -> b, and its third vertex
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    third = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    key = he[:, 0] * n + he[:, 1]
    order = np.argsort(key)
    pos = order[np.searchsorted(key[order], a * n + b)]
    c = third[pos]
    e = V[b] - V[a]
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    o = 0.5 * (V[a] + V[b]) - V[c]
    o -= np.sum(o * e, axis=1, keepdims=True) * e
    o /= np.maximum(np.linalg.norm(o, axis=1, keepdims=True), 1e-300)
    out = o + np.roll(o, 1, axis=0)         # vertex i: edges (i-1 -> i) and (i -> i+1)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def _strip(T, S, PT, PS):
    """Triangles joining two closed loops with the same orientation.

    T (k_t,) and S (k_s,) are output vertex ids along the *target's* loop
    direction, PT and PS their positions. Target edges ``T_i -> T_{i+1}``
    are half-edges of target faces, so strip faces use ``T_{i+1} -> T_i``;
    source edges are used as ``S_j -> S_{j+1}``. Each step advances along
    the loop whose new diagonal is shorter (Christiansen's rule).
    """
    kt, ks = len(T), len(S)
    faces = []
    i = j = 0
    while i < kt or j < ks:
        ti, ti1 = i % kt, (i + 1) % kt
        sj, sj1 = j % ks, (j + 1) % ks
        if j == ks or (i < kt and np.linalg.norm(PT[ti1] - PS[sj]) <= np.linalg.norm(PT[ti] - PS[sj1])):
            faces.append((T[ti1], T[ti], S[sj]))
            i += 1
        else:
            faces.append((S[sj], S[sj1], T[ti]))
            j += 1
    return np.array(faces, dtype=np.int64)


# --------------------------------------------------------------------------
# The report and the merge
# --------------------------------------------------------------------------


@dataclass
class MergeReport:
    """What :func:`merge` did, and checks of its output.

    Attributes
    ----------
    source_vertices, target_vertices, output_vertices, output_faces : int
    seam_mode : {"weld", "strip"}
        Whether the seam vertices were welded one to one, or the loops were
        joined by a strip of ``strip_faces`` triangles.
    seam_max_gap : float
        Largest distance, in the output, between a source seam vertex and
        the target-side point it was matched to (0 means closed exactly).
    seam_open_edges : int
        Output boundary edges at seam vertices (0 means no gap).
    edge_manifold : bool
        No output edge is used by more than two faces.
    oriented : bool
        No directed edge appears twice in the output.
    boundary_loops : int
        Boundary loops of the output (0: watertight).
    moved_source_vertices : int
        Source vertices whose output position differs from their input one.
    max_correction : float
        Largest correction length ``|u_i|`` (the rigid motion excluded).
    flipped_faces : int
        Source faces whose normal turned by more than 90 degrees, plus strip
        faces whose normal points against the faces across the seam.
    min_quality_input, min_quality_strip, min_quality_output : float
        Worst :func:`triangle_quality` of the inputs, the strip (nan when
        welded) and the output.
    field : str
    lam, radius : float or None
        The localized field's l1 weight and the band width it was chosen for.
    solve_seconds, seconds : float
        The correction solve alone, and the whole merge.
    status : str
        The correction's status (``"solved"`` or ``"solved_fallback"``).
    kkt_residual : float or None
        Largest relative KKT residual of the localized solves.
    source_loop, target_loop : int
        The loops joined; ``source_loop_vertices``, ``target_loop_vertices``
        their sizes and ``source_loop_length``, ``target_loop_length``
        their lengths.
    source_reoriented : bool
        The source faces were flipped to face the same way as the target's.
    align : str
        ``rigid_angle_deg``, ``rigid_translation``: the loops' Kabsch fit,
        which was applied to the whole source only when ``align == "rigid"``.
    loop_distance : float
        Largest distance between a source loop vertex and its matched point,
        before any alignment, relative to the mean loop length.
    source_to_output : (n_s,) int array
        Output index of every source vertex (not in :meth:`to_dict`).
    """

    source_vertices: int
    target_vertices: int
    output_vertices: int
    output_faces: int
    seam_mode: str
    strip_faces: int
    seam_max_gap: float
    seam_open_edges: int
    edge_manifold: bool
    oriented: bool
    boundary_loops: int
    moved_source_vertices: int
    max_correction: float
    flipped_faces: int
    min_quality_input: float
    min_quality_strip: float
    min_quality_output: float
    field: str
    lam: float | None
    radius: float | None
    solve_seconds: float
    seconds: float
    status: str
    kkt_residual: float | None
    support: int
    source_loop: int
    target_loop: int
    source_loop_vertices: int
    target_loop_vertices: int
    source_loop_length: float
    target_loop_length: float
    source_reoriented: bool
    align: str
    rigid_angle_deg: float
    rigid_translation: float
    loop_distance: float
    source_to_output: np.ndarray = field(repr=False, default=None)

    def to_dict(self):
        """The report as JSON-ready python scalars (``source_to_output`` left out)."""
        d = asdict(self)
        d.pop("source_to_output")
        out = {}
        for k, v in d.items():
            if isinstance(v, (np.floating, float)):
                v = None if not np.isfinite(v) else float(v)
            elif isinstance(v, (np.integer,)):
                v = int(v)
            elif isinstance(v, np.bool_):
                v = bool(v)
            out[k] = v
        return out


def _as_mesh(m, name):
    if isinstance(m, Mesh):
        V, F = validate_mesh(m.V, m.F)
        return Mesh(V, F, path=m.path)
    if isinstance(m, (str, os.PathLike)):
        return read_mesh(m)
    try:
        V, F = m
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a Mesh, a (V, F) pair or a mesh file path, got {type(m).__name__}") from None
    try:
        V, F = validate_mesh(V, F)
    except MeshError as e:
        raise MeshError(f"{name} mesh: {e}") from None
    return Mesh(V, F)


def merge(source, target, field="localized", lam=None, radius=None, source_loop=None, target_loop=None,
          align="none", max_distance=None, tol=1e-6):
    """Merge a source mesh onto a target mesh along open boundary loops.

    Parameters
    ----------
    source, target : Mesh, (V, F) pair or path
        The source is corrected and joined; the target is never moved.
    field : {"localized", "harmonic"}
        The correction field: the localized quasi-harmonic field (per
        coordinate; see the module notes) or the harmonic one (global).
    lam : float, optional
        l1 weight of the localized field (``consistent`` discretization).
        Larger gives a narrower band. Exclusive with ``radius``.
    radius : float, optional
        Wanted band width of the localized field in mesh units; lam follows
        from the exact 1-D solution (:func:`loop_lam_for_radius`) for the
        largest mismatch. Default: ``max(0.15 * mean loop length,
        3 * largest mismatch)``.
    source_loop, target_loop : int, optional
        Which boundary loop to join, by index in the length-sorted order of
        :func:`boundary_loops` (0 is the longest). Required when a mesh has
        several loops.
    align : {"none", "rigid"}
        ``"none"`` (the paper): the correction absorbs the whole mismatch.
        ``"rigid"``: the source is first moved by the Kabsch fit of its loop
        onto the target's, then corrected. The correspondence itself always
        allows for a moderate rigid motion.
    max_distance : float, optional
        Reject loops whose matched points are farther apart than this times
        the mean loop length (default 0.5; ``inf`` disables the check).
    tol : float
        Relative KKT tolerance of the localized solves.

    Returns
    -------
    mesh : Mesh
        Target vertices first (unchanged, same order), then the source's
        (welded seam vertices left out).
    report : MergeReport

    Raises
    ------
    InputError
        No boundary, an ambiguous or out-of-range loop index, loops too far
        apart, bad options.
    MeshError
        A broken input mesh.
    SolverError
        The localized correction could not be certified.
    """
    t_start = time.perf_counter()
    if field not in FIELDS:
        raise InputError(f"field must be one of {', '.join(FIELDS)}; got {field!r}")
    if align not in ALIGNS:
        raise InputError(f"align must be one of {', '.join(ALIGNS)}; got {align!r}")
    if lam is not None and radius is not None:
        raise InputError("give lam or radius, not both")
    if field == "harmonic" and (lam is not None or radius is not None):
        raise InputError("the harmonic field takes no lam or radius")
    if lam is not None:
        from lqh.core.fields import check_lam
        lam = check_lam(lam)
    if radius is not None and not (np.isfinite(radius) and radius > 0):
        raise InputError(f"radius must be positive and finite, got {radius}")
    if max_distance is None:
        max_distance = DEFAULT_MAX_DISTANCE
    if not (max_distance > 0):
        raise InputError(f"max_distance must be positive, got {max_distance}")

    src = _as_mesh(source, "source")
    tgt = _as_mesh(target, "target")
    Vs, Fs = src.V, src.F.copy()
    Vt, Ft = tgt.V, tgt.F
    ns, nt = len(Vs), len(Vt)

    loops_s = boundary_loops(Fs, Vs, name="source mesh")
    loops_t = boundary_loops(Ft, Vt, name="target mesh")
    ks = _choose_loop(loops_s, Vs, source_loop, "source", "--source-loop")
    kt = _choose_loop(loops_t, Vt, target_loop, "target", "--target-loop")
    Ls, Lt = loops_s[ks], loops_t[kt]
    len_s, len_t = _loop_length(Vs[Ls]), _loop_length(Vt[Lt])
    mean_len = 0.5 * (len_s + len_t)

    # -- correspondence -------------------------------------------------------
    match = match_loops(Vs[Ls], Vt[Lt])
    weld = match.vertex_map is not None
    reoriented = bool(match.same_direction)
    if reoriented:                      # face the target's way across the seam
        Fs = Fs[:, ::-1].copy()
    sQ, _ = _arc_params(Vt[Lt])

    rigid_angle = float(np.degrees(np.arccos(np.clip((np.trace(match.R) - 1) / 2, -1, 1))))
    H = Vs @ match.R.T + match.t if align == "rigid" else Vs.copy()   # the source before correction

    from lqh.core.energy import build_energy
    E = build_energy(H, Fs, "harmonic", "consistent")   # cotangent weights: rigid-invariant
    min_q_in = float(min(triangle_quality(Vs, Fs).min(), triangle_quality(Vt, Ft).min()))

    def target_side(weld):
        if weld:
            return Vt[Lt[match.vertex_map]]
        # strip: the matched points pushed one edge length out along the target's tangent plane
        pts, seg, frac = _at_params(Vt[Lt], sQ, match.target_params)
        out = _outward(Vt, Ft, Lt)
        o = (1 - frac)[:, None] * out[seg] + frac[:, None] * out[(seg + 1) % len(Lt)]
        o /= np.maximum(np.linalg.norm(o, axis=1, keepdims=True), 1e-300)
        h_edge = np.mean(np.concatenate([np.linalg.norm(np.diff(Vt[np.append(Lt, Lt[0])], axis=0), axis=1),
                                         np.linalg.norm(np.diff(H[np.append(Ls, Ls[0])], axis=0), axis=1)]))
        return pts + (np.sqrt(3.0) / 2.0) * h_edge * o

    # -- too far apart? -------------------------------------------------------
    raw = np.linalg.norm(H[Ls] - match.points, axis=1).max()     # what the correction has to absorb
    loop_distance = float(raw / mean_len)
    if loop_distance > max_distance:
        raise InputError(f"the boundary loops are too far apart for a meaningful correspondence: matched points "
                         f"are up to {raw:.4g} apart, {loop_distance:.3g} x the mean loop length {mean_len:.4g} "
                         f"(limit {max_distance:g}; raise it with max_distance / --max-distance)")

    def attempt(weld):
        fstar = target_side(weld)
        D = fstar - H[Ls]
        pmax = float(np.linalg.norm(D, axis=1).max())
        lam_used, r_used = lam, radius
        if field == "localized":
            if lam_used is None:
                if r_used is None:
                    r_used = max(DEFAULT_RADIUS_FRACTION * mean_len, _RADIUS_PER_MISMATCH * pmax)
                lam_used = loop_lam_for_radius(pmax, r_used, E.area) if pmax > 0 else 1.0
            else:
                r_used = 2.0 * np.sqrt(pmax / np.sqrt(E.area) / lam_used) * np.sqrt(E.area) if pmax > 0 else 0.0
        U, info = correction_field(H, Fs, Ls, D, field, lam_used, E=E, tol=tol)
        Vc = H + U
        Vc[Ls] = fstar                  # bit-exact seam: h + (f* - h) may round off f*
        # stitch: target vertices first, then the source's
        if weld:
            keep = np.ones(ns, dtype=bool)
            keep[Ls] = False
            s2o = np.empty(ns, dtype=np.int64)
            s2o[keep] = nt + np.arange(int(keep.sum()))
            s2o[Ls] = Lt[match.vertex_map]
            Vout = np.vstack([Vt, Vc[keep]])
            strip = np.zeros((0, 3), dtype=np.int64)
        else:
            s2o = nt + np.arange(ns)
            Vout = np.vstack([Vt, Vc])
            # walk both loops in the target loop's canonical direction from its canonical start, so the
            # strip does not depend on how the target's vertices are numbered or which way its faces turn
            it, rev_t = _canonical(Vt[Lt])
            walk = np.mod(sQ[it[0]] - match.target_params if rev_t else match.target_params - sQ[it[0]], 1.0)
            order = np.argsort(walk, kind="stable")
            strip = _strip(Lt[it], s2o[Ls[order]], Vt[Lt[it]], Vc[Ls[order]])
            if rev_t:                   # the walk runs against the target's boundary half-edges
                strip = strip[:, ::-1].copy()
        Fout = np.vstack([Ft, s2o[Fs], strip])
        # flipped faces: source faces turned past 90 degrees; strip faces against their neighbours
        flipped = int(np.sum(np.sum(_normals(H, Fs) * _normals(Vc, Fs), axis=1) <= 0))
        q_strip = np.nan
        if len(strip):
            q_strip = float(triangle_quality(Vout, strip).min())
            flipped += _strip_flips(Vout, Fout, len(Ft) + len(Fs))
        return dict(weld=weld, fstar=fstar, U=U, info=info, Vc=Vc, Vout=Vout, Fout=Fout, s2o=s2o,
                    strip=strip, flipped=flipped, q_strip=q_strip, lam=lam_used, radius=r_used)

    res = attempt(weld)
    if weld and (not edge_manifold(res["Fout"]) or res["flipped"] > 0):
        log.info("welding the seam one to one gives a broken mesh; joining the loops by a strip instead")
        res = attempt(False)

    Vout, Fout, s2o = res["Vout"], res["Fout"], res["s2o"]
    manifold = edge_manifold(Fout)
    try:
        out_loops = boundary_loops(Fout, name="merged mesh")
    except MeshError:
        out_loops = None
    seam_out = np.unique(np.concatenate([Lt, s2o[Ls]]))
    open_edges = 0
    if out_loops:
        on_seam = np.zeros(len(Vout), dtype=bool)
        on_seam[seam_out] = True
        open_edges = int(sum(np.sum(on_seam[lp] & on_seam[np.roll(lp, -1)]) for lp in out_loops))
    gap = float(np.linalg.norm(Vout[s2o[Ls]] - res["fstar"], axis=1).max())
    moved = int(np.count_nonzero(np.any(Vout[s2o] != Vs, axis=1)))
    rep = MergeReport(
        source_vertices=ns, target_vertices=nt, output_vertices=len(Vout), output_faces=len(Fout),
        seam_mode="weld" if res["weld"] else "strip", strip_faces=len(res["strip"]), seam_max_gap=gap,
        seam_open_edges=open_edges, edge_manifold=manifold, oriented=_oriented(Fout),
        boundary_loops=len(out_loops) if out_loops is not None else -1, moved_source_vertices=moved,
        max_correction=float(np.linalg.norm(res["U"], axis=1).max()), flipped_faces=res["flipped"],
        min_quality_input=min_q_in, min_quality_strip=res["q_strip"],
        min_quality_output=float(triangle_quality(Vout, Fout).min()), field=field, lam=res["lam"],
        radius=res["radius"], solve_seconds=res["info"]["seconds"], seconds=time.perf_counter() - t_start,
        status=res["info"]["status"], kkt_residual=res["info"]["kkt_residual"], support=res["info"]["support"],
        source_loop=ks, target_loop=kt, source_loop_vertices=len(Ls), target_loop_vertices=len(Lt),
        source_loop_length=len_s, target_loop_length=len_t, source_reoriented=reoriented, align=align,
        rigid_angle_deg=rigid_angle, rigid_translation=float(np.linalg.norm(match.t)),
        loop_distance=loop_distance, source_to_output=s2o)
    return Mesh(Vout, Fout), rep


def _strip_flips(V, F, first_strip):
    """Strip faces (rows ``first_strip:`` of F) whose normal opposes a neighbour's across an edge."""
    N = _normals(V, F)
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    n = len(V)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    key = e[:, 0] * n + e[:, 1]
    face = np.tile(np.arange(len(F)), 3)
    order = np.argsort(key, kind="stable")
    ks, fs = key[order], face[order]
    pair = np.flatnonzero(ks[1:] == ks[:-1])
    a, b = fs[pair], fs[pair + 1]
    bad = np.sum(N[a] * N[b], axis=1) <= 0
    touches = (a >= first_strip) | (b >= first_strip)
    strip_bad = np.unique(np.concatenate([a[bad & touches], b[bad & touches]]))
    return int(np.sum(strip_bad >= first_strip))


def loop_partner(V, F, loop=0, count_ratio=0.75, rings=4, scale=1.04, gap=0.02):
    """A closed tube that fits, roughly, onto a boundary loop of an open mesh.

    Merging tests and benchmarks need a target for a source that comes
    without one (a face scan, a hemisphere). The tube starts from the loop
    resampled at ``round(count_ratio * k)`` uniform arc-length points (so
    the vertex counts differ), scaled by ``scale`` about the loop's centroid
    and set off by ``gap`` loop lengths along the source's outward tangent
    direction (so there is a real mismatch to correct). It then runs
    ``rings`` rings outward and is closed by a fan, so the only open
    boundary is the loop that meets the source. Its faces are oriented so
    that the merged mesh is oriented like the source.

    Parameters
    ----------
    V : (n, 3) float, F : (m, 3) int
        The open source mesh.
    loop : int
        Which boundary loop, in the order of :func:`boundary_loops`.

    Returns
    -------
    V, F : the partner mesh.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    lp = boundary_loops(F, V)[loop]
    P = V[lp]
    s, length = _arc_params(P)
    k = max(3, int(round(count_ratio * len(lp))))
    t = (np.arange(k) + 0.37) / k
    ring, seg, frac = _at_params(P, s, t)
    out = _outward(V, F, lp)
    o = (1 - frac)[:, None] * out[seg] + frac[:, None] * out[(seg + 1) % len(lp)]
    mean = o.mean(axis=0)
    o = o + mean
    o /= np.maximum(np.linalg.norm(o, axis=1, keepdims=True), 1e-300)
    c = ring.mean(axis=0)
    ring0 = c + scale * (ring - c) + gap * length * o
    h = length / k
    Vp = np.vstack([ring0 + j * h * o for j in range(rings + 1)])
    i = np.arange(k)
    faces = []
    for j in range(rings):
        a, b = j * k + i, j * k + (i + 1) % k
        faces += [np.stack([a, b, b + k], 1), np.stack([a, b + k, a + k], 1)]
    pole = len(Vp)
    Vp = np.vstack([Vp, ring0.mean(axis=0) + (rings + 0.5) * h * o.mean(axis=0)])
    last = rings * k
    faces.append(np.stack([last + i, last + (i + 1) % k, np.full(k, pole)], 1))
    Fp = np.concatenate(faces).astype(np.int64)
    if match_loops(P, Vp[:k]).same_direction:   # glued faces must run opposite ways along the seam
        Fp = Fp[:, ::-1].copy()
    return Vp, Fp
