"""Meshes the project generates: icospheres, grids and the paper's bar."""
from __future__ import annotations

import numpy as np

__all__ = ["icosphere", "grid", "bar", "icosphere_with_vertices", "revolution_surface", "merge_demo_pair", "loop_partner",
           "blob"]


def _icosahedron():
    t = (1.0 + 5 ** 0.5) / 2.0
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    return V / np.linalg.norm(V, axis=1, keepdims=True), F


def icosphere(subdivisions=3, radius=1.0):
    """Unit icosphere with ``10 * 4**k + 2`` vertices (k=3: 642, 5: 10,242, 8: 655,362).

    Each level splits every triangle into four, sharing edge midpoints, and
    projects the new vertices to the sphere. Vertex order: the coarse vertices
    first, then the midpoints of each level.
    """
    V, F = _icosahedron()
    for _ in range(int(subdivisions)):
        n = len(V)
        e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        e.sort(axis=1)
        key = e[:, 0] * n + e[:, 1]
        uniq, inv = np.unique(key, return_inverse=True)
        mids = n + inv.reshape(3, -1).T              # midpoint of edges (01, 12, 20)
        a, b = uniq // n, uniq % n
        M = 0.5 * (V[a] + V[b])
        V = np.vstack([V, M / np.linalg.norm(M, axis=1, keepdims=True)])
        v0, v1, v2 = F[:, 0], F[:, 1], F[:, 2]
        m01, m12, m20 = mids[:, 0], mids[:, 1], mids[:, 2]
        F = np.concatenate([np.stack([v0, m01, m20], 1), np.stack([v1, m12, m01], 1),
                            np.stack([v2, m20, m12], 1), np.stack([m01, m12, m20], 1)])
    return V * radius, F


def icosphere_with_vertices(target):
    """The icosphere whose vertex count is closest to ``target``."""
    k = int(np.clip(np.round(np.log(max(target - 2, 10) / 10) / np.log(4)), 0, 9))
    return icosphere(k)


def grid(nx, ny, width=1.0, height=1.0, origin=(0.0, 0.0)):
    """Planar regular grid of ``nx * ny`` vertices on a width x height rectangle, z = 0.

    Vertex ``(i, j)`` (column i along x, row j along y) has index ``j * nx + i``.
    Each cell is split along alternating diagonals, so the mesh has no
    preferred direction.
    """
    xs = origin[0] + np.linspace(0.0, width, nx)
    ys = origin[1] + np.linspace(0.0, height, ny)
    X, Y = np.meshgrid(xs, ys)
    V = np.column_stack([X.ravel(), Y.ravel(), np.zeros(nx * ny)])
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    i, j = i.ravel(), j.ravel()
    a = j * nx + i
    b, c, d = a + 1, a + nx, a + nx + 1
    flip = (i + j) % 2 == 1
    F1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    F2 = np.where(flip[:, None], np.stack([a, d, c], 1), np.stack([b, d, c], 1))
    return V, np.concatenate([F1, F2]).astype(np.int64)


def bar(nx=81, ny=9, length=8.0, width=1.0):
    """The paper's Fig. 1 domain: an 8 x 1 bar as a regular grid (81 x 9 by default)."""
    return grid(nx, ny, length, width)


def blob(subdivisions=5):
    """The app's default mesh: an icosphere pushed out by a few smooth bumps (10,242 vertices at k=5).

    Deterministic, so ``assets/blob.obj`` can be regenerated and checked:
    ``r = 1 + sum_j a_j exp(-(angle to c_j / s_j)^2)``, stretched along y.
    """
    V, F = icosphere(subdivisions)
    bumps = [((0.0, 1.0, 0.0), 0.35, 0.5), ((0.8, 0.2, 0.55), 0.25, 0.35), ((-0.7, 0.1, 0.7), 0.2, 0.3),
             ((0.0, -0.6, -0.8), 0.15, 0.45), ((-0.5, -0.8, 0.3), 0.18, 0.3)]
    r = np.ones(len(V))
    for c, a, s in bumps:
        c = np.asarray(c) / np.linalg.norm(c)
        ang = np.arccos(np.clip(V @ c, -1.0, 1.0))
        r += a * np.exp(-(ang / s) ** 2)
    out = V * r[:, None]
    out[:, 1] *= 1.3
    return out, F


def _ring_heights(z, r, n_theta, pole):
    """Arc-length positions of the rings along the profile, spaced like the ring's edge length.

    The spacing at a ring of radius r is ``2 pi r / n_theta`` (square-ish
    cells, near-equilateral triangles), clipped below so a pole is reached.
    """
    seg = np.hypot(np.diff(z), np.diff(r))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    out = [0.0]
    while True:
        rad = np.interp(out[-1], s, r)
        step = max(2 * np.pi * rad / n_theta, total / 400.0)
        nxt = out[-1] + step
        if nxt >= total - 0.5 * step:
            break
        out.append(nxt)
    if not pole:
        out.append(total)
    out = np.asarray(out)
    if pole:   # stretch so the last ring sits one step before the pole
        rad = np.interp(out[-1], s, r)
        out *= (total - 0.5 * max(2 * np.pi * rad / n_theta, total / 400.0)) / max(out[-1], 1e-300)
    return s, out


def revolution_surface(z, r, n_theta, pole_at_start=False, pole_at_end=False, relief=None):
    """A triangulated surface of revolution about the z axis, open where it has no pole.

    Parameters
    ----------
    z, r : (k,) float arrays
        The profile curve (height, radius), finely sampled; a pole is where
        ``r`` is 0 at an end.
    n_theta : int
        Vertices per ring.
    pole_at_start, pole_at_end : bool
        Close that end with a single pole vertex and a fan of triangles.
        An end without a pole is an open boundary loop.
    relief : callable, optional
        ``relief(theta, z) -> dr``, added to the radius (features such as a
        nose), vectorised.

    Returns
    -------
    V : (n, 3) float, F : (m, 3) int
        Faces oriented with normals pointing away from the axis.
    """
    z = np.asarray(z, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    s, rings = _ring_heights(z, r, n_theta, pole=pole_at_end)
    if pole_at_start:
        rings = rings[1:]
    zr = np.interp(rings, s, z)
    rr = np.interp(rings, s, r)
    nr = len(rings)
    theta = 2 * np.pi * np.arange(n_theta) / n_theta
    T, Zg = np.meshgrid(theta, zr)                         # (nr, n_theta)
    Rg = np.repeat(rr[:, None], n_theta, axis=1)
    if relief is not None:
        # half-step twist of every other ring: more even triangles
        Rg = Rg + relief(T, Zg)
    T = T + (np.pi / n_theta) * (np.arange(nr) % 2)[:, None]
    V = np.column_stack([(Rg * np.cos(T)).ravel(), (Rg * np.sin(T)).ravel(), Zg.ravel()])
    faces = []
    i = np.arange(n_theta)
    for j in range(nr - 1):
        a, b = j * n_theta + i, j * n_theta + (i + 1) % n_theta
        c, d = b + n_theta, a + n_theta
        if j % 2 == 0:       # ring j+1 is twisted forward: diagonals a-c
            faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
        else:                # ring j is twisted forward: diagonals b-d
            faces += [np.stack([a, b, d], 1), np.stack([b, c, d], 1)]
    Vs = [V]
    if pole_at_start:
        p = len(V)
        Vs.append([[0.0, 0.0, z[0]]])
        faces.append(np.stack([np.full(n_theta, p), (i + 1) % n_theta, i], 1))
    if pole_at_end:
        p = sum(len(x) for x in Vs)
        Vs.append([[0.0, 0.0, z[-1]]])
        last = (nr - 1) * n_theta
        faces.append(np.stack([last + i, last + (i + 1) % n_theta, np.full(n_theta, p)], 1))
    return np.vstack(Vs), np.concatenate(faces).astype(np.int64)


def _profile(zk, rk, samples=400):
    """A smooth profile through control points (monotone cubic, no overshoot)."""
    from scipy.interpolate import PchipInterpolator

    t = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(zk), np.diff(rk)))])
    u = np.linspace(0.0, t[-1], samples)
    return PchipInterpolator(t, zk)(u), PchipInterpolator(t, rk)(u)


def merge_demo_pair(n_theta_body=48, n_theta_head=40):
    """The merging demo: a body with an open neck and a head whose open neck does not fit.

    The body (a rounded torso narrowing to a neck of radius 0.25 at
    ``z = 2``, open there) is closed at the bottom. The head (a skull with a
    nose and a mouth groove, on a neck of radius 0.21) is closed at the top
    and open at the bottom of its neck. The head is tilted by 8 degrees,
    shifted sideways by 0.04 and lifted 0.05 above the body's neck, and its
    rings have a different vertex count (``n_theta_head`` against
    ``n_theta_body``), so merging has to match loops of different sizes and
    absorb a real mismatch. The defaults give 2,737 and 1,841 vertices.

    Returns
    -------
    body, head : (V, F) pairs
        Closed apart from the neck loop; faces oriented outward.

    Examples
    --------
    >>> body, head = merge_demo_pair()
    >>> len(body[0]) > 1000 and len(head[0]) > 1000
    True
    """
    z, r = _profile(np.array([0.0, 0.04, 0.35, 0.9, 1.35, 1.62, 1.78, 1.9, 2.0]),
                    np.array([0.0, 0.42, 0.74, 0.8, 0.72, 0.45, 0.27, 0.25, 0.25]))
    body = revolution_surface(z, r, n_theta_body, pole_at_start=True)

    def relief(theta, zz):
        dth = np.angle(np.exp(1j * theta))                 # angle to the face direction (+x), in (-pi, pi]
        nose = 0.10 * np.exp(-(dth / 0.22) ** 2 - ((zz - 0.78) / 0.09) ** 2)
        mouth = -0.035 * np.exp(-(dth / 0.45) ** 2 - ((zz - 0.56) / 0.035) ** 2)
        return nose + mouth

    z, r = _profile(np.array([0.0, 0.16, 0.32, 0.48, 0.72, 0.98, 1.16, 1.26]),
                    np.array([0.21, 0.21, 0.3, 0.48, 0.52, 0.43, 0.24, 0.0]))
    Vh, Fh = revolution_surface(z, r, n_theta_head, pole_at_end=True, relief=relief)
    a = np.radians(8.0)
    Ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    Vh = Vh @ Ry.T + np.array([0.04, 0.0, 2.05])
    return body, (Vh, Fh)
