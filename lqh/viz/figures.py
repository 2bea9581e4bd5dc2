"""The paper's figures, computed with the library and rendered headlessly to PNG.

``lqh figures --out DIR`` (:mod:`lqh.cli.figures`) calls :func:`render_figures`.
Every figure is computed first (numbers only: a :class:`Figure` of
:class:`Panel` scenes, by the builders in :data:`BUILDERS`), then each panel
is drawn by polyscope on the EGL backend (:mod:`lqh.viz.render`) and the
figure is laid out and saved with matplotlib (:mod:`lqh.viz.compose`). Next to
the PNGs go ``captions.json`` (the facts of every panel: mesh, energy,
discretization, mode, lam, support size, status) and ``README.md`` (the same
as prose).

Colour code, in every figure (:mod:`lqh.viz.colours`): a field or
displacement magnitude runs blue to red (jet) from 0 to the figure's largest
value; vertices where it is *exactly* zero are light grey; handles are red
points, fixed vertices blue points.

The figures:

``fig1``  the 8 x 1 bar: harmonic and biharmonic fields (0 at the left end,
          1 at the right end) and the localized quasi-harmonic and
          quasi-biharmonic fields (1 at the right end only) at one lam.
``fig2``  a planar shape (Woody) dragged by one handle vertex: LQBH against
          the biharmonic deformation with three choices of fixed vertices.
``fig3``  a surface (the bunny) with one handle region: the biharmonic
          deformation with a fixed region against LQBH with none.
``fig4``  merging the demo head onto the demo body: harmonic against
          localized correction.
``fig5``  merging the open camel head onto a generated neck: the same.
``fig6``  an icosphere pulled at one vertex for four values of lam, in the
          paper discretization and in the consistent one.

Figures 2, 3 and 5 use real meshes (woody.obj, bunny.off, camelhead.off) from
the folder given as ``meshes`` (``lqh figures --meshes DIR``, or
``$LQH_MESHES``); without them they fall back to generated shapes and say so
in their caption.
"""
from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lqh.core.demo import demo_mesh_path, reference_meshes
from lqh.errors import InputError
# the app draws with the same colour scale and imports CMAP, CMAP_RANGE, cmap_image from here
from lqh.viz.colours import CMAP, CMAP_RANGE, FIXED_BLUE, HANDLE_RED, cmap_image, field_values  # noqa: F401
from lqh.viz.render import Curve, Mesh3, Points, Renderer, View, turn_to, xyz

log = logging.getLogger(__name__)

FIGURES = ("fig1", "fig2", "fig3", "fig4", "fig5", "fig6")
# The folder of real meshes the figures use (woody, bunny, camelhead): render_figures(meshes=...),
# else $LQH_MESHES; generated stand-ins replace what is not there, and the captions say so.
_MESHES = {"folder": None}


# ---------------------------------------------------------------------------
# Figures: data and layout
# ---------------------------------------------------------------------------
@dataclass
class Panel:
    label: str                          # "(a) harmonic field"
    detail: str                         # a second line: lam, support
    items: list
    facts: dict
    image: np.ndarray = None


@dataclass
class Figure:
    name: str
    title: str
    caption: str
    panels: list
    cols: int
    size: tuple                         # (w, h) of each panel
    view: View
    legend: str = "|u|"                 # what the colour bar shows
    vmax: float = 1.0
    legend_zero: bool = True            # the grey "exactly 0" swatch
    negative: bool = False              # the purple "< 0" swatch (a signed field)
    notes: list = field(default_factory=list)
    seconds: float = 0.0

    def facts(self):
        return {"file": f"{self.name}.png", "title": self.title, "caption": self.caption,
                "colour_scale": {"quantity": self.legend, "min": 0.0, "max": self.vmax,
                                 "exact_zero": "grey" if self.legend_zero else None},
                "notes": self.notes, "panels": [dict(label=p.label, detail=p.detail, **p.facts) for p in self.panels]}


def _pct(k, n):
    if not n:
        return "0"
    q = 100.0 * k / n
    return f"{k}/{n} vertices ({q:.0f}%)" if q >= 1 or k == 0 else f"{k}/{n} vertices (<1%)"


def lam_txt(lam):
    """1e+06 -> 1e6, 30 -> 30, 8.5713 -> 8.57."""
    if lam is None:
        return "none"
    t = f"{lam:.3g}"
    if "e" in t:
        m, e = t.split("e")
        t = f"{m}e{int(e)}"
    return t


def _boundary_curve(V, F):
    from lqh.merge.merging import boundary_loops
    nodes, edges = [], []
    off = 0
    for lp in boundary_loops(F, V):
        k = len(lp)
        nodes.append(V[lp])
        edges.append(np.column_stack([off + np.arange(k), off + (np.arange(k) + 1) % k]))
        off += k
    if not nodes:
        return np.zeros((0, 3)), np.zeros((0, 2), dtype=np.int64)
    return np.vstack(nodes), np.vstack(edges)


def _shared(name):
    folder = reference_meshes(_MESHES["folder"])
    p = folder / name if folder else None
    return p if p is not None and p.exists() else None


def _missing(name):
    folder = reference_meshes(_MESHES["folder"])
    return f"{folder / name} not found" if folder else f"{name} not given (--meshes DIR or LQH_MESHES)"


# -- Fig. 1 -------------------------------------------------------------------
FIG1_LAM = 30.0


def fig1():
    from lqh.core.fields import LocalizedField, biharmonic_field, harmonic_field
    from lqh.core.shapes import bar

    V, F = bar(81, 9)
    n = len(V)
    x = V[:, 0]
    left, right = np.flatnonzero(x == x.min()), np.flatnonzero(x == x.max())
    C = np.concatenate([left, right])
    p = np.concatenate([np.zeros(len(left)), np.ones(len(right))])
    panels = []
    for label, u in (("(a) harmonic field", harmonic_field(V, F, C, p)),
                     ("(b) biharmonic field", biharmonic_field(V, F, C, p))):
        panels.append(Panel(label, "u = 0 at the left end, 1 at the right end; nonzero everywhere",
                            [Mesh3(V, F, values=field_values(u, 1.0, zero_grey=False), edges=0.6, flat=True),
                             Points(V[left], FIXED_BLUE, 0.004), Points(V[right], HANDLE_RED, 0.004)],
                            dict(mesh="bar 8 x 1, 81 x 9 grid", n_vertices=n, energy=label.split()[1],
                                 discretization="consistent", kind="global", lam=None,
                                 support=int(np.count_nonzero(u)), constraints="u=0 at x=0, u=1 at x=8")))
    negative = False
    for label, energy in (("(c) localized quasi-harmonic", "harmonic"), ("(d) localized quasi-biharmonic", "biharmonic")):
        res = LocalizedField(V, F, energy, "consistent").solve(right, 1.0, lam=FIG1_LAM)
        k = len(res.support)
        xs = float(x[res.support].min())
        detail = f"λ = {FIG1_LAM:g}, u = 1 at the right end only: support x ≥ {xs:.1f} ({100.0 * k / n:.0f}% of the vertices)"
        facts = dict(mesh="bar 8 x 1, 81 x 9 grid", n_vertices=n, energy=energy, discretization="consistent",
                     kind="localized", lam=FIG1_LAM, support=k, support_starts_at_x=xs, u_min=float(res.u.min()),
                     status=res.status, kkt_residual=res.kkt_residual, constraints="u=1 at x=8")
        if res.u.min() < 0:
            neg = res.u < 0
            negative = True
            detail += (f"; u dips to {res.u.min():.2g} (purple) for {x[neg].min():.1f} ≤ x ≤ {x[neg].max():.1f}, "
                       "a fourth-order overshoot")
            facts["negative_x_range"] = [float(x[neg].min()), float(x[neg].max())]
        panels.append(Panel(label, detail, [Mesh3(V, F, values=field_values(res.u, 1.0), edges=0.6, flat=True),
                                            Points(V[right], HANDLE_RED, 0.004)], facts))
    # the paper's own energy at lam = 1, for the caption (docs/method.md §8)
    paper = {}
    for energy in ("harmonic", "biharmonic"):
        r1 = LocalizedField(V, F, energy, "paper").solve(right, 1.0, lam=1.0)
        paper[energy] = (float(x[r1.support].min()), len(r1.support))
    ph, pb = paper["harmonic"], paper["biharmonic"]
    caption = (f"The 8 x 1 bar (81 x 9 grid, {n} vertices), consistent discretization. (a) harmonic and (b) "
               "biharmonic fields with u = 0 at the left end and 1 at the right end are nonzero everywhere; (c) the "
               "localized quasi-harmonic and (d) quasi-biharmonic fields with u = 1 at the right end only, both at "
               f"λ = {FIG1_LAM:g}, are exactly zero (grey) outside their influence region, and the quasi-harmonic "
               f"region (x ≥ {panels[2].facts['support_starts_at_x']:.1f}) is much narrower than the "
               f"quasi-biharmonic one (x ≥ {panels[3].facts['support_starts_at_x']:.1f}). λ = {FIG1_LAM:g} was "
               "chosen for this picture so that both regions reach well into the bar: with the paper's own "
               f"discretization (Eq. 7 as printed) at λ = 1 the supports are x ≥ {ph[0]:.2f} ({ph[1]} vertices) "
               f"and x ≥ {pb[0]:.2f} ({pb[1]} vertices), a ring or two of this grid (docs/method.md §8).")
    fig = Figure("fig1", "Fig. 1  harmonic, biharmonic and localized quasi-(bi)harmonic fields", caption, panels,
                 cols=1, size=(1100, 150), view=View(fov=10, margin=0.03), legend="u", vmax=1.0)
    fig.negative = negative
    fig.notes.append(f"paper discretization at λ = 1: quasi-harmonic support x ≥ {ph[0]:.2f} ({ph[1]} vertices), "
                     f"quasi-biharmonic x ≥ {pb[0]:.2f} ({pb[1]} vertices)")
    return fig


# -- Fig. 2 -------------------------------------------------------------------
def _planar_shape():
    """Woody from the reference meshes (--meshes or $LQH_MESHES), or a generated rectangle when it is absent."""
    from lqh.core.mesh import read_mesh
    from lqh.core.shapes import grid

    p = _shared("woody.obj")
    if p is not None:
        m = read_mesh(p)
        return "woody.obj", m.V, m.F, None
    V, F = grid(41, 21, 4.0, 2.0)
    return "generated 4 x 2 grid", V, F, f"{_missing('woody.obj')}: a generated grid stands in for Woody"


def fig2():
    from lqh.deform.deformer import Deformer

    name, V, F, note = _planar_shape()
    V2 = np.ascontiguousarray(V[:, :2])
    n = len(V2)
    h = int(np.argmax(V2[:, 0] + 0.25 * V2[:, 1]))                 # the outermost point of the right hand
    diag = float(np.linalg.norm(V2.max(0) - V2.min(0)))
    off = np.array([0.06, 0.15]) * diag
    dist = np.linalg.norm(V2 - V2[h], axis=1)
    feet = np.flatnonzero(V2[:, 1] <= V2[:, 1].min() + 0.04 * (V2[:, 1].max() - V2[:, 1].min()))
    ring = np.flatnonzero(dist >= 0.35 * diag)
    base = "feet" if name == "woody.obj" else "bottom edge"
    rows = []
    loc = Deformer(V2, F, mode="grouped").set_handles([[h]])
    r = loc.deform(offsets=[off], radius=0.3)
    rows.append(("(b) localized quasi-biharmonic", r, [], f"radius 0.3 -> λ = {lam_txt(r.lam)}; only the handle is constrained"))
    for label, fixed, what in (("(c) biharmonic, handle only", [], "no fixed vertices: a rigid translation"),
                               (f"(d) biharmonic, {base} fixed", feet, f"{len(feet)} fixed vertices at the {base}"),
                               ("(e) biharmonic, far part fixed", ring,
                                f"{len(ring)} fixed vertices ≥ 0.35 diagonal from the handle")):
        g = Deformer(V2, F, mode="global").set_handles([[h]], fixed=fixed if len(fixed) else None)
        rows.append((label, g.deform(offsets=[off]), fixed, what))
    vmax = max(float(np.linalg.norm(rr.U, axis=1).max()) for _, rr, _, _ in rows)
    bnodes, bedges = _boundary_curve(xyz(V2), F)
    rest_curve = Curve(bnodes + [0, 0, 1e-3 * diag], bedges, (0.45, 0.45, 0.45), 0.0025)
    panels = [Panel("(a) rest shape and handle", f"{name}, {n} vertices; handle vertex {h}",
                    [Mesh3(xyz(V2), F, flat=True), Points(xyz(V2[[h]]), HANDLE_RED, 0.012)],
                    dict(mesh=name, n_vertices=n, handle=[h], offset=off.tolist()))]
    for label, rr, fixed, what in rows:
        mag = np.linalg.norm(rr.U, axis=1)
        items = [Mesh3(xyz(rr.V), F, values=field_values(mag, vmax), flat=True), rest_curve,
                 Points(xyz(rr.V[[h]]), HANDLE_RED, 0.012)]
        if len(fixed):
            items.append(Points(xyz(V2[fixed]), FIXED_BLUE, 0.003))
        k = int(np.count_nonzero(mag))
        panels.append(Panel(label, f"{what}; moved: {_pct(k, n)}",
                            items, dict(mesh=name, n_vertices=n, energy="biharmonic", discretization="consistent",
                                        mode=rr.mode, lam=None if rr.mode == "global" else rr.lam,
                                        radius=rr.radius if rr.mode != "global" else None, fixed=int(len(fixed)),
                                        moved_vertices=k, status=rr.status, constraints=what)))
    box = np.vstack([xyz(V2)] + [xyz(rr.V) for _, rr, _, _ in rows])
    caption = (f"{name} ({n} vertices), one handle vertex (red) moved by ({off[0]:.3g}, {off[1]:.3g}); the rest "
               f"outline is drawn in grey. (b) LQBH (grouped mode, consistent discretization) needs no fixed "
               f"vertices: λ = {lam_txt(rows[0][1].lam)} (set by radius 0.3 of the diagonal) moves "
               f"{len(rows[0][1].support)} vertices and leaves the rest exactly still. (c)-(e) the biharmonic "
               "deformation depends on the fixed vertices (blue): with the handle alone it translates the whole "
               f"shape, with the {base} fixed it bends all of it, and only a fixed region chosen around the edit "
               "keeps it local.")
    fig = Figure("fig2", "Fig. 2  planar deformation: LQBH against biharmonic with different constraints", caption,
                 panels, cols=5, size=(340, 400), view=View(fov=12, margin=0.03, box=box),
                 legend="|displacement|", vmax=vmax)
    if note:
        fig.notes.append(note)
    return fig


# -- Fig. 3 -------------------------------------------------------------------
def fig3():
    from lqh.deform.deformer import Deformer, rotation_matrix
    from lqh.core.mesh import read_mesh

    p = _shared("bunny.off")
    note = None
    if p is not None:
        m = read_mesh(p)
        name, V, F = "bunny.off", m.V, m.F
        view = View(fov=20, margin=0.03)
    else:
        from lqh.core.shapes import blob
        V, F = blob(4)
        name = "generated blob (lqh.core.shapes.blob(4))"
        note = f"{_missing('bunny.off')}: a generated blob stands in for the bunny"
        view = View(fov=20, margin=0.03)
    n = len(V)
    top = int(np.argmax(V[:, 1]))
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    H = np.flatnonzero(np.linalg.norm(V - V[top], axis=1) <= 0.04 * diag)
    off = np.array([0.08, 0.06, 0.0]) * diag
    R = rotation_matrix([0, 0, 1], -0.3)
    dist = np.linalg.norm(V - V[top], axis=1)
    fixed = np.flatnonzero(dist >= 0.3 * diag)
    g = Deformer(V, F, mode="global").set_handles([H], fixed=fixed).deform(offsets=[off], rotations=[R])
    loc = Deformer(V, F, mode="grouped").set_handles([H])
    r = loc.deform(offsets=[off], rotations=[R], radius=0.3)
    vmax = max(float(np.linalg.norm(x.U, axis=1).max()) for x in (g, r))
    panels = [Panel("(a) rest shape and handle", f"{name}, {n} vertices; {len(H)} handle vertices",
                    [Mesh3(V, F), Points(V[H], HANDLE_RED, 0.004)],
                    dict(mesh=name, n_vertices=n, handles=int(len(H)), offset=off.tolist(), rotation_deg=-17.2))]
    for label, res, fx, what in (("(b) biharmonic, far part fixed", g, fixed,
                                  f"{len(fixed)} fixed vertices ≥ 0.3 diagonal from the handle"),
                                 ("(c) localized quasi-biharmonic", r, [],
                                  f"radius 0.3 -> λ = {lam_txt(r.lam)}; no fixed vertices")):
        mag = np.linalg.norm(res.U, axis=1)
        k = int(np.count_nonzero(mag))
        items = [Mesh3(res.V, F, values=field_values(mag, vmax)), Points(res.V[H], HANDLE_RED, 0.004)]
        if len(fx):
            items.append(Points(V[fx], FIXED_BLUE, 0.0011))
        panels.append(Panel(label, f"{what}; moved: {_pct(k, n)}", items,
                            dict(mesh=name, n_vertices=n, energy="biharmonic", discretization="consistent",
                                 mode=res.mode, lam=None if res.mode == "global" else res.lam,
                                 radius=None if res.mode == "global" else res.radius, fixed=int(len(fx)),
                                 moved_vertices=k, status=res.status, constraints=what)))
    box = np.vstack([V, g.V, r.V])
    where = " of the ear" if name == "bunny.off" else ""
    caption = (f"{name} ({n} vertices): a handle region of {len(H)} vertices at the top{where} (red) is moved "
               "and turned by 17°. (b) the biharmonic deformation needs a fixed region (blue: every vertex at least "
               f"0.3 diagonals from the handle, {len(fixed)} vertices); (c) LQBH (grouped, consistent, "
               f"λ = {lam_txt(r.lam)} from radius 0.3) constrains only the handle, moves {len(r.support)} vertices and "
               "leaves the far parts exactly still (grey).")
    view.box = box
    fig = Figure("fig3", "Fig. 3  surface deformation: biharmonic with a fixed region against LQBH", caption, panels,
                 cols=3, size=(480, 480), view=view, legend="|displacement|", vmax=vmax)
    if note:
        fig.notes.append(note)
    return fig


# -- Figs. 4 and 5: merging ------------------------------------------------------
def _merge_figure(name, title, source, target, src_name, tgt_name, view, note=None, size=(480, 520)):
    from lqh.merge.merging import merge

    Vs, Fs = source
    Vt, Ft = target
    out = {}
    for fld in ("harmonic", "localized"):
        mesh, rep = merge(source, target, field=fld)
        s2o = rep.source_to_output
        change = np.zeros(len(mesh.V))
        change[s2o] = np.linalg.norm(mesh.V[s2o] - Vs, axis=1)
        out[fld] = (mesh, rep, change)
    vmax = max(float(c.max()) for _, _, c in out.values())
    ns = len(Vs)
    panels = [Panel("(a) the two parts", f"source {src_name} ({ns} V) and target {tgt_name} ({len(Vt)} V)",
                    [Mesh3(Vt, Ft), Mesh3(Vs, Fs, colors=np.tile([0.55, 0.70, 0.95], (ns, 1)))],
                    dict(source=src_name, target=tgt_name, source_vertices=ns, target_vertices=int(len(Vt))))]
    for label, fld in (("(b) harmonic correction", "harmonic"), ("(c) localized quasi-harmonic", "localized")):
        mesh, rep, change = out[fld]
        detail = f"moved: {_pct(rep.moved_source_vertices, ns)} of the source"
        if rep.lam is not None:
            detail = f"λ = {lam_txt(rep.lam)}; " + detail
        panels.append(Panel(label, detail, [Mesh3(mesh.V, mesh.F, values=field_values(change, vmax))],
                            dict(source=src_name, target=tgt_name, field=fld, energy="harmonic",
                                 discretization="consistent", lam=rep.lam, band_radius=rep.radius,
                                 moved_source_vertices=rep.moved_source_vertices, source_vertices=ns,
                                 support=rep.support, max_correction=rep.max_correction, seam=rep.seam_mode,
                                 seam_max_gap=rep.seam_max_gap, status=rep.status)))
    loc = out["localized"][1]
    caption = (f"Merging {src_name} ({ns} vertices, blue in (a)) onto {tgt_name} ({len(Vt)} vertices) at their open "
               "boundaries. The colour is how far each source vertex moved. (b) the harmonic correction moves every "
               f"source vertex; (c) the localized quasi-harmonic correction (consistent, λ = {lam_txt(loc.lam)}) moves "
               f"{loc.moved_source_vertices} of {ns}, in a band along the seam, and leaves the rest exactly where it "
               "was (grey).")
    view.box = np.vstack([Vs, Vt])
    fig = Figure(name, title, caption, panels, cols=3, size=size, view=view, legend="|change of a source vertex|",
                 vmax=vmax)
    if note:
        fig.notes.append(note)
    return fig


def fig4():
    from lqh.core.mesh import read_mesh

    body, head = read_mesh(demo_mesh_path("merge_body.obj")), read_mesh(demo_mesh_path("merge_head.obj"))
    view = View(turn=turn_to((0, 1, 0), (0, 0, 1)), fov=20, margin=0.03)
    fig = _merge_figure("fig4", "Fig. 4  merging a head onto a body: harmonic against localized correction",
                        (head.V, head.F), (body.V, body.F), "merge_head.obj", "merge_body.obj", view)
    # frame the head and the neck, where the merge happens
    zmin = 1.45
    box = np.vstack([head.V, body.V[body.V[:, 2] >= zmin]])
    fig.view.box = box
    return fig


def fig5():
    from lqh.core.mesh import read_mesh
    from lqh.core.shapes import revolution_surface
    from lqh.merge.merging import loop_partner

    p = _shared("camelhead.off")
    note = None
    if p is not None:
        m = read_mesh(p)
        src, src_name = (m.V, m.F), "camelhead.off"
        # the camel head's ears point along +y, its snout along +z, its neck opening faces -y
        turn = turn_to((-1.0, -0.25, -0.35), (0, 1, 0))
    else:
        t = np.linspace(0, np.pi / 2, 200)
        src = revolution_surface(np.cos(t), np.sin(t), 48, pole_at_start=True)
        src_name = "generated hemisphere"
        note = f"{_missing('camelhead.off')}: a generated open hemisphere stands in for the camel head"
        turn = turn_to((-1.0, 0.3, -0.35), (0, 0, 1))
    tgt = loop_partner(*src)
    view = View(turn=turn, fov=20, margin=0.03)
    return _merge_figure("fig5", "Fig. 5  merging an open head onto a neck: harmonic against localized correction",
                         src, tgt, src_name, "a generated neck tube", view, note=note, size=(480, 380))


# -- Fig. 6 -------------------------------------------------------------------
FIG6_PAPER_LAMS = (10.0, 1.0, 0.1, 0.01)
FIG6_CONSISTENT_LAMS = (1e6, 1e5, 1e4, 1e3)
FIG6_PULL = 0.3


def fig6():
    from lqh.deform.deformer import Deformer
    from lqh.core.shapes import icosphere

    V, F = icosphere(3)
    n = len(V)
    # turn the sphere so that vertex 0 is the north pole: the pull is along y, one coordinate of the paper mode
    a = V[0] / np.linalg.norm(V[0])
    b = np.array([0.0, 1.0, 0.0])
    v, c = np.cross(a, b), float(a @ b)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    V = V @ (np.eye(3) + K + K @ K / (1 + c)).T
    off = [0.0, FIG6_PULL, 0.0]
    runs = []
    for disc, lams in (("paper", FIG6_PAPER_LAMS), ("consistent", FIG6_CONSISTENT_LAMS)):
        d = Deformer(V, F, discretization=disc, mode="paper" if disc == "paper" else "grouped").set_handles([[0]])
        for lam in lams:
            runs.append((disc, d.mode, lam, d.deform(offsets=[off], lam=lam)))
    vmax = FIG6_PULL
    panels = []
    letters = "abcdefgh"
    for k, (disc, mode, lam, r) in enumerate(runs):
        mag = np.linalg.norm(r.U, axis=1)
        s = len(r.support)
        panels.append(Panel(f"({letters[k]}) {disc}, λ = {lam_txt(lam)}", f"moved: {_pct(s, n)}",
                            [Mesh3(r.V, F, values=field_values(mag, vmax), edges=0.5), Points(r.V[[0]], HANDLE_RED, 0.012)],
                            dict(mesh="icosphere(3)", n_vertices=n, energy="biharmonic", discretization=disc, mode=mode,
                                 lam=lam, support=s, extent=r.extent, radius=r.radius, status=r.status,
                                 kkt_residual=r.kkt_residual)))
    box = np.vstack([V, V[0] + off])
    caption = (f"A unit icosphere ({n} vertices) with one vertex pulled outward by {FIG6_PULL:g}; LQBH with "
               f"λ = {', '.join(f'{x:g}' for x in FIG6_PAPER_LAMS)} in the paper discretization (top row, paper "
               f"mode) and λ = {', '.join(f'{x:g}' for x in FIG6_CONSISTENT_LAMS)} in the consistent one (bottom "
               "row, grouped mode; its lam is on the unit-area scale, so a comparable region takes a much larger "
               "number). The region grows as λ falls; outside it the sphere is exactly unchanged (grey). At "
               "λ = 10 the paper energy moves the handle vertex alone.")
    return Figure("fig6", "Fig. 6  the λ sweep on a sphere", caption, panels, cols=4, size=(300, 330),
                  view=View(turn=turn_to((0, -0.35, -1), (0, 1, 0)), fov=20, margin=0.03, box=box),
                  legend="|displacement|", vmax=vmax)


BUILDERS = {"fig1": fig1, "fig2": fig2, "fig3": fig3, "fig4": fig4, "fig5": fig5, "fig6": fig6}


# ---------------------------------------------------------------------------
# The whole run
# ---------------------------------------------------------------------------
def _progress(msg):
    log.info(msg)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def check_out_dir(out):
    """The output folder: an existing folder, or a new one in an existing parent. Raises InputError."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise InputError(f"--out {out} is a file, not a folder")
    if not p.exists():
        parent = p.parent if str(p.parent) else Path(".")
        if not parent.is_dir():
            raise InputError(f"--out {out}: the parent folder {parent} does not exist")
    return p


def _readme(facts):
    lines = ["# Figures", "", "Rendered by `lqh figures` (polyscope on headless EGL, laid out with matplotlib). "
             "Colour: blue to red (jet) from 0 to each figure's largest value; light grey where the quantity is "
             "exactly zero; red points are handles, blue points fixed vertices.", ""]
    for name, f in facts.items():
        lines += [f"## {f['title']}", "", f"![{name}]({f['file']})", "", f["caption"], ""]
        for note in f["notes"]:
            lines += [f"*Note: {note}.*", ""]
        lines += ["| panel | details |", "|---|---|"]
        for p in f["panels"]:
            lines.append(f"| {p['label']} | {p['detail']} |")
        lines.append("")
    return "\n".join(lines)


def render_figures(out, only=None, progress=_progress, meshes=None):
    """Compute and render the figures into the folder ``out``; returns the facts written to ``captions.json``.

    Parameters
    ----------
    out : path of the output folder (created if its parent exists).
    only : names among :data:`FIGURES` (default: all of them).
    progress : callable taking one line of progress text (default: the ``lqh.viz.figures`` logger, INFO).
    meshes : folder of the real meshes figures 2, 3 and 5 use (default ``$LQH_MESHES``).
    """
    _MESHES["folder"] = meshes
    from lqh.core.atomic import atomic_open
    from lqh.viz.compose import compose, pixel_size, save_png

    out = check_out_dir(out)
    names = list(FIGURES) if not only else list(dict.fromkeys(only))
    for nm in names:
        if nm not in BUILDERS:
            raise InputError(f"unknown figure {nm!r}; choose from {', '.join(FIGURES)}")
    out.mkdir(exist_ok=True)
    t_all = time.perf_counter()
    renderer = None
    facts = {}
    cap_path = out / "captions.json"
    if cap_path.exists():                   # keep the captions of figures not rendered this time
        try:
            old = json.loads(cap_path.read_text())
            facts.update({k: v for k, v in old.items() if k in BUILDERS and k not in names})
        except (ValueError, OSError):
            pass
    for nm in names:
        t0 = time.perf_counter()
        progress(f"{nm}: computing")
        fig = BUILDERS[nm]()
        t1 = time.perf_counter()
        if renderer is None:
            renderer = Renderer()
        progress(f"{nm}: rendering {len(fig.panels)} panels")
        for p in fig.panels:
            p.image = renderer.render(p.items, fig.size, fig.view)
        t2 = time.perf_counter()
        mf = compose(fig)
        with atomic_open(out / f"{nm}.png", "wb") as fh:
            save_png(mf, fh)
        width, height = pixel_size(mf)
        fig.seconds = time.perf_counter() - t0
        progress(f"{nm}: {width} x {height} px, computed in {t1 - t0:.1f} s, rendered in {t2 - t1:.1f} s, "
                 f"composed in {fig.seconds - (t2 - t1) - (t1 - t0):.1f} s -> {out / (nm + '.png')}")
        facts[nm] = _jsonable(dict(fig.facts(), width=width, height=height))
    facts = {k: facts[k] for k in FIGURES if k in facts}
    with atomic_open(cap_path, "wb") as fh:
        fh.write((json.dumps(facts, indent=1, ensure_ascii=False) + "\n").encode("utf-8"))
    with atomic_open(out / "README.md", "wb") as fh:
        fh.write(_readme(facts).encode("utf-8"))
    progress(f"{len(names)} figure(s) in {time.perf_counter() - t_all:.1f} s -> {out}")
    return facts
