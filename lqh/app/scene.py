"""What the app shows in polyscope: the deformed mesh, its colours, the support's rim, the handle and
fixed point sets, and the camera (framing, projection, screenshots).

:class:`Scene` holds the result on screen and draws it; it knows nothing of the panel or the mouse.
:func:`configure` sets up the app's window.
"""
from __future__ import annotations

import numpy as np

from lqh.app.regions import displacement_colors

WINDOW = (1280, 800)
_PANEL_W = 360
_NARROW = 1000                      # narrower windows show only the app's panel (see configure)
_LEFT_PANEL_W = 345                 # polyscope's own panels on the left end 335 px from the edge (seen on Xvfb)


def configure(ps, size=None):
    """The view settings of the app's window (after ``ps.init``): size, panel width, no ground, y up."""
    ps.set_window_size(*(size or WINDOW))
    # a window too narrow for both panels and the mesh between them leaves out polyscope's own
    ps.set_build_default_gui_panels((size or WINDOW)[0] >= _NARROW)
    ps.set_right_gui_pane_width(_PANEL_W)
    ps.set_ground_plane_mode("none")
    ps.set_up_dir("y_up")


class Scene:
    """The polyscope structures of the deformation view and the result they show.

    ``V``, ``U``, ``mag``, ``boundary`` and ``inside`` are the result on screen (positions,
    displacements, |U| per vertex, the support's rim curve, the vertices inside the support);
    ``colors`` the vertex colours last drawn.
    """

    MESH = "mesh"

    def __init__(self, ps):
        self.ps = ps
        self.show_cmap, self.show_boundary, self.show_vectors = True, True, False
        self.ps_mesh = None

    def reset(self, mesh):
        """Show ``mesh`` at rest (nothing moved, nothing drawn yet)."""
        self.mesh = mesh
        self.V = mesh.V.copy()
        self.U = np.zeros_like(mesh.V)
        self.mag = np.zeros(len(mesh.V))
        self.boundary = None
        self.inside = None
        self.colors = None
        self._has_cmap = False
        self._drawn = None                  # (handles, fixed, shown result) the point sets show

    def take(self, reply):
        """Make ``reply``'s result the one on screen (drawn by :meth:`redraw`)."""
        self.V, self.U = reply.V, reply.U
        self.mag, self.boundary, self.inside = reply.magnitude, reply.boundary, reply.inside

    def register(self):
        """Register the mesh afresh (every other structure is removed) with the result's quantities."""
        ps = self.ps
        ps.remove_all_structures()
        m = ps.register_surface_mesh(self.MESH, self.V, self.mesh.F, smooth_shade=True, color=(0.78, 0.8, 0.86),
                                     edge_width=0.0)
        m.set_selection_mode("vertices_only")
        m.set_back_face_policy("identical")   # colours on both sides: a mesh whose faces point inwards (horse.ply) shows them too
        self.ps_mesh = m
        self.update_quantities()

    def redraw(self):
        """Move the mesh to the result on screen and upload its quantities."""
        self.ps_mesh.update_vertex_positions(self.V)
        self.update_quantities()

    def paint(self, structure, name, mag, inside):
        """Colour ``structure`` by ``mag``: grey outside the support, jet inside (see displacement_colors)."""
        mask = np.zeros(len(mag), dtype=bool)
        if inside is not None:
            mask[inside] = True
        self.colors = displacement_colors(mag, mask)
        structure.add_color_quantity(name, self.colors, enabled=True)

    def update_quantities(self):
        """Upload the colormap, support boundary and vectors of the shown result (no heavy work here)."""
        ps, m, U = self.ps, self.ps_mesh, self.U
        mag = self.mag
        if self.show_cmap:
            self.paint(m, "displacement", mag, self.inside)
        elif self._has_cmap:
            m.remove_quantity("displacement")
        self._has_cmap = self.show_cmap
        if ps.has_curve_network("support boundary"):
            ps.remove_curve_network("support boundary")
        if self.show_boundary and self.boundary is not None:
            nodes, edges = self.boundary
            ps.register_curve_network("support boundary", nodes, edges, radius=0.0012, color=(0.05, 0.05, 0.05))
        if ps.has_point_cloud("displacement vectors"):
            ps.remove_point_cloud("displacement vectors")
        if self.show_vectors and mag.any():
            idx = np.flatnonzero(mag)
            pc = ps.register_point_cloud("displacement vectors", self.mesh.V[idx], radius=0.0005,
                                         color=(0.3, 0.3, 0.3))
            pc.add_vector_quantity("U", U[idx], vectortype="ambient", enabled=True, color=(0.15, 0.15, 0.15))

    def draw_points(self, edit, force=False):
        """Draw the handle and fixed point sets of ``edit``; a no-op unless they or the shown result changed.

        A drag asks for it every frame, where neither changes: the point clouds
        are re-registered only when there is something new to draw.
        """
        ps = self.ps
        key = (edit.handles, edit.fixed, id(self.V))
        if key == self._drawn and not force:
            return
        self._drawn = key
        for name, ids, color in (("handles", edit.handles, (0.95, 0.15, 0.1)),
                                 ("fixed", edit.fixed, (0.1, 0.3, 0.95))):
            if ps.has_point_cloud(name):
                ps.remove_point_cloud(name)
            if ids:
                pos = self.V[list(ids)] if name == "handles" else self.mesh.V[list(ids)]
                ps.register_point_cloud(name, pos, radius=0.006, color=color, enabled=True)

    # -- the camera ------------------------------------------------------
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

    def ray_plane(self, xy, point, normal):
        """Where the camera ray through pixel ``xy`` meets the plane through ``point`` (None: parallel)."""
        ps = self.ps
        origin = np.asarray(ps.get_view_camera_parameters().get_position(), dtype=float)
        d = np.asarray(ps.screen_coords_to_world_ray((float(xy[0]), float(xy[1]))), dtype=float)
        den = float(d @ normal)
        if abs(den) < 1e-12:
            return None
        t = float((point - origin) @ normal) / den
        return origin + t * d

    def frame(self, points=None, side=None):
        """Point the camera so that ``points`` (default: the mesh) fill the space between polyscope's
        panel on the left and the app's on the right, rather than the window's centre (under them).

        The view looks along -z with y up (the app's home view) or, given ``side`` (points), across
        their flattest direction (a merge seam's ring seen from the side, not end-on)."""
        ps = self.ps
        P = np.asarray(self.V if points is None else points, dtype=float)
        if P.ndim != 2 or not len(P):
            return
        if P.shape[1] == 2:
            P = np.column_stack([P, np.zeros(len(P))])
        lo, hi = P.min(axis=0), P.max(axis=0)
        c = (lo + hi) / 2
        R = max(float(np.linalg.norm(P - c, axis=1).max()), 1e-9)
        look, up = _look_across(side)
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

    def restore_view(self, view):
        """Put back a camera saved with ``ps.get_view_as_json()`` (None: leave it)."""
        if view is not None:
            self.ps.set_view_from_json(view)

    def capture(self):
        """The window's pixels without the panels, (h, w, 3) uint8."""
        return self.ps.screenshot_to_buffer(transparent_bg=False)[..., :3]


def _look_across(side):
    """(look, up) of :meth:`Scene.frame`: along -z with y up, or across the flattest direction of ``side``."""
    look, up = np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])
    if side is not None and len(side) >= 3:
        S = np.asarray(side, dtype=float)
        _, _, Vt = np.linalg.svd(S - S.mean(axis=0), full_matrices=False)
        flat = Vt[-1]                                   # the seam ring's normal
        if abs(flat[1]) < 0.9:                          # y stays up (polyscope's turntable turns about it)
            look = np.cross(flat, up)
            look /= np.linalg.norm(look)
            look = -look if look[2] > 0 else look       # (from the +z side, like the home view)
    return look, up
