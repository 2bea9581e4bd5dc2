"""Independent references for the localized QP: Clarabel, whole mesh or windowed.

A windowed reference restricts the QP to a window (u = 0 outside) and solves
it by interior point; the whole-mesh KKT certificate then proves the window
did not cut the true support. The window only makes Clarabel affordable on
large meshes; it is not taken from the solver under test unless it is wide
enough to be certified.
"""
import numpy as np

from lqh.core.energy import kkt_residual, objective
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


def assert_matches_reference(prob, u, window_rings=None, tol=1e-6, reference_cannot_round=False):
    """u is optimal: KKT, same support and objective (1e-6 rel) as Clarabel.

    ``reference_cannot_round``: for a problem where Clarabel's interior point
    is known to end too far from the exact zeros for any rounding of it to
    certify, the support cannot be compared. ``u`` must then still hold the
    whole-mesh certificate and match Clarabel's raw objective to 1e-6 (the
    raw iterate meets ``u_C = p``, so its objective is an upper bound of the
    optimum). The test asserts that the reference really fails, so the full
    comparison comes back by itself the day it does not.
    """
    E = prob.E
    window = None
    if window_rings is not None:
        window = dilate(E, np.concatenate([np.flatnonzero(u), prob.C]), window_rings)
    u_ref, res_ref, raw_obj = clarabel_reference(prob, window)
    assert kkt_residual(prob.Q, prob.w, prob.lam, u, prob.free) <= tol
    obj = objective(prob.Q, prob.w, prob.lam, u)
    if reference_cannot_round:
        assert res_ref > tol, "the reference certifies now: drop reference_cannot_round"
        assert obj <= raw_obj * (1 + 1e-12) and abs(obj - raw_obj) <= 1e-6 * abs(raw_obj)
        return u_ref
    assert res_ref <= tol, f"reference not certified: KKT {res_ref:.2e}"
    obj_ref = objective(prob.Q, prob.w, prob.lam, u_ref)
    assert abs(obj - obj_ref) <= 1e-6 * abs(obj_ref)
    assert abs(obj - raw_obj) <= 1e-6 * abs(raw_obj)            # Clarabel's own, unpolished
    np.testing.assert_array_equal(np.flatnonzero(u), np.flatnonzero(u_ref))
    return u_ref


def clarabel_group_reference(E, C, P, lam, free, tol=1e-10):
    """Clarabel with second-order cones for the group problem; returns (U, objective).

    ``min sum_k U_k^T Q U_k + lam sum_i w_i t_i``, ``||U_i|| <= t_i``,
    ``U_C = P``: an interior point, independent of lqh's group solver.
    """
    import clarabel
    import scipy.sparse as sp

    n, D = E.n, P.shape[1]
    k = len(free)
    QFF = E.Q[free][:, free]
    B = E.Q[free][:, C] @ P                       # (k, D)
    Pmat = sp.triu(sp.block_diag([sp.kron(2.0 * QFF, sp.identity(D)), sp.csc_matrix((k, k))]), format="csc")
    q = np.concatenate([2.0 * B.ravel(), lam * E.w[free]])
    rows, cols = [], []
    for i in range(k):                            # cone i: (t_i, u_i1 .. u_iD)
        base = i * (D + 1)
        rows.append(base)
        cols.append(k * D + i)
        for a in range(D):
            rows.append(base + 1 + a)
            cols.append(i * D + a)
    A = sp.csc_matrix((-np.ones(len(rows)), (rows, cols)), shape=(k * (D + 1), k * D + k))
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = tol
    st.max_iter = 500
    cones = [clarabel.SecondOrderConeT(D + 1)] * k
    sol = clarabel.DefaultSolver(Pmat, q, A, np.zeros(k * (D + 1)), cones, st).solve()
    x = np.asarray(sol.x)
    U = np.zeros((n, D))
    U[C] = P
    U[free] = x[:k * D].reshape(k, D)
    obj = float(np.einsum("ij,ij->", U, E.Q @ U) + lam * np.dot(E.w, np.sqrt((U ** 2).sum(axis=1))))
    return U, obj


def group_kkt(E, lam, U, free):
    """Whole-mesh relative KKT residual of the group problem, written out independently."""
    G = 2.0 * (E.Q @ U)
    worst = 0.0
    for i in free:
        lw = lam * E.w[i]
        nu = np.linalg.norm(U[i])
        if nu > 0:
            r = np.linalg.norm(G[i] + lw * U[i] / nu) / lw
        else:
            r = max(np.linalg.norm(G[i]) - lw, 0.0) / lw
        worst = max(worst, r)
    return worst
