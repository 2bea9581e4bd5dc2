"""Triangle meshes: reading, writing and checking them.

A mesh is a pair of arrays, ``V`` of shape ``(n, 3)`` (float64 vertex
positions) and ``F`` of shape ``(m, 3)`` (int64 vertex indices, 0-based), held
by the frozen :class:`Mesh` dataclass.

Reading
-------
:func:`read_mesh` reads OBJ, OFF, PLY (ascii, binary little and big endian)
and STL (ascii and binary) with its own numpy parsers (one module per format
in :mod:`lqh.core.meshio`), which are vectorized for the common layouts: a few
numpy passes over the file rather than a Python loop over its lines. Every
problem is reported as a one-line :class:`~lqh.errors.MeshError` that names
the file and, where possible, the line, vertex or face. Vertex and face
numbers in messages are 0-based positions in ``V`` and ``F``; line numbers
are 1-based.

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
import stat
import weakref
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from lqh.core.atomic import atomic_open
from lqh.core.geometry import face_area_terms
from lqh.core.meshio import READERS, WRITERS
from lqh.core.meshio.text import Where, num
from lqh.errors import InputError, MeshError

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


# --------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------


def _check_arrays(V, F, where: Where) -> tuple[np.ndarray, np.ndarray]:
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
        coords = ", ".join(num(x) if np.isfinite(x) else str(x) for x in V[i])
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
            raise where.err(f"{where.face(int(t))} has a non-integer vertex index {num(F[t, c])}")
        big = np.abs(F) >= 2.0**62
        if big.any():
            t, c = np.unravel_index(int(np.argmax(big.ravel())), F.shape)
            raise where.err(f"{where.face(int(t))} references vertex {num(F[t, c])}, "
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


def _check_quality(V: np.ndarray, F: np.ndarray, where: Where) -> None:
    """Repeated vertices, zero area, duplicate faces, non-manifold edges."""
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    rep = (a == b) | (b == c) | (a == c)
    if rep.any():
        t = int(np.argmax(rep))
        f = F[t]
        v = f[0] if f[0] in (f[1], f[2]) else f[1]
        raise where.err(f"{where.face(t)} uses vertex {v} twice (vertices {f[0]}, {f[1]}, {f[2]}); "
                        "a triangle needs 3 different vertices")

    twice_area, longest2, scale = face_area_terms(V, F)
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
    where = Where(name)
    V, F = _check_arrays(V, F, where)
    if not is_known_valid(V, F):
        _check_quality(V, F, where)
        _remember_valid(V, F)
    return V, F


# Arrays that passed the quality checks, so that a mesh read by read_mesh and
# handed to build_energy is not checked twice (the checks hash and sort every
# face and edge: README, "Meshes"). Keyed by object identity and held by weak
# references: an array that is garbage-collected drops out, and a new array at
# the same address is not mistaken for it. The cheap structural checks (finite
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


def _special_kind(mode: int) -> str:
    for test, what in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "a special file"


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
    Only regular files are read (a FIFO or a device is refused). A UTF-8
    byte-order mark at the start of a text file is skipped. OBJ: ``v`` and
    ``f`` lines are read (``i``, ``i/j``, ``i/j/k``, ``i//k`` and negative
    relative indices); the other OBJ statements are ignored, an unknown
    keyword is a :class:`~lqh.errors.MeshWarning` (count and first line), and
    a line that looks like data but is not a ``v``/``f`` line (``V 1 2 3``, a
    keyword behind a no-break space, bare numbers) is an error. OFF: comments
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
    if ext not in READERS:
        what = f"unknown mesh file extension {ext!r}" if ext else "no file extension"
        raise MeshError(f"{name}: {what}; supported: {_SUPPORTED}")
    try:
        st = p.stat()
    except OSError as e:
        raise MeshError(f"{name}: cannot read the file ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):      # a FIFO would block, /dev/zero never ends (and st_size is 0)
        raise MeshError(f"{name}: is {_special_kind(st.st_mode)}, not a regular file")
    size = st.st_size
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
    where = Where(name)
    V, F = READERS[ext](data, where)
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
    * The data goes through :func:`lqh.core.atomic.atomic_open`: a temporary
      file in the destination folder, flushed and fsynced, then renamed over
      ``path``. On any failure (SIGTERM included) the temporary file is removed
      and an existing file at ``path`` is left untouched. Inside
      :func:`lqh.core.atomic.atomic_outputs` the rename waits for the block's end.
    """
    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    ext = Path(name).suffix.lower()
    if ext not in WRITERS:
        what = f"unknown mesh file extension {ext!r}" if ext else "no file extension"
        raise MeshError(f"cannot write {name}: {what}; supported: {_SUPPORTED}")
    V, F = _check_arrays(V, F, Where(f"cannot write {name}"))
    if ext == ".ply" and len(V) > np.iinfo(np.int32).max:
        raise MeshError(f"cannot write {name}: too many vertices for int32 PLY face indices")
    folder = os.path.dirname(os.path.abspath(name))
    if not os.path.isdir(folder):
        raise MeshError(f"output folder does not exist: {folder}")
    if os.path.isdir(name):
        raise MeshError(f"cannot write {name}: it is a folder")
    try:
        with atomic_open(name, "wb") as fh:
            for chunk in WRITERS[ext](V, F):
                fh.write(chunk)
    except InputError as e:
        raise MeshError(str(e)) from None
