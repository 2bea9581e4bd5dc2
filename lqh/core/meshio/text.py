"""Shared machinery of the mesh readers: error locations and vectorized text parsing.

:class:`Where` names the file, line, vertex or face in a one-line
:class:`~lqh.errors.MeshError`. :class:`Text` splits a text file into lines and
whitespace-separated tokens with a few numpy passes, and :func:`fromstring`
parses a block of numbers at C speed, so that the readers never loop over
lines in Python except to explain an error.
"""
from __future__ import annotations

import warnings

import numpy as np

from lqh.errors import MeshError

#: Rows per chunk when a writer formats text.
CHUNK = 1 << 16

#: The UTF-8 byte-order mark some editors put before the first line of a text file.
BOM = b"\xef\xbb\xbf"


def num(x) -> str:
    """A number as in the data: integers without '.0'."""
    x = float(x) if not isinstance(x, (int, np.integer)) else int(x)
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return repr(x) if isinstance(x, float) else str(x)


def show(tok, limit: int = 40) -> str:
    s = tok.decode("utf-8", "replace") if isinstance(tok, (bytes, bytearray)) else str(tok)
    if len(s) > limit:
        s = s[:limit] + "..."
    return repr(s)


class Where:
    """Names the file, the vertices and the faces in error messages."""

    def __init__(self, name: str | None = None):
        self.name = name
        self.vertex_lines: np.ndarray | None = None  # 1-based line of vertex i
        self.face_lines: np.ndarray | None = None  # 1-based line of source face j
        self.face_src: np.ndarray | None = None  # source face of triangle t

    def err(self, msg: str) -> MeshError:
        return MeshError(f"{self.name}: {msg}" if self.name else msg)

    def vertex(self, i: int) -> str:
        s = f"vertex {i}"
        if self.vertex_lines is not None and 0 <= i < len(self.vertex_lines):
            s += f" (line {self.vertex_lines[i]})"
        return s

    def face(self, t: int) -> str:
        s = f"face {t}"
        src = t
        split = False
        if self.face_src is not None:
            src = int(self.face_src[t])
            fs = self.face_src
            split = (t > 0 and fs[t - 1] == src) or (t + 1 < len(fs) and fs[t + 1] == src)
        if self.face_lines is not None and 0 <= src < len(self.face_lines):
            line = int(self.face_lines[src])
            s += f" (from the polygon on line {line})" if split else f" (line {line})"
        elif split:
            s += f" (from polygon {src} of the file)"
        return s




_WS = np.zeros(256, dtype=bool)
_WS[[9, 10, 11, 12, 13, 32]] = True


def whitespace(a: np.ndarray) -> np.ndarray:
    """Mask of the ASCII whitespace bytes (space, \\t, \\n, \\v, \\f, \\r) of ``a``."""
    ws = a == 32
    ws |= (a >= 9) & (a <= 13)
    return ws


def looks_binary(data: bytes) -> bool:
    """True if the start of the file is not text (NUL bytes or control characters)."""
    head = data[:8192]
    if b"\0" in head:
        return True
    a = np.frombuffer(head, dtype=np.uint8)
    ctrl = np.count_nonzero((a < 32) & ~_WS[a]) + np.count_nonzero(a == 127)
    return ctrl > max(2, len(a) // 100)


def _blank_ranges(a: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> None:
    """Overwrite the disjoint byte ranges [starts, ends) of ``a`` with spaces."""
    if len(starts) == 0:
        return
    lens = ends - starts
    total = int(lens.sum())
    if total < len(a) // 16:  # few bytes: index them directly
        if (lens == lens[0]).all():
            pos = (starts[:, None] + np.arange(int(lens[0]))).ravel()
        else:
            pos = np.repeat(starts, lens) + (np.arange(total) - np.repeat(np.cumsum(lens) - lens, lens))
        a[pos] = 32
        return
    d = np.zeros(len(a) + 1, dtype=np.int8)
    d[starts] += 1
    d[ends] -= 1
    a[np.cumsum(d[:-1], dtype=np.int8) > 0] = 32


def fromstring(buf: bytes, dtype, expected: int):
    """Parse whitespace-separated numbers; None unless exactly ``expected`` parse cleanly."""
    if expected == 0:
        return np.zeros(0, dtype=dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            out = np.fromstring(buf, dtype=dtype, sep=" ")
        except (ValueError, DeprecationWarning, RuntimeWarning):
            return None
    return out if out.size == expected else None


class Text:
    """A text file split into lines and whitespace-separated tokens, with numpy."""

    def __init__(self, data: bytes, comment: bytes | None = None):
        self.data = data
        a = np.frombuffer(data, dtype=np.uint8).copy()
        nl = np.flatnonzero(a == 10)
        self.nl = nl
        self.starts = np.concatenate(([0], nl + 1))
        self.ends = np.concatenate((nl, [len(a)]))
        self.nlines = len(self.starts)
        if comment is not None:
            c = np.flatnonzero(a == ord(comment))
            if len(c):
                cl = np.searchsorted(nl, c)
                first = np.concatenate(([True], cl[1:] != cl[:-1]))
                _blank_ranges(a, c[first], self.ends[cl[first]])
        self.a = a
        ws = whitespace(a)
        st = ~ws
        st[1:] &= ws[:-1]
        en = ~ws
        en[:-1] &= ws[1:]
        del ws
        self.tok = np.flatnonzero(st)
        del st
        self.tok_end = np.flatnonzero(en) + 1
        del en
        fi = np.searchsorted(self.tok, self.starts)  # first token at or after each line start
        self.count = np.diff(np.append(fi, len(self.tok)))
        self.first_tok = np.where(self.count > 0, fi, -1)

    def tok_line(self, k: int) -> int:
        """0-based line of token ``k``."""
        return int(np.searchsorted(self.nl, self.tok[k]))

    # lines ---------------------------------------------------------------
    def lines_with_first(self, word: bytes) -> np.ndarray:
        """Indices of the lines whose first token is exactly ``word``."""
        has = np.flatnonzero(self.first_tok >= 0)
        ft = self.first_tok[has]
        s = self.tok[ft]
        ok = (self.tok_end[ft] - s) == len(word)
        for k, ch in enumerate(word):
            pos = np.minimum(s + k, len(self.a) - 1)
            ok &= self.a[pos] == ch
        return has[ok]

    def blank_first(self, lines: np.ndarray) -> None:
        """Blank the first token of each of ``lines``."""
        ft = self.first_tok[lines]
        _blank_ranges(self.a, self.tok[ft], self.tok_end[ft])

    def lines_bytes(self, lines: np.ndarray) -> bytes:
        """The (possibly blanked) text of ``lines``, newline-separated."""
        if len(lines) == 0:
            return b""
        lo, hi = int(lines[0]), int(lines[-1])
        if hi - lo + 1 == len(lines):
            return self.a[self.starts[lo]:self.ends[hi]].tobytes()
        m = np.zeros(self.nlines, dtype=bool)
        m[lines] = True
        lengths = self.ends - self.starts + 1
        lengths[-1] -= 1
        return self.a[np.repeat(m, lengths)].tobytes()

    def line_tokens(self, i: int) -> list[bytes]:
        """The tokens of line ``i`` after comment removal (slow, for messages)."""
        return self.a[self.starts[i]:self.ends[i]].tobytes().split()

    def tokens_bytes(self, t0: int, t1: int) -> bytes:
        """The text spanning tokens ``t0..t1-1``."""
        if t1 <= t0:
            return b""
        return self.a[self.tok[t0]:self.tok_end[t1 - 1]].tobytes()

    def token(self, t: int) -> bytes:
        return self.a[self.tok[t]:self.tok_end[t]].tobytes()


def bad_number(tok: bytes, integer: bool) -> str:
    """Describe why a token is not a usable number."""
    try:
        x = float(tok)
    except ValueError:
        return f"{show(tok)} is not a number"
    if integer and not x.is_integer():
        return f"{show(tok)} is not an integer"
    return f"{show(tok)} is not a valid number here"


def find_bad_token(text: Text, lines, skip: int, integer: bool, where: Where, what: str):
    """Raise a MeshError for the first token in ``lines`` that does not parse."""
    for i in lines:
        for tok in text.line_tokens(int(i))[skip:]:
            try:
                if integer:
                    int(tok)
                else:
                    float(tok)
            except ValueError:
                raise where.err(f"line {int(i) + 1}: {what} {bad_number(tok, integer)}") from None
    raise where.err(f"cannot parse the {what}s")  # pragma: no cover - defensive


def fan(vals: np.ndarray, counts: np.ndarray, where: Where, label) -> tuple[np.ndarray, np.ndarray | None]:
    """Fan-triangulate polygons stored flat in ``vals`` with ``counts`` corners each.

    Returns ``F (T, 3)`` and the source polygon of each triangle (None when
    every polygon is a triangle). Polygons with more than 3 corners lose
    repeated vertices first; ``label(j)`` names polygon ``j`` in errors.
    """
    nf = len(counts)
    counts = counts.astype(np.int64)
    short = counts < 3
    if short.any():
        j = int(np.argmax(short))
        raise where.err(f"{label(j)}: a face needs at least 3 vertices, got {int(counts[j])}")
    if (counts == 3).all():
        return vals.reshape(nf, 3), None
    offs = np.cumsum(counts) - counts
    seg = np.repeat(np.arange(nf), counts)
    poly = counts[seg] > 3
    if poly.any():
        # drop repeated corners of polygons (keep first occurrence)
        pi = np.flatnonzero(poly)
        o = np.lexsort((vals[pi], seg[pi]))
        sp, sv = seg[pi][o], vals[pi][o]
        dup = np.concatenate(([False], (sp[1:] == sp[:-1]) & (sv[1:] == sv[:-1])))
        if dup.any():
            drop = pi[o[dup]]
            keep = np.ones(len(vals), dtype=bool)
            keep[drop] = False
            counts = counts - np.bincount(seg[drop], minlength=nf)
            vals = vals[keep]
            short = counts < 3
            if short.any():
                j = int(np.argmax(short))
                raise where.err(f"{label(j)}: the polygon has fewer than 3 distinct vertices")
            offs = np.cumsum(counts) - counts
    ntri = counts - 2
    src = np.repeat(np.arange(nf), ntri)
    k = np.arange(len(src)) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = offs[src]
    F = np.stack([vals[base], vals[base + k + 1], vals[base + k + 2]], axis=1)
    return F, src


def gather_offsets(counts: np.ndarray, offs: np.ndarray, skip: int = 0) -> np.ndarray:
    """Positions ``offs[j] + skip + 0..counts[j]-1`` for every j, concatenated."""
    total = int(counts.sum())
    rel = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(offs + skip, counts) + rel


FLOAT_CHARS = b"0123456789.-+eE"
INT_CHARS = b"0123456789-+"


def skeleton(block: bytes, n: int, delete: bytes):
    """What is left of the first line of ``block`` after deleting ``delete``,
    if all its ``n`` lines leave the same; else None."""
    red = block.translate(None, delete)
    end = red.find(b"\n")
    first = red if end < 0 else red[:end]
    if red != (first + b"\n") * (n - 1) + first:
        return None
    return first


def line_table(data: bytes, start: int = 0):
    """Byte offsets (starts, ends) of the lines of ``data[start:]``; no final empty line."""
    a = np.frombuffer(data, dtype=np.uint8, offset=start)
    nl = np.flatnonzero(a == 10) + start
    ls = np.concatenate(([start], nl + 1))
    le = np.concatenate((nl, [len(data)]))
    if ls[-1] == len(data):
        ls, le = ls[:-1], le[:-1]
    return ls, le


def join_lines(data: bytes, ls, le, idx) -> bytes:
    """Lines ``idx`` (sorted) of ``data`` joined by newlines, copying runs at once."""
    brk = np.flatnonzero(np.diff(idx) != 1)
    run_s = np.concatenate(([idx[0]], idx[brk + 1]))
    run_e = np.concatenate((idx[brk], [idx[-1]]))
    if len(run_s) == 1:
        return data[ls[run_s[0]]:le[run_e[0]]]
    return b"\n".join([data[ls[a]:le[b]] for a, b in zip(run_s.tolist(), run_e.tolist())])
