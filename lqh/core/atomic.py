"""Atomic file writes: a temporary file in the target folder, then ``os.replace``.

A failed or interrupted write leaves any existing file at the path intact and
no partial file behind.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from lqh.errors import InputError


def check_output_path(path, inputs=()):
    """Raise InputError unless ``path``'s folder exists, ``path`` is not a folder, and it is none
    of the files in ``inputs`` (a command never writes over what it reads)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"output path is a folder: {path}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"output folder does not exist: {parent}")
    for src in inputs:
        if _same_file(p, Path(src)):
            raise InputError(f"output {path} would overwrite {src}: choose another output path")
    return p


def _same_file(a, b):
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


@contextmanager
def atomic_open(path, mode="wb"):
    """Open a temporary file beside ``path``; on success it replaces ``path``."""
    p = check_output_path(path)
    fd, tmp = tempfile.mkstemp(dir=p.parent if str(p.parent) else ".", prefix=f".{p.name}.", suffix=".tmp")
    try:
        from lqh.core.mesh import current_umask
        os.chmod(tmp, 0o666 & ~current_umask())        # the permissions a plain open() would give
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def save_npy(path, array):
    """``np.save`` through :func:`atomic_open` (no ``.npy`` appended)."""
    import numpy as np
    with atomic_open(path, "wb") as fh:
        np.save(fh, np.asarray(array))
