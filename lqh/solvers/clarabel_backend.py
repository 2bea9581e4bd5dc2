"""Clarabel interior point on the whole mesh: the independent reference.

The l1 term is written with the split ``u = a - b``, ``a, b >= 0``, and the
non-negative cone (the OSQP backend uses the epigraph form; both are the
whole-mesh references of docs/method.md §5).

Interior-point iterates are never exactly zero, so the support is read off by
thresholding ``|u|`` at several relative levels; for each, the stationarity
system on the candidate support is solved exactly and the KKT certificate
decides (to tol, or to tol plus the rounding floor: lqh.core.energy.Certificate).
The first candidate that certifies is returned; if none does, a
few KKT-driven support corrections follow (a vertex whose true value is
1e-12 is invisible to an interior point at 1e-10), and if the certificate
still fails the status is "inaccurate".
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lqh.core.energy import floor_operators, kkt_certificate, objective
from lqh.errors import SolverError
from lqh.solvers.base import Outcome, polish_support, refine_support


class ClarabelBackend:
    name = "clarabel"

    def __init__(self, tol=1e-10):
        self.tol = tol
        self.raw_objective = self.raw_u = None

    def solve(self, prob):
        try:
            import clarabel
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise SolverError("the clarabel solver is not installed; pip install 'lqh[test]' "
                              "or pip install clarabel") from exc
        free, k = prob.free, len(prob.free)
        u = np.zeros(prob.n)
        u[prob.C] = prob.p
        if k == 0:
            return Outcome(u, 0, "solved")
        QFF = prob.Q[free][:, free]
        c = prob.Q[free][:, prob.C] @ prob.p
        lw = prob.lam * prob.w[free]
        P = sp.triu(2.0 * sp.bmat([[QFF, -QFF], [-QFF, QFF]]), format="csc")
        q = np.concatenate([2 * c + lw, -2 * c + lw])
        A = -sp.identity(2 * k, format="csc")
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = self.tol
        st.max_iter = 500
        solver = clarabel.DefaultSolver(P, q, A, np.zeros(2 * k), [clarabel.NonnegativeConeT(2 * k)], st)
        sol = solver.solve()
        x = np.asarray(sol.x)
        uf = x[:k] - x[k:]
        u_raw = u.copy()
        u_raw[free] = uf
        self.raw_u = u_raw                  # the interior point itself, for references that evaluate it
        self.raw_objective = objective(prob.Q, prob.w, prob.lam, u_raw)
        scale = max(np.abs(uf).max(), np.abs(prob.p).max())
        ops = floor_operators(prob.Q, prob.E)

        def measure(v):        # the certificate's measure: the KKT residual beyond the rounding floor
            return kkt_certificate(prob.Q, prob.w, prob.lam, v, free, *ops).beyond_floor
        best, best_res = u_raw, np.inf
        for rel in (1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3):
            cand = polish_support(prob, u_raw, np.abs(uf) <= rel * scale)
            res = measure(cand)
            if res < best_res:
                best, best_res = cand, res
            if res <= prob.tol:
                break
        if best_res > prob.tol:
            best, _ = refine_support(prob, best)
            best_res = measure(best)
        status = "solved" if best_res <= prob.tol else "inaccurate"
        msg = "" if status == "solved" else f"no rounding of the interior point certified (KKT {best_res:.2e})"
        return Outcome(best, int(sol.iterations), status, msg)
