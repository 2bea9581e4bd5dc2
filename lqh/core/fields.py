"""Harmonic, biharmonic and localized quasi-(bi)harmonic scalar fields.

Two kinds of object, both "set up once, solve many times":

* :class:`GlobalField` – the classic harmonic (``L u = 0``) or biharmonic
  (``L M^-1 L u = 0``, or ``L^T L u = 0`` in the ``paper`` discretization)
  field with Dirichlet constraints. The free block is factored once per
  constraint set; any number of right-hand sides then costs a solve each.
* :class:`LocalizedField` – the l1-regularised QP of docs/method.md §2,
  ``min u^T Q u + lam sum w_i |u_i|  s.t.  u_C = p``, warm-started across
  consecutive solves.

Vertices that no face references, and vertices in a connected component that
holds no constraint, are not unknowns: their value is exactly 0.

Examples
--------
>>> import numpy as np, lqh
>>> V, F = lqh.icosphere(2)
>>> field = lqh.LocalizedField(V, F, energy="biharmonic")
>>> res = field.solve([0], [1.0], lam=1e4)
>>> res.status, bool(res.u[0] == 1.0), res.kkt_residual < 1e-6
('solved', True, True)
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from lqh.core.energy import (DISCRETIZATIONS, ENERGIES, build_energy, check_choice, floor_operators, kkt_certificate,
                             objective)
from lqh.errors import InputError, LqhError, SolverError
from lqh.core.mesh import validate_mesh
from lqh.solvers import BACKENDS, make_backend
from lqh.solvers.base import Problem, splu_spd

#: OSQP iterations the whole-mesh fallback may take, its tightened-tolerance retries included,
#: before it reports what it has. An iteration budget, not a time limit: the same problem gets the
#: same answer on an idle and on a loaded machine.
FALLBACK_MAX_ITER = 20_000

#: The fallback runs on meshes of at most this many free vertices. OSQP works on the whole mesh,
#: an iteration costs time in proportion to it, and on larger meshes its budget ran out far from
#: the optimum in every case tried: above this size an uncertified local field is reported as it
#: is rather than after the fallback's whole budget.
FALLBACK_MAX_FREE = 20_000

#: A backend's own KKT residual above ``CONFIRM_BELOW * tol`` is re-measured on the whole mesh.
#: The largest disagreement seen between a backend's measure and the whole mesh's is a third
#: (9.1e-10 against 1.21e-9, summed in another order): a margin of 4. A much smaller threshold
#: would re-measure most exact-path drag steps, whose ends certify at 5e-9 to 5e-8.
CONFIRM_BELOW = 0.25

def _above_tol(out, tol):
    """The message of a field its certificate does not pass."""
    floor = "" if out.floor is None else f", {out.beyond_floor:.1e} beyond its rounding floor {out.floor:.1e}"
    return f"KKT residual {out.kkt:.1e} above tol {tol:.0e}{floor}"


__all__ = ["FieldResult", "LocalizedField", "GlobalField", "harmonic_field", "biharmonic_field"]


@dataclass
class FieldResult:
    """The outcome of one localized solve.

    Attributes
    ----------
    u : (n,) float64 field; exactly zero outside the support.
    support : (s,) int64 indices with ``u != 0`` (handles included when their value is non-zero).
    objective : float, the docs/method.md §2 energy ``u^T Q u + lam sum w |u|``.
    kkt_residual : float, relative KKT residual of the whole-mesh problem (the classic one:
        the largest violation over free vertices, divided by ``lam w_i``).
    kkt_floor : float or None, the rounding floor of that residual at this field: the most that
        double precision's rounding alone may leave of it (``max_i c_i eps (|2Q| |u|)_i / (lam w_i)``,
        docs/method.md §3). None when not measured (the classic residual was well below ``tol``).
    certified_by_floor : bool, the field is certified although ``kkt_residual > tol``: at every
        vertex the violation is within ``tol lam w_i`` plus its rounding floor.
    iterations, factorizations : solver work.
    seconds : wall time of the solve.
    solver : backend that produced ``u`` (e.g. ``"local"``, ``"osqp"``).
    status : ``"solved"`` (certified to ``tol``, or to ``tol`` plus the rounding floor:
        ``certified_by_floor``), ``"solved_fallback"`` (the
        fast solver gave up, whole-mesh OSQP certified), ``"inaccurate"``
        (residual above ``tol``: not to be trusted) or ``"failed"``.
    """

    u: np.ndarray
    support: np.ndarray
    objective: float
    kkt_residual: float
    iterations: int
    seconds: float
    solver: str
    status: str
    lam: float
    tol: float
    message: str = ""
    factorizations: int = 0
    kkt_floor: float = None
    certified_by_floor: bool = False

    @property
    def ok(self):
        return self.status in ("solved", "solved_fallback")


def as_index_array(name, idx, n):
    """``idx`` as a 1-D int64 array of distinct vertex indices in ``[0, n)``, or an InputError naming ``name``."""
    a = np.atleast_1d(np.asarray(idx))
    if a.ndim != 1:
        raise InputError(f"{name} must be a flat list of vertex indices, got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        if not np.issubdtype(a.dtype, np.floating) or not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            raise InputError(f"{name} must be integer vertex indices, got {a[:5].tolist()}")
    a = a.astype(np.int64)
    bad = a[(a < 0) | (a >= n)]
    if bad.size:
        raise InputError(f"{name}: vertex index {int(bad[0])} is out of range (the mesh has {n} vertices, 0..{n - 1})")
    u, counts = np.unique(a, return_counts=True)
    if np.any(counts > 1):
        raise InputError(f"{name}: vertex {int(u[counts > 1][0])} is listed twice")
    return a


def _as_values(name, vals, count, default):
    if vals is None:
        return np.full(count, float(default))
    v = np.atleast_1d(np.asarray(vals, dtype=np.float64)).ravel()
    if v.size == 1 and count != 1:
        v = np.full(count, v[0])
    if v.size != count:
        raise InputError(f"{name} has {v.size} entries but there are {count} vertices to constrain")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be finite, got {v[~np.isfinite(v)][0]}")
    return v


def constraints(n, referenced, handles, values, fixed=None, fixed_values=None):
    """Validate and merge handles and fixed vertices into ``(C, p)``."""
    H = as_index_array("handles", handles, n)
    if H.size == 0:
        raise InputError("at least one handle vertex is needed")
    P = _as_values("values", values, H.size, 1.0)
    if fixed is None or len(np.atleast_1d(fixed)) == 0:
        Fx = np.zeros(0, dtype=np.int64)
        if fixed_values is not None and len(np.atleast_1d(fixed_values)):
            raise InputError("fixed_values given without fixed vertices")
    else:
        Fx = as_index_array("fixed", fixed, n)
    Pf = _as_values("fixed_values", fixed_values, Fx.size, 0.0)
    both = np.intersect1d(H, Fx)
    if both.size:
        raise InputError(f"vertex {int(both[0])} is both a handle and a fixed vertex")
    C = np.concatenate([H, Fx])
    p = np.concatenate([P, Pf])
    unref = C[~referenced[C]]
    if unref.size:
        raise InputError(f"vertex {int(unref[0])} belongs to no face and cannot be constrained")
    return C, p


def check_positive(name, value):
    """``float(value)``, or an InputError naming ``name`` unless it is a positive finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a positive number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"{name} must be positive and finite, got {v}")
    return v


def check_lam(lam):
    return check_positive("lam", lam)


def free_vertices(E, C):
    """Referenced, unconstrained vertices in components that hold a constraint."""
    mask = E.referenced.copy()
    if E.n_components > 1:
        mask &= np.isin(E.component, np.unique(E.component[C]))
    mask[C] = False
    return np.flatnonzero(mask)


class LocalizedField:
    """Localized quasi-harmonic or quasi-biharmonic field on one mesh.

    Parameters
    ----------
    V : (n,3) or (n,2) float array
    F : (m,3) int array
    energy : {"biharmonic", "harmonic"}
    discretization : {"consistent", "paper"}; see :mod:`lqh.core.energy`.
    solver : {"auto", "local", "osqp", "clarabel"}
    settings : optional :class:`~lqh.solvers.settings.LocalSettings` of the local solver (its defaults when None).
    """

    def __init__(self, V, F, energy="biharmonic", discretization="consistent", solver="auto", E=None,
                 settings=None):
        check_choice("energy", energy, ENERGIES)
        check_choice("discretization", discretization, DISCRETIZATIONS)
        check_choice("solver", solver, BACKENDS)
        if E is None:
            V, F = validate_mesh(V, F)        # before any dtype conversion: 0.5 must not become 0
        self.V = np.asarray(V, dtype=np.float64)
        self.F = np.asarray(F, dtype=np.int64)
        self.energy, self.discretization, self.solver = energy, discretization, solver
        self.E = E if E is not None else build_energy(self.V, self.F, energy, discretization)
        self.settings = settings
        self._backends = {}
        self.should_stop = None         # optional callable; True stops a solve with lqh.errors.Cancelled

    @property
    def n(self):
        return self.E.n

    def backend(self, name):
        if name == "auto":
            name = "local"
        if name not in self._backends:
            self._backends[name] = make_backend(name, self.settings)
        return self._backends[name]

    def problem(self, handles, values, lam, fixed=None, fixed_values=None, tol=1e-6):
        C, p = constraints(self.n, self.E.referenced, handles, values, fixed, fixed_values)
        lam = check_lam(lam)
        if not (np.isfinite(tol) and tol > 0):
            raise InputError(f"tol must be positive, got {tol}")
        key = tuple(C.tolist())
        # shared by every field on this Energy (one per coordinate, say): O(n) once per constraint set
        cache = self.E._cache.setdefault("free", {})
        free = cache.get(key)
        if free is None:
            free = free_vertices(self.E, C)
            if len(cache) >= 8:
                cache.pop(next(iter(cache)))
            cache[key] = free
        return Problem(Q=self.E.Q, w=self.E.w, lam=lam, C=C, p=p, free=free, tol=float(tol), key=key,
                       E=self.E, V=self.V)

    def solve(self, handles, values=None, lam=1.0, fixed=None, fixed_values=None, tol=1e-6, solver=None):
        """Solve ``min u^T Q u + lam sum w |u|`` with ``u[handles] = values``.

        Parameters
        ----------
        handles : (h,) int vertex indices.
        values : (h,) float, or one float for all handles; default 1.
        lam : float > 0; larger gives a smaller region.
        fixed : optional (f,) int extra constrained vertices, value 0 unless
            ``fixed_values`` says otherwise.
        tol : relative KKT tolerance a result must meet to be "solved".
        solver : override the backend chosen at construction.

        Returns
        -------
        FieldResult
        """
        prob = self.problem(handles, values, lam, fixed, fixed_values, tol)
        name = solver or self.solver
        check_choice("solver", name, BACKENDS)
        t0 = time.perf_counter()
        backend = self.backend(name)
        backend.should_stop = self.should_stop
        used = backend.name
        out = self._guarded(backend, prob)
        status = out.status
        if status == "solved" and not self._measure(prob, out) <= prob.tol:   # NaN is not <= tol
            status = out.status = "inaccurate"      # never report an uncertified field as solved
            out.message = _above_tol(out, prob.tol)

        if status != "solved" and name in ("auto", "local") and len(prob.free) > FALLBACK_MAX_FREE:
            out.message = (f"{out.message}; " if out.message else "") + (
                f"no OSQP fallback on {len(prob.free):,} free vertices (above {FALLBACK_MAX_FREE:,})")
        elif status != "solved" and name in ("auto", "local"):
            if "osqp_fallback" not in self._backends:
                from lqh.solvers.osqp_backend import OSQPBackend
                self._backends["osqp_fallback"] = OSQPBackend(max_iter=FALLBACK_MAX_ITER)   # never hang
            fb = self._guarded(self._backends["osqp_fallback"], prob)
            if fb.status == "solved" and not self._measure(prob, fb) <= prob.tol:
                fb.status = "inaccurate"
                fb.message = _above_tol(fb, prob.tol)
            if fb.status != "solved" and self._worse(prob, fb, out):
                # neither is certified, and the fallback is no nearer the optimum: keep the local
                # field (armadillo: local 1.5e-5 against OSQP's 1.1e+6 at the end of its budget)
                used = (f"{used} (uncertified: {out.message}; the osqp fallback did worse, "
                        f"KKT residual {fb.kkt:.1e})")
                status = out.status
            else:
                used = f"osqp (fallback from {used}: {out.message})"
                if fb.status != "solved" and fb.message:
                    used += f"; osqp: {fb.message}"
                out = fb
                status = "solved_fallback" if fb.status == "solved" else fb.status
        seconds = time.perf_counter() - t0
        return self._result(prob, out, status, used, seconds)

    @staticmethod
    def _guarded(backend, prob):
        """``backend.solve(prob)``, with a numerical failure turned into a "failed" Outcome.

        A singular or non-finite system (SuperLU's "Factor is exactly
        singular", a LinAlgError, a MemoryError, OSQP raising) must become a
        status, not a traceback: the caller falls back or reports it. A
        "failed" field holds the constraint values and zeros elsewhere.
        """
        from lqh.solvers.base import Outcome
        try:
            out = backend.solve(prob)
        except LqhError:
            raise
        except (ArithmeticError, RuntimeError, ValueError, MemoryError, np.linalg.LinAlgError) as exc:
            u = np.zeros(prob.n)
            u[prob.C] = prob.p
            msg = str(exc).splitlines()[0][:200] if str(exc) else ""
            return Outcome(u, 0, "failed", f"{getattr(backend, 'name', 'solver')} raised "
                                           f"{type(exc).__name__}: {msg}")
        # a backend that knows its support wrote zeros everywhere else: check only there
        # (a pass over the whole field is O(n), and a warm solve's cost follows the support)
        sup = getattr(out, "support", None)
        if out.u is None or not np.all(np.isfinite(out.u if sup is None else out.u[sup])):
            u = np.zeros(prob.n)
            u[prob.C] = prob.p
            return Outcome(u, out.iterations, "failed",
                           f"{getattr(backend, 'name', 'solver')} returned a non-finite field")
        return out

    @classmethod
    def _worse(cls, prob, fb, out):
        """True unless the fallback's field ``fb`` has a lower whole-mesh KKT residual than the
        local field ``out`` (a "failed" outcome holds no field: its residual counts as infinite)."""
        if fb.status == "failed":
            return out.status != "failed"
        if out.status == "failed":
            return False
        return not cls._measure(prob, fb) < cls._measure(prob, out)

    @staticmethod
    def _measure(prob, out):
        """The certificate's measure of ``out`` (:class:`lqh.core.energy.Certificate`): its whole-mesh
        KKT residual beyond the rounding floor, or the backend's own residual when it measured that
        and it is far below tol. Sets ``out.kkt`` (the classic residual), ``out.floor`` and
        ``out.beyond_floor``.

        A backend that measures the certificate on the support's neighbourhood
        (the local solver) sums the gradient in another order than ``Q @ u``;
        near the floating-point floor the two differ by tens of percent (the
        fuzzer found 9.1e-10 against 1.21e-9 at tol 1e-9). A certificate within
        a factor :data:`CONFIRM_BELOW` of ``tol`` is therefore re-measured on
        the whole mesh, which then decides; that costs one product with ``Q``,
        and only for such borderline solves.
        """
        kkt = getattr(out, "kkt", None)
        if out.kkt_whole_mesh:
            return out.beyond_floor                 # measured here already (solve, then _result)
        if kkt is None or not kkt <= CONFIRM_BELOW * prob.tol:
            cert = kkt_certificate(prob.Q, prob.w, prob.lam, out.u, prob.free, *floor_operators(prob.Q, prob.E))
            out.kkt, out.floor, out.beyond_floor = cert.residual, cert.floor, cert.beyond_floor
            out.kkt_whole_mesh = True
        elif out.beyond_floor is None:
            out.beyond_floor = kkt                  # at most the classic residual
        return out.beyond_floor

    def _result(self, prob, out, status, used, seconds):
        u = out.u
        self._measure(prob, out)
        res = out.kkt
        obj = getattr(out, "objective", None)
        if obj is None:
            obj = objective(prob.Q, prob.w, prob.lam, u)
        support = getattr(out, "support", None)
        if support is None:
            support = np.flatnonzero(u)
        by_floor = status in ("solved", "solved_fallback") and not res <= prob.tol
        return FieldResult(u=u, support=support, objective=obj, kkt_residual=float(res),
                           iterations=out.iterations, seconds=seconds, solver=used, status=status,
                           lam=prob.lam, tol=prob.tol, message=out.message, factorizations=out.factorizations,
                           kkt_floor=None if out.floor is None else float(out.floor), certified_by_floor=by_floor)


class GlobalField:
    """Harmonic or biharmonic field with Dirichlet constraints; factor once, solve many.

    Parameters
    ----------
    V, F : mesh arrays.
    energy : {"harmonic", "biharmonic"}
    discretization : {"consistent", "paper"}: biharmonic uses ``L M^-1 L`` or ``L^T L``.
    """

    def __init__(self, V, F, energy="biharmonic", discretization="consistent", E=None):
        self.E = E if E is not None else build_energy(V, F, energy, discretization)
        self._key = None
        self._lu = None

    def solve(self, handles, values, fixed=None, fixed_values=None):
        """Field with ``u[C] = p``; ``values`` may be (h,) or (h,d) for d right-hand sides.

        Free vertices in a component with no constraint stay at 0.
        """
        E = self.E
        vals = np.asarray(values, dtype=np.float64)
        multi = vals.ndim == 2
        cols = vals.reshape(len(vals), -1) if multi else vals.reshape(-1, 1)
        outs = []
        for j in range(cols.shape[1]):
            fv = None
            if fixed_values is not None:
                fvv = np.asarray(fixed_values, dtype=np.float64)
                fv = fvv[:, j] if fvv.ndim == 2 else fvv
            C, p = constraints(E.n, E.referenced, handles, cols[:, j], fixed, fv)
            outs.append(p)
        P = np.stack(outs, axis=1)
        key = tuple(C.tolist())
        if key != self._key:
            free = free_vertices(E, C)
            self._free = free
            try:
                self._lu = splu_spd(E.Q[free][:, free]) if len(free) else None
            except RuntimeError as exc:           # SuperLU: "Factor is exactly singular"
                self._key = None
                raise SolverError(f"the {E.energy} system of the free vertices cannot be factored "
                                  f"({exc}); the mesh is degenerate near the constraints") from None
            self._QFC = E.Q[free][:, C]
            self._key = key
        U = np.zeros((E.n, P.shape[1]))
        U[C] = P
        if self._lu is not None:
            U[self._free] = self._lu.solve(-(self._QFC @ P))
        return U if multi else U[:, 0]


def harmonic_field(V, F, handles, values, fixed=None, fixed_values=None):
    """One-off harmonic field ``L u = 0`` with ``u[C] = p``."""
    return GlobalField(V, F, "harmonic").solve(handles, values, fixed, fixed_values)


def biharmonic_field(V, F, handles, values, fixed=None, fixed_values=None, discretization="consistent"):
    """One-off biharmonic field ``L M^-1 L u = 0`` (``L^T L`` for ``paper``) with ``u[C] = p``."""
    return GlobalField(V, F, "biharmonic", discretization).solve(handles, values, fixed, fixed_values)
