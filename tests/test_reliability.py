"""The catalogue of bad inputs (issue 7, item 1), entry point by entry point.

read_mesh's own parsing cases are in tests/test_mesh.py; here the same classes of input go
through the array entry points (LocalizedField, Deformer, GlobalField, build_energy, merge),
every lqh command (in-process, plus one real process), and the app's headless script mode.
docs/reliability.md is the table of what each case does; each row names its test here.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lqh
from lqh.cli.main import main
from lqh.deform.deformer import Deformer
from lqh.errors import InputError, MeshError
from lqh.core.shapes import merge_demo_pair

ROOT = Path(__file__).resolve().parents[1]
V0, F0 = lqh.icosphere(2)                   # 162 vertices, 320 faces
N0 = len(V0)


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(err, prefix="lqh: error: "):
    assert err.startswith(prefix), err
    assert err.count("\n") == 1 and "Traceback" not in err, err


# ---------------------------------------------------------------------------------------------
# bad arrays through the library
# ---------------------------------------------------------------------------------------------


def _bad_arrays():
    V, F = V0.copy(), F0.copy()
    nan = V.copy(); nan[7, 1] = np.nan
    inf = V.copy(); inf[7, 2] = -np.inf
    out = F.copy(); out[3, 2] = N0
    neg = F.copy(); neg[3, 0] = -2
    flt = F.astype(float); flt[3, 1] += 0.5
    zero = V.copy(); zero[F[0, 2]] = 0.5 * (zero[F[0, 0]] + zero[F[0, 1]])
    rep = F.copy(); rep[0, 2] = rep[0, 0]
    nme = np.vstack([F, [[F[0, 0], F[0, 1], N0]]])
    return [
        ("nan", nan, F, "vertex 7 has a non-finite coordinate"),
        ("inf", inf, F, "vertex 7 has a non-finite coordinate"),
        ("index out of range", V, out, f"references vertex {N0}, but there are only {N0} vertices"),
        ("negative index", V, neg, "negative vertex index -2"),
        ("float index", V, flt, "non-integer vertex index"),
        ("string index", V, F.astype(str), "integer vertex indices"),
        ("quads", V, np.hstack([F, F[:, :1]]), "F should have shape (m,3), got (320,4)"),
        ("duplicate face", V, np.vstack([F, F[[5], ::-1]]), "duplicates face 5"),
        ("zero-area face", zero, F, "face 0 has zero area"),
        ("repeated vertex", V, rep, "uses vertex"),
        ("non-manifold edge", np.vstack([V, [[2.0, 2.0, 2.0]]]), nme, "not edge-manifold"),
        ("no vertices", np.zeros((0, 3)), F, "mesh has no vertices"),
        ("no faces", V, np.zeros((0, 3), dtype=int), "mesh has no faces"),
    ]


BAD_ARRAYS = _bad_arrays()


@pytest.mark.parametrize("name,V,F,msg", BAD_ARRAYS, ids=[c[0] for c in BAD_ARRAYS])
@pytest.mark.parametrize("entry", ["LocalizedField", "Deformer", "GlobalField", "build_energy", "merge"])
def test_bad_arrays_are_one_line_mesh_errors(entry, name, V, F, msg):
    with pytest.raises(MeshError) as info:
        if entry == "LocalizedField":
            lqh.LocalizedField(V, F).solve([1], [1.0], 1e3)
        elif entry == "Deformer":
            Deformer(V, F).set_handles([[1]]).deform(offsets=[[0, 0, 0.1]], lam=1e3)
        elif entry == "GlobalField":
            lqh.GlobalField(V, F).solve([1], [1.0])
        elif entry == "build_energy":
            lqh.build_energy(V, F)
        else:
            body, _ = merge_demo_pair()
            lqh.merge((V, F), body)
    assert msg in str(info.value) and "\n" not in str(info.value)


def test_validated_arrays_are_not_checked_twice_but_mutated_ones_are(tmp_path):
    p = tmp_path / "s.obj"
    lqh.write_mesh(p, V0, F0)
    m = lqh.read_mesh(p)
    from lqh.core.mesh import is_known_valid
    assert is_known_valid(m.V, m.F)
    m.V[3] = np.nan                                   # the cheap checks always run
    with pytest.raises(MeshError, match="vertex 3 has a non-finite"):
        lqh.LocalizedField(m.V, m.F)
    assert not is_known_valid(m.V.copy(), m.F)        # a new array is a new mesh


# ---------------------------------------------------------------------------------------------
# accepted inputs with a defined behaviour
# ---------------------------------------------------------------------------------------------


def two_spheres():
    return np.vstack([V0, V0 + [3.0, 0, 0]]), np.vstack([F0, F0 + N0])


def test_several_components_the_others_stay_exactly_zero():
    V, F = two_spheres()
    res = lqh.LocalizedField(V, F).solve([0], [1.0], 1.0)          # small lam: the whole first sphere moves
    assert res.status == "solved" and len(res.support) == N0
    assert np.all(res.u[N0:] == 0)
    assert np.all(lqh.GlobalField(V, F).solve([0, 5], [1.0, 0.0])[N0:] == 0)
    for mode in ("grouped", "paper", "field", "global"):
        d = Deformer(V, F, mode=mode).set_handles([[0]])
        r = d.deform(offsets=[[0.1, 0.2, 0.3]], lam=None if mode == "global" else 1.0)
        assert r.ok, mode
        assert np.array_equal(r.V[N0:], V[N0:]), mode                # bit for bit
        if mode == "global":                                           # no fixed vertices: a rigid move
            np.testing.assert_allclose(r.U[:N0], np.tile([0.1, 0.2, 0.3], (N0, 1)), atol=1e-9)
    # a handle on each component: each follows its own
    res = lqh.LocalizedField(V, F).solve([0, N0 + 5], [1.0, -1.0], 1e4)
    assert res.ok and res.u[:N0].max() > 0 and res.u[N0:].min() < 0


def test_unreferenced_vertices_stay_zero_and_cannot_be_handles():
    V = np.vstack([V0, [[5.0, 5.0, 5.0]]])
    res = lqh.LocalizedField(V, F0).solve([0], [1.0], 1.0)
    assert res.ok and res.u[N0] == 0
    r = Deformer(V, F0).set_handles([[0]]).deform(offsets=[[0, 0, 0.2]], lam=1.0)
    assert np.array_equal(r.V[N0], V[N0])
    with pytest.raises(InputError, match=f"vertex {N0} belongs to no face"):
        lqh.LocalizedField(V, F0).solve([N0], [1.0], 1.0)
    with pytest.raises(InputError, match=f"vertex {N0} belongs to no face"):
        Deformer(V, F0).set_handles([[N0]]).deform(offsets=[[0, 0, 0.2]], lam=1.0)


def test_inconsistent_orientation_gives_the_same_field():
    F = F0.copy()
    F[::3] = F[::3, ::-1]                            # every third face flipped
    a = lqh.LocalizedField(V0, F0).solve([0], [1.0], 3e4)
    b = lqh.LocalizedField(V0, F).solve([0], [1.0], 3e4)
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.support, b.support)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-12, atol=1e-14)


def test_non_manifold_vertex_is_accepted_and_certified():
    """Two spheres sharing one vertex (a bow tie): edge-manifold, so accepted; the field crosses it."""
    F2 = np.where(F0 == 0, 0, F0 + N0 - 1)
    V = np.vstack([V0, (-V0[1:]) + 2 * V0[0]])      # mirror through vertex 0: they touch only there
    F = np.vstack([F0, F2[:, ::-1]])
    lqh.validate_mesh(V, F)
    res = lqh.LocalizedField(V, F).solve([5], [1.0], 1.0)
    assert res.status == "solved"
    assert res.u[N0:].any()                          # the shared vertex joins the components


@pytest.mark.parametrize("energy", ["biharmonic", "harmonic"])
@pytest.mark.parametrize("aspect", [1e-1, 1e-3, 1e-5])
def test_needle_triangles_are_accepted_and_the_status_is_honest(energy, aspect):
    """Needles pass the zero-area check (2*area/longest^2 >> 1e-12) and are solved. The biharmonic
    system's condition grows like aspect^-4: certified to tol down to 1:1000 needles; at 1:10^5
    the classic residual is above tol, within the rounding floor of the gradient (docs/method.md),
    so certified at the floor, and says so (never "solved" beyond the floor)."""
    from lqh.core.energy import kkt_certificate, kkt_residual
    V, F = lqh.grid(6, 6)
    V = V.copy()
    V[:, 1] *= aspect
    field = lqh.LocalizedField(V, F, energy=energy)
    res = field.solve([0], [1.0], 10.0)
    prob = field.problem([0], [1.0], 10.0)
    whole = kkt_residual(prob.Q, prob.w, prob.lam, res.u, prob.free)
    assert res.ok == kkt_certificate(prob.Q, prob.w, prob.lam, res.u, prob.free).certifies(res.tol)
    assert res.certified_by_floor == (res.ok and whole > res.tol)
    if energy == "harmonic" or aspect >= 1e-3:
        assert res.status == "solved" and whole <= res.tol
    else:
        assert res.status == "solved" and res.certified_by_floor and res.kkt_floor > whole > res.tol


def test_handles_covering_the_whole_mesh_or_none():
    field = lqh.LocalizedField(V0, F0)
    vals = np.linspace(-1, 1, N0)
    res = field.solve(np.arange(N0), vals, 1e3)
    assert res.status == "solved" and np.array_equal(res.u, vals) and res.kkt_residual == 0
    d = Deformer(V0, F0).set_handles([np.arange(N0)])
    r = d.deform(offsets=[[0, 0, 0.5]], lam=1e3)
    assert r.ok and np.array_equal(r.V, V0 + [0, 0, 0.5])
    for bad in ([], np.zeros(0, dtype=int)):
        with pytest.raises(InputError, match="at least one handle"):
            field.solve(bad, [], 1e3)
        with pytest.raises(InputError, match="at least one handle"):
            Deformer(V0, F0).set_handles([bad])


@pytest.mark.parametrize("lam,msg", [(0.0, "lam must be positive"), (-1.0, "lam must be positive"),
                                     (float("nan"), "lam must be positive"), (float("inf"), "lam must be positive"),
                                     ("abc", "lam must be a positive number")])
def test_bad_lam_everywhere(lam, msg, tmp_path, capsys):
    with pytest.raises(InputError, match=msg):
        lqh.LocalizedField(V0, F0).solve([0], [1.0], lam)
    with pytest.raises(InputError, match=msg):
        Deformer(V0, F0).set_handles([[0]]).deform(offsets=[[0, 0, 0.1]], lam=lam)
    if isinstance(lam, float):
        p = tmp_path / "s.obj"
        lqh.write_mesh(p, V0, F0)
        code, _, err = run(capsys, "field", p, "--handles", "0", "--lam", repr(lam))
        assert code == 2 and msg in err
        one_line_error(err)
        out = tmp_path / "d.obj"
        code, _, err = run(capsys, "deform", p, "--handle", "0", "--offset", "0", "0", "0.1", "--lam", repr(lam),
                           "-o", out)
        assert code == 2 and msg in err and not out.exists()
        one_line_error(err)


def test_huge_and_tiny_lam():
    field = lqh.LocalizedField(V0, F0)
    res = field.solve([0], [1.0], 1e300)             # nothing but the handle
    assert res.status == "solved" and np.array_equal(res.support, [0])
    res = field.solve([0], [1.0], 1e-300)            # below round-off: honest about it
    assert res.status in ("solved", "solved_fallback", "inaccurate")
    if not res.ok:
        assert res.kkt_residual > res.tol
    r = Deformer(V0, F0).set_handles([[0]]).deform(offsets=[[0, 0, 0.1]], lam=1e300)
    assert r.ok and np.array_equal(r.support, [0])


# ---------------------------------------------------------------------------------------------
# bad files through every command
# ---------------------------------------------------------------------------------------------

GOOD = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.5\nf 1 2 3\nf 2 4 3\n"
BAD_FILES = {
    "empty.obj": (b"", "the file is empty"),
    "truncated.off": (b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n", "truncated"),
    "garbage.obj": (bytes(range(256)) * 8, ""),
    "garbage.ply": (b"\x00\xff\x13" * 300, ""),
    "mesh.txt": (GOOD.encode(), "unknown mesh file extension '.txt'"),
    "nan.obj": (GOOD.replace("v 1 1 0.5", "v 1 nan 0.5").encode(), "non-finite coordinate"),
    "range.obj": (GOOD.replace("f 2 4 3", "f 2 9 3").encode(), "vertex index 9 is out of range"),
    "float.off": (b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 .5\n3 0 1 2\n3 1 3.5 2\n", "not an integer"),
    "duplicate.obj": ((GOOD + "f 3 2 1\n").encode(), "duplicates face 0"),
    "zeroarea.obj": (GOOD.replace("v 1 1 0.5", "v 0.5 0.5 0").encode(), "zero area"),
    "nonmanifold.obj": ((GOOD + "v 0.5 0.5 3\nf 2 3 5\n").encode(), "not edge-manifold"),
}


@pytest.mark.parametrize("fname", sorted(BAD_FILES))
@pytest.mark.parametrize("command", ["field", "deform", "merge-source", "merge-target", "bench"])
def test_bad_files_every_command_exit_2_one_line_output_untouched(command, fname, tmp_path, capsys):
    data, msg = BAD_FILES[fname]
    bad = tmp_path / fname
    bad.write_bytes(data)
    good = tmp_path / "good.obj"
    good.write_text(GOOD)
    out = tmp_path / ("out.npy" if command == "field" else "out.obj")
    out.write_bytes(b"previous result")
    argv = {"field": ["field", bad, "--handles", "0", "--lam", "10", "-o", out],
            "deform": ["deform", bad, "--handle", "0", "--offset", "0", "0", "0.1", "-o", out],
            "merge-source": ["merge", bad, good, "-o", out],
            "merge-target": ["merge", good, bad, "-o", out],
            "bench": ["bench", bad, "--quick"]}[command]
    code, stdout, err = run(capsys, *argv)
    assert code == 2
    one_line_error(err)
    assert fname in err and msg in err
    assert out.read_bytes() == b"previous result"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]   # no temporary left behind


def test_quads_and_polygons_are_fan_triangulated_by_every_reader_path(tmp_path, capsys):
    quad = tmp_path / "quad.obj"
    quad.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\nf 1 2 3 4\nf 2 5 6 3\n")
    code, stdout, err = run(capsys, "field", quad, "--handles", "0", "--lam", "1", "--json")
    assert code == 0, err
    assert json.loads(stdout)["n_faces"] == 4
    out = tmp_path / "d.obj"
    code, _, err = run(capsys, "deform", quad, "--handle", "0", "--offset", "0", "0.1", "--lam", "1", "-o", out)
    assert code == 0, err
    assert lqh.read_mesh(out).n_faces == 4


def test_isolated_vertex_as_handle_on_the_cli(tmp_path, capsys):
    p = tmp_path / "iso.obj"
    p.write_text(GOOD + "v 9 9 9\n")
    code, _, err = run(capsys, "field", p, "--handles", "4")
    assert code == 2 and "vertex 4 belongs to no face" in err
    one_line_error(err)
    code, _, err = run(capsys, "field", p, "--handles", "7")
    assert code == 2 and "out of range" in err


def test_a_real_process_prints_no_traceback(tmp_path):
    bad = tmp_path / "garbage.stl"
    bad.write_bytes(b"solid x\n facet normal 0 0 0\n  outer loop\n   vertex 0 0 0\n")
    for argv in (["field", str(bad), "--handles", "0"], ["figures", "--out", str(bad)]):
        p = subprocess.run([sys.executable, "-m", "lqh", *argv], capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        one_line_error(p.stderr)


# ---------------------------------------------------------------------------------------------
# the app: mesh load and session files, through the headless script mode
# ---------------------------------------------------------------------------------------------


def run_app(tmp_path, actions, mesh, extra=()):
    script = tmp_path / f"script{len(list(tmp_path.glob('script*.json')))}.json"
    script.write_text(json.dumps(actions))
    cmd = [sys.executable, str(ROOT / "app.py"), str(mesh), "--headless", "--script", str(script),
           "--size", "320", "240", *map(str, extra)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    return p.returncode, p.stdout, p.stderr


def test_app_refuses_a_bad_start_mesh_in_one_line(tmp_path):
    bad = tmp_path / "nan.obj"
    bad.write_bytes(BAD_FILES["nan.obj"][0])
    code, _, err = run_app(tmp_path, [], bad)
    assert code == 2 and "non-finite coordinate" in err
    one_line_error(err, "lqh-app: error: ")


def test_app_load_of_bad_files_and_a_session_for_a_mesh_changed_in_place(tmp_path):
    """One app process: a garbage file and a zero-area mesh are refused and the current mesh is
    kept; then a session is saved, its mesh file is overwritten with other coordinates, and a
    new process refuses the session by its hash (same path, different mesh)."""
    mesh = tmp_path / "s.obj"
    lqh.write_mesh(mesh, V0, F0)
    for fname in ("garbage.obj", "zeroarea.obj"):
        bad = tmp_path / fname
        bad.write_bytes(BAD_FILES[fname][0])
        code, _, err = run_app(tmp_path, [{"load": str(bad)}], mesh)
        assert code == 2 and "kept the current mesh" in err and fname in err
        one_line_error(err, "lqh-app: error: ")
    s = tmp_path / "s.json"
    code, _, err = run_app(tmp_path, [{"select": [3]}, {"wait": "solve"}, {"save_session": str(s)}], mesh)
    assert code == 0, err
    lqh.write_mesh(mesh, V0 * 1.001, F0)             # the same file, changed since the session was saved
    code, _, err = run_app(tmp_path, [], mesh, ["--session", s])
    assert code == 2 and "different mesh" in err
    one_line_error(err, "lqh-app: error: ")
    s.write_text(s.read_text()[:40])                 # a truncated session file
    code, _, err = run_app(tmp_path, [], mesh, ["--session", s])
    assert code == 2 and "not valid JSON" in err
    one_line_error(err, "lqh-app: error: ")
