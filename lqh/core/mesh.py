"""Triangle meshes: reading, writing and checking them.

A mesh is a pair of arrays, ``V`` of shape ``(n, 3)`` (float64 vertex
positions) and ``F`` of shape ``(m, 3)`` (int64 vertex indices, 0-based), held
by the frozen :class:`Mesh` dataclass.

Reading
-------
:func:`read_mesh` reads OBJ, OFF, PLY (ascii, binary little and big endian)
and STL (ascii and binary) with its own numpy parsers, which are vectorized so
that a mesh with a million vertices loads in a few seconds. Every problem is
reported as a one-line :class:`~lqh.errors.MeshError` that names the file and,
where possible, the line, vertex or face. Vertex and face numbers in messages
are 0-based positions in ``V`` and ``F``; line numbers are 1-based.

* The vertex order of the file is kept exactly: vertices are never merged,
  moved, reordered or dropped (STL is the exception, see below).
* Polygons (quads, n-gons) are split into a fan of triangles
  ``(v0, vi, vi+1)`` in file order. Repeated vertices of a polygon are dropped
  first; a polygon with fewer than 3 distinct vertices is an error.
* STL stores a soup of triangles without vertex identity: corners with
  bit-identical coordinates are welded into one vertex, numbered in the order
  of their first appearance.
* 2D data (arrays with 2 columns) gets ``z = 0``. A mesh whose ``z`` is exactly
  0 everywhere is flagged ``planar``.

Checking
--------
:func:`validate_mesh` (and :func:`read_mesh` unless ``validate=False``)
rejects meshes that would break the cotangent Laplacian: non-finite
coordinates, indices out of range, faces that repeat a vertex, faces of zero
area (``2*area <= 1e-12 * longest_edge**2``, whose cotangent weights are
infinite), duplicate faces (same vertex set) and non-manifold edges (an edge
shared by more than two faces).

Unreferenced vertices and several components
--------------------------------------------
*Unreferenced vertices* (vertices that no face uses) are allowed and kept, so
indices into ``V`` stay valid. They are never moved by a deformation, carry
no field value of their own and are excluded from every linear solve (they
have no row in the Laplacian). :attr:`Mesh.unreferenced` lists them.

*Several connected components* are allowed too. Each component is solved
with the handles that lie on it; a component without any handle has nothing
to pull it away from the rest state, so its field stays at zero (its vertices
do not move).

Writing
-------
:func:`write_mesh` writes OBJ, OFF, PLY (binary little endian, float64) and
ASCII STL. Text formats use 17 significant digits so float64 coordinates
survive a round trip bit for bit. The write is atomic: a temporary file in the
destination folder is renamed over the target only once it is complete.
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
import tempfile
import warnings
import weakref
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from lqh.errors import MeshError

__all__ = [
    "Mesh",
    "read_mesh",
    "write_mesh",
    "validate_mesh",
    "mesh_hash",
    "check_memory",
    "mem_available",
    "SUPPORTED_EXTENSIONS",
    "AREA_TOLERANCE",
]

#: File extensions that :func:`read_mesh` and :func:`write_mesh` understand.
SUPPORTED_EXTENSIONS = (".obj", ".off", ".ply", ".stl")

#: A face is rejected as zero-area when ``2*area <= AREA_TOLERANCE * longest_edge**2``.
AREA_TOLERANCE = 1e-12

_SUPPORTED = ", ".join(SUPPORTED_EXTENSIONS)


# --------------------------------------------------------------------------
# The Mesh object
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Parameters
    ----------
    V : numpy.ndarray, shape (n, 3) or (n, 2)
        Vertex positions. Stored as a C-contiguous float64 ``(n, 3)`` array;
        two columns are padded with ``z = 0``.
    F : numpy.ndarray, shape (m, 3)
        Triangles as 0-based vertex indices, stored as C-contiguous int64.
    path : str or None
        The file the mesh was read from, if any.
    planar : bool
        True when the input had two columns or ``z == 0`` everywhere. It is
        set automatically when ``z`` is exactly zero, so passing it is only
        needed to force the flag.

    Notes
    -----
    The constructor only converts dtypes and shapes; use
    :meth:`from_arrays` or :func:`validate_mesh` for the full checks. Two
    meshes compare equal only if they are the same object (arrays have no
    single truth value); compare ``mesh_hash`` values to compare contents.
    """

    V: np.ndarray
    F: np.ndarray
    path: str | None = None
    planar: bool = False

    def __post_init__(self) -> None:
        V = np.asarray(self.V)
        planar = bool(self.planar)
        if V.ndim == 2 and V.shape[1] == 2:
            V = np.column_stack([V.astype(np.float64), np.zeros(len(V))])
            planar = True
        if V.ndim != 2 or V.shape[1] != 3:
            raise MeshError(f"V should have shape (n,3) or (n,2), got {_shape(V)}")
        V = np.ascontiguousarray(V, dtype=np.float64)
        F = np.asarray(self.F)
        if F.ndim != 2 or F.shape[1] != 3:
            raise MeshError(f"F should have shape (m,3), got {_shape(F)}")
        F = np.ascontiguousarray(F, dtype=np.int64)
        if not planar and len(V) and not np.any(V[:, 2]):
            planar = True
        object.__setattr__(self, "V", V)
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "planar", planar)
        if self.path is not None:
            object.__setattr__(self, "path", os.fspath(self.path))

    @classmethod
    def from_arrays(cls, V, F, *, path: str | None = None) -> "Mesh":
        """Build a mesh from arrays after the full :func:`validate_mesh` checks.

        Parameters
        ----------
        V : array_like, shape (n, 3) or (n, 2)
            Vertex positions.
        F : array_like, shape (m, 3)
            Triangles (integer, or float with integral values).
        path : str or None
            Recorded as :attr:`path`.

        Returns
        -------
        Mesh

        Raises
        ------
        MeshError
            If the arrays fail a check of :func:`validate_mesh`.
        """
        planar = np.ndim(V) == 2 and np.shape(V)[1] == 2
        V, F = validate_mesh(V, F)
        mesh = cls(V, F, path=path, planar=planar)
        _remember_valid(mesh.V, mesh.F)
        return mesh

    @property
    def n_vertices(self) -> int:
        """int: Number of vertices ``n`` (rows of ``V``), unreferenced ones included."""
        return int(self.V.shape[0])

    @property
    def n_faces(self) -> int:
        """int: Number of triangles ``m`` (rows of ``F``)."""
        return int(self.F.shape[0])

    @cached_property
    def unreferenced(self) -> np.ndarray:
        """numpy.ndarray, shape (k,), int64: Sorted indices of the vertices no face uses."""
        used = np.zeros(self.n_vertices, dtype=bool)
        used[self.F.ravel()] = True
        return np.flatnonzero(~used).astype(np.int64)

    @cached_property
    def bbox_diagonal(self) -> float:
        """float: Length of the diagonal of the axis-aligned bounding box of ``V``."""
        if self.n_vertices == 0:
            return 0.0
        return float(np.linalg.norm(self.V.max(axis=0) - self.V.min(axis=0)))

    def __repr__(self) -> str:
        where = f", path={self.path!r}" if self.path else ""
        return (f"Mesh(n_vertices={self.n_vertices}, n_faces={self.n_faces}"
                f"{where}, planar={self.planar})")


def mesh_hash(V, F) -> str:
    """SHA-256 of a mesh's arrays, for session files.

    The digest covers a short tag, the two shapes, then the bytes of ``V`` as
    little-endian float64 and of ``F`` as little-endian int64 (C order).
    Two-column ``V`` is padded with ``z = 0`` first, so the hash equals that
    of the validated arrays.

    Parameters
    ----------
    V : array_like, shape (n, 3) or (n, 2)
        Vertex positions.
    F : array_like, shape (m, 3)
        Triangles.

    Returns
    -------
    str
        64 hexadecimal characters.
    """
    V = np.asarray(V, dtype=np.float64)
    if V.ndim == 2 and V.shape[1] == 2:
        V = np.column_stack([V, np.zeros(len(V))])
    F = np.asarray(F)
    if F.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            F = F.astype(np.int64)
    V = np.ascontiguousarray(V, dtype="<f8")
    F = np.ascontiguousarray(F, dtype="<i8")
    h = hashlib.sha256()
    h.update(b"lqh-mesh-v1\0")
    h.update(np.array(V.shape + F.shape, dtype="<i8").tobytes())
    h.update(V.tobytes())
    h.update(F.tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------
# Error messages
# --------------------------------------------------------------------------


def _shape(a) -> str:
    return "(" + ",".join(str(s) for s in np.shape(a)) + ("," if np.ndim(a) == 1 else "") + ")"


def _num(x) -> str:
    """A number as in the data: integers without '.0'."""
    x = float(x) if not isinstance(x, (int, np.integer)) else int(x)
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return repr(x) if isinstance(x, float) else str(x)


def _show(tok, limit: int = 40) -> str:
    s = tok.decode("utf-8", "replace") if isinstance(tok, (bytes, bytearray)) else str(tok)
    if len(s) > limit:
        s = s[:limit] + "..."
    return repr(s)


class _Where:
    """Names the file, the vertices and the faces in error messages."""

    def __init__(self, name: str | None = None):
        self.name = name
        self.vertex_lines: np.ndarray | None = None  # 1-based line of vertex i
        self.face_lines: np.ndarray | None = None  # 1-based line of source face j
        self.face_src: np.ndarray | None = None  # source face of triangle t

    def err(self, msg: str) -> MeshError:
        return MeshError(f"{self.name}: {msg}" if self.name else msg)

    def vertex(self, i: int) -> str:
        s = f"vertex {i}"
        if self.vertex_lines is not None and 0 <= i < len(self.vertex_lines):
            s += f" (line {self.vertex_lines[i]})"
        return s

    def face(self, t: int) -> str:
        s = f"face {t}"
        src = t
        split = False
        if self.face_src is not None:
            src = int(self.face_src[t])
            fs = self.face_src
            split = (t > 0 and fs[t - 1] == src) or (t + 1 < len(fs) and fs[t + 1] == src)
        if self.face_lines is not None and 0 <= src < len(self.face_lines):
            line = int(self.face_lines[src])
            s += f" (from the polygon on line {line})" if split else f" (line {line})"
        elif split:
            s += f" (from polygon {src} of the file)"
        return s


# --------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------


def _check_arrays(V, F, where: _Where) -> tuple[np.ndarray, np.ndarray]:
    """Shapes, dtypes, finiteness and index range; returns (n,3) float64, (m,3) int64."""
    try:
        V = np.asarray(V)
    except (ValueError, TypeError) as e:
        raise where.err(f"V is not a rectangular numeric array ({e})") from None
    if V.dtype.kind not in "iuf":
        try:
            if V.dtype.kind in "bcSUV":
                raise TypeError
            V = V.astype(np.float64)
        except (ValueError, TypeError):
            raise where.err(f"V should hold real numbers, got dtype {V.dtype}") from None
    if V.ndim != 2 or V.shape[1] not in (2, 3):
        if V.size == 0:
            raise where.err("mesh has no vertices")
        raise where.err(f"V should have shape (n,3) or (n,2), got {_shape(V)}")
    if V.shape[0] == 0:
        raise where.err("mesh has no vertices")
    with np.errstate(invalid="ignore", over="ignore"):  # NaN payloads, float128 overflow
        V = np.ascontiguousarray(V, dtype=np.float64)
    finite = np.isfinite(V).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        coords = ", ".join(_num(x) if np.isfinite(x) else str(x) for x in V[i])
        raise where.err(f"{where.vertex(i)} has a non-finite coordinate ({coords})")
    if V.shape[1] == 2:
        V = np.column_stack([V, np.zeros(len(V))])

    try:
        F = np.asarray(F)
    except (ValueError, TypeError) as e:
        raise where.err(f"F is not a rectangular integer array ({e})") from None
    if F.dtype.kind not in "iuf":
        try:
            if F.dtype.kind in "bcSUV":
                raise TypeError
            F = F.astype(np.float64)
        except (ValueError, TypeError):
            raise where.err(f"F should hold integer vertex indices, got dtype {F.dtype}") from None
    if F.ndim != 2 or F.shape[1] != 3:
        if F.size == 0:
            raise where.err("mesh has no faces")
        raise where.err(f"F should have shape (m,3), got {_shape(F)}")
    if F.shape[0] == 0:
        raise where.err("mesh has no faces")
    n = V.shape[0]
    if F.dtype.kind == "f":
        ok = np.isfinite(F) & (F == np.round(F))
        if not ok.all():
            t, c = np.unravel_index(int(np.argmin(ok.ravel())), F.shape)
            raise where.err(f"{where.face(int(t))} has a non-integer vertex index {_num(F[t, c])}")
        big = np.abs(F) >= 2.0**62
        if big.any():
            t, c = np.unravel_index(int(np.argmax(big.ravel())), F.shape)
            raise where.err(f"{where.face(int(t))} references vertex {_num(F[t, c])}, "
                            f"but there are only {n} vertices (valid indices are 0..{n - 1})")
    elif F.dtype == np.uint64 and F.max() > np.iinfo(np.int64).max:
        t, c = np.unravel_index(int(np.argmax(F.ravel())), F.shape)
        raise where.err(f"{where.face(int(t))} references vertex {int(F[t, c])}, "
                        f"but there are only {n} vertices (valid indices are 0..{n - 1})")
    F = np.ascontiguousarray(F, dtype=np.int64)
    neg = F < 0
    if neg.any():
        t, c = np.unravel_index(int(np.argmax(neg.ravel())), F.shape)
        raise where.err(f"{where.face(int(t))} has a negative vertex index {int(F[t, c])}")
    big = F >= n
    if big.any():
        t, c = np.unravel_index(int(np.argmax(big.ravel())), F.shape)
        raise where.err(f"{where.face(int(t))} references vertex {int(F[t, c])}, "
                        f"but there are only {n} vertices (valid indices are 0..{n - 1})")
    return V, F


def _area_terms(V: np.ndarray, F: np.ndarray, chunk: int = 1 << 18):
    """Twice the area and the squared longest edge of every face, both divided by
    the square of the face's largest edge-vector component (no overflow or underflow;
    the ratio of the two is what the zero-area test needs). Also returns that scale."""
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
            twice[s:s + chunk] = np.sqrt(cx * cx + cy * cy + cz * cz)
            e2 = e1 - e0
            l0 = np.einsum("ij,ij->i", e0, e0)
            l1 = np.einsum("ij,ij->i", e1, e1)
            l2 = np.einsum("ij,ij->i", e2, e2)
            longest2[s:s + chunk] = np.maximum(np.maximum(l0, l1), l2)
            scale[s:s + chunk] = sc
    return twice, longest2, scale


def _check_quality(V: np.ndarray, F: np.ndarray, where: _Where) -> None:
    """Repeated vertices, zero area, duplicate faces, non-manifold edges."""
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    rep = (a == b) | (b == c) | (a == c)
    if rep.any():
        t = int(np.argmax(rep))
        f = F[t]
        v = f[0] if f[0] in (f[1], f[2]) else f[1]
        raise where.err(f"{where.face(t)} uses vertex {v} twice (vertices {f[0]}, {f[1]}, {f[2]}); "
                        "a triangle needs 3 different vertices")

    twice_area, longest2, scale = _area_terms(V, F)
    flat = twice_area <= AREA_TOLERANCE * longest2
    if flat.any():
        t = int(np.argmax(flat))
        f = F[t]
        if twice_area[t] == 0:
            what = f"zero area (vertices {f[0]}, {f[1]}, {f[2]})"
        else:
            what = (f"near-zero area (vertices {f[0]}, {f[1]}, {f[2]}; "
                    f"2*area/longest_edge^2 = {twice_area[t] / longest2[t]:.3g} <= {AREA_TOLERANCE:g})")
        raise where.err(f"{where.face(t)} has {what}; cotangent weights would be infinite")

    S = np.sort(F, axis=1)
    # hash the sorted rows (wrapping uint64 arithmetic), then confirm equal hashes exactly
    U = S.view(np.uint64)
    h = (U[:, 0] * np.uint64(0x9E3779B97F4A7C15) + U[:, 1]) * np.uint64(0xC2B2AE3D27D4EB4F) + U[:, 2]
    order = np.argsort(h, kind="stable")
    hs = h[order]
    cand = np.flatnonzero(hs[1:] == hs[:-1])
    if len(cand):
        same = (S[order[cand]] == S[order[cand + 1]]).all(axis=1)
        if same.any():
            k = cand[same]
            pairs = np.sort(np.stack([order[k], order[k + 1]], axis=1), axis=1)
            j = int(np.argmin(pairs[:, 1]))
            t0, t1 = int(pairs[j, 0]), int(pairs[j, 1])
            s = S[t0]
            raise where.err(f"{where.face(t1)} duplicates {where.face(t0)} (same vertices {s[0]}, {s[1]}, "
                            f"{s[2]}); duplicate faces are not allowed")

    n = np.int64(V.shape[0])
    G = np.roll(F, -1, axis=1)  # edges (0,1), (1,2), (2,0) of every face
    key = (np.minimum(F, G) * n + np.maximum(F, G)).ravel()
    sk = np.sort(key)
    over = sk[2:] == sk[:-2]
    if over.any():
        k0 = sk[int(np.argmax(over))]
        faces = np.flatnonzero(key == k0) // 3
        lo, hi = divmod(int(k0), int(n))
        names = ", ".join(where.face(int(t)) for t in faces[:6])
        if len(faces) > 6:
            names += f", and {len(faces) - 6} more"
        raise where.err(f"edge ({lo}, {hi}) is shared by {len(faces)} faces ({names}); "
                        "an edge may belong to at most 2 faces (the mesh is not edge-manifold)")


def validate_mesh(V, F, *, name: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Check mesh arrays and return them in canonical form.

    Parameters
    ----------
    V : array_like, shape (n, 3) or (n, 2)
        Vertex positions; two columns are padded with ``z = 0``.
    F : array_like, shape (m, 3)
        Triangles as 0-based vertex indices. Integer arrays, and float arrays
        whose values are all integral, are accepted.
    name : str, optional
        Prefix for error messages (e.g. a file name).

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64, C-contiguous
    F : numpy.ndarray, shape (m, 3), int64, C-contiguous
        May share memory with the inputs when no conversion was needed.

    Raises
    ------
    MeshError
        For a wrong shape or dtype, no vertices or faces, a NaN or Inf
        coordinate, a negative, out-of-range or non-integer index, a face
        that repeats a vertex, a face of zero area
        (``2*area <= 1e-12 * longest_edge**2``), two faces with the same vertex
        set, or an edge shared by more than two faces.
    """
    where = _Where(name)
    V, F = _check_arrays(V, F, where)
    if not is_known_valid(V, F):
        _check_quality(V, F, where)
        _remember_valid(V, F)
    return V, F


# Arrays that passed the quality checks, so that a mesh read by read_mesh and
# handed to build_energy is not checked twice (the checks cost ~1.6 s on a
# 1M-vertex mesh). Keyed by object identity and held by weak references: an
# array that is garbage-collected drops out, and a new array at the same
# address is not mistaken for it. The cheap structural checks (finite
# coordinates, indices in range) are never skipped.
_VALID: dict = {}


def _remember_valid(V: np.ndarray, F: np.ndarray) -> None:
    key = (id(V), id(F))

    def drop(_ref, key=key):
        _VALID.pop(key, None)

    try:
        _VALID[key] = (weakref.ref(V, drop), weakref.ref(F, drop), V.shape, F.shape)
    except TypeError:  # pragma: no cover - arrays always support weak references
        pass


def is_known_valid(V, F) -> bool:
    """True if these exact array objects passed :func:`validate_mesh` (same shapes)."""
    entry = _VALID.get((id(V), id(F)))
    return (entry is not None and entry[0]() is V and entry[1]() is F
            and entry[2] == np.shape(V) and entry[3] == np.shape(F))


# --------------------------------------------------------------------------
# Memory guard
# --------------------------------------------------------------------------

#: Where :func:`mem_available` reads ``MemAvailable`` (tests point it at a fake file).
MEMINFO = "/proc/meminfo"

# Peak bytes of the Python heap per byte of file while read_mesh parses it
# (measured with tracemalloc on icospheres of 40k and 160k vertices: OBJ 5-6,
# binary PLY 9-10), with some headroom.
_READ_BYTES_PER_FILE_BYTE = {"text": 7.0, "binary": 12.0}


def mem_available() -> int | None:
    """Bytes of memory available to a new allocation (``MemAvailable``), or None if unknown."""
    try:
        with open(MEMINFO) as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    parts = line.split()
                    return int(parts[1]) * (1024 if parts[2:3] == ["kB"] else 1)
    except (OSError, ValueError, IndexError):
        return None
    return None


def _gb(x: float) -> str:
    return f"{x / 1e9:.2f} GB" if x >= 1e8 else f"{x / 1e6:.0f} MB"


def check_memory(need: float, what: str) -> None:
    """Raise :class:`MeshError` if ``need`` bytes exceed the available memory.

    ``what`` names the step ("reading big.obj (2.1 GB)"). Does nothing when the
    available memory is unknown (no ``/proc/meminfo``).
    """
    avail = mem_available()
    if avail is not None and need > avail:
        raise MeshError(f"{what} needs about {_gb(need)} of memory, but only {_gb(avail)} is available "
                        f"(MemAvailable in {MEMINFO}); use a smaller mesh or free some memory")


# --------------------------------------------------------------------------
# Text parsing machinery (vectorized)
# --------------------------------------------------------------------------

_WS = np.zeros(256, dtype=bool)
_WS[[9, 10, 11, 12, 13, 32]] = True


def _whitespace(a: np.ndarray) -> np.ndarray:
    """Mask of the ASCII whitespace bytes (space, \\t, \\n, \\v, \\f, \\r) of ``a``."""
    ws = a == 32
    ws |= (a >= 9) & (a <= 13)
    return ws


def _looks_binary(data: bytes) -> bool:
    """True if the start of the file is not text (NUL bytes or control characters)."""
    head = data[:8192]
    if b"\0" in head:
        return True
    a = np.frombuffer(head, dtype=np.uint8)
    ctrl = np.count_nonzero((a < 32) & ~_WS[a]) + np.count_nonzero(a == 127)
    return ctrl > max(2, len(a) // 100)


def _blank_ranges(a: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> None:
    """Overwrite the disjoint byte ranges [starts, ends) of ``a`` with spaces."""
    if len(starts) == 0:
        return
    lens = ends - starts
    total = int(lens.sum())
    if total < len(a) // 16:  # few bytes: index them directly
        if (lens == lens[0]).all():
            pos = (starts[:, None] + np.arange(int(lens[0]))).ravel()
        else:
            pos = np.repeat(starts, lens) + (np.arange(total) - np.repeat(np.cumsum(lens) - lens, lens))
        a[pos] = 32
        return
    d = np.zeros(len(a) + 1, dtype=np.int8)
    d[starts] += 1
    d[ends] -= 1
    a[np.cumsum(d[:-1], dtype=np.int8) > 0] = 32


def _fromstring(buf: bytes, dtype, expected: int):
    """Parse whitespace-separated numbers; None unless exactly ``expected`` parse cleanly."""
    if expected == 0:
        return np.zeros(0, dtype=dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            out = np.fromstring(buf, dtype=dtype, sep=" ")
        except (ValueError, DeprecationWarning, RuntimeWarning):
            return None
    return out if out.size == expected else None


class _Text:
    """A text file split into lines and whitespace-separated tokens, with numpy."""

    def __init__(self, data: bytes, comment: bytes | None = None):
        self.data = data
        a = np.frombuffer(data, dtype=np.uint8).copy()
        nl = np.flatnonzero(a == 10)
        self.nl = nl
        self.starts = np.concatenate(([0], nl + 1))
        self.ends = np.concatenate((nl, [len(a)]))
        self.nlines = len(self.starts)
        if comment is not None:
            c = np.flatnonzero(a == ord(comment))
            if len(c):
                cl = np.searchsorted(nl, c)
                first = np.concatenate(([True], cl[1:] != cl[:-1]))
                _blank_ranges(a, c[first], self.ends[cl[first]])
        self.a = a
        ws = _whitespace(a)
        st = ~ws
        st[1:] &= ws[:-1]
        en = ~ws
        en[:-1] &= ws[1:]
        del ws
        self.tok = np.flatnonzero(st)
        del st
        self.tok_end = np.flatnonzero(en) + 1
        del en
        fi = np.searchsorted(self.tok, self.starts)  # first token at or after each line start
        self.count = np.diff(np.append(fi, len(self.tok)))
        self.first_tok = np.where(self.count > 0, fi, -1)

    def tok_line(self, k: int) -> int:
        """0-based line of token ``k``."""
        return int(np.searchsorted(self.nl, self.tok[k]))

    # lines ---------------------------------------------------------------
    def lines_with_first(self, word: bytes) -> np.ndarray:
        """Indices of the lines whose first token is exactly ``word``."""
        has = np.flatnonzero(self.first_tok >= 0)
        ft = self.first_tok[has]
        s = self.tok[ft]
        ok = (self.tok_end[ft] - s) == len(word)
        for k, ch in enumerate(word):
            pos = np.minimum(s + k, len(self.a) - 1)
            ok &= self.a[pos] == ch
        return has[ok]

    def blank_first(self, lines: np.ndarray) -> None:
        """Blank the first token of each of ``lines``."""
        ft = self.first_tok[lines]
        _blank_ranges(self.a, self.tok[ft], self.tok_end[ft])

    def lines_bytes(self, lines: np.ndarray) -> bytes:
        """The (possibly blanked) text of ``lines``, newline-separated."""
        if len(lines) == 0:
            return b""
        lo, hi = int(lines[0]), int(lines[-1])
        if hi - lo + 1 == len(lines):
            return self.a[self.starts[lo]:self.ends[hi]].tobytes()
        m = np.zeros(self.nlines, dtype=bool)
        m[lines] = True
        lengths = self.ends - self.starts + 1
        lengths[-1] -= 1
        return self.a[np.repeat(m, lengths)].tobytes()

    def line_tokens(self, i: int) -> list[bytes]:
        """The tokens of line ``i`` after comment removal (slow, for messages)."""
        return self.a[self.starts[i]:self.ends[i]].tobytes().split()

    def tokens_bytes(self, t0: int, t1: int) -> bytes:
        """The text spanning tokens ``t0..t1-1``."""
        if t1 <= t0:
            return b""
        return self.a[self.tok[t0]:self.tok_end[t1 - 1]].tobytes()

    def token(self, t: int) -> bytes:
        return self.a[self.tok[t]:self.tok_end[t]].tobytes()


def _bad_number(tok: bytes, integer: bool) -> str:
    """Describe why a token is not a usable number."""
    try:
        x = float(tok)
    except ValueError:
        return f"{_show(tok)} is not a number"
    if integer and not x.is_integer():
        return f"{_show(tok)} is not an integer"
    return f"{_show(tok)} is not a valid number here"


def _find_bad_token(text: _Text, lines, skip: int, integer: bool, where: _Where, what: str):
    """Raise a MeshError for the first token in ``lines`` that does not parse."""
    for i in lines:
        for tok in text.line_tokens(int(i))[skip:]:
            try:
                if integer:
                    int(tok)
                else:
                    float(tok)
            except ValueError:
                raise where.err(f"line {int(i) + 1}: {what} {_bad_number(tok, integer)}") from None
    raise where.err(f"cannot parse the {what}s")  # pragma: no cover - defensive


def _fan(vals: np.ndarray, counts: np.ndarray, where: _Where, label) -> tuple[np.ndarray, np.ndarray | None]:
    """Fan-triangulate polygons stored flat in ``vals`` with ``counts`` corners each.

    Returns ``F (T, 3)`` and the source polygon of each triangle (None when
    every polygon is a triangle). Polygons with more than 3 corners lose
    repeated vertices first; ``label(j)`` names polygon ``j`` in errors.
    """
    nf = len(counts)
    counts = counts.astype(np.int64)
    short = counts < 3
    if short.any():
        j = int(np.argmax(short))
        raise where.err(f"{label(j)}: a face needs at least 3 vertices, got {int(counts[j])}")
    if (counts == 3).all():
        return vals.reshape(nf, 3), None
    offs = np.cumsum(counts) - counts
    seg = np.repeat(np.arange(nf), counts)
    poly = counts[seg] > 3
    if poly.any():
        # drop repeated corners of polygons (keep first occurrence)
        pi = np.flatnonzero(poly)
        o = np.lexsort((vals[pi], seg[pi]))
        sp, sv = seg[pi][o], vals[pi][o]
        dup = np.concatenate(([False], (sp[1:] == sp[:-1]) & (sv[1:] == sv[:-1])))
        if dup.any():
            drop = pi[o[dup]]
            keep = np.ones(len(vals), dtype=bool)
            keep[drop] = False
            counts = counts - np.bincount(seg[drop], minlength=nf)
            vals = vals[keep]
            short = counts < 3
            if short.any():
                j = int(np.argmax(short))
                raise where.err(f"{label(j)}: the polygon has fewer than 3 distinct vertices")
            offs = np.cumsum(counts) - counts
    ntri = counts - 2
    src = np.repeat(np.arange(nf), ntri)
    k = np.arange(len(src)) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = offs[src]
    F = np.stack([vals[base], vals[base + k + 1], vals[base + k + 2]], axis=1)
    return F, src


def _gather_offsets(counts: np.ndarray, offs: np.ndarray, skip: int = 0) -> np.ndarray:
    """Positions ``offs[j] + skip + 0..counts[j]-1`` for every j, concatenated."""
    total = int(counts.sum())
    rel = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(offs + skip, counts) + rel


# --------------------------------------------------------------------------
# OBJ
# --------------------------------------------------------------------------


def _first_of_slashed(text: bytes, ntok: int):
    """The first number of every ``a/b/c`` token of ``text``; None unless exactly ``ntok``."""
    buf = np.frombuffer(text, dtype=np.uint8)
    ws = _whitespace(buf)
    sep = ws | (buf == 47)
    ns = np.flatnonzero(~sep[1:] & sep[:-1]) + 1  # starts of numbers
    if len(buf) and not sep[0]:
        ns = np.concatenate(([0], ns))
    keep = ws[np.maximum(ns - 1, 0)] | (ns == 0)  # numbers that start a token
    if int(keep.sum()) != ntok:
        return None
    nums = _fromstring(text.replace(b"/", b" "), np.int64, len(ns))
    return None if nums is None else nums[keep]


_FLOAT_CHARS = b"0123456789.-+eE"
_INT_CHARS = b"0123456789-+"
_BLANK_V = bytes.maketrans(b"v", b" ")
_BLANK_F = bytes.maketrans(b"f/", b"  ")


def _skeleton(block: bytes, n: int, delete: bytes):
    """What is left of the first line of ``block`` after deleting ``delete``,
    if all its ``n`` lines leave the same; else None."""
    red = block.translate(None, delete)
    end = red.find(b"\n")
    first = red if end < 0 else red[:end]
    if red != (first + b"\n") * (n - 1) + first:
        return None
    return first


def _line_table(data: bytes, start: int = 0):
    """Byte offsets (starts, ends) of the lines of ``data[start:]``; no final empty line."""
    a = np.frombuffer(data, dtype=np.uint8, offset=start)
    nl = np.flatnonzero(a == 10) + start
    ls = np.concatenate(([start], nl + 1))
    le = np.concatenate((nl, [len(data)]))
    if ls[-1] == len(data):
        ls, le = ls[:-1], le[:-1]
    return ls, le


def _join_lines(data: bytes, ls, le, idx) -> bytes:
    """Lines ``idx`` (sorted) of ``data`` joined by newlines, copying runs at once."""
    brk = np.flatnonzero(np.diff(idx) != 1)
    run_s = np.concatenate(([idx[0]], idx[brk + 1]))
    run_e = np.concatenate((idx[brk], [idx[-1]]))
    if len(run_s) == 1:
        return data[ls[run_s[0]]:le[run_e[0]]]
    return b"\n".join([data[ls[a]:le[b]] for a, b in zip(run_s.tolist(), run_e.tolist())])


def _obj_fast(data: bytes, where: _Where):
    """The common OBJ layout, with a few C-speed passes; None means: use the general reader."""
    if b"\\" in data:
        return None
    ls, le = _line_table(data)
    if len(ls) == 0:
        return None
    a = np.frombuffer(data, dtype=np.uint8)
    c0 = a[ls]
    nxt = ls + 1
    c1 = np.where(nxt < len(a), a[np.minimum(nxt, len(a) - 1)], 10)
    lead = np.flatnonzero((c0 == 32) | (c0 == 9))
    if len(lead) > 1000 or any(data[ls[i]:le[i]].strip() for i in lead.tolist()):
        return None
    sep1 = (c1 == 32) | (c1 == 9) | (c1 == 10) | (c1 == 13) | (c1 == 35) | (c1 == 11) | (c1 == 12)
    vi = np.flatnonzero((c0 == ord("v")) & sep1)
    fi = np.flatnonzero((c0 == ord("f")) & sep1)
    if len(vi) == 0 or len(fi) == 0:
        return None
    nv, nf = len(vi), len(fi)

    vblock = _join_lines(data, ls, le, vi)
    skel = _skeleton(vblock, nv, _FLOAT_CHARS)
    if skel is None or skel.split() != [b"v"]:
        return None
    nt = len(data[ls[vi[0]]:le[vi[0]]].split()) - 1
    if nt < 3:
        return None
    vals = _fromstring(vblock.translate(_BLANK_V), np.float64, nv * nt)
    if vals is None:
        return None
    V = vals.reshape(nv, nt)[:, :3]

    fblock = _join_lines(data, ls, le, fi)
    skel = _skeleton(fblock, nf, _INT_CHARS)
    if skel is None:
        return None
    st = skel.split()
    nt = len(data[ls[fi[0]]:le[fi[0]]].split()) - 1
    if st[:1] != [b"f"] or nt < 3:
        return None
    rest = set(st[1:])
    if not rest:
        per = 1
    elif rest == {b"/"} and len(st) - 1 == nt:
        per = 2
    elif rest == {b"//"} and len(st) - 1 == nt:
        dbl = fblock.count(b"//")
        per = 3 if dbl == 0 else 2 if dbl == nf * nt else 0
        if not per:
            return None
    else:
        return None
    idx = _fromstring(fblock.translate(_BLANK_F), np.int64, nf * nt * per)
    if idx is None:
        return None
    idx = idx.reshape(nf, nt, per)[:, :, 0]
    if idx.min() <= 0 or idx.max() > nv:
        return None  # relative indices or errors: the general reader explains
    where.vertex_lines = vi + 1
    where.face_lines = fi + 1
    if nt == 3:
        return V, idx - 1
    F, src = _fan((idx - 1).ravel(), np.full(nf, nt), where, lambda j: f"line {fi[j] + 1}")
    where.face_src = src
    return V, F


def _read_obj(data: bytes, where: _Where):
    if _looks_binary(data):
        raise where.err("the file looks like binary data, not a text OBJ file")
    fast = _obj_fast(data, where)
    if fast is not None:
        return fast
    if b"\\" in data:  # line continuations
        data = re.sub(rb"\\[ \t]*\r?\n", b" ", data)
    t = _Text(data, comment=b"#")
    vl = t.lines_with_first(b"v")
    fl = t.lines_with_first(b"f")
    if len(vl) == 0:
        raise where.err("no vertices (no 'v' lines)")
    if len(fl) == 0:
        raise where.err("no faces (no 'f' lines)")
    where.vertex_lines = vl + 1
    where.face_lines = fl + 1
    nv = len(vl)

    vc = t.count[vl] - 1
    short = vc < 3
    if short.any():
        i = int(np.argmax(short))
        raise where.err(f"line {vl[i] + 1}: a vertex needs 3 coordinates, got {int(vc[i])}")
    t.blank_first(vl)
    vals = _fromstring(t.lines_bytes(vl), np.float64, int(vc.sum()))
    if vals is None:
        _find_bad_token(t, vl, 0, False, where, "vertex coordinate")
    if (vc == 3).all():
        V = vals.reshape(nv, 3)
    else:
        V = vals[(np.cumsum(vc) - vc)[:, None] + np.arange(3)]

    fc = t.count[fl] - 1
    short = fc < 3
    if short.any():
        i = int(np.argmax(short))
        raise where.err(f"line {fl[i] + 1}: a face needs at least 3 vertices, got {int(fc[i])}")
    t.blank_first(fl)
    text = t.lines_bytes(fl)
    if b"/" in text:
        idx = _first_of_slashed(text, int(fc.sum()))
    else:
        idx = _fromstring(text, np.int64, int(fc.sum()))
    if idx is None:
        for i in fl:
            for tok in t.line_tokens(int(i)):
                head = tok.split(b"/")[0]
                if not head:
                    raise where.err(f"line {int(i) + 1}: face corner {_show(tok)} has no vertex index")
                try:
                    int(head)
                except ValueError:
                    raise where.err(f"line {int(i) + 1}: face vertex index {_bad_number(head, True)}") from None
        raise where.err("cannot parse the faces")  # pragma: no cover - defensive

    # resolve 1-based and negative (relative) indices
    tok_face = np.repeat(np.arange(len(fl)), fc)
    zero = idx == 0
    if zero.any():
        j = int(tok_face[np.argmax(zero)])
        raise where.err(f"line {fl[j] + 1}: vertex index 0 is invalid (OBJ indices start at 1)")
    res = idx - 1
    neg = idx < 0
    if neg.any():
        before = np.searchsorted(vl, fl)  # vertices defined before each face line
        res[neg] = before[tok_face[neg]] + idx[neg]
        bad = neg & (res < 0)
        if bad.any():
            k = int(np.argmax(bad))
            j = int(tok_face[k])
            raise where.err(f"line {fl[j] + 1}: relative vertex index {int(idx[k])} points before the first "
                            f"vertex (only {int(before[j])} vertices are defined above this line)")
    over = res >= nv
    if over.any():
        k = int(np.argmax(over))
        j = int(tok_face[k])
        raise where.err(f"line {fl[j] + 1}: vertex index {int(idx[k])} is out of range "
                        f"(the file has {nv} vertices; OBJ indices are 1-based)")
    F, src = _fan(res, fc, where, lambda j: f"line {fl[j] + 1}")
    where.face_src = src
    return V, F


# --------------------------------------------------------------------------
# OFF
# --------------------------------------------------------------------------


def _off_fast(data: bytes, where: _Where):
    """The common OFF layout with C-speed passes; None means: use the general reader."""
    if b"#" in data:
        return None
    head = data[:4096].split(b"\n", 3)
    toks = head[0].split()
    if not toks or toks[0].upper() != b"OFF":
        return None
    if len(toks) > 1:
        counts, body_line = toks[1:], 1
    elif len(head) > 2:
        counts, body_line = head[1].split(), 2
    else:
        return None
    try:
        nv, nf = int(counts[0]), int(counts[1])
    except (ValueError, IndexError):
        return None
    if nv <= 0 or nf <= 0:
        return None
    start = sum(len(h) + 1 for h in head[:body_line])
    if start >= len(data):
        return None
    ls, le = _line_table(data, start)
    if len(ls) < nv + nf:
        return None
    vblock = data[ls[0]:le[nv - 1]]
    skel = _skeleton(vblock, nv, _FLOAT_CHARS)
    nt = len(data[ls[0]:le[0]].split())
    if skel is None or skel.split() or nt < 3:
        return None
    vals = _fromstring(vblock, np.float64, nv * nt)
    if vals is None:
        return None
    V = vals.reshape(nv, nt)[:, :3]
    fblock = data[ls[nv]:le[nv + nf - 1]]
    skel = _skeleton(fblock, nf, _INT_CHARS)
    nt = len(data[ls[nv]:le[nv]].split())
    if skel is None or skel.split() or nt < 4:
        return None
    vals = _fromstring(fblock, np.int64, nf * nt)
    if vals is None:
        return None
    vals = vals.reshape(nf, nt)
    if not (vals[:, 0] == nt - 1).all():
        return None
    idx = vals[:, 1:]
    if idx.min() < 0 or idx.max() >= nv:
        return None
    where.vertex_lines = np.arange(nv) + body_line + 1
    where.face_lines = np.arange(nf) + body_line + nv + 1
    if nt == 4:
        return V, idx
    F, src = _fan(idx.ravel(), np.full(nf, nt - 1), where, lambda j: f"line {where.face_lines[j]}")
    where.face_src = src
    return V, F


def _read_off(data: bytes, where: _Where):
    if _looks_binary(data):
        raise where.err("the file looks like binary data; only text OFF files are supported")
    fast = _off_fast(data, where)
    if fast is not None:
        return fast
    t = _Text(data, comment=b"#")
    lines = np.flatnonzero(t.count > 0)
    if len(lines) == 0:
        raise where.err("no data (the file holds only comments or blank lines)")
    toks = t.line_tokens(int(lines[0]))
    head = toks[0].upper()
    li = 1
    if head.endswith(b"OFF"):
        if b"4" in head[:-3] or toks[0].startswith(b"n"):
            raise where.err(f"line {lines[0] + 1}: {_show(toks[0])} (non-3D) OFF files are not supported")
        rest = toks[1:]
        if rest and rest[0].upper() == b"BINARY":
            raise where.err("binary OFF is not supported; convert it to text OFF")
        if not rest:
            if len(lines) < 2:
                raise where.err("the file is truncated: no vertex/face counts after the 'OFF' header")
            rest = t.line_tokens(int(lines[1]))
            li = 2
        counts_line = int(lines[li - 1])
    else:
        rest = toks
        counts_line = int(lines[0])
        try:
            [int(x) for x in rest]
        except ValueError:
            raise where.err(f"line {lines[0] + 1}: expected the 'OFF' header, got {_show(b' '.join(toks))}") from None
    try:
        if len(rest) < 2:
            raise ValueError
        nv, nf = int(rest[0]), int(rest[1])
        if nv < 0 or nf < 0:
            raise ValueError
    except ValueError:
        raise where.err(f"line {counts_line + 1}: expected the counts 'vertices faces edges', "
                        f"got {_show(b' '.join(rest))}") from None
    if nv == 0:
        raise where.err("no vertices (the header says 0)")
    if nf == 0:
        raise where.err("no faces (the header says 0)")
    vlines = lines[li:li + nv]
    if len(vlines) < nv:
        raise where.err(f"the file is truncated: the header says {nv} vertices and {nf} faces, "
                        f"but it ends after {len(vlines)} vertices")
    flines = lines[li + nv:li + nv + nf]
    if len(flines) < nf:
        raise where.err(f"the file is truncated: the header says {nf} faces, "
                        f"but it ends after {len(flines)} faces")
    where.vertex_lines = vlines + 1
    where.face_lines = flines + 1

    vc = t.count[vlines]
    short = vc < 3
    if short.any():
        i = int(np.argmax(short))
        raise where.err(f"line {vlines[i] + 1}: a vertex needs 3 coordinates, got {int(vc[i])}")
    vals = _fromstring(t.lines_bytes(vlines), np.float64, int(vc.sum()))
    if vals is None:
        _find_bad_token(t, vlines, 0, False, where, "vertex coordinate")
    if (vc == 3).all():
        V = vals.reshape(nv, 3)
    else:
        V = vals[(np.cumsum(vc) - vc)[:, None] + np.arange(3)]

    fc = t.count[flines]
    text = t.lines_bytes(flines)
    fvals = _fromstring(text, np.int64, int(fc.sum()))
    if fvals is None:  # maybe colours after the indices
        fvals = _fromstring(text, np.float64, int(fc.sum()))
        if fvals is None:
            _find_bad_token(t, flines, 0, False, where, "face entry")
    offs = np.cumsum(fc) - fc
    k = fvals[offs]
    if fvals.dtype.kind == "f":
        nonint = ~np.isfinite(k) | (k != np.round(k))
        if nonint.any():
            j = int(np.argmax(nonint))
            raise where.err(f"line {flines[j] + 1}: the vertex count {_num(k[j])} is not an integer")
    k = k.astype(np.int64)
    short = k < 3
    if short.any():
        j = int(np.argmax(short))
        raise where.err(f"line {flines[j] + 1}: a face needs at least 3 vertices, got {int(k[j])}")
    missing = k + 1 > fc
    if missing.any():
        j = int(np.argmax(missing))
        raise where.err(f"line {flines[j] + 1}: the face says it has {int(k[j])} vertices "
                        f"but lists only {int(fc[j]) - 1}")
    if (fc == 4).all() and (k == 3).all():
        idx = fvals.reshape(nf, 4)[:, 1:].ravel()
    else:
        idx = fvals[_gather_offsets(k, offs, 1)]
    if idx.dtype.kind == "f":
        nonint = ~np.isfinite(idx) | (idx != np.round(idx))
        if nonint.any():
            p = int(np.argmax(nonint))
            j = int(np.searchsorted(np.cumsum(k), p, side="right"))
            raise where.err(f"line {flines[j] + 1}: vertex index {_num(idx[p])} is not an integer")
        idx = idx.astype(np.int64)
    F, src = _fan(idx, k, where, lambda j: f"line {flines[j] + 1}")
    where.face_src = src
    return V, F


# --------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


class _PlyProp:
    __slots__ = ("name", "code", "count_code")

    def __init__(self, name, code, count_code=None):
        self.name = name
        self.code = code  # numpy type code of the value(s)
        self.count_code = count_code  # numpy type code of the list count, None for scalars


class _PlyElement:
    __slots__ = ("name", "count", "props")

    def __init__(self, name, count):
        self.name = name
        self.count = count
        self.props: list[_PlyProp] = []


def _ply_header(data: bytes, where: _Where):
    if not re.match(rb"ply[ \t]*\r?\n", data):
        raise where.err("not a PLY file: it does not start with a 'ply' line")
    m = re.search(rb"(?:^|\n)end_header[ \t]*(?:\r?\n|$)", data)
    if not m:
        raise where.err("the PLY header has no 'end_header' line (file truncated or not a PLY file)")
    try:
        header = data[:m.start()].decode("ascii")
    except UnicodeDecodeError:
        raise where.err("the PLY header is not ASCII text") from None
    fmt = None
    elements: list[_PlyElement] = []
    for ln, line in enumerate(header.splitlines(), 1):
        toks = line.split()
        if ln == 1 or not toks or toks[0] in ("comment", "obj_info"):
            continue
        if toks[0] == "format":
            if len(toks) < 2 or toks[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise where.err(f"header line {ln}: unsupported PLY format {_show(line.strip())}")
            fmt = toks[1]
        elif toks[0] == "element":
            try:
                if len(toks) != 3:
                    raise ValueError
                cnt = int(toks[2])
                if cnt < 0:
                    raise ValueError
            except ValueError:
                raise where.err(f"header line {ln}: bad element line {_show(line.strip())}") from None
            elements.append(_PlyElement(toks[1], cnt))
        elif toks[0] == "property":
            if not elements:
                raise where.err(f"header line {ln}: 'property' before any 'element'")
            if len(toks) == 5 and toks[1] == "list":
                if toks[2] not in _PLY_TYPES or toks[3] not in _PLY_TYPES:
                    raise where.err(f"header line {ln}: unknown property type in {_show(line.strip())}")
                elements[-1].props.append(_PlyProp(toks[4], _PLY_TYPES[toks[3]], _PLY_TYPES[toks[2]]))
            elif len(toks) == 3 and toks[1] != "list":
                if toks[1] not in _PLY_TYPES:
                    raise where.err(f"header line {ln}: unknown property type {_show(toks[1])}")
                elements[-1].props.append(_PlyProp(toks[2], _PLY_TYPES[toks[1]]))
            else:
                raise where.err(f"header line {ln}: bad property line {_show(line.strip())}")
    if fmt is None:
        raise where.err("the PLY header has no 'format' line")
    return fmt, elements, m.end()


def _read_ply(data: bytes, where: _Where):
    fmt, elements, body_start = _ply_header(data, where)
    byname = {el.name: el for el in elements}
    vert = byname.get("vertex")
    if vert is None or vert.count == 0:
        raise where.err("no vertices (no 'vertex' element)" if vert is None else "no vertices (the header says 0)")
    vprops = {p.name: i for i, p in enumerate(vert.props)}
    for c in "xyz":
        if c not in vprops or vert.props[vprops[c]].count_code is not None:
            raise where.err(f"the 'vertex' element has no scalar {c!r} property")
    face = byname.get("face")
    if face is None or face.count == 0:
        raise where.err("no faces (no 'face' element)" if face is None else "no faces (the header says 0)")
    fi = None
    for i, p in enumerate(face.props):
        if p.name in ("vertex_indices", "vertex_index") and p.count_code is not None:
            fi = i
            break
    if fi is None:
        raise where.err("the 'face' element has no 'vertex_indices' list property")
    want = {id(vert): [vprops["x"], vprops["y"], vprops["z"]], id(face): [fi]}
    body = data[body_start:]
    if fmt == "ascii":
        got = _ply_ascii(body, elements, want, where)
    else:
        got = _ply_binary(body, elements, want, "<" if fmt == "binary_little_endian" else ">", where)
    xs, ys, zs = (got[id(vert)][k][0] for k in range(3))
    with np.errstate(invalid="ignore"):  # signalling NaNs: reported later as non-finite
        V = np.column_stack([xs, ys, zs]).astype(np.float64)
    vals, counts = got[id(face)][0]
    if vals.dtype.kind == "f":
        nonint = ~np.isfinite(vals) | (vals != np.round(vals))
        if nonint.any():
            p = int(np.argmax(nonint))
            j = int(np.searchsorted(np.cumsum(counts), p, side="right"))
            raise where.err(f"face {j}: vertex index {_num(vals[p])} is not an integer")
        big = np.abs(vals) >= len(V)
        if big.any():
            p = int(np.argmax(big))
            j = int(np.searchsorted(np.cumsum(counts), p, side="right"))
            raise where.err(f"face {j}: vertex index {_num(vals[p])} is out of range "
                            f"(the file has {len(V)} vertices)")
    vals = vals.astype(np.int64)
    F, src = _fan(vals, counts, where, lambda j: f"face {j} of the file")
    where.face_src = src
    return V, F


def _ply_binary(body: bytes, elements, want, endian: str, where: _Where):
    """Read the binary body; returns {id(element): [(values, counts) per wanted prop]}."""
    out = {}
    pos = 0
    L = len(body)
    u8 = np.frombuffer(body, dtype=np.uint8)
    for el in elements:
        n = el.count
        idxs = want.get(id(el), [])
        props = el.props
        if all(p.count_code is None for p in props):
            dt = np.dtype([(f"p{i}", endian + p.code) for i, p in enumerate(props)])
            need = n * dt.itemsize
            if pos + need > L:
                raise where.err(f"the binary data is too short: the header says {n} '{el.name}' records "
                                f"({need} bytes) but only {L - pos} bytes remain (file truncated?)")
            if idxs:
                arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
                out[id(el)] = [(arr[f"p{i}"].copy(), np.ones(n, dtype=np.int64)) for i in idxs]
            pos += need
            continue
        # lists: try the layout of the first record for all of them
        fields, lens, p = [], {}, pos
        guess = n > 0
        for i, pr in enumerate(props):
            if pr.count_code is None:
                fields.append((f"p{i}", endian + pr.code))
                p += np.dtype(pr.code).itemsize
                continue
            cs = np.dtype(pr.count_code).itemsize
            if p + cs > L:
                guess = False
                break
            c = np.frombuffer(body, dtype=endian + pr.count_code, count=1, offset=p)[0]
            if not float(c).is_integer() or c < 0 or p + cs + int(c) * np.dtype(pr.code).itemsize > L:
                guess = False
                break
            c = int(c)
            lens[i] = c
            fields.append((f"c{i}", endian + pr.count_code))
            if c:
                fields.append((f"p{i}", endian + pr.code, (c,)))
            p += cs + c * np.dtype(pr.code).itemsize
        if guess:
            dt = np.dtype(fields)
            if pos + n * dt.itemsize <= L:
                arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
                if all((arr[f"c{i}"] == c).all() for i, c in lens.items()):
                    res = []
                    for i in idxs:
                        if i in lens:
                            c = lens[i]
                            v = arr[f"p{i}"].reshape(-1) if c else np.zeros(0, dtype=props[i].code)
                            res.append((v.astype(v.dtype.newbyteorder("=")), np.full(n, c, dtype=np.int64)))
                        else:
                            res.append((arr[f"p{i}"].copy(), np.ones(n, dtype=np.int64)))
                    if idxs:
                        out[id(el)] = res
                    pos += n * dt.itemsize
                    continue
        # variable-length lists: walk the records
        sizes = [np.dtype(pr.code).itemsize for pr in props]
        cfmt = {}
        for i, pr in enumerate(props):
            if pr.count_code is not None:
                cfmt[i] = struct.Struct(endian + np.dtype(pr.count_code).char)
        starts = {i: [] for i in idxs}
        cnts = {i: [] for i in idxs}
        p = pos
        for r in range(n):
            for i, pr in enumerate(props):
                if pr.count_code is None:
                    if p + sizes[i] > L:
                        raise where.err(f"the binary data is too short: it ends inside '{el.name}' record {r} "
                                        f"of {n} (file truncated?)")
                    if i in starts:
                        starts[i].append(p)
                        cnts[i].append(1)
                    p += sizes[i]
                    continue
                cs = cfmt[i]
                if p + cs.size > L:
                    raise where.err(f"the binary data is too short: it ends inside '{el.name}' record {r} "
                                    f"of {n} (file truncated?)")
                c = cs.unpack_from(body, p)[0]
                p += cs.size
                if not float(c).is_integer() or c < 0:
                    raise where.err(f"'{el.name}' record {r}: bad list length {_num(c)} (binary garbage?)")
                c = int(c)
                if p + c * sizes[i] > L:
                    raise where.err(f"the binary data is too short: it ends inside '{el.name}' record {r} "
                                    f"of {n} (file truncated?)")
                if i in starts:
                    starts[i].append(p)
                    cnts[i].append(c)
                p += c * sizes[i]
        res = []
        for i in idxs:
            st = np.asarray(starts[i], dtype=np.int64)
            ct = np.asarray(cnts[i], dtype=np.int64)
            sz = sizes[i]
            item = np.repeat(st, ct) + sz * (np.arange(int(ct.sum())) - np.repeat(np.cumsum(ct) - ct, ct))
            raw = u8[item[:, None] + np.arange(sz)]
            v = raw.reshape(-1).view(endian + props[i].code).astype(props[i].code)
            res.append((v, ct))
        if idxs:
            out[id(el)] = res
        pos = p
    return out


def _ply_ascii(body: bytes, elements, want, where: _Where):
    """Read the ascii body token by token; same result layout as _ply_binary."""
    t = _Text(body)
    ntok = len(t.tok)
    out = {}
    ti = 0

    def truncated(el, r):
        return where.err(f"the file is truncated: the header says {el.count} '{el.name}' records, "
                         f"but the data ends in record {r}")

    def numbers(t0, t1, el):
        vals = _fromstring(t.tokens_bytes(t0, t1), np.float64, t1 - t0)
        if vals is None:
            for k in range(t0, t1):
                tok = t.token(k)
                try:
                    float(tok)
                except ValueError:
                    line = t.tok_line(k) + 1
                    raise where.err(f"'{el.name}' data (line {line} after the header): "
                                    f"{_bad_number(tok, False)}") from None
        return vals

    for el in elements:
        n = el.count
        idxs = want.get(id(el), [])
        props = el.props
        if all(p.count_code is None for p in props):
            k = len(props)
            if ti + n * k > ntok:
                raise truncated(el, (ntok - ti) // max(k, 1))
            if idxs:
                arr = numbers(ti, ti + n * k, el).reshape(n, k)
                out[id(el)] = [(arr[:, i].copy(), np.ones(n, dtype=np.int64)) for i in idxs]
            ti += n * k
            continue
        # lists: guess a constant layout from the first record
        layout, p, guess = [], ti, n > 0
        for i, pr in enumerate(props):
            if pr.count_code is None:
                layout.append((i, p - ti, None))
                p += 1
                continue
            if p >= ntok:
                guess = False
                break
            try:
                c = float(t.token(p))
            except ValueError:
                guess = False
                break
            if not c.is_integer() or c < 0:
                guess = False
                break
            c = int(c)
            layout.append((i, p - ti, c))
            p += 1 + c
        if guess:
            rl = p - ti
            if ti + n * rl <= ntok:
                arr = _fromstring(t.tokens_bytes(ti, ti + n * rl), np.float64, n * rl)
                if arr is not None:
                    arr = arr.reshape(n, rl)
                    if all((arr[:, o] == c).all() for _, o, c in layout if c is not None):
                        res = {}
                        for i, o, c in layout:
                            if c is None:
                                res[i] = (arr[:, o].copy(), np.ones(n, dtype=np.int64))
                            else:
                                res[i] = (arr[:, o + 1:o + 1 + c].reshape(-1), np.full(n, c, dtype=np.int64))
                        if idxs:
                            out[id(el)] = [res[i] for i in idxs]
                        ti += n * rl
                        continue
        # variable layout: walk the records
        starts = {i: [] for i in idxs}
        cnts = {i: [] for i in idxs}
        p = ti
        for r in range(n):
            for i, pr in enumerate(props):
                if pr.count_code is None:
                    if p >= ntok:
                        raise truncated(el, r)
                    if i in starts:
                        starts[i].append(p)
                        cnts[i].append(1)
                    p += 1
                    continue
                if p >= ntok:
                    raise truncated(el, r)
                tok = t.token(p)
                try:
                    c = float(tok)
                    if not c.is_integer() or c < 0:
                        raise ValueError
                except ValueError:
                    raise where.err(f"'{el.name}' record {r}: bad list length {_show(tok)}") from None
                c = int(c)
                p += 1
                if p + c > ntok:
                    raise truncated(el, r)
                if i in starts:
                    starts[i].append(p)
                    cnts[i].append(c)
                p += c
        if idxs:
            vals = numbers(ti, p, el)
            res = []
            for i in idxs:
                st = np.asarray(starts[i], dtype=np.int64) - ti
                ct = np.asarray(cnts[i], dtype=np.int64)
                res.append((vals[_gather_offsets(ct, st)], ct))
            out[id(el)] = res
        ti = p
    return out


# --------------------------------------------------------------------------
# STL
# --------------------------------------------------------------------------


def _weld(soup: np.ndarray):
    """Merge bit-identical points; vertices numbered by first appearance."""
    soup = np.ascontiguousarray(soup, dtype=np.float64)
    u = soup.view(np.uint64)
    h = (u[:, 0] * np.uint64(0x9E3779B97F4A7C15) + u[:, 1]) * np.uint64(0xC2B2AE3D27D4EB4F) + u[:, 2]
    o = np.argsort(h, kind="stable")
    hs = h[o]
    new = np.concatenate(([True], hs[1:] != hs[:-1]))
    us = u[o]
    inner = ~new[1:]
    if not (us[1:][inner] == us[:-1][inner]).all():  # a hash collision: sort exactly instead
        o = np.lexsort((u[:, 2], u[:, 1], u[:, 0]))
        us = u[o]
        new = np.concatenate(([True], (us[1:] != us[:-1]).any(axis=1)))
    gid = np.empty(len(u), dtype=np.int64)
    gid[o] = np.cumsum(new) - 1
    first = o[new]  # stable sort: the smallest original index of each group
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(first), dtype=np.int64)
    rank[order] = np.arange(len(first))
    return soup[first[order]], rank[gid].reshape(-1, 3)


def _read_stl(data: bytes, where: _Where):
    nbin = int.from_bytes(data[80:84], "little") if len(data) >= 84 else None
    exact = nbin is not None and len(data) == 84 + 50 * nbin
    is_text = data.lstrip()[:5].lower() == b"solid" and not _looks_binary(data)
    if exact or not is_text:
        if nbin is None:
            raise where.err(f"too short for a binary STL ({len(data)} bytes; the header alone is 84 bytes)"
                            + ("" if is_text else " and it is not an ASCII STL (no 'solid' line)"))
        need = 84 + 50 * nbin
        if len(data) < need:
            raise where.err(f"the binary STL is truncated: its header says {nbin} triangles ({need} bytes) "
                            f"but the file has {len(data)} bytes"
                            + ("" if is_text else " (and it is not an ASCII STL: no 'solid' line)"))
        if nbin == 0:
            raise where.err("no faces (the binary STL header says 0 triangles)")
        dt = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
        arr = np.frombuffer(data, dtype=dt, count=nbin, offset=84)
        with np.errstate(invalid="ignore"):  # signalling NaNs: reported later as non-finite
            soup = arr["v"].reshape(-1, 3).astype(np.float64)
        return _weld(soup)

    fast = _stl_ascii_fast(data)
    if fast is not None:
        return _weld(fast)
    t = _Text(data)
    vl = t.lines_with_first(b"vertex")
    if len(vl) == 0:
        raise where.err("no faces (no 'vertex' lines in the ASCII STL)")
    vc = t.count[vl] - 1
    bad = vc != 3
    if bad.any():
        i = int(np.argmax(bad))
        raise where.err(f"line {vl[i] + 1}: a vertex needs 3 coordinates, got {int(vc[i])}")
    facets = t.lines_with_first(b"facet")
    if len(facets):
        owner = np.searchsorted(facets, vl) - 1
        if owner[0] < 0:
            raise where.err(f"line {vl[0] + 1}: 'vertex' outside a 'facet'")
        per = np.bincount(owner, minlength=len(facets))
        bad = per != 3
        if bad.any():
            j = int(np.argmax(bad))
            raise where.err(f"facet {j} (line {facets[j] + 1}) has {int(per[j])} vertices; "
                            "STL facets must be triangles (file truncated?)")
        where.face_lines = facets + 1
    elif len(vl) % 3:
        raise where.err(f"the file is truncated: {len(vl)} vertex lines is not a multiple of 3")
    if len(t.lines_with_first(b"endsolid")) == 0:
        raise where.err("the file is truncated: the ASCII STL has no 'endsolid' line")
    t.blank_first(vl)
    vals = _fromstring(t.lines_bytes(vl), np.float64, 3 * len(vl))
    if vals is None:
        _find_bad_token(t, vl, 0, False, where, "vertex coordinate")
    return _weld(vals.reshape(-1, 3))


_STL_BLANK = bytes.maketrans(b"abcdfghijklmnopqrstuvwxyzABCDFGHIJKLMNOPQRSTUVWXYZ", b" " * 50)


def _stl_ascii_fast(data: bytes):
    """Corners (3m, 3) of an ASCII STL whose facets all share one layout, else None."""
    start = data.find(b"\n") + 1
    end = data.rfind(b"endsolid")
    if start <= 0 or end < start or data[:start].split()[:1] != [b"solid"]:
        return None
    body = data[start:end]
    n = body.count(b"endfacet")
    first = body.find(b"endfacet") + len(b"endfacet")
    nl = body.find(b"\n", first)
    if n == 0 or nl < 0:
        return None
    one = body[:nl + 1]
    red = body.translate(None, _FLOAT_CHARS)
    if red != one.translate(None, _FLOAT_CHARS) * n:
        return None
    words = one.split()
    if [w for w in words if w.translate(None, _FLOAT_CHARS)] != [
            b"facet", b"normal", b"outer", b"loop", b"vertex", b"vertex", b"vertex", b"endloop", b"endfacet"]:
        return None
    # blank the keywords: letters other than e/E become spaces, then the e's left alone
    body = body.translate(_STL_BLANK).replace(b" e ", b"   ").replace(b"\ne ", b"\n  ")
    vals = _fromstring(body, np.float64, 12 * n)
    if vals is None:
        return None
    return vals.reshape(n, 4, 3)[:, 1:].reshape(-1, 3)


_READERS = {".obj": _read_obj, ".off": _read_off, ".ply": _read_ply, ".stl": _read_stl}


def read_mesh(path, *, validate: bool = True) -> Mesh:
    """Read a triangle mesh from an OBJ, OFF, PLY or STL file.

    Parameters
    ----------
    path : str or os.PathLike
        The file; the format is chosen by the extension (case-insensitive).
    validate : bool, default True
        Run the quality checks of :func:`validate_mesh` (repeated vertices,
        zero-area and duplicate faces, non-manifold edges). The structural
        checks (parse errors, at least one vertex and face, finite
        coordinates, indices in range) always run.

    Returns
    -------
    Mesh
        ``V`` (n, 3) float64 in file order, ``F`` (m, 3) int64 with polygons
        fan-triangulated, ``path`` as given.

    Raises
    ------
    MeshError
        With a one-line message naming the file and the problem.

    Notes
    -----
    OBJ: ``v`` and ``f`` lines are read (``i``, ``i/j``, ``i/j/k``, ``i//k``
    and negative relative indices); everything else is ignored. OFF: comments
    and the counts on the header line are tolerated; extra columns (colours)
    are ignored. PLY: ascii, binary little and big endian, any extra
    properties; the ``face`` element needs a ``vertex_indices`` (or
    ``vertex_index``) list. STL (ascii or binary): bit-identical corners are
    welded and numbered by first appearance.
    """
    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    p = Path(name)
    if not p.exists():
        raise MeshError(f"file not found: {name}")
    if p.is_dir():
        raise MeshError(f"{name}: is a folder, not a mesh file")
    ext = p.suffix.lower()
    if ext not in _READERS:
        what = f"unknown mesh file extension {ext!r}" if ext else "no file extension"
        raise MeshError(f"{name}: {what}; supported: {_SUPPORTED}")
    try:
        size = p.stat().st_size
    except OSError as e:
        raise MeshError(f"{name}: cannot read the file ({e.strerror or e})") from None
    if size:
        kind = "binary" if ext in (".ply", ".stl") else "text"
        check_memory(size * _READ_BYTES_PER_FILE_BYTE[kind], f"{name}: reading this {_gb(size)} file")
    try:
        with open(name, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise MeshError(f"{name}: cannot read the file ({e.strerror or e})") from None
    except MemoryError:
        raise MeshError(f"{name}: out of memory reading this {_gb(size)} file") from None
    if not data:
        raise MeshError(f"{name}: the file is empty")
    where = _Where(name)
    V, F = _READERS[ext](data, where)
    V, F = _check_arrays(V, F, where)
    if validate:
        _check_quality(V, F, where)
    mesh = Mesh(V, F, path=name)
    if validate:
        _remember_valid(mesh.V, mesh.F)
    return mesh


# --------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------

_CHUNK = 1 << 16


def _obj_chunks(V, F):
    yield f"# lqh mesh: {len(V)} vertices, {len(F)} faces\n".encode()
    for s in range(0, len(V), _CHUNK):
        b = V[s:s + _CHUNK]
        yield (("v %.17g %.17g %.17g\n" * len(b)) % tuple(b.ravel().tolist())).encode()
    for s in range(0, len(F), _CHUNK):
        b = F[s:s + _CHUNK] + 1
        yield (("f %d %d %d\n" * len(b)) % tuple(b.ravel().tolist())).encode()


def _off_chunks(V, F):
    yield f"OFF\n{len(V)} {len(F)} 0\n".encode()
    for s in range(0, len(V), _CHUNK):
        b = V[s:s + _CHUNK]
        yield (("%.17g %.17g %.17g\n" * len(b)) % tuple(b.ravel().tolist())).encode()
    for s in range(0, len(F), _CHUNK):
        b = F[s:s + _CHUNK]
        yield (("3 %d %d %d\n" * len(b)) % tuple(b.ravel().tolist())).encode()


def _ply_chunks(V, F):
    yield (f"ply\nformat binary_little_endian 1.0\ncomment written by lqh\n"
           f"element vertex {len(V)}\nproperty double x\nproperty double y\nproperty double z\n"
           f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    yield np.ascontiguousarray(V, dtype="<f8").tobytes()
    dt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    for s in range(0, len(F), _CHUNK):
        b = F[s:s + _CHUNK]
        rec = np.empty(len(b), dtype=dt)
        rec["n"] = 3
        rec["i"] = b
        yield rec.tobytes()


def _stl_chunks(V, F):
    yield b"solid lqh\n"
    facet = (" facet normal %.17g %.17g %.17g\n  outer loop\n"
             "   vertex %.17g %.17g %.17g\n   vertex %.17g %.17g %.17g\n   vertex %.17g %.17g %.17g\n"
             "  endloop\n endfacet\n")
    for s in range(0, len(F), _CHUNK):
        b = F[s:s + _CHUNK]
        P = V[b]  # (k, 3, 3)
        nrm = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
        ln = np.linalg.norm(nrm, axis=1, keepdims=True)
        nrm = np.divide(nrm, ln, out=np.zeros_like(nrm), where=ln > 0)
        vals = np.concatenate([nrm, P.reshape(-1, 9)], axis=1)
        yield ((facet * len(b)) % tuple(vals.ravel().tolist())).encode()
    yield b"endsolid lqh\n"


_WRITERS = {".obj": _obj_chunks, ".off": _off_chunks, ".ply": _ply_chunks, ".stl": _stl_chunks}


def current_umask() -> int:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def write_mesh(path, V, F) -> None:
    """Write a triangle mesh, atomically, in the format given by the extension.

    Parameters
    ----------
    path : str or os.PathLike
        Destination ending in ``.obj``, ``.off``, ``.ply`` or ``.stl``.
    V : array_like, shape (n, 3) or (n, 2)
        Vertex positions (two columns are written with ``z = 0``).
    F : array_like, shape (m, 3)
        Triangles as 0-based vertex indices.

    Raises
    ------
    MeshError
        Unknown extension, bad shapes, non-finite coordinates or indices out
        of range (checked before anything is written), a missing output
        folder, or an operating-system error while writing.

    Notes
    -----
    * OBJ, OFF and STL are text with 17 significant digits (``%.17g``), so
      float64 coordinates read back bit for bit. PLY is binary little endian
      with ``double`` coordinates and ``int`` (int32) face lists.
    * STL is written as ASCII (binary STL stores float32 and cannot round-trip
      float64). STL carries no vertex identity: reading it back welds
      identical corners and numbers vertices in order of first appearance,
      so the vertex order may differ and unreferenced vertices are lost.
    * The data goes to a temporary file in the destination folder, is flushed
      and fsynced, then renamed over ``path``. On any failure the temporary
      file is removed and an existing file at ``path`` is left untouched.
    """
    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    ext = Path(name).suffix.lower()
    if ext not in _WRITERS:
        what = f"unknown mesh file extension {ext!r}" if ext else "no file extension"
        raise MeshError(f"cannot write {name}: {what}; supported: {_SUPPORTED}")
    V, F = _check_arrays(V, F, _Where(f"cannot write {name}"))
    if ext == ".ply" and len(V) > np.iinfo(np.int32).max:
        raise MeshError(f"cannot write {name}: too many vertices for int32 PLY face indices")
    target = os.path.abspath(name)
    folder = os.path.dirname(target)
    if not os.path.isdir(folder):
        raise MeshError(f"output folder does not exist: {folder}")
    if os.path.isdir(target):
        raise MeshError(f"cannot write {name}: it is a folder")
    try:
        mode = os.stat(target).st_mode & 0o7777
    except OSError:
        mode = 0o666 & ~current_umask()
    tmp = None
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix="." + os.path.basename(target) + ".",
                                         suffix=".tmp", delete=False) as fh:
            tmp = fh.name
            for chunk in _WRITERS[ext](V, F):
                fh.write(chunk)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
        tmp = None
    except OSError as e:
        raise MeshError(f"cannot write {name}: {e.strerror or e}") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    try:  # make the rename durable; best effort
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass
