"""Speed of a drag: warm deformation steps per mode, against the cold solve and the lower bound.

``lqh bench --deform [MESH ...]``, or ``python -m lqh.bench.deform [MESH ...] [--steps 20] [--support 2000] [--json]``

For each mesh (default: horse.ply, 48,485 vertices, from ``$LQH_MESHES`` when it
is there, and the generated 40,962-vertex blob) one handle vertex is dragged:
lam is chosen so that the grouped support has about ``--support`` vertices at
the drag's middle step, then ``--steps`` drag steps each change the offset by
2% (at a fixed lam the support grows with the offset: the table gives its
size at the first and the last step). Rows:

* ``grouped``, ``paper`` at that fixed lam (the support grows with the drag);
* ``grouped @radius``: radius control at a fixed radius, where the field
  depends on lam/|d| only and a drag reuses it (no solve);
* ``field``: one scalar field times the drag (no solve per step);
* ``rotate``: the group solver, a 2% change of a 20 degree rotation of a
  small handle region (not collinear, so no scalar reduction).

Columns: the cold first solve, the median and worst warm step, the events
per step the warm solves followed one at a time (the exact path of
:mod:`lqh.solvers.homotopy`; 0 where the batched path sufficed), and the
lower bound measured in the same run (one SuperLU factor-and-solve of the
support-sized system; three for ``paper``), with ratios. The table's
legend states the target for a warm step.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np


def _lower_bound(E, C, S, reps=3):
    from lqh.solvers.base import splu_spd
    S = np.setdiff1d(S, C)
    A = E.Q[S][:, S]
    b = np.ones(len(S))
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        splu_spd(A).solve(b)
        ts.append(time.perf_counter() - t)
    return min(ts)


def bench_mesh(name, V, F, steps=20, support=2000, log=print):
    from lqh.bench.solver import calibrate_lam
    from lqh.deform.deformer import Deformer, rotation_matrix
    from lqh.core.energy import build_energy
    from lqh.core.fields import LocalizedField
    t = time.perf_counter()
    E = build_energy(V, F)
    setup = time.perf_counter() - t
    n = len(V)
    c = V.mean(axis=0)
    h = int(np.argmax(np.linalg.norm(V - c, axis=1)))          # an extremity: a natural handle
    d0 = Deformer(V, F, E=E).set_handles([[h]])
    diag = d0.diagonal
    off = np.array([0.3, 0.2, 1.0]) * 0.03 * diag
    # lam for a grouped support of about `support` vertices at the drag's middle step (the support
    # grows with the offset at a fixed lam): a translated handle's grouped field is the scalar field
    # of the offset's length in the deformer's units, whose support is searched for that size. (An
    # area-share radius misses on thin parts: it gives the horse's leg 1,055 vertices for 2,000.)
    t = time.perf_counter()
    mid = float(np.linalg.norm(off)) * 1.02 ** (steps // 2) / d0.scale
    lam, _, _, _, within = calibrate_lam(E, LocalizedField(V, F, E=E), h, mid, support)
    r0 = d0.deform(offsets=[off * 1.02 ** (steps // 2)], lam=lam)
    R = r0.radius                                               # for the radius-control row
    log(f"{name}: {n:,} vertices, set-up {setup:.2f} s; lam {lam:.4g} -> support {len(r0.support):,} mid-drag"
        f"{'' if within else ' (not within 20% of ' + format(support, ',') + ')'}, radius {R:.3f} "
        f"({time.perf_counter() - t:.2f} s)")
    rows = []

    def drag(label, mode, kw, rot=None, handles=None):
        d = Deformer(V, F, mode=mode, E=E).set_handles([handles if handles is not None else [h]])
        ts, solves, first, exact = [], 0, 0, 0
        res = None
        for k in range(steps + 1):
            o = off * 1.02 ** k
            rots = None if rot is None else [rotation_matrix([0, 0, 1], rot * 1.02 ** k)]
            t = time.perf_counter()
            res = d.deform(offsets=[o], rotations=rots, **kw)
            ts.append(time.perf_counter() - t)
            solves += res.solves if k else 0
            if k:                       # events the warm solves followed exactly (solvers/homotopy.py)
                exact += sum(getattr(f._backends.get("local"), "exact_events", 0) for f in d._fields.values())
            if k == 0:
                first = len(res.support)
            if not res.ok:
                log(f"  {label}: step {k} {res.status}: {res.message}")
        C = np.concatenate(d.groups)
        lb = _lower_bound(E, C, res.support) * (3 if mode == "paper" else 1)
        warm = np.array(ts[1:])
        rows.append({"mesh": name, "n_vertices": n, "run": label, "support_first": int(first),
                     "support": int(len(res.support)),
                     "cold_ms": ts[0] * 1e3, "warm_median_ms": float(np.median(warm) * 1e3),
                     "warm_max_ms": float(warm.max() * 1e3), "solves_per_step": solves / steps,
                     "exact_events_per_step": exact / steps,
                     "lower_bound_ms": lb * 1e3, "warm_over_bound": float(np.median(warm) / lb),
                     "status": res.status})
        log(f"  {label}: warm median {np.median(warm) * 1e3:.1f} ms")

    drag("grouped", "grouped", {"lam": lam})
    drag("paper", "paper", {"lam": lam})
    drag("grouped @radius", "grouped", {"radius": R})
    # field mode solves phi (value 1) at lam_field = lam sqrt(A) / |d|: the grouped field of the first step
    drag("field", "field", {"lam": lam * np.sqrt(E.area) / np.linalg.norm(off)})
    region = np.flatnonzero(np.linalg.norm(V - V[h], axis=1) < 0.02 * diag)
    drag("rotate (group solver)", "grouped", {"lam": lam}, rot=np.deg2rad(20), handles=region)
    return rows


def format_table(rows):
    head = (f"{'mesh':12s} {'#V':>7s} {'run':22s} {'support':>11s} {'cold':>8s} {'warm med':>9s} {'warm max':>9s} "
            f"{'solves/step':>11s} {'exact ev':>8s} {'bound':>7s} {'warm/bound':>10s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        sup = f"{r['support_first']:,}-{r['support']:,}"
        lines.append(f"{r['mesh'][:12]:12s} {r['n_vertices']:7,d} {r['run']:22s} {sup:>11s} "
                     f"{r['cold_ms']:7.0f}ms {r['warm_median_ms']:8.1f}ms {r['warm_max_ms']:8.1f}ms "
                     f"{r['solves_per_step']:11.2f} {r['exact_events_per_step']:8.0f} {r['lower_bound_ms']:6.1f}ms "
                     f"{r['warm_over_bound']:10.2f}")
    lines.append("warm = one drag step (offset +2%); exact ev = events per step followed one at a time (the exact "
                 "path, where events are tightly coupled); bound = one SuperLU factor+solve of the final support "
                 "system (x3 for paper); target: warm <= 16 ms")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m lqh.bench.deform", description=__doc__.splitlines()[0])
    p.add_argument("meshes", nargs="*")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--support", type=int, default=2000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    import lqh
    from lqh.core.demo import reference_meshes
    from lqh.core.shapes import blob
    from lqh.solvers.kernels import load_compiled
    load_compiled()                # load (or compile) the compiled kernels before anything is timed
    work = []
    for path in args.meshes:
        m = lqh.read_mesh(path)
        work.append((Path(path).name, m.V, m.F))
    if not args.meshes:
        folder = reference_meshes()
        horse = folder / "horse.ply" if folder else None
        if horse is not None and horse.exists():
            m = lqh.read_mesh(horse)
            work.append(("horse.ply", m.V, m.F))
        V, F = blob(6)
        work.append(("blob(6)", V, F))
    rows = []
    for name, V, F in work:
        rows += bench_mesh(name, V, F, args.steps, args.support, log=logging.getLogger(__name__).info)
    print(json.dumps({"rows": rows}) if args.json else format_table(rows))
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)   # progress on stderr
    sys.exit(main())
