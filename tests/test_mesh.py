"""Tests of lqh.core.mesh: readers, writers, validation and error messages."""

from __future__ import annotations

import dataclasses
import os
import re
import struct
from pathlib import Path

import numpy as np
import pytest

import lqh.core.mesh as mesh_mod
import lqh.core.meshio as meshio
from lqh.core.meshio import obj as meshio_obj, off as meshio_off
from lqh.core.meshio.text import Where
from lqh.errors import MeshError
from lqh.core.mesh import Mesh, mesh_hash, read_mesh, validate_mesh, write_mesh

MESH_DIR = Path(__file__).resolve().parents[2] / "shared" / "meshes"

# name: (#V, #F, planar) as in shared/meshes/SOURCES.md
SHARED = {
    "hemisphere.obj": (145, 256, False),
    "decimated-knight.off": (502, 1000, False),
    "woody.obj": (694, 1267, True),
    "spot.obj": (2930, 5856, False),
    "bunny.off": (3485, 6966, False),
    "fertility.off": (4494, 9000, False),
    "annulus.obj": (4985, 9724, True),
    "cheburashka.off": (6669, 13334, False),
    "camelhead.off": (11381, 22704, False),
    "armadillo.obj": (14587, 29170, False),
    "face.obj": (25905, 51712, False),
    "horse.ply": (48485, 96966, False),
}


# ---------------------------------------------------------------- helpers


def grid(k: int = 6, seed: int = 0):
    """A k-by-k vertex grid in the plane, triangulated, with random float64 bits.

    The x, y positions are jittered (so every mantissa bit is random) and z is
    random too, unless ``seed`` is None (then z = 0 exactly).
    """
    x, y = np.meshgrid(np.arange(k, dtype=float), np.arange(k, dtype=float), indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(k * k)])
    if seed is not None:
        rng = np.random.default_rng(seed)
        V[:, :2] += 0.3 * rng.random((k * k, 2))
        V[:, 2] = rng.random(k * k)
    i, j = np.meshgrid(np.arange(k - 1), np.arange(k - 1), indexing="ij")
    a = (i * k + j).ravel()
    b, c, d = a + k, a + 1, a + k + 1
    F = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return V, F.astype(np.int64)


def icosahedron():
    igl = pytest.importorskip("igl")
    V, F = igl.icosahedron()
    return np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)


def bits(V):
    return np.ascontiguousarray(V, dtype=np.float64).view(np.uint64)


def write_text(path: Path, text: str) -> Path:
    path.write_bytes(text.encode())
    return path


def raises(msg: str):
    """pytest.raises(MeshError) matching a literal piece of the message."""
    return pytest.raises(MeshError, match=re.escape(msg))


def first_appearance(V, F):
    order = list(dict.fromkeys(F.ravel().tolist()))
    remap = np.empty(len(V), dtype=np.int64)
    remap[order] = np.arange(len(order))
    return V[order], remap[F]


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("ext", ["obj", "off", "ply"])
def test_round_trip_bit_for_bit(tmp_path, ext):
    V, F = grid(7, seed=1)
    rng = np.random.default_rng(0)
    # unreferenced extra vertices with awkward values, in the middle and at the end
    extra = np.array([[-0.0, 1e-300, 1e300], [5e-324, -1.7976931348623157e308, 0.1],
                      [1 / 3, -2 / 3, np.pi]])
    V = np.concatenate([V[:10], extra[:1], V[10:], extra[1:], rng.random((4, 3))])
    F = np.where(F >= 10, F + 1, F)
    path = tmp_path / f"m.{ext}"
    write_mesh(path, V, F)
    m = read_mesh(path)
    assert m.V.dtype == np.float64 and m.F.dtype == np.int64
    assert m.V.flags.c_contiguous and m.F.flags.c_contiguous
    assert np.array_equal(bits(m.V), bits(V))  # bit for bit, -0.0 included
    assert np.array_equal(m.F, F)
    assert m.path == str(path)
    assert list(m.unreferenced) == [10, 50, 51] + list(range(52, 56))
    assert not m.planar


def test_round_trip_icosahedron_all_formats(tmp_path):
    V, F = icosahedron()
    for ext in ("obj", "off", "ply", "stl"):
        write_mesh(tmp_path / f"ico.{ext}", V, F)
        m = read_mesh(tmp_path / f"ico.{ext}")
        if ext == "stl":
            V2, F2 = first_appearance(V, F)
            assert np.array_equal(bits(m.V), bits(V2)) and np.array_equal(m.F, F2)
        else:
            assert np.array_equal(bits(m.V), bits(V)) and np.array_equal(m.F, F)
        assert m.n_vertices == 12 and m.n_faces == 20


def test_stl_round_trip_is_first_appearance_order(tmp_path):
    V, F = grid(6, seed=3)
    write_mesh(tmp_path / "g.stl", V, F)
    m = read_mesh(tmp_path / "g.stl")
    V2, F2 = first_appearance(V, F)
    assert np.array_equal(bits(m.V), bits(V2))
    assert np.array_equal(m.F, F2)
    assert np.array_equal(bits(m.V[m.F]), bits(V[F]))  # same corners bit for bit
    text = (tmp_path / "g.stl").read_text()
    assert text.startswith("solid") and text.rstrip().endswith("endsolid lqh")


def test_text_writers_use_17_digits(tmp_path):
    V = np.array([[0.1, 1 / 3, 2.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    F = np.array([[0, 1, 2]])
    write_mesh(tmp_path / "t.obj", V, F)
    assert "v 0.10000000000000001 0.33333333333333331 2\n" in (tmp_path / "t.obj").read_text()
    write_mesh(tmp_path / "t.off", V, F)
    lines = (tmp_path / "t.off").read_text().splitlines()
    assert lines[:3] == ["OFF", "3 1 0", "0.10000000000000001 0.33333333333333331 2"]
    assert lines[-1] == "3 0 1 2"


def test_ply_writer_is_binary_double_int(tmp_path):
    V, F = grid(3)
    write_mesh(tmp_path / "g.ply", V, F)
    data = (tmp_path / "g.ply").read_bytes()
    head = data[:data.index(b"end_header\n") + 11].decode()
    assert "format binary_little_endian 1.0" in head
    assert "property double x" in head and "property list uchar int vertex_indices" in head
    assert len(data) == len(head) + 24 * len(V) + 13 * len(F)


def test_vertex_order_and_unreferenced_vertices_are_kept(tmp_path):
    # vertices listed in a scrambled order, some used by no face
    V = np.array([[9.0, 9, 9], [0, 0, 0], [7, 7, 7], [1, 0, 0], [0, 1, 0], [1, 1, 0], [8, 8, 8]])
    F = np.array([[1, 3, 5], [1, 5, 4]])
    for ext in ("obj", "off", "ply"):
        write_mesh(tmp_path / f"u.{ext}", V, F)
        m = read_mesh(tmp_path / f"u.{ext}")
        assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
        assert m.unreferenced.tolist() == [0, 2, 6]
        assert m.unreferenced.dtype == np.int64


def test_mesh_properties():
    V, F = grid(4, seed=None)
    m = Mesh(V, F)
    assert (m.n_vertices, m.n_faces) == (16, 18)
    assert m.bbox_diagonal == pytest.approx(np.sqrt(18))
    assert m.unreferenced.size == 0
    assert m.planar and m.path is None
    assert "n_vertices=16" in repr(m)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.V = V


def test_mesh_hash():
    V, F = grid(4, seed=2)
    h = mesh_hash(V, F)
    assert len(h) == 64 and int(h, 16) >= 0
    assert mesh_hash(V.copy(), F.astype(np.int32)) == h
    V2 = V.copy()
    V2[3, 1] = np.nextafter(V2[3, 1], 10)
    assert mesh_hash(V2, F) != h
    assert mesh_hash(V, F[::-1]) != h
    P = V[:, :2]
    assert mesh_hash(P, F) == mesh_hash(np.column_stack([P, np.zeros(len(P))]), F)
    # shapes are part of the digest: moving rows between V and F changes it
    assert mesh_hash(V[:-1], F) != mesh_hash(V, F)


# ---------------------------------------------------------------- OBJ details


def test_obj_slash_tokens_negative_indices_and_ignored_lines(tmp_path):
    text = """# comment
mtllib x.mtl
o thing
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vn 0 0 1
g group
usemtl m
s off
f 1/1/1 2/2/1 3/3/1
f -4//1 -2//1 -1//1
"""
    m = read_mesh(write_text(tmp_path / "a.obj", text))
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert m.V.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    assert m.planar


@pytest.mark.parametrize("faces", [
    "f 1/1/1 2/2/2 3/3/3\nf 1/1/1 3/3/3 4/4/4\n",
    "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n",
    "f 1//1 2//2 3//3\nf 1//1 3//3 4//4\n",
    "f 1 2 3\nf 1 3 4\n",
    "f 1/1/1 2/2/2 3/3/3\nf 1 3//3 4/4\n",  # mixed styles
    "f 1 2 3 # a comment\nf\t1  3 4  \n",
    "f -4 -3 -2\nf -4/-4 -2/-2 -1/-1\n",
])
def test_obj_face_token_styles(tmp_path, faces):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n" + faces
    m = read_mesh(write_text(tmp_path / "s.obj", text))
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_obj_relative_indices_count_from_the_face_line(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nf -3 -2 -1\nv 0 1 0\nf -4 -2 -1\n"
    m = read_mesh(write_text(tmp_path / "r.obj", text))
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_obj_line_continuation(tmp_path):
    m = read_mesh(write_text(tmp_path / "c.obj", "v 0 0 0\nv 1 0 \\\n 0\nv 0 1 0\nf 1 2 \\\n 3\n"))
    assert m.V.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]] and m.F.tolist() == [[0, 1, 2]]


def test_obj_crlf_leading_spaces_and_extra_vertex_columns(tmp_path):
    text = "v 0 0 0 1\r\n  v 1 0 0 1\r\nv 1 1 0 1\r\n\r\n   \r\nf 1 2 3\r\n"
    m = read_mesh(write_text(tmp_path / "c.obj", text))
    assert m.V.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0]]
    assert m.F.tolist() == [[0, 1, 2]]
    text = "v 0 0 0 1 0 0\nv 1 0 0\nv 1 1 0 0.5\nf 1 2 3\n"  # colours, w, mixed
    m = read_mesh(write_text(tmp_path / "c2.obj", text))
    assert m.V.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0]]


def test_obj_fast_and_general_readers_agree(tmp_path):
    V, F = grid(12, seed=5)
    write_mesh(tmp_path / "fast.obj", V, F)
    text = (tmp_path / "fast.obj").read_text()
    slow = text.replace("\n", " # inline comments force the general reader\n", 5)
    (tmp_path / "slow.obj").write_text(slow)
    assert meshio_obj.fast(slow.encode(), Where()) is None
    a, b = read_mesh(tmp_path / "fast.obj"), read_mesh(tmp_path / "slow.obj")
    assert np.array_equal(bits(a.V), bits(b.V)) and np.array_equal(a.F, b.F)


def test_off_fast_and_general_readers_agree(tmp_path):
    V, F = grid(12, seed=6)
    write_mesh(tmp_path / "fast.off", V, F)
    text = (tmp_path / "fast.off").read_text()
    slow = "# comment\n" + text.replace("\n", "\n\n", 7)
    (tmp_path / "slow.off").write_text(slow)
    assert meshio_off.fast(slow.encode(), Where()) is None
    a, b = read_mesh(tmp_path / "fast.off"), read_mesh(tmp_path / "slow.off")
    assert np.array_equal(bits(a.V), bits(b.V)) and np.array_equal(a.F, b.F)


# ---------------------------------------------------------------- polygons


def test_quad_and_polygon_fan_triangulation(tmp_path):
    verts = "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 2 1 0\nv 1 1 0\nv 0 1 0\n"
    m = read_mesh(write_text(tmp_path / "q.obj", verts + "f 1 2 5 6\nf 2 3 4 5\n"))
    assert m.F.tolist() == [[0, 1, 4], [0, 4, 5], [1, 2, 3], [1, 3, 4]]
    # a convex hexagon followed by a triangle: fan (v0, vi, vi+1) in file order
    verts = "v 0 0 0\nv 2 0 0\nv 3 1 0\nv 2 2 0\nv 0 2 0\nv -1 1 0\nv 1 -1 0\n"
    m = read_mesh(write_text(tmp_path / "h.obj", verts + "f 1 2 3 4 5 6\nf 2 1 7\n"))
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [1, 0, 6]]


def test_polygon_fan_triangulation_off_and_mixed(tmp_path):
    text = "OFF\n6 2 0\n0 0 0\n2 0 0\n3 1 0\n2 2 0\n0 2 0\n-1 1 0\n5 0 1 2 3 4\n3 0 4 5\n"
    m = read_mesh(write_text(tmp_path / "p.off", text))
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]
    text = "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n"
    m = read_mesh(write_text(tmp_path / "q.off", text))
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_polygon_repeated_corner_is_dropped(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 2 3 4\n"
    m = read_mesh(write_text(tmp_path / "d.obj", text))
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_polygon_with_fewer_than_3_distinct_vertices(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\nf 1 2 1 2\n"
    with raises("line 5: the polygon has fewer than 3 distinct vertices"):
        read_mesh(write_text(tmp_path / "d.obj", text))


def test_face_with_two_vertices(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\nf 1 2\n"
    with raises("d.obj: line 5: a face needs at least 3 vertices, got 2"):
        read_mesh(write_text(tmp_path / "d.obj", text))
    text = "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n2 0 1\n"
    with raises("line 7: a face needs at least 3 vertices, got 2"):
        read_mesh(write_text(tmp_path / "d.off", text))


# ---------------------------------------------------------------- OFF details


def test_off_comments_counts_on_header_line_and_colours(tmp_path):
    text = ("# a comment\n\nOFF 4 2 5 # counts here\n0 0 0\n1 0 0  # c\n1 1 0\n0 1 0\n"
            "3 0 1 2 255 0 0\n3 0 2 3 0.5 0.5 0.5 1\n")
    m = read_mesh(write_text(tmp_path / "c.off", text))
    assert m.V.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3]]
    text = "COFF\n3 1 0\n0 0 0 1 1 1 1\n1 0 0 1 1 1 1\n0 1 1 1 1 1 1\n3 0 1 2\n"
    m = read_mesh(write_text(tmp_path / "coff.off", text))
    assert m.V.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 1]]


# ---------------------------------------------------------------- PLY


PLY_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.5], [0, 1, 0.25]], dtype=np.float64)


def _ply_header(fmt, face_count=2, extra_face_props="", list_decl="list uchar int vertex_indices",
                vertex_count=4, tail=""):
    return (f"ply\nformat {fmt} 1.0\ncomment test\nobj_info x\n"
            f"element vertex {vertex_count}\nproperty float x\nproperty float y\nproperty double z\n"
            "property float nx\nproperty float ny\nproperty float nz\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n"
            f"element face {face_count}\n{extra_face_props}property {list_decl}\n{tail}end_header\n")


def test_ply_ascii_with_extra_properties(tmp_path):
    body = "".join(f"{x} {y} {z} 0 0 1 255 128 0\n" for x, y, z in PLY_V)
    body += "3 0 1 2\n3 0 2 3\n"
    m = read_mesh(write_text(tmp_path / "a.ply", _ply_header("ascii") + body))
    assert np.array_equal(m.V, PLY_V) and m.F.tolist() == [[0, 1, 2], [0, 2, 3]]
    # a quad, a face property before the list, an extra element afterwards
    hdr = _ply_header("ascii", face_count=1, extra_face_props="property uchar flags\n",
                      list_decl="list uint8 uint32 vertex_index",
                      tail="element edge 1\nproperty int vertex1\nproperty int vertex2\n")
    body = "".join(f"{x} {y} {z} 0 0 1 255 128 0\n" for x, y, z in PLY_V) + "7 4 0 1 2 3\n0 1\n"
    m = read_mesh(write_text(tmp_path / "b.ply", hdr + body))
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3]]
    # mixed polygon sizes, records spread over lines
    hdr = _ply_header("ascii", face_count=2)
    body = "".join(f"{x} {y} {z}\n0 0 1 255 128 0\n" for x, y, z in PLY_V) + "4 0 1 2 3\n3\n0 1 2\n"
    with raises("duplicates face"):  # (0,1,2) twice after triangulation: read fine, then rejected
        read_mesh(write_text(tmp_path / "c.ply", hdr + body))
    m = read_mesh(tmp_path / "c.ply", validate=False)
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 2]]


def _vertex_records(endian):
    dt = np.dtype([("x", endian + "f4"), ("y", endian + "f4"), ("z", endian + "f8"),
                   ("n", endian + "f4", (3,)), ("rgb", "u1", (3,))])
    rec = np.zeros(len(PLY_V), dtype=dt)
    rec["x"], rec["y"], rec["z"] = PLY_V.T
    rec["n"] = [0, 0, 1]
    rec["rgb"] = [255, 128, 0]
    return rec.tobytes()


@pytest.mark.parametrize("fmt,endian", [("binary_little_endian", "<"), ("binary_big_endian", ">")])
def test_ply_binary_with_extra_properties(tmp_path, fmt, endian):
    faces = b"".join(struct.pack(endian + "B3i", 3, *f) for f in ([0, 1, 2], [0, 2, 3]))
    data = _ply_header(fmt).encode() + _vertex_records(endian) + faces
    m = read_mesh(write_bytes(tmp_path / "b.ply", data))
    assert np.array_equal(m.V, PLY_V) and m.F.tolist() == [[0, 1, 2], [0, 2, 3]]
    # variable-length lists (a quad and a triangle), ushort indices, a face property
    hdr = _ply_header(fmt, face_count=2, extra_face_props="property float quality\n",
                      list_decl="list uchar ushort vertex_indices")
    faces = (struct.pack(endian + "fB4H", 1.5, 4, 0, 1, 2, 3)
             + struct.pack(endian + "fB3H", 0.5, 3, 1, 3, 2))
    m = read_mesh(write_bytes(tmp_path / "v.ply", hdr.encode() + _vertex_records(endian) + faces),
                  validate=False)
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3], [1, 3, 2]]


def test_ply_binary_list_in_vertex_element_and_other_elements(tmp_path):
    rng = np.random.default_rng(4)
    V = rng.random((4, 3))
    hdr = ("ply\nformat binary_big_endian 1.0\nelement material 2\nproperty uchar r\nproperty double k\n"
           "element vertex 4\nproperty list uchar float uv\nproperty double x\nproperty double y\n"
           "property double z\nelement face 2\nproperty list int int vertex_index\nend_header\n")
    body = struct.pack(">Bd", 1, 2.0) * 2
    for i, v in enumerate(V):
        body += struct.pack(f">B{i}f", i, *range(i)) + struct.pack(">3d", *v)
    body += struct.pack(">4i", 3, 0, 1, 2) + struct.pack(">4i", 3, 0, 2, 3)
    m = read_mesh(write_bytes(tmp_path / "l.ply", hdr.encode() + body))
    assert np.array_equal(bits(m.V), bits(V)) and m.F.tolist() == [[0, 1, 2], [0, 2, 3]]


def write_bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


# ---------------------------------------------------------------- STL


TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_stl_ascii_welds_identical_corners(tmp_path):
    lines = ["solid tet"]
    for f in TET_F:
        lines += ["  facet normal 0 0 0", "    outer loop"]
        lines += [f"      vertex {x:g} {y:g} {z:g}" for x, y, z in TET[f]]
        lines += ["    endloop", "  endfacet"]
    lines.append("endsolid tet")
    m = read_mesh(write_text(tmp_path / "t.stl", "\n".join(lines) + "\n"))
    assert m.n_vertices == 4 and m.n_faces == 4
    V2, F2 = first_appearance(TET, TET_F)
    assert np.array_equal(m.V, V2) and np.array_equal(m.F, F2)  # numbered by first appearance
    assert m.V.tolist() == [[0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1]]


def test_stl_binary_welds_identical_corners(tmp_path):
    tri = np.zeros(4, dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    tri["v"] = TET[TET_F][[1, 0, 2, 3]]  # a different first-appearance order than TET's
    header = b"solid but actually binary".ljust(80, b" ")
    data = header + struct.pack("<I", 4) + tri.tobytes()
    m = read_mesh(write_bytes(tmp_path / "b.stl", data))
    V2, F2 = first_appearance(TET, TET_F[[1, 0, 2, 3]])
    assert np.array_equal(m.V, V2) and np.array_equal(m.F, F2)
    assert m.n_vertices == 4


def test_stl_weld_is_bitwise(tmp_path):
    # 1 and 1.0000000000000002 differ in the last bit: two vertices, not one
    text = ("solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
            "endloop\nendfacet\nfacet normal 0 0 1\nouter loop\nvertex 1 0 0\nvertex 1.0000000000000002 1 0\n"
            "vertex 0 1 0\nendloop\nendfacet\nendsolid s\n")
    m = read_mesh(write_text(tmp_path / "w.stl", text))
    assert m.n_vertices == 4 and m.F.tolist() == [[0, 1, 2], [1, 3, 2]]


# ---------------------------------------------------------------- planar


def test_planar_detection(tmp_path):
    V, F = grid(4, seed=None)
    assert read_mesh(_w(tmp_path / "p.obj", V, F)).planar
    V3, _ = grid(4, seed=1)
    assert not read_mesh(_w(tmp_path / "q.obj", V3, F)).planar
    P = V[:, :2]
    V2, F2 = validate_mesh(P, F)
    assert V2.shape == (16, 3) and not V2[:, 2].any() and V2.dtype == np.float64
    m = Mesh.from_arrays(P, F.astype(float))
    assert m.planar and m.V.shape == (16, 3) and m.F.dtype == np.int64
    assert Mesh(P, F).planar
    V4 = V.copy()
    V4[:, 2] = -0.0
    assert Mesh(V4, F).planar
    V4[5, 2] = 1e-300
    assert not Mesh(V4, F).planar


def _w(path, V, F):
    write_mesh(path, V, F)
    return path


# ---------------------------------------------------------------- file errors


def test_missing_file(tmp_path):
    with raises(f"file not found: {tmp_path / 'nope.obj'}"):
        read_mesh(tmp_path / "nope.obj")


def test_directory(tmp_path):
    (tmp_path / "d.obj").mkdir()
    with raises("d.obj: is a folder, not a mesh file"):
        read_mesh(tmp_path / "d.obj")


def test_unreadable(tmp_path, monkeypatch):
    path = write_text(tmp_path / "x.obj", "v 0 0 0\n")

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(mesh_mod, "open", denied, raising=False)
    with raises("x.obj: cannot read the file (Permission denied)"):
        read_mesh(path)


def test_empty_file(tmp_path):
    for ext in ("obj", "off", "ply", "stl"):
        with raises(f"e.{ext}: the file is empty"):
            read_mesh(write_bytes(tmp_path / f"e.{ext}", b""))


def test_unknown_extension(tmp_path):
    with raises("m.xyz: unknown mesh file extension '.xyz'; supported: .obj, .off, .ply, .stl"):
        read_mesh(write_text(tmp_path / "m.xyz", "v 0 0 0\n"))
    with raises("no file extension; supported: .obj, .off, .ply, .stl"):
        read_mesh(write_text(tmp_path / "m", "v 0 0 0\n"))


def test_extension_is_case_insensitive(tmp_path):
    V, F = icosahedron()
    write_mesh(tmp_path / "I.OBJ", V, F)
    assert read_mesh(tmp_path / "I.OBJ").n_faces == 20


@pytest.mark.parametrize("ext", ["obj", "off", "ply", "stl"])
def test_binary_garbage(tmp_path, ext):
    data = np.random.default_rng(7).integers(0, 256, 5000, dtype=np.uint8).tobytes()
    with pytest.raises(MeshError, match=rf"g\.{ext}: .*(binary|not a PLY|truncated)"):
        read_mesh(write_bytes(tmp_path / f"g.{ext}", data))


def test_text_garbage(tmp_path):
    with raises("x.off: line 1: expected the 'OFF' header, got 'hello world'"):
        read_mesh(write_text(tmp_path / "x.off", "hello world\n1 2 3\n"))
    with raises("x.obj: no vertices (no 'v' lines)"):
        read_mesh(write_text(tmp_path / "x.obj", "hello world\n1 2 3\n"))
    with raises("not a PLY file"):
        read_mesh(write_text(tmp_path / "x.ply", "hello world\n"))
    with raises("x.stl: too short for a binary STL"):
        read_mesh(write_text(tmp_path / "x.stl", "hello world\n"))


def test_unparseable_numbers(tmp_path):
    with raises("u.obj: line 3: vertex coordinate 'abc' is not a number"):
        read_mesh(write_text(tmp_path / "u.obj", "v 0 0 0\nv 1 0 0\nv 1 abc 0\nf 1 2 3\n"))
    with raises("u.off: line 4: vertex coordinate '1,5' is not a number"):
        read_mesh(write_text(tmp_path / "u.off", "OFF\n3 1 0\n0 0 0\n1,5 0 0\n0 1 0\n3 0 1 2\n"))
    with raises("u.off: line 6: face entry 'x' is not a number"):
        read_mesh(write_text(tmp_path / "u.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 x 2\n"))
    with raises("line 2: expected the counts 'vertices faces edges', got '3 many'"):
        read_mesh(write_text(tmp_path / "u.off", "OFF\n3 many\n"))
    with raises("'vertex' data (line 2 after the header): 'oops' is not a number"):
        read_mesh(write_text(tmp_path / "u.ply", _ply_header("ascii", face_count=1)
                             + "0 0 0 0 0 1 1 1 1\n1 oops 0 0 0 1 1 1 1\n" + "0 0 0 0 0 1 1 1 1\n" * 2
                             + "3 0 1 2\n"))
    with raises("face corner '/2' has no vertex index"):
        read_mesh(write_text(tmp_path / "u.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 /2 3\n"))
    with raises("u.stl: line 4: vertex coordinate 'zero' is not a number"):
        read_mesh(write_text(tmp_path / "u.stl", "solid s\nfacet normal 0 0 1\nouter loop\n"
                             "vertex zero 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid s\n"))


def test_truncated_files(tmp_path):
    with raises("t.off: the file is truncated: the header says 4 vertices and 2 faces, "
                "but it ends after 3 vertices"):
        read_mesh(write_text(tmp_path / "t.off", "OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n"))
    with raises("t.off: the file is truncated: the header says 2 faces, but it ends after 1 faces"):
        read_mesh(write_text(tmp_path / "t.off", "OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n"))
    with raises("no vertex/face counts after the 'OFF' header"):
        read_mesh(write_text(tmp_path / "t.off", "OFF\n"))
    full = _ply_header("binary_little_endian").encode() + _vertex_records("<") + \
        struct.pack("<B3iB3i", 3, 0, 1, 2, 3, 0, 2, 3)
    read_mesh(write_bytes(tmp_path / "ok.ply", full))
    with raises("t.ply: the binary data is too short: it ends inside 'face' record 1 of 2"):
        read_mesh(write_bytes(tmp_path / "t.ply", full[:-3]))
    with raises("t.ply: the binary data is too short: the header says 4 'vertex' records"):
        read_mesh(write_bytes(tmp_path / "t.ply", full[:len(full) - 26 - 40]))
    with raises("the PLY header has no 'end_header' line"):
        read_mesh(write_bytes(tmp_path / "t.ply", full[:60]))
    asc = _ply_header("ascii") + "0 0 0 0 0 1 1 1 1\n" * 4 + "3 0 1 2\n3 0 2"
    with raises("the file is truncated: the header says 2 'face' records, but the data ends in record 1"):
        read_mesh(write_text(tmp_path / "t.ply", asc))
    V, F = icosahedron()
    write_mesh(tmp_path / "ico.stl", V, F)
    text = (tmp_path / "ico.stl").read_text()
    with raises("t.stl: the file is truncated: the ASCII STL has no 'endsolid' line"):
        read_mesh(write_text(tmp_path / "t.stl", text[:text.rindex("endsolid")]))
    with raises("has 2 vertices; STL facets must be triangles (file truncated?)"):
        read_mesh(write_text(tmp_path / "t.stl", text[:text.rindex("   vertex")]))
    tri = np.zeros(4, dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    tri["v"] = TET[TET_F]
    data = b"\0" * 80 + struct.pack("<I", 4) + tri.tobytes()
    with raises("the binary STL is truncated: its header says 4 triangles (284 bytes) but the file has 250"):
        read_mesh(write_bytes(tmp_path / "t.stl", data[:250]))


def test_no_vertices(tmp_path):
    with raises("n.obj: no vertices (no 'v' lines)"):
        read_mesh(write_text(tmp_path / "n.obj", "# nothing\nf 1 2 3\n"))
    with raises("n.off: no vertices (the header says 0)"):
        read_mesh(write_text(tmp_path / "n.off", "OFF\n0 0 0\n"))
    with raises("n.ply: no vertices (the header says 0)"):
        read_mesh(write_text(tmp_path / "n.ply", _ply_header("ascii", vertex_count=0, face_count=0)))
    with raises("mesh has no vertices"):
        validate_mesh(np.zeros((0, 3)), [[0, 1, 2]])


def test_no_faces(tmp_path):
    with raises("n.obj: no faces (no 'f' lines)"):
        read_mesh(write_text(tmp_path / "n.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"))
    with raises("n.off: no faces (the header says 0)"):
        read_mesh(write_text(tmp_path / "n.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n"))
    with raises("n.ply: no faces (no 'face' element)"):
        read_mesh(write_text(tmp_path / "n.ply", "ply\nformat ascii 1.0\nelement vertex 1\n"
                             "property float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n"))
    with raises("n.stl: no faces (the binary STL header says 0 triangles)"):
        read_mesh(write_bytes(tmp_path / "n.stl", b"\0" * 80 + struct.pack("<I", 0)))
    with raises("n.stl: no faces (no 'vertex' lines in the ASCII STL)"):
        read_mesh(write_text(tmp_path / "n.stl", "solid empty\nendsolid empty\n"))
    with raises("mesh has no faces"):
        validate_mesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=int))


def test_ply_header_problems(tmp_path):
    base = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    with raises("the 'vertex' element has no scalar 'z' property"):
        read_mesh(write_text(tmp_path / "h.ply", base + "element face 1\n"
                             "property list uchar int vertex_indices\nend_header\n"))
    with raises("the 'face' element has no 'vertex_indices' list property"):
        read_mesh(write_text(tmp_path / "h.ply", base + "property float z\nelement face 1\n"
                             "property list uchar int corners\nend_header\n"))
    with raises("header line 4: unknown property type 'float128'"):
        read_mesh(write_text(tmp_path / "h.ply", "ply\nformat ascii 1.0\nelement vertex 3\n"
                             "property float128 x\nend_header\n"))
    with raises("unsupported PLY format"):
        read_mesh(write_text(tmp_path / "h.ply", "ply\nformat binary_middle_endian 1.0\nend_header\n"))


# ---------------------------------------------------------------- content errors


def test_nan_and_inf_coordinates(tmp_path):
    with raises("n.obj: vertex 1 (line 2) has a non-finite coordinate (1, nan, 0)"):
        read_mesh(write_text(tmp_path / "n.obj", "v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n"))
    with raises("n.off: vertex 2 (line 5) has a non-finite coordinate (0, 1, inf)"):
        read_mesh(write_text(tmp_path / "n.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 inf\n3 0 1 2\n"))
    V, F = grid(3)
    V[4, 0] = -np.inf
    with raises("vertex 4 has a non-finite coordinate (-inf, "):
        validate_mesh(V, F)


def test_index_out_of_range_or_negative(tmp_path):
    verts = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    with raises("o.obj: line 5: vertex index 9 is out of range (the file has 3 vertices; OBJ indices are 1-based)"):
        read_mesh(write_text(tmp_path / "o.obj", verts + "f 1 2 3\nf 1 2 9\n"))
    with raises("o.obj: line 4: vertex index 0 is invalid (OBJ indices start at 1)"):
        read_mesh(write_text(tmp_path / "o.obj", verts + "f 0 1 2\n"))
    with raises("o.obj: line 4: relative vertex index -4 points before the first vertex"):
        read_mesh(write_text(tmp_path / "o.obj", verts + "f -1 -2 -4\n"))
    with raises("o.off: face 1 (line 7) references vertex 3, but there are only 3 vertices (valid indices are 0..2)"):
        read_mesh(write_text(tmp_path / "o.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 2 3\n"))
    with raises("o.off: face 0 (line 6) has a negative vertex index -1"):
        read_mesh(write_text(tmp_path / "o.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 -1\n"))
    V, F = grid(3)
    F[2, 1] = 9
    with raises("face 2 references vertex 9, but there are only 9 vertices (valid indices are 0..8)"):
        validate_mesh(V, F)
    F[2, 1] = -3
    with raises("face 2 has a negative vertex index -3"):
        validate_mesh(V, F)
    with raises("references vertex 18446744073709551615"):
        validate_mesh(V, np.array([[0, 1, 2], [0, 1, 2**64 - 1]], dtype=np.uint64))


def test_non_integer_indices(tmp_path):
    verts = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    with raises("i.obj: line 4: face vertex index '2.5' is not an integer"):
        read_mesh(write_text(tmp_path / "i.obj", verts + "f 1 2.5 3\n"))
    with raises("i.obj: line 4: face vertex index 'two' is not a number"):
        read_mesh(write_text(tmp_path / "i.obj", verts + "f 1 two 3\n"))
    with raises("i.off: line 6: vertex index 1.5 is not an integer"):
        read_mesh(write_text(tmp_path / "i.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n"))
    V, F = grid(3)
    Ff = F.astype(float)
    Ff[3, 2] = 1.5
    with raises("face 3 has a non-integer vertex index 1.5"):
        validate_mesh(V, Ff)
    Ff[3, 2] = np.nan
    with raises("face 3 has a non-integer vertex index nan"):
        validate_mesh(V, Ff)
    V2, F2 = validate_mesh(V, F.astype(float))  # integral floats are fine
    assert F2.dtype == np.int64 and np.array_equal(F2, F)


def test_index_degenerate_face(tmp_path):
    with raises("d.obj: face 1 (line 6) uses vertex 2 twice (vertices 0, 2, 2); a triangle needs 3 different vertices"):
        read_mesh(write_text(tmp_path / "d.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n\nf 1 3 3\n"))
    V, F = grid(3)
    F[1] = [4, 4, 5]
    with raises("face 1 uses vertex 4 twice (vertices 4, 4, 5)"):
        validate_mesh(V, F)
    m = read_mesh(tmp_path / "d.obj", validate=False)  # quality checks can be skipped
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 2]]


def test_zero_area_face(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n"
    with raises("z.obj: face 1 (line 6) has zero area (vertices 0, 1, 3); cotangent weights would be infinite"):
        read_mesh(write_text(tmp_path / "z.obj", text))
    # distinct indices, coincident positions
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0]], dtype=float)
    validate_mesh(V, [[0, 1, 2], [1, 2, 3]])  # same positions as face 0, but not flat
    with raises("face 1 has zero area (vertices 0, 3, 1); cotangent weights would be infinite"):
        validate_mesh(V, [[0, 1, 2], [0, 3, 1]])
    # nearly collinear: 2*area / longest^2 = 1e-13
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1e-13, 0]])
    for scale in (1.0, 1e200, 1e-200):  # scale-free, no overflow or underflow
        with raises("face 0 has near-zero area (vertices 0, 1, 2; 2*area/longest_edge^2 = 1e-13 <= 1e-12); "
                    "cotangent weights would be infinite"):
            validate_mesh(V * scale, [[0, 1, 2]])
    V[2, 1] = 1e-11  # thin but fine
    validate_mesh(V, [[0, 1, 2]])
    validate_mesh(V * 1e-300, [[0, 1, 2]])


def test_zero_area_face_of_a_polygon_names_its_line(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 1 1 0\nf 1 2 3 4\n"
    with raises("face 0 (from the polygon on line 5) has zero area (vertices 0, 1, 2)"):
        read_mesh(write_text(tmp_path / "z.obj", text))


def test_duplicate_faces(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\nf 3 2 1\n"
    with raises("dup.obj: face 2 (line 7) duplicates face 0 (line 5) (same vertices 0, 1, 2); "
                "duplicate faces are not allowed"):
        read_mesh(write_text(tmp_path / "dup.obj", text))
    V, F = grid(3)
    F = np.concatenate([F, F[[5]]])
    with raises(f"face {len(F) - 1} duplicates face 5"):
        validate_mesh(V, F)


def test_non_manifold_edge(tmp_path):
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with raises("edge (0, 1) is shared by 3 faces (face 0, face 1, face 2); an edge may belong to at most 2 faces"):
        validate_mesh(V, F)
    write_mesh(tmp_path / "nm.off", V, F)
    with raises("nm.off: edge (0, 1) is shared by 3 faces (face 0 (line 8), face 1 (line 9), face 2 (line 10))"):
        read_mesh(tmp_path / "nm.off")


def test_array_shapes_and_dtypes():
    V, F = grid(3)
    with raises("V should have shape (n,3) or (n,2), got (5,4)"):
        validate_mesh(np.zeros((5, 4)), F)
    with raises("V should have shape (n,3) or (n,2), got (9,)"):
        validate_mesh(np.zeros(9), F)
    with raises("F should have shape (m,3), got (2,4)"):
        validate_mesh(V, np.zeros((2, 4), dtype=int))
    with raises("F should hold integer vertex indices, got dtype <U1"):
        validate_mesh(V, np.array([["a", "b", "c"]]))
    with raises("F should hold integer vertex indices, got dtype bool"):
        validate_mesh(V, np.ones((1, 3), dtype=bool))
    with raises("V should hold real numbers, got dtype complex128"):
        validate_mesh(V.astype(complex), F)
    with raises("V is not a rectangular numeric array"):
        validate_mesh([[0, 0, 0], [1, 0]], F)
    with raises("model: V should have shape"):
        validate_mesh(np.zeros((5, 4)), F, name="model")
    V2, F2 = validate_mesh(V.tolist(), F.astype(np.int32).tolist())
    assert V2.dtype == np.float64 and F2.dtype == np.int64 and V2.flags.c_contiguous


def test_mesh_constructor_shape_errors():
    with raises("V should have shape (n,3) or (n,2), got (5,4)"):
        Mesh(np.zeros((5, 4)), np.zeros((1, 3), dtype=int))
    with raises("F should have shape (m,3), got (3,)"):
        Mesh(np.zeros((5, 3)), np.zeros(3, dtype=int))
    with raises("face 0 has zero area"):
        Mesh.from_arrays(np.zeros((3, 3)), [[0, 1, 2]])


@pytest.mark.parametrize("ext", ["obj", "off", "ply", "stl"])
def test_mangled_files_raise_mesh_error_or_load(tmp_path, ext):
    """Random damage to a valid file never escapes as anything but a MeshError."""
    V, F = icosahedron()
    write_mesh(tmp_path / f"base.{ext}", V, F)
    good = (tmp_path / f"base.{ext}").read_bytes()
    rng = np.random.default_rng(42)
    pool = b"0123456789 \n\t-+./eEvfnai#\r\x00\xff"
    for _ in range(60):
        b = bytearray(good)
        for _ in range(int(rng.integers(1, 4))):
            p = int(rng.integers(0, len(b)))
            op = int(rng.integers(0, 4))
            if op == 0:
                b[p] = pool[int(rng.integers(0, len(pool)))]
            elif op == 1:
                del b[p:p + int(rng.integers(1, 12))]
            elif op == 2:
                b[p:p] = rng.integers(0, 256, 3, dtype=np.uint8).tobytes()
            else:
                del b[p:]
        path = write_bytes(tmp_path / f"bad.{ext}", bytes(b))
        try:
            m = read_mesh(path)
        except MeshError as e:
            assert "\n" not in str(e) and str(e).startswith(str(path))
        else:
            assert np.isfinite(m.V).all() and 0 <= m.F.min() and m.F.max() < m.n_vertices


# ---------------------------------------------------------------- writing


def test_write_unknown_extension_and_missing_folder(tmp_path):
    V, F = grid(3)
    with raises("cannot write " + str(tmp_path / "m.vtk") + ": unknown mesh file extension '.vtk'; "
                "supported: .obj, .off, .ply, .stl"):
        write_mesh(tmp_path / "m.vtk", V, F)
    with raises(f"output folder does not exist: {tmp_path / 'nowhere'}"):
        write_mesh(tmp_path / "nowhere" / "m.obj", V, F)
    (tmp_path / "dir.obj").mkdir()
    with raises("it is a folder"):
        write_mesh(tmp_path / "dir.obj", V, F)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.obj"]


@pytest.mark.parametrize("ext", ["obj", "off", "ply", "stl"])
def test_write_failure_leaves_existing_file_untouched(tmp_path, ext):
    V, F = grid(3)
    path = tmp_path / f"keep.{ext}"
    write_mesh(path, V, F)
    before = path.read_bytes()
    bad = V.copy()
    bad[2, 1] = np.nan
    with raises(f"cannot write {path}: vertex 2 has a non-finite coordinate"):
        write_mesh(path, bad, F)
    with raises("cannot write"):
        write_mesh(path, V, F + 100)
    with raises("F should have shape (m,3)"):
        write_mesh(path, V, F[:, :2])
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_write_failure_midway_removes_temp_file(tmp_path, monkeypatch):
    V, F = grid(3)
    path = tmp_path / "keep.obj"
    path.write_text("old contents\n")

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mesh_mod.os, "replace", broken_replace)
    with raises(f"cannot write {path}: No space left on device"):
        write_mesh(path, V, F)
    monkeypatch.undo()

    def broken_writer(V, F):
        yield b"v 0 0 0\n"
        raise KeyboardInterrupt

    monkeypatch.setitem(meshio.WRITERS, ".obj", broken_writer)
    with pytest.raises(KeyboardInterrupt):
        write_mesh(path, V, F)
    assert path.read_text() == "old contents\n"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.obj"]


def test_write_keeps_mode_and_honours_umask(tmp_path):
    V, F = grid(3)
    path = tmp_path / "m.obj"
    old = os.umask(0o022)
    try:
        write_mesh(path, V, F)
        assert (path.stat().st_mode & 0o777) == 0o644
        os.chmod(path, 0o600)
        write_mesh(path, V, F)
        assert (path.stat().st_mode & 0o777) == 0o600
    finally:
        os.umask(old)


def test_write_2d_vertices(tmp_path):
    V, F = grid(3, seed=None)
    write_mesh(tmp_path / "p.off", V[:, :2], F)
    m = read_mesh(tmp_path / "p.off")
    assert m.planar and np.array_equal(m.V, V)


# ---------------------------------------------------------------- the shared test meshes


def test_shared_meshes_match_sources_table_and_igl():
    if not MESH_DIR.is_dir():
        pytest.skip(f"shared test meshes not found at {MESH_DIR}")
    igl = pytest.importorskip("igl")
    found = sorted(p.name for p in MESH_DIR.iterdir() if p.suffix in (".obj", ".off", ".ply", ".stl"))
    assert found == sorted(SHARED), "shared/meshes differs from the SOURCES.md table"
    for name, (nv, nf, planar) in SHARED.items():
        m = read_mesh(MESH_DIR / name)
        assert (m.n_vertices, m.n_faces) == (nv, nf), name
        assert m.planar == planar, name
        assert m.unreferenced.size == 0, name
        V, F = igl.read_triangle_mesh(str(MESH_DIR / name))
        assert np.array_equal(m.V, V), f"{name}: V differs from igl.read_triangle_mesh"
        assert np.array_equal(m.F, F), f"{name}: F differs from igl.read_triangle_mesh"
