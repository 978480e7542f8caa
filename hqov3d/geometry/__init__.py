"""Geometry core: the box convention, projection, IoU and rigid transforms (pure numpy, no I/O)."""
from hqov3d.geometry.box_conversions import boxes_from_kitti, boxes_from_nuscenes, boxes_to_kitti, boxes_to_nuscenes
from hqov3d.geometry.boxes import (
    BOX_DIM,
    BOX_EDGES,
    BOX_FACES,
    as_boxes,
    bev_corners,
    box_corners,
    count_points_in_boxes,
    points_in_boxes,
    transform_boxes,
    wrap_angle,
)
from hqov3d.geometry.iou import bev_iou, bev_iou_paired, iou_2d, iou_2d_paired, iou_3d, iou_3d_paired
from hqov3d.geometry.projection import NEAR_PLANE, ProjectedPoints, project_boxes, project_points, transform_points
from hqov3d.geometry.transforms import check_intrinsics, check_rigid, invert_rigid, pose_matrix

__all__ = [
    "BOX_DIM", "BOX_EDGES", "BOX_FACES", "NEAR_PLANE", "ProjectedPoints", "as_boxes", "bev_corners", "bev_iou",
    "bev_iou_paired", "box_corners", "boxes_from_kitti", "boxes_from_nuscenes", "boxes_to_kitti", "boxes_to_nuscenes",
    "check_intrinsics", "check_rigid", "count_points_in_boxes", "invert_rigid", "iou_2d", "iou_2d_paired", "iou_3d",
    "iou_3d_paired", "points_in_boxes", "pose_matrix", "project_boxes", "project_points", "transform_boxes",
    "transform_points", "wrap_angle",
]
