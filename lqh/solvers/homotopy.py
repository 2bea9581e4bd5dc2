"""Exact homotopy for warm solves: the lasso path followed one event at a time (docs/method.md §5).

Along ``theta(t) = (p0, lam0) + t (dp, dlam)`` the optimum is piecewise
linear in ``t``: on a fixed support and signs, ``x_S(t) = a + t b`` and
``g = 2 Q u`` off the support is affine too. An *event* is a support value
reaching zero (the vertex leaves) or an off-support ``|g_i|`` reaching
``lam(t) w_i`` (it enters with sign ``-sign(g_i)``). Applying each event at
its own time keeps the iterate exactly optimal all the way, so the end point
needs no solve: the values the path carries there (:meth:`ExactPath.end_values`)
are certified against the whole-mesh KKT conditions as they stand
(``LocalBackend._certify_as_is``), and solved afresh only when they fall short
of ``end_margin * tol``. A 2% drag of a ~2k-vertex biharmonic support
crosses ~70-120 events, mostly on the rim, where the optimum oscillates in
sign with tiny values.

What makes an event cheap is the base factor of :class:`_Base` with its
border columns ``Z_j = Q_BB^-1 K_j`` kept: on ``S = (B - D) + A`` the
solution is ``x_B = z - Z_J y`` with ``H y = top``, ``H = M[J, J]`` the
Schur block of the border columns J, and ``z = Q_BB^-1 r_B``. Everything is
affine in ``t`` (``r`` is), so two right-hand sides carry the whole path.
An event adds or removes one border column: ``H^-1`` is kept explicitly
and bordered or downdated in ``O(|J|^2)`` (and formed afresh every 64
events), and ``x`` is needed only on the *watched* rows, which is a product
with a ``|watch| x |J|`` block of Z. No sparse triangular solve is needed,
except once per vertex that first joins the border (its column ``Z_j``,
computed with the next few predicted to follow, in one multi-column solve).

Watched are: the support's rows next to an off-support row (for ``g``
there, and they are where the support changes), rows at a sign interface
inside the support, the added vertices, and rows the current direction
takes near zero (found with a product with all of ``Z_J`` every 64
events: small values deep inside the support cross zero too, 1e-6 of the
largest on the horse's leg); off-support rows next to the support or to a
non-zero constraint. Events that fall together (on symmetric meshes,
several at one time) are caught up at the current time rather than lost
to rounding. A vertex entering at the window's edge grows the window.
Anything missed shows at the end: the certification sees it and PDAS
corrects from there (tests check that nothing is: the end point is
certified as it stands, with nothing to change).

Per event, the search is one kernel (``path_next``) after two small dense
products, and the whole state update is another (``exact_update``: the
loops of :mod:`lqh.solvers._exact_apply` compiled, or numpy's whole-array
version of them); the state lives in arrays with spare capacity, which the
window bounds.
"""
from __future__ import annotations

import numpy as np

from lqh.solvers._kernels_np import gather, positions
from lqh.solvers.kernels import K

_EMPTY = np.zeros(0, dtype=np.int64)


class PathAborted(Exception):
    """The path cannot be followed one event at a time from here (too long, or a singular
    border): the batched path goes on from the last optimum reached."""


class ExactPath:
    """State of one exact-homotopy run (see the module docstring)."""

    def __init__(self, bk, prob, warm, nzC):
        self.bk, self.prob = bk, prob
        st = bk.settings                         # the path_* settings (LocalSettings documents them)
        self.max_events, self.refresh = st.path_max_events, st.path_refresh
        self.reach, self.prefetch = st.path_reach, st.path_prefetch
        Q, base = bk._Q, bk._base
        self.Q, self.base = Q, base
        S, s, x, p0, lam0 = warm[:5]
        self.p0, self.lam0 = p0, lam0
        self.dp, self.dlam = prob.p - p0, prob.lam - lam0
        win = bk._window(S, nzC)
        self.win = win
        m = len(win.W)
        C = prob.C
        w = bk._wvec
        self.wW = win.w
        self.C, self.nzC = C, nzC
        cpos = positions(win.W, C)
        B, nb = base.B, base.nb
        posS, A, D = K.split_sets(B, S)          # position in B of each S vertex, S - B, B - S
        self.sB = np.zeros(nb)                   # the signs r_B is formed with
        self.sB[posS[posS >= 0]] = s[posS >= 0]
        self.wB = w[B]
        # window-local support state
        Sl = K.locate(win.W, win.core, S)[0]
        self.inS = np.zeros(m, dtype=bool)
        self.inS[Sl] = True
        self.sW = np.zeros(m)
        self.sW[Sl] = s
        self.bposW = np.full(m, -1, dtype=np.int64)      # window row -> position in B
        bw = positions(win.W, B)
        self.bposW[bw[bw >= 0]] = np.flatnonzero(bw >= 0)
        # border columns J (cache columns); top = r_J - K_J^T z, the Schur block's right-hand sides
        colA = base._columns(Q, A, True, base._column_of(A))
        colD = base._columns(Q, D, False, base._column_of(D))
        J = np.concatenate([colA, colD]).astype(np.int64)
        nj = len(J)
        self.cnt = np.array([nj, 0, 0, 0], dtype=np.int64)   # [nj, watched support, watched off, Q entries]
        cap = max(2 * nj, 64)
        self.J = np.zeros(cap, dtype=np.int64)
        self.J[:nj] = J
        self.rJ = np.zeros((cap, 2))
        self.arow = np.full(cap, -1, dtype=np.int64)      # J position -> window row of an added vertex
        self.arow[:len(A)] = positions(win.W, A)
        self.Hbuf = np.zeros((cap, cap))
        self.colpos = np.full(max(base.max_columns, base.ncol) + 1, -1, dtype=np.int64)   # column -> in J
        self.colpos[J] = np.arange(nj)
        self._fresh_inverse()
        # watched rows: support rows of B (with their block of Z_J), off-support rows (with
        # their rows of Q); added rows are always watched, through J
        self.wt = np.zeros(m, dtype=bool)
        self.ot = np.zeros(m, dtype=bool)
        self._buffers(m, len(win.Q.data), cap)
        self.regrown = 0
        self._path_rhs()
        r, c, _ = gather(win.Q.indptr, win.Q.indices, None, Sl)
        # off-support rows next to the support or to a non-zero constraint (g moves with p too)
        nbr = np.unique(np.concatenate([c, gather(win.Q.indptr, win.Q.indices, None, cpos[cpos >= 0])[1]]))
        self._watch_off(nbr[~self.inS[nbr] & win.free[nbr]])
        # rows at a sign interface inside the support (a sign changes only through zero, and
        # then the neighbours of that row are watched as neighbours of an off-support row)
        flip = self.inS[c] & (self.sW[c] != s[r])
        self._watch_support(Sl[r[flip]])
        self._rewatch()

    def continues(self, bk, S, s):
        """True when this path's end is where ``bk`` stands now: same base, window, support and signs."""
        return (bk._base is self.base and bk._win is self.win and np.array_equal(self.win.W[self.inS], S)
                and np.array_equal(self.sW[self.inS], s))

    # ----- state in arrays with spare capacity (updated by K.exact_update) ------------------
    @property
    def nj(self):
        return int(self.cnt[0])

    @property
    def wrows(self):
        return self.wbuf[:self.cnt[1]]

    @property
    def orows(self):
        return self.obuf[:self.cnt[2]]

    @property
    def og(self):
        n = self.cnt[3]
        return self.grb[:n], self.gcb[:n], self.gvb[:n]

    def _buffers(self, m, nnz, cap):
        """Watched-row buffers for a window of m rows and nnz entries (they never hold more)."""
        self.wbuf = np.zeros(m, dtype=np.int64)
        self.ZWb = np.zeros((m, cap))
        self.zWb = np.zeros((m, 2))
        self.obuf = np.zeros(m, dtype=np.int64)
        self.grb = np.zeros(nnz, dtype=np.int64)
        self.gcb = np.zeros(nnz, dtype=np.int64)
        self.gvb = np.zeros(nnz)

    def _room(self):
        """Capacity for one more border column."""
        cap = len(self.J)
        if self.nj + 1 <= cap:
            return
        new = 2 * cap
        k = self.nj
        self.J = np.concatenate([self.J, np.zeros(new - cap, dtype=np.int64)])
        self.rJ = np.vstack([self.rJ, np.zeros((new - cap, 2))])
        self.arow = np.concatenate([self.arow, np.full(new - cap, -1, dtype=np.int64)])
        H = np.zeros((new, new))
        H[:k, :k] = self.Hbuf[:k, :k]
        self.Hbuf = H
        ZW = np.zeros((len(self.ZWb), new))
        ZW[:, :k] = self.ZWb[:, :k]
        self.ZWb = ZW

    def _update(self, mode, i=-1, sg=0.0, col=-1, rj=(0.0, 0.0), rows=None):
        base, win = self.base, self.win
        if mode == 0:
            self._room()
        return K.exact_update(mode, i, sg, col, rj[0], rj[1], _EMPTY if rows is None else rows,
                              self.lam0, self.dlam, win.Q.indptr, win.Q.indices, win.Q.data, win.free,
                              self.inS, self.sW, self.wt, self.ot, self.bposW, self.wbuf, self.ZWb,
                              self.zWb, self.obuf, self.grb, self.gcb, self.gvb, self.J, self.rJ,
                              self.arow, self.colpos, self.Hbuf, base._Mbuf, base._Zbuf.T, self.z, self.ktz,
                              self.sB, self.wB, self.cnt)

    def restart(self, prob, warm):
        """The next path, from where this one ended (its optimum, certified), to ``prob``.

        The support, the border columns with the Schur block's inverse, and the
        watched rows carry over; only what depends on the path's two ends is
        formed again (two triangular solves for z).
        """
        S, s, x, p0, lam0 = warm[:5]
        self.prob = prob
        self.p0, self.lam0 = p0, lam0
        self.dp, self.dlam = prob.p - p0, prob.lam - lam0
        self._path_rhs()
        self._rewatch()

    def _path_rhs(self):
        """What depends on the path's ends: Q_WC p, z = Q_BB^-1 r_B, K^T z and r_J, at t = 0 and its rate."""
        base, Q = self.base, self.Q
        B, nb = base.B, base.nb
        self.qc = self._window_qc()[0]
        # r on B (its Q_BC p part from the rows of C: Q is symmetric)
        rc, cc, vc = gather(Q.indptr, Q.indices, Q.data, self.C.astype(np.int64))
        pb = positions(B, cc)
        hit = pb >= 0
        qb0 = np.bincount(pb[hit], weights=vc[hit] * self.p0[rc[hit]], minlength=nb)
        qbd = np.bincount(pb[hit], weights=vc[hit] * self.dp[rc[hit]], minlength=nb)
        rB = np.empty((nb, 2), order="F")
        rB[:, 0] = -qb0 - 0.5 * self.lam0 * self.wB * self.sB
        rB[:, 1] = -qbd - 0.5 * self.dlam * self.wB * self.sB
        self.z = np.ascontiguousarray(base.lu.solve(rB))     # (the layout the compiled update has)
        self.ktz = K.kt_times(*base._K_entries(), np.ascontiguousarray(self.z), base.ncol)
        k = self.nj
        self.rJ[:] = 0.0
        isA = self.arow[:k] >= 0
        Al = self.arow[:k][isA]
        self.rJ[:k][isA] = -self.qc[Al] - 0.5 * np.outer(self.wW[Al] * self.sW[Al], [self.lam0, self.dlam])
        nw = self.cnt[1]
        self.zWb[:nw] = self.z[self.bposW[self.wbuf[:nw]]]
        self._XW = np.zeros((len(self.win.W), 2))
        self.t = 0.0
        self.events = 0
        self.new_columns = 0
        self._pending = None

    def _window_qc(self):
        """``Q_WC p`` at both ends of the path, window-local, and the constraints' window positions."""
        win = self.win
        m = len(win.W)
        cpos = positions(win.W, self.C)
        inw = cpos >= 0
        u0, du = np.zeros(m), np.zeros(m)
        u0[cpos[inw]] = self.p0[inw]
        du[cpos[inw]] = self.dp[inw]
        return np.column_stack([win.Q @ u0, win.Q @ du]), cpos, inw

    def _regrow(self, v):
        """A new window, grown round vertex ``v`` (about to enter at the old one's edge).

        The support, the watched rows and ``v`` are its seeds, so every row
        with state keeps it; the window-local arrays are carried over.
        """
        bk, old = self.bk, self.win
        keep = self.inS | self.ot | self.wt
        win = bk._new_window(np.concatenate([old.W[keep], self.nzC, [v]]).astype(np.int64))
        W = win.W
        m = len(W)
        pos = positions(W, old.W)
        ok = pos >= 0

        def carry(a, fill):
            out = np.full(m, fill, dtype=a.dtype)
            out[pos[ok]] = a[ok]
            return out
        self.inS, self.sW = carry(self.inS, False), carry(self.sW, 0.0)
        self.wt, self.ot = carry(self.wt, False), carry(self.ot, False)
        self.bposW = np.full(m, -1, dtype=np.int64)
        bw = positions(W, self.base.B)
        self.bposW[bw[bw >= 0]] = np.flatnonzero(bw >= 0)
        nw, no = self.cnt[1], self.cnt[2]
        wrows, orows = pos[self.wbuf[:nw]], pos[self.obuf[:no]]
        ZW, zW = self.ZWb[:nw], self.zWb[:nw]
        k = self.nj
        a = self.arow[:k]
        self.arow[:k] = np.where(a >= 0, pos[np.maximum(a, 0)], -1)
        self.win = bk._win = win
        self.wW = win.w
        self.qc = self._window_qc()[0]
        self._buffers(m, len(win.Q.data), len(self.J))
        self.wbuf[:nw], self.ZWb[:nw], self.zWb[:nw] = wrows, ZW, zW
        self.obuf[:no] = orows
        gr, gc, gv = gather(win.Q.indptr, win.Q.indices, win.Q.data, orows)
        self.grb[:len(gr)], self.gcb[:len(gr)], self.gvb[:len(gr)] = gr, gc, gv
        self.cnt[3] = len(gr)
        self._XW = np.zeros((m, 2))
        self.regrown += 1

    # ----- the Schur block's inverse ------------------------------------------------
    def _fresh_inverse(self):
        J = self.J[:self.nj]
        k = self.nj
        if k:
            try:
                self.Hbuf[:k, :k] = np.linalg.inv(self.base.M[np.ix_(J, J)])
            except np.linalg.LinAlgError:
                raise PathAborted("a singular Schur block") from None
        self._since_fresh = 0

    # ----- watched rows --------------------------------------------------------------
    def _watch_support(self, rows):
        """Watch support rows of B (window-local; added rows are watched through J anyway)."""
        if len(rows):
            self._update(1, rows=np.asarray(rows, dtype=np.int64))

    def _watch_off(self, rows):
        """Watch off-support rows ``rows`` (window-local), and the support rows next to them."""
        if len(rows):
            self._update(2, rows=np.asarray(rows, dtype=np.int64))

    def _rewatch(self):
        """Also watch the support rows of B that the current direction takes near zero.

        Small values well inside the support can cross zero too (1e-6 of the
        largest on the horse's leg). One product with all of Z_J finds the rows
        whose value, at the current rate, would reach zero within ``reach``
        times the path left.
        """
        J = self.J[:self.nj]
        Y = self._y()
        X = self.z - (self.base.Z[:, J] @ Y if len(J) else 0.0)
        xt = X[:, 0] + self.t * X[:, 1]
        near = np.abs(xt) <= self.reach * (1.0 - self.t) * np.abs(X[:, 1])
        rows = np.flatnonzero(self.bposW >= 0)
        self._watch_support(rows[near[self.bposW[rows]] & self.inS[rows]])

    def _column(self, v, add):
        """The cache column of vertex ``v``, computed (with a few predicted to follow) if new."""
        base = self.base
        col = int(base._column_of(np.array([v], dtype=np.int64))[0])
        if col >= 0:
            return col
        verts = [v]
        if self._pending is not None:
            # the next events that will need a column of the same kind
            cand, kinds = self._pending
            sel = cand[kinds == add]
            sel = sel[sel != v]
            if len(sel):
                us, first = np.unique(sel, return_index=True)     # _column_of takes sorted sets
                miss = np.sort(first[base._column_of(us) < 0])     # first occurrences, in time order
                sel = sel[miss][:self.prefetch - 1]
                verts += [int(u) for u in sel]
        verts = np.array(verts, dtype=np.int64)
        n0 = base.ncol
        base._add_columns(self.Q, verts, add)
        self.new_columns += len(verts)
        if base.ncol > len(self.colpos):               # past the cache's usual size, within one path
            self.colpos = np.concatenate([self.colpos, np.full(base.ncol, -1, dtype=np.int64)])
        Kr, Kc, Kv = base._K_entries()
        sel = Kc >= n0
        new = np.zeros((len(verts), 2))
        np.add.at(new, Kc[sel] - n0, Kv[sel, None] * self.z[Kr[sel]])
        self.ktz = np.vstack([self.ktz, new])
        return int(base._column_of(np.array([v], dtype=np.int64))[0])

    # ----- the path ----------------------------------------------------------------------
    def _y(self):
        k = self.nj
        if not k:
            return np.zeros((0, 2))
        return self.Hbuf[:k, :k] @ (self.rJ[:k] - self.ktz[self.J[:k]])

    def _next_event(self):
        """The next event after t: (time, window row, new sign (0: leaves)), or None."""
        Y = self._y()
        k = self.nj
        # x = a + t b: on the watched rows of B, z - Z_J y; on the added rows, their y
        nw = self.cnt[1]
        XB = self.zWb[:nw] - self.ZWb[:nw, :k] @ Y if k else self.zWb[:nw]
        t, i, sg, rows, add = K.path_next(self.t, XB, Y, self.arow[:k], self.wrows, self.inS, self.sW,
                                          *self.og, self.orows, self.qc, self.wW, self.lam0, self.dlam,
                                          self.bposW, self._XW, 2 * self.prefetch)
        self._pending = (self.win.W[rows], add)
        if not t <= 1.0:
            return None
        return t, int(i), float(sg)

    def end_values(self):
        """The support's values at the path's end (t = 1), in the order of ``run``'s support."""
        return self._values(1.0)[2]

    def state_now(self):
        """The optimum at the current t: (support, signs, values), sorted by vertex."""
        return self._values(self.t)

    def _values(self, t):
        """(support, signs, values at t) on the current support and signs, sorted by vertex."""
        win = self.win
        k = self.nj
        Y = self._y()
        rows = np.flatnonzero(self.inS)
        bp = self.bposW[rows]
        X = np.empty((len(rows), 2))
        inb = bp >= 0
        # (all rows of Z_J y, then the support's: one column gather and a matrix product, which
        # beats a 2-D fancy index of Z)
        X[inb] = self.z[bp[inb]] - ((self.base.Z[:, self.J[:k]] @ Y)[bp[inb]] if k else 0.0)
        isA = self.arow[:k] >= 0
        XA = np.zeros((len(win.W), 2))
        XA[self.arow[:k][isA]] = Y[isA]
        X[~inb] = XA[rows[~inb]]
        return win.W[rows], self.sW[rows], X[:, 0] + t * X[:, 1]

    def run(self):
        """Follow the path to t = 1. Returns the support and signs there (sorted)."""
        win, base = self.win, self.base
        while True:
            ev = self._next_event()
            if ev is None:
                break
            if self.events >= self.max_events:
                raise PathAborted("too many events")
            stop = self.bk.should_stop
            if stop is not None and self.events % 16 == 0 and stop():
                from lqh.errors import Cancelled
                raise Cancelled("the solve was superseded by a newer request")
            t, i, sg = ev
            self.t = t
            self.events += 1
            v = int(win.W[i])
            bp = int(self.bposW[i])
            if sg != 0.0 and not win.core[i]:
                self._regrow(v)                  # enters at the window's edge: a larger window
                win = self.win
                i = int(np.searchsorted(win.W, v))
            if (sg == 0.0) == (bp >= 0):          # a border column joins: B leaving, or new entering
                col = self._column(v, sg != 0.0)
            else:
                col = int(base._column_of(np.array([v], dtype=np.int64))[0])
            rj = (0.0, 0.0)
            if sg != 0.0 and bp < 0:
                rj = (-self.qc[i, 0] - 0.5 * self.wW[i] * sg * self.lam0,
                      -self.qc[i, 1] - 0.5 * self.wW[i] * sg * self.dlam)
            if self._update(0, i, sg, col, rj):
                raise PathAborted("a singular border")    # (cancellation: the support system is singular)
            self._since_fresh += 1
            if self._since_fresh >= self.refresh:
                self._fresh_inverse()
                self._rewatch()
        S = win.W[self.inS]
        return S, self.sW[self.inS]
