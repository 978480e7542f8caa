"""Exports of a v2 info source (the real demo frame): velocities follow their own boxes when a bad box is dropped,
pseudo-labels get per-camera items of their own, and an existing file is replaced only when it is ours."""
from __future__ import annotations

import pickle

import numpy as np
import pytest

from hqov3d.classes import BASE_CLASSES, NOVEL_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.io import load_pickle_safely
from hqov3d.errors import DataError
from hqov3d.pipeline.export import ExportConfig, run_export
from hqov3d.pipeline.propose import ProposeConfig, run_propose

FID = "ca9a282c9e77460f8360f564131a8af5"


@pytest.fixture(scope="module")
def source(nuscenes_demo_info, tmp_path_factory):
    """The demo info with a distinct velocity per instance and the second base-class box of zero size, and a
    propose run on it."""
    tmp = tmp_path_factory.mktemp("v2_source")
    raw = load_pickle_safely(nuscenes_demo_info)
    labels = {v: k for k, v in raw["metainfo"]["categories"].items()}
    instances = raw["data_list"][0]["instances"]
    for i, inst in enumerate(instances):
        inst["velocity"] = [1.0 + i, -0.5 * i]
    base_rows = [i for i, inst in enumerate(instances) if labels.get(inst["bbox_label_3d"]) in BASE_CLASSES]
    bad = base_rows[1]
    instances[bad]["bbox_3d"][3:6] = [0.0, 0.0, 0.0]
    info = tmp / "info.pkl"
    info.write_bytes(pickle.dumps(raw))
    spec = DatasetSpec(str(info), data_root=str(nuscenes_demo_info.parent))
    run_propose(spec, ProposeConfig(classes=NOVEL_CLASSES), tmp / "run", progress=False)
    return spec, tmp / "run", raw, [r for r in base_rows if r != bad], bad


def test_velocities_follow_their_boxes_after_a_dropped_box(source, tmp_path):
    spec, run, raw, base_rows, bad = source
    frame = spec.open().load_frame(FID)
    assert bad not in frame.meta["ann_indices"] and len(frame.meta["ann_indices"]) == len(raw["data_list"][0][
        "instances"]) - 1
    out = tmp_path / "infos.pkl"
    run_export(run, spec, out, ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES), progress=False)
    entry = load_pickle_safely(out)["data_list"][0]
    gt = [i for i in entry["instances"] if not i["is_pseudo"]]
    pseudo = [i for i in entry["instances"] if i["is_pseudo"]]
    assert len(gt) == len(base_rows) and pseudo
    given = raw["data_list"][0]["instances"]
    for inst, row in zip(gt, base_rows):
        assert inst["velocity"] == given[row]["velocity"]
        np.testing.assert_allclose(inst["bbox_3d"], given[row]["bbox_3d"])
    assert all(i["velocity"] == [0.0, 0.0] for i in pseudo)


def test_pseudo_labels_get_cam_instances_of_their_own(source, tmp_path):
    spec, run, raw, _, _ = source
    out = tmp_path / "infos.pkl"
    run_export(run, spec, out, ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES), progress=False)
    entry = load_pickle_safely(out)["data_list"][0]
    cameras = spec.open().load_frame(FID).cameras
    labels = {v: k for k, v in raw["metainfo"]["categories"].items()}
    pseudo = [i for i in entry["instances"] if i["is_pseudo"]]
    seen = 0
    for name, items in entry["cam_instances"].items():
        cam = cameras[name]
        mine = [c for c in items if c["is_pseudo"]]
        theirs = [c for c in items if not c["is_pseudo"]]
        assert items == theirs + mine  # the file's base-class items first
        assert all(labels[c["bbox_label_3d"]] in BASE_CLASSES and c["score"] == 1.0 for c in theirs)
        centres = np.array([p["bbox_3d"][:3] for p in pseudo])
        in_cam = centres @ cam.lidar2cam[:3, :3].T + cam.lidar2cam[:3, 3]
        for c in mine:  # each is one pseudo-label seen from this camera, centre in front of it
            j = int(np.argmin(np.linalg.norm(in_cam - c["bbox_3d"][:3], axis=1)))
            np.testing.assert_allclose(c["bbox_3d"][:3], in_cam[j], atol=1e-9)
            assert c["depth"] > 0 and c["bbox_label_3d"] == pseudo[j]["bbox_label_3d"]
            assert c["score"] == pseudo[j]["score"] and labels[c["bbox_label_3d"]] in NOVEL_CLASSES
            uvw = cam.intrinsics @ in_cam[j]
            np.testing.assert_allclose(c["center_2d"], uvw[:2] / uvw[2], atol=1e-6)
        seen += len(mine)
    assert seen > 0


@pytest.mark.parametrize("fmt", ["mmdet3d", "openpcdet"])
def test_an_existing_file_is_replaced_only_when_it_is_an_earlier_export(source, tmp_path, fmt):
    spec, run, _, _, _ = source
    out = tmp_path / "infos.pkl"
    out.write_bytes(b"someone's own infos")
    for overwrite in (False, True):
        with pytest.raises(DataError, match="not an hqov3d export") as err:
            run_export(run, spec, out, ExportConfig(to=fmt, base_classes=BASE_CLASSES), progress=False,
                       overwrite=overwrite)
        assert err.value.path == str(out) and out.read_bytes() == b"someone's own infos"
    out.unlink()
    run_export(run, spec, out, ExportConfig(to=fmt, base_classes=BASE_CLASSES), progress=False)
    first = out.read_bytes()
    with pytest.raises(DataError, match="--overwrite"):
        run_export(run, spec, out, ExportConfig(to=fmt, base_classes=BASE_CLASSES), progress=False)
    run_export(run, spec, out, ExportConfig(to=fmt, base_classes=BASE_CLASSES, score_threshold=0.5), progress=False,
               overwrite=True)
    assert out.read_bytes() != first  # replaced: another threshold
    summary = out.with_name(out.name + ".summary.json")
    summary.unlink()  # an mmdet3d export still says it is ours in its metainfo; an OpenPCDet one cannot
    if fmt == "mmdet3d":
        run_export(run, spec, out, ExportConfig(to=fmt, base_classes=BASE_CLASSES), progress=False, overwrite=True)
    else:
        with pytest.raises(DataError, match="not an hqov3d export"):
            run_export(run, spec, out, ExportConfig(to=fmt, base_classes=BASE_CLASSES), progress=False, overwrite=True)
    folder = tmp_path / "folder.pkl"
    folder.mkdir()
    with pytest.raises(DataError, match="not a file"):
        run_export(run, spec, folder, ExportConfig(to=fmt, base_classes=BASE_CLASSES), progress=False, overwrite=True)
