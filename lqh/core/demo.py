"""The demo meshes, generated in code: ``python -m lqh.core.demo FOLDER`` writes them.

* ``blob.obj``: the app's default mesh (:func:`lqh.core.shapes.blob`, 10,242 vertices).
* ``bar.obj``: the paper's Fig. 1 domain (:func:`lqh.core.shapes.bar`).
* ``merge_body.obj`` and ``merge_head.obj``: the merging demo pair of
  :func:`lqh.core.shapes.merge_demo_pair` (a body with an open neck, and a
  head whose open neck is narrower, tilted, shifted and differently sampled).

The repository keeps a copy in ``assets/`` for the README's examples; an
installed package has none, so :func:`demo_mesh_path` writes a mesh into the
user's cache folder the first time it is asked for. The files are written
with :func:`lqh.core.mesh.write_mesh` (atomic, 17 significant digits).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from lqh.core.mesh import write_mesh
from lqh.core.shapes import bar, blob, merge_demo_pair

DEMO_MESHES = {
    "blob.obj": blob,
    "bar.obj": bar,
    "merge_body.obj": lambda: merge_demo_pair()[0],
    "merge_head.obj": lambda: merge_demo_pair()[1],
}


def cache_dir() -> Path:
    """Where generated demo meshes live: ``$LQH_CACHE``, else ``$XDG_CACHE_HOME/lqh``, else ``~/.cache/lqh``."""
    if os.environ.get("LQH_CACHE"):
        return Path(os.environ["LQH_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "lqh"


def reference_meshes(folder=None) -> Path | None:
    """The folder of real test meshes (horse.ply, woody.obj, ...): ``folder``, else ``$LQH_MESHES``, else None.

    Figures and benchmarks use these meshes when they are there and say what
    stands in for them when they are not; the package ships none.
    """
    folder = folder or os.environ.get("LQH_MESHES")
    return Path(folder) if folder else None


def demo_mesh(name: str):
    """The demo mesh ``name`` (a key of :data:`DEMO_MESHES`) as ``(V, F)``, generated in memory."""
    if name not in DEMO_MESHES:
        raise KeyError(f"no demo mesh {name!r}; the demo meshes are {', '.join(DEMO_MESHES)}")
    return DEMO_MESHES[name]()


def demo_mesh_path(name: str) -> Path:
    """A file holding the demo mesh ``name``: in the cache folder, written there when absent."""
    path = cache_dir() / "demo" / name
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        write_mesh(path, *demo_mesh(name))
    return path


def write_demo_assets(folder, names=None):
    """Write the demo meshes (all, or ``names``) into ``folder``; returns the paths written."""
    folder = Path(folder)
    paths = []
    for name in names or DEMO_MESHES:
        write_mesh(folder / name, *demo_mesh(name))
        paths.append(folder / name)
    return paths


def main(argv=None):
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m lqh.core.demo FOLDER", file=sys.stderr)
        return 2
    for p in write_demo_assets(args[0]):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
