"""The ``lqh`` command line.

Every error a user can fix (a bad file, a bad mesh, a bad argument) prints
one line, ``lqh: error: ...``, on stderr and exits with status 2. No output
file is written then, and an existing one is left untouched.

A field certified at the rounding floor (its KKT residual above ``--tol``
only by what double precision's rounding may leave; docs/method.md §3) is
``solved`` like any other: ``--json`` says ``certified_by_floor`` and gives
``kkt_floor`` beside the classic ``kkt_residual``. A solve that is not
certified (status ``inaccurate``) writes its result,
prints one ``lqh: warning: ...`` line and exits with status 1; a ``failed``
solve (the solvers raised or returned no finite field) writes nothing and
exits with status 1 too. See docs/reliability.md.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import warnings

import numpy as np

from lqh.cli import deform as cli_deform, figures as cli_figures, merge as cli_merge
from lqh.core.energy import DISCRETIZATIONS, ENERGIES
from lqh.solvers import BACKENDS
from lqh.errors import InputError, LqhError, MeshWarning


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2, like every other user error
        self.exit(2, f"lqh: error: {message}\n")


def _add_field(sub):
    p = sub.add_parser("field", help="compute a (localized) harmonic or biharmonic scalar field",
                       description="Solve a harmonic/biharmonic field, or its localized quasi- version "
                                   "(min u^T Q u + lam sum w|u|, u = values at the handles).")
    p.add_argument("mesh", help="triangle mesh (.obj .off .ply .stl)")
    p.add_argument("--handles", type=int, nargs="+", required=True, metavar="I", help="handle vertex indices (0-based)")
    p.add_argument("--values", type=float, nargs="+", metavar="P", help="value at each handle, in the order of --handles; one value applies to every handle (default 1)")
    p.add_argument("--fixed", type=int, nargs="+", metavar="J", help="extra constrained vertices")
    p.add_argument("--fixed-values", type=float, nargs="+", metavar="Q", help="values at the fixed vertices; one value applies to every one (default 0)")
    p.add_argument("--energy", choices=ENERGIES, default=ENERGIES[0])
    p.add_argument("--global", dest="glob", action="store_true", help="plain (bi)harmonic field, no l1 term")
    p.add_argument("--lam", type=float, default=None, help="l1 weight lambda > 0 (default 1e4); larger = smaller region")
    p.add_argument("--discretization", choices=DISCRETIZATIONS, default=DISCRETIZATIONS[0])
    p.add_argument("--solver", choices=BACKENDS, default=BACKENDS[0])
    p.add_argument("--tol", type=float, default=1e-6, help="relative KKT tolerance (default 1e-6)")
    p.add_argument("-o", "--output", metavar="OUT.npy", help="write the field as float64 .npy of length n")
    p.add_argument("--json", action="store_true", help="print one JSON object with the result")
    p.set_defaults(func=cmd_field)


def cmd_field(args):
    from lqh.core.atomic import check_output_path, save_npy
    from lqh.core.energy import build_energy, kkt_certificate
    from lqh.core.fields import GlobalField, LocalizedField, check_lam
    from lqh.core.mesh import read_mesh
    import time

    if args.output:
        check_output_path(args.output, inputs=(args.mesh,))
    if args.glob and args.lam is not None:
        raise InputError("--global takes no --lam")
    lam = check_lam(args.lam if args.lam is not None else 1e4) if not args.glob else None
    mesh = read_mesh(args.mesh)
    E = build_energy(mesh.V, mesh.F, args.energy, args.discretization)
    out = {"n_vertices": int(mesh.V.shape[0]), "n_faces": int(mesh.F.shape[0]), "energy": args.energy,
           "discretization": args.discretization}
    if args.glob:
        t0 = time.perf_counter()
        u = GlobalField(mesh.V, mesh.F, E=E).solve(args.handles, 1.0 if args.values is None else args.values,
                                                   args.fixed, args.fixed_values)
        out.update(lam=None, solver="direct", status="solved", support_size=int(np.count_nonzero(u)),
                   objective=float(u @ (E.Q @ u)), kkt_residual=None, kkt_floor=None, certified_by_floor=False,
                   iterations=1, solve_seconds=time.perf_counter() - t0)
    else:
        field = LocalizedField(mesh.V, mesh.F, args.energy, args.discretization, args.solver, E=E)
        res = field.solve(args.handles, args.values, lam, args.fixed, args.fixed_values, tol=args.tol)
        u = res.u
        floor = res.kkt_floor
        if floor is None:           # not needed by the certificate; one product with |Q| measures it
            prob = field.problem(args.handles, args.values, lam, args.fixed, args.fixed_values, tol=args.tol)
            floor = kkt_certificate(prob.Q, prob.w, prob.lam, u, prob.free).floor
        out.update(lam=lam, solver=res.solver, status=res.status, support_size=int(res.support.size),
                   objective=res.objective, kkt_residual=res.kkt_residual, kkt_floor=floor,
                   certified_by_floor=res.certified_by_floor, iterations=res.iterations, solve_seconds=res.seconds)
    failed = out["status"] == "failed"
    if args.output and not failed:          # a failed solve has no field to write
        save_npy(args.output, u.astype(np.float64))
    if args.json:
        print(json.dumps(out))
    else:
        lam_txt = "" if args.glob else f" lam={lam:g}"
        kkt = "" if out["kkt_residual"] is None else f", KKT residual {out['kkt_residual']:.1e}"
        if out["certified_by_floor"]:
            kkt += f" (certified at its rounding floor {out['kkt_floor']:.1e}, tol {args.tol:.0e})"
        print(f"{args.energy} field{lam_txt}: {out['status']} by {out['solver']}, support "
              f"{out['support_size']}/{out['n_vertices']} vertices{kkt}, {out['solve_seconds'] * 1e3:.1f} ms")
    if out["status"] not in ("solved", "solved_fallback"):
        what = "nothing written" if failed or not args.output else f"written to {args.output} anyway"
        print(f"lqh: warning: the field is not certified ({out['status']}; {what}): {res.message or res.solver}",
              file=sys.stderr)
        return 1
    return 0


def _add_bench(sub):
    p = sub.add_parser("bench", help="time the local solver against whole-mesh OSQP, Clarabel and a lower bound",
                       description="Benchmark localized quasi-biharmonic fields: the paper's Table 1 sizes, "
                                   "icospheres of 2.5k to 640k vertices, then the given meshes. Progress goes "
                                   "to stderr, the table (or JSON) to stdout.")
    p.add_argument("meshes", nargs="*", metavar="MESH", help="extra triangle meshes to benchmark")
    p.add_argument("--quick", action="store_true", help="a small subset that finishes in under a minute")
    p.add_argument("--json", action="store_true", help="print one JSON object (rows and notes) instead of the table")
    p.add_argument("--plot", metavar="OUT.png", help="plot time against #V, log-log (needs matplotlib)")
    p.add_argument("--deform", action="store_true",
                   help="instead: warm drag steps of each deformation mode (lqh bench --deform)")
    p.add_argument("--warm", action="store_true",
                   help="also time an interactive drag (20 warm solves at +2%% each) per workload")
    p.add_argument("--large", action="store_true",
                   help="instead: large influence regions (supports of ~1k, 5k, 20k, 50k, 100k vertices) on a "
                        "163,842-vertex icosphere and the given meshes: cold, warm after lam +10%% and p +5%%, "
                        "the lower bound")
    p.add_argument("--rotate", action="store_true",
                   help="with --large: rotations of a 200-vertex handle instead (the group solver; supports of "
                        "~1k to 50k): cold, warm after +2 degrees and after lam +10%%, the lower bound")

    def cmd_bench(args):
        if args.deform:
            from lqh.bench.deform import main as deform_main
            return deform_main(list(args.meshes) + (["--json"] if args.json else []))
        if args.large and args.rotate:
            from lqh.bench.rotate import cmd_rotate
            return cmd_rotate(args)
        if args.large:
            from lqh.bench.large import cmd_large
            return cmd_large(args)
        if args.rotate:
            raise InputError("--rotate goes with --large (lqh bench --large --rotate)")
        from lqh.bench.solver import cmd_bench as run
        return run(args)

    p.set_defaults(func=cmd_bench)


# Subcommands that live in their own modules: each has ``add_parser(sub)``,
# which registers the parser and sets ``func``.
_COMMAND_MODULES = (cli_deform, cli_merge, cli_figures)


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """lqh's own warnings (an ignored part of a mesh file) as one line; others as Python prints them."""
    if issubclass(category, MeshWarning):
        print(f"lqh: warning: {message}", file=sys.stderr)
    else:
        _SHOW_WARNING(message, category, filename, lineno, file, line)


_SHOW_WARNING = warnings.showwarning


def build_parser():
    parser = _Parser(prog="lqh", description="Localized quasi-(bi)harmonic fields: fields, deformation, merging.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_field(sub)
    for module in _COMMAND_MODULES:
        module.add_parser(sub)
    _add_bench(sub)
    return parser


_PROGRESS_LOGGERS = ("lqh.viz.figures", "lqh.bench")


@contextlib.contextmanager
def _progress_on_stderr(command):
    """The progress of long commands (the figures' and the benchmarks' loggers, INFO) and any library
    warning on stderr as ``lqh COMMAND: ...`` lines, for the duration of a command."""
    root = logging.getLogger("lqh")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"lqh {command}: %(message)s"))
    handler.addFilter(lambda r: r.levelno >= logging.WARNING or r.name.startswith(_PROGRESS_LOGGERS))
    level = root.level
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(level)


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    from lqh.solvers import kernels
    # a one-shot command: loading numba costs more than it saves over a solve or two (README, "Kernels")
    impl = "numba" if args.command == "bench" else "numpy"
    try:
        with kernels.using(impl), warnings.catch_warnings(), _progress_on_stderr(args.command):
            warnings.showwarning = _one_line_warning
            return args.func(args)
    except LqhError as exc:
        print(f"lqh: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:                  # the system refused a file operation: still one line
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"lqh: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lqh: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
