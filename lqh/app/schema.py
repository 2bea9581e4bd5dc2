"""One schema for what the app reads from JSON: session files and ``--script`` actions.

Each value a session or a script can hold has one validator here, so a
mistyped value is refused when the file is read, in one line naming the field
(``session s.json: "offset" must be a list of 3 finite numbers, got "abc"``),
instead of failing later with a traceback deep inside a solve. The command
turns that :class:`~lqh.errors.InputError` into exit status 2.

>>> check_session({"version": 1, "mesh": "m.obj", "mesh_hash": "0" * 64, "handles": [1], "fixed": [],
...                "offset": [0, 0, 1], "rotation": None, "params": {"lam": 1e4}}, "s.json")
>>> check_session({"version": 1, "mesh": "m.obj", "mesh_hash": "0" * 64, "handles": 5, "fixed": [],
...                "offset": [0, 0, 1], "params": {}}, "s.json")
Traceback (most recent call last):
...
lqh.errors.InputError: session s.json: "handles" must be a list of vertex indices, got 5
"""
from __future__ import annotations

import json
import math

from lqh.core.energy import DISCRETIZATIONS, ENERGIES
from lqh.deform.deformer import MODES
from lqh.errors import InputError
from lqh.solvers import BACKENDS

__all__ = ["read_json", "check_session", "check_script_values", "PARAMS", "SESSION", "ACTION_ARGS", "MAX_COORDINATE"]

#: Largest magnitude of an offset, camera coordinate or drag: beyond it squares and the
#: solver's lam conversions leave float64 (an offset of 1e308 made lam inf).
MAX_COORDINATE = 1e100


class Bad(Exception):
    """A value does not fit; ``path`` names where inside the value, ``what`` the expectation."""

    def __init__(self, path, what, value):
        super().__init__(what)
        self.path, self.what, self.value = path, what, value


def _show(value):
    try:
        s = json.dumps(value)
    except (TypeError, ValueError):
        s = repr(value)
    return s if len(s) <= 60 else s[:57] + "..."


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool)


# ---------------------------------------------------------------- validators: value -> None or Bad


def number(lo=None, hi=None, lo_open=False):
    """A finite JSON number (not a boolean) in [lo, hi] (lo excluded with ``lo_open``)."""
    rng = ""
    if lo is not None:
        rng = f" {'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        rng += (" and" if rng else "") + f" <= {hi:g}"
    what = f"a finite number{rng}"

    def check(v, path=""):
        if not _is_number(v) or not math.isfinite(v):
            raise Bad(path, what, v)
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise Bad(path, what, v)
        if hi is not None and v > hi:
            raise Bad(path, what, v)
    check.what = what
    return check


def integer(lo=0, hi=None):
    what = f"an integer >= {lo}" + ("" if hi is None else f" and <= {hi}")

    def check(v, path=""):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo or (hi is not None and v > hi):
            raise Bad(path, what, v)
    check.what = what
    return check


def vector(n, bound=MAX_COORDINATE, nonzero=False):
    what = f"a list of {n} finite numbers" + (f" of magnitude <= {bound:g}" if bound else "")

    def check(v, path=""):
        if not isinstance(v, list) or len(v) != n:
            raise Bad(path, what, v)
        for k, x in enumerate(v):
            if not _is_number(x) or not math.isfinite(x) or (bound and abs(x) > bound):
                raise Bad(f"{path}[{k}]", "a finite number" + (f" of magnitude <= {bound:g}" if bound else ""), x)
        if nonzero and not any(v):
            raise Bad(path, what + ", not all zero", v)
    check.what = what
    return check


def indices():
    what = "a list of vertex indices"

    def check(v, path=""):
        if not isinstance(v, list):
            raise Bad(path, what, v)
        for k, x in enumerate(v):
            if not isinstance(x, int) or isinstance(x, bool) or x < 0:
                raise Bad(f"{path}[{k}]", "a vertex index (an integer >= 0)", x)
    check.what = what
    return check


def boolean():
    def check(v, path=""):
        if not isinstance(v, bool):
            raise Bad(path, "true or false", v)
    check.what = "true or false"
    return check


def choice(*values):
    what = "one of " + ", ".join(json.dumps(x) for x in values)

    def check(v, path=""):
        if isinstance(v, bool) and not any(isinstance(x, bool) for x in values) or v not in values:
            raise Bad(path, what, v)
    check.what = what
    return check


def text(nonempty=True, hexdigits=None):
    what = "a text string" + (f" of {hexdigits} hexadecimal digits" if hexdigits else "")

    def check(v, path=""):
        if not isinstance(v, str) or (nonempty and not v):
            raise Bad(path, what, v)
        if hexdigits and (len(v) != hexdigits or any(c not in "0123456789abcdef" for c in v.lower())):
            raise Bad(path, what, v)
    check.what = what
    return check


def optional(check_value):
    def check(v, path=""):
        if v is not None:
            check_value(v, path)
    check.what = f"null or {check_value.what}"
    return check


def rotation():
    """Nine numbers, a row-major 3x3 rotation matrix (orthonormal, determinant +1, to 1e-6)."""
    what = "null or 9 numbers forming a 3x3 rotation matrix (row-major)"
    nine = vector(9, bound=None)

    def check(v, path=""):
        if v is None:
            return
        try:
            nine(v, path)
        except Bad as exc:
            raise Bad(exc.path, what if exc.path == path else exc.what, exc.value) from None
        R = [v[0:3], v[3:6], v[6:9]]
        for i in range(3):
            for j in range(3):
                dot = sum(R[i][k] * R[j][k] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                    raise Bad(path, what + " (it is not orthonormal)", v)
        det = (R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1]) - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0])
               + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0]))
        if det < 0:
            raise Bad(path, what + " (it is a reflection)", v)
    check.what = what
    return check


def record(fields, required=(), extra=False, what="an object"):
    """A JSON object whose keys are in ``fields`` (name -> validator), with the ``required`` ones."""
    def check(v, path=""):
        if not isinstance(v, dict):
            raise Bad(path, what, v)
        for key in required:
            if key not in v:
                raise Bad(path, f"{what} with a {json.dumps(key)} entry", v)
        for key, val in v.items():
            sub = f"{path}.{key}" if path else key
            if key not in fields:
                if extra:
                    continue
                raise Bad(sub, "not a known entry (known: " + ", ".join(fields) + ")", val)
            fields[key](val, sub)
    check.what = what
    return check


def any_of(*alternatives, what):
    def check(v, path=""):
        errors = []
        for alt in alternatives:
            try:
                alt(v, path)
                return
            except Bad as exc:
                errors.append(exc)
        deepest = max(errors, key=lambda e: len(e.path))       # the alternative that got furthest
        if deepest.path != path:
            raise deepest
        raise Bad(path, what, v)
    check.what = what
    return check


# ---------------------------------------------------------------- the app's values

_MODES, _ENERGIES, _DISCRETIZATIONS, _SOLVERS = MODES, ENERGIES, DISCRETIZATIONS, BACKENDS

#: The solve parameters, as a session stores them and a script's ``set`` changes them.
PARAMS = {
    "lam": number(0, 1e300, lo_open=True),
    "radius": number(0, 1e6, lo_open=True),
    "use_radius": boolean(),
    "mode": choice(*_MODES),
    "energy": choice(*_ENERGIES),
    "discretization": choice(*_DISCRETIZATIONS),
    "solver": choice(*_SOLVERS),
    "brush": number(0, 1e6),
}

#: A session file (lqh.app.session.Session.to_json).
SESSION = record({
    "version": integer(1, 1),
    "mesh": text(),
    "mesh_hash": text(hexdigits=64),
    "handles": indices(),
    "fixed": indices(),
    "offset": vector(3),
    "rotation": rotation(),
    "params": record(PARAMS, extra=True, what="an object of solve parameters"),
}, required=("version", "mesh", "mesh_hash", "handles", "fixed", "offset", "params"), extra=True,
    what="a session object")

_XY = vector(2)
_VERTEX = record({"vertex": integer(0)}, required=("vertex",), what='{"vertex": i}')
_STEPS = integer(1, 100000)
_TRUE = choice(True)

#: The argument of each script action (lqh.app.script.ACTIONS describes them).
ACTION_ARGS = {
    "load": text(), "load_session": text(), "screenshot": text(), "export": text(), "save_session": text(),
    "camera": record({"eye": vector(3), "target": vector(3)},
                     required=("eye", "target"), what='{"eye": [x, y, z], "target": [x, y, z]}'),
    "ctrl_click": any_of(_XY, _VERTEX, what='[x, y] or {"vertex": i}'),
    "alt_click": any_of(_XY, _VERTEX, what='[x, y] or {"vertex": i}'),
    "select": indices(), "fix": indices(),
    "drag": any_of(record({"from": _XY, "to": _XY, "steps": _STEPS}, required=("from", "to")),
                   record({"vertex": integer(0), "by": _XY, "steps": _STEPS}, required=("vertex", "by")),
                   what='{"from": [x, y], "to": [x, y], "steps": n} or {"vertex": i, "by": [dx, dy], "steps": n}'),
    "set": record(PARAMS, what="an object of solve parameters"),
    "wait": choice("solve", "ready"),
    "type": record({"widget": choice("lambda", "radius", "brush"), "text": text(),
                    "end": choice("enter", "escape", "away")}, required=("widget", "text"),
                   what='{"widget": "lambda"|"radius"|"brush", "text": "...", "end": "enter"|"escape"|"away"}'),
    "undo": _TRUE, "redo": _TRUE, "reset": _TRUE, "restore": _TRUE, "report": _TRUE,
    "project": integer(0),
    "pause": number(0, 3600),
    "merge": record({"source": text(), "target": text()}, required=("source", "target")),
    "merge_view": choice("harmonic", "localized", False),
    "gizmo": record({"translate": vector(3), "rotate": vector(4)}, what='{"translate": [...], "rotate": [...]}'),
}


def _line(where, path, exc):
    """``WHERE: "FIELD" must be WHAT, got VALUE``."""
    field = f'"{exc.path}"' if exc.path else "the value"
    return f"{where}: {field} must be {exc.what}, got {_show(exc.value)}"


def read_json(path, what):
    """The parsed JSON of the file at ``path``; ``what`` names the file in the one-line error
    (``script not found: a.json``, ``session file s.json is not valid JSON: ...``)."""
    try:
        with open(path, "rb") as fh:
            return json.loads(fh.read().decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"{what} not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{what} {path} is not valid JSON: {exc}") from None


def check_session(data, where="session"):
    """Raise InputError (one line naming the field) unless ``data`` fits :data:`SESSION`.

    Vertex indices are checked against the mesh when the session is applied.
    """
    try:
        SESSION(data, "")
    except Bad as exc:
        raise InputError(_line(f"session {where}", exc.path, exc)) from None


def check_script_values(actions, where="script", n_vertices=None):
    """Raise InputError (one line naming the step and the field) unless every action's argument
    fits :data:`ACTION_ARGS`; vertex indices must also be below ``n_vertices`` when it is given."""
    if not isinstance(actions, list):
        raise InputError(f"{where} must be a JSON list of actions, got {_show(actions)}")
    for k, act in enumerate(actions, 1):
        if not isinstance(act, dict) or len(act) != 1:
            raise InputError(f"{where} step {k}: each action is an object with one key, got {_show(act)}")
        (kind, arg), = act.items()
        check = ACTION_ARGS.get(kind)
        if check is None:
            continue                                    # an unknown action is the caller's to name
        try:
            check(arg, "")
        except Bad as exc:
            raise InputError(_line(f"{where} step {k} ({kind})", exc.path, exc)) from None
        if n_vertices is not None:
            for v in _vertex_ids(kind, arg):
                if v >= n_vertices:
                    raise InputError(f"{where} step {k} ({kind}): vertex {v} is out of range "
                                     f"(the mesh has {n_vertices} vertices)")
    return actions


def _vertex_ids(kind, arg):
    if kind in ("select", "fix"):
        return list(arg)
    if kind == "project":
        return [arg]
    if isinstance(arg, dict) and "vertex" in arg:
        return [arg["vertex"]]
    return []
