"""Drawing a 3-D scene to an image: polyscope on the headless EGL backend.

A scene is a list of :class:`Mesh3`, :class:`Points` and :class:`Curve`
items, seen through a :class:`View`. :meth:`Renderer.render` returns the
picture as an (h, w, 3) uint8 array (polyscope's screenshot to a buffer);
:mod:`lqh.viz.compose` lays such pictures out into a figure.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lqh.errors import LqhError
from lqh.viz.colours import CMAP, CMAP_RANGE, HANDLE_RED, MESH_GREY, cmap_image

BG = 255                                # the background, white


def xyz(V):
    """Points as (n, 3) floats: planar (n, 2) points get z = 0."""
    V = np.asarray(V, dtype=np.float64)
    return V if V.shape[1] == 3 else np.column_stack([V, np.zeros(len(V))])


@dataclass
class Mesh3:
    V: np.ndarray
    F: np.ndarray
    values: np.ndarray = None           # (n,) values of field_values, drawn with CMAP
    colors: np.ndarray = None           # or (n, 3) plain per-vertex colours; neither: plain grey
    edges: float = 0.0                  # wireframe width (0: none)
    flat: bool = False                  # unlit colours (planar panels)


@dataclass
class Points:
    P: np.ndarray
    color: tuple = HANDLE_RED
    radius: float = 0.006               # relative to the scene's length scale


@dataclass
class Curve:
    nodes: np.ndarray
    edges: np.ndarray
    color: tuple = (0.35, 0.35, 0.35)
    radius: float = 0.0015


@dataclass
class View:
    """The camera: the scene is turned by ``turn`` (3 x 3), then seen along -z with y up.

    Polyscope's up direction stays ``y_up``: switching it between panels of
    one process leaves later screenshots blank, so other orientations are
    made by turning the geometry instead.
    """
    turn: np.ndarray = None             # rotation applied to every item before drawing (None: identity)
    fov: float = 20.0
    margin: float = 0.06
    box: np.ndarray = None              # points to frame, before the turn (default: everything in the scene)


def turn_to(look, up):
    """The rotation taking direction ``look`` to -z and ``up`` to +y (for :class:`View`)."""
    d = np.asarray(look, dtype=np.float64)
    d /= np.linalg.norm(d)
    u = np.asarray(up, dtype=np.float64)
    u = u - (u @ d) * d
    u /= np.linalg.norm(u)
    r = np.cross(d, u)
    return np.vstack([r, u, -d])        # rows: the new x, y, z axes


class Renderer:
    """Polyscope on headless EGL, started once per process."""

    def __init__(self):
        try:
            import polyscope as ps
        except ImportError as exc:          # pragma: no cover - polyscope is a dependency
            raise LqhError(f"lqh figures needs polyscope ({exc})") from None
        self.ps = ps
        ps.set_use_prefs_file(False)
        ps.set_verbosity(0)
        ps.set_print_prefix("[lqh figures] ")
        ps.set_allow_headless_backends(True)
        try:
            ps.init("openGL3_egl")
        except Exception as exc:
            raise LqhError("could not start headless OpenGL (EGL) for rendering: "
                           f"{str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__}") from None
        ps.set_ground_plane_mode("none")
        ps.set_background_color((1.0, 1.0, 1.0))
        ps.set_SSAA_factor(2)
        ps.set_up_dir("y_up")
        ps.set_front_dir("z_front")
        self._count = 0
        from matplotlib.image import imsave
        with tempfile.TemporaryDirectory() as tmp:        # polyscope loads a colour scale from an image file
            path = Path(tmp) / f"{CMAP}.png"
            imsave(path, cmap_image())
            ps.load_color_map(CMAP, str(path))

    def render(self, items, size, view):
        """Draw ``items`` (Mesh3, Points, Curve) into an (h, w, 3) uint8 image of ``size`` = (w, h)."""
        ps = self.ps
        ps.remove_all_structures()
        T = np.eye(3) if view.turn is None else np.asarray(view.turn, dtype=np.float64)

        def place(P):
            return xyz(P) @ T.T

        pts = []
        for it in items:
            # fresh names: polyscope keeps some options (the material) per structure name
            self._count += 1
            name = f"s{self._count}"
            if isinstance(it, Mesh3):
                V = place(it.V)
                m = ps.register_surface_mesh(name, V, it.F, smooth_shade=not it.flat, edge_width=it.edges,
                                             edge_color=(0.3, 0.3, 0.3), color=tuple(MESH_GREY),
                                             material="flat" if it.flat else "clay")
                m.set_back_face_policy("identical")
                if it.values is not None:
                    m.add_scalar_quantity("u", it.values, defined_on="vertices", enabled=True, cmap=CMAP,
                                          vminmax=CMAP_RANGE)
                elif it.colors is not None:
                    m.add_color_quantity("c", np.clip(it.colors, 0, 1), defined_on="vertices", enabled=True)
                pts.append(V)
            elif isinstance(it, Points):
                if len(it.P):
                    ps.register_point_cloud(name, place(np.atleast_2d(it.P)), radius=it.radius, color=it.color,
                                            material="flat")
            elif isinstance(it, Curve):
                if len(it.edges):
                    ps.register_curve_network(name, place(it.nodes), it.edges, radius=it.radius, color=it.color,
                                              material="flat")
        w, h = size
        ps.set_window_size(w, h)
        box = np.vstack(pts) if view.box is None else place(view.box)
        eye, target = _frame(box, view.fov, view.margin, w / h)
        ps.set_vertical_fov_degrees(view.fov)
        ps.look_at(tuple(eye), tuple(target))
        buf = ps.screenshot_to_buffer(transparent_bg=False)
        img = np.ascontiguousarray(buf[..., :3])
        if img.shape[:2] != (h, w):         # a framebuffer of another size: crop or pad to the asked one
            out = np.full((h, w, 3), BG, np.uint8)
            hh, ww = min(h, img.shape[0]), min(w, img.shape[1])
            out[:hh, :ww] = img[:hh, :ww]
            img = out
        return img


def _frame(P, fov, margin, aspect):
    """Camera eye and target, looking along -z with y up, so that the points P fill the picture."""
    P = xyz(P)
    a, b, z = P[:, 0], P[:, 1], P[:, 2]
    ca, cb = 0.5 * (a.max() + a.min()), 0.5 * (b.max() + b.min())
    half_h = max(0.5 * (b.max() - b.min()), 0.5 * (a.max() - a.min()) / aspect) * (1.0 + 2 * margin)
    half_h = max(half_h, 1e-9)
    dist = half_h / np.tan(np.radians(fov) / 2.0)
    front = z.max()                     # frame the nearest depth: nothing pokes out of the picture
    return np.array([ca, cb, front + dist]), np.array([ca, cb, front])

