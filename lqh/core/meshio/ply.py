"""Stanford PLY: ascii, binary little and big endian, any extra properties; written as binary little endian.
"""
from __future__ import annotations

import re
import struct

import numpy as np

from lqh.core.meshio.text import BOM, CHUNK, Text, Where, bad_number, fan, fromstring, gather_offsets, num, show


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


class _PlyProp:
    __slots__ = ("name", "code", "count_code")

    def __init__(self, name, code, count_code=None):
        self.name = name
        self.code = code  # numpy type code of the value(s)
        self.count_code = count_code  # numpy type code of the list count, None for scalars


class _PlyElement:
    __slots__ = ("name", "count", "props")

    def __init__(self, name, count):
        self.name = name
        self.count = count
        self.props: list[_PlyProp] = []


def _ply_header(data: bytes, where: Where):
    if not re.match(rb"ply[ \t]*\r?\n", data):
        raise where.err("not a PLY file: it does not start with a 'ply' line")
    m = re.search(rb"(?:^|\n)end_header[ \t]*(?:\r?\n|$)", data)
    if not m:
        raise where.err("the PLY header has no 'end_header' line (file truncated or not a PLY file)")
    try:
        header = data[:m.start()].decode("ascii")
    except UnicodeDecodeError:
        raise where.err("the PLY header is not ASCII text") from None
    fmt = None
    elements: list[_PlyElement] = []
    for ln, line in enumerate(header.splitlines(), 1):
        toks = line.split()
        if ln == 1 or not toks or toks[0] in ("comment", "obj_info"):
            continue
        if toks[0] == "format":
            if len(toks) < 2 or toks[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise where.err(f"header line {ln}: unsupported PLY format {show(line.strip())}")
            fmt = toks[1]
        elif toks[0] == "element":
            try:
                if len(toks) != 3:
                    raise ValueError
                cnt = int(toks[2])
                if cnt < 0:
                    raise ValueError
            except ValueError:
                raise where.err(f"header line {ln}: bad element line {show(line.strip())}") from None
            elements.append(_PlyElement(toks[1], cnt))
        elif toks[0] == "property":
            if not elements:
                raise where.err(f"header line {ln}: 'property' before any 'element'")
            if len(toks) == 5 and toks[1] == "list":
                if toks[2] not in _PLY_TYPES or toks[3] not in _PLY_TYPES:
                    raise where.err(f"header line {ln}: unknown property type in {show(line.strip())}")
                elements[-1].props.append(_PlyProp(toks[4], _PLY_TYPES[toks[3]], _PLY_TYPES[toks[2]]))
            elif len(toks) == 3 and toks[1] != "list":
                if toks[1] not in _PLY_TYPES:
                    raise where.err(f"header line {ln}: unknown property type {show(toks[1])}")
                elements[-1].props.append(_PlyProp(toks[2], _PLY_TYPES[toks[1]]))
            else:
                raise where.err(f"header line {ln}: bad property line {show(line.strip())}")
    if fmt is None:
        raise where.err("the PLY header has no 'format' line")
    return fmt, elements, m.end()


def read(data: bytes, where: Where):
    if data.startswith(BOM + b"ply"):
        data = data[len(BOM):]                         # a UTF-8 byte-order mark before the magic line
    fmt, elements, body_start = _ply_header(data, where)
    byname = {el.name: el for el in elements}
    vert = byname.get("vertex")
    if vert is None or vert.count == 0:
        raise where.err("no vertices (no 'vertex' element)" if vert is None else "no vertices (the header says 0)")
    vprops = {p.name: i for i, p in enumerate(vert.props)}
    for c in "xyz":
        if c not in vprops or vert.props[vprops[c]].count_code is not None:
            raise where.err(f"the 'vertex' element has no scalar {c!r} property")
    face = byname.get("face")
    if face is None or face.count == 0:
        raise where.err("no faces (no 'face' element)" if face is None else "no faces (the header says 0)")
    fi = None
    for i, p in enumerate(face.props):
        if p.name in ("vertex_indices", "vertex_index") and p.count_code is not None:
            fi = i
            break
    if fi is None:
        raise where.err("the 'face' element has no 'vertex_indices' list property")
    want = {id(vert): [vprops["x"], vprops["y"], vprops["z"]], id(face): [fi]}
    body = data[body_start:]
    if fmt == "ascii":
        got = _ply_ascii(body, elements, want, where)
    else:
        got = _ply_binary(body, elements, want, "<" if fmt == "binary_little_endian" else ">", where)
    xs, ys, zs = (got[id(vert)][k][0] for k in range(3))
    with np.errstate(invalid="ignore"):  # signalling NaNs: reported later as non-finite
        V = np.column_stack([xs, ys, zs]).astype(np.float64)
    vals, counts = got[id(face)][0]
    if vals.dtype.kind == "f":
        nonint = ~np.isfinite(vals) | (vals != np.round(vals))
        if nonint.any():
            p = int(np.argmax(nonint))
            j = int(np.searchsorted(np.cumsum(counts), p, side="right"))
            raise where.err(f"face {j}: vertex index {num(vals[p])} is not an integer")
        big = np.abs(vals) >= len(V)
        if big.any():
            p = int(np.argmax(big))
            j = int(np.searchsorted(np.cumsum(counts), p, side="right"))
            raise where.err(f"face {j}: vertex index {num(vals[p])} is out of range "
                            f"(the file has {len(V)} vertices)")
    vals = vals.astype(np.int64)
    F, src = fan(vals, counts, where, lambda j: f"face {j} of the file")
    where.face_src = src
    return V, F


def _ply_binary(body: bytes, elements, want, endian: str, where: Where):
    """Read the binary body; returns {id(element): [(values, counts) per wanted prop]}."""
    out = {}
    pos = 0
    L = len(body)
    u8 = np.frombuffer(body, dtype=np.uint8)
    for el in elements:
        n = el.count
        idxs = want.get(id(el), [])
        props = el.props
        if all(p.count_code is None for p in props):
            dt = np.dtype([(f"p{i}", endian + p.code) for i, p in enumerate(props)])
            need = n * dt.itemsize
            if pos + need > L:
                raise where.err(f"the binary data is too short: the header says {n} '{el.name}' records "
                                f"({need} bytes) but only {L - pos} bytes remain (file truncated?)")
            if idxs:
                arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
                out[id(el)] = [(arr[f"p{i}"].copy(), np.ones(n, dtype=np.int64)) for i in idxs]
            pos += need
            continue
        # lists: try the layout of the first record for all of them
        fields, lens, p = [], {}, pos
        guess = n > 0
        for i, pr in enumerate(props):
            if pr.count_code is None:
                fields.append((f"p{i}", endian + pr.code))
                p += np.dtype(pr.code).itemsize
                continue
            cs = np.dtype(pr.count_code).itemsize
            if p + cs > L:
                guess = False
                break
            c = np.frombuffer(body, dtype=endian + pr.count_code, count=1, offset=p)[0]
            if not float(c).is_integer() or c < 0 or p + cs + int(c) * np.dtype(pr.code).itemsize > L:
                guess = False
                break
            c = int(c)
            lens[i] = c
            fields.append((f"c{i}", endian + pr.count_code))
            if c:
                fields.append((f"p{i}", endian + pr.code, (c,)))
            p += cs + c * np.dtype(pr.code).itemsize
        if guess:
            dt = np.dtype(fields)
            if pos + n * dt.itemsize <= L:
                arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
                if all((arr[f"c{i}"] == c).all() for i, c in lens.items()):
                    res = []
                    for i in idxs:
                        if i in lens:
                            c = lens[i]
                            v = arr[f"p{i}"].reshape(-1) if c else np.zeros(0, dtype=props[i].code)
                            res.append((v.astype(v.dtype.newbyteorder("=")), np.full(n, c, dtype=np.int64)))
                        else:
                            res.append((arr[f"p{i}"].copy(), np.ones(n, dtype=np.int64)))
                    if idxs:
                        out[id(el)] = res
                    pos += n * dt.itemsize
                    continue
        # variable-length lists: walk the records
        sizes = [np.dtype(pr.code).itemsize for pr in props]
        cfmt = {}
        for i, pr in enumerate(props):
            if pr.count_code is not None:
                cfmt[i] = struct.Struct(endian + np.dtype(pr.count_code).char)
        starts = {i: [] for i in idxs}
        cnts = {i: [] for i in idxs}
        p = pos
        for r in range(n):
            for i, pr in enumerate(props):
                if pr.count_code is None:
                    if p + sizes[i] > L:
                        raise where.err(f"the binary data is too short: it ends inside '{el.name}' record {r} "
                                        f"of {n} (file truncated?)")
                    if i in starts:
                        starts[i].append(p)
                        cnts[i].append(1)
                    p += sizes[i]
                    continue
                cs = cfmt[i]
                if p + cs.size > L:
                    raise where.err(f"the binary data is too short: it ends inside '{el.name}' record {r} "
                                    f"of {n} (file truncated?)")
                c = cs.unpack_from(body, p)[0]
                p += cs.size
                if not float(c).is_integer() or c < 0:
                    raise where.err(f"'{el.name}' record {r}: bad list length {num(c)} (binary garbage?)")
                c = int(c)
                if p + c * sizes[i] > L:
                    raise where.err(f"the binary data is too short: it ends inside '{el.name}' record {r} "
                                    f"of {n} (file truncated?)")
                if i in starts:
                    starts[i].append(p)
                    cnts[i].append(c)
                p += c * sizes[i]
        res = []
        for i in idxs:
            st = np.asarray(starts[i], dtype=np.int64)
            ct = np.asarray(cnts[i], dtype=np.int64)
            sz = sizes[i]
            item = np.repeat(st, ct) + sz * (np.arange(int(ct.sum())) - np.repeat(np.cumsum(ct) - ct, ct))
            raw = u8[item[:, None] + np.arange(sz)]
            v = raw.reshape(-1).view(endian + props[i].code).astype(props[i].code)
            res.append((v, ct))
        if idxs:
            out[id(el)] = res
        pos = p
    return out


def _ply_ascii(body: bytes, elements, want, where: Where):
    """Read the ascii body token by token; same result layout as _ply_binary."""
    t = Text(body)
    ntok = len(t.tok)
    out = {}
    ti = 0

    def truncated(el, r):
        return where.err(f"the file is truncated: the header says {el.count} '{el.name}' records, "
                         f"but the data ends in record {r}")

    def numbers(t0, t1, el):
        vals = fromstring(t.tokens_bytes(t0, t1), np.float64, t1 - t0)
        if vals is None:
            for k in range(t0, t1):
                tok = t.token(k)
                try:
                    float(tok)
                except ValueError:
                    line = t.tok_line(k) + 1
                    raise where.err(f"'{el.name}' data (line {line} after the header): "
                                    f"{bad_number(tok, False)}") from None
        return vals

    for el in elements:
        n = el.count
        idxs = want.get(id(el), [])
        props = el.props
        if all(p.count_code is None for p in props):
            k = len(props)
            if ti + n * k > ntok:
                raise truncated(el, (ntok - ti) // max(k, 1))
            if idxs:
                arr = numbers(ti, ti + n * k, el).reshape(n, k)
                out[id(el)] = [(arr[:, i].copy(), np.ones(n, dtype=np.int64)) for i in idxs]
            ti += n * k
            continue
        # lists: guess a constant layout from the first record
        layout, p, guess = [], ti, n > 0
        for i, pr in enumerate(props):
            if pr.count_code is None:
                layout.append((i, p - ti, None))
                p += 1
                continue
            if p >= ntok:
                guess = False
                break
            try:
                c = float(t.token(p))
            except ValueError:
                guess = False
                break
            if not c.is_integer() or c < 0:
                guess = False
                break
            c = int(c)
            layout.append((i, p - ti, c))
            p += 1 + c
        if guess:
            rl = p - ti
            if ti + n * rl <= ntok:
                arr = fromstring(t.tokens_bytes(ti, ti + n * rl), np.float64, n * rl)
                if arr is not None:
                    arr = arr.reshape(n, rl)
                    if all((arr[:, o] == c).all() for _, o, c in layout if c is not None):
                        res = {}
                        for i, o, c in layout:
                            if c is None:
                                res[i] = (arr[:, o].copy(), np.ones(n, dtype=np.int64))
                            else:
                                res[i] = (arr[:, o + 1:o + 1 + c].reshape(-1), np.full(n, c, dtype=np.int64))
                        if idxs:
                            out[id(el)] = [res[i] for i in idxs]
                        ti += n * rl
                        continue
        # variable layout: walk the records
        starts = {i: [] for i in idxs}
        cnts = {i: [] for i in idxs}
        p = ti
        for r in range(n):
            for i, pr in enumerate(props):
                if pr.count_code is None:
                    if p >= ntok:
                        raise truncated(el, r)
                    if i in starts:
                        starts[i].append(p)
                        cnts[i].append(1)
                    p += 1
                    continue
                if p >= ntok:
                    raise truncated(el, r)
                tok = t.token(p)
                try:
                    c = float(tok)
                    if not c.is_integer() or c < 0:
                        raise ValueError
                except ValueError:
                    raise where.err(f"'{el.name}' record {r}: bad list length {show(tok)}") from None
                c = int(c)
                p += 1
                if p + c > ntok:
                    raise truncated(el, r)
                if i in starts:
                    starts[i].append(p)
                    cnts[i].append(c)
                p += c
        if idxs:
            vals = numbers(ti, p, el)
            res = []
            for i in idxs:
                st = np.asarray(starts[i], dtype=np.int64) - ti
                ct = np.asarray(cnts[i], dtype=np.int64)
                res.append((vals[gather_offsets(ct, st)], ct))
            out[id(el)] = res
        ti = p
    return out



def chunks(V, F):
    yield (f"ply\nformat binary_little_endian 1.0\ncomment written by lqh\n"
           f"element vertex {len(V)}\nproperty double x\nproperty double y\nproperty double z\n"
           f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    yield np.ascontiguousarray(V, dtype="<f8").tobytes()
    dt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    for s in range(0, len(F), CHUNK):
        b = F[s:s + CHUNK]
        rec = np.empty(len(b), dtype=dt)
        rec["n"] = 3
        rec["i"] = b
        yield rec.tobytes()
