"""``hqov3d export --to kitti``: a KITTI object folder (``label_2/``, and for data that is not KITTI object data
``calib/``, ``velodyne/`` and ``image_2/`` too) that KITTI tools (OpenPCDet's KittiDataset, mmdetection3d's
converter, this project's loader) train on.

* KITTI object data: base-class lines copied verbatim from the source ``label_2``, pseudo-labels with a 16th score
  column, DontCare lines last; the user already has the scans, calibration and images.
* KITTI tracking and Argoverse frames: every file under ``<frame id>``: base-class ground truth and pseudo-labels
  written from the boxes, the calibration of the frame's camera (Argoverse: its first camera as camera 0, P2 = K[I|0],
  R0_rect = I, Tr_velo_to_cam = the egovehicle -> camera transform; the image's distortion is not modelled), the scan
  (KITTI tracking: a link to the source ``.bin``; Argoverse: x, y, z and intensity / 255 as float32, KITTI's
  reflectance range) and a link to the image. Nothing is written into the source data.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hqov3d.data.io import read_text
from hqov3d.data.label_files import frame_kitti_lines
from hqov3d.data.training_infos import FrameLabels
from hqov3d.files import write_atomic


def _link(target: Path, link: Path) -> None:
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink() or link.exists():
        link.unlink()
    os.symlink(Path(target).resolve(), link)


def _calib_text(intrinsics: np.ndarray, rect_from_lidar: np.ndarray, lidar2cam: np.ndarray) -> str:
    """A KITTI object calib file for a camera with ``lidar2cam = shift @ rect_from_lidar`` (``shift`` is the
    translation that P2's fourth column holds)."""
    shift = lidar2cam @ np.linalg.inv(rect_from_lidar)
    proj = intrinsics @ shift[:3, :]
    rect = np.eye(3)
    velo = rect_from_lidar[:3, :]

    def row(key: str, m: np.ndarray) -> str:
        return f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(m).ravel()) + "\n"

    return (row("P0", proj) + row("P1", proj) + row("P2", proj) + row("P3", proj) + row("R0_rect", rect)
            + row("Tr_velo_to_cam", velo) + row("Tr_imu_to_velo", np.eye(4)[:3]))


def write_kitti_frame(out: Path, dataset, frame, labels: FrameLabels, is_base) -> None:
    """One frame's files of a KITTI export (see the module docstring); ``is_base(name)`` picks source lines."""
    fid = frame.frame_id
    pseudo = labels.pseudo
    if dataset.kind == "kitti":
        source = dataset.root / "label_2" / f"{fid}.txt"
        lines, dont_care = [], []
        if source.is_file():
            for line in read_text(source, "KITTI label file", fid).splitlines():
                fields = line.split()
                if fields and fields[0] == "DontCare":
                    dont_care.append(line)
                elif fields and is_base(fields[0]):
                    lines.append(line)
        lines += frame_kitti_lines(frame, labels.boxes[pseudo], [n for n, p in zip(labels.names, pseudo) if p],
                                   labels.scores[pseudo])
        write_atomic(out / "label_2" / f"{fid}.txt", "".join(line + "\n" for line in lines + dont_care))
        return
    cam = next(iter(frame.cameras.values()))
    rect = frame.meta.get("rect_from_lidar", cam.lidar2cam)  # Argoverse: the camera frame is camera 0's
    names = list(labels.names)
    lines = frame_kitti_lines(frame, labels.boxes[~pseudo], [n for n, p in zip(names, pseudo) if not p], None)
    lines += frame_kitti_lines(frame, labels.boxes[pseudo], [n for n, p in zip(names, pseudo) if p],
                               labels.scores[pseudo])
    write_atomic(out / "label_2" / f"{fid}.txt", "".join(line + "\n" for line in lines))
    write_atomic(out / "calib" / f"{fid}.txt", _calib_text(cam.intrinsics, rect, cam.lidar2cam))
    point_file = Path(dataset.point_file(fid))
    if point_file.suffix == ".bin":
        _link(point_file, out / "velodyne" / f"{fid}.bin")
    else:
        pts = np.zeros((len(frame.points), 4), np.float32)
        pts[:, :3] = frame.xyz
        if "intensity" in frame.point_channels:
            pts[:, 3] = np.clip(frame.channel("intensity") / 255.0, 0.0, 1.0)
        write_atomic(out / "velodyne" / f"{fid}.bin", pts.tobytes())
    if cam.image_path is not None and Path(cam.image_path).is_file():
        _link(Path(cam.image_path), out / "image_2" / f"{fid}{Path(cam.image_path).suffix}")
