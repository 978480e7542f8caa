"""Readers on text that is not what they assume (issue 26, classes 6, 7 and 12): deeply nested JSON, bytes that are
not UTF-8, Unicode digits in file names and fields, KITTI tracking calibration/label mismatches, an Argoverse pose
file that is missing and a camera listed twice. Each ends in a DataError naming the file (and frame); the bad
inputs are copies of the real data in ../shared, built in tmp_path."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from hqov3d.data.argoverse import CALIB_FILE, LABEL_DIR, ArgoverseDataset
from hqov3d.data.kitti import KittiDataset
from hqov3d.data.kitti_tracking import KittiTrackingDataset
from hqov3d.errors import DataError
from tests.support.files import FRAME, LOG, kitti_copy, log_copy
from tests.support.shared import DATA, need

DEEP = "[" * 100_000 + "]" * 100_000
TRACKING = DATA / "kitti_tracking" / "training"


def tracking_copy(tmp: Path, replace: dict[str, bytes] | None = None, drop: tuple[str, ...] = ()) -> Path:
    """The real KITTI tracking split as symlinks in ``tmp``, ``replace`` (relative path -> bytes) written as real
    files and ``drop`` left out; the shared folder is never written."""
    src, out = need(TRACKING), tmp / "tracking" / "training"
    replace = replace or {}
    for path in src.rglob("*"):
        rel = str(path.relative_to(src))
        if path.is_dir() or rel in drop:
            continue
        dst = out / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if rel in replace:
            dst.write_bytes(replace[rel])
        else:
            dst.symlink_to(path)
    for rel, data in replace.items():
        if not (out / rel).exists():
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            (out / rel).write_bytes(data)
    return out


@pytest.fixture(scope="module")
def sweeps() -> list[str]:
    need(LOG / "lidar")
    return ArgoverseDataset(LOG).frame_ids()


@pytest.mark.parametrize("what", ["pose", "label"])
def test_a_deeply_nested_sweep_file_fails_that_frame_only(tmp_path, sweeps, what):
    bad, good = sweeps[3], sweeps[4]
    rel = f"poses/city_SE3_egovehicle_{bad}.json" if what == "pose" else f"{LABEL_DIR}/tracked_object_labels_{bad}.json"
    ds = ArgoverseDataset(log_copy(tmp_path, replace={rel: DEEP.encode()}))
    with pytest.raises(DataError, match="nested too deeply") as err:
        ds.load_frame(bad)
    assert err.value.frame == bad and err.value.path.endswith(rel)
    assert len(ds.load_frame(good).points) > 0


def test_a_deeply_nested_calibration_names_the_file(tmp_path, sweeps):
    ds = ArgoverseDataset(log_copy(tmp_path, replace={CALIB_FILE: ('{"camera_data_": ' + DEEP + "}").encode()}))
    with pytest.raises(DataError, match="calibration file is nested too deeply") as err:
        ds.load_frame(sweeps[0])
    assert err.value.path.endswith(CALIB_FILE) and err.value.frame == sweeps[0]


def test_a_missing_pose_file_fails_its_frame_instead_of_borrowing_another_time(tmp_path, sweeps):
    bad = sweeps[5]
    root = log_copy(tmp_path)
    (root / "poses" / f"city_SE3_egovehicle_{bad}.json").unlink()  # a symlink of the copy; the shared file stays
    ds = ArgoverseDataset(root)
    with pytest.raises(DataError, match=r"missing ego pose file of the sweep .*the nearest pose is [\d.]+ ms away"
                       ) as err:
        ds.load_frame(bad)
    assert err.value.frame == bad and err.value.path.endswith(f"poses/city_SE3_egovehicle_{bad}.json")
    assert ds.load_frame(sweeps[6]).lidar2global is not None  # the other sweeps keep their own poses


def test_a_camera_listed_twice_in_the_calibration_is_refused(tmp_path, sweeps):
    calib = json.loads((LOG / CALIB_FILE).read_text())
    stereo = next(c for c in calib["camera_data_"] if c["key"] == "image_raw_stereo_front_left")
    calib["camera_data_"].append(json.loads(json.dumps(stereo)))
    calib["camera_data_"][-1]["value"]["focal_length_x_px_"] *= 1.1  # a second, different entry: which one?
    ds = ArgoverseDataset(log_copy(tmp_path, replace={CALIB_FILE: json.dumps(calib).encode()}))
    with pytest.raises(DataError, match="camera 'image_raw_stereo_front_left' is listed twice") as err:
        ds.load_frame(sweeps[0])
    assert err.value.path.endswith(CALIB_FILE)


def test_sweep_names_with_unicode_digits_are_not_frames(tmp_path, sweeps):
    root = log_copy(tmp_path)
    src = root / "lidar" / f"PC_{sweeps[0]}.ply"
    (root / "lidar" / "PC_\u0663\u0661\u0665.ply").symlink_to(src.resolve())  # Arabic-Indic digits: int() says 315
    (root / "lidar" / "PC_3\u00b2.ply").symlink_to(src.resolve())  # a superscript two: isdigit() yes, int() no
    assert ArgoverseDataset(root).frame_ids() == sweeps


@pytest.mark.parametrize("sub", ["label_2", "calib"])
def test_kitti_text_that_is_not_utf8_names_the_file_and_frame(tmp_path, sub):
    root = kitti_copy(tmp_path)
    path = root / sub / f"{FRAME}.txt"
    path.write_bytes(path.read_bytes().replace(b" ", b" \xff", 1))
    with pytest.raises(DataError, match=r"is not UTF-8 text \(byte \d+: b'\\xff'\)") as err:
        KittiDataset(root.parent).load_frame(FRAME)
    assert err.value.path == str(path) and err.value.frame == FRAME


def test_tracking_scan_named_with_unicode_digits_is_ignored(tmp_path, caplog):
    root = tracking_copy(tmp_path)
    first = sorted((root / "velodyne" / "0000").iterdir())[0]
    (root / "velodyne" / "0000" / "00000\u00b2.bin").symlink_to(first.resolve())
    (root / "velodyne" / "0000" / "\u0663.bin").symlink_to(first.resolve())  # would be frame 3
    with caplog.at_level(logging.WARNING):
        ds = KittiTrackingDataset(root.parent)
    assert ds.frame_ids() == KittiTrackingDataset(TRACKING.parent).frame_ids()
    assert caplog.text.count("not a KITTI scan name") == 2


def _labels() -> list[str]:
    return (need(TRACKING) / "label_02" / "0000.txt").read_text().splitlines()


@pytest.mark.parametrize("change, says", [
    (lambda f: ["\u00b2", *f[1:]], r"line 3: frame '\u00b2' is not a non-negative integer"),
    (lambda f: [*f[:1], "\u0663", *f[2:]], r"line 3: track id '\u0663' is not an integer"),
])
def test_tracking_label_lines_that_do_not_fit(tmp_path, change, says):
    lines = _labels()
    lines[2] = " ".join(change(lines[2].split()))
    root = tracking_copy(tmp_path, {"label_02/0000.txt": ("\n".join(lines) + "\n").encode()})
    with pytest.raises(DataError, match=says) as err:
        KittiTrackingDataset(root.parent).sequence_labels("0000")
    assert err.value.path.endswith("0000.txt")


def _calib(edit) -> bytes:
    lines = (need(TRACKING) / "calib" / "0000.txt").read_text().splitlines()
    return ("\n".join(edit(lines)) + "\n").encode()


def test_tracking_calibration_mismatches_fail_the_frame(tmp_path):
    nan = _calib(lambda ls: [ln.replace(ln.split()[3], "nan", 1) if ln.startswith("Tr_velo") else ln for ln in ls])
    ds = KittiTrackingDataset(tracking_copy(tmp_path / "nan", {"calib/0000.txt": nan}).parent)
    fid = ds.frame_ids()[0]
    with pytest.raises(DataError, match=r"line 6 \(Tr_velo_to_cam\): non-finite values") as err:
        ds.load_frame(fid)
    assert err.value.frame == fid
    no_p3 = _calib(lambda ls: [ln for ln in ls if not ln.startswith("P3")])
    ds = KittiTrackingDataset(tracking_copy(tmp_path / "p3", {"calib/0000.txt": no_p3}).parent)
    right = next(f for f in ds.frame_ids() if ds.frame_camera(f) == "image_03")
    with pytest.raises(DataError, match=r"missing P3 \(the projection of camera image_03\)") as err:
        ds.load_frame(right)
    assert err.value.frame == right
    assert len(ds.load_frame(ds.frame_ids()[0]).points)  # image_02 frames need no P3
    ds = KittiTrackingDataset(tracking_copy(tmp_path / "none", drop=("calib/0000.txt",)).parent)
    with pytest.raises(DataError, match="calibration file does not exist") as err:
        ds.load_frame(ds.frame_ids()[0])
    assert err.value.path.endswith("calib/0000.txt")



def test_a_missing_pose_at_the_image_time_names_the_camera(tmp_path, sweeps):
    ds = ArgoverseDataset(LOG)
    img_ns = ds.logs["sample_log"].image_at("stereo_front_left", int(sweeps[2]))[0]
    root = log_copy(tmp_path)
    (root / "poses" / f"city_SE3_egovehicle_{img_ns}.json").unlink()
    with pytest.raises(DataError, match=rf"missing ego pose file of the stereo_front_left image \(time {img_ns}\)"):
        ArgoverseDataset(root).load_frame(sweeps[2])


@pytest.mark.parametrize("content, says", [(DEEP.encode(), "nested too deeply"), (b'[{"token": "\xff"}]',
                                                                                  "not UTF-8 text")])
def test_a_nuscenes_table_the_devkit_cannot_decode_is_named(tmp_path, content, says):
    from hqov3d.data.nuscenes import NuScenesDataset

    tables = tmp_path / "v1.0-mini"
    tables.mkdir()
    (tables / "category.json").write_bytes(content)  # the devkit's first table
    (tables / "sample.json").write_text("[]")
    with pytest.raises(DataError, match=says) as err:
        NuScenesDataset(tmp_path)
    assert err.value.path == str(tables / "category.json")
