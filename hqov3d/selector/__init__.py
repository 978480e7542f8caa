"""Proposal Selector (paper, IMCV): size-prior candidates x discrete yaws around the localized cluster, scored by
point coverage and projected IoU; one box per object across cameras (:mod:`hqov3d.selector.views`)."""
from hqov3d.selector.selector import Selection, SelectorConfig, candidate_boxes, select
from hqov3d.selector.views import ViewProposal, best_of_groups, fuse_views, overlap_groups, view_groups

__all__ = ["Selection", "SelectorConfig", "ViewProposal", "best_of_groups", "candidate_boxes", "fuse_views",
           "overlap_groups", "select", "view_groups"]
