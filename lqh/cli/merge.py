"""``lqh merge``: join a source mesh onto a target mesh along open boundaries.

Registered by :mod:`lqh.cli.main` through ``_COMMAND_MODULES``. Errors a user can
fix print one line and exit with status 2 before anything is written.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from lqh.errors import InputError

_JSON_KEYS_FIRST = ("source_vertices", "target_vertices", "output_vertices", "output_faces", "seam_max_gap",
                    "edge_manifold", "boundary_loops", "moved_source_vertices", "max_correction", "field", "lam",
                    "solve_seconds")


def add_parser(sub):
    """Register the ``merge`` subcommand on an argparse subparsers object."""
    p = sub.add_parser(
        "merge", help="merge a source mesh onto a target along open boundary loops",
        description="Match a boundary loop of SOURCE to one of TARGET, correct SOURCE with a harmonic or "
                    "localized quasi-harmonic field so its loop meets the target's, and write ONE stitched "
                    "mesh (target vertices first and unchanged). See docs/method.md §7.")
    p.add_argument("source", help="mesh to correct and attach (.obj .off .ply .stl)")
    p.add_argument("target", help="mesh attached to; never moved")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="merged mesh (.obj .off .ply .stl)")
    p.add_argument("--field", choices=["localized", "harmonic"], default="localized",
                   help="correction field (default localized)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lam", type=float, default=None, help="l1 weight of the localized field; larger = narrower band")
    g.add_argument("--radius", type=float, default=None,
                   help="band width of the localized field in mesh units (default: 0.15 x loop length, "
                        "at least 3 x the largest mismatch)")
    p.add_argument("--source-loop", type=int, default=None, metavar="K", help="source boundary loop (0 = longest)")
    p.add_argument("--target-loop", type=int, default=None, metavar="K", help="target boundary loop (0 = longest)")
    p.add_argument("--align", choices=["none", "rigid"], default="none",
                   help="none: the correction absorbs the whole mismatch (paper); rigid: first move the source "
                        "by the best rigid fit of the loops")
    p.add_argument("--max-distance", type=float, default=None, metavar="X",
                   help="reject loops whose matched points are more than X mean loop lengths apart (default 0.5)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the report")
    p.set_defaults(func=cmd_merge)


def cmd_merge(args):
    from lqh.core.atomic import check_output_path
    from lqh.merge.merging import merge
    from lqh.core.mesh import SUPPORTED_EXTENSIONS, read_mesh, write_mesh

    check_output_path(args.output, inputs=(args.source, args.target))
    ext = Path(args.output).suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise InputError(f"cannot write {args.output}: unknown mesh file extension {ext or '(none)'}; "
                         f"supported: {', '.join(SUPPORTED_EXTENSIONS)}")
    if args.field == "harmonic" and (args.lam is not None or args.radius is not None):
        raise InputError("--field harmonic takes no --lam or --radius")
    source, target = read_mesh(args.source), read_mesh(args.target)
    mesh, rep = merge(source, target, field=args.field, lam=args.lam, radius=args.radius,
                      source_loop=args.source_loop, target_loop=args.target_loop, align=args.align,
                      max_distance=args.max_distance)
    write_mesh(args.output, mesh.V, mesh.F)
    info = rep.to_dict()
    if args.json:
        ordered = {k: info[k] for k in _JSON_KEYS_FIRST}
        ordered.update({k: v for k, v in info.items() if k not in ordered})
        ordered["output"] = str(args.output)
        print(json.dumps(ordered))
    else:
        band = "" if rep.lam is None else f" (lam={rep.lam:.3g}, band {rep.radius:.3g})"
        print(f"merged {rep.source_vertices} + {rep.target_vertices} vertices into {rep.output_vertices} "
              f"({rep.output_faces} faces, seam {rep.seam_mode}) with the {rep.field} field{band}: moved "
              f"{rep.moved_source_vertices} source vertices, largest correction {rep.max_correction:.3g}, "
              f"{rep.boundary_loops} boundary loops left, {rep.solve_seconds * 1e3:.0f} ms solve -> {args.output}")
    sys.stdout.flush()
    for line in merge_warnings(rep):
        print(f"lqh: warning: {line}", file=sys.stderr)
    return 0


def merge_warnings(rep):
    """What a written merge result has that a user should look at: one line each."""
    out = []
    if rep.flipped_faces:
        out.append(f"{rep.flipped_faces} faces of the merged mesh are flipped: these loops may not belong "
                   f"together (check --align and --source-loop / --target-loop)")
    if not rep.edge_manifold:
        out.append("the merged mesh is not edge-manifold")
    if rep.seam_open_edges:
        out.append(f"{rep.seam_open_edges} seam edges were left open")
    return out

