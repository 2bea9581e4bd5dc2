"""A preview of a deformation from a coarse proxy of the mesh, for large regions (docs/method.md §6).

An exact solve over a large region is far slower than a drag step (the
README's "The app" gives times). The same deformation on a decimated copy of
the mesh (a few thousand vertices) takes a small fraction of that, and
prolonged back to the full mesh it shows the user what the exact field will
look like while it is computed.

* The proxy is libigl's edge-collapse decimation of the mesh
  (``igl.decimate``), built once per mesh.
* Prolongation: every full-mesh vertex takes the displacement of its closest
  point on the proxy, interpolated barycentrically (``igl.point_mesh_squared_distance``
  and ``igl.barycentric_coordinates``); handle vertices get their exact
  displacement.
* Handles and fixed vertices map to their nearest proxy vertex.
* ``lam`` carries over unchanged in the ``consistent`` discretization, which
  gives it the same meaning at every resolution (docs/method.md §2). The
  ``paper`` discretization's ``lam`` counts vertices rather than area: its
  continuous equivalent is ``lam / h^4`` (biharmonic) or ``lam / h^2``
  (harmonic) for an edge length ``h``, so the proxy takes
  ``lam (n / n_proxy)^2`` or ``lam (n / n_proxy)``. A ``radius`` is geometric
  and carries over as it is: the proxy's radius control looks for the lam
  whose extent on the proxy is the radius (measured on the full mesh's
  diagonal).
* Radius control on the proxy remembers, per handle set, every ``(lam per
  unit drag, extent)`` pair its searches have measured. A new radius for a
  known handle set starts from those pairs, interpolated in log-log (the
  extent is monotone in lam, ``r ~ (|p| / lam)^(1/4)`` biharmonic,
  docs/method.md §2), so a radius change usually costs one proxy solve. The search stops within
  ``RADIUS_TOL`` (5%) of the radius, not the exact solve's 2%: a preview is a
  picture, and on ~2,500 vertices one proxy edge is several percent of a
  typical radius anyway.
* The proxy's solves are cold (``warm_max_support=0``): a preview depends on
  its request and on the pairs remembered, never on the path the proxy's
  solver took before, and costs the same whatever came before. Large proxy
  regions take the interior-point method (``large_region``), also when they
  cover the whole proxy: there the active-set method churns the biharmonic
  rim for 100-200 iterations.
* Whether a request needs a preview: :func:`wants_preview` (the size of the
  last exact solve when it is known, else the proxy's prediction,
  ``PreviewResult.predicted_support``).

A preview is a picture, not a result: it has no certificate, and the app
labels it as such until the exact field replaces it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from lqh.deform.deformer import Deformer
from lqh.solvers.interior import LargeRegionSettings
from lqh.solvers.settings import LocalSettings

PROXY_FACES = 5000      # the proxy's size: about 2,500 vertices, a small mesh whatever the full one's size
RADIUS_TOL = 0.05       # the proxy's radius control stops within 5% of the radius
MAX_PAIRS = 32          # (lam per unit drag, extent) pairs remembered per handle set
MAX_HANDLE_SETS = 256   # handle sets remembered (the least recently used are forgotten)
#: the proxy's local solver: cold solves only, and the interior point for every region from 500 vertices
PROXY_SETTINGS = LocalSettings(warm_max_support=0,
                               large_region=LargeRegionSettings(min_guess=500, max_guess_share=1.0))


def wants_preview(known_support, preview, threshold):
    """Whether a request is previewed: its exact solve is expected to move ``threshold`` vertices or more.

    ``known_support`` is the support of the last exact solve of the same
    request but for the drag (its handles, mode, radius or lam), or None when
    there was none. A support of 0 says nothing (the handles had not moved
    yet: a click before its drag) and counts as None. When it is known it
    decides; otherwise ``preview`` (a :class:`PreviewResult`, or None when no
    proxy is there) predicts it: the full-mesh vertices its prolonged field
    moves. A count, never a time.
    """
    if known_support:
        return known_support >= threshold
    return preview is not None and preview.predicted_support >= threshold


def next_from_pairs(remembered, trials, R, r_h, k, tol=RADIUS_TOL):
    """The next trial ``t`` of a radius search for the extent ``R``, from the ``(t, extent)`` pairs
    measured on the same handles by earlier searches (``remembered``) and by this one so far
    (``trials``; ``t`` a lam per unit drag, see ``Deformer.deform``), or None to leave the step to
    the search (no pairs yet, or the last trial moved nothing beyond the handles).

    The extent falls as ``t`` grows; by the scaling law ``extent - r_h ~ t^(-1/k)`` (``k`` 4
    biharmonic, 2 harmonic; ``r_h`` the handle group's own radius), so pairs are compared in
    log-log. The search starts from a remembered pair within ``tol`` of ``R`` when there is one
    (the nearest to ``R``), so a radius answered before gets the same ``t`` again. Otherwise,
    between the closest pairs on either side of ``R`` the next ``t`` is their interpolation; with
    pairs on one side only, the scaling law's step from the one nearest to ``R``.
    """
    if trials and trials[-1][1] <= r_h:
        return None
    near = [(abs(e - R), t) for t, e in remembered if t > 0 and abs(e - R) <= tol * R]
    if near and not trials:
        return float(min(near)[1])
    x = np.log(max(R - r_h, 1e-3 * R))
    pts = [(t, float(np.log(e - r_h))) for t, e in list(remembered) + list(trials) if e > r_h and t > 0]
    if not pts:
        return None
    big = [p for p in pts if p[1] > x]              # lam too small: the extent is too big
    small = [p for p in pts if p[1] <= x]
    if big and small:
        (t1, x1), (t2, x2) = max(big), min(small)   # the largest t too small, the smallest t too big
        if t1 < t2 and x1 > x2:
            return float(np.exp(np.log(t1) + (x - x1) / (x2 - x1) * (np.log(t2) - np.log(t1))))
    t, xe = min(big or small, key=lambda p: (abs(p[1] - x), p[0]))
    return float(t * np.exp(k * (xe - x)))


@dataclass
class PreviewResult:
    """A prolonged proxy deformation: ``V`` and ``U`` on the full mesh, and the proxy's own facts."""

    V: np.ndarray
    U: np.ndarray
    lam: float
    proxy_support: int
    proxy_vertices: int
    seconds: float
    solves: int = 0                 # proxy field solves this preview made
    radius: float = None            # the proxy field's extent, a fraction of the full mesh's diagonal
    predicted_support: int = 0      # full-mesh vertices the prolonged field moves (handles included)


class CoarseProxy:
    """A decimated copy of a mesh and the prolongation from it, to preview deformations.

    ``CoarseProxy(V, F).deform(groups, offsets, ...)`` returns a
    :class:`PreviewResult`. Meshes already at most about ``faces`` faces are
    their own proxy (the preview is then the deformation itself, uncertified).
    """

    def __init__(self, V, F, faces=PROXY_FACES, parts=None):
        import igl

        self.V = np.asarray(V, dtype=np.float64)
        self.F = np.asarray(F, dtype=np.int64)
        n = len(self.V)
        if parts is not None:                   # (Vc, Fc, P) built elsewhere (build_parts, in another process)
            self.Vc, self.Fc, self.P = parts
        elif len(self.F) <= 2 * faces:
            self.Vc, self.Fc = self.V, self.F
            self.P = sp.identity(n, format="csr")
        else:
            V3 = self.V if self.V.shape[1] == 3 else np.column_stack([self.V, np.zeros(n)])
            Vc, Fc, _, _ = igl.decimate(np.asfortranarray(V3), np.asfortranarray(self.F), int(faces))
            self.Vc = np.ascontiguousarray(Vc[:, :self.V.shape[1]])
            self.Fc = np.ascontiguousarray(Fc, dtype=np.int64)
            self.P = self._prolongation(V3, np.asarray(Vc, dtype=np.float64), self.Fc)
        self._nearest = cKDTree(self.Vc)
        self._deformers = {}
        self._pairs = {}            # (proxy handles, fixed, mode, energy, discretization, solver) -> [(t, extent)]
        self.diagonal = float(np.linalg.norm(self.V.max(axis=0) - self.V.min(axis=0))) if n else 0.0

    @staticmethod
    def build_parts(V, F, faces=PROXY_FACES):
        """``(Vc, Fc, P)`` of the proxy of ``(V, F)``: what ``CoarseProxy(V, F, parts=...)`` takes. A
        module-level entry point for a process of its own (libigl holds the GIL while it decimates)."""
        proxy = CoarseProxy(V, F, faces)
        return proxy.Vc, proxy.Fc, proxy.P

    @staticmethod
    def _prolongation(V, Vc, Fc):
        import igl

        _, face, closest = igl.point_mesh_squared_distance(V, Vc, Fc)
        tri = Fc[face]
        B = igl.barycentric_coordinates(closest, Vc[tri[:, 0]], Vc[tri[:, 1]], Vc[tri[:, 2]])
        B = np.clip(np.nan_to_num(B, nan=1.0 / 3.0), 0.0, None)
        B /= np.maximum(B.sum(axis=1, keepdims=True), 1e-300)
        rows = np.repeat(np.arange(len(V)), 3)
        return sp.csr_matrix((B.ravel(), (rows, tri.ravel())), shape=(len(V), len(Vc)))

    @property
    def n_proxy(self):
        return len(self.Vc)

    def _map(self, idx):
        return np.unique(self._nearest.query(self.V[np.asarray(idx, dtype=np.int64)])[1]).astype(np.int64)

    def _deformer(self, energy, discretization, mode, solver):
        key = (energy, discretization, solver)
        if key not in self._deformers:
            self._deformers[key] = Deformer(self.Vc, self.Fc, energy, discretization, mode, solver,
                                            settings=PROXY_SETTINGS)
        return self._deformers[key]

    def proxy_lam(self, lam, energy, discretization):
        """The proxy's lam for the full mesh's ``lam`` (the module docstring says why)."""
        if lam is None or discretization == "consistent":
            return lam
        ratio = len(self.V) / self.n_proxy
        return lam * (ratio ** 2 if energy == "biharmonic" else ratio)

    def deform(self, groups, offsets, rotations=None, fixed=(), lam=None, radius=None, mode="grouped",
               energy="biharmonic", discretization="consistent", solver="auto"):
        """Preview of ``Deformer(V, F, ...).set_handles(groups, fixed).deform(lam or radius, offsets, rotations)``."""
        import time

        t0 = time.perf_counter()
        used, cgroups = set(), []
        for g in groups:                        # each group on its own proxy vertices, none shared
            c = [v for v in self._map(g).tolist() if v not in used]
            used.update(c)
            cgroups.append(c)
        keep = [k for k, c in enumerate(cgroups) if c]
        cfixed = [v for v in (self._map(fixed).tolist() if len(fixed) else []) if v not in used]
        d = self._deformer(energy, discretization, mode, solver)
        d.set_handles([cgroups[k] for k in keep], cfixed)
        offs = np.asarray(offsets, dtype=np.float64)[keep]
        rots = None if rotations is None else [rotations[k] for k in keep]
        for k in range(len(keep)):
            d.move(k, offs[k], None if rots is None else rots[k])
        # Handles picked, not moved yet: nothing moves and nothing is shown. One such group under radius
        # control still goes to the proxy's radius control, which finds the coming drag's lam now, so
        # that the first drag step's preview makes no search.
        still = not np.any(d.handle_displacements())
        if still and not (radius is not None and mode == "grouped" and len(keep) == 1):
            U = np.zeros_like(self.V)
            return PreviewResult(V=self.V.copy(), U=U, lam=None, proxy_support=0, proxy_vertices=self.n_proxy,
                                 seconds=time.perf_counter() - t0, radius=0.0)
        if radius is not None:
            key = (tuple(tuple(cgroups[k]) for k in keep), tuple(cfixed), mode, energy, discretization, solver)
            pairs = self._pairs.pop(key, [])
            self._pairs[key] = pairs                    # the most recently used last
            while len(self._pairs) > MAX_HANDLE_SETS:
                del self._pairs[next(iter(self._pairs))]
            R = float(radius) * self.diagonal
            Xc = d.X
            r_h = max(float(np.sqrt(((Xc[cgroups[k]] - Xc[cgroups[k]].mean(axis=0)) ** 2).sum(axis=1)).max())
                      for k in keep)
            law = 4.0 if energy == "biharmonic" else 2.0
            res = d.deform(radius=R, absolute=True, mode=mode, radius_tol=RADIUS_TOL,
                           radius_guess=lambda trials: next_from_pairs(pairs, trials, R, r_h, law))
            pairs.extend(res.radius_trials)
            del pairs[:-MAX_PAIRS]
        else:
            res = d.deform(lam=self.proxy_lam(lam, energy, discretization), mode=mode)
        Uc = res.U[:, :self.V.shape[1]]
        U = np.asarray(self.P @ Uc)
        for k, g in enumerate(groups):          # the handles move exactly as asked
            if k in keep:
                g = np.asarray(g, dtype=np.int64)
                U[g] = self._handle_displacement(g, offsets[k], None if rotations is None else rotations[k])
        moved = int(np.count_nonzero(np.any(U != 0, axis=1)))
        return PreviewResult(V=self.V + U, U=U, lam=res.lam, proxy_support=int(len(res.support)),
                             proxy_vertices=self.n_proxy, seconds=time.perf_counter() - t0, solves=res.solves,
                             radius=res.extent / self.diagonal if self.diagonal else 0.0, predicted_support=moved)

    def _handle_displacement(self, g, offset, rotation):
        X = self.V[g]
        off = np.asarray(offset, dtype=np.float64)[: X.shape[1]]
        if rotation is None:
            return np.broadcast_to(off, X.shape)
        R = np.asarray(rotation, dtype=np.float64)[: X.shape[1], : X.shape[1]]
        c = X.mean(axis=0)
        return (X - c) @ R.T + c + off - X
