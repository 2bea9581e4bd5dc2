"""``lqh bench``: the machinery on tiny workloads (structure and correctness only, never timings)."""
import io
import json

import numpy as np
import pytest

import lqh
from lqh.bench import solver as bench
from lqh.cli.main import main

ROW_KEYS = ("mesh", "run", "n_vertices", "n_faces", "handle", "lam", "target_support", "support", "setup_s",
            "local_cold_s", "local_warm_p_s", "local_warm_lam_s", "local_warm_s", "local_status",
            "osqp_cold_s", "osqp_warm_s", "osqp_status", "osqp_support", "osqp_support_match",
            "clarabel_s", "clarabel_status", "clarabel_support_match", "lower_bound_s", "lower_bound_size",
            "ratio_local_osqp", "ratio_local_clarabel", "ratio_local_lower_bound", "paper_s", "notes")


@pytest.fixture(scope="module")
def result():
    workloads = [
        bench.Workload("ico-2", lambda: lqh.icosphere(2), large=False),
        bench.Workload("ico-3", lambda: lqh.icosphere(3), stands_in_for="Woody", paper_seconds=5.9),
    ]
    progress = io.StringIO()
    out = bench.run_bench(workloads, progress=progress, clarabel_limit=200, repeats=2, budget=0.5)
    out["progress"] = progress.getvalue()
    return out


def test_rows_and_keys(result):
    rows = result["rows"]
    assert [(r["mesh"], r["run"]) for r in rows] == [("ico-2", "10%"), ("ico-3", "10%"), ("ico-3", "1/4")]
    for r in rows:
        for k in ROW_KEYS:
            assert k in r, k
    assert rows[0]["n_vertices"] == 162 and rows[1]["n_vertices"] == 642 and rows[1]["n_faces"] == 1280
    assert rows[1]["paper_s"] == 5.9 and rows[2]["paper_s"] is None
    assert "bench: ico-3 (642 V) ..." in result["progress"]
    json.dumps(result)                       # JSON-ready: plain types only


def test_supports_agree_and_are_calibrated(result):
    for r in result["rows"]:
        assert r["local_status"] == "solved" and all(s == "solved" for s in r["local_warm_status"])
        assert r["local_kkt"] <= 1e-6
        assert r["osqp_status"] == "solved"
        assert r["osqp_support_match"] is True and r["osqp_support"] == r["support"]
        assert r["osqp_max_abs_diff"] < 1e-5
        assert abs(r["support"] - r["target_support"]) <= 0.2 * r["target_support"]
        # the lower bound's system is the support minus the handle, and it reproduces local's field
        assert r["lower_bound_size"] == r["support"] - 1
        assert r["lower_bound_rel_diff"] < 1e-8
    ico2, ico3, _ = result["rows"]
    assert ico2["clarabel_status"] == "solved" and ico2["clarabel_support_match"] is True
    assert ico3["clarabel_s"] is None and ico3["ratio_local_clarabel"] is None
    assert "clarabel skipped: > 200 vertices" in ico3["notes"]


def test_lam_calibration_monotone(result):
    small, quarter = result["rows"][1:]
    assert quarter["support"] > small["support"] and quarter["lam"] < small["lam"]


def test_ratios_consistent_with_times(result):
    for r in result["rows"]:
        for t in ("setup_s", "local_cold_s", "local_warm_s", "osqp_cold_s", "lower_bound_s"):
            assert r[t] > 0
        assert r["local_warm_s"] == max(r["local_warm_p_s"], r["local_warm_lam_s"])
        assert r["ratio_local_osqp"] == pytest.approx(r["local_cold_s"] / r["osqp_cold_s"])
        assert r["ratio_local_lower_bound"] == pytest.approx(r["local_cold_s"] / r["lower_bound_s"])
        if r["clarabel_s"] is not None:
            assert r["ratio_local_clarabel"] == pytest.approx(r["local_cold_s"] / r["clarabel_s"])


def test_table_text(result):
    text = bench.format_table(result)
    lines = text.splitlines()
    header = lines[0]
    for col in ("mesh", "support", "local cold", "OSQP cold", "Clarabel", "lower bd", "loc/OSQP", "paper"):
        assert col in header
    widths = {len(line) for line in lines[:2]}
    assert len(widths) == 1                  # header and rule aligned
    assert "skipped" in lines[3]             # ico-3's Clarabel cell
    assert "peak RSS" in lines[-1]


def test_osqp_skip_note():
    out = bench.run_bench([bench.Workload("ico-2", lambda: lqh.icosphere(2), large=False)], progress=None,
                          osqp_limit=100, clarabel_limit=100, repeats=1, budget=0.1)
    r = out["rows"][0]
    assert r["osqp_cold_s"] is None and r["ratio_local_osqp"] is None and r["osqp_support_match"] is None
    assert "osqp skipped: > 100 vertices" in r["notes"]
    assert any("OSQP skipped: > 100 vertices" in n for n in out["notes"])
    assert "skipped" in bench.format_table(out)


def test_default_workloads():
    quick = bench.default_workloads(quick=True)
    names = [w.name for w in quick]
    assert names[0].startswith("Woody") and names[1:] == ["icosphere-2.5k", "icosphere-10k"]
    assert not any(w.large for w in quick)
    full = bench.default_workloads()
    assert [w.paper_seconds for w in full[:4]] == [5.9, 107.8, 740.8, 536.6]
    assert [w.name for w in full[4:]] == [f"icosphere-{s}" for s in ("2.5k", "10k", "40k", "160k", "640k")]
    for w, (_, nv, _, _) in zip(full[1:4], bench.PAPER_TABLE1[1:]):
        V, F = w.load()
        assert w.stands_in_for and abs(len(V) - nv) < 0.02 * nv


def test_pick_handle_is_deterministic():
    V, F = lqh.grid(11, 11)
    h = bench.pick_handle(V)
    assert np.allclose(V[h, :2], [0.75, 0.5], atol=0.05)


def test_missing_mesh_exits_2(capsys):
    assert main(["bench", "/nonexistent.obj"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lqh: error:") and err.count("\n") == 1 and "/nonexistent.obj" in err


def test_plot_without_matplotlib(tmp_path, monkeypatch, capsys):
    import builtins
    real_import = builtins.__import__

    def no_mpl(name, *a, **k):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("no matplotlib")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mpl)
    out = tmp_path / "t.png"
    assert main(["bench", "--quick", "--plot", str(out)]) == 2       # fails before any work
    assert "--plot needs matplotlib: pip install matplotlib" in capsys.readouterr().err
    assert not out.exists()


def test_plot_writes_png(result, tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "t.png"
    bench.plot(result, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_warm_drag_rows_and_columns():
    out = bench.run_bench([bench.Workload("ico-3", lambda: lqh.icosphere(3), large=False)], progress=None,
                          clarabel_limit=0, osqp_limit=0, repeats=1, budget=0.2, warm=True)
    r = out["rows"][0]
    assert len(r["local_drag_status"]) == bench.DRAG_STEPS
    assert all(s == "solved" for s in r["local_drag_status"])
    assert 0 < r["local_drag_s"] <= r["local_drag_max_s"]
    assert r["ratio_drag_cold"] == pytest.approx(r["local_drag_s"] / r["local_cold_s"])
    assert r["ratio_drag_lower_bound"] == pytest.approx(r["local_drag_s"] / r["lower_bound_s"])
    header = bench.format_table(out).splitlines()[0]
    for col in ("drag med", "drag max", "drag/cold", "drag/LB"):
        assert col in header
    assert "drag med" not in bench.format_table({**out, "rows": [{k: v for k, v in r.items()
                                                                   if "drag" not in k}]}).splitlines()[0]


def test_deform_bench_rows_on_a_small_mesh():
    from lqh.bench.deform import bench_mesh, format_table
    V, F = lqh.icosphere(4)
    rows = bench_mesh("ico4", V, F, steps=3, support=300, log=lambda s: None)
    runs = [r["run"] for r in rows]
    assert runs == ["grouped", "paper", "grouped @radius", "field", "rotate (group solver)"]
    for r in rows:
        assert r["status"] in ("solved", "solved_fallback"), r
        assert r["support"] > 0 and r["warm_median_ms"] > 0 and r["lower_bound_ms"] > 0
    assert rows[2]["solves_per_step"] == 0 and rows[3]["solves_per_step"] == 0   # no solve per drag step
    assert rows[1]["solves_per_step"] == 3
    assert rows[2]["exact_events_per_step"] == rows[3]["exact_events_per_step"] == 0   # and no path
    assert all(r["exact_events_per_step"] >= 0 for r in rows) and "exact ev" in format_table(rows)
    # lam is calibrated to the support size asked for, at the drag's middle step (an area-share
    # radius once gave the horse half the support it named)
    g = rows[0]
    for size in (g["support_first"], g["support"]):
        assert abs(size - 300) <= 0.25 * 300, g
    assert "warm/bound" in format_table(rows)


def test_large_bench_rows_and_table():
    """``lqh bench --large`` machinery on a small mesh and small targets (structure, never timings)."""
    from lqh.bench import large
    wl = [("ico-4", lambda: lqh.icosphere(4))]
    out = large.run_large(wl, targets=(300, 800, 5000), progress=None, calibration_steps=4)
    rows = out["rows"]
    assert [r["target_support"] for r in rows] == [300, 800]          # 5000 > 60% of 2,562 vertices
    for r in rows:
        assert abs(r["support"] - r["target_support"]) <= 0.2 * r["target_support"]
        assert r["status"] == "solved" and r["warm_status"] == ["solved", "solved"]
        assert r["kkt"] <= 1e-6
        assert r["iterations"] >= 1 and r["factorizations"] >= 1
        assert r["ratio_lower_bound"] == pytest.approx(r["cold_s"] / r["lower_bound_s"])
        assert r["ratio_warm_lam_cold"] == pytest.approx(r["warm_lam_s"] / r["cold_s"])
    text = large.format_large(out)
    header = text.splitlines()[0]
    for col in ("support", "cold", "warm lam+10%", "warm p+5%", "lower bd", "cold/LB", "iter", "fact"):
        assert col in header
    assert len(text.splitlines()) >= 4


def test_rotation_bench_rows_and_table():
    """``lqh bench --large --rotate`` machinery on a small mesh and small targets (structure, never
    timings): the rotation is certified, moves about the target's region, and the ratios are the
    columns' quotients."""
    from lqh.bench import rotate
    from lqh.deform.deformer import Deformer, rotation_matrix
    V, F = lqh.icosphere(4)
    out = rotate.run_rotations([("ico-4", lambda: (V, F))], targets=(300, 800, 5000), progress=None)
    rows = out["rows"]
    assert [r["target_support"] for r in rows] == [300, 800]          # 5000 > 70% of 2,562 vertices
    H = rotate.handle_patch(V)
    assert rows[0]["handles"] == len(H) == len(V) // 50
    for r in rows:
        assert abs(r["support"] - r["target_support"]) <= 0.5 * r["target_support"]
        assert r["status"] == "solved" and r["warm_status"] == ["solved", "solved"]
        assert r["kkt"] <= 1e-6 and r["newton"] >= 1
        assert r["ratio_lower_bound"] == pytest.approx(r["cold_s"] / r["lower_bound_s"])
        assert r["ratio_warm_step_cold"] == pytest.approx(r["warm_step_s"] / r["cold_s"])
        # the row is the rotation it says: the same deform from scratch moves the same vertices
        d = Deformer(V, F).set_handles([H])
        again = d.deform(lam=r["lam"], rotations=[rotation_matrix([0, 0, 1], np.deg2rad(rotate.ANGLE))])
        assert again.support.size == r["support"]
    text = rotate.format_rotations(out)
    header = text.splitlines()[0]
    for col in ("support", "cold", "warm +2deg", "warm lam+10%", "lower bd", "cold/LB", "newton"):
        assert col in header
    assert len(text.splitlines()) >= 4


def test_rotate_without_large_is_a_one_line_error(capsys):
    from lqh.cli.main import main
    assert main(["bench", "--rotate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--large" in err


@pytest.mark.parametrize("extra", [[], ["--rotate"]])
def test_large_bench_missing_mesh_exits_2(extra, capsys):
    from lqh.cli.main import main
    assert main(["bench", "--large", *extra, "/nonexistent.obj"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nonexistent" in err
