"""How fast the coarse-proxy preview answers, against the exact solve it stands in for (issue 18).

``python -m benchmarks.preview_bench [MESH] [--handles 100 20000 40000] [--no-exact] [--json]``

On the mesh (default: ../shared/meshes/horse.ply, 48,485 vertices) the app's
requests are replayed for each handle vertex, with the app's defaults
(grouped, biharmonic, consistent, radius control), one drag offset of about
4% of the diagonal:

* ``click``: a new handle set at radius 0.1, 0.25 and 0.4, each on a proxy
  and a deformer that know nothing yet (the first solve that moves it);
* ``drag``: one drag step at radius 0.25 after that click (the same handles
  and radius, a new offset);
* ``radius``: the radius slider from 0.25 to 0.3, 0.35 ... 0.5 on the same
  handles.

Columns, all measured in the same run: the exact solve (what the app's solver
does next: ``Deformer.deform(radius=..., canonical=...)`` on the full mesh,
its wall and CPU seconds, support and status: ``inaccurate`` where it ended
short of its tolerance, which stops its radius search at the first guess, so
its radius is not the one asked); ``old``, the proxy preview as it was built
before issue 18's item 2 (a Deformer on the proxy with the local solver's
default settings, warm starts included, searching the radius itself from the
scaling law to 2% of the proxy's own diagonal), and ``new``,
:meth:`lqh.deform.preview.CoarseProxy.deform`: wall and CPU milliseconds and
the proxy solves each made; ``ext%``, how far the new preview's extent is
from the radius; ``L2``, each preview's relative L2 distance from the exact
displacement; ``pred``, the new preview's predicted support and whether
:func:`lqh.deform.preview.wants_preview` would preview it when nothing is
known (against the app's PREVIEW_SUPPORT); the ratios exact/new and old/new
(wall). The machine may be shared: CPU seconds are about what an idle
machine takes, wall seconds what this one took.

A second table times the proxy's build: in a process of its own as the app
runs it (spawn, imports, decimation, prolongation, the answer sent back),
then its parts in this process: libigl's decimation, the prolongation
(closest points and barycentric coordinates), and the proxy's deformer
set-up (operators and a first solve).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared" / "meshes"


class Clock:
    """Wall and CPU seconds of one call."""

    def __call__(self, fn, *args, **kw):
        t, c = time.perf_counter(), time.process_time()
        out = fn(*args, **kw)
        self.wall, self.cpu = time.perf_counter() - t, time.process_time() - c
        return out


class OldPreview:
    """The proxy preview as it was: the proxy's Deformer (default solver settings) searching the radius
    itself from the scaling law to 2%, the radius a fraction of the proxy's own diagonal."""

    def __init__(self, proxy):
        from scipy.spatial import cKDTree
        from lqh.deform import Deformer
        self.proxy = proxy
        self.tree = cKDTree(proxy.Vc)
        self.d = Deformer(proxy.Vc, proxy.Fc)

    def deform(self, h, offset, radius):
        p = self.proxy
        c = int(self.tree.query(p.V[h])[1])
        self.d.set_handles([[c]])
        res = self.d.deform(radius=radius, offsets=[offset])
        U = np.asarray(p.P @ res.U)
        U[h] = offset
        return U, res.solves


def rel(a, b):
    nb = np.linalg.norm(b)
    return float(np.linalg.norm(a - b) / nb) if nb else float("nan")


def bench_build(V, F, log):
    import igl
    from lqh.deform import Deformer
    from lqh.deform.preview import PROXY_FACES, PROXY_SETTINGS, CoarseProxy
    from lqh.app.jobs import run_in_process
    clk, rows = Clock(), []

    def in_process():
        job, box = run_in_process(CoarseProxy.build_parts, V, F, name="lqh-proxy")
        job.join()
        return box
    box = clk(in_process)
    rows.append(("in its own process (the app's run_in_process)", clk.wall, float("nan")))
    assert "out" in box, box
    Vc, Fc, _, _ = clk(igl.decimate, np.asfortranarray(V), np.asfortranarray(F), PROXY_FACES)
    rows.append(("igl.decimate", clk.wall, clk.cpu))
    Vc, Fc = np.ascontiguousarray(Vc), np.ascontiguousarray(Fc, dtype=np.int64)
    clk(igl.point_mesh_squared_distance, V, Vc, Fc)
    rows.append(("  closest points (point_mesh_squared_distance)", clk.wall, clk.cpu))
    P = clk(CoarseProxy._prolongation, V, Vc, Fc)
    rows.append(("prolongation (closest points + barycentric)", clk.wall, clk.cpu))
    proxy = clk(CoarseProxy, V, F, parts=(Vc, Fc, P))
    rows.append(("CoarseProxy(parts=...) in the solver process", clk.wall, clk.cpu))
    d = clk(Deformer, Vc, Fc, settings=PROXY_SETTINGS)
    rows.append(("proxy Deformer (operators)", clk.wall, clk.cpu))
    clk(lambda: d.set_handles([[0]]).deform(offsets=[[0.0, 0.01, 0.0]], lam=1e4))
    rows.append(("proxy's first solve", clk.wall, clk.cpu))
    log(f"proxy: {len(Vc):,} vertices, {len(Fc):,} faces")
    return rows, (Vc, Fc, P)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.preview_bench", description=__doc__.splitlines()[0])
    p.add_argument("mesh", nargs="?")
    p.add_argument("--handles", type=int, nargs="+", default=[100, 20000, 40000])
    p.add_argument("--clicks", type=float, nargs="+", default=[0.1, 0.25, 0.4])
    p.add_argument("--sweep", type=float, nargs="+", default=[0.3, 0.35, 0.4, 0.45, 0.5])
    p.add_argument("--no-exact", action="store_true", help="skip the exact solves (and the ratios)")
    p.add_argument("--numpy", action="store_true", help="the numpy kernels (default: compiled, as the app runs)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    import lqh
    from lqh.app.worker import PREVIEW_SUPPORT
    from lqh.core.energy import build_energy
    from lqh.deform import Deformer
    from lqh.deform.preview import CoarseProxy, wants_preview
    from lqh.solvers import kernels

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    if not args.numpy:
        kernels.load_compiled()
    path = Path(args.mesh) if args.mesh else SHARED / "horse.ply"
    mesh = lqh.read_mesh(path)
    V, F = mesh.V, mesh.F
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    off = np.array([0.0, 0.04, 0.02]) * diag
    build, parts = bench_build(V, F, log)
    E = build_energy(V, F) if not args.no_exact else None
    clk = Clock()

    # warm-up: first calls pay for imports and compiled kernels' loading
    CoarseProxy(V, F, parts=parts).deform([[0]], [off], radius=0.2)
    OldPreview(CoarseProxy(V, F, parts=parts)).deform(0, off, 0.2)

    rows = []

    def row(case, h, r, exact, ex_req, new_proxy, old, offset, canonical):
        out = {"case": case, "handle": h, "radius": r}
        ex = None
        if exact is not None:
            ex = clk(exact.deform, offsets=[offset], radius=r, canonical=canonical)
            out.update(exact_wall=clk.wall, exact_cpu=clk.cpu, exact_support=int(len(ex.support)),
                       exact_status=ex.status, exact_solves=ex.solves, exact_radius=ex.radius)
        for name in (("old", "new") if len(rows) % 2 == 0 else ("new", "old")):
            if name == "old":
                U, solves = clk(old.deform, h, offset, r)
                out.update(old_wall=clk.wall, old_cpu=clk.cpu, old_solves=solves)
                out["old_l2"] = rel(U, ex.U) if ex is not None else None
            else:
                pv = clk(new_proxy.deform, [[h]], [offset], radius=r)
                out.update(new_wall=clk.wall, new_cpu=clk.cpu, new_solves=pv.solves,
                           new_ext=abs(pv.radius - r) / r, predicted=pv.predicted_support,
                           previewed=wants_preview(None, pv, PREVIEW_SUPPORT),
                           proxy_support=pv.proxy_support)
                out["new_l2"] = rel(pv.U, ex.U) if ex is not None else None
        rows.append(out)
        log(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in out.items()))

    for h in args.handles:
        for r in args.clicks:
            exact = None if args.no_exact else Deformer(V, F, E=E).set_handles([[h]])
            row("click", h, r, exact, None, CoarseProxy(V, F, parts=parts),
                OldPreview(CoarseProxy(V, F, parts=parts)), off, True)
        # one session on this handle: click at 0.25, a drag step, then the radius slider
        exact = None if args.no_exact else Deformer(V, F, E=E).set_handles([[h]])
        new_proxy, old = CoarseProxy(V, F, parts=parts), OldPreview(CoarseProxy(V, F, parts=parts))
        if exact is not None:
            exact.deform(offsets=[off], radius=0.25, canonical=True)
        new_proxy.deform([[h]], [off], radius=0.25)
        old.deform(h, off, 0.25)
        off2 = off * 1.1 + np.array([0.002, 0.0, 0.0]) * diag
        row("drag", h, 0.25, exact, None, new_proxy, old, off2, False)
        for r in args.sweep:
            row("radius", h, r, exact, None, new_proxy, old, off2, True)

    if args.json:
        print(json.dumps({"build": build, "rows": rows}, indent=1))
        return 0
    print(f"{path.name}: {len(V):,} vertices; proxy {len(parts[0]):,} vertices; "
          f"kernels {'numpy' if args.numpy else 'compiled'}; drag {np.linalg.norm(off) / diag:.3f} of the diagonal")
    print()
    print(f"{'proxy build':48s} {'wall s':>7s} {'cpu s':>7s}")
    for name, w, c in build:
        print(f"{name:48s} {w:7.3f} " + ("      -" if c != c else f"{c:7.3f}"))
    print()
    hdr = (f"{'case':6s} {'handle':>6s} {'r':>5s} | {'exact s':>7s} {'cpu':>6s} {'support':>7s} {'status':>10s} | "
           f"{'old ms':>7s} {'cpu':>6s} {'n':>2s} | {'new ms':>7s} {'cpu':>6s} {'n':>2s} {'ext%':>5s} | "
           f"{'L2 old':>6s} {'L2 new':>6s} | {'pred':>6s} {'prev':>4s} | {'exact/new':>9s} {'old/new':>7s}")
    print(hdr)
    print("-" * len(hdr))
    for o in rows:
        ex = "exact_wall" in o
        print(f"{o['case']:6s} {o['handle']:6d} {o['radius']:5.2f} | "
              + (f"{o['exact_wall']:7.2f} {o['exact_cpu']:6.2f} {o['exact_support']:7d} {o['exact_status']:>10s} | "
                 if ex else f"{'-':>7s} {'-':>6s} {'-':>7s} {'-':>10s} | ")
              + f"{1e3 * o['old_wall']:7.0f} {1e3 * o['old_cpu']:6.0f} {o['old_solves']:2d} | "
              f"{1e3 * o['new_wall']:7.0f} {1e3 * o['new_cpu']:6.0f} {o['new_solves']:2d} {100 * o['new_ext']:5.1f} | "
              + (f"{o['old_l2']:6.3f} {o['new_l2']:6.3f} | " if ex else f"{'-':>6s} {'-':>6s} | ")
              + f"{o['predicted']:6d} {'yes' if o['previewed'] else 'no':>4s} | "
              + (f"{o['exact_wall'] / o['new_wall']:9.1f} " if ex else f"{'-':>9s} ")
              + f"{o['old_wall'] / o['new_wall']:7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
