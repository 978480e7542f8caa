"""COCO run-length encoded masks in a detections file: checked from their size and runs alone (nothing decoded or
allocated before that), then decoded to the crop of a detection's box."""
from __future__ import annotations

import numpy as np

from hqov3d.data.io import MAX_IMAGE_SIDE


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def rle_string_counts(counts: str) -> np.ndarray | None:
    """The run lengths of a compressed COCO RLE string (pycocotools' ``rleFrString``), vectorised; None if the
    string is not one (a character outside '0'-'o', a run left open, a run over 12 characters: 60 bits)."""
    if not counts.isascii():
        return None
    raw = np.frombuffer(counts.encode("ascii"), dtype=np.uint8).astype(np.int64) - 48
    if len(raw) == 0 or raw.min() < 0 or raw.max() > 63 or raw[-1] & 0x20:
        return None
    last = (raw & 0x20) == 0  # the last character of each run
    run = np.concatenate([[0], np.cumsum(last)[:-1]])  # run number of each character
    start = np.flatnonzero(np.concatenate([[True], last[:-1]]))
    k = np.arange(len(raw)) - start[run]  # position of the character within its run
    if k.max() > 11:
        return None
    x = np.zeros(int(last.sum()), dtype=np.int64)
    np.add.at(x, run, (raw & 0x1F) << (5 * k))
    ends = np.flatnonzero(last)
    negative = (raw[ends] & 0x10) != 0
    x[negative] -= np.left_shift(1, 5 * (k[ends][negative] + 1))  # sign-extend
    cnts = x.copy()  # from the fourth run on, each one is stored relative to the run two before it
    cnts[1::2] = np.cumsum(x[1::2])
    cnts[2::2] = np.cumsum(x[2::2])
    return cnts


def check_rle(mask: object) -> str | None:
    """Why a record's ``mask`` is no sane COCO RLE (None if it is one), from its ``size`` and run lengths alone:
    nothing is decoded or allocated, so an absurd size or run cannot blow up memory (or overrun pycocotools'
    buffer: its decoder trusts the runs to sum to height x width)."""
    if not (isinstance(mask, dict) and "size" in mask and "counts" in mask):
        return "mask must be a COCO RLE object with 'size' and 'counts'"
    size, counts = mask["size"], mask["counts"]
    if not (isinstance(size, (list, tuple)) and len(size) == 2 and all(_is_int(s) for s in size)):
        return f"mask size must be [height, width] in pixels, got {str(size)[:60]}"
    if not all(0 < s <= MAX_IMAGE_SIDE for s in size):
        return f"mask size {size[0]}x{size[1]} is absurd (each side must lie in 1-{MAX_IMAGE_SIDE} px)"
    area = size[0] * size[1]
    if isinstance(counts, list):
        if len(counts) > area + 1 or not all(_is_int(c) for c in counts):
            return "mask counts must be a list of whole run lengths (at most height x width + 1 of them)"
        runs = np.array(counts, dtype=object)
    elif isinstance(counts, str):
        if len(counts) > 12 * (area + 1):
            return f"mask counts string of {len(counts)} characters is too long for a {size[0]}x{size[1]} mask"
        runs = rle_string_counts(counts)
        if runs is None:
            return "mask counts is not a COCO RLE string"
    else:
        return "mask counts must be a COCO RLE string or a list of run lengths"
    if len(runs) and min(runs) < 0:
        return "mask has a negative run length"
    total = int(sum(runs))
    if total != area:
        return f"mask run lengths sum to {total} pixels, not height x width = {area}"
    return None


def decode_rle(mask: dict, box: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """COCO RLE -> the (h, w) bool crop of the box (see ``Detection2D.mask``).

    Raises:
        ValueError: an RLE ``check_rle`` refuses, or one of another size than the image (both found before decoding).
    """
    from pycocotools import mask as mask_utils

    problem = check_rle(mask)
    if problem:
        raise ValueError(problem)
    rle = dict(mask)
    if tuple(rle["size"]) != (image_size[1], image_size[0]):
        raise ValueError(f"mask size {tuple(rle['size'][::-1])} differs from the image size {image_size}")
    if isinstance(rle["counts"], list):
        rle = mask_utils.frPyObjects(rle, *rle["size"])
    elif isinstance(rle["counts"], str):
        rle["counts"] = rle["counts"].encode()
    full = mask_utils.decode(rle).astype(bool)
    x0, y0 = int(np.floor(box[0])), int(np.floor(box[1]))
    return full[y0:int(np.ceil(box[3])), x0:int(np.ceil(box[2]))]
