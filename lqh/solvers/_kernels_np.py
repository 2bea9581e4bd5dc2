"""numpy versions of the kernels in :mod:`lqh.solvers._kernels`, with the same meaning.

Short-lived processes (the one-shot ``lqh field|deform|merge|figures``
commands) use these: loading numba and its cached kernels, once per process,
costs more than it saves over a solve or two (README, "Kernels"). They are
also the reference the compiled kernels are tested against
(tests/test_kernels.py), except the exact path's update (:func:`exact_update`):
both its versions are checked against the loops of
:mod:`lqh.solvers._exact_apply` run uncompiled.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def _row_sums(P):
    """Each row of ``P`` summed left to right from 0.0, the order of the loop
    ``acc = 0.0; for b: acc += P[a, b]`` (a BLAS product or ``np.sum`` would pair the terms
    differently and change the last bits). Overwrites ``P``."""
    if P.shape[1] == 0:
        return np.zeros(P.shape[0])
    P[:, 0] += 0.0                     # 0.0 + -0.0 is +0.0, as the loop's first step makes it
    return np.add.accumulate(P, axis=1)[:, -1]


def _first_seen(rows):
    """``rows`` without repeats, each where it first occurs (the order of a loop that marks them)."""
    if len(rows) < 2:
        return rows
    _, first = np.unique(rows, return_index=True)
    return rows[np.sort(first)]


def exact_update(mode, i, sg, col, rj0, rjd, rows, lam0, dlam,
                 Qp, Qi, Qx, free, inS, sW, wt, ot, bposW,
                 wbuf, ZWb, zWb, obuf, grb, gcb, gvb,
                 J, rJ, arow, colpos, H, M, Zt, z, ktz, sB, wB, cnt):
    """:func:`lqh.solvers._exact_apply.exact_update` in whole-array operations, with the same
    arguments, the same in-place changes and the same return value, bit for bit.

    The loop version, uncompiled, spends its time in Python loops over the
    ``O(|J|^2)`` entries of ``H``; here each of its statements becomes one
    array operation that rounds every entry as the loop does: products and
    updates entry by entry, and every sum in the loop's left-to-right order
    (:func:`_row_sums`), never a BLAS product.
    """
    nj, nwr, no, nog = int(cnt[0]), int(cnt[1]), int(cnt[2]), int(cnt[3])
    ws = np.empty(0, dtype=np.int64)
    wo = np.empty(0, dtype=np.int64)
    if mode == 1:
        ws = rows
    elif mode == 2:
        wo = rows
    else:
        bp = bposW[i]
        nbr = Qi[Qp[i]:Qp[i + 1]].astype(np.int64)
        if sg == 0.0 and bp >= 0 or sg != 0.0 and bp < 0:
            # a border column joins: bordering of H^-1
            k = nj
            h = M[:, col].take(J[:k])
            u = _row_sums(H[:k, :k] * h)
            hu = float(_row_sums((h * u)[None, :])[0])
            delta = M[col, col] - hu
            if not abs(delta) > 1e-13 * (abs(M[col, col]) + abs(hu)):
                return 1
            inv = 1.0 / delta
            H[:k, :k] += np.outer(inv * u, u)
            H[:k, k] = -u * inv
            H[k, :k] = -u * inv
            H[k, k] = inv
            J[k] = col
            if sg == 0.0:
                rJ[k, 0] = 0.0
                rJ[k, 1] = 0.0
                arow[k] = -1
            else:
                rJ[k, 0] = rj0
                rJ[k, 1] = rjd
                arow[k] = i
            colpos[col] = k
            ZWb[:nwr, k] = Zt[col].take(bposW.take(wbuf[:nwr]))
            nj = k + 1
        else:
            # a border column leaves: the last takes its place, then H^-1 is downdated
            q = colpos[col]
            colpos[col] = -1
            k = nj - 1
            if q != k:
                last = J[k]
                J[q] = last
                rJ[q, 0] = rJ[k, 0]
                rJ[q, 1] = rJ[k, 1]
                arow[q] = arow[k]
                colpos[last] = q
                tmp = H[q, :k + 1].copy()
                H[q, :k + 1] = H[k, :k + 1]
                H[k, :k + 1] = tmp
                tmp = H[:k + 1, q].copy()
                H[:k + 1, q] = H[:k + 1, k]
                H[:k + 1, k] = tmp
                ZWb[:nwr, q] = ZWb[:nwr, k]
            piv = -1.0 / H[k, k]
            hk = H[:k, k].copy()
            H[:k, :k] += np.outer(piv * hk, hk)
            nj = k
        if sg == 0.0:                       # leaves: it is now off the support
            inS[i] = False
            sW[i] = 0.0
            if free[i] and not ot[i]:
                wo = np.array([i], dtype=np.int64)
            ws = nbr[inS[nbr] & ~wt[nbr]]
        else:                               # enters
            inS[i] = True
            sW[i] = sg
            if bp >= 0:
                # its row of r_B now counts, with the new sign
                ds = sg - sB[bp]
                sB[bp] = sg
                d0 = -0.5 * wB[bp] * ds * lam0
                dd = -0.5 * wB[bp] * ds * dlam
                if d0 != 0.0 or dd != 0.0:
                    nz, nk = len(z), len(ktz)
                    zc = Zt[col, :nz]
                    z[:, 0] += zc * d0
                    z[:, 1] += zc * dd
                    mc = M[:nk, col]
                    ktz[:, 0] -= mc * d0
                    ktz[:, 1] -= mc * dd
                    zWb[:nwr] = z.take(bposW.take(wbuf[:nwr]), axis=0)
                if not wt[i]:
                    ws = np.array([i], dtype=np.int64)
            wo = nbr[~inS[nbr] & free[nbr] & ~ot[nbr]]
    # off-support rows: their Q entries, and their support neighbours join the support rows
    fresh = _first_seen(wo[~ot[wo]])
    nf = len(fresh)
    if nf:
        ot[fresh] = True
        obuf[no:no + nf] = fresh
        r, c, v = gather(Qp, Qi, Qx, fresh)
        ne = len(r)
        grb[nog:nog + ne] = no + r
        gcb[nog:nog + ne] = c
        gvb[nog:nog + ne] = v
        nog += ne
        no += nf
        ws = np.concatenate([ws, c[inS[c]]])
    new = _first_seen(ws[~wt[ws] & (bposW[ws] >= 0)])
    nn = len(new)
    if nn:
        wt[new] = True
        wbuf[nwr:nwr + nn] = new
        bp = bposW.take(new)
        ZWb[nwr:nwr + nn, :nj] = Zt[J[:nj][None, :], bp[:, None]]
        zWb[nwr:nwr + nn] = z.take(bp, axis=0)
        nwr += nn
    cnt[0], cnt[1], cnt[2], cnt[3] = nj, nwr, no, nog
    return 0


def positions(keys, items):
    """Position of each of ``items`` in the sorted array ``keys`` (-1 when absent)."""
    if len(keys) == 0:
        return np.full(len(items), -1, dtype=np.int64)
    pos = np.searchsorted(keys, items)
    pos[pos == len(keys)] = 0
    return np.where(keys[pos] == items, pos, -1).astype(np.int64)


def locate(W, core, S):
    pos = positions(W, S)
    return pos, bool(np.all(pos >= 0) and np.all(core[pos]))


def positions_sorted(keys, items):
    return positions(keys, items)


def split_sets(B, S):
    pos = positions(B, S)
    hit = pos >= 0
    present = np.zeros(len(B), dtype=bool)
    present[pos[hit]] = True
    return pos, S[~hit].astype(np.int64), B[~present].astype(np.int64)


def columns_of(keys, cols, items):
    pos = positions(keys, items)
    return np.where(pos >= 0, cols[pos] if len(keys) else -1, -1).astype(np.int64)


def select_columns(Kr, Kc, Kv, J, ncol):
    loc = np.full(ncol, -1, dtype=np.int64)
    loc[J] = np.arange(len(J))
    sel = loc[Kc] >= 0
    return Kr[sel], loc[Kc[sel]], Kv[sel]


def bordered_rhs(nb, k, pos, rhs):
    hit = pos >= 0
    rB = np.zeros(nb)
    rB[pos[hit]] = rhs[hit]
    top = np.zeros(k)
    miss = rhs[~hit]
    top[:len(miss)] = miss
    return rB, top


def sub_scatter(out, to, frm, vals, v):
    out -= np.bincount(to, weights=vals * v[frm], minlength=len(out))


def bordered_x(pos, xB, yv):
    hit = pos >= 0
    x = np.empty(len(pos))
    x[hit] = xB[pos[hit]]
    x[~hit] = yv[:int(np.count_nonzero(~hit))]
    return x


def _csr(indptr, indices, data):
    m = len(indptr) - 1
    return sp.csr_matrix((data, indices, indptr), shape=(m, m))


def matvec(indptr, indices, data, u):
    return _csr(indptr, indices, data) @ u


def evaluate(indptr, indices, data, uC, Sl, x, s, lw, w, free, thr):
    m = len(uC)
    uW = uC.copy()
    uW[Sl] = x
    y = _csr(indptr, indices, data) @ uW
    quad = float(np.dot(uW, y))
    l1 = float(np.dot(w[Sl], np.abs(x)))
    inS = np.zeros(m, dtype=bool)
    inS[Sl] = True
    off = free & ~inS
    viol = np.zeros(m)
    viol[off] = np.maximum(np.abs(2.0 * y[off]) - lw[off], 0.0) / lw[off]
    wrong = np.sign(x) != s
    return uW, y, quad, l1, viol, wrong, np.flatnonzero(viol > thr)


def path_events(indptr, indices, data, u0, u1, Sl, S, s, x, x1, W, w, free, lam, lam1, thr):
    Q = _csr(indptr, indices, data)
    m = len(u0)
    u0[Sl] = x
    u1[Sl] = x1
    g0, g1 = 2.0 * (Q @ u0), 2.0 * (Q @ u1)
    lv = np.flatnonzero(np.sign(x1) != s) if len(S) else np.zeros(0, dtype=np.int64)
    t_leave = x[lv] / (x[lv] - x1[lv])
    inS = np.zeros(m, dtype=bool)
    inS[Sl] = True
    la, lb = lam * w, lam1 * w
    off = np.flatnonzero(free & ~inS & (np.abs(g1) - lb > thr * lb))
    a, b, la, lb = g0[off], g1[off], la[off], lb[off]
    with np.errstate(divide="ignore", invalid="ignore"):
        up = (la - a) / ((b - a) - (lb - la))
        dn = (-la - a) / ((b - a) + (lb - la))
    up = np.where((up >= 0) & (up <= 1) & (b > 0), up, np.inf)
    dn = np.where((dn >= 0) & (dn <= 1) & (b < 0), dn, np.inf)
    t_enter = np.minimum(up, dn)
    t_enter = np.where(np.isfinite(t_enter), t_enter, 1.0)
    times = np.concatenate([t_leave, t_enter])
    verts = np.concatenate([S[lv], W[off]]).astype(np.int64)
    signs = np.concatenate([np.zeros(len(lv)), np.where(up <= dn, -1.0, 1.0)])
    return times, verts, signs


def merge_signed(S, s, keep, flip, Wn, sn):
    out = np.concatenate([S[keep], Wn]).astype(np.int64)
    so = np.concatenate([np.where(flip, -s, s)[keep], sn])
    order = np.argsort(out, kind="stable")
    return out[order], so[order]


def gather(indptr, indices, data, idx):
    """Rows ``idx`` of a CSR matrix as (row position, column (int64), value) triples."""
    starts = indptr[idx].astype(np.int64)
    lens = indptr[idx + 1] - starts
    total = int(lens.sum())
    offs = np.repeat(starts - (np.cumsum(lens) - lens), lens) + np.arange(total)
    rows = np.repeat(np.arange(len(idx)), lens)
    return rows, indices[offs].astype(np.int64), (data[offs] if data is not None else None)


def submatrix(indptr, indices, data, S, posmap):
    m = len(S)
    r, c, v = gather(indptr, indices, data, S)
    posmap[S] = np.arange(m)
    lc = posmap[c]
    posmap[S] = -1
    keep = lc >= 0
    inner = np.bincount(r[keep], minlength=m)
    core = inner == (indptr[S + 1] - indptr[S])
    out_ptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(inner, out=out_ptr[1:])
    return out_ptr.astype(np.int32), lc[keep].astype(np.int32), v[keep], core


def dilate(indptr, indices, seeds, rings, posmap):
    cur = np.unique(seeds).astype(np.int64)
    if rings <= 0 or not cur.size:
        return cur
    inside = np.zeros(len(indptr) - 1, dtype=bool)      # a mask, not sorted merges: one pass per ring
    inside[cur] = True
    front = cur
    for _ in range(rings):
        _, nb, _ = gather(indptr, indices, None, front)
        nb = np.unique(nb)
        front = nb[~inside[nb]]
        if not front.size:
            break
        inside[front] = True
    return np.flatnonzero(inside).astype(np.int64)


def bfs_region(indptr, indices, handles, nearest, free):
    """Breadth-first growth from ``handles`` along the pattern, kept where ``nearest(points)``
    says inside: (sorted vertices, their labels). ``nearest`` returns (inside, label) per point."""
    visited = np.zeros(len(free), dtype=bool)
    front = np.unique(handles)
    visited[front] = True
    count = len(front)
    region, labels = [], []
    while front.size:
        _, nb, _ = gather(indptr, indices, None, front)
        nb = np.unique(nb)
        nb = nb[free[nb] & ~visited[nb]]
        if not nb.size:
            break
        near, lab = nearest(nb)
        ids = nb[near]
        if not ids.size:
            break
        region.append(ids)
        labels.append(lab[near])
        visited[ids] = True
        count += len(ids)
        front = ids
        if count > 4_000_000:
            break
    if not region:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    S = np.concatenate(region)
    s = np.concatenate(labels).astype(np.float64)
    order = np.argsort(S)
    return S[order], s[order]


def guess_region(indptr, indices, V, handles, r, sign, free, pm):
    """The geodesic disks of the local solver's first guess, for a few handles (see LocalBackend._guess)."""
    H = V[handles]

    def nearest(ids):
        d = np.linalg.norm(V[ids][:, None, :] - H[None, :, :], axis=2)
        j = np.argmin(d / np.maximum(r, 1e-300)[None, :], axis=1)
        return (d < r[None, :]).any(axis=1), sign[j]
    return bfs_region(indptr, indices, handles, nearest, free)


def kt_times(Kr, Kc, Kv, Z, n1):
    if Z.shape[1] == 1:
        return np.bincount(Kc, weights=Kv * Z[Kr, 0], minlength=n1)[:, None]
    indptr = np.searchsorted(Kc, np.arange(n1 + 1))     # the entries are sorted by column
    return sp.csr_matrix((Kv, Kr, indptr), shape=(n1, Z.shape[0])) @ Z


def path_next(t, XB, Y, arow, wrows, inS, sW, gr, gc, gv, orows, qc, wW, lam0, dlam, bposW, XW, npend):
    # (take and compress rather than fancy or boolean indexing of 2-D arrays: the same
    # elements, with far less overhead per call, and this runs once per event)
    isA = arow >= 0
    rows = np.concatenate([wrows, arow.compress(isA)])
    X = np.concatenate([XB, Y.compress(isA, axis=0)])
    X0, X1 = X[:, 0], X[:, 1]
    live = inS.take(rows)
    lrows = rows.compress(live)
    XW[lrows, 0] = X0.compress(live)
    XW[lrows, 1] = X1.compress(live)
    no = len(orows)
    qo = qc.take(orows, axis=0)
    Ga = 2.0 * (np.bincount(gr, weights=gv * XW[:, 0].take(gc), minlength=no) + qo[:, 0])
    Gb = 2.0 * (np.bincount(gr, weights=gv * XW[:, 1].take(gc), minlength=no) + qo[:, 1])
    XW[rows, 0] = 0.0
    XW[rows, 1] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        tl = np.maximum(-X0 / X1, t)
        tl = np.where(live & (X1 != 0.0) & (np.sign(X1) == -sW.take(rows)), tl, np.inf)
        wo = wW.take(orows)
        lw0, dlw = lam0 * wo, dlam * wo
        up = (lw0 - Ga) / (Gb - dlw)
        dn = (-lw0 - Ga) / (Gb + dlw)
    off = ~inS.take(orows)
    up = np.where(off & (Gb > dlw), np.maximum(up, t), np.inf)
    dn = np.where(off & (Gb < -dlw), np.maximum(dn, t), np.inf)
    te = np.minimum(up, dn)
    times = np.concatenate([tl, te])
    cand = np.concatenate([rows, orows])
    need = np.concatenate([np.arange(len(rows)) < len(wrows), bposW.take(orows) < 0])
    soon = np.flatnonzero(need & (times <= 1.0))
    soon = soon.take(np.argsort(times.take(soon), kind="stable"))[:npend]
    pend_rows, pend_add = cand.take(soon), soon >= len(rows)
    if not len(times):
        return np.inf, -1, 0.0, pend_rows, pend_add
    i = int(np.argmin(times))
    if i < len(rows):
        return float(times[i]), int(rows[i]), 0.0, pend_rows, pend_add
    j = i - len(rows)
    return float(times[i]), int(orows[j]), (-1.0 if up[j] <= dn[j] else 1.0), pend_rows, pend_add


def group_hessian(indptr, indices, data, V, c, N):
    out = 2.0 * (_csr(indptr, indices, data) @ V)
    return out + c[:, None] * (V - N * np.einsum("ij,ij->i", N, V)[:, None])


def warm_up():
    """Nothing to compile."""
