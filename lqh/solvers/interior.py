"""Cold solves of large influence regions: an interior point on a window, then an exact polish.

The method of docs/method.md §5, "Large regions".

The active-set method of :mod:`lqh.solvers.local` changes its support by
about one ring of ``Q``'s pattern per factorisation, and a biharmonic
support's rim has bands of alternating sign that it settles a few vertices
at a time: at supports of 5k-20k vertices a cold solve takes hundreds of
iterations. For cold solves whose predicted support is large, this module
has a method whose cost is a fixed, small number of factorisations:

1. **Window.** The scaling-law guess of the local solver (a geodesic disk
   per handle at 0.85 of the law's radius) grown ring by ring along the
   mesh's edges to ``window_size`` times its size: a vertex set ``W``
   expected to hold the whole support.
2. **Interior point on W** (:func:`interior_point`). ``u_W`` free, zero
   outside: ``min u^T Q_WW u + q^T u + sum lam w |u|``, written with the
   split ``u = a - b``, ``a, b >= 0`` as a bound-constrained QP and solved
   by Mehrotra's predictor-corrector from Mehrotra's starting point. Every
   Newton system reduces to ``2 Q_WW + diag(D)`` (``Q_WW``'s pattern: one
   symbolic analysis serves them all). 13-24 iterations on 3k-43k supports
   identify the support and its signs up to a few vertices.
3. **Exact polish** (:func:`polish`). Primal-dual active set (PDAS), from
   the interior point's signs, with a fresh factorisation of the support
   system ``Q_SS`` per iteration, in windows that follow the support, and
   the KKT certificate of the *whole mesh* (``Q u`` vanishes beyond the
   window, as in the local solver), refined against the solve's residual.
   From the interior point's signs it converges in 1-3 iterations. Zeros
   are exact: they are never computed.
4. If the interior point's support reaches the window's last ring (the
   window may have cut it), the polish gets ``edge_polish`` steps; if that
   does not certify, the window is grown around where the polish got to and
   step 2 repeats, at most ``regrow`` times. Where the window cut the
   support by a ring or two (``carry_growth``), the grown window's interior
   point goes on from the last one's iterate at a moderate gap (its
   ``checkpoint``, the new vertices started at zero and centred), not from
   a fresh start: about half the iterations. After a deeper cut, or when
   that run does not converge within the last window's iteration count, it
   starts afresh.

If the polish does not converge, the local solver's active-set method goes
on from where it got to.

Everything is deterministic: budgets are counts of iterations, never time.
The knobs, with their defaults, are the fields of :class:`LargeRegionSettings`.

Factorisations use CHOLMOD through cvxopt when it is installed: its
symbolic analysis is reused across the interior point's iterations, and its
supernodal factorisation of these support systems is several times cheaper
than SuperLU's or cholespy's, the more so with the analysis kept (README,
"Large regions"). Without cvxopt, cholespy, then SuperLU, serve, at a
higher cost.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from lqh.core.energy import rounding_gamma
from lqh.solvers.base import RunResult, SymbolicCholesky, certified_status, cholmod_available, refine_on_support
from lqh.solvers.kernels import K

@dataclass
class LargeRegionSettings:
    """The large-region method's knobs (all deterministic counts), with their defaults.

    min_guess : a cold solve takes this method when the scaling-law guess
        (the local solver's first support guess) has at least this many
        vertices; below it the active-set method is as fast or faster.
    max_guess_share : a guess covering more than this share of the free
        vertices is first given ``settle_iter`` active-set steps from the guess
        itself. Where the support is the whole mesh one step settles it (the
        camel head at lam 1: one factorisation, where the interior point takes
        seven); where the guess overshoots a large support that is not the
        whole mesh, it does not, and this method takes over on the whole mesh.
    settle_iter : the number of those steps. More did not settle the
        overshooting guesses either (5 steps on the 194k refined horse cost
        five factorisations of the whole mesh before the interior point).
    window_size : the interior point's window is the guess grown ring by ring
        (mesh edges) to this many times the guess's size. The guess is a disk
        of 0.85 times the scaling law's radius, so about 0.7 of the support
        the law predicts; 1.75 leaves 25% beyond that prediction.
    regrow_size : when the support reaches the window's edge, the new window
        is the support grown to this many times its size.
    previous_size : a re-solve from a previous optimum whose support was large
        (a changed lam or p, which the local solver does not follow along the
        path there) takes as its window that support grown to this many times
        its size, times the growth of the support's area the scaling law
        predicts when the region grows. The previous support has the region's
        true shape, which a disk does not (a face scan's regions are
        elongated), so the window can be tighter than ``window_size`` makes
        it, and is cut less often.
    previous_min_growth : the previous support seeds the window only when the
        law predicts at least this share of its area; a region shrinking more
        gets the guess's window, which is then the smaller.
    margin : rings of ``Q``'s pattern around the support in a polish window,
        and the clearance the interior point's support must keep from its
        window's edge.
    ipm_iter : interior-point iteration budget per window.
    polish_iter : PDAS iteration budget of the polish; after ``full_steps``
        undamped iterations (or a repeated active set) each iteration applies
        only the larger half of its changes.
    regrow : times the window may be grown when the support reaches its edge.
    checkpoint_mu : the iterate at which a grown window's interior point goes
        on: the first whose gap fell to this share of the largest ``lam w``
        in the last window (the support forms below it). Earlier iterates are far
        from the support; later ones (near the boundary of the positive
        orthant) do not take the new vertices well: on a face scan at a 5.6k
        support, from gaps of 4e-4 / 3e-6 / 5e-8 / 5e-11 the grown window took
        12 / 14 / 33 / 60 iterations, against 23 from Mehrotra's start.
    carry_growth : the grown window goes on from that checkpoint only when
        the edge polish added at most this share of new vertices to the
        interior point's support (the last window cut it by a ring or two).
        Where the cut was deeper, the checkpoint is far from the grown window's
        central path: with 2.7-10% new vertices (a 100-vertex patch rotated on
        icosphere(6), 4k-34k supports) the carried run did not converge within
        the last window's iteration count, while at 1.0-1.6% (the face scan
        at 23k and 57k) it took 19 iterations against 26-29 from Mehrotra's
        start. A carried run that has not converged within the last window's
        iteration count starts afresh.
    edge_polish : polish steps tried on a support that reached its window's
        edge before the window is grown.
    """

    min_guess: int = 1500
    max_guess_share: float = 0.9
    settle_iter: int = 1
    window_size: float = 1.75
    regrow_size: float = 1.5
    previous_size: float = 1.1
    previous_min_growth: float = 0.5
    margin: int = 3
    ipm_iter: int = 60
    polish_iter: int = 40
    full_steps: int = 8
    regrow: int = 3
    checkpoint_mu: float = 1e-3
    carry_growth: float = 0.02
    edge_polish: int = 4


#: The defaults the local solver uses.
SETTINGS = LargeRegionSettings()


def available():
    """True when CHOLMOD (cvxopt) is importable: the method's factorisations are then cheap."""
    return cholmod_available()


# ----- windows ---------------------------------------------------------------------------------
def _submatrix(Q, W, pm):
    """``Q[W][:, W]`` (sorted W) as CSR in W's numbering, and the core mask (rows wholly inside W)."""
    indptr, indices, data, core = K.submatrix(Q.indptr, Q.indices, Q.data, np.asarray(W, dtype=np.int64), pm)
    A = sp.csr_matrix((data, indices, indptr), shape=(len(W), len(W)))
    A.has_sorted_indices = True
    return A, core


def _positions(keys, items):
    """Index of each of ``items`` in the sorted ``keys``, -1 where absent."""
    keys = np.asarray(keys)
    if not len(keys):
        return np.full(len(items), -1, dtype=np.int64)
    i = np.searchsorted(keys, items)
    i = np.minimum(i, len(keys) - 1)
    return np.where(keys[i] == items, i, -1)


class _Window:
    """A vertex set W with ``Q_WW``, its core, the free mask, ``lam w`` and the constraint terms."""

    def __init__(self, prob, W, is_free, pm):
        self.W = W
        self.Q, self.core = _submatrix(prob.Q, W, pm)
        self.free = is_free[W]
        self.w = prob.w[W]
        self.lw = prob.lam * self.w
        cpos = _positions(W, prob.C)
        inw = cpos >= 0
        self.uC = np.zeros(len(W))
        self.uC[cpos[inw]] = prob.p[inw]
        self.qc = self.Q @ self.uC                       # (Q_WC p), exact on W's rows next to the handles
        self.absC = float(np.dot(self.w[cpos[inw]], np.abs(prob.p[inw])))

    def locate(self, S):
        """Window positions of sorted S, and whether all of S lies in the core."""
        return K.locate(self.W, self.core, S)


def _check_stop(should_stop):
    if should_stop is not None and should_stop():
        from lqh.errors import Cancelled
        raise Cancelled("the solve was superseded by a newer request")


# ----- the interior point ----------------------------------------------------------------------
class Iterate:
    """An interior-point iterate in the problem's own (unscaled) variables: ``u = a - b`` and the
    multipliers ``za, zb``, all positive, with their mean complementarity ``mu``."""

    def __init__(self, a, b, za, zb):
        self.a, self.b, self.za, self.zb = a, b, za, zb
        self.mu = float(a @ za + b @ zb) / (2 * len(a)) if len(a) else 0.0

    def on(self, W_old, W_new, lw_new):
        """This iterate (over the sorted vertices ``W_old``) carried to the window ``W_new``: the shared
        vertices keep their values; a new vertex starts at zero and centred, ``a = b = mu / lw`` with
        multipliers ``lw`` (the dual of a vertex at zero)."""
        pos = _positions(W_old, W_new)
        old = pos >= 0
        out = []
        for v, fill in ((self.a, self.mu / lw_new), (self.b, self.mu / lw_new), (self.za, lw_new), (self.zb, lw_new)):
            x = np.array(fill, dtype=np.float64)
            x[old] = v[pos[old]]
            out.append(x)
        return Iterate(*out)


class IPMRun:
    """What :func:`interior_point` ended with: ``signs`` (k,) in {-1, 0, 1}, ``iterations``,
    ``factorizations``, ``checkpoint`` (the first :class:`Iterate` whose ``mu`` fell to
    ``checkpoint_mu`` of the largest ``lw``, or None) and ``converged`` (its stop test held
    within the iteration budget)."""

    def __init__(self, signs, iterations, factorizations, checkpoint, converged=True):
        self.signs, self.iterations, self.factorizations = signs, iterations, factorizations
        self.checkpoint = checkpoint
        self.converged = converged


def interior_point(Qw, q, lw, max_iter, should_stop=None, trace=None, start=None, checkpoint_mu=None):
    """Mehrotra predictor-corrector for ``min u^T Qw u + q^T u + sum lw |u|`` (u unconstrained).

    With ``u = a - b``, ``a, b >= 0`` and multipliers ``za, zb``, each Newton
    system reduces to ``(2 Qw + diag(Da Db / (Da + Db))) du = r`` with
    ``Da = za / a``, ``Db = zb / b``: Qw's pattern, one symbolic analysis.
    Works in Jacobi-scaled variables. Stops when the complementarity gap
    ``mu`` is below 1e-12 of the largest ``lw`` (scaled), or when the sign
    pattern (``a > za``: positive, ``b > zb``: negative, else zero) has held
    for two iterations below 1e-8. These are tight because of the rim: looser
    stops (1e-9 / 1e-5) save 0-2 iterations on 3k-17k supports, but on a 43k
    support leave ~10k signs of the rim's faint bands wrong, which the polish
    does not settle in 40 steps (with the tighter gap it certifies in one).
    With the sign test of :func:`_signs`, a gap of 1e-9 saved 9% of the
    factorisations of eight cold solves of 5k-38k supports, but re-solves at
    p +5% then took up to 65% more (43 against 26 at 38k), so 1e-12 stays.

    ``start`` : an :class:`Iterate` to start from instead of Mehrotra's point
    (one carried from a smaller window, still well inside the central path's
    neighbourhood). ``checkpoint_mu`` : keep the first iterate whose gap falls
    to this share of the largest ``lw``.

    Returns an :class:`IPMRun`.
    """
    k = Qw.shape[0]
    d = 1.0 / np.sqrt(Qw.diagonal())
    Qs = sp.csr_matrix(sp.diags(d) @ Qw @ sp.diags(d))
    Qs.sort_indices()
    qs, ls = q * d, lw * d
    rows = np.repeat(np.arange(k), np.diff(Qs.indptr))
    diag_pos = np.flatnonzero(rows == Qs.indices)
    base = 2.0 * Qs.data
    scale = float(np.max(ls))
    fac = SymbolicCholesky(sp.csr_matrix((base, Qs.indices, Qs.indptr), shape=(k, k)))
    if start is not None:
        a, b, za, zb = start.a / d, start.b / d, start.za * d, start.zb * d
    else:
        a, b, za, zb = _mehrotra_start(fac, qs, ls)
    N = 2 * k
    last = None
    stable = 0
    it = 0
    nfact = 1
    checkpoint = None
    converged = False
    pattern = np.zeros(k, dtype=np.int8)

    def step_to_bound(x, dx):
        neg = dx < 0
        return min(1.0, float(np.min(-x[neg] / dx[neg]))) if neg.any() else 1.0

    for it in range(1, max_iter + 1):
        _check_stop(should_stop)
        gq = 2.0 * (Qs @ (a - b)) + qs
        r1 = gq + ls - za                   # dual residuals of the a and b blocks
        r2 = -gq + ls - zb
        mu = (a @ za + b @ zb) / N
        pattern = _signs(a, b, za, zb)
        if checkpoint is None and checkpoint_mu is not None and mu <= checkpoint_mu * scale:
            checkpoint = Iterate(a * d, b * d, za / d, zb / d)
        stable = stable + 1 if last is not None and np.array_equal(pattern, last) else 0
        last = pattern
        if mu < 1e-12 * scale or (stable >= 2 and mu < 1e-8 * scale):
            converged = True
            break
        Da, Db = za / a, zb / b
        Dab = Da + Db
        data = base.copy()
        data[diag_pos] += Da * Db / Dab
        fac.factor(data)
        nfact += 1

        def newton(ca, cb):
            # complementarity targets a za = ca, b zb = cb; the z's eliminated
            R1 = -r1 + ca / a - za
            R2 = -r2 + cb / b - zb
            rp = R1 + R2
            dlt = fac.solve(R1 - Da * rp / Dab)
            da = (rp + Db * dlt) / Dab
            db = (rp - Da * dlt) / Dab
            return da, db, (ca - za * da) / a - za, (cb - zb * db) / b - zb

        da, db, dza, dzb = newton(np.zeros(k), np.zeros(k))          # predictor (affine scaling)
        ap = min(step_to_bound(a, da), step_to_bound(b, db))
        ad = min(step_to_bound(za, dza), step_to_bound(zb, dzb))
        mu_aff = ((a + ap * da) @ (za + ad * dza) + (b + ap * db) @ (zb + ad * dzb)) / N
        sigma = (mu_aff / mu) ** 3
        da, db, dza, dzb = newton(sigma * mu - da * dza, sigma * mu - db * dzb)   # corrector
        al = 0.995 * min(step_to_bound(a, da), step_to_bound(b, db), step_to_bound(za, dza),
                         step_to_bound(zb, dzb))
        al = min(1.0, al)                   # one step length: the QP's dual residual couples u and z
        a, b, za, zb = a + al * da, b + al * db, za + al * dza, zb + al * dzb
        if trace is not None:
            trace.append((mu / scale, al, int(np.count_nonzero(pattern))))
    return IPMRun(pattern.astype(np.float64), it, nfact, checkpoint, converged)


#: How far apart the two ratios of a vertex whose bounds are both off must be for its sign to be
#: taken (:func:`_signs`); below it the vertex is zero.
SIGN_RATIO = 1e4


def _signs(a, b, za, zb):
    """The sign pattern of an iterate: +1 where ``a`` is off its bound (``a > za``) and ``b`` on it,
    -1 the other way round, 0 where both are on their bounds.

    Where both tests pass, ``a > za`` and ``b > zb``, the ratios ``a / za`` and ``b / zb`` decide.
    On the central path (``a za = b zb = mu``) a positive vertex has ``a / za = a^2 / mu`` and
    ``b / zb = mu / zb^2``, far apart, and a zero vertex has ``mu / za^2`` and ``mu / zb^2``, close
    unless it is on the edge of entering. A side whose ratio exceeds the other's by ``SIGN_RATIO``
    gives the sign; otherwise the vertex is zero, not yet resolved.

    Both tests pass where the values dwarf ``lam w``, as in a region of most of a fine mesh (values
    of ~1e4 in the scaled variables against multipliers of ~1e-9): the bound side ``b = mu / zb``
    then exceeds ``zb`` until ``mu`` is below ``zb^2``, long after the stopping test. The two tests
    alone made such a vertex zero however large its value: 391 vertices with values up to 1.1 on a
    194k-vertex mesh, whose polish then did not converge.
    """
    pos, neg = a > za, b > zb
    both = pos & neg
    if both.any():
        r = (a[both] * zb[both]) / (b[both] * za[both])
        pos[both], neg[both] = r > SIGN_RATIO, r < 1.0 / SIGN_RATIO
    return pos.astype(np.int8) - neg.astype(np.int8)


def _mehrotra_start(fac, qs, ls):
    """Mehrotra's starting point (scaled variables): ``u0`` minimises the quadratic part alone (one
    solve with the pattern's analysis, reused by the iterations), split into a, b; multipliers at
    lam w, so that the dual residuals' sum r1 + r2 = 2 ls - za - zb is zero from the start; then both
    shifted so that no product a_i za_i is far from the mean. (A uniform start, a = b = 1 and
    z = max(ls), spends the first ~15 steps at step lengths 0.005-0.3 on the horse.)"""
    k = len(qs)
    u0 = fac.solve(-qs)
    a, b = np.maximum(u0, 0.0), np.maximum(-u0, 0.0)
    za, zb = ls.copy(), ls.copy()
    xz = float(a @ za + b @ zb)
    da0 = 0.5 * xz / float(za.sum() + zb.sum()) + 1e-12 * max(float(np.abs(u0).max()), 1.0)
    dz0 = 0.5 * xz / float(a.sum() + b.sum() + 2 * k * da0)
    return a + da0, b + da0, za + dz0, zb + dz0


# ----- the exact polish ------------------------------------------------------------------------
class LargeResult(RunResult):
    """What a large-region solve ended with: a :class:`~lqh.solvers.base.RunResult`, plus the interior
    point's and the polish's iterations and the windows it used."""

    def __init__(self, S, s):
        super().__init__(S, s, "large-region solve: no convergence in the iteration budget")
        self.ipm_iterations = 0
        self.polish_iterations = 0
        self.windows = []


def _floor(prob, win, uW, g, Sl, s, viol):
    """(rounding floor, residual beyond it) of the window's field, relative to ``lam w``, as the local
    solver measures them (exact on the whole mesh while the support is in the window's core)."""
    lw = win.lw
    absQ = sp.csr_matrix((np.abs(win.Q.data), win.Q.indices, win.Q.indptr), shape=win.Q.shape)
    f = rounding_gamma(np.diff(prob.Q.indptr)[win.W] + 2) * (2.0 * (absQ @ np.abs(uW)))
    v = viol * lw
    v[Sl] = np.abs(g[Sl] + lw[Sl] * s)
    fr = win.free
    return float((f[fr] / lw[fr]).max(initial=0.0)), float((np.maximum(v - f, 0.0)[fr] / lw[fr]).max(initial=0.0))


def polish(prob, S, s, is_free, pm, nzC, settings, res, should_stop=None, max_iter=None):
    """Exact PDAS from ``(S, s)`` with a fresh factor per iteration; fills ``res`` and returns it.

    The window is ``margin`` rings of Q around the support and the handles,
    rebuilt whenever the support leaves its core, so ``g = 2 Q u`` measured on
    it is the whole mesh's and the certificate is the whole-mesh KKT residual.
    """
    tol = prob.tol
    thr = min(tol, 1e-6) * 1e-3             # enter when the violation exceeds this (as the local solver)
    seen = set()
    damped = False
    win = None
    it = 0
    budget = settings.polish_iter if max_iter is None else max_iter
    res.converged, res.kkt, res.energy = False, None, None
    res.status, res.msg = "inaccurate", "large-region solve: no convergence in the iteration budget"
    while it < budget:
        _check_stop(should_stop)
        it += 1
        Sl, inside = (None, False) if win is None else win.locate(S)
        if not inside:
            W = K.dilate(prob.Q.indptr, prob.Q.indices, np.union1d(S, nzC).astype(np.int64), settings.margin, pm)
            win = _Window(prob, W, is_free, pm)
            Sl = win.locate(S)[0]
        lw = win.lw
        x = np.zeros(0)
        fac = None
        if len(S):
            Qss = win.Q[Sl][:, Sl]
            fac = SymbolicCholesky(Qss)
            res.nfact += 1
            x = fac.solve(-win.qc[Sl] - 0.5 * lw[Sl] * s)
        uW, y, quad, l1, viol, wrong, entering = K.evaluate(
            win.Q.indptr, win.Q.indices, win.Q.data, win.uC, Sl, x, s, lw, win.w, win.free, thr)
        g = 2.0 * y
        if not wrong.any() and not entering.size:
            res.converged = True
            x, y, g, viol, kkt = refine_on_support(None if fac is None else fac.solve, win.Q, uW, Sl, s, lw,
                                                   win.free, x, y, viol, tol, steps=0 if fac is None else 3)
            res.S, res.s, res.x = S, s, x
            res.kkt = kkt
            res.energy = float(np.dot(uW, y)) + prob.lam * (float(np.dot(win.w[Sl], np.abs(x))) + win.absC)
            # the certificate's test is the residual beyond the rounding floor (lqh.core.energy.Certificate),
            # measured only when the classic residual is near tol
            res.floor, res.beyond = (None, kkt) if kkt <= 0.1 * tol else _floor(prob, win, uW, g, Sl, s, viol)
            res.status, res.msg = certified_status(kkt, res.beyond, tol)
            break
        if not damped:
            sig = hash((S.tobytes(), s.tobytes()))
            if sig in seen or it > settings.full_steps:
                damped = True
            seen.add(sig)
        keep = ~wrong
        nwrong = int(wrong.sum())
        if damped and nwrong + entering.size > 1:
            # only the larger half of the changes: leaving ranked by |x_i| Q_ii / lam w_i (how far a
            # sign flip is from zero), entering by relative violation
            diag = win.Q.diagonal()[Sl]
            sw = np.where(wrong, np.abs(x) * diag / lw[Sl], -1.0)
            se = viol[entering]
            cut = np.sort(np.concatenate([sw[wrong], se]))[::-1][max(1, (nwrong + entering.size) // 2) - 1]
            keep = ~wrong | (sw < cut)
            entering = entering[se >= cut]
        S_new = np.concatenate([S[keep], win.W[entering]])
        s_new = np.concatenate([s[keep], -np.sign(g[entering])])
        order = np.argsort(S_new)
        S, s = S_new[order], s_new[order]
        res.S, res.s, res.x = S, s, np.zeros(len(S))
    res.polish_iterations += it
    return res


def grow(L, seeds, size, min_rings, pm, allowed=None):
    """``seeds`` grown ring by ring along ``L``'s pattern (mesh edges) until it has ``size`` vertices
    (or the component ends), and by at least ``min_rings`` rings; sorted. Each ring visits its front
    only (the mask and the result are one pass over the mesh). ``allowed`` (bool mask), optional:
    only those vertices join."""
    front = np.unique(seeds).astype(np.int64)
    inside = np.zeros(L.shape[0], dtype=bool)         # a mask, not sorted merges: one pass per ring
    inside[front] = True
    count, rings = len(front), 0
    while front.size and (count < size or rings < min_rings):
        nb = K.dilate(L.indptr, L.indices, front, 1, pm)
        front = nb[~inside[nb]]
        if allowed is not None:
            front = front[allowed[front]]
        inside[front] = True
        count += len(front)
        rings += 1
    return np.flatnonzero(inside).astype(np.int64)


# ----- the method ------------------------------------------------------------------------------
def solve_cold(prob, guess, is_free, pm, nzC, settings=None, should_stop=None, previous=None):
    """Cold solve from the scaling-law guess ``guess`` (sorted vertices): window, interior point, polish.

    ``is_free`` : (n,) bool mask of ``prob.free``; ``pm`` : an all -1 int
    scratch of n entries (the local solver's position map); ``nzC`` : the
    sorted constraints with non-zero values; ``should_stop`` : optional callable, True raises
    :class:`lqh.errors.Cancelled` (checked once per iteration); ``previous`` : optional
    ``(support, area growth)`` of a previous optimum of the same constraint set, whose support
    then seeds the first window instead of the guess (``previous_size``). Returns a :class:`LargeResult`.
    """
    st = settings or SETTINGS
    Q = prob.Q
    L = prob.E.L if prob.E is not None else Q
    res = LargeResult(np.zeros(0, dtype=np.int64), np.zeros(0))
    if previous is not None:
        seeds = np.union1d(np.asarray(previous[0], dtype=np.int64), nzC).astype(np.int64)
        target = st.previous_size * max(1.0, float(previous[1])) * len(seeds)
    else:
        seeds = np.union1d(np.asarray(guess, dtype=np.int64), nzC).astype(np.int64)
        target = st.window_size * len(seeds)
    carry = None            # (free vertices, checkpoint, iterations) of the last window's interior point
    for k in range(st.regrow + 1):
        W = grow(L, seeds, target, st.margin, pm)
        Wf = W[is_free[W]]
        win = _Window(prob, W, is_free, pm)
        fpos = _positions(W, Wf)
        Qff = win.Q[fpos][:, fpos]
        args = (Qff, 2.0 * win.qc[fpos], win.lw[fpos])
        run = None
        if carry is not None:
            # a grown window's interior point goes on from the last window's checkpoint, for at most
            # as many iterations as the last window's took; one that has not converged by then (the
            # checkpoint was far from this window's central path) starts afresh
            run = interior_point(*args, min(st.ipm_iter, carry[2]), should_stop,
                                 start=carry[1].on(carry[0], Wf, win.lw[fpos]), checkpoint_mu=st.checkpoint_mu)
            res.ipm_iterations += run.iterations
            res.nfact += run.factorizations
        if run is None or not run.converged:
            run = interior_point(*args, st.ipm_iter, should_stop, checkpoint_mu=st.checkpoint_mu)
            res.ipm_iterations += run.iterations
            res.nfact += run.factorizations
        res.windows.append(len(Wf))
        nz = run.signs != 0
        S, s = Wf[nz], run.signs[nz]
        # A window that cut the support shows it: the support reaches the window's last ring of mesh
        # edges. The polish may still settle a support cut by a ring or two in a few steps (each one
        # support-sized factorisation), so it tries `edge_polish` steps first; the window then grows
        # around where it got to.
        edge = ~K.submatrix(L.indptr, L.indices, L.data, W, pm)[3][fpos]
        last = k == st.regrow or not bool(edge[nz].any())
        polish(prob, S, s, is_free, pm, nzC, st, res, should_stop,
               max_iter=st.polish_iter if last else st.edge_polish)
        if last or res.status == "solved":
            break
        shallow = np.setdiff1d(res.S, S).size <= st.carry_growth * max(len(S), 1)
        carry = (Wf, run.checkpoint, run.iterations) if run.checkpoint is not None and shallow else None
        seeds = np.union1d(res.S, nzC).astype(np.int64)
        target = st.regrow_size * len(seeds)
    res.it = res.ipm_iterations + res.polish_iterations
    return res
