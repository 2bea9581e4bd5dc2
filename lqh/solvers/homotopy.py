"""Exact homotopy for warm solves: the lasso path followed one event at a time.

Along ``theta(t) = (p0, lam0) + t (dp, dlam)`` the optimum is piecewise
linear in ``t``: on a fixed support and signs, ``x_S(t) = a + t b`` and
``g = 2 Q u`` off the support is affine too. An *event* is a support value
reaching zero (the vertex leaves) or an off-support ``|g_i|`` reaching
``lam(t) w_i`` (it enters with sign ``-sign(g_i)``). Applying each event at
its own time keeps the iterate exactly optimal all the way, so the end point
needs one solve to certify. A 2% drag of a ~2k-vertex biharmonic support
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
certified in one iteration with nothing to change).
"""
from __future__ import annotations

import numpy as np

from ._kernels_np import _gather, _positions
from .kernels import K


class _Abort(Exception):
    """The path cannot be followed one event at a time from here (too long, or a singular
    border): the batched path goes on from the last optimum reached."""


class _Grow:
    """A dense block with rows and columns appended, and columns removed by swapping in the last."""

    def __init__(self, nr, nc):
        self.buf = np.zeros((max(nr, 16), max(nc, 16)))
        self.nr, self.nc = nr, nc

    def view(self):
        return self.buf[:self.nr, :self.nc]

    def _fit(self, nr, nc):
        R, C = self.buf.shape
        if nr > R or nc > C:
            buf = np.zeros((max(nr, 2 * R), max(nc, 2 * C)))
            buf[:self.nr, :self.nc] = self.view()
            self.buf = buf

    def add_rows(self, rows):
        k = len(rows)
        self._fit(self.nr + k, self.nc)
        self.buf[self.nr:self.nr + k, :self.nc] = rows
        self.nr += k

    def add_col(self, col):
        self._fit(self.nr, self.nc + 1)
        self.buf[:self.nr, self.nc] = col
        self.nc += 1

    def remove_col(self, q):
        last = self.nc - 1
        if q != last:
            self.buf[:self.nr, q] = self.buf[:self.nr, last]
        self.nc -= 1


class ExactPath:
    """State of one exact-homotopy run (see the module docstring)."""

    #: events one warm solve may follow before it hands over to the batched path
    max_events = 600
    #: events between fresh inverses of the Schur block (against drift of the updates)
    refresh = 64
    #: support rows are watched when, at the current rate, they reach zero within this many paths left
    reach = 4.0
    #: columns computed ahead, for the next events predicted to need one (a batch of
    #: triangular solves costs ~0.18 ms a column at 2k vertices, a single one 0.32)
    prefetch = 8

    def __init__(self, bk, prob, warm, nzC):
        self.bk, self.prob = bk, prob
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
        cpos = _positions(win.W, C)
        B, nb = base.B, base.nb
        posS = _positions(B, S)                  # position in B of each S vertex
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
        bw = _positions(win.W, B)
        self.bposW[bw[bw >= 0]] = np.flatnonzero(bw >= 0)
        # border columns J (cache columns); top = r_J - K_J^T z, the Schur block's right-hand sides
        A = S[posS < 0]
        D = B[_positions(S, B) < 0]
        colA = base._columns(Q, A, True, base._column_of(A))
        colD = base._columns(Q, D, False, base._column_of(D))
        J = np.concatenate([colA, colD]).astype(np.int64)
        self.J = J.copy()
        self.nj = len(J)
        self.colpos = np.full(max(base.max_columns, base.ncol) + 1, -1, dtype=np.int64)   # column -> in J
        self.colpos[J] = np.arange(len(J))
        self.arow = np.full(len(J), -1, dtype=np.int64)   # J position -> window row of an added vertex
        self.arow[:len(A)] = _positions(win.W, A)
        self._fresh_inverse()
        # watched rows: support rows of B (with their block of Z_J), off-support rows (with
        # their rows of Q); added rows are always watched, through J
        self.wt = np.zeros(m, dtype=bool)
        self.wrows = np.zeros(0, dtype=np.int64)
        self.ZW = _Grow(0, self.nj)
        self.ot = np.zeros(m, dtype=bool)
        self.orows = np.zeros(0, dtype=np.int64)
        self.og = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
        self.regrown = 0
        self._path_rhs()
        r, c, _ = _gather(win.Q.indptr, win.Q.indices, None, Sl)
        # off-support rows next to the support or to a non-zero constraint (g moves with p too)
        nbr = np.unique(np.concatenate([c, _gather(win.Q.indptr, win.Q.indices, None, cpos[cpos >= 0])[1]]))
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
        rc, cc, vc = _gather(Q.indptr, Q.indices, Q.data, self.C.astype(np.int64))
        pb = _positions(B, cc)
        hit = pb >= 0
        qb0 = np.bincount(pb[hit], weights=vc[hit] * self.p0[rc[hit]], minlength=nb)
        qbd = np.bincount(pb[hit], weights=vc[hit] * self.dp[rc[hit]], minlength=nb)
        rB = np.empty((nb, 2), order="F")
        rB[:, 0] = -qb0 - 0.5 * self.lam0 * self.wB * self.sB
        rB[:, 1] = -qbd - 0.5 * self.dlam * self.wB * self.sB
        self.z = base.lu.solve(rB)
        self.ktz = K.kt_times(*base._K_entries(), np.ascontiguousarray(self.z), base.ncol)
        k = self.nj
        self.rJ = np.zeros((len(self.J), 2))
        isA = self.arow[:k] >= 0
        Al = self.arow[:k][isA]
        self.rJ[:k][isA] = -self.qc[Al] - 0.5 * np.outer(self.wW[Al] * self.sW[Al], [self.lam0, self.dlam])
        self.zW = self.z[self.bposW[self.wrows]]
        self._XW = np.zeros((len(self.win.W), 2))
        self.t = 0.0
        self.events = 0
        self.new_columns = 0
        self._pending = None

    def _window_qc(self):
        """``Q_WC p`` at both ends of the path, window-local, and the constraints' window positions."""
        win = self.win
        m = len(win.W)
        cpos = _positions(win.W, self.C)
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
        from .local import _Window
        bk, old = self.bk, self.win
        keep = self.inS | self.ot | self.wt
        seeds = np.unique(np.concatenate([old.W[keep], self.nzC, [v]])).astype(np.int64)
        Q = self.Q
        W = K.dilate(Q.indptr, Q.indices, seeds, bk.margin, bk._pm)
        win = _Window(Q, W, bk._is_free, bk._wvec, bk._pm)
        m = len(W)
        pos = _positions(W, old.W)
        ok = pos >= 0

        def carry(a, fill):
            out = np.full(m, fill, dtype=a.dtype)
            out[pos[ok]] = a[ok]
            return out
        self.inS, self.sW = carry(self.inS, False), carry(self.sW, 0.0)
        self.wt, self.ot = carry(self.wt, False), carry(self.ot, False)
        self.bposW = np.full(m, -1, dtype=np.int64)
        bw = _positions(W, self.base.B)
        self.bposW[bw[bw >= 0]] = np.flatnonzero(bw >= 0)
        self.wrows, self.orows = pos[self.wrows], pos[self.orows]
        k = self.nj
        a = self.arow[:k]
        self.arow[:k] = np.where(a >= 0, pos[np.maximum(a, 0)], -1)
        self.win = bk._win = win
        self.wW = win.w
        self.qc = self._window_qc()[0]
        self.og = _gather(win.Q.indptr, win.Q.indices, win.Q.data, self.orows)
        self._XW = np.zeros((m, 2))
        self.regrown += 1

    # ----- the Schur block's inverse ------------------------------------------------
    def _fresh_inverse(self):
        J = self.J[:self.nj]
        k = self.nj
        cap = max(2 * k, 64)
        self.Hbuf = np.zeros((cap, cap))
        if k:
            try:
                self.Hbuf[:k, :k] = np.linalg.inv(self.base.M[np.ix_(J, J)])
            except np.linalg.LinAlgError:
                raise _Abort("a singular Schur block") from None
        self._since_fresh = 0

    def _add_col(self, col, rj, arow):
        """Border column ``col`` joins J, with right-hand-side row ``rj`` (r_A values, 0 for D)."""
        M = self.base.M
        k = self.nj
        J = self.J[:k]
        if k + 1 > len(self.Hbuf):
            buf = np.zeros((2 * (k + 1), 2 * (k + 1)))
            buf[:k, :k] = self.Hbuf[:k, :k]
            self.Hbuf = buf
        if k + 1 > len(self.J):
            self.J = np.concatenate([self.J, np.zeros(max(k, 16), dtype=np.int64)])
            self.rJ = np.vstack([self.rJ, np.zeros((max(k, 16), 2))])
            self.arow = np.concatenate([self.arow, np.full(max(k, 16), -1, dtype=np.int64)])
        H = self.Hbuf
        h = M[J, col]
        u = H[:k, :k] @ h
        hu = h @ u
        delta = M[col, col] - hu
        if not abs(delta) > 1e-13 * (abs(M[col, col]) + abs(hu)):
            raise _Abort("a singular border")            # (cancellation: the support system is singular)
        K.sym_rank1(H, k, u, 1.0 / delta)
        H[:k, k] = H[k, :k] = -u / delta
        H[k, k] = 1.0 / delta
        self.J[k] = col
        self.rJ[k] = rj
        self.arow[k] = arow
        self.colpos[col] = k
        self.nj = k + 1
        if self.ZW.nr:
            self.ZW.add_col(self.base.Z[self.bposW[self.wrows], col])
        else:
            self.ZW.add_col(np.zeros(0))

    def _remove_col(self, col):
        q = int(self.colpos[col])
        self.colpos[col] = -1
        k = self.nj - 1
        H = self.Hbuf
        if q != k:                                   # the last takes q's place
            last = self.J[k]
            self.J[q], self.rJ[q], self.arow[q] = last, self.rJ[k], self.arow[k]
            self.colpos[last] = q
            H[[q, k], :k + 1] = H[[k, q], :k + 1]
            H[:k + 1, [q, k]] = H[:k + 1, [k, q]]
        K.sym_rank1(H, k, H[:k, k].copy(), -1.0 / H[k, k])
        self.nj = k
        self.ZW.remove_col(q)

    # ----- watched rows --------------------------------------------------------------
    def _watch_support(self, rows):
        """Watch support rows of B (window-local; added rows are watched through J anyway)."""
        if not len(rows):
            return
        rows = rows[~self.wt[rows] & (self.bposW[rows] >= 0)]
        if not len(rows):
            return
        rows = np.unique(rows)
        self.wt[rows] = True
        bp = self.bposW[rows]
        self.wrows = np.concatenate([self.wrows, rows])
        self.ZW.add_rows(self.base.Z[np.ix_(bp, self.J[:self.nj])])
        self.zW = np.vstack([self.zW, self.z[bp]])

    def _watch_off(self, rows):
        """Watch off-support rows ``rows`` (window-local), and the support rows next to them."""
        if not len(rows):
            return
        rows = rows[~self.ot[rows]]
        if not len(rows):
            return
        rows = np.unique(rows)
        self.ot[rows] = True
        win = self.win
        r, c, v = _gather(win.Q.indptr, win.Q.indices, win.Q.data, rows)
        gr, gc, gv = self.og
        self.og = (np.concatenate([gr, r + len(self.orows)]), np.concatenate([gc, c]), np.concatenate([gv, v]))
        self.orows = np.concatenate([self.orows, rows])
        self._watch_support(c[self.inS[c]])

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
        XB = self.zW - self.ZW.view() @ Y if k else self.zW
        t, i, sg, rows, add = K.path_next(self.t, XB, Y, self.arow[:k], self.wrows, self.inS, self.sW,
                                          *self.og, self.orows, self.qc, self.wW, self.lam0, self.dlam,
                                          self.bposW, self._XW, 2 * self.prefetch)
        self._pending = (self.win.W[rows], add)
        if not t <= 1.0:
            return None
        return t, int(i), float(sg)

    def state_now(self):
        """The optimum at the current t: (support, signs, values), sorted by vertex."""
        win = self.win
        k = self.nj
        Y = self._y()
        rows = np.flatnonzero(self.inS)
        bp = self.bposW[rows]
        X = np.empty((len(rows), 2))
        inb = bp >= 0
        X[inb] = self.z[bp[inb]] - (self.base.Z[np.ix_(bp[inb], self.J[:k])] @ Y if k else 0.0)
        isA = self.arow[:k] >= 0
        XA = np.zeros((len(win.W), 2))
        XA[self.arow[:k][isA]] = Y[isA]
        X[~inb] = XA[rows[~inb]]
        return win.W[rows], self.sW[rows], X[:, 0] + self.t * X[:, 1]

    def run(self):
        """Follow the path to t = 1. Returns the support and signs there (sorted)."""
        win, base = self.win, self.base
        while True:
            ev = self._next_event()
            if ev is None:
                break
            if self.events >= self.max_events:
                raise _Abort("too many events")
            stop = self.bk.should_stop
            if stop is not None and self.events % 16 == 0 and stop():
                from ..errors import Cancelled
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
            nbr = win.Q.indices[win.Q.indptr[i]:win.Q.indptr[i + 1]].astype(np.int64)
            if sg == 0.0:                        # leaves
                self.inS[i] = False
                self.sW[i] = 0.0
                if bp >= 0:
                    self._add_col(self._column(v, False), 0.0, -1)
                else:
                    self._remove_col(base._column_of(np.array([v], dtype=np.int64))[0])
                if win.free[i] and not self.ot[i]:
                    self._watch_off(np.array([i]))
                self._watch_support(nbr[self.inS[nbr] & ~self.wt[nbr]])
            else:                                # enters
                self.inS[i] = True
                self.sW[i] = sg
                if bp >= 0:
                    col = int(base._column_of(np.array([v], dtype=np.int64))[0])
                    self._remove_col(col)
                    # its row of r_B now counts, with the new sign
                    ds = sg - self.sB[bp]
                    self.sB[bp] = sg
                    dr = -0.5 * self.wB[bp] * ds * np.array([self.lam0, self.dlam])
                    if np.any(dr != 0.0):
                        self.z += np.outer(base.Z[:, col], dr)
                        self.ktz -= np.outer(base.M[:, col], dr)
                        self.zW = self.z[self.bposW[self.wrows]]
                    if not self.wt[i]:
                        self._watch_support(np.array([i]))
                else:
                    col = self._column(v, True)
                    rj = -self.qc[i] - 0.5 * self.wW[i] * sg * np.array([self.lam0, self.dlam])
                    self._add_col(col, rj, i)
                self._watch_off(nbr[~self.inS[nbr] & win.free[nbr] & ~self.ot[nbr]])
            self._since_fresh += 1
            if self._since_fresh >= self.refresh:
                self._fresh_inverse()
                self._rewatch()
        S = win.W[self.inS]
        return S, self.sW[self.inS]
