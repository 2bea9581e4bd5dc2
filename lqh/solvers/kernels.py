"""Which implementation of the solver kernels a process uses: compiled (numba) or numpy.

``K`` stands for the chosen module. Its functions are looked up on first
use, so importing lqh does not import numba.

* Compiled (the default): a warm drag step ~20-25% faster, but the first use
  in a process costs ~1.5 s (importing numba, loading the cached kernels;
  compiling them, ~15 s on this machine, once per machine). The app pays it on its solver
  thread at start-up.
* numpy: no start-up cost. The one-shot ``lqh field|deform|merge|figures``
  commands choose it, since they exit after a solve or two.

The environment variable ``LQH_JIT`` (1 compiled, 0 numpy) overrides both.
"""
from __future__ import annotations

import contextlib
import os

_DEFAULT = ["numba"]


def use(name):
    """Choose ``"numba"`` or ``"numpy"`` for this process (unless ``LQH_JIT`` says otherwise)."""
    if name not in ("numba", "numpy"):
        raise ValueError(f"kernels: unknown implementation {name!r}")
    _DEFAULT[0] = name
    K.__dict__.clear()


@contextlib.contextmanager
def using(name):
    """``use(name)`` for the duration of a block (the CLI's one-shot commands), then back."""
    prev = _DEFAULT[0]
    use(name)
    try:
        yield
    finally:
        use(prev)


def chosen():
    env = os.environ.get("LQH_JIT", "").strip()
    if env in ("0", "1"):
        return "numba" if env == "1" else "numpy"
    return _DEFAULT[0]


class _Kernels:
    """Attribute access loads the chosen implementation, then caches each function here."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        if chosen() == "numba":
            from lqh.solvers import _kernels as impl
        else:
            from lqh.solvers import _kernels_np as impl
        fn = getattr(impl, name)
        self.__dict__[name] = fn
        return fn


K = _Kernels()
