"""Every real mesh in ../shared/meshes: local and OSQP against Clarabel.

Clarabel runs on a window around the supports (everything outside is held at
zero) so that it is affordable on 50k-vertex meshes; its answer is then
certified on the *whole* mesh by the KKT condition, so the window cannot hide
a wrong support. OSQP runs on the whole mesh, on the meshes small enough for it to converge
in reasonable time.
"""
import time

import numpy as np
import pytest

import lqh
from conftest import shared_mesh
from reference import assert_matches_reference
from lqh.solvers.local import lam_for_radius

MESHES = ["hemisphere.obj", "decimated-knight.off", "woody.obj", "spot.obj", "bunny.off", "fertility.off",
          "annulus.obj", "cheburashka.off", "camelhead.off", "armadillo.obj", "face.obj", "horse.ply"]


# Cases where double precision cannot certify 1e-6: camelhead's triangle areas
# span 1e-7..1e-3, so at this lam the rounding of u alone moves g_i = 2 (Q u)_i
# by more than 1e-6 * lam * w_i at the smallest vertices (refinement does not
# help: 2.3e-6 after 0, 1 or 3 steps). The product must then say so.
FLOATING_POINT_FLOOR = {("camelhead.off", "consistent", 500)}

# Cases where Clarabel cannot name the support. In the paper discretization at
# the 500 target, camelhead's support is 8,511 of 11,381 vertices; the local
# solver certifies it (whole-mesh KKT 9.3e-8, 947 iterations), and Clarabel's
# raw objective agrees to 4e-8, but no rounding of its iterate certifies
# (KKT 1.8e3 at tol 1e-10, 1.3e3 at 1e-8), nor does whole-mesh OSQP.
REFERENCE_CANNOT_ROUND = {("camelhead.off", "paper", 500)}


# The meshes above 7k vertices run with LQH_SLOW=1 (Clarabel needs 15-30 s on
# each of their larger windows).
BIG = {"cheburashka.off", "camelhead.off", "armadillo.obj", "face.obj", "horse.ply"}


@pytest.mark.parametrize("name", [pytest.param(m, marks=pytest.mark.slow) if m in BIG else m for m in MESHES])
@pytest.mark.parametrize("disc", ["consistent", "paper"])
def test_real_mesh_local_and_osqp_match_clarabel(name, disc):
    mesh = lqh.read_mesh(shared_mesh(name))
    V, F = mesh.V, mesh.F
    handle = int(np.argmin(np.linalg.norm(V - V[0] - 0.5 * (V.mean(axis=0) - V[0]), axis=1)))
    local = lqh.LocalizedField(V, F, "biharmonic", disc, solver="local")
    osqp = lqh.LocalizedField(V, F, "biharmonic", disc, solver="osqp", E=local.E)
    sizes = []
    for target in (40, 150, 500):         # support sizes, roughly, via the scaling law
        frac = min(0.5, np.sqrt(target / (np.pi * mesh.n_vertices)))
        lam = lam_for_radius(local.E, handle, 1.0, frac * np.sqrt(local.E.area))
        if (name, disc, target) in FLOATING_POINT_FLOOR:
            res = local.backend("local").solve(local.problem([handle], [1.0], lam))
            # never claimed as solved; the residual it got to is reported (the field layer keeps
            # this field when the whole-mesh fallback ends further from the optimum)
            assert res.status == "inaccurate" and res.kkt is not None and res.kkt > 1e-6
            continue
        res = local.solve([handle], [1.0], lam)
        assert res.status == "solved", res.message
        assert res.kkt_residual <= 1e-6
        prob = local.problem([handle], [1.0], lam)
        assert_matches_reference(prob, res.u, window_rings=8,
                                 reference_cannot_round=(name, disc, target) in REFERENCE_CANNOT_ROUND)
        sizes.append(len(res.support))
        if mesh.n_vertices > 7000 or (target == 500 and mesh.n_vertices > 4000):
            # Whole-mesh OSQP is a baseline, not a reference: on the larger meshes it
            # needs minutes and often ends "inaccurate" (camelhead: 210 s, KKT 2e2).
            continue
        ro = osqp.solve([handle], [1.0], lam)
        assert ro.status == "solved" and ro.kkt_residual <= 1e-6
        np.testing.assert_array_equal(ro.support, res.support)
        assert abs(ro.objective - res.objective) <= 1e-6 * abs(res.objective)
    assert sizes == sorted(sizes) and sizes[-1] > sizes[0]
