"""Scale (issue 7, item 5): the memory guard, and the 1M-vertex run behind LQH_SLOW=1."""
import json
import subprocess
import sys

import numpy as np
import pytest

import lqh
import lqh.core.mesh
from lqh.cli.main import main
from lqh.core.energy import setup_bytes
from lqh.errors import MeshError


@pytest.fixture
def small_memory(tmp_path, monkeypatch):
    """A fake /proc/meminfo that says 50 MB are available."""
    fake = tmp_path / "meminfo"
    fake.write_text("MemTotal:       1000000 kB\nMemFree:          40000 kB\nMemAvailable:      48828 kB\n")
    monkeypatch.setattr(lqh.core.mesh, "MEMINFO", str(fake))
    assert lqh.core.mesh.mem_available() == 48828 * 1024
    return fake


def test_mem_available_reads_the_real_meminfo():
    avail = lqh.core.mesh.mem_available()
    assert avail is None or avail > 0


def test_a_mesh_too_big_to_set_up_is_refused_before_it_is_attempted(small_memory, monkeypatch):
    V, F = lqh.icosphere(5)                           # 10,242 vertices: ~12 MB to set up, fits
    lqh.build_energy(V, F)
    V, F = lqh.grid(300, 300)                         # 90,000 vertices: ~102 MB, does not
    need = setup_bytes(len(V), len(F))
    assert need > 48828 * 1024
    calls = []
    monkeypatch.setattr(lqh.core.energy, "cotangent_laplacian", lambda *a: calls.append(1))
    with pytest.raises(MeshError) as info:
        lqh.build_energy(V, F)
    msg = str(info.value)
    assert "90,000 vertices and 178,802 faces" in msg and f"about {need / 1e9:.2f} GB" in msg
    assert "only 50 MB is available (MemAvailable in" in msg and "\n" not in msg
    assert calls == []                                # nothing was attempted
    with pytest.raises(MeshError, match="needs about"):
        lqh.LocalizedField(V, F)
    with pytest.raises(MeshError, match="needs about"):
        lqh.Deformer(V, F)


def test_a_file_too_big_to_read_is_refused_before_reading(small_memory, tmp_path, monkeypatch, capsys):
    V, F = lqh.grid(300, 300)
    p = tmp_path / "big.obj"                          # ~8 MB of text: ~56 MB to parse
    lqh.write_mesh(p, V, F)
    opened = []
    real_open = open
    monkeypatch.setattr("builtins.open", lambda f, *a, **k: (opened.append(str(f)), real_open(f, *a, **k))[1])
    with pytest.raises(MeshError, match=r"big.obj: reading this \d+ MB file needs about \d+ MB of memory, "
                                        r"but only 50 MB is available"):
        lqh.read_mesh(p)
    assert str(p) not in opened
    monkeypatch.undo()
    monkeypatch.setattr(lqh.core.mesh, "MEMINFO", str(small_memory))
    out = tmp_path / "out.obj"
    code = main(["deform", str(p), "--handle", "0", "--offset", "0", "0.1", "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("lqh: error: ") and "needs about" in err and err.count("\n") == 1
    assert not out.exists()


def test_no_meminfo_means_no_guard(tmp_path, monkeypatch):
    monkeypatch.setattr(lqh.core.mesh, "MEMINFO", str(tmp_path / "absent"))
    assert lqh.core.mesh.mem_available() is None
    lqh.build_energy(*lqh.icosphere(2))


def test_scale_check_small_run():
    from benchmarks.scale_check import format_table, run
    res = run("heightfield", 60, support=200, cli=True)
    assert res["n_vertices"] == 3600 and res["status"] == "solved" and res["cli_exit"] == 0
    assert 100 <= res["support"] <= 400 and res["cli_matches_library"]
    table = format_table(res)
    assert "| read_mesh |" in table and "target 10 s" in table and "target 6 GB" in table


@pytest.mark.slow
def test_one_million_vertices_library_and_cli():
    p = subprocess.run([sys.executable, "-m", "benchmarks.scale_check", "--json"], capture_output=True, text=True,
                       timeout=1800)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout)
    assert res["n_vertices"] == 1_000_000
    assert res["status"] == "solved" and res["warm_status"] == "solved"
    assert 1000 <= res["support"] <= 4000
    assert res["cli_exit"] == 0 and res["cli_status"] == "solved" and res["cli_matches_library"]
    assert res["library_peak_bytes"] < 6e9
    assert max(r["peak_rss_bytes"] for r in res["rows"]) < 6e9
