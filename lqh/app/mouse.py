"""The app's pointer input: Ctrl/Alt+click picking and Ctrl+drag of the handles (:class:`Mouse`), and
the transformation gizmo on the handle group (:class:`HandleGizmo`).

Both read ImGui's input state each frame and change the app's session through the same calls as
the panel and scripts, then ask the app for a solve.
"""
from __future__ import annotations

import numpy as np


def pick_vertex(ps, mesh_name, xy, clouds=None):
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


class Mouse:
    """Ctrl+click toggles a handle, Alt+click a fixed vertex, Ctrl+drag on a handle moves the group in
    the plane through it that faces the camera (one undo step). Plain mouse actions stay polyscope's."""

    def __init__(self, app):
        self.app = app
        self._press = None                  # {"v", "pos", "kind"} from the press until the release
        self._drag = None                   # the drag's plane and start, once the pointer moved

    def poll(self):
        """Read this frame's mouse state (called once a frame)."""
        io = self.app.psim.GetIO()
        pos = (float(io.MousePos[0]), float(io.MousePos[1]))
        if self._press is None and io.MouseClicked[0] and not io.WantCaptureMouse and (io.KeyCtrl or io.KeyAlt):
            self._pressed(io, pos)
        if self._press is None:
            return
        if io.MouseDown[0]:
            self._held(pos)
        else:
            self._released()

    def _pressed(self, io, pos):
        app = self.app
        e = app.session.edit
        v = pick_vertex(app.ps, app.scene.MESH, pos, {"handles": list(e.handles), "fixed": list(e.fixed)})
        if v is not None:
            kind = "fixed" if (io.KeyAlt and not io.KeyCtrl) else ("handle" if v in e.handles else "add")
            self._press = {"v": v, "pos": pos, "kind": kind}
            app.ps.set_do_default_mouse_interaction(False)

    def _held(self, pos):
        pr = self._press
        if pr["kind"] == "handle" and self._drag is None and np.hypot(pos[0] - pr["pos"][0],
                                                                      pos[1] - pr["pos"][1]) > 3:
            self._start_drag(pr)
        if self._drag is not None:
            self._drag_to(pos)

    def _start_drag(self, pr):
        app = self.app
        point = app.scene.V[pr["v"]].copy()
        if app.session.mesh.planar:
            normal = np.array([0.0, 0.0, 1.0])
        else:
            normal = np.asarray(app.ps.get_view_camera_parameters().get_look_dir(), dtype=float)
        start = app.scene.ray_plane(pr["pos"], point, normal)
        if start is not None:
            app.session.begin_drag()
            self._drag = {"point": point, "normal": normal, "start": start,
                          "offset": np.asarray(app.session.edit.offset, dtype=float)}

    def _drag_to(self, pos):
        app, drag = self.app, self._drag
        hit = app.scene.ray_plane(pos, drag["point"], drag["normal"])
        if hit is None:
            return
        off = drag["offset"] + (hit - drag["start"])
        if app.session.mesh.planar:
            off[2] = 0.0
        if tuple(off) != app.session.edit.offset:
            app.session.set_transform(off, app.session.edit.rotation, record=False)
            app.submit()

    def _released(self):
        app, pr = self.app, self._press
        if self._drag is not None:
            app.session.end_drag()
            self._drag = None
        elif pr["kind"] in ("handle", "add"):
            app.session.toggle_handle(pr["v"])
        else:
            app.session.toggle_fixed(pr["v"])
        app.submit(canonical=True)
        self._press = None
        app.ps.set_do_default_mouse_interaction(True)


class HandleGizmo:
    """polyscope's transformation gizmo on the handle group, when ``enabled``: moving it moves and
    rotates the group (one undo step a move). ``widget`` is the gizmo while it is shown."""

    def __init__(self, app):
        self.app = app
        self.enabled = False
        self.widget = None
        self._T = None                      # the transform last set or read
        self._moving = False

    def _handle_frame(self):
        """4x4 frame of the handle group's current target: rotation R, origin at the moved centroid."""
        e, V = self.app.session.edit, self.app.session.mesh.V
        c = V[list(e.handles)].mean(axis=0)
        R = np.eye(3) if e.rotation is None else np.asarray(e.rotation, dtype=float).reshape(3, 3)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c + np.asarray(e.offset)
        return T, c

    def sync(self):
        """Show the gizmo on the handle group (when enabled), at its current transform."""
        want = self.enabled and bool(self.app.session.edit.handles)
        if not want:
            if self.widget is not None:
                self.widget.remove()
                self.widget = None
            return
        if self.widget is None:
            self.widget = self.app.ps.add_transformation_gizmo("handle gizmo")
            self.widget.set_allow_scaling(False)
        if not self._moving:
            T, _ = self._handle_frame()
            self.widget.set_transform(T)
            self._T = np.asarray(self.widget.get_transform(), dtype=float)

    def hide(self):
        """Take the gizmo off the screen (the merge view has no handles); :meth:`sync` makes a new one.

        polyscope's ``remove_all_structures`` leaves gizmos in place, and a new gizmo cannot take
        the name of one still there."""
        if self.widget is not None:
            self.widget.remove()
            self.widget = None

    def poll(self):
        """A moved gizmo moves the handle group: new frame G = D * G0 gives the rotation and offset."""
        if self.widget is None:
            return
        app = self.app
        io = app.psim.GetIO()
        G = np.asarray(self.widget.get_transform(), dtype=float)
        if self._T is not None and not np.allclose(G, self._T, rtol=0, atol=1e-12):
            if not self._moving:
                app.session.begin_drag()
                self._moving = True
            R, off = self._rotation_offset(G)
            app.session.set_transform(off, R.ravel(), record=False)
            self._T = G
            app.submit()
        elif self._moving and not io.MouseDown[0]:
            self._moving = False
            app.session.end_drag()
            app.submit(canonical=True)

    def _rotation_offset(self, G):
        """The handle group's rotation and offset for gizmo frame ``G``."""
        _, c = self._handle_frame()
        R = G[:3, :3]
        U_, _, Vt = np.linalg.svd(R)                      # keep it a rotation (no scaling creeps in)
        R = U_ @ Vt
        planar = self.app.session.mesh.planar
        if planar:                                         # rotate about z only on a planar mesh
            a = np.arctan2(R[1, 0], R[0, 0])
            R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        off = G[:3, 3] - c
        if planar:
            off[2] = 0.0
        return R, off
