"""STL, ascii and binary: a triangle soup whose bit-identical corners are welded into vertices.
"""
from __future__ import annotations

import numpy as np

from lqh.core.geometry import face_normals
from lqh.core.meshio.text import BOM, CHUNK, FLOAT_CHARS, Text, Where, find_bad_token, fromstring, looks_binary



def _weld(soup: np.ndarray):
    """Merge bit-identical points; vertices numbered by first appearance."""
    soup = np.ascontiguousarray(soup, dtype=np.float64)
    u = soup.view(np.uint64)
    h = (u[:, 0] * np.uint64(0x9E3779B97F4A7C15) + u[:, 1]) * np.uint64(0xC2B2AE3D27D4EB4F) + u[:, 2]
    o = np.argsort(h, kind="stable")
    hs = h[o]
    new = np.concatenate(([True], hs[1:] != hs[:-1]))
    us = u[o]
    inner = ~new[1:]
    if not (us[1:][inner] == us[:-1][inner]).all():  # a hash collision: sort exactly instead
        o = np.lexsort((u[:, 2], u[:, 1], u[:, 0]))
        us = u[o]
        new = np.concatenate(([True], (us[1:] != us[:-1]).any(axis=1)))
    gid = np.empty(len(u), dtype=np.int64)
    gid[o] = np.cumsum(new) - 1
    first = o[new]  # stable sort: the smallest original index of each group
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(first), dtype=np.int64)
    rank[order] = np.arange(len(first))
    return soup[first[order]], rank[gid].reshape(-1, 3)


def read(data: bytes, where: Where):
    nbin = int.from_bytes(data[80:84], "little") if len(data) >= 84 else None
    exact = nbin is not None and len(data) == 84 + 50 * nbin
    if not exact and data.startswith(BOM):
        data = data[len(BOM):]                         # a UTF-8 byte-order mark before 'solid'
        nbin = int.from_bytes(data[80:84], "little") if len(data) >= 84 else None
    is_text = data.lstrip()[:5].lower() == b"solid" and not looks_binary(data)
    if exact or not is_text:
        if nbin is None:
            raise where.err(f"too short for a binary STL ({len(data)} bytes; the header alone is 84 bytes)"
                            + ("" if is_text else " and it is not an ASCII STL (no 'solid' line)"))
        need = 84 + 50 * nbin
        if len(data) < need:
            raise where.err(f"the binary STL is truncated: its header says {nbin} triangles ({need} bytes) "
                            f"but the file has {len(data)} bytes"
                            + ("" if is_text else " (and it is not an ASCII STL: no 'solid' line)"))
        if nbin == 0:
            raise where.err("no faces (the binary STL header says 0 triangles)")
        dt = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
        arr = np.frombuffer(data, dtype=dt, count=nbin, offset=84)
        with np.errstate(invalid="ignore"):  # signalling NaNs: reported later as non-finite
            soup = arr["v"].reshape(-1, 3).astype(np.float64)
        return _weld(soup)

    fast = _stl_ascii_fast(data)
    if fast is not None:
        return _weld(fast)
    t = Text(data)
    vl = t.lines_with_first(b"vertex")
    if len(vl) == 0:
        raise where.err("no faces (no 'vertex' lines in the ASCII STL)")
    vc = t.count[vl] - 1
    bad = vc != 3
    if bad.any():
        i = int(np.argmax(bad))
        raise where.err(f"line {vl[i] + 1}: a vertex needs 3 coordinates, got {int(vc[i])}")
    facets = t.lines_with_first(b"facet")
    if len(facets):
        owner = np.searchsorted(facets, vl) - 1
        if owner[0] < 0:
            raise where.err(f"line {vl[0] + 1}: 'vertex' outside a 'facet'")
        per = np.bincount(owner, minlength=len(facets))
        bad = per != 3
        if bad.any():
            j = int(np.argmax(bad))
            raise where.err(f"facet {j} (line {facets[j] + 1}) has {int(per[j])} vertices; "
                            "STL facets must be triangles (file truncated?)")
        where.face_lines = facets + 1
    elif len(vl) % 3:
        raise where.err(f"the file is truncated: {len(vl)} vertex lines is not a multiple of 3")
    if len(t.lines_with_first(b"endsolid")) == 0:
        raise where.err("the file is truncated: the ASCII STL has no 'endsolid' line")
    t.blank_first(vl)
    vals = fromstring(t.lines_bytes(vl), np.float64, 3 * len(vl))
    if vals is None:
        find_bad_token(t, vl, 0, False, where, "vertex coordinate")
    return _weld(vals.reshape(-1, 3))


_STL_BLANK = bytes.maketrans(b"abcdfghijklmnopqrstuvwxyzABCDFGHIJKLMNOPQRSTUVWXYZ", b" " * 50)


def _stl_ascii_fast(data: bytes):
    """Corners (3m, 3) of an ASCII STL whose facets all share one layout, else None."""
    start = data.find(b"\n") + 1
    end = data.rfind(b"endsolid")
    if start <= 0 or end < start or data[:start].split()[:1] != [b"solid"]:
        return None
    body = data[start:end]
    n = body.count(b"endfacet")
    first = body.find(b"endfacet") + len(b"endfacet")
    nl = body.find(b"\n", first)
    if n == 0 or nl < 0:
        return None
    one = body[:nl + 1]
    red = body.translate(None, FLOAT_CHARS)
    if red != one.translate(None, FLOAT_CHARS) * n:
        return None
    words = one.split()
    if [w for w in words if w.translate(None, FLOAT_CHARS)] != [
            b"facet", b"normal", b"outer", b"loop", b"vertex", b"vertex", b"vertex", b"endloop", b"endfacet"]:
        return None
    # blank the keywords: letters other than e/E become spaces, then the e's left alone
    body = body.translate(_STL_BLANK).replace(b" e ", b"   ").replace(b"\ne ", b"\n  ")
    vals = fromstring(body, np.float64, 12 * n)
    if vals is None:
        return None
    return vals.reshape(n, 4, 3)[:, 1:].reshape(-1, 3)



def chunks(V, F):
    yield b"solid lqh\n"
    facet = (" facet normal %.17g %.17g %.17g\n  outer loop\n"
             "   vertex %.17g %.17g %.17g\n   vertex %.17g %.17g %.17g\n   vertex %.17g %.17g %.17g\n"
             "  endloop\n endfacet\n")
    for s in range(0, len(F), CHUNK):
        b = F[s:s + CHUNK]
        P = V[b]  # (k, 3, 3)
        nrm = face_normals(V, b)
        vals = np.concatenate([nrm, P.reshape(-1, 9)], axis=1)
        yield ((facet * len(b)) % tuple(vals.ravel().tolist())).encode()
    yield b"endsolid lqh\n"
