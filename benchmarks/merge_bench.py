"""Merging benchmark: ``python -m benchmarks.merge_bench [--repeat N] [MESH ...]``.

Times :func:`lqh.merge` with the localized field against the harmonic
baseline, measured in the same run, on 25k-vertex sources (the issue's speed
measure: at most 1 s for the localized merge):

* ``demo-25k``: the demo head (:func:`lqh.core.shapes.merge_demo_pair`) at about
  26k vertices onto its body, always available;
* ``face.obj`` (25,905 vertices) from ``../shared/meshes`` when present,
  onto a generated tube (:func:`lqh.core.shapes.loop_partner`);
* any open MESH given on the command line, onto a generated tube.

Each row is the median of ``--repeat`` runs (default 3). ``solve`` is the
correction field alone; ``merge`` is the whole call (reading excluded).
Progress goes to stderr, the table to stdout.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from lqh.core.mesh import read_mesh
from lqh.merge.merging import merge
from lqh.core.shapes import merge_demo_pair
from lqh.merge.merging import loop_partner

SHARED = Path(__file__).resolve().parents[2] / "shared" / "meshes"


def cases(paths):
    body, head = merge_demo_pair(n_theta_body=120, n_theta_head=164)
    yield "demo-25k", head, body
    extra = [Path(p) for p in paths]
    if not extra and (SHARED / "face.obj").exists():
        extra = [SHARED / "face.obj"]
    for p in extra:
        m = read_mesh(p)
        yield p.name, (m.V, m.F), loop_partner(m.V, m.F)


def run(paths, repeat=3):
    rows = []
    for name, src, tgt in cases(paths):
        res = {}
        for field in ("harmonic", "localized"):
            reps = []
            for _ in range(repeat):
                _, rep = merge(src, tgt, field=field)
                reps.append(rep)
            print(f"{name} {field}: done", file=sys.stderr)
            solve = statistics.median(r.solve_seconds for r in reps)
            total = statistics.median(r.seconds for r in reps)
            res[field] = (solve, total, reps[-1])
        rows.append((name, res))
    print("| source | #V | field | solve s | merge s | moved vertices | KKT | localized / harmonic (merge) |")
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    for name, res in rows:
        for field in ("harmonic", "localized"):
            solve, total, rep = res[field]
            kkt = "" if rep.kkt_residual is None else f"{rep.kkt_residual:.0e}"
            ratio = f"{total / res['harmonic'][1]:.2f}" if field == "localized" else ""
            print(f"| {name} | {rep.source_vertices} | {field} | {solve:.3f} | {total:.3f} | "
                  f"{rep.moved_source_vertices} | {kkt} | {ratio} |")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m benchmarks.merge_bench", description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", metavar="MESH", help="open meshes to use as sources")
    ap.add_argument("--repeat", type=int, default=3, help="runs per row; the median is shown (default 3)")
    args = ap.parse_args(argv)
    run(args.meshes, max(1, args.repeat))
    return 0


if __name__ == "__main__":
    sys.exit(main())
