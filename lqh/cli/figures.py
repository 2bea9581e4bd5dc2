"""``lqh figures``: render the paper's figures headlessly to PNG.

Registered by :mod:`lqh.cli.main` through ``_COMMAND_MODULES``. The rendering
lives in :mod:`lqh.viz.figures`. A bad ``--out`` (a file, or a folder whose
parent does not exist) is one line and exit status 2, before anything is
computed.
"""
from __future__ import annotations


def add_parser(sub):
    """Register the ``figures`` subcommand on an argparse subparsers object."""
    from lqh.viz.figures import FIGURES

    p = sub.add_parser(
        "figures", help="render the paper's figures (Figs. 1-6) to PNG, headlessly",
        description="Compute the paper's figures with lqh, render them with polyscope on headless EGL and "
                    "lay them out with matplotlib: "
                    "DIR/fig1.png ... fig6.png, DIR/captions.json (what every panel shows: mesh, energy, "
                    "discretization, lam, support) and DIR/README.md. Progress goes to stderr.")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder (created if its parent exists)")
    p.add_argument("--only", nargs="+", choices=FIGURES, metavar="FIG",
                   help=f"render only these figures ({', '.join(FIGURES)})")
    p.add_argument("--meshes", metavar="DIR",
                   help="folder with woody.obj, bunny.off and camelhead.off for figures 2, 3 and 5 "
                        "(default $LQH_MESHES; generated shapes stand in for what is missing)")
    p.set_defaults(func=cmd_figures)


def cmd_figures(args):
    from lqh.viz.figures import check_out_dir, render_figures

    check_out_dir(args.out)
    render_figures(args.out, args.only, meshes=args.meshes)
    return 0
