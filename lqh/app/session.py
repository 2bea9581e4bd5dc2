"""What the user has done in the app, independent of any window.

:class:`Session` holds the mesh, handles, fixed vertices, the handle transform
and the parameters (:class:`Params`), with undo/redo and JSON session files.
:class:`SolveRequest` is what the solver is asked, :class:`SolveReply` what it
answers (:mod:`lqh.app.worker`, :mod:`lqh.app.process`).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, replace

import numpy as np

from lqh.app.schema import check_session, read_json
from lqh.core.energy import DISCRETIZATIONS, ENERGIES
from lqh.deform.deformer import MODES
from lqh.errors import InputError
from lqh.solvers import BACKENDS as SOLVERS

SESSION_VERSION = 1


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
        data = read_json(path, "session file")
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
