"""``lqh-app`` (``python app.py``, ``python -m lqh.app``): the command line, polyscope's window, and
the headless run of a script (``--headless --script ACTIONS.json [--screenshot OUT.png] [--size W H]``),
which runs a list of actions through the same code paths as the mouse (synthetic ImGui events) and
prints one JSON line per applied solve (see :data:`lqh.app.script.ACTIONS`).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from lqh.app.autosave import Autosave
from lqh.app.schema import read_json
from lqh.app.scene import WINDOW, configure
from lqh.app.script import check_script
from lqh.app.viewer import App
from lqh.core.demo import demo_mesh_path
from lqh.errors import InputError, LqhError

DEFAULT_MESH = "blob.obj"          # a demo mesh (lqh.core.demo), generated into the cache when absent


def _parser():
    p = argparse.ArgumentParser(prog="lqh-app", description="Interactive localized deformation (polyscope).")
    p.add_argument("mesh", nargs="?", help=f"triangle mesh to open (default: the generated {DEFAULT_MESH})")
    p.add_argument("--headless", action="store_true", help="render off-screen (EGL), for scripts and screenshots")
    p.add_argument("--script", metavar="ACTIONS.json", help="run these actions (see lqh.app.script.ACTIONS), then exit")
    p.add_argument("--screenshot", metavar="OUT.png", help="capture the final view")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"), default=None, help="window size in pixels")
    p.add_argument("--session", metavar="SESSION.json", help="open a saved session")
    p.add_argument("--restore", action="store_true",
                   help="restore the session autosaved by a run that crashed (see LQH_STATE_DIR)")

    def error(message):
        p.exit(2, f"lqh-app: error: {message}\n")

    p.error = error
    return p


def _has_display():
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("win32", "darwin")


def main(argv=None):
    args = _parser().parse_args(argv)
    try:
        return _main(args)
    except LqhError as exc:
        print(f"lqh-app: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _main(args):
    from lqh.core.mesh import read_mesh
    actions = _read_script(args.script, args.headless) if args.script else None
    _check_args(args)
    mesh = read_mesh(args.mesh if args.mesh else demo_mesh_path(DEFAULT_MESH))
    ps = _open_window(args.headless, args.size)
    out = (lambda d: print(json.dumps(d), flush=True)) if args.headless else None
    app = App(mesh, headless=args.headless, out=out)
    app.scene.frame()
    app.autosave = Autosave.start()
    if app.autosave.offer and out:
        out({"event": "restore_available", "session": app.autosave.offer})
    ps.set_user_callback(app.callback)
    ps.set_open_imgui_window_for_user_callback(True)
    ps.set_files_dropped_callback(lambda paths: app.load_mesh(paths[0]))
    if args.session:
        app.load_session(args.session)
    elif args.restore:
        if not app.autosave.offer:
            raise InputError("--restore: there is no crashed session to restore")
        app.restore()
    if args.headless:
        ps.set_frame_tick_limit_fps_mode("ignore_limits")
        app.tick(2)
    try:
        if args.headless:
            _run_script(app, actions, args.screenshot)
        else:
            ps.show()
    finally:
        app.worker.stop()
        app.autosave.close(app.session)
    return 0


def _read_script(path, headless):
    """The checked actions of script file ``path`` (only a headless run takes a script)."""
    actions = read_json(path, "script")
    check_script(actions, path)
    if not headless:
        raise InputError("--script runs only with --headless")
    return actions


def _check_args(args):
    """What can be refused before the mesh is read and a window opens."""
    if args.screenshot:
        from lqh.core.atomic import check_output_path
        check_output_path(args.screenshot)
    if args.size is not None and (min(args.size) < 16 or max(args.size) > 8192):
        raise InputError(f"--size must be between 16 and 8192 pixels, got {args.size[0]} {args.size[1]}")
    if not args.headless and not _has_display():
        raise InputError("no display found (DISPLAY is not set); use --headless with --script and --screenshot, "
                         "or run under a desktop session or Xvfb")


def _open_window(headless, size):
    """polyscope, set up and initialised for the app (off-screen with EGL when ``headless``)."""
    import polyscope as ps
    ps.set_use_prefs_file(False)
    ps.set_window_size(*(size or WINDOW))     # before init: the window opens at its final size
    ps.set_program_name("lqh")
    ps.set_print_prefix("[lqh] ")
    try:
        if headless:
            ps.set_allow_headless_backends(True)
            ps.init("openGL3_egl")
        else:
            ps.init()
    except Exception as exc:
        raise InputError(f"could not open an OpenGL window ({str(exc).splitlines()[0][:120]}); "
                         "try --headless") from None
    configure(ps, size)
    return ps


def _run_script(app, actions, screenshot):
    """Run ``actions`` headlessly, wait for the last solve, and capture ``screenshot`` (a path or None)."""
    for k, act in enumerate(actions or [], 1):
        try:
            app.run_action(act)
        except LqhError as exc:
            raise InputError(f"script step {k} ({next(iter(act))}): {exc}") from None
    app.wait_solve()
    if screenshot:
        app.tick()
        app.screenshot(screenshot)


if __name__ == "__main__":
    sys.exit(main())
