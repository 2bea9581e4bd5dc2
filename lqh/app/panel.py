"""The app's ImGui panel (:class:`Panel`): what the app is doing in words, the parameters, the view
toggles, undo/redo, the merge section and the file actions.

Everything the panel changes goes through the app's own actions (:class:`lqh.app.viewer.App`),
the ones scripts use too.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lqh.app.merge_view import FIELDS
from lqh.core.energy import DISCRETIZATIONS, ENERGIES
from lqh.deform.deformer import MODES
from lqh.solvers import BACKENDS as SOLVERS

_LAM_RANGE = {"consistent": (1.0, 1e9), "paper": (1e-4, 1e4)}
#: The lambda slider reaches this factor beyond every lam radius control has used on this mesh
#: with the energy and discretization shown (the harmonic energy's lam at a radius of 0.23 is ~2).
_LAM_REACH = 100.0
_CHOICES = (("mode", MODES), ("energy", ENERGIES), ("discretization", DISCRETIZATIONS), ("solver", SOLVERS))
_NOTICE_COLOURS = {"offer": (1.0, 0.8, 0.3, 1.0), "warning": (1.0, 0.45, 0.2, 1.0), "notice": (0.6, 0.85, 1.0, 1.0)}


class Panel:
    """Draws the panel each frame. ``widgets`` maps each slider's label to its (min, max) pixel corners
    (scripts type into them), ``rows`` each part of the panel to its y (the script's report shows them)."""

    def __init__(self, app):
        self.app = app
        self.widgets = {}
        self.rows = {}
        self._editing = {}                  # parameter -> value being slid or typed, applied when let go
        self._lams_seen = {}                # (energy, discretization) -> (min, max) lam radius control found

    # -- what the panel says ----------------------------------------------
    def status_lines(self):
        """The panel's three status lines, in words: what the app is doing or what the last solve did."""
        app = self.app
        st = app.stats
        if app.loading is not None:
            return [f"loading {app.loading[2]} ...", "", ""]
        if app.worker.setting_up:
            what, t0 = getattr(app.worker, "stage", None) or ("starting the solver", time.monotonic())
            return [f"setting up: {what}", f"{time.monotonic() - t0:.0f} s so far", ""]
        if app.solving:
            busy = app.worker.busy_seconds()
            # a large region can take seconds: show that the solve is alive, and what is on screen meanwhile
            if st and st.get("status") == "preview":
                return [f"preview on screen ({st['solver']})", f"exact solve running: {busy:.1f} s", ""]
            return [f"solving ... {busy:.1f} s" if busy >= 0.5 else "solving ...", "", ""]
        if not st or st["status"] == "no handles":
            return ["ready: Ctrl+click a vertex to add a handle", "", ""]
        if st["status"] == "needs fixed vertices":
            return ["global mode needs fixed vertices (Alt+click);", "the mesh stays still until there are some", ""]
        return _solved_lines(st, app.session.edit)

    def hint(self):
        """Advice for a setting that surprises (shown in the notice slot when there is no notice)."""
        s, p = self.app.session, self.app.session.params
        if p.energy == "harmonic" and p.brush == 0 and len(s.edit.handles) == 1:
            return ("The harmonic energy pulls a single handle vertex into a spike: set a brush radius "
                    "(e.g. 0.03) and select the handle again for a smooth bump.")
        if p.mode == "global" and not s.edit.fixed:
            return "global mode needs fixed vertices (Alt+click)."
        st = self.app.stats or {}
        target, radius = st.get("target_radius"), st.get("radius")
        if target and radius is not None and st.get("message") and abs(radius - target) > 0.05 * target:
            return st["message"]             # radius control did not reach the radius asked for: why
        return ""

    # -- the lambda slider's range ----------------------------------------
    def saw_lam(self, params, lam):
        """Radius control found ``lam`` for ``params`` (the slider's range widens to reach it)."""
        key = (params.energy, params.discretization)
        lo, hi = self._lams_seen.get(key, (lam, lam))
        self._lams_seen[key] = (min(lo, lam), max(hi, lam))

    def forget_lams(self):
        """A new mesh: the lams found on the last one say nothing of it."""
        self._lams_seen = {}

    def lam_range(self):
        """The lambda slider's range: the discretization's usual range, widened to reach _LAM_REACH
        beyond the lams radius control found on this mesh for the energy and discretization shown."""
        p = self.app.session.params
        lo, hi = _LAM_RANGE[p.discretization]
        seen = self._lams_seen.get((p.energy, p.discretization))
        if seen:
            lo, hi = min(lo, seen[0] / _LAM_REACH), max(hi, seen[1] * _LAM_REACH)
        return lo, hi

    # -- drawing ----------------------------------------------------------
    def draw(self):
        psim = self.app.psim
        psim.PushTextWrapPos(psim.GetCursorPosX() + psim.GetContentRegionAvail()[0])
        self._header()
        self.rows = {"status": psim.GetCursorPosY()}
        line_h = psim.GetTextLineHeightWithSpacing()
        # the status and the notices have slots of fixed height, their text wrapped: the rows below hold still
        self._slot("status", 3 * line_h + 4, self._status)
        self.rows["notice"] = psim.GetCursorPosY()
        self._slot("notices", 4 * line_h, self._notices)           # (scrolls if ever longer)
        psim.PopTextWrapPos()
        self.rows["controls"] = psim.GetCursorPosY()
        psim.Separator()
        self._parameters()
        psim.Separator()
        self._view_toggles()
        psim.Separator()
        self._history()
        psim.Separator()
        if psim.CollapsingHeader("merge two meshes"):
            self._merge()
        self.rows["files"] = psim.GetCursorPosY()
        if psim.CollapsingHeader("files (export, sessions, screenshot, open)"):
            self._files()
        self.rows["end"] = psim.GetCursorPosY()

    def _header(self):
        psim, s = self.app.psim, self.app.session
        m = s.mesh
        name = Path(m.path).name if m.path else "mesh"
        psim.TextUnformatted(f"{name}: {m.n_vertices:,} vertices, {m.n_faces:,} faces")
        psim.TextUnformatted(f"handles {len(s.edit.handles)}, fixed {len(s.edit.fixed)}")
        # (short lines: a scrollbar, when a section is open, narrows the panel without re-wrapping them)
        psim.TextUnformatted("Ctrl+click: add/remove a handle")
        psim.TextUnformatted("Ctrl+drag a handle: move it")
        psim.TextUnformatted("Alt+click: add/remove a fixed vertex")
        psim.Separator()

    def _slot(self, name, height, draw):
        """A child window of fixed ``height`` whose text wraps at its own edge."""
        psim = self.app.psim
        psim.BeginChild(name, (0.0, height))
        psim.PushTextWrapPos(0.0)
        draw()
        psim.PopTextWrapPos()
        psim.EndChild()

    def _status(self):
        for line in self.status_lines():
            if line:
                self.app.psim.TextUnformatted(line)

    def _notices(self):
        app, psim = self.app, self.app.psim
        if app.autosave is not None and app.autosave.offer:
            psim.TextColored(_NOTICE_COLOURS["offer"], "The last run ended without closing. Restore its session?")
            if psim.Button("restore"):
                app.guard(app.restore)
            psim.SameLine()
            if psim.Button("discard"):
                app.autosave.discard()
        if app.warning:
            psim.TextColored(_NOTICE_COLOURS["warning"], app.warning)
        note = app.notice or self.hint()
        if note:
            psim.TextColored(_NOTICE_COLOURS["notice"], note)

    def _parameters(self):
        app, psim = self.app, self.app.psim
        p = app.session.params
        psim.PushItemWidth(170)
        lo, hi = self.lam_range()
        self._slider("lambda", "lam", p.lam, lo, hi, "%.3g", psim.ImGuiSliderFlags_Logarithmic)
        self._slider("radius", "radius", p.radius, 0.01, 1.0, "%.3f")
        ch, v = psim.Checkbox("set lambda by radius", p.use_radius)
        if ch:
            app.guard(lambda: app.set_param(use_radius=bool(v)))
        for key, items in _CHOICES:
            ch, i = psim.Combo(key, items.index(getattr(p, key)), list(items))
            if ch:
                app.guard(lambda: app.set_param(**{key: items[i]}))
        self._slider("brush", "brush", p.brush, 0.0, 0.2, "%.3f")
        psim.PopItemWidth()

    def _slider(self, label, key, value, lo, hi, fmt, flags=0):
        """A slider whose value is applied once, when it is let go: at the mouse's release, or for a
        typed value (Ctrl+click) at Enter or when the field loses focus; Escape drops a typed value.
        Until then it shows what is being slid or typed, and nothing is solved."""
        app, psim = self.app, self.app.psim
        shown = self._editing.get(key, value)
        ch, v = psim.SliderFloat(label, float(shown if key in self._editing else np.clip(value, lo, hi)), lo, hi,
                                 format=fmt, flags=flags)
        self.widgets[label] = (tuple(psim.GetItemRectMin()), tuple(psim.GetItemRectMax()))
        if ch:
            self._editing[key] = float(str(np.float32(v)))    # ImGui's float32: typed 0.4 is 0.4, not 0.40000000596
        if psim.IsItemDeactivatedAfterEdit() and key in self._editing:
            typed = self._editing.pop(key)
            app.guard(lambda: app.set_param(**{key: typed}))
        elif not psim.IsItemActive():
            self._editing.pop(key, None)

    def _view_toggles(self):
        app, psim, scene = self.app, self.app.psim, self.app.scene
        changed = False
        ch, scene.show_cmap = psim.Checkbox("colours", scene.show_cmap)        # (one row: the panel fits 800 px)
        changed |= ch
        psim.SameLine()
        ch, scene.show_boundary = psim.Checkbox("support rim", scene.show_boundary)
        changed |= ch
        psim.SameLine()
        ch, scene.show_vectors = psim.Checkbox("vectors", scene.show_vectors)
        changed |= ch
        if changed:
            scene.update_quantities()
        ch, app.gizmo.enabled = psim.Checkbox("gizmo on the handles (move and rotate)", app.gizmo.enabled)
        if ch:
            app.gizmo.sync()

    def _history(self):
        app, psim = self.app, self.app.psim
        for k, (label, fn) in enumerate((("reset", app.reset), ("undo", app.undo), ("redo", app.redo))):
            if k:
                psim.SameLine()
            if psim.Button(label):
                fn()

    def _merge(self):
        app, psim, mv = self.app, self.app.psim, self.app.merge
        psim.PushItemWidth(250)
        _, mv.paths["source"] = psim.InputText("source", mv.paths["source"])
        _, mv.paths["target"] = psim.InputText("target", mv.paths["target"])
        psim.PopItemWidth()
        if psim.Button("merge (harmonic and localized)") and not mv.busy:
            mv.run(mv.paths["source"], mv.paths["target"])
        if not mv.results:
            return
        ch, on = psim.Checkbox("show the merge", mv.shown)
        if ch:
            app.guard(mv.show, on)
        for f in FIELDS:
            psim.SameLine()
            if psim.RadioButton(f, mv.field == f) and mv.field != f:
                app.guard(mv.show, True, f)
        r = mv.results[mv.field][1]
        psim.PushTextWrapPos(psim.GetCursorPosX() + psim.GetContentRegionAvail()[0])
        psim.TextUnformatted(f"{r.field}: {r.moved_source_vertices:,}/{r.source_vertices:,} source vertices "
                             f"moved, max correction {r.max_correction:.3g}")
        psim.TextUnformatted(f"{r.output_vertices:,} vertices, seam {r.seam_mode}, "
                             f"{'watertight' if r.boundary_loops == 0 else f'{r.boundary_loops} loops'}, "
                             f"{r.solve_seconds * 1e3:.0f} ms")
        psim.PopTextWrapPos()

    def _files(self):
        app, psim = self.app, self.app.psim
        for key, label, fn in (("export", "export", app.export), ("session", "save session", app.save_session),
                               ("session", "load session", app.load_session),
                               ("screenshot", "screenshot", app.screenshot), ("load", "open mesh", app.load_mesh)):
            psim.PushItemWidth(170)
            _, app.paths[key] = psim.InputText(f"##{label}", app.paths[key])
            psim.PopItemWidth()
            psim.SameLine()
            if psim.Button(label):
                app.guard(fn, app.paths[key])


def _solved_lines(st, e):
    """The status lines after a solve (``st``: its stats) of edit ``e``."""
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
