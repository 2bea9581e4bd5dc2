"""What every backend sees: one localized problem, and what it returns."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

try:
    import cholespy as _cholespy
except ImportError:                  # pragma: no cover - a declared dependency; SuperLU still works
    _cholespy = None


@dataclass
class Problem:
    """One localized QP, ready for a backend.

    Q : (n,n) CSR, w : (n,) l1 weights, lam : float
    C : (c,) constrained vertex indices, p : (c,) their values
    free : (k,) indices of the unknowns: referenced, unconstrained vertices in
        a component that holds a constraint (all others are exactly zero).
    key : hashable identity of (C, free) for backends that cache set-ups.
    """

    Q: sp.csr_matrix
    w: np.ndarray
    lam: float
    C: np.ndarray
    p: np.ndarray
    free: np.ndarray
    tol: float
    key: tuple
    E: object = None      # the lqh.core.energy.Energy this problem came from
    V: np.ndarray = None  # vertex positions, for geometric first guesses

    @property
    def n(self):
        return self.Q.shape[0]


@dataclass
class Outcome:
    u: np.ndarray            # (n,) full field, handles included
    iterations: int
    status: str              # "solved" or "inaccurate" or "failed"
    message: str = ""
    factorizations: int = 0
    kkt: float = None        # whole-mesh KKT residual, when the backend measured it
    objective: float = None  # whole-mesh objective, when the backend measured it
    support: np.ndarray = None   # sorted indices of u != 0, when the backend knows them
    kkt_whole_mesh: bool = False  # kkt was measured on the whole mesh (by LocalizedField)
    floor: float = None      # rounding floor of kkt (lqh.core.energy.Certificate), when measured
    beyond_floor: float = None   # kkt beyond that floor, when measured (the certificate's measure)


class RunResult:
    """What one run of an exact method ended with: the support ``S``, its signs ``s`` and values ``x``,
    whether it converged, its status and message, iterations and factorisations, its KKT residual and
    energy, and the residual's rounding floor and what lies beyond it (when measured)."""

    def __init__(self, S, s, msg="no convergence in the iteration budget"):
        self.S, self.s, self.x = S, s, np.zeros(len(S))
        self.converged = False
        self.status, self.msg = "inaccurate", msg
        self.it = self.nfact = 0
        self.kkt = self.energy = None
        self.floor = None                  # rounding floor of the residual, when measured
        self.beyond = None                 # residual beyond that floor (kkt when not measured)


def support_kkt(g, Sl, s, lw, viol):
    """The whole-mesh KKT residual from a window's gradient ``g = 2 Q u``: stationarity on the
    support (window positions ``Sl``, signs ``s``) and the violations ``viol`` off it, relative to ``lam w``."""
    stat = np.abs(g[Sl] + lw[Sl] * s) / lw[Sl]
    return float(max(stat.max(initial=0.0), viol.max(initial=0.0)))


def refine_on_support(solve, Q, uW, Sl, s, lw, free, x, y, viol, tol, steps=3):
    """Iterative refinement of a converged support's values against the solve's own residual.

    Stationarity on the support holds up to the linear solve's accuracy, and its residual is
    the solve's residual: up to ``steps`` corrections ``x += solve(-(g_S + lw_S s) / 2)``, each
    kept only while it lowers the residual and keeps the signs. ``Q`` is the window's matrix,
    ``uW`` the window's field (updated in place on ``Sl``), ``free`` the window's free mask, ``y =
    Q uW`` and ``viol`` the violations off the support. Returns ``(x, y, g, viol, kkt)``.
    """
    g = 2.0 * y
    kkt = support_kkt(g, Sl, s, lw, viol)
    off = free.copy()
    off[Sl] = False
    for _ in range(steps):
        if kkt <= 1e-3 * tol:
            break
        x2 = x + solve(-(0.5 * g[Sl] + 0.5 * lw[Sl] * s))
        uW[Sl] = x2
        y2 = Q @ uW
        g2 = 2.0 * y2
        viol2 = np.zeros(len(uW))
        viol2[off] = np.maximum(np.abs(g2[off]) - lw[off], 0.0) / lw[off]
        kkt2 = support_kkt(g2, Sl, s, lw, viol2)
        if not kkt2 < kkt or np.any(np.sign(x2) != s):
            uW[Sl] = x
            break
        x, y, g, viol, kkt = x2, y2, g2, viol2, kkt2
    return x, y, g, viol, kkt


def certified_status(kkt, beyond, tol):
    """``(status, message)`` of a converged field whose residual beyond its rounding floor is ``beyond``."""
    if beyond <= tol:
        return "solved", ""
    return "inaccurate", (f"KKT residual {kkt:.1e} > tol, {beyond:.1e} beyond its rounding floor "
                          f"(ill-conditioned support system)")


class CholeskyFactor:
    """A sparse Cholesky factor (CHOLMOD, through ``cholespy``) with SuperLU's ``solve``.

    Its triangular solves are 2-2.5x faster than SuperLU's on the support
    systems here, but building it costs 1.5-3x more (CHOLMOD orders by nested
    dissection; the measurements are in the README, "Factorisations"). So it
    pays where one factor serves many solves: the base of a warm drag, which
    lasts several steps and gets tens of border columns each step, and the
    rotation solver's preconditioner. :func:`factor_spd` picks it for those.
    (A matrix CHOLMOD finds not positive definite makes it print a warning on
    stdout, which cholespy does not let us silence; the support systems are
    principal submatrices of Q short of a whole component, so positive
    definite.)
    """

    def __init__(self, A):
        if not (sp.issparse(A) and A.format in ("csr", "csc")):
            A = sp.csr_matrix(A)
        self.n = A.shape[0]
        # A is symmetric, so its CSC arrays are its CSR arrays. They are passed as CSR, never as
        # CSC: for CSC input cholespy 2.2 sorts the caller's arrays in place and then calls
        # realloc() on them, which corrupts the heap for arrays numpy or numba own (found as
        # "realloc(): invalid pointer" aborts). For CSR it converts into buffers of its own. It
        # takes the value array's length as the entry count, so arrays with spare capacity past
        # indptr[-1] are cut first.
        nnz = int(A.indptr[-1])
        self._f = _cholespy.CholeskySolverD(self.n, A.indptr.astype(np.int32),
                                            np.ascontiguousarray(A.indices[:nnz], dtype=np.int32),
                                            np.ascontiguousarray(A.data[:nnz], dtype=np.float64),
                                            _cholespy.MatrixType.CSR)

    def solve(self, b):
        b = np.ascontiguousarray(b, dtype=np.float64)
        if b.shape[0] != self.n or b.ndim > 2:   # cholespy does not check, and would read past b
            raise ValueError(f"right-hand side of shape {b.shape} for a {self.n} x {self.n} factor")
        x = np.empty_like(b)
        if b.size:
            self._f.solve(b, x)
        return x


_CVX = []


def _cvx():
    """``(cvxopt, cvxopt.cholmod)`` imported on first use (an import that one-shot commands whose
    regions are small need not pay for), or None when cvxopt is not installed."""
    if not _CVX:
        try:
            import cvxopt
            import cvxopt.cholmod
        except ImportError:             # pragma: no cover - a declared dependency; other factors serve
            _CVX.append(None)
        else:
            cvxopt.cholmod.options["supernodal"] = 2       # supernodal factorisation
            cvxopt.cholmod.options["postorder"] = True
            _CVX.append((cvxopt, cvxopt.cholmod))
    return _CVX[0]


def cholmod_available():
    """True when CHOLMOD's supernodal factorisation (cvxopt) is importable."""
    return _cvx() is not None


# ----- sparse Cholesky with a reusable symbolic analysis ----------------------------------------
class SymbolicCholesky:
    """Cholesky factors of SPD matrices sharing one sparsity pattern (given as sorted CSR).

    ``factor(data)`` refactors for new values on that pattern (CSR order);
    ``solve(b)`` solves with the latest factor. CHOLMOD analyses the pattern
    once (AMD ordering, supernodal); without it each ``factor`` is a fresh
    cholespy (or SuperLU) factorisation.
    """

    def __init__(self, A):
        A = sp.csr_matrix(A)
        self.n = A.shape[0]
        self._indptr, self._indices = A.indptr, A.indices
        self._cv = _cvx()
        rows = np.repeat(np.arange(self.n), np.diff(A.indptr))
        if self._cv is not None:
            cvxopt, cholmod = self._cv
            # CSR upper triangle = CSC lower triangle of the symmetric matrix; the entries taken in
            # column-major order, the order of a cvxopt matrix's values, so that each factorisation
            # replaces the values (.V) of one matrix built here instead of building a new one
            lower = np.flatnonzero(A.indices >= rows)
            self._take = lower[np.lexsort((A.indices[lower], rows[lower]))]
            I, J = A.indices[self._take].astype(np.int64), rows[self._take].astype(np.int64)
            self._M = cvxopt.spmatrix(self._values(A.data), cvxopt.matrix(I), cvxopt.matrix(J), (self.n, self.n))
            self._F = cholmod.symbolic(self._M, uplo="L")
        self._f = None
        self.factor(A.data)

    def _values(self, data):
        return self._cv[0].matrix(np.ascontiguousarray(data[self._take], dtype=np.float64))

    def factor(self, data):
        if self._cv is not None:
            self._M.V = self._values(data)
            self._cv[1].numeric(self._M, self._F)
            return
        A = sp.csr_matrix((data, self._indices, self._indptr), shape=(self.n, self.n))
        try:
            self._f = CholeskyFactor(A)
        except (ValueError, RuntimeError):
            self._f = splu_spd(A.T)

    def solve(self, b):
        if self._cv is not None:
            b = np.asarray(b, dtype=np.float64)
            B = self._cv[0].matrix(np.array(b, dtype=np.float64, order="F"))
            self._cv[1].solve(self._F, B)
            return np.array(B).reshape(b.shape, order="F") if b.ndim == 2 else np.array(B).ravel()
        return self._f.solve(np.asarray(b, dtype=np.float64))


#: Support systems of at least this many vertices are factored by CHOLMOD's supernodal Cholesky
#: (:class:`SymbolicCholesky`, cvxopt) when it is installed: a factorisation and one solve of
#: biharmonic supports of the refined horse took 0.45x SuperLU's time at 10k vertices, 0.36x at
#: 20k, 0.34x at 50k and 0.27x at 193k (README, "Factorisations"). Smaller ones keep SuperLU
#: (and the drag's Cholesky base), whose costs the local solver's border limits were set from.
CHOLMOD_MIN = 10_000


def factor_spd(A, many_solves=False):
    """A factor of the symmetric positive definite ``A`` with a ``solve`` method.

    At ``CHOLMOD_MIN`` vertices and more, CHOLMOD's supernodal Cholesky (cvxopt) when installed.
    ``many_solves``: the factor will serve many solves (a warm drag's base),
    so a Cholesky factor with faster solves is worth its dearer build. A
    matrix either CHOLMOD finds not positive definite falls back to SuperLU,
    whose result the caller's certification then judges, as it always does.
    """
    if A.shape[0] >= CHOLMOD_MIN and cholmod_available():
        try:
            return SymbolicCholesky(A)
        except ArithmeticError:          # cvxopt's CHOLMOD found it not positive definite
            pass
    if many_solves and _cholespy is not None and A.shape[0] > 0:
        try:
            return CholeskyFactor(A)
        except (ValueError, RuntimeError):
            pass
    return splu_spd(A)


def splu_spd(A):
    """SuperLU of a symmetric positive definite matrix, in symmetric mode.

    The matrices here are symmetric positive definite, so no pivoting is
    needed and a symmetric ordering (minimum degree on A^T+A) serves: 2-3x
    faster than the default COLAMD for these Laplacian-like systems (README,
    "Factorisations").
    """
    return sla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                    options=dict(SymmetricMode=True))


def polish_support(prob, u_guess, zero_mask):
    """Exact solve on the support suggested by an iterative solver.

    ``zero_mask`` (k,) marks free vertices judged zero. On the rest the
    stationarity condition ``2 (Q u)_i + lam w_i sign(u_i) = 0`` with the
    guessed signs is a linear system (docs/method.md §5, step 2), solved
    exactly. Returns the full field.
    """
    Q, free = prob.Q, prob.free
    S = free[~zero_mask]
    u = np.zeros(prob.n)
    u[prob.C] = prob.p
    if len(S):
        s = np.sign(u_guess[S])
        rhs = -(Q[S][:, prob.C] @ prob.p) - 0.5 * prob.lam * prob.w[S] * s
        u[S] = splu_spd(Q[S][:, S]).solve(rhs)
    return u


def refine_support(prob, u, rounds=10):
    """Correct a nearly right support by the KKT conditions, a few rounds at most.

    Used after an interior-point solve, whose tiny values cannot tell a
    vertex with ``u_i = 1e-12`` from a zero: vertices that violate
    ``|g_i| <= lam w_i`` enter with sign ``-sign(g_i)``, vertices whose sign
    disagrees with the guess leave, and the support system is re-solved.
    Returns ``(u, rounds used)``; the caller checks the certificate.
    """
    Q, free, lam = prob.Q, prob.free, prob.lam
    is_free = np.zeros(prob.n, dtype=bool)
    is_free[free] = True
    for k in range(rounds):
        g = 2.0 * (Q @ u)
        lw = lam * prob.w
        S = np.flatnonzero((u != 0) & is_free)
        s = np.sign(u[S])
        viol = np.flatnonzero(is_free & (u == 0) & (np.abs(g) > lw * (1 + 1e-9)))
        if viol.size == 0:
            return u, k
        S = np.concatenate([S, viol])
        s = np.concatenate([s, -np.sign(g[viol])])
        for _ in range(rounds):
            rhs = -(Q[S][:, prob.C] @ prob.p) - 0.5 * lam * prob.w[S] * s
            x = splu_spd(Q[S][:, S]).solve(rhs)
            bad = np.sign(x) != s
            if not bad.any():
                break
            S, s = S[~bad], s[~bad]
        u = np.zeros(prob.n)
        u[prob.C] = prob.p
        u[S] = x
    return u, rounds
