"""The solver on a background thread: :class:`SolverWorker` takes the newest request, previews slow
solves on a coarse proxy of a large mesh, and answers with a :class:`~lqh.app.session.SolveReply`.

The app runs it inside a process of its own (:mod:`lqh.app.process`).
"""
from __future__ import annotations

import queue
import threading
import time

import numpy as np

from lqh.app.jobs import run_in_process
from lqh.app.regions import rim_edges, support_inside
from lqh.app.session import Params, SolveReply
from lqh.errors import Cancelled, LqhError
from lqh.solvers import kernels

PREVIEW_SUPPORT = 3000             # an exact solve whose region is this large is previewed on a coarse proxy first
PREVIEW_FACES = 40_000             # meshes with more faces get a coarse proxy for previews


class SolverWorker:
    """Runs deformations off the UI thread. The newest request wins.

    ``submit`` replaces any request not yet started (coalescing); results come
    back through ``replies`` (a queue the UI drains each frame). Energies and
    :class:`~lqh.deform.Deformer` objects are cached per configuration, so a
    drag is warm-started.
    """

    def __init__(self, mesh, replies=None, events=None):
        self.mesh = mesh
        self.replies = queue.Queue() if replies is None else replies   # anything with put(reply)
        self.events = events         # callable(tuple) told of ("ready",), ("start", id, t) and ("done", id)
        self._lock = threading.Condition()
        self._pending = None
        self._busy = False
        self._stop = False
        self._energies = {}
        self._deformers = {}
        self._next_id = 0
        self.fault = None            # tests inject a callable(request) raising here
        self.setting_up = True             # the worker builds the default energy first
        self.stage = None                  # (what the set-up is doing, since when)
        # (support, boundary_indices, inside ids) of the last exact reply and of the last preview: kept
        # apart, so that a previewed drag at a fixed radius reuses both instead of alternating
        self._boundary = {False: None, True: None}
        self._current = (None, 0.0)
        self.preview_support = PREVIEW_SUPPORT   # a solve expected to move this many vertices is previewed
        self._proxy = None                  # lqh.deform.preview.CoarseProxy, once built
        self._proxy_job = None              # (job, box) building it in a process of its own
        self._exact_support = {}            # a request's key (see _solve) -> its last exact solve's support size
        self._previewed = False             # the running solve was previewed: a newer edit cancels it
        self._thread = threading.Thread(target=self._run, name="lqh-solver", daemon=True)
        self._thread.start()

    def submit(self, req, keep_id=False):
        with self._lock:
            if keep_id:                  # numbered by the caller (SolverProcess)
                self._next_id = max(self._next_id, req.id)
            else:
                self._next_id += 1
                req.id = self._next_id
            self._pending = req
            self._lock.notify()
        return req.id

    @property
    def idle(self):
        with self._lock:
            return self._pending is None and not self._busy

    def stop(self):
        with self._lock:
            self._stop = True
            self._lock.notify()
        self._thread.join(timeout=5)

    def _run(self):
        # set up the default energy at once, so the first click does not wait for it
        self.setting_up = True
        d = Params()
        self._stage(f"building the {d.energy} operators for {len(self.mesh.V):,} vertices")
        try:
            self._deformer(d)
        except Exception:                      # a bad mesh shows its error at the first solve instead
            pass
        kernels.compile_in_background()        # numpy kernels serve until the compiled ones are ready
        self._start_proxy()
        self.setting_up = False
        self._emit("ready")
        while True:
            with self._lock:
                while self._pending is None and not self._stop:
                    self._lock.wait()
                if self._stop:
                    return
                req, self._pending = self._pending, None
                self._busy = True
                self._current = (req, time.monotonic())
            self._emit("start", req.id, self._current[1])
            try:
                reply = self._solve(req)
            except Cancelled:
                reply = None                   # superseded: the newer request runs next
            except LqhError as exc:
                reply = SolveReply(req, error=str(exc))
            except Exception as exc:           # never kill the worker; show it in the UI
                reply = SolveReply(req, error=f"{type(exc).__name__}: {exc}")
            if reply is not None:
                self.replies.put(reply)
            with self._lock:
                self._busy = False
            self._emit("done", req.id)

    def _stage(self, what):
        """Say what the set-up is doing (``stage``: (words, monotonic start)); the panel shows it."""
        self.stage = (what, time.monotonic())
        self._emit("stage", what)

    def _emit(self, *event):
        if self.events is not None:
            self.events(event)

    # -- previews of slow solves ----------------------------------------
    def _start_proxy(self):
        """Build the coarse proxy for previews in a process of its own, for meshes of over PREVIEW_FACES
        faces (smaller ones solve large regions fast enough)."""
        from lqh.deform.preview import CoarseProxy
        if len(self.mesh.F) > PREVIEW_FACES:
            self._proxy_job = run_in_process(CoarseProxy.build_parts, self.mesh.V, self.mesh.F, name="lqh-proxy")

    @property
    def previews_ready(self):
        """True once the coarse proxy is built (large meshes), so slow solves are previewed."""
        return self._ready_proxy() is not None

    def _ready_proxy(self):
        if self._proxy is None and self._proxy_job is not None and not self._proxy_job[0].is_alive():
            from lqh.deform.preview import CoarseProxy
            job, box = self._proxy_job
            self._proxy_job = None
            if "out" in box:
                self._proxy = CoarseProxy(self.mesh.V, self.mesh.F, parts=box["out"])
        return self._proxy

    def _preview(self, req, key):
        """The coarse proxy's deformation for ``req``, when its exact solve is expected to move at least
        ``preview_support`` vertices (:func:`lqh.deform.preview.wants_preview`): as many as the last
        exact solve with the same ``key`` (the same request but for the drag) moved, or, when there was
        none or it moved nothing, as the proxy's deformation predicts. A count, not a time: whether a
        solve is previewed (and so cancellable) does not depend on how busy the machine is. None
        otherwise (or while the proxy is not built)."""
        from lqh.deform.preview import wants_preview
        e, p = req.edit, req.params
        known = self._exact_support.get(key)
        if p.mode == "global" or not e.handles or (known and known < self.preview_support):
            return None
        proxy = self._ready_proxy()
        if proxy is None:
            return None
        rot = None if e.rotation is None else [np.asarray(e.rotation, dtype=np.float64).reshape(3, 3)]
        pv = proxy.deform([list(e.handles)], [np.asarray(e.offset, dtype=np.float64)], rotations=rot,
                          fixed=list(e.fixed) if e.fixed else (), lam=None if p.use_radius else p.lam,
                          radius=p.radius if p.use_radius else None, mode=p.mode, energy=p.energy,
                          discretization=p.discretization)
        if not wants_preview(known, pv, self.preview_support):
            return None
        mag = np.sqrt((pv.U ** 2).sum(axis=1))
        stats = {"status": "preview", "solver": f"coarse proxy ({pv.proxy_vertices:,} vertices)",
                 "support_size": int(np.count_nonzero(mag)), "iterations": 0, "kkt_residual": None,
                 "solve_seconds": pv.seconds, "lam": None if p.use_radius else p.lam,
                 "radius": p.radius if p.use_radius else None, "mode": p.mode}
        b, inside = self._regions(np.flatnonzero(mag), preview=True)     # coloured like the exact field
        return SolveReply(req, V=pv.V, U=pv.U, stats=stats, ok=True, magnitude=mag, preview=True,
                          boundary=None if b is None else (pv.V[b[0]], b[1]), inside=inside)

    def busy_seconds(self):
        """How long the running solve has been going (0 when idle)."""
        with self._lock:
            if not self._busy:
                return 0.0
            return time.monotonic() - self._current[1]

    def _superseded(self):
        """Stop the running solve when a newer request waits and this one is a canonical
        re-solve (after a drag, a slider or an undo: the newer edit makes it stale) or was
        previewed. Other drag solves are not cancelled: during a drag a new request comes
        every frame, and cancelling would starve the solver whenever one solve takes longer
        than a frame. What is cancelled depends on the requests, never on how long a solve ran."""
        if self._pending is None:
            return False
        req, _ = self._current
        return req.canonical or self._previewed

    def _deformer(self, p):
        from lqh.deform.deformer import Deformer
        from lqh.core.energy import build_energy
        ek = (p.energy, p.discretization)
        if ek not in self._energies:
            self._energies[ek] = build_energy(self.mesh.V, self.mesh.F, p.energy, p.discretization)
        key = ek + (p.solver,)
        if key not in self._deformers:
            self._deformers[key] = Deformer(self.mesh.V, self.mesh.F, p.energy, p.discretization, "grouped",
                                            p.solver, E=self._energies[ek])
            self._deformers[key].should_stop = self._superseded
        return self._deformers[key]

    def _solve(self, req):
        if self.fault is not None:
            self.fault(req)
        e, p = req.edit, req.params
        t0 = time.perf_counter()
        if not e.handles:
            return self._still(req, "no handles")
        if p.mode == "global" and not e.fixed:
            # the global baseline with nothing held still only translates the whole mesh: keep it still
            return self._still(req, "needs fixed vertices")
        # what a solve's cost depends on, but for the drag itself: a drag repeats the key, a new
        # handle set, mode or radius (or lam) starts a new one, whose cost is not known yet
        key = (tuple(e.handles), tuple(e.fixed), p.mode, p.energy, p.discretization, p.solver, p.use_radius,
               p.radius if p.use_radius else p.lam)
        self._previewed = False
        try:
            preview = self._preview(req, key)
        except LqhError:
            preview = None                             # the exact solve reports the problem
        if preview is not None:
            self.replies.put(preview)
            self._previewed = True                     # a newer edit now cancels the exact solve
        res = self._deform(req)
        stats = res.summary()
        stats["solve_seconds"] = time.perf_counter() - t0
        self._exact_support[key] = stats["support_size"]
        return self._reply(req, res, stats)

    def _still(self, req, status):
        """The mesh at rest, for a request with nothing to solve (``status`` says why)."""
        V = self.mesh.V.copy()
        return SolveReply(req, V=V, U=np.zeros_like(V), ok=True, magnitude=np.zeros(len(V)),
                          stats={"status": status, "solver": "-", "support_size": 0, "iterations": 0,
                                 "kkt_residual": 0.0, "solve_seconds": 0.0, "lam": None, "radius": 0.0,
                                 "mode": req.params.mode})

    def _deform(self, req):
        """The exact deformation ``req`` asks for (a :class:`~lqh.deform.Deformer` result)."""
        e, p = req.edit, req.params
        d = self._deformer(p)
        d.set_handles([list(e.handles)], fixed=list(e.fixed) if e.fixed else None)
        rot = None if e.rotation is None else np.asarray(e.rotation).reshape(3, 3)
        d.move(0, np.asarray(e.offset)[:d.dim] if d.dim == 2 else e.offset, rot)
        if p.mode == "global":
            return d.deform(mode="global")
        if p.use_radius:
            return d.deform(radius=p.radius, mode=p.mode, canonical=req.canonical)
        return d.deform(lam=p.lam, mode=p.mode, canonical=req.canonical)

    def _reply(self, req, res, stats):
        """The reply for deformation ``res``: |U| on its support, the support's rim and inside."""
        sup = res.support
        mag = np.zeros(len(res.U))
        mag[sup] = np.sqrt((res.U[sup] ** 2).sum(axis=1))     # the work follows the support
        b, inside = self._regions(sup)
        return SolveReply(req, V=res.V, U=res.U, stats=stats, ok=res.ok, magnitude=mag,
                          boundary=None if b is None else (res.V[b[0]], b[1]), inside=inside)

    def _regions(self, sup, preview=False):
        """(the support's rim edges or None, the vertices inside it) for the moved vertices ``sup``.

        The curve depends on the support only: a drag that keeps it (radius control, field mode,
        small steps) reuses it instead of a connected-components pass over the mesh."""
        kept = self._boundary[preview]
        if kept is None or not np.array_equal(kept[0], sup):
            moved = np.zeros(len(self.mesh.V), dtype=bool)
            moved[sup] = True
            inside = support_inside(self.mesh.F, moved)
            kept = self._boundary[preview] = (sup.copy(), rim_edges(self.mesh.F, moved, ~inside),
                                              np.flatnonzero(inside))
        return kept[1], kept[2]
