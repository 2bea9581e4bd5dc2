import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lqh
from lqh.cli.main import main

BAR = str(Path(__file__).resolve().parents[1] / "assets" / "bar.obj")


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_field_json_and_output(tmp_path, capsys):
    out = tmp_path / "u.npy"
    code, stdout, err = run(capsys, "field", BAR, "--handles", "404", "--lam", "100", "-o", str(out), "--json")
    assert code == 0, err
    info = json.loads(stdout)
    for key in ("n_vertices", "n_faces", "energy", "discretization", "lam", "solver", "status", "support_size",
                "objective", "kkt_residual", "iterations", "solve_seconds"):
        assert key in info
    u = np.load(out)
    assert u.dtype == np.float64 and u.shape == (info["n_vertices"],)
    assert info["status"] == "solved" and info["kkt_residual"] <= 1e-6
    assert np.count_nonzero(u) == info["support_size"]
    mesh = lqh.read_mesh(BAR)
    ref = lqh.LocalizedField(mesh.V, mesh.F).solve([404], [1.0], 100.0)
    np.testing.assert_array_equal(u, ref.u)


def test_field_global(tmp_path, capsys):
    out = tmp_path / "g.npy"
    code, stdout, _ = run(capsys, "field", BAR, "--handles", "0", "728", "--values", "0", "1", "--global",
                          "--energy", "harmonic", "-o", str(out), "--json")
    assert code == 0
    u = np.load(out)
    assert np.all((u > -1e-12) & (u < 1 + 1e-12)) and np.count_nonzero(u) == len(u) - 1


@pytest.mark.parametrize("args,match", [
    (["--handles", "99999"], "out of range"),
    (["--handles", "1", "1"], "listed twice"),
    (["--handles", "1", "--lam", "0"], "lam must be positive"),
    (["--handles", "1", "--lam", "-3"], "lam must be positive"),
    (["--handles", "1", "--lam", "nan"], "lam must be positive"),
    (["--handles", "1", "2", "--values", "1"], None),          # one value broadcasts: fine
    (["--handles", "1", "2", "--values", "1", "2", "3"], "has 3 entries"),
    (["--handles", "1", "--fixed", "1"], "both a handle and a fixed"),
    (["--handles", "1", "--fixed", "2", "--fixed-values", "1", "2"], "has 2 entries"),
    (["--handles", "x"], "invalid int value"),
    (["--handles", "1", "--energy", "triharmonic"], "invalid choice"),
])
def test_field_bad_arguments(tmp_path, capsys, args, match):
    out = tmp_path / "u.npy"
    out.write_bytes(b"keep me")
    try:
        code, stdout, err = run(capsys, "field", BAR, *args, "-o", str(out))
    except SystemExit as exc:                 # argparse errors
        code, err = exc.code, capsys.readouterr().err
    if match is None:
        assert code == 0
        return
    assert code == 2
    assert match in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert out.read_bytes() == b"keep me"


def test_field_bad_files(tmp_path, capsys):
    code, _, err = run(capsys, "field", str(tmp_path / "missing.obj"), "--handles", "0")
    assert code == 2 and "missing.obj" in err
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    code, _, err = run(capsys, "field", str(bad), "--handles", "0")
    assert code == 2 and "NaN" in err or "nan" in err.lower()
    code, _, err = run(capsys, "field", BAR, "--handles", "0", "-o", str(tmp_path / "nofolder" / "u.npy"))
    assert code == 2 and "does not exist" in err
    assert not (tmp_path / "nofolder").exists()


def test_console_script_entry_point():
    r = subprocess.run([sys.executable, "-m", "lqh", "field", BAR, "--handles", "0", "--lam", "-1"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("lqh: error:") and "Traceback" not in r.stderr


@pytest.mark.parametrize("make_args", [
    lambda m, o: ["field", m, "--handles", "0", "--lam", "100", "-o", m],
    lambda m, o: ["deform", m, "--handle", "0", "--offset", "0", "0.1", "0", "-o", m],
    lambda m, o: ["deform", m, "--handle", "0", "--offset", "0", "0.1", "0", "-o", o, "--field-out", o],
    lambda m, o: ["merge", m, m, "-o", m],
], ids=["field", "deform", "deform field-out", "merge"])
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(tmp_path, capsys, make_args):
    """Found trying the tools as a new user: 'lqh merge h.obj h.obj -o h.obj' wrote over h.obj."""
    mesh = tmp_path / "in.obj"
    mesh.write_bytes(Path(BAR).read_bytes())
    out = tmp_path / "out.obj"
    before = mesh.read_bytes()
    code, stdout, err = run(capsys, *make_args(str(mesh), str(out)))
    assert code == 2 and "would overwrite" in err and len(err.strip().splitlines()) == 1, err
    assert mesh.read_bytes() == before and not out.exists()
    # the same file under another name (a relative path) is caught too
    if make_args(str(mesh), str(out))[0] == "field":
        code, _, err = run(capsys, "field", str(mesh), "--handles", "0", "-o",
                           str(tmp_path / "." / "in.obj"))
        assert code == 2 and "would overwrite" in err and mesh.read_bytes() == before
