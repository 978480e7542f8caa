"""v2 info files of datasets whose bbox_3d is not a LiDAR-frame box are refused, not read as LiDAR boxes."""
from __future__ import annotations

import pickle

import pytest

from hqov3d.data import open_dataset
from hqov3d.data.io import load_pickle_safely
from hqov3d.errors import DataError


def _v2(tmp_path, nuscenes_demo_info, change):
    raw = load_pickle_safely(nuscenes_demo_info)
    change(raw)
    path = tmp_path / "infos.pkl"
    path.write_bytes(pickle.dumps(raw))
    return path


@pytest.mark.parametrize("dataset", ["kitti", "waymo", "s3dis"])
def test_v2_infos_of_camera_frame_datasets_are_refused(tmp_path, nuscenes_demo_info, dataset):
    path = _v2(tmp_path, nuscenes_demo_info, lambda raw: raw["metainfo"].update(dataset=dataset))
    with pytest.raises(DataError, match=f"dataset '{dataset}'.*nuscenes, lyft") as err:
        open_dataset(path, data_root=nuscenes_demo_info.parent)
    assert err.value.path == str(path)


def test_v2_infos_without_a_dataset_name_but_kitti_calibration_are_refused(tmp_path, nuscenes_demo_info):
    def kitti_like(raw):
        del raw["metainfo"]["dataset"]
        raw["data_list"][0]["lidar_points"]["Tr_velo_to_cam"] = [[1.0, 0, 0, 0]] * 4

    with pytest.raises(DataError, match="kitti-like"):
        open_dataset(_v2(tmp_path, nuscenes_demo_info, kitti_like), data_root=nuscenes_demo_info.parent)


@pytest.mark.parametrize("dataset", ["nuscenes", "NuScenes", "lyft", None])
def test_nuscenes_like_v2_infos_load(tmp_path, nuscenes_demo_info, dataset):
    def name(raw):
        if dataset is None:
            del raw["metainfo"]["dataset"]
        else:
            raw["metainfo"]["dataset"] = dataset

    ds = open_dataset(_v2(tmp_path, nuscenes_demo_info, name), data_root=nuscenes_demo_info.parent)
    assert ds.layout == "v2" and len(ds.annotations(ds.frame_ids()[0]).boxes) == 69
