"""Object File Format (text OFF): header, counts, vertex lines, face lines (extra columns ignored).
"""
from __future__ import annotations

import numpy as np

from lqh.core.meshio.text import (
    BOM, CHUNK, FLOAT_CHARS, INT_CHARS, Text, Where, fan, find_bad_token, fromstring, gather_offsets,
    line_table, looks_binary, num, show, skeleton,
)



def fast(data: bytes, where: Where):
    """The common OFF layout with C-speed passes; None means: use the general reader."""
    if b"#" in data:
        return None
    head = data[:4096].split(b"\n", 3)
    toks = head[0].split()
    if not toks or toks[0].upper() != b"OFF":
        return None
    if len(toks) > 1:
        counts, body_line = toks[1:], 1
    elif len(head) > 2:
        counts, body_line = head[1].split(), 2
    else:
        return None
    try:
        nv, nf = int(counts[0]), int(counts[1])
    except (ValueError, IndexError):
        return None
    if nv <= 0 or nf <= 0:
        return None
    start = sum(len(h) + 1 for h in head[:body_line])
    if start >= len(data):
        return None
    ls, le = line_table(data, start)
    if len(ls) < nv + nf:
        return None
    vblock = data[ls[0]:le[nv - 1]]
    skel = skeleton(vblock, nv, FLOAT_CHARS)
    nt = len(data[ls[0]:le[0]].split())
    if skel is None or skel.split() or nt < 3:
        return None
    vals = fromstring(vblock, np.float64, nv * nt)
    if vals is None:
        return None
    V = vals.reshape(nv, nt)[:, :3]
    fblock = data[ls[nv]:le[nv + nf - 1]]
    skel = skeleton(fblock, nf, INT_CHARS)
    nt = len(data[ls[nv]:le[nv]].split())
    if skel is None or skel.split() or nt < 4:
        return None
    vals = fromstring(fblock, np.int64, nf * nt)
    if vals is None:
        return None
    vals = vals.reshape(nf, nt)
    if not (vals[:, 0] == nt - 1).all():
        return None
    idx = vals[:, 1:]
    if idx.min() < 0 or idx.max() >= nv:
        return None
    where.vertex_lines = np.arange(nv) + body_line + 1
    where.face_lines = np.arange(nf) + body_line + nv + 1
    if nt == 4:
        return V, idx
    F, src = fan(idx.ravel(), np.full(nf, nt - 1), where, lambda j: f"line {where.face_lines[j]}")
    where.face_src = src
    return V, F


def read(data: bytes, where: Where):
    if looks_binary(data):
        raise where.err("the file looks like binary data; only text OFF files are supported")
    if data.startswith(BOM):
        data = data[len(BOM):]                         # a UTF-8 byte-order mark is not part of the header
    fast_ = fast(data, where)
    if fast_ is not None:
        return fast_
    t = Text(data, comment=b"#")
    lines = np.flatnonzero(t.count > 0)
    if len(lines) == 0:
        raise where.err("no data (the file holds only comments or blank lines)")
    toks = t.line_tokens(int(lines[0]))
    head = toks[0].upper()
    li = 1
    if head.endswith(b"OFF"):
        if b"4" in head[:-3] or toks[0].startswith(b"n"):
            raise where.err(f"line {lines[0] + 1}: {show(toks[0])} (non-3D) OFF files are not supported")
        rest = toks[1:]
        if rest and rest[0].upper() == b"BINARY":
            raise where.err("binary OFF is not supported; convert it to text OFF")
        if not rest:
            if len(lines) < 2:
                raise where.err("the file is truncated: no vertex/face counts after the 'OFF' header")
            rest = t.line_tokens(int(lines[1]))
            li = 2
        counts_line = int(lines[li - 1])
    else:
        rest = toks
        counts_line = int(lines[0])
        try:
            [int(x) for x in rest]
        except ValueError:
            raise where.err(f"line {lines[0] + 1}: expected the 'OFF' header, got {show(b' '.join(toks))}") from None
    try:
        if len(rest) < 2:
            raise ValueError
        nv, nf = int(rest[0]), int(rest[1])
        if nv < 0 or nf < 0:
            raise ValueError
    except ValueError:
        raise where.err(f"line {counts_line + 1}: expected the counts 'vertices faces edges', "
                        f"got {show(b' '.join(rest))}") from None
    if nv == 0:
        raise where.err("no vertices (the header says 0)")
    if nf == 0:
        raise where.err("no faces (the header says 0)")
    vlines = lines[li:li + nv]
    if len(vlines) < nv:
        raise where.err(f"the file is truncated: the header says {nv} vertices and {nf} faces, "
                        f"but it ends after {len(vlines)} vertices")
    flines = lines[li + nv:li + nv + nf]
    if len(flines) < nf:
        raise where.err(f"the file is truncated: the header says {nf} faces, "
                        f"but it ends after {len(flines)} faces")
    where.vertex_lines = vlines + 1
    where.face_lines = flines + 1

    vc = t.count[vlines]
    short = vc < 3
    if short.any():
        i = int(np.argmax(short))
        raise where.err(f"line {vlines[i] + 1}: a vertex needs 3 coordinates, got {int(vc[i])}")
    vals = fromstring(t.lines_bytes(vlines), np.float64, int(vc.sum()))
    if vals is None:
        find_bad_token(t, vlines, 0, False, where, "vertex coordinate")
    if (vc == 3).all():
        V = vals.reshape(nv, 3)
    else:
        V = vals[(np.cumsum(vc) - vc)[:, None] + np.arange(3)]

    fc = t.count[flines]
    text = t.lines_bytes(flines)
    fvals = fromstring(text, np.int64, int(fc.sum()))
    if fvals is None:  # maybe colours after the indices
        fvals = fromstring(text, np.float64, int(fc.sum()))
        if fvals is None:
            find_bad_token(t, flines, 0, False, where, "face entry")
    offs = np.cumsum(fc) - fc
    k = fvals[offs]
    if fvals.dtype.kind == "f":
        nonint = ~np.isfinite(k) | (k != np.round(k))
        if nonint.any():
            j = int(np.argmax(nonint))
            raise where.err(f"line {flines[j] + 1}: the vertex count {num(k[j])} is not an integer")
    k = k.astype(np.int64)
    short = k < 3
    if short.any():
        j = int(np.argmax(short))
        raise where.err(f"line {flines[j] + 1}: a face needs at least 3 vertices, got {int(k[j])}")
    missing = k + 1 > fc
    if missing.any():
        j = int(np.argmax(missing))
        raise where.err(f"line {flines[j] + 1}: the face says it has {int(k[j])} vertices "
                        f"but lists only {int(fc[j]) - 1}")
    if (fc == 4).all() and (k == 3).all():
        idx = fvals.reshape(nf, 4)[:, 1:].ravel()
    else:
        idx = fvals[gather_offsets(k, offs, 1)]
    if idx.dtype.kind == "f":
        nonint = ~np.isfinite(idx) | (idx != np.round(idx))
        if nonint.any():
            p = int(np.argmax(nonint))
            j = int(np.searchsorted(np.cumsum(k), p, side="right"))
            raise where.err(f"line {flines[j] + 1}: vertex index {num(idx[p])} is not an integer")
        idx = idx.astype(np.int64)
    F, src = fan(idx, k, where, lambda j: f"line {flines[j] + 1}")
    where.face_src = src
    return V, F



def chunks(V, F):
    yield f"OFF\n{len(V)} {len(F)} 0\n".encode()
    for s in range(0, len(V), CHUNK):
        b = V[s:s + CHUNK]
        yield (("%.17g %.17g %.17g\n" * len(b)) % tuple(b.ravel().tolist())).encode()
    for s in range(0, len(F), CHUNK):
        b = F[s:s + CHUNK]
        yield (("3 %d %d %d\n" * len(b)) % tuple(b.ravel().tolist())).encode()
