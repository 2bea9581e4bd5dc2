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


def factor_spd(A, many_solves=False):
    """A factor of the symmetric positive definite ``A`` with a ``solve`` method.

    ``many_solves``: the factor will serve many solves (a warm drag's base),
    so a Cholesky factor with faster solves is worth its dearer build. A
    matrix CHOLMOD finds not positive definite falls back to SuperLU, whose
    result the caller's certification then judges, as it always does.
    """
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
