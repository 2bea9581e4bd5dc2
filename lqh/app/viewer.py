"""The interactive app: point-and-drag localized deformation on polyscope.

``python app.py [MESH]`` (or ``lqh-app``, :func:`lqh.app.launch.main`) opens the mesh (by default
the generated ``blob.obj``).

* **Ctrl+click** a vertex to make it a handle; Ctrl+click a handle to remove
  it. With a brush radius set in the panel one click selects a region.
* **Ctrl+drag** a handle to move the handle group in the plane through it
  that faces the camera; the camera stays still.
* **Alt+click** marks or unmarks a fixed vertex (used by the ``global``
  baseline, and held still by every mode).
* Plain mouse actions keep polyscope's camera controls.

Solves run off the UI thread, in a solver process
(:class:`lqh.app.process.SolverProcess`, whose worker thread takes the newest
request): polyscope's frame loop holds the GIL, so a solver thread in this
process would run only in the gaps between frames. Results are applied on
the main thread, and the UI never waits on a solve. If a solve fails or misses its tolerance the last
good result stays on screen with a warning.

:class:`App` holds the session, the solver and the user's actions, and is made of parts with one
job each: :class:`~lqh.app.scene.Scene` (what polyscope shows, the camera),
:class:`~lqh.app.mouse.Mouse` and :class:`~lqh.app.mouse.HandleGizmo` (pointer input),
:class:`~lqh.app.panel.Panel` (the ImGui panel), :class:`~lqh.app.merge_view.MergeView` and
:class:`~lqh.app.script.ScriptRunner` (``--headless --script``: see :data:`lqh.app.script.ACTIONS`).
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from lqh.app.autosave import default_paths, output_dir
from lqh.app.jobs import run_in_process
from lqh.app.merge_view import MergeView
from lqh.app.mouse import HandleGizmo, Mouse
from lqh.app.panel import Panel
from lqh.app.png import write_png
from lqh.app.process import SolverProcess
from lqh.app.scene import Scene
from lqh.app.script import ScriptRunner
from lqh.app.session import Session
from lqh.app.worker import SolverWorker
from lqh.errors import InputError, LqhError

#: Time each frame hands the GIL to a busy solver thread (only where the solver could not get
#: a process of its own: see :func:`_solver_worker`).
YIELD_SECONDS = 0.01

#: The stats of a solve that its JSON line (``out``) carries.
_SOLVE_LINE = ("status", "solver", "iterations", "solve_seconds", "support_size", "kkt_residual", "lam", "radius",
               "mode", "solves", "waited_seconds")


def _solver_worker(mesh):
    """The solver process; a thread in this process only where a process cannot be started."""
    try:
        return SolverProcess(mesh)
    except OSError as exc:                          # (no process could be spawned)
        print(f"lqh-app: warning: no solver process ({exc}); solving on a thread, which is slower",
              file=sys.stderr)
        return SolverWorker(mesh)


class App:
    """The polyscope front end: the session and its solver, the user's actions, and applying solves."""

    def __init__(self, mesh, headless=False, out=None):
        import polyscope as ps
        import polyscope.imgui as psim
        self.ps, self.psim = ps, psim
        self.headless = headless
        self.out = out                      # callable(dict) for per-solve JSON lines
        self.paths = {"load": ""}           # the panel's file fields (the rest follow the mesh: _set_mesh)
        self._submitted = {}                # request id -> when it was submitted (perf_counter)
        self.notice = ""                    # one-line message (errors from file actions, etc.)
        self.warning = ""                   # the last solve's failure, while an older result stays shown
        self.loading = None                 # (job, box, path) while a mesh loads in a process of its own
        self._wanted = 0                    # id of the newest request submitted
        self._applied = 0                   # id of the newest reply applied
        self.frame_times = []
        self.autosave = None                # Autosave, set by main()
        self.scene = Scene(ps)
        self.mouse = Mouse(self)
        self.gizmo = HandleGizmo(self)
        self.panel = Panel(self)
        self.merge = MergeView(self)
        self.script = ScriptRunner(self)
        self._set_mesh(mesh)

    # the result on screen (scripts and tests read it)
    V_shown = property(lambda self: self.scene.V)
    U_shown = property(lambda self: self.scene.U)
    colors_shown = property(lambda self: self.scene.colors)

    # -- mesh and structures ------------------------------------------
    def _set_mesh(self, mesh, params=None):
        old = getattr(self, "worker", None)
        if old is not None:
            old.stop()
        self.session = Session(mesh, params or (self.session.params if hasattr(self, "session") else None))
        self.paths.update(default_paths(mesh.path))
        self.worker = _solver_worker(mesh)
        self.scene.reset(mesh)
        self.stats = None
        self.warning = ""
        self.panel.forget_lams()
        self._wanted = self._applied = 0
        self.register()

    def register(self):
        """Draw the deformation view afresh: the mesh, its quantities and the point sets."""
        self.scene.register()
        self.update_points(force=True)

    def update_points(self, force=False):
        """The gizmo and the handle and fixed point sets (see :meth:`Scene.draw_points`); not in the merge view."""
        if self.merge.shown:
            return
        self.gizmo.sync()
        self.scene.draw_points(self.session.edit, force)

    # -- solving -------------------------------------------------------
    def submit(self, canonical=False):
        self._wanted = self.worker.submit(self.session.request(canonical=canonical))
        self._submitted[self._wanted] = time.perf_counter()
        for k in [k for k in self._submitted if k < self._applied]:
            del self._submitted[k]
        self.update_points()

    @property
    def notice(self):
        return self._notice

    @notice.setter
    def notice(self, text):
        """A one-line message; it stays until another replaces it or a solve asked for after it succeeds."""
        self._notice = text
        self._notice_after = getattr(self, "_wanted", 0)

    @property
    def solving(self):
        return self._applied < self._wanted or not self.worker.idle

    def drain(self):
        """Apply the newest reply that has arrived (on the main thread)."""
        newest = self._newest_reply()
        if newest is None:
            return
        if not newest.preview:
            self._applied = max(self._applied, newest.request.id)
        if newest.error or not newest.ok:
            why = newest.error or (f"{newest.stats['status']}: {newest.stats.get('message') or 'not certified'}")
            self.warning = f"solve failed, showing the last good result ({why})"
            if self.out:
                self.out({"event": "solve", "ok": False, "error": why, "request": newest.request.id})
            return
        self.warning = ""
        if self._notice and newest.request.id > self._notice_after:
            self._notice = ""
        t_sub = (self._submitted.get if newest.preview else self._submitted.pop)(newest.request.id, None)
        self.stats = dict(newest.stats)
        if t_sub is not None:
            self.stats["waited_seconds"] = time.perf_counter() - t_sub   # from the edit to its result
        self.scene.take(newest)
        if self.merge.shown:                             # shown when the deformation view comes back
            return
        self._take_lam(newest)
        self.scene.redraw()
        self.update_points()
        if self.out:
            s = {k: v for k, v in self.stats.items() if k in _SOLVE_LINE}
            self.out({"event": "solve", "ok": True, "request": newest.request.id,
                      "canonical": newest.request.canonical, **s})

    def _newest_reply(self):
        """The newest of the replies that arrived (None: none did)."""
        newest = None
        while True:
            try:
                r = self.worker.replies.get_nowait()
            except Exception:
                break
            # an exact reply replaces its own request's preview, and both give way to newer requests
            if newest is None or (r.request.id, not r.preview) > (newest.request.id, not newest.preview):
                newest = r
        return newest

    def _take_lam(self, reply):
        """The lam radius control chose: the slider's range reaches it, and the slider shows it."""
        p, q = self.session.params, reply.request.params
        if reply.stats.get("lam") and q.use_radius:
            lam = float(reply.stats["lam"])
            self.panel.saw_lam(q, lam)
            if p.use_radius and (p.radius, p.energy, p.discretization) == (q.radius, q.energy, q.discretization):
                p.lam = lam

    # -- the user's actions (panel and scripts share these) -------------
    def set_param(self, **kw):
        """Change parameters as one undo step (a bad value raises InputError and changes nothing);
        anything but the brush starts one solve."""
        before = replace(self.session.params)
        if self.session.set_params(**kw) != before and set(kw) - {"brush"}:
            self.submit(canonical=True)

    def load_mesh(self, path, wait=False):
        """Read and set up a mesh in the background; a bad file keeps the current mesh."""
        from lqh.core.mesh import read_mesh
        t, box = run_in_process(read_mesh, str(path), name="lqh-load")
        self.loading = (t, box, str(path))
        self.notice = f"loading {path} ..."
        if wait:
            t.join()
            self._finish_load()

    def _finish_load(self):
        if self.loading is None or self.loading[0].is_alive():
            return
        _, box, path = self.loading
        self.loading = None
        if "out" not in box:
            self.notice = f"could not load {path}: {box.get('error', 'no result')} (kept the current mesh)"
            return
        self._set_mesh(box["out"])
        self.notice = f"loaded {path}"
        self.scene.frame()

    def export(self, path):
        from lqh.core.mesh import write_mesh
        V = self.scene.V
        if self.session.mesh.planar:
            V = V.copy()
        self._folder_for(path)
        write_mesh(path, V, self.session.mesh.F)
        self.notice = f"exported {os.path.abspath(path)}"

    def _folder_for(self, path):
        """Create the default output folder on first use (only that one: a typo elsewhere is an error)."""
        folder = Path(path).expanduser().absolute().parent
        if folder == output_dir(self.session.mesh.path) and not folder.exists():
            try:
                folder.mkdir(parents=True)
            except OSError as exc:
                raise InputError(f"cannot create the output folder {folder}: {exc.strerror}") from None

    def save_session(self, path):
        self._folder_for(path)
        self.session.save(path)
        self.notice = f"saved session {os.path.abspath(path)}"

    def load_session(self, path):
        self._load_session_data(Session.read(path), path)

    def _load_session_data(self, data, path):
        if data["mesh"] and (self.session.mesh.path is None or
                             os.path.abspath(self.session.mesh.path) != data["mesh"]):
            from lqh.core.mesh import read_mesh
            if not os.path.exists(data["mesh"]):
                raise InputError(f"{path} refers to {data['mesh']}, which no longer exists")
            mesh = read_mesh(data["mesh"])
            probe = Session(mesh)
            probe.apply(data, path)                   # checks the hash before anything changes
            self._set_mesh(mesh)
        self.session.apply(data, path)
        self.submit(canonical=True)
        self.notice = f"loaded session {path}"

    def restore(self):
        """Load the autosaved session of a run that crashed."""
        path = self.autosave.offer
        data = Session.read(path)
        self._load_session_data(data, path)     # (a session that does not apply keeps the offer and its file)
        self.autosave.taken()
        self.notice = "restored the session of the last run"

    def screenshot(self, path):
        img = self.scene.capture()
        self._folder_for(path)
        write_png(path, img)
        self.notice = f"saved screenshot {os.path.abspath(path)}"

    def undo(self):
        if self.session.undo():
            self.submit(canonical=True)

    def redo(self):
        if self.session.redo():
            self.submit(canonical=True)

    def reset(self):
        self.session.reset()
        self.submit(canonical=True)

    def guard(self, fn, *args):
        """Run a file action from the panel; a user error becomes the notice line."""
        try:
            fn(*args)
        except LqhError as exc:
            self.notice = f"error: {exc}"

    # -- frames ----------------------------------------------------------
    def callback(self):
        """polyscope's per-frame callback: finish background work, apply solves, read input, draw the panel."""
        t0 = time.perf_counter()
        self._finish_load()
        self.merge.finish()
        self.drain()
        self.mouse.poll()
        self.gizmo.poll()
        self.panel.draw()
        if self.autosave is not None:
            self.autosave.maybe_save(self.session)
        self.frame_times.append(time.perf_counter() - t0)
        if len(self.frame_times) > 10000:
            del self.frame_times[:5000]
        if isinstance(self.worker, SolverWorker) and (not self.worker.idle or self.worker.setting_up):
            # polyscope's frame loop holds the GIL outside this callback, so the solver thread
            # runs only when the callback lets it: without this pause a solve in a real window
            # takes many times its headless time (README, "Performance notes")
            time.sleep(YIELD_SECONDS)

    def tick(self, n=1):
        for _ in range(n):
            self.ps.frame_tick()

    def wait_solve(self):
        """Tick until the requested solves have been applied. No time limit: every solve ends by its
        iteration budgets, so a script's outcome does not depend on how loaded the machine is."""
        while self.solving or self.loading is not None:
            time.sleep(0.002)
            self.tick()
        self.tick()

    def project(self, p):
        """Pixel position (window coordinates) of world point ``p``."""
        return self.scene.project(p)

    def run_action(self, act):
        """One scripted action (see :data:`lqh.app.script.ACTIONS`)."""
        self.script.run(act)
