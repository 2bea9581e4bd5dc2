"""``lqh bench --large``: cold and warm solves of large influence regions against a lower bound.

One row per (mesh, target support): supports of about 1k, 5k, 20k, 50k and 100k
vertices (those up to 70% of the mesh) on a generated icosphere of 163,842
vertices and on the meshes given on the command line. One handle
(:func:`lqh.bench.solver.pick_handle`), ``p = 1``, the biharmonic energy in
the consistent discretization, ``lam`` calibrated by local solves.

Columns (wall clock, this process; one run each unless ``repeats`` says more,
then the median):

* support – vertices of the certified field's support;
* cold – a fresh :class:`~lqh.core.fields.LocalizedField` on the built
  energy, one solve;
* warm lam+10% / warm p+5% – a re-solve of the cold field's backend after
  ``lam`` grew by 10%, and (from the optimum at the original values) after
  ``p`` grew by 5%;
* lower bound – one SuperLU factor-and-solve of ``Q_SS x = rhs`` on the
  support (as ``lqh bench``), and the same with CHOLMOD (cvxopt, when
  installed), which is what the large-region method factors with;
* ratio – cold over each lower bound; warm/cold for the lam step;
* iterations and factorisations of the cold solve.
"""
from __future__ import annotations

import gc
import sys
import time

import numpy as np

from lqh.bench.solver import ENERGY, DISCRETIZATION, calibrate_lam, fmt_ms, fmt_ratio, pick_handle
from lqh.core.energy import build_energy
from lqh.core.fields import LocalizedField
from lqh.solvers import interior
from lqh.solvers.base import splu_spd

#: target supports of the large benchmark (each run where it is below MAX_FRACTION of the mesh)
TARGETS = (1_000, 5_000, 20_000, 50_000, 100_000)
MAX_FRACTION = 0.7
#: the generated mesh: icosphere(7), 163,842 vertices
GENERATED_LEVEL = 7
#: calibration solves per target (each is a cold solve of about the target's size)
CALIBRATION_STEPS = 6

__all__ = ["TARGETS", "run_large", "format_large", "format_table", "default_large_workloads", "run_command", "timed"]


def default_large_workloads(meshes=(), names=()):
    """[(name, loader)]: the generated icosphere, then the given meshes (lqh.Mesh objects)."""
    from lqh.core.shapes import icosphere
    out = [(f"icosphere({GENERATED_LEVEL})", lambda: icosphere(GENERATED_LEVEL))]
    for m, nm in zip(meshes, names):
        out.append((str(nm), (lambda m=m: (m.V, m.F))))
    return out


def timed(fn, repeats=1):
    """``(seconds, fn())``: the median of ``repeats`` timed calls (after a garbage collection each)."""
    times, out = [], None
    for _ in range(max(1, repeats)):
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def lower_bounds(E, res, handle, p, lam, repeats=1):
    """(SuperLU, CHOLMOD or None) seconds of one factor-and-solve of the support system."""
    C = np.array([handle])
    S = np.setdiff1d(res.support, C)
    if not S.size:
        return 0.0, 0.0
    A = E.Q[S][:, S].tocsr()
    A.sort_indices()
    rhs = -(E.Q[S][:, C] @ np.array([p])) - 0.5 * lam * E.w[S] * np.sign(res.u[S])
    t_lu, _ = timed(lambda: splu_spd(A.tocsc()).solve(rhs), repeats)
    t_ch = None
    if interior.available():
        t_ch, _ = timed(lambda: interior.SymbolicCholesky(A).solve(rhs), repeats)
    return t_lu, t_ch


def run_large(workloads, targets=TARGETS, repeats=1, p=1.0, progress=sys.stderr,
              calibration_steps=CALIBRATION_STEPS):
    """Benchmark each (name, loader) at each target support; returns ``{"rows": [...], "notes": [...]}``."""
    rows = []
    for name, load in workloads:
        V, F = load()
        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F, dtype=np.int64)
        n = len(V)
        E = build_energy(V, F, ENERGY, DISCRETIZATION)
        handle = pick_handle(V)
        calib = LocalizedField(V, F, ENERGY, DISCRETIZATION, "local", E=E)
        for target in targets:
            if target > MAX_FRACTION * n:
                continue
            if progress is not None:
                print(f"bench --large: {name} ({n:,} V), support ~{target:,}: calibrating lam ...",
                      file=progress, flush=True)
            lam, _, steps, _, within = calibrate_lam(E, calib, handle, p, target, max_steps=calibration_steps)

            def cold():
                f = LocalizedField(V, F, ENERGY, DISCRETIZATION, "local", E=E)
                return f, f.solve([handle], [p], lam)

            t_cold, (field, res) = timed(cold, repeats)
            # warm: lam +10% from the cold optimum; then p +5% from the optimum at the original values
            t0 = time.perf_counter()
            r_lam = field.solve([handle], [p], 1.1 * lam)
            t_lam = time.perf_counter() - t0
            field.solve([handle], [p], lam)
            t0 = time.perf_counter()
            r_p = field.solve([handle], [1.05 * p], lam)
            t_p = time.perf_counter() - t0
            lb_lu, lb_ch = lower_bounds(E, res, handle, p, lam, repeats=max(1, repeats))
            notes = []
            if not within:
                notes.append(f"lam calibration: support {res.support.size:,} not within 20% of {target:,} "
                             f"after {steps} solves")
            for label, r in (("cold", res), ("warm lam+10%", r_lam), ("warm p+5%", r_p)):
                if r.status != "solved":
                    notes.append(f"{label}: {r.status} by {r.solver}")
            rows.append(dict(mesh=name, n_vertices=n, handle=handle, p=p, target_support=target, lam=lam,
                             support=int(res.support.size), cold_s=t_cold, warm_lam_s=t_lam, warm_p_s=t_p,
                             lower_bound_s=lb_lu, lower_bound_cholmod_s=lb_ch,
                             ratio_lower_bound=t_cold / lb_lu if lb_lu else None,
                             ratio_lower_bound_cholmod=t_cold / lb_ch if lb_ch else None,
                             ratio_warm_lam_cold=t_lam / t_cold if t_cold else None,
                             iterations=res.iterations, factorizations=res.factorizations,
                             warm_lam_iterations=r_lam.iterations, warm_lam_factorizations=r_lam.factorizations,
                             warm_p_iterations=r_p.iterations, warm_p_factorizations=r_p.factorizations,
                             status=res.status, kkt=res.kkt_residual, solver=res.solver,
                             warm_status=[r_lam.status, r_p.status], notes=notes))
            if progress is not None:
                print(f"bench --large:   support {res.support.size:,}: cold {t_cold:.3g} s, "
                      f"{t_cold / lb_lu if lb_lu else float('nan'):.3g}x SuperLU's lower bound", file=progress,
                      flush=True)
        del calib, E
        gc.collect()
    notes = [f"{ENERGY} energy, {DISCRETIZATION} discretization, one handle at p = {p:g}; lam calibrated by "
             f"local solves (up to {calibration_steps}) to each target support.",
             "cold: a fresh field, one solve. warm lam+10%: the cold field re-solved at 1.1 lam; warm p+5%: "
             "from the optimum at lam, p * 1.05.",
             "lower bound: one factor + solve of Q_SS (S = the support minus the handle), SuperLU (as lqh bench) "
             "and CHOLMOD (cvxopt); ratio = cold / lower bound.",
             "large-region method (lqh.solvers.interior) for cold solves whose scaling-law guess has at least "
             f"{interior.SETTINGS.min_guess:,} vertices" + ("" if interior.available() else
                                                             "; cvxopt not installed: cholespy/SuperLU factors")]
    return {"rows": rows, "notes": notes}


def format_large(result):
    """The aligned text table and notes."""
    cols = ["mesh", "#V", "support", "cold", "warm lam+10%", "warm p+5%", "lower bd", "LB CHOLMOD",
            "cold/LB", "cold/LBch", "warm/cold", "iter", "fact"]
    body = []
    for r in result["rows"]:
        mark = "" if r["status"] == "solved" and all(s == "solved" for s in r["warm_status"]) else "?"
        body.append([r["mesh"], f"{r['n_vertices']:,}", f"{r['support']:,}", fmt_ms(r["cold_s"]) + mark,
                     fmt_ms(r["warm_lam_s"]), fmt_ms(r["warm_p_s"]), fmt_ms(r["lower_bound_s"]),
                     fmt_ms(r["lower_bound_cholmod_s"]), fmt_ratio(r["ratio_lower_bound"]),
                     fmt_ratio(r["ratio_lower_bound_cholmod"]), fmt_ratio(r["ratio_warm_lam_cold"]),
                     str(r["iterations"]), str(r["factorizations"])])
    return format_table(cols, body, result)


def format_table(cols, body, result):
    """An aligned table of ``body`` (rows of cells) under ``cols``, then ``result``'s notes and each
    row's own: the layout of the ``--large`` tables."""
    widths = [max(len(c), *(len(b[i]) for b in body)) if body else len(c) for i, c in enumerate(cols)]

    def line(cells):
        return "  ".join((f"{c:<{w}}" if i == 0 else f"{c:>{w}}") for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    out = [line(cols), line(["-" * w for w in widths])] + [line(b) for b in body]
    out.append("")
    out.append("times in ms; ? = a solve not certified (see the notes)")
    out += [f"note: {t}" for t in result["notes"]]
    for r in result["rows"]:
        out += [f"note: {r['mesh']} (support {r['support']:,}): {t}" for t in r["notes"]]
    return "\n".join(out)


def run_command(args, run, fmt):
    """A ``--large`` benchmark command: read the meshes first (a bad file fails before any work), run
    ``run(workloads)``, print the JSON or ``fmt``'s table."""
    import json
    from lqh.core.mesh import read_mesh
    meshes = [read_mesh(p) for p in args.meshes]
    result = run(default_large_workloads(meshes, list(args.meshes)))
    print(json.dumps(result) if args.json else fmt(result))
    return 0


def cmd_large(args):
    """``lqh bench --large [MESH ...]``."""
    return run_command(args, run_large, format_large)

