"""Which implementation of the solver kernels a process uses: numpy or compiled (numba).

``K`` stands for the chosen module. Its functions are looked up on first
use, so importing lqh does not import numba. Both implementations compute
the same bits (tests/test_kernels.py).

* numpy (the default): no start-up cost. The one-shot ``lqh field|deform|
  merge|figures`` commands and library code use it unless they ask.
* Compiled: the exact path's per-event update (:mod:`lqh.solvers._exact_apply`)
  is a Python loop that numba turns into machine code; numpy runs the same
  update as a few dozen whole-array operations per event, whose call
  overheads add up, so warm drags whose events are followed one at a time
  are still markedly faster compiled (the horse's leg, README "Kernels");
  other steps gain little. Its price is compiling, once
  per machine, and loading numba and the cached kernels in every process.
  :func:`compile_in_background` pays both off the critical path: the
  process serves with numpy until the compiled kernels are ready, then
  switches. The app's solver process does this; ``lqh bench`` loads them
  before it times anything (:func:`load_compiled`).

The environment variable ``LQH_JIT`` (1 compiled, 0 numpy) overrides every choice.
"""
from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading

_DEFAULT = ["numpy"]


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


def load_compiled():
    """Compile the numba kernels (the first time on a machine) or load them from numba's disk cache,
    now, and use them in this process from here on."""
    from lqh.solvers import _kernels
    _kernels.warm_up()
    use("numba")


# the child lowers its own priority (a preexec_fn would run in a forked copy of this threaded process)
_COMPILE = ("import os\nif hasattr(os, 'nice'): os.nice(10)\nfrom lqh.solvers import _kernels\n_kernels.warm_up()")


def compile_in_background(done=None):
    """Keep serving with the numpy kernels; switch this process to the compiled ones once they are ready.

    A child process at low priority compiles them into numba's disk cache
    (filling it, the first time on a machine, takes many times longer than
    loading it: README, "Kernels"), so the compile holds neither this
    process's GIL nor its core's first claim. Then a daemon thread loads them
    here and switches. Solves meanwhile run on numpy; switching in the middle of one
    is harmless, since both compute the same bits. If numba is missing or
    the compile fails, the process simply stays on numpy. ``done`` (optional)
    is called with the implementation in use at the end. Returns the thread.
    """
    def run():
        impl = chosen()
        if os.environ.get("LQH_JIT", "").strip() in ("0", "1"):
            pass                                    # the user chose; nothing to switch
        else:
            try:
                p = subprocess.run([sys.executable, "-c", _COMPILE], capture_output=True, timeout=600)
                if p.returncode == 0:
                    load_compiled()
                    impl = "numba"
            except Exception:                       # no numba, no subprocess, a failed compile: stay on numpy
                pass
        if done is not None:
            done(impl)

    t = threading.Thread(target=run, name="lqh-kernels", daemon=True)
    t.start()
    return t
