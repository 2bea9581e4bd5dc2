"""The app's merge view: both merges of two meshes, computed in a process of their own."""
from __future__ import annotations

import numpy as np


def merge_both(source, target):
    """Both merges of ``source`` onto ``target`` (paths): {field: (merged mesh, report, |correction| per vertex)}.

    The app's merge view runs this with :func:`lqh.app.jobs.run_in_process`.
    """
    from lqh.merge.merging import merge
    from lqh.core.mesh import read_mesh
    src, tgt = read_mesh(source), read_mesh(target)
    out = {}
    for fld in ("harmonic", "localized"):
        m, rep = merge(src, tgt, field=fld)
        mag = np.zeros(len(m.V))
        s2o = rep.source_to_output
        mag[s2o] = np.sqrt(((m.V[s2o] - src.V) ** 2).sum(axis=1))
        out[fld] = (m, rep, mag)
    return out
