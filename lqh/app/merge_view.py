"""The app's merge view: both merges of two meshes (:func:`merge_both`, run in a process of its own),
and :class:`MergeView`, which shows either result in place of the deformation view."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lqh.app.jobs import run_in_process
from lqh.app.regions import support_inside
from lqh.core.demo import demo_mesh_path
from lqh.errors import InputError

FIELDS = ("harmonic", "localized")


def merge_both(source, target):
    """Both merges of ``source`` onto ``target`` (paths): {field: (merged mesh, report, |correction| per vertex)}.

    The app's merge view runs this with :func:`lqh.app.jobs.run_in_process`.
    """
    from lqh.merge.merging import merge
    from lqh.core.mesh import read_mesh
    src, tgt = read_mesh(source), read_mesh(target)
    out = {}
    for fld in FIELDS:
        m, rep = merge(src, tgt, field=fld)
        mag = np.zeros(len(m.V))
        s2o = rep.source_to_output
        mag[s2o] = np.sqrt(((m.V[s2o] - src.V) ** 2).sum(axis=1))
        out[fld] = (m, rep, mag)
    return out


class MergeView:
    """Runs a merge and switches the app between its deformation view and a merge result.

    ``results`` is {field: (mesh, report, |correction| per output vertex)} of the last merge,
    ``field`` the one shown, ``shown`` whether the merge result is on screen.
    """

    def __init__(self, app):
        self.app = app
        self.paths = {"source": str(demo_mesh_path("merge_head.obj")),
                      "target": str(demo_mesh_path("merge_body.obj"))}
        self.results = {}
        self.field = "localized"
        self.shown = False
        self._job = None
        self._framed = None                 # id of the merge result the camera was framed on
        self._deform_view = None            # the deformation view's camera while the merge is shown

    @property
    def busy(self):
        """A merge is running."""
        return self._job is not None

    def run(self, source, target, wait=False):
        """Merge ``source`` onto ``target`` with both fields in a process of its own, then show the result."""
        self._job = run_in_process(merge_both, str(source), str(target), name="lqh-merge")
        self.app.notice = f"merging {Path(source).name} onto {Path(target).name} ..."
        if wait:
            self._job[0].join()
            self.finish()

    def finish(self):
        """Show the merge once its process has answered (called every frame)."""
        if self._job is None or self._job[0].is_alive():
            return
        _, box = self._job
        self._job = None
        if "out" not in box:
            self.app.notice = f"merge failed: {box.get('error', 'no result')}"
            return
        self.results = box["out"]
        self.app.notice = "merged: " + ", ".join(f"{f} moves {r.moved_source_vertices:,}/{r.source_vertices:,}"
                                                 for f, (_, r, _) in self.results.items())
        self.show(True)

    def show(self, on, field=None):
        """Switch between the deformation view and the merge result (``field``: harmonic or localized)."""
        app, ps = self.app, self.app.ps
        if field is not None:
            if field not in FIELDS:
                raise InputError(f"merge field must be harmonic or localized, got {field!r}")
            self.field = field
        if on and not self.results:
            raise InputError("nothing merged yet: run a merge first")
        was = self.shown
        self.shown = bool(on)
        ps.remove_all_structures()
        app.gizmo.hide()
        if not self.shown:
            app.register()
            if was:
                app.scene.restore_view(self._deform_view)     # the camera the deformation view had
            return
        if not was:
            self._deform_view = ps.get_view_as_json()
        self._draw()

    def _draw(self):
        scene = self.app.scene
        m, rep, mag = self.results[self.field]
        sm = self.app.ps.register_surface_mesh("merged", m.V, m.F, smooth_shade=True, color=(0.78, 0.8, 0.86))
        scene.paint(sm, "correction |u|", mag, np.flatnonzero(support_inside(m.F, mag > 0)))
        if self._framed != id(self.results):
            # the first time this merge is shown: look across the seam, where the two results differ;
            # later toggles keep the user's camera
            self._framed = id(self.results)
            moved = np.flatnonzero(mag > 0)
            scene.frame(m.V, side=m.V[moved] if len(moved) else None)

    def report(self):
        """What the script's report says of the merge: {field: report dict}, and the field shown or None."""
        return ({f: r.to_dict() for f, (_, r, _) in self.results.items()},
                self.field if self.shown else None)
