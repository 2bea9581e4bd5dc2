"""Faults the app tests inject into the solver worker.

The app's solver runs in a process of its own (lqh.app.process.SolverProcess), so
a fault has to be picklable: these are classes in an importable module (the
process is spawned with the test's sys.path), not closures.
"""
import time
from pathlib import Path

from lqh.errors import SolverError


class Raise:
    """Every solve fails with a SolverError carrying ``message``."""

    def __init__(self, message):
        self.message = message

    def __call__(self, req):
        raise SolverError(self.message)


class HoldCanonical:
    """A canonical request waits (up to ``timeout`` s) until the file ``gate`` exists."""

    def __init__(self, gate, timeout=10.0):
        self.gate, self.timeout = str(gate), timeout

    def __call__(self, req):
        if req.canonical:
            t0 = time.monotonic()
            while not Path(self.gate).exists() and time.monotonic() - t0 < self.timeout:
                time.sleep(0.01)
