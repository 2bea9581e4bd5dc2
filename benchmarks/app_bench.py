"""Responsiveness of the app: frame times during a scripted drag, with and without the solver.

``python -m benchmarks.app_bench [MESH] [--steps 100] [--size W H]`` opens the mesh
headlessly (EGL), makes a handle region, and Ctrl+drags it for ``--steps``
frames through synthetic mouse events, one frame per step, while the solver
re-solves (the newest request wins). It prints a table of the frame-time
distribution against two baselines measured in the same run: the same number
of frames with nothing happening, and the same drag with the solver switched
off (the requests are dropped). The drag runs twice with the solver on: in
the app's solver process, and on a thread of the app's own process (the
design before, which polyscope's GIL-holding frames starve). ``callback`` is
the time spent in the app's own per-frame code (draining results, mouse,
panel); ``frame`` is the whole ``frame_tick`` including rendering; ``solve``
is the wall time of the solves shown, as the solver measured it.

Default mesh: ../shared/meshes/horse.ply (48,485 vertices) when present,
otherwise the generated 40,962-vertex blob.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _stats(xs):
    a = np.asarray(xs) * 1e3
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max()),
            "mean": float(a.mean())}


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.app_bench", description=__doc__.splitlines()[0])
    p.add_argument("mesh", nargs="?")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--size", type=int, nargs=2, default=(1280, 800))
    p.add_argument("--radius", type=float, default=0.1, help="influence radius (fraction of the diagonal)")
    p.add_argument("--lam", type=float, help="a fixed lambda instead of the radius: every drag step solves "
                                             "(under radius control a translation reuses its field)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    import polyscope as ps
    import lqh
    from lqh.app.viewer import App
    from lqh.app.worker import SolverWorker
    from lqh.core.mesh import Mesh
    from lqh.core.shapes import blob

    shared = Path(__file__).resolve().parents[2] / "shared" / "meshes" / "horse.ply"
    if args.mesh:
        mesh = lqh.read_mesh(args.mesh)
    elif shared.exists():
        mesh = lqh.read_mesh(shared)
    else:
        V, F = blob(6)
        mesh = Mesh(V, F, path="blob(6)")
    print(f"mesh {mesh.path}: {mesh.n_vertices:,} vertices", file=sys.stderr)
    ps.set_use_prefs_file(False)
    ps.set_allow_headless_backends(True)
    ps.init("openGL3_egl")
    ps.set_window_size(*args.size)
    ps.set_ground_plane_mode("none")
    ps.set_frame_tick_limit_fps_mode("ignore_limits")
    app = App(mesh)
    ps.set_user_callback(app.callback)
    W, H = ps.get_window_size()
    # a handle facing the camera near the middle of the view
    app.tick(3)
    V = mesh.V
    cam = ps.get_view_camera_parameters()
    look = np.asarray(cam.get_look_dir())
    pix = np.array([app.project(v) for v in V[:: max(1, len(V) // 4000)]])
    idx = np.arange(len(V))[:: max(1, len(V) // 4000)]
    centre = np.array([W * 0.45, H * 0.5])
    order = np.argsort(np.linalg.norm(pix - centre, axis=1))
    depth = (V[idx] - cam.get_position()) @ look
    v = int(idx[order[np.argmin(depth[order[:50]])]])          # front-most of the 50 nearest the centre
    app.session.params.radius = args.radius
    if args.lam is not None:
        app.session.params.lam, app.session.params.use_radius = args.lam, False
    app.session.params.brush = 0.01
    app.session.toggle_handle(v)
    app.submit(canonical=True)
    t0 = time.perf_counter()
    app.wait_solve()
    print(f"handle region of {len(app.session.edit.handles)} vertices; first solve {time.perf_counter() - t0:.2f} s",
          file=sys.stderr)

    def frames(n, drag, solver=True):
        import polyscope.imgui as psim
        io = psim.GetIO()
        start = app.project(app.V_shown[v])
        cb0 = len(app.frame_times)
        ft, solves = [], []
        submit = app.submit
        if not solver:
            app.submit = lambda canonical=False: None             # requests dropped: no solve runs
        try:
            if drag:
                io.AddKeyEvent(psim.ImGuiMod_Ctrl, True)
                io.AddMousePosEvent(*start)
                app.tick()
                io.AddMouseButtonEvent(0, True)
                app.tick()
            for k in range(n):
                if drag:
                    io.AddMousePosEvent(start[0] + 0.6 * k, start[1] - 0.4 * k)
                a = time.perf_counter()
                seen = app._applied
                app.tick()
                ft.append(time.perf_counter() - a)
                if app._applied != seen and app.stats:
                    solves.append(app.stats["solve_seconds"])
            if drag:
                io.AddMouseButtonEvent(0, False)
                app.tick()
                io.AddKeyEvent(psim.ImGuiMod_Ctrl, False)
                app.tick()
        finally:
            app.submit = submit
        cbs = app.frame_times[cb0 + (2 if drag else 0): cb0 + (2 if drag else 0) + n]
        return ft, cbs, len(solves), solves          # solves shown: the replies the frames applied

    def reset():
        """The handle back where it was before any drag, solved: each drag below starts the same."""
        app.session.set_transform([0.0, 0.0, 0.0], record=False)
        app.submit(canonical=True)
        app.wait_solve()

    def use(worker_class):
        app.worker.stop()
        app.worker = worker_class(mesh)
        app._wanted = app._applied = 0                          # a new worker numbers from 1
        reset()

    idle_f, idle_cb, _, _ = frames(args.steps, drag=False)
    off_f, off_cb, _, _ = frames(args.steps, drag=True, solver=False)
    reset()
    on_f, on_cb, applied, on_s = frames(args.steps, drag=True)
    app.wait_solve()
    use(SolverWorker)
    th_f, th_cb, th_applied, th_s = frames(args.steps, drag=True)
    app.wait_solve()
    rows = [("idle (no input, no solver)", idle_f, idle_cb, 0, []), ("drag, solver off", off_f, off_cb, 0, []),
            ("drag, solver process", on_f, on_cb, applied, on_s),
            ("drag, solver thread (before)", th_f, th_cb, th_applied, th_s)]
    base = np.median(idle_f)
    out = {"mesh": str(mesh.path), "n_vertices": mesh.n_vertices, "steps": args.steps,
           "handles": len(app.session.edit.handles), "rows": []}
    for name, f, cb, n_applied, sv in rows:
        out["rows"].append({"run": name, "frame_ms": _stats(f), "callback_ms": _stats(cb),
                            "frame_ratio_to_idle": float(np.median(f) / base), "solves_applied": n_applied,
                            "solve_ms": _stats(sv) if sv else None})
    if args.json:
        app.worker.stop()
        print(json.dumps(out))
        return 0
    print(f"\n{out['mesh']} ({out['n_vertices']:,} vertices), handle region {out['handles']} vertices, "
          f"{args.steps}-frame drag, window {W}x{H}, software GL")
    print(f"{'run':28s} {'frame med':>9s} {'p95':>7s} {'max':>7s} {'/idle':>6s} {'callback med':>12s} "
          f"{'p95':>6s} {'max':>6s} {'solves shown':>12s} {'solve med':>9s} {'max':>7s}")
    for r in out["rows"]:
        f, c, sv = r["frame_ms"], r["callback_ms"], r["solve_ms"]
        solve = f"{sv['median']:8.1f}ms {sv['max']:7.1f}" if sv else f"{'-':>9s} {'-':>7s}"
        print(f"{r['run']:28s} {f['median']:8.1f}ms {f['p95']:6.1f} {f['max']:7.1f} {r['frame_ratio_to_idle']:6.2f} "
              f"{c['median']:11.2f}ms {c['p95']:6.2f} {c['max']:6.2f} {r['solves_applied']:12d} {solve}")
    on, th = out["rows"][2]["solve_ms"], out["rows"][3]["solve_ms"]
    if on and th:
        print(f"median solve, process / thread: {on['median'] / th['median']:.2f}")
    last = app.stats or {}
    print(f"last solve (the thread's, after its drag): {last.get('status')} by {last.get('solver')}, "
          f"support {last.get('support_size')}, "
          f"{(last.get('solve_seconds') or 0) * 1e3:.0f} ms")
    app.worker.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
