"""``lqh bench``: the exact local solver against whole-mesh OSQP, Clarabel and a lower bound.

One row per workload: a mesh, one handle, and a ``lam`` calibrated so that the
localized quasi-biharmonic field (``consistent`` discretization, handle value
``p = 1``) has a support of a target size: about 1,000 vertices (10% of the
mesh on meshes under 10,000 vertices), and on small enough meshes a second
row with a quarter of the mesh.

Columns (all wall-clock, median of a few repeats):

* set-up – :func:`lqh.core.energy.build_energy`, paid once per mesh;
* local cold – a fresh :class:`~lqh.core.fields.LocalizedField` (no warm state)
  reusing the built energy, one solve;
* local warm – a re-solve after the handle value changed by 5%, and after
  ``lam`` changed by 10%;
* OSQP cold / warm – the same with ``solver="osqp"`` on the whole mesh (its
  backend checks the KKT certificate and tightens its tolerance until it
  passes); its support is compared with local's;
* Clarabel – interior point on the whole mesh, rounded and certified;
* lower bound – one SuperLU factor-and-solve of the support-sized system
  ``Q_SS x = rhs`` (S = local's support without the handle), timed alone:
  no method that has to factor the support system once can beat it;
* the ratios of local cold to each of them, and the paper's time (Table 1,
  MOSEK, 2015) where it has one;
* with ``--warm``: an interactive drag (one field, then 20 warm solves with
  the handle value up 2% each), its median and max, and the median over
  local cold and over the lower bound of the same row.

:func:`run_bench` is the machinery (a list of :class:`Workload` in, a dict of
rows and notes out); :func:`default_workloads` builds the standard list;
:func:`format_table` and :func:`plot` present the result.
"""
from __future__ import annotations

import contextlib
import gc
import logging
import math
import resource
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lqh.core.demo import reference_meshes
from lqh.core.energy import build_energy
from lqh.errors import InputError, SolverError
from lqh.core.fields import LocalizedField
from lqh.solvers.base import splu_spd
from lqh.solvers.local import lam_for_radius

__all__ = ["Workload", "default_workloads", "run_bench", "format_table", "plot", "peak_rss_mb",
           "PAPER_TABLE1", "OSQP_LIMIT", "CLARABEL_LIMIT", "CLARABEL_QUICK_LIMIT", "LARGE_LIMIT"]

#: Paper Table 1 (MOSEK, C++, 2.33 GHz 4-core, 2015): name, #V, #F, seconds.
PAPER_TABLE1 = (("Woody", 694, 1267, 5.9), ("Dragon", 2734, 5429, 107.8),
                ("Dina", 4434, 8864, 740.8), ("Face", 4708, 9162, 536.6))
#: Whole-mesh OSQP is skipped above this many vertices (its cost grows with the mesh, not the support).
OSQP_LIMIT = 50_000
#: Clarabel is skipped above this many vertices (above CLARABEL_QUICK_LIMIT with --quick).
CLARABEL_LIMIT = 20_000
CLARABEL_QUICK_LIMIT = 5_000
#: The quarter-of-the-mesh run is done only on meshes up to this many vertices. Above it
#: the support has over 3,000 vertices, a large region: ``lqh bench --large``
#: (:mod:`lqh.bench.large`) measures those, with the lower bounds that suit them.
LARGE_LIMIT = 12_000

ENERGY, DISCRETIZATION, P_VALUE = "biharmonic", "consistent", 1.0
DRAG_STEPS, DRAG_RATE = 20, 0.02     # --warm: an interactive drag of 20 steps at +2% each
SMALL_TARGET = 1000
TOLERANCE = 0.2          # the calibrated support must be within +-20% of the target
ICO_LABELS = {2: "162", 3: "642", 4: "2.5k", 5: "10k", 6: "40k", 7: "160k", 8: "640k"}


@dataclass
class Workload:
    """One mesh to benchmark. ``load()`` returns ``(V, F)``; meshes are loaded one at a time.

    name : row label; stands_in_for : the paper mesh this one replaces (or None);
    paper_seconds : the paper's time for that mesh (or None);
    large : also run the quarter-of-the-mesh support (when #V <= the large-run limit).
    """

    name: str
    load: object
    stands_in_for: str | None = None
    paper_seconds: float | None = None
    large: bool = True
    source: str = ""


def _grid_for(n_vertices):
    """A near-square grid with about ``n_vertices`` vertices and square cells."""
    nx = max(2, int(round(math.sqrt(n_vertices))))
    ny = max(2, int(round(n_vertices / nx)))
    return nx, ny


def _grid_loader(nx, ny):
    def load():
        from lqh.core.shapes import grid
        return grid(nx, ny, 1.0, (ny - 1) / (nx - 1))
    return load


def _ico_loader(k):
    def load():
        from lqh.core.shapes import icosphere
        return icosphere(k)
    return load


def _mesh_loader(mesh):
    return lambda: (mesh.V, mesh.F)


def default_workloads(quick=False, meshes=(), mesh_names=None):
    """The standard list: Table 1 sizes, icospheres k = 4..8, then ``meshes`` (lqh.Mesh objects).

    ``quick``: Woody, the 2.5k and 10k icospheres and the given meshes, no quarter-mesh runs.
    """
    out = []
    folder = reference_meshes()
    woody = folder / "woody.obj" if folder else Path("woody.obj (set LQH_MESHES)")
    for name, nv, nf, secs in PAPER_TABLE1:
        if quick and name != "Woody":
            continue
        if name == "Woody" and woody.exists():
            out.append(Workload(name, (lambda p=woody: _read(p)), None, secs, not quick, source=str(woody)))
            continue
        nx, ny = _grid_for(nv)
        out.append(Workload(f"{name} [grid {nx}x{ny}]", _grid_loader(nx, ny), name, secs, not quick,
                            source=f"lqh.grid({nx}, {ny}) standing in for {name} ({nv:,} V / {nf:,} F)"))
    for k in ((4, 5) if quick else (4, 5, 6, 7, 8)):
        out.append(Workload(f"icosphere-{ICO_LABELS[k]}", _ico_loader(k), large=not quick,
                            source=f"lqh.icosphere({k})"))
    names = mesh_names or [getattr(m, "path", None) or f"mesh{i}" for i, m in enumerate(meshes)]
    for m, nm in zip(meshes, names):
        out.append(Workload(Path(str(nm)).name, _mesh_loader(m), large=not quick, source=str(nm)))
    return out


def _read(path):
    from lqh.core.mesh import read_mesh
    m = read_mesh(path)
    return m.V, m.F


# ----- measurement helpers -------------------------------------------------------------
def _median_time(fn, repeats, budget):
    """Run ``fn`` up to ``repeats`` times (at least once, fewer if ``budget`` seconds are spent).

    Returns (median seconds, last result, all times).
    """
    times, out = [], None
    start = time.perf_counter()
    for _ in range(max(1, repeats)):
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() - start > budget:
            break
    return float(np.median(times)), out, times


def pick_handle(V):
    """The vertex nearest the bounding-box centre moved a quarter of the longest extent toward +axis."""
    V = np.asarray(V, dtype=np.float64)
    lo, hi = V.min(axis=0), V.max(axis=0)
    target = 0.5 * (lo + hi)
    ax = int(np.argmax(hi - lo))
    target[ax] += 0.25 * (hi[ax] - lo[ax])
    return int(np.argmin(np.linalg.norm(V - target, axis=1)))


def calibrate_lam(E, field_, handle, p, target, max_steps=12):
    """lam giving a support of ``target`` (+-20%) vertices: scaling law, then secant/bisection on log lam.

    ``handle`` and ``p``: one vertex and its value, or arrays of them. The support size decreases
    monotonically in lam. Returns ``(lam, support size, steps, lam from the scaling law, within tolerance)``.
    """
    handles = [int(h) for h in np.atleast_1d(handle)]
    values = [float(v) for v in np.broadcast_to(np.asarray(p, dtype=np.float64), (len(handles),))]
    frac = min(1.0, target / E.n)
    radius = math.sqrt(frac * E.area / math.pi)
    lam0 = lam_for_radius(E, handles[0], max(abs(v) for v in values), radius)
    slope_law = 0.5 if E.energy == "biharmonic" else 1.0    # support ~ area ~ lam^(-slope)
    lo = hi = None                                          # log lam with support > / < target
    pts = []
    x = math.log(lam0)
    for _ in range(max_steps):
        res = field_.solve(handles, values, math.exp(x))
        s = int(res.support.size)
        pts.append((x, s))
        if abs(s - target) <= TOLERANCE * target:
            break
        if s > target:
            lo = x if lo is None else max(lo, x)
        else:
            hi = x if hi is None else min(hi, x)
        slope = slope_law
        if len(pts) >= 2:
            (x0, s0), (x1, s1) = pts[-2], pts[-1]
            if s0 > 0 and s1 > 0 and s0 != s1 and x0 != x1:
                est = -(math.log(s1) - math.log(s0)) / (x1 - x0)
                if np.isfinite(est) and est > 0.05:
                    slope = min(est, 4.0)
        step = (math.log(max(s, 1)) - math.log(target)) / slope
        x_new = x + float(np.clip(step, -math.log(100.0), math.log(100.0)))
        if lo is not None and hi is not None and not (lo < x_new < hi):
            x_new = 0.5 * (lo + hi)
        x = x_new
    best_x, best_s = min(pts, key=lambda t: abs(t[1] - target))
    return math.exp(best_x), best_s, len(pts), lam0, abs(best_s - target) <= TOLERANCE * target


def _ratio(a, b):
    return float(a / b) if a is not None and b else None


log = logging.getLogger(__name__)


@contextlib.contextmanager
def _progress_to(stream):
    """Send this module's progress messages (logging, INFO) to ``stream`` as ``bench: ...`` lines for a run;
    ``None`` leaves them to the logging configuration of the caller."""
    if stream is None:
        yield
        return
    handler = logging.StreamHandler(stream)
    handler.setFormatter(logging.Formatter("bench: %(message)s"))
    level, propagate = log.level, log.propagate
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)
        log.propagate = propagate


def _measure(E, V, F, handle, p, lam, solver, repeats, budget, warm=True):
    """Cold (fresh field) and warm (after p*1.05, and after lam*1.1) timings for one backend."""
    def cold():
        return LocalizedField(V, F, ENERGY, DISCRETIZATION, solver, E=E).solve([handle], [p], lam)

    t_cold, res, _ = _median_time(cold, repeats, budget)
    out = dict(cold=t_cold, result=res, warm_p=None, warm_lam=None, warm_results=[])
    if not warm:
        return out
    f = LocalizedField(V, F, ENERGY, DISCRETIZATION, solver, E=E)
    f.solve([handle], [p], lam)
    tp, tl = [], []
    start = time.perf_counter()
    for _ in range(max(1, repeats)):
        gc.collect()
        t0 = time.perf_counter()
        r1 = f.solve([handle], [1.05 * p], lam)
        tp.append(time.perf_counter() - t0)
        f.solve([handle], [p], lam)
        gc.collect()
        t0 = time.perf_counter()
        r2 = f.solve([handle], [p], 1.1 * lam)
        tl.append(time.perf_counter() - t0)
        f.solve([handle], [p], lam)
        out["warm_results"] = [r1, r2]
        if time.perf_counter() - start > budget:
            break
    out["warm_p"], out["warm_lam"] = float(np.median(tp)), float(np.median(tl))
    return out


def _drag(E, V, F, handle, p, lam, steps=DRAG_STEPS, rate=DRAG_RATE):
    """Interactive drag: one field, a cold solve, then ``steps`` warm solves with ``p *= 1 + rate``.

    Returns (median warm seconds, max warm seconds, statuses, total factorisations).
    """
    f = LocalizedField(V, F, ENERGY, DISCRETIZATION, "local", E=E)
    f.solve([handle], [p], lam)
    times, statuses, nfact = [], [], 0
    for _ in range(steps):
        p *= 1.0 + rate
        t0 = time.perf_counter()
        r = f.solve([handle], [p], lam)
        times.append(time.perf_counter() - t0)
        statuses.append(r.status)
        nfact += r.factorizations
    return float(np.median(times)), float(max(times)), statuses, nfact


def _lower_bound(E, res, handle, p, lam, repeats, budget):
    """One factor-and-solve of the support-sized system, timed alone; also checks it reproduces local's u."""
    C = np.array([handle])
    S = np.setdiff1d(res.support, C)
    if S.size == 0:
        return 0.0, 0, 0.0
    Q = E.Q
    A = Q[S][:, S].tocsc()
    rhs = -(Q[S][:, C] @ np.array([p])) - 0.5 * lam * E.w[S] * np.sign(res.u[S])

    def fs():
        return splu_spd(A).solve(rhs)

    t, x, _ = _median_time(fs, repeats, budget)
    scale = max(float(np.abs(res.u[S]).max()), 1e-300)
    return t, int(S.size), float(np.abs(x - res.u[S]).max() / scale)


def _same_support(a, b):
    return bool(a.support.size == b.support.size and np.array_equal(np.sort(a.support), np.sort(b.support)))


def run_bench(workloads, quick=False, progress=sys.stderr, **options):
    """Benchmark each workload; returns ``{"rows": [...], "notes": [...], ...}``.

    Every row is a dict of plain numbers, strings, booleans and None (JSON-ready).
    Times are seconds (``*_s``); a skipped measurement is None with a reason in ``row["notes"]``.
    Progress goes to the ``lqh.bench.solver`` logger, shown on ``progress`` (a stream) as
    ``bench: ...`` lines, or left to the caller's logging set-up when ``progress`` is None.
    ``options``: see :func:`_run_bench`.
    """
    with _progress_to(progress):
        return _run_bench(workloads, quick, **options)


def _run_bench(workloads, quick=False, osqp_limit=OSQP_LIMIT, clarabel_limit=None, large_limit=LARGE_LIMIT,
               repeats=None, budget=None, small_target=SMALL_TARGET, p=P_VALUE, warm=False):
    if clarabel_limit is None:
        clarabel_limit = CLARABEL_QUICK_LIMIT if quick else CLARABEL_LIMIT
    if repeats is None:
        repeats = 3 if quick else 5
    if budget is None:
        budget = 1.5 if quick else 4.0
    rows, notes = [], []
    skipped = {"osqp": [], "clarabel": [], "large": []}
    from lqh.solvers.kernels import load_compiled
    load_compiled()                # load (or compile) the compiled kernels before anything is timed
    for wl in workloads:
        V, F = wl.load()
        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F, dtype=np.int64)
        n, m = len(V), len(F)
        log.info(f"{wl.name} ({n:,} V) ...")
        t_setup, E, _ = _median_time(lambda: build_energy(V, F, ENERGY, DISCRETIZATION), min(repeats, 3), budget)
        handle = pick_handle(V)
        small = min(small_target, max(10, n // 10))
        runs = [("1k" if small == small_target else "10%", small)]
        if wl.large and not quick:
            if n <= large_limit:
                runs.append(("1/4", n // 4))
            else:
                skipped["large"].append(wl.name)
        calib = LocalizedField(V, F, ENERGY, DISCRETIZATION, "local", E=E)
        for run, target in runs:
            row_notes = []
            lam, s_cal, steps, lam0, within = calibrate_lam(E, calib, handle, p, target)
            if not within:
                row_notes.append(f"lam calibration: support {s_cal} not within 20% of {target} after {steps} solves")
            solves = f"{steps} solve{'s' if steps > 1 else ''}"
            log.info(f"  {run}: lam {lam:.3g} (scaling law {lam0:.3g}, {solves}) -> support {s_cal:,}; "
                                f"local ...")
            loc = _measure(E, V, F, handle, p, lam, "local", repeats, budget)
            res = loc["result"]
            row = dict(mesh=wl.name, stands_in_for=wl.stands_in_for, source=wl.source, run=run,
                       n_vertices=n, n_faces=m, handle=handle, p=p, energy=ENERGY, discretization=DISCRETIZATION,
                       target_support=target, lam=lam, lam_scaling_law=lam0, calibration_solves=steps,
                       support=int(res.support.size), setup_s=t_setup,
                       local_cold_s=loc["cold"], local_warm_p_s=loc["warm_p"], local_warm_lam_s=loc["warm_lam"],
                       local_warm_s=max(loc["warm_p"], loc["warm_lam"]),
                       local_status=res.status, local_solver=res.solver, local_kkt=res.kkt_residual,
                       local_iterations=res.iterations, local_factorizations=res.factorizations,
                       local_warm_status=[r.status for r in loc["warm_results"]],
                       local_warm_factorizations=[r.factorizations for r in loc["warm_results"]],
                       paper_s=wl.paper_seconds if run != "1/4" else None)
            bad_warm = [r for r in loc["warm_results"] if r.status != "solved"]
            if res.status != "solved" or bad_warm:
                row_notes.append(f"local: {res.status} by {res.solver}" if res.status != "solved"
                                 else f"local warm: {bad_warm[0].status} by {bad_warm[0].solver}")
            # lower bound
            lb, lb_n, lb_err = _lower_bound(E, res, handle, p, lam, repeats, budget)
            row.update(lower_bound_s=lb, lower_bound_size=lb_n, lower_bound_rel_diff=lb_err)
            if warm and run != "1/4":
                log.info(f"  {run}: local drag ({DRAG_STEPS} steps at +{DRAG_RATE:.0%}) ...")
                d_med, d_max, d_st, d_fact = _drag(E, V, F, handle, p, lam)
                row.update(local_drag_s=d_med, local_drag_max_s=d_max, local_drag_status=d_st,
                           local_drag_factorizations=d_fact, ratio_drag_cold=_ratio(d_med, row["local_cold_s"]),
                           ratio_drag_lower_bound=_ratio(d_med, lb))
                bad = [st for st in d_st if st != "solved"]
                if bad:
                    row_notes.append(f"local drag: {len(bad)} of {len(d_st)} steps not solved by local ({bad[0]})")
            # OSQP
            row.update(osqp_cold_s=None, osqp_warm_s=None, osqp_warm_p_s=None, osqp_warm_lam_s=None,
                       osqp_status=None, osqp_support=None, osqp_support_match=None, osqp_max_abs_diff=None)
            if n > osqp_limit:
                row_notes.append(f"osqp skipped: > {osqp_limit:,} vertices")
                if run != "1/4":
                    skipped["osqp"].append(wl.name)
            else:
                log.info(f"  {run}: osqp ...")
                try:
                    osq = _measure(E, V, F, handle, p, lam, "osqp", min(repeats, 3), budget)
                except SolverError as exc:
                    row_notes.append(f"osqp: {exc}")
                else:
                    r = osq["result"]
                    row.update(osqp_cold_s=osq["cold"], osqp_warm_p_s=osq["warm_p"], osqp_warm_lam_s=osq["warm_lam"],
                               osqp_warm_s=max(osq["warm_p"], osq["warm_lam"]), osqp_status=r.status,
                               osqp_support=int(r.support.size), osqp_support_match=_same_support(r, res),
                               osqp_max_abs_diff=float(np.abs(r.u - res.u).max()))
                    warm_match = [_same_support(a, b) for a, b in zip(osq["warm_results"], loc["warm_results"])]
                    row["osqp_warm_support_match"] = bool(all(warm_match))
                    if r.status != "solved":
                        row_notes.append(f"osqp: {r.status} ({r.message})")
                    if not row["osqp_support_match"]:
                        row_notes.append(f"osqp support differs from local's ({r.support.size} vs {res.support.size})")
                    if not all(warm_match):
                        row_notes.append("osqp warm-solve support differs from local's")
            # Clarabel
            row.update(clarabel_s=None, clarabel_status=None, clarabel_support_match=None)
            if n > clarabel_limit:
                row_notes.append(f"clarabel skipped: > {clarabel_limit:,} vertices")
                if run != "1/4":
                    skipped["clarabel"].append(wl.name)
            else:
                log.info(f"  {run}: clarabel ...")
                try:
                    cl = _measure(E, V, F, handle, p, lam, "clarabel", min(repeats, 3), budget, warm=False)
                except SolverError as exc:
                    row_notes.append(f"clarabel: {exc}")
                else:
                    r = cl["result"]
                    row.update(clarabel_s=cl["cold"], clarabel_status=r.status,
                               clarabel_support_match=_same_support(r, res))
                    if r.status != "solved":
                        row_notes.append(f"clarabel: {r.status} ({r.message})")
                    if not row["clarabel_support_match"]:
                        row_notes.append(f"clarabel support differs from local's ({r.support.size} vs "
                                         f"{res.support.size})")
            row.update(ratio_local_osqp=_ratio(row["local_cold_s"], row["osqp_cold_s"]),
                       ratio_local_osqp_warm=_ratio(row["local_warm_s"], row["osqp_warm_s"]),
                       ratio_local_clarabel=_ratio(row["local_cold_s"], row["clarabel_s"]),
                       ratio_local_lower_bound=_ratio(row["local_cold_s"], row["lower_bound_s"]),
                       notes=row_notes)
            rows.append(row)
        del calib, E, V, F
        gc.collect()
    notes.append(f"{ENERGY} energy, {DISCRETIZATION} discretization, one handle at p = {p:g}; lam calibrated by "
                 f"local solves so the support is within +-{TOLERANCE:.0%} of the target: {small_target:,} "
                 f"vertices (10% of #V on meshes under {10 * small_target:,} V), and a quarter of #V (run 1/4).")
    notes.append("times: median of a few repeats (fewer when a measurement is slow), wall clock, this process. "
                 "local warm = re-solve after p * 1.05 and after lam * 1.1 (the larger of the two in the table).")
    notes.append("lower bound = one SuperLU factor + solve of Q_SS (S = local's support minus the handle); "
                 "ratios are local cold / each column.")
    if any(w.stands_in_for for w in workloads):
        notes.append("Table 1 meshes not in the repository are stood in for by planar grids of about the same "
                     "#V (name [grid nx x ny]); paper = the paper's Table 1 time (MOSEK, 4-core 2.33 GHz, 2015).")
    if skipped["osqp"]:
        notes.append(f"OSQP skipped: > {osqp_limit:,} vertices ({', '.join(skipped['osqp'])}).")
    if skipped["clarabel"]:
        notes.append(f"Clarabel skipped: > {clarabel_limit:,} vertices ({', '.join(skipped['clarabel'])}).")
    if skipped["large"]:
        notes.append(f"quarter-of-the-mesh run skipped: > {large_limit:,} vertices ({', '.join(skipped['large'])}): "
                     f"supports of more than {large_limit // 4:,} vertices make the local solver (and each lam "
                     f"calibration step) take minutes.")
    if warm:
        notes.append(f"--warm: drag = one field solved cold, then {DRAG_STEPS} warm solves with p *= {1 + DRAG_RATE:g} "
                     f"each (lam fixed); median and max of the warm solves; drag/cold and drag/LB are the median "
                     f"over local cold and over the lower bound of the same row.")
    if quick:
        notes.append("--quick: a subset of the workloads, no quarter-of-the-mesh runs, "
                     f"Clarabel only up to {clarabel_limit:,} vertices.")
    return {"rows": rows, "notes": notes, "quick": bool(quick), "peak_rss_mb": peak_rss_mb()}


def peak_rss_mb():
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 1024.0 if sys.platform != "darwin" else r / 2 ** 20


# ----- presentation --------------------------------------------------------------------
def fmt_ms(seconds):
    """Milliseconds with about three significant digits; '-' for None."""
    if seconds is None:
        return "-"
    ms = seconds * 1e3
    if ms < 1:
        return f"{ms:.3f}"
    if ms < 10:
        return f"{ms:.2f}"
    if ms < 100:
        return f"{ms:.1f}"
    return f"{ms:,.0f}"


def fmt_ratio(r):
    if r is None:
        return "-"
    if r < 0.01:
        return f"{r:.4f}"
    if r < 10:
        return f"{r:.3g}"
    return f"{r:,.0f}"


def format_table(result):
    """The aligned text table, its legend and notes, and the peak RSS line."""
    cols = [("mesh", "<"), ("run", "<"), ("#V/#F", ">"), ("lam", ">"), ("support", ">"), ("set-up", ">"),
            ("local cold", ">"), ("warm dp", ">"), ("warm dlam", ">"), ("OSQP cold", ">"), ("OSQP warm", ">"),
            ("Clarabel", ">"), ("lower bd", ">"), ("loc/OSQP", ">"), ("loc/Clar", ">"), ("loc/LB", ">"),
            ("paper", ">")]
    drag = any("local_drag_s" in r for r in result["rows"])
    if drag:
        cols = cols[:9] + [("drag med", ">"), ("drag max", ">")] + cols[9:] + [("drag/cold", ">"), ("drag/LB", ">")]
    body = []
    marks = set()
    for r in result["rows"]:
        loc_mark = "" if r["local_status"] == "solved" and all(s == "solved" for s in r["local_warm_status"]) \
            else "F" if "fallback" in r["local_status"] or any("fallback" in s for s in r["local_warm_status"]) else "?"
        osqp_mark = ""
        if r["osqp_status"] is not None:
            if r["osqp_support_match"] is False or r.get("osqp_warm_support_match") is False:
                osqp_mark += "!"
            if r["osqp_status"] != "solved":
                osqp_mark += "?"
        clar_mark = ""
        if r["clarabel_status"] is not None:
            if r["clarabel_support_match"] is False:
                clar_mark += "!"
            if r["clarabel_status"] != "solved":
                clar_mark += "?"
        marks.update(loc_mark + osqp_mark + clar_mark)
        osqp_skip = "skipped" if any(t.startswith("osqp skipped") for t in r["notes"]) else "-"
        clar_skip = "skipped" if any(t.startswith("clarabel skipped") for t in r["notes"]) else "-"
        body.append([
            r["mesh"], r["run"], f"{r['n_vertices']:,}/{r['n_faces']:,}", f"{r['lam']:.3g}", f"{r['support']:,}",
            fmt_ms(r["setup_s"]), fmt_ms(r["local_cold_s"]) + loc_mark, fmt_ms(r["local_warm_p_s"]),
            fmt_ms(r["local_warm_lam_s"]),
            (fmt_ms(r["osqp_cold_s"]) + osqp_mark) if r["osqp_cold_s"] is not None else osqp_skip,
            fmt_ms(r["osqp_warm_s"]) if r["osqp_warm_s"] is not None else osqp_skip,
            (fmt_ms(r["clarabel_s"]) + clar_mark) if r["clarabel_s"] is not None else clar_skip,
            fmt_ms(r["lower_bound_s"]), fmt_ratio(r["ratio_local_osqp"]), fmt_ratio(r["ratio_local_clarabel"]),
            fmt_ratio(r["ratio_local_lower_bound"]),
            fmt_ms(r["paper_s"]) if r["paper_s"] is not None else "",
        ])
        if drag:
            cells = body[-1]
            dmark = "" if all(st == "solved" for st in r.get("local_drag_status", [])) else "?"
            marks.update(dmark)
            body[-1] = cells[:9] + [fmt_ms(r.get("local_drag_s")) + dmark, fmt_ms(r.get("local_drag_max_s"))] + \
                cells[9:] + [fmt_ratio(r.get("ratio_drag_cold")), fmt_ratio(r.get("ratio_drag_lower_bound"))]
    widths = [max(len(c[0]), *(len(b[i]) for b in body)) if body else len(c[0]) for i, c in enumerate(cols)]

    def line(cells):
        return "  ".join(f"{c:{a}{w}}" for c, (_, a), w in zip(cells, cols, widths)).rstrip()

    out = [line([c[0] for c in cols]), line(["-" * w for w in widths])]
    out += [line(b) for b in body]
    out.append("")
    out.append("times in ms. run: target support 1k = 1,000 vertices, 10% = a tenth of #V, 1/4 = a quarter. "
               "warm dp / dlam: local re-solve after p +5% / lam +10%; OSQP warm: the larger of the two.")
    legend = {"!": "! = support differs from local's", "?": "? = not certified (KKT residual above tol)",
              "F": "F = local gave up and fell back to whole-mesh OSQP"}
    for k in ("!", "?", "F"):
        if k in marks:
            out.append(legend[k])
    for note in result["notes"]:
        out.append(f"note: {note}")
    for r in result["rows"]:
        for t in r["notes"]:
            if "skipped" in t:
                continue
            out.append(f"note: {r['mesh']} ({r['run']}): {t}")
    out.append(f"peak RSS: {result['peak_rss_mb']:,.0f} MB")
    return "\n".join(out)


def check_plot_available():
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise InputError("--plot needs matplotlib: pip install matplotlib") from None


def plot(result, path):
    """Time against #V, log-log, one line per solver, for the ~1k-support rows (not 1/4); written atomically."""
    check_plot_available()
    from matplotlib.figure import Figure
    from lqh.core.atomic import atomic_open

    rows = sorted((r for r in result["rows"] if r["run"] != "1/4"), key=lambda r: r["n_vertices"])
    series = [("local cold", "local_cold_s", "o-"), ("local warm", "local_warm_s", "s-"),
              ("OSQP cold", "osqp_cold_s", "^-"), ("Clarabel", "clarabel_s", "v-"),
              ("lower bound", "lower_bound_s", "k--")]
    try:
        fig = Figure(figsize=(7, 5), dpi=100, layout="constrained")
    except TypeError:  # matplotlib < 3.5
        fig = Figure(figsize=(7, 5), dpi=100, constrained_layout=True)
    ax = fig.add_subplot(1, 1, 1)
    for label, key, style in series:
        pts = [(r["n_vertices"], r[key]) for r in rows if r.get(key)]
        if pts:
            x, y = zip(*pts)
            ax.plot(x, y, style, label=label)
    paper = [(r["n_vertices"], r["paper_s"]) for r in rows if r.get("paper_s")]
    if paper:
        x, y = zip(*paper)
        ax.plot(x, y, "x", color="gray", label="paper (MOSEK, 2015)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("#V")
    ax.set_ylabel("seconds")
    ax.set_title("localized quasi-biharmonic field\nsupport ~1,000 vertices (10% of #V below 10k V)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png")


def cmd_bench(args):
    """The ``lqh bench`` command: read the meshes first (a bad file fails before any work), run, print."""
    import json
    from lqh.core.atomic import check_output_path
    from lqh.core.mesh import read_mesh

    if args.plot:
        check_plot_available()
        check_output_path(args.plot)
    meshes = [read_mesh(p) for p in args.meshes]
    workloads = default_workloads(args.quick, meshes, list(args.meshes))
    result = run_bench(workloads, quick=args.quick, warm=getattr(args, "warm", False))
    if args.plot:
        plot(result, args.plot)
        result["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table(result))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


__all__ += ["cmd_bench", "calibrate_lam", "pick_handle", "fmt_ms", "check_plot_available"]
