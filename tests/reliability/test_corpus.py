"""A corpus of bad inputs, built here from the real nuScenes frame, run the way a user runs them.

Every case must end in one of three ways, and the table says which:

* ``frame``: the run goes on; the bad frame is recorded as failed with a reason naming its file and sample, the
  good frame beside it gets its boxes (nothing lost);
* ``error``: the command stops before doing work with a clear error naming the file;
* ``logged``: the run goes on with a warning that says what was skipped or assumed.
"""
from __future__ import annotations

import copy
import json
import logging
import os
import pickle
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from hqov3d.classes import NOVEL_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.io import load_pickle_safely
from hqov3d.errors import DataError
from hqov3d.pipeline.evaluate import EvaluateConfig, run_evaluate
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.seeker import SeekerConfig
from tests.support.shared import NUSCENES_DEMO_INFO, need

GOOD = "ca9a282c9e77460f8360f564131a8af5"
BAD = "bad0bad0bad0bad0bad0bad0bad0bad0"

def evaluate(dataset, pred, classes, out, split=None, pictures=True, **options):
    """``run_evaluate`` with the classes and a few settings as arguments (as these tests call it)."""
    return run_evaluate(dataset, pred, out, EvaluateConfig(classes=tuple(classes), pictures=pictures, **options),
                        split=split)



@dataclass
class World:
    """A two-frame info file (the real frame and a copy of it to break) with its own point files."""

    root: Path
    info: dict

    @property
    def bad_entry(self) -> dict:
        return self.info["data_list"][1]

    @property
    def bad_points(self) -> Path:
        return self.root / "samples" / "LIDAR_TOP" / "bad.pcd.bin"

    def write(self) -> Path:
        path = self.root / "infos.pkl"
        path.write_bytes(pickle.dumps(self.info))
        return path


def _world(tmp: Path) -> World:
    src = need(NUSCENES_DEMO_INFO)
    info = load_pickle_safely(src)
    good = info["data_list"][0]
    for cam in good["images"]:  # images stay in the shared folder
        good["images"][cam]["img_path"] = str(src.parent / "samples" / cam / good["images"][cam]["img_path"])
    lidar = tmp / "samples" / "LIDAR_TOP"
    lidar.mkdir(parents=True)
    name = good["lidar_points"]["lidar_path"]
    shutil.copy(src.parent / "samples" / "LIDAR_TOP" / name, lidar / name)
    shutil.copy(lidar / name, lidar / "bad.pcd.bin")
    bad = copy.deepcopy(good)
    bad["token"], bad["sample_idx"] = BAD, 1
    bad["lidar_points"]["lidar_path"] = "bad.pcd.bin"
    info["data_list"].append(bad)
    return World(tmp, info)


def _points(w: World) -> np.ndarray:
    return np.fromfile(w.bad_points, dtype=np.float32).reshape(-1, 5)


def _set_points(w: World, points: np.ndarray) -> None:
    w.bad_points.write_bytes(points.astype(np.float32).tobytes())


def _truncated(w):
    w.bad_points.write_bytes(w.bad_points.read_bytes()[:-7])


def _empty(w):
    w.bad_points.write_bytes(b"")


def _missing_points(w):
    w.bad_points.unlink()


def _nan(w):
    pts = _points(w)
    pts[::50, :3] = np.nan
    pts[1::97, 2] = np.inf
    _set_points(w, pts)


def _all_nan(w):
    pts = _points(w)
    pts[:, 0] = np.nan
    _set_points(w, pts)


def _extrinsic_3x3(w):
    w.bad_entry["images"]["CAM_FRONT"]["lidar2cam"] = np.eye(3).tolist()


def _extrinsic_not_rigid(w):
    m = np.array(w.bad_entry["images"]["CAM_FRONT"]["lidar2cam"])
    m[:3, :3] *= 1.3
    w.bad_entry["images"]["CAM_FRONT"]["lidar2cam"] = m.tolist()


def _intrinsic_wrong(w):
    w.bad_entry["images"]["CAM_BACK"]["cam2img"] = [[1266.0, 0.0], [0.0, 1266.0]]


def _intrinsic_nan(w):
    k = np.array(w.bad_entry["images"]["CAM_BACK"]["cam2img"])
    k[0, 0] = np.nan
    w.bad_entry["images"]["CAM_BACK"]["cam2img"] = k.tolist()


def _calibration_missing(w):
    del w.bad_entry["images"]["CAM_FRONT_LEFT"]["lidar2cam"]


def _image_missing(w):
    w.bad_entry["images"]["CAM_FRONT"]["img_path"] = str(w.root / "nowhere" / "front.jpg")


def _pose_bad(w):
    w.bad_entry["ego2global"] = [[1.0, 0.0], [0.0, 1.0]]


def _box_malformed(w):
    w.bad_entry["instances"][0]["bbox_3d"] = [1.0, 2.0, 3.0]


def _duplicated_token(w):
    w.bad_entry["token"] = GOOD


def _malicious(w):
    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {w.root / 'pwned'}",))

    (w.root / "infos.pkl").write_bytes(pickle.dumps({"data_list": [Evil()], "metainfo": {}}))


def _truncated_pickle(w):
    blob = pickle.dumps(w.info)
    (w.root / "infos.pkl").write_bytes(blob[: len(blob) // 3])


def _not_infos(w):
    (w.root / "infos.pkl").write_bytes(pickle.dumps({"hello": 1}))


def _absent_info(w):
    (w.root / "infos.pkl").unlink(missing_ok=True)


@dataclass
class Case:
    name: str
    breaks: Callable[[World], None]
    ends: str  # frame, error or logged
    says: str  # a regex the message must match
    writes_info: bool = True  # False: the case writes (or removes) infos.pkl itself
    nonfinite: str = "error"


CASES = [
    Case("truncated point file", _truncated, "frame", r"bad\.pcd\.bin.*truncated point file"),
    Case("empty point file", _empty, "frame", r"bad\.pcd\.bin.*empty point cloud"),
    Case("missing point file", _missing_points, "frame", r"bad\.pcd\.bin.*point file does not exist"),
    Case("NaN/inf points", _nan, "frame", r"bad\.pcd\.bin.*NaN/inf"),
    Case("NaN/inf points, --nonfinite drop", _nan, "logged", r"dropping \d+ points with NaN/inf", nonfinite="drop"),
    Case("only NaN points, --nonfinite drop", _all_nan, "frame", r"no finite points", nonfinite="drop"),
    Case("3x3 where a 4x4 extrinsic is due", _extrinsic_3x3, "frame", r"lidar2cam must be a 4x4"),
    Case("non-rigid extrinsic", _extrinsic_not_rigid, "frame", r"not a rotation|rigid"),
    Case("intrinsics of the wrong shape", _intrinsic_wrong, "frame", r"3x3 camera matrix"),
    Case("NaN intrinsics", _intrinsic_nan, "frame", r"non-finite"),
    Case("calibration field missing", _calibration_missing, "frame", r"CAM_FRONT_LEFT: missing calibration"),
    Case("image path that does not exist", _image_missing, "logged", r"front\.jpg not found"),
    Case("pose of the wrong shape", _pose_bad, "frame", r"bad pose"),
    Case("malformed annotation box", _box_malformed, "frame", r"malformed annotations"),
    Case("duplicated sample token", _duplicated_token, "error", r"infos\.pkl.*duplicated sample token"),
    Case("a pickle that tries to run code", _malicious, "error", r"unsafe pickle.*refusing", writes_info=False),
    Case("truncated pickle", _truncated_pickle, "error", r"truncated or corrupt pickle", writes_info=False),
    Case("not an info file", _not_infos, "error", r"not an mmdetection3d/OpenPCDet info file", writes_info=False),
    Case("info file that does not exist", _absent_info, "error", r"does not exist", writes_info=False),
]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_corpus(case: Case, tmp_path, caplog):
    w = _world(tmp_path / "world")
    case.breaks(w)
    path = w.write() if case.writes_info else w.root / "infos.pkl"
    spec = DatasetSpec(str(path), format="mmdet3d", data_root=str(w.root), nonfinite=case.nonfinite)
    out = tmp_path / "out"
    caplog.set_level(logging.WARNING)
    if case.ends == "error":
        with pytest.raises(DataError, match=case.says) as err:
            run_propose(spec, ProposeConfig(classes=NOVEL_CLASSES), out, progress=False)
        assert err.value.path and "infos.pkl" in err.value.path
        assert not (w.root / "pwned").exists()
        return
    summary = run_propose(spec, ProposeConfig(classes=NOVEL_CLASSES), out, progress=False)
    good = json.loads((out / "frames" / f"{GOOD}.json").read_text())
    assert good["status"] == "ok" and good["proposals"], "the good frame beside the bad one must not be lost"
    if case.ends == "frame":
        assert set(summary.failed) == {BAD}
        message = summary.failed[BAD]
        assert re.search(case.says, message) and BAD in message, message  # the reason, the sample ...
        assert "bad.pcd.bin" in message or "infos.pkl" in message, message  # ... and the file
        # the next run retries the failed frame (and only it)
        again = run_propose(spec, ProposeConfig(classes=NOVEL_CLASSES), out, progress=False)
        assert again.processed == 1
    else:
        assert not summary.failed
        assert any(re.search(case.says, r.getMessage()) for r in caplog.records), \
            [r.getMessage() for r in caplog.records]


def test_detections_outside_the_image_and_unknown_labels_are_skipped(tmp_path, caplog):
    w = _world(tmp_path / "world")
    path = w.write()
    dets = tmp_path / "dets.jsonl"
    rows = [{"frame": GOOD, "camera": "CAM_FRONT", "box": [5000, 5000, 5100, 5100], "score": 0.9, "label": "truck"},
            {"frame": GOOD, "camera": "CAM_FRONT", "box": [-300, -300, -200, -200], "score": 0.9, "label": "bus"},
            {"frame": GOOD, "camera": "CAM_FRONT", "box": [100, 100, 200, 200], "score": 0.9, "label": "spaceship"},
            {"frame": GOOD, "camera": "CAM_NOWHERE", "box": [100, 100, 200, 200], "score": 0.9, "label": "truck"},
            {"frame": "not-a-sample", "camera": "CAM_FRONT", "box": [1, 1, 9, 9], "score": 0.9, "label": "truck"}]
    dets.write_text("".join(json.dumps(r) + "\n" for r in rows))
    caplog.set_level(logging.WARNING)
    cfg = ProposeConfig(classes=NOVEL_CLASSES, seeker=SeekerConfig(seeker="file", detections=str(dets)))
    summary = run_propose(DatasetSpec(str(path), data_root=str(w.root)), cfg, tmp_path / "out", progress=False)
    assert not summary.failed and summary.proposals == 0 and summary.detections == 0
    messages = [r.getMessage() for r in caplog.records]
    for says in (r"not-a-sample", r"dropped 2 detections outside the image", r"label 'spaceship' matches none",
                 r"no camera 'CAM_NOWHERE'"):
        assert any(re.search(says, m) for m in messages), (says, messages)


def test_results_json_missing_samples_is_a_clear_error(synth_world, tmp_path):
    from hqov3d.data import open_dataset

    ds = open_dataset(synth_world, split="synth_val")
    some = ds.frame_ids()[:1]
    (tmp_path / "r.json").write_text(json.dumps({"meta": {}, "results": {s: [] for s in some}}))
    with pytest.raises(DataError, match="results miss"):
        evaluate(ds, tmp_path / "r.json", ["car"], tmp_path / "o")
