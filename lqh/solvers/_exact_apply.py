"""The exact path's state update for one event (homotopy.py), in one pass over its arrays.

Plain Python on numpy arrays, written so that numba compiles it as it is:
:mod:`lqh.solvers._kernels` compiles this very function. Uncompiled, its
loops over the ``O(|J|^2)`` entries of the Schur inverse would be slow, so the
numpy kernel set (:mod:`lqh.solvers._kernels_np`) has its own version of it
in whole-array operations that round every entry in the same order as these
loops; run uncompiled, this function is the reference both are tested against
bit for bit (tests/test_kernels.py, tests/test_kernel_reference.py). No numba
import here.

State (all arrays with spare capacity; ``cnt`` = [nj, nwr, no, nog]):
window rows ``inS, sW, wt, ot, bposW``; watched support rows ``wbuf[:nwr]``
with their block ``ZWb[:nwr, :nj]`` of Z_J and ``zWb[:nwr]`` of z; watched
off-support rows ``obuf[:no]`` with their Q entries ``grb, gcb, gvb[:nog]``;
the border ``J, rJ, arow[:nj]``, ``colpos`` and the Schur inverse
``H[:nj, :nj]``; the base's columns as ``Zt = Z^T`` (C-ordered whatever its
shape, so that numba compiles one specialisation: an F-ordered ``Z`` with one
column counts as C-ordered). The caller guarantees capacity for one more border column.
"""
from __future__ import annotations

import numpy as np


def exact_update(mode, i, sg, col, rj0, rjd, rows, lam0, dlam,
                 Qp, Qi, Qx, free, inS, sW, wt, ot, bposW,
                 wbuf, ZWb, zWb, obuf, grb, gcb, gvb,
                 J, rJ, arow, colpos, H, M, Zt, z, ktz, sB, wB, cnt):
    """mode 0: the event at window row ``i`` (new sign ``sg``, 0 leaves) with cache column ``col``;
    mode 1: watch support rows ``rows``; mode 2: watch off-support rows ``rows``.

    Returns 0, or 1 when a new border column is singular against the others
    (nothing changed then).
    """
    nj, nwr, no, nog = cnt[0], cnt[1], cnt[2], cnt[3]
    # the rows to watch, first as support rows, then as off-support rows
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
            h = np.empty(k)
            for a in range(k):
                h[a] = M[J[a], col]
            u = np.zeros(k)
            for a in range(k):
                acc = 0.0
                for b in range(k):
                    acc += H[a, b] * h[b]
                u[a] = acc
            hu = 0.0
            for a in range(k):
                hu += h[a] * u[a]
            delta = M[col, col] - hu
            if not abs(delta) > 1e-13 * (abs(M[col, col]) + abs(hu)):
                return 1
            inv = 1.0 / delta
            for a in range(k):
                ua = inv * u[a]
                for b in range(k):
                    H[a, b] += ua * u[b]
                H[a, k] = -u[a] * inv
                H[k, a] = -u[a] * inv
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
            for r in range(nwr):
                ZWb[r, k] = Zt[col, bposW[wbuf[r]]]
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
                for b in range(k + 1):
                    tmp = H[q, b]
                    H[q, b] = H[k, b]
                    H[k, b] = tmp
                for a in range(k + 1):
                    tmp = H[a, q]
                    H[a, q] = H[a, k]
                    H[a, k] = tmp
                for r in range(nwr):
                    ZWb[r, q] = ZWb[r, k]
            piv = -1.0 / H[k, k]
            for a in range(k):
                ua = piv * H[a, k]
                for b in range(k):
                    H[a, b] += ua * H[b, k]
            nj = k
        if sg == 0.0:                       # leaves: it is now off the support
            inS[i] = False
            sW[i] = 0.0
            if free[i] and not ot[i]:
                wo = np.array([i], dtype=np.int64)
            cnt_s = 0
            for c in nbr:
                if inS[c] and not wt[c]:
                    cnt_s += 1
            ws = np.empty(cnt_s, dtype=np.int64)
            cnt_s = 0
            for c in nbr:
                if inS[c] and not wt[c]:
                    ws[cnt_s] = c
                    cnt_s += 1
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
                    for a in range(len(z)):
                        z[a, 0] += Zt[col, a] * d0
                        z[a, 1] += Zt[col, a] * dd
                    for a in range(len(ktz)):
                        ktz[a, 0] -= M[a, col] * d0
                        ktz[a, 1] -= M[a, col] * dd
                    for r in range(nwr):
                        zWb[r, 0] = z[bposW[wbuf[r]], 0]
                        zWb[r, 1] = z[bposW[wbuf[r]], 1]
                if not wt[i]:
                    ws = np.array([i], dtype=np.int64)
            cnt_o = 0
            for c in nbr:
                if not inS[c] and free[c] and not ot[c]:
                    cnt_o += 1
            wo = np.empty(cnt_o, dtype=np.int64)
            cnt_o = 0
            for c in nbr:
                if not inS[c] and free[c] and not ot[c]:
                    wo[cnt_o] = c
                    cnt_o += 1
    # off-support rows: their Q entries, and their support neighbours join the support rows
    fresh = np.empty(len(wo), dtype=np.int64)
    nf = 0
    extra = 0
    for r in wo:
        if not ot[r]:
            ot[r] = True
            fresh[nf] = r
            nf += 1
            obuf[no] = r
            for e in range(Qp[r], Qp[r + 1]):
                grb[nog] = no
                gcb[nog] = Qi[e]
                gvb[nog] = Qx[e]
                nog += 1
            extra += Qp[r + 1] - Qp[r]
            no += 1
    allws = np.empty(len(ws) + extra, dtype=np.int64)
    allws[:len(ws)] = ws
    q = len(ws)
    for f in range(nf):
        r = fresh[f]
        for e in range(Qp[r], Qp[r + 1]):
            c = Qi[e]
            if inS[c]:
                allws[q] = c
                q += 1
    for r in allws[:q]:
        if not wt[r] and bposW[r] >= 0:
            wt[r] = True
            wbuf[nwr] = r
            bp = bposW[r]
            for a in range(nj):
                ZWb[nwr, a] = Zt[J[a], bp]
            zWb[nwr, 0] = z[bp, 0]
            zWb[nwr, 1] = z[bp, 1]
            nwr += 1
    cnt[0], cnt[1], cnt[2], cnt[3] = nj, nwr, no, nog
    return 0
