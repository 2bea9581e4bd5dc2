"""lqh: localized quasi-(bi)harmonic fields on triangle meshes.

An implementation of "Localized quasi-(bi)harmonic field and its
applications" with an exact solver whose cost follows the influence region.

>>> import lqh
>>> V, F = lqh.icosphere(3)
>>> res = lqh.LocalizedField(V, F).solve([0], [1.0], lam=1e5)
>>> res.status
'solved'
"""
from lqh.errors import InputError, LqhError, MeshError, SolverError
from lqh.core.mesh import Mesh, read_mesh, write_mesh, validate_mesh
from lqh.core.operators import cotangent_laplacian, mass_matrix
from lqh.core.energy import build_energy, kkt_residual, objective
from lqh.core.fields import FieldResult, GlobalField, LocalizedField, biharmonic_field, harmonic_field
from lqh.core.shapes import bar, grid, icosphere
from lqh.deform.deformer import Deformer, DeformResult, rotation_matrix
from lqh.merge.merging import MergeReport, merge

__all__ = [
    "LqhError", "MeshError", "InputError", "SolverError",
    "Mesh", "read_mesh", "write_mesh", "validate_mesh",
    "cotangent_laplacian", "mass_matrix", "build_energy", "kkt_residual", "objective",
    "FieldResult", "LocalizedField", "GlobalField", "harmonic_field", "biharmonic_field",
    "icosphere", "grid", "bar", "Deformer", "DeformResult", "rotation_matrix", "merge", "MergeReport",
]
__version__ = "0.1.0"
