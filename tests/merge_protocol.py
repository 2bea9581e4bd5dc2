"""The ground-truth protocol of issue 5, shared by tests/test_merge.py and the closing table.

1. Cut a closed mesh by a plane into parts A (kept as the target) and B.
2. Perturb B near its boundary: a smooth displacement that decays with the
   geodesic (edge-path) distance from the cut, or a small rigid motion.
3. Merge B back onto A.
4. Compare with the uncut original: B's true positions are known vertex by vertex.

``python tests/merge_protocol.py`` prints the table of the closing note.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

import lqh
from lqh.merge.merging import _loop_length, boundary_loops

# (mesh, axis, quantile of that coordinate): planes that give one loop on each side
CUTS = {"decimated-knight.off": (0, 0.5), "spot.obj": (1, 0.4), "bunny.off": (1, 0.4)}


def submesh(V, F, keep):
    """Faces ``keep`` of (V, F) as a mesh of their own, vertices in the original order."""
    Fk = F[keep]
    used = np.unique(Fk)
    idx = np.full(len(V), -1, dtype=np.int64)
    idx[used] = np.arange(len(used))
    return V[used], idx[Fk], used


def cut(V, F, axis, q):
    """Split the faces by the plane ``x[axis] = quantile q`` of the vertices (by face centroid)."""
    off = np.quantile(V[:, axis], q)
    side = V[F].mean(axis=1)[:, axis] > off
    return submesh(V, F, ~side), submesh(V, F, side)


def edge_graph(V, F):
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    G = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(V), len(V))).tocsr()
    return G.maximum(G.T)


def rotation(axis, degrees):
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(degrees)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


class Case:
    """One cut mesh: A (target), B (source, unperturbed), distances from the cut."""

    def __init__(self, path, axis, q):
        m = lqh.read_mesh(path)
        (self.VA, self.FA, _), (self.VB, self.FB, _) = cut(m.V, m.F, axis, q)
        for V, F in ((self.VA, self.FA), (self.VB, self.FB)):
            if len(boundary_loops(F, V)) != 1 or connected_components(edge_graph(V, F))[0] != 1:
                raise AssertionError(f"{path}: the cut does not give two parts with one loop each")
        self.loop = boundary_loops(self.FB, self.VB)[0]
        self.length = _loop_length(self.VB[self.loop])
        self.dist = dijkstra(edge_graph(self.VB, self.FB), indices=self.loop, min_only=True)

    def smooth(self, amp=0.03, sigma=0.05):
        """B displaced by ``amp * length * exp(-(dist / (sigma length))^2) * (a smooth unit-ish field)``."""
        x = self.VB - self.VB.mean(axis=0)
        k = 2 * np.pi / self.length
        vec = np.stack([np.sin(k * x[:, 1] + 0.3), np.cos(k * x[:, 2]), np.sin(k * x[:, 0] + 1.0)], axis=1)
        fall = np.exp(-(self.dist / (sigma * self.length)) ** 2)
        return self.VB + amp * self.length * fall[:, None] * vec

    def rigid(self, degrees=3.0, shift=0.01):
        """B rotated about an oblique axis through its loop's centroid and shifted by ``shift`` loop lengths."""
        R = rotation([0.3, 1.0, 0.2], degrees)
        c = self.VB[self.loop].mean(axis=0)
        return (self.VB - c) @ R.T + c + shift * self.length * np.array([1.0, -0.5, 0.3])

    def run(self, VBp, field, align="none"):
        """Merge the perturbed B onto A; errors against the original B, relative to the loop length."""
        out, rep = lqh.merge((VBp, self.FB), (self.VA, self.FA), field=field, align=align)
        err = np.linalg.norm(out.V[rep.source_to_output] - self.VB, axis=1) / self.length
        far = self.dist > 0.2 * self.length
        return out, rep, {"moved": rep.moved_source_vertices, "of": len(self.VB), "far_vertices": int(far.sum()),
                          "far_error": float(err[far].mean()), "mean_error": float(err.mean()),
                          "max_error": float(err.max()), "seam_max_gap": rep.seam_max_gap,
                          "seam_mode": rep.seam_mode, "boundary_loops": rep.boundary_loops,
                          "lam": rep.lam, "seconds": rep.seconds}


def table(meshes_dir):
    rows = []
    for name, (axis, q) in CUTS.items():
        case = Case(Path(meshes_dir) / name, axis, q)
        for pert, align in (("smooth", "none"), ("rigid", "none"), ("rigid", "rigid")):
            VBp = case.smooth() if pert == "smooth" else case.rigid()
            for field in ("localized", "harmonic"):
                _, _, r = case.run(VBp, field, align)
                rows.append((name, pert, align, field, r))
    print("| mesh | perturbation | align | field | moved / #V(B) | mean err far (>0.2 L) | mean err | max err | "
          "gap | seam | loops | lam | s |")
    print("|---|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|---:|")
    for name, pert, align, field, r in rows:
        lam = "" if r["lam"] is None else f"{r['lam']:.3g}"
        print(f"| {name} | {pert} | {align} | {field} | {r['moved']} / {r['of']} | {r['far_error']:.2e} | "
              f"{r['mean_error']:.2e} | {r['max_error']:.2e} | {r['seam_max_gap']:g} | {r['seam_mode']} | "
              f"{r['boundary_loops']} | {lam} | {r['seconds']:.2f} |")


if __name__ == "__main__":
    table(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared" / "meshes")
