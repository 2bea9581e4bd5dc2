#!/usr/bin/env python
"""lqh interactive app (polyscope). The GUI is the subject of issue 6.

Until it lands this entry point says so plainly and exits 0, after checking
that the library and the default mesh load.
"""
import sys
from pathlib import Path


def main(argv=None):
    import lqh
    default = Path(__file__).resolve().parent / "assets" / "bar.obj"
    args = list(sys.argv[1:] if argv is None else argv)
    path = args[0] if args else str(default)
    try:
        mesh = lqh.read_mesh(path)
    except lqh.LqhError as exc:
        print(f"lqh-app: error: {exc}", file=sys.stderr)
        return 2
    print(f"lqh: loaded {path} ({mesh.n_vertices} vertices, {mesh.n_faces} faces).")
    print("The interactive polyscope GUI is coming (issue 6). Meanwhile use the command line: lqh field --help")
    return 0


if __name__ == "__main__":
    sys.exit(main())
