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
  and carries over as it is.

A preview is a picture, not a result: it has no certificate, and the app
labels it as such until the exact field replaces it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from lqh.deform.deformer import Deformer

PROXY_FACES = 5000      # the proxy's size: about 2,500 vertices, a small mesh whatever the full one's size


@dataclass
class PreviewResult:
    """A prolonged proxy deformation: ``V`` and ``U`` on the full mesh, and the proxy's own facts."""

    V: np.ndarray
    U: np.ndarray
    lam: float
    proxy_support: int
    proxy_vertices: int
    seconds: float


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
            self._deformers[key] = Deformer(self.Vc, self.Fc, energy, discretization, mode, solver)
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
        res = d.deform(lam=self.proxy_lam(lam, energy, discretization), radius=radius, offsets=offs,
                       rotations=rots)
        Uc = res.U[:, :self.V.shape[1]]
        U = np.asarray(self.P @ Uc)
        for k, g in enumerate(groups):          # the handles move exactly as asked
            if k in keep:
                g = np.asarray(g, dtype=np.int64)
                U[g] = self._handle_displacement(g, offsets[k], None if rotations is None else rotations[k])
        return PreviewResult(V=self.V + U, U=U, lam=res.lam, proxy_support=int(len(res.support)),
                             proxy_vertices=self.n_proxy, seconds=time.perf_counter() - t0)

    def _handle_displacement(self, g, offset, rotation):
        X = self.V[g]
        off = np.asarray(offset, dtype=np.float64)[: X.shape[1]]
        if rotation is None:
            return np.broadcast_to(off, X.shape)
        R = np.asarray(rotation, dtype=np.float64)[: X.shape[1], : X.shape[1]]
        c = X.mean(axis=0)
        return (X - c) @ R.T + c + off - X
