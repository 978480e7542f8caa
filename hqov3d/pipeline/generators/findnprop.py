"""Find n' Propagate's box seeker as box generators (:mod:`hqov3d.baseline`): the official algorithm, one box per
2D box and nothing merged across cameras, and this project's earlier ray variant, merged across cameras by BEV
NMS."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from hqov3d.baseline import BaselineConfig, BaselineResult, frustum_search, ray_search
from hqov3d.data.evidence import Evidence, FrustumEvidence, View
from hqov3d.data.records import Proposal, SkippedDetection
from hqov3d.geometry.iou import nms_2d
from hqov3d.pipeline.generators.base import FrameInput, detection_view, timer
from hqov3d.seeker import Detection2D
from hqov3d.selector import ViewProposal, best_of_groups


def _collect(outcomes: list[tuple[View, ViewProposal | None, str | None]]
             ) -> tuple[list[ViewProposal], list[SkippedDetection]]:
    found = [item for _, item, _ in outcomes if item is not None]
    return found, [SkippedDetection(view, reason) for view, item, reason in outcomes if item is None]


@dataclass
class OfficialFindNPropagate:
    """The official Find n' box seeker (``baseline``): every point within ``bev_range`` (ground included), 2D NMS
    and the 2D score threshold per camera, the frustum lattice, one box per 2D box."""

    baseline: BaselineConfig
    method: ClassVar[str] = "baseline"

    def generate(self, inp: FrameInput) -> tuple[list[Proposal], list[SkippedDetection]]:
        cfg = self.baseline
        xyz = inp.frame.xyz[:, :3].astype(np.float64)
        xyz = xyz[(np.abs(xyz[:, 0]) <= cfg.bev_range) & (np.abs(xyz[:, 1]) <= cfg.bev_range)]
        suppressed = self._suppressed(inp.detections)
        projected: dict = {}
        outcomes = []
        for i, det in enumerate(inp.detections):
            view = detection_view(det)
            if i in suppressed:
                outcomes.append((view, None, f"2D NMS: overlaps a higher-scored {det.class_name} box with IoU > "
                                             f"{cfg.nms_2d}"))
                continue
            if det.score < cfg.min_score_2d:
                outcomes.append((view, None, f"2D score below {cfg.min_score_2d}"))
                continue
            item, reason = self._search(det, view, xyz, projected, inp)
            outcomes.append((view, item, reason))
        found, skipped = _collect(outcomes)
        kept = [f.proposal for f in found]
        for prop in kept:  # one box per 2D box: nothing merged across cameras
            prop.evidence.views = 1
        return kept, skipped

    def _suppressed(self, detections: list[Detection2D]) -> set[int]:
        """Indices of the detections 2D NMS drops, camera by camera."""
        suppressed: set[int] = set()
        for camera in {d.camera for d in detections}:
            idx = [i for i, d in enumerate(detections) if d.camera == camera]
            dets = [detections[i] for i in idx]
            kept = nms_2d(np.array([d.box for d in dets]), np.array([d.score for d in dets]), self.baseline.nms_2d,
                          [d.class_name for d in dets])
            suppressed |= set(idx) - {idx[k] for k in kept}
        return suppressed

    def _search(self, det: Detection2D, view: View, xyz: np.ndarray, projected: dict, inp: FrameInput):
        t = timer()
        cam = inp.frame.cameras[det.camera]
        if det.camera not in projected:
            projected[det.camera] = cam.project_points(xyz)
        proj = projected[det.camera]
        in_box = np.flatnonzero(proj.in_image)
        in_box = in_box[det.in_box(proj.uv[in_box])]
        res = frustum_search(xyz[in_box], proj.depth[in_box], det.box, cam, inp.priors[det.class_name], self.baseline)
        inp.timings["baseline"] += t()
        if not isinstance(res, BaselineResult):
            return None, res
        evidence = Evidence(s_pts=res.s_pts, s_iou=res.s_iou, candidates=res.candidates, frustum=FrustumEvidence(
            res.score, int(len(in_box)), res.points_inside, [round(v, 3) for v in res.depth_range]))
        prop = Proposal(np.asarray(res.box, dtype=np.float64), det.class_name, float(det.score), view, evidence)
        return ViewProposal(prop, res.score), None


@dataclass
class RayFindNPropagate:
    """``baseline-ray``: the search along the ray through the 2D box's centre on ground-removed points, then BEV NMS
    across cameras at ``nms_iou``."""

    baseline: BaselineConfig
    nms_iou: float = 0.1
    method: ClassVar[str] = "baseline-ray"

    def generate(self, inp: FrameInput) -> tuple[list[Proposal], list[SkippedDetection]]:
        outcomes = []
        for det in inp.detections:
            view = detection_view(det)
            t = timer()
            proj = inp.projection(det.camera)
            in_box = np.flatnonzero(proj.in_image)
            in_box = in_box[det.in_box(proj.uv[in_box])]  # Find n' Propagate searches the whole box
            res = ray_search(inp.points[in_box], proj.depth[in_box], det.box, inp.frame.cameras[det.camera],
                             inp.priors[det.class_name], self.baseline)
            inp.timings["baseline"] += t()
            if res is None:
                outcomes.append((view, None, "no LiDAR points in the box" if len(in_box) == 0
                                 else f"no candidate with projected IoU >= {self.baseline.min_iou}"))
                continue
            evidence = Evidence(s_pts=res.s_pts, s_iou=res.s_iou, candidates=res.candidates,
                                frustum=FrustumEvidence(res.score, int(len(in_box))))
            prop = Proposal(np.asarray(res.box, dtype=np.float64), det.class_name, float(det.score), view, evidence)
            outcomes.append((view, ViewProposal(prop, res.score), None))
        found, skipped = _collect(outcomes)
        t = timer()
        kept = best_of_groups(found, self.nms_iou)
        inp.timings["nms"] += t()
        return kept, skipped
