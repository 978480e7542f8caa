"""The real KITTI frames: calibration, labels and the LiDAR crop."""
from __future__ import annotations

import numpy as np

from hqov3d.data import open_dataset
from hqov3d.data.kitti import parse_kitti_labels
from hqov3d.geometry.box_conversions import boxes_to_kitti
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.geometry.iou import iou_2d_paired


def test_projected_3d_labels_overlap_their_2d_boxes(kitti_root):
    ds = open_dataset(kitti_root.parent)
    assert ds.frame_ids() == ["000000", "000001", "000002", "000003", "000004", "000005"]
    ious, names = [], []
    for fid in ds.frame_ids():
        frame = ds.load_frame(fid)
        boxes2d, visible = frame.camera("image_2").project_boxes(frame.gt_boxes)
        assert visible.all()
        ious += iou_2d_paired(boxes2d, frame.meta["label_bbox2d"]).tolist()
        names += frame.gt_names
    assert sorted(names) == sorted(["Car"] * 5 + ["Pedestrian"] * 2 + ["Cyclist", "Truck", "Misc"])
    assert np.mean(ious) >= 0.8, ious


def test_labels_round_trip_and_alpha(kitti_root):
    ds = open_dataset(kitti_root)
    assert len(ds.frame_ids()) == 6
    for fid in ds.frame_ids():
        frame = ds.load_frame(fid)
        lab = parse_kitti_labels(kitti_root / "label_2" / f"{fid}.txt", fid)
        back = boxes_to_kitti(frame.gt_boxes, frame.meta["rect_from_lidar"])
        np.testing.assert_allclose(back[:, :6], lab["hwl_xyz_ry"][:, :6], atol=1e-6)
        np.testing.assert_allclose(np.cos(back[:, 6] - lab["hwl_xyz_ry"][:, 6]), 1.0, atol=1e-6)
        # KITTI's alpha (rounded to 0.01 in the files) follows from location and rotation_y.
        np.testing.assert_allclose(np.cos(back[:, 7] - lab["alpha"]), 1.0, atol=2e-3)


def test_field_of_view_crop_and_points_on_objects(kitti_root):
    full = open_dataset(kitti_root, kitti_fov_only=False)
    crop = open_dataset(kitti_root)
    f_full, f_crop = full.load_frame("000001"), crop.load_frame("000001")
    assert len(f_full.points) > 100_000 and len(f_crop.points) < 0.3 * len(f_full.points)
    assert crop.camera_names() == ["image_2"]
    # Every labelled car of this frame carries LiDAR points, and the crop keeps all of them.
    counts = count_points_in_boxes(f_crop.xyz, f_crop.gt_boxes)
    assert np.array_equal(counts, count_points_in_boxes(f_full.xyz, f_full.gt_boxes))
    assert (counts[np.array(f_crop.gt_names) == "Car"] >= 5).all()  # the car of this frame is 58 m away
