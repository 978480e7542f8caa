"""Find n' Propagate's greedy box seeker, the baseline every comparison runs beside IMCV on the same 2D boxes.

Two methods (``hqov3d propose --method``):

``baseline``: the official box seeker, ``FrustumProposerOG.get_proposals`` in
    github.com/djamahl99/findnpropagate, ``pcdet/models/dense_heads/frustum_proposals_v1.py`` (the class that
    ``pcdet/models/dense_heads/__init__.py`` registers), with the parameters of
    ``tools/cfgs/nuscenes_box_seeker_proposals.yaml`` (``lq 0.0, uq 0.25, iou_w 1, dns_w 1, dst_w 0, min_cam_iou 0.3,
    score_thr 0.45, nms_2d 0.4, clamp_bottom 1, num_sizes 1``; class defaults ``size_min 0.957, num_mags 6,
    num_rotations 10, max_dist 50``). Re-implemented in numpy from its description; the official steps and where they
    are here:

    1. per camera, 2D NMS at IoU 0.4 within each class, higher 2D score first (``batched_nms``), and 2D scores below
       0.45 dropped (``score_thr``): :func:`hqov3d.geometry.iou.nms_2d`, applied by
       :class:`hqov3d.pipeline.generators.OfficialFindNPropagate`;
    2. every LiDAR point of the frame (no ground removal; OpenPCDet's ``POINT_CLOUD_RANGE`` keeps ``|x|, |y| <= 54``)
       that projects into the 2D box (``on_box``);
    3. the depth range: quantiles (0.0, 0.25) of those points' camera depths, clamped to [2, 50] m
       (``frustum_min`` / ``frustum_max``): :func:`depth_range`;
    4. the frustum: the 2D box's four corners at the near and far depth, in the LiDAR frame (``get_cam_frustum``), each
       coordinate clamped to the extent of the box's points (``clamp_bottom``): :func:`frustum_corners`;
    5. 6 centres evenly from the near face's centre to the far face's (``mags``; 3D, so ``z`` follows the frustum) x 10
       yaws ``linspace(0, pi, 10)`` (both ends) with the class size x 0.957 (``base_boxes``); each box moved by
       (centre - its softmin-nearest corner), which puts that corner on the centre point (``closest_ranking``,
       ``front_to_centre``); boxes whose softmin-nearest corner before the move is 50 m or more from the LiDAR
       origin are dropped (``dist_to_origin``): :func:`candidate_lattice`;
    6. projected IoU as the official ``calc_iou`` computes it (corners projected with depth clamped to 1e-5, clamped to
       the image, their extent; :func:`corner_extent_iou`), candidates with IoU <= 0.3 dropped (``min_cam_iou``);
    7. score = points of step 2 in the box / the largest count among the remaining candidates + projected IoU
       (``soft_densities * dns_w + ious * iou_w``); the top one (``nms_normal`` 1.0 only sorts, ``topk`` 1) with the 2D
       score as its confidence: :func:`frustum_search`;
    8. no merging across cameras (``nms_3d`` must be 0 in the official code): every 2D box keeps its own box.

``baseline-ray``: the variant this project shipped before (:func:`ray_search`): ground-removed points, 6 centres on
    the ray through the 2D box centre over the same depth range, 10 yaws over [0, pi), each box pushed along the ray
    until its nearest face sits on the ray point, IoU >= 0.3, score = share of the box's points inside + IoU, then BEV
    NMS across cameras in ``hqov3d.pipeline.propose``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.config import Settings, setting
from hqov3d.errors import ConfigError
from hqov3d.geometry.boxes import box_corners, points_in_boxes, wrap_angle
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.iou import iou_2d_paired
from hqov3d.geometry.projection import transform_points

#: The official ``project_to_camera`` clamps depths to at least this before dividing (points behind the camera land
#: far outside the image instead of being dropped).
_MIN_DEPTH = 1e-5


@dataclass
class BaselineConfig(Settings):
    """Settings of both Find n' Propagate methods; defaults are the official config's (see the module docstring).

    Attributes:
        depth_quantiles: (low, high) quantiles of the camera depths of the 2D box's points bounding the search
            (official ``lq``, ``uq``).
        depth_clamp: (near, far) metres the depth range is clamped to (``frustum_min`` 2, ``max_dist`` 50).
        num_centres: candidate positions from near to far (``num_mags``).
        num_yaws: candidate yaws (``num_rotations``): ``baseline`` spaces them over [0, pi] both ends included, as
            ``torch.linspace`` does; ``baseline-ray`` over [0, pi).
        min_iou: projected IoU a candidate needs: more than this for ``baseline`` (``min_cam_iou``), at least this for
            ``baseline-ray``.
        size_scale: ``baseline``: candidates have the class size prior x this (``size_min`` with ``num_sizes`` 1).
        max_range: ``baseline``: candidates whose softmin-nearest corner (before the move) is this far from the LiDAR
            origin or farther, in 3D metres, are dropped (``max_dist``).
        nms_2d: ``baseline``: per camera and class, a 2D box overlapping a higher-scored one with IoU above this is
            dropped (``nms_2d``).
        min_score_2d: ``baseline``: 2D boxes scored below this are dropped (``score_thr``; GT2D boxes score 1).
        bev_range: ``baseline``: points with ``|x|`` or ``|y|`` above this (m) are left out (the config's
            ``POINT_CLOUD_RANGE``, which OpenPCDet's ``mask_points_by_range`` applies to x and y only); ``inf``
            keeps all.
    """

    depth_quantiles: tuple[float, float] = setting((0.0, 0.25), ge=0.0, le=1.0)
    depth_clamp: tuple[float, float] = setting((2.0, 50.0), ge=0.0)
    num_centres: int = setting(6, ge=1)
    num_yaws: int = setting(10, ge=1)
    min_iou: float = setting(0.3, ge=0.0, le=1.0)
    size_scale: float = setting(0.957, gt=0.0)
    max_range: float = setting(50.0, gt=0.0)
    nms_2d: float = setting(0.4, ge=0.0, le=1.0)
    min_score_2d: float = setting(0.45, ge=0.0, le=1.0)
    bev_range: float = setting(54.0, gt=0.0)

    def check(self) -> None:
        if self.depth_quantiles[0] > self.depth_quantiles[1] or self.depth_clamp[0] > self.depth_clamp[1]:
            raise ConfigError(f"depth_quantiles and depth_clamp must be (low, high), got {self.depth_quantiles} "
                              f"and {self.depth_clamp}")


@dataclass
class BaselineResult:
    """The box one 2D box gives.

    Attributes:
        box: (7,) the box.
        s_pts: ``baseline``: its points / the best candidate's count; ``baseline-ray``: share of the 2D box's points
            inside it.
        s_iou: its projected IoU with the 2D box.
        score: s_pts + s_iou, what picked it.
        candidates: candidates left after the range and IoU tests.
        points_inside: ``baseline``: the 2D box's points (ground included) inside it.
        depth_range: ``baseline``: the (near, far) search depths in metres.
    """

    box: np.ndarray
    s_pts: float
    s_iou: float
    score: float
    candidates: int
    points_inside: int = 0
    depth_range: tuple[float, float] | None = None


def depth_range(depths: np.ndarray, cfg: BaselineConfig) -> tuple[float, float]:
    """(near, far) search depths: the ``depth_quantiles`` of (N,) camera depths (N >= 1), near raised to
    ``depth_clamp[0]`` and far lowered to ``depth_clamp[1]`` (each clamped on its own side, as the official code; near
    may then exceed far)."""
    lo, hi = np.quantile(np.asarray(depths, dtype=np.float64), cfg.depth_quantiles)
    return float(max(lo, cfg.depth_clamp[0])), float(min(hi, cfg.depth_clamp[1]))


def frustum_corners(box2d: np.ndarray, near: float, far: float, camera: Camera, points: np.ndarray) -> np.ndarray:
    """The search frustum of a 2D box in the LiDAR frame, clamped to its points.

    Args:
        box2d: (4,) ``[x1, y1, x2, y2]``.
        near, far: camera depths (m) of its near and far faces.
        camera: the box's camera.
        points: (P, 3) the points projecting into the box (P >= 1), LiDAR frame.

    Returns:
        (8, 3) corners, near face 0-3, far face 4-7; each coordinate clamped to
        ``[max(points' min, corners' min), min(points' max, corners' max)]`` (official ``clamp_bottom``).
    """
    x1, y1, x2, y2 = (float(v) for v in box2d)
    pix = np.array([[x2, y2], [x2, y1], [x1, y1], [x1, y2]] * 2)
    depth = np.repeat([near, far], 4)
    rays = np.column_stack([pix, np.ones(8)]) @ np.linalg.inv(camera.intrinsics).T  # (8, 3), z = 1
    corners = transform_points(rays * depth[:, None], camera.cam2lidar)
    lo = np.maximum(points.min(axis=0), corners.min(axis=0))
    hi = np.minimum(points.max(axis=0), corners.max(axis=0))
    return np.minimum(np.maximum(corners, lo), hi)


def candidate_lattice(corners: np.ndarray, prior: np.ndarray, cfg: BaselineConfig) -> tuple[np.ndarray, np.ndarray]:
    """The official candidates of one frustum.

    Args:
        corners: (8, 3) frustum corners (:func:`frustum_corners`).
        prior: (3,) class size (l, w, h).

    Returns:
        boxes: (num_centres * num_yaws, 7) candidates, centre-major: centre ``i`` of ``linspace(0, 1, num_centres)``
            from the near face's centre to the far face's, yaw ``j`` of ``linspace(0, pi, num_yaws)``, size
            ``prior * size_scale``, moved so that its softmin-nearest corner (weights ``softmax(-|corner|)`` over the
            8 corners' distances to the LiDAR origin) lands on the centre point;
        front: (same, 3) each candidate's softmin-nearest corner before the move (what the range test measures).
    """
    near_c, far_c = corners[:4].mean(axis=0), corners[4:].mean(axis=0)
    centres = near_c + (far_c - near_c) * np.linspace(0.0, 1.0, cfg.num_centres)[:, None]  # (C, 3)
    yaws = np.linspace(0.0, np.pi, cfg.num_yaws)
    c_idx, y_idx = np.repeat(np.arange(len(centres)), len(yaws)), np.tile(np.arange(len(yaws)), len(centres))
    size = np.asarray(prior, dtype=np.float64) * cfg.size_scale
    boxes = np.column_stack([centres[c_idx], np.tile(size, (len(c_idx), 1)), yaws[y_idx]])  # (M, 7)
    corner = box_corners(boxes)  # (M, 8, 3)
    dist = np.linalg.norm(corner, axis=2)
    weight = np.exp(-(dist - dist.min(axis=1, keepdims=True)))
    weight /= weight.sum(axis=1, keepdims=True)
    front = np.einsum("mk,mkd->md", weight, corner)
    boxes[:, :3] += boxes[:, :3] - front
    boxes[:, 6] = wrap_angle(boxes[:, 6])
    return boxes, front


def corner_extent_iou(boxes: np.ndarray, box2d: np.ndarray, camera: Camera) -> np.ndarray:
    """Projected IoU as the official ``calc_iou``: each box's 8 corners projected with depths clamped to >= 1e-5,
    pixels clamped to the image, their extent's IoU with the 2D box.

    Args:
        boxes: (M, 7) boxes; box2d: (4,) the 2D box; camera: its camera.

    Returns:
        (M,) IoU.
    """
    m = len(boxes)
    cam = transform_points(box_corners(boxes).reshape(-1, 3), camera.lidar2cam) @ camera.intrinsics.T
    uv = cam[:, :2] / np.maximum(cam[:, 2:3], _MIN_DEPTH)
    uv = np.clip(uv, 0.0, np.array(camera.image_size, dtype=np.float64)).reshape(m, 8, 2)
    extent = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
    return iou_2d_paired(extent, np.asarray(box2d, dtype=np.float64)[None])


def frustum_search(points: np.ndarray, depths: np.ndarray, box2d: np.ndarray, camera: Camera, prior: np.ndarray,
                   cfg: BaselineConfig) -> BaselineResult | str:
    """The official box search for one 2D box (steps 3-7 of the module docstring).

    Args:
        points: (N, 3) every LiDAR point (ground included) projecting into the 2D box, LiDAR frame.
        depths: (N,) their camera depths.
        box2d: (4,) the 2D box; camera: its camera; prior: (3,) class size (l, w, h).

    Returns:
        the best candidate, or why there is none.
    """
    if len(points) == 0:
        return "no LiDAR points in the box"
    points = np.asarray(points, dtype=np.float64)[:, :3]
    near, far = depth_range(depths, cfg)
    cands, front = candidate_lattice(frustum_corners(box2d, near, far, camera, points), prior, cfg)
    cands = cands[np.linalg.norm(front, axis=1) < cfg.max_range]
    if len(cands) == 0:
        return f"every candidate is {cfg.max_range:g} m or more away"
    s_iou = corner_extent_iou(cands, box2d, camera)
    keep = s_iou > cfg.min_iou
    if not keep.any():
        return f"no candidate with projected IoU > {cfg.min_iou}"
    cands, s_iou = cands[keep], s_iou[keep]
    inside = points_in_boxes(points, cands).sum(axis=0)
    s_pts = inside / (inside.max() + 1e-8)
    score = s_pts + s_iou
    k = int(np.argmax(score))  # first of equal scores: nearest centre, then smallest yaw
    return BaselineResult(cands[k], float(s_pts[k]), float(s_iou[k]), float(score[k]), int(len(cands)),
                          int(inside[k]), (near, far))


def ray_search(points: np.ndarray, depths: np.ndarray, box2d: np.ndarray, camera: Camera,
               prior: np.ndarray, cfg: BaselineConfig) -> BaselineResult | None:
    """``baseline-ray``: the box search along the ray through the 2D box centre, for one 2D box.

    Args:
        points: (N, 3) non-ground LiDAR points projecting into the 2D box.
        depths: (N,) their camera depths.
        box2d: (4,) the 2D box; camera: its camera; prior: (3,) class size (l, w, h).

    Returns:
        the best candidate, or None without points or when every candidate overlaps the box too little.
    """
    if len(points) == 0:
        return None
    lo, hi = np.clip(np.quantile(depths, cfg.depth_quantiles), *cfg.depth_clamp)
    ray_depths = np.linspace(lo, hi, cfg.num_centres)
    pixel = np.array([(box2d[0] + box2d[2]) / 2, (box2d[1] + box2d[3]) / 2, 1.0])
    ray_cam = np.linalg.solve(camera.intrinsics, pixel)  # z = 1
    on_ray = transform_points(ray_cam[None] * ray_depths[:, None], camera.cam2lidar)  # (C, 3)
    heading = on_ray[:, :2] - camera.center[None, :2]
    heading /= np.linalg.norm(heading, axis=1, keepdims=True) + 1e-12
    yaws = np.arange(cfg.num_yaws) * (np.pi / cfg.num_yaws)
    c_idx, y_idx = np.repeat(np.arange(len(on_ray)), len(yaws)), np.tile(np.arange(len(yaws)), len(on_ray))
    yaw, h = yaws[y_idx], heading[c_idx]
    along_l = np.abs(h[:, 0] * np.cos(yaw) + h[:, 1] * np.sin(yaw))
    along_w = np.abs(-h[:, 0] * np.sin(yaw) + h[:, 1] * np.cos(yaw))
    with np.errstate(divide="ignore"):
        shift = np.minimum(prior[0] / 2 / along_l, prior[1] / 2 / along_w)  # centre-to-face along the ray
    centres = on_ray[c_idx].copy()
    centres[:, :2] += h * shift[:, None]
    cands = np.column_stack([centres, np.tile(prior, (len(yaw), 1)), yaw])
    s_iou = camera.projected_iou(cands, box2d)
    keep = s_iou >= cfg.min_iou
    if not keep.any():
        return None
    s_pts = points_in_boxes(points, cands[keep]).mean(axis=0)
    score = s_pts + s_iou[keep]
    k = int(np.argmax(score))
    return BaselineResult(cands[keep][k], float(s_pts[k]), float(s_iou[keep][k]), float(score[k]), int(keep.sum()))
