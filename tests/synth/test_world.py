"""The synthetic world: nuScenes layout read by the real devkit, realistic LiDAR, deterministic, resumable."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hqov3d.data import open_dataset
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.pipeline.synth import SynthConfig, generate_world
from hqov3d.synth.stats import load_stats


def test_devkit_loads_tables_and_splits(synth_world):
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes("v1.0-synth", str(synth_world), verbose=False)
    assert len(nusc.scene) == 3 and len(nusc.sample) == 6
    splits = json.loads((synth_world / "v1.0-synth" / "splits.json").read_text())
    assert len(splits["synth_train"]) == 2 and len(splits["synth_val"]) == 1
    assert set(nusc.sample[0]["data"]) == {"LIDAR_TOP", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK",
                                           "CAM_BACK_LEFT", "CAM_BACK_RIGHT"}
    # Two non-key sweeps of the same sample precede every keyframe in the LiDAR chain, the previous sample's keyframe
    # (none for a scene's first sample) precedes them, and time runs forward along the chain.
    firsts = 0
    for sample in nusc.sample:
        sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        assert sd["is_key_frame"]
        for _ in range(2):
            assert sd["prev"], f"fewer than two sweeps before the keyframe of sample {sample['token']}"
            later, sd = sd, nusc.get("sample_data", sd["prev"])
            assert not sd["is_key_frame"] and sd["sample_token"] == sample["token"]
            assert sd["timestamp"] < later["timestamp"]
        if sample["prev"]:
            before = nusc.get("sample_data", sd["prev"])
            assert before["is_key_frame"] and before["sample_token"] == sample["prev"]
        else:
            assert sd["prev"] == ""
            firsts += 1
    assert firsts == 3  # one first sample per scene; the other 3 samples took the branch above
    assert sum(not sd["is_key_frame"] for sd in nusc.sample_data if sd["channel"] == "LIDAR_TOP") == 12
    for sd in nusc.sample_data:
        assert (synth_world / sd["filename"]).is_file()


def test_devkit_detection_eval_of_ground_truth(synth_world, tmp_path):
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    from nuscenes.eval.detection.utils import category_to_detection_name
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes("v1.0-synth", str(synth_world), verbose=False)
    val = set(json.loads((synth_world / "v1.0-synth" / "splits.json").read_text())["synth_val"])
    attributes = {a["token"]: a["name"] for a in nusc.attribute}
    results = {}
    for sample in nusc.sample:
        if nusc.get("scene", sample["scene_token"])["name"] not in val:
            continue
        results[sample["token"]] = [
            {"sample_token": sample["token"], "translation": a["translation"], "size": a["size"],
             "rotation": a["rotation"], "velocity": [0.0, 0.0], "detection_score": 0.5,
             "detection_name": category_to_detection_name(a["category_name"]),
             "attribute_name": attributes[a["attribute_tokens"][0]] if a["attribute_tokens"] else ""}
            for a in (nusc.get("sample_annotation", t) for t in sample["anns"]) if a["num_lidar_pts"] > 0]
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"meta": {"use_lidar": True, "use_camera": False, "use_radar": False,
                                         "use_map": False, "use_external": False}, "results": results}))
    evaluator = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(path), "synth_val", str(tmp_path),
                              verbose=False)
    metrics, _ = evaluator.evaluate()
    # Ground truth scored as predictions is perfect for every class the val scene holds.
    present = [c for c, ap in metrics.mean_dist_aps.items() if c in {"car", "pedestrian"}]
    assert present and all(metrics.mean_dist_aps[c] == pytest.approx(1.0) for c in present)


def test_loader_counts_match_the_tables(synth_world):
    ds = open_dataset(synth_world)
    assert ds.kind == "nuscenes" and len(ds) == 6
    for fid in ds.frame_ids()[:3]:
        frame = ds.load_frame(fid)
        assert frame.point_channels == ("x", "y", "z", "intensity", "ring")
        assert 25_000 <= len(frame.points) <= 40_000
        assert set(np.unique(frame.channel("ring")).astype(int)) <= set(range(32))
        assert 0 <= frame.channel("intensity").min() and frame.channel("intensity").max() <= 255
        # The writer's num_lidar_pts went through global quaternions; the loader's boxes reproduce them.
        np.testing.assert_array_equal(count_points_in_boxes(frame.xyz, frame.gt_boxes), frame.gt_num_points)
        # LiDAR height above the ground plane: the lowest points are about 1.84 m below the sensor.
        assert np.percentile(frame.xyz[:, 2], 1) == pytest.approx(-1.84, abs=0.15)


def test_sweep_aggregation_is_motion_compensated(synth_world):
    from scipy.spatial import cKDTree

    key = open_dataset(synth_world).load_frame(open_dataset(synth_world).frame_ids()[1])
    ds3 = open_dataset(synth_world, sweeps=3)
    merged = ds3.load_frame(key.frame_id)
    assert merged.point_channels[-1] == "time_lag"
    lags = np.unique(np.round(merged.channel("time_lag"), 3))
    np.testing.assert_allclose(lags, [0.0, 0.05, 0.1])
    old = merged.xyz[merged.channel("time_lag") > 0.09]
    tree = cKDTree(key.xyz)
    # Static structure seen 0.1 s earlier lands on the keyframe's points (ego speed up to 12 m/s).
    near = tree.query(old[np.linalg.norm(old, axis=1) < 30])[0]
    assert np.median(near) < 0.15


def test_oracle_masks_belong_to_their_annotations(synth_world):
    ds = open_dataset(synth_world)
    frame = ds.load_frame(ds.frame_ids()[0])
    index_of = {t: i for i, t in enumerate(frame.meta["ann_tokens"])}
    checked = 0
    for name, cam in frame.cameras.items():
        stem = synth_world / "masks" / name / frame.meta["camera_tokens"][name]
        mask = np.asarray(Image.open(stem.with_suffix(".png")))
        assert mask.shape == (900, 1600) and mask.dtype == np.uint16
        boxes2d, visible = cam.project_boxes(frame.gt_boxes)
        for value, ann in json.loads(stem.with_suffix(".json").read_text()).items():
            ys, xs = np.nonzero(mask == int(value))
            if len(xs) < 50:
                continue
            i = index_of[ann]
            x1, y1, x2, y2 = boxes2d[i]
            inside = (xs >= x1 - 3) & (xs <= x2 + 3) & (ys >= y1 - 3) & (ys <= y2 + 3)
            # Objects move between the LiDAR and the camera timestamps; the mask still sits in the box.
            assert visible[i] and inside.mean() > 0.85, (name, ann, inside.mean())
            checked += 1
    assert checked >= 5


def test_sparsity_matches_real_nuscenes(synth_world):
    """Median LiDAR points per car and pedestrian box by range stays within 3x of real nuScenes."""
    ds = open_dataset(synth_world)
    real = load_stats()["classes"]
    rows = []
    for fid in ds.frame_ids():
        ann = ds.annotations(fid)
        r = np.hypot(ann.boxes[:, 0], ann.boxes[:, 1])
        rows += [(n, rr, k) for n, rr, k in zip(ann.names, r, ann.num_points)]
    compared = 0
    for cls, (lo, hi), idx in (("car", (10, 20), 1), ("car", (20, 30), 2), ("pedestrian", (10, 20), 1)):
        counts = [k for n, rr, k in rows if n == cls and lo <= rr < hi]
        if len(counts) < 5:
            continue
        ratio = np.median(counts) / real[cls]["median_lidar_points_by_range"][idx]
        assert 1 / 3 <= ratio <= 3, (cls, lo, hi, np.median(counts), ratio)
        compared += 1
    assert compared >= 2


def _digest(root: Path) -> str:
    h = hashlib.md5()
    for p in sorted(root.rglob("*")):
        if p.is_file() and ".synth_parts" not in p.parts:
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.mark.slow
def test_deterministic_and_resumable(tmp_path):
    cfg = SynthConfig(scenes=2, samples_per_scene=1, sweeps_per_sample=0, seed=11)
    a, b = tmp_path / "a", tmp_path / "b"
    generate_world(a, cfg, progress=False)
    generate_world(b, SynthConfig(**{**cfg.__dict__, "workers": 2}), progress=False)
    assert _digest(a) == _digest(b)  # same bytes whatever the worker count
    again = generate_world(a, cfg, progress=False)
    assert again.generated_frames == 0 and _digest(a) == _digest(b)
    (a / ".synth_parts" / "scene_0001.json").unlink()  # as if killed before scene 1 finished
    resumed = generate_world(a, cfg, progress=False)
    assert resumed.generated_frames == 1 and _digest(a) == _digest(b)


def test_generation_speed_reported(tmp_path):
    cfg = SynthConfig(scenes=1, samples_per_scene=1, sweeps_per_sample=0)
    summary = generate_world(tmp_path, cfg, progress=False)
    assert summary.frames == summary.generated_frames == 1
    # the speed is the frames generated over the wall time spent on them, which covers the one scene's time
    assert len(summary.scene_seconds) == 1 and 0 < summary.scene_seconds[0] <= summary.seconds
    assert summary.frames_per_second == pytest.approx(1 / summary.seconds)
    # the point count reported is that of the frame written
    ds = open_dataset(tmp_path)
    assert summary.points_per_frame["mean"] == len(ds.load_frame(ds.frame_ids()[0]).points) > 25_000
    # nothing generated on a rerun: no speed to report
    again = generate_world(tmp_path, cfg, progress=False)
    assert again.generated_frames == 0 and again.frames_per_second is None and again.scene_seconds == []
