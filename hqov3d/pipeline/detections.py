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
from hqov3d.localizer import fitted_placement, localize
from hqov3d.seeker import Detection2D
from hqov3d.selector import ViewProposal, refine_selection, select

if TYPE_CHECKING:
    from hqov3d.pipeline.propose import ProposeConfig


def timer():
    """A stopwatch: call the result for the milliseconds since."""
    start = time.perf_counter()
    return lambda: (time.perf_counter() - start) * 1e3


def imcv_detection(det, cam, proj, points, prior, ground, cfg: ProposeConfig, timings, base):
    """IMCV for one detection: localizer (every seed placed by the lattice), then the continuous fit on the winner;
    returns (:class:`ViewProposal` or None, the reason when None)."""
    t = timer()
    inside = np.flatnonzero(proj.in_image)
    inside = inside[det.contains(proj.uv[inside])]
    select_ms = [0.0]
    selections, lattice = {}, {}  # the lattice's selection per seed; the continuous fit runs on the winner only

    def place(loc):
        if not cfg.selector.enabled:
            return fitted_placement(loc)
        t_sel = timer()
        key = np.sort(loc.indices).tobytes()  # seeds that merge into the same points select the same box
        sel = lattice.get(key)
        if sel is None:
            sel = lattice[key] = select(loc.points, loc.box, [(det.box, cam)], prior, ground, cfg.selector,
                                        refine=False)
        selections[id(loc)] = sel
        select_ms[0] += t_sel()
        return sel.box, sel.s_total, sel.s_iou, selection_details(sel)

    best = localize(points[inside], proj.uv[inside], det.box, cam, prior, cfg.localizer, place, indices=inside)
    if best is not None and cfg.selector.enabled and cfg.selector.refine:
        t_sel = timer()
        context = points[np.setdiff1d(inside, best.localized.indices, assume_unique=True)]
        sel = refine_selection(best.localized.points, selections[id(best.localized)], [(det.box, cam)], prior, ground,
                               cfg.selector, context)
        best.box, best.rank, best.s_iou, best.details = sel.box, sel.s_total, sel.s_iou, selection_details(sel)
        select_ms[0] += t_sel()
    total = t()
    timings["localizer"] += total - select_ms[0]
    timings["selector"] += select_ms[0]
    if best is None:
        return None, "no LiDAR points in the mask"
    if best.s_iou < cfg.selector.min_iou:
        return None, f"no cluster's box projects onto the 2D box with IoU >= {cfg.selector.min_iou}"
    loc = best.localized
    prov = {**base, "s_geo": loc.s_geo, "s_iou_fit": loc.s_iou, "points_in_mask": loc.candidates,
            "clusters": loc.clusters, "merged_clusters": loc.merged, "cluster_points": int(len(loc.points)),
            "seed": best.seed, **best.details}
    prop = Proposal(np.asarray(best.box, dtype=np.float64), det.class_name, float(det.score), prov)
    return ViewProposal(prop, best.rank, loc.indices, [(det.box, cam)]), None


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
