"""The app's state without a window: edits, undo/redo, sessions, the worker thread, PNG files."""
import json
import time

import numpy as np
import pytest

import lqh
from lqh.appstate import Params, Session, SolverWorker, read_png, support_boundary, write_png
from lqh.app import check_script
from lqh.errors import InputError
from lqh.mesh import Mesh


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


def test_worker_coalesces_and_answers_the_newest(session):
    s = session
    w = SolverWorker(s.mesh)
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
    from lqh.appstate import region_parts
    V, F = lqh.grid(21, 21)
    moved = np.hypot(V[:, 0] - 0.5, V[:, 1] - 0.5) < 0.3
    centre = 10 * 21 + 10
    moved[[centre, centre + 1]] = False                # exact zeros inside the region
    boundary, islands = region_parts(F, moved)
    assert sorted(islands.tolist()) == [centre, centre + 1]
    assert boundary is not None
    assert len(region_parts(F, np.hypot(V[:, 0] - 0.5, V[:, 1] - 0.5) < 0.3)[1]) == 0


def test_png_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(17, 23, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", img)
    np.testing.assert_array_equal(read_png(tmp_path / "a.png"), img)


def test_default_mesh_asset_is_generated_by_the_project():
    from lqh.appstate import DEFAULT_MESH
    from lqh.shapes import blob
    m = lqh.read_mesh(DEFAULT_MESH)
    V, F = blob()
    np.testing.assert_array_equal(m.V, V)
    np.testing.assert_array_equal(m.F, F)


def test_a_superseded_canonical_solve_is_cancelled(session):
    import threading
    from lqh.errors import Cancelled
    s = session
    s.set_handles([0])
    s.set_transform([0, 0, 0.2])
    w = SolverWorker(s.mesh)
    gate = threading.Event()
    try:
        def hold(req):                       # keep the first (canonical) request until the second is queued
            if req.canonical:
                gate.wait(10)
        w.fault = hold
        a = w.submit(s.request(canonical=True))
        time.sleep(0.2)
        s.set_transform([0, 0, 0.25], record=False)
        b = w.submit(s.request())
        gate.set()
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
