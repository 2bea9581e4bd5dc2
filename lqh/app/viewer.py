"""The interactive app: point-and-drag localized deformation on polyscope.

``python app.py [MESH]`` (or ``lqh-app``) opens the mesh (by default
``assets/blob.obj``).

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

``--headless --script ACTIONS.json [--screenshot OUT.png] [--size W H]``
runs a list of actions through the same code paths as the mouse (synthetic
ImGui events) and prints one JSON line per applied solve. See
:data:`ACTIONS`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from lqh.app.autosave import Autosave, default_paths, output_dir
from lqh.app.jobs import run_in_process
from lqh.app.merge_view import merge_both
from lqh.app.png import write_png
from lqh.app.process import SolverProcess
from lqh.app.regions import displacement_colors, support_inside
from lqh.app.session import Params, Session
from lqh.app.worker import SolverWorker
from lqh.app.schema import check_script_values
from lqh.core.demo import demo_mesh_path
from lqh.core.energy import DISCRETIZATIONS, ENERGIES
from lqh.deform.deformer import MODES
from lqh.errors import InputError, LqhError
from lqh.solvers import BACKENDS as SOLVERS

DEFAULT_MESH = "blob.obj"          # a demo mesh (lqh.core.demo), generated into the cache when absent

ACTIONS = {
    "load": "path of a mesh to open",
    "load_session": "path of a session file",
    "camera": '{"eye": [x, y, z], "target": [x, y, z]}',
    "ctrl_click": "[x, y] pixel, or {\"vertex\": i} (its projected pixel): add/remove a handle "
                  "(synthetic Ctrl+click)",
    "alt_click": "[x, y] pixel or {\"vertex\": i}: add/remove a fixed vertex (synthetic Alt+click)",
    "select": "[vertex ids]: make these the handles",
    "fix": "[vertex ids]: make these the fixed vertices",
    "drag": '{"from": [x, y], "to": [x, y], "steps": n} or {"vertex": i, "by": [dx, dy], "steps": n}: '
            'synthetic Ctrl+drag',
    "set": '{"lam": v} or {"radius": v, "mode": ..., "energy": ..., "discretization": ..., "solver": ..., '
           '"use_radius": bool, "brush": v}',
    "wait": '"solve": wait until the newest solve is applied; "ready": until the solver is set up',
    "undo": "true", "redo": "true", "reset": "true",
    "screenshot": "path.png", "export": "path.obj|ply|off|stl", "save_session": "path.json",
    "project": "vertex id: print its pixel position as JSON (for writing scripts)",
    "gizmo": '{"translate": [x, y, z], "rotate": [ax, ay, az, degrees]}: move the handle gizmo as a user would '
             '(it is enabled first)',
    "merge": '{"source": path, "target": path}: merge with both fields and show the result',
    "merge_view": '"harmonic", "localized" or false: which merge result to show, or back to deformation',
    "restore": "true: restore the autosaved session of a run that crashed",
    "pause": "seconds: keep drawing frames (and autosaving) for this long",
    "report": "true: print the state as JSON (camera, handles, fixed, offset, last solve)",
    "type": '{"widget": "radius"|"lambda"|"brush", "text": "0.4", "end": "enter"|"escape"|"away"}: Ctrl+click '
            'the panel slider, select all, type the text, then press Enter (default) or Escape, or click '
            'elsewhere in the panel (synthetic keys and mouse)',
}
_TYPED_WIDGETS = ("lambda", "radius", "brush")

#: Time each frame hands the GIL to a busy solver thread (only where the solver could not get
#: a process of its own: see :func:`_solver_worker`).
YIELD_SECONDS = 0.01

_LAM_RANGE = {"consistent": (1.0, 1e9), "paper": (1e-4, 1e4)}
#: The lambda slider reaches this factor beyond every lam radius control has used on this mesh
#: with the energy and discretization shown (the harmonic energy's lam at a radius of 0.23 is ~2).
_LAM_REACH = 100.0
_PANEL_W = 360
_WINDOW = (1280, 800)
_NARROW = 1000                      # narrower windows show only the app's panel (see configure)
_LEFT_PANEL_W = 345                 # polyscope's own panels on the left end 335 px from the edge (seen on Xvfb)


def _solver_worker(mesh):
    """The solver process; a thread in this process only where a process cannot be started."""
    try:
        return SolverProcess(mesh)
    except OSError as exc:                          # (no process could be spawned)
        print(f"lqh-app: warning: no solver process ({exc}); solving on a thread, which is slower",
              file=sys.stderr)
        return SolverWorker(mesh)


def _pick_vertex(ps, mesh_name, xy, clouds=None):
    """Mesh vertex under pixel ``xy``; a hit on a point of ``clouds[name]`` maps to that vertex id."""
    r = ps.pick(screen_coords=(float(xy[0]), float(xy[1])))
    if not r.is_hit:
        return None
    data = r.structure_data or {}
    if r.structure_name == mesh_name:
        return int(data["index"]) if data.get("element_type") == "vertex" else None
    ids = (clouds or {}).get(r.structure_name)
    if ids is not None and "index" in data and 0 <= int(data["index"]) < len(ids):
        return int(ids[int(data["index"])])
    return None


class App:
    """The polyscope front end: structures, mouse handling, the panel, and applying solves."""

    MESH = "mesh"

    def __init__(self, mesh, headless=False, out=None):
        import polyscope as ps
        import polyscope.imgui as psim
        self.ps, self.psim = ps, psim
        self.headless = headless
        self.out = out                      # callable(dict) for per-solve JSON lines
        self.show_cmap, self.show_boundary, self.show_vectors = True, True, False
        self.paths = {"load": ""}           # the panel's file fields (the rest follow the mesh: _set_mesh)
        self._submitted = {}                # request id -> when it was submitted (perf_counter)
        self.notice = ""                    # one-line message (errors from file actions, etc.)
        self.warning = ""                   # the last solve's failure, while an older result stays shown
        self.loading = None                 # (job, box, path) while a mesh loads in a process of its own
        self._press = None
        self._drag = None
        self._editing = {}                  # parameter -> value being slid or typed, applied when let go
        self.widgets = {}                   # panel label -> (min, max) pixel corners, for scripts
        self.panel_rows = {}                # panel part -> its y in the panel (the report shows them)
        self._wanted = 0                    # id of the newest request submitted
        self._applied = 0                   # id of the newest reply applied
        self.frame_times = []
        self.merge_paths = {"source": str(demo_mesh_path("merge_head.obj")),
                            "target": str(demo_mesh_path("merge_body.obj"))}
        self.merge_results = {}             # field -> (mesh, report, |correction| per output vertex)
        self.merge_field = "localized"
        self.merge_view = False
        self._merge_job = None
        self._merge_framed = None           # id of the merge result the camera was framed on
        self._deform_view = None            # the deformation view's camera while the merge is shown
        self.autosave = None                # Autosave, set by main()
        self.use_gizmo = False
        self._gizmo = None
        self._gizmo_T = None
        self._gizmo_moving = False
        self._set_mesh(mesh)

    # -- mesh and structures ------------------------------------------
    def _colors(self, structure, name, mag, inside):
        """Colour ``structure`` by ``mag``: grey outside the support, jet inside (see displacement_colors)."""
        mask = np.zeros(len(mag), dtype=bool)
        if inside is not None:
            mask[inside] = True
        self.colors_shown = displacement_colors(mag, mask)
        structure.add_color_quantity(name, self.colors_shown, enabled=True)

    def _set_mesh(self, mesh, params=None):
        old = getattr(self, "worker", None)
        if old is not None:
            old.stop()
        self.session = Session(mesh, params or (self.session.params if hasattr(self, "session") else None))
        self.paths.update(default_paths(mesh.path))
        self.worker = _solver_worker(mesh)
        self.V_shown = mesh.V.copy()
        self.U_shown = np.zeros_like(mesh.V)
        self.mag_shown = np.zeros(len(mesh.V))
        self.boundary_shown = None
        self.inside_shown = None
        self.colors_shown = None
        self._has_cmap = False
        self._drawn = None                  # (handles, fixed, shown result) the point sets show
        self.stats = None
        self.warning = ""
        self._lams_seen = {}                # (energy, discretization) -> (min, max) lam radius control found
        self._wanted = self._applied = 0
        self._register()

    def _register(self):
        ps, mesh = self.ps, self.session.mesh
        ps.remove_all_structures()
        m = ps.register_surface_mesh(self.MESH, self.V_shown, mesh.F, smooth_shade=True, color=(0.78, 0.8, 0.86),
                                     edge_width=0.0)
        m.set_selection_mode("vertices_only")
        m.set_back_face_policy("custom")
        self.ps_mesh = m
        self._update_quantities()
        self._update_points(force=True)

    def _update_quantities(self):
        """Upload the colormap, support boundary and vectors of the shown result (no heavy work here)."""
        ps, m, U = self.ps, self.ps_mesh, self.U_shown
        mag = self.mag_shown
        if self.show_cmap:
            self._colors(m, "displacement", mag, self.inside_shown)
        elif self._has_cmap:
            m.remove_quantity("displacement")
        self._has_cmap = self.show_cmap
        if ps.has_curve_network("support boundary"):
            ps.remove_curve_network("support boundary")
        if self.show_boundary and self.boundary_shown is not None:
            nodes, edges = self.boundary_shown
            ps.register_curve_network("support boundary", nodes, edges, radius=0.0012, color=(0.05, 0.05, 0.05))
        if ps.has_point_cloud("displacement vectors"):
            ps.remove_point_cloud("displacement vectors")
        if self.show_vectors and mag.any():
            idx = np.flatnonzero(mag)
            pc = ps.register_point_cloud("displacement vectors", self.session.mesh.V[idx], radius=0.0005,
                                         color=(0.3, 0.3, 0.3))
            pc.add_vector_quantity("U", U[idx], vectortype="ambient", enabled=True, color=(0.15, 0.15, 0.15))

    def _update_points(self, force=False):
        """Draw the handle and fixed point sets; a no-op unless they or the shown result changed.

        ``submit`` calls it every drag frame, where neither changes: the point
        clouds are re-registered only when there is something new to draw.
        """
        if self.merge_view:
            return
        self.sync_gizmo()
        ps, e = self.ps, self.session.edit
        key = (e.handles, e.fixed, id(self.V_shown))
        if key == self._drawn and not force:
            return
        self._drawn = key
        for name, ids, color in (("handles", e.handles, (0.95, 0.15, 0.1)), ("fixed", e.fixed, (0.1, 0.3, 0.95))):
            if ps.has_point_cloud(name):
                ps.remove_point_cloud(name)
            if ids:
                pos = self.V_shown[list(ids)] if name == "handles" else self.session.mesh.V[list(ids)]
                ps.register_point_cloud(name, pos, radius=0.006, color=color, enabled=True)

    # -- solving -------------------------------------------------------
    def submit(self, canonical=False):
        self._wanted = self.worker.submit(self.session.request(canonical=canonical))
        self._submitted[self._wanted] = time.perf_counter()
        for k in [k for k in self._submitted if k < self._applied]:
            del self._submitted[k]
        self._update_points()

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
        newest = None
        while True:
            try:
                r = self.worker.replies.get_nowait()
            except Exception:
                break
            # an exact reply replaces its own request's preview, and both give way to newer requests
            if newest is None or (r.request.id, not r.preview) > (newest.request.id, not newest.preview):
                newest = r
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
        self.V_shown, self.U_shown, self.stats = newest.V, newest.U, dict(newest.stats)
        if t_sub is not None:
            self.stats["waited_seconds"] = time.perf_counter() - t_sub   # from the edit to its result
        if self.merge_view:                              # shown when the deformation view comes back
            self.mag_shown, self.boundary_shown = newest.magnitude, newest.boundary
            self.inside_shown = newest.inside
            return
        p, q = self.session.params, newest.request.params
        if newest.stats.get("lam") and q.use_radius:
            key, lam = (q.energy, q.discretization), float(newest.stats["lam"])
            lo, hi = self._lams_seen.get(key, (lam, lam))
            self._lams_seen[key] = (min(lo, lam), max(hi, lam))
            if p.use_radius and (p.radius, p.energy, p.discretization) == (q.radius, q.energy, q.discretization):
                p.lam = lam                              # the lambda slider shows what radius control chose
        self.mag_shown, self.boundary_shown = newest.magnitude, newest.boundary
        self.inside_shown = newest.inside
        self.ps_mesh.update_vertex_positions(self.V_shown)
        self._update_quantities()
        self._update_points()
        if self.out:
            s = {k: v for k, v in self.stats.items() if k in ("status", "solver", "iterations", "solve_seconds",
                                                              "support_size", "kkt_residual", "lam", "radius",
                                                              "mode", "solves", "waited_seconds")}
            self.out({"event": "solve", "ok": True, "request": newest.request.id,
                      "canonical": newest.request.canonical, **s})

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
        self.frame()

    def export(self, path):
        from lqh.core.mesh import write_mesh
        V = self.V_shown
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
        buf = self.ps.screenshot_to_buffer(transparent_bg=False)
        self._folder_for(path)
        write_png(path, buf[..., :3])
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

    def _guard(self, fn, *args):
        """Run a file action from the panel; a user error becomes the notice line."""
        try:
            fn(*args)
        except LqhError as exc:
            self.notice = f"error: {exc}"

    # -- mouse ---------------------------------------------------------
    def project(self, p):
        """Pixel position (window coordinates) of world point ``p``."""
        ps = self.ps
        cam = ps.get_view_camera_parameters()
        q = cam.get_view_mat() @ np.append(np.asarray(p, dtype=float), 1.0)
        f = 1.0 / np.tan(np.deg2rad(cam.get_fov_vertical_deg()) / 2)
        W, H = ps.get_window_size()
        x = f / cam.get_aspect() * q[0] / -q[2]
        y = f * q[1] / -q[2]
        return [float((x + 1) / 2 * W), float((1 - y) / 2 * H)]

    def _ray_plane(self, xy, point, normal):
        ps = self.ps
        origin = np.asarray(ps.get_view_camera_parameters().get_position(), dtype=float)
        d = np.asarray(ps.screen_coords_to_world_ray((float(xy[0]), float(xy[1]))), dtype=float)
        den = float(d @ normal)
        if abs(den) < 1e-12:
            return None
        t = float((point - origin) @ normal) / den
        return origin + t * d

    def mouse(self):
        ps, psim = self.ps, self.psim
        io = psim.GetIO()
        pos = (float(io.MousePos[0]), float(io.MousePos[1]))
        if self._press is None and io.MouseClicked[0] and not io.WantCaptureMouse and (io.KeyCtrl or io.KeyAlt):
            e = self.session.edit
            v = _pick_vertex(ps, self.MESH, pos, {"handles": list(e.handles), "fixed": list(e.fixed)})
            if v is not None:
                kind = "fixed" if (io.KeyAlt and not io.KeyCtrl) else (
                    "handle" if v in self.session.edit.handles else "add")
                self._press = {"v": v, "pos": pos, "kind": kind}
                ps.set_do_default_mouse_interaction(False)
        if self._press is None:
            return
        pr = self._press
        if io.MouseDown[0]:
            if pr["kind"] == "handle" and self._drag is None and np.hypot(pos[0] - pr["pos"][0],
                                                                          pos[1] - pr["pos"][1]) > 3:
                point = self.V_shown[pr["v"]].copy()
                if self.session.mesh.planar:
                    normal = np.array([0.0, 0.0, 1.0])
                else:
                    normal = np.asarray(ps.get_view_camera_parameters().get_look_dir(), dtype=float)
                start = self._ray_plane(pr["pos"], point, normal)
                if start is not None:
                    self.session.begin_drag()
                    self._drag = {"point": point, "normal": normal, "start": start,
                                  "offset": np.asarray(self.session.edit.offset, dtype=float)}
            if self._drag is not None:
                hit = self._ray_plane(pos, self._drag["point"], self._drag["normal"])
                if hit is not None:
                    off = self._drag["offset"] + (hit - self._drag["start"])
                    if self.session.mesh.planar:
                        off[2] = 0.0
                    if tuple(off) != self.session.edit.offset:
                        self.session.set_transform(off, self.session.edit.rotation, record=False)
                        self.submit()
            return
        # released
        if self._drag is not None:
            self.session.end_drag()
            self._drag = None
            self.submit(canonical=True)
        elif pr["kind"] in ("handle", "add"):
            self.session.toggle_handle(pr["v"])
            self.submit(canonical=True)
        else:
            self.session.toggle_fixed(pr["v"])
            self.submit(canonical=True)
        self._press = None
        ps.set_do_default_mouse_interaction(True)

    # -- the merge view ---------------------------------------------------
    def run_merge(self, source, target, wait=False):
        """Merge ``source`` onto ``target`` with both fields in a process of its own, then show the result."""
        self._merge_job = run_in_process(merge_both, str(source), str(target), name="lqh-merge")
        self.notice = f"merging {Path(source).name} onto {Path(target).name} ..."
        if wait:
            self._merge_job[0].join()
            self._finish_merge()

    def _finish_merge(self):
        if self._merge_job is None or self._merge_job[0].is_alive():
            return
        _, box = self._merge_job
        self._merge_job = None
        if "out" not in box:
            self.notice = f"merge failed: {box.get('error', 'no result')}"
            return
        self.merge_results = box["out"]
        self.notice = "merged: " + ", ".join(f"{f} moves {r.moved_source_vertices:,}/{r.source_vertices:,}"
                                             for f, (_, r, _) in self.merge_results.items())
        self.show_merge(True)

    def show_merge(self, on, field=None):
        """Switch between the deformation view and the merge result (``field``: harmonic or localized)."""
        ps = self.ps
        if field is not None:
            if field not in ("harmonic", "localized"):
                raise InputError(f"merge field must be harmonic or localized, got {field!r}")
            self.merge_field = field
        if on and not self.merge_results:
            raise InputError("nothing merged yet: run a merge first")
        was = self.merge_view
        self.merge_view = bool(on)
        ps.remove_all_structures()
        self._gizmo = None
        if not self.merge_view:
            self._register()
            if was:
                self._restore_view(self._deform_view)     # the camera the deformation view had
            return
        if not was:
            self._deform_view = ps.get_view_as_json()
        m, rep, mag = self.merge_results[self.merge_field]
        sm = ps.register_surface_mesh("merged", m.V, m.F, smooth_shade=True, color=(0.78, 0.8, 0.86))
        self._colors(sm, "correction |u|", mag, np.flatnonzero(support_inside(m.F, mag > 0)))
        if self._merge_framed != id(self.merge_results):
            # the first time this merge is shown: look across the seam, where the two results differ;
            # later toggles keep the user's camera
            self._merge_framed = id(self.merge_results)
            moved = np.flatnonzero(mag > 0)
            self.frame(m.V, side=m.V[moved] if len(moved) else None)

    def frame(self, points=None, side=None):
        """Point the camera so that ``points`` (default: the mesh) fill the space between polyscope's
        panel on the left and the app's on the right, rather than the window's centre (under them).

        The view looks along -z with y up (the app's home view) or, given ``side`` (points), across
        their flattest direction (a merge seam's ring seen from the side, not end-on)."""
        ps = self.ps
        P = np.asarray(self.V_shown if points is None else points, dtype=float)
        if P.ndim != 2 or not len(P):
            return
        if P.shape[1] == 2:
            P = np.column_stack([P, np.zeros(len(P))])
        lo, hi = P.min(axis=0), P.max(axis=0)
        c = (lo + hi) / 2
        R = max(float(np.linalg.norm(P - c, axis=1).max()), 1e-9)
        look, up = np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])
        if side is not None and len(side) >= 3:
            S = np.asarray(side, dtype=float)
            _, _, Vt = np.linalg.svd(S - S.mean(axis=0), full_matrices=False)
            flat = Vt[-1]                                   # the seam ring's normal
            if abs(flat[1]) < 0.9:                          # y stays up (polyscope's turntable turns about it)
                look = np.cross(flat, up)
                look /= np.linalg.norm(look)
                look = -look if look[2] > 0 else look       # (from the +z side, like the home view)
        W, H = ps.get_window_size()
        gap_l, gap_r = (_LEFT_PANEL_W if W >= _NARROW else 0), W - ps.get_right_gui_pane_width() - 10
        if gap_r - gap_l < 0.2 * W:                         # (no room at all: the whole window)
            gap_l, gap_r = 0, W
        t = np.tan(np.deg2rad(ps.get_view_camera_parameters().get_fov_vertical_deg()) / 2)
        aspect = W / H
        share = (gap_r - gap_l) / W
        d = R / (0.92 * t * min(1.0, aspect * share))
        right = np.cross(look, up)
        right /= np.linalg.norm(right)
        up = np.cross(right, look)
        x_ndc = (gap_l + gap_r) / W - 1.0                   # where the gap's centre is, in [-1, 1]
        target = c - x_ndc * d * t * aspect * right
        ps.look_at_dir(tuple(target - d * look), tuple(target), tuple(up))

    def _restore_view(self, view):
        if view is not None:
            self.ps.set_view_from_json(view)

    # -- the transformation gizmo ---------------------------------------
    def _handle_frame(self):
        """4x4 frame of the handle group's current target: rotation R, origin at the moved centroid."""
        e, V = self.session.edit, self.session.mesh.V
        c = V[list(e.handles)].mean(axis=0)
        R = np.eye(3) if e.rotation is None else np.asarray(e.rotation, dtype=float).reshape(3, 3)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c + np.asarray(e.offset)
        return T, c

    def sync_gizmo(self):
        """Show the gizmo on the handle group (when enabled), at its current transform."""
        ps = self.ps
        want = self.use_gizmo and bool(self.session.edit.handles)
        if not want:
            if self._gizmo is not None:
                self._gizmo.remove()
                self._gizmo = None
            return
        if self._gizmo is None:
            self._gizmo = ps.add_transformation_gizmo("handle gizmo")
            self._gizmo.set_allow_scaling(False)
        if not self._gizmo_moving:
            T, _ = self._handle_frame()
            self._gizmo.set_transform(T)
            self._gizmo_T = np.asarray(self._gizmo.get_transform(), dtype=float)

    def poll_gizmo(self):
        """A moved gizmo moves the handle group: new frame G = D * G0 gives the rotation and offset."""
        if self._gizmo is None:
            return
        io = self.psim.GetIO()
        G = np.asarray(self._gizmo.get_transform(), dtype=float)
        if self._gizmo_T is not None and not np.allclose(G, self._gizmo_T, rtol=0, atol=1e-12):
            if not self._gizmo_moving:
                self.session.begin_drag()
                self._gizmo_moving = True
            _, c = self._handle_frame()
            R = G[:3, :3]
            U_, _, Vt = np.linalg.svd(R)                      # keep it a rotation (no scaling creeps in)
            R = U_ @ Vt
            if self.session.mesh.planar:                       # rotate about z only on a planar mesh
                a = np.arctan2(R[1, 0], R[0, 0])
                R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
            off = G[:3, 3] - c
            if self.session.mesh.planar:
                off[2] = 0.0
            self.session.set_transform(off, R.ravel(), record=False)
            self._gizmo_T = G
            self.submit()
        elif self._gizmo_moving and not io.MouseDown[0]:
            self._gizmo_moving = False
            self.session.end_drag()
            self.submit(canonical=True)

    # -- panel ---------------------------------------------------------
    def status_lines(self):
        """The panel's three status lines, in words: what the app is doing or what the last solve did."""
        st, e = self.stats, self.session.edit
        if self.loading is not None:
            return [f"loading {self.loading[2]} ...", "", ""]
        if self.worker.setting_up:
            what, t0 = getattr(self.worker, "stage", None) or ("starting the solver", time.monotonic())
            return [f"setting up: {what}", f"{time.monotonic() - t0:.0f} s so far", ""]
        if self.solving:
            busy = self.worker.busy_seconds()
            # a large region can take seconds: show that the solve is alive, and what is on screen meanwhile
            if st and st.get("status") == "preview":
                return [f"preview on screen ({st['solver']})", f"exact solve running: {busy:.1f} s", ""]
            return [f"solving ... {busy:.1f} s" if busy >= 0.5 else "solving ...", "", ""]
        if not st or st["status"] == "no handles":
            return ["ready: Ctrl+click a vertex to add a handle", "", ""]
        if st["status"] == "needs fixed vertices":
            return ["global mode needs fixed vertices (Alt+click);", "the mesh stays still until there are some", ""]
        waited = st.get("waited_seconds", st["solve_seconds"])
        took = f"{waited * 1e3:.0f} ms" if waited < 1 else f"{waited:.1f} s"
        n = len(e.handles)
        if not any(e.offset) and e.rotation is None:
            first = f"{n} handle{'s' if n > 1 else ''} set: Ctrl+drag to move {'them' if n > 1 else 'it'}"
            return [first, "", ""]
        if st.get("solves") == 0:
            first = f"moved, reusing the last field: {took}"
        else:
            it = st.get("iterations") or 0
            how = f"{it} iteration{'s' if it != 1 else ''}, {st['solver']}" if it else st["solver"]
            first = f"solved in {took} ({how})"
        kkt = st.get("kkt_residual")
        second = f"{st['support_size']:,} vertices move" + (f", KKT residual {kkt:.1e}" if kkt is not None else "")
        third = (f"lambda {st['lam']:.4g}, radius {st.get('radius', 0):.3f} of the diagonal"
                 if st.get("lam") is not None else "")
        return [first, second, third]

    def hint(self):
        """Advice for a setting that surprises (shown in the notice slot when there is no notice)."""
        s, p = self.session, self.session.params
        if p.energy == "harmonic" and p.brush == 0 and len(s.edit.handles) == 1:
            return ("The harmonic energy pulls a single handle vertex into a spike: set a brush radius "
                    "(e.g. 0.03) and select the handle again for a smooth bump.")
        if p.mode == "global" and not s.edit.fixed:
            return "global mode needs fixed vertices (Alt+click)."
        return ""

    def panel(self):
        psim, s, p = self.psim, self.session, self.session.params
        m = s.mesh
        name = Path(m.path).name if m.path else "mesh"
        wrap = psim.GetCursorPosX() + psim.GetContentRegionAvail()[0]
        psim.PushTextWrapPos(wrap)
        psim.TextUnformatted(f"{name}: {m.n_vertices:,} vertices, {m.n_faces:,} faces")
        psim.TextUnformatted(f"handles {len(s.edit.handles)}, fixed {len(s.edit.fixed)}")
        # (short lines: a scrollbar, when a section is open, narrows the panel without re-wrapping them)
        psim.TextUnformatted("Ctrl+click: add/remove a handle")
        psim.TextUnformatted("Ctrl+drag a handle: move it")
        psim.TextUnformatted("Alt+click: add/remove a fixed vertex")
        psim.Separator()
        self.panel_rows = {"status": psim.GetCursorPosY()}
        line_h = psim.GetTextLineHeightWithSpacing()
        # the status and the notices have slots of fixed height, their text wrapped: the rows below hold still
        psim.BeginChild("status", (0.0, 3 * line_h + 4))
        psim.PushTextWrapPos(0.0)                       # (a child window wraps at its own edge)
        for line in self.status_lines():
            if line:
                psim.TextUnformatted(line)
        psim.PopTextWrapPos()
        psim.EndChild()
        self.panel_rows["notice"] = psim.GetCursorPosY()
        psim.BeginChild("notices", (0.0, 4 * line_h))        # (scrolls if ever longer)
        psim.PushTextWrapPos(0.0)
        if self.autosave is not None and self.autosave.offer:
            psim.TextColored((1.0, 0.8, 0.3, 1.0), "The last run ended without closing. Restore its session?")
            if psim.Button("restore"):
                self._guard(self.restore)
            psim.SameLine()
            if psim.Button("discard"):
                self.autosave.discard()
        if self.warning:
            psim.TextColored((1.0, 0.45, 0.2, 1.0), self.warning)
        note = self.notice or self.hint()
        if note:
            psim.TextColored((0.6, 0.85, 1.0, 1.0), note)
        psim.PopTextWrapPos()
        psim.EndChild()
        psim.PopTextWrapPos()
        self.panel_rows["controls"] = psim.GetCursorPosY()
        psim.Separator()
        psim.PushItemWidth(170)
        lo, hi = self.lam_range()
        self._slider("lambda", "lam", p.lam, lo, hi, "%.3g", psim.ImGuiSliderFlags_Logarithmic)
        self._slider("radius", "radius", p.radius, 0.01, 1.0, "%.3f")
        ch, v = psim.Checkbox("set lambda by radius", p.use_radius)
        if ch:
            self._guard(lambda: self.set_param(use_radius=bool(v)))
        for label, key, items in (("mode", "mode", MODES), ("energy", "energy", ENERGIES),
                                  ("discretization", "discretization", DISCRETIZATIONS),
                                  ("solver", "solver", SOLVERS)):
            ch, i = psim.Combo(label, items.index(getattr(p, key)), list(items))
            if ch:
                self._guard(lambda: self.set_param(**{key: items[i]}))
        self._slider("brush", "brush", p.brush, 0.0, 0.2, "%.3f")
        psim.PopItemWidth()
        psim.Separator()
        changed = False
        ch, self.show_cmap = psim.Checkbox("colours", self.show_cmap)        # (one row: the panel fits 800 px)
        changed |= ch
        psim.SameLine()
        ch, self.show_boundary = psim.Checkbox("support rim", self.show_boundary)
        changed |= ch
        psim.SameLine()
        ch, self.show_vectors = psim.Checkbox("vectors", self.show_vectors)
        changed |= ch
        if changed:
            self._update_quantities()
        ch, self.use_gizmo = psim.Checkbox("gizmo on the handles (move and rotate)", self.use_gizmo)
        if ch:
            self.sync_gizmo()
        psim.Separator()
        if psim.Button("reset"):
            self.reset()
        psim.SameLine()
        if psim.Button("undo"):
            self.undo()
        psim.SameLine()
        if psim.Button("redo"):
            self.redo()
        psim.Separator()
        if psim.CollapsingHeader("merge two meshes"):
            psim.PushItemWidth(250)
            _, self.merge_paths["source"] = psim.InputText("source", self.merge_paths["source"])
            _, self.merge_paths["target"] = psim.InputText("target", self.merge_paths["target"])
            psim.PopItemWidth()
            if psim.Button("merge (harmonic and localized)") and self._merge_job is None:
                self.run_merge(self.merge_paths["source"], self.merge_paths["target"])
            if self.merge_results:
                ch, on = psim.Checkbox("show the merge", self.merge_view)
                if ch:
                    self._guard(self.show_merge, on)
                for f in ("harmonic", "localized"):
                    psim.SameLine()
                    if psim.RadioButton(f, self.merge_field == f) and self.merge_field != f:
                        self._guard(self.show_merge, True, f)
                r = self.merge_results[self.merge_field][1]
                psim.PushTextWrapPos(psim.GetCursorPosX() + psim.GetContentRegionAvail()[0])
                psim.TextUnformatted(f"{r.field}: {r.moved_source_vertices:,}/{r.source_vertices:,} source vertices "
                                     f"moved, max correction {r.max_correction:.3g}")
                psim.TextUnformatted(f"{r.output_vertices:,} vertices, seam {r.seam_mode}, "
                                     f"{'watertight' if r.boundary_loops == 0 else f'{r.boundary_loops} loops'}, "
                                     f"{r.solve_seconds * 1e3:.0f} ms")
                psim.PopTextWrapPos()
        self.panel_rows["files"] = psim.GetCursorPosY()
        if not psim.CollapsingHeader("files (export, sessions, screenshot, open)"):
            self.panel_rows["end"] = psim.GetCursorPosY()
            return
        for key, label, fn in (("export", "export", self.export), ("session", "save session", self.save_session),
                               ("session", "load session", self.load_session),
                               ("screenshot", "screenshot", self.screenshot), ("load", "open mesh", self.load_mesh)):
            psim.PushItemWidth(170)
            _, self.paths[key] = psim.InputText(f"##{label}", self.paths[key])
            psim.PopItemWidth()
            psim.SameLine()
            if psim.Button(label):
                self._guard(fn, self.paths[key])
        self.panel_rows["end"] = psim.GetCursorPosY()

    def lam_range(self):
        """The lambda slider's range: the discretization's usual range, widened to reach _LAM_REACH
        beyond the lams radius control found on this mesh for the energy and discretization shown."""
        p = self.session.params
        lo, hi = _LAM_RANGE[p.discretization]
        seen = self._lams_seen.get((p.energy, p.discretization))
        if seen:
            lo, hi = min(lo, seen[0] / _LAM_REACH), max(hi, seen[1] * _LAM_REACH)
        return lo, hi

    def _slider(self, label, key, value, lo, hi, fmt, flags=0):
        """A slider whose value is applied once, when it is let go: at the mouse's release, or for a
        typed value (Ctrl+click) at Enter or when the field loses focus; Escape drops a typed value.
        Until then it shows what is being slid or typed, and nothing is solved."""
        psim = self.psim
        shown = self._editing.get(key, value)
        ch, v = psim.SliderFloat(label, float(shown if key in self._editing else np.clip(value, lo, hi)), lo, hi,
                                 format=fmt, flags=flags)
        self.widgets[label] = (tuple(psim.GetItemRectMin()), tuple(psim.GetItemRectMax()))
        if ch:
            self._editing[key] = float(str(np.float32(v)))    # ImGui's float32: typed 0.4 is 0.4, not 0.40000000596
        if psim.IsItemDeactivatedAfterEdit() and key in self._editing:
            typed = self._editing.pop(key)
            self._guard(lambda: self.set_param(**{key: typed}))
        elif not psim.IsItemActive():
            self._editing.pop(key, None)

    def callback(self):
        t0 = time.perf_counter()
        self._finish_load()
        self._finish_merge()
        self.drain()
        self.mouse()
        self.poll_gizmo()
        self.panel()
        if self.autosave is not None:
            self.autosave.maybe_save(self.session)
        self.frame_times.append(time.perf_counter() - t0)
        if len(self.frame_times) > 10000:
            del self.frame_times[:5000]
        if isinstance(self.worker, SolverWorker) and (not self.worker.idle or self.worker.setting_up):
            # polyscope's frame loop holds the GIL outside this callback, so the solver thread
            # runs only when the callback lets it: without this pause a solve in a real window
            # took 15x its headless time (18 s against 1.2 s on the blob), and the first
            # compilation of the solver's kernels at start-up over 45 s instead of ~5 s
            time.sleep(YIELD_SECONDS)

    # -- scripted runs -------------------------------------------------
    def tick(self, n=1):
        for _ in range(n):
            self.ps.frame_tick()

    def wait_solve(self, timeout=300.0):
        t0 = time.perf_counter()
        while self.solving or self.loading is not None:
            if time.perf_counter() - t0 > timeout:
                raise InputError(f"a solve did not finish within {timeout:.0f} s")
            time.sleep(0.002)
            self.tick()
        self.tick()

    def _events(self, mod, xy_from, xy_to=None, steps=1):
        psim = self.psim
        io = psim.GetIO()
        io.AddKeyEvent(mod, True)
        io.AddMousePosEvent(float(xy_from[0]), float(xy_from[1]))
        self.tick()
        io.AddMouseButtonEvent(0, True)
        self.tick()
        if xy_to is not None:
            for k in range(1, steps + 1):
                t = k / steps
                io.AddMousePosEvent(float(xy_from[0] + t * (xy_to[0] - xy_from[0])),
                                    float(xy_from[1] + t * (xy_to[1] - xy_from[1])))
                self.tick()
        io.AddMouseButtonEvent(0, False)
        self.tick()
        io.AddKeyEvent(mod, False)
        self.tick()

    def _key(self, key, mod=None):
        io = self.psim.GetIO()
        if mod is not None:
            io.AddKeyEvent(mod, True)
        io.AddKeyEvent(key, True)
        self.tick()
        io.AddKeyEvent(key, False)
        if mod is not None:
            io.AddKeyEvent(mod, False)
        self.tick()

    def _type(self, widget, text, end="enter"):
        """Type into a panel slider as a user does: Ctrl+click it, Ctrl+A, the characters, then ``end``."""
        psim = self.psim
        io = psim.GetIO()
        self.tick()
        if widget not in self.widgets:
            raise InputError(f"no panel slider {widget!r} on screen (known: {', '.join(self.widgets)})")
        (x0, y0), (x1, y1) = self.widgets[widget]
        self._events(psim.ImGuiMod_Ctrl, ((x0 + x1) / 2, (y0 + y1) / 2))
        self._key(psim.ImGuiKey_A, psim.ImGuiMod_Ctrl)
        for ch in text:
            io.AddInputCharacter(ord(ch))
            self.tick()
        if end == "enter":
            self._key(psim.ImGuiKey_Enter)
        elif end == "escape":
            self._key(psim.ImGuiKey_Escape)
        else:                                              # a click on the panel's empty space below
            io.AddMousePosEvent(float(x0), float(y1 + 4 * psim.GetTextLineHeightWithSpacing()))
            self.tick()
            io.AddMouseButtonEvent(0, True)
            self.tick()
            io.AddMouseButtonEvent(0, False)
            self.tick()

    def _vertex(self, v):
        if not 0 <= v < len(self.V_shown):
            raise InputError(f"vertex {v} is out of range (the mesh has {len(self.V_shown)} vertices)")
        return self.V_shown[v]

    def run_action(self, act):
        (kind, arg), = act.items()
        psim = self.psim
        if kind == "load":
            self.load_mesh(arg, wait=True)
            if self.notice.startswith("could not"):
                raise InputError(self.notice)
        elif kind == "load_session":
            self.load_session(arg)
        elif kind == "camera":
            self.ps.look_at(tuple(map(float, arg["eye"])), tuple(map(float, arg["target"])))
            self.tick()
        elif kind in ("ctrl_click", "alt_click"):
            xy = self.project(self._vertex(arg["vertex"])) if isinstance(arg, dict) else arg
            self._events(psim.ImGuiMod_Ctrl if kind == "ctrl_click" else psim.ImGuiMod_Alt, xy)
        elif kind == "select":
            self.session.set_handles(arg)
            self.submit(canonical=True)
        elif kind == "fix":
            self.session.set_fixed(arg)
            self.submit(canonical=True)
        elif kind == "drag":
            if "vertex" in arg:
                a = self.project(self._vertex(arg["vertex"]))
                b = [a[0] + arg["by"][0], a[1] + arg["by"][1]]
            else:
                a, b = arg["from"], arg["to"]
            self._events(psim.ImGuiMod_Ctrl, a, b, int(arg.get("steps", 10)))
        elif kind == "set":
            self.set_param(**arg)
        elif kind == "type":
            self._type(arg["widget"], arg["text"], arg.get("end", "enter"))
        elif kind == "wait":
            self.wait_solve()
            while arg == "ready" and self.worker.setting_up:
                time.sleep(0.01)
                self.tick()
        elif kind == "undo":
            self.undo()
        elif kind == "redo":
            self.redo()
        elif kind == "reset":
            self.reset()
        elif kind == "screenshot":
            self.tick()
            self.screenshot(arg)
        elif kind == "export":
            self.export(arg)
        elif kind == "save_session":
            self.save_session(arg)
        elif kind == "restore":
            if self.autosave is None or not self.autosave.offer:
                raise InputError("there is no crashed session to restore")
            self.restore()
        elif kind == "pause":
            t_end = time.perf_counter() + float(arg)
            while time.perf_counter() < t_end:
                self.tick()
                time.sleep(0.01)
        elif kind == "merge":
            self.run_merge(arg["source"], arg["target"], wait=True)
            if self.notice.startswith("merge failed"):
                raise InputError(self.notice)
            self.tick()
        elif kind == "merge_view":
            self.show_merge(arg is not False, None if arg is False else arg)
            self.tick()
        elif kind == "gizmo":
            from lqh.deform.deformer import rotation_matrix
            self.use_gizmo = True
            self.sync_gizmo()
            if self._gizmo is None:
                raise InputError("the gizmo needs handles: select some first")
            G = np.asarray(self._gizmo.get_transform(), dtype=float).copy()
            if "rotate" in arg:
                r = arg["rotate"]
                G[:3, :3] = rotation_matrix(r[:3], np.deg2rad(r[3])) @ G[:3, :3]
            if "translate" in arg:
                G[:3, 3] += np.asarray(arg["translate"], dtype=float)
            self._gizmo.set_transform(G)
            self.tick()                                 # the poll sees the moved gizmo
            self.tick()                                 # and, with the mouse up, ends the move
        elif kind == "report":
            e = self.session.edit
            print(json.dumps({"event": "report", "camera": json.loads(self.ps.get_view_as_json()),
                              "handles": list(e.handles), "fixed": list(e.fixed), "offset": list(e.offset),
                              "window": list(self.ps.get_window_size()), "stats": self.stats,
                              "params": dict(self.session.params.__dict__), "rss_mb": _rss_mb(),
                              "warning": self.warning, "notice": self.notice, "status": self.status_lines(),
                              "hint": self.hint(), "panel_rows": self.panel_rows, "undo": self.session.can_undo,
                              "lam_range": list(self.lam_range()), "paths": self.paths,
                              "merge": {f: r.to_dict() for f, (_, r, _) in self.merge_results.items()},
                              "merge_view": self.merge_field if self.merge_view else None}), flush=True)
        elif kind == "project":
            print(json.dumps({"event": "project", "vertex": int(arg), "pixel": self.project(self._vertex(int(arg)))}),
                  flush=True)


def _rss_mb():
    """Resident memory of this process now (Linux), in MB; None elsewhere."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError, IndexError):
        return None


def _is_xy(a):
    return isinstance(a, list) and len(a) == 2 and all(isinstance(x, (int, float)) and np.isfinite(x) for x in a)


def check_script(actions, where="script", n_vertices=2 ** 62):
    """Validate a parsed script before anything runs; raise InputError naming the bad step."""
    if not isinstance(actions, list):
        raise InputError(f"{where} must be a JSON list of actions, got {type(actions).__name__}")
    for k, act in enumerate(actions, 1):
        if not isinstance(act, dict) or len(act) != 1:
            raise InputError(f"{where} step {k}: each action is an object with one key, got {act!r}"[:200])
        (kind, arg), = act.items()
        if kind not in ACTIONS:
            raise InputError(f"{where} step {k}: unknown action {kind!r}; known: {', '.join(ACTIONS)}")
        if kind in ("ctrl_click", "alt_click"):
            ok = (_is_xy(arg) or (isinstance(arg, dict) and set(arg) == {"vertex"} and isinstance(arg["vertex"], int)
                                  and 0 <= arg["vertex"] < n_vertices))
        elif kind == "drag":
            ok = isinstance(arg, dict) and isinstance(arg.get("steps", 10), int) and arg.get("steps", 10) >= 1 and (
                (_is_xy(arg.get("from")) and _is_xy(arg.get("to"))) or
                (isinstance(arg.get("vertex"), int) and 0 <= arg["vertex"] < n_vertices and _is_xy(arg.get("by"))))
        elif kind == "camera":
            ok = isinstance(arg, dict) and all(isinstance(arg.get(x), list) and len(arg[x]) == 3
                                               for x in ("eye", "target"))
        elif kind in ("select", "fix"):
            ok = isinstance(arg, list) and all(isinstance(x, int) and 0 <= x < n_vertices for x in arg)
        elif kind == "set":
            ok = isinstance(arg, dict) and arg and all(x in Params.__dataclass_fields__ for x in arg)
        elif kind == "wait":
            ok = arg in ("solve", "ready")
        elif kind in ("load", "load_session", "screenshot", "export", "save_session"):
            ok = isinstance(arg, str) and arg != ""
        elif kind == "project":
            ok = isinstance(arg, int) and 0 <= arg < n_vertices
        elif kind == "pause":
            ok = isinstance(arg, (int, float)) and 0 <= arg <= 3600
        elif kind == "merge":
            ok = isinstance(arg, dict) and set(arg) == {"source", "target"} and all(isinstance(v, str) for v in arg.values())
        elif kind == "merge_view":
            ok = arg in ("harmonic", "localized", False)
        elif kind == "type":
            ok = (isinstance(arg, dict) and arg.get("widget") in _TYPED_WIDGETS and isinstance(arg.get("text"), str)
                  and arg.get("end", "enter") in ("enter", "escape", "away") and set(arg) <= {"widget", "text", "end"})
        elif kind == "gizmo":
            ok = (isinstance(arg, dict) and arg and set(arg) <= {"translate", "rotate"}
                  and (not "translate" in arg or (isinstance(arg["translate"], list) and len(arg["translate"]) == 3))
                  and (not "rotate" in arg or (isinstance(arg["rotate"], list) and len(arg["rotate"]) == 4)))
        else:
            ok = True
        if not ok:
            raise InputError(f"{where} step {k}: bad argument for {kind!r}: {json.dumps(arg)[:80]} "
                             f"(expected {ACTIONS[kind]})")
    return check_script_values(actions, where, n_vertices)      # every value's type, in lqh.app.schema


def _parser():
    p = argparse.ArgumentParser(prog="lqh-app", description="Interactive localized deformation (polyscope).")
    p.add_argument("mesh", nargs="?", help=f"triangle mesh to open (default: the generated {DEFAULT_MESH})")
    p.add_argument("--headless", action="store_true", help="render off-screen (EGL), for scripts and screenshots")
    p.add_argument("--script", metavar="ACTIONS.json", help="run these actions (see lqh.app.viewer.ACTIONS), then exit")
    p.add_argument("--screenshot", metavar="OUT.png", help="capture the final view")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"), default=None, help="window size in pixels")
    p.add_argument("--session", metavar="SESSION.json", help="open a saved session")
    p.add_argument("--restore", action="store_true",
                   help="restore the session autosaved by a run that crashed (see LQH_STATE_DIR)")

    def error(message):
        p.exit(2, f"lqh-app: error: {message}\n")

    p.error = error
    return p


def configure(ps, size=None):
    """The view settings of the app's window (after ``ps.init``): size, panel width, no ground, y up."""
    ps.set_window_size(*(size or _WINDOW))
    # a window too narrow for both panels and the mesh between them leaves out polyscope's own
    ps.set_build_default_gui_panels((size or _WINDOW)[0] >= _NARROW)
    ps.set_right_gui_pane_width(_PANEL_W)
    ps.set_ground_plane_mode("none")
    ps.set_up_dir("y_up")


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
    actions = None
    if args.script:
        try:
            with open(args.script, "rb") as fh:
                actions = json.loads(fh.read().decode("utf-8"))
        except FileNotFoundError:
            raise InputError(f"script not found: {args.script}") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"script {args.script} is not valid JSON: {exc}") from None
        check_script(actions, args.script)
        if not args.headless:
            raise InputError("--script runs only with --headless")
    if args.screenshot:
        from lqh.core.atomic import check_output_path
        check_output_path(args.screenshot)
    if args.size is not None and (min(args.size) < 16 or max(args.size) > 8192):
        raise InputError(f"--size must be between 16 and 8192 pixels, got {args.size[0]} {args.size[1]}")
    if not args.headless and not _has_display():
        raise InputError("no display found (DISPLAY is not set); use --headless with --script and --screenshot, "
                         "or run under a desktop session or Xvfb")
    mesh = read_mesh(args.mesh if args.mesh else demo_mesh_path(DEFAULT_MESH))

    import polyscope as ps
    ps.set_use_prefs_file(False)
    ps.set_window_size(*(args.size or _WINDOW))     # before init: the window opens at its final size
    ps.set_program_name("lqh")
    ps.set_print_prefix("[lqh] ")
    try:
        if args.headless:
            ps.set_allow_headless_backends(True)
            ps.init("openGL3_egl")
        else:
            ps.init()
    except Exception as exc:
        raise InputError(f"could not open an OpenGL window ({str(exc).splitlines()[0][:120]}); "
                         "try --headless") from None
    configure(ps, args.size)
    out = (lambda d: print(json.dumps(d), flush=True)) if args.headless else None
    app = App(mesh, headless=args.headless, out=out)
    app.frame()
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
            for k, act in enumerate(actions or [], 1):
                try:
                    app.run_action(act)
                except LqhError as exc:
                    raise InputError(f"script step {k} ({next(iter(act))}): {exc}") from None
            app.wait_solve()
            if args.screenshot:
                app.tick()
                app.screenshot(args.screenshot)
        finally:
            app.worker.stop()
            app.autosave.close(app.session)
        return 0
    try:
        ps.show()
    finally:
        app.worker.stop()
        app.autosave.close(app.session)
    return 0


if __name__ == "__main__":
    sys.exit(main())
