"""Solver backends for the localized QP, one module per backend.

``min_u  u^T Q u + lam * sum_i w_i |u_i|   s.t.  u_C = p``

* ``local``   – the exact active-set solver whose cost follows the support
  (:mod:`lqh.solvers.local`); the ``auto`` choice.
* ``osqp``    – OSQP on the whole mesh, warm-started, with polishing.
* ``clarabel`` – interior point on the whole mesh, the reference for tests.

Clarabel is optional (``pip install lqh[test]``); asking for it without it
installed raises :class:`~lqh.errors.SolverError` naming the install command.
"""
from lqh.solvers.base import Problem, Outcome  # noqa: F401

BACKENDS = ("auto", "local", "osqp", "clarabel")


def make_backend(name, settings=None):
    """The backend ``name``; ``settings`` (a :class:`~lqh.solvers.settings.LocalSettings`) tunes the
    local one and is ignored by the others."""
    from lqh.errors import SolverError
    if name == "osqp":
        from lqh.solvers.osqp_backend import OSQPBackend
        return OSQPBackend()
    if name == "clarabel":
        from lqh.solvers.clarabel_backend import ClarabelBackend
        return ClarabelBackend()
    if name in ("local", "auto"):
        from lqh.solvers.local import LocalBackend
        return LocalBackend(settings=settings)
    raise SolverError(f"unknown solver {name!r}; choose one of {', '.join(BACKENDS)}")
