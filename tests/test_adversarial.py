"""The defects adversarial testing of every command found (issue 20), one test (or more) each.

Each test states the case, runs the command as a user would (in-process through
``lqh.cli.main.main``, or as a real process where signals or tracebacks
matter), and checks the contract: one line and exit 2, or a certified correct
answer; no traceback; no file replaced by a failed run; no temporary left.
docs/reliability.md names these tests.
"""
import json
import os
import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import lqh
from lqh.cli.main import main
from lqh.core.energy import build_energy
from lqh.deform.deformer import Deformer

ROOT = Path(__file__).resolve().parents[1]
V0, F0 = lqh.icosphere(2)                   # 162 vertices, 320 faces


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(err, prefix="lqh: error: "):
    assert err.startswith(prefix), err
    assert err.count("\n") == 1 and "Traceback" not in err, err


def snapshot(folder):
    """Every file in ``folder`` (names and bytes), to check that a failed run changed nothing."""
    return {p.name: p.read_bytes() for p in sorted(Path(folder).iterdir()) if p.is_file()}


# ---------------------------------------------------------------------------------------------
# 1. extreme coordinate scales: the same field, or a one-line refusal
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("scale", [1e80, 1e-80, 1e95, 1e-95])
def test_field_is_the_same_at_extreme_scales(scale, tmp_path, capsys):
    """An icosphere scaled by 1e80 used to give support 1, objective NaN and KKT 0 ("solved")."""
    unit, big = tmp_path / "unit.obj", tmp_path / "big.obj"
    lqh.write_mesh(unit, V0, F0)
    lqh.write_mesh(big, V0 * scale, F0)
    outs = []
    for path, npy in ((unit, tmp_path / "u1.npy"), (big, tmp_path / "u2.npy")):
        code, out, err = run(capsys, "field", path, "--handles", 0, "--lam", "1e4", "--json", "-o", npy)
        assert code == 0 and err == "", err
        outs.append((json.loads(out), np.load(npy)))
    (r1, u1), (r2, u2) = outs
    assert r1["support_size"] == 31 and r2["support_size"] == 31
    assert np.isfinite(r2["objective"]) and abs(r2["objective"] - r1["objective"]) <= 1e-9 * r1["objective"]
    assert np.array_equal(np.flatnonzero(u1), np.flatnonzero(u2))
    assert np.abs(u1 - u2).max() <= 1e-9
    # an independent check of the scaled field: the KKT conditions of the unit-scale energy
    E = build_energy(V0, F0)
    free = np.setdiff1d(np.arange(len(V0)), [0])
    g = 2 * (E.Q @ u2)
    lw = 1e4 * E.w
    nz = u2 != 0
    r = np.where(nz, np.abs(g + lw * np.sign(u2)) / lw, np.maximum(np.abs(g) - lw, 0) / lw)[free]
    assert r.max() <= 1e-6


@pytest.mark.parametrize("scale", [1e-150, 1e-200, 1e150, 1e200])
@pytest.mark.parametrize("command", ["field", "deform"])
def test_scales_beyond_float64_areas_are_refused_in_one_line(scale, command, tmp_path, capsys):
    """At 1e-150 field ended in an OSQPException traceback, and deform said "lam ... got nan"."""
    mesh = tmp_path / "m.obj"
    lqh.write_mesh(mesh, V0 * scale, F0)
    out = tmp_path / ("out.npy" if command == "field" else "out.obj")
    out.write_bytes(b"old")
    args = (["--handles", 0] if command == "field" else ["--handle", 0, "--offset", 0, 0, scale * 0.1])
    before = snapshot(tmp_path)
    code, _, err = run(capsys, command, mesh, *args, "-o", out)
    assert code == 2
    one_line_error(err)
    assert "bounding-box diagonal" in err and "rescale the mesh" in err
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("mode", ["paper", "grouped"])
def test_deform_is_the_same_at_extreme_scales(mode):
    """deform --mode paper --lam 1e3 of a mesh scaled by 1e80 used to solve "nothing" and not move."""
    off = np.array([0.0, 0.0, 0.1])
    Us = []
    for s in (1.0, 1e80, 1e-80):
        d = Deformer(V0 * s, F0, mode=mode)
        d.set_handles([[5]])
        d.move(0, off * s)
        res = d.deform(lam=1e3 if mode == "paper" else None, radius=None if mode == "paper" else 0.25)
        assert res.ok and res.moved_vertices > 1
        Us.append(res.U / s)
    for U in Us[1:]:
        assert np.array_equal(np.flatnonzero(np.any(U, axis=1)), np.flatnonzero(np.any(Us[0], axis=1)))
        assert np.abs(U - Us[0]).max() <= 1e-9 * np.abs(Us[0]).max()


def test_face_areas_and_operators_do_not_overflow():
    from lqh.core.geometry import face_areas
    from lqh.core.operators import cotangent_laplacian, mass_matrix
    a1 = face_areas(V0, F0)
    L1, M1 = cotangent_laplacian(V0, F0), mass_matrix(V0, F0).diagonal()
    for s in (1e-150, 1e150):
        assert np.allclose(face_areas(V0 * s, F0) / s / s, a1, rtol=1e-12)
        assert abs(cotangent_laplacian(V0 * s, F0) - L1).max() <= 1e-12 * abs(L1).max()
        assert np.allclose(mass_matrix(V0 * s, F0).diagonal() / s / s, M1, rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# 7. messages that say what happened
# ---------------------------------------------------------------------------------------------


def test_lam_too_large_for_the_drag_names_the_users_value(tmp_path, capsys):
    """deform --lam 1e308 said "lam must be positive and finite, got inf", a value never given."""
    mesh = tmp_path / "m.obj"
    lqh.write_mesh(mesh, V0, F0)
    code, _, err = run(capsys, "deform", mesh, "--handle", 0, "--offset", 1, 0, 0, "--lam", "1e308",
                       "-o", tmp_path / "o.obj")
    assert code == 2
    one_line_error(err)
    assert "lam 1e+308 is too large" in err and "inf" not in err
    assert not (tmp_path / "o.obj").exists()


def test_a_face_with_a_huge_vertex_is_not_called_zero_area():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1e300, 0], [1, 1, 0.0]])
    F = np.array([[0, 1, 2], [1, 3, 2]])
    with pytest.raises(lqh.MeshError) as e:
        lqh.validate_mesh(V, F)
    msg = str(e.value)
    assert "near-zero area" in msg and "= 1e-300" in msg and "has zero area" not in msg


def test_cli_help_says_one_value_applies_to_every_handle(capsys):
    with pytest.raises(SystemExit):
        main(["field", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "one value applies to every handle" in text


# ---------------------------------------------------------------------------------------------
# 9. no noise on a successful run
# ---------------------------------------------------------------------------------------------


def test_huge_offsets_print_no_warnings_and_a_finite_displacement(tmp_path):
    """Offsets of 1e200 printed numpy RuntimeWarnings and "max displacement inf"."""
    mesh = tmp_path / "m.obj"
    lqh.write_mesh(mesh, V0, F0)
    p = subprocess.run([sys.executable, "-m", "lqh", "deform", str(mesh), "--handle", "0", "--offset", "1e200",
                        "0", "0", "-o", str(tmp_path / "o.obj"), "--json"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    res = json.loads(p.stdout)
    assert res["status"] == "solved" and res["max_displacement"] == pytest.approx(1e200, rel=1e-12)


def test_max_displacement_and_drag_size_do_not_overflow():
    d = Deformer(V0, F0)
    d.set_handles([[0]])
    d.move(0, [1e200, 1e200, 0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = d.deform(radius=0.25)
    assert res.ok and res.max_displacement == pytest.approx(np.sqrt(2) * 1e200, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# 10. each component normalised by its own area
# ---------------------------------------------------------------------------------------------


def _with_far_component(V, F, size):
    far = V * size + np.array([100.0, 0, 0])
    return np.vstack([V, far]), np.vstack([F, F + len(V)])


@pytest.mark.parametrize("energy", ["biharmonic", "harmonic"])
@pytest.mark.parametrize("size", [0.1, 10.0])
def test_a_distant_component_does_not_change_the_field(energy, size):
    lam = 3e3 if energy == "biharmonic" else 30.0
    ref = lqh.LocalizedField(V0, F0, energy).solve([0, 7], [1.0, -0.5], lam=lam)
    V2, F2 = _with_far_component(V0, F0, size)
    res = lqh.LocalizedField(V2, F2, energy).solve([0, 7], [1.0, -0.5], lam=lam)
    assert ref.ok and res.ok and 2 < ref.support.size < len(V0)
    assert np.all(res.u[len(V0):] == 0)
    assert np.array_equal(np.flatnonzero(res.u[:len(V0)]), np.flatnonzero(ref.u))
    assert np.abs(res.u[:len(V0)] - ref.u).max() <= 1e-9


@pytest.mark.parametrize("size", [0.1, 10.0])
def test_a_distant_component_does_not_change_the_deformation(size):
    def drag(V, F):
        d = Deformer(V, F)
        d.set_handles([[0]])
        d.move(0, [0, 0, 0.2])
        return d.deform(lam=2e2)
    ref = drag(V0, F0)
    res = drag(*_with_far_component(V0, F0, size))
    assert ref.ok and res.ok
    assert np.abs(res.U[:len(V0)] - ref.U).max() <= 1e-9 and not res.U[len(V0):].any()


# ---------------------------------------------------------------------------------------------
# 2, 3. write failures: one line, exit 2, and every output of the command untouched
# ---------------------------------------------------------------------------------------------


@pytest.fixture
def sphere(tmp_path):
    mesh = tmp_path / "in" / "m.obj"
    mesh.parent.mkdir()
    lqh.write_mesh(mesh, V0, F0)
    return mesh


def _refuse_folder(monkeypatch, folder, err):
    """Make creating any file in ``folder`` fail with ``err`` (a read-only folder, as for a non-root user)."""
    import lqh.core.atomic as atomic
    real = atomic.tempfile.mkstemp

    def mkstemp(*args, dir=None, **kw):
        if dir is not None and Path(dir).resolve() == Path(folder).resolve():
            raise err
        return real(*args, dir=dir, **kw)
    monkeypatch.setattr(atomic.tempfile, "mkstemp", mkstemp)


def _full_disk_on(monkeypatch, name):
    """Make writing a file whose name contains ``name`` fail midway with ENOSPC, after some bytes."""
    import io
    import lqh.core.atomic as atomic
    real_fdopen = os.fdopen

    class Full(io.FileIO):
        def write(self, b):
            raise OSError(28, "No space left on device")

    def fdopen(fd, mode="r", *a, **kw):
        path = os.readlink(f"/proc/self/fd/{fd}") if os.path.exists(f"/proc/self/fd/{fd}") else ""
        if name in os.path.basename(path):
            return Full(fd, "wb")
        return real_fdopen(fd, mode, *a, **kw)
    monkeypatch.setattr(atomic.os, "fdopen", fdopen)


@pytest.mark.parametrize("failure", ["read-only folder", "full disk"])
def test_deform_failed_field_out_leaves_the_mesh_output_untouched(failure, sphere, tmp_path, capsys, monkeypatch):
    """--field-out into a read-only folder (or a full disk) used to replace -o out.obj, with a traceback."""
    out_dir, ro = tmp_path / "out", tmp_path / "ro"
    out_dir.mkdir(), ro.mkdir()
    (out_dir / "out.obj").write_bytes(b"old mesh\n")
    (ro / "u.npy").write_bytes(b"old field")
    if failure == "read-only folder":
        _refuse_folder(monkeypatch, ro, PermissionError(13, "Permission denied"))
    else:
        _full_disk_on(monkeypatch, "u.npy")
    before = (snapshot(out_dir), snapshot(ro))
    code, _, err = run(capsys, "deform", sphere, "--handle", 5, "--offset", 0.01, 0, 0,
                       "-o", out_dir / "out.obj", "--field-out", ro / "u.npy")
    assert code == 2
    one_line_error(err)
    assert f"cannot write {ro / 'u.npy'}" in err
    assert (snapshot(out_dir), snapshot(ro)) == before          # nothing replaced, no temporary left


@pytest.mark.parametrize("failure", ["read-only folder", "full disk"])
def test_field_write_errors_are_one_line(failure, sphere, tmp_path, capsys, monkeypatch):
    """lqh field -o into a read-only folder or onto a full disk was a PermissionError/OSError traceback."""
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "u.npy").write_bytes(b"old field")
    if failure == "read-only folder":
        _refuse_folder(monkeypatch, out_dir, PermissionError(13, "Permission denied"))
    else:
        _full_disk_on(monkeypatch, "u.npy")
    before = snapshot(out_dir)
    code, _, err = run(capsys, "field", sphere, "--handles", 0, "-o", out_dir / "u.npy")
    assert code == 2
    one_line_error(err)
    assert f"cannot write {out_dir / 'u.npy'}" in err
    assert snapshot(out_dir) == before


def _mount(folder, options):
    folder.mkdir(exist_ok=True)
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True)
    if p.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({p.stderr.decode().strip()})")
    return folder


@pytest.fixture
def small_tmpfs(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    mounts = []

    def make(name, options):
        mounts.append(_mount(tmp_path / name, options))
        return mounts[-1]
    yield make
    for m in mounts:
        subprocess.run(["umount", str(m)], capture_output=True)


def test_real_full_disk_and_read_only_folder(small_tmpfs, sphere, tmp_path):
    """The same cases on a real 64 kB tmpfs and a real read-only tmpfs, through a real process."""
    big = tmp_path / "big.obj"
    lqh.write_mesh(big, *lqh.icosphere(5))                    # 10242 vertices: an 82 kB field
    full = small_tmpfs("full", "size=64k")
    ro = small_tmpfs("ro", "ro,size=64k")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "out.obj").write_bytes(b"old mesh\n")
    cases = [
        (["field", big, "--handles", 0, "--lam", "1e5", "-o", full / "u.npy"], full / "u.npy"),
        (["deform", big, "--handle", 5, "--offset", 0.01, 0, 0, "-o", out_dir / "out.obj",
          "--field-out", full / "u.npy"], full / "u.npy"),
        (["field", big, "--handles", 0, "-o", ro / "u.npy"], ro / "u.npy"),
        (["deform", sphere, "--handle", 5, "--offset", 0.01, 0, 0, "-o", out_dir / "out.obj",
          "--field-out", ro / "u.npy"], ro / "u.npy"),
    ]
    for argv, bad in cases:
        before = (snapshot(out_dir), snapshot(full), snapshot(ro))
        p = subprocess.run([sys.executable, "-m", "lqh", *map(str, argv)], capture_output=True, text=True,
                           timeout=600, cwd=ROOT)
        assert p.returncode == 2, p.stderr
        one_line_error(p.stderr)
        assert f"cannot write {bad}" in p.stderr
        reason = "No space left on device" if bad.parent == full else "is not writable"
        assert reason in p.stderr, p.stderr                  # not numpy's "N requested and M written"
        assert (snapshot(out_dir), snapshot(full), snapshot(ro)) == before


# ---------------------------------------------------------------------------------------------
# 8. SIGTERM during a write leaves no temporary file and the old output
# ---------------------------------------------------------------------------------------------

_SLOW_WRITE = """
import sys, time
from pathlib import Path
import lqh.core.meshio as meshio
real = meshio.WRITERS[".obj"]
def slow(V, F):
    it = real(V, F)
    yield next(it)
    Path(sys.argv[1]).write_text("writing")       # the temporary file exists now
    time.sleep(60)
    yield from it
meshio.WRITERS[".obj"] = slow
from lqh.cli.main import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("with_field_out", [False, True])
def test_sigterm_during_a_write_leaves_no_temporary(with_field_out, sphere, tmp_path):
    """SIGTERM left .NAME.XXXX.tmp beside the output; SIGINT already cleaned up."""
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "out.obj").write_bytes(b"old mesh\n")
    (out_dir / "u.npy").write_bytes(b"old field")
    marker = tmp_path / "marker"
    argv = ["deform", sphere, "--handle", 5, "--offset", 0.01, 0, 0, "-o", out_dir / "out.obj"]
    if with_field_out:
        argv += ["--field-out", out_dir / "u.npy"]
    before = snapshot(out_dir)
    p = subprocess.Popen([sys.executable, "-c", _SLOW_WRITE, str(marker), *map(str, argv)], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not marker.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert marker.exists(), p.communicate()[1]
    assert any(f.name.startswith(".out.obj.") for f in out_dir.iterdir())      # mid-write
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == -signal.SIGTERM, err
    assert "Traceback" not in err
    assert snapshot(out_dir) == before                                          # old files, no .tmp


# ---------------------------------------------------------------------------------------------
# 4. byte-order marks and odd leading characters: never a silently shifted index
# ---------------------------------------------------------------------------------------------

BOM = b"\xef\xbb\xbf"


def _obj_bytes(V, F, extra_vertices=0):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"v {i} 0 0" for i in range(extra_vertices)]            # unreferenced, at the end
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in F.tolist()]
    return ("\n".join(lines) + "\n").encode()


def test_a_utf8_bom_does_not_shift_obj_vertices(tmp_path, capsys):
    """The BOM-prefixed first 'v' line was dropped: every index shifted by one and, with unreferenced
    trailing vertices, deform exited 0 with a scrambled mesh."""
    plain, bom = tmp_path / "plain.obj", tmp_path / "bom.obj"
    plain.write_bytes(_obj_bytes(V0, F0, extra_vertices=2))
    bom.write_bytes(BOM + _obj_bytes(V0, F0, extra_vertices=2))
    a, b = lqh.read_mesh(plain), lqh.read_mesh(bom)
    assert np.array_equal(a.V, b.V) and np.array_equal(a.F, b.F)
    outs = []
    for src in (plain, bom):
        out = tmp_path / f"out_{src.stem}.obj"
        # a lam, not radius control: this small mesh cannot reach the default radius, which the CLI
        # notes on stderr, and stderr must stay empty here (no warning about the file)
        code, _, err = run(capsys, "deform", src, "--handle", 5, "--offset", 0, 0, 0.1, "--lam", 50, "-o", out)
        assert code == 0 and err == "", err
        outs.append(lqh.read_mesh(out))
    assert np.array_equal(outs[0].V, outs[1].V) and np.array_equal(outs[0].F, outs[1].F)


@pytest.mark.parametrize("ext", ["off", "ply", "stl"])
def test_a_utf8_bom_is_skipped_in_every_text_format(ext, tmp_path):
    plain = tmp_path / f"plain.{ext}"
    lqh.write_mesh(plain, V0, F0)
    data = plain.read_bytes()
    if ext == "ply":                                   # the ascii flavour: the writer's PLY is binary
        body = "\n".join(" ".join(repr(x) for x in v) for v in V0.tolist()) + "\n"
        body += "\n".join("3 " + " ".join(map(str, f)) for f in F0.tolist()) + "\n"
        data = (f"ply\nformat ascii 1.0\nelement vertex {len(V0)}\nproperty double x\nproperty double y\n"
                f"property double z\nelement face {len(F0)}\nproperty list uchar int vertex_indices\n"
                f"end_header\n" + body).encode()
        plain.write_bytes(data)
    bom = tmp_path / f"bom.{ext}"
    bom.write_bytes(BOM + data)
    a, b = lqh.read_mesh(plain), lqh.read_mesh(bom)
    assert np.array_equal(a.V, b.V) and np.array_equal(a.F, b.F)


@pytest.mark.parametrize("prefix, what", [
    (b"\xc2\xa0", "U+00A0"),                      # a no-break space before 'v'
    (b"\xe2\x80\x8b", "U+200B"),                  # a zero-width space
    (BOM, "U+FEFF"),                              # a BOM in the middle (two files concatenated)
    (b"V", "lower case"),                         # upper-case keyword: 'VV 1 2 3' below is 'V' + 'V ...'
])
def test_odd_leading_characters_are_an_error_naming_the_line(prefix, what, tmp_path, capsys):
    lines = _obj_bytes(V0, F0).split(b"\n")
    k = 7                                              # the 8th vertex line
    lines[k] = (prefix + lines[k][1:]) if prefix == b"V" else prefix + lines[k]
    path = tmp_path / "odd.obj"
    path.write_bytes(b"\n".join(lines))
    out = tmp_path / "o.obj"
    code, _, err = run(capsys, "deform", path, "--handle", 5, "--offset", 0, 0, 0.1, "-o", out)
    assert code == 2
    one_line_error(err)
    assert f"line {k + 1}:" in err and what in err and "looks like data" in err
    assert not out.exists()


def test_unknown_keywords_are_one_warning_line_with_count_and_first_line(tmp_path, capsys):
    lines = _obj_bytes(V0, F0).split(b"\n")
    lines.insert(3, b"weird 1 2 3")
    lines.insert(10, b"weird 4")
    lines.insert(0, b"o sphere")                       # a known statement: no word about it
    path = tmp_path / "w.obj"
    path.write_bytes(b"\n".join(lines))
    code, _, err = run(capsys, "field", path, "--handles", 0)
    assert code == 0
    assert err.count("\n") == 1 and err.startswith("lqh: warning: "), err
    assert "'weird' (2 lines, first on line 5)" in err and "sphere" not in err
    assert np.array_equal(lqh.read_mesh(path).V, V0)


# ---------------------------------------------------------------------------------------------
# 5. special files: refused at once, never read
# ---------------------------------------------------------------------------------------------

_READ = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))   # a guard for this test, not for lqh
from lqh.cli.main import main
sys.exit(main(["field", sys.argv[1], "--handles", "0"]))
"""


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "dev-null"])
def test_special_files_are_refused_in_one_line(kind, tmp_path):
    """A FIFO hung forever; a symlink to /dev/zero was read until the kernel killed the process."""
    path = tmp_path / "m.obj"
    if kind == "fifo":
        os.mkfifo(path)
    else:
        os.symlink("/dev/zero" if kind == "dev-zero" else "/dev/null", path)
    try:
        p = subprocess.run([sys.executable, "-c", _READ, str(path)], capture_output=True, text=True,
                           timeout=60, cwd=ROOT)
    except subprocess.TimeoutExpired:
        pytest.fail(f"reading a {kind} did not return within 60 s")
    assert p.returncode == 2, p.stderr
    one_line_error(p.stderr)
    assert "not a regular file" in p.stderr


def test_an_output_that_is_a_device_is_refused(sphere, tmp_path, capsys):
    out = tmp_path / "o.npy"
    os.symlink("/dev/null", out)
    code, _, err = run(capsys, "field", sphere, "--handles", 0, "-o", out)
    assert code == 2
    one_line_error(err)
    assert "not a regular file" in err and os.path.islink(out)


# ---------------------------------------------------------------------------------------------
# 6. typed garbage in every field of sessions and scripts: one line naming the field
# ---------------------------------------------------------------------------------------------

GARBAGE = ["abc", "", [], {}, None, True, -1, 1e308, float("nan"), [1, 2], ["a", 0, 1], [[1, 2, 3]]]


def _good_session():
    return {"version": 1, "mesh": "m.obj", "mesh_hash": "ab" * 32, "handles": [3, 4], "fixed": [7],
            "offset": [0.0, 0.1, 0.0], "rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1],
            "params": {"lam": 1e4, "radius": 0.25, "use_radius": True, "mode": "grouped", "energy": "biharmonic",
                       "discretization": "consistent", "solver": "auto", "brush": 0.0}}


def _session_fields():
    good = _good_session()
    for key in good:
        if key == "params":
            for p in good["params"]:
                yield ("params", p)
        else:
            yield (key,)


def _num(v, lo, hi, lo_open=False):
    return (isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
            and (v > lo if lo_open else v >= lo) and v <= hi)


# What a user may really write in each field, stated here independently of lqh.app.schema.
_VALID = {
    ("version",): lambda v: v == 1 and not isinstance(v, bool),
    ("mesh",): lambda v: isinstance(v, str) and v != "",
    ("mesh_hash",): lambda v: isinstance(v, str) and len(v) == 64,
    ("handles",): lambda v: isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0
                                                        for x in v),
    ("offset",): lambda v: isinstance(v, list) and len(v) == 3 and all(_num(x, -1e100, 1e100) for x in v),
    ("rotation",): lambda v: v is None,
    ("params", "lam"): lambda v: _num(v, 0, 1e300, True),
    ("params", "radius"): lambda v: _num(v, 0, 1e6, True),
    ("params", "brush"): lambda v: _num(v, 0, 1e6),
    ("params", "use_radius"): lambda v: isinstance(v, bool),
    ("params", "mode"): lambda v: v in ("grouped", "paper", "field", "global") and not isinstance(v, bool),
    ("params", "energy"): lambda v: v in ("biharmonic", "harmonic") and not isinstance(v, bool),
    ("params", "discretization"): lambda v: v in ("consistent", "paper") and not isinstance(v, bool),
    ("params", "solver"): lambda v: v in ("auto", "local", "osqp", "clarabel") and not isinstance(v, bool),
}
_VALID[("fixed",)] = _VALID[("handles",)]


@pytest.mark.parametrize("field", list(_session_fields()), ids=lambda f: ".".join(f))
def test_session_garbage_in_every_field_is_one_line_naming_it(field, tmp_path):
    """"offset": "abc", "params": [], "rotation": "xyz" were tracebacks; "handles": 5, "rotation": [1, 2]
    and an offset of 1e308 were accepted and failed later."""
    from lqh.app.session import Session
    from lqh.errors import InputError
    tried = 0
    for junk in GARBAGE + [5, "xyz", [1e308, 0, 0], [1, 2, 3, 4, 5, 6, 7, 8, 9]]:
        if _VALID[field](junk):
            continue
        tried += 1
        data = _good_session()
        target = data
        for k in field[:-1]:
            target = target[k]
        target[field[-1]] = junk
        path = tmp_path / "s.json"
        path.write_text(json.dumps(data))
        try:
            Session.read(path)
        except InputError as exc:
            msg = str(exc)
            named = (re.search('"' + re.escape(".".join(field)) + r'(\[\d+\])?" must be', msg) is not None
                     or (field == ("version",) and "not an lqh session" in msg))
            assert "\n" not in msg and named and str(path) in msg, msg
            continue
        pytest.fail(f"session with {'.'.join(field)} = {junk!r} was accepted")
    assert tried >= 8


def test_a_good_session_and_a_rotation_pass():
    from lqh.app.schema import check_session
    check_session(_good_session(), "s.json")
    s = _good_session()
    c, n = np.cos(0.3), np.sin(0.3)
    s["rotation"] = [c, -n, 0, n, c, 0, 0, 0, 1]
    check_session(s, "s.json")
    s["rotation"] = [1, 0, 0, 0, 1, 0, 0, 0, -1]                       # a reflection
    with pytest.raises(lqh.InputError, match="reflection"):
        check_session(s, "s.json")


def _script_cases():
    good = {"load": "m.obj", "load_session": "s.json", "screenshot": "a.png", "export": "o.obj",
            "save_session": "s.json", "camera": {"eye": [0, 0, 4], "target": [0, 0, 0]},
            "ctrl_click": [10, 20], "alt_click": {"vertex": 3}, "select": [1, 2], "fix": [3],
            "drag": {"vertex": 1, "by": [3, 4], "steps": 5}, "set": {"lam": 1e3, "mode": "paper"},
            "wait": "solve", "undo": True, "redo": True, "reset": True, "restore": True, "report": True,
            "project": 4, "pause": 0.5, "merge": {"source": "a.obj", "target": "b.obj"},
            "merge_view": "harmonic", "gizmo": {"translate": [0, 0, 0.1], "rotate": [0, 0, 1, 10]},
            "type": {"widget": "radius", "text": "0.4", "end": "enter"}}
    from lqh.app.script import ACTIONS
    assert set(good) == set(ACTIONS)                     # every action has a case
    for kind, arg in good.items():
        yield kind, arg, "good"
        for junk in GARBAGE:
            yield kind, junk, None
        if isinstance(arg, dict):
            for key in arg:
                for junk in GARBAGE:
                    yield kind, {**arg, key: junk}, key
        if isinstance(arg, list):
            for i in range(len(arg)):
                for junk in ("a", None, 1e308, True):
                    yield kind, arg[:i] + [junk] + arg[i + 1:], f"[{i}]"


def test_script_garbage_in_every_argument_is_one_line_naming_it():
    """A camera with "eye": ["a", 0, 1] was a traceback."""
    from lqh.app.script import check_script
    from lqh.errors import InputError
    accepted = []
    for kind, arg, key in _script_cases():
        try:
            check_script([{"wait": "solve"}, {kind: arg}])
        except InputError as exc:
            msg = str(exc)
            assert "\n" not in msg and "step 2" in msg and kind in msg, msg
            if key not in (None, "good") and not key.startswith("["):
                assert f'"{key}' in msg or "bad argument" in msg, msg
            continue
        accepted.append((kind, arg))
    valid = {(k, json.dumps(a, sort_keys=True)) for k, a, key in _script_cases() if key == "good"}
    # what passes must be a real value: the good ones, and the garbage that happens to be valid there
    paths = ("load", "load_session", "screenshot", "export", "save_session")
    really_valid = ({(k, '"abc"') for k in paths} | {("ctrl_click", "[1, 2]"), ("alt_click", "[1, 2]")}
                    | {(k, v) for k in ("select", "fix") for v in ("[]", "[1, 2]")}
                    | {("drag", '{"by": [1, 2], "steps": 5, "vertex": 1}'),
                       ("merge", '{"source": "abc", "target": "b.obj"}'),
                       ("merge", '{"source": "a.obj", "target": "abc"}'),
                       ("type", '{"end": "enter", "text": "abc", "widget": "radius"}')})
    for kind, arg in accepted:
        key = (kind, json.dumps(arg, sort_keys=True))
        assert key in valid or key in really_valid, f"accepted garbage: {kind} {arg!r}"


def test_the_app_refuses_typed_garbage_in_one_line(tmp_path):
    """The real app, as a user runs it: a script camera and a session with mistyped values."""
    mesh = tmp_path / "m.obj"
    lqh.write_mesh(mesh, V0, F0)
    script = tmp_path / "script.json"
    script.write_text(json.dumps([{"camera": {"eye": ["a", 0, 1], "target": [0, 0, 0]}}]))
    env = {**os.environ, "LQH_STATE_DIR": str(tmp_path / "state")}
    cmd = [sys.executable, str(ROOT / "app.py"), str(mesh), "--headless", "--script", str(script)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert p.returncode == 2, p.stderr
    err = [ln for ln in p.stderr.splitlines() if ln.startswith("lqh-app:") or "Traceback" in ln]
    assert err == [f'lqh-app: error: {script} step 1 (camera): "eye[0]" must be a finite number of '
                   f'magnitude <= 1e+100, got "a"'], p.stderr
    from lqh.core.mesh import mesh_hash
    s = _good_session()
    s.update(mesh=str(mesh), mesh_hash=mesh_hash(V0, F0), offset="abc")
    session = tmp_path / "s.json"
    session.write_text(json.dumps(s))
    script.write_text("[]")
    p = subprocess.run(cmd + ["--session", str(session)], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path, env=env)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert f'session {session}: "offset" must be a list of 3 finite numbers' in p.stderr
