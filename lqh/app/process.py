"""The app's solver in a process of its own: :class:`SolverProcess` has :class:`~lqh.app.worker.SolverWorker`'s
interface and runs one in a spawned process (:func:`_serve`), which comes back after a crash."""
from __future__ import annotations

import os
import queue
import sys
import threading
import time
import weakref
from dataclasses import replace

import numpy as np

from lqh.app.jobs import exit_reason, spawn, unlink_quietly
from lqh.app.session import SolveReply
from lqh.app.worker import SolverWorker


def _pack(reply, mesh):
    """``(reply without its per-vertex arrays, (rows, V, U, |U|) on the rows that moved))``.

    What crosses the pipe follows the support, not the mesh; :func:`_unpack`
    rebuilds the same arrays bit for bit (the other rows are the mesh's own
    and zeros; only a -0.0 outside the moved rows comes back as 0.0).
    """
    if reply.V is None:
        return reply, None
    moved = np.flatnonzero(np.any(reply.U != 0, axis=1) | np.any(reply.V != mesh.V, axis=1))
    mag = None if reply.magnitude is None else reply.magnitude[moved]
    return replace(reply, V=None, U=None, magnitude=None), (moved, reply.V[moved], reply.U[moved], mag)


def _unpack(reply, rows, mesh):
    if rows is None:
        return reply
    moved, Vr, Ur, mr = rows
    V = mesh.V.copy()
    V[moved] = Vr
    U = np.zeros_like(mesh.V)
    U[moved] = Ur
    mag = None
    if mr is not None:
        mag = np.zeros(len(mesh.V))
        mag[moved] = mr
    return replace(reply, V=V, U=U, magnitude=mag)


def _serve(conn, mesh_file):
    """The solver process: a :class:`SolverWorker` on the mesh pickled in ``mesh_file`` (which it
    deletes), fed with requests from ``conn``.

    Its replies and events go back on ``conn``; a reply that cannot be packed
    or sent becomes an error reply, so every request gets an answer.
    """
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # Ctrl+C is the app's to handle; it stops us
    send = _sender(conn)
    mesh = _read_mesh(mesh_file)
    worker = SolverWorker(mesh, replies=_Out(send, mesh), events=send)
    try:
        _take_messages(conn, worker)
    finally:
        worker.stop()
    sys.stderr.flush()
    os._exit(0)                  # at once: the interpreter's teardown (numba's included) has nothing to save


def _sender(conn):
    """``send(msg)`` on ``conn`` for the worker's threads: False when ``msg`` does not pickle
    (True when it went, or when the app has gone and nothing can)."""
    lock = threading.Lock()

    def send(msg):
        with lock:
            try:
                conn.send(msg)
                return True
            except (OSError, ValueError):              # the app has gone
                return True
            except Exception:                          # (a message that does not pickle)
                return False
    return send


class _Out:
    """The worker's ``replies`` in the solver process: each reply goes to the app packed (:func:`_pack`)."""

    def __init__(self, send, mesh):
        self.send, self.mesh = send, mesh

    def put(self, reply):
        try:
            msg = ("reply",) + _pack(reply, self.mesh)
        except Exception as exc:
            msg = None
            why = f"{type(exc).__name__}: {exc}"
        if msg is None or not self.send(msg):
            why = why if msg is None else "the result could not be sent back"
            self.send(("reply", SolveReply(reply.request, error=why), None))


def _read_mesh(mesh_file):
    """The mesh pickled in ``mesh_file``, which is then deleted; the process exits if there is none."""
    import pickle
    try:
        with open(mesh_file, "rb") as fh:
            return pickle.load(fh)
    except FileNotFoundError:                          # stopped before it started: nothing to say
        os._exit(0)
    except Exception as exc:
        print(f"lqh-app: error: the solver process could not read its mesh ({exc})", file=sys.stderr)
        os._exit(1)
    finally:
        unlink_quietly(mesh_file)


def _take_messages(conn, worker):
    """Hand the app's requests and settings to ``worker`` until it says stop (or has gone)."""
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        except Exception as exc:                       # (a setting that does not unpickle here)
            print(f"lqh-app: warning: the solver process ignored a message it could not read ({exc})",
                  file=sys.stderr)
            continue
        if msg[0] == "submit":
            worker.submit(msg[1], keep_id=True)
        elif msg[0] == "set":
            setattr(worker, msg[1], msg[2])
        else:                                          # "stop"
            return


class _Replies:
    """``SolverProcess.replies``: a queue whose ``get`` first reads what the process has sent."""

    def __init__(self, owner):
        self._owner, self._q = owner, queue.Queue()

    def put(self, reply):
        self._q.put(reply)

    def get_nowait(self):
        self._owner.pump()
        return self._q.get_nowait()

    def get(self, timeout=None):
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                return self.get_nowait()
            except queue.Empty:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    raise
                self._owner.pump(wait=0.05 if left is None else min(left, 0.05))

    def empty(self):
        self._owner.pump()
        return self._q.empty()


class SolverProcess:
    """:class:`SolverWorker`'s interface, with the solver in a process of its own.

    polyscope's frame loop holds the GIL for the whole frame (the render and,
    in a window, the wait for the screen's refresh), so a solver *thread* runs
    only in the gaps the frames leave it, many times slower than in a process
    (README, "Performance notes"; ``python -m benchmarks.app_bench``), and the
    app has to pause every frame to let it run at all. A process has its own
    interpreter. It runs a
    :class:`SolverWorker` (so the newest request still wins, and superseded
    canonical solves are still cancelled); this object numbers the requests
    and sends them down a pipe, and reads the replies, rebuilt from the rows
    that moved, whenever ``replies``, ``idle`` or ``busy_seconds`` is asked
    (:meth:`pump`). No thread of this process is involved: one would get the
    GIL only between frames, and each of its pipe reads would cost a frame.
    The mesh goes to the process in a temporary file, so that nothing waits
    while it starts. If the process dies (a crash in native code), the
    request in flight gets an error reply, and the next request starts a new
    process; the app and its session live on.

    ``fault`` is passed on to the process's worker (it must be picklable).
    """

    def __init__(self, mesh):
        self.mesh = mesh
        self.replies = _Replies(self)
        self._lock = threading.RLock()     # pump() may run on several threads (tests); one at a time
        self._next_id = 0
        self._done = 0                     # every request up to this id is answered or dropped
        self._answered = 0                 # the newest request a reply came for
        self._current = None               # (id, monotonic start) of the solve running
        self._last = None                  # the newest request: it gets the error if the process dies
        self._settings = {}                # sent again to a new process
        self._proc = self._conn = None
        self._mesh_file = None
        self._stopping = False
        self._setting_up = True
        self._start()

    def _start(self):
        import pickle
        import tempfile
        self._setting_up = True
        self.stage = ("starting the solver process", time.monotonic())
        fd, path = tempfile.mkstemp(prefix="lqh-mesh-", suffix=".pickle")
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(self.mesh, fh, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            conn, proc = spawn(_serve, (path,), "lqh-solver")
        except BaseException:
            unlink_quietly(path)
            raise
        self._proc, self._conn, self._mesh_file = proc, conn, path
        weakref.finalize(self, unlink_quietly, path)  # (at exit too, if the process never read it)
        for key, value in self._settings.items():
            self._send(("set", key, value))

    def _send(self, msg):
        try:
            self._conn.send(msg)               # small, and the process reads at once: never blocks
        except Exception:                      # it died: pump() answers the request in flight
            pass

    def pump(self, wait=0.0):
        """Read everything the process has sent (waiting up to ``wait`` s for the first message)."""
        with self._lock:
            conn, proc = self._conn, self._proc
            if conn is None or proc is None:
                return
            try:
                ready = conn.poll(wait)
                while ready:
                    self._handle(conn.recv())
                    ready = conn.poll(0)
            except Exception:                  # EOF: it died (or sent what does not unpickle)
                self._died(proc)

    def _handle(self, msg):
        kind = msg[0]
        if kind == "reply":
            try:
                reply = _unpack(msg[1], msg[2], self.mesh)
            except Exception as exc:           # pragma: no cover - a reply the child packed wrongly
                reply = SolveReply(msg[1].request, error=f"{type(exc).__name__}: {exc}")
            self._answered = max(self._answered, reply.request.id)
            self.replies.put(reply)
        elif kind == "ready":
            self._setting_up = False
        elif kind == "stage":
            self.stage = (msg[1], time.monotonic())
        elif kind == "start":
            self._current = (msg[1], msg[2])
        elif kind == "done":
            self._done = max(self._done, msg[1])
            if self._current is not None and self._current[0] <= msg[1]:
                self._current = None

    def _died(self, proc):
        proc.join(timeout=2)
        self._close()
        last = self._last
        lost = last is not None and max(self._done, self._answered) < last.id
        self._done, self._current = self._next_id, None
        self._setting_up = False
        if lost:
            self.replies.put(SolveReply(last, error=f"the solver process stopped ({exit_reason(proc.exitcode)}); "
                                                    "the next edit starts a new one"))

    def _close(self):
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None
        if self._mesh_file is not None:        # (the process deletes it once read; not if it died first)
            unlink_quietly(self._mesh_file)
            self._mesh_file = None

    def submit(self, req):
        with self._lock:
            self.pump()                        # (a death is noticed before the request is sent)
            self._next_id += 1
            req.id = self._next_id
            self._last = req
            if self._stopping:
                return req.id
            if self._proc is None:
                try:
                    self._start()
                except Exception as exc:       # (no process could be started: say so; try again next time)
                    self._done = self._next_id
                    self.replies.put(SolveReply(req, error=f"could not start the solver process "
                                                           f"({type(exc).__name__}: {exc})"))
                    return req.id
            self._send(("submit", req))
        return req.id

    @property
    def setting_up(self):
        self.pump()
        return self._setting_up

    @property
    def idle(self):
        with self._lock:
            self.pump()
            return self._done >= self._next_id

    def busy_seconds(self):
        """How long the running solve has been going (0 when idle)."""
        with self._lock:
            self.pump()
            if self._done >= self._next_id or self._current is None:
                return 0.0
            return time.monotonic() - self._current[1]

    @property
    def pid(self):
        with self._lock:
            self.pump()
            return None if self._proc is None else self._proc.pid

    def _set(self, key, value):
        import pickle
        pickle.dumps(value)                    # refuse here what cannot reach the process
        with self._lock:
            self._settings[key] = value
            if self._proc is not None:
                self._send(("set", key, value))

    fault = property(lambda self: self._settings.get("fault"), lambda self, f: self._set("fault", f))

    def stop(self):
        """Stop the process; returns at once (the child exits in milliseconds, or is terminated)."""
        with self._lock:
            self._stopping = True
            proc = self._proc
            if proc is None:
                return
            self._send(("stop",))
            self._close()                      # (the mesh file too: a process that has not read it just leaves)

        def reap():
            proc.join(timeout=1.0)
            if proc.is_alive():                # mid-solve: it holds nothing of the user's
                proc.terminate()
                proc.join(timeout=2.0)
        threading.Thread(target=reap, name="lqh-solver-stop", daemon=True).start()
