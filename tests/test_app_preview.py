"""The solver worker previews a slow solve on a coarse proxy before the exact result (issue 18's progressive
app), and a newer edit cancels an exact solve that was previewed."""
import time

import numpy as np
import pytest

import lqh
from lqh.app.session import Edit, Params, SolveRequest
from lqh.app.worker import PREVIEW_FACES, SolverWorker
from lqh.core.mesh import Mesh


@pytest.fixture(scope="module")
def worker():
    V, F = lqh.icosphere(6)                 # 81,920 faces: large enough for a proxy
    assert len(F) > PREVIEW_FACES
    w = SolverWorker(Mesh(V, F))
    t0 = time.monotonic()
    while not w.previews_ready:
        assert time.monotonic() - t0 < 300, "the proxy was not built"
        time.sleep(0.1)
    yield w
    w.stop()


def request(handle, offset, radius):
    return SolveRequest(edit=Edit(handles=(handle,), offset=tuple(offset)), params=Params(radius=radius))


def test_a_slow_solve_is_previewed_then_replaced_by_the_exact_field(worker):
    worker.submit(request(0, (0.0, 0.05, 0.02), 0.3))
    first = worker.replies.get(timeout=300)
    exact = worker.replies.get(timeout=300)
    assert first.preview and first.ok and first.stats["status"] == "preview"
    assert first.request.id == exact.request.id and not exact.preview
    assert exact.stats["status"] == "solved" and exact.stats["support_size"] > 5000
    np.testing.assert_allclose(first.U[0], [0.0, 0.05, 0.02], atol=1e-15)      # the handle moves exactly
    # coloured like the exact field: its inside and rim are there (without them it showed all grey)
    moved = np.flatnonzero(first.magnitude)
    assert first.inside is not None and np.isin(moved, first.inside).all()
    assert first.boundary is not None and len(first.boundary[1]) > 0
    err = np.linalg.norm(first.U - exact.U) / np.linalg.norm(exact.U)
    assert err < 0.25, err
    # the same handles and radius again (a drag), known to be slow: previewed again; a fast one is not
    worker.submit(request(0, (0.0, 0.06, 0.02), 0.3))
    assert worker.replies.get(timeout=300).preview and not worker.replies.get(timeout=300).preview
    worker.submit(request(7, (0.0, 0.01, 0.0), 0.02))
    r = worker.replies.get(timeout=300)
    if r.preview:                           # the first solve of a new handle is previewed: its cost is unknown
        r = worker.replies.get(timeout=300)
    assert not r.preview and r.stats["status"] == "solved"
    worker.submit(request(7, (0.0, 0.012, 0.0), 0.02))
    assert not worker.replies.get(timeout=300).preview          # known to be fast: no preview


def test_a_newer_edit_cancels_a_previewed_exact_solve(worker):
    worker.submit(request(0, (0.0, 0.05, 0.03), 0.35))
    assert worker.replies.get(timeout=300).preview
    newer = worker.submit(request(7, (0.0, 0.01, 0.0), 0.02))
    replies = []
    t0 = time.monotonic()
    while not replies or replies[-1].request.id != newer or replies[-1].preview:
        replies.append(worker.replies.get(timeout=300))
    assert time.monotonic() - t0 < 60
    assert all(r.request.id == newer for r in replies), [r.request.id for r in replies]   # no stale exact reply


def test_whether_a_solve_is_previewed_does_not_depend_on_the_clock(worker, monkeypatch):
    """The decision counts the last solve's support, not its seconds: with a clock that runs 1000 s per
    reading (a very busy machine), a small region known from its last solve is still not previewed."""
    import lqh.app.worker as app_worker
    clock = [0.0]

    def slow():
        clock[0] += 1000.0
        return clock[0]
    monkeypatch.setattr(app_worker.time, "perf_counter", slow)
    worker.submit(request(11, (0.0, 0.01, 0.0), 0.02))
    r = worker.replies.get(timeout=300)
    if r.preview:                       # the first solve of a new handle: its size is not known yet
        r = worker.replies.get(timeout=300)
    assert r.stats["solve_seconds"] >= 1000              # the solve "took" ages by this clock
    worker.submit(request(11, (0.0, 0.012, 0.0), 0.02))
    assert not worker.replies.get(timeout=300).preview


def test_a_new_handle_set_whose_region_is_small_is_not_previewed(worker):
    """The first solve of a handle set is previewed only when the proxy predicts a large region: a small
    one goes straight to its exact solve."""
    worker.submit(request(23, (0.0, 0.01, 0.0), 0.02))
    r = worker.replies.get(timeout=300)
    assert not r.preview and r.stats["status"] == "solved" and r.stats["support_size"] < worker.preview_support


def test_a_click_is_not_previewed_and_its_first_large_drag_is(worker):
    """A click (handles, no drag yet) moves nothing and is not previewed; its first drag has the same key,
    but the click's support of 0 says nothing about the drag's: the proxy predicts a large region."""
    worker.submit(request(31, (0.0, 0.0, 0.0), 0.3))
    click = worker.replies.get(timeout=300)
    assert not click.preview and click.stats["support_size"] == 0
    worker.submit(request(31, (0.0, 0.05, 0.02), 0.3))
    first = worker.replies.get(timeout=300)
    exact = worker.replies.get(timeout=300)
    assert first.preview and first.request.id == exact.request.id and not exact.preview
    assert exact.stats["support_size"] >= worker.preview_support


def test_the_apps_solver_process_previews_too():
    """The app's solver runs in a daemon process, which may not start the proxy's build process: a thread
    of it builds the proxy instead, and a slow solve sent through the process is previewed (it never was:
    the build failed to start and previews were silently off)."""
    from lqh.app.process import SolverProcess
    V, F = lqh.icosphere(6)
    w = SolverProcess(Mesh(V, F))
    try:
        t0 = time.monotonic()
        while w.setting_up:
            assert time.monotonic() - t0 < 300
            w.pump(0.1)
        previewed = False
        for k in range(20):                      # until the proxy is built (a few seconds), then once more
            w.submit(request(0, (0.0, 0.05 + 0.001 * k, 0.02), 0.3))
            got = []
            while not got or got[-1].preview:
                assert time.monotonic() - t0 < 600
                w.pump(0.05)
                while not w.replies.empty():
                    got.append(w.replies.get_nowait())
            previewed = any(r.preview for r in got)
            if previewed:
                break
            time.sleep(1.0)
        assert previewed
        assert got[-1].stats["status"] == "solved" and not got[-1].preview
    finally:
        w.stop()


def test_a_job_started_in_a_daemon_process_runs_on_a_thread(monkeypatch):
    import multiprocessing
    import threading
    from lqh.app import jobs

    class Daemon:
        daemon = True
    monkeypatch.setattr(multiprocessing, "current_process", lambda: Daemon())
    job, box = jobs.run_in_process(sum, [1, 2, 3])
    assert isinstance(job, threading.Thread)
    job.join(10)
    assert box == {"out": 6}
    job, box = jobs.run_in_process(int, "x")
    job.join(10)
    assert "ValueError" in box["error"] and "\n" not in box["error"]
