"""Independent references for the localized QP: Clarabel, whole mesh or windowed.

A windowed reference restricts the QP to a window (u = 0 outside) and solves
it by interior point; the whole-mesh KKT certificate then proves the window
did not cut the true support. The window only makes Clarabel affordable on
large meshes; it is not taken from the solver under test unless it is wide
enough to be certified.
"""
import numpy as np

from lqh.energy import kkt_residual, objective
from lqh.solvers.base import Problem
from lqh.solvers.clarabel_backend import ClarabelBackend


def dilate(E, S, rings):
    A = E.L
    mask = np.zeros(E.n, dtype=bool)
    mask[S] = True
    for _ in range(rings):
        mask |= (A @ mask.astype(float)) != 0
    return np.flatnonzero(mask)


def clarabel_reference(prob, window=None):
    """Clarabel's certified solution; ``window`` (indices) restricts the unknowns."""
    sub = prob
    if window is not None:
        free = np.intersect1d(prob.free, window)
        sub = Problem(Q=prob.Q, w=prob.w, lam=prob.lam, C=prob.C, p=prob.p, free=free, tol=prob.tol,
                      key=("window", len(free)))
    backend = ClarabelBackend()
    out = backend.solve(sub)
    res = kkt_residual(prob.Q, prob.w, prob.lam, out.u, prob.free)   # whole-mesh certificate
    return out.u, res, backend.raw_objective


def assert_matches_reference(prob, u, window_rings=None, tol=1e-6):
    """u is optimal: KKT, same support and objective (1e-6 rel) as Clarabel."""
    E = prob.E
    window = None
    if window_rings is not None:
        window = dilate(E, np.concatenate([np.flatnonzero(u), prob.C]), window_rings)
    u_ref, res_ref, raw_obj = clarabel_reference(prob, window)
    assert res_ref <= tol, f"reference not certified: KKT {res_ref:.2e}"
    assert kkt_residual(prob.Q, prob.w, prob.lam, u, prob.free) <= tol
    obj = objective(prob.Q, prob.w, prob.lam, u)
    obj_ref = objective(prob.Q, prob.w, prob.lam, u_ref)
    assert abs(obj - obj_ref) <= 1e-6 * abs(obj_ref)
    assert abs(obj - raw_obj) <= 1e-6 * abs(raw_obj)            # Clarabel's own, unpolished
    np.testing.assert_array_equal(np.flatnonzero(u), np.flatnonzero(u_ref))
    return u_ref
