"""The exact local solver: an active-set method whose cost follows the support.

Why it can be local (docs/method.md §4): ``(Q u)_i`` vanishes beyond two rings of
the support (one ring for ``L``), so the KKT conditions of the *whole-mesh*
problem need checking only on the support's neighbourhood. Every operation
here works in a *window* ``W``: the support and the non-zero constraints
dilated by a few rings of ``Q``'s pattern, with its own local copy ``Q_WW``
and local numbering. While the support stays inside the window's core (the
vertices whose whole row of ``Q`` lies in ``W``), ``Q_WW u_W`` is exactly
``(Q u)_W`` and ``Q u`` vanishes outside ``W``, so the gradient, the KKT
residual and the objective measured in the window are the whole-mesh ones.
Nothing per solve touches all ``n`` vertices except writing the returned
field.

The method (docs/method.md §5) is a primal-dual active set (PDAS) iteration,
which is the semismooth Newton method for the l1 problem (Griesse and Lorenz
2008):

1. Guess a support ``S`` with signs ``s``: the previous solve's when warm,
   otherwise a geodesic disk around the handles whose radius comes from the
   scaling law of docs/method.md §2 (``r ~ (|p|/lam)^(1/4)`` biharmonic,
   ``(|p|/lam)^(1/2)`` harmonic), shrunk so that the guess under-shoots.
2. Solve the stationarity system on it exactly,
   ``Q_SS u_S = -Q_SC p - lam/2 * w_S * s``.
3. Compute ``g = 2 Q u`` on the window. Off the support, a vertex with
   ``|g_i| > lam w_i`` enters with sign ``-sign(g_i)``. On it, a vertex
   whose sign disagrees with ``s`` flips if ``|u_i| > c lam w_i / Q_ii``
   (the semismooth Newton rule with a Jacobi-scaled step) and leaves
   otherwise.
4. Stop when nothing changes: then ``u`` meets the KKT certificate of the
   whole mesh, and the zeros are exact because they were never computed.
   The stationarity residual is the linear solve's residual, so a step or
   two of iterative refinement against it comes almost for free.

Warm solves (the same constraint set, new values or ``lam``) follow the
straight path from the previous optimum in ``(p, lam)``, where the optimum
is piecewise linear: events (a vertex leaving or entering) are predicted
from one solve and applied in adaptive batches, each corrected by PDAS
(:meth:`LocalBackend._continue`). Where the events are so tightly coupled
that batches settle only a few at a time, the rest of the path is followed
exactly, one event at a time (:mod:`lqh.solvers.homotopy`).
A warm solve never costs more than about a cold one on top: work is
counted in factorisations and iterations (never seconds), and one that has
spent what the last cold solve at its constraint set did restarts cold
(``LocalSettings.iteration_cost``).

PDAS converges fast from a good guess. Far from it, the rim of a biharmonic
support churns: its outer band has the opposite sign and values ~1e-3 of the
core's, and a support one ring short gets most of its signs wrong. After a
few iterations each PDAS step therefore applies only the larger half of its
changes. PDAS can also cycle. A repeated active set,
or an iteration budget spent, switches to feature-sign search (Lee et al.
2007): exact line search from the current sign-consistent point towards the
new solution. It lowers the energy strictly at every step and so
terminates. If that too runs out of budget the backend reports
"inaccurate" and the caller falls back to whole-mesh OSQP.

Factorisations (:class:`_Base`): one sparse LU of ``Q_BB`` for a base set
``B`` serves every support ``S`` that differs from ``B`` by at most a few
hundred vertices, through the bordered system with added set ``A = S - B``
and dropped set ``D = B - S``: each changed vertex costs one triangular
solve, once (its column of the Schur complement is cached with the base
and reused whenever the vertex changes again), and each solve costs two
triangular solves and a small dense LU. The base lives in the backend
across solves, so a warm re-solve after a drag or a ``lam`` nudge, where
only rim vertices move, costs a few triangular solves and no factorisation.
The Schur block's own LU is kept by bordering too (:class:`_SchurLU`), and
within a PDAS run one triangular solve per iteration suffices
(:meth:`_Base._top_from_reference`).

The index-set bookkeeping (set splits, windows, the window product with Q,
violations, event times) runs in compiled kernels, or their numpy versions
in one-shot processes: :mod:`lqh.solvers.kernels`.
"""
from __future__ import annotations

import contextlib
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dgetrf as _dgetrf, dgetrs as _dgetrs

from lqh.solvers._kernels_np import gather, positions   # the index-set helpers both kernel versions share
from lqh.core.energy import rounding_gamma
from lqh.solvers.kernels import K
from lqh.solvers.base import (CholeskyFactor, Outcome, RunResult, certified_status, factor_spd, refine_on_support,
                               support_kkt)
from lqh.solvers.homotopy import ExactPath, PathAborted
from lqh.solvers import interior
from lqh.solvers.settings import LocalSettings

# Scaling-law constants, r = K (|p| / lam)^(1/k) on the unit-area mesh (the law is
# docs/method.md §2, "Scaling law"). Measured on the unit sphere: lam 4.7e4, p 0.3 gives a 0.185
# geodesic radius biharmonic; lam 300 gives 0.038 harmonic.
_RADIUS_LAW = {"biharmonic": (3.7, 4.0), "harmonic": (1.2, 2.0)}


def _consistent_lam_factor(E, handles):
    """Factor turning the problem's lam into consistent (unit-area) units at each handle.

    The paper energy is the consistent one with ``M ~ (m_h / A) I`` near the
    handle: ``lam_consistent = lam * (A / m_h)^2`` (biharmonic) or
    ``lam * A / m_h`` (harmonic).
    """
    if E.discretization == "consistent":
        return np.ones(len(handles))
    ratio = E.area_at(handles) / np.maximum(E.m[handles], 1e-300)
    return ratio ** 2 if E.energy == "biharmonic" else ratio


def support_radius(E, handles, p, lam):
    """Scaling-law estimate of the support radius (mesh units) around each handle."""
    K, k = _RADIUS_LAW[E.energy]
    lam_c = lam * _consistent_lam_factor(E, handles)
    return K * (np.abs(p) / lam_c) ** (1.0 / k) * np.sqrt(E.area_at(handles))


def lam_for_radius(E, handle, p, radius):
    """Inverse of :func:`support_radius`: the lam expected to give ``radius`` (mesh units)."""
    K, k = _RADIUS_LAW[E.energy]
    handles = np.atleast_1d(handle)
    lam_c = np.abs(p) * (K * np.sqrt(E.area_at(handles)) / radius) ** k
    return float(lam_c / _consistent_lam_factor(E, handles)[0])



# ----- BLAS threads ------------------------------------------------------------------
_BLAS = []


def _one_blas_thread():
    """A context that runs BLAS single-threaded (threadpoolctl), or does nothing without it.

    Every dense operation here is small (SuperLU's supernode kernels on a
    support-sized system, k x k Schur complements), so BLAS threads only add
    start-up and hand-off costs, and on a loaded machine those outweigh the
    work they share out (README, "Threads").
    """
    if not _BLAS:
        try:
            from threadpoolctl import ThreadpoolController
            _BLAS.append(ThreadpoolController())
        except Exception:  # pragma: no cover - threadpoolctl missing or unusable
            _BLAS.append(None)
    ctl = _BLAS[0]
    if ctl is None:  # pragma: no cover
        return contextlib.nullcontext()
    return ctl.limit(limits=1, user_api="blas")


# ----- index-set kernels (cost proportional to the sets, never to n) ---------------
_EMPTY = np.zeros(0, dtype=np.int64)


def _merge(sorted_set, few):
    """``np.union1d(sorted_set, few)`` for a sorted unique set and a few more items, in O(len(set))."""
    extra = np.unique(few)
    extra = extra[positions(sorted_set, extra) < 0]
    if not extra.size:
        return sorted_set
    return np.insert(sorted_set, np.searchsorted(sorted_set, extra), extra)


def posmap(n):
    """A position map over n vertices, all -1: the kernels' scratch (O(|S| + nnz) per use).

    Each solver owns one, so that no two threads share it.
    """
    return np.full(n, -1, dtype=np.int32)


def _dilate(Q, seeds, rings, pm):
    """``seeds`` grown by ``rings`` rings of ``Q``'s pattern (sorted, unique); ``pm`` from :func:`posmap`."""
    return K.dilate(Q.indptr, Q.indices, np.unique(seeds).astype(np.int64), rings, pm)


def principal_submatrix(Q, S, pm):
    """``Q[S][:, S]`` for sorted ``S``, as CSR in S's numbering, and a core mask.

    ``core[i]`` is True when row ``S[i]`` of ``Q`` has all its entries inside S.
    Columns keep Q's order, so products with it add the same terms in the same
    order as ``Q @ u`` on the whole mesh. ``pm`` from :func:`posmap`.
    """
    m = len(S)
    indptr, indices, data, core = K.submatrix(Q.indptr, Q.indices, Q.data, np.asarray(S, dtype=np.int64), pm)
    A = sp.csr_matrix((data, indices, indptr), shape=(m, m))
    A.has_sorted_indices = True
    return A, core


def _free_mask(prob):
    """Boolean mask of ``prob.free``; cached on the Energy, which many fields share."""
    E = prob.E
    cache = E._cache.setdefault("free_mask", {}) if E is not None else {}
    hit = cache.get(prob.key)
    if hit is not None and hit[0] is prob.free:
        return hit[1]
    mask = np.zeros(prob.n, dtype=bool)
    mask[prob.free] = True
    if len(cache) >= 8:
        cache.pop(next(iter(cache)))
    cache[prob.key] = (prob.free, mask)
    return mask


class _Window:
    """A neighbourhood ``W`` of the support: local ``Q_WW``, core mask, free mask, weights."""

    def __init__(self, Q, W, is_free, w, pm):
        self.W = W
        self.Q, self.core = principal_submatrix(Q, W, pm)
        self.diag = self.Q.diagonal()
        self.free = is_free[W]
        self.w = w[W]
        self._floor = None

    def floor_terms(self, Q):
        """``(|Q_WW|, gamma_{k_i+2} per window row)`` for the rounding floor, with k_i the entries of
        row i of the whole ``Q`` (computed once per window)."""
        if self._floor is None:
            self._floor = (sp.csr_matrix((np.abs(self.Q.data), self.Q.indices, self.Q.indptr), shape=self.Q.shape),
                           rounding_gamma(np.diff(Q.indptr)[self.W] + 2))
        return self._floor

    def contains(self, S):
        """True when every vertex of sorted ``S`` is in the core (its Q-row lies inside W)."""
        return bool(K.locate(self.W, self.core, S)[1])


def _apply_events(S, s, verts, signs):
    """``(S, s)`` with ``verts`` removed (sign 0) or added with their sign."""
    if not len(verts):
        return S, s
    gone = verts[signs == 0]
    keep = positions(np.sort(gone), S) < 0 if len(gone) else np.ones(len(S), dtype=bool)
    add = signs != 0
    S2 = np.concatenate([S[keep], verts[add]])
    s2 = np.concatenate([s[keep], signs[add]])
    order = np.argsort(S2)
    return S2[order], s2[order]


class LocalBackend:
    name = "local"
    should_stop = None          # optional callable: True means stop (raises lqh.errors.Cancelled)

    def __init__(self, settings=None, **overrides):
        """``settings``: a :class:`~lqh.solvers.settings.LocalSettings` (its defaults when None);
        ``overrides``: settings by name, e.g. ``LocalBackend(max_iter=1)``."""
        base = settings if settings is not None else LocalSettings()
        self.settings = replace(base, **overrides)     # a copy: the caller's object stays as it was
        self._reset_probe()
        self._exact_streak = 0
        self._ep = None               # the last exact path, when the next may go on from its end
        self.exact_events = 0         # events the last warm solve followed exactly
        self.exact_done = False       # ... and whether it reached the end that way
        self.exact_final_iterations = None   # iterations of its certification (1: it landed on the optimum)
        self._batch = self.settings.batch_start   # events per continuation step (adapted, kept across solves)
        self._in_warm = False
        self.path_steps = 0           # continuation steps of the last warm solve (0 when cold)
        self._cold_cost = None        # work of the last cold solve at this constraint set (see _cost)
        self.restarted_cold = False   # the last warm solve spent a cold solve's work and restarted cold
        self.from_optimum = False     # the last warm solve ran the full method from the last optimum at once
        self._Q = None
        self._key = None
        self._warm = None
        self._base = None
        self._win = None
        self.trace = []

    # ----- set-up per matrix and per constraint set ---------------------------------
    def _bind(self, prob):
        if self._Q is not prob.Q:
            self._Q = prob.Q
            self._pm = posmap(prob.Q.shape[0])
            self._key = None
            self._base = None
        if self._key != prob.key:
            self._is_free = _free_mask(prob)
            self._key = prob.key
            self._win = None
            self._warm = None
            self._ep = None
            self._batch = self.settings.batch_start   # a new region: its events' coupling is not known yet
            self._cold_cost = None

    def _reset_probe(self):
        """The probe of batches back to its first interval, at every cold solve (new handles or
        fixed vertices always solve cold): a drag elsewhere says nothing about the events here."""
        self._probe_every, self._exact_streak, self._probing = self.settings.exact_probe, 0, False

    def _window(self, S, nzC):
        """The current window if it still holds ``S`` and the non-zero constraints, else a new one."""
        win = self._win
        if win is not None and win.contains(S) and win.contains(nzC):
            return win
        self._win = self._new_window(_merge(S, nzC))
        return self._win

    def _new_window(self, seeds):
        """The window of ``seeds`` (``margin`` rings of Q's pattern around them); the caller keeps it."""
        return _Window(self._Q, _dilate(self._Q, seeds, self.settings.margin, self._pm), self._is_free, self._wvec, self._pm)

    def _solve_S(self, S, rhs):
        """``Q_SS x = rhs`` through the cached base factor; refactors when S has moved too far.

        Returns (x, refactored, bordered).
        """
        base = self._base
        if base is not None:
            x = base.solve(self._Q, S, rhs, self.settings.max_border)
            if x is not None:
                return x, False, base.last_bordered
        self._base = base = _Base(self._Q, S, self._pm, many_solves=self._in_warm and self.settings.warm_cholesky,
                                     settings=self.settings)
        return base.solve(self._Q, S, rhs, self.settings.max_border), True, False

    # ----- first guess ------------------------------------------------------------
    def _guess(self, prob):
        """Geodesic disks around the handles with the scaling-law radius."""
        E, V = prob.E, prob.V
        nz = prob.p != 0
        handles = prob.C[nz]
        if E is None or V is None or handles.size == 0:
            return _EMPTY, np.zeros(0)
        r = self.settings.guess_shrink * support_radius(E, handles, np.abs(prob.p[nz]), prob.lam)
        if not np.any(r > 0):
            return _EMPTY, np.zeros(0)
        sign = np.sign(prob.p[nz])
        # Breadth-first growth along mesh edges (1-ring pattern of L), kept
        # inside the union of Euclidean balls: a cheap geodesic disk that does
        # not jump across to parts of the surface that are close in space.
        L = E.L
        if len(handles) <= 8:
            return K.guess_region(L.indptr, L.indices, V, handles.astype(np.int64), r, sign, self._is_free,
                                  self._pm)
        from scipy.spatial import cKDTree
        from lqh.solvers._kernels_np import bfs_region
        tree = cKDTree(V[handles])

        def nearest(ids):
            """(inside the union of balls, sign of the nearest handle)."""
            dd, ii = tree.query(V[ids])
            return dd < r[ii], sign[ii]
        return bfs_region(L.indptr, L.indices, handles, nearest, self._is_free)

    # ----- the active-set method ----------------------------------------------
    def solve(self, prob):
        with _one_blas_thread():
            return self._solve(prob)

    def _solve(self, prob):
        self._bind(prob)
        self._wvec = prob.w
        C, p, lam = prob.C, prob.p, prob.lam
        nzC = np.unique(C[p != 0])
        self.trace = []
        warm = self._warm
        self._warm = None
        self.path_steps = 0
        self.from_optimum = False
        self.exact_events, self.exact_done, self.exact_final_iterations = 0, False, None
        if warm is not None and lam == warm[4] and prob.tol >= warm[5] and np.array_equal(p, warm[3]):
            # the last solve's problem again (a coordinate a paper-mode drag did not change, say):
            # its certified optimum, without a solve
            self._warm = warm
            S, x, kkt, energy, floor, beyond = warm[0], warm[2], warm[6], warm[7], warm[8], warm[9]
            u = np.zeros(prob.n)
            u[C] = p
            u[S] = x
            return Outcome(u, 0, "solved", "", kkt=kkt, objective=energy, support=_merge(S, nzC),
                           floor=floor, beyond_floor=beyond)
        ls = self.settings.large_region or interior.SETTINGS
        previous = None
        if warm is not None and len(warm[0]) >= ls.min_guess:
            # should this solve be cold, the large-region method's window is grown from the last support
            # (LargeRegionSettings.previous_size)
            previous = self._previous_window(prob, warm, ls)
        if warm is not None:
            p0, lam0 = warm[3], warm[4]
            scale = max(float(np.abs(p0).max(initial=0.0)), float(np.abs(p).max(initial=0.0)), 1e-300)
            change = float(np.abs(p - p0).max(initial=0.0)) / scale + abs(lam - lam0) / min(lam, lam0)
            if np.any(np.sign(p0) * np.sign(p) < 0) or change > self.settings.warm_limit:
                # a handle changed sign, or a large jump: the path would be long, and the
                # scaling-law guess is the better start
                warm = None
        if warm is not None and len(warm[0]) >= self.settings.warm_max_support:
            # a large region: following the path from the last optimum costs several cold solves
            # (its rim's sign bands change at every step), so solve cold, with the large-region method
            # in a window around the last support (LocalSettings.warm_max_support)
            warm = None
        self.restarted_cold = False
        if warm is not None:
            self._in_warm = True
            try:
                r = self._continue(prob, warm, nzC, self._cold_cost)
            finally:
                self._in_warm = False
            if r.status == "over budget":
                # the warm solve has spent what the last cold one did: cold from here, its work counted
                self.restarted_cold = True
                spent = r
                warm = None
        if warm is None:
            self._ep = None
            self._reset_probe()
            S, s = self._guess(prob)
            r, replaced, limit = None, [], None
            if len(S) >= ls.min_guess and len(S) > ls.max_guess_share * len(prob.free):
                # a guess covering most of the mesh: a window would be the mesh, and where the
                # support is the whole mesh PDAS from the guess settles in a step or two. It gets
                # ls.settle_iter steps; where the guess overshoots a support that is large but not
                # the whole mesh, it does not settle, and the interior point takes over.
                r = self._run(prob, S, s, p, lam, nzC, ls.settle_iter, safe_ok=False, certify=True)
                if r.status != "solved":
                    replaced.append(r)
                    r = None
            if r is None and len(S) >= ls.min_guess:
                # a large predicted region: interior point on a window (the whole mesh when the guess
                # covers most of it), then an exact polish (lqh.solvers.interior). If the polish does
                # not converge, the active-set method starts from the guess (the interior point's
                # signs are then what failed), with as much work again as the interior point took:
                # where both fail, the solve ends after a bounded number of iterations
                big = interior.solve_cold(prob, S, self._is_free, self._pm, nzC, settings=ls,
                                          should_stop=self.should_stop, previous=previous)
                if big.kkt is not None:
                    r = big      # certified, or converged short of tol (as _run reports an ill-conditioned system)
                else:
                    replaced.append(big)
                    limit = max(self._cost(big.it, big.nfact), 1.0)
            if r is None:
                r = self._run(prob, S, s, p, lam, nzC, self.settings.max_iter, safe_ok=True, certify=True,
                              budget=limit)
                if r.status == "over budget":
                    r.status = "inaccurate"
                    r.msg = ("the large-region method's polish did not converge, nor did the active-set method "
                             "from the guess with as much work again")
            for done in replaced:               # the runs this result replaces are part of the cold work
                r.it, r.nfact = r.it + done.it, r.nfact + done.nfact
            self._cold_cost = self._cost(r.it, r.nfact)
            if self.restarted_cold:
                r.it, r.nfact = r.it + spent.it, r.nfact + spent.nfact
        u = np.zeros(prob.n)
        u[C] = p
        if r.status != "solved":
            if r.kkt is not None:
                # converged, but short of tol (an ill-conditioned support system): the field, with
                # its residual, for the caller to weigh against the fallback's
                u[r.S] = r.x
                return Outcome(u, r.it, r.status, r.msg, factorizations=r.nfact, kkt=r.kkt,
                               objective=r.energy, support=_merge(r.S, nzC), floor=r.floor, beyond_floor=r.beyond)
            # no support converged: there is no field, only the constraints' values ("failed", as
            # lqh.core.fields documents it), which a caller must not take for a deformation
            return Outcome(u, r.it, "failed", r.msg, factorizations=r.nfact)
        u[r.S] = r.x
        self._warm = (r.S, r.s, r.x, p.copy(), lam, prob.tol, r.kkt, r.energy, r.floor, r.beyond)
        return Outcome(u, r.it, r.status, r.msg, factorizations=r.nfact, kkt=r.kkt,
                       objective=r.energy, support=_merge(r.S, nzC), floor=r.floor, beyond_floor=r.beyond)

    @staticmethod
    def _previous_window(prob, warm, ls):
        """``(support, area growth)`` for :func:`lqh.solvers.interior.solve_cold` from the last optimum
        ``warm``: the growth is the square of the largest ratio of the scaling law's radii (new over
        old) at the handles. None when the law cannot say (no energy, a handle was or is zero), or when
        the region shrinks below ``ls.previous_min_growth`` of its area (the scaling-law guess's window
        is then the tighter one)."""
        p0, lam0 = warm[3], warm[4]
        if prob.E is None or not np.all((p0 != 0) == (prob.p != 0)) or not np.any(prob.p != 0):
            return None
        nz = prob.p != 0
        h = prob.C[nz]
        grow = support_radius(prob.E, h, np.abs(prob.p[nz]), prob.lam) / support_radius(prob.E, h, np.abs(p0[nz]), lam0)
        area = float(np.max(grow)) ** 2
        return (warm[0], area) if area >= ls.previous_min_growth else None

    def _cost(self, iterations, factorizations):
        """A solve's work in factorisations: each iteration counts as ``settings.iteration_cost``."""
        return factorizations + self.settings.iteration_cost * iterations

    def _left(self, budget, it, nfact):
        """What is left of ``budget`` (None: no budget) after ``it`` iterations and ``nfact`` factorisations."""
        return None if budget is None else budget - self._cost(it, nfact)

    def _continue(self, prob, warm, nzC, budget=None):
        """Warm solve: follow the straight path from the previous optimum to the new (p, lam).

        The lasso optimum is piecewise linear in ``(p, lam)``: on a fixed
        support and signs, ``x`` and ``g = 2 Q u`` are affine along the path
        ``theta(t) = (p0, lam0) + t (dp, dlam)``. From the exact optimum at
        ``t`` (values ``x_t``), one solve at ``theta(1)`` on the same support
        gives ``x`` and ``g`` for every ``t' >= t`` by interpolation, hence
        the time of every event on the way: a support value reaching zero,
        or an off-support ``|g_i|`` reaching ``lam w_i``. The events up to a
        batch of ``K`` are applied at once and PDAS corrects at that point
        (events interact, so the first-order prediction is only a start).
        Near a biharmonic support's rim the optimum oscillates in sign
        (Fuller-like rings of alternating sign), and a single 2% drag moves
        tens of rim vertices; applying them all at once makes PDAS
        overshoot, while batches of a few tens settle in one or two solves.
        ``K`` adapts (and is kept across solves): halved when the corrector
        does not settle, grown when it settles at once. When K falls to
        ``exact_batch`` (8), the events are coupled so tightly (a horse leg's
        rim) that the exact homotopy of :mod:`lqh.solvers.homotopy` is the
        cheaper way: it follows the rest of the path one event at a time,
        from the last optimum reached, and lands on the end's optimum. Only
        the end point is certified; if the path stalls, the full method
        (PDAS, then feature-sign search) takes over from the last optimum
        reached.

        ``budget`` (in :meth:`_cost` units, None: none) is the work of the last cold solve: once
        the path has spent it, the result has status "over budget" and the caller solves cold.
        """
        S, s, x, p0, lam0 = warm[:5]
        p1, lam1 = prob.p, prob.lam
        dp, dlam = p1 - p0, lam1 - lam0
        t, tt, it, nfact = 0.0, 0.0, 0, 0
        self.path_steps = 0
        pred = None
        r = None
        exact_tried = False
        while it < self.settings.path_iter:
            if budget is not None and self._cost(it, nfact) > budget:
                return self._over_budget(S, s, it, nfact)
            if (pred is None and not exact_tried and self.settings.exact_batch is not None
                    and self._batch <= self.settings.exact_batch
                    and self._base is not None and self._base.keep_z):
                # the events are tightly coupled here (batches settle only a few at a time):
                # follow the rest of the path exactly, one event at a time
                exact_tried = True
                if self._probing:                    # the probe's batches did not hold: back off
                    self._probing = False
                    self._probe_every = min(2 * self._probe_every, self.settings.max_probe)
                start = (S, s, x, p0 + t * dp, lam0 + t * dlam)
                ep, self._ep = self._ep, None
                try:
                    if ep is not None and ep.continues(self, S, s):
                        ep.restart(prob, start)      # on from the last exact path's end
                    else:
                        ep = ExactPath(self, prob, start, nzC)
                except PathAborted:
                    continue                         # (a singular border) on in batches
                try:
                    S, s = ep.run()
                except PathAborted:
                    # on from where it stopped, in batches
                    S, s, x = ep.state_now()
                    t = t + ep.t * (1 - t)
                    self.exact_events += ep.events
                    continue
                self.exact_events += ep.events
                self.exact_done = True
                self.path_steps += 1
                # the next solves start exact (their batches stay small); now and then one tries
                # batches again, in case the region has moved to where events are independent
                self._exact_streak += 1
                if self._exact_streak >= self._probe_every:
                    self._exact_streak = 0
                    self._probing = True
                    self._batch = 2 * self.settings.exact_batch + 1
                r = self._certify_as_is(prob, S, s, ep.end_values(), nzC) if self.settings.certify_path_end else None
                refactored = False
                if r is not None and not self._base.serves(ep.nj, self.settings.max_border):
                    # no solve went through the base, so nothing refactored it: the border has
                    # grown past what a solve would allow (its width, which the next path's every
                    # event pays for, or the column cache's room); a fresh base at the end point,
                    # as the solve would have made
                    self._base = _Base(self._Q, S, self._pm, many_solves=self.settings.warm_cholesky, settings=self.settings)
                    r.nfact += 1
                    refactored = True
                if r is None:
                    r = self._run(prob, S, s, p1, lam1, nzC, self.settings.max_iter, safe_ok=True, certify=True,
                                  budget=self._left(budget, it, nfact))
                    if r.status == "over budget":
                        return self._over_budget(S, s, it + r.it, nfact + r.nfact)
                self.exact_final_iterations = r.it
                if r.status == "solved" and r.it == 1 and not refactored:
                    self._ep = ep                    # it landed: the next path can start from it
                r.it, r.nfact = it + r.it, nfact + r.nfact
                return r
            if pred is None:
                pred = self._predict(prob, S, s, x, p0 + t * dp, lam0 + t * dlam, p1, lam1, nzC)
                it += 1
                nfact += pred[3]
                if t == 0.0 and len(pred[0]) > self.settings.path_share * max(len(S), 1):
                    self.from_optimum = True     # many events on the way: the full method from the optimum
                    break
            times, verts, signs, _ = pred
            K = max(1, int(self._batch))
            if len(times) <= K:
                tau = 1.0
            else:
                tau = 0.5 * (times[K - 1] + times[K])
            # the events before tau, as predicted: leave (sign 0) or enter with a sign
            take = times < tau
            S2, s2 = _apply_events(S, s, verts[take], signs[take])
            pt, lt = p0 + (t + tau * (1 - t)) * dp, lam0 + (t + tau * (1 - t)) * dlam
            tt = 1.0 if tau == 1.0 else t + tau * (1 - t)
            r = self._run(prob, S2, s2, p1 if tt == 1.0 else pt, lam1 if tt == 1.0 else lt, nzC,
                          self.settings.warm_iter, safe_ok=False, certify=tt == 1.0)
            it, nfact = it + r.it, nfact + r.nfact
            self.path_steps += 1
            if r.converged:
                if r.it <= 2:
                    self._batch = min(self._batch * self.settings.batch_growth, self.settings.max_batch)
                if tt == 1.0:
                    break
                t, S, s, x = tt, r.S, r.s, r.x
                pred = None
            else:
                taken = int(take.sum())
                if taken <= 1:
                    break                        # even single events do not settle: give up the path
                self._batch = taken // 2
        if self._probing and r is not None and r.converged and tt == 1.0:
            self._probing, self._probe_every = False, self.settings.exact_probe   # the batches held
        if r is None or not (r.converged and tt == 1.0):
            # the path stalled or is too long: the full method from the last optimum reached
            r = self._run(prob, S, s, p1, lam1, nzC, self.settings.max_iter, safe_ok=True, certify=True,
                          budget=self._left(budget, it, nfact))
            it, nfact = it + r.it, nfact + r.nfact
            if r.status == "over budget":
                return self._over_budget(S, s, it, nfact)
        r.it, r.nfact = it, nfact
        return r

    @staticmethod
    def _over_budget(S, s, it, nfact):
        r = RunResult(S, s)
        r.status, r.msg, r.it, r.nfact = "over budget", "the warm solve spent a cold solve's work", it, nfact
        return r

    def _predict(self, prob, S, s, x, p, lam, p1, lam1, nzC):
        """Events on the way from the optimum ``x`` at (p, lam) to (p1, lam1), support and signs fixed.

        Returns (times in (0, 1], sorted; vertices; new signs, 0 for leaving;
        refactorisations), with time measured along the remaining path.
        """
        win = self._window(S, nzC)
        C = prob.C
        m = len(win.W)
        cpos = positions(win.W, C)
        inw = cpos >= 0
        u0, u1 = np.zeros(m), np.zeros(m)
        u0[cpos[inw]] = p[inw]
        u1[cpos[inw]] = p1[inw]
        Sl = K.locate(win.W, win.core, S)[0]
        fresh = False
        x1 = np.zeros(0)                     # an empty support has no leaving events
        Qw = (win.Q.indptr, win.Q.indices, win.Q.data)
        if len(S):
            y1c = K.matvec(*Qw, u1)
            x1, fresh, _ = self._solve_S(S, -y1c[Sl] - 0.5 * lam1 * win.w[Sl] * s)
        thr = min(prob.tol, 1e-6) * 1e-3             # as in _run
        times, verts, signs = K.path_events(*Qw, u0, u1, Sl, S, s, x, x1, win.W, win.w, win.free, lam, lam1, thr)
        order = np.argsort(times, kind="stable")
        return times[order], verts[order], signs[order], int(fresh)

    def _run(self, prob, S, s, p, lam, nzC, max_iter, safe_ok, certify, budget=None):
        """PDAS (then feature-sign search if ``safe_ok``) at ``(p, lam)`` from ``(S, s)``.

        ``budget``: work (:meth:`_cost` units) after which the run stops with status "over budget"."""
        C, tol = prob.C, prob.tol
        thr = min(tol, 1e-6) * 1e-3      # enter when the violation exceeds this
        seen = set()
        safe = False
        fs_single = False                       # feature-sign: one violator at a time
        x_safe = None                           # sign-consistent iterate of the safe mode
        best = (np.inf, S, s, np.zeros(len(S)))
        it = nfact = 0
        kkt = energy = None
        x = np.zeros(0)
        win = None
        res = RunResult(S, s)
        last_changes = np.inf
        while it < max_iter or (safe and it < self.settings.fs_iter):
            if budget is not None and self._cost(it, nfact) > budget:
                res.status, res.msg = "over budget", "the warm solve spent a cold solve's work"
                break
            if self.should_stop is not None and self.should_stop():
                from lqh.errors import Cancelled
                raise Cancelled("the solve was superseded by a newer request")
            it += 1
            Sl, inside = (None, False) if win is None or self._win is not win else K.locate(win.W, win.core, S)
            if not inside:
                win, uC, qc, lw, absC, Sl = self._window_terms(S, nzC, C, p, lam)
                m = len(win.W)
            x = np.zeros(0)
            bordered = False
            if len(S):
                x, fresh, bordered = self._solve_S(S, -qc[Sl] - 0.5 * lw[Sl] * s)
                nfact += fresh
            if safe and x_safe is not None:
                S, s, x, t = self._line_search(win, x_safe, S, Sl, s, x, qc, lw)
                if t == 0.0:
                    fs_single = True            # a batch of violators gave no descent
                if t < 1.0:                     # a sign changed: re-solve on the smaller set
                    x_safe = (S, x)
                    continue
                Sl = K.locate(win.W, win.core, S)[0]
            # u on the window, y = (Q u)_W (exact while S is in the core), the energy, the
            # violations off the support, the wrong-signed on it, and the entering
            uW, y, quad, l1, viol, wrong, entering = K.evaluate(
                win.Q.indptr, win.Q.indices, win.Q.data, uC, Sl, x, s, lw, win.w, win.free, thr)
            energy = quad + lam * (l1 + absC)
            g = 2.0 * y
            if not wrong.any() and not entering.size:
                self.trace.append((len(S), 0, 0, safe))
                res.converged = True
                if not certify:
                    res.status = "converged"
                    break
                # refined against the solve's own residual; with `viol` the whole-mesh KKT
                # residual (g vanishes outside W)
                x, y, g, viol, kkt = refine_on_support(lambda r: self._solve_S(S, r)[0], win.Q, uW, Sl, s, lw,
                                                       win.free, x, y, viol, tol)
                # the test is the residual beyond the rounding floor (energy.Certificate), which
                # only the rare residual near or above tol needs measured
                floor, beyond = (None, kkt) if kkt <= 0.1 * tol else self._floor(win, uW, g, Sl, s, lw, viol)
                if beyond > 0.1 * tol and bordered:
                    self._base = None          # bordered solve not accurate enough: refactor
                    res.converged = False
                    continue
                energy = float(np.dot(uW, y)) + lam * (float(np.dot(win.w[Sl], np.abs(x))) + absC)
                res.floor, res.beyond = floor, beyond
                res.status, res.msg = certified_status(kkt, beyond, tol)
                break
            self.trace.append((len(S), int(wrong.sum()), int(entering.size), safe))
            changes = int(wrong.sum()) + int(entering.size)
            if not safe_ok and changes > last_changes:
                break                           # not settling: let the caller take a shorter step
            last_changes = changes
            if energy < best[0]:
                best = (energy, S, s, x)
            if not safe:
                keep = ~wrong
                flip = np.zeros(len(S), dtype=bool)
                if np.isfinite(self.settings.flip_c):
                    diag = win.diag[Sl]
                    flip = wrong & (np.abs(x) > self.settings.flip_c * lw[Sl] / diag)
                    keep |= flip
                if self.settings.partial and it > self.settings.partial_after and (wrong.sum() + entering.size) > 8:
                    # a long PDAS run (the rim of a biharmonic support is hypersensitive, and
                    # all-at-once updates churn it): apply only the larger changes
                    nch = int(wrong.sum()) + entering.size
                    m_ch = max(8, int(self.settings.partial * nch))
                    diag = win.diag[Sl]
                    sw = np.where(wrong, np.abs(x) * diag / lw[Sl], -1.0)
                    se = viol[entering]
                    cut = np.sort(np.concatenate([sw[wrong], se]))[::-1][m_ch - 1]
                    keep = ~wrong | (sw < cut)
                    entering = entering[se >= cut]
                S_new, s_new = K.merge_signed(S, s, keep, flip, win.W[entering], -np.sign(g[entering]))
                sig = hash((S_new.tobytes(), s_new.tobytes()))
                if sig in seen or it >= self.settings.pdas_iter:
                    if not safe_ok:
                        break
                    safe = True                 # cycling: feature-sign search from the best point
                    S, s, x_safe = self._consistent_start(*best[1:])
                    continue
                seen.add(sig)
                S, s = S_new, s_new
            else:
                # feature-sign: x is consistent; let the violators in (the worst
                # alone once a batch of them failed to descend)
                if wrong.any():                  # cannot happen after a line search
                    S, s, x_safe = self._consistent_start(S, s, x)
                    continue
                if fs_single:
                    entering = entering[[int(np.argmax(viol[entering]))]]
                    fs_single = False            # batches again after this single step
                Sv = win.W[entering]
                S_new = np.concatenate([S, Sv])
                s_new = np.concatenate([s, -np.sign(g[entering])])
                x_new = np.concatenate([x, np.zeros(len(Sv))])
                order = np.argsort(S_new)
                S, s = S_new[order], s_new[order]
                x_safe = (S, x_new[order])
        res.S, res.s, res.x = S, s, x
        res.it, res.nfact, res.kkt, res.energy = it, nfact, kkt, energy
        return res

    def _floor(self, win, uW, g, Sl, s, lw, viol):
        """(rounding floor, residual beyond it) of the window's field, relative to ``lam w``
        (:class:`lqh.core.energy.Certificate`): exact on the whole mesh while S is in the core."""
        absQ, gamma = win.floor_terms(self._Q)
        v = viol * lw
        v[Sl] = np.abs(g[Sl] + lw[Sl] * s)
        f = gamma * (2.0 * (absQ @ np.abs(uW)))
        fr = win.free
        return float((f[fr] / lw[fr]).max(initial=0.0)), float((np.maximum(v - f, 0.0)[fr] / lw[fr]).max(initial=0.0))

    def _window_terms(self, S, nzC, C, p, lam):
        """The window of ``S`` and what a (p, lam) iterate on it needs: (window, u on the constraints,
        ``Q_WC p``, ``lam w``, the constraints' l1 term, S's window positions)."""
        win = self._window(S, nzC)
        cpos = positions(win.W, C)
        inw = cpos >= 0
        uC = np.zeros(len(win.W))
        uC[cpos[inw]] = p[inw]
        absC = float(np.dot(win.w[cpos[inw]], np.abs(p[inw])))
        return win, uC, win.Q @ uC, lam * win.w, absC, K.locate(win.W, win.core, S)[0]

    def _certify_as_is(self, prob, S, s, x, nzC):
        """The certificate of ``x`` on ``(S, s)`` at the problem's (p, lam), without a solve.

        The end of an exact path (:mod:`lqh.solvers.homotopy`) carries its
        optimum's values, kept by updates rather than a fresh solve. When
        they meet the whole-mesh KKT conditions to ``end_margin * tol`` with
        nothing to enter or flip, that is the solved result; otherwise None,
        and the caller solves as usual. (On the horse's leg, a 2% drag of a
        2.3k support, the path's end has KKT 3.5e-9 to 1.3e-8 where a fresh
        bordered solve and its refinement reach 1e-9 to 4.4e-9.)
        """
        if not len(S):
            return None
        tol = prob.tol
        win, uC, _, lw, absC, Sl = self._window_terms(S, nzC, prob.C, prob.p, prob.lam)   # (S in its core)
        uW, y, _, l1, viol, wrong, entering = K.evaluate(
            win.Q.indptr, win.Q.indices, win.Q.data, uC, Sl, x, s, lw, win.w, win.free, min(tol, 1e-6) * 1e-3)
        if wrong.any() or entering.size:
            return None
        kkt = support_kkt(2.0 * y, Sl, s, lw, viol)
        if not kkt <= self.settings.end_margin * tol:
            return None
        r = RunResult(S, s)
        r.x, r.converged, r.status, r.msg, r.it = x, True, "solved", "", 1
        r.kkt = kkt
        r.energy = float(np.dot(uW, y)) + prob.lam * (l1 + absC)
        self.trace.append((len(S), 0, 0, False))
        return r

    def _consistent_start(self, S, s, x):
        """Drop the wrong-signed entries: a sign-consistent point for feature-sign search."""
        ok = (np.sign(x) == s)
        S, s, x = S[ok], s[ok], x[ok]
        return S, s, (S, x)

    def _line_search(self, win, x_safe, S, Sl, s, x_new, qc, lw):
        """Exact line search of the true energy from the consistent point to x_new.

        ``E(t) = f(x0 + t d) + lam sum w |x0 + t d|`` is convex and piecewise
        quadratic in ``t``; its minimum on [0, 1] is at t = 1, at a breakpoint
        (a coordinate crossing zero), or inside a piece.
        """
        S0, x0s = x_safe
        x0 = np.zeros(len(S))
        pos = positions(S, S0)
        x0[pos[pos >= 0]] = x0s[pos >= 0]
        d = x_new - x0
        m = len(win.W)
        lamw = lw[Sl]
        # f(x) = x^T Q_SS x + 2 c^T x (the rest is constant), c = Q_SC p
        dW = np.zeros(m)
        dW[Sl] = d
        xW = np.zeros(m)
        xW[Sl] = x0
        a2 = float(d @ (win.Q @ dW)[Sl])
        b1 = float(2 * d @ ((win.Q @ xW)[Sl] + qc[Sl]))
        cross = (x0 != 0) & (np.sign(x_new) != np.sign(x0))
        tb = x0[cross] / (x0[cross] - x_new[cross])
        ts = np.unique(np.concatenate([tb[(tb > 0) & (tb < 1)], [1.0]]))
        cand = [0.0]
        lo = 0.0
        for t in ts:
            mid = 0.5 * (lo + t)
            sg = np.sign(x0 + mid * d)
            slope_l1 = float(np.dot(lamw * sg, d))
            tstar = -(b1 + slope_l1) / (2 * a2) if a2 > 0 else t
            cand.append(float(np.clip(tstar, lo, t)))
            cand.append(float(t))
            lo = t

        def energy(t):
            xt = x0 + t * d
            return a2 * t * t + b1 * t + np.dot(lamw, np.abs(xt))

        vals = [energy(t) for t in cand]
        emin = min(vals)
        # ties (a flat energy, e.g. x0 already optimal on S) go to the longest step
        tbest = max(t for t, e in zip(cand, vals) if e <= emin + 1e-13 * abs(emin))
        xt = x0 + tbest * d
        # a coordinate that sits on its breakpoint is exactly zero
        if cross.any():
            hit = np.zeros(len(S), dtype=bool)
            hit[np.flatnonzero(cross)[np.isclose(tb, tbest, rtol=0, atol=1e-15)]] = True
            xt[hit] = 0.0
        keep = xt != 0
        return S[keep], np.sign(xt[keep]), xt[keep], tbest


def _setting(name):
    """``backend.<name>``: the setting ``backend.settings.<name>``, read and written."""
    return property(lambda self: getattr(self.settings, name),
                    lambda self, value: setattr(self.settings, name, value),
                    doc=f"``settings.{name}``; see :class:`~lqh.solvers.settings.LocalSettings`")


# each setting is also an attribute of the backend (``backend.max_border = 4``), kept in its settings
for _name in LocalSettings.names():
    setattr(LocalBackend, _name, _setting(_name))
del _name


class _SchurLU:
    """LU of the Schur block ``H = M[J, J]`` for the border columns J, itself kept by bordering.

    Consecutive PDAS iterations change J by a few columns (k ~ 60-200). Instead
    of a fresh dense LU each time (``O(k^3)``, about a dozen of them per drag
    step), the LU of an earlier ``H0 = M[J0, J0]`` serves ``J = J0 - R + N``
    through the bordered system ``[[H0, M[J0, N], E_R], [M[N, J0], M[N, N], 0],
    [E_R^T, 0, 0]]`` (the multipliers of ``E_R`` free the rows of the removed
    columns, whose values are held at 0). The columns ``H0^-1 M[J0, j]`` and
    ``H0^-1 e_r`` are cached, so a new J costs LAPACK solves for its new border
    columns only and a tiny LU. A fresh LU replaces H0 when the border passes a
    quarter of it.
    """

    def __init__(self):
        self.J0 = None

    def set(self, M, J):
        """Prepare ``M[J, J] y = t`` solves; False when the block is singular."""
        if self.J0 is not None and len(self.J0) >= 16:
            k0 = len(self.J0)
            loc = np.full(len(M), -1, dtype=np.int64)
            loc[self.J0] = np.arange(k0)
            p = loc[J]
            new = p < 0
            kept = np.zeros(k0, dtype=bool)
            kept[p[~new]] = True
            R = np.flatnonzero(~kept)
            N = J[new]
            b = len(N) + len(R)
            if b <= k0 // 4:
                if b == 0:
                    self._border = (p, new, None)
                    return True
                zc = self._zcols
                keys = [("n", int(j)) for j in N] + [("r", int(r)) for r in R]
                miss = [key for key in keys if key not in zc]
                if miss:
                    Km = np.zeros((k0, len(miss)), order="F")
                    for i, (kind, v) in enumerate(miss):
                        if kind == "n":
                            Km[:, i] = M[self.J0, v]
                        else:
                            Km[v, i] = 1.0
                    Zm = _dgetrs(self._lu, self._piv, Km)[0]
                    for i, key in enumerate(miss):
                        zc[key] = Zm[:, i].copy()
                Zb = np.column_stack([zc[key] for key in keys])
                MN0 = M[np.ix_(N, self.J0)]
                nN = len(N)
                Sb = np.empty((b, b))                    # T_b - K_b^T H0^-1 K_b
                Sb[:nN] = -(MN0 @ Zb)
                Sb[nN:] = -Zb[R]
                Sb[:nN, :nN] += M[np.ix_(N, N)]
                lub, pivb, info = _dgetrf(Sb, overwrite_a=True)
                if info == 0:
                    self._border = (p, new, (MN0, R, Zb, lub, pivb))
                    return True
        lu, piv, info = _dgetrf(M[np.ix_(J, J)])        # LAPACK directly: scipy's wrappers check
        if info != 0:                                    # and copy their input at every call
            self.J0 = None
            return False
        self.J0, self._lu, self._piv = J.copy(), lu, piv
        self._zcols = {}
        self._border = None
        return True

    def solve(self, t):
        if self._border is None:
            return _dgetrs(self._lu, self._piv, t)[0]
        p, new, extra = self._border
        t0 = np.zeros(len(self.J0))
        t0[p[~new]] = t[~new]
        z = _dgetrs(self._lu, self._piv, t0)[0]
        y = np.empty(len(t))
        if extra is None:
            y[~new] = z[p[~new]]
            return y
        MN0, R, Zb, lub, pivb = extra
        nN = len(MN0)
        rhs = np.concatenate([t[new] - MN0 @ z, -z[R]])
        w = _dgetrs(lub, pivb, rhs)[0]
        y0 = z - Zb @ w
        y[~new] = y0[p[~new]]
        y[new] = w[:nN]
        return y


class _Base:
    """Sparse LU of ``Q_BB`` for a base set B, serving nearby sets through a bordered system.

    For ``S = (B - D) + A``, ``Q_SS x = r`` is the bordered system
    ``[[Q_BB, Q_BA, E_D], [Q_AB, Q_AA, 0], [E_D^T, 0, 0]]``. With the border
    columns ``K = [Q_BA, E_D]`` and ``T = [[Q_AA, 0], [0, 0]]``, block
    elimination gives the Schur complement ``H = T - K^T Q_BB^-1 K``, and
    ``x_B = Q_BB^-1 (r_B - K y)`` with ``H y = [r_A; 0] - K^T Q_BB^-1 r_B``.
    The entries of ``T - K^T Q_BB^-1 K`` are cached for every vertex that
    was ever in a border (one triangular solve each, when it first appears),
    so a new ``S`` costs a dense LU of the ``|A|+|D|`` square block and two
    triangular solves; the columns ``Q_BB^-1 K`` themselves are not kept.
    """

    def __init__(self, Q, B, pm, many_solves=False, settings=None):
        st = settings if settings is not None else LocalSettings()
        # the column cache's bounds (LocalSettings documents them)
        self.max_columns, self.max_z_bytes = st.max_columns, st.max_z_bytes
        self.max_new_columns, self.max_new_columns_cholesky = st.max_new_columns, st.max_new_columns_cholesky
        self.B = B
        self.nb = len(B)
        A, _ = principal_submatrix(Q, B, pm)
        # Q is exactly symmetric: the transpose is A, already CSC
        self.lu = factor_spd(A.T, many_solves)
        self.ncol = 0
        self.vid = np.zeros(0, dtype=np.int64)     # column -> vertex
        self._sorted = (_EMPTY, _EMPTY)            # (vertices sorted, their columns): vertex -> column
        self.is_add = np.zeros(0, dtype=bool)
        self.M = np.zeros((0, 0))                  # T - K^T Q_BB^-1 K over all columns (a view of _Mbuf)
        self._Mbuf = np.zeros((0, 0))
        # the columns Q_BB^-1 K themselves, for the exact path (homotopy.py), while they fit
        self.keep_z = self.nb * self.max_columns * 8 <= self.max_z_bytes
        self._Zbuf = np.zeros((self.nb, 0), order="F")
        self.Z = self._Zbuf
        self.Kr = [np.zeros(0, dtype=np.int64)]    # per-batch K entries: B position, column (sorted), value
        self.Kc = [np.zeros(0, dtype=np.int64)]
        self.Kv = [np.zeros(0)]
        self._Kall = None
        self._jkey = None
        self._schur = _SchurLU()
        self._zref = None                          # (r_B, Q_BB^-1 r_B) of the last full solve
        self.last_bordered = False

    def _K_entries(self):
        if self._Kall is None:
            self._Kall = (np.concatenate(self.Kr), np.concatenate(self.Kc), np.concatenate(self.Kv))
            self.Kr, self.Kc, self.Kv = [self._Kall[0]], [self._Kall[1]], [self._Kall[2]]
        return self._Kall

    def _add_columns(self, Q, verts, add):
        k, nb, n0 = len(verts), self.nb, self.ncol
        if add:
            r, c, v = gather(Q.indptr, Q.indices, Q.data, verts)
            pos = positions(self.B, c)
            hit = pos >= 0
            rows, cols, vals = pos[hit], r[hit], v[hit]
        else:
            r = c = v = None
            rows, cols, vals = positions(self.B, verts), np.arange(k), np.ones(k)
        Knew = np.zeros((nb, k), order="F")
        Knew[rows, cols] = vals
        Znew = self.lu.solve(Knew)
        if Znew.ndim == 1:
            Znew = Znew[:, None]
        self.Kr.append(rows)
        self.Kc.append(cols + n0)
        self.Kv.append(vals)
        self._Kall = None
        n1 = n0 + k
        # G[:, new] = K^T Z_new for every column, old and new, by a kernel on K's entries (a scipy
        # sparse matrix built per call would add its constructor's fixed cost to every new column)
        Gnew = K.kt_times(*self._K_entries(), np.ascontiguousarray(Znew), n1)
        if n1 > len(self._Mbuf):                   # grown by doubling, up to max_columns
            size = max(n1, min(max(2 * n1, 128), self.max_columns))
            buf = np.zeros((size, size))
            buf[:n0, :n0] = self._Mbuf[:n0, :n0]
            self._Mbuf = buf
        M = self._Mbuf
        M[:n1, n0:n1] = -Gnew
        M[n0:n1, :n0] = -Gnew[:n0].T
        M[n0:n1, n0:n1] = 0.5 * (M[n0:n1, n0:n1] + M[n0:n1, n0:n1].T)
        self.vid = np.concatenate([self.vid, verts])
        self.is_add = np.concatenate([self.is_add, np.full(k, add)])
        order = np.argsort(self.vid, kind="stable")
        self._sorted = (self.vid[order], order)
        if add:
            # T = Q_AA among all added columns
            ad = np.flatnonzero(self.is_add)
            ids = self.vid[ad]
            order = np.argsort(ids)
            ids, ad = ids[order], ad[order]
            pc = positions(ids, c)
            ok = pc >= 0
            ci, cj = n0 + r[ok], ad[pc[ok]]
            M[ci, cj] += v[ok]
            old = cj < n0
            M[cj[old], ci[old]] += v[ok][old]
        self.M = M[:n1, :n1]
        self.ncol = n1
        if self.keep_z:
            if n1 > self._Zbuf.shape[1]:
                buf = np.zeros((nb, len(self._Mbuf)), order="F")
                buf[:, :n0] = self._Zbuf[:, :n0]
                self._Zbuf = buf
            self._Zbuf[:, n0:n1] = Znew
            self.Z = self._Zbuf[:, :n1]

    def _column_of(self, verts):
        """The cached column of each of sorted ``verts`` (-1 when it has none)."""
        vs, cols = self._sorted
        return K.columns_of(vs, cols, verts)

    def _columns(self, Q, verts, add, idx):
        """The columns of ``verts`` given their cached ones ``idx`` (-1: none yet, solved now)."""
        miss = idx < 0
        if miss.any():
            self._add_columns(Q, verts[miss], add)
            idx = idx.copy()
            idx[miss] = self._column_of(verts[miss])
        return idx

    def _top_from_reference(self, rB, top, J):
        """``top -= K_J^T Q_BB^-1 rB`` without a triangular solve, when rB is the reference's but at a few vertices.

        Within a PDAS run (fixed p and lam) the right-hand side on B changes
        only where vertices were dropped (zeroed) or came back, and those all
        have cached columns: with ``delta = rB - rB_ref``, ``K_J^T Q_BB^-1 rB
        = K_J^T z_ref - M[J, cols(delta)] delta`` (a dropped vertex's column of
        M is ``-K^T Q_BB^-1 e_i``). That saves one of the two triangular solves
        of each PDAS iteration after a run's first. Returns False when it does not apply.
        """
        ref = self._zref
        if ref is None:
            return False
        rB0, z0 = ref
        diff = np.flatnonzero(rB != rB0)
        if len(diff) > 64:
            return False
        cols = self._column_of(self.B[diff])
        if np.any(cols < 0):
            return False
        rows, cj, vals = self._kj
        K.sub_scatter(top, cj, rows, vals, z0)
        if len(diff):
            top += self.M[np.ix_(J, cols)] @ (rB[diff] - rB0[diff])
        return True

    def serves(self, k, max_border):
        """True when a border of ``k`` columns is within bounds: at most ``max_border``, and room
        for them in the column cache (whose size bounds the kept columns' memory)."""
        return k <= max_border and self.ncol + k <= self.max_columns

    def solve(self, Q, S, rhs, max_border):
        """``Q_SS x = rhs`` for sorted S, or None when S is too far from B."""
        nb = self.nb
        if len(S) == nb and np.array_equal(S, self.B):
            self.last_bordered = False
            return self.lu.solve(rhs)
        pos, A, D = K.split_sets(self.B, S)
        k = len(A) + len(D)
        if not self.serves(k, max_border):
            return None
        colA, colD = self._column_of(A), self._column_of(D)
        limit = self.max_new_columns_cholesky if isinstance(self.lu, CholeskyFactor) else self.max_new_columns
        if np.count_nonzero(colA < 0) + np.count_nonzero(colD < 0) > limit:
            return None
        self.last_bordered = True
        J = np.concatenate([self._columns(Q, A, True, colA), self._columns(Q, D, False, colD)])
        jkey = J.tobytes()
        if jkey != self._jkey:
            if not self._schur.set(self.M, J):
                return None                   # a singular border: a fresh factor of Q_SS instead
            # K entries of the columns J, with their position in J
            self._kj = K.select_columns(*self._K_entries(), J, self.ncol)
            self._jkey = jkey
        rows, cj, vals = self._kj
        rB, top = K.bordered_rhs(nb, k, pos, rhs)        # [r_B with zeros at D], [r_A; 0]
        if not self._top_from_reference(rB, top, J):
            zb = self.lu.solve(rB)
            K.sub_scatter(top, cj, rows, vals, zb)
            self._zref = (rB.copy(), zb)
        yv = self._schur.solve(top)
        K.sub_scatter(rB, rows, cj, vals, yv)
        return K.bordered_x(pos, self.lu.solve(rB), yv)
