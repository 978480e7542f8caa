"""Proposal Selector (paper, IMCV): size-prior candidates x discrete yaws around the localized cluster, scored by
point coverage and projected IoU."""
from hqov3d.selector.selector import Selection, SelectorConfig, candidate_boxes, select

__all__ = ["Selection", "SelectorConfig", "candidate_boxes", "select"]
