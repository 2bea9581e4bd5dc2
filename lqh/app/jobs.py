"""Work in a spawned process of its own: :func:`spawn` starts one, :func:`run_in_process` runs one
function there and hands back its answer (the app's mesh loads, merges and coarse-proxy builds).

A thread of the viewer's process would get the GIL only between polyscope's frames.
"""
from __future__ import annotations

import os
import sys
import threading
import time
import types

from lqh.errors import LqhError

_SPAWN_LOCK = threading.Lock()


def spawn(target, args, name):
    """Start ``target(conn, *args)`` in a spawned daemon process; returns ``(our end of the pipe, process)``.

    Spawn, never fork: the app's process holds an OpenGL context. A spawned
    child runs the parent's main script again unless it is hidden while the
    child starts; the child needs only lqh, and a script that uses the app
    without an ``if __name__ == "__main__"`` guard would start itself over.
    ``target`` and ``args`` must be picklable without ``__main__`` (keep
    them small: ``start()`` waits until the child has read them).
    """
    import multiprocessing as mp
    ctx = mp.get_context("spawn")
    conn, child = ctx.Pipe()
    proc = ctx.Process(target=target, args=(child,) + tuple(args), name=name, daemon=True)
    with _SPAWN_LOCK:                                   # (two spawns at once would lose __main__)
        main = sys.modules.get("__main__")
        sys.modules["__main__"] = types.ModuleType("__main__")
        try:
            proc.start()
        finally:
            sys.modules["__main__"] = main
    child.close()
    return conn, proc


def _one_shot(conn, fn, args):
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        out = ("out", fn(*args))
    except LqhError as exc:
        out = ("error", str(exc))
    except Exception as exc:
        out = ("error", f"{type(exc).__name__}: {exc}")
    try:
        conn.send(out)
    except (OSError, ValueError):                       # the app has gone
        pass
    except Exception as exc:                            # (a result that does not pickle)
        try:
            conn.send(("error", f"the result could not be sent back ({type(exc).__name__}: {exc})"))
        except Exception:
            pass
    sys.stderr.flush()
    os._exit(0)


class _Job:
    """What :func:`run_in_process` returns first: ``is_alive()`` and ``join()``, like a thread's,
    read the child's answer on the caller's thread (a thread of the viewer's process would get
    the GIL only between frames, and give it back, a frame each, at every read of the pipe)."""

    def __init__(self, name, box):
        self.name, self.box = name, box
        self._conn = self._proc = None

    def _pump(self, wait):
        conn, proc = self._conn, self._proc
        if conn is None:
            return
        try:
            if not conn.poll(wait):
                return
            kind, value = conn.recv()
            self.box[kind] = value
        except Exception:                       # EOF: it died without an answer
            proc.join(timeout=2)
            self.box["error"] = f"the {self.name} process stopped ({exit_reason(proc.exitcode)})"
        conn.close()
        self._conn = None
        threading.Thread(target=proc.join, args=(5,), daemon=True).start()      # (reaped, not waited for)

    def is_alive(self):
        self._pump(0)
        return self._conn is not None

    def join(self, timeout=None):
        end = None if timeout is None else time.monotonic() + timeout
        while self._conn is not None and (end is None or time.monotonic() < end):
            self._pump(0.05)


def run_in_process(fn, *args, name="lqh-job"):
    """``fn(*args)`` in a process of its own; returns ``(job, box)`` at once.

    ``job`` has ``is_alive()`` and ``join(timeout)``; once it is not alive,
    ``box`` has ``"out"`` (the result) or a one-line ``"error"``, also when
    the process died. The app runs mesh loads and merges so: a thread of its
    own process gets the GIL only between polyscope's frames, so a long job
    on one stretches by the frames drawn meanwhile (README, "Performance
    notes"). ``fn`` and ``args`` must be picklable (a module-level function outside
    ``__main__``; small arguments: the spawn waits until the child has read them).
    """
    import multiprocessing as mp
    box = {}
    if mp.current_process().daemon:
        # a daemon process (the app's solver process) may not start processes of its own; it is not
        # the viewer's process either, so a thread of it serves
        job = threading.Thread(target=_in_thread, args=(fn, args, box), name=name, daemon=True)
        job.start()
        return job, box
    job = _Job(name, box)
    try:
        job._conn, job._proc = spawn(_one_shot, (fn, args), name)
    except Exception as exc:
        box["error"] = f"could not start the {name} process ({type(exc).__name__}: {exc})"
    return job, box


def _in_thread(fn, args, box):
    """:func:`run_in_process`'s job on a thread: ``box`` gets ``"out"`` or a one-line ``"error"``."""
    try:
        box["out"] = fn(*args)
    except LqhError as exc:
        box["error"] = str(exc)
    except Exception as exc:
        box["error"] = f"{type(exc).__name__}: {exc}"


def exit_reason(code):
    import signal
    if code is None:
        return "it did not answer"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def unlink_quietly(path):
    try:
        os.unlink(path)
    except OSError:
        pass
