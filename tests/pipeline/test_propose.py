"""``propose`` end to end: quality against the baseline, outputs users read, resumption, workers, bad input."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from hqov3d.classes import NUSCENES_CLASSES
from hqov3d.data import DatasetSpec, open_dataset
from hqov3d.data.run_summary import read_run_summary
from hqov3d.errors import DataError
from hqov3d.evaluation import QualityAccumulator
from hqov3d.pipeline.propose import ProposeConfig, propose_frame, run_propose
from hqov3d.pipeline.runner import RunOptions
from hqov3d.seeker import SeekerConfig, detections_for_frame, make_mask_source, make_seeker

ALL = tuple(NUSCENES_CLASSES)


def _quality(path, classes, method, limit=None, masks="box"):
    ds = open_dataset(path)
    cfg = ProposeConfig(classes=classes, method=method, seeker=SeekerConfig(masks=masks))
    seeker, mask_source = make_seeker(cfg.seeker), make_mask_source(cfg.seeker, ds.root)
    acc = QualityAccumulator()
    for fid in ds.frame_ids()[:limit]:
        frame = ds.load_frame(fid)
        dets = detections_for_frame(seeker, mask_source, frame, {c: c for c in classes})
        props = propose_frame(frame, dets, cfg).proposals
        keep = np.isin(frame.gt_names, classes) & (frame.gt_num_points > 0)
        acc.add(np.array([p.box for p in props]), [p.name for p in props], frame.gt_boxes[keep],
                list(np.array(frame.gt_names)[keep]))
    return acc.summary()["all"]


@pytest.mark.slow
def test_imcv_beats_the_baseline_on_the_synthetic_world(synth_world):
    imcv, base = _quality(synth_world, ALL, "imcv"), _quality(synth_world, ALL, "baseline")
    assert imcv["recall_bev@0.5"] > base["recall_bev@0.5"], (imcv, base)
    assert imcv["recall_3d@0.5"] > base["recall_3d@0.5"]
    assert imcv["mean_bev_iou"] > base["mean_bev_iou"]


def test_imcv_beats_the_baseline_on_the_real_nuscenes_frame(nuscenes_demo_info):
    imcv, base = _quality(nuscenes_demo_info, ALL, "imcv"), _quality(nuscenes_demo_info, ALL, "baseline")
    assert imcv["gt"] == base["gt"] == 65
    assert imcv["recall_bev@0.25"] > base["recall_bev@0.25"] and imcv["recall_bev@0.5"] > base["recall_bev@0.5"]


def test_oracle_masks_run_on_the_synthetic_world(synth_world):
    res = _quality(synth_world, ("car", "pedestrian"), "imcv", limit=2, masks="oracle")
    assert res["pred"] > 0 and res["mean_bev_iou"] > 0.3


def test_cli_outputs_nuscenes_results_and_provenance(nuscenes_demo_info, tmp_path):
    from nuscenes.eval.common.loaders import load_prediction
    from nuscenes.eval.detection.data_classes import DetectionBox
    from typer.testing import CliRunner

    from hqov3d.cli import app

    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["propose", str(nuscenes_demo_info), "--out", str(out), "--method", "imcv"])
    assert res.exit_code == 0, res.output
    boxes, meta = load_prediction(str(out / "results_nusc.json"), 500, DetectionBox)
    token = "ca9a282c9e77460f8360f564131a8af5"
    assert boxes.sample_tokens == [token] and meta["hqov3d_method"] == "imcv"
    assert {b.detection_name for b in boxes[token]} <= {"truck", "bus", "motorcycle", "traffic_cone"}
    rec = json.loads((out / "frames" / f"{token}.json").read_text())
    assert rec["status"] == "ok" and rec["proposals"]
    prov = rec["proposals"][0]["provenance"]
    for key in ("camera", "box2d", "score_2d", "s_geo", "s_iou", "s_pts", "s_total"):
        assert key in prov
    summary = read_run_summary(out)
    assert summary.proposals == len(boxes[token]) and summary.failed == {}
    assert {"ground", "localizer", "selector", "seeker", "total"} <= set(summary.mean_ms_per_frame)


def _records(out):
    return {p.name: {k: v for k, v in json.loads(p.read_text()).items() if k != "timings_ms"}
            for p in sorted((out / "frames").glob("*.json"))}


@pytest.mark.slow
def test_resume_workers_and_determinism(synth_world, tmp_path):
    spec = DatasetSpec(str(synth_world))
    cfg = ProposeConfig(classes=("car", "pedestrian", "truck"))
    one, two = tmp_path / "one", tmp_path / "two"
    first = run_propose(spec, cfg, one, progress=False, run=RunOptions(workers=1))
    assert first.processed == 6
    run_propose(spec, cfg, two, progress=False, run=RunOptions(workers=2))
    assert _records(one) == _records(two)
    assert (one / "results_nusc.json").read_bytes() == (two / "results_nusc.json").read_bytes()
    again = run_propose(spec, cfg, one, progress=False, run=RunOptions(workers=1))
    assert again.processed == 0
    victim = sorted((one / "frames").glob("*.json"))[3]
    victim.unlink()
    resumed = run_propose(spec, cfg, one, progress=False, run=RunOptions(workers=1))
    assert resumed.processed == 1 and _records(one) == _records(two)
    assert not list((one / "frames").glob(".hqov3d-*.tmp"))
    with pytest.raises(DataError, match="another configuration"):  # never mistaken for finished work, nor mixed
        run_propose(spec, ProposeConfig(classes=("car",)), one, RunOptions(workers=1), progress=False)
    other = run_propose(spec, ProposeConfig(classes=("car",)), one, RunOptions(workers=1), progress=False,
                        overwrite=True)
    assert other.processed == 6


def test_kitti_label_output(kitti_root, tmp_path):
    from hqov3d.data.kitti import parse_kitti_labels
    from hqov3d.geometry.box_conversions import boxes_from_kitti

    spec = DatasetSpec(str(kitti_root.parent))
    cfg = ProposeConfig(classes=("Car", "Pedestrian", "Cyclist", "Truck"))
    run_propose(spec, cfg, tmp_path, progress=False)
    ds = open_dataset(kitti_root.parent)
    assert len(ds.frame_ids()) == 6
    for fid in ds.frame_ids():
        rec = json.loads((tmp_path / "frames" / f"{fid}.json").read_text())
        lab = parse_kitti_labels(tmp_path / "kitti" / f"{fid}.txt", fid)
        assert lab["names"] == [p["name"] for p in rec["proposals"]]
        assert np.all(np.isfinite(lab["score"]))
        back = boxes_from_kitti(lab["hwl_xyz_ry"], ds.load_frame(fid).meta["rect_from_lidar"])
        np.testing.assert_allclose(back[:, :6], np.array([p["box"] for p in rec["proposals"]]).reshape(-1, 7)[:, :6],
                                   atol=0.02)
    assert not (tmp_path / "results_nusc.json").exists()  # KITTI frames have no global pose


def test_unknown_class_and_extra_prior():
    with pytest.raises(ValueError, match=r"no size prior for class 'Gizmo': add one with --set 'priors.Gizmo="):
        ProposeConfig(classes=("Gizmo",)).prior("Gizmo")  # run_propose asks before any work
    cfg = ProposeConfig(classes=("Gizmo", "Car", "truck"), priors={"Gizmo": (1.5, 1.5, 1.5)})
    np.testing.assert_allclose(cfg.prior("Gizmo"), [1.5, 1.5, 1.5])
    np.testing.assert_allclose(cfg.prior("Car"), [3.90, 1.62, 1.50])  # KITTI's own (measured on the shared boxes)
    np.testing.assert_allclose(cfg.prior("truck"), [6.93, 2.51, 2.84])  # the paper's
    np.testing.assert_allclose(cfg.prior("car", ("Car",)), [3.90, 1.62, 1.50])  # a native member's prior first


def test_bad_frame_is_recorded_and_the_run_goes_on(nuscenes_demo_info, tmp_path):
    import pickle

    from hqov3d.data.io import load_pickle_safely

    info = load_pickle_safely(nuscenes_demo_info)
    good = info["data_list"][0]
    bad = dict(good, token="b" * 32, lidar_points=dict(good["lidar_points"], lidar_path="cut.pcd.bin"))
    info["data_list"].append(bad)
    root = tmp_path / "data"
    shutil.copytree(nuscenes_demo_info.parent / "samples" / "LIDAR_TOP", root / "samples" / "LIDAR_TOP")
    (root / "samples" / "LIDAR_TOP" / "cut.pcd.bin").write_bytes(b"\0" * 30)
    for cam in good["images"]:
        (root / "samples" / cam).mkdir(parents=True)
        shutil.copy(nuscenes_demo_info.parent / "samples" / cam / good["images"][cam]["img_path"],
                    root / "samples" / cam)
    (root / "infos.pkl").write_bytes(pickle.dumps(info))
    summary = run_propose(DatasetSpec(str(root / "infos.pkl")), ProposeConfig(), tmp_path / "out", progress=False)
    assert list(summary.failed) == ["b" * 32] and "truncated point file" in summary.failed["b" * 32]
    results = json.loads((tmp_path / "out" / "results_nusc.json").read_text())["results"]
    assert set(results) == {good["token"], "b" * 32} and results["b" * 32] == []


def test_empty_detections_file(nuscenes_demo_info, tmp_path):
    (tmp_path / "none.jsonl").write_text("")
    cfg = ProposeConfig(seeker=SeekerConfig(seeker="file", detections=str(tmp_path / "none.jsonl")))
    summary = run_propose(DatasetSpec(str(nuscenes_demo_info)), cfg, tmp_path / "out", progress=False)
    assert summary.proposals == 0 and summary.failed == {}
    results = json.loads((tmp_path / "out" / "results_nusc.json").read_text())["results"]
    assert results == {"ca9a282c9e77460f8360f564131a8af5": []}


@pytest.mark.slow
def test_show_overlays_a_propose_output(synth_world, tmp_path):
    from typer.testing import CliRunner

    from hqov3d.cli import app
    from hqov3d.viz import load_predictions

    out = tmp_path / "props"
    run_propose(DatasetSpec(str(synth_world)), ProposeConfig(classes=("car",)), out, RunOptions(limit=1),
                progress=False)
    frame_id = open_dataset(synth_world).frame_ids()[0]
    boxes, names = load_predictions(out, frame_id)
    assert len(boxes) > 0 and set(names) == {"car"}
    res = CliRunner().invoke(app, ["show", str(synth_world), "--frame", "0", "--predictions", str(out),
                                   "--out", str(tmp_path / "pics")])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "pics").glob("*.png"))) == 7


def test_detections_without_points_are_skipped_with_a_reason(nuscenes_demo_info, tmp_path):
    token = "ca9a282c9e77460f8360f564131a8af5"
    sky = {"frame": token, "camera": "CAM_FRONT", "box": [700, 5, 760, 40], "score": 0.9, "label": "bus"}
    (tmp_path / "d.jsonl").write_text(json.dumps(sky) + "\n")
    for method, reason in (("imcv", "no LiDAR points in the mask"), ("baseline", "no LiDAR points in the box")):
        cfg = ProposeConfig(method=method, seeker=SeekerConfig(seeker="file", detections=str(tmp_path / "d.jsonl")))
        run_propose(DatasetSpec(str(nuscenes_demo_info)), cfg, tmp_path / method, progress=False)
        rec = json.loads((tmp_path / method / "frames" / f"{token}.json").read_text())
        assert rec["proposals"] == [] and [s["reason"] for s in rec["skipped"]] == [reason]



def test_a_fit_that_fails_the_projected_iou_test_keeps_the_lattice_box(synth_world, monkeypatch):
    """The continuous fit may trade projected IoU for coverage; where that takes a box below the selector's min_iou
    that the lattice's box passes, the detection keeps the lattice's box (and says so) instead of being dropped."""
    import dataclasses

    import hqov3d.pipeline.generators.imcv as imcv

    ds = open_dataset(synth_world)
    frame = ds.load_frame(ds.frame_ids()[0])
    cfg = ProposeConfig(classes=("car",))
    dets = detections_for_frame(make_seeker(cfg.seeker), make_mask_source(cfg.seeker, ds.root), frame, {"car": "car"})
    lattice = propose_frame(frame, dets, dataclasses.replace(
        cfg, selector=dataclasses.replace(cfg.selector, refine=False))).proposals
    real = imcv.refine_selections

    def worse(problems, selections, ground, selector_cfg):
        return [dataclasses.replace(s, s_iou=0.0) for s in real(problems, selections, ground, selector_cfg)]

    monkeypatch.setattr(imcv, "refine_selections", worse)
    kept = propose_frame(frame, dets, cfg).proposals
    assert len(kept) == len(lattice) > 0
    single = [p for p in kept if p.evidence.views == 1]
    assert single and all(p.evidence.fit_rejected for p in single)
    np.testing.assert_allclose(sorted(p.box[0] for p in single),
                               sorted(p.box[0] for p in lattice if p.evidence.views == 1))
