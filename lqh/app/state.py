"""The app's state, solver worker and image files, independent of any window.

:class:`Session` holds the mesh, handles, fixed vertices, the handle transform
and the parameters, with undo/redo and JSON sessions. :class:`SolverWorker`
runs deformations on a background thread (the newest request wins), and
:class:`SolverProcess`, which the app uses, runs one in a process of its own.
:func:`write_png` writes screenshots atomically with no imaging dependency.
The polyscope front end is :mod:`lqh.app.viewer`.
"""
from __future__ import annotations

import json
import math
import os
import queue
import threading
import time
import types
import weakref
import zlib
import struct
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from lqh.app.schema import check_session
from lqh.core.energy import DISCRETIZATIONS, ENERGIES
from lqh.deform.deformer import MODES
from lqh.errors import Cancelled, InputError, LqhError
from lqh.solvers import BACKENDS as SOLVERS
from lqh.solvers import kernels

DEFAULT_MESH = "blob.obj"          # a demo mesh (lqh.core.demo), generated into the cache when absent
SESSION_VERSION = 1
PREVIEW_SUPPORT = 3000             # an exact solve whose region is this large is previewed on a coarse proxy first
PREVIEW_FACES = 40_000             # meshes with more faces get a coarse proxy for previews


# ---------------------------------------------------------------------------
# The state: what the user has done, independent of any window
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Edit:
    """The undoable part of the state."""
    handles: tuple = ()
    fixed: tuple = ()
    offset: tuple = (0.0, 0.0, 0.0)
    rotation: tuple = None          # 9 numbers (row-major 3x3) or None


@dataclass
class Params:
    lam: float = 1e4
    radius: float = 0.25            # fraction of the bounding-box diagonal
    use_radius: bool = True
    mode: str = "grouped"
    energy: str = "biharmonic"
    discretization: str = "consistent"
    solver: str = "auto"
    brush: float = 0.0              # handle brush radius, fraction of the diagonal (0: one vertex)

    def check(self):
        for name, choices in (("mode", MODES), ("energy", ENERGIES), ("discretization", DISCRETIZATIONS),
                              ("solver", SOLVERS)):
            if getattr(self, name) not in choices:
                raise InputError(f"{name} must be one of {', '.join(choices)}; got {getattr(self, name)!r}")
        for name in ("lam", "radius"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise InputError(f"{name} must be a positive number, got {v!r}")
        if not isinstance(self.brush, (int, float)) or not math.isfinite(self.brush) or self.brush < 0:
            raise InputError(f"brush must be a number >= 0, got {self.brush!r}")
        return self


class Session:
    """Mesh, handles, fixed vertices, the handle transform and parameters, with undo/redo.

    The handles form one group that moves together (translation ``offset``
    and an optional rotation about the group's centroid).
    """

    def __init__(self, mesh, params=None):
        self.mesh = mesh
        self.params = params or Params()
        self.edit = Edit()
        self._undo, self._redo = [], []
        self._adj = None

    @property
    def n(self):
        return len(self.mesh.V)

    @property
    def mesh_hash(self):
        """SHA-256 of the mesh, computed once (autosaves every few seconds must not rehash a big mesh)."""
        if getattr(self, "_hash", None) is None:
            from lqh.core.mesh import mesh_hash
            self._hash = mesh_hash(self.mesh.V, self.mesh.F)
        return self._hash

    @property
    def diagonal(self):
        V = self.mesh.V
        return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) if len(V) else 1.0

    # -- edits (each is one undo step) ----------------------------------
    # An undo step is the pair (edit, parameters): handles, fixed vertices, the handle transform
    # and every parameter the user sets in the panel are undone together, in the order they
    # were made. The lam that radius control finds is written into ``params`` by the viewer
    # (it is what the slider shows); it belongs to the step whose radius found it.
    def _state(self):
        return self.edit, replace(self.params)

    def _record(self, before):
        """Make ``before`` (a :meth:`_state`) one undo step, unless nothing changed since."""
        if before != self._state():
            self._undo.append(before)
            self._redo.clear()

    def _push(self, new):
        if new != self.edit:
            self._undo.append(self._state())
            self._redo.clear()
            self.edit = new
        return new

    def set_params(self, **kw):
        """Change parameters (one undo step); bad values raise InputError and change nothing."""
        for k in kw:
            if k not in Params.__dataclass_fields__:
                raise InputError(f"unknown parameter {k!r}; known: {', '.join(Params.__dataclass_fields__)}")
        new = replace(self.params, **kw)
        if "lam" in kw and "use_radius" not in kw:
            new.use_radius = False             # a lam typed or slid takes over from radius control
        if "radius" in kw and "use_radius" not in kw:
            new.use_radius = True
        new.check()
        if new != self.params:
            self._undo.append(self._state())
            self._redo.clear()
            self.params = new
        return new

    def toggle_handle(self, v):
        """Ctrl+click: add ``v`` (or the brush region around it); remove it if it is a handle."""
        h = list(self.edit.handles)
        if v in h:
            region = set(self.brush_region(v))
            h = [i for i in h if i not in region] if self.params.brush > 0 else [i for i in h if i != v]
        else:
            fixed = set(self.edit.fixed)
            h = sorted(set(h) | {i for i in self.brush_region(v) if i not in fixed})
        return self._push(replace(self.edit, handles=tuple(int(i) for i in h),
                                  offset=self.edit.offset if h else (0.0, 0.0, 0.0),
                                  rotation=self.edit.rotation if h else None))

    def set_handles(self, ids):
        ids = self._indices("handles", ids)
        return self._push(replace(self.edit, handles=ids, fixed=tuple(i for i in self.edit.fixed if i not in ids)))

    def toggle_fixed(self, v):
        f = list(self.edit.fixed)
        f = [i for i in f if i != v] if v in f else sorted(f + [int(v)])
        return self._push(replace(self.edit, fixed=tuple(f), handles=tuple(i for i in self.edit.handles if i != v)))

    def set_fixed(self, ids):
        ids = self._indices("fixed", ids)
        return self._push(replace(self.edit, fixed=ids, handles=tuple(i for i in self.edit.handles if i not in ids)))

    def set_transform(self, offset, rotation=None, record=True):
        off = tuple(float(x) for x in np.asarray(offset, dtype=float).ravel())
        if len(off) != 3 or not all(math.isfinite(x) for x in off):
            raise InputError(f"offset must be 3 finite numbers, got {offset!r}")
        rot = None if rotation is None else tuple(float(x) for x in np.asarray(rotation, dtype=float).ravel())
        new = replace(self.edit, offset=off, rotation=rot)
        if record:
            return self._push(new)
        self.edit = new                       # during a drag: one undo step for the whole drag
        return new

    def begin_drag(self):
        """Remember the state before a drag; :meth:`end_drag` makes the drag one undo step."""
        self._drag_start = self._state()

    def end_drag(self):
        start = getattr(self, "_drag_start", None)
        self._drag_start = None
        if start is not None:
            self._record(start)

    def reset(self):
        return self._push(Edit())

    def undo(self):
        if not self._undo:
            return False
        self._redo.append(self._state())
        self.edit, self.params = self._undo.pop()
        return True

    def redo(self):
        if not self._redo:
            return False
        self._undo.append(self._state())
        self.edit, self.params = self._redo.pop()
        return True

    @property
    def can_undo(self):
        return bool(self._undo)

    @property
    def can_redo(self):
        return bool(self._redo)

    def _indices(self, name, ids):
        a = np.atleast_1d(np.asarray(ids))
        if a.size and not np.issubdtype(a.dtype, np.integer):
            raise InputError(f"{name}: vertex indices must be integers, got {a[:3].tolist()}")
        bad = a[(a < 0) | (a >= self.n)]
        if bad.size:
            raise InputError(f"{name}: vertex {int(bad[0])} is out of range (the mesh has {self.n} vertices)")
        return tuple(sorted(set(int(i) for i in a)))

    def brush_region(self, v):
        """Vertices within the brush radius of ``v`` along mesh edges (just ``v`` when the brush is 0)."""
        r = self.params.brush * self.diagonal
        if r <= 0:
            return [int(v)]
        from scipy.sparse.csgraph import dijkstra
        if self._adj is None:
            import scipy.sparse as sp
            F, V = self.mesh.F, self.mesh.V
            e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
            w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
            A = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(self.n, self.n)).tocsr()
            self._adj = A.maximum(A.T)
        d = dijkstra(self._adj, indices=int(v), limit=r)
        return [int(i) for i in np.flatnonzero(np.isfinite(d))]

    # -- sessions -------------------------------------------------------
    def to_json(self):
        e = self.edit
        return {"version": SESSION_VERSION, "mesh": None if self.mesh.path is None else os.path.abspath(self.mesh.path),
                "mesh_hash": self.mesh_hash, "handles": list(e.handles),
                "fixed": list(e.fixed), "offset": list(e.offset),
                "rotation": None if e.rotation is None else list(e.rotation),
                "params": dict(self.params.__dict__)}

    def save(self, path):
        from lqh.core.atomic import atomic_open
        data = json.dumps(self.to_json(), indent=1).encode()
        with atomic_open(path, "wb") as fh:
            fh.write(data)

    @staticmethod
    def read(path):
        """Parse a session file; returns the dict (the mesh is not loaded)."""
        try:
            with open(path, "rb") as fh:
                data = json.loads(fh.read().decode("utf-8"))
        except FileNotFoundError:
            raise InputError(f"session file not found: {path}") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"session file {path} is not valid JSON: {exc}") from None
        if not isinstance(data, dict) or data.get("version") != SESSION_VERSION:
            raise InputError(f"session file {path} is not an lqh session (version {SESSION_VERSION})")
        for key in ("mesh", "mesh_hash", "handles", "fixed", "offset", "params"):
            if key not in data:
                raise InputError(f"session file {path} has no {key!r}")
        check_session(data, str(path))            # every value's type, in lqh.app.schema
        return data

    def apply(self, data, path="session"):
        """Take handles, fixed vertices, transform and parameters from a parsed session."""
        if data["mesh_hash"] != self.mesh_hash:
            raise InputError(f"{path} was saved for a different mesh (its mesh hash does not match the loaded mesh; "
                             "the file may have changed since)")
        try:
            params = Params(**{k: v for k, v in data["params"].items() if k in Params.__dataclass_fields__}).check()
        except TypeError as exc:
            raise InputError(f"{path}: bad params: {exc}") from None
        handles = self._indices("handles", data["handles"])
        fixed = self._indices("fixed", data["fixed"])
        new = Edit(handles=handles, fixed=fixed, offset=tuple(float(x) for x in data["offset"]),
                   rotation=None if data.get("rotation") is None else tuple(float(x) for x in data["rotation"]))
        if len(new.offset) != 3 or not all(math.isfinite(x) for x in new.offset):
            raise InputError(f"{path}: offset must be 3 finite numbers")
        before = self._state()
        self.params, self.edit = params, new
        self._record(before)

    # -- what to solve --------------------------------------------------
    def request(self, canonical=False):
        return SolveRequest(edit=self.edit, params=replace(self.params), canonical=canonical)


@dataclass
class SolveRequest:
    edit: Edit
    params: Params
    canonical: bool = False         # a cold, deterministic solve (after a drag ends, for undo/sessions)
    id: int = 0


@dataclass
class SolveReply:
    request: SolveRequest
    V: np.ndarray = None
    U: np.ndarray = None
    stats: dict = None
    error: str = None               # one line, when the solve could not run
    ok: bool = False
    magnitude: np.ndarray = None    # |U_i|, for the colormap
    preview: bool = False           # a coarse proxy's deformation, shown until the exact one replaces it
    boundary: tuple = None          # (nodes (k,3), edges (e,2)) of the support's outer boundary
    inside: np.ndarray = None       # vertices inside the support (support_inside), sorted ids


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
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    n = len(moved)
    still = ~moved
    if not moved.any() or not still.any():
        return None, np.zeros(0, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    es = e[still[e[:, 0]] & still[e[:, 1]]]
    A = sp.coo_matrix((np.ones(len(es)), (es[:, 0], es[:, 1])), shape=(n, n))
    _, lab = connected_components(A, directed=False)
    sizes = np.bincount(lab[still], minlength=lab.max() + 1)
    big = (sizes >= min_share * still.sum()) | (sizes == sizes.max())
    outside = still & big[lab]
    islands = np.flatnonzero(still & ~outside)
    return rim_edges(F, moved, outside), islands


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
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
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
    ef = e[far[e[:, 0]] & far[e[:, 1]]]
    A = sp.coo_matrix((np.ones(len(ef)), (ef[:, 0], ef[:, 1])), shape=(n, n))
    _, lab = connected_components(A, directed=False)
    sizes = np.bincount(lab[far], minlength=lab.max() + 1)
    big = (sizes >= min_share * far.sum()) | (sizes == sizes.max())
    outside = far & big[lab]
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


# ---------------------------------------------------------------------------
# Autosave and crash recovery
# ---------------------------------------------------------------------------
def state_dir():
    """Where the app keeps its autosave: ``$LQH_STATE_DIR``, else ``$XDG_STATE_HOME/lqh`` or ``~/.local/state/lqh``."""
    if os.environ.get("LQH_STATE_DIR"):
        return Path(os.environ["LQH_STATE_DIR"])
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "lqh"


def output_dir(mesh_path=None):
    """Where the app's export, session and screenshot go by default: ``$LQH_OUTPUT_DIR``; else the
    mesh's own folder when it can be written and is not the demo meshes' cache; else ``~/lqh``."""
    if os.environ.get("LQH_OUTPUT_DIR"):
        return Path(os.environ["LQH_OUTPUT_DIR"]).expanduser().absolute()
    if mesh_path is not None:
        from lqh.core.demo import cache_dir
        folder = Path(mesh_path).expanduser().absolute().parent
        cache = Path(cache_dir()).expanduser().absolute()
        if os.access(folder, os.W_OK) and cache not in (folder, *folder.parents):
            return folder
    return Path.home() / "lqh"


def default_paths(mesh_path=None):
    """The panel's default file names: the mesh's name in :func:`output_dir` (``blob-deformed.obj``)."""
    stem = Path(mesh_path).stem if mesh_path else "mesh"
    folder = output_dir(mesh_path)
    return {"export": str(folder / f"{stem}-deformed.obj"), "session": str(folder / f"{stem}-session.json"),
            "screenshot": str(folder / f"{stem}.png")}


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Autosave:
    """Periodic session autosave, and an offer to restore after a crash.

    ``autosave.json`` is written atomically whenever the edit or the
    parameters changed and ``interval`` seconds passed, and on exit.
    ``running.pid`` marks a live run; a marker whose process is gone means the
    last run crashed, and :attr:`offer` is then the path of its autosave.
    """

    def __init__(self, folder, interval=2.0):
        self.folder = Path(folder)
        self.interval = interval
        self.offer = None
        self._last = None
        self._t = 0.0
        self.enabled = True

    @classmethod
    def start(cls, folder=None, interval=2.0):
        a = cls(folder or state_dir(), interval)
        try:
            a.folder.mkdir(parents=True, exist_ok=True)
            marker, save = a.folder / "running.pid", a.folder / "autosave.json"
            if marker.exists():
                try:
                    pid = int(marker.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _alive(pid):
                    a.enabled = False            # another run owns the autosave: leave it alone
                    return a
                if save.exists():
                    a.offer = str(save)
            # keep the crashed run's session until the user decides: autosave to a new file
            from lqh.core.atomic import atomic_open
            with atomic_open(marker, "wb") as fh:
                fh.write(str(os.getpid()).encode())
        except OSError:
            a.enabled = False                    # a read-only home must not stop the app
        return a

    @property
    def path(self):
        return self.folder / ("autosave.json" if self.offer is None else "autosave.new.json")

    def maybe_save(self, session, force=False):
        if not self.enabled:
            return False
        state = (session.edit, tuple(sorted(session.params.__dict__.items())), id(session.mesh))
        now = time.monotonic()
        if state == self._last or (not force and now - self._t < self.interval):
            return False
        try:
            session.save(self.path)
        except (OSError, LqhError):
            return False
        self._last, self._t = state, now
        return True

    def discard(self):
        """Decline the offer: the crashed run's session is given up, this run's autosave takes its place."""
        self._settle()
        self.offer = None

    def taken(self):
        """The offer was restored: autosave to ``autosave.json`` from now on (see :meth:`discard`)."""
        self.discard()

    def _settle(self):
        """While an offer stands this run autosaves to ``autosave.new.json``; once the offer is restored,
        discarded or left standing at exit, that file becomes ``autosave.json`` (none is left behind)."""
        new = self.folder / "autosave.new.json"
        try:
            if new.exists():
                os.replace(new, self.folder / "autosave.json")
        except OSError:
            pass

    def close(self, session):
        """Clean exit: save once more and remove the marker (no restore offer next time)."""
        if not self.enabled:
            return
        self.maybe_save(session, force=True)
        self._settle()
        try:
            (self.folder / "running.pid").unlink()
        except OSError:
            pass


# ---------------------------------------------------------------------------
# The worker thread
# ---------------------------------------------------------------------------
class SolverWorker:
    """Runs deformations off the UI thread. The newest request wins.

    ``submit`` replaces any request not yet started (coalescing); results come
    back through ``replies`` (a queue the UI drains each frame). Energies and
    :class:`~lqh.deform.Deformer` objects are cached per configuration, so a
    drag is warm-started.
    """

    def __init__(self, mesh, replies=None, events=None):
        self.mesh = mesh
        self.replies = queue.Queue() if replies is None else replies   # anything with put(reply)
        self.events = events         # callable(tuple) told of ("ready",), ("start", id, t) and ("done", id)
        self._lock = threading.Condition()
        self._pending = None
        self._busy = False
        self._stop = False
        self._energies = {}
        self._deformers = {}
        self._next_id = 0
        self.fault = None            # tests inject a callable(request) raising here
        self.cancel_after = float("inf")   # seconds a superseded drag solve may keep running
        self.setting_up = True             # the worker builds the default energy first
        self.stage = None                  # (what the set-up is doing, since when)
        self._boundary = None              # (support, boundary_indices, inside ids) of the last reply
        self._current = (None, 0.0)
        self.preview_support = PREVIEW_SUPPORT   # a solve expected to move this many vertices is previewed
        self._proxy = None                  # lqh.deform.preview.CoarseProxy, once built
        self._proxy_job = None              # (job, box) building it in a process of its own
        self._exact_support = {}            # a request's key (see _solve) -> its last exact solve's support size
        self._previewed = False             # the running solve was previewed: a newer edit cancels it
        self._thread = threading.Thread(target=self._run, name="lqh-solver", daemon=True)
        self._thread.start()

    def submit(self, req, keep_id=False):
        with self._lock:
            if keep_id:                  # numbered by the caller (SolverProcess)
                self._next_id = max(self._next_id, req.id)
            else:
                self._next_id += 1
                req.id = self._next_id
            self._pending = req
            self._lock.notify()
        return req.id

    @property
    def idle(self):
        with self._lock:
            return self._pending is None and not self._busy

    def stop(self):
        with self._lock:
            self._stop = True
            self._lock.notify()
        self._thread.join(timeout=5)

    def _run(self):
        # set up the default energy at once, so the first click does not wait for it
        self.setting_up = True
        d = Params()
        self._stage(f"building the {d.energy} operators for {len(self.mesh.V):,} vertices")
        try:
            self._deformer(d)
        except Exception:                      # a bad mesh shows its error at the first solve instead
            pass
        kernels.compile_in_background()        # numpy kernels serve until the compiled ones are ready
        self._start_proxy()
        self.setting_up = False
        self._emit("ready")
        while True:
            with self._lock:
                while self._pending is None and not self._stop:
                    self._lock.wait()
                if self._stop:
                    return
                req, self._pending = self._pending, None
                self._busy = True
                self._current = (req, time.monotonic())
            self._emit("start", req.id, self._current[1])
            try:
                reply = self._solve(req)
            except Cancelled:
                reply = None                   # superseded: the newer request runs next
            except LqhError as exc:
                reply = SolveReply(req, error=str(exc))
            except Exception as exc:           # never kill the worker; show it in the UI
                reply = SolveReply(req, error=f"{type(exc).__name__}: {exc}")
            if reply is not None:
                self.replies.put(reply)
            with self._lock:
                self._busy = False
            self._emit("done", req.id)

    def _stage(self, what):
        """Say what the set-up is doing (``stage``: (words, monotonic start)); the panel shows it."""
        self.stage = (what, time.monotonic())
        self._emit("stage", what)

    def _emit(self, *event):
        if self.events is not None:
            self.events(event)

    # -- previews of slow solves ----------------------------------------
    def _start_proxy(self):
        """Build the coarse proxy for previews in a process of its own, for meshes of over PREVIEW_FACES
        faces (smaller ones solve large regions fast enough)."""
        from lqh.deform.preview import CoarseProxy
        if len(self.mesh.F) > PREVIEW_FACES:
            self._proxy_job = run_in_process(CoarseProxy.build_parts, self.mesh.V, self.mesh.F, name="lqh-proxy")

    @property
    def previews_ready(self):
        """True once the coarse proxy is built (large meshes), so slow solves are previewed."""
        return self._ready_proxy() is not None

    def _ready_proxy(self):
        if self._proxy is None and self._proxy_job is not None and not self._proxy_job[0].is_alive():
            from lqh.deform.preview import CoarseProxy
            job, box = self._proxy_job
            self._proxy_job = None
            if "out" in box:
                self._proxy = CoarseProxy(self.mesh.V, self.mesh.F, parts=box["out"])
        return self._proxy

    def _preview(self, req, key):
        """The coarse proxy's deformation for ``req``, when its exact solve is expected to move at least
        ``preview_support`` vertices (:func:`lqh.deform.preview.wants_preview`): as many as the last
        exact solve with the same ``key`` (the same request but for the drag) moved, or, when there was
        none or it moved nothing, as the proxy's deformation predicts. A count, not a time: whether a
        solve is previewed (and so cancellable) does not depend on how busy the machine is. None
        otherwise (or while the proxy is not built)."""
        from lqh.deform.preview import wants_preview
        e, p = req.edit, req.params
        known = self._exact_support.get(key)
        if p.mode == "global" or not e.handles or (known and known < self.preview_support):
            return None
        proxy = self._ready_proxy()
        if proxy is None:
            return None
        rot = None if e.rotation is None else [np.asarray(e.rotation, dtype=np.float64).reshape(3, 3)]
        pv = proxy.deform([list(e.handles)], [np.asarray(e.offset, dtype=np.float64)], rotations=rot,
                          fixed=list(e.fixed) if e.fixed else (), lam=None if p.use_radius else p.lam,
                          radius=p.radius if p.use_radius else None, mode=p.mode, energy=p.energy,
                          discretization=p.discretization)
        if not wants_preview(known, pv, self.preview_support):
            return None
        mag = np.sqrt((pv.U ** 2).sum(axis=1))
        stats = {"status": "preview", "solver": f"coarse proxy ({pv.proxy_vertices:,} vertices)",
                 "support_size": int(np.count_nonzero(mag)), "iterations": 0, "kkt_residual": None,
                 "solve_seconds": pv.seconds, "lam": None if p.use_radius else p.lam,
                 "radius": p.radius if p.use_radius else None, "mode": p.mode}
        return SolveReply(req, V=pv.V, U=pv.U, stats=stats, ok=True, magnitude=mag, preview=True)

    def busy_seconds(self):
        """How long the running solve has been going (0 when idle)."""
        with self._lock:
            if not self._busy:
                return 0.0
            return time.monotonic() - self._current[1]

    def _superseded(self):
        """Stop the running solve when a newer request waits and this one is a canonical
        re-solve (after a drag, a slider or an undo: the newer edit makes it stale) or has
        already run for ``cancel_after`` seconds (default: never). Drag solves are not
        cancelled: during a drag a new request comes every frame, and cancelling would
        starve the solver whenever one solve takes longer than a frame."""
        if self._pending is None:
            return False
        req, t0 = self._current
        return req.canonical or self._previewed or time.monotonic() - t0 > self.cancel_after

    def _deformer(self, p):
        from lqh.deform.deformer import Deformer
        from lqh.core.energy import build_energy
        ek = (p.energy, p.discretization)
        if ek not in self._energies:
            self._energies[ek] = build_energy(self.mesh.V, self.mesh.F, p.energy, p.discretization)
        key = ek + (p.solver,)
        if key not in self._deformers:
            self._deformers[key] = Deformer(self.mesh.V, self.mesh.F, p.energy, p.discretization, "grouped",
                                            p.solver, E=self._energies[ek])
            self._deformers[key].should_stop = self._superseded
        return self._deformers[key]

    def _solve(self, req):
        if self.fault is not None:
            self.fault(req)
        e, p = req.edit, req.params
        t0 = time.perf_counter()
        if not e.handles:
            V = self.mesh.V.copy()
            return SolveReply(req, V=V, U=np.zeros_like(V), ok=True, magnitude=np.zeros(len(V)),
                              stats={"status": "no handles", "solver": "-", "support_size": 0, "iterations": 0,
                                     "kkt_residual": 0.0, "solve_seconds": 0.0, "lam": None, "radius": 0.0,
                                     "mode": p.mode})
        if p.mode == "global" and not e.fixed:
            # the global baseline with nothing held still only translates the whole mesh: keep it still
            V = self.mesh.V.copy()
            return SolveReply(req, V=V, U=np.zeros_like(V), ok=True, magnitude=np.zeros(len(V)),
                              stats={"status": "needs fixed vertices", "solver": "-", "support_size": 0,
                                     "iterations": 0, "kkt_residual": 0.0, "solve_seconds": 0.0, "lam": None,
                                     "radius": 0.0, "mode": p.mode})
        # what a solve's cost depends on, but for the drag itself: a drag repeats the key, a new
        # handle set, mode or radius (or lam) starts a new one, whose cost is not known yet
        key = (tuple(e.handles), tuple(e.fixed), p.mode, p.energy, p.discretization, p.solver, p.use_radius,
               p.radius if p.use_radius else p.lam)
        self._previewed = False
        try:
            preview = self._preview(req, key)
        except LqhError:
            preview = None                             # the exact solve reports the problem
        if preview is not None:
            self.replies.put(preview)
            self._previewed = True                     # a newer edit now cancels the exact solve
        d = self._deformer(p)
        d.set_handles([list(e.handles)], fixed=list(e.fixed) if e.fixed else None)
        rot = None if e.rotation is None else np.asarray(e.rotation).reshape(3, 3)
        d.move(0, np.asarray(e.offset)[:d.dim] if d.dim == 2 else e.offset, rot)
        if p.mode == "global":
            res = d.deform(mode="global")
        elif p.use_radius:
            res = d.deform(radius=p.radius, mode=p.mode, canonical=req.canonical)
        else:
            res = d.deform(lam=p.lam, mode=p.mode, canonical=req.canonical)
        stats = res.summary()
        stats["solve_seconds"] = time.perf_counter() - t0
        self._exact_support[key] = stats["support_size"]
        sup = res.support
        mag = np.zeros(len(res.U))
        mag[sup] = np.sqrt((res.U[sup] ** 2).sum(axis=1))     # the work follows the support
        if self._boundary is None or not np.array_equal(self._boundary[0], sup):
            # the curve depends on the support only: a drag that keeps it (radius control, field
            # mode, small steps) reuses it instead of a connected-components pass over the mesh
            moved = np.zeros(len(res.U), dtype=bool)
            moved[sup] = True
            inside = support_inside(self.mesh.F, moved)
            self._boundary = (sup.copy(), rim_edges(self.mesh.F, moved, ~inside), np.flatnonzero(inside))
        b, inside = self._boundary[1], self._boundary[2]
        return SolveReply(req, V=res.V, U=res.U, stats=stats, ok=res.ok, magnitude=mag,
                          boundary=None if b is None else (res.V[b[0]], b[1]), inside=inside)


# ---------------------------------------------------------------------------
# The solver process
# ---------------------------------------------------------------------------
def _pack(reply, mesh):
    """``(reply without its per-vertex arrays, (rows, V, U, |U|) on the rows that moved))``.

    What crosses the pipe follows the support, not the mesh; :func:`_unpack`
    rebuilds the same arrays bit for bit (the other rows are the mesh's own
    and zeros; only a -0.0 outside the moved rows comes back as 0.0).
    """
    if reply.V is None:
        return reply, None
    moved = np.flatnonzero(np.any(reply.U != 0, axis=1) | np.any(reply.V != mesh.V, axis=1))
    mag = None if reply.magnitude is None else reply.magnitude[moved]
    return replace(reply, V=None, U=None, magnitude=None), (moved, reply.V[moved], reply.U[moved], mag)


def _unpack(reply, rows, mesh):
    if rows is None:
        return reply
    moved, Vr, Ur, mr = rows
    V = mesh.V.copy()
    V[moved] = Vr
    U = np.zeros_like(mesh.V)
    U[moved] = Ur
    mag = None
    if mr is not None:
        mag = np.zeros(len(mesh.V))
        mag[moved] = mr
    return replace(reply, V=V, U=U, magnitude=mag)


def _serve(conn, mesh_file):
    """The solver process: a :class:`SolverWorker` on the mesh pickled in ``mesh_file`` (which it
    deletes), fed with requests from ``conn``.

    Its replies and events go back on ``conn``; a reply that cannot be packed
    or sent becomes an error reply, so every request gets an answer.
    """
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # Ctrl+C is the app's to handle; it stops us
    lock = threading.Lock()

    def send(msg):
        with lock:
            try:
                conn.send(msg)
                return True
            except (OSError, ValueError):              # the app has gone
                return True
            except Exception:                          # (a message that does not pickle)
                return False

    class Out:
        def put(self, reply):
            try:
                msg = ("reply",) + _pack(reply, mesh)
            except Exception as exc:
                msg = None
                why = f"{type(exc).__name__}: {exc}"
            if msg is None or not send(msg):
                why = why if msg is None else "the result could not be sent back"
                send(("reply", SolveReply(reply.request, error=why), None))

    import pickle
    try:
        with open(mesh_file, "rb") as fh:
            mesh = pickle.load(fh)
    except FileNotFoundError:                          # stopped before it started: nothing to say
        os._exit(0)
    except Exception as exc:
        print(f"lqh-app: error: the solver process could not read its mesh ({exc})", file=sys.stderr)
        os._exit(1)
    finally:
        _unlink_quietly(mesh_file)
    worker = SolverWorker(mesh, replies=Out(), events=send)
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            except Exception as exc:                   # (a setting that does not unpickle here)
                print(f"lqh-app: warning: the solver process ignored a message it could not read ({exc})",
                      file=sys.stderr)
                continue
            if msg[0] == "submit":
                worker.submit(msg[1], keep_id=True)
            elif msg[0] == "set":
                setattr(worker, msg[1], msg[2])
            else:                                      # "stop"
                break
    finally:
        worker.stop()
    sys.stderr.flush()
    os._exit(0)                  # at once: an interpreter's teardown with numba loaded takes ~0.3 s


_SPAWN_LOCK = threading.Lock()


def _spawn(target, args, name):
    """Start ``target(conn, *args)`` in a spawned daemon process; returns ``(our end of the pipe, process)``.

    Spawn, never fork: the app's process holds an OpenGL context. A spawned
    child runs the parent's main script again unless it is hidden while the
    child starts; the child needs only lqh, and a script that uses the app
    without an ``if __name__ == "__main__"`` guard would start itself over.
    ``target`` and ``args`` must be picklable without ``__main__`` (keep
    them small: ``start()`` waits until the child has read them).
    """
    import multiprocessing as mp
    ctx = mp.get_context("spawn")
    conn, child = ctx.Pipe()
    proc = ctx.Process(target=target, args=(child,) + tuple(args), name=name, daemon=True)
    with _SPAWN_LOCK:                                   # (two spawns at once would lose __main__)
        main = sys.modules.get("__main__")
        sys.modules["__main__"] = types.ModuleType("__main__")
        try:
            proc.start()
        finally:
            sys.modules["__main__"] = main
    child.close()
    return conn, proc


def _one_shot(conn, fn, args):
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        out = ("out", fn(*args))
    except LqhError as exc:
        out = ("error", str(exc))
    except Exception as exc:
        out = ("error", f"{type(exc).__name__}: {exc}")
    try:
        conn.send(out)
    except (OSError, ValueError):                       # the app has gone
        pass
    except Exception as exc:                            # (a result that does not pickle)
        try:
            conn.send(("error", f"the result could not be sent back ({type(exc).__name__}: {exc})"))
        except Exception:
            pass
    sys.stderr.flush()
    os._exit(0)


class _Job:
    """What :func:`run_in_process` returns first: ``is_alive()`` and ``join()``, like a thread's,
    read the child's answer on the caller's thread (a thread of the viewer's process would get
    the GIL only between frames, and give it back, a frame each, at every read of the pipe)."""

    def __init__(self, name, box):
        self.name, self.box = name, box
        self._conn = self._proc = None

    def _pump(self, wait):
        conn, proc = self._conn, self._proc
        if conn is None:
            return
        try:
            if not conn.poll(wait):
                return
            kind, value = conn.recv()
            self.box[kind] = value
        except Exception:                       # EOF: it died without an answer
            proc.join(timeout=2)
            self.box["error"] = f"the {self.name} process stopped ({_exit_reason(proc.exitcode)})"
        conn.close()
        self._conn = None
        threading.Thread(target=proc.join, args=(5,), daemon=True).start()      # (reaped, not waited for)

    def is_alive(self):
        self._pump(0)
        return self._conn is not None

    def join(self, timeout=None):
        end = None if timeout is None else time.monotonic() + timeout
        while self._conn is not None and (end is None or time.monotonic() < end):
            self._pump(0.05)


def run_in_process(fn, *args, name="lqh-job"):
    """``fn(*args)`` in a process of its own; returns ``(job, box)`` at once.

    ``job`` has ``is_alive()`` and ``join(timeout)``; once it is not alive,
    ``box`` has ``"out"`` (the result) or a one-line ``"error"``, also when
    the process died. The app runs mesh loads and merges so: a thread of its
    own process gets the GIL only between polyscope's frames (measured
    headlessly on the horse with frames drawing: merging the built-in head
    onto the body took 51-57 s on a thread, 2.6-3.2 s in a process). ``fn``
    and ``args`` must be picklable (a module-level function outside
    ``__main__``; small arguments: the spawn waits until the child has read them).
    """
    box = {}
    job = _Job(name, box)
    try:
        job._conn, job._proc = _spawn(_one_shot, (fn, args), name)
    except Exception as exc:
        box["error"] = f"could not start the {name} process ({type(exc).__name__}: {exc})"
    return job, box


def merge_both(source, target):
    """Both merges of ``source`` onto ``target`` (paths): {field: (merged mesh, report, |correction| per vertex)}.

    The app's merge view runs this with :func:`run_in_process`.
    """
    from lqh.merge.merging import merge
    from lqh.core.mesh import read_mesh
    src, tgt = read_mesh(source), read_mesh(target)
    out = {}
    for fld in ("harmonic", "localized"):
        m, rep = merge(src, tgt, field=fld)
        mag = np.zeros(len(m.V))
        s2o = rep.source_to_output
        mag[s2o] = np.sqrt(((m.V[s2o] - src.V) ** 2).sum(axis=1))
        out[fld] = (m, rep, mag)
    return out


def _exit_reason(code):
    import signal
    if code is None:
        return "it did not answer"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _unlink_quietly(path):
    try:
        os.unlink(path)
    except OSError:
        pass


class _Replies:
    """``SolverProcess.replies``: a queue whose ``get`` first reads what the process has sent."""

    def __init__(self, owner):
        self._owner, self._q = owner, queue.Queue()

    def put(self, reply):
        self._q.put(reply)

    def get_nowait(self):
        self._owner.pump()
        return self._q.get_nowait()

    def get(self, timeout=None):
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                return self.get_nowait()
            except queue.Empty:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    raise
                self._owner.pump(wait=0.05 if left is None else min(left, 0.05))

    def empty(self):
        self._owner.pump()
        return self._q.empty()


class SolverProcess:
    """:class:`SolverWorker`'s interface, with the solver in a process of its own.

    polyscope's frame loop holds the GIL for the whole frame (the render and,
    in a window, the wait for the screen's refresh), so a solver *thread* ran
    only in the gaps the frames left it: at a fixed lambda on the horse its
    solves took 0.5-0.8 s against 40-50 ms in a process (``python -m
    benchmarks.app_bench --lam 1.5e5``), and the app had to pause every frame to let
    it run at all. A process has its own interpreter. It runs a
    :class:`SolverWorker` (so the newest request still wins, and superseded
    canonical solves are still cancelled); this object numbers the requests
    and sends them down a pipe, and reads the replies, rebuilt from the rows
    that moved, whenever ``replies``, ``idle`` or ``busy_seconds`` is asked
    (:meth:`pump`). No thread of this process is involved: one would get the
    GIL only between frames, and each of its pipe reads would cost a frame.
    The mesh goes to the process in a temporary file, so that nothing waits
    while it starts. If the process dies (a crash in native code), the
    request in flight gets an error reply, and the next request starts a new
    process; the app and its session live on.

    ``fault`` and ``cancel_after`` are passed on to the process's worker (a
    ``fault`` must be picklable).
    """

    def __init__(self, mesh):
        self.mesh = mesh
        self.replies = _Replies(self)
        self._lock = threading.RLock()     # pump() may run on several threads (tests); one at a time
        self._next_id = 0
        self._done = 0                     # every request up to this id is answered or dropped
        self._answered = 0                 # the newest request a reply came for
        self._current = None               # (id, monotonic start) of the solve running
        self._last = None                  # the newest request: it gets the error if the process dies
        self._settings = {}                # sent again to a new process
        self._proc = self._conn = None
        self._mesh_file = None
        self._stopping = False
        self._setting_up = True
        self._start()

    def _start(self):
        import pickle
        import tempfile
        self._setting_up = True
        self.stage = ("starting the solver process", time.monotonic())
        fd, path = tempfile.mkstemp(prefix="lqh-mesh-", suffix=".pickle")
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(self.mesh, fh, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            conn, proc = _spawn(_serve, (path,), "lqh-solver")
        except BaseException:
            _unlink_quietly(path)
            raise
        self._proc, self._conn, self._mesh_file = proc, conn, path
        weakref.finalize(self, _unlink_quietly, path)  # (at exit too, if the process never read it)
        for key, value in self._settings.items():
            self._send(("set", key, value))

    def _send(self, msg):
        try:
            self._conn.send(msg)               # small, and the process reads at once: never blocks
        except Exception:                      # it died: pump() answers the request in flight
            pass

    def pump(self, wait=0.0):
        """Read everything the process has sent (waiting up to ``wait`` s for the first message)."""
        with self._lock:
            conn, proc = self._conn, self._proc
            if conn is None or proc is None:
                return
            try:
                ready = conn.poll(wait)
                while ready:
                    self._handle(conn.recv())
                    ready = conn.poll(0)
            except Exception:                  # EOF: it died (or sent what does not unpickle)
                self._died(proc)

    def _handle(self, msg):
        kind = msg[0]
        if kind == "reply":
            try:
                reply = _unpack(msg[1], msg[2], self.mesh)
            except Exception as exc:           # pragma: no cover - a reply the child packed wrongly
                reply = SolveReply(msg[1].request, error=f"{type(exc).__name__}: {exc}")
            self._answered = max(self._answered, reply.request.id)
            self.replies.put(reply)
        elif kind == "ready":
            self._setting_up = False
        elif kind == "stage":
            self.stage = (msg[1], time.monotonic())
        elif kind == "start":
            self._current = (msg[1], msg[2])
        elif kind == "done":
            self._done = max(self._done, msg[1])
            if self._current is not None and self._current[0] <= msg[1]:
                self._current = None

    def _died(self, proc):
        proc.join(timeout=2)
        self._close()
        last = self._last
        lost = last is not None and max(self._done, self._answered) < last.id
        self._done, self._current = self._next_id, None
        self._setting_up = False
        if lost:
            self.replies.put(SolveReply(last, error=f"the solver process stopped ({_exit_reason(proc.exitcode)}); "
                                                    "the next edit starts a new one"))

    def _close(self):
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None
        if self._mesh_file is not None:        # (the process deletes it once read; not if it died first)
            _unlink_quietly(self._mesh_file)
            self._mesh_file = None

    def submit(self, req):
        with self._lock:
            self.pump()                        # (a death is noticed before the request is sent)
            self._next_id += 1
            req.id = self._next_id
            self._last = req
            if self._stopping:
                return req.id
            if self._proc is None:
                try:
                    self._start()
                except Exception as exc:       # (no process could be started: say so; try again next time)
                    self._done = self._next_id
                    self.replies.put(SolveReply(req, error=f"could not start the solver process "
                                                           f"({type(exc).__name__}: {exc})"))
                    return req.id
            self._send(("submit", req))
        return req.id

    @property
    def setting_up(self):
        self.pump()
        return self._setting_up

    @property
    def idle(self):
        with self._lock:
            self.pump()
            return self._done >= self._next_id

    def busy_seconds(self):
        """How long the running solve has been going (0 when idle)."""
        with self._lock:
            self.pump()
            if self._done >= self._next_id or self._current is None:
                return 0.0
            return time.monotonic() - self._current[1]

    @property
    def pid(self):
        with self._lock:
            self.pump()
            return None if self._proc is None else self._proc.pid

    def _set(self, key, value):
        import pickle
        pickle.dumps(value)                    # refuse here what cannot reach the process
        with self._lock:
            self._settings[key] = value
            if self._proc is not None:
                self._send(("set", key, value))

    fault = property(lambda self: self._settings.get("fault"), lambda self, f: self._set("fault", f))
    cancel_after = property(lambda self: self._settings.get("cancel_after", float("inf")),
                            lambda self, s: self._set("cancel_after", s))

    def stop(self):
        """Stop the process; returns at once (the child exits in milliseconds, or is terminated)."""
        with self._lock:
            self._stopping = True
            proc = self._proc
            if proc is None:
                return
            self._send(("stop",))
            self._close()                      # (the mesh file too: a process that has not read it just leaves)

        def reap():
            proc.join(timeout=1.0)
            if proc.is_alive():                # mid-solve: it holds nothing of the user's
                proc.terminate()
                proc.join(timeout=2.0)
        threading.Thread(target=reap, name="lqh-solver-stop", daemon=True).start()


# ---------------------------------------------------------------------------
# PNG writing (atomic, no imaging dependency)
# ---------------------------------------------------------------------------
def write_png(path, rgba):
    """Write an (h, w, 3|4) uint8 image as PNG, atomically."""
    from lqh.core.atomic import atomic_open
    img = np.ascontiguousarray(rgba, dtype=np.uint8)
    h, w, c = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6 if c == 4 else 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    with atomic_open(path, "wb") as fh:
        fh.write(png)


def read_png(path):
    """Read back a PNG written by :func:`write_png` (8-bit RGB/RGBA, no interlace) as an array."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise InputError(f"{path} is not a PNG file")
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n = struct.unpack(">I", data[pos:pos + 4])[0]
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            w, h, depth, ctype = struct.unpack(">IIBB", body[:10])
            c = {2: 3, 6: 4}[ctype]
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + w * c)
    out = np.zeros((h, w * c), dtype=np.int32)
    prev = np.zeros(w * c, dtype=np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        cur = np.zeros(w * c, dtype=np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        else:                                    # sub/avg/paeth need a pixel loop
            for x in range(w * c):
                a = cur[x - c] if x >= c else 0
                b = prev[x]
                cc = prev[x - c] if x >= c else 0
                if f == 1:
                    pred = a
                elif f == 3:
                    pred = (a + b) // 2
                else:
                    p = a + b - cc
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - cc)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else cc)
                cur[x] = (line[x] + pred) & 255
        out[y] = cur
        prev = cur
    return out.reshape(h, w, c).astype(np.uint8)
