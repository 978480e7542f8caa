"""The real nuScenes keyframe (mmdet3d v2 info) and the real mini-val infos (legacy layout)."""
from __future__ import annotations

import numpy as np

from hqov3d.data import open_dataset
from hqov3d.data.mmdet3d import detect_legacy_convention
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.geometry.iou import iou_2d


def test_points_in_gt_boxes_match_num_lidar_pts(nuscenes_demo_info):
    ds = open_dataset(nuscenes_demo_info)
    frame = ds.load_frame(ds.frame_ids()[0])
    assert frame.points.shape == (34688, 5)
    assert frame.point_channels == ("x", "y", "z", "intensity", "ring")
    assert len(frame.gt_boxes) == 69
    counts = count_points_in_boxes(frame.xyz, frame.gt_boxes)
    matches = int((counts == frame.gt_num_points).sum())
    assert matches >= 60, f"only {matches} of 69 boxes hold their recorded num_lidar_pts"


def test_demo_frame_cameras_reproduce_mmdet3d_2d_boxes(nuscenes_demo_info):
    ds = open_dataset(nuscenes_demo_info)
    frame = ds.load_frame(ds.frame_ids()[0])
    assert list(frame.cameras) == ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
                                   "CAM_BACK_RIGHT"]
    assert all(c.image_size == (1600, 900) and c.image_path.is_file() for c in frame.cameras.values())
    best = []
    for name, instances in ds.info_entry(frame.frame_id)["cam_instances"].items():
        boxes2d, visible = frame.cameras[name].project_boxes(frame.gt_boxes)
        ref = np.array([i["bbox"] for i in instances]).reshape(-1, 4)
        if len(ref):
            best += iou_2d(ref, boxes2d[visible]).max(axis=1).tolist()
    # mmdet3d's own 2D boxes of the same annotations agree with our projections.
    assert len(best) == 84 and np.mean(best) > 0.9 and np.min(best) > 0.85
    assert frame.lidar2global is not None and np.allclose(frame.lidar2global[3], [0, 0, 0, 1])


def test_demo_camera_image_loads(nuscenes_demo_info):
    frame = open_dataset(nuscenes_demo_info).load_frame("ca9a282c9e77460f8360f564131a8af5")
    img = frame.camera("CAM_FRONT").load_image()
    assert img.shape == (900, 1600, 3) and img.dtype == np.uint8


def test_legacy_mini_val_infos(mini_infos):
    ds = open_dataset(mini_infos / "nuscenes_infos_val.pkl")
    assert ds.layout == "legacy" and ds.convention == "mmdet3d-v0"
    summary = ds.summary()
    assert summary.frames == 81 and summary.boxes == 4514
    assert summary.frames_with_points == 0  # the shared copy holds annotations only
    ann = ds.annotations(ds.frame_ids()[0])
    # mmdet3d < 1.0 stores (w, l, h): a pedestrian is ~0.6 wide, cars come out longer than wide.
    cars = ann.boxes[np.array(ann.names) == "car"]
    assert np.all(cars[:, 3] > cars[:, 4])


def test_legacy_convention_detected_from_velocities(mini_infos):
    from hqov3d.data.io import load_pickle_safely

    infos = load_pickle_safely(mini_infos / "nuscenes_infos_val.pkl")["infos"]
    assert detect_legacy_convention(infos) == "mmdet3d-v0"
    for info in infos:  # the same boxes in the mmdet3d 1.0 layout must be recognised as such
        raw = info["gt_boxes"].copy()
        info["gt_boxes"] = raw.copy()
        info["gt_boxes"][:, 3], info["gt_boxes"][:, 4] = raw[:, 4], raw[:, 3]
        info["gt_boxes"][:, 6] = -raw[:, 6] - np.pi / 2
    assert detect_legacy_convention(infos) == "lwh"
