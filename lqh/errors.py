"""The project's exception hierarchy.

Every error a user can fix is an :class:`LqhError`. The command line turns it
into one line on stderr and exit status 2.
"""


class LqhError(Exception):
    """Base class of every error the product raises on purpose."""


class MeshError(LqhError, ValueError):
    """A mesh file or mesh array is unusable; the message names the problem."""


class InputError(LqhError, ValueError):
    """A bad argument: an index out of range, a non-finite value, a clash."""


class SolverError(LqhError, RuntimeError):
    """A solver backend is missing or failed in a way no fallback could mend."""


class Cancelled(LqhError):
    """A solve stopped early because its caller no longer wants it (a newer request superseded it)."""


class MeshWarning(UserWarning):
    """A mesh file was read, but part of it was ignored (the message says which lines)."""
