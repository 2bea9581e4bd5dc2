"""Poisson-based mesh merging with harmonic or localized correction fields (docs/method.md §7)."""
from lqh.merge.merging import LoopMatch, MergeReport, boundary_loops, correction_field, loop_lam_for_radius, match_loops, merge

__all__ = ["merge", "MergeReport", "boundary_loops", "match_loops", "LoopMatch", "loop_lam_for_radius",
           "correction_field"]
