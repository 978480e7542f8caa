"""``hqov3d propose``, per frame: seeker -> ground removal -> localizer + selector (IMCV) or the Find n'
Propagate-style baseline -> duplicates across cameras removed (BEV NMS) -> proposals with provenance."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from hqov3d.baseline import BaselineConfig, find_and_propagate
from hqov3d.classes import NOVEL_CLASSES, size_prior
from hqov3d.data.frame import Frame
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.geometry.iou import bev_iou
from hqov3d.localizer import (
    GroundConfig, GroundModel, LocalizerConfig, cluster_candidates, fit_box, fits_prior, merge_clusters, size_limit,
)
from hqov3d.seeker import Detection2D, SeekerConfig
from hqov3d.selector import SelectorConfig, select
from hqov3d.selector.confidence import ConfidenceConfig, proposal_confidence

log = logging.getLogger(__name__)
METHODS = ("imcv", "baseline")


@dataclass
class ProposeConfig:
    """Everything ``hqov3d propose`` does (defaults: the paper's novel classes, GT2D boxes, box masks).

    Attributes:
        classes: classes to propose boxes for; each needs a size prior.
        method: ``imcv`` (HQ-OV3D's generator) or ``baseline`` (Find n' Propagate-style).
        priors: class -> (l, w, h) in metres, overriding the built-in priors (the paper's Appendix table and the
            native classes' in :data:`hqov3d.classes.PRIORS`); a run fills in every class's effective prior.
        nms_iou: proposals of one class overlapping more than this in BEV are one object (seen by two cameras).
        confidence: how each proposal's score is made (:mod:`hqov3d.selector.confidence`): by default the 2D score
            times a calibrated probability that the box is right, from the generator's own evidence.
    """

    classes: tuple[str, ...] = NOVEL_CLASSES
    method: str = "imcv"
    seeker: SeekerConfig = field(default_factory=SeekerConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    selector: SelectorConfig = field(default_factory=SelectorConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    priors: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    nms_iou: float = 0.1
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        self.classes = tuple(self.classes)
        self.priors = {k: tuple(float(x) for x in v) for k, v in self.priors.items()}
        bad = {k: v for k, v in self.priors.items() if len(v) != 3 or not all(0 < x < 50 for x in v)}
        if bad:
            raise ValueError(f"priors must be [l, w, h] in metres, each in (0, 50): {bad}")
        for cls in self.classes:
            self.prior(cls)

    def prior(self, cls: str, members: tuple[str, ...] = ()) -> np.ndarray:
        """(3,) size prior of a class (see :func:`hqov3d.classes.size_prior`).

        Raises:
            UnknownClassError: no prior; the message says how to add one.
        """
        return size_prior(cls, self.priors, members)


@dataclass
class Proposal:
    """A 3D pseudo-label proposal: (7,) box in the LiDAR frame, class, confidence and provenance."""

    box: np.ndarray
    name: str
    score: float
    provenance: dict


def _timer():
    start = time.perf_counter()
    return lambda: (time.perf_counter() - start) * 1e3


def propose_frame(frame: Frame, detections: list[Detection2D], cfg: ProposeConfig) -> dict:
    """Run one method on one frame's detections.

    Returns:
        dict with ``proposals`` (list of :class:`Proposal`), ``skipped`` (detections without a box, with the
        reason), ``timings_ms`` per stage and ``detections`` (count).
    """
    timings = {"ground": 0.0, "localizer": 0.0, "selector": 0.0, "baseline": 0.0, "nms": 0.0}
    t = _timer()
    ground = GroundModel.fit(frame.xyz, cfg.ground)
    points = frame.xyz[~ground.is_ground(frame.xyz)].astype(np.float64)
    timings["ground"] = t()
    projected: dict = {}
    found: list[_Found] = []
    skipped = []
    for det in detections:
        cam = frame.cameras[det.camera]
        if det.camera not in projected:
            projected[det.camera] = cam.project_points(points)
        proj = projected[det.camera]
        prior = cfg.prior(det.class_name)
        base = {"camera": det.camera, "box2d": [round(float(v), 2) for v in det.box], "score_2d": det.score,
                "label": det.label}
        if det.gt_index >= 0:
            base["gt_index"] = det.gt_index
        if cfg.method == "imcv":
            item, reason = _imcv(det, cam, proj, points, prior, ground, cfg, timings, base)
        else:
            item, reason = _baseline(det, cam, proj, points, prior, cfg, timings, base)
        if item is None:
            skipped.append({**base, "reason": reason})
        else:
            found.append(item)
    t = _timer()
    kept = _fuse_views(found, points, ground, cfg) if cfg.method == "imcv" else _nms(found, cfg.nms_iou)
    if kept:  # the evidence every confidence is built from
        inside = count_points_in_boxes(points, np.array([p.box for p in kept]))
        for prop, n in zip(kept, inside):
            prop.provenance.update(points_in_box=int(n), range_m=float(np.hypot(prop.box[0], prop.box[1])))
            prop.score = proposal_confidence(prop.score, prop.provenance, cfg.method, cfg.confidence)
    timings["nms"] = t()
    return {"proposals": kept, "skipped": skipped, "timings_ms": timings, "detections": len(detections)}


@dataclass
class _Found:
    """A per-view result before duplicates across cameras are resolved."""

    proposal: Proposal
    rank: float
    points: np.ndarray | None = None  # indices into the frame's non-ground points (IMCV)
    views: list | None = None


def _imcv(det, cam, proj, points, prior, ground, cfg: ProposeConfig, timings, base):
    t = _timer()
    inside = _points_in(proj, det, use_mask=True)
    clusters = cluster_candidates(points[inside], proj.uv[inside], det.box, cfg.localizer, indices=inside)
    timings["localizer"] += t()
    if clusters is None:
        return None, "no LiDAR points in the mask"
    best = None
    for seed in range(min(cfg.localizer.seed_attempts, len(clusters.order))):
        t = _timer()
        loc = merge_clusters(clusters, seed, det.box, cam, prior, cfg.localizer)
        timings["localizer"] += t()
        t = _timer()
        if cfg.selector.enabled:
            sel = select(loc.points, loc.box, [(det.box, cam)], prior, ground, cfg.selector)
            box, rank, s_iou = sel.box, sel.s_total, sel.s_iou
            extra = {"s_pts": sel.s_pts, "s_iou": sel.s_iou, "s_total": sel.s_total, "candidates": sel.candidates}
        else:
            box, rank, s_iou, extra = loc.box, loc.s_iou, loc.s_iou, {"s_iou": loc.s_iou}
        timings["selector"] += t()
        if best is None or rank > best[1]:
            best = (loc, rank, box, extra, seed)
        if s_iou >= cfg.selector.min_iou:
            break
    loc, rank, box, extra, seed = best
    if extra["s_iou"] < cfg.selector.min_iou:
        return None, f"no cluster's box projects onto the 2D box with IoU >= {cfg.selector.min_iou}"
    prov = {**base, "s_geo": loc.s_geo, "s_iou_fit": loc.s_iou, "points_in_mask": loc.candidates,
            "clusters": loc.clusters, "merged_clusters": loc.merged, "cluster_points": int(len(loc.points)),
            "seed": seed, **extra}
    prop = Proposal(np.asarray(box, dtype=np.float64), det.class_name, float(det.score), prov)
    return _Found(prop, rank, loc.indices, [(det.box, cam)]), None


def _baseline(det, cam, proj, points, prior, cfg: ProposeConfig, timings, base):
    t = _timer()
    in_box = _points_in(proj, det, use_mask=False)  # Find n' Propagate searches the whole box
    res = find_and_propagate(points[in_box], proj.depth[in_box], det.box, cam, prior, cfg.baseline)
    timings["baseline"] += t()
    if res is None:
        return None, ("no LiDAR points in the box" if len(in_box) == 0
                      else f"no candidate with projected IoU >= {cfg.baseline.min_iou}")
    prov = {**base, "s_pts": res.s_pts, "s_iou": res.s_iou, "score_fnp": res.score,
            "points_in_2d_box": int(len(in_box)), "candidates": res.candidates}
    return _Found(Proposal(np.asarray(res.box, dtype=np.float64), det.class_name, float(det.score), prov),
                  res.score), None


def _groups(items: list[_Found], iou: float) -> list[list[int]]:
    """Greedy grouping by ranking score: same class and BEV IoU above ``iou`` with the group's leader."""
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


def _nms(items: list[_Found], iou: float) -> list[Proposal]:
    """Keep each group's best; it records how many views it absorbed."""
    out = []
    for group in _groups(items, iou):
        prop = items[group[0]].proposal
        prop.provenance["views"] = len(group)
        out.append(prop)
    return out


def _view_groups(items: list[_Found], points: np.ndarray, cfg: ProposeConfig) -> list[list[int]]:
    """Groups of the views of one object, best-ranked first: BEV-overlapping boxes (:func:`_groups`), then groups of
    the same class from different cameras whose points come within ``localizer.merge_gap`` of each other and
    together still fit 1.2x the class prior. The second test catches a large object that two cameras each see in
    part (a truck beside the ego): their two partial boxes barely overlap, but their returns touch."""
    groups = _groups(items, cfg.nms_iou)
    gap = cfg.localizer.merge_gap
    if not np.isfinite(gap) or len(groups) < 2:
        return groups
    from scipy.spatial import cKDTree

    def info(group):
        pts = points[np.unique(np.concatenate([items[i].points for i in group]))]
        return pts, {items[i].proposal.provenance["camera"] for i in group}, items[group[0]].proposal.name

    state = [info(g) for g in groups]
    changed = True
    while changed:
        changed = False
        for a in range(len(groups)):
            for b in range(a + 1, len(groups)):
                (pa, ca, na), (pb, cb, nb) = state[a], state[b]
                if na != nb or ca & cb or not len(pa) or not len(pb):
                    continue
                limit = size_limit(cfg.prior(na), cfg.localizer.size_tolerance)
                if np.linalg.norm(pa[:, :2].mean(0) - pb[:, :2].mean(0)) > limit[0] + gap:
                    continue
                if cKDTree(pa[:, :3]).query(pb[:, :3], k=1)[0].min() > gap:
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


def _fuse_views(items: list[_Found], points: np.ndarray, ground: GroundModel, cfg: ProposeConfig) -> list[Proposal]:
    """One box per object: views of the same object are selected again from their joint points and 2D boxes."""
    out = []
    for group in _view_groups(items, points, cfg):
        lead = items[group[0]]
        prop = lead.proposal
        prop.provenance["views"] = len(group)
        if len(group) > 1 and cfg.selector.enabled:
            pts = points[np.unique(np.concatenate([items[i].points for i in group]))]
            views = [v for i in group for v in items[i].views]
            prior = cfg.prior(prop.name)
            sel = select(pts, fit_box(pts), views, prior, ground, cfg.selector)
            prop.box = sel.box
            prop.provenance.update(s_pts=sel.s_pts, s_iou=sel.s_iou, s_total=sel.s_total,
                                   cameras=[items[i].proposal.provenance["camera"] for i in group])
        out.append(prop)
    return out


def _points_in(proj, det: Detection2D, use_mask: bool) -> np.ndarray:
    """Indices of the projected points inside a detection's mask (or its whole box)."""
    idx = np.flatnonzero(proj.in_image)
    uv = proj.uv[idx]
    if use_mask:
        return idx[det.contains(uv)]
    x1, y1, x2, y2 = det.box
    return idx[(uv[:, 0] >= x1) & (uv[:, 0] < x2) & (uv[:, 1] >= y1) & (uv[:, 1] < y2)]


