"""``lqh figures``: render the paper's figures headlessly to PNG.

Registered by :mod:`lqh.cli` through ``_COMMAND_MODULES``. The rendering
lives in :mod:`lqh.figures`. A bad ``--out`` (a file, or a folder whose
parent does not exist) is one line and exit status 2, before anything is
computed.
"""
from __future__ import annotations


def add_parser(sub):
    """Register the ``figures`` subcommand on an argparse subparsers object."""
    from .figures import FIGURES

    p = sub.add_parser(
        "figures", help="render the paper's figures (Figs. 1-6) to PNG, headlessly",
        description="Compute the paper's figures with lqh and render them with polyscope on headless EGL: "
                    "DIR/fig1.png ... fig6.png, DIR/captions.json (what every panel shows: mesh, energy, "
                    "discretization, lam, support) and DIR/README.md. Progress goes to stderr.")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder (created if its parent exists)")
    p.add_argument("--only", nargs="+", choices=FIGURES, metavar="FIG",
                   help=f"render only these figures ({', '.join(FIGURES)})")
    p.set_defaults(func=cmd_figures)


def cmd_figures(args):
    from .figures import check_out_dir, render_figures

    check_out_dir(args.out)
    render_figures(args.out, args.only)
    return 0
