"""The records of a detections file (the schema is in :mod:`hqov3d.seeker.detections_file`): read one at a time and
checked by one function, :func:`validate_record`, whatever the mode (strict: the first problems are an error naming
the file and each record's line; lenient, ``skip_invalid``: the bad records are skipped with a logged count per
reason)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator

import numpy as np

from hqov3d.data.io import MAX_IMAGE_SIDE, parse_json, read_text
from hqov3d.errors import DataError
from hqov3d.seeker.rle import check_rle

#: One raw record: (where it is: ``record N``, N the line of a JSON Lines file or the index in a JSON list, and for a
#: folder the file too; the decoded record, or None where the line is no JSON; the problem of a line that is not).
RawRecord = tuple[str, object, "Problem | None"]
#: Why a record is invalid: (the reason, counted in lenient mode; the detail with the record's own values).
Problem = tuple[str, str]


def _lines(text: str) -> Iterator[tuple[int, str]]:
    """(line number, line) of ``text``, one at a time (no list of every line of a large file)."""
    start, line_no = 0, 0
    while start < len(text):
        end = text.find("\n", start)
        end = len(text) if end < 0 else end
        line_no += 1
        yield line_no, text[start:end].rstrip("\r")
        start = end + 1


def _kitti_folder_records(folder: Path) -> Iterator[RawRecord]:
    """The records of a folder of KITTI-format detection files (one line = one record; ``<file> record <line>``)."""
    files = sorted(folder.glob("*.txt"))
    if not files:
        raise DataError("a detections folder holds <frame>.txt files (KITTI label format with a score); this has "
                        "none", folder)
    for path in files:
        for line_no, line in _lines(read_text(path, "detections file")):
            fields = line.split()
            if not fields or fields[0] == "DontCare":
                continue
            where = f"{path.name} record {line_no}"
            if len(fields) not in (15, 16):
                yield where, None, ("wrong field count", f"line {line_no}: {len(fields)} fields, expected 15 or 16 "
                                                         "(KITTI label format with a score)")
                continue
            yield where, {"frame": path.stem, "camera": None, "box": fields[4:8],
                          "score": fields[15] if len(fields) == 16 else 1.0, "label": fields[0]}, None


def raw_records(path: Path) -> Iterator[RawRecord]:
    """Every record of a detections file or folder, in file order, decoded one at a time (a JSON Lines file's lines
    are never all decoded at once).

    Raises:
        DataError: a missing or unreadable file, text that is not UTF-8, a JSON document that is not a list of
            records (or ``{"detections": [...]}``), or one nested too deeply; all naming the file.
    """
    if path.is_dir():
        yield from _kitti_folder_records(path)
        return
    if not path.is_file():
        raise DataError("detections file does not exist", path)
    text = read_text(path, "detections file")
    stripped = text.lstrip()
    if not stripped:
        return
    try:  # a JSON document (a list, or {"detections": [...]}); JSON Lines fails at once, at its first line's end
        data = parse_json(text, path, "detections file")
    except DataError:
        if stripped[0] != "{":
            raise
        data = None
    if data is None or (isinstance(data, dict) and "detections" not in data):  # JSON Lines (one line: one record)
        for line_no, line in _lines(text):
            if line.strip():
                try:
                    yield f"record {line_no}", parse_json(line, path, "line"), None
                except DataError as exc:
                    why = exc.reason.removeprefix("the line is ")  # "not valid JSON (...)", "nested too deeply ..."
                    yield f"record {line_no}", None, ("not JSON", f"line {line_no}: {why}")
        return
    if isinstance(data, dict):
        data = data["detections"]
    if not isinstance(data, list):
        raise DataError("expected a list of detection records", path)
    for index, rec in enumerate(data, 1):
        yield f"record {index}", rec, None


def _number(value: object) -> float:
    """A JSON number (or a KITTI file's numeral) as a float; a bool is no number."""
    if isinstance(value, bool):
        raise TypeError("a bool is not a number")
    return float(value)


def validate_record(rec: object) -> tuple[dict | None, Problem | None]:
    """Normalise one record: ``(record, None)``, or ``(None, (reason, detail))`` for a record that is not an object,
    lacks a field, has a camera, label or frame that is no string, a box that is not 4 finite numbers within
    ``MAX_IMAGE_SIDE`` px of the image origin with x2 > x1 and y2 > y1, a score outside [0, 1] (NaN included) or a
    mask that is no sane COCO RLE. Both modes apply exactly these rules."""
    if not isinstance(rec, dict):
        return None, ("not an object", "record is not an object")
    frame = rec.get("frame", rec.get("sample_token"))
    raw_box = rec.get("box", rec.get("bbox"))
    missing = [k for k, v in (("frame", frame), ("box", raw_box), ("score", rec.get("score")),
                              ("label", rec.get("label"))) if v is None]
    if "camera" not in rec:
        missing.insert(1, "camera")
    if missing:
        return None, ("missing field", f"missing {', '.join(missing)}")
    camera_ok = rec["camera"] is None or isinstance(rec["camera"], str)  # None: the frame's one camera (a folder)
    if not camera_ok or not isinstance(rec["label"], str) or not isinstance(frame, (str, int)) \
            or isinstance(frame, bool) or not str(frame):
        return None, ("not a string", "camera and label must be strings")
    try:
        if not isinstance(raw_box, (list, tuple)):
            raise TypeError("not a list")
        box = np.array([_number(v) for v in raw_box], dtype=np.float64)
        score = _number(rec["score"])
    except (TypeError, ValueError, OverflowError):
        return None, ("box or score not numbers", "box must be 4 numbers and score a number")
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        return None, ("box not 4 finite numbers", f"box must be 4 finite numbers [x1, y1, x2, y2], got {raw_box}")
    if np.any(np.abs(box) > MAX_IMAGE_SIDE):
        return None, ("box beyond any image", f"box {box.tolist()} reaches beyond {MAX_IMAGE_SIDE} px (no image "
                                              "is that large)")
    if not (box[2] > box[0] and box[3] > box[1]):
        return None, ("box without area", f"box has no area (x2 <= x1 or y2 <= y1): {box.tolist()}")
    if not (0.0 <= score <= 1.0):  # NaN fails this too
        return None, ("score outside [0, 1]", f"score must lie in [0, 1], got {score}")
    mask = rec.get("mask")
    if mask is not None:
        problem = check_rle(mask)
        if problem:
            return None, ("bad mask", problem)
    return {"frame": str(frame), "camera": rec["camera"], "box2d": box, "score": score, "label": rec["label"],
            "mask": mask}, None


def duplicate_key(rec: dict) -> tuple:
    """What makes two records one detection: frame, camera, label, box, score and mask (if any)."""
    mask = None if rec["mask"] is None else json.dumps(rec["mask"], sort_keys=True)
    return rec["frame"], rec["camera"], rec["label"], tuple(rec["box2d"].tolist()), rec["score"], mask
