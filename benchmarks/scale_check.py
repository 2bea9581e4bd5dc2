"""Scale check: a 1M-vertex mesh through the library and the CLI, with time and peak memory.

``python -m benchmarks.scale_check [--mesh heightfield|grid|sphere] [--n 1000] [--support 2000] [--json]``

Steps, each timed, with the process's peak resident memory after it
(``resource.getrusage(...).ru_maxrss``, which only grows):

1. generate the mesh and write it as binary PLY (a temporary folder),
2. ``lqh.read_mesh`` (parse and validate),
3. ``lqh.build_energy`` (cotangent Laplacian, mass, ``A L M^-1 L``),
4. ``lqh.Deformer`` set-up with the handle,
5. the first deform, lam chosen (beforehand, untimed) for a support of about
   ``--support`` vertices,
6. a warm deform (the handle dragged a little further),
7. the CLI, ``lqh deform MESH --handle I --offset ... --lam X -o OUT.ply`` in its
   own process (its wall time and peak memory).

The target (issue 7): under 6 GB and 10 s, set-up included. The default mesh
is a 1000 x 1000 height field (1,000,000 vertices, 1,996,002 faces) so that
the deformation is 3-D; ``grid`` is the same mesh flat, ``sphere`` an
icosphere with 8 subdivisions (655,362 vertices).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

TARGET_SECONDS = 10.0
TARGET_BYTES = 6e9


def peak_rss(children=False):
    """Peak resident memory in bytes (Linux reports ru_maxrss in kB)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF)
    return r.ru_maxrss * (1 if sys.platform == "darwin" else 1024)


def make_mesh(kind="heightfield", n=1000):
    from lqh.core import shapes
    if kind == "sphere":
        return shapes.icosphere(8)
    V, F = shapes.grid(n, n)
    if kind == "heightfield":
        V = V.copy()
        V[:, 2] = 0.05 * np.sin(3.0 * V[:, 0]) * np.cos(2.0 * V[:, 1])
    return V, F


def lam_for_support(mesh, E, handle, target, value):
    """lam whose field has about ``target`` vertices in its support.

    A first guess from the scaling law (a geodesic disk of ``target`` vertex
    areas), then power-law corrections (support ~ lam^(-1/2) for the
    biharmonic energy) on the scalar field with the drag length as its
    handle value: the experiment's choice of lam, not part of the timed work.
    """
    from lqh.core.fields import LocalizedField
    from lqh.solvers.local import lam_for_radius
    radius = np.sqrt(target * E.m[handle] / np.pi)
    lam = lam_for_radius(E, handle, value, radius)
    field = LocalizedField(mesh.V, mesh.F, E=E)
    for _ in range(6):
        s = len(field.solve([handle], [value], lam).support)
        if abs(s - target) <= 0.1 * target:
            break
        lam *= (max(s, 1) / target) ** 2
    return lam


def run(kind="heightfield", n=1000, support=2000, cli=True, folder=None, log=None):
    """Run the steps; returns a dict with the rows and the totals."""
    import lqh
    rows = []
    say = log or (lambda s: None)

    def step(name, fn):
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        rows.append({"step": name, "seconds": dt, "peak_rss_bytes": peak_rss()})
        say(f"{name}: {dt:.2f} s, peak {peak_rss() / 1e9:.2f} GB")
        return out

    own = folder is None
    tmp = tempfile.mkdtemp(prefix="lqh-scale-") if own else folder
    path = os.path.join(tmp, f"{kind}.ply")
    try:
        def generate():
            V, F = make_mesh(kind, n)
            lqh.write_mesh(path, V, F)
            return V, F
        V, F = step("generate + write PLY", generate)
        mesh = step("read_mesh", lambda: lqh.read_mesh(path))
        del V, F
        E = step("build_energy (biharmonic)", lambda: lqh.build_energy(mesh.V, mesh.F))
        handle = int(np.argmin(((mesh.V - mesh.V.mean(axis=0)) ** 2).sum(axis=1)))     # near the middle
        dim = 2 if mesh.planar else 3
        off = np.array([0.0, 0.0, 0.02]) if dim == 3 else np.array([0.02, 0.01])
        # grouped mode on one translated group solves the scalar field of the drag length / sqrt(A)
        lam = lam_for_support(mesh, E, handle, support, float(np.linalg.norm(off)) / np.sqrt(E.area))
        say(f"lam {lam:.4g} (chosen for a support of about {support} vertices; not timed)")
        d = step("Deformer set-up", lambda: lqh.Deformer(mesh.V, mesh.F, E=E).set_handles([[handle]]))
        first = step("first deform", lambda: d.deform(offsets=[off], lam=lam))
        warm = step("warm deform", lambda: d.deform(offsets=[off * 1.1], lam=lam))
        result = {"mesh": kind, "n_vertices": mesh.n_vertices, "n_faces": mesh.n_faces, "handle": handle,
                  "lam": lam, "support": int(len(first.support)), "status": first.status,
                  "warm_support": int(len(warm.support)), "warm_status": warm.status,
                  "kkt_residual": first.kkt_residual, "rows": rows}
        setup = sum(r["seconds"] for r in rows[1:5])            # read + energy + deformer + first deform
        result["library_seconds"] = setup
        result["library_peak_bytes"] = peak_rss()
        if cli:
            out = os.path.join(tmp, "out.ply")
            cmd = [sys.executable, "-m", "lqh", "deform", path, "--handle", str(handle), "--offset",
                   *map(repr, off.tolist()), "--lam", repr(lam), "-o", out, "--json"]
            t0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True)
            dt = time.perf_counter() - t0
            rows.append({"step": "CLI lqh deform (own process)", "seconds": dt,
                         "peak_rss_bytes": peak_rss(children=True)})
            say(f"CLI: {dt:.2f} s, exit {p.returncode}")
            result["cli_exit"] = p.returncode
            result["cli_stderr"] = p.stderr.strip()[-500:]
            if p.returncode == 0:
                info = json.loads(p.stdout.strip().splitlines()[-1])
                result["cli_support"] = info["support_size"]
                result["cli_status"] = info["status"]
                # the CLI wrote the same deformation as the library
                result["cli_matches_library"] = bool(np.array_equal(lqh.read_mesh(out).V, first.V))
    finally:
        if own:
            for f in os.listdir(tmp):
                os.unlink(os.path.join(tmp, f))
            os.rmdir(tmp)
    return result


def format_table(res):
    lines = [f"scale check: {res['mesh']}, {res['n_vertices']:,} vertices, {res['n_faces']:,} faces; "
             f"lam {res['lam']:.4g}, support {res['support']:,} vertices ({res['status']}), "
             f"warm support {res['warm_support']:,} ({res['warm_status']})",
             "",
             "| step | seconds | peak memory (GB) |",
             "|---|---:|---:|"]
    for r in res["rows"]:
        lines.append(f"| {r['step']} | {r['seconds']:.2f} | {r['peak_rss_bytes'] / 1e9:.2f} |")
    ok_t = res["library_seconds"] <= TARGET_SECONDS
    ok_m = res["library_peak_bytes"] <= TARGET_BYTES
    lines += ["",
              f"library, read_mesh to first deform: {res['library_seconds']:.2f} s "
              f"(target {TARGET_SECONDS:g} s: {'met' if ok_t else 'MISSED'}), peak {res['library_peak_bytes'] / 1e9:.2f} GB "
              f"(target {TARGET_BYTES / 1e9:g} GB: {'met' if ok_m else 'MISSED'})"]
    if "cli_exit" in res:
        cli = res["rows"][-1]
        lines.append(f"CLI: exit {res['cli_exit']}, {cli['seconds']:.2f} s wall (interpreter start and the "
                     f"PLY write included), peak {cli['peak_rss_bytes'] / 1e9:.2f} GB"
                     + (f", support {res['cli_support']:,}, same vertices as the library: "
                        f"{res['cli_matches_library']}" if res["cli_exit"] == 0 else f": {res['cli_stderr']}"))
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.scale_check", description=__doc__.split("\n\n")[0])
    p.add_argument("--mesh", choices=["heightfield", "grid", "sphere"], default="heightfield")
    p.add_argument("--n", type=int, default=1000, help="grid side (heightfield, grid): n*n vertices")
    p.add_argument("--support", type=int, default=2000, help="wanted support size of the deform")
    p.add_argument("--no-cli", action="store_true", help="skip the CLI run")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = p.parse_args(argv)
    res = run(args.mesh, args.n, args.support, cli=not args.no_cli,
              log=lambda s: print(s, file=sys.stderr, flush=True))
    print(json.dumps(res) if args.json else format_table(res))
    ok = res["status"] in ("solved", "solved_fallback") and res.get("cli_exit", 0) == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
