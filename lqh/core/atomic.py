"""Atomic file writes: a temporary file in the target folder, then ``os.replace``.

This is the one place where the package writes a user's file. A failed or
interrupted write leaves any existing file at the path intact and no partial
or temporary file behind:

* an ``OSError`` (read-only folder, full disk, ...) becomes one
  :class:`AtomicWriteError` line, ``cannot write PATH: REASON``;
* Ctrl-C (``KeyboardInterrupt``) and any other exception remove the temporary
  file and propagate;
* SIGTERM during a write removes every temporary file of the process, then
  terminates it as SIGTERM would have (when the process has its own Python
  SIGTERM handler, that handler is called instead and the write is cleaned up
  if it raises).

Inside ``with atomic_outputs():`` every :func:`atomic_open` (and so every
:func:`~lqh.core.mesh.write_mesh` and :func:`save_npy`) writes its temporary
file completely, and the renames happen together at the end of the block,
only if every write succeeded. A command with several outputs therefore
replaces all of them or none.
"""
from __future__ import annotations

import os
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

from lqh.errors import InputError

__all__ = ["AtomicWriteError", "check_output_path", "atomic_open", "atomic_outputs", "save_npy",
           "current_umask", "pending_temporaries"]


class AtomicWriteError(InputError):
    """Writing an output failed (permissions, full disk, ...); nothing was replaced."""


def current_umask() -> int:
    """The process's umask, read without changing it where ``/proc`` allows."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def check_output_path(path, inputs=()):
    """Raise InputError unless ``path``'s folder exists and is writable, ``path`` is not a folder
    or another special file,
    and it is none of the files in ``inputs`` (a command never writes over what it reads)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"output path is a folder: {path}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"output folder does not exist: {parent}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot write {path}: the folder {parent} is not writable")
    if p.exists() and not p.is_file():
        raise InputError(f"cannot write {path}: it is not a regular file")
    for src in inputs:
        if _same_file(p, Path(src)):
            raise InputError(f"output {path} would overwrite {src}: choose another output path")
    return p


def _same_file(a, b):
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def _reason(exc: OSError, folder=None) -> str:
    """What went wrong, in words. A short write (``N requested and M written``, no errno) on a
    full file system is named as the full disk it is."""
    if exc.errno is None and folder is not None:
        try:
            st = os.statvfs(folder)
            if st.f_bavail * st.f_frsize < (1 << 20):
                return f"No space left on device ({exc})"
        except OSError:
            pass
    return exc.strerror or str(exc)


# ---------------------------------------------------------------- temporaries and SIGTERM

_LIVE: set[str] = set()          # temporary files of writes in progress (all threads)
_LOCK = threading.Lock()
_SIG = {"depth": 0, "previous": None}


def pending_temporaries() -> list[str]:
    """Temporary files of writes in progress (for tests and diagnostics)."""
    with _LOCK:
        return sorted(_LIVE)


def _on_sigterm(signum, frame):
    previous = _SIG["previous"]
    if callable(previous):       # the program's own handler decides; a raise cleans up through atomic_open
        previous(signum, frame)
        return
    with _LOCK:
        live = list(_LIVE)
        _LIVE.clear()
    for tmp in live:
        try:
            os.unlink(tmp)
        except OSError:
            pass
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)


@contextmanager
def _sigterm_cleans_up():
    """While a write is in progress in the main thread, SIGTERM first removes its temporaries."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _SIG["depth"] == 0:
        previous = signal.getsignal(signal.SIGTERM)
        if previous in (signal.SIG_IGN, None):
            yield
            return
        _SIG["previous"] = previous
        signal.signal(signal.SIGTERM, _on_sigterm)
    _SIG["depth"] += 1
    try:
        yield
    finally:
        _SIG["depth"] -= 1
        if _SIG["depth"] == 0:
            signal.signal(signal.SIGTERM, _SIG["previous"])
            _SIG["previous"] = None


def _discard(tmp: str) -> None:
    with _LOCK:
        _LIVE.discard(tmp)
    try:
        os.unlink(tmp)
    except OSError:
        pass


def _fsync_folder(folder) -> None:
    try:  # make the rename durable; best effort
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


# ---------------------------------------------------------------- groups of outputs

_GROUP = threading.local()


class _Group:
    def __init__(self):
        self.pending: list[tuple[str, Path, str]] = []   # (temporary, target, name in messages)


@contextmanager
def atomic_outputs():
    """Commit every :func:`atomic_open` of this block together: all are renamed at the end, or none.

    Nested blocks join the outermost one.
    """
    if getattr(_GROUP, "group", None) is not None:
        yield _GROUP.group
        return
    group = _Group()
    _GROUP.group = group
    with _sigterm_cleans_up():
        try:
            yield group
        except BaseException:
            _GROUP.group = None
            for tmp, _, _ in group.pending:
                _discard(tmp)
            raise
        _GROUP.group = None
        done = 0
        try:
            for tmp, target, name in group.pending:
                try:
                    os.replace(tmp, target)
                except OSError as e:
                    raise AtomicWriteError(f"cannot write {name}: {_reason(e)}") from None
                with _LOCK:
                    _LIVE.discard(tmp)
                done += 1
        finally:
            for tmp, _, _ in group.pending[done:]:
                _discard(tmp)
        for folder in {str(t.parent) for _, t, _ in group.pending}:
            _fsync_folder(folder)


@contextmanager
def atomic_open(path, mode="wb"):
    """Open a temporary file beside ``path``; when the block ends without error it replaces ``path``.

    An existing file keeps its permission bits; a new one gets those a plain
    ``open()`` would give (``0o666`` less the umask). Inside
    :func:`atomic_outputs` the rename waits for the end of that block.

    Raises
    ------
    InputError
        The folder is missing or not writable, or ``path`` is a folder.
    AtomicWriteError
        The operating system refused a step (``cannot write PATH: REASON``).
    """
    name = os.fsdecode(os.fspath(path))
    p = check_output_path(path)
    folder = p.parent if str(p.parent) else Path(".")
    try:
        perm = os.stat(p).st_mode & 0o7777
    except OSError:
        perm = 0o666 & ~current_umask()
    group = getattr(_GROUP, "group", None)
    with _sigterm_cleans_up():
        try:
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{p.name}.", suffix=".tmp")
        except OSError as e:
            raise AtomicWriteError(f"cannot write {name}: {_reason(e)}") from None
        with _LOCK:
            _LIVE.add(tmp)
        try:
            try:
                os.chmod(tmp, perm)
                fh = os.fdopen(fd, mode)
            except BaseException:
                os.close(fd)
                raise
            with fh:
                yield fh
                fh.flush()
                os.fsync(fh.fileno())
            if group is not None:
                group.pending.append((tmp, p, name))
                return
            os.replace(tmp, p)
            with _LOCK:
                _LIVE.discard(tmp)
        except OSError as e:
            _discard(tmp)
            raise AtomicWriteError(f"cannot write {name}: {_reason(e, folder)}") from None
        except BaseException:
            _discard(tmp)
            raise
    _fsync_folder(folder)


def save_npy(path, array):
    """``np.save`` through :func:`atomic_open` (no ``.npy`` appended)."""
    import numpy as np
    with atomic_open(path, "wb") as fh:
        np.save(fh, np.asarray(array))
