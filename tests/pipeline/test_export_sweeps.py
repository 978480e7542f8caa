"""Info exports reload with their previous sweeps through this project's own info loader: the points it merges from
the v2 ``lidar_sweeps`` (mmdetection3d) and the padded ``sweeps`` (OpenPCDet) equal the source world's."""
from __future__ import annotations

import pickle

import numpy as np
import pytest

from hqov3d.classes import BASE_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.io import load_pickle_safely
from hqov3d.errors import DataError
from hqov3d.pipeline.export import ExportConfig, run_export
from hqov3d.pipeline.propose import ProposeConfig, run_propose

TOL = {"rtol": 2.5e-7, "atol": 2e-6}  # float32 rounding of the same float64 transforms


@pytest.fixture(scope="module")
def exports(synth_world, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep_exports")
    run_propose(DatasetSpec(str(synth_world)), ProposeConfig(), tmp / "run", progress=False)
    for fmt in ("mmdet3d", "openpcdet"):
        run_export(tmp / "run", DatasetSpec(str(synth_world)), tmp / f"{fmt}.pkl",
                   ExportConfig(to=fmt, base_classes=BASE_CLASSES), progress=False)
    return synth_world, tmp


@pytest.mark.parametrize("fmt", ["mmdet3d", "openpcdet"])
@pytest.mark.parametrize("sweeps", [2, 3])
def test_exported_sweeps_merge_the_source_points(exports, fmt, sweeps):
    world, tmp = exports
    source = DatasetSpec(str(world), sweeps=sweeps).open()
    again = DatasetSpec(str(tmp / f"{fmt}.pkl"), sweeps=sweeps, data_root=str(world)).open()
    assert again.layout == ("v2" if fmt == "mmdet3d" else "openpcdet")
    assert again.frame_ids() == source.frame_ids() and len(source.frame_ids()) == 6
    for fid in again.frame_ids():
        got, want = again.load_frame(fid), source.load_frame(fid)
        assert got.point_channels == want.point_channels and got.point_channels[-1] == "time_lag"
        assert got.points.shape == want.points.shape
        assert len(np.unique(got.points[:, -1])) == sweeps  # the keyframe and sweeps - 1 real sweeps
        np.testing.assert_allclose(got.points, want.points, **TOL, err_msg=f"{fmt} frame {fid}")


def test_openpcdet_export_lists_padded_sweeps(exports):
    _, tmp = exports
    infos = load_pickle_safely(tmp / "openpcdet.pkl")
    assert all(len(i["sweeps"]) == 9 for i in infos)
    assert all(len({s["sample_data_token"] for s in i["sweeps"][:2]}) == 2 for i in infos)  # the real ones first


def _broken(exports, fmt: str, change) -> tuple[DatasetSpec, str]:
    """The export with ``change(sweep)`` applied to the first sweep of the first frame, and that frame."""
    world, tmp = exports
    raw = load_pickle_safely(tmp / f"{fmt}.pkl")
    entries = raw["data_list"] if fmt == "mmdet3d" else raw
    change(entries[0]["lidar_sweeps" if fmt == "mmdet3d" else "sweeps"][0])
    path = tmp / f"broken_{fmt}.pkl"
    path.write_bytes(pickle.dumps(raw))
    return DatasetSpec(str(path), sweeps=3, data_root=str(world)), entries[0]["token"]


@pytest.mark.parametrize("fmt, field", [
    ("mmdet3d", "lidar2sensor"), ("mmdet3d", "lidar_path"), ("mmdet3d", "timestamp"),
    ("openpcdet", "lidar_path"), ("openpcdet", "transform_matrix"), ("openpcdet", "time_lag")])
def test_a_sweep_without_a_field_names_file_and_frame(exports, fmt, field):
    def drop(sweep):
        (sweep["lidar_points"] if field in ("lidar2sensor", "lidar_path") and fmt == "mmdet3d" else sweep).pop(field)

    spec, fid = _broken(exports, fmt, drop)
    with pytest.raises(DataError, match=f"sweep 0 .*'{field}'") as err:
        spec.open().load_frame(fid)
    assert err.value.path == spec.path and err.value.frame == fid


def test_a_malformed_sweep_transform_is_a_data_error(exports):
    spec, fid = _broken(exports, "mmdet3d", lambda s: s["lidar_points"].update(lidar2sensor=[[1.0, 0.0]]))
    with pytest.raises(DataError, match="malformed.*4x4"):
        spec.open().load_frame(fid)


def test_sweeps_requested_from_an_info_file_without_any(nuscenes_demo_info):
    with pytest.raises(DataError, match="records none"):
        DatasetSpec(str(nuscenes_demo_info), sweeps=3).open().load_frame("ca9a282c9e77460f8360f564131a8af5")
