"""Handle-based deformation with localized displacement fields (docs/method.md §6)."""
from lqh.deform.deformer import Deformer, DeformResult, rotation_matrix

__all__ = ["Deformer", "DeformResult", "rotation_matrix"]
