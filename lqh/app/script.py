"""Scripted runs of the app (``--headless --script ACTIONS.json``, and the tests): the actions a script
may take (:data:`ACTIONS`), their check before anything runs (:func:`check_script`), and
:class:`ScriptRunner`, which takes each through the same code paths as a user, with synthetic
ImGui mouse and key events where a user would click, drag or type.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np

from lqh.app.merge_view import FIELDS
from lqh.app.schema import check_script_values
from lqh.app.session import Params
from lqh.errors import InputError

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
            'synthetic Ctrl+drag (from a vertex: one visible at its pixel, as for clicks on a vertex)',
    "set": '{"lam": v} or {"radius": v, "mode": ..., "energy": ..., "discretization": ..., "solver": ..., '
           '"use_radius": bool, "brush": v}',
    "wait": '"solve": wait until the newest solve is applied; "ready": until the solver is set up',
    "undo": "true", "redo": "true", "reset": "true",
    "screenshot": "path.png", "export": "path.obj|ply|off|stl", "save_session": "path.json",
    "project": "vertex id: print its pixel position and whether it is visible there, as JSON (for writing scripts)",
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


# ---------------------------------------------------------------------------
# Checking a script
# ---------------------------------------------------------------------------
def _is_xy(a):
    return isinstance(a, list) and len(a) == 2 and all(isinstance(x, (int, float)) and np.isfinite(x) for x in a)


def _is_vertex(v, n):
    return isinstance(v, int) and 0 <= v < n


def _click_ok(arg, n):
    return _is_xy(arg) or (isinstance(arg, dict) and set(arg) == {"vertex"} and _is_vertex(arg["vertex"], n))


def _drag_ok(arg, n):
    return isinstance(arg, dict) and isinstance(arg.get("steps", 10), int) and arg.get("steps", 10) >= 1 and (
        (_is_xy(arg.get("from")) and _is_xy(arg.get("to"))) or
        (_is_vertex(arg.get("vertex"), n) and _is_xy(arg.get("by"))))


def _type_ok(arg, n):
    return (isinstance(arg, dict) and arg.get("widget") in _TYPED_WIDGETS and isinstance(arg.get("text"), str)
            and arg.get("end", "enter") in ("enter", "escape", "away") and set(arg) <= {"widget", "text", "end"})


def _gizmo_ok(arg, n):
    return (isinstance(arg, dict) and arg and set(arg) <= {"translate", "rotate"}
            and ("translate" not in arg or (isinstance(arg["translate"], list) and len(arg["translate"]) == 3))
            and ("rotate" not in arg or (isinstance(arg["rotate"], list) and len(arg["rotate"]) == 4)))


def _path_ok(arg, n):
    return isinstance(arg, str) and arg != ""


#: Whether each action's argument has the right shape: callable(arg, number of vertices) -> bool
#: (an action not named here takes any argument).
_ARGUMENT_OK = {
    "ctrl_click": _click_ok, "alt_click": _click_ok, "drag": _drag_ok, "type": _type_ok, "gizmo": _gizmo_ok,
    "camera": lambda arg, n: isinstance(arg, dict) and all(isinstance(arg.get(x), list) and len(arg[x]) == 3
                                                          for x in ("eye", "target")),
    "select": lambda arg, n: isinstance(arg, list) and all(_is_vertex(x, n) for x in arg),
    "fix": lambda arg, n: isinstance(arg, list) and all(_is_vertex(x, n) for x in arg),
    "set": lambda arg, n: isinstance(arg, dict) and arg and all(x in Params.__dataclass_fields__ for x in arg),
    "wait": lambda arg, n: arg in ("solve", "ready"),
    "load": _path_ok, "load_session": _path_ok, "screenshot": _path_ok, "export": _path_ok, "save_session": _path_ok,
    "project": _is_vertex,
    "pause": lambda arg, n: isinstance(arg, (int, float)) and 0 <= arg <= 3600,
    "merge": lambda arg, n: (isinstance(arg, dict) and set(arg) == {"source", "target"}
                             and all(isinstance(v, str) for v in arg.values())),
    "merge_view": lambda arg, n: arg in (*FIELDS, False),
}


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
        ok = _ARGUMENT_OK.get(kind, lambda arg, n: True)
        if not ok(arg, n_vertices):
            raise InputError(f"{where} step {k}: bad argument for {kind!r}: {json.dumps(arg)[:80]} "
                             f"(expected {ACTIONS[kind]})")
    return check_script_values(actions, where, n_vertices)      # every value's type, in lqh.app.schema


def _rss_mb():
    """Resident memory of this process now (Linux), in MB; None elsewhere."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError, IndexError):
        return None


# ---------------------------------------------------------------------------
# Running one
# ---------------------------------------------------------------------------
class ScriptRunner:
    """Runs checked actions on an app (:class:`lqh.app.viewer.App`), one :meth:`run` call an action."""

    def __init__(self, app):
        self.app = app

    def run(self, act):
        (kind, arg), = act.items()
        action = getattr(self, "_" + kind, None) if kind in ACTIONS else None
        if action is not None:
            action(arg)

    # -- synthetic input -------------------------------------------------
    def events(self, mod, xy_from, xy_to=None, steps=1):
        """A click at ``xy_from`` with modifier ``mod`` held, or a drag from there to ``xy_to`` in ``steps``."""
        app = self.app
        io = app.psim.GetIO()
        io.AddKeyEvent(mod, True)
        io.AddMousePosEvent(float(xy_from[0]), float(xy_from[1]))
        app.tick()
        io.AddMouseButtonEvent(0, True)
        app.tick()
        if xy_to is not None:
            for k in range(1, steps + 1):
                t = k / steps
                io.AddMousePosEvent(float(xy_from[0] + t * (xy_to[0] - xy_from[0])),
                                    float(xy_from[1] + t * (xy_to[1] - xy_from[1])))
                app.tick()
        io.AddMouseButtonEvent(0, False)
        app.tick()
        io.AddKeyEvent(mod, False)
        app.tick()

    def key(self, key, mod=None):
        io = self.app.psim.GetIO()
        if mod is not None:
            io.AddKeyEvent(mod, True)
        io.AddKeyEvent(key, True)
        self.app.tick()
        io.AddKeyEvent(key, False)
        if mod is not None:
            io.AddKeyEvent(mod, False)
        self.app.tick()

    def vertex(self, v):
        """The shown position of vertex ``v``."""
        V = self.app.scene.V
        if not 0 <= v < len(V):
            raise InputError(f"vertex {v} is out of range (the mesh has {len(V)} vertices)")
        return V[v]

    def _pixel(self, v):
        return self.app.scene.project(self.vertex(v))

    def _check_visible(self, v, xy):
        """A click on vertex ``v``, or a drag from it, presses where a user would: at its pixel, which
        must show it (else the press acts on whatever vertex is drawn there)."""
        self.app.tick()
        got = self.app.mouse.vertex_at(xy)
        if got != v:
            found = "nothing" if got is None else f"vertex {got}"
            raise InputError(f"vertex {v} is not visible at its pixel ({xy[0]:.0f}, {xy[1]:.0f}): a press there "
                             f"finds {found}; turn the camera (the 'camera' action) or drag a visible vertex")

    # -- the actions (one method each, named after it) ---------------------
    def _load(self, arg):
        self.app.load_mesh(arg, wait=True)
        if self.app.notice.startswith("could not"):
            raise InputError(self.app.notice)

    def _load_session(self, arg):
        self.app.load_session(arg)

    def _camera(self, arg):
        self.app.ps.look_at(tuple(map(float, arg["eye"])), tuple(map(float, arg["target"])))
        self.app.tick()

    def _click(self, arg, mod):
        if isinstance(arg, dict):
            xy = self._pixel(arg["vertex"])
            self._check_visible(arg["vertex"], xy)
        else:
            xy = arg
        self.events(mod, xy)

    def _ctrl_click(self, arg):
        self._click(arg, self.app.psim.ImGuiMod_Ctrl)

    def _alt_click(self, arg):
        self._click(arg, self.app.psim.ImGuiMod_Alt)

    def _select(self, arg):
        self.app.session.set_handles(arg)
        self.app.submit(canonical=True)

    def _fix(self, arg):
        self.app.session.set_fixed(arg)
        self.app.submit(canonical=True)

    def _drag(self, arg):
        if "vertex" in arg:
            a = self._pixel(arg["vertex"])
            self._check_visible(arg["vertex"], a)
            b = [a[0] + arg["by"][0], a[1] + arg["by"][1]]
        else:
            a, b = arg["from"], arg["to"]
        self.events(self.app.psim.ImGuiMod_Ctrl, a, b, int(arg.get("steps", 10)))

    def _set(self, arg):
        self.app.set_param(**arg)

    def _type(self, arg):
        """Type into a panel slider as a user does: Ctrl+click it, Ctrl+A, the characters, then the end."""
        app, psim = self.app, self.app.psim
        widget, end = arg["widget"], arg.get("end", "enter")
        io = psim.GetIO()
        app.tick()
        widgets = app.panel.widgets
        if widget not in widgets:
            raise InputError(f"no panel slider {widget!r} on screen (known: {', '.join(widgets)})")
        (x0, y0), (x1, y1) = widgets[widget]
        self.events(psim.ImGuiMod_Ctrl, ((x0 + x1) / 2, (y0 + y1) / 2))
        self.key(psim.ImGuiKey_A, psim.ImGuiMod_Ctrl)
        for ch in arg["text"]:
            io.AddInputCharacter(ord(ch))
            app.tick()
        if end == "enter":
            self.key(psim.ImGuiKey_Enter)
        elif end == "escape":
            self.key(psim.ImGuiKey_Escape)
        else:                                              # a click on the panel's empty space below
            io.AddMousePosEvent(float(x0), float(y1 + 4 * psim.GetTextLineHeightWithSpacing()))
            app.tick()
            io.AddMouseButtonEvent(0, True)
            app.tick()
            io.AddMouseButtonEvent(0, False)
            app.tick()

    def _wait(self, arg):
        app = self.app
        app.wait_solve()
        while arg == "ready" and app.worker.setting_up:
            time.sleep(0.01)
            app.tick()

    def _undo(self, arg):
        self.app.undo()

    def _redo(self, arg):
        self.app.redo()

    def _reset(self, arg):
        self.app.reset()

    def _screenshot(self, arg):
        self.app.tick()
        self.app.screenshot(arg)

    def _export(self, arg):
        self.app.export(arg)

    def _save_session(self, arg):
        self.app.save_session(arg)

    def _restore(self, arg):
        app = self.app
        if app.autosave is None or not app.autosave.offer:
            raise InputError("there is no crashed session to restore")
        app.restore()

    def _pause(self, arg):
        t_end = time.perf_counter() + float(arg)
        while time.perf_counter() < t_end:
            self.app.tick()
            time.sleep(0.01)

    def _merge(self, arg):
        app = self.app
        app.merge.run(arg["source"], arg["target"], wait=True)
        if app.notice.startswith("merge failed"):
            raise InputError(app.notice)
        app.tick()

    def _merge_view(self, arg):
        self.app.merge.show(arg is not False, None if arg is False else arg)
        self.app.tick()

    def _gizmo(self, arg):
        from lqh.deform.deformer import rotation_matrix
        app, gizmo = self.app, self.app.gizmo
        gizmo.enabled = True
        gizmo.sync()
        if gizmo.widget is None:
            raise InputError("the gizmo needs handles: select some first")
        G = np.asarray(gizmo.widget.get_transform(), dtype=float).copy()
        if "rotate" in arg:
            r = arg["rotate"]
            G[:3, :3] = rotation_matrix(r[:3], np.deg2rad(r[3])) @ G[:3, :3]
        if "translate" in arg:
            G[:3, 3] += np.asarray(arg["translate"], dtype=float)
        gizmo.widget.set_transform(G)
        app.tick()                                  # the poll sees the moved gizmo
        app.tick()                                  # and, with the mouse up, ends the move

    def _report(self, arg):
        app, ps, e = self.app, self.app.ps, self.app.session.edit
        merge, merge_view = app.merge.report()
        print(json.dumps({"event": "report", "camera": json.loads(ps.get_view_as_json()),
                          "handles": list(e.handles), "fixed": list(e.fixed), "offset": list(e.offset),
                          "window": list(ps.get_window_size()), "stats": app.stats,
                          "params": dict(app.session.params.__dict__), "rss_mb": _rss_mb(),
                          "warning": app.warning, "notice": app.notice, "status": app.panel.status_lines(),
                          "hint": app.panel.hint(), "panel_rows": app.panel.rows, "undo": app.session.can_undo,
                          "lam_range": list(app.panel.lam_range()), "paths": app.paths,
                          "merge": merge, "merge_view": merge_view}), flush=True)

    def _project(self, arg):
        xy = self._pixel(int(arg))
        self.app.tick()
        print(json.dumps({"event": "project", "vertex": int(arg), "pixel": xy,
                          "visible": self.app.mouse.vertex_at(xy) == int(arg)}), flush=True)
