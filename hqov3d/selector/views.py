"""One box per object: the views of one object (cameras with overlapping fields of view, or two cameras that each
see part of a large object) are grouped, and IMCV selects each group's box once more from the union of its views'
points and 2D boxes (S_IoU averaged over the views). The baseline keeps each group's best box (BEV NMS)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.data.records import Proposal
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.iou import bev_iou
from hqov3d.localizer import GroundModel, fit_box, fits_prior
from hqov3d.selector.selector import LatticeProblem, SelectorConfig, fit_problem, refine_selections, select_many


@dataclass
class ViewProposal:
    """One camera's proposal before duplicates across cameras are resolved.

    Attributes:
        proposal: the box with its view (its camera) and evidence.
        rank: the method's own score of the box (S_total for IMCV); groups are led by the best.
        points: (K,) indices of its cluster's points in the frame's non-ground points (IMCV; None for the baseline).
        views: the (2D box (4,), camera) it was selected from.
    """

    proposal: Proposal
    rank: float
    points: np.ndarray | None = None
    views: list[tuple[np.ndarray, Camera]] | None = None


def overlap_groups(items: list[ViewProposal], iou: float) -> list[list[int]]:
    """Greedy grouping by rank: same class and BEV IoU above ``iou`` with the group's leader; best-ranked first, ties
    in input order."""
    order = sorted(range(len(items)), key=lambda i: -items[i].rank)
    boxes = np.array([items[i].proposal.box for i in order]).reshape(-1, 7)
    names = np.array([items[i].proposal.name for i in order], dtype=object)
    overlap = bev_iou(boxes, boxes) if len(boxes) else np.zeros((0, 0))
    alive = np.ones(len(order), bool)
    groups = []
    for a in range(len(order)):
        if not alive[a]:
            continue
        member = alive & (overlap[a] > iou) & (names == names[a])
        member[a] = True
        alive[member] = False
        groups.append([order[a]] + [order[j] for j in np.flatnonzero(member) if j != a])
    return groups


def best_of_groups(items: list[ViewProposal], iou: float) -> list[Proposal]:
    """BEV NMS: each group's best proposal, recording how many views it absorbed."""
    out = []
    for group in overlap_groups(items, iou):
        prop = items[group[0]].proposal
        prop.evidence.views = len(group)
        out.append(prop)
    return out


def view_groups(items: list[ViewProposal], points: np.ndarray, iou: float, merge_gap: float,
                limits: dict[str, np.ndarray]) -> list[list[int]]:
    """Groups of the views of one object, best-ranked first: BEV-overlapping boxes (:func:`overlap_groups`), then
    groups of the same class from different cameras whose points come within ``merge_gap`` of each other and together
    still fit their class's size limit (``limits``: class -> (3,) :func:`hqov3d.localizer.size_limit`). The second
    test catches a large object that two cameras each see in part (a truck beside the ego): their two partial boxes
    barely overlap, but their returns touch.

    Args:
        points: (N, 3+) the frame's non-ground points, which ``items[i].points`` index.
    """
    groups = overlap_groups(items, iou)
    if not np.isfinite(merge_gap) or len(groups) < 2:
        return groups
    from scipy.spatial import cKDTree

    def info(group):
        pts = points[np.unique(np.concatenate([items[i].points for i in group]))]
        return pts, {items[i].proposal.view.camera for i in group}, items[group[0]].proposal.name

    state = [info(g) for g in groups]
    changed = True
    while changed:
        changed = False
        for a in range(len(groups)):
            for b in range(a + 1, len(groups)):
                (pa, ca, na), (pb, cb, nb) = state[a], state[b]
                if na != nb or ca & cb or not len(pa) or not len(pb):
                    continue
                limit = limits[na]
                if np.linalg.norm(pa[:, :2].mean(0) - pb[:, :2].mean(0)) > limit[0] + merge_gap:
                    continue
                if cKDTree(pa[:, :3]).query(pb[:, :3], k=1)[0].min() > merge_gap:
                    continue
                joint = np.concatenate([pa, pb])
                if not fits_prior(fit_box(joint), limit):
                    continue
                groups[a] = sorted(groups[a] + groups[b], key=lambda i: -items[i].rank)
                state[a] = (joint, ca | cb, na)
                del groups[b], state[b]
                changed = True
                break
            if changed:
                break
    return groups


def fuse_views(items: list[ViewProposal], points: np.ndarray, ground: GroundModel, iou: float, merge_gap: float,
               limits: dict[str, np.ndarray], priors: dict[str, np.ndarray], cfg: SelectorConfig) -> list[Proposal]:
    """One box per object (IMCV): each group of :func:`view_groups` with more than one view is selected again from
    its joint points and all its 2D boxes (every such group of the frame in one batch: the same boxes as one at a
    time); ``priors``: class -> (3,) size prior."""
    groups = view_groups(items, points, iou, merge_gap, limits)
    joint = [i for i, g in enumerate(groups) if len(g) > 1 and cfg.enabled]
    problems = []
    for i in joint:
        pts = points[np.unique(np.concatenate([items[k].points for k in groups[i]]))]
        problems.append(LatticeProblem(pts, fit_box(pts), [v for k in groups[i] for v in items[k].views],
                                       priors[items[groups[i][0]].proposal.name]))
    selections = dict(zip(joint, select_many(problems, ground, cfg)))
    if cfg.refine and joint:
        fits = [fit_problem(p.points, selections[i], p.views, p.prior) for i, p in zip(joint, problems)]
        selections = dict(zip(joint, refine_selections(fits, [selections[i] for i in joint], ground, cfg)))
    out = []
    for i, group in enumerate(groups):
        prop = items[group[0]].proposal
        ev = prop.evidence
        ev.views = len(group)
        if i in selections:
            sel = selections[i]
            prop.box = sel.box
            ev.s_pts, ev.s_iou, ev.s_total, ev.candidates = sel.s_pts, sel.s_iou, sel.s_total, sel.candidates
            ev.cameras = [items[k].proposal.view.camera for k in group]
            if sel.fit_gain is not None:
                ev.fit_gain = sel.fit_gain
        out.append(prop)
    return out
