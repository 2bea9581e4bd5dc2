"""The app's state without a window: edits, undo/redo, sessions, the solver worker (thread and process), PNG files."""
import json
import time
from pathlib import Path

import numpy as np
import pytest

import lqh
from lqh.app.png import read_png, write_png
from lqh.app.process import SolverProcess
from lqh.app.regions import support_boundary
from lqh.app.session import Params, Session
from lqh.app.worker import SolverWorker
from lqh.app.script import check_script
from lqh.errors import InputError
from lqh.core.mesh import Mesh


@pytest.fixture
def session(tmp_path):
    V, F = lqh.icosphere(3)
    path = tmp_path / "s.obj"
    lqh.write_mesh(path, V, F)
    return Session(lqh.read_mesh(path))


def test_toggle_brush_undo_redo(session):
    s = session
    s.toggle_handle(5)
    assert s.edit.handles == (5,)
    s.toggle_handle(5)
    assert s.edit.handles == ()
    s.params.brush = 0.1
    s.toggle_handle(5)
    region = s.edit.handles
    d = np.linalg.norm(s.mesh.V[list(region)] - s.mesh.V[5], axis=1)
    assert len(region) > 1 and d.max() <= 0.1 * s.diagonal + 1e-12
    s.set_transform([0, 0, 0.1])
    s.begin_drag()
    for t in (0.2, 0.3, 0.4):
        s.set_transform([0, 0, t], record=False)
    s.end_drag()
    assert s.edit.offset == (0.0, 0.0, 0.4)
    assert s.undo() and s.edit.offset == (0.0, 0.0, 0.1)          # the drag is one step
    assert s.redo() and s.edit.offset == (0.0, 0.0, 0.4)
    s.toggle_fixed(100)
    assert 100 in s.edit.fixed
    assert s.undo() and s.undo() and s.undo() and s.edit.handles == region and s.edit.offset == (0, 0, 0)
    s.reset()
    assert s.edit.handles == () and s.undo() and s.edit.handles == region


def test_session_round_trip_and_hash_check(session, tmp_path):
    s = session
    s.set_handles([1, 2, 3])
    s.set_fixed([50])
    s.set_transform([0.1, 0.2, 0.3])
    s.params.lam, s.params.use_radius, s.params.mode = 1234.5, False, "paper"
    f = tmp_path / "sess.json"
    s.save(f)
    t = Session(lqh.read_mesh(s.mesh.path))
    t.apply(Session.read(f))
    assert t.edit == s.edit and t.params == s.params
    other = Session(Mesh(s.mesh.V * 2, s.mesh.F))
    with pytest.raises(InputError, match="different mesh"):
        other.apply(Session.read(f))
    f.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        Session.read(f)
    f.write_text(json.dumps({"version": 99}))
    with pytest.raises(InputError, match="not an lqh session"):
        Session.read(f)


def test_params_and_scripts_are_checked():
    with pytest.raises(InputError, match="mode must be"):
        Params(mode="bogus").check()
    with pytest.raises(InputError, match="lam must be"):
        Params(lam=float("nan")).check()
    check_script([{"select": [1]}, {"drag": {"vertex": 1, "by": [3, 4]}}, {"wait": "solve"}])
    for bad, msg in (([{"drag": {"from": [1, 2]}}], "bad argument"), ([{"wait": "forever"}], "bad argument"),
                     ([1], "one key"), ([{"a": 1, "b": 2}], "one key")):
        with pytest.raises(InputError, match=msg):
            check_script(bad)


WORKERS = pytest.mark.parametrize("Worker", [SolverWorker, SolverProcess], ids=["thread", "process"])


@WORKERS
def test_worker_coalesces_and_answers_the_newest(session, Worker):
    s = session
    w = Worker(s.mesh)
    try:
        s.set_handles([0])
        ids = []
        for k in range(30):
            s.set_transform([0, 0, 0.1 + 0.01 * k], record=False)
            ids.append(w.submit(s.request()))
        replies = []
        t0 = time.time()
        while (not replies or replies[-1].request.id != ids[-1]) and time.time() - t0 < 60:
            try:
                replies.append(w.replies.get(timeout=1))
            except Exception:
                pass
        assert replies[-1].request.id == ids[-1] and len(replies) < len(ids)      # stale requests were dropped
        last = replies[-1]
        assert last.ok and last.stats["kkt_residual"] <= 1e-6
        ref = lqh.Deformer(s.mesh.V, s.mesh.F).set_handles([[0]]).deform(offsets=[[0, 0, 0.39]], radius=0.25)
        np.testing.assert_allclose(last.V, ref.V, atol=1e-9)
        np.testing.assert_array_equal(last.magnitude > 0, np.any(ref.U != 0, axis=1))
    finally:
        w.stop()


def test_support_boundary_ignores_islands_inside_the_support():
    V, F = lqh.grid(21, 21)
    moved = np.hypot(V[:, 0] - 0.5, V[:, 1] - 0.5) < 0.3
    centre = 10 * 21 + 10
    moved[centre] = False                              # an exact zero inside the region
    nodes, edges = support_boundary(F, moved, V)
    r = np.hypot(nodes[:, 0] - 0.5, nodes[:, 1] - 0.5)
    assert r.min() > 0.2 and r.max() < 0.3             # only the outer rim
    assert edges.max() < len(nodes)


def test_islands_are_the_still_vertices_inside_the_region():
    from lqh.app.regions import region_parts
    V, F = lqh.grid(21, 21)
    moved = np.hypot(V[:, 0] - 0.5, V[:, 1] - 0.5) < 0.3
    centre = 10 * 21 + 10
    moved[[centre, centre + 1]] = False                # exact zeros inside the region
    boundary, islands = region_parts(F, moved)
    assert sorted(islands.tolist()) == [centre, centre + 1]
    assert boundary is not None
    assert len(region_parts(F, np.hypot(V[:, 0] - 0.5, V[:, 1] - 0.5) < 0.3)[1]) == 0


def test_exact_zeros_inside_the_region_and_at_its_rim_are_inside_the_support():
    """Issue 21 item 2: single still vertices, and a run of them joined to the still part along the rim,
    are inside; the still part proper is outside, up to the moved rim; colours follow."""
    from lqh.app.regions import displacement_colors, support_inside
    from lqh.viz.colours import ZERO_GREY
    V, F = lqh.grid(41, 41)
    r = np.hypot(V[:, 0] - 0.5, V[:, 1] - 0.5)
    moved = r < 0.3
    centre = 20 * 41 + 20
    moved[centre] = False                              # a single exact zero inside
    ring = np.flatnonzero((np.abs(V[:, 1] - 0.5) < 1e-9) & (V[:, 0] > 0.5) & moved)
    moved[ring] = False                                # a one-vertex-wide run from the centre out to the rim
    inside = support_inside(F, moved)
    # the run is inside but for its last vertex, which touches the still part: there "outside" ends
    assert inside[moved].all() and inside[centre] and inside[ring[:-1]].all() and not inside[ring[-1]]
    assert not inside[r > 0.3 + 2.5 / 40].any()        # beyond one ring of the rim: outside
    assert inside.sum() < moved.sum() + 4 * 41         # outside comes up to the rim (at most its one ring)
    mag = np.where(moved, 1.0 - r, 0.0)
    c = displacement_colors(mag, inside)
    grey = np.all(c == ZERO_GREY, axis=1)
    np.testing.assert_array_equal(grey, ~inside)
    assert not support_inside(F, np.zeros(len(V), bool)).any() and support_inside(F, np.ones(len(V), bool)).all()


def test_every_change_is_one_undo_step_and_undo_restores_the_session_exactly(session):
    """Issue 21 item 4: lam, radius, mode, energy, discretization, solver, brush, handles, fixed vertices,
    drags and gizmo moves are undone one at a time, in order; the session JSON comes back equal."""
    s = session
    states = [json.dumps(s.to_json(), sort_keys=True)]

    def step(fn):
        fn()
        states.append(json.dumps(s.to_json(), sort_keys=True))

    step(lambda: s.set_handles([5]))
    step(lambda: s.set_params(radius=0.4))
    step(lambda: s.set_params(lam=1234.5))
    step(lambda: s.set_params(mode="paper"))
    step(lambda: s.set_params(energy="harmonic"))
    step(lambda: s.set_params(discretization="paper"))
    step(lambda: s.set_params(solver="osqp"))
    step(lambda: s.set_params(brush=0.05))
    step(lambda: s.toggle_fixed(100))

    def drag():
        s.begin_drag()
        for t in (0.1, 0.2):
            s.set_transform([0, 0, t], record=False)
        s.end_drag()
    step(drag)

    def gizmo():
        s.begin_drag()
        s.set_transform([0, 0.1, 0.2], np.eye(3).ravel(), record=False)
        s.end_drag()
    step(gizmo)
    assert len(set(states)) == len(states)
    with pytest.raises(InputError, match="radius must be"):
        s.set_params(radius=0.0)                       # refused: no step, nothing changed
    assert json.dumps(s.to_json(), sort_keys=True) == states[-1]
    for k in range(len(states) - 1, 0, -1):
        assert s.undo()
        assert json.dumps(s.to_json(), sort_keys=True) == states[k - 1], k
    assert not s.undo()
    for k in range(1, len(states)):
        assert s.redo()
        assert json.dumps(s.to_json(), sort_keys=True) == states[k], k
    s.undo()
    s.set_params(radius=0.3)                           # a new change drops the redo steps
    assert not s.redo()
    assert s.params.use_radius and s.set_params(lam=10.0).use_radius is False


def test_png_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(17, 23, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", img)
    np.testing.assert_array_equal(read_png(tmp_path / "a.png"), img)


def test_the_committed_assets_are_the_generated_demo_meshes():
    """assets/ holds what lqh.core.demo generates: the same faces, and vertices to a few ulps (the bumps'
    exp and arccos round differently under different BLAS and libm builds)."""
    from lqh.core.demo import DEMO_MESHES, demo_mesh
    assets = Path(__file__).resolve().parents[1] / "assets"
    assert sorted(p.name for p in assets.glob("*.obj")) == sorted(DEMO_MESHES)
    for name in DEMO_MESHES:
        m = lqh.read_mesh(assets / name)
        V, F = demo_mesh(name)
        np.testing.assert_array_equal(m.F, F)
        np.testing.assert_allclose(m.V, V, rtol=0, atol=1e-14 * np.abs(V).max())


def test_an_installed_package_generates_the_demo_meshes_into_its_cache(tmp_path, monkeypatch):
    from lqh.core.demo import demo_mesh, demo_mesh_path
    monkeypatch.setenv("LQH_CACHE", str(tmp_path))
    p = demo_mesh_path("merge_head.obj")
    assert p.parent == tmp_path / "demo" and p.is_file()
    stamp = p.stat().st_mtime_ns
    assert demo_mesh_path("merge_head.obj") == p and p.stat().st_mtime_ns == stamp   # generated once
    np.testing.assert_array_equal(lqh.read_mesh(p).F, demo_mesh("merge_head.obj")[1])


@WORKERS
def test_a_superseded_canonical_solve_is_cancelled(session, Worker, tmp_path):
    from lqh.errors import Cancelled
    from solver_faults import HoldCanonical
    s = session
    s.set_handles([0])
    s.set_transform([0, 0, 0.2])
    w = Worker(s.mesh)
    gate = tmp_path / "gate"
    try:
        w.fault = HoldCanonical(gate)        # keep the first (canonical) request until the second is queued
        a = w.submit(s.request(canonical=True))
        t0 = time.time()
        while w.busy_seconds() == 0.0 and time.time() - t0 < 60:     # it has started
            time.sleep(0.01)
        s.set_transform([0, 0, 0.25], record=False)
        b = w.submit(s.request())
        gate.touch()
        reply = w.replies.get(timeout=60)
        assert reply.request.id == b and reply.ok                 # the stale canonical solve gave no reply
        assert w.replies.empty() and a < b
    finally:
        w.stop()
    d = lqh.Deformer(s.mesh.V, s.mesh.F).set_handles([[0]])
    d.should_stop = lambda: True
    with pytest.raises(Cancelled):
        d.deform(offsets=[[0, 0, 0.2]], lam=3e3)
    d.should_stop = None
    assert d.deform(offsets=[[0, 0, 0.2]], lam=3e3).ok          # and nothing was left half-done


def test_the_solver_process_comes_back_after_a_crash(session):
    """A crash in the solver process (here SIGKILL) answers the request in flight with an error, and the
    next request starts a new process that solves it; the caller's side lives on."""
    import os
    import signal
    from solver_faults import HoldCanonical
    s = session
    s.set_handles([0])
    s.set_transform([0, 0, 0.2])
    w = SolverProcess(s.mesh)
    try:
        w.fault = HoldCanonical("/nonexistent/gate", timeout=60)
        a = w.submit(s.request(canonical=True))
        t0 = time.time()
        while w.busy_seconds() == 0.0 and time.time() - t0 < 60:
            time.sleep(0.01)
        pid = w.pid
        os.kill(pid, signal.SIGKILL)
        r = w.replies.get(timeout=30)
        assert r.request.id == a and not r.ok and "SIGKILL" in r.error and w.idle
        w.fault = None
        b = w.submit(s.request())
        r = w.replies.get(timeout=120)
        assert r.request.id == b and r.ok and w.pid not in (None, pid)
        ref = lqh.Deformer(s.mesh.V, s.mesh.F).set_handles([[0]]).deform(offsets=[[0, 0, 0.2]], radius=0.25)
        np.testing.assert_allclose(r.V, ref.V, atol=1e-9)
    finally:
        w.stop()


def test_a_process_reply_is_rebuilt_bit_for_bit(session):
    """Only the rows that moved cross the pipe; the arrays rebuilt from them are the solver's own."""
    from dataclasses import replace as dc_replace
    from lqh.app.process import _pack, _unpack
    from lqh.app.session import SolveReply
    s = session
    n = len(s.mesh.V)
    rng = np.random.default_rng(1)
    U = np.zeros((n, 3))
    rows = rng.choice(n, 40, replace=False)
    U[rows] = rng.normal(size=(40, 3))
    V = s.mesh.V.copy()
    V[rows] += U[rows]
    mag = np.zeros(n)
    mag[rows] = np.linalg.norm(U[rows], axis=1)
    r = SolveReply(s.request(), V=V, U=U, ok=True, magnitude=mag, stats={"status": "solved"})
    small, packed = _pack(r, s.mesh)
    assert small.V is None and len(packed[0]) == 40
    back = _unpack(small, packed, s.mesh)
    for a, b in ((back.V, V), (back.U, U), (back.magnitude, mag)):
        assert a.tobytes() == b.tobytes()
    assert _unpack(*_pack(dc_replace(r, V=None, U=None), s.mesh), s.mesh).V is None


def test_a_script_without_a_main_guard_is_not_run_again_by_the_solver_process(tmp_path):
    """The solver process is spawned; it must not run the parent's main script again (a user's script
    that drives the app or its worker without `if __name__ == "__main__"` would start over in it)."""
    import subprocess
    import sys
    from pathlib import Path
    V, F = lqh.icosphere(2)
    lqh.write_mesh(tmp_path / "m.obj", V, F)
    marker = tmp_path / "runs.txt"
    script = tmp_path / "noguard.py"
    script.write_text(f"""
import lqh
from lqh.app.process import SolverProcess
from lqh.app.session import Session
with open({str(marker)!r}, "a") as fh:
    fh.write("run\\n")
s = Session(lqh.read_mesh({str(tmp_path / "m.obj")!r}))
s.set_handles([0])
s.set_transform([0, 0, 0.1])
w = SolverProcess(s.mesh)
w.submit(s.request())
r = w.replies.get(timeout=120)
w.stop()
print("ok" if r.ok else r.error)
""")
    root = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=root,
                       env={**__import__("os").environ, "PYTHONPATH": str(root)})
    assert p.stdout.strip().endswith("ok"), p.stderr[-2000:]
    assert marker.read_text() == "run\n"


def test_run_in_process_result_error_and_death(tmp_path):
    """The app's loads and merges run in a process of their own: a result comes back, an error is one line,
    and a process that dies is reported, never waited for."""
    import os
    from lqh.app.jobs import run_in_process
    t, box = run_in_process(lqh.icosphere, 1)
    t.join(120)
    V, F = box["out"]
    ref = lqh.icosphere(1)
    assert np.array_equal(V, ref[0]) and np.array_equal(F, ref[1])
    t, box = run_in_process(lqh.read_mesh, str(tmp_path / "nope.obj"), name="lqh-load")
    t.join(120)
    assert "out" not in box and "nope.obj" in box["error"] and "\n" not in box["error"]
    t, box = run_in_process(os._exit, 3, name="lqh-merge")
    t.join(120)
    assert not t.is_alive() and box == {"error": "the lqh-merge process stopped (exit status 3)"}


def test_spawns_at_once_keep_the_main_module():
    """Each spawn hides __main__ while its child starts; two at once must not leave it hidden."""
    import sys
    import threading
    from lqh.app.jobs import run_in_process
    main = sys.modules["__main__"]
    for _ in range(4):
        jobs = []
        starters = [threading.Thread(target=lambda: jobs.append(run_in_process(lqh.icosphere, 0)))
                    for _ in range(3)]
        for t in starters:
            t.start()
        for t in starters:
            t.join()
        for t, box in jobs:
            t.join(120)
            assert "out" in box
        assert sys.modules["__main__"] is main


def _process_after_one_solve(s, z):
    """A SolverProcess for session ``s`` with handle 0 moved by ``z`` that has answered one request."""
    s.set_handles([0])
    s.set_transform([0, 0, z])
    w = SolverProcess(s.mesh)
    try:
        w.submit(s.request())
        assert w.replies.get(timeout=120).ok
    except BaseException:
        w.stop()
        raise
    return w


def test_a_solver_process_that_cannot_restart_answers_with_an_error(session, monkeypatch):
    import os
    import signal
    import lqh.app.process as appprocess
    s = session
    w = _process_after_one_solve(s, 0.2)
    try:
        pid = w.pid
        os.kill(pid, signal.SIGKILL)
        t0 = time.time()
        while w.pid is not None and time.time() - t0 < 30:             # the reader has seen it die
            time.sleep(0.01)

        def no_spawn(*a, **k):
            raise OSError("Resource temporarily unavailable")
        monkeypatch.setattr(appprocess, "spawn", no_spawn)
        b = w.submit(s.request())
        r = w.replies.get(timeout=30)
        assert r.request.id == b and "could not start the solver process" in r.error and w.idle
        monkeypatch.undo()
        c = w.submit(s.request())
        r = w.replies.get(timeout=120)
        assert r.request.id == c and r.ok
    finally:
        w.stop()


def test_the_solver_process_leaves_no_mesh_file(session, tmp_path, monkeypatch):
    """The mesh goes to the solver process in a temporary file: gone once read, and gone when the
    process is stopped before it could read it (the app quitting at once)."""
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    s = session
    w = SolverProcess(s.mesh)
    w.stop()
    w = _process_after_one_solve(s, 0.1)
    try:
        assert not list(tmp_path.glob("lqh-mesh-*"))          # read, and deleted by the process
    finally:
        w.stop()
    assert not list(tmp_path.glob("lqh-mesh-*"))
    # and when the caller exits right after stop() (the app quitting at once)
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    code = ("import lqh; from lqh.app.process import SolverProcess; "
            f"SolverProcess(lqh.read_mesh({str(s.mesh.path)!r})).stop()")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=root,
                       env={**os.environ, "TMPDIR": str(tmp_path), "PYTHONPATH": str(root)})
    assert p.returncode == 0 and not p.stderr, p.stderr[-2000:]
    time.sleep(1.0)                                              # (a child that outlived it, if any)
    assert not list(tmp_path.glob("lqh-mesh-*"))


@pytest.mark.parametrize("answer", ["restore", "discard", "none"])
def test_no_autosave_file_is_left_behind_after_a_crash_and_a_restart(session, tmp_path, answer):
    """Issue 21 item 10: after a crash, a restart autosaves to autosave.new.json while it offers the old
    session; restored, discarded or left unanswered, a clean exit leaves autosave.json alone (this
    run's session) and no autosave.new.json."""
    from lqh.app.autosave import Autosave
    folder = tmp_path / "state"
    crashed = Autosave.start(folder, interval=0.0)
    session.set_handles([1])
    crashed.maybe_save(session, force=True)           # then killed: the marker stays
    crashed_json = (folder / "autosave.json").read_text()
    (folder / "running.pid").write_text("999999999")    # (a process that is gone)
    run = Autosave.start(folder, interval=0.0)
    assert run.offer == str(folder / "autosave.json")
    session.set_handles([2])
    assert run.maybe_save(session, force=True) and (folder / "autosave.new.json").exists()
    assert (folder / "autosave.json").read_text() == crashed_json        # kept while offered
    if answer == "restore":
        run.taken()
    elif answer == "discard":
        run.discard()
    session.set_handles([3])
    run.close(session)
    assert sorted(p.name for p in folder.iterdir()) == ["autosave.json"]
    assert json.loads((folder / "autosave.json").read_text())["handles"] == [3]
    assert Autosave.start(folder).offer is None


def test_default_file_paths_follow_the_mesh(tmp_path, monkeypatch):
    """Issue 21 item 9: export, session and screenshot default to the mesh's folder with its name; the
    built-in meshes (in the cache) and unwritable folders use ~/lqh; $LQH_OUTPUT_DIR overrides."""
    from lqh.app.autosave import default_paths
    from lqh.core.demo import demo_mesh_path
    monkeypatch.delenv("LQH_OUTPUT_DIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "meshes").mkdir()
    p = default_paths(tmp_path / "meshes" / "bunny.obj")
    assert p["export"] == str(tmp_path / "meshes" / "bunny-deformed.obj")
    assert p["session"] == str(tmp_path / "meshes" / "bunny-session.json")
    assert default_paths(demo_mesh_path("blob.obj"))["export"] == str(tmp_path / "home" / "lqh" / "blob-deformed.obj")
    monkeypatch.setenv("LQH_OUTPUT_DIR", str(tmp_path / "out"))
    assert default_paths(tmp_path / "meshes" / "bunny.obj")["screenshot"] == str(tmp_path / "out" / "bunny.png")


def test_the_panel_says_why_radius_control_missed_the_radius():
    """A certified field whose radius is not the one asked for (radius control stepped back, or the
    mesh ends): the panel's hint is the result's message; on target, no hint."""
    from types import SimpleNamespace
    from lqh.app.panel import Panel
    params = SimpleNamespace(energy="biharmonic", brush=0.0, mode="grouped")
    app = SimpleNamespace(session=SimpleNamespace(params=params, edit=SimpleNamespace(handles=[1, 2], fixed=[])))
    panel = Panel(app)
    why = "radius 0.326: radius control stepped back to a smaller region, the first it could certify"
    app.stats = {"radius": 0.326, "target_radius": 0.5, "message": why}
    assert panel.hint() == why
    app.stats = {"radius": 0.49, "target_radius": 0.5, "message": "anything"}
    assert panel.hint() == ""
    app.stats = None
    assert panel.hint() == ""
