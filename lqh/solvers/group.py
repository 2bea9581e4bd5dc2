"""The group-sparse (rotation invariant) localized field: an exact local solver.

The problem, for a displacement ``U`` with ``D`` columns (2 or 3):

    min  sum_k U[:,k]^T Q U[:,k]  +  lam * sum_i w_i ||U_i||_2     s.t.  U_C = P

The l1 norm of the scalar field becomes the sum of vertex norms (the group
lasso), so the solution has one support for all coordinates and rotating
the mesh and the handle targets rotates the solution. OSQP cannot express
the norm (it is a second-order cone); this module solves it exactly
(docs/method.md §5, "Group lasso").

The KKT certificate, with ``g = 2 Q U`` (rows) and ``lw_i = lam w_i``:

* ``U_i != 0``: ``g_i + lw_i U_i / ||U_i|| = 0``,
* ``U_i == 0``: ``||g_i|| <= lw_i``  (block soft-thresholding keeps it at 0).

The relative residual is the largest violation over free vertices divided by
``lw_i``, the same measure as the scalar certificate of docs/method.md §3. As in
the scalar case, ``g_i`` is zero beyond two rings of the support, so the
certificate is computed exactly on the support's neighbourhood.

Method: a working set ``S`` with every other free vertex at exactly zero.

1. On ``S`` the objective is smooth and strictly convex (each ``||U_i||`` is
   differentiable away from 0), so a damped Newton method with an Armijo
   line search minimises it. The Newton systems, with the Hessian
   ``2 Q_SS (x) I + diag(lw_i / ||U_i|| (I - n_i n_i^T))``, are solved by
   conjugate gradients preconditioned with ``(2 Q_SS + diag(lw_i / ||U_i||))
   (x) I``: one scalar sparse LU serves all coordinates and all Newton steps
   on the same working set. While vertices may still enter, the working set
   is minimised only loosely.
2. A vertex of ``S`` leaves when setting it to zero is its block-coordinate
   optimum (``||h_i|| <= lw_i``, with ``h_i`` the gradient from the others):
   a descent step, taken one vertex at a time.
3. A zero vertex that violates ``||g_i|| <= lw_i`` enters with the
   block soft-thresholding step ``-(||g_i|| - lw_i) / (2 Q_ii) g_i / ||g_i||``.
4. Stop when the certificate holds to ``tol``. The zeros are exact because
   they were never computed.

Warm start: the previous working set and values, when the constraint set is
unchanged. Cold start: the caller's guess of ``S`` (the support of the scalar
field of the handle displacement norms is a good one).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from lqh.core.energy import floor_gamma
from lqh.solvers.kernels import K
from lqh.solvers.base import SymbolicCholesky, factor_spd, splu_spd
from lqh.solvers.group_smooth import GroupLargeSettings, smooth_start
from lqh.solvers.interior import grow
from lqh.solvers._kernels_np import gather, positions
from lqh.solvers.local import principal_submatrix, posmap

__all__ = ["GroupOutcome", "GroupSolver", "group_floor", "group_kkt_residual", "group_objective"]

#: A small row (see GroupSolver._drop) this far from stationary, relative to lam w_i, gets a block step.
SMALL_ROW_VIOLATION = 1e-2
#: Newton steps without halving the largest relative gradient before block steps break a stall.
STALL_STEPS = 8
#: ... or without lowering it by 1% (a factor FLAT) over FLAT_STEPS steps: a rotation of a 22.7k-vertex
#: region on icosphere(7) sat at 3.17e-3 for six direct steps before the halving test saw it
FLAT, FLAT_STEPS = 0.99, 3
#: The smoothed start's settings (:class:`lqh.solvers.group_smooth.GroupLargeSettings`).
LARGE = GroupLargeSettings()
#: Working sets of at least this many vertices take direct Newton steps (GroupSolver.block_min).
BLOCK_MIN = 2000


@dataclass
class GroupOutcome:
    U: np.ndarray          # (n, D) displacement, handles included, exact zeros elsewhere
    support: np.ndarray    # free vertices with U_i != 0 (sorted)
    kkt: float             # whole-mesh relative KKT residual
    objective: float
    iterations: int        # Newton steps
    factorizations: int
    status: str            # "solved" or "inaccurate"
    message: str = ""
    floor: float = 0.0     # the residual's rounding floor, max_i f_i / (lam w_i) (docs/method.md §3)
    beyond: float = None   # the residual beyond that floor (the certificate's measure)
    by_floor: bool = False # kkt is above tol and the floor made the certificate pass


def _row_norms(X):
    return np.sqrt(np.einsum("ij,ij->i", X, X))


def group_violation(G, X, lw):
    """Per-vertex relative KKT violation of the group problem (rows of G, X, lw)."""
    nx = _row_norms(X)
    nz = nx > 0
    r = np.empty(len(X))
    r[nz] = _row_norms(G[nz] + (lw[nz] / nx[nz])[:, None] * X[nz]) / lw[nz]
    r[~nz] = np.maximum(_row_norms(G[~nz]) - lw[~nz], 0.0) / lw[~nz]
    return r


def group_floor(absQ, gamma, rows, U, lw):
    """Per row of ``rows``, the rounding floor of the group violation over ``lw``: ``gamma_i ||(|2Q| |U|)_i|| / lw_i``.

    The scalar floor of docs/method.md §3 per coordinate (``absQ = |Q|``, ``gamma``
    :func:`lqh.core.energy.floor_gamma`); the error of the row's gradient vector is at most the norm
    of its coordinates' bounds."""
    F = 2.0 * (absQ[rows] @ np.abs(U))
    return gamma[rows] * _row_norms(F) / lw


def group_kkt_residual(Q, w, lam, U, free):
    """Relative KKT residual of the whole-mesh group problem (max over ``free``)."""
    if len(free) == 0:
        return 0.0
    G = 2.0 * (Q @ U)[free]
    return float(group_violation(G, U[free], lam * w[free]).max())


def group_objective(Q, w, lam, U):
    """``sum_k U_k^T Q U_k + lam sum_i w_i ||U_i||`` over the whole mesh."""
    return float(np.einsum("ij,ij->", U, Q @ U) + lam * np.dot(w, _row_norms(U)))


def _span(P):
    """An orthonormal basis ``(D, r)`` of the span of ``P``'s rows when its rank ``r`` is below ``D``
    (singular values below 1e-12 of the largest count as zero), else None.

    The problem is invariant under a rotation of the coordinates (``U -> U R``), so in a basis whose
    first ``r`` axes span the handle displacements the other coordinates of the optimum are zero:
    the solve needs only ``r`` columns (docs/method.md §5, "Group lasso")."""
    if P.size == 0 or P.shape[1] < 2:
        return None
    _, sv, Vt = np.linalg.svd(P, full_matrices=False)
    r = int(np.count_nonzero(sv > 1e-12 * sv[0])) if sv[0] > 0 else 0
    return Vt[:r].T.copy() if 0 < r < P.shape[1] else None


def _hessian(QSS, c, Nrm):
    """``2 Q_SS (x) I + blockdiag(c_i (I - n_i n_i^T))`` as CSR, vertex-major ordering."""
    k, D = Nrm.shape
    blocks = c[:, None, None] * (np.eye(D)[None] - Nrm[:, :, None] * Nrm[:, None, :])
    r = (np.arange(k)[:, None, None] * D + np.arange(D)[None, :, None]).repeat(D, axis=2)
    cc = (np.arange(k)[:, None, None] * D + np.arange(D)[None, None, :]).repeat(D, axis=1)
    return sp.kron(2.0 * QSS, sp.identity(D), format="csr") + sp.csr_matrix(
        (blocks.ravel(), (r.ravel(), cc.ravel())), shape=(k * D, k * D))


def _pcg(A, M, b, x, rtol, maxiter):
    """Preconditioned conjugate gradients (scipy's ``cg``) for SPD ``A`` from ``x``: the solution once
    ``||b - A x|| <= rtol ||b||``, or None when ``maxiter`` steps do not get there or CG breaks down."""
    n = len(b)
    d, info = sla.cg(sla.LinearOperator((n, n), matvec=A, dtype=np.float64), b, x0=x, rtol=rtol, atol=0.0,
                     maxiter=maxiter, M=sla.LinearOperator((n, n), matvec=M, dtype=np.float64))
    return d if info == 0 else None


def _blocks(Q, S, C, P, pm):
    """``(Q_SS, Q_SC P)`` for sorted ``S``, by gathering rows: O(|S| and their entries), where
    scipy's fancy indexing of the whole-mesh matrix fills a column map over all n vertices at
    every call, and a rotation drag calls this whenever its working set changes. ``Q_SS`` is
    CSR in S's numbering."""
    QSS, _ = principal_submatrix(Q, S, pm)
    r, c, v = gather(Q.indptr, Q.indices, Q.data, S)
    order = np.argsort(C, kind="stable")
    pos = positions(C[order], c)
    hit = pos >= 0
    B = np.zeros((len(S), P.shape[1]))
    np.add.at(B, r[hit], v[hit, None] * P[order[pos[hit]]])
    return QSS, B


class GroupSolver:
    """Exact solver of the group problem on one energy; warm-started per instance.

    Parameters
    ----------
    Q : (n,n) CSR symmetric PSD, w : (n,) positive weights on free vertices.
    max_newton : Newton-step budget per solve.
    """

    def __init__(self, Q, w, max_newton=200):
        self.Q = sp.csr_matrix(Q)
        self.w = np.asarray(w, dtype=np.float64)
        self.max_newton = max_newton
        self._diag = self.Q.diagonal()
        self._absQ = abs(self.Q)                 # the certificate's rounding floor (group_floor)
        self._gamma = floor_gamma(self.Q)
        self._pm = posmap(self.Q.shape[0])   # scratch of the set kernels, this solver's own
        self.should_stop = None      # optional callable: True means stop (raises lqh.errors.Cancelled)
        self._warm = None            # (key, S, X)
        # Newton steps by CG preconditioned with a scalar (Kronecker) factor, kept while
        # the working set stays (see _newton_step_scalar)
        self._scalar_factor = None   # (working set, factor of 2 Q_SS + diag(lw / ||x||))
        self.precond_maxiter = 300
        self.cholesky_preconditioner = True   # False: SuperLU
        # while vertices may still enter, minimise on the working set only to this relative
        # gradient; then to tol (saves 3-5 of 13-18 Newton steps per rotation drag step)
        self.loose_tol = 1e-2
        # inexact Newton: CG to this times the relative gradient (clipped to [1e-11, 1e-2])
        self.forcing = 1e-3
        # a cold solve whose guess is large starts from the smoothed problem (None: never)
        self.large = LARGE
        # Newton steps on working sets of this many vertices and more factor the block Hessian
        # (CHOLMOD) instead of running CG: there the rim's rows cost CG hundreds of iterations
        self.block_min = BLOCK_MIN

    # -- neighbourhoods -------------------------------------------------
    def _neighbours(self, idx):
        # idx and one ring of Q's pattern (which holds the diagonal), sorted
        return K.dilate(self.Q.indptr, self.Q.indices, np.unique(idx).astype(np.int64), 1, self._pm)

    def solve(self, C, P, lam, is_free, tol=1e-6, guess=None, key=None, canonical=False):
        """Solve with ``U[C] = P``; ``is_free`` (n,) bool marks the unknowns.

        ``guess`` : optional indices of a first working set (cold start).
        ``key`` : identity of the constraint set; equal keys warm-start.
        ``canonical`` : converge to the floating-point floor, round to 9
            significant digits and finish with fresh factorisations, so the
            bits do not depend on the path (warm starts, reused factors), unless
            two paths round a value differently (rare: their difference is
            ~1e-15 relative against a 1e-9 rounding step).
        Returns :class:`GroupOutcome`.
        """
        try:
            return self._solve(C, P, lam, is_free, tol, guess, key, canonical)
        except (ArithmeticError, RuntimeError, ValueError, MemoryError, np.linalg.LinAlgError) as exc:
            # a singular Newton or support system (SuperLU "Factor is exactly singular"), a failed
            # factorisation: report it as a status, never a traceback or a half-updated field
            self._warm = None
            self._scalar_factor = None
            C = np.asarray(C, dtype=np.int64)
            P = np.asarray(P, dtype=np.float64)
            U = np.zeros((self.Q.shape[0], P.shape[1]))
            U[C] = P
            msg = str(exc).splitlines()[0][:200] if str(exc) else ""
            free = np.flatnonzero(is_free)
            return GroupOutcome(U=U, support=np.zeros(0, dtype=np.int64),
                                kkt=group_kkt_residual(self.Q, self.w, float(lam), U, free),
                                objective=group_objective(self.Q, self.w, float(lam), U), iterations=0,
                                factorizations=0, status="failed",
                                message=f"group solver raised {type(exc).__name__}: {msg}")

    def _solve(self, C, P, lam, is_free, tol, guess, key, canonical):
        Q, n = self.Q, self.Q.shape[0]
        C = np.asarray(C, dtype=np.int64)
        P = np.asarray(P, dtype=np.float64)
        D = P.shape[1]
        lam = float(lam)
        # the problem in the span of the handle displacements (a rotation about one axis: a plane)
        basis = _span(P)
        P_full, P = P, (P if basis is None else P @ basis)
        if self._warm is not None and self._warm[0] == key and self._warm[2].shape[1] == D:
            S, X = self._warm[1], self._warm[2].copy()
            X = X if basis is None else X @ basis
        else:
            S = np.zeros(0, dtype=np.int64) if guess is None else np.asarray(guess, dtype=np.int64)
            S = np.unique(S[is_free[S]])
            X = None
        iters = facts = 0
        message = ""
        if self.large is not None and len(S) >= (self.large.min_guess if X is None else self.large.warm_min):
            # a large region: start from the smoothed problem on a window (lqh.solvers.group_smooth),
            # from the last optimum when there is one
            S, X, it, fa = self._smooth_start(S, C, P, lam, is_free, X)
            iters += it
            facts += fa
        if X is None:                           # cold: unregularised values on the guess
            X = self._unregularised(S, C, P)
            facts += 1
        S, X, it, fa = self._working_set(S, X, C, P, lam, is_free, tol, self.max_newton - iters)
        iters += it
        facts += fa
        if canonical and len(S):
            # converge to the floating-point floor, round to 9 digits (paths that differ in the last bits
            # round alike), and converge again with fresh factorisations: a path-independent result
            X, S, it, fa = self._minimise_on(S, X, C, P, lam, 1e-14)
            mag = 10.0 ** (np.floor(np.log10(np.abs(X) + 1e-300)) - 8)
            X0 = np.round(X / mag) * mag
            X, S, it2, fa2 = self._minimise_on(S, X0, C, P, lam, 1e-14, reuse=False)
            iters += it + it2
            facts += fa + fa2
        X = X if basis is None else X @ basis.T
        U = np.zeros((n, D))
        U[C] = P_full
        U[S] = X
        kkt, floor, beyond = self._certificate(U, S, C, lam, is_free)
        self._warm = (key, S, X)
        obj = group_objective(Q, self.w, lam, U) if n <= 50_000 else self._local_objective(U, S, C, lam)
        if kkt <= tol or beyond <= tol:
            status = "solved"
        else:
            status = "inaccurate"
            message = (f"group solver stopped at KKT {kkt:.1e} (tol {tol:.0e}) after {iters} Newton steps"
                       if iters >= self.max_newton else f"KKT residual {kkt:.1e} above tol {tol:.0e}")
            message += f", {beyond:.1e} beyond its rounding floor"
        return GroupOutcome(U=U, support=S.copy(), kkt=kkt, objective=obj, iterations=iters,
                            factorizations=facts, status=status, message=message, floor=floor, beyond=beyond,
                            by_floor=kkt > tol and beyond <= tol)

    def _working_set(self, S, X, C, P, lam, is_free, tol, budget):
        """The working-set method from values ``X`` on ``S``: minimise on ``S``, let violating zero
        vertices enter, repeat, until none enters after a minimisation to ``tol`` or ``budget`` Newton
        steps have run. Returns ``(S, X, Newton steps, factorisations)``."""
        Q = self.Q
        iters = facts = 0
        loose = self.loose_tol > tol
        while True:
            # Minimise loosely while vertices may still enter (their test needs no exact
            # optimum on S), then to tol, then test again
            X, S, it, fa = self._minimise_on(S, X, C, P, lam, self.loose_tol if loose else tol,
                                             max_newton=budget - iters)
            iters += it
            facts += fa
            # zero-set check on the neighbourhood of S and C
            T = np.concatenate([S, C])
            N = self._neighbours(T)
            N = N[is_free[N]]
            G = 2.0 * (Q[N][:, T] @ np.vstack([X, P]))
            inS = np.isin(N, S, assume_unique=True)
            lwN = lam * self.w[N]
            gn = _row_norms(G)
            enter = ~inS & (gn > lwN * (1.0 + 0.1 * tol))
            if iters >= budget:
                return S, X, iters, facts
            if not enter.any():
                if loose:
                    loose = False
                    continue
                return S, X, iters, facts
            loose = self.loose_tol > tol
            new = N[enter]
            step = -((gn[enter] - lwN[enter]) / (2.0 * self._diag[new]) / gn[enter])[:, None] * G[enter]
            order = np.argsort(np.concatenate([S, new]))
            S = np.concatenate([S, new])[order]
            X = np.vstack([X, step])[order]

    def _smooth_start(self, S, C, P, lam, is_free, X=None):
        """``(S, X, Newton steps, factorisations)`` from :func:`lqh.solvers.group_smooth.smooth_start` on the
        guess ``S`` grown to ``window_size`` times its size, warm from values ``X`` on ``S`` when given;
        ``(S, X, 0, 0)`` when it finds nothing or a factorisation fails (the caller then starts from ``X``,
        or from the unregularised values on ``S``)."""
        scale = float(_row_norms(P).max()) if len(P) else 0.0
        if not scale > 0:                        # nothing moves: nothing to smooth
            return S, X, 0, 0
        W = grow(self.Q, S, self.large.window_size * len(S), 0, self._pm, allowed=is_free)
        QWW, B = _blocks(self.Q, W, C, P, self._pm)
        X0 = None
        if X is not None:
            X0 = np.zeros((len(W), P.shape[1]))
            X0[np.searchsorted(W, S)] = X
        try:
            out = smooth_start(QWW, B, lam * self.w[W], scale, self.large, X0)
        except ArithmeticError:
            return S, X, 0, 0
        if len(out.support) == 0:
            return S, X, out.newton, out.factorizations
        return W[out.support], out.X, out.newton, out.factorizations

    def _local_objective(self, U, S, C, lam):
        T = np.concatenate([S, C])
        N = self._neighbours(T)
        QU = self.Q[N][:, T] @ U[T]
        return float(np.einsum("ij,ij->", U[N], QU) + lam * np.dot(self.w[S], _row_norms(U[S])))

    def _certificate(self, U, S, C, lam, is_free):
        """``(kkt, floor, beyond)`` of the whole mesh: the classic residual, its rounding floor and
        the residual beyond that floor (docs/method.md §3), computed where ``2 Q U`` can be non-zero."""
        T = np.concatenate([S, C])
        N = self._neighbours(T)
        N = N[is_free[N]]
        if len(N) == 0:
            return 0.0, 0.0, 0.0
        lw = lam * self.w[N]
        G = 2.0 * (self.Q[N][:, T] @ U[T])
        viol = group_violation(G, U[N], lw)
        f = group_floor(self._absQ, self._gamma, N, U, lw)
        return float(viol.max()), float(f.max()), float(np.maximum(viol - f, 0.0).max())

    # -- the smooth problem on a fixed working set ----------------------
    def _unregularised(self, S, C, P):
        if len(S) == 0:
            return np.zeros((0, P.shape[1]))
        QSS, B = _blocks(self.Q, S, C, P, self._pm)
        return splu_spd(QSS).solve(-B)

    def _minimise_on(self, S, X, C, P, lam, tol, reuse=True, max_newton=None):
        """Damped Newton on ``S``, dropping vertices whose block optimum is zero, for at most
        ``max_newton`` (default ``self.max_newton``) steps.

        A stall (the largest relative gradient not halved in :data:`STALL_STEPS`
        steps, or flat over :data:`FLAT_STEPS`, or no descent) gets block steps (:meth:`_unstall`); a second one
        leaves the rows off stationarity to block steps for the rest of the run.
        """
        iters = facts = 0
        max_newton = self.max_newton if max_newton is None else max_newton
        D = P.shape[1]
        blocks = None                            # (S, Q_SS, Q_SC P), kept while S stays
        hist = []                                # the largest relative gradient after each Newton step
        unstalled_at = np.inf                    # the relative gradient when block steps last broke a stall
        frozen = None                            # vertices Newton no longer moves (see below)
        stalls = 0
        while len(S):
            if self.should_stop is not None and self.should_stop():
                from lqh.errors import Cancelled
                raise Cancelled("the solve was superseded by a newer request")
            if blocks is None or not np.array_equal(blocks[0], S):
                # (S, Q_SS, Q_SC P, |Q_SS|, |Q_SC| |P|): the last two for the rows' rounding floor
                blocks = (S, *_blocks(self.Q, S, C, P, self._pm), *_blocks(self._absQ, S, C, np.abs(P), self._pm))
            QSS, B = blocks[1], blocks[2]
            lw = lam * self.w[S]
            dq = self._diag[S]
            X, keep = self._drop(QSS, B, X, lw, dq)
            keep &= _row_norms(X) > 0
            if not keep.all():
                S, X = S[keep], X[keep]
                continue                         # re-extract the smaller system
            nx = _row_norms(X)
            QX = QSS @ X + B
            grad = 2.0 * QX + (lw / nx)[:, None] * X
            rows = _row_norms(grad) / lw
            grel = float(rows.max())
            if grel <= 0.5 * tol or iters >= max_newton:
                break
            # at the rounding floor (docs/method.md §3): further steps only move the rounding
            floor = self._gamma[S] * _row_norms(2.0 * (blocks[3] @ np.abs(X) + blocks[4])) / lw
            if float((rows - floor).max()) <= 0.5 * tol:
                break
            hist.append(grel)
            if (len(hist) > STALL_STEPS and grel > 0.5 * hist[-1 - STALL_STEPS]) or (
                    len(hist) >= FLAT_STEPS and grel > FLAT * hist[-FLAT_STEPS]):
                # Newton stalls: rim rows with tiny norms, coupled, go round a cycle the
                # objective cannot see (a horse rotation with a 2.5k support did for 200 steps
                # at KKT 2.0); block steps break it
                X = self._unstall(QSS, B, X, lw, dq, rows, tol)
                stalls += 1
                if stalls >= 2:
                    # stalled again: the inexact Newton steps keep undoing the block steps on
                    # those rows (CG's residual test is dominated by the large rows). From now on
                    # Newton leaves them alone and they move by block steps only: each of the two
                    # lowers the objective, so the alternation converges (without this, in the
                    # horse drag above at lam 2200, a 6-row cluster held KKT 5.8 for 200 steps)
                    bad = S[rows > 0.5 * tol]
                    frozen = bad if frozen is None else np.union1d(frozen, bad)
                hist = []
                continue
            Nrm = X / nx[:, None]
            k = len(S)
            if k >= self.block_min:
                # a large working set: a direct step (always a fresh factorisation, so canonical too)
                step, fresh = self._newton_step_block(QSS, lw / nx, Nrm, grad.ravel()), 1
            elif reuse:
                # inexact Newton: far from the optimum a rough direction does (forcing term
                # 1e-3 x the relative gradient, between 1e-11 and 1e-2); near it, full accuracy
                rtol = min(max(self.forcing * grel, 1e-11), 1e-2)
                step, fresh = self._newton_step_scalar(S, QSS, lw / nx, Nrm, grad.ravel(), rtol)
            else:
                step, fresh = self._newton_step_fresh(QSS, lw / nx, Nrm, grad.ravel())
            step = step.reshape(k, D)
            facts += fresh
            iters += 1
            fm = None
            if frozen is not None:
                fm = np.isin(S, frozen)
                step[fm] = 0.0
            X_new = self._line_search(QSS, B, X, step, grad, lw)
            if fm is not None and X_new is not X:
                X_new, _ = self._drop(QSS, B, X_new, lw, dq, force=fm & (rows > 0.5 * tol))
            if X_new is X:
                if grel >= 0.5 * unstalled_at:
                    break                        # no descent left: at the floating-point floor
                X_new = self._unstall(QSS, B, X, lw, dq, rows, tol)   # or a stall: block steps
                unstalled_at = grel
            X = X_new
        return X, S, iters, facts

    @staticmethod
    def _newton_step_fresh(QSS, c, Nrm, g):
        """``H d = -g`` by a fresh sparse LU of the block Hessian: the canonical finish, whose
        bits must not depend on factorisations kept from earlier steps. Returns ``(d, 1)``."""
        return splu_spd(_hessian(QSS, c, Nrm)).solve(-g), 1

    def _newton_step_scalar(self, S, QSS, c, Nrm, g, rtol=1e-11):
        """CG on ``H d = -g`` preconditioned by ``(2 Q_SS + diag(c)) (x) I``: one scalar LU, D right-hand sides.

        ``H = 2 Q_SS (x) I + blockdiag(c_i (I - n_i n_i^T))`` with ``c_i = lw_i / ||x_i||``,
        applied without being formed. The preconditioner drops the ``- c_i n_i n_i^T`` part,
        so it is a Kronecker product whose one |S|-sized factorisation serves all D
        coordinates (a block LU of ``H`` would factor 3|S| unknowns with 9x the entries:
        README, "The group solver"); it is kept while the working set stays. When CG does
        not converge, a block LU. Returns ``(d, factorisations)``.
        """
        k, D = Nrm.shape
        Qk = (QSS.indptr, QSS.indices, QSS.data)
        Nrm = np.ascontiguousarray(Nrm)

        def hess(v):
            return K.group_hessian(*Qk, v.reshape(k, D), c, Nrm).ravel()
        fresh = 0
        cached = self._scalar_factor
        if cached is None or not np.array_equal(cached[0], S):
            # a fresh factor: the last one restricted to the shared vertices (a diagonal for
            # the new ones) would cost more CG steps than the factorisation saves (README, "The
            # group solver"). A Cholesky factor: it serves tens of preconditioner solves (66 a
            # factor in a rotation drag), so its faster solves pay for its dearer build
            self._scalar_factor = (S.copy(), factor_spd(2.0 * QSS + sp.diags(c), self.cholesky_preconditioner))
            fresh = 1
        lu = self._scalar_factor[1]

        def apply(v):
            return lu.solve(np.ascontiguousarray(v.reshape(k, D))).ravel()
        d = _pcg(hess, apply, -g, apply(-g), rtol, self.precond_maxiter)
        if d is not None:
            return d, fresh
        return splu_spd(_hessian(QSS, c, Nrm)).solve(-g), fresh + 1

    @staticmethod
    def _newton_step_block(QSS, c, Nrm, g):
        """``H d = -g`` by a Cholesky factor of the block Hessian (CHOLMOD when installed)."""
        H = _hessian(QSS, c, Nrm).tocsr()
        H.sort_indices()
        try:
            F = SymbolicCholesky(H)
        except ArithmeticError:                  # not positive definite to CHOLMOD: SuperLU judges
            F = splu_spd(H)
        # one step of iterative refinement: the rim's curvature lw / ||x|| makes H ill-conditioned,
        # and without it the Newton steps stall at the solve's error (1e-6 on a 35k-vertex rotation)
        d = F.solve(-g)
        return d + F.solve(-g - H @ d)

    @staticmethod
    def _f(QSS, B, X, lw, QX=None, nx=None):
        """The objective on S; ``QX = QSS @ X`` and ``nx`` (row norms of X) when the caller has them."""
        QX = QSS @ X if QX is None else QX
        nx = _row_norms(X) if nx is None else nx
        return float(np.einsum("ij,ij->", X, QX + 2.0 * B) + np.dot(lw, nx))

    def _line_search(self, QSS, B, X, step, grad, lw):
        """Armijo backtracking on the objective; near the optimum, on the gradient.

        Close to the solution the objective's change drops below its rounding
        error before the KKT residual reaches ``tol``; a full Newton step that
        lowers the largest relative gradient is then taken as progress.
        Returns ``X`` itself when no step helps.
        """
        QX = QSS @ X
        nx = _row_norms(X)
        f0 = self._f(QSS, B, X, lw, QX, nx)
        slope = float(np.einsum("ij,ij->", grad, step))
        # the change f(X + t step) - f(X), computed as a sum of differences: the rows near the
        # rim (norms ~1e-7 of the core's) change f far below its rounding error, so comparing
        # two values of f cannot see their progress (a horse rotation stalled at KKT 0.4 so)
        QD = QSS @ step
        a2 = float(np.einsum("ij,ij->", step, QD))
        b1 = float(np.einsum("ij,ij->", QX + B, step)) * 2.0
        xd = np.einsum("ij,ij->i", X, step)
        dd = np.einsum("ij,ij->i", step, step)
        t = 1.0
        for _ in range(40):
            Xt = X + t * step
            nt = _row_norms(Xt)
            den = nt + nx
            dnorm = np.divide(2.0 * t * xd + t * t * dd, den, out=np.zeros_like(den), where=den > 0)
            df = t * t * a2 + t * b1 + float(np.dot(lw, dnorm))
            if df <= 1e-4 * t * slope and df < 0:
                return Xt
            if t == 1.0 and abs(df) <= 1e-12 * abs(f0) and np.all(nt > 0):
                if self._grad_rel(QSS, B, Xt, lw) < (_row_norms(grad) / lw).max():
                    return Xt
            t *= 0.5
        return X

    def _unstall(self, QSS, B, X, lw, dq, rows, tol):
        """Three sweeps of exact block steps on the rows off stationarity (``rows``: their
        relative gradients).

        Each step lowers the objective (an exact minimisation over one vertex),
        so a cycle of Newton steps is broken; rows whose optimum is 0 are left
        at 0 for the caller's drop test.
        """
        for _ in range(3):
            X, keep = self._drop(QSS, B, X, lw, dq, force=rows > 0.5 * tol)
            nx = _row_norms(X)
            if not keep.all() or not np.all(nx > 0):
                break
            rows = self._grad_rows(QSS, B, X, lw)
        return X

    @staticmethod
    def _grad_rows(QSS, B, X, lw):
        """Each row's relative gradient ``||2 (Q X + B)_i + lw_i x_i / ||x_i|| || / lw_i`` (no zero rows)."""
        g = 2.0 * (QSS @ X + B) + (lw / _row_norms(X))[:, None] * X
        return _row_norms(g) / lw

    @staticmethod
    def _grad_rel(QSS, B, X, lw):
        return float(GroupSolver._grad_rows(QSS, B, X, lw).max())

    @staticmethod
    def _drop(QSS, B, X, lw, dq, force=None):
        """Exact block-coordinate steps on the vertices Newton cannot move well, one at a time.

        * ``||h_i|| <= lw_i`` (``h_i`` the gradient from the other vertices):
          0 is the vertex's block optimum, so it leaves the working set.
        * A small value (``||x_i|| < lw_i / (2 Q_ii)``, where the norm's
          curvature ``lw_i / ||x_i||`` swamps the quadratic's) pointing the
          wrong way (more than ~18 degrees off ``-h_i``) or far from
          stationary (relative gradient above :data:`SMALL_ROW_VIOLATION`):
          Newton can neither turn it nor pass it through 0, nor scale it
          (found on a blob rotation, where a damped Newton stalled at KKT
          7e-2 with such rows), so it jumps to its block optimum
          ``-(||h_i|| - lw_i) / (2 Q_ii) h_i / ||h_i||``.
        * Rows marked by ``force`` (:meth:`_unstall`).

        Every step is an exact minimisation over one vertex, so the objective
        never increases. Returns ``(X, keep)``.
        """
        H = 2.0 * (QSS @ X + B) - 2.0 * dq[:, None] * X     # gradient from the other vertices
        hn, xn = _row_norms(H), _row_norms(X)
        cos = -np.einsum("ij,ij->i", H, X) / np.maximum(hn * xn, 1e-300)
        rowg = _row_norms(H + (2.0 * dq + lw / np.maximum(xn, 1e-300))[:, None] * X) / lw
        small = xn < lw / (2.0 * dq)
        cand = (hn <= lw) | (small & ((cos < 0.95) | (rowg > SMALL_ROW_VIOLATION)))
        if force is not None:
            cand |= force
        cand = np.flatnonzero(cand)
        keep = np.ones(len(X), dtype=bool)
        if cand.size == 0:
            return X, keep
        X = X.copy()
        QC = QSS                                 # symmetric: row i holds column i
        cand = cand[np.argsort(hn[cand] / lw[cand])]
        for i in cand:
            hi = H[i]
            h = np.sqrt(hi @ hi)
            x = X[i]
            if h <= lw[i]:
                new = np.zeros_like(x)
            else:
                xn_i = np.sqrt(x @ x)
                gi = hi + (2.0 * dq[i] + lw[i] / max(xn_i, 1e-300)) * x
                if not (force is not None and force[i]) and (xn_i >= lw[i] / (2.0 * dq[i]) or (
                        -(hi @ x) >= 0.95 * h * xn_i and np.sqrt(gi @ gi) <= SMALL_ROW_VIOLATION * lw[i])):
                    continue                    # an earlier step fixed it
                new = -((h - lw[i]) / (2.0 * dq[i]) / h) * hi
            delta = new - x
            lo, hi_ = QC.indptr[i], QC.indptr[i + 1]
            H[QC.indices[lo:hi_]] += 2.0 * QC.data[lo:hi_, None] * delta[None, :]
            H[i] -= 2.0 * dq[i] * delta          # its own "others" gradient is unchanged
            X[i] = new
            keep[i] = h > lw[i]
        return X, keep
