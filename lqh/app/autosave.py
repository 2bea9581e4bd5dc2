"""Where the app keeps and writes its files: the autosave and crash recovery (:class:`Autosave`), and
the default folder and names of exports, sessions and screenshots."""
from __future__ import annotations

import os
import time
from pathlib import Path

from lqh.errors import LqhError


def state_dir():
    """Where the app keeps its autosave: ``$LQH_STATE_DIR``, else ``$XDG_STATE_HOME/lqh`` or ``~/.local/state/lqh``."""
    if os.environ.get("LQH_STATE_DIR"):
        return Path(os.environ["LQH_STATE_DIR"])
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "lqh"


def output_dir(mesh_path=None):
    """Where the app's export, session and screenshot go by default: ``$LQH_OUTPUT_DIR``; else the
    mesh's own folder when it can be written and is not the demo meshes' cache; else ``~/lqh``."""
    if os.environ.get("LQH_OUTPUT_DIR"):
        return Path(os.environ["LQH_OUTPUT_DIR"]).expanduser().absolute()
    if mesh_path is not None:
        from lqh.core.demo import cache_dir
        folder = Path(mesh_path).expanduser().absolute().parent
        cache = Path(cache_dir()).expanduser().absolute()
        if os.access(folder, os.W_OK) and cache not in (folder, *folder.parents):
            return folder
    return Path.home() / "lqh"


def default_paths(mesh_path=None):
    """The panel's default file names: the mesh's name in :func:`output_dir` (``blob-deformed.obj``)."""
    stem = Path(mesh_path).stem if mesh_path else "mesh"
    folder = output_dir(mesh_path)
    return {"export": str(folder / f"{stem}-deformed.obj"), "session": str(folder / f"{stem}-session.json"),
            "screenshot": str(folder / f"{stem}.png")}


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Autosave:
    """Periodic session autosave, and an offer to restore after a crash.

    ``autosave.json`` is written atomically whenever the edit or the
    parameters changed and ``interval`` seconds passed, and on exit.
    ``running.pid`` marks a live run; a marker whose process is gone means the
    last run crashed, and :attr:`offer` is then the path of its autosave.
    """

    def __init__(self, folder, interval=2.0):
        self.folder = Path(folder)
        self.interval = interval
        self.offer = None
        self._last = None
        self._t = 0.0
        self.enabled = True

    @classmethod
    def start(cls, folder=None, interval=2.0):
        a = cls(folder or state_dir(), interval)
        try:
            a.folder.mkdir(parents=True, exist_ok=True)
            marker, save = a.folder / "running.pid", a.folder / "autosave.json"
            if marker.exists():
                try:
                    pid = int(marker.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _alive(pid):
                    a.enabled = False            # another run owns the autosave: leave it alone
                    return a
                if save.exists():
                    a.offer = str(save)
            # keep the crashed run's session until the user decides: autosave to a new file
            from lqh.core.atomic import atomic_open
            with atomic_open(marker, "wb") as fh:
                fh.write(str(os.getpid()).encode())
        except OSError:
            a.enabled = False                    # a read-only home must not stop the app
        return a

    @property
    def path(self):
        return self.folder / ("autosave.json" if self.offer is None else "autosave.new.json")

    def maybe_save(self, session, force=False):
        if not self.enabled:
            return False
        state = (session.edit, tuple(sorted(session.params.__dict__.items())), id(session.mesh))
        now = time.monotonic()
        if state == self._last or (not force and now - self._t < self.interval):
            return False
        try:
            session.save(self.path)
        except (OSError, LqhError):
            return False
        self._last, self._t = state, now
        return True

    def discard(self):
        """Decline the offer: the crashed run's session is given up, this run's autosave takes its place."""
        self._settle()
        self.offer = None

    def taken(self):
        """The offer was restored: autosave to ``autosave.json`` from now on (see :meth:`discard`)."""
        self.discard()

    def _settle(self):
        """While an offer stands this run autosaves to ``autosave.new.json``; once the offer is restored,
        discarded or left standing at exit, that file becomes ``autosave.json`` (none is left behind)."""
        new = self.folder / "autosave.new.json"
        try:
            if new.exists():
                os.replace(new, self.folder / "autosave.json")
        except OSError:
            pass

    def close(self, session):
        """Clean exit: save once more and remove the marker (no restore offer next time)."""
        if not self.enabled:
            return
        self.maybe_save(session, force=True)
        self._settle()
        try:
            (self.folder / "running.pid").unlink()
        except OSError:
            pass
