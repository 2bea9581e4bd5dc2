"""``lqh deform`` on the command line."""
import json
from pathlib import Path

import numpy as np
import pytest

import lqh
from lqh.cli.main import main

BAR = str(Path(__file__).resolve().parents[1] / "assets" / "bar.obj")
KEYS = ("n_vertices", "mode", "lam", "radius", "support_size", "moved_vertices", "max_displacement",
        "kkt_residual", "status", "solve_seconds")


def run(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:          # argparse's own errors
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def sphere_file(tmp_path):
    V, F = lqh.icosphere(3)
    path = tmp_path / "sphere.obj"
    lqh.write_mesh(path, V, F)
    return str(path), V, F


@pytest.mark.parametrize("ext", [".obj", ".ply", ".off"])
def test_deform_writes_mesh_json_and_field(tmp_path, capsys, sphere_file, ext):
    path, V, F = sphere_file
    out, uf = tmp_path / f"out{ext}", tmp_path / "u.npy"
    code, stdout, err = run(capsys, "deform", path, "--handle", 0, "--offset", 0, 0, 0.2, "--lam", 3000,
                            "-o", out, "--field-out", uf, "--json")
    assert code == 0, err
    info = json.loads(stdout)
    assert all(k in info for k in KEYS)
    assert info["status"] == "solved" and info["kkt_residual"] <= 1e-6 and info["n_vertices"] == len(V)
    m = lqh.read_mesh(out)
    assert np.array_equal(m.F, F)                      # faces and vertex order kept
    U = np.load(uf)
    np.testing.assert_array_equal(m.V, V + U)
    ref = lqh.Deformer(V, F).set_handles([[0]]).deform(offsets=[[0, 0, 0.2]], lam=3000)
    np.testing.assert_array_equal(U, ref.U)
    assert info["support_size"] == len(ref.support) == np.count_nonzero(np.abs(U).sum(1))
    still = np.setdiff1d(np.arange(len(V)), ref.support)
    assert np.array_equal(m.V[still], V[still])


def test_groups_pair_with_the_following_offset(tmp_path, capsys, sphere_file):
    path, V, F = sphere_file
    out = tmp_path / "o.obj"
    code, stdout, err = run(capsys, "deform", path, "--handle", 0, 1, "--offset", 0, 0, 0.1, "--rotate", 0, 0, 1, 10,
                            "--handle", 300, "--offset", 0.1, 0, 0, "--radius", 0.3, "-o", out, "--json")
    assert code == 0, err
    info = json.loads(stdout)
    assert abs(info["radius"] - 0.3) <= 0.05 * 0.3
    m = lqh.read_mesh(out)
    np.testing.assert_allclose(m.V[300] - V[300], [0.1, 0, 0], atol=1e-9)
    R = lqh.rotation_matrix([0, 0, 1], np.deg2rad(10))
    c = V[[0, 1]].mean(0)
    np.testing.assert_allclose(m.V[[0, 1]], (V[[0, 1]] - c) @ R.T + c + [0, 0, 0.1], atol=1e-9)


def test_planar_mesh_takes_a_2d_offset(tmp_path, capsys):
    out = tmp_path / "bar2.obj"
    code, stdout, err = run(capsys, "deform", BAR, "--handle", 728, "--offset", 0, 0.5, "--radius", 0.2,
                            "-o", out, "--json")
    assert code == 0, err
    m = lqh.read_mesh(out)
    assert np.all(m.V[:, 2] == 0)
    np.testing.assert_allclose(m.V[728, :2] - lqh.read_mesh(BAR).V[728, :2], [0, 0.5], atol=1e-12)


def test_global_mode_moves_everything_rigidly_without_fixed(tmp_path, capsys, sphere_file):
    path, V, F = sphere_file
    out = tmp_path / "g.obj"
    code, stdout, _ = run(capsys, "deform", path, "--handle", 5, "--offset", 0.1, 0.2, 0, "--mode", "global",
                          "-o", out, "--json")
    assert code == 0
    np.testing.assert_allclose(lqh.read_mesh(out).V - V, np.broadcast_to([0.1, 0.2, 0], V.shape), atol=1e-9)
    assert json.loads(stdout)["lam"] is None


@pytest.mark.parametrize("argv,msg", [
    (["--offset", 0, 0, 1], "has no --handle before it"),
    (["--handle", 0], "has no --offset"),
    (["--handle", 10**6, "--offset", 0, 0, 1], "out of range"),
    (["--handle", 0, "--offset", 0, 0, 1, "--lam", 1, "--radius", 0.2], "not allowed with argument"),
    (["--handle", 0, "--offset", "nan", 0, 1], "finite"),
    (["--handle", 0, "--offset", 0, 1], "not planar"),
    (["--handle", 0, "--offset", 0, 0, 1, "--lam", -3], "lam must be positive"),
    (["--handle", 0, "--offset", 0, 0, 1, "--radius", 0], "radius must be positive"),
    (["--handle", 0, "--offset", 0, 0, 1, "--mode", "field", "--handle", 9, "--offset", 0, 0, 1], "field mode"),
])
def test_bad_input_one_line_exit_2_no_file(tmp_path, capsys, sphere_file, argv, msg):
    path, V, F = sphere_file
    out = tmp_path / "out.obj"
    code, stdout, err = run(capsys, "deform", path, *argv, "-o", out)
    assert code == 2
    assert err.startswith("lqh: error:") and msg in err and err.count("\n") == 1, err
    assert not out.exists() and stdout == ""


def test_missing_output_folder_and_existing_file_untouched(tmp_path, capsys, sphere_file):
    path, V, F = sphere_file
    code, _, err = run(capsys, "deform", path, "--handle", 0, "--offset", 0, 0, 1, "-o", tmp_path / "nope" / "o.obj")
    assert code == 2 and "output folder does not exist" in err
    keep = tmp_path / "keep.obj"
    keep.write_text("precious")
    code, _, err = run(capsys, "deform", path, "--handle", 10**6, "--offset", 0, 0, 1, "-o", keep)
    assert code == 2 and keep.read_text() == "precious"
    code, _, err = run(capsys, "deform", path, "--handle", 0, "--offset", 0, 0, 1, "-o", tmp_path / "o.xyz")
    assert code == 2 and "unsupported extension" in err


def test_a_radius_not_reached_is_noted_on_stderr_and_in_the_json(tmp_path, capsys, sphere_file):
    """A certified field at another radius than asked (beyond the sphere's farthest vertex): written,
    exit 0, and a note on stderr says why; with --json the message is in the JSON instead."""
    path, V, F = sphere_file
    out = tmp_path / "out.obj"
    code, stdout, err = run(capsys, "deform", path, "--handle", 0, "--offset", 0, 0, 0.1, "--radius", 0.95, "-o", out)
    assert code == 0 and out.exists()
    assert err.startswith("lqh: note: radius ") and "the closest this mesh allows to 0.95" in err
    code, stdout, err = run(capsys, "deform", path, "--handle", 0, "--offset", 0, 0, 0.1, "--radius", 0.95,
                            "-o", out, "--json")
    assert code == 0 and err == "" and "the closest this mesh allows" in json.loads(stdout)["message"]
    code, stdout, err = run(capsys, "deform", path, "--handle", 0, "--offset", 0, 0, 0.1, "--radius", 0.3, "-o", out)
    assert code == 0 and err == ""                     # on target: nothing to note
