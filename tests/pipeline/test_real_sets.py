"""The new real sets through the commands a user runs: propose, evaluate, export, train-denoiser and refine on
Argoverse and KITTI tracking, LiDAR-only KITTI frames, one class vocabulary, missing-scan reporting."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from hqov3d.cli import app
from hqov3d.data import DatasetSpec, open_dataset
from hqov3d.data.run_summary import read_run_summary
from hqov3d.evaluation.quality import evaluate_output
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from tests.support.denoiser import small_denoiser_config
from tests.support.shared import DATA, need

runner = CliRunner()
ARGO = DATA / "argoverse1" / "sample_log"
TRACKING = DATA / "kitti_tracking"
LIDAR_ONLY = DATA / "kitti_lidar_only"
KITTI = DATA / "kitti"


def _cli(*args: str) -> subprocess.CompletedProcess:
    """The installed entry point as a user runs it (one-line errors, exit codes)."""
    return subprocess.run([sys.executable, "-m", "hqov3d.cli", *args], capture_output=True, text=True,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})


@pytest.fixture(scope="module")
def argo_runs(tmp_path_factory):
    need(ARGO)
    out = tmp_path_factory.mktemp("argo")
    classes = ("LARGE_VEHICLE", "ON_ROAD_OBSTACLE", "VEHICLE")
    res = runner.invoke(app, ["propose", str(ARGO), "--seeker", "gt2d", "--classes", ",".join(classes),
                              "--out", str(out / "imcv")])
    assert res.exit_code == 0, res.output
    run_propose(DatasetSpec(str(ARGO)), ProposeConfig(classes=classes, method="baseline"), out / "baseline",
                progress=False)
    return out, classes


@pytest.mark.slow
def test_argoverse_propose_writes_every_sweep_and_beats_the_baseline(argo_runs):
    out, classes = argo_runs
    ds = open_dataset(ARGO)
    assert sorted(p.stem for p in (out / "imcv" / "frames").glob("*.json")) == ds.frame_ids()
    assert len(ds.frame_ids()) == 20 and all(f.isdigit() for f in ds.frame_ids())
    labels = sorted((out / "imcv" / "argoverse" / "sample_log" / "per_sweep_annotations_amodal").glob("*.json"))
    assert [p.stem.split("_")[-1] for p in labels] == ds.frame_ids()
    rec = json.loads((out / "imcv" / "frames" / f"{ds.frame_ids()[0]}.json").read_text())
    argo = json.loads(labels[0].read_text())
    assert [b["label_class"] for b in argo] == [p["name"] for p in rec["proposals"]]
    assert {p["name"] for p in rec["proposals"]} <= set(classes)
    results = json.loads((out / "imcv" / "results_nusc.json").read_text())["results"]
    assert sorted(results) == ds.frame_ids()
    q = {m: evaluate_output(ds, out / m, classes)["all"] for m in ("baseline", "imcv")}
    assert q["imcv"]["gt"] == q["baseline"]["gt"] > 100
    assert q["imcv"]["mean_gt_bev_iou"] > q["baseline"]["mean_gt_bev_iou"] + 0.05, q


@pytest.mark.slow
def test_argoverse_evaluate_and_kitti_export_round_trip(argo_runs, tmp_path):
    out, classes = argo_runs
    res = runner.invoke(app, ["evaluate", str(out / "imcv"), "--data", str(ARGO), "--out", str(tmp_path / "ev")])
    assert res.exit_code == 0, res.output
    report = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert list(report["detection"]["classes"]) == list(classes)  # named as typed, scored in devkit slots
    assert report["subsets"]["novel"] == ["LARGE_VEHICLE", "ON_ROAD_OBSTACLE"]
    assert report["subsets"]["base"] == ["VEHICLE"]
    res = runner.invoke(app, ["export", str(out / "imcv"), "--data", str(ARGO), "--to", "kitti",
                              "--base-classes", "VEHICLE", "--score-threshold", "0", "--out", str(tmp_path / "kt")])
    assert res.exit_code == 0, res.output
    back = open_dataset(tmp_path / "kt", kitti_fov_only=False)
    src = open_dataset(ARGO)
    fid = src.frame_ids()[3]
    frame, exported = src.load_frame(fid), back.load_frame(fid)
    assert len(exported.points) == len(frame.points)
    np.testing.assert_allclose(exported.xyz, frame.xyz, atol=1e-5)
    rec = json.loads((out / "imcv" / "frames" / f"{fid}.json").read_text())
    base = frame.gt_boxes[np.array(frame.gt_names) == "VEHICLE"]
    want = np.concatenate([base, np.array([p["box"] for p in rec["proposals"] if p["name"] != "VEHICLE"])])
    assert len(exported.gt_boxes) == len(want)
    np.testing.assert_allclose(exported.gt_boxes[:, :6], want[:, :6], atol=0.011)
    assert set(exported.gt_names) <= {"VEHICLE", "LARGE_VEHICLE", "ON_ROAD_OBSTACLE"}
    cam = next(iter(exported.cameras.values()))
    np.testing.assert_allclose(cam.lidar2cam, frame.cameras["stereo_front_left"].lidar2cam, atol=1e-6)


@pytest.mark.slow
def test_argoverse_train_denoiser_and_refine(tmp_path):
    need(ARGO)
    base = "VEHICLE,PEDESTRIAN,BICYCLIST"
    res = runner.invoke(app, ["train-denoiser", str(ARGO), "--out", str(tmp_path / "ck"), "--base-classes", base,
                              "--novel-classes", "LARGE_VEHICLE,ON_ROAD_OBSTACLE", "--epochs", "1", "--batch", "4",
                              "--set", "bev.extent=40.0", "--set", "model.channels=8", "--set", "model.d_model=16"])
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "ck" / "checkpoint.json").read_text())
    counts = meta["trained_on"]["box_counts"]
    assert counts and set(counts) <= set(base.split(",")), counts  # base only, native names
    res = runner.invoke(app, ["propose", str(ARGO), "--classes", "LARGE_VEHICLE", "--limit", "3",
                              "--out", str(tmp_path / "p")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["refine", str(tmp_path / "p"), "--data", str(ARGO), "--checkpoint",
                              str(tmp_path / "ck"), "--out", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    recs = [json.loads(p.read_text()) for p in sorted((tmp_path / "r" / "frames").glob("*.json"))]
    assert len(recs) == 3 and all(r["status"] == "ok" for r in recs)


@pytest.mark.slow
def test_kitti_tracking_imcv_beats_the_baseline(tmp_path):
    need(TRACKING)
    spec = DatasetSpec(str(TRACKING))
    ds = spec.open()
    classes = ("Car", "Van", "Cyclist", "Pedestrian")
    q = {}
    for method in ("baseline", "imcv"):
        summary = run_propose(spec, ProposeConfig(classes=classes, method=method), tmp_path / method, progress=False)
        assert not summary.failed and summary.frames == 10
        q[method] = evaluate_output(ds, tmp_path / method, classes)["all"]
    assert q["imcv"]["gt"] == 74
    assert q["imcv"]["mean_gt_bev_iou"] > q["baseline"]["mean_gt_bev_iou"] + 0.05, q
    right = json.loads((tmp_path / "imcv" / "frames" / "0000_000140.json").read_text())
    assert right["proposals"] and {p["provenance"]["camera"] for p in right["proposals"]} == {"image_03"}
    assert (tmp_path / "imcv" / "kitti" / "0000_000140.txt").is_file()


@pytest.mark.slow
def test_class_names_as_typed_on_kitti(tmp_path):
    need(KITTI)
    res = runner.invoke(app, ["propose", str(KITTI), "--classes", "car,PEDESTRIAN", "--out", str(tmp_path / "p")])
    assert res.exit_code == 0, res.output
    summary = read_run_summary(tmp_path / "p")
    assert summary.class_members == {"car": ["Car"], "PEDESTRIAN": ["Pedestrian"]}
    assert summary.proposals > 0
    names = {p["name"] for f in (tmp_path / "p" / "frames").glob("*.json")
             for p in json.loads(f.read_text())["proposals"]}
    assert names == {"car", "PEDESTRIAN"}
    label_types = {line.split()[0] for f in (tmp_path / "p" / "kitti").glob("*.txt")
                   for line in f.read_text().splitlines()}
    assert label_types == {"car", "PEDESTRIAN"}
    res = runner.invoke(app, ["evaluate", str(tmp_path / "p"), "--data", str(KITTI), "--out", str(tmp_path / "e")])
    assert res.exit_code == 0, res.output
    report = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert set(report["detection"]["classes"]) == set(report["quality"]["classes"]) == {"car", "PEDESTRIAN"}
    assert report["quality"]["classes"]["car"]["gt"] == 5  # KITTI's Car boxes, not Van


@pytest.mark.slow
def test_unknown_class_is_one_line_listing_the_dataset_names(tmp_path):
    need(KITTI)
    proc = _cli("propose", str(KITTI), "--classes", "motorcycle", "--out", str(tmp_path / "p"))
    assert proc.returncode == 2
    assert "unknown class 'motorcycle'" in proc.stderr and "Car, Truck, Pedestrian, Cyclist" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "p").exists()


def test_lidar_only_frames_fail_propose_with_the_reason_and_train(tmp_path):
    need(LIDAR_ONLY)
    res = runner.invoke(app, ["info", str(LIDAR_ONLY)])
    assert res.exit_code == 0 and "frames       6" in res.output and "no image_2/" in res.output, res.output
    summary = run_propose(DatasetSpec(str(LIDAR_ONLY)), ProposeConfig(classes=("Car",)), tmp_path / "p",
                          progress=False)
    assert len(summary.failed) == 6
    assert all("no camera image" in reason for reason in summary.failed.values())
    from hqov3d.denoiser.train import train_denoiser

    cfg = small_denoiser_config(base_classes=("Car", "Pedestrian", "Cyclist"), novel_classes=("Van", "Truck"),
                                channels=8, d_model=16, epochs=1)
    train_denoiser(DatasetSpec(str(LIDAR_ONLY)), cfg, tmp_path / "ck", progress=False)
    counts = json.loads((tmp_path / "ck" / "checkpoint.json").read_text())["trained_on"]["box_counts"]
    assert counts.get("Car", 0) > 10 and "Van" not in counts and "Truck" not in counts


def test_missing_scans_are_reported_by_info_and_propose(tmp_path):
    need(TRACKING)
    src = TRACKING / "training"
    dst = tmp_path / "tracking" / "training"
    for path in src.rglob("*"):
        if path.is_file() and path.name != "000004.bin":
            (dst / path.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
            os.symlink(path, dst / path.relative_to(src))
    res = runner.invoke(app, ["info", str(dst.parent)])
    assert res.exit_code == 0 and "frames       9" in res.output and "0000_000004" in res.output, res.output
    summary = run_propose(DatasetSpec(str(dst.parent)), ProposeConfig(classes=("Car", "Van")), tmp_path / "p",
                          progress=False)
    assert summary.frames == 9 and list(summary.missing_frames) == ["0000_000004"]


@pytest.mark.slow
def test_train_denoiser_mixes_datasets_and_stays_base_only(tmp_path):
    need(ARGO), need(KITTI), need(LIDAR_ONLY)
    args = ["train-denoiser", str(KITTI), str(LIDAR_ONLY), str(ARGO), "--out", str(tmp_path / "ck"), "--epochs", "1",
            "--batch", "4", "--set", "bev.extent=40.0", "--set", "model.channels=8", "--set", "model.d_model=16",
            "--set", 'bev.intensity="rank"', "--set", "train.beam_dropout=0.2", "--set", "train.range_thinning=0.5"]
    res = runner.invoke(app, args + ["--base-classes", "Car,VEHICLE,PEDESTRIAN",
                                     "--novel-classes", "Van,LARGE_VEHICLE,ON_ROAD_OBSTACLE"])
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "ck" / "checkpoint.json").read_text())
    counts = meta["trained_on"]["box_counts"]
    assert len(meta["trained_on"]["datasets"]) == 3 and meta["trained_on"]["frames"] == 6 + 6 + 20
    # Van maps to car but was not asked for; Cyclist / BICYCLIST were not asked for either
    assert set(counts) == {"Car", "Pedestrian", "VEHICLE", "PEDESTRIAN"}, counts
    proc = _cli(*args[:1], str(KITTI), str(ARGO), "--out", str(tmp_path / "ck2"), "--base-classes", "Car,Gizmo")
    assert proc.returncode == 2 and "Gizmo" in proc.stderr and "none of the datasets" in proc.stderr, proc.stderr
