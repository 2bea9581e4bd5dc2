"""Handle-based deformation with localized fields (paper §5.2, docs/method.md §6).

The user moves groups of handle vertices; the displacement ``U`` (one row
per vertex) is a localized field with the handle displacements as boundary
values, and the output is ``V + U``. Outside the influence region ``U`` is
exactly zero, so those vertices are bit-for-bit unchanged.

Modes
-----
``paper``
    Exactly the paper: one scalar localized field per coordinate, each with
    its own l1 term and so its own support. Not rotation invariant: a
    diagonal drag gets a different region than the same drag along an axis.
``grouped`` (default)
    The l1 norm becomes ``sum_i w_i ||U_i||`` (group lasso): one support,
    rotation invariant. When every handle displacement is parallel to one
    direction ``d`` (any translation-only drag of one group, with or without
    fixed vertices) the solution is exactly ``phi d`` with ``phi`` the scalar
    field of the signed lengths (the orthogonal components cost energy and
    norm and have zero boundary values), so it is solved by the scalar
    solver. Otherwise (rotations, groups moving in different directions) the
    exact group solver of :mod:`lqh.solvers.group` runs.
``field``
    One scalar field ``phi`` with ``phi = 1`` on the handles and 0 on the
    fixed vertices; the displacement is ``phi d`` for a single translated
    group. The region does not depend on the drag, so a drag costs no solve.
``global``
    The classic harmonic or biharmonic displacement with the user's fixed
    vertices (the paper's baseline, Figs. 2c-e and 3a). With no fixed
    vertices a translated handle moves the whole mesh rigidly.

Units. In the ``consistent`` discretization the energy lives on the mesh
scaled to unit area, so displacements are divided by ``sqrt(A)`` before the
solve (docs/method.md §2) and ``lam`` means the same on any scaling or remeshing
of the shape. ``radius`` is a fraction of the bounding-box diagonal, or an
absolute length with ``absolute=True``; it sets ``lam`` so that the largest
distance from the handle centroid to a moved vertex is ``radius`` (within
5%).

Example
-------
>>> import lqh
>>> V, F = lqh.icosphere(3)
>>> d = lqh.Deformer(V, F).set_handles([[0]])
>>> res = d.deform(offsets=[[0.0, 0.0, 0.2]], radius=0.3)
>>> res.status, bool(abs(res.radius - 0.3) <= 0.015)
('solved', True)
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from lqh.core.energy import DISCRETIZATIONS, ENERGIES, build_energy, check_choice
from lqh.errors import InputError
from lqh.core.geometry import row_norms
from lqh.core.mesh import validate_mesh
from lqh.core.fields import (GlobalField, LocalizedField, as_index_array, check_lam, check_positive, constraints,
                     free_vertices)
from lqh.solvers import BACKENDS
from lqh.solvers.group import GroupSolver
from lqh.solvers.local import lam_for_radius

__all__ = ["Deformer", "DeformResult", "MODES", "rotation_matrix"]

MODES = ("grouped", "paper", "field", "global")
RADIUS_TOL = 0.02      # radius control stops when the extent is this close to the radius (relative)
# Radius control whose first step is not certified steps back to a smaller region: lam times
# STEP_BACK (radius x0.71 for the biharmonic law r ~ lam^(-1/4)), at most STEP_BACKS times.
# The first certified step back is the answer: a region too large to certify on this mesh
# (half of a 194k-vertex refined horse) gives the largest region found that is, and says so.
STEP_BACK = 4.0
STEP_BACKS = 2
_STATUS_ORDER = ("solved", "solved_fallback", "inaccurate", "failed")


def _ok(status):
    return status in ("solved", "solved_fallback")


def rotation_matrix(axis, angle):
    """Rotation by ``angle`` radians about ``axis`` (3-vector), or a 2x2 rotation if ``axis`` is None."""
    if axis is None:
        c, s = np.cos(angle), np.sin(angle)
        return np.array([[c, -s], [s, c]])
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


@dataclass
class DeformResult:
    """One deformation.

    Attributes
    ----------
    V : (n, d) deformed vertices, same columns as the input.
    U : (n, d) displacement; rows outside the support are exactly zero.
    support : (s,) vertices with ``U_i != 0`` (handles included).
    status : "solved", "solved_fallback", "inaccurate" or "failed" (worst part).
    kkt_residual : the largest relative KKT residual of the parts.
    kkt_residuals : per coordinate (``paper``) or one entry (other modes).
    lam : the lam used (found by radius control when ``radius`` was given).
    extent : largest distance from the handle centroid to a moved vertex.
    radius : ``extent`` as a fraction of the bounding-box diagonal.
    solves : number of field solves this call made (0 when a cached field was reused).
    certified_by_floor : a part is certified only with the rounding floor of its residual
        (docs/method.md §3): its ``kkt_residual`` is above ``tol`` by what rounding explains.
    radius_trials : the radius search's trials, ``(t, extent)`` pairs in the order solved, ``t`` a
        lam per unit drag (see ``Deformer.deform``'s ``radius_guess``); empty when no search ran.
    """

    V: np.ndarray
    U: np.ndarray
    support: np.ndarray
    mode: str
    lam: float
    status: str
    kkt_residual: float
    kkt_residuals: list
    extent: float
    radius: float
    seconds: float
    solve_seconds: float
    iterations: int
    solves: int
    solver: str
    message: str = ""
    target_radius: float = None
    certified_by_floor: bool = False
    radius_trials: list = field(default_factory=list)

    @property
    def ok(self):
        return self.status in ("solved", "solved_fallback")

    @property
    def moved_vertices(self):
        return int(len(self.support))

    @property
    def max_displacement(self):
        return float(row_norms(self.U).max()) if len(self.U) else 0.0

    def summary(self):
        """The JSON-ready facts of this result."""
        return {"mode": self.mode, "lam": self.lam, "radius": self.radius, "target_radius": self.target_radius,
                "support_size": int(len(self.support)), "moved_vertices": self.moved_vertices,
                "max_displacement": self.max_displacement, "kkt_residual": self.kkt_residual,
                "kkt_residuals": self.kkt_residuals, "status": self.status, "solver": self.solver,
                "certified_by_floor": self.certified_by_floor, "iterations": self.iterations,
                "solves": self.solves, "solve_seconds": self.solve_seconds, "message": self.message}


@dataclass
class _Part:
    """What one field solve contributed."""
    status: str
    kkt: float
    iterations: int
    solver: str
    message: str = ""
    rows: np.ndarray = None      # sorted vertices this part moves (None: unknown, read off U)
    by_floor: bool = False       # certified only with the rounding floor (lqh.core.energy.Certificate)


def _rows(parts):
    """Sorted union of the parts' moved vertices, or None when one of them does not know its own."""
    rows = [p.rows for p in parts]
    if any(r is None for r in rows):
        return None
    if not rows:
        return np.zeros(0, dtype=np.int64)
    return rows[0] if len(rows) == 1 else np.unique(np.concatenate(rows))


def _spread(n, rows, phi, vec):
    """The (n, dim) displacement ``phi[:, None] * vec``, written only on ``rows`` (where phi != 0)."""
    U = np.zeros((n, len(vec)))
    U[rows] = phi[rows, None] * vec[None, :]
    return U


class Deformer:
    """Handle-based deformation of one mesh; successive calls are warm-started.

    Parameters
    ----------
    V : (n,3) or (n,2) vertices; F : (m,3) triangles.
    energy : {"biharmonic", "harmonic"}
    discretization : {"consistent", "paper"}
    mode : {"grouped", "paper", "field", "global"}
    solver : backend of the scalar solves ({"auto", "local", "osqp", "clarabel"}).
    tol : relative KKT tolerance a field must meet to count as solved.
    settings : optional :class:`~lqh.solvers.settings.LocalSettings` of the scalar fields' local solver.
    """

    def __init__(self, V, F, energy="biharmonic", discretization="consistent", mode="grouped", solver="auto",
                 tol=1e-6, E=None, settings=None):
        check_choice("energy", energy, ENERGIES)
        check_choice("discretization", discretization, DISCRETIZATIONS)
        check_choice("mode", mode, MODES)
        check_choice("solver", solver, BACKENDS)
        V = np.asarray(V, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] not in (2, 3):
            raise InputError(f"V must have shape (n,3) or (n,2), got {V.shape}")
        if E is None:
            _, F = validate_mesh(V, F)         # before any dtype conversion: 0.5 must not become 0
        self._in_cols = V.shape[1]
        self.planar = V.shape[1] == 2 or not np.any(V[:, 2])
        self.dim = 2 if self.planar else 3
        self.V = V
        self.X = np.ascontiguousarray(V[:, :self.dim])        # the coordinates that move
        self.F = np.asarray(F, dtype=np.int64)
        self.energy, self.discretization, self.mode, self.solver, self.tol = energy, discretization, mode, solver, tol
        self.settings = settings
        V3 = V if V.shape[1] == 3 else np.column_stack([V, np.zeros(len(V))])
        self.E = E if E is not None else build_energy(V3, self.F, energy, discretization)
        self.scale = float(np.sqrt(self.E.area)) if discretization == "consistent" else 1.0
        ref = self.X[self.E.referenced] if self.E.referenced.any() else self.X
        self.diagonal = float(np.linalg.norm(ref.max(axis=0) - ref.min(axis=0))) if len(ref) else 0.0
        self.groups = []
        self.offsets = np.zeros((0, self.dim))
        self.rotations = []
        self.fixed = np.zeros(0, dtype=np.int64)
        self._fields = {}
        self._global = None
        self._group = None
        self._free_key = None
        self._is_free = None
        self._phi_cache = None          # (key, values, lam) -> phi, for the modes whose field repeats
        self._proxy_lam = None          # (group lam, the proxy field's lam) of the last rotation search
        self._canonical = False
        self._radius_guess, self._radius_tol = None, RADIUS_TOL    # this deform call's radius_guess, radius_tol
        self._trials = []               # the radius search's (lam per unit drag, extent) of this call
        self.should_stop = None         # optional callable; True stops a solve with lqh.errors.Cancelled
        self._radius_cache = None       # (key, values, R, mode) -> scalar lam
        # (key, mode, values, R) -> the scalar lam a canonical search found: that search starts from
        # the first guess and every step is a canonical field, so its answer depends on the key alone
        self._canonical_radius = None
        self._search_note = ""          # why the last radius search stopped early (set by _search)

    # -- setting up the edit ------------------------------------------
    def set_handles(self, groups, fixed=None):
        """Handle groups (lists of vertex indices); resets their offsets and rotations."""
        if np.isscalar(groups):
            groups = [[groups]]
        elif len(groups) and np.isscalar(groups[0]):
            groups = [groups]                       # one group given as a flat list
        n = len(self.V)
        gs = [as_index_array(f"handle group {k}", g, n) for k, g in enumerate(groups)]
        if not gs or sum(len(g) for g in gs) == 0:
            raise InputError("at least one handle vertex is needed")
        for k, g in enumerate(gs):
            if len(g) == 0:
                raise InputError(f"handle group {k} is empty")
        as_index_array("handles", np.concatenate(gs), n)      # no vertex in two groups
        self.groups = gs
        if self.discretization == "consistent":           # the unit of length of the handles' components
            self.scale = float(np.sqrt(self.E.area_at(np.concatenate(gs))))
        self.offsets = np.zeros((len(gs), self.dim))
        self.rotations = [None] * len(gs)
        if fixed is not None:
            self.set_fixed(fixed)
        return self

    def set_fixed(self, fixed):
        """Vertices held still (used by every mode; ``global`` needs them to be local)."""
        self.fixed = as_index_array("fixed", [] if fixed is None else fixed, len(self.V))
        return self

    def move(self, group, offset=None, rotation=None):
        """Set group ``group``'s translation (d-vector) and rotation (d x d matrix about its centroid)."""
        if not 0 <= group < len(self.groups):
            raise InputError(f"handle group {group} does not exist (there are {len(self.groups)})")
        if offset is not None:
            self.offsets[group] = self._offset(offset, group)
        if rotation is not None:
            self.rotations[group] = self._rotation(rotation, group)
        return self

    def _offset(self, off, k):
        o = np.asarray(off, dtype=np.float64).ravel()
        if o.size == 3 and self.dim == 2:
            if o[2] != 0:
                raise InputError(f"offset {k} has a z component but the mesh is planar")
            o = o[:2]
        if o.size == 2 and self.dim == 3:
            raise InputError(f"offset {k} has 2 components; the mesh is not planar, give DX DY DZ")
        if o.size != self.dim:
            raise InputError(f"offset {k} must have {self.dim} components, got {o.size}")
        if not np.all(np.isfinite(o)):
            raise InputError(f"offset {k} must be finite, got {o.tolist()}")
        return o

    def _rotation(self, R, k):
        R = np.asarray(R, dtype=np.float64)
        if R.shape == (3, 3) and self.dim == 2:
            if np.abs(R[2, :2]).max() > 1e-9 or np.abs(R[:2, 2]).max() > 1e-9:
                raise InputError(f"rotation {k} leaves the plane of a planar mesh")
            R = R[:2, :2]
        if R.shape != (self.dim, self.dim) or not np.all(np.isfinite(R)):
            raise InputError(f"rotation {k} must be a finite {self.dim}x{self.dim} matrix")
        if np.abs(R.T @ R - np.eye(self.dim)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise InputError(f"rotation {k} is not a rotation matrix (orthonormal, det +1)")
        return R

    # -- the handle targets -------------------------------------------
    def handle_vertices(self):
        return np.concatenate(self.groups) if self.groups else np.zeros(0, dtype=np.int64)

    def handle_displacements(self):
        """(h, d) displacement of every handle vertex, in the order of :meth:`handle_vertices`."""
        out = []
        for g, off, R in zip(self.groups, self.offsets, self.rotations):
            x = self.X[g]
            d = np.broadcast_to(off, x.shape).copy()
            if R is not None:
                c = x.mean(axis=0)
                d += (x - c) @ R.T + c - x
            out.append(d)
        return np.vstack(out) if out else np.zeros((0, self.dim))

    # -- solving --------------------------------------------------------
    def deform(self, lam=None, radius=None, absolute=False, offsets=None, rotations=None, mode=None,
               canonical=False, radius_guess=None, radius_tol=RADIUS_TOL):
        """Deform with the current handles, fixed vertices and transforms.

        Parameters
        ----------
        lam : l1 weight (> 0); larger gives a smaller region. Ignored by ``global``.
        radius : target extent instead of ``lam``: a fraction of the
            bounding-box diagonal, or a length with ``absolute=True``.
        offsets : optional (groups, d) translations to set first.
        rotations : optional list of (d, d) matrices (or None) to set first.
        mode : override the mode chosen at construction.
        canonical : make the result independent of what was solved before:
            radius control searches from its first guess instead of the last
            answer, no cached field is reused, and every scalar field is
            finished by a fresh factorisation of its support system (the
            group solver finishes with fresh Newton steps from its solution
            rounded to 8 digits). Warm starts still speed it up. The app
            uses it when a drag ends, so that undo and saved sessions give the
            same vertices bit for bit.
        radius_guess : optional callable ``guess(trials) -> t or None`` that picks each trial of
            radius control's search, when it has no answer of its own for these handles and this
            radius: ``trials`` are the search's ``(t, extent)`` pairs so far (none for its start),
            ``t`` a lam per unit drag (``lam * scale / |p|``: the scalar field's lam when the mode
            reduces to one, ``lam`` in ``field`` mode), as in ``DeformResult.radius_trials``. A
            guess outside the bracket the trials have found is replaced by its midpoint; None
            (or a guess of None) leaves the step to the search: the scaling law's first guess,
            then power-law steps.
        radius_tol : the relative distance from ``radius`` at which the search stops (default 2%).

        Returns
        -------
        DeformResult
        """
        self._canonical = bool(canonical)
        self._radius_guess, self._radius_tol = radius_guess, float(radius_tol)
        self._trials = []
        self._search_note = ""          # why a radius search stopped early (set by _search)
        try:
            res = self._deform(lam, radius, absolute, offsets, rotations, mode)
            res.radius_trials = self._trials
            return res
        finally:
            self._canonical = False
            self._radius_guess, self._radius_tol = None, RADIUS_TOL

    def _deform(self, lam, radius, absolute, offsets, rotations, mode):
        t0 = time.perf_counter()
        mode = self.mode if mode is None else check_choice("mode", mode, MODES)
        if not self.groups:
            raise InputError("no handles: call set_handles first")
        if offsets is not None:
            offs = np.asarray(offsets, dtype=np.float64)
            if offs.ndim == 1:
                offs = offs[None]
            if len(offs) != len(self.groups):
                raise InputError(f"{len(offs)} offsets for {len(self.groups)} handle groups")
            for k, o in enumerate(offs):
                self.offsets[k] = self._offset(o, k)
        if rotations is not None:
            if len(rotations) != len(self.groups):
                raise InputError(f"{len(rotations)} rotations for {len(self.groups)} handle groups")
            self.rotations = [None if R is None else self._rotation(R, k) for k, R in enumerate(rotations)]
        if lam is not None and radius is not None:
            raise InputError("give lam or radius, not both")
        if mode == "global":                           # no l1 term: lam and radius do not apply
            return self._finish(t0, mode, None, *self._solve_global())
        if radius is None and lam is None:
            raise InputError("give lam or radius")
        target = None
        if radius is not None:
            target = self._radius_length(radius, absolute)
            lam, U, parts, solves = self._fit_radius(mode, target)
        else:
            lam = check_lam(lam)
            U, parts, solves = self._solve(mode, lam)
        res = self._finish(t0, mode, lam, U, parts, solves)
        if target is not None:
            res.target_radius = target / self.diagonal if self.diagonal else None
            if abs(res.extent - target) > 0.05 * target:
                why = self._search_note or f"the closest this mesh allows to {res.target_radius:.4g}"
                res.message = (res.message + "; " if res.message else "") + f"radius {res.radius:.4g}: {why}"
        return res

    def _radius_length(self, radius, absolute):
        r = check_positive("radius", radius)
        return r if absolute else r * self.diagonal

    def _constraint_key(self):
        H = self.handle_vertices()
        C, _ = constraints(len(self.V), self.E.referenced, H, np.zeros(len(H)), self.fixed, None)
        return C, tuple(C.tolist())

    def _field(self, name):
        if name not in self._fields:
            self._fields[name] = LocalizedField(self.V if self._in_cols == 3 else
                                                np.column_stack([self.V, np.zeros(len(self.V))]),
                                                self.F, self.energy, self.discretization, self.solver, E=self.E,
                                                settings=self.settings)
        return self._fields[name]

    def _scalar(self, name, values, lam):
        """A scalar localized field with ``values`` on the handles and 0 on the fixed vertices."""
        field = self._field(name)
        field.should_stop = self.should_stop
        fixed = self.fixed if len(self.fixed) else None
        res = field.solve(self.handle_vertices(), values, lam, fixed, tol=self.tol)
        u, kkt, status, by_floor = res.u, res.kkt_residual, res.status, res.certified_by_floor
        if self._canonical and res.ok:
            u, cert = self._exact_on_support(field.problem(self.handle_vertices(), values, lam, fixed, tol=self.tol), u)
            kkt, by_floor = cert.residual, cert.by_floor(self.tol)
            if not cert.certifies(self.tol):
                status = "inaccurate"
        rows = np.asarray(res.support, dtype=np.int64)
        return u, _Part(status, kkt, res.iterations, res.solver, res.message, rows, by_floor)

    @staticmethod
    def _exact_on_support(prob, u):
        """Re-solve the stationarity system of ``u``'s support with a fresh factorisation.

        The optimum is determined by its support and signs; solving that
        system afresh (:func:`lqh.solvers.base.polish_support`: sorted
        indices, one SuperLU) gives the same bits whatever path the solver
        took to find the support. Returns ``(u, its whole-mesh
        lqh.core.energy.Certificate)``.
        """
        from lqh.core.energy import floor_operators, kkt_certificate
        from lqh.solvers.base import polish_support
        out = polish_support(prob, u, u[prob.free] == 0)
        if np.any(np.sign(out[prob.free]) != np.sign(u[prob.free])):
            out = u                                  # not this support's optimum after all: keep u
        return out, kkt_certificate(prob.Q, prob.w, prob.lam, out, prob.free, *floor_operators(prob.Q, prob.E))

    def _reduction(self, mode):
        """For modes that reduce to one scalar field: (direction or per-vertex vectors, values, size)."""
        Dh = self.handle_displacements()
        if mode == "field":
            moving = [k for k in range(len(self.groups)) if np.any(self.offsets[k]) or self.rotations[k] is not None]
            if len(self.groups) > 1 or any(R is not None and not np.allclose(R, np.eye(self.dim))
                                           for R in self.rotations):
                raise InputError("field mode moves one translated handle group; use grouped for rotations "
                                 f"or several groups ({len(self.groups)} groups, {len(moving)} moving)")
            return self.offsets[0], np.ones(len(Dh)), 1.0
        # grouped: all handle displacements parallel?
        size = float(row_norms(Dh).max()) if len(Dh) else 0.0
        if size == 0.0:
            return None, None, 0.0
        _, sv, Vt = np.linalg.svd(Dh, full_matrices=False)
        if len(sv) > 1 and sv[1] > 1e-12 * sv[0]:
            return None, None, size                  # not collinear: the group solver
        d = Vt[0]
        p = Dh @ d
        if p[np.argmax(np.abs(p))] < 0:              # one sign convention, so equal drags give equal fields
            d, p = -d, -p
        pmax = np.abs(p).max()
        return d * pmax, p / pmax, pmax

    def _solve(self, mode, lam, lam_scalar=None):
        """(U, parts, solves) for one lam.

        ``lam_scalar`` gives the scalar field's lam directly when the mode
        reduces to one field (radius control searches it), so that a cached
        field is found again without a round-off difference.
        """
        n, dim = len(self.V), self.dim
        U = np.zeros((n, dim))
        if mode == "paper":
            Dh = self.handle_displacements() / self.scale
            parts, solves = [], 0
            for k in range(dim):
                if not np.any(Dh[:, k]):                # zero boundary values: zero is optimal
                    parts.append(_Part("solved", 0.0, 0, "", rows=np.zeros(0, dtype=np.int64)))
                    continue
                u, part = self._scalar(f"coord{k}", Dh[:, k], lam)
                U[part.rows, k] = u[part.rows] * self.scale
                parts.append(part)
                solves += 1
            return U, parts, solves
        vec, q, size = self._reduction(mode)
        if mode == "grouped" and size == 0.0:
            return U, [_Part("solved", 0.0, 0, "", rows=np.zeros(0, dtype=np.int64))], 0
        if vec is None:
            return self._solve_group(lam)
        # one scalar field phi with values q; U = phi * vec
        lam_s = lam_scalar if lam_scalar is not None else (lam if mode == "field" else lam * self.scale / size)
        if not np.isfinite(lam_s):
            raise InputError(f"lam {lam:g} is too large for this drag: in the field's units (lam * "
                             f"{self.scale / size:.3g}) it exceeds float64; use lam below {1e308 * size / self.scale:.3g}")
        phi, part, solved = self._phi(mode, q, lam_s)
        if not np.any(vec):                              # field mode, not dragged yet: nothing moves
            part = _Part(part.status, part.kkt, part.iterations, part.solver, part.message,
                         np.zeros(0, dtype=np.int64), part.by_floor)
        return _spread(n, part.rows, phi, vec), [part], int(solved)

    def _phi(self, mode, q, lam_s):
        C, key = self._constraint_key()
        ck = (key, mode, q.tobytes(), lam_s)
        if self._phi_cache is not None and self._phi_cache[0] == ck and not self._canonical:
            return self._phi_cache[1], self._phi_cache[2], False
        phi, part = self._scalar("scalar", q, lam_s)
        self._phi_cache = (ck, phi, part)
        return phi, part, True

    def _free_mask(self):
        C, key = self._constraint_key()
        if self._free_key != key:
            mask = np.zeros(len(self.V), dtype=bool)
            mask[free_vertices(self.E, C)] = True
            self._is_free, self._free_key = mask, key
        return C, key, self._is_free

    def _solve_group(self, lam):
        C, key, is_free = self._free_mask()
        Dh = self.handle_displacements() / self.scale
        P = np.zeros((len(C), self.dim))
        P[:len(Dh)] = Dh
        if self._group is None:
            self._group = GroupSolver(self.E.Q, self.E.w)
        guess = None
        if self._group._warm is None or self._group._warm[0] != key:
            # the support of the scalar field of the displacement lengths, in the group problem's
            # units (lengths / scale at this lam): the radius search's proxy field, so that its
            # last step is found in the cache
            norms = row_norms(self.handle_displacements())
            pmax = float(norms.max())
            lam_s = (self._proxy_lam[1] if self._proxy_lam is not None and self._proxy_lam[0] == lam
                     else lam * self.scale / pmax)
            phi, _, _ = self._phi("proxy", norms / pmax, lam_s)
            guess = np.flatnonzero(phi)
        self._group.should_stop = self.should_stop
        out = self._group.solve(C, P, lam, is_free, tol=self.tol, guess=guess, key=key, canonical=self._canonical)
        part = _Part(out.status, out.kkt, out.iterations, "group", out.message, by_floor=out.by_floor)
        return out.U * self.scale, [part], 1

    def _solve_global(self):
        if self._global is None:
            self._global = GlobalField(None, None, E=self.E)
        H = self.handle_vertices()
        Dh = self.handle_displacements()
        fixed = self.fixed if len(self.fixed) else None
        fv = np.zeros((len(self.fixed), self.dim)) if fixed is not None else None
        U = self._global.solve(H, Dh, fixed, fv)
        return U, [_Part("solved", 0.0, 1, "direct")], 1

    # -- radius control -------------------------------------------------
    def _centroids(self):
        return np.array([self.X[g].mean(axis=0) for g in self.groups])

    def extent(self, U, moved=None):
        """Largest distance from a moved vertex to the centroid of its nearest handle group.

        With one group this is the distance from the handle centroid; with
        several, each moved vertex is measured from the group it is closest to.
        ``moved`` (indices of the rows of ``U`` that are non-zero) saves a pass over ``U``.
        """
        if moved is None:
            moved = np.flatnonzero(np.any(U != 0, axis=1))
        if moved.size == 0:
            return 0.0
        cs = self._centroids()
        dist = np.full(moved.size, np.inf)
        for c in cs:
            dist = np.minimum(dist, np.sqrt(((self.X[moved] - c) ** 2).sum(axis=1)))
        return float(dist.max())

    def _fit_radius(self, mode, R):
        """Find lam so that the extent is R (within ``radius_tol``): power-law steps inside a bracket.

        The search variable ``s`` is the lam of the scalar field when the mode
        reduces to one (``field``, and ``grouped`` with parallel handle
        displacements), where the field depends on ``lam / |d|`` only: the
        same radius then gives the same field for any drag length, and a drag
        at fixed radius costs no solve. Otherwise ``s`` is lam itself.
        """
        k = 4.0 if self.energy == "biharmonic" else 2.0
        H = self.handle_vertices()
        r_h = max(float(np.sqrt(((self.X[g] - self.X[g].mean(axis=0)) ** 2).sum(axis=1)).max())
                  for g in self.groups)
        vec, q, size = (None, None, None) if mode == "paper" else self._reduction(mode)
        if mode == "grouped" and size == 0.0:
            U, parts, solves = self._solve(mode, 1.0)          # nothing moves: any lam
            if len(self.groups) == 1:
                solves += self._prepare_radius(R, r_h, k)
            return None, U, parts, solves
        scalar = vec is not None
        factor = size / self.scale if (scalar and mode == "grouped") else 1.0     # lam = s * factor
        p_law = 1.0 if scalar else np.abs(self.handle_displacements()).max() / self.scale
        ck = self._radius_key(mode, q, R)
        if self._canonical and scalar and self._canonical_radius is not None and self._canonical_radius[0] == ck:
            # the search would find the same lam again (the app's solve after every drag at a fixed radius)
            s = self._canonical_radius[1]
            U, parts, solves = self._solve(mode, s * factor, lam_scalar=s)
            return s * factor, U, parts, solves
        cached = self._radius_cache
        if cached is not None and cached[0] == ck and not self._canonical:
            if scalar:                                      # the same scalar field: no search
                U, parts, solves = self._solve(mode, cached[1] * factor, lam_scalar=cached[1])
                return cached[1] * factor, U, parts, solves
            s = guessed = cached[1] * p_law / cached[2]     # lam ~ |p| at a fixed radius
        else:
            s = guessed = self._guessed([], p_law)
            if s is None:
                s = lam_for_radius(self.E, H[0], p_law, max(R - r_h, 0.25 * R))
        proxy = mode == "grouped" and not scalar and guessed is None
        if proxy:
            # rotations or groups moving apart: locate lam on the scalar field of the handle displacement
            # lengths first (one cheap scalar solve per step), then correct it with the exact group solver
            Dh = self.handle_displacements()
            norms = row_norms(Dh)
            pmax = float(norms.max())
            qn = norms / pmax

            def proxy_solve(sv):
                phi, part, solved = self._phi("proxy", qn, sv)
                return _spread(len(self.V), part.rows, phi, np.ones(self.dim)), [part], int(solved)

            s0 = lam_for_radius(self.E, H[0], 1.0, max(R - r_h, 0.25 * R))
            (_, sp_, _, _), n_proxy = self._search(proxy_solve, s0, R, r_h, k)
            s = sp_ * pmax / self.scale
            self._proxy_lam = (s, sp_)
        (err, s, U, parts), total = self._search(
            lambda sv: self._solve(mode, sv * factor, lam_scalar=sv if scalar else None), s, R, r_h, k,
            trials=self._trials, per=p_law)
        if scalar and not np.any(vec):
            # field mode before a drag: nothing moves, so the search measured no extent and its
            # answer is only its first guess; the first drag searches for real
            return s * factor, U, parts, total
        self._radius_cache = (ck, s, p_law)
        if self._canonical and scalar and all(_ok(p.status) for p in parts):
            self._canonical_radius = (ck, s)
        return s * factor, U, parts, total + (n_proxy if proxy else 0)

    def _radius_key(self, mode, q, R):
        """What a radius search's answer depends on: the constraints, the groups (their centroids
        measure the extent), the tolerance, the mode, the handle values and the radius."""
        _, key = self._constraint_key()
        return (key, tuple(len(g) for g in self.groups), self.tol, self._radius_tol, mode,
                None if q is None else q.tobytes(), R)

    def _prepare_radius(self, R, r_h, k):
        """Before the first drag of one group: find the scalar lam for radius R now.

        A translated group's field depends on lam / |d| only, so the search
        needs no drag yet; done while the user is still selecting handles, it
        makes the first drag step as cheap as the others. Returns the solves made.
        """
        q = np.ones(len(self.handle_vertices()))
        ck = self._radius_key("grouped", q, R)
        if self._radius_cache is not None and self._radius_cache[0] == ck and (
                not self._canonical or (self._canonical_radius is not None and self._canonical_radius[0] == ck)):
            return 0

        def solve(sv):
            phi, part, solved = self._phi("grouped", q, sv)
            return _spread(len(self.V), part.rows, phi, np.ones(self.dim)), [part], int(solved)

        s0 = self._guessed([], 1.0)
        if s0 is None:
            s0 = lam_for_radius(self.E, self.handle_vertices()[0], 1.0, max(R - r_h, 0.25 * R))
        (err, s, _, parts), total = self._search(solve, s0, R, r_h, k, trials=self._trials)
        if all(_ok(p.status) for p in parts):
            self._radius_cache = (ck, s, 1.0)
            if self._canonical:
                self._canonical_radius = (ck, s)
        return total

    def _guessed(self, trials, per):
        """``radius_guess``'s next ``s`` (its ``t`` times ``per``) after ``trials``, or None."""
        if self._radius_guess is None:
            return None
        t = self._radius_guess(list(trials))
        return None if t is None else check_positive("radius_guess's lam", t) * per

    def _search(self, solve, s, R, r_h, k, trials=None, per=1.0):
        """Power-law steps on ``s`` inside a bracket until the extent is within ``radius_tol`` of R.

        Returns ``((error, s, U, parts), solves)`` for the closest certified step (or the
        first step, when none is). A step whose solve is not certified ends the search once a
        certified step exists; before that, the search steps back to larger ``s`` (a smaller
        region, ``STEP_BACK``) up to ``STEP_BACKS`` times and ends at the first certified step.
        ``self._search_note`` says why it stopped so (empty otherwise). ``trials`` (a list) gets
        ``(s / per, extent)`` of every step, and ``radius_guess`` sees them.
        """
        self._search_note = ""
        lo = hi = None                 # lo: extent too big (lam too small); hi: extent too small
        best, best_ok, total = None, False, 0
        reach = None                   # the extent of every vertex that can move
        backs, first_failure = 0, None
        for _ in range(40):
            U, parts, solves = solve(s)
            total += solves
            e = self.extent(U, _rows(parts))
            if trials is not None:
                trials.append((s / per, e))
            err = abs(e - R) / R
            ok = all(_ok(p.status) for p in parts)
            if best is None or (ok and (not best_ok or err < best[0])):
                best, best_ok = (err, s, U, parts), ok
            if not ok:
                why = "; ".join(p.message for p in parts if p.message)
                status = max((p.status for p in parts), key=_STATUS_ORDER.index)
                failure = f"{status}" + (f" ({why})" if why else "")
                if best_ok:
                    self._search_note = f"radius control stopped where the next step's solve was {failure}"
                    break
                first_failure = first_failure or failure
                if backs < STEP_BACKS:
                    backs += 1
                    s *= STEP_BACK
                    continue
                self._search_note = "radius control stopped at its first step, whose solve was not certified" + (
                    f", nor were {backs} steps back to smaller regions" if backs else "")
                break
            if backs:
                self._search_note = (f"radius control stepped back to a smaller region, the first it could "
                                     f"certify: the solve at the radius asked for was {first_failure}")
                break
            if err <= self._radius_tol:
                break
            if e > R:
                lo = s if lo is None else max(lo, s)
            else:
                hi = s if hi is None else min(hi, s)
                if reach is None:
                    _, _, is_free = self._free_mask()
                    reach = self.extent(None, np.union1d(np.flatnonzero(is_free), self.handle_vertices()))
                if e >= reach:
                    # the region already reaches the farthest vertex that can move: no smaller lam
                    # gets nearer to R (the field's best answer is this one)
                    break
            if lo is not None and hi is not None and hi / lo < 1 + 1e-2:
                # the extent jumps over R between two lams (the region reaches a new part of the
                # mesh): within 1% of lam the extent moves by ~0.25% (r ~ lam^(-1/4)) on either side
                # of the jump, so a narrower bracket finds nothing better
                break
            if e > 0:
                ratio = (max(e - r_h, 1e-3 * R) / max(R - r_h, 1e-3 * R)) ** k
                s_new = s * min(max(ratio, 1e-3), 1e3)
            else:
                s_new = s / 16.0
            g = None if trials is None else self._guessed(trials, per)
            if g is not None:
                s_new = g
            if lo is not None and hi is not None and not (lo < s_new < hi):
                s_new = np.sqrt(lo * hi)
            s = s_new
        return best, total

    # -- the result -----------------------------------------------------
    def _finish(self, t0, mode, lam, U, parts, solves):
        status = max((p.status for p in parts), key=_STATUS_ORDER.index)
        support = _rows(parts)
        if support is None:
            support = np.flatnonzero(np.any(U != 0, axis=1))
        Vd = self.X.copy()                     # the work follows the support: rows outside it are X's own
        Vd[support] += U[support]
        if self._in_cols == 3 and self.dim == 2:
            Vd = np.column_stack([Vd, self.V[:, 2]])
            U = np.column_stack([U, np.zeros(len(U))])
        ext = self.extent(U, support)
        seconds = time.perf_counter() - t0
        msg = "; ".join(p.message for p in parts if p.message)
        solvers = sorted({p.solver for p in parts if p.solver}) or ["none (nothing to solve)"]
        return DeformResult(V=Vd, U=U, support=support, mode=mode, lam=lam, status=status,
                            kkt_residual=float(max(p.kkt for p in parts)), kkt_residuals=[p.kkt for p in parts],
                            extent=ext, radius=ext / self.diagonal if self.diagonal else 0.0, seconds=seconds,
                            solve_seconds=seconds, iterations=int(sum(p.iterations for p in parts)),
                            solves=solves, solver=", ".join(solvers), message=msg,
                            certified_by_floor=status in ("solved", "solved_fallback") and any(p.by_floor for p in parts))
