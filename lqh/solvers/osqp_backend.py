"""OSQP on the whole mesh, kept alive across solves for warm starts.

The l1 term is an epigraph, ``|u_i| <= t_i`` (the whole-mesh baseline of
docs/method.md §5):

    min  1/2 [u;t]^T P [u;t] + q^T [u;t],   P = [[2 Q_FF, 0], [0, 0]],
         q = [2c; lam w],  c = Q_FC p,      s.t.  u - t <= 0 <= u + t.

(The split ``u = a - b``, ``a, b >= 0`` is the other textbook form, the one
the Clarabel backend uses; its quadratic term ``[[Q, -Q], [-Q, Q]]`` couples
``a`` and ``b`` through ``Q``, where this form's ``P`` holds ``Q`` in one block
alone, so its KKT matrix is denser and factors slower: README, "Baselines".)

New handle values or a new ``lam`` change only ``q``: an ``update`` plus a
warm start, never a new set-up (and never a refactorisation). With polishing,
a bound is active exactly where its dual is non-zero; a vertex whose two
bounds are both active is an exact zero. The KKT certificate is checked after
every solve. When OSQP's own polish misses it (it often does at loose
tolerances on ill-conditioned biharmonic systems), the support OSQP found is
corrected by a few KKT-driven exact re-solves on the support
(:func:`~lqh.solvers.base.refine_support`), the same "equivalent step" as
polishing; only if that fails too is the tolerance tightened and OSQP re-run.

The work is bounded by iterations only, never by wall time: ``max_iter`` is
the budget of one solve, its tightened-tolerance attempts included, so the
same problem gets the same answer on an idle and on a loaded machine. (OSQP's
step-size adaptation is by iteration count too: ``adaptive_rho_interval`` is
fixed, not derived from timings.)
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lqh.core.energy import floor_operators, kkt_certificate
from lqh.solvers.base import Outcome, refine_support

_SETTINGS = dict(polishing=True, warm_starting=True, verbose=False, polish_refine_iter=10,
                 adaptive_rho=True, adaptive_rho_interval=50)    # time_limit: OSQP's default, no limit

#: OSQP iterations one solve may take, its attempts together (the direct backend's default).
MAX_ITER = 150_000


class OSQPBackend:
    name = "osqp"

    def __init__(self, eps=1e-5, max_iter=MAX_ITER):
        self.eps = eps
        self.max_iter = int(max_iter)
        self._key = None
        self._solver = None
        self._c_op = None

    def _setup(self, prob, q):
        import osqp
        free = prob.free
        QFF = prob.Q[free][:, free]
        k = len(free)
        P = sp.triu(sp.block_diag([2.0 * QFF, sp.csc_matrix((k, k))]), format="csc")
        I = sp.identity(k, format="csc")
        A = sp.bmat([[I, -I], [I, I]], format="csc")
        lo = np.concatenate([np.full(k, -np.inf), np.zeros(k)])
        hi = np.concatenate([np.zeros(k), np.full(k, np.inf)])
        s = osqp.OSQP()
        s.setup(P, q, A, lo, hi, eps_abs=self.eps, eps_rel=self.eps, max_iter=self.max_iter, **_SETTINGS)
        self._solver, self._key = s, prob.key
        self._c_op = prob.Q[free][:, prob.C]
        self._eps_now = self.eps

    def solve(self, prob):
        free, k = prob.free, len(prob.free)
        u = np.zeros(prob.n)
        u[prob.C] = prob.p
        if k == 0:
            return Outcome(u, 0, "solved")
        if self._key != prob.key:
            self._solver = None
        lw = prob.lam * prob.w[free]
        c = (self._c_op @ prob.p) if self._solver is not None else prob.Q[free][:, prob.C] @ prob.p
        q = np.concatenate([2 * c, lw])
        if self._solver is None:
            self._setup(prob, q)
        else:
            self._solver.update(q=q)
        iters, status, res, cert = 0, "failed", np.inf, None
        eps = self.eps
        retried = False
        for _attempt in range(3):
            r = self._solver.solve(raise_error=False)
            iters += int(r.info.iter)
            if r.x is None or not np.all(np.isfinite(r.x)):
                status = "failed"
                break
            zero = (r.y[:k] != 0) & (r.y[k:] != 0)
            uf = r.x[:k].copy()
            uf[zero] = 0.0
            u[free] = uf
            cert = kkt_certificate(prob.Q, prob.w, prob.lam, u, free, *floor_operators(prob.Q, prob.E))
            if not cert.certifies(prob.tol):
                u, _ = refine_support(prob, u)
                cert = kkt_certificate(prob.Q, prob.w, prob.lam, u, free, *floor_operators(prob.Q, prob.E))
            res = cert.residual
            if cert.certifies(prob.tol):            # to tol, or to tol plus the rounding floor
                status = "solved"
                break
            status = "inaccurate"
            eps *= 1e-2
            # the budget is for the whole solve, every attempt included (a full budget per
            # attempt would let a fallback take several times its limit)
            left = self.max_iter - iters
            if eps < 1e-13 or left <= 0:
                break
            self._solver.update_settings(eps_abs=eps, eps_rel=eps, max_iter=left)
            retried = True
        if retried:
            self._solver.update_settings(eps_abs=self.eps, eps_rel=self.eps, max_iter=self.max_iter)
        msg = "" if status == "solved" else f"OSQP reached KKT residual {res:.2e} > tol {prob.tol:.1e}"
        if cert is None:
            return Outcome(u, iters, status, msg)
        return Outcome(u, iters, status, msg, kkt=cert.residual, floor=cert.floor, beyond_floor=cert.beyond_floor,
                       kkt_whole_mesh=True)
