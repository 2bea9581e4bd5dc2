"""The local solver's tuning, in one place: :class:`LocalSettings`.

Every number the exact local solver (:mod:`lqh.solvers.local`) and its exact
path (:mod:`lqh.solvers.homotopy`) use to decide how to spend their work is a
field here, with its default and what it controls. None of them changes what
a solve certifies (the KKT certificate decides that, docs/method.md §3):
they trade the cost of one solve against another's.

>>> from lqh.solvers.settings import LocalSettings
>>> s = LocalSettings(max_border=100)
>>> s.max_border, s.margin
(100, 3)
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["LocalSettings"]


@dataclass
class LocalSettings:
    """Tuning of :class:`lqh.solvers.local.LocalBackend`, with documented defaults.

    Iteration budgets (all counted in iterations, never in seconds: the same
    input gives the same field and status on an idle and on a loaded machine)
    -------------------------------------------------------------------------
    max_iter : int, 600
        PDAS iterations of one run (a cold solve, or the full method after a warm
        path). Past it only feature-sign search goes on.
    pdas_iter : int, 40
        PDAS iterations before a run that has not converged switches to feature-sign
        search (which lowers the energy at every step, so terminates).
    fs_iter : int, 5000
        Total iterations a run may reach once in feature-sign search, past ``max_iter``:
        several times what a support grown far from its guess needs (947 for the camel
        head in the paper discretization, a support of 8,511 vertices grown from a
        763-vertex guess); past the budget the run reports "inaccurate" and the caller
        falls back to whole-mesh OSQP.

    PDAS steps
    ----------
    flip_c : float, inf
        A wrong-signed support vertex flips its sign (instead of leaving) when
        ``|u_i| > flip_c * lam w_i / Q_ii``; inf: it always leaves.
    partial : float, 0.5
        After ``partial_after`` iterations, each PDAS iteration applies only this
        share of its changes (the larger ones). 0: all at once.
    partial_after : int, 4
        PDAS iterations at full steps before ``partial`` applies. A run that has not
        converged by then is one where the rim of a biharmonic support churns (its sign
        bands overshoot when all changes apply at once), and partial steps settle it
        sooner (README, "Cold solves"); supports that converge in a few iterations never
        reach them.

    First guess, windows and factorisations
    ---------------------------------------
    guess_shrink : float, 0.85
        The cold guess is the scaling-law disk shrunk by this factor, so that it
        under-shoots (entering vertices cost less than leaving ones).
    margin : int, 3
        Rings of Q's pattern around the support in a window.
    max_border : int, 200
        Changed vertices (added plus dropped) a base factor serves through the
        bordered system before a fresh factor.
    max_columns : int, 800
        Border columns a base factor caches (its Schur entries, and the columns
        ``Q_BB^-1 K`` while they fit in ``max_z_bytes``).
    max_new_columns : int, 64
        New border columns one solve may add to a SuperLU base before a fresh factor
        is cheaper (a factorisation costs as much as 70-100 single-column solves: README,
        "Factorisations").
    max_new_columns_cholesky : int, 192
        The same for a Cholesky base (a warm solve's): its columns are cheaper and its
        build dearer (:class:`lqh.solvers.base.CholeskyFactor`), so more of them go by
        before a fresh factor pays.
    max_z_bytes : int, 160 MiB
        Memory the kept columns ``Q_BB^-1 K`` may take (``nb * max_columns`` doubles);
        beyond it they are not kept and the exact path is not used.
    warm_cholesky : bool, True
        A base built during a warm solve is a Cholesky factor (faster solves, dearer
        build: it serves the next steps' border columns); False: SuperLU everywhere.

    Warm solves (the path from the previous optimum)
    ------------------------------------------------
    iteration_cost : float, 0.05
        Work is counted in factorisations, an iteration as this share of one. A warm solve
        that has spent the work of the last cold solve at its constraint set restarts cold
        (so a warm solve costs at most about twice a cold one, never an unbounded multiple).
    warm_limit : float, 0.15
        Largest relative change of ``(p, lam)`` a warm solve follows the path for;
        beyond it (or when a handle changes sign) the solve is cold.
    warm_max_support : int, 4000
        Largest previous support a warm solve follows the path from; from a larger one
        it solves cold (the large-region method, :mod:`lqh.solvers.interior`). The rim of
        a large support changes its sign bands at every step, so its path costs more than
        a cold solve, while a drag step's path from a support of a few thousand vertices
        costs a fraction of one (README, "Large regions").
    path_share : float, 0.05
        A warm solve whose first prediction has more events on the way than this share
        of the support does not follow the path: PDAS from the last optimum (the full
        method) settles them in fewer iterations. At 1k supports of the horse and a
        face scan, a change crossing 4% of the support's vertices was cheaper along the
        path, one crossing 6-23% cheaper by PDAS from the last optimum (README, "Warm solves").
    warm_iter : int, 5
        PDAS iterations of one continuation step's corrector.
    path_iter : int, 150
        Iterations a warm solve spends on the path before the full method takes over.
    batch_start : int, 32
        Events per continuation step at a new constraint set; the size then adapts
        (halved when a corrector does not settle, grown when it settles at once).
    batch_growth : float, 1.5
        Factor the batch grows by after a corrector that settled in at most two iterations.
    max_batch : int, 4096
        Largest batch.
    exact_batch : int or None, 8
        Batch size at or below which a warm solve follows the rest of its path exactly,
        one event at a time (:mod:`lqh.solvers.homotopy`); None: never.
    exact_probe : int, 8
        Exact warm solves in a row before one tries batches again (a probe).
    max_probe : int, 64
        A probe whose batches fell back to the exact path doubles the interval to the
        next probe, up to this; one whose batches held resets it to ``exact_probe``.
    certify_path_end : bool, True
        An exact path's end is certified with the values the path carries when they
        pass ``KKT <= end_margin * tol`` (no solve); False: always a fresh solve.
    end_margin : float, 0.05
        See ``certify_path_end``.

    Exact path (:class:`lqh.solvers.homotopy.ExactPath`)
    ----------------------------------------------------
    path_max_events : int, 600
        Events one warm solve may follow exactly before it hands over to the batched path.
    path_refresh : int, 64
        Events between fresh inverses of the Schur block (against drift of the updates).
    path_reach : float, 4.0
        Support rows are watched when, at the current rate, they reach zero within this
        many paths left.
    path_prefetch : int, 8
        Border columns computed ahead, for the next events predicted to need one.

    Large regions
    -------------
    large_region : :class:`lqh.solvers.interior.LargeRegionSettings` or None, None
        When a cold solve takes the large-region method (an interior point on a window,
        then an exact polish) and that method's knobs; None: ``lqh.solvers.interior.SETTINGS``
        (read at each solve). The coarse proxy of a preview (:mod:`lqh.deform.preview`)
        takes it for every guess from 500 vertices up, also one covering the whole mesh.
    """

    max_iter: int = 600
    pdas_iter: int = 40
    fs_iter: int = 5000
    flip_c: float = np.inf
    partial: float = 0.5
    partial_after: int = 4
    guess_shrink: float = 0.85
    margin: int = 3
    max_border: int = 200
    max_columns: int = 800
    max_new_columns: int = 64
    max_new_columns_cholesky: int = 192
    max_z_bytes: int = 160 * 2 ** 20
    warm_cholesky: bool = True
    iteration_cost: float = 0.05
    warm_limit: float = 0.15
    warm_max_support: int = 4000
    path_share: float = 0.05
    warm_iter: int = 5
    path_iter: int = 150
    batch_start: int = 32
    batch_growth: float = 1.5
    max_batch: int = 4096
    exact_batch: int = 8
    exact_probe: int = 8
    max_probe: int = 64
    certify_path_end: bool = True
    end_margin: float = 0.05
    path_max_events: int = 600
    path_refresh: int = 64
    path_reach: float = 4.0
    path_prefetch: int = 8
    large_region: object = None

    @classmethod
    def names(cls):
        """The settings' names, in their documented order."""
        return tuple(f.name for f in fields(cls))
