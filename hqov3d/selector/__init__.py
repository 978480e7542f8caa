"""Proposal Selector (paper, IMCV): size-prior candidates x discrete yaws around the localized cluster, scored by
point coverage and projected IoU, then a continuous fit (:mod:`hqov3d.selector.continuous`); one box per object
across cameras (:mod:`hqov3d.selector.views`)."""
from hqov3d.selector.continuous import ContinuousFitConfig
from hqov3d.selector.selector import (
    LatticeProblem,
    Selection,
    SelectorConfig,
    candidate_boxes,
    fit_problem,
    rate_boxes,
    rate_many,
    refine_selection,
    refine_selections,
    select,
    select_many,
)
from hqov3d.selector.views import ViewProposal, best_of_groups, fuse_views, overlap_groups, view_groups

__all__ = ["ContinuousFitConfig", "LatticeProblem", "Selection", "SelectorConfig", "ViewProposal", "best_of_groups",
           "candidate_boxes", "fit_problem", "fuse_views", "overlap_groups", "rate_boxes", "rate_many",
           "refine_selection", "refine_selections", "select", "select_many", "view_groups"]
