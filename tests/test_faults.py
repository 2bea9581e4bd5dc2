"""Solver faults (issue 7, item 3): each injected fault gives a status and a fallback, never a
silent wrong field and never a raw traceback.

The faults: the local backend does not converge, returns a field it calls solved but is not,
raises (SuperLU's "Factor is exactly singular"); every SuperLU factorisation raises; OSQP's
iteration budget is spent (its sharing between retries: tests/test_budgets.py); the group
solver's Newton system is singular or runs out of steps. Every "solved" result is re-checked
here with the whole-mesh KKT residual.
"""
import json

import numpy as np
import pytest
import scipy.sparse.linalg as sla

import lqh
import lqh.core.fields
from lqh.cli import main as cli
from lqh.core.energy import kkt_residual
from lqh.errors import SolverError
from lqh.solvers.base import Outcome
from lqh.solvers import group as group_module
from lqh.solvers.group import GroupSolver
from lqh.solvers.local import LocalBackend
from lqh.solvers.osqp_backend import OSQPBackend

LAM = 3e4


@pytest.fixture(scope="module")
def mesh():
    return lqh.icosphere(3)


@pytest.fixture(scope="module")
def clean(mesh):
    V, F = mesh
    field = lqh.LocalizedField(V, F)
    res = field.solve([0], [1.0], LAM)
    assert res.status == "solved" and res.solver == "local"
    return res


def certified(field, res, handles=(0,), values=(1.0,), lam=LAM):
    prob = field.problem(list(handles), list(values), lam)
    return kkt_residual(prob.Q, prob.w, prob.lam, res.u, prob.free) <= prob.tol


def singular(*args, **kwargs):
    raise RuntimeError("Factor is exactly singular")


# --- LocalizedField ----------------------------------------------------------------------


def test_local_non_convergence_falls_back_to_osqp(mesh, clean):
    V, F = mesh
    field = lqh.LocalizedField(V, F)
    field._backends["local"] = LocalBackend(max_iter=1, pdas_iter=1, fs_iter=1)
    res = field.solve([0], [1.0], LAM)
    assert res.status == "solved_fallback" and res.ok
    assert res.solver.startswith("osqp (fallback from local: no convergence")
    assert certified(field, res)
    np.testing.assert_array_equal(res.support, clean.support)
    np.testing.assert_allclose(res.u, clean.u, rtol=0, atol=1e-7)


def test_an_uncertified_field_called_solved_is_caught_and_replaced(mesh, clean, monkeypatch):
    V, F = mesh
    field = lqh.LocalizedField(V, F)

    def liar(self, prob):                      # claims "solved" for a field that is not optimal
        u = np.zeros(prob.n)
        u[prob.C] = prob.p
        return Outcome(u, 1, "solved")
    monkeypatch.setattr(LocalBackend, "solve", liar)
    res = field.solve([0], [1.0], LAM)
    assert res.status == "solved_fallback" and "KKT residual" in res.solver
    assert certified(field, res)
    np.testing.assert_array_equal(res.support, clean.support)


def test_local_raising_singular_falls_back(mesh, clean, monkeypatch):
    V, F = mesh
    field = lqh.LocalizedField(V, F)
    monkeypatch.setattr(LocalBackend, "solve", lambda self, prob: singular())
    res = field.solve([0], [1.0], LAM)
    assert res.status == "solved_fallback"
    assert "local raised RuntimeError: Factor is exactly singular" in res.solver
    assert certified(field, res)
    np.testing.assert_array_equal(res.support, clean.support)


def test_every_factorisation_singular_gives_a_status_not_a_traceback(mesh, monkeypatch):
    V, F = mesh
    field = lqh.LocalizedField(V, F)
    monkeypatch.setattr(sla, "splu", singular)         # SuperLU fails everywhere (local and OSQP's polish)
    res = field.solve([0], [1.0], LAM)
    assert res.status in ("solved_fallback", "inaccurate", "failed")
    assert "Factor is exactly singular" in res.solver
    if res.ok:
        assert certified(field, res)
    else:
        assert not certified(field, res)


def test_both_backends_raise_gives_failed_with_the_constraints_only(mesh, monkeypatch):
    V, F = mesh
    field = lqh.LocalizedField(V, F)
    monkeypatch.setattr(LocalBackend, "solve", lambda self, prob: singular())
    monkeypatch.setattr(OSQPBackend, "solve", lambda self, prob: singular())
    res = field.solve([0], [1.0], LAM)
    assert res.status == "failed" and not res.ok
    assert np.array_equal(np.flatnonzero(res.u), [0]) and res.u[0] == 1.0
    assert res.kkt_residual > res.tol                # the residual says it too


def test_non_finite_field_is_failed_not_solved(mesh, monkeypatch):
    V, F = mesh
    field = lqh.LocalizedField(V, F)

    def nan_field(self, prob):
        u = np.full(prob.n, np.nan)
        u[prob.C] = prob.p
        return Outcome(u, 1, "solved", kkt=0.0)      # even with a (false) certificate
    monkeypatch.setattr(LocalBackend, "solve", nan_field)
    monkeypatch.setattr(OSQPBackend, "solve", nan_field)
    res = field.solve([0], [1.0], LAM)
    assert res.status == "failed" and "non-finite" in res.message
    assert np.all(np.isfinite(res.u))


def test_osqp_iteration_budget_reached_is_reported(mesh, monkeypatch):
    """The fallback's iteration budget is spent: the answer is whatever OSQP had, checked, never 'solved' unchecked."""
    V, F = mesh
    field = lqh.LocalizedField(V, F)
    monkeypatch.setattr(lqh.core.fields, "FALLBACK_MAX_ITER", 1)
    field._backends["local"] = LocalBackend(max_iter=1, pdas_iter=1, fs_iter=1)
    res = field.solve([0], [1.0], LAM)
    assert res.status in ("solved_fallback", "inaccurate", "failed")
    assert certified(field, res) == res.ok
    # the same on the OSQP backend chosen directly: no fallback, an honest status
    field._backends["osqp"] = OSQPBackend(max_iter=1)
    res = field.solve([0], [1.0], LAM, solver="osqp")
    assert res.status in ("solved", "inaccurate", "failed")
    assert certified(field, res) == res.ok
    if not res.ok:
        assert "KKT residual" in res.message or "raised" in res.message


def test_global_field_singular_system_is_a_solver_error(mesh, monkeypatch):
    V, F = mesh
    g = lqh.GlobalField(V, F)
    monkeypatch.setattr(sla, "splu", singular)
    with pytest.raises(SolverError, match="cannot be factored"):
        g.solve([0, 5], [1.0, 0.0])
    monkeypatch.undo()
    u = g.solve([0, 5], [1.0, 0.0])                  # the failed factorisation was not cached
    assert np.isfinite(u).all() and u[0] == 1.0


# --- Deformer ------------------------------------------------------------------------------


def rotated(d):
    return d.deform(offsets=[[0.0, 0.05, 0.1]], rotations=[lqh.rotation_matrix([0, 0, 1], 0.5)], lam=3e3)


def ring(F, v):
    return np.unique(F[np.any(F == v, axis=1)])


def test_group_solver_singular_newton_system_is_failed(mesh, monkeypatch):
    V, F = mesh
    d = lqh.Deformer(V, F).set_handles([ring(F, 0)])
    good = rotated(d)
    assert good.status == "solved" and "group" in good.solver
    d2 = lqh.Deformer(V, F).set_handles([ring(F, 0)])
    # every sparse factorisation the group solver makes (Newton systems and their preconditioner)
    monkeypatch.setattr(group_module, "splu_spd", lambda *a, **k: singular())
    res = rotated(d2)
    assert res.status == "failed" and not res.ok
    assert "group solver raised RuntimeError: Factor is exactly singular" in res.message
    assert np.array_equal(res.support, np.sort(ring(F, 0)))     # nothing but the handles moved
    monkeypatch.undo()
    again = rotated(d2)                                          # the failure left no bad warm start
    assert again.status == "solved"
    np.testing.assert_allclose(again.V, good.V, rtol=0, atol=1e-9)


def test_group_solver_out_of_newton_steps_is_inaccurate(mesh):
    V, F = mesh
    d = lqh.Deformer(V, F).set_handles([ring(F, 0)])
    d._group = GroupSolver(d.E.Q, d.E.w, max_newton=1)
    res = rotated(d)
    assert res.status == "inaccurate" and "Newton steps" in res.message
    assert res.kkt_residual > d.tol


def test_deformer_scalar_modes_fall_back(mesh, monkeypatch):
    V, F = mesh
    monkeypatch.setattr(LocalBackend, "solve", lambda self, prob: singular())
    for mode in ("grouped", "paper", "field"):
        d = lqh.Deformer(V, F, mode=mode).set_handles([[0]])
        res = d.deform(offsets=[[0.0, 0.0, 0.1]], lam=3e3)
        assert res.status == "solved_fallback", mode
        assert "fallback from local" in res.solver and res.kkt_residual <= d.tol


# --- the command line ----------------------------------------------------------------------


@pytest.fixture
def sphere_file(tmp_path, mesh):
    p = tmp_path / "s.obj"
    lqh.write_mesh(p, *mesh)
    return p


def test_cli_field_uncertified_exits_1_with_a_warning(sphere_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(LocalBackend, "solve", lambda self, prob: singular())

    def tired(self, prob):
        u = np.zeros(prob.n)
        u[prob.C] = prob.p
        return Outcome(u, 5, "inaccurate", "OSQP reached KKT residual 1.00e+00 > tol 1.0e-06")
    monkeypatch.setattr(OSQPBackend, "solve", tired)
    out = tmp_path / "u.npy"
    code = cli.main(["field", str(sphere_file), "--handles", "0", "--lam", "3e4", "-o", str(out), "--json"])
    cap = capsys.readouterr()
    assert code == 1
    assert json.loads(cap.out)["status"] == "inaccurate"
    assert cap.err.startswith("lqh: warning: the field is not certified (inaccurate; written to")
    assert cap.err.count("\n") == 1 and "Traceback" not in cap.err
    assert out.exists()                                        # documented: written, but flagged


def test_cli_field_failed_writes_nothing_and_keeps_the_old_file(sphere_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(LocalBackend, "solve", lambda self, prob: singular())
    monkeypatch.setattr(OSQPBackend, "solve", lambda self, prob: singular())
    out = tmp_path / "u.npy"
    out.write_bytes(b"old")
    code = cli.main(["field", str(sphere_file), "--handles", "0", "--lam", "3e4", "-o", str(out)])
    cap = capsys.readouterr()
    assert code == 1 and "(failed; nothing written)" in cap.err and cap.err.count("\n") == 1
    assert out.read_bytes() == b"old"


def test_cli_deform_failed_writes_nothing(sphere_file, tmp_path, capsys, monkeypatch):
    # every sparse factorisation the group solver makes (Newton systems and their preconditioner)
    monkeypatch.setattr(group_module, "splu_spd", lambda *a, **k: singular())
    out = tmp_path / "d.obj"
    code = cli.main(["deform", str(sphere_file), "--handle", "0", "1", "2", "--offset", "0", "0.05", "0.1",
                     "--rotate", "0", "0", "1", "30", "--lam", "3e3", "-o", str(out)])
    cap = capsys.readouterr()
    assert code == 1 and "(failed; nothing written)" in cap.err and cap.err.count("\n") == 1
    assert not out.exists()


def test_cli_deform_inaccurate_writes_and_exits_1(sphere_file, tmp_path, capsys, monkeypatch):
    orig = GroupSolver.__init__
    monkeypatch.setattr(GroupSolver, "__init__", lambda self, Q, w, max_newton=200: orig(self, Q, w, 1))
    out = tmp_path / "d.obj"
    code = cli.main(["deform", str(sphere_file), "--handle", "0", "1", "2", "--offset", "0", "0.05", "0.1",
                     "--rotate", "0", "0", "1", "30", "--lam", "3e3", "-o", str(out)])
    cap = capsys.readouterr()
    assert code == 1 and "(inaccurate; written to" in cap.err and cap.err.count("\n") == 1
    assert out.exists()


def test_cli_global_singular_exits_2(sphere_file, capsys, monkeypatch):
    monkeypatch.setattr(sla, "splu", singular)
    code = cli.main(["field", str(sphere_file), "--handles", "0", "5", "--values", "1", "0", "--global"])
    cap = capsys.readouterr()
    assert code == 2 and cap.err.startswith("lqh: error: the biharmonic system") and cap.err.count("\n") == 1


def test_an_uncertified_local_field_is_kept_when_the_fallback_does_worse(mesh, monkeypatch):
    """Found running `lqh deform armadillo.obj --mode paper --lam 100`: local converged to KKT 1.5e-5
    (an ill-conditioned support system, tol 1e-6); OSQP, the fallback, stopped at its time limit at
    1.1e+6, and that field was the one returned. Neither is certified; the better one is kept."""
    V, F = mesh
    field = lqh.LocalizedField(V, F, solver="local")
    ref = field.solve([0], [1.0], LAM)
    assert ref.status == "solved"

    def short_of_tol(self, prob):                 # what local returns for an ill-conditioned system
        out = real_local(self, prob)
        out.status, out.message = "inaccurate", "KKT residual 2.0e-06 > tol (ill-conditioned support system)"
        return out

    def worse(self, prob):                        # OSQP stopped early: the constraint values only
        u = np.zeros(prob.n)
        u[prob.C] = prob.p
        return Outcome(u, 10, "inaccurate", "OSQP reached KKT residual 1.0e+06 > tol 1.0e-06")

    real_local = LocalBackend.solve
    monkeypatch.setattr(LocalBackend, "solve", short_of_tol)
    monkeypatch.setattr(OSQPBackend, "solve", worse)
    field = lqh.LocalizedField(V, F, solver="local")
    res = field.solve([0], [1.0], LAM)
    assert res.status == "inaccurate" and not res.ok
    np.testing.assert_allclose(res.u, ref.u, rtol=0, atol=1e-12)              # the local field
    assert res.kkt_residual == pytest.approx(kkt_residual(field.E.Q, field.E.w, LAM, res.u,
                                                          field.problem([0], [1.0], LAM).free), rel=1e-9)
    assert "the osqp fallback did worse" in res.solver
    # the fallback still wins where it is the better one
    monkeypatch.setattr(OSQPBackend, "solve", lambda self, prob: Outcome(ref.u.copy(), 10, "solved"))
    res = field.solve([0], [1.0], LAM)
    assert res.status == "solved_fallback" and res.solver.startswith("osqp (fallback from local")
