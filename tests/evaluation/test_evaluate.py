"""``hqov3d evaluate``: devkit metrics on every dataset kind, pseudo-label quality, report files."""
from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hqov3d.cli import app
from hqov3d.data import DatasetSpec, open_dataset
from hqov3d.errors import DataError
from hqov3d.evaluation.quality import QualityAccumulator
from hqov3d.pipeline.evaluate import EvaluateConfig, run_evaluate
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.selector.confidence import ConfidenceConfig


def evaluate(dataset, pred, classes, out, split=None, pictures=True, **options):
    """``run_evaluate`` with the classes and a few settings as arguments (as these tests call it)."""
    return run_evaluate(dataset, pred, out, EvaluateConfig(classes=tuple(classes), pictures=pictures, **options),
                        split=split)



def _gt_records(ds, classes, jitter=0.0):
    """Records whose proposals are the ground truth itself (optionally shifted), for metrics with known answers."""
    recs = {}
    for fid in ds.frame_ids():
        ann = ds.annotations(fid)
        keep = np.isin(ann.names, classes) & ((ann.num_points > 0) if ann.num_points is not None else True)
        boxes = ann.boxes[keep].copy()
        boxes[:, 0] += jitter
        recs[fid] = {"frame_id": fid, "status": "ok", "lidar2global": None if ds.lidar2global(fid) is None
                     else ds.lidar2global(fid).tolist(),
                     "proposals": [{"box": b.tolist(), "name": n, "score": 0.9} for b, n in
                                   zip(boxes, np.array(ann.names)[keep])]}
    return recs


def _write(folder, recs, classes):
    (folder / "frames").mkdir(parents=True)
    for fid, rec in recs.items():
        (folder / "frames" / f"{fid}.json").write_text(json.dumps(rec))
    (folder / "summary.json").write_text(json.dumps({"config": {"classes": list(classes)}}))


@pytest.mark.slow
def test_ground_truth_scores_perfectly_with_the_devkit(synth_world, tmp_path):
    ds = open_dataset(synth_world, split="synth_val")
    classes = ["car", "pedestrian"]
    _write(tmp_path / "gt", _gt_records(ds, classes), classes)
    report = evaluate(ds, tmp_path / "gt", classes, tmp_path / "out", split=None)
    assert report["detection"]["evaluator"].startswith("nuscenes-devkit accumulate")
    for cls in classes:
        assert report["detection"]["classes"][cls]["ap"] == pytest.approx(1.0)
        assert report["detection"]["classes"][cls]["trans_err"] == pytest.approx(0.0, abs=1e-6)
    q = report["quality"]["subsets"]["all"]
    assert q["recall_bev@0.5"] == 1.0 and q["mean_3d_iou"] == pytest.approx(1.0)
    for name in ("metrics.json", "report.md", "pr_curves.png", "iou_histogram.png"):
        assert (tmp_path / "out" / name).is_file()
    assert list((tmp_path / "out" / "worst").glob("*.png"))
    shifted = tmp_path / "shifted"
    _write(shifted, _gt_records(ds, classes, jitter=0.7), classes)
    worse = evaluate(ds, shifted, classes, tmp_path / "out2", pictures=False)
    assert worse["detection"]["classes"]["car"]["trans_err"] == pytest.approx(0.7, abs=1e-3)
    assert worse["quality"]["subsets"]["all"]["mean_bev_iou"] < 0.9


def test_detection_eval_path_matches_the_generic_path(synth_world, tmp_path):
    spec = DatasetSpec(str(synth_world), split="synth_val")
    out = tmp_path / "props"
    run_propose(spec, ProposeConfig(classes=("car", "pedestrian")), out, progress=False)
    ds = spec.open()
    devkit = evaluate(ds, out, ["car", "pedestrian"], tmp_path / "a", split="synth_val", pictures=False)
    generic = evaluate(ds, out, ["car", "pedestrian"], tmp_path / "b", split=None, pictures=False)
    assert devkit["detection"]["evaluator"] == "nuscenes-devkit DetectionEval"
    # same boxes, same filters: the same AP, but for a box right at a class range (50 m for cars), which the devkit
    # measures from the ego origin and the generic path from the LiDAR (about 1 m apart): one car here (49.3 m from
    # the LiDAR), which moves recall, and so AP, by at most one ground-truth box's share
    assert devkit["detection"]["classes"]["pedestrian"]["ap"] == pytest.approx(
        generic["detection"]["classes"]["pedestrian"]["ap"], abs=1e-6)
    one_box = 1.0 / generic["quality"]["classes"]["car"]["gt"]
    assert devkit["detection"]["classes"]["car"]["ap"] == pytest.approx(generic["detection"]["classes"]["car"]["ap"],
                                                                        abs=one_box)
    from_json = evaluate(ds, out / "results_nusc.json", ["car", "pedestrian"], tmp_path / "c", pictures=False)
    assert from_json["quality"]["subsets"]["all"]["recall_bev@0.5"] == pytest.approx(
        generic["quality"]["subsets"]["all"]["recall_bev@0.5"])


@pytest.mark.slow
def test_kitti_and_infos_and_cli(kitti_root, nuscenes_demo_info, tmp_path):
    out = tmp_path / "kitti"
    classes = ("Car", "Pedestrian", "Cyclist", "Truck")
    run_propose(DatasetSpec(str(kitti_root.parent)), ProposeConfig(classes=classes), out, progress=False)
    res = CliRunner().invoke(app, ["evaluate", str(out), "--data", str(kitti_root.parent), "--out",
                                   str(tmp_path / "ek")])
    assert res.exit_code == 0, res.output
    report = json.loads((tmp_path / "ek" / "metrics.json").read_text())
    assert list(report["detection"]["classes"]) == list(classes)  # named as the user typed them
    assert set(report["quality"]["classes"]) == set(classes)  # the same boxes under the same names
    assert report["detection"]["devkit_slots"] == {"Car": "car", "Pedestrian": "pedestrian", "Cyclist": "bicycle",
                                                   "Truck": "truck"}
    assert "ATE, ASE, AOE" in report["detection"]["evaluator"]
    demo_out = tmp_path / "demo"
    run_propose(DatasetSpec(str(nuscenes_demo_info)), ProposeConfig(), demo_out, progress=False)
    res = CliRunner().invoke(app, ["evaluate", str(demo_out), "--data", str(nuscenes_demo_info), "--out",
                                   str(tmp_path / "ed")])
    assert res.exit_code == 0, res.output
    assert "novel  mAP" in res.output


def test_bad_predictions(synth_world, tmp_path):
    ds = open_dataset(synth_world, split="synth_val")
    (tmp_path / "r.json").write_text(json.dumps({"meta": {}, "results": {}}))
    with pytest.raises(DataError, match="results miss"):
        evaluate(ds, tmp_path / "r.json", ["car"], tmp_path / "o")
    other = open_dataset(synth_world, split="synth_train")
    _write(tmp_path / "train", _gt_records(other, ["car"]), ["car"])
    with pytest.raises(DataError, match="not in"):
        evaluate(ds, tmp_path / "train", ["car"], tmp_path / "o")


def test_quality_breakdown_by_range_and_points():
    acc = QualityAccumulator()
    gt = np.array([[5.0, 0, 0, 4, 2, 1.5, 0], [35.0, 0, 0, 4, 2, 1.5, 0]])
    acc.add(gt[:1], ["car"], gt, ["car", "car"], np.array([300, 3]))
    b = acc.summary()["breakdown"]
    assert b["by_range_m"][0] == {"bin": "0-10", "gt": 1, "recall_bev@0.5": 1.0, "mean_gt_bev_iou": 1.0,
                                  "mean_matched_bev_iou": 1.0}
    assert b["by_range_m"][3]["recall_bev@0.5"] == 0.0 and b["by_points"][1]["gt"] == 1
    assert b["by_range_m"][3]["mean_gt_bev_iou"] == 0.0 and b["by_range_m"][3]["mean_matched_bev_iou"] is None


@pytest.mark.slow
def test_compare_and_show_from_results_json(synth_world, tmp_path):
    spec = DatasetSpec(str(synth_world), split="synth_val")
    for method in ("baseline", "imcv"):
        run_propose(spec, ProposeConfig(classes=("car", "truck"), method=method), tmp_path / method, progress=False)
        res = CliRunner().invoke(app, ["evaluate", str(tmp_path / method), "--data", str(synth_world), "--split",
                                       "synth_val", "--out", str(tmp_path / f"e-{method}")])
        assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["compare", f"Find n'={tmp_path / 'e-baseline'}", f"IMCV={tmp_path / 'e-imcv'}",
                                   "--subset", "all"])
    assert res.exit_code == 0, res.output
    lines = res.output.strip().splitlines()
    assert lines[0].startswith("| method | car | truck | mAP | NDS") and len(lines) == 4
    from hqov3d.viz import load_predictions

    ds = spec.open()
    fid = ds.frame_ids()[0]
    a, names_a = load_predictions(tmp_path / "imcv", fid)
    b, names_b = load_predictions(tmp_path / "imcv" / "results_nusc.json", fid, ds)
    assert names_a == names_b
    np.testing.assert_allclose(a, b, atol=1e-4)


def _shuffled_copy(src, dst, seed):
    """The same run with every frame's proposals and the results JSON's samples and boxes in another order."""
    import random
    import shutil

    rng = random.Random(seed)
    shutil.copytree(src, dst)
    for path in sorted((dst / "frames").glob("*.json")):
        rec = json.loads(path.read_text())
        rng.shuffle(rec.get("proposals", []))
        path.write_text(json.dumps(rec))
    data = json.loads((dst / "results_nusc.json").read_text())
    tokens = list(data["results"])
    rng.shuffle(tokens)
    data["results"] = {t: rng.sample(data["results"][t], len(data["results"][t])) for t in tokens}
    (dst / "results_nusc.json").write_text(json.dumps(data))


@pytest.mark.parametrize("mode", ["2d", "calibrated"])
def test_metrics_do_not_depend_on_file_order(synth_world, tmp_path, mode):
    spec = DatasetSpec(str(synth_world), split="synth_val")
    cfg = ProposeConfig(classes=("car", "truck", "pedestrian"), confidence=ConfidenceConfig(mode=mode))
    run_propose(spec, cfg, tmp_path / "run", progress=False)
    ds = spec.open()
    reports = []
    for i, seed in enumerate((None, 1, 2)):
        folder = tmp_path / "run"
        if seed is not None:
            folder = tmp_path / f"shuffled{seed}"
            _shuffled_copy(tmp_path / "run", folder, seed)
        for split in ("synth_val", None):  # the devkit's DetectionEval, and accumulate/calc_ap on loader GT
            rep = evaluate(ds, folder, ["car", "truck", "pedestrian"], tmp_path / f"e{i}{split}", split=split,
                           pictures=False)
            reports.append((split, rep["detection"]["classes"], rep["detection"]["subsets"], rep["quality"]))
    for split in ("synth_val", None):
        same = [r[1:] for r in reports if r[0] == split]
        assert all(r == same[0] for r in same[1:]), split
    scores = [p["score"] for f in (tmp_path / "run" / "frames").glob("*.json")
              for p in json.loads(f.read_text())["proposals"]]
    assert (len(set(scores)) == 1) == (mode == "2d")  # GT2D: without calibration every score ties


def test_compare_refuses_what_it_cannot_compare_in_one_line(tmp_path):
    from hqov3d.errors import ConfigError

    res = CliRunner().invoke(app, ["compare", f"a={tmp_path}"])
    assert isinstance(res.exception, DataError) and "not an evaluation folder (no metrics.json" in str(res.exception)
    res = CliRunner().invoke(app, ["compare", "--subset", "bogus", f"a={tmp_path}"])
    assert isinstance(res.exception, ConfigError) and "subset must be one of all, base, novel" in str(res.exception)
    (tmp_path / "metrics.json").write_text(json.dumps({"pred": "run", "detection": {"subsets": {"all": {}}},
                                                       "quality": {"subsets": {"all": {}}}}))
    res = CliRunner().invoke(app, ["compare", f"a={tmp_path}"])  # novel, the default, is not among its subsets
    assert isinstance(res.exception, DataError) and "run 'a' has no 'novel' subset" in str(res.exception)
