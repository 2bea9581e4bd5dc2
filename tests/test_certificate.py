"""The KKT certificate against the rounding floor (issue 18, item 4; docs/method.md).

A field is certified when at every free vertex its violation is within ``tol lam w_i`` plus
``f_i = gamma_{k_i+2} (|2Q| |u|)_i``, what double precision's rounding of ``g = 2 Q u`` may leave
(k_i the entries of row i). The classic residual is still reported; ``certified_by_floor`` says
when only the floor made the test pass.
"""
import json
import os
from fractions import Fraction

import numpy as np
import pytest
import scipy.sparse as sp

import lqh
from lqh.cli import main as cli
from lqh.core.energy import floor_gamma, kkt_certificate, kkt_residual, objective, rounding_gamma
from lqh.core.mesh import write_mesh
from lqh.core.shapes import grid
from lqh.solvers.base import Outcome
from lqh.solvers.clarabel_backend import ClarabelBackend
from lqh.solvers.local import LocalBackend
from lqh.solvers.osqp_backend import OSQPBackend

from conftest import shared_mesh


def mask(n=22, grade=2.0):
    """An open, curved 484-vertex sheet whose triangles shrink towards its middle (like a face
    mask's eyes and nose): areas over 2.5 orders of magnitude, so at lam = 1 (consistent) the
    rounding floor of the residual, relative to lam w_i, is far above tol."""
    V, F = grid(n, n, 2.0, 2.0, (-1.0, -1.0))
    x, y = V[:, 0], V[:, 1]
    V = np.column_stack([np.sign(x) * np.abs(x) ** grade, np.sign(y) * np.abs(y) ** grade, 0 * x])
    V[:, 2] = 0.4 * (1 - 0.5 * (V[:, 0] ** 2 + V[:, 1] ** 2))
    return V, F


def extended_objective(prob, u):
    """``u^T Q u + lam sum w |u|`` in extended precision (numpy's long double, 64-bit mantissa).

    At small lam the quadratic part is a sum of terms far larger than itself: on cheburashka at
    lam = 0.1, ``u^T (Q u)`` in doubles errs by 7.8e-8 against 0.0999 (the energy of the field is
    exact to 4e-10, its evaluation is not), so objectives are compared in long double."""
    ul = np.asarray(u, dtype=np.longdouble)
    Q = prob.Q.astype(np.longdouble)
    return ul @ (Q @ ul) + np.longdouble(prob.lam) * np.dot(prob.w.astype(np.longdouble), np.abs(ul))


def assert_matches_clarabel(prob, u, reference_cannot_certify=False):
    """The objective of ``u`` is at most 1e-8 above that of Clarabel's certified field (its interior point
    rounded to a support and polished), and not above that of its raw interior point (a feasible
    point, so an upper bound of the optimum; at small lam its accuracy is far coarser than 1e-8).

    ``reference_cannot_certify``: a problem where no rounding of Clarabel's interior point certifies
    (the whole-mesh horse, biharmonic: the objective of its raw interior point is 21 times the optimum's
    at lam = 1, 109 times at 0.1). ``u``
    must then still be at or below each of Clarabel's fields; the test asserts that the reference
    really fails, so the full comparison comes back by itself the day it does not."""
    ref = ClarabelBackend()
    out = ref.solve(prob)
    obj, obj_ref, obj_raw = extended_objective(prob, u), extended_objective(prob, out.u), extended_objective(prob, ref.raw_u)
    assert obj <= obj_raw * (1 + 1e-12), (float(obj), float(obj_raw))
    if reference_cannot_certify:
        assert out.status != "solved", "the reference certifies now: drop reference_cannot_certify"
        assert obj <= obj_ref * (1 + 1e-12), (float(obj), float(obj_ref))
        return
    assert out.status == "solved", out.message
    # Every u with u_C = p is feasible, so an objective below the reference's shows the reference off
    # the optimum, not u: certified at a rounding floor far above tol, two fields may differ by more
    # than 1e-8 (the camel head, biharmonic, lam 0.1: u 8.5e-8 below Clarabel's certified field)
    assert obj - obj_ref <= 1e-8 * abs(obj_ref), (float(obj), float(obj_ref))


def handle(V):
    return int(np.argmin(np.linalg.norm(V[:, :2] - [0.3, 0.2], axis=1)))


@pytest.fixture(scope="module")
def mask_case():
    V, F = mask()
    field = lqh.LocalizedField(V, F)
    h = handle(V)
    return V, F, field, h, field.solve([h], [1.0], 1.0)


def test_the_rounding_bound_of_a_sparse_product_holds_and_is_nearly_reached(rng):
    """``|fl(2 Q u)_i - (2 Q u)_i| <= gamma_k (|2Q| |u|)_i``, the error measured against exact rational
    arithmetic, on rows built to cancel (entries over 8 orders of magnitude, of both signs)."""
    n, k = 60, 25
    rows, cols, vals = [], [], []
    for i in range(n):
        cs = rng.choice(n, size=k, replace=False)
        rows += [i] * k
        cols += list(cs)
        vals += list(rng.standard_normal(k) * 10.0 ** rng.uniform(-4, 4, k))
    Q = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    Q.sort_indices()
    worst = 0.0
    for _ in range(20):
        u = rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3, n)
        g = 2.0 * (Q @ u)
        bound = rounding_gamma(np.diff(Q.indptr)) * (2.0 * (abs(Q) @ np.abs(u)))
        for i in range(n):
            lo, hi = Q.indptr[i], Q.indptr[i + 1]
            exact = 2 * sum(Fraction(float(a)) * Fraction(float(u[j])) for a, j in zip(Q.data[lo:hi], Q.indices[lo:hi]))
            err = abs(Fraction(float(g[i])) - exact)
            assert err <= Fraction(float(bound[i])), (i, float(err), bound[i])
            worst = max(worst, float(err) / bound[i])
    assert worst > 1e-3        # the bound is not vacuous: some rows come within 1000x of it
    # the certificate's own factor adds two roundings to the row's length
    np.testing.assert_array_equal(floor_gamma(Q), rounding_gamma(np.diff(Q.indptr) + 2))


def test_a_field_at_the_floor_is_solved_and_agrees_with_clarabel(mask_case):
    """The 484-vertex mask at lam = 1: the classic residual is above tol (rounding alone: the field
    is optimal), the floor certifies it, and Clarabel's objective agrees to 1e-8."""
    V, F, field, h, res = mask_case
    assert res.kkt_residual > res.tol                       # what the classic test refused
    assert res.status == "solved" and res.solver == "local" and res.ok
    assert res.certified_by_floor and res.kkt_floor > res.kkt_residual
    prob = field.problem([h], [1.0], 1.0)
    cert = kkt_certificate(prob.Q, prob.w, prob.lam, res.u, prob.free)
    assert cert.certifies(prob.tol) and cert.by_floor(prob.tol)
    assert cert.residual == pytest.approx(res.kkt_residual, rel=1e-9)
    assert kkt_residual(prob.Q, prob.w, prob.lam, res.u, prob.free) == pytest.approx(res.kkt_residual, rel=1e-9)
    assert_matches_clarabel(prob, res.u)
    assert res.objective == pytest.approx(objective(prob.Q, prob.w, prob.lam, res.u), rel=1e-12)


def test_a_field_above_the_floor_keeps_an_honest_status(mask_case, monkeypatch):
    """The optimum moved by 1e-3 on its support is beyond the floor: never "solved"; with a fallback
    that does worse still, the moved field is reported "inaccurate" with its residual."""
    V, F, field, h, res = mask_case
    prob = field.problem([h], [1.0], 1.0)
    moved = res.u.copy()
    moved[res.support] *= 1.0 + 1e-3
    moved[h] = 1.0
    cert = kkt_certificate(prob.Q, prob.w, prob.lam, moved, prob.free)
    assert not cert.certifies(prob.tol) and cert.beyond_floor > 10 * prob.tol
    monkeypatch.setattr(LocalBackend, "solve", lambda self, prob: Outcome(moved.copy(), 1, "solved"))
    monkeypatch.setattr(OSQPBackend, "solve", lambda self, prob: Outcome(np.where(np.arange(len(V)) == h, 1.0, 0.0),
                                                                         1, "inaccurate", "OSQP out of budget"))
    liar = lqh.LocalizedField(V, F, E=field.E)
    out = liar.solve([h], [1.0], 1.0)
    assert out.status == "inaccurate" and not out.ok and not out.certified_by_floor
    assert out.kkt_residual == pytest.approx(cert.residual, rel=1e-9)
    assert out.kkt_floor == pytest.approx(cert.floor, rel=1e-9)
    assert "beyond its rounding floor" in out.message


def test_the_cli_writes_a_field_at_the_floor_and_says_how_it_was_certified(tmp_path, capsys):
    V, F = mask()
    path = tmp_path / "mask.obj"
    write_mesh(path, V, F)
    h = handle(V)
    rows = {}
    for lam in (1.0, 1e4):
        out = tmp_path / f"u{lam:g}.npy"
        code = cli.main(["field", str(path), "--handles", str(h), "--lam", str(lam), "-o", str(out), "--json"])
        cap = capsys.readouterr()
        assert code == 0 and cap.err == ""
        rows[lam] = json.loads(cap.out)
        assert rows[lam]["status"] == "solved" and out.exists()
        assert isinstance(rows[lam]["kkt_floor"], float) and isinstance(rows[lam]["certified_by_floor"], bool)
    at_floor, classic = rows[1.0], rows[1e4]
    assert at_floor["kkt_residual"] > 1e-6 and at_floor["certified_by_floor"]
    assert at_floor["kkt_floor"] > at_floor["kkt_residual"]
    assert classic["kkt_residual"] <= 1e-6 and not classic["certified_by_floor"]
    code = cli.main(["field", str(path), "--handles", str(h), "--lam", "1"])
    cap = capsys.readouterr()
    assert code == 0 and "certified at its rounding floor" in cap.out


#: where Clarabel's interior point ends too far from the optimum for any rounding of it to certify
CLARABEL_CANNOT = {("horse.ply", "biharmonic")}
MESHES = ["hemisphere.obj", "decimated-knight.off", "woody.obj", "spot.obj", "bunny.off", "fertility.off",
          "annulus.obj", "cheburashka.off", "camelhead.off", "armadillo.obj", "face.obj", "horse.ply"]


@pytest.mark.slow
@pytest.mark.parametrize("energy", ["biharmonic", "harmonic"])
@pytest.mark.parametrize("name", MESHES)
def test_small_lam_on_every_shared_mesh_is_certified_and_matches_clarabel(name, energy):
    """lam = 1 and 0.1, consistent: the support is (nearly) the whole mesh and the floor is far above
    tol on most of these meshes. Certified, written by the CLI's rule (``ok``), and the objective
    within 1e-8 of Clarabel's."""
    mesh = lqh.read_mesh(shared_mesh(name))
    field = lqh.LocalizedField(mesh.V, mesh.F, energy=energy)
    for lam in (1.0, 0.1):
        res = field.solve([0], [1.0], lam)
        assert res.ok, (res.status, res.message, res.solver)
        prob = field.problem([0], [1.0], lam)
        assert kkt_certificate(prob.Q, prob.w, prob.lam, res.u, prob.free).certifies(prob.tol)
        assert_matches_clarabel(prob, res.u, reference_cannot_certify=(name, energy) in CLARABEL_CANNOT)


def test_the_large_region_method_certifies_at_the_floor_too(monkeypatch):
    """The mask through the interior point and its polish (lqh.solvers.interior, used for cold solves
    of large predicted regions; forced here): certified at the floor, the same field as the
    active-set method's."""
    from lqh.solvers import interior
    if not interior.available():
        pytest.skip("cvxopt is not installed")
    V, F = mask()
    h = handle(V)
    ref = lqh.LocalizedField(V, F).solve([h], [1.0], 1.0)
    monkeypatch.setattr(interior.SETTINGS, "min_guess", 1)
    monkeypatch.setattr(interior.SETTINGS, "max_guess_share", 1.0)
    calls = []
    real = interior.solve_cold
    monkeypatch.setattr(interior, "solve_cold", lambda *a, **k: calls.append(1) or real(*a, **k))
    res = lqh.LocalizedField(V, F).solve([h], [1.0], 1.0)
    assert calls and res.status == "solved" and res.solver == "local" and res.certified_by_floor
    np.testing.assert_array_equal(res.support, ref.support)
    np.testing.assert_allclose(res.u, ref.u, rtol=0, atol=1e-9)


@pytest.mark.parametrize("canonical", [False, True])
def test_a_deformation_at_the_floor_is_solved(mask_case, canonical):
    """The deformer takes the field's certificate, floor included: a field-mode drag at lam = 1 on
    the mask is the scalar field above times the offset, "solved" and certified by the floor (the
    canonical finish re-measures the re-solved field with the same certificate)."""
    from lqh.deform.deformer import Deformer
    V, F, field, h, res = mask_case
    d = Deformer(V, F, mode="field")
    d.set_handles([[h]])
    offset = np.array([0.0, 0.0, 0.05])[: V.shape[1]]
    d.move(0, offset)
    out = d.deform(lam=1.0, canonical=canonical)
    assert out.status == "solved" and out.ok and out.certified_by_floor
    assert out.kkt_residual > 1e-6                          # what the classic test alone refuses
    assert out.summary()["certified_by_floor"] is True
    np.testing.assert_allclose(out.U, np.outer(res.u, offset), atol=1e-9 * np.abs(offset).max())


def test_the_deform_cli_says_when_the_floor_certified_a_field(tmp_path, capsys):
    """The text line names the floor when the classic residual above tol was certified by it."""
    V, F = mask()
    path = tmp_path / "mask.obj"
    write_mesh(path, V, F)
    code = cli.main(["deform", str(path), "--handle", str(handle(V)), "--offset", "0", "0", "0.05", "--mode", "field",
                     "--lam", "1", "-o", str(tmp_path / "d.obj")])
    cap = capsys.readouterr()
    assert code == 0 and "solved" in cap.out and "(certified at its rounding floor)" in cap.out, cap.out + cap.err
