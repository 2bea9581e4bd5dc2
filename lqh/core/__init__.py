"""The library core: mesh reading and checks, operators, energies and fields.

Nothing here imports the solvers at import time except :mod:`lqh.core.fields`,
which drives them; the solvers import nothing from the core but energies.
"""
