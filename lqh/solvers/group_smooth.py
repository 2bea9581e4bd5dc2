"""A start for large group-lasso regions: the smoothed problem, followed down a continuation in eps.

The method of docs/method.md §5, "Large rotation regions". The group solver
(:mod:`lqh.solvers.group`) grows its working set from a guess and minimises
on it by Newton's method; where the region is large, its rim holds
thousands of rows with tiny norms, where the norm's curvature ``lw / ||x||``
swamps the quadratic's, and each working set costs tens of Newton steps.
This module gives it a start close to the optimum instead:

1. On a window ``W`` (the guess grown ring by ring), the norm is smoothed:
   ``lw_i ||x_i||`` becomes ``lw_i (sqrt(||x_i||^2 + eps^2) - eps)``. The
   smoothed problem is smooth and strictly convex, so damped Newton solves
   it from any start.
2. ``eps`` falls by ``eps_factor`` per stage, from ``eps_start`` to
   ``eps_stop`` (relative to the largest handle displacement). Each stage
   starts from the last one's solution moved along the path's tangent
   (``dX/deps``, one more linear solve): a vertex whose optimum is zero has
   a smoothed value proportional to eps, so the tangent predicts it well,
   and one to three Newton steps finish the stage.
3. The Newton systems ``2 Q_WW (x) I + blockdiag(c_i (I - m_i m_i^T))``
   (``c_i = lw_i / s_i``, ``m_i = x_i / s_i``) are solved by conjugate
   gradients, to a loose relative residual, preconditioned by the Kronecker
   product ``(2 Q_WW + diag(c_i (1 - |m_i|^2))) (x) I``: the norm's
   curvature along ``x_i`` (small on the support) rather than across it.
   One scalar Cholesky factor per step serves all coordinates.
4. The support is where ``||x_i|| > support_ratio * eps``: a vertex whose
   optimum is zero has ``||x_i|| = eps ||g_i|| / sqrt(lw_i^2 - ||g_i||^2)``,
   a small multiple of eps unless it is faint.

The result is a start, not an answer: the group solver's exact loop takes
it from there and its certificate judges the end. Everything is
deterministic (counts of steps, never time).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from lqh.solvers.base import SymbolicCholesky

__all__ = ["GroupLargeSettings", "SmoothStart", "smooth_start", "SETTINGS"]


@dataclass
class GroupLargeSettings:
    """Knobs of the smoothed start (all deterministic counts and ratios), with their defaults.

    min_guess : a cold group solve whose guess has at least this many
        vertices starts from the smoothed problem; below it the working-set
        method from the guess is as fast (horse rotations: the working-set
        method took 22 Newton steps against the smoothed start's 35 at a guess
        of 0.9k vertices, and 38 against 19 at 1.3k).
    warm_min : a warm group solve whose last support has at least this many
        vertices runs the same continuation from the last optimum instead of
        zero. There the working-set method from the last optimum must move the
        rim across the non-smooth norm: on the horse, turned 2 degrees further
        at a fixed lam, 0.7k-4.4k supports took it 31-86 Newton steps against
        10-20; from 500 vertices down it wins (12 steps against 37 at 508). A continuation
        started at a small eps costs more than one from ``eps_start``: the
        change of the handles or of lam is then still to be made across the
        rim (README, "Large rotation regions"). Only under radius control at
        2.5k vertices, where lam follows the drag so that the support stays,
        did the working-set method from the last optimum win (6-7 Newton steps
        against 15-17).
    window_size : the window is the guess grown by rings of ``Q``'s pattern to
        this many times its size (the guess, the support of the scalar field
        of the handle displacements' norms, misses the support by 5-20%, short
        or over).
    eps_start, eps_factor, eps_stop : the continuation, relative to the
        largest handle displacement norm.
    stage_tol : a stage ends when every row's gradient is below this share of
        ``lam w_i``.
    final_tol : the same for the last stage, whose end starts the exact method.
    stage_newton : Newton steps one stage may take.
    cg_rtol : relative residual of the conjugate-gradient Newton solves.
    tangent_rtol : the same for the predictor's tangent solve.
    support_ratio : rows with ``||x_i|| > support_ratio * eps`` are the support.
    """

    min_guess: int = 1000
    warm_min: int = 600
    window_size: float = 1.4
    eps_start: float = 1e-2
    eps_factor: float = 0.3
    eps_stop: float = 1e-9
    stage_tol: float = 0.3
    final_tol: float = 0.1
    stage_newton: int = 30
    cg_rtol: float = 0.1
    tangent_rtol: float = 1e-2
    support_ratio: float = 10.0


SETTINGS = GroupLargeSettings()


@dataclass
class SmoothStart:
    """What :func:`smooth_start` found on its window."""

    support: np.ndarray     # positions in the window of the rows taken as the support
    X: np.ndarray           # (len(support), D) their values
    eps: float              # the last stage's eps (absolute)
    newton: int             # Newton steps
    factorizations: int
    cg: int                 # conjugate-gradient iterations


def _row_norms(X):
    return np.sqrt(np.einsum("ij,ij->i", X, X))


class _Smoothed:
    """The smoothed problem on a window: ``tr(X^T Q X) + 2 tr(X^T B) + sum lw (s - eps)``."""

    def __init__(self, QWW, B, lw):
        self.Q, self.B, self.lw = QWW, B, lw
        k = QWW.shape[0]
        # 2 Q_WW with every diagonal entry stored: the preconditioner adds its diagonal there
        A = (2.0 * QWW + sp.identity(k, format="csr")).tocsr()
        A.sort_indices()
        rows = np.repeat(np.arange(k), np.diff(A.indptr))
        self._diag = np.flatnonzero(A.indices == rows)
        A.data[self._diag] -= 1.0
        self._A = A
        self._factor = SymbolicCholesky(A.copy() + sp.identity(k, format="csr"))
        self.factorizations = 0
        self.cg = 0

    def terms(self, X, eps):
        """``(s, gradient)`` at ``X``."""
        s = np.sqrt(np.einsum("ij,ij->i", X, X) + eps * eps)
        return s, 2.0 * (self.Q @ X + self.B) + (self.lw / s)[:, None] * X

    def refactor(self, X, s, eps):
        """The preconditioner at ``X``: ``2 Q_WW + diag(c (1 - |m|^2))``, factored."""
        c = self.lw / s
        data = self._A.data.copy()
        data[self._diag] += c * (eps * eps) / (s * s)
        self._factor.factor(data)
        self.factorizations += 1

    def solve(self, X, s, rhs, rtol):
        """``H d = rhs`` by preconditioned CG (the last :meth:`refactor`'s factor), from the preconditioned rhs."""
        k, D = X.shape
        c = self.lw / s
        M = X / s[:, None]
        F = self._factor

        def hess(v):
            V = v.reshape(k, D)
            return (2.0 * (self.Q @ V) + c[:, None] * (V - M * np.einsum("ij,ij->i", M, V)[:, None])).ravel()

        def prec(v):
            return F.solve(np.ascontiguousarray(v.reshape(k, D))).ravel()

        count = [0]

        def tick(_):
            count[0] += 1
        n = k * D
        b = rhs.ravel()
        d, _ = sla.cg(sla.LinearOperator((n, n), matvec=hess, dtype=np.float64), b, x0=prec(b), rtol=rtol,
                      atol=0.0, maxiter=500, M=sla.LinearOperator((n, n), matvec=prec, dtype=np.float64),
                      callback=tick)
        self.cg += count[0]
        return d.reshape(k, D)

    def step(self, X, s, g, d, eps):
        """Armijo backtracking along ``d``; None when no step lowers the objective.

        The change of the objective is computed as a sum of differences (the
        rim's rows change it far below the rounding error of its value).
        """
        slope = float(np.einsum("ij,ij->", g, d))
        if not slope < 0:
            return None
        a2 = float(np.einsum("ij,ij->", d, self.Q @ d))
        b1 = 2.0 * float(np.einsum("ij,ij->", self.Q @ X + self.B, d))
        xd = np.einsum("ij,ij->i", X, d)
        dd = np.einsum("ij,ij->i", d, d)
        t = 1.0
        for _ in range(40):
            st = np.sqrt(np.einsum("ij,ij->i", X + t * d, X + t * d) + eps * eps)
            df = t * t * a2 + t * b1 + float(self.lw @ ((2.0 * t * xd + t * t * dd) / (st + s)))
            if df <= 1e-4 * t * slope:
                return X + t * d
            t *= 0.5
        return None


def smooth_start(QWW, B, lw, scale, settings=None, X0=None):
    """The smoothed problem's solution at a small eps on a window (module docstring).

    ``QWW`` (k, k) CSR, the window's block of ``Q``; ``B`` (k, D) ``Q_WC P``;
    ``lw`` (k,) ``lam w``; ``scale`` the largest handle displacement norm;
    ``X0`` (k, D), optional: a warm start (the last optimum on the window),
    from which the continuation starts (at ``eps_start``, as a cold one).
    Returns a :class:`SmoothStart`; raises ``ArithmeticError`` when a
    factorisation fails (the caller then starts the usual way).
    """
    st = SETTINGS if settings is None else settings
    prob = _Smoothed(QWW, B, lw)
    X = np.zeros(B.shape) if X0 is None else np.array(X0, dtype=np.float64)
    eps = st.eps_start * scale
    newton = 0
    while True:
        last = eps <= st.eps_stop * scale * (1.0 + 1e-9)
        for _ in range(st.stage_newton):
            s, g = prob.terms(X, eps)
            if float((_row_norms(g) / lw).max()) <= (st.final_tol if last else st.stage_tol):
                break
            prob.refactor(X, s, eps)
            d = prob.solve(X, s, -g, st.cg_rtol)
            newton += 1
            X_new = prob.step(X, s, g, d, eps)
            if X_new is None:
                break
            X = X_new
        if last:
            break
        # predictor: X(eps) moves along dX/deps, H dX/deps = lw eps X / s^3 (the last factor preconditions)
        s, _ = prob.terms(X, eps)
        T = prob.solve(X, s, (lw * eps / s ** 3)[:, None] * X, st.tangent_rtol)
        new_eps = eps * st.eps_factor
        X = X + (new_eps - eps) * T
        eps = new_eps
    keep = np.flatnonzero(_row_norms(X) > st.support_ratio * eps)
    return SmoothStart(support=keep, X=X[keep], eps=eps, newton=newton, factorizations=prob.factorizations,
                       cg=prob.cg)
