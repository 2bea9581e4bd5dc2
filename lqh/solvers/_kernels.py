"""Compiled (numba) kernels for the local solver's inner loop.

A warm solve is a few tens of PDAS iterations on a ~1k-vertex support, and
each iteration is two triangular solves plus bookkeeping over index sets:
positions of one sorted set in another, scatters, a window-sized product with
Q, the violation test. In numpy that bookkeeping is some 150 calls, each a
separate pass, and a profile of a horse drag finds it outweighing the solves.
Each kernel here fuses one such group into a single pass. All sets are sorted
unique int64 arrays, and every kernel is O(size of its arguments), never O(n).

The kernels are compiled on first use and cached on disk (``cache=True``);
:func:`warm_up` compiles them all on a tiny problem, which
:func:`lqh.solvers.kernels.load_compiled` runs, and the background compile of
:func:`lqh.solvers.kernels.compile_in_background` in a child process.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from lqh.solvers._exact_apply import exact_update as _exact_update_py

_JIT = dict(cache=True, nogil=True, boundscheck=False)


@njit(**_JIT)
def positions_sorted(keys, items):
    """Position of each of sorted ``items`` in sorted ``keys`` (-1 when absent): one merge walk."""
    m, n = keys.shape[0], items.shape[0]
    pos = np.empty(n, np.int64)
    i = 0
    for j in range(n):
        v = items[j]
        while i < m and keys[i] < v:
            i += 1
        pos[j] = i if (i < m and keys[i] == v) else -1
    return pos


@njit(**_JIT)
def locate(W, core, S):
    """Positions of sorted ``S`` in sorted ``W`` (-1 when absent), and whether all are in the core."""
    pos = positions_sorted(W, S)
    inside = True
    for j in range(pos.shape[0]):
        if pos[j] < 0 or not core[pos[j]]:
            inside = False
            break
    return pos, inside


@njit(**_JIT)
def split_sets(B, S):
    """For sorted B and S: positions of S in B (-1 when absent), A = S - B, D = B - S."""
    pos = positions_sorted(B, S)
    present = np.zeros(B.shape[0], np.bool_)
    na = 0
    for j in range(pos.shape[0]):
        if pos[j] >= 0:
            present[pos[j]] = True
        else:
            na += 1
    A = np.empty(na, np.int64)
    a = 0
    for j in range(pos.shape[0]):
        if pos[j] < 0:
            A[a] = S[j]
            a += 1
    D = np.empty(B.shape[0] - (S.shape[0] - na), np.int64)
    d = 0
    for i in range(B.shape[0]):
        if not present[i]:
            D[d] = B[i]
            d += 1
    return pos, A, D


@njit(**_JIT)
def columns_of(keys, cols, items):
    """The cached column of each of sorted ``items`` (keys sorted, cols their columns; -1 when none)."""
    pos = positions_sorted(keys, items)
    out = np.empty(items.shape[0], np.int64)
    for j in range(items.shape[0]):
        out[j] = cols[pos[j]] if pos[j] >= 0 else -1
    return out


@njit(**_JIT)
def select_columns(Kr, Kc, Kv, J, ncol):
    """The K entries of the columns J: (B position, position in J, value)."""
    loc = np.full(ncol, -1, np.int64)
    for t in range(J.shape[0]):
        loc[J[t]] = t
    cnt = 0
    for e in range(Kc.shape[0]):
        if loc[Kc[e]] >= 0:
            cnt += 1
    rows = np.empty(cnt, np.int64)
    cj = np.empty(cnt, np.int64)
    vals = np.empty(cnt)
    c = 0
    for e in range(Kc.shape[0]):
        t = loc[Kc[e]]
        if t >= 0:
            rows[c] = Kr[e]
            cj[c] = t
            vals[c] = Kv[e]
            c += 1
    return rows, cj, vals


@njit(**_JIT)
def bordered_rhs(nb, k, pos, rhs):
    """``rB`` (the right-hand side on B, zero on the dropped) and ``top`` ([r_A; 0])."""
    rB = np.zeros(nb)
    top = np.zeros(k)
    a = 0
    for j in range(pos.shape[0]):
        if pos[j] >= 0:
            rB[pos[j]] = rhs[j]
        else:
            top[a] = rhs[j]
            a += 1
    return rB, top


@njit(**_JIT)
def sub_scatter(out, to, frm, vals, v):
    """``out[to[e]] -= vals[e] * v[frm[e]]`` summed over e, in place: ``K_J^T z`` with (to, frm) =
    (column, row) of K's entries, ``K_J y`` with (row, column). The sum is formed first, as
    numpy's bincount does, so both implementations give the same bits."""
    acc = np.zeros(out.shape[0])
    for e in range(to.shape[0]):
        acc[to[e]] += vals[e] * v[frm[e]]
    for i in range(out.shape[0]):
        out[i] -= acc[i]


@njit(**_JIT)
def bordered_x(pos, xB, yv):
    """``x`` on S from ``x_B`` (at the B positions) and the added values ``y_A``."""
    x = np.empty(pos.shape[0])
    a = 0
    for j in range(pos.shape[0]):
        if pos[j] >= 0:
            x[j] = xB[pos[j]]
        else:
            x[j] = yv[a]
            a += 1
    return x


@njit(**_JIT)
def matvec(indptr, indices, data, u):
    """``Q u`` for a CSR matrix, summing each row in its stored order (as scipy does)."""
    m = indptr.shape[0] - 1
    y = np.empty(m)
    for i in range(m):
        acc = 0.0
        for e in range(indptr[i], indptr[i + 1]):
            acc += data[e] * u[indices[e]]
        y[i] = acc
    return y


@njit(**_JIT)
def evaluate(indptr, indices, data, uC, Sl, x, s, lw, w, free, thr):
    """One PDAS iterate on the window: ``u``, ``y = Q u``, the energy's quadratic and l1 parts,
    the violations off the support, the wrong-signed mask and the entering (window positions).
    """
    m = uC.shape[0]
    uW = uC.copy()
    inS = np.zeros(m, np.bool_)
    l1 = 0.0
    wrong = np.zeros(Sl.shape[0], np.bool_)
    for j in range(Sl.shape[0]):
        uW[Sl[j]] = x[j]
        inS[Sl[j]] = True
        l1 += w[Sl[j]] * abs(x[j])
        sx = 1.0 if x[j] > 0 else (-1.0 if x[j] < 0 else 0.0)
        wrong[j] = sx != s[j]
    y = matvec(indptr, indices, data, uW)
    quad = 0.0
    for i in range(m):
        quad += uW[i] * y[i]
    viol = np.zeros(m)
    ent = np.empty(m, np.int64)
    ne = 0
    for i in range(m):
        if free[i] and not inS[i]:
            v = abs(2.0 * y[i]) - lw[i]
            v = v / lw[i] if v > 0.0 else 0.0
            viol[i] = v
            if v > thr:
                ent[ne] = i
                ne += 1
    return uW, y, quad, l1, viol, wrong, ent[:ne]


@njit(**_JIT)
def path_events(indptr, indices, data, u0, u1, Sl, S, s, x, x1, W, w, free, lam, lam1, thr):
    """Events on the straight path from ``x`` at (p, lam) to ``x1`` at (p1, lam1), S and signs fixed.

    ``u0`` and ``u1`` hold the constraint values on the window and receive
    ``x`` and ``x1``. Returns (times, vertices, new signs with 0 for
    leaving), leaving events first in S's order, then entering in W's
    order: a support value reaching zero, or an off-support ``|g|`` reaching
    ``lam w`` (``|g| - lam w`` is convex along the path and <= 0 at its start).
    """
    m, ns = u0.shape[0], Sl.shape[0]
    inS = np.zeros(m, np.bool_)
    for j in range(ns):
        u0[Sl[j]] = x[j]
        u1[Sl[j]] = x1[j]
        inS[Sl[j]] = True
    y0 = matvec(indptr, indices, data, u0)
    y1 = matvec(indptr, indices, data, u1)
    times = np.empty(ns + m)
    verts = np.empty(ns + m, np.int64)
    signs = np.empty(ns + m)
    c = 0
    for j in range(ns):
        sx = 1.0 if x1[j] > 0 else (-1.0 if x1[j] < 0 else 0.0)
        if sx != s[j]:
            times[c] = x[j] / (x[j] - x1[j])
            verts[c] = S[j]
            signs[c] = 0.0
            c += 1
    for i in range(m):
        if not free[i] or inS[i]:
            continue
        la, lb = lam * w[i], lam1 * w[i]
        a, b = 2.0 * y0[i], 2.0 * y1[i]
        if not abs(b) - lb > thr * lb:
            continue
        up = dn = np.inf
        den = (b - a) - (lb - la)                  # g = +lam w: enters negative
        if b > 0 and den != 0.0:
            t = (la - a) / den
            if 0.0 <= t <= 1.0:
                up = t
        den = (b - a) + (lb - la)                  # g = -lam w: enters positive
        if b < 0 and den != 0.0:
            t = (-la - a) / den
            if 0.0 <= t <= 1.0:
                dn = t
        te = min(up, dn)
        times[c] = te if te < np.inf else 1.0
        verts[c] = W[i]
        signs[c] = -1.0 if up <= dn else 1.0
        c += 1
    return times[:c], verts[:c], signs[:c]


@njit(**_JIT)
def merge_signed(S, s, keep, flip, Wn, sn):
    """Sorted union of ``S[keep]`` (signs ``s``, negated where ``flip``) and sorted ``Wn`` (signs ``sn``)."""
    nk = 0
    for j in range(S.shape[0]):
        if keep[j]:
            nk += 1
    n = nk + Wn.shape[0]
    out = np.empty(n, np.int64)
    so = np.empty(n)
    i = j = c = 0
    ns = S.shape[0]
    while True:
        while i < ns and not keep[i]:
            i += 1
        if i >= ns and j >= Wn.shape[0]:
            break
        if j >= Wn.shape[0] or (i < ns and S[i] < Wn[j]):
            out[c] = S[i]
            so[c] = -s[i] if flip[i] else s[i]
            i += 1
        else:
            out[c] = Wn[j]
            so[c] = sn[j]
            j += 1
        c += 1
    return out, so


@njit(**_JIT)
def _lower_bound(a, v):
    lo, hi = 0, a.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**_JIT)
def submatrix(indptr, indices, data, S, posmap):
    """``Q[S][:, S]`` for sorted S as CSR arrays in S's numbering (columns in Q's order), and
    the core mask: ``core[i]`` when row ``S[i]`` has all its entries inside S.

    ``posmap`` is an int32 array over all vertices holding -1; it is used as a
    scratch position map and left holding -1 again (O(|S| + nnz), never O(n)).
    """
    m = S.shape[0]
    total = 0
    for i in range(m):
        posmap[S[i]] = i
        total += indptr[S[i] + 1] - indptr[S[i]]
    out_ptr = np.empty(m + 1, np.int32)
    out_idx = np.empty(total, np.int32)
    out_val = np.empty(total)
    core = np.empty(m, np.bool_)
    c = 0
    out_ptr[0] = 0
    for i in range(m):
        r = S[i]
        inside = True
        for e in range(indptr[r], indptr[r + 1]):
            pos = posmap[indices[e]]
            if pos >= 0:
                out_idx[c] = pos
                out_val[c] = data[e]
                c += 1
            else:
                inside = False
        core[i] = inside
        out_ptr[i + 1] = c
    for i in range(m):
        posmap[S[i]] = -1
    return out_ptr, out_idx[:c].copy(), out_val[:c].copy(), core


@njit(**_JIT)
def dilate(indptr, indices, seeds, rings, posmap):
    """Sorted unique ``seeds`` grown by ``rings`` rings of the matrix pattern (sorted, unique).
    ``posmap`` as in :func:`submatrix` (marks the vertices reached, then cleared)."""
    cur = seeds.copy()
    for i in range(cur.shape[0]):
        posmap[cur[i]] = 0
    front = cur
    grown = [cur]
    for _ in range(rings):
        total = 0
        for i in range(front.shape[0]):
            total += indptr[front[i] + 1] - indptr[front[i]]
        nxt = np.empty(total, np.int64)
        c = 0
        for i in range(front.shape[0]):
            for e in range(indptr[front[i]], indptr[front[i] + 1]):
                j = indices[e]
                if posmap[j] < 0:
                    posmap[j] = 0
                    nxt[c] = j
                    c += 1
        if c == 0:
            break
        front = nxt[:c]
        grown.append(front)
    total = 0
    for part in grown:
        total += part.shape[0]
    out = np.empty(total, np.int64)
    c = 0
    for part in grown:
        for i in range(part.shape[0]):
            out[c] = part[i]
            posmap[part[i]] = -1
            c += 1
    return np.sort(out)


@njit(**_JIT)
def _append(arr, count, value):
    """``arr`` with ``value`` at ``count`` (grown by doubling when full), and ``count + 1``."""
    if count == arr.shape[0]:
        arr = np.concatenate((arr, np.empty(arr.shape[0], arr.dtype)))
    arr[count] = value
    return arr, count + 1


@njit(**_JIT)
def guess_region(indptr, indices, V, handles, r, sign, free, pm):
    """Breadth-first growth from ``handles`` along the pattern, kept inside the union of the balls
    of radii ``r`` around them; each vertex labelled with the sign of the handle nearest by
    distance / r. Returns (sorted vertices, labels). ``pm`` as in :func:`submatrix`."""
    nh, dim = handles.shape[0], V.shape[1]
    rs = np.empty(nh)
    for h in range(nh):
        rs[h] = max(r[h], 1e-300)
    queue = np.empty(16, np.int64)       # the handles, then the region in the order reached
    touched = np.empty(16, np.int64)     # every vertex marked in pm, to clear it after
    labels = np.empty(16)
    nt = head = tail = 0
    for h in range(nh):
        v = handles[h]
        if pm[v] < 0:
            pm[v] = 0
            queue, tail = _append(queue, tail, v)
            touched, nt = _append(touched, nt, v)
    start = tail
    while head < tail and tail <= 4_000_000:
        v = queue[head]
        head += 1
        for e in range(indptr[v], indptr[v + 1]):
            j = indices[e]
            if pm[j] >= 0 or not free[j]:
                continue
            pm[j] = 0                                   # seen (accepted or not)
            touched, nt = _append(touched, nt, j)
            inside = False
            best, lab = np.inf, 0.0
            for h in range(nh):
                acc = 0.0
                for k in range(dim):
                    t = V[j, k] - V[handles[h], k]
                    acc += t * t
                d = np.sqrt(acc)
                if d < r[h]:
                    inside = True
                q = d / rs[h]
                if q < best:
                    best, lab = q, sign[h]
            if not inside:
                continue
            labels, _ = _append(labels, tail - start, lab)
            queue, tail = _append(queue, tail, j)
    for i in range(nt):
        pm[touched[i]] = -1
    region, labels = queue[start:tail], labels[:tail - start]
    order = np.argsort(region)
    return region[order], labels[order]


@njit(**_JIT)
def kt_times(Kr, Kc, Kv, Z, n1):
    """``K^T Z`` for K given by its entries (B position, column, value), columns 0..n1-1."""
    G = np.zeros((n1, Z.shape[1]))
    for e in range(Kr.shape[0]):
        for j in range(Z.shape[1]):
            G[Kc[e], j] += Kv[e] * Z[Kr[e], j]
    return G


@njit(**_JIT)
def group_hessian(indptr, indices, data, V, c, N):
    """``(2 Q_SS (x) I + blockdiag(c_i (I - n_i n_i^T))) V`` for V of shape (k, D), vertex-major."""
    k, D = V.shape
    out = np.empty((k, D))
    for i in range(k):
        dot = 0.0
        for d in range(D):
            acc = 0.0
            for e in range(indptr[i], indptr[i + 1]):
                acc += data[e] * V[indices[e], d]
            out[i, d] = 2.0 * acc
            dot += N[i, d] * V[i, d]
        for d in range(D):
            out[i, d] += c[i] * (V[i, d] - N[i, d] * dot)
    return out


@njit(**_JIT)
def path_next(t, XB, Y, arow, wrows, inS, sW, gr, gc, gv, orows, qc, wW, lam0, dlam, bposW, XW, npend):
    """The exact path's next event after ``t`` (homotopy.py), and the next ``npend`` that need a column.

    ``x = a + t b`` on the watched rows: ``XB`` on those of B (``wrows``),
    ``Y`` on the added ones (``arow``, J position -> window row, -1 for D).
    ``g = ga + t gb`` on the watched off-support rows ``orows``, from their
    rows of Q (``gr`` row in orows, ``gc`` window column, ``gv`` value).
    ``XW`` is (m, 2) zero scratch, left zero. A row moving the wrong way
    whose crossing is already past (simultaneous events, rounding) has its
    event now, at ``t``. Returns (time, window row,
    new sign (0: leaves), pending rows, pending kinds (True: an added vertex)),
    time inf when nothing happens before 1.
    """
    nr = len(wrows)
    k = len(arow)
    na = 0
    for j in range(k):
        if arow[j] >= 0:
            na += 1
    nx = nr + na
    rows = np.empty(nx, dtype=np.int64)
    X = np.empty((nx, 2))
    for i in range(nr):
        rows[i] = wrows[i]
        X[i, 0] = XB[i, 0]
        X[i, 1] = XB[i, 1]
    q = nr
    for j in range(k):
        if arow[j] >= 0:
            rows[q] = arow[j]
            X[q, 0] = Y[j, 0]
            X[q, 1] = Y[j, 1]
            q += 1
    for i in range(nx):
        if inS[rows[i]]:
            XW[rows[i], 0] = X[i, 0]
            XW[rows[i], 1] = X[i, 1]
    no = len(orows)
    G = np.zeros((no, 2))
    for e in range(len(gr)):
        G[gr[e], 0] += gv[e] * XW[gc[e], 0]
        G[gr[e], 1] += gv[e] * XW[gc[e], 1]
    for i in range(nx):
        XW[rows[i], 0] = 0.0
        XW[rows[i], 1] = 0.0
    times = np.full(nx + no, np.inf)
    signs = np.zeros(no)
    for i in range(nx):
        r = rows[i]
        b = X[i, 1]
        if inS[r] and b != 0.0 and np.sign(b) == -sW[r]:
            times[i] = max(-X[i, 0] / b, t)
    for j in range(no):
        o = orows[j]
        if inS[o]:
            continue
        ga = 2.0 * (G[j, 0] + qc[o, 0])
        gb = 2.0 * (G[j, 1] + qc[o, 1])
        lw0 = lam0 * wW[o]
        dlw = dlam * wW[o]
        up = np.inf
        dn = np.inf
        if gb > dlw:
            up = max((lw0 - ga) / (gb - dlw), t)
        if gb < -dlw:
            dn = max((-lw0 - ga) / (gb + dlw), t)
        times[nx + j] = min(up, dn)
        signs[j] = -1.0 if up <= dn else 1.0
    best = np.inf
    ib = -1
    for i in range(nx + no):
        if times[i] < best:
            best = times[i]
            ib = i
    # the next npend events that will need a column: leaving rows of B, entering rows not in B
    cnt = 0
    for i in range(nx + no):
        if times[i] <= 1.0 and (i < nr or (i >= nx and bposW[orows[i - nx]] < 0)):
            cnt += 1
    idx = np.empty(cnt, dtype=np.int64)
    tv = np.empty(cnt)
    cnt = 0
    for i in range(nx + no):
        if times[i] <= 1.0 and (i < nr or (i >= nx and bposW[orows[i - nx]] < 0)):
            idx[cnt] = i
            tv[cnt] = times[i]
            cnt += 1
    order = np.argsort(tv, kind="mergesort")
    npd = min(npend, cnt)
    pend_rows = np.empty(npd, dtype=np.int64)
    pend_add = np.empty(npd, dtype=np.bool_)
    for q in range(npd):
        i = idx[order[q]]
        pend_rows[q] = rows[i] if i < nx else orows[i - nx]
        pend_add[q] = i >= nx
    if ib < 0:
        return np.inf, -1, 0.0, pend_rows, pend_add
    if ib < nx:
        return best, rows[ib], 0.0, pend_rows, pend_add
    return best, orows[ib - nx], signs[ib - nx], pend_rows, pend_add


# the exact path's state update, compiled from the loops of _exact_apply.py (numpy's kernel set
# has a whole-array version of it with the same bits)
exact_update = njit(**_JIT)(_exact_update_py)


def _warm_exact_update():
    """One event on a 4-vertex chain, and both watch modes (compiles exact_update)."""
    Qp = np.array([0, 2, 5, 8, 10], dtype=np.int32)
    Qi = np.array([0, 1, 0, 1, 2, 1, 2, 3, 2, 3], dtype=np.int32)
    Qx = np.array([2.0, -1, -1, 2, -1, -1, 2, -1, -1, 2])
    on = np.ones(4, dtype=bool)
    inS = np.array([True, True, False, False])
    args = (1.0, 0.0, Qp, Qi, Qx, on, inS, np.array([1.0, 1, 0, 0]), np.zeros(4, dtype=bool),
            np.zeros(4, dtype=bool), np.array([0, 1, -1, -1], dtype=np.int64), np.zeros(4, dtype=np.int64),
            np.zeros((4, 4)), np.zeros((4, 2)), np.zeros(4, dtype=np.int64), np.zeros(10, dtype=np.int64),
            np.zeros(10, dtype=np.int64), np.zeros(10), np.zeros(4, dtype=np.int64), np.zeros((4, 2)),
            np.full(4, -1, dtype=np.int64), np.full(4, -1, dtype=np.int64), np.zeros((4, 4)),
            np.eye(4), np.asfortranarray(np.eye(2, 4)).T, np.zeros((2, 2)), np.zeros((4, 2)), np.zeros(2),
            np.ones(2), np.zeros(4, dtype=np.int64))
    e = np.zeros(0, dtype=np.int64)
    exact_update(2, -1, 0.0, -1, 0.0, 0.0, np.array([2], dtype=np.int64), *args)
    exact_update(1, -1, 0.0, -1, 0.0, 0.0, np.array([0], dtype=np.int64), *args)
    exact_update(0, 2, 1.0, 0, 0.0, 0.0, e, *args)


def warm_up():
    """Compile (or load from the disk cache) every kernel on a tiny problem."""
    B = np.array([0, 2, 3], dtype=np.int64)
    S = np.array([0, 1, 3], dtype=np.int64)
    core = np.ones(4, dtype=bool)
    locate(np.arange(4, dtype=np.int64), core, S)
    pos, A, D = split_sets(B, S)
    columns_of(B, np.arange(3, dtype=np.int64), A)
    select_columns(np.zeros(1, np.int64), np.zeros(1, np.int64), np.ones(1), np.zeros(1, np.int64), 1)
    rB, top = bordered_rhs(3, 2, pos, np.ones(3))
    e = np.zeros(1, np.int64)
    sub_scatter(top, e, e, np.ones(1), rB)
    bordered_x(pos, rB, top)
    indptr = np.arange(5, dtype=np.int32)
    indices = np.arange(4, dtype=np.int32)
    evaluate(indptr, indices, np.ones(4), np.zeros(4), pos.clip(0), np.ones(3), np.ones(3), np.ones(4),
             np.ones(4), core, 1e-9)
    path_events(indptr, indices, np.ones(4), np.zeros(4), np.zeros(4), pos.clip(0), S, np.ones(3), np.ones(3),
                -np.ones(3), np.arange(4, dtype=np.int64), np.ones(4), core, 1.0, 2.0, 1e-9)
    kt_times(e, e, np.ones(1), np.ones((3, 2)), 2)
    pm = np.full(4, -1, dtype=np.int32)
    submatrix(indptr, indices, np.ones(4), S, pm)
    dilate(indptr, indices, S, 2, pm)
    guess_region(indptr, indices, np.zeros((4, 3)), S[:1], np.ones(1), np.ones(1), core, pm)
    group_hessian(indptr, indices, np.ones(4), np.ones((4, 3)), np.ones(4), np.ones((4, 3)))
    merge_signed(S, np.ones(3), np.ones(3, dtype=bool), np.zeros(3, dtype=bool), A, np.ones(len(A)))
    path_next(0.0, np.ones((3, 2)), np.ones((2, 2)), np.array([1, -1], dtype=np.int64), S, core, np.ones(4),
              e, e, np.ones(1), np.array([2], dtype=np.int64), np.ones((4, 2)), np.ones(4), 1.0, 0.0, S, np.zeros((4, 2)), 4)
    _warm_exact_update()
