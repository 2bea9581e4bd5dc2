"""The app through its headless script mode: real EGL rendering, picking and synthetic mouse events.

Each test runs ``app.py --headless --script`` in its own process (the GL
backend is chosen once per process), and checks what the app printed and
wrote against independent computations.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lqh
from lqh.app.png import read_png

ROOT = Path(__file__).resolve().parents[1]
SHOTS = Path(__file__).resolve().parent / "screenshots"


def app_env(tmp_path):
    """The app's autosave goes to the test's own folder, never the user's."""
    return {**os.environ, "LQH_STATE_DIR": str(tmp_path / "state")}


def run_app(tmp_path, actions, mesh=None, extra=(), timeout=300):
    script = tmp_path / f"script{len(list(tmp_path.glob('script*.json')))}.json"
    script.write_text(json.dumps(actions))
    cmd = [sys.executable, str(ROOT / "app.py"), "--headless", "--script", str(script), "--size", "1024", "700"]
    if mesh is not None:
        cmd.insert(2, str(mesh))
    cmd += [str(x) for x in extra]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=tmp_path, env=app_env(tmp_path))
    events = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
    return p.returncode, events, p.stderr


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "sphere.obj"
    V, F = lqh.icosphere(4)
    lqh.write_mesh(path, V, F)
    return path, V, F


CAM = {"camera": {"eye": [0.0, 0.0, 4.0], "target": [0.0, 0.0, 0.0]}}


def front_vertex(V):
    return int(np.argmax(V[:, 2]))          # faces the camera at (0, 0, 4)


def expected_offset(cam, window, p, delta):
    """World offset of a drag by ``delta`` pixels in the camera-facing plane through ``p`` (pinhole model)."""
    view = np.array(cam["viewMat"], dtype=float).reshape(4, 4)
    fov = np.deg2rad(cam["fov"])
    W, H = window
    q = view @ np.append(p, 1.0)
    depth = -q[2]
    f = 1.0 / np.tan(fov / 2)
    dx_cam = delta[0] / (W / 2) * depth * (W / H) / f
    dy_cam = -delta[1] / (H / 2) * depth / f
    R = view[:3, :3]
    return R.T @ np.array([dx_cam, dy_cam, 0.0])


def test_ctrl_click_selects_exactly_the_vertex_and_drag_moves_it(tmp_path, sphere):
    path, V, F = sphere
    v = front_vertex(V)
    out = tmp_path / "out.obj"
    code, ev, err = run_app(tmp_path, [CAM, {"set": {"radius": 0.3}}, {"report": True},
                                       {"ctrl_click": {"vertex": v}}, {"wait": "solve"}, {"report": True},
                                       {"drag": {"vertex": v, "by": [80, -60], "steps": 8}}, {"wait": "solve"},
                                       {"report": True}, {"export": str(out)}], mesh=path)
    assert code == 0, err
    reports = [e for e in ev if e["event"] == "report"]
    assert reports[1]["handles"] == [v]
    before, after = reports[1], reports[2]
    assert after["camera"]["viewMat"] == before["camera"]["viewMat"]          # the camera did not move
    want = expected_offset(before["camera"], before["window"], V[v], (80, -60))
    got = np.array(after["offset"])
    # the synthetic mouse lands on whole pixels: allow one pixel of world size
    pix = 2 * np.tan(np.deg2rad(before["camera"]["fov"]) / 2) * (4.0 - V[v, 2]) / before["window"][1]
    assert np.linalg.norm(got - want) <= 1.5 * pix, (got, want)
    m = lqh.read_mesh(out)
    np.testing.assert_allclose(m.V[v] - V[v], got, atol=1e-9)
    moved = np.any(m.V != V, axis=1)
    assert 1 < moved.sum() < len(V)                                          # local
    res = lqh.Deformer(V, F).set_handles([[v]]).deform(offsets=[got], radius=0.3)
    np.testing.assert_array_equal(np.flatnonzero(moved), res.support)         # outside the support: untouched
    np.testing.assert_allclose(m.V, res.V, atol=1e-9)
    solves = [e for e in ev if e["event"] == "solve"]
    assert solves and all(e["ok"] and e["kkt_residual"] <= 1e-6 for e in solves)


def test_lambda_slider_support_is_monotone_and_undo_is_exact(tmp_path, sphere):
    path, V, F = sphere
    v = front_vertex(V)
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    acts = [CAM, {"select": [v]}, {"drag": {"vertex": v, "by": [40, 40], "steps": 4}}, {"wait": "solve"},
            {"export": str(a)}]
    for lam in (1e3, 3e3, 1e4, 3e4, 1e5):
        acts += [{"set": {"lam": lam}}, {"wait": "solve"}]
    acts += [{"drag": {"vertex": v, "by": [-50, 10], "steps": 4}}, {"wait": "solve"}, {"set": {"lam": 1e3}},
             {"wait": "solve"}, {"undo": True}, {"wait": "solve"}, {"report": True}, {"undo": True},
             {"wait": "solve"}, {"report": True}, {"export": str(b)}]
    code, ev, err = run_app(tmp_path, acts, mesh=path)
    assert code == 0, err
    canon = [e for e in ev if e["event"] == "solve" and e["canonical"]]
    sizes = {}
    for e in canon:
        if e.get("lam") in (1e3, 3e3, 1e4, 3e4, 1e5):
            sizes[e["lam"]] = e["support_size"]
    assert len(sizes) == 5
    vals = [sizes[k] for k in sorted(sizes)]
    assert vals == sorted(vals, reverse=True) and vals[0] > vals[-1]
    # the first undo brings back lam 1e5 (the second drag stays), the second the first drag's offset
    undone = [e for e in ev if e["event"] == "report"]
    assert undone[0]["params"]["lam"] == 1e5 and not undone[0]["params"]["use_radius"]
    assert undone[0]["offset"] != undone[1]["offset"] and undone[1]["params"] == undone[0]["params"]
    ma, mb = lqh.read_mesh(a), lqh.read_mesh(b)
    ref = lqh.Deformer(V, F).set_handles([[v]])
    off = ma.V[v] - V[v]
    np.testing.assert_array_equal(mb.V[v], ma.V[v])                       # the handle is back, exactly
    np.testing.assert_allclose(mb.V, ref.deform(offsets=[off], lam=1e5).V, atol=1e-9)


def test_session_save_then_load_is_bit_for_bit(tmp_path, sphere):
    path, V, F = sphere
    v = front_vertex(V)
    s, a, b = tmp_path / "s.json", tmp_path / "a.ply", tmp_path / "b.ply"
    code, ev, err = run_app(tmp_path, [CAM, {"set": {"brush": 0.05, "radius": 0.25}}, {"ctrl_click": {"vertex": v}},
                                       {"wait": "solve"}, {"drag": {"vertex": v, "by": [30, -70], "steps": 6}},
                                       {"wait": "solve"}, {"save_session": str(s)}, {"export": str(a)}], mesh=path)
    assert code == 0, err
    data = json.loads(s.read_text())
    assert len(data["handles"]) > 1 and data["params"]["radius"] == 0.25
    code, ev, err = run_app(tmp_path, [{"wait": "solve"}, {"export": str(b)}], extra=["--session", s])
    assert code == 0, err
    assert a.read_bytes() == b.read_bytes()


def test_session_for_a_changed_mesh_is_refused(tmp_path, sphere):
    path, V, F = sphere
    s = tmp_path / "s.json"
    code, _, err = run_app(tmp_path, [{"select": [3]}, {"wait": "solve"}, {"save_session": str(s)}], mesh=path)
    assert code == 0, err
    data = json.loads(s.read_text())
    other = tmp_path / "changed.obj"
    lqh.write_mesh(other, V * 1.01, F)
    data["mesh"] = str(other)
    s.write_text(json.dumps(data))
    code, _, err = run_app(tmp_path, [], extra=["--session", s])
    assert code == 2 and "different mesh" in err and err.count("\n") == 1


def test_bad_mesh_load_keeps_the_current_mesh(tmp_path, sphere):
    path, V, F = sphere
    v = front_vertex(V)
    a = tmp_path / "a.obj"
    code, ev, err = run_app(tmp_path, [CAM, {"select": [v]}, {"drag": {"vertex": v, "by": [40, 0], "steps": 3}},
                                       {"wait": "solve"}, {"export": str(a)}, {"load": str(tmp_path / "nope.obj")}],
                            mesh=path)
    assert code == 2 and "nope.obj" in err and "kept the current mesh" in err and err.count("\n") == 1
    assert a.exists()


FAULT = """
import sys, numpy as np, polyscope as ps, lqh
sys.path.insert(0, "tests")
from lqh.app.viewer import App
from solver_faults import Raise
ps.set_use_prefs_file(False); ps.set_allow_headless_backends(True); ps.init("openGL3_egl")
ps.set_window_size(800, 600); ps.set_frame_tick_limit_fps_mode("ignore_limits")
app = App(lqh.read_mesh(sys.argv[1]))
ps.set_user_callback(app.callback)
app.session.set_handles([int(sys.argv[2])]); app.session.set_transform([0, 0, 0.2]); app.submit(); app.wait_solve()
good = app.V_shown.copy()
assert not app.warning and np.any(good != app.session.mesh.V)
app.worker.fault = Raise("injected: singular window system")      # (in the solver process)
app.session.set_transform([0, 0.1, 0.3]); app.submit(); app.wait_solve()
assert "injected" in app.warning, app.warning
assert np.array_equal(app.V_shown, good)                    # the last good result stays
app.worker.fault = None
app.session.set_transform([0, 0.1, 0.3]); app.submit(); app.wait_solve()
assert not app.warning and not np.array_equal(app.V_shown, good)
app.worker.stop()
print("ok")
"""


def test_failed_solve_keeps_the_last_good_result_with_a_warning(tmp_path, sphere):
    path, V, F = sphere
    p = subprocess.run([sys.executable, "-c", FAULT, str(path), str(front_vertex(V))], capture_output=True,
                       text=True, timeout=300, cwd=ROOT, env=app_env(tmp_path))
    assert p.returncode == 0 and p.stdout.strip().endswith("ok"), p.stderr[-2000:]


@pytest.mark.parametrize("script,msg", [
    ({"x": 1}, "must be a JSON list"),
    ([{"jump": 1}], "unknown action 'jump'"),
    ([{"ctrl_click": [1]}], "bad argument for 'ctrl_click'"),
    ([{"set": {"colour": 1}}], "bad argument for 'set'"),
    ([{"select": [10 ** 9]}], "out of range"),
    ([{"set": {"lam": -1}}], "\"lam\" must be a finite number > 0"),
])
def test_bad_scripts_exit_2_with_one_line(tmp_path, sphere, script, msg):
    path, V, F = sphere
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(script))
    p = subprocess.run([sys.executable, str(ROOT / "app.py"), str(path), "--headless", "--script", str(f)],
                       capture_output=True, text=True, timeout=120, env=app_env(tmp_path))
    assert p.returncode == 2 and msg in p.stderr and p.stderr.count("\n") == 1, p.stderr
    assert "Traceback" not in p.stderr


def test_a_drag_from_a_hidden_vertex_is_refused_in_one_line(tmp_path, sphere):
    """A script's drag starts where a user would press, at the vertex's pixel. The sphere's back
    vertex is hidden there: the press would act on the front vertex drawn over it, and the drag
    would move nothing (found on the horse, whose vertex 100 faces away from the default camera).
    The script stops with one line naming both vertices; `project` says which vertices are visible."""
    path, V, F = sphere
    back, front = int(np.argmin(V[:, 2])), front_vertex(V)
    code, ev, err = run_app(tmp_path, [CAM, {"project": back}, {"project": front}, {"select": [back]},
                                       {"drag": {"vertex": back, "by": [40, 0], "steps": 3}}], mesh=path)
    proj = {e["vertex"]: e for e in ev if e.get("event") == "project"}
    assert proj[back]["visible"] is False and proj[front]["visible"] is True
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"vertex {back} is not visible at its pixel" in err and "a press there finds vertex" in err
    code, ev, err = run_app(tmp_path, [CAM, {"ctrl_click": {"vertex": back}}], mesh=path)
    assert code == 2 and f"vertex {back} is not visible at its pixel" in err and err.count("\n") == 1, err


def test_no_display_says_so_in_one_line(tmp_path):
    env = {k: v for k, v in app_env(tmp_path).items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    p = subprocess.run([sys.executable, str(ROOT / "app.py")], capture_output=True, text=True, timeout=60, env=env)
    assert p.returncode == 2 and "no display" in p.stderr and "--headless" in p.stderr
    assert p.stderr.count("\n") == 1


def _compare(name, img, tmp_path, mean_tol=2.0, max_share=0.01):
    """Compare with tests/screenshots/NAME.png; LQH_UPDATE_SCREENSHOTS=1 rewrites the reference."""
    from lqh.app.png import write_png
    ref_path = SHOTS / f"{name}.png"
    if os.environ.get("LQH_UPDATE_SCREENSHOTS") or not ref_path.exists():
        if not os.environ.get("LQH_UPDATE_SCREENSHOTS"):
            pytest.fail(f"no reference {ref_path}; run with LQH_UPDATE_SCREENSHOTS=1 to create it")
        SHOTS.mkdir(exist_ok=True)
        write_png(ref_path, img)
        return
    ref = read_png(ref_path)
    assert ref.shape == img.shape
    diff = np.abs(ref[..., :3].astype(int) - img[..., :3].astype(int))
    mean, share = diff.mean(), (diff.max(axis=2) > 48).mean()
    if mean > mean_tol or share > max_share:
        write_png(tmp_path / f"{name}-diff.png", np.clip(diff * 4, 0, 255).astype(np.uint8))
        write_png(tmp_path / f"{name}-got.png", img)
        pytest.fail(f"screenshot {name} differs: mean {mean:.2f} (tol {mean_tol}), {share:.2%} pixels off "
                    f"(tol {max_share:.0%}); see {tmp_path}/{name}-diff.png")


def test_screenshot_regression(tmp_path, sphere):
    path, V, F = sphere
    v = front_vertex(V)
    shot0, shot1 = tmp_path / "rest.png", tmp_path / "drag.png"
    code, ev, err = run_app(tmp_path, [CAM, {"screenshot": str(shot0)}, {"set": {"brush": 0.04, "radius": 0.35}},
                                       {"ctrl_click": {"vertex": v}}, {"wait": "solve"},
                                       {"drag": {"vertex": v, "by": [120, -80], "steps": 5}}, {"wait": "solve"},
                                       {"screenshot": str(shot1)}], mesh=path)
    assert code == 0, err
    rest, drag = read_png(shot0), read_png(shot1)
    assert rest.shape == drag.shape == (700, 1024, 3)
    assert np.abs(rest.astype(int) - drag.astype(int)).mean() > 1.0          # the view changed
    _compare("sphere_rest", rest, tmp_path)
    _compare("sphere_drag", drag, tmp_path)


def test_merge_view_toggles_between_the_fields(tmp_path):
    body, head = ROOT / "assets" / "merge_body.obj", ROOT / "assets" / "merge_head.obj"
    shots = [tmp_path / "loc.png", tmp_path / "har.png"]
    code, ev, err = run_app(tmp_path, [{"merge": {"source": str(head), "target": str(body)}},
                                       {"camera": {"eye": [0.2, -4.5, 2.4], "target": [0.2, 0.0, 2.4]}},
                                       {"screenshot": str(shots[0])}, {"merge_view": "harmonic"},
                                       {"camera": {"eye": [0.2, -4.5, 2.4], "target": [0.2, 0.0, 2.4]}},
                                       {"screenshot": str(shots[1])}, {"report": True}, {"merge_view": False},
                                       {"report": True}])
    assert code == 0, err
    reports = [e for e in ev if e["event"] == "report"]
    m = reports[0]["merge"]
    assert reports[0]["merge_view"] == "harmonic" and reports[1]["merge_view"] is None
    src = lqh.read_mesh(head)
    assert m["localized"]["moved_source_vertices"] < m["harmonic"]["moved_source_vertices"] == src.n_vertices
    assert m["localized"]["edge_manifold"] and m["localized"]["boundary_loops"] == 0
    a, b = read_png(shots[0]), read_png(shots[1])
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 0.5           # the two fields look different


def test_crash_then_restore(tmp_path, sphere):
    """Kill the app mid-session; the next start offers the autosaved session, and --restore brings it back."""
    import signal
    import time
    path, V, F = sphere
    v = front_vertex(V)
    script = tmp_path / "long.json"
    script.write_text(json.dumps([CAM, {"select": [v]}, {"drag": {"vertex": v, "by": [40, -30], "steps": 4}},
                                  {"wait": "solve"}, {"report": True}, {"pause": 120}]))
    proc = subprocess.Popen([sys.executable, str(ROOT / "app.py"), str(path), "--headless", "--script", str(script)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=app_env(tmp_path))
    saved = tmp_path / "state" / "autosave.json"
    report = None
    t0 = time.time()
    for line in proc.stdout:
        if line.startswith('{"event": "report"'):
            report = json.loads(line)
            break
    while time.time() - t0 < 120:
        if saved.exists() and json.loads(saved.read_text())["offset"] == report["offset"]:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert report is not None and report["handles"] == [v]
    code, ev, err = run_app(tmp_path, [{"wait": "solve"}, {"report": True}], mesh=path, extra=["--restore"])
    assert code == 0, err
    assert any(e["event"] == "restore_available" for e in ev)
    after = [e for e in ev if e["event"] == "report"][-1]
    assert after["handles"] == report["handles"] and after["offset"] == report["offset"]
    # a clean exit leaves no offer behind
    code, ev, err = run_app(tmp_path, [{"report": True}], mesh=path)
    assert code == 0 and not any(e["event"] == "restore_available" for e in ev)


def test_app_bench_runs_both_solver_designs(tmp_path, sphere):
    """python -m benchmarks.app_bench end to end on a small mesh: its four rows, each with frame statistics; the
    drags with the solver on report the solve times of the solves they showed."""
    path, V, F = sphere
    p = subprocess.run([sys.executable, "-m", "benchmarks.app_bench", str(path), "--steps", "30", "--size", "320", "240",
                        "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT, env=app_env(tmp_path))
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    runs = [r["run"] for r in out["rows"]]
    assert runs == ["idle (no input, no solver)", "drag, solver off", "drag, solver process",
                    "drag, solver thread (before)"]
    for r in out["rows"]:
        assert np.isfinite(r["frame_ms"]["median"]) and r["frame_ms"]["median"] > 0
        assert (r["solve_ms"] is None) == (r["solves_applied"] == 0)


def test_merge_runs_when_the_app_is_started_as_a_module(tmp_path):
    """`python -m lqh.app` makes lqh.app the main module, which a spawned merge process cannot import
    by that name (found in review: the merge crashed the app); the merge function lives elsewhere."""
    script = tmp_path / "m.json"
    script.write_text(json.dumps([{"merge": {"source": str(ROOT / "assets" / "merge_head.obj"),
                                             "target": str(ROOT / "assets" / "merge_body.obj")}},
                                  {"report": True}]))
    p = subprocess.run([sys.executable, "-m", "lqh.app", "--headless", "--script", str(script)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT, env=app_env(tmp_path))
    assert p.returncode == 0, p.stderr[-2000:]
    reports = [e for e in (json.loads(line) for line in p.stdout.splitlines() if line.startswith("{"))
               if e.get("event") == "report"]
    assert reports and set(reports[0]["merge"]) == {"harmonic", "localized"}, p.stdout[-2000:]


IN_PROCESS = """
import json, sys, numpy as np, polyscope as ps, lqh
from lqh.app.scene import configure
from lqh.app.viewer import App
from lqh.core.demo import demo_mesh_path
ps.set_use_prefs_file(False); ps.set_allow_headless_backends(True); ps.init("openGL3_egl")
configure(ps, (1024, 700)); ps.set_frame_tick_limit_fps_mode("ignore_limits")
mesh = sys.argv[1] if len(sys.argv) > 1 and sys.argv[1] else str(demo_mesh_path("blob.obj"))
app = App(lqh.read_mesh(mesh))
ps.set_user_callback(app.callback); ps.set_open_imgui_window_for_user_callback(True)
app.tick(2)
def act(a):
    app.run_action(a)
"""


def run_in_app(tmp_path, body, mesh=""):
    """Run ``body`` in a process with an App on ``mesh`` (default: the built-in blob), driven through
    ``act(action)`` (App.run_action, the scripted input path); returns its JSON lines."""
    p = subprocess.run([sys.executable, "-c", IN_PROCESS + body + "\napp.worker.stop()\n", str(mesh)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT, env=app_env(tmp_path))
    assert p.returncode == 0, p.stderr[-3000:]
    return [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]


def _greyish(rgb):
    """Unsaturated and not dark: the "not moved" grey (and the pale specks blended towards it)."""
    rgb = np.asarray(rgb, dtype=float)
    mx, mn = rgb.max(axis=-1), rgb.min(axis=-1)
    return (mx > 60) & ((mx - mn) < 0.45 * mx)


@pytest.mark.parametrize("radius", [0.25, 0.4])
def test_no_vertex_inside_the_support_is_drawn_as_not_moved(tmp_path, radius):
    """Issue 21 item 2: exact zeros of the field inside the region (where it changes sign) are coloured
    by displacement, not in the "not moved" grey, in the colours given to the viewer and on screen."""
    shot = tmp_path / "shot.png"
    body = f"""
from lqh.viz.colours import ZERO_GREY
act({{"set": {{"radius": {radius}}}}}); act({{"select": [6965]}})
act({{"drag": {{"vertex": 6965, "by": [60, -50], "steps": 10}}}}); act({{"wait": "solve"}})
act({{"screenshot": {str(shot)!r}}})
V0 = app.session.mesh.V
grey = np.all(np.abs(app.colors_shown - ZERO_GREY) < 1e-9, axis=1)
eye = np.asarray(ps.get_view_camera_parameters().get_position(), dtype=float)
Vs, F = app.V_shown, app.session.mesh.F
fn = np.cross(Vs[F[:, 1]] - Vs[F[:, 0]], Vs[F[:, 2]] - Vs[F[:, 0]])
vn = np.zeros_like(Vs)
for k in range(3):
    np.add.at(vn, F[:, k], fn)
vn /= np.linalg.norm(vn, axis=1, keepdims=True)
to_eye = eye - Vs
facing = (vn * to_eye).sum(axis=1) > 0.5 * np.linalg.norm(to_eye, axis=1)    # seen nearly head-on
visible = [[int(v), app.project(Vs[v])] for v in np.flatnonzero(facing & np.all(app.U_shown == 0, axis=1))]
print(json.dumps({{"U": app.U_shown.tolist(), "grey": grey.tolist(), "visible": visible}}))
"""
    out = run_in_app(tmp_path, body)[-1]
    from lqh.core.demo import demo_mesh_path
    mesh = lqh.read_mesh(demo_mesh_path("blob.obj"))
    F, n = mesh.F, mesh.n_vertices
    moved = np.any(np.asarray(out["U"]) != 0, axis=1)
    grey = np.asarray(out["grey"])
    assert 100 < moved.sum() < n // 2
    # independent of the app's rule: a vertex that moved, or a still one whose neighbours all moved, or a
    # still one in a small still patch (under 1% of the mesh), is inside the support
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(float)
    n_moved_nb = A @ moved.astype(float)
    surrounded = ~moved & (n_moved_nb == A.sum(axis=1).A1)
    still = ~moved
    S = sp.diags(still.astype(float)) @ A @ sp.diags(still.astype(float))
    _, lab = connected_components(S, directed=False)
    sizes = np.bincount(lab, weights=still.astype(float))
    small = still & (sizes[lab] < 0.01 * n)
    inside = moved | surrounded | small
    assert surrounded.sum() + small.sum() > 0            # the case of the issue: exact zeros inside
    assert not (grey & inside).any(), np.flatnonzero(grey & inside)[:20]
    far = np.argmax(np.linalg.norm(mesh.V - mesh.V[6965], axis=1))
    assert grey[far] and grey.sum() > n // 2               # the far side is drawn as not moved
    # on screen: around every still vertex inside the support that faces the camera, no grey pixel
    img = read_png(shot)[..., :3]
    specks = []
    for v, (x, y) in out["visible"]:
        if inside[v] and 1 <= x < img.shape[1] - 1 and 1 <= y < img.shape[0] - 1:
            block = img[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2]
            if _greyish(block).any():
                specks.append(v)
    assert sum(inside[v] for v, _ in out["visible"]) > 0 and not specks, specks


def test_typed_values_notices_undo_and_the_panel_as_a_newcomer_meets_them(tmp_path, sphere):
    """Issue 21 items 1, 4, 5, 6, 7, 8, 9 through the scripted input path (synthetic keys and mouse)."""
    path, V, F = sphere
    v = front_vertex(V)
    s = [tmp_path / f"s{k}.json" for k in range(6)]
    rest = tmp_path / "rest.obj"
    acts = [CAM, {"report": True}, {"wait": "ready"}, {"report": True},                         # 0 set-up, 1 ready
            {"ctrl_click": {"vertex": v}}, {"wait": "solve"}, {"report": True},                 # 2 a handle
            {"drag": {"vertex": v, "by": [60, -40], "steps": 4}}, {"wait": "solve"}, {"report": True},   # 3
            {"save_session": str(s[0])},
            {"type": {"widget": "radius", "text": "0"}}, {"report": True},                      # 4 refused
            {"type": {"widget": "radius", "text": "0.4"}}, {"wait": "solve"}, {"report": True},  # 5 one solve
            {"save_session": str(s[1])},
            {"type": {"widget": "radius", "text": "0.1", "end": "escape"}}, {"wait": "solve"}, {"report": True},  # 6
            {"type": {"widget": "lambda", "text": "2000", "end": "away"}}, {"wait": "solve"}, {"report": True},  # 7
            {"save_session": str(s[2])},
            {"undo": True}, {"wait": "solve"}, {"save_session": str(s[3])},
            {"undo": True}, {"wait": "solve"}, {"save_session": str(s[4])},
            {"redo": True}, {"redo": True}, {"wait": "solve"}, {"save_session": str(s[5])},
            {"set": {"mode": "global"}}, {"wait": "solve"}, {"report": True}, {"export": str(rest)},   # 8
            {"set": {"mode": "grouped", "energy": "harmonic"}}, {"wait": "solve"}, {"report": True}]  # 9
    code, ev, err = run_app(tmp_path, acts, mesh=path, extra=["--size", "1280", "800"])
    assert code == 0, err
    rep = [e for e in ev if e["event"] == "report"]
    assert rep[0]["status"][0].startswith(("setting up: ", "ready"))
    assert rep[1]["status"][0] == "ready: Ctrl+click a vertex to add a handle"
    assert rep[2]["status"][0] == "1 handle set: Ctrl+drag to move it"
    assert rep[3]["status"][0].startswith("solved in ") and "vertices move" in rep[3]["status"][1]
    # typed values: "0" is refused with one notice and no solve; "0.4" starts exactly one solve
    assert rep[4]["notice"] == "error: radius must be a positive number, got 0.0"
    assert rep[4]["params"] == rep[3]["params"]
    at = [k for k, e in enumerate(ev) if e["event"] == "report"]

    def solves_between(a, b):
        return [e for e in ev[at[a]:at[b]] if e["event"] == "solve"]
    assert solves_between(3, 4) == []
    typed = solves_between(4, 5)
    assert len(typed) == 1 and abs(typed[0]["radius"] - 0.4) < 0.03
    assert rep[5]["params"]["radius"] == 0.4 and rep[5]["notice"] == ""          # the notice went at the good solve
    assert solves_between(5, 6) == [] and rep[6]["params"] == rep[5]["params"]    # Escape: nothing changed
    typed = solves_between(6, 7)
    assert len(typed) == 1 and typed[0]["lam"] == 2000.0
    data = [json.loads(f.read_text()) for f in s]
    assert data[2]["params"]["lam"] == 2000.0 and not data[2]["params"]["use_radius"]
    assert data[3] == data[1] and data[4] == data[0] and data[5] == data[2]          # undo/redo: exactly
    # the panel: its rows hold still whatever the status and notices say, and it fits the window
    assert all(r["panel_rows"] == rep[0]["panel_rows"] for r in rep)
    assert rep[0]["panel_rows"]["end"] < 800 - 30          # (the panel starts 10 px down; 914 before)
    assert rep[0]["paths"]["export"] == str(path.parent / "sphere-deformed.obj")
    # global mode with no fixed vertices keeps the mesh still, and says why
    assert "needs fixed vertices" in rep[8]["status"][0]
    np.testing.assert_array_equal(lqh.read_mesh(rest).V, V)
    assert "brush radius" in rep[9]["hint"]


def test_merge_toggles_keep_the_users_camera(tmp_path):
    """Issue 21 item 3: the merge result is framed (from the side of its seam) the first time it is shown;
    toggling between the fields keeps the camera the user set, and the deformation view gets its own back."""
    body, head = ROOT / "assets" / "merge_body.obj", ROOT / "assets" / "merge_head.obj"
    user = {"camera": {"eye": [1.5, 0.4, 4.0], "target": [0.1, 0.0, 2.0]}}
    code, ev, err = run_app(tmp_path, [{"report": True}, {"merge": {"source": str(head), "target": str(body)}},
                                       {"report": True}, user, {"report": True}, {"merge_view": "harmonic"},
                                       {"report": True}, {"merge_view": "localized"}, {"report": True},
                                       {"merge_view": False}, {"report": True}])
    assert code == 0, err
    cams = [np.array(e["camera"]["viewMat"]) for e in ev if e["event"] == "report"]
    deform, framed, mine, harmonic, localized, back = cams
    assert np.abs(framed - deform).max() > 1e-3 and np.abs(mine - framed).max() > 1e-3
    np.testing.assert_array_equal(harmonic, mine)
    np.testing.assert_array_equal(localized, mine)
    np.testing.assert_array_equal(back, deform)
    # framed from the side: the seam's axis (the merged shape's long axis) lies across the view, not along it
    look = -framed.reshape(4, 4)[2, :3]
    m = lqh.read_mesh(body)
    _, _, Vt = np.linalg.svd(m.V - m.V.mean(axis=0), full_matrices=False)
    assert abs(look @ Vt[0]) < 0.3


def test_a_mesh_opens_between_the_panels(tmp_path):
    """Issue 21 item 5: the blob opens in the space between polyscope's panel (left, to 335 px) and the
    app's (right, 360 px); in a 640-px window (only the app's panel) a drag on it works."""
    from lqh.core.demo import demo_mesh_path
    V = lqh.read_mesh(demo_mesh_path("blob.obj")).V
    ends = [int(np.argmin(V[:, 0])), int(np.argmax(V[:, 0])), int(np.argmin(V[:, 1])), int(np.argmax(V[:, 1]))]
    code, ev, err = run_app(tmp_path, [{"project": v} for v in ends], extra=["--size", "1280", "800"])
    assert code == 0, err
    px = [e["pixel"] for e in ev if e["event"] == "project"]
    assert all(335 < x < 1280 - 360 and 0 < y < 800 for x, y in px), px
    code, ev, err = run_app(tmp_path, [{"select": [6965]}, {"drag": {"vertex": 6965, "by": [40, -30], "steps": 4}},
                                       {"wait": "solve"}, {"report": True}], extra=["--size", "640", "480"])
    assert code == 0, err
    assert any(x != 0 for x in [e for e in ev if e["event"] == "report"][-1]["offset"])


def test_the_handle_gizmo_leaves_with_the_deformation_view_and_comes_back_with_it(tmp_path):
    """The gizmo belongs to the handles: it is off the screen while a merge result is shown, and back,
    and moving them, with the deformation view. (polyscope's remove_all_structures leaves gizmos in
    place: found trying it, the old gizmo stayed over the merge, and leaving the merge view crashed the
    app making a new gizmo of the same name.)"""
    head, body = str(ROOT / "assets" / "merge_head.obj"), str(ROOT / "assets" / "merge_body.obj")
    code = f"""
act({{"select": [6965]}}); act({{"gizmo": {{"translate": [0, 0.1, 0]}}}}); act({{"wait": "solve"}})
first = app.gizmo.widget
act({{"merge": {{"source": {head!r}, "target": {body!r}}}}}); act({{"merge_view": "harmonic"}})
in_merge = app.gizmo.widget
act({{"merge_view": False}})
back = app.gizmo.widget
act({{"gizmo": {{"translate": [0, 0.1, 0]}}}}); act({{"wait": "solve"}})
print(json.dumps({{"first": first is not None, "in_merge": in_merge is None, "back": back is not None,
                  "new": back is not first, "offset": list(app.session.edit.offset), "warning": app.warning}}))
"""
    out = run_in_app(tmp_path, code)[-1]
    assert out["first"] and out["in_merge"] and out["back"] and out["new"], out
    np.testing.assert_allclose(out["offset"], [0.0, 0.2, 0.0], atol=1e-6)      # (the gizmo keeps float32)
    assert not out["warning"]


def test_a_mesh_whose_faces_point_inwards_shows_its_colours(tmp_path, sphere):
    """horse.ply's faces point inwards: every face the camera sees is a back face, and with back faces
    in one custom colour the displacement colours were invisible. The same drag on the sphere with
    its faces reversed renders like the sphere itself, colours included."""
    path, V, F = sphere
    flipped = tmp_path / "inward.obj"
    lqh.write_mesh(flipped, V, F[:, ::-1])
    v = front_vertex(V)
    shots = []
    for k, mesh in enumerate((path, flipped)):
        shot = tmp_path / f"drag{k}.png"
        code, ev, err = run_app(tmp_path, [CAM, {"set": {"brush": 0.04, "radius": 0.35}},
                                           {"ctrl_click": {"vertex": v}}, {"wait": "solve"},
                                           {"drag": {"vertex": v, "by": [120, -80], "steps": 5}}, {"wait": "solve"},
                                           {"screenshot": str(shot)}], mesh=mesh)
        assert code == 0, err
        shots.append(read_png(shot).astype(int))
    out, inward = shots
    colourful = lambda img: (img.max(axis=2) - img.min(axis=2) > 80).mean()   # jet, not the grey mesh
    assert colourful(out) > 0.01 and colourful(inward) > 0.5 * colourful(out)
    assert np.abs(out - inward).mean() < 8.0
