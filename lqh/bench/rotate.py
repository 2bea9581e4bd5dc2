"""``lqh bench --large --rotate``: rotations over large regions (the group solver) against a lower bound.

One row per (mesh, target support): supports of about 1k, 5k, 20k and 50k
vertices (those up to 70% of the mesh) on the generated icosphere of
``lqh bench --large`` and on the meshes given on the command line. The handle
is the 200 vertices nearest :func:`lqh.bench.solver.pick_handle` (a 50th of
the mesh on smaller ones), turned 10 degrees about the z axis through its
centroid; biharmonic energy, consistent discretization, grouped mode. lam is
calibrated by scalar solves of the field of the handle displacements'
lengths (the group solver's own guess), so the group support lands near the
target, not on it.

Columns (wall clock, this process, one run each):

* support – the vertices the certified rotation moves (handles included);
* cold – a fresh :class:`~lqh.deform.deformer.Deformer` on the built energy,
  one ``deform(lam=..., rotations=...)``: the scalar guess and the group solve;
* warm +2 deg – the same deformer turned on to 12 degrees at the same lam (a
  drag step); warm lam+10% – from the optimum at 10 degrees, lam * 1.1;
* lower bound – one factor-and-solve of ``Q_SS X = rhs`` with the field's
  non-zero columns (S = the support without the handles), SuperLU and CHOLMOD
  (cvxopt): no method that solves the support system once can beat it;
* the ratios cold / lower bound and warm / cold, and the cold solve's Newton steps.
"""
from __future__ import annotations

import sys

import numpy as np

from lqh.bench.large import MAX_FRACTION, format_table, run_command, timed
from lqh.bench.solver import DISCRETIZATION, ENERGY, calibrate_lam, fmt_ms, fmt_ratio, pick_handle
from lqh.core.energy import build_energy
from lqh.core.fields import LocalizedField
from lqh.deform.deformer import Deformer, rotation_matrix
from lqh.solvers import interior
from lqh.solvers.base import splu_spd

__all__ = ["ROTATION_TARGETS", "handle_patch", "run_rotations", "format_rotations", "cmd_rotate"]

#: target supports of the rotation rows (each run where it is below MAX_FRACTION of the mesh)
ROTATION_TARGETS = (1_000, 5_000, 20_000, 50_000)
#: handle vertices (at most a 50th of the mesh)
HANDLE_SIZE = 200
#: the rotation: degrees about the z axis, and the drag step after it
ANGLE, STEP = 10.0, 2.0
#: calibration solves per target (scalar fields of about the target's size)
CALIBRATION_STEPS = 6


def handle_patch(V, size=HANDLE_SIZE):
    """The ``size`` vertices nearest :func:`pick_handle`'s vertex (at most a 50th of the mesh)."""
    V = np.asarray(V, dtype=np.float64)
    centre = pick_handle(V)
    k = max(1, min(size, len(V) // 50))
    return np.sort(np.argsort(np.linalg.norm(V - V[centre], axis=1), kind="stable")[:k])


def group_lower_bounds(E, U, support, handles):
    """(SuperLU, CHOLMOD or None) seconds of one factor-and-solve of ``Q_SS X = -Q_SC U_C`` with the
    non-zero columns of ``U``: the support system the group problem has to solve at least once."""
    S = np.setdiff1d(support, handles)
    cols = np.flatnonzero(np.any(U != 0, axis=0))
    if not S.size or not cols.size:
        return 0.0, 0.0
    A = E.Q[S][:, S].tocsr()
    A.sort_indices()
    rhs = -(E.Q[S][:, handles] @ U[handles][:, cols])
    t_lu, _ = timed(lambda: splu_spd(A.tocsc()).solve(rhs))
    t_ch = timed(lambda: interior.SymbolicCholesky(A).solve(rhs))[0] if interior.available() else None
    return t_lu, t_ch


def _calibrate(V, F, E, H, R, target):
    """(group lam, within tolerance, calibration steps): lam of the scalar field of the handle
    displacements' lengths with a support of ``target``, in the group problem's units."""
    d = Deformer(V, F, E=E).set_handles([H])
    d.move(0, rotation=R)
    norms = np.linalg.norm(d.handle_displacements(), axis=1)
    pmax = float(norms.max())
    field = LocalizedField(V, F, ENERGY, DISCRETIZATION, "local", E=E)
    lam_s, _, steps, _, within = calibrate_lam(E, field, H, norms / pmax, target, max_steps=CALIBRATION_STEPS)
    return lam_s * pmax / d.scale, within, steps


def _row(name, V, F, E, H, target, progress):
    R0 = rotation_matrix([0, 0, 1], np.deg2rad(ANGLE))
    R1 = rotation_matrix([0, 0, 1], np.deg2rad(ANGLE + STEP))
    lam, within, steps = _calibrate(V, F, E, H, R0, target)
    d = Deformer(V, F, E=E)

    def cold():
        d.set_handles([H])
        return d.deform(lam=lam, rotations=[R0])
    t_cold, res = timed(cold)
    t_lam, r_lam = timed(lambda: d.deform(lam=1.1 * lam, rotations=[R0]))
    d.deform(lam=lam, rotations=[R0])                       # back to the cold optimum
    t_step, r_step = timed(lambda: d.deform(lam=lam, rotations=[R1]))
    lb_lu, lb_ch = group_lower_bounds(E, res.U / d.scale, res.support, H)
    notes = []
    if not within:
        notes.append(f"lam calibration: the scalar guess's support not within 20% of {target:,} after {steps} solves")
    for label, r in (("cold", res), ("warm +2 deg", r_step), ("warm lam+10%", r_lam)):
        if r.status != "solved":
            notes.append(f"{label}: {r.status} ({r.message})")
    if progress is not None:
        print(f"bench --large --rotate:   support {res.support.size:,}: cold {t_cold:.3g} s, "
              f"{t_cold / lb_lu if lb_lu else float('nan'):.3g}x SuperLU's lower bound", file=progress, flush=True)
    return dict(mesh=name, n_vertices=len(V), handles=len(H), target_support=target, lam=lam,
                support=int(res.support.size), cold_s=t_cold, warm_step_s=t_step, warm_lam_s=t_lam,
                lower_bound_s=lb_lu, lower_bound_cholmod_s=lb_ch,
                ratio_lower_bound=t_cold / lb_lu if lb_lu else None,
                ratio_lower_bound_cholmod=t_cold / lb_ch if lb_ch else None,
                ratio_warm_step_cold=t_step / t_cold if t_cold else None,
                ratio_warm_lam_cold=t_lam / t_cold if t_cold else None,
                newton=res.iterations, status=res.status, kkt=res.kkt_residual,
                warm_status=[r_step.status, r_lam.status], notes=notes)


def run_rotations(workloads, targets=ROTATION_TARGETS, progress=sys.stderr):
    """Benchmark a rotation of each (name, loader) at each target support; ``{"rows": [...], "notes": [...]}``."""
    rows = []
    for name, load in workloads:
        V, F = load()
        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F, dtype=np.int64)
        E = build_energy(V, F, ENERGY, DISCRETIZATION)
        H = handle_patch(V)
        for target in targets:
            if target > MAX_FRACTION * len(V):
                continue
            if progress is not None:
                print(f"bench --large --rotate: {name} ({len(V):,} V), support ~{target:,}: calibrating lam ...",
                      file=progress, flush=True)
            rows.append(_row(name, V, F, E, H, target, progress))
    notes = [f"{ENERGY} energy, {DISCRETIZATION} discretization, grouped mode; the {HANDLE_SIZE} vertices "
             f"nearest the bench handle (at most a 50th of the mesh) turned {ANGLE:g} degrees about z; lam "
             "calibrated on the scalar field of the handle displacements' lengths.",
             f"cold: a fresh Deformer, one deform. warm +{STEP:g} deg: turned to {ANGLE + STEP:g} degrees at "
             "the same lam; warm lam+10%: from the cold optimum, 1.1 lam.",
             "lower bound: one factor + solve of Q_SS X = rhs with the field's non-zero columns (S = the support "
             "minus the handles), SuperLU and CHOLMOD (cvxopt); ratio = cold / lower bound."]
    return {"rows": rows, "notes": notes}


def format_rotations(result):
    """The aligned text table and notes."""
    cols = ["mesh", "#V", "support", "cold", "warm +2deg", "warm lam+10%", "lower bd", "LB CHOLMOD",
            "cold/LB", "cold/LBch", "step/cold", "lam/cold", "newton"]
    body = []
    for r in result["rows"]:
        mark = "" if r["status"] == "solved" and all(s == "solved" for s in r["warm_status"]) else "?"
        body.append([r["mesh"], f"{r['n_vertices']:,}", f"{r['support']:,}", fmt_ms(r["cold_s"]) + mark,
                     fmt_ms(r["warm_step_s"]), fmt_ms(r["warm_lam_s"]), fmt_ms(r["lower_bound_s"]),
                     fmt_ms(r["lower_bound_cholmod_s"]), fmt_ratio(r["ratio_lower_bound"]),
                     fmt_ratio(r["ratio_lower_bound_cholmod"]), fmt_ratio(r["ratio_warm_step_cold"]),
                     fmt_ratio(r["ratio_warm_lam_cold"]), str(r["newton"])])
    return format_table(cols, body, result)


def cmd_rotate(args):
    """``lqh bench --large --rotate [MESH ...]``."""
    return run_command(args, run_rotations, format_rotations)
