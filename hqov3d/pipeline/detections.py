"""One detection through each box generator of ``hqov3d propose`` (IMCV, the official Find n', its ray variant):
the points it sees, the component calls, the provenance it records and the stage timings it adds."""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hqov3d.baseline import BaselineResult, frustum_search, nms_2d, ray_search
from hqov3d.data.frame import Frame
from hqov3d.data.records import Proposal
from hqov3d.localizer import Localization, fitted_placement, localize
from hqov3d.seeker import Detection2D
from hqov3d.selector import Selection, ViewProposal, fit_problem, refine_selections, select

if TYPE_CHECKING:
    from hqov3d.pipeline.propose import ProposeConfig


def timer():
    """A stopwatch: call the result for the milliseconds since."""
    start = time.perf_counter()
    return lambda: (time.perf_counter() - start) * 1e3


@dataclass
class PendingIMCV:
    """A detection IMCV has localized and placed on the lattice, waiting for the frame's one batched continuous fit
    (:func:`finish_imcv`)."""

    best: Localization
    selection: Selection | None
    det: Detection2D
    camera: object
    base: dict
    context: np.ndarray | None


def imcv_detection(det, cam, proj, points, prior, ground, cfg: ProposeConfig, timings, base):
    """IMCV for one detection up to the continuous fit: the localizer, every seed placed by the lattice (seeds that
    merge into the same points share one placement); returns (:class:`PendingIMCV` or None, the reason when None)."""
    t = timer()
    inside = np.flatnonzero(proj.in_image)
    inside = inside[det.contains(proj.uv[inside])]
    select_ms = [0.0]
    lattice = {}  # the lattice's selection per merged point set (seeds that merge alike share it)

    def key(loc):
        return np.sort(loc.indices).tobytes()

    def place(loc):
        if not cfg.selector.enabled:
            return fitted_placement(loc)
        t_sel = timer()
        sel = lattice.get(key(loc))
        if sel is None:
            sel = lattice[key(loc)] = select(loc.points, loc.box, [(det.box, cam)], prior, ground, cfg.selector,
                                             refine=False)
        select_ms[0] += t_sel()
        return sel.box, sel.s_total, sel.s_iou, selection_details(sel)

    best = localize(points[inside], proj.uv[inside], det.box, cam, prior, cfg.localizer, place, indices=inside)
    timings["localizer"] += t() - select_ms[0]
    timings["selector"] += select_ms[0]
    if best is None:
        return None, "no LiDAR points in the mask"
    context = None  # the other returns in the mask: only the free-space term reads them
    if cfg.selector.fit.w_free != 0:
        context = points[np.setdiff1d(inside, best.localized.indices, assume_unique=True)]
    return PendingIMCV(best, lattice.get(key(best.localized)), det, cam, base, context), None


def finish_imcv(pending: list[PendingIMCV], ground, cfg: ProposeConfig, timings
                ) -> list[tuple[ViewProposal | None, str | None]]:
    """The continuous fit of every pending detection of a frame in one search (``selector.refine``), the projected-
    IoU test, and the proposals with their provenance; one (:class:`ViewProposal` or None, reason) per item."""
    t = timer()
    fit = [i for i, p in enumerate(pending) if p.selection is not None and cfg.selector.refine]
    if fit:
        problems = [fit_problem(pending[i].best.localized.points, pending[i].selection,
                                [(pending[i].det.box, pending[i].camera)], cfg.prior(pending[i].det.class_name),
                                pending[i].context) for i in fit]
        for i, sel in zip(fit, refine_selections(problems, [pending[i].selection for i in fit], ground,
                                                 cfg.selector)):
            best = pending[i].best
            if sel.s_iou < cfg.selector.min_iou <= best.s_iou:
                # the fit traded projected IoU for coverage below the test the lattice's box passes: keep that box
                best.details = {**best.details, "fit_rejected": True}
                continue
            best.box, best.rank, best.s_iou, best.details = sel.box, sel.s_total, sel.s_iou, selection_details(sel)
    timings["selector"] += t()
    out = []
    for p in pending:
        best, det = p.best, p.det
        if best.s_iou < cfg.selector.min_iou:
            out.append((None, f"no cluster's box projects onto the 2D box with IoU >= {cfg.selector.min_iou}"))
            continue
        loc = best.localized
        prov = {**p.base, "s_geo": loc.s_geo, "s_iou_fit": loc.s_iou, "points_in_mask": loc.candidates,
                "clusters": loc.clusters, "merged_clusters": loc.merged, "cluster_points": int(len(loc.points)),
                "seed": best.seed, **best.details}
        prop = Proposal(np.asarray(best.box, dtype=np.float64), det.class_name, float(det.score), prov)
        out.append((ViewProposal(prop, best.rank, loc.indices, [(det.box, p.camera)]), None))
    return out


def selection_details(sel) -> dict:
    """The provenance of a selection."""
    details = {"s_pts": sel.s_pts, "s_iou": sel.s_iou, "s_total": sel.s_total, "candidates": sel.candidates}
    if sel.fit_gain is not None:
        details["fit_gain"] = sel.fit_gain
    return details


@dataclass
class OfficialInputs:
    """What the official Find n' needs beyond one detection: every point (ground included) within ``bev_range``,
    their projections per camera (filled lazily) and the 2D NMS verdict per detection index."""

    points: np.ndarray
    projected: dict
    suppressed: set


def official_inputs(frame: Frame, detections: list[Detection2D], cfg: ProposeConfig) -> OfficialInputs:
    xyz = frame.xyz[:, :3].astype(np.float64)
    xyz = xyz[(np.abs(xyz[:, 0]) <= cfg.baseline.bev_range) & (np.abs(xyz[:, 1]) <= cfg.baseline.bev_range)]
    suppressed: set = set()
    for camera in {d.camera for d in detections}:
        idx = [i for i, d in enumerate(detections) if d.camera == camera]
        dets = [detections[i] for i in idx]
        kept = nms_2d(np.array([d.box for d in dets]), np.array([d.score for d in dets]),
                      [d.class_name for d in dets], cfg.baseline.nms_2d)
        suppressed |= set(idx) - {idx[k] for k in kept}
    return OfficialInputs(xyz, {}, suppressed)


def official_detection(i: int, det: Detection2D, cam, prior, official: OfficialInputs, cfg: ProposeConfig, timings,
                       base):
    """The official Find n' for detection ``i`` (:func:`hqov3d.baseline.frustum_search`)."""
    if i in official.suppressed:
        return None, f"2D NMS: overlaps a higher-scored {det.class_name} box with IoU > {cfg.baseline.nms_2d}"
    if det.score < cfg.baseline.min_score_2d:
        return None, f"2D score below {cfg.baseline.min_score_2d}"
    t = timer()
    if det.camera not in official.projected:
        official.projected[det.camera] = cam.project_points(official.points)
    proj = official.projected[det.camera]
    in_box = np.flatnonzero(proj.in_image)
    in_box = in_box[det.in_box(proj.uv[in_box])]
    res = frustum_search(official.points[in_box], proj.depth[in_box], det.box, cam, prior, cfg.baseline)
    timings["baseline"] += t()
    if not isinstance(res, BaselineResult):
        return None, res
    prov = {**base, "s_pts": res.s_pts, "s_iou": res.s_iou, "score_fnp": res.score,
            "points_in_2d_box": int(len(in_box)), "points_in_candidate": res.points_inside,
            "depth_range": [round(v, 3) for v in res.depth_range], "candidates": res.candidates}
    return ViewProposal(Proposal(np.asarray(res.box, dtype=np.float64), det.class_name, float(det.score), prov),
                        res.score), None


def ray_detection(det, cam, proj, points, prior, cfg: ProposeConfig, timings, base):
    """``baseline-ray`` for one detection (:func:`hqov3d.baseline.ray_search`)."""
    t = timer()
    in_box = np.flatnonzero(proj.in_image)
    in_box = in_box[det.in_box(proj.uv[in_box])]  # Find n' Propagate searches the whole box
    res = ray_search(points[in_box], proj.depth[in_box], det.box, cam, prior, cfg.baseline)
    timings["baseline"] += t()
    if res is None:
        return None, ("no LiDAR points in the box" if len(in_box) == 0
                      else f"no candidate with projected IoU >= {cfg.baseline.min_iou}")
    prov = {**base, "s_pts": res.s_pts, "s_iou": res.s_iou, "score_fnp": res.score,
            "points_in_2d_box": int(len(in_box)), "candidates": res.candidates}
    return ViewProposal(Proposal(np.asarray(res.box, dtype=np.float64), det.class_name, float(det.score), prov),
                        res.score), None
