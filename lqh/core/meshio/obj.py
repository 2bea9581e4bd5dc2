"""Wavefront OBJ: ``v`` and ``f`` lines (``i``, ``i/j``, ``i/j/k``, ``i//k``, negative relative indices).

:func:`read` tries :func:`fast`, a few C-speed passes for the common layout, and
falls back to the general token reader, which also explains every error.
"""
from __future__ import annotations

import re
import warnings

import numpy as np

from lqh.errors import MeshError, MeshWarning
from lqh.core.meshio.text import (
    BOM, CHUNK, FLOAT_CHARS, INT_CHARS, Text, Where, bad_number, fan, find_bad_token, fromstring,
    join_lines, line_table, looks_binary, show, skeleton, whitespace,
)



def _first_of_slashed(text: bytes, ntok: int):
    """The first number of every ``a/b/c`` token of ``text``; None unless exactly ``ntok``."""
    buf = np.frombuffer(text, dtype=np.uint8)
    ws = whitespace(buf)
    sep = ws | (buf == 47)
    ns = np.flatnonzero(~sep[1:] & sep[:-1]) + 1  # starts of numbers
    if len(buf) and not sep[0]:
        ns = np.concatenate(([0], ns))
    keep = ws[np.maximum(ns - 1, 0)] | (ns == 0)  # numbers that start a token
    if int(keep.sum()) != ntok:
        return None
    nums = fromstring(text.replace(b"/", b" "), np.int64, len(ns))
    return None if nums is None else nums[keep]


_BLANK_V = bytes.maketrans(b"v", b" ")
_BLANK_F = bytes.maketrans(b"f/", b"  ")


def fast(data: bytes, where: Where):
    """The common OBJ layout, with a few C-speed passes; None means: use the general reader."""
    if b"\\" in data:
        return None
    ls, le = line_table(data)
    if len(ls) == 0:
        return None
    a = np.frombuffer(data, dtype=np.uint8)
    c0 = a[ls]
    nxt = ls + 1
    c1 = np.where(nxt < len(a), a[np.minimum(nxt, len(a) - 1)], 10)
    lead = np.flatnonzero((c0 == 32) | (c0 == 9))
    if len(lead) > 1000 or any(data[ls[i]:le[i]].strip() for i in lead.tolist()):
        return None
    sep1 = (c1 == 32) | (c1 == 9) | (c1 == 10) | (c1 == 13) | (c1 == 35) | (c1 == 11) | (c1 == 12)
    vi = np.flatnonzero((c0 == ord("v")) & sep1)
    fi = np.flatnonzero((c0 == ord("f")) & sep1)
    if len(vi) == 0 or len(fi) == 0:
        return None
    nv, nf = len(vi), len(fi)

    vblock = join_lines(data, ls, le, vi)
    skel = skeleton(vblock, nv, FLOAT_CHARS)
    if skel is None or skel.split() != [b"v"]:
        return None
    nt = len(data[ls[vi[0]]:le[vi[0]]].split()) - 1
    if nt < 3:
        return None
    vals = fromstring(vblock.translate(_BLANK_V), np.float64, nv * nt)
    if vals is None:
        return None
    V = vals.reshape(nv, nt)[:, :3]

    fblock = join_lines(data, ls, le, fi)
    skel = skeleton(fblock, nf, INT_CHARS)
    if skel is None:
        return None
    st = skel.split()
    nt = len(data[ls[fi[0]]:le[fi[0]]].split()) - 1
    if st[:1] != [b"f"] or nt < 3:
        return None
    rest = set(st[1:])
    if not rest:
        per = 1
    elif rest == {b"/"} and len(st) - 1 == nt:
        per = 2
    elif rest == {b"//"} and len(st) - 1 == nt:
        dbl = fblock.count(b"//")
        per = 3 if dbl == 0 else 2 if dbl == nf * nt else 0
        if not per:
            return None
    else:
        return None
    idx = fromstring(fblock.translate(_BLANK_F), np.int64, nf * nt * per)
    if idx is None:
        return None
    idx = idx.reshape(nf, nt, per)[:, :, 0]
    if idx.min() <= 0 or idx.max() > nv:
        return None  # relative indices or errors: the general reader explains
    where.vertex_lines = vi + 1
    where.face_lines = fi + 1
    if nt == 3:
        return V, idx - 1
    F, src = fan((idx - 1).ravel(), np.full(nf, nt), where, lambda j: f"line {fi[j] + 1}")
    where.face_src = src
    return V, F


#: OBJ statements that carry no triangle geometry: read_mesh ignores them without a word.
KNOWN_KEYWORDS = frozenset(
    b"vt vn vp g o s usemtl mtllib l p cstype deg bmat step curv curv2 surf parm trim hole scrv sp end "
    b"con mg bevel c_interp d_interp lod maplib usemap shadow_obj trace_obj ctech stech call csh".split())


def _looks_like_data(tok: bytes) -> bool:
    """A first token that is a vertex or face keyword in disguise (BOM, no-break space, upper case) or a number."""
    core = bytes(b for b in tok if 33 <= b < 127).lower()
    if core in (b"v", b"f", b"vt", b"vn", b"vp"):
        return True
    try:
        float(tok)
    except ValueError:
        return False
    return True


def check_keywords(data: bytes, where: Where, warn: bool = True) -> None:
    """Refuse lines that look like data but are not ``v``/``f`` lines; warn about unknown keywords.

    A line is never dropped silently: ``V 1 2 3``, a vertex line behind a
    byte-order mark or a no-break space, or a line of bare numbers is an
    error naming its line; an unknown keyword (not in :data:`KNOWN_KEYWORDS`)
    is a :class:`~lqh.errors.MeshWarning` with its count and first line.
    """
    ls, le = line_table(data)
    if len(ls) == 0:
        return
    a = np.frombuffer(data, dtype=np.uint8)
    at = lambda pos: np.where(pos < len(a), a[np.minimum(pos, len(a) - 1)], 10)  # noqa: E731
    c0, c1, c2 = a[ls], at(ls + 1), at(ls + 2)
    sep = lambda c: (c == 32) | ((c >= 9) & (c <= 13)) | (c == 35)  # noqa: E731
    known = (c0 == 35) | (c0 == 10) | (c0 == 13) | (ls == le)
    known |= ((c0 == ord("v")) | (c0 == ord("f"))) & sep(c1)
    known |= (c0 == ord("v")) & ((c1 == ord("t")) | (c1 == ord("n")) | (c1 == ord("p"))) & sep(c2)
    rest = np.flatnonzero(~known)
    unknown: dict[bytes, list] = {}
    for i in rest.tolist():
        text = data[ls[i]:le[i]]
        if i > 0 and data[ls[i - 1]:le[i - 1]].rstrip().endswith(b"\\"):
            continue                                   # the continuation of the line above
        toks = text.split(b"#", 1)[0].split()
        if not toks:
            continue                                   # blank, or a comment after spaces
        tok = toks[0]
        if tok in KNOWN_KEYWORDS or tok in (b"v", b"f"):
            continue
        if _looks_like_data(tok):
            shown = tok.decode("utf-8", "replace")
            odd = "".join(ch for ch in shown if not (33 <= ord(ch) < 127))
            why = (f"starts with {', '.join(f'U+{ord(ch):04X}' for ch in dict.fromkeys(odd))} before its keyword"
                   if odd else "is not an OBJ statement (OBJ keywords are lower case: 'v', 'f')")
            raise where.err(f"line {i + 1}: {show(text.strip())} looks like data but {why}; "
                            "fix the line (it would be skipped and shift every vertex index after it)")
        entry = unknown.setdefault(tok, [0, i + 1])
        entry[0] += 1
    if unknown and warn:
        parts = [f"{show(k)} ({n} line{'s' if n > 1 else ''}, first on line {first})"
                 for k, (n, first) in sorted(unknown.items(), key=lambda kv: kv[1][1])[:5]]
        more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
        warnings.warn(MeshWarning(f"{where.name or 'OBJ'}: ignored lines with unknown keywords: "
                                  f"{', '.join(parts)}{more}"), stacklevel=2)


def read(data: bytes, where: Where):
    if looks_binary(data):
        raise where.err("the file looks like binary data, not a text OBJ file")
    if data.startswith(BOM):
        data = data[len(BOM):]                         # a UTF-8 byte-order mark is not part of the first line
    try:
        V, F = _read_lines(data, where)
    except MeshError:
        if re.search(rb"(?:^|\n)v[ \t]", data):
            check_keywords(data, where, warn=False)    # a disguised line is the cause: say so instead
        raise
    check_keywords(data, where)
    return V, F


def _read_lines(data: bytes, where: Where):
    fast_ = fast(data, where)
    if fast_ is not None:
        return fast_
    if b"\\" in data:  # line continuations
        data = re.sub(rb"\\[ \t]*\r?\n", b" ", data)
    t = Text(data, comment=b"#")
    vl = t.lines_with_first(b"v")
    fl = t.lines_with_first(b"f")
    if len(vl) == 0:
        raise where.err("no vertices (no 'v' lines)")
    if len(fl) == 0:
        raise where.err("no faces (no 'f' lines)")
    where.vertex_lines = vl + 1
    where.face_lines = fl + 1
    nv = len(vl)

    vc = t.count[vl] - 1
    short = vc < 3
    if short.any():
        i = int(np.argmax(short))
        raise where.err(f"line {vl[i] + 1}: a vertex needs 3 coordinates, got {int(vc[i])}")
    t.blank_first(vl)
    vals = fromstring(t.lines_bytes(vl), np.float64, int(vc.sum()))
    if vals is None:
        find_bad_token(t, vl, 0, False, where, "vertex coordinate")
    if (vc == 3).all():
        V = vals.reshape(nv, 3)
    else:
        V = vals[(np.cumsum(vc) - vc)[:, None] + np.arange(3)]

    fc = t.count[fl] - 1
    short = fc < 3
    if short.any():
        i = int(np.argmax(short))
        raise where.err(f"line {fl[i] + 1}: a face needs at least 3 vertices, got {int(fc[i])}")
    t.blank_first(fl)
    text = t.lines_bytes(fl)
    if b"/" in text:
        idx = _first_of_slashed(text, int(fc.sum()))
    else:
        idx = fromstring(text, np.int64, int(fc.sum()))
    if idx is None:
        for i in fl:
            for tok in t.line_tokens(int(i)):
                head = tok.split(b"/")[0]
                if not head:
                    raise where.err(f"line {int(i) + 1}: face corner {show(tok)} has no vertex index")
                try:
                    int(head)
                except ValueError:
                    raise where.err(f"line {int(i) + 1}: face vertex index {bad_number(head, True)}") from None
        raise where.err("cannot parse the faces")  # pragma: no cover - defensive

    # resolve 1-based and negative (relative) indices
    tok_face = np.repeat(np.arange(len(fl)), fc)
    zero = idx == 0
    if zero.any():
        j = int(tok_face[np.argmax(zero)])
        raise where.err(f"line {fl[j] + 1}: vertex index 0 is invalid (OBJ indices start at 1)")
    res = idx - 1
    neg = idx < 0
    if neg.any():
        before = np.searchsorted(vl, fl)  # vertices defined before each face line
        res[neg] = before[tok_face[neg]] + idx[neg]
        bad = neg & (res < 0)
        if bad.any():
            k = int(np.argmax(bad))
            j = int(tok_face[k])
            raise where.err(f"line {fl[j] + 1}: relative vertex index {int(idx[k])} points before the first "
                            f"vertex (only {int(before[j])} vertices are defined above this line)")
    over = res >= nv
    if over.any():
        k = int(np.argmax(over))
        j = int(tok_face[k])
        raise where.err(f"line {fl[j] + 1}: vertex index {int(idx[k])} is out of range "
                        f"(the file has {nv} vertices; OBJ indices are 1-based)")
    F, src = fan(res, fc, where, lambda j: f"line {fl[j] + 1}")
    where.face_src = src
    return V, F



def chunks(V, F):
    yield f"# lqh mesh: {len(V)} vertices, {len(F)} faces\n".encode()
    for s in range(0, len(V), CHUNK):
        b = V[s:s + CHUNK]
        yield (("v %.17g %.17g %.17g\n" * len(b)) % tuple(b.ravel().tolist())).encode()
    for s in range(0, len(F), CHUNK):
        b = F[s:s + CHUNK] + 1
        yield (("f %d %d %d\n" * len(b)) % tuple(b.ravel().tolist())).encode()
