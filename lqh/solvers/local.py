"""The exact local solver: an active-set method whose cost follows the support.

Why it can be local (method.md §2): ``(Q u)_i`` vanishes beyond two rings of
the support (one ring for ``L``), so the KKT conditions of the *whole-mesh*
problem need checking only on the support's neighbourhood. Every operation
here works on index sets of that neighbourhood; nothing touches all ``n``
vertices except a one-off set-up per mesh and constraint set.

The method is a primal-dual active set (PDAS) iteration, which is the
semismooth Newton method for the l1 problem (Griesse and Lorenz 2008):

1. Guess a support ``S`` with signs ``s``: the previous solve's when warm,
   otherwise a geodesic disk around the handles whose radius comes from the
   scaling law of method.md §2 (``r ~ (|p|/lam)^(1/4)`` biharmonic,
   ``(|p|/lam)^(1/2)`` harmonic), shrunk so that the guess under-shoots.
2. Solve the stationarity system on it exactly,
   ``Q_SS u_S = -Q_SC p - lam/2 * w_S * s``.
3. Compute ``g = 2 Q u`` on the neighbourhood. Off the support, a vertex
   with ``|g_i| > lam w_i`` enters with sign ``-sign(g_i)``. On it, a vertex
   whose sign disagrees with ``s`` flips if ``|u_i| > c lam w_i / Q_ii``
   (the semismooth Newton rule with a Jacobi-scaled step) and leaves
   otherwise.
4. Stop when nothing changes: then ``u`` meets the KKT certificate of the
   whole mesh, and the zeros are exact because they were never computed.

PDAS converges fast from a good guess but can cycle. A repeated active set,
or an iteration budget spent, switches to feature-sign search (Lee et al.
2007): exact line search from the current sign-consistent point towards the
new solution, and one violator at a time. It lowers the energy strictly at
every step and so terminates. If that too runs out of budget the backend
reports "inaccurate" and the caller falls back to whole-mesh OSQP.

Factorisations: the system matrix depends only on ``S``, so the last
factorisation is cached and reused whenever ``S`` comes round again: a
warm re-solve with an unchanged support (a handle dragged a little, or
``lam`` nudged) costs one triangular solve.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .base import Outcome, splu_spd

# Scaling-law constants, r = K (|p| / lam)^(1/k) on the unit-area mesh.
# Measured on the unit sphere (method.md §2 data: lam 4.7e4, p 0.3 gives a
# 0.185 geodesic radius biharmonic; lam 300 gives 0.038 harmonic).
_RADIUS_LAW = {"biharmonic": (3.7, 4.0), "harmonic": (1.2, 2.0)}


def _consistent_lam_factor(E, handles):
    """Factor turning the problem's lam into consistent (unit-area) units at each handle.

    The paper energy is the consistent one with ``M ~ (m_h / A) I`` near the
    handle: ``lam_consistent = lam * (A / m_h)^2`` (biharmonic) or
    ``lam * A / m_h`` (harmonic).
    """
    if E.discretization == "consistent":
        return np.ones(len(handles))
    ratio = E.area / np.maximum(E.m[handles], 1e-300)
    return ratio ** 2 if E.energy == "biharmonic" else ratio


def support_radius(E, handles, p, lam):
    """Scaling-law estimate of the support radius (mesh units) around each handle."""
    K, k = _RADIUS_LAW[E.energy]
    lam_c = lam * _consistent_lam_factor(E, handles)
    return K * (np.abs(p) / lam_c) ** (1.0 / k) * np.sqrt(E.area)


def lam_for_radius(E, handle, p, radius):
    """Inverse of :func:`support_radius`: the lam expected to give ``radius`` (mesh units)."""
    K, k = _RADIUS_LAW[E.energy]
    handles = np.atleast_1d(handle)
    lam_c = np.abs(p) * (K * np.sqrt(E.area) / radius) ** k
    return float(lam_c / _consistent_lam_factor(E, handles)[0])


class LocalBackend:
    name = "local"

    def __init__(self, max_iter=600, pdas_iter=40, flip_c=np.inf, guess_shrink=0.85):
        self.max_iter = max_iter
        self.pdas_iter = pdas_iter
        self.flip_c = flip_c
        self.guess_shrink = guess_shrink
        self._Q = None
        self._key = None
        self._warm = None
        self._base = None
        self.trace = []

    # ----- local sparse kernels ---------------------------------------------
    def _bind(self, prob):
        Q = prob.Q
        if self._Q is not Q:
            self._Q = Q
            self._indptr, self._indices, self._data = Q.indptr, Q.indices, Q.data
            self._diag = Q.diagonal()
            self._loc = np.full(Q.shape[0], -1, dtype=np.int64)
            self._key = None
            self._warm = None
            self._base = None
        if self._key != prob.key:
            self._is_free = np.zeros(Q.shape[0], dtype=bool)
            self._is_free[prob.free] = True
            self._key = prob.key
            self._base = None

    def _gather(self, idx, indptr=None, indices=None, data=None):
        """Rows ``idx`` of a CSR matrix as (row position, column, value) triples."""
        if indptr is None:
            indptr, indices, data = self._indptr, self._indices, self._data
        starts = indptr[idx]
        lens = indptr[idx + 1] - starts
        total = int(lens.sum())
        offs = np.repeat(starts - (np.cumsum(lens) - lens), lens) + np.arange(total)
        rows = np.repeat(np.arange(len(idx)), lens)
        return rows, indices[offs], (data[offs] if data is not None else None)

    def _matvec(self, idx, x):
        """``y = Q[:, idx] @ x`` as (rows, values) over its non-zero pattern (Q symmetric)."""
        r, c, v = self._gather(idx)
        rows, inv = np.unique(c, return_inverse=True)
        return rows, np.bincount(inv, weights=v * x[r], minlength=len(rows))

    def _positions(self, S, items):
        """Position of each of ``items`` in ``S`` (-1 when absent)."""
        loc = self._loc
        loc[S] = np.arange(len(S))
        pos = loc[items]
        loc[S] = -1
        return pos

    def _submatrix(self, S):
        r, c, v = self._gather(S)
        lc = self._positions(S, c)
        keep = lc >= 0
        return sp.csc_matrix((v[keep], (r[keep], lc[keep])), shape=(len(S), len(S)))

    def _factor(self, S):
        """A solver for ``Q_SS``, reusing the cached factorisation of a base set.

        When S differs from the base set B by a few vertices (added set A,
        dropped set D), ``Q_SS`` is solved through the bordered system
        ``[[Q_BB, Q_BA, E_D], [Q_AB, Q_AA, 0], [E_D^T, 0, 0]]`` by block
        elimination with the base factor: one triangular solve per changed
        vertex (cached across iterations) and a small dense Schur complement,
        instead of a new sparse factorisation. Returns (solver, refactored).
        """
        base = self._base
        if base is not None:
            if len(base.B) == len(S) and np.array_equal(base.B, S):
                return base, False
            upd = base.update(S, self)
            if upd is not None:
                return upd, False
        A = self._submatrix(S)
        self._base = _BaseFactor(S, splu_spd(A), A)
        return self._base, True

    # ----- first guess ------------------------------------------------------------
    def _guess(self, prob):
        """Geodesic disks around the handles with the scaling-law radius."""
        E, V = prob.E, prob.V
        handles = prob.C[prob.p != 0]
        if E is None or V is None or handles.size == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        pv = np.abs(prob.p[prob.p != 0])
        r = self.guess_shrink * support_radius(E, handles, pv, prob.lam)
        if not np.any(r > 0):
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        sign = np.sign(prob.p[prob.p != 0])
        # Breadth-first growth along mesh edges (1-ring pattern of L), kept
        # inside the union of Euclidean balls: a cheap geodesic disk that does
        # not jump across to parts of the surface that are close in space.
        L = E.L
        visited = {int(h) for h in handles}
        front = handles
        region = [handles]
        Lp, Li = L.indptr, L.indices
        while front.size:
            _, nb, _ = self._gather(front, Lp, Li, None)
            nb = np.unique(nb)
            nb = nb[self._is_free[nb]]
            if not nb.size:
                break
            d = np.linalg.norm(V[nb][:, None, :] - V[handles][None, :, :], axis=2) if len(handles) <= 8 else None
            if d is None:
                near = np.ones(len(nb), dtype=bool)
                # many handles: distance to the nearest handle via a KD-free bound
                from scipy.spatial import cKDTree
                dd, ii = cKDTree(V[handles]).query(V[nb])
                near = dd < r[ii]
                lab = sign[ii]
            else:
                near = (d < r[None, :]).any(axis=1)
                lab = sign[np.argmin(d / np.maximum(r, 1e-300)[None, :], axis=1)]
            new = [(int(i), lab[j]) for j, i in enumerate(nb.tolist()) if near[j] and i not in visited]
            if not new:
                break
            ids = np.array([i for i, _ in new], dtype=np.int64)
            visited.update(ids.tolist())
            region.append(ids)
            front = ids
            if len(visited) > 4_000_000:
                break
        S = np.concatenate(region[1:]) if len(region) > 1 else np.zeros(0, dtype=np.int64)
        if not S.size:
            return S, np.zeros(0)
        from scipy.spatial import cKDTree
        _, ii = cKDTree(V[handles]).query(V[S])
        s = sign[ii].astype(np.float64)
        order = np.argsort(S)
        return S[order], s[order]

    # ----- the active-set method ----------------------------------------------
    def solve(self, prob):
        self._bind(prob)
        lam, w, C, p = prob.lam, prob.w, prob.C, prob.p
        crow, cval = self._matvec(C, p)          # c = Q[:, C] p, near the handles

        def cvec(S):
            out = np.zeros(len(S))
            pos = self._positions(crow, S)
            hit = pos >= 0
            out[hit] = cval[pos[hit]]
            return out

        is_free = self._is_free
        thr = min(prob.tol, 1e-6) * 1e-3      # enter when the violation exceeds this
        if self._warm is not None and self._warm[0] == prob.key:
            S, s = self._warm[1].copy(), self._warm[2].copy()
        else:
            S, s = self._guess(prob)
        self.trace = []
        seen = set()
        safe = False
        x = np.zeros(len(S))
        x_safe = None                           # sign-consistent iterate of the safe mode
        best = (np.inf, S, s, x)
        it = nfact = 0
        kkt = None
        status, msg = "inaccurate", f"no convergence in {self.max_iter} iterations"
        while it < self.max_iter:
            it += 1
            fresh_solve = True
            if len(S):
                lu, fresh = self._factor(S)
                nfact += fresh
                fresh_solve = isinstance(lu, _BaseFactor)
                x = lu.solve(-cvec(S) - 0.5 * lam * w[S] * s)
            else:
                x = np.zeros(0)
            if safe and x_safe is not None:
                S, s, x, t = self._line_search(prob, x_safe, S, s, x, cvec)
                if t < 1.0:                     # a sign changed: re-solve on the smaller set
                    x_safe = (S, x)
                    continue
            # gradient on the neighbourhood of the support and handles
            rows, y = self._matvec(np.concatenate([S, C]), np.concatenate([x, p]))
            # the energy, up to the constant lam sum_C w |p|: u^T Q u + lam sum_S w |x|
            energy = (float(np.dot(x, y[np.searchsorted(rows, S)]) + np.dot(p, y[np.searchsorted(rows, C)]))
                      + lam * float(np.dot(w[S], np.abs(x))))
            fr = is_free[rows]
            rows, g = rows[fr], 2.0 * y[fr]
            pos = self._positions(S, rows)
            lw = lam * w[rows]
            viol = np.where(pos < 0, np.maximum(np.abs(g) - lw, 0.0) / lw, 0.0)
            wrong = np.sign(x) != s
            entering = viol > thr
            self.trace.append((len(S), int(wrong.sum()), int(entering.sum()), safe))
            if not wrong.any() and not entering.any():
                # Stationarity on the support holds up to the linear solve's
                # accuracy; measure it (this and `viol` are the whole-mesh KKT
                # residual, since g vanishes beyond this neighbourhood).
                on = pos >= 0
                stat = np.abs(g[on] + lw[on] * s[pos[on]]) / lw[on]
                kkt = float(max(stat.max(initial=0.0), viol.max(initial=0.0)))
                if kkt > 0.1 * prob.tol and not fresh_solve:
                    self._base = None          # bordered solve not accurate enough: refactor
                    continue
                status, msg = ("solved", "") if kkt <= prob.tol else (
                    "inaccurate", f"KKT residual {kkt:.1e} > tol (ill-conditioned support system)")
                break
            if energy < best[0]:
                best = (energy, S, s, x)
            if not safe:
                flip = wrong & (np.abs(x) > self.flip_c * lam * w[S] / self._diag[S])
                keep = ~wrong | flip
                S_new = np.concatenate([S[keep], rows[entering]])
                s_new = np.concatenate([np.where(flip, -s, s)[keep], -np.sign(g[entering])])
                order = np.argsort(S_new)
                S_new, s_new = S_new[order], s_new[order]
                sig = hash((S_new.tobytes(), s_new.tobytes()))
                if sig in seen or it >= self.pdas_iter:
                    safe = True                 # cycling: feature-sign search from the best point
                    S, s, x_safe = self._consistent_start(*best[1:])
                    continue
                seen.add(sig)
                S, s = S_new, s_new
            else:
                # feature-sign: x is consistent; let the worst violator in
                x_safe = (S, x.copy())
                if wrong.any():                  # cannot happen after a line search
                    S, s, x_safe = self._consistent_start(S, s, x)
                    continue
                j = int(np.argmax(viol))
                i = rows[j]
                ins = np.searchsorted(S, i)
                S = np.insert(S, ins, i)
                s = np.insert(s, ins, -np.sign(g[j]))
                x_safe = (S, np.insert(x, ins, 0.0))
        u = np.zeros(prob.n)
        u[C] = p
        if status == "solved":
            u[S] = x
            self._warm = (prob.key, S, s)
        else:
            self._warm = None
        return Outcome(u, it, status, msg, factorizations=nfact, kkt=kkt if status == "solved" else None)

    def _consistent_start(self, S, s, x):
        """Drop the wrong-signed entries: a sign-consistent point for feature-sign search."""
        ok = (np.sign(x) == s)
        S, s, x = S[ok], s[ok], x[ok]
        return S, s, (S, x)

    def _line_search(self, prob, x_safe, S, s, x_new, cvec):
        """Exact line search of the true energy from the consistent point to x_new.

        ``E(t) = f(x0 + t d) + lam sum w |x0 + t d|`` is convex and piecewise
        quadratic in ``t``; its minimum on [0, 1] is at t = 1, at a breakpoint
        (a coordinate crossing zero), or inside a piece.
        """
        S0, x0s = x_safe
        x0 = np.zeros(len(S))
        pos = self._positions(S, S0)
        x0[pos[pos >= 0]] = x0s[pos >= 0]
        d = x_new - x0
        A = self._submatrix(S)
        lamw = prob.lam * prob.w[S]
        c = cvec(S)
        # f(x) = x^T Q_SS x + 2 c^T x (the rest is constant)
        a2 = float(d @ (A @ d))
        b1 = float(2 * d @ (A @ x0 + c))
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


class _BaseFactor:
    """Sparse LU of ``Q_BB`` for a base set B, plus cached border solves."""

    max_changes = 64
    refine = 1

    def __init__(self, B, lu, A):
        self.B, self.lu, self.A = B, lu, A
        self.cols = {}            # vertex -> Q_BB^-1 K column (K = Q_Bv or e_v)

    def solve(self, rhs):
        # one step of iterative refinement: the biharmonic support systems of
        # irregular meshes are ill-conditioned enough to need it for 1e-6 KKT
        x = self.lu.solve(rhs)
        for _ in range(self.refine):
            x += self.lu.solve(rhs - self.A @ x)
        return x

    def _column(self, v, kind, owner):
        key = (v, kind)
        z = self.cols.get(key)
        if z is None:
            if kind == "add":
                r, c, val = owner._gather(np.array([v]))
                pos = owner._positions(self.B, c)
                k = np.zeros(len(self.B))
                hit = pos >= 0
                k[pos[hit]] = val[hit]
            else:
                k = np.zeros(len(self.B))
                k[np.searchsorted(self.B, v)] = 1.0
            z = (k, self.lu.solve(k))
            self.cols[key] = z
        return z

    def update(self, S, owner):
        B = self.B
        A = np.setdiff1d(S, B, assume_unique=True)
        D = np.setdiff1d(B, S, assume_unique=True)
        k = len(A) + len(D)
        if k > min(self.max_changes, max(8, len(B) // 8)):
            return None
        return _Bordered(self, S, A, D, owner)


class _Bordered:
    """Solve ``Q_SS x = r`` from a base factor by block elimination."""

    def __init__(self, base, S, A, D, owner):
        import scipy.linalg as sla
        self.base, self.S, self.A, self.D = base, S, A, D
        cols = [base._column(int(v), "add", owner) for v in A] + [base._column(int(v), "drop", owner) for v in D]
        self.K = np.column_stack([c[0] for c in cols])
        self.Z = np.column_stack([c[1] for c in cols])
        na = len(A)
        T = np.zeros((len(cols), len(cols)))
        if na:
            T[:na, :na] = owner._submatrix(A).toarray()
        self.schur = sla.lu_factor(T - self.K.T @ self.Z)
        self.posB = owner._positions(S, base.B)        # where base rows land in S (-1: dropped)
        self.posA = owner._positions(S, A)

    def solve(self, rhs):
        import scipy.linalg as sla
        keepB = self.posB >= 0
        rB = np.zeros(len(self.base.B))
        rB[keepB] = rhs[self.posB[keepB]]
        zb = self.base.lu.solve(rB)
        top = np.concatenate([rhs[self.posA], np.zeros(len(self.D))])
        y = sla.lu_solve(self.schur, top - self.K.T @ zb)
        xB = zb - self.Z @ y
        x = np.empty(len(self.S))
        x[self.posB[keepB]] = xB[keepB]
        x[self.posA] = y[:len(self.A)]
        return x
