"""``lqh deform``: move handle groups, write the deformed mesh.

Each ``--handle`` group pairs with the ``--offset`` (and optional
``--rotate``) that follows it on the command line. Errors are one line with
exit status 2, and nothing is written (both outputs are checked before the
solve, and written to temporaries that replace ``-o`` and ``--field-out``
together, only when both writes succeeded); an uncertified solve writes the
result, warns on stderr and exits with status 1; a failed solve writes
nothing, warns and exits with status 1.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from lqh.core.energy import DISCRETIZATIONS, ENERGIES
from lqh.solvers import BACKENDS
from lqh.deform.deformer import MODES
from lqh.errors import InputError


class _Ordered(argparse.Action):
    """Records ``--handle``/``--offset``/``--rotate`` in command-line order."""

    def __call__(self, parser, namespace, values, option_string=None):
        events = getattr(namespace, "events", None) or []
        events.append((self.dest, values))
        namespace.events = events


def add_parser(sub):
    p = sub.add_parser(
        "deform", help="deform a mesh by moving handle vertices (localized quasi-biharmonic by default)",
        description="Move groups of handle vertices; the rest follows inside an influence region set by "
                    "--lam or --radius and stays exactly still outside it. Each --handle group pairs with "
                    "the --offset (and optional --rotate) after it.")
    p.add_argument("mesh", help="triangle mesh (.obj .off .ply .stl)")
    p.add_argument("--handle", dest="handle", type=int, nargs="+", action=_Ordered, metavar="I",
                   help="one handle group: vertex indices (0-based); repeat for more groups")
    p.add_argument("--offset", dest="offset", type=float, nargs="+", action=_Ordered, metavar="D",
                   help="translation DX DY DZ of the preceding handle group (DX DY for a planar mesh)")
    p.add_argument("--rotate", dest="rotate", type=float, nargs=4, action=_Ordered,
                   metavar=("AX", "AY", "AZ", "DEG"),
                   help="also rotate the preceding group by DEG degrees about axis A through its centroid")
    p.add_argument("--fixed", type=int, nargs="+", metavar="J", help="vertices held still")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lam", type=float, help="l1 weight lambda > 0; larger = smaller region")
    g.add_argument("--radius", type=float,
                   help="influence radius as a fraction of the bounding-box diagonal (sets lambda; default 0.25)")
    p.add_argument("--mode", choices=MODES, default=MODES[0],
                   help="grouped: rotation invariant, one region (default); paper: per coordinate, as in the "
                        "paper; field: one scalar field times the offset; global: classic (bi)harmonic")
    p.add_argument("--energy", choices=ENERGIES, default=ENERGIES[0])
    p.add_argument("--discretization", choices=DISCRETIZATIONS, default=DISCRETIZATIONS[0])
    p.add_argument("--solver", choices=BACKENDS, default=BACKENDS[0])
    p.add_argument("--tol", type=float, default=1e-6, help="relative KKT tolerance (default 1e-6)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="deformed mesh (.obj .ply .off .stl)")
    p.add_argument("--field-out", metavar="U.npy", help="also write the (n,3) displacement as float64 .npy")
    p.add_argument("--json", action="store_true", help="print one JSON object with the result")
    p.set_defaults(func=cmd_deform, events=None)


def _groups(events):
    """Pair each --handle with the --offset and --rotate that follow it."""
    groups = []
    for kind, vals in events or []:
        if kind == "handle":
            groups.append({"handle": vals, "offset": None, "rotate": None})
            continue
        if not groups or groups[-1][kind] is not None:
            what = "--offset" if kind == "offset" else "--rotate"
            raise InputError(f"{what} {' '.join(f'{v:g}' for v in vals)} has no --handle before it")
        groups[-1][kind] = vals
    if not groups:
        raise InputError("give at least one --handle I [I ...] followed by --offset DX DY DZ")
    for k, grp in enumerate(groups):
        if grp["offset"] is None:
            raise InputError(f"--handle group {k + 1} ({' '.join(map(str, grp['handle'][:5]))}) has no --offset")
        if len(grp["offset"]) not in (2, 3):
            raise InputError(f"--offset of group {k + 1} needs 3 numbers (2 for a planar mesh), "
                             f"got {len(grp['offset'])}")
        if grp["rotate"] is not None:
            ax = np.asarray(grp["rotate"][:3])
            if not np.all(np.isfinite(grp["rotate"])) or not np.linalg.norm(ax) > 0:
                raise InputError(f"--rotate of group {k + 1} needs a finite non-zero axis and angle")
    return groups


def cmd_deform(args):
    from lqh.core.atomic import atomic_outputs, check_output_path, save_npy
    from lqh.deform.deformer import Deformer, rotation_matrix
    from lqh.core.mesh import SUPPORTED_EXTENSIONS, read_mesh, write_mesh
    from pathlib import Path

    groups = _groups(args.events)
    check_output_path(args.output, inputs=(args.mesh,))
    if args.field_out:
        check_output_path(args.field_out, inputs=(args.mesh, args.output))
    if Path(args.output).suffix.lower() not in SUPPORTED_EXTENSIONS:
        raise InputError(f"output {args.output}: unsupported extension; use one of "
                         f"{', '.join(sorted(SUPPORTED_EXTENSIONS))}")
    if args.field_out and not args.field_out.endswith(".npy"):
        raise InputError(f"--field-out {args.field_out}: the displacement is written as .npy")
    mesh = read_mesh(args.mesh)
    d = Deformer(mesh.V, mesh.F, args.energy, args.discretization, args.mode, args.solver, args.tol)
    d.set_handles([g["handle"] for g in groups], fixed=args.fixed)
    for k, g in enumerate(groups):
        r = g["rotate"]
        d.move(k, g["offset"], None if r is None else rotation_matrix(r[:3], np.deg2rad(r[3])))
    if args.lam is None and args.radius is None:
        args.radius = 0.25
    res = d.deform(lam=args.lam, radius=args.radius)
    failed = res.status == "failed"
    if not failed:                          # a failed solve has no deformation to write
        with atomic_outputs():              # both outputs are replaced, or neither
            write_mesh(args.output, res.V, mesh.F)
            if args.field_out:
                save_npy(args.field_out, np.ascontiguousarray(res.U, dtype=np.float64))
    out = {"n_vertices": int(len(mesh.V)), "n_faces": int(len(mesh.F)), "energy": args.energy,
           "discretization": args.discretization, **res.summary()}
    if args.json:
        print(json.dumps(out))
    else:
        lam = "" if res.lam is None else f" lam={res.lam:.4g}"
        print(f"{args.mode} deformation{lam}: {res.status} by {res.solver}, {res.moved_vertices}/{len(mesh.V)} "
              f"vertices moved, radius {res.radius:.3g} of the diagonal, max displacement "
              f"{res.max_displacement:.4g}, KKT residual {res.kkt_residual:.1e}"
              f"{' (certified at its rounding floor)' if res.certified_by_floor else ''}, {res.solve_seconds * 1e3:.1f} ms "
              f"-> {'nothing written' if failed else args.output}")
    if not res.ok:
        what = "nothing written" if failed else f"written to {args.output} anyway"
        print(f"lqh: warning: the field is not certified ({res.status}; {what}): {res.message}", file=sys.stderr)
        return 1
    if res.target_radius is not None and res.message and not args.json:
        # a certified field whose radius is not the one asked for: say why (the JSON has the message)
        print(f"lqh: note: {res.message}", file=sys.stderr)
    return 0

